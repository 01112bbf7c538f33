//! Storage: the SQLite database of registration runs and per-radar estimates (sqlx,
//! WAL journal, migrations embedded from `migrations/`). A run and all its results are
//! written in one transaction, so a crash leaves either the whole run or none of it.

use std::str::FromStr;
use std::time::SystemTime;

use serde::Serialize;
use serde_json::Value;
use sqlx::Row;
use sqlx::sqlite::{
    SqliteConnectOptions, SqliteJournalMode, SqlitePool, SqlitePoolOptions, SqliteSynchronous,
};

use crate::registration::params::{BiasVector, NamedParams};
use crate::registration::{NetworkSolution, RadarEstimate, Status};

#[derive(Debug, thiserror::Error)]
pub enum StorageError {
    #[error("database: {0}")]
    Sqlx(#[from] sqlx::Error),
    #[error("migrations: {0}")]
    Migrate(#[from] sqlx::migrate::MigrateError),
    #[error("stored JSON: {0}")]
    Json(#[from] serde_json::Error),
}

/// How a run was started.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "lowercase")]
pub enum Trigger {
    Periodic,
    Manual,
}

impl Trigger {
    fn as_str(self) -> &'static str {
        match self {
            Trigger::Periodic => "periodic",
            Trigger::Manual => "manual",
        }
    }
}

/// A run's summary row.
#[derive(Debug, Clone, Serialize, utoipa::ToSchema)]
pub struct RunRecord {
    pub run_id: i64,
    pub started_at: String,
    pub finished_at: String,
    pub mode: String,
    pub trigger: String,
    pub plots: i64,
    pub reference_points: i64,
    /// Newest plot time (data time) the run saw.
    pub data_time: Option<f64>,
    pub duration_ms: f64,
    /// Radars whose estimate was accepted.
    pub accepted: i64,
}

/// One stored estimate: the engine's JSON plus where it came from.
#[derive(Debug, Clone)]
pub struct StoredEstimate {
    pub run_id: i64,
    pub radar: String,
    pub status: String,
    pub estimated_at: String,
    pub params: NamedParams,
    /// The served JSON: the engine's fields, `run_id` and `estimated_at`.
    pub body: Value,
}

impl StoredEstimate {
    pub fn bias(&self) -> BiasVector {
        self.params.to_internal()
    }
}

/// What a run stores.
pub struct RunInput<'a> {
    pub started: SystemTime,
    pub finished: SystemTime,
    pub trigger: Trigger,
    pub plots: usize,
    pub reference_points: usize,
    pub data_time: Option<f64>,
    pub solution: &'a NetworkSolution,
}

pub fn rfc3339(t: SystemTime) -> String {
    humantime::format_rfc3339_millis(t).to_string()
}

#[derive(Clone)]
pub struct Store {
    pool: SqlitePool,
}

impl Store {
    /// Opens (creating when missing) and migrates the database.
    pub async fn open(url: &str) -> Result<Store, StorageError> {
        let options = SqliteConnectOptions::from_str(url)?
            .create_if_missing(true)
            .journal_mode(SqliteJournalMode::Wal)
            // WAL + NORMAL: a power cut may lose the last commit, never corrupt.
            .synchronous(SqliteSynchronous::Normal)
            .foreign_keys(true);
        let pool = SqlitePoolOptions::new()
            .max_connections(4)
            .connect_with(options)
            .await?;
        sqlx::migrate!("./migrations").run(&pool).await?;
        Ok(Store { pool })
    }

    pub async fn close(&self) {
        self.pool.close().await;
    }

    pub async fn ping(&self) -> Result<(), StorageError> {
        sqlx::query("SELECT 1").execute(&self.pool).await?;
        Ok(())
    }

    /// Stores a run and all its results atomically; returns the run id and each
    /// radar's stored estimate.
    pub async fn insert_run(
        &self,
        run: RunInput<'_>,
    ) -> Result<(RunRecord, Vec<StoredEstimate>), StorageError> {
        let started_at = rfc3339(run.started);
        let finished_at = rfc3339(run.finished);
        let duration_ms = run
            .finished
            .duration_since(run.started)
            .unwrap_or_default()
            .as_secs_f64()
            * 1000.0;
        let accepted = run
            .solution
            .estimates
            .iter()
            .filter(|e| e.status == Status::Accepted)
            .count() as i64;
        let mode = serde_json::to_value(run.solution.mode)?
            .as_str()
            .unwrap_or("sequential")
            .to_string();
        let mut tx = self.pool.begin().await?;
        let run_id: i64 = sqlx::query(
            "INSERT INTO runs (started_at, finished_at, mode, trigger_kind, plots, reference_points, data_time, duration_ms, accepted)
             VALUES (?, ?, ?, ?, ?, ?, ?, ?, ?) RETURNING id",
        )
        .bind(&started_at)
        .bind(&finished_at)
        .bind(&mode)
        .bind(run.trigger.as_str())
        .bind(run.plots as i64)
        .bind(run.reference_points as i64)
        .bind(run.data_time)
        .bind(duration_ms)
        .bind(accepted)
        .fetch_one(&mut *tx)
        .await?
        .get(0);
        let mut stored = Vec::new();
        for e in &run.solution.estimates {
            let body = served_json(e, run_id, &finished_at)?;
            sqlx::query(
                "INSERT INTO estimates (run_id, radar, reference_radar, status, params, sigma, covariance, pairs, rejected_pairs, residual_rms_m, chi2_per_dof, condition_number, estimated_at, body)
                 VALUES (?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?)",
            )
            .bind(run_id)
            .bind(&e.radar)
            .bind(&e.reference)
            .bind(e.status.as_str())
            .bind(serde_json::to_string(&e.params)?)
            .bind(serde_json::to_string(&e.sigma)?)
            .bind(serde_json::to_string(&e.covariance)?)
            .bind(e.pairs as i64)
            .bind(e.rejected_pairs as i64)
            .bind(e.residual_rms_m)
            .bind(e.chi2_per_dof)
            .bind(e.condition)
            .bind(&finished_at)
            .bind(body.to_string())
            .execute(&mut *tx)
            .await?;
            stored.push(StoredEstimate {
                run_id,
                radar: e.radar.clone(),
                status: e.status.as_str().to_string(),
                estimated_at: finished_at.clone(),
                params: e.params,
                body,
            });
        }
        tx.commit().await?;
        let record = RunRecord {
            run_id,
            started_at,
            finished_at,
            mode,
            trigger: run.trigger.as_str().to_string(),
            plots: run.plots as i64,
            reference_points: run.reference_points as i64,
            data_time: run.data_time,
            duration_ms,
            accepted,
        };
        Ok((record, stored))
    }

    /// The newest accepted estimate of a radar.
    pub async fn latest_accepted(
        &self,
        radar: &str,
    ) -> Result<Option<StoredEstimate>, StorageError> {
        let row = sqlx::query(
            "SELECT run_id, radar, status, estimated_at, params, body FROM estimates
             WHERE radar = ? AND status = 'accepted' ORDER BY id DESC LIMIT 1",
        )
        .bind(radar)
        .fetch_optional(&self.pool)
        .await?;
        row.map(stored_from_row).transpose()
    }

    /// A radar's results, newest first.
    pub async fn history(
        &self,
        radar: &str,
        limit: i64,
    ) -> Result<Vec<StoredEstimate>, StorageError> {
        let rows = sqlx::query(
            "SELECT run_id, radar, status, estimated_at, params, body FROM estimates
             WHERE radar = ? ORDER BY id DESC LIMIT ?",
        )
        .bind(radar)
        .bind(limit)
        .fetch_all(&self.pool)
        .await?;
        rows.into_iter().map(stored_from_row).collect()
    }

    /// Runs, newest first.
    pub async fn runs(&self, limit: i64) -> Result<Vec<RunRecord>, StorageError> {
        let rows = sqlx::query(
            "SELECT id, started_at, finished_at, mode, trigger_kind, plots, reference_points, data_time, duration_ms, accepted
             FROM runs ORDER BY id DESC LIMIT ?",
        )
        .bind(limit)
        .fetch_all(&self.pool)
        .await?;
        Ok(rows
            .into_iter()
            .map(|r| RunRecord {
                run_id: r.get(0),
                started_at: r.get(1),
                finished_at: r.get(2),
                mode: r.get(3),
                trigger: r.get(4),
                plots: r.get(5),
                reference_points: r.get(6),
                data_time: r.get(7),
                duration_ms: r.get(8),
                accepted: r.get(9),
            })
            .collect())
    }
}

fn stored_from_row(r: sqlx::sqlite::SqliteRow) -> Result<StoredEstimate, StorageError> {
    let params: String = r.get(4);
    let body: String = r.get(5);
    Ok(StoredEstimate {
        run_id: r.get(0),
        radar: r.get(1),
        status: r.get(2),
        estimated_at: r.get(3),
        params: serde_json::from_str(&params)?,
        body: serde_json::from_str(&body)?,
    })
}

/// The engine's JSON for one radar plus `run_id` and `estimated_at`.
fn served_json(e: &RadarEstimate, run_id: i64, estimated_at: &str) -> Result<Value, StorageError> {
    let mut v = serde_json::to_value(e)?;
    v["run_id"] = Value::from(run_id);
    v["estimated_at"] = Value::from(estimated_at);
    Ok(v)
}
