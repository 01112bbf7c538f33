//! The OpenAPI 3.1 document. Paths come from the `#[utoipa::path]` attribute on each
//! handler and are collected by the same `OpenApiRouter` that builds the router, so a
//! route cannot be served without being documented. The schemas below describe the JSON
//! bodies the handlers write.

use utoipa::{OpenApi, ToSchema};

use crate::registration::Status;
use crate::registration::params::NamedParams;
use crate::storage::RunRecord;
use crate::tracks::{Position, Quality, RadarView, TrackView};

#[derive(OpenApi)]
#[openapi(
    info(
        title = "gridlock",
        description = "Radar network registration service: plots in, bias estimates and corrected tracks out."
    ),
    components(schemas(
        ErrorBody,
        Accepted,
        PlotInput,
        ReferenceInput,
        Estimate,
        Status,
        NamedParams,
        RadarsResponse,
        RadarInfo,
        RadarServiceStatus,
        ReloadSummary,
        ReloadResponse,
        AsterixCounters,
        BiasesResponse,
        HistoryResponse,
        RunResponse,
        RunsResponse,
        RunRecord,
        TracksResponse,
        TrackView,
        RadarView,
        Position,
        QualityResponse,
        Quality,
        StatsResponse,
        Latency,
        Health
    ))
)]
pub struct ApiDoc;

/// The answers of both ingest routes.
#[derive(utoipa::IntoResponses)]
pub enum IngestResponses {
    #[response(status = 202, description = "The whole batch was accepted")]
    Accepted(Accepted),
    #[response(status = 400, description = "Malformed JSON, with line and column")]
    Malformed(ErrorBody),
    #[response(
        status = 401,
        description = "Tokens are configured and none (or an unknown one) was given"
    )]
    Unauthorized(ErrorBody),
    #[response(
        status = 403,
        description = "The token may not send this (a plot for another radar: `index` names it)"
    )]
    Forbidden(ErrorBody),
    #[response(status = 413, description = "Body over the configured limit")]
    TooLarge(ErrorBody),
    #[response(
        status = 422,
        description = "An invalid item: nothing of the batch is stored"
    )]
    Invalid(ErrorBody),
    #[response(
        status = 503,
        description = "Ingest queue full; retry after the Retry-After header"
    )]
    Overloaded(ErrorBody),
}

/// Every error: `index` and `field` are set for an invalid item of a batch.
#[derive(ToSchema)]
pub struct ErrorBody {
    pub error: String,
    pub index: Option<usize>,
    pub field: Option<String>,
}

#[derive(ToSchema)]
pub struct Accepted {
    pub accepted: usize,
}

#[derive(ToSchema)]
pub struct ReloadSummary {
    pub radars: usize,
    pub added: usize,
    /// Listener, output or database changes wait for the next start.
    pub restart_needed: bool,
}

#[derive(ToSchema)]
pub struct ReloadResponse {
    pub reloaded: ReloadSummary,
}

/// A radar plot (NDJSON line or array item). Unknown fields are ignored.
#[derive(ToSchema)]
pub struct PlotInput {
    pub radar: String,
    /// Seconds since the UNIX epoch.
    pub time: f64,
    /// Slant range, > 0.
    pub range_m: f64,
    /// Clockwise from north, [0, 360).
    pub azimuth_deg: f64,
    pub target: Option<String>,
    /// Height above the WGS84 ellipsoid; required in the wgs84 frame.
    pub altitude_m: Option<f64>,
    pub track: Option<u32>,
}

/// A GPS/ADS-B reference position: x_m/y_m (flat) or lat_deg/lon_deg/alt_m (wgs84).
#[derive(ToSchema)]
pub struct ReferenceInput {
    pub time: f64,
    pub target: String,
    pub x_m: Option<f64>,
    pub y_m: Option<f64>,
    pub lat_deg: Option<f64>,
    pub lon_deg: Option<f64>,
    pub alt_m: Option<f64>,
    pub sigma_m: f64,
}

/// One radar's estimate: the engine's JSON plus where it is stored.
#[derive(ToSchema)]
pub struct Estimate {
    pub radar: String,
    /// The radar or `"reference"` it was registered against; null for a fixed master.
    pub reference: Option<String>,
    pub status: Status,
    pub params: NamedParams,
    pub sigma: NamedParams,
    /// Order of the rows of `correlation` and `covariance`.
    pub parameters: Vec<String>,
    pub correlation: Vec<Vec<f64>>,
    pub covariance: Vec<Vec<f64>>,
    pub pairs: usize,
    pub rejected_pairs: usize,
    pub residual_rms_m: Option<f64>,
    pub chi2_per_dof: Option<f64>,
    pub condition: Option<f64>,
    pub run_id: Option<i64>,
    /// RFC 3339.
    pub estimated_at: Option<String>,
    /// In `/biases`: whether this estimate is the correction in force.
    pub in_force: Option<bool>,
    /// In `/biases`: the latest attempt, when it differs from the one in force.
    #[schema(no_recursion)]
    pub latest: Option<Box<Estimate>>,
}

#[derive(ToSchema)]
pub struct RadarInfo {
    pub id: String,
    /// `master` or `slave`.
    pub role: String,
    pub registered_against: Option<String>,
    /// x_m/y_m or lat_deg/lon_deg/alt_m.
    pub site: Position,
    pub range_sigma_m: f64,
    pub azimuth_sigma_deg: f64,
    pub coverage_m: Option<f64>,
    pub estimate: Vec<String>,
    pub plots_received: u64,
    pub last_plot_time: Option<f64>,
    /// ASTERIX data source identifier, when configured.
    pub sac: Option<u8>,
    pub sic: Option<u8>,
    /// What the radar's CAT034 service messages say, beside gridlock's estimate.
    pub asterix_service: Option<RadarServiceStatus>,
}

#[derive(ToSchema)]
pub struct RadarsResponse {
    pub radars: Vec<RadarInfo>,
}

#[derive(ToSchema)]
pub struct BiasesResponse {
    pub biases: Vec<Estimate>,
}

#[derive(ToSchema)]
pub struct HistoryResponse {
    pub radar: String,
    pub history: Vec<Estimate>,
}

#[derive(ToSchema)]
pub struct RunResponse {
    pub run: RunRecord,
    pub results: Vec<Estimate>,
}

#[derive(ToSchema)]
pub struct RunsResponse {
    pub runs: Vec<RunRecord>,
}

#[derive(ToSchema)]
pub struct TracksResponse {
    pub tracks: Vec<TrackView>,
}

#[derive(ToSchema)]
pub struct QualityResponse {
    pub window_s: f64,
    pub quality: Quality,
}

#[derive(ToSchema)]
pub struct Latency {
    pub p50: Option<f64>,
    pub p99: Option<f64>,
}

#[derive(ToSchema)]
pub struct StatsResponse {
    pub plots_accepted: u64,
    pub ingest_queue_depth: usize,
    pub buffer_plots: usize,
    pub buffer_reference_points: usize,
    pub evicted_cap: u64,
    pub evicted_window: u64,
    pub tracks: usize,
    pub tcp_connections: u64,
    /// Milliseconds.
    pub latency_ms: Latency,
    pub asterix: AsterixCounters,
}

/// ASTERIX ingest and output counters since start.
#[derive(ToSchema)]
pub struct AsterixCounters {
    pub datagrams: u64,
    pub cat048_records: u64,
    pub cat034_records: u64,
    pub cat021_records: u64,
    /// Blocks of other categories, skipped whole.
    pub other_blocks: u64,
    /// Broken blocks or records (reasons under `rejected` in /metrics).
    pub decode_errors: u64,
    pub cat048_forwarded_octets: u64,
    pub cat062_records_sent: u64,
    /// Output datagrams the socket could not take at once.
    pub output_dropped_datagrams: u64,
}

/// A radar's own CAT034 report of itself.
#[derive(ToSchema)]
pub struct RadarServiceStatus {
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

#[derive(ToSchema)]
pub struct Health {
    pub status: String,
}
