//! The adjustment's normal equations kept by link, and their sparse factorisation.
//!
//! A pass sums each link's pairs into that link's own 12×12 block (its subject's six
//! slots, then its reference radar's). The network's normal matrix is the sum of those
//! blocks scattered onto the free unknowns: nonzero only between radars that share a
//! link. [`Layout`] fixes that pattern once per problem (the lower triangle in compressed
//! columns, where each link's entries sit in it, and faer's symbolic Cholesky with its
//! fill-reducing ordering), so a solve only fills values and factorises numerically, and
//! a covariance block is one solve with that radar's unknowns as right-hand sides: time
//! and memory scale with the links, not with the square of the radars.

use faer::Side;
use faer::linalg::solvers::Solve;
use faer::sparse::linalg::solvers::{Llt, SymbolicLlt};
use faer::sparse::{SparseColMatRef, SymbolicSparseColMat};
use nalgebra::{DMatrix, DVector, SMatrix};

pub(crate) type Matrix12 = SMatrix<f64, 12, 12>;
pub(crate) type Vector12 = SMatrix<f64, 12, 1>;

/// Damping on the scaled normal matrix: keeps singular problems solvable without
/// moving well-posed solutions.
const DAMPING: f64 = 1e-12;

/// Normal equations by link: each link's block over its 12 slots and its gradient.
#[derive(Clone, Default)]
pub(crate) struct LinkBlocks {
    pub a: Vec<Matrix12>,
    pub g: Vec<Vector12>,
}

impl LinkBlocks {
    pub fn add(&mut self, other: &LinkBlocks) {
        for (a, b) in self.a.iter_mut().zip(&other.a) {
            *a += b;
        }
        for (g, h) in self.g.iter_mut().zip(&other.g) {
            *g += h;
        }
    }
}

/// One link's entry in the lower triangle: its block's (row slot, column slot) and the
/// entry's position among the matrix's values.
#[derive(Clone, Copy)]
struct Entry {
    k: u8,
    l: u8,
    at: u32,
}

/// Where each link's slots sit among the unknowns, and the normal matrix's pattern with
/// its symbolic factorisation.
pub(crate) struct Layout {
    n: usize,
    /// Per link: its slots that are unknowns, as (slot 0..12, unknown).
    scatter: Vec<Vec<(usize, usize)>>,
    entries: Vec<Vec<Entry>>,
    /// Position of each unknown's diagonal among the values.
    diagonal: Vec<usize>,
    pattern: SymbolicSparseColMat<usize>,
    /// Column of each value (the pattern stores rows only).
    columns: Vec<usize>,
    symbolic: Option<SymbolicLlt<usize>>,
}

/// The factorised Jacobi-scaled normal matrix.
pub(crate) struct Factor {
    llt: Llt<usize, f64>,
    scale: Vec<f64>,
}

impl Factor {
    /// N⁻¹ B.
    pub fn solve(&self, b: &DMatrix<f64>) -> DMatrix<f64> {
        let s = &self.scale;
        let mut x = faer::Mat::<f64>::from_fn(b.nrows(), b.ncols(), |i, j| b[(i, j)] * s[i]);
        self.llt.solve_in_place(x.as_mut());
        DMatrix::from_fn(b.nrows(), b.ncols(), |i, j| x[(i, j)] * s[i])
    }
}

impl Layout {
    /// The pattern of `n` unknowns under links whose slots map as `scatter` says.
    pub fn new(n: usize, scatter: Vec<Vec<(usize, usize)>>) -> Layout {
        // (column, row) of every entry of the lower triangle, the diagonal always.
        let mut cells: Vec<(usize, usize)> = (0..n).map(|i| (i, i)).collect();
        for s in &scatter {
            for &(_, gi) in s {
                for &(_, gj) in s {
                    if gi >= gj {
                        cells.push((gj, gi));
                    }
                }
            }
        }
        cells.sort_unstable();
        cells.dedup();
        let at = |col: usize, row: usize| {
            cells
                .binary_search(&(col, row))
                .expect("every entry is in the pattern")
        };
        let entries = scatter
            .iter()
            .map(|s| {
                let mut e = Vec::new();
                for &(k, gi) in s {
                    for &(l, gj) in s {
                        if gi >= gj {
                            e.push(Entry {
                                k: k as u8,
                                l: l as u8,
                                at: at(gj, gi) as u32,
                            });
                        }
                    }
                }
                e
            })
            .collect();
        let diagonal = (0..n).map(|i| at(i, i)).collect();
        let mut col_ptr = vec![0usize; n + 1];
        for &(c, _) in &cells {
            col_ptr[c + 1] += 1;
        }
        for c in 0..n {
            col_ptr[c + 1] += col_ptr[c];
        }
        let columns = cells.iter().map(|&(c, _)| c).collect();
        let rows = cells.iter().map(|&(_, r)| r).collect();
        let pattern = SymbolicSparseColMat::new_checked(n, n, col_ptr, None, rows);
        let symbolic = (n > 0)
            .then(|| SymbolicLlt::try_new(pattern.as_ref(), Side::Lower).ok())
            .flatten();
        Layout {
            n,
            scatter,
            entries,
            diagonal,
            pattern,
            columns,
            symbolic,
        }
    }

    /// Link `li`'s slots that are unknowns, as (slot 0..12, unknown).
    pub fn scatter(&self, li: usize) -> &[(usize, usize)] {
        &self.scatter[li]
    }

    /// The lower triangle's values, unscaled.
    fn values(&self, eq: &LinkBlocks) -> Vec<f64> {
        let mut v = vec![0.0; self.columns.len()];
        for (entries, a) in self.entries.iter().zip(&eq.a) {
            for e in entries {
                v[e.at as usize] += a[(usize::from(e.k), usize::from(e.l))];
            }
        }
        v
    }

    /// Jacobi scaling: one over the square root of each diagonal.
    fn scaling(&self, values: &[f64]) -> Vec<f64> {
        self.diagonal
            .iter()
            .map(|&at| {
                let d = values[at];
                if d > 0.0 && d.is_finite() {
                    1.0 / d.sqrt()
                } else {
                    1.0
                }
            })
            .collect()
    }

    /// The gradient b over the unknowns.
    pub fn gradient(&self, eq: &LinkBlocks) -> DVector<f64> {
        let mut b = DVector::zeros(self.n);
        for (s, g) in self.scatter.iter().zip(&eq.g) {
            for &(k, gi) in s {
                b[gi] += g[k];
            }
        }
        b
    }

    /// Factorises the Jacobi-scaled, lightly damped normal matrix; `None` when it is not
    /// positive definite.
    pub fn factor(&self, eq: &LinkBlocks) -> Option<Factor> {
        let symbolic = self.symbolic.clone()?;
        let mut values = self.values(eq);
        let scale = self.scaling(&values);
        let rows = self.pattern.row_idx();
        for (at, v) in values.iter_mut().enumerate() {
            *v *= scale[self.columns[at]] * scale[rows[at]];
        }
        for &at in &self.diagonal {
            values[at] += DAMPING;
        }
        let matrix = SparseColMatRef::new(self.pattern.as_ref(), &values);
        let llt = Llt::try_new_with_symbolic(symbolic, matrix, Side::Lower).ok()?;
        Some(Factor { llt, scale })
    }

    /// Solves N δ = b; `None` when N is singular or the step is not finite.
    pub fn solve(&self, eq: &LinkBlocks) -> Option<DVector<f64>> {
        if self.n == 0 {
            return Some(DVector::zeros(0));
        }
        let b = self.gradient(eq);
        let x = self
            .factor(eq)?
            .solve(&DMatrix::from_column_slice(self.n, 1, b.as_slice()));
        let out = DVector::from_column_slice(x.as_slice());
        out.iter().all(|v| v.is_finite()).then_some(out)
    }

    /// A step's length in units of each unknown's own scale (√Nᵢᵢ).
    pub fn step_norm(&self, eq: &LinkBlocks, delta: &DVector<f64>) -> f64 {
        let values = self.values(eq);
        let scale = self.scaling(&values);
        delta
            .iter()
            .zip(&scale)
            .map(|(d, s)| (d / s).powi(2))
            .sum::<f64>()
            .sqrt()
    }

    /// The normal matrix in full (for small problems: tests and the Cramér-Rao bound).
    pub fn dense(&self, eq: &LinkBlocks) -> DMatrix<f64> {
        let values = self.values(eq);
        let rows = self.pattern.row_idx();
        let mut m = DMatrix::zeros(self.n, self.n);
        for (at, v) in values.iter().enumerate() {
            let (r, c) = (rows[at], self.columns[at]);
            m[(r, c)] = *v;
            m[(c, r)] = *v;
        }
        m
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Three unknowns, two links sharing the middle one: the sparse solve equals the
    /// dense one, and the factor's inverse columns equal the dense inverse.
    #[test]
    fn sparse_solve_equals_the_dense_one() {
        let mut a0 = Matrix12::zeros();
        a0[(0, 0)] = 4.0;
        a0[(0, 6)] = 1.0;
        a0[(6, 0)] = 1.0;
        a0[(6, 6)] = 3.0;
        let mut a1 = Matrix12::zeros();
        a1[(0, 0)] = 2.0;
        a1[(0, 6)] = -0.5;
        a1[(6, 0)] = -0.5;
        a1[(6, 6)] = 5.0;
        let mut g0 = Vector12::zeros();
        g0[0] = 1.0;
        g0[6] = 2.0;
        let mut g1 = Vector12::zeros();
        g1[0] = -1.0;
        g1[6] = 0.5;
        // Link 0: unknown 0 (subject) against 1; link 1: unknown 1 against 2.
        let layout = Layout::new(3, vec![vec![(0, 0), (6, 1)], vec![(0, 1), (6, 2)]]);
        let eq = LinkBlocks {
            a: vec![a0, a1],
            g: vec![g0, g1],
        };
        let dense = layout.dense(&eq);
        let expect =
            DMatrix::from_row_slice(3, 3, &[4.0, 1.0, 0.0, 1.0, 5.0, -0.5, 0.0, -0.5, 5.0]);
        assert_eq!(dense, expect);
        let b = layout.gradient(&eq);
        assert_eq!(b.as_slice(), &[1.0, 1.0, 0.5]);
        let x = layout.solve(&eq).unwrap();
        let want = expect.clone().cholesky().unwrap().solve(&b);
        assert!((x - &want).norm() < 1e-10 * want.norm());
        let inv = layout.factor(&eq).unwrap().solve(&DMatrix::identity(3, 3));
        let want = expect.try_inverse().unwrap();
        assert!((inv - &want).norm() < 1e-10 * want.norm());
    }
}
