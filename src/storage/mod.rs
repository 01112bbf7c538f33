//! Storage: the SQLite database of registration runs and per-radar estimates (sqlx,
//! WAL journal, migrations embedded from `migrations/`), as typed rows: a status is a
//! [`Status`], every parameter and sigma a number, the covariance rows of its own. A run
//! and all its results are written in one transaction, so a crash leaves either the whole
//! run or none of it. [`Store`] writes (the registration runner owns it); [`Reader`] is
//! the read-only handle the API gets.

use std::collections::BTreeMap;
use std::str::FromStr;
use std::time::SystemTime;

use serde::Serialize;
use sqlx::Row;
use sqlx::sqlite::{
    SqliteConnectOptions, SqliteJournalMode, SqlitePool, SqlitePoolOptions, SqliteRow,
    SqliteSynchronous,
};

use crate::config::Mode;
use crate::domain::NoiseFigures;
use crate::domain::params::{BiasCovariance, BiasVector, Datum, Param, ParamValues, correlation};
use crate::registration::changes::BiasChange;
use crate::registration::{
    AssociationFigures, HeldCalibration, NetworkSolution, REFERENCE, RadarEstimate, Status,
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

    fn from_engine(e: &RadarEstimate, run_id: i64, estimated_at: &str) -> StoredEstimate {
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
    pub solution: &'a NetworkSolution,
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
    gated_pairs, ambiguous_rejected, misassociation_rate";

/// The writing handle: registration runs go in here.
#[derive(Clone)]
pub struct Store {
    pool: SqlitePool,
    file: Option<FileIdentity>,
}

/// The read-only handle.
#[derive(Clone)]
pub struct Reader {
    pool: SqlitePool,
    file: Option<FileIdentity>,
}

impl Store {
    /// Opens (creating when missing) and migrates the database.
    pub async fn open(url: &str) -> Result<Store, StorageError> {
        let options = SqliteConnectOptions::from_str(url)?;
        let filename = options.get_filename().to_path_buf();
        let options = options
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
        // An in-memory database has no file to lose.
        let file = FileIdentity::of(&filename);
        Ok(Store { pool, file })
    }

    pub fn reader(&self) -> Reader {
        Reader {
            pool: self.pool.clone(),
            file: self.file.clone(),
        }
    }

    pub async fn close(&self) {
        self.pool.close().await;
    }

    /// Stores a run and all its results atomically.
    pub async fn insert_run(&self, run: RunInput<'_>) -> Result<StoredRun, StorageError> {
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
        let mut tx = self.pool.begin().await?;
        let run_id: i64 = sqlx::query(
            "INSERT INTO runs (started_at, finished_at, mode, trigger_kind, plots, reference_points, data_time, duration_ms, accepted)
             VALUES (?, ?, ?, ?, ?, ?, ?, ?, ?) RETURNING id",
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
        .fetch_one(&mut *tx)
        .await?
        .get(0);
        let mut stored = Vec::with_capacity(run.solution.estimates.len());
        for e in &run.solution.estimates {
            let s = StoredEstimate::from_engine(e, run_id, &finished_at);
            let mut insert = sqlx::query(
                "INSERT INTO estimates (run_id, radar, reference_radar, status, pairs, rejected_pairs,
                    residual_rms_m, chi2_per_dof, condition_number, estimated_at,
                    range_offset_m, azimuth_offset_deg, site_east_m, site_north_m, range_gain, time_offset_s,
                    range_offset_sigma_m, azimuth_offset_sigma_deg, site_east_sigma_m, site_north_sigma_m,
                    range_gain_sigma, time_offset_sigma_s, datum, relative_to, held_from_run,
                    noise_range_sigma_m, noise_azimuth_sigma_deg, noise_range_sigma_se_m,
                    noise_azimuth_sigma_se_deg, identity_pairs, gated_pairs, ambiguous_rejected,
                    misassociation_rate)
                 VALUES (?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?,
                    ?, ?, ?, ?, ?, ?, ?, ?) RETURNING id",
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
            let estimate_id: i64 = insert.fetch_one(&mut *tx).await?.get(0);
            // One statement for each child table: a run stays one short transaction.
            if !s.parameters.is_empty() {
                sqlx::QueryBuilder::<sqlx::Sqlite>::new(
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
                sqlx::QueryBuilder::<sqlx::Sqlite>::new(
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
            stored.push(s);
        }
        let changes = (run.changes)(run_id);
        if !changes.is_empty() {
            sqlx::QueryBuilder::<sqlx::Sqlite>::new(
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
        tx.commit().await?;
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
        };
        Ok(StoredRun {
            record,
            estimates: stored,
            changes,
        })
    }

    /// The newest accepted estimate of a radar.
    pub async fn latest_accepted(
        &self,
        radar: &str,
    ) -> Result<Option<StoredEstimate>, StorageError> {
        let mut found = self
            .reader()
            .estimates(
                "WHERE radar = ? AND status = 'accepted' ORDER BY id DESC LIMIT 1",
                radar,
                1,
            )
            .await?;
        Ok(found.pop())
    }
}

impl Reader {
    /// Whether a run can be stored now: the file opened is still there and the database
    /// takes a write lock (a read-only file or a full disk does not).
    pub async fn ping(&self) -> Result<(), StorageError> {
        FileIdentity::check(&self.file)?;
        let mut conn = self.pool.acquire().await?;
        sqlx::query("BEGIN IMMEDIATE").execute(&mut *conn).await?;
        sqlx::query("ROLLBACK").execute(&mut *conn).await?;
        Ok(())
    }

    /// Detected bias changes, newest first; of one radar when given.
    pub async fn bias_changes(
        &self,
        radar: Option<&str>,
        limit: i64,
    ) -> Result<Vec<BiasChange>, StorageError> {
        let rows = sqlx::query(
            "SELECT run_id, from_run, radar, param, from_value, to_value, from_sigma, to_sigma,
                sigmas, data_time FROM bias_changes
             WHERE ?1 IS NULL OR radar = ?1 ORDER BY id DESC LIMIT ?2",
        )
        .bind(radar)
        .bind(limit)
        .fetch_all(&self.pool)
        .await?;
        rows.iter()
            .map(|r| {
                let name: String = r.get(3);
                let param = Param::ALL
                    .into_iter()
                    .find(|p| p.name() == name)
                    .ok_or_else(|| StorageError::Corrupt(format!("unknown parameter {name:?}")))?;
                Ok(BiasChange {
                    run_id: r.get(0),
                    from_run: r.get(1),
                    radar: r.get(2),
                    param: param.name(),
                    from: r.get(4),
                    to: r.get(5),
                    from_sigma: r.get(6),
                    to_sigma: r.get(7),
                    sigmas: r.get(8),
                    data_time: r.get(9),
                })
            })
            .collect()
    }

    /// A radar's results, newest first.
    pub async fn history(
        &self,
        radar: &str,
        limit: i64,
    ) -> Result<Vec<StoredEstimate>, StorageError> {
        self.estimates("WHERE radar = ? ORDER BY id DESC LIMIT ?", radar, limit)
            .await
    }

    /// Estimates of one radar selected by `filter` (binding the radar, then the limit),
    /// with their parameters and covariance.
    async fn estimates(
        &self,
        filter: &str,
        radar: &str,
        limit: i64,
    ) -> Result<Vec<StoredEstimate>, StorageError> {
        let rows = sqlx::query(&format!(
            "SELECT {ESTIMATE_COLUMNS} FROM estimates {filter}"
        ))
        .bind(radar)
        .bind(limit)
        .fetch_all(&self.pool)
        .await?;
        let mut estimates = rows
            .iter()
            .map(|r| Ok((r.get::<i64, _>(0), estimate_from_row(r)?)))
            .collect::<Result<Vec<_>, StorageError>>()?;
        let (Some(lo), Some(hi)) = (
            estimates.iter().map(|e| e.0).min(),
            estimates.iter().map(|e| e.0).max(),
        ) else {
            return Ok(Vec::new());
        };
        let mut names: BTreeMap<i64, Vec<String>> = BTreeMap::new();
        for r in sqlx::query(
            "SELECT p.estimate_id, p.name FROM estimate_parameters p JOIN estimates e ON e.id = p.estimate_id
             WHERE e.radar = ? AND p.estimate_id BETWEEN ? AND ? ORDER BY p.estimate_id, p.position",
        )
        .bind(radar)
        .bind(lo)
        .bind(hi)
        .fetch_all(&self.pool)
        .await?
        {
            names.entry(r.get(0)).or_default().push(r.get(1));
        }
        let mut cells: BTreeMap<i64, Vec<(usize, usize, f64)>> = BTreeMap::new();
        for r in sqlx::query(
            "SELECT c.estimate_id, c.row_index, c.col_index, c.value FROM estimate_covariance c
             JOIN estimates e ON e.id = c.estimate_id
             WHERE e.radar = ? AND c.estimate_id BETWEEN ? AND ?",
        )
        .bind(radar)
        .bind(lo)
        .bind(hi)
        .fetch_all(&self.pool)
        .await?
        {
            let (row, col): (i64, i64) = (r.get(1), r.get(2));
            cells
                .entry(r.get(0))
                .or_default()
                .push((row as usize, col as usize, r.get(3)));
        }
        for (id, e) in &mut estimates {
            e.parameters = names.remove(id).unwrap_or_default();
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
        let rows = sqlx::query(
            "SELECT id, started_at, finished_at, mode, trigger_kind, plots, reference_points, data_time, duration_ms, accepted
             FROM runs ORDER BY id DESC LIMIT ?",
        )
        .bind(limit)
        .fetch_all(&self.pool)
        .await?;
        rows.into_iter()
            .map(|r| {
                Ok(RunRecord {
                    run_id: r.get(0),
                    started_at: r.get(1),
                    finished_at: r.get(2),
                    mode: r
                        .get::<String, _>(3)
                        .parse()
                        .map_err(StorageError::Corrupt)?,
                    trigger: Trigger::parse(&r.get::<String, _>(4))?,
                    plots: r.get(5),
                    reference_points: r.get(6),
                    data_time: r.get(7),
                    duration_ms: r.get(8),
                    accepted: r.get(9),
                })
            })
            .collect()
    }
}

/// An estimate row (parameters and covariance are filled in afterwards).
fn estimate_from_row(r: &SqliteRow) -> Result<StoredEstimate, StorageError> {
    let named = |from: usize| ParamValues {
        range_offset_m: r.get(from),
        azimuth_offset_deg: r.get(from + 1),
        site_east_m: r.get(from + 2),
        site_north_m: r.get(from + 3),
        range_gain: r.get(from + 4),
        time_offset_s: r.get(from + 5),
    };
    let noise = |from: usize| {
        Some(NoiseFigures {
            range_sigma_m: r.get::<Option<f64>, _>(from)?,
            azimuth_sigma_deg: r.get::<Option<f64>, _>(from + 1)?,
        })
    };
    let status: String = r.get(5);
    let datum = r
        .get::<Option<String>, _>(23)
        .map(|d| d.parse().map_err(StorageError::Corrupt))
        .transpose()?;
    Ok(StoredEstimate {
        run_id: r.get(1),
        estimated_at: r.get(2),
        radar: r.get(3),
        reference: r.get(4),
        status: status.parse().map_err(StorageError::Corrupt)?,
        params: named(6),
        sigma: named(12),
        parameters: Vec::new(),
        correlation: Vec::new(),
        covariance: Vec::new(),
        pairs: r.get(18),
        rejected_pairs: r.get(19),
        residual_rms_m: r.get(20),
        chi2_per_dof: r.get(21),
        condition: r.get(22),
        datum,
        relative_to: r.get(24),
        held_from_run: r.get(25),
        noise: noise(26),
        noise_sigma: noise(28),
        association: match (
            r.get::<Option<i64>, _>(30),
            r.get::<Option<i64>, _>(31),
            r.get::<Option<i64>, _>(32),
        ) {
            (Some(identity), Some(gated), Some(ambiguous)) => Some(AssociationFigures {
                identity_pairs: identity as usize,
                gated_pairs: gated as usize,
                ambiguous_rejected: ambiguous as usize,
                misassociation_rate: r.get(33),
            }),
            _ => None,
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
        let store = Store::open(&format!("sqlite://{}", dir.path().join("t.db").display()))
            .await
            .unwrap();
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
            };
            let now = SystemTime::now();
            let StoredRun {
                record,
                estimates: stored,
                ..
            } = store
                .insert_run(RunInput {
                    started: now,
                    finished: now,
                    trigger: Trigger::Manual,
                    plots: 10,
                    reference_points: 0,
                    data_time: Some(1.0),
                    solution: &solution,
                    changes: &mut |_| Vec::new(),
                })
                .await
                .unwrap();
            let read = store.reader().history("B", 1).await.unwrap();
            assert_eq!(read, stored, "{record:?}");
        }
        let accepted = store.latest_accepted("B").await.unwrap().unwrap();
        assert_eq!(accepted.status, Status::Accepted);
        assert!((accepted.correlation[0][1] - 0.5).abs() < 1e-12);
        let runs = store.reader().runs(10).await.unwrap();
        assert_eq!(runs.len(), 2);
        assert_eq!(runs[0].trigger, Trigger::Manual);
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
            std::fs::copy(format!("migrations/{f}"), old.join(f)).unwrap();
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

        let store = Store::open(&url).await.unwrap();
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
        assert!(store.latest_accepted("A").await.unwrap().is_none());
    }
}
