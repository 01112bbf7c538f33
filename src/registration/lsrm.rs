//! The least squares registration method: a weighted Gauss-Newton adjustment of the
//! seed's objective f = Σ (P_i² + Q_i²), generalised to any set of links (subject radar
//! against a reference radar or against GPS/ADS-B reference data) and any set of free
//! radars. Sequential registration is one free radar against a fixed neighbour; joint
//! registration is every radar at once.
//!
//! Each pair's residual is taken in the local east/north plane and weighted by the
//! inverse of the sum of both position covariances (the subject plot's, and the
//! interpolated reference's). A Cauchy-weighted first pass finds the outliers, a χ² gate
//! removes them, and a plain weighted solve on the inliers gives the estimate and its
//! covariance.

use std::collections::BTreeMap;
use std::ops::Range;
use std::sync::Arc;

use nalgebra::{
    DMatrix, DVector, Matrix2, Matrix2x3, Matrix2x6, Matrix6, Matrix6x2, SMatrix, Vector2, Vector3,
};
use rayon::prelude::*;

use crate::alignment::{Aligner, Groups, Observations, PlotSample, Segment};
use crate::config::{Config, RegistrationConfig, Weighting};
use crate::domain::params::{BiasCovariance, BiasVector, N_PARAMS, Param, true_range_m};
use crate::geometry::{Frame, Located, SiteGeometry, east_north_projection};
use crate::registration::noise::{Component, LinkSums, Piece, VarianceSums};
use crate::registration::rows::{Columns, PairRows, Product, Upper};
use crate::registration::sparse::{Factor, Layout, LinkBlocks, Matrix12, Vector12};

mod cross_fit;
mod reference_fit;
mod subject_sums;
pub use cross_fit::{CrossFit, CrossFits};
pub use reference_fit::TargetFit;
pub use subject_sums::{LinkSide, SubjectSums};

type Matrix2x12 = SMatrix<f64, 2, 12>;
/// The sandwich covariance's meat by pair of free radars (a ≤ b), in their six slots.
type Meat = BTreeMap<(usize, usize), Matrix6<f64>>;
/// A target's pairs: (link, range of its pairs), link by link.
type TargetRuns = Vec<(usize, Range<usize>)>;

/// Cauchy loss scale, in units of the pair's Mahalanobis distance.
const CAUCHY_C2: f64 = 9.0;
const MAX_ITERATIONS: usize = 40;
/// Re-gating rounds of the plain solve: the inliers settle in one or two.
const GATE_ROUNDS: usize = 4;
/// Convergence: the Gauss-Newton step is below this fraction of every unknown's sigma.
const CONVERGED_STEP: f64 = 1e-4;
/// Below this step (in sigmas) the line search tries the full step only.
const NEAR_STEP: f64 = 1e-3;
/// The robust start stops when its step would move a typical pair (whose share of the
/// information is one over pairs per unknown) by less than this fraction of its noise.
const ROBUST_SHIFT: f64 = 0.05;
/// Pairs a link's start stages (least squares, then robust) need: they only place the
/// first gate, which the plain solve then moves to its own fixed point, so a link of at
/// least twice as many starts on an evenly spaced sample of about this many.
const START_PAIRS: usize = 4096;
/// Pairs a link gives the noise estimate: a noise σ from 4 000 pairs is good to about 1 %.
const VARIANCE_PAIRS: usize = 4000;
/// Targets a task sums the sandwich's meat over (a fixed size: the sums' order does not
/// depend on the thread count).
const TARGETS_A_TASK: usize = 16;
/// Pairs (or plots) a task takes in a pass over one link (a fixed size: the same
/// reason).
const PAIRS_A_TASK: usize = 8192;
/// Pairs (or plots) a task takes where each is evaluated on its own and the results are
/// used in order (the noise sample): any size gives the same result.
const SAMPLE_PAIRS_A_TASK: usize = 1024;

/// What a subject radar's plots are compared with.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Source {
    Radar(usize),
    Reference,
}

impl Source {
    /// The radar, when the source is one.
    pub fn radar(self) -> Option<usize> {
        match self {
            Source::Radar(r) => Some(r),
            Source::Reference => None,
        }
    }
}

/// A (subject, reference) pairing whose plots enter the objective.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Link {
    pub subject: usize,
    pub reference: Source,
}

/// Inlier counts and fit figures of one link.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct LinkStats {
    pub pairs: usize,
    /// Of the pairs, those whose plots association paired (not an address).
    pub gated: usize,
    pub rejected: usize,
    /// Σ |residual|², m².
    pub sum_sq_m2: f64,
    /// Σ residualᵀ S⁻¹ residual.
    pub chi2: f64,
}

impl LinkStats {
    fn add(&mut self, other: &LinkStats) {
        self.pairs += other.pairs;
        self.gated += other.gated;
        self.rejected += other.rejected;
        self.sum_sq_m2 += other.sum_sq_m2;
        self.chi2 += other.chi2;
    }
}

/// ∂(a radar's six bias slots)/∂(range noise m, azimuth noise rad) of each of its plots:
/// what a chained estimate needs to account for plots used twice.
/// Kept in single precision, and only for the plots the estimate used (the others' is
/// zero: an anchor on 10 % ADS-B uses a tenth of its plots): it is kept for every
/// registered radar that a chain may still start from, and only ever enters a
/// correlation term of a covariance.
#[derive(Debug, Clone, Default)]
pub struct PlotSensitivity {
    /// Per plot, its row in `rows`, or [`PlotSensitivity::UNUSED`].
    index: Vec<u32>,
    rows: Vec<[f32; 12]>,
}

impl PlotSensitivity {
    const UNUSED: u32 = u32::MAX;

    fn of(sum: SensitivitySum) -> PlotSensitivity {
        PlotSensitivity {
            index: sum.index,
            rows: sum
                .rows
                .par_iter()
                .with_min_len(PAIRS_A_TASK)
                .map(|m| std::array::from_fn(|i| m[i] as f32))
                .collect(),
        }
    }

    /// Plot `k`'s, when the estimate used it.
    pub fn get(&self, k: usize) -> Option<Matrix6x2<f64>> {
        let row = *self.index.get(k)?;
        let m = self.rows.get(row as usize)?;
        Some(Matrix6x2::from_iterator(m.iter().map(|v| f64::from(*v))))
    }
}

/// A [`PlotSensitivity`] while it is summed (in double precision): a row for each plot
/// some pair used, in the order they were first met.
struct SensitivitySum {
    index: Vec<u32>,
    rows: Vec<Matrix6x2<f64>>,
}

impl SensitivitySum {
    fn new(plots: usize) -> SensitivitySum {
        SensitivitySum {
            index: vec![PlotSensitivity::UNUSED; plots],
            rows: Vec::new(),
        }
    }

    fn add(&mut self, plot: u32, u: &Matrix6x2<f64>) {
        let row = &mut self.index[plot as usize];
        if *row == PlotSensitivity::UNUSED {
            *row = u32::try_from(self.rows.len()).expect("fewer than 2³² plots a radar");
            self.rows.push(*u);
        } else {
            self.rows[*row as usize] += u;
        }
    }
}

/// The registered reference radar of a chained (sequential) estimate.
#[derive(Debug, Clone, Copy)]
pub struct Upstream<'u> {
    pub radar: usize,
    /// Its absolute covariance.
    pub covariance: &'u BiasCovariance,
    /// Its estimate's sensitivity to its own plots (absent for a fixed master).
    pub sensitivity: Option<&'u PlotSensitivity>,
}

/// The absolute covariance of a single-radar estimate, to first order in every plot's
/// noise: this link's own plots, the reference's uncertainty carried down the chain, and
/// the correlation between the two where the reference's plots were used for both.
#[derive(Debug, Clone)]
pub struct ChainCovariance {
    pub covariance: BiasCovariance,
    /// Absent when the solve was told no chain can start from the subject.
    pub sensitivity: Option<PlotSensitivity>,
}

/// Whether a radar may still be chained to a single-radar solve's subject, and so
/// needs the subject estimate's sensitivity to its own plots.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Downstream {
    /// Some radar not yet registered may be chained to it: the sensitivity is kept.
    MayChain,
    /// None can: the sensitivity is neither formed nor kept (a single link then folds
    /// its subject plots' noise pair by pair, each plot being in one pair).
    None,
}

impl Downstream {
    pub fn when(may_chain: bool) -> Downstream {
        if may_chain {
            Downstream::MayChain
        } else {
            Downstream::None
        }
    }
}

/// The result of one adjustment.
#[derive(Debug, Clone)]
pub struct Outcome {
    /// Every radar's bias; free radars at their estimate.
    pub params: Vec<BiasVector>,
    /// Per radar, the covariance of its free slots from this adjustment's data alone,
    /// scaled by max(1, χ²/dof) (zero for fixed radars): only these blocks are reported,
    /// so only these are computed.
    pub covariance: Vec<BiasCovariance>,
    /// For each fixed reference radar: ∂(unknowns)/∂(its six slots), to carry its own
    /// uncertainty into the estimate (one free radar: only those with an uncertainty
    /// to carry, a non-zero covariance or a plot sensitivity).
    pub sensitivity: Vec<(usize, DMatrix<f64>)>,
    /// Per radar: the condition number of its scaled information matrix (one free
    /// radar), or of its marginal covariance block as a correlation matrix (several);
    /// 1 for fixed radars.
    pub condition: Vec<f64>,
    pub links: Vec<LinkStats>,
    pub chi2_per_dof: f64,
    pub converged: bool,
    /// Present for single-link, single-radar problems (sequential registration).
    pub chain: Option<ChainCovariance>,
    /// Passes over its pairs the adjustment made (the figure its time scales with); a
    /// start stage's over a large link's sample (`START_PAIRS`) count as one each.
    pub passes: usize,
}

#[derive(Debug, Clone)]
struct Block {
    offset: usize,
    slots: Vec<usize>,
}

/// One radar's located plots, shared between iterations while the radar's bias is
/// fixed; empty for radars no link touches and for a frozen link's subject, whose plots
/// [`Problem::eval_pair`] locates pair by pair (see [`Problem::located_ahead`]).
type RadarLocated = std::sync::Arc<Vec<Option<Located>>>;

/// Subject plot `s` paired with the reference samples `k0`, `k1` it falls between
/// (absolute indices), in 32-bit indices: a pass holds one for every pair.
#[derive(Debug, Clone, Copy)]
struct PairRef {
    s: u32,
    k0: u32,
    k1: u32,
}

impl PairRef {
    fn new(s: usize, seg: &Segment) -> PairRef {
        let index = |i: usize| u32::try_from(i).expect("fewer than 2³² samples a source");
        PairRef {
            s: index(s),
            k0: index(seg.k0),
            k1: index(seg.k1),
        }
    }

    fn s(&self) -> usize {
        self.s as usize
    }

    fn k0(&self) -> usize {
        self.k0 as usize
    }

    fn k1(&self) -> usize {
        self.k1 as usize
    }
}

/// One target's consecutive pairs in a link.
#[derive(Debug, Clone, Copy)]
struct TargetRun {
    target: u32,
    /// One past the run's last pair.
    end: u32,
    /// Paired by association rather than identity (the same for every pair of a target).
    gated: bool,
}

/// A link's target runs walked alongside its pairs, in pair order.
struct RunCursor<'r> {
    runs: &'r [TargetRun],
    at: usize,
}

impl<'r> RunCursor<'r> {
    /// From the run pair `start` is in.
    fn new(runs: &'r [TargetRun], start: usize) -> Self {
        RunCursor {
            at: runs.partition_point(|r| r.end as usize <= start),
            runs,
        }
    }

    /// Whether pair `pi` (no earlier than the last one asked) was paired by association.
    #[inline(always)]
    fn gated(&mut self, pi: usize) -> bool {
        while self.runs[self.at].end as usize <= pi {
            self.at += 1;
        }
        self.runs[self.at].gated
    }
}

/// A link's pairs from the times alone, before any plot is located.
struct Aligned {
    pairs: Vec<PairRef>,
    /// The pairs' targets in runs; pairs are in target order.
    runs: Vec<TargetRun>,
}

/// Which plots [`Problem::relocate`] locates.
#[derive(Clone, Copy)]
enum Wanted<'u> {
    /// Every plot of a needed radar.
    Every,
    /// Per radar, only the plots a mask marks (no mask: every plot).
    Used(&'u [Option<Vec<bool>>]),
}

/// A link's aligned pairs ready for the passes.
#[derive(Debug, Clone, Default)]
struct LinkPairs {
    pairs: Vec<PairRef>,
    /// The pairs' targets in runs; pairs are in target order.
    runs: Vec<TargetRun>,
    /// East/north projection per pair (wgs84 only).
    proj: Vec<Matrix2x3<f64>>,
    /// Per pair, what one pass needs while the reference is fixed (empty otherwise).
    fixed: Vec<FixedPair>,
}

impl LinkPairs {
    /// Every `stride`-th pair (the first of each stride), with its runs, plane and frozen
    /// line.
    fn every(&self, stride: usize) -> LinkPairs {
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

/// One pass over a link evaluated in full (see [`Problem::full_link`]).
struct FullPass<'p, 'a> {
    problem: &'p Problem<'a>,
    li: usize,
    params: &'p [BiasVector],
    lp: &'p LinkPairs,
    located: &'p [RadarLocated],
    stage: Stage,
    keep: Option<&'p [bool]>,
}

impl FullPass<'_, '_> {
    /// Sums the pairs over the `K` block columns `columns` (ascending), then puts the
    /// sums in their places of the link's 12×12 block.
    fn run<const K: usize>(&self, columns: &[usize]) -> LinkSum {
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
struct FixedPair {
    /// NaN for a pair that cannot enter a pass (see [`FixedPair::UNUSABLE`]).
    range_m: f64,
    sin_az: f64,
    cos_az: f64,
    reference_e_m: f64,
    reference_n_m: f64,
    u_xx: f64,
    u_xy: f64,
    u_yy: f64,
}

impl FixedPair {
    /// A pair whose plot cannot be located or whose weight is singular: a NaN range
    /// locates nowhere, so a pass skips it like any plot that cannot be located.
    const UNUSABLE: FixedPair = FixedPair {
        range_m: f64::NAN,
        sin_az: 0.0,
        cos_az: 0.0,
        reference_e_m: 0.0,
        reference_n_m: 0.0,
        u_xx: 0.0,
        u_xy: 0.0,
        u_yy: 0.0,
    };

    /// The pair of `sample`, whose azimuth has sine and cosine `sin_cos_az`, as `pe`
    /// evaluated it.
    fn new(sample: &PlotSample, sin_cos_az: (f64, f64), pe: &PairEval) -> Option<FixedPair> {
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
fn whitening(s_inv: &Matrix2<f64>) -> Option<[f64; 3]> {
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
struct LinkSum {
    a: Matrix12,
    g: Vector12,
    stats: LinkStats,
    objective: f64,
    inliers: Vec<bool>,
    /// What re-gating at this pass's own inliers adds: the pairs that enter the gate
    /// minus those that leave it (so a new gate needs no second pass).
    moved: Moved,
}

/// The normal equations' change when a pass's own inliers become the gate.
#[derive(Clone, Default)]
struct Moved {
    a: Matrix12,
    g: Vector12,
    objective: f64,
}

/// Where a pair's terms go: the normal equations of the gate in force, and/or the
/// change to the gate at this pass's inliers (+1 entering, −1 leaving).
#[derive(Clone, Copy)]
struct Role {
    kept: bool,
    moved: f64,
}

impl Role {
    /// `None` when the pair counts for neither.
    fn of(kept: bool, inlier: bool, regating: bool) -> Option<Role> {
        let moved = match (regating, kept, inlier) {
            (true, true, false) => -1.0,
            (true, false, true) => 1.0,
            _ => 0.0,
        };
        (kept || moved != 0.0).then_some(Role { kept, moved })
    }
}

impl Normal {
    fn pairs(&self) -> usize {
        self.links.iter().map(|l| l.pairs).sum()
    }
}

impl LinkSum {
    fn new(pairs: usize) -> LinkSum {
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
    fn weigh(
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
    fn add<const K: usize>(&mut self, role: Role, a: &SMatrix<f64, K, K>, g: &SMatrix<f64, K, 1>) {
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
    fn spread(&mut self, columns: &[usize]) {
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

    fn count(&mut self, gated: bool, r2_m2: f64, d2: f64) {
        self.stats.pairs += 1;
        self.stats.gated += usize::from(gated);
        self.stats.sum_sq_m2 += r2_m2;
        self.stats.chi2 += d2;
    }
}

#[derive(Clone, Copy, PartialEq)]
enum Stage {
    /// Least squares over every pair, to the robust stage's tolerance: from far away
    /// (biases of hundreds of metres against the noise) the Cauchy loss weighs nearly
    /// every pair down alike and creeps; the plain solve gets near in a few steps.
    Start,
    Robust,
    Plain,
}

struct PairEval {
    /// The reference position in the pair's east/north plane.
    reference_en: Vector2<f64>,
    /// ∂r/∂(range, azimuth noise) of the subject plot and of the two reference samples
    /// (for reference data: ∂r/∂(east, north) position noise).
    a_s: Matrix2<f64>,
    a_r0: Matrix2<f64>,
    a_r1: Matrix2<f64>,
    r: Vector2<f64>,
    d2: f64,
    s_inv: Matrix2<f64>,
    /// ∂r/∂(subject slots, reference slots).
    j: Matrix2x12,
}

/// A link's whitened residuals (a sample), and the sampled pairs beyond the gate.
#[derive(Debug, Clone)]
pub struct LinkResiduals {
    pub link: Link,
    pub whitened: Vec<[f64; 2]>,
    pub outliers: usize,
}

/// A pair's east/north plane: the flat frame's own x/y (the first two rows, nothing to
/// multiply), or the tangent plane at the reference position (wgs84).
#[derive(Clone, Copy)]
struct Plane<'p>(Option<&'p Matrix2x3<f64>>);

impl Plane<'_> {
    fn vector(&self, v: &Vector3<f64>) -> Vector2<f64> {
        match self.0 {
            Some(e) => e * v,
            None => v.xy(),
        }
    }

    /// P Pᵀ: the plane's image of an isotropic covariance of unit variance.
    fn gram(&self) -> Matrix2<f64> {
        match self.0 {
            Some(e) => e * e.transpose(),
            None => Matrix2::identity(),
        }
    }

    fn located(&self, l: &Located) -> InPlane {
        InPlane {
            d_range: self.vector(&l.d_range),
            d_azimuth: self.vector(&l.d_azimuth),
            range_true_m: l.range_true_m,
        }
    }

    /// A site's east and north axes in the plane (where a site error moves a plot).
    fn site_axes(&self, site: &SiteGeometry) -> [Vector2<f64>; 2] {
        [
            self.vector(&site.basis.column(0).into_owned()),
            self.vector(&site.basis.column(1).into_owned()),
        ]
    }
}

/// A located plot's derivatives in a pair's plane (as [`Located`]'s, two rows).
#[derive(Clone, Copy)]
struct InPlane {
    d_range: Vector2<f64>,
    d_azimuth: Vector2<f64>,
    range_true_m: f64,
}

impl InPlane {
    /// Its position covariance from the radar's range and azimuth noise.
    fn covariance(&self, range_sigma_m: f64, azimuth_sigma_rad: f64) -> Matrix2<f64> {
        let r = self.d_range * range_sigma_m;
        let a = self.d_azimuth * azimuth_sigma_rad;
        r * r.transpose() + a * a.transpose()
    }

    /// ∂position/∂bias for the position-dependent slots, as [`Located::jacobian`].
    fn jacobian(&self, site_axes: &[Vector2<f64>; 2], bias: &BiasVector) -> Matrix2x6<f64> {
        let gain = 1.0 + bias[Param::RangeGain.slot()];
        let mut j = Matrix2x6::zeros();
        j.set_column(Param::RangeOffset.slot(), &(-self.d_range / gain));
        j.set_column(Param::AzimuthOffset.slot(), &(-self.d_azimuth));
        j.set_column(Param::SiteEast.slot(), &site_axes[0]);
        j.set_column(Param::SiteNorth.slot(), &site_axes[1]);
        j.set_column(
            Param::RangeGain.slot(),
            &(-self.d_range * (self.range_true_m / gain)),
        );
        j
    }

    /// ∂position/∂(range noise m, azimuth noise rad).
    fn noise_partials(&self, gain: f64) -> Matrix2<f64> {
        Matrix2::from_columns(&[self.d_range / gain, self.d_azimuth])
    }
}

/// One noise source's influence on the free radars' normal equations.
#[derive(Debug, Clone)]
struct Influence {
    blocks: Vec<(usize, Matrix6x2<f64>)>,
}

impl Influence {
    fn new() -> Self {
        Influence { blocks: Vec::new() }
    }

    fn add(&mut self, radar: usize, m: Matrix6x2<f64>) {
        match self.blocks.iter_mut().find(|(r, _)| *r == radar) {
            Some((_, b)) => *b += m,
            None => self.blocks.push((radar, m)),
        }
    }
}

/// What [`Problem::single_covariance`] finds besides the chain covariance.
struct SingleFigures {
    covariance: DMatrix<f64>,
    sensitivity: Vec<(usize, DMatrix<f64>)>,
    condition: f64,
    stats: Vec<LinkStats>,
    chi2_per_dof: f64,
}

/// What one reference radar's link adds to a single-radar covariance: the cross terms
/// Σ Jᵀ W J_ref to its six slots, and Σ over its plots of u Σ gᵀ (g its own estimate's
/// sensitivity to them).
struct ReferenceTerms {
    radar: usize,
    cross: Matrix6<f64>,
    shared: Matrix6<f64>,
}

/// A task's share of one link in [`Problem::single_covariance`].
struct CovariancePart {
    stats: LinkStats,
    a: Matrix6<f64>,
    meat: Matrix6<f64>,
    cross: Matrix6<f64>,
    shared: Matrix6<f64>,
    /// The subject plots' sensitivity terms, in pair order.
    sensitivity: Vec<PlotTerm>,
}

/// One subject plot's term of its sensitivity, from one pair.
struct PlotTerm {
    plot: u32,
    term: Matrix6x2<f64>,
}

/// One task's sums in [`Problem::covariance_part`] over the subject's `K` slots.
struct CovarianceSums<const K: usize> {
    /// Σ Jᵀ W J.
    a: Product<K, K>,
    /// The reference plots' noise, folded plot by plot.
    meat: Product<K, K>,
    /// The subject plots' noise, where each is in one pair.
    own: Product<K, K>,
    /// Σ Jᵀ W J_ref, to the reference radar's six slots.
    cross: Product<K, N_PARAMS>,
    /// Σ over reference plots of u Σ gᵀ.
    shared: Product<K, N_PARAMS>,
}

impl<const K: usize> CovarianceSums<K> {
    fn new() -> Self {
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
struct ChainInputs<'c> {
    params: &'c [BiasVector],
    pairs: &'c [LinkPairs],
    located: &'c [RadarLocated],
    /// Inliers per link, by pair.
    flags: &'c [Vec<bool>],
}

struct LinkContext<'l> {
    link: &'l Link,
    ref_times: &'l [f64],
    /// Reference reported time minus subject reported time of the same instant.
    shift: f64,
    /// The subject's true site under its bias (its plots located pair by pair where
    /// they are not located ahead).
    subject_site_m: Vector3<f64>,
    /// The sine and cosine of the subject's azimuth bias, which a frozen link's subject
    /// plots are rotated by.
    subject_sin_cos_d: (f64, f64),
}

struct Normal {
    eq: LinkBlocks,
    objective: f64,
    links: Vec<LinkStats>,
    /// Per link, by pair: within the χ² gate at this pass's biases.
    inliers: Vec<Vec<bool>>,
    /// What `inliers` as the gate would change.
    moved: GateChange,
}

/// N, b and the objective added when a pass's own inliers become the gate.
#[derive(Default)]
struct GateChange {
    eq: LinkBlocks,
    objective: f64,
}

/// One pass of a link against a fixed reference, in scalars: the subject plot located
/// by rotating its precomputed azimuth sine and cosine (in the flat frame in closed form,
/// `Located` and `jacobian` written out; on the ellipsoid through
/// [`SiteGeometry::locate_from`]), whitened, into the normal rows of the first `N`
/// slots (range, azimuth, site east, north, and gain when it is estimated; the time slot
/// never enters a frozen link).
struct FixedPass<'p> {
    site: &'p SiteGeometry,
    /// The subject's plots (their altitudes, on the ellipsoid).
    samples: &'p [PlotSample],
    bias: &'p BiasVector,
    /// The true site under the bias.
    site_m: Vector3<f64>,
    sin_d: f64,
    cos_d: f64,
    inv_gain: f64,
    range_offset_m: f64,
    gate_chi2: f64,
    unweighted: bool,
    stage: Stage,
    weighting: Weighting,
}

/// One chunk's share of a frozen link's pass: its figures and objective (in a
/// [`LinkSum`] without flags), and the sums of the gate in force and of its change.
struct ChunkSum<const N: usize> {
    figures: LinkSum,
    kept: Upper<N>,
    moved: Upper<N>,
}

impl FixedPass<'_> {
    /// Residual and ∂position/∂(range offset, azimuth, site east, site north, gain) of
    /// one pair in its plane; `None` when the plot cannot be located. Inlined into the
    /// pass (perf: returned through the stack, the pass's loads of it waited on the
    /// stores that wrote it); the ellipsoid's case stays a call.
    #[inline(always)]
    fn residual(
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
    fn on_ellipsoid(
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
    fn link<const N: usize>(&self, lp: &LinkPairs, keep: Option<&[bool]>) -> LinkSum {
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
    fn run<const N: usize, const CURVED: bool>(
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

/// The inlier flags of the plain solve, per link by pair, and how many more times a
/// pass may move them.
struct Gate {
    flags: Vec<Vec<bool>>,
    rounds_left: usize,
}

impl Gate {
    /// Takes a pass's inliers as the gate while re-gating is allowed; whether it moved.
    fn update(&mut self, inliers: &[Vec<bool>]) -> bool {
        if self.rounds_left == 0 || self.flags == inliers {
            return false;
        }
        self.rounds_left -= 1;
        self.flags = inliers.to_vec();
        true
    }
}

/// One adjustment problem over a fixed set of links and free radars.
#[derive(Clone)]
pub struct Problem<'a> {
    config: &'a Config,
    obs: &'a Observations,
    links: Vec<Link>,
    blocks: Vec<Option<Block>>,
    n_unknowns: usize,
    weighting: Weighting,
    estimates_time: bool,
    /// The normal equations' pattern over the links.
    layout: Arc<Layout>,
}

impl<'a> Problem<'a> {
    pub fn new(
        config: &'a Config,
        obs: &'a Observations,
        links: Vec<Link>,
        free: &[usize],
        weighting: Weighting,
    ) -> Problem<'a> {
        let mut blocks = vec![None; config.radars.len()];
        let mut offset = 0;
        for &r in free {
            let slots: Vec<usize> = config.radars[r]
                .estimate
                .params()
                .map(Param::slot)
                .collect();
            let n = slots.len();
            blocks[r] = Some(Block { offset, slots });
            offset += n;
        }
        let estimates_time = free
            .iter()
            .any(|&r| config.radars[r].estimate.estimates_time());
        let slot_map = |r: usize| slot_map(&blocks, r);
        let scatter = links
            .iter()
            .map(|link| {
                let maps = [
                    slot_map(link.subject),
                    match link.reference {
                        Source::Radar(r) => slot_map(r),
                        Source::Reference => [None; N_PARAMS],
                    },
                ];
                (0..12)
                    .filter_map(|k| maps[k / 6][k % 6].map(|gi| (k, gi)))
                    .collect()
            })
            .collect();
        let layout = Arc::new(Layout::new(offset, scatter));
        Problem {
            config,
            obs,
            links,
            blocks,
            n_unknowns: offset,
            weighting,
            estimates_time,
            layout,
        }
    }

    fn reg(&self) -> &RegistrationConfig {
        &self.config.registration
    }

    /// Whether link `li` is frozen in a solve: its reference does not move (a fixed radar
    /// or reference data) and no time offset is estimated (which would move the pairs).
    fn frozen(&self, li: usize) -> bool {
        let fixed = match self.links[li].reference {
            Source::Radar(r) => self.blocks[r].is_none(),
            Source::Reference => true,
        };
        fixed && !self.estimates_time
    }

    /// The radars whose plots a solve locates ahead, for every plot: those of the links
    /// evaluated in full, and the reference radars of frozen ones. A frozen link's
    /// subject is located pair by pair where it is needed (the freeze, the covariance):
    /// its passes do not locate, and only its paired plots are ever located.
    fn located_ahead(&self) -> Vec<bool> {
        let mut ahead = vec![false; self.config.radars.len()];
        for (li, l) in self.links.iter().enumerate() {
            if !self.frozen(li) {
                ahead[l.subject] = true;
            }
            if let Source::Radar(r) = l.reference {
                ahead[r] = true;
            }
        }
        ahead
    }

    /// The radars the links touch; with `in_full`, only through links that a pass
    /// evaluates in full (not frozen against a fixed reference).
    fn touched(&self, in_full: bool) -> Vec<bool> {
        let mut needed = vec![false; self.config.radars.len()];
        for (li, l) in self.links.iter().enumerate() {
            if in_full && self.frozen(li) {
                continue;
            }
            needed[l.subject] = true;
            if let Source::Radar(r) = l.reference {
                needed[r] = true;
            }
        }
        needed
    }

    /// Locates the `wanted` plots of the `needed` radars (the others `None`); fixed
    /// radars are taken from `previous` when given (their biases do not change during a
    /// solve).
    fn locate(
        &self,
        params: &[BiasVector],
        previous: Option<&[RadarLocated]>,
        needed: &[bool],
        wanted: Wanted,
    ) -> Vec<RadarLocated> {
        let mut located: Vec<RadarLocated> = (0..self.config.radars.len())
            .map(|r| match (previous, &self.blocks[r]) {
                (Some(prev), None) if needed[r] => prev[r].clone(),
                _ => RadarLocated::default(),
            })
            .collect();
        self.relocate(params, &mut located, needed, previous.is_none(), wanted);
        located
    }

    /// Per radar, the plots some pair of `aligned` (each link's pairs) uses, for the
    /// fixed radars whose pairs stay put during a solve (no time offset estimated): the
    /// others' plots are never located. `None` for every other radar.
    fn used_plots(&self, aligned: &[Aligned]) -> Vec<Option<Vec<bool>>> {
        let mut used: Vec<Option<Vec<bool>>> = vec![None; self.config.radars.len()];
        if self.estimates_time {
            return used;
        }
        let mut subject = vec![false; self.config.radars.len()];
        for l in &self.links {
            subject[l.subject] = true;
        }
        for (link, Aligned { pairs, .. }) in self.links.iter().zip(aligned) {
            let Source::Radar(r) = link.reference else {
                continue;
            };
            // A radar that is also a link's subject has every plot located.
            if self.blocks[r].is_some() || subject[r] {
                continue;
            }
            let marks = used[r].get_or_insert_with(|| vec![false; self.obs.radars[r].len()]);
            for p in pairs {
                marks[p.k0()] = true;
                marks[p.k1()] = true;
            }
        }
        used
    }

    /// Re-locates, in place and on every core, the plots of the `needed` free radars
    /// (and, with `fixed_too`, of the fixed ones) at `params`: no second copy of them.
    fn relocate(
        &self,
        params: &[BiasVector],
        located: &mut [RadarLocated],
        needed: &[bool],
        fixed_too: bool,
        wanted: Wanted,
    ) {
        located.par_iter_mut().enumerate().for_each(|(r, out)| {
            if !needed[r] || (self.blocks[r].is_none() && !fixed_too) {
                return;
            }
            let used = match wanted {
                Wanted::Every => None,
                Wanted::Used(masks) => masks[r].as_deref(),
            };
            let bias = &params[r];
            let site = &self.config.radars[r].site;
            let shifted = site.shifted(bias[Param::SiteEast.slot()], bias[Param::SiteNorth.slot()]);
            let samples = &self.obs.radars[r].samples;
            let locate = |k: usize, p: &PlotSample| {
                if used.is_some_and(|u| !u[k]) {
                    None
                } else {
                    site.locate_at(&shifted, bias, p.range_m, p.azimuth_rad, p.altitude_m)
                }
            };
            // Each plot on its own: in chunks on every core. The first location writes
            // each plot once (no placeholder to overwrite); later ones in place.
            if out.len() != samples.len() {
                *out = Arc::new(
                    samples
                        .par_iter()
                        .with_min_len(PAIRS_A_TASK)
                        .enumerate()
                        .map(|(k, p)| locate(k, p))
                        .collect(),
                );
                return;
            }
            Arc::make_mut(out)
                .par_iter_mut()
                .with_min_len(PAIRS_A_TASK)
                .zip(samples.par_iter())
                .enumerate()
                .for_each(|(k, (l, p))| *l = locate(k, p));
        });
    }

    fn time_offset(params: &[BiasVector], source: Source) -> f64 {
        match source {
            Source::Radar(r) => params[r][Param::TimeOffset.slot()],
            Source::Reference => 0.0,
        }
    }

    fn reference_times(&self, source: Source) -> (&[f64], &Groups) {
        match source {
            Source::Radar(r) => (&self.obs.radars[r].times, &self.obs.radars[r].by_target),
            Source::Reference => (&self.obs.reference.times, &self.obs.reference.by_target),
        }
    }

    fn reference_position(
        &self,
        source: Source,
        located: &[RadarLocated],
        k: usize,
    ) -> Option<Vector3<f64>> {
        match source {
            Source::Radar(r) => located[r][k].map(|l| l.position),
            Source::Reference => Some(self.obs.reference.samples[k].position),
        }
    }

    /// The targets `link`'s subject and reference both saw: each with the subject's
    /// plots of it and the reference's samples, ascending by target.
    fn shared_targets<'l>(
        &'l self,
        link: &'l Link,
    ) -> impl Iterator<Item = (u32, Range<usize>, Range<usize>)> + 'l {
        let (_, ref_index) = self.reference_times(link.reference);
        self.obs.radars[link.subject].by_target.common(ref_index)
    }

    /// Whether either radar of `link` associated its plots of `target` rather than
    /// reading its address.
    fn gated(&self, link: &Link, target: u32) -> bool {
        self.obs.gated.contains(&(link.subject, target))
            || matches!(link.reference, Source::Radar(r) if self.obs.gated.contains(&(r, target)))
    }

    /// Calls `on` with every subject plot of `srange` (one target's) that aligns with the
    /// reference samples `rrange` once `shift_s` is added to the subject's times.
    fn target_pairs(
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

    /// Time-aligns every link's subject plots with the reference track.
    fn build_pairs(&self, params: &[BiasVector], located: &[RadarLocated]) -> Vec<LinkPairs> {
        self.with_projections(self.align(params), located)
    }

    /// The start stages' pairs where a link has at least twice [`START_PAIRS`]: every
    /// `stride`-th pair of each link (a fixed stride: deterministic), so that they cost a
    /// fraction of a pass. `None` when no link is that large, or when a time offset is
    /// estimated (the pairs are realigned at every step).
    fn start_sample(&self, pairs: &[LinkPairs]) -> Option<Vec<LinkPairs>> {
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
    fn align(&self, params: &[BiasVector]) -> Vec<Aligned> {
        self.links
            .iter()
            .map(|link| self.link_pairs(link, params))
            .collect()
    }

    /// Each link's `aligned` pairs with their planes (on the ellipsoid).
    fn with_projections(&self, aligned: Vec<Aligned>, located: &[RadarLocated]) -> Vec<LinkPairs> {
        self.links
            .iter()
            .zip(aligned)
            .map(|(link, Aligned { pairs, runs })| LinkPairs {
                proj: self.projections(link, &pairs, located),
                pairs,
                runs,
                fixed: Vec::new(),
            })
            .collect()
    }

    /// A link's pairs, and their runs by target: target by target on every core (a
    /// target's pairs are its own), joined in target order, so the same pairs in the same
    /// order whatever the thread count.
    fn link_pairs(&self, link: &Link, params: &[BiasVector]) -> Aligned {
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

    /// Each pair's east/north plane on the ellipsoid (none in the flat frame).
    fn projections(
        &self,
        link: &Link,
        pairs: &[PairRef],
        located: &[RadarLocated],
    ) -> Vec<Matrix2x3<f64>> {
        if self.config.frame != Frame::Wgs84 {
            return Vec::new();
        }
        pairs
            .iter()
            .map(|p| {
                let at = self
                    .reference_position(link.reference, located, p.k0())
                    .unwrap_or(self.config.radars[link.subject].site.origin);
                east_north_projection(Frame::Wgs84, &at)
            })
            .collect()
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

    /// Scatter map of one radar's six slots into the unknown vector.
    fn slot_map(&self, radar: usize) -> [Option<usize>; N_PARAMS] {
        slot_map(&self.blocks, radar)
    }

    /// Residual, covariance and Jacobian of one pair; `None` when a plot of it cannot be
    /// located or its covariance is singular. The noise partials (`a_s`, `a_r0`, `a_r1`)
    /// only with `NOISE`: a pass does not need them (zero otherwise).
    fn eval_pair<const NOISE: bool, const JAC: bool, const REF_JAC: bool>(
        &self,
        ctx: &LinkContext,
        params: &[BiasVector],
        located: &[RadarLocated],
        pair: &PairRef,
        proj: Option<&Matrix2x3<f64>>,
    ) -> Option<PairEval> {
        let ls = self.subject_plot(ctx, params, located, pair)?;
        self.eval_located::<NOISE, JAC, REF_JAC>(ctx, params, located, pair, proj, &ls)
    }

    /// A pair's subject plot, located: as located ahead, or here where it was not (a
    /// frozen link's subject).
    fn subject_plot(
        &self,
        ctx: &LinkContext,
        params: &[BiasVector],
        located: &[RadarLocated],
        pair: &PairRef,
    ) -> Option<Located> {
        let link = ctx.link;
        let subject_located = &located[link.subject];
        if subject_located.is_empty() {
            let p = &self.obs.radars[link.subject].samples[pair.s()];
            self.config.radars[link.subject].site.locate_at(
                &ctx.subject_site_m,
                &params[link.subject],
                p.range_m,
                p.azimuth_rad,
                p.altitude_m,
            )
        } else {
            subject_located[pair.s()]
        }
    }

    /// A frozen link's subject plot `p`, whose azimuth has sine and cosine `sin_cos_az`,
    /// located by rotating them by the subject's azimuth bias, as its passes locate it
    /// (no `sin_cos` a pair; with no azimuth bias, the same bits as `locate_at`).
    fn locate_rotated(
        &self,
        ctx: &LinkContext,
        bias: &BiasVector,
        p: &PlotSample,
        (sin_az, cos_az): (f64, f64),
    ) -> Option<Located> {
        let (sin_d, cos_d) = ctx.subject_sin_cos_d;
        let (st, ct) = rotated(sin_az, cos_az, sin_d, cos_d);
        let rho = true_range_m(bias, p.range_m);
        self.config.radars[ctx.link.subject].site.locate_from(
            &ctx.subject_site_m,
            rho,
            st,
            ct,
            p.altitude_m,
        )
    }

    /// [`Self::eval_pair`] with the subject plot located as `ls`. `JAC`: the Jacobian
    /// (without it zero); `REF_JAC`: with it, a reference radar's six columns too (without
    /// them zero: where nothing uses them, they are not formed). Inlined, and bound by its
    /// callers where it is built: a 360-byte evaluation copied out and between match arms
    /// was a tenth of the covariance's time (perf, the pairwise bench).
    #[inline(always)]
    fn eval_located<const NOISE: bool, const JAC: bool, const REF_JAC: bool>(
        &self,
        ctx: &LinkContext,
        params: &[BiasVector],
        located: &[RadarLocated],
        pair: &PairRef,
        proj: Option<&Matrix2x3<f64>>,
        ls: &Located,
    ) -> Option<PairEval> {
        let link = ctx.link;
        let subject_cfg = &self.config.radars[link.subject];
        let (k0, k1) = (pair.k0(), pair.k1());
        let (t0, t1) = (ctx.ref_times[k0], ctx.ref_times[k1]);
        let tau = self.obs.radars[link.subject].samples[pair.s()].time_s + ctx.shift;
        let (alpha, dt) = if k1 == k0 {
            (0.0, f64::INFINITY)
        } else {
            ((tau - t0) / (t1 - t0), t1 - t0)
        };
        let plane = Plane(proj);
        // Reference side: position, covariance and Jacobian at the subject's instant,
        // in the pair's plane (what the residual is in; only its two rows are formed).
        let (p_ref, cov_ref, j_ref, v_ref, a_r0, a_r1) = match link.reference {
            Source::Radar(r) => {
                let rc = &self.config.radars[r];
                let (l0, l1) = (located[r][k0]?, located[r][k1]?);
                let (q0, q1) = (plane.located(&l0), plane.located(&l1));
                let gain = 1.0 + params[r][Param::RangeGain.slot()];
                let c0 = q0.covariance(rc.range_sigma_m, rc.azimuth_sigma_rad);
                let c1 = q1.covariance(rc.range_sigma_m, rc.azimuth_sigma_rad);
                let (a_r0, a_r1) = if NOISE {
                    (
                        -q0.noise_partials(gain) * (1.0 - alpha),
                        -q1.noise_partials(gain) * alpha,
                    )
                } else {
                    (Matrix2::zeros(), Matrix2::zeros())
                };
                (
                    l0.position * (1.0 - alpha) + l1.position * alpha,
                    c0 * (1.0 - alpha).powi(2) + c1 * alpha.powi(2),
                    if JAC && REF_JAC {
                        let axes = plane.site_axes(&rc.site);
                        q0.jacobian(&axes, &params[r]) * (1.0 - alpha)
                            + q1.jacobian(&axes, &params[r]) * alpha
                    } else {
                        Matrix2x6::zeros()
                    },
                    (l1.position - l0.position) / dt,
                    a_r0,
                    a_r1,
                )
            }
            Source::Reference => {
                let s0 = &self.obs.reference.samples[k0];
                let s1 = &self.obs.reference.samples[k1];
                let var = (s0.sigma_m * (1.0 - alpha)).powi(2) + (s1.sigma_m * alpha).powi(2);
                (
                    s0.position * (1.0 - alpha) + s1.position * alpha,
                    plane.gram() * var,
                    Matrix2x6::zeros(),
                    (s1.position - s0.position) / dt,
                    -Matrix2::identity() * (1.0 - alpha),
                    -Matrix2::identity() * alpha,
                )
            }
        };
        let qs = plane.located(ls);
        let r: Vector2<f64> = plane.vector(&(ls.position - p_ref));
        let cov_s = qs.covariance(subject_cfg.range_sigma_m, subject_cfg.azimuth_sigma_rad);
        let s_inv = (cov_s + cov_ref).try_inverse()?;
        let mut j = Matrix2x12::zeros();
        if JAC {
            j.fixed_view_mut::<2, 6>(0, 0).copy_from(
                &qs.jacobian(&plane.site_axes(&subject_cfg.site), &params[link.subject]),
            );
            // Reported = true time + offset: a late subject clock meets the reference
            // track at an earlier instant.
            let v: Vector2<f64> = plane.vector(&v_ref);
            let finite = v.iter().all(|x| x.is_finite());
            if finite {
                j.set_column(Param::TimeOffset.slot(), &v);
            }
            if REF_JAC {
                j.fixed_view_mut::<2, 6>(0, 6).copy_from(&(-j_ref));
                if finite {
                    j.set_column(6 + Param::TimeOffset.slot(), &(-v));
                }
            }
        }
        Some(PairEval {
            reference_en: plane.vector(&p_ref),
            a_s: if NOISE {
                qs.noise_partials(1.0 + params[link.subject][Param::RangeGain.slot()])
            } else {
                Matrix2::zeros()
            },
            a_r0,
            a_r1,
            d2: r.dot(&(s_inv * r)),
            r,
            s_inv,
            j,
        })
    }

    fn link_context(&self, li: usize, params: &[BiasVector]) -> LinkContext<'_> {
        let link = &self.links[li];
        let bias = &params[link.subject];
        LinkContext {
            link,
            ref_times: self.reference_times(link.reference).0,
            shift: Self::time_offset(params, link.reference) - bias[Param::TimeOffset.slot()],
            subject_site_m: self.config.radars[link.subject]
                .site
                .shifted(bias[Param::SiteEast.slot()], bias[Param::SiteNorth.slot()]),
            subject_sin_cos_d: bias[Param::AzimuthOffset.slot()].sin_cos(),
        }
    }

    /// One pass over every pair at `params`: the normal equations of `stage` over the
    /// pairs `gate` keeps, and which pairs lie within the χ² gate at `params` (the next
    /// gate, without another pass). Links frozen against a fixed reference take the fused
    /// path ([`Self::fixed_link`]); the others, and every link when `full`, are
    /// evaluated in full (both sides' slots, fixed radars too). Links are summed on every
    /// core, each into its own block: the result does not depend on the thread count.
    fn accumulate(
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
    fn cross(&self, eq: &LinkBlocks) -> Vec<(usize, DMatrix<f64>)> {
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
    fn full_link(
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
    fn fixed_link(
        &self,
        li: usize,
        params: &[BiasVector],
        lp: &LinkPairs,
        stage: Stage,
        keep: Option<&[bool]>,
    ) -> LinkSum {
        let link = &self.links[li];
        let cfg = &self.config.radars[link.subject];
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

    fn apply(&self, params: &[BiasVector], delta: &DVector<f64>, scale: f64) -> Vec<BiasVector> {
        let mut out = params.to_vec();
        for (r, b) in self.blocks.iter().enumerate() {
            if let Some(b) = b {
                for (k, &slot) in b.slots.iter().enumerate() {
                    out[r][slot] += scale * delta[b.offset + k];
                }
            }
        }
        out
    }

    /// Iterates Gauss-Newton with a backtracking line search to convergence, from
    /// `normal`, this stage's pass at `params`; returns whether it converged and the last
    /// pass (at the final `params` but for the last, pass-free step within tolerance).
    ///
    /// With a `gate`, every pass also re-gates: the inliers a pass finds at its biases
    /// are the next pass's, so the gate and the solution settle together instead of a
    /// full solve per gate (the fixed point is the same: the plain minimum over the
    /// pairs within the gate at that minimum). Converged when the step, or the next one
    /// as Gauss-Newton's contraction so far predicts it, is below tolerance and the gate
    /// no longer changes.
    #[allow(clippy::too_many_arguments)]
    fn iterate(
        &self,
        params: &mut Vec<BiasVector>,
        pairs: &mut Vec<LinkPairs>,
        located: &mut [RadarLocated],
        stage: Stage,
        mut gate: Option<&mut Gate>,
        mut normal: Normal,
        passes: &mut usize,
    ) -> (bool, Normal) {
        let needed = self.touched(true);
        let tolerance = match stage {
            // The robust pass only has to start the gate from the right place: stop
            // once its step moves a typical pair by a small fraction of its noise.
            Stage::Start | Stage::Robust => {
                ROBUST_SHIFT * (normal.pairs() as f64 / self.n_unknowns.max(1) as f64).sqrt()
            }
            Stage::Plain => CONVERGED_STEP,
        };
        // The last full Gauss-Newton step under the gate in force, if the one before.
        let mut previous: Option<f64> = None;
        for _ in 0..MAX_ITERATIONS {
            let regated = gate
                .as_deref_mut()
                .is_some_and(|g| g.update(&normal.inliers));
            if regated {
                // The same pass under its own inliers: the new gate's normal equations.
                let change = std::mem::take(&mut normal.moved);
                normal.eq.add(&change.eq);
                normal.objective += change.objective;
            }
            let Some(delta) = self.layout.solve(&normal.eq) else {
                return (false, normal);
            };
            // Step in units of each unknown's own uncertainty.
            let step = self.layout.step_norm(&normal.eq, &delta);
            if settled(step, previous, tolerance, regated) {
                // The last step costs no pass to take: within tolerance its Gauss-Newton
                // step is right, and noise-free data meet their exact solution.
                *params = self.apply(params, &delta, -1.0);
                self.relocate(params, located, &needed, false, Wanted::Every);
                return (true, normal);
            }
            // Close to the minimum the full Gauss-Newton step is right, and a step that
            // does not lower the objective only meets rounding: no point in halving. A
            // new gate changes the objective itself: its first step is taken as is.
            let tries = if step < NEAR_STEP || regated { 1 } else { 6 };
            let mut scale = 1.0;
            let mut accepted = false;
            for _ in 0..tries {
                let trial = self.apply(params, &delta, -scale);
                // The trial is located in place: a rejected one is undone below.
                self.relocate(&trial, located, &needed, false, Wanted::Every);
                // A time offset moves the alignment itself; otherwise the pairs stay.
                let realigned = self
                    .estimates_time
                    .then(|| self.build_pairs(&trial, located));
                *passes += 1;
                let t = self.accumulate(
                    &trial,
                    realigned.as_deref().unwrap_or(pairs),
                    located,
                    stage,
                    gate.as_deref().map(|g| g.flags.as_slice()),
                    false,
                );
                if regated || t.objective <= normal.objective {
                    // A halved step says nothing of the contraction (a new gate's step is
                    // a full one under the gate the next step is taken under).
                    previous = (scale == 1.0).then_some(step);
                    *params = trial;
                    if let Some(p) = realigned {
                        *pairs = p;
                    }
                    normal = t;
                    accepted = true;
                    break;
                }
                scale *= 0.5;
            }
            if !accepted {
                // No descent left within floating-point precision: at the minimum.
                self.relocate(params, located, &needed, false, Wanted::Every);
                return (true, normal);
            }
        }
        (false, normal)
    }

    /// Freezes the reference side and the weight of every pair whose reference does not
    /// move (a fixed radar or reference data, no time offset being estimated).
    fn freeze(&self, params: &[BiasVector], pairs: &mut [LinkPairs], located: &[RadarLocated]) {
        for (li, link) in self.links.iter().enumerate() {
            let lp = &mut pairs[li];
            lp.fixed.clear();
            if !self.frozen(li) {
                continue;
            }
            let ctx = self.link_context(li, params);
            let samples = &self.obs.radars[link.subject].samples;
            let bias = &params[link.subject];
            // Each pair on its own: on every core, in pair order. The subject plot is
            // located by rotating its azimuth's sine and cosine, which the frozen pair
            // keeps for the passes and the covariance (one `sin_cos` a pair).
            lp.fixed = lp
                .pairs
                .par_iter()
                .with_min_len(PAIRS_A_TASK)
                .enumerate()
                .map(|(pi, pair)| {
                    let p = &samples[pair.s()];
                    let sin_cos_az = p.azimuth_rad.sin_cos();
                    self.locate_rotated(&ctx, bias, p, sin_cos_az)
                        .and_then(|ls| {
                            let proj = lp.proj.get(pi);
                            self.eval_located::<false, false, false>(
                                &ctx, params, located, pair, proj, &ls,
                            )
                        })
                        .and_then(|pe| FixedPair::new(p, sin_cos_az, &pe))
                        .unwrap_or(FixedPair::UNUSABLE)
                })
                .collect();
        }
    }

    /// Robust pass, χ² gate, plain re-solve on the inliers, covariance.
    /// `upstream`: the registered reference radars of a single-subject problem, whose
    /// uncertainty is carried into its absolute covariance.
    pub fn solve(
        &self,
        initial: &[BiasVector],
        upstream: &[Upstream],
        downstream: Downstream,
    ) -> Outcome {
        let mut params = initial.to_vec();
        let ahead = self.located_ahead();
        // Pairs first: a fixed radar's plots that no pair uses are never located.
        let aligned = self.align(&params);
        let start = self.locate(
            &params,
            None,
            &ahead,
            Wanted::Used(&self.used_plots(&aligned)),
        );
        let mut pairs = self.with_projections(aligned, &start);
        // Weights and the fixed reference side, frozen for the whole adjustment; the final
        // covariance is computed afresh at the solution.
        self.freeze(&params, &mut pairs, &start);
        // The passes locate the free radars through links evaluated in full; `start`
        // keeps only the fixed radars (so the passes re-locate in place, no copy).
        let needed = self.touched(true);
        let (mut located, start): (Vec<RadarLocated>, Vec<RadarLocated>) = start
            .into_iter()
            .enumerate()
            .map(|(r, l)| match (&self.blocks[r], needed[r]) {
                (Some(_), true) => (l, RadarLocated::default()),
                (Some(_), false) => Default::default(),
                (None, _) => (l.clone(), l),
            })
            .unzip();
        let mut sample = self.start_sample(&pairs);
        let start_pairs = sample.as_mut().unwrap_or(&mut pairs);
        let mut passes = 1;
        let first = self.accumulate(&params, start_pairs, &located, Stage::Start, None, false);
        self.iterate(
            &mut params,
            start_pairs,
            &mut located,
            Stage::Start,
            None,
            first,
            &mut passes,
        );
        passes += 1;
        let first = self.accumulate(&params, start_pairs, &located, Stage::Robust, None, false);
        let (_, mut normal) = self.iterate(
            &mut params,
            start_pairs,
            &mut located,
            Stage::Robust,
            None,
            first,
            &mut passes,
        );
        let mut gate = Gate {
            flags: match sample {
                // The robust pass's last evaluation is the first gate.
                None => std::mem::take(&mut normal.inliers),
                // A sample's inliers are not every pair's: the first plain pass gates
                // itself, every pair kept and its own outliers taken out as its re-gate
                // (the inliers at the robust solution, as above, with no robust pass
                // over every pair; that re-gate is this first gate's round).
                Some(_) => pairs.iter().map(|lp| vec![true; lp.pairs.len()]).collect(),
            },
            rounds_left: GATE_ROUNDS - 1,
        };
        passes += 1;
        let first = self.accumulate(
            &params,
            &pairs,
            &located,
            Stage::Plain,
            Some(&gate.flags),
            false,
        );
        let (converged, _) = self.iterate(
            &mut params,
            &mut pairs,
            &mut located,
            Stage::Plain,
            Some(&mut gate),
            first,
            &mut passes,
        );
        let flags = gate.flags;
        drop(located);
        let located = self.locate(&params, Some(&start), &ahead, Wanted::Every);
        passes += 1;
        if let Some(subject) = self.single_subject() {
            let at = ChainInputs {
                params: &params,
                pairs: &pairs,
                located: &located,
                flags: &flags,
            };
            let (figures, chain) = self.single_covariance(subject, &at, upstream, downstream);
            let n_radars = self.config.radars.len();
            let mut covariance = vec![BiasCovariance::zeros(); n_radars];
            covariance[subject] = self.radar_covariance(subject, &figures.covariance);
            let mut condition = vec![1.0; n_radars];
            condition[subject] = figures.condition;
            return Outcome {
                params,
                covariance,
                sensitivity: figures.sensitivity,
                condition,
                links: figures.stats,
                chi2_per_dof: figures.chi2_per_dof,
                converged,
                chain: Some(chain),
                passes,
            };
        }
        let normal = self.accumulate(&params, &pairs, &located, Stage::Plain, Some(&flags), true);
        let n_pairs: usize = normal.links.iter().map(|l| l.pairs).sum();
        let chi2: f64 = normal.links.iter().map(|l| l.chi2).sum();
        let dof = (2 * n_pairs).saturating_sub(self.n_unknowns).max(1);
        let chi2_per_dof = chi2 / dof as f64;
        let factor = self.layout.factor(&normal.eq);
        let sensitivity: Vec<(usize, DMatrix<f64>)> = self
            .cross(&normal.eq)
            .into_iter()
            .map(|(r, x)| {
                let s = factor.as_ref().map_or_else(
                    || DMatrix::from_element(x.nrows(), x.ncols(), f64::NAN),
                    |f| -f.solve(&x),
                );
                (r, s)
            })
            .collect();
        let at = ChainInputs {
            params: &params,
            pairs: &pairs,
            located: &located,
            flags: &flags,
        };
        let meat = self.noise_meat(&at);
        let covariance = self.marginals(factor.as_ref(), &meat, chi2_per_dof.max(1.0));
        let condition = (0..covariance.len())
            .map(|r| self.radar_condition(r, &covariance[r]))
            .collect();
        Outcome {
            params,
            covariance,
            sensitivity,
            condition,
            links: normal.links,
            chi2_per_dof,
            converged,
            chain: None,
            passes,
        }
    }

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
    fn sample_link(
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
        let mut located = vec![RadarLocated::default(); self.config.radars.len()];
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
            let site = &self.config.radars[r].site;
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
    fn noise_pieces(&self, link: &Link, pair: &PairRef, pe: &PairEval) -> [Piece; 6] {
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

    /// The subject, when this is one free radar against fixed sources.
    fn single_subject(&self) -> Option<usize> {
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
    fn noise_meat(&self, at: &ChainInputs) -> Meat {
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
    fn target_meat(
        &self,
        target: u32,
        runs: &[(usize, Range<usize>)],
        at: &ChainInputs,
        work: &mut Vec<Influence>,
        meat: &mut Meat,
    ) {
        let n_radars = self.config.radars.len();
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
    fn marginals(&self, factor: Option<&Factor>, meat: &Meat, scale: f64) -> Vec<BiasCovariance> {
        let n = self.n_unknowns;
        (0..self.config.radars.len())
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
    fn plot_noise(&self, radar: usize) -> Matrix2<f64> {
        let c = &self.config.radars[radar];
        Matrix2::new(
            c.range_sigma_m.powi(2),
            0.0,
            0.0,
            c.azimuth_sigma_rad.powi(2),
        )
    }

    /// Pairs `range` of link `li` (whole targets) at the solution, for
    /// [`Self::single_covariance`]: the subject's normal equations, the cross terms to the
    /// reference's slots, each reference plot's noise influence folded in as soon as no
    /// later pair uses it, and the subject plots' sensitivities (by plot, in pair order).
    /// `CROSS`: the link's reference radar is `carried` (its uncertainty enters the
    /// subject's): the cross terms to its slots are summed, and its own plots'
    /// sensitivity (if any) met with theirs.
    fn covariance_part<const K: usize, const CROSS: bool>(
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
    fn single_covariance(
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
            let lp = &at.pairs[li];
            // Whole targets a task (no reference plot is shared across targets), summed
            // task by task in order: the result does not depend on the thread count.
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
            let parts: Vec<CovariancePart> = chunks
                .into_par_iter()
                .map(|range| {
                    let (up, fold) = (carried, fold_subject);
                    match (slots.len(), up.is_some()) {
                        (4, true) => {
                            self.covariance_part::<4, true>(li, at, up, fold, &slots, range)
                        }
                        (4, false) => {
                            self.covariance_part::<4, false>(li, at, up, fold, &slots, range)
                        }
                        (5, true) => {
                            self.covariance_part::<5, true>(li, at, up, fold, &slots, range)
                        }
                        (5, false) => {
                            self.covariance_part::<5, false>(li, at, up, fold, &slots, range)
                        }
                        (_, true) => {
                            self.covariance_part::<6, true>(li, at, up, fold, &slots, range)
                        }
                        (_, false) => {
                            self.covariance_part::<6, false>(li, at, up, fold, &slots, range)
                        }
                    }
                })
                .collect();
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
        let mut info = DMatrix::zeros(n, n);
        for &(si, ui) in &unknowns {
            for &(sj, uj) in &unknowns {
                info[(ui, uj)] = a[(si, sj)];
            }
        }
        let (info_inv, condition) = scaled_inverse(&info);
        let n_inv = self.radar_covariance(subject, &info_inv);
        // One pass over the subject plots' summed terms, in fixed chunks on every core
        // (added in chunk order: the same whatever the thread count): each plot's noise
        // into the meat, and its term turned into the estimate's sensitivity to it where
        // a chain may use it.
        let chained = downstream == Downstream::MayChain;
        let shares: Vec<Matrix6<f64>> = sensitivity
            .rows
            .par_chunks_mut(PAIRS_A_TASK)
            .map(|rows| {
                let mut share = Matrix6::zeros();
                for g in rows {
                    share += *g * subject_noise * g.transpose();
                    if chained {
                        *g = -(n_inv * *g);
                    }
                }
                share
            })
            .collect();
        for share in shares {
            meat += share;
        }
        let mut meat_u = DMatrix::zeros(n, n);
        for &(si, ui) in &unknowns {
            for &(sj, uj) in &unknowns {
                meat_u[(ui, uj)] = meat[(si, sj)];
            }
        }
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
    fn radar_condition(&self, radar: usize, cov: &BiasCovariance) -> f64 {
        let Some(b) = &self.blocks[radar] else {
            return 1.0;
        };
        let n = b.slots.len();
        let block = DMatrix::from_fn(n, n, |i, j| cov[(b.slots[i], b.slots[j])]);
        let (_, c) = scaled_inverse(&block);
        c
    }
}

/// The variance components a link's residuals carry: the subject's range and azimuth
/// noise, then the reference radar's, or the reference data's scale.
/// Scatter map of one radar's six slots into the unknown vector.
/// sin/cos(az − δ) from sin/cos(az) and sin/cos(δ): no trigonometric call a plot.
#[inline(always)]
fn rotated(sin_az: f64, cos_az: f64, sin_d: f64, cos_d: f64) -> (f64, f64) {
    (
        sin_az * cos_d - cos_az * sin_d,
        cos_az * cos_d + sin_az * sin_d,
    )
}

fn slot_map(blocks: &[Option<Block>], radar: usize) -> [Option<usize>; N_PARAMS] {
    let mut m = [None; N_PARAMS];
    if let Some(b) = &blocks[radar] {
        for (k, &slot) in b.slots.iter().enumerate() {
            m[slot] = Some(b.offset + k);
        }
    }
    m
}

fn link_components(link: &Link) -> Vec<Component> {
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

/// Whether Gauss-Newton has settled under the gate in force (no new gate): this `step`
/// is within `tolerance`, or the next is as its contraction from the last full step
/// `previous` predicts it. The step after this one is at most this one times the ratio
/// of this one to the last (linear convergence; near the minimum it converges faster),
/// so within tolerance that step's pass is saved too.
fn settled(step: f64, previous: Option<f64>, tolerance: f64, regated: bool) -> bool {
    let next = previous.map_or(step, |p| step * (step / p));
    !regated && (step < tolerance || next < tolerance)
}

/// Jacobi scaling of a symmetric positive semi-definite matrix.
fn scaling(n: &DMatrix<f64>) -> DVector<f64> {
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
fn scaled_inverse(n: &DMatrix<f64>) -> (DMatrix<f64>, f64) {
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
    use crate::alignment::ObservationsBuilder;
    use crate::domain::Plot;

    fn config() -> Config {
        Config::from_toml(&crate::config::fixture::network_toml(
            &crate::config::fixture::plain(&["A", "B"]),
            "",
            "",
        ))
        .unwrap()
    }

    /// Exact plots of targets on a grid, seen by both radars at the same instants.
    fn observations(config: &Config, bias_b: &BiasVector) -> Observations {
        observations_every(config, bias_b, 30, 4.0)
    }

    /// [`observations`] with `scans` plots a target, `period_s` apart.
    fn observations_every(
        config: &Config,
        bias_b: &BiasVector,
        scans: usize,
        period_s: f64,
    ) -> Observations {
        let mut b = ObservationsBuilder::new(2);
        for (k, (x, y)) in [
            (20e3, 40e3),
            (60e3, -30e3),
            (40e3, 70e3),
            (-10e3, 20e3),
            (100e3, 50e3),
        ]
        .into_iter()
        .enumerate()
        {
            for i in 0..scans {
                let t = 1000.0 + period_s * i as f64;
                let p = Vector3::new(x + 200.0 * (t - 1000.0), y - 100.0 * (t - 1000.0), 0.0);
                for (radar, bias) in [(0, BiasVector::zeros()), (1, *bias_b)] {
                    let site = &config.radars[radar].site;
                    let (range, az) = site.observe(bias[2], bias[3], &p);
                    b.plot(&Plot {
                        radar: crate::domain::RadarIdx(radar),
                        time_s: t,
                        range_m: range + bias[0],
                        azimuth_rad: az + bias[1],
                        target: Some(format!("t{k}").into()),
                        height: None,
                        mode3a: None,
                        track: None,
                    });
                }
            }
        }
        b.finish(1e6)
    }

    /// B's biases in the seed's example.
    fn seed_truth() -> BiasVector {
        BiasVector::from_column_slice(&[400.0, 0.004, -120.0, 75.0, 0.0, 0.0])
    }

    /// B, free, against A.
    fn b_against_a<'a>(config: &'a Config, obs: &'a Observations) -> Problem<'a> {
        let link = Link {
            subject: 1,
            reference: Source::Radar(0),
        };
        Problem::new(config, obs, vec![link], &[1], Weighting::Covariance)
    }

    #[test]
    fn recovers_the_seed_parameters_from_exact_plots() {
        let config = config();
        let truth = seed_truth();
        let obs = observations(&config, &truth);
        let problem = b_against_a(&config, &obs);
        let out = problem.solve(&[BiasVector::zeros(); 2], &[], Downstream::None);
        assert!(out.converged);
        assert!(out.passes <= 8, "{} passes", out.passes);
        assert_eq!(out.links[0].pairs, 150);
        assert_eq!(out.links[0].rejected, 0);
        for i in 0..4 {
            assert!(
                (out.params[1][i] - truth[i]).abs() <= 1e-7 * truth[i].abs(),
                "{i}"
            );
        }
        assert!(out.chi2_per_dof < 1e-12);
        // The covariance is the inverse information (no noise inflation below χ²/dof = 1).
        let info = problem.information(&out.params);
        let inv = problem.radar_covariance(1, &info.try_inverse().unwrap());
        assert!((out.covariance[1] - inv).norm() <= 1e-6 * inv.norm());
    }

    #[test]
    fn a_large_link_starts_on_a_sample_and_lands_on_the_same_minimum() {
        // 5 targets × 2 000 scans: every pair paired, at least twice START_PAIRS, so the
        // start stages run on every third pair; beside it a link with no pairs at all
        // (no reference data), which a sample must leave empty.
        let config = config();
        let truth = seed_truth();
        let obs = observations_every(&config, &truth, 2000, 0.2);
        let links = vec![
            Link {
                subject: 1,
                reference: Source::Radar(0),
            },
            Link {
                subject: 1,
                reference: Source::Reference,
            },
        ];
        let problem = Problem::new(&config, &obs, links, &[1], Weighting::Covariance);
        let out = problem.solve(&[BiasVector::zeros(); 2], &[], Downstream::None);
        assert!(out.converged);
        assert_eq!(out.links[0].pairs, 10_000);
        assert!(out.links[0].pairs >= 2 * START_PAIRS);
        assert_eq!(out.links[1].pairs, 0);
        assert!(out.passes <= 8, "{} passes", out.passes);
        for i in 0..4 {
            assert!(
                (out.params[1][i] - truth[i]).abs() <= 1e-7 * truth[i].abs(),
                "{i}: {} against {}",
                out.params[1][i],
                truth[i]
            );
        }
    }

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

    #[test]
    fn a_far_start_lands_within_a_thousandth_of_a_sigma_of_exact_biases() {
        // From far away (a 1.5° north error bends 100 km ranges by tens of metres) the
        // stages take several Gauss-Newton steps, each stopping on its tolerance or its
        // contraction: together they must still land on the minimum, for exact plots the
        // truth (the stopping rule itself: the test beside).
        let config = config();
        let truth =
            BiasVector::from_column_slice(&[2500.0, 1.5f64.to_radians(), -800.0, 600.0, 0.0, 0.0]);
        let obs = observations(&config, &truth);
        let problem = b_against_a(&config, &obs);
        let out = problem.solve(&[BiasVector::zeros(); 2], &[], Downstream::None);
        assert!(out.converged);
        assert_eq!(out.links[0].pairs, 150);
        for i in 0..4 {
            let sigma = out.covariance[1][(i, i)].sqrt();
            let error = (out.params[1][i] - truth[i]).abs();
            assert!(
                error <= 1e-3 * sigma,
                "slot {i}: error {error:e}, sigma {sigma:e}"
            );
        }
    }

    #[test]
    fn a_step_settles_when_it_or_the_next_one_its_contraction_predicts_is_within_tolerance() {
        // The pairwise bench's last plain steps: 7.5 sigma as the gate settled, then 0.015
        // (the next 4e-5).
        assert!(settled(0.015, Some(7.5), 1e-4, false));
        // Converging too slowly to say so: 0.5 after 7.5 predicts 0.033.
        assert!(!settled(0.5, Some(7.5), 1e-4, false));
        // No full step before (the first, or after a halved one): only the step itself.
        assert!(!settled(0.015, None, 1e-4, false));
        assert!(settled(5e-5, None, 1e-4, false));
        // A new gate changes the objective: never settled at it.
        assert!(!settled(1e-9, Some(1.0), 1e-4, true));
    }

    #[test]
    fn a_subject_no_chain_follows_gets_the_same_covariance_without_a_sensitivity() {
        let config = config();
        let truth = seed_truth();
        let obs = observations(&config, &truth);
        let problem = b_against_a(&config, &obs);
        let start = [BiasVector::zeros(); 2];
        let kept = problem.solve(&start, &[], Downstream::MayChain);
        let folded = problem.solve(&start, &[], Downstream::None);
        assert_eq!(kept.params, folded.params);
        let (kept, folded) = (kept.chain.unwrap(), folded.chain.unwrap());
        // The subject's plot noise folded pair by pair, not summed by plot: the same
        // covariance but for the order of the sums.
        let scale = kept.covariance.norm();
        assert!(scale > 0.0);
        assert!((kept.covariance - folded.covariance).norm() <= 1e-12 * scale);
        let sensitivity = kept.sensitivity.expect("kept for a chain");
        assert!((0..150).all(|k| sensitivity.get(k).is_some()));
        assert!(folded.sensitivity.is_none());
    }

    #[test]
    fn a_reference_with_no_uncertainty_adds_nothing_and_one_with_some_adds_it() {
        // A fixed master in its own datum carries nothing: its cross terms are not
        // formed. One with a vanishing covariance takes the carrying path: the same
        // figures; one with a real covariance adds it through those terms.
        let config = config();
        let truth = seed_truth();
        let obs = observations(&config, &truth);
        let problem = b_against_a(&config, &obs);
        let start = [BiasVector::zeros(); 2];
        let covariance = |variance: f64| BiasCovariance::from_diagonal_element(variance);
        let with = |c: &BiasCovariance| {
            let up = [Upstream {
                radar: 0,
                covariance: c,
                sensitivity: None,
            }];
            let out = problem.solve(&start, &up, Downstream::None);
            (out.sensitivity.len(), out.chain.unwrap().covariance)
        };
        let (none, exact) = with(&covariance(0.0));
        let (tiny, vanishing) = with(&covariance(1e-300));
        let (some, carried) = with(&covariance(1e-2));
        assert_eq!((none, tiny, some), (0, 1, 1));
        let scale = exact.norm();
        assert!(scale > 0.0);
        assert!((exact - vanishing).norm() <= 1e-12 * scale);
        // Every parameter of the subject moves with the master's: its variances grow.
        assert!((0..4).all(|i| carried[(i, i)] > exact[(i, i)] * (1.0 + 1e-9)));
    }

    #[test]
    fn an_outlier_is_gated_and_does_not_move_the_estimate() {
        let config = config();
        let truth = seed_truth();
        let mut obs = observations(&config, &truth);
        // One B plot 5 km off in range: a mis-association.
        obs.radars[1].samples[7].range_m += 5000.0;
        let problem = b_against_a(&config, &obs);
        let out = problem.solve(&[BiasVector::zeros(); 2], &[], Downstream::None);
        assert_eq!(out.links[0].rejected, 1);
        // Converged to 1e-4 of a sigma (about 5 m here): the outlier moves nothing.
        assert!(
            (out.params[1][0] - truth[0]).abs() < 1e-3,
            "{:?}",
            out.params[1]
        );
    }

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
