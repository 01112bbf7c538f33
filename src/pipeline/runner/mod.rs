//! The registration runner: the one owner of the estimates in force. While this instance
//! leads, it runs the LSRM on a snapshot of the buffer, periodically (when plots or
//! references arrived since the last periodic run) or on request, one run at a time;
//! stores each run in one transaction under the leader's term; and publishes the
//! estimates (watch channel) and the corrections in force, which only an accepted
//! estimate changes. While it follows, it reads the runs the leader stores and publishes
//! them the same way; a run asked of it is refused, naming the leader. A run in progress
//! at shutdown or when leadership is lost is abandoned: its transaction never commits.

mod compute;

use std::sync::Arc;
use std::time::{Duration, SystemTime};

use tokio::sync::{broadcast, mpsc, oneshot, watch};
use tokio_util::sync::CancellationToken;

use compute::{Start, compute};

use super::consumer::Reader;
use super::{PipelineError, StreamEvent};
use crate::cluster::{Cluster, Role};
use crate::config::Config;
use crate::domain::{BiasVector, Corrections, RadarIdx};
use crate::infra::telemetry::ParameterLabels;
use crate::infra::telemetry::{OutcomeLabel, Telemetry};
use crate::infra::telemetry::{RadarLabel, ReasonLabel};
use crate::ingest::Live;
use crate::registration::changes::BiasChange;
use crate::registration::changes::{ChangeDetector, Comparison, Observed};
use crate::registration::integrity::{
    Exclusion, ProtectionState, RadarExclusion, ReferenceIntegrity,
};
use crate::registration::{Status, initial_priors, prior_of};
use crate::storage::{
    RunInput, RunRecord, StorageError, Store, StoredEstimate, StoredRun, Term, Trigger,
};
use crate::tracks::QUALITY_SPAN_S;

/// How often a failed write is retried (a one-row probe, then a run).
const STORE_RETRY: Duration = Duration::from_secs(2);
/// How often a storage failure that goes on is logged again.
const STORE_RETRY_LOG: Duration = Duration::from_secs(30);

/// Per radar (config order), the estimate in force and the latest attempt.
#[derive(Debug, Clone, Default)]
pub(crate) struct Estimates {
    pub(crate) in_force: Vec<Option<StoredEstimate>>,
    pub(crate) latest: Vec<Option<StoredEstimate>>,
    /// The newest run these come from.
    pub(crate) last_run: Option<i64>,
    /// Per radar: why its earlier estimates are not applied (a reload moved its site,
    /// sigmas or SAC/SIC), until a run under the new configuration.
    pub(crate) stale: Vec<Option<String>>,
}

impl Estimates {
    pub(crate) fn in_force(&self, radar: RadarIdx) -> Option<&StoredEstimate> {
        self.in_force.get(radar.index()).and_then(Option::as_ref)
    }

    pub(crate) fn latest(&self, radar: RadarIdx) -> Option<&StoredEstimate> {
        self.latest.get(radar.index()).and_then(Option::as_ref)
    }

    /// Why the radar's earlier estimates are not applied, while they are stale.
    pub(crate) fn stale(&self, radar: RadarIdx) -> Option<&str> {
        self.stale.get(radar.index()).and_then(Option::as_deref)
    }

    /// Takes the estimates of the radars whose geometry `now` changed against `before`
    /// out of force (kept as the latest attempt): true when any was.
    fn mark_stale(&mut self, before: &Config, now: &Config, at: &str) -> bool {
        let mut any = false;
        self.stale.resize(now.network.radars.len(), None);
        for (i, (b, n)) in before
            .network
            .radars
            .iter()
            .zip(&now.network.radars)
            .enumerate()
        {
            if n.same_geometry(b) {
                continue;
            }
            let taken = self.in_force.get_mut(i).and_then(Option::take);
            if let Some(e) = taken
                && self.latest.get(i).is_none_or(Option::is_none)
            {
                self.latest.resize(now.network.radars.len(), None);
                self.latest[i] = Some(e);
            }
            self.stale[i] = Some(format!(
                "the radar's site, sigmas or SAC/SIC changed by a reload at {at}: its earlier estimates are not applied until a run under the new configuration"
            ));
            any = true;
        }
        any
    }

    fn corrections(&self, network: &crate::network::Network) -> Corrections {
        let biases: Vec<Option<BiasVector>> = self
            .in_force
            .iter()
            .map(|e| e.as_ref().map(|e| e.estimate.bias))
            .collect();
        network.corrections(&biases)
    }
}

/// A finished run: its record and every radar's result.
#[derive(Debug, Clone)]
pub(crate) struct RunOutcome {
    pub(crate) run: RunRecord,
    pub(crate) results: Vec<StoredEstimate>,
}

struct Request {
    trigger: Trigger,
    /// Who asked (an operator's name), for the log.
    by: Option<String>,
    reply: oneshot::Sender<Result<RunOutcome, PipelineError>>,
}

/// The handle on the runner: ask for a run, read the estimates.
#[derive(Clone)]
pub(crate) struct Runs {
    requests: mpsc::Sender<Request>,
    estimates: watch::Receiver<Arc<Estimates>>,
}

impl Runs {
    /// Runs a registration now (after any run in progress) and waits for it.
    pub(crate) async fn run(
        &self,
        trigger: Trigger,
        by: Option<String>,
    ) -> Result<RunOutcome, PipelineError> {
        let (reply, answer) = oneshot::channel();
        self.requests
            .send(Request { trigger, by, reply })
            .await
            .map_err(|_| PipelineError::Stopped)?;
        answer.await.map_err(|_| PipelineError::Stopped)?
    }

    /// The estimates as of the last run.
    pub(crate) fn estimates(&self) -> Arc<Estimates> {
        self.estimates.borrow().clone()
    }

    /// The estimates, to be told when a run changes them.
    pub(crate) fn watch(&self) -> watch::Receiver<Arc<Estimates>> {
        self.estimates.clone()
    }
}

/// The runner's state, owned by its task.
/// Holds `gridlock_registration_in_progress` at 1 for as long as it lives: a run
/// finished, failed or abandoned sets it back to 0.
struct InProgress(prometheus_client::metrics::gauge::Gauge);

impl InProgress {
    fn start(gauge: &prometheus_client::metrics::gauge::Gauge) -> InProgress {
        gauge.set(1);
        InProgress(gauge.clone())
    }
}

impl Drop for InProgress {
    fn drop(&mut self) {
        self.0.set(0);
    }
}

struct Runner {
    store: Store,
    reader: Reader,
    live: watch::Receiver<Arc<Live>>,
    estimates: watch::Sender<Arc<Estimates>>,
    corrections: watch::Sender<Arc<Corrections>>,
    events: broadcast::Sender<StreamEvent>,
    telemetry: Arc<Telemetry>,
    /// Each radar's bias-change baseline.
    detector: ChangeDetector,
    cluster: Cluster,
    /// When a storage failure was last logged.
    store_logged: Option<tokio::time::Instant>,
}

/// The estimates in force and the bias-change baselines as the database has them.
async fn restore(
    store: &Store,
    config: &Config,
) -> Result<(Estimates, ChangeDetector), StorageError> {
    let reader = store.reader();
    let mut restored = Estimates {
        last_run: reader.latest_run_id().await?,
        ..Estimates::default()
    };
    for r in &config.network.radars {
        restored.in_force.push(reader.latest_accepted(&r.id).await?);
        restored
            .latest
            .push(reader.history(&r.id, 1).await?.into_iter().next());
    }
    let mut detector = ChangeDetector::new(
        config.network.registration.bias_change_sigmas,
        config.network.registration.window_s,
    );
    for (i, e) in restored.in_force.iter().enumerate() {
        if let Some(e) = e {
            detector.restore(i, e.run_id, Observed::of(&e.estimate, None));
        }
    }
    Ok((restored, detector))
}

/// Restores the estimates in force from the database (so corrections survive a
/// restart) and starts the runner. Returns its handle, the corrections it publishes and
/// its task.
#[allow(clippy::too_many_arguments)]
pub(crate) async fn spawn(
    store: Store,
    cluster: Cluster,
    reader: Reader,
    live: watch::Receiver<Arc<Live>>,
    corrections: watch::Sender<Arc<Corrections>>,
    events: broadcast::Sender<StreamEvent>,
    telemetry: Arc<Telemetry>,
    shutdown: CancellationToken,
) -> Result<(Runs, tokio::task::JoinHandle<()>), PipelineError> {
    let config = live.borrow().config.clone();
    let (restored, detector) = restore(&store, &config).await?;
    corrections.send_replace(Arc::new(restored.corrections(&config.network)));
    telemetry
        .cluster_last_run
        .set(restored.last_run.unwrap_or(0));
    let (estimates, estimates_rx) = watch::channel(Arc::new(restored));
    let (requests_tx, requests) = mpsc::channel(16);
    let runner = Runner {
        store,
        reader,
        live,
        estimates,
        corrections,
        events,
        telemetry,
        detector,
        cluster,
        store_logged: None,
    };
    let task = tokio::spawn(runner.run_loop(requests, shutdown));
    Ok((
        Runs {
            requests: requests_tx,
            estimates: estimates_rx,
        },
        task,
    ))
}

impl Runner {
    async fn run_loop(
        mut self,
        mut requests: mpsc::Receiver<Request>,
        shutdown: CancellationToken,
    ) {
        let period =
            Duration::from_secs_f64(self.live.borrow().config.network.registration.interval_s);
        let mut ticker = tokio::time::interval_at(tokio::time::Instant::now() + period, period);
        ticker.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Delay);
        let mut live = self.live.clone();
        let mut seen_config = live.borrow_and_update().config.clone();
        let mut membership = self.cluster.membership.clone();
        let mut stored = self.cluster.stored.clone();
        let (mut membership_open, mut stored_open) = (true, true);
        let mut seen = 0;
        let mut retry = tokio::time::interval(STORE_RETRY);
        retry.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Delay);
        loop {
            let (trigger, by, reply) = tokio::select! {
                _ = shutdown.cancelled() => break,
                // After a failed write: a probe every few seconds, and a run as soon as
                // the database takes writes again (the estimates in force are from the
                // last stored run meanwhile).
                _ = retry.tick(), if self.store.write_failure().is_some() => {
                    if !self.probe_store().await {
                        continue;
                    }
                    (Trigger::Periodic, None, None)
                }
                r = requests.recv() => match r {
                    Some(r) => (r.trigger, r.by, Some(r.reply)),
                    None => break,
                },
                _ = ticker.tick() => {
                    // Nothing new since the last periodic run: the result would be the same.
                    let received = self.inputs_received();
                    if received == seen {
                        continue;
                    }
                    seen = received;
                    (Trigger::Periodic, None, None)
                }
                // A reload that moves a radar: its estimates stop applying, and a run
                // under the new configuration is made at once.
                changed = live.changed() => {
                    if changed.is_err() {
                        break;
                    }
                    let now = live.borrow_and_update().config.clone();
                    if !self.reload_moved_a_radar(&seen_config, &now) {
                        seen_config = now;
                        continue;
                    }
                    seen_config = now;
                    (Trigger::Periodic, None, None)
                }
                // Closed for good on SQLite: one instance, always leading.
                changed = membership.changed(), if membership_open => {
                    if changed.is_err() {
                        membership_open = false;
                        continue;
                    }
                    // A new leader starts from what the database holds (runs stored by
                    // the leader before it, and their baselines).
                    if membership.borrow_and_update().role == Role::Leader {
                        self.reload_from_database().await;
                    }
                    continue;
                }
                changed = stored.changed(), if stored_open => {
                    if changed.is_err() {
                        stored_open = false;
                        continue;
                    }
                    stored.borrow_and_update();
                    if self.cluster.membership().role == Role::Follower {
                        self.reload_from_database().await;
                    }
                    continue;
                }
            };
            let run = self.run_if_leading(trigger, by, &mut membership, &shutdown);
            let Some(outcome) = run.await else {
                break;
            };
            if let Some(reply) = reply {
                // A caller that gave up waiting is no error.
                let _ = reply.send(outcome);
            }
        }
    }

    /// After a failed write: whether a one-row probe finds the database taking writes
    /// again (then a run is made at once; the estimates in force are from the last
    /// stored run meanwhile).
    async fn probe_store(&mut self) -> bool {
        match self.store.probe_write().await {
            Ok(()) => {
                tracing::info!("the database takes writes again: running a registration");
                self.store_logged = None;
                true
            }
            Err(e) => {
                self.not_stored(&e);
                false
            }
        }
    }

    /// A reload from `before` to `now`: the estimates of a radar it moved stop applying
    /// (published at once); true when any was, for a run under the new configuration.
    fn reload_moved_a_radar(&self, before: &Config, now: &Config) -> bool {
        let mut next = (**self.estimates.borrow()).clone();
        let at = crate::storage::rfc3339(SystemTime::now());
        if !next.mark_stale(before, now, &at) {
            return false;
        }
        tracing::warn!(
            "a reload moved a radar's site, sigmas or SAC/SIC: its estimates are not applied; running a registration"
        );
        self.publish(next);
        true
    }

    /// A run, if this instance leads: `None` at shutdown; `Some(Err)` when it does not
    /// lead (the leader named) or lost the lead during the run (abandoned, its
    /// transaction rolled back).
    async fn run_if_leading(
        &mut self,
        trigger: Trigger,
        by: Option<String>,
        membership: &mut watch::Receiver<Arc<crate::cluster::Membership>>,
        shutdown: &CancellationToken,
    ) -> Option<Result<RunOutcome, PipelineError>> {
        let m = self.cluster.membership();
        let Some(term) = m.term.clone() else {
            return Some(Err(PipelineError::NotLeader {
                instance: m.instance.clone(),
                leader: m.leader.clone(),
            }));
        };
        let _in_progress = InProgress::start(&self.telemetry.registration_in_progress);
        let outcome = tokio::select! {
            _ = shutdown.cancelled() => return None,
            // A follower's estimates come from the new leader.
            Ok(_) = membership.wait_for(|m| m.term.as_ref() != Some(&term)) => {
                tracing::warn!(epoch = term.epoch, "leadership lost during a run: abandoned");
                Err(PipelineError::NotLeader {
                    instance: m.instance.clone(),
                    leader: None,
                })
            }
            r = self.run_once(&term, trigger, by.as_deref()) => r,
        };
        if let Err(e) = &outcome {
            self.telemetry
                .registration_runs
                .get_or_create(&OutcomeLabel { outcome: "failed" })
                .inc();
            tracing::error!(error = %e, "registration run failed");
        }
        Some(outcome)
    }

    /// Says that a write failed: a metric always, the log at most every
    /// [`STORE_RETRY_LOG`].
    fn not_stored(&mut self, e: &StorageError) {
        self.telemetry.storage_write_failures.inc();
        let now = tokio::time::Instant::now();
        if self
            .store_logged
            .is_none_or(|t| now.duration_since(t) >= STORE_RETRY_LOG)
        {
            self.store_logged = Some(now);
            let failures = self.telemetry.storage_write_failures.get();
            tracing::error!(error = %e, failures,
                "the database takes no writes: nothing stored, corrections of the last stored run stay in force");
        }
    }

    /// Publishes the estimates the database holds, when newer than those in force (a run
    /// stored by the leader); on a database error keeps those in force.
    async fn reload_from_database(&mut self) {
        let config = self.live.borrow().config.clone();
        let (restored, detector) = match restore(&self.store, &config).await {
            Ok(r) => r,
            Err(e) => {
                tracing::warn!(error = %e, "could not read the stored runs: estimates in force kept");
                return;
            }
        };
        self.detector = detector;
        let current = self.estimates.borrow().last_run;
        if restored.last_run <= current {
            return;
        }
        let reader = self.store.reader();
        let newest = match restored.last_run {
            Some(id) => reader.run(id).await.ok().flatten(),
            None => None,
        };
        self.publish(restored);
        if let Some(run) = newest {
            tracing::info!(
                run_id = run.record.run_id,
                "run stored by the leader: estimates in force updated"
            );
            let _ = self.events.send(StreamEvent::Run(run.record));
            for c in run.changes {
                let _ = self.events.send(StreamEvent::BiasChange(c));
            }
        }
    }

    fn publish(&self, next: Estimates) {
        self.telemetry
            .cluster_last_run
            .set(next.last_run.unwrap_or(0));
        self.corrections.send_replace(Arc::new(
            next.corrections(&self.live.borrow().config.network),
        ));
        self.estimates.send_replace(Arc::new(next));
    }

    /// Plots and reference positions accepted so far.
    fn inputs_received(&self) -> u64 {
        let config = self.live.borrow().config.clone();
        let plots: u64 = config
            .network
            .radars
            .iter()
            .map(|r| self.telemetry.plots_of(&r.id))
            .sum();
        plots + self.telemetry.references_accepted.get()
    }

    async fn run_once(
        &mut self,
        term: &Term,
        trigger: Trigger,
        by: Option<&str>,
    ) -> Result<RunOutcome, PipelineError> {
        let started = SystemTime::now();
        let snapshot = self.reader.snapshot().await?;
        let config = self.live.borrow().config.clone();
        let recent = self.reader.recent(QUALITY_SPAN_S).await?;
        let start = self.starting_point(&config);
        let config_then = config.clone();
        let computed =
            tokio::task::spawn_blocking(move || compute(&config, &snapshot, &recent, start))
                .await
                .map_err(|e| PipelineError::Task(e.to_string()))?;
        // Bias changes against a copy of the baselines, kept only if the run is stored.
        let mut detector = self.detector.clone();
        detector.retune(
            config_then.network.registration.bias_change_sigmas,
            config_then.network.registration.window_s,
        );
        let (solution, data_time) = (&computed.solution, computed.data_time);
        let compared: Vec<(&str, Comparison)> = solution
            .estimates
            .iter()
            .enumerate()
            .filter(|(_, e)| e.status == Status::Accepted)
            .map(|(i, e)| {
                (
                    e.radar.as_str(),
                    detector.observe(i, Observed::of(e, data_time)),
                )
            })
            .collect();
        let detected: Vec<Comparison> = compared.iter().map(|(_, c)| c.clone()).collect();
        let stored = self
            .store
            .insert_run(
                term,
                RunInput {
                    started,
                    finished: SystemTime::now(),
                    trigger,
                    plots: computed.plots,
                    reference_points: computed.reference_points,
                    data_time,
                    split: computed.split,
                    solution,
                    changes: &detected,
                },
            )
            .await;
        let StoredRun {
            record,
            estimates: stored,
            changes,
        } = match stored {
            Ok(s) => s,
            Err(StorageError::Fenced { .. }) => {
                return Err(PipelineError::NotLeader {
                    instance: term.instance.clone(),
                    leader: None,
                });
            }
            Err(e) => {
                self.not_stored(&e);
                return Err(PipelineError::NotStored(e.to_string()));
            }
        };
        detector.stored_as(record.run_id);
        self.detector = detector;
        self.report_changes(&compared, &changes);
        self.put_in_force(&config_then, &record, &stored);
        let _ = self.events.send(StreamEvent::Run(record.clone()));
        self.report_run(&record, &stored, trigger, by);
        Ok(RunOutcome {
            run: record,
            results: stored,
        })
    }

    /// What a run starts from: the corrections in force (association's priors) and the
    /// master's last GPS/ADS-B calibration, held should this run lack references.
    fn starting_point(&self, config: &Config) -> Start {
        let estimates = self.estimates.borrow();
        let held = estimates
            .in_force
            .get(config.network.master)
            .and_then(Option::as_ref)
            .and_then(StoredEstimate::held_calibration);
        let mut priors = initial_priors(&config.network);
        for (r, e) in estimates.in_force.iter().enumerate() {
            if let (Some(e), Some(p)) = (e, priors.get_mut(r)) {
                *p = prior_of(e.estimate.bias, &e.estimate.sigma);
            }
        }
        Start {
            held,
            priors,
            in_force: estimates.corrections(&config.network),
        }
    }

    /// The detected changes and each accepted estimate's distance from its baseline, in
    /// the metrics, the log and the event stream.
    fn report_changes(&self, compared: &[(&str, Comparison)], changes: &[BiasChange]) {
        for (radar, c) in compared {
            for &(p, z) in &c.sigmas {
                self.telemetry
                    .bias_change_sigmas
                    .get_or_create(&ParameterLabels {
                        radar: radar.to_string(),
                        parameter: p.name(),
                    })
                    .set(z);
            }
        }
        for c in changes {
            self.telemetry
                .bias_changes
                .get_or_create(&ParameterLabels {
                    radar: c.radar.clone(),
                    parameter: c.param,
                })
                .inc();
            tracing::warn!(
                radar = %c.radar,
                parameter = c.param,
                from = c.from,
                to = c.to,
                sigmas = c.sigmas,
                run_id = c.run_id,
                from_run = c.from_run,
                "bias change"
            );
            let _ = self.events.send(StreamEvent::BiasChange(c.clone()));
        }
    }

    /// Publishes a stored run's estimates: each accepted one goes in force (a correction
    /// changes only then), unless a reload moved its radar during the run (`config_then`
    /// is the configuration the run was made under).
    fn put_in_force(&self, config_then: &Config, record: &RunRecord, stored: &[StoredEstimate]) {
        let mut next = (**self.estimates.borrow()).clone();
        next.in_force.resize(stored.len(), None);
        next.stale.resize(stored.len(), None);
        next.latest = stored.iter().cloned().map(Some).collect();
        next.last_run = Some(record.run_id);
        let current = self.live.borrow().config.clone();
        for (i, st) in stored.iter().enumerate() {
            let made_under_current = match (
                config_then.network.radars.get(i),
                current.network.radars.get(i),
            ) {
                (Some(then), Some(now)) => now.same_geometry(then),
                _ => false,
            };
            if !made_under_current {
                continue;
            }
            next.stale[i] = None;
            if st.estimate.status == Status::Accepted {
                next.in_force[i] = Some(st.clone());
            }
        }
        self.publish(next);
    }

    /// A completed run in the metrics and the log.
    fn report_run(
        &self,
        record: &RunRecord,
        stored: &[StoredEstimate],
        trigger: Trigger,
        by: Option<&str>,
    ) {
        self.telemetry
            .registration_runs
            .get_or_create(&OutcomeLabel {
                outcome: "completed",
            })
            .inc();
        self.telemetry
            .last_run_duration_s
            .set(record.duration_ms / 1000.0);
        self.telemetry.last_run_accepted_radars.set(record.accepted);
        if let Some(screen) = &record.references {
            self.report_screening(screen);
        }
        self.report_radar_tests(stored);
        tracing::info!(
            run_id = record.run_id,
            trigger = ?trigger,
            by = by.unwrap_or("-"),
            accepted = record.accepted,
            radars = stored.len(),
            plots = record.plots,
            duration_ms = record.duration_ms,
            "registration run"
        );
    }

    /// What the run's tests of the radars found, in the metrics and the log.
    fn report_radar_tests(&self, stored: &[StoredEstimate]) {
        let t = &self.telemetry;
        for reason in RadarExclusion::ALL {
            let n = stored
                .iter()
                .filter(|e| e.estimate.integrity.as_ref().and_then(|i| i.excluded) == Some(reason))
                .count();
            t.last_run_radars_excluded
                .get_or_create(&ReasonLabel {
                    reason: reason.as_str(),
                })
                .set(n as i64);
        }
        let protection = |e: &StoredEstimate| e.estimate.integrity.as_ref()?.protection.clone();
        let alarms = stored
            .iter()
            .filter_map(protection)
            .filter(|p| p.state == ProtectionState::Alarm)
            .count();
        t.last_run_protection_alarms.set(alarms as i64);
        for e in stored.iter().map(|s| &s.estimate) {
            let Some(figures) = &e.integrity else {
                continue;
            };
            if let Some(p) = &figures.protection {
                t.radar_protection_level
                    .get_or_create(&RadarLabel {
                        radar: e.radar.clone(),
                    })
                    .set(p.level_m.unwrap_or(f64::NAN));
            }
            if let Some(rate) = figures.clock_drift_s_per_h {
                t.radar_clock_drift
                    .get_or_create(&RadarLabel {
                        radar: e.radar.clone(),
                    })
                    .set(rate);
            }
            if let Some(note) = figures.note(&e.radar) {
                tracing::warn!(radar = %e.radar, "{note}");
            }
        }
    }

    /// What the run's reference screening found, in the metrics and the log.
    fn report_screening(&self, screen: &ReferenceIntegrity) {
        let t = &self.telemetry;
        for reason in Exclusion::ALL {
            let n = screen
                .excluded
                .iter()
                .filter(|e| e.reason == reason)
                .count();
            t.last_run_references_excluded
                .get_or_create(&ReasonLabel {
                    reason: reason.as_str(),
                })
                .set(n as i64);
        }
        t.last_run_reference_latency_s
            .set(screen.latency_s.unwrap_or(f64::NAN));
        t.last_run_references_withdrawn
            .set(i64::from(screen.withdrawn));
        for e in &screen.excluded {
            tracing::warn!(
                target = %e.target,
                reason = e.reason.as_str(),
                statistic = e.statistic,
                threshold = e.threshold,
                "reference aircraft excluded: its positions do not fit the radars"
            );
        }
        if screen.latency_removed_s != 0.0 {
            tracing::warn!(
                latency_s = screen.latency_removed_s,
                "reference feed late: its time stamps were corrected by the estimated latency"
            );
        }
        if screen.withdrawn {
            tracing::warn!(
                "every reference withdrawn from the run: most aircraft failed their test"
            );
        }
    }
}
