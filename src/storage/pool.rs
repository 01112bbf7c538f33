//! Opening the database, either engine: the pool, the SQLite file's identity (a run is
//! stored only in the file the service opened), and the health of the last write that
//! readiness reports.

use std::str::FromStr;
use std::sync::Arc;
use std::time::{Duration, SystemTime};

use sqlx::Connection;
use sqlx::postgres::{PgConnectOptions, PgPool, PgPoolOptions};
use sqlx::sqlite::{
    SqliteConnectOptions, SqliteJournalMode, SqlitePool, SqlitePoolOptions, SqliteSynchronous,
};
use tokio::sync::watch;

use super::{Backend, Reader, StorageError, Store};

/// The database file as opened: a run is stored only while the same file is there (a
/// file deleted under a running service would take every later run with it).
#[derive(Debug, Clone, PartialEq, Eq)]
pub(super) struct FileIdentity {
    path: std::path::PathBuf,
    device: u64,
    inode: u64,
}

impl FileIdentity {
    pub(super) fn of(path: &std::path::Path) -> Option<FileIdentity> {
        use std::os::unix::fs::MetadataExt;
        let m = std::fs::metadata(path).ok()?;
        Some(FileIdentity {
            path: path.to_path_buf(),
            device: m.dev(),
            inode: m.ino(),
        })
    }

    pub(super) fn check(this: &Option<FileIdentity>) -> Result<(), StorageError> {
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
pub(super) struct WriteHealth(Arc<watch::Sender<Option<WriteFailure>>>);

/// A write that did not reach the database: why, and since when writes fail.
#[derive(Debug, Clone, PartialEq)]
pub struct WriteFailure {
    pub(crate) reason: String,
    pub(crate) since: SystemTime,
}

impl WriteHealth {
    pub(super) fn failing(&self) -> Option<WriteFailure> {
        self.0.borrow().clone()
    }

    /// Records a write's outcome; a fencing refusal says nothing of the database.
    pub(super) fn record<T>(&self, outcome: &Result<T, StorageError>) {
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
pub(super) enum Pool {
    Sqlite(SqlitePool),
    Postgres(PgPool),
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

    pub(crate) fn backend(&self) -> Backend {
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

    /// Why writes fail, while the last one did.
    pub(crate) fn write_failure(&self) -> Option<WriteFailure> {
        self.health.failing()
    }
}

impl Reader {
    /// Whether a run can be stored now. SQLite: the file opened is still there and the
    /// database takes a write lock (a read-only file or a full disk does not).
    /// PostgreSQL: the server answers.
    /// Either way, not while the last write failed.
    pub(crate) async fn ping(&self) -> Result<(), StorageError> {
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
    pub(crate) fn write_failure(&self) -> Option<WriteFailure> {
        self.health.failing()
    }
}
