//! A radar's plots against its partners', target by target: each link's mean residual
//! on a target both sides see, tested against its covariance (noise and both sides'
//! bias uncertainty). A station that lies about some targets, or whose data is not one
//! sensor's, fails on those targets while a bias absorbs the rest: its residuals are
//! not the noise model's, but bimodal by target.

use std::collections::BTreeMap;

use nalgebra::Matrix2;

use crate::alignment::Observations;
use crate::network::{Mode, Network};
use crate::registration::lsrm::{CrossFit, Link, LinkSide, Problem, Source, TargetFit};
use crate::registration::{NetworkSolution, RadarEstimate};

/// A link's mean residual on one target is tested as χ² with 2 degrees of freedom:
/// beyond this (10⁻⁴ a target) it fails. One target failing makes no radar
/// inconsistent ([`super::MIN_DISPUTED`]), so the limit can be lower than an aircraft's.
pub const TARGET_LIMIT: f64 = 18.4;

/// Pairs two radars need on a target to be tested on it.
pub(super) const MIN_TARGET_PAIRS: usize = 10;

/// Per radar, the targets of the links its estimate rests on, and those on which the
/// link's mean residual fails its test; and every link's normal equations.
pub(super) struct CrossCheck {
    pub(super) tested: Vec<usize>,
    pub(super) disputed: Vec<usize>,
    pub(super) sides: Vec<LinkSide>,
}

/// The partners a radar is tested against: in sequential mode its reference and
/// anchored neighbours, in joint mode (`None`) every radar it shares targets with; in
/// both the GPS/ADS-B references (witness `n`) of the aircraft it sees, which stand
/// apart from any chain.
pub(super) fn partners(estimates: &[RadarEstimate], r: usize, n: usize) -> Option<Vec<usize>> {
    let e = &estimates[r];
    let index = |name: &str| estimates.iter().position(|x| x.radar == name);
    match e.reference.as_deref() {
        None => None,
        Some(crate::registration::REFERENCE) => {
            let mut p: Vec<usize> = e
                .anchor_neighbours
                .iter()
                .filter_map(|x| index(x))
                .collect();
            p.push(n);
            Some(p)
        }
        Some(name) => index(name).map(|q| vec![q, n]),
    }
}

/// Each tested radar's links, target by target, at the run's estimates: the mean
/// residual of the pairs two radars (or a radar and an aircraft's GPS/ADS-B references)
/// have on one target, tested against its covariance. A station that lies about some
/// targets, or whose data is not one sensor's, fails on those targets while a bias
/// absorbs the rest: its residuals are not the noise model's, but bimodal by target.
pub(super) fn cross_check(
    network: &Network,
    obs: &Observations,
    solution: &NetworkSolution,
    references: &[TargetFit],
    had_references: bool,
    tested: impl Fn(&RadarEstimate) -> bool,
    epoch_s: f64,
) -> CrossCheck {
    let estimates = &solution.estimates;
    let n = network.radars.len();
    let mut check = CrossCheck {
        tested: vec![0; n],
        disputed: vec![0; n],
        sides: Vec::new(),
    };
    // In a network that never had references the master's own bias is uncorrected: its
    // partners' residuals are not the noise model's target by target, so they are not
    // held against each other. (Where the references' screening withdrew them, a radar
    // may be the cause: the radars are tested in the relative datum then.)
    let absolute = |r: usize| estimates[r].datum == Some(crate::domain::params::Datum::Absolute);
    let radars: Vec<usize> = (0..n)
        .filter(|&r| {
            tested(&estimates[r]) && (had_references || absolute(r)) && !obs.radars[r].is_empty()
        })
        .collect();
    // The pairs a test or a protection level reads: in joint mode every pair (an
    // estimate rests on all its links), in sequential mode each radar with its partners
    // (the other pairs of a national network would cost more than its registration).
    let partner_lists: Vec<Option<Vec<usize>>> =
        (0..n).map(|r| partners(estimates, r, n)).collect();
    let wanted = |a: usize, b: usize| {
        let has = |x: usize, y: usize| partner_lists[x].as_ref().is_none_or(|p| p.contains(&y));
        solution.mode == Mode::Joint || has(a, b) || has(b, a)
    };
    let mut links = Vec::new();
    for (i, &a) in radars.iter().enumerate() {
        for &b in &radars[i + 1..] {
            if wanted(a, b)
                && obs.radars[a]
                    .by_target
                    .common(&obs.radars[b].by_target)
                    .next()
                    .is_some()
            {
                links.push(Link {
                    subject: a,
                    reference: Source::Radar(b),
                });
            }
        }
    }
    // Per unordered pair of witnesses (the references as `n`): each target's verdict.
    let mut verdicts: BTreeMap<(usize, usize), Vec<bool>> = BTreeMap::new();
    for fit in references
        .iter()
        .filter(|f| f.own.pairs >= MIN_TARGET_PAIRS && absolute(f.subject))
    {
        if let Some(chi2) = reference_disagreement(&estimates[fit.subject], fit) {
            verdicts
                .entry((fit.subject, n))
                .or_default()
                .push(chi2 > TARGET_LIMIT);
        }
    }
    let params: Vec<_> = estimates.iter().map(|e| e.bias).collect();
    let problem = Problem::new(network, obs, links, &[], network.registration.weighting);
    let fits = problem.cross_fits(&params, epoch_s);
    check.sides = fits.sides;
    for fit in fits.targets {
        if fit.pairs < MIN_TARGET_PAIRS {
            continue;
        }
        if let Some(chi2) = disagreement(estimates, &fit) {
            verdicts
                .entry((fit.subject, fit.reference))
                .or_default()
                .push(chi2 > TARGET_LIMIT);
        }
    }
    for &r in &radars {
        let chosen = &partner_lists[r];
        for (&(a, b), v) in &verdicts {
            let other = match (a == r, b == r) {
                (true, _) => b,
                (_, true) => a,
                _ => continue,
            };
            if chosen.as_ref().is_some_and(|p| !p.contains(&other)) {
                continue;
            }
            check.tested[r] += v.len();
            check.disputed[r] += v.iter().filter(|f| **f).count();
        }
    }
    check
}

/// χ² (2 degrees of freedom) of a radar's mean residual against one aircraft's
/// references: the pairs' noise, scaled by its fit's χ²/dof, plus its bias uncertainty.
pub(super) fn reference_disagreement(estimate: &RadarEstimate, fit: &TargetFit) -> Option<f64> {
    let info_inv = fit.information.try_inverse()?;
    let mean = info_inv * fit.weighted_residual;
    let scale = estimate.chi2_per_dof.unwrap_or(1.0).max(1.0);
    let k = info_inv * fit.bias_sensitivity;
    let cov = info_inv * scale + k * estimate.bias_covariance * k.transpose();
    Some(mean.dot(&(cov.try_inverse()? * mean)))
}

/// χ² (2 degrees of freedom) of two radars' mean residual on one target: the pairs'
/// noise, scaled by the worse of their fits' χ²/dof, plus both radars' bias uncertainty
/// bounded for any correlation between them (twice the sum).
pub(super) fn disagreement(estimates: &[RadarEstimate], fit: &CrossFit) -> Option<f64> {
    let info_inv = fit.information.try_inverse()?;
    let mean = info_inv * fit.weighted_residual;
    let (s, r) = (&estimates[fit.subject], &estimates[fit.reference]);
    let scale = [s, r]
        .iter()
        .map(|e| e.chi2_per_dof.unwrap_or(1.0))
        .fold(1.0, f64::max);
    let ks = info_inv * fit.subject_sensitivity;
    let kr = info_inv * fit.reference_sensitivity;
    let bias: Matrix2<f64> =
        ks * s.bias_covariance * ks.transpose() + kr * r.bias_covariance * kr.transpose();
    let cov = info_inv * scale + bias * 2.0;
    Some(mean.dot(&(cov.try_inverse()? * mean)))
}
