//! What the residuals say of the noise: the variance component sums and the whitened
//! residual samples.

use std::sync::Arc;

use rayon::prelude::*;

use super::evaluate::PairEval;
use super::locate::RadarLocated;
use super::pairs::{LinkPairs, PairRef};
use super::{Link, Problem, Source};
use crate::domain::params::BiasVector;
use crate::registration::noise::{Component, LinkSums, Piece, VarianceSums};

/// Pairs a link gives the noise estimate: a noise σ from 4 000 pairs is good to about 1 %.
const VARIANCE_PAIRS: usize = 4000;

/// Pairs (or plots) a task takes where each is evaluated on its own and the results are
/// used in order (the noise sample): any size gives the same result.
const SAMPLE_PAIRS_A_TASK: usize = 1024;

/// A link's whitened residuals (a sample), and the sampled pairs beyond the gate.
#[derive(Debug, Clone)]
pub struct LinkResiduals {
    pub link: Link,
    pub whitened: Vec<[f64; 2]>,
    pub outliers: usize,
}

impl Problem<'_> {
    /// The variance component sums of every link's inliers (within the χ² gate) with
    /// every radar at `params` (nothing solved): the noise estimate's input. One
    /// evaluation per pair, of at most 4 000 (`VARIANCE_PAIRS`) evenly spread pairs a link.
    pub fn variance_at(&self, params: &[BiasVector]) -> VarianceSums {
        let gate = self.reg().gate_chi2;
        // Links on every core, merged in link order: the same whatever the thread count.
        let links: Vec<LinkSums> = self
            .links
            .par_iter()
            .enumerate()
            .map(|(li, link)| {
                let mut sums = LinkSums::new(link_components(link));
                self.sample_link(li, params, |pair, pe| {
                    if pe.d2 <= gate {
                        sums.add(&pe.r, &pe.s_inv, &self.noise_pieces(link, pair, pe));
                    }
                });
                sums
            })
            .collect();
        let mut variance = VarianceSums::default();
        for sums in &links {
            variance.merge_link(sums);
        }
        variance
    }

    /// Each link's residuals at `params`, whitened by the pair's covariance (each
    /// component then has unit variance where the noise model holds), on a sample of at
    /// most 4 000 (`VARIANCE_PAIRS`) pairs a link.
    pub fn residuals(&self, params: &[BiasVector]) -> Vec<LinkResiduals> {
        let gate = self.reg().gate_chi2;
        self.links
            .iter()
            .enumerate()
            .map(|(li, link)| {
                let mut out = LinkResiduals {
                    link: *link,
                    whitened: Vec::new(),
                    outliers: 0,
                };
                self.sample_link(li, params, |_, pe| {
                    if pe.d2 > gate {
                        out.outliers += 1;
                    } else if let Some(l) = pe.s_inv.cholesky() {
                        // S⁻¹ = L Lᵀ, so Lᵀ r has unit covariance.
                        let w = l.l().transpose() * pe.r;
                        out.whitened.push([w.x, w.y]);
                    }
                });
                out
            })
            .collect()
    }

    /// Evaluates a sample of link `li`'s pairs at `params` (at most [`VARIANCE_PAIRS`],
    /// evenly spread), locating only the plots they use.
    pub(super) fn sample_link(
        &self,
        li: usize,
        params: &[BiasVector],
        mut on: impl FnMut(&PairRef, &PairEval),
    ) {
        let link = &self.links[li];
        let mut ctx = self.link_context(li, params);
        let all = self.link_pairs(link, params).pairs;
        let stride = all.len().div_ceil(VARIANCE_PAIRS).max(1);
        let mut chosen: Vec<PairRef> = all.into_iter().step_by(stride).collect();
        // The subject's plots are located pair by pair (an empty array, as a frozen
        // link's); the reference radar's that the chosen pairs use into an array of their
        // own, which the pairs (and the reference times) are renumbered into: no array
        // over every plot of the reference for a sample of a few thousand pairs.
        let mut located = vec![RadarLocated::default(); self.network.radars.len()];
        let times: Vec<f64>;
        if let Source::Radar(r) = link.reference {
            let mut wanted: Vec<u32> = chosen.iter().flat_map(|p| [p.k0, p.k1]).collect();
            // In order already where the reference's samples run target by target in
            // the order the pairs do.
            if !wanted.is_sorted() {
                wanted.sort_unstable();
            }
            wanted.dedup();
            let compact = |k: u32| wanted.binary_search(&k).expect("wanted") as u32;
            for p in &mut chosen {
                (p.k0, p.k1) = (compact(p.k0), compact(p.k1));
            }
            let site = &self.network.radars[r].site;
            let samples = &self.obs.radars[r].samples;
            located[r] = Arc::new(
                wanted
                    .par_iter()
                    .with_min_len(SAMPLE_PAIRS_A_TASK)
                    .map(|&k| {
                        let p = &samples[k as usize];
                        site.locate(&params[r], p.range_m, p.azimuth_rad, p.altitude_m)
                    })
                    .collect(),
            );
            times = wanted.iter().map(|&k| ctx.ref_times[k as usize]).collect();
            ctx.ref_times = &times;
        }
        let lp = LinkPairs {
            proj: self.projections(link, &chosen, &located),
            pairs: chosen,
            runs: Vec::new(),
            fixed: Vec::new(),
        };
        // Evaluated on every core, then handed to `on` in pair order: its sums are the
        // same whatever the thread count.
        let evaluated: Vec<Option<PairEval>> = lp
            .pairs
            .par_iter()
            .enumerate()
            .with_min_len(SAMPLE_PAIRS_A_TASK)
            .map(|(pi, pair)| {
                self.eval_pair::<true, false, false>(&ctx, params, &located, pair, lp.proj.get(pi))
            })
            .collect();
        for (pair, pe) in lp.pairs.iter().zip(&evaluated) {
            if let Some(pe) = pe {
                on(pair, pe);
            }
        }
    }

    /// A pair's noise terms for the variance components of its link (see
    /// [`link_components`]): the subject plot's range and azimuth, the reference's two
    /// samples (radar) or their stated position noise (reference data).
    pub(super) fn noise_pieces(&self, link: &Link, pair: &PairRef, pe: &PairEval) -> [Piece; 6] {
        match link.reference {
            Source::Radar(_) => [
                (0, pe.a_s.column(0).into_owned()),
                (1, pe.a_s.column(1).into_owned()),
                (2, pe.a_r0.column(0).into_owned()),
                (2, pe.a_r1.column(0).into_owned()),
                (3, pe.a_r0.column(1).into_owned()),
                (3, pe.a_r1.column(1).into_owned()),
            ],
            Source::Reference => {
                let sigma = |k: usize| self.obs.reference.samples[k].sigma_m;
                let (s0, s1) = (sigma(pair.k0()), sigma(pair.k1()));
                [
                    (0, pe.a_s.column(0).into_owned()),
                    (1, pe.a_s.column(1).into_owned()),
                    (2, pe.a_r0.column(0) * s0),
                    (2, pe.a_r0.column(1) * s0),
                    (2, pe.a_r1.column(0) * s1),
                    (2, pe.a_r1.column(1) * s1),
                ]
            }
        }
    }
}

/// The variance components a link's residuals carry: the subject's range and azimuth
/// noise, then the reference radar's, or the reference data's scale.
pub(super) fn link_components(link: &Link) -> Vec<Component> {
    match link.reference {
        Source::Radar(r) => vec![
            Component::Range(link.subject),
            Component::Azimuth(link.subject),
            Component::Range(r),
            Component::Azimuth(r),
        ],
        Source::Reference => vec![
            Component::Range(link.subject),
            Component::Azimuth(link.subject),
            Component::Reference,
        ],
    }
}
