//! The block-banded SPD solve from the matrix's square root.
//!
//! The E2 Hessian is `H = Y^T Y + S`: `Y` stacks one block of rows per node
//! (the J-weighted second differences of the node increments, up to nine rows
//! touching the node and its two neighbors) and `S` is small (curvature,
//! E1, damping). `H` itself cannot be formed in double precision at fine
//! grids: its entries reach `h^-3` while its smallest eigenvalues are of
//! order `h`, so the rounding of the entries alone moves those eigenvalues
//! by a relative `eps N^3.5` over `N` steps between interpolated keys, and a
//! Cholesky factorization of it loses every digit beyond about 10^5 steps.
//!
//! Here `H = R^T R` is factored without forming `H`: the rows of `Y` are
//! reduced by Householder reflections in a window sliding along the band
//! (the QR factorization of `Y`, whose condition number is only that of the
//! second difference, `N^2`), and the small part `S` is carried along
//! explicitly as a symmetric correction to the window's Schur complement, so
//! that it is never rounded against the large entries. The result is an
//! ordinary lower factor `L = R^T` ([`Factor`]), solved by the same
//! substitutions as a Cholesky factor.
//!
//! A closed motion is cut at an interpolated node: the one row block that
//! couples the nodes on both sides of the cut (the second difference at the
//! cut) is added back exactly by the Sherman-Morrison-Woodbury formula.

use nalgebra::{Matrix3, Matrix6, SMatrix, SVector, Vector3};

use super::banded::{Factor, FactorError};
use crate::motion::watch::Watch;

/// The most rows a row block may have.
pub const MAX_ROWS: usize = 9;

/// Rows of a row block: columns are the three column blocks `m - 1, m, m + 1`.
pub type RowBlock = [[f64; 9]; MAX_ROWS];

type Matrix3x6 = SMatrix<f64, 3, 6>;
type WrapRows = SMatrix<f64, MAX_ROWS, 6>;

/// A matrix `H = sum_m Y_m^T Y_m + sum_k D_k^T D_k + S` on column blocks
/// `0..len` (3 columns each), given block by block.
pub trait SquareRoot {
    fn len(&self) -> usize;
    /// Writes the row block `Y_m` (columns: blocks `m - 1, m, m + 1`, zero
    /// where a block does not exist) and returns its row count.
    fn row_block(&self, m: usize, out: &mut RowBlock) -> usize;
    /// Writes rows that touch only column block `k` (3 columns) and returns
    /// their count (at most 3).
    fn diagonal_rows(&self, k: usize, out: &mut [[f64; 3]; 3]) -> usize;
    /// The small symmetric part: blocks `S(k, k)` and `S(k, k + 1)`.
    fn small(&self, k: usize) -> (Matrix3<f64>, Matrix3<f64>);
    /// Rows coupling column block 0 with column block `len - 2` (a closed
    /// motion's cut): columns 0..3 act on block 0, 3..6 on block `len - 2`.
    fn wrap_rows(&self) -> Option<(usize, WrapRows)> {
        None
    }
}

/// The most rows of the window: the carried triangle, two row blocks (at
/// the first column), the diagonal rows and the cut's penalty rows.
const STACK: usize = 6 + 2 * MAX_ROWS + 6;

/// The window's rows, column by column (so that the reflections run along
/// contiguous memory).
type Stack = [[f64; STACK]; 9];

/// Householder QR of the window's `rows` rows in place: on return its first
/// `min(rows, 9)` rows hold the upper triangular factor. Rows `0..6` must be
/// upper triangular on entry (the carried triangle), so that the reflection
/// of column `j < 6` touches only row `j` and rows `6..`.
fn householder(a: &mut Stack, rows: usize) {
    for j in 0..9.min(rows) {
        let tail = 6.max(j + 1).min(rows);
        let (left, right) = a.split_at_mut(j + 1);
        let column = &mut left[j];
        let head = column[j];
        let tail_squares: f64 = column[tail..rows].iter().map(|x| x * x).sum();
        let squares = head * head + tail_squares;
        let norm = if squares.is_finite() && tail_squares > 1e-280 {
            squares.sqrt()
        } else {
            // Entries near the ends of the exponent range: the norm scaled by
            // the largest entry, so that their squares neither overflow nor vanish.
            let largest = column[tail..rows]
                .iter()
                .fold(0.0f64, |m, x| m.max(x.abs()));
            if largest == 0.0 {
                // Already triangular in this column.
                continue;
            }
            let scale = largest.max(head.abs());
            let scaled: f64 = (head / scale).powi(2)
                + column[tail..rows]
                    .iter()
                    .map(|x| (x / scale).powi(2))
                    .sum::<f64>();
            scale * scaled.sqrt()
        };
        let beta = if head > 0.0 { -norm } else { norm };
        // The reflection 1 - tau v v^T with v = (1, x_tail / (head - beta)).
        let tau = (beta - head) / beta;
        let inverse = 1.0 / (head - beta);
        for x in &mut column[tail..rows] {
            *x *= inverse;
        }
        let v = &column[tail..rows];
        for other in right.iter_mut() {
            let dot = other[j]
                + v.iter()
                    .zip(&other[tail..rows])
                    .map(|(a, b)| a * b)
                    .sum::<f64>();
            let f = tau * dot;
            other[j] -= f;
            for (o, v) in other[tail..rows].iter_mut().zip(v) {
                *o -= f * v;
            }
        }
        column[j] = beta;
        column[tail..rows].fill(0.0);
    }
}

/// The inverse of an upper triangular 3x3 matrix, if its diagonal is nonzero.
fn upper_inverse(r: &Matrix3<f64>) -> Option<Matrix3<f64>> {
    let (a, b, c) = (r.m11, r.m22, r.m33);
    if !(a != 0.0 && b != 0.0 && c != 0.0) {
        return None;
    }
    let i11 = 1.0 / a;
    let i22 = 1.0 / b;
    let i33 = 1.0 / c;
    let i12 = -r.m12 * i11 * i22;
    let i23 = -r.m23 * i22 * i33;
    let i13 = -(r.m13 * i33 + r.m12 * i23) * i11;
    let inverse = Matrix3::new(i11, i12, i13, 0.0, i22, i23, 0.0, 0.0, i33);
    inverse.iter().all(|x| x.is_finite()).then_some(inverse)
}

/// A factorization `H = L L^T` from the square root, plus the cut's rows.
#[derive(Clone, Debug)]
pub struct SquareRootFactor {
    factor: Factor,
    wrap: Option<Wrap>,
}

#[derive(Clone, Debug)]
struct Wrap {
    last: usize,
    /// `V = U^T U - beta 1` on blocks 0 and `last`: the cut's rows `U`, less
    /// the penalty rows `sqrt(beta) 1` the banded part `P` got in their place.
    v: Matrix6<f64>,
    /// `L` with `L L^T = Z`, the 6x6 block of `P^-1`.
    z_root: Matrix6<f64>,
    /// The Cholesky factor of `K = 1 + L^T V L` (positive definite exactly
    /// when `P + E V E^T` is).
    k_root: Matrix6<f64>,
}

/// The penalty `beta` for the cut's rows `U`: their mean squared column.
fn cut_penalty(rows: &WrapRows) -> f64 {
    rows.norm_squared() / 6.0
}

/// Factors `H` from its square root; fails where `H` is not positive
/// definite, or when `watch` says stop.
pub fn factor<S: SquareRoot + ?Sized>(
    system: &S,
    watch: &Watch<'_>,
) -> Result<SquareRootFactor, FactorError> {
    let n = system.len();
    let mut lower = super::zero_blocks(2 * n);
    let mut diag_inverse = super::zero_blocks(n);
    // The window's state: the triangular rows `T` left over for column blocks
    // k, k + 1 and the explicit small part `E` of their Schur complement.
    let mut carry = [[0.0f64; 6]; 6];
    let mut small = Matrix6::<f64>::zeros();
    let mut stack: Stack = [[0.0; STACK]; 9];
    // A closed motion's cut: its rows are left out of the band, and penalty
    // rows `sqrt(beta) 1` on the two blocks they couple keep the band as
    // stiff there as the whole matrix (so that it stays positive definite
    // where the whole does, and its inverse has no soft hinge at the cut).
    let cut = system.wrap_rows();
    let cut_last = cut.map(|(last, _)| last);
    let penalty = cut.map(|(_, rows)| cut_penalty(&rows).sqrt());
    let mut block: RowBlock = [[0.0; 9]; MAX_ROWS];
    for k in 0..n {
        if let Some(stop) = watch.stopped_at(k) {
            return Err(FactorError::Stopped(stop));
        }
        for (i, row) in carry.iter().enumerate() {
            for (j, c) in row.iter().enumerate() {
                stack[j][i] = *c;
            }
            for column in &mut stack[6..] {
                column[i] = 0.0;
            }
        }
        let mut rows = 6;
        let mut push = |rows: &mut usize, row: &[f64], shift: usize| {
            for (j, column) in stack.iter_mut().enumerate() {
                column[*rows] = row.get(j + shift).copied().unwrap_or(0.0);
            }
            *rows += 1;
        };
        if k == 0 {
            // Row block 0 starts at column block -1, which does not exist.
            let count = system.row_block(0, &mut block);
            for row in &block[..count] {
                push(&mut rows, row, 3);
            }
        }
        if k + 1 < n {
            let count = system.row_block(k + 1, &mut block);
            for row in &block[..count] {
                push(&mut rows, row, 0);
            }
        }
        let mut diagonal = [[0.0; 3]; 3];
        let count = system.diagonal_rows(k, &mut diagonal);
        for row in &diagonal[..count] {
            push(&mut rows, row, 0);
        }
        if let Some(root) = penalty.filter(|_| k == 0 || Some(k) == cut_last) {
            for i in 0..3 {
                let mut row = [0.0; 3];
                row[i] = root;
                push(&mut rows, &row, 0);
            }
        }
        householder(&mut stack, rows);
        let r = |i: usize, j: usize| if i < rows { stack[j][i] } else { 0.0 };
        let r11 = Matrix3::from_fn(&r);
        let z = Matrix3x6::from_fn(|i, j| r(i, j + 3));
        // The small part of the window: E, plus S(k, k) and S(k, k + 1).
        let mut e = SMatrix::<f64, 9, 9>::zeros();
        e.fixed_view_mut::<6, 6>(0, 0).copy_from(&small);
        let (s_kk, s_kl) = system.small(k);
        let mut e11 = e.fixed_view::<3, 3>(0, 0) + s_kk;
        e11 = (e11 + e11.transpose()) * 0.5;
        let mut e12 = e.fixed_view::<3, 6>(0, 3).into_owned();
        if k + 1 < n {
            let mut left = e12.fixed_view_mut::<3, 3>(0, 0);
            left += s_kl;
        }
        let e22 = e.fixed_view::<6, 6>(3, 3).into_owned();
        let error = FactorError::NotPositiveDefinite { block: k };
        let r11_inverse = upper_inverse(&r11).ok_or(error)?;
        // Pivot: R11^T (1 + X) R11 with X = R11^-T E11 R11^-1.
        let x = r11_inverse.transpose() * e11 * r11_inverse;
        let x = (x + x.transpose()) * 0.5;
        let u = (Matrix3::identity() + x)
            .cholesky()
            .ok_or(error)?
            .l()
            .transpose();
        let u_inverse = upper_inverse(&u).ok_or(error)?;
        let pivot = u * r11;
        diag_inverse[k] = upper_inverse(&pivot).ok_or(error)?.transpose();
        let delta = r11_inverse.transpose() * e12;
        let y = u_inverse.transpose() * (z + delta);
        for d in 1..=2 {
            if k + d < n {
                lower[(k + d) * 2 + d - 1] = y.fixed_view::<3, 3>(0, 3 * (d - 1)).transpose();
            }
        }
        // The Schur complement of the rest: T_new^T T_new + E_new.
        let v = u_inverse * u_inverse.transpose();
        let q = v * x;
        let zq = z.transpose() * q;
        let vd = v * delta;
        let cross = z.transpose() * vd;
        let mut next = e22 + zq * z - cross - cross.transpose() - delta.transpose() * vd;
        next = (next + next.transpose()) * 0.5;
        // Shift: the new window's blocks k + 1, k + 2 become k, k + 1.
        small = next;
        for (i, row) in carry.iter_mut().enumerate() {
            for (j, c) in row.iter_mut().enumerate() {
                *c = r(i + 3, j + 3);
            }
        }
    }
    let factor = Factor {
        n,
        bandwidth: 2,
        lower,
        diag_inverse,
        border: None,
    };
    let wrap = match cut {
        None => None,
        Some((last, rows)) => {
            assert!(last > 0 && last < n, "the cut's second block is inside");
            let error = FactorError::NotPositiveDefinite { block: last };
            let z = inverse_blocks(&factor, last);
            let z_root = z.cholesky().ok_or(error)?.l();
            let v = rows.transpose() * rows - Matrix6::identity() * cut_penalty(&rows);
            let k = Matrix6::identity() + z_root.transpose() * v * z_root;
            let k = (k + k.transpose()) * 0.5;
            let k_root = k.cholesky().ok_or(error)?.l();
            Some(Wrap {
                last,
                v,
                z_root,
                k_root,
            })
        }
    };
    Ok(SquareRootFactor { factor, wrap })
}

/// The 6x6 block of `P^-1 = L^-T L^-1` on column blocks 0 and `last`:
/// `(L^-1 E)^T (L^-1 E)` with `E` selecting those blocks, in one forward sweep.
fn inverse_blocks(factor: &Factor, last: usize) -> Matrix6<f64> {
    let n = factor.n;
    // y_k = L^-1 E_0 at block k; only the two before are needed.
    let mut previous = [Matrix3::<f64>::zeros(); 2];
    let mut tail = [Matrix3::<f64>::zeros(); 2];
    let mut z = Matrix6::zeros();
    let mut first = Matrix3::zeros();
    for k in 0..n {
        // y_k = L(k, k)^-1 (e_k - sum_d L(k, k - d) y_{k - d}).
        let mut r = if k == 0 {
            Matrix3::identity()
        } else {
            Matrix3::zeros()
        };
        if k >= 1 {
            r -= factor.lower[2 * k] * previous[0];
        }
        if k >= 2 {
            r -= factor.lower[2 * k + 1] * previous[1];
        }
        let y = factor.diag_inverse[k] * r;
        first += y.tr_mul(&y);
        // The second column's sweep starts at `last`.
        let mut s = if k == last {
            Matrix3::identity()
        } else {
            Matrix3::zeros()
        };
        if k > last {
            s -= factor.lower[2 * k] * tail[0];
            if k >= last + 2 {
                s -= factor.lower[2 * k + 1] * tail[1];
            }
        }
        if k >= last {
            let t = factor.diag_inverse[k] * s;
            let cross = y.tr_mul(&t);
            let own = t.tr_mul(&t);
            let mut block = z.fixed_view_mut::<3, 3>(0, 3);
            block += cross;
            let mut block = z.fixed_view_mut::<3, 3>(3, 3);
            block += own;
            tail = [t, tail[0]];
        }
        previous = [y, previous[0]];
    }
    z.fixed_view_mut::<3, 3>(0, 0).copy_from(&first);
    let upper = z.fixed_view::<3, 3>(0, 3).transpose();
    z.fixed_view_mut::<3, 3>(3, 0).copy_from(&upper);
    z
}

impl SquareRootFactor {
    /// Solves `H x = rhs` in place.
    #[cfg(test)]
    pub fn solve_in_place(&self, x: &mut [Vector3<f64>]) {
        self.solve_watched(x, &Watch::default());
    }

    /// [`SquareRootFactor::solve_in_place`], ending early, `x` partly
    /// solved, when `watch` says stop.
    pub fn solve_watched(&self, x: &mut [Vector3<f64>], watch: &Watch<'_>) {
        self.factor.solve_watched(x, watch);
        let Some(wrap) = &self.wrap else { return };
        if watch.stopped().is_some() {
            return;
        }
        // (P + E V E^T)^-1 = P^-1 - P^-1 E V (1 + Z V)^-1 E^T P^-1, and
        // 1 + Z V = L K L^-1.
        let s = SVector::<f64, 6>::from_iterator(x[0].iter().chain(x[wrap.last].iter()).copied());
        let lower = |m: &Matrix6<f64>, b: &SVector<f64, 6>| m.solve_lower_triangular(b);
        let upper = |m: &Matrix6<f64>, b: &SVector<f64, 6>| m.tr_solve_lower_triangular(b);
        let y = lower(&wrap.z_root, &s)
            .and_then(|a| lower(&wrap.k_root, &a))
            .and_then(|a| upper(&wrap.k_root, &a))
            .map(|a| wrap.z_root * a)
            .unwrap_or(s);
        let back = wrap.v * y;
        let mut correction = vec![Vector3::zeros(); x.len()];
        correction[0] = back.fixed_rows::<3>(0).into_owned();
        correction[wrap.last] = back.fixed_rows::<3>(3).into_owned();
        self.factor.solve_watched(&mut correction, watch);
        for (x, c) in x.iter_mut().zip(&correction) {
            *x -= c;
        }
    }
}

/// `w^T H w` from the square root (no rounding against large entries).
#[cfg(test)]
pub fn quadratic<S: SquareRoot + ?Sized>(system: &S, w: &[Vector3<f64>]) -> f64 {
    let n = system.len();
    let mut block: RowBlock = [[0.0; 9]; MAX_ROWS];
    let mut total = 0.0;
    let at = |k: isize| -> Vector3<f64> {
        if k >= 0 && (k as usize) < n {
            w[k as usize]
        } else {
            Vector3::zeros()
        }
    };
    for m in 0..n {
        let count = system.row_block(m, &mut block);
        let x: [f64; 9] = {
            let (a, b, c) = (at(m as isize - 1), at(m as isize), at(m as isize + 1));
            [a.x, a.y, a.z, b.x, b.y, b.z, c.x, c.y, c.z]
        };
        for row in &block[..count] {
            let v: f64 = row.iter().zip(&x).map(|(a, b)| a * b).sum();
            total += v * v;
        }
        let mut diagonal = [[0.0; 3]; 3];
        let count = system.diagonal_rows(m, &mut diagonal);
        for row in &diagonal[..count] {
            let v = row[0] * w[m].x + row[1] * w[m].y + row[2] * w[m].z;
            total += v * v;
        }
        let (s_kk, s_kl) = system.small(m);
        total += w[m].dot(&(s_kk * w[m]));
        if m + 1 < n {
            total += 2.0 * w[m].dot(&(s_kl * w[m + 1]));
        }
    }
    if let Some((last, rows)) = system.wrap_rows() {
        let ends = SVector::<f64, 6>::from_iterator(w[0].iter().chain(w[last].iter()).copied());
        total += (rows * ends).norm_squared();
    }
    total
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::motion::testing::{Stream, dense_cholesky_solve};
    use nalgebra::DMatrix;

    /// A random system stored explicitly.
    struct Random {
        blocks: Vec<(RowBlock, usize)>,
        diagonal: Vec<([[f64; 3]; 3], usize)>,
        small: Vec<(Matrix3<f64>, Matrix3<f64>)>,
        wrap: Option<(usize, WrapRows)>,
    }

    impl Random {
        fn new(n: usize, rows: usize, wrap: bool, seed: u64) -> Random {
            let mut rng = Stream(seed);
            let blocks = (0..n)
                .map(|m| {
                    let mut b = [[0.0; 9]; MAX_ROWS];
                    for row in b.iter_mut().take(rows) {
                        for (j, c) in row.iter_mut().enumerate() {
                            let block = m as isize - 1 + (j / 3) as isize;
                            if block >= 0 && (block as usize) < n {
                                *c = rng.next();
                            }
                        }
                    }
                    (b, rows)
                })
                .collect();
            let diagonal = (0..n)
                .map(|k| {
                    let mut d = [[0.0; 3]; 3];
                    let count = if k % 4 == 1 { 1 } else { 3 };
                    for (i, row) in d.iter_mut().take(count).enumerate() {
                        for (j, c) in row.iter_mut().enumerate() {
                            *c = if i == j { 1.0 } else { 0.0 } + 0.3 * rng.next();
                        }
                    }
                    (d, count)
                })
                .collect();
            // Small and indefinite, but H stays positive definite.
            let small = (0..n)
                .map(|_| {
                    let a = Matrix3::from_fn(|_, _| 0.05 * rng.next());
                    let b = Matrix3::from_fn(|_, _| 0.05 * rng.next());
                    ((a + a.transpose()) * 0.5, b)
                })
                .collect();
            let wrap = wrap.then(|| (n - 2, WrapRows::from_fn(|_, _| rng.next())));
            Random {
                blocks,
                diagonal,
                small,
                wrap,
            }
        }

        fn dense(&self) -> DMatrix<f64> {
            let n = self.len();
            let mut h = DMatrix::zeros(3 * n, 3 * n);
            let mut block = [[0.0; 9]; MAX_ROWS];
            for m in 0..n {
                let count = self.row_block(m, &mut block);
                for row in &block[..count] {
                    let mut full = DMatrix::zeros(1, 3 * n);
                    for (j, c) in row.iter().enumerate() {
                        let col = 3 * m as isize - 3 + j as isize;
                        if col >= 0 && (col as usize) < 3 * n {
                            full[col as usize] = *c;
                        } else {
                            assert_eq!(*c, 0.0);
                        }
                    }
                    h += full.transpose() * &full;
                }
                let mut d = [[0.0; 3]; 3];
                let count = self.diagonal_rows(m, &mut d);
                for row in &d[..count] {
                    for i in 0..3 {
                        for j in 0..3 {
                            h[(3 * m + i, 3 * m + j)] += row[i] * row[j];
                        }
                    }
                }
                let (s, t) = self.small(m);
                for i in 0..3 {
                    for j in 0..3 {
                        h[(3 * m + i, 3 * m + j)] += s[(i, j)];
                        if m + 1 < n {
                            h[(3 * m + i, 3 * m + 3 + j)] += t[(i, j)];
                            h[(3 * m + 3 + j, 3 * m + i)] += t[(i, j)];
                        }
                    }
                }
            }
            if let Some((last, rows)) = self.wrap_rows() {
                let mut full = DMatrix::zeros(MAX_ROWS, 3 * n);
                for i in 0..MAX_ROWS {
                    for j in 0..3 {
                        full[(i, j)] = rows[(i, j)];
                        full[(i, 3 * last + j)] = rows[(i, 3 + j)];
                    }
                }
                h += full.transpose() * &full;
            }
            h
        }
    }

    impl SquareRoot for Random {
        fn len(&self) -> usize {
            self.blocks.len()
        }
        fn row_block(&self, m: usize, out: &mut RowBlock) -> usize {
            *out = self.blocks[m].0;
            self.blocks[m].1
        }
        fn diagonal_rows(&self, k: usize, out: &mut [[f64; 3]; 3]) -> usize {
            *out = self.diagonal[k].0;
            self.diagonal[k].1
        }
        fn small(&self, k: usize) -> (Matrix3<f64>, Matrix3<f64>) {
            self.small[k]
        }
        fn wrap_rows(&self) -> Option<(usize, WrapRows)> {
            self.wrap
        }
    }

    #[test]
    fn square_root_solve_agrees_with_faer_dense_cholesky() {
        for (n, rows, wrap) in [
            (1, 9, false),
            (2, 9, false),
            (3, 3, false),
            (8, 9, false),
            (13, 3, false),
            (4, 9, true),
            (9, 9, true),
            (16, 3, true),
        ] {
            let system = Random::new(n, rows, wrap, 5 + n as u64);
            let dense = system.dense();
            let rhs: Vec<Vector3<f64>> = (0..n)
                .map(|k| Vector3::new(k as f64, 1.0 - k as f64, (k as f64).sin()))
                .collect();
            let mut x = rhs.clone();
            factor(&system, &Watch::default())
                .unwrap()
                .solve_in_place(&mut x);
            let reference = dense_cholesky_solve(&dense, &rhs);
            let scale = reference.iter().fold(1.0f64, |a, b| a.max(b.abs()));
            for (k, v) in x.iter().enumerate() {
                for i in 0..3 {
                    let err = (v[i] - reference[3 * k + i]).abs();
                    assert!(err < 1e-10 * scale, "n={n} rows={rows} wrap={wrap}: {err}");
                }
            }
            let flat = DMatrix::from_iterator(3 * n, 1, x.iter().flat_map(|v| v.iter().copied()));
            let exact = (flat.transpose() * &dense * &flat)[(0, 0)];
            let q = quadratic(&system, &x);
            assert!(
                (q - exact).abs() < 1e-10 * exact.abs().max(1.0),
                "{q} vs {exact}"
            );
        }
    }

    #[test]
    fn indefinite_system_is_reported() {
        let mut system = Random::new(6, 9, false, 1);
        system.small[3].0 = Matrix3::identity() * -1e6;
        assert!(factor(&system, &Watch::default()).is_err());
    }

    /// The scalar E2 matrix of `N` equal steps between two fixed ends, as rows
    /// (second differences, one coordinate per block row) and as the matrix a
    /// Cholesky factorization sees: the square root keeps the solve accurate
    /// where the formed matrix has lost its smallest eigenvalues.
    struct Biharmonic {
        n: usize,
        h: f64,
    }

    impl SquareRoot for Biharmonic {
        fn len(&self) -> usize {
            self.n
        }
        fn row_block(&self, m: usize, out: &mut RowBlock) -> usize {
            // Nodes 0..n are the free nodes 1..n of a grid with fixed ends;
            // the row at free node m is the second difference there.
            let s = self.h.sqrt() / (self.h * self.h);
            *out = [[0.0; 9]; MAX_ROWS];
            for axis in 0..3 {
                if m > 0 {
                    out[axis][axis] = s;
                }
                out[axis][3 + axis] = -2.0 * s;
                if m + 1 < self.n {
                    out[axis][6 + axis] = s;
                }
            }
            3
        }
        fn diagonal_rows(&self, _: usize, _: &mut [[f64; 3]; 3]) -> usize {
            0
        }
        fn small(&self, _: usize) -> (Matrix3<f64>, Matrix3<f64>) {
            (Matrix3::identity() * (-2.0 * self.h), Matrix3::zeros())
        }
    }

    /// The periodic version: nodes 0..n of a loop, node n - 1 fixed (the
    /// cut), positions 0..n - 1 the free nodes; the second difference at the
    /// fixed node wraps around.
    struct PeriodicBiharmonic {
        n: usize,
        h: f64,
    }

    impl PeriodicBiharmonic {
        fn s(&self) -> f64 {
            self.h.sqrt() / (self.h * self.h)
        }
    }

    impl SquareRoot for PeriodicBiharmonic {
        fn len(&self) -> usize {
            self.n
        }
        fn row_block(&self, m: usize, out: &mut RowBlock) -> usize {
            *out = [[0.0; 9]; MAX_ROWS];
            if m + 1 == self.n {
                return 0;
            }
            let s = self.s();
            for axis in 0..3 {
                if m > 0 {
                    out[axis][axis] = s;
                }
                out[axis][3 + axis] = -2.0 * s;
                if m + 2 < self.n {
                    out[axis][6 + axis] = s;
                }
            }
            3
        }
        fn diagonal_rows(&self, k: usize, out: &mut [[f64; 3]; 3]) -> usize {
            if k + 1 == self.n {
                *out = [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]];
                3
            } else {
                0
            }
        }
        fn small(&self, _: usize) -> (Matrix3<f64>, Matrix3<f64>) {
            (Matrix3::zeros(), Matrix3::zeros())
        }
        fn wrap_rows(&self) -> Option<(usize, WrapRows)> {
            let mut u = WrapRows::zeros();
            for axis in 0..3 {
                u[(axis, axis)] = self.s();
                u[(axis, 3 + axis)] = self.s();
            }
            Some((self.n - 2, u))
        }
    }

    #[test]
    fn fine_periodic_fourth_order_problem_keeps_its_digits() {
        for n in [1000, 20_000, 200_000] {
            let h = 1.0 / n as f64;
            let system = PeriodicBiharmonic { n, h };
            let theta = std::f64::consts::TAU * h;
            let symbol = (2.0 - 2.0 * theta.cos()).powi(2) / h.powi(4);
            // Position p is node p + 1 of the loop whose node 0 is fixed.
            let u: Vec<f64> = (0..n)
                .map(|p| (theta * ((p + 1) % n) as f64).sin())
                .collect();
            let mut x: Vec<Vector3<f64>> =
                u.iter().map(|u| Vector3::repeat(h * symbol * u)).collect();
            factor(&system, &Watch::default())
                .unwrap()
                .solve_in_place(&mut x);
            let error = x
                .iter()
                .zip(&u)
                .map(|(x, u)| (x - Vector3::repeat(*u)).amax())
                .fold(0.0, f64::max);
            assert!(error < 1e-4, "{error}");
        }
    }

    #[test]
    fn fine_fourth_order_problem_keeps_its_digits() {
        // u'''' - 2u = f on (0, 1), u = u'' = 0 at the ends, u = sin(pi t):
        // f = (pi^4 - 2) sin(pi t); discretely the same, with the discrete
        // symbol, so that the comparison is with the exact discrete solution.
        let n = 200_000;
        let h = 1.0 / (n + 1) as f64;
        let system = Biharmonic { n, h };
        let theta = std::f64::consts::PI * h;
        let symbol = (2.0 - 2.0 * theta.cos()).powi(2) / h.powi(4) - 2.0;
        let u: Vec<f64> = (1..=n)
            .map(|k| (std::f64::consts::PI * k as f64 * h).sin())
            .collect();
        let mut x: Vec<Vector3<f64>> = u.iter().map(|u| Vector3::repeat(h * symbol * u)).collect();
        factor(&system, &Watch::default())
            .unwrap()
            .solve_in_place(&mut x);
        let error = x
            .iter()
            .zip(&u)
            .map(|(x, u)| (x - Vector3::repeat(*u)).amax())
            .fold(0.0, f64::max);
        assert!(error < 1e-4, "{error}");
    }
}
