//! From a solve's outcome to a radar's estimate: its status and fit figures.

use super::estimate::{AssociationFigures, RadarEstimate, Status};
use super::lsrm::Outcome;
use crate::network::Network;

/// Status from the figures of one adjustment.
pub(super) fn judge(network: &Network, outcome: &Outcome, condition: f64, pairs: usize) -> Status {
    let reg = &network.registration;
    if pairs == 0 || pairs < reg.min_pairs {
        Status::InsufficientData
    } else if !condition.is_finite() || condition > reg.max_condition {
        Status::IllConditioned
    } else if !outcome.converged || outcome.chi2_per_dof > reg.max_chi2_per_dof {
        Status::Inconsistent
    } else {
        Status::Accepted
    }
}

pub(super) fn fill_figures(
    est: &mut RadarEstimate,
    outcome: &Outcome,
    link_ids: &[usize],
    condition: f64,
) {
    let pairs: usize = link_ids.iter().map(|&l| outcome.links[l].pairs).sum();
    let gated: usize = link_ids.iter().map(|&l| outcome.links[l].gated).sum();
    if pairs > 0 {
        est.association = Some(AssociationFigures {
            identity_pairs: pairs - gated,
            gated_pairs: gated,
            ambiguous_rejected: 0,
            misassociation_rate: None,
        });
    }
    let sum_sq: f64 = link_ids.iter().map(|&l| outcome.links[l].sum_sq_m2).sum();
    let chi2: f64 = link_ids.iter().map(|&l| outcome.links[l].chi2).sum();
    est.pairs = pairs;
    est.rejected_pairs = link_ids.iter().map(|&l| outcome.links[l].rejected).sum();
    if pairs > 0 {
        est.residual_rms_m = Some((sum_sq / pairs as f64).sqrt());
        let dof = (2 * pairs).saturating_sub(est.parameters.len()).max(1);
        est.chi2_per_dof = Some(chi2 / dof as f64);
    }
    est.condition = condition.is_finite().then_some(condition);
}
