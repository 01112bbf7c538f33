//! The OpenAPI 3.1 document. Paths come from the `#[utoipa::path]` attribute on each
//! handler and are collected by the same `OpenApiRouter` that builds the router, so a
//! route cannot be served without being documented; every body a handler writes is a
//! type of [`super::body`] whose schema is derived from it, so the two cannot drift. The
//! input schemas below document what the ingest parser reads.

use utoipa::{OpenApi, ToSchema};

use super::body::*;
use crate::config::Mode;
use crate::domain::params::NamedParams;
use crate::ingest::asterix::compare::{ReportedBias, ReportedDifference};
use crate::registration::Status;
use crate::storage::{RunRecord, StoredEstimate, Trigger};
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
        StoredEstimate,
        BiasEntry,
        ReportedBias,
        ReportedDifference,
        Status,
        Mode,
        Trigger,
        NamedParams,
        crate::domain::NoiseFigures,
        RadarsResponse,
        RadarInfo,
        StationReport,
        ReloadSummary,
        ReloadResponse,
        AsterixCounters,
        BiasesResponse,
        HistoryResponse,
        RunResponse,
        RunsResponse,
        BiasChangesResponse,
        crate::registration::changes::BiasChange,
        RunRecord,
        crate::storage::SplitFigures,
        TracksResponse,
        TrackView,
        RadarView,
        Position,
        QualityResponse,
        Quality,
        StatsResponse,
        Latency,
        Health,
        Ready,
        ClusterBody,
        crate::cluster::Role
    ))
)]
pub(crate) struct ApiDoc;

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
    /// The aircraft's Mode S address (or another identity shared by every radar). Plots
    /// without one are paired by association (position and time after the corrections
    /// in force, narrowed by `mode3a`).
    pub target: Option<String>,
    /// Mode 3/A code, four octal digits (e.g. "7421"): narrows association, never an
    /// identity.
    #[schema(pattern = "^[0-7]{4}$")]
    pub mode3a: Option<String>,
    /// Geometric height above the WGS84 ellipsoid. In the wgs84 frame this or
    /// `pressure_altitude_m` is required.
    pub altitude_m: Option<f64>,
    /// Pressure altitude (flight level × 30.48 m), when that is what the radar measured:
    /// turned into a height by the same aircraft's ADS-B baro offset or `[atmosphere]`.
    pub pressure_altitude_m: Option<f64>,
    /// The station's own track number.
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
    /// The aircraft's pressure altitude at the same time (wgs84; CAT021 I021/145): with
    /// `alt_m`, what its radar flight levels are corrected by.
    pub pressure_altitude_m: Option<f64>,
    pub sigma_m: f64,
}
