//! How two radars agree on each target they both see, at fixed biases: the sums a test
//! of a radar against its neighbours needs, in information form (they combine over pairs
//! by addition).

use nalgebra::{Matrix2, Matrix2x6, Vector2};
use rayon::prelude::*;

use super::{LinkSide, Problem, Source, Wanted};
use crate::domain::params::BiasVector;
use crate::domain::params::Param;

/// One radar link's pairs on one target, at fixed biases. With S the pair's noise
/// covariance (both radars'), r its residual (the subject's corrected plot minus the
/// reference radar's corrected track, in the pair's east/north plane) and J its
/// Jacobians:
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CrossFit {
    pub subject: usize,
    pub reference: usize,
    pub target: u32,
    pub pairs: usize,
    /// Σ S⁻¹.
    pub information: Matrix2<f64>,
    /// Σ S⁻¹ r.
    pub weighted_residual: Vector2<f64>,
    /// Σ S⁻¹ J in the subject's six bias slots, and in the reference radar's: how their
    /// bias errors move the weighted mean residual.
    pub subject_sensitivity: Matrix2x6<f64>,
    pub reference_sensitivity: Matrix2x6<f64>,
}

/// [`Problem::cross_fits`]' answer: target by target, and each side of each link over
/// all its targets (the subject's side first).
pub struct CrossFits {
    pub targets: Vec<CrossFit>,
    pub sides: Vec<LinkSide>,
}

impl Problem<'_> {
    /// Every radar link's pairs at `params`, summed by target, in link order and
    /// ascending target within a link, and summed by link side, with plot times counted
    /// from `epoch_s`. Every pair counts, the gate's outliers too: a station's lie is
    /// what the gate would partly hide.
    pub fn cross_fits(&self, params: &[BiasVector], epoch_s: f64) -> CrossFits {
        let located = self.locate(params, None, &self.touched(false), Wanted::Every);
        let mut fits = Vec::new();
        let mut sides = Vec::new();
        let time = Param::TimeOffset.slot();
        for (li, link) in self.links.iter().enumerate() {
            let Source::Radar(reference) = link.reference else {
                continue;
            };
            let ctx = self.link_context(li, params);
            let aligned = self.link_pairs(link, params);
            let proj = self.projections(link, &aligned.pairs, &located);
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
            // Targets on every core, joined in target order: the same whatever the threads.
            let mine: Vec<(CrossFit, [LinkSide; 2])> = runs
                .par_iter()
                .map(|(target, range)| {
                    let mut side = [
                        LinkSide::new(link.subject, reference),
                        LinkSide::new(reference, link.subject),
                    ];
                    let mut fit = CrossFit {
                        subject: link.subject,
                        reference,
                        target: *target,
                        pairs: 0,
                        information: Matrix2::zeros(),
                        weighted_residual: Vector2::zeros(),
                        subject_sensitivity: Matrix2x6::zeros(),
                        reference_sensitivity: Matrix2x6::zeros(),
                    };
                    for pi in range.clone() {
                        let pair = &aligned.pairs[pi];
                        let Some(pe) = self.eval_pair::<false, true, true>(
                            &ctx,
                            params,
                            &located,
                            pair,
                            proj.get(pi),
                        ) else {
                            continue;
                        };
                        fit.pairs += 1;
                        fit.information += pe.s_inv;
                        fit.weighted_residual += pe.s_inv * pe.r;
                        let js = pe.j.fixed_view::<2, 6>(0, 0).into_owned();
                        let jr = pe.j.fixed_view::<2, 6>(0, 6).into_owned();
                        fit.subject_sensitivity += pe.s_inv * js;
                        fit.reference_sensitivity += pe.s_inv * jr;
                        // Each side's time column is the along-track direction its own
                        // late clock moves the residual by (the track's velocity, of
                        // opposite signs).
                        let plot = &self.obs.radars[link.subject].samples[pair.s()];
                        let tau_h = (plot.time_s - epoch_s) / 3600.0;
                        let (vs, vr) = (js.column(time).into_owned(), jr.column(time).into_owned());
                        side[0].add(&js, &jr, &pe.s_inv, &pe.r, &vs, tau_h);
                        side[1].add(&jr, &js, &pe.s_inv, &pe.r, &vr, tau_h);
                    }
                    (fit, side)
                })
                .filter(|(fit, _)| fit.pairs > 0)
                .collect();
            // Summed in target order: the same whatever the threads.
            if !mine.is_empty() {
                let mut sum = [
                    LinkSide::new(link.subject, reference),
                    LinkSide::new(reference, link.subject),
                ];
                for (_, s) in &mine {
                    sum[0] += &s[0];
                    sum[1] += &s[1];
                }
                sides.extend(sum);
            }
            fits.extend(mine.into_iter().map(|(fit, _)| fit));
        }
        CrossFits {
            targets: fits,
            sides,
        }
    }
}
