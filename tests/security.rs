//! Authentication and exposure against the real service on loopback: station tokens
//! bound to radars over HTTP and the TCP handshake, operator tokens for state changes and
//! (when configured) reads, tokens never printed, refusal to listen off loopback without
//! tokens, ASTERIX accepted only from a radar's configured sources.

use std::time::Duration;

use gridlock::config::{Config, fixture};
use gridlock::runtime::{Listeners, start};
use serde_json::Value;
use tokio::io::{AsyncBufReadExt, AsyncWriteExt, BufReader};
use tokio::net::{TcpListener, TcpStream, UdpSocket};

mod common;
use common::{config, get_json, metrics, spawn, spawn_with, taken, until, url, wait_for_plots};

const STATION_B: &str = "station-b-0123456789";
const OPERATOR: &str = "operator-0123456789";

fn secured(operator_reads: bool) -> String {
    fixture::network_toml(
        &[
            fixture::TestRadar { id: "A", extra: "" },
            fixture::TestRadar {
                id: "B",
                extra: "sac = 25\nsic = 201\nsources = [\"127.0.0.2\"]",
            },
        ],
        "",
        &format!(
            r#"
[auth]
operator_reads = {operator_reads}
[[auth.station]]
name = "b-site"
token = "{STATION_B}"
radars = ["B"]
[[auth.operator]]
name = "ops"
token_env = "TEST_GRIDLOCK_OPERATOR"
"#
        ),
    )
}

fn load(text: &str, dir: &tempfile::TempDir) -> Config {
    let env = vec![("TEST_GRIDLOCK_OPERATOR".to_string(), OPERATOR.to_string())];
    let c = Config::from_toml_with_env(text, "test", env.into_iter()).unwrap();
    config(&dir.path().join("gridlock.db"), &c)
}

fn plot(radar: &str) -> String {
    format!(r#"{{"radar":"{radar}","time":1700000000.0,"range_m":50000.0,"azimuth_deg":10.0}}"#)
}

async fn post(
    r: &gridlock::runtime::Running,
    path: &str,
    token: Option<&str>,
    body: String,
) -> (u16, Value, Option<String>) {
    let mut req = reqwest::Client::new()
        .post(url(r, path))
        .header("content-type", "application/x-ndjson")
        .body(body);
    if let Some(t) = token {
        req = req.bearer_auth(t);
    }
    let resp = req.send().await.unwrap();
    let status = resp.status().as_u16();
    let challenge = resp
        .headers()
        .get("www-authenticate")
        .map(|v| v.to_str().unwrap().to_string());
    (status, resp.json().await.unwrap_or(Value::Null), challenge)
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn station_and_operator_tokens_over_http() {
    let dir = tempfile::tempdir().unwrap();
    let cfg = load(&secured(false), &dir);
    assert!(
        !format!("{cfg:?}").contains(STATION_B),
        "a token in the config's Debug"
    );
    assert!(!format!("{cfg:?}").contains(OPERATOR));
    let r = spawn(cfg).await;

    let (s, _, challenge) = post(&r, "/api/v1/plots", None, plot("B")).await;
    assert_eq!((s, challenge.as_deref()), (401, Some("Bearer")));
    let (s, _, _) = post(
        &r,
        "/api/v1/plots",
        Some("wrong-token-0123456789"),
        plot("B"),
    )
    .await;
    assert_eq!(s, 401);
    let (s, body, _) = post(
        &r,
        "/api/v1/plots",
        Some(STATION_B),
        format!("{}\n{}", plot("B"), plot("A")),
    )
    .await;
    assert_eq!(s, 403, "{body}");
    assert_eq!(body["index"], 1, "{body}");
    let (s, body, _) = post(&r, "/api/v1/plots", Some(STATION_B), plot("B")).await;
    assert_eq!((s, body["accepted"].as_u64()), (202, Some(1)));
    let (s, _, _) = post(&r, "/api/v1/plots", Some(OPERATOR), plot("B")).await;
    assert_eq!(s, 403, "operators are not stations");
    let (s, _, _) = post(&r, "/api/v1/reference", Some(STATION_B), String::new()).await;
    assert_eq!(s, 403, "B may not send references");
    wait_for_plots(&r, 1).await;
    // Nothing of a refused batch was kept: B's one plot is the accepted one (not a copy
    // of the refused batch's first line), A has none.
    let radars = get_json(&r, "/api/v1/radars").await;
    assert_eq!(radars["radars"][0]["plots_received"], 0, "{radars}");
    assert_eq!(radars["radars"][1]["plots_received"], 1, "{radars}");
    let stats = get_json(&r, "/api/v1/stats").await;
    assert_eq!(stats["duplicates"], serde_json::json!([]), "{stats}");

    let (s, _, _) = post(&r, "/api/v1/registration/run", None, String::new()).await;
    assert_eq!(s, 401);
    let (s, _, _) = post(
        &r,
        "/api/v1/registration/run",
        Some(STATION_B),
        String::new(),
    )
    .await;
    assert_eq!(s, 403);
    let (s, body, _) = post(
        &r,
        "/api/v1/registration/run",
        Some(OPERATOR),
        String::new(),
    )
    .await;
    assert_eq!(s, 200, "{body}");
    // Reads are open unless operator_reads.
    assert!(get_json(&r, "/api/v1/biases").await["biases"].is_array());
    let prom = metrics(&r).await;
    assert!(prom.contains(r#"reason="forbidden""#) && prom.contains(r#"reason="unauthenticated""#));
    assert!(!prom.contains(STATION_B) && !prom.contains(OPERATOR));
    r.stop().await;

    let dir = tempfile::tempdir().unwrap();
    let r = spawn(load(&secured(true), &dir)).await;
    let resp = reqwest::get(url(&r, "/api/v1/biases")).await.unwrap();
    assert_eq!(resp.status(), 401);
    let resp = reqwest::Client::new()
        .get(url(&r, "/api/v1/biases"))
        .bearer_auth(OPERATOR)
        .send()
        .await
        .unwrap();
    assert_eq!(resp.status(), 200);
    assert_eq!(
        reqwest::get(url(&r, "/healthz")).await.unwrap().status(),
        200
    );
    r.stop().await;
}

async fn read_line(reader: &mut BufReader<tokio::net::tcp::OwnedReadHalf>) -> Option<Value> {
    let mut line = String::new();
    let n = tokio::time::timeout(Duration::from_secs(20), reader.read_line(&mut line))
        .await
        .expect("an answer")
        .unwrap();
    (n > 0).then(|| serde_json::from_str(&line).unwrap())
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn tcp_handshake_binds_the_stream_to_the_station() {
    let dir = tempfile::tempdir().unwrap();
    let r = spawn(load(&secured(false), &dir)).await;

    // No handshake: one error line and the connection closes.
    let (read, mut write) = TcpStream::connect(r.tcp_addr).await.unwrap().into_split();
    let mut reader = BufReader::new(read);
    write
        .write_all(format!("{}\n", plot("B")).as_bytes())
        .await
        .unwrap();
    let answer = read_line(&mut reader).await.unwrap();
    assert!(
        answer["error"].as_str().unwrap().contains("token"),
        "{answer}"
    );
    assert_eq!(read_line(&mut reader).await, None);

    // With B's token: B's plots are kept, A's get an error line, the stream goes on.
    let (read, mut write) = TcpStream::connect(r.tcp_addr).await.unwrap().into_split();
    let mut reader = BufReader::new(read);
    let text = format!(
        "{{\"token\":\"{STATION_B}\"}}\n{}\n{}\n{}\n",
        plot("B"),
        plot("A"),
        plot("B")
    );
    write.write_all(text.as_bytes()).await.unwrap();
    let answer = read_line(&mut reader).await.unwrap();
    assert_eq!(answer["line"], 3, "{answer}");
    assert!(
        answer["error"].as_str().unwrap().contains("radar A"),
        "{answer}"
    );
    write.shutdown().await.unwrap();
    wait_for_plots(&r, 2).await;
    assert_eq!(taken(&r, 0).await, 0);
    assert_eq!(taken(&r, 1).await, 2);
    r.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn refuses_to_listen_off_loopback_without_tokens() {
    let dir = tempfile::tempdir().unwrap();
    let open =
        Config::from_toml(&gridlock::config::fixture::one_radar("sac = 25\nsic = 201")).unwrap();
    let cfg = config(&dir.path().join("gridlock.db"), &open);
    let listeners = Listeners {
        http: TcpListener::bind("0.0.0.0:0").await.unwrap(),
        tcp: TcpListener::bind("127.0.0.1:0").await.unwrap(),
        asterix_udp: Vec::new(),
        asterix_tcp: None,
    };
    let err = start(cfg.clone(), listeners, None)
        .await
        .err()
        .expect("refused");
    assert!(err.to_string().contains("without authentication"), "{err}");
    // ASTERIX off loopback needs each radar's sources, tokens or not.
    let listeners = Listeners {
        http: TcpListener::bind("127.0.0.1:0").await.unwrap(),
        tcp: TcpListener::bind("127.0.0.1:0").await.unwrap(),
        asterix_udp: vec![UdpSocket::bind("0.0.0.0:0").await.unwrap()],
        asterix_tcp: None,
    };
    let err = start(cfg.clone(), listeners, None)
        .await
        .err()
        .expect("refused");
    assert!(
        err.to_string().contains("radar A has no `sources`"),
        "{err}"
    );
    // A multicast group, joined on loopback: its socket listens on every address, so
    // the same holds.
    let group = gridlock::config::Multicast {
        group: "239.255.77.2".parse().unwrap(),
        port: 0,
        interface: "127.0.0.1".parse().unwrap(),
    };
    let listeners = Listeners {
        http: TcpListener::bind("127.0.0.1:0").await.unwrap(),
        tcp: TcpListener::bind("127.0.0.1:0").await.unwrap(),
        asterix_udp: vec![gridlock::ingest::asterix::listen::bind_multicast(&group).unwrap()],
        asterix_tcp: None,
    };
    let err = start(cfg, listeners, None).await.err().expect("refused");
    assert!(
        err.to_string().contains("radar A has no `sources`"),
        "{err}"
    );
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn asterix_only_from_the_radars_sources() {
    let dir = tempfile::tempdir().unwrap();
    let cfg = load(&secured(false), &dir);
    let r = spawn_with(
        cfg,
        vec![UdpSocket::bind("127.0.0.1:0").await.unwrap()],
        None,
    )
    .await;
    let sample = include_bytes!("data/asterix/cat048.raw");
    // B's SAC/SIC from 127.0.0.1, while B's only source is 127.0.0.2.
    let sender = UdpSocket::bind("127.0.0.1:0").await.unwrap();
    sender
        .send_to(sample, r.asterix_udp_addrs[0])
        .await
        .unwrap();
    let from_2 = UdpSocket::bind("127.0.0.2:0").await.unwrap();
    from_2
        .send_to(sample, r.asterix_udp_addrs[0])
        .await
        .unwrap();
    wait_for_plots(&r, 1).await;
    until(
        "both datagrams read",
        async || get_json(&r, "/api/v1/stats").await["asterix"]["datagrams"].clone(),
        |n| *n == 2,
    )
    .await;
    let prom = metrics(&r).await;
    assert!(
        prom.contains(r#"radar="B",reason="asterix_source_not_allowed"} 1"#),
        "{prom}"
    );
    assert_eq!(
        get_json(&r, "/api/v1/radars").await["radars"][1]["plots_received"],
        1
    );
    r.stop().await;
}

/// Unauthenticated connections cannot lock a station out (with tokens and four
/// connections a host): a line that is not a handshake (here not UTF-8) is answered and
/// closed at once; silent connections live within an allowance of their own, the oldest
/// closed when a newer one needs room; the per-address cap counts authenticated stations.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn unauthenticated_connections_never_take_a_stations_slot() {
    let dir = tempfile::tempdir().unwrap();
    let mut c = load(&secured(false), &dir);
    c.server.max_connections_per_address = 4;
    c.server.tcp_max_unauthenticated_per_address = 4;
    let r = spawn(c).await;

    // Junk instead of a handshake, and the replies never read: closed at once.
    let mut junk = Vec::new();
    for _ in 0..4 {
        let mut s = TcpStream::connect(r.tcp_addr).await.unwrap();
        s.write_all(b"\xff\xfe\x00junk\n").await.unwrap();
        junk.push(s);
    }
    for s in junk {
        let (read, _write) = s.into_split();
        let mut reader = BufReader::new(read);
        let answer = read_line(&mut reader).await.unwrap();
        assert!(
            answer["error"].as_str().unwrap().contains("token"),
            "{answer}"
        );
        assert_eq!(
            read_line(&mut reader).await,
            None,
            "closed after the refusal"
        );
    }
    // Four silent connections fill the address's unauthenticated allowance.
    let mut silent = Vec::new();
    for _ in 0..4 {
        silent.push(TcpStream::connect(r.tcp_addr).await.unwrap());
    }
    // Stations from the same address still get in, four of them (the authenticated cap),
    // each closing the oldest silent connection to make room for its handshake.
    let mut stations = Vec::new();
    for i in 0..4 {
        let (read, mut write) = TcpStream::connect(r.tcp_addr).await.unwrap().into_split();
        write
            .write_all(format!("{{\"token\":\"{STATION_B}\"}}\n{}\n", plot("B")).as_bytes())
            .await
            .unwrap();
        wait_for_plots(&r, i + 1).await;
        stations.push((read, write));
    }
    for s in silent {
        let (read, _write) = s.into_split();
        assert_eq!(
            read_line(&mut BufReader::new(read)).await,
            None,
            "a silent connection was closed for a station"
        );
    }
    // A fifth station from this address is over the authenticated cap: told so.
    let (read, mut write) = TcpStream::connect(r.tcp_addr).await.unwrap().into_split();
    write
        .write_all(format!("{{\"token\":\"{STATION_B}\"}}\n{}\n", plot("B")).as_bytes())
        .await
        .unwrap();
    let mut reader = BufReader::new(read);
    let answer = read_line(&mut reader).await.unwrap();
    assert_eq!(
        answer["error"], "too many connections from this address",
        "{answer}"
    );
    assert_eq!(read_line(&mut reader).await, None);
    assert_eq!(taken(&r, 1).await, 4);
    drop(stations);
    r.stop().await;
}

/// Tokens never reach the log, at the most verbose level: not the configured ones (in
/// the file or from the environment), not a wrong one a client sent, over HTTP or the
/// TCP handshake, refused or accepted.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn tokens_are_never_logged() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("secured.toml");
    std::fs::write(&path, secured(false)).unwrap();
    const WRONG: &str = "wrong-token-0123456789";
    let mut s = common::start_binary_with(
        &path,
        &[
            (
                "GRIDLOCK_SERVER__DATABASE",
                format!("sqlite://{}", dir.path().join("gridlock.db").display()),
            ),
            ("GRIDLOCK_REGISTRATION__INTERVAL_S", "100000".into()),
            ("TEST_GRIDLOCK_OPERATOR", OPERATOR.into()),
            ("RUST_LOG", "trace".into()),
        ],
    );
    let client = reqwest::Client::new();
    for token in [STATION_B, WRONG, OPERATOR] {
        let _ = client
            .post(s.url("/api/v1/plots"))
            .bearer_auth(token)
            .header("content-type", "application/x-ndjson")
            .body(plot("B"))
            .send()
            .await
            .unwrap();
        let mut tcp = TcpStream::connect(&s.tcp).await.unwrap();
        let text = format!("{{\"token\":\"{token}\"}}\n{}\n", plot("A"));
        tcp.write_all(text.as_bytes()).await.unwrap();
        let mut answer = String::new();
        let _ = BufReader::new(tcp).read_line(&mut answer).await;
    }
    let run = client
        .post(s.url("/api/v1/registration/run"))
        .bearer_auth(OPERATOR)
        .send()
        .await
        .unwrap();
    assert_eq!(run.status(), 200);
    s.terminate();
    let log = s.log.lock().unwrap().join("\n");
    // The negative control: the log was read, refusals and the run are in it.
    assert!(log.contains("TRACE") || log.contains("DEBUG"), "{log}");
    assert!(log.contains("registration run"), "{log}");
    for token in [STATION_B, WRONG, OPERATOR] {
        assert!(!log.contains(token), "{token} in the log:\n{log}");
    }
}

/// The token rules of docs/SECURITY.md, at load: at least 16 characters (given or from
/// the environment), exactly one way to give it, an environment variable that is set
/// (and, starting with GRIDLOCK_, without `__`), no token shared by two principals, and
/// `radars` only for stations; each refusal names the key. The configuration the variations start from loads.
#[test]
fn token_rules_are_enforced_at_load() {
    let radars = fixture::network_toml(&fixture::plain(&["A"]), "", "");
    let load = |auth: &str, env: &[(&str, &str)]| {
        let env = env.iter().map(|(k, v)| (k.to_string(), v.to_string()));
        Config::from_toml_with_env(&format!("{radars}\n{auth}"), "test", env)
            .map(drop)
            .map_err(|e| e.to_string())
    };
    let station =
        |token: &str| format!("[[auth.station]]\nname = \"a\"\n{token}\nradars = [\"A\"]\n");
    let operator = |token: &str| format!("[[auth.operator]]\nname = \"ops\"\n{token}\n");
    let good = format!(
        "{}{}",
        station(r#"token = "station-a-0123456789""#),
        operator(r#"token_env = "OPS_TOKEN""#)
    );
    assert_eq!(load(&good, &[("OPS_TOKEN", OPERATOR)]), Ok(()));
    let refused = |auth: String, env: &[(&str, &str)], key: &str, why: &str| {
        let e = load(&auth, env).expect_err(&auth);
        assert!(e.contains(key) && e.contains(why), "{e}");
    };
    refused(
        station(r#"token = "short""#),
        &[],
        "auth.station[0]",
        "16 characters",
    );
    refused(
        operator(r#"token_env = "OPS_TOKEN""#),
        &[("OPS_TOKEN", "short")],
        "auth.operator[0]",
        "$OPS_TOKEN needs at least 16",
    );
    refused(
        operator(r#"token_env = "OPS_TOKEN""#),
        &[],
        "auth.operator[0]",
        "OPS_TOKEN is not set",
    );
    refused(
        station("token = \"station-a-0123456789\"\ntoken_env = \"X\""),
        &[("X", OPERATOR)],
        "auth.station[0]",
        "exactly one of",
    );
    refused(
        format!(
            "{}{}",
            station(r#"token = "station-a-0123456789""#),
            operator(r#"token = "station-a-0123456789""#)
        ),
        &[],
        "auth",
        "two principals share a token",
    );
    // An environment name starting with GRIDLOCK_ holds no `__` (which marks overrides).
    let ops = operator(r#"token_env = "GRIDLOCK_OPS_TOKEN""#);
    assert_eq!(load(&ops, &[("GRIDLOCK_OPS_TOKEN", OPERATOR)]), Ok(()));
    let e = load(
        &operator(r#"token_env = "GRIDLOCK_OPS__TOKEN""#),
        &[("GRIDLOCK_OPS__TOKEN", OPERATOR)],
    )
    .expect_err("an override name");
    // Read as an override of a section `ops`, which does not exist; the value unsaid.
    assert!(e.contains("unknown field `ops`"), "{e}");
    assert!(!e.contains(OPERATOR), "the token in the error: {e}");
    refused(
        operator("token = \"operator-0123456789\"\nradars = [\"A\"]"),
        &[],
        "auth.operator[0]",
        "radars and references are for stations",
    );
}
