//! The E2 Newton and flat systems in square-root form ([`super::square_root`]).
//!
//! Rows are built node by node when the factorization asks for them, so the
//! only O(n) storage is the factor itself. Nodes are visited in an order
//! that starts just after an interpolated node when the motion is closed:
//! that node is the cut, and the second difference at it is the one row
//! block that wraps around.

use nalgebra::{Matrix3, SMatrix, Vector3};

use crate::motion::energy::QuadraticForm;
use crate::motion::grid::Grid;
use crate::motion::pose::hat;

use super::banded::FactorError;
use super::square_root::{self, MAX_ROWS, RowBlock, SquareRoot, SquareRootFactor};
use crate::motion::watch::Watch;

/// Positions `0..n` of the factorization and the nodes they stand for.
#[derive(Clone, Copy, Debug)]
pub struct Order {
    n: usize,
    /// The interpolated node a closed grid is cut at (at position `n - 1`).
    cut: Option<usize>,
}

impl Order {
    /// The order for this grid, `None` for a closed grid without an
    /// interpolated node (which has no place to cut).
    pub fn new(grid: &Grid, fixed: &[bool]) -> Option<Order> {
        let n = grid.len();
        if !grid.closed {
            return Some(Order { n, cut: None });
        }
        let cut = fixed.iter().position(|f| *f)?;
        Some(Order { n, cut: Some(cut) })
    }

    pub fn node(&self, p: usize) -> usize {
        match self.cut {
            None => p,
            Some(k0) => (k0 + 1 + p) % self.n,
        }
    }

    /// Node-ordered values in position order.
    pub fn gather<T: Copy>(&self, x: &[T]) -> Vec<T> {
        (0..self.n).map(|p| x[self.node(p)]).collect()
    }

    /// Position-ordered values back in node order.
    pub fn scatter<T: Copy>(&self, y: &[T], x: &mut [T]) {
        for (p, v) in y.iter().enumerate() {
            x[self.node(p)] = *v;
        }
    }
}

/// What the E2 rows of both systems share.
pub struct Frame<'a> {
    pub grid: &'a Grid,
    pub fixed: &'a [bool],
    pub spring: &'a [f64],
    pub e2: f64,
    /// The Hessian weights of the small part (E1, and the fit of keys
    /// between nodes; `None` without either).
    pub small_form: Option<&'a QuadraticForm>,
    pub order: Order,
}

impl Frame<'_> {
    /// The second difference's stencil at node `m` and its row weight
    /// (`e2 w_m / c_m^2`, [`Grid::second_difference_weight`]), `None` where
    /// E2 has no term.
    fn stencil(&self, m: usize) -> Option<([Option<usize>; 3], [f64; 3], f64)> {
        let hb = self.grid.step_before(m)?;
        let ha = self.grid.step_after(m)?;
        let w = self.grid.second_difference_weight(m)?;
        let c = 0.5 * (hb + ha);
        let nodes = [self.grid.neighbor(m, -1), Some(m), self.grid.neighbor(m, 1)];
        Some((
            nodes,
            [1.0 / hb, -(1.0 / hb + 1.0 / ha), 1.0 / ha],
            self.e2 / c * (w / c),
        ))
    }

    fn is_cut(&self, m: usize) -> bool {
        self.order.cut == Some(m)
    }

    /// The node whose second-difference rows sit at position `p`; `None` at
    /// the cut, whose wrapping rows the Woodbury correction carries instead.
    fn row_node(&self, p: usize) -> Option<usize> {
        let m = self.order.node(p);
        (!self.is_cut(m)).then_some(m)
    }
}

/// The Newton system of the rotations at `r`: `H = Y^T Y + S`, Y the
/// J-weighted second differences of the body-frame increments `R_l [w_l]x`
/// (rotated into node m's frame), S the curvature, E1 and damping terms.
pub struct RotationSystem<'a> {
    pub frame: Frame<'a>,
    pub r: &'a [Matrix3<f64>],
    pub euclidean: &'a [Matrix3<f64>],
    pub inertia: Matrix3<f64>,
    /// `[e_b]x J^1/2`, b = 0..3.
    pub hat_root: [Matrix3<f64>; 3],
    /// `I^1/2`.
    pub inertia_root: Matrix3<f64>,
    /// Added to the diagonal: `damping[k] 1` (empty: none).
    pub damping: Vec<f64>,
}

/// The curvature block of the retraction at a node, `sym(M) - tr(M) 1` with
/// `M = G^T R` (`G` the node's Euclidean gradient, `R` its rotation): the
/// second-order term of `exp([w]x)` in the pullback's Hessian, where its
/// indefiniteness comes from. (`Setup::hessian` adds it to the stiffness
/// in its own order of operations.)
pub fn curvature_block(euclidean: &Matrix3<f64>, r: &Matrix3<f64>) -> Matrix3<f64> {
    let m = euclidean.tr_mul(r);
    (m + m.transpose()) * 0.5 - Matrix3::identity() * m.trace()
}

/// The symmetric square root of a positive semidefinite 3x3 matrix.
pub fn symmetric_root(a: &Matrix3<f64>) -> Matrix3<f64> {
    let eigen = a.symmetric_eigen();
    let roots = eigen.eigenvalues.map(|l| l.max(0.0).sqrt());
    eigen.eigenvectors * Matrix3::from_diagonal(&roots) * eigen.eigenvectors.transpose()
}

impl<'a> RotationSystem<'a> {
    pub fn hat_root(second_moment: &Matrix3<f64>) -> [Matrix3<f64>; 3] {
        let root = symmetric_root(second_moment);
        [0, 1, 2].map(|b| hat(&Vector3::ith(b, 1.0)) * root)
    }

    /// The row block at node `m` with its columns for the nodes before, at
    /// and after `m` (zero at fixed nodes).
    fn node_rows(&self, m: usize, out: &mut RowBlock) -> usize {
        let Some((nodes, stencil, weight)) = self.frame.stencil(m) else {
            return 0;
        };
        let scale = (2.0 * weight).sqrt();
        *out = [[0.0; 9]; MAX_ROWS];
        let rm = &self.r[m];
        for (slot, (node, s)) in nodes.iter().zip(stencil).enumerate() {
            let Some(l) = *node else { continue };
            if self.frame.fixed[l] {
                continue;
            }
            // R_m^T R_l = 1 + R_m^T (R_l - R_m), from the exact difference.
            let p = if l == m {
                None
            } else {
                Some(Matrix3::identity() + rm.tr_mul(&(self.r[l] - rm)))
            };
            for (b, k) in self.hat_root.iter().enumerate() {
                let block = match &p {
                    Some(p) => p * k,
                    None => *k,
                };
                for i in 0..3 {
                    for j in 0..3 {
                        out[3 * i + j][3 * slot + b] = scale * s * block[(i, j)];
                    }
                }
            }
        }
        MAX_ROWS
    }

    /// The small part's block `H(k, l)` for neighbors `l = k + 1`.
    fn small_coupling(&self, k: usize, l: usize, weight: f64) -> Matrix3<f64> {
        rotation_coupling(
            &self.r[k],
            &self.r[l],
            &self.inertia,
            &self.hat_root,
            weight,
        )
    }
}

/// `2 weight B(R_l^T R_k)`, the Hessian block of `weight <R_k, R_l>_J`
/// (the same as the formed Hessian's, from the exact difference).
fn rotation_coupling(
    rk: &Matrix3<f64>,
    rl: &Matrix3<f64>,
    inertia: &Matrix3<f64>,
    hat_root: &[Matrix3<f64>; 3],
    weight: f64,
) -> Matrix3<f64> {
    // Block (a, b) = 2 weight <R_k [e_a] J^1/2, R_l [e_b] J^1/2>_F
    //             = 2 weight (I + <[e_a] J^1/2, (R_k^T R_l - 1) [e_b] J^1/2>).
    let deviation = rk.tr_mul(&(rl - rk));
    let mut block = *inertia;
    for a in 0..3 {
        for b in 0..3 {
            block[(a, b)] += hat_root[a].dot(&(deviation * hat_root[b]));
        }
    }
    block * (2.0 * weight)
}

impl SquareRoot for RotationSystem<'_> {
    fn len(&self) -> usize {
        self.frame.order.n
    }

    fn row_block(&self, p: usize, out: &mut RowBlock) -> usize {
        self.frame.row_node(p).map_or(0, |m| self.node_rows(m, out))
    }

    fn diagonal_rows(&self, p: usize, out: &mut [[f64; 3]; 3]) -> usize {
        let k = self.frame.order.node(p);
        if self.frame.fixed[k] {
            *out = [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]];
            return 3;
        }
        let rho = self.frame.spring[k];
        if rho > 0.0 {
            let root = self.inertia_root * (2.0 * rho).sqrt();
            for (i, row) in out.iter_mut().enumerate() {
                *row = [root[(i, 0)], root[(i, 1)], root[(i, 2)]];
            }
            return 3;
        }
        0
    }

    fn small(&self, p: usize) -> (Matrix3<f64>, Matrix3<f64>) {
        let k = self.frame.order.node(p);
        if self.frame.fixed[k] {
            return (Matrix3::zeros(), Matrix3::zeros());
        }
        let mut diag = curvature_block(&self.euclidean[k], &self.r[k]);
        if let Some(d) = self.damping.get(k) {
            diag += Matrix3::identity() * *d;
        }
        let mut off = Matrix3::zeros();
        if let Some(form) = self.frame.small_form {
            diag += self.inertia * (2.0 * form.diag[k]);
            if p + 1 < self.frame.order.n {
                let l = self.frame.order.node(p + 1);
                if !self.frame.fixed[l] && self.frame.grid.neighbor(k, 1) == Some(l) {
                    off = self.small_coupling(k, l, form.band[k][0]);
                }
            }
        }
        (diag, off)
    }

    fn wrap_rows(&self) -> Option<(usize, SMatrix<f64, MAX_ROWS, 6>)> {
        let k0 = self.frame.order.cut?;
        wrap_from(|out| self.node_rows(k0, out), self.frame.order.n)
    }
}

/// The cut's row block as the wrap rows: its "after" columns act on
/// position 0, its "before" columns on position `n - 2`.
fn wrap_from(
    rows: impl Fn(&mut RowBlock) -> usize,
    n: usize,
) -> Option<(usize, SMatrix<f64, MAX_ROWS, 6>)> {
    let mut block = [[0.0; 9]; MAX_ROWS];
    let count = rows(&mut block);
    let mut wrap = SMatrix::<f64, MAX_ROWS, 6>::zeros();
    for (i, row) in block.iter().take(count).enumerate() {
        for j in 0..3 {
            wrap[(i, j)] = row[6 + j];
            wrap[(i, 3 + j)] = row[j];
        }
    }
    Some((n - 2, wrap))
}

/// The flat quadratic `sum L_kl <x_k, x_l> + sum rho_k |x_k|^2` on free
/// nodes (identity on fixed ones), three coordinates per node.
pub struct FlatSystem<'a> {
    pub frame: Frame<'a>,
}

impl FlatSystem<'_> {
    fn node_rows(&self, m: usize, out: &mut RowBlock) -> usize {
        let Some((nodes, stencil, weight)) = self.frame.stencil(m) else {
            return 0;
        };
        let scale = weight.sqrt();
        *out = [[0.0; 9]; MAX_ROWS];
        for (slot, (node, s)) in nodes.iter().zip(stencil).enumerate() {
            let Some(l) = *node else { continue };
            if self.frame.fixed[l] {
                continue;
            }
            for (axis, row) in out.iter_mut().take(3).enumerate() {
                row[3 * slot + axis] = scale * s;
            }
        }
        3
    }
}

impl SquareRoot for FlatSystem<'_> {
    fn len(&self) -> usize {
        self.frame.order.n
    }

    fn row_block(&self, p: usize, out: &mut RowBlock) -> usize {
        self.frame.row_node(p).map_or(0, |m| self.node_rows(m, out))
    }

    fn diagonal_rows(&self, p: usize, out: &mut [[f64; 3]; 3]) -> usize {
        let k = self.frame.order.node(p);
        let scale = if self.frame.fixed[k] {
            1.0
        } else if self.frame.spring[k] > 0.0 {
            self.frame.spring[k].sqrt()
        } else {
            return 0;
        };
        *out = [[scale, 0.0, 0.0], [0.0, scale, 0.0], [0.0, 0.0, scale]];
        3
    }

    fn small(&self, p: usize) -> (Matrix3<f64>, Matrix3<f64>) {
        let k = self.frame.order.node(p);
        let (Some(form), false) = (self.frame.small_form, self.frame.fixed[k]) else {
            return (Matrix3::zeros(), Matrix3::zeros());
        };
        let mut off = Matrix3::zeros();
        if p + 1 < self.frame.order.n {
            let l = self.frame.order.node(p + 1);
            if !self.frame.fixed[l] && self.frame.grid.neighbor(k, 1) == Some(l) {
                off = Matrix3::identity() * form.band[k][0];
            }
        }
        (Matrix3::identity() * form.diag[k], off)
    }

    fn wrap_rows(&self) -> Option<(usize, SMatrix<f64, MAX_ROWS, 6>)> {
        let k0 = self.frame.order.cut?;
        wrap_from(|out| self.node_rows(k0, out), self.frame.order.n)
    }
}

/// A factored square-root system with its node order.
#[derive(Clone, Debug)]
pub struct OrderedFactor {
    pub order: Order,
    pub factor: SquareRootFactor,
}

impl OrderedFactor {
    pub fn new<S: SquareRoot>(
        system: &S,
        order: Order,
        watch: &Watch<'_>,
    ) -> Result<OrderedFactor, FactorError> {
        Ok(OrderedFactor {
            order,
            factor: square_root::factor(system, watch)?,
        })
    }

    /// Solves in node order, in place, ending early (`x` partly solved)
    /// when `watch` says stop.
    pub fn solve_watched(&self, x: &mut [Vector3<f64>], watch: &Watch<'_>) {
        let mut y = self.order.gather(x);
        self.factor.solve_watched(&mut y, watch);
        self.order.scatter(&y, x);
    }
}
