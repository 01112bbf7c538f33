//! Configuration: the TOML network description (frame, master, radars, registration
//! tuning, server), layered with `GRIDLOCK_SECTION__KEY` environment overrides, parsed
//! once into validated domain types. A bad file is refused with the key and the reason.
//!
//! A scenario file for the simulator is a config plus a `[simulation]` table; the loader
//! accepts it so that the same file drives `simulate` and `estimate`.

use std::collections::HashSet;
use std::net::SocketAddr;
use std::path::Path;

use serde::Deserialize;

use crate::domain::params::ParamMask;
use crate::geometry::{Frame, SiteGeometry};
use crate::infra::tls::TlsFiles;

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

/// How the network is adjusted.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize, serde::Serialize, utoipa::ToSchema)]
#[serde(rename_all = "lowercase")]
pub enum Mode {
    /// The seed's method: master first, then each slave against a registered neighbour.
    Sequential,
    /// Every radar from every overlapping pair in one weighted adjustment.
    Joint,
}

impl Mode {
    pub fn as_str(self) -> &'static str {
        match self {
            Mode::Sequential => "sequential",
            Mode::Joint => "joint",
        }
    }
}

impl std::str::FromStr for Mode {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        match s {
            "sequential" => Ok(Mode::Sequential),
            "joint" => Ok(Mode::Joint),
            other => Err(format!(
                "unknown mode {other:?} (expected sequential or joint)"
            )),
        }
    }
}

/// How pairs are weighted in the least squares objective.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize, serde::Serialize)]
#[serde(rename_all = "lowercase")]
pub enum Weighting {
    /// Each pair by the inverse of the sum of both position covariances (the default).
    Covariance,
    /// The seed's plain sum of squares, kept for comparison.
    Unweighted,
}

/// Which noise the solve weights a radar's plots by.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Deserialize, serde::Serialize)]
#[serde(rename_all = "lowercase")]
pub enum NoiseWeighting {
    /// The configured `range_sigma_m` and `azimuth_sigma_deg` (the default).
    #[default]
    Configured,
    /// The noise estimated from the residuals (variance components), iterated to
    /// convergence; the configured sigmas only start it.
    Estimated,
}

/// Which radars GPS/ADS-B reference data may calibrate.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Deserialize, serde::Serialize)]
#[serde(rename_all = "lowercase")]
pub enum Anchors {
    /// Every radar with enough reference pairs (the default): chains only fill the gaps.
    #[default]
    Every,
    /// The master only (the seed's method: every other radar through a chain).
    Master,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct RawFile {
    network: RawNetwork,
    #[serde(default)]
    radar: Vec<RawRadar>,
    #[serde(default)]
    registration: RegistrationConfig,
    #[serde(default)]
    server: ServerConfig,
    #[serde(default)]
    asterix: AsterixConfig,
    #[serde(default)]
    auth: RawAuth,
    #[serde(default)]
    atmosphere: crate::domain::atmosphere::Atmosphere,
    #[serde(default)]
    cluster: ClusterConfig,
}

#[derive(Debug, Default, Deserialize)]
#[serde(deny_unknown_fields)]
struct RawAuth {
    #[serde(default)]
    operator_reads: bool,
    #[serde(default)]
    station: Vec<RawToken>,
    #[serde(default)]
    operator: Vec<RawToken>,
}

/// A token as configured: one of `token`, `token_sha256`, `token_env`.
#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct RawToken {
    name: String,
    token: Option<String>,
    token_sha256: Option<String>,
    token_env: Option<String>,
    /// Stations only.
    radars: Option<Vec<String>>,
    references: Option<bool>,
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
struct RawNetwork {
    #[serde(default = "default_frame")]
    frame: String,
    master: String,
    #[serde(default = "default_mode")]
    mode: Mode,
    origin_lat_deg: Option<f64>,
    origin_lon_deg: Option<f64>,
}

fn default_frame() -> String {
    "flat".into()
}
fn default_mode() -> Mode {
    Mode::Sequential
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct RawRadar {
    id: String,
    x_m: Option<f64>,
    y_m: Option<f64>,
    lat_deg: Option<f64>,
    lon_deg: Option<f64>,
    alt_m: Option<f64>,
    range_sigma_m: f64,
    azimuth_sigma_deg: f64,
    estimate: Option<Vec<String>>,
    coverage_m: Option<f64>,
    sac: Option<u8>,
    sic: Option<u8>,
    sources: Option<Vec<String>>,
    noise: Option<NoiseWeighting>,
}

/// One radar of the network, validated.
#[derive(Debug, Clone)]
pub struct RadarConfig {
    pub id: String,
    /// Configured (surveyed) site, in the network's frame.
    pub site: SiteGeometry,
    pub range_sigma_m: f64,
    pub azimuth_sigma_rad: f64,
    /// Which bias parameters are estimated; the others are held at 0.
    pub estimate: ParamMask,
    /// Instrumented range, for display only.
    pub coverage_m: Option<f64>,
    /// ASTERIX data source identifier (I048/010, I034/010).
    pub sac_sic: Option<(u8, u8)>,
    /// Addresses ASTERIX for this radar may come from (empty: any).
    pub sources: Vec<std::net::IpAddr>,
    /// Weighting by configured or estimated noise (`[registration] noise` unless the
    /// radar overrides it).
    pub noise: NoiseWeighting,
}

impl RadarConfig {
    /// Whether an estimate made under `earlier` still describes this radar: the same
    /// surveyed site, noise and ASTERIX source. A reload that moves any of them makes the
    /// radar's earlier estimates stale.
    pub fn same_geometry(&self, earlier: &RadarConfig) -> bool {
        self.site.origin == earlier.site.origin
            && self.range_sigma_m == earlier.range_sigma_m
            && self.azimuth_sigma_rad == earlier.azimuth_sigma_rad
            && self.sac_sic == earlier.sac_sic
    }
}

/// Registration tuning (`[registration]`; a missing key takes its default).
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct RegistrationConfig {
    /// Plots older than this, relative to the newest, are not used.
    pub window_s: f64,
    /// Longest gap the time alignment may interpolate across.
    pub max_gap_s: f64,
    /// Fewest inlier pairs for an estimate.
    pub min_pairs: usize,
    /// Outlier gate on a pair's squared Mahalanobis distance (2 degrees of freedom).
    pub gate_chi2: f64,
    /// Largest condition number of the scaled information matrix for acceptance.
    pub max_condition: f64,
    /// Largest chi²/dof for acceptance: beyond it the noise model does not hold.
    pub max_chi2_per_dof: f64,
    pub weighting: Weighting,
    /// The network's noise weighting; a `[[radar]]` may override it.
    pub noise: NoiseWeighting,
    /// Which radars the reference data calibrates.
    pub anchors: Anchors,
    /// Sequential mode: an anchored radar is calibrated on its references together with
    /// up to this many anchored neighbours, the best-covered ones (0: references alone).
    pub anchor_neighbours: usize,
    /// A parameter this many combined sigmas from its baseline is a bias change.
    pub bias_change_sigmas: f64,
    /// Association's 1σ position uncertainty of a radar without an accepted estimate:
    /// the raw biases the first gate must tolerate.
    pub association_sigma_m: f64,
    /// Background re-registration period of the service.
    pub interval_s: f64,
    /// Memory bound of the service's time-alignment buffer, in plots.
    pub buffer_max_plots: usize,
}

impl Default for RegistrationConfig {
    fn default() -> Self {
        RegistrationConfig {
            window_s: 900.0,
            max_gap_s: 12.0,
            min_pairs: 20,
            gate_chi2: 16.0,
            max_condition: 1.0e4,
            max_chi2_per_dof: 4.0,
            weighting: Weighting::Covariance,
            noise: NoiseWeighting::Configured,
            anchors: Anchors::Every,
            anchor_neighbours: 2,
            bias_change_sigmas: 5.0,
            association_sigma_m: 3000.0,
            interval_s: 10.0,
            buffer_max_plots: 2_000_000,
        }
    }
}

/// The service's listeners and storage (`[server]`; a missing key takes its default).
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ServerConfig {
    pub http: String,
    pub tcp: String,
    pub database: String,
    pub body_limit_bytes: usize,
    /// Batches waiting for the buffer before ingest answers 503 / stops reading.
    pub ingest_queue: usize,
    /// A track with no plot for this long (data time) is dropped.
    pub track_timeout_s: f64,
    /// Live tracks in all; past it a new target gets no track until others age out.
    pub max_tracks: usize,
    /// Live tracks any one radar may have started.
    pub max_tracks_per_radar: usize,
    /// Longest target identity (`target` of a plot or reference), in bytes.
    pub max_target_bytes: usize,
    /// Plots and references stamped further ahead of the service's wall clock are
    /// refused (a station's clock, or milliseconds sent for seconds).
    pub max_time_ahead_s: f64,
    /// Deadline for graceful shutdown.
    pub shutdown_timeout_s: f64,
    /// Concurrent TCP stations; one more is told so and closed.
    pub tcp_max_connections: usize,
    /// A TCP connection silent for this long is closed.
    pub tcp_idle_timeout_s: f64,
    /// Longest NDJSON line over TCP.
    pub tcp_max_line_bytes: usize,
    /// A TCP client that does not read an error reply within this is disconnected.
    pub tcp_write_timeout_s: f64,
    /// Concurrent HTTP connections; more are closed at once.
    pub http_max_connections: usize,
    /// Concurrent connections from one address, on each listener (with tokens on the
    /// NDJSON TCP listener: authenticated ones).
    pub max_connections_per_address: usize,
    /// With tokens: NDJSON TCP connections that have not sent their handshake yet, in
    /// all and per address, beside the authenticated ones; when full the oldest is closed.
    pub tcp_max_unauthenticated: usize,
    pub tcp_max_unauthenticated_per_address: usize,
    /// A request not answered within this (a slow upload included) gets 408.
    pub request_timeout_s: f64,
    /// A connection that has not sent a request's headers within this is closed.
    pub header_timeout_s: f64,
    /// PEM certificate chain and private key (both or neither): HTTP and the NDJSON
    /// TCP listener then speak TLS only.
    pub tls_cert: Option<std::path::PathBuf>,
    pub tls_key: Option<std::path::PathBuf>,
}

impl ServerConfig {
    /// The TLS files, when configured.
    pub fn tls(&self) -> Option<TlsFiles> {
        self.tls_cert
            .clone()
            .zip(self.tls_key.clone())
            .map(|(cert, key)| TlsFiles { cert, key })
    }
}

impl Default for ServerConfig {
    fn default() -> Self {
        ServerConfig {
            http: "127.0.0.1:8080".into(),
            tcp: "127.0.0.1:7001".into(),
            database: "sqlite://gridlock.db".into(),
            body_limit_bytes: 16 * 1024 * 1024,
            ingest_queue: 256,
            track_timeout_s: 60.0,
            max_tracks: 20_000,
            max_tracks_per_radar: 5_000,
            max_target_bytes: 64,
            max_time_ahead_s: 10.0,
            shutdown_timeout_s: 10.0,
            tcp_max_connections: 1024,
            tcp_idle_timeout_s: 300.0,
            tcp_max_line_bytes: 64 * 1024,
            tcp_write_timeout_s: 10.0,
            http_max_connections: 1024,
            max_connections_per_address: 64,
            tcp_max_unauthenticated: 64,
            tcp_max_unauthenticated_per_address: 8,
            request_timeout_s: 30.0,
            header_timeout_s: 10.0,
            tls_cert: None,
            tls_key: None,
        }
    }
}

/// This instance among others on one PostgreSQL database (`[cluster]`). With SQLite
/// the one instance always leads.
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ClusterConfig {
    /// This instance's name, unique in the cluster (default: the host name).
    pub instance: String,
    /// How often the leader renews its lease, and how often a follower checks whether
    /// the lease expired.
    pub heartbeat_s: f64,
    /// How long a leader that stepped down (its lease lost) leaves the lease to the
    /// others before it competes for it again.
    pub takeover_s: f64,
    /// The lease's time to live, judged by the database's clock: a leader that has not
    /// renewed it for this long is no longer leader (it stops by its own clock first),
    /// and a follower takes over within `lease_ttl_s + heartbeat_s`.
    pub lease_ttl_s: f64,
}

impl Default for ClusterConfig {
    fn default() -> Self {
        ClusterConfig {
            instance: host_name(),
            heartbeat_s: 0.5,
            takeover_s: 1.5,
            lease_ttl_s: 2.5,
        }
    }
}

/// The machine's host name (Linux), or "gridlock".
fn host_name() -> String {
    std::fs::read_to_string("/proc/sys/kernel/hostname")
        .ok()
        .or_else(|| std::env::var("HOSTNAME").ok())
        .map(|h| h.trim().to_string())
        .filter(|h| !h.is_empty())
        .unwrap_or_else(|| "gridlock".into())
}

/// A UDP multicast group to join.
#[derive(Debug, Clone, PartialEq, Eq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Multicast {
    pub group: std::net::Ipv4Addr,
    pub port: u16,
    /// Address of the interface to join on (`0.0.0.0`: the kernel's choice).
    #[serde(default = "unspecified")]
    pub interface: std::net::Ipv4Addr,
}

fn unspecified() -> std::net::Ipv4Addr {
    std::net::Ipv4Addr::UNSPECIFIED
}

/// ASTERIX listeners, reference quality filter and outputs (`[asterix]`; a missing key
/// takes its default).
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct AsterixConfig {
    pub udp: Vec<SocketAddr>,
    pub multicast: Vec<Multicast>,
    pub tcp: Option<String>,
    /// CAT021 reports below this NACp (MOPS version 1 and later) are not references.
    pub min_nacp: u8,
    /// The same for NUCp (MOPS version 0).
    pub min_nucp: u8,
    /// …for NIC, the containment radius (version 1 and later; 5: under 1 NM).
    pub min_nic: u8,
    /// …for SIL, the source integrity level (version 1 and later; 1: a probability of
    /// exceeding the containment radius known to be at most 10⁻³).
    pub min_sil: u8,
    /// Where corrected CAT048 plots are re-emitted.
    pub cat048_destinations: Vec<SocketAddr>,
    /// Where fused tracks are sent as CAT062, every `cat062_period_s`.
    pub cat062_destinations: Vec<SocketAddr>,
    pub cat062_period_s: f64,
    /// This system's I062/010 and I062/015.
    pub system_sac: u8,
    pub system_sic: u8,
    pub service_id: u8,
    /// Addresses CAT021 references may come from (empty: any).
    pub reference_sources: Vec<std::net::IpAddr>,
    /// The kernel receive buffer asked for each UDP listener (the kernel caps it at
    /// `net.core.rmem_max`; the size granted is logged). Datagrams the kernel drops
    /// when it is full are counted (`udp_kernel_drops`).
    pub udp_receive_buffer_bytes: usize,
}

impl Default for AsterixConfig {
    fn default() -> Self {
        AsterixConfig {
            udp: Vec::new(),
            multicast: Vec::new(),
            tcp: None,
            min_nacp: 8,
            min_nucp: 5,
            min_nic: 5,
            min_sil: 1,
            cat048_destinations: Vec::new(),
            cat062_destinations: Vec::new(),
            cat062_period_s: 1.0,
            system_sac: 0,
            system_sic: 1,
            service_id: 1,
            reference_sources: Vec::new(),
            udp_receive_buffer_bytes: 16 * 1024 * 1024,
        }
    }
}

/// Mean earth radius.
const EARTH_RADIUS_M: f64 = 6_371_000.0;
/// The reach assumed for a radar without `coverage_m`.
const ASSUMED_COVERAGE_M: f64 = 250_000.0;

/// The flat plane's own error at the radar where it is largest.
#[derive(Debug, Clone, PartialEq)]
pub struct FlatFrameError {
    pub radar: String,
    pub error_m: f64,
    /// The smallest configured range noise.
    pub noise_m: f64,
}

impl std::fmt::Display for FlatFrameError {
    fn fmt(&self, f: &mut std::fmt::Formatter) -> std::fmt::Result {
        write!(
            f,
            "the flat frame's own error reaches about {:.0} m at radar {} (earth curvature over its distance from the origin), more than the radars' {:.0} m noise: for real radars use frame = \"wgs84\" (data simulated in the plane are exact)",
            self.error_m, self.radar, self.noise_m
        )
    }
}

/// The whole validated configuration.
#[derive(Debug, Clone)]
pub struct Config {
    pub frame: Frame,
    pub master: usize,
    pub mode: Mode,
    pub radars: Vec<RadarConfig>,
    pub registration: RegistrationConfig,
    pub server: ServerConfig,
    pub asterix: AsterixConfig,
    pub auth: crate::infra::auth::AuthConfig,
    /// The day's atmosphere: turns flight levels into heights.
    pub atmosphere: crate::domain::atmosphere::Atmosphere,
    /// The flat frame's origin on the ellipsoid (its x/y are east/north of it in the
    /// tangent plane): needed for ADS-B references and CAT062 positions in that frame.
    pub origin: Option<SiteGeometry>,
    pub cluster: ClusterConfig,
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
        Self::validate(raw, &env)
    }

    fn validate(
        raw: RawFile,
        env: &std::collections::HashMap<String, String>,
    ) -> Result<Config, ConfigError> {
        let frame = match raw.network.frame.as_str() {
            "flat" => Frame::Flat,
            "wgs84" => Frame::Wgs84,
            other => {
                return Err(invalid(
                    "network.frame",
                    format!("unknown frame {other:?} (expected \"flat\" or \"wgs84\")"),
                ));
            }
        };
        if raw.radar.is_empty() {
            return Err(invalid("radar", "at least one [[radar]] is required"));
        }
        // The buffer keeps a plot's radar in 16 bits.
        if raw.radar.len() > usize::from(u16::MAX) {
            return Err(invalid("radar", "at most 65 535 radars"));
        }
        let mut seen = HashSet::new();
        let mut radars = Vec::with_capacity(raw.radar.len());
        for (i, r) in raw.radar.into_iter().enumerate() {
            let key = |k: &str| format!("radar[{i}].{k}");
            if r.id.is_empty() {
                return Err(invalid(key("id"), "must not be empty"));
            }
            if !seen.insert(r.id.clone()) {
                return Err(invalid(key("id"), format!("duplicate radar id {:?}", r.id)));
            }
            let site = match frame {
                Frame::Flat => {
                    let x = r.x_m.ok_or_else(|| invalid(key("x_m"), "missing site"))?;
                    let y = r.y_m.ok_or_else(|| invalid(key("y_m"), "missing site"))?;
                    finite(&key("x_m"), x)?;
                    finite(&key("y_m"), y)?;
                    SiteGeometry::flat(x, y)
                }
                Frame::Wgs84 => {
                    let lat = r
                        .lat_deg
                        .ok_or_else(|| invalid(key("lat_deg"), "missing site"))?;
                    let lon = r
                        .lon_deg
                        .ok_or_else(|| invalid(key("lon_deg"), "missing site"))?;
                    let alt = r.alt_m.unwrap_or(0.0);
                    if !(-90.0..=90.0).contains(&lat) {
                        return Err(invalid(key("lat_deg"), "must be within [-90, 90]"));
                    }
                    if !(-180.0..=360.0).contains(&lon) {
                        return Err(invalid(key("lon_deg"), "must be within [-180, 360]"));
                    }
                    finite(&key("alt_m"), alt)?;
                    SiteGeometry::geodetic(lat.to_radians(), lon.to_radians(), alt)
                }
            };
            positive(&key("range_sigma_m"), r.range_sigma_m)?;
            positive(&key("azimuth_sigma_deg"), r.azimuth_sigma_deg)?;
            let estimate = match r.estimate {
                None => ParamMask::default(),
                Some(names) => ParamMask::from_names(&names)
                    .map_err(|reason| invalid(key("estimate"), reason))?,
            };
            if let Some(c) = r.coverage_m {
                positive(&key("coverage_m"), c)?;
            }
            let sac_sic = match (r.sac, r.sic) {
                (Some(a), Some(b)) => Some((a, b)),
                (None, None) => None,
                _ => return Err(invalid(key("sac"), "sac and sic go together")),
            };
            if let Some(id) = sac_sic
                && radars.iter().any(|o: &RadarConfig| o.sac_sic == Some(id))
            {
                return Err(invalid(
                    key("sic"),
                    format!("sac {} sic {} is already another radar's", id.0, id.1),
                ));
            }
            let sources = ips(&key("sources"), r.sources.unwrap_or_default())?;
            radars.push(RadarConfig {
                sources,
                sac_sic,
                coverage_m: r.coverage_m,
                id: r.id,
                site,
                range_sigma_m: r.range_sigma_m,
                azimuth_sigma_rad: r.azimuth_sigma_deg.to_radians(),
                estimate,
                noise: r.noise.unwrap_or(raw.registration.noise),
            });
        }
        let master = radars
            .iter()
            .position(|r| r.id == raw.network.master)
            .ok_or_else(|| {
                invalid(
                    "network.master",
                    format!(
                        "unknown master {:?}: no [[radar]] has this id",
                        raw.network.master
                    ),
                )
            })?;

        let g = raw.registration;
        positive("registration.window_s", g.window_s)?;
        positive("registration.max_gap_s", g.max_gap_s)?;
        positive("registration.gate_chi2", g.gate_chi2)?;
        positive("registration.max_condition", g.max_condition)?;
        positive("registration.max_chi2_per_dof", g.max_chi2_per_dof)?;
        positive("registration.interval_s", g.interval_s)?;
        positive("registration.bias_change_sigmas", g.bias_change_sigmas)?;
        positive("registration.association_sigma_m", g.association_sigma_m)?;
        if g.min_pairs == 0 {
            return Err(invalid("registration.min_pairs", "must be at least 1"));
        }
        if g.buffer_max_plots == 0 {
            return Err(invalid(
                "registration.buffer_max_plots",
                "must be at least 1",
            ));
        }
        let s = raw.server;
        database_url(&s.database)?;
        let c = raw.cluster;
        positive("cluster.heartbeat_s", c.heartbeat_s)?;
        if c.takeover_s.is_nan() || c.takeover_s <= 2.0 * c.heartbeat_s {
            return Err(invalid(
                "cluster.takeover_s",
                "must be more than twice cluster.heartbeat_s (a leader's time to notice a lost session)",
            ));
        }
        positive("cluster.lease_ttl_s", c.lease_ttl_s)?;
        if c.lease_ttl_s < 2.0 * c.heartbeat_s {
            return Err(invalid(
                "cluster.lease_ttl_s",
                "must be at least twice cluster.heartbeat_s (a leader renews at least twice a lease)",
            ));
        }
        let name_ok = |n: &str| {
            (1..=48).contains(&n.len())
                && n.bytes()
                    .all(|b| b.is_ascii_alphanumeric() || b"-_.".contains(&b))
        };
        if !name_ok(&c.instance) {
            return Err(invalid(
                "cluster.instance",
                format!("{:?}: 1 to 48 letters, digits, '-', '_' or '.'", c.instance),
            ));
        }
        positive("server.track_timeout_s", s.track_timeout_s)?;
        positive("server.shutdown_timeout_s", s.shutdown_timeout_s)?;
        positive("server.tcp_idle_timeout_s", s.tcp_idle_timeout_s)?;
        positive("server.tcp_write_timeout_s", s.tcp_write_timeout_s)?;
        positive("server.request_timeout_s", s.request_timeout_s)?;
        positive("server.header_timeout_s", s.header_timeout_s)?;
        positive("server.max_time_ahead_s", s.max_time_ahead_s)?;
        for (key, v) in [
            ("server.tcp_max_connections", s.tcp_max_connections),
            ("server.max_tracks", s.max_tracks),
            ("server.max_tracks_per_radar", s.max_tracks_per_radar),
            ("server.max_target_bytes", s.max_target_bytes),
            ("server.http_max_connections", s.http_max_connections),
            (
                "server.max_connections_per_address",
                s.max_connections_per_address,
            ),
            ("server.tcp_max_unauthenticated", s.tcp_max_unauthenticated),
            (
                "server.tcp_max_unauthenticated_per_address",
                s.tcp_max_unauthenticated_per_address,
            ),
        ] {
            if v == 0 {
                return Err(invalid(key, "must be at least 1"));
            }
        }
        if s.tls_cert.is_some() != s.tls_key.is_some() {
            return Err(invalid(
                "server.tls_cert",
                "tls_cert and tls_key go together",
            ));
        }
        if s.tcp_max_line_bytes < 256 {
            return Err(invalid("server.tcp_max_line_bytes", "must be at least 256"));
        }
        if s.body_limit_bytes == 0 {
            return Err(invalid("server.body_limit_bytes", "must be at least 1"));
        }
        if s.ingest_queue == 0 {
            return Err(invalid("server.ingest_queue", "must be at least 1"));
        }
        let origin = match (raw.network.origin_lat_deg, raw.network.origin_lon_deg) {
            (Some(lat), Some(lon)) if frame == Frame::Flat => {
                if !(-90.0..=90.0).contains(&lat) || !(-180.0..=360.0).contains(&lon) {
                    return Err(invalid("network.origin_lat_deg", "not a position"));
                }
                Some(SiteGeometry::geodetic(
                    lat.to_radians(),
                    lon.to_radians(),
                    0.0,
                ))
            }
            (None, None) => None,
            (Some(_), Some(_)) => {
                return Err(invalid(
                    "network.origin_lat_deg",
                    "only the flat frame has an origin",
                ));
            }
            _ => {
                return Err(invalid(
                    "network.origin_lat_deg",
                    "origin_lat_deg and origin_lon_deg go together",
                ));
            }
        };
        validate_asterix(&raw.asterix)?;
        let atmosphere = raw.atmosphere;
        if !(800.0..=1100.0).contains(&atmosphere.qnh_hpa) {
            return Err(invalid(
                "atmosphere.qnh_hpa",
                "must be within [800, 1100] hPa",
            ));
        }
        if !(-80.0..=80.0).contains(&atmosphere.temperature_deviation_c) {
            return Err(invalid(
                "atmosphere.temperature_deviation_c",
                "must be within [-80, 80] K",
            ));
        }
        finite(
            "atmosphere.geoid_undulation_m",
            atmosphere.geoid_undulation_m,
        )?;
        let auth = validate_auth(raw.auth, &radars, env)?;
        Ok(Config {
            atmosphere,
            auth,
            asterix: raw.asterix,
            origin,
            frame,
            master,
            mode: raw.network.mode,
            radars,
            registration: g,
            server: s,
            cluster: c,
        })
    }

    /// Every radar with its index, in config order.
    pub fn indexed_radars(&self) -> impl Iterator<Item = (crate::domain::RadarIdx, &RadarConfig)> {
        self.radars
            .iter()
            .enumerate()
            .map(|(i, r)| (crate::domain::RadarIdx(i), r))
    }

    /// One configured radar.
    pub fn radar(&self, r: crate::domain::RadarIdx) -> &RadarConfig {
        &self.radars[r.index()]
    }

    /// In the flat frame, the error of the plane itself where it is larger than the
    /// radars' noise. A radar at distance D from the plane's origin has its local
    /// horizontal tilted by D/R, which foreshortens its ranges by about ρ·D²/(2R²): an
    /// error that looks like data, with χ²/dof near 1 (docs/ESTIMATOR.md). Data simulated
    /// in the plane do not have it; real radars do.
    pub fn flat_frame_error(&self) -> Option<FlatFrameError> {
        if self.frame != Frame::Flat {
            return None;
        }
        let noise_m = self
            .radars
            .iter()
            .map(|r| r.range_sigma_m)
            .fold(f64::INFINITY, f64::min);
        self.radars
            .iter()
            .map(|r| {
                let d = r.site.origin.x.hypot(r.site.origin.y);
                let reach = r.coverage_m.unwrap_or(ASSUMED_COVERAGE_M);
                FlatFrameError {
                    radar: r.id.clone(),
                    error_m: reach * d * d / (2.0 * EARTH_RADIUS_M * EARTH_RADIUS_M),
                    noise_m,
                }
            })
            .max_by(|a, b| a.error_m.total_cmp(&b.error_m))
            .filter(|e| e.error_m > e.noise_m)
    }

    /// Index of a radar by id.
    pub fn radar_index(&self, id: &str) -> Option<usize> {
        self.radars.iter().position(|r| r.id == id)
    }
}

/// The engine a `server.database` URL names.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Backend {
    Sqlite,
    Postgres,
}

impl Backend {
    /// `sqlite://…` or `postgres://…` (`postgresql://…`); `None` for anything else.
    pub fn of(url: &str) -> Option<Backend> {
        match url.split_once("://").map(|(scheme, _)| scheme) {
            Some("sqlite") => Some(Backend::Sqlite),
            Some("postgres" | "postgresql") => Some(Backend::Postgres),
            _ => None,
        }
    }
}

fn database_url(url: &str) -> Result<(), ConfigError> {
    Backend::of(url).map(drop).ok_or_else(|| {
        invalid(
            "server.database",
            "expected sqlite://PATH or postgres://USER@HOST/DATABASE",
        )
    })
}

fn validate_asterix(a: &AsterixConfig) -> Result<(), ConfigError> {
    for (i, m) in a.multicast.iter().enumerate() {
        if !m.group.is_multicast() {
            return Err(invalid(
                format!("asterix.multicast[{i}].group"),
                format!("{} is not a multicast group", m.group),
            ));
        }
    }
    if a.min_nacp > 11 {
        return Err(invalid("asterix.min_nacp", "NACp runs from 0 to 11"));
    }
    if a.min_nucp > 9 {
        return Err(invalid("asterix.min_nucp", "NUCp runs from 0 to 9"));
    }
    if a.min_nic > 11 {
        return Err(invalid("asterix.min_nic", "NIC runs from 0 to 11"));
    }
    if a.min_sil > 3 {
        return Err(invalid("asterix.min_sil", "SIL runs from 0 to 3"));
    }
    positive("asterix.cat062_period_s", a.cat062_period_s)
}

fn ips(key: &str, list: Vec<String>) -> Result<Vec<std::net::IpAddr>, ConfigError> {
    list.iter()
        .map(|s| s.parse().map_err(|e| invalid(key, format!("{s:?}: {e}"))))
        .collect()
}

fn validate_auth(
    a: RawAuth,
    radars: &[RadarConfig],
    env: &std::collections::HashMap<String, String>,
) -> Result<crate::infra::auth::AuthConfig, ConfigError> {
    use crate::infra::auth::{AuthConfig, Operator, Station, TokenHash};
    let hash = |key: &str, t: &RawToken| -> Result<TokenHash, ConfigError> {
        match (&t.token, &t.token_sha256, &t.token_env) {
            (Some(token), None, None) if token.len() >= 16 => Ok(TokenHash::of(token)),
            (Some(_), None, None) => Err(invalid(key, "a token needs at least 16 characters")),
            (None, Some(h), None) => TokenHash::from_hex(h)
                .ok_or_else(|| invalid(key, "token_sha256 must be 64 hex digits")),
            (None, None, Some(var)) => match env.get(var) {
                Some(token) if token.len() >= 16 => Ok(TokenHash::of(token)),
                Some(_) => Err(invalid(key, format!("${var} needs at least 16 characters"))),
                None => Err(invalid(
                    key,
                    format!("environment variable {var} is not set"),
                )),
            },
            _ => Err(invalid(
                key,
                "give exactly one of token, token_sha256, token_env",
            )),
        }
    };
    let mut stations = Vec::new();
    for (i, t) in a.station.iter().enumerate() {
        let key = format!("auth.station[{i}]");
        let mut allowed = Vec::new();
        for id in t.radars.iter().flatten() {
            let r = radars
                .iter()
                .position(|r| &r.id == id)
                .ok_or_else(|| invalid(format!("{key}.radars"), format!("unknown radar {id:?}")))?;
            allowed.push(crate::domain::RadarIdx(r));
        }
        stations.push(Station {
            name: t.name.clone(),
            hash: hash(&key, t)?,
            radars: allowed,
            references: t.references.unwrap_or(false),
        });
    }
    let mut operators = Vec::new();
    for (i, t) in a.operator.iter().enumerate() {
        let key = format!("auth.operator[{i}]");
        if t.radars.is_some() || t.references.is_some() {
            return Err(invalid(key, "radars and references are for stations"));
        }
        operators.push(Operator {
            name: t.name.clone(),
            hash: hash(&key, t)?,
        });
    }
    let all: Vec<&TokenHash> = stations
        .iter()
        .map(|s| &s.hash)
        .chain(operators.iter().map(|o| &o.hash))
        .collect();
    for (i, h) in all.iter().enumerate() {
        if all[..i].contains(h) {
            return Err(invalid("auth", "two principals share a token"));
        }
    }
    Ok(AuthConfig {
        stations,
        operators,
        operator_reads: a.operator_reads,
    })
}

fn finite(key: &str, v: f64) -> Result<(), ConfigError> {
    if v.is_finite() {
        Ok(())
    } else {
        Err(invalid(key, "must be a finite number"))
    }
}

fn positive(key: &str, v: f64) -> Result<(), ConfigError> {
    if v.is_finite() && v > 0.0 {
        Ok(())
    } else {
        Err(invalid(key, format!("must be a positive number, got {v}")))
    }
}

/// `SERVER__HTTP=127.0.0.1:0` sets `server.http`. The value is read as TOML when it
/// parses as one (numbers, booleans), as a string otherwise.
fn apply_override(table: &mut toml::Table, path: &str, value: &str) -> Result<(), ConfigError> {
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

pub mod fixture;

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
        assert_eq!(c.flat_frame_error(), None);
        let far = Config::from_toml(&GOOD.replace("x_m = 100000.0", "x_m = 400000.0")).unwrap();
        let e = far.flat_frame_error().unwrap();
        assert_eq!(e.radar, "B");
        assert!((e.error_m - 492.8).abs() < 1.0, "{e:?}");
        assert!(e.to_string().contains("wgs84"));
    }

    #[test]
    fn parses_a_good_file() {
        let c = Config::from_toml(GOOD).unwrap();
        assert_eq!(c.radars.len(), 2);
        assert_eq!(c.master, 0);
        assert_eq!(c.mode, Mode::Sequential);
        assert_eq!(c.registration.min_pairs, 20);
        assert_eq!(c.radars[1].estimate.count(), 5);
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
        assert_eq!(c.registration.min_pairs, 7);
    }
}
