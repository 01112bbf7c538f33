//! The six bias parameters of a radar, their names at the edges (degrees for azimuth)
//! and radians inside, and which of them a radar estimates.

use nalgebra::{SMatrix, SVector};
use serde::{Deserialize, Serialize};

/// Number of parameter slots per radar.
pub const N_PARAMS: usize = 6;

/// A radar's bias vector in internal units (azimuth in radians), slot order of [`Param`].
pub type BiasVector = SVector<f64, N_PARAMS>;
/// The true slant range of a reported `range_m` under `bias`: reported = (1 + gain) ×
/// true + offset.
pub fn true_range_m(bias: &BiasVector, range_m: f64) -> f64 {
    (range_m - bias[Param::RangeOffset.slot()]) / (1.0 + bias[Param::RangeGain.slot()])
}

/// A covariance over the six slots, internal units.
pub type BiasCovariance = SMatrix<f64, N_PARAMS, N_PARAMS>;

/// One bias parameter; the discriminant is its slot.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Param {
    RangeOffset = 0,
    AzimuthOffset = 1,
    SiteEast = 2,
    SiteNorth = 3,
    RangeGain = 4,
    TimeOffset = 5,
}

impl Param {
    pub const ALL: [Param; N_PARAMS] = [
        Param::RangeOffset,
        Param::AzimuthOffset,
        Param::SiteEast,
        Param::SiteNorth,
        Param::RangeGain,
        Param::TimeOffset,
    ];

    /// The contract name with its unit, as in JSON.
    pub fn name(self) -> &'static str {
        match self {
            Param::RangeOffset => "range_offset_m",
            Param::AzimuthOffset => "azimuth_offset_deg",
            Param::SiteEast => "site_east_m",
            Param::SiteNorth => "site_north_m",
            Param::RangeGain => "range_gain",
            Param::TimeOffset => "time_offset_s",
        }
    }

    /// The parameter of a contract name.
    pub fn named(name: &str) -> Option<Param> {
        Param::ALL.into_iter().find(|p| p.name() == name)
    }

    /// Factor from internal units to edge units.
    pub fn to_edge(self) -> f64 {
        match self {
            Param::AzimuthOffset => 180.0 / std::f64::consts::PI,
            _ => 1.0,
        }
    }

    pub fn slot(self) -> usize {
        self as usize
    }

    /// Decimals worth printing in edge units (about a tenth of a typical sigma).
    pub fn precision(self) -> usize {
        match self {
            Param::RangeOffset | Param::SiteEast | Param::SiteNorth => 1,
            Param::AzimuthOffset => 4,
            Param::RangeGain => 6,
            Param::TimeOffset => 3,
        }
    }
}

/// Which slots a radar estimates.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct ParamMask([bool; N_PARAMS]);

impl Default for ParamMask {
    /// The seed's four: range offset, azimuth offset, site east/north.
    fn default() -> Self {
        ParamMask([true, true, true, true, false, false])
    }
}

impl ParamMask {
    pub const NONE: ParamMask = ParamMask([false; N_PARAMS]);

    /// From the config names `range_offset`, `azimuth_offset`, `site`, `range_gain`,
    /// `time_offset`.
    pub fn from_names(names: &[String]) -> Result<ParamMask, String> {
        let mut m = [false; N_PARAMS];
        for n in names {
            match n.as_str() {
                "range_offset" => m[0] = true,
                "azimuth_offset" => m[1] = true,
                "site" => {
                    m[2] = true;
                    m[3] = true;
                }
                "range_gain" => m[4] = true,
                "time_offset" => m[5] = true,
                other => {
                    return Err(format!(
                        "unknown parameter name {other:?} (expected range_offset, azimuth_offset, site, range_gain or time_offset)"
                    ));
                }
            }
        }
        Ok(ParamMask(m))
    }

    /// The mask without the slots a radar's channels share: its site and its clock.
    pub fn without_pedestal(self) -> ParamMask {
        let mut m = self.0;
        for p in [Param::SiteEast, Param::SiteNorth, Param::TimeOffset] {
            m[p.slot()] = false;
        }
        ParamMask(m)
    }

    pub fn contains(&self, p: Param) -> bool {
        self.0[p.slot()]
    }

    pub fn count(&self) -> usize {
        self.0.iter().filter(|b| **b).count()
    }

    /// The estimated parameters, in slot order.
    pub fn params(&self) -> impl Iterator<Item = Param> + '_ {
        Param::ALL.into_iter().filter(|p| self.contains(*p))
    }

    pub fn estimates_time(&self) -> bool {
        self.contains(Param::TimeOffset)
    }
}

/// A bias vector in edge units, keyed by the contract names.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize, Deserialize, utoipa::ToSchema)]
#[serde(default)]
pub struct NamedParams {
    pub range_offset_m: f64,
    pub azimuth_offset_deg: f64,
    pub site_east_m: f64,
    pub site_north_m: f64,
    pub range_gain: f64,
    pub time_offset_s: f64,
}

impl NamedParams {
    pub fn to_internal(&self) -> BiasVector {
        let edge = [
            self.range_offset_m,
            self.azimuth_offset_deg,
            self.site_east_m,
            self.site_north_m,
            self.range_gain,
            self.time_offset_s,
        ];
        BiasVector::from_fn(|i, _| edge[i] / Param::ALL[i].to_edge())
    }

    pub fn get(&self, p: Param) -> f64 {
        match p {
            Param::RangeOffset => self.range_offset_m,
            Param::AzimuthOffset => self.azimuth_offset_deg,
            Param::SiteEast => self.site_east_m,
            Param::SiteNorth => self.site_north_m,
            Param::RangeGain => self.range_gain,
            Param::TimeOffset => self.time_offset_s,
        }
    }
}

/// An estimate's parameters in edge units, by contract name: `None` (JSON `null`) for a
/// parameter the estimate carries no information on (not estimated, or no solve).
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize, Deserialize, utoipa::ToSchema)]
#[serde(default)]
pub struct ParamValues {
    pub range_offset_m: Option<f64>,
    pub azimuth_offset_deg: Option<f64>,
    pub site_east_m: Option<f64>,
    pub site_north_m: Option<f64>,
    pub range_gain: Option<f64>,
    pub time_offset_s: Option<f64>,
}

impl ParamValues {
    /// Each parameter's value from `f`.
    fn from_fn(f: impl Fn(Param) -> Option<f64>) -> ParamValues {
        ParamValues {
            range_offset_m: f(Param::RangeOffset),
            azimuth_offset_deg: f(Param::AzimuthOffset),
            site_east_m: f(Param::SiteEast),
            site_north_m: f(Param::SiteNorth),
            range_gain: f(Param::RangeGain),
            time_offset_s: f(Param::TimeOffset),
        }
    }

    /// The slots of `v` (internal units) for which `present` holds.
    pub fn from_internal(v: &BiasVector, present: impl Fn(Param) -> bool) -> ParamValues {
        ParamValues::from_fn(|p| present(p).then(|| v[p.slot()] * p.to_edge()))
    }

    /// Internal units; a parameter without a value is not corrected (0).
    pub fn to_internal(&self) -> BiasVector {
        BiasVector::from_fn(|i, _| {
            let p = Param::ALL[i];
            self.get(p).unwrap_or(0.0) / p.to_edge()
        })
    }

    pub fn get(&self, p: Param) -> Option<f64> {
        match p {
            Param::RangeOffset => self.range_offset_m,
            Param::AzimuthOffset => self.azimuth_offset_deg,
            Param::SiteEast => self.site_east_m,
            Param::SiteNorth => self.site_north_m,
            Param::RangeGain => self.range_gain,
            Param::TimeOffset => self.time_offset_s,
        }
    }

    /// Keeps only the parameters named in `names`.
    pub fn only(self, names: &[impl AsRef<str>]) -> ParamValues {
        ParamValues::from_fn(|p| {
            self.get(p)
                .filter(|_| names.iter().any(|n| n.as_ref() == p.name()))
        })
    }
}

/// What an estimate is relative to.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, utoipa::ToSchema)]
#[serde(rename_all = "snake_case")]
pub enum Datum {
    /// Its chain is anchored on GPS/ADS-B reference data: values and sigmas are against
    /// the truth.
    Absolute,
    /// Relative to a master that has never been calibrated: values and sigmas are
    /// against the master's own (unknown) bias, not against the truth.
    Relative,
}

impl Datum {
    pub fn as_str(self) -> &'static str {
        match self {
            Datum::Absolute => "absolute",
            Datum::Relative => "relative",
        }
    }
}

impl std::str::FromStr for Datum {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        [Datum::Absolute, Datum::Relative]
            .into_iter()
            .find(|d| d.as_str() == s)
            .ok_or_else(|| format!("unknown datum {s:?}"))
    }
}

/// A radar's measurement noise (one standard deviation), edge units.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize, utoipa::ToSchema)]
pub struct NoiseFigures {
    pub range_sigma_m: f64,
    pub azimuth_sigma_deg: f64,
}

/// The correlation matrix of a covariance matrix (0 where a variance is not positive or
/// the ratio is not finite).
pub fn correlation(covariance: &[Vec<f64>]) -> Vec<Vec<f64>> {
    let sigma: Vec<f64> = (0..covariance.len())
        .map(|i| covariance[i].get(i).copied().unwrap_or(0.0).max(0.0).sqrt())
        .collect();
    covariance
        .iter()
        .enumerate()
        .map(|(i, row)| {
            row.iter()
                .enumerate()
                .map(|(j, c)| {
                    let d = sigma[i] * sigma.get(j).copied().unwrap_or(0.0);
                    let r = c / d;
                    if d > 0.0 && r.is_finite() { r } else { 0.0 }
                })
                .collect()
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn names_round_trip_through_internal_units() {
        let n = NamedParams {
            range_offset_m: 120.0,
            azimuth_offset_deg: 0.25,
            site_east_m: -30.0,
            site_north_m: 45.0,
            range_gain: 1e-4,
            time_offset_s: 0.5,
        };
        let v = n.to_internal();
        assert!((v[1] - 0.25f64.to_radians()).abs() < 1e-15);
        let back = ParamValues::from_internal(&v, |_| true);
        for p in Param::ALL {
            assert!((back.get(p).unwrap() - n.get(p)).abs() < 1e-12);
        }
    }

    #[test]
    fn mask_from_names() {
        let m = ParamMask::from_names(&["site".into(), "time_offset".into()]).unwrap();
        assert_eq!(
            m.params().collect::<Vec<_>>(),
            vec![Param::SiteEast, Param::SiteNorth, Param::TimeOffset]
        );
        assert!(ParamMask::from_names(&["gain".into()]).is_err());
    }
}
