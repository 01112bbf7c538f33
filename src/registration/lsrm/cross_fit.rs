//! How two radars agree on each target they both see, at fixed biases: the sums a test
//! of a radar against its neighbours needs, in information form (they combine over pairs
//! by addition).

use nalgebra::{Matrix2, Matrix2x6, Matrix6, Vector2, Vector6};
use rayon::prelude::*;

use super::{Problem, Source, Wanted};
use crate::domain::params::BiasVector;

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

/// One radar link's pairs over all its targets: each radar's normal equations on them,
/// Σ Jᵀ S⁻¹ J and Σ Jᵀ S⁻¹ r in its six bias slots (the subject's and the reference
/// radar's Jacobians), what a solution separation takes the link out of an estimate with.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LinkNormals {
    pub subject: usize,
    pub reference: usize,
    pub subject_normal: Matrix6<f64>,
    pub subject_residual: Vector6<f64>,
    pub reference_normal: Matrix6<f64>,
    pub reference_residual: Vector6<f64>,
}

impl LinkNormals {
    fn new(subject: usize, reference: usize) -> LinkNormals {
        LinkNormals {
            subject,
            reference,
            subject_normal: Matrix6::zeros(),
            subject_residual: Vector6::zeros(),
            reference_normal: Matrix6::zeros(),
            reference_residual: Vector6::zeros(),
        }
    }

    fn add(mut self, other: &LinkNormals) -> LinkNormals {
        self.subject_normal += other.subject_normal;
        self.subject_residual += other.subject_residual;
        self.reference_normal += other.reference_normal;
        self.reference_residual += other.reference_residual;
        self
    }
}

/// [`Problem::cross_fits`]' answer: target by target, and link by link.
pub struct CrossFits {
    pub targets: Vec<CrossFit>,
    pub links: Vec<LinkNormals>,
}

impl Problem<'_> {
    /// Every radar link's pairs at `params`, summed by target, in link order and
    /// ascending target within a link, and summed by link. Every pair counts, the gate's
    /// outliers too: a station's lie is what the gate would partly hide.
    pub fn cross_fits(&self, params: &[BiasVector]) -> CrossFits {
        let located = self.locate(params, None, &self.touched(false), Wanted::Every);
        let mut fits = Vec::new();
        let mut normals = Vec::new();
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
            let mine: Vec<(CrossFit, LinkNormals)> = runs
                .par_iter()
                .map(|(target, range)| {
                    let mut normal = LinkNormals::new(link.subject, reference);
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
                        let js = pe.j.fixed_view::<2, 6>(0, 0);
                        let jr = pe.j.fixed_view::<2, 6>(0, 6);
                        let (sjs, sjr) = (pe.s_inv * js, pe.s_inv * jr);
                        fit.subject_sensitivity += sjs;
                        fit.reference_sensitivity += sjr;
                        normal.subject_normal += js.transpose() * sjs;
                        normal.subject_residual += sjs.transpose() * pe.r;
                        normal.reference_normal += jr.transpose() * sjr;
                        normal.reference_residual += sjr.transpose() * pe.r;
                    }
                    (fit, normal)
                })
                .filter(|(fit, _)| fit.pairs > 0)
                .collect();
            // Summed in target order: the same whatever the threads.
            if !mine.is_empty() {
                let sum = mine
                    .iter()
                    .fold(LinkNormals::new(link.subject, reference), |a, (_, n)| {
                        a.add(n)
                    });
                normals.push(sum);
            }
            fits.extend(mine.into_iter().map(|(fit, _)| fit));
        }
        CrossFits {
            targets: fits,
            links: normals,
        }
    }
}
