//! Durability on a full disk (SQLite; PostgreSQL refusing writes is
//! tests/durability_postgres.rs): the real binary on a small tmpfs that is then filled.
//! A run answered with a run id is in the file (a restart serves it); a run that could
//! not be stored is answered 503 with the reason, readiness is 503 while writes
//! fail, the corrections of the last stored run stay in force, and once space is freed
//! the store recovers by itself, without a restart. Skipped, saying so, where a tmpfs
//! cannot be mounted (not root, or no mount namespace rights).

use std::io::Write;
use std::path::{Path, PathBuf};
use std::process::Command;

use serde_json::Value;

mod common;
use common::{Service, feed_binary, start_binary, until};

const SCENARIO: &str = "config/scenarios/five-radar.toml";

/// A tmpfs mounted on a fresh folder, unmounted when dropped.
struct Tmpfs {
    dir: tempfile::TempDir,
}

impl Tmpfs {
    fn mount(size: &str) -> Option<Tmpfs> {
        let dir = tempfile::tempdir().ok()?;
        let ok = Command::new("mount")
            .args(["-t", "tmpfs", "-o", &format!("size={size}"), "tmpfs"])
            .arg(dir.path())
            .status()
            .is_ok_and(|s| s.success());
        ok.then_some(Tmpfs { dir })
    }

    fn path(&self) -> &Path {
        self.dir.path()
    }
}

impl Drop for Tmpfs {
    fn drop(&mut self) {
        let _ = Command::new("umount").arg(self.dir.path()).status();
    }
}

/// Fills the file system holding `dir` to the last byte.
fn fill(dir: &Path) -> PathBuf {
    let filler = dir.join("filler");
    let mut f = std::fs::File::create(&filler).unwrap();
    let chunk = vec![0u8; 4096];
    while f.write_all(&chunk).is_ok() {}
    let _ = f.sync_all();
    filler
}

/// POSTs a run: the status and the body.
async fn run(s: &Service) -> (u16, Value) {
    let r = reqwest::Client::new()
        .post(s.url("/api/v1/registration/run"))
        .send()
        .await
        .unwrap();
    let status = r.status().as_u16();
    (status, r.json().await.unwrap())
}

/// Each radar's run id in force.
async fn in_force(s: &Service) -> Vec<Value> {
    s.get("/api/v1/biases").await.1["biases"]
        .as_array()
        .unwrap()
        .iter()
        .map(|b| b["run_id"].clone())
        .collect()
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_full_disk_loses_no_acknowledged_run_and_storage_recovers_by_itself() {
    let Some(fs) = Tmpfs::mount("6m") else {
        eprintln!(
            "skipped: cannot mount a tmpfs here (needs root); the full-disk test did not run"
        );
        return;
    };
    let db = fs.path().join("gridlock.db");
    let mut s = start_binary(Path::new(SCENARIO), &db);
    feed_binary(&s, Path::new(SCENARIO)).await;
    let (status, first) = run(&s).await;
    assert_eq!(status, 200, "{first}");
    let mut acknowledged = vec![first["run"]["run_id"].as_i64().unwrap()];
    assert_eq!(s.get("/readyz").await.0, 200);

    // The disk fills: runs go on until one cannot be stored (a WAL with room left may
    // take a few first). Every run answered 200 must be in the file.
    let filler = fill(fs.path());
    let mut refused = None;
    for _ in 0..40 {
        let (status, body) = run(&s).await;
        match status {
            200 => acknowledged.push(body["run"]["run_id"].as_i64().unwrap()),
            503 => {
                refused = Some(body);
                break;
            }
            other => panic!("a run on a full disk answered {other}: {body}"),
        }
    }
    let refused = refused.expect("no run failed on a full disk");
    let said = refused["error"].as_str().unwrap();
    assert!(
        said.contains("could not be stored") && said.contains("full"),
        "the reason is said: {said}"
    );
    let last = *acknowledged.last().unwrap();
    // Readiness says so, with the reason, and the corrections in force are the last
    // stored run's.
    let (ready, body) = s.get("/readyz").await;
    assert_eq!(ready, 503, "{body}");
    assert!(
        body["error"].as_str().unwrap().contains("last write"),
        "{body}"
    );
    for run_id in in_force(&s).await {
        assert_eq!(
            run_id, last,
            "the estimate in force is the last stored run's"
        );
    }
    let metrics = s.metrics().await;
    assert!(
        metrics.contains("gridlock_storage_write_failing 1"),
        "{metrics}"
    );
    // Still failing while the disk stays full: the retry stores nothing.
    let (status, _) = run(&s).await;
    assert_eq!(status, 503);

    // Space returns: the store recovers by itself (a probe every 2 s, then a run), with
    // no restart, and answers runs again.
    std::fs::remove_file(&filler).unwrap();
    until(
        "ready again after space returned",
        async || s.get("/readyz").await,
        |r| r.0 == 200,
    )
    .await;
    until(
        "the recovery run is in force",
        async || in_force(&s).await,
        |runs| runs.iter().all(|r| r.as_i64() > Some(last)),
    )
    .await;
    let (status, body) = run(&s).await;
    assert_eq!(status, 200, "{body}");
    let newest = body["run"]["run_id"].as_i64().unwrap();
    acknowledged.push(newest);

    // A restart serves the newest acknowledged run, and every acknowledged run is there.
    s.terminate();
    let s = start_binary(Path::new(SCENARIO), &db);
    for run_id in in_force(&s).await {
        assert_eq!(
            run_id, newest,
            "a restart serves the newest acknowledged run"
        );
    }
    let (_, runs) = s.get("/api/v1/runs?limit=1000").await;
    let stored: Vec<i64> = runs["runs"]
        .as_array()
        .unwrap()
        .iter()
        .map(|r| r["run_id"].as_i64().unwrap())
        .collect();
    for id in &acknowledged {
        assert!(
            stored.contains(id),
            "acknowledged run {id} lost: {stored:?}"
        );
    }
}

/// Two instances started on one SQLite file (a mistake the file cannot prevent): the
/// later takes the next epoch, and the earlier one's runs are fenced at their commit:
/// refused whole, answered 409 (it is not the one that stores runs) and counted as
/// failed; nothing of them is stored.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_earlier_of_two_instances_on_one_file_is_fenced() {
    let dir = tempfile::tempdir().unwrap();
    let s =
        gridlock::simulate::Scenario::load(Path::new("config/scenarios/two-radar.toml")).unwrap();
    let cfg = common::config(&dir.path().join("shared.db"), &s.config);
    let earlier = common::spawn(cfg.clone()).await;
    let later = common::spawn(cfg.clone()).await;
    let out = s.run();
    common::feed(&earlier, &out, &cfg).await;
    let resp = reqwest::Client::new()
        .post(common::url(&earlier, "/api/v1/registration/run"))
        .send()
        .await
        .unwrap();
    let status = resp.status().as_u16();
    let body: serde_json::Value = resp.json().await.unwrap();
    assert_eq!(status, 409, "{body}");
    assert!(
        body["error"].as_str().unwrap().contains("follower"),
        "{body}"
    );
    assert!(
        common::metrics(&earlier)
            .await
            .contains(r#"gridlock_registration_runs_total{outcome="failed"} 1"#)
    );
    let runs = common::get_json(&later, "/api/v1/runs").await;
    assert_eq!(runs["runs"], serde_json::json!([]), "{runs}");
    // The later one stores its runs.
    common::feed(&later, &out, &cfg).await;
    assert_eq!(common::run_now(&later).await["run"]["run_id"], 1);
    earlier.stop().await;
    later.stop().await;
}
