//! Simulator: turns a scenario (a network config plus a `[simulation]` table with each
//! radar's true biases, scan period and coverage, and the targets) into the plots a real
//! network would report, the GPS/ADS-B reference positions, and the truth.
//!
//! Plot times come from a rotating antenna: each scan, the beam passes the target's
//! true azimuth once. "measured = true + bias" everywhere, with Gaussian noise of the
//! radar's configured sigmas. Targets fly straight, turn at a constant rate, or replay
//! real ADS-B trajectories (see [`trajectory`]).

pub mod grid;
pub mod trajectory;

use std::f64::consts::TAU;
use std::path::Path;

use nalgebra::Vector3;
use rand::{Rng, SeedableRng};
use rand_distr::{Distribution, Normal};
use serde::{Deserialize, Serialize};

use crate::config::{Config, ConfigError};
use crate::domain::params::{NamedParams, Param};
use crate::domain::{Plot, RadarIdx, ReferencePoint};
use crate::geometry::{Frame, Geodetic, geodetic_to_ecef};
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
    fn share(&self, dt_s: f64) -> f64 {
        if dt_s < self.at_s {
            0.0
        } else if self.ramp_s <= 0.0 {
            1.0
        } else {
            ((dt_s - self.at_s) / self.ramp_s).min(1.0)
        }
    }
}

fn default_seed() -> u64 {
    1
}
fn default_start() -> f64 {
    1_700_000_000.0
}
fn one() -> f64 {
    1.0
}
fn yes() -> bool {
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
    #[serde(flatten)]
    pub truth: NamedParams,
}

fn default_scan() -> f64 {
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

fn default_speed() -> f64 {
    230.0
}
fn default_traffic_turn() -> f64 {
    0.3
}

impl TrafficSpec {
    fn targets(&self, seed: u64) -> Vec<TargetSpec> {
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

fn straight() -> String {
    "straight".into()
}
fn default_alt() -> f64 {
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

fn default_max_aircraft() -> usize {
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
    fn fault_of(&self, k: usize) -> (f64, f64) {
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

fn default_ref_sigma() -> f64 {
    10.0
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
        simulate(self, seed)
    }
}

/// A moving target, true position in the common frame at a time.
enum Mover<'a> {
    Kinematic(&'a TargetSpec),
    Replay(&'a Trajectory),
}

struct Target<'a> {
    id: String,
    mover: Mover<'a>,
    span: (f64, f64),
}

impl Target<'_> {
    /// Common-frame position and ellipsoidal height at `t`, if the target flies then.
    fn at(&self, scenario: &Scenario, t: f64) -> Option<(Vector3<f64>, f64)> {
        if t < self.span.0 || t > self.span.1 {
            return None;
        }
        match &self.mover {
            Mover::Kinematic(spec) => {
                let dt = t - scenario.span().0 - spec.start_s;
                let h0 = spec.heading_deg.to_radians();
                let w = spec.turn_rate_deg_s.to_radians();
                let v = spec.speed_mps;
                let (e, n) = if spec.kind == "turning" && w.abs() > 1e-12 {
                    let h = h0 + w * dt;
                    (
                        spec.x_m + v / w * (h0.cos() - h.cos()),
                        spec.y_m + v / w * (h.sin() - h0.sin()),
                    )
                } else {
                    (spec.x_m + v * dt * h0.sin(), spec.y_m + v * dt * h0.cos())
                };
                Some((
                    plane_to_common(scenario, e, n, spec.altitude_m),
                    spec.altitude_m,
                ))
            }
            Mover::Replay(traj) => traj.at(t).map(|g| (geodetic_to_ecef(g), g.height_m)),
        }
    }
}

/// Scenario plane (east/north metres, height) to the common frame.
fn plane_to_common(s: &Scenario, east_m: f64, north_m: f64, height_m: f64) -> Vector3<f64> {
    match s.config.frame {
        Frame::Flat => Vector3::new(east_m, north_m, 0.0),
        Frame::Wgs84 => {
            let lat0 = s.simulation.origin_lat_deg.unwrap_or(0.0).to_radians();
            let lon0 = s.simulation.origin_lon_deg.unwrap_or(0.0).to_radians();
            let (m, n) = crate::geometry::radii_of_curvature(lat0);
            geodetic_to_ecef(Geodetic {
                lat_rad: lat0 + north_m / m,
                lon_rad: lon0 + east_m / (n * lat0.cos()),
                height_m,
            })
        }
    }
}

/// When scan `k` sees the target: the beam (at azimuth 0 at `scan0`) passes the target's
/// true azimuth once per scan; a few fixed-point steps follow the target's motion. In
/// synchronous mode the instant is the scan start itself. `None` as well when the first
/// step finds the target more than `out_of_reach_m` away: it cannot be in coverage at
/// the hit (what makes a continental network's simulation fast: most targets are far
/// from most radars).
#[allow(clippy::too_many_arguments)]
fn hit_time(
    s: &Scenario,
    target: &Target,
    site: &crate::geometry::SiteGeometry,
    site_offset: (f64, f64),
    period: f64,
    phase: f64,
    t_start: f64,
    k: i64,
    out_of_reach_m: f64,
) -> Option<(f64, Vector3<f64>, f64)> {
    if s.simulation.synchronous_period_s.is_some() {
        let t = t_start + k as f64 * period;
        return target.at(s, t).map(|(p, h)| (t, p, h));
    }
    let scan0 = t_start + k as f64 * period - phase / TAU * period;
    let mut t = scan0 + period / 2.0;
    for step in 0..4 {
        let (p, _) = target.at(s, t)?;
        let (range, az) = site.observe(site_offset.0, site_offset.1, &p);
        if step == 0 && range > out_of_reach_m {
            return None;
        }
        t = scan0 + az / TAU * period;
    }
    target.at(s, t).map(|(p, h)| (t, p, h))
}

fn simulate(s: &Scenario, seed: u64) -> SimOutput {
    let mut rng = rand::rngs::StdRng::seed_from_u64(seed);
    let (t_start, t_end) = s.span();
    let sim = &s.simulation;
    let mut targets: Vec<Target> = sim
        .target
        .iter()
        .map(|spec| Target {
            id: spec.id.clone(),
            mover: Mover::Kinematic(spec),
            span: (
                t_start + spec.start_s,
                spec.end_s.map_or(t_end, |e| t_start + e).min(t_end),
            ),
        })
        .collect();
    targets.extend(s.trajectories.iter().map(|tr| Target {
        id: tr.icao24.clone(),
        mover: Mover::Replay(tr),
        span: (tr.start_s().max(t_start), tr.end_s().min(t_end)),
    }));

    let unit = Normal::new(0.0, 1.0).expect("unit normal");
    // Identities from a stream of their own: the measurements stay those of the same
    // scenario with full identities.
    let ident = &sim.identity;
    let mut id_rng = rand::rngs::StdRng::seed_from_u64(seed ^ 0x1D_E471);
    let mode_s: Vec<bool> = targets
        .iter()
        .map(|_| id_rng.r#gen::<f64>() >= ident.without_mode_s)
        .collect();
    let per_code = ident.aircraft_per_code.max(1);
    let code_of =
        |ti: usize| crate::domain::Mode3A::new(((ti / per_code) * 7 + 0o1000) as u16 % 0o10000);
    let noise = if sim.noise { 1.0 } else { 0.0 };
    // The aircraft with GPS/ADS-B references: ADS-B needs a Mode S transponder, and
    // `count` is of the aircraft that have one.
    let referenced: Vec<bool> = match &sim.reference {
        None => vec![false; targets.len()],
        Some(spec) => {
            let equipped: Vec<usize> = (0..targets.len()).filter(|&i| mode_s[i]).collect();
            (0..targets.len())
                .map(|i| {
                    mode_s[i]
                        && match spec.count {
                            Some(n) => equipped.iter().position(|&e| e == i).is_some_and(|k| k < n),
                            None => {
                                spec.targets.is_empty()
                                    || spec.targets.iter().any(|t| *t == targets[i].id.as_ref())
                            }
                        }
                })
                .collect()
        }
    };
    let mut plots = Vec::new();
    let mut truth = std::collections::BTreeMap::new();
    for sr in &sim.radar {
        let radar = s.config.radar_index(&sr.id).expect("validated at load");
        let rc = &s.config.radars[radar];
        let b0 = sr.truth.to_internal();
        let changes: Vec<(&BiasChangeSpec, crate::domain::BiasVector)> = sim
            .change
            .iter()
            .filter(|c| c.radar == sr.id)
            .map(|c| (c, c.by.to_internal()))
            .collect();
        // The radar's bias at a true time.
        let bias_at = |t: f64| {
            changes
                .iter()
                .fold(b0, |b, (c, by)| b + by * c.share(t - t_start))
        };
        let b = b0;
        truth.insert(sr.id.clone(), sr.truth);
        let phase = rng.gen_range(0.0..TAU);
        let period = sim.synchronous_period_s.unwrap_or(sr.scan_period_s);
        let (east, north) = (b[Param::SiteEast.slot()], b[Param::SiteNorth.slot()]);
        let range_sigma_m = sr.range_sigma_m.unwrap_or(rc.range_sigma_m);
        let azimuth_sigma_rad = sr
            .azimuth_sigma_deg
            .map_or(rc.azimuth_sigma_rad, f64::to_radians);
        // How far the site moves with the bias changes, at most.
        let site_moves_m: f64 = changes
            .iter()
            .map(|(_, by)| by[Param::SiteEast.slot()].abs() + by[Param::SiteNorth.slot()].abs())
            .sum();
        for (ti, target) in targets.iter().enumerate() {
            // The hit is within a period of the first step's instant: a target farther
            // than the coverage plus what it flies in a period (and the site moves) is
            // out of coverage then too. The plane-to-ellipsoid mapping stretches the
            // east/north metres by less than two; a replayed trajectory has no bound.
            let out_of_reach_m = match (&target.mover, s.config.frame) {
                (Mover::Kinematic(spec), frame) => {
                    let stretch = if frame == Frame::Flat { 1.0 } else { 2.0 };
                    sr.coverage_m + stretch * spec.speed_mps.abs() * period + site_moves_m + 1.0
                }
                (Mover::Replay(_), _) => f64::INFINITY,
            };
            let first = ((target.span.0 - t_start) / period).floor() as i64 - 1;
            let last = ((target.span.1 - t_start) / period).ceil() as i64 + 1;
            for k in first.max(0)..=last {
                let Some((t, p, h)) = hit_time(
                    s,
                    target,
                    &rc.site,
                    (east, north),
                    period,
                    phase,
                    t_start,
                    k,
                    out_of_reach_m,
                ) else {
                    continue;
                };
                if t < t_start || t > t_end {
                    continue;
                }
                let b = bias_at(t);
                let (east, north) = (b[Param::SiteEast.slot()], b[Param::SiteNorth.slot()]);
                let (range, az) = rc.site.observe(east, north, &p);
                if range > sr.coverage_m || range < sr.min_range_m.max(1.0) {
                    continue;
                }
                if s.config.frame == Frame::Wgs84 && rc.site.elevation(&p) < 0.0 {
                    continue;
                }
                if sim.detection_probability < 1.0 && rng.r#gen::<f64>() > sim.detection_probability
                {
                    continue;
                }
                let lied = !referenced[ti]
                    && ((ti + 1) as f64 * sr.lie_share).floor()
                        > (ti as f64 * sr.lie_share).floor();
                let lie_m = if lied { sr.lie_range_m } else { 0.0 };
                let range_m = (1.0 + b[Param::RangeGain.slot()]) * range
                    + b[Param::RangeOffset.slot()]
                    + lie_m
                    + noise * range_sigma_m * unit.sample(&mut rng);
                let azimuth = (az
                    + b[Param::AzimuthOffset.slot()]
                    + noise * azimuth_sigma_rad * unit.sample(&mut rng))
                .rem_euclid(TAU);
                // Next to the site a negative range offset gives no plot, as no radar
                // reports a range at or below zero (the service refuses one).
                if range_m <= 0.0 {
                    continue;
                }
                let primary =
                    ident.primary_only > 0.0 && id_rng.r#gen::<f64>() < ident.primary_only;
                let height = match &sim.atmosphere {
                    Some(a) => crate::domain::Height::Pressure(a.truth.pressure_altitude_m(h)),
                    None => crate::domain::Height::Geometric(h),
                };
                plots.push(Plot {
                    radar: RadarIdx(radar),
                    time_s: t
                        + b[Param::TimeOffset.slot()]
                        + sr.clock_drift_s_per_h * (t - t_start) / 3600.0,
                    range_m,
                    azimuth_rad: if azimuth >= TAU { 0.0 } else { azimuth },
                    target: (mode_s[ti] && !primary).then(|| target.id.as_str().into()),
                    height: Some(height),
                    mode3a: if primary { None } else { code_of(ti) },
                    // Each radar numbers its tracks its own way.
                    track: ident
                        .track_numbers
                        .then_some((radar as u32 * 1013 + ti as u32 * 17 + 1) % 65_536),
                });
            }
        }
    }
    plots.sort_by(|a, b| a.time_s.total_cmp(&b.time_s));

    let mut references = Vec::new();
    let mut faulty_references = Vec::new();
    if let Some(spec) = &sim.reference {
        for (k, (_, target)) in targets
            .iter()
            .enumerate()
            .filter(|(i, _)| referenced[*i])
            .enumerate()
        {
            let (fault_e, fault_n) = spec.fault_of(k);
            if (fault_e, fault_n) != (0.0, 0.0) {
                faulty_references.push(target.id.to_string());
            }
            let mut t = target.span.0;
            while t <= target.span.1 {
                if let Some((p, h)) = target.at(s, t) {
                    let de = noise * spec.sigma_m * unit.sample(&mut rng) + fault_e;
                    let dn = noise * spec.sigma_m * unit.sample(&mut rng) + fault_n;
                    let position = match s.config.frame {
                        Frame::Flat => p + Vector3::new(de, dn, 0.0),
                        Frame::Wgs84 => {
                            let g = crate::geometry::ecef_to_geodetic(&p);
                            let basis = crate::geometry::enu_basis(g.lat_rad, g.lon_rad);
                            let moved = p + basis.column(0) * de + basis.column(1) * dn;
                            let mg = crate::geometry::ecef_to_geodetic(&moved);
                            geodetic_to_ecef(Geodetic { height_m: h, ..mg })
                        }
                    };
                    let baro_offset_m = sim
                        .atmosphere
                        .as_ref()
                        .filter(|a| a.adsb_baro)
                        .map(|a| h - a.truth.pressure_altitude_m(h));
                    references.push(ReferencePoint {
                        time_s: t + spec.latency_s,
                        target: target.id.as_str().into(),
                        position,
                        sigma_m: spec.sigma_m,
                        baro_offset_m,
                        shortfall: None,
                    });
                }
                t += spec.period_s;
            }
        }
        references.sort_by(|a, b| a.time_s.total_cmp(&b.time_s));
    }

    let truth = Truth {
        frame: s.config.frame,
        master: s.config.radars[s.config.master].id.clone(),
        radars: truth,
        targets: targets.len(),
        plots: plots.len(),
        references: references.len(),
        faulty_references,
    };
    SimOutput {
        plots,
        references,
        truth,
    }
}

/// The seed's flat plane for a wgs84 network: sites and reference positions projected
/// onto the tangent plane at the sites' centroid, plots unchanged (slant range taken as
/// plane range). Shows what the flat approximation costs at long baselines.
pub fn flat_equivalent(config: &Config, output: &SimOutput) -> (Config, SimOutput) {
    let centroid = config
        .radars
        .iter()
        .map(|r| r.site.origin)
        .sum::<Vector3<f64>>()
        / config.radars.len() as f64;
    let g = crate::geometry::ecef_to_geodetic(&centroid);
    let plane = crate::geometry::SiteGeometry::geodetic(g.lat_rad, g.lon_rad, 0.0);
    let project = |p: &Vector3<f64>| {
        let (x, y) = plane.to_tangent_plane(p);
        Vector3::new(x, y, 0.0)
    };
    let mut flat = config.clone();
    flat.frame = Frame::Flat;
    for r in &mut flat.radars {
        let p = project(&r.site.origin);
        r.site = crate::geometry::SiteGeometry::flat(p.x, p.y);
    }
    let mut out = output.clone();
    for r in &mut out.references {
        r.position = project(&r.position);
    }
    (flat, out)
}
