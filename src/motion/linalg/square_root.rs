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
//! With E3 the rows are also the third differences, touching four nodes
//! (block bandwidth 3): the formed E3 matrix's entries reach `h^-5` and its
//! condition number `N^6`, its rows' only `N^3`.
//!
//! Here `H = R^T R` is factored without forming `H`: the rows of `Y` are
//! reduced by Householder reflections in a window sliding along the band
//! (the QR factorization of `Y`, whose condition number is only that of the
//! second or third difference, `N^2` or `N^3`), and the small part `S` is
//! carried along explicitly as a symmetric correction to the window's Schur
//! complement, so that it is never rounded against the large entries. The
//! result is an ordinary lower factor `L = R^T` ([`Factor`]), solved by the
//! same substitutions as a Cholesky factor. One implementation serves both
//! bandwidths, its window's sizes as const parameters ([`factor_band`]).
//!
//! A closed motion is cut at an interpolated node: the rows that couple the
//! nodes on both sides of the cut (those whose stencil crosses it: E2's
//! second difference at the cut, E3's two third differences around it) are
//! added back exactly by the Sherman-Morrison-Woodbury formula.

use std::cell::RefCell;
use std::ops::Range;

use nalgebra::{DMatrix, DVectorViewMut, Matrix3, SMatrix, Vector3};

use super::FactorBlocks;
use super::banded::{Factor, FactorError, MAX_BANDWIDTH};
use crate::motion::watch::Watch;

/// The most rows a row block may have: E3's nine and E2's nine (the
/// rotations' J-weighted rows, when both energies are present).
pub const MAX_ROWS: usize = 18;

/// The most columns of a row block: four column blocks (E3).
pub const MAX_COLUMNS: usize = 12;

/// Rows of a row block: columns are the column blocks `m - 1, m, ..,
/// m + bandwidth - 1` (E2: `m - 1, m, m + 1`; the columns past them zero).
pub type RowBlock = [[f64; MAX_COLUMNS]; MAX_ROWS];

/// The rows of a closed motion's cut ([`SquareRoot::cut_rows`]): their
/// columns act on column blocks `0 .. b - 1` and then `n - b .. n - 1`
/// ([`cut_blocks`]), `6 (b - 1)` columns in all.
pub type CutRows = DMatrix<f64>;

/// A matrix `H = sum_m Y_m^T Y_m + sum_k D_k^T D_k + S` on column blocks
/// `0..len` (3 columns each), given block by block.
pub trait SquareRoot {
    fn len(&self) -> usize;
    /// The block bandwidth of `H`: 2 (rows over three column blocks) or 3
    /// (rows over four).
    fn bandwidth(&self) -> usize {
        2
    }
    /// Writes the row block `Y_m` (columns: blocks `m - 1 .. m + bandwidth
    /// - 1`, zero where a block does not exist) and returns its row count.
    fn row_block(&self, m: usize, out: &mut RowBlock) -> usize;
    /// Writes rows that touch only column block `k` (3 columns) and returns
    /// their count (at most 3).
    fn diagonal_rows(&self, k: usize, out: &mut [[f64; 3]; 3]) -> usize;
    /// The small symmetric part: blocks `S(k, k)` and `S(k, k + 1)`.
    fn small(&self, k: usize) -> (Matrix3<f64>, Matrix3<f64>);
    /// The rows coupling the column blocks on both sides of a closed
    /// motion's cut, on [`cut_blocks`]; `None` when open.
    fn cut_rows(&self) -> Option<CutRows> {
        None
    }
}

/// The most columns of a cut's rows: `b - 1` blocks on each side.
const CUT_COLUMNS: usize = 2 * 3 * (MAX_BANDWIDTH - 1);

/// The column blocks a cut's rows act on, for `n` blocks and bandwidth
/// `b`: the first `b - 1` and the last `b - 1` before block `n - 1` (the
/// cut's own node, interpolated, so fixed). A row over `b + 1` consecutive
/// blocks of the loop that crosses from block `n - 1` to block 0 reaches
/// no further on either side.
pub fn cut_blocks(n: usize, b: usize) -> std::iter::Chain<Range<usize>, Range<usize>> {
    (0..b - 1).chain(n - b..n - 1)
}

/// The most rows of the window: the carried triangle, two row blocks (at
/// the first column), the diagonal rows and the cut's penalty rows.
const STACK: usize = 9 + 2 * MAX_ROWS + 6;

/// The window's rows over its `W` columns, row by row: a reflection updates
/// all the columns right of its own together, one row at a time, so that
/// neighboring columns' dot products and updates run side by side in
/// vector registers.
type Stack<const W: usize> = [[f64; W]; STACK];

/// Householder QR of the window's `rows` rows in place: on return its first
/// `min(rows, W)` rows hold the upper triangular factor. Rows `0..C` must be
/// upper triangular on entry (the carried triangle), so that the reflection
/// of column `j < C` touches only row `j` and rows `C..`.
#[inline(always)]
fn householder<const C: usize, const W: usize>(a: &mut Stack<W>, rows: usize) {
    // Each column's reflection with the column's index a constant, so that
    // its loops over the columns right of it have fixed trip counts.
    const { assert!(W <= 12) };
    macro_rules! columns {
        ($($j:literal)*) => {
            $(
                if $j < W.min(rows) {
                    reflect::<C, W, $j>(a, rows);
                }
            )*
        };
    }
    columns!(0 1 2 3 4 5 6 7 8 9 10 11);
}

/// The reflection of column `J` of [`householder`].
#[inline(always)]
fn reflect<const C: usize, const W: usize, const J: usize>(a: &mut Stack<W>, rows: usize) {
    let tail = C.max(J + 1).min(rows);
    let (upper, lower) = a.split_at_mut(tail);
    let head_row = &mut upper[J];
    let tail_rows = &mut lower[..rows - tail];
    let head = head_row[J];
    // The tail's squares and its dot products with the other columns, each
    // summed in two halves (even and odd rows): they depend only on the
    // column as it stands, so they run alongside each other and ahead of
    // the square root and divisions, and the halves halve the chains of
    // dependent additions every reflection waits for.
    let (mut even_squares, mut odd_squares) = (0.0, 0.0);
    let (mut even, mut odd) = ([0.0; W], [0.0; W]);
    let mut pairs = tail_rows.chunks_exact(2);
    for pair in &mut pairs {
        let (x, y) = (pair[0][J], pair[1][J]);
        even_squares += x * x;
        odd_squares += y * y;
        for c in J + 1..W {
            even[c] += x * pair[0][c];
            odd[c] += y * pair[1][c];
        }
    }
    if let [row] = pairs.remainder() {
        let x = row[J];
        even_squares += x * x;
        for c in J + 1..W {
            even[c] += x * row[c];
        }
    }
    let tail_squares = even_squares + odd_squares;
    let squares = head * head + tail_squares;
    let norm = if squares.is_finite() && tail_squares > 1e-280 {
        squares.sqrt()
    } else {
        // Entries near the ends of the exponent range: the norm scaled by
        // the largest entry, so that their squares neither overflow nor vanish.
        let largest = tail_rows.iter().fold(0.0f64, |m, row| m.max(row[J].abs()));
        if largest == 0.0 {
            // Already triangular in this column.
            return;
        }
        let scale = largest.max(head.abs());
        let mut scaled = (head / scale).powi(2);
        for row in tail_rows.iter() {
            scaled += (row[J] / scale).powi(2);
        }
        scale * scaled.sqrt()
    };
    let beta = if head > 0.0 { -norm } else { norm };
    // The reflection 1 - u u^T / (beta (beta - head)) with u = x - beta e_J
    // (x the column): column c's coefficient is -s_c / beta with
    // s_c = a_Jc + (x_tail . a_c) / (head - beta), which changes the head
    // row by -tau s_c, tau = (beta - head) / beta, and row r of the tail
    // by x_r s_c / beta.
    let inverse = 1.0 / (head - beta);
    let beta_inverse = 1.0 / beta;
    let tau = (beta - head) * beta_inverse;
    let mut weights = [0.0; W];
    for c in J + 1..W {
        let s = head_row[c] + (even[c] + odd[c]) * inverse;
        head_row[c] -= tau * s;
        weights[c] = s * beta_inverse;
    }
    for row in tail_rows.iter_mut() {
        let x = row[J];
        for c in J + 1..W {
            row[c] += x * weights[c];
        }
        row[J] = 0.0;
    }
    head_row[J] = beta;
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
    /// The memory of a closed grid's solve's correction, kept from one
    /// factorization to the next ([`FactorBlocks`]).
    scratch: RefCell<Vec<Vector3<f64>>>,
}

#[derive(Clone, Debug)]
struct Wrap {
    /// The column blocks the cut's rows act on ([`cut_blocks`]).
    blocks: Vec<usize>,
    /// `V = U^T U - beta 1` on those blocks: the cut's rows `U`, less the
    /// penalty rows `sqrt(beta) 1` the banded part `P` got in their place.
    v: DMatrix<f64>,
    /// `L` with `L L^T = Z`, the blocks' part of `P^-1`.
    z_root: DMatrix<f64>,
    /// The Cholesky factor of `K = 1 + L^T V L` (positive definite exactly
    /// when `P + E V E^T` is).
    k_root: DMatrix<f64>,
}

/// The penalty `beta` for the cut's rows `U`: their mean squared column.
fn cut_penalty(rows: &CutRows) -> f64 {
    rows.norm_squared() / rows.ncols() as f64
}

/// Factors `H` from its square root; fails where `H` is not positive
/// definite, or when `watch` says stop.
pub fn factor<S: SquareRoot + ?Sized>(
    system: &S,
    watch: &Watch<'_>,
    blocks: FactorBlocks,
) -> Result<SquareRootFactor, FactorError> {
    #[cfg(target_arch = "x86_64")]
    if std::is_x86_feature_detected!("avx2") {
        // SAFETY: the processor has just been found to have AVX2.
        return unsafe { factor_wide(system, watch, blocks) };
    }
    factor_bandwidth(system, watch, blocks)
}

/// [`factor_bandwidth`] compiled for AVX2: four doubles to a vector
/// register, where the baseline x86-64 has two, in the reflections' and the
/// small part's loops. Rust never fuses a multiplication with an addition
/// on its own, so both builds round every operation alike and their
/// factors agree to the bit (tested).
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
unsafe fn factor_wide<S: SquareRoot + ?Sized>(
    system: &S,
    watch: &Watch<'_>,
    blocks: FactorBlocks,
) -> Result<SquareRootFactor, FactorError> {
    factor_bandwidth(system, watch, blocks)
}

#[inline(always)]
fn factor_bandwidth<S: SquareRoot + ?Sized>(
    system: &S,
    watch: &Watch<'_>,
    blocks: FactorBlocks,
) -> Result<SquareRootFactor, FactorError> {
    match system.bandwidth() {
        2 => factor_band::<S, 6, 9>(system, watch, blocks),
        3 => factor_band::<S, 9, 12>(system, watch, blocks),
        b => panic!("no square root of bandwidth {b}"),
    }
}

/// [`factor`] for bandwidth `b = C / 3`: the carried triangle and small part
/// have `C = 3 b` columns (column blocks `k .. k + b - 1`), the window
/// `W = C + 3` (blocks `k .. k + b`).
#[inline(always)]
fn factor_band<S: SquareRoot + ?Sized, const C: usize, const W: usize>(
    system: &S,
    watch: &Watch<'_>,
    blocks: FactorBlocks,
) -> Result<SquareRootFactor, FactorError> {
    debug_assert_eq!(W, C + 3);
    let b = C / 3;
    let n = system.len();
    let scratch = RefCell::new(blocks.scratch);
    let mut lower = FactorBlocks::sized(blocks.lower, b * n);
    let mut diag_inverse = FactorBlocks::sized(blocks.diag_inverse, n);
    // The window's state: the triangular rows `T` left over for column blocks
    // k .. k + b - 1 and the explicit small part `E` of their Schur complement.
    let mut carry = [[0.0f64; C]; C];
    let mut small = SMatrix::<f64, C, C>::zeros();
    let mut stack: Stack<W> = [[0.0; W]; STACK];
    // A closed motion's cut: its rows are left out of the band, and penalty
    // rows `sqrt(beta) 1` on the blocks they couple keep the band as
    // stiff there as the whole matrix (so that it stays positive definite
    // where the whole does, and its inverse has no soft hinge at the cut).
    let cut = system.cut_rows();
    let blocks: Vec<usize> = cut_blocks(n, b).collect();
    let penalty = cut.as_ref().map(|rows| cut_penalty(rows).sqrt());
    let mut block: RowBlock = [[0.0; MAX_COLUMNS]; MAX_ROWS];
    for k in 0..n {
        if let Some(stop) = watch.stopped_at(k) {
            return Err(FactorError::Stopped(stop));
        }
        for (row, c) in stack.iter_mut().zip(&carry) {
            row[..C].copy_from_slice(c);
            row[C..].fill(0.0);
        }
        let mut rows = C;
        let mut push = |rows: &mut usize, row: &[f64], shift: usize| {
            let source = &row[shift.min(row.len())..];
            let used = source.len().min(W);
            let target = &mut stack[*rows];
            target[..used].copy_from_slice(&source[..used]);
            target[used..].fill(0.0);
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
        if let Some(root) = penalty.filter(|_| blocks.contains(&k)) {
            for i in 0..3 {
                let mut row = [0.0; 3];
                row[i] = root;
                push(&mut rows, &row, 0);
            }
        }
        householder::<C, W>(&mut stack, rows);
        let r = |i: usize, j: usize| if i < rows { stack[i][j] } else { 0.0 };
        let r11 = Matrix3::from_fn(&r);
        let z = SMatrix::<f64, 3, C>::from_fn(|i, j| r(i, j + 3));
        let (s_kk, s_kl) = system.small(k);
        let zero = |m: &[f64]| m.iter().all(|x| *x == 0.0);
        if zero(small.as_slice()) && zero(s_kk.as_slice()) && zero(s_kl.as_slice()) {
            // No small part (a flat system without E1 or keys between
            // nodes): the window's rows are the factor's, and the small part
            // stays zero (what the general case below computes, exactly).
            let error = FactorError::NotPositiveDefinite { block: k };
            diag_inverse[k] = upper_inverse(&r11).ok_or(error)?.transpose();
            for d in 1..=b {
                if k + d < n {
                    lower[(k + d) * b + d - 1] = z.fixed_view::<3, 3>(0, 3 * (d - 1)).transpose();
                }
            }
        } else {
            // The small part of the window: E (on blocks k .. k + b - 1, zero on
            // block k + b), plus S(k, k) and S(k, k + 1).
            let mut e11 = small.fixed_view::<3, 3>(0, 0) + s_kk;
            e11 = (e11 + e11.transpose()) * 0.5;
            let mut e12 =
                SMatrix::<f64, 3, C>::from_fn(
                    |i, j| if j + 3 < C { small[(i, j + 3)] } else { 0.0 },
                );
            if k + 1 < n {
                let mut left = e12.fixed_view_mut::<3, 3>(0, 0);
                left += s_kl;
            }
            let e22 = SMatrix::<f64, C, C>::from_fn(|i, j| {
                if i + 3 < C && j + 3 < C {
                    small[(i + 3, j + 3)]
                } else {
                    0.0
                }
            });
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
            for d in 1..=b {
                if k + d < n {
                    lower[(k + d) * b + d - 1] = y.fixed_view::<3, 3>(0, 3 * (d - 1)).transpose();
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
            small = next;
        }
        // Shift: the new window's blocks k + 1 .. k + b become k .. k + b - 1.
        for (i, row) in carry.iter_mut().enumerate() {
            for (j, c) in row.iter_mut().enumerate() {
                *c = r(i + 3, j + 3);
            }
        }
    }
    let factor = Factor {
        n,
        bandwidth: b,
        lower,
        diag_inverse,
        border: None,
    };
    let wrap = match cut {
        None => None,
        Some(rows) => {
            assert!(
                n > 2 * b && rows.ncols() == 3 * blocks.len(),
                "the cut's blocks are distinct and inside"
            );
            let error = FactorError::NotPositiveDefinite { block: n - 1 };
            let z = inverse_blocks(&factor, &blocks);
            let z_root = z.cholesky().ok_or(error)?.l();
            let size = rows.ncols();
            let v = rows.transpose() * &rows - DMatrix::identity(size, size) * cut_penalty(&rows);
            let k = DMatrix::identity(size, size) + z_root.transpose() * &v * &z_root;
            let k = (&k + k.transpose()) * 0.5;
            let k_root = k.cholesky().ok_or(error)?.l();
            Some(Wrap {
                blocks,
                v,
                z_root,
                k_root,
            })
        }
    };
    Ok(SquareRootFactor {
        factor,
        wrap,
        scratch,
    })
}

/// The block of `P^-1 = L^-T L^-1` on the column blocks `blocks`
/// (ascending): `(L^-1 E)^T (L^-1 E)` with `E` selecting them, in one
/// forward sweep. The sweep's column for block `j` is zero before `j`, so
/// over most of the band only the first blocks' columns are carried.
fn inverse_blocks(factor: &Factor, blocks: &[usize]) -> DMatrix<f64> {
    const MAX_BLOCKS: usize = 2 * (MAX_BANDWIDTH - 1);
    let n = factor.n;
    let b = factor.bandwidth;
    let count = blocks.len();
    assert!(count <= MAX_BLOCKS && b <= MAX_BANDWIDTH);
    // y_{k - d} for d = 1..=b, by column block of `blocks` (fixed arrays:
    // this sweep runs over every node at every factorization).
    let mut previous = [[Matrix3::<f64>::zeros(); MAX_BLOCKS]; MAX_BANDWIDTH];
    let mut z = [[Matrix3::<f64>::zeros(); MAX_BLOCKS]; MAX_BLOCKS];
    let mut active = 0;
    for k in blocks[0]..n {
        // y_k = L(k, k)^-1 (e_k - sum_d L(k, k - d) y_{k - d}), for the
        // blocks the sweep has reached.
        while active < count && blocks[active] <= k {
            active += 1;
        }
        let mut y = [Matrix3::<f64>::zeros(); MAX_BLOCKS];
        for (i, yi) in y.iter_mut().enumerate().take(active) {
            let mut r = if blocks[i] == k {
                Matrix3::identity()
            } else {
                Matrix3::zeros()
            };
            for d in 1..=b.min(k) {
                r -= factor.lower[k * b + d - 1] * previous[d - 1][i];
            }
            *yi = factor.diag_inverse[k] * r;
        }
        for i in 0..active {
            for j in i..active {
                z[i][j] += y[i].tr_mul(&y[j]);
            }
        }
        previous.copy_within(0..MAX_BANDWIDTH - 1, 1);
        previous[0] = y;
    }
    DMatrix::from_fn(3 * count, 3 * count, |r, c| {
        let (i, j) = (r / 3, c / 3);
        if i <= j {
            z[i][j][(r % 3, c % 3)]
        } else {
            z[j][i][(c % 3, r % 3)]
        }
    })
}

impl SquareRootFactor {
    /// Its storage, for the next factorization.
    pub(super) fn into_blocks(self) -> FactorBlocks {
        FactorBlocks {
            scratch: self.scratch.into_inner(),
            ..self.factor.into_blocks()
        }
    }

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
        // 1 + Z V = L K L^-1. (On the stack: a refinement solves several
        // times an iteration.)
        let m = 3 * wrap.blocks.len();
        let mut s = [0.0; CUT_COLUMNS];
        for (i, &j) in wrap.blocks.iter().enumerate() {
            s[3 * i..3 * i + 3].copy_from_slice(x[j].as_slice());
        }
        let mut a = s;
        let mut a = DVectorViewMut::from_slice(&mut a[..m], m);
        let solved = wrap.z_root.solve_lower_triangular_mut(&mut a)
            && wrap.k_root.solve_lower_triangular_mut(&mut a)
            && wrap.k_root.tr_solve_lower_triangular_mut(&mut a);
        let mut y = s;
        let mut y = DVectorViewMut::from_slice(&mut y[..m], m);
        if solved {
            y.gemv(1.0, &wrap.z_root, &a, 0.0);
        }
        let mut back = [0.0; CUT_COLUMNS];
        let mut back = DVectorViewMut::from_slice(&mut back[..m], m);
        back.gemv(1.0, &wrap.v, &y, 0.0);
        let correction = &mut *self.scratch.borrow_mut();
        correction.clear();
        correction.resize(x.len(), Vector3::zeros());
        for (i, &j) in wrap.blocks.iter().enumerate() {
            correction[j] = back.fixed_rows::<3>(3 * i).into_owned();
        }
        self.factor.solve_watched(correction, watch);
        for (x, c) in x.iter_mut().zip(correction.iter()) {
            *x -= c;
        }
    }
}

/// `H x` from the square root, `x` in position order, into `out`: the
/// rows' `Y^T (Y x)` and the small part, never rounding the small part
/// against the large entries of a formed `H` (so it is as accurate as the
/// rows themselves where the factor, through its Schur complements, is not:
/// `crate::motion::newton_system::NewtonMatrix::refine`). `cut` is the
/// system's [`SquareRoot::cut_rows`], which a caller with several products
/// to take asks for once (they are built anew on each call).
pub fn multiply<S: SquareRoot + ?Sized>(
    system: &S,
    cut: Option<&CutRows>,
    x: &[Vector3<f64>],
    out: &mut Vec<Vector3<f64>>,
) {
    let n = system.len();
    let b = system.bandwidth();
    out.clear();
    out.resize(n, Vector3::zeros());
    let mut block: RowBlock = [[0.0; MAX_COLUMNS]; MAX_ROWS];
    // Column block `m - 1 + slot` of row block `m` (zero off the ends).
    let column = |m: usize, slot: usize| (m + slot).checked_sub(1).filter(|&j| j < n);
    for m in 0..n {
        let count = system.row_block(m, &mut block);
        let mut local = [0.0; MAX_COLUMNS];
        for slot in 0..=b {
            if let Some(j) = column(m, slot) {
                local[3 * slot..3 * slot + 3].copy_from_slice(x[j].as_slice());
            }
        }
        let mut back = [0.0; MAX_COLUMNS];
        for row in &block[..count] {
            let v: f64 = row.iter().zip(&local).map(|(a, b)| a * b).sum();
            for (back, a) in back.iter_mut().zip(row) {
                *back += a * v;
            }
        }
        for slot in 0..=b {
            if let Some(j) = column(m, slot) {
                out[j] += Vector3::new(back[3 * slot], back[3 * slot + 1], back[3 * slot + 2]);
            }
        }
        let mut diagonal = [[0.0; 3]; 3];
        let count = system.diagonal_rows(m, &mut diagonal);
        for row in &diagonal[..count] {
            let row = Vector3::new(row[0], row[1], row[2]);
            out[m] += row * row.dot(&x[m]);
        }
        let (s_kk, s_kl) = system.small(m);
        out[m] += s_kk * x[m];
        if m + 1 < n {
            out[m] += s_kl * x[m + 1];
            out[m + 1] += s_kl.tr_mul(&x[m]);
        }
    }
    if let Some(rows) = cut {
        // `U^T (U x)` on the cut's blocks, row by row (no allocation: a
        // refinement takes several products an iteration).
        let blocks = cut_blocks(n, b);
        let mut ends = [0.0; CUT_COLUMNS];
        for (i, j) in blocks.clone().enumerate() {
            ends[3 * i..3 * i + 3].copy_from_slice(x[j].as_slice());
        }
        let mut back = [0.0; CUT_COLUMNS];
        for row in rows.row_iter() {
            let v: f64 = row.iter().zip(&ends).map(|(a, e)| a * e).sum();
            for (back, a) in back.iter_mut().zip(row.iter()) {
                *back += a * v;
            }
        }
        for (i, j) in blocks.enumerate() {
            out[j] += Vector3::new(back[3 * i], back[3 * i + 1], back[3 * i + 2]);
        }
    }
}

/// `w^T H w` from the square root ([`multiply`]), `w` in position order.
pub fn quadratic<S: SquareRoot + ?Sized>(system: &S, w: &[Vector3<f64>]) -> f64 {
    let mut product = Vec::new();
    multiply(system, system.cut_rows().as_ref(), w, &mut product);
    w.iter().zip(&product).map(|(w, p)| w.dot(p)).sum()
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::motion::testing::{Stream, dense_cholesky_solve};

    /// A random system stored explicitly.
    struct Random {
        bandwidth: usize,
        blocks: Vec<(RowBlock, usize)>,
        diagonal: Vec<([[f64; 3]; 3], usize)>,
        small: Vec<(Matrix3<f64>, Matrix3<f64>)>,
        wrap: Option<CutRows>,
    }

    impl Random {
        fn new(n: usize, bandwidth: usize, rows: usize, wrap: bool, seed: u64) -> Random {
            let mut rng = Stream(seed);
            let blocks = (0..n)
                .map(|m| {
                    let mut b = [[0.0; MAX_COLUMNS]; MAX_ROWS];
                    for row in b.iter_mut().take(rows) {
                        for (j, c) in row.iter_mut().enumerate().take(3 * bandwidth + 3) {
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
            let columns = 6 * (bandwidth - 1);
            let wrap = wrap.then(|| CutRows::from_fn(2 * rows, columns, |_, _| rng.next()));
            Random {
                bandwidth,
                blocks,
                diagonal,
                small,
                wrap,
            }
        }

        fn dense(&self) -> DMatrix<f64> {
            let n = self.len();
            let mut h = DMatrix::zeros(3 * n, 3 * n);
            let mut block = [[0.0; MAX_COLUMNS]; MAX_ROWS];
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
            if let Some(rows) = self.cut_rows() {
                let blocks: Vec<usize> = cut_blocks(n, self.bandwidth).collect();
                let mut full = DMatrix::zeros(rows.nrows(), 3 * n);
                for (b, &j) in blocks.iter().enumerate() {
                    for i in 0..rows.nrows() {
                        for c in 0..3 {
                            full[(i, 3 * j + c)] = rows[(i, 3 * b + c)];
                        }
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
        fn bandwidth(&self) -> usize {
            self.bandwidth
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
        fn cut_rows(&self) -> Option<CutRows> {
            self.wrap.clone()
        }
    }

    #[test]
    fn square_root_solve_agrees_with_faer_dense_cholesky() {
        for (n, bandwidth, rows, wrap) in [
            (1, 2, 9, false),
            (2, 2, 9, false),
            (3, 2, 3, false),
            (8, 2, 9, false),
            (13, 2, 3, false),
            (5, 2, 9, true),
            (9, 2, 9, true),
            (16, 2, 3, true),
            (1, 3, 9, false),
            (2, 3, 18, false),
            (3, 3, 3, false),
            (4, 3, 12, false),
            (9, 3, 18, false),
            (14, 3, 6, false),
            (7, 3, 9, true),
            (10, 3, 18, true),
            (17, 3, 6, true),
        ] {
            let system = Random::new(n, bandwidth, rows, wrap, 5 + n as u64);
            let dense = system.dense();
            let rhs: Vec<Vector3<f64>> = (0..n)
                .map(|k| Vector3::new(k as f64, 1.0 - k as f64, (k as f64).sin()))
                .collect();
            let mut x = rhs.clone();
            factor(&system, &Watch::default(), FactorBlocks::default())
                .unwrap()
                .solve_in_place(&mut x);
            // Factored again into the storage of another system's factor
            // of the same size (stale values in every block): the same
            // factor, in that storage.
            let other = Random::new(n, bandwidth, rows, wrap, 99 + n as u64);
            let stale = factor(&other, &Watch::default(), FactorBlocks::default())
                .unwrap()
                .into_blocks();
            let storage = (stale.lower.as_ptr(), stale.diag_inverse.as_ptr());
            let again = factor(&system, &Watch::default(), stale).unwrap();
            let reused = (
                again.factor.lower.as_ptr(),
                again.factor.diag_inverse.as_ptr(),
            );
            assert_eq!(reused, storage, "n={n} b={bandwidth}");
            let mut y = rhs.clone();
            again.solve_in_place(&mut y);
            assert_eq!(x, y, "n={n} b={bandwidth} rows={rows} wrap={wrap}");
            let reference = dense_cholesky_solve(&dense, &rhs);
            let scale = reference.iter().fold(1.0f64, |a, b| a.max(b.abs()));
            for (k, v) in x.iter().enumerate() {
                for i in 0..3 {
                    let err = (v[i] - reference[3 * k + i]).abs();
                    assert!(
                        err < 1e-10 * scale,
                        "n={n} b={bandwidth} rows={rows} wrap={wrap}: {err}"
                    );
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
        for bandwidth in [2, 3] {
            let mut system = Random::new(6, bandwidth, 9, false, 1);
            system.small[3].0 = Matrix3::identity() * -1e6;
            assert!(factor(&system, &Watch::default(), FactorBlocks::default()).is_err());
        }
    }

    /// The factorization compiled for AVX2 rounds as the baseline's does:
    /// the same factor to the bit, for both bandwidths, open and cut, with
    /// and without a small part.
    #[cfg(target_arch = "x86_64")]
    #[test]
    fn wide_and_baseline_factors_agree_to_the_bit() {
        if !std::is_x86_feature_detected!("avx2") {
            eprintln!("no AVX2 here: only the baseline build runs");
            return;
        }
        for (n, bandwidth, rows, wrap, small) in [
            (13, 2, 9, false, true),
            (16, 2, 3, true, true),
            (40, 2, 9, false, false),
            (14, 3, 18, false, true),
            (17, 3, 6, true, true),
            (30, 3, 9, true, false),
        ] {
            let mut system = Random::new(n, bandwidth, rows, wrap, 11 + n as u64);
            if !small {
                system.small.fill((Matrix3::zeros(), Matrix3::zeros()));
            }
            let watch = Watch::default();
            let baseline = factor_bandwidth(&system, &watch, FactorBlocks::default()).unwrap();
            // SAFETY: AVX2 was detected above.
            let wide = unsafe { factor_wide(&system, &watch, FactorBlocks::default()) }.unwrap();
            let bits = |f: &SquareRootFactor| -> Vec<u64> {
                let blocks = f.factor.lower.iter().chain(&f.factor.diag_inverse);
                let mut bits: Vec<u64> =
                    blocks.flat_map(|m| m.iter().map(|x| x.to_bits())).collect();
                if let Some(w) = &f.wrap {
                    bits.extend(w.k_root.iter().chain(w.z_root.iter()).map(|x| x.to_bits()));
                }
                bits
            };
            assert_eq!(
                bits(&baseline),
                bits(&wide),
                "n={n} b={bandwidth} wrap={wrap}"
            );
        }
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
            *out = [[0.0; MAX_COLUMNS]; MAX_ROWS];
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

    /// The periodic version, of order 2 (E2) or 3 (E3): nodes 0..n of a
    /// loop, node n - 1 fixed (the cut), positions 0..n - 1 the free nodes;
    /// the differences whose stencils cross the fixed node wrap around.
    struct Periodic {
        n: usize,
        h: f64,
        order: usize,
    }

    impl Periodic {
        /// The difference's stencil on positions `p - 1 ..`, times `sqrt(h) /
        /// h^order`.
        fn stencil(&self) -> (Vec<f64>, f64) {
            let s = self.h.sqrt() / self.h.powi(self.order as i32);
            match self.order {
                2 => (vec![1.0, -2.0, 1.0], s),
                _ => (vec![-1.0, 3.0, -3.0, 1.0], s),
            }
        }

        /// Whether the row at position `p` reaches past position n - 1.
        fn wraps(&self, p: usize) -> bool {
            p + self.order > self.n
        }
    }

    impl SquareRoot for Periodic {
        fn len(&self) -> usize {
            self.n
        }
        fn bandwidth(&self) -> usize {
            self.order
        }
        fn row_block(&self, p: usize, out: &mut RowBlock) -> usize {
            *out = [[0.0; MAX_COLUMNS]; MAX_ROWS];
            if self.wraps(p) {
                return 0;
            }
            let (stencil, s) = self.stencil();
            for (slot, c) in stencil.iter().enumerate() {
                let q = p as isize - 1 + slot as isize;
                if q < 0 || q as usize >= self.n - 1 {
                    continue;
                }
                for axis in 0..3 {
                    out[axis][3 * slot + axis] = s * c;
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
        fn cut_rows(&self) -> Option<CutRows> {
            let (n, b) = (self.n, self.order);
            let blocks: Vec<usize> = cut_blocks(n, b).collect();
            let (stencil, s) = self.stencil();
            let wrapping: Vec<usize> = (0..n).filter(|&p| self.wraps(p)).collect();
            let mut u = CutRows::zeros(3 * wrapping.len(), 3 * blocks.len());
            for (r, &p) in wrapping.iter().enumerate() {
                for (slot, c) in stencil.iter().enumerate() {
                    let q = (p + slot + n - 1) % n;
                    let Some(column) = blocks.iter().position(|&j| j == q) else {
                        assert_eq!(q, n - 1, "only the cut is left out");
                        continue;
                    };
                    for axis in 0..3 {
                        u[(3 * r + axis, 3 * column + axis)] = s * c;
                    }
                }
            }
            Some(u)
        }
    }

    #[test]
    fn fine_periodic_fourth_and_sixth_order_problems_keep_their_digits() {
        // The E3 operator's condition number grows like N^6, its square
        // root's like N^3, and so does the error of a smooth mode's solve:
        // measured 3.8e-3 at 20 000 nodes (eps N^3 = 1.8e-3), where the
        // formed operator has lost every digit (eps N^6 ~ 1e10).
        for (order, n, tolerance) in [
            (2, 1000, 1e-4),
            (2, 20_000, 1e-4),
            (2, 200_000, 1e-4),
            (3, 1000, 1e-6),
            (3, 4000, 1e-4),
        ] {
            let h = 1.0 / n as f64;
            let system = Periodic { n, h, order };
            let theta = std::f64::consts::TAU * h;
            let symbol = (2.0 - 2.0 * theta.cos()).powi(order as i32) / h.powi(2 * order as i32);
            // Position p is node p + 1 of the loop whose node 0 is fixed.
            let u: Vec<f64> = (0..n)
                .map(|p| (theta * ((p + 1) % n) as f64).sin())
                .collect();
            let mut x: Vec<Vector3<f64>> =
                u.iter().map(|u| Vector3::repeat(h * symbol * u)).collect();
            factor(&system, &Watch::default(), FactorBlocks::default())
                .unwrap()
                .solve_in_place(&mut x);
            let error = x
                .iter()
                .zip(&u)
                .map(|(x, u)| (x - Vector3::repeat(*u)).amax())
                .fold(0.0, f64::max);
            assert!(error < tolerance, "order {order}, n {n}: {error}");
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
        factor(&system, &Watch::default(), FactorBlocks::default())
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
