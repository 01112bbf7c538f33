//! Which tracklets are near enough in time and space to be compared at all: each
//! tracklet's box and time span, and each radar's around its tracklets'. A pair whose
//! spans do not overlap, or whose boxes lie farther apart than the wide gate's reach,
//! cannot pass the test, so it is never computed.

use nalgebra::Vector3;

use super::gate::{GATE_CHI2, MIN_COMMON, WIDE_FACTOR, overlaps};
use super::tracklets::Tracklet;
use crate::geometry::Frame;

/// What the boxes' distance allows, on the WGS-84 frame, beyond the horizontal offset
/// the gate lets through: the heights of one aircraft on two radars (one plot without a
/// height sits at 0) and the turn of the local horizontal along a long tracklet. The
/// flat frame's boxes are compared in the horizontal plane, which is the test's.
const VERTICAL_ALLOWANCE_M: f64 = 25_000.0;

/// An axis-aligned box in the common frame, the largest position variance (trace) of
/// the plots inside it, and their time span.
#[derive(Debug, Clone, Copy)]
pub(super) struct Extent {
    lo: Vector3<f64>,
    hi: Vector3<f64>,
    max_trace_m2: f64,
    span_s: (f64, f64),
}

impl Extent {
    pub(super) fn of(t: &Tracklet) -> Extent {
        let mut e = Extent {
            lo: Vector3::repeat(f64::INFINITY),
            hi: Vector3::repeat(f64::NEG_INFINITY),
            max_trace_m2: 0.0,
            span_s: t.span(),
        };
        for (p, c) in t.positions.iter().zip(&t.covariances) {
            e.lo = e.lo.inf(p);
            e.hi = e.hi.sup(p);
            e.max_trace_m2 = e.max_trace_m2.max(c.trace());
        }
        e
    }

    /// The smallest box around both.
    pub(super) fn union(&self, other: &Extent) -> Extent {
        Extent {
            lo: self.lo.inf(&other.lo),
            hi: self.hi.sup(&other.hi),
            max_trace_m2: self.max_trace_m2.max(other.max_trace_m2),
            span_s: (
                self.span_s.0.min(other.span_s.0),
                self.span_s.1.max(other.span_s.1),
            ),
        }
    }

    /// The boxes' distance, and what it may exceed the mean horizontal offset by.
    fn distance_m(&self, other: &Extent, frame: Frame) -> (f64, f64) {
        let gap = (other.lo - self.hi)
            .sup(&(self.lo - other.hi))
            .sup(&Vector3::zeros());
        match frame {
            Frame::Flat => (gap.xy().norm(), 0.0),
            Frame::Wgs84 => (gap.norm(), VERTICAL_ALLOWANCE_M),
        }
    }

    /// Whether a tracklet inside `self` and one inside `other` could pass the wide gate
    /// with the corrections' combined sigma `prior_sigma_m`: at the same time, and near.
    ///
    /// The test's squared distance is at least |d̄|²/λ, d̄ the mean horizontal offset and
    /// λ the largest eigenvalue of its covariance, S̄/n + σ²: S̄'s is at most the sum of
    /// the two plots' largest traces and n at least `MIN_COMMON`. The mean offset
    /// between the aligned positions joins a point of each box (a mean of points in a box
    /// is in the box), so the boxes are no farther apart than |d̄| and the heights'
    /// difference.
    pub(super) fn within_reach(&self, other: &Extent, prior_sigma_m: f64, frame: Frame) -> bool {
        if !overlaps(self.span_s, other.span_s) {
            return false;
        }
        let lambda_m2 = (self.max_trace_m2 + other.max_trace_m2) / MIN_COMMON as f64
            + prior_sigma_m * prior_sigma_m;
        let (distance_m, allowance_m) = self.distance_m(other, frame);
        distance_m <= (GATE_CHI2 * WIDE_FACTOR * lambda_m2).sqrt() + allowance_m
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn extent(lo: [f64; 3], hi: [f64; 3]) -> Extent {
        Extent {
            lo: Vector3::from(lo),
            hi: Vector3::from(hi),
            max_trace_m2: 100.0 * 100.0,
            span_s: (0.0, 60.0),
        }
    }

    #[test]
    fn boxes_apart_by_more_than_the_reach_are_out_of_reach() {
        let wgs84 = Frame::Wgs84;
        let a = extent([0.0; 3], [10_000.0, 10_000.0, 10_000.0]);
        // Reach with σ 100 m: √(184.7 · (5 000 + 10 000)) ≈ 1 665 m, plus 25 km.
        let near = extent([36_000.0, 0.0, 0.0], [40_000.0, 1.0, 1.0]);
        let far = extent([37_000.0, 0.0, 0.0], [40_000.0, 1.0, 1.0]);
        assert!(a.within_reach(&near, 100.0, wgs84));
        assert!(!a.within_reach(&far, 100.0, wgs84));
        assert!(a.within_reach(&a, 100.0, wgs84));
        // Boxes diagonal from each other: the distance is between corners.
        let corner = extent([30_000.0, 30_000.0, 0.0], [31_000.0, 31_000.0, 1.0]);
        assert!(!a.within_reach(&corner, 100.0, wgs84));
        assert_eq!(a.union(&far).hi.x, 40_000.0);
        // Never at the same time.
        let later = Extent {
            span_s: (61.0, 90.0),
            ..a
        };
        assert!(!a.within_reach(&later, 100.0, wgs84));
    }

    #[test]
    fn the_flat_frame_compares_the_horizontal_only() {
        let flat = Frame::Flat;
        let a = extent([0.0; 3], [10_000.0, 10_000.0, 1_000.0]);
        // 1 600 m across, 9 km above: within the 1 665 m reach.
        let above = extent([11_600.0, 0.0, 10_000.0], [12_000.0, 1.0, 10_001.0]);
        let beside = extent([11_700.0, 0.0, 0.0], [12_000.0, 1.0, 1.0]);
        assert!(a.within_reach(&above, 100.0, flat));
        assert!(!a.within_reach(&beside, 100.0, flat));
    }
}
