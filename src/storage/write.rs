//! The writing handle's runs: a run, every radar's estimate with its child rows, the bias
//! changes and the reference screening, in one transaction under the leader's epoch.

use std::time::SystemTime;

use sqlx::Connection;

use super::rows::{
    ChangeRow, CovarianceRow, EstimateRow, ExcludedReferenceRow, NeighbourRow, ParameterRow,
    ReferenceIntegrityRow, ResidualBinRow, RunRow,
};
use super::{
    FileIdentity, Pool, RUNS_CHANNEL, RunInput, StorageError, Store, StoredEstimate, StoredRun,
    Term, rfc3339,
};

/// The fencing read: the current epoch, its holder, and whether its lease holds.
/// PostgreSQL: the share lock makes a takeover wait for this transaction (and this one see
/// a takeover that committed first), and the lease must not have expired by the
/// database's clock (a leader frozen past it stores nothing). SQLite writes one at a
/// time, without a lease.
const FENCE_SQLITE: &str = "SELECT epoch, instance, 1 FROM cluster_leader WHERE id = 1";
const FENCE_POSTGRES: &str = "SELECT epoch, instance,
        COALESCE(lease_expires_at > clock_timestamp(), false)
    FROM cluster_leader WHERE id = 1 FOR SHARE";

/// Inserts each table's rows in one statement, for the tables that have rows to write.
macro_rules! insert_each {
    ($tx:expr, $($table:ident => $rows:expr),* $(,)?) => {
        $({
            let rows: Vec<$table> = $rows;
            if !rows.is_empty() {
                $table::insert(rows).build().execute(&mut *$tx).await?;
            }
        })*
    };
}

/// The current term as the fencing read found it: refused unless it is `term`'s and its
/// lease holds.
fn fenced(term: &Term, current: Option<(i64, String, bool)>) -> Result<(), StorageError> {
    match current {
        Some((epoch, _, true)) if epoch == term.epoch => Ok(()),
        other => {
            let live = other.filter(|c| c.2);
            Err(StorageError::Fenced {
                epoch: term.epoch,
                current: live.as_ref().map(|c| c.0),
                holder: live.map(|c| c.1),
            })
        }
    }
}

impl Store {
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
        let run_row = RunRow::of(&run, Some(term), &started_at, &finished_at);
        let integrity = &run.solution.integrity;
        let (run_id, stored, changes) = on_pool!(&self.pool, p => discarding!(p, conn => {
            let mut tx = conn.begin().await?;
            let fence = if matches!(self.pool, Pool::Sqlite(_)) { FENCE_SQLITE } else { FENCE_POSTGRES };
            fenced(term, sqlx::query_as(fence).fetch_optional(&mut *tx).await?)?;
            let mut insert = RunRow::insert([run_row.clone()]);
            insert.push(" RETURNING id");
            let run_id: i64 = insert.build_query_scalar().fetch_one(&mut *tx).await?;
            let mut stored = Vec::with_capacity(run.solution.estimates.len());
            for e in &run.solution.estimates {
                let s = StoredEstimate::new(run_id, finished_at.clone(), e.clone());
                let mut insert = EstimateRow::insert([EstimateRow::of(&s)]);
                insert.push(" RETURNING id");
                let estimate_id: i64 = insert.build_query_scalar().fetch_one(&mut *tx).await?;
                // One statement for each child table: a run stays one short transaction.
                let children = EstimateRow::children(&s, estimate_id);
                insert_each!(
                    tx,
                    ParameterRow => children.parameters,
                    CovarianceRow => children.covariance,
                    NeighbourRow => children.neighbours,
                    ResidualBinRow => children.bins,
                );
                stored.push(s);
            }
            let changes: Vec<_> = run.changes.iter().flat_map(|c| c.changes(run_id)).collect();
            insert_each!(
                tx,
                ChangeRow => changes.iter().map(ChangeRow::of).collect(),
                ReferenceIntegrityRow => vec![ReferenceIntegrityRow::of(run_id, integrity)],
                ExcludedReferenceRow => ExcludedReferenceRow::all(run_id, integrity),
            );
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
        let mut record = run_row.into_record(run_id)?;
        record.references = Some(integrity.clone());
        Ok(StoredRun {
            record,
            estimates: stored,
            changes,
        })
    }
    /// Writes one small row and commits it: whether the database takes writes again
    /// after a failed one (space freed, the server back). Clears the failure on success.
    pub(crate) async fn probe_write(&self) -> Result<(), StorageError> {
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
}
