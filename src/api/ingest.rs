//! Plots and GPS/ADS-B references posted as JSON or NDJSON: each batch parsed whole at
//! the boundary, accepted whole or refused with the item and field that failed.

use axum::Json;
use axum::body::Bytes;
use axum::extract::State;
use axum::extract::rejection::BytesRejection;
use axum::http::{HeaderMap, StatusCode, header};

use crate::infra::auth::Principal;
use crate::ingest::parse::wall_now_s;
use crate::ingest::{Batch, InputError, Sink};

use super::body::*;
use super::{AppError, openapi};

pub(super) fn body_bytes(body: Result<Bytes, BytesRejection>) -> Result<Bytes, AppError> {
    body.map_err(|e| {
        if e.status() == StatusCode::PAYLOAD_TOO_LARGE {
            AppError::TooLarge
        } else {
            AppError::BadRequest(e.body_text())
        }
    })
}

pub(super) fn is_ndjson(headers: &HeaderMap) -> bool {
    headers
        .get(header::CONTENT_TYPE)
        .and_then(|v| v.to_str().ok())
        // Media types are case-insensitive (RFC 9110).
        .is_some_and(|v| v.to_ascii_lowercase().starts_with("application/x-ndjson"))
}

/// Parses a whole batch (a JSON array, or NDJSON): all of it or none of it.
pub(super) fn parse_batch<T>(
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
pub(super) struct Items<'a, F> {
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
pub(super) async fn post_plots(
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
                    live.config.network.radar(plots[index].radar).id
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
pub(super) fn ingest<T>(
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
pub(super) async fn post_reference(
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
