//! The network model the engine reads: the frame, the master, every radar's surveyed
//! site and noise, and the registration settings. The service's configuration holds one
//! (`config.network`) beside its own sections; the engine takes nothing else.

use serde::Deserialize;

use crate::domain::atmosphere::Atmosphere;
use crate::domain::params::BiasVector;
use crate::domain::params::ParamMask;
use crate::domain::{Corrections, RadarIdx};
use crate::geometry::{Frame, SiteGeometry};

/// How the network is adjusted.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize, serde::Serialize, utoipa::ToSchema)]
#[serde(rename_all = "lowercase")]
pub enum Mode {
    /// The seed's method: master first, then each slave against a registered neighbour.
    Sequential,
    /// Every radar from every overlapping pair in one weighted adjustment.
    Joint,
}

impl Mode {
    pub fn as_str(self) -> &'static str {
        match self {
            Mode::Sequential => "sequential",
            Mode::Joint => "joint",
        }
    }
}

impl std::str::FromStr for Mode {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        match s {
            "sequential" => Ok(Mode::Sequential),
            "joint" => Ok(Mode::Joint),
            other => Err(format!(
                "unknown mode {other:?} (expected sequential or joint)"
            )),
        }
    }
}

/// How pairs are weighted in the least squares objective.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize, serde::Serialize)]
#[serde(rename_all = "lowercase")]
pub enum Weighting {
    /// Each pair by the inverse of the sum of both position covariances (the default).
    Covariance,
    /// The seed's plain sum of squares, kept for comparison.
    Unweighted,
}

/// Which noise the solve weights a radar's plots by.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Deserialize, serde::Serialize)]
#[serde(rename_all = "lowercase")]
pub enum NoiseWeighting {
    /// The configured `range_sigma_m` and `azimuth_sigma_deg` (the default).
    #[default]
    Configured,
    /// The noise estimated from the residuals (variance components), iterated to
    /// convergence; the configured sigmas only start it.
    Estimated,
}

/// Which radars GPS/ADS-B reference data may calibrate.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Deserialize, serde::Serialize)]
#[serde(rename_all = "lowercase")]
pub enum Anchors {
    /// Every radar with enough reference pairs (the default): chains only fill the gaps.
    #[default]
    Every,
    /// The master only (the seed's method: every other radar through a chain).
    Master,
}

/// One radar of the network, validated.
#[derive(Debug, Clone)]
pub struct RadarConfig {
    pub id: String,
    /// Configured (surveyed) site, in the network's frame.
    pub site: SiteGeometry,
    pub range_sigma_m: f64,
    pub azimuth_sigma_rad: f64,
    /// Which bias parameters are estimated; the others are held at 0.
    pub estimate: ParamMask,
    /// Instrumented range, for display only.
    pub coverage_m: Option<f64>,
    /// ASTERIX data source identifier (I048/010, I034/010).
    pub sac_sic: Option<(u8, u8)>,
    /// Addresses ASTERIX for this radar may come from (empty: any).
    pub sources: Vec<std::net::IpAddr>,
    /// Weighting by configured or estimated noise (`[registration] noise` unless the
    /// radar overrides it).
    pub noise: NoiseWeighting,
    /// For the primary (PSR) channel of a radar configured with `[radar.psr]`: the radar
    /// whose pedestal it shares, and where its combined plots go. `None` for a radar.
    pub psr_of: Option<PsrChannel>,
}

/// The primary channel of a radar: its own range and azimuth biases on the site (and
/// clock) of the radar it belongs to.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct PsrChannel {
    pub radar: RadarIdx,
    /// Whether the radar's combined (PSR + SSR) plots are the primary's position rather
    /// than the secondary's (the default).
    pub combined: bool,
}

impl RadarConfig {
    /// Whether an estimate made under `earlier` still describes this radar: the same
    /// surveyed site, noise and ASTERIX source. A reload that moves any of them makes the
    /// radar's earlier estimates stale.
    pub fn same_geometry(&self, earlier: &RadarConfig) -> bool {
        self.site.origin == earlier.site.origin
            && self.range_sigma_m == earlier.range_sigma_m
            && self.azimuth_sigma_rad == earlier.azimuth_sigma_rad
            && self.sac_sic == earlier.sac_sic
    }
}

/// Registration tuning (`[registration]`; a missing key takes its default).
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct RegistrationConfig {
    /// Plots older than this, relative to the newest, are not used.
    pub window_s: f64,
    /// Longest gap the time alignment may interpolate across.
    pub max_gap_s: f64,
    /// Fewest inlier pairs for an estimate.
    pub min_pairs: usize,
    /// Outlier gate on a pair's squared Mahalanobis distance (2 degrees of freedom).
    pub gate_chi2: f64,
    /// Largest condition number of the scaled information matrix for acceptance.
    pub max_condition: f64,
    /// Largest chi²/dof for acceptance: beyond it the noise model does not hold.
    pub max_chi2_per_dof: f64,
    pub weighting: Weighting,
    /// The network's noise weighting; a `[[radar]]` may override it.
    pub noise: NoiseWeighting,
    /// Which radars the reference data calibrates.
    pub anchors: Anchors,
    /// Sequential mode: an anchored radar is calibrated on its references together with
    /// up to this many anchored neighbours, the best-covered ones (0: references alone).
    pub anchor_neighbours: usize,
    /// A parameter this many combined sigmas from its baseline is a bias change.
    pub bias_change_sigmas: f64,
    /// Association's 1σ position uncertainty of a radar without an accepted estimate:
    /// the raw biases the first gate must tolerate.
    pub association_sigma_m: f64,
    /// Background re-registration period of the service.
    pub interval_s: f64,
    /// Memory bound of the service's time-alignment buffer, in plots.
    pub buffer_max_plots: usize,
}

impl Default for RegistrationConfig {
    fn default() -> Self {
        RegistrationConfig {
            window_s: 900.0,
            max_gap_s: 12.0,
            min_pairs: 20,
            gate_chi2: 16.0,
            max_condition: 1.0e4,
            max_chi2_per_dof: 4.0,
            weighting: Weighting::Covariance,
            noise: NoiseWeighting::Configured,
            anchors: Anchors::Every,
            anchor_neighbours: 2,
            bias_change_sigmas: 5.0,
            association_sigma_m: 3000.0,
            interval_s: 10.0,
            buffer_max_plots: 2_000_000,
        }
    }
}

/// Mean earth radius.
const EARTH_RADIUS_M: f64 = 6_371_000.0;

/// The flat plane's own error at the radar where it is largest.
#[derive(Debug, Clone, PartialEq)]
pub struct FlatFrameError {
    pub radar: String,
    pub error_m: f64,
    /// The smallest configured range noise.
    pub noise_m: f64,
}

impl std::fmt::Display for FlatFrameError {
    fn fmt(&self, f: &mut std::fmt::Formatter) -> std::fmt::Result {
        write!(
            f,
            "the flat frame's own error reaches about {:.0} m at radar {} (earth curvature over its distance from the origin), more than the radars' {:.0} m noise: for real radars use frame = \"wgs84\" (data simulated in the plane are exact)",
            self.error_m, self.radar, self.noise_m
        )
    }
}

/// The network as the engine sees it.
#[derive(Debug, Clone)]
pub struct Network {
    pub frame: Frame,
    pub master: usize,
    pub mode: Mode,
    pub radars: Vec<RadarConfig>,
    pub registration: RegistrationConfig,
    /// The day's atmosphere: turns flight levels into heights.
    pub atmosphere: Atmosphere,
}

/// Where each radar's plots are registered by detection type: a table built once, for
/// the ingest's hot path.
#[derive(Debug, Clone, Default)]
pub struct Routes {
    /// Per radar: the entry of its PSR-only plots, and of its combined plots.
    entries: Vec<(RadarIdx, RadarIdx)>,
}

impl Routes {
    pub fn of(network: &Network) -> Routes {
        let entries = network
            .indexed_radars()
            .map(|(r, _)| match network.psr_channel(r) {
                None => (r, r),
                Some(c) => {
                    let combined = network.radar(c).psr_of.is_some_and(|p| p.combined);
                    (c, if combined { c } else { r })
                }
            })
            .collect();
        Routes { entries }
    }

    /// The entry a plot of radar `r` detected as `detection` is registered under: the
    /// radar's primary channel for its PSR-only plots (and its combined ones where the
    /// channel says so), the radar itself otherwise.
    pub fn route(&self, r: RadarIdx, detection: Option<crate::domain::Detection>) -> RadarIdx {
        use crate::domain::Detection;
        let Some(&(psr, combined)) = self.entries.get(r.index()) else {
            return r;
        };
        match detection {
            Some(Detection::Psr) => psr,
            Some(Detection::Combined) => combined,
            _ => r,
        }
    }
}

/// The reach assumed for a radar without `coverage_m`.
const ASSUMED_COVERAGE_M: f64 = 250_000.0;

impl Network {
    /// Every radar with its index, in config order.
    pub fn indexed_radars(&self) -> impl Iterator<Item = (RadarIdx, &RadarConfig)> {
        self.radars
            .iter()
            .enumerate()
            .map(|(i, r)| (RadarIdx(i), r))
    }

    /// One configured radar.
    pub fn radar(&self, r: RadarIdx) -> &RadarConfig {
        &self.radars[r.index()]
    }

    /// In the flat frame, the error of the plane itself where it is larger than the
    /// radars' noise. A radar at distance D from the plane's origin has its local
    /// horizontal tilted by D/R, which foreshortens its ranges by about ρ·D²/(2R²): an
    /// error that looks like data, with χ²/dof near 1 (docs/ESTIMATOR.md). Data simulated
    /// in the plane do not have it; real radars do.
    pub fn flat_frame_error(&self) -> Option<FlatFrameError> {
        if self.frame != Frame::Flat {
            return None;
        }
        let noise_m = self
            .radars
            .iter()
            .map(|r| r.range_sigma_m)
            .fold(f64::INFINITY, f64::min);
        self.radars
            .iter()
            .map(|r| {
                let d = r.site.origin.x.hypot(r.site.origin.y);
                let reach = r.coverage_m.unwrap_or(ASSUMED_COVERAGE_M);
                FlatFrameError {
                    radar: r.id.clone(),
                    error_m: reach * d * d / (2.0 * EARTH_RADIUS_M * EARTH_RADIUS_M),
                    noise_m,
                }
            })
            .max_by(|a, b| a.error_m.total_cmp(&b.error_m))
            .filter(|e| e.error_m > e.noise_m)
    }

    /// Index of a radar by id.
    pub fn radar_index(&self, id: &str) -> Option<usize> {
        self.radars.iter().position(|r| r.id == id)
    }

    /// The primary channel of radar `r`, where it has one configured.
    pub fn psr_channel(&self, r: RadarIdx) -> Option<RadarIdx> {
        self.radars
            .iter()
            .position(|c| c.psr_of.is_some_and(|p| p.radar == r))
            .map(RadarIdx)
    }

    /// The radar whose antenna an entry is: itself, or for a primary channel its radar.
    pub fn pedestal(&self, r: RadarIdx) -> RadarIdx {
        self.radar(r).psr_of.map_or(r, |p| p.radar)
    }

    /// The radars without their primary channels (which follow them, in config order):
    /// the network the main solve adjusts.
    pub fn radars_only(&self) -> usize {
        self.radars
            .iter()
            .take_while(|r| r.psr_of.is_none())
            .count()
    }

    /// The corrections of the network's entries from the bias in force of each (`None`:
    /// none): a primary channel without one of its own is corrected with its radar's,
    /// the set estimated from its secondary plots.
    pub fn corrections(&self, in_force: &[Option<BiasVector>]) -> Corrections {
        let bias = |r: usize| in_force.get(r).copied().flatten();
        Corrections {
            biases: self
                .indexed_radars()
                .map(|(r, rc)| {
                    bias(r.index())
                        .or_else(|| rc.psr_of.and_then(|p| bias(p.radar.index())))
                        .unwrap_or_else(BiasVector::zeros)
                })
                .collect(),
        }
    }

    /// This network without its primary channels: each radar one sensor, as a network
    /// without `[radar.psr]` is.
    pub fn without_channels(&self) -> Network {
        Network {
            radars: self.radars[..self.radars_only()].to_vec(),
            ..self.clone()
        }
    }
}

/// The small flat network the engine's unit tests share (the service's `config::fixture`
/// writes the same one as TOML): master `A` at the origin, further radars every 90 km
/// east, each with 50 m and 0.08° noise, default registration settings.
#[cfg(test)]
pub(crate) fn test_network(ids: &[&str], registration: RegistrationConfig) -> Network {
    let radars = ids
        .iter()
        .enumerate()
        .map(|(i, id)| RadarConfig {
            id: (*id).to_string(),
            site: SiteGeometry::flat(i as f64 * 90_000.0, 0.0),
            range_sigma_m: 50.0,
            azimuth_sigma_rad: 0.08f64.to_radians(),
            estimate: ParamMask::default(),
            coverage_m: None,
            sac_sic: None,
            sources: Vec::new(),
            noise: registration.noise,
            psr_of: None,
        })
        .collect();
    Network {
        frame: Frame::Flat,
        master: 0,
        mode: Mode::Sequential,
        radars,
        registration,
        atmosphere: Atmosphere::default(),
    }
}
