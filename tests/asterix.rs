//! ASTERIX end to end against the real service on loopback: the five-radar scenario as
//! CAT048 plots and CAT021 references over UDP registers within 3 sigma of the truth, as
//! with JSON; the real capture over TCP is read completely with its CAT034 status; a
//! broken block is counted and ends only its own stream; a station whose clock runs
//! ahead lands a day behind, stale and counted.

use std::path::Path;
use std::time::Duration;

use gridlock::config::{Destination, fixture};
use gridlock::ingest::asterix::render::render;
use gridlock::runtime::Running;
use gridlock::simulate::Scenario;
use serde_json::Value;
use tokio::io::AsyncWriteExt;
use tokio::net::{TcpListener, TcpStream, UdpSocket};

mod common;
use common::{check_biases, config, get_json, metrics, run_now, spawn_with, until, wait_for_plots};

/// The five-radar scenario with SAC/SIC on every radar and the flat frame's origin.
fn scenario() -> Scenario {
    scenario_with("")
}

/// [`scenario`] with `extra` TOML appended (an `[asterix]` table, say).
fn scenario_with(extra: &str) -> Scenario {
    let mut text = std::fs::read_to_string("config/scenarios/five-radar.toml").unwrap() + extra;
    text = text.replacen(
        "mode = \"sequential\"\n",
        "mode = \"sequential\"\norigin_lat_deg = 48.0\norigin_lon_deg = 2.0\n",
        1,
    );
    for (i, id) in ["A", "B", "C", "D", "E"].iter().enumerate() {
        text = text.replacen(
            &format!("[[radar]]\nid = \"{id}\"\n"),
            &format!("[[radar]]\nid = \"{id}\"\nsac = 25\nsic = {}\n", 201 + i),
            1,
        );
    }
    Scenario::parse(
        &text,
        "five-radar with SAC/SIC",
        Some(Path::new("config/scenarios")),
    )
    .unwrap()
}

async fn stats(r: &Running) -> Value {
    get_json(r, "/api/v1/stats").await
}

/// Waits until the service has read `n` datagrams.
async fn wait_for_datagrams(r: &Running, n: u64) {
    until(
        "datagrams",
        async || stats(r).await["asterix"]["datagrams"].as_u64(),
        |d| d.is_some_and(|d| d >= n),
    )
    .await;
}

/// The service on a fresh database in `dir` with one ASTERIX UDP listener.
async fn over_udp(
    dir: &tempfile::TempDir,
    base: &gridlock::config::Config,
) -> (gridlock::config::Config, Running) {
    let cfg = config(&dir.path().join("gridlock.db"), base);
    let udp = UdpSocket::bind("127.0.0.1:0").await.unwrap();
    let r = spawn_with(cfg.clone(), vec![udp], None).await;
    (cfg, r)
}

/// Sends the datagrams to the service's UDP listener. UDP has no flow control: a few
/// datagrams in flight at a time, so none is lost.
async fn send_paced(r: &Running, datagrams: &[gridlock::ingest::asterix::render::Rendered]) {
    let sender = UdpSocket::bind("127.0.0.1:0").await.unwrap();
    for (i, chunk) in datagrams.chunks(16).enumerate() {
        for d in chunk {
            sender
                .send_to(&d.datagram, r.asterix_udp_addrs[0])
                .await
                .unwrap();
        }
        wait_for_datagrams(r, (i * 16 + chunk.len()) as u64).await;
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn five_radars_over_udp_register_within_three_sigma() {
    let dir = tempfile::tempdir().unwrap();
    let s = scenario();
    let out = s.run();
    let cat063 = UdpSocket::bind("127.0.0.1:0").await.unwrap();
    let mut base = s.config.clone();
    base.asterix.cat063_destinations = vec![Destination::Udp(cat063.local_addr().unwrap())];
    let (cfg, r) = over_udp(&dir, &base).await;
    // Stamped as if it ended now: the service resolves times of day on its clock, and
    // none may lie ahead of it.
    let datagrams = render(
        &cfg,
        &out.plots,
        &out.references,
        common::now_s() - s.span().1,
        1400,
    );
    let plots: usize = datagrams.iter().map(|d| d.plots).sum();
    assert_eq!(plots, out.plots.len());
    send_paced(&r, &datagrams).await;
    wait_for_plots(&r, out.plots.len() as u64).await;
    let st = stats(&r).await;
    assert_eq!(st["asterix"]["decode_errors"], 0, "{st}");
    assert_eq!(
        st["asterix"]["cat021_records"].as_u64().unwrap() as usize,
        out.references.len()
    );
    assert_eq!(
        st["buffer_reference_points"].as_u64().unwrap() as usize,
        out.references.len()
    );

    let run = run_now(&r).await;
    assert_eq!(run["run"]["accepted"], 5, "{run}");
    let biases = get_json(&r, "/api/v1/biases").await;
    check_biases(&biases, &out);
    let sent = cat063_matches_the_biases(&cat063, &biases).await;
    cat063_read_back_is_beside_the_biases(&r, &sent).await;
    r.stop().await;
}

/// CAT063 to a TCP receiver (`tcp://` in `cat063_destinations`): gridlock connects and
/// streams every radar's record in ASTERIX blocks, and connects again after the receiver
/// drops the connection.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn cat063_streams_to_a_tcp_receiver_and_connects_again() {
    use tokio::io::AsyncReadExt;
    let dir = tempfile::tempdir().unwrap();
    let s = scenario_with("\n[asterix]\ncat063_period_s = 0.2\n");
    let receiver = tokio::net::TcpListener::bind("127.0.0.1:0").await.unwrap();
    let mut base = s.config.clone();
    base.asterix.cat063_destinations = vec![Destination::Tcp(receiver.local_addr().unwrap())];
    let (_, r) = over_udp(&dir, &base).await;
    for connection in 0..2 {
        let (mut stream, _) = tokio::time::timeout(Duration::from_secs(60), receiver.accept())
            .await
            .expect("gridlock connects")
            .unwrap();
        let mut sics = std::collections::BTreeSet::new();
        let mut pending = Vec::new();
        let mut buf = vec![0u8; 4096];
        while sics.len() < 5 {
            let n = tokio::time::timeout(Duration::from_secs(60), stream.read(&mut buf))
                .await
                .expect("a record every period")
                .unwrap();
            assert!(n > 0, "connection {connection} closed by gridlock");
            pending.extend_from_slice(&buf[..n]);
            // Whole blocks only: ASTERIX's length field frames them on the stream.
            while pending.len() >= 3 {
                let len = usize::from(u16::from_be_bytes([pending[1], pending[2]]));
                if pending.len() < len {
                    break;
                }
                let block: Vec<u8> = pending.drain(..len).collect();
                gridlock::asterix::decode(&block, |e| match e {
                    gridlock::asterix::Event::Record { message, .. } => {
                        let m = message.to_json();
                        assert_eq!(m["category"], 63, "{m}");
                        sics.insert(m["I050"]["SIC"].as_u64().unwrap());
                    }
                    other => panic!("CAT063 over TCP: {other:?}"),
                });
            }
        }
        assert_eq!(
            sics.into_iter().collect::<Vec<_>>(),
            [201, 202, 203, 204, 205]
        );
    }
    r.stop().await;
}

/// gridlock's own CAT063 sent back to it, as another system's would come: every radar
/// shows it in `reported_by`, within one LSB of the estimate in force.
async fn cat063_read_back_is_beside_the_biases(r: &Running, datagrams: &[Vec<u8>]) {
    let sender = UdpSocket::bind("127.0.0.1:0").await.unwrap();
    for d in datagrams {
        sender.send_to(d, r.asterix_udp_addrs[0]).await.unwrap();
    }
    let biases = until(
        "CAT063 read back",
        async || get_json(r, "/api/v1/biases").await,
        |b| {
            b["biases"].as_array().unwrap().iter().all(|e| {
                e["reported_by"]
                    .as_array()
                    .is_some_and(|x| x.len() == 1 && x[0]["status"] == "operational")
            })
        },
    )
    .await;
    for b in biases["biases"].as_array().unwrap() {
        let x = &b["reported_by"][0];
        assert_eq!(
            (x["system_sac"].as_u64(), x["system_sic"].as_u64()),
            (Some(0), Some(1)),
            "{x}"
        );
        let d = &x["difference"];
        assert!(
            d["range_bias_nm"].as_f64().unwrap().abs() <= 1.0 / 128.0,
            "{x}"
        );
        assert!(
            d["azimuth_bias_deg"].as_f64().unwrap().abs() <= 360.0 / 65_536.0,
            "{x}"
        );
        assert!(
            d["range_bias_sigmas"].is_f64() && d["azimuth_bias_sigmas"].is_f64(),
            "{x}"
        );
        // gridlock's model holds the gain at zero: nothing to compare it with.
        assert!(
            d["range_gain"].is_null() && x["ssr_range_gain"] == 0.0,
            "{x}"
        );
    }
}

/// Reads CAT063 until every radar is said operational (the run's publication sends
/// them at once), then checks each bias item against `/api/v1/biases` within one LSB.
/// Returns the datagram that said them all operational.
async fn cat063_matches_the_biases(socket: &UdpSocket, biases: &Value) -> Vec<Vec<u8>> {
    let mut latest: std::collections::BTreeMap<u64, Value> = Default::default();
    let mut datagrams = Vec::new();
    let mut buf = vec![0u8; 65_536];
    while latest.len() < 5
        || latest
            .values()
            .any(|m| m["I060"]["status"] != "operational")
    {
        let n = tokio::time::timeout(Duration::from_secs(60), socket.recv(&mut buf))
            .await
            .expect("CAT063 every period and on every run")
            .unwrap();
        gridlock::asterix::decode(&buf[..n], |e| match e {
            gridlock::asterix::Event::Record { message, .. } => {
                let m = message.to_json();
                assert_eq!(m["category"], 63, "{m}");
                latest.insert(m["I050"]["SIC"].as_u64().unwrap(), m);
            }
            other => panic!("CAT063 out: {other:?}"),
        });
        datagrams.push(buf[..n].to_vec());
    }
    let nm = 1852.0;
    for (i, b) in biases["biases"].as_array().unwrap().iter().enumerate() {
        let m = &latest[&(201 + i as u64)];
        let p = &b["params"];
        let within = |sent: &Value, value: f64, lsb: f64| {
            let sent = sent.as_f64().unwrap_or_else(|| panic!("{m}"));
            assert!((sent - value).abs() <= lsb, "{m} vs {b}");
        };
        within(
            &m["I080"]["SRB"],
            p["range_offset_m"].as_f64().unwrap() / nm,
            1.0 / 128.0,
        );
        within(
            &m["I080"]["SRG"],
            p["range_gain"].as_f64().unwrap_or(0.0),
            1e-5,
        );
        within(
            &m["I081"]["SAB"],
            p["azimuth_offset_deg"].as_f64().unwrap(),
            360.0 / 65_536.0,
        );
        // What gridlock does not estimate is left out, never sent as zero.
        assert_eq!(m["I070"].is_null(), p["time_offset_s"].is_null(), "{m}");
        assert!(m["I090"].is_null() && m["I091"].is_null() && m["I092"].is_null());
        assert_eq!(m["I010"]["SIC"], 1);
    }
    // The last one carries every radar's operational status (five records fit one).
    datagrams.split_off(datagrams.len() - 1)
}

/// docs/FAILURE-MODES.md "ASTERIX from a station whose clock runs ahead": B's CAT048
/// stamped ahead of the service's clock (its times of day carry no date) resolves
/// almost a day behind, so every one of its plots is dropped as stale and
/// counted for B; the other radars' plots, stamped to end now, are all kept, and the
/// data time never passes the wall clock.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn cat048_from_a_station_clock_ahead_lands_a_day_behind_and_is_counted() {
    let dir = tempfile::tempdir().unwrap();
    let s = scenario();
    let out = s.run();
    let (cfg, r) = over_udp(&dir, &s.config).await;
    let b = cfg.network.radar_index("B").unwrap();
    let (of_b, others): (Vec<_>, Vec<_>) = out
        .plots
        .iter()
        .cloned()
        .partition(|p| p.radar.index() == b);
    let now = common::now_s();
    let shift_s = now - s.span().1;
    let mut datagrams = render(&cfg, &others, &[], shift_s, 1400);
    // B's clock ahead by the scenario's span and two minutes: its whole stream claims
    // the future.
    let ahead_s = s.span().1 - s.span().0 + 120.0;
    datagrams.extend(render(&cfg, &of_b, &[], shift_s + ahead_s, 1400));
    send_paced(&r, &datagrams).await;
    let stale = serde_json::json!({"radar": "B", "reason": "stale", "count": of_b.len()});
    until(
        "B's plots are refused as stale",
        async || stats(&r).await["refused"].clone(),
        |refused| refused.as_array().unwrap().contains(&stale),
    )
    .await;
    wait_for_plots(&r, out.plots.len() as u64).await;
    let st = stats(&r).await;
    // Read, then dropped from the window at once: only the others' plots are held.
    assert_eq!(
        st["buffer_plots"].as_u64(),
        Some(others.len() as u64),
        "{st}"
    );
    assert_eq!(
        st["evicted_window"].as_u64(),
        Some(of_b.len() as u64),
        "{st}"
    );
    assert_eq!(st["refused"], serde_json::json!([stale]), "only B's: {st}");
    assert!(st["data_time"].as_f64().unwrap() <= now + 1.0, "{st}");
    let radars = get_json(&r, "/api/v1/radars").await;
    let clock = &radars["radars"][b]["clock"];
    assert_eq!(clock["stale"].as_u64(), Some(of_b.len() as u64), "{clock}");
    assert_eq!(clock["state"], "behind", "{clock}");
    let prom = metrics(&r).await;
    let line = format!("gridlock_plots_stale_total{{radar=\"B\"}} {}", of_b.len());
    assert!(prom.contains(&line), "{prom}");
    r.stop().await;
}

/// docs/FAILURE-MODES.md "a feed arriving twice": a minute of the five radars' CAT048
/// reaching two UDP listeners is re-emitted as corrected CAT048 once, record for record,
/// and the copies not forwarded are counted.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_feed_reaching_two_listeners_is_forwarded_once() {
    let dir = tempfile::tempdir().unwrap();
    let s = scenario();
    let out = s.run();
    let end_s = s.span().1;
    // The last minute only: forwarding remembers a minute of the wall clock.
    let plots: Vec<_> = out
        .plots
        .iter()
        .filter(|p| p.time_s > end_s - 40.0)
        .cloned()
        .collect();
    let destination = UdpSocket::bind("127.0.0.1:0").await.unwrap();
    let mut base = s.config.clone();
    base.asterix.cat048_destinations = vec![Destination::Udp(destination.local_addr().unwrap())];
    let cfg = config(&dir.path().join("gridlock.db"), &base);
    let listeners = vec![
        UdpSocket::bind("127.0.0.1:0").await.unwrap(),
        UdpSocket::bind("127.0.0.1:0").await.unwrap(),
    ];
    let r = spawn_with(cfg.clone(), listeners, None).await;
    let forwarded = std::sync::Arc::new(std::sync::atomic::AtomicUsize::new(0));
    let reader = tokio::spawn({
        let forwarded = forwarded.clone();
        async move {
            let mut buf = vec![0u8; 65_536];
            loop {
                let n = destination.recv(&mut buf).await.unwrap();
                gridlock::asterix::decode(&buf[..n], |e| {
                    if let gridlock::asterix::Event::Record { .. } = e {
                        forwarded.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
                    }
                });
            }
        }
    });
    let datagrams = render(&cfg, &plots, &[], common::now_s() - end_s, 1400);
    let sender = UdpSocket::bind("127.0.0.1:0").await.unwrap();
    for (i, chunk) in datagrams.chunks(8).enumerate() {
        for d in chunk {
            for to in &r.asterix_udp_addrs {
                sender.send_to(&d.datagram, to).await.unwrap();
            }
        }
        wait_for_datagrams(&r, 2 * (i * 8 + chunk.len()) as u64).await;
    }
    let st = until(
        "every copy counted",
        async || stats(&r).await,
        |st| st["asterix"]["cat048_copies_not_forwarded"].as_u64() == Some(plots.len() as u64),
    )
    .await;
    assert_eq!(st["asterix"]["decode_errors"], 0, "{st}");
    // Then one more datagram, to one listener: the service forwards in order, so once
    // it has arrived every copy that was forwarded has too.
    let last: Vec<_> = out
        .plots
        .iter()
        .filter(|p| p.time_s > end_s - 45.0 && p.time_s <= end_s - 40.0)
        .cloned()
        .collect();
    let marker = render(&cfg, &last, &[], common::now_s() - end_s, 65_000);
    assert_eq!(marker.len(), 1);
    sender
        .send_to(&marker[0].datagram, r.asterix_udp_addrs[0])
        .await
        .unwrap();
    let expected = plots.len() + last.len();
    let got = until(
        "every plot forwarded",
        async || forwarded.load(std::sync::atomic::Ordering::Relaxed),
        |n| *n >= expected,
    )
    .await;
    assert_eq!(got, expected, "each plot forwarded once");
    reader.abort();
    r.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_real_capture_over_tcp_and_a_broken_stream() {
    let dir = tempfile::tempdir().unwrap();
    let mut base = gridlock::config::Config::from_toml(&fixture::network_toml(
        &[
            fixture::TestRadar {
                id: "A",
                extra: "sac = 25\nsic = 201",
            },
            fixture::TestRadar {
                id: "B",
                extra: "sac = 25\nsic = 12",
            },
        ],
        "",
        "",
    ))
    .unwrap();
    base.server.tcp_idle_timeout_s = 30.0;
    let cfg = config(&dir.path().join("gridlock.db"), &base);
    let listener = TcpListener::bind("127.0.0.1:0").await.unwrap();
    let r = spawn_with(cfg, Vec::new(), Some(listener)).await;
    let capture =
        gridlock::asterix::pcap::read(include_bytes!("data/asterix/cat_034_048.pcap")).unwrap();
    let mut stream = TcpStream::connect(r.asterix_tcp_addr.unwrap())
        .await
        .unwrap();
    // Back to back, split at awkward places: framing must not depend on segments.
    let all: Vec<u8> = capture
        .datagrams
        .iter()
        .flat_map(|d| d.payload.clone())
        .collect();
    for piece in all.chunks(37) {
        stream.write_all(piece).await.unwrap();
    }
    stream.shutdown().await.unwrap();
    // SIC 201 has 28 CAT048 records, SIC 12 has 38: the capture holds every one twice
    // (a recording of both LANs of a dual network), so 14 and 19 plots, each once, and
    // their copies counted.
    wait_for_plots(&r, 14 + 19).await;
    until(
        "the copies are counted",
        async || stats(&r).await["duplicates"].clone(),
        |d| *d == serde_json::json!([{"radar": "A", "count": 14}, {"radar": "B", "count": 19}]),
    )
    .await;
    let st = stats(&r).await;
    assert_eq!(st["asterix"]["cat048_records"], 128, "{st}");
    assert_eq!(st["asterix"]["cat034_records"], 34, "{st}");
    assert_eq!(st["asterix"]["decode_errors"], 0, "{st}");
    // A capture recorded long ago, replayed now: its times of day resolve into the last
    // day, never ahead of the clock, and the data clock follows the replay (its plots are
    // buffered, not stale).
    let now = common::now_s();
    let data_time = st["data_time"].as_f64().unwrap();
    assert!(data_time <= now && data_time > now - 86_400.0, "{st}");
    assert_eq!(st["buffer_plots"], 14 + 19, "{st}");
    let radars = get_json(&r, "/api/v1/radars").await;
    let b = &radars["radars"][1];
    assert_eq!((b["sac"].as_u64(), b["sic"].as_u64()), (Some(25), Some(12)));
    assert!(b["asterix_service"]["last_message_time"].is_f64(), "{b}");
    let prom = metrics(&r).await;
    assert!(prom.contains("asterix_unknown_source"), "{prom}");

    // A block that declares a length below its header: counted, that stream ends, the
    // service goes on.
    let mut bad = TcpStream::connect(r.asterix_tcp_addr.unwrap())
        .await
        .unwrap();
    bad.write_all(&[48, 0, 1, 0xFF]).await.unwrap();
    let mut buf = [0u8; 1];
    let closed = tokio::time::timeout(Duration::from_secs(20), async {
        use tokio::io::AsyncReadExt;
        bad.read(&mut buf).await
    })
    .await
    .expect("the broken stream is closed");
    assert!(matches!(closed, Ok(0) | Err(_)));
    let prom = metrics(&r).await;
    assert!(prom.contains("asterix_block_length"), "{prom}");
    assert!(get_json(&r, "/healthz").await["status"] == "ok");
    r.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn multicast_group_on_loopback() {
    let dir = tempfile::tempdir().unwrap();
    let base = gridlock::config::Config::from_toml(&fixture::one_radar(
        "sac = 25\nsic = 201\nsources = [\"127.0.0.1\"]",
    ))
    .unwrap();
    let group = gridlock::config::Multicast {
        group: "239.255.77.1".parse().unwrap(),
        port: 0,
        interface: "127.0.0.1".parse().unwrap(),
    };
    let socket = gridlock::ingest::asterix::listen::bind_multicast(&group).unwrap();
    let r = spawn_with(
        config(&dir.path().join("gridlock.db"), &base),
        vec![socket],
        None,
    )
    .await;
    let port = r.asterix_udp_addrs[0].port();
    let sender = socket2::Socket::new(
        socket2::Domain::IPV4,
        socket2::Type::DGRAM,
        Some(socket2::Protocol::UDP),
    )
    .unwrap();
    sender
        .set_multicast_if_v4(&"127.0.0.1".parse().unwrap())
        .unwrap();
    sender.set_multicast_loop_v4(true).unwrap();
    let to: std::net::SocketAddr = (group.group, port).into();
    let capture =
        gridlock::asterix::pcap::read(include_bytes!("data/asterix/cat_034_048.pcap")).unwrap();
    for (i, d) in capture.datagrams.iter().enumerate() {
        sender.send_to(&d.payload, &to.into()).unwrap();
        wait_for_datagrams(&r, i as u64 + 1).await;
    }
    // SIC 201's 28 records are 14 plots, each twice (see above).
    wait_for_plots(&r, 14).await;
    let st = stats(&r).await;
    assert_eq!(st["asterix"]["cat048_records"], 128);
    assert_eq!(
        st["duplicates"],
        serde_json::json!([{"radar": "A", "count": 14}])
    );
    r.stop().await;
}

/// CAT021 references two seconds late with a quarter of the aircraft 800 m off, over
/// UDP: the run takes the latency off, names the three faulty aircraft by their
/// addresses and every estimate is right.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_late_cat021_feed_with_faulty_aircraft_is_corrected_and_they_are_named() {
    let dir = tempfile::tempdir().unwrap();
    let mut s = scenario();
    let reference = s.simulation.reference.as_mut().unwrap();
    reference.count = Some(12);
    reference.latency_s = 2.0;
    reference.faulty_share = 0.25;
    reference.faulty_offset_m = 800.0;
    let out = s.run_seeded(11);
    let cfg = config(&dir.path().join("gridlock.db"), &s.config);
    let udp = UdpSocket::bind("127.0.0.1:0").await.unwrap();
    let r = spawn_with(cfg.clone(), vec![udp], None).await;
    let to = r.asterix_udp_addrs[0];
    let now = common::now_s();
    // Ending early enough that the late references are not ahead of the clock either.
    let datagrams = render(
        &cfg,
        &out.plots,
        &out.references,
        now - s.span().1 - 5.0,
        1400,
    );
    let sender = UdpSocket::bind("127.0.0.1:0").await.unwrap();
    for (i, chunk) in datagrams.chunks(16).enumerate() {
        for d in chunk {
            sender.send_to(&d.datagram, to).await.unwrap();
        }
        wait_for_datagrams(&r, (i * 16 + chunk.len()) as u64).await;
    }
    wait_for_plots(&r, out.plots.len() as u64).await;
    let st = stats(&r).await;
    assert_eq!(
        st["buffer_reference_points"].as_u64().unwrap() as usize,
        out.references.len(),
        "{st}"
    );
    let run = run_now(&r).await;
    assert_eq!(run["run"]["accepted"], 5, "{run}");
    let screen = &run["run"]["references"];
    let removed = screen["latency_removed_s"].as_f64().unwrap();
    assert!((removed - 2.0).abs() < 0.05, "{screen}");
    assert_eq!(screen["excluded"].as_array().unwrap().len(), 3, "{screen}");
    assert_eq!(screen["withdrawn"], false, "{screen}");
    check_biases(&get_json(&r, "/api/v1/biases").await, &out);
    r.stop().await;
}

/// `asterix.reference_sources` set: CAT021 from any other address is refused and
/// counted (`asterix_source_not_allowed`), never a reference; from the ground station
/// named there, every record is taken.
/// docs/FAILURE-MODES.md "ADS-B positions of poor quality": three of twelve aircraft
/// report positions 800 m off whose CAT021 quality says so (NACp 5 against a minimum of
/// 8): none of them is used, each is named `quality` with its indicator and count in
/// the run, the metrics count them, and the estimates are as right as without them.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn cat021_below_the_quality_minimum_is_named_and_never_used() {
    let dir = tempfile::tempdir().unwrap();
    let mut s = scenario();
    let reference = s.simulation.reference.as_mut().unwrap();
    reference.count = Some(12);
    reference.faulty_share = 0.25;
    reference.faulty_offset_m = 800.0;
    let mut out = s.run_seeded(11);
    let faulty = out.truth.faulty_references.clone();
    assert_eq!(faulty.len(), 3);
    // Their receivers know: a 95 % bound of 612 m is NACp 5.
    let mut poor = 0;
    for r in out.references.iter_mut() {
        if faulty.iter().any(|f| **f == *r.target) {
            r.sigma_m = 250.0;
            poor += 1;
        }
    }
    let (cfg, r) = over_udp(&dir, &s.config).await;
    let datagrams = render(
        &cfg,
        &out.plots,
        &out.references,
        common::now_s() - s.span().1,
        1400,
    );
    send_paced(&r, &datagrams).await;
    wait_for_plots(&r, out.plots.len() as u64).await;
    let run = run_now(&r).await;
    assert_eq!(run["run"]["accepted"], 5, "{run}");
    let screen = &run["run"]["references"];
    let excluded = screen["excluded"].as_array().unwrap();
    let mut named: Vec<&str> = excluded
        .iter()
        .map(|e| e["target"].as_str().unwrap())
        .collect();
    named.sort();
    let mut expected: Vec<String> = faulty
        .iter()
        .map(|f| format!("{:06X}", gridlock::ingest::asterix::render::address_of(f)))
        .collect();
    expected.sort();
    assert_eq!(named, expected, "{screen}");
    let mut reports = 0;
    for e in excluded {
        assert_eq!(e["reason"], "quality", "{e}");
        assert_eq!(e["indicator"], "nacp", "{e}");
        assert_eq!(e["statistic"], 5.0, "{e}");
        assert_eq!(e["threshold"], 8.0, "{e}");
        reports += e["pairs"].as_u64().unwrap();
    }
    assert_eq!(reports, poor, "every poor position counted");
    assert_eq!(screen["withdrawn"], false, "{screen}");
    check_biases(&get_json(&r, "/api/v1/biases").await, &out);
    let prom = metrics(&r).await;
    assert!(
        prom.contains("gridlock_registration_last_references_excluded{reason=\"quality\"} 3"),
        "{prom}"
    );
    r.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn cat021_is_taken_only_from_the_reference_sources() {
    let dir = tempfile::tempdir().unwrap();
    let s = scenario();
    let out = s.run();
    let mut cfg = config(&dir.path().join("gridlock.db"), &s.config);
    cfg.asterix.reference_sources = vec!["127.0.0.2".parse().unwrap()];
    let r = spawn_with(
        cfg.clone(),
        vec![UdpSocket::bind("127.0.0.1:0").await.unwrap()],
        None,
    )
    .await;
    let to = r.asterix_udp_addrs[0];
    let now = common::now_s();
    let datagrams = render(&cfg, &[], &out.references, now - s.span().1, 1400);
    let send_from = async |from: &str, sent_before: usize| {
        let sender = UdpSocket::bind(format!("{from}:0")).await.unwrap();
        for (i, chunk) in datagrams.chunks(16).enumerate() {
            for d in chunk {
                sender.send_to(&d.datagram, to).await.unwrap();
            }
            wait_for_datagrams(&r, (sent_before + i * 16 + chunk.len()) as u64).await;
        }
    };
    send_from("127.0.0.1", 0).await;
    let st = stats(&r).await;
    assert_eq!(st["buffer_reference_points"], 0, "{st}");
    let refused = |prom: &str| -> u64 {
        prom.lines()
            .filter(|l| {
                l.starts_with("gridlock_ingest_rejected_total")
                    && l.contains(r#"reason="asterix_source_not_allowed""#)
            })
            .map(|l| l.rsplit(' ').next().unwrap().parse::<u64>().unwrap())
            .sum()
    };
    assert_eq!(refused(&metrics(&r).await), out.references.len() as u64);
    send_from("127.0.0.2", datagrams.len()).await;
    until(
        "the ground station's references in the buffer",
        async || stats(&r).await["buffer_reference_points"].as_u64(),
        |n| *n == Some(out.references.len() as u64),
    )
    .await;
    assert_eq!(refused(&metrics(&r).await), out.references.len() as u64);
    r.stop().await;
}
