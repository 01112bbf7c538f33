//! Sequential registration: the anchors on their references (and their anchored
//! neighbours), then each other radar against the registered neighbour that gives it
//! the smallest expected variance, covariances carried down the chain.

use super::PRIOR_RANGE_M;
use super::estimate::{
    ChainAnchor, HeldCalibration, HeldPartner, REFERENCE, RadarEstimate, Status,
};
use super::graph::{Graph, chain_may_use};
use super::lsrm::{Downstream, Link, PlotSensitivity, Problem, Source, Upstream};
use super::outcome::{fill_figures, judge};
use crate::alignment::Observations;
use crate::domain::params::{BiasCovariance, BiasVector, Datum, Param};
use crate::network::{Anchors, Network};
use std::collections::BTreeMap;

use rayon::prelude::*;

/// A registered radar as a reference for the next: bias, absolute covariance, and the
/// sensitivity of its estimate to its own plots.
#[derive(Clone)]
pub(super) struct Registered {
    pub(super) bias: BiasVector,
    pub(super) covariance: BiasCovariance,
    pub(super) sensitivity: Option<PlotSensitivity>,
    pub(super) datum: Datum,
    /// What its chain starts from; `None` in the relative datum.
    pub(super) anchor: Option<ChainAnchor>,
}

impl Registered {
    /// A radar not (yet) registered: no bias, no uncertainty, no datum of its own.
    pub(super) fn unregistered() -> Registered {
        Registered {
            bias: BiasVector::zeros(),
            covariance: BiasCovariance::zeros(),
            sensitivity: None,
            datum: Datum::Relative,
            anchor: None,
        }
    }

    /// A radar calibrated on GPS/ADS-B (with `neighbours`, anchored radars calibrated
    /// together with it): an absolute chain start.
    pub(super) fn anchor(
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

/// One link's adjustment: the estimate with its absolute covariance and its plot
/// sensitivity.
pub(super) struct LinkResult {
    pub(super) est: RadarEstimate,
    pub(super) sensitivity: Option<PlotSensitivity>,
}

/// One subject radar adjusted against fixed sources (one, or its references with its
/// registered neighbours), every other radar fixed; named after the first source. Its
/// plot sensitivity only where a radar may still be chained to it (`downstream`).
pub(super) fn register_against(
    network: &Network,
    obs: &Observations,
    subject: usize,
    sources: &[Source],
    fixed: &[Registered],
    downstream: Downstream,
) -> LinkResult {
    let (reference_name, datum) = match sources[0] {
        Source::Radar(r) => (network.radars[r].id.clone(), fixed[r].datum),
        Source::Reference => (REFERENCE.to_string(), Datum::Absolute),
    };
    let links = sources
        .iter()
        .map(|&reference| Link { subject, reference })
        .collect();
    let problem = Problem::new(
        network,
        obs,
        links,
        &[subject],
        network.registration.weighting,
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
    let mut est = RadarEstimate::new(network, subject, Some(reference_name), Status::Accepted);
    let chain = outcome.chain.take();
    let cov = chain
        .as_ref()
        .map_or_else(|| outcome.covariance[subject], |c| c.covariance);
    let estimated: Vec<Param> = network.radars[subject].estimate.params().collect();
    est.set_estimate(&estimated, outcome.params[subject], cov, datum);
    let condition = outcome.condition[subject];
    let link_ids: Vec<usize> = (0..sources.len()).collect();
    fill_figures(&mut est, &outcome, &link_ids, condition);
    est.status = judge(network, &outcome, condition, est.pairs);
    // Every link must fit on its own: a neighbour whose pairs do not is not allowed to
    // hide behind the others' χ².
    let misfit = outcome.links.iter().any(|l| {
        let dof = (2 * l.pairs).saturating_sub(estimated.len()).max(1);
        l.chi2 / dof as f64 > network.registration.max_chi2_per_dof
    });
    if est.status == Status::Accepted && misfit {
        est.status = Status::Inconsistent;
    }
    est.solved_with = sources
        .iter()
        .filter_map(|&source| match source {
            Source::Radar(r) => Some(HeldPartner {
                radar: r,
                bias: fixed[r].bias,
            }),
            Source::Reference => None,
        })
        .collect();
    LinkResult {
        est,
        sensitivity: chain.and_then(|c| c.sensitivity),
    }
}

/// Sequential registration: the anchors on their references, again together with their
/// anchored neighbours, the master held or made the datum where it has no calibration of
/// its own, then the chains.
pub(super) fn sequential(
    network: &Network,
    obs: &Observations,
    g: &Graph,
    held: Option<&HeldCalibration>,
) -> Vec<RadarEstimate> {
    let mut run = Chains::new(network, obs, g);
    run.calibrate_anchors();
    together(
        network,
        obs,
        g,
        &run.registered,
        &mut run.fixed,
        &mut run.estimates,
    );
    run.hold_master(held);
    run.chain();
    run.finish()
}

/// A link the chains may try: an unregistered subject against a registered reference
/// (ordered by subject, then reference: a map keyed by it iterates the same every run).
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord)]
struct Candidate {
    subject: usize,
    reference: usize,
}

/// A sequential run's state: who is registered, as what, and each radar's estimate.
struct Chains<'a> {
    network: &'a Network,
    obs: &'a Observations,
    g: &'a Graph,
    fixed: Vec<Registered>,
    registered: Vec<bool>,
    estimates: Vec<Option<RadarEstimate>>,
}

impl<'a> Chains<'a> {
    fn new(network: &'a Network, obs: &'a Observations, g: &'a Graph) -> Chains<'a> {
        let n = network.radars.len();
        Chains {
            network,
            obs,
            g,
            fixed: vec![Registered::unregistered(); n],
            registered: vec![false; n],
            estimates: vec![None; n],
        }
    }

    /// Every radar with enough reference pairs calibrated on GPS/ADS-B (the seed's step
    /// 2, for the master only with `anchors = "master"`): each is independent of the
    /// others, so they run side by side.
    fn calibrate_anchors(&mut self) {
        let (network, obs) = (self.network, self.obs);
        let min = network.registration.min_pairs;
        let anchors: Vec<usize> = (0..network.radars.len())
            .filter(|&s| self.g.anchored(s, min))
            .collect();
        let fixed = &self.fixed;
        let results: Vec<LinkResult> = anchors
            .par_iter()
            // Kept: the together-solves and any chain may start from an anchor.
            .map(|&s| {
                let sources = [Source::Reference];
                register_against(network, obs, s, &sources, fixed, Downstream::MayChain)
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
                est.anchored_on(network, &anchor);
                self.fixed[s] =
                    Registered::anchor(est.bias, est.bias_covariance, sensitivity, anchor);
                self.registered[s] = true;
            }
            self.estimates[s] = Some(est);
        }
    }

    /// A master without its own calibration: its last one held; without that, it is the
    /// datum when no radar is anchored, else it is chained like any other radar.
    fn hold_master(&mut self, held: Option<&HeldCalibration>) {
        let (network, master) = (self.network, self.network.master);
        if self.registered[master] {
            return;
        }
        match held {
            Some(h) => {
                let anchor = ChainAnchor::at(master, Vec::new());
                self.fixed[master] = Registered::anchor(h.bias, h.covariance, None, anchor);
                self.estimates[master]
                    .get_or_insert_with(|| RadarEstimate::held(network, master, h));
                self.registered[master] = true;
            }
            None if !self.registered.iter().any(|&r| r) => {
                self.estimates[master].get_or_insert_with(|| {
                    RadarEstimate::new(network, master, None, Status::Uncalibrated)
                });
                self.registered[master] = true;
            }
            None => {}
        }
    }

    /// Each remaining radar against a registered neighbour, the one whose result is
    /// expected to be the most precise first: the neighbour's own position variance plus
    /// what the link's pairs add (Dijkstra's order on the information), so a radar far
    /// from every anchor is reached along the shortest chain, not the best-covered one
    /// (`anchors = "master"` keeps the seed's order, most pairs first).
    fn chain(&mut self) {
        let n = self.network.radars.len();
        let workers = std::thread::available_parallelism().map_or(1, |w| w.get());
        let mut tried = vec![vec![false; n]; n];
        let mut ahead: BTreeMap<Candidate, LinkResult> = BTreeMap::new();
        loop {
            let ranked = self.ranked(&tried);
            let Some(&pick) = ranked.first() else { break };
            tried[pick.subject][pick.reference] = true;
            let result = match ahead.remove(&pick) {
                Some(done) => done,
                None => {
                    let (first, rest) = self.solve_ahead(&ranked, &ahead, workers);
                    ahead.extend(rest);
                    first
                }
            };
            self.take(pick, result);
        }
    }

    /// The links still to try, from unregistered subjects to registered references,
    /// the most promising first (ties by radar index: the same order every run).
    fn ranked(&self, tried: &[Vec<bool>]) -> Vec<Candidate> {
        let n = self.network.radars.len();
        let min = self.network.registration.min_pairs;
        let registered = &self.registered;
        let mut ranked: Vec<(f64, usize, usize)> = (0..n)
            .filter(|&s| !registered[s])
            .flat_map(|s| (0..n).filter(|&r| registered[r]).map(move |r| (s, r)))
            .filter(|&(s, r)| !tried[s][r] && self.g.counts[s][r] >= min)
            .map(|(s, r)| (self.expected_var(s, r), s, r))
            .collect();
        ranked.sort_by(|a, b| a.0.total_cmp(&b.0).then((a.1, a.2).cmp(&(b.1, b.2))));
        ranked
            .into_iter()
            .map(|(_, subject, reference)| Candidate { subject, reference })
            .collect()
    }

    /// What registering `s` against `r` is expected to leave of `s`'s position variance:
    /// `r`'s own plus what the link's pairs add (with `anchors = "master"`, the seed's
    /// rule: minus the pairs, most first).
    fn expected_var(&self, s: usize, r: usize) -> f64 {
        let pairs = self.g.counts[s][r];
        if self.network.registration.anchors == Anchors::Master {
            return -(pairs as f64);
        }
        let k = self.network.radars[s].estimate.params().count().max(1) as f64;
        position_var(&self.fixed[r].covariance)
            + k * (plot_var(self.network, s) + plot_var(self.network, r)) / pairs.max(1) as f64
    }

    /// The pick (`ranked`'s first) and, on the other cores, the next subjects' best
    /// links: a link depends only on its registered reference, so a result computed
    /// ahead is the one the serial order computes when it reaches that link (and is
    /// dropped if the order picks another reference first).
    fn solve_ahead(
        &self,
        ranked: &[Candidate],
        ahead: &BTreeMap<Candidate, LinkResult>,
        workers: usize,
    ) -> (LinkResult, Vec<(Candidate, LinkResult)>) {
        let (network, obs, g) = (self.network, self.obs, self.g);
        let min = network.registration.min_pairs;
        let mut batch = vec![ranked[0]];
        for &next in &ranked[1..] {
            if batch.len() == workers {
                break;
            }
            if batch.iter().all(|b| b.subject != next.subject) && !ahead.contains_key(&next) {
                batch.push(next);
            }
        }
        let (fixed, registered) = (&self.fixed, &self.registered);
        let mut results = std::thread::scope(|scope| {
            let handles: Vec<_> = batch
                .iter()
                .map(|&Candidate { subject, reference }| {
                    // Radars only get registered: if none left can be chained to the
                    // subject now, none can when its result is taken.
                    let downstream = Downstream::when(chain_may_use(g, registered, subject, min));
                    let sources = [Source::Radar(reference)];
                    scope.spawn(move || {
                        register_against(network, obs, subject, &sources, fixed, downstream)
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
        (first, batch[1..].iter().copied().zip(results).collect())
    }

    /// The subject's result against the reference: registered when accepted (its chain
    /// one link longer than the reference's), kept as its estimate otherwise unless it
    /// has one.
    fn take(&mut self, link: Candidate, result: LinkResult) {
        let (s, r) = (link.subject, link.reference);
        let LinkResult {
            mut est,
            sensitivity,
        } = result;
        if est.status != Status::Accepted {
            self.estimates[s].get_or_insert(est);
            return;
        }
        let anchor = self.fixed[r].anchor.as_ref().map(|a| ChainAnchor {
            links: a.links + 1,
            ..a.clone()
        });
        if let Some(a) = &anchor {
            est.anchored_on(self.network, a);
        }
        self.fixed[s] = Registered {
            bias: est.bias,
            covariance: est.bias_covariance,
            sensitivity,
            datum: self.fixed[r].datum,
            anchor,
        };
        self.registered[s] = true;
        self.estimates[s] = Some(est);
        // Sensitivities no chain can use any more are let go.
        let (g, min) = (self.g, self.network.registration.min_pairs);
        let n = self.network.radars.len();
        for q in (0..n).filter(|&q| q == s || (self.registered[q] && g.counts[s][q] >= min)) {
            if !chain_may_use(g, &self.registered, q, min) {
                self.fixed[q].sensitivity = None;
            }
        }
    }

    /// Every radar's estimate; one never tried has `insufficient_data`, named after the
    /// neighbour it shares most targets with.
    fn finish(self) -> Vec<RadarEstimate> {
        let (network, g) = (self.network, self.g);
        let n = network.radars.len();
        self.estimates
            .into_iter()
            .enumerate()
            .map(|(s, e)| {
                e.unwrap_or_else(|| {
                    let neighbour = (0..n)
                        .filter(|&r| r != s && g.counts[s][r] > 0)
                        .max_by_key(|&r| g.counts[s][r])
                        .map(|r| network.radars[r].id.clone());
                    let mut est =
                        RadarEstimate::new(network, s, neighbour, Status::InsufficientData);
                    est.pairs = (0..n).map(|r| g.counts[s][r]).max().unwrap_or(0);
                    est
                })
            })
            .collect()
    }
}

/// A registered radar's position variance at [`PRIOR_RANGE_M`] (m²).
fn position_var(c: &BiasCovariance) -> f64 {
    c[(Param::RangeOffset.slot(), Param::RangeOffset.slot())]
        + c[(Param::SiteEast.slot(), Param::SiteEast.slot())]
        + c[(Param::SiteNorth.slot(), Param::SiteNorth.slot())]
        + c[(Param::AzimuthOffset.slot(), Param::AzimuthOffset.slot())] * PRIOR_RANGE_M.powi(2)
}

/// One plot's position variance of radar `r` at [`PRIOR_RANGE_M`] (m²).
fn plot_var(network: &Network, r: usize) -> f64 {
    let rc = &network.radars[r];
    rc.range_sigma_m.powi(2) + (rc.azimuth_sigma_rad * PRIOR_RANGE_M).powi(2)
}

/// Every anchor again on its reference pairs and its best-covered anchored neighbours
/// together (the neighbours at their reference-only estimates, so their errors are
/// independent of each other and the result does not depend on the order): a radar with
/// few reference pairs gains its neighbours' information, and the chains that start
/// from it inherit the gain. A together-solve that is not accepted, or one of whose
/// links does not fit on its own, leaves the reference-only estimate in place (its
/// `anchors` stays 1).
pub(super) fn together(
    network: &Network,
    obs: &Observations,
    g: &Graph,
    registered: &[bool],
    fixed: &mut [Registered],
    estimates: &mut [Option<RadarEstimate>],
) {
    let min = network.registration.min_pairs;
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
            neighbours.truncate(network.registration.anchor_neighbours);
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
                register_against(network, obs, *s, sources, fixed_now, downstream)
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
        est.anchored_on(network, &anchor);
        fixed[*s] = Registered::anchor(est.bias, est.bias_covariance, sensitivity, anchor);
        estimates[*s] = Some(est);
    }
}

/// Together-solves run side by side between two releases of the sensitivities no longer
/// needed.
pub(super) const TOGETHER_CHUNK: usize = 32;
