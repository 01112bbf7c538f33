//! Joint registration: one block-sparse adjustment of every connected radar, every
//! anchored radar's reference pairs in it.

use super::estimate::ChainAnchor;
use super::estimate::{HeldCalibration, REFERENCE, RadarEstimate, Status};
use super::graph::Graph;
use super::lsrm::{Downstream, Link, Problem, Source};
use super::outcome::{fill_figures, judge};
use crate::alignment::Observations;
use crate::domain::params::{BiasVector, Datum, Param};
use crate::network::Network;

/// One link per pair of radars with enough common pairs, in one direction: the radar
/// with more plots is the subject.
fn radar_links(obs: &Observations, g: &Graph, min: usize) -> Vec<Link> {
    let n = obs.radars.len();
    let mut links = Vec::new();
    for s in 0..n {
        for r in 0..s {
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
    links
}

/// The connected parts of the network through the radar links, and what anchors each.
struct Parts {
    /// Per radar: its part's root (the part's smallest index).
    parts: Vec<usize>,
    /// Anchored radars per part (by its root).
    anchors_of_part: Vec<usize>,
    /// Per radar: its part has reference pairs (the absolute datum).
    absolute_part: Vec<bool>,
    /// Per radar: solved (an absolute part, or the master's).
    connected: Vec<bool>,
}

impl Parts {
    /// A part with reference pairs is solved in the absolute datum, every radar free; the
    /// master's, without any, keeps the master fixed (its held calibration, or the
    /// relative datum); any other part has nothing to fix its datum and is not solved.
    fn of(links: &[Link], referenced: &[bool], master: usize) -> Parts {
        let n = referenced.len();
        let mut part: Vec<usize> = (0..n).collect();
        fn root(part: &mut [usize], mut r: usize) -> usize {
            while part[r] != r {
                part[r] = part[part[r]];
                r = part[r];
            }
            r
        }
        for l in links {
            if let Source::Radar(r) = l.reference {
                let (a, b) = (root(&mut part, l.subject), root(&mut part, r));
                // The smaller index as the root: the same parts whatever the link order.
                part[a.max(b)] = a.min(b);
            }
        }
        let parts: Vec<usize> = (0..n).map(|r| root(&mut part, r)).collect();
        let mut anchors_of_part = vec![0usize; n];
        for s in (0..n).filter(|&s| referenced[s]) {
            anchors_of_part[parts[s]] += 1;
        }
        let absolute_part: Vec<bool> = (0..n).map(|r| anchors_of_part[parts[r]] > 0).collect();
        let connected = (0..n)
            .map(|r| absolute_part[r] || parts[r] == parts[master])
            .collect();
        Parts {
            parts,
            anchors_of_part,
            absolute_part,
            connected,
        }
    }
}

pub(super) fn joint(
    network: &Network,
    obs: &Observations,
    g: &Graph,
    held: Option<&HeldCalibration>,
) -> Vec<RadarEstimate> {
    let n = network.radars.len();
    let min = network.registration.min_pairs;
    let master = network.master;
    let mut links = radar_links(obs, g, min);
    // Every anchored radar's reference pairs enter the one adjustment.
    let referenced: Vec<bool> = (0..n).map(|s| g.anchored(s, min)).collect();
    for s in (0..n).filter(|&s| referenced[s]) {
        links.push(Link {
            subject: s,
            reference: Source::Reference,
        });
    }
    let Parts {
        parts,
        anchors_of_part,
        absolute_part,
        connected,
    } = Parts::of(&links, &referenced, master);
    let calibrated = absolute_part[master];
    links.retain(|l| connected[l.subject]);
    let free: Vec<usize> = (0..n)
        .filter(|&r| connected[r] && (r != master || calibrated))
        .collect();
    let problem = Problem::new(
        network,
        obs,
        links.clone(),
        &free,
        network.registration.weighting,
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
                    (true, Source::Radar(o)) => network.radars[o].id.clone(),
                    (true, Source::Reference) => REFERENCE.to_string(),
                    (false, _) => network.radars[links[i].subject].id.clone(),
                });
            if !connected[r] {
                let mut est = RadarEstimate::new(network, r, partner, Status::InsufficientData);
                est.pairs = (0..n)
                    .map(|o| g.counts[r][o].max(g.counts[o][r]))
                    .max()
                    .unwrap_or(0);
                return est;
            }
            if r == master && !calibrated {
                return match hold {
                    Some(h) => RadarEstimate::held(network, r, h),
                    None => RadarEstimate::new(network, r, None, Status::Uncalibrated),
                };
            }
            // A radar on its own reference pairs says so (a master's calibration is
            // held only from those).
            let reference = if referenced[r] {
                Some(REFERENCE.to_string())
            } else {
                partner
            };
            let mut est = RadarEstimate::new(network, r, reference, Status::Accepted);
            let mut cov = outcome.covariance[r];
            if let Some((h, s)) = master_sensitivity {
                let rows = problem.radar_rows(r, s);
                cov += rows * h.covariance * rows.transpose();
            }
            let estimated: Vec<Param> = network.radars[r].estimate.params().collect();
            est.set_estimate(&estimated, outcome.params[r], cov, datum_of(r));
            if absolute_part[r] {
                est.anchors = anchors_of_part[parts[r]];
                est.anchor = referenced[r].then(|| network.radars[r].id.clone());
            } else if hold.is_some() {
                est.anchored_on(network, &ChainAnchor::at(master, Vec::new()));
                est.chain_links = None;
            }
            let condition = outcome.condition[r];
            fill_figures(&mut est, &outcome, &mine, condition);
            est.status = judge(network, &outcome, condition, est.pairs);
            est
        })
        .collect()
}
