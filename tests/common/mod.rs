//! Helpers shared by the integration tests: the real service on 127.0.0.1 port 0 with
//! a fresh SQLite file, JSON GETs, waiting for ingest, checking biases against truth.
#![allow(dead_code)]

use std::path::Path;
use std::time::Duration;

use gridlock::config::Config;
use gridlock::service::{Listeners, Running, start};
use gridlock::simulate::SimOutput;
use serde_json::Value;
use tokio::net::TcpListener;

pub fn config(db: &Path, base: &Config) -> Config {
    let mut c = base.clone();
    c.server.database = format!("sqlite://{}", db.display());
    // Runs are triggered by the tests.
    c.registration.interval_s = 3600.0;
    c
}

pub async fn spawn(config: Config) -> Running {
    spawn_with(config, Vec::new(), None).await
}

/// With ASTERIX listeners too.
pub async fn spawn_with(
    config: Config,
    asterix_udp: Vec<tokio::net::UdpSocket>,
    asterix_tcp: Option<TcpListener>,
) -> Running {
    let listeners = Listeners {
        http: TcpListener::bind("127.0.0.1:0").await.unwrap(),
        tcp: TcpListener::bind("127.0.0.1:0").await.unwrap(),
        asterix_udp,
        asterix_tcp,
    };
    start(config, listeners).await.unwrap()
}

pub fn url(r: &Running, path: &str) -> String {
    format!("http://{}{path}", r.http_addr)
}

pub async fn get_json(r: &Running, path: &str) -> Value {
    reqwest::get(url(r, path))
        .await
        .unwrap()
        .json()
        .await
        .unwrap()
}

/// Waits until the service has taken in `n` plots (ingest is asynchronous).
pub async fn wait_for_plots(r: &Running, n: u64) {
    let client = reqwest::Client::new();
    for _ in 0..2000 {
        let v: Value = client
            .get(url(r, "/api/v1/radars"))
            .send()
            .await
            .unwrap()
            .json()
            .await
            .unwrap();
        let total: u64 = v["radars"]
            .as_array()
            .unwrap()
            .iter()
            .map(|x| x["plots_received"].as_u64().unwrap())
            .sum();
        if total >= n {
            return;
        }
        tokio::time::sleep(Duration::from_millis(10)).await;
    }
    panic!("plots never arrived");
}

pub fn check_biases(biases: &Value, out: &SimOutput) {
    for b in biases["biases"].as_array().unwrap() {
        assert_eq!(b["in_force"], true, "{b}");
        assert!(b["run_id"].is_i64() && b["estimated_at"].is_string());
        let radar = b["radar"].as_str().unwrap();
        let truth = &out.truth.radars[radar];
        for p in gridlock::registration::params::Param::ALL {
            let sigma = b["sigma"][p.name()].as_f64().unwrap();
            if sigma > 0.0 {
                let err = b["params"][p.name()].as_f64().unwrap() - truth.get(p);
                assert!(
                    err.abs() <= 3.0 * sigma,
                    "{radar} {}: {err} vs {sigma}",
                    p.name()
                );
            }
        }
    }
}
