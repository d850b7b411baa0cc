//! The solve of a closed motion without an interpolated key: a loop with no
//! node to cut it at, whose rigid modes the fit of its keys alone holds.
//!
//! Why it needs its own solve: the smoothness energies are sums of
//! differences, so a common shift of every node costs them nothing (on the
//! barycenters exactly, a constant; on the rotations, a common rotation
//! from the left, to first order). That mode is held only by the keys'
//! weights, about `w / N` per node against the smoothness entries' `h^-3`:
//! the loop's matrix has a condition number of `N^4 / w`, past 1/eps at
//! 15 000 steps for weights of 1e-4, and neither its formed Cholesky nor a
//! square root cut at a free node (whose correction for the cut would
//! cancel the mode's stiffness against the cut's) can resolve it.
//!
//! Here the mode is taken out exactly. With `E` the mode (a 3x3 block
//! `E_k` per node, invertible at the pin), write `x = y + E a` with `y`
//! zero at one node, the pin. The rows of `H x = g` at every other node,
//! and their sum weighted by `E^T`, are
//!
//! ```text
//! A y + B a = g (off the pin),    B^T y + C a = E^T g,
//! ```
//!
//! with `A` the loop's matrix with the pin fixed (a loop cut at a fixed
//! node: well conditioned however weak the fit, [`super::square_root`]),
//! `B = H E` off the pin and `C = E^T H E`. Both come from the mode's
//! stiffness `H E` alone, which the caller computes without the smoothness
//! entries (that part of `H E` is zero, or of the size of the gradient, not
//! of `h^-3`), so the Schur complement `C - B^T A^-1 B` of the mode is as
//! accurate as the fit's weights are.

use std::cell::RefCell;

use nalgebra::{Matrix3, Vector3};

use super::{FactorBlocks, Factored, LoopBlocks};
use crate::motion::watch::Watch;

/// A closed loop's matrix `H`, solved through its pinned factor and its
/// rigid mode.
pub(in crate::motion) struct FreeLoop {
    /// The node fixed in `pinned`.
    pin: usize,
    /// `A`: `H` with the pin's row and column replaced by the identity's.
    pinned: Factored,
    /// `E_k` (empty for the identity at every node, a common shift).
    mode: Vec<Matrix3<f64>>,
    /// `B_k = (H E)_k`, the pin's row included (it enters `C`).
    stiffness: Vec<Matrix3<f64>>,
    /// A right-hand side for `A` (memory only): `A^-1 B` is not kept but
    /// solved again where a solve needs it, one more substitution against
    /// 72 bytes a node.
    column: RefCell<Vec<Vector3<f64>>>,
    /// The inverse of the mode's Schur complement `C - B^T A^-1 B`.
    schur_inverse: Matrix3<f64>,
}

impl FreeLoop {
    /// The loop's solve from its pinned factor and, in `blocks`, its mode
    /// (empty: the identity) and the mode's stiffness `H E` at every node
    /// (its `column` is memory to reuse); `None` where the mode's Schur
    /// complement is not positive definite (the fit does not hold it) or
    /// when `watch` says stop.
    pub(in crate::motion) fn new(
        pin: usize,
        pinned: Factored,
        blocks: LoopBlocks,
        watch: &Watch<'_>,
    ) -> Option<FreeLoop> {
        let LoopBlocks {
            mode,
            stiffness,
            mut column,
        } = blocks;
        let n = stiffness.len();
        // C - B^T A^-1 B, column by column of B.
        let mut schur = Matrix3::zeros();
        for (k, b) in stiffness.iter().enumerate() {
            schur += mode_at(&mode, k).tr_mul(b);
        }
        column.clear();
        column.resize(n, Vector3::zeros());
        for c in 0..3 {
            for (k, (x, b)) in column.iter_mut().zip(&stiffness).enumerate() {
                *x = if k == pin {
                    Vector3::zeros()
                } else {
                    b.column(c).into_owned()
                };
            }
            pinned.solve_watched(&mut column, watch);
            watch.stopped().is_none().then_some(())?;
            let mut product = Vector3::zeros();
            for (k, (b, v)) in stiffness.iter().zip(&column).enumerate() {
                if k != pin {
                    product += b.tr_mul(v);
                }
            }
            let mut target = schur.column_mut(c);
            target -= product;
        }
        let schur = (schur + schur.transpose()) * 0.5;
        let schur_inverse = schur.cholesky()?.inverse();
        schur_inverse
            .iter()
            .all(|x| x.is_finite())
            .then_some(FreeLoop {
                pin,
                pinned,
                mode,
                stiffness,
                column: RefCell::new(column),
                schur_inverse,
            })
    }

    /// Its storage, for the next factorization.
    pub(super) fn into_blocks(self) -> FactorBlocks {
        FactorBlocks {
            free_loop: LoopBlocks {
                mode: self.mode,
                stiffness: self.stiffness,
                column: self.column.into_inner(),
            },
            ..self.pinned.into_blocks()
        }
    }

    /// Overwrites `x` with the solution of `H z = x`, ending early (`x`
    /// partly solved) when `watch` says stop.
    pub(in crate::motion) fn solve_watched(&self, x: &mut [Vector3<f64>], watch: &Watch<'_>) {
        let projected = self.projected(x);
        x[self.pin] = Vector3::zeros();
        let a = self.solve_split(x, projected, watch);
        for (k, z) in x.iter_mut().enumerate() {
            *z += mode_at(&self.mode, k) * a;
        }
    }

    /// The solve in the loop's own coordinates `(y, a)`, `x = y + E a` with
    /// `y` zero at the pin: of the system `A y + B a = u` off the pin,
    /// `B^T y + C a = m`. On entry `y` holds `u` (zero at the pin), on
    /// return the solution's `y`; returns its `a`.
    fn solve_split(
        &self,
        y: &mut [Vector3<f64>],
        m: Vector3<f64>,
        watch: &Watch<'_>,
    ) -> Vector3<f64> {
        // u = A^-1 g off the pin; a = S^-1 (m - B^T u); y = u - A^-1 (B a).
        self.pinned.solve_watched(y, watch);
        if watch.stopped().is_some() {
            return Vector3::zeros();
        }
        let mut rest = m;
        for (k, (u, b)) in y.iter().zip(&self.stiffness).enumerate() {
            if k != self.pin {
                rest -= b.tr_mul(u);
            }
        }
        let a = self.schur_inverse * rest;
        let column = &mut *self.column.borrow_mut();
        for (k, (v, b)) in column.iter_mut().zip(&self.stiffness).enumerate() {
            *v = if k == self.pin {
                Vector3::zeros()
            } else {
                b * a
            };
        }
        self.pinned.solve_watched(column, watch);
        for (y, v) in y.iter_mut().zip(column.iter()) {
            *y -= v;
        }
        a
    }

    /// A step `x` in the loop's own coordinates `z`: `z[..n]` is `y`
    /// (zero at the pin) and `z[n]` is `a`, with `x = y + E a`.
    pub(in crate::motion) fn split_step(&self, x: &[Vector3<f64>], z: &mut Vec<Vector3<f64>>) {
        let a = mode_at(&self.mode, self.pin)
            .try_inverse()
            .map_or(Vector3::zeros(), |e| e * x[self.pin]);
        z.clear();
        z.extend(x.iter().enumerate().map(|(k, x)| {
            if k == self.pin {
                Vector3::zeros()
            } else {
                x - mode_at(&self.mode, k) * a
            }
        }));
        z.push(a);
    }

    /// The step `x = y + E a` of `z` ([`FreeLoop::split_step`]).
    pub(in crate::motion) fn joined_step(&self, z: &[Vector3<f64>], x: &mut [Vector3<f64>]) {
        let a = z[x.len()];
        for (k, (x, y)) in x.iter_mut().zip(z).enumerate() {
            *x = y + mode_at(&self.mode, k) * a;
        }
    }

    /// A gradient `g` as it acts on `z` ([`FreeLoop::split_step`]): `g`
    /// off the pin, and `E^T g`.
    pub(in crate::motion) fn split_gradient(
        &self,
        g: &[Vector3<f64>],
        out: &mut Vec<Vector3<f64>>,
    ) {
        out.clear();
        out.extend_from_slice(g);
        out[self.pin] = Vector3::zeros();
        out.push(self.projected(g));
    }

    /// `E^T g`: how `g` acts on the mode.
    fn projected(&self, g: &[Vector3<f64>]) -> Vector3<f64> {
        g.iter()
            .enumerate()
            .map(|(k, g)| mode_at(&self.mode, k).tr_mul(g))
            .sum()
    }

    /// The product of the factored matrix in the coordinates `z`
    /// ([`FreeLoop::split_step`]), `(A y + B a, B^T y + C a)`: on entry
    /// `out` holds `A y` (anything at the pin), to which the mode's part is
    /// added here; of the matrix less `less diag(damping_k 1)` (the caller
    /// takes it off `A y`, `damping` that of the factor). Its solve
    /// ([`FreeLoop::solve_split_watched`]) is then a preconditioner for
    /// the product from the rows, as accurate as they are where the pinned
    /// factor is not.
    pub(in crate::motion) fn add_mode_product(
        &self,
        z: &[Vector3<f64>],
        damping: &[f64],
        less: f64,
        out: &mut Vec<Vector3<f64>>,
    ) {
        let n = self.stiffness.len();
        let a = z[n];
        let less = |k: usize| damping.get(k).copied().unwrap_or(0.0) * less;
        let mut mode_row = Vector3::zeros();
        for (k, (out, b)) in out.iter_mut().zip(&self.stiffness).enumerate() {
            let e = mode_at(&self.mode, k);
            // (H E)_k, less the damping asked.
            let b = b - e * less(k);
            mode_row += b.tr_mul(&(z[k] + e * a));
            *out = if k == self.pin {
                Vector3::zeros()
            } else {
                *out + b * a
            };
        }
        out.truncate(n);
        out.push(mode_row);
    }

    /// [`FreeLoop::solve_split`] of `r` in the coordinates `z`
    /// ([`FreeLoop::split_step`]), in place.
    pub(in crate::motion) fn solve_split_watched(&self, r: &mut [Vector3<f64>], watch: &Watch<'_>) {
        let n = self.stiffness.len();
        let (y, m) = r.split_at_mut(n);
        y[self.pin] = Vector3::zeros();
        m[0] = self.solve_split(y, m[0], watch);
    }
}

/// `E_k`: the identity where the mode is a common shift (`mode` empty).
fn mode_at(mode: &[Matrix3<f64>], k: usize) -> Matrix3<f64> {
    mode.get(k).copied().unwrap_or_else(Matrix3::identity)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::motion::linalg::banded::BlockBanded;
    use nalgebra::{DMatrix, DVector};

    /// A random symmetric positive definite periodic band matrix on `n`
    /// blocks, bandwidth 2.
    fn loop_matrix(n: usize, seed: u64) -> BlockBanded {
        let mut state = seed;
        let mut next = || {
            state = state
                .wrapping_mul(6364136223846793005)
                .wrapping_add(1442695040888963407);
            ((state >> 11) as f64 / (1u64 << 53) as f64) - 0.5
        };
        let mut h = BlockBanded::zeros(n, 2, true);
        for k in 0..n {
            for d in 1..=2 {
                *h.upper_mut(k, d) = Matrix3::from_fn(|_, _| next());
            }
        }
        // Diagonally dominant: positive definite.
        for k in 0..n {
            *h.diag_mut(k) = Matrix3::identity() * 30.0
                + Matrix3::from_fn(|i, j| if i == j { next().abs() } else { 0.0 });
        }
        h
    }

    #[test]
    fn solves_the_loop_like_the_dense_solve() {
        let n = 11;
        let h = loop_matrix(n, 3);
        let dense = h.to_dense();
        for (pin, with_mode) in [(0, false), (4, true), (10, true)] {
            let mode: Vec<Matrix3<f64>> = (0..n)
                .map(|k| {
                    let angle = 0.3 * k as f64;
                    *nalgebra::Rotation3::from_axis_angle(&Vector3::z_axis(), angle).matrix()
                })
                .collect();
            let e = |k: usize| {
                if with_mode {
                    mode[k]
                } else {
                    Matrix3::identity()
                }
            };
            // H E, block by block, from the dense matrix.
            let stiffness: Vec<Matrix3<f64>> = (0..n)
                .map(|k| (0..n).map(|l| h.block(k, l) * e(l)).sum())
                .collect();
            let mut pinned = h.clone();
            pinned.fix(pin);
            let factor = pinned.factor().unwrap();
            let blocks = LoopBlocks {
                mode: if with_mode { mode.clone() } else { Vec::new() },
                stiffness,
                ..Default::default()
            };
            let solve = FreeLoop::new(
                pin,
                Factored::Formed(Box::new(factor)),
                blocks,
                &Watch::default(),
            )
            .unwrap();
            let rhs: Vec<Vector3<f64>> = (0..n)
                .map(|k| Vector3::new(k as f64, 1.0 - k as f64, 0.5))
                .collect();
            let mut x = rhs.clone();
            solve.solve_watched(&mut x, &Watch::default());
            let b = DVector::from_iterator(3 * n, rhs.iter().flat_map(|v| v.iter().copied()));
            let expected = DMatrix::cholesky(dense.clone()).unwrap().solve(&b);
            for k in 0..n {
                for i in 0..3 {
                    let d = (x[k][i] - expected[3 * k + i]).abs();
                    assert!(d < 1e-12, "pin {pin} node {k}: {d:e}");
                }
            }
            // In the loop's own coordinates: the product is `T^T H T`
            // (`T z = y + E a`), here `T^T` of the right-hand side, and
            // the split solve inverts it.
            let mut z = Vec::new();
            solve.split_step(&x, &mut z);
            assert_eq!(z[pin], Vector3::zeros());
            let mut joined = vec![Vector3::zeros(); n];
            solve.joined_step(&z, &mut joined);
            let mut split_rhs = Vec::new();
            solve.split_gradient(&rhs, &mut split_rhs);
            let mut product = pinned.mul(&z[..n]);
            solve.add_mode_product(&z, &[], 0.0, &mut product);
            let mut solved = split_rhs.clone();
            solve.solve_split_watched(&mut solved, &Watch::default());
            for k in 0..=n {
                if k < n {
                    assert!((joined[k] - x[k]).amax() < 1e-14, "pin {pin} node {k}");
                }
                let d = (product[k] - split_rhs[k]).amax();
                assert!(d < 1e-10, "pin {pin} row {k}: {d:e}");
                let d = (solved[k] - z[k]).amax();
                assert!(d < 1e-12, "pin {pin} unknown {k}: {d:e}");
            }
            // Less a diagonal `D`, everywhere (the caller takes it off the
            // pinned product): the product of `H - D`.
            let damping: Vec<f64> = (0..n).map(|k| 0.5 + 0.1 * k as f64).collect();
            let mut less = h.clone();
            for (k, d) in damping.iter().enumerate() {
                *less.diag_mut(k) -= Matrix3::identity() * *d;
            }
            let mut product = pinned.mul(&z[..n]);
            for (k, d) in damping.iter().enumerate() {
                product[k] -= z[k] * *d;
            }
            solve.add_mode_product(&z, &damping, 1.0, &mut product);
            let mut expected = Vec::new();
            solve.split_gradient(&less.mul(&x), &mut expected);
            for k in 0..=n {
                let d = (product[k] - expected[k]).amax();
                assert!(d < 1e-10, "pin {pin} row {k}, less D: {d:e}");
            }
        }
    }
}
