//! One radar's own sums over some of its pairs (with an aircraft's references, or with
//! another radar, on either side of the link): its normal equations and what a test of
//! its clock needs. They combine over pairs, targets and links by addition.

use std::ops::AddAssign;

use nalgebra::{Matrix2, Matrix2x6, Matrix6, RowVector6, SMatrix, Vector2, Vector6};

/// With S a pair's noise covariance, r its residual, J the radar's Jacobian in its six
/// bias slots, v the along-track direction a late clock of the radar moves the residual
/// by (the track's velocity, its sign the radar's side of the pair) and τ the plot's
/// time in hours from an epoch:
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SubjectSums {
    pub pairs: usize,
    /// Σ rᵀ S⁻¹ r: what is left of it after a regression is the regression's χ².
    pub chi2: f64,
    /// Σ Jᵀ S⁻¹ J and Σ Jᵀ S⁻¹ r: the radar's normal equations on these pairs, what a
    /// test profiles its own bias out with.
    pub normal: Matrix6<f64>,
    pub normal_residual: Vector6<f64>,
    /// Σ vᵀ S⁻¹ v, Σ vᵀ S⁻¹ r and Σ vᵀ S⁻¹ J: a constant time shift.
    pub time_information: f64,
    pub time_weighted_residual: f64,
    pub time_bias_sensitivity: RowVector6<f64>,
    /// Σ τ vᵀ S⁻¹ v, Σ τ² vᵀ S⁻¹ v, Σ τ vᵀ S⁻¹ r and Σ τ vᵀ S⁻¹ J: a shift growing with
    /// time (a drifting clock) beside the constant one.
    pub drift_cross: f64,
    pub drift_information: f64,
    pub drift_weighted_residual: f64,
    pub drift_bias_sensitivity: RowVector6<f64>,
}

impl SubjectSums {
    pub fn zero() -> SubjectSums {
        SubjectSums {
            pairs: 0,
            chi2: 0.0,
            normal: Matrix6::zeros(),
            normal_residual: Vector6::zeros(),
            time_information: 0.0,
            time_weighted_residual: 0.0,
            time_bias_sensitivity: RowVector6::zeros(),
            drift_cross: 0.0,
            drift_information: 0.0,
            drift_weighted_residual: 0.0,
            drift_bias_sensitivity: RowVector6::zeros(),
        }
    }

    /// Adds one pair.
    pub(crate) fn add(
        &mut self,
        j: &Matrix2x6<f64>,
        s_inv: &Matrix2<f64>,
        r: &Vector2<f64>,
        v: &Vector2<f64>,
        tau_h: f64,
    ) {
        let sv = s_inv * v;
        let sj = s_inv * j;
        let vsv = v.dot(&sv);
        let vsj = sv.transpose() * j;
        self.pairs += 1;
        self.chi2 += r.dot(&(s_inv * r));
        self.normal += j.transpose() * sj;
        self.normal_residual += sj.transpose() * r;
        self.time_information += vsv;
        self.time_weighted_residual += sv.dot(r);
        self.time_bias_sensitivity += vsj;
        self.drift_cross += tau_h * vsv;
        self.drift_information += tau_h * tau_h * vsv;
        self.drift_weighted_residual += tau_h * sv.dot(r);
        self.drift_bias_sensitivity += vsj * tau_h;
    }
}

impl AddAssign<&SubjectSums> for SubjectSums {
    fn add_assign(&mut self, o: &SubjectSums) {
        self.pairs += o.pairs;
        self.chi2 += o.chi2;
        self.normal += o.normal;
        self.normal_residual += o.normal_residual;
        self.time_information += o.time_information;
        self.time_weighted_residual += o.time_weighted_residual;
        self.time_bias_sensitivity += o.time_bias_sensitivity;
        self.drift_cross += o.drift_cross;
        self.drift_information += o.drift_information;
        self.drift_weighted_residual += o.drift_weighted_residual;
        self.drift_bias_sensitivity += o.drift_bias_sensitivity;
    }
}

/// One side of a radar link over all its targets: the radar's own sums, and how its
/// partner's bias error moves them, Σ [J v τv]ᵀ S⁻¹ J_partner (rows: the radar's six
/// slots, the shift, the drift), what a test of the radar's clock carries the partner's
/// uncertainty with.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LinkSide {
    pub radar: usize,
    pub partner: usize,
    pub own: SubjectSums,
    pub partner_sensitivity: SMatrix<f64, 8, 6>,
}

impl LinkSide {
    pub(crate) fn new(radar: usize, partner: usize) -> LinkSide {
        LinkSide {
            radar,
            partner,
            own: SubjectSums::zero(),
            partner_sensitivity: SMatrix::zeros(),
        }
    }

    /// Adds one pair: `j` the radar's Jacobian, `j_partner` the partner's.
    pub(crate) fn add(
        &mut self,
        j: &Matrix2x6<f64>,
        j_partner: &Matrix2x6<f64>,
        s_inv: &Matrix2<f64>,
        r: &Vector2<f64>,
        v: &Vector2<f64>,
        tau_h: f64,
    ) {
        self.own.add(j, s_inv, r, v, tau_h);
        let sp = s_inv * j_partner;
        let mut rows = self.partner_sensitivity.fixed_view_mut::<6, 6>(0, 0);
        rows += j.transpose() * sp;
        let sv = sp.transpose() * v;
        for c in 0..6 {
            self.partner_sensitivity[(6, c)] += sv[c];
            self.partner_sensitivity[(7, c)] += tau_h * sv[c];
        }
    }
}

impl AddAssign<&LinkSide> for LinkSide {
    fn add_assign(&mut self, o: &LinkSide) {
        self.own += &o.own;
        self.partner_sensitivity += o.partner_sensitivity;
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Sums added pair by pair equal the same pairs added as two parts.
    #[test]
    fn sums_combine_by_addition() {
        let j = Matrix2x6::from_fn(|i, k| (i + 2 * k) as f64 * 0.1 - 0.3);
        let jp = Matrix2x6::from_fn(|i, k| (3 * i + k) as f64 * 0.05);
        let s_inv = Matrix2::new(2.0, 0.3, 0.3, 1.0);
        let pairs = [
            (Vector2::new(1.0, -2.0), Vector2::new(200.0, 30.0), 0.1),
            (Vector2::new(-0.5, 0.7), Vector2::new(-150.0, 90.0), 0.4),
            (Vector2::new(0.2, 0.1), Vector2::new(10.0, -240.0), 0.7),
        ];
        let mut whole = LinkSide::new(1, 2);
        let (mut a, mut b) = (LinkSide::new(1, 2), LinkSide::new(1, 2));
        for (i, (r, v, tau)) in pairs.iter().enumerate() {
            whole.add(&j, &jp, &s_inv, r, v, *tau);
            let part = if i == 0 { &mut a } else { &mut b };
            part.add(&j, &jp, &s_inv, r, v, *tau);
        }
        a += &b;
        assert_eq!(a.own.pairs, 3);
        assert!((a.own.drift_information - whole.own.drift_information).abs() < 1e-9);
        assert!((a.partner_sensitivity - whole.partner_sensitivity).norm() < 1e-9);
        // The drift row is the shift row weighted by each pair's time.
        let shift: f64 = pairs
            .iter()
            .map(|(_, v, tau)| tau * ((s_inv * jp).transpose() * v)[0])
            .sum();
        assert!((whole.partner_sensitivity[(7, 0)] - shift).abs() < 1e-9);
    }
}
