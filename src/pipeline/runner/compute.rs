//! A run's computation, off the async runtime: the registration of a buffer snapshot,
//! the residuals kept with the estimates, and the split distance; nothing is stored here.

use crate::alignment::associate::Prior;
use crate::alignment::buffer::Snapshot;
use crate::config::Config;
use crate::domain::Corrections;
use crate::registration::{self, HeldCalibration, NetworkSolution, Status, register_network};
use crate::storage::SplitFigures;
use crate::tracks::quality;

/// What a run starts from (see `Runner::starting_point`).
pub(super) struct Start {
    pub(super) held: Option<HeldCalibration>,
    pub(super) priors: Vec<Prior>,
    /// The corrections in force, for the split distance of radars this run leaves out.
    pub(super) in_force: Corrections,
}

/// What a run computes off the async runtime, before anything is stored.
pub(super) struct Computed {
    /// With each estimate's residuals attached.
    pub(super) solution: NetworkSolution,
    pub(super) plots: usize,
    pub(super) reference_points: usize,
    pub(super) data_time: Option<f64>,
    pub(super) split: Option<SplitFigures>,
}

/// The registration of a buffer snapshot, its residuals, and the split distance over the
/// `recent` data with this run's corrections (where accepted) and those in force.
pub(super) fn compute(
    config: &Config,
    snapshot: &Snapshot,
    recent: &Snapshot,
    start: Start,
) -> Computed {
    let obs = snapshot.observations(&config.network);
    let plots = obs.radars.iter().map(|r| r.len()).sum::<usize>() + obs.untargeted;
    let mut solution = register_network(
        &config.network,
        &obs,
        config.network.mode,
        start.held.as_ref(),
        &start.priors,
    );
    // Kept with the estimates: what a report draws without the plots.
    registration::attach_residuals(&config.network, &obs, &mut solution);
    let mut biases = start.in_force.padded(config.network.radars.len());
    for (b, e) in biases.iter_mut().zip(&solution.estimates) {
        if e.status == Status::Accepted {
            *b = e.bias;
        }
    }
    let q = quality(config, &recent.observations(&config.network), &biases);
    Computed {
        reference_points: obs.reference.len(),
        solution,
        plots,
        data_time: snapshot.newest_time(),
        split: (q.pairs > 0).then_some(SplitFigures {
            pairs: q.pairs as i64,
            raw_median_m: q.raw_median_m,
            raw_p95_m: q.raw_p95_m,
            corrected_median_m: q.corrected_median_m,
            corrected_p95_m: q.corrected_p95_m,
        }),
    }
}
