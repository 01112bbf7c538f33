//! The measured evidence behind docs/ESTIMATOR.md "Integrity of the radars": one radar's
//! clock drifting, or one station lying about the aircraft without references, over
//! Monte Carlo runs, with and without the screening. Run with
//! `cargo run --release --example radar_integrity -- --scenario five-radar --runs 20
//! [--joint] [--anchors every|master] [--header]` (anchors as the scenario says unless
//! given).
//! A scenario that generates its network (`continental-25`) draws a new one each run
//! (its seed 9000 + run); `--rows R --cols C` resize it (a 100-radar grid: 10 by 10).
//!
//! Per fault: runs; runs whose screening took a radar out; of the runs where the drift
//! harmed the unscreened estimate (moved some accepted parameter by more than 3 of its
//! sigmas from the same run's estimate without the drift), those where the drifting
//! radar was named (taken out for `clock_drift`; for a lie, `disputed`, `separation`
//! or `protection_alarm`); runs that
//! also took out an honest radar; accepted absolute parameters beyond 4.5 sigma over
//! all runs, screened and unscreened (`register` without the screening), and the
//! largest |z| of each; the drift measured on the drifting radar (median over runs).

use gridlock::config::{Anchors, Mode};
use gridlock::registration::integrity::{ProtectionState, RadarExclusion};
use gridlock::registration::{NetworkSolution, Status, initial_priors, register, register_network};

mod support;
use gridlock::simulate::Scenario;
use support::{Protection, beyond, flag, scenario_of_run};

/// The largest move, in sigmas, of an accepted parameter of `clean` in `faulty`.
fn effect(clean: &NetworkSolution, faulty: &NetworkSolution) -> f64 {
    let mut worst = 0.0_f64;
    for (c, f) in clean.estimates.iter().zip(&faulty.estimates) {
        if c.status != Status::Accepted || f.status != Status::Accepted {
            continue;
        }
        for p in gridlock::domain::params::Param::ALL {
            if let (Some(a), Some(b), Some(sigma)) =
                (c.params.get(p), f.params.get(p), c.sigma.get(p))
                && sigma > 0.0
            {
                worst = worst.max((b - a).abs() / sigma);
            }
        }
    }
    worst
}

/// One radar fault: a clock drift (on the radar in the middle of the list, C of five)
/// or a station's lie about the aircraft without references (on the second, B).
struct Case {
    drift_s_per_h: f64,
    lie_m: f64,
    /// The share of the aircraft without references the lie is on.
    lie_share: f64,
}

const CASES: [Case; 12] = [
    Case {
        drift_s_per_h: 0.0,
        lie_m: 0.0,
        lie_share: 1.0,
    },
    Case {
        drift_s_per_h: 0.5,
        lie_m: 0.0,
        lie_share: 1.0,
    },
    Case {
        drift_s_per_h: 1.0,
        lie_m: 0.0,
        lie_share: 1.0,
    },
    Case {
        drift_s_per_h: 2.0,
        lie_m: 0.0,
        lie_share: 1.0,
    },
    Case {
        drift_s_per_h: 3.0,
        lie_m: 0.0,
        lie_share: 1.0,
    },
    Case {
        drift_s_per_h: 5.0,
        lie_m: 0.0,
        lie_share: 1.0,
    },
    Case {
        drift_s_per_h: 0.0,
        lie_m: 50.0,
        lie_share: 1.0,
    },
    Case {
        drift_s_per_h: 0.0,
        lie_m: 100.0,
        lie_share: 1.0,
    },
    Case {
        drift_s_per_h: 0.0,
        lie_m: 300.0,
        lie_share: 1.0,
    },
    Case {
        drift_s_per_h: 0.0,
        lie_m: 500.0,
        lie_share: 1.0,
    },
    Case {
        drift_s_per_h: 0.0,
        lie_m: 100.0,
        lie_share: 0.5,
    },
    Case {
        drift_s_per_h: 0.0,
        lie_m: 300.0,
        lie_share: 0.25,
    },
];

/// Puts `case`'s fault into `s`: the radar at fault, the exclusions that name it, and
/// the row's label.
fn fault(case: &Case, s: &mut Scenario) -> (usize, &'static [RadarExclusion], String) {
    if case.lie_m > 0.0 {
        let v = 1;
        s.simulation.radar[v].lie_range_m = case.lie_m;
        s.simulation.radar[v].lie_share = case.lie_share;
        let part = if case.lie_share < 1.0 {
            format!(" on {:.0} % of them", 100.0 * case.lie_share)
        } else {
            String::new()
        };
        (
            v,
            &[
                RadarExclusion::Disputed,
                RadarExclusion::Separation,
                RadarExclusion::ProtectionAlarm,
            ],
            format!("{} lies {} m{part}", s.simulation.radar[v].id, case.lie_m),
        )
    } else {
        let v = s.simulation.radar.len() / 2;
        s.simulation.radar[v].clock_drift_s_per_h = case.drift_s_per_h;
        (
            v,
            &[RadarExclusion::ClockDrift],
            format!(
                "{} drifts {} s/h",
                s.simulation.radar[v].id, case.drift_s_per_h
            ),
        )
    }
}

fn main() {
    let name = flag("--scenario").unwrap_or_else(|| "five-radar".into());
    let runs: u64 = flag("--runs").and_then(|v| v.parse().ok()).unwrap_or(20);
    let mode = if std::env::args().any(|a| a == "--joint") {
        Mode::Joint
    } else {
        Mode::Sequential
    };
    let anchors_flag = flag("--anchors");
    // Run `run`'s fault-free scenario (a grid drawn anew each run), anchored as asked.
    let base_of = |run: u64| {
        let mut base = scenario_of_run(&name, run);
        match anchors_flag.as_deref() {
            Some("master") => base.config.network.registration.anchors = Anchors::Master,
            Some("every") => base.config.network.registration.anchors = Anchors::Every,
            _ => {}
        }
        base
    };
    let anchors = base_of(0).config.network.registration.anchors;
    if std::env::args().any(|a| a == "--header") {
        println!(
            "| scenario | mode | anchors | fault | runs | acted | harmed (>3σ unscreened) | named | honest excluded | beyond 4.5σ screened (max \\|z\\|) | beyond 4.5σ unscreened (max \\|z\\|) | measured drift s/h (median) | error beyond PL / protected (alarm, unmonitored) | median PL / 3σ |"
        );
        println!("|---|---|---|---|---|---|---|---|---|---|---|---|---|---|");
    }
    let only = flag("--only");
    for case in &CASES {
        let mut first = base_of(0);
        let (victim, reasons, label) = fault(case, &mut first);
        if only.as_ref().is_some_and(|o| !label.contains(o.as_str())) {
            continue;
        }
        let faulty = case.lie_m > 0.0 || case.drift_s_per_h > 0.0;
        let id = first.simulation.radar[victim].id.clone();
        let (mut acted, mut harmed, mut named, mut collateral) = (0, 0, 0, 0);
        let (mut screened_beyond, mut screened_max) = (0, 0.0_f64);
        let (mut plain_beyond, mut plain_max) = (0, 0.0_f64);
        let mut measured = Vec::new();
        let mut protection = Protection::default();
        for run in 0..runs {
            let base = base_of(run);
            let mut s = base.clone();
            fault(case, &mut s);
            let out = s.run_seeded(9000 + run);
            let clean_out = base.run_seeded(9000 + run);
            let clean = register(
                &base.config.network,
                &clean_out.observations(&base.config.network),
                mode,
                None,
            );
            let obs = out.observations(&s.config.network);
            let solution = register_network(
                &s.config.network,
                &obs,
                mode,
                None,
                &initial_priors(&s.config.network),
            );
            let taken: Vec<(&str, RadarExclusion)> = solution
                .estimates
                .iter()
                .filter_map(|e| Some((e.radar.as_str(), e.integrity.as_ref()?.excluded?)))
                .collect();
            acted += usize::from(!taken.is_empty());
            collateral += usize::from(taken.iter().any(|(r, _)| *r != id));
            let victim_est = solution.estimates.iter().find(|e| e.radar == id);
            if let Some(rate) = victim_est
                .and_then(|e| e.integrity.as_ref())
                .and_then(|t| t.clock_drift_s_per_h)
            {
                measured.push(rate);
            }
            let plain = register(&s.config.network, &obs, mode, None);
            let (n, max) = beyond(&out, &plain);
            plain_beyond += n;
            plain_max = plain_max.max(max);
            if faulty && effect(&clean, &plain) > 3.0 {
                harmed += 1;
                named += usize::from(reasons.iter().any(|x| taken.contains(&(id.as_str(), *x))));
            }
            protection.add(&out, &solution);
            let (n, max) = beyond(&out, &solution);
            screened_beyond += n;
            screened_max = screened_max.max(max);
            if std::env::args().any(|a| a == "--verbose") {
                let t = victim_est.and_then(|e| e.integrity.as_ref());
                eprintln!(
                    "{label}: run {run}: taken {taken:?} screened max |z| {max:.1} victim {t:?}"
                );
                for e in &solution.estimates {
                    if let Some(p) = e
                        .integrity
                        .as_ref()
                        .and_then(|t| t.protection.as_ref())
                        .filter(|p| p.state == ProtectionState::Alarm)
                    {
                        eprintln!("  alarm: {} {p:?}", e.radar);
                    }
                    for d in out.truth.compare(e) {
                        if e.status == Status::Accepted && d.normalized().abs() > 4.5 {
                            eprintln!(
                                "  beyond: {} {:?} z {:+.1} {:?}",
                                e.radar,
                                d.param,
                                d.normalized(),
                                e.integrity
                                    .as_ref()
                                    .and_then(|t| t.protection.as_ref())
                                    .map(|p| (
                                        p.state,
                                        p.source.clone(),
                                        p.separation_chi2,
                                        p.separation_limit
                                    ))
                            );
                        }
                    }
                }
            }
        }
        measured.sort_by(f64::total_cmp);
        let median = measured
            .get(measured.len() / 2)
            .map_or("–".into(), |m| format!("{m:+.2}"));
        println!(
            "| {name} | {mode:?} | {anchors:?} | {label} | {runs} | {acted} | {harmed} | {named} | {collateral} | {screened_beyond} ({screened_max:.1}) | {plain_beyond} ({plain_max:.1}) | {median} | {} |",
            protection.cell()
        );
    }
}
