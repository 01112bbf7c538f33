//! `[simulation.grid]`: a continental network generated rather than listed. Radars `G0`,
//! `G1`, … on a square grid (row by row from the south-west corner), each moved by a
//! random offset, every one (the master too) with random true biases; straight routes
//! over the whole area at a given density, a share of the aircraft reporting ADS-B.
//!
//! The grid is expanded into the scenario's own TOML (`[[radar]]`, `[[simulation.radar]]`,
//! `[[simulation.target]]`, `[simulation.reference]`) before anything else reads it, so
//! a generated network is configured, simulated and registered exactly as a listed one.

use rand::{Rng, SeedableRng};
use rand_distr::{Distribution, Normal};
use serde::Deserialize;

use crate::domain::params::{NamedParams, Param};

#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub(crate) struct GridSpec {
    pub(crate) rows: usize,
    pub(crate) cols: usize,
    /// Distance between neighbouring grid points.
    pub(crate) spacing_m: f64,
    /// Each radar's site is moved by up to this much east and north (uniform).
    #[serde(default)]
    pub(crate) jitter_m: f64,
    pub(crate) coverage_m: f64,
    #[serde(default = "default_scan")]
    pub(crate) scan_period_s: f64,
    #[serde(default = "default_range_sigma")]
    pub(crate) range_sigma_m: f64,
    #[serde(default = "default_azimuth_sigma")]
    pub(crate) azimuth_sigma_deg: f64,
    /// Standard deviation of every radar's true biases (edge units), the master's too.
    #[serde(default)]
    pub(crate) bias_sigma: NamedParams,
    /// Aircraft inside one radar's coverage at a time, on average.
    pub(crate) aircraft_per_radar: f64,
    /// Share of the aircraft reporting GPS/ADS-B positions (the references).
    pub(crate) adsb_share: f64,
    /// Their reporting period and position error.
    #[serde(default = "one")]
    pub(crate) adsb_period_s: f64,
    #[serde(default = "default_adsb_sigma")]
    pub(crate) adsb_sigma_m: f64,
    #[serde(default = "default_speed")]
    pub(crate) speed_mps: f64,
}

fn default_scan() -> f64 {
    5.0
}
fn default_range_sigma() -> f64 {
    50.0
}
fn default_azimuth_sigma() -> f64 {
    0.08
}
fn one() -> f64 {
    1.0
}
fn default_adsb_sigma() -> f64 {
    10.0
}
fn default_speed() -> f64 {
    230.0
}

/// The id of the grid radar in `row`, `col`.
pub(crate) fn radar_id(cols: usize, row: usize, col: usize) -> String {
    format!("G{}", row * cols + col)
}

impl GridSpec {
    fn check(&self) -> Result<(), String> {
        let positive = [
            self.spacing_m,
            self.coverage_m,
            self.scan_period_s,
            self.range_sigma_m,
            self.azimuth_sigma_deg,
            self.adsb_period_s,
            self.speed_mps,
        ];
        if self.rows == 0 || self.cols == 0 {
            return Err("simulation.grid: rows and cols must be at least 1".into());
        }
        if !positive.iter().all(|v| v.is_finite() && *v > 0.0) {
            return Err("simulation.grid: spacing, coverage, scan period, noise, ADS-B period and speed must be positive".into());
        }
        if !(self.jitter_m >= 0.0 && self.aircraft_per_radar >= 0.0 && self.adsb_sigma_m >= 0.0) {
            return Err(
                "simulation.grid: jitter_m, aircraft_per_radar and adsb_sigma_m must be >= 0"
                    .into(),
            );
        }
        if !(0.0..=1.0).contains(&self.adsb_share) {
            return Err("simulation.grid: adsb_share must be within 0..1".into());
        }
        Ok(())
    }

    /// Writes the grid into the scenario's TOML table: the radars (config and
    /// simulation), the traffic and the references. `duration_s` sizes the area the
    /// traffic starts in, so the density holds for the whole run.
    pub(crate) fn expand(
        &self,
        table: &mut toml::Table,
        seed: u64,
        duration_s: f64,
    ) -> Result<(), String> {
        use toml::Value;
        self.check()?;
        let mut rng = rand::rngs::StdRng::seed_from_u64(seed ^ 0x6772_6964);
        let unit = Normal::new(0.0, 1.0).expect("unit normal");
        let mut radars = Vec::new();
        let mut sim_radars = Vec::new();
        for row in 0..self.rows {
            for col in 0..self.cols {
                let id = radar_id(self.cols, row, col);
                let mut jitter = || {
                    if self.jitter_m > 0.0 {
                        rng.gen_range(-self.jitter_m..=self.jitter_m)
                    } else {
                        0.0
                    }
                };
                let x_m = col as f64 * self.spacing_m + jitter();
                let y_m = row as f64 * self.spacing_m + jitter();
                let mut r = toml::Table::new();
                r.insert("id".into(), Value::String(id.clone()));
                r.insert("x_m".into(), Value::Float(x_m));
                r.insert("y_m".into(), Value::Float(y_m));
                r.insert("range_sigma_m".into(), Value::Float(self.range_sigma_m));
                r.insert(
                    "azimuth_sigma_deg".into(),
                    Value::Float(self.azimuth_sigma_deg),
                );
                r.insert("coverage_m".into(), Value::Float(self.coverage_m));
                radars.push(Value::Table(r));
                let mut s = toml::Table::new();
                s.insert("id".into(), Value::String(id));
                s.insert("coverage_m".into(), Value::Float(self.coverage_m));
                s.insert("scan_period_s".into(), Value::Float(self.scan_period_s));
                for p in Param::ALL {
                    let spread = self.bias_sigma.get(p);
                    if spread > 0.0 {
                        let v = spread * unit.sample(&mut rng);
                        s.insert(p.name().into(), Value::Float(v));
                    }
                }
                sim_radars.push(Value::Table(s));
            }
        }
        // Straight routes over the whole area: aircraft start uniformly over the grid
        // widened by the coverage and by the distance flown, headings uniform, so about
        // `aircraft_per_radar` stay within each coverage for the whole run.
        let pad = self.coverage_m + self.speed_mps * duration_s;
        let (x0, x1) = (-pad, (self.cols - 1) as f64 * self.spacing_m + pad);
        let (y0, y1) = (-pad, (self.rows - 1) as f64 * self.spacing_m + pad);
        let coverage_area = std::f64::consts::PI * self.coverage_m.powi(2);
        let aircraft =
            (self.aircraft_per_radar * (x1 - x0) * (y1 - y0) / coverage_area).round() as usize;
        let mut targets = Vec::with_capacity(aircraft);
        for i in 0..aircraft {
            let mut t = toml::Table::new();
            t.insert("id".into(), Value::String(format!("g{i}")));
            t.insert("x_m".into(), Value::Float(rng.gen_range(x0..=x1)));
            t.insert("y_m".into(), Value::Float(rng.gen_range(y0..=y1)));
            t.insert(
                "heading_deg".into(),
                Value::Float(rng.gen_range(0.0..360.0)),
            );
            t.insert("speed_mps".into(), Value::Float(self.speed_mps));
            t.insert(
                "altitude_m".into(),
                Value::Float(rng.gen_range(3000.0..12000.0)),
            );
            targets.push(Value::Table(t));
        }
        // The aircraft are placed at random, so the first ones are a random share.
        let mut reference = toml::Table::new();
        reference.insert(
            "count".into(),
            Value::Integer((self.adsb_share * aircraft as f64).round() as i64),
        );
        reference.insert("period_s".into(), Value::Float(self.adsb_period_s));
        reference.insert("sigma_m".into(), Value::Float(self.adsb_sigma_m));

        let network = table
            .entry("network")
            .or_insert_with(|| Value::Table(toml::Table::new()));
        let Value::Table(network) = network else {
            return Err("network must be a table".into());
        };
        // The master in the south-west corner unless the scenario names another.
        network
            .entry("master")
            .or_insert_with(|| Value::String(radar_id(self.cols, 0, 0)));
        if table.contains_key("radar") {
            return Err("simulation.grid generates the radars: remove [[radar]]".into());
        }
        table.insert("radar".into(), Value::Array(radars));
        let Some(Value::Table(sim)) = table.get_mut("simulation") else {
            return Err("missing [simulation] table".into());
        };
        for key in ["radar", "target", "reference", "traffic"] {
            if sim.contains_key(key) {
                return Err(format!(
                    "simulation.grid generates simulation.{key}: remove it"
                ));
            }
        }
        sim.remove("grid");
        sim.insert("radar".into(), Value::Array(sim_radars));
        sim.insert("target".into(), Value::Array(targets));
        sim.insert("reference".into(), Value::Table(reference));
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn spec() -> GridSpec {
        toml::from_str(
            "rows = 3\ncols = 4\nspacing_m = 150000.0\njitter_m = 10000.0\ncoverage_m = 200000.0\n\
             aircraft_per_radar = 20.0\nadsb_share = 0.5\n[bias_sigma]\nrange_offset_m = 30.0\n",
        )
        .unwrap()
    }

    #[test]
    fn a_grid_expands_into_radars_traffic_and_references() {
        let mut table: toml::Table = "[simulation]\nduration_s = 300.0\n".parse().unwrap();
        spec().expand(&mut table, 7, 300.0).unwrap();
        let radars = table["radar"].as_array().unwrap();
        assert_eq!(radars.len(), 12);
        assert_eq!(table["network"]["master"].as_str(), Some("G0"));
        let sim = table["simulation"].as_table().unwrap();
        assert_eq!(sim["radar"].as_array().unwrap().len(), 12);
        let aircraft = sim["target"].as_array().unwrap().len();
        // The padded area over one coverage, times the density.
        let pad = 200_000.0 + 230.0 * 300.0;
        let area = (450_000.0 + 2.0 * pad) * (300_000.0 + 2.0 * pad);
        let expected = 20.0 * area / (std::f64::consts::PI * 200_000f64.powi(2));
        assert!(
            (aircraft as f64 - expected).abs() <= 1.0,
            "{aircraft} vs {expected}"
        );
        let count = sim["reference"]["count"].as_integer().unwrap() as f64;
        assert!((count - 0.5 * aircraft as f64).abs() <= 1.0);
        // Jitter within bounds; biases drawn only where a spread is given.
        for (i, r) in radars.iter().enumerate() {
            let x = r["x_m"].as_float().unwrap() - (i % 4) as f64 * 150_000.0;
            assert!(x.abs() <= 10_000.0);
        }
        let truth = sim["radar"].as_array().unwrap();
        assert!(truth.iter().all(|r| r.get("range_offset_m").is_some()));
        assert!(truth.iter().all(|r| r.get("azimuth_offset_deg").is_none()));
        // The same seed gives the same network.
        let mut again: toml::Table = "[simulation]\nduration_s = 300.0\n".parse().unwrap();
        spec().expand(&mut again, 7, 300.0).unwrap();
        assert_eq!(table, again);
    }

    #[test]
    fn a_grid_refuses_what_it_would_overwrite_or_cannot_build() {
        let mut listed: toml::Table = "[[radar]]\nid = \"A\"\n[simulation]\n".parse().unwrap();
        assert!(
            spec()
                .expand(&mut listed, 1, 60.0)
                .unwrap_err()
                .contains("[[radar]]")
        );
        let mut bad = spec();
        bad.adsb_share = 1.5;
        let mut table: toml::Table = "[simulation]\n".parse().unwrap();
        assert!(
            bad.expand(&mut table, 1, 60.0)
                .unwrap_err()
                .contains("adsb_share")
        );
    }
}
