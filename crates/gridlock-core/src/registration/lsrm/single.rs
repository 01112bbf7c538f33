//! One radar's covariance against fixed sources (sequential registration): a streaming
//! pass a link summing its normal equations, the sandwich's meat and the cross terms to
//! the radars it was registered against, and what a chain from it inherits.

use std::ops::Range;

use nalgebra::{DMatrix, Matrix2, Matrix6, Matrix6x2};
use rayon::prelude::*;

use super::covariance::{ChainInputs, scaled_inverse};
use super::pairs::RunCursor;
use super::{
    ChainCovariance, Downstream, LinkStats, PAIRS_A_TASK, PlotSensitivity, Problem, SensitivitySum,
    Source, Upstream,
};
use crate::domain::params::{BiasCovariance, N_PARAMS};
use crate::network::Weighting;
use crate::registration::rows::{Columns, Product};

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

    /// The sums back in the six slots, as one task's part.
    fn into_part(
        self,
        slots: &[usize; K],
        stats: LinkStats,
        sensitivity: Vec<PlotTerm>,
    ) -> CovariancePart {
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
                part.a[(si, sj)] = self.a.0[i][j];
                part.meat[(si, sj)] = self.meat.0[i][j] + self.own.0[i][j];
            }
            for c in 0..N_PARAMS {
                part.cross[(si, c)] = self.cross.0[i][c];
                part.shared[(si, c)] = self.shared.0[i][c];
            }
        }
        part
    }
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
            // A reference plot no longer in this pair is complete: folded in.
            let (k0, k1) = (pair.k0(), pair.k1());
            for (k, u) in close_all_but(&mut open, k0, k1) {
                fold(&mut sums, k, &u);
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
        sums.into_part(&slots, stats, sensitivity)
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
}

/// Takes the open reference plots other than `k0` and `k1` out of `open`, in the order
/// the list has always closed them (swap-remove from the front).
fn close_all_but<const K: usize>(
    open: &mut Vec<(usize, Columns<K>)>,
    k0: usize,
    k1: usize,
) -> Vec<(usize, Columns<K>)> {
    let mut closed = Vec::new();
    let mut i = 0;
    while i < open.len() {
        if open[i].0 == k0 || open[i].0 == k1 {
            i += 1;
        } else {
            closed.push(open.swap_remove(i));
        }
    }
    closed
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
