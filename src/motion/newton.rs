//! The globalized Riemannian Newton loop and its stopping rules.
//!
//! The barycenter path is the minimizer of a quadratic (seed, Theorem 3: for
//! E2 it is the cubic spline) and is solved directly. The node rotations live
//! on SO(3)^n, the seed's M^6 with the J-weighted metric; they are optimized
//! through the retraction `R_k <- R_k exp([w_k]x)` with body-frame `w_k`:
//!
//! - Euclidean gradient `G_k = 2 (L R)_k J + 2 rho_k (R_k - P_k) J`,
//! - Riemannian gradient `g_k = vee(R_k^T G_k - G_k^T R_k)`: the moment of the
//!   force system the gradient attaches to the feature points (seed, Theorem 1),
//! - exact Hessian of the pullback `w -> F(R exp([w]x))` at `w = 0`:
//!   `H_kl = 2 L_kl B(R_l^T R_k)` with `B(C) e_b = 2 vee(J [e_b]x C)`, and
//!   `H_kk = 2 (L_kk + rho_k) I + sym(M_k) - tr(M_k) 1`, `M_k = G_k^T R_k`, where
//!   `I = tr(J) 1 - J` is the inertia tensor and the `M_k` term is the curvature
//!   term from the retraction's second order (`exp([w]x) = 1 + [w]x + [w]x^2 / 2 + ...`).
//!
//! Newton steps solve `(H + nu D) w = -g`, `D = diag(c_k I)` with `c_k` the
//! node's dual length (the motion's kinetic metric, so that damping shifts
//! every mode alike) and `nu` in units of the curvature term, with the
//! damping `nu` adapted Levenberg-Marquardt style by the ratio of actual to
//! predicted decrease: far from the optimum this is a trust-region method that
//! always decreases the objective, near it `nu = 0` and the steps are pure
//! Newton steps, which converge quadratically.
//!
//! With E2 the Hessian is never formed on fine grids: its entries reach
//! `h^-3` while its smallest eigenvalues are of order `h`, so at 10^5 steps
//! between interpolated keys the formed matrix has lost them to rounding.
//! It is factored from its square root instead ([`super::linalg::square_root`], rows
//! built in [`super::linalg::systems`]), which keeps the steps accurate to about
//! `eps N^2`. Large grids also start from the solution on a grid ten times
//! coarser (grid sequencing), so that they need only the last two or three
//! Newton steps.

use std::cell::OnceCell;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

use nalgebra::{Matrix3, UnitQuaternion, Vector3};

use super::body::Body;
use super::energy::{self, Energies, QuadraticForm};
use super::grid::Grid;
use super::linalg::banded::{BlockBanded, FactorError};
use super::linalg::systems::{self, FlatSystem, Frame, Order, OrderedFactor, RotationSystem};
use super::linalg::{self, Factored};
use super::pose::{Pose, hat, so3_exp, so3_log, vee};
use super::problem::{Discretization, EnergyWeights, Problem, ProblemError};
use super::report::{self, Convergence, HistoryEntry, Reason};
use super::sample::Solution;

/// How a caller steers and observes a run.
pub struct Control<'a> {
    /// Converged when a full Newton step rotates no node by more than this
    /// (radians, so the same number fits every body and every unit of length).
    pub tolerance: f64,
    pub max_iterations: usize,
    /// Wall-clock limit from the start of [`crate::motion::solve`].
    pub time_limit: Option<Duration>,
    /// Checked at every iteration; when set, the run stops with `Reason::Cancelled`.
    pub cancel: Option<&'a AtomicBool>,
    /// Called after every iteration.
    pub progress: Option<&'a mut dyn FnMut(&Progress)>,
}

impl Default for Control<'_> {
    fn default() -> Self {
        Control {
            tolerance: 1e-10,
            max_iterations: 100,
            time_limit: None,
            cancel: None,
            progress: None,
        }
    }
}

/// What the progress callback sees.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Progress {
    pub iteration: usize,
    pub objective: f64,
    pub gradient_norm: f64,
}

/// The largest rotation (radians) one step may give a node: keeps the
/// exponential retraction far from its cut locus at pi.
const MAX_STEP_ROTATION: f64 = 1.0;
/// Damping (relative to [`Setup::damping_scale`]) below this is switched off,
/// so that steps become pure Newton steps.
const MIN_DAMPING: f64 = 1e-8;
/// Damping used when an undamped step fails.
const FIRST_DAMPING: f64 = 1e-4;
const MAX_DAMPING: f64 = 1e16;

/// The fixed data of one problem: grid, energy matrix, keys on nodes.
pub(super) struct Setup<'p> {
    pub problem: &'p Problem,
    pub grid: Grid,
    pub form: QuadraticForm,
    /// Interpolated keys' nodes.
    pub fixed: Vec<bool>,
    /// The fit weight `rho` of an approximated key at its node, else 0.
    pub spring: Vec<f64>,
    /// The key pose at key nodes (identity elsewhere).
    pub target: Vec<Pose>,
    pub second_moment: Matrix3<f64>,
    pub inertia: Matrix3<f64>,
    /// The E1 part of the form alone, for the square-root systems.
    e1_form: Option<QuadraticForm>,
    /// With E2, the node order of the square-root systems (see
    /// [`super::linalg::square_root`]); `None` where the matrices are formed and
    /// Cholesky-factored (E1 alone, or a closed grid with no interpolated key).
    order: Option<Order>,
    /// `[e_b]x J^1/2` and `I^1/2`.
    hat_root: [Matrix3<f64>; 3],
    inertia_root: Matrix3<f64>,
    /// The factored flat matrix, shared by the barycenter and the R^12 guess.
    flat: OnceCell<Option<Factored>>,
}

/// The Newton matrix at one iterate: formed, or as a square root.
enum NewtonMatrix<'s> {
    Formed(BlockBanded),
    SquareRoot(Box<RotationSystem<'s>>),
}

impl<'p> Setup<'p> {
    pub fn new(problem: &'p Problem) -> Setup<'p> {
        let grid = Grid::new(problem);
        let n = grid.len();
        let form = QuadraticForm::new(&grid, problem.energy);
        let mut fixed = vec![false; n];
        let mut spring = vec![0.0; n];
        let mut target = vec![Pose::identity(); n];
        for (key, &node) in problem.keys.iter().zip(&grid.key_nodes) {
            target[node] = key.pose;
            match key.weight {
                Some(rho) => spring[node] = rho,
                None => fixed[node] = true,
            }
        }
        let e1_form = (problem.energy.e1 != 0.0).then(|| {
            QuadraticForm::new(
                &grid,
                EnergyWeights {
                    e2: 0.0,
                    e1: problem.energy.e1,
                },
            )
        });
        // The square root only where the formed matrix is too ill-conditioned
        // (see `linalg::FORMED_RUN`): it costs about twice as much per factorization.
        // (The random-problem sweeps of tests/motion_newton.rs also pass with
        // the square root everywhere.)
        let order = if linalg::uses_square_root(problem) {
            Order::new(&grid, &fixed)
        } else {
            None
        };
        let second_moment = problem.body.second_moment();
        let inertia = problem.body.inertia();
        Setup {
            problem,
            form,
            fixed,
            spring,
            target,
            second_moment,
            inertia,
            e1_form,
            order,
            hat_root: RotationSystem::hat_root(&second_moment),
            inertia_root: systems::symmetric_root(&inertia),
            grid,
            flat: OnceCell::new(),
        }
    }

    fn frame(&self, order: Order) -> Frame<'_> {
        Frame {
            grid: &self.grid,
            fixed: &self.fixed,
            spring: &self.spring,
            e2: self.problem.energy.e2,
            e1_form: self.e1_form.as_ref(),
            order,
        }
    }

    fn flat_factor(&self) -> Option<Factored> {
        match self.order {
            Some(order) => {
                let system = FlatSystem {
                    frame: self.frame(order),
                };
                OrderedFactor::new(&system, order)
                    .ok()
                    .map(|f| Factored::SquareRoot(Box::new(f)))
            }
            None => self
                .flat_matrix()
                .factor()
                .ok()
                .map(|f| Factored::Formed(Box::new(f))),
        }
    }

    /// The Newton matrix at `r`: as a square root where E2 makes the formed
    /// matrix too ill-conditioned to factor at fine grids.
    fn newton_matrix<'s>(
        &'s self,
        r: &'s [Matrix3<f64>],
        euclidean: &'s [Matrix3<f64>],
    ) -> NewtonMatrix<'s> {
        match self.order {
            Some(order) => self.square_root_matrix(order, r, euclidean),
            None => NewtonMatrix::Formed(self.hessian(r, euclidean)),
        }
    }

    fn square_root_matrix<'s>(
        &'s self,
        order: Order,
        r: &'s [Matrix3<f64>],
        euclidean: &'s [Matrix3<f64>],
    ) -> NewtonMatrix<'s> {
        NewtonMatrix::SquareRoot(Box::new(RotationSystem {
            frame: self.frame(order),
            r,
            euclidean,
            inertia: self.inertia,
            hat_root: self.hat_root,
            inertia_root: self.inertia_root,
            damping: 0.0,
        }))
    }

    fn body(&self) -> &Body {
        &self.problem.body
    }

    fn free_count(&self) -> usize {
        self.fixed.iter().filter(|f| !**f).count()
    }

    /// The J-norm `tr(V J V^T)`.
    fn rotational_norm(&self, v: &Matrix3<f64>) -> f64 {
        (v * self.second_moment * v.transpose()).trace()
    }

    /// The key segment containing node `k`: the keys before and after it and
    /// the fraction of the way between them.
    fn key_segment(&self, k: usize) -> (usize, usize, f64) {
        let keys = &self.grid.key_nodes;
        let last = keys.len() - 1;
        let segment = keys.partition_point(|&node| node <= k) - 1;
        let (a, b) = match (segment == last, self.grid.closed) {
            (false, _) => (segment, segment + 1),
            // The last node of an open grid is the last key.
            (true, false) => return (last, last, 0.0),
            // Only a closed grid has nodes after its last key: the seam.
            (true, true) => (last, 0),
        };
        let ta = self.grid.times[keys[a]];
        let tb = if b == 0 {
            self.grid.range().1
        } else {
            self.grid.times[keys[b]]
        };
        (a, b, (self.grid.times[k] - ta) / (tb - ta))
    }

    /// Minimizes the flat quadratic `sum L_kl <x_k, x_l> + sum rho_k |x_k - y_k|^2`
    /// over free nodes, one coordinate triple per node, starting from `x`, in
    /// up to `rounds` Newton steps: each after the first is iterative
    /// refinement of the one before, from the residual formed by differences
    /// (accurate however fine the grid), and rounds stop once a correction
    /// is at the rounding level or no longer shrinks tenfold. `None` when the matrix, positive definite
    /// in exact arithmetic, fails to factor in floating point (only at absurd
    /// scales).
    fn solve_flat(&self, x: &mut [Vector3<f64>], y: &[Vector3<f64>], rounds: usize) -> Option<()> {
        if self.free_count() == 0 {
            return Some(());
        }
        let factor = self.flat.get_or_init(|| self.flat_factor()).as_ref()?;
        let mut previous = f64::INFINITY;
        for _ in 0..rounds {
            let lx = energy::apply(&self.grid, self.problem.energy, x);
            let mut r: Vec<Vector3<f64>> = (0..x.len())
                .map(|k| {
                    if self.fixed[k] {
                        Vector3::zeros()
                    } else {
                        -(lx[k] + (x[k] - y[k]) * self.spring[k])
                    }
                })
                .collect();
            factor.solve_in_place(&mut r);
            let correction = r.iter().map(|v| v.amax()).fold(0.0, f64::max);
            for (x, dx) in x.iter_mut().zip(&r) {
                *x += dx;
            }
            let size = x.iter().map(|v| v.amax()).fold(0.0, f64::max);
            // (A NaN correction is not shrinking either.)
            let shrinking = correction < 0.1 * previous;
            if !shrinking || correction <= 1e-14 * size {
                break;
            }
            previous = correction;
        }
        x.iter()
            .all(|x| x.iter().all(|c| c.is_finite()))
            .then_some(())
    }

    /// `(L + diag(rho)) (x) 1_3` on free nodes, identity on fixed ones.
    fn flat_matrix(&self) -> BlockBanded {
        let n = self.grid.len();
        let mut matrix = BlockBanded::zeros(n, self.form.bandwidth, self.grid.closed);
        for k in 0..n {
            if self.fixed[k] {
                *matrix.diag_mut(k) = Matrix3::identity();
                continue;
            }
            *matrix.diag_mut(k) = Matrix3::identity() * (self.form.diag[k] + self.spring[k]);
            for d in 1..=self.form.bandwidth {
                match self.grid.neighbor(k, d as isize) {
                    Some(l) if !self.fixed[l] => {
                        *matrix.upper_mut(k, d) = Matrix3::identity() * self.form.band[k][d - 1]
                    }
                    _ => {}
                }
            }
        }
        matrix
    }

    /// The barycenter path: the exact minimizer of its quadratic.
    pub fn barycenters(&self) -> Option<Vec<Vector3<f64>>> {
        let body = self.body();
        let keys: Vec<Vector3<f64>> = self
            .problem
            .keys
            .iter()
            .map(|k| body.barycenter_at(&k.pose))
            .collect();
        let mut q: Vec<Vector3<f64>> = (0..self.grid.len())
            .map(|k| {
                let (a, b, s) = self.key_segment(k);
                keys[a] * (1.0 - s) + keys[b] * s
            })
            .collect();
        let y: Vec<Vector3<f64>> = self.target.iter().map(|p| body.barycenter_at(p)).collect();
        self.solve_flat(&mut q, &y, 6)?;
        Some(q)
    }

    /// The barycenter path's part of the objective (seed, Theorem 3: it
    /// splits off the rotations' part and is fixed before their iteration),
    /// fit included: `m |q_k - q(P_k)|^2` is the barycentric half of `d^2`.
    pub fn barycentric_objective(&self, q: &[Vector3<f64>]) -> f64 {
        let body = self.body();
        let m = body.mass();
        let parts = energy::parts(&self.grid, q, |v| m * v.norm_squared());
        let fit: f64 = (0..q.len())
            .filter(|&k| self.spring[k] > 0.0)
            .map(|k| {
                self.spring[k] * m * (q[k] - body.barycenter_at(&self.target[k])).norm_squared()
            })
            .fold(0.0, |a, b| a + b);
        self.problem.energy.e2 * parts.e2 + self.problem.energy.e1 * parts.e1 + fit
    }

    /// The rotational part of the objective.
    pub fn objective(&self, r: &[Matrix3<f64>]) -> f64 {
        let parts = energy::parts(&self.grid, r, |v| self.rotational_norm(v));
        let fit: f64 = (0..r.len())
            .filter(|&k| self.spring[k] > 0.0)
            .map(|k| self.spring[k] * self.rotational_norm(&(r[k] - self.target[k].matrix())))
            .fold(0.0, |a, b| a + b);
        self.problem.energy.e2 * parts.e2 + self.problem.energy.e1 * parts.e1 + fit
    }

    /// Euclidean gradients `G_k` and Riemannian gradients `g_k` (zero at fixed nodes).
    pub fn gradient(&self, r: &[Matrix3<f64>]) -> (Vec<Matrix3<f64>>, Vec<Vector3<f64>>) {
        let lr = energy::apply(&self.grid, self.problem.energy, r);
        let j = self.second_moment;
        let euclidean: Vec<Matrix3<f64>> = (0..r.len())
            .map(|k| {
                if self.fixed[k] {
                    return Matrix3::zeros();
                }
                let mut g = lr[k];
                if self.spring[k] > 0.0 {
                    g += (r[k] - self.target[k].matrix()) * self.spring[k];
                }
                g * j * 2.0
            })
            .collect();
        let riemannian = r
            .iter()
            .zip(&euclidean)
            .map(|(r, g)| {
                let m = r.tr_mul(g);
                vee(&(m - m.transpose()))
            })
            .collect();
        (euclidean, riemannian)
    }

    /// The exact Hessian of the pullback at `r` (identity rows at fixed nodes).
    pub fn hessian(&self, r: &[Matrix3<f64>], euclidean: &[Matrix3<f64>]) -> BlockBanded {
        let n = r.len();
        let j = self.second_moment;
        let mut h = BlockBanded::zeros(n, self.form.bandwidth, self.grid.closed);
        for k in 0..n {
            if self.fixed[k] {
                *h.diag_mut(k) = Matrix3::identity();
                continue;
            }
            let m = euclidean[k].tr_mul(&r[k]);
            let symmetric = (m + m.transpose()) * 0.5;
            *h.diag_mut(k) = self.inertia * (2.0 * (self.form.diag[k] + self.spring[k]))
                + symmetric
                - Matrix3::identity() * m.trace();
            for d in 1..=self.form.bandwidth {
                let Some(l) = self.grid.neighbor(k, d as isize) else {
                    continue;
                };
                if self.fixed[l] {
                    continue;
                }
                // B is linear and B(1) = I, so B(C) = I + B(C - 1) with
                // C - 1 = R_l^T (R_k - R_l) formed from the exact difference:
                // this keeps the small part of the block accurate to its own size.
                let c_minus_one = r[l].tr_mul(&(r[k] - r[l]));
                let mut deviation = Matrix3::zeros();
                for b in 0..3 {
                    let column = vee(&(j * hat(&Vector3::ith(b, 1.0)) * c_minus_one)) * 2.0;
                    deviation.set_column(b, &column);
                }
                *h.upper_mut(k, d) = (self.inertia + deviation) * (2.0 * self.form.band[k][d - 1]);
            }
        }
        h
    }

    /// The damping metric `D_k = c_k I`: the motion's own kinetic metric, so
    /// that damping shifts every mode alike. (The stiffness diagonal would
    /// damp the smooth, soft modes by a factor of order `h^-4` too much.)
    fn damping(&self, k: usize) -> Matrix3<f64> {
        self.inertia * self.grid.dual_length(k)
    }

    /// The size of damping that matters at `r`: the curvature term per unit
    /// time and inertia, where indefiniteness comes from; with a floor for
    /// motions whose curvature term vanishes.
    fn damping_scale(&self, r: &[Matrix3<f64>], euclidean: &[Matrix3<f64>]) -> f64 {
        let smallest_inertia = self.inertia.symmetric_eigenvalues().min();
        let (mut curvature, mut stiffness) = (0.0f64, 0.0f64);
        for k in (0..r.len()).filter(|&k| !self.fixed[k]) {
            let c = self.grid.dual_length(k);
            curvature = curvature.max(euclidean[k].tr_mul(&r[k]).norm() / c);
            stiffness = stiffness.max(2.0 * (self.form.diag[k] + self.spring[k]) / c);
        }
        (curvature / smallest_inertia).max(1e-12 * stiffness)
    }

    fn gradient_norm(&self, g: &[Vector3<f64>]) -> f64 {
        let inverse = self.inertia.try_inverse().unwrap_or_else(Matrix3::identity);
        g.iter().map(|g| g.dot(&(inverse * g))).sum::<f64>().sqrt()
    }

    /// The slerp guess: between consecutive keys along the shorter rotation.
    pub fn slerp_rotations(&self) -> Vec<Matrix3<f64>> {
        let keys: Vec<Matrix3<f64>> = self.problem.keys.iter().map(|k| k.pose.matrix()).collect();
        let logs: Vec<Vector3<f64>> = (0..keys.len())
            .map(|a| so3_log(&(keys[a].transpose() * keys[(a + 1) % keys.len()])))
            .collect();
        (0..self.grid.len())
            .map(|k| {
                let (a, _, s) = self.key_segment(k);
                if s == 0.0 {
                    keys[a]
                } else {
                    keys[a] * so3_exp(&(logs[a] * s))
                }
            })
            .collect()
    }

    /// The unconstrained R^12 minimizer (every matrix entry a flat spline)
    /// projected back onto SO(3) by the J-weighted polar decomposition.
    pub fn projected_spline_rotations(&self) -> Vec<Matrix3<f64>> {
        let mut y = self.slerp_rotations();
        let targets: Vec<Matrix3<f64>> = self.target.iter().map(|p| p.matrix()).collect();
        for column in 0..3 {
            let mut x: Vec<Vector3<f64>> =
                y.iter().map(|m| m.column(column).into_owned()).collect();
            let t: Vec<Vector3<f64>> = targets
                .iter()
                .map(|m| m.column(column).into_owned())
                .collect();
            // A guess: one round is as good as two.
            if self.solve_flat(&mut x, &t, 1).is_none() {
                // Out of range: the slerp guess stands in.
                return self.slerp_rotations();
            }
            for (m, x) in y.iter_mut().zip(&x) {
                m.set_column(column, x);
            }
        }
        y.iter()
            .zip(&self.fixed)
            .zip(&targets)
            .map(|((y, &fixed), target)| {
                if fixed {
                    *target
                } else {
                    polar_rotation(&(y * self.second_moment))
                }
            })
            .collect()
    }
}

/// The rotation closest to `a` in the Frobenius sense, `argmax_R tr(R^T a)`.
///
/// Newton's iteration for the polar factor, `X <- (X + X^-T) / 2`, converges
/// quadratically from a matrix with positive determinant and costs a few 3x3
/// inverses; a singular or reflecting `a` (possible with a planar body, whose
/// `J` has rank 2) takes the SVD with the determinant fixed.
fn polar_rotation(a: &Matrix3<f64>) -> Matrix3<f64> {
    let scale = a.norm();
    if scale > 0.0 && a.determinant() > 1e-6 * scale.powi(3) {
        let mut x = a / scale;
        for _ in 0..30 {
            let Some(inverse) = x.try_inverse() else {
                break;
            };
            let next = (x + inverse.transpose()) * 0.5;
            let change = (next - x).norm();
            x = next;
            if change < 1e-15 {
                return x;
            }
        }
    }
    let svd = a.svd(true, true);
    match (svd.u, svd.v_t) {
        (Some(u), Some(v_t)) => {
            let sign = (u * v_t).determinant().signum();
            u * Matrix3::from_diagonal(&Vector3::new(1.0, 1.0, sign)) * v_t
        }
        _ => Matrix3::identity(),
    }
}

fn matrices(q: &[UnitQuaternion<f64>]) -> Vec<Matrix3<f64>> {
    q.iter()
        .map(|q| q.to_rotation_matrix().into_inner())
        .collect()
}

/// The state of the rotation iteration at one iterate.
struct Iterate {
    rotations: Vec<UnitQuaternion<f64>>,
    matrices: Vec<Matrix3<f64>>,
    objective: f64,
}

impl Iterate {
    fn new(setup: &Setup<'_>, rotations: Vec<UnitQuaternion<f64>>) -> Iterate {
        let matrices = matrices(&rotations);
        let objective = setup.objective(&matrices);
        Iterate {
            rotations,
            matrices,
            objective,
        }
    }

    fn retract(&self, setup: &Setup<'_>, w: &[Vector3<f64>], scale: f64) -> Iterate {
        let rotations = self
            .rotations
            .iter()
            .zip(w)
            .map(|(q, w)| {
                let mut next = q * UnitQuaternion::from_scaled_axis(w * scale);
                next.renormalize();
                next
            })
            .collect();
        Iterate::new(setup, rotations)
    }
}

impl NewtonMatrix<'_> {
    /// Factors `H + damping D`.
    fn factor(&mut self, setup: &Setup<'_>, damping: f64) -> Result<Factored, FactorError> {
        match self {
            NewtonMatrix::Formed(hessian) => {
                let factor = if damping > 0.0 {
                    let mut system = hessian.clone();
                    for k in 0..system.len() {
                        if !setup.fixed[k] {
                            *system.diag_mut(k) += setup.damping(k) * damping;
                        }
                    }
                    system.factor()
                } else {
                    hessian.factor()
                };
                factor.map(|f| Factored::Formed(Box::new(f)))
            }
            NewtonMatrix::SquareRoot(system) => {
                system.damping = damping;
                let order = system.frame.order;
                let factor = OrderedFactor::new(&**system, order);
                if factor.is_err() && setup.grid.closed {
                    // A safety net: the cut's banded part (with its penalty
                    // rows) should be positive definite wherever the whole
                    // matrix is; should it not be, factor the whole formed
                    // (less accurate on long runs, but a step).
                    let mut formed =
                        NewtonMatrix::Formed(setup.hessian(system.r, system.euclidean));
                    if let Ok(factor) = formed.factor(setup, damping) {
                        return Ok(factor);
                    }
                }
                factor.map(|f| Factored::SquareRoot(Box::new(f)))
            }
        }
    }

    /// `w^T H w` (undamped) for the step `w` that solved `(H + damping D) w = -g`.
    /// The formed matrix is multiplied out; the square root's `H` is never
    /// formed, and `w^T (H + damping D) w = -g^T w` to the solve's accuracy.
    fn quadratic(
        &self,
        setup: &Setup<'_>,
        w: &[Vector3<f64>],
        g: &[Vector3<f64>],
        damping: f64,
    ) -> f64 {
        match self {
            NewtonMatrix::Formed(hessian) => {
                let hw = hessian.mul(w);
                w.iter().zip(&hw).map(|(w, hw)| w.dot(hw)).sum()
            }
            NewtonMatrix::SquareRoot(_) => {
                let gw: f64 = g.iter().zip(w).map(|(g, w)| g.dot(w)).sum();
                let dw: f64 = (0..w.len())
                    .filter(|&k| !setup.fixed[k])
                    .map(|k| w[k].dot(&(setup.damping(k) * w[k])))
                    .sum();
                -gw - damping * dw
            }
        }
    }
}

/// What the loop reports besides the final iterate.
struct Run {
    reason: Reason,
    iterations: usize,
    history: Vec<HistoryEntry>,
}

/// The iteration on the rotations. `barycentric` is the barycenter path's
/// part of the objective, a constant here, added to what the history and
/// the progress report so that they name the whole objective.
fn newton(
    setup: &Setup<'_>,
    control: &mut Control<'_>,
    start: Instant,
    x: &mut Iterate,
    barycentric: f64,
) -> Run {
    let (mut euclidean, mut g) = setup.gradient(&x.matrices);
    let mut history = vec![HistoryEntry {
        iteration: 0,
        objective: barycentric + x.objective,
        gradient_norm: setup.gradient_norm(&g),
        step: 0.0,
    }];
    let mut damping = 0.0f64;
    let mut iterations = 0;
    let finish = |reason, iterations, history| Run {
        reason,
        iterations,
        history,
    };
    if setup.free_count() == 0 || g.iter().all(|g| *g == Vector3::zeros()) {
        return finish(Reason::Tolerance, 0, history);
    }
    loop {
        if control.cancel.is_some_and(|c| c.load(Ordering::Relaxed)) {
            return finish(Reason::Cancelled, iterations, history);
        }
        if control
            .time_limit
            .is_some_and(|limit| start.elapsed() >= limit)
        {
            return finish(Reason::TimeLimit, iterations, history);
        }
        if iterations >= control.max_iterations {
            return finish(Reason::MaxIterations, iterations, history);
        }
        iterations += 1;
        let mut hessian = setup.newton_matrix(&x.matrices, &euclidean);
        // The damped step; the damping grows until the system is positive definite.
        let damping_unit = setup.damping_scale(&x.matrices, &euclidean);
        let (w, used_damping) = loop {
            let factor = hessian.factor(setup, damping * damping_unit);
            if let Ok(factor) = factor {
                let mut w: Vec<Vector3<f64>> = g.iter().map(|g| -g).collect();
                factor.solve_in_place(&mut w);
                if w.iter().all(|w| w.iter().all(|c| c.is_finite())) {
                    break (w, damping);
                }
            }
            // Grow from where we are: jumping back to a fixed floor would
            // over-damp the escape from a saddle, where the needed damping is small.
            damping = if damping == 0.0 {
                FIRST_DAMPING
            } else {
                damping * 10.0
            };
            if damping > MAX_DAMPING {
                // Only non-finite data gets here; stop with what we have.
                return finish(Reason::MaxIterations, iterations, history);
            }
        };
        let largest = w.iter().map(|w| w.norm()).fold(0.0, f64::max);
        let scale = if largest > MAX_STEP_ROTATION {
            MAX_STEP_ROTATION / largest
        } else {
            1.0
        };
        let gw: f64 = g.iter().zip(&w).map(|(g, w)| g.dot(w)).sum();
        let whw = hessian.quadratic(setup, &w, &g, used_damping * damping_unit);
        let predicted = -(scale * gw + 0.5 * scale * scale * whw);
        let trial = x.retract(setup, &w, scale);
        let actual = x.objective - trial.objective;
        // The objective sums n terms, each rounded: changes below this level
        // are noise. A step predicted to gain less than the noise is taken
        // unless it measurably loses.
        let noise = 4.0 * f64::EPSILON * x.rotations.len() as f64 * x.objective.abs();
        let negligible = predicted.abs() <= noise;
        let ratio = if negligible { 1.0 } else { actual / predicted };
        let accepted =
            trial.objective.is_finite() && (ratio >= 1e-4 || negligible && actual >= -noise);
        if accepted {
            *x = trial;
            (euclidean, g) = setup.gradient(&x.matrices);
        }
        let gradient_norm = setup.gradient_norm(&g);
        history.push(HistoryEntry {
            iteration: iterations,
            objective: barycentric + x.objective,
            gradient_norm,
            step: if accepted { largest * scale } else { 0.0 },
        });
        if let Some(progress) = control.progress.as_mut() {
            progress(&Progress {
                iteration: iterations,
                objective: barycentric + x.objective,
                gradient_norm,
            });
        }
        if accepted && used_damping == 0.0 && scale == 1.0 && largest <= control.tolerance {
            return finish(Reason::Tolerance, iterations, history);
        }
        damping = if !accepted {
            (used_damping * 4.0).max(FIRST_DAMPING)
        } else if largest * scale <= control.tolerance {
            // A damped step this small: the pure Newton step decides convergence.
            0.0
        } else if ratio > 0.9 {
            // The quadratic model is trustworthy: head for pure Newton steps.
            let less = used_damping / 100.0;
            if less < MIN_DAMPING { 0.0 } else { less }
        } else if ratio > 0.75 {
            let less = used_damping / 10.0;
            if less < MIN_DAMPING { 0.0 } else { less }
        } else if ratio < 0.25 {
            (used_damping * 2.0).max(FIRST_DAMPING)
        } else {
            used_damping
        };
    }
}

pub(super) fn solve(
    problem: &Problem,
    control: &mut Control<'_>,
) -> Result<Solution, Vec<ProblemError>> {
    let errors = problem.check();
    if !errors.is_empty() {
        return Err(errors);
    }
    let start = Instant::now();
    let setup = Setup::new(problem);
    // One job is one thread (the service runs jobs side by side): the
    // barycenter path first, then the rotations.
    let Some(barycenters) = setup.barycenters() else {
        return Err(vec![ProblemError::OutOfRange]);
    };
    let Some((mut x, coarse_iterations)) = initial_iterate(&setup, control, start) else {
        return Err(vec![ProblemError::OutOfRange]);
    };
    let run = newton(
        &setup,
        control,
        start,
        &mut x,
        setup.barycentric_objective(&barycenters),
    );
    let (_, g) = setup.gradient(&x.matrices);
    let s = problem.body.barycenter();
    let nodes: Vec<Pose> = x
        .rotations
        .iter()
        .zip(&barycenters)
        .map(|(rotation, q)| Pose::new(*rotation, q - rotation * s))
        .collect();
    let energies = energies(&setup, &barycenters, &x.matrices, &nodes);
    let key_deviations = problem
        .keys
        .iter()
        .zip(&setup.grid.key_nodes)
        .map(|(key, &node)| {
            (problem.body.distance_squared(&nodes[node], &key.pose) / problem.body.mass()).sqrt()
        })
        .collect();
    let convergence = Convergence {
        converged: run.reason == Reason::Tolerance,
        reason: run.reason,
        iterations: run.iterations,
        coarse_iterations,
        gradient_norm: setup.gradient_norm(&g),
        max_imbalance: report::max_imbalance(&setup.grid, &setup.fixed, &g),
        constraint_violation: report::constraint_violation(&x.matrices),
        solve_time: start.elapsed(),
        history: run.history,
    };
    Ok(Solution::new(
        problem,
        setup.grid,
        nodes,
        energies,
        key_deviations,
        convergence,
    ))
}

/// Grids with more steps than this in a key interval start from the motion
/// solved on a grid [`COARSENING`] times coarser, interpolated: the fine grid
/// then needs only the last, quadratically convergent Newton steps.
const SEQUENCE_ABOVE_STEPS: usize = 4000;
const COARSENING: usize = 10;
/// A coarse grid's run stops at steps this small (or the caller's tolerance,
/// if larger): with quadratic convergence its error is then far below the
/// difference between the coarse and the fine discrete motions.
const COARSE_TOLERANCE: f64 = 1e-8;

/// The same problem on a grid [`COARSENING`] times coarser, if it is fine
/// enough to be worth it, or if its Newton matrix would not be formed (so
/// that the coarsest grid, solved from the slerp or projected-spline guess,
/// always takes the formed matrix, and the square root with its cut only
/// ever starts near the optimum).
fn coarser(problem: &Problem) -> Option<Problem> {
    let steps = problem.max_interval_steps();
    let square_root = linalg::uses_square_root(problem);
    if !(steps > SEQUENCE_ABOVE_STEPS || square_root && steps >= 8 * COARSENING) {
        return None;
    }
    let discretization = match problem.discretization {
        Discretization::StepsPerInterval(s) => {
            Discretization::StepsPerInterval(s.div_ceil(COARSENING))
        }
        Discretization::MaxStep(h) => Discretization::MaxStep(h * COARSENING as f64),
    };
    Some(Problem {
        discretization,
        ..problem.clone()
    })
}

/// The initial iterate and the Newton iterations spent on coarser grids:
/// the interpolated coarse solution on a fine grid, else the better of the
/// slerp and projected-spline guesses.
fn initial_iterate(
    setup: &Setup<'_>,
    control: &mut Control<'_>,
    start: Instant,
) -> Option<(Iterate, usize)> {
    if let Some(problem) = coarser(setup.problem) {
        let coarse = Setup::new(&problem);
        if let Some((mut x, mut count)) = initial_iterate(&coarse, control, start) {
            // The caller hears the coarse iterations too: a large job is
            // seen to be alive (and can be stopped) from its first second.
            let mut coarse_control = Control {
                tolerance: control.tolerance.max(COARSE_TOLERANCE),
                max_iterations: control.max_iterations,
                time_limit: control.time_limit,
                cancel: control.cancel,
                progress: match control.progress.as_mut() {
                    Some(progress) => Some(&mut **progress),
                    None => None,
                },
            };
            // The coarse grid's own barycenter part, so that its progress
            // reports are its whole objective too (0 if it cannot be solved:
            // the fine grid's own solve then refuses the job).
            let barycentric = coarse
                .barycenters()
                .map_or(0.0, |q| coarse.barycentric_objective(&q));
            count += newton(&coarse, &mut coarse_control, start, &mut x, barycentric).iterations;
            let fine = Iterate::new(setup, interpolate(&coarse, &x.rotations, setup));
            if fine.objective.is_finite() {
                return Some((fine, count));
            }
        }
    }
    [setup.slerp_rotations(), setup.projected_spline_rotations()]
        .into_iter()
        .map(|r| {
            let q: Vec<UnitQuaternion<f64>> = r
                .iter()
                .map(|m| {
                    UnitQuaternion::from_rotation_matrix(
                        &nalgebra::Rotation3::from_matrix_unchecked(*m),
                    )
                })
                .collect();
            Iterate::new(setup, q)
        })
        .filter(|x| x.objective.is_finite())
        .min_by(|a, b| a.objective.total_cmp(&b.objective))
        .map(|x| (x, 0))
}

/// Rotations on a coarse grid carried to a fine one: cubic Lagrange
/// interpolation through the four nearest coarse nodes in the tangent space
/// at the one before (key nodes are shared and kept exact). A piecewise
/// geodesic would not do: its kinks cost E2 of order one on the fine grid.
fn interpolate(
    coarse: &Setup<'_>,
    q: &[UnitQuaternion<f64>],
    fine: &Setup<'_>,
) -> Vec<UnitQuaternion<f64>> {
    let times = &coarse.grid.times;
    let n = times.len();
    let closed = coarse.grid.closed;
    let (start, end) = coarse.grid.range();
    let period = end - start;
    // Coarse node `i` (any integer when closed) and its time.
    let node = |i: isize| -> (usize, f64) {
        if closed {
            let laps = i.div_euclid(n as isize);
            let k = i.rem_euclid(n as isize) as usize;
            (k, times[k] + laps as f64 * period)
        } else {
            let k = i.clamp(0, n as isize - 1) as usize;
            (k, times[k])
        }
    };
    fine.grid
        .times
        .iter()
        .enumerate()
        .map(|(k, &t)| {
            if fine.fixed[k] {
                return fine.target[k].rotation;
            }
            let a = times.partition_point(|&c| c <= t).saturating_sub(1) as isize;
            // The stencil a-1..a+2, shifted inside an open grid.
            let first = if closed {
                a - 1
            } else {
                (a - 1).clamp(0, (n as isize - 4).max(0))
            };
            let (base, _) = node(a);
            let stencil: Vec<(f64, Vector3<f64>)> = (first..first + 4)
                .map(|i| {
                    let (j, tj) = node(i);
                    (tj, (q[base].inverse() * q[j]).scaled_axis())
                })
                .collect();
            let mut v = Vector3::zeros();
            for (i, (ti, vi)) in stencil.iter().enumerate() {
                let weight: f64 = stencil
                    .iter()
                    .enumerate()
                    .filter(|(j, _)| *j != i)
                    .map(|(_, (tj, _))| (t - tj) / (ti - tj))
                    .product();
                v += vi * weight;
            }
            q[base] * UnitQuaternion::from_scaled_axis(v)
        })
        .collect()
}

fn energies(setup: &Setup<'_>, q: &[Vector3<f64>], r: &[Matrix3<f64>], nodes: &[Pose]) -> Energies {
    let body = &setup.problem.body;
    let m = body.mass();
    let bary = energy::parts(&setup.grid, q, |v| m * v.norm_squared());
    let rot = energy::parts(&setup.grid, r, |v| setup.rotational_norm(v));
    let fit: f64 = (0..nodes.len())
        .filter(|&k| setup.spring[k] > 0.0)
        .map(|k| setup.spring[k] * body.distance_squared(&nodes[k], &setup.target[k]))
        // Not `sum()`: the sum of no f64 terms is -0.0, which a result would print.
        .fold(0.0, |a, b| a + b);
    let weights = setup.problem.energy;
    let e1 = bary.e1 + rot.e1;
    let e2 = bary.e2 + rot.e2;
    Energies {
        objective: weights.e2 * e2 + weights.e1 * e1 + fit,
        e1,
        e2,
        e2_barycentric: bary.e2,
        e2_rotational: rot.e2,
        fit,
    }
}

/// The initial guess by slerp between consecutive keys along the shorter rotation.
pub fn slerp_rotations(problem: &Problem) -> Vec<Matrix3<f64>> {
    Setup::new(problem).slerp_rotations()
}

/// The initial guess by the unconstrained R^12 minimizer projected onto SO(3)
/// by the J-weighted polar decomposition.
pub fn projected_spline_rotations(problem: &Problem) -> Vec<Matrix3<f64>> {
    Setup::new(problem).projected_spline_rotations()
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::motion::testing::Stream;
    use crate::motion::{Closure, Discretization, EnergyWeights, Key};

    fn random_problem(seed: u64, closed: bool, energy: EnergyWeights) -> Problem {
        let mut rng = Stream(seed);
        let points: Vec<Vector3<f64>> = (0..5).map(|_| rng.vector(1.0)).collect();
        let weights: Vec<f64> = (0..5).map(|_| 1.5 + rng.next()).collect();
        let body = Body::from_points(&points, Some(&weights)).unwrap();
        let mut time = 0.0;
        let keys = (0..4)
            .map(|i| {
                time += 0.5 + 0.5 * (rng.next() + 1.0);
                Key {
                    time,
                    pose: Pose::new(
                        UnitQuaternion::from_scaled_axis(rng.vector(1.5)),
                        rng.vector(2.0),
                    ),
                    weight: (i % 2 == 1).then(|| 3.0 + rng.next()),
                }
            })
            .collect();
        Problem {
            body,
            keys,
            energy,
            closure: if closed {
                Closure::Closed { period: time + 1.0 }
            } else {
                Closure::Open
            },
            discretization: Discretization::StepsPerInterval(3),
            max_nodes: 1000,
        }
    }

    fn perturbed(setup: &Setup<'_>, rng: &mut Stream) -> Vec<UnitQuaternion<f64>> {
        setup
            .slerp_rotations()
            .iter()
            .zip(&setup.fixed)
            .map(|(m, &fixed)| {
                let q = UnitQuaternion::from_matrix(m);
                if fixed {
                    q
                } else {
                    q * UnitQuaternion::from_scaled_axis(rng.vector(0.4))
                }
            })
            .collect()
    }

    /// The pullback `w -> F(R exp([w]x))`.
    fn pullback(setup: &Setup<'_>, q: &[UnitQuaternion<f64>], w: &[Vector3<f64>]) -> f64 {
        let moved: Vec<UnitQuaternion<f64>> = q
            .iter()
            .zip(w)
            .map(|(q, w)| q * UnitQuaternion::from_scaled_axis(*w))
            .collect();
        setup.objective(&matrices(&moved))
    }

    #[test]
    fn polar_rotation_is_the_closest_rotation() {
        let mut rng = Stream(9);
        for _ in 0..20 {
            let r = UnitQuaternion::from_scaled_axis(rng.vector(3.0))
                .to_rotation_matrix()
                .into_inner();
            let s = Matrix3::from_fn(|i, j| if i == j { 1.5 + rng.next() } else { 0.0 });
            let planar = Matrix3::from_diagonal(&Vector3::new(2.0, 0.5, 0.0));
            for stretch in [s, planar] {
                // a = R S with S symmetric positive semidefinite: the polar factor is R.
                let p = polar_rotation(&(r * stretch));
                assert!((p - r).norm() < 1e-12, "{p} vs {r}");
            }
        }
    }

    #[test]
    fn gradient_and_hessian_match_finite_differences() {
        let energies = [
            EnergyWeights { e2: 1.0, e1: 0.0 },
            EnergyWeights { e2: 0.0, e1: 1.0 },
            EnergyWeights { e2: 1.0, e1: 0.3 },
        ];
        for (seed, closed, energy) in [
            (1, false, 0),
            (2, true, 0),
            (3, false, 1),
            (4, true, 1),
            (5, false, 2),
            (6, true, 2),
        ] {
            let problem = random_problem(seed, closed, energies[energy]);
            let setup = Setup::new(&problem);
            let mut rng = Stream(seed + 100);
            let q = perturbed(&setup, &mut rng);
            let r = matrices(&q);
            let (euclidean, g) = setup.gradient(&r);
            let hessian = setup.hessian(&r, &euclidean).to_dense();
            let n = r.len();
            let eps = 1e-4;
            let unit = |i: usize, scale: f64| {
                let mut w = vec![Vector3::zeros(); n];
                w[i / 3][i % 3] = scale;
                w
            };
            let free = |i: usize| !setup.fixed[i / 3];
            let scale = hessian.abs().max();
            for i in (0..3 * n).filter(|&i| free(i)) {
                let fd = (pullback(&setup, &q, &unit(i, eps))
                    - pullback(&setup, &q, &unit(i, -eps)))
                    / (2.0 * eps);
                let exact = g[i / 3][i % 3];
                assert!(
                    (fd - exact).abs() < 1e-6 * scale,
                    "seed {seed} gradient {i}: {fd} vs {exact}"
                );
                for j in (0..3 * n).filter(|&j| free(j)) {
                    let f = |si: f64, sj: f64| {
                        let mut w = unit(i, si * eps);
                        w[j / 3][j % 3] += sj * eps;
                        pullback(&setup, &q, &w)
                    };
                    let fd = (f(1.0, 1.0) - f(1.0, -1.0) - f(-1.0, 1.0) + f(-1.0, -1.0))
                        / (4.0 * eps * eps);
                    let exact = hessian[(i, j)];
                    assert!(
                        (fd - exact).abs() < 1e-5 * scale,
                        "seed {seed} hessian {i},{j}: {fd} vs {exact}"
                    );
                }
            }
        }
    }

    #[test]
    fn square_root_newton_system_is_the_formed_hessian() {
        let energies = [
            EnergyWeights { e2: 1.0, e1: 0.0 },
            EnergyWeights { e2: 1.0, e1: 0.3 },
        ];
        for (seed, closed, energy) in [(11, false, 0), (12, true, 0), (13, false, 1), (14, true, 1)]
        {
            let mut problem = random_problem(seed, closed, energies[energy]);
            if seed == 14 {
                // Cut the loop at an inner key: key 0 is approximated.
                problem.keys[0].weight = Some(2.0);
                problem.keys[1].weight = None;
            }
            let setup = Setup::new(&problem);
            let mut rng = Stream(seed + 100);
            let r = matrices(&perturbed(&setup, &mut rng));
            let (euclidean, g) = setup.gradient(&r);
            let mut formed = NewtonMatrix::Formed(setup.hessian(&r, &euclidean));
            let order = Order::new(&setup.grid, &setup.fixed).expect("an interpolated key");
            let mut root = setup.square_root_matrix(order, &r, &euclidean);
            let NewtonMatrix::SquareRoot(system) = &root else {
                unreachable!()
            };
            for _ in 0..3 {
                let w: Vec<Vector3<f64>> = setup
                    .fixed
                    .iter()
                    .map(|&f| if f { Vector3::zeros() } else { rng.vector(1.0) })
                    .collect();
                let a = formed.quadratic(&setup, &w, &g, 0.0);
                let b = crate::motion::linalg::square_root::quadratic(&**system, &order.gather(&w));
                assert!((a - b).abs() < 1e-10 * a.abs(), "seed {seed}: {a} vs {b}");
            }
            // Damped enough to be positive definite at this perturbed point.
            let damping = 100.0 * setup.damping_scale(&r, &euclidean);
            let solve = |m: &mut NewtonMatrix<'_>| {
                let mut w: Vec<Vector3<f64>> = g.iter().map(|g| -g).collect();
                m.factor(&setup, damping).unwrap().solve_in_place(&mut w);
                w
            };
            let (a, b) = (solve(&mut formed), solve(&mut root));
            let scale = a.iter().map(|v| v.amax()).fold(0.0, f64::max);
            for (a, b) in a.iter().zip(&b) {
                assert!((a - b).amax() < 1e-9 * scale, "seed {seed}: {a} vs {b}");
            }
            let (qa, qb) = (
                formed.quadratic(&setup, &a, &g, damping),
                root.quadratic(&setup, &b, &g, damping),
            );
            assert!(
                (qa - qb).abs() < 1e-9 * qa.abs(),
                "seed {seed}: {qa} vs {qb}"
            );
        }
    }

    #[test]
    fn fine_grids_start_from_the_coarse_solution() {
        for closed in [false, true] {
            let mut problem = random_problem(31, closed, EnergyWeights { e2: 1.0, e1: 0.1 });
            problem.discretization = Discretization::StepsPerInterval(5000);
            problem.max_nodes = 100_000;
            let solution = crate::motion::solve(&problem, &mut Control::default()).unwrap();
            let c = &solution.convergence;
            assert_eq!(
                c.reason,
                Reason::Tolerance,
                "closed {closed}: {:#?}",
                c.history
            );
            assert!(c.coarse_iterations > 0, "closed {closed}");
            // The interpolated coarse motion is within Newton's basin: two
            // or three steps, each about the square of the one before.
            assert!(c.iterations <= 3, "closed {closed}: {:#?}", c.history);
            let first = c.history[1].step;
            assert!(first < 1e-3, "closed {closed}: {first}");
            let steps: Vec<f64> = c.history[1..].iter().map(|h| h.step).collect();
            for pair in steps.windows(2) {
                if pair[1] > 1e-13 {
                    assert!(
                        pair[1] < 50.0 * pair[0] * pair[0],
                        "closed {closed}: {steps:?}"
                    );
                }
            }
        }
    }

    #[test]
    fn newton_converges_quadratically_on_random_problems() {
        for seed in 0..12 {
            let energy = [
                EnergyWeights { e2: 1.0, e1: 0.0 },
                EnergyWeights { e2: 0.0, e1: 1.0 },
                EnergyWeights { e2: 1.0, e1: 0.2 },
            ][seed as usize % 3];
            let mut problem = random_problem(seed, seed % 2 == 0, energy);
            problem.discretization = Discretization::StepsPerInterval(16);
            let solution = crate::motion::solve(&problem, &mut Control::default()).unwrap();
            let c = &solution.convergence;
            assert_eq!(c.reason, Reason::Tolerance, "seed {seed}: {:#?}", c.history);
            // Once close, each step is at most a constant times the square of
            // the one before (until steps reach round-off).
            let steps: Vec<f64> = c
                .history
                .iter()
                .map(|h| h.step)
                .filter(|s| *s > 0.0)
                .collect();
            for pair in steps.windows(2) {
                if pair[0] < 1e-3 && pair[1] > 1e-13 {
                    assert!(
                        pair[1] < 100.0 * pair[0] * pair[0],
                        "seed {seed}: {steps:?}"
                    );
                }
            }
        }
    }
}
