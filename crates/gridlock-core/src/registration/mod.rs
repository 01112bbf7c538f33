//! Registration: estimating every radar's systematic errors over the network.
//!
//! - [`lsrm`]: the weighted least squares adjustment of one problem.
//! - `sparse`: its normal equations kept by link, and their sparse factorisation.
//! - this module: a run's entry points ([`register`], [`register_network`]), the
//!   association and noise rounds around the network modes, and the priors.
//! - `estimate`: the estimate a run publishes and the network's solution; `outcome`:
//!   a solve's outcome turned into an estimate's status and figures.
//! - `graph`: which radars share targets. `sequential`: every radar with enough
//!   GPS/ADS-B reference pairs is calibrated on them (`anchors = "master"`: the master
//!   alone, the seed's method), then again on them together with its best-covered
//!   anchored neighbours, then each other radar against the registered neighbour that
//!   gives it the smallest expected variance, so a radar without references is reached
//!   through a chain; covariances are carried down the chain so the reported sigmas are
//!   absolute. `joint`: one block-sparse adjustment of every connected radar, every
//!   anchored radar's reference pairs in it.
//! - `channels`: each radar's primary (PSR) channel, where configured, registered
//!   against its own radar after the network.
//! - `residuals`: the whitened residual summary a run publishes; [`noise`]: the noise
//!   estimate's sums; [`changes`]: bias-change events; [`integrity`]: the tests of every
//!   source and the protection levels.
//!
//! The datum: an estimate whose chain is anchored on reference data (this run's, or the
//! master's last accepted calibration, held when the references drop out) is absolute;
//! without any, the master is `uncalibrated` and every other estimate is relative to it.

pub mod changes;
mod channels;
mod estimate;
mod graph;
pub mod integrity;
mod joint;
pub mod lsrm;
pub mod noise;
mod outcome;
mod residuals;
mod rows;
mod sequential;
mod sparse;

use std::borrow::Cow;

use crate::alignment::Observations;
use crate::alignment::associate::{AssociationReport, Prior, associate};
use crate::domain::NoiseFigures;
use crate::domain::params::{BiasVector, Datum, Param, ParamValues};
use crate::network::NoiseWeighting;
use crate::network::{Mode, Network};
pub use estimate::{
    AssociationFigures, HeldCalibration, HeldPartner, NetworkSolution, REFERENCE, RadarEstimate,
    Status,
};
use graph::{Graph, graph};
use joint::joint;
use lsrm::{Link, Problem, Source};
use noise::VarianceSums;
pub use residuals::{
    RESIDUAL_HISTOGRAM_BINS, RESIDUAL_HISTOGRAM_HALF, ResidualSummary, attach_residuals,
};
use sequential::sequential;

/// Most association rounds of a run (each with the corrections of the one before).
const ASSOCIATION_ROUNDS: usize = 4;
/// Association's floor on a corrected position's uncertainty: what the bias model
/// leaves even when its sigmas are small.
const MIN_PRIOR_SIGMA_M: f64 = 10.0;
/// The range at which an azimuth sigma is turned into a position sigma for association.
const PRIOR_RANGE_M: f64 = 150_000.0;

/// Most solves of a run weighted by estimated noise: the estimate moves by well under
/// its own uncertainty after the second.
const NOISE_ROUNDS: usize = 4;
/// Partners per radar whose residuals estimate its noise.
const NOISE_PARTNERS: usize = 3;
/// Estimated-noise rounds stop once no weight changes by more than this fraction.
const NOISE_SETTLED: f64 = 0.01;

/// Runs registration over the network in the given mode (its radars, then their
/// primary channels).
///
/// `held`: the master's last accepted calibration against reference data, used when this
/// run has too few reference pairs for it.
pub fn register(
    network: &Network,
    obs: &Observations,
    mode: Mode,
    held: Option<&HeldCalibration>,
) -> NetworkSolution {
    channels::with_channels(network, obs, |network, obs| {
        register_radars(network, obs, mode, held)
    })
}

/// [`register`] of a network without primary channels.
fn register_radars(
    network: &Network,
    obs: &Observations,
    mode: Mode,
    held: Option<&HeldCalibration>,
) -> NetworkSolution {
    let estimated = |r: &crate::network::RadarConfig| r.noise == NoiseWeighting::Estimated;
    let mut weights = Cow::Borrowed(network);
    // Pair counts do not depend on the weights: one graph for every round.
    let g = graph(network, obs);
    let mut rounds = 0;
    let mut estimates = loop {
        rounds += 1;
        let mut estimates = match mode {
            Mode::Sequential => sequential(&weights, obs, &g, held),
            Mode::Joint => joint(&weights, obs, &g, held),
        };
        let noise = network_variance(&weights, obs, &g, &estimates)
            .estimate(&weights, network.registration.min_pairs);
        for (e, n) in estimates.iter_mut().zip(&noise) {
            e.noise = n.map(|n| n.noise);
            e.noise_sigma = n.map(|n| n.sigma);
        }
        if rounds == NOISE_ROUNDS || !network.radars.iter().any(estimated) {
            break estimates;
        }
        // Re-weight the radars that ask for it by their estimated noise.
        let (next, moved) = reweighted(network, &weights, noise.iter().map(|n| n.map(|n| n.noise)));
        if !moved {
            break estimates;
        }
        weights = Cow::Owned(next);
    };
    let master = &network.radars[network.master].id;
    for e in &mut estimates {
        if e.datum == Some(Datum::Relative) {
            e.relative_to = Some(master.clone());
        }
    }
    let mut warnings: Vec<String> = network
        .flat_frame_error()
        .map(|e| e.to_string())
        .into_iter()
        .collect();
    warnings.extend(long_chains(&estimates));
    NetworkSolution {
        mode,
        estimates,
        warnings,
        integrity: integrity::ReferenceIntegrity::default(),
    }
}

/// `weights` with each radar that asks for it (`noise = "estimated"` in `network`)
/// weighted by its estimated noise, and whether a weight moved by more than
/// [`NOISE_SETTLED`].
fn reweighted(
    network: &Network,
    weights: &Network,
    noise: impl Iterator<Item = Option<NoiseFigures>>,
) -> (Network, bool) {
    let mut next = weights.clone();
    let mut moved = false;
    for ((r, rc), n) in next.radars.iter_mut().enumerate().zip(noise) {
        let Some(n) = n.filter(|_| network.radars[r].noise == NoiseWeighting::Estimated) else {
            continue;
        };
        let azimuth_rad = n.azimuth_sigma_deg.to_radians();
        moved |= (n.range_sigma_m / rc.range_sigma_m - 1.0).abs() > NOISE_SETTLED
            || (azimuth_rad / rc.azimuth_sigma_rad - 1.0).abs() > NOISE_SETTLED;
        rc.range_sigma_m = n.range_sigma_m;
        rc.azimuth_sigma_rad = azimuth_rad;
    }
    (next, moved)
}

/// The weights a solution's last solve used: `network` with the radars that ask for it
/// weighted by the noise their estimates measured (within [`NOISE_SETTLED`] of them).
/// The integrity tests weigh residuals with these, not with a configured noise that may
/// be far off.
pub(crate) fn weights_of<'c>(
    network: &'c Network,
    estimates: &[RadarEstimate],
) -> Cow<'c, Network> {
    if !network
        .radars
        .iter()
        .any(|r| r.noise == NoiseWeighting::Estimated)
    {
        return Cow::Borrowed(network);
    }
    Cow::Owned(reweighted(network, network, estimates.iter().map(|e| e.noise)).0)
}

/// Links from an anchor beyond which a sequential estimate is flagged.
pub const LONG_CHAIN_LINKS: usize = 5;

/// Sequential chains this long accumulate every link's error (each estimate's sigma
/// includes its upstream's, so it stays honest, but grows): said in the output, with
/// what does better.
fn long_chains(estimates: &[RadarEstimate]) -> Option<String> {
    let deep: Vec<(&str, usize)> = estimates
        .iter()
        .filter_map(|e| Some((e.radar.as_str(), e.chain_links?)))
        .filter(|&(_, links)| links >= LONG_CHAIN_LINKS)
        .collect();
    let longest = deep.iter().max_by_key(|d| (d.1, std::cmp::Reverse(d.0)))?;
    Some(format!(
        "{} radars are {LONG_CHAIN_LINKS} or more links from a GPS/ADS-B anchor (longest: {}, {} links): \
         errors add up along sequential chains; ADS-B near them with [registration] anchors = \"every\", \
         or mode = \"joint\", gives smaller errors there",
        deep.len(),
        longest.0,
        longest.1
    ))
}

/// What association may assume of a radar with this estimate in force: its bias, and
/// the position uncertainty its sigmas leave.
pub fn prior_of(bias: BiasVector, sigma: &ParamValues) -> Prior {
    let v = |p: Param| sigma.get(p).unwrap_or(0.0).powi(2);
    let azimuth_m = sigma
        .get(Param::AzimuthOffset)
        .map_or(0.0, |deg| deg.to_radians() * PRIOR_RANGE_M);
    let sigma_m =
        (v(Param::RangeOffset) + v(Param::SiteEast) + v(Param::SiteNorth) + azimuth_m.powi(2))
            .sqrt();
    Prior {
        bias,
        sigma_m: sigma_m.max(MIN_PRIOR_SIGMA_M),
    }
}

/// Association's start without corrections in force: raw plots, with the configured
/// uncertainty for raw biases (none for the master, the datum).
pub fn initial_priors(network: &Network) -> Vec<Prior> {
    (0..network.radars.len())
        .map(|r| Prior {
            bias: BiasVector::zeros(),
            sigma_m: if r == network.master {
                0.0
            } else {
                network.registration.association_sigma_m
            },
        })
        .collect()
}

/// Registration of the network: every reference aircraft tested against the radars at
/// the run's estimates, and the run solved again without what fails
/// ([`integrity`]); each solve associates the plots without an address (see
/// [`associated`]).
pub fn register_network(
    network: &Network,
    base: &Observations,
    mode: Mode,
    held: Option<&HeldCalibration>,
    priors: &[Prior],
) -> NetworkSolution {
    channels::with_channels(network, base, |network, base| {
        integrity::screened(network, base, |obs| {
            associated(
                network,
                obs,
                mode,
                held,
                &priors[..network.radars.len().min(priors.len())],
            )
        })
    })
}

/// Registration of observations that may hold plots without an address: they are
/// associated with the corrections `priors` (one per radar), registered, and associated
/// again with the new corrections, until the association no longer changes.
fn associated(
    network: &Network,
    base: &Observations,
    mode: Mode,
    held: Option<&HeldCalibration>,
    priors: &[Prior],
) -> NetworkSolution {
    if !base.has_anonymous() {
        return register(network, base, mode, held);
    }
    let mut priors = priors.to_vec();
    let mut last: Option<(NetworkSolution, AssociationReport)> = None;
    for _ in 0..ASSOCIATION_ROUNDS {
        let (obs, report) = associate(base, network, &priors);
        if let Some((solution, previous)) = &last
            && previous.assignment == report.assignment
        {
            return with_association(solution.clone(), previous, mode, network);
        }
        let solution = register(network, &obs, mode, held);
        for (r, e) in solution.estimates.iter().enumerate() {
            if e.status == Status::Accepted {
                priors[r] = prior_of(e.bias, &e.sigma);
            }
        }
        last = Some((solution, report));
    }
    let (solution, report) = last.expect("at least one round");
    with_association(solution, &report, mode, network)
}

/// Adds what association rejected and its estimated error rate to each estimate.
fn with_association(
    mut solution: NetworkSolution,
    report: &AssociationReport,
    mode: Mode,
    network: &Network,
) -> NetworkSolution {
    for (r, e) in solution.estimates.iter_mut().enumerate() {
        let pair = match (
            mode,
            e.reference
                .as_deref()
                .and_then(|id| network.radar_index(id)),
        ) {
            (Mode::Sequential, Some(other)) => report.between(r, other),
            (Mode::Sequential, None) => continue,
            (Mode::Joint, _) => report.of(r),
        };
        if let Some(a) = &mut e.association {
            a.ambiguous_rejected = pair.ambiguous;
            a.misassociation_rate = pair.misassociation_rate();
        }
    }
    solution
}

/// The noise estimate's input: the residuals between each registered radar and its
/// best-covered registered partners (each pair once, not only the links a chain used),
/// and the master's against the reference data, at the run's estimates.
fn network_variance(
    network: &Network,
    obs: &Observations,
    g: &Graph,
    estimates: &[RadarEstimate],
) -> VarianceSums {
    let n = network.radars.len();
    // Radars whose bias this run trusts; an uncalibrated master is the datum itself.
    let known: Vec<bool> = estimates
        .iter()
        .enumerate()
        .map(|(r, e)| matches!(e.status, Status::Accepted | Status::Held) || r == network.master)
        .collect();
    let min = network.registration.min_pairs;
    let mut links: Vec<Link> = (0..n)
        .filter(|&s| known[s] && g.anchored(s, min))
        .map(|s| Link {
            subject: s,
            reference: Source::Reference,
        })
        .collect();
    // Each radar with its best-covered partners: enough pairs to separate its two
    // components from theirs, without a pass over every overlap of a large network.
    let count = |a: usize, b: usize| g.counts[a][b].max(g.counts[b][a]);
    let mut chosen = std::collections::BTreeSet::new();
    for s in (0..n).filter(|&s| known[s]) {
        let mut partners: Vec<usize> = (0..n)
            .filter(|&r| r != s && known[r] && count(s, r) >= min)
            .collect();
        partners.sort_by_key(|&r| (std::cmp::Reverse(count(s, r)), r));
        for &r in partners.iter().take(NOISE_PARTNERS) {
            chosen.insert((s.max(r), s.min(r)));
        }
    }
    links.extend(chosen.into_iter().map(|(s, r)| Link {
        subject: s,
        reference: Source::Radar(r),
    }));
    let params: Vec<BiasVector> = estimates.iter().map(|e| e.bias).collect();
    Problem::new(network, obs, links, &[], network.registration.weighting).variance_at(&params)
}
