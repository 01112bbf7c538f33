//! What every step of association shares: the comparison's gates and the time test.

/// The test's gate: χ² with 4 degrees of freedom (offset and drift), 99.9 %.
pub(super) const GATE_CHI2: f64 = 18.47;
/// The wider gate whose crowding estimates the mis-association rate.
pub(super) const WIDE_FACTOR: f64 = 10.0;
/// Fewest common plots for a comparison.
pub(super) const MIN_COMMON: usize = 4;

/// Whether two time spans (first, last) share an instant.
pub(super) fn overlaps(a: (f64, f64), b: (f64, f64)) -> bool {
    a.0 <= b.1 && b.0 <= a.1
}
