//! The file as written: the TOML shapes serde reads (before any check), and the
//! `GRIDLOCK_SECTION__KEY` overrides laid over them.

use serde::Deserialize;

use super::{
    AsterixConfig, ClusterConfig, ConfigError, Mode, NoiseWeighting, RegistrationConfig,
    ServerConfig, invalid,
};

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub(super) struct RawFile {
    pub(super) network: RawNetwork,
    #[serde(default)]
    pub(super) radar: Vec<RawRadar>,
    #[serde(default)]
    pub(super) registration: RegistrationConfig,
    #[serde(default)]
    pub(super) server: ServerConfig,
    #[serde(default)]
    pub(super) asterix: AsterixConfig,
    #[serde(default)]
    pub(super) auth: RawAuth,
    #[serde(default)]
    pub(super) atmosphere: crate::domain::atmosphere::Atmosphere,
    #[serde(default)]
    pub(super) cluster: ClusterConfig,
}

#[derive(Debug, Default, Deserialize)]
#[serde(deny_unknown_fields)]
pub(super) struct RawAuth {
    #[serde(default)]
    pub(super) operator_reads: bool,
    #[serde(default)]
    pub(super) station: Vec<RawToken>,
    #[serde(default)]
    pub(super) operator: Vec<RawToken>,
}

/// A token as configured: one of `token`, `token_sha256`, `token_env`.
#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
pub(super) struct RawToken {
    pub(super) name: String,
    pub(super) token: Option<String>,
    pub(super) token_sha256: Option<String>,
    pub(super) token_env: Option<String>,
    /// Stations only.
    pub(super) radars: Option<Vec<String>>,
    pub(super) references: Option<bool>,
}

impl std::fmt::Debug for RawToken {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("RawToken")
            .field("name", &self.name)
            .finish_non_exhaustive()
    }
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub(super) struct RawNetwork {
    #[serde(default = "default_frame")]
    pub(super) frame: String,
    pub(super) master: String,
    #[serde(default = "default_mode")]
    pub(super) mode: Mode,
    pub(super) origin_lat_deg: Option<f64>,
    pub(super) origin_lon_deg: Option<f64>,
}

pub(super) fn default_frame() -> String {
    "flat".into()
}

pub(super) fn default_mode() -> Mode {
    Mode::Sequential
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub(super) struct RawRadar {
    pub(super) id: String,
    pub(super) x_m: Option<f64>,
    pub(super) y_m: Option<f64>,
    pub(super) lat_deg: Option<f64>,
    pub(super) lon_deg: Option<f64>,
    pub(super) alt_m: Option<f64>,
    pub(super) range_sigma_m: f64,
    pub(super) azimuth_sigma_deg: f64,
    pub(super) estimate: Option<Vec<String>>,
    pub(super) coverage_m: Option<f64>,
    pub(super) sac: Option<u8>,
    pub(super) sic: Option<u8>,
    pub(super) sources: Option<Vec<String>>,
    pub(super) noise: Option<NoiseWeighting>,
    pub(super) psr: Option<RawPsr>,
}

/// `[radar.psr]`: the radar's primary channel, registered apart from its secondary.
#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub(super) struct RawPsr {
    pub(super) range_sigma_m: f64,
    pub(super) azimuth_sigma_deg: f64,
    pub(super) estimate: Option<Vec<String>>,
    /// `"ssr"` (the default) or `"psr"`: whose position a combined plot carries.
    pub(super) combined: Option<String>,
}

/// `SERVER__HTTP=127.0.0.1:0` sets `server.http`. The value is read as TOML when it
/// parses as one (numbers, booleans), as a string otherwise.
pub(super) fn apply_override(
    table: &mut toml::Table,
    path: &str,
    value: &str,
) -> Result<(), ConfigError> {
    let keys: Vec<String> = path.split("__").map(|k| k.to_ascii_lowercase()).collect();
    let (last, sections) = keys
        .split_last()
        .ok_or_else(|| invalid(path, "empty override"))?;
    let mut node = table;
    for section in sections {
        node = node
            .entry(section.clone())
            .or_insert_with(|| toml::Value::Table(toml::Table::new()))
            .as_table_mut()
            .ok_or_else(|| invalid(format!("GRIDLOCK_{path}"), "not a table"))?;
    }
    let parsed = format!("v = {value}")
        .parse::<toml::Table>()
        .ok()
        .and_then(|mut t| t.remove("v"))
        .unwrap_or_else(|| toml::Value::String(value.to_string()));
    node.insert(last.clone(), parsed);
    Ok(())
}
