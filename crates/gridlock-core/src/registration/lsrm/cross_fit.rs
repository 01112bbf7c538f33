//! How two radars agree on each target they both see, at fixed biases: the sums a test
//! of a radar against its neighbours needs, in information form (they combine over pairs
//! by addition).

use nalgebra::{Matrix2, Matrix2x6, Vector2};
use rayon::prelude::*;

use super::locate::{RadarLocated, Wanted};
use super::{LinkSide, Problem, Source};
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
    ///
    /// The links are taken by their reference radar, one reference's plots located at a
    /// time and the subjects' plots where each pair needs them: the check holds one
    /// radar's locations, not the network's.
    pub fn cross_fits(&self, params: &[BiasVector], epoch_s: f64) -> CrossFits {
        let n = self.network.radars.len();
        let mut by_reference: Vec<Vec<usize>> = vec![Vec::new(); n];
        for (li, link) in self.links.iter().enumerate() {
            if let Source::Radar(r) = link.reference {
                by_reference[r].push(li);
            }
        }
        let mut per_link: Vec<Option<LinkCross>> = vec![None; self.links.len()];
        let mut located = vec![RadarLocated::default(); n];
        let mut needed = vec![false; n];
        for (r, group) in by_reference
            .iter()
            .enumerate()
            .filter(|(_, g)| !g.is_empty())
        {
            needed[r] = true;
            self.relocate(params, &mut located, &needed, true, Wanted::Every);
            needed[r] = false;
            for &li in group {
                per_link[li] = self.link_cross(li, r, params, &located, epoch_s);
            }
            located[r] = RadarLocated::default();
        }
        let mut fits = CrossFits {
            targets: Vec::new(),
            sides: Vec::new(),
        };
        for link in per_link.into_iter().flatten() {
            fits.targets.extend(link.targets);
            fits.sides.extend(link.sides);
        }
        fits
    }

    /// One radar link's [`Problem::cross_fits`], its reference radar's plots in
    /// `located`; `None` without pairs.
    fn link_cross(
        &self,
        li: usize,
        reference: usize,
        params: &[BiasVector],
        located: &[RadarLocated],
        epoch_s: f64,
    ) -> Option<LinkCross> {
        let link = &self.links[li];
        let time = Param::TimeOffset.slot();
        let ctx = self.link_context(li, params);
        let aligned = self.link_pairs(link, params);
        let proj = self.projections(link, &aligned.pairs, located);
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
                        located,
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
                    // Each side's time column is the along-track direction its own late
                    // clock moves the residual by (the track's velocity, of opposite
                    // signs).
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
        if mine.is_empty() {
            return None;
        }
        // Summed in target order: the same whatever the threads.
        let mut sides = [
            LinkSide::new(link.subject, reference),
            LinkSide::new(reference, link.subject),
        ];
        for (_, s) in &mine {
            sides[0] += &s[0];
            sides[1] += &s[1];
        }
        Some(LinkCross {
            targets: mine.into_iter().map(|(fit, _)| fit).collect(),
            sides,
        })
    }
}

/// One link's part of [`CrossFits`].
#[derive(Clone)]
struct LinkCross {
    targets: Vec<CrossFit>,
    sides: [LinkSide; 2],
}
