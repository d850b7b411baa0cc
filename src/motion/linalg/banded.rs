//! The block-banded (and periodic) SPD solve.
//!
//! faer and nalgebra have dense and general sparse Cholesky factorizations but
//! no banded one; this is the small piece that exploits the structure of the
//! Newton systems: 3x3 blocks, block bandwidth 1 (E1), 2 (E2) or 3 (E3),
//! plus corner blocks for a closed motion. Factor and solve are O(n). (The E2 and E3
//! Newton systems on fine grids are factored from their square root
//! instead, see `square_root.rs`, into the same [`Factor`].)
//!
//! A periodic matrix is factored as an arrow: the first `n - b` nodes form a
//! plain banded matrix `B`, the last `b` nodes (`b = max(2, bandwidth)`:
//! the corner blocks of node `k` reach `bandwidth` nodes around the loop,
//! so the border must be as wide) a dense border,
//! `A = [[B, C], [C^T, D]]`, `L = [[L_B, 0], [W^T, L_S]]` with `W = L_B^-1 C`
//! and `L_S L_S^T = D - W^T W`.

use nalgebra::{DMatrix, Matrix3, SMatrix, SVector, Vector3};

use super::FactorBlocks;
use crate::motion::watch::{Stop, Watch};

/// The widest block band: E3's third differences couple nodes three apart.
pub const MAX_BANDWIDTH: usize = 3;

/// The border of a periodic matrix of this bandwidth: its last two nodes
/// (bandwidth 1 or 2), or three (bandwidth 3), so that no band block
/// reaches past the border around the loop.
fn border_width(bandwidth: usize) -> usize {
    bandwidth.max(2)
}

/// A symmetric block-banded matrix of 3x3 blocks, stored by its upper band.
#[derive(Clone, Debug)]
pub struct BlockBanded {
    n: usize,
    bandwidth: usize,
    periodic: bool,
    diag: Vec<Matrix3<f64>>,
    /// `upper[k * bandwidth + d - 1]` is the block `(k, k + d)`, the column
    /// wrapping when periodic (strided by the bandwidth, so that E1 and E2
    /// matrices carry no unused blocks).
    upper: Vec<Matrix3<f64>>,
}

/// Why a factorization did not finish.
#[derive(Clone, Copy, Debug, PartialEq, thiserror::Error)]
pub enum FactorError {
    #[error("matrix is not positive definite at block {block}")]
    NotPositiveDefinite { block: usize },
    /// The run's [`Watch`] said stop.
    #[error("stopped ({0:?})")]
    Stopped(Stop),
}

impl BlockBanded {
    /// The zero matrix with `n` block rows. A periodic one needs
    /// `n >= 2 bandwidth + 1` (and at least 5) so that no block couples a
    /// node with itself or a neighbor twice.
    pub fn zeros(n: usize, bandwidth: usize, periodic: bool) -> BlockBanded {
        assert!(
            (1..=MAX_BANDWIDTH).contains(&bandwidth),
            "bandwidth must be 1, 2 or 3"
        );
        assert!(
            !periodic || n >= (2 * bandwidth + 1).max(5),
            "periodic matrix too small"
        );
        BlockBanded {
            n,
            bandwidth,
            periodic,
            diag: super::zero_blocks(n),
            upper: super::zero_blocks(n * bandwidth),
        }
    }

    /// The zero matrix of [`BlockBanded::zeros`], in this one's memory.
    pub fn reset(&mut self, n: usize, bandwidth: usize, periodic: bool) {
        assert!(
            (1..=MAX_BANDWIDTH).contains(&bandwidth),
            "bandwidth must be 1, 2 or 3"
        );
        assert!(
            !periodic || n >= (2 * bandwidth + 1).max(5),
            "periodic matrix too small"
        );
        (self.n, self.bandwidth, self.periodic) = (n, bandwidth, periodic);
        self.diag.clear();
        self.diag.resize(n, Matrix3::zeros());
        self.upper.clear();
        self.upper.resize(n * bandwidth, Matrix3::zeros());
    }

    /// A copy of `other` in this one's memory.
    pub fn copy_from(&mut self, other: &BlockBanded) {
        (self.n, self.bandwidth, self.periodic) = (other.n, other.bandwidth, other.periodic);
        self.diag.clone_from(&other.diag);
        self.upper.clone_from(&other.upper);
    }

    pub fn len(&self) -> usize {
        self.n
    }

    pub fn is_empty(&self) -> bool {
        self.n == 0
    }

    pub fn bandwidth(&self) -> usize {
        self.bandwidth
    }

    pub fn diag_mut(&mut self, k: usize) -> &mut Matrix3<f64> {
        &mut self.diag[k]
    }

    /// The block `(k, k + d)`, `1 <= d <= bandwidth`.
    pub fn upper_mut(&mut self, k: usize, d: usize) -> &mut Matrix3<f64> {
        &mut self.upper[k * self.bandwidth + d - 1]
    }

    /// Makes node `k` fixed: its row and column those of the identity.
    pub fn fix(&mut self, k: usize) {
        self.diag[k] = Matrix3::identity();
        for d in 1..=self.bandwidth {
            if k + d < self.n || self.periodic {
                *self.upper_mut(k, d) = Matrix3::zeros();
            }
            if k >= d {
                *self.upper_mut(k - d, d) = Matrix3::zeros();
            } else if self.periodic {
                *self.upper_mut(k + self.n - d, d) = Matrix3::zeros();
            }
        }
    }

    fn upper(&self, k: usize, d: usize) -> &Matrix3<f64> {
        &self.upper[k * self.bandwidth + d - 1]
    }

    /// The block `(row, col)` (zero outside the band), for tests and dense copies.
    pub fn block(&self, row: usize, col: usize) -> Matrix3<f64> {
        let forward = |from: usize, to: usize| {
            let d = if self.periodic {
                (to + self.n - from) % self.n
            } else {
                to.wrapping_sub(from)
            };
            (1..=self.bandwidth)
                .contains(&d)
                .then(|| *self.upper(from, d))
        };
        if row == col {
            self.diag[row]
        } else if let Some(b) = forward(row, col) {
            b
        } else if let Some(b) = forward(col, row) {
            b.transpose()
        } else {
            Matrix3::zeros()
        }
    }

    /// The column index of the block `(k, k + d)`, if it exists.
    fn column(&self, k: usize, d: usize) -> Option<usize> {
        if k + d < self.n {
            Some(k + d)
        } else if self.periodic {
            Some(k + d - self.n)
        } else {
            None
        }
    }

    /// `x^T A x`, without storing `A x`: row by row, each row's product
    /// summed in the order [`BlockBanded::mul`] sums it (its own block, the
    /// rows before, its own band, the rows wrapped around), so that each
    /// row's cancellation happens before the sum over rows, as there. (A
    /// sum of the blocks' terms `x_k^T A_kl x_l` over all blocks at once
    /// cancels only at the end, against terms of `h^-5`: a step of an E3
    /// job was then taken on a prediction off by its rounding, and the
    /// objective rose.)
    pub fn quadratic(&self, x: &[Vector3<f64>]) -> f64 {
        let (n, b) = (self.n, self.bandwidth);
        let mut sum = 0.0;
        for l in 0..n {
            let mut y = self.diag[l] * x[l];
            for d in (1..=b).rev() {
                if let Some(k) = l.checked_sub(d)
                    && self.column(k, d) == Some(l)
                {
                    y += self.upper(k, d).tr_mul(&x[k]);
                }
            }
            for d in 1..=b {
                if let Some(m) = self.column(l, d) {
                    y += self.upper(l, d) * x[m];
                }
            }
            if self.periodic {
                for d in (1..=b).rev() {
                    if l < d {
                        let k = l + n - d;
                        if self.column(k, d) == Some(l) {
                            y += self.upper(k, d).tr_mul(&x[k]);
                        }
                    }
                }
            }
            sum += x[l].dot(&y);
        }
        sum
    }

    /// `A x`.
    pub fn mul(&self, x: &[Vector3<f64>]) -> Vec<Vector3<f64>> {
        let mut y: Vec<Vector3<f64>> = self.diag.iter().zip(x).map(|(a, x)| a * x).collect();
        for k in 0..self.n {
            for d in 1..=self.bandwidth {
                if let Some(l) = self.column(k, d) {
                    let a = self.upper(k, d);
                    y[k] += a * x[l];
                    y[l] += a.tr_mul(&x[k]);
                }
            }
        }
        y
    }

    /// The dense matrix, for tests against general factorizations.
    pub fn to_dense(&self) -> DMatrix<f64> {
        let mut dense = DMatrix::zeros(3 * self.n, 3 * self.n);
        for row in 0..self.n {
            for col in 0..self.n {
                dense
                    .fixed_view_mut::<3, 3>(3 * row, 3 * col)
                    .copy_from(&self.block(row, col));
            }
        }
        dense
    }

    /// The Cholesky factorization, or the first block where positivity fails.
    pub fn factor(&self) -> Result<Factor, FactorError> {
        self.factor_watched(&Watch::default(), FactorBlocks::default())
    }

    /// [`BlockBanded::factor`] into `blocks` where they fit, stopping when
    /// `watch` says so.
    pub fn factor_watched(
        &self,
        watch: &Watch<'_>,
        blocks: FactorBlocks,
    ) -> Result<Factor, FactorError> {
        let b = self.bandwidth;
        let m = if self.periodic {
            self.n - border_width(b)
        } else {
            self.n
        };
        let FactorBlocks {
            lower,
            diag_inverse,
            border_two,
            border_three,
            ..
        } = blocks;
        let mut lower = FactorBlocks::sized(lower, m * b);
        let mut diag_inverse = FactorBlocks::sized(diag_inverse, m);
        for k in 0..m {
            if let Some(stop) = watch.stopped_at(k) {
                return Err(FactorError::Stopped(stop));
            }
            for d in (1..=b).rev() {
                let Some(j) = k.checked_sub(d) else { continue };
                let mut s = self.upper(j, d).transpose();
                // Columns i < j that both rows k and j reach inside the band.
                for e in (d + 1)..=b {
                    if k >= e {
                        s -= lower[k * b + e - 1] * lower[j * b + e - d - 1].transpose();
                    }
                }
                lower[k * b + d - 1] = s * diag_inverse[j].transpose();
            }
            let mut s = self.diag[k];
            for d in 1..=b.min(k) {
                let l = lower[k * b + d - 1];
                s -= l * l.transpose();
            }
            diag_inverse[k] =
                cholesky_inverse(&s).ok_or(FactorError::NotPositiveDefinite { block: k })?;
        }
        let mut factor = Factor {
            n: self.n,
            bandwidth: b,
            lower,
            diag_inverse,
            border: None,
        };
        if self.periodic {
            factor.border = Some(if b == MAX_BANDWIDTH {
                Border::Three(Box::new(self.factor_border(&factor, m, border_three)?))
            } else {
                Border::Two(Box::new(self.factor_border(&factor, m, border_two)?))
            });
        }
        Ok(factor)
    }

    /// The arrow's border of `C / 3` nodes: `W = L_B^-1 C` and the Cholesky
    /// factor of `D - W^T W`; `W` in the memory of `w`.
    fn factor_border<const C: usize>(
        &self,
        factor: &Factor,
        m: usize,
        mut w: Vec<SMatrix<f64, 3, C>>,
    ) -> Result<BorderOf<C>, FactorError> {
        let b = self.bandwidth;
        // C = A[0..m, m..n]: nonzero only near both ends of the interior, but
        // W = L_B^-1 C fills in, one 3 x C block row per interior node.
        w.clear();
        w.resize(m, SMatrix::<f64, 3, C>::zeros());
        for k in 0..m {
            let mut row = SMatrix::<f64, 3, C>::zeros();
            if k < b || k + b >= m {
                for j in 0..C / 3 {
                    row.fixed_view_mut::<3, 3>(0, 3 * j)
                        .copy_from(&self.block(k, m + j));
                }
            }
            for d in 1..=b.min(k) {
                row -= factor.lower[k * b + d - 1] * w[k - d];
            }
            w[k] = factor.diag_inverse[k] * row;
        }
        let mut schur = SMatrix::<f64, C, C>::zeros();
        for i in 0..C / 3 {
            for j in 0..C / 3 {
                schur
                    .fixed_view_mut::<3, 3>(3 * i, 3 * j)
                    .copy_from(&self.block(m + i, m + j));
            }
        }
        for row in &w {
            schur -= row.tr_mul(row);
        }
        let cholesky = schur
            .cholesky()
            .ok_or(FactorError::NotPositiveDefinite { block: m })?;
        Ok(BorderOf {
            w,
            schur: cholesky.l(),
        })
    }
}

/// The inverse of the lower Cholesky factor of a 3x3 SPD block.
/// Written out: this runs once per node and Newton iteration.
fn cholesky_inverse(s: &Matrix3<f64>) -> Option<Matrix3<f64>> {
    let l00 = s.m11.sqrt();
    let l10 = s.m21 / l00;
    let l20 = s.m31 / l00;
    let l11 = (s.m22 - l10 * l10).sqrt();
    let l21 = (s.m32 - l20 * l10) / l11;
    let l22 = (s.m33 - l20 * l20 - l21 * l21).sqrt();
    // `!(x > 0)` also catches NaN from the square root of a negative pivot.
    if !(l00 > 0.0 && l11 > 0.0 && l22 > 0.0) {
        return None;
    }
    // The inverse of a lower triangular matrix is lower triangular.
    let i00 = 1.0 / l00;
    let i11 = 1.0 / l11;
    let i22 = 1.0 / l22;
    let i10 = -l10 * i00 * i11;
    let i21 = -l21 * i11 * i22;
    let i20 = -(l20 * i00 + l21 * i10) * i22;
    let inverse = Matrix3::new(i00, 0.0, 0.0, i10, i11, 0.0, i20, i21, i22);
    inverse.iter().all(|x| x.is_finite()).then_some(inverse)
}

/// A periodic factor's border, `C` columns wide (two or three nodes).
#[derive(Clone, Debug)]
pub(super) struct BorderOf<const C: usize> {
    /// `W = L_B^-1 C`, one 3 x C block row per interior node.
    w: Vec<SMatrix<f64, 3, C>>,
    /// The lower Cholesky factor of the Schur complement `D - W^T W`.
    schur: SMatrix<f64, C, C>,
}

#[derive(Clone, Debug)]
pub(super) enum Border {
    Two(Box<BorderOf<6>>),
    Three(Box<BorderOf<9>>),
}

impl<const C: usize> BorderOf<C> {
    /// The border's part of the forward substitution: solves for the
    /// border's nodes `x[m..]` given the interior's `x[..m]`, in place.
    fn solve(&self, x: &mut [Vector3<f64>], m: usize) -> SVector<f64, C> {
        let mut r = SVector::<f64, C>::from_iterator(x[m..].iter().flat_map(|v| v.iter().copied()));
        for (row, y) in self.w.iter().zip(&x[..m]) {
            r -= row.tr_mul(y);
        }
        // The factor's diagonal is positive, so neither solve can fail.
        let y = self.schur.solve_lower_triangular(&r).unwrap_or(r);
        let solved = self.schur.tr_solve_lower_triangular(&y).unwrap_or(y);
        for (j, v) in x[m..].iter_mut().enumerate() {
            *v = solved.fixed_rows::<3>(3 * j).into_owned();
        }
        solved
    }
}

/// A Cholesky factorization `A = L L^T` of a [`BlockBanded`] matrix.
#[derive(Clone, Debug)]
pub struct Factor {
    pub(super) n: usize,
    pub(super) bandwidth: usize,
    /// `lower[k * bandwidth + d - 1] = L(k, k - d)`.
    pub(super) lower: Vec<Matrix3<f64>>,
    /// `L(k, k)^-1`.
    pub(super) diag_inverse: Vec<Matrix3<f64>>,
    pub(super) border: Option<Border>,
}

impl Factor {
    /// Its storage, for the next factorization.
    pub(super) fn into_blocks(self) -> FactorBlocks {
        let (mut border_two, mut border_three) = (Vec::new(), Vec::new());
        match self.border {
            Some(Border::Two(border)) => border_two = border.w,
            Some(Border::Three(border)) => border_three = border.w,
            None => {}
        }
        FactorBlocks {
            lower: self.lower,
            diag_inverse: self.diag_inverse,
            scratch: Vec::new(),
            border_two,
            border_three,
            free_loop: Default::default(),
        }
    }

    /// Solves `A x = rhs` in place.
    pub fn solve_in_place(&self, x: &mut [Vector3<f64>]) {
        self.solve_watched(x, &Watch::default());
    }

    /// [`Factor::solve_in_place`], ending early, `x` partly solved, when
    /// `watch` says stop (each substitution is one pass over the nodes).
    pub fn solve_watched(&self, x: &mut [Vector3<f64>], watch: &Watch<'_>) {
        assert_eq!(x.len(), self.n);
        let b = self.bandwidth;
        let m = self.diag_inverse.len();
        for k in 0..m {
            if watch.stopped_at(k).is_some() {
                return;
            }
            let mut r = x[k];
            for d in 1..=b.min(k) {
                r -= self.lower[k * b + d - 1] * x[k - d];
            }
            x[k] = self.diag_inverse[k] * r;
        }
        match &self.border {
            None => self.back_substitute(x, m, |_| Vector3::zeros(), watch),
            Some(Border::Two(border)) => {
                let s = border.solve(x, m);
                self.back_substitute(x, m, |k| border.w[k] * s, watch);
            }
            Some(Border::Three(border)) => {
                let s = border.solve(x, m);
                self.back_substitute(x, m, |k| border.w[k] * s, watch);
            }
        }
    }

    /// The backward substitution over the interior nodes `0..m`, less the
    /// border's solution's part `coupling(k)` at node `k`.
    fn back_substitute(
        &self,
        x: &mut [Vector3<f64>],
        m: usize,
        coupling: impl Fn(usize) -> Vector3<f64>,
        watch: &Watch<'_>,
    ) {
        let b = self.bandwidth;
        let bordered = self.border.is_some();
        for k in (0..m).rev() {
            if watch.stopped_at(k).is_some() {
                return;
            }
            let mut r = x[k];
            for d in 1..=b {
                if k + d < m {
                    r -= self.lower[(k + d) * b + d - 1].tr_mul(&x[k + d]);
                }
            }
            if bordered {
                r -= coupling(k);
            }
            x[k] = self.diag_inverse[k].tr_mul(&r);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::motion::testing::{Stream, dense_cholesky_solve};

    /// A random SPD block-banded matrix: diagonally dominant by construction.
    fn random_spd(n: usize, bandwidth: usize, periodic: bool, seed: u64) -> BlockBanded {
        let mut stream = Stream(seed);
        let mut next = || stream.next();
        let mut a = BlockBanded::zeros(n, bandwidth, periodic);
        for k in 0..n {
            for d in 1..=bandwidth {
                if periodic || k + d < n {
                    *a.upper_mut(k, d) = Matrix3::from_fn(|_, _| next());
                }
            }
            let s = Matrix3::from_fn(|_, _| next());
            *a.diag_mut(k) = s * s.transpose() + Matrix3::identity() * 20.0;
        }
        a
    }

    #[test]
    fn a_factorization_into_handed_over_storage_is_the_same() {
        for (bandwidth, periodic) in [(1, false), (2, false), (3, false), (2, true), (3, true)] {
            let a = random_spd(14, bandwidth, periodic, 7);
            let fresh = a.factor().unwrap();
            // The storage of another matrix's factor: stale values in
            // every block.
            let stale = random_spd(14, bandwidth, periodic, 8)
                .factor()
                .unwrap()
                .into_blocks();
            let storage = (stale.lower.as_ptr(), stale.diag_inverse.as_ptr());
            let again = a.factor_watched(&Watch::default(), stale).unwrap();
            let reused = (again.lower.as_ptr(), again.diag_inverse.as_ptr());
            assert_eq!(reused, storage, "bandwidth {bandwidth}");
            let rhs: Vec<Vector3<f64>> =
                (0..14).map(|k| Vector3::new(1.0, k as f64, 0.5)).collect();
            let (mut x, mut y) = (rhs.clone(), rhs);
            fresh.solve_in_place(&mut x);
            again.solve_in_place(&mut y);
            assert_eq!(x, y, "bandwidth {bandwidth} periodic {periodic}");
        }
    }

    #[test]
    fn banded_solve_agrees_with_faer_dense_cholesky() {
        for (n, bandwidth, periodic) in [
            (1, 2, false),
            (2, 2, false),
            (7, 1, false),
            (9, 2, false),
            (5, 1, true),
            (5, 2, true),
            (12, 1, true),
            (17, 2, true),
            (1, 3, false),
            (3, 3, false),
            (4, 3, false),
            (11, 3, false),
            (7, 3, true),
            (8, 3, true),
            (19, 3, true),
        ] {
            let a = random_spd(n, bandwidth, periodic, 17 + n as u64);
            let rhs: Vec<Vector3<f64>> = (0..n)
                .map(|k| Vector3::new(k as f64, 1.0 - k as f64, (k as f64).sin()))
                .collect();
            let mut x = rhs.clone();
            a.factor().unwrap().solve_in_place(&mut x);
            let reference = dense_cholesky_solve(&a.to_dense(), &rhs);
            for (k, v) in x.iter().enumerate() {
                for i in 0..3 {
                    let err = (v[i] - reference[3 * k + i]).abs();
                    assert!(
                        err < 1e-12,
                        "n={n} b={bandwidth} periodic={periodic}: {err}"
                    );
                }
            }
            let back = a.mul(&x);
            for (y, r) in back.iter().zip(&rhs) {
                assert!((y - r).norm() < 1e-11);
            }
        }
    }

    #[test]
    fn the_quadratic_form_is_x_times_a_x_to_the_bit() {
        for (n, bandwidth, periodic) in [
            (9, 1, false),
            (9, 2, false),
            (14, 3, false),
            (9, 2, true),
            (14, 3, true),
        ] {
            let a = random_spd(n, bandwidth, periodic, 11);
            let mut stream = Stream(5);
            let x: Vec<Vector3<f64>> = (0..n)
                .map(|_| Vector3::new(stream.next(), stream.next(), stream.next()))
                .collect();
            let ax = a.mul(&x);
            let direct: f64 = x.iter().zip(&ax).map(|(x, y)| x.dot(y)).sum();
            assert_eq!(
                a.quadratic(&x),
                direct,
                "n={n} b={bandwidth} periodic {periodic}"
            );
            // And with the copy's memory taken over, the same matrix.
            let mut copy = random_spd(5, 1, false, 1);
            copy.copy_from(&a);
            assert_eq!(copy.quadratic(&x), direct);
            copy.reset(n, bandwidth, periodic);
            assert_eq!(copy.quadratic(&x), 0.0);
        }
    }

    #[test]
    fn written_out_cholesky_inverts_the_factor() {
        let a = Matrix3::new(4.0, 1.0, -0.5, 1.0, 3.0, 0.2, -0.5, 0.2, 2.0);
        let inverse = cholesky_inverse(&a).unwrap();
        let l = a.cholesky().unwrap().l();
        assert!((inverse * l - Matrix3::identity()).norm() < 1e-14);
        assert!(cholesky_inverse(&-a).is_none());
    }

    #[test]
    fn indefinite_matrix_is_reported() {
        let mut a = random_spd(6, 2, false, 3);
        *a.diag_mut(4) = -Matrix3::identity();
        assert_eq!(
            a.factor().unwrap_err(),
            FactorError::NotPositiveDefinite { block: 4 }
        );
        let mut p = random_spd(8, 2, true, 4);
        *p.diag_mut(7) = Matrix3::identity() * -30.0;
        assert_eq!(
            p.factor().unwrap_err(),
            FactorError::NotPositiveDefinite { block: 6 }
        );
    }
}
