//! The per-pair sums of the solver's passes and of its covariance, in row arrays: a row
//! of `N` slots the compiler vectorises (AVX2 with FMA in the x86-64-v3 build) costs
//! less than nalgebra's small-matrix products or a triangle's scalar terms (measured in
//! docs/ESTIMATOR.md, "Speed").

use nalgebra::{Matrix2, Matrix6x2};

use crate::domain::params::N_PARAMS;
use crate::registration::sparse::{Matrix12, Vector12};

/// A K×2 matrix as its two columns of `K` (the slots of a pair's Jᵀ W, and what it
/// multiplies): the covariance's per-pair products in rows the compiler vectorises, as
/// [`Upper`] does for the passes.
#[derive(Clone, Copy)]
pub(super) struct Columns<const K: usize>(pub(super) [[f64; K]; 2]);

impl<const K: usize> Columns<K> {
    /// The transpose of the 2×K matrix whose entry (row, column) is `entry(row, column)`.
    #[inline(always)]
    pub(super) fn of(entry: impl Fn(usize, usize) -> f64) -> Self {
        Columns([
            std::array::from_fn(|c| entry(0, c)),
            std::array::from_fn(|c| entry(1, c)),
        ])
    }

    /// This K×2 matrix times the 2×2 `m`.
    #[inline(always)]
    pub(super) fn times(&self, m: &Matrix2<f64>) -> Self {
        let [x, y] = &self.0;
        Columns([
            std::array::from_fn(|i| x[i] * m[(0, 0)] + y[i] * m[(1, 0)]),
            std::array::from_fn(|i| x[i] * m[(0, 1)] + y[i] * m[(1, 1)]),
        ])
    }

    #[inline(always)]
    pub(super) fn accumulate(&mut self, other: &Self) {
        for (mine, theirs) in self.0.iter_mut().zip(&other.0) {
            for (m, t) in mine.iter_mut().zip(theirs) {
                *m += t;
            }
        }
    }
}

impl Columns<N_PARAMS> {
    /// A 6×2 matrix by its columns.
    pub(super) fn of_matrix(m: &Matrix6x2<f64>) -> Self {
        Columns::of(|c, i| m[(i, c)])
    }
}

/// A K×M sum of products `left · rightᵀ` of K×2 and M×2 matrices, by rows.
pub(super) struct Product<const K: usize, const M: usize>(pub(super) [[f64; M]; K]);

impl<const K: usize, const M: usize> Product<K, M> {
    pub(super) fn new() -> Self {
        Product([[0.0; M]; K])
    }

    #[inline(always)]
    pub(super) fn add(&mut self, left: &Columns<K>, right: &Columns<M>) {
        for (i, row) in self.0.iter_mut().enumerate() {
            let (l0, l1) = (left.0[0][i], left.0[1][i]);
            for (j, v) in row.iter_mut().enumerate() {
                *v += l0 * right.0[0][j] + l1 * right.0[1][j];
            }
        }
    }
}

/// One whitened pair in the first `N` slots: the rows of its Jacobian, its gradient
/// terms, and the robust stage's curvature correction along its residual.
pub(super) struct PairRows<const N: usize> {
    pub(super) jx: [f64; N],
    pub(super) jy: [f64; N],
    pub(super) t: [f64; N],
    pub(super) radial: f64,
}

/// The normal matrix and gradient of `N` slots, summed over whole rows: a row of `N`
/// the compiler vectorises costs less than the triangle's scalar terms (measured), and
/// the lower triangle is the upper's mirror bit for bit.
pub(super) struct Upper<const N: usize> {
    a: [[f64; N]; N],
    g: [f64; N],
}

impl<const N: usize> Upper<N> {
    pub(super) fn new() -> Self {
        Upper {
            a: [[0.0; N]; N],
            g: [0.0; N],
        }
    }

    /// Adds `scale` × one whitened pair, less its curvature correction where the stage
    /// has one (`CURVED`: the robust one; without it the same sums, bit for bit, at
    /// fewer operations).
    #[inline(always)]
    pub(super) fn add<const CURVED: bool>(&mut self, rows: &PairRows<N>, scale: f64) {
        let PairRows { jx, jy, t, radial } = rows;
        for i in 0..N {
            self.g[i] += scale * t[i];
            for j in 0..N {
                // Each product's factors commute: the lower triangle mirrors the upper.
                let normal = jx[i] * jx[j] + jy[i] * jy[j];
                let curved = if CURVED {
                    normal - radial * (t[i] * t[j])
                } else {
                    normal
                };
                self.a[i][j] += scale * curved;
            }
        }
    }

    /// [`Self::add`] out of the pass's loop: for the few pairs that enter or leave the
    /// gate, so that the loop keeps its own sums in registers.
    #[inline(never)]
    pub(super) fn add_rare<const CURVED: bool>(&mut self, rows: &PairRows<N>, scale: f64) {
        self.add::<CURVED>(rows, scale);
    }

    pub(super) fn merge(&mut self, other: &Upper<N>) {
        for i in 0..N {
            self.g[i] += other.g[i];
            for j in 0..N {
                self.a[i][j] += other.a[i][j];
            }
        }
    }

    pub(super) fn into_block(self, a: &mut Matrix12, g: &mut Vector12) {
        for i in 0..N {
            g[i] = self.g[i];
            for j in 0..N {
                a[(i, j)] = self.a[i][j];
            }
        }
    }
}
