//! Step 1 of association: each radar's plots as tracklets (identified tracks, station
//! track numbers, chains), and the plots that continue an identified track.

use std::collections::BTreeMap;

use nalgebra::{Matrix2, Matrix3, Vector3};

use super::gate::MIN_COMMON;
use crate::alignment::{Observations, PlotSample, align};
use crate::domain::{BiasVector, Mode3A};
use crate::geometry::east_north_projection;
use crate::network::Network;

/// What association knows of a radar's corrections: the bias in force and the 1σ
/// uncertainty it leaves on a corrected position.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Prior {
    pub bias: BiasVector,
    pub sigma_m: f64,
}

/// Fastest aircraft, for chaining plots without a track number.
const MAX_SPEED_MPS: f64 = 350.0;
/// The height two plots of one aircraft may differ by: the plots' own error, and the
/// fastest climb or descent (6 000 ft/min).
const MAX_CLIMB_M: f64 = 100.0;
const MAX_CLIMB_MPS: f64 = 30.0;
/// Largest acceleration between two scans of a chained tracklet.
const MAX_ACCELERATION_MPS2: f64 = 10.0;
/// The gate of a plot continuing an identified track: χ² with 2 degrees of freedom,
/// 99.9 %.
const CONTINUE_CHI2: f64 = 13.82;

/// One radar's track of one aircraft, corrected.
#[derive(Debug, Clone)]
pub(super) struct Tracklet {
    pub(super) radar: usize,
    /// The address of an identified track.
    pub(super) identity: Option<u32>,
    /// For a tracklet without address: indices into the radar's anonymous plots.
    pub(super) members: Vec<usize>,
    pub(super) times: Vec<f64>,
    pub(super) positions: Vec<Vector3<f64>>,
    pub(super) covariances: Vec<Matrix3<f64>>,
    pub(super) codes: Vec<Mode3A>,
    /// Chained plot to plot (no track number): one aircraft's track may come in pieces.
    pub(super) chained: bool,
}

impl Tracklet {
    pub(super) fn span(&self) -> (f64, f64) {
        (self.times[0], self.times[self.times.len() - 1])
    }

    pub(super) fn codes_agree(&self, other: &Tracklet) -> bool {
        self.codes.is_empty()
            || other.codes.is_empty()
            || self.codes.iter().any(|c| other.codes.contains(c))
    }
}

pub(super) struct Locator<'a> {
    pub(super) network: &'a Network,
    pub(super) priors: &'a [Prior],
}

impl Locator<'_> {
    pub(super) fn locate(
        &self,
        radar: usize,
        p: &PlotSample,
    ) -> Option<(Vector3<f64>, Matrix3<f64>)> {
        let rc = &self.network.radars[radar];
        let l = rc.site.locate(
            &self.priors[radar].bias,
            p.range_m,
            p.azimuth_rad,
            p.altitude_m,
        )?;
        Some((
            l.position,
            l.covariance(rc.range_sigma_m, rc.azimuth_sigma_rad),
        ))
    }

    pub(super) fn tracklet(
        &self,
        radar: usize,
        identity: Option<u32>,
        members: Vec<usize>,
        samples: &[PlotSample],
        codes: Vec<Mode3A>,
    ) -> Option<Tracklet> {
        let mut t = Tracklet {
            radar,
            identity,
            members: Vec::new(),
            times: Vec::new(),
            positions: Vec::new(),
            covariances: Vec::new(),
            codes,
            chained: false,
        };
        for (k, s) in samples.iter().enumerate() {
            if let Some((p, c)) = self.locate(radar, s) {
                if identity.is_none() {
                    t.members.push(members[k]);
                }
                t.times.push(s.time_s);
                t.positions.push(p);
                t.covariances.push(c);
            }
        }
        (t.times.len() >= MIN_COMMON).then_some(t)
    }
}

/// A radar's plots without an address as tracklets.
pub(super) fn anonymous_tracklets(
    obs: &Observations,
    radar: usize,
    locator: &Locator,
    identified: &[Tracklet],
    max_gap_s: f64,
) -> (Vec<Tracklet>, Vec<Continued>) {
    let plots = &obs.anonymous[radar];
    let mut groups: Vec<Vec<usize>> = Vec::new();
    // By station track number; a number reused after a long silence is a new track.
    let split_gap = (4.0 * max_gap_s).max(60.0);
    let mut by_track: BTreeMap<u32, Vec<usize>> = BTreeMap::new();
    let mut untracked = Vec::new();
    for (i, p) in plots.iter().enumerate() {
        match p.track {
            Some(t) => by_track.entry(t).or_default().push(i),
            None => untracked.push(i),
        }
    }
    for members in by_track.into_values() {
        let mut current: Vec<usize> = Vec::new();
        for i in members {
            if let Some(&last) = current.last()
                && plots[i].sample.time_s - plots[last].sample.time_s > split_gap
            {
                groups.push(std::mem::take(&mut current));
            }
            current.push(i);
        }
        groups.push(current);
    }
    let (chained, continued) = chain(obs, radar, &untracked, locator, identified, max_gap_s);
    let by_number = groups.len();
    groups.extend(chained);
    let tracklets = groups
        .into_iter()
        .enumerate()
        .filter_map(|(k, members)| {
            let samples: Vec<PlotSample> = members.iter().map(|&i| plots[i].sample).collect();
            let mut codes: Vec<Mode3A> = members.iter().filter_map(|&i| plots[i].mode3a).collect();
            codes.sort();
            codes.dedup();
            let mut t = locator.tracklet(radar, None, members, &samples, codes)?;
            t.chained = k >= by_number;
            Some(t)
        })
        .collect();
    (tracklets, continued)
}

/// Chains plots without a track number: each joins the one open chain whose prediction
/// it falls near, or starts its own when there is none or more than one.
fn chain(
    obs: &Observations,
    radar: usize,
    untracked: &[usize],
    locator: &Locator,
    identified: &[Tracklet],
    max_gap_s: f64,
) -> (Vec<Vec<usize>>, Vec<Continued>) {
    let plots = &obs.anonymous[radar];
    let mut chains: Vec<Chain> = Vec::new();
    let mut continued = Vec::new();
    // Each identified track's scan: the median time between its plots.
    let scans_s: Vec<f64> = identified
        .iter()
        .map(|t| {
            let mut dt: Vec<f64> = t.times.windows(2).map(|w| w[1] - w[0]).collect();
            dt.sort_by(f64::total_cmp);
            dt.get(dt.len() / 2).copied().unwrap_or(f64::INFINITY)
        })
        .collect();
    for &i in untracked {
        let s = &plots[i].sample;
        let Some((p, cov)) = locator.locate(radar, s) else {
            continue;
        };
        // One plot's position sigma (both axes), for the prediction's gate.
        let sigma = cov.trace().sqrt();
        let e = east_north_projection(locator.network.frame, &p);
        let inside = chains
            .iter()
            .enumerate()
            .filter(|(_, c)| c.open)
            .filter_map(
                |(
                    k,
                    Chain {
                        track,
                        code,
                        last_altitude_m,
                        ..
                    },
                )| {
                    // Two codes on one chain are two aircraft; a plot without one (primary
                    // only) may continue any chain.
                    if matches!((code, plots[i].mode3a), (Some(c), Some(m)) if *c != m) {
                        return None;
                    }
                    let &(t1, p1) = track.last()?;
                    let dt = s.time_s - t1;
                    // Two plots of one aircraft come a scan apart, not within one sweep.
                    if !(0.5..=max_gap_s).contains(&dt) {
                        return None;
                    }
                    // Nor 300 m apart in height a scan later (a holding stack).
                    if last_altitude_m.is_some_and(|h0_m| {
                        plots[i].height_known
                            && (s.altitude_m - h0_m).abs() > MAX_CLIMB_M + MAX_CLIMB_MPS * dt
                    }) {
                        return None;
                    }
                    let (predicted, reach) = match track.len() {
                        1 => (p1, MAX_SPEED_MPS * dt + 3.0 * sigma * 2f64.sqrt()),
                        n => {
                            let (t0, p0) = track[n - 2];
                            let v = (p1 - p0) / (t1 - t0);
                            // p₁ + (p₁ − p₀)·r extrapolates both plots' noise, r = dt / (t₁ − t₀).
                            let r = dt / (t1 - t0);
                            let spread = (1.0 + (1.0 + r).powi(2) + r * r).sqrt();
                            (
                                p1 + v * dt,
                                0.5 * MAX_ACCELERATION_MPS2 * dt * dt + 3.0 * sigma * spread,
                            )
                        }
                    };
                    let d = (e * (p - predicted)).norm();
                    (d <= reach).then_some(Near::Chain(k))
                },
            );
        let tracks = identified.iter().zip(&scans_s).filter_map(|(t, &scan_s)| {
            // The plot is missing from its track: the gap around it is two scans. A track
            // with a plot in this scan is another aircraft (a stack, a formation).
            let seg = align(&t.times, s.time_s, 2.0 * max_gap_s)?;
            if t.times[seg.k1] - t.times[seg.k0] < 1.5 * scan_s {
                return None;
            }
            if plots[i]
                .mode3a
                .is_some_and(|m| !t.codes.is_empty() && !t.codes.contains(&m))
            {
                return None;
            }
            let a = seg.alpha;
            let between = t.positions[seg.k0] * (1.0 - a) + t.positions[seg.k1] * a;
            let c_between =
                t.covariances[seg.k0] * (1.0 - a).powi(2) + t.covariances[seg.k1] * a.powi(2);
            // Interpolation misses a manoeuvre by at most a·g²/8 over a gap g: taken as a
            // 3σ bound in every direction.
            let gap = t.times[seg.k1] - t.times[seg.k0];
            let manoeuvre_m = MAX_ACCELERATION_MPS2 * gap * gap / 8.0 / 3.0;
            let c =
                e * (cov + c_between) * e.transpose() + Matrix2::identity() * manoeuvre_m.powi(2);
            let d = e * (p - between);
            (d.dot(&(c.try_inverse()? * d)) <= CONTINUE_CHI2).then_some(Near::Track(t.identity?))
        });
        let inside: Vec<Near> = inside.chain(tracks).collect();
        match inside.as_slice() {
            &[Near::Track(identity)] => continued.push(Continued { identity, plot: i }),
            &[Near::Chain(k)] => {
                chains[k].members.push(i);
                chains[k].track.push((s.time_s, p));
                chains[k].code = chains[k].code.or(plots[i].mode3a);
                if plots[i].height_known {
                    chains[k].last_altitude_m = Some(s.altitude_m);
                }
            }
            ambiguous => {
                // A single plot predicts nothing: left open, it would make every later
                // plot of its aircraft ambiguous again, scan after scan.
                for near in ambiguous {
                    if let &Near::Chain(k) = near {
                        chains[k].open &= chains[k].track.len() > 1;
                    }
                }
                chains.push(Chain {
                    members: vec![i],
                    track: vec![(s.time_s, p)],
                    code: plots[i].mode3a,
                    last_altitude_m: plots[i].height_known.then_some(s.altitude_m),
                    open: true,
                });
            }
        }
    }
    (chains.into_iter().map(|c| c.members).collect(), continued)
}

/// What a plot without address falls near: an open chain, or an identified track.
enum Near {
    Chain(usize),
    Track(u32),
}

/// A plot without address (its index on the radar) that continues an identified track:
/// a primary plot of a Mode S aircraft.
#[derive(Debug, Clone, Copy)]
pub(super) struct Continued {
    pub(super) identity: u32,
    pub(super) plot: usize,
}

/// Every identified track of a radar as a tracklet.
pub(super) fn identified_tracklets(
    obs: &Observations,
    radar: usize,
    locator: &Locator,
) -> Vec<Tracklet> {
    let series = &obs.radars[radar];
    series
        .by_target
        .iter()
        .filter_map(|(id, range)| {
            let codes = obs.codes.get(&(radar, id)).cloned().unwrap_or_default();
            locator.tracklet(radar, Some(id), Vec::new(), &series.samples[range], codes)
        })
        .collect()
}

/// A chain being built: its plots, their times and positions, its Mode 3/A code.
struct Chain {
    members: Vec<usize>,
    track: Vec<(f64, Vector3<f64>)>,
    code: Option<Mode3A>,
    /// The height of its latest plot that had one.
    last_altitude_m: Option<f64>,
    /// Whether a plot may still join it.
    open: bool,
}
