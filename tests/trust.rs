//! Never a confident wrong answer, against the real server and a real SQLite file: a
//! station's clock cannot move anyone else's data, a master without references is not a
//! measured zero, its calibration is held when the references stop, and every estimate
//! says what it is relative to.

use gridlock::config::Config;
use gridlock::runtime::Running;
use gridlock::simulate::{Scenario, SimOutput};
use serde_json::Value;
use tokio::io::{AsyncBufReadExt, AsyncWriteExt, BufReader};
use tokio::net::TcpStream;

mod common;
use common::{
    check_biases, config, get_json, metrics, plots_ndjson, post, post_references, run_now, spawn,
    wait_for_plots,
};

fn scenario() -> Scenario {
    common::scenario("five-radar")
}

async fn post_plots(r: &Running, out: &SimOutput, cfg: &Config) {
    assert_eq!(
        post(r, "/api/v1/plots", plots_ndjson(&out.plots, cfg))
            .await
            .0,
        202
    );
}

/// The five-radar scenario's plots and references in a fresh service, and its first run
/// (every radar accepted). The directory holds the database.
async fn calibrated() -> (
    tempfile::TempDir,
    Scenario,
    SimOutput,
    Config,
    Running,
    Value,
) {
    let dir = tempfile::tempdir().unwrap();
    let s = scenario();
    let out = s.run();
    let cfg = config(&dir.path().join("gridlock.db"), &s.config);
    let r = spawn(cfg.clone()).await;
    post_plots(&r, &out, &cfg).await;
    post_references(&r, &out, &cfg).await;
    wait_for_plots(&r, out.plots.len() as u64).await;
    let first = run_now(&r).await;
    assert_eq!(first["run"]["accepted"], 5, "{first}");
    (dir, s, out, cfg, r, first)
}

fn wall_now() -> f64 {
    std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .unwrap()
        .as_secs_f64()
}

fn plot_line(radar: &str, time: f64) -> String {
    format!(
        r#"{{"radar":"{radar}","time":{time},"range_m":50000.0,"azimuth_deg":10.0,"target":"far-ahead"}}"#
    )
}

/// One station's clock, ahead of the wall clock (hours, or milliseconds sent for
/// seconds) over HTTP and TCP, or ahead of the network inside a replay: refused or
/// harmless, visible per radar, and nobody else's plots, tracks or estimates move.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_station_clock_ahead_moves_nothing_of_anyone_else() {
    let (_dir, _, out, cfg, r, first) = calibrated().await;
    let before = get_json(&r, "/api/v1/stats").await;
    let biases_before = get_json(&r, "/api/v1/biases").await;

    // Two hours ahead of the wall clock, and milliseconds for seconds: 422 naming time.
    for time in [wall_now() + 7200.0, wall_now() * 1000.0] {
        let (status, body) = post(&r, "/api/v1/plots", plot_line("B", time)).await;
        assert_eq!(status, 422, "{body}");
        assert_eq!(body["field"], "time", "{body}");
        assert!(body["error"].as_str().unwrap().contains("ahead"), "{body}");
    }
    let reference = format!(
        r#"{{"time":{},"target":"x","x_m":1.0,"y_m":2.0,"sigma_m":10.0}}"#,
        wall_now() + 7200.0
    );
    let (status, body) = post(&r, "/api/v1/reference", reference).await;
    assert_eq!(
        (status, body["field"].as_str()),
        (422, Some("time")),
        "{body}"
    );
    // Over TCP: an error line naming the field.
    let tcp = TcpStream::connect(r.tcp_addr).await.unwrap();
    let (read, mut write) = tcp.into_split();
    write
        .write_all((plot_line("B", wall_now() + 7200.0) + "\n").as_bytes())
        .await
        .unwrap();
    let mut reply = String::new();
    BufReader::new(read).read_line(&mut reply).await.unwrap();
    let reply: Value = serde_json::from_str(&reply).unwrap();
    assert_eq!(reply["field"], "time", "{reply}");

    // Inside the replay's own (past) time: B two hours ahead of the network is taken,
    // but the network's data time stays where the other radars are; C an hour behind
    // the window is dropped at once, counted.
    let data_time = before["data_time"].as_f64().unwrap();
    let behind = data_time - cfg.network.registration.window_s - 3600.0;
    let body = plot_line("B", data_time + 7200.0) + "\n" + &plot_line("C", behind);
    let (status, _) = post(&r, "/api/v1/plots", body).await;
    assert_eq!(status, 202);
    common::until(
        "the plots are consumed",
        async || get_json(&r, "/api/v1/stats").await["plots_accepted"].as_u64(),
        |n| *n == Some(out.plots.len() as u64 + 2),
    )
    .await;
    let after = get_json(&r, "/api/v1/stats").await;
    assert!(
        after["refused"]
            .as_array()
            .unwrap()
            .contains(&serde_json::json!({"radar": "B", "reason": "time", "count": 3})),
        "{after}"
    );
    assert!(
        after["refused"]
            .as_array()
            .unwrap()
            .contains(&serde_json::json!({"radar": "C", "reason": "stale", "count": 1})),
        "{after}"
    );
    // The data time (the radars' lower median) may only move among the other radars'
    // own newest times, never towards B's.
    let radars = get_json(&r, "/api/v1/radars").await;
    let others_newest = radars["radars"]
        .as_array()
        .unwrap()
        .iter()
        .filter(|x| x["id"] != "B")
        .map(|x| x["last_plot_time"].as_f64().unwrap())
        .fold(f64::MIN, f64::max);
    assert!(
        after["data_time"].as_f64().unwrap() <= others_newest,
        "{after}"
    );
    assert_eq!(
        after["evicted_window"].as_u64(),
        before["evicted_window"].as_u64().map(|n| n + 1),
        "only C's stale plot: {after}"
    );
    assert_eq!(
        after["tracks"].as_u64(),
        before["tracks"].as_u64().map(|n| n + 1)
    );
    assert_eq!(
        after["buffer_plots"].as_u64(),
        before["buffer_plots"].as_u64().map(|n| n + 1)
    );

    // Visible per radar: API, metrics; the others are fine.
    let b = &radars["radars"][1]["clock"];
    assert_eq!(b["state"], "ahead", "{b}");
    assert_eq!(b["refused_ahead"], 3, "{b}");
    assert!(b["offset_s"].as_f64().unwrap() > 7000.0, "{b}");
    let c = &radars["radars"][2]["clock"];
    assert_eq!(
        (c["state"].as_str(), c["stale"].as_u64()),
        (Some("behind"), Some(1)),
        "{c}"
    );
    assert_eq!(radars["radars"][3]["clock"]["state"], "ok");
    let prom = metrics(&r).await;
    assert!(
        prom.contains(r#"gridlock_ingest_rejected_total{radar="B",reason="time"} 3"#),
        "{prom}"
    );
    assert!(prom.contains(r#"gridlock_radar_clock_offset_seconds{radar="B"}"#));
    assert!(
        prom.contains(r#"gridlock_plots_stale_total{radar="C"} 1"#),
        "{prom}"
    );

    // The next run sees the same data and leaves every estimate as it was.
    let second = run_now(&r).await;
    assert_eq!(second["run"]["accepted"], 5, "{second}");
    assert_eq!(
        second["run"]["plots"],
        first["run"]["plots"].as_u64().unwrap() + 1
    );
    let biases = get_json(&r, "/api/v1/biases").await;
    for (now, then) in biases["biases"]
        .as_array()
        .unwrap()
        .iter()
        .zip(biases_before["biases"].as_array().unwrap())
    {
        // The same data: the same estimate, to far below its sigma (the solver's passes
        // depend on hash order, issue 13).
        for (name, v) in now["params"].as_object().unwrap() {
            match (v.as_f64(), then["params"][name].as_f64()) {
                (Some(a), Some(b)) => {
                    let sigma = then["sigma"][name].as_f64().unwrap();
                    assert!(
                        (a - b).abs() <= 1e-3 * sigma,
                        "{} {name}: {a} {b}",
                        now["radar"]
                    );
                }
                (a, b) => assert_eq!(a, b, "{name}"),
            }
        }
    }
    check_biases(&biases, &out);
}

/// Plots only (no GPS/ADS-B): the master is `uncalibrated` with no values, every other
/// estimate is labelled relative to it, and no bias of the master is published.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn plots_without_references_give_an_uncalibrated_master_and_a_relative_network() {
    let dir = tempfile::tempdir().unwrap();
    let s = scenario();
    let out = s.run();
    let cfg = config(&dir.path().join("gridlock.db"), &s.config);
    let r = spawn(cfg.clone()).await;
    post_plots(&r, &out, &cfg).await;
    wait_for_plots(&r, out.plots.len() as u64).await;
    let run = run_now(&r).await;
    assert_eq!(run["run"]["accepted"], 4, "{run}");
    let a = &run["results"][0];
    assert_eq!(a["status"], "uncalibrated", "{a}");
    assert!(a["datum"].is_null() && a["parameters"] == serde_json::json!([]));
    for v in a["params"].as_object().unwrap().values() {
        assert!(v.is_null(), "{a}");
    }
    for e in &run["results"].as_array().unwrap()[1..] {
        assert_eq!(e["status"], "accepted", "{e}");
        assert_eq!(
            (e["datum"].as_str(), e["relative_to"].as_str()),
            (Some("relative"), Some("A"))
        );
    }
    let biases = get_json(&r, "/api/v1/biases").await;
    assert_eq!(biases["biases"][0]["in_force"], false);
    assert_eq!(biases["biases"][0]["latest"]["status"], "uncalibrated");
    let prom = metrics(&r).await;
    assert!(!prom.contains(r#"gridlock_bias{radar="A""#), "{prom}");
    assert!(
        prom.contains(r#"gridlock_bias_absolute{radar="B"} 0"#),
        "{prom}"
    );
}

/// The references stop for longer than the window: the master's calibration is held
/// (status `held`, its run named), the slaves are registered against the corrected
/// master and stay absolute and right within their sigmas.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_master_calibration_is_held_when_the_references_stop() {
    let (_dir, s, out, cfg, r, first) = calibrated().await;
    let master = get_json(&r, "/api/v1/biases").await["biases"][0].clone();

    // Later traffic, with every earlier plot and reference out of the window.
    let mut later = s.run_seeded(99);
    let shift = cfg.network.registration.window_s + 1600.0;
    for p in &mut later.plots {
        p.time_s += shift;
    }
    later.references.clear();
    post_plots(&r, &later, &cfg).await;
    wait_for_plots(&r, (out.plots.len() + later.plots.len()) as u64).await;
    let second = run_now(&r).await;
    assert_eq!(second["run"]["reference_points"], 0, "{second}");
    let held = &second["results"][0];
    assert_eq!(held["status"], "held", "{held}");
    assert_eq!(held["held_from_run"], first["run"]["run_id"]);
    assert_eq!(held["params"], master["params"]);
    assert_eq!(second["run"]["accepted"], 4, "{second}");
    let biases = get_json(&r, "/api/v1/biases").await;
    assert_eq!(biases["biases"][0]["run_id"], first["run"]["run_id"]);
    assert_eq!(biases["biases"][0]["latest"]["status"], "held");
    for b in &biases["biases"].as_array().unwrap()[1..] {
        assert_eq!(b["run_id"], second["run"]["run_id"], "{b}");
    }
    check_biases(&biases, &later);
}

/// A station's clock jumping back (a plot five minutes older than its newest, inside
/// the window): counted per radar (`gridlock_radar_time_jumps_total`, `jumps_back`),
/// its clock `jumping`, and the network's data time does not go back.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_station_clock_jumping_back_is_counted_and_the_data_time_never_goes_back() {
    let (_dir, _, out, _, r, _) = calibrated().await;
    let data_time = async || {
        get_json(&r, "/api/v1/stats").await["data_time"]
            .as_f64()
            .unwrap()
    };
    let before = data_time().await;
    let newest_b = out
        .plots
        .iter()
        .filter(|p| p.radar.index() == 1)
        .map(|p| p.time_s)
        .fold(f64::MIN, f64::max);
    let (status, body) = post(&r, "/api/v1/plots", plot_line("B", newest_b - 300.0)).await;
    assert_eq!(status, 202, "{body}");
    wait_for_plots(&r, out.plots.len() as u64 + 1).await;
    let b = &get_json(&r, "/api/v1/radars").await["radars"][1];
    assert_eq!(b["id"], "B");
    assert_eq!(b["clock"]["state"], "jumping", "{b}");
    assert_eq!(b["clock"]["jumps_back"], 1, "{b}");
    assert!(
        metrics(&r)
            .await
            .contains(r#"gridlock_radar_time_jumps_total{radar="B"} 1"#)
    );
    assert!(data_time().await >= before);
    // Nobody else's clock says so.
    for other in get_json(&r, "/api/v1/radars").await["radars"]
        .as_array()
        .unwrap()
        .iter()
        .filter(|x| x["id"] != "B")
    {
        assert_eq!(other["clock"]["jumps_back"], 0, "{other}");
    }
    r.stop().await;
}

/// A radar that falls silent: the run whose window holds none of its plots says
/// `insufficient_data` for it, and its estimate in force stays the last accepted one
/// (only an accepted estimate replaces it), marked by its run and age.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_silent_radars_estimate_stays_in_force_and_its_runs_say_insufficient_data() {
    let (_dir, _, out, cfg, r, first) = calibrated().await;
    // The same traffic again, a window and a bit later, without E.
    let shift = cfg.network.registration.window_s + 100.0;
    let e = cfg.network.radar_index("E").unwrap();
    let later: String = out
        .plots
        .iter()
        .filter(|p| p.radar.index() != e)
        .map(|p| {
            let mut p = p.clone();
            p.time_s += shift;
            p.to_json(&cfg.network) + "\n"
        })
        .collect();
    let n = later.lines().count() as u64;
    assert_eq!(post(&r, "/api/v1/plots", later).await.0, 202);
    let refs: String = out
        .references
        .iter()
        .map(|x| {
            let mut x = x.clone();
            x.time_s += shift;
            x.to_json(cfg.network.frame) + "\n"
        })
        .collect();
    assert_eq!(post(&r, "/api/v1/reference", refs).await.0, 202);
    wait_for_plots(&r, out.plots.len() as u64 + n).await;
    let second = run_now(&r).await;
    assert_eq!(second["run"]["accepted"], 4, "{second}");
    let of = |v: &Value, key: &str| {
        v[key]
            .as_array()
            .unwrap()
            .iter()
            .find(|x| x["radar"] == "E")
            .unwrap()
            .clone()
    };
    assert_eq!(
        of(&second, "results")["status"],
        "insufficient_data",
        "{second}"
    );
    let biases = get_json(&r, "/api/v1/biases").await;
    let in_force = of(&biases, "biases");
    assert_eq!(in_force["in_force"], true, "{in_force}");
    assert_eq!(in_force["status"], "accepted", "{in_force}");
    assert_eq!(in_force["run_id"], first["run"]["run_id"], "{in_force}");
    // The others are the new run's.
    for b in biases["biases"]
        .as_array()
        .unwrap()
        .iter()
        .filter(|b| b["radar"] != "E")
    {
        assert_eq!(b["run_id"], second["run"]["run_id"], "{b}");
    }
    r.stop().await;
}
