//! One pair evaluated: its residual in the pair's east/north plane, its covariance and
//! its Jacobians.

use nalgebra::{Matrix2, Matrix2x3, Matrix2x6, SMatrix, Vector2, Vector3};

use super::locate::LinkContext;
use super::locate::RadarLocated;
use super::pairs::PairRef;
use super::{Problem, Source};
use crate::domain::params::{BiasVector, Param};
use crate::geometry::{Located, SiteGeometry};

type Matrix2x12 = SMatrix<f64, 2, 12>;

pub(super) struct PairEval {
    /// The reference position in the pair's east/north plane.
    pub(super) reference_en: Vector2<f64>,
    /// ∂r/∂(range, azimuth noise) of the subject plot and of the two reference samples
    /// (for reference data: ∂r/∂(east, north) position noise).
    pub(super) a_s: Matrix2<f64>,
    pub(super) a_r0: Matrix2<f64>,
    pub(super) a_r1: Matrix2<f64>,
    pub(super) r: Vector2<f64>,
    pub(super) d2: f64,
    pub(super) s_inv: Matrix2<f64>,
    /// ∂r/∂(subject slots, reference slots).
    pub(super) j: Matrix2x12,
}

/// A pair's east/north plane: the flat frame's own x/y (the first two rows, nothing to
/// multiply), or the tangent plane at the reference position (wgs84).
#[derive(Clone, Copy)]
pub(super) struct Plane<'p>(pub(super) Option<&'p Matrix2x3<f64>>);

impl Plane<'_> {
    pub(super) fn vector(&self, v: &Vector3<f64>) -> Vector2<f64> {
        match self.0 {
            Some(e) => e * v,
            None => v.xy(),
        }
    }

    /// P Pᵀ: the plane's image of an isotropic covariance of unit variance.
    pub(super) fn gram(&self) -> Matrix2<f64> {
        match self.0 {
            Some(e) => e * e.transpose(),
            None => Matrix2::identity(),
        }
    }

    pub(super) fn located(&self, l: &Located) -> InPlane {
        InPlane {
            d_range: self.vector(&l.d_range),
            d_azimuth: self.vector(&l.d_azimuth),
            range_true_m: l.range_true_m,
        }
    }

    /// A site's east and north axes in the plane (where a site error moves a plot).
    pub(super) fn site_axes(&self, site: &SiteGeometry) -> [Vector2<f64>; 2] {
        [
            self.vector(&site.basis.column(0).into_owned()),
            self.vector(&site.basis.column(1).into_owned()),
        ]
    }
}

/// A located plot's derivatives in a pair's plane (as [`Located`]'s, two rows).
#[derive(Clone, Copy)]
pub(super) struct InPlane {
    pub(super) d_range: Vector2<f64>,
    pub(super) d_azimuth: Vector2<f64>,
    pub(super) range_true_m: f64,
}

impl InPlane {
    /// Its position covariance from the radar's range and azimuth noise.
    pub(super) fn covariance(&self, range_sigma_m: f64, azimuth_sigma_rad: f64) -> Matrix2<f64> {
        let r = self.d_range * range_sigma_m;
        let a = self.d_azimuth * azimuth_sigma_rad;
        r * r.transpose() + a * a.transpose()
    }

    /// ∂position/∂bias for the position-dependent slots, as [`Located::jacobian`].
    pub(super) fn jacobian(
        &self,
        site_axes: &[Vector2<f64>; 2],
        bias: &BiasVector,
    ) -> Matrix2x6<f64> {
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
    pub(super) fn noise_partials(&self, gain: f64) -> Matrix2<f64> {
        Matrix2::from_columns(&[self.d_range / gain, self.d_azimuth])
    }
}

impl Problem<'_> {
    /// Residual, covariance and Jacobian of one pair; `None` when a plot of it cannot be
    /// located or its covariance is singular. The noise partials (`a_s`, `a_r0`, `a_r1`)
    /// only with `NOISE`: a pass does not need them (zero otherwise).
    pub(super) fn eval_pair<const NOISE: bool, const JAC: bool, const REF_JAC: bool>(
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

    /// [`Self::eval_pair`] with the subject plot located as `ls`. `JAC`: the Jacobian
    /// (without it zero); `REF_JAC`: with it, a reference radar's six columns too (without
    /// them zero: where nothing uses them, they are not formed). Inlined, and bound by its
    /// callers where it is built: a 360-byte evaluation copied out and between match arms
    /// was a tenth of the covariance's time (perf, the pairwise bench).
    #[inline(always)]
    pub(super) fn eval_located<const NOISE: bool, const JAC: bool, const REF_JAC: bool>(
        &self,
        ctx: &LinkContext,
        params: &[BiasVector],
        located: &[RadarLocated],
        pair: &PairRef,
        proj: Option<&Matrix2x3<f64>>,
        ls: &Located,
    ) -> Option<PairEval> {
        let link = ctx.link;
        let subject_cfg = &self.network.radars[link.subject];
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
                let rc = &self.network.radars[r];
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
}
