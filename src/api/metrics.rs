//! `GET /metrics`: Prometheus text exposition of ingest, buffer, registration,
//! estimates and quality.

use std::fmt::Write;

use axum::extract::State;
use axum::http::header;
use axum::response::IntoResponse;

use super::{AppError, AppStateRef, QUALITY_SPAN_S, poisoned};
use crate::registration::params::{NamedParams, Param};

struct Exposition(String);

impl Exposition {
    fn family(&mut self, name: &str, kind: &str, help: &str) {
        let _ = writeln!(self.0, "# HELP {name} {help}\n# TYPE {name} {kind}");
    }

    fn sample(&mut self, name: &str, labels: &[(&str, &str)], value: f64) {
        let labels: Vec<String> = labels
            .iter()
            .map(|(k, v)| format!("{k}=\"{}\"", v.replace('\\', "\\\\").replace('"', "\\\"")))
            .collect();
        let value = if value.is_finite() {
            value.to_string()
        } else {
            "NaN".into()
        };
        if labels.is_empty() {
            let _ = writeln!(self.0, "{name} {value}");
        } else {
            let _ = writeln!(self.0, "{name}{{{}}} {value}", labels.join(","));
        }
    }
}

#[utoipa::path(get, path = "/metrics", tag = "meta",
    responses((status = 200, description = "Prometheus text exposition", content_type = "text/plain")))]
pub async fn metrics(State(state): State<AppStateRef>) -> Result<impl IntoResponse, AppError> {
    let mut m = Exposition(String::new());

    m.family(
        "gridlock_plots_accepted_total",
        "counter",
        "Plots accepted, per radar.",
    );
    for (i, r) in state.config().radars.iter().enumerate() {
        m.sample(
            "gridlock_plots_accepted_total",
            &[("radar", &r.id)],
            state.radar_stats(i).0 as f64,
        );
    }
    m.family(
        "gridlock_ingest_rejected_total",
        "counter",
        "Refused plots, lines or batches, per radar (unknown when unreadable) and reason.",
    );
    for ((radar, reason), n) in state.rejected.lock().map_err(poisoned)?.iter() {
        m.sample(
            "gridlock_ingest_rejected_total",
            &[("radar", radar), ("reason", reason)],
            *n as f64,
        );
    }
    m.family(
        "gridlock_ingest_queue_depth",
        "gauge",
        "Batches waiting for the consumer.",
    );
    m.sample(
        "gridlock_ingest_queue_depth",
        &[],
        (state.ingest.max_capacity() - state.ingest.capacity()) as f64,
    );
    m.family(
        "gridlock_tcp_connections",
        "gauge",
        "Connected TCP stations.",
    );
    m.sample(
        "gridlock_tcp_connections",
        &[],
        state.tcp_limit.open() as f64,
    );
    let (buffered, evicted_cap, evicted_window) = {
        let b = state.buffer.lock().map_err(poisoned)?;
        (b.len(), b.evicted_cap, b.evicted_window)
    };
    m.family(
        "gridlock_buffer_plots",
        "gauge",
        "Plots in the time-alignment buffer.",
    );
    m.sample("gridlock_buffer_plots", &[], buffered as f64);
    m.family(
        "gridlock_buffer_evicted_total",
        "counter",
        "Plots evicted from the buffer, per cause.",
    );
    m.sample(
        "gridlock_buffer_evicted_total",
        &[("cause", "cap")],
        evicted_cap as f64,
    );
    m.sample(
        "gridlock_buffer_evicted_total",
        &[("cause", "window")],
        evicted_window as f64,
    );
    m.family("gridlock_tracks", "gauge", "Live tracks.");
    m.sample(
        "gridlock_tracks",
        &[],
        state.tracks.lock().map_err(poisoned)?.len() as f64,
    );
    m.family(
        "gridlock_plot_to_track_latency_seconds",
        "gauge",
        "Accepted-to-track-updated latency of recent batches.",
    );
    for (q, label) in [(0.5, "0.5"), (0.99, "0.99")] {
        if let Some(ms) = state.latency_ms(q) {
            m.sample(
                "gridlock_plot_to_track_latency_seconds",
                &[("quantile", label)],
                ms / 1000.0,
            );
        }
    }

    let runs = state.runs.lock().map_err(poisoned)?.clone();
    m.family(
        "gridlock_registration_runs_total",
        "counter",
        "Registration runs, per outcome.",
    );
    m.sample(
        "gridlock_registration_runs_total",
        &[("outcome", "completed")],
        runs.completed as f64,
    );
    m.sample(
        "gridlock_registration_runs_total",
        &[("outcome", "failed")],
        runs.failed as f64,
    );
    m.family(
        "gridlock_registration_last_duration_seconds",
        "gauge",
        "Duration of the last run.",
    );
    m.sample(
        "gridlock_registration_last_duration_seconds",
        &[],
        runs.last_duration_s,
    );
    m.family(
        "gridlock_registration_last_accepted_radars",
        "gauge",
        "Radars accepted by the last run.",
    );
    m.sample(
        "gridlock_registration_last_accepted_radars",
        &[],
        runs.last_accepted as f64,
    );

    let in_force = state.in_force.read().map_err(poisoned)?.clone();
    m.family(
        "gridlock_bias",
        "gauge",
        "Bias in force, per radar and parameter (edge units).",
    );
    let mut sigmas = Vec::new();
    for (i, r) in state.config().radars.iter().enumerate() {
        let params = NamedParams::from_internal(&in_force.biases[i]);
        let sigma: Option<NamedParams> = in_force.estimates[i]
            .as_ref()
            .and_then(|e| serde_json::from_value(e.body["sigma"].clone()).ok());
        for p in r.estimate.params() {
            m.sample(
                "gridlock_bias",
                &[("radar", &r.id), ("parameter", p.name())],
                params.get(p),
            );
            if let Some(s) = sigma {
                sigmas.push((r.id.clone(), p, s.get(p)));
            }
        }
    }
    m.family(
        "gridlock_bias_sigma",
        "gauge",
        "Standard deviation of the bias in force.",
    );
    for (radar, p, s) in sigmas {
        m.sample(
            "gridlock_bias_sigma",
            &[("radar", &radar), ("parameter", Param::name(p))],
            s,
        );
    }

    let snapshot = state
        .buffer
        .lock()
        .map_err(poisoned)?
        .recent_snapshot(QUALITY_SPAN_S);
    let st = state.clone();
    let biases = in_force.biases.clone();
    let q = tokio::task::spawn_blocking(move || {
        crate::tracks::quality(&st.config(), &snapshot.observations(&st.config()), &biases)
    })
    .await
    .map_err(|e| AppError::Internal(e.to_string()))?;
    m.family(
        "gridlock_split_distance_meters",
        "gauge",
        "Distance between radars' time-aligned positions of the same target, recent data.",
    );
    for (kind, stat, v) in [
        ("raw", "median", q.raw_median_m),
        ("raw", "p95", q.raw_p95_m),
        ("corrected", "median", q.corrected_median_m),
        ("corrected", "p95", q.corrected_p95_m),
    ] {
        if let Some(v) = v {
            m.sample(
                "gridlock_split_distance_meters",
                &[("kind", kind), ("statistic", stat)],
                v,
            );
        }
    }
    Ok(([(header::CONTENT_TYPE, "text/plain; version=0.0.4")], m.0))
}
