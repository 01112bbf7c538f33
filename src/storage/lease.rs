//! PostgreSQL leadership: a session advisory lock held on a connection of its own (the
//! lease), and the notifications of stored runs. The lock is PostgreSQL's: it is released
//! the moment the session ends (process killed, connection terminated), and no two
//! sessions hold it at once.

use std::time::Duration;

use sqlx::postgres::{PgConnectOptions, PgListener, PgPool};
use sqlx::{Connection, PgConnection};

use super::{RECORD_EPOCH, RUNS_CHANNEL, StorageError, TAKE_EPOCH, Term, rfc3339};

/// The advisory lock's key: "gridlock" in ASCII. One cluster per database.
const LOCK_KEY: i64 = 0x6772_6964_6c6f_636b;

/// A held lease: the session that holds the lock. Dropping it ends the session, and with
/// it the lock.
pub struct Lease {
    conn: PgConnection,
}

impl Lease {
    /// Opens a session and tries the lock once; `None` while another session holds it.
    pub(super) async fn try_take(
        options: &PgConnectOptions,
        instance: &str,
    ) -> Result<Option<Lease>, StorageError> {
        let options = options
            .clone()
            .application_name(&format!("gridlock/{instance}/lease"))
            // The server notices a vanished host (not only a closed socket) within
            // about 11 s and ends the session, releasing the lock.
            .options([
                ("tcp_keepalives_idle", "5"),
                ("tcp_keepalives_interval", "2"),
                ("tcp_keepalives_count", "3"),
            ]);
        let mut conn = PgConnection::connect_with(&options).await?;
        let held: bool = sqlx::query_scalar("SELECT pg_try_advisory_lock($1)")
            .bind(LOCK_KEY)
            .fetch_one(&mut conn)
            .await?;
        if !held {
            let _ = conn.close().await;
            return Ok(None);
        }
        Ok(Some(Lease { conn }))
    }

    /// Takes the next epoch on the lease's own session: it commits only while the lock
    /// is held.
    pub async fn begin_term(&mut self, instance: &str) -> Result<Term, StorageError> {
        let mut tx = self.conn.begin().await?;
        let epoch: i64 = sqlx::query_scalar(TAKE_EPOCH)
            .bind(instance)
            .fetch_one(&mut *tx)
            .await?;
        sqlx::query(RECORD_EPOCH)
            .bind(epoch)
            .bind(instance)
            .bind(rfc3339(std::time::SystemTime::now()))
            .execute(&mut *tx)
            .await?;
        tx.commit().await?;
        Ok(Term {
            epoch,
            instance: instance.to_string(),
        })
    }

    /// Whether the session, which holds the lock until it ends, is still there, answered within `within`.
    pub async fn alive(&mut self, within: Duration) -> bool {
        let held = tokio::time::timeout(
            within,
            sqlx::query_scalar::<_, i32>("SELECT 1").fetch_one(&mut self.conn),
        )
        .await;
        matches!(held, Ok(Ok(1)))
    }

    /// Ends the session, releasing the lock at once.
    pub async fn release(self) {
        let _ = self.conn.close().await;
    }
}

/// What the notification stream brings.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Notice {
    /// A run was stored.
    Run(i64),
    /// The listening session was lost and re-established: notices may have been missed.
    Reconnected,
}

/// The ids of runs as they are stored, from any instance.
pub struct RunNotices {
    listener: PgListener,
}

impl RunNotices {
    pub(super) async fn listen(pool: &PgPool) -> Result<RunNotices, StorageError> {
        let mut listener = PgListener::connect_with(pool).await?;
        listener.listen(RUNS_CHANNEL).await?;
        Ok(RunNotices { listener })
    }

    /// The next notice; an error when the server cannot be reached (call again later:
    /// the listener reconnects by itself).
    pub async fn next(&mut self) -> Result<Notice, StorageError> {
        loop {
            match self.listener.try_recv().await? {
                None => return Ok(Notice::Reconnected),
                Some(n) => {
                    if let Ok(id) = n.payload().parse() {
                        return Ok(Notice::Run(id));
                    }
                    tracing::warn!(payload = n.payload(), "a run notice that names no run");
                }
            }
        }
    }
}
