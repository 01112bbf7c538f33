//! Gauss-Newton with a line search and the χ² gate: the stages from a start to the
//! plain solve the estimate comes from.

use nalgebra::{DMatrix, DVector};
use rayon::prelude::*;

use super::covariance::ChainInputs;
use super::locate::{RadarLocated, Wanted};
use super::pairs::FixedPair;
use super::pairs::LinkPairs;
use super::passes::{Normal, Stage};
use super::{Downstream, Outcome, PAIRS_A_TASK, Problem, Upstream};
use crate::domain::params::{BiasCovariance, BiasVector};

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

/// The inlier flags of the plain solve, per link by pair, and how many more times a
/// pass may move them.
pub(super) struct Gate {
    pub(super) flags: Vec<Vec<bool>>,
    pub(super) rounds_left: usize,
}

impl Gate {
    /// Takes a pass's inliers as the gate while re-gating is allowed; whether it moved.
    pub(super) fn update(&mut self, inliers: &[Vec<bool>]) -> bool {
        if self.rounds_left == 0 || self.flags == inliers {
            return false;
        }
        self.rounds_left -= 1;
        self.flags = inliers.to_vec();
        true
    }
}

impl Problem<'_> {
    pub(super) fn apply(
        &self,
        params: &[BiasVector],
        delta: &DVector<f64>,
        scale: f64,
    ) -> Vec<BiasVector> {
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
    pub(super) fn iterate(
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
    pub(super) fn freeze(
        &self,
        params: &[BiasVector],
        pairs: &mut [LinkPairs],
        located: &[RadarLocated],
    ) {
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
        let solution = Solution {
            params,
            pairs,
            located,
            flags,
            converged,
            passes,
        };
        match self.single_subject() {
            Some(subject) => self.single_outcome(subject, solution, upstream, downstream),
            None => self.joint_outcome(solution),
        }
    }

    /// One subject's outcome at the solution: its covariance through its own sums, and
    /// what a chain from it needs.
    fn single_outcome(
        &self,
        subject: usize,
        solution: Solution,
        upstream: &[Upstream],
        downstream: Downstream,
    ) -> Outcome {
        let at = solution.inputs();
        let (figures, chain) = self.single_covariance(subject, &at, upstream, downstream);
        let n_radars = self.network.radars.len();
        let mut covariance = vec![BiasCovariance::zeros(); n_radars];
        covariance[subject] = self.radar_covariance(subject, &figures.covariance);
        let mut condition = vec![1.0; n_radars];
        condition[subject] = figures.condition;
        Outcome {
            params: solution.params,
            covariance,
            sensitivity: figures.sensitivity,
            condition,
            links: figures.stats,
            chi2_per_dof: figures.chi2_per_dof,
            converged: solution.converged,
            chain: Some(chain),
            passes: solution.passes,
        }
    }

    /// Every free radar's outcome at the solution, from the factored normal equations.
    fn joint_outcome(&self, solution: Solution) -> Outcome {
        let at = &solution.inputs();
        let normal = self.accumulate(
            at.params,
            at.pairs,
            at.located,
            Stage::Plain,
            Some(at.flags),
            true,
        );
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
        let meat = self.noise_meat(at);
        let covariance = self.marginals(factor.as_ref(), &meat, chi2_per_dof.max(1.0));
        let condition = (0..covariance.len())
            .map(|r| self.radar_condition(r, &covariance[r]))
            .collect();
        Outcome {
            params: solution.params,
            covariance,
            sensitivity,
            condition,
            links: normal.links,
            chi2_per_dof,
            converged: solution.converged,
            chain: None,
            passes: solution.passes,
        }
    }
}

/// Where the adjustment ended: the biases, the pairs with their gate, every radar
/// located at the solution, and how it got there.
struct Solution {
    params: Vec<BiasVector>,
    pairs: Vec<LinkPairs>,
    located: Vec<RadarLocated>,
    /// Inliers per link, by pair.
    flags: Vec<Vec<bool>>,
    converged: bool,
    passes: usize,
}

impl Solution {
    fn inputs(&self) -> ChainInputs<'_> {
        ChainInputs {
            params: &self.params,
            pairs: &self.pairs,
            located: &self.located,
            flags: &self.flags,
        }
    }
}

/// Whether Gauss-Newton has settled under the gate in force (no new gate): this `step`
/// is within `tolerance`, or the next is as its contraction from the last full step
/// `previous` predicts it. The step after this one is at most this one times the ratio
/// of this one to the last (linear convergence; near the minimum it converges faster),
/// so within tolerance that step's pass is saved too.
pub(super) fn settled(step: f64, previous: Option<f64>, tolerance: f64, regated: bool) -> bool {
    let next = previous.map_or(step, |p| step * (step / p));
    !regated && (step < tolerance || next < tolerance)
}

#[cfg(test)]
mod tests {
    use super::*;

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
}
