//! Storage: the database of registration runs and per-radar estimates (sqlx), embedded
//! SQLite (WAL journal, migrations from `migrations/sqlite`) or a shared PostgreSQL
//! (`migrations/postgres`, the same tables), as typed rows: a status is a [`Status`],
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
use crate::domain::NoiseFigures;
use crate::domain::params::{BiasCovariance, BiasVector, Datum, Param, ParamValues};
use crate::registration::changes::BiasChange;
use crate::registration::integrity::{RadarIntegrity, ReferenceIntegrity};
use crate::registration::{
    AssociationFigures, HeldCalibration, NetworkSolution, REFERENCE, RadarEstimate,
    ResidualSummary, Status,
};
use pool::{FileIdentity, Pool, WriteHealth};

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
    pub fn is_unreachable(&self) -> bool {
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
pub const RUNS_CHANNEL: &str = "gridlock_runs";

pub fn rfc3339(t: SystemTime) -> String {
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
    pub run_id: i64,
    pub started_at: String,
    pub finished_at: String,
    pub mode: Mode,
    pub trigger: Trigger,
    pub plots: i64,
    pub reference_points: i64,
    /// Newest plot time (data time) the run saw.
    pub data_time: Option<f64>,
    pub duration_ms: f64,
    /// Radars whose estimate was accepted.
    pub accepted: i64,
    /// The split distance when the run was made; `null` for runs stored before it was
    /// recorded, or without a target seen by two radars.
    pub split: Option<SplitFigures>,
    /// What testing the run's GPS/ADS-B references found: latency taken off, aircraft
    /// excluded; `null` for runs stored before it was recorded.
    pub references: Option<ReferenceIntegrity>,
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

/// One stored estimate of one radar, as served.
#[derive(Debug, Clone, PartialEq, Serialize, utoipa::ToSchema)]
pub struct StoredEstimate {
    pub run_id: i64,
    /// RFC 3339.
    pub estimated_at: String,
    pub radar: String,
    /// The radar (or `"reference"`) it was registered against; null for a fixed master.
    pub reference: Option<String>,
    pub status: Status,
    /// `null` for a parameter without data (not estimated, or no solve).
    pub params: ParamValues,
    /// Standard deviations in the estimate's datum.
    pub sigma: ParamValues,
    /// `absolute` (anchored on GPS/ADS-B) or `relative` (to the uncalibrated master
    /// `relative_to`); `null` without values.
    pub datum: Option<Datum>,
    pub relative_to: Option<String>,
    /// For a held master calibration: the run it was accepted in.
    pub held_from_run: Option<i64>,
    /// Names of the estimated parameters: the order of `correlation` and `covariance`
    /// (empty when nothing was estimated).
    pub parameters: Vec<String>,
    pub correlation: Vec<Vec<f64>>,
    /// Absolute covariance of the estimated parameters, edge units (degrees).
    pub covariance: Vec<Vec<f64>>,
    pub pairs: i64,
    pub rejected_pairs: i64,
    pub residual_rms_m: Option<f64>,
    pub chi2_per_dof: Option<f64>,
    pub condition: Option<f64>,
    /// The radar's noise estimated from the run's residuals; `null` without enough pairs.
    pub noise: Option<NoiseFigures>,
    /// The standard errors of `noise`.
    pub noise_sigma: Option<NoiseFigures>,
    /// How the pairs were found; `null` without pairs.
    pub association: Option<AssociationFigures>,
    /// The radar's whitened residuals against its link at this estimate; `null` without
    /// a solved link (a fixed master, no pairs) and for runs stored before they were kept.
    pub residuals: Option<ResidualSummary>,
    /// What the absolute datum rests on (see the engine's `RadarEstimate::anchor`).
    pub anchor: Option<String>,
    pub anchors: i64,
    /// The anchored neighbours `anchor` was calibrated with (sequential mode).
    pub anchor_neighbours: Vec<String>,
    pub chain_links: Option<i64>,
    /// The radar's own tests and what they excluded (see the engine's
    /// `RadarEstimate::integrity`).
    pub integrity: Option<RadarIntegrity>,
}

impl StoredEstimate {
    /// The bias in internal units.
    pub fn bias(&self) -> BiasVector {
        self.params.to_internal()
    }

    /// This estimate as the master's calibration to hold while its references are
    /// missing: only an accepted, absolute calibration against reference data.
    pub fn held_calibration(&self) -> Option<HeldCalibration> {
        let calibrated = self.status == Status::Accepted
            && self.datum == Some(Datum::Absolute)
            && self.reference.as_deref() == Some(REFERENCE);
        if !calibrated {
            return None;
        }
        let parameters: Vec<Param> = self
            .parameters
            .iter()
            .map(|n| Param::ALL.into_iter().find(|p| p.name() == n))
            .collect::<Option<_>>()?;
        let mut covariance = BiasCovariance::zeros();
        for (a, pa) in parameters.iter().enumerate() {
            for (b, pb) in parameters.iter().enumerate() {
                let v = self.covariance.get(a)?.get(b)?;
                covariance[(pa.slot(), pb.slot())] = v / (pa.to_edge() * pb.to_edge());
            }
        }
        Some(HeldCalibration {
            run_id: self.run_id,
            parameters,
            bias: self.bias(),
            covariance,
        })
    }

    fn from_engine(
        e: &RadarEstimate,
        residuals: Option<ResidualSummary>,
        run_id: i64,
        estimated_at: &str,
    ) -> StoredEstimate {
        StoredEstimate {
            run_id,
            estimated_at: estimated_at.to_string(),
            radar: e.radar.clone(),
            reference: e.reference.clone(),
            status: e.status,
            params: e.params,
            sigma: e.sigma,
            datum: e.datum,
            relative_to: e.relative_to.clone(),
            held_from_run: e.held_from_run,
            parameters: e.parameters.iter().map(|p| p.to_string()).collect(),
            correlation: e.correlation.clone(),
            covariance: e.covariance.clone(),
            pairs: e.pairs as i64,
            rejected_pairs: e.rejected_pairs as i64,
            residual_rms_m: e.residual_rms_m,
            chi2_per_dof: e.chi2_per_dof,
            condition: e.condition,
            noise: e.noise,
            noise_sigma: e.noise_sigma,
            association: e.association,
            residuals,
            anchor: e.anchor.clone(),
            anchors: e.anchors as i64,
            anchor_neighbours: e.anchor_neighbours.clone(),
            chain_links: e.chain_links.map(|l| l as i64),
            integrity: e.integrity.clone(),
        }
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
    pub solution: &'a NetworkSolution,
    /// Each estimate's residuals (as [`crate::registration::residuals`] gives them, in
    /// the solution's order); empty when they were not computed.
    pub residuals: &'a [Option<ResidualSummary>],
    /// Called with the new run's id inside its transaction: the bias changes it detected,
    /// stored with the run or not at all.
    pub changes: &'a mut (dyn FnMut(i64) -> Vec<BiasChange> + Send),
}

/// A stored run: its record, each radar's estimate, the bias changes it detected.
#[derive(Debug, Clone)]
pub struct StoredRun {
    pub record: RunRecord,
    pub estimates: Vec<StoredEstimate>,
    pub changes: Vec<BiasChange>,
}

#[cfg(test)]
mod tests;
