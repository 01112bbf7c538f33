//! Property tests over the real transports: random, mutated and valid plot lines sent
//! over HTTP (one NDJSON body each) and over one TCP stream. No input goes unanswered or
//! takes the service down; every refusal is a documented one (HTTP 400/422 with an error
//! body, a TCP error line naming the line); every valid plot is kept.

use std::sync::atomic::{AtomicU64, Ordering};

use gridlock::config::{Config, fixture};
use gridlock::ingest::Parser;
use proptest::prelude::*;
use proptest::test_runner::{Config as RunnerConfig, TestRunner};
use serde_json::Value;
use tokio::io::{AsyncBufReadExt, AsyncWriteExt, BufReader};
use tokio::net::TcpStream;

mod common;
use common::{config, spawn, taken, url, wait_for_plots};

fn network() -> String {
    fixture::network_toml(&fixture::plain(&["A", "B"]), "", "")
}

fn valid_plot() -> impl Strategy<Value = Vec<u8>> {
    (
        prop::sample::select(vec!["A", "B"]),
        // Times up to now: the service refuses times ahead of its clock.
        1.6e9f64..1.76e9,
        1.0f64..400_000.0,
        0.0f64..359.999,
        prop::option::of("[a-z0-9]{1,8}"),
        prop::option::of(0u32..100_000),
    )
        .prop_map(|(radar, t, r, az, target, track)| {
            let mut v =
                serde_json::json!({"radar": radar, "time": t, "range_m": r, "azimuth_deg": az});
            if let Some(x) = target {
                v["target"] = x.into();
            }
            if let Some(n) = track {
                v["track"] = n.into();
            }
            v.to_string().into_bytes()
        })
}

/// A line and whether it is valid by construction (`None`: mutated, either way).
fn line() -> impl Strategy<Value = (Vec<u8>, Option<bool>)> {
    prop_oneof![
        4 => valid_plot().prop_map(|l| (l, Some(true))),
        2 => (valid_plot(), any::<usize>(), any::<u8>(), 0u8..3).prop_map(|(mut l, at, b, how)| {
            let i = at % l.len();
            match how {
                0 => { l.remove(i); }
                1 => l.insert(i, b),
                _ => l[i] = b,
            }
            l.retain(|c| *c != b'\n');
            (l, None)
        }),
        1 => prop::collection::vec(any::<u8>(), 1..80).prop_map(|mut l| {
            l.retain(|c| *c != b'\n');
            if l.iter().all(|c| c.is_ascii_whitespace()) {
                l.push(b'x');
            }
            (l, Some(false))
        }),
        1 => prop::sample::select(vec![
            r#"{"radar":"C","time":1,"range_m":5,"azimuth_deg":1}"#,
            r#"{"radar":"A","time":1,"range_m":-5,"azimuth_deg":1}"#,
            r#"{"radar":"A","time":1,"range_m":5,"azimuth_deg":360}"#,
            r#"{"radar":"A","time":"1","range_m":5,"azimuth_deg":1}"#,
            r#"{"radar":"A","range_m":5,"azimuth_deg":1}"#,
            r#"[1,2,3]"#,
            r#"{"radar":"A","time":1,"range_m":5,"azimuth_deg":1,"track":-1}"#,
        ]).prop_map(|s| (s.as_bytes().to_vec(), Some(false))),
    ]
}

#[test]
fn http_and_tcp_answer_every_input_and_keep_every_valid_plot() {
    let rt = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(2)
        .enable_all()
        .build()
        .unwrap();
    let dir = tempfile::tempdir().unwrap();
    let base = Config::from_toml(&network()).unwrap();
    let parser = Parser::new(&base);
    let r = rt.block_on(spawn(config(&dir.path().join("gridlock.db"), &base)));
    let client = reqwest::Client::new();
    let kept = AtomicU64::new(0);
    let mut runner = TestRunner::new(RunnerConfig {
        cases: 64,
        ..RunnerConfig::default()
    });
    runner
        .run(&prop::collection::vec(line(), 1..40), |lines| {
            rt.block_on(async {
                // The parser decides what is valid; construction pins the obvious cases.
                let valid: Vec<bool> = lines
                    .iter()
                    .map(|(l, _)| {
                        std::str::from_utf8(l).is_ok_and(|t| {
                            t.trim().is_empty()
                                || parser
                                    .plot_live(t, gridlock::ingest::parse::wall_now_s())
                                    .is_ok()
                        })
                    })
                    .collect();
                let blank: Vec<bool> = lines
                    .iter()
                    .map(|(l, _)| l.iter().all(|c| c.is_ascii_whitespace()))
                    .collect();
                for ((_, by_construction), v) in lines.iter().zip(&valid) {
                    if let Some(expected) = by_construction {
                        prop_assert_eq!(expected, v);
                    }
                }
                let n_valid = valid
                    .iter()
                    .zip(&blank)
                    .filter(|(v, b)| **v && !**b)
                    .count() as u64;

                // HTTP, one line per request.
                for ((l, _), (v, b)) in lines.iter().zip(valid.iter().zip(&blank)) {
                    let resp = client
                        .post(url(&r, "/api/v1/plots"))
                        .header("content-type", "application/x-ndjson")
                        .body(l.clone())
                        .send()
                        .await
                        .unwrap();
                    let status = resp.status().as_u16();
                    let body: Value = resp.json().await.unwrap();
                    if *v {
                        prop_assert_eq!(status, 202, "{}", body);
                        prop_assert_eq!(body["accepted"].as_u64(), Some(u64::from(!*b)));
                    } else {
                        prop_assert!(status == 400 || status == 422, "{} {}", status, body);
                        prop_assert!(body["error"].is_string(), "{}", body);
                    }
                }

                // TCP, all lines on one stream: one error line per refused line.
                let (read, mut write) = TcpStream::connect(r.tcp_addr).await.unwrap().into_split();
                let mut text = Vec::new();
                for (l, _) in &lines {
                    text.extend_from_slice(l);
                    text.push(b'\n');
                }
                write.write_all(&text).await.unwrap();
                write.shutdown().await.unwrap();
                let mut errors = Vec::new();
                let mut reader = BufReader::new(read).lines();
                while let Some(l) = reader.next_line().await.unwrap() {
                    let v: Value = serde_json::from_str(&l).unwrap();
                    prop_assert!(v["error"].is_string(), "{}", v);
                    errors.push(v["line"].as_u64().unwrap() as usize);
                }
                let expected: Vec<usize> = valid
                    .iter()
                    .enumerate()
                    .filter(|(_, v)| !**v)
                    .map(|(i, _)| i + 1)
                    .collect();
                prop_assert_eq!(errors, expected);

                let total = kept.fetch_add(2 * n_valid, Ordering::Relaxed) + 2 * n_valid;
                wait_for_plots(&r, total).await;
                Ok(())
            })
        })
        .unwrap();
    let total = kept.load(Ordering::Relaxed);
    rt.block_on(async {
        let radars: Value = reqwest::get(url(&r, "/api/v1/radars"))
            .await
            .unwrap()
            .json()
            .await
            .unwrap();
        let mut received = 0;
        for i in 0..radars["radars"].as_array().unwrap().len() {
            received += taken(&r, i).await;
        }
        assert_eq!(
            received, total,
            "no more and no fewer plots than the valid ones"
        );
        r.stop().await;
    });
}
