//! Every JSON body the API writes, as a type: the handlers build these and serialize
//! them, and the OpenAPI schemas are derived from the same types.

use serde::Serialize;
use utoipa::ToSchema;

use crate::ingest::asterix::compare::ReportedBias;
use crate::storage::{RunRecord, StoredEstimate};
use crate::tracks::{Position, Quality, TrackView};

/// Every error: `index` and `field` are set for an invalid item of a batch.
#[derive(Debug, Serialize, ToSchema)]
pub struct ErrorBody {
    pub(crate) error: String,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub(crate) index: Option<usize>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub(crate) field: Option<String>,
    /// A run asked of a follower: the leader to ask instead (null while there is none).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub(crate) leader: Option<Option<String>>,
    /// Readiness refused: this instance's place in the cluster.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub(crate) cluster: Option<ClusterBody>,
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
pub(crate) struct ClusterBody {
    pub(crate) instance: String,
    pub(crate) role: crate::cluster::Role,
    /// The leader's epoch (this instance's own while it leads).
    pub(crate) epoch: i64,
    /// The leader as this instance knows it.
    pub(crate) leader: Option<String>,
    /// The newest run whose estimates this instance serves.
    pub(crate) last_run: Option<i64>,
}

/// Ready, with the instance's place in the cluster.
#[derive(Debug, Serialize, ToSchema)]
pub(crate) struct Ready {
    pub(crate) status: &'static str,
    pub(crate) cluster: ClusterBody,
}

#[derive(Debug, Serialize, ToSchema)]
pub struct Accepted {
    pub(crate) accepted: usize,
}

#[derive(Debug, Serialize, ToSchema)]
pub(crate) struct Health {
    pub(crate) status: &'static str,
}

/// What a reload did.
#[derive(Debug, Clone, PartialEq, Serialize, ToSchema)]
pub struct ReloadSummary {
    pub(crate) radars: usize,
    pub(crate) added: usize,
    /// Listener, output or database changes wait for the next start.
    pub(crate) restart_needed: bool,
}

#[derive(Debug, Serialize, ToSchema)]
pub(crate) struct ReloadResponse {
    pub(crate) reloaded: ReloadSummary,
}

/// One radar of the network, its role and what it has sent.
#[derive(Debug, Serialize, ToSchema)]
pub(crate) struct RadarInfo {
    pub(crate) id: String,
    /// `master` or `slave`.
    pub(crate) role: &'static str,
    /// The radar (or `"reference"`) of the estimate in force.
    pub(crate) registered_against: Option<String>,
    /// x_m/y_m or lat_deg/lon_deg/alt_m.
    pub(crate) site: Position,
    pub(crate) range_sigma_m: f64,
    pub(crate) coverage_m: Option<f64>,
    pub(crate) azimuth_sigma_deg: f64,
    pub(crate) estimate: Vec<&'static str>,
    pub(crate) plots_received: u64,
    pub(crate) last_plot_time: Option<f64>,
    /// ASTERIX data source identifier, when configured.
    pub(crate) sac: Option<u8>,
    pub(crate) sic: Option<u8>,
    /// What the radar's CAT034 service messages say, beside gridlock's estimate.
    pub(crate) asterix_service: Option<StationReport>,
    /// The radar's clock against the network's; `null` before its first plot.
    pub(crate) clock: Option<RadarClock>,
}

/// A radar's clock as its plots show it.
#[derive(Debug, Serialize, ToSchema)]
pub(crate) struct RadarClock {
    /// `ok`, `ahead` (plots refused for a time ahead of the service clock, or newest
    /// plot ahead of the network), `behind` (plots arriving outside the window),
    /// `jumping` (plots more than a minute older than the radar's newest) or `drifting`
    /// (the newest run found its clock drifting against GPS time and took it out).
    pub(crate) state: &'static str,
    /// Its newest plot time minus the network's data time.
    pub(crate) offset_s: f64,
    /// Plots refused for a time ahead of the service's clock (`server.max_time_ahead_s`).
    pub(crate) refused_ahead: u64,
    /// Plots that arrived already outside the window, dropped at once.
    pub(crate) stale: u64,
    /// Plots more than a minute older than the radar's newest.
    pub(crate) jumps_back: u64,
    /// Its clock's drift against GPS time in the newest run, seconds an hour (positive:
    /// it gains), with its sigma; `null` where that run could not test it.
    pub(crate) drift_s_per_h: Option<f64>,
    pub(crate) drift_sigma_s_per_h: Option<f64>,
}

/// A radar's own CAT034 report of itself.
#[derive(Debug, Serialize, ToSchema)]
pub(crate) struct StationReport {
    pub(crate) last_message_time: Option<f64>,
    pub(crate) north_markers: u64,
    pub(crate) rotation_period_s: Option<f64>,
    /// I034/120, as reported.
    pub(crate) reported_site: Option<Position>,
    /// I034/090: the station's own range error estimate, metres.
    pub(crate) collimation_range_m: Option<f64>,
    /// I034/090: the station's own azimuth error estimate, degrees.
    pub(crate) collimation_azimuth_deg: Option<f64>,
}

#[derive(Debug, Serialize, ToSchema)]
pub(crate) struct RadarsResponse {
    pub(crate) radars: Vec<RadarInfo>,
}

/// Per radar: the estimate in force (its fields, `in_force: true`) or only the radar's
/// id (`in_force: false`), and the latest attempt when it is a different one.
#[derive(Debug, Serialize, ToSchema)]
#[serde(untagged)]
pub(crate) enum BiasEntry {
    InForce {
        #[serde(flatten)]
        estimate: Box<StoredEstimate>,
        in_force: bool,
        #[serde(skip_serializing_if = "Option::is_none")]
        latest: Option<Box<StoredEstimate>>,
        /// Other systems' CAT063 of this radar, beside gridlock's estimate.
        reported_by: Vec<ReportedBias>,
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
        reported_by: Vec<ReportedBias>,
    },
}

#[derive(Debug, Serialize, ToSchema)]
pub(crate) struct BiasesResponse {
    pub(crate) biases: Vec<BiasEntry>,
}

#[derive(Debug, Serialize, ToSchema)]
pub(crate) struct HistoryResponse {
    pub(crate) radar: String,
    pub(crate) history: Vec<StoredEstimate>,
}

#[derive(Debug, Serialize, ToSchema)]
pub(crate) struct BiasChangesResponse {
    pub(crate) changes: Vec<crate::registration::changes::BiasChange>,
}

#[derive(Debug, Serialize, ToSchema)]
pub(crate) struct RunResponse {
    pub(crate) run: RunRecord,
    pub(crate) results: Vec<StoredEstimate>,
}

#[derive(Debug, Serialize, ToSchema)]
pub(crate) struct RunsResponse {
    pub(crate) runs: Vec<RunRecord>,
}

#[derive(Debug, Serialize, ToSchema)]
pub(crate) struct TracksResponse {
    pub(crate) tracks: Vec<TrackView>,
}

#[derive(Debug, Serialize, ToSchema)]
pub(crate) struct QualityResponse {
    pub(crate) window_s: f64,
    pub(crate) quality: Quality,
}

#[derive(Debug, Serialize, ToSchema)]
pub(crate) struct Latency {
    pub(crate) p50: Option<f64>,
    pub(crate) p99: Option<f64>,
}

/// Inputs refused, by radar (`unknown` when it could not be read) and reason.
#[derive(Debug, Serialize, ToSchema)]
pub(crate) struct Refusal {
    pub(crate) radar: String,
    pub(crate) reason: String,
    pub(crate) count: u64,
}

#[derive(Debug, Serialize, ToSchema)]
pub(crate) struct StatsResponse {
    /// The network's data time (UNIX seconds): the lower median of the radars' newest
    /// plot times, which no single station moves.
    pub(crate) data_time: Option<f64>,
    pub(crate) plots_accepted: u64,
    /// Every input not used, by radar and reason.
    pub(crate) refused: Vec<Refusal>,
    /// Copies of plots already taken (a feed arriving twice or by two paths), used once,
    /// per radar that sent any.
    pub(crate) duplicates: Vec<RadarCount>,
    /// Copies of GPS/ADS-B reference positions already taken, used once.
    pub(crate) reference_duplicates: u64,
    pub(crate) ingest_queue_depth: usize,
    pub(crate) buffer_plots: usize,
    pub(crate) buffer_reference_points: usize,
    pub(crate) evicted_cap: u64,
    pub(crate) evicted_window: u64,
    pub(crate) tracks: usize,
    pub(crate) tcp_connections: usize,
    /// Milliseconds.
    pub(crate) latency_ms: Latency,
    pub(crate) asterix: AsterixCounters,
}

/// A count of one radar's.
#[derive(Debug, Serialize, ToSchema)]
pub(crate) struct RadarCount {
    pub(crate) radar: String,
    pub(crate) count: u64,
}

/// ASTERIX ingest and output counters since start.
#[derive(Debug, Serialize, ToSchema)]
pub(crate) struct AsterixCounters {
    pub(crate) datagrams: u64,
    pub(crate) cat048_records: u64,
    pub(crate) cat034_records: u64,
    pub(crate) cat021_records: u64,
    /// Another system's CAT063 sensor status records: counted, not used.
    pub(crate) cat063_records: u64,
    /// Blocks of other categories, skipped whole.
    pub(crate) other_blocks: u64,
    /// Broken blocks or records (reasons under `gridlock_ingest_rejected_total`).
    pub(crate) decode_errors: u64,
    /// Datagrams the kernel dropped on the UDP listeners (receive buffer full), read
    /// from /proc every second.
    pub(crate) udp_kernel_drops: u64,
    pub(crate) cat048_forwarded_octets: u64,
    /// Plots not re-emitted as corrected CAT048: copies of plots forwarded in the last
    /// minute (a feed reaching the service twice is forwarded once).
    pub(crate) cat048_copies_not_forwarded: u64,
    pub(crate) cat062_records_sent: u64,
    /// CAT063 sensor status records sent (one per radar with a SAC/SIC each time).
    pub(crate) cat063_records_sent: u64,
    /// Output datagrams the socket could not take at once.
    pub(crate) output_dropped_datagrams: u64,
}
