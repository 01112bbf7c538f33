//! Time alignment: plots and reference positions grouped per radar and target, sorted
//! by time, and the rule that pairs a subject plot with the reference track at the same
//! instant (linear interpolation between the two bracketing samples, never across a gap
//! longer than `max_gap_s`; a sample at exactly the same time pairs directly), and the
//! [`buffer`] that holds the last window of data to align, against the network's
//! [`clock`].

pub mod associate;
pub mod buffer;
pub mod clock;

use rustc_hash::{FxHashMap as HashMap, FxHashSet as HashSet};
use std::ops::Range;

use nalgebra::Vector3;

use crate::domain::atmosphere::{Atmosphere, MeasuredAtmosphere};
use crate::domain::{Height, Mode3A, Plot, ReferencePoint, Shortfall};
use crate::network::Network;

/// A flight level takes the baro-geometric difference of the same aircraft's ADS-B
/// report at most this far away in time.
const BARO_OFFSET_MAX_GAP_S: f64 = 60.0;

/// One radar measurement as the estimator sees it.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PlotSample {
    pub time_s: f64,
    pub range_m: f64,
    pub azimuth_rad: f64,
    pub altitude_m: f64,
}

/// One reference (GPS/ADS-B) position.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ReferenceSample {
    pub time_s: f64,
    pub position: Vector3<f64>,
    pub sigma_m: f64,
}

/// Samples of one source, flat and grouped by target (each group sorted by time).
#[derive(Debug, Clone)]
pub struct Series<S> {
    pub samples: Vec<S>,
    /// The samples' times, in the same order (what alignment searches).
    pub times: Vec<f64>,
    pub by_target: Groups,
}

impl<S> Default for Series<S> {
    fn default() -> Self {
        Series {
            samples: Vec::new(),
            times: Vec::new(),
            by_target: Groups::default(),
        }
    }
}

/// Each target's range of samples, in ascending target order: whatever walks the
/// groups sees them in the same order on every run (no hash-seed dependence).
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Groups(Vec<(u32, Range<usize>)>);

impl Groups {
    pub fn get(&self, target: u32) -> Option<Range<usize>> {
        self.0
            .binary_search_by_key(&target, |(t, _)| *t)
            .ok()
            .map(|i| self.0[i].1.clone())
    }

    pub fn contains(&self, target: u32) -> bool {
        self.get(target).is_some()
    }

    /// (target, samples), ascending by target.
    pub fn iter(&self) -> impl Iterator<Item = (u32, Range<usize>)> + '_ {
        self.0.iter().map(|(t, r)| (*t, r.clone()))
    }

    pub fn len(&self) -> usize {
        self.0.len()
    }

    pub fn is_empty(&self) -> bool {
        self.0.is_empty()
    }

    /// The targets both hold, each once, ascending, with both ranges (a merge walk).
    pub fn common<'g>(
        &'g self,
        other: &'g Groups,
    ) -> impl Iterator<Item = (u32, Range<usize>, Range<usize>)> + 'g {
        let (mut i, mut j) = (0, 0);
        std::iter::from_fn(move || {
            while i < self.0.len() && j < other.0.len() {
                let (a, b) = (&self.0[i], &other.0[j]);
                match a.0.cmp(&b.0) {
                    std::cmp::Ordering::Less => i += 1,
                    std::cmp::Ordering::Greater => j += 1,
                    std::cmp::Ordering::Equal => {
                        i += 1;
                        j += 1;
                        return Some((a.0, a.1.clone(), b.1.clone()));
                    }
                }
            }
            None
        })
    }
}

pub trait Timed {
    fn time_s(&self) -> f64;
}
impl Timed for PlotSample {
    fn time_s(&self) -> f64 {
        self.time_s
    }
}
impl Timed for ReferenceSample {
    fn time_s(&self) -> f64 {
        self.time_s
    }
}

impl<S: Timed + Copy> Series<S> {
    /// Samples tagged with their target, those before `oldest_s` left out.
    pub(crate) fn build(mut tagged: Vec<(u32, S)>, oldest_s: f64) -> Series<S> {
        tagged.retain(|(_, s)| s.time_s() >= oldest_s);
        tagged.sort_by(|a, b| a.0.cmp(&b.0).then(a.1.time_s().total_cmp(&b.1.time_s())));
        let mut groups = Vec::new();
        let mut start = 0;
        for i in 1..=tagged.len() {
            if i == tagged.len() || tagged[i].0 != tagged[start].0 {
                groups.push((tagged[start].0, start..i));
                start = i;
            }
        }
        Series {
            times: tagged.iter().map(|(_, s)| s.time_s()).collect(),
            samples: tagged.into_iter().map(|(_, s)| s).collect(),
            by_target: Groups(groups),
        }
    }

    pub fn len(&self) -> usize {
        self.samples.len()
    }

    pub fn is_empty(&self) -> bool {
        self.samples.is_empty()
    }
}

/// A plot without an identity: what association pairs by position.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct AnonymousPlot {
    pub sample: PlotSample,
    pub mode3a: Option<Mode3A>,
    /// The station's track number.
    pub track: Option<u32>,
    /// Whether the plot carried a height (Mode C or 3-D); without one its altitude is 0.
    pub height_known: bool,
}

/// The engine's input: every radar's plots and the reference positions inside the window.
#[derive(Debug, Clone, Default)]
pub struct Observations {
    pub radars: Vec<Series<PlotSample>>,
    pub reference: Series<ReferenceSample>,
    /// Every target id in use is below this: association numbers the aircraft it
    /// finds from here on.
    pub next_target: u32,
    /// Target names by id, where the input named them (a buffer's recent view carries
    /// ids only: empty).
    pub names: Vec<Box<str>>,
    /// Plots without an identity that association has not paired.
    pub untargeted: usize,
    /// Per radar, the plots without an identity, sorted by time.
    pub anonymous: Vec<Vec<AnonymousPlot>>,
    /// The Mode 3/A codes each radar saw for each identified target.
    pub codes: HashMap<(usize, u32), Vec<Mode3A>>,
    /// (radar, target) whose plots were paired by association, not by identity.
    pub gated: HashSet<(usize, u32)>,
    /// Aircraft with reference positions below the configured quality in the window,
    /// by target id: not in `reference`, named by the run.
    pub below_quality: Vec<BelowQuality>,
}

/// One aircraft's reference positions that fell short of the configured quality.
#[derive(Debug, Clone, PartialEq)]
pub struct BelowQuality {
    pub target: u32,
    /// How many of its positions in the window fell short.
    pub reports: usize,
    /// The first indicator found short, at its lowest value.
    pub shortfall: Shortfall,
}

impl Observations {
    /// Everything within `window_s` of the data time, grouped for the engine.
    pub fn collect<'a>(
        network: &Network,
        plots: impl IntoIterator<Item = &'a Plot>,
        references: impl IntoIterator<Item = &'a ReferencePoint>,
        window_s: f64,
    ) -> Observations {
        let mut b = ObservationsBuilder::new(network.radars.len()).heights(network);
        plots.into_iter().for_each(|p| b.plot(p));
        references.into_iter().for_each(|r| b.reference(r));
        b.finish(window_s)
    }

    /// The observations of the first `n` radars only (the network without its primary
    /// channels, which follow every radar).
    pub fn first(&self, n: usize) -> Observations {
        let mut obs = self.clone();
        obs.radars.truncate(n);
        obs.anonymous.truncate(n);
        obs.codes.retain(|&(r, _), _| r < n);
        obs.gated.retain(|&(r, _)| r < n);
        obs.untargeted = obs.anonymous.iter().map(Vec::len).sum();
        obs
    }

    /// Whether association has anything to do.
    pub fn has_anonymous(&self) -> bool {
        self.anonymous.iter().any(|a| !a.is_empty())
    }
}

/// A plot whose height waits for the references: its radar, where it is (identified:
/// index into the radar's list; anonymous: into its anonymous list), its target and
/// pressure altitude.
#[derive(Debug, Clone, Copy)]
struct PendingHeight {
    radar: usize,
    index: usize,
    anonymous: bool,
    target: Option<u32>,
    pressure_m: f64,
}

/// Collects plots and references, then freezes them into [`Observations`].
#[derive(Debug, Default)]
pub struct ObservationsBuilder {
    radars: Vec<Vec<(u32, PlotSample)>>,
    reference: Vec<(u32, ReferenceSample)>,
    index: HashMap<Box<str>, u32>,
    /// Ids below this are taken (interned by the names seen, or by the buffer).
    next_target: u32,
    names: Vec<Box<str>>,
    anonymous: Vec<Vec<AnonymousPlot>>,
    /// (radar, station track number) → the identities its plots carried.
    track_ids: HashMap<(usize, u32), Vec<u32>>,
    codes: HashMap<(usize, u32), Vec<Mode3A>>,
    pending: Vec<PendingHeight>,
    /// Per target, ADS-B (time, geometric minus pressure altitude).
    baro: HashMap<u32, Vec<(f64, f64)>>,
    /// Every ADS-B (pressure altitude, geometric minus pressure): the day's atmosphere.
    baro_profile: Vec<(f64, f64)>,
    atmosphere: Atmosphere,
    wgs84: bool,
    /// Each radar's newest plot time.
    newest_s: Vec<f64>,
    /// Reference positions below quality: (target, time, what fell short).
    below_quality: Vec<(u32, f64, Shortfall)>,
}

impl ObservationsBuilder {
    pub fn new(n_radars: usize) -> Self {
        ObservationsBuilder {
            radars: vec![Vec::new(); n_radars],
            anonymous: vec![Vec::new(); n_radars],
            newest_s: vec![f64::NEG_INFINITY; n_radars],
            ..Default::default()
        }
    }

    /// The configuration's frame and atmosphere, for plots that report a flight level.
    pub fn heights(mut self, network: &Network) -> Self {
        self.atmosphere = network.atmosphere;
        self.wgs84 = network.frame == crate::geometry::Frame::Wgs84;
        self
    }

    /// Targets already interned to ids below `bound` (the buffer's): the builder is fed
    /// ids only ([`Self::stored_plot`], [`Self::stored_reference`]).
    pub fn interned(mut self, bound: u32) -> Self {
        self.next_target = self.next_target.max(bound);
        self
    }

    /// Room for `plots[r]` plots of each radar `r`: a builder fed a known set grows no
    /// list by doubling.
    pub fn reserve(&mut self, plots: &[usize]) {
        for (list, &n) in self.radars.iter_mut().zip(plots) {
            list.reserve_exact(n);
        }
    }

    fn intern(&mut self, name: &str) -> u32 {
        if let Some(&id) = self.index.get(name) {
            return id;
        }
        let id = self.next_target;
        self.next_target += 1;
        self.index.insert(name.into(), id);
        self.names.push(name.into());
        id
    }

    pub fn plot(&mut self, p: &Plot) {
        let target = p.target.as_deref().map(|t| self.intern(t));
        self.add_plot(
            p.radar.index(),
            PlotSample {
                time_s: p.time_s,
                range_m: p.range_m,
                azimuth_rad: p.azimuth_rad,
                altitude_m: 0.0,
            },
            p.height,
            target,
            p.mode3a,
            p.track,
        );
    }

    /// A plot from the buffer, its target already an id.
    pub fn stored_plot(&mut self, p: &buffer::StoredPlot) {
        self.add_plot(
            p.radar().index(),
            PlotSample {
                time_s: p.time_s(),
                range_m: p.range_m(),
                azimuth_rad: p.azimuth_rad(),
                altitude_m: 0.0,
            },
            p.height(),
            p.target(),
            p.mode3a(),
            p.track(),
        );
    }

    fn add_plot(
        &mut self,
        radar: usize,
        mut sample: PlotSample,
        height: Option<Height>,
        target: Option<u32>,
        mode3a: Option<Mode3A>,
        track: Option<u32>,
    ) {
        if let Some(n) = self.newest_s.get_mut(radar) {
            *n = n.max(sample.time_s);
        }
        sample.altitude_m = height.and_then(Height::geometric_m).unwrap_or(0.0);
        let p = (mode3a, track);
        let (index, anonymous) = match target {
            Some(id) => {
                if let Some(code) = p.0 {
                    let codes = self.codes.entry((radar, id)).or_default();
                    if !codes.contains(&code) {
                        codes.push(code);
                    }
                }
                if let Some(track) = p.1 {
                    let ids = self.track_ids.entry((radar, track)).or_default();
                    if !ids.contains(&id) {
                        ids.push(id);
                    }
                }
                self.radars[radar].push((id, sample));
                (self.radars[radar].len() - 1, false)
            }
            None => {
                self.anonymous[radar].push(AnonymousPlot {
                    sample,
                    mode3a,
                    track,
                    height_known: height.is_some(),
                });
                (self.anonymous[radar].len() - 1, true)
            }
        };
        if let Some(pressure_m) = height.and_then(Height::pressure_m) {
            self.pending.push(PendingHeight {
                radar,
                index,
                anonymous,
                target,
                pressure_m,
            });
        }
    }

    pub fn reference(&mut self, r: &ReferencePoint) {
        let id = self.intern(&r.target);
        self.add_reference(
            id,
            ReferenceSample {
                time_s: r.time_s,
                position: r.position,
                sigma_m: r.sigma_m,
            },
            r.baro_offset_m,
            r.shortfall,
        );
    }

    /// A reference from the buffer, its target already an id.
    pub fn stored_reference(&mut self, r: &buffer::StoredReference) {
        self.add_reference(
            r.target,
            ReferenceSample {
                time_s: r.time_s,
                position: r.position,
                sigma_m: r.sigma_m,
            },
            r.baro_offset_m,
            r.shortfall,
        );
    }

    fn add_reference(
        &mut self,
        id: u32,
        sample: ReferenceSample,
        baro_offset_m: Option<f64>,
        shortfall: Option<Shortfall>,
    ) {
        // Not believed, in position or height: only counted, to be named.
        if let Some(s) = shortfall {
            self.below_quality.push((id, sample.time_s, s));
            return;
        }
        if let Some(offset) = baro_offset_m {
            self.baro
                .entry(id)
                .or_default()
                .push((sample.time_s, offset));
            if self.wgs84 {
                let height = crate::geometry::ecef_to_geodetic(&sample.position).height_m;
                self.baro_profile.push((height - offset, offset));
            }
        }
        self.reference.push((id, sample));
    }

    /// Heights of the plots that reported pressure altitude: the same aircraft's ADS-B
    /// baro-geometric difference where there is one close in time, otherwise the day's
    /// atmosphere as the ADS-B aircraft measure it, otherwise the configured one.
    fn resolve_heights(&mut self) {
        for list in self.baro.values_mut() {
            list.sort_by(|a, b| a.0.total_cmp(&b.0));
        }
        let measured = MeasuredAtmosphere::fit(&self.baro_profile);
        for p in std::mem::take(&mut self.pending) {
            let time_s = if p.anonymous {
                self.anonymous[p.radar][p.index].sample.time_s
            } else {
                self.radars[p.radar][p.index].1.time_s
            };
            let offset = p
                .target
                .and_then(|t| self.baro.get(&t))
                .and_then(|list| nearest(list, time_s, BARO_OFFSET_MAX_GAP_S));
            let height = match (offset, measured) {
                (Some(offset), _) => p.pressure_m + offset,
                (None, Some(m)) => m.height_m(p.pressure_m),
                (None, None) => self.atmosphere.height_m(p.pressure_m),
            };
            if p.anonymous {
                self.anonymous[p.radar][p.index].sample.altitude_m = height;
            } else {
                self.radars[p.radar][p.index].1.altitude_m = height;
            }
        }
    }

    /// Keeps what lies within `window_s` of the data time (the radars' quorum, so one
    /// radar stamped ahead cannot shrink the others' window).
    pub fn finish(mut self, window_s: f64) -> Observations {
        self.resolve_heights();
        let oldest =
            clock::quorum_time(self.newest_s.clone()).map_or(f64::NEG_INFINITY, |t| t - window_s);
        // A plot without an address whose station track carried exactly one elsewhere
        // is that aircraft's: the station's tracker made the association.
        let mut anonymous = std::mem::take(&mut self.anonymous);
        for (radar, list) in anonymous.iter_mut().enumerate() {
            list.retain(|a| {
                let known = a
                    .track
                    .and_then(|t| self.track_ids.get(&(radar, t)))
                    .filter(|ids| ids.len() == 1)
                    .map(|ids| ids[0]);
                match known {
                    Some(id) => {
                        self.radars[radar].push((id, a.sample));
                        false
                    }
                    None => true,
                }
            });
            list.retain(|a| a.sample.time_s >= oldest);
            list.sort_by(|a, b| a.sample.time_s.total_cmp(&b.sample.time_s));
        }
        // Each radar's series sorted on its own, on every core (in radar order).
        let (radars, reference) = rayon::join(
            || {
                use rayon::prelude::*;
                self.radars
                    .into_par_iter()
                    .map(|r| Series::build(r, oldest))
                    .collect()
            },
            || Series::build(self.reference, oldest),
        );
        Observations {
            radars,
            reference,
            next_target: self.next_target,
            names: self.names,
            untargeted: anonymous.iter().map(Vec::len).sum(),
            anonymous,
            codes: self.codes,
            gated: HashSet::default(),
            below_quality: below_quality(&self.below_quality, oldest),
        }
    }
}

/// The positions below quality from `oldest` on, by aircraft (in id order).
fn below_quality(list: &[(u32, f64, Shortfall)], oldest: f64) -> Vec<BelowQuality> {
    let mut by_target: std::collections::BTreeMap<u32, BelowQuality> = Default::default();
    for &(target, _, s) in list.iter().filter(|(_, t, _)| *t >= oldest) {
        let b = by_target.entry(target).or_insert(BelowQuality {
            target,
            reports: 0,
            shortfall: s,
        });
        b.reports += 1;
        if s.indicator == b.shortfall.indicator && s.value < b.shortfall.value {
            b.shortfall.value = s.value;
        }
    }
    by_target.into_values().collect()
}

/// The value of the sample nearest to `t` within `max_gap_s`, of (time, value) sorted
/// by time.
fn nearest(list: &[(f64, f64)], t: f64, max_gap_s: f64) -> Option<f64> {
    let i = list.partition_point(|(ts, _)| *ts < t);
    [i.checked_sub(1), Some(i)]
        .into_iter()
        .flatten()
        .filter_map(|k| list.get(k))
        .filter(|(ts, _)| (ts - t).abs() <= max_gap_s)
        .min_by(|a, b| (a.0 - t).abs().total_cmp(&(b.0 - t).abs()))
        .map(|(_, v)| *v)
}

/// Where a subject plot meets the reference track: samples `k0`, `k1` (equal for a
/// direct pair) and the interpolation weight of `k1`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Segment {
    pub k0: usize,
    pub k1: usize,
    pub alpha: f64,
}

/// Aligns time `tau` (in the reference's reported time) against sorted `times`; indices
/// are relative to the slice.
pub fn align(times: &[f64], tau: f64, max_gap_s: f64) -> Option<Segment> {
    align_at(times, times.partition_point(|t| *t <= tau), tau, max_gap_s)
}

/// [`align`] for times that never decrease: each search starts where the last ended,
/// so aligning a whole track costs one walk over both, not a search per plot.
#[derive(Debug, Clone, Copy)]
pub struct Aligner<'t> {
    times: &'t [f64],
    next: usize,
}

impl<'t> Aligner<'t> {
    pub fn new(times: &'t [f64]) -> Self {
        Aligner { times, next: 0 }
    }

    /// `tau` at or after the previous call's.
    pub fn at(&mut self, tau: f64, max_gap_s: f64) -> Option<Segment> {
        while self.next < self.times.len() && self.times[self.next] <= tau {
            self.next += 1;
        }
        align_at(self.times, self.next, tau, max_gap_s)
    }
}

/// The alignment of `tau` given `idx`, the first sample after it.
fn align_at(times: &[f64], idx: usize, tau: f64, max_gap_s: f64) -> Option<Segment> {
    if idx == 0 {
        return None;
    }
    let k = idx - 1;
    if times[k] == tau {
        // Direct pair; keep a neighbour (when close) so the track velocity is known.
        if idx < times.len() && times[idx] - tau <= max_gap_s {
            return Some(Segment {
                k0: k,
                k1: idx,
                alpha: 0.0,
            });
        }
        if k > 0 && tau - times[k - 1] <= max_gap_s {
            return Some(Segment {
                k0: k - 1,
                k1: k,
                alpha: 1.0,
            });
        }
        return Some(Segment {
            k0: k,
            k1: k,
            alpha: 0.0,
        });
    }
    if idx == times.len() || times[idx] - times[k] > max_gap_s {
        return None;
    }
    Some(Segment {
        k0: k,
        k1: idx,
        alpha: (tau - times[k]) / (times[idx] - times[k]),
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn interpolates_inside_gaps_only() {
        let t = [0.0, 4.0, 8.0, 30.0];
        assert_eq!(
            align(&t, 1.0, 12.0),
            Some(Segment {
                k0: 0,
                k1: 1,
                alpha: 0.25
            })
        );
        assert_eq!(align(&t, -1.0, 12.0), None);
        assert_eq!(align(&t, 10.0, 12.0), None, "gap of 22 s is too long");
        assert_eq!(align(&t, 31.0, 12.0), None);
    }

    #[test]
    fn the_aligner_walks_to_what_align_finds() {
        let t = [0.0, 4.0, 8.0, 30.0, 31.0];
        let mut walk = Aligner::new(&t);
        for tau in [-1.0, 0.0, 1.0, 4.0, 4.0, 9.0, 10.0, 30.0, 30.5, 31.0, 40.0] {
            assert_eq!(walk.at(tau, 12.0), align(&t, tau, 12.0), "{tau}");
        }
    }

    #[test]
    fn exact_time_pairs_directly() {
        let t = [0.0, 4.0, 8.0];
        assert_eq!(
            align(&t, 4.0, 12.0),
            Some(Segment {
                k0: 1,
                k1: 2,
                alpha: 0.0
            })
        );
        assert_eq!(
            align(&t, 8.0, 12.0),
            Some(Segment {
                k0: 1,
                k1: 2,
                alpha: 1.0
            })
        );
        assert_eq!(
            align(&[5.0], 5.0, 12.0),
            Some(Segment {
                k0: 0,
                k1: 0,
                alpha: 0.0
            })
        );
    }

    #[test]
    fn builder_sorts_out_of_order_input_and_applies_window() {
        let mut b = ObservationsBuilder::new(1);
        for t in [50.0, 10.0, 30.0, 1000.0] {
            b.plot(&Plot {
                radar: crate::domain::RadarIdx(0),
                time_s: t,
                range_m: 1.0,
                azimuth_rad: 0.0,
                target: Some("x".into()),
                height: None,
                mode3a: None,
                track: None,
                detection: None,
            });
        }
        let o = b.finish(975.0);
        let r = &o.radars[0];
        let times = &r.times[r.by_target.get(0).unwrap()];
        assert_eq!(times, [30.0, 50.0, 1000.0]);
    }
}
