//! Domain types shared by every layer: a validated plot and reference position, the
//! bias parameters of a radar, and the corrections in force. Nothing here knows about
//! transport, storage or tasks.

pub mod params;

use nalgebra::Vector3;

pub use params::{
    BiasCovariance, BiasVector, Datum, NamedParams, NoiseFigures, Param, ParamMask, ParamValues,
};

/// A radar's position in the configured list: what every per-radar table is indexed by.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash)]
pub struct RadarIdx(pub usize);

impl RadarIdx {
    pub fn index(self) -> usize {
        self.0
    }

    /// Every index of `n` radars, in order.
    pub fn all(n: usize) -> impl Iterator<Item = RadarIdx> {
        (0..n).map(RadarIdx)
    }
}

/// A validated radar plot.
#[derive(Debug, Clone, PartialEq)]
pub struct Plot {
    /// Which of the configured radars.
    pub radar: RadarIdx,
    /// Reported time, seconds since the UNIX epoch.
    pub time_s: f64,
    /// Measured slant range.
    pub range_m: f64,
    /// Measured azimuth, clockwise from north.
    pub azimuth_rad: f64,
    /// Identity shared by all radars (Mode S address or simulator id).
    pub target: Option<Box<str>>,
    /// Target height above the WGS84 ellipsoid.
    pub altitude_m: Option<f64>,
    /// The station's own track number.
    pub track: Option<u32>,
}

/// A validated GPS / ADS-B reference position.
#[derive(Debug, Clone, PartialEq)]
pub struct ReferencePoint {
    pub time_s: f64,
    pub target: Box<str>,
    /// Common-frame position.
    pub position: Vector3<f64>,
    pub sigma_m: f64,
}

/// The correction applied to each radar's plots, in config order: the bias of its
/// accepted estimate in force, zero where there is none.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Corrections {
    pub biases: Vec<BiasVector>,
}

impl Corrections {
    /// No correction for `n` radars.
    pub fn zeros(n: usize) -> Corrections {
        Corrections {
            biases: vec![BiasVector::zeros(); n],
        }
    }

    /// One correction per radar for `n` radars (zero for radars added since the run).
    pub fn padded(&self, n: usize) -> Vec<BiasVector> {
        RadarIdx::all(n).map(|r| self.of(r)).collect()
    }

    /// The correction of one radar (zero for a radar added after the last run).
    pub fn of(&self, radar: RadarIdx) -> BiasVector {
        self.biases
            .get(radar.index())
            .copied()
            .unwrap_or_else(BiasVector::zeros)
    }
}

/// The `q` quantile (0..=1) of sorted values, nearest rank; `None` when empty.
pub fn percentile(sorted: &[f64], q: f64) -> Option<f64> {
    if sorted.is_empty() {
        return None;
    }
    Some(sorted[((sorted.len() - 1) as f64 * q).round() as usize])
}
