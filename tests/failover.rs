//! Faults of a redundant deployment that leave sessions open: the leader frozen
//! (SIGSTOP) and cut off behind a black hole; and a PostgreSQL that refuses writes (a
//! full tablespace). The lease is judged by the database's clock: a follower leads within
//! 2 x the lease's time to live (2.5 s by default) of the leader's last renewal, and a
//! leader that resumes stores nothing under its old epoch. Skipped, saying so, without
//! `GRIDLOCK_TEST_POSTGRES` (as tests/cluster.rs).

use std::time::{Duration, Instant};

use serde_json::Value;

mod common;
use common::Service;
use common::postgres::*;

/// The default lease's time to live.
const TTL: Duration = Duration::from_millis(2500);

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
async fn a_frozen_leader_is_replaced_and_stores_nothing_when_it_resumes() {
    let Some(db) = TestDb::create("freeze").await else {
        return;
    };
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
    let took_over = within("b leads while a is frozen", 2 * TTL, async || {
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
async fn a_leader_behind_a_black_hole_is_replaced() {
    let Some(db) = TestDb::create("blackhole").await else {
        return;
    };
    let host = db.url.split('@').nth(1).unwrap().split('/').next().unwrap();
    let proxy = Proxy::start(host.to_string()).await;
    let (a, b, first) = pair(&db, &db.url_via(proxy.port)).await;

    // Every packet between a and the database dropped, no connection closed.
    let cut = Instant::now();
    proxy.set(Link::BlackHole);
    let took_over = within("b leads while a is cut off", 2 * TTL, async || {
        get(&b, "/api/v1/cluster")
            .await
            .is_some_and(|c| c["role"] == "leader")
    })
    .await;
    // a stops leading by its own clock, without an answer from the database.
    within("a follows while cut off", 2 * TTL, async || {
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

/// Every write to these tables refused as a full tablespace refuses it.
async fn refuse_writes(db: &TestDb, refuse: bool) {
    let statements: &[&str] = if refuse {
        &[
            "CREATE FUNCTION full_disk() RETURNS trigger LANGUAGE plpgsql AS $$
             BEGIN RAISE EXCEPTION 'could not extend file: No space left on device'
                 USING ERRCODE = 'disk_full'; END $$",
            "CREATE TRIGGER full_runs BEFORE INSERT ON runs FOR EACH ROW EXECUTE FUNCTION full_disk()",
            "CREATE TRIGGER full_probe BEFORE INSERT OR UPDATE ON write_probe FOR EACH ROW EXECUTE FUNCTION full_disk()",
        ]
    } else {
        &["DROP FUNCTION full_disk() CASCADE"]
    };
    for s in statements {
        sqlx::query(s).execute(&db.pool).await.unwrap();
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_database_that_refuses_writes_is_not_ready_and_recovers() {
    let Some(db) = TestDb::create("diskfull").await else {
        return;
    };
    let feed = Feed::new();
    let a = instance("a", &db.url, 100_000.0);
    until_role(&a, "leader").await;
    feed.send(&a).await;
    let first = run_now(&a).await.unwrap();

    refuse_writes(&db, true).await;
    let (status, body) = run_now(&a).await.unwrap_err();
    assert_eq!(status, 503, "{body}");
    let said = body["error"].as_str().unwrap();
    assert!(
        said.contains("could not be stored") && said.contains("No space left"),
        "{said}"
    );
    let ready = reqwest::get(a.url("/readyz")).await.unwrap();
    assert_eq!(ready.status(), 503);
    let metrics = a.metrics().await;
    assert!(
        metrics.contains("gridlock_storage_write_failing 1"),
        "{metrics}"
    );
    assert!(
        serves_since(&a, first).await,
        "the last stored run stays in force"
    );
    assert_eq!(in_force(&a).await.unwrap(), vec![Some(first); RADARS]);

    // Writes taken again: ready within seconds, a new run stored and in force.
    refuse_writes(&db, false).await;
    within("ready again", Duration::from_secs(20), async || {
        reqwest::get(a.url("/readyz"))
            .await
            .is_ok_and(|r| r.status() == 200)
    })
    .await;
    within(
        "a recovery run in force",
        Duration::from_secs(20),
        async || serves_since(&a, first + 1).await,
    )
    .await;
    assert!(run_now(&a).await.is_ok());
    check_stored(&db).await;
}
