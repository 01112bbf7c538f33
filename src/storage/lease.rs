//! PostgreSQL leadership: a lease with a time to live, kept in the `cluster_leader` row
//! and judged by the database's clock, not the holder's; and the notifications of stored
//! runs.
//!
//! A lease is taken only when the row's `lease_expires_at` has passed (or there is none),
//! in the same statement that takes the next epoch; the holder renews it every heartbeat
//! on a connection of its own; a run is stored only while its epoch holds an unexpired
//! lease (checked in the run's transaction). A holder that froze, lost its network or
//! died stops renewing, the lease expires, and another instance takes it: no session of
//! the old holder has to end first. The taker ends the old holder's sessions anyway, so
//! that a transaction it froze in holds no lock the new leader waits for.

use std::time::Duration;

use sqlx::postgres::{PgConnectOptions, PgListener, PgPool};
use sqlx::{Connection, PgConnection};

use super::terms::RECORD_EPOCH;
use super::{Pool, RUNS_CHANNEL, StorageError, Store, Term, rfc3339};

/// Takes the next epoch and a fresh lease, only where the current lease has expired.
const TAKE_LEASE: &str = "INSERT INTO cluster_leader (id, epoch, instance, lease_expires_at)
    VALUES (1, 1, $1, clock_timestamp() + make_interval(secs => $2))
    ON CONFLICT (id) DO UPDATE SET epoch = cluster_leader.epoch + 1,
        instance = excluded.instance, lease_expires_at = excluded.lease_expires_at
    WHERE cluster_leader.lease_expires_at IS NULL
        OR cluster_leader.lease_expires_at <= clock_timestamp()
    RETURNING epoch";

/// Extends the lease of `$1`/`$2`, only while it has not expired.
const RENEW_LEASE: &str = "UPDATE cluster_leader
    SET lease_expires_at = clock_timestamp() + make_interval(secs => $3)
    WHERE id = 1 AND epoch = $1 AND instance = $2 AND lease_expires_at > clock_timestamp()";

/// Ends a lease at once (a leader stopping): the next follower's beat takes it.
const END_LEASE: &str = "UPDATE cluster_leader SET lease_expires_at = clock_timestamp()
    WHERE id = 1 AND epoch = $1 AND instance = $2 AND lease_expires_at > clock_timestamp()";

/// The holder of record and whether its lease has expired.
const HOLDER: &str = "SELECT instance,
    lease_expires_at IS NULL OR lease_expires_at <= clock_timestamp()
    FROM cluster_leader WHERE id = 1";

/// Ends every session of instance `$1` (its pool, its lease, its listener).
const END_SESSIONS: &str = "SELECT count(pg_terminate_backend(pid)) FROM pg_stat_activity
    WHERE datname = current_database() AND pid <> pg_backend_pid()
    AND (application_name = 'gridlock/' || $1
        OR left(application_name, length($1) + 10) = 'gridlock/' || $1 || '/')";

/// What a renewal found.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Renewal {
    /// Extended: the lease is ours for another time to live from when it was asked.
    Renewed,
    /// Expired or taken by another instance: this instance leads no more.
    Lost,
    /// No answer in time (the database or the network): ask again next beat.
    Unknown,
}

/// A held lease: its term, and the session it is renewed on.
pub struct Lease {
    options: PgConnectOptions,
    conn: Option<PgConnection>,
    term: Term,
    ttl: Duration,
}

impl Store {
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
    pub(crate) async fn listen(&self) -> Result<Option<RunNotices>, StorageError> {
        match &self.pool {
            Pool::Sqlite(_) => Ok(None),
            Pool::Postgres(p) => Ok(Some(RunNotices::listen(p).await?)),
        }
    }
}

impl Lease {
    /// Takes the lease with the next epoch if the current one expired; `None` while
    /// another instance holds an unexpired lease (or this instance's own earlier life
    /// does: it expires by itself).
    pub(super) async fn try_take(
        options: &PgConnectOptions,
        instance: &str,
        ttl: Duration,
    ) -> Result<Option<Lease>, StorageError> {
        let options = options
            .clone()
            .application_name(&format!("gridlock/{instance}/lease"));
        let mut conn = PgConnection::connect_with(&options).await?;
        let taken = Self::take(&mut conn, instance, ttl).await;
        let epoch = match taken {
            Ok(Some(epoch)) => epoch,
            other => {
                let _ = conn.close().await;
                return other.map(|_| None);
            }
        };
        Ok(Some(Lease {
            options,
            conn: Some(conn),
            term: Term {
                epoch,
                instance: instance.to_string(),
            },
            ttl,
        }))
    }

    async fn take(
        conn: &mut PgConnection,
        instance: &str,
        ttl: Duration,
    ) -> Result<Option<i64>, StorageError> {
        let holder: Option<(String, bool)> =
            sqlx::query_as(HOLDER).fetch_optional(&mut *conn).await?;
        match &holder {
            Some((_, false)) => return Ok(None),
            Some((old, true)) if old != instance => {
                let ended: i64 = sqlx::query_scalar(END_SESSIONS)
                    .bind(old)
                    .fetch_one(&mut *conn)
                    .await?;
                if ended > 0 {
                    tracing::warn!(holder = %old, sessions = ended,
                        "the lease expired: the old holder's sessions ended");
                }
            }
            _ => {}
        }
        let mut tx = conn.begin().await?;
        // A run's transaction holds the row for share while it commits; one frozen there
        // was just ended, but never wait long on a lock.
        sqlx::query("SET LOCAL lock_timeout = '1s'")
            .execute(&mut *tx)
            .await?;
        let epoch: Option<i64> = sqlx::query_scalar(TAKE_LEASE)
            .bind(instance)
            .bind(ttl.as_secs_f64())
            .fetch_optional(&mut *tx)
            .await?;
        let Some(epoch) = epoch else {
            return Ok(None);
        };
        sqlx::query(RECORD_EPOCH)
            .bind(epoch)
            .bind(instance)
            .bind(rfc3339(std::time::SystemTime::now()))
            .execute(&mut *tx)
            .await?;
        tx.commit().await?;
        Ok(Some(epoch))
    }

    /// The term this lease was taken with.
    pub fn term(&self) -> &Term {
        &self.term
    }

    /// The lease's time to live.
    pub(crate) fn ttl(&self) -> Duration {
        self.ttl
    }

    /// Extends the lease, answered within `within` or [`Renewal::Unknown`] (the session
    /// is then dropped and opened anew next time: a black-holed one never answers).
    pub(crate) async fn renew(&mut self, within: Duration) -> Renewal {
        let attempt = tokio::time::timeout(within, async {
            if self.conn.is_none() {
                self.conn = Some(PgConnection::connect_with(&self.options).await?);
            }
            let Some(conn) = self.conn.as_mut() else {
                return Err(StorageError::Unsupported("no lease session"));
            };
            let renewed = sqlx::query(RENEW_LEASE)
                .bind(self.term.epoch)
                .bind(&self.term.instance)
                .bind(self.ttl.as_secs_f64())
                .execute(conn)
                .await?;
            Ok::<_, StorageError>(renewed.rows_affected() == 1)
        })
        .await;
        match attempt {
            Ok(Ok(true)) => Renewal::Renewed,
            Ok(Ok(false)) => Renewal::Lost,
            Ok(Err(_)) | Err(_) => {
                self.conn = None;
                Renewal::Unknown
            }
        }
    }

    /// Ends the lease (so a follower takes over at its next beat) and its session;
    /// within `within`, else the lease just expires.
    pub(crate) async fn release(mut self, within: Duration) {
        let Some(mut conn) = self.conn.take() else {
            return;
        };
        let _ = tokio::time::timeout(within, async {
            let _ = sqlx::query(END_LEASE)
                .bind(self.term.epoch)
                .bind(&self.term.instance)
                .execute(&mut conn)
                .await;
            let _ = conn.close().await;
        })
        .await;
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
    pub(crate) async fn next(&mut self) -> Result<Notice, StorageError> {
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
