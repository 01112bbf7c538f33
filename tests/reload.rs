//! Configuration reload: over the API and by SIGHUP to the real binary, a radar added and
//! a sigma changed take effect at once, and nothing buffered is lost; a reload that
//! removes a radar, or a broken file, is refused and changes nothing.

use gridlock::config::Config;
use serde_json::Value;

mod common;
use common::{config, get_json, spawn, start_binary, until, url};

fn two() -> String {
    gridlock::config::fixture::network_toml(&gridlock::config::fixture::plain(&["A", "B"]), "", "")
}

fn three() -> String {
    two().replace(
        "x_m = 90000.0\ny_m = 0.0\nrange_sigma_m = 50.0",
        "x_m = 90000.0\ny_m = 0.0\nrange_sigma_m = 75.0",
    ) + "[[radar]]\nid = \"C\"\nx_m = 0.0\ny_m = 90000.0\nrange_sigma_m = 40.0\nazimuth_sigma_deg = 0.05\n"
}

fn plots(radar: &str, n: usize) -> String {
    (0..n)
        .map(|i| {
            format!(
                "{{\"radar\":\"{radar}\",\"time\":{},\"range_m\":50000.0,\"azimuth_deg\":10.0}}\n",
                1.7e9 + i as f64
            )
        })
        .collect()
}

async fn post(base: &str, path: &str, body: String) -> (u16, Value) {
    let resp = reqwest::Client::new()
        .post(format!("{base}{path}"))
        .header("content-type", "application/x-ndjson")
        .body(body)
        .send()
        .await
        .unwrap();
    (
        resp.status().as_u16(),
        resp.json().await.unwrap_or(Value::Null),
    )
}

async fn get(base: &str, path: &str) -> Value {
    reqwest::get(format!("{base}{path}"))
        .await
        .unwrap()
        .json()
        .await
        .unwrap()
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn reload_over_the_api_keeps_the_buffer() {
    let dir = tempfile::tempdir().unwrap();
    let file = dir.path().join("gridlock.toml");
    std::fs::write(&file, two()).unwrap();
    let r = spawn(config(
        &dir.path().join("gridlock.db"),
        &Config::load(&file).unwrap(),
    ))
    .await;
    r.reloader.set_source(file.clone()).unwrap();
    let base = url(&r, "");
    assert_eq!(
        post(&base, "/api/v1/plots", plots("A", 30) + &plots("B", 20))
            .await
            .0,
        202
    );
    assert_eq!(
        post(&base, "/api/v1/plots", plots("C", 1)).await.0,
        422,
        "C is not known yet"
    );
    until("50 plots buffered", async || {
        get_json(&r, "/api/v1/stats").await["buffer_plots"] == 50
    })
    .await;

    std::fs::write(&file, three()).unwrap();
    let (status, body) = post(&base, "/api/v1/config/reload", String::new()).await;
    assert_eq!(status, 200, "{body}");
    assert_eq!(
        (
            body["reloaded"]["radars"].as_u64(),
            body["reloaded"]["added"].as_u64()
        ),
        (Some(3), Some(1))
    );
    let radars = get_json(&r, "/api/v1/radars").await;
    assert_eq!(radars["radars"].as_array().unwrap().len(), 3);
    assert_eq!(radars["radars"][1]["range_sigma_m"], 75.0);
    assert_eq!(
        radars["radars"][1]["plots_received"], 20,
        "counters survive"
    );
    assert_eq!(
        get_json(&r, "/api/v1/stats").await["buffer_plots"],
        50,
        "the buffer survives"
    );
    assert_eq!(post(&base, "/api/v1/plots", plots("C", 5)).await.0, 202);
    until("C's plots", async || {
        get_json(&r, "/api/v1/radars").await["radars"][2]["plots_received"] == 5
    })
    .await;
    assert_eq!(
        get_json(&r, "/api/v1/biases").await["biases"]
            .as_array()
            .unwrap()
            .len(),
        3
    );

    // Removing a radar, or a broken file: refused, nothing changes.
    std::fs::write(&file, two()).unwrap();
    let (status, body) = post(&base, "/api/v1/config/reload", String::new()).await;
    assert_eq!(status, 400, "{body}");
    assert!(
        body["error"].as_str().unwrap().contains("restart"),
        "{body}"
    );
    std::fs::write(&file, "[network]\nmaster = ").unwrap();
    assert_eq!(
        post(&base, "/api/v1/config/reload", String::new()).await.0,
        400
    );
    assert_eq!(
        get_json(&r, "/api/v1/radars").await["radars"]
            .as_array()
            .unwrap()
            .len(),
        3
    );
    assert_eq!(get_json(&r, "/api/v1/stats").await["buffer_plots"], 55);
    r.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn sighup_reloads_the_running_binary() {
    let dir = tempfile::tempdir().unwrap();
    let file = dir.path().join("gridlock.toml");
    std::fs::write(&file, two()).unwrap();
    let s = start_binary(&file, &dir.path().join("gridlock.db"));
    let base = format!("http://{}", s.http);
    assert_eq!(post(&base, "/api/v1/plots", plots("B", 12)).await.0, 202);
    until("12 plots", async || {
        get(&base, "/api/v1/stats").await["buffer_plots"] == 12
    })
    .await;
    std::fs::write(&file, three()).unwrap();
    let pid = s.child.id().to_string();
    assert!(
        std::process::Command::new("kill")
            .args(["-HUP", &pid])
            .status()
            .unwrap()
            .success()
    );
    until("radar C", async || {
        get(&base, "/api/v1/radars").await["radars"]
            .as_array()
            .unwrap()
            .len()
            == 3
    })
    .await;
    assert_eq!(
        get(&base, "/api/v1/radars").await["radars"][1]["range_sigma_m"],
        75.0
    );
    assert_eq!(get(&base, "/api/v1/stats").await["buffer_plots"], 12);
    assert_eq!(post(&base, "/api/v1/plots", plots("C", 3)).await.0, 202);
    until("15 plots", async || {
        get(&base, "/api/v1/stats").await["buffer_plots"] == 15
    })
    .await;
}
