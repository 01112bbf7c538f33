//! Wiring: the one module that knows the listeners, the ingest side, the pipeline and
//! the API. It binds the listeners, builds the channels between the parts, starts every
//! task and owns them ([`Running`]), applies configuration reloads, and stops it all
//! within a bounded drain.

pub mod reload;

use std::net::SocketAddr;
use std::sync::{Arc, OnceLock};
use std::time::Duration;

use tokio::net::{TcpListener, UdpSocket};
use tokio::sync::{broadcast, mpsc, watch};
use tokio::task::JoinHandle;
use tokio_util::sync::CancellationToken;

use crate::api::ApiState;
use crate::config::Config;
use crate::domain::Corrections;
use crate::infra::limits::ConnectionLimit;
use crate::infra::tasks::Tasks;
use crate::infra::telemetry::Telemetry;
use crate::ingest::{Live, Sink};
use crate::output::Publisher;
use crate::pipeline::consumer::Reader;
use crate::pipeline::runner::Runs;
use crate::pipeline::{PipelineError, cat062, cat063, consumer, runner};
use crate::storage::{StorageError, Store};
pub use reload::{ReloadError, Reloader};

#[derive(Debug, thiserror::Error)]
pub enum RuntimeError {
    #[error(transparent)]
    Storage(#[from] StorageError),
    #[error(transparent)]
    Pipeline(#[from] PipelineError),
    #[error("{0}")]
    Io(#[from] std::io::Error),
    #[error("{0}")]
    Exposed(String),
    #[error(transparent)]
    Tls(#[from] crate::infra::tls::TlsError),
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
    pub(crate) async fn bind(config: &Config) -> std::io::Result<Listeners> {
        let mut asterix_udp = Vec::new();
        for addr in &config.asterix.udp {
            asterix_udp.push(UdpSocket::bind(addr).await?);
        }
        for m in &config.asterix.multicast {
            asterix_udp.push(crate::ingest::asterix::listen::bind_multicast(m)?);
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

/// A started service: its addresses, its handles, and the tasks it owns.
pub struct Running {
    pub http_addr: SocketAddr,
    pub tcp_addr: SocketAddr,
    pub asterix_udp_addrs: Vec<SocketAddr>,
    pub asterix_tcp_addr: Option<SocketAddr>,
    /// Where plots and references go in, as a listener would hand them over.
    pub sink: Sink,
    /// Snapshots and views of the buffer and tracks.
    pub pipeline: Reader,
    /// Registration runs and the estimates.
    pub(crate) runs: Runs,
    /// Configuration reloads (SIGHUP, the API).
    pub reloader: Arc<Reloader>,
    pub(crate) shutdown: CancellationToken,
    store: Store,
    shutdown_timeout: Duration,
    tasks: Vec<JoinHandle<()>>,
    consumer: JoinHandle<()>,
}

impl Running {
    /// Stops accepting, drains accepted batches, abandons a running registration (its
    /// transaction never commits), closes the database; bounded by the configured deadline.
    pub async fn stop(self) {
        self.shutdown.cancel();
        let drain = async move {
            for t in self.tasks {
                let _ = t.await;
            }
            let _ = self.consumer.await;
        };
        if tokio::time::timeout(self.shutdown_timeout, drain)
            .await
            .is_err()
        {
            tracing::warn!("shutdown deadline passed; abandoning the remaining work");
        }
        self.store.close().await;
    }

    /// Plots accepted so far over all radars.
    pub(crate) fn plots_accepted(&self) -> u64 {
        let config = self.sink.config();
        config
            .network
            .radars
            .iter()
            .map(|r| self.sink.telemetry().plots_of(&r.id))
            .sum()
    }
}

/// Refuses what would expose the service without authentication: an HTTP or NDJSON
/// listener off loopback without tokens, an ASTERIX listener off loopback (or a
/// multicast group) while some radar accepts ASTERIX from any address.
fn check_exposure(config: &Config, listeners: &Listeners) -> Result<(), RuntimeError> {
    for l in [&listeners.http, &listeners.tcp] {
        let addr = l.local_addr()?;
        if !addr.ip().is_loopback() && config.auth.enabled() && config.server.tls().is_none() {
            tracing::warn!(%addr, "tokens travel in clear text: set server.tls_cert and server.tls_key");
        }
        if !addr.ip().is_loopback() && !config.auth.enabled() {
            return Err(RuntimeError::Exposed(format!(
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
        .network
        .radars
        .iter()
        .find(|r| r.sac_sic.is_some() && r.sources.is_empty());
    if let (Some(addr), Some(radar)) = (asterix.iter().find(|a| !a.ip().is_loopback()), open) {
        return Err(RuntimeError::Exposed(format!(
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

/// The addresses the listeners are bound to (port 0 resolved).
struct Addresses {
    http_addr: SocketAddr,
    tcp_addr: SocketAddr,
    asterix_udp_addrs: Vec<SocketAddr>,
    asterix_tcp_addr: Option<SocketAddr>,
}

impl Listeners {
    fn addresses(&self) -> std::io::Result<Addresses> {
        Ok(Addresses {
            http_addr: self.http.local_addr()?,
            tcp_addr: self.tcp.local_addr()?,
            asterix_udp_addrs: self
                .asterix_udp
                .iter()
                .map(UdpSocket::local_addr)
                .collect::<std::io::Result<Vec<_>>>()?,
            asterix_tcp_addr: self
                .asterix_tcp
                .as_ref()
                .map(TcpListener::local_addr)
                .transpose()?,
        })
    }
}

/// What the listeners' tasks share: where plots go, the connection limits and TLS, and
/// the tasks' watch and stop.
struct Serving<'a> {
    sink: &'a Sink,
    tcp_limit: ConnectionLimit,
    tls: Option<tokio_rustls::TlsAcceptor>,
    watched: &'a Tasks,
    shutdown: &'a CancellationToken,
}

impl Serving<'_> {
    /// One task per listener: HTTP (the API), NDJSON over TCP, ASTERIX over UDP and TCP.
    fn serve(self, listeners: Listeners, app: axum::Router) -> Vec<JoinHandle<()>> {
        let server = self.sink.config().server.clone();
        let shutdown = self.shutdown;
        let mut tasks = vec![
            self.watched.watch(
                "http",
                tokio::spawn(crate::api::serve::serve(
                    listeners.http,
                    app,
                    ConnectionLimit::new(
                        server.http_max_connections,
                        server.max_connections_per_address,
                    ),
                    Duration::from_secs_f64(server.header_timeout_s),
                    self.tls.clone(),
                    shutdown.clone(),
                )),
            ),
            self.watched.watch(
                "tcp",
                tokio::spawn(crate::ingest::tcp::serve(
                    listeners.tcp,
                    self.sink.clone(),
                    self.tcp_limit,
                    self.tls,
                    shutdown.clone(),
                )),
            ),
        ];
        let udp_buffer_bytes = self.sink.config().asterix.udp_receive_buffer_bytes;
        for socket in listeners.asterix_udp {
            let task = tokio::spawn(crate::ingest::asterix::listen::serve_udp(
                socket,
                self.sink.clone(),
                udp_buffer_bytes,
                shutdown.clone(),
            ));
            tasks.push(self.watched.watch("asterix_udp", task));
        }
        if let Some(listener) = listeners.asterix_tcp {
            tasks.push(self.watched.watch(
                "asterix_tcp",
                tokio::spawn(crate::ingest::asterix::listen::serve_tcp(
                    listener,
                    self.sink.clone(),
                    ConnectionLimit::new(
                        server.tcp_max_connections,
                        server.max_connections_per_address,
                    ),
                    shutdown.clone(),
                )),
            ));
        }
        tasks
    }
}

async fn open_store(config: &Config) -> Result<Store, RuntimeError> {
    let store = Store::open(&config.server.database, &config.cluster.instance).await?;
    tracing::info!(
        instance = %config.cluster.instance,
        database = %crate::storage::redact(&config.server.database),
        "database open"
    );
    Ok(store)
}

/// The TCP stream's connection caps: in all, per address, and before the handshake.
fn tcp_limit(server: &crate::config::ServerConfig) -> ConnectionLimit {
    ConnectionLimit::new(
        server.tcp_max_connections,
        server.max_connections_per_address,
    )
    .with_unauthenticated(
        server.tcp_max_unauthenticated,
        server.tcp_max_unauthenticated_per_address,
    )
}

/// The ASTERIX output tasks on the publisher: CAT062 tracks, CAT063 sensor status.
fn outputs(
    publisher: Arc<Publisher>,
    reader: &Reader,
    runs: &Runs,
    live: watch::Receiver<Arc<Live>>,
    watched: &Tasks,
    shutdown: &CancellationToken,
) -> [JoinHandle<()>; 2] {
    let cat062 = cat062::run(
        publisher.clone(),
        reader.clone(),
        live.clone(),
        shutdown.clone(),
    );
    let cat063 = cat063::run(
        publisher,
        reader.clone(),
        runs.watch(),
        live,
        shutdown.clone(),
    );
    [
        watched.watch("cat062", tokio::spawn(cat062)),
        watched.watch("cat063", tokio::spawn(cat063)),
    ]
}

/// Starts the service on bound listeners: database, restored corrections, ingest
/// consumer, registration runner, HTTP, TCP and ASTERIX listeners, ASTERIX output.
/// `config_source` is the file a reload reads, when the service was started from one.
pub async fn start(
    config: Config,
    listeners: Listeners,
    config_source: Option<std::path::PathBuf>,
) -> Result<Running, RuntimeError> {
    check_exposure(&config, &listeners)?;
    let store = open_store(&config).await?;
    let telemetry = Arc::new(Telemetry::new());
    let shutdown = CancellationToken::new();
    let watched = Tasks::new(shutdown.clone());
    let (cluster, cluster_tasks) =
        crate::cluster::start(&store, &config.cluster, telemetry.clone(), shutdown.clone()).await?;
    let server = config.server.clone();
    let tls = match &server.tls() {
        Some(files) => Some(crate::infra::tls::acceptor(files)?),
        None => None,
    };
    let (publisher, output_tasks) =
        match Publisher::bind(&config, telemetry.clone(), &shutdown).await? {
            Some((p, tasks)) => (Some(Arc::new(p)), tasks),
            None => (None, Vec::new()),
        };
    let n = config.network.radars.len();
    let (live_tx, live) = watch::channel(Arc::new(Live::new(config)));
    let (corrections_tx, corrections) = watch::channel(Arc::new(Corrections::zeros(n)));
    let (queue_tx, queue) = mpsc::channel(server.ingest_queue);
    let (events, _) = broadcast::channel(4096);

    let (reader, consumer) = consumer::spawn(
        queue,
        live.clone(),
        corrections.clone(),
        events.clone(),
        telemetry.clone(),
        shutdown.clone(),
    );
    let (runs, runner) = runner::spawn(
        store.clone(),
        cluster.clone(),
        reader.clone(),
        live.clone(),
        corrections_tx,
        events.clone(),
        telemetry.clone(),
        shutdown.clone(),
    )
    .await?;
    let sink = Sink::new(
        queue_tx,
        live.clone(),
        corrections,
        telemetry.clone(),
        publisher.clone(),
    );
    let source = OnceLock::new();
    if let Some(path) = config_source {
        let _ = source.set(path);
    }
    let reloader = Arc::new(Reloader::new(live_tx, source));
    let tcp_limit = tcp_limit(&server);

    let addresses = listeners.addresses()?;
    let app = crate::api::router(ApiState {
        sink: sink.clone(),
        pipeline: reader.clone(),
        runs: runs.clone(),
        store: store.reader(),
        cluster,
        events: events.clone(),
        reload: reloader.clone(),
        tcp_limit: tcp_limit.clone(),
        shutdown: shutdown.clone(),
        tasks: watched.clone(),
    });
    let mut tasks: Vec<_> = cluster_tasks
        .into_iter()
        .map(|t| watched.watch("cluster", t))
        .collect();
    tasks.push(watched.watch("runner", runner));
    tasks.extend(
        output_tasks
            .into_iter()
            .map(|t| watched.watch("asterix_tcp_out", t)),
    );
    let serving = Serving {
        sink: &sink,
        tcp_limit,
        tls,
        watched: &watched,
        shutdown: &shutdown,
    };
    tasks.extend(serving.serve(listeners, app));
    if let Some(publisher) = publisher {
        tasks.extend(outputs(
            publisher, &reader, &runs, live, &watched, &shutdown,
        ));
    }

    let Addresses {
        http_addr,
        tcp_addr,
        asterix_udp_addrs,
        asterix_tcp_addr,
    } = addresses;
    tracing::info!(%http_addr, %tcp_addr, asterix_udp = ?asterix_udp_addrs, asterix_tcp = ?asterix_tcp_addr, "gridlock listening");
    Ok(Running {
        http_addr,
        tcp_addr,
        asterix_udp_addrs,
        asterix_tcp_addr,
        sink,
        pipeline: reader,
        runs,
        reloader,
        shutdown,
        store,
        shutdown_timeout: Duration::from_secs_f64(server.shutdown_timeout_s),
        tasks,
        consumer: watched.watch("consumer", consumer),
    })
}
