//! Bias-change detection: each run's accepted estimate of a radar against the baseline
//! in force for it; a parameter that moved by more than `change_sigmas` combined sigmas
//! is an event.
//!
//! Runs slide a window over the data, so a step in a radar's bias enters the estimate
//! gradually (the share of post-step plots in the window) and two consecutive runs never
//! differ by much: the baseline is therefore not the previous run but the estimate in
//! force when the parameter last settled. After an event the baseline is held for one
//! window of data time (the step works its way through the window; one change, one
//! event) and then taken afresh. Consecutive windows share data, so the combined sigma
//! √(σ₁² + σ₂²) overstates the difference's spread: the test errs towards silence.

use serde::Serialize;

use crate::domain::params::{Datum, Param, ParamValues};

/// One detected change of one parameter, edge units.
#[derive(Debug, Clone, PartialEq, Serialize, utoipa::ToSchema)]
pub struct BiasChange {
    pub radar: String,
    pub param: &'static str,
    /// The run whose estimate changed, and the baseline's run.
    pub run_id: i64,
    pub from_run: i64,
    pub from: f64,
    pub to: f64,
    pub from_sigma: f64,
    pub to_sigma: f64,
    /// |to − from| / √(from_sigma² + to_sigma²).
    pub sigmas: f64,
    /// The data time of the run that saw it.
    pub data_time: Option<f64>,
}

/// What the detector needs of an accepted estimate.
#[derive(Debug, Clone, Copy)]
pub struct Observed<'a> {
    pub radar: &'a str,
    pub datum: Option<Datum>,
    pub params: &'a ParamValues,
    pub sigma: &'a ParamValues,
    pub data_time: Option<f64>,
}

impl<'a> Observed<'a> {
    /// An estimate as the detector sees it.
    pub fn of(e: &'a crate::registration::RadarEstimate, data_time: Option<f64>) -> Self {
        Observed {
            radar: &e.radar,
            datum: e.datum,
            params: &e.params,
            sigma: &e.sigma,
            data_time,
        }
    }
}

#[derive(Debug, Clone)]
struct Baseline {
    /// The run it comes from; `None` for the run observed last, until it is stored
    /// ([`ChangeDetector::stored_as`]).
    run_id: Option<i64>,
    params: ParamValues,
    sigma: ParamValues,
    /// After an event: the data time until which the baseline is held.
    held_until: Option<f64>,
}

/// One radar's comparison: every parameter's distance in combined sigmas, and the
/// parameters beyond the threshold. Made before the run is stored, so its changes take
/// the run's id when it has one ([`Comparison::changes`]).
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Comparison {
    pub sigmas: Vec<(Param, f64)>,
    detected: Vec<Detected>,
}

/// A change of the run being stored.
#[derive(Debug, Clone, PartialEq)]
struct Detected {
    radar: String,
    param: Param,
    /// `None`: the baseline is the run being stored too (not numbered yet).
    from_run: Option<i64>,
    from: f64,
    to: f64,
    from_sigma: f64,
    to_sigma: f64,
    sigmas: f64,
    data_time: Option<f64>,
}

impl Comparison {
    /// Whether a parameter moved beyond the threshold.
    pub fn is_quiet(&self) -> bool {
        self.detected.is_empty()
    }

    /// The changes, as those of run `run_id`.
    pub fn changes(&self, run_id: i64) -> Vec<BiasChange> {
        self.detected
            .iter()
            .map(|d| BiasChange {
                radar: d.radar.clone(),
                param: d.param.name(),
                run_id,
                from_run: d.from_run.unwrap_or(run_id),
                from: d.from,
                to: d.to,
                from_sigma: d.from_sigma,
                to_sigma: d.to_sigma,
                sigmas: d.sigmas,
                data_time: d.data_time,
            })
            .collect()
    }
}

/// The detector of every radar, in config order.
#[derive(Debug, Clone)]
pub struct ChangeDetector {
    threshold_sigmas: f64,
    window_s: f64,
    /// Per radar, one baseline per datum: a master losing its references for a while
    /// makes the network relative without losing the absolute baseline.
    baselines: Vec<[Option<Baseline>; 2]>,
}

impl ChangeDetector {
    pub fn new(threshold_sigmas: f64, window_s: f64) -> Self {
        ChangeDetector {
            threshold_sigmas,
            window_s,
            baselines: Vec::new(),
        }
    }

    /// Takes a reloaded configuration's threshold and window.
    pub fn retune(&mut self, threshold_sigmas: f64, window_s: f64) {
        self.threshold_sigmas = threshold_sigmas;
        self.window_s = window_s;
    }

    /// Starts radar `radar`'s baseline from an estimate in force, of run `run_id` (after
    /// a restart).
    pub fn restore(&mut self, radar: usize, run_id: i64, e: Observed) {
        let mut base = Baseline::from(e);
        base.run_id = Some(run_id);
        self.slot(radar, e.datum).replace(base);
    }

    /// Numbers the baselines the last observed run set: it was stored as `run_id`.
    pub fn stored_as(&mut self, run_id: i64) {
        for base in self.baselines.iter_mut().flatten().flatten() {
            base.run_id.get_or_insert(run_id);
        }
    }

    fn slot(&mut self, radar: usize, datum: Option<Datum>) -> &mut Option<Baseline> {
        if self.baselines.len() <= radar {
            self.baselines.resize(radar + 1, [None, None]);
        }
        let k = usize::from(datum == Some(Datum::Absolute));
        &mut self.baselines[radar][k]
    }

    /// Compares an accepted estimate of radar `radar`, of the run about to be stored,
    /// with its baseline.
    pub fn observe(&mut self, radar: usize, e: Observed) -> Comparison {
        let (threshold, window_s) = (self.threshold_sigmas, self.window_s);
        let slot = self.slot(radar, e.datum);
        let Some(base) = slot.as_mut() else {
            // The first estimate in this datum: nothing comparable yet.
            *slot = Some(Baseline::from(e));
            return Comparison::default();
        };
        if let Some(until) = base.held_until {
            if e.data_time.is_some_and(|t| t < until) {
                return Comparison::default();
            }
            *base = Baseline::from(e);
            return Comparison::default();
        }
        let mut out = Comparison::default();
        for p in Param::ALL {
            let (Some(from), Some(to), Some(sf), Some(st)) = (
                base.params.get(p),
                e.params.get(p),
                base.sigma.get(p),
                e.sigma.get(p),
            ) else {
                continue;
            };
            let combined = sf.hypot(st);
            if combined.is_nan() || combined <= 0.0 {
                continue;
            }
            let sigmas = (to - from).abs() / combined;
            out.sigmas.push((p, sigmas));
            if sigmas > threshold {
                out.detected.push(Detected {
                    radar: e.radar.to_string(),
                    param: p,
                    from_run: base.run_id,
                    from,
                    to,
                    from_sigma: sf,
                    to_sigma: st,
                    sigmas,
                    data_time: e.data_time,
                });
            }
        }
        if !out.is_quiet() {
            // Without a data time the hold ends at the next run.
            base.held_until = Some(e.data_time.map_or(f64::NEG_INFINITY, |t| t + window_s));
        }
        out
    }
}

impl From<Observed<'_>> for Baseline {
    fn from(e: Observed) -> Self {
        Baseline {
            run_id: None,
            params: *e.params,
            sigma: *e.sigma,
            held_until: None,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn values(range_offset_m: f64) -> ParamValues {
        ParamValues {
            range_offset_m: Some(range_offset_m),
            ..ParamValues::default()
        }
    }

    /// Radar 0's estimate of run `run_id`, observed and then stored: its changes.
    fn observe(d: &mut ChangeDetector, run_id: i64, value: f64, t: f64) -> Vec<BiasChange> {
        let c = d.observe(
            0,
            Observed {
                radar: "B",
                datum: Some(Datum::Absolute),
                params: &values(value),
                sigma: &values(2.0),
                data_time: Some(t),
            },
        );
        d.stored_as(run_id);
        c.changes(run_id)
    }

    #[test]
    fn a_step_is_one_event_and_the_baseline_follows_after_a_window() {
        let mut d = ChangeDetector::new(5.0, 900.0);
        assert!(observe(&mut d, 1, 100.0, 0.0).is_empty());
        // Drifting within the noise: compared with the first, never with the last.
        assert!(observe(&mut d, 2, 105.0, 10.0).is_empty());
        let c = observe(&mut d, 3, 115.0, 20.0);
        assert_eq!(c.len(), 1, "15 m is 5.3 combined sigmas");
        assert_eq!((c[0].from_run, c[0].run_id), (1, 3));
        // The step keeps entering the window: no second event for it.
        assert!(observe(&mut d, 4, 150.0, 500.0).is_empty());
        // A window later the baseline is taken afresh (from run 5)...
        assert!(observe(&mut d, 5, 200.0, 921.0).is_empty());
        assert!(observe(&mut d, 6, 201.0, 930.0).is_empty());
        // ...and a further change is an event again.
        let c = observe(&mut d, 7, 170.0, 940.0);
        assert_eq!((c.len(), c[0].from_run), (1, 5));
    }

    #[test]
    fn each_datum_keeps_its_own_baseline() {
        let mut d = ChangeDetector::new(5.0, 900.0);
        let (zero, sigma) = (values(0.0), values(2.0));
        let relative = Observed {
            radar: "B",
            datum: Some(Datum::Relative),
            params: &zero,
            sigma: &sigma,
            data_time: Some(0.0),
        };
        assert!(observe(&mut d, 1, 500.0, 0.0).is_empty());
        // The master's references drop out: relative values are another scale.
        for run_id in [2, 3] {
            assert!(d.observe(0, relative).is_quiet());
            d.stored_as(run_id);
        }
        // Back to absolute, compared with the absolute baseline.
        assert!(observe(&mut d, 4, 503.0, 20.0).is_empty());
        let c = observe(&mut d, 5, 530.0, 30.0);
        assert_eq!((c.len(), c[0].from_run), (1, 1));
    }

    #[test]
    fn a_run_that_is_not_stored_leaves_no_baseline() {
        // The runner observes on a copy and keeps it only when the run is stored.
        let mut d = ChangeDetector::new(5.0, 900.0);
        assert!(observe(&mut d, 1, 100.0, 0.0).is_empty());
        let mut copy = d.clone();
        let lost = copy.observe(
            0,
            Observed {
                radar: "B",
                datum: Some(Datum::Absolute),
                params: &values(130.0),
                sigma: &values(2.0),
                data_time: Some(10.0),
            },
        );
        assert_eq!(lost.changes(2)[0].from_run, 1);
        // Run 2 failed to store: run 3 is compared with run 1 again, and is an event.
        let c = observe(&mut d, 3, 130.0, 20.0);
        assert_eq!((c.len(), c[0].from_run, c[0].run_id), (1, 1, 3));
    }
}
