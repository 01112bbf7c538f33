//! Storage: the database of registration runs and per-radar estimates (sqlx), embedded
//! SQLite (WAL journal, migrations from `migrations/sqlite`) or a shared PostgreSQL
//! (`migrations/postgres`, the same tables), as typed rows: a status is a [`Status`],
//! every parameter and sigma a number, the covariance rows of its own. A run and all its
//! results are written in one transaction, so a crash leaves either the whole run or none
//! of it, and under the epoch of the leader that stores it (fencing: a stale leader's
//! transaction finds a later epoch and stores nothing). [`Store`] writes (the registration
//! runner owns it); [`Reader`] is the read-only handle the API gets; [`lease`] holds
//! PostgreSQL's leadership lock and hears of runs stored by any instance.

pub mod lease;

use std::collections::BTreeMap;
use std::str::FromStr;
use std::sync::Arc;
use std::time::SystemTime;

use tokio::sync::watch;

use serde::Serialize;
use std::time::Duration;

use sqlx::postgres::{PgConnectOptions, PgPool, PgPoolOptions, PgRow};
use sqlx::sqlite::{
    SqliteConnectOptions, SqliteJournalMode, SqlitePool, SqlitePoolOptions, SqliteRow,
    SqliteSynchronous,
};
use sqlx::{Connection, Row};

pub use lease::{Lease, Notice, Renewal, RunNotices};

pub use crate::config::Backend;
use crate::config::Mode;
use crate::domain::params::{BiasCovariance, BiasVector, Datum, Param, ParamValues, correlation};
use crate::domain::{Indicator, NoiseFigures};
use crate::registration::changes::BiasChange;
use crate::registration::integrity::{
    ExcludedReference, ProtectionLevel, RadarExclusion, RadarIntegrity, ReferenceIntegrity,
};
use crate::registration::{
    AssociationFigures, HeldCalibration, NetworkSolution, REFERENCE, RESIDUAL_HISTOGRAM_BINS,
    RadarEstimate, ResidualSummary, Status,
};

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

/// The database file as opened: a run is stored only while the same file is there (a
/// file deleted under a running service would take every later run with it).
#[derive(Debug, Clone, PartialEq, Eq)]
struct FileIdentity {
    path: std::path::PathBuf,
    device: u64,
    inode: u64,
}

impl FileIdentity {
    fn of(path: &std::path::Path) -> Option<FileIdentity> {
        use std::os::unix::fs::MetadataExt;
        let m = std::fs::metadata(path).ok()?;
        Some(FileIdentity {
            path: path.to_path_buf(),
            device: m.dev(),
            inode: m.ino(),
        })
    }

    fn check(this: &Option<FileIdentity>) -> Result<(), StorageError> {
        match this {
            Some(f) if FileIdentity::of(&f.path).as_ref() != Some(f) => {
                Err(StorageError::Gone(f.path.display().to_string()))
            }
            _ => Ok(()),
        }
    }
}

/// Whether the last write reached the database, shared by the writing and the reading
/// handle (readiness says 503 while it did not). Written only by [`Store`]'s writes.
#[derive(Clone, Default)]
struct WriteHealth(Arc<watch::Sender<Option<WriteFailure>>>);

/// A write that did not reach the database: why, and since when writes fail.
#[derive(Debug, Clone, PartialEq)]
pub struct WriteFailure {
    pub reason: String,
    pub since: SystemTime,
}

impl WriteHealth {
    fn failing(&self) -> Option<WriteFailure> {
        self.0.borrow().clone()
    }

    /// Records a write's outcome; a fencing refusal says nothing of the database.
    fn record<T>(&self, outcome: &Result<T, StorageError>) {
        match outcome {
            Ok(_) => {
                self.0.send_if_modified(|f| f.take().is_some());
            }
            Err(StorageError::Fenced { .. }) => {}
            Err(e) => {
                let reason = e.to_string();
                self.0.send_modify(|f| {
                    let since = f.as_ref().map_or_else(SystemTime::now, |f| f.since);
                    *f = Some(WriteFailure { reason, since });
                });
            }
        }
    }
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

pub fn rfc3339(t: SystemTime) -> String {
    humantime::format_rfc3339_millis(t).to_string()
}

/// The columns of an estimate row, in the order [`estimate_from_row`] reads them.
const ESTIMATE_COLUMNS: &str = "id, run_id, estimated_at, radar, reference_radar, status, \
    range_offset_m, azimuth_offset_deg, site_east_m, site_north_m, range_gain, time_offset_s, \
    range_offset_sigma_m, azimuth_offset_sigma_deg, site_east_sigma_m, site_north_sigma_m, \
    range_gain_sigma, time_offset_sigma_s, pairs, rejected_pairs, residual_rms_m, chi2_per_dof, \
    condition_number, datum, relative_to, held_from_run, noise_range_sigma_m, \
    noise_azimuth_sigma_deg, noise_range_sigma_se_m, noise_azimuth_sigma_se_deg, identity_pairs, \
    gated_pairs, ambiguous_rejected, misassociation_rate, residual_pairs, residual_beyond_gate, \
    residual_mean, residual_sd, residual_outside, anchor, anchors, chain_links, \
    clock_drift_s_per_h, clock_drift_sigma_s_per_h, gated_share, radar_excluded, tested_targets, \
    disputed_targets, protection_state, protection_level_m, protection_sigma_m, \
    protection_range_m, protection_hypotheses, protection_source, separation_chi2, \
    separation_limit";

const RUN_COLUMNS: &str = "id, started_at, finished_at, mode, trigger_kind, plots, \
    reference_points, data_time, duration_ms, accepted, split_pairs, split_raw_median_m, \
    split_raw_p95_m, split_corrected_median_m, split_corrected_p95_m";

/// A new term: the epoch after the current one, taken by `$1`.
const TAKE_EPOCH: &str = "INSERT INTO cluster_leader (id, epoch, instance) VALUES (1, 1, $1)
    ON CONFLICT (id) DO UPDATE SET epoch = cluster_leader.epoch + 1, instance = excluded.instance
    RETURNING epoch";
const RECORD_EPOCH: &str =
    "INSERT INTO leader_epochs (epoch, instance, taken_at) VALUES ($1, $2, $3)";

/// The channel on which a stored run's id is announced (PostgreSQL).
pub const RUNS_CHANNEL: &str = "gridlock_runs";

/// A leader's term: the epoch it took and its instance name. Every run is stored under
/// one, checked in the run's own transaction.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Term {
    pub epoch: i64,
    pub instance: String,
}

/// A database URL without its password, for messages and logs.
pub fn redact(url: &str) -> String {
    match (url.find("://"), url.rfind('@')) {
        (Some(s), Some(at)) if at > s => {
            let user = &url[s + 3..at];
            let user = user.split_once(':').map_or(user, |(u, _)| u);
            format!("{}://{user}@{}", &url[..s], &url[at + 1..])
        }
        _ => url.to_string(),
    }
}

#[derive(Clone)]
enum Pool {
    Sqlite(SqlitePool),
    Postgres(PgPool),
}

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

/// The cells of a result row, whichever engine it came from.
trait Cells {
    fn int(&self, i: usize) -> Result<i64, sqlx::Error>;
    fn opt_int(&self, i: usize) -> Result<Option<i64>, sqlx::Error>;
    fn real(&self, i: usize) -> Result<f64, sqlx::Error>;
    fn opt_real(&self, i: usize) -> Result<Option<f64>, sqlx::Error>;
    fn text(&self, i: usize) -> Result<String, sqlx::Error>;
    fn opt_text(&self, i: usize) -> Result<Option<String>, sqlx::Error>;
}

macro_rules! impl_cells {
    ($row:ty) => {
        impl Cells for $row {
            fn int(&self, i: usize) -> Result<i64, sqlx::Error> {
                self.try_get(i)
            }
            fn opt_int(&self, i: usize) -> Result<Option<i64>, sqlx::Error> {
                self.try_get(i)
            }
            fn real(&self, i: usize) -> Result<f64, sqlx::Error> {
                self.try_get(i)
            }
            fn opt_real(&self, i: usize) -> Result<Option<f64>, sqlx::Error> {
                self.try_get(i)
            }
            fn text(&self, i: usize) -> Result<String, sqlx::Error> {
                self.try_get(i)
            }
            fn opt_text(&self, i: usize) -> Result<Option<String>, sqlx::Error> {
                self.try_get(i)
            }
        }
    };
}
impl_cells!(SqliteRow);
impl_cells!(PgRow);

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

/// Which estimates of a radar or run to read.
#[derive(Clone, Copy)]
enum Selection<'a> {
    /// A radar's newest `limit`, accepted ones only when `accepted`.
    Radar {
        radar: &'a str,
        accepted: bool,
        limit: i64,
    },
    /// Every estimate of one run, in the run's (configuration) order.
    Run(i64),
}

/// Binds a selection's radar or run (the `$1` of its child-table filter).
macro_rules! bind_selection {
    ($query:expr, $which:expr) => {
        match $which {
            Selection::Radar { radar, .. } => $query.bind(radar),
            Selection::Run(run_id) => $query.bind(run_id),
        }
    };
}

impl Store {
    /// Opens (creating when missing) and migrates the database: a SQLite file, or a
    /// PostgreSQL server whose sessions carry `gridlock/INSTANCE` as application name.
    pub async fn open(url: &str, instance: &str) -> Result<Store, StorageError> {
        match Backend::of(url).ok_or_else(|| StorageError::Url(redact(url)))? {
            Backend::Sqlite => Self::open_sqlite(url).await,
            Backend::Postgres => Self::open_postgres(url, instance).await,
        }
    }

    async fn open_sqlite(url: &str) -> Result<Store, StorageError> {
        let options = SqliteConnectOptions::from_str(url)?;
        let filename = options.get_filename().to_path_buf();
        let options = options
            .create_if_missing(true)
            .journal_mode(SqliteJournalMode::Wal)
            // WAL + FULL: a commit is on disk before a run is answered with its id, so a
            // power cut loses no acknowledged run (one fsync a run: runs are seconds apart).
            .synchronous(SqliteSynchronous::Full)
            .foreign_keys(true);
        let pool = SqlitePoolOptions::new()
            .max_connections(4)
            .connect_with(options)
            .await?;
        sqlx::migrate!("./migrations/sqlite").run(&pool).await?;
        // An in-memory database has no file to lose.
        let file = FileIdentity::of(&filename);
        Ok(Store {
            pool: Pool::Sqlite(pool),
            file,
            health: WriteHealth::default(),
            connect: None,
        })
    }

    async fn open_postgres(url: &str, instance: &str) -> Result<Store, StorageError> {
        let options =
            PgConnectOptions::from_str(url)?.application_name(&format!("gridlock/{instance}"));
        let pool = PgPoolOptions::new()
            // Queries, the run being stored, and the notification listener.
            .max_connections(6)
            // An unreachable server answers "not ready" within seconds, not at the
            // default 30 s.
            .acquire_timeout(Duration::from_secs(3))
            .connect_with(options.clone())
            .await?;
        // Instances starting together take turns at the migrations (sqlx locks them).
        sqlx::migrate!("./migrations/postgres").run(&pool).await?;
        Ok(Store {
            pool: Pool::Postgres(pool),
            file: None,
            health: WriteHealth::default(),
            connect: Some(options),
        })
    }

    pub fn backend(&self) -> Backend {
        match self.pool {
            Pool::Sqlite(_) => Backend::Sqlite,
            Pool::Postgres(_) => Backend::Postgres,
        }
    }

    pub fn reader(&self) -> Reader {
        Reader {
            pool: self.pool.clone(),
            file: self.file.clone(),
            health: self.health.clone(),
        }
    }

    pub async fn close(&self) {
        on_pool!(&self.pool, p => p.close().await)
    }

    /// Takes the next epoch for `instance` without a lease: the single instance on an
    /// embedded database (any other instance writing to the same file is fenced off).
    /// On PostgreSQL a term comes only with a lease ([`Store::try_lease`]).
    pub async fn begin_term(&self, instance: &str) -> Result<Term, StorageError> {
        if self.backend() == Backend::Postgres {
            return Err(StorageError::Unsupported(
                "on PostgreSQL a term is taken with the lease",
            ));
        }
        let taken = on_pool!(&self.pool, p => discarding!(p, conn => {
            let mut tx = conn.begin().await?;
            let epoch: i64 = sqlx::query_scalar(TAKE_EPOCH).bind(instance).fetch_one(&mut *tx).await?;
            sqlx::query(RECORD_EPOCH)
                .bind(epoch)
                .bind(instance)
                .bind(rfc3339(SystemTime::now()))
                .execute(&mut *tx)
                .await?;
            tx.commit().await?;
            Ok(Term { epoch, instance: instance.to_string() })
        }));
        self.health.record(&taken);
        taken
    }

    /// Why writes fail, while the last one did.
    pub fn write_failure(&self) -> Option<WriteFailure> {
        self.health.failing()
    }

    /// Writes one small row and commits it: whether the database takes writes again
    /// after a failed one (space freed, the server back). Clears the failure on success.
    pub async fn probe_write(&self) -> Result<(), StorageError> {
        let probed = async {
            FileIdentity::check(&self.file)?;
            on_pool!(&self.pool, p => discarding!(p, conn => {
                let mut tx = conn.begin().await?;
                sqlx::query(
                    "INSERT INTO write_probe (id, written_at) VALUES (1, $1)
                     ON CONFLICT (id) DO UPDATE SET written_at = excluded.written_at",
                )
                .bind(rfc3339(SystemTime::now()))
                .execute(&mut *tx)
                .await?;
                tx.commit().await?;
                Ok(())
            }))
        }
        .await;
        self.health.record(&probed);
        probed
    }

    /// PostgreSQL: takes the leadership lease (for `ttl`, by the database's clock) with
    /// the next epoch, if the current one expired.
    pub async fn try_lease(
        &self,
        instance: &str,
        ttl: Duration,
    ) -> Result<Option<Lease>, StorageError> {
        let Some(options) = &self.connect else {
            return Err(StorageError::Unsupported(
                "a leadership lease needs a postgres:// database",
            ));
        };
        Lease::try_take(options, instance, ttl).await
    }

    /// PostgreSQL: the stream of stored runs' ids.
    pub async fn listen(&self) -> Result<Option<RunNotices>, StorageError> {
        match &self.pool {
            Pool::Sqlite(_) => Ok(None),
            Pool::Postgres(p) => Ok(Some(RunNotices::listen(p).await?)),
        }
    }

    /// Stores a run and all its results atomically, under `term`: if another instance
    /// has taken a later epoch, nothing is stored ([`StorageError::Fenced`]).
    /// A run that fails to commit is rolled back, its connection discarded, and every
    /// later readiness check fails until a write succeeds again.
    pub async fn insert_run(
        &self,
        term: &Term,
        run: RunInput<'_>,
    ) -> Result<StoredRun, StorageError> {
        let written = self.write_run(term, run).await;
        self.health.record(&written);
        written
    }

    async fn write_run(&self, term: &Term, run: RunInput<'_>) -> Result<StoredRun, StorageError> {
        FileIdentity::check(&self.file)?;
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
        let mode = run.solution.mode;
        // PostgreSQL: the share lock makes a takeover wait for this transaction (and
        // this one see a takeover that committed first), and the lease must not have
        // expired by the database's clock (a leader frozen past it stores nothing).
        // SQLite writes one at a time, without a lease.
        let fence = match self.pool {
            Pool::Sqlite(_) => "SELECT epoch, instance, 1 FROM cluster_leader WHERE id = 1",
            Pool::Postgres(_) => {
                "SELECT epoch, instance, COALESCE(lease_expires_at > clock_timestamp(), false)
                 FROM cluster_leader WHERE id = 1 FOR SHARE"
            }
        };
        let (run_id, stored, changes) = on_pool!(&self.pool, p => discarding!(p, conn => {
            let mut tx = conn.begin().await?;
            let current: Option<(i64, String, bool)> = sqlx::query_as(fence).fetch_optional(&mut *tx).await?;
            match current {
                Some((epoch, _, true)) if epoch == term.epoch => {}
                other => {
                    return Err(StorageError::Fenced {
                        epoch: term.epoch,
                        current: other.as_ref().filter(|c| c.2).map(|c| c.0),
                        holder: other.filter(|c| c.2).map(|c| c.1),
                    });
                }
            }
            let run_id: i64 = sqlx::query_scalar(
                "INSERT INTO runs (started_at, finished_at, mode, trigger_kind, plots, reference_points,
                    data_time, duration_ms, accepted, epoch, instance, split_pairs, split_raw_median_m,
                    split_raw_p95_m, split_corrected_median_m, split_corrected_p95_m)
                 VALUES ($1, $2, $3, $4, $5, $6, $7, $8, $9, $10, $11, $12, $13, $14, $15, $16)
                 RETURNING id",
            )
            .bind(&started_at)
            .bind(&finished_at)
            .bind(mode.as_str())
            .bind(run.trigger.as_str())
            .bind(run.plots as i64)
            .bind(run.reference_points as i64)
            .bind(run.data_time)
            .bind(duration_ms)
            .bind(accepted)
            .bind(term.epoch)
            .bind(&term.instance)
            .bind(run.split.map(|q| q.pairs))
            .bind(run.split.and_then(|q| q.raw_median_m))
            .bind(run.split.and_then(|q| q.raw_p95_m))
            .bind(run.split.and_then(|q| q.corrected_median_m))
            .bind(run.split.and_then(|q| q.corrected_p95_m))
            .fetch_one(&mut *tx)
            .await?;
            let mut stored = Vec::with_capacity(run.solution.estimates.len());
            for (i, e) in run.solution.estimates.iter().enumerate() {
                let residuals = run.residuals.get(i).cloned().flatten();
                let s = StoredEstimate::from_engine(e, residuals, run_id, &finished_at);
                let mut insert = sqlx::query_scalar(
                    "INSERT INTO estimates (run_id, radar, reference_radar, status, pairs, rejected_pairs,
                        residual_rms_m, chi2_per_dof, condition_number, estimated_at,
                        range_offset_m, azimuth_offset_deg, site_east_m, site_north_m, range_gain, time_offset_s,
                        range_offset_sigma_m, azimuth_offset_sigma_deg, site_east_sigma_m, site_north_sigma_m,
                        range_gain_sigma, time_offset_sigma_s, datum, relative_to, held_from_run,
                        noise_range_sigma_m, noise_azimuth_sigma_deg, noise_range_sigma_se_m,
                        noise_azimuth_sigma_se_deg, identity_pairs, gated_pairs, ambiguous_rejected,
                        misassociation_rate, residual_pairs, residual_beyond_gate, residual_mean,
                        residual_sd, residual_outside, anchor, anchors, chain_links,
                        clock_drift_s_per_h, clock_drift_sigma_s_per_h, gated_share, radar_excluded,
                        tested_targets, disputed_targets, protection_state, protection_level_m,
                        protection_sigma_m, protection_range_m, protection_hypotheses,
                        protection_source, separation_chi2, separation_limit)
                     VALUES ($1, $2, $3, $4, $5, $6, $7, $8, $9, $10, $11, $12, $13, $14, $15, $16,
                        $17, $18, $19, $20, $21, $22, $23, $24, $25, $26, $27, $28, $29, $30, $31,
                        $32, $33, $34, $35, $36, $37, $38, $39, $40, $41, $42, $43, $44, $45,
                        $46, $47, $48, $49, $50, $51, $52, $53, $54, $55)
                     RETURNING id",
                )
                .bind(run_id)
                .bind(&s.radar)
                .bind(&s.reference)
                .bind(s.status.as_str())
                .bind(s.pairs)
                .bind(s.rejected_pairs)
                .bind(s.residual_rms_m)
                .bind(s.chi2_per_dof)
                .bind(s.condition)
                .bind(&finished_at);
                // Parameters, then sigmas, each in slot order (the columns' order); a value
                // exists only for a listed parameter, so 0 stands for none.
                for named in [&s.params, &s.sigma] {
                    for p in Param::ALL {
                        insert = insert.bind(named.get(p).unwrap_or(0.0));
                    }
                }
                insert = insert
                    .bind(s.datum.map(Datum::as_str))
                    .bind(&s.relative_to)
                    .bind(s.held_from_run);
                for n in [s.noise, s.noise_sigma] {
                    insert = insert
                        .bind(n.map(|n| n.range_sigma_m))
                        .bind(n.map(|n| n.azimuth_sigma_deg));
                }
                let a = s.association;
                insert = insert
                    .bind(a.map(|a| a.identity_pairs as i64))
                    .bind(a.map(|a| a.gated_pairs as i64))
                    .bind(a.map(|a| a.ambiguous_rejected as i64))
                    .bind(a.and_then(|a| a.misassociation_rate));
                let w = s.residuals.as_ref();
                insert = insert
                    .bind(w.map(|w| w.pairs as i64))
                    .bind(w.map(|w| w.beyond_gate as i64))
                    .bind(w.map(|w| w.mean))
                    .bind(w.map(|w| w.sd))
                    .bind(w.map(|w| w.outside as i64))
                    .bind(&s.anchor)
                    .bind(s.anchors)
                    .bind(s.chain_links);
                let t = s.integrity.as_ref();
                let p = t.and_then(|t| t.protection.as_ref());
                insert = insert
                    .bind(t.and_then(|t| t.clock_drift_s_per_h))
                    .bind(t.and_then(|t| t.clock_drift_sigma_s_per_h))
                    .bind(t.and_then(|t| t.gated_share))
                    .bind(t.and_then(|t| t.excluded).map(RadarExclusion::as_str))
                    .bind(t.and_then(|t| t.tested_targets).map(|n| n as i64))
                    .bind(t.and_then(|t| t.disputed_targets).map(|n| n as i64))
                    .bind(p.map(|p| p.state.as_str()))
                    .bind(p.and_then(|p| p.level_m))
                    .bind(p.map(|p| p.sigma_m))
                    .bind(p.map(|p| p.range_m))
                    .bind(p.map(|p| p.hypotheses as i64))
                    .bind(p.and_then(|p| p.source.clone()))
                    .bind(p.and_then(|p| p.separation_chi2))
                    .bind(p.and_then(|p| p.separation_limit));
                let estimate_id: i64 = insert.fetch_one(&mut *tx).await?;
                // One statement for each child table: a run stays one short transaction.
                if !s.parameters.is_empty() {
                    sqlx::QueryBuilder::new(
                        "INSERT INTO estimate_parameters (estimate_id, position, name) ",
                    )
                    .push_values(
                        s.parameters.iter().enumerate(),
                        |mut b, (position, name)| {
                            b.push_bind(estimate_id)
                                .push_bind(position as i64)
                                .push_bind(name);
                        },
                    )
                    .build()
                    .execute(&mut *tx)
                    .await?;
                }
                let cells = s.covariance.iter().enumerate().flat_map(|(row, values)| {
                    values
                        .iter()
                        .enumerate()
                        .map(move |(col, value)| (row, col, *value))
                });
                if s.covariance.iter().any(|r| !r.is_empty()) {
                    sqlx::QueryBuilder::new(
                        "INSERT INTO estimate_covariance (estimate_id, row_index, col_index, value) ",
                    )
                    .push_values(cells, |mut b, (row, col, value)| {
                        b.push_bind(estimate_id)
                            .push_bind(row as i64)
                            .push_bind(col as i64)
                            .push_bind(value);
                    })
                    .build()
                    .execute(&mut *tx)
                    .await?;
                }
                if !s.anchor_neighbours.is_empty() {
                    sqlx::QueryBuilder::new(
                        "INSERT INTO estimate_anchor_neighbours (estimate_id, position, radar) ",
                    )
                    .push_values(
                        s.anchor_neighbours.iter().enumerate(),
                        |mut b, (position, radar)| {
                            b.push_bind(estimate_id)
                                .push_bind(position as i64)
                                .push_bind(radar);
                        },
                    )
                    .build()
                    .execute(&mut *tx)
                    .await?;
                }
                if let Some(w) = &s.residuals {
                    sqlx::QueryBuilder::new(
                        "INSERT INTO estimate_residual_bins (estimate_id, bin, components) ",
                    )
                    .push_values(w.histogram.iter().enumerate(), |mut b, (bin, n)| {
                        b.push_bind(estimate_id)
                            .push_bind(bin as i64)
                            .push_bind(*n as i64);
                    })
                    .build()
                    .execute(&mut *tx)
                    .await?;
                }
                stored.push(s);
            }
            let changes = (run.changes)(run_id);
            if !changes.is_empty() {
                sqlx::QueryBuilder::new(
                    "INSERT INTO bias_changes (run_id, from_run, radar, param, from_value, to_value,
                        from_sigma, to_sigma, sigmas, data_time) ",
                )
                .push_values(&changes, |mut b, c| {
                    b.push_bind(c.run_id)
                        .push_bind(c.from_run)
                        .push_bind(&c.radar)
                        .push_bind(c.param)
                        .push_bind(c.from)
                        .push_bind(c.to)
                        .push_bind(c.from_sigma)
                        .push_bind(c.to_sigma)
                        .push_bind(c.sigmas)
                        .push_bind(c.data_time);
                })
                .build()
                .execute(&mut *tx)
                .await?;
            }
            let integrity = &run.solution.integrity;
            sqlx::query(
                "INSERT INTO run_reference_integrity (run_id, tested_aircraft, latency_s,
                    latency_sigma_s, latency_removed_s, withdrawn) VALUES ($1, $2, $3, $4, $5, $6)",
            )
            .bind(run_id)
            .bind(integrity.tested_aircraft as i64)
            .bind(integrity.latency_s)
            .bind(integrity.latency_sigma_s)
            .bind(integrity.latency_removed_s)
            .bind(integrity.withdrawn)
            .execute(&mut *tx)
            .await?;
            if !integrity.excluded.is_empty() {
                sqlx::QueryBuilder::new(
                    "INSERT INTO run_excluded_references (run_id, position, target, reason,
                        statistic, threshold, radars, pairs, indicator) ",
                )
                .push_values(integrity.excluded.iter().enumerate(), |mut b, (position, e)| {
                    b.push_bind(run_id)
                        .push_bind(position as i64)
                        .push_bind(&e.target)
                        .push_bind(e.reason.as_str())
                        .push_bind(e.statistic)
                        .push_bind(e.threshold)
                        .push_bind(e.radars as i64)
                        .push_bind(e.pairs as i64)
                        .push_bind(e.indicator.map(Indicator::as_str));
                })
                .build()
                .execute(&mut *tx)
                .await?;
            }
            if matches!(self.pool, Pool::Postgres(_)) {
                // Delivered to every listening instance when (and only if) this commits.
                sqlx::query("SELECT pg_notify($1, $2)")
                    .bind(RUNS_CHANNEL)
                    .bind(run_id.to_string())
                    .execute(&mut *tx)
                    .await?;
            }
            tx.commit().await?;
            Ok((run_id, stored, changes))
        }))?;
        let record = RunRecord {
            run_id,
            started_at,
            finished_at,
            mode,
            trigger: run.trigger,
            plots: run.plots as i64,
            reference_points: run.reference_points as i64,
            data_time: run.data_time,
            duration_ms,
            accepted,
            split: run.split,
            references: Some(run.solution.integrity.clone()),
        };
        Ok(StoredRun {
            record,
            estimates: stored,
            changes,
        })
    }
}

impl Reader {
    /// Whether a run can be stored now. SQLite: the file opened is still there and the
    /// database takes a write lock (a read-only file or a full disk does not).
    /// PostgreSQL: the server answers.
    /// Either way, not while the last write failed.
    pub async fn ping(&self) -> Result<(), StorageError> {
        FileIdentity::check(&self.file)?;
        if let Some(f) = self.health.failing() {
            return Err(StorageError::WriteFailing(f.reason));
        }
        match &self.pool {
            Pool::Sqlite(p) => discarding!(p, conn => {
                let tx = conn.begin_with("BEGIN IMMEDIATE").await?;
                tx.rollback().await?;
                Ok(())
            }),
            Pool::Postgres(p) => {
                sqlx::query("SELECT 1").execute(p).await?;
                Ok(())
            }
        }
    }

    /// Why writes fail, while the last one did.
    pub fn write_failure(&self) -> Option<WriteFailure> {
        self.health.failing()
    }

    /// The current leader's term, if any instance ever took one.
    pub async fn leader(&self) -> Result<Option<Term>, StorageError> {
        let row: Option<(i64, String)> = on_pool!(&self.pool, p => {
            sqlx::query_as("SELECT epoch, instance FROM cluster_leader WHERE id = 1")
                .fetch_optional(p)
                .await?
        });
        Ok(row.map(|(epoch, instance)| Term { epoch, instance }))
    }

    /// Every term taken, oldest first.
    pub async fn terms(&self) -> Result<Vec<Term>, StorageError> {
        let rows: Vec<(i64, String)> = on_pool!(&self.pool, p => {
            sqlx::query_as("SELECT epoch, instance FROM leader_epochs ORDER BY epoch")
                .fetch_all(p)
                .await?
        });
        Ok(rows
            .into_iter()
            .map(|(epoch, instance)| Term { epoch, instance })
            .collect())
    }

    /// The newest stored run's id.
    pub async fn latest_run_id(&self) -> Result<Option<i64>, StorageError> {
        Ok(on_pool!(&self.pool, p => {
            sqlx::query_scalar("SELECT MAX(id) FROM runs").fetch_one(p).await?
        }))
    }

    /// Detected bias changes, newest first; of one radar when given.
    pub async fn bias_changes(
        &self,
        radar: Option<&str>,
        limit: i64,
    ) -> Result<Vec<BiasChange>, StorageError> {
        let sql =
            "SELECT run_id, from_run, radar, param, from_value, to_value, from_sigma, to_sigma,
                sigmas, data_time FROM bias_changes
             WHERE $1 IS NULL OR radar = $1 ORDER BY id DESC LIMIT $2";
        on_pool!(&self.pool, p => {
            sqlx::query(sql)
                .bind(radar)
                .bind(limit)
                .fetch_all(p)
                .await?
                .iter()
                .map(change_from_row)
                .collect()
        })
    }

    /// A radar's results, newest first.
    pub async fn history(
        &self,
        radar: &str,
        limit: i64,
    ) -> Result<Vec<StoredEstimate>, StorageError> {
        self.estimates(Selection::Radar {
            radar,
            accepted: false,
            limit,
        })
        .await
    }

    /// The newest accepted estimate of a radar.
    pub async fn latest_accepted(
        &self,
        radar: &str,
    ) -> Result<Option<StoredEstimate>, StorageError> {
        let mut found = self
            .estimates(Selection::Radar {
                radar,
                accepted: true,
                limit: 1,
            })
            .await?;
        Ok(found.pop())
    }

    /// One stored run: its record and every radar's estimate in it.
    pub async fn run(&self, run_id: i64) -> Result<Option<StoredRun>, StorageError> {
        let Some(record) = self.runs_where("WHERE id = $1", run_id).await?.pop() else {
            return Ok(None);
        };
        let estimates = self.estimates(Selection::Run(run_id)).await?;
        let changes: Vec<BiasChange> = on_pool!(&self.pool, p => {
            sqlx::query(
                "SELECT run_id, from_run, radar, param, from_value, to_value, from_sigma, to_sigma,
                    sigmas, data_time FROM bias_changes WHERE run_id = $1 ORDER BY id",
            )
            .bind(run_id)
            .fetch_all(p)
            .await?
            .iter()
            .map(change_from_row)
            .collect::<Result<_, StorageError>>()?
        });
        Ok(Some(StoredRun {
            record,
            estimates,
            changes,
        }))
    }

    /// Estimates selected by `which`, with their parameters and covariance.
    async fn estimates(&self, which: Selection<'_>) -> Result<Vec<StoredEstimate>, StorageError> {
        let (filter, child_filter) = match which {
            Selection::Radar {
                accepted: false, ..
            } => ("WHERE radar = $1 ORDER BY id DESC LIMIT $2", "e.radar = $1"),
            Selection::Radar { accepted: true, .. } => (
                "WHERE radar = $1 AND status = 'accepted' ORDER BY id DESC LIMIT $2",
                "e.radar = $1",
            ),
            Selection::Run(_) => ("WHERE run_id = $1 ORDER BY id", "e.run_id = $1"),
        };
        let sql = format!("SELECT {ESTIMATE_COLUMNS} FROM estimates {filter}");
        let names_sql = format!(
            "SELECT p.estimate_id, p.name FROM estimate_parameters p JOIN estimates e ON e.id = p.estimate_id
             WHERE {child_filter} AND p.estimate_id BETWEEN $2 AND $3 ORDER BY p.estimate_id, p.position"
        );
        let cells_sql = format!(
            "SELECT c.estimate_id, c.row_index, c.col_index, c.value FROM estimate_covariance c
             JOIN estimates e ON e.id = c.estimate_id
             WHERE {child_filter} AND c.estimate_id BETWEEN $2 AND $3"
        );
        let bins_sql = format!(
            "SELECT b.estimate_id, b.bin, b.components FROM estimate_residual_bins b
             JOIN estimates e ON e.id = b.estimate_id
             WHERE {child_filter} AND b.estimate_id BETWEEN $2 AND $3"
        );
        let neighbours_sql = format!(
            "SELECT a.estimate_id, a.radar FROM estimate_anchor_neighbours a
             JOIN estimates e ON e.id = a.estimate_id
             WHERE {child_filter} AND a.estimate_id BETWEEN $2 AND $3 ORDER BY a.estimate_id, a.position"
        );
        let mut estimates = Vec::new();
        let mut bins: BTreeMap<i64, Vec<(usize, usize)>> = BTreeMap::new();
        let mut neighbours: BTreeMap<i64, Vec<String>> = BTreeMap::new();
        let mut names: BTreeMap<i64, Vec<String>> = BTreeMap::new();
        let mut cells: BTreeMap<i64, Vec<(usize, usize, f64)>> = BTreeMap::new();
        on_pool!(&self.pool, p => {
            let query = match which {
                Selection::Radar { radar, limit, .. } => sqlx::query(&sql).bind(radar).bind(limit),
                Selection::Run(run_id) => sqlx::query(&sql).bind(run_id),
            };
            for r in query.fetch_all(p).await? {
                estimates.push((r.int(0)?, estimate_from_row(&r)?));
            }
            let (Some(lo), Some(hi)) = (
                estimates.iter().map(|e| e.0).min(),
                estimates.iter().map(|e| e.0).max(),
            ) else {
                return Ok(Vec::new());
            };
            for r in bind_selection!(sqlx::query(&names_sql), which).bind(lo).bind(hi).fetch_all(p).await? {
                names.entry(r.int(0)?).or_default().push(r.text(1)?);
            }
            for r in bind_selection!(sqlx::query(&cells_sql), which).bind(lo).bind(hi).fetch_all(p).await? {
                cells
                    .entry(r.int(0)?)
                    .or_default()
                    .push((r.int(1)? as usize, r.int(2)? as usize, r.real(3)?));
            }
            for r in bind_selection!(sqlx::query(&neighbours_sql), which).bind(lo).bind(hi).fetch_all(p).await? {
                neighbours.entry(r.int(0)?).or_default().push(r.text(1)?);
            }
            for r in bind_selection!(sqlx::query(&bins_sql), which).bind(lo).bind(hi).fetch_all(p).await? {
                bins.entry(r.int(0)?)
                    .or_default()
                    .push((r.int(1)? as usize, r.int(2)? as usize));
            }
        });
        for (id, e) in &mut estimates {
            if let Some(w) = &mut e.residuals {
                for (bin, n) in bins.remove(id).unwrap_or_default() {
                    let Some(slot) = w.histogram.get_mut(bin) else {
                        return Err(StorageError::Corrupt(format!(
                            "residual bin {bin} of estimate {id}"
                        )));
                    };
                    *slot = n;
                }
            }
            e.parameters = names.remove(id).unwrap_or_default();
            e.anchor_neighbours = neighbours.remove(id).unwrap_or_default();
            e.params = e.params.only(&e.parameters);
            e.sigma = e.sigma.only(&e.parameters);
            // An estimate that estimated nothing has no covariance cells.
            let Some(cells) = cells.remove(id) else {
                continue;
            };
            let n = e.parameters.len();
            let mut covariance = vec![vec![0.0; n]; n];
            for (row, col, value) in cells {
                if row >= n || col >= n {
                    return Err(StorageError::Corrupt(format!(
                        "covariance cell ({row}, {col}) of estimate {id} with {n} parameters"
                    )));
                }
                covariance[row][col] = value;
            }
            e.correlation = correlation(&covariance);
            e.covariance = covariance;
        }
        Ok(estimates.into_iter().map(|(_, e)| e).collect())
    }

    /// Runs, newest first.
    pub async fn runs(&self, limit: i64) -> Result<Vec<RunRecord>, StorageError> {
        self.runs_where("ORDER BY id DESC LIMIT $1", limit).await
    }

    async fn runs_where(&self, filter: &str, value: i64) -> Result<Vec<RunRecord>, StorageError> {
        let sql = format!("SELECT {RUN_COLUMNS} FROM runs {filter}");
        let mut runs: Vec<RunRecord> = on_pool!(&self.pool, p => {
            sqlx::query(&sql)
                .bind(value)
                .fetch_all(p)
                .await?
                .iter()
                .map(run_from_row)
                .collect::<Result<_, StorageError>>()?
        });
        let mut integrity = self.reference_integrity(&runs).await?;
        for run in &mut runs {
            run.references = integrity.remove(&run.run_id);
        }
        Ok(runs)
    }

    /// The reference screening of `runs` that recorded one, by run id.
    async fn reference_integrity(
        &self,
        runs: &[RunRecord],
    ) -> Result<BTreeMap<i64, ReferenceIntegrity>, StorageError> {
        let mut by_run = BTreeMap::new();
        let (Some(lo), Some(hi)) = (
            runs.iter().map(|r| r.run_id).min(),
            runs.iter().map(|r| r.run_id).max(),
        ) else {
            return Ok(by_run);
        };
        type Row = (i64, i64, Option<f64>, Option<f64>, f64, bool);
        let (rows, excluded): (Vec<Row>, Vec<ExcludedRow>) = on_pool!(&self.pool, p => {
            let rows = sqlx::query_as(
                "SELECT run_id, tested_aircraft, latency_s, latency_sigma_s, latency_removed_s,
                    withdrawn FROM run_reference_integrity WHERE run_id BETWEEN $1 AND $2",
            )
            .bind(lo)
            .bind(hi)
            .fetch_all(p)
            .await?;
            let excluded = sqlx::query_as(
                "SELECT run_id, target, reason, statistic, threshold, radars, pairs, indicator
                 FROM run_excluded_references WHERE run_id BETWEEN $1 AND $2
                 ORDER BY run_id, position",
            )
            .bind(lo)
            .bind(hi)
            .fetch_all(p)
            .await?;
            (rows, excluded)
        });
        for (run_id, tested, latency_s, latency_sigma_s, latency_removed_s, withdrawn) in rows {
            let integrity = ReferenceIntegrity {
                tested_aircraft: tested as usize,
                latency_s,
                latency_sigma_s,
                latency_removed_s,
                excluded: Vec::new(),
                withdrawn,
            };
            by_run.insert(run_id, integrity);
        }
        for e in excluded {
            let Some(integrity) = by_run.get_mut(&e.run_id) else {
                return Err(StorageError::Corrupt(format!(
                    "excluded reference {:?} of run {} without its screening",
                    e.target, e.run_id
                )));
            };
            integrity.excluded.push(ExcludedReference {
                reason: e.reason.parse().map_err(StorageError::Corrupt)?,
                indicator: e
                    .indicator
                    .map(|i| i.parse())
                    .transpose()
                    .map_err(StorageError::Corrupt)?,
                target: e.target,
                statistic: e.statistic,
                threshold: e.threshold,
                radars: e.radars as usize,
                pairs: e.pairs as usize,
            });
        }
        Ok(by_run)
    }
}

/// A row of `run_excluded_references`.
#[derive(sqlx::FromRow)]
struct ExcludedRow {
    run_id: i64,
    target: String,
    reason: String,
    statistic: f64,
    threshold: f64,
    radars: i64,
    pairs: i64,
    indicator: Option<String>,
}

/// A run row, in [`RUN_COLUMNS`] order.
fn run_from_row(r: &impl Cells) -> Result<RunRecord, StorageError> {
    Ok(RunRecord {
        run_id: r.int(0)?,
        started_at: r.text(1)?,
        finished_at: r.text(2)?,
        mode: r.text(3)?.parse().map_err(StorageError::Corrupt)?,
        trigger: Trigger::parse(&r.text(4)?)?,
        plots: r.int(5)?,
        reference_points: r.int(6)?,
        data_time: r.opt_real(7)?,
        duration_ms: r.real(8)?,
        accepted: r.int(9)?,
        references: None,
        split: match r.opt_int(10)? {
            Some(pairs) => Some(SplitFigures {
                pairs,
                raw_median_m: r.opt_real(11)?,
                raw_p95_m: r.opt_real(12)?,
                corrected_median_m: r.opt_real(13)?,
                corrected_p95_m: r.opt_real(14)?,
            }),
            None => None,
        },
    })
}

/// A bias-change row.
fn change_from_row(r: &impl Cells) -> Result<BiasChange, StorageError> {
    let name = r.text(3)?;
    let param = Param::ALL
        .into_iter()
        .find(|p| p.name() == name)
        .ok_or_else(|| StorageError::Corrupt(format!("unknown parameter {name:?}")))?;
    Ok(BiasChange {
        run_id: r.int(0)?,
        from_run: r.int(1)?,
        radar: r.text(2)?,
        param: param.name(),
        from: r.real(4)?,
        to: r.real(5)?,
        from_sigma: r.real(6)?,
        to_sigma: r.real(7)?,
        sigmas: r.real(8)?,
        data_time: r.opt_real(9)?,
    })
}

/// An estimate row (parameters and covariance are filled in afterwards).
fn estimate_from_row(r: &impl Cells) -> Result<StoredEstimate, StorageError> {
    let named = |from: usize| -> Result<ParamValues, sqlx::Error> {
        Ok(ParamValues {
            range_offset_m: Some(r.real(from)?),
            azimuth_offset_deg: Some(r.real(from + 1)?),
            site_east_m: Some(r.real(from + 2)?),
            site_north_m: Some(r.real(from + 3)?),
            range_gain: Some(r.real(from + 4)?),
            time_offset_s: Some(r.real(from + 5)?),
        })
    };
    let noise = |from: usize| -> Result<Option<NoiseFigures>, sqlx::Error> {
        Ok(match (r.opt_real(from)?, r.opt_real(from + 1)?) {
            (Some(range_sigma_m), Some(azimuth_sigma_deg)) => Some(NoiseFigures {
                range_sigma_m,
                azimuth_sigma_deg,
            }),
            _ => None,
        })
    };
    let datum = r
        .opt_text(23)?
        .map(|d| d.parse().map_err(StorageError::Corrupt))
        .transpose()?;
    Ok(StoredEstimate {
        run_id: r.int(1)?,
        estimated_at: r.text(2)?,
        radar: r.text(3)?,
        reference: r.opt_text(4)?,
        status: r.text(5)?.parse().map_err(StorageError::Corrupt)?,
        params: named(6)?,
        sigma: named(12)?,
        parameters: Vec::new(),
        correlation: Vec::new(),
        covariance: Vec::new(),
        pairs: r.int(18)?,
        rejected_pairs: r.int(19)?,
        residual_rms_m: r.opt_real(20)?,
        chi2_per_dof: r.opt_real(21)?,
        condition: r.opt_real(22)?,
        datum,
        relative_to: r.opt_text(24)?,
        held_from_run: r.opt_int(25)?,
        noise: noise(26)?,
        noise_sigma: noise(28)?,
        association: match (r.opt_int(30)?, r.opt_int(31)?, r.opt_int(32)?) {
            (Some(identity), Some(gated), Some(ambiguous)) => Some(AssociationFigures {
                identity_pairs: identity as usize,
                gated_pairs: gated as usize,
                ambiguous_rejected: ambiguous as usize,
                misassociation_rate: r.opt_real(33)?,
            }),
            _ => None,
        },
        residuals: match (r.opt_int(34)?, r.opt_int(35)?, r.opt_int(38)?) {
            (Some(pairs), Some(beyond_gate), Some(outside)) => Some(ResidualSummary {
                pairs: pairs as usize,
                beyond_gate: beyond_gate as usize,
                mean: r.real(36)?,
                sd: r.real(37)?,
                histogram: vec![0; RESIDUAL_HISTOGRAM_BINS],
                outside: outside as usize,
            }),
            _ => None,
        },
        anchor: r.opt_text(39)?,
        anchors: r.int(40)?,
        // From its child table.
        anchor_neighbours: Vec::new(),
        chain_links: r.opt_int(41)?,
        integrity: {
            let excluded = r
                .opt_text(45)?
                .map(|x| x.parse().map_err(StorageError::Corrupt))
                .transpose()?;
            let protection = match r.opt_text(48)? {
                Some(state) => Some(ProtectionLevel {
                    state: state.parse().map_err(StorageError::Corrupt)?,
                    level_m: r.opt_real(49)?,
                    sigma_m: r.opt_real(50)?.unwrap_or(f64::NAN),
                    range_m: r.opt_real(51)?.unwrap_or(f64::NAN),
                    hypotheses: r.opt_int(52)?.unwrap_or(0) as usize,
                    source: r.opt_text(53)?,
                    separation_chi2: r.opt_real(54)?,
                    separation_limit: r.opt_real(55)?,
                }),
                None => None,
            };
            let t = RadarIntegrity {
                clock_drift_s_per_h: r.opt_real(42)?,
                clock_drift_sigma_s_per_h: r.opt_real(43)?,
                gated_share: r.opt_real(44)?,
                tested_targets: r.opt_int(46)?.map(|n| n as usize),
                disputed_targets: r.opt_int(47)?.map(|n| n as usize),
                excluded,
                protection,
            };
            (t != RadarIntegrity::default()).then_some(t)
        },
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    /// An estimate written and read back is the same, typed, with its covariance.
    #[tokio::test]
    async fn estimates_round_trip_as_typed_rows() {
        let dir = tempfile::tempdir().unwrap();
        let store = Store::open(
            &format!("sqlite://{}", dir.path().join("t.db").display()),
            "test",
        )
        .await
        .unwrap();
        let term = store.begin_term("test").await.unwrap();
        let mut e = RadarEstimate {
            radar: "B".into(),
            reference: Some("A".into()),
            status: Status::Accepted,
            params: ParamValues {
                range_offset_m: Some(120.5),
                azimuth_offset_deg: Some(-0.25),
                ..ParamValues::default()
            },
            sigma: ParamValues {
                range_offset_m: Some(3.0),
                azimuth_offset_deg: Some(0.01),
                ..ParamValues::default()
            },
            datum: Some(Datum::Absolute),
            relative_to: None,
            held_from_run: None,
            noise: Some(NoiseFigures {
                range_sigma_m: 48.5,
                azimuth_sigma_deg: 0.081,
            }),
            noise_sigma: Some(NoiseFigures {
                range_sigma_m: 1.1,
                azimuth_sigma_deg: 0.002,
            }),
            association: Some(AssociationFigures {
                identity_pairs: 600,
                gated_pairs: 400,
                ambiguous_rejected: 2,
                misassociation_rate: Some(0.001),
            }),
            anchor: Some("A".into()),
            anchors: 3,
            anchor_neighbours: vec!["D".into(), "E".into()],
            chain_links: Some(2),
            integrity: Some(RadarIntegrity {
                clock_drift_s_per_h: Some(0.12),
                clock_drift_sigma_s_per_h: Some(0.05),
                gated_share: Some(0.003),
                tested_targets: Some(12),
                disputed_targets: Some(0),
                excluded: None,
                protection: Some(ProtectionLevel {
                    state: crate::registration::integrity::ProtectionState::Protected,
                    level_m: Some(41.5),
                    sigma_m: 6.25,
                    range_m: 180e3,
                    hypotheses: 14,
                    source: Some("aircraft 4ca123".into()),
                    separation_chi2: Some(7.5),
                    separation_limit: Some(24.1),
                }),
            }),
            parameters: vec![Param::RangeOffset.name(), Param::AzimuthOffset.name()],
            correlation: Vec::new(),
            covariance: vec![vec![9.0, 0.015], vec![0.015, 1e-4]],
            pairs: 1000,
            rejected_pairs: 3,
            residual_rms_m: Some(50.0),
            chi2_per_dof: Some(1.02),
            condition: Some(12.0),
            bias: BiasVector::zeros(),
            bias_covariance: Default::default(),
        };
        e.correlation = correlation(&e.covariance);
        let insufficient = RadarEstimate {
            radar: "B".into(),
            status: Status::InsufficientData,
            covariance: Vec::new(),
            correlation: Vec::new(),
            ..e.clone()
        };
        for est in [e, insufficient] {
            let solution = NetworkSolution {
                mode: Mode::Sequential,
                estimates: vec![est],
                warnings: Vec::new(),
                integrity: Default::default(),
            };
            let now = SystemTime::now();
            let StoredRun {
                record,
                estimates: stored,
                ..
            } = store
                .insert_run(
                    &term,
                    RunInput {
                        started: now,
                        finished: now,
                        trigger: Trigger::Manual,
                        plots: 10,
                        reference_points: 0,
                        data_time: Some(1.0),
                        split: Some(SplitFigures {
                            pairs: 12,
                            raw_median_m: Some(800.5),
                            raw_p95_m: Some(1200.0),
                            corrected_median_m: Some(55.25),
                            corrected_p95_m: None,
                        }),
                        solution: &solution,
                        residuals: &[Some(ResidualSummary {
                            pairs: 3,
                            beyond_gate: 1,
                            mean: 0.125,
                            sd: 0.875,
                            histogram: (0..RESIDUAL_HISTOGRAM_BINS).collect(),
                            outside: 2,
                        })],
                        changes: &mut |_| Vec::new(),
                    },
                )
                .await
                .unwrap();
            let read = store.reader().history("B", 1).await.unwrap();
            assert_eq!(read, stored, "{record:?}");
        }
        let accepted = store.reader().latest_accepted("B").await.unwrap().unwrap();
        assert_eq!(accepted.status, Status::Accepted);
        assert!((accepted.correlation[0][1] - 0.5).abs() < 1e-12);
        let runs = store.reader().runs(10).await.unwrap();
        assert_eq!(runs.len(), 2);
        assert_eq!(runs[0].trigger, Trigger::Manual);
        assert_eq!(runs[0].split.unwrap().corrected_median_m, Some(55.25));
    }

    /// A second instance taking the next epoch on the same database fences the first:
    /// its run is refused whole, nothing of it stored; the terms are kept in order.
    #[tokio::test]
    async fn a_later_term_fences_the_earlier_one() {
        let dir = tempfile::tempdir().unwrap();
        let url = format!("sqlite://{}", dir.path().join("t.db").display());
        let first = Store::open(&url, "a").await.unwrap();
        let old = first.begin_term("a").await.unwrap();
        let second = Store::open(&url, "b").await.unwrap();
        let new = second.begin_term("b").await.unwrap();
        assert_eq!((old.epoch, new.epoch), (1, 2));
        let solution = NetworkSolution {
            mode: Mode::Sequential,
            estimates: Vec::new(),
            warnings: Vec::new(),
            integrity: Default::default(),
        };
        let mut none = |_: i64| Vec::new();
        macro_rules! input {
            () => {
                RunInput {
                    started: SystemTime::now(),
                    finished: SystemTime::now(),
                    trigger: Trigger::Periodic,
                    plots: 0,
                    reference_points: 0,
                    data_time: None,
                    split: None,
                    solution: &solution,
                    residuals: &[],
                    changes: &mut none,
                }
            };
        }
        let refused = first.insert_run(&old, input!()).await;
        assert!(
            matches!(
                refused,
                Err(StorageError::Fenced { epoch: 1, current: Some(2), ref holder }) if holder.as_deref() == Some("b")
            ),
            "{:?}",
            refused.map(|r| r.record)
        );
        assert!(first.reader().runs(10).await.unwrap().is_empty());
        second.insert_run(&new, input!()).await.unwrap();
        let reader = first.reader();
        assert_eq!(reader.runs(10).await.unwrap().len(), 1);
        assert_eq!(reader.leader().await.unwrap(), Some(new.clone()));
        assert_eq!(reader.terms().await.unwrap(), vec![old, new]);
    }

    /// What older versions stored is relabelled by migration 0003: the fake "accepted
    /// 0 ± 0" master becomes uncalibrated without values (and leaves the run's accepted
    /// count), an unsolved estimate loses its values, a solved one gets its datum.
    #[tokio::test]
    async fn migration_0003_relabels_what_older_versions_stored() {
        let dir = tempfile::tempdir().unwrap();
        let old = dir.path().join("migrations");
        std::fs::create_dir(&old).unwrap();
        for f in ["0001_init.sql", "0002_typed_estimates.sql"] {
            std::fs::copy(format!("migrations/sqlite/{f}"), old.join(f)).unwrap();
        }
        let url = format!("sqlite://{}", dir.path().join("old.db").display());
        let options = SqliteConnectOptions::from_str(&url)
            .unwrap()
            .create_if_missing(true);
        let pool = SqlitePool::connect_with(options).await.unwrap();
        sqlx::migrate::Migrator::new(old.as_path())
            .await
            .unwrap()
            .run(&pool)
            .await
            .unwrap();
        sqlx::query(
            "INSERT INTO runs (started_at, finished_at, mode, trigger_kind, plots, reference_points, duration_ms, accepted)
             VALUES ('t', 't', 'sequential', 'manual', 100, 0, 1.0, 2)",
        )
        .execute(&pool)
        .await
        .unwrap();
        for (radar, reference, status, pairs) in [
            ("A", None, "accepted", 0),
            ("B", Some("A"), "accepted", 500),
            ("C", Some("A"), "insufficient_data", 3),
        ] {
            let id: i64 = sqlx::query(
                "INSERT INTO estimates (run_id, radar, reference_radar, status, pairs, rejected_pairs, estimated_at, range_offset_m)
                 VALUES (1, ?, ?, ?, ?, 0, 't', 12.5) RETURNING id",
            )
            .bind(radar)
            .bind(reference)
            .bind(status)
            .bind(pairs)
            .fetch_one(&pool)
            .await
            .unwrap()
            .get(0);
            sqlx::query("INSERT INTO estimate_parameters VALUES (?, 0, 'range_offset_m')")
                .bind(id)
                .execute(&pool)
                .await
                .unwrap();
        }
        pool.close().await;

        let store = Store::open(&url, "test").await.unwrap();
        let reader = store.reader();
        let a = reader.history("A", 1).await.unwrap().remove(0);
        assert_eq!(a.status, Status::Uncalibrated);
        assert_eq!((a.datum, a.params), (None, ParamValues::default()));
        assert!(a.parameters.is_empty());
        let b = reader.history("B", 1).await.unwrap().remove(0);
        assert_eq!(b.status, Status::Accepted);
        assert_eq!(b.datum, Some(Datum::Relative));
        assert_eq!(b.relative_to.as_deref(), Some("A"));
        assert_eq!(b.params.range_offset_m, Some(12.5));
        let c = reader.history("C", 1).await.unwrap().remove(0);
        assert_eq!((c.datum, c.params.range_offset_m), (None, None));
        assert_eq!(reader.runs(1).await.unwrap()[0].accepted, 1);
        assert!(store.reader().latest_accepted("A").await.unwrap().is_none());
    }
}
