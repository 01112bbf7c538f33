//! Time alignment: plots and reference positions grouped per radar and target, sorted
//! by time, and the rule that pairs a subject plot with the reference track at the same
//! instant (linear interpolation between the two bracketing samples, never across a gap
//! longer than `max_gap_s`; a sample at exactly the same time pairs directly), and the
//! [`buffer`] that holds the last window of data to align, against the network's
//! [`clock`].

pub mod buffer;
pub mod clock;

use std::collections::HashMap;
use std::ops::Range;

use nalgebra::Vector3;

use crate::domain::{Plot, ReferencePoint};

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
    pub by_target: HashMap<u32, Range<usize>>,
}

impl<S> Default for Series<S> {
    fn default() -> Self {
        Series {
            samples: Vec::new(),
            times: Vec::new(),
            by_target: HashMap::new(),
        }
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
    fn build(mut tagged: Vec<(u32, S)>, oldest_s: f64) -> Series<S> {
        tagged.retain(|(_, s)| s.time_s() >= oldest_s);
        tagged.sort_by(|a, b| a.0.cmp(&b.0).then(a.1.time_s().total_cmp(&b.1.time_s())));
        let mut by_target = HashMap::new();
        let mut start = 0;
        for i in 1..=tagged.len() {
            if i == tagged.len() || tagged[i].0 != tagged[start].0 {
                by_target.insert(tagged[start].0, start..i);
                start = i;
            }
        }
        Series {
            times: tagged.iter().map(|(_, s)| s.time_s()).collect(),
            samples: tagged.into_iter().map(|(_, s)| s).collect(),
            by_target,
        }
    }

    pub fn len(&self) -> usize {
        self.samples.len()
    }

    pub fn is_empty(&self) -> bool {
        self.samples.is_empty()
    }
}

/// The engine's input: every radar's plots and the reference positions inside the window.
#[derive(Debug, Clone, Default)]
pub struct Observations {
    pub radars: Vec<Series<PlotSample>>,
    pub reference: Series<ReferenceSample>,
    /// Target names by interned id.
    pub targets: Vec<Box<str>>,
    /// Plots that carried no target identity (they cannot be paired).
    pub untargeted: usize,
}

impl Observations {
    /// Everything within `window_s` of the data time, grouped for the engine.
    pub fn collect<'a>(
        n_radars: usize,
        plots: impl IntoIterator<Item = &'a Plot>,
        references: impl IntoIterator<Item = &'a ReferencePoint>,
        window_s: f64,
    ) -> Observations {
        let mut b = ObservationsBuilder::new(n_radars);
        plots.into_iter().for_each(|p| b.plot(p));
        references.into_iter().for_each(|r| b.reference(r));
        b.finish(window_s)
    }
}

/// Collects plots and references, then freezes them into [`Observations`].
#[derive(Debug, Default)]
pub struct ObservationsBuilder {
    radars: Vec<Vec<(u32, PlotSample)>>,
    reference: Vec<(u32, ReferenceSample)>,
    index: HashMap<Box<str>, u32>,
    targets: Vec<Box<str>>,
    untargeted: usize,
    /// Each radar's newest plot time.
    newest_s: Vec<f64>,
}

impl ObservationsBuilder {
    pub fn new(n_radars: usize) -> Self {
        ObservationsBuilder {
            radars: vec![Vec::new(); n_radars],
            newest_s: vec![f64::NEG_INFINITY; n_radars],
            ..Default::default()
        }
    }

    fn intern(&mut self, name: &str) -> u32 {
        if let Some(&id) = self.index.get(name) {
            return id;
        }
        let id = self.targets.len() as u32;
        self.targets.push(name.into());
        self.index.insert(name.into(), id);
        id
    }

    pub fn plot(&mut self, p: &Plot) {
        if let Some(n) = self.newest_s.get_mut(p.radar.index()) {
            *n = n.max(p.time_s);
        }
        let Some(target) = p.target.as_deref() else {
            self.untargeted += 1;
            return;
        };
        let id = self.intern(target);
        self.radars[p.radar.index()].push((
            id,
            PlotSample {
                time_s: p.time_s,
                range_m: p.range_m,
                azimuth_rad: p.azimuth_rad,
                altitude_m: p.altitude_m.unwrap_or(0.0),
            },
        ));
    }

    pub fn reference(&mut self, r: &ReferencePoint) {
        let id = self.intern(&r.target);
        self.reference.push((
            id,
            ReferenceSample {
                time_s: r.time_s,
                position: r.position,
                sigma_m: r.sigma_m,
            },
        ));
    }

    /// Keeps what lies within `window_s` of the data time (the radars' quorum, so one
    /// radar stamped ahead cannot shrink the others' window).
    pub fn finish(self, window_s: f64) -> Observations {
        let oldest =
            clock::quorum_time(self.newest_s.clone()).map_or(f64::NEG_INFINITY, |t| t - window_s);
        Observations {
            radars: self
                .radars
                .into_iter()
                .map(|r| Series::build(r, oldest))
                .collect(),
            reference: Series::build(self.reference, oldest),
            targets: self.targets,
            untargeted: self.untargeted,
        }
    }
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
    let idx = times.partition_point(|t| *t <= tau);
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
                altitude_m: None,
                track: None,
            });
        }
        let o = b.finish(975.0);
        let r = &o.radars[0];
        let times = &r.times[r.by_target[&0].clone()];
        assert_eq!(times, [30.0, 50.0, 1000.0]);
    }
}
