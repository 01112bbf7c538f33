//! The edges of the HTTP API and the service's tasks: every error is JSON (bad query
//! strings, wrong methods, unknown paths), media types are case-insensitive, HEAD works
//! where GET does (with tokens too), event streams end at shutdown, new references
//! alone start a periodic run, and no bias is published before there is an estimate.

use gridlock::config::{Config, fixture};
use reqwest::StatusCode;
use serde_json::Value;

mod common;
use common::{config, get_json, spawn, until, url, wait_for_plots};

fn base(dir: &tempfile::TempDir, rest: &str) -> Config {
    let c = Config::from_toml(&fixture::network_toml(
        &fixture::plain(&["A", "B"]),
        "",
        rest,
    ))
    .unwrap();
    config(&dir.path().join("gridlock.db"), &c)
}

async fn json_error(resp: reqwest::Response, status: StatusCode) -> Value {
    assert_eq!(resp.status(), status);
    assert!(
        resp.headers()[reqwest::header::CONTENT_TYPE]
            .to_str()
            .unwrap()
            .starts_with("application/json")
    );
    let body: Value = resp.json().await.unwrap();
    assert!(body["error"].is_string(), "{body}");
    body
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn every_error_is_json() {
    let dir = tempfile::tempdir().unwrap();
    let r = spawn(base(&dir, "")).await;
    let client = reqwest::Client::new();
    let get = |path: &str| client.get(url(&r, path)).send();
    let body = json_error(
        get("/api/v1/runs?limit=abc").await.unwrap(),
        StatusCode::BAD_REQUEST,
    )
    .await;
    assert!(body["error"].as_str().unwrap().contains("limit"), "{body}");
    json_error(
        get("/api/v1/tracks?detail=maybe").await.unwrap(),
        StatusCode::BAD_REQUEST,
    )
    .await;
    json_error(
        get("/api/v1/biases/A/history?limit=-").await.unwrap(),
        StatusCode::BAD_REQUEST,
    )
    .await;
    json_error(get("/api/v1/nothing").await.unwrap(), StatusCode::NOT_FOUND).await;
    json_error(
        client
            .delete(url(&r, "/api/v1/biases"))
            .send()
            .await
            .unwrap(),
        StatusCode::METHOD_NOT_ALLOWED,
    )
    .await;
    json_error(
        client.get(url(&r, "/api/v1/plots")).send().await.unwrap(),
        StatusCode::METHOD_NOT_ALLOWED,
    )
    .await;
    r.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn media_types_are_case_insensitive() {
    let dir = tempfile::tempdir().unwrap();
    let r = spawn(base(&dir, "")).await;
    let body = "{\"radar\":\"A\",\"time\":1700000000.0,\"range_m\":50000.0,\"azimuth_deg\":10.0}\n\
                {\"radar\":\"B\",\"time\":1700000000.0,\"range_m\":50000.0,\"azimuth_deg\":10.0}\n";
    let resp = reqwest::Client::new()
        .post(url(&r, "/api/v1/plots"))
        .header("content-type", "Application/X-NDJSON; charset=UTF-8")
        .body(body)
        .send()
        .await
        .unwrap();
    assert_eq!(resp.status(), 202);
    assert_eq!(resp.json::<Value>().await.unwrap()["accepted"], 2);
    r.stop().await;
}

/// HEAD answers as GET does, body aside: with reads open, and with `operator_reads`
/// (every read but the page, health and the API document needs an operator's token:
/// 401 without it, 200 with it, for HEAD as for GET).
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn head_works_where_get_does() {
    const TOKEN: &str = "operator-0123456789";
    let open = ["/", "/healthz", "/readyz", "/api/v1/openapi.json"];
    let reads = [
        "/api/v1/biases",
        "/api/v1/radars",
        "/api/v1/stats",
        "/metrics",
    ];
    for operator_reads in [false, true] {
        let dir = tempfile::tempdir().unwrap();
        let r = spawn(base(
            &dir,
            &format!(
                "[auth]\noperator_reads = {operator_reads}\n\
                 [[auth.operator]]\nname = \"ops\"\ntoken = \"{TOKEN}\"\n"
            ),
        ))
        .await;
        let client = reqwest::Client::new();
        for path in open.iter().chain(&reads) {
            for token in [None, Some(TOKEN)] {
                let with = |req: reqwest::RequestBuilder| match token {
                    Some(t) => req.bearer_auth(t),
                    None => req,
                };
                let get = with(client.get(url(&r, path))).send().await.unwrap();
                let head = with(client.head(url(&r, path))).send().await.unwrap();
                let expected = if operator_reads && token.is_none() && reads.contains(path) {
                    StatusCode::UNAUTHORIZED
                } else {
                    StatusCode::OK
                };
                let what = format!("{path} operator_reads={operator_reads} token={token:?}");
                assert_eq!(get.status(), expected, "GET {what}");
                assert_eq!(head.status(), expected, "HEAD {what}");
                assert!(
                    !get.bytes().await.unwrap().is_empty(),
                    "GET {what} has a body"
                );
                assert!(
                    head.bytes().await.unwrap().is_empty(),
                    "HEAD {what} has no body"
                );
            }
        }
        r.stop().await;
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn event_streams_end_at_shutdown() {
    let dir = tempfile::tempdir().unwrap();
    let mut cfg = base(&dir, "");
    // Far longer than the waits below: a stream that held the drain would exceed them.
    cfg.server.shutdown_timeout_s = 600.0;
    let r = spawn(cfg).await;
    let resp = reqwest::get(url(&r, "/api/v1/tracks/stream"))
        .await
        .unwrap();
    assert_eq!(resp.status(), 200);
    let reader = tokio::spawn(async move {
        let mut resp = resp;
        while let Ok(Some(_)) = resp.chunk().await {}
    });
    tokio::time::timeout(std::time::Duration::from_secs(60), r.stop())
        .await
        .expect("stop within its drain, not at the deadline");
    tokio::time::timeout(std::time::Duration::from_secs(60), reader)
        .await
        .expect("the stream ended")
        .unwrap();
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn new_references_alone_start_a_periodic_run() {
    let dir = tempfile::tempdir().unwrap();
    let mut cfg = base(&dir, "");
    cfg.network.registration.interval_s = 0.1;
    let r = spawn(cfg).await;
    let client = reqwest::Client::new();
    let plots: String = (0..50)
        .map(|i| {
            format!(
                "{{\"radar\":\"A\",\"time\":{},\"range_m\":50000.0,\"azimuth_deg\":10.0,\"target\":\"x\"}}\n",
                1.7e9 + i as f64
            )
        })
        .collect();
    let post = |path: &'static str, body: String| {
        client
            .post(url(&r, path))
            .header("content-type", "application/x-ndjson")
            .body(body)
            .send()
    };
    assert_eq!(post("/api/v1/plots", plots).await.unwrap().status(), 202);
    wait_for_plots(&r, 50).await;
    let runs = async || {
        get_json(&r, "/api/v1/runs").await["runs"]
            .as_array()
            .unwrap()
            .len()
    };
    until(
        "a periodic run on the plots",
        async || runs().await,
        |n| *n == 1,
    )
    .await;
    let refs: String = (0..10)
        .map(|i| {
            format!(
                "{{\"time\":{},\"target\":\"x\",\"x_m\":1000.0,\"y_m\":2000.0,\"sigma_m\":10.0}}\n",
                1.7e9 + i as f64
            )
        })
        .collect();
    assert_eq!(post("/api/v1/reference", refs).await.unwrap().status(), 202);
    until(
        "a periodic run on the references",
        async || runs().await,
        |n| *n == 2,
    )
    .await;
    r.stop().await;
}

/// No `gridlock_bias` series before a run has an estimate in force, and one per
/// estimated parameter once it has (the negative control: the same check would pass on
/// a service that never exported biases).
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn no_bias_is_published_before_an_estimate() {
    let dir = tempfile::tempdir().unwrap();
    let s =
        gridlock::simulate::Scenario::load(std::path::Path::new("config/scenarios/two-radar.toml"))
            .unwrap();
    let r = spawn(config(&dir.path().join("gridlock.db"), &s.config)).await;
    let biases = |text: &str| {
        text.lines()
            .filter(|l| l.starts_with("gridlock_bias{"))
            .count()
    };
    let text = common::metrics(&r).await;
    assert_eq!(
        biases(&text),
        0,
        "a bias without an estimate in force:\n{text}"
    );
    let out = s.run();
    common::feed(&r, &out, &s.config).await;
    let run = common::run_now(&r).await;
    // The master has no references: uncalibrated, no values; B is registered against it.
    assert_eq!(run["run"]["accepted"], 1, "{run}");
    let text = common::metrics(&r).await;
    // B's four parameters, and nothing for the master.
    assert_eq!(biases(&text), 4, "{text}");
    assert!(!text.contains(r#"gridlock_bias{radar="A""#), "{text}");
    r.stop().await;
}
