//! The API's error: every failure answers JSON `{"error": ...}` with its status, internals
//! logged and never returned; and the extractors whose rejections answer the same way.

use axum::Json;
use axum::extract::rejection::{PathRejection, QueryRejection};
use axum::extract::{FromRequestParts, Path, Query};
use axum::http::{HeaderValue, StatusCode, header};
use axum::response::{IntoResponse, Response};

use crate::domain::RadarIdx;
use crate::pipeline::PipelineError;
use crate::storage::StorageError;

use super::body::*;

/// Everything a handler can answer with besides success.
#[derive(Debug, thiserror::Error)]
pub(crate) enum AppError {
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
    pub(super) fn radar(&self) -> Option<RadarIdx> {
        match self {
            AppError::Invalid { radar, .. } | AppError::Forbidden { radar, .. } => *radar,
            _ => None,
        }
    }

    /// A short label for the refusal counters.
    pub(super) fn reason(&self) -> &str {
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

/// A query string, its refusal answered as JSON like every other error.
#[derive(FromRequestParts)]
#[from_request(via(Query), rejection(AppError))]
pub(super) struct ApiQuery<T>(pub(super) T);

/// A path parameter, its refusal answered as JSON.
#[derive(FromRequestParts)]
#[from_request(via(Path), rejection(AppError))]
pub(super) struct ApiPath<T>(pub(super) T);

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
