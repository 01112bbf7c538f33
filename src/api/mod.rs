//! The REST API: ingest endpoints, radars, bias estimates and their history, runs,
//! live corrected tracks (also as Server-Sent Events), quality, health. Errors are JSON
//! `{"error": "..."}` with the right status; internals are logged, never returned.
//!
//! Here: the state handlers take, the routes with their documentation, and the token
//! check. Handlers by resource: [`ingest`], [`radars`], [`runs`], [`tracks`], [`meta`]
//! (health, readiness, cluster, stats, dashboard) and [`metrics`]; [`error`] is the one
//! error they answer with, [`body`] their JSON bodies and schemas.

use std::sync::Arc;
use std::time::Duration;

use axum::Router;
use axum::extract::{DefaultBodyLimit, FromRef, State};
use axum::http::{StatusCode, header};
use axum::response::{IntoResponse, Response};
use tokio::sync::broadcast;
use tokio_util::sync::CancellationToken;
use utoipa::OpenApi;
use utoipa_axum::router::OpenApiRouter;
use utoipa_axum::routes;

use crate::cluster::Cluster;
use crate::infra::limits::ConnectionLimit;
use crate::infra::tasks::Tasks;
use crate::ingest::Sink;
use crate::pipeline::StreamEvent;
use crate::pipeline::consumer::Reader;
use crate::pipeline::runner::Runs;
use crate::storage::{self};
use body::*;

pub mod body;
mod error;
mod ingest;
mod meta;
mod metrics;
pub mod openapi;
mod radars;
mod runs;
pub mod serve;
mod tracks;

use error::{ApiPath, ApiQuery, AppError};

/// A configuration reload, as the wiring layer carries it out.
pub(crate) trait Reload: Send + Sync {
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
pub(crate) struct ApiState {
    /// Ingest: the queue, refusal counters, configuration and corrections in force.
    pub(crate) sink: Sink,
    /// Buffer snapshots and track views.
    pub(crate) pipeline: Reader,
    /// Registration runs and the estimates.
    pub(crate) runs: Runs,
    /// Stored runs and history, read-only.
    pub(crate) store: storage::Reader,
    /// This instance's role, epoch and leader.
    pub(crate) cluster: Cluster,
    /// Live events for `/api/v1/tracks/stream`.
    pub(crate) events: broadcast::Sender<StreamEvent>,
    pub(crate) reload: Arc<dyn Reload>,
    /// The NDJSON TCP listener's connections.
    pub(crate) tcp_limit: ConnectionLimit,
    /// Cancelled at shutdown: event streams end then.
    pub(crate) shutdown: CancellationToken,
    /// The service's tasks: readiness fails while one has stopped.
    pub(crate) tasks: Tasks,
}

/// The routes and their documentation, collected together.
fn documented_routes() -> OpenApiRouter<ApiState> {
    OpenApiRouter::with_openapi(openapi::ApiDoc::openapi())
        .routes(routes!(meta::dashboard))
        .routes(routes!(meta::healthz))
        .routes(routes!(meta::readyz))
        .routes(routes!(meta::cluster))
        .routes(routes!(metrics::metrics))
        .routes(routes!(meta::openapi_json))
        .routes(routes!(ingest::post_plots))
        .routes(routes!(ingest::post_reference))
        .routes(routes!(radars::radars))
        .routes(routes!(radars::biases))
        .routes(routes!(radars::history))
        .routes(routes!(runs::run_now))
        .routes(routes!(runs::reload_config))
        .routes(routes!(runs::runs))
        .routes(routes!(radars::bias_changes))
        .routes(routes!(tracks::tracks))
        .routes(routes!(tracks::track_stream))
        .routes(routes!(tracks::track))
        .routes(routes!(tracks::quality))
        .routes(routes!(meta::stats))
}

/// The OpenAPI document of every route the router serves.
pub(crate) fn openapi() -> &'static utoipa::openapi::OpenApi {
    static DOC: std::sync::OnceLock<utoipa::openapi::OpenApi> = std::sync::OnceLock::new();
    DOC.get_or_init(|| documented_routes().split_for_parts().1)
}

pub(crate) fn router(state: ApiState) -> Router {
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
