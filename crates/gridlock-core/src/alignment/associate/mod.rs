//! Association without a unique identity: plots without a Mode S address paired across
//! radars by position and time.
//!
//! 1. Each radar's plots without an address form tracklets: by the station's track
//!    number where there is one (split at long gaps, when the number is reused), else by
//!    chaining plot to plot (one candidate within a speed gate and of the same code,
//!    never two); a plot inside an identified track of its radar continues that track.
//! 2. Each tracklet of radar a is compared with every tracklet of radar b (identified
//!    tracks and other tracklets) near enough to pass (their boxes, `nearby`) over
//!    their common time: b's track, corrected by the
//!    corrections in force, is interpolated at a's plot times, and the horizontal
//!    differences fitted by an offset and a drift. A systematic error shows as a
//!    constant offset with a slow drift; another aircraft does not. The offset and drift
//!    are gated by the noise of both radars and the uncertainty the corrections leave
//!    (a few kilometres before the first run), the scatter about the fit by the noise
//!    alone. Mode 3/A codes, where both sides have one, must agree; they never suffice.
//! 3. A match is accepted only where it is unambiguous: one candidate, or the pieces of
//!    one broken chain, with every rival present at the same time worse by a likelihood
//!    ratio of 1000 (and, between two tracklets, each taking the other), and joining it must not put one aircraft
//!    twice on one radar or two addresses on one aircraft. Accepted matches join into
//!    aircraft; an aircraft with an address keeps it, others get a name of their own.
//!
//! The rate of mis-association is estimated from the density of foreign tracklets near
//! each accepted match: the candidates inside a gate ten times wider than the real one
//! (in the test's squared distance), scaled by the ratio of the two gates' volumes, are
//! the expected number of foreign tracklets inside the gate itself. It bounds the
//! chance that a match was another aircraft while its own one was missing.

use std::collections::BTreeMap;

use nalgebra::{Matrix2, Vector2};
use rayon::prelude::*;

mod gate;
mod nearby;
mod tracklets;

use super::{Observations, PlotSample, Series, align};
use crate::geometry::east_north_projection;
use crate::network::Network;
use gate::{GATE_CHI2, MIN_COMMON, WIDE_FACTOR, overlaps};
use nearby::Extent;
pub use tracklets::Prior;
use tracklets::{Continued, Locator, Tracklet, anonymous_tracklets, identified_tracklets};

/// A systematic error of σ metres drifts by about σ·v/ρ: 250 m/s at 100 km.
const DRIFT_PER_S: f64 = 0.0025;
/// How much better, in the test's squared distance, a candidate must fit than a rival
/// present at the same time: a likelihood 1000 times the rival's.
const MARGIN_CHI2: f64 = 13.8;
/// The scatter gate's normal quantile (99.9 %).
const SCATTER_Z: f64 = 3.09;

/// What association did between two radars.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct PairReport {
    /// Tracklet matches accepted.
    pub matches: usize,
    /// Tracklets with more than one candidate, or whose match would have contradicted
    /// another: left unpaired.
    pub ambiguous: usize,
    /// The expected number of foreign tracklets inside the gate, summed over matches.
    pub expected_foreign: f64,
}

impl PairReport {
    /// Estimated share of accepted matches that are another aircraft.
    pub fn misassociation_rate(&self) -> Option<f64> {
        (self.matches > 0).then(|| (self.expected_foreign / self.matches as f64).min(1.0))
    }

    fn add(&mut self, other: &PairReport) {
        self.matches += other.matches;
        self.ambiguous += other.ambiguous;
        self.expected_foreign += other.expected_foreign;
    }
}

/// Association's result.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct AssociationReport {
    /// By radar pair (lower index first).
    pub pairs: BTreeMap<(usize, usize), PairReport>,
    /// Per radar, per plot without an address: the target it was given (or `None`).
    pub assignment: Vec<Vec<Option<u32>>>,
}

impl AssociationReport {
    pub fn between(&self, a: usize, b: usize) -> PairReport {
        self.pairs
            .get(&(a.min(b), a.max(b)))
            .copied()
            .unwrap_or_default()
    }

    /// Every pair a radar is part of, summed.
    pub fn of(&self, radar: usize) -> PairReport {
        let mut sum = PairReport::default();
        for ((a, b), p) in &self.pairs {
            if *a == radar || *b == radar {
                sum.add(p);
            }
        }
        sum
    }
}

/// Wilson-Hilferty: the χ² quantile of `k` degrees of freedom at normal quantile `z`.
fn chi2_quantile(k: f64, z: f64) -> f64 {
    let c = 2.0 / (9.0 * k);
    k * (1.0 - c + z * c.sqrt()).powi(3)
}

/// The comparison of tracklet `a` with tracklet `b`: the squared distance of the fitted
/// offset and drift, when the scatter about the fit is that of noise.
fn compare(a: &Tracklet, b: &Tracklet, network: &Network, prior_sigma_m: f64) -> Option<f64> {
    if !overlaps(a.span(), b.span()) || !a.codes_agree(b) {
        return None;
    }
    let max_gap = network.registration.max_gap_s;
    let mut diffs: Vec<(f64, Vector2<f64>, Matrix2<f64>)> = Vec::new();
    for (k, &t) in a.times.iter().enumerate() {
        let Some(seg) = align(&b.times, t, max_gap) else {
            continue;
        };
        let alpha = seg.alpha;
        let pb = b.positions[seg.k0] * (1.0 - alpha) + b.positions[seg.k1] * alpha;
        let cb =
            b.covariances[seg.k0] * (1.0 - alpha).powi(2) + b.covariances[seg.k1] * alpha.powi(2);
        let e = east_north_projection(network.frame, &pb);
        let s = e * (a.covariances[k] + cb) * e.transpose();
        diffs.push((t, e * (a.positions[k] - pb), s));
    }
    let n = diffs.len();
    if n < MIN_COMMON {
        return None;
    }
    let nf = n as f64;
    let t_mean = diffs.iter().map(|d| d.0).sum::<f64>() / nf;
    let d_mean = diffs.iter().map(|d| d.1).sum::<Vector2<f64>>() / nf;
    let s_mean = diffs.iter().map(|d| d.2).sum::<Matrix2<f64>>() / nf;
    let stt: f64 = diffs.iter().map(|d| (d.0 - t_mean).powi(2)).sum();
    let drift = if stt > 0.0 {
        diffs
            .iter()
            .map(|d| d.1 * (d.0 - t_mean))
            .sum::<Vector2<f64>>()
            / stt
    } else {
        Vector2::zeros()
    };
    let mut scatter = 0.0;
    for (t, d, s) in &diffs {
        let r = d - d_mean - drift * (t - t_mean);
        scatter += r.dot(&(s.try_inverse()? * r));
    }
    let dof = (2 * n - 4) as f64;
    if scatter > chi2_quantile(dof, SCATTER_Z) {
        return None;
    }
    let prior = Matrix2::identity() * prior_sigma_m.powi(2);
    let c_offset = s_mean / nf + prior;
    let drift_prior = Matrix2::identity() * (prior_sigma_m * DRIFT_PER_S).powi(2);
    let c_drift = if stt > 0.0 {
        s_mean / stt + drift_prior
    } else {
        drift_prior + Matrix2::identity()
    };
    Some(
        d_mean.dot(&(c_offset.try_inverse()? * d_mean))
            + drift.dot(&(c_drift.try_inverse()? * drift)),
    )
}

/// A tracklet's candidates on one other radar: those inside the gate with their squared
/// distance, and how many lie inside the wide gate.
struct Candidates {
    inside: Vec<(usize, f64)>,
    near: usize,
}

/// An aircraft being assembled from matched tracklets.
#[derive(Debug, Clone, Default)]
struct Aircraft {
    identity: Option<u32>,
    members: Vec<usize>,
}

struct UnionFind {
    parent: Vec<usize>,
}

impl UnionFind {
    fn find(&mut self, mut x: usize) -> usize {
        while self.parent[x] != x {
            self.parent[x] = self.parent[self.parent[x]];
            x = self.parent[x];
        }
        x
    }
}

/// Pairs the plots without an address of `base`, with the corrections `priors` (one per
/// radar), into a copy of it whose identified tracks include them.
pub fn associate(
    base: &Observations,
    network: &Network,
    priors: &[Prior],
) -> (Observations, AssociationReport) {
    let n = network.radars.len();
    let locator = Locator { network, priors };
    let max_gap = network.registration.max_gap_s;
    let mut report = AssociationReport {
        assignment: base.anonymous.iter().map(|a| vec![None; a.len()]).collect(),
        ..AssociationReport::default()
    };
    if base.anonymous.iter().all(Vec::is_empty) {
        return (base.clone(), report);
    }
    // Each radar's tracklets on its own, the radars on every core.
    let identified: Vec<Vec<Tracklet>> = (0..n)
        .into_par_iter()
        .map(|r| identified_tracklets(base, r, &locator))
        .collect();
    let anonymous: Vec<(Vec<Tracklet>, Vec<Continued>)> = (0..n)
        .into_par_iter()
        .map(|r| match base.anonymous.get(r) {
            Some(plots) if !plots.is_empty() => {
                anonymous_tracklets(base, r, &locator, &identified[r], max_gap)
            }
            _ => (Vec::new(), Vec::new()),
        })
        .collect();
    let mut tracklets: Vec<Tracklet> = Vec::new();
    let mut anonymous_of: Vec<Vec<usize>> = vec![Vec::new(); n];
    let mut continued: Vec<Vec<Continued>> = Vec::with_capacity(n);
    for (r, (mine, more)) in anonymous.into_iter().enumerate() {
        for t in mine {
            anonymous_of[r].push(tracklets.len());
            tracklets.push(t);
        }
        continued.push(more);
    }
    let mut identified_of: Vec<Vec<usize>> = vec![Vec::new(); n];
    for (r, mine) in identified.into_iter().enumerate() {
        for t in mine {
            identified_of[r].push(tracklets.len());
            tracklets.push(t);
        }
    }

    let candidates = candidates(&tracklets, &anonymous_of, &identified_of, network, priors);
    let matches = unambiguous_matches(&tracklets, &candidates, &mut report);
    let (mut uf, aircraft) = join_aircraft(base, &tracklets, matches, &mut report);
    let obs = with_aircraft(
        base,
        &tracklets,
        &mut uf,
        &aircraft,
        &continued,
        &mut report,
    );
    (obs, report)
}

/// Candidates of every tracklet without address, per other radar: those inside the gate,
/// and how many are near (inside the wide gate).
fn candidates(
    tracklets: &[Tracklet],
    anonymous_of: &[Vec<usize>],
    identified_of: &[Vec<usize>],
    network: &Network,
    priors: &[Prior],
) -> BTreeMap<(usize, usize), Candidates> {
    let n = network.radars.len();
    let wide = GATE_CHI2 * WIDE_FACTOR;
    let extents: Vec<Extent> = tracklets.iter().map(Extent::of).collect();
    let of_radar = |r: usize| anonymous_of[r].iter().chain(&identified_of[r]).copied();
    let radar_extents: Vec<Option<Extent>> = (0..n)
        .map(|r| of_radar(r).map(|i| extents[i]).reduce(|a, b| a.union(&b)))
        .collect();
    let frame = network.frame;
    // Each tracklet's candidates on every other radar, the tracklets on every core.
    let extents = &extents;
    let radar_extents = &radar_extents;
    let of_tracklet = move |a_radar: usize, ai: usize| {
        let a_extent = &extents[ai];
        (0..n)
            .filter(move |&b| b != a_radar)
            .filter_map(move |b_radar| {
                let sigma = priors[a_radar].sigma_m.hypot(priors[b_radar].sigma_m);
                radar_extents[b_radar].filter(|e| a_extent.within_reach(e, sigma, frame))?;
                let mut inside = Vec::new();
                let mut near = 0;
                for bi in of_radar(b_radar) {
                    if !a_extent.within_reach(&extents[bi], sigma, frame) {
                        continue;
                    }
                    let Some(d2) = compare(&tracklets[ai], &tracklets[bi], network, sigma) else {
                        continue;
                    };
                    if d2 <= wide {
                        near += 1;
                    }
                    if d2 <= GATE_CHI2 {
                        inside.push((bi, d2));
                    }
                }
                (near > 0).then_some(((ai, b_radar), Candidates { inside, near }))
            })
    };
    let anonymous: Vec<(usize, usize)> = (0..n)
        .flat_map(|r| anonymous_of[r].iter().map(move |&ai| (r, ai)))
        .collect();
    anonymous
        .into_par_iter()
        .flat_map_iter(|(a_radar, ai)| of_tracklet(a_radar, ai))
        .collect::<Vec<_>>()
        .into_iter()
        .collect()
}

/// The candidates a tracklet takes on one other radar (tracklet, squared distance).
type Taken = Vec<(usize, f64)>;

/// The candidates a tracklet takes on one other radar, best first: each that could be
/// the same aircraft as those taken before it (no overlap in time: one aircraft's track
/// broken in pieces); a rival overlapping one taken must be worse by the margin, else
/// the tracklet is ambiguous there (`None`).
fn taken(tracklets: &[Tracklet], inside: &[(usize, f64)]) -> Option<Taken> {
    let mut sorted = inside.to_vec();
    sorted.sort_by(|x, y| x.1.total_cmp(&y.1).then(x.0.cmp(&y.0)));
    let mut taken: Vec<(usize, f64)> = Vec::new();
    for (bi, d2) in sorted {
        let span = tracklets[bi].span();
        match taken
            .iter()
            .find(|(c, _)| overlaps(tracklets[*c].span(), span))
        {
            None if taken.is_empty() => taken.push((bi, d2)),
            // Pieces only of chains: a station's track is whole but at long silences.
            None if tracklets[bi].chained && taken.iter().all(|(c, _)| tracklets[*c].chained) => {
                taken.push((bi, d2))
            }
            None => return None,
            Some(&(_, best)) if d2 - best >= MARGIN_CHI2 => {}
            Some(_) => return None,
        }
    }
    Some(taken)
}

/// The matches (tracklet pairs), best first; the ambiguous counted by link. Between two
/// tracklets without address each must take the other.
fn unambiguous_matches(
    tracklets: &[Tracklet],
    candidates: &BTreeMap<(usize, usize), Candidates>,
    report: &mut AssociationReport,
) -> Vec<(f64, usize, usize)> {
    let taken_by: BTreeMap<(usize, usize), Option<Taken>> = candidates
        .iter()
        .map(|(&key, c)| (key, taken(tracklets, &c.inside)))
        .collect();
    let mut matches: Vec<(f64, usize, usize)> = Vec::new();
    for (&(ai, b_radar), Candidates { near, .. }) in candidates {
        let a_radar = tracklets[ai].radar;
        let key = (a_radar.min(b_radar), a_radar.max(b_radar));
        let Some(Some(mine)) = taken_by.get(&(ai, b_radar)) else {
            report.pairs.entry(key).or_default().ambiguous += 1;
            continue;
        };
        // The candidates in the wide gate other than those taken are foreign.
        let expected = near.saturating_sub(mine.len()) as f64 / (WIDE_FACTOR * WIDE_FACTOR);
        for &(bi, d2) in mine {
            if tracklets[bi].identity.is_none() {
                let back = taken_by.get(&(bi, a_radar)).and_then(Option::as_ref);
                if !back.is_some_and(|b| b.iter().any(|&(x, _)| x == ai)) {
                    report.pairs.entry(key).or_default().ambiguous += 1;
                    continue;
                }
                // Counted once, from the lower index.
                if bi < ai {
                    continue;
                }
            }
            report.pairs.entry(key).or_default().expected_foreign += expected;
            matches.push((d2, ai, bi));
        }
    }
    matches.sort_by(|x, y| x.0.total_cmp(&y.0).then((x.1, x.2).cmp(&(y.1, y.2))));

    matches
}

/// Joins matched tracklets into aircraft, best match first, refusing what would
/// contradict (two addresses, a radar seeing one aircraft twice at once).
fn join_aircraft(
    base: &Observations,
    tracklets: &[Tracklet],
    matches: Vec<(f64, usize, usize)>,
    report: &mut AssociationReport,
) -> (UnionFind, Vec<Aircraft>) {
    let mut uf = UnionFind {
        parent: (0..tracklets.len()).collect(),
    };
    let mut aircraft: Vec<Aircraft> = tracklets
        .iter()
        .enumerate()
        .map(|(i, t)| Aircraft {
            identity: t.identity,
            members: vec![i],
        })
        .collect();
    for (_, ai, bi) in matches {
        let key = {
            let (a, b) = (tracklets[ai].radar, tracklets[bi].radar);
            (a.min(b), a.max(b))
        };
        let (ra, rb) = (uf.find(ai), uf.find(bi));
        if ra == rb {
            report.pairs.entry(key).or_default().matches += 1;
            continue;
        }
        let (x, y) = (&aircraft[ra], &aircraft[rb]);
        let identity = match (x.identity, y.identity) {
            (Some(p), Some(q)) if p != q => None,
            (p, q) => Some(p.or(q)),
        };
        let consistent = identity.is_some_and(|id| {
            let members: Vec<usize> = x.members.iter().chain(&y.members).copied().collect();
            joinable(base, tracklets, &members, id)
        });
        if !consistent {
            report.pairs.entry(key).or_default().ambiguous += 1;
            continue;
        }
        let mut joined = std::mem::take(&mut aircraft[rb].members);
        aircraft[ra].members.append(&mut joined);
        aircraft[ra].identity = identity.flatten();
        uf.parent[rb] = ra;
        report.pairs.entry(key).or_default().matches += 1;
    }

    (uf, aircraft)
}

/// The observations with the plots of every aircraft seen by more than one tracklet, and
/// the plots that continue an identified track.
fn with_aircraft(
    base: &Observations,
    tracklets: &[Tracklet],
    uf: &mut UnionFind,
    aircraft: &[Aircraft],
    continued: &[Vec<Continued>],
    report: &mut AssociationReport,
) -> Observations {
    let n = base.radars.len();
    let mut obs = base.clone();
    let mut added: Vec<Vec<(u32, PlotSample)>> = vec![Vec::new(); n];
    for (r, list) in continued.iter().enumerate() {
        // Joined on its own radar, as a station track number would: identity pairs.
        for &Continued { identity, plot } in list {
            added[r].push((identity, base.anonymous[r][plot].sample));
            report.assignment[r][plot] = Some(identity);
        }
    }
    for (root, plane) in aircraft.iter().enumerate() {
        if uf.find(root) != root || plane.members.len() < 2 {
            continue;
        }
        let id = plane.identity.unwrap_or_else(|| {
            let id = obs.next_target;
            obs.next_target += 1;
            id
        });
        for &m in &plane.members {
            let t = &tracklets[m];
            if t.identity.is_some() {
                continue;
            }
            obs.gated.insert((t.radar, id));
            for &i in &t.members {
                added[t.radar].push((id, base.anonymous[t.radar][i].sample));
                report.assignment[t.radar][i] = Some(id);
            }
        }
    }
    let mut paired = 0;
    for (r, extra) in added.into_iter().enumerate() {
        if extra.is_empty() {
            continue;
        }
        paired += extra.len();
        obs.radars[r] = merged(&obs.radars[r], extra);
    }
    obs.untargeted = base.untargeted - paired;
    obs
}

/// Whether tracklets can be one aircraft `identity` (`None`: without address): no radar
/// sees it twice at once.
fn joinable(
    base: &Observations,
    tracklets: &[Tracklet],
    members: &[usize],
    identity: Option<u32>,
) -> bool {
    for (k, &m) in members.iter().enumerate() {
        let t = &tracklets[m];
        if t.identity.is_some() {
            continue;
        }
        // Against the aircraft's own identified plots on the same radar.
        if let Some(id) = identity
            && let Some(range) = base.radars[t.radar].by_target.get(id)
        {
            let times = &base.radars[t.radar].times[range];
            if overlaps(t.span(), (times[0], times[times.len() - 1])) {
                return false;
            }
        }
        // Against its other tracklets on the same radar.
        for &o in &members[k + 1..] {
            let u = &tracklets[o];
            if u.identity.is_none() && u.radar == t.radar && overlaps(t.span(), u.span()) {
                return false;
            }
        }
    }
    true
}

/// A series with more (target, sample) pairs.
fn merged(series: &Series<PlotSample>, extra: Vec<(u32, PlotSample)>) -> Series<PlotSample> {
    let mut tagged: Vec<(u32, PlotSample)> = Vec::with_capacity(series.len() + extra.len());
    for (target, range) in series.by_target.iter() {
        tagged.extend(series.samples[range].iter().map(|s| (target, *s)));
    }
    tagged.extend(extra);
    Series::build(tagged, f64::NEG_INFINITY)
}
