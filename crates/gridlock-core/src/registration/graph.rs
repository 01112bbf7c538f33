//! The registration graph: which radars share targets, and which may be chained on
//! which.

use super::lsrm::{Link, Problem, Source};
use crate::alignment::Observations;
use crate::network::{Anchors, Network};

/// Pair counts: `counts[s][r]` pairs of subject `s` against radar `r`; `reference[s]`,
/// its pairs against the reference data (counted only for the radars the reference
/// data may calibrate, `registration.anchors`).
pub(super) struct Graph {
    pub(super) counts: Vec<Vec<usize>>,
    pub(super) reference: Vec<usize>,
}

impl Graph {
    /// Whether radar `s` has enough reference pairs to be calibrated on them.
    pub(super) fn anchored(&self, s: usize, min: usize) -> bool {
        self.reference[s] >= min
    }
}

pub(super) fn graph(network: &Network, obs: &Observations) -> Graph {
    let n = network.radars.len();
    let mut links = Vec::new();
    for s in 0..n {
        if s == network.master || network.registration.anchors == Anchors::Every {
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
        network,
        obs,
        links.clone(),
        &[],
        network.registration.weighting,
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

pub(super) fn shares_targets(obs: &Observations, a: usize, b: usize) -> bool {
    obs.radars[a]
        .by_target
        .common(&obs.radars[b].by_target)
        .next()
        .is_some()
}

/// Whether a radar not yet registered may still be chained to registered radar `r`
/// (and so need its plot sensitivity).
pub(super) fn chain_may_use(g: &Graph, registered: &[bool], r: usize, min: usize) -> bool {
    (0..registered.len()).any(|t| t != r && !registered[t] && g.counts[t][r] >= min)
}
