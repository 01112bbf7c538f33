//! A radar's primary (PSR) channel, registered apart from its secondary.
//!
//! The network is first adjusted without the channels (they follow every radar in the
//! configuration, so each radar keeps its index). Each channel is then registered
//! against its own radar's secondary plots of the same aircraft: one antenna, so the
//! site and the clock are the radar's (held at its estimate), and the channel's range
//! offset, azimuth offset and gain are its own. Between two channels of one pedestal a
//! site error moves both plots alike and cancels, so only the radar's range and azimuth
//! terms are carried into the channel's covariance (their uncertainty, with the
//! channel's own noise); its sigmas are thus absolute, as the radar's are.

use super::NetworkSolution;
use super::estimate::{RadarEstimate, Status};
use super::integrity::{MAX_GATED_SHARE, RadarExclusion, RadarIntegrity};
use super::lsrm::{Downstream, Source};
use super::sequential::{Registered, register_against};
use crate::alignment::Observations;
use crate::domain::params::{BiasCovariance, Datum, Param};
use crate::network::Network;

/// The solution of `network` by `solve` on its radars alone, then each primary channel
/// against its radar.
pub(super) fn with_channels(
    network: &Network,
    obs: &Observations,
    solve: impl FnOnce(&Network, &Observations) -> NetworkSolution,
) -> NetworkSolution {
    let n = network.radars_only();
    if n == network.radars.len() {
        return solve(network, obs);
    }
    let mut solution = solve(&network.without_channels(), &obs.first(n));
    for c in n..network.radars.len() {
        let e = channel(network, obs, c, &solution.estimates);
        if e.status == Status::InsufficientData {
            solution.warnings.push(insufficient(network, c, &e));
        }
        solution.estimates.push(e);
    }
    solution
}

/// What a channel without a set of its own means for its plots.
fn insufficient(network: &Network, c: usize, e: &RadarEstimate) -> String {
    let radar = e.reference.as_deref().unwrap_or("its radar");
    format!(
        "{}: {} PSR-only pairs with {radar}'s plots (at least {} needed, or {radar} has no accepted estimate): no PSR set of its own in this run; without one in force its PSR plots are corrected with {radar}'s",
        network.radars[c].id, e.pairs, network.registration.min_pairs
    )
}

/// Channel `c` registered against its radar's estimate; `insufficient_data` (its plots
/// then corrected with the radar's set) where the radar has no estimate to hold.
fn channel(
    network: &Network,
    obs: &Observations,
    c: usize,
    radars: &[RadarEstimate],
) -> RadarEstimate {
    let p = network.radars[c]
        .psr_of
        .expect("a primary channel")
        .radar
        .index();
    let radar = &radars[p];
    let id = network.radars[p].id.clone();
    let insufficient =
        || RadarEstimate::new(network, c, Some(id.clone()), Status::InsufficientData);
    if !matches!(radar.status, Status::Accepted | Status::Held) || obs.radars[c].is_empty() {
        return insufficient();
    }
    let mut fixed = vec![Registered::unregistered(); network.radars.len()];
    fixed[p] = Registered {
        bias: radar.bias,
        covariance: without_pedestal(&radar.bias_covariance),
        sensitivity: None,
        datum: radar.datum.unwrap_or(Datum::Relative),
        anchor: None,
    };
    // The channel starts at the radar's bias: its site and clock are held there.
    fixed[c].bias = radar.bias;
    let mut e = register_against(
        network,
        obs,
        c,
        &[Source::Radar(p)],
        &fixed,
        Downstream::None,
    )
    .est;
    if e.status == Status::InsufficientData {
        // Too few pairs: no values, only the count.
        let (pairs, rejected) = (e.pairs, e.rejected_pairs);
        e = insufficient();
        (e.pairs, e.rejected_pairs) = (pairs, rejected);
        return e;
    }
    e.relative_to.clone_from(&radar.relative_to);
    e.anchor.clone_from(&radar.anchor);
    e.anchors = radar.anchors;
    e.anchor_neighbours.clone_from(&radar.anchor_neighbours);
    e.chain_links = radar.chain_links.map(|l| l + 1);
    if e.status == Status::Accepted {
        e.integrity = Some(gated(&mut e));
    }
    e
}

/// The channel's one test of its own: the share of its pairs the gate removed.
fn gated(e: &mut RadarEstimate) -> RadarIntegrity {
    let total = e.pairs + e.rejected_pairs;
    let share = (total > 0).then(|| e.rejected_pairs as f64 / total as f64);
    let excluded = share
        .filter(|&s| s > MAX_GATED_SHARE)
        .map(|_| RadarExclusion::Gated);
    if excluded.is_some() {
        e.status = Status::Inconsistent;
    }
    RadarIntegrity {
        gated_share: share,
        excluded,
        ..RadarIntegrity::default()
    }
}

/// A radar's covariance with its site and clock terms taken out: what its primary
/// channel, on the same pedestal and clock, inherits.
fn without_pedestal(c: &BiasCovariance) -> BiasCovariance {
    let mut out = *c;
    for p in [Param::SiteEast, Param::SiteNorth, Param::TimeOffset] {
        out.row_mut(p.slot()).fill(0.0);
        out.column_mut(p.slot()).fill(0.0);
    }
    out
}
