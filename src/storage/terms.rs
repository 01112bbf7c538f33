//! Leaders' terms: the epoch an instance takes before it stores runs (the embedded
//! database's single instance here; PostgreSQL's with the lease, [`super::lease`]), and
//! the record of every term taken.

use std::time::SystemTime;

use sqlx::Connection;

use super::{Backend, Pool, Reader, StorageError, Store, rfc3339};

/// A leader's term: the epoch it took and its instance name. Every run is stored under
/// one, checked in the run's own transaction.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Term {
    pub(crate) epoch: i64,
    pub(crate) instance: String,
}

/// A new term: the epoch after the current one, taken by `$1`.
const TAKE_EPOCH: &str = "INSERT INTO cluster_leader (id, epoch, instance) VALUES (1, 1, $1)
    ON CONFLICT (id) DO UPDATE SET epoch = cluster_leader.epoch + 1, instance = excluded.instance
    RETURNING epoch";
pub(super) const RECORD_EPOCH: &str =
    "INSERT INTO leader_epochs (epoch, instance, taken_at) VALUES ($1, $2, $3)";

impl Store {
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
}

impl Reader {
    /// The current leader's term, if any instance ever took one.
    pub(crate) async fn leader(&self) -> Result<Option<Term>, StorageError> {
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
}
