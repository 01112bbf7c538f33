//! Live corrected tracks: the picture, one track with its plots, the event stream and
//! the registration quality they show.

use std::convert::Infallible;

use axum::Json;
use axum::extract::State;
use axum::response::sse::{Event, KeepAlive, Sse};
use futures_util::Stream;
use futures_util::StreamExt;
use serde::Deserialize;
use tokio::sync::broadcast;
use tokio_util::sync::CancellationToken;

use crate::ingest::Sink;
use crate::pipeline::StreamEvent;
use crate::pipeline::consumer::Reader;
use crate::tracks::{QUALITY_SPAN_S, TrackView};

use super::body::*;
use super::{ApiPath, ApiQuery, AppError};

#[derive(Deserialize)]
pub(super) struct Detail {
    #[serde(default)]
    detail: bool,
}

#[utoipa::path(get, path = "/api/v1/tracks", tag = "tracks",
    params(("detail" = Option<bool>, Query, description = "Include each radar's raw and corrected position")),
    responses((status = 200, description = "Live corrected tracks", body = TracksResponse), (status = 500, description = "Internal error", body = ErrorBody)))]
pub(super) async fn tracks(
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
pub(super) async fn track(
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
pub(super) async fn track_stream(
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
pub(super) async fn quality(
    State(sink): State<Sink>,
    State(pipeline): State<Reader>,
) -> Result<Json<QualityResponse>, AppError> {
    let quality = pipeline.quality(sink.config(), sink.corrections()).await?;
    Ok(Json(QualityResponse {
        window_s: QUALITY_SPAN_S,
        quality,
    }))
}
