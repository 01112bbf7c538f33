//! Copies of the same plot or reference position: a feed that reaches the service twice
//! (two paths, a replay, a station sending its output to two of our listeners) must
//! count once, or its radar's pairs count twice and its sigmas come out too small.
//!
//! A plot is a copy of one already taken when it is from the same radar, within the
//! resolution of a plot report of it in time, range and azimuth (two ASTERIX LSBs: a
//! copy through CAT048 and one through JSON differ by their rounding), and no identity
//! says otherwise. No radar reports two plots that close: its resolution cell is far
//! larger. A reference is a copy when it is of the same aircraft within the time
//! tolerance (ADS-B reports twice a second at most). Copies are looked for among what
//! the buffer can hold: the last window of data time, at most the buffer's plot cap.

use std::collections::VecDeque;

use rustc_hash::FxHashMap as HashMap;

use crate::domain::{Plot, ReferencePoint};

/// Times closer than this are one instant (CAT048's time LSB is 1/128 s).
pub(crate) const TIME_TOLERANCE_S: f64 = 0.05;
/// Two of CAT048's range LSBs (1/256 NM).
pub(crate) const RANGE_TOLERANCE_M: f64 = 14.5;
/// Two of CAT048's azimuth LSBs (2⁻¹⁶ of a turn).
pub(crate) const AZIMUTH_TOLERANCE_RAD: f64 = 2.0 * std::f64::consts::TAU / 65_536.0;
/// Width of a time bucket of the index (a busy radar puts some tens of plots in one).
const BUCKET_S: f64 = 0.25;

/// Reference positions are kept under this source index (after every radar's).
const REFERENCES: usize = usize::MAX;

/// What is kept of a plot taken: 24 bytes (single precision is millimetres here).
#[derive(Debug, Clone, Copy)]
struct Seen {
    time_s: f64,
    range_m: f32,
    azimuth_rad: f32,
    /// A hash of the identity (target, Mode 3/A), 0 without one.
    identity: u32,
}

/// What was taken over the last `horizon_s` of data time (at most `max_entries`), by
/// source and time bucket.
#[derive(Debug)]
pub(crate) struct Duplicates {
    buckets: HashMap<(usize, i64), Vec<Seen>>,
    /// Buckets in the order they were first filled: the oldest are forgotten first.
    order: VecDeque<(usize, i64)>,
    entries: usize,
    newest_s: f64,
    horizon_s: f64,
    max_entries: usize,
}

fn bucket(time_s: f64) -> i64 {
    (time_s / BUCKET_S).floor() as i64
}

fn identity(parts: &[Option<u64>]) -> u32 {
    use std::hash::{Hash, Hasher};
    if parts.iter().all(Option::is_none) {
        return 0;
    }
    let mut h = rustc_hash::FxHasher::default();
    parts.hash(&mut h);
    (h.finish() >> 32) as u32 | 1
}

fn name_hash(name: &str) -> u64 {
    use std::hash::{Hash, Hasher};
    let mut h = rustc_hash::FxHasher::default();
    name.hash(&mut h);
    h.finish()
}

impl Duplicates {
    /// An index over `horizon_s` of data time and at most `max_entries` items (the
    /// buffer's window and cap: a copy of anything the buffer still holds is found).
    pub fn new(horizon_s: f64, max_entries: usize) -> Self {
        Duplicates {
            buckets: HashMap::default(),
            order: VecDeque::new(),
            entries: 0,
            newest_s: f64::NEG_INFINITY,
            horizon_s,
            max_entries,
        }
    }

    /// Takes a reloaded window and cap.
    pub(crate) fn retune(&mut self, horizon_s: f64, max_entries: usize) {
        (self.horizon_s, self.max_entries) = (horizon_s, max_entries);
    }

    /// Whether `p` is a copy of a plot already taken; if not, it is taken.
    pub fn plot(&mut self, p: &Plot) -> bool {
        let seen = Seen {
            time_s: p.time_s,
            range_m: p.range_m as f32,
            azimuth_rad: p.azimuth_rad as f32,
            identity: identity(&[
                p.target.as_deref().map(name_hash),
                p.mode3a.map(|m| u64::from(m.code())),
            ]),
        };
        self.take(p.radar.index(), seen, |a, b| {
            f64::from(a.range_m - b.range_m).abs() <= RANGE_TOLERANCE_M && {
                let d = f64::from(a.azimuth_rad - b.azimuth_rad).rem_euclid(std::f64::consts::TAU);
                d.min(std::f64::consts::TAU - d) <= AZIMUTH_TOLERANCE_RAD
            }
        })
    }

    /// Whether `r` is a copy of a reference position already taken; if not, it is taken.
    pub fn reference(&mut self, r: &ReferencePoint) -> bool {
        let seen = Seen {
            time_s: r.time_s,
            range_m: 0.0,
            azimuth_rad: 0.0,
            identity: identity(&[Some(name_hash(&r.target))]),
        };
        self.take(REFERENCES, seen, |_, _| true)
    }

    fn take(&mut self, source: usize, seen: Seen, near: impl Fn(&Seen, &Seen) -> bool) -> bool {
        let b = bucket(seen.time_s);
        let span = bucket(seen.time_s - TIME_TOLERANCE_S)..=bucket(seen.time_s + TIME_TOLERANCE_S);
        let copy = span.into_iter().any(|k| {
            self.buckets.get(&(source, k)).is_some_and(|list| {
                list.iter().any(|o| {
                    (o.time_s - seen.time_s).abs() <= TIME_TOLERANCE_S
                        && (o.identity == 0 || seen.identity == 0 || o.identity == seen.identity)
                        && near(o, &seen)
                })
            })
        });
        if copy {
            return true;
        }
        let list = self.buckets.entry((source, b)).or_default();
        if list.is_empty() {
            self.order.push_back((source, b));
        }
        list.push(seen);
        self.entries += 1;
        self.forget();
        false
    }

    /// Moves the index's time to the data time (the network's, which no single
    /// station's clock moves), forgetting what is older than the horizon.
    pub(crate) fn advance(&mut self, data_time_s: Option<f64>) {
        if let Some(t) = data_time_s {
            self.newest_s = self.newest_s.max(t);
            self.forget();
        }
    }

    /// Forgets the buckets filled first while they are older than the horizon or the
    /// index is over its size.
    fn forget(&mut self) {
        let oldest = bucket(self.newest_s - self.horizon_s);
        while let Some(&key) = self.order.front() {
            if key.1 >= oldest && self.entries <= self.max_entries {
                break;
            }
            self.order.pop_front();
            if let Some(list) = self.buckets.remove(&key) {
                self.entries -= list.len();
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::domain::RadarIdx;

    fn plot(
        radar: usize,
        time_s: f64,
        range_m: f64,
        azimuth_deg: f64,
        target: Option<&str>,
    ) -> Plot {
        Plot {
            radar: RadarIdx(radar),
            time_s,
            range_m,
            azimuth_rad: azimuth_deg.to_radians(),
            height: None,
            target: target.map(Into::into),
            mode3a: None,
            track: None,
            detection: None,
        }
    }

    #[test]
    fn a_copy_is_found_through_rounding_and_a_different_plot_is_not() {
        let mut d = Duplicates::new(600.0, 1000);
        assert!(!d.plot(&plot(0, 100.0, 50_000.0, 10.0, Some("a"))));
        // The same plot as CAT048 rounds it, without its address.
        assert!(d.plot(&plot(0, 100.0 + 1.0 / 128.0, 50_007.0, 10.005, None)));
        // Another radar, another instant, another place, another identity: not copies.
        assert!(!d.plot(&plot(1, 100.0, 50_000.0, 10.0, Some("a"))));
        assert!(!d.plot(&plot(0, 104.0, 50_000.0, 10.0, Some("a"))));
        assert!(!d.plot(&plot(0, 100.0, 51_000.0, 10.0, None)));
        assert!(!d.plot(&plot(0, 100.0, 50_000.0, 10.0, Some("b"))));
        // Across north.
        assert!(!d.plot(&plot(2, 50.0, 9_000.0, 359.999, None)));
        assert!(d.plot(&plot(2, 50.0, 9_000.0, 0.002, None)));
    }

    #[test]
    fn copies_older_than_the_horizon_or_past_the_cap_are_forgotten() {
        let mut d = Duplicates::new(60.0, 1000);
        assert!(!d.plot(&plot(0, 0.0, 50_000.0, 10.0, None)));
        assert!(!d.plot(&plot(0, 70.0, 50_000.0, 10.0, None)));
        d.advance(Some(70.0));
        assert!(!d.plot(&plot(0, 0.0, 50_000.0, 10.0, None)), "forgotten");
        assert!(d.buckets.len() <= 2);
        let mut d = Duplicates::new(600.0, 2);
        for t in [1.0, 2.0, 3.0] {
            assert!(!d.plot(&plot(0, t, 50_000.0, 10.0, None)));
        }
        assert_eq!(d.entries, 2);
        assert!(
            !d.plot(&plot(0, 1.0, 50_000.0, 10.0, None)),
            "the oldest forgotten"
        );
        assert!(d.plot(&plot(0, 3.0, 50_000.0, 10.0, None)));
    }

    #[test]
    fn a_reference_copy_is_of_the_same_aircraft_at_the_same_instant() {
        let r = |target: &str, time_s: f64| ReferencePoint {
            time_s,
            target: target.into(),
            position: nalgebra::Vector3::zeros(),
            sigma_m: 10.0,
            baro_offset_m: None,
            shortfall: None,
        };
        let mut d = Duplicates::new(600.0, 1000);
        assert!(!d.reference(&r("a", 10.0)));
        assert!(d.reference(&r("a", 10.0)));
        assert!(!d.reference(&r("b", 10.0)));
        assert!(!d.reference(&r("a", 10.5)));
    }
}
