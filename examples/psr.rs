//! The measured evidence behind docs/ESTIMATOR.md "Primary and secondary apart": a
//! network whose radars' primary (PSR) channels have biases of their own, registered
//! with the channels apart (`[radar.psr]`) and as one sensor per radar (the same plots,
//! the channels' configuration taken out), over Monte Carlo runs. Run with
//! `cargo run --release --example psr -- --runs 20 [--joint] [--header]`.
//!
//! Per radar and parameter set: accepted runs; the largest |z| of its parameters against
//! the truth (the secondary's set against the secondary's truth, the primary's against
//! the primary's) and how many are beyond 4.5 sigma; as one sensor, the same radar's
//! secondary parameters against the secondary's truth.

use std::collections::BTreeMap;

use gridlock::config::Mode;
use gridlock::network::Network;
use gridlock::registration::{RadarEstimate, Status, initial_priors, register_network};
use gridlock::simulate::SimOutput;

mod support;
use support::{flag, scenario};

/// Accepted runs, parameters beyond 4.5 sigma, and the largest |z| of one entry.
#[derive(Default)]
struct Tally {
    accepted: usize,
    /// Runs not accepted, by status.
    refused: BTreeMap<&'static str, usize>,
    beyond: usize,
    max_z: f64,
    /// Σ z² and how many, for the RMS z (about 1 when the sigmas are honest).
    sum_z2: f64,
    values: usize,
    /// Each accepted run's sigma of the range offset and azimuth offset (edge units).
    sigmas: Vec<(f64, f64)>,
}

impl Tally {
    fn add(&mut self, out: &SimOutput, truth_of: &str, e: &RadarEstimate) {
        if e.status != Status::Accepted {
            *self.refused.entry(e.status.as_str()).or_default() += 1;
            return;
        }
        self.accepted += 1;
        let Some(truth) = out.truth.radars.get(truth_of) else {
            return;
        };
        for p in gridlock::domain::Param::ALL {
            let (Some(v), Some(s)) = (e.params.get(p), e.sigma.get(p)) else {
                continue;
            };
            let z = ((v - truth.get(p)) / s).abs();
            self.beyond += usize::from(z > 4.5);
            self.max_z = self.max_z.max(z);
            self.sum_z2 += z * z;
            self.values += 1;
        }
        let sigma = |p| e.sigma.get(p).unwrap_or(f64::NAN);
        self.sigmas.push((
            sigma(gridlock::domain::Param::RangeOffset),
            sigma(gridlock::domain::Param::AzimuthOffset),
        ));
    }

    fn cell(&self, runs: u64) -> String {
        let refused: Vec<String> = self
            .refused
            .iter()
            .map(|(status, n)| format!("{n} {status}"))
            .collect();
        let accepted = if refused.is_empty() {
            format!("{}/{runs}", self.accepted)
        } else {
            format!("{}/{runs} ({})", self.accepted, refused.join(", "))
        };
        if self.sigmas.is_empty() {
            return format!("{accepted} | – | – | –");
        }
        let mean = |f: fn(&(f64, f64)) -> f64| {
            self.sigmas.iter().map(f).sum::<f64>() / self.sigmas.len() as f64
        };
        format!(
            "{accepted} | {} ({:.1}) | {:.2} | {:.1} m, {:.4}°",
            self.beyond,
            self.max_z,
            (self.sum_z2 / self.values.max(1) as f64).sqrt(),
            mean(|s| s.0),
            mean(|s| s.1)
        )
    }
}

/// The network without its primary channels, and the plots with every channel's plots
/// given back to its radar: the same data registered as one sensor per radar.
fn one_sensor(network: &Network, out: &SimOutput) -> (Network, SimOutput) {
    let radars = network.without_channels();
    let mut merged = out.clone();
    for p in &mut merged.plots {
        p.radar = network.pedestal(p.radar);
    }
    (radars, merged)
}

fn main() {
    let runs: u64 = flag("--runs").and_then(|v| v.parse().ok()).unwrap_or(20);
    let mode = if std::env::args().any(|a| a == "--joint") {
        Mode::Joint
    } else {
        Mode::Sequential
    };
    let s = scenario("psr");
    let network = &s.config.network;
    let mut apart: BTreeMap<String, Tally> = BTreeMap::new();
    let mut together: BTreeMap<String, Tally> = BTreeMap::new();
    for run in 0..runs {
        let out = s.run_seeded(7100 + run);
        let solution = register_network(
            network,
            &out.observations(network),
            mode,
            None,
            &initial_priors(network),
        );
        for e in &solution.estimates {
            apart
                .entry(e.radar.clone())
                .or_default()
                .add(&out, &e.radar, e);
        }
        let (radars, merged) = one_sensor(network, &out);
        let solution = register_network(
            &radars,
            &merged.observations(&radars),
            mode,
            None,
            &initial_priors(&radars),
        );
        for e in &solution.estimates {
            together
                .entry(e.radar.clone())
                .or_default()
                .add(&out, &e.radar, e);
        }
    }
    if std::env::args().any(|a| a == "--header") {
        println!(
            "| mode | entry | apart: accepted | apart: beyond 4.5σ (max \\|z\\|) | apart: RMS z | apart: mean σ range, azimuth | one sensor: accepted | one sensor: beyond 4.5σ (max \\|z\\|) | one sensor: RMS z | one sensor: mean σ range, azimuth |"
        );
        println!("|---|---|---|---|---|---|---|---|---|---|");
    }
    for (id, t) in &apart {
        let one = together
            .get(id)
            .map_or("– | – | – | –".to_string(), |t| t.cell(runs));
        println!("| {mode:?} | {id} | {} | {one} |", t.cell(runs));
    }
}
