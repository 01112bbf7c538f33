//! Real flights replayed as targets: the ADS-B state vectors of a `traffic`-style JSON
//! array (optionally gzip-compressed) with `timestamp` (ms), `icao24`, `latitude`,
//! `longitude`, `altitude` (ft). Barometric altitude is used as ellipsoidal height: the
//! simulator needs a consistent truth, not the true geoid.

use std::collections::HashMap;
use std::io::Read;
use std::path::Path;

use serde::Deserialize;

use crate::geometry::Geodetic;

const FT_TO_M: f64 = 0.3048;
/// Longest gap between state vectors that is interpolated across.
const MAX_GAP_S: f64 = 20.0;
const MIN_POINTS: usize = 60;

#[derive(Deserialize)]
struct StateVector {
    timestamp: f64,
    icao24: String,
    latitude: Option<f64>,
    longitude: Option<f64>,
    altitude: Option<f64>,
    #[serde(default)]
    onground: Option<bool>,
}

/// One state vector's time and position.
#[derive(Debug, Clone, Copy, PartialEq)]
struct Fix {
    time_s: f64,
    lat_rad: f64,
    lon_rad: f64,
    height_m: f64,
}

impl Fix {
    /// The position's components, in the order interpolation and smoothing walk them.
    fn coords(&self) -> [f64; 3] {
        [self.lat_rad, self.lon_rad, self.height_m]
    }
}

/// One aircraft's time-ordered positions.
#[derive(Debug, Clone)]
pub struct Trajectory {
    pub icao24: String,
    points: Vec<Fix>,
}

impl Trajectory {
    pub fn start_s(&self) -> f64 {
        self.points[0].time_s
    }

    pub fn end_s(&self) -> f64 {
        self.points[self.points.len() - 1].time_s
    }

    /// Cubic Hermite interpolation with finite-difference tangents: a smooth path
    /// through the state vectors (linear pieces would put a kink at every vector, which
    /// no aircraft flies). `None` outside the data or across a long gap.
    pub fn at(&self, t: f64) -> Option<Geodetic> {
        let n = self.points.len();
        let i = self.points.partition_point(|p| p.time_s <= t);
        if i == 0 || (i == n && self.end_s() != t) {
            return None;
        }
        let i = i.min(n - 1);
        let (a, b) = (self.points[i - 1], self.points[i]);
        if b.time_s - a.time_s > MAX_GAP_S {
            return None;
        }
        let before = if i >= 2 && a.time_s - self.points[i - 2].time_s <= MAX_GAP_S {
            self.points[i - 2]
        } else {
            a
        };
        let after = if i + 1 < n && self.points[i + 1].time_s - b.time_s <= MAX_GAP_S {
            self.points[i + 1]
        } else {
            b
        };
        let h = b.time_s - a.time_s;
        let s = (t - a.time_s) / h;
        let (h00, h10, h01, h11) = (
            2.0 * s.powi(3) - 3.0 * s * s + 1.0,
            s.powi(3) - 2.0 * s * s + s,
            -2.0 * s.powi(3) + 3.0 * s * s,
            s.powi(3) - s * s,
        );
        let slope = |p: Fix, q: Fix, k: usize| {
            if q.time_s > p.time_s {
                (q.coords()[k] - p.coords()[k]) / (q.time_s - p.time_s)
            } else {
                0.0
            }
        };
        let value = |k: usize| {
            h00 * a.coords()[k]
                + h10 * h * slope(before, b, k)
                + h01 * b.coords()[k]
                + h11 * h * slope(a, after, k)
        };
        Some(Geodetic {
            lat_rad: value(0),
            lon_rad: value(1),
            height_m: value(2),
        })
    }
}

/// Half-width of the moving average that removes the ADS-B position jitter (tens of
/// metres between consecutive vectors): left in, it would be "true" target motion that no
/// radar scan could follow.
const SMOOTHING_HALF_WIDTH_S: f64 = 10.0;

fn smooth(points: &[Fix]) -> Vec<Fix> {
    let (mut lo, mut hi) = (0, 0);
    let mut sum = [0.0; 3];
    points
        .iter()
        .map(|p| {
            while hi < points.len() && points[hi].time_s <= p.time_s + SMOOTHING_HALF_WIDTH_S {
                let c = points[hi].coords();
                sum = [sum[0] + c[0], sum[1] + c[1], sum[2] + c[2]];
                hi += 1;
            }
            while points[lo].time_s < p.time_s - SMOOTHING_HALF_WIDTH_S {
                let c = points[lo].coords();
                sum = [sum[0] - c[0], sum[1] - c[1], sum[2] - c[2]];
                lo += 1;
            }
            let n = (hi - lo) as f64;
            Fix {
                time_s: p.time_s,
                lat_rad: sum[0] / n,
                lon_rad: sum[1] / n,
                height_m: sum[2] / n,
            }
        })
        .collect()
}

/// Loads the file and keeps the `max_aircraft` longest airborne flights.
pub fn load(path: &Path, max_aircraft: usize) -> Result<Vec<Trajectory>, String> {
    let raw = std::fs::read(path).map_err(|e| e.to_string())?;
    let text = if raw.starts_with(&[0x1f, 0x8b]) {
        let mut s = String::new();
        flate2::read::GzDecoder::new(&raw[..])
            .read_to_string(&mut s)
            .map_err(|e| format!("gzip: {e}"))?;
        s
    } else {
        String::from_utf8(raw).map_err(|e| e.to_string())?
    };
    let vectors: Vec<StateVector> = serde_json::from_str(&text).map_err(|e| e.to_string())?;
    let mut by_aircraft: HashMap<String, Vec<Fix>> = HashMap::new();
    for v in vectors {
        let (Some(lat), Some(lon), Some(alt)) = (v.latitude, v.longitude, v.altitude) else {
            continue;
        };
        if v.onground == Some(true) || !(lat.is_finite() && lon.is_finite() && alt.is_finite()) {
            continue;
        }
        by_aircraft.entry(v.icao24).or_default().push(Fix {
            time_s: v.timestamp / 1000.0,
            lat_rad: lat.to_radians(),
            lon_rad: lon.to_radians(),
            height_m: alt * FT_TO_M,
        });
    }
    let mut out: Vec<Trajectory> = by_aircraft
        .into_iter()
        .filter(|(_, p)| p.len() >= MIN_POINTS)
        .map(|(icao24, mut points)| {
            points.sort_by(|a, b| a.time_s.total_cmp(&b.time_s));
            points.dedup_by(|a, b| a.time_s == b.time_s);
            Trajectory {
                icao24,
                points: smooth(&points),
            }
        })
        .collect();
    out.sort_by(|a, b| {
        (b.end_s() - b.start_s())
            .total_cmp(&(a.end_s() - a.start_s()))
            .then(a.icao24.cmp(&b.icao24))
    });
    out.truncate(max_aircraft);
    if out.is_empty() {
        return Err("no airborne trajectory with enough points".into());
    }
    Ok(out)
}
