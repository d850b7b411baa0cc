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
        // E^T g, then u = A^-1 g off the pin.
        let mut projected = Vector3::zeros();
        for (k, g) in x.iter().enumerate() {
            projected += mode_at(&self.mode, k).tr_mul(g);
        }
        x[self.pin] = Vector3::zeros();
        self.pinned.solve_watched(x, watch);
        if watch.stopped().is_some() {
            return;
        }
        // a = S^-1 (E^T g - B^T u); z = u + E a - A^-1 (B a).
        let mut rest = projected;
        for (k, (u, b)) in x.iter().zip(&self.stiffness).enumerate() {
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
        for (k, (z, v)) in x.iter_mut().zip(column.iter()).enumerate() {
            *z += mode_at(&self.mode, k) * a - v;
        }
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
        }
    }
}
