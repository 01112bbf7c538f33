//! The measured evidence behind docs/ESTIMATOR.md "Integrity of the references": each
//! reference fault over Monte Carlo runs, with and without the screening. Run with
//! `cargo run --release --example integrity -- --scenario five-radar --runs 20 [--joint]
//! [--anchors master] [--header]`.
//! A scenario that generates its network (`continental-25`) draws a new one each run
//! (its seed 9000 + run); `--rows R --cols C` resize it (a 100-radar grid: 10 by 10).
//!
//! Per fault case: runs; runs whose screening acted (latency taken off, aircraft
//! excluded or references withdrawn); of the runs with a fault (a share of few aircraft
//! may make none faulty), those where the faulty source was named (every faulty
//! aircraft some radar saw excluded, or the latency taken off within 5 % of the truth); runs
//! that also excluded an honest aircraft; accepted absolute parameters beyond 4.5 sigma
//! over all runs, screened and unscreened (`register` without the screening), and the
//! largest |z| of each.

use gridlock::config::{Anchors, Mode};
use gridlock::registration::{initial_priors, register, register_network};

mod support;
use support::{Protection, beyond, flag, scenario_of_run};

struct Case {
    label: &'static str,
    latency_s: f64,
    share: f64,
    offset_m: f64,
}

const CASES: [Case; 8] = [
    Case {
        label: "none",
        latency_s: 0.0,
        share: 0.0,
        offset_m: 0.0,
    },
    Case {
        label: "latency 0.5 s",
        latency_s: 0.5,
        share: 0.0,
        offset_m: 0.0,
    },
    Case {
        label: "latency 2 s",
        latency_s: 2.0,
        share: 0.0,
        offset_m: 0.0,
    },
    Case {
        label: "latency 20 s",
        latency_s: 20.0,
        share: 0.0,
        offset_m: 0.0,
    },
    Case {
        label: "10 % of aircraft 100 m off",
        latency_s: 0.0,
        share: 0.1,
        offset_m: 100.0,
    },
    Case {
        label: "10 % of aircraft 800 m off",
        latency_s: 0.0,
        share: 0.1,
        offset_m: 800.0,
    },
    Case {
        label: "5 % of aircraft 2 km off",
        latency_s: 0.0,
        share: 0.05,
        offset_m: 2000.0,
    },
    Case {
        label: "1 % of aircraft 800 m off",
        latency_s: 0.0,
        share: 0.01,
        offset_m: 800.0,
    },
];

fn main() {
    let name = flag("--scenario").unwrap_or_else(|| "five-radar".into());
    let runs: u64 = flag("--runs").and_then(|v| v.parse().ok()).unwrap_or(20);
    let mode = if std::env::args().any(|a| a == "--joint") {
        Mode::Joint
    } else {
        Mode::Sequential
    };
    let anchors = match flag("--anchors").as_deref() {
        Some("master") => Anchors::Master,
        _ => Anchors::Every,
    };
    // Run `run`'s fault-free scenario (a grid drawn anew each run), anchored as asked.
    let base_of = |run: u64| {
        let mut base = scenario_of_run(&name, run);
        base.config.network.registration.anchors = anchors;
        let reference = base
            .simulation
            .reference
            .as_mut()
            .expect("a scenario with references");
        if name == "five-radar" {
            reference.count = Some(12);
        }
        base
    };
    if std::env::args().any(|a| a == "--header") {
        println!(
            "| scenario | mode | anchors | fault | runs | acted | named | honest excluded | beyond 4.5σ screened (max \\|z\\|) | beyond 4.5σ unscreened (max \\|z\\|) | error beyond PL / protected (alarm, unmonitored) | median PL / 3σ |"
        );
        println!("|---|---|---|---|---|---|---|---|---|---|---|---|");
    }
    for case in &CASES {
        let (mut acted, mut named, mut faults, mut collateral) = (0, 0, 0, 0);
        let (mut screened_beyond, mut screened_max) = (0, 0.0_f64);
        let (mut plain_beyond, mut plain_max) = (0, 0.0_f64);
        let mut protection = Protection::default();
        for run in 0..runs {
            let mut s = base_of(run);
            let r = s.simulation.reference.as_mut().expect("references");
            (r.latency_s, r.faulty_share, r.faulty_offset_m) =
                (case.latency_s, case.share, case.offset_m);
            let out = s.run_seeded(9000 + run);
            let obs = out.observations(&s.config.network);
            let solution = register_network(
                &s.config.network,
                &obs,
                mode,
                None,
                &initial_priors(&s.config.network),
            );
            let i = &solution.integrity;
            acted +=
                usize::from(!i.excluded.is_empty() || i.latency_removed_s != 0.0 || i.withdrawn);
            // The faulty aircraft some radar saw (an aircraft no radar sees harms nothing and
            // cannot be tested).
            let seen = |name: &str| {
                obs.names
                    .iter()
                    .position(|n| &**n == name)
                    .is_some_and(|id| {
                        obs.radars
                            .iter()
                            .any(|r| r.by_target.get(id as u32).is_some_and(|g| g.len() >= 10))
                    })
            };
            let faulty: Vec<String> = out
                .truth
                .faulty_references
                .iter()
                .filter(|f| seen(f))
                .cloned()
                .collect();
            let faulty = &faulty;
            let excluded: Vec<&str> = i.excluded.iter().map(|e| e.target.as_str()).collect();
            let found = if case.latency_s > 0.0 {
                (i.latency_removed_s - case.latency_s).abs() <= 0.05 * case.latency_s
            } else {
                !faulty.is_empty() && faulty.iter().all(|f| excluded.contains(&f.as_str()))
            };
            let has_fault = case.latency_s > 0.0 || !faulty.is_empty();
            faults += usize::from(has_fault);
            named += usize::from(found);
            collateral += usize::from(excluded.iter().any(|e| !faulty.iter().any(|f| f == e)));
            if std::env::args().any(|a| a == "--verbose") {
                let missed: Vec<&String> = faulty
                    .iter()
                    .filter(|f| !excluded.contains(&f.as_str()))
                    .collect();
                eprintln!(
                    "{}: run {run}: tested {} excluded {} withdrawn {} removed {:.3} missed {missed:?}",
                    case.label,
                    i.tested_aircraft,
                    i.excluded.len(),
                    i.withdrawn,
                    i.latency_removed_s
                );
            }
            protection.add(&out, &solution);
            let (n, max) = beyond(&out, &solution);
            screened_beyond += n;
            screened_max = screened_max.max(max);
            let (n, max) = beyond(&out, &register(&s.config.network, &obs, mode, None));
            plain_beyond += n;
            plain_max = plain_max.max(max);
        }
        println!(
            "| {name} | {mode:?} | {anchors:?} | {} | {runs} | {acted} | {} | {collateral} | {screened_beyond} ({screened_max:.1}) | {plain_beyond} ({plain_max:.1}) | {} |",
            case.label,
            if faults == 0 {
                "–".to_string()
            } else {
                format!("{named} of {faults}")
            },
            protection.cell(),
        );
    }
}
