//! The radars: each radar's own data tested once its references were, as a GNSS
//! receiver's fault detection tests a satellite's clock.
//!
//! - Its clock against the GPS/ADS-B time and its partners' ([`clocks`]).
//! - Its plots against its partners', target by target (as a station that lies about
//!   some targets would fail): each link's mean residual on a target both sides see is
//!   tested against its covariance (noise and both radars' bias uncertainty). A target
//!   that fails is disputed to both sides; a radar with disputed targets beyond
//!   [`MIN_DISPUTED`] and [`DISPUTED_SHARE`] of those it was tested on fails, and of
//!   several only the worst share goes in a round (its partners' links with it fail
//!   too).
//! - The share of its pairs the outlier gate removed: an estimate that had to throw away
//!   much of its data fits what was left, not the radar.
//!
//! A radar that fails is no one's reference: its plots are taken out of the run, which
//! is solved again (chains route around it, its anchored neighbours are calibrated
//! without it), and its estimate is published as `inconsistent` without values, naming
//! the test and its figures.

use std::borrow::Cow;

use serde::Serialize;

use super::clocks::{self, DRIFT_MIN_S_PER_H, DRIFT_SUSPECT_Z, DRIFT_Z};
use super::protection::{self, ProtectionLevel, ProtectionState};
use super::references::{epoch_of, reference_fits};
use super::targets::cross_check;
use crate::alignment::{Observations, Series};
use crate::domain::params::Param;
use crate::network::{Mode, Network};
use crate::registration::lsrm::TargetFit;
use crate::registration::{NetworkSolution, REFERENCE, RadarEstimate, Status, weights_of};

/// An estimate whose links' outlier gate removed more than this share of the pairs is
/// not accepted.
pub const MAX_GATED_SHARE: f64 = 0.2;
/// A radar with at least this many disputed targets…
pub const MIN_DISPUTED: usize = 3;
/// …making up more than this share of the targets it was tested on fails.
pub const DISPUTED_SHARE: f64 = 0.05;
/// A radar named by the separation tests of this many other radars' estimates (their
/// alarms) fails: one neighbour's alarm may be its own doing, two agreeing are not. An
/// anchor calibrated on its references and on another radar besides the one it names
/// counts for this many alone.
pub const MIN_NAMED_BY: usize = 2;
/// Solves the radars' screening may ask for beyond the first.
const RADAR_ROUNDS: usize = 3;

/// Which test took a radar out of its run.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, serde::Deserialize, utoipa::ToSchema)]
#[serde(rename_all = "snake_case")]
pub enum RadarExclusion {
    /// Its clock drifts against the GPS/ADS-B time.
    ClockDrift,
    /// Its plots of some targets disagree with every other radar's that sees them.
    Disputed,
    /// The outlier gate removed more than [`MAX_GATED_SHARE`] of its pairs.
    Gated,
    /// The solution separation tests of at least [`MIN_NAMED_BY`] other radars'
    /// estimates found it disagreeing with their other sources.
    Separation,
    /// Its own estimate's separation test raised the alarm and the source it named
    /// passed every test of its own: what its sources disagree on is its own data.
    ProtectionAlarm,
}

impl RadarExclusion {
    /// Every reason, in the order a run's screening takes them.
    pub const ALL: [RadarExclusion; 5] = [
        RadarExclusion::ClockDrift,
        RadarExclusion::Disputed,
        RadarExclusion::Separation,
        RadarExclusion::ProtectionAlarm,
        RadarExclusion::Gated,
    ];

    pub fn as_str(self) -> &'static str {
        match self {
            RadarExclusion::ClockDrift => "clock_drift",
            RadarExclusion::Disputed => "disputed",
            RadarExclusion::Gated => "gated",
            RadarExclusion::Separation => "separation",
            RadarExclusion::ProtectionAlarm => "protection_alarm",
        }
    }
}

impl std::str::FromStr for RadarExclusion {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        RadarExclusion::ALL
            .into_iter()
            .find(|e| e.as_str() == s)
            .ok_or_else(|| format!("unknown radar exclusion {s:?}"))
    }
}

/// The tests one radar's estimate went through, with their figures.
#[derive(Debug, Clone, Default, PartialEq, Serialize, serde::Deserialize, utoipa::ToSchema)]
pub struct RadarIntegrity {
    /// Its clock's drift against the GPS/ADS-B time, seconds an hour (positive: its
    /// clock gains), with its sigma; `null` without enough reference pairs to test it.
    pub clock_drift_s_per_h: Option<f64>,
    pub clock_drift_sigma_s_per_h: Option<f64>,
    /// Targets it was tested on against at least two other radars, and of those, the
    /// ones on which it disagreed with each of them while they agreed.
    pub tested_targets: Option<usize>,
    pub disputed_targets: Option<usize>,
    /// The share of its links' pairs the outlier gate removed; `null` without pairs.
    pub gated_share: Option<f64>,
    /// The test that failed: the radar's plots were taken out of the run and its
    /// estimate is `inconsistent`. `null` when every test passed.
    pub excluded: Option<RadarExclusion>,
    /// What a fault in one of the sources the estimate rests on could still do to it;
    /// `null` for an estimate that is not accepted.
    pub protection: Option<ProtectionLevel>,
}

impl RadarIntegrity {
    fn drifting(&self) -> bool {
        self.drift_beyond(DRIFT_Z)
    }

    fn drift_beyond(&self, z: f64) -> bool {
        match (self.clock_drift_s_per_h, self.clock_drift_sigma_s_per_h) {
            (Some(rate), Some(sigma)) => rate.abs() > z * sigma && rate.abs() >= DRIFT_MIN_S_PER_H,
            _ => false,
        }
    }

    /// The reason a radar taken out for `reason` is named by: its clock where its drift
    /// is significant beside the other failure.
    fn named_reason(&self, reason: RadarExclusion) -> RadarExclusion {
        if self.drift_beyond(DRIFT_SUSPECT_Z) {
            RadarExclusion::ClockDrift
        } else {
            reason
        }
    }

    fn disputed(&self) -> bool {
        match (self.disputed_targets, self.tested_targets) {
            (Some(d), Some(t)) => disputes(d, t),
            _ => false,
        }
    }

    fn gated(&self) -> bool {
        self.gated_share.is_some_and(|s| s > MAX_GATED_SHARE)
    }

    /// The test it fails, drift first (a drifting clock also disputes targets and fills
    /// the gate), then disputed targets.
    fn failure(&self) -> Option<RadarExclusion> {
        if self.drifting() {
            Some(RadarExclusion::ClockDrift)
        } else if self.disputed() {
            Some(RadarExclusion::Disputed)
        } else if self.gated() {
            Some(RadarExclusion::Gated)
        } else {
            None
        }
    }

    /// Its estimate's protection alarm, if it raised one.
    fn alarm(&self) -> Option<&ProtectionLevel> {
        self.protection
            .as_ref()
            .filter(|p| p.state == ProtectionState::Alarm)
    }

    /// What an operator must be told about `radar`, or `None` when it passed.
    pub fn note(&self, radar: &str) -> Option<String> {
        let alarm = self.alarm().map(|p| {
            format!(
                "{} disagrees with the other sources its estimate rests on (separation χ² {:.1} > {:.1})",
                p.source.as_deref().unwrap_or("a source"),
                p.separation_chi2.unwrap_or(f64::NAN),
                p.separation_limit.unwrap_or(f64::NAN)
            )
        });
        if let (Some(alarm), None) = (&alarm, self.excluded) {
            return Some(format!("radar {radar} not accepted: {alarm}"));
        }
        let what = match self.excluded? {
            RadarExclusion::ClockDrift => format!(
                "its clock drifts {:+.2} s/h (± {:.2}) against GPS time",
                self.clock_drift_s_per_h.unwrap_or(f64::NAN),
                self.clock_drift_sigma_s_per_h.unwrap_or(f64::NAN)
            ),
            RadarExclusion::Disputed => format!(
                "on {} of the {} targets it was tested on its plots disagree with every other radar that sees them",
                self.disputed_targets.unwrap_or(0),
                self.tested_targets.unwrap_or(0)
            ),
            RadarExclusion::Gated => format!(
                "the outlier gate removed {:.0} % of its pairs (more than {:.0} %)",
                100.0 * self.gated_share.unwrap_or(f64::NAN),
                100.0 * MAX_GATED_SHARE
            ),
            RadarExclusion::Separation => {
                "the solution separation tests of other radars' estimates found it disagreeing with their other sources".to_string()
            }
            RadarExclusion::ProtectionAlarm => format!(
                "{} while each passed its own tests: its own data is the common factor",
                alarm.as_deref().unwrap_or("the sources of its estimate disagree")
            ),
        };
        Some(format!(
            "radar {radar} not accepted: {what}; it is no one's reference in this run"
        ))
    }
}

/// Whether `disputed` of `tested` targets fail a radar.
fn disputes(disputed: usize, tested: usize) -> bool {
    disputed >= MIN_DISPUTED && disputed as f64 > DISPUTED_SHARE * tested as f64
}

/// Registers with every radar tested on the solution `solve` gives (with the
/// observations its reference screening left); a radar that fails is taken out and the
/// run solved again.
pub(super) fn screened(
    network: &Network,
    base: &Observations,
    solve: impl for<'o> Fn(&'o Observations) -> (NetworkSolution, Cow<'o, Observations>),
) -> NetworkSolution {
    let mut obs = Cow::Borrowed(base);
    let mut excluded: Vec<(usize, RadarIntegrity)> = Vec::new();
    let mut round = 0;
    // A feed withdrawn whole may be one radar's doing (a clock drifting fast enough
    // fails most of the aircraft it sees): the clocks are then tested on the feed as it
    // came. A radar taken out for that is on trial: unless the feed then passes, the
    // exclusion is undone and the clocks are tested on the screened feed only.
    let mut raw_clocks = true;
    let mut trial: Option<(Cow<Observations>, usize)> = None;
    loop {
        // Tested on the references as their screening left them (a late feed's times
        // corrected, faulty aircraft out).
        let (mut solution, screened) = solve(&obs);
        let withdrawn = screened.reference.is_empty() && !obs.reference.is_empty();
        if let Some((before, kept)) = trial.take() {
            let i = &solution.integrity;
            if withdrawn || i.tested_aircraft == 0 || 2 * i.failed() > i.tested_aircraft {
                drop(screened);
                obs = before;
                excluded.truncate(kept);
                raw_clocks = false;
                continue;
            }
        }
        let raw = withdrawn && raw_clocks;
        let clocks = if raw { &*obs } else { &*screened };
        let tests = test(
            &weights_of(network, &solution.estimates),
            &screened,
            clocks,
            &solution,
            !base.reference.is_empty(),
        );
        drop(screened);
        let failing = failing(&solution.estimates, &tests);
        if failing.is_empty() || round == RADAR_ROUNDS {
            publish(&mut solution, &tests, &failing, &excluded);
            return solution;
        }
        if raw
            && failing
                .iter()
                .any(|(_, x)| *x == RadarExclusion::ClockDrift)
        {
            trial = Some((obs.clone(), excluded.len()));
        }
        let obs = obs.to_mut();
        for (r, reason) in failing {
            obs.radars[r] = Series::default();
            if let Some(anonymous) = obs.anonymous.get_mut(r) {
                anonymous.clear();
            }
            let mut figures = tests[r].clone().unwrap_or_default();
            figures.excluded = Some(figures.named_reason(reason));
            if reason != RadarExclusion::ProtectionAlarm {
                figures.protection = None;
            }
            excluded.push((r, figures));
        }
        round += 1;
    }
}

/// Radars that fail, ascending. Disputed targets and a full gate may be a radar's
/// reference's or anchored neighbour's doing (a chain inherits its reference's errors):
/// such a radar waits until a failing one has been taken out. A drift is the radar's
/// own. Of the radars with disputed targets only the one with the largest share is
/// taken out in a round: its partners' links with it fail too.
fn failing(
    estimates: &[RadarEstimate],
    tests: &[Option<RadarIntegrity>],
) -> Vec<(usize, RadarExclusion)> {
    let named = named_by(estimates, tests);
    let alarm = |r: usize| tests[r].as_ref().and_then(|t| t.alarm());
    let fails = |r: usize| {
        tests[r]
            .as_ref()
            .and_then(|t| t.failure())
            .or_else(|| {
                (named[r] >= MIN_NAMED_BY && named[r] == *named.iter().max().unwrap_or(&0))
                    .then_some(RadarExclusion::Separation)
            })
            .or_else(|| alarm(r).map(|_| RadarExclusion::ProtectionAlarm))
    };
    // The radar its alarm names, when that one fails too: its alarm may be that
    // radar's doing.
    let named_fails = |r: usize| {
        alarm(r)
            .and_then(|p| p.source.as_ref())
            .and_then(|name| estimates.iter().position(|x| &x.radar == name))
            .is_some_and(|q| q != r && fails(q).is_some())
    };
    // Its reference and the anchored neighbours it was calibrated with.
    let reference_fails = |r: usize| {
        let e = &estimates[r];
        e.reference
            .iter()
            .chain(&e.anchor_neighbours)
            .filter_map(|name| estimates.iter().position(|x| &x.radar == name))
            .any(|q| q != r && fails(q).is_some())
    };
    let all: Vec<(usize, RadarExclusion)> = (0..estimates.len())
        .filter_map(|r| Some((r, fails(r)?)))
        .collect();
    let mut out: Vec<(usize, RadarExclusion)> = all
        .iter()
        .copied()
        .filter(|&(r, x)| match x {
            RadarExclusion::ClockDrift | RadarExclusion::Separation => true,
            RadarExclusion::ProtectionAlarm => !reference_fails(r) && !named_fails(r),
            RadarExclusion::Disputed | RadarExclusion::Gated => !reference_fails(r),
        })
        .collect();
    // Radars registered against each other (joint mode names the strongest link), or
    // naming each other in their alarms, all wait: when nothing else goes, the worst
    // of them does.
    if out.is_empty() {
        out.extend(all.iter().filter(|(_, x)| {
            matches!(
                x,
                RadarExclusion::Disputed | RadarExclusion::ProtectionAlarm
            )
        }));
    }
    let share = |r: usize| {
        tests[r].as_ref().map_or(0.0, |t| {
            t.disputed_targets.unwrap_or(0) as f64 / t.tested_targets.unwrap_or(1).max(1) as f64
        })
    };
    let ratio = |r: usize| {
        alarm(r).map_or(0.0, |p| {
            p.separation_chi2.unwrap_or(0.0) / p.separation_limit.unwrap_or(f64::INFINITY)
        })
    };
    let drift_z = |r: usize| {
        tests[r].as_ref().map_or(0.0, |t| {
            match (t.clock_drift_s_per_h, t.clock_drift_sigma_s_per_h) {
                (Some(rate), Some(sigma)) => rate.abs() / sigma,
                _ => 0.0,
            }
        })
    };
    // Of the drifting radars, of those with disputed targets, and of those in alarm,
    // only the worst goes in a round: its partners fail with it (a drifting clock
    // shifts the tracks its partners' clocks are tested against).
    for (kind, badness) in [
        (
            RadarExclusion::ClockDrift,
            &drift_z as &dyn Fn(usize) -> f64,
        ),
        (RadarExclusion::Disputed, &share),
        (RadarExclusion::ProtectionAlarm, &ratio),
    ] {
        let worst = out
            .iter()
            .filter(|(_, x)| *x == kind)
            .map(|&(r, _)| r)
            .max_by(|&a, &b| badness(a).total_cmp(&badness(b)).then(b.cmp(&a)));
        out.retain(|&(r, x)| x != kind || Some(r) == worst);
    }
    // One kind a round, the radar's own fault first: a drifting clock disputes its
    // partners' targets and fills their gates, a lying station fills its partners' gates.
    let first = RadarExclusion::ALL
        .into_iter()
        .find(|kind| out.iter().any(|(_, x)| x == kind));
    out.retain(|(_, x)| Some(*x) == first);
    out
}

/// How many other radars' estimates raised their protection alarm naming each radar.
fn named_by(estimates: &[RadarEstimate], tests: &[Option<RadarIntegrity>]) -> Vec<usize> {
    let mut named = vec![0; estimates.len()];
    for (r, t) in tests.iter().enumerate() {
        let Some(p) = t.as_ref().and_then(|t| t.protection.as_ref()) else {
            continue;
        };
        if p.state != ProtectionState::Alarm {
            continue;
        }
        if let Some(q) = estimates
            .iter()
            .position(|e| Some(&e.radar) == p.source.as_ref())
            .filter(|&q| q != r)
        {
            // An anchor calibrated on its references and on another radar besides the
            // one it names speaks for two: without that one its references and the
            // other radar agree (a station of its own lying would set them all against
            // its references, and the union of its links would be named).
            let e = &estimates[r];
            let independent =
                e.reference.as_deref() == Some(REFERENCE) && e.anchor_neighbours.len() >= 2;
            named[q] += if independent { MIN_NAMED_BY } else { 1 };
        }
    }
    named
}

/// Puts each radar's figures on its estimate: those taken out (and any still failing
/// after the last round) are `inconsistent`.
fn publish(
    solution: &mut NetworkSolution,
    tests: &[Option<RadarIntegrity>],
    failing: &[(usize, RadarExclusion)],
    excluded: &[(usize, RadarIntegrity)],
) {
    for (est, figures) in solution.estimates.iter_mut().zip(tests) {
        est.integrity = figures.clone();
        // A source it rests on disagrees with the others: the estimate is not
        // believed (its values stay, marked, as a fit refused).
        let alarm = figures
            .as_ref()
            .and_then(|t| t.protection.as_ref())
            .is_some_and(|p| p.state == ProtectionState::Alarm);
        if alarm && est.status == Status::Accepted {
            est.status = Status::Inconsistent;
        }
    }
    for &(r, reason) in failing {
        let est = &mut solution.estimates[r];
        est.status = Status::Inconsistent;
        if let Some(figures) = est.integrity.as_mut() {
            figures.excluded = Some(figures.named_reason(reason));
            if reason != RadarExclusion::ProtectionAlarm {
                figures.protection = None;
            }
        }
    }
    for (r, figures) in excluded {
        let est = &mut solution.estimates[*r];
        est.status = Status::Inconsistent;
        est.integrity = Some(figures.clone());
    }
}

/// Every accepted (or inconsistent) estimate's figures (`None` for the others).
fn test(
    network: &Network,
    obs: &Observations,
    clocks: &Observations,
    solution: &NetworkSolution,
    had_references: bool,
) -> Vec<Option<RadarIntegrity>> {
    let estimates = &solution.estimates;
    // An estimate the fit already refused still pulls the others in joint mode: it is
    // tested too.
    let accepted = |e: &RadarEstimate| {
        e.status == Status::Accepted
            || e.status == Status::Inconsistent && e.params.range_offset_m.is_some()
    };
    let epoch_s = epoch_of(obs);
    let fits = reference_fits(network, obs, estimates, accepted, epoch_s);
    let clock_fits = if std::ptr::eq(obs, clocks) {
        Vec::new()
    } else {
        reference_fits(network, clocks, estimates, accepted, epoch_s)
    };
    let clock_fits = if clock_fits.is_empty() {
        &fits
    } else {
        &clock_fits
    };
    let cross = cross_check(
        network,
        obs,
        solution,
        &fits,
        had_references,
        accepted,
        epoch_s,
    );
    // A radar that fails on its targets has its links' residuals shaped by that: its
    // clock is tested on its references alone. So it is in joint mode, where every
    // radar's estimate was fitted to every link (a liar's and a drifting clock's too):
    // there the links named honest radars drifting (five-radar, a 100 m lie, anchors on
    // the master; realistic data).
    let references_only: Vec<bool> = (0..estimates.len())
        .map(|r| solution.mode == Mode::Joint || disputes(cross.disputed[r], cross.tested[r]))
        .collect();
    let evidence: Vec<Option<clocks::Evidence>> = (0..estimates.len())
        .map(|r| {
            accepted(&estimates[r]).then(|| clocks::Evidence {
                references: clock_fits.iter().filter(|f| f.subject == r).collect(),
                sides: cross
                    .sides
                    .iter()
                    .filter(|s| s.radar == r && !references_only[r])
                    .collect(),
            })
        })
        .collect();
    let drifts = clocks::drifts(network, estimates, &evidence);
    estimates
        .iter()
        .enumerate()
        .map(|(r, e)| {
            if !accepted(e) {
                return None;
            }
            let mine: Vec<&TargetFit> = fits.iter().filter(|f| f.subject == r).collect();
            let scale = e.chi2_per_dof.unwrap_or(1.0).max(1.0);
            let drift = drifts[r];
            let total = e.pairs + e.rejected_pairs;
            let protection = (e.status == Status::Accepted)
                .then(|| {
                    let sources =
                        protection::sources_of(network, obs, solution, r, &mine, &cross.sides);
                    let range_m = obs.radars[r]
                        .samples
                        .iter()
                        .map(|p| p.range_m)
                        .fold(0.0, f64::max);
                    let estimated: Vec<Param> = network.radars[r].estimate.params().collect();
                    protection::protection(&estimated, &e.bias_covariance, scale, &sources, range_m)
                })
                .flatten();
            Some(RadarIntegrity {
                clock_drift_s_per_h: drift.map(|d| d.0),
                clock_drift_sigma_s_per_h: drift.map(|d| d.1),
                tested_targets: Some(cross.tested[r]),
                disputed_targets: Some(cross.disputed[r]),
                gated_share: (total > 0).then(|| e.rejected_pairs as f64 / total as f64),
                excluded: None,
                protection,
            })
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    fn figures(drift: Option<(f64, f64)>, disputed: (usize, usize), gated: f64) -> RadarIntegrity {
        RadarIntegrity {
            clock_drift_s_per_h: drift.map(|d| d.0),
            clock_drift_sigma_s_per_h: drift.map(|d| d.1),
            tested_targets: Some(disputed.1),
            disputed_targets: Some(disputed.0),
            gated_share: Some(gated),
            excluded: None,
            protection: None,
        }
    }

    /// Each rule fails at its limit and not below it; a drift is named first.
    #[test]
    fn each_test_fails_beyond_its_limit_only() {
        let pass = figures(Some((0.3, 0.1)), (2, 10), MAX_GATED_SHARE);
        assert_eq!(pass.failure(), None);
        // 4.1 sigma and at least the minimum rate.
        assert_eq!(
            figures(Some((0.41, 0.1)), (0, 10), 0.0).failure(),
            Some(RadarExclusion::ClockDrift)
        );
        // Significant but too small to matter.
        assert_eq!(figures(Some((0.15, 0.01)), (0, 10), 0.0).failure(), None);
        // Three disputed targets of 40 (7.5 %) fail; of 100 (3 %) do not; two never.
        assert_eq!(
            figures(None, (3, 40), 0.0).failure(),
            Some(RadarExclusion::Disputed)
        );
        assert_eq!(figures(None, (3, 100), 0.0).failure(), None);
        assert_eq!(figures(None, (2, 10), 0.0).failure(), None);
        assert_eq!(
            figures(None, (0, 10), MAX_GATED_SHARE + 0.01).failure(),
            Some(RadarExclusion::Gated)
        );
        assert_eq!(
            figures(Some((1.0, 0.1)), (5, 10), 0.5).failure(),
            Some(RadarExclusion::ClockDrift)
        );
        for x in RadarExclusion::ALL {
            assert_eq!(x.as_str().parse::<RadarExclusion>(), Ok(x));
        }
        assert!("late".parse::<RadarExclusion>().is_err());
    }

    fn estimate(radar: &str, reference: Option<&str>) -> RadarEstimate {
        let network = crate::network::test_network(&["A"], Default::default());
        let mut e =
            RadarEstimate::new(&network, 0, reference.map(str::to_string), Status::Accepted);
        e.radar = radar.to_string();
        e
    }

    /// A radar registered against a failing one waits (a chain inherits its reference's
    /// errors) unless its own clock drifts; of several with disputed targets only the
    /// worst share goes; radars registered against each other do not block each other.
    #[test]
    fn a_chain_waits_for_its_reference_and_the_worst_goes_first() {
        let estimates = vec![
            estimate("A", Some("reference")),
            estimate("B", Some("A")),
            estimate("C", Some("B")),
            estimate("D", Some("B")),
        ];
        let tests = vec![
            Some(figures(None, (0, 10), 0.0)),
            Some(figures(None, (5, 10), 0.0)),
            Some(figures(None, (10, 10), 0.0)),
            Some(figures(Some((3.0, 0.1)), (0, 10), 0.0)),
        ];
        // A drift goes first, alone; then the disputed radar, not its chain.
        assert_eq!(
            failing(&estimates, &tests),
            [(3, RadarExclusion::ClockDrift)]
        );
        let mut without_drift = tests.clone();
        without_drift[3] = Some(figures(None, (0, 10), 0.0));
        assert_eq!(
            failing(&estimates, &without_drift),
            [(1, RadarExclusion::Disputed)]
        );
        let mutual = vec![estimate("B", Some("C")), estimate("C", Some("B"))];
        let tests = vec![
            Some(figures(None, (4, 10), 0.0)),
            Some(figures(None, (6, 10), 0.0)),
        ];
        assert_eq!(failing(&mutual, &tests), [(1, RadarExclusion::Disputed)]);
    }

    fn alarm(source: &str) -> Option<RadarIntegrity> {
        alarm_at(source, 40.0)
    }

    fn alarm_at(source: &str, chi2: f64) -> Option<RadarIntegrity> {
        Some(RadarIntegrity {
            protection: Some(ProtectionLevel {
                state: ProtectionState::Alarm,
                level_m: None,
                sigma_m: 5.0,
                range_m: 150e3,
                hypotheses: 10,
                source: Some(source.into()),
                separation_chi2: Some(chi2),
                separation_limit: Some(24.0),
            }),
            ..figures(None, (0, 10), 0.0)
        })
    }

    /// A radar whose own alarm names a source that passes everything is taken out for
    /// it; one whose alarm names a radar that fails waits for that one; two naming each
    /// other: the worse goes.
    #[test]
    fn a_radar_in_alarm_goes_unless_what_it_names_fails() {
        let estimates = vec![
            estimate("A", Some("reference")),
            estimate("B", Some("A")),
            estimate("C", Some("reference")),
        ];
        let pass = Some(figures(None, (0, 10), 0.0));
        let tests = vec![pass.clone(), alarm("A"), pass.clone()];
        assert_eq!(
            failing(&estimates, &tests),
            [(1, RadarExclusion::ProtectionAlarm)]
        );
        let drifting = Some(figures(Some((3.0, 0.1)), (0, 10), 0.0));
        let tests = vec![pass.clone(), alarm("C"), drifting];
        assert_eq!(
            failing(&estimates, &tests),
            [(2, RadarExclusion::ClockDrift)]
        );
        let tests = vec![pass.clone(), alarm_at("C", 30.0), alarm_at("B", 50.0)];
        assert_eq!(
            failing(&estimates, &tests),
            [(2, RadarExclusion::ProtectionAlarm)]
        );
        let figures = alarm("A").unwrap();
        let note = RadarIntegrity {
            excluded: Some(RadarExclusion::ProtectionAlarm),
            ..figures
        }
        .note("B")
        .unwrap();
        assert!(
            note.contains("A disagrees") && note.contains("common factor"),
            "{note}"
        );
    }

    /// A radar two others' separation tests name is taken out; one naming it is not
    /// enough (that one goes for its own alarm) unless it was calibrated on its
    /// references and another radar too, and of two named the one named most goes.
    #[test]
    fn a_radar_named_by_two_separation_alarms_is_taken_out() {
        let estimates: Vec<_> = ["A", "B", "C", "D"]
            .iter()
            .map(|r| estimate(r, Some("reference")))
            .collect();
        let pass = Some(figures(None, (0, 10), 0.0));
        let tests = vec![alarm("B"), pass.clone(), alarm("B"), alarm("C")];
        assert_eq!(
            failing(&estimates, &tests),
            [(1, RadarExclusion::Separation)]
        );
        // One alarm naming B does not take B out: the radar in alarm goes itself.
        let one = vec![alarm("B"), pass.clone(), pass.clone(), pass.clone()];
        assert_eq!(
            failing(&estimates, &one),
            [(0, RadarExclusion::ProtectionAlarm)]
        );
        // Unless that one was calibrated on its references and another radar besides
        // B: those agree without B, so B goes (a liar beside the master on the grid).
        let mut anchored = estimates.clone();
        anchored[0].anchor_neighbours = vec!["B".into(), "C".into()];
        assert_eq!(failing(&anchored, &one), [(1, RadarExclusion::Separation)]);
    }
}
