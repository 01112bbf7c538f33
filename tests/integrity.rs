//! Integrity of the references: faulty ADS-B aircraft and a late reference feed found,
//! named and kept out of the estimates (the engine on simulated networks; the service's
//! own tests send the same faults over HTTP, TCP and CAT021).

use std::path::Path;

use gridlock::config::{Anchors, Mode};
use gridlock::domain::Datum;
use gridlock::registration::integrity::Exclusion;
use gridlock::registration::{NetworkSolution, Status, initial_priors, register_network};
use gridlock::simulate::{Scenario, SimOutput};

/// The five-radar scenario with twelve ADS-B aircraft and the given reference faults.
fn five_radar(anchors: Anchors, latency_s: f64, faulty_share: f64, offset_m: f64) -> Scenario {
    let mut s = Scenario::load(Path::new("config/scenarios/five-radar.toml")).unwrap();
    s.config.registration.anchors = anchors;
    let r = s.simulation.reference.as_mut().unwrap();
    r.count = Some(12);
    r.latency_s = latency_s;
    r.faulty_share = faulty_share;
    r.faulty_offset_m = offset_m;
    s
}

fn solve(s: &Scenario, out: &SimOutput, mode: Mode) -> NetworkSolution {
    let obs = out.observations(&s.config);
    register_network(&s.config, &obs, mode, None, &initial_priors(&s.config))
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
            let solution = solve(&s, &out, mode);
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
            let solution = solve(&s, &out, mode);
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
            let solution = solve(&s, &out, mode);
            let i = &solution.integrity;
            let what = format!("{offset_m} m off, {anchors:?} {mode:?}");
            // Every fourth reference aircraft: the third, seventh and eleventh.
            let mut named: Vec<&str> = i.excluded.iter().map(|e| e.target.as_str()).collect();
            named.sort();
            assert_eq!(named, ["g3", "t3", "t7"], "{what}: {i:?}");
            assert!(
                i.excluded
                    .iter()
                    .all(|e| e.reason == Exclusion::Offset && e.statistic > e.threshold)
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
    let solution = solve(&s, &out, Mode::Sequential);
    let i = &solution.integrity;
    assert!(i.withdrawn, "{i:?}");
    assert!(i.excluded.len() > 6, "{i:?}");
    // No reference left: the master is uncalibrated, every other estimate relative to it.
    let master = &solution.estimates[s.config.master];
    assert_eq!(master.status, Status::Uncalibrated);
    assert!(
        solution
            .estimates
            .iter()
            .all(|e| e.datum != Some(Datum::Absolute))
    );
}
