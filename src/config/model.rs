//! The validated configuration: the network (frame, master, radars), registration
//! settings, server, cluster and ASTERIX sections, as the service and the engine read them.

use std::net::SocketAddr;

use serde::Deserialize;

use crate::domain::params::ParamMask;
use crate::geometry::{Frame, SiteGeometry};
use crate::infra::tls::TlsFiles;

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
pub(super) fn host_name() -> String {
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

pub(super) fn unspecified() -> std::net::Ipv4Addr {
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
pub(super) const EARTH_RADIUS_M: f64 = 6_371_000.0;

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

/// The reach assumed for a radar without `coverage_m`.
const ASSUMED_COVERAGE_M: f64 = 250_000.0;

impl Config {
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
