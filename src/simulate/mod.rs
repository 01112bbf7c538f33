//! Simulator: turns a scenario (a network config plus a `[simulation]` table with each
//! radar's true biases, scan period and coverage, and the targets) into the plots a real
//! network would report, the GPS/ADS-B reference positions, and the truth.
//!
//! Plot times come from a rotating antenna: each scan, the beam passes the target's
//! true azimuth once. "measured = true + bias" everywhere, with Gaussian noise of the
//! radar's configured sigmas. Targets fly straight, turn at a constant rate, or replay
//! real ADS-B trajectories (see [`trajectory`]).

mod engine;
pub mod grid;
mod spec;
pub mod trajectory;

pub use engine::flat_equivalent;
use spec::default_seed;
pub use spec::{
    BiasChangeSpec, IdentitySpec, ReferenceSpec, SimAtmosphere, SimRadar, Simulation, TargetSpec,
    TrafficSpec, TrajectorySpec,
};

use std::path::Path;

use serde::{Deserialize, Serialize};

use crate::config::{Config, ConfigError};
use crate::domain::params::{NamedParams, Param};
use crate::domain::{Plot, ReferencePoint};
use crate::geometry::Frame;
use crate::registration::RadarEstimate;
use trajectory::Trajectory;

/// A scenario: the network config and how to simulate it.
#[derive(Debug, Clone)]
pub struct Scenario {
    pub config: Config,
    pub simulation: Simulation,
    /// Real trajectories, loaded when the scenario names a file.
    pub trajectories: Vec<Trajectory>,
    /// A generated network's configuration (`[simulation.grid]`) as TOML, without the
    /// simulation: what a service or `gridlock estimate` of its plots is given.
    pub generated_config: Option<String>,
}

/// What the simulator produced.
#[derive(Debug, Clone)]
pub struct SimOutput {
    /// Sorted by reported time, as a live network would deliver them.
    pub plots: Vec<Plot>,
    pub references: Vec<ReferencePoint>,
    pub truth: Truth,
}

impl SimOutput {
    /// The engine's input for these plots and references.
    pub fn observations(&self, config: &Config) -> crate::alignment::Observations {
        crate::alignment::Observations::collect(
            config,
            &self.plots,
            &self.references,
            config.registration.window_s,
        )
    }
}

/// The true biases, keyed by radar id.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct Truth {
    pub frame: Frame,
    pub master: String,
    pub radars: std::collections::BTreeMap<String, NamedParams>,
    pub targets: usize,
    pub plots: usize,
    pub references: usize,
    /// The reference aircraft made to report wrong positions (`faulty_share`).
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub faulty_references: Vec<String>,
}

/// One estimated parameter against the truth, edge units.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ParamError {
    pub param: Param,
    pub truth: f64,
    pub estimate: f64,
    pub sigma: f64,
}

impl ParamError {
    pub fn error(&self) -> f64 {
        self.estimate - self.truth
    }

    /// Error in units of the reported sigma; infinite when the sigma is missing or zero,
    /// so an estimated value with no stated uncertainty fails every truth check.
    pub fn normalized(&self) -> f64 {
        if self.sigma > 0.0 && self.sigma.is_finite() {
            self.error() / self.sigma
        } else {
            f64::INFINITY
        }
    }
}

impl Truth {
    /// The estimated parameters of one radar (those with values) against the absolute
    /// truth. A `relative` estimate is against the uncalibrated master's bias instead,
    /// so it agrees only where the master's truth is zero. A value without a sigma is
    /// compared with sigma 0 (never skipped): its normalised error is infinite.
    pub fn compare(&self, estimate: &RadarEstimate) -> Vec<ParamError> {
        let Some(truth) = self.radars.get(&estimate.radar) else {
            return Vec::new();
        };
        Param::ALL
            .into_iter()
            .filter_map(|p| {
                let value = estimate.params.get(p)?;
                Some(ParamError {
                    param: p,
                    truth: truth.get(p),
                    estimate: value,
                    sigma: estimate.sigma.get(p).unwrap_or(0.0),
                })
            })
            .collect()
    }
}

#[derive(Debug, thiserror::Error)]
pub enum SimError {
    #[error(transparent)]
    Config(#[from] ConfigError),
    #[error("{path}: {message}")]
    Scenario { path: String, message: String },
    #[error("trajectory file {path}: {message}")]
    Trajectory { path: String, message: String },
}

impl Scenario {
    /// Loads a scenario file; a relative trajectory path is taken from the current
    /// directory first, then from the scenario's own directory.
    pub fn load(path: &Path) -> Result<Scenario, SimError> {
        let text = std::fs::read_to_string(path).map_err(|e| SimError::Scenario {
            path: path.display().to_string(),
            message: e.to_string(),
        })?;
        Self::parse(&text, &path.display().to_string(), path.parent())
    }

    pub fn parse(text: &str, origin: &str, base: Option<&Path>) -> Result<Scenario, SimError> {
        let bad = |message: String| SimError::Scenario {
            path: origin.to_string(),
            message,
        };
        let mut table: toml::Table = text
            .parse()
            .map_err(|e: toml::de::Error| bad(e.to_string()))?;
        // A generated network is written into the scenario first, then read as any other.
        let grid = table
            .get("simulation")
            .and_then(|s| s.get("grid"))
            .cloned()
            .map(|g| {
                g.try_into::<grid::GridSpec>()
                    .map_err(|e| bad(format!("simulation.grid: {e}")))
            })
            .transpose()?;
        let expanded;
        let mut generated_config = None;
        let text = match grid {
            None => text,
            Some(grid) => {
                let sim = table.get("simulation");
                let number =
                    |key: &str| sim.and_then(|s| s.get(key)).and_then(toml::Value::as_float);
                let seed = sim
                    .and_then(|s| s.get("seed"))
                    .and_then(toml::Value::as_integer)
                    .map_or(default_seed(), |s| s as u64);
                let duration_s = number("duration_s").unwrap_or(0.0);
                grid.expand(&mut table, seed, duration_s).map_err(bad)?;
                expanded = toml::to_string(&table).map_err(|e| bad(e.to_string()))?;
                let mut network = table.clone();
                network.remove("simulation");
                let network = toml::to_string(&network).map_err(|e| bad(e.to_string()))?;
                generated_config = Some(format!(
                    "# Generated by gridlock simulate from {origin}'s [simulation.grid].\n{network}"
                ));
                expanded.as_str()
            }
        };
        let config = Config::from_toml_with_env(text, origin, std::iter::empty())?;
        let sim = table
            .remove("simulation")
            .ok_or_else(|| bad("missing [simulation] table".into()))?;
        let mut simulation: Simulation = sim
            .try_into()
            .map_err(|e: toml::de::Error| bad(format!("simulation: {e}")))?;
        if let Some(traffic) = &simulation.traffic {
            let ok = traffic.x_min_m <= traffic.x_max_m
                && traffic.y_min_m <= traffic.y_max_m
                && traffic.speed_mps > 0.0;
            if !ok {
                return Err(bad(
                    "simulation.traffic: the box needs min <= max and a positive speed".into(),
                ));
            }
            let generated = traffic.targets(simulation.seed);
            simulation.target.extend(generated);
        }
        for c in &simulation.change {
            if config.radar_index(&c.radar).is_none() {
                return Err(bad(format!(
                    "simulation.change radar {:?} is not a configured radar",
                    c.radar
                )));
            }
            if !(c.at_s.is_finite() && c.ramp_s.is_finite() && c.ramp_s >= 0.0) {
                return Err(bad(format!(
                    "simulation.change of {:?}: at_s and ramp_s (>= 0) must be numbers",
                    c.radar
                )));
            }
        }
        for r in &simulation.radar {
            if config.radar_index(&r.id).is_none() {
                return Err(bad(format!(
                    "simulation.radar {:?} is not a configured radar",
                    r.id
                )));
            }
            if !(r.scan_period_s > 0.0 && r.coverage_m > 0.0) {
                return Err(bad(format!(
                    "simulation.radar {:?}: scan_period_s and coverage_m must be positive",
                    r.id
                )));
            }
        }
        for c in &config.radars {
            if !simulation.radar.iter().any(|r| r.id == c.id) {
                return Err(bad(format!(
                    "radar {:?} has no [[simulation.radar]] entry",
                    c.id
                )));
            }
        }
        if simulation.duration_s.is_nan() || simulation.duration_s <= 0.0 {
            return Err(bad("simulation.duration_s must be positive".into()));
        }
        let trajectories = match &simulation.trajectories {
            None => Vec::new(),
            Some(spec) => {
                let direct = Path::new(&spec.file).to_path_buf();
                let file = if direct.exists() {
                    direct
                } else {
                    base.map(|b| b.join(&spec.file)).unwrap_or(direct)
                };
                trajectory::load(&file, spec.max_aircraft).map_err(|message| {
                    SimError::Trajectory {
                        path: file.display().to_string(),
                        message,
                    }
                })?
            }
        };
        Ok(Scenario {
            config,
            simulation,
            trajectories,
            generated_config,
        })
    }

    /// Simulation time span.
    pub fn span(&self) -> (f64, f64) {
        let start = match (&self.simulation.trajectories, self.trajectories.first()) {
            (Some(spec), Some(_)) => {
                self.trajectories
                    .iter()
                    .map(|t| t.start_s())
                    .fold(f64::INFINITY, f64::min)
                    + spec.skip_s
            }
            _ => self.simulation.start_time,
        };
        (start, start + self.simulation.duration_s)
    }

    /// Simulates with the scenario's seed.
    pub fn run(&self) -> SimOutput {
        self.run_seeded(self.simulation.seed)
    }

    /// Simulates with another seed (Monte Carlo).
    pub fn run_seeded(&self, seed: u64) -> SimOutput {
        engine::simulate(self, seed)
    }
}
