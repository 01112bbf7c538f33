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

/// One aircraft's time-ordered positions.
#[derive(Debug, Clone)]
pub struct Trajectory {
    pub icao24: String,
    /// (time s, latitude rad, longitude rad, height m)
    points: Vec<(f64, f64, f64, f64)>,
}

impl Trajectory {
    pub fn start_s(&self) -> f64 {
        self.points[0].0
    }

    pub fn end_s(&self) -> f64 {
        self.points[self.points.len() - 1].0
    }

    /// Linear interpolation, `None` outside the data or across a long gap.
    pub fn at(&self, t: f64) -> Option<Geodetic> {
        let i = self.points.partition_point(|p| p.0 <= t);
        if i == 0 || i == self.points.len() {
            return (i == self.points.len() && self.end_s() == t).then(|| {
                let p = self.points[i - 1];
                Geodetic {
                    lat_rad: p.1,
                    lon_rad: p.2,
                    height_m: p.3,
                }
            });
        }
        let (a, b) = (self.points[i - 1], self.points[i]);
        if b.0 - a.0 > MAX_GAP_S {
            return None;
        }
        let w = (t - a.0) / (b.0 - a.0);
        Some(Geodetic {
            lat_rad: a.1 + w * (b.1 - a.1),
            lon_rad: a.2 + w * (b.2 - a.2),
            height_m: a.3 + w * (b.3 - a.3),
        })
    }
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
    let mut by_aircraft: HashMap<String, Vec<(f64, f64, f64, f64)>> = HashMap::new();
    for v in vectors {
        let (Some(lat), Some(lon), Some(alt)) = (v.latitude, v.longitude, v.altitude) else {
            continue;
        };
        if v.onground == Some(true) || !(lat.is_finite() && lon.is_finite() && alt.is_finite()) {
            continue;
        }
        by_aircraft.entry(v.icao24).or_default().push((
            v.timestamp / 1000.0,
            lat.to_radians(),
            lon.to_radians(),
            alt * FT_TO_M,
        ));
    }
    let mut out: Vec<Trajectory> = by_aircraft
        .into_iter()
        .filter(|(_, p)| p.len() >= MIN_POINTS)
        .map(|(icao24, mut points)| {
            points.sort_by(|a, b| a.0.total_cmp(&b.0));
            points.dedup_by(|a, b| a.0 == b.0);
            Trajectory { icao24, points }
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
