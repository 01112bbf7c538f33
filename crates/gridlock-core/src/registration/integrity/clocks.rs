//! The radars' clocks. A clock that drifts stamps its plots later and later (or
//! earlier) than the positions' true time, so its residuals against the GPS/ADS-B
//! references, and against its partners' tracks, lie along each aircraft's track, in
//! proportion to the aircraft's speed and growing with time. The radar's own biases and
//! a constant shift are profiled out of its pairs (a constant clock offset is the time
//! offset's business, and with site and azimuth it cannot mimic a shift that grows); the
//! rate that is left is tested against its sigma.

use nalgebra::{DMatrix, DVector};

use crate::domain::params::Param;
use crate::network::Network;
use crate::registration::RadarEstimate;
use crate::registration::lsrm::{LinkSide, SubjectSums, TargetFit};

/// A clock drift this many sigmas from zero fails (a false alarm probability of
/// 6·10⁻⁵ a radar and run: 0.6 % of runs of a 100-radar network). A drift moves a
/// radar's estimate by about as many of its sigmas as it is sigmas from zero, so the
/// limit is no higher.
pub const DRIFT_Z: f64 = 4.0;
/// …when it is at least this large, in seconds an hour: over a half-hour window a
/// smaller drift moves a plot by a few metres along its track.
pub const DRIFT_MIN_S_PER_H: f64 = 0.2;
/// A radar taken out by another test is named for its clock when its drift is this
/// many sigmas from zero (and at least [`DRIFT_MIN_S_PER_H`]): a drift too small to fail
/// on its own shows as disputed targets or a protection alarm first. Who is taken out
/// does not change; an honest radar taken out beside a faulty one is misnamed in 0.3 %
/// of cases.
pub const DRIFT_SUSPECT_Z: f64 = 3.0;
/// A radar's links' pairs join its references' in the drift's test where the drift
/// each gives alone differs by at most this many sigmas of the difference.
pub const DRIFT_AGREE_Z: f64 = 3.0;
/// Where at least this many radars have links, their links' drift sigmas are scaled
/// by the spread of their drifts in sigmas (robust: the median |z| over 0.674, at least
/// 1): the pair model leaves out what makes neighbouring pairs of a link err together
/// (the 100-radar grid's link drifts spread 1.28 sigmas, its references' 1.02).
pub const MIN_SPREAD_RADARS: usize = 20;
/// The median of |z| for a standard normal z.
const MEDIAN_ABS_Z: f64 = 0.6745;

/// What one radar's clock is tested on: its reference pairs and its links' sides.
pub(super) struct Evidence<'a> {
    pub references: Vec<&'a TargetFit>,
    pub sides: Vec<&'a LinkSide>,
}

/// Each radar's clock drift (s/h) and its sigma against the GPS/ADS-B time (`None`
/// without enough reference pairs): from its reference pairs and its links' pairs where
/// what its references say of the drift and what its links say agree within
/// [`DRIFT_AGREE_Z`] sigmas of their difference, from its references alone otherwise;
/// and of that and the same with any one partner's link left out, the one fewest sigmas
/// from zero. A drift shows against every source alike; a station that lies about some
/// targets shifts its own and its partners' tracks in ways that read as a drift on
/// their links, never on the GPS/ADS-B time, and no one partner can make a radar drift.
pub(super) fn drifts(
    network: &Network,
    estimates: &[RadarEstimate],
    evidence: &[Option<Evidence>],
) -> Vec<Option<(f64, f64)>> {
    // Per radar: its references' drift, and its links' with all of them and with each
    // left out.
    type Parts = (Option<(f64, f64)>, Vec<(f64, f64)>);
    let parts: Vec<Option<Parts>> = evidence
        .iter()
        .enumerate()
        .map(|(r, e)| {
            let e = e.as_ref()?;
            let own: Vec<&SubjectSums> = e.references.iter().map(|f| &f.own).collect();
            let pairs: usize = own.iter().map(|f| f.pairs).sum();
            (pairs >= network.registration.min_pairs.max(1)).then(|| {
                let without = |left: usize| -> Vec<&LinkSide> {
                    (0..e.sides.len())
                        .filter(|&i| i != left)
                        .map(|i| e.sides[i])
                        .collect()
                };
                let links = std::iter::once(e.sides.clone())
                    .chain((0..e.sides.len()).map(without))
                    .filter_map(|sides| drift_fit(network, estimates, r, &[], &sides))
                    .collect();
                (drift_fit(network, estimates, r, &own, &[]), links)
            })
        })
        .collect();
    let spread = spread(parts.iter().flatten().filter_map(|p| p.1.first().copied()));
    parts
        .into_iter()
        .map(|p| {
            let (alone, links) = p?;
            Some(combined(alone?, &links, spread))
        })
        .collect()
}

/// The references' drift `alone` with each of the links' drifts (all links, then all
/// but one partner's), their sigmas scaled by `spread`: where the two agree, combined by
/// their weights (different pairs), otherwise `alone`; of those, the one fewest sigmas
/// from zero.
fn combined(alone: (f64, f64), links: &[(f64, f64)], spread: f64) -> (f64, f64) {
    let z = |d: &(f64, f64)| d.0.abs() / d.1;
    links
        .iter()
        .map(|&(drift, sigma)| {
            let sigma = sigma * spread;
            if (alone.0 - drift).abs() > DRIFT_AGREE_Z * alone.1.hypot(sigma) {
                return alone;
            }
            let (wa, wl) = (alone.1.powi(-2), sigma.powi(-2));
            (
                (alone.0 * wa + drift * wl) / (wa + wl),
                (wa + wl).powf(-0.5),
            )
        })
        .min_by(|a, b| z(a).total_cmp(&z(b)))
        .unwrap_or(alone)
}

/// The scale of the links' drift sigmas: their drifts' spread in sigmas, robustly.
fn spread(links: impl Iterator<Item = (f64, f64)>) -> f64 {
    let mut z: Vec<f64> = links.map(|(d, s)| (d / s).abs()).collect();
    if z.len() < MIN_SPREAD_RADARS {
        return 1.0;
    }
    z.sort_by(f64::total_cmp);
    (z[z.len() / 2] / MEDIAN_ABS_Z).max(1.0)
}

/// The drift regression: the residuals regressed on the radar's estimated biases (its
/// time offset aside), a constant along-track shift and a shift growing with time, the
/// last read off. A clock that gains stamps a plot late by d, whose residual against
/// the reference (or a partner's track) is then −v·d, and a partner's track late, +v·d
/// (each side's v carries that sign). The sigma is scaled by the regression's own
/// χ²/dof (at least 1) and carries the partners' bias uncertainty; their clocks are
/// taken as right (a partner's drift shows more strongly on that partner, which goes
/// first).
fn drift_fit(
    network: &Network,
    estimates: &[RadarEstimate],
    r: usize,
    references: &[&SubjectSums],
    sides: &[&LinkSide],
) -> Option<(f64, f64)> {
    let slots: Vec<usize> = network.radars[r]
        .estimate
        .params()
        .filter(|p| *p != Param::TimeOffset)
        .map(Param::slot)
        .collect();
    let rate = slots.len() + 1;
    let n = slots.len() + 2;
    let mut h = DMatrix::<f64>::zeros(n, n);
    let mut g = DVector::<f64>::zeros(n);
    let (mut pairs, mut chi2) = (0, 0.0);
    for f in references
        .iter()
        .copied()
        .chain(sides.iter().map(|s| &s.own))
    {
        add_clock_sums(&mut h, &mut g, f, &slots, rate);
        pairs += f.pairs;
        chi2 += f.chi2;
    }
    for i in 0..n {
        for j in 0..i {
            h[(i, j)] = h[(j, i)];
        }
    }
    let chol = h.cholesky()?;
    let x = chol.solve(&g);
    // Scaled by what the regression leaves unexplained, not by the estimate's fit: a
    // drift spoils that fit, and scaled by it would hide itself (a 3 s/h drift's sigma
    // came out 0.7 s/h).
    let left = chi2 - g.dot(&x);
    let dof = (2 * pairs).saturating_sub(n).max(1) as f64;
    let scale = (left / dof).max(1.0);
    let inverse = chol.inverse();
    let mut variance = inverse[(rate, rate)] * scale;
    // The rows of a partner's sensitivity the regression has: the slots, shift, drift.
    let rows: Vec<usize> = slots.iter().copied().chain([6, 7]).collect();
    // The partners' estimates may be correlated (a chain shares its anchor's errors):
    // their parts are bounded for any correlation, (Σ σᵢ)².
    let u = inverse.row(rate);
    let partners: f64 = sides
        .iter()
        .map(|side| {
            let k = DMatrix::<f64>::from_fn(n, 6, |i, c| side.partner_sensitivity[(rows[i], c)]);
            let partner = DMatrix::<f64>::from_fn(6, 6, |a, b| {
                estimates[side.partner].bias_covariance[(a, b)]
            });
            let w = u * k;
            (&w * partner * w.transpose())[(0, 0)].max(0.0).sqrt()
        })
        .sum();
    variance += partners * partners;
    (variance > 0.0 && variance.is_finite() && x[rate].is_finite())
        .then(|| (-x[rate], variance.sqrt()))
}

/// Adds one source's sums to a clock regression: the radar's `slots`, the shift right
/// after them, and the source's drift in column `rate`.
fn add_clock_sums(
    h: &mut DMatrix<f64>,
    g: &mut DVector<f64>,
    f: &SubjectSums,
    slots: &[usize],
    rate: usize,
) {
    let shift = slots.len();
    for (i, &si) in slots.iter().enumerate() {
        g[i] += f.normal_residual[si];
        for (j, &sj) in slots.iter().enumerate() {
            h[(i, j)] += f.normal[(si, sj)];
        }
        h[(i, shift)] += f.time_bias_sensitivity[si];
        h[(i, rate)] += f.drift_bias_sensitivity[si];
    }
    h[(shift, shift)] += f.time_information;
    h[(shift, rate)] += f.drift_cross;
    h[(rate, rate)] += f.drift_information;
    g[shift] += f.time_weighted_residual;
    g[rate] += f.drift_weighted_residual;
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Links that agree with the references strengthen the test; links that disagree
    /// leave the references alone; one partner's link alone cannot make a drift.
    #[test]
    fn links_join_the_references_only_where_they_agree_and_not_through_one_partner() {
        let alone = (0.5, 0.2);
        // Agreeing: the weights combine, the sigma shrinks below both.
        let (d, s) = combined(alone, &[(0.45, 0.1)], 1.0);
        assert!((d - 0.46).abs() < 1e-9 && s < 0.1, "{d} {s}");
        assert!(d / s > DRIFT_Z && alone.0 / alone.1 < DRIFT_Z);
        // Disagreeing by more than 3 sigmas of the difference: the references alone.
        assert_eq!(combined((0.0, 0.15), &[(0.9, 0.1)], 1.0), (0.0, 0.15));
        // All links say 0.6 ± 0.08, but without partner 2 they say 0.1 ± 0.1: the
        // weakest is published.
        let (d, s) = combined((0.2, 0.15), &[(0.6, 0.08), (0.1, 0.1)], 1.0);
        assert!(d / s < 2.0, "{d} {s}");
        // The spread scales the links' sigma before they are weighed.
        let (_, scaled) = combined(alone, &[(0.45, 0.1)], 2.0);
        assert!(scaled > s);
        // No links: the references' drift.
        assert_eq!(combined(alone, &[], 1.0), alone);
    }

    /// The links' spread is 1 below the minimum number of radars, and the robust
    /// spread of their z above it, never below 1.
    #[test]
    fn the_spread_is_robust_and_at_least_one() {
        let few = (0..MIN_SPREAD_RADARS - 1).map(|_| (10.0, 1.0));
        assert_eq!(spread(few), 1.0);
        // |z| of 0.6745 · 2 for every radar: a spread of 2, one wild radar aside.
        let many = (0..40)
            .map(|i| (if i == 0 { 50.0 } else { 2.0 * MEDIAN_ABS_Z }, 1.0))
            .collect::<Vec<_>>();
        assert!((spread(many.into_iter()) - 2.0).abs() < 1e-9);
        let tight = (0..40).map(|_| (0.1, 1.0));
        assert_eq!(spread(tight), 1.0);
    }
}
