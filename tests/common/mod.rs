//! Helpers shared by the integration tests: the real service on 127.0.0.1 port 0 with
//! a fresh SQLite file, JSON GETs, waiting for ingest, checking biases against truth.
#![allow(dead_code)]

pub mod postgres;

use std::io::{BufRead, BufReader};
use std::path::Path;
use std::process::{Child, Command, Stdio};
use std::time::Duration;

use gridlock::config::Config;
use gridlock::runtime::{Listeners, Running, start};
use gridlock::simulate::SimOutput;
use serde_json::Value;
use tokio::net::TcpListener;

pub fn config(db: &Path, base: &Config) -> Config {
    let mut c = base.clone();
    c.server.database = format!("sqlite://{}", db.display());
    // Runs are triggered by the tests.
    c.network.registration.interval_s = 3600.0;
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
    start(config, listeners, None).await.unwrap()
}

pub fn url(r: &Running, path: &str) -> String {
    format!("http://{}{path}", r.http_addr)
}

/// Runs a registration now; the answer.
pub async fn run_now(r: &Running) -> Value {
    reqwest::Client::new()
        .post(url(r, "/api/v1/registration/run"))
        .send()
        .await
        .unwrap()
        .json()
        .await
        .unwrap()
}

/// The Prometheus text.
pub async fn metrics(r: &Running) -> String {
    reqwest::get(url(r, "/metrics"))
        .await
        .unwrap()
        .text()
        .await
        .unwrap()
}

pub async fn get_json(r: &Running, path: &str) -> Value {
    get_json_on(&reqwest::Client::new(), r, path).await
}

/// The same on `client`'s connection (polls that must not open a connection each).
pub async fn get_json_on(client: &reqwest::Client, r: &Running, path: &str) -> Value {
    client
        .get(url(r, path))
        .send()
        .await
        .unwrap()
        .json()
        .await
        .unwrap()
}

/// Polls `probe` until `ok` holds of what it reads (10 ms apart, 20 s at most), and
/// gives that; fails with the last state read.
pub async fn until<T: std::fmt::Debug>(
    what: &str,
    mut probe: impl AsyncFnMut() -> T,
    ok: impl Fn(&T) -> bool,
) -> T {
    let mut last = probe().await;
    for _ in 0..2000 {
        if ok(&last) {
            return last;
        }
        tokio::time::sleep(Duration::from_millis(10)).await;
        last = probe().await;
    }
    panic!("never: {what}; last {last:?}");
}

/// Plots the service took from the radar with index `i`: kept, or counted as copies of
/// plots it already had (a plot sent again is used once).
pub async fn taken(r: &Running, i: usize) -> u64 {
    let radars = get_json(r, "/api/v1/radars").await;
    let radar = &radars["radars"][i];
    let stats = get_json(r, "/api/v1/stats").await;
    let copies = stats["duplicates"]
        .as_array()
        .unwrap()
        .iter()
        .filter(|d| d["radar"] == radar["id"])
        .map(|d| d["count"].as_u64().unwrap())
        .sum::<u64>();
    radar["plots_received"].as_u64().unwrap() + copies
}

/// Waits until the service has taken in `n` plots (ingest is asynchronous): each one
/// kept, or counted as a copy of one it already had (a plot sent again is used once).
pub async fn wait_for_plots(r: &Running, n: u64) {
    let client = reqwest::Client::new();
    until(
        "the plots arrive",
        async || get_json_on(&client, r, "/api/v1/stats").await,
        |v| {
            let copies: u64 = v["duplicates"]
                .as_array()
                .unwrap()
                .iter()
                .map(|d| d["count"].as_u64().unwrap())
                .sum();
            v["plots_accepted"].as_u64().unwrap() + copies >= n
        },
    )
    .await;
}

/// GETs a URL: the status and the JSON answer (`null` when it is none).
pub async fn get_url(url: &str) -> (u16, Value) {
    let resp = reqwest::get(url).await.unwrap();
    let status = resp.status().as_u16();
    (status, resp.json().await.unwrap_or(Value::Null))
}

/// POSTs an NDJSON body to a URL: the status and the JSON answer (`null` when none).
pub async fn post_url(url: &str, body: String) -> (u16, Value) {
    let resp = reqwest::Client::new()
        .post(url)
        .header("content-type", "application/x-ndjson")
        .body(body)
        .send()
        .await
        .unwrap();
    let status = resp.status().as_u16();
    (status, resp.json().await.unwrap_or(Value::Null))
}

/// POSTs an NDJSON body to the service.
pub async fn post(r: &Running, path: &str, body: String) -> (u16, Value) {
    post_url(&url(r, path), body).await
}

/// A shipped scenario, `config/scenarios/NAME.toml`.
pub fn scenario(name: &str) -> gridlock::simulate::Scenario {
    gridlock::simulate::Scenario::load(Path::new(&format!("config/scenarios/{name}.toml"))).unwrap()
}

/// Plots as NDJSON, as a station sends them.
pub fn plots_ndjson<'a>(
    plots: impl IntoIterator<Item = &'a gridlock::domain::Plot>,
    config: &Config,
) -> String {
    plots
        .into_iter()
        .map(|p| p.to_json(&config.network) + "\n")
        .collect()
}

/// References as NDJSON, in the network's frame.
pub fn references_ndjson(
    references: &[gridlock::domain::ReferencePoint],
    config: &Config,
) -> String {
    references
        .iter()
        .map(|x| x.to_json(config.network.frame) + "\n")
        .collect()
}

/// The engine on a simulation's output: every radar registered from the initial priors,
/// no held calibration.
pub fn solve(
    s: &gridlock::simulate::Scenario,
    out: &SimOutput,
    mode: gridlock::config::Mode,
) -> gridlock::registration::NetworkSolution {
    let network = &s.config.network;
    gridlock::registration::register_network(
        network,
        &out.observations(network),
        mode,
        None,
        &gridlock::registration::initial_priors(network),
    )
}

/// The wall clock as Unix seconds: what live plots are stamped with.
pub fn now_s() -> f64 {
    std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .unwrap()
        .as_secs_f64()
}

/// Posts a simulation's references over HTTP (accepted whole).
pub async fn post_references(r: &Running, out: &SimOutput, config: &Config) {
    let refs = references_ndjson(&out.references, config);
    assert_eq!(post(r, "/api/v1/reference", refs).await.0, 202);
}

/// Posts a simulation's plots and references over HTTP (each accepted whole) and waits
/// until the service has taken every plot.
pub async fn feed(r: &Running, out: &SimOutput, config: &Config) {
    let plots = plots_ndjson(&out.plots, config);
    assert_eq!(post(r, "/api/v1/plots", plots).await.0, 202);
    post_references(r, out, config).await;
    wait_for_plots(r, out.plots.len() as u64).await;
}

/// Every bias in force, absolute, and within three sigmas of the truth.
pub fn check_biases(biases: &Value, out: &SimOutput) {
    check_biases_within(biases, out, 3.0);
}

/// Every bias in force, absolute, and within `k` sigmas of the truth.
pub fn check_biases_within(biases: &Value, out: &SimOutput, k: f64) {
    for b in biases["biases"].as_array().unwrap() {
        assert_eq!(b["in_force"], true, "{b}");
        assert!(b["run_id"].is_i64() && b["estimated_at"].is_string());
        let radar = b["radar"].as_str().unwrap();
        let truth = &out.truth.radars[radar];
        for p in gridlock::domain::params::Param::ALL {
            // A parameter without data is null in both.
            assert_eq!(
                b["sigma"][p.name()].is_null(),
                b["params"][p.name()].is_null(),
                "{b}"
            );
            let Some(sigma) = b["sigma"][p.name()].as_f64() else {
                continue;
            };
            assert_eq!(b["datum"], "absolute", "{b}");
            // A value with sigma 0 is a claim of certainty: it fails, never skipped.
            assert!(sigma > 0.0, "{radar} {}: sigma {sigma}", p.name());
            let err = b["params"][p.name()].as_f64().unwrap() - truth.get(p);
            assert!(
                err.abs() <= k * sigma,
                "{radar} {}: {err} vs {sigma}",
                p.name()
            );
        }
    }
}

/// The real binary, killed when dropped so a failed assertion leaves no server behind.
pub struct Service {
    pub child: Child,
    pub http: String,
    pub tcp: String,
    /// Every line the service logged, as it logged it.
    pub log: std::sync::Arc<std::sync::Mutex<Vec<String>>>,
}

impl Drop for Service {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

/// Starts `gridlock serve --config CONFIG` on ports chosen by the OS with a database at
/// `db`; the addresses are read from its log.
pub fn start_binary(config: &Path, db: &Path) -> Service {
    start_binary_with(
        config,
        &[
            (
                "GRIDLOCK_SERVER__DATABASE",
                format!("sqlite://{}", db.display()),
            ),
            ("GRIDLOCK_REGISTRATION__INTERVAL_S", "100000".into()),
        ],
    )
}

/// The same with `env` (database, cluster instance, run interval) set.
pub fn start_binary_with(config: &Path, env: &[(&str, String)]) -> Service {
    let child = Command::new(env!("CARGO_BIN_EXE_gridlock"))
        .arg("serve")
        .arg("--config")
        .arg(config)
        .env("GRIDLOCK_SERVER__HTTP", "127.0.0.1:0")
        .env("GRIDLOCK_SERVER__TCP", "127.0.0.1:0")
        .env("RUST_LOG", "info")
        .env("NO_COLOR", "1")
        .envs(env.iter().map(|(k, v)| (k, v)))
        .stderr(Stdio::piped())
        .stdout(Stdio::null())
        .spawn()
        .unwrap();
    let mut service = Service {
        child,
        http: String::new(),
        tcp: String::new(),
        log: Default::default(),
    };
    let mut lines = BufReader::new(service.child.stderr.take().unwrap()).lines();
    let field = |line: &str, key: &str| {
        line.split_whitespace()
            .find_map(|w| w.strip_prefix(key))
            .map(|v| v.trim_matches('"').to_string())
    };
    loop {
        let line = lines.next().expect("service log").unwrap();
        service.log.lock().unwrap().push(line.clone());
        if let (Some(http), Some(tcp)) = (field(&line, "http_addr="), field(&line, "tcp_addr=")) {
            // Keep draining the log so the service never blocks on a full pipe; kept in
            // GRIDLOCK_TEST_LOGS/PID.log when that names a folder.
            let keep = std::env::var_os("GRIDLOCK_TEST_LOGS").map(|dir| {
                std::path::PathBuf::from(dir).join(format!("{}.log", service.child.id()))
            });
            let log = service.log.clone();
            std::thread::spawn(move || {
                let mut file = keep.and_then(|p| std::fs::File::create(p).ok());
                for line in lines.map_while(Result::ok) {
                    if let Some(f) = file.as_mut() {
                        use std::io::Write;
                        let _ = writeln!(f, "{line}");
                    }
                    log.lock().unwrap().push(line);
                }
            });
            service.http = http;
            service.tcp = tcp;
            return service;
        }
    }
}

impl Service {
    /// Asks the service to stop (SIGTERM: the graceful path) and waits for it.
    pub fn terminate(&mut self) {
        let _ = Command::new("kill")
            .arg("-TERM")
            .arg(self.child.id().to_string())
            .status();
        let _ = self.child.wait();
    }

    /// SIGSTOP: the process frozen, its sockets left open (a stalled process, a paused VM).
    pub fn freeze(&self) {
        self.signal("-STOP");
    }

    /// SIGCONT: the frozen process resumes.
    pub fn thaw(&self) {
        self.signal("-CONT");
    }

    fn signal(&self, which: &str) {
        let done = Command::new("kill")
            .arg(which)
            .arg(self.child.id().to_string())
            .status()
            .unwrap();
        assert!(done.success(), "kill {which}");
    }

    /// SIGKILL, and wait.
    pub fn sigkill(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }

    pub fn url(&self, path: &str) -> String {
        format!("http://{}{path}", self.http)
    }

    pub async fn get(&self, path: &str) -> (u16, Value) {
        get_url(&self.url(path)).await
    }

    /// SIGKILL while a registration run is in flight: runs are asked for until one is
    /// seen in progress (`gridlock_registration_in_progress 1`), and the process is
    /// killed then. The answers (status, body) of the runs that finished before.
    pub async fn sigkill_during_a_run(&mut self) -> Vec<(u16, Value)> {
        let client = reqwest::Client::new();
        let mut finished = Vec::new();
        for _ in 0..50 {
            let ask = client.post(self.url("/api/v1/registration/run")).send();
            let pending = tokio::spawn(async move {
                let r = ask.await?;
                let status = r.status().as_u16();
                Ok::<_, reqwest::Error>((status, r.json::<Value>().await.unwrap_or(Value::Null)))
            });
            while !pending.is_finished() {
                let in_flight = self
                    .metrics()
                    .await
                    .lines()
                    .any(|l| l == "gridlock_registration_in_progress 1");
                if in_flight {
                    self.sigkill();
                    let _ = pending.await;
                    return finished;
                }
            }
            if let Ok(Ok(answer)) = pending.await {
                finished.push(answer);
            }
        }
        panic!("no run seen in flight in 50 tries");
    }

    /// The Prometheus text.
    pub async fn metrics(&self) -> String {
        reqwest::get(self.url("/metrics"))
            .await
            .unwrap()
            .text()
            .await
            .unwrap()
    }
}

/// Streams `scenario`'s plots to `s`'s NDJSON listener, posts its references, and waits
/// until the service has consumed every plot. The simulated output, for truth checks.
pub async fn feed_binary(s: &Service, scenario: &Path) -> SimOutput {
    use tokio::io::AsyncWriteExt;
    let scenario = gridlock::simulate::Scenario::load(scenario).unwrap();
    let out = scenario.run();
    let config = &scenario.config;
    let text: String = out
        .plots
        .iter()
        .map(|p| p.to_json(&config.network) + "\n")
        .collect();
    let refs: String = out
        .references
        .iter()
        .map(|r| r.to_json(config.network.frame) + "\n")
        .collect();
    let mut tcp = tokio::net::TcpStream::connect(&s.tcp).await.unwrap();
    tcp.write_all(text.as_bytes()).await.unwrap();
    tcp.shutdown().await.unwrap();
    let client = reqwest::Client::new();
    let resp = client
        .post(s.url("/api/v1/reference"))
        .header("content-type", "application/x-ndjson")
        .body(refs)
        .send()
        .await
        .unwrap();
    assert_eq!(resp.status(), 202);
    let total = out.plots.len() as u64;
    until(
        "every plot consumed",
        async || -> Value {
            match client.get(s.url("/api/v1/stats")).send().await {
                Ok(r) => r.json().await.unwrap_or(Value::Null),
                Err(_) => Value::Null,
            }
        },
        |st| st["plots_accepted"].as_u64() == Some(total) && st["ingest_queue_depth"] == 0,
    )
    .await;
    out
}
