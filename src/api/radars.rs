//! The radars and their estimates: state, biases in force, history, detected changes.

use std::time::Duration;

use axum::Json;
use axum::extract::State;
use serde::Deserialize;

use crate::domain::params::Param;
use crate::ingest::Sink;
use crate::ingest::asterix::compare::reported;
use crate::pipeline::consumer::Reader;
use crate::pipeline::runner::Runs;
use crate::registration::integrity::RadarExclusion;
use crate::storage;
use crate::tracks::Position;

use super::body::*;
use super::{ApiPath, ApiQuery, AppError};

/// How far back a radar's clock state looks.
pub(super) const CLOCK_STATE_SPAN: Duration = Duration::from_secs(300);

#[utoipa::path(get, path = "/api/v1/radars", tag = "network",
    responses((status = 200, description = "Each radar's config, role and ingest counters", body = RadarsResponse)))]
pub(super) async fn radars(
    State(sink): State<Sink>,
    State(runs): State<Runs>,
    State(pipeline): State<Reader>,
) -> Result<Json<RadarsResponse>, AppError> {
    let figures = pipeline.figures().await?;
    let estimates = runs.estimates();
    let stations = sink.stations().snapshot();
    let config = sink.config();
    let telemetry = sink.telemetry();
    let radars = config
        .network
        .indexed_radars()
        .map(|(i, r)| {
            let site = match r.site.geodetic {
                Some(g) => {
                    Position::geodetic(g.lat_rad.to_degrees(), g.lon_rad.to_degrees(), g.height_m)
                }
                None => Position::flat(r.site.origin.x, r.site.origin.y),
            };
            RadarInfo {
                id: r.id.clone(),
                role: if i.index() == config.network.master {
                    "master"
                } else {
                    "slave"
                },
                registered_against: estimates
                    .in_force(i)
                    .and_then(|e| e.estimate.reference.clone()),
                site,
                range_sigma_m: r.range_sigma_m,
                coverage_m: r.coverage_m,
                azimuth_sigma_deg: r.azimuth_sigma_rad.to_degrees(),
                estimate: r.estimate.params().map(Param::name).collect(),
                plots_received: telemetry.plots_of(&r.id),
                last_plot_time: telemetry.last_plot_time_of(&r.id),
                sac: r.sac_sic.map(|s| s.0),
                sic: r.sac_sic.map(|s| s.1),
                asterix_service: stations
                    .get(i.index())
                    .filter(|s| s.last_message_s.is_some() || s.north_markers > 0)
                    .map(|s| StationReport {
                        last_message_time: s.last_message_s,
                        north_markers: s.north_markers,
                        rotation_period_s: s.rotation_period_s,
                        reported_site: s
                            .site
                            .map(|p| Position::geodetic(p.lat_deg, p.lon_deg, p.height_m)),
                        collimation_range_m: s.collimation_range_m,
                        collimation_azimuth_deg: s.collimation_azimuth_deg,
                    }),
                clock: figures.clocks.get(i.index()).copied().flatten().map(|c| {
                    let refused = telemetry.refused_of(&r.id, "time");
                    // A state names what happened in the last few minutes; the counts
                    // are since start.
                    let recent = |at: Option<std::time::Instant>| {
                        at.is_some_and(|t| t.elapsed() <= CLOCK_STATE_SPAN)
                    };
                    let ahead = recent(refused.map(|r| r.last))
                        || c.offset_s > config.server.max_time_ahead_s;
                    // What the newest run measured of its clock against GPS time.
                    let tested = estimates
                        .latest(i)
                        .and_then(|e| e.estimate.integrity.as_ref());
                    let drifting =
                        tested.is_some_and(|t| t.excluded == Some(RadarExclusion::ClockDrift));
                    RadarClock {
                        state: if ahead {
                            "ahead"
                        } else if recent(c.last_stale) {
                            "behind"
                        } else if recent(c.last_jump) {
                            "jumping"
                        } else if drifting {
                            "drifting"
                        } else {
                            "ok"
                        },
                        offset_s: c.offset_s,
                        refused_ahead: refused.map_or(0, |r| r.count),
                        stale: c.stale,
                        jumps_back: c.jumps_back,
                        drift_s_per_h: tested.and_then(|t| t.clock_drift_s_per_h),
                        drift_sigma_s_per_h: tested.and_then(|t| t.clock_drift_sigma_s_per_h),
                    }
                }),
            }
        })
        .collect();
    Ok(Json(RadarsResponse { radars }))
}

#[utoipa::path(get, path = "/api/v1/biases", tag = "estimates",
    responses((status = 200, description = "Per radar the estimate in force, and the latest attempt when different", body = BiasesResponse)))]
pub(super) async fn biases(
    State(sink): State<Sink>,
    State(runs): State<Runs>,
) -> Json<BiasesResponse> {
    let estimates = runs.estimates();
    let stations = sink.stations().snapshot();
    let config = sink.config();
    let biases = config
        .network
        .indexed_radars()
        .map(|(i, r)| {
            let in_force = estimates.in_force(i);
            let latest = estimates
                .latest(i)
                .filter(|l| in_force.is_none_or(|f| f.run_id != l.run_id))
                .map(|l| Box::new(l.clone()));
            let psr = config
                .network
                .psr_channel(i)
                .and_then(|c| estimates.in_force(c))
                .map(|e| &e.estimate);
            let reported_by = stations
                .get(i.index())
                .map(|s| {
                    s.reported
                        .iter()
                        .map(|x| reported(x, in_force.map(|e| &e.estimate), psr))
                        .collect()
                })
                .unwrap_or_default();
            match in_force {
                Some(e) => BiasEntry::InForce {
                    estimate: Box::new(e.clone()),
                    in_force: true,
                    latest,
                    reported_by,
                },
                None => BiasEntry::NoneInForce {
                    radar: r.id.clone(),
                    in_force: false,
                    stale: estimates.stale(i).map(str::to_string),
                    latest,
                    reported_by,
                },
            }
        })
        .collect();
    Json(BiasesResponse { biases })
}

#[derive(Deserialize)]
pub(super) struct Limit {
    limit: Option<i64>,
}

pub(super) fn limit(q: &Limit) -> Result<i64, AppError> {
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
    responses((status = 200, description = "Results, newest first", body = HistoryResponse),
        (status = 400, description = "Bad limit", body = ErrorBody),
        (status = 404, description = "Unknown radar", body = ErrorBody), (status = 500, description = "Internal error", body = ErrorBody)))]
pub(super) async fn history(
    State(sink): State<Sink>,
    State(store): State<storage::Reader>,
    ApiPath(radar): ApiPath<String>,
    ApiQuery(q): ApiQuery<Limit>,
) -> Result<Json<HistoryResponse>, AppError> {
    if sink.config().network.radar_index(&radar).is_none() {
        return Err(AppError::NotFound(format!("unknown radar {radar:?}")));
    }
    let history = store.history(&radar, limit(&q)?).await?;
    Ok(Json(HistoryResponse { radar, history }))
}

#[derive(Deserialize)]
pub(super) struct ChangesQuery {
    radar: Option<String>,
    limit: Option<i64>,
}

#[utoipa::path(get, path = "/api/v1/bias_changes", tag = "estimates",
    params(("radar" = Option<String>, Query, description = "Only this radar's"),
        ("limit" = Option<i64>, Query, description = "1..=10000, default 50")),
    responses((status = 200, description = "Detected bias changes, newest first", body = BiasChangesResponse),
        (status = 400, description = "Bad limit", body = ErrorBody),
        (status = 404, description = "Unknown radar", body = ErrorBody), (status = 500, description = "Internal error", body = ErrorBody)))]
pub(super) async fn bias_changes(
    State(sink): State<Sink>,
    State(store): State<storage::Reader>,
    ApiQuery(q): ApiQuery<ChangesQuery>,
) -> Result<Json<BiasChangesResponse>, AppError> {
    if let Some(radar) = &q.radar
        && sink.config().network.radar_index(radar).is_none()
    {
        return Err(AppError::NotFound(format!("unknown radar {radar:?}")));
    }
    let limit = limit(&Limit { limit: q.limit })?;
    let changes = store.bias_changes(q.radar.as_deref(), limit).await?;
    Ok(Json(BiasChangesResponse { changes }))
}
