//! The service's own state: health, readiness, the cluster's view, ingest and buffer
//! counters, the API document and the dashboard page.

use axum::Json;
use axum::extract::State;

use crate::cluster::Cluster;
use crate::infra::limits::ConnectionLimit;
use crate::infra::tasks::Tasks;
use crate::ingest::Sink;
use crate::pipeline::consumer::Reader;
use crate::pipeline::runner::Runs;
use crate::storage;

use super::body::*;
use super::{AppError, openapi};

#[utoipa::path(get, path = "/api/v1/openapi.json", tag = "meta",
    responses((status = 200, description = "This document", content_type = "application/json")))]
pub(super) async fn openapi_json() -> Json<&'static utoipa::openapi::OpenApi> {
    Json(openapi())
}

/// The operator's dashboard: one self-contained page (no external assets).
#[utoipa::path(get, path = "/", tag = "dashboard",
    responses((status = 200, description = "The dashboard page", content_type = "text/html")))]
pub(super) async fn dashboard() -> axum::response::Html<&'static str> {
    axum::response::Html(include_str!("dashboard.html"))
}

#[utoipa::path(get, path = "/healthz", tag = "meta",
    responses((status = 200, description = "Alive", body = Health)))]
pub(super) async fn healthz() -> Json<Health> {
    Json(Health { status: "ok" })
}

#[utoipa::path(get, path = "/readyz", tag = "meta",
    responses((status = 200, description = "Ready: the database can store runs; with this instance's place in the cluster", body = Ready), (status = 503, description = "Not ready: the database file is gone or takes no writes, the last write failed, the PostgreSQL server does not answer, or a service task (consumer, runner, a listener, the lease) has stopped; `error` says which", body = ErrorBody)))]
pub(super) async fn readyz(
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

pub(super) fn cluster_body(cluster: &Cluster, runs: &Runs) -> ClusterBody {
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
pub(super) async fn cluster(
    State(cluster): State<Cluster>,
    State(runs): State<Runs>,
) -> Json<ClusterBody> {
    Json(cluster_body(&cluster, &runs))
}

#[utoipa::path(get, path = "/api/v1/stats", tag = "meta",
    responses((status = 200, description = "Ingest, buffer and latency counters", body = StatsResponse), (status = 500, description = "Internal error", body = ErrorBody)))]
pub(super) async fn stats(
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
        plots_accepted: config
            .network
            .radars
            .iter()
            .map(|r| t.plots_of(&r.id))
            .sum(),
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
            .network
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
            cat063_records: counter("cat063_records"),
            other_blocks: counter("other_blocks"),
            decode_errors: counter("decode_errors"),
            udp_kernel_drops: counter("udp_kernel_drops"),
            cat048_forwarded_octets: counter("cat048_forwarded_octets"),
            cat048_copies_not_forwarded: counter("cat048_copies_not_forwarded"),
            cat062_records_sent: counter("cat062_records_sent"),
            cat063_records_sent: counter("cat063_records_sent"),
            output_dropped_datagrams: counter("output_dropped_datagrams"),
        },
    }))
}
