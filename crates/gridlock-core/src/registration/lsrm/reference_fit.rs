//! How each GPS/ADS-B aircraft's reference track fits each radar that sees it, at fixed
//! biases: the sums an integrity test of the aircraft (or of the reference feed as a
//! whole) needs, in information form, so that they combine over radars by addition.

use nalgebra::{Matrix2, Matrix2x6, Vector2};
use rayon::prelude::*;

use super::evaluate::Plane;
use super::locate::RadarLocated;
use super::{Link, Problem, Source, SubjectSums};
use crate::domain::params::BiasVector;

/// One radar's pairs with one reference aircraft, at fixed biases. With S the pair's
/// noise covariance, r its residual (corrected plot minus reference, in the pair's
/// east/north plane) and J its Jacobian in the subject's six bias slots:
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TargetFit {
    pub subject: usize,
    pub target: u32,
    /// Σ S⁻¹.
    pub information: Matrix2<f64>,
    /// Σ S⁻¹ r.
    pub weighted_residual: Vector2<f64>,
    /// Σ S⁻¹ J: how the subject's bias error moves the weighted mean residual.
    pub bias_sensitivity: Matrix2x6<f64>,
    /// The subject's own sums, v the reference track's velocity: its normal equations
    /// and the along-track shift and drift sums.
    pub own: SubjectSums,
}

impl TargetFit {
    fn new(subject: usize, target: u32) -> TargetFit {
        TargetFit {
            subject,
            target,
            information: Matrix2::zeros(),
            weighted_residual: Vector2::zeros(),
            bias_sensitivity: Matrix2x6::zeros(),
            own: SubjectSums::zero(),
        }
    }
}

impl Problem<'_> {
    /// Every reference link's pairs at `params`, summed by aircraft, in link order and
    /// ascending target within a link, with plot times counted from `epoch_s`. Every
    /// pair counts, the gate's outliers too: a faulty aircraft's pairs are exactly what
    /// the gate would hide.
    pub fn reference_fits(&self, params: &[BiasVector], epoch_s: f64) -> Vec<TargetFit> {
        let located = vec![RadarLocated::default(); self.network.radars.len()];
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
                    let plot = &self.obs.radars[link.subject].samples[pair.s()];
                    let tau_h = (plot.time_s - epoch_s) / 3600.0;
                    fit.information += pe.s_inv;
                    fit.weighted_residual += pe.s_inv * pe.r;
                    fit.bias_sensitivity += pe.s_inv * j;
                    fit.own.add(&j, &pe.s_inv, &pe.r, &v, tau_h);
                }
                fit
            })
            .filter(|fit| fit.own.pairs > 0)
            .collect()
    }
}
