//! The validated configuration: the network model (`gridlock_core::network`) and the
//! service's server, cluster and ASTERIX sections.

use std::net::SocketAddr;

use serde::Deserialize;

use crate::geometry::SiteGeometry;
use crate::infra::tls::TlsFiles;
pub use crate::network::{
    Anchors, FlatFrameError, Mode, Network, NoiseWeighting, RadarConfig, RegistrationConfig,
    Weighting,
};

/// The service's listeners and storage (`[server]`; a missing key takes its default).
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ServerConfig {
    pub(crate) http: String,
    pub(crate) tcp: String,
    pub database: String,
    pub body_limit_bytes: usize,
    /// Batches waiting for the buffer before ingest answers 503 / stops reading.
    pub ingest_queue: usize,
    /// A track with no plot for this long (data time) is dropped.
    pub(crate) track_timeout_s: f64,
    /// Live tracks in all; past it a new target gets no track until others age out.
    pub max_tracks: usize,
    /// Live tracks any one radar may have started.
    pub max_tracks_per_radar: usize,
    /// Longest target identity (`target` of a plot or reference), in bytes.
    pub max_target_bytes: usize,
    /// Plots and references stamped further ahead of the service's wall clock are
    /// refused (a station's clock, or milliseconds sent for seconds).
    pub(crate) max_time_ahead_s: f64,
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
    pub(crate) tcp_max_unauthenticated: usize,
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
    pub(crate) fn tls(&self) -> Option<TlsFiles> {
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
    pub(crate) instance: String,
    /// How often the leader renews its lease, and how often a follower checks whether
    /// the lease expired.
    pub(crate) heartbeat_s: f64,
    /// How long a leader that stepped down (its lease lost) leaves the lease to the
    /// others before it competes for it again.
    pub(crate) takeover_s: f64,
    /// The lease's time to live, judged by the database's clock: a leader that has not
    /// renewed it for this long is no longer leader (it stops by its own clock first),
    /// and a follower takes over within `lease_ttl_s + heartbeat_s`.
    pub(crate) lease_ttl_s: f64,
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

/// Where an ASTERIX output goes: `HOST:PORT` (UDP, unicast or multicast) or
/// `tcp://HOST:PORT` (a receiver gridlock connects to and streams the blocks to).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize)]
#[serde(try_from = "String")]
pub enum Destination {
    Udp(SocketAddr),
    Tcp(SocketAddr),
}

impl TryFrom<String> for Destination {
    type Error = String;
    fn try_from(s: String) -> Result<Self, Self::Error> {
        let (tcp, address) = match s.strip_prefix("tcp://") {
            Some(rest) => (true, rest),
            None => (false, s.strip_prefix("udp://").unwrap_or(&s)),
        };
        let address: SocketAddr = address
            .parse()
            .map_err(|_| format!("{s:?}: expected IP:PORT (UDP) or tcp://IP:PORT"))?;
        Ok(if tcp {
            Destination::Tcp(address)
        } else {
            Destination::Udp(address)
        })
    }
}

/// ASTERIX listeners, reference quality filter and outputs (`[asterix]`; a missing key
/// takes its default).
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct AsterixConfig {
    pub(crate) udp: Vec<SocketAddr>,
    pub(crate) multicast: Vec<Multicast>,
    pub(crate) tcp: Option<String>,
    /// CAT021 reports below this NACp (MOPS version 1 and later) are not references.
    pub(crate) min_nacp: u8,
    /// The same for NUCp (MOPS version 0).
    pub(crate) min_nucp: u8,
    /// …for NIC, the containment radius (version 1 and later; 5: under 1 NM).
    pub(crate) min_nic: u8,
    /// …for SIL, the source integrity level (version 1 and later; 1: a probability of
    /// exceeding the containment radius known to be at most 10⁻³).
    pub(crate) min_sil: u8,
    /// Where corrected CAT048 plots are re-emitted.
    pub cat048_destinations: Vec<Destination>,
    /// Where fused tracks are sent as CAT062, every `cat062_period_s`.
    pub(crate) cat062_destinations: Vec<Destination>,
    pub(crate) cat062_period_s: f64,
    /// Where each radar's estimate in force is sent as CAT063, every `cat063_period_s`
    /// and on every new run.
    pub cat063_destinations: Vec<Destination>,
    pub(crate) cat063_period_s: f64,
    /// A radar whose newest plot is this far behind the network's data time is said
    /// `not connected` in its CAT063 status.
    pub(crate) cat063_silence_s: f64,
    /// This system's I062/010 and I062/015 (and I063/010, /015).
    pub(crate) system_sac: u8,
    pub(crate) system_sic: u8,
    pub(crate) service_id: u8,
    /// Addresses CAT021 references may come from (empty: any).
    pub reference_sources: Vec<std::net::IpAddr>,
    /// Addresses another system's CAT063 may come from (empty: any); its biases are
    /// shown beside gridlock's, never used.
    pub cat063_sources: Vec<std::net::IpAddr>,
    /// The kernel receive buffer asked for each UDP listener (the kernel caps it at
    /// `net.core.rmem_max`; the size granted is logged). Datagrams the kernel drops
    /// when it is full are counted (`udp_kernel_drops`).
    pub(crate) udp_receive_buffer_bytes: usize,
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
            cat063_destinations: Vec::new(),
            cat063_period_s: 10.0,
            cat063_silence_s: 60.0,
            system_sac: 0,
            system_sic: 1,
            service_id: 1,
            reference_sources: Vec::new(),
            cat063_sources: Vec::new(),
            udp_receive_buffer_bytes: 16 * 1024 * 1024,
        }
    }
}

/// The whole validated configuration: the network the engine reads, and the service's
/// own sections.
#[derive(Debug, Clone)]
pub struct Config {
    pub network: Network,
    pub server: ServerConfig,
    pub asterix: AsterixConfig,
    pub auth: crate::infra::auth::AuthConfig,
    /// The flat frame's origin on the ellipsoid (its x/y are east/north of it in the
    /// tangent plane): needed for ADS-B references and CAT062 positions in that frame.
    pub(crate) origin: Option<SiteGeometry>,
    pub(crate) cluster: ClusterConfig,
}

/// The engine a `server.database` URL names.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Backend {
    Sqlite,
    Postgres,
}

impl Backend {
    /// `sqlite://…` or `postgres://…` (`postgresql://…`); `None` for anything else.
    pub(crate) fn of(url: &str) -> Option<Backend> {
        match url.split_once("://").map(|(scheme, _)| scheme) {
            Some("sqlite") => Some(Backend::Sqlite),
            Some("postgres" | "postgresql") => Some(Backend::Postgres),
            _ => None,
        }
    }
}
