//! Registration: estimating every radar's systematic errors over the network.
//!
//! - [`lsrm`]: the weighted least squares adjustment of one problem.
//! - `sparse`: its normal equations kept by link, and their sparse factorisation.
//! - this module: the registration graph and the two network modes. Sequential: every
//!   radar with enough GPS/ADS-B reference pairs is calibrated on them (`anchors =
//!   "master"`: the master alone, the seed's method), then again on them together with
//!   its best-covered anchored neighbours, then each other radar against the
//!   registered neighbour that gives it the smallest expected variance, so a radar
//!   without references is reached through a chain; covariances are carried down the
//!   chain so the reported sigmas are absolute. Joint: one block-sparse adjustment of
//!   every connected radar, every anchored radar's reference pairs in it.
//!
//! The datum: an estimate whose chain is anchored on reference data (this run's, or the
//! master's last accepted calibration, held when the references drop out) is absolute;
//! without any, the master is `uncalibrated` and every other estimate is relative to it.

pub mod changes;
pub mod integrity;
pub mod lsrm;
pub mod noise;
mod rows;
mod sparse;

use std::borrow::Cow;

use serde::Serialize;

use crate::alignment::Observations;
use crate::alignment::associate::{AssociationReport, Prior, associate};
use crate::config::NoiseWeighting;
use crate::config::{Anchors, Config, Mode};
use crate::domain::NoiseFigures;
use crate::domain::params::{BiasCovariance, BiasVector, Datum, Param, ParamValues, correlation};
use lsrm::{Downstream, Link, Outcome, PlotSensitivity, Problem, Source, Upstream};
use noise::VarianceSums;
use rayon::prelude::*;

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

/// What became of one radar's estimate.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, serde::Deserialize, utoipa::ToSchema)]
#[serde(rename_all = "snake_case")]
pub enum Status {
    /// Trustworthy: well conditioned, consistent with the noise model, converged.
    Accepted,
    /// The data cannot separate the parameters (e.g. one short straight route).
    IllConditioned,
    /// Too few pairs, or no registered neighbour.
    InsufficientData,
    /// Residuals far larger than the noise model allows (χ²/dof over the limit, or no
    /// convergence): the model does not fit, the covariance cannot be trusted.
    Inconsistent,
    /// The master had too few reference pairs in this run: its last accepted calibration
    /// (`held_from_run`) is held and the network registered against it.
    Held,
    /// The master has never been calibrated on reference data: its bias is unknown (no
    /// values), and every other estimate is relative to it.
    Uncalibrated,
}

impl std::str::FromStr for Status {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        [
            Status::Accepted,
            Status::IllConditioned,
            Status::InsufficientData,
            Status::Inconsistent,
            Status::Held,
            Status::Uncalibrated,
        ]
        .into_iter()
        .find(|st| st.as_str() == s)
        .ok_or_else(|| format!("unknown status {s:?}"))
    }
}

impl Status {
    pub fn as_str(self) -> &'static str {
        match self {
            Status::Accepted => "accepted",
            Status::IllConditioned => "ill_conditioned",
            Status::InsufficientData => "insufficient_data",
            Status::Inconsistent => "inconsistent",
            Status::Held => "held",
            Status::Uncalibrated => "uncalibrated",
        }
    }
}

/// The name used for GPS/ADS-B reference data as a registration reference.
pub const REFERENCE: &str = "reference";

/// One radar's result, as served in JSON.
#[derive(Debug, Clone, Serialize)]
pub struct RadarEstimate {
    pub radar: String,
    /// The radar (or `"reference"`) it was registered against; `null` for a fixed master.
    pub reference: Option<String>,
    pub status: Status,
    /// `null` for a parameter without data (not estimated, or no solve).
    pub params: ParamValues,
    /// Standard deviations in the estimate's datum.
    pub sigma: ParamValues,
    /// What the values and sigmas are relative to; `null` without values.
    pub datum: Option<Datum>,
    /// For a relative datum: the uncalibrated master it is relative to.
    pub relative_to: Option<String>,
    /// For a held master: the run whose calibration is held.
    pub held_from_run: Option<i64>,
    /// Names of the estimated parameters: the order of `correlation` and `covariance`
    /// (empty when nothing was estimated).
    pub parameters: Vec<&'static str>,
    pub correlation: Vec<Vec<f64>>,
    /// Absolute covariance of the estimated parameters, edge units (degrees).
    pub covariance: Vec<Vec<f64>>,
    pub pairs: usize,
    pub rejected_pairs: usize,
    pub residual_rms_m: Option<f64>,
    pub chi2_per_dof: Option<f64>,
    pub condition: Option<f64>,
    /// The radar's range and azimuth noise estimated from this run's residuals; `null`
    /// without enough pairs.
    pub noise: Option<NoiseFigures>,
    /// The standard errors of `noise`.
    pub noise_sigma: Option<NoiseFigures>,
    /// How the pairs were found; `null` without pairs.
    pub association: Option<AssociationFigures>,
    /// What the absolute datum rests on: the radar whose GPS/ADS-B calibration the
    /// estimate is tied to (itself when calibrated on its own reference pairs, the master
    /// when its calibration is held); in joint mode only a radar with reference pairs
    /// names itself, the others rest on `anchors` together. `null` without values and in
    /// the relative datum.
    pub anchor: Option<String>,
    /// How many radars calibrated on GPS/ADS-B the estimate rests on: in sequential mode
    /// its chain's start, with the anchored neighbours that start was calibrated with
    /// together with its own references (`anchor` is that start); in joint mode every
    /// one of its connected part; 0 in the relative datum.
    pub anchors: usize,
    /// Sequential mode: the anchored neighbours `anchor` was calibrated with, together
    /// with its own references (their links' pairs are in the anchor's own `pairs`,
    /// `residual_rms_m` and `chi2_per_dof`); chained estimates name their anchor's.
    /// Empty otherwise.
    pub anchor_neighbours: Vec<String>,
    /// Sequential mode: links between the radar and its anchor (0 for the anchor itself);
    /// `null` in joint mode and without an anchor.
    pub chain_links: Option<usize>,
    /// The radar's own tests (clock drift, gated share) and what they excluded; `null`
    /// for an estimate that was not accepted before them.
    pub integrity: Option<integrity::RadarIntegrity>,
    #[serde(skip)]
    pub bias: BiasVector,
    #[serde(skip)]
    pub bias_covariance: BiasCovariance,
}

/// How an estimate's pairs were found: by address, or by association (per link in
/// sequential mode; over all of the radar's links in joint mode).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, serde::Deserialize, utoipa::ToSchema)]
pub struct AssociationFigures {
    pub identity_pairs: usize,
    pub gated_pairs: usize,
    /// Tracklets left unpaired because more than one candidate fitted.
    pub ambiguous_rejected: usize,
    /// Estimated share of associated tracklets that are another aircraft; `null` where
    /// nothing was associated.
    pub misassociation_rate: Option<f64>,
}

/// The estimates of one registration run, one per configured radar, in config order.
#[derive(Debug, Clone, Serialize)]
pub struct NetworkSolution {
    pub mode: Mode,
    pub estimates: Vec<RadarEstimate>,
    /// What the configuration itself makes doubtful (the flat frame over long baselines).
    pub warnings: Vec<String>,
    /// What testing the GPS/ADS-B references against the radars found and excluded.
    pub integrity: integrity::ReferenceIntegrity,
}

impl NetworkSolution {
    /// What its tests found, one sentence each: the references' findings, then each
    /// radar taken out.
    pub fn integrity_notes(&self) -> Vec<String> {
        let mut notes = self.integrity.notes();
        notes.extend(
            self.estimates
                .iter()
                .filter_map(|e| e.integrity.as_ref().and_then(|t| t.note(&e.radar))),
        );
        notes
    }
}

/// The master's last accepted calibration against reference data, held in force while
/// its references are missing.
#[derive(Debug, Clone)]
pub struct HeldCalibration {
    pub run_id: i64,
    pub parameters: Vec<Param>,
    pub bias: BiasVector,
    /// Absolute, internal units.
    pub covariance: BiasCovariance,
}

impl RadarEstimate {
    /// An estimate without values (nothing solved).
    fn new(config: &Config, radar: usize, reference: Option<String>, status: Status) -> Self {
        RadarEstimate {
            radar: config.radars[radar].id.clone(),
            reference,
            status,
            params: ParamValues::default(),
            sigma: ParamValues::default(),
            datum: None,
            relative_to: None,
            held_from_run: None,
            parameters: Vec::new(),
            correlation: Vec::new(),
            covariance: Vec::new(),
            pairs: 0,
            rejected_pairs: 0,
            residual_rms_m: None,
            chi2_per_dof: None,
            condition: None,
            noise: None,
            noise_sigma: None,
            association: None,
            anchor: None,
            anchors: 0,
            anchor_neighbours: Vec::new(),
            chain_links: None,
            integrity: None,
            bias: BiasVector::zeros(),
            bias_covariance: BiasCovariance::zeros(),
        }
    }

    /// The master's held calibration, as this run's estimate of it.
    fn held(config: &Config, radar: usize, held: &HeldCalibration) -> Self {
        let mut est = RadarEstimate::new(config, radar, Some(REFERENCE.to_string()), Status::Held);
        est.set_estimate(
            &held.parameters,
            held.bias,
            held.covariance,
            Datum::Absolute,
        );
        est.held_from_run = Some(held.run_id);
        est.anchored_on(config, &ChainAnchor::at(radar, Vec::new()));
        est
    }

    /// Records what the estimate's datum rests on (see [`RadarEstimate::anchor`]).
    fn anchored_on(&mut self, config: &Config, anchor: &ChainAnchor) {
        self.anchor = Some(config.radars[anchor.radar].id.clone());
        self.anchors = 1 + anchor.neighbours.len();
        self.anchor_neighbours = anchor
            .neighbours
            .iter()
            .map(|&r| config.radars[r].id.clone())
            .collect();
        self.chain_links = Some(anchor.links);
    }

    /// Fills the values of the estimated parameters from a bias and its covariance in
    /// the given datum.
    fn set_estimate(
        &mut self,
        estimated: &[Param],
        bias: BiasVector,
        cov: BiasCovariance,
        datum: Datum,
    ) {
        let sigma = BiasVector::from_fn(|i, _| cov[(i, i)].max(0.0).sqrt());
        let present = |p: Param| estimated.contains(&p);
        self.bias = bias;
        self.bias_covariance = cov;
        self.params = ParamValues::from_internal(&bias, present);
        self.sigma = ParamValues::from_internal(&sigma, present);
        self.datum = Some(datum);
        self.parameters = estimated.iter().map(|p| p.name()).collect();
        let est = estimated;
        self.covariance = est
            .iter()
            .map(|a| {
                est.iter()
                    .map(|b| finite_or_zero(cov[(a.slot(), b.slot())] * a.to_edge() * b.to_edge()))
                    .collect()
            })
            .collect();
        self.correlation = correlation(&self.covariance);
    }
}

fn finite_or_zero(v: f64) -> f64 {
    if v.is_finite() { v } else { 0.0 }
}

/// Runs registration over the network in the given mode.
///
/// `held`: the master's last accepted calibration against reference data, used when this
/// run has too few reference pairs for it.
pub fn register(
    config: &Config,
    obs: &Observations,
    mode: Mode,
    held: Option<&HeldCalibration>,
) -> NetworkSolution {
    let estimated = |r: &crate::config::RadarConfig| r.noise == NoiseWeighting::Estimated;
    let mut weights = Cow::Borrowed(config);
    // Pair counts do not depend on the weights: one graph for every round.
    let g = graph(config, obs);
    let mut rounds = 0;
    let mut estimates = loop {
        rounds += 1;
        let mut estimates = match mode {
            Mode::Sequential => sequential(&weights, obs, &g, held),
            Mode::Joint => joint(&weights, obs, &g, held),
        };
        let noise = network_variance(&weights, obs, &g, &estimates)
            .estimate(&weights, config.registration.min_pairs);
        for (e, n) in estimates.iter_mut().zip(&noise) {
            e.noise = n.map(|n| n.noise);
            e.noise_sigma = n.map(|n| n.sigma);
        }
        if rounds == NOISE_ROUNDS || !config.radars.iter().any(estimated) {
            break estimates;
        }
        // Re-weight the radars that ask for it by their estimated noise.
        let (next, moved) = reweighted(config, &weights, noise.iter().map(|n| n.map(|n| n.noise)));
        if !moved {
            break estimates;
        }
        weights = Cow::Owned(next);
    };
    let master = &config.radars[config.master].id;
    for e in &mut estimates {
        if e.datum == Some(Datum::Relative) {
            e.relative_to = Some(master.clone());
        }
    }
    let mut warnings: Vec<String> = config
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

/// `weights` with each radar that asks for it (`noise = "estimated"` in `config`)
/// weighted by its estimated noise, and whether a weight moved by more than
/// [`NOISE_SETTLED`].
fn reweighted(
    config: &Config,
    weights: &Config,
    noise: impl Iterator<Item = Option<NoiseFigures>>,
) -> (Config, bool) {
    let mut next = weights.clone();
    let mut moved = false;
    for ((r, rc), n) in next.radars.iter_mut().enumerate().zip(noise) {
        let Some(n) = n.filter(|_| config.radars[r].noise == NoiseWeighting::Estimated) else {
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

/// The weights a solution's last solve used: `config` with the radars that ask for it
/// weighted by the noise their estimates measured (within [`NOISE_SETTLED`] of them).
/// The integrity tests weigh residuals with these, not with a configured noise that may
/// be far off.
pub(crate) fn weights_of<'c>(config: &'c Config, estimates: &[RadarEstimate]) -> Cow<'c, Config> {
    if !config
        .radars
        .iter()
        .any(|r| r.noise == NoiseWeighting::Estimated)
    {
        return Cow::Borrowed(config);
    }
    Cow::Owned(reweighted(config, config, estimates.iter().map(|e| e.noise)).0)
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
pub fn initial_priors(config: &Config) -> Vec<Prior> {
    (0..config.radars.len())
        .map(|r| Prior {
            bias: BiasVector::zeros(),
            sigma_m: if r == config.master {
                0.0
            } else {
                config.registration.association_sigma_m
            },
        })
        .collect()
}

/// Registration of the network: every reference aircraft tested against the radars at
/// the run's estimates, and the run solved again without what fails
/// ([`integrity`]); each solve associates the plots without an address (see
/// [`associated`]).
pub fn register_network(
    config: &Config,
    base: &Observations,
    mode: Mode,
    held: Option<&HeldCalibration>,
    priors: &[Prior],
) -> NetworkSolution {
    integrity::screened(config, base, |obs| {
        associated(config, obs, mode, held, priors)
    })
}

/// Registration of observations that may hold plots without an address: they are
/// associated with the corrections `priors` (one per radar), registered, and associated
/// again with the new corrections, until the association no longer changes.
fn associated(
    config: &Config,
    base: &Observations,
    mode: Mode,
    held: Option<&HeldCalibration>,
    priors: &[Prior],
) -> NetworkSolution {
    if !base.has_anonymous() {
        return register(config, base, mode, held);
    }
    let mut priors = priors.to_vec();
    let mut last: Option<(NetworkSolution, AssociationReport)> = None;
    for _ in 0..ASSOCIATION_ROUNDS {
        let (obs, report) = associate(base, config, &priors);
        if let Some((solution, previous)) = &last
            && previous.assignment == report.assignment
        {
            return with_association(solution.clone(), previous, mode, config);
        }
        let solution = register(config, &obs, mode, held);
        for (r, e) in solution.estimates.iter().enumerate() {
            if e.status == Status::Accepted {
                priors[r] = prior_of(e.bias, &e.sigma);
            }
        }
        last = Some((solution, report));
    }
    let (solution, report) = last.expect("at least one round");
    with_association(solution, &report, mode, config)
}

/// Adds what association rejected and its estimated error rate to each estimate.
fn with_association(
    mut solution: NetworkSolution,
    report: &AssociationReport,
    mode: Mode,
    config: &Config,
) -> NetworkSolution {
    for (r, e) in solution.estimates.iter_mut().enumerate() {
        let pair = match (
            mode,
            e.reference.as_deref().and_then(|id| config.radar_index(id)),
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

/// Pair counts: `counts[s][r]` pairs of subject `s` against radar `r`; `reference[s]`,
/// its pairs against the reference data (counted only for the radars the reference
/// data may calibrate, `registration.anchors`).
struct Graph {
    counts: Vec<Vec<usize>>,
    reference: Vec<usize>,
}

impl Graph {
    /// Whether radar `s` has enough reference pairs to be calibrated on them.
    fn anchored(&self, s: usize, min: usize) -> bool {
        self.reference[s] >= min
    }
}

fn graph(config: &Config, obs: &Observations) -> Graph {
    let n = config.radars.len();
    let mut links = Vec::new();
    for s in 0..n {
        if s == config.master || config.registration.anchors == Anchors::Every {
            links.push(Link {
                subject: s,
                reference: Source::Reference,
            });
        }
    }
    for s in 0..n {
        for r in 0..n {
            if r != s && shares_targets(obs, s, r) {
                links.push(Link {
                    subject: s,
                    reference: Source::Radar(r),
                });
            }
        }
    }
    let counted = Problem::new(
        config,
        obs,
        links.clone(),
        &[],
        config.registration.weighting,
    )
    .count_pairs();
    let mut g = Graph {
        counts: vec![vec![0; n]; n],
        reference: vec![0; n],
    };
    for (l, c) in links.iter().zip(counted) {
        match l.reference {
            Source::Radar(r) => g.counts[l.subject][r] = c,
            Source::Reference => g.reference[l.subject] = c,
        }
    }
    g
}

fn shares_targets(obs: &Observations, a: usize, b: usize) -> bool {
    obs.radars[a]
        .by_target
        .common(&obs.radars[b].by_target)
        .next()
        .is_some()
}

/// Status from the figures of one adjustment.
fn judge(config: &Config, outcome: &Outcome, condition: f64, pairs: usize) -> Status {
    let reg = &config.registration;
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

fn fill_figures(est: &mut RadarEstimate, outcome: &Outcome, link_ids: &[usize], condition: f64) {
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

/// A registered radar as a reference for the next: bias, absolute covariance, and the
/// sensitivity of its estimate to its own plots.
#[derive(Clone)]
struct Registered {
    bias: BiasVector,
    covariance: BiasCovariance,
    sensitivity: Option<PlotSensitivity>,
    datum: Datum,
    /// What its chain starts from; `None` in the relative datum.
    anchor: Option<ChainAnchor>,
}

impl Registered {
    /// A radar calibrated on GPS/ADS-B (with `neighbours`, anchored radars calibrated
    /// together with it): an absolute chain start.
    fn anchor(
        bias: BiasVector,
        covariance: BiasCovariance,
        sensitivity: Option<PlotSensitivity>,
        anchor: ChainAnchor,
    ) -> Registered {
        Registered {
            bias,
            covariance,
            sensitivity,
            datum: Datum::Absolute,
            anchor: Some(anchor),
        }
    }
}

/// The start of a registered radar's chain.
#[derive(Debug, Clone)]
struct ChainAnchor {
    /// The radar calibrated on GPS/ADS-B the chain starts from.
    radar: usize,
    /// Links between it and the registered radar.
    links: usize,
    /// The anchored neighbours the start was calibrated with, together with its own
    /// references.
    neighbours: Vec<usize>,
}

impl ChainAnchor {
    /// The start itself.
    fn at(radar: usize, neighbours: Vec<usize>) -> ChainAnchor {
        ChainAnchor {
            radar,
            links: 0,
            neighbours,
        }
    }
}

/// The noise estimate's input: the residuals between each registered radar and its
/// best-covered registered partners (each pair once, not only the links a chain used),
/// and the master's against the reference data, at the run's estimates.
fn network_variance(
    config: &Config,
    obs: &Observations,
    g: &Graph,
    estimates: &[RadarEstimate],
) -> VarianceSums {
    let n = config.radars.len();
    // Radars whose bias this run trusts; an uncalibrated master is the datum itself.
    let known: Vec<bool> = estimates
        .iter()
        .enumerate()
        .map(|(r, e)| matches!(e.status, Status::Accepted | Status::Held) || r == config.master)
        .collect();
    let min = config.registration.min_pairs;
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
    Problem::new(config, obs, links, &[], config.registration.weighting).variance_at(&params)
}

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
    fn of(whitened: &[[f64; 2]], beyond_gate: usize) -> Option<Self> {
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

/// Each radar's residuals against its own link at the solution's estimates, in config
/// order; `None` for a radar without a solved link (a fixed master, no pairs).
pub fn residuals(
    config: &Config,
    obs: &Observations,
    solution: &NetworkSolution,
) -> Vec<Option<ResidualSummary>> {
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
                Source::Radar(config.radar_index(against)?)
            };
            Some(Link {
                subject: s,
                reference,
            })
        })
        .collect();
    let params: Vec<BiasVector> = solution.estimates.iter().map(|e| e.bias).collect();
    let mut out = vec![None; solution.estimates.len()];
    for l in Problem::new(config, obs, links, &[], config.registration.weighting).residuals(&params)
    {
        out[l.link.subject] = ResidualSummary::of(&l.whitened, l.outliers);
    }
    out
}

/// One link's adjustment: the estimate with its absolute covariance and its plot
/// sensitivity.
struct LinkResult {
    est: RadarEstimate,
    sensitivity: Option<PlotSensitivity>,
}

/// One subject radar adjusted against fixed sources (one, or its references with its
/// registered neighbours), every other radar fixed; named after the first source. Its
/// plot sensitivity only where a radar may still be chained to it (`downstream`).
fn register_against(
    config: &Config,
    obs: &Observations,
    subject: usize,
    sources: &[Source],
    fixed: &[Registered],
    downstream: Downstream,
) -> LinkResult {
    let (reference_name, datum) = match sources[0] {
        Source::Radar(r) => (config.radars[r].id.clone(), fixed[r].datum),
        Source::Reference => (REFERENCE.to_string(), Datum::Absolute),
    };
    let links = sources
        .iter()
        .map(|&reference| Link { subject, reference })
        .collect();
    let problem = Problem::new(
        config,
        obs,
        links,
        &[subject],
        config.registration.weighting,
    );
    let initial: Vec<BiasVector> = fixed.iter().map(|f| f.bias).collect();
    let upstream: Vec<Upstream> = sources
        .iter()
        .filter_map(|&source| match source {
            Source::Radar(r) => Some(Upstream {
                radar: r,
                covariance: &fixed[r].covariance,
                sensitivity: fixed[r].sensitivity.as_ref(),
            }),
            Source::Reference => None,
        })
        .collect();
    let mut outcome = problem.solve(&initial, &upstream, downstream);
    let mut est = RadarEstimate::new(config, subject, Some(reference_name), Status::Accepted);
    let chain = outcome.chain.take();
    let cov = chain
        .as_ref()
        .map_or_else(|| outcome.covariance[subject], |c| c.covariance);
    let estimated: Vec<Param> = config.radars[subject].estimate.params().collect();
    est.set_estimate(&estimated, outcome.params[subject], cov, datum);
    let condition = outcome.condition[subject];
    let link_ids: Vec<usize> = (0..sources.len()).collect();
    fill_figures(&mut est, &outcome, &link_ids, condition);
    est.status = judge(config, &outcome, condition, est.pairs);
    // Every link must fit on its own: a neighbour whose pairs do not is not allowed to
    // hide behind the others' χ².
    let misfit = outcome.links.iter().any(|l| {
        let dof = (2 * l.pairs).saturating_sub(estimated.len()).max(1);
        l.chi2 / dof as f64 > config.registration.max_chi2_per_dof
    });
    if est.status == Status::Accepted && misfit {
        est.status = Status::Inconsistent;
    }
    LinkResult {
        est,
        sensitivity: chain.and_then(|c| c.sensitivity),
    }
}

fn sequential(
    config: &Config,
    obs: &Observations,
    g: &Graph,
    held: Option<&HeldCalibration>,
) -> Vec<RadarEstimate> {
    let n = config.radars.len();
    let min = config.registration.min_pairs;
    let mut fixed = vec![
        Registered {
            bias: BiasVector::zeros(),
            covariance: BiasCovariance::zeros(),
            sensitivity: None,
            datum: Datum::Relative,
            anchor: None,
        };
        n
    ];
    let mut registered = vec![false; n];
    let mut estimates: Vec<Option<RadarEstimate>> = vec![None; n];
    let master = config.master;

    let workers = std::thread::available_parallelism().map_or(1, |w| w.get());
    // Every radar with enough reference pairs is calibrated on GPS/ADS-B (the seed's
    // step 2, for the master only with `anchors = "master"`): each is independent of the
    // others, so they run side by side.
    let anchors: Vec<usize> = (0..n).filter(|&s| g.anchored(s, min)).collect();
    let results: Vec<LinkResult> = anchors
        .par_iter()
        // Kept: the together-solves below and any chain may start from an anchor.
        .map(|&s| {
            let sources = [Source::Reference];
            register_against(config, obs, s, &sources, &fixed, Downstream::MayChain)
        })
        .collect();
    for (
        &s,
        LinkResult {
            mut est,
            sensitivity,
        },
    ) in anchors.iter().zip(results)
    {
        if est.status == Status::Accepted {
            let anchor = ChainAnchor::at(s, Vec::new());
            est.anchored_on(config, &anchor);
            fixed[s] = Registered::anchor(est.bias, est.bias_covariance, sensitivity, anchor);
            registered[s] = true;
        }
        estimates[s] = Some(est);
    }
    together(config, obs, g, &registered, &mut fixed, &mut estimates);
    // A master without its own calibration: its last one held; without that, it is the
    // datum when no radar is anchored, else it is chained like any other radar.
    if !registered[master] {
        match held {
            Some(h) => {
                let anchor = ChainAnchor::at(master, Vec::new());
                fixed[master] = Registered::anchor(h.bias, h.covariance, None, anchor);
                estimates[master].get_or_insert_with(|| RadarEstimate::held(config, master, h));
                registered[master] = true;
            }
            None if !registered.iter().any(|&r| r) => {
                estimates[master].get_or_insert_with(|| {
                    RadarEstimate::new(config, master, None, Status::Uncalibrated)
                });
                registered[master] = true;
            }
            None => {}
        }
    }

    // Each remaining radar against a registered neighbour, the one whose result is
    // expected to be the most precise first: the neighbour's own position variance plus
    // what the link's pairs add (Dijkstra's order on the information), so a radar far
    // from every anchor is reached along the shortest chain, not the best-covered one
    // (`anchors = "master"` keeps the seed's order, most pairs first).
    let position_var = |c: &BiasCovariance| {
        c[(Param::RangeOffset.slot(), Param::RangeOffset.slot())]
            + c[(Param::SiteEast.slot(), Param::SiteEast.slot())]
            + c[(Param::SiteNorth.slot(), Param::SiteNorth.slot())]
            + c[(Param::AzimuthOffset.slot(), Param::AzimuthOffset.slot())] * PRIOR_RANGE_M.powi(2)
    };
    let plot_var = |r: usize| {
        let rc = &config.radars[r];
        rc.range_sigma_m.powi(2) + (rc.azimuth_sigma_rad * PRIOR_RANGE_M).powi(2)
    };
    let seed_order = config.registration.anchors == Anchors::Master;
    let expected_var = |fixed: &[Registered], s: usize, r: usize| {
        if seed_order {
            // The seed's rule, with its method: the most pairs first.
            return -(g.counts[s][r] as f64);
        }
        let k = config.radars[s].estimate.params().count().max(1) as f64;
        position_var(&fixed[r].covariance)
            + k * (plot_var(s) + plot_var(r)) / g.counts[s][r].max(1) as f64
    };
    let mut tried = vec![vec![false; n]; n];
    let mut ahead: std::collections::BTreeMap<(usize, usize), LinkResult> = Default::default();
    loop {
        let mut ranked: Vec<(f64, usize, usize)> = (0..n)
            .filter(|&s| !registered[s])
            .flat_map(|s| (0..n).filter(|&r| registered[r]).map(move |r| (s, r)))
            .filter(|&(s, r)| !tried[s][r] && g.counts[s][r] >= min)
            .map(|(s, r)| (expected_var(&fixed, s, r), s, r))
            .collect();
        ranked.sort_by(|a, b| a.0.total_cmp(&b.0).then((a.1, a.2).cmp(&(b.1, b.2))));
        let ranked: Vec<(usize, usize)> = ranked.into_iter().map(|(_, s, r)| (s, r)).collect();
        let Some(&(s, r)) = ranked.first() else { break };
        tried[s][r] = true;
        let LinkResult {
            mut est,
            sensitivity,
        } = match ahead.remove(&(s, r)) {
            Some(done) => done,
            None => {
                // The pick and, on the other cores, the next subjects' best links: a link
                // depends only on its registered reference, so a result computed ahead is
                // the one the serial order computes when it reaches that link (and is
                // dropped if the order picks another reference first).
                let mut batch = vec![(s, r)];
                for &(s2, r2) in &ranked[1..] {
                    if batch.len() == workers {
                        break;
                    }
                    if batch.iter().all(|&(b, _)| b != s2) && !ahead.contains_key(&(s2, r2)) {
                        batch.push((s2, r2));
                    }
                }
                let fixed = &fixed;
                let mut results = std::thread::scope(|scope| {
                    let handles: Vec<_> = batch
                        .iter()
                        .map(|&(bs, br)| {
                            // Radars only get registered: if none left can be chained
                            // to `bs` now, none can when its result is taken.
                            let downstream =
                                Downstream::when(chain_may_use(g, &registered, bs, min));
                            let sources = [Source::Radar(br)];
                            scope.spawn(move || {
                                register_against(config, obs, bs, &sources, fixed, downstream)
                            })
                        })
                        .collect();
                    handles
                        .into_iter()
                        .map(|h| h.join().expect("a registration thread panicked"))
                        .collect::<Vec<_>>()
                })
                .into_iter();
                let first = results.next().expect("the pick is in the batch");
                ahead.extend(batch[1..].iter().copied().zip(results));
                first
            }
        };
        if est.status == Status::Accepted {
            let anchor = fixed[r].anchor.as_ref().map(|a| ChainAnchor {
                links: a.links + 1,
                ..a.clone()
            });
            if let Some(a) = &anchor {
                est.anchored_on(config, a);
            }
            fixed[s] = Registered {
                bias: est.bias,
                covariance: est.bias_covariance,
                sensitivity,
                datum: fixed[r].datum,
                anchor,
            };
            registered[s] = true;
            estimates[s] = Some(est);
            // Sensitivities no chain can use any more are let go.
            for q in (0..n).filter(|&q| q == s || (registered[q] && g.counts[s][q] >= min)) {
                if !chain_may_use(g, &registered, q, min) {
                    fixed[q].sensitivity = None;
                }
            }
        } else if estimates[s].is_none() {
            estimates[s] = Some(est);
        }
    }

    estimates
        .into_iter()
        .enumerate()
        .map(|(s, e)| {
            e.unwrap_or_else(|| {
                let neighbour = (0..n)
                    .filter(|&r| r != s && g.counts[s][r] > 0)
                    .max_by_key(|&r| g.counts[s][r])
                    .map(|r| config.radars[r].id.clone());
                let mut est = RadarEstimate::new(config, s, neighbour, Status::InsufficientData);
                est.pairs = (0..n).map(|r| g.counts[s][r]).max().unwrap_or(0);
                est
            })
        })
        .collect()
}

/// Every anchor again on its reference pairs and its best-covered anchored neighbours
/// together (the neighbours at their reference-only estimates, so their errors are
/// independent of each other and the result does not depend on the order): a radar with
/// few reference pairs gains its neighbours' information, and the chains that start
/// from it inherit the gain. A together-solve that is not accepted, or one of whose
/// links does not fit on its own, leaves the reference-only estimate in place (its
/// `anchors` stays 1).
fn together(
    config: &Config,
    obs: &Observations,
    g: &Graph,
    registered: &[bool],
    fixed: &mut [Registered],
    estimates: &mut [Option<RadarEstimate>],
) {
    let min = config.registration.min_pairs;
    let anchored: Vec<usize> = (0..fixed.len())
        .filter(|&s| fixed[s].anchor.as_ref().is_some_and(|a| a.radar == s))
        .collect();
    let plan: Vec<(usize, Vec<Source>)> = anchored
        .iter()
        .filter_map(|&s| {
            let mut neighbours: Vec<usize> = anchored
                .iter()
                .copied()
                .filter(|&r| r != s && g.counts[s][r] >= min)
                .collect();
            neighbours.sort_by_key(|&r| (std::cmp::Reverse(g.counts[s][r]), r));
            neighbours.truncate(config.registration.anchor_neighbours);
            (!neighbours.is_empty()).then(|| {
                let sources = std::iter::once(Source::Reference)
                    .chain(neighbours.into_iter().map(Source::Radar))
                    .collect();
                (s, sources)
            })
        })
        .collect();
    // Reference-only sensitivities are let go as soon as no remaining together-solve
    // and no chain can use them: the plan runs in radar order and a radar's neighbours
    // are near it, so only a band of the network's is held at a time.
    let may_chain: Vec<bool> = (0..fixed.len())
        .map(|r| chain_may_use(g, registered, r, min))
        .collect();
    let mut last_use: Vec<Option<usize>> = vec![None; fixed.len()];
    let mut plan_of: Vec<Option<usize>> = vec![None; fixed.len()];
    for (i, (s, sources)) in plan.iter().enumerate() {
        plan_of[*s] = Some(i);
        for source in sources {
            if let Source::Radar(r) = *source {
                last_use[r] = Some(i);
            }
        }
    }
    let mut results: Vec<LinkResult> = Vec::with_capacity(plan.len());
    for chunk in plan.chunks(TOGETHER_CHUNK) {
        let fixed_now = &*fixed;
        let done: Vec<LinkResult> = chunk
            .par_iter()
            .map(|(s, sources)| {
                let downstream = Downstream::when(may_chain[*s]);
                register_against(config, obs, *s, sources, fixed_now, downstream)
            })
            .collect();
        results.extend(done);
        for r in 0..fixed.len() {
            let used_up = last_use[r].is_none_or(|i| i < results.len());
            let replaced = plan_of[r]
                .and_then(|i| results.get(i))
                .is_some_and(|x| x.est.status == Status::Accepted);
            if used_up && (replaced || !may_chain[r]) {
                fixed[r].sensitivity = None;
            }
        }
    }
    for ((s, sources), result) in plan.iter().zip(results) {
        let LinkResult {
            mut est,
            sensitivity,
        } = result;
        if est.status != Status::Accepted {
            continue;
        }
        let neighbours = sources
            .iter()
            .filter_map(|source| match *source {
                Source::Radar(r) => Some(r),
                Source::Reference => None,
            })
            .collect();
        let anchor = ChainAnchor::at(*s, neighbours);
        est.anchored_on(config, &anchor);
        fixed[*s] = Registered::anchor(est.bias, est.bias_covariance, sensitivity, anchor);
        estimates[*s] = Some(est);
    }
}

/// Together-solves run side by side between two releases of the sensitivities no longer
/// needed.
const TOGETHER_CHUNK: usize = 32;

/// Whether a radar not yet registered may still be chained to registered radar `r`
/// (and so need its plot sensitivity).
fn chain_may_use(g: &Graph, registered: &[bool], r: usize, min: usize) -> bool {
    (0..registered.len()).any(|t| t != r && !registered[t] && g.counts[t][r] >= min)
}

fn joint(
    config: &Config,
    obs: &Observations,
    g: &Graph,
    held: Option<&HeldCalibration>,
) -> Vec<RadarEstimate> {
    let n = config.radars.len();
    let min = config.registration.min_pairs;
    let master = config.master;
    let mut links = Vec::new();
    for s in 0..n {
        for r in 0..s {
            // One direction per pair: the radar with more plots is the subject.
            let (a, b) = if obs.radars[s].len() >= obs.radars[r].len() {
                (s, r)
            } else {
                (r, s)
            };
            if g.counts[a][b] >= min {
                links.push(Link {
                    subject: a,
                    reference: Source::Radar(b),
                });
            }
        }
    }
    // Every anchored radar's reference pairs enter the one adjustment.
    let referenced: Vec<bool> = (0..n).map(|s| g.anchored(s, min)).collect();
    for s in (0..n).filter(|&s| referenced[s]) {
        links.push(Link {
            subject: s,
            reference: Source::Reference,
        });
    }
    // Connected parts of the network (through links with enough pairs): one with
    // reference pairs is solved in the absolute datum, every radar free; the master's,
    // without any, keeps the master fixed (its held calibration, or the relative datum);
    // any other part has nothing to fix its datum and is not solved.
    let mut part: Vec<usize> = (0..n).collect();
    fn root(part: &mut [usize], mut r: usize) -> usize {
        while part[r] != r {
            part[r] = part[part[r]];
            r = part[r];
        }
        r
    }
    for l in &links {
        if let Source::Radar(r) = l.reference {
            let (a, b) = (root(&mut part, l.subject), root(&mut part, r));
            // The smaller index as the root: the same parts whatever the link order.
            part[a.max(b)] = a.min(b);
        }
    }
    let parts: Vec<usize> = (0..n).map(|r| root(&mut part, r)).collect();
    // Anchored radars per part (by its root).
    let mut anchors_of_part = vec![0usize; n];
    for s in (0..n).filter(|&s| referenced[s]) {
        anchors_of_part[parts[s]] += 1;
    }
    let absolute_part: Vec<bool> = (0..n).map(|r| anchors_of_part[parts[r]] > 0).collect();
    let calibrated = absolute_part[master];
    let connected: Vec<bool> = (0..n)
        .map(|r| absolute_part[r] || parts[r] == parts[master])
        .collect();
    links.retain(|l| connected[l.subject]);
    let free: Vec<usize> = (0..n)
        .filter(|&r| connected[r] && (r != master || calibrated))
        .collect();
    let problem = Problem::new(
        config,
        obs,
        links.clone(),
        &free,
        config.registration.weighting,
    );
    // Uncalibrated in this run: the master stays fixed at its held calibration, whose
    // uncertainty is carried into every estimate through ∂estimate/∂master bias.
    let hold = held.filter(|_| !calibrated);
    let mut initial = vec![BiasVector::zeros(); n];
    if let Some(h) = hold {
        initial[master] = h.bias;
    }
    // A joint adjustment chains nothing.
    let outcome = problem.solve(&initial, &[], Downstream::None);
    let master_sensitivity = hold.and_then(|h| {
        outcome
            .sensitivity
            .iter()
            .find(|(r, _)| *r == master)
            .map(|(_, s)| (h, s))
    });
    let datum_of = |r: usize| {
        if absolute_part[r] || hold.is_some() {
            Datum::Absolute
        } else {
            Datum::Relative
        }
    };

    (0..n)
        .map(|r| {
            let mine: Vec<usize> = links
                .iter()
                .enumerate()
                .filter(|(_, l)| l.subject == r || l.reference == Source::Radar(r))
                .map(|(i, _)| i)
                .collect();
            // Report the partner it shares the most pairs with.
            let partner = mine
                .iter()
                .max_by_key(|&&i| outcome.links[i].pairs)
                .map(|&i| match (links[i].subject == r, links[i].reference) {
                    (true, Source::Radar(o)) => config.radars[o].id.clone(),
                    (true, Source::Reference) => REFERENCE.to_string(),
                    (false, _) => config.radars[links[i].subject].id.clone(),
                });
            if !connected[r] {
                let mut est = RadarEstimate::new(config, r, partner, Status::InsufficientData);
                est.pairs = (0..n)
                    .map(|o| g.counts[r][o].max(g.counts[o][r]))
                    .max()
                    .unwrap_or(0);
                return est;
            }
            if r == master && !calibrated {
                return match hold {
                    Some(h) => RadarEstimate::held(config, r, h),
                    None => RadarEstimate::new(config, r, None, Status::Uncalibrated),
                };
            }
            // A radar on its own reference pairs says so (a master's calibration is
            // held only from those).
            let reference = if referenced[r] {
                Some(REFERENCE.to_string())
            } else {
                partner
            };
            let mut est = RadarEstimate::new(config, r, reference, Status::Accepted);
            let mut cov = outcome.covariance[r];
            if let Some((h, s)) = master_sensitivity {
                let rows = problem.radar_rows(r, s);
                cov += rows * h.covariance * rows.transpose();
            }
            let estimated: Vec<Param> = config.radars[r].estimate.params().collect();
            est.set_estimate(&estimated, outcome.params[r], cov, datum_of(r));
            if absolute_part[r] {
                est.anchors = anchors_of_part[parts[r]];
                est.anchor = referenced[r].then(|| config.radars[r].id.clone());
            } else if hold.is_some() {
                est.anchored_on(config, &ChainAnchor::at(master, Vec::new()));
                est.chain_links = None;
            }
            let condition = outcome.condition[r];
            fill_figures(&mut est, &outcome, &mine, condition);
            est.status = judge(config, &outcome, condition, est.pairs);
            est
        })
        .collect()
}
