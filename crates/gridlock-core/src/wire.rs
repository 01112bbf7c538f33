//! The JSON input line format, written: a plot or reference as one line of what the
//! service's ingest reads (`gridlock::ingest::parse` is the reader). The simulator's
//! output and the tests' feeds are written with it.

use crate::domain::{Height, Plot, ReferencePoint};
use crate::geometry::Frame;
use crate::network::Network;

impl Plot {
    /// The plot as one line of the input format.
    pub fn to_json(&self, network: &Network) -> String {
        let mut v = serde_json::json!({
            // A primary channel's plot is its radar's, marked by its detection.
            "radar": network.radar(network.pedestal(self.radar)).id,
            "time": self.time_s,
            "range_m": self.range_m,
            "azimuth_deg": self.azimuth_rad.to_degrees().rem_euclid(360.0),
        });
        if let Some(t) = &self.target {
            v["target"] = serde_json::json!(t);
        }
        match self.height {
            Some(Height::Geometric(h)) => v["altitude_m"] = serde_json::json!(h),
            Some(Height::Pressure(p)) => v["pressure_altitude_m"] = serde_json::json!(p),
            None => {}
        }
        if let Some(m) = self.mode3a {
            v["mode3a"] = serde_json::json!(m.to_string());
        }
        if let Some(t) = self.track {
            v["track"] = serde_json::json!(t);
        }
        if let Some(d) = self.detection {
            v["detection"] = serde_json::json!(d.as_str());
        }
        v.to_string()
    }
}

impl ReferencePoint {
    /// The reference position as one line of the input format, in the config's frame.
    pub fn to_json(&self, frame: Frame) -> String {
        match frame {
            Frame::Flat => serde_json::json!({
                "time": self.time_s, "target": self.target,
                "x_m": self.position.x, "y_m": self.position.y, "sigma_m": self.sigma_m,
            }),
            Frame::Wgs84 => {
                let g = crate::geometry::ecef_to_geodetic(&self.position);
                let mut v = serde_json::json!({
                    "time": self.time_s, "target": self.target,
                    "lat_deg": g.lat_rad.to_degrees(), "lon_deg": g.lon_rad.to_degrees(),
                    "alt_m": g.height_m, "sigma_m": self.sigma_m,
                });
                if let Some(offset) = self.baro_offset_m {
                    v["pressure_altitude_m"] = serde_json::json!(g.height_m - offset);
                }
                v
            }
        }
        .to_string()
    }
}
