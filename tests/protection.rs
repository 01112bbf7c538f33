//! Protection levels (registration::integrity::protection) against the simulation's
//! truth: on fault-free networks every accepted estimate has one and its corrected
//! plots' error at the edge stays within it; a station's lie too small for the
//! disputed-target test is seen by its estimate's own separation tests and taken out;
//! a radar chained on one neighbour is checked by its own references, and
//! `unmonitored` without any.

mod common;

use std::path::Path;

use gridlock::config::{Anchors, Mode};
use gridlock::domain::Datum;
use gridlock::domain::params::BiasVector;
use gridlock::registration::integrity::{
    PROTECTION_FAULT_FREE, ProtectionLevel, ProtectionState, RadarExclusion, edge_error_m,
};
use gridlock::registration::{NetworkSolution, RadarEstimate, Status};
use gridlock::simulate::{Scenario, SimOutput};

fn five_radar(anchors: Anchors) -> Scenario {
    let mut s = Scenario::load(Path::new("config/scenarios/five-radar.toml")).unwrap();
    s.config.network.registration.anchors = anchors;
    s.simulation.reference.as_mut().unwrap().count = Some(12);
    s
}

fn protection(e: &RadarEstimate) -> Option<&ProtectionLevel> {
    e.integrity.as_ref()?.protection.as_ref()
}

/// The estimate's corrected plots' largest error at its level's range.
fn edge_error(out: &SimOutput, e: &RadarEstimate, range_m: f64) -> f64 {
    let mut error = BiasVector::zeros();
    for d in out.truth.compare(e) {
        error[d.param.slot()] = (d.estimate - d.truth) / d.param.to_edge();
    }
    edge_error_m(range_m, &error)
}

/// The shipped five-radar scenario (its few ADS-B aircraft: the lie's targets are most
/// of them) with `anchors`, B adding `lie_m` to its range on `share` of the aircraft
/// without references.
fn b_lies(anchors: Anchors, lie_m: f64, share: f64) -> Scenario {
    let mut s = Scenario::load(Path::new("config/scenarios/five-radar.toml")).unwrap();
    s.config.network.registration.anchors = anchors;
    let b = s.simulation.radar.iter_mut().find(|r| r.id == "B").unwrap();
    b.lie_range_m = lie_m;
    b.lie_share = share;
    s
}

/// Every accepted parameter within 4.5 sigma of the truth.
fn assert_within_sigma(out: &SimOutput, solution: &NetworkSolution, what: &str) {
    for e in solution
        .estimates
        .iter()
        .filter(|e| e.status == Status::Accepted)
    {
        for d in out.truth.compare(e) {
            assert!(d.normalized().abs() <= 4.5, "{what} {}: {d:?}", e.radar);
        }
    }
}

/// Checks every protected estimate against the truth; the number of them.
fn assert_bounded(out: &SimOutput, solution: &NetworkSolution, what: &str) -> usize {
    let k_fault_free = (-2.0 * PROTECTION_FAULT_FREE.ln()).sqrt();
    let mut protected = 0;
    for e in &solution.estimates {
        let Some(p) = protection(e) else {
            assert_ne!(
                e.status,
                Status::Accepted,
                "{what} {}: accepted unbounded",
                e.radar
            );
            continue;
        };
        match p.state {
            ProtectionState::Protected => {
                assert_eq!(e.status, Status::Accepted, "{what} {}", e.radar);
                assert_eq!(e.datum, Some(Datum::Absolute), "{what} {}", e.radar);
                let level = p.level_m.unwrap();
                assert!(
                    level >= k_fault_free * p.sigma_m,
                    "{what} {}: {p:?}",
                    e.radar
                );
                let error = edge_error(out, e, p.range_m);
                assert!(
                    error <= level,
                    "{what} {}: {error:.1} m beyond {p:?}",
                    e.radar
                );
                protected += 1;
            }
            ProtectionState::Alarm => {
                assert_ne!(
                    e.status,
                    Status::Accepted,
                    "{what} {}: alarm accepted",
                    e.radar
                );
                assert!(p.separation_chi2 > p.separation_limit, "{what} {p:?}");
                assert!(p.level_m.is_none() && p.source.is_some(), "{what} {p:?}");
            }
            ProtectionState::Unmonitored => {
                assert!(p.level_m.is_none() && p.source.is_some(), "{what} {p:?}");
            }
        }
    }
    protected
}

/// Fault-free, in both modes and both anchors settings: every accepted estimate has a
/// level, none raises an alarm, the errors are within their levels; with anchors on
/// every radar every estimate is protected.
#[test]
fn every_accepted_estimate_is_bounded_by_its_protection_level() {
    for (anchors, mode) in [
        (Anchors::Master, Mode::Sequential),
        (Anchors::Master, Mode::Joint),
        (Anchors::Every, Mode::Sequential),
        (Anchors::Every, Mode::Joint),
    ] {
        let s = five_radar(anchors);
        for seed in 9000..9003 {
            let out = s.run_seeded(seed);
            let solution = common::solve(&s, &out, mode);
            let what = format!("{anchors:?} {mode:?} seed {seed}");
            let protected = assert_bounded(&out, &solution, &what);
            for e in &solution.estimates {
                let p = protection(e);
                assert_eq!(e.status, Status::Accepted, "{what} {}", e.radar);
                assert_ne!(p.map(|p| p.state), Some(ProtectionState::Alarm), "{what}");
                assert!(p.unwrap().hypotheses >= 1, "{what} {p:?}");
            }
            if (anchors, mode) == (Anchors::Every, Mode::Sequential) || mode == Mode::Joint {
                assert_eq!(protected, solution.estimates.len(), "{what}");
            } else {
                assert!(protected >= 1, "{what}");
            }
        }
    }
}

/// With anchors on the master only, a radar chained on one neighbour rests on that
/// neighbour alone: its own GPS/ADS-B references, which it was not solved with, are
/// what checks it. With them the level holds; a radar without any is `unmonitored`.
#[test]
fn a_radar_chained_on_one_neighbour_is_checked_by_its_own_references() {
    let mut s = five_radar(Anchors::Master);
    let out = s.run_seeded(9000);
    let solution = common::solve(&s, &out, Mode::Sequential);
    assert_bounded(&out, &solution, "with references");
    let chained: Vec<&RadarEstimate> = solution
        .estimates
        .iter()
        .filter(|e| e.reference.as_deref() != Some(gridlock::registration::REFERENCE))
        .collect();
    assert_eq!(chained.len(), 4);
    let protected = chained
        .iter()
        .filter(|e| protection(e).unwrap().state == ProtectionState::Protected)
        .count();
    assert!(protected >= 3, "{protected} of 4 chained radars protected");
    // Without any references but the master's, nothing checks a chain.
    s.simulation.reference.as_mut().unwrap().count = Some(1);
    let out = s.run_seeded(9000);
    let solution = common::solve(&s, &out, Mode::Sequential);
    for e in &solution.estimates {
        let p = protection(e).unwrap();
        if e.reference.as_deref() != Some(gridlock::registration::REFERENCE)
            && p.state == ProtectionState::Unmonitored
        {
            assert_eq!(p.source, e.reference, "{}", e.radar);
        }
    }
    assert!(
        solution
            .estimates
            .iter()
            .any(|e| protection(e).unwrap().state == ProtectionState::Unmonitored),
        "a chain without references was monitored"
    );
}

/// Station B adds 50 m to its plots of the aircraft without references: too little for
/// its disputed-target test in most runs, enough to move its own estimate, and those
/// resting on it, beyond 4.5 of their sigmas. Its estimate's own tests see it (its
/// links together against its references with anchors on every radar, its references
/// against the neighbour it is chained on with anchors on the master): B is taken out
/// and no accepted parameter is beyond 4.5 sigma; every level holds.
#[test]
fn a_lie_too_small_for_the_disputed_test_is_seen_by_the_estimates_own_tests() {
    let mut by_alarm = 0;
    for anchors in [Anchors::Every, Anchors::Master] {
        let s = b_lies(anchors, 50.0, 1.0);
        for seed in 9000..9004 {
            let out = s.run_seeded(seed);
            let solution = common::solve(&s, &out, Mode::Sequential);
            let what = format!("{anchors:?} seed {seed}");
            assert_bounded(&out, &solution, &what);
            let b = solution.estimates.iter().find(|e| e.radar == "B").unwrap();
            let excluded = b.integrity.as_ref().and_then(|t| t.excluded);
            assert!(
                matches!(
                    excluded,
                    Some(RadarExclusion::Disputed | RadarExclusion::ProtectionAlarm)
                ),
                "{what}: {excluded:?}"
            );
            by_alarm += usize::from(excluded == Some(RadarExclusion::ProtectionAlarm));
            assert_within_sigma(&out, &solution, &what);
        }
    }
    assert!(by_alarm >= 1, "no run took B out by its own alarm");
}

/// In joint mode with anchors on every radar, B's 100 m lie about the aircraft without
/// references mostly passes its disputed-target test, but the other radars' separation
/// tests name B: it is taken out and the others are right.
#[test]
fn a_lie_the_disputed_test_misses_is_named_by_the_separation_tests() {
    let s = b_lies(Anchors::Every, 100.0, 1.0);
    let mut by_separation = 0;
    for seed in 9000..9004 {
        let out = s.run_seeded(seed);
        let solution = common::solve(&s, &out, Mode::Joint);
        let what = format!("seed {seed}");
        let b = solution.estimates.iter().find(|e| e.radar == "B").unwrap();
        let excluded = b.integrity.as_ref().and_then(|t| t.excluded);
        assert!(
            matches!(
                excluded,
                Some(RadarExclusion::Disputed | RadarExclusion::Separation)
            ),
            "{what}: {excluded:?}"
        );
        by_separation += usize::from(excluded == Some(RadarExclusion::Separation));
        assert_bounded(&out, &solution, &what);
        assert_within_sigma(&out, &solution, &what);
    }
    assert!(by_separation >= 1, "no run named B by the separation tests");
}

/// B lies 300 m about a quarter of the aircraft without references only: its plots are
/// not one sensor's, and it is taken out (by its disputed targets or its estimate's own
/// tests) with nothing accepted beyond 4.5 sigma, in both modes.
#[test]
fn a_lie_on_part_of_the_targets_is_taken_out() {
    let s = b_lies(Anchors::Master, 300.0, 0.25);
    for mode in [Mode::Sequential, Mode::Joint] {
        for seed in [9000, 9001] {
            let out = s.run_seeded(seed);
            let solution = common::solve(&s, &out, mode);
            let what = format!("{mode:?} seed {seed}");
            assert_bounded(&out, &solution, &what);
            let b = solution.estimates.iter().find(|e| e.radar == "B").unwrap();
            assert!(
                b.integrity.as_ref().and_then(|t| t.excluded).is_some(),
                "{what}: {:?}",
                b.integrity
            );
            assert_within_sigma(&out, &solution, &what);
        }
    }
}
