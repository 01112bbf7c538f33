//! The ingest consumer: the one owner of the time-alignment buffer and the live track
//! table, and the network's data clock. It takes accepted batches off the queue,
//! advances the clock, corrects and tracks their plots with the corrections in force,
//! buffers them, and answers [`Reader`] queries (buffer
//! snapshots for runs and quality, track views, figures) between batches. Nobody else
//! touches the buffer or the tracks, so neither needs a lock.

use std::collections::VecDeque;
use std::sync::Arc;

use tokio::sync::{broadcast, mpsc, oneshot, watch};
use tokio_util::sync::CancellationToken;

use super::{PipelineError, StreamEvent};
use crate::alignment::buffer::{Buffer, Snapshot};
use crate::alignment::clock::DataClock;
use crate::config::Config;
use crate::domain::{Corrections, Plot, RadarIdx, percentile};
use crate::infra::telemetry::{CauseLabel, RadarLabel, Telemetry};
use crate::ingest::duplicates::Duplicates;
use crate::ingest::{Batch, Live, Queued};
use crate::tracks::{Fed, QUALITY_SPAN_S, Quality, TrackTable, TrackView, quality};

/// Latency samples kept for the percentiles.
const LATENCY_SAMPLES: usize = 4096;

/// The consumer's figures at one moment.
#[derive(Debug, Clone, PartialEq, Default)]
pub(crate) struct Figures {
    /// The network's data time (UNIX seconds).
    pub(crate) data_time: Option<f64>,
    /// Per radar (config order), what its clock looks like.
    pub(crate) clocks: Vec<Option<ClockFigures>>,
    pub(crate) buffer_plots: usize,
    pub(crate) buffer_references: usize,
    pub(crate) evicted_cap: u64,
    pub(crate) evicted_window: u64,
    pub(crate) tracks: usize,
    /// Accepted-to-track-updated latency of recent batches.
    pub(crate) latency_p50_ms: Option<f64>,
    pub(crate) latency_p99_ms: Option<f64>,
}

/// One radar's clock against the network's.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(crate) struct ClockFigures {
    pub(crate) newest_time: f64,
    /// Its newest plot time minus the network's data time.
    pub(crate) offset_s: f64,
    pub(crate) jumps_back: u64,
    pub(crate) stale: u64,
    pub(crate) last_jump: Option<std::time::Instant>,
    pub(crate) last_stale: Option<std::time::Instant>,
}

/// What a reader may ask of the consumer.
enum Query {
    /// Everything buffered, or only the last `span_s` of plots.
    Snapshot {
        span_s: Option<f64>,
        reply: oneshot::Sender<Snapshot>,
    },
    Tracks {
        detail: bool,
        reply: oneshot::Sender<Vec<TrackView>>,
    },
    Track {
        target: String,
        reply: oneshot::Sender<Option<TrackView>>,
    },
    Figures {
        reply: oneshot::Sender<Figures>,
    },
    /// Stop consuming until `release` resolves (or its sender is dropped).
    Hold {
        held: oneshot::Sender<()>,
        release: oneshot::Receiver<()>,
    },
}

/// The read handle on the buffer and the tracks: every call is answered by the
/// consumer between two batches.
#[derive(Clone)]
pub struct Reader {
    queries: mpsc::Sender<Query>,
}

/// A held consumer: ingest stops being consumed until this is dropped.
pub struct Hold {
    _release: oneshot::Sender<()>,
}

impl Reader {
    async fn ask<T>(
        &self,
        query: impl FnOnce(oneshot::Sender<T>) -> Query,
    ) -> Result<T, PipelineError> {
        let (tx, rx) = oneshot::channel();
        self.queries
            .send(query(tx))
            .await
            .map_err(|_| PipelineError::Stopped)?;
        rx.await.map_err(|_| PipelineError::Stopped)
    }

    /// A copy of everything buffered.
    pub(crate) async fn snapshot(&self) -> Result<Snapshot, PipelineError> {
        self.ask(|reply| Query::Snapshot {
            span_s: None,
            reply,
        })
        .await
    }

    /// A copy of the plots within `span_s` of the newest.
    pub(crate) async fn recent(&self, span_s: f64) -> Result<Snapshot, PipelineError> {
        self.ask(|reply| Query::Snapshot {
            span_s: Some(span_s),
            reply,
        })
        .await
    }

    pub(crate) async fn tracks(&self, detail: bool) -> Result<Vec<TrackView>, PipelineError> {
        self.ask(|reply| Query::Tracks { detail, reply }).await
    }

    pub(crate) async fn track(&self, target: &str) -> Result<Option<TrackView>, PipelineError> {
        let target = target.to_string();
        self.ask(|reply| Query::Track { target, reply }).await
    }

    pub(crate) async fn figures(&self) -> Result<Figures, PipelineError> {
        self.ask(|reply| Query::Figures { reply }).await
    }

    /// The split-distance figure over the last [`QUALITY_SPAN_S`] of data, raw and with
    /// `corrections`.
    pub(crate) async fn quality(
        &self,
        config: Arc<Config>,
        corrections: Arc<Corrections>,
    ) -> Result<Quality, PipelineError> {
        let snapshot = self.recent(QUALITY_SPAN_S).await?;
        tokio::task::spawn_blocking(move || {
            let biases = corrections.padded(config.network.radars.len());
            quality(&config, &snapshot.observations(&config.network), &biases)
        })
        .await
        .map_err(|e| PipelineError::Task(e.to_string()))
    }

    /// Holds the consumer (maintenance and tests): the ingest queue fills and the
    /// listeners push back, as when the service is overloaded. Returns once held.
    pub async fn hold(&self) -> Result<Hold, PipelineError> {
        let (release_tx, release) = oneshot::channel();
        self.ask(|held| Query::Hold { held, release }).await?;
        Ok(Hold {
            _release: release_tx,
        })
    }
}

/// The consumer's state, owned by its task.
struct Consumer {
    clock: DataClock,
    /// Copies of what was already taken (a feed arriving twice) are used once.
    duplicates: Duplicates,
    buffer: Buffer,
    tracks: TrackTable,
    latency_s: VecDeque<f64>,
    /// The configuration the buffer and tracks follow.
    config: Arc<Config>,
    live: watch::Receiver<Arc<Live>>,
    corrections: watch::Receiver<Arc<Corrections>>,
    events: broadcast::Sender<StreamEvent>,
    telemetry: Arc<Telemetry>,
}

/// Starts the consumer on `queue`; it drains what was accepted before `shutdown` and
/// stops.
pub(crate) fn spawn(
    mut queue: mpsc::Receiver<Queued>,
    live: watch::Receiver<Arc<Live>>,
    corrections: watch::Receiver<Arc<Corrections>>,
    events: broadcast::Sender<StreamEvent>,
    telemetry: Arc<Telemetry>,
    shutdown: CancellationToken,
) -> (Reader, tokio::task::JoinHandle<()>) {
    let (queries_tx, mut queries) = mpsc::channel(64);
    let config = live.borrow().config.clone();
    let mut c = Consumer {
        clock: DataClock::default(),
        duplicates: Duplicates::new(
            config.network.registration.window_s,
            2 * config.network.registration.buffer_max_plots,
        ),
        buffer: Buffer::new(&config.network),
        tracks: TrackTable::new(&config),
        latency_s: VecDeque::with_capacity(LATENCY_SAMPLES),
        config,
        live,
        corrections,
        events,
        telemetry,
    };
    let task = tokio::spawn(async move {
        // Tracks age out by the wall clock too, when no data comes to move the data time.
        let mut ageing = tokio::time::interval(std::time::Duration::from_secs(5));
        ageing.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Delay);
        loop {
            tokio::select! {
                biased;
                q = queries.recv() => match q {
                    Some(q) => c.answer(q).await,
                    None => break,
                },
                _ = ageing.tick() => {
                    c.tracks.age_out(c.buffer.data_time(), std::time::Instant::now());
                }
                batch = queue.recv() => match batch {
                    Some(b) => c.consume(b),
                    None => break,
                },
                _ = shutdown.cancelled() => {
                    // Drain what was accepted before the stop.
                    while let Ok(b) = queue.try_recv() {
                        c.consume(b);
                    }
                    break;
                }
            }
        }
    });
    (
        Reader {
            queries: queries_tx,
        },
        task,
    )
}

impl Consumer {
    async fn answer(&mut self, q: Query) {
        // A reader that gave up waiting is no error.
        match q {
            Query::Snapshot { span_s, reply } => {
                let _ = reply.send(match span_s {
                    Some(s) => self.buffer.recent_snapshot(s),
                    None => self.buffer.snapshot(),
                });
            }
            Query::Tracks { detail, reply } => {
                let _ = reply.send(self.tracks.views(&self.config, detail));
            }
            Query::Track { target, reply } => {
                let _ = reply.send(self.tracks.view(&self.config, &target, true));
            }
            Query::Figures { reply } => {
                let _ = reply.send(self.figures());
            }
            Query::Hold { held, release } => {
                if held.send(()).is_ok() {
                    let _ = release.await;
                }
            }
        }
    }

    fn figures(&self) -> Figures {
        let mut sorted: Vec<f64> = self.latency_s.iter().copied().collect();
        sorted.sort_by(f64::total_cmp);
        let data_time = self.buffer.data_time();
        Figures {
            data_time,
            clocks: RadarIdx::all(self.config.network.radars.len())
                .map(|r| {
                    self.clock.radar(r).map(|c| ClockFigures {
                        newest_time: c.newest_s,
                        offset_s: data_time.map_or(0.0, |t| c.newest_s - t),
                        jumps_back: c.jumps_back,
                        stale: c.stale,
                        last_jump: c.last_jump,
                        last_stale: c.last_stale,
                    })
                })
                .collect(),
            buffer_plots: self.buffer.len(),
            buffer_references: self.buffer.reference_len(),
            evicted_cap: self.buffer.evicted_cap,
            evicted_window: self.buffer.evicted_window,
            tracks: self.tracks.len(),
            latency_p50_ms: percentile(&sorted, 0.5).map(|s| s * 1000.0),
            latency_p99_ms: percentile(&sorted, 0.99).map(|s| s * 1000.0),
        }
    }

    /// Takes a reloaded configuration's buffer window and cap.
    fn follow_config(&mut self) {
        if self.live.has_changed().unwrap_or(false) {
            self.config = self.live.borrow_and_update().config.clone();
            self.buffer.retune(&self.config.network);
            let reg = &self.config.network.registration;
            self.duplicates
                .retune(reg.window_s, 2 * reg.buffer_max_plots);
        }
    }

    fn consume(&mut self, queued: Queued) {
        self.follow_config();
        let (cap, window) = (self.buffer.evicted_cap, self.buffer.evicted_window);
        match queued.batch {
            Batch::Plots(mut plots) => {
                self.drop_copies(&mut plots);
                self.observe_time(&plots, queued.at);
                self.duplicates.advance(self.buffer.data_time());
                self.track(&plots, queued.at);
                self.count(&plots);
                self.buffer.push_plots(plots);
                let latency = queued.at.elapsed().as_secs_f64();
                if self.latency_s.len() == LATENCY_SAMPLES {
                    self.latency_s.pop_front();
                }
                self.latency_s.push_back(latency);
                self.telemetry.plot_to_track_latency_s.observe(latency);
            }
            Batch::References(mut refs) => {
                let before = refs.len();
                refs.retain(|r| !self.duplicates.reference(r));
                self.telemetry
                    .references_duplicate
                    .inc_by((before - refs.len()) as u64);
                // References never move the data clock.
                self.telemetry.references_accepted.inc_by(refs.len() as u64);
                self.buffer.push_references(refs);
            }
        }
        let evicted = |cause| {
            self.telemetry
                .buffer_evicted
                .get_or_create(&CauseLabel { cause })
                .clone()
        };
        evicted("cap").inc_by(self.buffer.evicted_cap - cap);
        evicted("window").inc_by(self.buffer.evicted_window - window);
    }

    /// Removes the plots that are copies of plots already taken, counted per radar.
    fn drop_copies(&mut self, plots: &mut Vec<Plot>) {
        let mut copies = vec![0u64; self.config.network.radars.len()];
        plots.retain(|p| {
            let copy = self.duplicates.plot(p);
            if copy && let Some(n) = copies.get_mut(p.radar.index()) {
                *n += 1;
            }
            !copy
        });
        for (r, n) in self.config.network.radars.iter().zip(copies) {
            if n > 0 {
                self.telemetry
                    .plots_duplicate
                    .get_or_create(&RadarLabel {
                        radar: r.id.clone(),
                    })
                    .inc_by(n);
            }
        }
    }

    /// Feeds the tracks with the corrections in force and streams the updated ones.
    fn track(&mut self, plots: &[Plot], received: std::time::Instant) {
        let corrections = self.corrections.borrow().clone();
        let streaming = self.events.receiver_count() > 0;
        let mut touched = Vec::new();
        for p in plots {
            match self
                .tracks
                .feed(&self.config, p, &corrections.of(p.radar), received)
            {
                Fed::Tracked if streaming => touched.extend(TrackTable::key(&self.config, p)),
                Fed::TableFull => {
                    let radar = self.config.network.radar(p.radar).id.clone();
                    self.telemetry
                        .tracks_refused
                        .get_or_create(&RadarLabel { radar })
                        .inc();
                }
                _ => {}
            }
        }
        self.tracks.age_out(self.buffer.data_time(), received);
        touched.sort();
        touched.dedup();
        for key in touched {
            if let Some(v) = self.tracks.view(&self.config, &key, false) {
                let _ = self.events.send(StreamEvent::Track(v));
            }
        }
    }

    /// Advances the data clock with a batch's plots, and counts per radar the plots that
    /// jump back in time or arrive already outside the window.
    fn observe_time(&mut self, plots: &[Plot], at: std::time::Instant) {
        for p in plots {
            if self.clock.observe(p.radar, p.time_s, at) {
                let radar = &self.config.network.radar(p.radar).id;
                self.telemetry
                    .time_jumps
                    .get_or_create(&RadarLabel {
                        radar: radar.clone(),
                    })
                    .inc();
                if self.telemetry.warnings.allow(p.radar.index()) {
                    tracing::warn!(radar = %radar, time = p.time_s, "radar clock jumped back by more than a minute");
                }
            }
        }
        self.buffer
            .advance(self.clock.now(std::time::Instant::now()));
        for p in plots {
            if self.buffer.is_stale(p.time_s) {
                self.clock.stale(p.radar, at);
                let radar = &self.config.network.radar(p.radar).id;
                self.telemetry
                    .plots_stale
                    .get_or_create(&RadarLabel {
                        radar: radar.clone(),
                    })
                    .inc();
                // Taken at the door, dropped here: counted with the refusals too.
                self.telemetry.refuse(radar, "stale");
                if self.telemetry.warnings.allow(p.radar.index()) {
                    tracing::warn!(
                        radar = %radar,
                        time = p.time_s,
                        data_time = self.buffer.data_time(),
                        "plot older than the window: dropped (is the radar's clock behind?)"
                    );
                }
            }
        }
    }

    /// Per-radar counters: plots accepted and the newest plot time, once per radar and
    /// batch.
    fn count(&self, plots: &[Plot]) {
        let mut per_radar = vec![(0u64, f64::NEG_INFINITY); self.config.network.radars.len()];
        for p in plots {
            if let Some((n, newest)) = per_radar.get_mut(p.radar.index()) {
                *n += 1;
                *newest = newest.max(p.time_s);
            }
        }
        for (r, (n, newest)) in self.config.network.radars.iter().zip(per_radar) {
            if n == 0 {
                continue;
            }
            let label = RadarLabel {
                radar: r.id.clone(),
            };
            self.telemetry
                .plots_accepted
                .get_or_create(&label)
                .inc_by(n);
            let last = self.telemetry.last_plot_time.get_or_create(&label);
            if newest > last.get() {
                last.set(newest);
            }
        }
    }
}
