//! The REST API: ingest endpoints, radars, bias estimates and their history, runs,
//! live corrected tracks (also as Server-Sent Events), quality, health. Errors are JSON
//! `{"error": "..."}` with the right status; internals are logged, never returned.

use std::convert::Infallible;
use std::sync::Arc;
use std::time::Duration;

use axum::Json;
use axum::Router;
use axum::body::Bytes;
use axum::extract::rejection::BytesRejection;
use axum::extract::{DefaultBodyLimit, Path, Query, State};
use axum::http::{HeaderMap, HeaderValue, StatusCode, header};
use axum::response::sse::{Event, KeepAlive, Sse};
use axum::response::{IntoResponse, Response};
use futures_util::Stream;
use futures_util::StreamExt;
use serde::Deserialize;
use serde_json::{Value, json};
use utoipa::OpenApi;
use utoipa_axum::router::OpenApiRouter;
use utoipa_axum::routes;

use crate::ingest::InputError;
use crate::registration::params::Param;
use crate::service::{AppState, Batch, ServiceError, StreamEvent};
use crate::storage::{StorageError, Trigger};
use crate::tracks::TrackView;

mod metrics;
pub mod openapi;
pub mod serve;

type AppStateRef = Arc<AppState>;

/// Everything a handler can answer with besides success.
#[derive(Debug, thiserror::Error)]
pub enum AppError {
    #[error("{message}")]
    Invalid {
        message: String,
        index: usize,
        field: Option<String>,
        radar: Option<usize>,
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
    #[error("{message}")]
    Forbidden {
        message: String,
        index: Option<usize>,
        radar: Option<usize>,
    },
    #[error("internal error")]
    Internal(String),
}

/// A lock whose holder panicked: answered as an internal error.
fn poisoned<E>(_: E) -> AppError {
    AppError::Internal("lock poisoned".into())
}

impl AppError {
    /// The radar an invalid plot named, when known.
    fn radar(&self) -> Option<usize> {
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
            AppError::Forbidden { .. } => "forbidden",
            AppError::Internal(_) => "internal",
        }
    }
}

impl From<StorageError> for AppError {
    fn from(e: StorageError) -> Self {
        AppError::Internal(e.to_string())
    }
}

impl From<ServiceError> for AppError {
    fn from(e: ServiceError) -> Self {
        AppError::Internal(e.to_string())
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
            AppError::Forbidden { .. } => StatusCode::FORBIDDEN,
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
            } => {
                json!({ "error": message, "index": index, "field": field })
            }
            AppError::Forbidden {
                message,
                index: Some(index),
                ..
            } => json!({ "error": message, "index": index }),
            other => json!({ "error": other.to_string() }),
        };
        let mut response = (status, Json(body)).into_response();
        if matches!(self, AppError::Overloaded) {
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
fn documented_routes() -> OpenApiRouter<AppStateRef> {
    OpenApiRouter::with_openapi(openapi::ApiDoc::openapi())
        .routes(routes!(dashboard))
        .routes(routes!(healthz))
        .routes(routes!(readyz))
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

pub fn router(state: AppStateRef) -> Router {
    let limit = state.config().server.body_limit_bytes;
    let timeout = Duration::from_secs_f64(state.config().server.request_timeout_s);
    let (router, _) = documented_routes().split_for_parts();
    router
        .fallback(|| async { AppError::NotFound("no such endpoint".into()) })
        .layer(axum::middleware::from_fn_with_state(
            state.clone(),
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
    State(state): State<AppStateRef>,
    mut request: axum::extract::Request,
    next: axum::middleware::Next,
) -> Response {
    let auth = &state.config().auth;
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
        .and_then(crate::auth::bearer)
        .and_then(|t| auth.identify(t));
    let ingest = matches!(path, "/api/v1/plots" | "/api/v1/reference");
    let needs_operator = if request.method() == axum::http::Method::GET {
        auth.operator_reads
    } else {
        !ingest
    };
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
        state.count_rejected(None, e.reason());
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
    responses((status = 200, description = "Alive", body = openapi::Health)))]
async fn healthz() -> Json<Value> {
    Json(json!({ "status": "ok" }))
}

#[utoipa::path(get, path = "/readyz", tag = "meta",
    responses((status = 200, description = "Ready: the database answers", body = openapi::Health), (status = 500, description = "Internal error", body = openapi::ErrorBody)))]
async fn readyz(State(state): State<AppStateRef>) -> Result<Json<Value>, AppError> {
    state.store.ping().await?;
    Ok(Json(json!({ "status": "ready" })))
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
        .is_some_and(|v| v.starts_with("application/x-ndjson"))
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
        let items: Vec<&serde_json::value::RawValue> = serde_json::from_str(text).map_err(|e| {
            AppError::Malformed(format!(
                "malformed JSON at line {} column {}: {e}",
                e.line(),
                e.column()
            ))
        })?;
        items
            .iter()
            .enumerate()
            .map(|(i, raw)| parse(raw.get()).map_err(|e| invalid(i, e)))
            .collect()
    }
}

fn enqueue(state: &AppState, batch: Batch) -> Result<(), AppError> {
    if state.try_submit(batch) {
        Ok(())
    } else {
        Err(AppError::Overloaded)
    }
}

#[utoipa::path(post, path = "/api/v1/plots", tag = "ingest",
    request_body(content(
        (Vec<openapi::PlotInput> = "application/json"),
        (openapi::PlotInput = "application/x-ndjson")
    ), description = "A JSON array of plots, or NDJSON (one plot per line)"),
    responses(openapi::IngestResponses))]
async fn post_plots(
    State(state): State<AppStateRef>,
    principal: Option<axum::Extension<crate::auth::Principal>>,
    headers: HeaderMap,
    body: Result<Bytes, BytesRejection>,
) -> Result<(StatusCode, Json<Value>), AppError> {
    let allowed = |plots: &[crate::ingest::Plot]| {
        let Some(axum::Extension(p)) = &principal else {
            return Ok(());
        };
        match plots.iter().position(|x| !p.may_send_for(x.radar)) {
            None => Ok(()),
            Some(index) => Err(AppError::Forbidden {
                message: format!(
                    "this token may not send for radar {}",
                    state.config().radars[plots[index].radar].id
                ),
                index: Some(index),
                radar: Some(plots[index].radar),
            }),
        }
    };
    ingest(
        &state,
        &headers,
        body,
        |s| state.live().parser.plot(s),
        allowed,
        Batch::Plots,
    )
}

/// Parses a whole batch, queues it, and counts a refusal by radar and reason.
fn ingest<T>(
    state: &AppState,
    headers: &HeaderMap,
    body: Result<Bytes, BytesRejection>,
    parse: impl Fn(&str) -> Result<T, InputError>,
    allowed: impl Fn(&[T]) -> Result<(), AppError>,
    wrap: fn(Vec<T>) -> Batch,
) -> Result<(StatusCode, Json<Value>), AppError> {
    let result = body_bytes(body).and_then(|body| {
        let items = parse_batch(headers, &body, parse)?;
        allowed(&items)?;
        let n = items.len();
        enqueue(state, wrap(items)).map(|_| n)
    });
    let n = result.inspect_err(|e| state.count_rejected(e.radar(), e.reason()))?;
    Ok((StatusCode::ACCEPTED, Json(json!({ "accepted": n }))))
}

#[utoipa::path(post, path = "/api/v1/reference", tag = "ingest",
    request_body(content(
        (Vec<openapi::ReferenceInput> = "application/json"),
        (openapi::ReferenceInput = "application/x-ndjson")
    ), description = "GPS/ADS-B reference positions, as an array or NDJSON"),
    responses(openapi::IngestResponses))]
async fn post_reference(
    State(state): State<AppStateRef>,
    principal: Option<axum::Extension<crate::auth::Principal>>,
    headers: HeaderMap,
    body: Result<Bytes, BytesRejection>,
) -> Result<(StatusCode, Json<Value>), AppError> {
    let allowed = |_: &[crate::ingest::ReferencePoint]| match &principal {
        Some(axum::Extension(p)) if !p.may_send_references() => Err(AppError::Forbidden {
            message: "this token may not send reference positions".into(),
            index: None,
            radar: None,
        }),
        _ => Ok(()),
    };
    ingest(
        &state,
        &headers,
        body,
        |s| state.live().parser.reference(s),
        allowed,
        Batch::References,
    )
}

#[utoipa::path(get, path = "/api/v1/radars", tag = "network",
    responses((status = 200, description = "Each radar's config, role and ingest counters", body = openapi::RadarsResponse)))]
async fn radars(State(state): State<AppStateRef>) -> Json<Value> {
    let in_force = state.in_force.read().map(|g| g.clone()).ok();
    let service = state.radar_service.read().map(|g| g.clone()).ok();
    let config = state.config();
    let list: Vec<Value> = config
        .radars
        .iter()
        .enumerate()
        .map(|(i, r)| {
            let (plots, last) = state.radar_stats(i);
            let against = in_force
                .as_ref()
                .and_then(|f| f.estimates[i].as_ref())
                .and_then(|e| e.body.get("reference").cloned())
                .unwrap_or(Value::Null);
            let mut site = json!({});
            match r.site.geodetic {
                Some(g) => {
                    site["lat_deg"] = json!(g.lat_rad.to_degrees());
                    site["lon_deg"] = json!(g.lon_rad.to_degrees());
                    site["alt_m"] = json!(g.height_m);
                }
                None => {
                    site["x_m"] = json!(r.site.origin.x);
                    site["y_m"] = json!(r.site.origin.y);
                }
            }
            json!({
                "id": r.id,
                "role": if i == config.master { "master" } else { "slave" },
                "registered_against": against,
                "site": site,
                "range_sigma_m": r.range_sigma_m,
                "coverage_m": r.coverage_m,
                "azimuth_sigma_deg": r.azimuth_sigma_rad.to_degrees(),
                "estimate": r.estimate.params().map(Param::name).collect::<Vec<_>>(),
                "plots_received": plots,
                "last_plot_time": last,
                "sac": r.sac_sic.map(|s| s.0),
                "sic": r.sac_sic.map(|s| s.1),
                "asterix_service": service.as_ref().map(|s| &s[i]).filter(|s| s.last_message_s.is_some() || s.north_markers > 0).map(|s| json!({
                    "last_message_time": s.last_message_s,
                    "north_markers": s.north_markers,
                    "rotation_period_s": s.rotation_period_s,
                    "reported_site": s.site.map(|p| json!({"lat_deg": p.lat_deg, "lon_deg": p.lon_deg, "alt_m": p.height_m})),
                    "collimation_range_m": s.collimation_range_m,
                    "collimation_azimuth_deg": s.collimation_azimuth_deg,
                })),
            })
        })
        .collect();
    Json(json!({ "radars": list }))
}

#[utoipa::path(get, path = "/api/v1/biases", tag = "estimates",
    responses((status = 200, description = "Per radar the estimate in force, and the latest attempt when different", body = openapi::BiasesResponse), (status = 500, description = "Internal error", body = openapi::ErrorBody)))]
async fn biases(State(state): State<AppStateRef>) -> Result<Json<Value>, AppError> {
    let in_force = state.in_force.read().map(|g| g.clone()).map_err(poisoned)?;
    let latest = state.latest.read().map(|g| g.clone()).map_err(poisoned)?;
    let config = state.config();
    let list: Vec<Value> = config
        .radars
        .iter()
        .enumerate()
        .map(|(i, r)| {
            let mut entry = match &in_force.estimates[i] {
                Some(e) => {
                    let mut v = e.body.clone();
                    v["in_force"] = json!(true);
                    v
                }
                None => json!({ "radar": r.id, "in_force": false }),
            };
            let same = match (&in_force.estimates[i], &latest[i]) {
                (Some(a), Some(b)) => a.run_id == b.run_id,
                (_, None) => true,
                _ => false,
            };
            if !same {
                entry["latest"] = latest[i].as_ref().map_or(Value::Null, |l| l.body.clone());
            }
            entry
        })
        .collect();
    Ok(Json(json!({ "biases": list })))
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
    responses((status = 200, description = "Results, newest first", body = openapi::HistoryResponse),
        (status = 400, description = "Bad limit", body = openapi::ErrorBody),
        (status = 404, description = "Unknown radar", body = openapi::ErrorBody), (status = 500, description = "Internal error", body = openapi::ErrorBody)))]
async fn history(
    State(state): State<AppStateRef>,
    Path(radar): Path<String>,
    Query(q): Query<Limit>,
) -> Result<Json<Value>, AppError> {
    if state.config().radar_index(&radar).is_none() {
        return Err(AppError::NotFound(format!("unknown radar {radar:?}")));
    }
    let rows = state.store.history(&radar, limit(&q)?).await?;
    let list: Vec<Value> = rows.into_iter().map(|r| r.body).collect();
    Ok(Json(json!({ "radar": radar, "history": list })))
}

#[utoipa::path(post, path = "/api/v1/registration/run", tag = "estimates",
    responses((status = 200, description = "The run, once done, with every radar's result", body = openapi::RunResponse),
        (status = 401, description = "Tokens are configured and none was given", body = openapi::ErrorBody),
        (status = 403, description = "The token is not an operator's", body = openapi::ErrorBody),
        (status = 500, description = "Internal error", body = openapi::ErrorBody)))]
async fn run_now(State(state): State<AppStateRef>) -> Result<Json<Value>, AppError> {
    let (run, results) = state.run_registration(Trigger::Manual).await?;
    let results: Vec<Value> = results.into_iter().map(|r| r.body).collect();
    Ok(Json(json!({ "run": run, "results": results })))
}

/// Re-reads the config file (as SIGHUP does): radars added, settings changed, the
/// buffer, tracks and corrections kept.
#[utoipa::path(post, path = "/api/v1/config/reload", tag = "network",
    responses((status = 200, description = "Reloaded", body = openapi::ReloadResponse),
        (status = 400, description = "Refused: the file is invalid, or the change needs a restart", body = openapi::ErrorBody),
        (status = 401, description = "Tokens are configured and none was given", body = openapi::ErrorBody),
        (status = 403, description = "The token is not an operator's", body = openapi::ErrorBody),
        (status = 500, description = "Internal error", body = openapi::ErrorBody)))]
async fn reload_config(State(state): State<AppStateRef>) -> Result<Json<Value>, AppError> {
    match state.reload_from_source() {
        Ok(summary) => Ok(Json(json!({ "reloaded": summary }))),
        Err(ServiceError::Reload(why)) => {
            Err(AppError::BadRequest(format!("reload refused: {why}")))
        }
        Err(e) => Err(e.into()),
    }
}

#[utoipa::path(get, path = "/api/v1/runs", tag = "estimates",
    params(("limit" = Option<i64>, Query, description = "1..=10000, default 50")),
    responses((status = 200, description = "Runs, newest first", body = openapi::RunsResponse),
        (status = 400, description = "Bad limit", body = openapi::ErrorBody), (status = 500, description = "Internal error", body = openapi::ErrorBody)))]
async fn runs(
    State(state): State<AppStateRef>,
    Query(q): Query<Limit>,
) -> Result<Json<Value>, AppError> {
    let runs = state.store.runs(limit(&q)?).await?;
    Ok(Json(json!({ "runs": runs })))
}

#[derive(Deserialize)]
struct Detail {
    #[serde(default)]
    detail: bool,
}

#[utoipa::path(get, path = "/api/v1/tracks", tag = "tracks",
    params(("detail" = Option<bool>, Query, description = "Include each radar's raw and corrected position")),
    responses((status = 200, description = "Live corrected tracks", body = openapi::TracksResponse), (status = 500, description = "Internal error", body = openapi::ErrorBody)))]
async fn tracks(
    State(state): State<AppStateRef>,
    Query(d): Query<Detail>,
) -> Result<Json<Value>, AppError> {
    let views = state
        .tracks
        .lock()
        .map_err(poisoned)?
        .views(&state.config(), d.detail);
    Ok(Json(json!({ "tracks": views })))
}

#[utoipa::path(get, path = "/api/v1/tracks/{target}", tag = "tracks",
    params(("target" = String, Path, description = "Target identity")),
    responses((status = 200, description = "One track, with detail", body = TrackView),
        (status = 404, description = "No live track", body = openapi::ErrorBody), (status = 500, description = "Internal error", body = openapi::ErrorBody)))]
async fn track(
    State(state): State<AppStateRef>,
    Path(target): Path<String>,
) -> Result<Json<Value>, AppError> {
    let view = state
        .tracks
        .lock()
        .map_err(poisoned)?
        .view(&state.config(), &target, true);
    view.map(|v| Json(json!(v)))
        .ok_or_else(|| AppError::NotFound(format!("no live track for {target:?}")))
}

#[utoipa::path(get, path = "/api/v1/tracks/stream", tag = "tracks",
    responses((status = 200, description = "Server-Sent Events: `track` (a TrackView) on every update, `run` (a RunRecord) when a registration run finishes", content_type = "text/event-stream")))]
async fn track_stream(
    State(state): State<AppStateRef>,
) -> Sse<impl Stream<Item = Result<Event, Infallible>>> {
    let rx = state.events.subscribe();
    let stream = tokio_stream::wrappers::BroadcastStream::new(rx).filter_map(|msg| async move {
        // A slow reader skips updates it missed rather than stalling ingest.
        let event = match msg.ok()? {
            StreamEvent::Track(view) => Event::default().event("track").json_data(&view),
            StreamEvent::Run(run) => Event::default().event("run").json_data(&run),
        };
        event.ok().map(Ok)
    });
    Sse::new(stream).keep_alive(KeepAlive::default())
}

/// Time span of recent data the quality figure looks at.
pub const QUALITY_SPAN_S: f64 = 120.0;

#[utoipa::path(get, path = "/api/v1/quality", tag = "tracks",
    responses((status = 200, description = "Split distance between radars' pictures of the same targets, raw and corrected", body = openapi::QualityResponse), (status = 500, description = "Internal error", body = openapi::ErrorBody)))]
async fn quality(State(state): State<AppStateRef>) -> Result<Json<Value>, AppError> {
    let snapshot = state
        .buffer
        .lock()
        .map_err(poisoned)?
        .recent_snapshot(QUALITY_SPAN_S);
    let biases = state
        .in_force
        .read()
        .map(|g| g.biases.clone())
        .map_err(poisoned)?;
    let st = state.clone();
    let q = tokio::task::spawn_blocking(move || {
        let obs = snapshot.observations(&st.config());
        crate::tracks::quality(&st.config(), &obs, &biases)
    })
    .await
    .map_err(|e| AppError::Internal(e.to_string()))?;
    Ok(Json(json!({ "window_s": QUALITY_SPAN_S, "quality": q })))
}

#[utoipa::path(get, path = "/api/v1/stats", tag = "meta",
    responses((status = 200, description = "Ingest, buffer and latency counters", body = openapi::StatsResponse), (status = 500, description = "Internal error", body = openapi::ErrorBody)))]
async fn stats(State(state): State<AppStateRef>) -> Result<Json<Value>, AppError> {
    let (buffer_plots, buffer_references, evicted_cap, evicted_window) = {
        let b = state.buffer.lock().map_err(poisoned)?;
        (b.len(), b.reference_len(), b.evicted_cap, b.evicted_window)
    };
    let tracks = state.tracks.lock().map_err(poisoned)?.len();
    let plots: u64 = state.plots_received_total();
    Ok(Json(json!({
        "plots_accepted": plots,
        "ingest_queue_depth": state.ingest.max_capacity() - state.ingest.capacity(),
        "buffer_plots": buffer_plots,
        "buffer_reference_points": buffer_references,
        "evicted_cap": evicted_cap,
        "evicted_window": evicted_window,
        "tracks": tracks,
        "tcp_connections": state.tcp_limit.open(),
        "latency_ms": { "p50": state.latency_ms(0.5), "p99": state.latency_ms(0.99) },
        "asterix": asterix_counters(&state),
    })))
}

fn asterix_counters(state: &AppState) -> Value {
    use std::sync::atomic::Ordering::Relaxed;
    let a = &state.asterix_stats;
    let (sent, dropped) = state.publisher.as_ref().map_or((0, 0), |p| {
        (
            p.cat062_records.load(Relaxed),
            p.dropped_datagrams.load(Relaxed),
        )
    });
    json!({
        "datagrams": a.datagrams.load(Relaxed),
        "cat048_records": a.cat048_records.load(Relaxed),
        "cat034_records": a.cat034_records.load(Relaxed),
        "cat021_records": a.cat021_records.load(Relaxed),
        "other_blocks": a.other_blocks.load(Relaxed),
        "decode_errors": a.decode_errors.load(Relaxed),
        "cat048_forwarded_octets": a.cat048_forwarded_octets.load(Relaxed),
        "cat062_records_sent": sent,
        "output_dropped_datagrams": dropped,
    })
}
