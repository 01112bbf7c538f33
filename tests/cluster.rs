//! Redundant instances on a real PostgreSQL: one leader holding the lease, followers
//! serving the leader's runs, failover when the leader is killed, frozen (SIGSTOP) or cut
//! off behind a black hole (the lease is judged by the database's clock: a follower leads
//! once the lease lapses, and a leader that resumes stores nothing under its old epoch),
//! its sessions terminated and survived, a database outage ridden out, a rolling restart
//! under load (a database that refuses writes: tests/durability_postgres.rs). The times a
//! failover takes are printed and documented (docs/OPERATIONS.md "Failover, measured"),
//! never asserted: a test waits for the event itself, 30 s at most.
//!
//! Each test creates a database of its own on the server named by
//! `GRIDLOCK_TEST_POSTGRES` (e.g. `postgres://postgres@127.0.0.1:5432/test`) and drops it
//! afterwards. Every test is `#[ignore]`d: `cargo test --release` lists them as ignored,
//! `.ci/run` runs them with `--ignored`, and without the variable or the server they fail.

use std::path::Path;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

use gridlock::simulate::Scenario;
use serde_json::Value;

mod common;
use common::Service;
use common::postgres::*;
use tokio::io::AsyncWriteExt;

/// Two instances: one leads, the other follows; the follower serves the leader's runs
/// within a second, refuses a run naming the leader; /api/v1/cluster, /readyz and
/// /metrics say who is who.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
#[ignore = "needs PostgreSQL: GRIDLOCK_TEST_POSTGRES=URL cargo test --release --test cluster -- --ignored"]
async fn a_follower_serves_the_leaders_runs_and_names_it() {
    let db = TestDb::create("follow").await;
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
#[ignore = "needs PostgreSQL: GRIDLOCK_TEST_POSTGRES=URL cargo test --release --test cluster -- --ignored"]
async fn the_leader_killed_during_ingest_and_during_a_run() {
    let db = TestDb::create("kill").await;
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
    for (status, v) in b.sigkill_during_a_run().await {
        if status == 200 {
            acknowledged.push(v["run"]["run_id"].as_i64().unwrap());
        }
    }
    let failover = until_role(&a, "leader").await;
    eprintln!("SIGKILL during a run: a leads {failover:?} after the kill");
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
#[ignore = "needs PostgreSQL: GRIDLOCK_TEST_POSTGRES=URL cargo test --release --test cluster -- --ignored"]
async fn terminated_sessions_do_not_move_the_lease() {
    let db = TestDb::create("terminate").await;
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

/// PostgreSQL unreachable for a while: instances keep ingesting and serving tracks with
/// the corrections in force, answer not-ready, and recover by themselves.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
#[ignore = "needs PostgreSQL: GRIDLOCK_TEST_POSTGRES=URL cargo test --release --test cluster -- --ignored"]
async fn a_database_outage_is_ridden_out() {
    let db = TestDb::create("outage").await;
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

    proxy.set(Link::Cut);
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

    proxy.set(Link::Open);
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
/// runs go on: at every poll of the one that stays (and at its return, of the one
/// restarted) it serves an accepted estimate for every radar, never an older one than
/// before.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
#[ignore = "needs PostgreSQL: GRIDLOCK_TEST_POSTGRES=URL cargo test --release --test cluster -- --ignored"]
async fn a_rolling_restart_under_load_keeps_the_network_registered() {
    let db = TestDb::create("rolling").await;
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
        // The one that stays is polled throughout: never a radar unregistered, never
        // an older run than before.
        let floor = registered(stays).await;
        let stop = Arc::new(AtomicBool::new(false));
        let watcher = watch_in_force(stays, stop.clone());
        let _ = feed.stream(stays).await;
        restarted.terminate();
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
        stop.store(true, Ordering::Relaxed);
        assert!(watcher.await.unwrap() > 0, "never polled");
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
#[ignore = "needs PostgreSQL: GRIDLOCK_TEST_POSTGRES=URL cargo test --release --test cluster -- --ignored"]
async fn both_backends_store_and_read_the_same() {
    use gridlock::domain::params::{Datum, ParamValues};
    use gridlock::registration::changes::{ChangeDetector, Comparison, Observed};
    use gridlock::registration::{initial_priors, register_network};
    use gridlock::storage::{RunInput, Store, Trigger};

    let db = TestDb::create("same").await;
    let scenario = Scenario::load(Path::new(SCENARIO)).unwrap();
    let out = scenario.run();
    let config = &scenario.config;
    let obs = out.observations(&config.network);
    let mut solution = register_network(
        &config.network,
        &obs,
        config.network.mode,
        None,
        &initial_priors(&config.network),
    );
    gridlock::registration::attach_residuals(&config.network, &obs, &mut solution);
    let with_residuals = solution.estimates.iter().filter(|e| e.residuals.is_some());
    assert!(with_residuals.count() >= 4, "{:?}", solution.estimates);
    // An aircraft named for its quality and one for its test, as a run stores them.
    use gridlock::registration::integrity::{ExcludedReference, Exclusion};
    solution.integrity.excluded = vec![
        ExcludedReference {
            target: "3C65AC".into(),
            reason: Exclusion::Quality,
            statistic: 5.0,
            threshold: 8.0,
            radars: 0,
            pairs: 212,
            indicator: Some(gridlock::domain::Indicator::Nacp),
        },
        ExcludedReference {
            target: "4CA123".into(),
            reason: Exclusion::Offset,
            statistic: 81.5,
            threshold: 32.2,
            radars: 3,
            pairs: 640,
            indicator: None,
        },
    ];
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
            // Run 3 shows B's range offset 12 combined sigmas off its run-1 baseline.
            let changes: Vec<Comparison> = (n == 2)
                .then(|| {
                    let only = |range_offset_m| ParamValues {
                        range_offset_m: Some(range_offset_m),
                        ..ParamValues::default()
                    };
                    let seen = |params, sigma, data_time| Observed {
                        radar: "B",
                        datum: Some(Datum::Absolute),
                        params,
                        sigma,
                        data_time,
                    };
                    let (base, base_sigma) = (only(1.5), only(2.0));
                    let (now, now_sigma) = (only(40.25), only(2.5));
                    let mut detector = ChangeDetector::new(5.0, 900.0);
                    detector.restore(1, 1, seen(&base, &base_sigma, None));
                    detector.observe(1, seen(&now, &now_sigma, Some(1.7e9)))
                })
                .into_iter()
                .collect();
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
                        changes: &changes,
                    },
                )
                .await
                .unwrap();
        }
        let r = store.reader();
        let mut history = Vec::new();
        for radar in &config.network.radars {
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
    assert!(read[0].1.contains("indicator: Some(Nacp)"), "{}", read[0].1);
}

/// The default lease's time to live.
const TTL: Duration = Duration::from_millis(2500);

/// How long a test waits for a failover before it fails: far beyond the lease, so a
/// slow machine never fails it; the times measured are printed and documented
/// (docs/OPERATIONS.md), not asserted.
const LONG: Duration = Duration::from_secs(30);

/// Runs stored under `epoch`.
async fn runs_of_epoch(db: &TestDb, epoch: i64) -> Vec<i64> {
    sqlx::query_scalar("SELECT id FROM runs WHERE epoch = $1 ORDER BY id")
        .bind(epoch)
        .fetch_all(&db.pool)
        .await
        .unwrap()
}

/// Two instances, `a` leading with a stored run, both fed.
async fn pair(db: &TestDb, a_url: &str) -> (Service, Service, i64) {
    let feed = Feed::new();
    let a = instance("a", a_url, 100_000.0);
    until_role(&a, "leader").await;
    let b = instance("b", &db.url, 100_000.0);
    until_role(&b, "follower").await;
    feed.send(&a).await;
    feed.send(&b).await;
    let first = run_now(&a).await.unwrap();
    (a, b, first)
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
#[ignore = "needs PostgreSQL: GRIDLOCK_TEST_POSTGRES=URL cargo test --release --test cluster -- --ignored"]
async fn a_frozen_leader_is_replaced_and_stores_nothing_when_it_resumes() {
    let db = TestDb::create("freeze").await;
    let (a, b, first) = pair(&db, &db.url).await;

    // Frozen with its sessions open: the lease expires by the database's clock.
    let frozen = Instant::now();
    a.freeze();
    // A run asked of the frozen leader: the kernel takes the request, the process
    // answers it only after it resumes.
    let asked = {
        let url = a.url("/api/v1/registration/run");
        tokio::spawn(async move {
            let r = reqwest::Client::new().post(url).send().await.ok()?;
            let status = r.status().as_u16();
            Some((status, r.json::<Value>().await.unwrap_or(Value::Null)))
        })
    };
    let took_over = within("b leads while a is frozen", LONG, async || {
        get(&b, "/api/v1/cluster")
            .await
            .is_some_and(|c| c["role"] == "leader")
    })
    .await;
    eprintln!("SIGSTOP: b leads {took_over:?} after the freeze");
    let second = run_now(&b).await.unwrap();
    // Frozen past the lease for a while longer, then resumed.
    tokio::time::sleep(
        TTL.saturating_sub(frozen.elapsed())
            .max(Duration::from_secs(1)),
    )
    .await;
    a.thaw();
    let resumed = Instant::now();
    until_role(&a, "follower").await;
    eprintln!(
        "SIGCONT: a says follower {:?} after resuming",
        resumed.elapsed()
    );
    // The run asked while frozen is refused (its epoch is fenced), never stored.
    let (status, body) = asked.await.unwrap().expect("a answers after resuming");
    assert_ne!(status, 200, "a stored a run after resuming: {body}");
    assert_eq!(
        runs_of_epoch(&db, 1).await,
        vec![first],
        "a's epoch stored nothing more"
    );
    assert_eq!(runs_of_epoch(&db, 2).await, vec![second]);
    check_stored(&db).await;
    // a now serves b's run.
    within("a serves b's run", Duration::from_secs(10), async || {
        serves_since(&a, second).await && cluster(&a).await["leader"] == "b"
    })
    .await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
#[ignore = "needs PostgreSQL: GRIDLOCK_TEST_POSTGRES=URL cargo test --release --test cluster -- --ignored"]
async fn a_leader_behind_a_black_hole_is_replaced() {
    let db = TestDb::create("blackhole").await;
    let host = db.url.split('@').nth(1).unwrap().split('/').next().unwrap();
    let proxy = Proxy::start(host.to_string()).await;
    let (a, b, first) = pair(&db, &db.url_via(proxy.port)).await;

    // Every packet between a and the database dropped, no connection closed.
    let cut = Instant::now();
    proxy.set(Link::BlackHole);
    let took_over = within("b leads while a is cut off", LONG, async || {
        get(&b, "/api/v1/cluster")
            .await
            .is_some_and(|c| c["role"] == "leader")
    })
    .await;
    // a stops leading by its own clock, without an answer from the database.
    within("a follows while cut off", LONG, async || {
        get(&a, "/api/v1/cluster")
            .await
            .is_some_and(|c| c["role"] == "follower")
    })
    .await;
    eprintln!(
        "black hole: b leads {took_over:?}, a follows {:?} after the cut",
        cut.elapsed()
    );
    let second = run_now(&b).await.unwrap();

    // The network heals: a stays a follower and serves b's runs.
    proxy.set(Link::Open);
    within("a serves b's run", Duration::from_secs(20), async || {
        serves_since(&a, second).await && cluster(&a).await["leader"] == "b"
    })
    .await;
    assert_eq!(cluster(&a).await["role"], "follower");
    assert_eq!(runs_of_epoch(&db, 1).await, vec![first]);
    check_stored(&db).await;
}
