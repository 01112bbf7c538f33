//! The REST API: ingest endpoints, radars, bias estimates and their history, runs,
//! live corrected tracks (also as Server-Sent Events), quality, health. Errors are JSON
//! `{"error": "..."}` with the right status; internals are logged, never returned.

use std::convert::Infallible;
use std::sync::Arc;
use std::time::Duration;

use axum::Json;
use axum::Router;
use axum::body::Bytes;
use axum::extract::rejection::{BytesRejection, PathRejection, QueryRejection};
use axum::extract::{DefaultBodyLimit, FromRef, FromRequestParts, Path, Query, State};
use axum::http::{HeaderMap, HeaderValue, StatusCode, header};
use axum::response::sse::{Event, KeepAlive, Sse};
use axum::response::{IntoResponse, Response};
use futures_util::Stream;
use futures_util::StreamExt;
use serde::Deserialize;
use tokio::sync::broadcast;
use tokio_util::sync::CancellationToken;
use utoipa::OpenApi;
use utoipa_axum::router::OpenApiRouter;
use utoipa_axum::routes;

use crate::cluster::Cluster;
use crate::domain::RadarIdx;
use crate::domain::params::Param;
use crate::infra::auth::Principal;
use crate::infra::limits::ConnectionLimit;
use crate::infra::tasks::Tasks;
use crate::ingest::parse::wall_now_s;
use crate::ingest::{Batch, InputError, Sink};
use crate::pipeline::consumer::Reader;
use crate::pipeline::runner::Runs;
use crate::pipeline::{PipelineError, StreamEvent};
use crate::registration::integrity::RadarExclusion;
use crate::storage::{self, StorageError, Trigger};
use crate::tracks::{Position, QUALITY_SPAN_S, TrackView};
use body::*;

pub mod body;
mod metrics;
pub mod openapi;
pub mod serve;

/// A configuration reload, as the wiring layer carries it out.
pub trait Reload: Send + Sync {
    /// Re-reads the file the service was started from; `by` names who asked.
    fn reload_from_source(&self, by: Option<&str>) -> Result<ReloadSummary, ReloadError>;
}

#[derive(Debug, thiserror::Error)]
pub enum ReloadError {
    #[error("reload refused: {0}")]
    Refused(String),
}

/// What the API is given: narrow handles, each handler takes only the ones it needs.
#[derive(Clone, FromRef)]
pub struct ApiState {
    /// Ingest: the queue, refusal counters, configuration and corrections in force.
    pub sink: Sink,
    /// Buffer snapshots and track views.
    pub pipeline: Reader,
    /// Registration runs and the estimates.
    pub runs: Runs,
    /// Stored runs and history, read-only.
    pub store: storage::Reader,
    /// This instance's role, epoch and leader.
    pub cluster: Cluster,
    /// Live events for `/api/v1/tracks/stream`.
    pub events: broadcast::Sender<StreamEvent>,
    pub reload: Arc<dyn Reload>,
    /// The NDJSON TCP listener's connections.
    pub tcp_limit: ConnectionLimit,
    /// Cancelled at shutdown: event streams end then.
    pub shutdown: CancellationToken,
    /// The service's tasks: readiness fails while one has stopped.
    pub tasks: Tasks,
}

/// Everything a handler can answer with besides success.
#[derive(Debug, thiserror::Error)]
pub enum AppError {
    #[error("{message}")]
    Invalid {
        message: String,
        index: usize,
        field: Option<String>,
        radar: Option<RadarIdx>,
    },
    #[error("{0}")]
    Malformed(String),
    #[error("{0}")]
    NotFound(String),
    #[error("request body too large")]
    TooLarge,
    #[error("ingest queue full")]
    Overloaded,
    #[error("{0}")]
    BadRequest(String),
    #[error("a valid bearer token is required")]
    Unauthorized,
    #[error("method not allowed on this endpoint")]
    MethodNotAllowed,
    #[error("not ready: the database cannot store registration runs ({0})")]
    NotReady(String, Box<ClusterBody>),
    #[error("{0}")]
    NotLeader(String, Option<String>),
    #[error("{message}")]
    Forbidden {
        message: String,
        index: Option<usize>,
        radar: Option<RadarIdx>,
    },
    /// The database does not answer: stored history cannot be read now.
    #[error("the database is unreachable: stored runs and history cannot be read now")]
    Unavailable(String),
    /// A run was made but not stored (the database takes no writes): the reason said.
    #[error("{0}")]
    NotStored(String),
    #[error("internal error")]
    Internal(String),
}

impl AppError {
    /// The radar an invalid plot named, when known.
    fn radar(&self) -> Option<RadarIdx> {
        match self {
            AppError::Invalid { radar, .. } | AppError::Forbidden { radar, .. } => *radar,
            _ => None,
        }
    }

    /// A short label for the refusal counters.
    fn reason(&self) -> &str {
        match self {
            AppError::Invalid { field, .. } => field.as_deref().unwrap_or("not_an_object"),
            AppError::Malformed(_) => "syntax",
            AppError::TooLarge => "body_too_large",
            AppError::Overloaded => "overloaded",
            AppError::NotFound(_) | AppError::BadRequest(_) => "bad_request",
            AppError::Unauthorized => "unauthenticated",
            AppError::MethodNotAllowed => "method_not_allowed",
            AppError::NotReady(..) => "not_ready",
            AppError::NotLeader(..) => "not_leader",
            AppError::Forbidden { .. } => "forbidden",
            AppError::Unavailable(_) => "database_unreachable",
            AppError::NotStored(_) => "not_stored",
            AppError::Internal(_) => "internal",
        }
    }
}

impl From<StorageError> for AppError {
    fn from(e: StorageError) -> Self {
        if e.is_unreachable() {
            AppError::Unavailable(e.to_string())
        } else {
            AppError::Internal(e.to_string())
        }
    }
}

impl From<QueryRejection> for AppError {
    fn from(e: QueryRejection) -> Self {
        AppError::BadRequest(e.body_text())
    }
}

impl From<PathRejection> for AppError {
    fn from(e: PathRejection) -> Self {
        AppError::BadRequest(e.body_text())
    }
}

/// A query string, its refusal answered as JSON like every other error.
#[derive(FromRequestParts)]
#[from_request(via(Query), rejection(AppError))]
struct ApiQuery<T>(T);

/// A path parameter, its refusal answered as JSON.
#[derive(FromRequestParts)]
#[from_request(via(Path), rejection(AppError))]
struct ApiPath<T>(T);

impl From<PipelineError> for AppError {
    fn from(e: PipelineError) -> Self {
        match e {
            PipelineError::NotLeader { ref leader, .. } => {
                AppError::NotLeader(e.to_string(), leader.clone())
            }
            PipelineError::Storage(e) => AppError::from(e),
            PipelineError::NotStored(_) => AppError::NotStored(e.to_string()),
            e => AppError::Internal(e.to_string()),
        }
    }
}

impl IntoResponse for AppError {
    fn into_response(self) -> Response {
        let status = match &self {
            AppError::Invalid { .. } => StatusCode::UNPROCESSABLE_ENTITY,
            AppError::Malformed(_) | AppError::BadRequest(_) => StatusCode::BAD_REQUEST,
            AppError::NotFound(_) => StatusCode::NOT_FOUND,
            AppError::TooLarge => StatusCode::PAYLOAD_TOO_LARGE,
            AppError::Overloaded => StatusCode::SERVICE_UNAVAILABLE,
            AppError::Unauthorized => StatusCode::UNAUTHORIZED,
            AppError::MethodNotAllowed => StatusCode::METHOD_NOT_ALLOWED,
            AppError::NotReady(detail, _) => {
                tracing::warn!(%detail, "not ready");
                StatusCode::SERVICE_UNAVAILABLE
            }
            AppError::NotLeader(..) => StatusCode::CONFLICT,
            AppError::Forbidden { .. } => StatusCode::FORBIDDEN,
            AppError::Unavailable(detail) => {
                tracing::warn!(%detail, "database unreachable");
                StatusCode::SERVICE_UNAVAILABLE
            }
            // Logged by the runner, rate-limited.
            AppError::NotStored(_) => StatusCode::SERVICE_UNAVAILABLE,
            AppError::Internal(detail) => {
                tracing::error!(%detail, "internal error");
                StatusCode::INTERNAL_SERVER_ERROR
            }
        };
        let body = match &self {
            AppError::Invalid {
                message,
                index,
                field,
                ..
            } => ErrorBody {
                error: message.clone(),
                index: Some(*index),
                field: field.clone(),
                ..ErrorBody::new(String::new())
            },
            AppError::Forbidden { message, index, .. } => ErrorBody {
                index: *index,
                ..ErrorBody::new(message.clone())
            },
            AppError::NotLeader(message, leader) => ErrorBody {
                leader: Some(leader.clone()),
                ..ErrorBody::new(message.clone())
            },
            AppError::NotReady(_, cluster) => ErrorBody {
                cluster: Some((**cluster).clone()),
                ..ErrorBody::new(self.to_string())
            },
            other => ErrorBody::new(other.to_string()),
        };
        let mut response = (status, Json(body)).into_response();
        if matches!(
            self,
            AppError::Overloaded | AppError::Unavailable(_) | AppError::NotStored(_)
        ) {
            response
                .headers_mut()
                .insert(header::RETRY_AFTER, HeaderValue::from_static("1"));
        }
        if matches!(self, AppError::Unauthorized) {
            response
                .headers_mut()
                .insert(header::WWW_AUTHENTICATE, HeaderValue::from_static("Bearer"));
        }
        response
    }
}

/// The routes and their documentation, collected together.
fn documented_routes() -> OpenApiRouter<ApiState> {
    OpenApiRouter::with_openapi(openapi::ApiDoc::openapi())
        .routes(routes!(dashboard))
        .routes(routes!(healthz))
        .routes(routes!(readyz))
        .routes(routes!(cluster))
        .routes(routes!(metrics::metrics))
        .routes(routes!(openapi_json))
        .routes(routes!(post_plots))
        .routes(routes!(post_reference))
        .routes(routes!(radars))
        .routes(routes!(biases))
        .routes(routes!(history))
        .routes(routes!(run_now))
        .routes(routes!(reload_config))
        .routes(routes!(runs))
        .routes(routes!(bias_changes))
        .routes(routes!(tracks))
        .routes(routes!(track_stream))
        .routes(routes!(track))
        .routes(routes!(quality))
        .routes(routes!(stats))
}

/// The OpenAPI document of every route the router serves.
pub fn openapi() -> &'static utoipa::openapi::OpenApi {
    static DOC: std::sync::OnceLock<utoipa::openapi::OpenApi> = std::sync::OnceLock::new();
    DOC.get_or_init(|| documented_routes().split_for_parts().1)
}

pub fn router(state: ApiState) -> Router {
    let server = state.sink.config().server.clone();
    let limit = server.body_limit_bytes;
    let timeout = Duration::from_secs_f64(server.request_timeout_s);
    let (router, _) = documented_routes().split_for_parts();
    router
        .fallback(|| async { AppError::NotFound("no such endpoint".into()) })
        .method_not_allowed_fallback(|| async { AppError::MethodNotAllowed })
        .layer(axum::middleware::from_fn_with_state(
            state.sink.clone(),
            authorize,
        ))
        .layer(DefaultBodyLimit::max(limit))
        // Until the response starts: a slow upload gets 408, a stream runs on.
        .layer(tower_http::timeout::TimeoutLayer::with_status_code(
            StatusCode::REQUEST_TIMEOUT,
            timeout,
        ))
        .with_state(state)
}

/// Who may call what, when tokens are configured: the dashboard page, health and the
/// API document are open; ingest needs a token (the handler checks which radars);
/// every other POST needs an operator token; reads need one with `auth.operator_reads`.
async fn authorize(
    State(sink): State<Sink>,
    mut request: axum::extract::Request,
    next: axum::middleware::Next,
) -> Response {
    let config = sink.config();
    let auth = &config.auth;
    if !auth.enabled() {
        return next.run(request).await;
    }
    let path = request.uri().path();
    if matches!(path, "/" | "/healthz" | "/readyz" | "/api/v1/openapi.json") {
        return next.run(request).await;
    }
    let principal = request
        .headers()
        .get(header::AUTHORIZATION)
        .and_then(|v| v.to_str().ok())
        .and_then(crate::infra::auth::bearer)
        .and_then(|t| auth.identify(t));
    let ingest = matches!(path, "/api/v1/plots" | "/api/v1/reference");
    let read = matches!(
        *request.method(),
        axum::http::Method::GET | axum::http::Method::HEAD
    );
    let needs_operator = if read { auth.operator_reads } else { !ingest };
    let refusal = match &principal {
        None if needs_operator || ingest => Some(AppError::Unauthorized),
        Some(p) if needs_operator && !p.is_operator() => Some(AppError::Forbidden {
            message: "this action needs an operator token".into(),
            index: None,
            radar: None,
        }),
        _ => None,
    };
    if let Some(e) = refusal {
        sink.refuse(None, e.reason());
        return e.into_response();
    }
    if let Some(p) = principal {
        request.extensions_mut().insert(p);
    }
    next.run(request).await
}

#[utoipa::path(get, path = "/api/v1/openapi.json", tag = "meta",
    responses((status = 200, description = "This document", content_type = "application/json")))]
async fn openapi_json() -> Json<&'static utoipa::openapi::OpenApi> {
    Json(openapi())
}

/// The operator's dashboard: one self-contained page (no external assets).
#[utoipa::path(get, path = "/", tag = "dashboard",
    responses((status = 200, description = "The dashboard page", content_type = "text/html")))]
async fn dashboard() -> axum::response::Html<&'static str> {
    axum::response::Html(include_str!("dashboard.html"))
}

#[utoipa::path(get, path = "/healthz", tag = "meta",
    responses((status = 200, description = "Alive", body = Health)))]
async fn healthz() -> Json<Health> {
    Json(Health { status: "ok" })
}

#[utoipa::path(get, path = "/readyz", tag = "meta",
    responses((status = 200, description = "Ready: the database can store runs; with this instance's place in the cluster", body = Ready), (status = 503, description = "Not ready: the database file is gone or takes no writes, the last write failed, the PostgreSQL server does not answer, or a service task (consumer, runner, a listener, the lease) has stopped; `error` says which", body = ErrorBody)))]
async fn readyz(
    State(store): State<storage::Reader>,
    State(cluster): State<Cluster>,
    State(runs): State<Runs>,
    State(tasks): State<Tasks>,
) -> Result<Json<Ready>, AppError> {
    let here = cluster_body(&cluster, &runs);
    let stopped = tasks.stopped();
    if !stopped.is_empty() {
        let detail = format!("service tasks stopped: {}", stopped.join(", "));
        return Err(AppError::NotReady(detail, Box::new(here)));
    }
    if let Err(e) = store.ping().await {
        return Err(AppError::NotReady(e.to_string(), Box::new(here)));
    }
    Ok(Json(Ready {
        status: "ready",
        cluster: here,
    }))
}

fn cluster_body(cluster: &Cluster, runs: &Runs) -> ClusterBody {
    let m = cluster.membership();
    ClusterBody {
        instance: m.instance.clone(),
        role: m.role,
        epoch: m.epoch,
        leader: m.leader.clone(),
        last_run: runs.estimates().last_run,
    }
}

/// This instance's place in the cluster: its name, whether it leads, the leader's epoch
/// and name as it knows them, the newest run whose estimates it serves.
#[utoipa::path(get, path = "/api/v1/cluster", tag = "meta",
    responses((status = 200, description = "This instance in the cluster", body = ClusterBody)))]
async fn cluster(State(cluster): State<Cluster>, State(runs): State<Runs>) -> Json<ClusterBody> {
    Json(cluster_body(&cluster, &runs))
}

fn body_bytes(body: Result<Bytes, BytesRejection>) -> Result<Bytes, AppError> {
    body.map_err(|e| {
        if e.status() == StatusCode::PAYLOAD_TOO_LARGE {
            AppError::TooLarge
        } else {
            AppError::BadRequest(e.body_text())
        }
    })
}

fn is_ndjson(headers: &HeaderMap) -> bool {
    headers
        .get(header::CONTENT_TYPE)
        .and_then(|v| v.to_str().ok())
        // Media types are case-insensitive (RFC 9110).
        .is_some_and(|v| v.to_ascii_lowercase().starts_with("application/x-ndjson"))
}

/// Parses a whole batch (a JSON array, or NDJSON): all of it or none of it.
fn parse_batch<T>(
    headers: &HeaderMap,
    body: &[u8],
    parse: impl Fn(&str) -> Result<T, InputError>,
) -> Result<Vec<T>, AppError> {
    let text = std::str::from_utf8(body)
        .map_err(|e| AppError::Malformed(format!("body is not UTF-8: {e}")))?;
    let invalid = |index: usize, e: InputError| {
        if e.syntax {
            AppError::Malformed(format!("item {index}: {}", e.message))
        } else {
            AppError::Invalid {
                message: e.message,
                index,
                field: e.field,
                radar: e.radar,
            }
        }
    };
    if is_ndjson(headers) {
        text.lines()
            .filter(|l| !l.trim().is_empty())
            .enumerate()
            .map(|(i, l)| parse(l).map_err(|e| invalid(i, e)))
            .collect()
    } else {
        // Each item is validated as the array is read: a request costs its items, never
        // a copy of every element before the first one is looked at.
        let mut failed = None;
        let mut de = serde_json::Deserializer::from_str(text);
        let items = serde::Deserializer::deserialize_seq(
            &mut de,
            Items {
                parse: &parse,
                failed: &mut failed,
            },
        )
        .and_then(|items| de.end().map(|()| items));
        if let Some((index, e)) = failed {
            return Err(invalid(index, e));
        }
        items.map_err(|e| {
            AppError::Malformed(format!(
                "malformed JSON at line {} column {}: {e}",
                e.line(),
                e.column()
            ))
        })
    }
}

/// Reads a JSON array item by item into `parse`, stopping at the first invalid one.
struct Items<'a, F> {
    parse: &'a F,
    failed: &'a mut Option<(usize, InputError)>,
}

impl<'de, T, F> serde::de::Visitor<'de> for Items<'_, F>
where
    F: Fn(&str) -> Result<T, InputError>,
{
    type Value = Vec<T>;

    fn expecting(&self, f: &mut std::fmt::Formatter) -> std::fmt::Result {
        f.write_str("a JSON array of objects")
    }

    fn visit_seq<A: serde::de::SeqAccess<'de>>(self, mut seq: A) -> Result<Vec<T>, A::Error> {
        let mut out = Vec::new();
        while let Some(raw) = seq.next_element::<&'de serde_json::value::RawValue>()? {
            match (self.parse)(raw.get()) {
                Ok(item) => out.push(item),
                Err(e) => {
                    *self.failed = Some((out.len(), e));
                    return Err(serde::de::Error::custom("invalid item"));
                }
            }
        }
        Ok(out)
    }
}

#[utoipa::path(post, path = "/api/v1/plots", tag = "ingest",
    request_body(content(
        (Vec<openapi::PlotInput> = "application/json"),
        (openapi::PlotInput = "application/x-ndjson")
    ), description = "A JSON array of plots, or NDJSON (one plot per line)"),
    responses(openapi::IngestResponses))]
async fn post_plots(
    State(sink): State<Sink>,
    principal: Option<axum::Extension<Principal>>,
    headers: HeaderMap,
    body: Result<Bytes, BytesRejection>,
) -> Result<(StatusCode, Json<Accepted>), AppError> {
    let live = sink.live();
    let now_s = wall_now_s();
    let allowed = |plots: &[crate::domain::Plot]| {
        let Some(axum::Extension(p)) = &principal else {
            return Ok(());
        };
        match plots.iter().position(|x| !p.may_send_for(x.radar)) {
            None => Ok(()),
            Some(index) => Err(AppError::Forbidden {
                message: format!(
                    "this token may not send for radar {}",
                    live.config.radar(plots[index].radar).id
                ),
                index: Some(index),
                radar: Some(plots[index].radar),
            }),
        }
    };
    ingest(
        &sink,
        &headers,
        body,
        |s| live.parser.plot_live(s, now_s),
        allowed,
        Batch::Plots,
    )
}

/// Parses a whole batch, queues it, and counts a refusal by radar and reason.
fn ingest<T>(
    sink: &Sink,
    headers: &HeaderMap,
    body: Result<Bytes, BytesRejection>,
    parse: impl Fn(&str) -> Result<T, InputError>,
    allowed: impl Fn(&[T]) -> Result<(), AppError>,
    wrap: fn(Vec<T>) -> Batch,
) -> Result<(StatusCode, Json<Accepted>), AppError> {
    let result = body_bytes(body).and_then(|body| {
        let items = parse_batch(headers, &body, parse)?;
        allowed(&items)?;
        let n = items.len();
        if sink.try_submit(wrap(items)) {
            Ok(n)
        } else {
            Err(AppError::Overloaded)
        }
    });
    let accepted = result.inspect_err(|e| sink.refuse(e.radar(), e.reason()))?;
    Ok((StatusCode::ACCEPTED, Json(Accepted { accepted })))
}

#[utoipa::path(post, path = "/api/v1/reference", tag = "ingest",
    request_body(content(
        (Vec<openapi::ReferenceInput> = "application/json"),
        (openapi::ReferenceInput = "application/x-ndjson")
    ), description = "GPS/ADS-B reference positions, as an array or NDJSON"),
    responses(openapi::IngestResponses))]
async fn post_reference(
    State(sink): State<Sink>,
    principal: Option<axum::Extension<Principal>>,
    headers: HeaderMap,
    body: Result<Bytes, BytesRejection>,
) -> Result<(StatusCode, Json<Accepted>), AppError> {
    let allowed = |_: &[crate::domain::ReferencePoint]| match &principal {
        Some(axum::Extension(p)) if !p.may_send_references() => Err(AppError::Forbidden {
            message: "this token may not send reference positions".into(),
            index: None,
            radar: None,
        }),
        _ => Ok(()),
    };
    let live = sink.live();
    let now_s = wall_now_s();
    ingest(
        &sink,
        &headers,
        body,
        |s| live.parser.reference_live(s, now_s),
        allowed,
        Batch::References,
    )
}

/// How far back a radar's clock state looks.
const CLOCK_STATE_SPAN: Duration = Duration::from_secs(300);

#[utoipa::path(get, path = "/api/v1/radars", tag = "network",
    responses((status = 200, description = "Each radar's config, role and ingest counters", body = RadarsResponse)))]
async fn radars(
    State(sink): State<Sink>,
    State(runs): State<Runs>,
    State(pipeline): State<Reader>,
) -> Result<Json<RadarsResponse>, AppError> {
    let figures = pipeline.figures().await?;
    let estimates = runs.estimates();
    let stations = sink.stations().snapshot();
    let config = sink.config();
    let telemetry = sink.telemetry();
    let radars = config
        .indexed_radars()
        .map(|(i, r)| {
            let site = match r.site.geodetic {
                Some(g) => {
                    Position::geodetic(g.lat_rad.to_degrees(), g.lon_rad.to_degrees(), g.height_m)
                }
                None => Position::flat(r.site.origin.x, r.site.origin.y),
            };
            RadarInfo {
                id: r.id.clone(),
                role: if i.index() == config.master {
                    "master"
                } else {
                    "slave"
                },
                registered_against: estimates.in_force(i).and_then(|e| e.reference.clone()),
                site,
                range_sigma_m: r.range_sigma_m,
                coverage_m: r.coverage_m,
                azimuth_sigma_deg: r.azimuth_sigma_rad.to_degrees(),
                estimate: r.estimate.params().map(Param::name).collect(),
                plots_received: telemetry.plots_of(&r.id),
                last_plot_time: telemetry.last_plot_time_of(&r.id),
                sac: r.sac_sic.map(|s| s.0),
                sic: r.sac_sic.map(|s| s.1),
                asterix_service: stations
                    .get(i.index())
                    .filter(|s| s.last_message_s.is_some() || s.north_markers > 0)
                    .map(|s| StationReport {
                        last_message_time: s.last_message_s,
                        north_markers: s.north_markers,
                        rotation_period_s: s.rotation_period_s,
                        reported_site: s
                            .site
                            .map(|p| Position::geodetic(p.lat_deg, p.lon_deg, p.height_m)),
                        collimation_range_m: s.collimation_range_m,
                        collimation_azimuth_deg: s.collimation_azimuth_deg,
                    }),
                clock: figures.clocks.get(i.index()).copied().flatten().map(|c| {
                    let refused = telemetry.refused_of(&r.id, "time");
                    // A state names what happened in the last few minutes; the counts
                    // are since start.
                    let recent = |at: Option<std::time::Instant>| {
                        at.is_some_and(|t| t.elapsed() <= CLOCK_STATE_SPAN)
                    };
                    let ahead = recent(refused.map(|r| r.last))
                        || c.offset_s > config.server.max_time_ahead_s;
                    // What the newest run measured of its clock against GPS time.
                    let tested = estimates.latest(i).and_then(|e| e.integrity.as_ref());
                    let drifting =
                        tested.is_some_and(|t| t.excluded == Some(RadarExclusion::ClockDrift));
                    RadarClock {
                        state: if ahead {
                            "ahead"
                        } else if recent(c.last_stale) {
                            "behind"
                        } else if recent(c.last_jump) {
                            "jumping"
                        } else if drifting {
                            "drifting"
                        } else {
                            "ok"
                        },
                        offset_s: c.offset_s,
                        refused_ahead: refused.map_or(0, |r| r.count),
                        stale: c.stale,
                        jumps_back: c.jumps_back,
                        drift_s_per_h: tested.and_then(|t| t.clock_drift_s_per_h),
                        drift_sigma_s_per_h: tested.and_then(|t| t.clock_drift_sigma_s_per_h),
                    }
                }),
            }
        })
        .collect();
    Ok(Json(RadarsResponse { radars }))
}

#[utoipa::path(get, path = "/api/v1/biases", tag = "estimates",
    responses((status = 200, description = "Per radar the estimate in force, and the latest attempt when different", body = BiasesResponse)))]
async fn biases(State(sink): State<Sink>, State(runs): State<Runs>) -> Json<BiasesResponse> {
    let estimates = runs.estimates();
    let config = sink.config();
    let biases = config
        .indexed_radars()
        .map(|(i, r)| {
            let in_force = estimates.in_force(i);
            let latest = estimates
                .latest(i)
                .filter(|l| in_force.is_none_or(|f| f.run_id != l.run_id))
                .map(|l| Box::new(l.clone()));
            match in_force {
                Some(e) => BiasEntry::InForce {
                    estimate: Box::new(e.clone()),
                    in_force: true,
                    latest,
                },
                None => BiasEntry::NoneInForce {
                    radar: r.id.clone(),
                    in_force: false,
                    stale: estimates.stale(i).map(str::to_string),
                    latest,
                },
            }
        })
        .collect();
    Json(BiasesResponse { biases })
}

#[derive(Deserialize)]
struct Limit {
    limit: Option<i64>,
}

fn limit(q: &Limit) -> Result<i64, AppError> {
    match q.limit {
        None => Ok(50),
        Some(n) if (1..=10_000).contains(&n) => Ok(n),
        Some(_) => Err(AppError::BadRequest(
            "limit must be within 1..=10000".into(),
        )),
    }
}

#[utoipa::path(get, path = "/api/v1/biases/{radar}/history", tag = "estimates",
    params(("radar" = String, Path, description = "Radar id"), ("limit" = Option<i64>, Query, description = "1..=10000, default 50")),
    responses((status = 200, description = "Results, newest first", body = HistoryResponse),
        (status = 400, description = "Bad limit", body = ErrorBody),
        (status = 404, description = "Unknown radar", body = ErrorBody), (status = 500, description = "Internal error", body = ErrorBody)))]
async fn history(
    State(sink): State<Sink>,
    State(store): State<storage::Reader>,
    ApiPath(radar): ApiPath<String>,
    ApiQuery(q): ApiQuery<Limit>,
) -> Result<Json<HistoryResponse>, AppError> {
    if sink.config().radar_index(&radar).is_none() {
        return Err(AppError::NotFound(format!("unknown radar {radar:?}")));
    }
    let history = store.history(&radar, limit(&q)?).await?;
    Ok(Json(HistoryResponse { radar, history }))
}

/// The name of who called, for the log.
fn caller(principal: &Option<axum::Extension<Principal>>) -> Option<String> {
    principal
        .as_ref()
        .map(|axum::Extension(p)| p.name().to_string())
}

#[utoipa::path(post, path = "/api/v1/registration/run", tag = "estimates",
    responses((status = 200, description = "The run, once done, with every radar's result", body = RunResponse),
        (status = 401, description = "Tokens are configured and none was given", body = ErrorBody),
        (status = 403, description = "The token is not an operator's", body = ErrorBody),
        (status = 409, description = "This instance follows: `leader` names the one that runs registrations", body = ErrorBody),
        (status = 503, description = "The run was made but could not be stored (a full disk, a database that takes no writes): nothing of it is published, the corrections of the last stored run stay in force; `error` says why", body = ErrorBody),
        (status = 500, description = "Internal error", body = ErrorBody)))]
async fn run_now(
    State(runs): State<Runs>,
    principal: Option<axum::Extension<Principal>>,
) -> Result<Json<RunResponse>, AppError> {
    let done = runs.run(Trigger::Manual, caller(&principal)).await?;
    Ok(Json(RunResponse {
        run: done.run,
        results: done.results,
    }))
}

/// Re-reads the config file (as SIGHUP does): radars added, settings changed, the
/// buffer, tracks and corrections kept.
#[utoipa::path(post, path = "/api/v1/config/reload", tag = "network",
    responses((status = 200, description = "Reloaded", body = ReloadResponse),
        (status = 400, description = "Refused: the file is invalid, or the change needs a restart", body = ErrorBody),
        (status = 401, description = "Tokens are configured and none was given", body = ErrorBody),
        (status = 403, description = "The token is not an operator's", body = ErrorBody)))]
async fn reload_config(
    State(reload): State<Arc<dyn Reload>>,
    principal: Option<axum::Extension<Principal>>,
) -> Result<Json<ReloadResponse>, AppError> {
    let by = caller(&principal);
    match reload.reload_from_source(by.as_deref()) {
        Ok(reloaded) => Ok(Json(ReloadResponse { reloaded })),
        Err(e) => Err(AppError::BadRequest(e.to_string())),
    }
}

#[utoipa::path(get, path = "/api/v1/runs", tag = "estimates",
    params(("limit" = Option<i64>, Query, description = "1..=10000, default 50")),
    responses((status = 200, description = "Runs, newest first", body = RunsResponse),
        (status = 400, description = "Bad limit", body = ErrorBody), (status = 500, description = "Internal error", body = ErrorBody)))]
async fn runs(
    State(store): State<storage::Reader>,
    ApiQuery(q): ApiQuery<Limit>,
) -> Result<Json<RunsResponse>, AppError> {
    let runs = store.runs(limit(&q)?).await?;
    Ok(Json(RunsResponse { runs }))
}

#[derive(Deserialize)]
struct ChangesQuery {
    radar: Option<String>,
    limit: Option<i64>,
}

#[utoipa::path(get, path = "/api/v1/bias_changes", tag = "estimates",
    params(("radar" = Option<String>, Query, description = "Only this radar's"),
        ("limit" = Option<i64>, Query, description = "1..=10000, default 50")),
    responses((status = 200, description = "Detected bias changes, newest first", body = BiasChangesResponse),
        (status = 400, description = "Bad limit", body = ErrorBody),
        (status = 404, description = "Unknown radar", body = ErrorBody), (status = 500, description = "Internal error", body = ErrorBody)))]
async fn bias_changes(
    State(sink): State<Sink>,
    State(store): State<storage::Reader>,
    ApiQuery(q): ApiQuery<ChangesQuery>,
) -> Result<Json<BiasChangesResponse>, AppError> {
    if let Some(radar) = &q.radar
        && sink.config().radar_index(radar).is_none()
    {
        return Err(AppError::NotFound(format!("unknown radar {radar:?}")));
    }
    let limit = limit(&Limit { limit: q.limit })?;
    let changes = store.bias_changes(q.radar.as_deref(), limit).await?;
    Ok(Json(BiasChangesResponse { changes }))
}

#[derive(Deserialize)]
struct Detail {
    #[serde(default)]
    detail: bool,
}

#[utoipa::path(get, path = "/api/v1/tracks", tag = "tracks",
    params(("detail" = Option<bool>, Query, description = "Include each radar's raw and corrected position")),
    responses((status = 200, description = "Live corrected tracks", body = TracksResponse), (status = 500, description = "Internal error", body = ErrorBody)))]
async fn tracks(
    State(pipeline): State<Reader>,
    ApiQuery(d): ApiQuery<Detail>,
) -> Result<Json<TracksResponse>, AppError> {
    let tracks = pipeline.tracks(d.detail).await?;
    Ok(Json(TracksResponse { tracks }))
}

#[utoipa::path(get, path = "/api/v1/tracks/{target}", tag = "tracks",
    params(("target" = String, Path, description = "Target identity")),
    responses((status = 200, description = "One track, with detail", body = TrackView),
        (status = 404, description = "No live track", body = ErrorBody), (status = 500, description = "Internal error", body = ErrorBody)))]
async fn track(
    State(pipeline): State<Reader>,
    ApiPath(target): ApiPath<String>,
) -> Result<Json<TrackView>, AppError> {
    pipeline
        .track(&target)
        .await?
        .map(Json)
        .ok_or_else(|| AppError::NotFound(format!("no live track for {target:?}")))
}

#[utoipa::path(get, path = "/api/v1/tracks/stream", tag = "tracks",
    responses((status = 200, description = "Server-Sent Events: `track` (a TrackView) on every update, `run` (a RunRecord) when a registration run finishes", content_type = "text/event-stream")))]
async fn track_stream(
    State(events): State<broadcast::Sender<StreamEvent>>,
    State(shutdown): State<CancellationToken>,
) -> Sse<impl Stream<Item = Result<Event, Infallible>>> {
    let rx = events.subscribe();
    let stream = tokio_stream::wrappers::BroadcastStream::new(rx).filter_map(|msg| async move {
        // A slow reader skips updates it missed rather than stalling ingest.
        let event = match msg.ok()? {
            StreamEvent::Track(view) => Event::default().event("track").json_data(&view),
            StreamEvent::Run(run) => Event::default().event("run").json_data(&run),
            StreamEvent::BiasChange(c) => Event::default().event("bias_change").json_data(&c),
        };
        event.ok().map(Ok)
    });
    // A stream ends at shutdown rather than holding the drain to its deadline.
    let stream = stream.take_until(shutdown.cancelled_owned());
    Sse::new(stream).keep_alive(KeepAlive::default())
}

#[utoipa::path(get, path = "/api/v1/quality", tag = "tracks",
    responses((status = 200, description = "Split distance between radars' pictures of the same targets, raw and corrected", body = QualityResponse), (status = 500, description = "Internal error", body = ErrorBody)))]
async fn quality(
    State(sink): State<Sink>,
    State(pipeline): State<Reader>,
) -> Result<Json<QualityResponse>, AppError> {
    let quality = pipeline.quality(sink.config(), sink.corrections()).await?;
    Ok(Json(QualityResponse {
        window_s: QUALITY_SPAN_S,
        quality,
    }))
}

#[utoipa::path(get, path = "/api/v1/stats", tag = "meta",
    responses((status = 200, description = "Ingest, buffer and latency counters", body = StatsResponse), (status = 500, description = "Internal error", body = ErrorBody)))]
async fn stats(
    State(sink): State<Sink>,
    State(pipeline): State<Reader>,
    State(tcp): State<ConnectionLimit>,
) -> Result<Json<StatsResponse>, AppError> {
    let f = pipeline.figures().await?;
    let config = sink.config();
    let t = sink.telemetry();
    let counter = |what| t.asterix(what).get();
    Ok(Json(StatsResponse {
        data_time: f.data_time,
        plots_accepted: config.radars.iter().map(|r| t.plots_of(&r.id)).sum(),
        refused: t
            .refusals()
            .into_iter()
            .map(|(radar, reason, count)| Refusal {
                radar,
                reason,
                count,
            })
            .collect(),
        duplicates: config
            .radars
            .iter()
            .map(|r| RadarCount {
                radar: r.id.clone(),
                count: t.duplicates_of(&r.id),
            })
            .filter(|c| c.count > 0)
            .collect(),
        reference_duplicates: t.references_duplicate.get(),
        ingest_queue_depth: sink.queue_depth(),
        buffer_plots: f.buffer_plots,
        buffer_reference_points: f.buffer_references,
        evicted_cap: f.evicted_cap,
        evicted_window: f.evicted_window,
        tracks: f.tracks,
        tcp_connections: tcp.open(),
        latency_ms: Latency {
            p50: f.latency_p50_ms,
            p99: f.latency_p99_ms,
        },
        asterix: AsterixCounters {
            datagrams: counter("datagrams"),
            cat048_records: counter("cat048_records"),
            cat034_records: counter("cat034_records"),
            cat021_records: counter("cat021_records"),
            other_blocks: counter("other_blocks"),
            decode_errors: counter("decode_errors"),
            udp_kernel_drops: counter("udp_kernel_drops"),
            cat048_forwarded_octets: counter("cat048_forwarded_octets"),
            cat048_copies_not_forwarded: counter("cat048_copies_not_forwarded"),
            cat062_records_sent: counter("cat062_records_sent"),
            output_dropped_datagrams: counter("output_dropped_datagrams"),
        },
    }))
}
