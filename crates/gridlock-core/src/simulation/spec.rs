//! The `[simulation]` table as written: each radar's true biases, scan and coverage, the
//! targets and traffic, the references and their faults, identities and bias changes.

use rand::{Rng, SeedableRng};
use serde::Deserialize;

use crate::domain::params::NamedParams;

#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Simulation {
    #[serde(default = "default_seed")]
    pub seed: u64,
    #[serde(default = "default_start")]
    pub start_time: f64,
    pub duration_s: f64,
    #[serde(default = "one")]
    pub detection_probability: f64,
    /// Noise on (false gives exact measurements: the estimator's noise-free test).
    #[serde(default = "yes")]
    pub noise: bool,
    /// When set, every radar measures every target at the same instants, every this many
    /// seconds (the seed's idealised case), instead of when its antenna passes.
    pub synchronous_period_s: Option<f64>,
    /// Origin of the target plane in the wgs84 frame.
    pub origin_lat_deg: Option<f64>,
    pub origin_lon_deg: Option<f64>,
    #[serde(default)]
    pub radar: Vec<SimRadar>,
    #[serde(default)]
    pub target: Vec<TargetSpec>,
    /// Generated traffic: many aircraft circling over an area (a scale scenario).
    pub traffic: Option<TrafficSpec>,
    pub trajectories: Option<TrajectorySpec>,
    pub reference: Option<ReferenceSpec>,
    /// Bias changes during the scenario.
    #[serde(default)]
    pub change: Vec<BiasChangeSpec>,
    /// What identities the plots carry.
    #[serde(default)]
    pub identity: IdentitySpec,
    /// The day's true atmosphere, when radars report flight levels.
    pub atmosphere: Option<SimAtmosphere>,
}

/// How plots identify their aircraft (`[simulation.identity]`). By default every plot
/// carries its aircraft's Mode S address.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct IdentitySpec {
    /// Share of aircraft without a Mode S address: their plots carry a Mode 3/A code.
    pub without_mode_s: f64,
    /// Share of plots that are primary only: no address, no code.
    pub primary_only: f64,
    /// Share of aircraft without a transponder (at most `without_mode_s`): every plot of
    /// theirs is primary only.
    pub primary_aircraft: f64,
    /// Aircraft sharing each Mode 3/A code.
    pub aircraft_per_code: usize,
    /// Plots carry their radar's own track number (different numbers on each radar).
    pub track_numbers: bool,
}

impl Default for IdentitySpec {
    fn default() -> Self {
        IdentitySpec {
            without_mode_s: 0.0,
            primary_only: 0.0,
            primary_aircraft: 0.0,
            aircraft_per_code: 1,
            track_numbers: true,
        }
    }
}

/// The true atmosphere of the simulated day (`[simulation.atmosphere]`): radars report
/// the pressure altitude an altimeter would read in it.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SimAtmosphere {
    #[serde(flatten)]
    pub truth: crate::domain::atmosphere::Atmosphere,
    /// References (CAT021) carry the pressure altitude too.
    #[serde(default = "yes")]
    pub adsb_baro: bool,
}

/// A radar's bias stepping (or ramping) by the given amounts during the scenario.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct BiasChangeSpec {
    pub radar: String,
    /// Offset from the scenario start at which the change begins.
    pub at_s: f64,
    /// Over how long it ramps in; 0 is a step.
    #[serde(default)]
    pub ramp_s: f64,
    /// The change of each parameter (added to the radar's truth).
    #[serde(flatten)]
    pub by: NamedParams,
}

impl BiasChangeSpec {
    /// The share of the change in force at offset `dt_s` from the scenario start.
    pub(super) fn share(&self, dt_s: f64) -> f64 {
        if dt_s < self.at_s {
            0.0
        } else if self.ramp_s <= 0.0 {
            1.0
        } else {
            ((dt_s - self.at_s) / self.ramp_s).min(1.0)
        }
    }
}

pub fn default_seed() -> u64 {
    1
}

pub(super) fn default_start() -> f64 {
    1_700_000_000.0
}

pub(super) fn one() -> f64 {
    1.0
}

pub(super) fn yes() -> bool {
    true
}

/// A radar's simulated behaviour and true biases.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SimRadar {
    pub id: String,
    #[serde(default = "default_scan")]
    pub scan_period_s: f64,
    pub coverage_m: f64,
    #[serde(default)]
    pub min_range_m: f64,
    /// The radar's true noise, when it differs from what the network configures (to
    /// test estimating it); the configured sigmas otherwise.
    pub range_sigma_m: Option<f64>,
    pub azimuth_sigma_deg: Option<f64>,
    /// The radar's clock drift from the scenario's start, seconds an hour (positive: it
    /// gains): its plots are stamped later and later than their true times.
    #[serde(default)]
    pub clock_drift_s_per_h: f64,
    /// A station that lies: metres added to the range of its plots of the aircraft
    /// without GPS/ADS-B references (those no reference can check)…
    #[serde(default)]
    pub lie_range_m: f64,
    /// …of this share of them (every n-th of them, n = 1 / share).
    #[serde(default = "one")]
    pub lie_share: f64,
    /// `[simulation.radar.psr]`: its primary channel apart from its secondary.
    pub psr: Option<SimPsr>,
    #[serde(flatten)]
    pub truth: NamedParams,
}

/// A radar's primary (PSR) channel as simulated: the share of the radar's plots its
/// secondary misses (PSR-only), with the primary's own range and azimuth biases; its
/// site and clock are the radar's. A PSR-only plot keeps the simulator's target id (the
/// track it continues) and has no Mode 3/A code.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SimPsr {
    pub share: f64,
    #[serde(default)]
    pub range_offset_m: f64,
    #[serde(default)]
    pub azimuth_offset_deg: f64,
    #[serde(default)]
    pub range_gain: f64,
    /// The primary's true noise; the channel's configured sigmas (or the radar's where
    /// the network has no channel) otherwise.
    pub range_sigma_m: Option<f64>,
    pub azimuth_sigma_deg: Option<f64>,
}

impl SimPsr {
    /// The primary's true bias on the radar's `bias`: its own range and azimuth terms,
    /// the radar's site and clock.
    pub fn bias_on(&self, radar: &NamedParams) -> NamedParams {
        NamedParams {
            range_offset_m: self.range_offset_m,
            azimuth_offset_deg: self.azimuth_offset_deg,
            range_gain: self.range_gain,
            ..*radar
        }
    }
}

pub(super) fn default_scan() -> f64 {
    4.0
}

/// A synthetic target in the scenario plane (flat frame: x/y; wgs84: east/north of the
/// origin).
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TargetSpec {
    pub id: String,
    #[serde(default = "straight")]
    pub kind: String,
    pub x_m: f64,
    pub y_m: f64,
    pub heading_deg: f64,
    pub speed_mps: f64,
    #[serde(default = "default_alt")]
    pub altitude_m: f64,
    #[serde(default)]
    pub turn_rate_deg_s: f64,
    /// Offsets from the scenario start during which the target flies.
    #[serde(default)]
    pub start_s: f64,
    pub end_s: Option<f64>,
}

/// `[simulation.traffic]`: `aircraft` targets named `a0`, `a1`, …, placed uniformly
/// over the box (plane coordinates, as [`TargetSpec`]) with a uniform heading, flying
/// constant-rate turns so the density over the area stays the same for any duration.
/// Seeded by `simulation.seed`: the same scenario gives the same traffic.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TrafficSpec {
    pub aircraft: usize,
    pub x_min_m: f64,
    pub x_max_m: f64,
    pub y_min_m: f64,
    pub y_max_m: f64,
    #[serde(default = "default_speed")]
    pub speed_mps: f64,
    #[serde(default = "default_traffic_turn")]
    pub turn_rate_deg_s: f64,
}

pub(super) fn default_speed() -> f64 {
    230.0
}

pub(super) fn default_traffic_turn() -> f64 {
    0.3
}

impl TrafficSpec {
    pub fn targets(&self, seed: u64) -> Vec<TargetSpec> {
        let mut rng = rand::rngs::StdRng::seed_from_u64(seed ^ 0x0074_7261_6666_6963);
        (0..self.aircraft)
            .map(|i| TargetSpec {
                id: format!("a{i}"),
                kind: "turning".into(),
                x_m: rng.gen_range(self.x_min_m..=self.x_max_m),
                y_m: rng.gen_range(self.y_min_m..=self.y_max_m),
                heading_deg: rng.gen_range(0.0..360.0),
                speed_mps: self.speed_mps,
                altitude_m: rng.gen_range(3000.0..12000.0),
                // Half turn left, half right.
                turn_rate_deg_s: if i % 2 == 0 {
                    self.turn_rate_deg_s
                } else {
                    -self.turn_rate_deg_s
                },
                start_s: 0.0,
                end_s: None,
            })
            .collect()
    }
}

pub(super) fn straight() -> String {
    "straight".into()
}

pub(super) fn default_alt() -> f64 {
    9000.0
}

/// Replay of real ADS-B flights.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TrajectorySpec {
    pub file: String,
    #[serde(default = "default_max_aircraft")]
    pub max_aircraft: usize,
    /// Skip this long after the first sample of the file.
    #[serde(default)]
    pub skip_s: f64,
}

pub(super) fn default_max_aircraft() -> usize {
    80
}

/// Which targets report GPS/ADS-B positions.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ReferenceSpec {
    /// Target ids; empty means every target.
    #[serde(default)]
    pub targets: Vec<String>,
    /// Or the first `count` targets.
    pub count: Option<usize>,
    #[serde(default = "one")]
    pub period_s: f64,
    #[serde(default = "default_ref_sigma")]
    pub sigma_m: f64,
    /// A fault: every reference stamped this much late (its time of reception).
    #[serde(default)]
    pub latency_s: f64,
    /// A fault: this share of the reference aircraft (every n-th, n = 1 / share) report
    /// positions `faulty_offset_m` off, each in its own direction, with the nominal sigma.
    #[serde(default)]
    pub faulty_share: f64,
    #[serde(default)]
    pub faulty_offset_m: f64,
}

impl ReferenceSpec {
    /// The offset (east, north) of the `k`-th reference aircraft's positions: zero but
    /// for the faulty ones, whose directions are spread by the golden angle.
    pub(super) fn fault_of(&self, k: usize) -> (f64, f64) {
        if self.faulty_share <= 0.0 {
            return (0.0, 0.0);
        }
        let every = (1.0 / self.faulty_share).round().max(1.0) as usize;
        if k % every != every / 2 {
            return (0.0, 0.0);
        }
        let angle = k as f64 * 2.399_963_229_728_653;
        (
            self.faulty_offset_m * angle.cos(),
            self.faulty_offset_m * angle.sin(),
        )
    }
}

pub(super) fn default_ref_sigma() -> f64 {
    10.0
}
