//! Configuration reload: over the API and by SIGHUP to the real binary, a radar added and
//! a sigma changed take effect at once, and nothing buffered is lost; a reload that
//! removes a radar, or a broken file, is refused and changes nothing.

use gridlock::config::Config;
use serde_json::Value;

mod common;
use common::{config, get_json, get_url, post_url, spawn, start_binary, until, url};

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
        post_url(
            &format!("{base}/api/v1/plots"),
            plots("A", 30) + &plots("B", 20)
        )
        .await
        .0,
        202
    );
    assert_eq!(
        post_url(&format!("{base}/api/v1/plots"), plots("C", 1))
            .await
            .0,
        422,
        "C is not known yet"
    );
    until(
        "50 plots buffered",
        async || get_json(&r, "/api/v1/stats").await["buffer_plots"].clone(),
        |n| *n == 50,
    )
    .await;

    std::fs::write(&file, three()).unwrap();
    let (status, body) = post_url(&format!("{base}/api/v1/config/reload"), String::new()).await;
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
    assert_eq!(
        post_url(&format!("{base}/api/v1/plots"), plots("C", 5))
            .await
            .0,
        202
    );
    until(
        "C's plots",
        async || get_json(&r, "/api/v1/radars").await["radars"][2]["plots_received"].clone(),
        |n| *n == 5,
    )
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
    let (status, body) = post_url(&format!("{base}/api/v1/config/reload"), String::new()).await;
    assert_eq!(status, 400, "{body}");
    assert!(
        body["error"].as_str().unwrap().contains("restart"),
        "{body}"
    );
    std::fs::write(&file, "[network]\nmaster = ").unwrap();
    assert_eq!(
        post_url(&format!("{base}/api/v1/config/reload"), String::new())
            .await
            .0,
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
    assert_eq!(
        post_url(&format!("{base}/api/v1/plots"), plots("B", 12))
            .await
            .0,
        202
    );
    until(
        "12 plots",
        async || get_url(&format!("{base}/api/v1/stats")).await.1["buffer_plots"].clone(),
        |n| *n == 12,
    )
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
    until(
        "radar C",
        async || get_url(&format!("{base}/api/v1/radars")).await.1["radars"].clone(),
        |radars| radars.as_array().is_some_and(|r| r.len() == 3),
    )
    .await;
    assert_eq!(
        get_url(&format!("{base}/api/v1/radars")).await.1["radars"][1]["range_sigma_m"],
        75.0
    );
    assert_eq!(
        get_url(&format!("{base}/api/v1/stats")).await.1["buffer_plots"],
        12
    );
    assert_eq!(
        post_url(&format!("{base}/api/v1/plots"), plots("C", 3))
            .await
            .0,
        202
    );
    until(
        "15 plots",
        async || get_url(&format!("{base}/api/v1/stats")).await.1["buffer_plots"].clone(),
        |n| *n == 15,
    )
    .await;
}

/// A reload that moves a radar's site: its estimate made under the old site is taken out
/// of force at once (marked stale, its correction no longer applied), and a run under the
/// new configuration starts by itself.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_reload_that_moves_a_radar_makes_its_estimate_stale_and_runs() {
    let dir = tempfile::tempdir().unwrap();
    let file = dir.path().join("five.toml");
    let text = std::fs::read_to_string("config/scenarios/five-radar.toml").unwrap();
    std::fs::write(&file, &text).unwrap();
    let r = spawn(config(
        &dir.path().join("gridlock.db"),
        &Config::load(&file).unwrap(),
    ))
    .await;
    r.reloader.set_source(file.clone()).unwrap();
    let base = url(&r, "");
    let scenario = gridlock::simulate::Scenario::load(&file).unwrap();
    let out = scenario.run();
    let c = &scenario.config;
    let body: String = common::plots_ndjson(&out.plots, c);
    assert_eq!(post_url(&format!("{base}/api/v1/plots"), body).await.0, 202);
    let refs: String = common::references_ndjson(&out.references, c);
    assert_eq!(
        post_url(&format!("{base}/api/v1/reference"), refs).await.0,
        202
    );
    common::wait_for_plots(&r, out.plots.len() as u64).await;
    let first = common::run_now(&r).await;
    let first_id = first["run"]["run_id"].as_i64().unwrap();
    assert_eq!(first["run"]["accepted"], 5, "{first}");

    // B moved 5 km east: its estimate was made under the old site.
    let moved = text.replacen("x_m = 120000.0", "x_m = 125000.0", 1);
    assert_ne!(moved, text);
    std::fs::write(&file, moved).unwrap();
    let (status, body) = post_url(&format!("{base}/api/v1/config/reload"), String::new()).await;
    assert_eq!(status, 200, "{body}");
    let b_entry = |v: &Value| {
        v["biases"]
            .as_array()
            .unwrap()
            .iter()
            .find(|b| b["radar"] == "B")
            .unwrap()
            .clone()
    };
    // The runner takes the reload as its next event (the answer does not wait for it):
    // B's old estimate is stale from then on, or already replaced by the run the reload
    // started; never the old one in force.
    let b = until(
        "B's old estimate stale or replaced",
        async || b_entry(&get_url(&format!("{base}/api/v1/biases")).await.1),
        |b| {
            b["stale"].as_str().is_some_and(|s| s.contains("reload"))
                || b["run_id"].as_i64() > Some(first_id)
        },
    )
    .await;
    if b["in_force"] == true {
        assert!(b["run_id"].as_i64() > Some(first_id), "{b}");
    } else {
        assert!(b["stale"].as_str().unwrap().contains("reload"), "{b}");
    }
    // The others stay in force; a run under the new configuration follows by itself.
    until(
        "a run after the reload",
        async || {
            get_url(&format!("{base}/api/v1/runs?limit=1")).await.1["runs"][0]["run_id"].as_i64()
        },
        |id| *id > Some(first_id),
    )
    .await;
    let b = b_entry(&get_url(&format!("{base}/api/v1/biases")).await.1);
    assert!(b.get("stale").is_none(), "no longer stale after a run: {b}");
    if b["in_force"] == true {
        assert!(b["run_id"].as_i64() > Some(first_id), "{b}");
    }
    r.stop().await;
}

/// Token rotation by reload: new HTTP requests and new TCP connections use the new set
/// at once; an open TCP connection keeps the principal it authenticated as.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_reload_rotates_tokens_and_open_streams_keep_their_principal() {
    use tokio::io::{AsyncBufReadExt, AsyncWriteExt, BufReader};
    const OPS: &str = "operator-0123456789";
    let with = |station: &str| {
        format!(
            "{}\n[[auth.station]]\nname = \"b\"\ntoken = \"{station}\"\nradars = [\"B\"]\n\
             [[auth.operator]]\nname = \"ops\"\ntoken = \"{OPS}\"\n",
            two()
        )
    };
    let (old, new) = ("station-old-0123456789", "station-new-0123456789");
    let dir = tempfile::tempdir().unwrap();
    let file = dir.path().join("gridlock.toml");
    std::fs::write(&file, with(old)).unwrap();
    let r = spawn(config(
        &dir.path().join("gridlock.db"),
        &Config::load(&file).unwrap(),
    ))
    .await;
    r.reloader.set_source(file.clone()).unwrap();
    let received = async || {
        get_json(&r, "/api/v1/radars").await["radars"][1]["plots_received"]
            .as_u64()
            .unwrap()
    };
    let plot = |i: usize| plots("B", i + 1).lines().last().unwrap().to_string() + "\n";
    // A stream authenticated with the old token.
    let (read, mut open) = tokio::net::TcpStream::connect(r.tcp_addr)
        .await
        .unwrap()
        .into_split();
    let mut open_replies = BufReader::new(read);
    open.write_all(format!("{{\"token\":\"{old}\"}}\n{}", plot(0)).as_bytes())
        .await
        .unwrap();
    until(
        "the old stream's first plot",
        async || received().await,
        |n| *n == 1,
    )
    .await;

    std::fs::write(&file, with(new)).unwrap();
    let reload = reqwest::Client::new()
        .post(url(&r, "/api/v1/config/reload"))
        .bearer_auth(OPS)
        .send()
        .await
        .unwrap();
    assert_eq!(reload.status(), 200);
    // The open stream goes on as station b.
    open.write_all(plot(1).as_bytes()).await.unwrap();
    until(
        "the old stream's second plot",
        async || received().await,
        |n| *n == 2,
    )
    .await;
    // A new stream with the old token is refused; with the new one it is taken.
    for (token, taken) in [(old, false), (new, true)] {
        let (read, mut write) = tokio::net::TcpStream::connect(r.tcp_addr)
            .await
            .unwrap()
            .into_split();
        write
            .write_all(format!("{{\"token\":\"{token}\"}}\n{}", plot(2)).as_bytes())
            .await
            .unwrap();
        let mut line = String::new();
        let mut replies = BufReader::new(read);
        if taken {
            write.shutdown().await.unwrap();
            until(
                "the new token's plot",
                async || received().await,
                |n| *n == 3,
            )
            .await;
        } else {
            replies.read_line(&mut line).await.unwrap();
            assert!(line.contains("token"), "{line}");
        }
    }
    // HTTP likewise.
    for (token, status) in [(old, 401), (new, 202)] {
        let resp = reqwest::Client::new()
            .post(url(&r, "/api/v1/plots"))
            .bearer_auth(token)
            .header("content-type", "application/x-ndjson")
            .body(plot(3))
            .send()
            .await
            .unwrap();
        assert_eq!(resp.status().as_u16(), status, "{token}");
    }
    until("the HTTP plot", async || received().await, |n| *n == 4).await;
    // Nothing was ever said to the open stream: every line of it was taken.
    drop(open);
    let mut rest = String::new();
    let _ = tokio::io::AsyncReadExt::read_to_string(&mut open_replies, &mut rest).await;
    assert_eq!(rest, "", "{rest}");
    r.stop().await;
}
