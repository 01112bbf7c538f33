//! Redundant instances on a real PostgreSQL: one leader from PostgreSQL's advisory lock,
//! followers serving the leader's runs, failover when the leader is killed or its
//! sessions are terminated, a database outage ridden out, a rolling restart under load.
//!
//! Each test creates a database of its own on the server named by
//! `GRIDLOCK_TEST_POSTGRES` (e.g. `postgres://postgres@127.0.0.1:5432/test`) and drops it
//! afterwards. Without the variable every test here passes at once, saying it was skipped;
//! `.ci/run` sets it, so in CI they always run, and an unreachable server fails them.

use std::path::Path;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

use gridlock::simulate::Scenario;
use serde_json::Value;
use sqlx::Row;
use sqlx::postgres::PgPool;
use tokio::io::AsyncWriteExt;

mod common;
use common::{Service, start_binary_with};

const SCENARIO: &str = "config/scenarios/five-radar.toml";
const RADARS: usize = 5;

/// A database of this test's own, dropped at the end.
struct TestDb {
    admin: String,
    name: String,
    /// Its URL.
    url: String,
    pool: PgPool,
}

impl TestDb {
    /// `None` (after saying so) when `GRIDLOCK_TEST_POSTGRES` is not set.
    async fn create(test: &str) -> Option<TestDb> {
        let Ok(admin) = std::env::var("GRIDLOCK_TEST_POSTGRES") else {
            // Past the harness's capture (which would hide it for a passing test): the
            // skip must be seen.
            use std::io::Write;
            let _ = writeln!(
                std::io::stderr(),
                "skipped cluster::{test}: the PostgreSQL tests need GRIDLOCK_TEST_POSTGRES=postgres://USER@HOST:PORT/DATABASE \
                 (a server where USER may create databases; .ci/run sets it)"
            );
            return None;
        };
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
        sqlx::query(&format!("CREATE DATABASE {name}"))
            .execute(&server)
            .await
            .unwrap();
        server.close().await;
        let url = with_database(&admin, &name);
        let pool = PgPool::connect(&url).await.unwrap();
        Some(TestDb {
            admin,
            name,
            url,
            pool,
        })
    }

    /// The URL through `port` instead of the server's own (a proxy in front of it).
    fn url_via(&self, port: u16) -> String {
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
                    let _ = sqlx::query(&format!("DROP DATABASE IF EXISTS {name} WITH (FORCE)"))
                        .execute(&server)
                        .await;
                }
            })
        })
        .join()
        .unwrap();
    }
}

fn with_database(url: &str, name: &str) -> String {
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
fn instance(name: &str, database: &str, interval_s: f64) -> Service {
    start_binary_with(
        Path::new(SCENARIO),
        &[
            ("GRIDLOCK_SERVER__DATABASE", database.to_string()),
            ("GRIDLOCK_CLUSTER__INSTANCE", name.to_string()),
            ("GRIDLOCK_REGISTRATION__INTERVAL_S", interval_s.to_string()),
        ],
    )
}

async fn get(s: &Service, path: &str) -> Option<Value> {
    let r = reqwest::Client::new()
        .get(s.url(path))
        .timeout(Duration::from_secs(5))
        .send()
        .await
        .ok()?;
    r.json().await.ok()
}

async fn cluster(s: &Service) -> Value {
    get(s, "/api/v1/cluster").await.expect("cluster answers")
}

/// Polls until `ok` (20 ms apart, `limit` at most); the time it took.
async fn within(what: &str, limit: Duration, mut ok: impl AsyncFnMut() -> bool) -> Duration {
    let start = Instant::now();
    while start.elapsed() < limit {
        if ok().await {
            return start.elapsed();
        }
        tokio::time::sleep(Duration::from_millis(20)).await;
    }
    panic!("not within {limit:?}: {what}");
}

async fn until_role(s: &Service, role: &str) -> Duration {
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

/// The scenario's plots and references as NDJSON.
struct Feed {
    plots: String,
    references: String,
    count: u64,
}

impl Feed {
    fn new() -> Feed {
        let scenario = Scenario::load(Path::new(SCENARIO)).unwrap();
        let out = scenario.run();
        let config = &scenario.config;
        Feed {
            plots: out.plots.iter().map(|p| p.to_json(config) + "\n").collect(),
            references: out
                .references
                .iter()
                .map(|r| r.to_json(config.frame) + "\n")
                .collect(),
            count: out.plots.len() as u64,
        }
    }

    /// Sends everything to `s` and waits until its buffer has it.
    async fn send(&self, s: &Service) {
        let before = get(s, "/api/v1/stats").await.unwrap()["plots_accepted"]
            .as_u64()
            .unwrap();
        self.stream(s).await.unwrap();
        within("every plot consumed", Duration::from_secs(60), async || {
            let st = get(s, "/api/v1/stats").await.unwrap();
            st["plots_accepted"].as_u64() == Some(before + self.count)
                && st["ingest_queue_depth"] == 0
        })
        .await;
    }

    /// Sends everything to `s` without waiting.
    async fn stream(&self, s: &Service) -> std::io::Result<()> {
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
async fn run_now(s: &Service) -> Result<i64, (u16, Value)> {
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
async fn in_force(s: &Service) -> Option<Vec<Option<i64>>> {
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
async fn serves_since(s: &Service, run: i64) -> bool {
    in_force(s)
        .await
        .is_some_and(|v| v.iter().all(|r| r.is_some_and(|r| r >= run)))
}

/// Watches the runs in force at `s` until stopped: they must never go back.
fn watch_in_force(s: &Service, stop: Arc<AtomicBool>) -> tokio::task::JoinHandle<usize> {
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
async fn check_stored(db: &TestDb) -> Vec<(i64, i64, String)> {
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

/// Two instances: one leads, the other follows; the follower serves the leader's runs
/// within a second, refuses a run naming the leader; /api/v1/cluster, /readyz and
/// /metrics say who is who.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_follower_serves_the_leaders_runs_and_names_it() {
    let Some(db) = TestDb::create("follow").await else {
        return;
    };
    let feed = Feed::new();
    let a = instance("a", &db.url, 3600.0);
    until_role(&a, "leader").await;
    let b = instance("b", &db.url, 3600.0);
    feed.send(&a).await;
    feed.send(&b).await;

    let run = run_now(&a).await.unwrap();
    let heard = within(
        "the follower serves the leader's run",
        Duration::from_secs(10),
        async || in_force(&b).await == Some(vec![Some(run); RADARS]),
    )
    .await;
    eprintln!("a follower served the leader's run {heard:?} after the leader answered");
    assert!(heard < Duration::from_secs(1), "{heard:?}");
    let (ba, bb) = (
        get(&a, "/api/v1/biases").await.unwrap(),
        get(&b, "/api/v1/biases").await.unwrap(),
    );
    assert_eq!(ba["biases"], bb["biases"]);
    for e in ba["biases"].as_array().unwrap() {
        assert_eq!(e["status"], "accepted", "{e}");
    }

    let (status, refusal) = run_now(&b).await.unwrap_err();
    assert_eq!(status, 409, "{refusal}");
    assert_eq!(refusal["leader"], "a", "{refusal}");
    assert!(refusal["error"].as_str().unwrap().contains("follower"));

    let (ca, cb) = (cluster(&a).await, cluster(&b).await);
    assert_eq!(
        ca,
        serde_json::json!({"instance": "a", "role": "leader", "epoch": 1, "leader": "a", "last_run": run})
    );
    assert_eq!(
        cb,
        serde_json::json!({"instance": "b", "role": "follower", "epoch": 1, "leader": "a", "last_run": run})
    );
    let ready = get(&b, "/readyz").await.unwrap();
    assert_eq!(ready["status"], "ready");
    assert_eq!(ready["cluster"]["role"], "follower");
    let metrics = reqwest::get(b.url("/metrics"))
        .await
        .unwrap()
        .text()
        .await
        .unwrap();
    assert!(metrics.contains("gridlock_cluster_leader 0"), "{metrics}");
    assert!(metrics.contains("gridlock_cluster_epoch 1"));
    assert!(metrics.contains(&format!("gridlock_cluster_last_run {run}")));
    check_stored(&db).await;
}

/// The leader SIGKILLed while plots stream in, then the new leader SIGKILLed during a
/// run: each time the other takes over within the bound, no acknowledged run is lost,
/// the run in flight is whole or absent, the corrections in force never go back.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_leader_killed_during_ingest_and_during_a_run() {
    let Some(db) = TestDb::create("kill").await else {
        return;
    };
    let feed = Feed::new();
    let mut a = instance("a", &db.url, 0.3);
    until_role(&a, "leader").await;
    let mut b = instance("b", &db.url, 0.3);
    feed.send(&a).await;
    feed.send(&b).await;
    let acknowledged = vec![run_now(&a).await.unwrap()];
    // a's periodic runs go on (0.3 s, new data came in): b may already serve a later one.
    within("b serves a's run", Duration::from_secs(10), async || {
        serves_since(&b, acknowledged[0]).await
    })
    .await;

    // SIGKILL while plots stream in and periodic runs go on.
    let stop = Arc::new(AtomicBool::new(false));
    let watcher = watch_in_force(&b, stop.clone());
    let _ = feed.stream(&a).await;
    let mut tcp = tokio::net::TcpStream::connect(&a.tcp).await.unwrap();
    tcp.write_all(feed.plots.as_bytes()).await.unwrap();
    a.sigkill();
    drop(tcp);
    let failover = until_role(&b, "leader").await;
    eprintln!("SIGKILL during ingest: b leads {failover:?} after the kill");
    assert!(failover < Duration::from_secs(5), "{failover:?}");
    stop.store(true, Ordering::Relaxed);
    assert!(watcher.await.unwrap() > 0);
    assert_eq!(cluster(&b).await["epoch"], 2);

    // a comes back as a follower; b is SIGKILLed while a run is in flight.
    let a = instance("a", &db.url, 0.3);
    feed.send(&b).await;
    feed.send(&a).await;
    let stop = Arc::new(AtomicBool::new(false));
    let watcher = watch_in_force(&a, stop.clone());
    let mut acknowledged = acknowledged;
    acknowledged.push(run_now(&b).await.unwrap());
    let url = b.url("/api/v1/registration/run");
    let pending = tokio::spawn(async move { reqwest::Client::new().post(url).send().await });
    tokio::time::sleep(Duration::from_millis(5)).await;
    b.sigkill();
    if let Ok(Ok(r)) = pending.await
        && r.status() == 200
    {
        let v: Value = r.json().await.unwrap();
        acknowledged.push(v["run"]["run_id"].as_i64().unwrap());
    }
    let failover = until_role(&a, "leader").await;
    eprintln!("SIGKILL during a run: a leads {failover:?} after the kill");
    assert!(failover < Duration::from_secs(5), "{failover:?}");
    stop.store(true, Ordering::Relaxed);
    assert!(watcher.await.unwrap() > 0);

    let runs = check_stored(&db).await;
    for id in &acknowledged {
        assert!(
            runs.iter().any(|r| r.0 == *id),
            "acknowledged run {id} lost"
        );
    }
    // The new leader stores runs under epoch 3, and serves the newest accepted ones.
    let next = run_now(&a).await.unwrap();
    let runs = check_stored(&db).await;
    assert!(runs.contains(&(next, 3, "a".to_string())), "{runs:?}");
    assert!(serves_since(&a, next).await);
}

/// The leader's sessions terminated from PostgreSQL: the lease is a row judged by the
/// database, not a session, so the leader renews it on a new session and keeps leading;
/// at no poll do both claim to lead, and its next run is stored under the same epoch.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn terminated_sessions_do_not_move_the_lease() {
    let Some(db) = TestDb::create("terminate").await else {
        return;
    };
    let feed = Feed::new();
    let a = instance("a", &db.url, 0.3);
    until_role(&a, "leader").await;
    let b = instance("b", &db.url, 0.3);
    feed.send(&a).await;
    feed.send(&b).await;
    run_now(&a).await.unwrap();

    let stop = Arc::new(AtomicBool::new(false));
    let both = {
        let (ua, ub) = (a.url("/api/v1/cluster"), b.url("/api/v1/cluster"));
        let stop = stop.clone();
        tokio::spawn(async move {
            let client = reqwest::Client::new();
            let mut polls = 0;
            while !stop.load(Ordering::Relaxed) {
                let ask = async |u: &str| -> Option<Value> {
                    client.get(u).send().await.ok()?.json().await.ok()
                };
                let (ca, cb) = tokio::join!(ask(&ua), ask(&ub));
                if let (Some(ca), Some(cb)) = (ca, cb) {
                    assert!(
                        !(ca["role"] == "leader" && cb["role"] == "leader"),
                        "two leaders: {ca} {cb}"
                    );
                    polls += 1;
                }
                tokio::time::sleep(Duration::from_millis(10)).await;
            }
            polls
        })
    };
    // Keep runs going on a while its sessions are cut.
    let _ = feed.stream(&a).await;
    let terminated: Vec<bool> = sqlx::query_scalar(
        "SELECT pg_terminate_backend(pid) FROM pg_stat_activity
         WHERE datname = $1 AND application_name LIKE 'gridlock/a%'",
    )
    .bind(&db.name)
    .fetch_all(&db.pool)
    .await
    .unwrap();
    assert!(
        terminated.len() >= 2,
        "the lease and the pool: {terminated:?}"
    );
    // a renews its lease, epoch 1, on a new session: past the expiry it had when its
    // sessions ended (a lease that was lost would have moved to b instead).
    let expiry = "SELECT (extract(epoch FROM lease_expires_at) * 1000)::bigint FROM cluster_leader WHERE epoch = 1";
    let ended_at: i64 = sqlx::query_scalar(expiry)
        .fetch_one(&db.pool)
        .await
        .unwrap();
    within("a renews its lease", Duration::from_secs(10), async || {
        let now: Option<i64> = sqlx::query_scalar(expiry)
            .fetch_optional(&db.pool)
            .await
            .unwrap();
        now.is_some_and(|t| t > ended_at + 2500)
    })
    .await;
    assert_eq!(cluster(&a).await["role"], "leader");
    assert_eq!(cluster(&b).await["role"], "follower");
    let _ = feed.stream(&a).await;
    let next = within(
        "a stores a run again",
        Duration::from_secs(10),
        async || run_now(&a).await.is_ok(),
    )
    .await;
    eprintln!("sessions terminated: a still leads, stores again after {next:?}");
    stop.store(true, Ordering::Relaxed);
    assert!(both.await.unwrap() > 0);
    let runs = check_stored(&db).await;
    assert!(runs.iter().all(|r| r.1 == 1 && r.2 == "a"), "{runs:?}");
}

/// A TCP proxy in front of PostgreSQL that can be cut (every connection closed, new
/// ones refused), as a restart or a network loss looks to the instances.
struct Proxy {
    port: u16,
    open: tokio::sync::watch::Sender<bool>,
}

impl Proxy {
    async fn start(upstream: String) -> Proxy {
        let listener = tokio::net::TcpListener::bind("127.0.0.1:0").await.unwrap();
        let port = listener.local_addr().unwrap().port();
        let (open, rx) = tokio::sync::watch::channel(true);
        tokio::spawn(async move {
            loop {
                let Ok((mut client, _)) = listener.accept().await else {
                    return;
                };
                if !*rx.borrow() {
                    continue;
                }
                let mut cut = rx.clone();
                let upstream = upstream.clone();
                tokio::spawn(async move {
                    let Ok(mut server) = tokio::net::TcpStream::connect(&upstream).await else {
                        return;
                    };
                    tokio::select! {
                        _ = tokio::io::copy_bidirectional(&mut client, &mut server) => {}
                        _ = cut.wait_for(|open| !open) => {}
                    }
                });
            }
        });
        Proxy { port, open }
    }

    fn set(&self, open: bool) {
        self.open.send_replace(open);
    }
}

/// PostgreSQL unreachable for a while: instances keep ingesting and serving tracks with
/// the corrections in force, answer not-ready, and recover by themselves.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_database_outage_is_ridden_out() {
    let Some(db) = TestDb::create("outage").await else {
        return;
    };
    let host = {
        let rest = db.url.split_once('@').unwrap().1;
        rest.split_once('/').unwrap().0.to_string()
    };
    let proxy = Proxy::start(host).await;
    let via = db.url_via(proxy.port);
    let feed = Feed::new();
    let a = instance("a", &via, 3600.0);
    until_role(&a, "leader").await;
    let b = instance("b", &via, 3600.0);
    feed.send(&a).await;
    feed.send(&b).await;
    let run = run_now(&a).await.unwrap();
    within("b serves the run", Duration::from_secs(10), async || {
        in_force(&b).await == Some(vec![Some(run); RADARS])
    })
    .await;
    let before = get(&b, "/api/v1/biases").await.unwrap()["biases"].clone();

    proxy.set(false);
    let stepped_down = until_role(&a, "follower").await;
    eprintln!("database cut: a follows after {stepped_down:?}");
    for s in [&a, &b] {
        within("not ready", Duration::from_secs(10), async || {
            reqwest::get(s.url("/readyz"))
                .await
                .is_ok_and(|r| r.status() == 503)
        })
        .await;
        let refusal = get(s, "/readyz").await.unwrap();
        assert_eq!(refusal["cluster"]["role"], "follower", "{refusal}");
        // Ingest goes on, tracks are served, the corrections in force are kept.
        feed.send(s).await;
        let tracks = get(s, "/api/v1/tracks").await.unwrap();
        assert!(!tracks["tracks"].as_array().unwrap().is_empty());
        assert_eq!(get(s, "/api/v1/biases").await.unwrap()["biases"], before);
        let (status, _) = run_now(s).await.unwrap_err();
        assert_eq!(status, 409);
        // Stored history cannot be read now, and says so.
        let history = reqwest::get(s.url("/api/v1/biases/B/history"))
            .await
            .unwrap();
        assert_eq!(history.status(), 503);
        let body: Value = history.json().await.unwrap();
        assert!(
            body["error"].as_str().unwrap().contains("unreachable"),
            "{body}"
        );
    }
    tokio::time::sleep(Duration::from_secs(2)).await;

    proxy.set(true);
    let back = within("a leader again", Duration::from_secs(30), async || {
        let (ca, cb) = (cluster(&a).await, cluster(&b).await);
        ca["role"] == "leader" || cb["role"] == "leader"
    })
    .await;
    eprintln!("database back: a leader after {back:?}");
    let leader = if cluster(&a).await["role"] == "leader" {
        &a
    } else {
        &b
    };
    let follower = if std::ptr::eq(leader, &a) { &b } else { &a };
    for s in [&a, &b] {
        within("ready again", Duration::from_secs(10), async || {
            reqwest::get(s.url("/readyz"))
                .await
                .is_ok_and(|r| r.status() == 200)
        })
        .await;
    }
    let next = run_now(leader).await.unwrap();
    within(
        "the follower serves the new run",
        Duration::from_secs(10),
        async || in_force(follower).await == Some(vec![Some(next); RADARS]),
    )
    .await;
    let runs = check_stored(&db).await;
    assert_eq!(runs.len(), 2);
}

/// Every instance restarted in turn (SIGTERM, start again) while plots stream in and
/// runs go on: at every poll each instance up serves an accepted estimate for every
/// radar, never an older one than before.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_rolling_restart_under_load_keeps_the_network_registered() {
    let Some(db) = TestDb::create("rolling").await else {
        return;
    };
    let feed = Arc::new(Feed::new());
    let mut a = instance("a", &db.url, 0.5);
    until_role(&a, "leader").await;
    let mut b = instance("b", &db.url, 0.5);
    feed.send(&a).await;
    feed.send(&b).await;
    let first = run_now(&a).await.unwrap();
    // Periodic runs go on (0.5 s, new data came in): b may already serve a later one.
    within("b serves a's run", Duration::from_secs(10), async || {
        serves_since(&b, first).await
    })
    .await;

    let registered = async |s: &Service| {
        let now = in_force(s).await.expect("an instance up answers");
        assert!(now.iter().all(Option::is_some), "unregistered: {now:?}");
        now
    };
    // Restart b (a follower), then a (the leader), each under load.
    for step in 0..2 {
        let (stays, restarted) = if step == 0 {
            (&a, &mut b)
        } else {
            (&b, &mut a)
        };
        let _ = feed.stream(stays).await;
        restarted.terminate();
        let floor = registered(stays).await;
        let name = if step == 0 { "b" } else { "a" };
        *restarted = instance(name, &db.url, 0.5);
        // Registered the moment it is up: it restores the corrections from the database.
        let back = registered(restarted).await;
        assert!(
            back.iter().zip(&floor).all(|(x, f)| x >= f),
            "{back:?} < {floor:?}"
        );
        feed.send(restarted).await;
        let _ = feed.stream(stays).await;
        within("a leader", Duration::from_secs(30), async || {
            cluster(stays).await["role"] == "leader" || cluster(restarted).await["role"] == "leader"
        })
        .await;
        registered(stays).await;
    }
    // Whichever leads now (b, or a if it came back first and took the lease) stores
    // runs, and the other serves them.
    let (leader, follower) = if cluster(&a).await["role"] == "leader" {
        (&a, &b)
    } else {
        (&b, &a)
    };
    let last = run_now(leader).await.unwrap();
    within(
        "the follower serves the run",
        Duration::from_secs(10),
        async || serves_since(follower, last).await,
    )
    .await;
    let runs = check_stored(&db).await;
    let epochs: std::collections::BTreeSet<i64> = runs.iter().map(|r| r.1).collect();
    assert!(epochs.len() >= 2, "runs under both leaders: {epochs:?}");
}

/// The same runs stored in SQLite and in PostgreSQL read back the same: history, runs,
/// one run whole, the bias changes, the terms.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn both_backends_store_and_read_the_same() {
    use gridlock::registration::changes::BiasChange;
    use gridlock::registration::{initial_priors, register_network};
    use gridlock::storage::{RunInput, Store, Trigger};

    let Some(db) = TestDb::create("same").await else {
        return;
    };
    let scenario = Scenario::load(Path::new(SCENARIO)).unwrap();
    let out = scenario.run();
    let config = &scenario.config;
    let obs = out.observations(config);
    let solution = register_network(config, &obs, config.mode, None, &initial_priors(config));
    let residuals = gridlock::registration::residuals(config, &obs, &solution);
    assert!(residuals.iter().flatten().count() >= 4, "{residuals:?}");
    let dir = tempfile::tempdir().unwrap();
    let sqlite = format!("sqlite://{}", dir.path().join("same.db").display());
    let mut read = Vec::new();
    for url in [sqlite.as_str(), db.url.as_str()] {
        let store = Store::open(url, "x").await.unwrap();
        // SQLite's one instance takes a term; on PostgreSQL a term comes with a lease.
        let term = if url.starts_with("sqlite") {
            store.begin_term("x").await.unwrap()
        } else {
            let lease = store
                .try_lease("x", Duration::from_secs(600))
                .await
                .unwrap();
            lease.unwrap().term().clone()
        };
        let at = std::time::UNIX_EPOCH + Duration::from_secs(1_700_000_000);
        for n in 0..3 {
            let mut changes = |run_id: i64| {
                (n == 2)
                    .then(|| BiasChange {
                        run_id,
                        from_run: 1,
                        radar: "B".into(),
                        param: "range_offset_m",
                        from: 1.5,
                        to: 40.25,
                        from_sigma: 2.0,
                        to_sigma: 2.5,
                        sigmas: 12.1,
                        data_time: Some(1.7e9),
                    })
                    .into_iter()
                    .collect()
            };
            store
                .insert_run(
                    &term,
                    RunInput {
                        started: at,
                        finished: at + Duration::from_millis(250),
                        trigger: Trigger::Periodic,
                        plots: out.plots.len(),
                        reference_points: out.references.len(),
                        data_time: Some(1.7e9 + n as f64),
                        split: Some(gridlock::storage::SplitFigures {
                            pairs: 40 + n,
                            raw_median_m: Some(812.5),
                            raw_p95_m: Some(1500.25),
                            corrected_median_m: (n > 0).then_some(60.125),
                            corrected_p95_m: Some(99.0),
                        }),
                        solution: &solution,
                        residuals: &residuals,
                        changes: &mut changes,
                    },
                )
                .await
                .unwrap();
        }
        let r = store.reader();
        let mut history = Vec::new();
        for radar in &config.radars {
            history.push(r.history(&radar.id, 10).await.unwrap());
            history.push(
                r.latest_accepted(&radar.id)
                    .await
                    .unwrap()
                    .into_iter()
                    .collect(),
            );
        }
        let run = r.run(2).await.unwrap().unwrap();
        read.push((
            format!("{history:?}"),
            format!("{:?}", r.runs(10).await.unwrap()),
            format!("{:?} {:?}", run.record, run.estimates),
            format!("{:?}", r.bias_changes(None, 10).await.unwrap()),
            r.terms().await.unwrap(),
        ));
        store.close().await;
    }
    assert_eq!(read[0], read[1]);
    assert!(read[0].0.contains("Accepted"));
}
