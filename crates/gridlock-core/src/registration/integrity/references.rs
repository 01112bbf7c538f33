//! The GPS/ADS-B references: every reference aircraft is tested against the radars that
//! see it, at the run's estimates, before its references are believed.
//!
//! Two faults are looked for, as a GNSS receiver's fault detection looks for a bad
//! satellite:
//! - the reference feed stamped late (its time of reception, not of applicability): every
//!   aircraft's residuals then lie along its track, in proportion to its speed. Aircraft
//!   flying different headings make the shift observable; a site or azimuth error cannot
//!   mimic it. A significant common shift is estimated and taken off the reference times,
//!   and the run solved again (the shift is shown, never absorbed);
//! - an aircraft whose positions are wrong (faulty avionics, GNSS interference): its mean
//!   residual over the radars that see it is tested against its covariance (the pairs'
//!   noise and the radars' bias uncertainty); one that fails is excluded from every link,
//!   named with the reason, and the run solved again.
//!
//! A test that still fails after [`SCREEN_ROUNDS`] solves withdraws the references of the
//! run altogether: the master is then held (or uncalibrated) as in a reference outage,
//! never accepted on references that do not fit.

use std::borrow::Cow;
use std::collections::BTreeMap;

use nalgebra::{DMatrix, DVector, Matrix2, Vector2};
use serde::Serialize;

use crate::alignment::{BelowQuality, Observations};
use crate::domain::Indicator;
use crate::domain::params::{BiasVector, Datum, Param};
use crate::network::Network;
use crate::registration::lsrm::{Link, Problem, Source, TargetFit};
use crate::registration::{NetworkSolution, RadarEstimate, Status, weights_of};

/// Solves of a run that screening may ask for beyond the first.
pub const SCREEN_ROUNDS: usize = 6;
/// An aircraft's mean residual is tested as χ² with 2 degrees of freedom: beyond this
/// (a false alarm probability of 10⁻⁷ an aircraft) it is excluded.
pub const OFFSET_LIMIT: f64 = 32.2;
/// An aircraft's along-track shift is tested as χ² with 1 degree of freedom (10⁻⁷).
pub const TIME_LIMIT: f64 = 28.4;
/// The reference feed's common shift is taken off when it is this many sigmas from zero
/// (a false alarm probability of 6·10⁻⁷ a run).
pub const LATENCY_Z: f64 = 5.0;
/// …and at least this large: a smaller shift moves a position by a few metres (12 m at
/// 240 m/s), within the ADS-B noise, while a few faulty aircraft can mimic it.
pub const LATENCY_MIN_S: f64 = 0.05;
/// Aircraft excluded in one round are those whose statistic is at least this share of
/// the worst's.
pub const WORST_SHARE: f64 = 0.5;
/// Pairs an aircraft needs with a radar to be tested on them.
const MIN_PAIRS: usize = 10;

/// Why an aircraft's references were excluded.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, serde::Deserialize, utoipa::ToSchema)]
#[serde(rename_all = "snake_case")]
pub enum Exclusion {
    /// Its positions are offset from where the radars see it.
    Offset,
    /// Its positions lie along its track from where the radars see it: its time stamps
    /// are not those of the positions.
    Time,
    /// Its reports' quality indicators (CAT021 NACp, NUCp, NIC or SIL) fell below the
    /// configured minimum: those positions were never used.
    Quality,
}

impl Exclusion {
    pub fn as_str(self) -> &'static str {
        match self {
            Exclusion::Offset => "offset",
            Exclusion::Time => "time",
            Exclusion::Quality => "quality",
        }
    }

    pub const ALL: [Exclusion; 3] = [Exclusion::Offset, Exclusion::Time, Exclusion::Quality];
}

impl std::str::FromStr for Exclusion {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        Exclusion::ALL
            .into_iter()
            .find(|e| e.as_str() == s)
            .ok_or_else(|| format!("unknown exclusion reason {s:?}"))
    }
}

/// One aircraft whose references a run excluded.
#[derive(Debug, Clone, PartialEq, Serialize, serde::Deserialize, utoipa::ToSchema)]
pub struct ExcludedReference {
    /// The aircraft's identity (its Mode S address where the references carry one).
    pub target: String,
    pub reason: Exclusion,
    /// The test's statistic (χ², 2 degrees of freedom for `offset`, 1 for `time`) and
    /// the limit it exceeded; for `quality`, the indicator's lowest value and the
    /// configured minimum.
    pub statistic: f64,
    pub threshold: f64,
    /// Radars it was tested against, and its pairs with them; for `quality`, 0 and the
    /// positions that fell short.
    pub radars: usize,
    pub pairs: usize,
    /// For `quality`, the indicator that fell short (`null` otherwise).
    pub indicator: Option<Indicator>,
}

impl ExcludedReference {
    /// The aircraft whose positions fell short of the configured quality.
    fn below_quality(obs: &Observations, b: &BelowQuality) -> ExcludedReference {
        ExcludedReference {
            target: name_of(obs, b.target),
            reason: Exclusion::Quality,
            statistic: f64::from(b.shortfall.value),
            threshold: f64::from(b.shortfall.minimum),
            radars: 0,
            pairs: b.reports,
            indicator: Some(b.shortfall.indicator),
        }
    }
}

/// What a run's screening of its references found.
#[derive(Debug, Clone, Default, PartialEq, Serialize, serde::Deserialize, utoipa::ToSchema)]
pub struct ReferenceIntegrity {
    /// Aircraft whose references were tested (at least 10 pairs with a radar whose
    /// estimate is accepted or held in the absolute datum), in the last solve.
    pub tested_aircraft: usize,
    /// The reference feed's time shift (positive: stamped late) from every tested
    /// aircraft's along-track residuals, including what was taken off; `null` where
    /// nothing could be tested.
    pub latency_s: Option<f64>,
    pub latency_sigma_s: Option<f64>,
    /// The shift taken off the reference times before the published solve (0 when none
    /// was significant).
    pub latency_removed_s: f64,
    /// Aircraft whose references were excluded from every link, in the order found.
    pub excluded: Vec<ExcludedReference>,
    /// Every reference of the run was withdrawn: more than half the tested aircraft
    /// failed, or the tests still failed after [`SCREEN_ROUNDS`] further solves.
    pub withdrawn: bool,
}

impl ReferenceIntegrity {
    /// Aircraft excluded because their references failed a test (not for quality).
    pub fn failed(&self) -> usize {
        self.excluded
            .iter()
            .filter(|e| e.reason != Exclusion::Quality)
            .count()
    }

    /// What an operator must be told, one sentence each: a latency taken off, each
    /// excluded aircraft, references withdrawn. Empty when nothing was found.
    pub fn notes(&self) -> Vec<String> {
        let mut notes = Vec::new();
        if self.latency_removed_s != 0.0 {
            notes.push(format!(
                "GPS/ADS-B references stamped {:.3} s late (± {:.3} s): their times were corrected before the solve",
                self.latency_s.unwrap_or(self.latency_removed_s),
                self.latency_sigma_s.unwrap_or(f64::NAN)
            ));
        }
        for e in &self.excluded {
            let what = match e.reason {
                Exclusion::Offset => "positions offset from where the radars see it",
                Exclusion::Time => "positions along its track from where the radars see it",
                Exclusion::Quality => {
                    notes.push(format!(
                        "reference aircraft {} excluded: {} of its positions below the quality minimum ({} {} < {})",
                        e.target,
                        e.pairs,
                        e.indicator.map_or("quality", Indicator::label),
                        e.statistic,
                        e.threshold
                    ));
                    continue;
                }
            };
            notes.push(format!(
                "reference aircraft {} excluded: {what} (χ² {:.1} > {:.1}, {} radars, {} pairs)",
                e.target, e.statistic, e.threshold, e.radars, e.pairs
            ));
        }
        if self.withdrawn {
            notes.push(
                "every GPS/ADS-B reference withdrawn from the run: most aircraft failed their test, so the feed is not trusted"
                    .to_string(),
            );
        }
        notes
    }
}

/// One aircraft's tests over the radars that see it.
struct AircraftTest {
    target: u32,
    radars: usize,
    pairs: usize,
    /// χ² of the mean residual (2 dof).
    offset_chi2: f64,
    /// Along-track shift, its information (1 / variance), and its χ² (1 dof); `None`
    /// without a radar whose time is not estimated.
    shift: Option<(f64, f64)>,
}

impl AircraftTest {
    fn time_chi2(&self) -> f64 {
        self.shift.map_or(0.0, |(s, w)| s * s * w)
    }

    /// The larger of its two statistics.
    fn statistic(&self) -> f64 {
        self.offset_chi2.max(self.time_chi2())
    }
}

/// The feed's common time shift in one solve.
#[derive(Clone, Copy)]
struct Latency {
    shift_s: f64,
    sigma_s: f64,
    /// Still significant, of the same sign, without the quarter of the aircraft that
    /// fail worst.
    robust: bool,
}

/// What one screening of a solution asks for.
enum Finding {
    /// The feed is late by this much: shift and solve again.
    Late(f64),
    /// These aircraft (by id) fail: exclude and solve again.
    Faulty(Vec<(u32, ExcludedReference)>),
    Clean,
}

/// Registers with every reference aircraft tested at the run's estimates: the feed's
/// latency taken off and faulty aircraft excluded, each followed by a new solve. Gives
/// the observations as screened (what the radars are then tested on).
pub(super) fn screened<'o>(
    network: &Network,
    base: &'o Observations,
    solve: impl Fn(&Observations) -> NetworkSolution,
) -> (NetworkSolution, Cow<'o, Observations>) {
    let mut obs = Cow::Borrowed(base);
    // Positions below quality were never used: named first, in every outcome.
    let quality: Vec<ExcludedReference> = base
        .below_quality
        .iter()
        .map(|b| ExcludedReference::below_quality(base, b))
        .collect();
    let mut integrity = ReferenceIntegrity {
        excluded: quality.clone(),
        ..ReferenceIntegrity::default()
    };
    let mut first_tested = None;
    for round in 0..=SCREEN_ROUNDS {
        let mut solution = solve(&obs);
        // Weighed as the solve weighed (the noise it estimated where a radar asks for it).
        let weights = weights_of(network, &solution.estimates);
        let (tests, latency) = test(&weights, &obs, &solution.estimates);
        let first_tested = *first_tested.get_or_insert(tests.len());
        integrity.tested_aircraft = tests.len();
        integrity.latency_s = latency.map(|l| l.shift_s + integrity.latency_removed_s);
        integrity.latency_sigma_s = latency.map(|l| l.sigma_s);
        let finding = judge(&obs, &tests, latency, integrity.latency_removed_s);
        if matches!(finding, Finding::Clean) {
            solution.integrity = integrity;
            return (solution, obs);
        }
        if round == SCREEN_ROUNDS {
            break;
        }
        match finding {
            Finding::Late(shift_s) => {
                integrity.latency_removed_s += shift_s;
                shift_references(obs.to_mut(), shift_s);
            }
            Finding::Faulty(list) => {
                let targets: Vec<u32> = list.iter().map(|(t, _)| *t).collect();
                drop_references(obs.to_mut(), &targets);
                integrity.excluded.extend(list.into_iter().map(|(_, e)| e));
                // Most aircraft failing is the feed failing: what is left of it is not
                // trusted either.
                if 2 * integrity.failed() > first_tested {
                    break;
                }
            }
            Finding::Clean => unreachable!("returned above"),
        }
    }
    // Still failing: no reference of this run is believed.
    let all: Vec<u32> = obs.reference.by_target.iter().map(|(t, _)| t).collect();
    drop_references(obs.to_mut(), &all);
    let mut solution = solve(&obs);
    integrity.withdrawn = true;
    integrity.tested_aircraft = 0;
    solution.integrity = integrity;
    (solution, obs)
}

/// The one fault that explains most: the feed's shift when it is significant (and at
/// least [`LATENCY_MIN_S`]), still is
/// without the quarter of the aircraft that fail worst, and explains more than any one aircraft's
/// misfit; otherwise the aircraft that fail worst
/// (within [`WORST_SHARE`] of the worst statistic): those a faulty aircraft merely drags
/// off with it are tested again after the solve without it.
fn judge(
    obs: &Observations,
    tests: &[AircraftTest],
    latency: Option<Latency>,
    removed_s: f64,
) -> Finding {
    let worst = tests
        .iter()
        .map(AircraftTest::statistic)
        .fold(0.0, f64::max);
    // Once the feed was found late, what is left of its shift is refined as long as it is
    // significant.
    let refining = removed_s != 0.0;
    if let Some(l) = latency
        && l.shift_s.abs() > LATENCY_Z * l.sigma_s
        && (refining
            || l.robust
                && l.shift_s.abs() > LATENCY_MIN_S
                && (l.shift_s / l.sigma_s).powi(2) >= worst)
    {
        return Finding::Late(l.shift_s);
    }
    let faulty: Vec<(u32, ExcludedReference)> = tests
        .iter()
        .filter(|t| t.statistic() >= WORST_SHARE * worst)
        .filter_map(|t| {
            let (time, offset) = (t.time_chi2(), t.offset_chi2);
            // Along its track when the shift explains most of the misfit.
            let (reason, statistic, threshold) = if time > TIME_LIMIT && time >= 0.8 * offset {
                (Exclusion::Time, time, TIME_LIMIT)
            } else if offset > OFFSET_LIMIT {
                (Exclusion::Offset, offset, OFFSET_LIMIT)
            } else {
                return None;
            };
            let excluded = ExcludedReference {
                target: name_of(obs, t.target),
                reason,
                statistic,
                threshold,
                radars: t.radars,
                pairs: t.pairs,
                indicator: None,
            };
            Some((t.target, excluded))
        })
        .collect();
    if faulty.is_empty() {
        Finding::Clean
    } else {
        Finding::Faulty(faulty)
    }
}

pub(super) fn name_of(obs: &Observations, target: u32) -> String {
    obs.names
        .get(target as usize)
        .filter(|n| !n.is_empty())
        .map_or_else(|| format!("#{target}"), |n| n.to_string())
}

/// Radars whose estimate the references are tested against: known biases in the
/// absolute datum.
fn testable(e: &RadarEstimate) -> bool {
    matches!(e.status, Status::Accepted | Status::Held) && e.datum == Some(Datum::Absolute)
}

/// Every aircraft's tests, ascending by target, and the feed's common shift with its
/// sigma.
fn test(
    network: &Network,
    obs: &Observations,
    estimates: &[RadarEstimate],
) -> (Vec<AircraftTest>, Option<Latency>) {
    let fits = reference_fits(network, obs, estimates, testable, epoch_of(obs));
    if fits.is_empty() {
        return (Vec::new(), None);
    }
    let mut by_target: BTreeMap<u32, Vec<TargetFit>> = BTreeMap::new();
    for fit in fits.iter().filter(|f| f.own.pairs >= MIN_PAIRS) {
        by_target.entry(fit.target).or_default().push(*fit);
    }
    let tests: Vec<AircraftTest> = by_target
        .into_iter()
        .filter_map(|(target, fits)| aircraft_test(network, estimates, target, &fits))
        .collect();
    let latency = common_shift(network, &fits).map(|(shift_s, sigma_s)| {
        // The shift without the worst-failing quarter of the aircraft: a feed's latency
        // is every aircraft's, a few aircraft's offsets along their tracks are not.
        let mut ranked: Vec<&AircraftTest> = tests.iter().collect();
        ranked.sort_by(|a, b| b.statistic().total_cmp(&a.statistic()));
        let worst: Vec<u32> = ranked
            .iter()
            .take(tests.len().div_ceil(4))
            .map(|t| t.target)
            .collect();
        let rest: Vec<TargetFit> = fits
            .iter()
            .filter(|f| !worst.contains(&f.target))
            .copied()
            .collect();
        let robust = common_shift(network, &rest).is_some_and(|(s, sigma)| {
            s.abs() > LATENCY_Z * sigma && s.signum() == shift_s.signum()
        });
        Latency {
            shift_s,
            sigma_s,
            robust,
        }
    });
    (tests, latency)
}

/// The reference pairs of every radar whose estimate passes `tested`, at the run's
/// estimates, by aircraft (see [`Problem::reference_fits`]); plot times in hours from
/// `epoch_s`.
pub(super) fn reference_fits(
    network: &Network,
    obs: &Observations,
    estimates: &[RadarEstimate],
    tested: impl Fn(&RadarEstimate) -> bool,
    epoch_s: f64,
) -> Vec<TargetFit> {
    let links: Vec<Link> = (0..network.radars.len())
        .filter(|&r| tested(&estimates[r]) && !obs.radars[r].is_empty())
        .map(|subject| Link {
            subject,
            reference: Source::Reference,
        })
        .collect();
    if links.is_empty() || obs.reference.is_empty() {
        return Vec::new();
    }
    let params: Vec<BiasVector> = estimates.iter().map(|e| e.bias).collect();
    let problem = Problem::new(network, obs, links, &[], network.registration.weighting);
    problem.reference_fits(&params, epoch_s)
}

/// The time a run's clock sums count from: its first reference or plot. Any will do
/// within one sum, whose constant shift absorbs it; one for every sum a test adds up.
pub(super) fn epoch_of(obs: &Observations) -> f64 {
    let earliest = obs
        .reference
        .times
        .iter()
        .chain(obs.radars.iter().flat_map(|s| s.times.iter()))
        .copied()
        .fold(f64::INFINITY, f64::min);
    if earliest.is_finite() { earliest } else { 0.0 }
}

/// One aircraft's mean residual and along-track shift over its radars: the pairs'
/// noise is independent from radar to radar, their bias errors need not be (a chain
/// shares its anchor's), so the bias part is bounded for any correlation: the covariance
/// of a sum of k terms is at most k times the sum of their covariances.
fn aircraft_test(
    network: &Network,
    estimates: &[RadarEstimate],
    target: u32,
    fits: &[TargetFit],
) -> Option<AircraftTest> {
    let info: Matrix2<f64> = fits.iter().map(|f| f.information).sum();
    let weighted: Vector2<f64> = fits.iter().map(|f| f.weighted_residual).sum();
    let info_inv = info.try_inverse()?;
    let mean = info_inv * weighted;
    let mut bias_part = Matrix2::zeros();
    for fit in fits {
        let k = info_inv * fit.bias_sensitivity;
        bias_part += k * estimates[fit.subject].bias_covariance * k.transpose();
    }
    let cov = info_inv + bias_part * fits.len() as f64;
    let offset_chi2 = mean.dot(&(cov.try_inverse()? * mean));
    // A radar whose clock offset is estimated has absorbed any shift: not a witness.
    let witnesses: Vec<&TargetFit> = fits
        .iter()
        .filter(|f| {
            f.own.time_information > 0.0 && !network.radars[f.subject].estimate.estimates_time()
        })
        .collect();
    let at: f64 = witnesses.iter().map(|f| f.own.time_information).sum();
    let shift = (at > 0.0).then(|| {
        let bt: f64 = witnesses.iter().map(|f| f.own.time_weighted_residual).sum();
        let bias_var: f64 = witnesses
            .iter()
            .map(|f| {
                let k = f.own.time_bias_sensitivity / at;
                (k * estimates[f.subject].bias_covariance * k.transpose())[(0, 0)]
            })
            .sum();
        let var = 1.0 / at + bias_var * witnesses.len() as f64;
        (bt / at, 1.0 / var)
    });
    Some(AircraftTest {
        target,
        radars: fits.len(),
        pairs: fits.iter().map(|f| f.own.pairs).sum(),
        offset_chi2,
        shift,
    })
}

/// The feed's time shift that no bias of the radars can explain: each witness radar's
/// along-track information with its own estimated biases profiled out (a Schur
/// complement of its normal equations), summed over the radars, with its sigma. A radar
/// whose clock offset is estimated is no witness (it has absorbed any shift). `None`
/// without a witness.
fn common_shift(network: &Network, fits: &[TargetFit]) -> Option<(f64, f64)> {
    let (mut info, mut weighted) = (0.0_f64, 0.0_f64);
    for r in 0..network.radars.len() {
        let rc = &network.radars[r];
        let mine: Vec<&TargetFit> = fits.iter().filter(|f| f.subject == r).collect();
        if mine.is_empty() || rc.estimate.estimates_time() {
            continue;
        }
        let slots: Vec<usize> = rc.estimate.params().map(Param::slot).collect();
        let k = slots.len();
        let mut h = DMatrix::<f64>::zeros(k, k);
        let (mut c, mut g) = (DVector::<f64>::zeros(k), DVector::<f64>::zeros(k));
        let (mut at, mut bt) = (0.0_f64, 0.0_f64);
        for f in &mine {
            for (i, &si) in slots.iter().enumerate() {
                c[i] += f.own.normal_residual[si];
                g[i] += f.own.time_bias_sensitivity[si];
                for (j, &sj) in slots.iter().enumerate() {
                    h[(i, j)] += f.own.normal[(si, sj)];
                }
            }
            at += f.own.time_information;
            bt += f.own.time_weighted_residual;
        }
        let Some(chol) = h.cholesky() else { continue };
        let hg = chol.solve(&g);
        let a = at - g.dot(&hg);
        if a > 0.0 && a.is_finite() {
            info += a;
            weighted += bt - hg.dot(&c);
        }
    }
    (info > 0.0).then(|| (weighted / info, info.sqrt().recip()))
}

/// Takes `shift_s` off every reference time (a late feed's positions belong earlier).
fn shift_references(obs: &mut Observations, shift_s: f64) {
    for (sample, time) in obs
        .reference
        .samples
        .iter_mut()
        .zip(&mut obs.reference.times)
    {
        sample.time_s -= shift_s;
        *time -= shift_s;
    }
}

/// Removes the references of `targets` (ascending or not) from the observations.
fn drop_references(obs: &mut Observations, targets: &[u32]) {
    let keep: Vec<(u32, crate::alignment::ReferenceSample)> = obs
        .reference
        .by_target
        .iter()
        .filter(|(t, _)| !targets.contains(t))
        .flat_map(|(t, range)| obs.reference.samples[range].iter().map(move |s| (t, *s)))
        .collect();
    obs.reference = crate::alignment::Series::build(keep, f64::NEG_INFINITY);
}
