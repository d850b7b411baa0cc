//! The E2 and E3 Newton and flat systems in square-root form
//! ([`super::square_root`]).
//!
//! Rows are built node by node when the factorization asks for them, so the
//! only O(n) storage is the factor itself: at each node E3's third
//! difference of the step after it (nodes `k - 1 .. k + 2`, seed's
//! minimum-jerk energy) and E2's second difference at it, with the formed
//! matrix's row weights. Nodes are visited in an order that starts just
//! after an interpolated node when the motion is closed: that node is the
//! cut, and the rows whose stencils cross it (E2's second difference at it,
//! E3's third differences of the two steps around it) wrap around.

use nalgebra::{Matrix3, Vector3};

use crate::motion::energy::{self, QuadraticForm};
use crate::motion::grid::Grid;
use crate::motion::pose::{hat, vee};
use crate::motion::rotations::RotationMatrices;

use super::FactorBlocks;
use super::banded::FactorError;
use super::square_root::{
    self, CutRows, MAX_COLUMNS, MAX_ROWS, RowBlock, SquareRoot, SquareRootFactor,
};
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
    ///
    /// The cut is the fixed node with the longest steps on either side (the
    /// first of them on an even grid): the rows crossing it are added back
    /// by a correction whose penalty is as stiff as they are, and next to a
    /// step 1e-9 of the span their `h^-3` cancelled every digit of it
    /// (closed jobs of the close keys' sweep, whose key after the cut was
    /// 1e-9 after it, took Newton steps that raised the objective).
    pub fn new(grid: &Grid, fixed: &[bool]) -> Option<Order> {
        let n = grid.len();
        if !grid.closed {
            return Some(Order { n, cut: None });
        }
        let shorter_step = |k: usize| {
            let before = grid.step_before(k).unwrap_or(0.0);
            let after = grid.step_after(k).unwrap_or(0.0);
            before.min(after)
        };
        let mut cut: Option<usize> = None;
        for k in (0..n).filter(|&k| fixed[k]) {
            if cut.is_none_or(|c| shorter_step(k) > shorter_step(c)) {
                cut = Some(k);
            }
        }
        Some(Order { n, cut: Some(cut?) })
    }

    pub fn node(&self, p: usize) -> usize {
        match self.cut {
            None => p,
            Some(k0) => (k0 + 1 + p) % self.n,
        }
    }

    /// Node-ordered values in position order.
    #[cfg(test)]
    pub fn gather<T: Copy>(&self, x: &[T]) -> Vec<T> {
        let mut y = x.to_vec();
        self.put_in_positions(&mut y);
        y
    }

    /// Node-ordered values put in position order, in place: the order is a
    /// rotation of the nodes (position 0 the node after the cut), so no
    /// copy is needed.
    pub fn put_in_positions<T>(&self, x: &mut [T]) {
        if let Some(k0) = self.cut {
            x.rotate_left((k0 + 1) % self.n);
        }
    }

    /// Position-ordered values put back in node order, in place.
    pub fn put_in_nodes<T>(&self, x: &mut [T]) {
        if let Some(k0) = self.cut {
            x.rotate_right((k0 + 1) % self.n);
        }
    }
}

/// What the E2 and E3 rows of both systems share.
pub struct Frame<'a> {
    pub grid: &'a Grid,
    pub fixed: &'a [bool],
    pub spring: &'a [f64],
    pub e2: f64,
    pub e3: f64,
    /// The Hessian weights of the small part (E1, and the fit of keys
    /// between nodes; `None` without either).
    pub small_form: Option<&'a QuadraticForm>,
    /// E3's velocity rows at keys with a velocity alone: middle node,
    /// coefficients on it and its neighbors, weight in E3 (`terms/clamp.rs`).
    pub velocity: &'a [(usize, [f64; 3], f64)],
    pub order: Order,
}

/// One difference as a row over consecutive nodes: E2's second difference
/// at a node (three nodes) or E3's third difference of a step (four).
struct Stencil {
    /// The nodes of positions `p - 1, p, ..` (`None` off an open end).
    nodes: [Option<usize>; 4],
    coefficients: [f64; 4],
    len: usize,
    /// The row's weight in the quadratic form (`e2 w_m / c_m^2`, or `e3 v_k`).
    weight: f64,
}

impl Stencil {
    /// A row on node `m` and its two neighbors.
    fn around(grid: &Grid, m: usize, coefficients: [f64; 3], weight: f64) -> Stencil {
        let [a, b, c] = coefficients;
        Stencil {
            nodes: [grid.neighbor(m, -1), Some(m), grid.neighbor(m, 1), None],
            coefficients: [a, b, c, 0.0],
            len: 3,
            weight,
        }
    }

    /// The node whose frame the rotation rows are written in (any node's
    /// rotation would do: it is orthogonal).
    fn center(&self) -> usize {
        self.nodes[1].expect("a row's own node")
    }
}

impl Frame<'_> {
    /// The block bandwidth of the systems: 3 with E3's four-node rows.
    pub fn bandwidth(&self) -> usize {
        if self.e3 != 0.0 { 3 } else { 2 }
    }

    /// The second difference's stencil at node `m` and its row weight
    /// (`e2 w_m / c_m^2`, [`Grid::second_difference_weight`]), `None` where
    /// E2 has no term.
    fn second(&self, m: usize) -> Option<Stencil> {
        if self.e2 == 0.0 {
            return None;
        }
        let hb = self.grid.step_before(m)?;
        let ha = self.grid.step_after(m)?;
        let w = self.grid.second_difference_weight(m)?;
        let c = 0.5 * (hb + ha);
        let coefficients = [1.0 / hb, -(1.0 / hb + 1.0 / ha), 1.0 / ha];
        Some(Stencil::around(
            self.grid,
            m,
            coefficients,
            self.e2 / c * (w / c),
        ))
    }

    /// The third difference of step `k` on nodes `k - 1 .. k + 2` and its
    /// row weight `e3 v_k` (the formed matrix's numbers,
    /// [`energy::third_difference_row`]), `None` where E3 has no term.
    fn third(&self, k: usize) -> Option<Stencil> {
        if self.e3 == 0.0 {
            return None;
        }
        let (coefficients, v) = energy::third_difference_row(self.grid, k)?;
        let node = |d| self.grid.neighbor(k, d);
        Some(Stencil {
            nodes: [node(-1), Some(k), node(1), node(2)],
            coefficients,
            len: 4,
            weight: self.e3 * v,
        })
    }

    /// The velocity row centered on node `m`, if any (a key with a
    /// velocity alone under E3 there or next to it).
    fn velocity_row(&self, m: usize) -> Option<Stencil> {
        let i = self.velocity.binary_search_by_key(&m, |v| v.0).ok()?;
        let (_, coefficients, weight) = self.velocity[i];
        Some(Stencil::around(
            self.grid,
            m,
            coefficients,
            self.e3 * weight,
        ))
    }

    /// The rows at position `p` (E3's, then E2's, of the node there), each
    /// with whether it crosses a closed motion's cut: a stencil over
    /// positions `p - 1 .. p + len - 2` that reaches past position `n - 1`
    /// (the cut's interpolated node) couples the blocks on both sides of it.
    fn stencils(&self, p: usize) -> impl Iterator<Item = (Stencil, bool)> + '_ {
        let m = self.order.node(p);
        let n = self.order.n;
        let closed = self.order.cut.is_some();
        [self.third(m), self.second(m), self.velocity_row(m)]
            .into_iter()
            .flatten()
            .filter(|s| s.weight != 0.0)
            .map(move |s| {
                let wraps = closed && p + s.len - 2 >= n;
                (s, wraps)
            })
    }

    /// The row block at position `p`: the rows that do not cross the cut.
    fn row_block(
        &self,
        p: usize,
        out: &mut RowBlock,
        rows: impl Fn(&Stencil, &mut [[f64; MAX_COLUMNS]]) -> usize,
    ) -> usize {
        let mut count = 0;
        for (stencil, wraps) in self.stencils(p) {
            if !wraps {
                count += rows(&stencil, &mut out[count..]);
            }
        }
        count
    }

    /// The rows that cross the cut, their columns on
    /// [`square_root::cut_blocks`].
    fn cut_rows(
        &self,
        rows: impl Fn(&Stencil, &mut [[f64; MAX_COLUMNS]]) -> usize,
    ) -> Option<CutRows> {
        self.order.cut?;
        let n = self.order.n;
        let blocks: Vec<usize> = square_root::cut_blocks(n, self.bandwidth()).collect();
        let mut collected: Vec<[f64; 3 * 4]> = Vec::new();
        let mut block = [[0.0; MAX_COLUMNS]; MAX_ROWS];
        for p in n.saturating_sub(2)..n {
            for (stencil, wraps) in self.stencils(p) {
                if !wraps {
                    continue;
                }
                let count = rows(&stencil, &mut block);
                for row in &block[..count] {
                    let mut mapped = [0.0; 3 * 4];
                    for slot in 0..stencil.len {
                        // Position p - 1 + slot around the loop.
                        let q = (p + slot + n - 1) % n;
                        let Some(column) = blocks.iter().position(|&j| j == q) else {
                            // The cut's own node: fixed, its columns zero.
                            continue;
                        };
                        mapped[3 * column..3 * column + 3]
                            .copy_from_slice(&row[3 * slot..3 * slot + 3]);
                    }
                    collected.push(mapped);
                }
            }
        }
        let columns = 3 * blocks.len();
        Some(CutRows::from_fn(collected.len(), columns, |i, j| {
            collected[i][j]
        }))
    }
}

/// The Newton system of the rotations at `r`: `H = Y^T Y + S`, Y the
/// J-weighted second differences of the body-frame increments `R_l [w_l]x`
/// (rotated into node m's frame), S the curvature, E1 and damping terms.
pub struct RotationSystem<'a> {
    pub frame: Frame<'a>,
    pub r: &'a RotationMatrices,
    pub euclidean: &'a [Matrix3<f64>],
    pub inertia: Matrix3<f64>,
    /// `[e_b]x J^1/2`, b = 0..3.
    pub hat_root: [Matrix3<f64>; 3],
    /// `I^1/2`.
    pub inertia_root: Matrix3<f64>,
    /// Added to the diagonal: `damping[k] 1` (empty: none).
    pub damping: Vec<f64>,
    /// The retraction's spin axis ([`crate::motion::setup::Setup::retract`]).
    pub spin_axis: Option<Vector3<f64>>,
}

/// The curvature block of the retraction at a node, `sym(M) - tr(M) 1` with
/// `M = G^T R` (`G` the node's Euclidean gradient, `R` its rotation), the
/// second-order term of `exp([w]x)` in the pullback's Hessian, where its
/// indefiniteness comes from; plus the split retraction's [`spin_block`]
/// about `spin_axis`.
pub fn curvature_block(
    euclidean: &Matrix3<f64>,
    r: &Matrix3<f64>,
    spin_axis: Option<&Vector3<f64>>,
) -> Matrix3<f64> {
    let m = euclidean.tr_mul(r);
    let block = (m + m.transpose()) * 0.5 - Matrix3::identity() * m.trace();
    match spin_axis {
        Some(axis) => block + spin_block(&vee(&(m.transpose() - m)), axis),
        None => block,
    }
}

/// The second-order term the split retraction `R exp([w - (w.n) n]x)
/// exp([(w.n) n]x)` adds to `exp([w]x)`'s in a pullback's Hessian (`n` the
/// spin axis, `g` the function's body-frame gradient, `g . w` its
/// first-order change): by Baker-Campbell-Hausdorff the split moves by
/// `w + (w.n) (w x n) / 2` to second order, so the function gains
/// `(w.n) (n x g).w / 2`.
pub fn spin_block(gradient: &Vector3<f64>, axis: &Vector3<f64>) -> Matrix3<f64> {
    let pull = axis.cross(gradient);
    (axis * pull.transpose() + pull * axis.transpose()) * 0.5
}

/// The symmetric square root of a positive semidefinite 3x3 matrix.
pub fn symmetric_root(a: &Matrix3<f64>) -> Matrix3<f64> {
    let eigen = a.symmetric_eigen();
    let roots = eigen.eigenvalues.map(|l| l.max(0.0).sqrt());
    eigen.eigenvectors * Matrix3::from_diagonal(&roots) * eigen.eigenvectors.transpose()
}

impl<'a> RotationSystem<'a> {
    /// `v^T diag(damping_k 1) v` over the free nodes, node order: the
    /// damping's part of the small part's `v^T S v`.
    pub fn damping_of(&self, v: &[Vector3<f64>]) -> f64 {
        self.damping
            .iter()
            .zip(v)
            .zip(self.frame.fixed)
            .filter(|(_, fixed)| !**fixed)
            .map(|((d, v), _)| d * v.norm_squared())
            .sum()
    }

    pub fn hat_root(second_moment: &Matrix3<f64>) -> [Matrix3<f64>; 3] {
        let root = symmetric_root(second_moment);
        [0, 1, 2].map(|b| hat(&Vector3::ith(b, 1.0)) * root)
    }

    /// A difference's rows in the frame of its node (zero columns at fixed
    /// nodes): nine, the difference of the J-weighted body-frame increments.
    fn stencil_rows(&self, stencil: &Stencil, out: &mut [[f64; MAX_COLUMNS]]) -> usize {
        let m = stencil.center();
        let scale = (2.0 * stencil.weight).sqrt();
        for row in out.iter_mut().take(9) {
            *row = [0.0; MAX_COLUMNS];
        }
        let rm = &self.r[m];
        let coefficients = &stencil.coefficients[..stencil.len];
        for (slot, (node, s)) in stencil.nodes.iter().zip(coefficients).enumerate() {
            let Some(l) = *node else { continue };
            if self.frame.fixed[l] {
                continue;
            }
            // R_m^T R_l = 1 + R_m^T (R_l - R_m), from the exact difference.
            let p = if l == m {
                None
            } else {
                let offset = slot as isize - 1;
                Some(Matrix3::identity() + rm.tr_mul(&self.r.between(self.frame.grid, m, offset)))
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
        9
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

    fn bandwidth(&self) -> usize {
        self.frame.bandwidth()
    }

    fn row_block(&self, p: usize, out: &mut RowBlock) -> usize {
        self.frame
            .row_block(p, out, |stencil, out| self.stencil_rows(stencil, out))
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
        let mut diag = curvature_block(&self.euclidean[k], &self.r[k], self.spin_axis.as_ref());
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

    fn cut_rows(&self) -> Option<CutRows> {
        self.frame
            .cut_rows(|stencil, out| self.stencil_rows(stencil, out))
    }
}

/// The flat quadratic `sum L_kl <x_k, x_l> + sum rho_k |x_k|^2` on free
/// nodes (identity on fixed ones), three coordinates per node.
pub struct FlatSystem<'a> {
    pub frame: Frame<'a>,
}

impl FlatSystem<'_> {
    /// A difference's rows: three, one per coordinate.
    fn stencil_rows(&self, stencil: &Stencil, out: &mut [[f64; MAX_COLUMNS]]) -> usize {
        let scale = stencil.weight.sqrt();
        for row in out.iter_mut().take(3) {
            *row = [0.0; MAX_COLUMNS];
        }
        let coefficients = &stencil.coefficients[..stencil.len];
        for (slot, (node, s)) in stencil.nodes.iter().zip(coefficients).enumerate() {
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

    fn bandwidth(&self) -> usize {
        self.frame.bandwidth()
    }

    fn row_block(&self, p: usize, out: &mut RowBlock) -> usize {
        self.frame
            .row_block(p, out, |stencil, out| self.stencil_rows(stencil, out))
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

    fn cut_rows(&self) -> Option<CutRows> {
        self.frame
            .cut_rows(|stencil, out| self.stencil_rows(stencil, out))
    }
}

/// A factored square-root system with its node order.
#[derive(Clone, Debug)]
pub struct OrderedFactor {
    pub order: Order,
    pub factor: SquareRootFactor,
}

impl OrderedFactor {
    /// The factor of `system`, into `blocks` where they fit.
    pub fn new<S: SquareRoot>(
        system: &S,
        order: Order,
        watch: &Watch<'_>,
        blocks: FactorBlocks,
    ) -> Result<OrderedFactor, FactorError> {
        Ok(OrderedFactor {
            order,
            factor: square_root::factor(system, watch, blocks)?,
        })
    }

    /// Solves in node order, in place, ending early (`x` partly solved)
    /// when `watch` says stop.
    pub fn solve_watched(&self, x: &mut [Vector3<f64>], watch: &Watch<'_>) {
        self.order.put_in_positions(x);
        self.factor.solve_watched(x, watch);
        self.order.put_in_nodes(x);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn positions_are_the_nodes_after_the_cut_in_turn() {
        for (n, cut) in [(7, None), (7, Some(0)), (7, Some(3)), (7, Some(6))] {
            let order = Order { n, cut };
            let nodes: Vec<usize> = (0..n).collect();
            let mut x = nodes.clone();
            order.put_in_positions(&mut x);
            assert_eq!(x, (0..n).map(|p| order.node(p)).collect::<Vec<_>>());
            order.put_in_nodes(&mut x);
            assert_eq!(x, nodes);
        }
    }
}
