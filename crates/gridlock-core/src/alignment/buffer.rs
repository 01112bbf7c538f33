//! The time-alignment buffer: the last `window_s` (data time, from the network's
//! [`super::clock::DataClock`]) of plots and reference positions, bounded by a plot cap
//! with the oldest evicted first, counted.
//!
//! Plots are kept as 48-byte [`StoredPlot`]s, their target interned to an integer, in
//! sealed chunks behind `Arc`: a [`Snapshot`] shares the chunks instead of copying the
//! plots (only the open chunk is copied), so a registration over the whole window
//! costs no second copy of it.

use std::collections::VecDeque;

use rustc_hash::FxHashMap as HashMap;
use std::sync::Arc;

use nalgebra::Vector3;

use super::{Observations, ObservationsBuilder};
use crate::domain::{Height, Mode3A, Plot, RadarIdx, ReferencePoint, Shortfall};
use crate::network::Network;

/// Plots (or references) per sealed chunk: 192 KiB of plots.
const CHUNK: usize = 4096;
const NONE_U32: u32 = u32::MAX;
const NONE_U16: u16 = u16::MAX;
const PRESSURE: u8 = 1;
const HAS_TRACK: u8 = 2;

/// A plot as the buffer keeps it: 48 bytes, the target an interned id.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct StoredPlot {
    time_s: f64,
    range_m: f64,
    azimuth_rad: f64,
    /// NaN without a height.
    height_m: f64,
    target: u32,
    track: u32,
    radar: u16,
    mode3a: u16,
    flags: u8,
}

impl StoredPlot {
    fn new(p: &Plot, target: Option<u32>) -> StoredPlot {
        let (height_m, pressure) = match p.height {
            Some(Height::Geometric(h)) => (h, false),
            Some(Height::Pressure(h)) => (h, true),
            None => (f64::NAN, false),
        };
        StoredPlot {
            time_s: p.time_s,
            range_m: p.range_m,
            azimuth_rad: p.azimuth_rad,
            height_m,
            target: target.unwrap_or(NONE_U32),
            track: p.track.unwrap_or(0),
            // The configuration holds at most u16::MAX radars.
            radar: p.radar.index() as u16,
            mode3a: p.mode3a.map_or(NONE_U16, Mode3A::code),
            flags: (u8::from(pressure) * PRESSURE) | (u8::from(p.track.is_some()) * HAS_TRACK),
        }
    }

    pub fn time_s(&self) -> f64 {
        self.time_s
    }

    pub fn radar(&self) -> RadarIdx {
        RadarIdx(usize::from(self.radar))
    }

    pub fn target(&self) -> Option<u32> {
        (self.target != NONE_U32).then_some(self.target)
    }

    pub fn height(&self) -> Option<Height> {
        match (self.height_m.is_nan(), self.flags & PRESSURE != 0) {
            (true, _) => None,
            (false, true) => Some(Height::Pressure(self.height_m)),
            (false, false) => Some(Height::Geometric(self.height_m)),
        }
    }

    pub fn mode3a(&self) -> Option<Mode3A> {
        (self.mode3a != NONE_U16)
            .then(|| Mode3A::new(self.mode3a))
            .flatten()
    }

    pub fn track(&self) -> Option<u32> {
        (self.flags & HAS_TRACK != 0).then_some(self.track)
    }

    pub fn range_m(&self) -> f64 {
        self.range_m
    }

    pub fn azimuth_rad(&self) -> f64 {
        self.azimuth_rad
    }
}

/// A reference position as the buffer keeps it, its target interned.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct StoredReference {
    pub time_s: f64,
    pub position: Vector3<f64>,
    pub sigma_m: f64,
    pub baro_offset_m: Option<f64>,
    pub target: u32,
    pub shortfall: Option<Shortfall>,
}

/// Target names to ids and back, each id counted by the plots and references that
/// hold it; an id no buffered item holds is freed and reused. A snapshot never sees a
/// reused id change meaning: every item with the old meaning left the buffer before.
#[derive(Debug, Default)]
struct Interner {
    ids: HashMap<Box<str>, u32>,
    names: Vec<Box<str>>,
    counts: Vec<u32>,
    free: Vec<u32>,
}

impl Interner {
    fn acquire(&mut self, name: &str) -> u32 {
        let id = match self.ids.get(name) {
            Some(&id) => id,
            None => {
                let id = match self.free.pop() {
                    Some(id) => {
                        self.names[id as usize] = name.into();
                        id
                    }
                    None => {
                        self.names.push(name.into());
                        self.counts.push(0);
                        (self.names.len() - 1) as u32
                    }
                };
                self.ids.insert(name.into(), id);
                id
            }
        };
        self.counts[id as usize] += 1;
        id
    }

    fn release(&mut self, id: u32) {
        let count = &mut self.counts[id as usize];
        *count -= 1;
        if *count == 0 {
            let name = std::mem::take(&mut self.names[id as usize]);
            self.ids.remove(&name);
            self.free.push(id);
        }
    }

    /// Ids in use are below this.
    fn bound(&self) -> u32 {
        self.names.len() as u32
    }
}

/// A queue of `T` in sealed, shared chunks and one open chunk; the front is
/// `start` items into the first chunk.
#[derive(Debug)]
struct Chunks<T> {
    sealed: VecDeque<Arc<[T]>>,
    open: Vec<T>,
    start: usize,
    len: usize,
}

impl<T: Copy> Chunks<T> {
    fn new() -> Self {
        Chunks {
            sealed: VecDeque::new(),
            open: Vec::new(),
            start: 0,
            len: 0,
        }
    }

    fn push(&mut self, item: T) {
        if self.open.capacity() == 0 {
            self.open.reserve_exact(CHUNK);
        }
        self.open.push(item);
        self.len += 1;
        if self.open.len() == CHUNK {
            self.sealed
                .push_back(Arc::from(std::mem::take(&mut self.open)));
        }
    }

    fn front(&self) -> Option<&T> {
        if self.len == 0 {
            return None;
        }
        match self.sealed.front() {
            Some(c) => c.get(self.start),
            None => self.open.get(self.start),
        }
    }

    fn pop_front(&mut self) -> Option<T> {
        let item = *self.front()?;
        self.start += 1;
        self.len -= 1;
        if !self.sealed.is_empty() && self.start == CHUNK {
            self.sealed.pop_front();
            self.start = 0;
        } else if self.sealed.is_empty() && self.start == self.open.len() {
            self.open.clear();
            self.start = 0;
        }
        Some(item)
    }

    fn shared(&self) -> Shared<T> {
        let mut chunks: Vec<Arc<[T]>> = self.sealed.iter().cloned().collect();
        if !self.open.is_empty() {
            chunks.push(Arc::from(self.open.as_slice()));
        }
        Shared {
            chunks,
            start: self.start,
        }
    }
}

/// A frozen view of a [`Chunks`]: the chunks shared, the open one copied.
#[derive(Debug, Clone)]
struct Shared<T> {
    chunks: Vec<Arc<[T]>>,
    start: usize,
}

impl<T> Shared<T> {
    fn iter(&self) -> impl DoubleEndedIterator<Item = &T> {
        self.chunks
            .iter()
            .enumerate()
            .flat_map(move |(i, c)| c[if i == 0 { self.start } else { 0 }..].iter())
    }

    fn len(&self) -> usize {
        self.chunks.iter().map(|c| c.len()).sum::<usize>() - self.start
    }
}

pub struct Buffer {
    window_s: f64,
    max_plots: usize,
    plots: Chunks<StoredPlot>,
    references: Chunks<StoredReference>,
    targets: Interner,
    newest_s: f64,
    /// Plots dropped because the cap was reached.
    pub evicted_cap: u64,
    /// Plots dropped because they left the window.
    pub evicted_window: u64,
}

/// A frozen view to register on, outside the consumer: shares the buffer's sealed
/// chunks.
pub struct Snapshot {
    plots: Shared<StoredPlot>,
    references: Shared<StoredReference>,
    /// Only plots from this time on (a recent view).
    from_s: f64,
    target_bound: u32,
    /// Target names by id (what a run names an excluded aircraft by); empty in a recent
    /// view, which names nothing.
    names: Vec<Box<str>>,
    newest_s: f64,
    window_s: f64,
}

impl Snapshot {
    pub fn observations(&self, network: &Network) -> Observations {
        let mut b = ObservationsBuilder::new(network.radars.len())
            .heights(network)
            .interned(self.target_bound);
        let mut per_radar = vec![0; network.radars.len()];
        for p in self.plots.iter().filter(|p| p.time_s >= self.from_s) {
            if let Some(n) = per_radar.get_mut(usize::from(p.radar)) {
                *n += 1;
            }
        }
        b.reserve(&per_radar);
        for p in self.plots.iter().filter(|p| p.time_s >= self.from_s) {
            b.stored_plot(p);
        }
        for r in self.references.iter() {
            b.stored_reference(r);
        }
        let mut obs = b.finish(self.window_s);
        obs.names.clone_from(&self.names);
        obs
    }

    pub fn newest_time(&self) -> Option<f64> {
        self.newest_s.is_finite().then_some(self.newest_s)
    }

    pub fn plots(&self) -> usize {
        self.plots.len()
    }
}

impl Buffer {
    pub fn new(network: &Network) -> Buffer {
        Buffer {
            window_s: network.registration.window_s,
            max_plots: network.registration.buffer_max_plots,
            plots: Chunks::new(),
            references: Chunks::new(),
            targets: Interner::default(),
            newest_s: f64::NEG_INFINITY,
            evicted_cap: 0,
            evicted_window: 0,
        }
    }

    /// Takes a reloaded configuration's window and cap (applied from the next push on).
    pub fn retune(&mut self, network: &Network) {
        self.window_s = network.registration.window_s;
        self.max_plots = network.registration.buffer_max_plots;
    }

    pub fn data_time(&self) -> Option<f64> {
        self.newest_s.is_finite().then_some(self.newest_s)
    }

    pub fn len(&self) -> usize {
        self.plots.len
    }

    pub fn is_empty(&self) -> bool {
        self.plots.len == 0
    }

    pub fn reference_len(&self) -> usize {
        self.references.len
    }

    /// Takes plots (after [`Buffer::advance`] to their data time); plots already outside
    /// the window are dropped at once, counted.
    pub fn push_plots(&mut self, plots: Vec<Plot>) {
        for p in plots {
            if self.is_stale(p.time_s) {
                self.evicted_window += 1;
            } else {
                let target = p.target.as_deref().map(|t| self.targets.acquire(t));
                self.plots.push(StoredPlot::new(&p, target));
            }
        }
        self.evict();
    }

    pub fn push_references(&mut self, refs: Vec<ReferencePoint>) {
        for r in refs {
            let target = self.targets.acquire(&r.target);
            self.references.push(StoredReference {
                time_s: r.time_s,
                position: r.position,
                sigma_m: r.sigma_m,
                baro_offset_m: r.baro_offset_m,
                target,
                shortfall: r.shortfall,
            });
        }
        self.evict();
    }

    /// Moves the data time to the network clock's `now_s`; it never goes back.
    pub fn advance(&mut self, now_s: Option<f64>) {
        if let Some(t) = now_s {
            self.newest_s = self.newest_s.max(t);
        }
    }

    /// Whether a plot at `time_s` would leave the window at once.
    pub fn is_stale(&self, time_s: f64) -> bool {
        time_s < self.newest_s - self.window_s
    }

    fn pop_plot(&mut self) {
        if let Some(target) = self.plots.pop_front().and_then(|p| p.target()) {
            self.targets.release(target);
        }
    }

    /// Arrival order is close to time order, so the front holds the oldest.
    fn evict(&mut self) {
        let oldest = self.newest_s - self.window_s;
        while self.plots.len > self.max_plots {
            self.pop_plot();
            self.evicted_cap += 1;
        }
        while self.plots.front().is_some_and(|p| p.time_s < oldest) {
            self.pop_plot();
            self.evicted_window += 1;
        }
        while self.references.len > self.max_plots
            || self.references.front().is_some_and(|r| r.time_s < oldest)
        {
            if let Some(r) = self.references.pop_front() {
                self.targets.release(r.target);
            }
        }
    }

    /// Only the plots within `span_s` of the newest (for live quality figures).
    pub fn recent_snapshot(&self, span_s: f64) -> Snapshot {
        let from_s = self.newest_s - span_s;
        // The chunks that hold plots of the span: the newest, back to the first older.
        let shared = self.plots.shared();
        let mut keep = 0;
        for c in shared.chunks.iter().rev() {
            keep += 1;
            if c.first().is_some_and(|p| p.time_s < from_s) {
                break;
            }
        }
        let skip = shared.chunks.len() - keep;
        let plots = Shared {
            start: if skip == 0 { shared.start } else { 0 },
            chunks: shared.chunks[skip..].to_vec(),
        };
        Snapshot {
            plots,
            references: Shared {
                chunks: Vec::new(),
                start: 0,
            },
            from_s,
            target_bound: self.targets.bound(),
            names: Vec::new(),
            newest_s: self.newest_s,
            window_s: span_s,
        }
    }

    pub fn snapshot(&self) -> Snapshot {
        Snapshot {
            plots: self.plots.shared(),
            references: self.references.shared(),
            from_s: f64::NEG_INFINITY,
            target_bound: self.targets.bound(),
            names: self.targets.names.clone(),
            newest_s: self.newest_s,
            window_s: self.window_s,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn plot(t: f64, target: &str) -> Plot {
        Plot {
            radar: RadarIdx(1),
            time_s: t,
            range_m: 1000.0 + t,
            azimuth_rad: 0.5,
            target: Some(target.into()),
            height: Some(Height::Pressure(3000.0)),
            mode3a: Mode3A::new(0o1234),
            track: Some(7),
            detection: None,
        }
    }

    #[test]
    fn a_stored_plot_is_48_bytes_and_keeps_every_field() {
        assert_eq!(std::mem::size_of::<StoredPlot>(), 48);
        let p = plot(5.0, "abc");
        let s = StoredPlot::new(&p, Some(3));
        assert_eq!(
            (s.radar(), s.time_s(), s.range_m(), s.azimuth_rad()),
            (p.radar, p.time_s, p.range_m, p.azimuth_rad)
        );
        assert_eq!(
            (s.height(), s.mode3a(), s.track()),
            (p.height, p.mode3a, p.track)
        );
        assert_eq!(s.target(), Some(3));
        let bare = Plot {
            target: None,
            height: None,
            mode3a: None,
            track: None,
            ..p
        };
        let s = StoredPlot::new(&bare, None);
        assert_eq!(
            (s.target(), s.height(), s.mode3a(), s.track()),
            (None, None, None, None)
        );
    }

    #[test]
    fn chunks_evict_from_the_front_and_snapshots_share_what_is_sealed() {
        let network = crate::network::test_network(
            &["A", "B"],
            crate::network::RegistrationConfig {
                window_s: 100000.0,
                buffer_max_plots: 10000,
                ..Default::default()
            },
        );
        let mut b = Buffer::new(&network);
        b.advance(Some(3.0 * CHUNK as f64));
        let n = 3 * CHUNK + 17;
        b.push_plots(
            (0..n)
                .map(|i| plot(i as f64, &format!("t{}", i % 5)))
                .collect(),
        );
        assert_eq!(b.len(), n.min(10_000));
        assert_eq!(b.evicted_cap as usize, n - 10_000);
        let snap = b.snapshot();
        assert_eq!(snap.plots(), 10_000);
        let times: Vec<f64> = snap.plots.iter().map(|p| p.time_s).collect();
        assert_eq!(times.first(), Some(&((n - 10_000) as f64)));
        assert!(times.windows(2).all(|w| w[1] == w[0] + 1.0));
        // Two full chunks are shared, not copied.
        assert!(Arc::ptr_eq(&snap.plots.chunks[0], &b.plots.sealed[0]));
        let recent = b.recent_snapshot(10.0);
        assert!(recent.plots.chunks.len() <= 2);
        let obs = recent.observations(&network);
        assert_eq!(obs.radars[1].len(), 11);
    }

    #[test]
    fn an_id_is_freed_with_its_last_plot_and_reused() {
        let mut i = Interner::default();
        let a = i.acquire("a");
        assert_eq!(i.acquire("a"), a);
        i.release(a);
        i.release(a);
        let b = i.acquire("b");
        assert_eq!(b, a, "reused");
        assert_eq!(i.ids.len(), 1);
        assert_eq!(i.acquire("c"), 1);
    }
}
