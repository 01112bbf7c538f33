//! Domain types shared by every layer: a validated plot and reference position, the
//! bias parameters of a radar, and the corrections in force. Nothing here knows about
//! transport, storage or tasks.

pub mod atmosphere;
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

/// A Mode 3/A code (12 bits), written as four octal digits. Codes are reused and
/// changed at hand-overs: a hint for association, never an identity.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash)]
pub struct Mode3A(u16);

impl Mode3A {
    pub fn new(code: u16) -> Option<Mode3A> {
        (code < 0o10000).then_some(Mode3A(code))
    }

    pub fn code(self) -> u16 {
        self.0
    }
}

impl std::str::FromStr for Mode3A {
    type Err = &'static str;
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        if s.len() != 4 || !s.bytes().all(|b| (b'0'..=b'7').contains(&b)) {
            return Err("mode3a must be four octal digits, e.g. \"7421\"");
        }
        u16::from_str_radix(s, 8)
            .map(Mode3A)
            .map_err(|_| "mode3a must be four octal digits")
    }
}

impl std::fmt::Display for Mode3A {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "{:04o}", self.0)
    }
}

/// A plot's height as measured: geometric (above the WGS84 ellipsoid), or pressure
/// altitude (a flight level in metres), which the day's atmosphere turns into a height.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Height {
    Geometric(f64),
    Pressure(f64),
}

impl Height {
    /// From the two optional fields of the input (the geometric height wins).
    pub fn from_fields(geometric_m: Option<f64>, pressure_m: Option<f64>) -> Option<Height> {
        geometric_m
            .map(Height::Geometric)
            .or(pressure_m.map(Height::Pressure))
    }

    pub fn geometric_m(self) -> Option<f64> {
        match self {
            Height::Geometric(h) => Some(h),
            Height::Pressure(_) => None,
        }
    }

    pub fn pressure_m(self) -> Option<f64> {
        match self {
            Height::Pressure(p) => Some(p),
            Height::Geometric(_) => None,
        }
    }

    /// The height above the ellipsoid, a pressure altitude through `atmosphere`.
    pub fn resolve_m(self, atmosphere: &atmosphere::Atmosphere) -> f64 {
        match self {
            Height::Geometric(h) => h,
            Height::Pressure(p) => atmosphere.height_m(p),
        }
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
    /// Identity shared by all radars (Mode S address or simulator id); `None` for a plot
    /// that only association can pair.
    pub target: Option<Box<str>>,
    /// The target's height as measured.
    pub height: Option<Height>,
    pub mode3a: Option<Mode3A>,
    /// The station's own track number.
    pub track: Option<u32>,
    /// Which channel detected it (I048/020 TYP, JSON `detection`); `None` where the
    /// station does not say, which counts as secondary.
    pub detection: Option<Detection>,
}

/// How a plot was detected: by the primary radar alone, by the secondary (SSR or Mode
/// S) alone, or by both, the position then being the secondary's.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Detection {
    Psr,
    Ssr,
    Combined,
}

impl Detection {
    /// As the JSON input names it.
    pub fn as_str(self) -> &'static str {
        match self {
            Detection::Psr => "psr",
            Detection::Ssr => "ssr",
            Detection::Combined => "combined",
        }
    }

    /// From I048/020 TYP: 1 single PSR; 2 single SSR, 4 and 5 Mode S all-call and
    /// roll-call; 3, 6 and 7 those with a PSR detection. 0 (no detection) has none.
    pub fn from_cat048_typ(typ: u8) -> Option<Detection> {
        match typ {
            1 => Some(Detection::Psr),
            2 | 4 | 5 => Some(Detection::Ssr),
            3 | 6 | 7 => Some(Detection::Combined),
            _ => None,
        }
    }
}

/// A validated GPS / ADS-B reference position.
#[derive(Debug, Clone, PartialEq)]
pub struct ReferencePoint {
    pub time_s: f64,
    pub target: Box<str>,
    /// Common-frame position.
    pub position: Vector3<f64>,
    pub sigma_m: f64,
    /// Geometric height minus pressure altitude, where the report carries both (CAT021
    /// I021/140 and I021/145): what turns the same aircraft's flight levels into heights.
    pub baro_offset_m: Option<f64>,
    /// The quality indicator that fell short of the configured minimum (CAT021): such a
    /// position is kept only to name its aircraft in the run (`quality`), never used.
    pub shortfall: Option<Shortfall>,
}

/// A CAT021 quality indicator a reference position is judged by.
#[derive(
    Debug,
    Clone,
    Copy,
    PartialEq,
    Eq,
    PartialOrd,
    Ord,
    Hash,
    serde::Serialize,
    serde::Deserialize,
    utoipa::ToSchema,
)]
#[serde(rename_all = "snake_case")]
pub enum Indicator {
    /// Navigation accuracy category for position (MOPS version 1 on).
    Nacp,
    /// Navigation uncertainty category for position (MOPS version 0).
    Nucp,
    /// Navigation integrity category: the containment radius (version 1 on).
    Nic,
    /// Source integrity level (version 1 on).
    Sil,
}

impl Indicator {
    pub const ALL: [Indicator; 4] = [
        Indicator::Nacp,
        Indicator::Nucp,
        Indicator::Nic,
        Indicator::Sil,
    ];

    /// As the configuration's `asterix.min_*` keys and the JSON name it.
    pub fn as_str(self) -> &'static str {
        match self {
            Indicator::Nacp => "nacp",
            Indicator::Nucp => "nucp",
            Indicator::Nic => "nic",
            Indicator::Sil => "sil",
        }
    }

    /// As the standard writes it.
    pub fn label(self) -> &'static str {
        match self {
            Indicator::Nacp => "NACp",
            Indicator::Nucp => "NUCp",
            Indicator::Nic => "NIC",
            Indicator::Sil => "SIL",
        }
    }
}

impl std::str::FromStr for Indicator {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        Indicator::ALL
            .into_iter()
            .find(|i| i.as_str() == s)
            .ok_or_else(|| format!("unknown quality indicator {s:?}"))
    }
}

/// A quality indicator below its minimum; `value` 0 where the report carries none (the
/// standard's "unknown").
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Shortfall {
    pub indicator: Indicator,
    pub value: u8,
    pub minimum: u8,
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
