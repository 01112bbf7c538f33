//! `GET /metrics`: the service's counters (incremented where they happen) and, set here
//! from a fresh snapshot just before encoding, the gauges of state owned elsewhere:
//! queue, buffer, tracks, the biases in force and the split distance. OpenMetrics text
//! by `prometheus-client`.

use std::time::SystemTime;

use axum::extract::State;
use axum::http::header;
use axum::response::IntoResponse;

use super::AppError;
use crate::domain::{Datum, Param};
use crate::infra::limits::ConnectionLimit;
use crate::infra::telemetry::{ParameterLabels, RadarLabel, SplitLabels};
use crate::ingest::Sink;
use crate::pipeline::consumer::Reader;
use crate::pipeline::runner::Runs;

#[utoipa::path(get, path = "/metrics", tag = "meta",
    responses((status = 200, description = "OpenMetrics text exposition", content_type = "application/openmetrics-text")))]
pub(crate) async fn metrics(
    State(sink): State<Sink>,
    State(pipeline): State<Reader>,
    State(runs): State<Runs>,
    State(tcp): State<ConnectionLimit>,
    State(store): State<crate::storage::Reader>,
) -> Result<impl IntoResponse, AppError> {
    let t = sink.telemetry();
    let config = sink.config();
    let figures = pipeline.figures().await?;
    t.storage_write_failing
        .set(i64::from(store.write_failure().is_some()));
    t.ingest_queue_depth.set(sink.queue_depth() as i64);
    t.tcp_connections.set(tcp.open() as i64);
    t.buffer_plots.set(figures.buffer_plots as i64);
    t.tracks.set(figures.tracks as i64);
    if let Some(d) = figures.data_time {
        t.data_time_s.set(d);
    }

    let estimates = runs.estimates();
    for (i, r) in config.network.indexed_radars() {
        let in_force = estimates.in_force(i);
        for p in Param::ALL {
            let labels = ParameterLabels {
                radar: r.id.clone(),
                parameter: p.name(),
            };
            // No value in force: no sample, rather than a zero nobody measured.
            let value =
                in_force.and_then(|e| e.estimate.params.get(p).zip(e.estimate.sigma.get(p)));
            match value {
                Some((v, s)) => {
                    t.bias.get_or_create(&labels).set(v);
                    t.bias_sigma.get_or_create(&labels).set(s);
                }
                None => {
                    t.bias.remove(&labels);
                    t.bias_sigma.remove(&labels);
                }
            }
        }
        let labels = RadarLabel {
            radar: r.id.clone(),
        };
        match in_force.and_then(|e| e.estimate.datum) {
            Some(d) => {
                t.bias_absolute
                    .get_or_create(&labels)
                    .set(i64::from(d == Datum::Absolute));
            }
            None => {
                t.bias_absolute.remove(&labels);
            }
        }
        let age = in_force
            .and_then(|e| humantime::parse_rfc3339(&e.estimated_at).ok())
            .and_then(|t| SystemTime::now().duration_since(t).ok());
        match age {
            Some(a) => {
                t.bias_age_s.get_or_create(&labels).set(a.as_secs_f64());
            }
            None => {
                t.bias_age_s.remove(&labels);
            }
        }
        // The radar's clock against the network's.
        match figures.clocks.get(i.index()).copied().flatten() {
            Some(c) => {
                t.clock_offset_s.get_or_create(&labels).set(c.offset_s);
            }
            None => {
                t.clock_offset_s.remove(&labels);
            }
        }
    }

    let q = pipeline.quality(config, sink.corrections()).await?;
    for (kind, statistic, v) in [
        ("raw", "median", q.raw_median_m),
        ("raw", "p95", q.raw_p95_m),
        ("corrected", "median", q.corrected_median_m),
        ("corrected", "p95", q.corrected_p95_m),
    ] {
        let labels = SplitLabels { kind, statistic };
        match v {
            Some(v) => {
                t.split_distance_m.get_or_create(&labels).set(v);
            }
            None => {
                t.split_distance_m.remove(&labels);
            }
        }
    }
    Ok((
        [(
            header::CONTENT_TYPE,
            "application/openmetrics-text; version=1.0.0; charset=utf-8",
        )],
        t.encode(),
    ))
}
