//! The real service on 127.0.0.1 port 0 with a real SQLite file in a temporary folder:
//! streamed scenario over TCP and HTTP, biases against truth, history and runs,
//! restart on the same database, bad input answers, quality.

use std::sync::Arc;
use std::sync::atomic::{AtomicU64, Ordering};
use std::time::Duration;

use gridlock::config::Config;
use gridlock::runtime::Running;
use gridlock::simulate::{Scenario, SimOutput};
use serde_json::Value;
use tokio::io::{AsyncBufReadExt, AsyncWriteExt, BufReader};
use tokio::net::TcpStream;

mod common;
use common::{
    check_biases, config, get_json, post_references, run_now, spawn, taken, until, url,
    wait_for_plots,
};

fn scenario() -> Scenario {
    common::scenario("five-radar")
}

fn lines(out: &SimOutput, config: &Config, from: usize, to: usize) -> String {
    common::plots_ndjson(&out.plots[from..to], config)
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn streams_registers_stores_restarts_and_corrects() {
    let dir = tempfile::tempdir().unwrap();
    let db = dir.path().join("gridlock.db");
    let s = scenario();
    let out = s.run();
    let cfg = config(&db, &s.config);
    let r = spawn(cfg.clone()).await;
    let client = reqwest::Client::new();

    // Half the plots over TCP, half over HTTP (JSON array), references over HTTP.
    let half = out.plots.len() / 2;
    let mut tcp = TcpStream::connect(r.tcp_addr).await.unwrap();
    tcp.write_all(lines(&out, &cfg, 0, half).as_bytes())
        .await
        .unwrap();
    tcp.shutdown().await.unwrap();
    let array: Vec<Value> = out.plots[half..]
        .iter()
        .map(|p| serde_json::from_str(&p.to_json(&cfg.network)).unwrap())
        .collect();
    let resp = client
        .post(url(&r, "/api/v1/plots"))
        .json(&array)
        .send()
        .await
        .unwrap();
    assert_eq!(resp.status(), 202);
    let body: Value = resp.json().await.unwrap();
    assert_eq!(
        body["accepted"].as_u64().unwrap() as usize,
        out.plots.len() - half
    );
    post_references(&r, &out, &cfg).await;
    wait_for_plots(&r, out.plots.len() as u64).await;

    let run = run_now(&r).await;
    assert_eq!(run["run"]["accepted"], 5, "{run}");
    let biases: Value = get_json(&r, "/api/v1/biases").await;
    check_biases(&biases, &out);

    let history: Value = get_json(&r, "/api/v1/biases/E/history?limit=5").await;
    assert_eq!(history["history"].as_array().unwrap().len(), 1);
    let runs: Value = get_json(&r, "/api/v1/runs?limit=10").await;
    assert_eq!(runs["runs"].as_array().unwrap().len(), 1);

    // The registration removes the target splitting.
    let q: Value = get_json(&r, "/api/v1/quality").await;
    let raw = q["quality"]["raw_median_m"].as_f64().unwrap();
    let corrected = q["quality"]["corrected_median_m"].as_f64().unwrap();
    assert!(corrected * 3.0 < raw, "raw {raw} corrected {corrected}");

    let tracks: Value = get_json(&r, "/api/v1/tracks?detail=true").await;
    let list = tracks["tracks"].as_array().unwrap();
    assert!(!list.is_empty());
    assert!(
        list[0]["x_m"].is_number() && list[0]["vx_mps"].is_number() && list[0]["detail"].is_array()
    );
    let radars: Value = get_json(&r, "/api/v1/radars").await;
    assert_eq!(radars["radars"][0]["role"], "master");
    assert_eq!(
        radars["radars"][4]["registered_against"],
        biases["biases"][4]["reference"]
    );
    let in_force_b = biases["biases"][1]["params"].clone();

    // Prometheus scrape: per-radar counters, biases in force, quality.
    let metrics = client
        .get(url(&r, "/metrics"))
        .send()
        .await
        .unwrap()
        .text()
        .await
        .unwrap();
    let value = |prefix: &str| -> f64 {
        let line = metrics
            .lines()
            .find(|l| l.starts_with(prefix))
            .unwrap_or_else(|| panic!("{prefix} missing"));
        line.rsplit(' ').next().unwrap().parse().unwrap()
    };
    assert!(value("gridlock_plots_accepted_total{radar=\"E\"}") > 0.0);
    let b_range = value("gridlock_bias{radar=\"B\",parameter=\"range_offset_m\"}");
    assert_eq!(b_range, in_force_b["range_offset_m"].as_f64().unwrap());
    assert!(value("gridlock_bias_sigma{radar=\"B\",parameter=\"range_offset_m\"}") > 0.0);
    assert!(
        value("gridlock_split_distance_meters{kind=\"corrected\",statistic=\"median\"}")
            < value("gridlock_split_distance_meters{kind=\"raw\",statistic=\"median\"}")
    );
    assert_eq!(
        value("gridlock_registration_runs_total{outcome=\"completed\"}"),
        1.0
    );
    assert!(metrics.contains("# TYPE gridlock_buffer_plots gauge"));
    r.stop().await;

    // Restart on the same database: the same estimates at once, applied to the next plot.
    let r = spawn(cfg.clone()).await;
    let again: Value = get_json(&r, "/api/v1/biases").await;
    assert_eq!(again["biases"][1]["params"], in_force_b);
    let plot = out
        .plots
        .iter()
        .find(|p| p.radar == gridlock::domain::RadarIdx(1) && p.target.is_some())
        .unwrap();
    let resp = client
        .post(url(&r, "/api/v1/plots"))
        .header("content-type", "application/x-ndjson")
        .body(plot.to_json(&cfg.network))
        .send()
        .await
        .unwrap();
    assert_eq!(resp.status(), 202);
    wait_for_plots(&r, 1).await;
    let target = plot.target.as_deref().unwrap();
    let t: Value = get_json(&r, &format!("/api/v1/tracks/{target}")).await;
    let view = &t["detail"][0];
    let bias = gridlock::domain::params::NamedParams {
        range_offset_m: in_force_b["range_offset_m"].as_f64().unwrap(),
        azimuth_offset_deg: in_force_b["azimuth_offset_deg"].as_f64().unwrap(),
        site_east_m: in_force_b["site_east_m"].as_f64().unwrap(),
        site_north_m: in_force_b["site_north_m"].as_f64().unwrap(),
        range_gain: 0.0,
        time_offset_s: 0.0,
    }
    .to_internal();
    let expected = cfg.network.radars[1]
        .site
        .locate(&bias, plot.range_m, plot.azimuth_rad, 0.0)
        .unwrap()
        .position;
    assert!(
        (view["corrected"]["x_m"].as_f64().unwrap() - expected.x).abs() < 1e-6,
        "{t}"
    );
    assert!((view["corrected"]["y_m"].as_f64().unwrap() - expected.y).abs() < 1e-6);
    r.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn bad_input_gets_its_documented_answer_and_good_data_is_kept() {
    let dir = tempfile::tempdir().unwrap();
    let s = scenario();
    let mut cfg = config(&dir.path().join("g.db"), &s.config);
    cfg.server.body_limit_bytes = 4096;
    let r = spawn(cfg).await;
    let client = reqwest::Client::new();
    let good =
        r#"{"radar":"A","time":1700000000.0,"range_m":50000.0,"azimuth_deg":10.0,"target":"x"}"#;

    // A batch with one invalid plot: 422 naming index and field, nothing stored.
    let batch = format!(
        r#"[{good},{{"radar":"A","time":1700000001.0,"range_m":-5.0,"azimuth_deg":10.0}}]"#
    );
    let resp = client
        .post(url(&r, "/api/v1/plots"))
        .body(batch)
        .send()
        .await
        .unwrap();
    assert_eq!(resp.status(), 422);
    let v: Value = resp.json().await.unwrap();
    assert_eq!(
        (v["index"].as_u64(), v["field"].as_str()),
        (Some(1), Some("range_m"))
    );
    let cases = [
        (
            r#"[{"radar":"Q","time":1,"range_m":5,"azimuth_deg":1}]"#.to_string(),
            422,
        ),
        (
            r#"[{"radar":"A","time":1,"range_m":5,"azimuth_deg":360}]"#.to_string(),
            422,
        ),
        (r#"[{"radar":"A","time":1,"range_m":5}]"#.to_string(), 422),
        (r#"[1]"#.to_string(), 422),
        (r#"[{"radar":"A", "#.to_string(), 400),
        (format!("[{}]", vec![good; 100].join(",")), 413),
    ];
    for (body, status) in cases {
        let resp = client
            .post(url(&r, "/api/v1/plots"))
            .body(body.clone())
            .send()
            .await
            .unwrap();
        assert_eq!(resp.status(), status, "{body:.80}");
        let v: Value = resp.json().await.unwrap();
        assert!(v["error"].is_string());
        if status == 400 {
            assert!(v["error"].as_str().unwrap().contains("line 1"), "{v}");
        }
    }

    // TCP: an invalid line gets one error line, the rest is used.
    let long = format!(r#"{{"radar":"A","pad":"{}"}}"#, "x".repeat(70_000));
    let text = format!(
        "{good}\nnot json\n{long}\n{}\n",
        good.replace("1700000000.0", "1700000004.0")
    );
    let stream = TcpStream::connect(r.tcp_addr).await.unwrap();
    let (read, mut write) = stream.into_split();
    write.write_all(text.as_bytes()).await.unwrap();
    let mut reader = BufReader::new(read).lines();
    let e1: Value = serde_json::from_str(&reader.next_line().await.unwrap().unwrap()).unwrap();
    let e2: Value = serde_json::from_str(&reader.next_line().await.unwrap().unwrap()).unwrap();
    assert_eq!(
        (e1["line"].as_u64(), e2["line"].as_u64()),
        (Some(2), Some(3))
    );
    assert!(e2["error"].as_str().unwrap().contains("longer"));
    write.shutdown().await.unwrap();
    wait_for_plots(&r, 2).await;
    let radars: Value = get_json(&r, "/api/v1/radars").await;
    assert_eq!(
        radars["radars"][0]["plots_received"], 2,
        "only the two good TCP plots"
    );

    let metrics = client
        .get(url(&r, "/metrics"))
        .send()
        .await
        .unwrap()
        .text()
        .await
        .unwrap();
    for (radar, reason) in [
        ("A", "range_m"),
        ("A", "azimuth_deg"),
        ("unknown", "radar"),
        ("unknown", "syntax"),
        ("unknown", "body_too_large"),
        ("unknown", "line_too_long"),
    ] {
        let key =
            format!("gridlock_ingest_rejected_total{{radar=\"{radar}\",reason=\"{reason}\"}}");
        assert!(metrics.contains(&key), "{key} not counted:\n{metrics}");
    }
    let resp = client
        .get(url(&r, "/api/v1/biases/Z/history"))
        .send()
        .await
        .unwrap();
    assert_eq!(resp.status(), 404);
    assert_eq!(
        client
            .get(url(&r, "/healthz"))
            .send()
            .await
            .unwrap()
            .status(),
        200
    );
    assert_eq!(
        client
            .get(url(&r, "/readyz"))
            .send()
            .await
            .unwrap()
            .status(),
        200
    );
    r.stop().await;
}

/// Stalls the ingest consumer until released.
struct Stall(gridlock::pipeline::consumer::Hold);

impl Stall {
    async fn new(r: &Running) -> Stall {
        Stall(r.pipeline.hold().await.unwrap())
    }

    fn release(self) {
        drop(self.0);
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 4)]
async fn overload_answers_503_with_retry_after_and_loses_nothing_accepted() {
    let dir = tempfile::tempdir().unwrap();
    let s = scenario();
    let mut cfg = config(&dir.path().join("o.db"), &s.config);
    cfg.server.ingest_queue = 2;
    let r = spawn(cfg).await;
    let client = reqwest::Client::new();
    let body =
        r#"[{"radar":"A","time":1700000000.0,"range_m":50000.0,"azimuth_deg":10.0,"target":"x"}]"#;

    let stall = Stall::new(&r).await;
    let mut accepted = 0u64;
    let mut refused = None;
    for _ in 0..10 {
        let resp = client
            .post(url(&r, "/api/v1/plots"))
            .body(body)
            .send()
            .await
            .unwrap();
        if resp.status() == 202 {
            accepted += 1;
        } else {
            refused = Some(resp);
            break;
        }
    }
    let resp = refused.expect("a stalled queue of 2 must refuse within 10 batches");
    assert_eq!(resp.status(), 503);
    assert_eq!(resp.headers()["retry-after"], "1");
    assert!(accepted <= 3, "queue 2 plus one batch in the consumer");
    stall.release();
    wait_for_plots(&r, accepted).await;
    assert_eq!(taken(&r, 0).await, accepted);
    r.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 4)]
async fn a_stalled_service_stops_reading_tcp_and_loses_nothing() {
    let dir = tempfile::tempdir().unwrap();
    let s = scenario();
    let mut cfg = config(&dir.path().join("b.db"), &s.config);
    cfg.server.ingest_queue = 2;
    let r = spawn(cfg).await;
    let stall = Stall::new(&r).await;
    // 30 MB of plots: far more than the queue and every socket buffer can hold.
    let n = 300_000u64;
    let line = r#"{"radar":"A","time":1700000000.0,"range_m":50000.0,"azimuth_deg":10.0,"target":"x","altitude_m":10000.0,"track":12345}"#;
    let text: String = (0..n).map(|_| format!("{line}\n")).collect();
    let total = text.len() as u64;
    let mut tcp = TcpStream::connect(r.tcp_addr).await.unwrap();
    let written = Arc::new(AtomicU64::new(0));
    let writer = {
        let written = written.clone();
        tokio::spawn(async move {
            for chunk in text.as_bytes().chunks(64 * 1024) {
                tcp.write_all(chunk).await.unwrap();
                written.fetch_add(chunk.len() as u64, Ordering::Relaxed);
            }
            tcp.shutdown().await.unwrap();
        })
    };
    // The event: the writer's progress stops (50 polls without a byte more) and the
    // service holds what it read; without backpressure the writer would run to the end.
    // (bytes written, polls since the last byte, the writer done)
    let mut seen = (u64::MAX, 0);
    until(
        "the writer blocked",
        async || {
            let now = written.load(Ordering::Relaxed);
            seen = if now == seen.0 {
                (now, seen.1 + 1)
            } else {
                (now, 0)
            };
            (seen.0, seen.1, writer.is_finished())
        },
        |&(_, still, finished)| still >= 50 || finished,
    )
    .await;
    let blocked_at = written.load(Ordering::Relaxed);
    assert!(
        !writer.is_finished() && blocked_at < total / 2,
        "the stalled service kept reading: {blocked_at} of {total} bytes written"
    );
    stall.release();
    writer.await.unwrap();
    wait_for_plots(&r, n).await;
    assert_eq!(taken(&r, 0).await, n);
    r.stop().await;
}

/// Every documented operation is routed (not the fallback), every route of the API is
/// documented, and every schema reference resolves.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn openapi_document_covers_every_route() {
    let dir = tempfile::tempdir().unwrap();
    let s = scenario();
    let r = spawn(config(&dir.path().join("d.db"), &s.config)).await;
    let client = reqwest::Client::new();
    let doc: Value = get_json(&r, "/api/v1/openapi.json").await;
    assert!(doc["openapi"].as_str().unwrap().starts_with("3.1"));
    let paths = doc["paths"].as_object().unwrap();
    for expected in [
        "/",
        "/healthz",
        "/readyz",
        "/metrics",
        "/api/v1/openapi.json",
        "/api/v1/plots",
        "/api/v1/reference",
        "/api/v1/radars",
        "/api/v1/biases",
        "/api/v1/biases/{radar}/history",
        "/api/v1/registration/run",
        "/api/v1/runs",
        "/api/v1/tracks",
        "/api/v1/tracks/{target}",
        "/api/v1/tracks/stream",
        "/api/v1/quality",
        "/api/v1/stats",
    ] {
        assert!(paths.contains_key(expected), "{expected} undocumented");
    }
    for (path, ops) in paths {
        let concrete = path.replace("{radar}", "A").replace("{target}", "nobody");
        for (method, op) in ops.as_object().unwrap() {
            assert!(
                op["responses"].as_object().is_some_and(|m| !m.is_empty()),
                "{method} {path}"
            );
            let req = match method.as_str() {
                "get" => client.get(url(&r, &concrete)),
                "post" => client.post(url(&r, &concrete)).body("[]"),
                other => panic!("unexpected method {other}"),
            };
            let resp = req.send().await.unwrap();
            let status = resp.status();
            if path.ends_with("/stream") {
                assert_eq!(status, 200);
                continue;
            }
            let body = resp.text().await.unwrap();
            assert!(
                !body.contains("no such endpoint"),
                "{method} {path} is not routed"
            );
            let documented = op["responses"].as_object().unwrap();
            assert!(
                documented.contains_key(status.as_str()),
                "{method} {path}: {status} undocumented"
            );
        }
    }
    let text = doc.to_string();
    let schemas = doc["components"]["schemas"].as_object().unwrap();
    for reference in text.split("\"$ref\":\"#/components/schemas/").skip(1) {
        let name = &reference[..reference.find('"').unwrap()];
        assert!(schemas.contains_key(name), "unresolved schema {name}");
    }
    // And an undocumented path is the JSON fallback.
    let resp = client.get(url(&r, "/api/v2/nothing")).send().await.unwrap();
    assert_eq!(resp.status(), 404);
    r.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn silent_and_surplus_tcp_clients_are_closed() {
    let dir = tempfile::tempdir().unwrap();
    let s = scenario();
    let mut cfg = config(&dir.path().join("t.db"), &s.config);
    // Long enough that the first is still open when the second comes, whatever the
    // machine's load; the idle close is then waited for.
    cfg.server.tcp_idle_timeout_s = 3.0;
    cfg.server.tcp_max_connections = 1;
    let r = spawn(cfg).await;
    // The first sends one plot and then nothing.
    let mut first = TcpStream::connect(r.tcp_addr).await.unwrap();
    first
        .write_all(
            b"{\"radar\":\"A\",\"time\":1700000000.0,\"range_m\":50000.0,\"azimuth_deg\":10.0,\"target\":\"idle\"}\n",
        )
        .await
        .unwrap();
    until(
        "the service counts the first station",
        async || get_json(&r, "/api/v1/stats").await["tcp_connections"].clone(),
        |n| *n == 1,
    )
    .await;
    // A second station is told and closed.
    let second = TcpStream::connect(r.tcp_addr).await.unwrap();
    let mut lines = BufReader::new(second).lines();
    let reply: Value = serde_json::from_str(&lines.next_line().await.unwrap().unwrap()).unwrap();
    assert_eq!(reply["error"], "too many connections");
    assert!(lines.next_line().await.unwrap().is_none());
    // The first, silent, is closed by the idle timeout (read returns end of stream).
    let mut first = BufReader::new(first).lines();
    let end = tokio::time::timeout(Duration::from_secs(30), first.next_line())
        .await
        .unwrap();
    assert!(end.map(|l| l.is_none()).unwrap_or(true));
    // What it sent before falling silent is kept.
    wait_for_plots(&r, 1).await;
    assert_eq!(taken(&r, 0).await, 1);
    r.stop().await;
}

/// A database file deleted under the running service: readiness says so, a run fails
/// (503, counted) instead of being reported complete into a file nobody will open.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_deleted_database_is_not_ready_and_its_runs_fail() {
    let dir = tempfile::tempdir().unwrap();
    let db = dir.path().join("gone.db");
    let s = scenario();
    let r = spawn(config(&db, &s.config)).await;
    let client = reqwest::Client::new();
    let ready = client.get(url(&r, "/readyz")).send().await.unwrap();
    assert_eq!(ready.status(), 200);
    // A stored run first: its corrections are what must stay in force.
    let out = s.run();
    common::feed(&r, &out, &s.config).await;
    assert_eq!(run_now(&r).await["run"]["accepted"], 5);
    let stored = get_json(&r, "/api/v1/biases").await;
    for suffix in ["", "-wal", "-shm"] {
        let _ = std::fs::remove_file(format!("{}{suffix}", db.display()));
    }
    let ready = client.get(url(&r, "/readyz")).send().await.unwrap();
    assert_eq!(ready.status(), 503);
    assert!(ready.json::<Value>().await.unwrap()["error"].is_string());
    let run = client
        .post(url(&r, "/api/v1/registration/run"))
        .send()
        .await
        .unwrap();
    // Not stored: 503 with the reason, never a run id.
    assert_eq!(run.status(), 503);
    let said = run.json::<Value>().await.unwrap();
    assert!(
        said["error"]
            .as_str()
            .unwrap()
            .contains("gone or was replaced"),
        "{said}"
    );
    let metrics = common::metrics(&r).await;
    assert!(
        metrics.contains("gridlock_storage_write_failing 1"),
        "{metrics}"
    );
    assert!(
        metrics
            .lines()
            .any(|l| l == "gridlock_registration_runs_total{outcome=\"failed\"} 1"),
        "{metrics}"
    );
    assert_eq!(
        get_json(&r, "/api/v1/biases").await,
        stored,
        "the stored run's corrections stay in force"
    );
    r.stop().await;
}

/// Radars with primary channels (`config/scenarios/psr.toml`): PSR-only plots sent with
/// `detection`, each channel registered against its radar, stored, served by id, and
/// in force again after a restart.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn primary_channels_are_registered_stored_and_served() {
    let dir = tempfile::tempdir().unwrap();
    let db = dir.path().join("gridlock.db");
    let s = common::scenario("psr");
    let out = s.run();
    let cfg = config(&db, &s.config);
    let r = spawn(cfg.clone()).await;
    common::feed(&r, &out, &cfg).await;
    run_now(&r).await;
    // The issue's bound for the split sets (docs/ESTIMATOR.md: 20 runs, largest |z| 3.2).
    let biases = get_json(&r, "/api/v1/biases").await;
    common::check_biases_within(&biases, &out, 4.5);
    let ids: Vec<&str> = biases["biases"]
        .as_array()
        .unwrap()
        .iter()
        .map(|b| b["radar"].as_str().unwrap())
        .collect();
    assert_eq!(ids, ["A", "B", "C", "D", "E", "B/psr", "C/psr", "D/psr"]);
    let history = get_json(&r, "/api/v1/biases/C%2Fpsr/history?limit=5").await;
    let entry = &history["history"][0];
    assert_eq!(
        (entry["status"].as_str(), entry["reference"].as_str()),
        (Some("accepted"), Some("C"))
    );
    assert!(entry["params"]["range_gain"].is_f64(), "{entry}");
    r.stop().await;
    let r = spawn(cfg).await;
    assert_eq!(get_json(&r, "/api/v1/biases").await, biases);
    r.stop().await;
}
