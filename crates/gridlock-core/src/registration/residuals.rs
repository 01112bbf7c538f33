//! The residuals' summary a run publishes: whitened residual histograms per link.

use serde::Serialize;

use super::estimate::{NetworkSolution, REFERENCE};
use super::lsrm::{Link, Problem, Source};
use crate::alignment::Observations;
use crate::domain::params::BiasVector;
use crate::network::Network;

/// Half-width of [`ResidualSummary::histogram`], in standard deviations.
pub const RESIDUAL_HISTOGRAM_HALF: f64 = 4.0;
/// Bins of [`ResidualSummary::histogram`] over ±[`RESIDUAL_HISTOGRAM_HALF`].
pub const RESIDUAL_HISTOGRAM_BINS: usize = 24;

/// A radar's residuals against what it was registered against, at the run's estimates,
/// whitened by each pair's covariance: where the noise model holds, each pair's two
/// components are standard normal draws. Taken on a sample of at most a few thousand
/// pairs a link; kept with the estimate so that a report can draw them without plots.
#[derive(Debug, Clone, PartialEq, Serialize, serde::Deserialize, utoipa::ToSchema)]
pub struct ResidualSummary {
    /// Sampled pairs inside the outlier gate (two components each).
    pub pairs: usize,
    /// Sampled pairs beyond the gate: counted, not in the figures.
    pub beyond_gate: usize,
    /// Mean of the whitened components (expected 0).
    pub mean: f64,
    /// Their standard deviation (expected 1).
    pub sd: f64,
    /// Components per bin, [`RESIDUAL_HISTOGRAM_BINS`] equal bins over ±4.
    pub histogram: Vec<usize>,
    /// Components at or beyond ±4 (not in `histogram`).
    pub outside: usize,
}

impl ResidualSummary {
    /// The summary of whitened pair residuals; `None` without a pair inside the gate.
    pub(super) fn of(whitened: &[[f64; 2]], beyond_gate: usize) -> Option<Self> {
        if whitened.is_empty() {
            return None;
        }
        let n = (2 * whitened.len()) as f64;
        let values = || whitened.iter().flatten().copied();
        let mean = values().sum::<f64>() / n;
        let sd = (values().map(|x| (x - mean).powi(2)).sum::<f64>() / n).sqrt();
        let width = 2.0 * RESIDUAL_HISTOGRAM_HALF / RESIDUAL_HISTOGRAM_BINS as f64;
        let mut histogram = vec![0; RESIDUAL_HISTOGRAM_BINS];
        let mut outside = 0;
        for v in values() {
            if v.abs() < RESIDUAL_HISTOGRAM_HALF {
                let bin = ((v + RESIDUAL_HISTOGRAM_HALF) / width) as usize;
                histogram[bin.min(RESIDUAL_HISTOGRAM_BINS - 1)] += 1;
            } else {
                outside += 1;
            }
        }
        Some(ResidualSummary {
            pairs: whitened.len(),
            beyond_gate,
            mean,
            sd,
            histogram,
            outside,
        })
    }
}

/// Sets each estimate's `residuals`: the radar's against its own link at the solution's
/// estimates; `None` for a radar without a solved link (a fixed master, no pairs).
pub fn attach_residuals(network: &Network, obs: &Observations, solution: &mut NetworkSolution) {
    let links: Vec<Link> = solution
        .estimates
        .iter()
        .enumerate()
        .filter(|(_, e)| e.datum.is_some())
        .filter_map(|(s, e)| {
            let against = e.reference.as_deref()?;
            let reference = if against == REFERENCE {
                Source::Reference
            } else {
                Source::Radar(network.radar_index(against)?)
            };
            Some(Link {
                subject: s,
                reference,
            })
        })
        .collect();
    let params: Vec<BiasVector> = solution.estimates.iter().map(|e| e.bias).collect();
    for e in &mut solution.estimates {
        e.residuals = None;
    }
    for l in
        Problem::new(network, obs, links, &[], network.registration.weighting).residuals(&params)
    {
        solution.estimates[l.link.subject].residuals = ResidualSummary::of(&l.whitened, l.outliers);
    }
}
