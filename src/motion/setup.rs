//! The discretized problem: the grid, the keys on their nodes, the body's
//! moments, and on the node rotations the objective's value, its gradient
//! and its Hessian (as formulated in [`super::newton`], summed over
//! [`super::terms`]); and the barycenter path's exact solve, with the flat
//! matrix formed or from its square root ([`super::linalg`]). The Newton
//! system at an iterate is built in [`super::newton_system`].

use std::cell::OnceCell;

use nalgebra::{Matrix3, Vector3};

use super::body::Body;
use super::energy::QuadraticForm;
use super::grid::Grid;
use super::linalg::banded::{BlockBanded, FactorError};
use super::linalg::free_loop::FreeLoop;
use super::linalg::systems::{self, FlatSystem, Frame, Order, OrderedFactor, RotationSystem};
use super::linalg::{self, Factored, LoopBlocks};
use super::pose::{Pose, hat, vee};
use super::problem::{EnergyWeights, Problem};
use super::rotations::{Compensated, KeyRotation, RotationMatrices, step_minus_one};
use super::terms::{
    Barycentric, Clamp, Fit, FitSpring, Objective, Rotational, Smoothness, Targets, Term,
};
use super::watch::{Stop, Watch};

/// How a closed loop without a fixed node is factored: with one node more
/// fixed, its rigid mode taken out through its stiffness
/// ([`linalg::free_loop`]).
pub(super) struct Pin {
    /// The node fixed in the loop's pinned factors.
    pub node: usize,
    /// The setup's fixed nodes and the pin.
    pub fixed: Vec<bool>,
    /// The pinned matrices' square-root order, where they have one.
    pub order: Option<Order>,
    /// The Euclidean gradient of the rotations' objective's linear part (its
    /// pull toward the keys, `-2 T_k J`): what breaks the invariance of the
    /// rest under a common rotation. At the nodes where it is not zero
    /// (those the keys pull), ascending.
    pub linear_gradient: Vec<(usize, Matrix3<f64>)>,
}

/// A body whose least inertia is below this fraction of its largest is
/// slender: its steps spin about that axis apart ([`Setup::retract`]).
const SLENDER: f64 = 0.1;

/// The fixed data of one problem: grid, energy matrix, keys on nodes.
pub(super) struct Setup<'p> {
    pub problem: &'p Problem,
    pub grid: Grid,
    /// The objective as a sum of its terms ([`super::terms`]).
    pub objective: Objective<'p>,
    /// Interpolated keys' nodes.
    pub fixed: Vec<bool>,
    /// The clamped end rows of keys with a twist ([`Clamp`]).
    pub clamp: Clamp,
    /// The Hessian weight of every one-node term at each node (the fit of
    /// keys on nodes, and clamp): the square-root systems' diagonal rows.
    pub one_node: Vec<f64>,
    /// The interpolated key's pose at its node (identity elsewhere).
    pub target: Vec<Pose>,
    /// The approximated keys' two halves, the barycenter and the rotation
    /// matrix, one per fit spring.
    fit_barycenters: Vec<Vector3<f64>>,
    fit_rotations: Vec<KeyRotation>,
    /// The clamped end rows' targets, the same two halves.
    clamp_barycenters: Vec<Vector3<f64>>,
    clamp_rotations: Vec<Matrix3<f64>>,
    pub second_moment: Matrix3<f64>,
    pub inertia: Matrix3<f64>,
    /// The body's axis of least inertia (a stick's own axis): the retraction
    /// spins about it apart from the rest of the step ([`Setup::retract`]).
    pub spin_axis: Option<Vector3<f64>>,
    /// The Hessian weights besides E2's and the one-node terms' (E1, and
    /// the fit of keys between nodes), for the square-root systems' small
    /// part; `None` when there are none.
    small_form: Option<QuadraticForm>,
    /// With E2 or E3, the node order of the square-root systems (see
    /// [`super::linalg::square_root`]); `None` where the matrices are formed and
    /// Cholesky-factored (E1 alone, or a closed grid with no interpolated key).
    pub order: Option<Order>,
    /// `[e_b]x J^1/2` and `I^1/2`.
    pub hat_root: [Matrix3<f64>; 3],
    pub inertia_root: Matrix3<f64>,
    /// A closed loop without a fixed node: how its factorizations pin it
    /// ([`linalg::free_loop`]); `None` for every other grid.
    pub free_loop: Option<Pin>,
    /// The factored flat matrix, shared by the barycenter and the R^12 guess.
    flat: OnceCell<Option<Factored>>,
    /// When the run this setup belongs to must stop: looked at by its
    /// factorizations and by the Newton loop.
    pub watch: Watch<'p>,
}

impl<'p> Setup<'p> {
    pub(super) fn new(problem: &'p Problem) -> Setup<'p> {
        Setup::watched(problem, Watch::default()).expect("an unwatched setup never stops")
    }

    /// The setup of `problem` for a run that stops when `watch` says so
    /// (looked at between its passes over the nodes, each a few
    /// milliseconds at 10^6 nodes).
    pub(super) fn watched(problem: &'p Problem, watch: Watch<'p>) -> Result<Setup<'p>, Stop> {
        let look = || watch.stopped().map_or(Ok(()), Err);
        let grid = Grid::new(problem);
        look()?;
        let n = grid.len();
        let mut fixed = vec![false; n];
        let mut target = vec![Pose::identity(); n];
        for (key, &node) in problem.keys.iter().zip(&grid.key_nodes) {
            if key.weight.is_none() {
                target[node] = key.pose;
                fixed[node] = true;
            }
        }
        let clamp = Clamp::new(problem, &grid, &problem.body);
        // E3's prescribed states fix the nodes next to their keys.
        for &(node, pose) in &clamp.pinned {
            fixed[node] = true;
            target[node] = pose;
        }
        let fit = Fit::new(problem, &grid);
        look()?;
        let small_form = (problem.energy.e1 != 0.0 || fit.couples_neighbors()).then(|| {
            let mut form = QuadraticForm::new(
                &grid,
                EnergyWeights {
                    e3: 0.0,
                    e2: 0.0,
                    e1: problem.energy.e1,
                },
            );
            fit.add_weights_where(&mut form, false);
            form
        });
        // The square root only where the formed matrix is too ill-conditioned
        // (see `linalg::FORMED_RUN`, `linalg::FORMED_E3_RUN`): it costs about
        // twice as much per factorization. (The random-problem sweeps of
        // tests/motion_newton.rs also passed with the E2 square root everywhere.)
        look()?;
        let square_root = linalg::uses_square_root(problem);
        let square_root_order = |fixed: &[bool]| {
            if square_root {
                Order::new(&grid, fixed)
            } else {
                None
            }
        };
        let order = square_root_order(&fixed);
        let second_moment = problem.body.second_moment();
        let inertia = problem.body.inertia();
        let spin_axis = {
            let eigen = inertia.symmetric_eigen();
            let least = eigen.eigenvalues.imin();
            (eigen.eigenvalues[least] < SLENDER * eigen.eigenvalues.max())
                .then(|| eigen.eigenvectors.column(least).into_owned())
        };
        look()?;
        let clamp_barycenters = clamp.springs.iter().map(|s| s.barycenter).collect();
        let clamp_rotations: Vec<Matrix3<f64>> = clamp.springs.iter().map(|s| s.rotation).collect();
        let mut one_node = QuadraticForm {
            diag: vec![0.0; n],
            band: Vec::new(),
            bandwidth: 0,
        };
        fit.add_weights_where(&mut one_node, true);
        // (E3's velocity rows couple two nodes: the square-root systems
        // take them as row blocks, `Frame::velocity`.)
        clamp.add_weights_where(&mut one_node, false);
        let one_node = one_node.diag;
        let key_pose = |s: &FitSpring| &problem.keys[s.key].pose;
        let fit_barycenters = fit
            .springs
            .iter()
            .map(|s| problem.body.barycenter_at(key_pose(s)))
            .collect();
        let fit_rotations: Vec<KeyRotation> = fit
            .springs
            .iter()
            .map(|s| KeyRotation::new(&key_pose(s).rotation))
            .collect();
        look()?;
        let smoothness = Smoothness::new(&grid, problem.energy);
        look()?;
        let mut terms = vec![Term::Smoothness(smoothness), Term::Fit(fit)];
        if !clamp.springs.is_empty() {
            terms.push(Term::Clamp(clamp.clone()));
        }
        let objective = Objective::new(&grid, terms, watch);
        look()?;
        let free_loop = (grid.closed && !fixed.contains(&true)).then(|| {
            let node = 0;
            let mut pinned = fixed.clone();
            pinned[node] = true;
            let order = square_root_order(&pinned);
            let key_matrices: Vec<Matrix3<f64>> = fit_rotations.iter().map(|y| y.matrix).collect();
            let targets = Targets {
                keys: &key_matrices,
                clamp: &clamp_rotations,
            };
            let linear_gradient = objective
                .half_gradient(&grid, &vec![Matrix3::zeros(); n], targets)
                .into_iter()
                .enumerate()
                .filter(|(_, g)| *g != Matrix3::zeros())
                .map(|(k, g)| (k, g * second_moment * 2.0))
                .collect();
            Pin {
                node,
                fixed: pinned,
                order,
                linear_gradient,
            }
        });
        look()?;
        Ok(Setup {
            problem,
            objective,
            fixed,
            clamp,
            one_node,
            fit_barycenters,
            fit_rotations,
            clamp_barycenters,
            clamp_rotations,
            target,
            second_moment,
            inertia,
            spin_axis,
            small_form,
            order,
            free_loop,
            hat_root: RotationSystem::hat_root(&second_moment),
            inertia_root: systems::symmetric_root(&inertia),
            grid,
            flat: OnceCell::new(),
            watch,
        })
    }

    /// The nodes the Newton matrix's factorizations fix and their
    /// square-root order: a free loop's pinned ones, else the setup's.
    pub(super) fn factored_fixing(&self) -> (&[bool], Option<Order>) {
        match &self.free_loop {
            Some(pin) => (&pin.fixed, pin.order),
            None => (&self.fixed, self.order),
        }
    }

    /// The frame with the nodes `fixed` fixed (a free loop's pinned factor
    /// fixes one more).
    pub(super) fn frame<'a>(&'a self, order: Order, fixed: &'a [bool]) -> Frame<'a> {
        Frame {
            grid: &self.grid,
            fixed,
            spring: &self.one_node,
            e2: self.problem.energy.e2,
            e3: self.problem.energy.e3,
            small_form: self.small_form.as_ref(),
            velocity: &self.clamp.velocity_stencils,
            order,
        }
    }

    /// The flat matrix factored: from its square root where the Newton
    /// matrix is, else formed, and from its square root after all where the
    /// formed matrix fails to factor. (The formed matrix's entries reach
    /// `h^-3` of the shortest step while, with every key approximated, its
    /// smallest eigenvalue is the fit's: keys 1.3e-4 of the other
    /// intervals apart put the two some 10^16 apart, and the rounding of
    /// the formed entries made it indefinite, refusing a valid job, sweep
    /// case 630 of tests/motion_robust.rs. Its square root's condition is
    /// the square root of that.)
    pub(super) fn flat_factor(&self) -> Option<Factored> {
        match &self.free_loop {
            Some(pin) => self.free_loop_flat_factor(pin),
            None => self.flat_factor_fixing(&self.fixed, self.order),
        }
    }

    /// [`Setup::flat_factor`] with the nodes `fixed` fixed, from the square
    /// root in the order `order` where there is one.
    fn flat_factor_fixing(&self, fixed: &[bool], order: Option<Order>) -> Option<Factored> {
        let from_root = |order: Order| {
            let system = FlatSystem {
                frame: self.frame(order, fixed),
            };
            OrderedFactor::new(&system, order, &self.watch, Default::default())
                .ok()
                .map(|f| Factored::SquareRoot(Box::new(f)))
        };
        // A closed square root whose cut's correction does not factor (a
        // step 1e-9 of the span next to the cut) falls back on the formed;
        // one that stopped does not (forming the matrix is a pass over the
        // nodes that looks at no watch: 84 ms at 10^6 nodes).
        if let Some(factor) = order.and_then(from_root) {
            return Some(factor);
        }
        self.watch.stopped().is_none().then_some(())?;
        // (A free loop's pin is fixed as the Newton matrix's is.)
        let mut matrix = self.flat_matrix();
        for (k, (&fixing, &fixed_before)) in fixed.iter().zip(&self.fixed).enumerate() {
            if fixing && !fixed_before {
                matrix.fix(k);
            }
        }
        match matrix.factor_watched(&self.watch, Default::default()) {
            Ok(f) => Some(Factored::Formed(Box::new(f))),
            Err(FactorError::NotPositiveDefinite { .. })
                if order.is_none()
                    && self.problem.energy.e3 == 0.0
                    && self.problem.energy.e2 != 0.0 =>
            {
                Order::new(&self.grid, fixed).and_then(from_root)
            }
            Err(_) => None,
        }
    }

    /// The flat matrix of a closed loop without a fixed node
    /// ([`linalg::free_loop`]): factored pinned, its common shift taken out
    /// through the stiffness the terms other than the smoothness energies
    /// give it (theirs, of differences, is zero).
    fn free_loop_flat_factor(&self, pin: &Pin) -> Option<Factored> {
        let pinned = self.flat_factor_fixing(&pin.fixed, pin.order)?;
        let blocks = LoopBlocks {
            stiffness: self
                .objective
                .shift_stiffness(&self.grid)
                .into_iter()
                .map(|s| Matrix3::identity() * s)
                .collect(),
            ..Default::default()
        };
        FreeLoop::new(pin.node, pinned, blocks, &self.watch)
            .map(|f| Factored::FreeLoop(Box::new(f)))
    }

    /// A closed loop's rigid mode on the rotations at `r` and its
    /// stiffness `(H + diag(damping_k 1)) E` ([`linalg::free_loop`]).
    ///
    /// The mode is a common rotation from the left, `R_k -> exp([a]x) R_k`,
    /// that is `w_k = R_k^T a`: `E_k = R_k^T`. The objective is a quadratic
    /// form `q` in the rotation matrices (smoothness and fit alike, of the
    /// `<R_k, R_l>_J`, which such a rotation leaves unchanged) plus the fit's
    /// linear pull toward its keys. Of an invariant function the pullback's
    /// gradient along the mode only turns: `grad(s E) = J_r(s E)^T grad(0)`
    /// (`J_r` the right Jacobian of `exp`, `1 - [v]x / 2 + ..`), so its
    /// Hessian gives `(H_q E)_k a = (R_k^T a) x g_k / 2`, from the gradient
    /// `g_k` of `q` alone; the linear pull's pullback Hessian is its
    /// curvature block alone. Both are the exponential retraction's; the
    /// split one ([`Setup::retract`]) adds its spin block of the whole
    /// gradient, node by node. None holds a difference of the smoothness
    /// entries of `h^-3`, which the product `H E` would round against.
    pub(super) fn loop_rotation_mode_into(
        &self,
        pin: &Pin,
        r: &RotationMatrices,
        euclidean: &[Matrix3<f64>],
        damping: &[f64],
        blocks: &mut LoopBlocks,
    ) {
        blocks.mode.clear();
        blocks.mode.extend(r.at.iter().map(|r| r.transpose()));
        blocks.stiffness.clear();
        let mut pulled = pin.linear_gradient.iter().peekable();
        blocks.stiffness.extend((0..r.len()).map(|k| {
            let linear = pulled
                .next_if(|(node, _)| *node == k)
                .map_or(Matrix3::zeros(), |(_, g)| *g);
            let m = r[k].tr_mul(&(euclidean[k] - linear));
            let g = vee(&(m - m.transpose()));
            let d = damping.get(k).copied().unwrap_or(0.0);
            let spin = self
                .spin_axis
                .map_or(Matrix3::zeros(), |n| systems::spin_block(&g, &n));
            (hat(&g) * -0.5
                + spin
                + systems::curvature_block(&linear, &r[k], self.spin_axis.as_ref())
                + Matrix3::identity() * d)
                * blocks.mode[k]
        }));
    }

    /// The rotation `q` moved by the body-frame step `w`: `q exp([w]x)`, or
    /// with a spin axis `n`, `q exp([w - (w.n) n]x) exp([(w.n) n]x)`; the
    /// step's quaternion as one plus a part formed apart, so that `q`, held
    /// compensated, moves by the step to eps of the step
    /// ([`Compensated::turned`]).
    pub(super) fn retract(&self, q: &Compensated, w: &Vector3<f64>) -> Compensated {
        let u = match &self.spin_axis {
            Some(n) => {
                let spin = w.dot(n);
                // `(1 + a)(1 + b) - 1`.
                let (a, b) = (step_minus_one(&(w - n * spin)), step_minus_one(&(n * spin)));
                a + b + a * b
            }
            None => step_minus_one(w),
        };
        q.turned(&u)
    }

    /// Drops the flat factor, built again should it be asked for.
    pub(super) fn release_flat(&mut self) {
        self.flat = OnceCell::new();
    }

    pub(super) fn body(&self) -> &Body {
        &self.problem.body
    }

    pub(super) fn free_count(&self) -> usize {
        self.fixed.iter().filter(|f| !**f).count()
    }

    /// What the terms pull the barycenters toward.
    pub(super) fn barycenter_targets(&self) -> Targets<'_, Vector3<f64>> {
        Targets {
            keys: &self.fit_barycenters,
            clamp: &self.clamp_barycenters,
        }
    }

    /// What the terms pull the rotation matrices toward.
    pub(super) fn rotation_targets(&self) -> Targets<'_, Matrix3<f64>, KeyRotation> {
        Targets {
            keys: &self.fit_rotations,
            clamp: &self.clamp_rotations,
        }
    }

    /// The rotational half of `d^2`, `tr(V J V^T)`.
    pub(super) fn rotational(&self) -> Rotational {
        Rotational {
            second_moment: self.second_moment,
        }
    }

    /// The key segment containing node `k`: the keys before and after its
    /// time and the fraction of the way between them.
    pub(super) fn key_segment(&self, k: usize) -> (usize, usize, f64) {
        let keys = &self.problem.keys;
        let last = keys.len() - 1;
        let t = self.grid.times[k];
        let segment = keys.partition_point(|key| key.time <= t).max(1) - 1;
        let (a, b) = match (segment == last, self.grid.closed) {
            (false, _) => (segment, segment + 1),
            // The last node of an open grid is the last key.
            (true, false) => return (last, last, 0.0),
            // Only a closed grid has nodes after its last key: the seam.
            (true, true) => (last, 0),
        };
        let ta = keys[a].time;
        let tb = if b == 0 {
            self.grid.range().1
        } else {
            keys[b].time
        };
        (a, b, (t - ta) / (tb - ta))
    }

    /// Minimizes the flat quadratic `sum L_kl <x_k, x_l> + sum rho_k |x_k - y_k|^2`
    /// over free nodes, one coordinate triple per node, starting from `x`, in
    /// up to `rounds` Newton steps: each after the first is iterative
    /// refinement of the one before, from the residual formed by differences
    /// (accurate however fine the grid), and rounds stop once a correction
    /// is at the rounding level or no longer shrinks tenfold. `None` when the
    /// matrix, positive definite in exact arithmetic, fails to factor in
    /// floating point (only at absurd scales), or when the watch says stop.
    pub(super) fn solve_flat(
        &self,
        x: &mut [Vector3<f64>],
        y: Targets<'_, Vector3<f64>>,
        rounds: usize,
    ) -> Option<()> {
        if self.free_count() == 0 {
            return Some(());
        }
        let factor = self.flat.get_or_init(|| self.flat_factor()).as_ref()?;
        let mut previous = f64::INFINITY;
        for _ in 0..rounds {
            // (The caller tells a stop from a failure by the watch.)
            self.watch.stopped().is_none().then_some(())?;
            let half_gradient = self.objective.half_gradient(&self.grid, x, y);
            self.watch.stopped().is_none().then_some(())?;
            let mut r: Vec<Vector3<f64>> = (0..x.len())
                .map(|k| {
                    if self.fixed[k] {
                        Vector3::zeros()
                    } else {
                        -half_gradient[k]
                    }
                })
                .collect();
            factor.solve_watched(&mut r, &self.watch);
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
    pub(super) fn flat_matrix(&self) -> BlockBanded {
        let n = self.grid.len();
        let mut matrix = BlockBanded::zeros(n, self.objective.weights.bandwidth, self.grid.closed);
        for k in 0..n {
            if self.fixed[k] {
                *matrix.diag_mut(k) = Matrix3::identity();
                continue;
            }
            *matrix.diag_mut(k) = Matrix3::identity() * self.objective.weights.diag[k];
            for d in 1..=self.objective.weights.bandwidth {
                match self.grid.neighbor(k, d as isize) {
                    Some(l) if !self.fixed[l] => {
                        *matrix.upper_mut(k, d) =
                            Matrix3::identity() * self.objective.weights.band[k][d - 1]
                    }
                    _ => {}
                }
            }
        }
        matrix
    }

    /// The barycenter path: the exact minimizer of its quadratic.
    pub(super) fn barycenters(&self) -> Option<Vec<Vector3<f64>>> {
        let body = self.body();
        let keys: Vec<Vector3<f64>> = self
            .problem
            .keys
            .iter()
            .map(|k| body.barycenter_at(&k.pose))
            .collect();
        let mut q = self.watch.map_nodes(self.grid.len(), |k| {
            let (a, b, s) = self.key_segment(k);
            keys[a] * (1.0 - s) + keys[b] * s
        });
        // (The flat solve keeps fixed nodes where they start.)
        for (node, pose) in &self.clamp.pinned {
            q[*node] = body.barycenter_at(pose);
        }
        self.watch.stopped().is_none().then_some(())?;
        self.solve_flat(&mut q, self.barycenter_targets(), 6)?;
        Some(q)
    }

    /// The barycenter path's part of the objective (seed, Theorem 3: it
    /// splits off the rotations' part and is fixed before their iteration),
    /// fit included: `m |q_k - q(P_k)|^2` is the barycentric half of `d^2`.
    pub(super) fn barycentric_objective(&self, q: &[Vector3<f64>]) -> f64 {
        let metric = Barycentric {
            mass: self.body().mass(),
        };
        self.objective
            .value(&self.grid, q, self.barycenter_targets(), &metric)
    }

    /// The rotational part of the objective.
    pub(super) fn objective(&self, r: &RotationMatrices) -> f64 {
        self.objective
            .value(&self.grid, r, self.rotation_targets(), &self.rotational())
    }

    /// The decrease of the rotational objective from rotations `r` to
    /// `trial`, with the rounding it is computed to.
    ///
    /// Computed from the step, not as the difference of two objective
    /// values: with `delta = trial - r` the quadratic objective changes by
    /// exactly `sum <G_k, delta_k> + F_0(delta)` (`G` the Euclidean gradient
    /// at `r`, `F_0` the objective's quadratic part; `delta`, its steps'
    /// differences too, formed from the quaternions:
    /// [`RotationMatrices::change`]). So this rounds relative to the
    /// change's own terms, where the difference of two objective values
    /// carries the rounding of the whole objective: a job whose energy sits
    /// in one short interval (keys 1e-9 apart) would have every change
    /// elsewhere below that noise. (The rotations being held compensated,
    /// a trial is the step it was asked to be to eps of the step: no floor
    /// below which a step cannot be realized. Such a floor, `2 eps sum
    /// |G_k|` for rotations stored to eps, took real rises of 3e-8 on the
    /// close keys' sweep as steps it could not tell.)
    pub(super) fn decrease(
        &self,
        r: &RotationMatrices,
        euclidean: &[Matrix3<f64>],
        trial: &RotationMatrices,
        delta: &mut RotationMatrices,
    ) -> Decrease {
        let watch = &self.watch;
        // (`delta`: the caller's memory, reused from step to step.)
        delta.change(&self.grid, trial, r, watch);
        let first = watch.sum_nodes(r.len(), |k| euclidean[k].dot(&delta[k]));
        let size = watch.sum_nodes(r.len(), |k| euclidean[k].norm() * delta[k].norm());
        let second = self
            .objective
            .quadratic_part(&self.grid, delta, &self.rotational());
        Decrease {
            value: -(first + second),
            rounding: 16.0 * f64::EPSILON * (size + second),
        }
    }

    /// Euclidean gradients `G_k` and Riemannian gradients `g_k` (zero at fixed nodes).
    pub(super) fn gradient(&self, r: &RotationMatrices) -> (Vec<Matrix3<f64>>, Vec<Vector3<f64>>) {
        let (mut euclidean, mut riemannian) = (Vec::new(), Vec::new());
        self.gradient_into(r, &mut euclidean, &mut riemannian);
        (euclidean, riemannian)
    }

    /// [`Setup::gradient`] into `euclidean` and `riemannian`, whose memory
    /// it reuses.
    pub(super) fn gradient_into(
        &self,
        r: &RotationMatrices,
        euclidean: &mut Vec<Matrix3<f64>>,
        riemannian: &mut Vec<Vector3<f64>>,
    ) {
        // Half the flat gradient, turned into `G` where it stands.
        self.objective
            .half_gradient_into(&self.grid, r, self.rotation_targets(), euclidean);
        // (One pass for both.)
        let j = self.second_moment;
        self.watch.map_nodes_into(riemannian, r.len(), |k| {
            let g = &mut euclidean[k];
            *g = if self.fixed[k] {
                Matrix3::zeros()
            } else {
                *g * j * 2.0
            };
            let m = r[k].tr_mul(g);
            vee(&(m - m.transpose()))
        });
    }

    /// The exact Hessian of the pullback at `r` (identity rows at fixed nodes).
    pub(super) fn hessian(&self, r: &RotationMatrices, euclidean: &[Matrix3<f64>]) -> BlockBanded {
        // (An empty matrix: `hessian_into` sizes and zeroes it once.)
        let mut h = BlockBanded::zeros(0, self.objective.weights.bandwidth, false);
        self.hessian_into(r, euclidean, &mut h);
        h
    }

    /// [`Setup::hessian`] into `h`, whose memory it reuses.
    pub(super) fn hessian_into(
        &self,
        r: &RotationMatrices,
        euclidean: &[Matrix3<f64>],
        h: &mut BlockBanded,
    ) {
        let n = r.len();
        let j = self.second_moment;
        h.reset(n, self.objective.weights.bandwidth, self.grid.closed);
        // `J [e_b]x`, the same at every block: formed once, not per block.
        let j_hat = [0, 1, 2].map(|b| j * hat(&Vector3::ith(b, 1.0)));
        for k in 0..n {
            if self.fixed[k] {
                *h.diag_mut(k) = Matrix3::identity();
                continue;
            }
            *h.diag_mut(k) = self.inertia * (2.0 * self.objective.weights.diag[k])
                + systems::curvature_block(&euclidean[k], &r[k], self.spin_axis.as_ref());
            for d in 1..=self.objective.weights.bandwidth {
                let Some(l) = self.grid.neighbor(k, d as isize) else {
                    continue;
                };
                if self.fixed[l] {
                    continue;
                }
                // B is linear and B(1) = I, so B(C) = I + B(C - 1) with
                // C - 1 = R_l^T (R_k - R_l) formed from the exact difference:
                // this keeps the small part of the block accurate to its own size.
                let c_minus_one = -r[l].tr_mul(&r.span(&self.grid, k, d));
                let mut deviation = Matrix3::zeros();
                for (b, j_hat) in j_hat.iter().enumerate() {
                    let column = vee(&(j_hat * c_minus_one)) * 2.0;
                    deviation.set_column(b, &column);
                }
                *h.upper_mut(k, d) =
                    (self.inertia + deviation) * (2.0 * self.objective.weights.band[k][d - 1]);
            }
        }
    }

    /// [`Setup::damping_metric_into`] into a new vector.
    #[cfg(test)]
    pub(super) fn damping_metric(
        &self,
        r: &RotationMatrices,
        euclidean: &[Matrix3<f64>],
    ) -> Vec<f64> {
        let mut metric = Vec::new();
        self.damping_metric_into(r, euclidean, &mut metric);
        metric
    }

    /// The damping metric at `r`, `D_k = d_k 1`, with `d_k` the size
    /// (Frobenius norm) of node `k`'s curvature block `S_k` (the retraction's
    /// second-order term in [`Setup::hessian`], where indefiniteness comes
    /// from), floored at `1e-12` of the node's stiffness.
    ///
    /// Why this metric: `S_k + d_k 1` is positive semidefinite and the rest
    /// of the Hessian is, so `H + nu D` is positive definite for every
    /// `nu >= 1`: the damping a factorization needs is a number between 0
    /// and 1 on every job (rejected steps may raise it further, to shorten
    /// the step: see `newton::next_damping`). It is local, so a grid whose
    /// steps differ by 10^10 (keys 1e-9 apart) is damped where its
    /// curvature is, not by the largest curvature anywhere;
    /// and isotropic, so a slender body's tiny inertia about its axis (where
    /// the retraction couples to the stiff axes) does not force damping of
    /// the stiff axes 10^8 times too strong, as the kinetic metric `c_k I`
    /// did. Like the kinetic metric it is proportional to the node's dual
    /// length on a smooth motion (`G_k` is a force density times `c_k`), so
    /// damping shifts the smooth modes alike. (The stiffness diagonal would
    /// damp the smooth, soft modes by a factor of order `h^-4` too much.)
    /// Into `metric`, whose memory it reuses.
    pub(super) fn damping_metric_into(
        &self,
        r: &RotationMatrices,
        euclidean: &[Matrix3<f64>],
        metric: &mut Vec<f64>,
    ) {
        let largest = self.inertia.symmetric_eigenvalues().max();
        self.watch.map_nodes_into(metric, r.len(), |k| {
            if self.fixed[k] {
                return 0.0;
            }
            let curvature = systems::curvature_block(&euclidean[k], &r[k], self.spin_axis.as_ref());
            let stiffness = 2.0 * self.objective.weights.diag[k] * largest;
            curvature.norm().max(1e-12 * stiffness)
        });
    }

    /// The rotations of unit quaternions `q`, as the objective takes them.
    #[cfg(test)]
    pub(super) fn matrices(&self, q: &[nalgebra::UnitQuaternion<f64>]) -> RotationMatrices {
        let mut matrices = RotationMatrices {
            quaternions: q.iter().map(Compensated::new).collect(),
            ..RotationMatrices::default()
        };
        matrices.fill(&self.grid, &self.watch);
        matrices
    }

    pub(super) fn gradient_norm(&self, g: &[Vector3<f64>]) -> f64 {
        let inverse = self.inertia.try_inverse().unwrap_or_else(Matrix3::identity);
        g.iter().map(|g| g.dot(&(inverse * g))).sum::<f64>().sqrt()
    }
}

/// [`Setup::decrease`]'s answer.
pub(super) struct Decrease {
    pub value: f64,
    /// The rounding `value` is computed to.
    pub rounding: f64,
}

#[cfg(test)]
pub(super) mod tests {
    use super::*;
    use crate::motion::guess;
    use crate::motion::testing::{
        SAMPLE_ENERGIES, Stream, random_problem, with_keys_between_nodes, with_twists,
    };
    use nalgebra::UnitQuaternion;
    pub(in crate::motion) fn perturbed(
        setup: &Setup<'_>,
        rng: &mut Stream,
    ) -> Vec<UnitQuaternion<f64>> {
        guess::slerp(setup)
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

    /// The split retraction moves a stick's own axis where the step's tilt
    /// alone puts it, whatever its spin; it is `exp([w]x)` to first order
    /// and `exp([w + s (w x n) / 2]x)` to second (`s = w . n`: the term that
    /// `systems::spin_block` adds to the curvature block, checked against
    /// finite differences in the test below).
    #[test]
    fn the_retraction_spins_about_the_axis_of_least_inertia_apart() {
        let mut problem = random_problem(3, false, SAMPLE_ENERGIES[0]);
        let axis = Vector3::new(1.0, 2.0, -2.0) / 3.0;
        let side = axis.cross(&Vector3::z()).normalize();
        let points = [axis, -axis, side * 1e-4, -side * 1e-4];
        problem.body = Body::from_points(&points, None).unwrap();
        let setup = Setup::new(&problem);
        let n = setup.spin_axis.expect("a stick has a spin axis");
        assert!((n.dot(&axis).abs() - 1.0).abs() < 1e-12, "{n}");
        let mut rng = Stream(5);
        for _ in 0..100 {
            let q = UnitQuaternion::from_scaled_axis(rng.vector(3.0));
            let w = rng.vector(1.5);
            let tilt = w - n * w.dot(&n);
            let retract = |w: &Vector3<f64>| setup.retract(&Compensated::new(&q), w).rounded();
            let (moved, tilted) = (retract(&w) * n, retract(&tilt) * n);
            assert!((moved - tilted).norm() < 1e-14, "{moved} vs {tilted}");
            for t in [1e-2, 1e-3] {
                let w = w * t;
                let split = retract(&w);
                let term = w.cross(&n) * (w.dot(&n) / 2.0);
                let second = q * UnitQuaternion::from_scaled_axis(w + term);
                let first = q * UnitQuaternion::from_scaled_axis(w);
                let third = w.norm().powi(3);
                assert!(split.angle_to(&second) < third, "t {t}");
                assert!(
                    (split.angle_to(&first) - term.norm()).abs() < third,
                    "t {t}"
                );
            }
        }
    }

    fn pullback(setup: &Setup<'_>, q: &[UnitQuaternion<f64>], w: &[Vector3<f64>]) -> f64 {
        let moved: Vec<UnitQuaternion<f64>> = q
            .iter()
            .zip(w)
            .map(|(q, w)| setup.retract(&Compensated::new(q), w).rounded())
            .collect();
        setup.objective(&setup.matrices(&moved))
    }

    #[test]
    fn gradient_and_hessian_match_finite_differences() {
        let energies = SAMPLE_ENERGIES;
        // (Seeds 7 to 10 and 15 to 18 with twists at the interpolated keys:
        // the clamped end rows, terms/clamp.rs; 11 to 18 with E3; 23 to 26
        // with approximated keys between nodes, terms/fit.rs.)
        for (seed, closed, energy, twists, between) in [
            (1, false, 0, false, false),
            (2, true, 0, false, false),
            (3, false, 1, false, false),
            (4, true, 1, false, false),
            (5, false, 2, false, false),
            (6, true, 2, false, false),
            (7, false, 0, true, false),
            (8, true, 0, true, false),
            (9, false, 2, true, false),
            (10, true, 2, true, false),
            (11, false, 3, false, false),
            (12, true, 3, false, false),
            (13, false, 4, false, false),
            (14, true, 4, false, false),
            (15, false, 3, true, false),
            (16, true, 3, true, false),
            (17, false, 4, true, false),
            (18, true, 4, true, false),
            (23, false, 0, false, true),
            (24, true, 0, false, true),
            (25, false, 1, false, true),
            (26, true, 2, true, true),
        ] {
            let mut problem = random_problem(seed, closed, energies[energy]);
            if twists {
                problem = with_twists(problem, seed + 50);
            }
            if between {
                problem = with_keys_between_nodes(problem, seed + 70);
                let grid = Grid::new(&problem);
                assert!(grid.key_fractions.iter().filter(|a| **a > 0.0).count() >= 3);
            }
            derivatives_match_finite_differences(&problem, seed);
        }
    }

    /// Slender bodies, whose steps spin apart (`Setup::retract`): the
    /// Hessian with the spin blocks is the split pullback's.
    #[test]
    fn slender_bodies_gradient_and_hessian_match_finite_differences() {
        for (seed, closed, energy) in [(31, false, 0), (32, true, 0), (33, false, 2), (34, true, 1)]
        {
            let mut problem = random_problem(seed, closed, SAMPLE_ENERGIES[energy]);
            let axis = Vector3::new(0.3, -0.4, 0.5).normalize();
            let side = axis.cross(&Vector3::x()).normalize();
            let points = [axis, -axis * 0.7, side * 0.05, -side * 0.05];
            problem.body = Body::from_points(&points, None).unwrap();
            let setup = Setup::new(&problem);
            let n = setup.spin_axis.expect("slender");
            assert!((n.dot(&axis).abs() - 1.0).abs() < 1e-9, "{n}");
            derivatives_match_finite_differences(&problem, seed);
        }
    }

    fn derivatives_match_finite_differences(problem: &Problem, seed: u64) {
        {
            assert!(problem.check().is_empty(), "{:?}", problem.check());
            let setup = Setup::new(problem);
            let mut rng = Stream(seed + 100);
            let q = perturbed(&setup, &mut rng);
            let r = setup.matrices(&q);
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
}
