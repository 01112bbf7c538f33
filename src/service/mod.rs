//! The long-running service: shared state, the ingest consumer that turns accepted
//! batches into buffered plots and corrected tracks, the periodic registration task, and
//! start-up / graceful shutdown. Every background task is owned by [`Running`] and stops
//! on its cancellation token.

pub mod buffer;
pub mod publish;

use std::net::SocketAddr;
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::{Arc, RwLock};
use std::time::{Duration, SystemTime};

use tokio::net::{TcpListener, UdpSocket};
use tokio::sync::{Mutex, broadcast, mpsc};
use tokio::task::JoinHandle;
use tokio_util::sync::CancellationToken;

use crate::config::Config;
use crate::ingest::asterix::{AsterixStats, RadarService, Translator};
use crate::ingest::{Parser, Plot, ReferencePoint};
use crate::registration::params::BiasVector;
use crate::registration::{Status, register};
use crate::storage::{RunInput, RunRecord, StorageError, Store, StoredEstimate, Trigger};
use crate::tracks::{TrackTable, TrackView};
use buffer::Buffer;

#[derive(Debug, thiserror::Error)]
pub enum ServiceError {
    #[error(transparent)]
    Storage(#[from] StorageError),
    #[error("{0}")]
    Io(#[from] std::io::Error),
    #[error("registration task failed: {0}")]
    Task(String),
    #[error("{0}")]
    Exposed(String),
    #[error(transparent)]
    Tls(#[from] crate::tls::TlsError),
    #[error("reload refused: {0}")]
    Reload(String),
}

/// What a reload did.
#[derive(Debug, Clone, serde::Serialize)]
pub struct ReloadSummary {
    pub radars: usize,
    pub added: usize,
    /// Some changes (listeners, outputs, database) wait for a restart.
    pub restart_needed: bool,
}

/// One accepted unit of ingest work.
pub enum Batch {
    Plots(Vec<Plot>),
    References(Vec<ReferencePoint>),
}

/// A batch in the ingest queue, stamped when it was accepted.
pub struct Queued {
    pub at: std::time::Instant,
    pub batch: Batch,
}

impl From<Batch> for Queued {
    fn from(batch: Batch) -> Self {
        Queued {
            at: std::time::Instant::now(),
            batch,
        }
    }
}

/// One server-sent event.
#[derive(Debug, Clone)]
pub enum StreamEvent {
    Track(TrackView),
    Run(RunRecord),
}

/// Registration run counters for monitoring.
#[derive(Debug, Default, Clone)]
pub struct RunCounters {
    pub completed: u64,
    pub failed: u64,
    pub last_duration_s: f64,
    pub last_accepted: u64,
}

/// Latency samples kept for the percentiles.
const LATENCY_SAMPLES: usize = 4096;

/// Per-radar ingest counters.
#[derive(Debug, Default)]
pub struct RadarStats {
    pub plots_received: AtomicU64,
    /// Newest plot time, f64 bits.
    pub last_plot_time: AtomicU64,
}

/// The corrections in force, per radar, with where they came from.
#[derive(Debug, Clone)]
pub struct InForce {
    pub biases: Vec<BiasVector>,
    pub estimates: Vec<Option<StoredEstimate>>,
}

/// What every handler and task shares.
/// What a configuration reload replaces at once.
pub struct Live {
    pub config: Arc<Config>,
    pub parser: Parser,
    /// ASTERIX SAC/SIC mapping, sources and reference quality filter.
    pub asterix: Translator,
}

impl Live {
    fn new(config: Config) -> Live {
        Live {
            parser: Parser::new(&config),
            asterix: Translator::new(&config),
            config: Arc::new(config),
        }
    }
}

pub struct AppState {
    /// The configuration in force, replaced whole by a reload.
    live: RwLock<Arc<Live>>,
    /// The file a reload reads (set by `serve`).
    pub config_source: std::sync::OnceLock<std::path::PathBuf>,
    pub store: Store,
    pub ingest: mpsc::Sender<Queued>,
    pub buffer: std::sync::Mutex<Buffer>,
    pub tracks: std::sync::Mutex<TrackTable>,
    pub in_force: RwLock<Arc<InForce>>,
    /// Latest attempt per radar (accepted or not).
    pub latest: RwLock<Vec<Option<StoredEstimate>>>,
    /// Per radar; grows when a reload adds radars.
    pub stats: RwLock<Vec<Arc<RadarStats>>>,
    /// Live events for `/api/v1/tracks/stream`: track updates and finished runs.
    pub events: broadcast::Sender<StreamEvent>,
    /// Serialises registration runs.
    pub run_lock: Mutex<()>,
    /// The NDJSON TCP listener's connections (their count is served in the stats).
    pub tcp_limit: crate::limits::ConnectionLimit,
    /// Refused input by (radar or `unknown`, reason: the field at fault, `syntax`, …).
    pub rejected: std::sync::Mutex<std::collections::BTreeMap<(String, String), u64>>,
    /// Registration runs by outcome, and the last run's duration.
    pub runs: std::sync::Mutex<RunCounters>,
    /// Accepted-to-track-updated latency of recent batches, seconds.
    pub latency_s: std::sync::Mutex<std::collections::VecDeque<f64>>,
    /// ASTERIX counters, each radar's CAT034 status, and the CAT048/CAT062 sender when
    /// outputs are configured.
    pub asterix_stats: AsterixStats,
    pub radar_service: RwLock<Vec<RadarService>>,
    pub publisher: Option<publish::Publisher>,
}

impl AppState {
    /// The configuration, parser and translator in force.
    pub fn live(&self) -> Arc<Live> {
        match self.live.read() {
            Ok(g) => g.clone(),
            Err(poisoned) => poisoned.into_inner().clone(),
        }
    }

    pub fn config(&self) -> Arc<Config> {
        self.live().config.clone()
    }

    fn radar_counters(&self) -> Vec<Arc<RadarStats>> {
        match self.stats.read() {
            Ok(g) => g.clone(),
            Err(poisoned) => poisoned.into_inner().clone(),
        }
    }

    pub fn radar_stats(&self, radar: usize) -> (u64, Option<f64>) {
        let Some(s) = self.radar_counters().get(radar).cloned() else {
            return (0, None);
        };
        let n = s.plots_received.load(Ordering::Relaxed);
        let t = f64::from_bits(s.last_plot_time.load(Ordering::Relaxed));
        (n, (n > 0).then_some(t))
    }

    /// Plots accepted so far over all radars.
    pub fn plots_received_total(&self) -> u64 {
        self.radar_counters()
            .iter()
            .map(|s| s.plots_received.load(Ordering::Relaxed))
            .sum()
    }

    /// Only the ingest consumer writes the counters, so a load and a store suffice.
    fn count_plot(counters: &[Arc<RadarStats>], p: &Plot) {
        let s = &counters[p.radar];
        let first = s.plots_received.fetch_add(1, Ordering::Relaxed) == 0;
        let last = f64::from_bits(s.last_plot_time.load(Ordering::Relaxed));
        if first || p.time_s > last {
            s.last_plot_time
                .store(p.time_s.to_bits(), Ordering::Relaxed);
        }
    }

    /// Counts a refusal by radar (when known) and reason.
    pub fn count_rejected(&self, radar: Option<usize>, reason: &str) {
        let config = self.config();
        let radar = radar
            .and_then(|r| config.radars.get(r))
            .map_or("unknown", |r| r.id.as_str());
        if let Ok(mut m) = self.rejected.lock() {
            *m.entry((radar.to_string(), reason.to_string()))
                .or_insert(0) += 1;
        }
    }

    /// Replaces the configuration without losing the buffer, the tracks or the
    /// corrections in force. Radars may be added (at the end) and any radar's settings
    /// changed, as may registration tuning, ASTERIX mapping and filters, and tokens;
    /// removing, renaming or reordering radars, or changing the frame, needs a restart,
    /// and so do listener addresses and the database (kept as they are, with a warning).
    pub fn reload(&self, mut next: Config) -> Result<ReloadSummary, ServiceError> {
        let current = self.config();
        let keeps_radars = next.radars.len() >= current.radars.len()
            && current
                .radars
                .iter()
                .zip(&next.radars)
                .all(|(a, b)| a.id == b.id);
        if !keeps_radars || next.frame != current.frame {
            return Err(ServiceError::Reload(
                "a reload may add radars at the end and change settings; removing, renaming \
                 or reordering radars, or changing the frame, needs a restart"
                    .into(),
            ));
        }
        let restart_only = next.server.http != current.server.http
            || next.server.tcp != current.server.tcp
            || next.server.database != current.server.database
            || next.asterix.udp != current.asterix.udp
            || next.asterix.multicast != current.asterix.multicast
            || next.asterix.tcp != current.asterix.tcp
            || next.asterix.cat048_destinations != current.asterix.cat048_destinations
            || next.asterix.cat062_destinations != current.asterix.cat062_destinations;
        if restart_only {
            tracing::warn!("listener, output and database changes take effect at the next start");
        }
        next.server = current.server.clone();
        next.asterix.udp = current.asterix.udp.clone();
        next.asterix.multicast = current.asterix.multicast.clone();
        next.asterix.tcp = current.asterix.tcp.clone();
        next.asterix.cat048_destinations = current.asterix.cat048_destinations.clone();
        next.asterix.cat062_destinations = current.asterix.cat062_destinations.clone();
        let n = next.radars.len();
        let added = n - current.radars.len();
        // Everything indexed by radar grows first, so that no plot of a new radar can
        // arrive before its counters exist.
        let grow = |e: String| ServiceError::Task(e);
        self.stats
            .write()
            .map_err(|e| grow(e.to_string()))?
            .resize_with(n, Default::default);
        self.latest
            .write()
            .map_err(|e| grow(e.to_string()))?
            .resize(n, None);
        self.radar_service
            .write()
            .map_err(|e| grow(e.to_string()))?
            .resize(n, RadarService::default());
        {
            let mut f = self.in_force.write().map_err(|e| grow(e.to_string()))?;
            let mut next_force = (**f).clone();
            next_force.biases.resize(n, BiasVector::zeros());
            next_force.estimates.resize(n, None);
            *f = Arc::new(next_force);
        }
        if let Ok(mut b) = self.buffer.lock() {
            b.retune(&next);
        }
        let summary = ReloadSummary {
            radars: n,
            added,
            restart_needed: restart_only,
        };
        *self.live.write().map_err(|e| grow(e.to_string()))? = Arc::new(Live::new(next));
        tracing::info!(radars = n, added, "configuration reloaded");
        Ok(summary)
    }

    /// Reloads from the file the service was started with.
    pub fn reload_from_source(&self) -> Result<ReloadSummary, ServiceError> {
        let path = self.config_source.get().ok_or_else(|| {
            ServiceError::Reload("the service was not started from a file".into())
        })?;
        let next = Config::load(path).map_err(|e| ServiceError::Reload(e.to_string()))?;
        self.reload(next)
    }

    /// Hands a batch to the ingest queue, waiting while it is full (TCP backpressure).
    pub async fn submit(&self, batch: Batch) -> bool {
        self.ingest.send(batch.into()).await.is_ok()
    }

    /// Hands a batch to the ingest queue, or refuses at once when it is full.
    pub fn try_submit(&self, batch: Batch) -> bool {
        self.ingest.try_send(batch.into()).is_ok()
    }

    /// Plot-to-track latency percentiles over recent batches, milliseconds.
    pub fn latency_ms(&self, q: f64) -> Option<f64> {
        let mut v: Vec<f64> = self.latency_s.lock().ok()?.iter().copied().collect();
        if v.is_empty() {
            return None;
        }
        v.sort_by(f64::total_cmp);
        Some(v[((v.len() - 1) as f64 * q).round() as usize] * 1000.0)
    }

    /// Applies the corrections in force and feeds buffer and tracks.
    fn consume(&self, queued: Queued) {
        let is_plots = matches!(queued.batch, Batch::Plots(_));
        self.consume_batch(queued.batch);
        if is_plots && let Ok(mut l) = self.latency_s.lock() {
            if l.len() == LATENCY_SAMPLES {
                l.pop_front();
            }
            l.push_back(queued.at.elapsed().as_secs_f64());
        }
    }

    fn consume_batch(&self, batch: Batch) {
        match batch {
            Batch::Plots(plots) => {
                let config = self.config();
                let in_force = self.in_force.read().map(|g| g.clone()).ok();
                let streaming = self.events.receiver_count() > 0;
                let mut touched = Vec::new();
                if let (Ok(mut tracks), Some(f)) = (self.tracks.lock(), in_force) {
                    for p in &plots {
                        if tracks.feed(&config, p, &f.biases[p.radar]) && streaming {
                            touched.extend(TrackTable::key(&config, p));
                        }
                    }
                    tracks.age_out();
                    touched.sort();
                    touched.dedup();
                    for key in touched {
                        if let Some(v) = tracks.view(&config, &key, false) {
                            let _ = self.events.send(StreamEvent::Track(v));
                        }
                    }
                }
                let counters = self.radar_counters();
                for p in &plots {
                    Self::count_plot(&counters, p);
                }
                if let Ok(mut b) = self.buffer.lock() {
                    b.push_plots(plots);
                }
            }
            Batch::References(refs) => {
                if let Ok(mut b) = self.buffer.lock() {
                    b.push_references(refs);
                }
            }
        }
    }

    /// Runs registration on everything buffered, stores the run, updates corrections.
    pub async fn run_registration(
        self: &Arc<Self>,
        trigger: Trigger,
    ) -> Result<(RunRecord, Vec<StoredEstimate>), ServiceError> {
        let _guard = self.run_lock.lock().await;
        let started = SystemTime::now();
        let snapshot = self
            .buffer
            .lock()
            .map_err(|_| ServiceError::Task("buffer lock poisoned".into()))?
            .snapshot();
        let config = self.config();
        let (solution, obs_counts, data_time) = tokio::task::spawn_blocking(move || {
            let obs = snapshot.observations(&config);
            let counts = (
                obs.radars.iter().map(|r| r.len()).sum::<usize>(),
                obs.reference.len(),
            );
            let solution = register(&config, &obs, config.mode);
            (solution, counts, snapshot.newest_time())
        })
        .await
        .map_err(|e| ServiceError::Task(e.to_string()))?;
        let (record, stored) = self
            .store
            .insert_run(RunInput {
                started,
                finished: SystemTime::now(),
                trigger,
                plots: obs_counts.0,
                reference_points: obs_counts.1,
                data_time,
                solution: &solution,
            })
            .await?;
        // A correction changes only when a new estimate is accepted.
        if let Ok(mut guard) = self.in_force.write() {
            let mut next = (**guard).clone();
            for (i, (est, st)) in solution.estimates.iter().zip(&stored).enumerate() {
                if est.status == Status::Accepted {
                    next.biases[i] = est.bias;
                    next.estimates[i] = Some(st.clone());
                }
            }
            *guard = Arc::new(next);
        }
        if let Ok(mut latest) = self.latest.write() {
            for (i, st) in stored.iter().enumerate() {
                latest[i] = Some(st.clone());
            }
        }
        let _ = self.events.send(StreamEvent::Run(record.clone()));
        if let Ok(mut c) = self.runs.lock() {
            c.completed += 1;
            c.last_duration_s = record.duration_ms / 1000.0;
            c.last_accepted = record.accepted as u64;
        }
        tracing::info!(
            run_id = record.run_id,
            accepted = record.accepted,
            radars = solution.estimates.len(),
            plots = record.plots,
            duration_ms = record.duration_ms,
            "registration run"
        );
        Ok((record, stored))
    }
}

/// The bound listeners of a service.
pub struct Listeners {
    pub http: TcpListener,
    pub tcp: TcpListener,
    /// ASTERIX over UDP: the unicast sockets, then the multicast ones.
    pub asterix_udp: Vec<UdpSocket>,
    pub asterix_tcp: Option<TcpListener>,
}

impl Listeners {
    pub async fn bind(config: &Config) -> std::io::Result<Listeners> {
        let mut asterix_udp = Vec::new();
        for addr in &config.asterix.udp {
            asterix_udp.push(UdpSocket::bind(addr).await?);
        }
        for m in &config.asterix.multicast {
            asterix_udp.push(crate::ingest::asterix::bind_multicast(m)?);
        }
        let asterix_tcp = match &config.asterix.tcp {
            Some(a) => Some(TcpListener::bind(a).await?),
            None => None,
        };
        Ok(Listeners {
            http: TcpListener::bind(&config.server.http).await?,
            tcp: TcpListener::bind(&config.server.tcp).await?,
            asterix_udp,
            asterix_tcp,
        })
    }
}

/// A started service: its addresses, state, and the tasks it owns.
pub struct Running {
    pub http_addr: SocketAddr,
    pub tcp_addr: SocketAddr,
    pub asterix_udp_addrs: Vec<SocketAddr>,
    pub asterix_tcp_addr: Option<SocketAddr>,
    pub state: Arc<AppState>,
    pub shutdown: CancellationToken,
    tasks: Vec<JoinHandle<()>>,
    consumer: JoinHandle<()>,
}

impl Running {
    /// Stops accepting, drains accepted batches, abandons a running registration (its
    /// transaction never commits), closes the database; bounded by the configured deadline.
    pub async fn stop(self) {
        self.shutdown.cancel();
        let deadline = Duration::from_secs_f64(self.state.config().server.shutdown_timeout_s);
        let state = self.state.clone();
        let drain = async move {
            for t in self.tasks {
                let _ = t.await;
            }
            let _ = self.consumer.await;
        };
        if tokio::time::timeout(deadline, drain).await.is_err() {
            tracing::warn!("shutdown deadline passed; abandoning the remaining work");
        }
        state.store.close().await;
    }
}

/// Refuses what would expose the service without authentication: an HTTP or NDJSON
/// listener off loopback without tokens, an ASTERIX listener off loopback (or a
/// multicast group) while some radar accepts ASTERIX from any address.
fn check_exposure(config: &Config, listeners: &Listeners) -> Result<(), ServiceError> {
    for l in [&listeners.http, &listeners.tcp] {
        let addr = l.local_addr()?;
        if !addr.ip().is_loopback() && config.auth.enabled() && config.server.tls.is_none() {
            tracing::warn!(%addr, "tokens travel in clear text: set server.tls_cert and server.tls_key");
        }
        if !addr.ip().is_loopback() && !config.auth.enabled() {
            return Err(ServiceError::Exposed(format!(
                "refusing to listen on {addr} without authentication: configure \
                 [[auth.station]] and [[auth.operator]] tokens, or bind to a loopback \
                 address (docs/SECURITY.md)"
            )));
        }
    }
    let mut asterix: Vec<SocketAddr> = listeners
        .asterix_udp
        .iter()
        .map(UdpSocket::local_addr)
        .collect::<std::io::Result<_>>()?;
    if let Some(t) = &listeners.asterix_tcp {
        asterix.push(t.local_addr()?);
    }
    let open = config
        .radars
        .iter()
        .find(|r| r.sac_sic.is_some() && r.sources.is_empty());
    if let (Some(addr), Some(radar)) = (asterix.iter().find(|a| !a.ip().is_loopback()), open) {
        return Err(ServiceError::Exposed(format!(
            "refusing to accept ASTERIX on {addr}: ASTERIX carries no authentication and \
             radar {} has no `sources` (the addresses its data may come from)",
            radar.id
        )));
    }
    if config.auth.enabled() && config.auth.operators.is_empty() {
        tracing::warn!(
            "tokens are configured but no operator: registration runs and reloads are refused to everyone"
        );
    }
    Ok(())
}

/// Starts the service on bound listeners: database, restored corrections, ingest
/// consumer, periodic registration, HTTP and TCP servers.
pub async fn start(config: Config, listeners: Listeners) -> Result<Running, ServiceError> {
    check_exposure(&config, &listeners)?;
    let store = Store::open(&config.server.database).await?;
    let n = config.radars.len();
    let mut in_force = InForce {
        biases: vec![BiasVector::zeros(); n],
        estimates: vec![None; n],
    };
    let mut latest = vec![None; n];
    for (i, r) in config.radars.iter().enumerate() {
        if let Some(e) = store.latest_accepted(&r.id).await? {
            in_force.biases[i] = e.bias();
            in_force.estimates[i] = Some(e);
        }
        latest[i] = store.history(&r.id, 1).await?.into_iter().next();
    }
    let publisher = publish::Publisher::bind(&config).await?;
    let (tx, mut rx) = mpsc::channel(config.server.ingest_queue);
    let (events, _) = broadcast::channel(4096);
    let state = Arc::new(AppState {
        config_source: std::sync::OnceLock::new(),
        buffer: std::sync::Mutex::new(Buffer::new(&config)),
        tracks: std::sync::Mutex::new(TrackTable::new(&config)),
        in_force: RwLock::new(Arc::new(in_force)),
        latest: RwLock::new(latest),
        stats: RwLock::new((0..n).map(|_| Arc::default()).collect()),
        store,
        ingest: tx,
        events,
        run_lock: Mutex::new(()),
        tcp_limit: crate::limits::ConnectionLimit::new(
            config.server.tcp_max_connections,
            config.server.max_connections_per_address,
        ),
        rejected: std::sync::Mutex::new(Default::default()),
        runs: std::sync::Mutex::new(RunCounters::default()),
        latency_s: std::sync::Mutex::new(std::collections::VecDeque::with_capacity(
            LATENCY_SAMPLES,
        )),
        asterix_stats: AsterixStats::default(),
        radar_service: RwLock::new(vec![RadarService::default(); n]),
        publisher,
        live: RwLock::new(Arc::new(Live::new(config))),
    });
    let shutdown = CancellationToken::new();
    let http_addr = listeners.http.local_addr()?;
    let tcp_addr = listeners.tcp.local_addr()?;
    let asterix_udp_addrs = listeners
        .asterix_udp
        .iter()
        .map(UdpSocket::local_addr)
        .collect::<std::io::Result<Vec<_>>>()?;
    let asterix_tcp_addr = listeners
        .asterix_tcp
        .as_ref()
        .map(TcpListener::local_addr)
        .transpose()?;

    let consumer = {
        let state = state.clone();
        let token = shutdown.clone();
        tokio::spawn(async move {
            loop {
                tokio::select! {
                    biased;
                    batch = rx.recv() => match batch {
                        Some(b) => state.consume(b),
                        None => break,
                    },
                    _ = token.cancelled() => {
                        // Drain what was accepted before the stop.
                        while let Ok(b) = rx.try_recv() {
                            state.consume(b);
                        }
                        break;
                    }
                }
            }
        })
    };

    let registration = {
        let state = state.clone();
        let token = shutdown.clone();
        tokio::spawn(async move {
            let period = Duration::from_secs_f64(state.config().registration.interval_s);
            let mut ticker = tokio::time::interval_at(tokio::time::Instant::now() + period, period);
            ticker.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Delay);
            let mut seen = 0;
            loop {
                tokio::select! {
                    _ = token.cancelled() => break,
                    _ = ticker.tick() => {
                        // Nothing new since the last periodic run: the result would be the same.
                        let received = state.plots_received_total();
                        if received == seen {
                            continue;
                        }
                        seen = received;
                        tokio::select! {
                            _ = token.cancelled() => break,
                            r = state.run_registration(Trigger::Periodic) => {
                                if let Err(e) = r {
                                    if let Ok(mut c) = state.runs.lock() {
                                        c.failed += 1;
                                    }
                                    tracing::error!(error = %e, "registration run failed");
                                }
                            }
                        }
                    }
                }
            }
        })
    };

    let tls = match &state.config().server.tls {
        Some(files) => Some(crate::tls::acceptor(files)?),
        None => None,
    };
    let http = {
        let app = crate::api::router(state.clone());
        let server = state.config().server.clone();
        tokio::spawn(crate::api::serve::serve(
            listeners.http,
            app,
            crate::limits::ConnectionLimit::new(
                server.http_max_connections,
                server.max_connections_per_address,
            ),
            Duration::from_secs_f64(server.header_timeout_s),
            tls.clone(),
            shutdown.clone(),
        ))
    };

    let tcp = {
        let state = state.clone();
        let token = shutdown.clone();
        tokio::spawn(crate::ingest::tcp::serve(listeners.tcp, state, tls, token))
    };

    let mut tasks = vec![http, tcp, registration];
    for socket in listeners.asterix_udp {
        tasks.push(tokio::spawn(crate::ingest::asterix::serve_udp(
            socket,
            state.clone(),
            shutdown.clone(),
        )));
    }
    if let Some(listener) = listeners.asterix_tcp {
        tasks.push(tokio::spawn(crate::ingest::asterix::serve_tcp(
            listener,
            state.clone(),
            shutdown.clone(),
        )));
    }
    tasks.push(tokio::spawn(publish::run_cat062(
        state.clone(),
        shutdown.clone(),
    )));

    tracing::info!(%http_addr, %tcp_addr, asterix_udp = ?asterix_udp_addrs, asterix_tcp = ?asterix_tcp_addr, "gridlock listening");
    Ok(Running {
        http_addr,
        tcp_addr,
        asterix_udp_addrs,
        asterix_tcp_addr,
        state,
        shutdown,
        tasks,
        consumer,
    })
}
