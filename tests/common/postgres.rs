//! Helpers for the tests on a real PostgreSQL (tests/cluster.rs, tests/durability_postgres.rs): a
//! database of a test's own, instances of the real binary on it, the five-radar feed,
//! polls with bounds, the consistency of what is stored, a proxy that can fail.

use std::path::Path;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

use gridlock::simulate::Scenario;
use serde_json::Value;
use sqlx::Row;
use sqlx::postgres::PgPool;
use tokio::io::AsyncWriteExt;

use super::{Service, start_binary_with};

pub const SCENARIO: &str = "config/scenarios/five-radar.toml";
pub const RADARS: usize = 5;

/// A database of this test's own, dropped at the end.
pub struct TestDb {
    admin: String,
    pub name: String,
    /// Its URL.
    pub url: String,
    pub pool: PgPool,
}

impl TestDb {
    /// A database of its own on `GRIDLOCK_TEST_POSTGRES`'s server. The tests that call
    /// it are `#[ignore]`d (`.ci/run` runs them): asked to run, they fail without a
    /// server, never pass silently.
    pub async fn create(test: &str) -> TestDb {
        let admin = std::env::var("GRIDLOCK_TEST_POSTGRES").expect(
            "the PostgreSQL tests need GRIDLOCK_TEST_POSTGRES=postgres://USER@HOST:PORT/DATABASE \
             (a server where USER may create databases; .ci/run sets it)",
        );
        let server = PgPool::connect(&admin).await.unwrap_or_else(|e| {
            panic!("GRIDLOCK_TEST_POSTGRES is set but the server cannot be reached: {e}")
        });
        let name = format!(
            "gridlock_{test}_{}_{}",
            std::process::id(),
            std::time::SystemTime::now()
                .duration_since(std::time::UNIX_EPOCH)
                .unwrap()
                .subsec_nanos()
        );
        // The name is made here of digits and a test name, not taken from input.
        sqlx::query(sqlx::AssertSqlSafe(format!("CREATE DATABASE {name}")))
            .execute(&server)
            .await
            .unwrap();
        server.close().await;
        let url = with_database(&admin, &name);
        let pool = PgPool::connect(&url).await.unwrap();
        TestDb {
            admin,
            name,
            url,
            pool,
        }
    }

    /// The URL through `port` instead of the server's own (a proxy in front of it).
    pub fn url_via(&self, port: u16) -> String {
        let (scheme_user, rest) = self.url.split_once('@').unwrap();
        let (_, path) = rest.split_once('/').unwrap();
        format!("{scheme_user}@127.0.0.1:{port}/{path}")
    }
}

impl Drop for TestDb {
    fn drop(&mut self) {
        let (admin, name) = (self.admin.clone(), self.name.clone());
        // Its own runtime: Drop cannot await, and the test's runtime may be gone.
        std::thread::spawn(move || {
            tokio::runtime::Runtime::new().unwrap().block_on(async {
                if let Ok(server) = PgPool::connect(&admin).await {
                    let _ = sqlx::query(sqlx::AssertSqlSafe(format!(
                        "DROP DATABASE IF EXISTS {name} WITH (FORCE)"
                    )))
                    .execute(&server)
                    .await;
                }
            })
        })
        .join()
        .unwrap();
    }
}

pub fn with_database(url: &str, name: &str) -> String {
    let (base, query) = url
        .split_once('?')
        .map_or((url, None), |(b, q)| (b, Some(q)));
    let base = base.rsplit_once('/').map_or(base, |(b, _)| b);
    match query {
        Some(q) => format!("{base}/{name}?{q}"),
        None => format!("{base}/{name}"),
    }
}

/// One instance: `gridlock serve` on the five-radar network, on `database`, running a
/// registration every `interval_s` while new data arrives.
pub fn instance(name: &str, database: &str, interval_s: f64) -> Service {
    start_binary_with(
        Path::new(SCENARIO),
        &[
            ("GRIDLOCK_SERVER__DATABASE", database.to_string()),
            ("GRIDLOCK_CLUSTER__INSTANCE", name.to_string()),
            ("GRIDLOCK_REGISTRATION__INTERVAL_S", interval_s.to_string()),
        ],
    )
}

pub async fn get(s: &Service, path: &str) -> Option<Value> {
    let r = reqwest::Client::new()
        .get(s.url(path))
        .timeout(Duration::from_secs(5))
        .send()
        .await
        .ok()?;
    r.json().await.ok()
}

pub async fn cluster(s: &Service) -> Value {
    get(s, "/api/v1/cluster").await.expect("cluster answers")
}

/// Polls until `ok` (20 ms apart, `limit` at most); the time it took.
pub async fn within(what: &str, limit: Duration, mut ok: impl AsyncFnMut() -> bool) -> Duration {
    let start = Instant::now();
    while start.elapsed() < limit {
        if ok().await {
            return start.elapsed();
        }
        tokio::time::sleep(Duration::from_millis(20)).await;
    }
    panic!("not within {limit:?}: {what}");
}

pub async fn until_role(s: &Service, role: &str) -> Duration {
    within(
        &format!("{} becomes {role}", s.http),
        Duration::from_secs(30),
        async || {
            get(s, "/api/v1/cluster")
                .await
                .is_some_and(|c| c["role"] == role)
        },
    )
    .await
}

/// Plots a service took or dropped as copies, by its `/api/v1/stats`.
fn consumed(stats: &Value) -> u64 {
    let copies: u64 = stats["duplicates"]
        .as_array()
        .unwrap()
        .iter()
        .map(|d| d["count"].as_u64().unwrap())
        .sum();
    stats["plots_accepted"].as_u64().unwrap() + copies
}

/// The scenario's plots and references as NDJSON.
pub struct Feed {
    pub plots: String,
    pub references: String,
    pub count: u64,
}

impl Feed {
    pub fn new() -> Feed {
        let scenario = Scenario::load(Path::new(SCENARIO)).unwrap();
        let out = scenario.run();
        let config = &scenario.config;
        Feed {
            plots: out
                .plots
                .iter()
                .map(|p| p.to_json(&config.network) + "\n")
                .collect(),
            references: out
                .references
                .iter()
                .map(|r| r.to_json(config.network.frame) + "\n")
                .collect(),
            count: out.plots.len() as u64,
        }
    }

    /// Sends everything to `s` and waits until its buffer has it: each plot taken, or
    /// counted as a copy of one it already had (the same feed sent again).
    pub async fn send(&self, s: &Service) {
        let before = consumed(&get(s, "/api/v1/stats").await.unwrap());
        self.stream(s).await.unwrap();
        within("every plot consumed", Duration::from_secs(60), async || {
            let st = get(s, "/api/v1/stats").await.unwrap();
            consumed(&st) == before + self.count && st["ingest_queue_depth"] == 0
        })
        .await;
    }

    /// Sends everything to `s` without waiting.
    pub async fn stream(&self, s: &Service) -> std::io::Result<()> {
        let mut tcp = tokio::net::TcpStream::connect(&s.tcp).await?;
        tcp.write_all(self.plots.as_bytes()).await?;
        tcp.shutdown().await?;
        let resp = reqwest::Client::new()
            .post(s.url("/api/v1/reference"))
            .header("content-type", "application/x-ndjson")
            .body(self.references.clone())
            .send()
            .await
            .map_err(std::io::Error::other)?;
        assert_eq!(resp.status(), 202);
        Ok(())
    }
}

/// A manual run; its id, or the refusal.
pub async fn run_now(s: &Service) -> Result<i64, (u16, Value)> {
    let r = reqwest::Client::new()
        .post(s.url("/api/v1/registration/run"))
        .send()
        .await
        .map_err(|_| (0, Value::Null))?;
    let status = r.status().as_u16();
    let body: Value = r.json().await.unwrap_or(Value::Null);
    if status == 200 {
        Ok(body["run"]["run_id"].as_i64().unwrap())
    } else {
        Err((status, body))
    }
}

/// Per radar, the run whose estimate is in force (`None` for a radar without one).
pub async fn in_force(s: &Service) -> Option<Vec<Option<i64>>> {
    let b = get(s, "/api/v1/biases").await?;
    Some(
        b["biases"]
            .as_array()?
            .iter()
            .map(|e| {
                (e["in_force"] == true)
                    .then(|| e["run_id"].as_i64())
                    .flatten()
            })
            .collect(),
    )
}

/// Whether `s` serves, for every radar, an estimate from run `run` or a later one.
pub async fn serves_since(s: &Service, run: i64) -> bool {
    in_force(s)
        .await
        .is_some_and(|v| v.iter().all(|r| r.is_some_and(|r| r >= run)))
}

/// Watches the runs in force at `s` until stopped: they must never go back.
pub fn watch_in_force(s: &Service, stop: Arc<AtomicBool>) -> tokio::task::JoinHandle<usize> {
    let url = s.url("/api/v1/biases");
    tokio::spawn(async move {
        let client = reqwest::Client::new();
        let mut last: Vec<Option<i64>> = Vec::new();
        let mut polls = 0;
        while !stop.load(Ordering::Relaxed) {
            let answer = client
                .get(&url)
                .timeout(Duration::from_secs(5))
                .send()
                .await;
            if let Ok(r) = answer
                && let Ok(b) = r.json::<Value>().await
            {
                let now: Vec<Option<i64>> = b["biases"]
                    .as_array()
                    .unwrap()
                    .iter()
                    .map(|e| {
                        (e["in_force"] == true)
                            .then(|| e["run_id"].as_i64())
                            .flatten()
                    })
                    .collect();
                for (was, is) in last.iter().zip(&now) {
                    assert!(
                        is >= was,
                        "the correction in force went back: {last:?} -> {now:?}"
                    );
                }
                last = now;
                polls += 1;
            }
            tokio::time::sleep(Duration::from_millis(20)).await;
        }
        polls
    })
}

/// What the database holds is consistent: every run whole (one estimate per radar),
/// stored under an epoch that its instance held, epochs never going back along the runs;
/// the terms one instance each, numbered 1, 2, ….
pub async fn check_stored(db: &TestDb) -> Vec<(i64, i64, String)> {
    let terms: Vec<(i64, String)> =
        sqlx::query_as("SELECT epoch, instance FROM leader_epochs ORDER BY epoch")
            .fetch_all(&db.pool)
            .await
            .unwrap();
    for (i, (epoch, _)) in terms.iter().enumerate() {
        assert_eq!(*epoch, i as i64 + 1, "terms {terms:?}");
    }
    let runs: Vec<(i64, i64, String)> =
        sqlx::query_as("SELECT id, epoch, instance FROM runs ORDER BY id")
            .fetch_all(&db.pool)
            .await
            .unwrap();
    let mut last_epoch = 0;
    for (id, epoch, instance) in &runs {
        let holder = terms.iter().find(|t| t.0 == *epoch).map(|t| &t.1);
        assert_eq!(
            holder,
            Some(instance),
            "run {id}: epoch {epoch} not {instance}'s"
        );
        assert!(
            *epoch >= last_epoch,
            "run {id}: epoch {epoch} after {last_epoch}"
        );
        last_epoch = *epoch;
    }
    let partial = sqlx::query(
        "SELECT r.id, COUNT(e.id) FROM runs r LEFT JOIN estimates e ON e.run_id = r.id
         GROUP BY r.id HAVING COUNT(e.id) <> $1",
    )
    .bind(RADARS as i64)
    .fetch_all(&db.pool)
    .await
    .unwrap();
    assert!(
        partial.is_empty(),
        "runs not whole: {:?}",
        partial
            .iter()
            .map(|r| (r.get::<i64, _>(0), r.get::<i64, _>(1)))
            .collect::<Vec<_>>()
    );
    runs
}

/// What a [`Proxy`] does with the bytes.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Link {
    Open,
    /// Every connection closed, new ones refused: a restart or a lost route.
    Cut,
    /// Nothing forwarded, nothing closed: a network that drops every packet (a partition,
    /// a paused VM's peer). Connections held meanwhile are closed when it ends.
    BlackHole,
}

/// A TCP proxy in front of PostgreSQL that can cut or black-hole every connection.
pub struct Proxy {
    pub port: u16,
    link: tokio::sync::watch::Sender<Link>,
}

impl Proxy {
    pub async fn start(upstream: String) -> Proxy {
        let listener = tokio::net::TcpListener::bind("127.0.0.1:0").await.unwrap();
        let port = listener.local_addr().unwrap().port();
        let (link, rx) = tokio::sync::watch::channel(Link::Open);
        tokio::spawn(async move {
            loop {
                let Ok((mut client, _)) = listener.accept().await else {
                    return;
                };
                let mut state = rx.clone();
                let now = *state.borrow();
                match now {
                    Link::Cut => continue,
                    Link::BlackHole => {
                        tokio::spawn(async move {
                            let _held = client;
                            let _ = state.wait_for(|l| *l != Link::BlackHole).await;
                        });
                        continue;
                    }
                    Link::Open => {}
                }
                let upstream = upstream.clone();
                tokio::spawn(async move {
                    let Ok(mut server) = tokio::net::TcpStream::connect(&upstream).await else {
                        return;
                    };
                    let black_hole = tokio::select! {
                        _ = tokio::io::copy_bidirectional(&mut client, &mut server) => false,
                        l = state.wait_for(|l| *l != Link::Open) => {
                            l.is_ok_and(|l| *l == Link::BlackHole)
                        }
                    };
                    if black_hole {
                        // Held open, silent, until the black hole ends.
                        let _ = state.wait_for(|l| *l != Link::BlackHole).await.is_ok();
                    }
                });
            }
        });
        Proxy { port, link }
    }

    pub fn set(&self, link: Link) {
        self.link.send_replace(link);
    }
}
