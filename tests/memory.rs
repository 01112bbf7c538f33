//! The memory one request can cost, against the real server: a body at the size limit
//! whose items are not plots is refused at its first item, without first holding a
//! reference to every element (a 16 MiB `[0,0,…]` used to cost ~140 MB while parsed).
//! Alone in its binary: the peak resident size it reads is the process's.

use gridlock::config::{Config, fixture};

mod common;
use common::{config, spawn, url};

/// Peak resident set size of this process so far, bytes.
fn peak_rss() -> u64 {
    let status = std::fs::read_to_string("/proc/self/status").unwrap();
    let line = status.lines().find(|l| l.starts_with("VmHWM:")).unwrap();
    let kib: u64 = line.split_whitespace().nth(1).unwrap().parse().unwrap();
    kib * 1024
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_body_at_the_limit_costs_about_its_size() {
    let dir = tempfile::tempdir().unwrap();
    let base = Config::from_toml(&fixture::network_toml(&fixture::plain(&["A"]), "", "")).unwrap();
    let limit = base.server.body_limit_bytes;
    let r = spawn(config(&dir.path().join("gridlock.db"), &base)).await;
    let mut body = String::with_capacity(limit);
    body.push('[');
    while body.len() + 3 < limit {
        body.push_str("0,");
    }
    body.push_str("0]");
    let before = peak_rss();
    let resp = reqwest::Client::new()
        .post(url(&r, "/api/v1/plots"))
        .header("content-type", "application/json")
        .body(body)
        .send()
        .await
        .unwrap();
    assert_eq!(resp.status(), 422);
    let v: serde_json::Value = resp.json().await.unwrap();
    assert_eq!(v["index"], 0, "{v}");
    let grown = peak_rss().saturating_sub(before);
    eprintln!("peak resident size grew by {} MiB", grown >> 20);
    // The client's copy is counted before; the server's copy of the body, and little
    // more (measured +17 MiB for 16 MiB, docs/API.md): at most 1.5 times its size.
    assert!(
        grown < limit as u64 * 3 / 2,
        "peak grew by {} MB for a {} MB body",
        grown >> 20,
        limit >> 20
    );
}
