//! `gridlock report` from a running service's database: the file is written, it holds
//! every figure it promises, and its estimates are the API's, digit for digit.

use std::path::Path;

use gridlock::simulate::Scenario;
use serde_json::Value;
use tokio::io::AsyncWriteExt;

mod common;

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_report_of_a_service_database_shows_the_apis_figures() {
    let dir = tempfile::tempdir().unwrap();
    let db = dir.path().join("report.db");
    let scenario = Scenario::load(Path::new("config/scenarios/five-radar.toml")).unwrap();
    let out = scenario.run();
    let r = common::spawn(common::config(&db, &scenario.config)).await;
    let config = &scenario.config;
    let plots: String = common::plots_ndjson(&out.plots, config);
    let mut tcp = tokio::net::TcpStream::connect(r.tcp_addr).await.unwrap();
    tcp.write_all(plots.as_bytes()).await.unwrap();
    tcp.shutdown().await.unwrap();
    let refs: String = common::references_ndjson(&out.references, config);
    reqwest::Client::new()
        .post(common::url(&r, "/api/v1/reference"))
        .header("content-type", "application/x-ndjson")
        .body(refs)
        .send()
        .await
        .unwrap();
    common::wait_for_plots(&r, out.plots.len() as u64).await;
    for _ in 0..3 {
        assert_eq!(common::run_now(&r).await["run"]["accepted"], 5);
    }
    let biases = common::get_json(&r, "/api/v1/biases").await;
    let runs = common::get_json(&r, "/api/v1/runs").await;

    let html = dir.path().join("report.html");
    let done = std::process::Command::new(env!("CARGO_BIN_EXE_gridlock"))
        .args([
            "report",
            "--config",
            "config/scenarios/five-radar.toml",
            "--database",
        ])
        .arg(format!("sqlite://{}", db.display()))
        .arg("--out")
        .arg(&html)
        .output()
        .unwrap();
    assert!(
        done.status.success(),
        "{}",
        String::from_utf8_lossy(&done.stderr)
    );
    let text = std::fs::read_to_string(&html).unwrap();
    // Self-contained: no script, no external reference.
    assert!(!text.contains("<script"));
    for fetch in ["src=\"http", "href=\"http", "url(http"] {
        assert!(!text.contains(fetch), "{fetch}");
    }
    for part in [
        "id=\"map\"",
        "id=\"estimates\"",
        "id=\"links\"",
        "id=\"split\"",
        "class=\"history\"",
    ] {
        assert!(text.contains(part), "{part} missing");
    }
    assert!(text.contains("3 runs"), "{}", &text[..400]);
    // The residuals are kept with each estimate: every radar with a solved link has its
    // row (the API's figures) and its histogram, drawn from the database alone.
    let residuals = &text[text
        .find("<table id=\"residuals\">")
        .expect("residuals table")..];
    let residuals = &residuals[..residuals.find("</table>").unwrap()];
    let mut drawn = 0;
    for b in biases["biases"].as_array().unwrap() {
        let radar = b["radar"].as_str().unwrap();
        let w = &b["residuals"];
        assert!(w.is_object(), "{radar}: no residuals in the API: {b}");
        assert!(w["pairs"].as_u64().unwrap() > 500, "{radar}: {w}");
        let sd = w["sd"].as_f64().unwrap();
        assert!((0.9..1.1).contains(&sd), "{radar}: {w}");
        let row_start = residuals
            .find(&format!("<tr data-radar=\"{radar}\">"))
            .unwrap_or_else(|| panic!("{radar}: no residuals row"));
        let row = &residuals[row_start..row_start + residuals[row_start..].find("</tr>").unwrap()];
        for cell in [
            w["pairs"].to_string(),
            w["beyond_gate"].to_string(),
            format!("{:.3}", w["mean"].as_f64().unwrap()),
            format!("{sd:.3}"),
        ] {
            assert!(
                row.contains(&format!(">{cell}</td>")),
                "{radar}: {cell} not in {row}"
            );
        }
        let histogram: Vec<u64> = w["histogram"]
            .as_array()
            .unwrap()
            .iter()
            .map(|n| n.as_u64().unwrap())
            .collect();
        assert_eq!(
            histogram.iter().sum::<u64>() + w["outside"].as_u64().unwrap(),
            2 * w["pairs"].as_u64().unwrap()
        );
        assert!(
            text.contains(&format!(
                "<figure class=\"residuals\" data-radar=\"{radar}\">"
            )),
            "{radar}: no histogram"
        );
        drawn += 1;
    }
    assert_eq!(drawn, 5);
    // Every radar's row carries the API's values, as the API's numbers print.
    for b in biases["biases"].as_array().unwrap() {
        let radar = b["radar"].as_str().unwrap();
        let row_start = text.find(&format!("<tr data-radar=\"{radar}\">")).unwrap();
        let row = &text[row_start..row_start + text[row_start..].find("</tr>").unwrap()];
        for p in gridlock::domain::params::Param::ALL {
            let cell = match (
                b["params"][p.name()].as_f64(),
                b["sigma"][p.name()].as_f64(),
            ) {
                (Some(v), Some(s)) => {
                    let prec = p.precision();
                    format!("{v:.prec$} ± {s:.prec$}")
                }
                _ => "–".to_string(),
            };
            assert!(
                row.contains(&format!("data-param=\"{}\">{cell}</td>", p.name())),
                "{radar} {}: {cell} not in {row}",
                p.name()
            );
        }
        assert!(row.contains(&format!(">{}</td>", b["run_id"])), "{row}");
        // The datum says what it rests on, as the API does.
        let neighbours: Vec<&str> = b["anchor_neighbours"]
            .as_array()
            .unwrap_or_else(|| panic!("{radar}: no anchor_neighbours list: {b}"))
            .iter()
            .map(|n| n.as_str().unwrap())
            .collect();
        let with = if neighbours.is_empty() {
            String::new()
        } else {
            format!(" with {}", neighbours.join(", "))
        };
        let anchor = b["anchor"].as_str().unwrap_or_default();
        let rests = match b["chain_links"].as_u64() {
            Some(0) => format!("absolute (own GPS/ADS-B{with})"),
            Some(1) => format!("absolute via {anchor}{with}, 1 link"),
            Some(n) => format!("absolute via {anchor}{with}, {n} links"),
            None => panic!("{radar}: sequential estimates have chain_links: {b}"),
        };
        assert!(
            row.contains(&format!("<td>{rests}</td>")),
            "{radar}: {rests} not in {row}"
        );
    }
    // The split distance of every run is drawn: one point per run on each line.
    let with_split = runs["runs"]
        .as_array()
        .unwrap()
        .iter()
        .filter(|r: &&Value| !r["split"].is_null())
        .count();
    assert_eq!(with_split, 3);
    let figure = &text[text.find("id=\"split\"").unwrap()..];
    let figure = &figure[..figure.find("</figure>").unwrap()];
    // Raw in red, corrected in green, one point per run each.
    for colour in ["#FF0000", "#00FF00"] {
        let line = figure
            .split("<polyline")
            .find(|l| l.contains(&format!("stroke=\"{colour}\"")))
            .unwrap_or_else(|| panic!("no {colour} line"));
        let points = line
            .split("points=\"")
            .nth(1)
            .unwrap()
            .split('"')
            .next()
            .unwrap();
        assert_eq!(points.split_whitespace().count(), 3, "{colour}: {points}");
    }
    r.stop().await;
}
