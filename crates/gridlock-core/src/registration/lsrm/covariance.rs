//! The estimate's covariance over several free radars: the sandwich over the noise of
//! every plot, target by target, and the marginal blocks of the factored normal
//! equations; the helpers a single radar's covariance (`single`) shares.

use std::collections::BTreeMap;
use std::ops::Range;

use nalgebra::{DMatrix, DVector, Matrix2, Matrix6, Matrix6x2};
use rayon::prelude::*;

use super::locate::{RadarLocated, Wanted};
use super::pairs::LinkPairs;
use super::passes::Stage;
use super::{Link, Problem, Source};
use crate::domain::params::{BiasCovariance, BiasVector};
use crate::network::Weighting;
use crate::registration::sparse::Factor;

/// The sandwich covariance's meat by pair of free radars (a ≤ b), in their six slots.
type Meat = BTreeMap<(usize, usize), Matrix6<f64>>;

/// A target's pairs: (link, range of its pairs), link by link.
type TargetRuns = Vec<(usize, Range<usize>)>;

/// Targets a task sums the sandwich's meat over (a fixed size: the sums' order does not
/// depend on the thread count).
const TARGETS_A_TASK: usize = 16;

/// One noise source's influence on the free radars' normal equations.
#[derive(Debug, Clone)]
pub(super) struct Influence {
    pub(super) blocks: Vec<(usize, Matrix6x2<f64>)>,
}

impl Influence {
    pub(super) fn new() -> Self {
        Influence { blocks: Vec::new() }
    }

    pub(super) fn add(&mut self, radar: usize, m: Matrix6x2<f64>) {
        match self.blocks.iter_mut().find(|(r, _)| *r == radar) {
            Some((_, b)) => *b += m,
            None => self.blocks.push((radar, m)),
        }
    }
}

/// The converged state a covariance is computed at.
pub(super) struct ChainInputs<'c> {
    pub(super) params: &'c [BiasVector],
    pub(super) pairs: &'c [LinkPairs],
    pub(super) located: &'c [RadarLocated],
    /// Inliers per link, by pair.
    pub(super) flags: &'c [Vec<bool>],
}

impl Problem<'_> {
    /// M = Σₚ uₚ Σₚ uₚᵀ by pairs of free radars (a ≤ b, in their six slots). Target by
    /// target: every pair using a plot belongs to the plot's target, so a target's plots
    /// are complete once its pairs are summed, and are folded in and dropped; each pair
    /// is evaluated once and only one target's plots are held a core. Chunks of targets
    /// run on every core and are summed in target order: the same whatever the thread
    /// count.
    pub(super) fn noise_meat(&self, at: &ChainInputs) -> Meat {
        let mut by_target: BTreeMap<u32, TargetRuns> = BTreeMap::new();
        for (li, lp) in at.pairs.iter().enumerate() {
            let mut start = 0;
            for run in &lp.runs {
                let end = run.end as usize;
                by_target
                    .entry(run.target)
                    .or_default()
                    .push((li, start..end));
                start = end;
            }
        }
        let targets: Vec<(u32, TargetRuns)> = by_target.into_iter().collect();
        let shares: Vec<Meat> = targets
            .par_chunks(TARGETS_A_TASK)
            .map(|chunk| {
                let mut work = Vec::new();
                let mut meat = Meat::new();
                for (target, runs) in chunk {
                    self.target_meat(*target, runs, at, &mut work, &mut meat);
                }
                meat
            })
            .collect();
        let mut meat = Meat::new();
        for (key, m) in shares.into_iter().flatten() {
            *meat.entry(key).or_insert_with(Matrix6::zeros) += m;
        }
        meat
    }

    /// One target's share of the meat from its `runs` of pairs (link, pair range):
    /// uₚ = Σ over the inlier pairs using plot p of Jᵢᵀ Wᵢ ∂rᵢ/∂εₚ, per free radar (the
    /// estimate moves by −N⁻¹ uₚ εₚ), for every radar plot and reference sample the
    /// target's pairs use; a plot used by several pairs (or links) is one source, so
    /// shared use is counted once. `work` is reused from target to target.
    pub(super) fn target_meat(
        &self,
        target: u32,
        runs: &[(usize, Range<usize>)],
        at: &ChainInputs,
        work: &mut Vec<Influence>,
        meat: &mut Meat,
    ) {
        let n_radars = self.network.radars.len();
        let source_of = |link: &Link| match link.reference {
            Source::Radar(r) => r,
            Source::Reference => n_radars,
        };
        // The sources this target's pairs use: (source, its first sample of the target,
        // the samples' place in `work`, how many).
        let mut sources: Vec<(usize, usize, usize, usize)> = Vec::new();
        let mut total = 0;
        for &(li, _) in runs {
            let link = &self.links[li];
            for src in [link.subject, source_of(link)] {
                if sources.iter().any(|s| s.0 == src) {
                    continue;
                }
                let groups = if src == n_radars {
                    &self.obs.reference.by_target
                } else {
                    &self.obs.radars[src].by_target
                };
                let range = groups.get(target).unwrap_or(0..0);
                sources.push((src, range.start, total, range.len()));
                total += range.len();
            }
        }
        if work.len() < total {
            work.resize_with(total, Influence::new);
        }
        for u in &mut work[..total] {
            u.blocks.clear();
        }
        let place = |src: usize, k: usize| {
            let &(_, first, offset, _) = sources
                .iter()
                .find(|s| s.0 == src)
                .expect("every source of the runs is listed");
            offset + k - first
        };
        for (li, range) in runs {
            let link = &self.links[*li];
            let ctx = self.link_context(*li, at.params);
            let lp = &at.pairs[*li];
            let free = [
                self.blocks[link.subject].is_some().then_some(link.subject),
                match link.reference {
                    Source::Radar(r) => self.blocks[r].is_some().then_some(r),
                    Source::Reference => None,
                },
            ];
            let reference = source_of(link);
            for pi in range.clone() {
                if !at.flags[*li][pi] {
                    continue;
                }
                let pair = &lp.pairs[pi];
                let Some(pe) = self.eval_pair::<true, true, true>(
                    &ctx,
                    at.params,
                    at.located,
                    pair,
                    lp.proj.get(pi),
                ) else {
                    continue;
                };
                let w = match self.weighting {
                    Weighting::Covariance => pe.s_inv,
                    Weighting::Unweighted => Matrix2::identity(),
                };
                let jw = pe.j.transpose() * w;
                for (src, k, a) in [
                    (link.subject, pair.s(), pe.a_s),
                    (reference, pair.k0(), pe.a_r0),
                    (reference, pair.k1(), pe.a_r1),
                ] {
                    let contrib = jw * a;
                    let u = &mut work[place(src, k)];
                    for (side, radar) in free.iter().enumerate() {
                        if let Some(radar) = radar {
                            u.add(*radar, contrib.fixed_view::<6, 2>(6 * side, 0).into_owned());
                        }
                    }
                }
            }
        }
        for &(src, first, offset, len) in &sources {
            for (i, g) in work[offset..offset + len].iter().enumerate() {
                let sigma = if src == n_radars {
                    Matrix2::identity() * self.obs.reference.samples[first + i].sigma_m.powi(2)
                } else {
                    self.plot_noise(src)
                };
                for (a, ua) in &g.blocks {
                    let left = ua * sigma;
                    for (b, ub) in g.blocks.iter().filter(|(b, _)| a <= b) {
                        *meat.entry((*a, *b)).or_insert_with(Matrix6::zeros) +=
                            left * ub.transpose();
                    }
                }
            }
        }
    }

    /// Each free radar's covariance block of N⁻¹ M N⁻¹ in its six slots, scaled: one
    /// solve with its unknowns as right-hand sides (its columns of N⁻¹), then the meat's
    /// blocks; nothing else of the covariance is formed. NaN when N is singular.
    pub(super) fn marginals(
        &self,
        factor: Option<&Factor>,
        meat: &Meat,
        scale: f64,
    ) -> Vec<BiasCovariance> {
        let n = self.n_unknowns;
        (0..self.network.radars.len())
            .into_par_iter()
            .map(|r| {
                let Some(block) = &self.blocks[r] else {
                    return BiasCovariance::zeros();
                };
                let map = self.slot_map(r);
                let Some(factor) = factor else {
                    return BiasCovariance::from_fn(|i, j| {
                        if map[i].is_some() && map[j].is_some() {
                            f64::NAN
                        } else {
                            0.0
                        }
                    });
                };
                let k = block.slots.len();
                let unit =
                    DMatrix::from_fn(n, k, |i, j| f64::from(u8::from(i == block.offset + j)));
                let z = factor.solve(&unit);
                // N⁻¹'s rows of radar a against r's columns, both in six slots.
                let rows = |a: usize| -> Matrix6<f64> {
                    let ma = self.slot_map(a);
                    Matrix6::from_fn(|i, j| match (ma[i], map[j]) {
                        (Some(gi), Some(gj)) => z[(gi, gj - block.offset)],
                        _ => 0.0,
                    })
                };
                let mut c = Matrix6::zeros();
                let mut cached: Option<(usize, Matrix6<f64>)> = None;
                for (&(a, b), m) in meat {
                    let za = match cached {
                        Some((q, za)) if q == a => za,
                        _ => {
                            let za = rows(a);
                            cached = Some((a, za));
                            za
                        }
                    };
                    let t = za.transpose() * m * rows(b);
                    c += t;
                    if a != b {
                        c += t.transpose();
                    }
                }
                c * scale
            })
            .collect()
    }

    /// A radar's plot noise covariance, (range m, azimuth rad).
    pub(super) fn plot_noise(&self, radar: usize) -> Matrix2<f64> {
        let c = &self.network.radars[radar];
        Matrix2::new(
            c.range_sigma_m.powi(2),
            0.0,
            0.0,
            c.azimuth_sigma_rad.powi(2),
        )
    }

    /// The information matrix Σ Jᵀ S⁻¹ J of every pair at `params`: with noise-free data
    /// at the true biases, its inverse is the Cramér-Rao bound.
    pub fn information(&self, params: &[BiasVector]) -> DMatrix<f64> {
        let located = self.locate(params, None, &self.touched(false), Wanted::Every);
        let pairs = self.build_pairs(params, &located);
        let weighted = Problem {
            weighting: Weighting::Covariance,
            ..self.clone()
        };
        let normal = weighted.accumulate(params, &pairs, &located, Stage::Plain, None, false);
        self.layout.dense(&normal.eq)
    }

    /// The free unknowns' covariance block of one radar, expanded to its six slots.
    pub fn radar_covariance(&self, radar: usize, cov: &DMatrix<f64>) -> BiasCovariance {
        let map = self.slot_map(radar);
        BiasCovariance::from_fn(|i, j| match (map[i], map[j]) {
            (Some(a), Some(b)) => cov[(a, b)],
            _ => 0.0,
        })
    }

    /// One radar's rows of a sensitivity matrix, expanded to its six slots.
    pub fn radar_rows(&self, radar: usize, m: &DMatrix<f64>) -> BiasCovariance {
        let map = self.slot_map(radar);
        BiasCovariance::from_fn(|i, j| map[i].map_or(0.0, |a| m[(a, j)]))
    }

    /// Condition number of one radar's marginal correlation block (1 for a fixed radar).
    pub(super) fn radar_condition(&self, radar: usize, cov: &BiasCovariance) -> f64 {
        let Some(b) = &self.blocks[radar] else {
            return 1.0;
        };
        let n = b.slots.len();
        let block = DMatrix::from_fn(n, n, |i, j| cov[(b.slots[i], b.slots[j])]);
        let (_, c) = scaled_inverse(&block);
        c
    }
}

/// Jacobi scaling of a symmetric positive semi-definite matrix.
pub(super) fn scaling(n: &DMatrix<f64>) -> DVector<f64> {
    DVector::from_iterator(
        n.nrows(),
        (0..n.nrows()).map(|i| {
            let d = n[(i, i)];
            if d > 0.0 && d.is_finite() {
                1.0 / d.sqrt()
            } else {
                1.0
            }
        }),
    )
}

/// Inverse and condition number of the scaled matrix (∞ when singular).
pub(super) fn scaled_inverse(n: &DMatrix<f64>) -> (DMatrix<f64>, f64) {
    let k = n.nrows();
    if k == 0 {
        return (DMatrix::zeros(0, 0), 1.0);
    }
    if n.iter().any(|v| !v.is_finite()) {
        // No covariance (a failed factorisation): never reported as well conditioned.
        return (DMatrix::from_element(k, k, f64::NAN), f64::INFINITY);
    }
    let d = scaling(n);
    let ns = DMatrix::from_fn(k, k, |i, j| n[(i, j)] * d[i] * d[j]);
    let eig = ns.clone().symmetric_eigenvalues();
    let (lo, hi) = eig.iter().fold((f64::INFINITY, 0.0f64), |(lo, hi), &e| {
        (lo.min(e), hi.max(e))
    });
    let condition = if lo > 0.0 { hi / lo } else { f64::INFINITY };
    let inv = ns
        .try_inverse()
        .map(|i| DMatrix::from_fn(k, k, |a, b| i[(a, b)] * d[a] * d[b]))
        .unwrap_or_else(|| DMatrix::from_element(k, k, f64::NAN));
    (inv, condition)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn condition_number_is_scale_free_and_flags_singularity() {
        let n = DMatrix::from_row_slice(2, 2, &[1e8, 0.0, 0.0, 1e-4]);
        let (_, c) = scaled_inverse(&n);
        assert!(
            (c - 1.0).abs() < 1e-12,
            "diagonal scaling removes units: {c}"
        );
        let singular = DMatrix::from_row_slice(2, 2, &[1.0, 1.0, 1.0, 1.0]);
        assert!(scaled_inverse(&singular).1 > 1e12);
        let missing = DMatrix::from_element(2, 2, f64::NAN);
        assert_eq!(scaled_inverse(&missing).1, f64::INFINITY);
    }
}
