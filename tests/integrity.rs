//! Integrity of the sources: faulty ADS-B aircraft, a late reference feed and a radar
//! whose clock drifts found, named and kept out of the estimates (the engine on
//! simulated networks; the service's own tests send the same faults over HTTP, TCP and
//! CAT021).

use std::path::Path;

use gridlock::config::{Anchors, Mode};
use gridlock::domain::Datum;
use gridlock::registration::integrity::{Exclusion, RadarExclusion};
use gridlock::registration::{NetworkSolution, Status};
use gridlock::simulate::{Scenario, SimOutput};

/// The five-radar scenario with twelve ADS-B aircraft and the given reference faults.
fn five_radar(anchors: Anchors, latency_s: f64, faulty_share: f64, offset_m: f64) -> Scenario {
    let mut s = Scenario::load(Path::new("config/scenarios/five-radar.toml")).unwrap();
    s.config.network.registration.anchors = anchors;
    let r = s.simulation.reference.as_mut().unwrap();
    r.count = Some(12);
    r.latency_s = latency_s;
    r.faulty_share = faulty_share;
    r.faulty_offset_m = offset_m;
    s
}

/// Every accepted absolute parameter within 4.5 sigmas of the truth.
fn assert_right(out: &SimOutput, solution: &NetworkSolution, what: &str) {
    for e in &solution.estimates {
        if e.status != Status::Accepted || e.datum != Some(Datum::Absolute) {
            continue;
        }
        for err in out.truth.compare(e) {
            assert!(
                err.normalized().abs() <= 4.5,
                "{what}: {} {} off by {:.1} sigma",
                e.radar,
                err.param.name(),
                err.normalized()
            );
        }
    }
}

const SETTINGS: [(Anchors, Mode); 4] = [
    (Anchors::Master, Mode::Sequential),
    (Anchors::Master, Mode::Joint),
    (Anchors::Every, Mode::Sequential),
    (Anchors::Every, Mode::Joint),
];

#[test]
fn fault_free_references_are_all_kept_and_no_latency_is_taken_off() {
    for seed in 1..=4 {
        for (anchors, mode) in SETTINGS {
            let s = five_radar(anchors, 0.0, 0.0, 0.0);
            let out = s.run_seeded(seed);
            let solution = common::solve(&s, &out, mode);
            let i = &solution.integrity;
            let what = format!("seed {seed} {anchors:?} {mode:?}");
            assert!(i.excluded.is_empty() && !i.withdrawn, "{what}: {i:?}");
            assert_eq!(i.tested_aircraft, 12, "{what}");
            assert_eq!(i.latency_removed_s, 0.0, "{what}");
            let (latency, sigma) = (i.latency_s.unwrap(), i.latency_sigma_s.unwrap());
            assert!(latency.abs() < 4.5 * sigma, "{what}: {latency} ± {sigma}");
            assert!(
                solution
                    .estimates
                    .iter()
                    .all(|e| e.status == Status::Accepted)
            );
            assert_right(&out, &solution, &what);
        }
    }
}

#[test]
fn a_late_reference_feed_is_measured_taken_off_and_shown() {
    for latency_s in [0.5, 2.0, 20.0] {
        for (anchors, mode) in SETTINGS {
            let s = five_radar(anchors, latency_s, 0.0, 0.0);
            let out = s.run_seeded(11);
            let solution = common::solve(&s, &out, mode);
            let i = &solution.integrity;
            let what = format!("{latency_s} s late, {anchors:?} {mode:?}");
            let (estimated, sigma) = (i.latency_s.unwrap(), i.latency_sigma_s.unwrap());
            assert!(
                (estimated - latency_s).abs() < 4.5 * sigma,
                "{what}: {estimated} ± {sigma}"
            );
            assert!(
                (i.latency_removed_s - latency_s).abs() < 0.05 * latency_s,
                "{what}: {i:?}"
            );
            assert!(i.excluded.is_empty() && !i.withdrawn, "{what}: {i:?}");
            assert!(
                solution
                    .estimates
                    .iter()
                    .all(|e| e.status == Status::Accepted),
                "{what}"
            );
            assert_right(&out, &solution, &what);
        }
    }
}

#[test]
fn aircraft_reporting_wrong_positions_are_named_and_excluded() {
    for offset_m in [150.0, 800.0] {
        for (anchors, mode) in SETTINGS {
            let s = five_radar(anchors, 0.0, 0.25, offset_m);
            let out = s.run_seeded(11);
            let solution = common::solve(&s, &out, mode);
            let i = &solution.integrity;
            let what = format!("{offset_m} m off, {anchors:?} {mode:?}");
            // Every fourth reference aircraft: the third, seventh and eleventh. An offset
            // along a straight track is a time error as much as a position error: either
            // reason is right; no latency is taken off for them.
            assert_eq!(i.latency_removed_s, 0.0, "{what}: {i:?}");
            let mut named: Vec<&str> = i.excluded.iter().map(|e| e.target.as_str()).collect();
            named.sort();
            assert_eq!(named, ["g3", "t3", "t7"], "{what}: {i:?}");
            assert!(
                i.excluded
                    .iter()
                    .all(|e| e.statistic > e.threshold && e.reason != Exclusion::Time
                        || e.reason == Exclusion::Time),
                "{what}: {i:?}"
            );
            assert_eq!((i.tested_aircraft, i.withdrawn), (9, false), "{what}");
            assert!(
                solution
                    .estimates
                    .iter()
                    .all(|e| e.status == Status::Accepted),
                "{what}"
            );
            assert_right(&out, &solution, &what);
        }
    }
}

#[test]
fn references_most_of_which_fail_are_withdrawn_and_the_master_is_not_accepted_on_them() {
    let s = five_radar(Anchors::Every, 0.0, 1.0, 800.0);
    let out = s.run_seeded(11);
    let solution = common::solve(&s, &out, Mode::Sequential);
    let i = &solution.integrity;
    assert!(i.withdrawn, "{i:?}");
    assert!(i.excluded.len() > 6, "{i:?}");
    // The clocks are tested on the feed as it came: aircraft offsets are no drift.
    for e in &solution.estimates {
        let excluded = e.integrity.as_ref().and_then(|t| t.excluded);
        assert_eq!(excluded, None, "{}", e.radar);
    }
    // No reference left: the master is uncalibrated, every other estimate relative to it.
    let master = &solution.estimates[s.config.network.master];
    assert_eq!(master.status, Status::Uncalibrated);
    assert!(
        solution
            .estimates
            .iter()
            .all(|e| e.datum != Some(Datum::Absolute))
    );
}

mod common;

/// A service fed `s`'s plots and references over HTTP, one run made: its answer.
async fn served(
    s: &Scenario,
    out: &SimOutput,
) -> (
    tempfile::TempDir,
    gridlock::runtime::Running,
    serde_json::Value,
) {
    let dir = tempfile::tempdir().unwrap();
    let cfg = common::config(&dir.path().join("gridlock.db"), &s.config);
    let r = common::spawn(cfg.clone()).await;
    let client = reqwest::Client::new();
    for (path, body) in [
        ("/api/v1/plots", common::plots_ndjson(&out.plots, &cfg)),
        (
            "/api/v1/reference",
            common::references_ndjson(&out.references, &cfg),
        ),
    ] {
        let resp = client
            .post(common::url(&r, path))
            .header("content-type", "application/x-ndjson")
            .body(body)
            .send()
            .await
            .unwrap();
        assert_eq!(resp.status().as_u16(), 202, "{path}");
    }
    common::wait_for_plots(&r, out.plots.len() as u64).await;
    let run = common::run_now(&r).await;
    (dir, r, run)
}

/// Faulty aircraft and a late feed sent to the running service: the run names what it
/// excluded and the latency it took off, in `/api/v1/runs`, the run's answer and
/// `/metrics`, and every estimate is right.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_service_names_faulty_aircraft_and_takes_a_late_feeds_latency_off() {
    let s = five_radar(Anchors::Every, 0.0, 0.25, 800.0);
    let out = s.run_seeded(11);
    let (_dir, r, run) = served(&s, &out).await;
    assert_eq!(run["run"]["accepted"], 5, "{run}");
    let runs = common::get_json(&r, "/api/v1/runs?limit=1").await;
    let screen = &runs["runs"][0]["references"];
    let mut named: Vec<&str> = screen["excluded"]
        .as_array()
        .unwrap()
        .iter()
        .map(|e| {
            assert_eq!(e["reason"], "offset", "{e}");
            e["target"].as_str().unwrap()
        })
        .collect();
    named.sort();
    assert_eq!(named, ["g3", "t3", "t7"], "{screen}");
    assert_eq!(screen["tested_aircraft"], 9);
    assert_eq!(
        run["run"]["references"], *screen,
        "the run's answer says the same"
    );
    let metrics = common::metrics(&r).await;
    assert!(
        metrics.contains("gridlock_registration_last_references_excluded{reason=\"offset\"} 3"),
        "{metrics}"
    );
    common::check_biases(&common::get_json(&r, "/api/v1/biases").await, &out);
    r.stop().await;

    let s = five_radar(Anchors::Every, 2.0, 0.0, 0.0);
    let out = s.run_seeded(11);
    let (_dir, r, run) = served(&s, &out).await;
    assert_eq!(run["run"]["accepted"], 5, "{run}");
    let screen = &run["run"]["references"];
    let removed = screen["latency_removed_s"].as_f64().unwrap();
    assert!((removed - 2.0).abs() < 0.05, "{screen}");
    assert!(
        screen["excluded"].as_array().unwrap().is_empty(),
        "{screen}"
    );
    let metrics = common::metrics(&r).await;
    let latency: f64 = metrics
        .lines()
        .find_map(|l| l.strip_prefix("gridlock_registration_last_reference_latency_seconds "))
        .unwrap()
        .parse()
        .unwrap();
    assert!((latency - 2.0).abs() < 0.05, "{latency}");
    common::check_biases(&common::get_json(&r, "/api/v1/biases").await, &out);
    r.stop().await;
}

/// Station B's feed arriving three times (again over HTTP, and over TCP): the copies are
/// counted per radar in `/api/v1/stats` and `/metrics`, and the next run's estimates are
/// bit for bit those of the feed sent once.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_feed_arriving_three_times_is_used_once_and_counted() {
    use tokio::io::AsyncWriteExt;
    let s = five_radar(Anchors::Master, 0.0, 0.0, 0.0);
    let out = s.run_seeded(11);
    let (_dir, r, first) = served(&s, &out).await;
    let cfg = &s.config;
    let b = cfg.network.radar_index("B").unwrap();
    let copies: String = out
        .plots
        .iter()
        .filter(|p| p.radar.index() == b)
        .map(|p| p.to_json(&cfg.network) + "\n")
        .collect();
    let n_b = copies.lines().count() as u64;
    let resp = reqwest::Client::new()
        .post(common::url(&r, "/api/v1/plots"))
        .header("content-type", "application/x-ndjson")
        .body(copies.clone())
        .send()
        .await
        .unwrap();
    assert_eq!(resp.status().as_u16(), 202);
    let mut tcp = tokio::net::TcpStream::connect(r.tcp_addr).await.unwrap();
    tcp.write_all(copies.as_bytes()).await.unwrap();
    tcp.flush().await.unwrap();
    common::until(
        "the copies are consumed",
        async || common::get_json(&r, "/api/v1/stats").await["duplicates"].clone(),
        |d| *d == serde_json::json!([{"radar": "B", "count": 2 * n_b}]),
    )
    .await;
    let metrics = common::metrics(&r).await;
    assert!(
        metrics.contains(&format!(
            "gridlock_plots_duplicate_total{{radar=\"B\"}} {}",
            2 * n_b
        )),
        "{metrics}"
    );
    let second = common::run_now(&r).await;
    let estimates = |run: &serde_json::Value| -> Vec<(serde_json::Value, serde_json::Value, serde_json::Value)> {
        run["results"]
            .as_array()
            .unwrap()
            .iter()
            .map(|e| (e["params"].clone(), e["sigma"].clone(), e["pairs"].clone()))
            .collect()
    };
    assert_eq!(estimates(&first), estimates(&second));
    drop(tcp);
    r.stop().await;
}

#[test]
fn a_late_feed_with_faulty_aircraft_has_both_found() {
    for (anchors, mode) in SETTINGS {
        let s = five_radar(anchors, 2.0, 0.25, 800.0);
        let out = s.run_seeded(11);
        let solution = common::solve(&s, &out, mode);
        let i = &solution.integrity;
        let what = format!("{anchors:?} {mode:?}");
        assert!((i.latency_removed_s - 2.0).abs() < 0.05, "{what}: {i:?}");
        let mut named: Vec<&str> = i.excluded.iter().map(|e| e.target.as_str()).collect();
        named.sort();
        assert_eq!(named, ["g3", "t3", "t7"], "{what}: {i:?}");
        assert!(
            solution
                .estimates
                .iter()
                .all(|e| e.status == Status::Accepted),
            "{what}"
        );
        assert_right(&out, &solution, &what);
    }
}

/// `s` with radar C's clock drifting by `rate` seconds an hour.
fn drifting(mut s: Scenario, rate: f64) -> Scenario {
    let c = s.simulation.radar.iter_mut().find(|r| r.id == "C").unwrap();
    c.clock_drift_s_per_h = rate;
    s
}

/// Without a fault every accepted radar is tested and passes: its drift within 4.5 σ of
/// zero, no radar taken out.
#[test]
fn honest_clocks_are_tested_and_pass() {
    for seed in 1..=4 {
        for mode in [Mode::Sequential, Mode::Joint] {
            let s = five_radar(Anchors::Every, 0.0, 0.0, 0.0);
            let out = s.run_seeded(seed);
            let solution = common::solve(&s, &out, mode);
            for e in &solution.estimates {
                let what = format!("seed {seed} {mode:?} {}", e.radar);
                assert_eq!(e.status, Status::Accepted, "{what}");
                let t = e
                    .integrity
                    .clone()
                    .unwrap_or_else(|| panic!("{what}: not tested"));
                assert_eq!(t.excluded, None, "{what}: {t:?}");
                let (rate, sigma) = (
                    t.clock_drift_s_per_h.unwrap(),
                    t.clock_drift_sigma_s_per_h.unwrap(),
                );
                assert!(rate.abs() < 4.5 * sigma, "{what}: {rate} ± {sigma}");
                assert!(t.gated_share.unwrap() < 0.01, "{what}: {t:?}");
            }
        }
    }
}

/// Radars whose noise is configured at half the truth but `noise = "estimated"`: the
/// tests weigh residuals as the solve did, by the estimated noise, so honest clocks and
/// references pass. Weighed by the configured noise they failed: the master taken out
/// (a protection alarm or a clock drift) in these two seeds of `evidence realism`'s
/// thirty, found by tests/claims.rs, and the network with it.
#[test]
fn radars_weighted_by_their_estimated_noise_are_tested_with_it() {
    use gridlock::config::NoiseWeighting;
    let mut s = Scenario::load(Path::new("config/scenarios/five-radar.toml")).unwrap();
    for (rc, sr) in s
        .config
        .network
        .radars
        .iter_mut()
        .zip(&mut s.simulation.radar)
    {
        sr.range_sigma_m = Some(rc.range_sigma_m);
        sr.azimuth_sigma_deg = Some(rc.azimuth_sigma_rad.to_degrees());
        rc.range_sigma_m *= 0.5;
        rc.azimuth_sigma_rad *= 0.5;
        rc.noise = NoiseWeighting::Estimated;
    }
    for seed in [7002, 7005] {
        let out = s.run_seeded(seed);
        let solution = common::solve(&s, &out, Mode::Sequential);
        for e in &solution.estimates {
            let t = e.integrity.as_ref().and_then(|t| t.excluded);
            assert_eq!(
                (e.status, t),
                (Status::Accepted, None),
                "seed {seed} {}",
                e.radar
            );
        }
        assert_right(&out, &solution, &format!("seed {seed}"));
    }
}

/// C's clock gaining 3 s an hour (2 s over 40 minutes): C is taken out as `clock_drift`
/// with the rate measured, published `inconsistent` without values and is no one's
/// reference; every other estimate is accepted and right.
#[test]
fn a_drifting_clock_is_measured_and_its_radar_taken_out() {
    for mode in [Mode::Sequential, Mode::Joint] {
        let s = drifting(five_radar(Anchors::Every, 0.0, 0.0, 0.0), 3.0);
        let out = s.run_seeded(11);
        let solution = common::solve(&s, &out, mode);
        let what = format!("{mode:?}");
        for e in &solution.estimates {
            if e.radar == "C" {
                assert_eq!(e.status, Status::Inconsistent, "{what}");
                assert!(
                    e.params
                        .get(gridlock::domain::params::Param::RangeOffset)
                        .is_none()
                );
                let t = e.integrity.clone().unwrap();
                assert_eq!(
                    t.excluded,
                    Some(RadarExclusion::ClockDrift),
                    "{what}: {t:?}"
                );
                let (rate, sigma) = (
                    t.clock_drift_s_per_h.unwrap(),
                    t.clock_drift_sigma_s_per_h.unwrap(),
                );
                assert!((rate - 3.0).abs() < 4.5 * sigma, "{what}: {rate} ± {sigma}");
            } else {
                assert_eq!(e.status, Status::Accepted, "{what} {}", e.radar);
                assert_ne!(e.reference.as_deref(), Some("C"), "{what} {}", e.radar);
            }
        }
        let notes = solution.integrity_notes();
        assert!(
            notes
                .iter()
                .any(|n| n.contains("radar C not accepted") && n.contains("drifts")),
            "{notes:?}"
        );
        assert_right(&out, &solution, &what);
    }
}

/// A clock drifting 5 s/h fails most of the few ADS-B aircraft of the shipped scenario
/// and the feed is withdrawn: the clocks are then tested on the feed as it came, so the
/// drift is still named, and no honest radar is taken out.
#[test]
fn a_clock_drifting_fast_enough_to_fail_the_feed_is_still_named() {
    let mut s = Scenario::load(Path::new("config/scenarios/five-radar.toml")).unwrap();
    s = drifting(s, 5.0);
    for mode in [Mode::Sequential, Mode::Joint] {
        for seed in [9000, 9001] {
            let out = s.run_seeded(seed);
            let solution = common::solve(&s, &out, mode);
            let what = format!("{mode:?} seed {seed}");
            for e in &solution.estimates {
                let excluded = e.integrity.as_ref().and_then(|t| t.excluded);
                let expected = (e.radar == "C").then_some(RadarExclusion::ClockDrift);
                assert_eq!(excluded, expected, "{what} {}", e.radar);
            }
            assert_right(&out, &solution, &what);
        }
    }
}

/// The same drift sent to the running service: the stored estimate says so in
/// `/api/v1/biases`, C's clock is `drifting` with its rate in `/api/v1/radars`, and
/// `/metrics` counts it.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_service_names_a_drifting_clock() {
    let s = drifting(five_radar(Anchors::Every, 0.0, 0.0, 0.0), 3.0);
    let out = s.run_seeded(11);
    let (_dir, r, run) = served(&s, &out).await;
    assert_eq!(run["run"]["accepted"], 4, "{run}");
    let biases = common::get_json(&r, "/api/v1/biases").await;
    let c = biases["biases"]
        .as_array()
        .unwrap()
        .iter()
        .find(|b| b["radar"] == "C")
        .unwrap();
    let latest = if c["latest"].is_object() {
        &c["latest"]
    } else {
        c
    };
    assert_eq!(latest["status"], "inconsistent", "{c}");
    assert_eq!(latest["integrity"]["excluded"], "clock_drift", "{c}");
    let radars = common::get_json(&r, "/api/v1/radars").await;
    let clock = radars["radars"]
        .as_array()
        .unwrap()
        .iter()
        .find(|x| x["id"] == "C")
        .map(|x| x["clock"].clone())
        .unwrap();
    assert_eq!(clock["state"], "drifting", "{clock}");
    let rate = clock["drift_s_per_h"].as_f64().unwrap();
    assert!((rate - 3.0).abs() < 0.5, "{clock}");
    let metrics = common::metrics(&r).await;
    assert!(
        metrics.contains("gridlock_registration_last_radars_excluded{reason=\"clock_drift\"} 1"),
        "{metrics}"
    );
    assert!(metrics.contains("gridlock_radar_clock_drift_seconds_per_hour{radar=\"C\"}"));
    // The others, accepted, each with its protection level, stored and served, beside
    // its sigma at the edge; C taken out has none.
    for b in biases["biases"].as_array().unwrap() {
        let p = &b["integrity"]["protection"];
        if b["radar"] == "C" {
            assert!(latest["integrity"]["protection"].is_null(), "{c}");
            continue;
        }
        assert_eq!(b["status"], "accepted", "{b}");
        assert_eq!(p["state"], "protected", "{b}");
        let (level, sigma) = (
            p["level_m"].as_f64().unwrap(),
            p["sigma_m"].as_f64().unwrap(),
        );
        assert!(level > 5.0 * sigma && sigma > 0.0, "{p}");
        assert!(p["hypotheses"].as_u64().unwrap() >= 1, "{p}");
        let line = format!(
            "gridlock_radar_protection_level_meters{{radar=\"{}\"}}",
            b["radar"].as_str().unwrap()
        );
        assert!(metrics.contains(&line), "{line} in {metrics}");
    }
    assert!(
        metrics.contains("gridlock_registration_last_protection_alarms 0"),
        "{metrics}"
    );
    r.stop().await;
}

/// The shipped five-radar scenario (anchors on the master) with station B adding 300 m
/// to its plots of every aircraft without references.
fn b_lies() -> Scenario {
    let mut s = Scenario::load(Path::new("config/scenarios/five-radar.toml")).unwrap();
    let b = s.simulation.radar.iter_mut().find(|r| r.id == "B").unwrap();
    b.lie_range_m = 300.0;
    s
}

/// B is taken out as `disputed` in both modes, and every other estimate is right.
#[test]
fn a_station_that_lies_about_some_targets_is_taken_out() {
    for mode in [Mode::Sequential, Mode::Joint] {
        let s = b_lies();
        let out = s.run_seeded(9000);
        let solution = common::solve(&s, &out, mode);
        let what = format!("{mode:?}");
        let b = solution.estimates.iter().find(|e| e.radar == "B").unwrap();
        assert_eq!(b.status, Status::Inconsistent, "{what}");
        let t = b.integrity.clone().unwrap();
        assert_eq!(t.excluded, Some(RadarExclusion::Disputed), "{what}: {t:?}");
        assert!(t.disputed_targets.unwrap() >= 3, "{what}: {t:?}");
        for e in solution.estimates.iter().filter(|e| e.radar != "B") {
            assert_eq!(e.status, Status::Accepted, "{what} {}", e.radar);
            assert_ne!(e.reference.as_deref(), Some("B"), "{what} {}", e.radar);
        }
        assert_right(&out, &solution, &what);
    }
}

/// The lying station's plots sent over TCP to the running service: the run takes B out
/// and says so in `/api/v1/biases` and `/metrics`.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_service_takes_out_a_station_that_lies_over_tcp() {
    use tokio::io::AsyncWriteExt;
    let s = b_lies();
    let out = s.run_seeded(9000);
    let dir = tempfile::tempdir().unwrap();
    let cfg = common::config(&dir.path().join("gridlock.db"), &s.config);
    let r = common::spawn(cfg.clone()).await;
    let mut tcp = tokio::net::TcpStream::connect(r.tcp_addr).await.unwrap();
    let plots: String = common::plots_ndjson(&out.plots, &cfg);
    tcp.write_all(plots.as_bytes()).await.unwrap();
    tcp.flush().await.unwrap();
    let references: String = common::references_ndjson(&out.references, &cfg);
    let resp = reqwest::Client::new()
        .post(common::url(&r, "/api/v1/reference"))
        .header("content-type", "application/x-ndjson")
        .body(references)
        .send()
        .await
        .unwrap();
    assert_eq!(resp.status().as_u16(), 202);
    common::wait_for_plots(&r, out.plots.len() as u64).await;
    let run = common::run_now(&r).await;
    assert_eq!(run["run"]["accepted"], 4, "{run}");
    let biases = common::get_json(&r, "/api/v1/biases").await;
    let b = biases["biases"]
        .as_array()
        .unwrap()
        .iter()
        .find(|b| b["radar"] == "B")
        .unwrap();
    let latest = if b["latest"].is_object() {
        &b["latest"]
    } else {
        b
    };
    assert_eq!(latest["status"], "inconsistent", "{b}");
    assert_eq!(latest["integrity"]["excluded"], "disputed", "{b}");
    let metrics = common::metrics(&r).await;
    assert!(
        metrics.contains("gridlock_registration_last_radars_excluded{reason=\"disputed\"} 1"),
        "{metrics}"
    );
    drop(tcp);
    r.stop().await;
}
