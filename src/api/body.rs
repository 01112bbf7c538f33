//! Every JSON body the API writes, as a type: the handlers build these and serialize
//! them, and the OpenAPI schemas are derived from the same types.

use serde::Serialize;
use utoipa::ToSchema;

use crate::storage::{RunRecord, StoredEstimate};
use crate::tracks::{Position, Quality, TrackView};

/// Every error: `index` and `field` are set for an invalid item of a batch.
#[derive(Debug, Serialize, ToSchema)]
pub struct ErrorBody {
    pub error: String,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub index: Option<usize>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub field: Option<String>,
    /// A run asked of a follower: the leader to ask instead (null while there is none).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub leader: Option<Option<String>>,
    /// Readiness refused: this instance's place in the cluster.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub cluster: Option<ClusterBody>,
}

impl ErrorBody {
    pub fn new(error: String) -> ErrorBody {
        ErrorBody {
            error,
            index: None,
            field: None,
            leader: None,
            cluster: None,
        }
    }
}

/// This instance in the cluster (`GET /api/v1/cluster`).
#[derive(Debug, Clone, Serialize, ToSchema)]
pub struct ClusterBody {
    pub instance: String,
    pub role: crate::cluster::Role,
    /// The leader's epoch (this instance's own while it leads).
    pub epoch: i64,
    /// The leader as this instance knows it.
    pub leader: Option<String>,
    /// The newest run whose estimates this instance serves.
    pub last_run: Option<i64>,
}

/// Ready, with the instance's place in the cluster.
#[derive(Debug, Serialize, ToSchema)]
pub struct Ready {
    pub status: &'static str,
    pub cluster: ClusterBody,
}

#[derive(Debug, Serialize, ToSchema)]
pub struct Accepted {
    pub accepted: usize,
}

#[derive(Debug, Serialize, ToSchema)]
pub struct Health {
    pub status: &'static str,
}

/// What a reload did.
#[derive(Debug, Clone, PartialEq, Serialize, ToSchema)]
pub struct ReloadSummary {
    pub radars: usize,
    pub added: usize,
    /// Listener, output or database changes wait for the next start.
    pub restart_needed: bool,
}

#[derive(Debug, Serialize, ToSchema)]
pub struct ReloadResponse {
    pub reloaded: ReloadSummary,
}

/// One radar of the network, its role and what it has sent.
#[derive(Debug, Serialize, ToSchema)]
pub struct RadarInfo {
    pub id: String,
    /// `master` or `slave`.
    pub role: &'static str,
    /// The radar (or `"reference"`) of the estimate in force.
    pub registered_against: Option<String>,
    /// x_m/y_m or lat_deg/lon_deg/alt_m.
    pub site: Position,
    pub range_sigma_m: f64,
    pub coverage_m: Option<f64>,
    pub azimuth_sigma_deg: f64,
    pub estimate: Vec<&'static str>,
    pub plots_received: u64,
    pub last_plot_time: Option<f64>,
    /// ASTERIX data source identifier, when configured.
    pub sac: Option<u8>,
    pub sic: Option<u8>,
    /// What the radar's CAT034 service messages say, beside gridlock's estimate.
    pub asterix_service: Option<StationReport>,
    /// The radar's clock against the network's; `null` before its first plot.
    pub clock: Option<RadarClock>,
}

/// A radar's clock as its plots show it.
#[derive(Debug, Serialize, ToSchema)]
pub struct RadarClock {
    /// `ok`, `ahead` (plots refused for a time ahead of the service clock, or newest
    /// plot ahead of the network), `behind` (plots arriving outside the window),
    /// `jumping` (plots more than a minute older than the radar's newest) or `drifting`
    /// (the newest run found its clock drifting against GPS time and took it out).
    pub state: &'static str,
    /// Its newest plot time minus the network's data time.
    pub offset_s: f64,
    /// Plots refused for a time ahead of the service's clock (`server.max_time_ahead_s`).
    pub refused_ahead: u64,
    /// Plots that arrived already outside the window, dropped at once.
    pub stale: u64,
    /// Plots more than a minute older than the radar's newest.
    pub jumps_back: u64,
    /// Its clock's drift against GPS time in the newest run, seconds an hour (positive:
    /// it gains), with its sigma; `null` where that run could not test it.
    pub drift_s_per_h: Option<f64>,
    pub drift_sigma_s_per_h: Option<f64>,
}

/// A radar's own CAT034 report of itself.
#[derive(Debug, Serialize, ToSchema)]
pub struct StationReport {
    pub last_message_time: Option<f64>,
    pub north_markers: u64,
    pub rotation_period_s: Option<f64>,
    /// I034/120, as reported.
    pub reported_site: Option<Position>,
    /// I034/090: the station's own range error estimate, metres.
    pub collimation_range_m: Option<f64>,
    /// I034/090: the station's own azimuth error estimate, degrees.
    pub collimation_azimuth_deg: Option<f64>,
}

#[derive(Debug, Serialize, ToSchema)]
pub struct RadarsResponse {
    pub radars: Vec<RadarInfo>,
}

/// Per radar: the estimate in force (its fields, `in_force: true`) or only the radar's
/// id (`in_force: false`), and the latest attempt when it is a different one.
#[derive(Debug, Serialize, ToSchema)]
#[serde(untagged)]
pub enum BiasEntry {
    InForce {
        #[serde(flatten)]
        estimate: Box<StoredEstimate>,
        in_force: bool,
        #[serde(skip_serializing_if = "Option::is_none")]
        latest: Option<Box<StoredEstimate>>,
    },
    NoneInForce {
        radar: String,
        in_force: bool,
        /// Why earlier estimates are not applied (a reload moved the radar's site,
        /// sigmas or SAC/SIC), until a run under the new configuration.
        #[serde(skip_serializing_if = "Option::is_none")]
        stale: Option<String>,
        #[serde(skip_serializing_if = "Option::is_none")]
        latest: Option<Box<StoredEstimate>>,
    },
}

#[derive(Debug, Serialize, ToSchema)]
pub struct BiasesResponse {
    pub biases: Vec<BiasEntry>,
}

#[derive(Debug, Serialize, ToSchema)]
pub struct HistoryResponse {
    pub radar: String,
    pub history: Vec<StoredEstimate>,
}

#[derive(Debug, Serialize, ToSchema)]
pub struct BiasChangesResponse {
    pub changes: Vec<crate::registration::changes::BiasChange>,
}

#[derive(Debug, Serialize, ToSchema)]
pub struct RunResponse {
    pub run: RunRecord,
    pub results: Vec<StoredEstimate>,
}

#[derive(Debug, Serialize, ToSchema)]
pub struct RunsResponse {
    pub runs: Vec<RunRecord>,
}

#[derive(Debug, Serialize, ToSchema)]
pub struct TracksResponse {
    pub tracks: Vec<TrackView>,
}

#[derive(Debug, Serialize, ToSchema)]
pub struct QualityResponse {
    pub window_s: f64,
    pub quality: Quality,
}

#[derive(Debug, Serialize, ToSchema)]
pub struct Latency {
    pub p50: Option<f64>,
    pub p99: Option<f64>,
}

/// Inputs refused, by radar (`unknown` when it could not be read) and reason.
#[derive(Debug, Serialize, ToSchema)]
pub struct Refusal {
    pub radar: String,
    pub reason: String,
    pub count: u64,
}

#[derive(Debug, Serialize, ToSchema)]
pub struct StatsResponse {
    /// The network's data time (UNIX seconds): the lower median of the radars' newest
    /// plot times, which no single station moves.
    pub data_time: Option<f64>,
    pub plots_accepted: u64,
    /// Every input not used, by radar and reason.
    pub refused: Vec<Refusal>,
    /// Copies of plots already taken (a feed arriving twice or by two paths), used once,
    /// per radar that sent any.
    pub duplicates: Vec<RadarCount>,
    /// Copies of GPS/ADS-B reference positions already taken, used once.
    pub reference_duplicates: u64,
    pub ingest_queue_depth: usize,
    pub buffer_plots: usize,
    pub buffer_reference_points: usize,
    pub evicted_cap: u64,
    pub evicted_window: u64,
    pub tracks: usize,
    pub tcp_connections: usize,
    /// Milliseconds.
    pub latency_ms: Latency,
    pub asterix: AsterixCounters,
}

/// A count of one radar's.
#[derive(Debug, Serialize, ToSchema)]
pub struct RadarCount {
    pub radar: String,
    pub count: u64,
}

/// ASTERIX ingest and output counters since start.
#[derive(Debug, Serialize, ToSchema)]
pub struct AsterixCounters {
    pub datagrams: u64,
    pub cat048_records: u64,
    pub cat034_records: u64,
    pub cat021_records: u64,
    /// Blocks of other categories, skipped whole.
    pub other_blocks: u64,
    /// Broken blocks or records (reasons under `gridlock_ingest_rejected_total`).
    pub decode_errors: u64,
    /// Datagrams the kernel dropped on the UDP listeners (receive buffer full), read
    /// from /proc every second.
    pub udp_kernel_drops: u64,
    pub cat048_forwarded_octets: u64,
    /// Plots not re-emitted as corrected CAT048: copies of plots forwarded in the last
    /// minute (a feed reaching the service twice is forwarded once).
    pub cat048_copies_not_forwarded: u64,
    pub cat062_records_sent: u64,
    /// Output datagrams the socket could not take at once.
    pub output_dropped_datagrams: u64,
}
