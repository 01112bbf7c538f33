//! Locating plots: each radar's plots placed in the common frame at given biases, ahead
//! for a whole radar or pair by pair where only a pair needs one.

use std::sync::Arc;

use nalgebra::{Matrix2x3, Vector3};
use rayon::prelude::*;

use super::pairs::{Aligned, LinkPairs, PairRef};
use super::{Link, PAIRS_A_TASK, Problem, Source};
use crate::alignment::PlotSample;
use crate::domain::params::{BiasVector, Param, true_range_m};
use crate::geometry::{Frame, Located, east_north_projection};

/// One radar's located plots, shared between iterations while the radar's bias is
/// fixed; empty for radars no link touches and for a frozen link's subject, whose plots
/// [`Problem::eval_pair`] locates pair by pair (see [`Problem::located_ahead`]).
pub(super) type RadarLocated = std::sync::Arc<Vec<Option<Located>>>;

/// Which plots [`Problem::relocate`] locates.
#[derive(Clone, Copy)]
pub(super) enum Wanted<'u> {
    /// Every plot of a needed radar.
    Every,
    /// Per radar, only the plots a mask marks (no mask: every plot).
    Used(&'u [Option<Vec<bool>>]),
}

pub(super) struct LinkContext<'l> {
    pub(super) link: &'l Link,
    pub(super) ref_times: &'l [f64],
    /// Reference reported time minus subject reported time of the same instant.
    pub(super) shift: f64,
    /// The subject's true site under its bias (its plots located pair by pair where
    /// they are not located ahead).
    pub(super) subject_site_m: Vector3<f64>,
    /// The sine and cosine of the subject's azimuth bias, which a frozen link's subject
    /// plots are rotated by.
    pub(super) subject_sin_cos_d: (f64, f64),
}

impl Problem<'_> {
    /// The radars whose plots a solve locates ahead, for every plot: those of the links
    /// evaluated in full, and the reference radars of frozen ones. A frozen link's
    /// subject is located pair by pair where it is needed (the freeze, the covariance):
    /// its passes do not locate, and only its paired plots are ever located.
    pub(super) fn located_ahead(&self) -> Vec<bool> {
        let mut ahead = vec![false; self.network.radars.len()];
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
    pub(super) fn touched(&self, in_full: bool) -> Vec<bool> {
        let mut needed = vec![false; self.network.radars.len()];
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
    pub(super) fn locate(
        &self,
        params: &[BiasVector],
        previous: Option<&[RadarLocated]>,
        needed: &[bool],
        wanted: Wanted,
    ) -> Vec<RadarLocated> {
        let mut located: Vec<RadarLocated> = (0..self.network.radars.len())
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
    pub(super) fn used_plots(&self, aligned: &[Aligned]) -> Vec<Option<Vec<bool>>> {
        let mut used: Vec<Option<Vec<bool>>> = vec![None; self.network.radars.len()];
        if self.estimates_time {
            return used;
        }
        let mut subject = vec![false; self.network.radars.len()];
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
    pub(super) fn relocate(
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
            let site = &self.network.radars[r].site;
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

    pub(super) fn reference_position(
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

    /// A pair's subject plot, located: as located ahead, or here where it was not (a
    /// frozen link's subject).
    pub(super) fn subject_plot(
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
            self.network.radars[link.subject].site.locate_at(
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
    pub(super) fn locate_rotated(
        &self,
        ctx: &LinkContext,
        bias: &BiasVector,
        p: &PlotSample,
        (sin_az, cos_az): (f64, f64),
    ) -> Option<Located> {
        let (sin_d, cos_d) = ctx.subject_sin_cos_d;
        let (st, ct) = rotated(sin_az, cos_az, sin_d, cos_d);
        let rho = true_range_m(bias, p.range_m);
        self.network.radars[ctx.link.subject].site.locate_from(
            &ctx.subject_site_m,
            rho,
            st,
            ct,
            p.altitude_m,
        )
    }

    pub(super) fn link_context(&self, li: usize, params: &[BiasVector]) -> LinkContext<'_> {
        let link = &self.links[li];
        let bias = &params[link.subject];
        LinkContext {
            link,
            ref_times: self.reference_times(link.reference).0,
            shift: Self::time_offset(params, link.reference) - bias[Param::TimeOffset.slot()],
            subject_site_m: self.network.radars[link.subject]
                .site
                .shifted(bias[Param::SiteEast.slot()], bias[Param::SiteNorth.slot()]),
            subject_sin_cos_d: bias[Param::AzimuthOffset.slot()].sin_cos(),
        }
    }

    /// Time-aligns every link's subject plots with the reference track.
    pub(super) fn build_pairs(
        &self,
        params: &[BiasVector],
        located: &[RadarLocated],
    ) -> Vec<LinkPairs> {
        self.with_projections(self.align(params), located)
    }

    /// Each link's `aligned` pairs with their planes (on the ellipsoid).
    pub(super) fn with_projections(
        &self,
        aligned: Vec<Aligned>,
        located: &[RadarLocated],
    ) -> Vec<LinkPairs> {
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

    /// Each pair's east/north plane on the ellipsoid (none in the flat frame).
    pub(super) fn projections(
        &self,
        link: &Link,
        pairs: &[PairRef],
        located: &[RadarLocated],
    ) -> Vec<Matrix2x3<f64>> {
        if self.network.frame != Frame::Wgs84 {
            return Vec::new();
        }
        pairs
            .iter()
            .map(|p| {
                let at = self
                    .reference_position(link.reference, located, p.k0())
                    .unwrap_or(self.network.radars[link.subject].site.origin);
                east_north_projection(Frame::Wgs84, &at)
            })
            .collect()
    }
}

/// sin/cos(az − δ) from sin/cos(az) and sin/cos(δ): no trigonometric call a plot.
#[inline(always)]
pub(super) fn rotated(sin_az: f64, cos_az: f64, sin_d: f64, cos_d: f64) -> (f64, f64) {
    (
        sin_az * cos_d - cos_az * sin_d,
        cos_az * cos_d + sin_az * sin_d,
    )
}
