//! Limits against the real service on loopback: a silent HTTP client is closed after
//! the header timeout, a slow upload gets 408, connections beyond the per-address cap
//! are turned away (HTTP and TCP), the TCP line limit is configurable, and every ASTERIX
//! plot read over UDP is either accepted or counted as dropped.

use std::time::Duration;

use gridlock::config::Config;
use gridlock::infra::telemetry::RefusalLabels;
use tokio::io::{AsyncBufReadExt, AsyncReadExt, AsyncWriteExt, BufReader};
use tokio::net::{TcpStream, UdpSocket};

mod common;
use common::{config, get_json, metrics, spawn, spawn_with, until};

fn base(dir: &tempfile::TempDir) -> Config {
    let mut c =
        Config::from_toml(&gridlock::config::fixture::one_radar("sac = 25\nsic = 201")).unwrap();
    c.server.header_timeout_s = 0.3;
    c.server.request_timeout_s = 0.5;
    c.server.tcp_max_line_bytes = 300;
    config(&dir.path().join("gridlock.db"), &c)
}

/// Reads until the peer closes (or resets); what it sent before.
async fn until_closed(s: &mut TcpStream) -> String {
    let mut out = Vec::new();
    let r = tokio::time::timeout(Duration::from_secs(20), s.read_to_end(&mut out)).await;
    assert!(r.is_ok(), "the server kept the connection open");
    String::from_utf8_lossy(&out).into_owned()
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn slow_and_silent_http_clients_hold_nothing() {
    let dir = tempfile::tempdir().unwrap();
    let r = spawn(base(&dir)).await;
    // Silent, then half a request line: both closed.
    let mut silent = TcpStream::connect(r.http_addr).await.unwrap();
    assert_eq!(until_closed(&mut silent).await, "");
    let mut half = TcpStream::connect(r.http_addr).await.unwrap();
    half.write_all(b"GET /healthz HTTP/1.1\r\nHost: x\r\n")
        .await
        .unwrap();
    until_closed(&mut half).await;
    // A body that never arrives: 408.
    let mut slow = TcpStream::connect(r.http_addr).await.unwrap();
    slow.write_all(
        b"POST /api/v1/plots HTTP/1.1\r\nHost: x\r\nContent-Type: application/x-ndjson\r\nContent-Length: 1000\r\n\r\n{\"radar\"",
    )
    .await
    .unwrap();
    let answer = until_closed(&mut slow).await;
    assert!(answer.starts_with("HTTP/1.1 408"), "{answer}");
    assert_eq!(get_json(&r, "/healthz").await["status"], "ok");
    r.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn connections_beyond_the_per_address_cap_are_refused() {
    let dir = tempfile::tempdir().unwrap();
    let mut cfg = base(&dir);
    cfg.server.header_timeout_s = 30.0;
    cfg.server.max_connections_per_address = 2;
    let r = spawn(cfg).await;
    // Two kept-alive HTTP connections, each answered once so the server holds them.
    let mut held = Vec::new();
    for _ in 0..2 {
        let mut s = TcpStream::connect(r.http_addr).await.unwrap();
        s.write_all(b"GET /healthz HTTP/1.1\r\nHost: x\r\n\r\n")
            .await
            .unwrap();
        let mut buf = [0u8; 256];
        let n = s.read(&mut buf).await.unwrap();
        assert!(String::from_utf8_lossy(&buf[..n]).starts_with("HTTP/1.1 200"));
        held.push(s);
    }
    let mut third = TcpStream::connect(r.http_addr).await.unwrap();
    let _ = third
        .write_all(b"GET /healthz HTTP/1.1\r\nHost: x\r\n\r\n")
        .await;
    assert_eq!(
        until_closed(&mut third).await,
        "",
        "no answer beyond the cap"
    );
    drop(held);

    // The NDJSON listener says why. Two streams, each admitted once a line from it has
    // been answered.
    let mut open = Vec::new();
    for _ in 0..2 {
        let (read, mut write) = TcpStream::connect(r.tcp_addr).await.unwrap().into_split();
        write.write_all(b"not json\n").await.unwrap();
        let mut reader = BufReader::new(read);
        let mut line = String::new();
        reader.read_line(&mut line).await.unwrap();
        assert!(line.contains("\"line\":1"), "{line}");
        open.push((reader, write));
    }
    let c = TcpStream::connect(r.tcp_addr).await.unwrap();
    let mut line = String::new();
    BufReader::new(c).read_line(&mut line).await.unwrap();
    assert!(
        line.contains("too many connections from this address"),
        "{line}"
    );
    drop(open);
    r.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_line_limit_is_the_configured_one() {
    let dir = tempfile::tempdir().unwrap();
    let r = spawn(base(&dir)).await;
    let (read, mut write) = TcpStream::connect(r.tcp_addr).await.unwrap().into_split();
    let long = format!("{{\"radar\":\"A\",\"pad\":\"{}\"}}\n", "x".repeat(400));
    write.write_all(long.as_bytes()).await.unwrap();
    let mut line = String::new();
    BufReader::new(read).read_line(&mut line).await.unwrap();
    assert!(line.contains("line longer than 300 bytes"), "{line}");
    r.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn udp_plots_are_accepted_or_counted_as_dropped() {
    let dir = tempfile::tempdir().unwrap();
    let mut cfg = base(&dir);
    cfg.server.ingest_queue = 1;
    let r = spawn_with(
        cfg,
        vec![UdpSocket::bind("127.0.0.1:0").await.unwrap()],
        None,
    )
    .await;
    let sample = include_bytes!("data/asterix/cat048.raw");
    let sender = UdpSocket::bind("127.0.0.1:0").await.unwrap();
    // Read in process: /metrics asks the consumer, which is held below.
    let dropped = || {
        r.sink
            .telemetry()
            .rejected
            .get_or_create(&RefusalLabels {
                radar: "A".into(),
                reason: "udp_queue_full".into(),
            })
            .get()
    };
    // The consumer held: the queue of one fills, and what the reader cannot queue it
    // must count as dropped.
    let hold = r.pipeline.hold().await.unwrap();
    for _ in 0..3000 {
        sender
            .send_to(sample, r.asterix_udp_addrs[0])
            .await
            .unwrap();
    }
    until(
        "a full queue counted as dropped",
        async || dropped(),
        |d| *d > 0,
    )
    .await;
    drop(hold);
    // Every record read is accepted, a copy (the same datagram again: used once and
    // counted) or dropped: the books balance once the reader and the queue are idle.
    let records = async || {
        let s = get_json(&r, "/api/v1/stats").await;
        let copies: u64 = s["duplicates"]
            .as_array()
            .unwrap()
            .iter()
            .map(|d| d["count"].as_u64().unwrap())
            .sum();
        (
            s["asterix"]["cat048_records"].as_u64().unwrap(),
            s["ingest_queue_depth"].as_u64().unwrap(),
            copies,
        )
    };
    // (read before, read after, queue depth, accepted, dropped, copies)
    let books = until(
        "every record read accounted for",
        async || {
            let (before, _, _) = records().await;
            let accepted = get_json(&r, "/api/v1/radars").await["radars"][0]["plots_received"]
                .as_u64()
                .unwrap();
            let dropped = dropped();
            let (read, depth, copies) = records().await;
            (before, read, depth, accepted, dropped, copies)
        },
        |&(before, read, depth, accepted, dropped, copies)| {
            before == read && depth == 0 && accepted + dropped + copies == read
        },
    )
    .await;
    let (_, read, _, accepted, dropped, copies) = books;
    assert!(dropped > 0 && accepted > 0 && read > dropped, "{books:?}");
    eprintln!("read {read}: accepted {accepted}, copies {copies}, dropped {dropped}");
    r.stop().await;
}

/// A station that floods bad lines and never reads the error replies is dropped once a
/// reply cannot be written within `server.tcp_write_timeout_s`; its slot frees (the
/// per-address cap would otherwise lock its neighbours out) and a station gets in.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_client_that_never_reads_its_errors_is_dropped() {
    let dir = tempfile::tempdir().unwrap();
    let mut cfg = base(&dir);
    cfg.server.tcp_write_timeout_s = 0.5;
    let r = spawn(cfg).await;
    let mut stuck = TcpStream::connect(r.tcp_addr).await.unwrap();
    // Far more error replies than the socket buffers hold; the writer blocks once the
    // server stops reading, and fails when the server drops the connection.
    let flood = tokio::spawn(async move {
        let lines = "not json\n".repeat(100_000);
        for _ in 0..100 {
            if stuck.write_all(lines.as_bytes()).await.is_err() {
                return true;
            }
        }
        false
    });
    assert!(
        tokio::time::timeout(Duration::from_secs(60), flood)
            .await
            .expect("the server dropped the connection")
            .unwrap(),
        "the flood went through without the connection being dropped"
    );
    let client = reqwest::Client::new();
    common::until(
        "the slot is free",
        async || common::get_json_on(&client, &r, "/api/v1/stats").await["tcp_connections"].clone(),
        |n| *n == 0,
    )
    .await;
    let mut station = TcpStream::connect(r.tcp_addr).await.unwrap();
    station
        .write_all(
            b"{\"radar\":\"A\",\"time\":1700000000.0,\"range_m\":50000.0,\"azimuth_deg\":10.0}\n",
        )
        .await
        .unwrap();
    drop(station);
    common::wait_for_plots(&r, 1).await;
    let text = metrics(&r).await;
    assert!(
        text.lines().any(|l| l
            == "gridlock_ingest_rejected_total{radar=\"unknown\",reason=\"replies_not_read\"} 1"),
        "the dropped connection is counted:\n{text}"
    );
    r.stop().await;
}

/// Blank lines do not keep an unauthenticated connection open past the header timeout.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn an_unauthenticated_connection_has_the_header_timeout_to_say_who_it_is() {
    let dir = tempfile::tempdir().unwrap();
    let mut c = Config::from_toml(&gridlock::config::fixture::network_toml(
        &gridlock::config::fixture::plain(&["A"]),
        "",
        "[[auth.station]]\nname = \"a\"\ntoken = \"station-a-0123456789\"\nradars = [\"A\"]\n\
         [[auth.operator]]\nname = \"ops\"\ntoken = \"operator-0123456789\"\n",
    ))
    .unwrap();
    c.server.header_timeout_s = 0.5;
    let r = spawn(config(&dir.path().join("gridlock.db"), &c)).await;
    let mut idle = TcpStream::connect(r.tcp_addr).await.unwrap();
    let (mut read, mut write) = idle.split();
    let talk = async {
        // A blank line every 50 ms, for far longer than the header timeout.
        for _ in 0..1200 {
            if write.write_all(b"\n").await.is_err() {
                break;
            }
            tokio::time::sleep(Duration::from_millis(50)).await;
        }
    };
    let mut out = Vec::new();
    tokio::select! {
        _ = talk => panic!("the server kept the connection open"),
        _ = read.read_to_end(&mut out) => {}
    }
    r.stop().await;
}

/// A station cannot grow memory without bound: identities have a length cap, and new
/// tracks stop at the per-radar and total caps (counted per radar), so one radar cannot
/// take every track.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn identities_and_tracks_are_bounded() {
    let dir = tempfile::tempdir().unwrap();
    let mut c = Config::from_toml(&gridlock::config::fixture::network_toml(
        &gridlock::config::fixture::plain(&["A", "B"]),
        "",
        "",
    ))
    .unwrap();
    c.server.max_tracks = 50;
    c.server.max_tracks_per_radar = 30;
    let r = spawn(config(&dir.path().join("gridlock.db"), &c)).await;
    let client = reqwest::Client::new();
    let plot = |radar: &str, target: &str| {
        format!(
            "{{\"radar\":\"{radar}\",\"time\":1700000000.0,\"range_m\":50000.0,\"azimuth_deg\":10.0,\"target\":\"{target}\"}}\n"
        )
    };
    let post = |body: String| {
        client
            .post(common::url(&r, "/api/v1/plots"))
            .header("content-type", "application/x-ndjson")
            .body(body)
            .send()
    };
    let long = post(plot("A", &"x".repeat(65))).await.unwrap();
    assert_eq!(long.status(), 422);
    assert_eq!(
        long.json::<serde_json::Value>().await.unwrap()["field"],
        "target"
    );
    let many = |radar: &str| -> String {
        (0..100)
            .map(|i| plot(radar, &format!("{radar}{i}")))
            .collect()
    };
    assert_eq!(post(many("A")).await.unwrap().status(), 202);
    common::wait_for_plots(&r, 100).await;
    assert_eq!(get_json(&r, "/api/v1/stats").await["tracks"], 30);
    assert_eq!(post(many("B")).await.unwrap().status(), 202);
    common::wait_for_plots(&r, 200).await;
    assert_eq!(get_json(&r, "/api/v1/stats").await["tracks"], 50);
    let text = metrics(&r).await;
    for (radar, refused) in [("A", 70), ("B", 80)] {
        let line = format!("gridlock_tracks_refused_total{{radar=\"{radar}\"}} {refused}");
        assert!(text.lines().any(|l| l == line), "{line} in\n{text}");
    }
    r.stop().await;
}

/// An HTTP request on a new connection from `from`: the status line, or "" when the
/// server closed the connection without an answer.
async fn healthz_from(r: &gridlock::runtime::Running, from: &str) -> (TcpStream, String) {
    let socket = tokio::net::TcpSocket::new_v4().unwrap();
    socket.bind(format!("{from}:0").parse().unwrap()).unwrap();
    let mut s = socket.connect(r.http_addr).await.unwrap();
    let _ = s
        .write_all(b"GET /healthz HTTP/1.1\r\nHost: x\r\n\r\n")
        .await;
    let mut buf = [0u8; 256];
    let n = tokio::time::timeout(Duration::from_secs(20), s.read(&mut buf))
        .await
        .expect("an answer or a close")
        .unwrap_or(0);
    let status = String::from_utf8_lossy(&buf[..n])
        .lines()
        .next()
        .unwrap_or("")
        .to_string();
    (s, status)
}

/// `server.http_max_connections` counts every address: past it a connection is closed
/// at once (another address than the ones holding the slots, so the per-address cap is
/// not what closes it), and a slot freed is taken again.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn http_connections_beyond_the_total_cap_are_closed() {
    let dir = tempfile::tempdir().unwrap();
    let mut cfg = base(&dir);
    cfg.server.header_timeout_s = 30.0;
    cfg.server.http_max_connections = 2;
    let r = spawn(cfg).await;
    let (first, status) = healthz_from(&r, "127.0.0.1").await;
    assert_eq!(status, "HTTP/1.1 200 OK");
    let (_second, status) = healthz_from(&r, "127.0.0.1").await;
    assert_eq!(status, "HTTP/1.1 200 OK");
    let (_, status) = healthz_from(&r, "127.0.0.2").await;
    assert_eq!(status, "", "no answer beyond the total cap");
    drop(first);
    until(
        "a freed slot is taken again",
        async || healthz_from(&r, "127.0.0.2").await,
        |h| h.1 == "HTTP/1.1 200 OK",
    )
    .await;
    r.stop().await;
}

/// `server.max_target_bytes` holds over TCP as over HTTP: the line is refused with an
/// error naming `target`, the stream goes on, and a plot within it is kept.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_long_identity_over_tcp_is_refused_naming_target() {
    let dir = tempfile::tempdir().unwrap();
    let mut cfg = base(&dir);
    cfg.server.tcp_max_line_bytes = 4096;
    let limit = cfg.server.max_target_bytes;
    let r = spawn(cfg).await;
    let (read, mut write) = TcpStream::connect(r.tcp_addr).await.unwrap().into_split();
    let plot = |target: &str| {
        format!(
            "{{\"radar\":\"A\",\"time\":1700000000.0,\"range_m\":50000.0,\"azimuth_deg\":10.0,\"target\":\"{target}\"}}\n"
        )
    };
    write
        .write_all(plot(&"x".repeat(limit + 1)).as_bytes())
        .await
        .unwrap();
    let mut reader = BufReader::new(read);
    let mut line = String::new();
    reader.read_line(&mut line).await.unwrap();
    let reply: serde_json::Value = serde_json::from_str(&line).unwrap();
    assert_eq!(reply["field"], "target", "{reply}");
    assert_eq!(reply["line"], 1, "{reply}");
    write
        .write_all(plot(&"y".repeat(limit)).as_bytes())
        .await
        .unwrap();
    common::wait_for_plots(&r, 1).await;
    assert_eq!(
        get_json(&r, "/api/v1/radars").await["radars"][0]["plots_received"],
        1
    );
    r.stop().await;
}
