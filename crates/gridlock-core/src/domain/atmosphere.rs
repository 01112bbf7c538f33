//! From pressure altitude to geometric height.
//!
//! A radar's flight level (CAT048 I048/090) is pressure altitude: the height of the
//! aircraft's static pressure in the ICAO standard atmosphere, not its height. The true
//! height follows from the day's sea-level pressure (QNH) and temperature: the layer
//! between two pressures is thicker in warm air by the ratio of the temperatures (the
//! hypsometric equation). With a constant deviation ΔT from the standard temperature
//! T(h) = 288.15 K − 0.0065 K/m · h (constant 216.65 K above 11 km):
//! h_true = h + ΔT ∫₀ʰ dz / T(z), then + the geoid undulation for the height above the
//! ellipsoid. What this leaves (a deviation that is not constant with height, local
//! weather) is tens of metres at cruise levels, against hundreds without it.

use serde::Deserialize;

const T0_K: f64 = 288.15;
const LAPSE_K_PER_M: f64 = 0.0065;
const TROPOPAUSE_M: f64 = 11_000.0;
const T_TROPOPAUSE_K: f64 = 216.65;
const P0_HPA: f64 = 1013.25;
/// g·M/(R·L) of the standard troposphere.
const PRESSURE_EXPONENT: f64 = 5.255_877;

/// The day's atmosphere (`[atmosphere]`; a missing key takes the standard value).
#[derive(Debug, Clone, Copy, PartialEq, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct Atmosphere {
    /// Sea-level pressure, hPa.
    pub qnh_hpa: f64,
    /// The air's temperature minus the standard atmosphere's, K (constant with height).
    pub temperature_deviation_c: f64,
    /// Height of the geoid (mean sea level) above the WGS84 ellipsoid, m.
    pub geoid_undulation_m: f64,
}

impl Default for Atmosphere {
    fn default() -> Self {
        Atmosphere {
            qnh_hpa: P0_HPA,
            temperature_deviation_c: 0.0,
            geoid_undulation_m: 0.0,
        }
    }
}

/// ∫₀ʰ dz / T(z) of the standard atmosphere, m/K: a height's sensitivity to the
/// temperature deviation.
pub fn inverse_temperature_integral(h_m: f64) -> f64 {
    let below = h_m.min(TROPOPAUSE_M);
    let lower = (T0_K / (T0_K - LAPSE_K_PER_M * below)).ln() / LAPSE_K_PER_M;
    lower + (h_m - TROPOPAUSE_M).max(0.0) / T_TROPOPAUSE_K
}

impl Atmosphere {
    /// The height above the ellipsoid of an aircraft at pressure altitude `pressure_m`.
    pub fn height_m(&self, pressure_m: f64) -> f64 {
        // The standard pressure at that altitude, then its altitude above a sea level
        // at QNH (troposphere formula; the QNH shift is a few hundred metres at most).
        let ratio = (1.0 - LAPSE_K_PER_M * pressure_m.min(TROPOPAUSE_M) / T0_K).max(1e-6);
        let p_hpa = P0_HPA * ratio.powf(PRESSURE_EXPONENT);
        let above_qnh = T0_K / LAPSE_K_PER_M
            * (1.0 - (p_hpa / self.qnh_hpa).powf(1.0 / PRESSURE_EXPONENT))
            + (pressure_m - TROPOPAUSE_M).max(0.0);
        above_qnh
            + self.temperature_deviation_c * inverse_temperature_integral(above_qnh)
            + self.geoid_undulation_m
    }

    /// The inverse of [`height_m`](Self::height_m): what a barometric altimeter reads at
    /// a height (for the simulator).
    pub fn pressure_altitude_m(&self, height_m: f64) -> f64 {
        // height_m is monotonic with slope near 1: a few Newton steps.
        let mut p = height_m;
        for _ in 0..8 {
            let f = self.height_m(p) - height_m;
            let slope = (self.height_m(p + 1.0) - self.height_m(p - 1.0)) / 2.0;
            p -= f / slope;
        }
        p
    }
}

/// The day's atmosphere as measured by aircraft that report both heights (ADS-B
/// geometric height and pressure altitude): geometric − pressure ≈ c + ΔT·∫dz/T, fitted
/// by least squares (c takes the QNH shift and the geoid together).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct MeasuredAtmosphere {
    pub offset_m: f64,
    pub temperature_deviation_c: f64,
}

impl MeasuredAtmosphere {
    /// Fewest samples, and the least spread of pressure altitude that separates the two
    /// terms (below it only the constant is fitted).
    const MIN_SAMPLES: usize = 20;
    const MIN_SPREAD_M: f64 = 1500.0;

    /// From (pressure altitude, geometric − pressure) samples.
    pub fn fit(samples: &[(f64, f64)]) -> Option<MeasuredAtmosphere> {
        if samples.len() < Self::MIN_SAMPLES {
            return None;
        }
        let n = samples.len() as f64;
        let x: Vec<f64> = samples
            .iter()
            .map(|(p, _)| inverse_temperature_integral(*p))
            .collect();
        let mean_x = x.iter().sum::<f64>() / n;
        let mean_y = samples.iter().map(|s| s.1).sum::<f64>() / n;
        let (lo, hi) = samples
            .iter()
            .fold((f64::INFINITY, f64::NEG_INFINITY), |(l, h), s| {
                (l.min(s.0), h.max(s.0))
            });
        if hi - lo < Self::MIN_SPREAD_M {
            return Some(MeasuredAtmosphere {
                offset_m: mean_y,
                temperature_deviation_c: 0.0,
            });
        }
        let sxx: f64 = x.iter().map(|v| (v - mean_x).powi(2)).sum();
        let sxy: f64 = x
            .iter()
            .zip(samples)
            .map(|(v, s)| (v - mean_x) * (s.1 - mean_y))
            .sum();
        let dt = sxy / sxx;
        Some(MeasuredAtmosphere {
            offset_m: mean_y - dt * mean_x,
            temperature_deviation_c: dt,
        })
    }

    /// The height of an aircraft at pressure altitude `pressure_m`.
    pub fn height_m(&self, pressure_m: f64) -> f64 {
        pressure_m
            + self.offset_m
            + self.temperature_deviation_c * inverse_temperature_integral(pressure_m)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_standard_day_changes_nothing() {
        let a = Atmosphere::default();
        for h in [0.0, 3000.0, 10_058.4, 12_000.0] {
            assert!((a.height_m(h) - h).abs() < 1e-6, "{h}");
        }
    }

    #[test]
    fn a_warm_day_lifts_a_flight_level_by_hundreds_of_metres() {
        let warm = Atmosphere {
            temperature_deviation_c: 15.0,
            ..Atmosphere::default()
        };
        // FL330 (10 058 m) on an ISA+15 day: about 4 % (ΔT/T) higher, ~590 m.
        let lift = warm.height_m(10_058.4) - 10_058.4;
        assert!((560.0..620.0).contains(&lift), "{lift}");
        let low = Atmosphere {
            qnh_hpa: 1003.25,
            ..Atmosphere::default()
        };
        // 10 hPa below standard: about 83 m lower near the ground.
        let shift = low.height_m(1000.0) - 1000.0;
        assert!((-90.0..-75.0).contains(&shift), "{shift}");
        for h in [500.0, 9000.0, 11_500.0] {
            assert!((warm.height_m(warm.pressure_altitude_m(h)) - h).abs() < 1e-6);
        }
    }

    #[test]
    fn the_day_is_measured_from_aircraft_reporting_both_heights() {
        let day = Atmosphere {
            temperature_deviation_c: 15.0,
            qnh_hpa: 1020.0,
            geoid_undulation_m: 45.0,
        };
        let samples: Vec<(f64, f64)> = (0..40)
            .map(|k| {
                let p = 3000.0 + 200.0 * k as f64;
                (p, day.height_m(p) - p)
            })
            .collect();
        let m = MeasuredAtmosphere::fit(&samples).unwrap();
        for p in [4000.0, 8000.0, 10_500.0] {
            let err = m.height_m(p) - day.height_m(p);
            assert!(err.abs() < 10.0, "{p}: {err}");
        }
        assert!(MeasuredAtmosphere::fit(&samples[..5]).is_none());
    }
}
