//! The motion with obstacles: the constrained minimizer of the same
//! objective, at every free node every feature point's ball outside every
//! obstacle ([`super::obstacles`]).
//!
//! The seed closes with obstacle avoidance as an open problem and points to
//! barrier surfaces (Hofer and Pottmann 2004). A clearance constraint
//! `c(q_k, R_k) >= 0` couples a node's barycenter and rotation (a feature
//! point is `q + R (p - s)`), so the exact split of `d^2` (seed, eqs. 2-4)
//! that lets obstacle-free jobs solve the barycenters by one linear solve
//! and the rotations by Newton on SO(3) no longer holds. Here both halves
//! are iterated together, six unknowns per free node: `q_k <- q_k + dq_k`
//! and the rotations' own retraction [`Setup::retract`] (body frame, as in
//! [`super::newton`]), whose Hessian blocks [`Setup::hessian`] gives.
//!
//! Method, in three phases, all inside one damped Newton iteration:
//!
//! 1. **Feasibility.** The unconstrained motion (the starting point) may
//!    pass through an obstacle. A quadratic penalty on every clearance
//!    below a small margin pushes the path out along the clearance
//!    gradient, its weight raised tenfold until every node is strictly
//!    clear. This only finds a start inside the feasible set; the answer
//!    is the barrier's and the finish's. A path that cannot be pushed out
//!    (14 raises, a weight 10^14 times the first) ends not converged,
//!    with reason `infeasible`.
//! 2. **Log-barrier continuation** `F - mu sum log c` with `mu` divided by
//!    ten per stage down to `1e-9` of its start. Each constraint touches one
//!    node, so the barrier adds a 6x6 block per node and keeps the band.
//! 3. **Active-set finish.** The barrier leaves active constraints at
//!    `c = mu / lambda`, not 0: the constraints with small clearance are
//!    then held at equality by Newton steps on the KKT system (Schur
//!    complement of the active constraints' Jacobian), which converge
//!    quadratically from the barrier's point and multipliers; a constraint
//!    whose multiplier turns negative is released and one that is violated
//!    is added, until the answer is a KKT point: active clearances 0 to
//!    rounding, multipliers >= 0, the Lagrangian's gradient 0.
//!
//! The linear systems: with the barrier's blocks the Newton matrix is
//! banded in 6x6 blocks (3x3 blocks of bandwidth up to 2 for each half,
//! plus the coupling inside each node). The existing factorizations are
//! 3x3-block and decoupled; a conjugate-gradient solve preconditioned by
//! them was considered and rejected: at small `mu` an active constraint
//! adds a rank-one term `(lambda^2 / mu) a a^T` whose barycentric and
//! rotational parts the decoupled preconditioner sees separately, leaving
//! preconditioned eigenvalues near `mu` (as many as active constraints),
//! so the iteration count grows without bound as `mu -> 0`. The matrix is
//! instead factored directly by faer's sparse Cholesky (its fill-reducing
//! ordering keeps the band, and a closed grid's wrap-around is just more
//! nonzeros), symbolically once per grid. Being formed, it inherits the
//! formed matrix's conditioning limit ([`super::linalg::FORMED_RUN`]):
//! obstacle jobs are refused beyond it (`Problem::check`).

use faer::Side;
use faer::linalg::solvers::Solve;
use faer::sparse::linalg::solvers::{Llt, SymbolicLlt};
use faer::sparse::{SparseColMat, Triplet};
use nalgebra::{DMatrix, DVector, Matrix3, Matrix6, Vector3, Vector6};

use super::linalg::banded::BlockBanded;
use super::linalg::systems;
use super::newton::Iterate;
use super::obstacles::Obstacles;
use super::pose::hat;
use super::setup::Setup;
use super::watch::{Stop, Watch};

/// The clearance (internal length units, where the body's radius of
/// gyration is about 1) the feasibility phase aims for.
const FEASIBILITY_MARGIN: f64 = 1e-2;
/// Tenfold raises of the feasibility phase's penalty weight before the
/// motion is declared stuck.
const MAX_PENALTY_ROUNDS: usize = 14;
/// Newton iterations per barrier stage.
const MAX_STAGE_ITERATIONS: usize = 60;
/// The last barrier parameter, relative to the first.
const FINAL_MU: f64 = 1e-9;
/// A constraint with less clearance than this (internal length units,
/// where the body's radius of gyration is about 1) when the barrier ends
/// starts the finish as active.
const ACTIVE_CLEARANCE: f64 = 1e-6;
/// The most active constraints the finish's dense Schur complement takes.
const MAX_ACTIVE: usize = 3000;
/// The largest rotation one step may give a node (as in the unconstrained
/// iteration: far from the exponential's cut locus).
const MAX_STEP_ROTATION: f64 = 1.0;

/// The Newton step `-A^-1 g` from a factored `A`.
fn solve_with(llt: &Llt<usize, f64>, g: &DVector<f64>) -> DVector<f64> {
    let mut d = faer::Mat::from_fn(g.len(), 1, |i, _| -g[i]);
    llt.solve_in_place(d.as_mut());
    DVector::from_fn(g.len(), |i, _| d[(i, 0)])
}

/// One constraint: feature point `point`'s ball at free node `node` (index
/// into the free nodes) against obstacle `obstacle`.
#[derive(Clone, Copy, Debug, PartialEq)]
struct Constraint {
    node: usize,
    point: usize,
    obstacle: usize,
}

/// A constraint's value and derivatives in the node's six unknowns
/// `(dq, w)`.
struct Linearized {
    value: f64,
    gradient: Vector6<f64>,
    hessian: Matrix6<f64>,
}

/// What the constrained solve found.
pub(super) struct Outcome {
    pub barycenters: Vec<Vector3<f64>>,
    pub x: Iterate,
    /// The Lagrangian's Riemannian gradient on the rotations, per node (0
    /// at fixed nodes): what the report's imbalance measures.
    pub rotational_gradient: Vec<Vector3<f64>>,
    pub active: usize,
    pub max_multiplier: f64,
    pub min_multiplier: f64,
    pub kkt_residual: f64,
    pub feasible: bool,
    pub converged: bool,
    pub iterations: usize,
    /// `(objective, gradient norm of the Lagrangian)` after each iteration.
    pub history: Vec<(f64, f64)>,
}

/// The iterate: barycenters and rotations.
struct State {
    q: Vec<Vector3<f64>>,
    x: Iterate,
}

struct Solver<'a> {
    setup: &'a Setup<'a>,
    obstacles: &'a Obstacles,
    watch: &'a Watch<'a>,
    /// Feature points relative to the barycenter, body coordinates.
    arms: Vec<Vector3<f64>>,
    /// The free nodes, and each node's index among them.
    free: Vec<usize>,
    index: Vec<Option<usize>>,
    mass: f64,
    symbolic: Option<SymbolicLlt<usize>>,
    iterations: usize,
    history: Vec<(f64, f64)>,
    /// Told of every iteration: its count, objective and gradient norm.
    progress: &'a mut dyn FnMut(usize, f64, f64),
}

/// Solves the constrained problem from the unconstrained motion
/// (`barycenters`, `x`), telling `progress` of each iteration (its count,
/// objective and gradient norm). Obstacles must be non-empty.
pub(super) fn solve(
    setup: &Setup<'_>,
    obstacles: &Obstacles,
    watch: &Watch<'_>,
    progress: &mut dyn FnMut(usize, f64, f64),
    barycenters: Vec<Vector3<f64>>,
    x: Iterate,
) -> Result<Outcome, Stop> {
    let mut solver = Solver::new(setup, obstacles, watch, progress);
    let mut state = State { q: barycenters, x };
    let feasible = solver.feasibility_and_barrier(&mut state)?;
    let finish = if feasible {
        solver.finish(&mut state)?
    } else {
        None
    };
    let (active, lambda) = finish.unwrap_or_default();
    let converged = feasible && (active.is_empty() || !lambda.is_empty());
    let residual = solver.lagrangian_gradient(&state, &active, &lambda);
    let scale = solver.gradient_scale(&state, &active, &lambda);
    let rotational_gradient = (0..setup.grid.len())
        .map(|k| match solver.index[k] {
            Some(f) => Vector3::new(
                residual[6 * f + 3],
                residual[6 * f + 4],
                residual[6 * f + 5],
            ),
            None => Vector3::zeros(),
        })
        .collect();
    Ok(Outcome {
        barycenters: state.q,
        x: state.x,
        rotational_gradient,
        active: active.len(),
        max_multiplier: lambda.iter().copied().fold(0.0, f64::max),
        min_multiplier: lambda.iter().copied().fold(f64::INFINITY, f64::min).min(
            // No active constraint: no multiplier below 0.
            if lambda.is_empty() {
                0.0
            } else {
                f64::INFINITY
            },
        ),
        kkt_residual: residual.norm() / scale,
        feasible,
        converged,
        iterations: solver.iterations,
        history: solver.history,
    })
}

impl<'a> Solver<'a> {
    fn new(
        setup: &'a Setup<'a>,
        obstacles: &'a Obstacles,
        watch: &'a Watch<'a>,
        progress: &'a mut dyn FnMut(usize, f64, f64),
    ) -> Solver<'a> {
        let body = setup.body();
        let s = body.barycenter();
        let free: Vec<usize> = (0..setup.grid.len()).filter(|&k| !setup.fixed[k]).collect();
        let mut index = vec![None; setup.grid.len()];
        for (f, &k) in free.iter().enumerate() {
            index[k] = Some(f);
        }
        Solver {
            setup,
            obstacles,
            watch,
            arms: body.feature_points().iter().map(|(p, _)| p - s).collect(),
            free,
            index,
            mass: body.mass(),
            symbolic: None,
            iterations: 0,
            history: Vec::new(),
            progress,
        }
    }

    /// An iteration's history entry, and its progress report.
    fn record(&mut self, state: &State, gradient_norm: f64) {
        let objective = self.objective(state);
        self.history.push((objective, gradient_norm));
        (self.progress)(self.iterations, objective, gradient_norm);
    }

    fn look(&self) -> Result<(), Stop> {
        self.watch.stopped().map_or(Ok(()), Err)
    }

    fn all_constraints(&self) -> Vec<Constraint> {
        let mut all =
            Vec::with_capacity(self.free.len() * self.arms.len() * self.obstacles.shapes.len());
        for node in 0..self.free.len() {
            for point in 0..self.arms.len() {
                for obstacle in 0..self.obstacles.shapes.len() {
                    all.push(Constraint {
                        node,
                        point,
                        obstacle,
                    });
                }
            }
        }
        all
    }

    /// The clearance of `c` at the state (without derivatives).
    fn clearance(&self, state: &State, c: Constraint) -> f64 {
        let k = self.free[c.node];
        let x = state.q[k] + state.x.matrices[k] * self.arms[c.point];
        self.obstacles.shapes[c.obstacle].signed_distance(&x) - self.obstacles.radius(c.point)
    }

    /// The clearance of `c` with its gradient and Hessian in `(dq, w)`:
    /// the point is `x = q + R (a + w x a + w x (w x a) / 2 + ...)`, so
    /// `dx/dw = -R [a]x`, and the second-order term adds
    /// `sym(n' a^T) - (n' . a) 1` (`n' = R^T grad phi`) to the rotational
    /// block, as the retraction's curvature term does in [`Setup::hessian`],
    /// and so does the split retraction's spin term (`systems::spin_block`).
    fn linearized(&self, state: &State, c: Constraint) -> Linearized {
        let k = self.free[c.node];
        let r = state.x.matrices[k];
        let a = self.arms[c.point];
        let x = state.q[k] + r * a;
        let d = self.obstacles.shapes[c.obstacle].distance(&x);
        let n_body = r.transpose() * d.gradient;
        let jw = -r * hat(&a);
        let mut gradient = Vector6::zeros();
        gradient.fixed_rows_mut::<3>(0).copy_from(&d.gradient);
        gradient.fixed_rows_mut::<3>(3).copy_from(&a.cross(&n_body));
        let na = n_body * a.transpose();
        let spin = (self.setup.spin_axis).map_or(Matrix3::zeros(), |n| {
            systems::spin_block(&a.cross(&n_body), &n)
        });
        let curvature = (na + na.transpose()) * 0.5 - Matrix3::identity() * n_body.dot(&a) + spin;
        let qw = d.hessian * jw;
        let mut hessian = Matrix6::zeros();
        hessian.fixed_view_mut::<3, 3>(0, 0).copy_from(&d.hessian);
        hessian.fixed_view_mut::<3, 3>(0, 3).copy_from(&qw);
        hessian
            .fixed_view_mut::<3, 3>(3, 0)
            .copy_from(&qw.transpose());
        hessian
            .fixed_view_mut::<3, 3>(3, 3)
            .copy_from(&(jw.transpose() * d.hessian * jw + curvature));
        Linearized {
            value: d.value - self.obstacles.radius(c.point),
            gradient,
            hessian,
        }
    }

    /// The objective `F` at the state.
    fn objective(&self, state: &State) -> f64 {
        self.setup.barycentric_objective(&state.q) + state.x.objective
    }

    /// `F - mu sum log c`, or `None` where a clearance is not positive (or
    /// the value is not finite).
    fn merit(&self, state: &State, mu: f64) -> Option<f64> {
        let mut barrier = 0.0;
        for c in self.all_constraints() {
            let value = self.clearance(state, c);
            if value.is_nan() || value <= 0.0 {
                return None;
            }
            barrier -= value.ln();
        }
        let merit = self.objective(state) + mu * barrier;
        merit.is_finite().then_some(merit)
    }

    /// The objective's gradient in the free nodes' `(dq, w)`, and the
    /// rotations' Hessian.
    fn objective_derivatives(&self, state: &State) -> (DVector<f64>, BlockBanded) {
        let setup = self.setup;
        let half = setup
            .objective
            .half_gradient(&setup.grid, &state.q, setup.barycenter_targets());
        let (euclidean, riemannian) = setup.gradient(&state.x.matrices);
        let hessian = setup.hessian(&state.x.matrices, &euclidean);
        let mut g = DVector::zeros(6 * self.free.len());
        for (f, &k) in self.free.iter().enumerate() {
            // The barycentric half's metric is m |v|^2: its gradient is
            // 2 m times the flat half gradient.
            let gq = half[k] * (2.0 * self.mass);
            g.fixed_rows_mut::<3>(6 * f).copy_from(&gq);
            g.fixed_rows_mut::<3>(6 * f + 3).copy_from(&riemannian[k]);
        }
        (g, hessian)
    }

    /// The Newton matrix: the objective's Hessian (barycentric weights
    /// `2 m L`, the rotations' blocks) plus the per-node blocks `extra`,
    /// with `nu` times each diagonal entry added (Levenberg-Marquardt).
    /// Upper triangle, the same pattern on every call.
    fn matrix(
        &self,
        rotations: &BlockBanded,
        extra: &[Matrix6<f64>],
        nu: f64,
    ) -> Option<SparseColMat<usize, f64>> {
        let setup = self.setup;
        let weights = &setup.objective.weights;
        let m2 = 2.0 * self.mass;
        let mut triplets = Vec::with_capacity(self.free.len() * (21 + 24 * weights.bandwidth));
        let largest = extra
            .iter()
            .zip(&self.free)
            .map(|(e, &k)| {
                (0..6)
                    .map(|i| e[(i, i)].abs())
                    .fold(m2 * weights.diag[k], f64::max)
            })
            .fold(0.0, f64::max);
        for (f, &k) in self.free.iter().enumerate() {
            let mut block = extra[f];
            for i in 0..3 {
                block[(i, i)] += m2 * weights.diag[k];
            }
            let rr = rotations.block(k, k);
            for i in 0..3 {
                for j in 0..3 {
                    block[(3 + i, 3 + j)] += rr[(i, j)];
                }
            }
            for i in 0..6 {
                let d = block[(i, i)].abs().max(1e-12 * largest);
                block[(i, i)] += nu * d;
            }
            for i in 0..6 {
                for j in i..6 {
                    triplets.push(Triplet::new(6 * f + i, 6 * f + j, block[(i, j)]));
                }
            }
            for d in 1..=weights.bandwidth {
                let Some(l) = setup.grid.neighbor(k, d as isize) else {
                    continue;
                };
                let Some(g) = self.index[l] else { continue };
                let qq = m2 * weights.band[k][d - 1];
                let rr = rotations.block(k, l);
                let mut push = |row: usize, col: usize, value: f64| {
                    let (row, col) = if row <= col { (row, col) } else { (col, row) };
                    triplets.push(Triplet::new(row, col, value));
                };
                for i in 0..3 {
                    push(6 * f + i, 6 * g + i, qq);
                    for j in 0..3 {
                        push(6 * f + 3 + i, 6 * g + 3 + j, rr[(i, j)]);
                    }
                }
            }
        }
        let n = 6 * self.free.len();
        SparseColMat::try_new_from_triplets(n, n, &triplets).ok()
    }

    /// Cholesky-factors the matrix (symbolically once per grid).
    fn factor(&mut self, matrix: &SparseColMat<usize, f64>) -> Option<Llt<usize, f64>> {
        if self.symbolic.is_none() {
            self.symbolic = SymbolicLlt::try_new(matrix.symbolic(), Side::Upper).ok();
        }
        let symbolic = self.symbolic.clone()?;
        Llt::try_new_with_symbolic(symbolic, matrix.as_ref(), Side::Upper).ok()
    }

    /// Factors the matrix with the least damping (from 0) that makes it
    /// positive definite.
    fn factor_damped(
        &mut self,
        rotations: &BlockBanded,
        extra: &[Matrix6<f64>],
    ) -> Result<Option<Llt<usize, f64>>, Stop> {
        let mut nu = 0.0;
        loop {
            self.look()?;
            if let Some(matrix) = self.matrix(rotations, extra, nu)
                && let Some(llt) = self.factor(&matrix)
            {
                return Ok(Some(llt));
            }
            nu = if nu == 0.0 { 1e-10 } else { nu * 10.0 };
            if nu > 1e6 {
                return Ok(None);
            }
        }
    }

    /// The state moved by `alpha d` (`d` in the free nodes' `(dq, w)`).
    fn step(&self, state: &State, d: &DVector<f64>, alpha: f64) -> State {
        let mut q = state.q.clone();
        let mut rotations = state.x.matrices.quaternions.clone();
        for (f, &k) in self.free.iter().enumerate() {
            q[k] += Vector3::new(d[6 * f], d[6 * f + 1], d[6 * f + 2]) * alpha;
            let w = Vector3::new(d[6 * f + 3], d[6 * f + 4], d[6 * f + 5]) * alpha;
            rotations[k] = self.setup.retract(&rotations[k], &w);
        }
        State {
            q,
            x: Iterate::compensated(self.setup, rotations),
        }
    }

    /// The backtracking line search of both stages: from the longest step
    /// [`Solver::step_limit`] allows, halved up to 60 times, the first whose
    /// `merit` (`None` where it is not defined) meets Armijo's condition
    /// against `current` and the slope along `d` is taken: `state` and
    /// `current` move to it. Returns whether the merit strictly decreased.
    fn backtrack(
        &self,
        state: &mut State,
        d: &DVector<f64>,
        slope: f64,
        current: &mut f64,
        merit: impl Fn(&Self, &State) -> Option<f64>,
    ) -> bool {
        let mut alpha = self.step_limit(d);
        for _ in 0..60 {
            let trial = self.step(state, d, alpha);
            if let Some(value) = merit(self, &trial)
                && value <= *current + 1e-4 * alpha * slope
            {
                let decreased = value < *current;
                *state = trial;
                *current = value;
                return decreased;
            }
            alpha *= 0.5;
        }
        false
    }

    /// The largest fraction of `d` that keeps every node's rotation within
    /// [`MAX_STEP_ROTATION`].
    fn step_limit(&self, d: &DVector<f64>) -> f64 {
        let largest = (0..self.free.len())
            .map(|f| Vector3::new(d[6 * f + 3], d[6 * f + 4], d[6 * f + 5]).norm())
            .fold(0.0, f64::max);
        if largest > MAX_STEP_ROTATION {
            MAX_STEP_ROTATION / largest
        } else {
            1.0
        }
    }

    /// Phases 1 and 2: returns whether the motion was made strictly clear
    /// of every obstacle (the state is then the last barrier stage's
    /// minimizer).
    fn feasibility_and_barrier(&mut self, state: &mut State) -> Result<bool, Stop> {
        let constraints = self.all_constraints();
        if constraints.is_empty() {
            return Ok(true);
        }
        let scale = self.objective(state).abs().max(1e-3);
        let clear = |solver: &Self, state: &State| {
            constraints
                .iter()
                .all(|&c| solver.clearance(state, c) > 0.0)
        };
        // Phase 1: a penalty on the clearance below the margin, its weight
        // raised tenfold until the motion is strictly clear.
        let mut weight = 1e2 * scale / (FEASIBILITY_MARGIN * FEASIBILITY_MARGIN);
        let mut rounds = 0;
        while !clear(self, state) {
            if rounds == MAX_PENALTY_ROUNDS {
                return Ok(false);
            }
            self.penalty_stage(state, weight)?;
            weight *= 10.0;
            rounds += 1;
        }
        // Phase 2: the barrier continuation, from a parameter at which the
        // barrier's push is felt at clearances of about a hundredth of the
        // motion's scale.
        let mu0 = 1e-2 * scale / self.free.len().max(1) as f64;
        let mut mu = mu0;
        self.barrier_stage(state, mu)?;
        while mu > mu0 * FINAL_MU {
            mu *= 0.1;
            self.barrier_stage(state, mu)?;
        }
        Ok(clear(self, state))
    }

    /// The penalty `weight sum max(0, margin - c)^2` added to the
    /// objective, minimized by damped Newton steps with a line search.
    fn penalty_stage(&mut self, state: &mut State, weight: f64) -> Result<(), Stop> {
        let constraints = self.all_constraints();
        let value = |solver: &Self, state: &State| {
            let deficit: f64 = constraints
                .iter()
                .map(|&c| {
                    (FEASIBILITY_MARGIN - solver.clearance(state, c))
                        .max(0.0)
                        .powi(2)
                })
                .sum();
            solver.objective(state) + weight * deficit
        };
        let mut current = value(self, state);
        for _ in 0..MAX_STAGE_ITERATIONS {
            self.look()?;
            let (mut g, rotations) = self.objective_derivatives(state);
            let mut extra = vec![Matrix6::zeros(); self.free.len()];
            for &c in &constraints {
                let l = self.linearized(state, c);
                let deficit = FEASIBILITY_MARGIN - l.value;
                if deficit <= 0.0 {
                    continue;
                }
                let mut node_g = g.fixed_rows_mut::<6>(6 * c.node);
                node_g -= l.gradient * (2.0 * weight * deficit);
                extra[c.node] +=
                    (l.gradient * l.gradient.transpose() - l.hessian * deficit) * (2.0 * weight);
            }
            let Some(llt) = self.factor_damped(&rotations, &extra)? else {
                return Ok(());
            };
            let d = solve_with(&llt, &g);
            let slope = g.dot(&d);
            self.iterations += 1;
            if !slope.is_finite() || -slope <= 1e-14 * current.abs() {
                return Ok(());
            }
            let accepted = self.backtrack(state, &d, slope, &mut current, |solver, trial| {
                Some(value(solver, trial))
            });
            self.record(state, g.norm());
            if !accepted {
                return Ok(());
            }
        }
        Ok(())
    }

    /// Newton on the barrier function at `mu` until its decrement is a
    /// small fraction of `mu` (or the line search can no longer tell a
    /// decrease from rounding).
    fn barrier_stage(&mut self, state: &mut State, mu: f64) -> Result<(), Stop> {
        let constraints = self.all_constraints();
        let Some(mut merit) = self.merit(state, mu) else {
            return Ok(());
        };
        for _ in 0..MAX_STAGE_ITERATIONS {
            self.look()?;
            let (mut g, rotations) = self.objective_derivatives(state);
            let mut extra = vec![Matrix6::zeros(); self.free.len()];
            for &c in &constraints {
                let l = self.linearized(state, c);
                let value = l.value;
                let f = c.node;
                let mut node_g = g.fixed_rows_mut::<6>(6 * f);
                node_g -= l.gradient * (mu / value);
                extra[f] += l.gradient * l.gradient.transpose() * (mu / (value * value))
                    - l.hessian * (mu / value);
            }
            self.look()?;
            let Some(llt) = self.factor_damped(&rotations, &extra)? else {
                return Ok(());
            };
            let d = solve_with(&llt, &g);
            let slope = g.dot(&d);
            self.iterations += 1;
            if !slope.is_finite() {
                return Ok(());
            }
            let decrement = -slope;
            // Converged, or at what the merit's rounding can tell.
            if decrement <= 1e-3 * mu || decrement <= 1e-14 * merit.abs() {
                self.record(state, g.norm());
                return Ok(());
            }
            // (A step the merit cannot tell from none ends the stage.)
            let accepted = self.backtrack(state, &d, slope, &mut merit, |solver, trial| {
                solver.merit(trial, mu)
            });
            self.record(state, g.norm());
            if !accepted {
                // No decrease the merit can tell from rounding.
                return Ok(());
            }
        }
        Ok(())
    }

    /// Phase 3: the active constraints held at equality by Newton steps on
    /// the KKT system. Returns the active constraints and their
    /// multipliers, or `None` (keeping the barrier's motion) where the
    /// finish does not converge.
    #[allow(clippy::type_complexity)]
    fn finish(&mut self, state: &mut State) -> Result<Option<(Vec<Constraint>, Vec<f64>)>, Stop> {
        let constraints = self.all_constraints();
        let mut active: Vec<Constraint> = constraints
            .iter()
            .copied()
            .filter(|&c| self.clearance(state, c) < ACTIVE_CLEARANCE)
            .collect();
        let start = State {
            q: state.q.clone(),
            x: Iterate::compensated(self.setup, state.x.matrices.quaternions.clone()),
        };
        for _round in 0..8 {
            if active.len() > MAX_ACTIVE {
                return Ok(None);
            }
            let Some(lambda) = self.kkt_newton(state, &active)? else {
                *state = start;
                return Ok(None);
            };
            // A negative multiplier: that constraint pulls; release the
            // most negative. A violated inactive constraint: hold it too.
            let largest = lambda.iter().copied().fold(0.0, f64::max);
            let negative = lambda
                .iter()
                .enumerate()
                .filter(|(_, l)| **l < -1e-10 * largest.max(f64::MIN_POSITIVE))
                .min_by(|a, b| a.1.total_cmp(b.1))
                .map(|(i, _)| i);
            let violated: Vec<Constraint> = constraints
                .iter()
                .copied()
                .filter(|c| !active.contains(c) && self.clearance(state, *c) < -1e-13)
                .collect();
            match (negative, violated.is_empty()) {
                (None, true) => return Ok(Some((active, lambda))),
                (Some(i), _) if violated.is_empty() => {
                    active.remove(i);
                }
                (_, _) => active.extend(violated),
            }
        }
        *state = start;
        Ok(None)
    }

    /// Newton steps on `grad F = J^T lambda`, `c_A = 0`, with
    /// `W = H_F - sum lambda_i H_ci + rho J^T J` (the augmentation keeps
    /// `W` positive definite where the reduced Hessian is, and does not
    /// change the step since `J d = -c`). The multipliers come from the
    /// Schur complement `J W^-1 J^T`. `None` when it does not converge.
    fn kkt_newton(
        &mut self,
        state: &mut State,
        active: &[Constraint],
    ) -> Result<Option<Vec<f64>>, Stop> {
        let m = active.len();
        let mut lambda = vec![0.0; m];
        // The augmentation's weight, relative to each node's own stiffness.
        let rho = 1.0;
        for iteration in 0..30 {
            self.look()?;
            let (g, rotations) = self.objective_derivatives(state);
            let lin: Vec<Linearized> = active.iter().map(|&c| self.linearized(state, c)).collect();
            let weights = &self.setup.objective.weights;
            // Each augmentation weight: rho times its node's own stiffness.
            let augmentation: Vec<f64> = active
                .iter()
                .zip(&lin)
                .map(|(c, l)| {
                    let k = self.free[c.node];
                    let stiffness =
                        (2.0 * self.mass * weights.diag[k]).max(rotations.block(k, k).norm());
                    rho * stiffness / l.gradient.norm_squared().max(f64::MIN_POSITIVE)
                })
                .collect();
            let mut extra = vec![Matrix6::zeros(); self.free.len()];
            for (((c, l), lam), weight) in active.iter().zip(&lin).zip(&lambda).zip(&augmentation) {
                extra[c.node] += l.gradient * l.gradient.transpose() * *weight - l.hessian * *lam;
            }
            let Some(llt) = self.factor_damped(&rotations, &extra)? else {
                return Ok(None);
            };
            let n = g.len();
            // Right-hand sides: the active gradients (columns of J^T), and
            // grad F + rho J^T c.
            let mut rhs = faer::Mat::<f64>::zeros(n, m + 1);
            for (i, ((c, l), weight)) in active.iter().zip(&lin).zip(&augmentation).enumerate() {
                for a in 0..6 {
                    rhs[(6 * c.node + a, i)] = l.gradient[a];
                    rhs[(6 * c.node + a, m)] += l.gradient[a] * weight * l.value;
                }
            }
            for i in 0..n {
                rhs[(i, m)] += g[i];
            }
            llt.solve_in_place(rhs.as_mut());
            // S = J Y, r = J z - c.
            let mut schur = DMatrix::zeros(m, m);
            let mut r = DVector::zeros(m);
            for (i, (c, l)) in active.iter().zip(&lin).enumerate() {
                for a in 0..6 {
                    let row = 6 * c.node + a;
                    for j in 0..m {
                        schur[(i, j)] += l.gradient[a] * rhs[(row, j)];
                    }
                    r[i] += l.gradient[a] * rhs[(row, m)];
                }
                r[i] -= l.value;
            }
            let schur = (&schur + schur.transpose()) * 0.5;
            let new_lambda = match schur.clone().cholesky() {
                Some(ch) => ch.solve(&r),
                None => match schur.lu().solve(&r) {
                    Some(x) => x,
                    None => return Ok(None),
                },
            };
            let d = DVector::from_fn(n, |i, _| {
                (0..m).map(|j| rhs[(i, j)] * new_lambda[j]).sum::<f64>() - rhs[(i, m)]
            });
            if !d.iter().all(|v| v.is_finite()) {
                return Ok(None);
            }
            lambda = new_lambda.iter().copied().collect();
            let size = (0..self.free.len())
                .map(|f| d.fixed_rows::<6>(6 * f).amax())
                .fold(0.0, f64::max);
            let next = self.step(state, &d, self.step_limit(&d));
            self.iterations += 1;
            let violation = active
                .iter()
                .map(|&c| self.clearance(&next, c).abs())
                .fold(0.0, f64::max);
            *state = next;
            self.record(state, g.norm());
            if size <= 1e-13 && violation <= 1e-14 {
                return Ok(Some(lambda));
            }
            if iteration >= 2 && violation <= 1e-13 && size <= 1e-11 {
                return Ok(Some(lambda));
            }
        }
        Ok(None)
    }

    /// `grad F - J^T lambda` in the free nodes' `(dq, w)`.
    fn lagrangian_gradient(
        &self,
        state: &State,
        active: &[Constraint],
        lambda: &[f64],
    ) -> DVector<f64> {
        let (mut g, _) = self.objective_derivatives(state);
        for (&c, lam) in active.iter().zip(lambda) {
            let l = self.linearized(state, c);
            let mut node = g.fixed_rows_mut::<6>(6 * c.node);
            node -= l.gradient * *lam;
        }
        g
    }

    /// What the KKT residual is measured against: the sizes of the
    /// objective's gradient and of the constraint forces, and the
    /// objective itself per internal length unit.
    fn gradient_scale(&self, state: &State, active: &[Constraint], lambda: &[f64]) -> f64 {
        let (g, _) = self.objective_derivatives(state);
        let forces: f64 = active
            .iter()
            .zip(lambda)
            .map(|(&c, lam)| (self.linearized(state, c).gradient * *lam).norm())
            .sum();
        (g.norm() + forces + self.objective(state).abs()).max(f64::MIN_POSITIVE)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::motion::body::Body;
    use crate::motion::obstacles::Obstacle;
    use crate::motion::testing::{SAMPLE_ENERGIES, Stream, random_problem};
    use nalgebra::UnitQuaternion;

    /// Each constraint's gradient and Hessian in `(dq, w)` are those of
    /// its clearance along the solver's own step (`Solver::step`, the
    /// retraction), by central differences: for a round body and for a
    /// slender one, whose steps spin apart (`Setup::retract`).
    #[test]
    fn a_constraints_derivatives_match_finite_differences_along_the_step() {
        for slender in [false, true] {
            let mut problem = random_problem(43, false, SAMPLE_ENERGIES[0]);
            if slender {
                let axis = Vector3::new(0.6, 0.0, 0.8);
                let side = Vector3::new(0.0, 1.0, 0.0) * 0.02;
                problem.body = Body::from_points(&[axis, -axis, side, -side], None).unwrap();
            }
            problem.obstacles = Obstacles {
                shapes: vec![Obstacle::Sphere {
                    center: Vector3::new(0.3, -0.2, 0.5),
                    radius: 0.4,
                }],
                radii: vec![],
                refine: None,
            };
            let setup = Setup::new(&problem);
            assert_eq!(setup.spin_axis.is_some(), slender);
            let watch = Watch::default();
            let mut progress = |_: usize, _: f64, _: f64| {};
            let solver = Solver::new(&setup, &problem.obstacles, &watch, &mut progress);
            let mut rng = Stream(44);
            let n = setup.grid.len();
            let rotations = (0..n)
                .map(|_| UnitQuaternion::from_scaled_axis(rng.vector(2.0)))
                .collect();
            let state = State {
                q: (0..n).map(|_| rng.vector(1.0)).collect(),
                x: Iterate::new(&setup, rotations),
            };
            let size = 6 * solver.free.len();
            let eps = 1e-4;
            for node in [0, solver.free.len() / 2] {
                for point in 0..solver.arms.len() {
                    let c = Constraint {
                        node,
                        point,
                        obstacle: 0,
                    };
                    let l = solver.linearized(&state, c);
                    let along = |d: &[(usize, f64)]| {
                        let mut step = DVector::zeros(size);
                        for (i, t) in d {
                            step[6 * node + i] += t;
                        }
                        solver.clearance(&solver.step(&state, &step, 1.0), c)
                    };
                    assert!((along(&[]) - l.value).abs() < 1e-14);
                    for i in 0..6 {
                        let fd = (along(&[(i, eps)]) - along(&[(i, -eps)])) / (2.0 * eps);
                        assert!(
                            (fd - l.gradient[i]).abs() < 1e-7,
                            "gradient {i}: {fd} vs {}",
                            l.gradient[i]
                        );
                        for j in 0..6 {
                            let f = |a: f64, b: f64| along(&[(i, a * eps), (j, b * eps)]);
                            let fd = (f(1.0, 1.0) - f(1.0, -1.0) - f(-1.0, 1.0) + f(-1.0, -1.0))
                                / (4.0 * eps * eps);
                            assert!(
                                (fd - l.hessian[(i, j)]).abs() < 1e-5,
                                "slender {slender} hessian {i},{j}: {fd} vs {}",
                                l.hessian[(i, j)]
                            );
                        }
                    }
                }
            }
        }
    }
}
