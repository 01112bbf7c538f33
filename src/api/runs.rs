//! Registration runs: the stored ones, a run on demand, a configuration reload.

use std::sync::Arc;

use axum::Json;
use axum::extract::State;

use crate::infra::auth::Principal;
use crate::pipeline::runner::Runs;
use crate::storage::{self, Trigger};

use super::body::*;
use super::radars::{Limit, limit};
use super::{ApiQuery, AppError, Reload};

/// The name of who called, for the log.
pub(super) fn caller(principal: &Option<axum::Extension<Principal>>) -> Option<String> {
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
pub(super) async fn run_now(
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
pub(super) async fn reload_config(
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
pub(super) async fn runs(
    State(store): State<storage::Reader>,
    ApiQuery(q): ApiQuery<Limit>,
) -> Result<Json<RunsResponse>, AppError> {
    let runs = store.runs(limit(&q)?).await?;
    Ok(Json(RunsResponse { runs }))
}
