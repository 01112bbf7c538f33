//! `GET /metrics`: the service's counters (incremented where they happen) and, set here
//! from a fresh snapshot just before encoding, the gauges of state owned elsewhere:
//! queue, buffer, tracks, the biases in force and the split distance. OpenMetrics text
//! by `prometheus-client`.

use axum::extract::State;
use axum::http::header;
use axum::response::IntoResponse;

use super::AppError;
use crate::infra::limits::ConnectionLimit;
use crate::infra::telemetry::{ParameterLabels, SplitLabels};
use crate::ingest::Sink;
use crate::pipeline::consumer::Reader;
use crate::pipeline::runner::Runs;

#[utoipa::path(get, path = "/metrics", tag = "meta",
    responses((status = 200, description = "OpenMetrics text exposition", content_type = "application/openmetrics-text")))]
pub async fn metrics(
    State(sink): State<Sink>,
    State(pipeline): State<Reader>,
    State(runs): State<Runs>,
    State(tcp): State<ConnectionLimit>,
) -> Result<impl IntoResponse, AppError> {
    let t = sink.telemetry();
    let config = sink.config();
    let figures = pipeline.figures().await?;
    t.ingest_queue_depth.set(sink.queue_depth() as i64);
    t.tcp_connections.set(tcp.open() as i64);
    t.buffer_plots.set(figures.buffer_plots as i64);
    t.tracks.set(figures.tracks as i64);

    let estimates = runs.estimates();
    for (i, r) in config.indexed_radars() {
        let in_force = estimates.in_force(i);
        for p in r.estimate.params() {
            let labels = ParameterLabels {
                radar: r.id.clone(),
                parameter: p.name(),
            };
            // No estimate in force: no bias sample, rather than a zero nobody measured.
            match in_force {
                Some(e) => {
                    t.bias.get_or_create(&labels).set(e.params.get(p));
                    t.bias_sigma.get_or_create(&labels).set(e.sigma.get(p));
                }
                None => {
                    t.bias.remove(&labels);
                    t.bias_sigma.remove(&labels);
                }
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
