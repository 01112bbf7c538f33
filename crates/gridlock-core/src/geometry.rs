//! Geometry: the common frame (the seed's flat plane, or WGS84 through ECEF), radar
//! sites, and the measurement model that turns a plot (slant range, azimuth, target
//! height) plus a bias vector into a target position, with its partial derivatives.
//!
//! Positions live in a 3-D Cartesian "common frame": `(x_m, y_m, 0)` in the flat frame,
//! ECEF metres in the wgs84 frame. Residuals are taken in a local east/north plane.

use nalgebra::{Matrix2x3, Matrix3, Vector3};

use crate::domain::params::{BiasVector, Param, true_range_m};

/// WGS84 semi-major axis, metres.
pub const WGS84_A: f64 = 6_378_137.0;
/// WGS84 flattening.
pub const WGS84_F: f64 = 1.0 / 298.257_223_563;
const WGS84_E2: f64 = WGS84_F * (2.0 - WGS84_F);
const WGS84_B: f64 = WGS84_A * (1.0 - WGS84_F);

/// The network's common frame.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Frame {
    Flat,
    Wgs84,
}

/// Geodetic coordinates, radians and metres above the ellipsoid.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Geodetic {
    pub lat_rad: f64,
    pub lon_rad: f64,
    pub height_m: f64,
}

/// Geodetic → ECEF.
pub fn geodetic_to_ecef(g: Geodetic) -> Vector3<f64> {
    let (sl, cl) = g.lat_rad.sin_cos();
    let (so, co) = g.lon_rad.sin_cos();
    let n = WGS84_A / (1.0 - WGS84_E2 * sl * sl).sqrt();
    Vector3::new(
        (n + g.height_m) * cl * co,
        (n + g.height_m) * cl * so,
        (n * (1.0 - WGS84_E2) + g.height_m) * sl,
    )
}

/// ECEF → geodetic, Heikkinen's closed form (exact, no iteration).
pub fn ecef_to_geodetic(p: &Vector3<f64>) -> Geodetic {
    let (a, b, e2) = (WGS84_A, WGS84_B, WGS84_E2);
    let ep2 = (a * a - b * b) / (b * b);
    let (x, y, z) = (p.x, p.y, p.z);
    let r = (x * x + y * y).sqrt();
    let f = 54.0 * b * b * z * z;
    let g = r * r + (1.0 - e2) * z * z - e2 * (a * a - b * b);
    let c = e2 * e2 * f * r * r / (g * g * g);
    let s = (1.0 + c + (c * c + 2.0 * c).sqrt()).cbrt();
    let k = s + 1.0 + 1.0 / s;
    let pp = f / (3.0 * k * k * g * g);
    let q = (1.0 + 2.0 * e2 * e2 * pp).sqrt();
    let r0 = -(pp * e2 * r) / (1.0 + q)
        + (0.5 * a * a * (1.0 + 1.0 / q)
            - pp * (1.0 - e2) * z * z / (q * (1.0 + q))
            - 0.5 * pp * r * r)
            .max(0.0)
            .sqrt();
    let u = ((r - e2 * r0).powi(2) + z * z).sqrt();
    let v = ((r - e2 * r0).powi(2) + (1.0 - e2) * z * z).sqrt();
    let z0 = b * b * z / (a * v);
    Geodetic {
        lat_rad: (z + ep2 * z0).atan2(r),
        lon_rad: y.atan2(x),
        height_m: u * (1.0 - b * b / (a * v)),
    }
}

/// Radii of curvature of the meridian (M) and the prime vertical (N) at a latitude.
pub fn radii_of_curvature(lat_rad: f64) -> (f64, f64) {
    let w = (1.0 - WGS84_E2 * lat_rad.sin().powi(2)).sqrt();
    (WGS84_A * (1.0 - WGS84_E2) / (w * w * w), WGS84_A / w)
}

/// Columns: local east, north, up unit vectors at (lat, lon), in ECEF.
pub fn enu_basis(lat_rad: f64, lon_rad: f64) -> Matrix3<f64> {
    let (sl, cl) = lat_rad.sin_cos();
    let (so, co) = lon_rad.sin_cos();
    Matrix3::new(-so, -sl * co, cl * co, co, -sl * so, cl * so, 0.0, cl, sl)
}

/// The 2×3 projection of a common-frame vector onto the local east/north plane at `p`.
pub fn east_north_projection(frame: Frame, p: &Vector3<f64>) -> Matrix2x3<f64> {
    match frame {
        Frame::Flat => Matrix2x3::new(1.0, 0.0, 0.0, 0.0, 1.0, 0.0),
        Frame::Wgs84 => {
            let g = ecef_to_geodetic(p);
            let b = enu_basis(g.lat_rad, g.lon_rad);
            let e = b.column(0);
            let n = b.column(1);
            Matrix2x3::new(e.x, e.y, e.z, n.x, n.y, n.z)
        }
    }
}

/// A radar's configured site in the common frame.
#[derive(Debug, Clone)]
pub struct SiteGeometry {
    pub frame: Frame,
    /// Common-frame position of the configured site.
    pub origin: Vector3<f64>,
    /// Columns east, north, up at the site.
    pub basis: Matrix3<f64>,
    pub geodetic: Option<Geodetic>,
    /// Radius of curvature of the meridian (M) and prime vertical (N), wgs84 only.
    radii_m: (f64, f64),
}

/// A located plot: target position and the derivatives the estimator needs.
#[derive(Debug, Clone, Copy)]
pub struct Located {
    pub position: Vector3<f64>,
    /// ∂position/∂(true slant range), at constant target height.
    pub d_range: Vector3<f64>,
    /// ∂position/∂(true azimuth), radians.
    pub d_azimuth: Vector3<f64>,
    /// True slant range after removing offset and gain.
    pub range_true_m: f64,
}

impl Located {
    /// ∂position/∂bias for the position-dependent slots (the time slot is zero here:
    /// time offset acts through the alignment).
    pub fn jacobian(&self, site: &SiteGeometry, bias: &BiasVector) -> nalgebra::Matrix3x6<f64> {
        let gain = 1.0 + bias[Param::RangeGain.slot()];
        let mut j = nalgebra::Matrix3x6::zeros();
        j.set_column(Param::RangeOffset.slot(), &(-self.d_range / gain));
        j.set_column(Param::AzimuthOffset.slot(), &(-self.d_azimuth));
        j.set_column(Param::SiteEast.slot(), &site.basis.column(0));
        j.set_column(Param::SiteNorth.slot(), &site.basis.column(1));
        j.set_column(
            Param::RangeGain.slot(),
            &(-self.d_range * (self.range_true_m / gain)),
        );
        j
    }

    /// Position covariance from the radar's range and azimuth noise.
    pub fn covariance(&self, range_sigma_m: f64, azimuth_sigma_rad: f64) -> Matrix3<f64> {
        let r = self.d_range * range_sigma_m;
        let a = self.d_azimuth * azimuth_sigma_rad;
        r * r.transpose() + a * a.transpose()
    }
}

impl SiteGeometry {
    pub fn flat(x_m: f64, y_m: f64) -> SiteGeometry {
        SiteGeometry {
            frame: Frame::Flat,
            origin: Vector3::new(x_m, y_m, 0.0),
            basis: Matrix3::identity(),
            geodetic: None,
            radii_m: (0.0, 0.0),
        }
    }

    pub fn geodetic(lat_rad: f64, lon_rad: f64, height_m: f64) -> SiteGeometry {
        let g = Geodetic {
            lat_rad,
            lon_rad,
            height_m,
        };
        SiteGeometry {
            frame: Frame::Wgs84,
            origin: geodetic_to_ecef(g),
            basis: enu_basis(lat_rad, lon_rad),
            geodetic: Some(g),
            radii_m: radii_of_curvature(lat_rad),
        }
    }

    /// The site shifted by a local east/north offset (the true site under a site bias).
    pub fn shifted(&self, east_m: f64, north_m: f64) -> Vector3<f64> {
        self.origin + self.basis.column(0) * east_m + self.basis.column(1) * north_m
    }

    /// Target position for a plot under `bias` ("measured = true + bias" inverted).
    /// `altitude_m` is the target's ellipsoidal height (wgs84 frame only). `None` when the
    /// geometry is impossible (a height the slant range cannot reach).
    pub fn locate(
        &self,
        bias: &BiasVector,
        range_m: f64,
        azimuth_rad: f64,
        altitude_m: f64,
    ) -> Option<Located> {
        let site = self.shifted(bias[Param::SiteEast.slot()], bias[Param::SiteNorth.slot()]);
        self.locate_at(&site, bias, range_m, azimuth_rad, altitude_m)
    }

    /// [`locate`](Self::locate) from the true site `site` (the surveyed one shifted by
    /// `bias`'s site error, computed once for many plots).
    pub fn locate_at(
        &self,
        site: &Vector3<f64>,
        bias: &BiasVector,
        range_m: f64,
        azimuth_rad: f64,
        altitude_m: f64,
    ) -> Option<Located> {
        let rho = true_range_m(bias, range_m);
        if rho.is_nan() || rho <= 0.0 {
            return None;
        }
        let (st, ct) = (azimuth_rad - bias[Param::AzimuthOffset.slot()]).sin_cos();
        self.locate_from(site, rho, st, ct, altitude_m)
    }

    /// [`locate`](Self::locate) from the true site, the true slant range and the sine and
    /// cosine of the true azimuth: what a solver that rotates precomputed sines by the
    /// azimuth bias (instead of calling `sin_cos` per plot and pass) locates with.
    pub fn locate_from(
        &self,
        site: &Vector3<f64>,
        rho: f64,
        st: f64,
        ct: f64,
        altitude_m: f64,
    ) -> Option<Located> {
        if rho.is_nan() || rho <= 0.0 {
            return None;
        }
        match self.frame {
            Frame::Flat => Some(Located {
                position: site + Vector3::new(rho * st, rho * ct, 0.0),
                d_range: Vector3::new(st, ct, 0.0),
                d_azimuth: Vector3::new(rho * ct, -rho * st, 0.0),
                range_true_m: rho,
            }),
            Frame::Wgs84 => self.locate_wgs84(*site, rho, st, ct, altitude_m),
        }
    }

    fn locate_wgs84(
        &self,
        site: Vector3<f64>,
        rho: f64,
        st: f64,
        ct: f64,
        target_h: f64,
    ) -> Option<Located> {
        let site_h = self.geodetic.map_or(0.0, |g| g.height_m);
        let (m, n) = self.radii_m;
        // Earth radius in the beam's vertical plane: the spherical first guess.
        let r_az = 1.0 / (ct * ct / m + st * st / n);
        let (rs, rt) = (r_az + site_h, r_az + target_h);
        let mut sin_el = (rt * rt - rs * rs - rho * rho) / (2.0 * rho * rs);
        if !(-1.0..=1.0).contains(&sin_el) {
            return None;
        }
        let e = self.basis.column(0).into_owned();
        let nn = self.basis.column(1).into_owned();
        let up = self.basis.column(2).into_owned();
        let dir = |sin_el: f64| {
            let cos_el = (1.0 - sin_el * sin_el).sqrt();
            e * (st * cos_el) + nn * (ct * cos_el) + up * sin_el
        };
        let mut p = site + dir(sin_el) * rho;
        // Newton on the exact ellipsoidal height; dh/d(sin el) from the sphere.
        for _ in 0..4 {
            let h = ecef_to_geodetic(&p).height_m;
            let dh = h - target_h;
            if dh.abs() < 1e-5 {
                break;
            }
            let dh_dsin = rho * rs / (r_az + h);
            sin_el = (sin_el - dh / dh_dsin).clamp(-1.0, 1.0);
            p = site + dir(sin_el) * rho;
        }
        let cos_el = (1.0 - sin_el * sin_el).sqrt();
        if cos_el <= 1e-9 {
            return None;
        }
        // Along the constant-height surface: d(el)/d(rho) from the spherical relation.
        let del_drho = -(rho + rs * sin_el) / (rho * rs * cos_el);
        let ddir_del = e * (-st * sin_el) + nn * (-ct * sin_el) + up * cos_el;
        Some(Located {
            position: p,
            d_range: dir(sin_el) + ddir_del * (rho * del_drho),
            d_azimuth: (e * ct - nn * st) * (rho * cos_el),
            range_true_m: rho,
        })
    }

    /// The inverse: slant range and azimuth (radians) of a common-frame point from the
    /// true site under `bias`, without range/azimuth bias (the simulator's truth).
    pub fn observe(&self, site_east_m: f64, site_north_m: f64, p: &Vector3<f64>) -> (f64, f64) {
        let d = p - self.shifted(site_east_m, site_north_m);
        let local = self.basis.transpose() * d;
        let az = local.x.atan2(local.y).rem_euclid(std::f64::consts::TAU);
        match self.frame {
            Frame::Flat => (local.xy().norm(), az),
            Frame::Wgs84 => (d.norm(), az),
        }
    }

    /// The bias-corrected slant range and azimuth of a plot as seen from the configured
    /// site: what the radar would have measured without its errors.
    pub fn correct(
        &self,
        bias: &BiasVector,
        range_m: f64,
        azimuth_rad: f64,
        altitude_m: f64,
    ) -> Option<(f64, f64)> {
        let located = self.locate(bias, range_m, azimuth_rad, altitude_m)?;
        Some(self.observe(0.0, 0.0, &located.position))
    }

    /// East and north of an ECEF point in this point's tangent plane: the projection
    /// that relates the flat frame to the ellipsoid.
    pub fn to_tangent_plane(&self, p: &Vector3<f64>) -> (f64, f64) {
        let local = self.basis.transpose() * (p - self.origin);
        (local.x, local.y)
    }

    /// The inverse: the point at ellipsoidal height `height_m` whose tangent-plane east
    /// and north are the given ones.
    pub fn from_tangent_plane(&self, east_m: f64, north_m: f64, height_m: f64) -> Geodetic {
        let up = self.basis.column(2).into_owned();
        let base = self.shifted(east_m, north_m);
        let mut u = height_m;
        let mut g = ecef_to_geodetic(&(base + up * u));
        // dh/du is the cosine of the angle between the two verticals: close to one.
        for _ in 0..5 {
            let dh = g.height_m - height_m;
            if dh.abs() < 1e-6 {
                break;
            }
            u -= dh;
            g = ecef_to_geodetic(&(base + up * u));
        }
        g
    }

    /// Local elevation of a point as seen from the configured site, radians.
    pub fn elevation(&self, p: &Vector3<f64>) -> f64 {
        let local = self.basis.transpose() * (p - self.origin);
        local.z.atan2(local.xy().norm())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn geodetic_to_ecef_matches_published_value() {
        // GeographicLib CartConvert documentation example: 33.3 44.4 6000.
        let p = geodetic_to_ecef(Geodetic {
            lat_rad: 33.3f64.to_radians(),
            lon_rad: 44.4f64.to_radians(),
            height_m: 6000.0,
        });
        assert!((p.x - 3_816_209.60).abs() < 0.01, "{p}");
        assert!((p.y - 3_737_108.55).abs() < 0.01, "{p}");
        assert!((p.z - 3_485_109.57).abs() < 0.01, "{p}");
        let eq = geodetic_to_ecef(Geodetic {
            lat_rad: 0.0,
            lon_rad: 0.0,
            height_m: 0.0,
        });
        assert!((eq - Vector3::new(WGS84_A, 0.0, 0.0)).norm() < 1e-6);
        let pole = geodetic_to_ecef(Geodetic {
            lat_rad: std::f64::consts::FRAC_PI_2,
            lon_rad: 0.0,
            height_m: 0.0,
        });
        assert!((pole.z - 6_356_752.314_245).abs() < 1e-3);
    }

    #[test]
    fn ecef_round_trip() {
        for (lat, lon, h) in [
            (48.85, 2.35, 35.0),
            (-33.9, 151.2, 11_000.0),
            (89.0, -120.0, 500.0),
            (0.1, 179.9, -50.0),
        ] {
            let g = Geodetic {
                lat_rad: f64::to_radians(lat),
                lon_rad: f64::to_radians(lon),
                height_m: h,
            };
            let back = ecef_to_geodetic(&geodetic_to_ecef(g));
            assert!((back.lat_rad - g.lat_rad).abs() < 1e-11);
            assert!((back.lon_rad - g.lon_rad).abs() < 1e-11);
            assert!((back.height_m - g.height_m).abs() < 1e-4);
        }
    }

    #[test]
    fn flat_locate_is_the_seed_model() {
        let site = SiteGeometry::flat(1000.0, -2000.0);
        let mut b = BiasVector::zeros();
        b[0] = 150.0;
        b[1] = 0.2f64.to_radians();
        b[2] = 30.0;
        b[3] = -40.0;
        let (rho, th) = (50_000.0, 30f64.to_radians());
        let l = site.locate(&b, rho, th, 0.0).unwrap();
        let x = (rho - 150.0) * (th - b[1]).sin() + 1000.0 + 30.0;
        let y = (rho - 150.0) * (th - b[1]).cos() - 2000.0 - 40.0;
        assert!((l.position.x - x).abs() < 1e-9 && (l.position.y - y).abs() < 1e-9);
    }

    #[test]
    fn wgs84_locate_inverts_observe_and_keeps_height() {
        let site = SiteGeometry::geodetic(48.0f64.to_radians(), 2.0f64.to_radians(), 120.0);
        let target = geodetic_to_ecef(Geodetic {
            lat_rad: 49.8f64.to_radians(),
            lon_rad: 3.1f64.to_radians(),
            height_m: 10_500.0,
        });
        let (rho, az) = site.observe(0.0, 0.0, &target);
        assert!(rho > 200_000.0);
        let l = site
            .locate(&BiasVector::zeros(), rho, az, 10_500.0)
            .unwrap();
        assert!(
            (l.position - target).norm() < 1e-3,
            "{}",
            (l.position - target).norm()
        );
    }

    #[test]
    fn wgs84_derivatives_match_finite_differences() {
        let site = SiteGeometry::geodetic(47.0f64.to_radians(), 1.0f64.to_radians(), 80.0);
        let b = BiasVector::zeros();
        let (rho, az, h) = (180_000.0, 0.7, 9_000.0);
        let l = site.locate(&b, rho, az, h).unwrap();
        let dr = (site.locate(&b, rho + 1.0, az, h).unwrap().position
            - site.locate(&b, rho - 1.0, az, h).unwrap().position)
            / 2.0;
        assert!(
            (dr - l.d_range).norm() < 1e-3 * dr.norm(),
            "{dr} {}",
            l.d_range
        );
        let da = (site.locate(&b, rho, az + 1e-6, h).unwrap().position
            - site.locate(&b, rho, az - 1e-6, h).unwrap().position)
            / 2e-6;
        assert!((da - l.d_azimuth).norm() < 1e-3 * da.norm());
    }

    #[test]
    fn tangent_plane_round_trips() {
        let plane = SiteGeometry::geodetic(48.0f64.to_radians(), 2.0f64.to_radians(), 0.0);
        for (e, n, h) in [
            (0.0, 0.0, 0.0),
            (250_000.0, -120_000.0, 11_000.0),
            (-3.0e5, 3.0e5, 50.0),
        ] {
            let g = plane.from_tangent_plane(e, n, h);
            assert!((g.height_m - h).abs() < 1e-5, "{g:?}");
            let (x, y) = plane.to_tangent_plane(&geodetic_to_ecef(g));
            assert!((x - e).abs() < 1e-6 && (y - n).abs() < 1e-6, "{x} {y}");
        }
    }

    #[test]
    fn correction_undoes_the_bias() {
        let mut b = BiasVector::zeros();
        b[Param::RangeOffset.slot()] = 300.0;
        b[Param::AzimuthOffset.slot()] = 0.002;
        let site = SiteGeometry::flat(1000.0, -2000.0);
        let (r, a) = site.correct(&b, 50_300.0, 1.002, 0.0).unwrap();
        assert!(
            (r - 50_000.0).abs() < 1e-6 && (a - 1.0).abs() < 1e-12,
            "{r} {a}"
        );
        let (r0, a0) = site
            .correct(&BiasVector::zeros(), 50_300.0, 1.002, 0.0)
            .unwrap();
        assert!((r0 - 50_300.0).abs() < 1e-6 && (a0 - 1.002).abs() < 1e-12);
    }
}
