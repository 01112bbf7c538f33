//! The passes: one evaluation of every pair into the normal equations, in full or,
//! against a reference that does not move, in the fused scalar path.

use std::ops::Range;

use nalgebra::{DMatrix, Matrix2, Matrix2x3, SMatrix, Vector2, Vector3};
use rayon::prelude::*;

use super::evaluate::PairEval;
use super::locate::{RadarLocated, rotated};
use super::pairs::{FixedPair, LinkPairs, RunCursor};
use super::{LinkStats, PAIRS_A_TASK, Problem, Source};
use crate::alignment::PlotSample;
use crate::domain::params::{BiasVector, N_PARAMS, Param};
use crate::geometry::SiteGeometry;
use crate::network::Weighting;
use crate::registration::rows::{PairRows, Upper};
use crate::registration::sparse::{LinkBlocks, Matrix12, Vector12};

/// Cauchy loss scale, in units of the pair's Mahalanobis distance.
const CAUCHY_C2: f64 = 9.0;

/// One pass over a link evaluated in full (see [`Problem::full_link`]).
pub(super) struct FullPass<'p, 'a> {
    pub(super) problem: &'p Problem<'a>,
    pub(super) li: usize,
    pub(super) params: &'p [BiasVector],
    pub(super) lp: &'p LinkPairs,
    pub(super) located: &'p [RadarLocated],
    pub(super) stage: Stage,
    pub(super) keep: Option<&'p [bool]>,
}

impl FullPass<'_, '_> {
    /// Sums the pairs over the `K` block columns `columns` (ascending), then puts the
    /// sums in their places of the link's 12×12 block.
    pub(super) fn run<const K: usize>(&self, columns: &[usize]) -> LinkSum {
        let problem = self.problem;
        let cols: [usize; K] = std::array::from_fn(|i| columns[i]);
        let ctx = problem.link_context(self.li, self.params);
        let gate_chi2 = problem.reg().gate_chi2;
        let mut sum = LinkSum::new(self.lp.pairs.len());
        let mut runs = RunCursor::new(&self.lp.runs, 0);
        for (pi, pair) in self.lp.pairs.iter().enumerate() {
            let dropped = self.keep.is_some_and(|k| !k[pi]);
            sum.stats.rejected += usize::from(dropped);
            let Some(pe) = problem.eval_pair::<false, true, true>(
                &ctx,
                self.params,
                self.located,
                pair,
                self.lp.proj.get(pi),
            ) else {
                continue;
            };
            let inlier = pe.d2 <= gate_chi2;
            sum.inliers[pi] = inlier;
            let Some(role) = Role::of(!dropped, inlier, self.keep.is_some()) else {
                continue;
            };
            let r2 = pe.r.norm_squared();
            if role.kept {
                sum.count(runs.gated(pi), r2, pe.d2);
            }
            let robust = sum
                .weigh(role, self.stage, pe.d2, r2, problem.weighting)
                .powi(2);
            let w = match (self.stage, problem.weighting) {
                (Stage::Plain, Weighting::Unweighted) => Matrix2::identity(),
                _ => pe.s_inv * robust,
            };
            let j = SMatrix::<f64, 2, K>::from_fn(|r, c| pe.j[(r, cols[c])]);
            let wj = w * j;
            sum.add::<K>(role, &(j.transpose() * wj), &(wj.transpose() * pe.r));
        }
        sum.spread(&cols);
        sum
    }
}

impl FixedPair {
    /// The pair of `sample`, whose azimuth has sine and cosine `sin_cos_az`, as `pe`
    /// evaluated it.
    pub(super) fn new(
        sample: &PlotSample,
        sin_cos_az: (f64, f64),
        pe: &PairEval,
    ) -> Option<FixedPair> {
        let [u_xx, u_xy, u_yy] = whitening(&pe.s_inv)?;
        let (sin_az, cos_az) = sin_cos_az;
        Some(FixedPair {
            range_m: sample.range_m,
            sin_az,
            cos_az,
            reference_e_m: pe.reference_en.x,
            reference_n_m: pe.reference_en.y,
            u_xx,
            u_xy,
            u_yy,
        })
    }
}

/// The whitening U = Lᵀ of a pair's weight S⁻¹ = L Lᵀ as `[u_xx, u_xy, u_yy]`; `None`
/// where S⁻¹ is not positive definite. The operations of nalgebra's Cholesky, in its
/// order (the same bits), without its general loops and its copy of L: in the freeze,
/// once a pair, the general one took 12 % of the phase (perf, the pairwise bench).
pub(super) fn whitening(s_inv: &Matrix2<f64>) -> Option<[f64; 3]> {
    // As nalgebra: zero, negative or NaN has no root.
    let root = |v: f64| (v > 0.0).then(|| v.sqrt());
    let u_xx = root(s_inv[(0, 0)])?;
    let u_xy = s_inv[(1, 0)] / u_xx;
    let u_yy = root(-u_xy * u_xy + s_inv[(1, 1)])?;
    Some([u_xx, u_xy, u_yy])
}

/// One link's share of a pass: its 12×12 block (subject slots, then the reference
/// radar's), the gradient, the figures, and which pairs lie within the χ² gate at the
/// pass's biases.
pub(super) struct LinkSum {
    pub(super) a: Matrix12,
    pub(super) g: Vector12,
    pub(super) stats: LinkStats,
    pub(super) objective: f64,
    pub(super) inliers: Vec<bool>,
    /// What re-gating at this pass's own inliers adds: the pairs that enter the gate
    /// minus those that leave it (so a new gate needs no second pass).
    pub(super) moved: Moved,
}

/// The normal equations' change when a pass's own inliers become the gate.
#[derive(Clone, Default)]
pub(super) struct Moved {
    pub(super) a: Matrix12,
    pub(super) g: Vector12,
    pub(super) objective: f64,
}

/// Where a pair's terms go: the normal equations of the gate in force, and/or the
/// change to the gate at this pass's inliers (+1 entering, −1 leaving).
#[derive(Clone, Copy)]
pub(super) struct Role {
    pub(super) kept: bool,
    pub(super) moved: f64,
}

impl Role {
    /// `None` when the pair counts for neither.
    pub(super) fn of(kept: bool, inlier: bool, regating: bool) -> Option<Role> {
        let moved = match (regating, kept, inlier) {
            (true, true, false) => -1.0,
            (true, false, true) => 1.0,
            _ => 0.0,
        };
        (kept || moved != 0.0).then_some(Role { kept, moved })
    }
}

impl Normal {
    pub(super) fn pairs(&self) -> usize {
        self.links.iter().map(|l| l.pairs).sum()
    }
}

impl LinkSum {
    pub(super) fn new(pairs: usize) -> LinkSum {
        LinkSum {
            a: Matrix12::zeros(),
            g: Vector12::zeros(),
            stats: LinkStats::default(),
            objective: 0.0,
            inliers: vec![false; pairs],
            moved: Moved::default(),
        }
    }

    /// One evaluated pair by the stage: the factor of its whitened residual (robust) or
    /// the plain weighting, its objective term added where its role says.
    pub(super) fn weigh(
        &mut self,
        role: Role,
        stage: Stage,
        d2: f64,
        r2_m2: f64,
        weighting: Weighting,
    ) -> f64 {
        let (k, term) = match (stage, weighting) {
            (Stage::Robust, _) => (
                (1.0 / (1.0 + d2 / CAUCHY_C2)).sqrt(),
                CAUCHY_C2 * (1.0 + d2 / CAUCHY_C2).ln(),
            ),
            (Stage::Start, _) | (Stage::Plain, Weighting::Covariance) => (1.0, d2),
            (Stage::Plain, Weighting::Unweighted) => (1.0, r2_m2),
        };
        if role.kept {
            self.objective += term;
        }
        self.moved.objective += role.moved * term;
        k
    }

    /// Adds one pair's block of the first `K` slots where its role says.
    pub(super) fn add<const K: usize>(
        &mut self,
        role: Role,
        a: &SMatrix<f64, K, K>,
        g: &SMatrix<f64, K, 1>,
    ) {
        if role.kept {
            let mut block = self.a.fixed_view_mut::<K, K>(0, 0);
            block += a;
            let mut rows = self.g.fixed_rows_mut::<K>(0);
            rows += g;
        }
        if role.moved != 0.0 {
            let mut block = self.moved.a.fixed_view_mut::<K, K>(0, 0);
            block += a * role.moved;
            let mut rows = self.moved.g.fixed_rows_mut::<K>(0);
            rows += g * role.moved;
        }
    }

    /// Moves sums made over the first `columns.len()` rows and columns to the block's
    /// `columns`.
    pub(super) fn spread(&mut self, columns: &[usize]) {
        for (a, g) in [
            (&mut self.a, &mut self.g),
            (&mut self.moved.a, &mut self.moved.g),
        ] {
            let (compact_a, compact_g) = (*a, *g);
            *a = Matrix12::zeros();
            *g = Vector12::zeros();
            for (i, &ci) in columns.iter().enumerate() {
                g[ci] = compact_g[i];
                for (j, &cj) in columns.iter().enumerate() {
                    a[(ci, cj)] = compact_a[(i, j)];
                }
            }
        }
    }

    pub(super) fn count(&mut self, gated: bool, r2_m2: f64, d2: f64) {
        self.stats.pairs += 1;
        self.stats.gated += usize::from(gated);
        self.stats.sum_sq_m2 += r2_m2;
        self.stats.chi2 += d2;
    }
}

#[derive(Clone, Copy, PartialEq)]
pub(super) enum Stage {
    /// Least squares over every pair, to the robust stage's tolerance: from far away
    /// (biases of hundreds of metres against the noise) the Cauchy loss weighs nearly
    /// every pair down alike and creeps; the plain solve gets near in a few steps.
    Start,
    Robust,
    Plain,
}

pub(super) struct Normal {
    pub(super) eq: LinkBlocks,
    pub(super) objective: f64,
    pub(super) links: Vec<LinkStats>,
    /// Per link, by pair: within the χ² gate at this pass's biases.
    pub(super) inliers: Vec<Vec<bool>>,
    /// What `inliers` as the gate would change.
    pub(super) moved: GateChange,
}

/// N, b and the objective added when a pass's own inliers become the gate.
#[derive(Default)]
pub(super) struct GateChange {
    pub(super) eq: LinkBlocks,
    pub(super) objective: f64,
}

/// One pass of a link against a fixed reference, in scalars: the subject plot located
/// by rotating its precomputed azimuth sine and cosine (in the flat frame in closed form,
/// `Located` and `jacobian` written out; on the ellipsoid through
/// [`SiteGeometry::locate_from`]), whitened, into the normal rows of the first `N`
/// slots (range, azimuth, site east, north, and gain when it is estimated; the time slot
/// never enters a frozen link).
pub(super) struct FixedPass<'p> {
    pub(super) site: &'p SiteGeometry,
    /// The subject's plots (their altitudes, on the ellipsoid).
    pub(super) samples: &'p [PlotSample],
    pub(super) bias: &'p BiasVector,
    /// The true site under the bias.
    pub(super) site_m: Vector3<f64>,
    pub(super) sin_d: f64,
    pub(super) cos_d: f64,
    pub(super) inv_gain: f64,
    pub(super) range_offset_m: f64,
    pub(super) gate_chi2: f64,
    pub(super) unweighted: bool,
    pub(super) stage: Stage,
    pub(super) weighting: Weighting,
}

/// One chunk's share of a frozen link's pass: its figures and objective (in a
/// [`LinkSum`] without flags), and the sums of the gate in force and of its change.
pub(super) struct ChunkSum<const N: usize> {
    pub(super) figures: LinkSum,
    pub(super) kept: Upper<N>,
    pub(super) moved: Upper<N>,
}

impl FixedPass<'_> {
    /// Residual and ∂position/∂(range offset, azimuth, site east, site north, gain) of
    /// one pair in its plane; `None` when the plot cannot be located. Inlined into the
    /// pass (perf: returned through the stack, the pass's loads of it waited on the
    /// stores that wrote it); the ellipsoid's case stays a call.
    #[inline(always)]
    pub(super) fn residual(
        &self,
        fp: &FixedPair,
        plane: Option<(&Matrix2x3<f64>, f64)>,
    ) -> Option<(Vector2<f64>, [Vector2<f64>; 5])> {
        let (st, ct) = rotated(fp.sin_az, fp.cos_az, self.sin_d, self.cos_d);
        let rho = (fp.range_m - self.range_offset_m) * self.inv_gain;
        match plane {
            None => {
                if rho.is_nan() || rho <= 0.0 {
                    return None;
                }
                let r = Vector2::new(
                    self.site_m.x + rho * st - fp.reference_e_m,
                    self.site_m.y + rho * ct - fp.reference_n_m,
                );
                let d_range = Vector2::new(st, ct) * self.inv_gain;
                Some((
                    r,
                    [
                        -d_range,
                        Vector2::new(-rho * ct, rho * st),
                        Vector2::new(1.0, 0.0),
                        Vector2::new(0.0, 1.0),
                        -d_range * rho,
                    ],
                ))
            }
            Some((e, altitude_m)) => self.on_ellipsoid(fp, e, altitude_m, rho, st, ct),
        }
    }

    /// [`Self::residual`] on the ellipsoid, the plot at true range `rho` and true
    /// azimuth sine and cosine `st`, `ct`.
    #[inline(never)]
    pub(super) fn on_ellipsoid(
        &self,
        fp: &FixedPair,
        e: &Matrix2x3<f64>,
        altitude_m: f64,
        rho: f64,
        st: f64,
        ct: f64,
    ) -> Option<(Vector2<f64>, [Vector2<f64>; 5])> {
        let ls = self
            .site
            .locate_from(&self.site_m, rho, st, ct, altitude_m)?;
        let js = e * ls.jacobian(self.site, self.bias);
        let position: Vector2<f64> = e * ls.position;
        Some((
            position - Vector2::new(fp.reference_e_m, fp.reference_n_m),
            std::array::from_fn(|i| js.column(i).into_owned()),
        ))
    }

    /// The whole link, in fixed chunks of [`PAIRS_A_TASK`] pairs on every core, summed
    /// chunk by chunk in order: the result does not depend on the thread count.
    pub(super) fn link<const N: usize>(&self, lp: &LinkPairs, keep: Option<&[bool]>) -> LinkSum {
        let mut sum = LinkSum::new(lp.pairs.len());
        let parts: Vec<ChunkSum<N>> = sum
            .inliers
            .par_chunks_mut(PAIRS_A_TASK)
            .enumerate()
            .map(|(c, inliers)| {
                let start = c * PAIRS_A_TASK;
                let mut part = ChunkSum {
                    figures: LinkSum::new(0),
                    kept: Upper::new(),
                    moved: Upper::new(),
                };
                let range = start..start + inliers.len();
                // The robust stage's curvature term, compiled in only where it is used.
                if self.stage == Stage::Robust {
                    self.run::<N, true>(lp, keep, range, inliers, &mut part);
                } else {
                    self.run::<N, false>(lp, keep, range, inliers, &mut part);
                }
                part
            })
            .collect();
        let (mut kept, mut moved) = (Upper::<N>::new(), Upper::<N>::new());
        for part in parts {
            sum.stats.add(&part.figures.stats);
            sum.objective += part.figures.objective;
            sum.moved.objective += part.figures.moved.objective;
            kept.merge(&part.kept);
            moved.merge(&part.moved);
        }
        kept.into_block(&mut sum.a, &mut sum.g);
        moved.into_block(&mut sum.moved.a, &mut sum.moved.g);
        sum
    }

    /// Pairs `range` of a link into `part` (figures, kept and moved sums); their
    /// inlier flags into `inliers`.
    pub(super) fn run<const N: usize, const CURVED: bool>(
        &self,
        lp: &LinkPairs,
        keep: Option<&[bool]>,
        range: Range<usize>,
        inliers: &mut [bool],
        part: &mut ChunkSum<N>,
    ) {
        let ChunkSum {
            figures: sum,
            kept,
            moved,
        } = part;
        // The target run the chunk starts in, walked here rather than by a RunCursor,
        // which cost this loop 6 M more instructions a pairwise registration (callgrind).
        let mut run = lp.runs.partition_point(|r| r.end as usize <= range.start);
        for ((pi, fp), inlier_out) in range.clone().zip(&lp.fixed[range]).zip(inliers) {
            while lp.runs[run].end as usize <= pi {
                run += 1;
            }
            let dropped = keep.is_some_and(|k| !k[pi]);
            // On the ellipsoid: the pair's plane and the plot's altitude.
            let plane = lp
                .proj
                .get(pi)
                .map(|e| (e, self.samples[lp.pairs[pi].s()].altitude_m));
            let Some((r, cols)) = self.residual(fp, plane) else {
                sum.stats.rejected += usize::from(dropped);
                continue;
            };
            let (a, b, c) = (fp.u_xx, fp.u_xy, fp.u_yy);
            let (w0, w1) = (a * r.x + b * r.y, c * r.y);
            let d2 = w0 * w0 + w1 * w1;
            let inlier = d2 <= self.gate_chi2;
            *inlier_out = inlier;
            sum.stats.rejected += usize::from(dropped);
            let Some(role) = Role::of(!dropped, inlier, keep.is_some()) else {
                continue;
            };
            let r2 = r.norm_squared();
            if role.kept {
                sum.count(lp.runs[run].gated, r2, d2);
            }
            let k = sum.weigh(role, self.stage, d2, r2, self.weighting);
            let (u, (e0, e1)) = if self.unweighted {
                ((1.0, 0.0, 1.0), (r.x, r.y))
            } else {
                ((a * k, b * k, c * k), (w0 * k, w1 * k))
            };
            let mut jx = [0.0; N];
            let mut jy = [0.0; N];
            let mut t = [0.0; N];
            for i in 0..N {
                jx[i] = u.0 * cols[i].x + u.1 * cols[i].y;
                jy[i] = u.2 * cols[i].y;
                t[i] = jx[i] * e0 + jy[i] * e1;
            }
            // The Cauchy loss's curvature along the residual is below its weight
            // (negative beyond d² = c²): Newton's term for it, clamped at zero, so the
            // robust start converges like Newton, not like reweighting.
            let radial = if CURVED && d2 > 0.0 {
                let w = k * k;
                (0.5 * w).min(2.0 * w * w * d2 / CAUCHY_C2) / (w * w * d2)
            } else {
                0.0
            };
            let rows = PairRows { jx, jy, t, radial };
            if role.kept {
                kept.add::<CURVED>(&rows, 1.0);
            }
            if role.moved != 0.0 {
                moved.add_rare::<CURVED>(&rows, role.moved);
            }
        }
    }
}

impl Problem<'_> {
    /// One pass over every pair at `params`: the normal equations of `stage` over the
    /// pairs `gate` keeps, and which pairs lie within the χ² gate at `params` (the next
    /// gate, without another pass). Links frozen against a fixed reference take the fused
    /// path ([`Self::fixed_link`]); the others, and every link when `full`, are
    /// evaluated in full (both sides' slots, fixed radars too). Links are summed on every
    /// core, each into its own block: the result does not depend on the thread count.
    pub(super) fn accumulate(
        &self,
        params: &[BiasVector],
        pairs: &[LinkPairs],
        located: &[RadarLocated],
        stage: Stage,
        gate: Option<&[Vec<bool>]>,
        full: bool,
    ) -> Normal {
        let sums: Vec<LinkSum> = (0..self.links.len())
            .into_par_iter()
            .map(|li| {
                let lp = &pairs[li];
                let keep = gate.map(|g| g[li].as_slice());
                if !full && !lp.fixed.is_empty() {
                    self.fixed_link(li, params, lp, stage, keep)
                } else {
                    self.full_link(li, params, lp, located, stage, keep, full)
                }
            })
            .collect();
        let links = sums.len();
        let mut normal = Normal {
            eq: LinkBlocks::default(),
            objective: 0.0,
            links: Vec::with_capacity(links),
            inliers: Vec::with_capacity(links),
            moved: GateChange {
                eq: LinkBlocks::default(),
                objective: 0.0,
            },
        };
        for sum in sums {
            normal.objective += sum.objective;
            normal.moved.objective += sum.moved.objective;
            normal.eq.a.push(sum.a);
            normal.eq.g.push(sum.g);
            normal.moved.eq.a.push(sum.moved.a);
            normal.moved.eq.g.push(sum.moved.g);
            normal.links.push(sum.stats);
            normal.inliers.push(sum.inliers);
        }
        normal
    }

    /// Σ Jᵀ W J between the unknowns and each fixed radar's six slots, summed over the
    /// links that touch it (from a pass evaluated in full).
    pub(super) fn cross(&self, eq: &LinkBlocks) -> Vec<(usize, DMatrix<f64>)> {
        let mut cross: Vec<(usize, DMatrix<f64>)> = Vec::new();
        for (li, link) in self.links.iter().enumerate() {
            let sides = [
                Some(link.subject),
                match link.reference {
                    Source::Radar(r) => Some(r),
                    Source::Reference => None,
                },
            ];
            for (side, radar) in sides.into_iter().enumerate() {
                let Some(r) = radar.filter(|&r| self.blocks[r].is_none()) else {
                    continue;
                };
                let at = match cross.iter().position(|(q, _)| *q == r) {
                    Some(at) => at,
                    None => {
                        cross.push((r, DMatrix::zeros(self.n_unknowns, N_PARAMS)));
                        cross.len() - 1
                    }
                };
                let x = &mut cross[at].1;
                for &(k, gi) in self.layout.scatter(li) {
                    for slot in 0..N_PARAMS {
                        x[(gi, slot)] += eq.a[li][(k, 6 * side + slot)];
                    }
                }
            }
        }
        cross
    }

    /// A link evaluated in full: both sides located at `params`, weights afresh. A pass
    /// sums only the block's columns the layout scatters (the free radars' estimated
    /// slots: 8 of 12 for two free four-parameter radars); `both_sides` (the cross terms
    /// with fixed radars) adds all six slots of a fixed radar's side.
    #[allow(clippy::too_many_arguments)]
    pub(super) fn full_link(
        &self,
        li: usize,
        params: &[BiasVector],
        lp: &LinkPairs,
        located: &[RadarLocated],
        stage: Stage,
        keep: Option<&[bool]>,
        both_sides: bool,
    ) -> LinkSum {
        let link = &self.links[li];
        let mut columns: Vec<usize> = self.layout.scatter(li).iter().map(|&(k, _)| k).collect();
        if both_sides {
            // The cross terms: every slot of a side whose radar is fixed.
            let sides = [Some(link.subject), link.reference.radar()];
            for (side, radar) in sides.into_iter().enumerate() {
                if radar.is_some_and(|r| self.blocks[r].is_none()) {
                    columns.extend(6 * side..6 * side + N_PARAMS);
                }
            }
        }
        columns.sort_unstable();
        columns.dedup();
        let pass = FullPass {
            problem: self,
            li,
            params,
            lp,
            located,
            stage,
            keep,
        };
        // The sizes of the block that occur (four or five parameters a radar, one or
        // two free sides, a time offset); any other is summed over all twelve columns.
        match columns.len() {
            4 => pass.run::<4>(&columns),
            5 => pass.run::<5>(&columns),
            6 => pass.run::<6>(&columns),
            8 => pass.run::<8>(&columns),
            10 => pass.run::<10>(&columns),
            _ => pass.run::<12>(&(0..12).collect::<Vec<_>>()),
        }
    }

    /// A link against a fixed reference in one fused pass per pair: locate the subject
    /// plot (rotating its precomputed azimuth sine and cosine), residual, Jacobian,
    /// whitened, into the subject's 6×6 block; no allocation beyond the inlier flags.
    pub(super) fn fixed_link(
        &self,
        li: usize,
        params: &[BiasVector],
        lp: &LinkPairs,
        stage: Stage,
        keep: Option<&[bool]>,
    ) -> LinkSum {
        let link = &self.links[li];
        let cfg = &self.network.radars[link.subject];
        let bias = &params[link.subject];
        // The true site and the bias's rotation, as the freeze and the covariance have them.
        let ctx = self.link_context(li, params);
        let (sin_d, cos_d) = ctx.subject_sin_cos_d;
        let gain = 1.0 + bias[Param::RangeGain.slot()];
        let range_offset_m = bias[Param::RangeOffset.slot()];
        let pass = FixedPass {
            site: &cfg.site,
            samples: &self.obs.radars[link.subject].samples,
            bias,
            site_m: ctx.subject_site_m,
            sin_d,
            cos_d,
            inv_gain: 1.0 / gain,
            range_offset_m,
            gate_chi2: self.reg().gate_chi2,
            unweighted: stage == Stage::Plain && self.weighting == Weighting::Unweighted,
            stage,
            weighting: self.weighting,
        };
        if cfg.estimate.params().any(|p| p == Param::RangeGain) {
            pass.link::<5>(lp, keep)
        } else {
            pass.link::<4>(lp, keep)
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    proptest::proptest! {
        /// The closed-form whitening is nalgebra's Cholesky bit for bit, and fails where
        /// it fails (not positive definite, zero, NaN).
        #[test]
        fn whitening_is_nalgebras_cholesky_bit_for_bit(
            xx in -1e-3f64..1e-2,
            xy in -1e-2f64..1e-2,
            yy in -1e-3f64..1e-2,
            scale in -12i32..12,
        ) {
            let k = 10f64.powi(scale);
            let s_inv = Matrix2::new(xx * k, xy * k, xy * k, yy * k);
            let want = s_inv.cholesky().map(|c| {
                let l = c.l();
                [l[(0, 0)], l[(1, 0)], l[(1, 1)]].map(f64::to_bits)
            });
            proptest::prop_assert_eq!(whitening(&s_inv).map(|u| u.map(f64::to_bits)), want);
        }
    }

    #[test]
    fn whitening_refuses_what_cholesky_refuses() {
        for bad in [
            Matrix2::zeros(),
            Matrix2::from_element(f64::NAN),
            Matrix2::new(1.0, 2.0, 2.0, 1.0),
        ] {
            assert_eq!(whitening(&bad), None);
            assert!(bad.cholesky().is_none());
        }
    }
}
