//! Storage: the database of registration runs and per-radar estimates (sqlx), embedded
//! SQLite (WAL journal, migrations from `migrations/sqlite`) or a shared PostgreSQL
//! (`migrations/postgres`, the same tables), as typed rows: a status is a [`crate::registration::Status`],
//! every parameter and sigma a number, the covariance rows of its own. A run and all its
//! results are written in one transaction, so a crash leaves either the whole run or none
//! of it, and under the epoch of the leader that stores it (fencing: a stale leader's
//! transaction finds a later epoch and stores nothing).
//!
//! - [`pool`]: opening either engine, the file's identity, the write health readiness reads;
//! - [`rows`]: one struct per table, the column list its insert and selects share;
//! - [`write`]: [`Store`], the writing handle the registration runner owns: a run in one
//!   transaction;
//! - [`read`]: [`Reader`], the read-only handle the API gets;
//! - [`terms`]: leaders' epochs, and [`lease`]: PostgreSQL's leadership lock and the
//!   notices of runs stored by any instance.

/// Runs `$body` with `$p` bound to whichever pool this is: the queries are written once,
/// in the SQL both engines take (`$N` parameters).
macro_rules! on_pool {
    ($pool:expr, $p:ident => $body:expr) => {
        match $pool {
            Pool::Sqlite($p) => $body,
            Pool::Postgres($p) => $body,
        }
    };
}

/// Runs `$body` (a transaction's statements, ending in `Ok`) on a connection of `$p`'s own,
/// closed instead of returned to the pool when the body fails: a connection whose commit
/// or rollback failed may still be inside its transaction, and reused it would wedge every
/// later write (SQLite: its write lock held, each later "transaction" a savepoint of the
/// open one, never committed).
macro_rules! discarding {
    ($p:expr, $conn:ident => $body:expr) => {{
        let mut $conn = $p.acquire().await?;
        let outcome: Result<_, StorageError> = async { $body }.await;
        if outcome.is_err() {
            let _ = $conn.close().await;
        }
        outcome
    }};
}

pub mod lease;
mod pool;
mod read;
mod rows;
mod terms;
mod write;

use std::time::SystemTime;

use serde::Serialize;
use sqlx::postgres::PgConnectOptions;

pub use lease::{Lease, Notice, Renewal, RunNotices};
pub use pool::{WriteFailure, redact};
pub use terms::Term;

pub use crate::config::Backend;
use crate::config::Mode;
use crate::registration::changes::{BiasChange, Comparison};
use crate::registration::integrity::ReferenceIntegrity;
use crate::registration::{HeldCalibration, NetworkSolution, RadarEstimate};
use pool::{FileIdentity, Pool, WriteHealth};
use rows::RunRow;

#[derive(Debug, thiserror::Error)]
pub enum StorageError {
    #[error("database: {0}")]
    Sqlx(#[from] sqlx::Error),
    #[error("migrations: {0}")]
    Migrate(#[from] sqlx::migrate::MigrateError),
    #[error("stored value: {0}")]
    Corrupt(String),
    #[error("the database file {0} is gone or was replaced since the service opened it")]
    Gone(String),
    #[error("not a sqlite:// or postgres:// database URL: {0}")]
    Url(String),
    #[error("{0}")]
    Unsupported(&'static str),
    /// The last write did not reach the database (a full disk, a read-only file, a
    /// refused transaction): nothing is stored until a write succeeds again.
    #[error("the last write to the database failed: {0}")]
    WriteFailing(String),
    #[error(
        "fenced: this instance's epoch {epoch} is not the current one ({current:?}, held by {holder:?}); nothing stored"
    )]
    Fenced {
        epoch: i64,
        current: Option<i64>,
        holder: Option<String>,
    },
}

impl StorageError {
    /// The database cannot be reached (server down, network, pool exhausted): a state
    /// to wait out, not a fault of the request or of what is stored.
    pub(crate) fn is_unreachable(&self) -> bool {
        matches!(
            self,
            StorageError::Sqlx(
                sqlx::Error::Io(_)
                    | sqlx::Error::PoolTimedOut
                    | sqlx::Error::PoolClosed
                    | sqlx::Error::Tls(_)
            )
        )
    }
}

/// The writing handle: registration runs go in here.
#[derive(Clone)]
pub struct Store {
    pool: Pool,
    file: Option<FileIdentity>,
    health: WriteHealth,
    /// PostgreSQL: how to open a session of our own (the leadership lease).
    connect: Option<PgConnectOptions>,
}

/// The read-only handle.
#[derive(Clone)]
pub struct Reader {
    pool: Pool,
    file: Option<FileIdentity>,
    health: WriteHealth,
}

/// The channel on which a stored run's id is announced (PostgreSQL).
pub(crate) const RUNS_CHANNEL: &str = "gridlock_runs";

pub(crate) fn rfc3339(t: SystemTime) -> String {
    humantime::format_rfc3339_millis(t).to_string()
}

/// How a run was started.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, utoipa::ToSchema)]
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

    fn parse(s: &str) -> Result<Trigger, StorageError> {
        match s {
            "periodic" => Ok(Trigger::Periodic),
            "manual" => Ok(Trigger::Manual),
            other => Err(StorageError::Corrupt(format!("trigger {other:?}"))),
        }
    }
}

/// A run's summary row.
#[derive(Debug, Clone, Serialize, utoipa::ToSchema)]
pub struct RunRecord {
    pub(crate) run_id: i64,
    pub(crate) started_at: String,
    pub(crate) finished_at: String,
    pub(crate) mode: Mode,
    pub(crate) trigger: Trigger,
    pub(crate) plots: i64,
    pub(crate) reference_points: i64,
    /// Newest plot time (data time) the run saw.
    pub(crate) data_time: Option<f64>,
    pub(crate) duration_ms: f64,
    /// Radars whose estimate was accepted.
    pub(crate) accepted: i64,
    /// The split distance when the run was made; `null` for runs stored before it was
    /// recorded, or without a target seen by two radars.
    pub(crate) split: Option<SplitFigures>,
    /// What testing the run's GPS/ADS-B references found: latency taken off, aircraft
    /// excluded; `null` for runs stored before it was recorded.
    pub(crate) references: Option<ReferenceIntegrity>,
}

/// The split distance over the last two minutes of data at a run: the distance between
/// radars' time-aligned positions of the same target, raw and with the run's corrections.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, utoipa::ToSchema)]
pub struct SplitFigures {
    /// Aligned pairs measured.
    pub pairs: i64,
    pub raw_median_m: Option<f64>,
    pub raw_p95_m: Option<f64>,
    pub corrected_median_m: Option<f64>,
    pub corrected_p95_m: Option<f64>,
}

/// One stored estimate of one radar, as served: the run it came from and the engine's
/// estimate, as read back (its internal bias rebuilt from the stored edge units).
#[derive(Debug, Clone, PartialEq, Serialize, utoipa::ToSchema)]
pub struct StoredEstimate {
    pub(crate) run_id: i64,
    /// RFC 3339.
    pub(crate) estimated_at: String,
    #[serde(flatten)]
    pub(crate) estimate: RadarEstimate,
}

impl StoredEstimate {
    /// An estimate of run `run_id` as storage keeps it (see
    /// [`RadarEstimate::internal_from_edge`]).
    fn new(run_id: i64, estimated_at: String, mut estimate: RadarEstimate) -> StoredEstimate {
        estimate.internal_from_edge();
        StoredEstimate {
            run_id,
            estimated_at,
            estimate,
        }
    }

    /// This estimate as the master's calibration to hold while its references are
    /// missing: only an accepted, absolute calibration against reference data.
    pub(crate) fn held_calibration(&self) -> Option<HeldCalibration> {
        self.estimate.held_calibration(self.run_id)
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
    pub split: Option<SplitFigures>,
    /// The estimates, with their residuals where computed.
    pub solution: &'a NetworkSolution,
    /// The bias changes its estimates show against the baselines: stored with the run,
    /// under its id, or not at all.
    pub changes: &'a [Comparison],
}

/// A stored run: its record, each radar's estimate, the bias changes it detected.
#[derive(Debug, Clone)]
pub struct StoredRun {
    pub record: RunRecord,
    pub estimates: Vec<StoredEstimate>,
    pub(crate) changes: Vec<BiasChange>,
}

impl StoredRun {
    /// What storing `run` as run `run_id` gives, without a database: an offline estimate
    /// read as a stored run is read (the report of recorded plots).
    pub fn unstored(run: &RunInput<'_>, run_id: i64) -> Result<StoredRun, StorageError> {
        let (started_at, finished_at) = (rfc3339(run.started), rfc3339(run.finished));
        let mut record = RunRow::of(run, None, &started_at, &finished_at).into_record(run_id)?;
        record.references = Some(run.solution.integrity.clone());
        let estimates = run
            .solution
            .estimates
            .iter()
            .map(|e| StoredEstimate::new(run_id, finished_at.clone(), e.clone()))
            .collect();
        Ok(StoredRun {
            record,
            estimates,
            changes: Vec::new(),
        })
    }
}

#[cfg(test)]
pub(crate) mod tests;
