//! A PostgreSQL that refuses writes (a full tablespace): runs answered 503 with the
//! reason, readiness 503, the last stored run in force, recovery by itself.
//! `#[ignore]`d: it needs `GRIDLOCK_TEST_POSTGRES` (as tests/cluster.rs, which has the
//! frozen and the black-holed leader); `.ci/run` runs it.

use std::time::Duration;

mod common;
use common::postgres::*;

/// Every write to these tables refused as a full tablespace refuses it.
async fn refuse_writes(db: &TestDb, refuse: bool) {
    let statements: &[&'static str] = if refuse {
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
        sqlx::query(*s).execute(&db.pool).await.unwrap();
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
#[ignore = "needs PostgreSQL: GRIDLOCK_TEST_POSTGRES=URL cargo test --release --test durability_postgres -- --ignored"]
async fn a_database_that_refuses_writes_is_not_ready_and_recovers() {
    let db = TestDb::create("diskfull").await;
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
