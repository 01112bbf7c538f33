//! The estimate's covariance: the sandwich over the noise of every plot, a chain's
//! inherited uncertainty, and the figures of a single radar's fit.

use std::collections::BTreeMap;
use std::ops::Range;

use nalgebra::{DMatrix, DVector, Matrix2, Matrix6, Matrix6x2};
use rayon::prelude::*;

use super::locate::{RadarLocated, Wanted};
use super::pairs::{LinkPairs, RunCursor};
use super::passes::Stage;
use super::{
    ChainCovariance, Downstream, Link, LinkStats, PAIRS_A_TASK, PlotSensitivity, Problem,
    SensitivitySum, Source, Upstream,
};
use crate::domain::params::{BiasCovariance, BiasVector, N_PARAMS};
use crate::network::Weighting;
use crate::registration::rows::{Columns, Product};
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

/// What [`Problem::single_covariance`] finds besides the chain covariance.
pub(super) struct SingleFigures {
    pub(super) covariance: DMatrix<f64>,
    pub(super) sensitivity: Vec<(usize, DMatrix<f64>)>,
    pub(super) condition: f64,
    pub(super) stats: Vec<LinkStats>,
    pub(super) chi2_per_dof: f64,
}

/// What one reference radar's link adds to a single-radar covariance: the cross terms
/// Σ Jᵀ W J_ref to its six slots, and Σ over its plots of u Σ gᵀ (g its own estimate's
/// sensitivity to them).
pub(super) struct ReferenceTerms {
    pub(super) radar: usize,
    pub(super) cross: Matrix6<f64>,
    pub(super) shared: Matrix6<f64>,
}

/// A task's share of one link in [`Problem::single_covariance`].
pub(super) struct CovariancePart {
    pub(super) stats: LinkStats,
    pub(super) a: Matrix6<f64>,
    pub(super) meat: Matrix6<f64>,
    pub(super) cross: Matrix6<f64>,
    pub(super) shared: Matrix6<f64>,
    /// The subject plots' sensitivity terms, in pair order.
    pub(super) sensitivity: Vec<PlotTerm>,
}

/// One subject plot's term of its sensitivity, from one pair.
pub(super) struct PlotTerm {
    pub(super) plot: u32,
    pub(super) term: Matrix6x2<f64>,
}

/// One task's sums in [`Problem::covariance_part`] over the subject's `K` slots.
pub(super) struct CovarianceSums<const K: usize> {
    /// Σ Jᵀ W J.
    pub(super) a: Product<K, K>,
    /// The reference plots' noise, folded plot by plot.
    pub(super) meat: Product<K, K>,
    /// The subject plots' noise, where each is in one pair.
    pub(super) own: Product<K, K>,
    /// Σ Jᵀ W J_ref, to the reference radar's six slots.
    pub(super) cross: Product<K, N_PARAMS>,
    /// Σ over reference plots of u Σ gᵀ.
    pub(super) shared: Product<K, N_PARAMS>,
}

impl<const K: usize> CovarianceSums<K> {
    pub(super) fn new() -> Self {
        CovarianceSums {
            a: Product::new(),
            meat: Product::new(),
            own: Product::new(),
            cross: Product::new(),
            shared: Product::new(),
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
    /// The subject, when this is one free radar against fixed sources.
    pub(super) fn single_subject(&self) -> Option<usize> {
        let subject = self.links.first()?.subject;
        let single = self.blocks[subject].is_some()
            && self.blocks.iter().filter(|b| b.is_some()).count() == 1
            && self.links.iter().all(|l| l.subject == subject);
        single.then_some(subject)
    }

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

    /// One link's sums, its pairs split into tasks of whole targets (no reference plot
    /// is shared across targets) summed on every core and returned in task order: the
    /// result does not depend on the thread count.
    fn link_parts(
        &self,
        li: usize,
        at: &ChainInputs,
        carried: Option<&Upstream>,
        fold: Option<&Matrix2<f64>>,
        slots: &[usize],
    ) -> Vec<CovariancePart> {
        let lp = &at.pairs[li];
        let mut chunks: Vec<Range<usize>> = Vec::new();
        let mut begin = 0;
        for run in &lp.runs {
            let end = run.end as usize;
            if end - begin >= PAIRS_A_TASK {
                chunks.push(begin..end);
                begin = end;
            }
        }
        if begin < lp.pairs.len() {
            chunks.push(begin..lp.pairs.len());
        }
        chunks
            .into_par_iter()
            .map(|range| {
                let up = carried;
                match (slots.len(), up.is_some()) {
                    (4, true) => self.covariance_part::<4, true>(li, at, up, fold, slots, range),
                    (4, false) => self.covariance_part::<4, false>(li, at, up, fold, slots, range),
                    (5, true) => self.covariance_part::<5, true>(li, at, up, fold, slots, range),
                    (5, false) => self.covariance_part::<5, false>(li, at, up, fold, slots, range),
                    (_, true) => self.covariance_part::<6, true>(li, at, up, fold, slots, range),
                    (_, false) => self.covariance_part::<6, false>(li, at, up, fold, slots, range),
                }
            })
            .collect()
    }

    /// Pairs `range` of link `li` (whole targets) at the solution, for
    /// [`Self::single_covariance`]: the subject's normal equations, the cross terms to the
    /// reference's slots, each reference plot's noise influence folded in as soon as no
    /// later pair uses it, and the subject plots' sensitivities (by plot, in pair order).
    /// `CROSS`: the link's reference radar is `carried` (its uncertainty enters the
    /// subject's): the cross terms to its slots are summed, and its own plots'
    /// sensitivity (if any) met with theirs.
    pub(super) fn covariance_part<const K: usize, const CROSS: bool>(
        &self,
        li: usize,
        at: &ChainInputs,
        carried: Option<&Upstream>,
        subject_noise: Option<&Matrix2<f64>>,
        slots: &[usize],
        range: Range<usize>,
    ) -> CovariancePart {
        let link = &self.links[li];
        let ctx = self.link_context(li, at.params);
        let lp = &at.pairs[li];
        let samples = &self.obs.radars[link.subject].samples;
        let bias = &at.params[link.subject];
        let slots: [usize; K] = std::array::from_fn(|i| slots[i]);
        let reference_noise = |k: usize| match link.reference {
            Source::Radar(r) => self.plot_noise(r),
            Source::Reference => {
                Matrix2::identity() * self.obs.reference.samples[k].sigma_m.powi(2)
            }
        };
        let up_sensitivity = carried.and_then(|u| u.sensitivity);
        let mut stats = LinkStats::default();
        let mut sums = CovarianceSums::<K>::new();
        // A term a pair where the subject's plots are summed by plot; none where each
        // is folded at once.
        let mut sensitivity = Vec::with_capacity(if subject_noise.is_some() {
            0
        } else {
            range.len()
        });
        // Each open reference plot's Σ over its pairs of Jᵀ W ∂r/∂(its noise).
        let mut open: Vec<(usize, Columns<K>)> = Vec::with_capacity(4);
        let mut runs = RunCursor::new(&lp.runs, range.start);
        let fold = |sums: &mut CovarianceSums<K>, k: usize, u: &Columns<K>| {
            let u_sigma = u.times(&reference_noise(k));
            sums.meat.add(&u_sigma, u);
            if let Some(g) = up_sensitivity.and_then(|s| s.get(k)) {
                sums.shared.add(&u_sigma, &Columns::of_matrix(&g));
            }
        };
        for pi in range {
            let pair = &lp.pairs[pi];
            if !at.flags[li][pi] {
                stats.rejected += 1;
                continue;
            }
            let proj = lp.proj.get(pi);
            let ls = match lp.fixed.get(pi) {
                // A frozen link's subject plot, located as its passes locate it.
                Some(fp) => {
                    self.locate_rotated(&ctx, bias, &samples[pair.s()], (fp.sin_az, fp.cos_az))
                }
                None => self.subject_plot(&ctx, at.params, at.located, pair),
            };
            // One evaluation, bound where it is built (no copy of it between arms).
            let Some(pe) = ls.and_then(|ls| {
                self.eval_located::<true, true, CROSS>(&ctx, at.params, at.located, pair, proj, &ls)
            }) else {
                continue;
            };
            stats.pairs += 1;
            stats.gated += usize::from(runs.gated(pi));
            stats.sum_sq_m2 += pe.r.norm_squared();
            stats.chi2 += pe.d2;
            let w = match self.weighting {
                Weighting::Covariance => pe.s_inv,
                Weighting::Unweighted => Matrix2::identity(),
            };
            // Jᵀ W over the slots, as two columns.
            let js = Columns::<K>::of(|r, c| pe.j[(r, slots[c])]);
            let jw = js.times(&w);
            sums.a.add(&jw, &js);
            if CROSS {
                sums.cross.add(&jw, &Columns::of(|r, c| pe.j[(r, 6 + c)]));
            }
            let u = jw.times(&pe.a_s);
            match subject_noise {
                // The plot's only pair: its noise goes straight into the meat.
                Some(noise) => sums.own.add(&u.times(noise), &u),
                None => {
                    let mut full = Matrix6x2::zeros();
                    for (i, &slot) in slots.iter().enumerate() {
                        full[(slot, 0)] = u.0[0][i];
                        full[(slot, 1)] = u.0[1][i];
                    }
                    sensitivity.push(PlotTerm {
                        plot: pair.s,
                        term: full,
                    });
                }
            }
            let (k0, k1) = (pair.k0(), pair.k1());
            let mut i = 0;
            while i < open.len() {
                if open[i].0 == k0 || open[i].0 == k1 {
                    i += 1;
                } else {
                    let (k, u) = open.swap_remove(i);
                    fold(&mut sums, k, &u);
                }
            }
            for (k, a_r) in [(k0, pe.a_r0), (k1, pe.a_r1)] {
                let u = jw.times(&a_r);
                match open.iter_mut().find(|(q, _)| *q == k) {
                    Some((_, acc)) => acc.accumulate(&u),
                    None => open.push((k, u)),
                }
            }
        }
        // Folded in index order: the sum does not depend on the open list's order.
        open.sort_by_key(|(k, _)| *k);
        for (k, u) in open {
            fold(&mut sums, k, &u);
        }
        // Back to the six slots.
        let mut part = CovariancePart {
            stats,
            a: Matrix6::zeros(),
            meat: Matrix6::zeros(),
            cross: Matrix6::zeros(),
            shared: Matrix6::zeros(),
            sensitivity,
        };
        for (i, &si) in slots.iter().enumerate() {
            for (j, &sj) in slots.iter().enumerate() {
                part.a[(si, sj)] = sums.a.0[i][j];
                part.meat[(si, sj)] = sums.meat.0[i][j] + sums.own.0[i][j];
            }
            for c in 0..N_PARAMS {
                part.cross[(si, c)] = sums.cross.0[i][c];
                part.shared[(si, c)] = sums.shared.0[i][c];
            }
        }
        part
    }

    /// One radar against fixed sources (sequential registration: one, or an anchored
    /// radar's references with its registered neighbours), in one streaming pass a link
    /// at the solution: the normal equations with fresh weights, the cross terms to each
    /// reference radar's slots, and every plot's noise influence, a reference's plots
    /// summed over the consecutive pairs that share them (pairs run in time order per
    /// target) and folded in as soon as no later pair can use them, the subject's summed
    /// over its links and folded at the end; no vector per plot beyond the subject's
    /// sensitivity (none with one link and no radar `downstream`: each subject plot is in
    /// one pair, whose term is folded at once). The upstream radars' estimates are taken
    /// as independent of each other (each rests on its own plots and references).
    pub(super) fn single_covariance(
        &self,
        subject: usize,
        at: &ChainInputs,
        upstream: &[Upstream],
        downstream: Downstream,
    ) -> (SingleFigures, ChainCovariance) {
        let mut stats = Vec::with_capacity(self.links.len());
        let mut a = Matrix6::zeros();
        let mut meat = Matrix6::zeros();
        // Per reference radar: the cross terms to its slots and Σ over its plots of
        // u Σ gᵀ, g its own estimate's sensitivity.
        let mut cross: Vec<ReferenceTerms> = Vec::new();
        // ∂(the subject's normal equations' right side)/∂(each of its plots' noise).
        let mut sensitivity = SensitivitySum::new(self.obs.radars[subject].len());
        let map = self.slot_map(subject);
        // The subject's estimated slots only (four or five of six, a time offset six);
        // any other count over all six.
        let mut slots: Vec<usize> = (0..N_PARAMS).filter(|&i| map[i].is_some()).collect();
        if !matches!(slots.len(), 4 | 5) {
            slots = (0..N_PARAMS).collect();
        }
        let subject_noise = self.plot_noise(subject);
        let fold_subject =
            (downstream == Downstream::None && self.links.len() == 1).then_some(&subject_noise);
        for (li, link) in self.links.iter().enumerate() {
            // A reference radar whose estimate has no uncertainty to carry (a fixed
            // master in its own datum: zero covariance, no plot sensitivity) adds
            // exactly nothing through the cross terms: they are not formed.
            let carried = upstream.iter().find(|u| {
                link.reference == Source::Radar(u.radar)
                    && (u.sensitivity.is_some() || *u.covariance != BiasCovariance::zeros())
            });
            let parts = self.link_parts(li, at, carried, fold_subject, &slots);
            let mut link_stats = LinkStats::default();
            let mut terms = carried.map(|u| ReferenceTerms {
                radar: u.radar,
                cross: Matrix6::zeros(),
                shared: Matrix6::zeros(),
            });
            for part in parts {
                link_stats.add(&part.stats);
                a += part.a;
                meat += part.meat;
                if let Some(t) = terms.as_mut() {
                    t.cross += part.cross;
                    t.shared += part.shared;
                }
                sensitivity.rows.reserve(part.sensitivity.len());
                for t in &part.sensitivity {
                    sensitivity.add(t.plot, &t.term);
                }
            }
            cross.extend(terms);
            stats.push(link_stats);
        }
        // Into the unknowns.
        let unknowns: Vec<(usize, usize)> = (0..N_PARAMS)
            .filter_map(|slot| map[slot].map(|u| (slot, u)))
            .collect();
        let n = self.n_unknowns;
        let info = in_unknowns(&a, &unknowns, n);
        let (info_inv, condition) = scaled_inverse(&info);
        let n_inv = self.radar_covariance(subject, &info_inv);
        // One pass over the subject plots' summed terms, in fixed chunks on every core
        // (added in chunk order: the same whatever the thread count): each plot's noise
        // into the meat, and its term turned into the estimate's sensitivity to it where
        // a chain may use it.
        let chained = downstream == Downstream::MayChain;
        add_plot_noise(
            &mut meat,
            &mut sensitivity.rows,
            &subject_noise,
            &n_inv,
            chained,
        );
        let meat_u = in_unknowns(&meat, &unknowns, n);
        let n_pairs: usize = stats.iter().map(|l| l.pairs).sum();
        let chi2: f64 = stats.iter().map(|l| l.chi2).sum();
        let dof = (2 * n_pairs).saturating_sub(n).max(1);
        let chi2_per_dof = chi2 / dof as f64;
        let mut covariance = &info_inv * meat_u * &info_inv;
        covariance *= chi2_per_dof.max(1.0);
        let mut absolute = self.radar_covariance(subject, &covariance);
        let mut reference_sensitivity = Vec::with_capacity(cross.len());
        for terms in cross {
            let r = terms.radar;
            let mut cross_u = DMatrix::zeros(n, N_PARAMS);
            for &(si, ui) in &unknowns {
                for slot in 0..N_PARAMS {
                    cross_u[(ui, slot)] = terms.cross[(si, slot)];
                }
            }
            let s = -(&info_inv * cross_u);
            if let Some(up) = upstream.iter().find(|u| u.radar == r) {
                let h = self.radar_rows(subject, &s);
                absolute += h * up.covariance * h.transpose();
                let c = -(n_inv * terms.shared) * h.transpose();
                absolute += c + c.transpose();
            }
            reference_sensitivity.push((r, s));
        }
        (
            SingleFigures {
                covariance,
                sensitivity: reference_sensitivity,
                condition,
                stats,
                chi2_per_dof,
            },
            ChainCovariance {
                covariance: absolute,
                sensitivity: chained.then(|| PlotSensitivity::of(sensitivity)),
            },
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

/// Adds to `meat` Σ over the subject's plots of g Σ gᵀ (g a plot's summed term, Σ its
/// noise), in fixed chunks on every core added in chunk order (the same whatever the
/// thread count); with `chained`, each g turned into the estimate's sensitivity to its
/// plot, −N⁻¹ g.
fn add_plot_noise(
    meat: &mut Matrix6<f64>,
    rows: &mut [Matrix6x2<f64>],
    noise: &Matrix2<f64>,
    n_inv: &Matrix6<f64>,
    chained: bool,
) {
    let shares: Vec<Matrix6<f64>> = rows
        .par_chunks_mut(PAIRS_A_TASK)
        .map(|rows| {
            let mut share = Matrix6::zeros();
            for g in rows {
                share += *g * noise * g.transpose();
                if chained {
                    *g = -(n_inv * *g);
                }
            }
            share
        })
        .collect();
    for share in shares {
        *meat += share;
    }
}

/// A six-slot matrix in the unknowns' order: `unknowns` pairs each estimated slot with
/// its unknown.
fn in_unknowns(m: &Matrix6<f64>, unknowns: &[(usize, usize)], n: usize) -> DMatrix<f64> {
    let mut out = DMatrix::zeros(n, n);
    for &(si, ui) in unknowns {
        for &(sj, uj) in unknowns {
            out[(ui, uj)] = m[(si, sj)];
        }
    }
    out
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
