//! Pairing: a link's subject plots matched in time with its reference's samples, target
//! by target, before any plot is located.

use std::ops::Range;

use nalgebra::Matrix2x3;
use rayon::prelude::*;

use super::{Link, Problem, Source};
use crate::alignment::{Aligner, Segment};
use crate::domain::params::{BiasVector, Param};

/// Pairs a link's start stages (least squares, then robust) need: they only place the
/// first gate, which the plain solve then moves to its own fixed point, so a link of at
/// least twice as many starts on an evenly spaced sample of about this many.
pub(super) const START_PAIRS: usize = 4096;

/// Subject plot `s` paired with the reference samples `k0`, `k1` it falls between
/// (absolute indices), in 32-bit indices: a pass holds one for every pair.
#[derive(Debug, Clone, Copy)]
pub(super) struct PairRef {
    pub(super) s: u32,
    pub(super) k0: u32,
    pub(super) k1: u32,
}

impl PairRef {
    pub(super) fn new(s: usize, seg: &Segment) -> PairRef {
        let index = |i: usize| u32::try_from(i).expect("fewer than 2³² samples a source");
        PairRef {
            s: index(s),
            k0: index(seg.k0),
            k1: index(seg.k1),
        }
    }

    pub(super) fn s(&self) -> usize {
        self.s as usize
    }

    pub(super) fn k0(&self) -> usize {
        self.k0 as usize
    }

    pub(super) fn k1(&self) -> usize {
        self.k1 as usize
    }
}

/// One target's consecutive pairs in a link.
#[derive(Debug, Clone, Copy)]
pub(super) struct TargetRun {
    pub(super) target: u32,
    /// One past the run's last pair.
    pub(super) end: u32,
    /// Paired by association rather than identity (the same for every pair of a target).
    pub(super) gated: bool,
}

/// A link's target runs walked alongside its pairs, in pair order.
pub(super) struct RunCursor<'r> {
    pub(super) runs: &'r [TargetRun],
    pub(super) at: usize,
}

impl<'r> RunCursor<'r> {
    /// From the run pair `start` is in.
    pub(super) fn new(runs: &'r [TargetRun], start: usize) -> Self {
        RunCursor {
            at: runs.partition_point(|r| r.end as usize <= start),
            runs,
        }
    }

    /// Whether pair `pi` (no earlier than the last one asked) was paired by association.
    #[inline(always)]
    pub(super) fn gated(&mut self, pi: usize) -> bool {
        while self.runs[self.at].end as usize <= pi {
            self.at += 1;
        }
        self.runs[self.at].gated
    }
}

/// A link's pairs from the times alone, before any plot is located.
pub(super) struct Aligned {
    pub(super) pairs: Vec<PairRef>,
    /// The pairs' targets in runs; pairs are in target order.
    pub(super) runs: Vec<TargetRun>,
}

/// A link's aligned pairs ready for the passes.
#[derive(Debug, Clone, Default)]
pub(super) struct LinkPairs {
    pub(super) pairs: Vec<PairRef>,
    /// The pairs' targets in runs; pairs are in target order.
    pub(super) runs: Vec<TargetRun>,
    /// East/north projection per pair (wgs84 only).
    pub(super) proj: Vec<Matrix2x3<f64>>,
    /// Per pair, what one pass needs while the reference is fixed (empty otherwise).
    pub(super) fixed: Vec<FixedPair>,
}

impl LinkPairs {
    /// Every `stride`-th pair (the first of each stride), with its runs, plane and frozen
    /// line.
    pub(super) fn every(&self, stride: usize) -> LinkPairs {
        fn thin<T: Copy>(v: &[T], stride: usize) -> Vec<T> {
            v.iter().step_by(stride).copied().collect()
        }
        // A run ending at pair `end` keeps the kept pairs below it: ⌈end / stride⌉.
        let mut runs: Vec<TargetRun> = Vec::new();
        for run in &self.runs {
            let end = (run.end as usize).div_ceil(stride) as u32;
            if runs.last().is_none_or(|last| last.end < end) {
                runs.push(TargetRun { end, ..*run });
            }
        }
        LinkPairs {
            pairs: thin(&self.pairs, stride),
            runs,
            proj: thin(&self.proj, stride),
            fixed: thin(&self.fixed, stride),
        }
    }
}

/// A pair against a reference that does not move during the adjustment, reduced to what
/// one pass needs, in one 64-byte line: the subject plot's range with its azimuth's sine
/// and cosine (a pass rotates them by the azimuth bias instead of calling `sin_cos`), the
/// reference position in the pair's east/north plane, and the pair's weight, frozen at
/// the start, as its whitening U = [[u_xx, u_xy], [0, u_yy]], UᵀU = S⁻¹. A pass reads
/// nothing else of the pair in the flat frame (its target's association flag comes with
/// the target's run), so its memory traffic is this line; on the ellipsoid it also reads
/// the plot's altitude and the pair's plane.
#[derive(Debug, Clone, Copy)]
#[repr(align(64))]
pub(super) struct FixedPair {
    /// NaN for a pair that cannot enter a pass (see [`FixedPair::UNUSABLE`]).
    pub(super) range_m: f64,
    pub(super) sin_az: f64,
    pub(super) cos_az: f64,
    pub(super) reference_e_m: f64,
    pub(super) reference_n_m: f64,
    pub(super) u_xx: f64,
    pub(super) u_xy: f64,
    pub(super) u_yy: f64,
}

impl FixedPair {
    /// A pair whose plot cannot be located or whose weight is singular: a NaN range
    /// locates nowhere, so a pass skips it like any plot that cannot be located.
    pub(super) const UNUSABLE: FixedPair = FixedPair {
        range_m: f64::NAN,
        sin_az: 0.0,
        cos_az: 0.0,
        reference_e_m: 0.0,
        reference_n_m: 0.0,
        u_xx: 0.0,
        u_xy: 0.0,
        u_yy: 0.0,
    };
}

impl Problem<'_> {
    /// The targets `link`'s subject and reference both saw: each with the subject's
    /// plots of it and the reference's samples, ascending by target.
    pub(super) fn shared_targets<'l>(
        &'l self,
        link: &'l Link,
    ) -> impl Iterator<Item = (u32, Range<usize>, Range<usize>)> + 'l {
        let (_, ref_index) = self.reference_times(link.reference);
        self.obs.radars[link.subject].by_target.common(ref_index)
    }

    /// Whether either radar of `link` associated its plots of `target` rather than
    /// reading its address.
    pub(super) fn gated(&self, link: &Link, target: u32) -> bool {
        self.obs.gated.contains(&(link.subject, target))
            || matches!(link.reference, Source::Radar(r) if self.obs.gated.contains(&(r, target)))
    }

    /// Calls `on` with every subject plot of `srange` (one target's) that aligns with the
    /// reference samples `rrange` once `shift_s` is added to the subject's times.
    pub(super) fn target_pairs(
        &self,
        link: &Link,
        shift_s: f64,
        srange: Range<usize>,
        rrange: Range<usize>,
        mut on: impl FnMut(PairRef),
    ) {
        let max_gap = self.reg().max_gap_s;
        let subject = &self.obs.radars[link.subject];
        let (ref_times, _) = self.reference_times(link.reference);
        let mut aligner = Aligner::new(&ref_times[rrange.clone()]);
        for s in srange {
            let tau = subject.samples[s].time_s + shift_s;
            if let Some(seg) = aligner.at(tau, max_gap) {
                let seg = Segment {
                    k0: seg.k0 + rrange.start,
                    k1: seg.k1 + rrange.start,
                    alpha: seg.alpha,
                };
                on(PairRef::new(s, &seg));
            }
        }
    }

    /// The start stages' pairs where a link has at least twice [`START_PAIRS`]: every
    /// `stride`-th pair of each link (a fixed stride: deterministic), so that they cost a
    /// fraction of a pass. `None` when no link is that large, or when a time offset is
    /// estimated (the pairs are realigned at every step).
    pub(super) fn start_sample(&self, pairs: &[LinkPairs]) -> Option<Vec<LinkPairs>> {
        let stride = |lp: &LinkPairs| {
            let n = lp.pairs.len();
            if n >= 2 * START_PAIRS {
                n.div_ceil(START_PAIRS)
            } else {
                1
            }
        };
        if self.estimates_time || pairs.iter().all(|lp| stride(lp) == 1) {
            return None;
        }
        Some(pairs.iter().map(|lp| lp.every(stride(lp))).collect())
    }

    /// Every link's pairs and their runs by target: from the times alone.
    pub(super) fn align(&self, params: &[BiasVector]) -> Vec<Aligned> {
        self.links
            .iter()
            .map(|link| self.link_pairs(link, params))
            .collect()
    }

    /// A link's pairs, and their runs by target: target by target on every core (a
    /// target's pairs are its own), joined in target order, so the same pairs in the same
    /// order whatever the thread count.
    pub(super) fn link_pairs(&self, link: &Link, params: &[BiasVector]) -> Aligned {
        let shift = Self::time_offset(params, link.reference)
            - params[link.subject][Param::TimeOffset.slot()];
        let targets: Vec<_> = self.shared_targets(link).collect();
        let by_target: Vec<Vec<PairRef>> = targets
            .par_iter()
            .map(|(_, srange, rrange)| {
                let mut pairs = Vec::new();
                self.target_pairs(link, shift, srange.clone(), rrange.clone(), |p| {
                    pairs.push(p)
                });
                pairs
            })
            .collect();
        let mut pairs = Vec::with_capacity(by_target.iter().map(Vec::len).sum());
        let mut runs: Vec<TargetRun> = Vec::new();
        for ((target, _, _), mine) in targets.into_iter().zip(by_target) {
            if mine.is_empty() {
                continue;
            }
            pairs.extend(mine);
            runs.push(TargetRun {
                target,
                end: pairs.len() as u32,
                gated: self.gated(link, target),
            });
        }
        Aligned { pairs, runs }
    }

    /// Number of pairs each link would have with zero biases (the graph's edge weight).
    pub fn count_pairs(&self) -> Vec<usize> {
        self.links
            .par_iter()
            .map(|link| {
                let mut n = 0;
                for (_, srange, rrange) in self.shared_targets(link) {
                    self.target_pairs(link, 0.0, srange, rrange, |_| n += 1);
                }
                n
            })
            .collect()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::alignment::Segment;

    #[test]
    fn a_sample_keeps_every_strideth_pair_with_its_target() {
        let runs = [(7, 3), (9, 4), (3, 10), (5, 11)];
        let mut lp = LinkPairs::default();
        for (target, n) in runs {
            for _ in 0..n {
                lp.pairs.push(PairRef::new(
                    lp.pairs.len(),
                    &Segment {
                        k0: 0,
                        k1: 1,
                        alpha: 0.5,
                    },
                ));
            }
            lp.runs.push(TargetRun {
                target,
                end: lp.pairs.len() as u32,
                gated: target == 9,
            });
        }
        let target_of = |lp: &LinkPairs, pi: usize| {
            lp.runs[lp.runs.partition_point(|r| r.end as usize <= pi)].target
        };
        for stride in 1..=12 {
            let sample = lp.every(stride);
            assert_eq!(sample.pairs.len(), lp.pairs.len().div_ceil(stride));
            assert_eq!(sample.runs.last().unwrap().end as usize, sample.pairs.len());
            for (i, p) in sample.pairs.iter().enumerate() {
                assert_eq!(p.s(), i * stride);
                assert_eq!(target_of(&sample, i), target_of(&lp, i * stride));
            }
            // No empty run: each ends past the one before.
            assert!(sample.runs.windows(2).all(|w| w[0].end < w[1].end));
        }
    }
}
