//! Integrity of a run: no source is believed before it is tested against the others.
//!
//! - [`references`]: every GPS/ADS-B aircraft, and the reference feed's time, against
//!   the radars that see them; a faulty aircraft is excluded, a late feed corrected.
//! - [`clocks`]: every radar's clock against the GPS/ADS-B time and its partners'.
//! - [`radars`]: every radar's clock drift, its plots against the
//!   other radars' target by target ([`targets`]), and the share of its pairs the
//!   outlier gate removed; a radar that fails is no one's reference.
//! - [`protection`]: what a fault in one source an accepted estimate rests on could
//!   still do, as a bound on its corrected plots' error (solution separation).
//!
//! Each test that fails is followed by a new solve without what failed; the radars'
//! screening wraps the references' (a radar is judged on references already tested).

mod clocks;
mod protection;
mod radars;
mod references;
mod targets;

pub use clocks::{DRIFT_AGREE_Z, DRIFT_MIN_S_PER_H, DRIFT_SUSPECT_Z, DRIFT_Z, MIN_SPREAD_RADARS};
pub use protection::{
    PROTECTION_FAULT_FREE, PROTECTION_MISSED, PROTECTION_SPEED_M_S, ProtectionLevel,
    ProtectionState, SEPARATION_FALSE_ALARM, SEPARATION_FLOOR, edge_error_m,
};
pub use radars::{DISPUTED_SHARE, MAX_GATED_SHARE, MIN_DISPUTED, RadarExclusion, RadarIntegrity};
pub use references::{
    ExcludedReference, Exclusion, LATENCY_MIN_S, LATENCY_Z, OFFSET_LIMIT, ReferenceIntegrity,
    SCREEN_ROUNDS, TIME_LIMIT, WORST_SHARE,
};
pub use targets::TARGET_LIMIT;

use super::NetworkSolution;
use crate::alignment::Observations;
use crate::network::Network;

/// Registers with every source tested: the references first, then the radars, each
/// failure followed by a new solve.
pub(super) fn screened(
    network: &Network,
    base: &Observations,
    solve: impl Fn(&Observations) -> NetworkSolution,
) -> NetworkSolution {
    radars::screened(network, base, |obs| {
        references::screened(network, obs, &solve)
    })
}
