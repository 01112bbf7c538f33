//! Crash safety: the real binary is killed with SIGKILL during ingest and during a
//! registration run, then restarted on the same database. Whenever the kill lands, the
//! database opens, the last committed estimates are served at once, and every stored run
//! is whole (one result per radar): a half-written run never appears.

use std::path::Path;

use gridlock::simulate::Scenario;
use serde_json::Value;
use tokio::io::AsyncWriteExt;

mod common;
use common::{Service, start_binary, until};

fn start(db: &Path) -> Service {
    start_binary(Path::new("config/scenarios/five-radar.toml"), db)
}

/// Every stored run has exactly one result per radar.
async fn assert_runs_whole(s: &Service) -> usize {
    let runs = s.get("/api/v1/runs?limit=1000").await.1;
    let runs = runs["runs"].as_array().unwrap().clone();
    for radar in ["A", "B", "C", "D", "E"] {
        let h = s
            .get(&format!("/api/v1/biases/{radar}/history?limit=1000"))
            .await
            .1;
        let ids: Vec<i64> = h["history"]
            .as_array()
            .unwrap()
            .iter()
            .map(|e| e["run_id"].as_i64().unwrap())
            .collect();
        for run in &runs {
            let id = run["run_id"].as_i64().unwrap();
            assert_eq!(
                ids.iter().filter(|x| **x == id).count(),
                1,
                "run {id} lacks radar {radar}"
            );
        }
    }
    runs.len()
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn sigkill_during_ingest_and_registration_leaves_a_consistent_database() {
    let dir = tempfile::tempdir().unwrap();
    let db = dir.path().join("crash.db");
    let scenario = Scenario::load(Path::new("config/scenarios/five-radar.toml")).unwrap();
    let out = scenario.run();
    let config = &scenario.config;
    let text: String = common::plots_ndjson(&out.plots, config);
    let refs: String = common::references_ndjson(&out.references, config);
    let client = reqwest::Client::new();

    // A first committed run.
    let mut s = start(&db);
    let mut tcp = tokio::net::TcpStream::connect(&s.tcp).await.unwrap();
    tcp.write_all(text.as_bytes()).await.unwrap();
    tcp.shutdown().await.unwrap();
    let resp = client
        .post(format!("http://{}/api/v1/reference", s.http))
        .header("content-type", "application/x-ndjson")
        .body(refs.clone())
        .send()
        .await
        .unwrap();
    assert_eq!(resp.status(), 202);
    until(
        "every plot consumed",
        async || s.get("/api/v1/stats").await.1,
        |st| {
            st["plots_accepted"].as_u64() == Some(out.plots.len() as u64)
                && st["ingest_queue_depth"] == 0
        },
    )
    .await;
    let run: Value = client
        .post(format!("http://{}/api/v1/registration/run", s.http))
        .send()
        .await
        .unwrap()
        .json()
        .await
        .unwrap();
    assert_eq!(run["run"]["accepted"], 5);
    let committed = s.get("/api/v1/biases").await.1;

    // Kill during ingest: plots are streaming in when SIGKILL lands.
    let mut tcp = tokio::net::TcpStream::connect(&s.tcp).await.unwrap();
    tcp.write_all(text.as_bytes()).await.unwrap();
    s.child.kill().unwrap();
    s.child.wait().unwrap();
    drop(tcp);

    let mut s = start(&db);
    assert_eq!(
        s.get("/api/v1/biases").await.1["biases"],
        committed["biases"],
        "served at once after restart"
    );
    assert_eq!(assert_runs_whole(&s).await, 1);

    // Kill during a registration run: the run may or may not have committed, but it is
    // never half there, and what is served is a whole accepted run.
    let mut tcp = tokio::net::TcpStream::connect(&s.tcp).await.unwrap();
    tcp.write_all(text.as_bytes()).await.unwrap();
    tcp.shutdown().await.unwrap();
    client
        .post(format!("http://{}/api/v1/reference", s.http))
        .header("content-type", "application/x-ndjson")
        .body(refs)
        .send()
        .await
        .unwrap();
    let finished = s.sigkill_during_a_run().await;
    assert!(
        finished.iter().all(|(status, _)| *status == 200),
        "{finished:?}"
    );

    let mut s = start(&db);
    // The run killed in flight may or may not have committed; every one before did.
    let runs = assert_runs_whole(&s).await;
    let before = 1 + finished.len();
    assert!((before..=before + 1).contains(&runs), "{runs} runs");
    let biases = s.get("/api/v1/biases").await.1;
    for b in biases["biases"].as_array().unwrap() {
        assert_eq!(b["in_force"], true);
        assert_eq!(b["status"], "accepted");
    }
    s.child.kill().unwrap();
    s.child.wait().unwrap();
}
