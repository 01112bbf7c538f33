//! What the Monte Carlo examples share: their flags and their measures of an estimate
//! against the simulation's truth.

// Each example and tests/claims.rs use a part of what is shared here.
#![allow(dead_code)]

pub mod changes;
pub mod realism;

use gridlock::domain::Datum;
use gridlock::domain::params::BiasVector;
use gridlock::registration::integrity::{ProtectionState, edge_error_m};
use gridlock::registration::{NetworkSolution, Status};
use gridlock::simulate::{Scenario, SimOutput};

/// A shipped scenario by name (`config/scenarios/NAME.toml`).
pub fn scenario(name: &str) -> Scenario {
    Scenario::load(std::path::Path::new(&format!(
        "config/scenarios/{name}.toml"
    )))
    .expect("scenario")
}

/// The scenario of Monte Carlo run `run`: the shipped file `name`, and where it
/// generates its network (`[simulation.grid]`) a new network each run (its seed
/// 9000 + run), resized by `--rows`/`--cols` where given. Other scenarios are the same
/// every run; their seeds vary the noise (`run_seeded`).
pub fn scenario_of_run(name: &str, run: u64) -> Scenario {
    let path = format!("config/scenarios/{name}.toml");
    let text = std::fs::read_to_string(&path).expect("scenario file");
    let mut table: toml::Table = text.parse().expect("scenario TOML");
    let sim = table["simulation"].as_table_mut().expect("[simulation]");
    let Some(grid) = sim.get_mut("grid").and_then(|g| g.as_table_mut()) else {
        return scenario(name);
    };
    for key in ["rows", "cols"] {
        if let Some(n) = flag(&format!("--{key}")).and_then(|v| v.parse::<i64>().ok()) {
            grid.insert(key.into(), toml::Value::Integer(n));
        }
    }
    sim.insert("seed".into(), toml::Value::Integer(9000 + run as i64));
    let text = toml::to_string(&table).expect("scenario TOML");
    Scenario::parse(&text, &path, std::path::Path::new(&path).parent()).expect("scenario")
}

pub fn flag(name: &str) -> Option<String> {
    std::env::args().skip_while(|a| a != name).nth(1)
}

/// Accepted absolute parameters beyond 4.5 sigma, and the largest |z|.
pub fn beyond(out: &SimOutput, solution: &NetworkSolution) -> (usize, f64) {
    let z: Vec<f64> = solution
        .estimates
        .iter()
        .filter(|e| e.status == Status::Accepted && e.datum == Some(Datum::Absolute))
        .flat_map(|e| out.truth.compare(e))
        .map(|e| e.normalized().abs())
        .collect();
    (
        z.iter().filter(|z| **z > 4.5).count(),
        z.iter().copied().fold(0.0, f64::max),
    )
}

/// The protection levels of one run against the truth.
#[derive(Default)]
pub struct Protection {
    /// Accepted absolute estimates with a level, and those whose corrected plots' error
    /// at the edge exceeded it.
    pub protected: usize,
    pub exceeded: usize,
    /// Estimates whose separation test raised the alarm (taken out of `accepted` by
    /// it), and accepted absolute ones without a level: unmonitored.
    pub alarms: usize,
    pub unmonitored: usize,
    /// Each protected estimate's level over its fault-free three sigmas at the edge.
    pub ratios: Vec<f64>,
}

impl Protection {
    pub fn add(&mut self, out: &SimOutput, solution: &NetworkSolution) {
        for e in &solution.estimates {
            let Some(p) = e.integrity.as_ref().and_then(|t| t.protection.as_ref()) else {
                continue;
            };
            if p.state == ProtectionState::Alarm {
                self.alarms += 1;
                continue;
            }
            if e.status != Status::Accepted || e.datum != Some(Datum::Absolute) {
                continue;
            }
            match (p.state, p.level_m) {
                (ProtectionState::Protected, Some(level)) => {
                    let mut error = BiasVector::zeros();
                    for d in out.truth.compare(e) {
                        error[d.param.slot()] = (d.estimate - d.truth) / d.param.to_edge();
                    }
                    self.protected += 1;
                    self.exceeded += usize::from(edge_error_m(p.range_m, &error) > level);
                    self.ratios.push(level / (3.0 * p.sigma_m));
                }
                _ => self.unmonitored += 1,
            }
        }
    }

    /// `exceeded/protected (alarms, unmonitored) median ratio`.
    pub fn cell(&mut self) -> String {
        self.ratios.sort_by(f64::total_cmp);
        let median = self
            .ratios
            .get(self.ratios.len() / 2)
            .map_or("–".into(), |m| format!("{m:.1}"));
        format!(
            "{}/{} ({}, {}) | {median}",
            self.exceeded, self.protected, self.alarms, self.unmonitored
        )
    }
}
