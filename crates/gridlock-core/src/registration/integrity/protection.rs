//! A bound on what is left: each accepted estimate's protection level, by solution
//! separation as ARAIM bounds a GNSS position.
//!
//! The sources an estimate rests on (each GPS/ADS-B aircraft of its reference pairs,
//! each radar it was registered against) are the single-fault hypotheses. For each, the
//! estimate without that source is computed in one linear step from the estimate's
//! normal equations (Σ Jᵀ S⁻¹ J and Σ Jᵀ S⁻¹ r at the run's biases, every pair counted),
//! and the separation between the two is tested against its covariance (the information
//! the source brought). A fault the test does not see moves the estimate by at most the
//! test's threshold in the separation's sigma, and the estimate without it is
//! fault-free: the protection level is the worst of the fault-free bound and those
//! sums, as the horizontal error of a corrected plot at the radar's farthest range in
//! the run, over every azimuth.
//!
//! Not covered: a fault in the radar's own plots (the radar tests' business), two
//! faulty sources at once, and the errors a radar's reference inherits from further up
//! its chain beyond their covariance.

use nalgebra::{DMatrix, Matrix2, Matrix2x6, Matrix6, Vector2, Vector6};
use serde::Serialize;
use statrs::distribution::{ChiSquared, ContinuousCDF};

use super::references::name_of;
use crate::alignment::Observations;
use crate::domain::params::{BiasVector, Param};
use crate::network::{Mode, Network};
use crate::registration::lsrm::{LinkSide, TargetFit};
use crate::registration::{NetworkSolution, REFERENCE};

/// Probability that a fault-free estimate's error at the edge exceeds its bound.
pub const PROTECTION_FAULT_FREE: f64 = 1e-7;
/// Probability that, one source being faulty and its separation test passing, the
/// estimate without that source misses its bound.
pub const PROTECTION_MISSED: f64 = 1e-3;
/// False alarm probability of the separation tests, over all of an estimate's
/// hypotheses together. An alarm takes its radar out of the run, and a run of a
/// 100-radar network may take something out of a fault-free run at most once in a
/// hundred: 10⁻⁴ an estimate.
pub const SEPARATION_FALSE_ALARM: f64 = 1e-4;
/// The separation is computed from sums over every pair (the gate's outliers too), in
/// one linear step: it is known to within a fraction of the estimate's own sigma, which
/// its covariance carries as this share of the estimate's covariance (a tenth of a
/// sigma). Without it a source that brings almost nothing in some direction would fail
/// on the rounding there.
pub const SEPARATION_FLOOR: f64 = 0.01;
/// The speed a time offset's error is turned into a position error with: faster than
/// civil traffic's ground speed but for the strongest jet streams.
pub const PROTECTION_SPEED_M_S: f64 = 300.0;
/// Azimuths the edge of coverage is sampled at.
const AZIMUTHS: usize = 36;

/// What a protection level could be given for.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, serde::Deserialize, utoipa::ToSchema)]
#[serde(rename_all = "snake_case")]
pub enum ProtectionState {
    /// Every single-fault hypothesis was tested and passed: `level_m` bounds the error.
    Protected,
    /// A source's separation test failed: it disagrees with the others beyond its
    /// noise, and no bound is given (`source` names it).
    Alarm,
    /// Without one source (`source`) the estimate has no solution: a fault there cannot
    /// be seen, and no bound is given (a radar chained on one neighbour).
    Unmonitored,
}

impl ProtectionState {
    pub fn as_str(self) -> &'static str {
        match self {
            ProtectionState::Protected => "protected",
            ProtectionState::Alarm => "alarm",
            ProtectionState::Unmonitored => "unmonitored",
        }
    }
}

impl std::str::FromStr for ProtectionState {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        [
            ProtectionState::Protected,
            ProtectionState::Alarm,
            ProtectionState::Unmonitored,
        ]
        .into_iter()
        .find(|e| e.as_str() == s)
        .ok_or_else(|| format!("unknown protection state {s:?}"))
    }
}

/// An accepted estimate's protection level and the separation tests behind it.
#[derive(Debug, Clone, PartialEq, Serialize, serde::Deserialize, utoipa::ToSchema)]
pub struct ProtectionLevel {
    pub state: ProtectionState,
    /// Bound on the horizontal error of the radar's corrected plots at `range_m`, any
    /// azimuth, metres; `null` unless `protected`.
    pub level_m: Option<f64>,
    /// The fault-free one-sigma horizontal error there (the largest axis of its
    /// ellipse, at the worst azimuth): what the bound is to be read beside.
    pub sigma_m: f64,
    /// The radar's farthest plot range in the run: where the bound holds.
    pub range_m: f64,
    /// Single-fault hypotheses tested: aircraft and radars the estimate rests on.
    pub hypotheses: usize,
    /// The source that sets the level (`null` when the fault-free bound does), or that
    /// raised the alarm, or without which nothing is left: a radar's id, or `aircraft`
    /// and its identity.
    pub source: Option<String>,
    /// The separation test closest to failing (or failed): χ² of the separation and
    /// its limit.
    pub separation_chi2: Option<f64>,
    pub separation_limit: Option<f64>,
}

impl ProtectionLevel {
    /// A protected level not yet computed, over `hypotheses`.
    fn empty(sigma_m: f64, range_m: f64, hypotheses: usize) -> ProtectionLevel {
        ProtectionLevel {
            state: ProtectionState::Protected,
            level_m: None,
            sigma_m,
            range_m,
            hypotheses,
            source: None,
            separation_chi2: None,
            separation_limit: None,
        }
    }
}

/// One source an estimate rests on, as its share of the estimate's normal equations in
/// the six bias slots.
pub(super) struct Source {
    pub name: String,
    pub normal: Matrix6<f64>,
    pub residual: Vector6<f64>,
    /// Radars whose estimates the estimate was registered against, held fixed in its
    /// solve (sequential mode): their errors enter it through these pairs, carried in
    /// its covariance, and leave it with them.
    pub carried: bool,
}

/// What an estimate's hypotheses are made of.
#[derive(Default)]
pub(super) struct Sources {
    /// Each source it was solved with: their sums are its normal equations.
    pub each: Vec<Source>,
    /// Unions of some of them that may fail together, tested as one hypothesis each
    /// where the others still determine the estimate: a radar's links to every other
    /// radar (its plots of the targets no reference checks).
    pub groups: Vec<Source>,
    /// Independent evidence it was not solved with (a chained radar's own GPS/ADS-B
    /// references): where without a source nothing is left, the estimate is tested
    /// against it instead.
    pub monitor: Option<Source>,
    /// Whether it was solved with other radars' estimates held fixed (sequential
    /// mode): what its covariance holds beyond its pairs' information is their errors,
    /// which move the estimate without any one source further.
    pub held: bool,
}

/// The sources radar `r`'s estimate rests on, each a single-fault hypothesis of its
/// protection level: every aircraft of its reference pairs and every radar it was
/// solved with (in sequential mode its reference, or as an anchor its anchored
/// neighbours; in joint mode every radar it shares targets with). An estimate solved
/// with references and at least two radars has those radars as one more hypothesis
/// (a station lying about the targets no reference checks shifts all its links
/// alike); one solved without references is monitored by its own.
pub(super) fn sources_of(
    network: &Network,
    obs: &Observations,
    solution: &NetworkSolution,
    r: usize,
    fits: &[&TargetFit],
    sides: &[LinkSide],
) -> Sources {
    let e = &solution.estimates[r];
    // In joint mode the radars with their own reference pairs in the adjustment say so.
    let (aircraft, radars): (bool, Vec<&str>) = match (solution.mode, e.reference.as_deref()) {
        (Mode::Joint, reference) => (reference == Some(REFERENCE), Vec::new()),
        (Mode::Sequential, Some(REFERENCE)) => (
            true,
            e.anchor_neighbours.iter().map(String::as_str).collect(),
        ),
        (Mode::Sequential, Some(name)) => (false, vec![name]),
        (Mode::Sequential, None) => return Sources::default(),
    };
    let wanted =
        |q: usize| solution.mode == Mode::Joint || radars.contains(&network.radars[q].id.as_str());
    let references = || {
        fits.iter().map(|f| Source {
            name: format!("aircraft {}", name_of(obs, f.target)),
            normal: f.own.normal,
            residual: f.own.normal_residual,
            carried: false,
        })
    };
    let mut each: Vec<Source> = Vec::new();
    if aircraft {
        each.extend(references());
    }
    let mut linked = Vec::new();
    for side in sides.iter().filter(|s| s.radar == r) {
        if wanted(side.partner) {
            linked.push(Source {
                name: network.radars[side.partner].id.clone(),
                normal: side.own.normal,
                residual: held_residual(solution, r, side),
                carried: solution.mode == Mode::Sequential,
            });
        }
    }
    let groups = if aircraft && linked.len() >= 2 && !fits.is_empty() {
        vec![Source {
            name: "its links to other radars".to_string(),
            normal: linked.iter().map(|s| s.normal).sum(),
            residual: linked.iter().map(|s| s.residual).sum(),
            carried: solution.mode == Mode::Sequential,
        }]
    } else {
        Vec::new()
    };
    let monitor = (!aircraft && !fits.is_empty()).then(|| Source {
        name: "its GPS/ADS-B references".to_string(),
        normal: references().map(|s| s.normal).sum(),
        residual: references().map(|s| s.residual).sum(),
        carried: false,
    });
    each.extend(linked);
    Sources {
        each,
        groups,
        monitor,
        held: solution.mode == Mode::Sequential,
    }
}

/// A link side's Σ Jᵀ S⁻¹ r with its partner at the bias radar `r`'s estimate held it
/// at (its `solved_with`), not at the partner's own estimate: the covariance the
/// estimate carries is of the errors it was solved with. An anchor's neighbours, held
/// at their reference-only estimates, are independent; their final estimates lean on
/// each other's (on the 100-radar grid two such neighbours, 2σ off together, set a
/// fault-free anchor's union of links at χ² 44 against 28). With the cross-check's
/// Jacobian a residual moves by +J δ when the partner's bias moves by δ, so the sums
/// move by the partner sensitivity times δ (the other sign set that anchor at χ² 121).
fn held_residual(solution: &NetworkSolution, r: usize, side: &LinkSide) -> Vector6<f64> {
    let held = solution.estimates[r]
        .solved_with
        .iter()
        .find(|h| h.radar == side.partner);
    match held {
        Some(h) => {
            let moved = h.bias - solution.estimates[side.partner].bias;
            let sensitivity = side.partner_sensitivity.fixed_view::<6, 6>(0, 0);
            side.own.normal_residual + sensitivity * moved
        }
        None => side.own.normal_residual,
    }
}

/// The edge: each azimuth's map from a bias error to the corrected plot's east/north
/// error at `range_m` (measured = true + bias, so a range offset estimated too large
/// pulls the plot in), with a time offset's error along the radial or the cross axis,
/// either way.
fn edge_maps(range_m: f64, time: bool) -> Vec<Matrix2x6<f64>> {
    let headings: &[(f64, f64)] = if time {
        &[(1.0, 0.0), (-1.0, 0.0), (0.0, 1.0), (0.0, -1.0)]
    } else {
        &[(0.0, 0.0)]
    };
    let mut maps = Vec::with_capacity(AZIMUTHS * headings.len());
    for k in 0..AZIMUTHS {
        let (s, c) = (std::f64::consts::TAU * k as f64 / AZIMUTHS as f64).sin_cos();
        let radial = Vector2::new(s, c);
        let cross = Vector2::new(c, -s);
        for &(along, across) in headings {
            let mut e = Matrix2x6::zeros();
            e.set_column(Param::RangeOffset.slot(), &-radial);
            e.set_column(Param::AzimuthOffset.slot(), &(-cross * range_m));
            e.set_column(Param::SiteEast.slot(), &Vector2::new(1.0, 0.0));
            e.set_column(Param::SiteNorth.slot(), &Vector2::new(0.0, 1.0));
            e.set_column(Param::RangeGain.slot(), &(-radial * range_m));
            let v = (radial * along + cross * across) * PROTECTION_SPEED_M_S;
            e.set_column(Param::TimeOffset.slot(), &v);
            maps.push(e);
        }
    }
    maps
}

/// The largest horizontal error, at `range_m` and any azimuth, of a radar's corrected
/// plots under the bias error `error` (estimate minus truth, internal units): what a
/// protection level bounds.
pub fn edge_error_m(range_m: f64, error: &BiasVector) -> f64 {
    edge_maps(range_m, error[Param::TimeOffset.slot()] != 0.0)
        .iter()
        .map(|e| (e * error).norm())
        .fold(0.0, f64::max)
}

/// Largest eigenvalue of a 2×2 symmetric matrix.
fn largest(m: &Matrix2<f64>) -> f64 {
    let (a, b, d) = (m[(0, 0)], 0.5 * (m[(0, 1)] + m[(1, 0)]), m[(1, 1)]);
    let half = 0.5 * (a + d);
    (half + (0.25 * (a - d).powi(2) + b * b).sqrt()).max(0.0)
}

/// Worst over the edge of the largest axis of `cov` mapped there, metres.
fn worst_sigma(maps: &[Matrix2x6<f64>], cov: &Matrix6<f64>) -> f64 {
    maps.iter()
        .map(|e| largest(&(e * cov * e.transpose())).sqrt())
        .fold(0.0, f64::max)
}

/// The normal equations' scale: √ of their diagonal on the estimated slots (1
/// elsewhere), what makes conditioning and rank tests independent of units (an
/// azimuth's information is a range's times R²).
fn scales(normal: &Matrix6<f64>, slots: &[usize]) -> Vector6<f64> {
    Vector6::from_fn(|i, _| {
        let d = normal[(i, i)];
        if slots.contains(&i) && d > 0.0 {
            d.sqrt()
        } else {
            1.0
        }
    })
}

/// `m` restricted to `slots`, inverted and put back in the six slots (zero elsewhere);
/// `None` when it is singular there. `scale` is the full normal equations'.
fn inverse_on(m: &Matrix6<f64>, slots: &[usize], scale: &Vector6<f64>) -> Option<Matrix6<f64>> {
    let k = slots.len();
    let sub = DMatrix::from_fn(k, k, |i, j| {
        m[(slots[i], slots[j])] / (scale[slots[i]] * scale[slots[j]])
    });
    // Singular in all but rounding, against the whole estimate's information (whose
    // scaled diagonal is 1): a source whose removal leaves a direction without
    // information cannot be separated from the others.
    let lo = sub
        .clone()
        .symmetric_eigen()
        .eigenvalues
        .iter()
        .copied()
        .fold(f64::INFINITY, f64::min);
    if lo.is_nan() || lo <= 1e-9 {
        return None;
    }
    let inv = sub.cholesky()?.inverse();
    let mut out = Matrix6::zeros();
    for (i, &si) in slots.iter().enumerate() {
        for (j, &sj) in slots.iter().enumerate() {
            out[(si, sj)] = inv[(i, j)] / (scale[si] * scale[sj]);
        }
    }
    Some(out)
}

/// χ² of `sep` against `cov` on the directions `cov` has (pseudo-inverse, in the
/// normal equations' `scale`), with their count.
fn separation_chi2(cov: &Matrix6<f64>, sep: &Vector6<f64>, scale: &Vector6<f64>) -> (f64, usize) {
    let scaled = Matrix6::from_fn(|i, j| 0.5 * (cov[(i, j)] + cov[(j, i)]) * scale[i] * scale[j]);
    let sep = sep.component_mul(scale);
    let eig = scaled.symmetric_eigen();
    let hi = eig.eigenvalues.iter().copied().fold(0.0, f64::max);
    let mut chi2 = 0.0;
    let mut dof = 0;
    for (i, &l) in eig.eigenvalues.iter().enumerate() {
        if hi > 0.0 && l > 1e-9 * hi {
            let p = eig.eigenvectors.column(i).dot(&sep);
            chi2 += p * p / l;
            dof += 1;
        }
    }
    (chi2, dof)
}

/// The χ² limit of a test with `dof` degrees of freedom at false alarm `p`.
fn chi2_limit(dof: usize, p: f64) -> f64 {
    ChiSquared::new(dof as f64).map_or(f64::INFINITY, |d| d.inverse_cdf(1.0 - p))
}

/// One hypothesis' test.
struct Test<'a> {
    source: &'a Source,
    /// The estimate without the source, less the estimate, and its covariance.
    separation: Vector6<f64>,
    separation_cov: Matrix6<f64>,
    /// The covariance of the estimate without it.
    subset_cov: Matrix6<f64>,
    /// Whether it bounds the level: a union's or the monitor's test detects a radar's
    /// own fault, which the level does not cover.
    bounds: bool,
}

/// The protection level of an estimate with covariance `covariance` (internal units),
/// fit `scale` (its χ²/dof, at least 1) and `estimated` parameters, resting on
/// `sources`, for plots out to `range_m`.
pub(super) fn protection(
    estimated: &[Param],
    covariance: &Matrix6<f64>,
    scale: f64,
    all: &Sources,
    range_m: f64,
) -> Option<ProtectionLevel> {
    let slots: Vec<usize> = estimated.iter().map(|p| p.slot()).collect();
    let (sources, monitor) = (&all.each, all.monitor.as_ref());
    if slots.is_empty() || sources.is_empty() || range_m.is_nan() || range_m <= 0.0 {
        return None;
    }
    let maps = edge_maps(range_m, estimated.contains(&Param::TimeOffset));
    let normal: Matrix6<f64> = sources.iter().map(|s| s.normal).sum();
    let residual: Vector6<f64> = sources.iter().map(|s| s.residual).sum();
    let scale_n = scales(&normal, &slots);
    let normal_inv = inverse_on(&normal, &slots, &scale_n)?;
    let sigma_m = worst_sigma(&maps, covariance);
    // What the estimate's covariance holds beyond its own pairs' information: the
    // errors of the radars it was registered against, carried in (sequential mode). The
    // estimate without such a radar is free of that radar's share: their separation
    // carries it (all of it, to be safe, where several radars share it). Without it,
    // fault-free anchors calibrated with neighbours as precise as themselves alarmed in
    // 4 of 40 continental runs.
    let carried = carried(covariance, &normal_inv, scale, &scale_n);
    // The published estimate against the one-step solution on every pair (the gate's
    // outliers too): a known shift, added to every bound.
    let all_step = normal_inv * residual;
    let gate_m = maps
        .iter()
        .map(|e| (e * all_step).norm())
        .fold(0.0, f64::max);
    let mut tests: Vec<Test> = Vec::new();
    let monitored = monitor.and_then(|m| {
        let (step, monitor_cov) = monitored(m, &slots, &scale_n, scale)?;
        let cov = monitor_cov + covariance * (1.0 + SEPARATION_FLOOR);
        Some((m, step, cov, monitor_cov))
    });
    let mut monitor_used = false;
    let groups = all.groups.iter().map(|g| (g, true));
    for (source, grouped) in sources.iter().map(|s| (s, false)).chain(groups) {
        match inverse_on(&(normal - source.normal), &slots, &scale_n) {
            Some(without_inv) => {
                let mut cov = (without_inv - normal_inv) * scale + covariance * SEPARATION_FLOOR;
                if source.carried {
                    cov += carried;
                }
                // The estimate without one source rests more on the others, the radars
                // it was registered against too: their errors move it by (N − N_k)⁻¹ N_k
                // times what they move the estimate by. Without this, an anchor whose
                // neighbour (or one ADS-B aircraft) brought much of its information
                // alarmed on fault-free data (the 100-radar grid). A union of every
                // radar leaves none carried.
                if all.held && !grouped {
                    let lever = without_inv * source.normal;
                    cov += lever * carried * lever.transpose();
                }
                let separation = without_inv * (residual - source.residual) - all_step;
                tests.push(Test {
                    source,
                    separation,
                    separation_cov: cov,
                    subset_cov: covariance + cov,
                    bounds: !grouped,
                });
            }
            // A union the others cannot do without is not a hypothesis the estimate
            // can be tested on (a radar's own plots: its tests' business).
            None if grouped => {}
            // Nothing left without it: the monitor's own solution is the subset,
            // independent of the estimate (their covariances add).
            None => match monitored {
                Some((_, step, cov, monitor_cov)) => {
                    monitor_used = true;
                    tests.push(Test {
                        source,
                        separation: step,
                        separation_cov: cov,
                        subset_cov: monitor_cov,
                        bounds: true,
                    });
                }
                None => {
                    let mut level = ProtectionLevel::empty(sigma_m, range_m, sources.len());
                    level.state = ProtectionState::Unmonitored;
                    level.source = Some(source.name.clone());
                    return Some(level);
                }
            },
        }
    }
    // Otherwise the monitor is one more test of the estimate as a whole.
    if let Some((m, step, cov, monitor_cov)) = monitored.filter(|_| !monitor_used) {
        tests.push(Test {
            source: m,
            separation: step,
            separation_cov: cov,
            subset_cov: monitor_cov,
            bounds: false,
        });
    }
    Some(level_of(&tests, &maps, &scale_n, sigma_m, range_m, gate_m))
}

/// The level the tests give: an alarm naming the source whose test fails (the one
/// closest to failing), or the largest bound over the hypotheses (at least the
/// fault-free bound), plus the gate's known shift `gate_m`.
fn level_of(
    tests: &[Test],
    maps: &[Matrix2x6<f64>],
    scale_n: &Vector6<f64>,
    sigma_m: f64,
    range_m: f64,
    gate_m: f64,
) -> ProtectionLevel {
    let fault_free_m = (-2.0 * PROTECTION_FAULT_FREE.ln()).sqrt() * sigma_m;
    let k_missed = (-2.0 * PROTECTION_MISSED.ln()).sqrt();
    let p_alarm = SEPARATION_FALSE_ALARM / tests.len().max(1) as f64;
    let mut level = ProtectionLevel::empty(sigma_m, range_m, tests.len());
    // The test closest to failing, and the hypothesis that sets the level.
    let mut closest: Option<(f64, &Source, f64, f64)> = None;
    let mut worst: Option<(f64, &Source)> = None;
    for t in tests {
        let (chi2, dof) = separation_chi2(&t.separation_cov, &t.separation, scale_n);
        let limit = chi2_limit(dof.max(1), p_alarm);
        if t.bounds {
            let level_m = bound(
                maps,
                &t.separation_cov,
                &t.subset_cov,
                dof,
                p_alarm,
                k_missed,
            );
            if worst.is_none_or(|(l, _)| level_m > l) {
                worst = Some((level_m, t.source));
            }
        }
        let source = t.source;
        let ratio = chi2 / limit;
        if closest.is_none_or(|(r, ..)| ratio > r) {
            closest = Some((ratio, source, chi2, limit));
        }
    }
    if let Some((ratio, source, chi2, limit)) = closest {
        level.separation_chi2 = Some(chi2);
        level.separation_limit = Some(limit);
        if ratio > 1.0 {
            level.state = ProtectionState::Alarm;
            level.source = Some(source.name.clone());
            return level;
        }
    }
    let (level_m, source) = match worst {
        Some((l, s)) if l > fault_free_m => (l, Some(s.name.clone())),
        _ => (fault_free_m, None),
    };
    level.level_m = Some(level_m + gate_m);
    level.source = source;
    level
}

/// The positive part of `covariance` less the information-only `normal_inv · scale`
/// (eigenvalues clamped at zero in the normal equations' `scale_n`, so that units do not
/// decide what is negative).
fn carried(
    covariance: &Matrix6<f64>,
    normal_inv: &Matrix6<f64>,
    scale: f64,
    scale_n: &Vector6<f64>,
) -> Matrix6<f64> {
    let s = Matrix6::from_diagonal(scale_n);
    let scaled = s * (covariance - normal_inv * scale) * s;
    let eigen = (0.5 * (scaled + scaled.transpose())).symmetric_eigen();
    let clamped = eigen.eigenvalues.map(|v| v.max(0.0));
    let positive =
        eigen.eigenvectors * Matrix6::from_diagonal(&clamped) * eigen.eigenvectors.transpose();
    let unscale = Matrix6::from_diagonal(&scale_n.map(|v| 1.0 / v));
    unscale * positive * unscale
}

/// The monitor's own solution, one step from the estimate, and its covariance (scaled
/// by the estimate's fit), on the estimate's slots; `None` where it does not determine
/// them all.
fn monitored(
    monitor: &Source,
    slots: &[usize],
    scale_n: &Vector6<f64>,
    scale: f64,
) -> Option<(Vector6<f64>, Matrix6<f64>)> {
    let inv = inverse_on(&monitor.normal, slots, scale_n)?;
    Some((inv * monitor.residual, inv * scale))
}

/// One hypothesis' bound at the edge: the separation its test lets through, plus the
/// fault-free bound of the estimate without the source (`subset_cov`).
fn bound(
    maps: &[Matrix2x6<f64>],
    separation_cov: &Matrix6<f64>,
    subset_cov: &Matrix6<f64>,
    dof: usize,
    p_alarm: f64,
    k_missed: f64,
) -> f64 {
    if dof == 0 {
        return 0.0;
    }
    let t = chi2_limit(dof, p_alarm).sqrt();
    maps.iter()
        .map(|e| {
            let et = e.transpose();
            t * largest(&(e * separation_cov * et)).sqrt()
                + k_missed * largest(&(e * subset_cov * et)).sqrt()
        })
        .fold(0.0, f64::max)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A site-only estimate from `n` equal sources (each an isotropic σ² = 1 m²
    /// measurement of the site): the bound grows as sources are fewer, one source is
    /// unmonitored, and a source that disagrees raises the alarm and is named.
    fn sources(n: usize, offset_of_last: f64) -> Vec<Source> {
        (0..n)
            .map(|i| {
                let mut normal = Matrix6::zeros();
                normal[(2, 2)] = 1.0;
                normal[(3, 3)] = 1.0;
                // At the estimate (the mean), each source's residual is its offset
                // from it.
                let mut residual = Vector6::zeros();
                let mean = offset_of_last / n as f64;
                residual[2] = if i + 1 == n {
                    offset_of_last - mean
                } else {
                    -mean
                };
                Source {
                    name: format!("S{i}"),
                    normal,
                    residual,
                    carried: false,
                }
            })
            .collect()
    }

    fn each(each: Vec<Source>) -> Sources {
        Sources {
            each,
            ..Sources::default()
        }
    }

    fn site_covariance(n: usize) -> Matrix6<f64> {
        let mut c = Matrix6::zeros();
        c[(2, 2)] = 1.0 / n as f64;
        c[(3, 3)] = 1.0 / n as f64;
        c
    }

    /// The protection level of the site estimate from `n` equal sources, the last one
    /// `offset` m off.
    fn site_level(n: usize, offset: f64) -> ProtectionLevel {
        let site = [Param::SiteEast, Param::SiteNorth];
        protection(
            &site,
            &site_covariance(n),
            1.0,
            &each(sources(n, offset)),
            100e3,
        )
        .unwrap()
    }

    #[test]
    fn the_bound_covers_the_fault_free_sigma_and_names_what_fails() {
        let p = site_level(4, 0.0);
        assert_eq!(p.state, ProtectionState::Protected);
        assert!((p.sigma_m - 0.5).abs() < 1e-9, "{p:?}");
        let level = p.level_m.unwrap();
        // Above the fault-free bound (5.7 σ), below what one bad source could do
        // unseen plus a missed detection (a few σ of each).
        assert!(level > 5.6 * 0.5 && level < 10.0, "{p:?}");
        let more = site_level(16, 0.0);
        assert!(more.level_m.unwrap() < level);
        // One source: without it nothing is left.
        let one = site_level(1, 0.0);
        assert_eq!(one.state, ProtectionState::Unmonitored);
        assert_eq!(one.level_m, None);
        // A source 10 m off (10 σ of one source) is seen.
        let bad = site_level(4, 10.0);
        assert_eq!(bad.state, ProtectionState::Alarm);
        assert_eq!(bad.source.as_deref(), Some("S3"));
        assert!(bad.separation_chi2.unwrap() > bad.separation_limit.unwrap());
        // 1 m off (1 σ): passes, and the level still holds.
        let fine = site_level(4, 1.0);
        assert_eq!(fine.state, ProtectionState::Protected);
        for s in ["protected", "alarm", "unmonitored"] {
            assert_eq!(s.parse::<ProtectionState>().unwrap().as_str(), s);
        }
    }

    /// A site measurement with σ² = 1 m² on each axis, `offset` m east of the estimate.
    fn measurement(name: &str, offset: f64) -> Source {
        let mut normal = Matrix6::zeros();
        normal[(2, 2)] = 1.0;
        normal[(3, 3)] = 1.0;
        let mut residual = Vector6::zeros();
        residual[2] = offset;
        Source {
            name: name.into(),
            normal,
            residual,
            carried: false,
        }
    }

    /// A single source is checked by the monitor it was not solved with: agreeing, the
    /// level holds over the monitor's own solution; 10 σ off, the alarm names the
    /// source. Two sources off together pass one by one and fail as their union.
    #[test]
    fn a_monitor_checks_a_lone_source_and_a_union_fails_together() {
        let site = [Param::SiteEast, Param::SiteNorth];
        let alone = |offset: f64| Sources {
            each: vec![measurement("C", 0.0)],
            monitor: Some(measurement("references", offset)),
            ..Sources::default()
        };
        let p = protection(&site, &site_covariance(1), 1.0, &alone(0.5), 100e3).unwrap();
        assert_eq!(p.state, ProtectionState::Protected, "{p:?}");
        assert!(p.level_m.unwrap() > 5.6, "{p:?}");
        let bad = protection(&site, &site_covariance(1), 1.0, &alone(10.0), 100e3).unwrap();
        assert_eq!(bad.state, ProtectionState::Alarm);
        assert_eq!(bad.source.as_deref(), Some("C"));
        // Values −3, −3, +3, +3 about their mean: each alone passes, the last two
        // together do not.
        let each: Vec<Source> = [-3.0, -3.0, 3.0, 3.0]
            .iter()
            .enumerate()
            .map(|(i, v)| measurement(&format!("S{i}"), *v))
            .collect();
        let union = measurement("S2 and S3", 6.0);
        let without_union = Sources {
            each,
            ..Sources::default()
        };
        let p = protection(&site, &site_covariance(4), 1.0, &without_union, 100e3).unwrap();
        assert_eq!(p.state, ProtectionState::Protected, "{p:?}");
        let with_union = Sources {
            groups: vec![union],
            ..without_union
        };
        let p = protection(&site, &site_covariance(4), 1.0, &with_union, 100e3).unwrap();
        assert_eq!(p.state, ProtectionState::Alarm, "{p:?}");
        assert_eq!(p.source.as_deref(), Some("S2 and S3"));
        assert_eq!(p.hypotheses, 5);
    }

    /// The edge map turns an azimuth error into R·δα across the beam and a site error
    /// into itself.
    #[test]
    fn the_edge_maps_are_the_corrected_plot_errors() {
        let maps = edge_maps(100e3, false);
        let mut c = Matrix6::zeros();
        c[(1, 1)] = 1e-8; // 0.1 mrad
        assert!((worst_sigma(&maps, &c) - 10.0).abs() < 1e-6);
        let mut site = Matrix6::zeros();
        site[(2, 2)] = 4.0;
        assert!((worst_sigma(&maps, &site) - 2.0).abs() < 1e-9);
        assert_eq!(edge_maps(1.0, true).len(), 4 * AZIMUTHS);
    }
}
