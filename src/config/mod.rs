//! Configuration: the TOML network description (frame, master, radars, registration
//! tuning, server), layered with `GRIDLOCK_SECTION__KEY` environment overrides, parsed
//! once into validated domain types. A bad file is refused with the key and the reason.
//!
//! A scenario file for the simulator is a config plus a `[simulation]` table; the loader
//! accepts it so that the same file drives `simulate` and `estimate`.
//!
//! [`raw`] is the file as written (serde's shapes, the overrides laid over them),
//! [`validate`] checks every key on the way to [`model`], the types the rest reads;
//! [`fixture`] is the small test network the unit and integration tests share.

use std::path::Path;

/// A configuration problem: which key, and why.
#[derive(Debug, thiserror::Error)]
pub enum ConfigError {
    #[error("cannot read {path}: {source}")]
    Read {
        path: String,
        source: std::io::Error,
    },
    #[error("{path}: {message}")]
    Syntax { path: String, message: String },
    #[error("{key}: {reason}")]
    Invalid { key: String, reason: String },
}

fn invalid(key: impl Into<String>, reason: impl Into<String>) -> ConfigError {
    ConfigError::Invalid {
        key: key.into(),
        reason: reason.into(),
    }
}

impl Config {
    /// Reads a file, applies `GRIDLOCK_*` environment overrides, validates.
    pub fn load(path: &Path) -> Result<Config, ConfigError> {
        let text = std::fs::read_to_string(path).map_err(|source| ConfigError::Read {
            path: path.display().to_string(),
            source,
        })?;
        Self::from_toml_with_env(&text, &path.display().to_string(), std::env::vars())
    }

    /// Parses TOML text without environment overrides.
    pub fn from_toml(text: &str) -> Result<Config, ConfigError> {
        Self::from_toml_with_env(text, "config", std::iter::empty())
    }

    /// Parses TOML text, then overlays `GRIDLOCK_SECTION__KEY=value` variables.
    pub fn from_toml_with_env(
        text: &str,
        origin: &str,
        env: impl Iterator<Item = (String, String)>,
    ) -> Result<Config, ConfigError> {
        let mut table: toml::Table =
            text.parse()
                .map_err(|e: toml::de::Error| ConfigError::Syntax {
                    path: origin.to_string(),
                    message: e.to_string(),
                })?;
        // A scenario is a config plus the simulator's table.
        table.remove("simulation");
        let env: std::collections::HashMap<String, String> = env.collect();
        for (name, value) in &env {
            // Only SECTION__KEY names are overrides; others (a token_env) are left alone.
            if let Some(path) = name.strip_prefix("GRIDLOCK_")
                && path.contains("__")
            {
                apply_override(&mut table, path, value)?;
            }
        }
        let raw: RawFile = toml::Value::Table(table)
            .try_into()
            .map_err(|e: toml::de::Error| ConfigError::Syntax {
                path: origin.to_string(),
                message: e.to_string(),
            })?;
        validate::validate(raw, &env)
    }
}

pub mod fixture;
mod model;
mod raw;
mod validate;

pub use model::{
    Anchors, AsterixConfig, Backend, ClusterConfig, Config, Destination, FlatFrameError, Mode,
    Multicast, Network, NoiseWeighting, RadarConfig, RegistrationConfig, ServerConfig, Weighting,
};
use raw::{RawFile, apply_override};

#[cfg(test)]
mod tests {
    use super::*;

    const GOOD: &str = r#"
[network]
master = "A"
[[radar]]
id = "A"
x_m = 0.0
y_m = 0.0
range_sigma_m = 60.0
azimuth_sigma_deg = 0.1
[[radar]]
id = "B"
x_m = 100000.0
y_m = 0.0
range_sigma_m = 60.0
azimuth_sigma_deg = 0.1
estimate = ["range_offset", "azimuth_offset", "site", "range_gain"]
"#;

    /// 100 km apart the plane is good to ~31 m (under the 60 m noise); 400 km out it
    /// is not.
    #[test]
    fn the_flat_frame_warns_over_long_baselines() {
        let c = Config::from_toml(GOOD).unwrap();
        assert_eq!(c.network.flat_frame_error(), None);
        let far = Config::from_toml(&GOOD.replace("x_m = 100000.0", "x_m = 400000.0")).unwrap();
        let e = far.network.flat_frame_error().unwrap();
        assert_eq!(e.radar, "B");
        assert!((e.error_m - 492.8).abs() < 1.0, "{e:?}");
        assert!(e.to_string().contains("wgs84"));
    }

    #[test]
    fn parses_a_good_file() {
        let c = Config::from_toml(GOOD).unwrap();
        assert_eq!(c.network.radars.len(), 2);
        assert_eq!(c.network.master, 0);
        assert_eq!(c.network.mode, Mode::Sequential);
        assert_eq!(c.network.registration.min_pairs, 20);
        assert_eq!(c.network.radars[1].estimate.count(), 5);
    }

    fn err(text: &str) -> String {
        Config::from_toml(text).unwrap_err().to_string()
    }

    #[test]
    fn refuses_bad_files_naming_key_and_reason() {
        assert!(err(&GOOD.replace("master = \"A\"", "master = \"Z\"")).contains("network.master"));
        assert!(err(&GOOD.replace("id = \"B\"", "id = \"A\"")).contains("duplicate"));
        assert!(err(&GOOD.replacen("x_m = 0.0\n", "", 1)).contains("radar[0].x_m: missing site"));
        let e = err(&GOOD.replacen("range_sigma_m = 60.0", "range_sigma_m = -1.0", 1));
        assert!(
            e.contains("radar[0].range_sigma_m") && e.contains("positive"),
            "{e}"
        );
        let e = err(&GOOD.replace("\"range_gain\"", "\"range_gian\""));
        assert!(
            e.contains("radar[1].estimate") && e.contains("range_gian"),
            "{e}"
        );
        assert!(err(&GOOD.replace("[network]", "[network]\nfoo = 1")).contains("foo"));
    }

    #[test]
    fn a_primary_channel_follows_the_radars_and_shares_its_radars_site_and_clock() {
        use crate::domain::{Param, RadarIdx};
        let psr = |keys: &str| {
            GOOD.replace(
                "estimate = [\"range_offset\", \"azimuth_offset\", \"site\", \"range_gain\"]",
                &format!(
                    "estimate = [\"range_offset\", \"azimuth_offset\", \"site\", \"range_gain\"]\n[radar.psr]\nrange_sigma_m = 70.0\nazimuth_sigma_deg = 0.12\n{keys}"
                ),
            )
        };
        let c = Config::from_toml(&psr("")).unwrap();
        let ch = &c.network.radars[2];
        assert_eq!((ch.id.as_str(), c.network.radars_only()), ("B/psr", 2));
        assert_eq!(ch.site.origin, c.network.radars[1].site.origin);
        assert_eq!(ch.sac_sic, None);
        // The radar's own set without its site: range and azimuth offsets, the gain.
        assert_eq!(ch.estimate.count(), 3);
        assert!(!ch.estimate.contains(Param::SiteEast));
        let psr_of = ch.psr_of.unwrap();
        assert_eq!((psr_of.radar, psr_of.combined), (RadarIdx(1), false));
        assert!(
            Config::from_toml(&psr("combined = \"psr\""))
                .unwrap()
                .network
                .radars[2]
                .psr_of
                .unwrap()
                .combined
        );
        let e = err(&psr("estimate = [\"range_offset\", \"site\"]"));
        assert!(
            e.contains("radar[1].psr.estimate") && e.contains("site"),
            "{e}"
        );
        let e = err(&psr("combined = \"both\""));
        assert!(e.contains("radar[1].psr.combined"), "{e}");
        let e = err(&GOOD.replace("id = \"B\"", "id = \"A/psr\"").replace(
            "azimuth_sigma_deg = 0.1\n[[radar]]",
            "azimuth_sigma_deg = 0.1\n[radar.psr]\nrange_sigma_m = 70.0\nazimuth_sigma_deg = 0.1\n[[radar]]",
        ));
        assert!(e.contains("primary channel"), "{e}");
    }

    #[test]
    fn environment_overrides_any_key() {
        let env = vec![
            (
                "GRIDLOCK_SERVER__HTTP".to_string(),
                "127.0.0.1:0".to_string(),
            ),
            (
                "GRIDLOCK_REGISTRATION__MIN_PAIRS".to_string(),
                "7".to_string(),
            ),
            ("OTHER".to_string(), "x".to_string()),
        ];
        let c = Config::from_toml_with_env(GOOD, "t", env.into_iter()).unwrap();
        assert_eq!(c.server.http, "127.0.0.1:0");
        assert_eq!(c.network.registration.min_pairs, 7);
    }
}
