//! The service's counters and gauges, one registry per running service (several services
//! in one process, as in the tests, never share counts), exposed as OpenMetrics text by
//! `prometheus-client`. Counters are atomics: every task increments its own without a
//! lock; gauges that describe state owned elsewhere (buffer, tracks, estimates) are set
//! by `/metrics` from a fresh snapshot just before encoding.

use std::sync::atomic::AtomicU64;

use prometheus_client::encoding::EncodeLabelSet;
use prometheus_client::metrics::counter::Counter;
use prometheus_client::metrics::family::Family;
use prometheus_client::metrics::gauge::Gauge;
use prometheus_client::metrics::histogram::{Histogram, exponential_buckets};
use prometheus_client::registry::Registry;

/// A gauge holding an `f64`.
pub(crate) type FloatGauge = Gauge<f64, AtomicU64>;

#[derive(Debug, Clone, Hash, PartialEq, Eq, EncodeLabelSet)]
pub(crate) struct RadarLabel {
    pub(crate) radar: String,
}

/// A refusal: the radar it was for (`unknown` when unreadable) and why.
#[derive(Debug, Clone, Hash, PartialEq, Eq, PartialOrd, Ord, EncodeLabelSet)]
pub struct RefusalLabels {
    pub radar: String,
    pub reason: String,
}

#[derive(Debug, Clone, Hash, PartialEq, Eq, EncodeLabelSet)]
pub(crate) struct CauseLabel {
    pub(crate) cause: &'static str,
}

#[derive(Debug, Clone, Hash, PartialEq, Eq, EncodeLabelSet)]
pub(crate) struct OutcomeLabel {
    pub(crate) outcome: &'static str,
}

#[derive(Debug, Clone, Hash, PartialEq, Eq, EncodeLabelSet)]
pub(crate) struct ReasonLabel {
    pub(crate) reason: &'static str,
}

#[derive(Debug, Clone, Hash, PartialEq, Eq, EncodeLabelSet)]
pub(crate) struct ParameterLabels {
    pub(crate) radar: String,
    pub(crate) parameter: &'static str,
}

#[derive(Debug, Clone, Hash, PartialEq, Eq, EncodeLabelSet)]
pub(crate) struct SplitLabels {
    pub(crate) kind: &'static str,
    pub(crate) statistic: &'static str,
}

#[derive(Debug, Clone, Hash, PartialEq, Eq, EncodeLabelSet)]
pub(crate) struct AsterixLabel {
    pub(crate) what: &'static str,
}

/// Every metric of one service.
#[derive(Debug)]
pub struct Telemetry {
    registry: Registry,
    pub(crate) plots_accepted: Family<RadarLabel, Counter>,
    /// GPS/ADS-B reference positions accepted.
    pub(crate) references_accepted: Counter,
    /// Newest plot time per radar, UNIX seconds.
    pub(crate) last_plot_time: Family<RadarLabel, FloatGauge>,
    pub rejected: Family<RefusalLabels, Counter>,
    pub(crate) ingest_queue_depth: Gauge,
    pub(crate) tcp_connections: Gauge,
    pub(crate) buffer_plots: Gauge,
    pub(crate) buffer_evicted: Family<CauseLabel, Counter>,
    pub(crate) tracks: Gauge,
    /// Plots that would have started a track past a track cap, per radar.
    pub(crate) tracks_refused: Family<RadarLabel, Counter>,
    pub(crate) plot_to_track_latency_s: Histogram,
    pub(crate) registration_runs: Family<OutcomeLabel, Counter>,
    /// 1 while a registration run is in flight on this instance, else 0.
    pub(crate) registration_in_progress: Gauge,
    pub(crate) last_run_duration_s: FloatGauge,
    pub(crate) last_run_accepted_radars: Gauge,
    /// Reference aircraft the last run excluded, per reason (`offset`, `time`).
    pub(crate) last_run_references_excluded: Family<ReasonLabel, Gauge>,
    /// The reference feed's latency the last run estimated (NaN where none could be).
    pub(crate) last_run_reference_latency_s: FloatGauge,
    /// 1 when the last run withdrew every reference (most aircraft failed their test).
    pub(crate) last_run_references_withdrawn: Gauge,
    /// Radars the last run took out, per failed test (`clock_drift`, `gated`).
    pub(crate) last_run_radars_excluded: Family<ReasonLabel, Gauge>,
    /// Each tested radar's clock drift against GPS time in the last run, s/h.
    pub(crate) radar_clock_drift: Family<RadarLabel, FloatGauge>,
    /// Each accepted estimate's protection level in the last run that tested it, m
    /// (NaN in alarm or unmonitored).
    pub(crate) radar_protection_level: Family<RadarLabel, FloatGauge>,
    /// Estimates whose separation test raised the alarm in the last run.
    pub(crate) last_run_protection_alarms: Gauge,
    /// 1 while this instance leads (runs registrations and stores them), else 0.
    pub(crate) cluster_leader: Gauge,
    /// The leader's epoch as this instance knows it.
    pub(crate) cluster_epoch: Gauge,
    /// The newest run whose estimates this instance serves.
    pub(crate) cluster_last_run: Gauge,
    /// Writes (runs, epochs, probes) that did not reach the database.
    pub(crate) storage_write_failures: Counter,
    /// 1 while the last write failed (nothing is stored; readiness is 503); set by
    /// `/metrics` from the store's own record.
    pub(crate) storage_write_failing: Gauge,
    pub(crate) bias: Family<ParameterLabels, FloatGauge>,
    pub(crate) bias_sigma: Family<ParameterLabels, FloatGauge>,
    /// 1 when the estimate in force is absolute, 0 when relative to an uncalibrated master.
    pub(crate) bias_absolute: Family<RadarLabel, Gauge>,
    /// Seconds since the estimate in force was made (a held master calibration ages).
    pub(crate) bias_age_s: Family<RadarLabel, FloatGauge>,
    pub(crate) split_distance_m: Family<SplitLabels, FloatGauge>,
    /// ASTERIX ingest and output, by what was counted.
    pub(crate) asterix: Family<AsterixLabel, Counter>,
    /// The network's data time (UNIX seconds), which no single station moves.
    pub(crate) data_time_s: FloatGauge,
    /// Per radar: its newest plot time minus the network's data time.
    pub(crate) clock_offset_s: Family<RadarLabel, FloatGauge>,
    /// Per radar: plots more than a minute older than the radar's newest.
    pub(crate) time_jumps: Family<RadarLabel, Counter>,
    /// Per radar: plots that arrived already outside the window, dropped at once.
    pub(crate) plots_stale: Family<RadarLabel, Counter>,
    /// Plots that were copies of plots already taken (a feed arriving twice), used once.
    pub(crate) plots_duplicate: Family<RadarLabel, Counter>,
    /// Reference positions that were copies of ones already taken.
    pub(crate) references_duplicate: Counter,
    /// Bias changes detected, by radar and parameter.
    pub(crate) bias_changes: Family<ParameterLabels, Counter>,
    /// The latest run's distance from the baseline, in combined sigmas.
    pub(crate) bias_change_sigmas: Family<ParameterLabels, FloatGauge>,
    /// Rate limit for per-radar warnings in the log.
    pub(crate) warnings: LogLimiter,
    /// The refusals again, readable: by radar, then reason (for `/api/v1/stats`).
    refusals: std::sync::Mutex<std::collections::BTreeMap<(String, String), Refused>>,
}

impl Default for Telemetry {
    fn default() -> Self {
        Telemetry::new()
    }
}

impl Telemetry {
    pub fn new() -> Telemetry {
        let mut registry = Registry::with_prefix("gridlock");
        let t = Telemetry {
            plots_accepted: Family::default(),
            last_plot_time: Family::default(),
            references_accepted: Counter::default(),
            rejected: Family::default(),
            ingest_queue_depth: Gauge::default(),
            tcp_connections: Gauge::default(),
            buffer_plots: Gauge::default(),
            buffer_evicted: Family::default(),
            tracks: Gauge::default(),
            tracks_refused: Family::default(),
            // 100 µs .. ~6.5 s.
            plot_to_track_latency_s: Histogram::new(exponential_buckets(1e-4, 2.0, 17)),
            registration_runs: Family::default(),
            registration_in_progress: Gauge::default(),
            last_run_duration_s: FloatGauge::default(),
            last_run_accepted_radars: Gauge::default(),
            last_run_references_excluded: Family::default(),
            last_run_reference_latency_s: FloatGauge::default(),
            last_run_references_withdrawn: Gauge::default(),
            last_run_radars_excluded: Family::default(),
            radar_clock_drift: Family::default(),
            radar_protection_level: Family::default(),
            last_run_protection_alarms: Gauge::default(),
            cluster_leader: Gauge::default(),
            cluster_epoch: Gauge::default(),
            cluster_last_run: Gauge::default(),
            storage_write_failures: Counter::default(),
            storage_write_failing: Gauge::default(),
            bias: Family::default(),
            bias_sigma: Family::default(),
            bias_absolute: Family::default(),
            bias_age_s: Family::default(),
            split_distance_m: Family::default(),
            asterix: Family::default(),
            data_time_s: FloatGauge::default(),
            clock_offset_s: Family::default(),
            time_jumps: Family::default(),
            plots_stale: Family::default(),
            plots_duplicate: Family::default(),
            references_duplicate: Counter::default(),
            bias_changes: Family::default(),
            bias_change_sigmas: Family::default(),
            warnings: LogLimiter::new(std::time::Duration::from_secs(10)),
            refusals: std::sync::Mutex::default(),
            registry: Registry::default(),
        };
        let r = &mut registry;
        t.register_ingest(r);
        t.register_runs(r);
        t.register_cluster(r);
        t.register_time(r);
        t.register_estimates(r);
        Telemetry { registry, ..t }
    }

    /// Ingest, buffer and tracks.
    fn register_ingest(&self, r: &mut Registry) {
        r.register(
            "plots_accepted",
            "Plots accepted, per radar",
            self.plots_accepted.clone(),
        );
        r.register(
            "references_accepted",
            "GPS/ADS-B reference positions accepted",
            self.references_accepted.clone(),
        );
        r.register(
            "last_plot_time_seconds",
            "Time stamp of the newest plot accepted, per radar (UNIX seconds)",
            self.last_plot_time.clone(),
        );
        r.register(
            "ingest_rejected",
            "Refused plots, lines or batches, per radar (unknown when unreadable) and reason",
            self.rejected.clone(),
        );
        r.register(
            "ingest_queue_depth",
            "Batches waiting for the consumer",
            self.ingest_queue_depth.clone(),
        );
        r.register(
            "tcp_connections",
            "Connected TCP stations",
            self.tcp_connections.clone(),
        );
        r.register(
            "buffer_plots",
            "Plots in the time-alignment buffer",
            self.buffer_plots.clone(),
        );
        r.register(
            "buffer_evicted",
            "Plots evicted from the buffer, per cause",
            self.buffer_evicted.clone(),
        );
        r.register("tracks", "Live tracks", self.tracks.clone());
        r.register(
            "tracks_refused",
            "Plots that would have started a track past server.max_tracks or max_tracks_per_radar, per radar",
            self.tracks_refused.clone(),
        );
        r.register(
            "plot_to_track_latency_seconds",
            "Accepted-to-track-updated latency of plot batches",
            self.plot_to_track_latency_s.clone(),
        );
    }

    /// Registration runs and what their tests found.
    fn register_runs(&self, r: &mut Registry) {
        r.register(
            "registration_runs",
            "Registration runs, per outcome",
            self.registration_runs.clone(),
        );
        r.register(
            "registration_in_progress",
            "1 while a registration run is in flight",
            self.registration_in_progress.clone(),
        );
        r.register(
            "registration_last_duration_seconds",
            "Duration of the last run",
            self.last_run_duration_s.clone(),
        );
        r.register(
            "registration_last_accepted_radars",
            "Radars accepted by the last run",
            self.last_run_accepted_radars.clone(),
        );
        r.register(
            "registration_last_references_excluded",
            "GPS/ADS-B aircraft whose references the last run excluded, per reason",
            self.last_run_references_excluded.clone(),
        );
        r.register(
            "registration_last_reference_latency_seconds",
            "The reference feed's latency the last run estimated (positive: stamped late)",
            self.last_run_reference_latency_s.clone(),
        );
        r.register(
            "registration_last_references_withdrawn",
            "1 when the last run withdrew every reference because most failed their test",
            self.last_run_references_withdrawn.clone(),
        );
        r.register(
            "registration_last_radars_excluded",
            "Radars the last run took out as no one's reference, per failed test",
            self.last_run_radars_excluded.clone(),
        );
        r.register(
            "radar_clock_drift_seconds_per_hour",
            "A radar's clock drift against GPS time in the last run that tested it (positive: it gains)",
            self.radar_clock_drift.clone(),
        );
        r.register(
            "radar_protection_level_meters",
            "Bound on a radar's corrected plots' horizontal error at its farthest range, from its last accepted estimate (NaN: alarm or unmonitored)",
            self.radar_protection_level.clone(),
        );
        r.register(
            "registration_last_protection_alarms",
            "Estimates of the last run whose solution separation test failed (not accepted)",
            self.last_run_protection_alarms.clone(),
        );
    }

    /// The cluster and the database.
    fn register_cluster(&self, r: &mut Registry) {
        r.register(
            "cluster_leader",
            "1 while this instance leads the cluster (runs and stores registrations)",
            self.cluster_leader.clone(),
        );
        r.register(
            "cluster_epoch",
            "The leader's epoch as this instance knows it",
            self.cluster_epoch.clone(),
        );
        r.register(
            "cluster_last_run",
            "The newest registration run whose estimates this instance serves",
            self.cluster_last_run.clone(),
        );
        r.register(
            "storage_write_failures",
            "Writes (runs, epochs, probes) that did not reach the database",
            self.storage_write_failures.clone(),
        );
        r.register(
            "storage_write_failing",
            "1 while the last write to the database failed: nothing is stored, readiness is 503",
            self.storage_write_failing.clone(),
        );
    }

    /// Biases in force, and the network's time and copies.
    fn register_time(&self, r: &mut Registry) {
        r.register(
            "bias",
            "Bias in force, per radar and parameter (edge units)",
            self.bias.clone(),
        );
        r.register(
            "bias_sigma",
            "Standard deviation of the bias in force",
            self.bias_sigma.clone(),
        );
        r.register(
            "data_time_seconds",
            "The network's data time: the lower median of the radars' newest plot times",
            self.data_time_s.clone(),
        );
        r.register(
            "radar_clock_offset_seconds",
            "A radar's newest plot time minus the network's data time",
            self.clock_offset_s.clone(),
        );
        r.register(
            "radar_time_jumps",
            "Plots more than a minute older than their radar's newest",
            self.time_jumps.clone(),
        );
        r.register(
            "plots_stale",
            "Plots that arrived already outside the window, dropped at once",
            self.plots_stale.clone(),
        );
        r.register(
            "plots_duplicate",
            "Plots that were copies of plots already taken (a feed arriving twice), used once",
            self.plots_duplicate.clone(),
        );
        r.register(
            "references_duplicate",
            "GPS/ADS-B reference positions that were copies of ones already taken, used once",
            self.references_duplicate.clone(),
        );
    }

    /// The estimates in force: age, datum, split, changes; and ASTERIX.
    fn register_estimates(&self, r: &mut Registry) {
        r.register(
            "bias_age_seconds",
            "Seconds since the estimate in force was made",
            self.bias_age_s.clone(),
        );
        r.register(
            "bias_absolute",
            "1 when the estimate in force is anchored on GPS/ADS-B, 0 when relative to an uncalibrated master",
            self.bias_absolute.clone(),
        );
        r.register(
            "split_distance_meters",
            "Distance between radars' time-aligned positions of the same target, recent data",
            self.split_distance_m.clone(),
        );
        r.register(
            "bias_changes",
            "Bias changes detected: an accepted estimate beyond registration.bias_change_sigmas from its baseline",
            self.bias_changes.clone(),
        );
        r.register(
            "bias_change_sigmas",
            "The latest accepted estimate's distance from its baseline, in combined sigmas",
            self.bias_change_sigmas.clone(),
        );
        r.register(
            "asterix",
            "ASTERIX datagrams, records, decode errors and output, by what was counted",
            self.asterix.clone(),
        );
    }

    /// Counts one refusal.
    pub(crate) fn refuse(&self, radar: &str, reason: &str) {
        self.rejected
            .get_or_create(&RefusalLabels {
                radar: radar.to_string(),
                reason: reason.to_string(),
            })
            .inc();
        let now = std::time::Instant::now();
        let mut all = self
            .refusals
            .lock()
            .unwrap_or_else(std::sync::PoisonError::into_inner);
        let r = all
            .entry((radar.to_string(), reason.to_string()))
            .or_insert(Refused {
                count: 0,
                last: now,
            });
        r.count += 1;
        r.last = now;
    }

    /// Refusals of one radar for one reason.
    pub(crate) fn refused_of(&self, radar: &str, reason: &str) -> Option<Refused> {
        self.refusals
            .lock()
            .unwrap_or_else(std::sync::PoisonError::into_inner)
            .get(&(radar.to_string(), reason.to_string()))
            .copied()
    }

    /// Every refusal so far: (radar, reason, count), in order.
    pub(crate) fn refusals(&self) -> Vec<(String, String, u64)> {
        self.refusals
            .lock()
            .unwrap_or_else(std::sync::PoisonError::into_inner)
            .iter()
            .map(|((radar, reason), r)| (radar.clone(), reason.clone(), r.count))
            .collect()
    }

    /// One ASTERIX counter by name (`datagrams`, `cat048_records`, …).
    pub(crate) fn asterix(&self, what: &'static str) -> Counter {
        self.asterix.get_or_create(&AsterixLabel { what }).clone()
    }

    /// Copies of a radar's plots used once.
    pub(crate) fn duplicates_of(&self, radar: &str) -> u64 {
        self.plots_duplicate
            .get_or_create(&RadarLabel {
                radar: radar.to_string(),
            })
            .get()
    }

    /// Plots accepted for one radar so far.
    pub(crate) fn plots_of(&self, radar: &str) -> u64 {
        self.plots_accepted
            .get_or_create(&RadarLabel {
                radar: radar.to_string(),
            })
            .get()
    }

    /// The newest plot time of a radar, once it has sent any.
    pub(crate) fn last_plot_time_of(&self, radar: &str) -> Option<f64> {
        let label = RadarLabel {
            radar: radar.to_string(),
        };
        (self.plots_accepted.get_or_create(&label).get() > 0)
            .then(|| self.last_plot_time.get_or_create(&label).get())
    }

    /// The OpenMetrics text of every metric.
    pub(crate) fn encode(&self) -> String {
        let mut out = String::new();
        // Writing into a String cannot fail.
        let _ = prometheus_client::encoding::text::encode(&mut out, &self.registry);
        out
    }
}

/// How often, and when last, one radar's input was refused for one reason.
#[derive(Debug, Clone, Copy)]
pub(crate) struct Refused {
    pub(crate) count: u64,
    pub(crate) last: std::time::Instant,
}

/// Lets a warning through at most once per `every` per key (a radar index), so a station
/// that keeps sending bad data is said, not flooded into the log: governor's keyed GCRA
/// limiter with a burst of one.
pub(crate) struct LogLimiter(governor::DefaultKeyedRateLimiter<usize>);

impl std::fmt::Debug for LogLimiter {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str("LogLimiter")
    }
}

impl LogLimiter {
    pub(crate) fn new(every: std::time::Duration) -> LogLimiter {
        // governor has no quota for a zero period; one a second stands in for it.
        let quota = governor::Quota::with_period(every)
            .unwrap_or_else(|| governor::Quota::per_second(std::num::NonZeroU32::MIN));
        LogLimiter(governor::RateLimiter::keyed(quota))
    }

    /// Whether a warning for `key` may be logged now.
    pub(crate) fn allow(&self, key: usize) -> bool {
        self.0.check_key(&key).is_ok()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn counters_are_exposed_with_their_labels() {
        let t = Telemetry::new();
        t.refuse("B", "time");
        t.refuse("B", "time");
        t.plots_accepted
            .get_or_create(&RadarLabel { radar: "A".into() })
            .inc_by(5);
        t.plot_to_track_latency_s.observe(0.002);
        let text = t.encode();
        assert!(
            text.contains("gridlock_ingest_rejected_total{radar=\"B\",reason=\"time\"} 2"),
            "{text}"
        );
        assert!(text.contains("gridlock_plots_accepted_total{radar=\"A\"} 5"));
        assert!(text.contains("gridlock_plot_to_track_latency_seconds_count 1"));
        assert_eq!(t.plots_of("A"), 5);
    }

    #[test]
    fn the_log_limiter_lets_one_warning_a_period_through_per_radar() {
        let limiter = LogLimiter::new(std::time::Duration::from_secs(3600));
        assert!(limiter.allow(0));
        assert!(!limiter.allow(0), "a second warning within the period");
        assert!(limiter.allow(1), "another radar's first");
        assert!(!limiter.allow(1));
    }
}
