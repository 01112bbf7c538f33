//! Data as a real network sends it, through the real server and a real SQLite file:
//! plots without a Mode S address (JSON and ASTERIX), flight levels instead of heights,
//! noise estimated from the residuals, and a bias that changes.

use std::path::Path;

use gridlock::config::Config;
use gridlock::ingest::asterix::render::render;
use gridlock::runtime::Running;
use gridlock::simulate::{Scenario, SimOutput};
use serde_json::Value;
use tokio::net::UdpSocket;

mod common;
use common::post;
use common::{
    check_biases, config, get_json, metrics, plots_ndjson, run_now, spawn, spawn_with, until, url,
};

fn load(name: &str, edit: impl Fn(String) -> String) -> Scenario {
    let text = edit(std::fs::read_to_string(format!("config/scenarios/{name}.toml")).unwrap());
    Scenario::parse(&text, name, Some(Path::new("config/scenarios"))).unwrap()
}

/// Half the aircraft without Mode S, two aircraft on each Mode 3/A code.
fn without_addresses(mut s: Scenario) -> Scenario {
    s.simulation.identity.without_mode_s = 0.5;
    s.simulation.identity.aircraft_per_code = 2;
    s
}

async fn post_all(r: &Running, out: &SimOutput, cfg: &Config, plots: &[gridlock::domain::Plot]) {
    assert_eq!(
        post(r, "/api/v1/plots", plots_ndjson(plots, cfg)).await.0,
        202
    );
    common::post_references(r, out, cfg).await;
}

async fn plots_received(r: &Running) -> u64 {
    get_json(r, "/api/v1/radars").await["radars"]
        .as_array()
        .unwrap()
        .iter()
        .map(|x| x["plots_received"].as_u64().unwrap())
        .sum()
}

/// Posts the plots and every reference, waits until all plots are in, runs a
/// registration; the run's answer.
async fn register_all(
    r: &Running,
    out: &SimOutput,
    cfg: &Config,
    plots: &[gridlock::domain::Plot],
) -> Value {
    post_all(r, out, cfg, plots).await;
    until(
        "plots",
        async || plots_received(r).await,
        |n| *n >= plots.len() as u64,
    )
    .await;
    run_now(r).await
}

/// Every slave's estimate rests partly on pairs found by association, none is
/// mistaken for identity, and every estimate carries its noise.
fn check_association(biases: &Value, master: &str) {
    for b in biases["biases"].as_array().unwrap() {
        let a = &b["association"];
        assert!(a["identity_pairs"].as_u64().is_some(), "{b}");
        if b["radar"] != master {
            assert!(a["gated_pairs"].as_u64().unwrap() > 50, "{b}");
            assert!(a["misassociation_rate"].as_f64().unwrap() < 0.05, "{b}");
        }
        assert!(b["noise"]["range_sigma_m"].as_f64().unwrap() > 0.0, "{b}");
        assert!(
            b["noise_sigma"]["azimuth_sigma_deg"].as_f64().unwrap() > 0.0,
            "{b}"
        );
    }
}

/// JSON plots with only a Mode 3/A code (or nothing) are paired by position and time;
/// the estimates stay within 3 sigma and say how their pairs were found.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn json_plots_without_an_address_are_associated() {
    let dir = tempfile::tempdir().unwrap();
    let s = without_addresses(load("five-radar", |t| t));
    let out = s.run();
    let anonymous = out.plots.iter().filter(|p| p.target.is_none()).count();
    assert!(anonymous > out.plots.len() / 3);
    assert!(
        out.plots
            .iter()
            .any(|p| p.to_json(&s.config.network).contains("\"mode3a\""))
    );
    let cfg = config(&dir.path().join("gridlock.db"), &s.config);
    let r = spawn(cfg.clone()).await;
    let run = register_all(&r, &out, &cfg, &out.plots).await;
    assert_eq!(run["run"]["accepted"], 5, "{run}");
    let biases = get_json(&r, "/api/v1/biases").await;
    check_biases(&biases, &out);
    check_association(&biases, "A");
    // A Mode 3/A code that is not four octal digits is refused, naming the field.
    let bad = r#"{"radar":"B","time":1700000100,"range_m":50000,"azimuth_deg":10,"mode3a":"7491"}"#;
    let resp = reqwest::Client::new()
        .post(url(&r, "/api/v1/plots"))
        .header("content-type", "application/x-ndjson")
        .body(bad)
        .send()
        .await
        .unwrap();
    assert_eq!(resp.status().as_u16(), 422);
    let body: Value = resp.json().await.unwrap();
    assert_eq!(body["field"], "mode3a", "{body}");
    // The contract is in the API document.
    let doc = get_json(&r, "/api/v1/openapi.json").await;
    let plot = &doc["components"]["schemas"]["PlotInput"]["properties"];
    assert!(
        plot["mode3a"].is_object() && plot["pressure_altitude_m"].is_object(),
        "{plot}"
    );
    r.stop().await;
}

/// The wgs84 network on a day 15 °C warmer than standard, with SAC/SIC, half its
/// aircraft without Mode S, radars reporting flight levels and the reference aircraft
/// both heights.
fn warm_paris(extra_config: &str) -> Scenario {
    let mut s = without_addresses(load("wgs84-paris", |mut text| {
        for (i, id) in ["A", "B", "C"].iter().enumerate() {
            text = text.replacen(
                &format!("[[radar]]\nid = \"{id}\"\n"),
                &format!("[[radar]]\nid = \"{id}\"\nsac = 25\nsic = {}\n", 201 + i),
                1,
            );
        }
        text.replacen(
            "[registration]",
            &format!("{extra_config}\n[registration]"),
            1,
        )
    }));
    s.simulation.atmosphere =
        Some(toml::from_str("temperature_deviation_c = 15.0\nadsb_baro = true\n").unwrap());
    s
}

/// The same over JSON (`pressure_altitude_m` on plots and references, no `target` on
/// half the aircraft), with every radar's configured noise twice the truth and
/// `noise = "estimated"`: the estimates and their sigmas hold, and the estimated noise
/// is the true one.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn json_flight_levels_and_estimated_noise() {
    let dir = tempfile::tempdir().unwrap();
    let mut s = warm_paris("");
    for (rc, sr) in s
        .config
        .network
        .radars
        .iter_mut()
        .zip(&mut s.simulation.radar)
    {
        sr.range_sigma_m = Some(rc.range_sigma_m);
        sr.azimuth_sigma_deg = Some(rc.azimuth_sigma_rad.to_degrees());
        rc.range_sigma_m *= 2.0;
        rc.azimuth_sigma_rad *= 2.0;
    }
    s.config.network.registration.noise = gridlock::config::NoiseWeighting::Estimated;
    for rc in &mut s.config.network.radars {
        rc.noise = gridlock::config::NoiseWeighting::Estimated;
    }
    let out = s.run();
    let line = out.plots[0].to_json(&s.config.network);
    assert!(line.contains("pressure_altitude_m") && !line.contains("\"altitude_m\""));
    assert!(
        out.references[0]
            .to_json(s.config.network.frame)
            .contains("pressure_altitude_m")
    );
    let cfg = config(&dir.path().join("gridlock.db"), &s.config);
    let r = spawn(cfg.clone()).await;
    let run = register_all(&r, &out, &cfg, &out.plots).await;
    assert_eq!(run["run"]["accepted"], 3, "{run}");
    let biases = get_json(&r, "/api/v1/biases").await;
    check_biases(&biases, &out);
    check_association(&biases, "A");
    for (b, sr) in biases["biases"]
        .as_array()
        .unwrap()
        .iter()
        .zip(&s.simulation.radar)
    {
        let noise = b["noise"]["range_sigma_m"].as_f64().unwrap();
        let truth = sr.range_sigma_m.unwrap();
        assert!((noise / truth - 1.0).abs() < 0.15, "{b}");
    }
    r.stop().await;
}

/// The wgs84 network over UDP as CAT048 without I048/220 (pairs by I048/070 and
/// position) and flight levels on a day 15 °C warmer than standard, with CAT021 for the
/// reference aircraft: heights from their baro-geometric difference and the configured
/// temperature, estimates within 3 sigma.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn cat048_without_addresses_and_with_flight_levels_over_udp() {
    let dir = tempfile::tempdir().unwrap();
    let s = warm_paris("[atmosphere]\ntemperature_deviation_c = 15.0\n");
    let out = s.run();
    assert!(
        out.plots
            .iter()
            .all(|p| matches!(p.height, Some(gridlock::domain::Height::Pressure(_))))
    );
    assert!(out.references.iter().all(|r| r.baro_offset_m.is_some()));
    let cfg = config(&dir.path().join("gridlock.db"), &s.config);
    let udp = UdpSocket::bind("127.0.0.1:0").await.unwrap();
    let r = spawn_with(cfg.clone(), vec![udp], None).await;
    let to = r.asterix_udp_addrs[0];
    let datagrams = render(
        &cfg,
        &out.plots,
        &out.references,
        common::now_s() - s.span().1,
        1400,
    );
    let sender = UdpSocket::bind("127.0.0.1:0").await.unwrap();
    for (i, chunk) in datagrams.chunks(16).enumerate() {
        for d in chunk {
            sender.send_to(&d.datagram, to).await.unwrap();
        }
        let n = (i * 16 + chunk.len()) as u64;
        until(
            "datagrams",
            async || get_json(&r, "/api/v1/stats").await["asterix"]["datagrams"].as_u64(),
            |d| d.is_some_and(|d| d >= n),
        )
        .await;
    }
    until(
        "plots",
        async || plots_received(&r).await,
        |n| *n >= out.plots.len() as u64,
    )
    .await;
    let run = run_now(&r).await;
    assert_eq!(run["run"]["accepted"], 3, "{run}");
    let biases = get_json(&r, "/api/v1/biases").await;
    check_biases(&biases, &out);
    check_association(&biases, "A");
    r.stop().await;
}

/// A radar's range offset steps by 80 m (about 11 combined sigmas of 600 s windows)
/// mid-scenario: the first run whose window lies after it reports one bias change, over
/// SSE, in the API and in the metrics, and a third run after it reports none.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_bias_step_is_reported_once() {
    let dir = tempfile::tempdir().unwrap();
    let mut s = load("five-radar", |t| {
        t.replace("window_s = 1800", "window_s = 600")
    });
    s.simulation.change =
        vec![toml::from_str("radar = \"B\"\nat_s = 750.0\nrange_offset_m = 80.0\n").unwrap()];
    let out = s.run();
    let start = s.span().0;
    let cfg = config(&dir.path().join("gridlock.db"), &s.config);
    let r = spawn(cfg.clone()).await;
    // The first run's window ends before the step, the second's starts after it.
    let split = out.plots.partition_point(|p| p.time_s < start + 700.0);
    let (before, after) = out.plots.split_at(split);
    let first = register_all(&r, &out, &cfg, before).await;
    assert_eq!(first["run"]["accepted"], 5, "{first}");
    let no_change = get_json(&r, "/api/v1/bias_changes").await;
    assert_eq!(no_change["changes"], serde_json::json!([]), "{no_change}");

    // Listen before the step's data arrive.
    let mut stream = reqwest::Client::new()
        .get(url(&r, "/api/v1/tracks/stream"))
        .send()
        .await
        .unwrap();

    let body: String = common::plots_ndjson(after, &cfg);
    assert_eq!(post(&r, "/api/v1/plots", body).await.0, 202);
    until(
        "plots",
        async || plots_received(&r).await,
        |n| *n >= out.plots.len() as u64,
    )
    .await;
    let second = run_now(&r).await;
    assert_eq!(second["run"]["accepted"], 5, "{second}");

    let changes = get_json(&r, "/api/v1/bias_changes?radar=B").await;
    let list = changes["changes"].as_array().unwrap();
    assert_eq!(list.len(), 1, "{changes}");
    let c = &list[0];
    assert_eq!(c["param"], "range_offset_m", "{c}");
    assert_eq!(c["run_id"], second["run"]["run_id"], "{c}");
    assert_eq!(c["from_run"], first["run"]["run_id"], "{c}");
    let moved = c["to"].as_f64().unwrap() - c["from"].as_f64().unwrap();
    assert!((moved - 80.0).abs() < 25.0, "{c}");
    assert!(c["sigmas"].as_f64().unwrap() > 5.0, "{c}");
    // No other radar changed.
    let all = get_json(&r, "/api/v1/bias_changes").await;
    assert_eq!(all["changes"].as_array().unwrap().len(), 1, "{all}");

    // The event on the stream (track events come and go around it).
    let event = tokio::time::timeout(std::time::Duration::from_secs(20), async {
        let mut text = String::new();
        loop {
            let chunk = stream
                .chunk()
                .await
                .unwrap()
                .expect("the stream stays open");
            text.push_str(&String::from_utf8_lossy(&chunk));
            if let Some(at) = text.find("event: bias_change\ndata: ")
                && let Some(end) = text[at..].find("\n\n")
            {
                let data = &text[at + "event: bias_change\ndata: ".len()..at + end];
                return serde_json::from_str::<Value>(data).unwrap();
            }
        }
    })
    .await
    .expect("a bias_change event");
    assert_eq!(event["radar"], "B", "{event}");

    // Once: a third run on the same data, after the step, reports nothing more.
    let third = run_now(&r).await;
    assert_eq!(third["run"]["accepted"], 5, "{third}");
    let again = get_json(&r, "/api/v1/bias_changes").await;
    assert_eq!(again["changes"], all["changes"], "{again}");

    let m = metrics(&r).await;
    assert!(
        m.contains(r#"gridlock_bias_changes_total{radar="B",parameter="range_offset_m"} 1"#),
        "{m}"
    );
    assert!(m.contains(r#"gridlock_bias_change_sigmas{radar="C",parameter="range_offset_m"}"#));
    // The shipped alert rules use only metrics the service exports.
    let rules = std::fs::read_to_string("deploy/prometheus/alerts.yml").unwrap();
    for name in rules
        .split(|c: char| !(c.is_ascii_alphanumeric() || c == '_'))
        .filter(|w| w.starts_with("gridlock_"))
    {
        assert!(
            m.contains(&format!("{name}{{")) || m.contains(&format!("{name} ")),
            "{name} in deploy/prometheus/alerts.yml is not exported"
        );
    }
    r.stop().await;
}
