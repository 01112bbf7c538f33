//! The simulator's engine: turns a network and a `[simulation]` table (each radar's true
//! biases, scan period and coverage, and the targets) into the plots a real network
//! would report, the GPS/ADS-B reference positions, and the truth.
//!
//! Plot times come from a rotating antenna: each scan, the beam passes the target's
//! true azimuth once. "measured = true + bias" everywhere, with Gaussian noise of the
//! radar's configured sigmas. Targets fly straight, turn at a constant rate, or replay
//! real ADS-B trajectories (see [`trajectory`]). Reading a scenario file is the
//! service crate's (`gridlock::simulate`).

mod engine;
mod spec;
pub mod trajectory;

pub use engine::flat_equivalent;
pub use spec::{
    BiasChangeSpec, IdentitySpec, ReferenceSpec, SimAtmosphere, SimRadar, Simulation, TargetSpec,
    TrafficSpec, TrajectorySpec, default_seed,
};

use serde::{Deserialize, Serialize};

use crate::domain::params::{NamedParams, Param};
use crate::domain::{Plot, ReferencePoint};
use crate::geometry::Frame;
use crate::network::Network;
use crate::registration::RadarEstimate;
use trajectory::Trajectory;

/// What one simulation runs on: the network, the simulator's table and the real
/// trajectories it replays.
#[derive(Debug, Clone, Copy)]
pub struct Setup<'a> {
    pub network: &'a Network,
    pub simulation: &'a Simulation,
    pub trajectories: &'a [Trajectory],
}

impl Setup<'_> {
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

    /// Simulates with `seed`.
    pub fn run(&self, seed: u64) -> SimOutput {
        engine::simulate(self, seed)
    }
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
    pub fn observations(&self, network: &Network) -> crate::alignment::Observations {
        crate::alignment::Observations::collect(
            network,
            &self.plots,
            &self.references,
            network.registration.window_s,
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
