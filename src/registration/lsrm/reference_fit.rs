//! How each GPS/ADS-B aircraft's reference track fits each radar that sees it, at fixed
//! biases: the sums an integrity test of the aircraft (or of the reference feed as a
//! whole) needs, in information form, so that they combine over radars by addition.

use nalgebra::{Matrix2, Matrix2x6, Matrix6, RowVector6, Vector2, Vector6};
use rayon::prelude::*;

use super::{Link, Plane, Problem, RadarLocated, Source};
use crate::domain::params::BiasVector;

/// One radar's pairs with one reference aircraft, at fixed biases. With S the pair's
/// noise covariance, r its residual (corrected plot minus reference, in the pair's
/// east/north plane), J its Jacobian in the subject's six bias slots and v the reference
/// track's velocity in that plane:
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TargetFit {
    pub subject: usize,
    pub target: u32,
    pub pairs: usize,
    /// Σ S⁻¹.
    pub information: Matrix2<f64>,
    /// Σ S⁻¹ r.
    pub weighted_residual: Vector2<f64>,
    /// Σ rᵀ S⁻¹ r: what is left of it after a regression is the regression's χ².
    pub chi2: f64,
    /// Σ S⁻¹ J: how the subject's bias error moves the weighted mean residual.
    pub bias_sensitivity: Matrix2x6<f64>,
    /// Σ vᵀ S⁻¹ v: the information on a time shift of the reference track.
    pub time_information: f64,
    /// Σ vᵀ S⁻¹ r.
    pub time_weighted_residual: f64,
    /// Σ vᵀ S⁻¹ J.
    pub time_bias_sensitivity: RowVector6<f64>,
    /// With τ each pair's plot time in hours from the fits' epoch: Σ τ vᵀ S⁻¹ v,
    /// Σ τ² vᵀ S⁻¹ v, Σ τ vᵀ S⁻¹ r and Σ τ vᵀ S⁻¹ J, what a test of a shift growing
    /// with time (a drifting clock) needs beside the constant shift's sums.
    pub drift_cross: f64,
    pub drift_information: f64,
    pub drift_weighted_residual: f64,
    pub drift_bias_sensitivity: RowVector6<f64>,
    /// Σ Jᵀ S⁻¹ J and Σ Jᵀ S⁻¹ r: the subject's normal equations on these pairs, what a
    /// test profiles the subject's own bias out with.
    pub normal: Matrix6<f64>,
    pub normal_residual: Vector6<f64>,
}

impl TargetFit {
    fn new(subject: usize, target: u32) -> TargetFit {
        TargetFit {
            subject,
            target,
            pairs: 0,
            information: Matrix2::zeros(),
            weighted_residual: Vector2::zeros(),
            chi2: 0.0,
            bias_sensitivity: Matrix2x6::zeros(),
            time_information: 0.0,
            time_weighted_residual: 0.0,
            time_bias_sensitivity: RowVector6::zeros(),
            drift_cross: 0.0,
            drift_information: 0.0,
            drift_weighted_residual: 0.0,
            drift_bias_sensitivity: RowVector6::zeros(),
            normal: Matrix6::zeros(),
            normal_residual: Vector6::zeros(),
        }
    }
}

impl Problem<'_> {
    /// Every reference link's pairs at `params`, summed by aircraft, in link order and
    /// ascending target within a link, with plot times counted from `epoch_s`. Every
    /// pair counts, the gate's outliers too: a faulty aircraft's pairs are exactly what
    /// the gate would hide.
    pub fn reference_fits(&self, params: &[BiasVector], epoch_s: f64) -> Vec<TargetFit> {
        let located = vec![RadarLocated::default(); self.config.radars.len()];
        self.links
            .iter()
            .enumerate()
            .filter(|(_, link)| link.reference == Source::Reference)
            .flat_map(|(li, link)| self.link_fits(li, link, params, &located, epoch_s))
            .collect()
    }

    fn link_fits(
        &self,
        li: usize,
        link: &Link,
        params: &[BiasVector],
        located: &[RadarLocated],
        epoch_s: f64,
    ) -> Vec<TargetFit> {
        let ctx = self.link_context(li, params);
        let aligned = self.link_pairs(link, params);
        let proj = self.projections(link, &aligned.pairs, located);
        let reference = &self.obs.reference;
        let mut start = 0;
        let runs: Vec<_> = aligned
            .runs
            .iter()
            .map(|run| {
                let range = start..run.end as usize;
                start = run.end as usize;
                (run.target, range)
            })
            .collect();
        // Aircraft on every core, joined in target order: the same whatever the threads.
        runs.par_iter()
            .map(|(target, range)| {
                let mut fit = TargetFit::new(link.subject, *target);
                let samples = reference.by_target.get(*target).unwrap_or(0..0);
                for pi in range.clone() {
                    let pair = &aligned.pairs[pi];
                    let p = proj.get(pi);
                    let Some(pe) =
                        self.eval_pair::<false, true, false>(&ctx, params, located, pair, p)
                    else {
                        continue;
                    };
                    // A direct pair's track velocity from its neighbours.
                    let (k0, k1) = match (pair.k0(), pair.k1()) {
                        (a, b) if a != b => (a, b),
                        (k, _) => (
                            k.saturating_sub(1).max(samples.start),
                            (k + 1).min(samples.end.saturating_sub(1)),
                        ),
                    };
                    let dt = reference.samples[k1].time_s - reference.samples[k0].time_s;
                    let v = if dt > 0.0 {
                        Plane(p).vector(
                            &((reference.samples[k1].position - reference.samples[k0].position)
                                / dt),
                        )
                    } else {
                        Vector2::zeros()
                    };
                    let j = pe.j.fixed_view::<2, 6>(0, 0).into_owned();
                    let sv = pe.s_inv * v;
                    fit.pairs += 1;
                    fit.information += pe.s_inv;
                    fit.weighted_residual += pe.s_inv * pe.r;
                    fit.chi2 += pe.r.dot(&(pe.s_inv * pe.r));
                    fit.bias_sensitivity += pe.s_inv * j;
                    fit.time_information += v.dot(&sv);
                    fit.time_weighted_residual += sv.dot(&pe.r);
                    fit.time_bias_sensitivity += sv.transpose() * j;
                    let plot = &self.obs.radars[link.subject].samples[pair.s()];
                    let tau_h = (plot.time_s - epoch_s) / 3600.0;
                    let vsv = v.dot(&sv);
                    fit.drift_cross += tau_h * vsv;
                    fit.drift_information += tau_h * tau_h * vsv;
                    fit.drift_weighted_residual += tau_h * sv.dot(&pe.r);
                    fit.drift_bias_sensitivity += tau_h * (sv.transpose() * j);
                    let sj = pe.s_inv * j;
                    fit.normal += j.transpose() * sj;
                    fit.normal_residual += sj.transpose() * pe.r;
                }
                fit
            })
            .filter(|fit| fit.pairs > 0)
            .collect()
    }
}
