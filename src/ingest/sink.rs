//! The one handle every listener holds: the ingest queue, the refusal counters, the
//! configuration in force (with the parsers built for it) and a read-only view of the
//! corrections in force. Listeners never see the buffer, the tracks or the database.

use std::sync::{Arc, Mutex, PoisonError};
use std::time::Instant;

use tokio::sync::{mpsc, watch};

use super::Parser;
use super::asterix::{StationStatus, Translator};
use super::duplicates::Duplicates;
use crate::config::Config;
use crate::domain::{Corrections, Plot, RadarIdx, ReferencePoint};
use crate::infra::telemetry::Telemetry;
use crate::output::Publisher;

/// One accepted unit of ingest work.
pub enum Batch {
    Plots(Vec<Plot>),
    References(Vec<ReferencePoint>),
}

/// A batch in the ingest queue, stamped when it was accepted.
pub struct Queued {
    pub(crate) at: Instant,
    pub(crate) batch: Batch,
}

/// What a configuration reload replaces at once: the configuration and what parses
/// against it.
pub struct Live {
    pub(crate) config: Arc<Config>,
    pub(crate) parser: Parser,
    /// ASTERIX SAC/SIC mapping, sources and reference quality filter.
    pub(crate) asterix: Translator,
}

impl Live {
    pub fn new(config: Config) -> Live {
        Live {
            parser: Parser::new(&config),
            asterix: Translator::for_service(&config),
            config: Arc::new(config),
        }
    }
}

/// Each radar's latest CAT034 status, written by the ASTERIX listeners. The lock is
/// private and held only to copy a value in or out.
#[derive(Default)]
pub(crate) struct StationBoard(Mutex<Vec<StationStatus>>);

impl StationBoard {
    pub(crate) fn update(&self, radar: RadarIdx, apply: impl FnOnce(&mut StationStatus)) {
        let mut all = self.0.lock().unwrap_or_else(PoisonError::into_inner);
        if all.len() <= radar.index() {
            all.resize(radar.index() + 1, StationStatus::default());
        }
        apply(&mut all[radar.index()]);
    }

    /// The status of every radar heard from so far, by radar index.
    pub(crate) fn snapshot(&self) -> Vec<StationStatus> {
        self.0
            .lock()
            .unwrap_or_else(PoisonError::into_inner)
            .clone()
    }
}

/// The ingest side's handle: cheap to clone, one per connection.
#[derive(Clone)]
pub struct Sink {
    queue: mpsc::Sender<Queued>,
    live: watch::Receiver<Arc<Live>>,
    corrections: watch::Receiver<Arc<Corrections>>,
    telemetry: Arc<Telemetry>,
    stations: Arc<StationBoard>,
    output: Option<Arc<Publisher>>,
    /// The plots re-emitted as corrected CAT048 over the last [`FORWARD_HORIZON_S`]:
    /// every listener's, so a feed reaching two of them is forwarded once.
    forwarded: Arc<Mutex<Duplicates>>,
}

/// How long a forwarded plot is remembered, seconds (copies over two paths arrive
/// within a second or two of each other).
const FORWARD_HORIZON_S: f64 = 60.0;
/// …and how many at most: a minute of a large network's plots.
const FORWARD_MAX_PLOTS: usize = 500_000;

impl Sink {
    pub fn new(
        queue: mpsc::Sender<Queued>,
        live: watch::Receiver<Arc<Live>>,
        corrections: watch::Receiver<Arc<Corrections>>,
        telemetry: Arc<Telemetry>,
        output: Option<Arc<Publisher>>,
    ) -> Sink {
        Sink {
            queue,
            live,
            corrections,
            telemetry,
            stations: Arc::default(),
            output,
            forwarded: Arc::new(Mutex::new(Duplicates::new(
                FORWARD_HORIZON_S,
                FORWARD_MAX_PLOTS,
            ))),
        }
    }

    /// The plots forwarded so far, their index moved to the wall clock's `now_s` (not a
    /// station's: a clock ahead would make it forget the others').
    pub(crate) fn forwarded(&self, now_s: f64) -> &Mutex<Duplicates> {
        self.forwarded
            .lock()
            .unwrap_or_else(PoisonError::into_inner)
            .advance(Some(now_s));
        &self.forwarded
    }

    /// The configuration and parsers in force.
    pub(crate) fn live(&self) -> Arc<Live> {
        self.live.borrow().clone()
    }

    pub(crate) fn config(&self) -> Arc<Config> {
        self.live.borrow().config.clone()
    }

    /// The corrections in force (for re-emitted CAT048).
    pub(crate) fn corrections(&self) -> Arc<Corrections> {
        self.corrections.borrow().clone()
    }

    pub fn telemetry(&self) -> &Telemetry {
        &self.telemetry
    }

    pub(crate) fn stations(&self) -> &StationBoard {
        &self.stations
    }

    pub(crate) fn output(&self) -> Option<&Publisher> {
        self.output.as_deref()
    }

    /// Queues a batch, waiting while the queue is full (TCP backpressure); false once
    /// the consumer has stopped.
    pub(crate) async fn submit(&self, batch: Batch) -> bool {
        self.queue
            .send(Queued {
                at: Instant::now(),
                batch,
            })
            .await
            .is_ok()
    }

    /// Queues a batch if there is room now.
    pub(crate) fn try_submit(&self, batch: Batch) -> bool {
        self.queue
            .try_send(Queued {
                at: Instant::now(),
                batch,
            })
            .is_ok()
    }

    /// Batches waiting for the consumer.
    pub(crate) fn queue_depth(&self) -> usize {
        self.queue.max_capacity() - self.queue.capacity()
    }

    /// Counts a refusal by radar (when known) and reason, and says so in the log (at
    /// most once per radar every few seconds).
    pub(crate) fn refuse(&self, radar: Option<RadarIdx>, reason: &str) {
        let config = self.config();
        let known = radar.filter(|r| r.index() < config.network.radars.len());
        let name = known.map_or("unknown", |r| config.network.radar(r).id.as_str());
        self.telemetry.refuse(name, reason);
        let key = known.map_or(config.network.radars.len(), RadarIdx::index);
        if self.telemetry.warnings.allow(key) {
            tracing::warn!(
                radar = name,
                reason,
                "input refused (counted in gridlock_ingest_rejected_total)"
            );
        }
    }
}
