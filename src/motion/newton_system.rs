//! The Newton system at one iterate, `(H + nu D) w = -g`: the Hessian formed
//! and Cholesky-factored, or (E2 and E3 on fine grids, where the formed
//! matrix loses its smallest eigenvalues to rounding) factored from its square root
//! ([`super::linalg`]); its factorization with damping, and the quadratic
//! model's `w^T H w` for the reduction ratio.

use nalgebra::{Matrix3, Vector3};

use super::linalg::banded::{BlockBanded, FactorError};
use super::linalg::free_loop::FreeLoop;
use super::linalg::square_root::{self, CutRows, SquareRoot};
use super::linalg::systems::{Order, OrderedFactor, RotationSystem};
use super::linalg::{FactorBlocks, Factored};
use super::rotations::RotationMatrices;
use super::setup::Setup;
use super::watch::Watch;

/// The Newton matrix at one iterate: formed (with the memory of its damped
/// copy), or as a square root.
pub(super) enum NewtonMatrix<'s> {
    Formed(BlockBanded, Option<BlockBanded>, Point<'s>),
    SquareRoot(Box<RotationSystem<'s>>),
}

/// The iterate a Newton matrix is formed at: its rotations and their
/// Euclidean gradient.
#[derive(Clone, Copy)]
pub(super) struct Point<'s> {
    pub r: &'s RotationMatrices,
    pub euclidean: &'s [Matrix3<f64>],
}

/// The memory one iteration's Newton matrix leaves for the next: the
/// formed matrix and its damped copy, or the square root's damping.
#[derive(Default)]
pub(super) struct Spare {
    formed: Option<BlockBanded>,
    damped: Option<BlockBanded>,
    damping: Vec<f64>,
}

/// The most conjugate-gradient steps of [`NewtonMatrix::refine`].
const REFINEMENTS: usize = 8;
/// [`NewtonMatrix::refine`] stops once the step's error, in the matrix's
/// norm and estimated through the factor, is this fraction of the step.
const REFINED: f64 = 1e-4;

/// The memory of [`NewtonMatrix::refine`]: a free loop's step and
/// gradient in its own coordinates, and the iteration's.
#[derive(Default)]
pub(super) struct Refinement {
    split_step: Vec<Vector3<f64>>,
    split_gradient: Vec<Vector3<f64>>,
    iteration: Iteration,
}

/// The memory of [`conjugate_gradients`].
#[derive(Default)]
struct Iteration {
    residual: Vec<Vector3<f64>>,
    preconditioned: Vec<Vector3<f64>>,
    direction: Vec<Vector3<f64>>,
    product: Vec<Vector3<f64>>,
}

impl<'s> NewtonMatrix<'s> {
    /// The Newton matrix at `r`: as a square root where E2 or E3 makes the
    /// formed matrix too ill-conditioned to factor at fine grids.
    /// In the memory `spare` holds, where it has some.
    pub(super) fn new(
        setup: &'s Setup<'_>,
        r: &'s RotationMatrices,
        euclidean: &'s [Matrix3<f64>],
        spare: &mut Spare,
    ) -> NewtonMatrix<'s> {
        let (_, order) = setup.factored_fixing();
        match order {
            Some(order) => {
                let mut matrix = NewtonMatrix::square_root(setup, order, r, euclidean);
                if let NewtonMatrix::SquareRoot(system) = &mut matrix {
                    system.damping = std::mem::take(&mut spare.damping);
                }
                matrix
            }
            None => {
                let formed = match spare.formed.take() {
                    Some(mut h) => {
                        setup.hessian_into(r, euclidean, &mut h);
                        h
                    }
                    None => setup.hessian(r, euclidean),
                };
                NewtonMatrix::Formed(formed, spare.damped.take(), Point { r, euclidean })
            }
        }
    }

    /// Its memory, for the next iteration's.
    pub(super) fn into_spare(self, spare: &mut Spare) {
        match self {
            NewtonMatrix::Formed(formed, damped, _) => {
                spare.formed = Some(formed);
                spare.damped = damped;
            }
            NewtonMatrix::SquareRoot(system) => spare.damping = system.damping,
        }
    }

    /// The square-root form of a formed matrix that failed to factor
    /// undamped, where the grid has one (E2 without E3; an open grid, or a
    /// closed one with an interpolated node to cut at); `None` otherwise.
    ///
    /// Why: the formed matrix's entries reach `h^-3` of the shortest step,
    /// so with keys 1e-4 of the other intervals apart they are 10^12 above
    /// the soft modes of the long intervals, and further where every key
    /// is approximated (the fit's springs alone hold the rigid modes). Its
    /// rounding then makes it indefinite near the optimum, the damping that
    /// lets it factor is far larger than those eigenvalues, and the damped
    /// steps gain only linearly (sweep cases 630 and 728 of
    /// tests/motion_robust.rs: 30 iterations without converging, now 3 and
    /// 9). The square root's condition is the square root of the formed
    /// one's. (Where the matrix is indefinite in exact arithmetic the
    /// square root fails to factor too, and is damped as the formed one
    /// would be.)
    pub(super) fn rooted(
        &self,
        setup: &'s Setup<'_>,
        r: &'s RotationMatrices,
        euclidean: &'s [Matrix3<f64>],
    ) -> Option<NewtonMatrix<'s>> {
        let energy = setup.problem.energy;
        let formed = matches!(self, NewtonMatrix::Formed(..));
        if !formed || energy.e3 != 0.0 || energy.e2 == 0.0 {
            return None;
        }
        let order = Order::new(&setup.grid, &setup.fixed)?;
        Some(NewtonMatrix::square_root(setup, order, r, euclidean))
    }

    /// The square-root form, whatever the grid (tests compare it with the formed).
    pub(super) fn square_root(
        setup: &'s Setup<'_>,
        order: Order,
        r: &'s RotationMatrices,
        euclidean: &'s [Matrix3<f64>],
    ) -> NewtonMatrix<'s> {
        let (fixed, _) = setup.factored_fixing();
        let frame = setup.frame(order, fixed);
        NewtonMatrix::SquareRoot(Box::new(RotationSystem {
            frame,
            r,
            euclidean,
            inertia: setup.inertia,
            hat_root: setup.hat_root,
            inertia_root: setup.inertia_root,
            damping: Vec::new(),
            spin_axis: setup.spin_axis,
        }))
    }

    /// Factors `H + diag(damping_k 1)` (`damping` empty or all zero: `H`),
    /// into `blocks` where they fit; a closed loop without a fixed node
    /// pinned, its rigid mode taken out ([`crate::motion::linalg::free_loop`]).
    pub(super) fn factor(
        &mut self,
        setup: &Setup<'_>,
        damping: &[f64],
        blocks: FactorBlocks,
    ) -> Result<Factored, FactorError> {
        let point = self.point();
        let mut blocks = blocks;
        let mut loop_blocks = std::mem::take(&mut blocks.free_loop);
        let pinned = self.factor_pinned(setup, damping, blocks)?;
        let Some(pin) = &setup.free_loop else {
            return Ok(pinned);
        };
        setup.loop_rotation_mode_into(pin, point.r, point.euclidean, damping, &mut loop_blocks);
        let solve = FreeLoop::new(pin.node, pinned, loop_blocks, &setup.watch);
        if let Some(stop) = setup.watch.stopped() {
            return Err(FactorError::Stopped(stop));
        }
        solve
            .map(|f| Factored::FreeLoop(Box::new(f)))
            .ok_or(FactorError::NotPositiveDefinite { block: pin.node })
    }

    fn point(&self) -> Point<'s> {
        match self {
            NewtonMatrix::Formed(_, _, point) => *point,
            NewtonMatrix::SquareRoot(system) => Point {
                r: system.r,
                euclidean: system.euclidean,
            },
        }
    }

    /// [`NewtonMatrix::factor`] of the matrix itself, the pin fixed.
    fn factor_pinned(
        &mut self,
        setup: &Setup<'_>,
        damping: &[f64],
        blocks: FactorBlocks,
    ) -> Result<Factored, FactorError> {
        let pin = setup.free_loop.as_ref().map(|pin| pin.node);
        let point = self.point();
        match self {
            NewtonMatrix::Formed(hessian, damped, _) => {
                let factor = if damping.iter().any(|d| *d > 0.0) || pin.is_some() {
                    let system = damped.get_or_insert_with(|| hessian.clone());
                    system.copy_from(hessian);
                    for (k, d) in damping.iter().enumerate() {
                        if !setup.fixed[k] {
                            *system.diag_mut(k) += Matrix3::identity() * *d;
                        }
                    }
                    if let Some(k) = pin {
                        system.fix(k);
                    }
                    system.factor_watched(&setup.watch, blocks)
                } else {
                    hessian.factor_watched(&setup.watch, blocks)
                };
                factor.map(|f| Factored::Formed(Box::new(f)))
            }
            NewtonMatrix::SquareRoot(system) => {
                system.damping.clear();
                system.damping.extend_from_slice(damping);
                let order = system.frame.order;
                let factor = OrderedFactor::new(&**system, order, &setup.watch, blocks);
                let indefinite = matches!(factor, Err(FactorError::NotPositiveDefinite { .. }));
                if indefinite && setup.grid.closed {
                    // A safety net: the cut's banded part (with its penalty
                    // rows) should be positive definite wherever the whole
                    // matrix is; should it not be, factor the whole formed
                    // (less accurate on long runs, but a step).
                    let mut formed =
                        NewtonMatrix::Formed(setup.hessian(point.r, point.euclidean), None, point);
                    if let Ok(factor) =
                        formed.factor_pinned(setup, damping, FactorBlocks::default())
                    {
                        return Ok(factor);
                    }
                }
                factor.map(|f| Factored::SquareRoot(Box::new(f)))
            }
        }
    }

    /// `v^T H v` (undamped) for any `v`: the formed matrix's, or the
    /// square root's from its rows ([`square_root::quadratic`]), its
    /// damping taken off; `None` for the square root of a free loop, whose
    /// rows pin a node that `H` does not.
    pub(super) fn curvature(&self, setup: &Setup<'_>, v: &[Vector3<f64>]) -> Option<f64> {
        match self {
            NewtonMatrix::Formed(hessian, ..) => Some(hessian.quadratic(v)),
            NewtonMatrix::SquareRoot(_) if setup.free_loop.is_some() => None,
            NewtonMatrix::SquareRoot(system) => {
                let mut positions = v.to_vec();
                system.frame.order.put_in_positions(&mut positions);
                Some(square_root::quadratic(&**system, &positions) - system.damping_of(v))
            }
        }
    }

    /// Refines the step `w` that `factor` (of this matrix with its
    /// damping `D`) found for `(H + D) w = -g`, by conjugate gradients
    /// preconditioned with the factor, the products from the rows
    /// ([`square_root::multiply`]), towards the solution of
    /// `(H + keep D) w = -g`: with `keep` below 1, of less damping than
    /// the factor's, the factor then only a preconditioner (a square root
    /// can fail to factor at a damping far above `H`'s least curvature:
    /// close keys' sweep of seed 39 608, case 732, `H` positive definite at
    /// 3.4e-8 of the damping metric, the factor needing 1e-6), stopping
    /// short at a direction of negative curvature. Returns
    /// `w^T H w` (undamped). A formed matrix's step is left as it
    /// is (the product would share its rounding). A free loop's rows pin a
    /// node that `H` does not: its step is refined in the loop's own
    /// coordinates, `w = y + E a` with `y` zero at the pin, where the
    /// matrix is the pinned rows' plus the rigid mode's stiffness
    /// ([`FreeLoop::add_mode_product`]).
    ///
    /// Why: the square root's factor carries the small part `S` (the
    /// curvature blocks, indefinite) through Schur complements formed
    /// against the rows' large entries (`h^-3` next to keys 1e-9 apart), so
    /// along a body's soft axis (a slender stick's spin, its curvature
    /// `thickness^2` of the rest) its solve can miss by a factor of two,
    /// while the rows' product is as accurate as the objective's own
    /// decrease (close keys' sweep case 705: the solve's own `w^T H w` was
    /// half the rows', and its steps gained a tenth of what they promised,
    /// the damping rising as they crept; close keys' sweep of seed 7 932,
    /// case 560, a free loop, whose pinned factor's steps each gained 1.4
    /// times their model, linearly, for 30 iterations).
    pub(super) fn refine(
        &self,
        setup: &Setup<'_>,
        factor: &Factored,
        keep: f64,
        g: &[Vector3<f64>],
        w: &mut [Vector3<f64>],
        memory: &mut Refinement,
    ) -> f64 {
        let system = match self {
            NewtonMatrix::Formed(hessian, ..) => return hessian.quadratic(w),
            NewtonMatrix::SquareRoot(system) => system,
        };
        let watch = &setup.watch;
        // The rows' product, of `H + keep D`, at the nodes the rows do not
        // fix.
        let cut = system.cut_rows();
        let less = 1.0 - keep;
        let rows = |x: &mut [Vector3<f64>], out: &mut Vec<Vector3<f64>>| {
            rows_product(system, cut.as_ref(), x, out);
            if less != 0.0 {
                for (k, d) in system.damping.iter().enumerate() {
                    if !system.frame.fixed[k] {
                        out[k] -= x[k] * (*d * less);
                    }
                }
            }
        };
        let Refinement {
            split_step,
            split_gradient,
            iteration,
        } = memory;
        let (quadratic, damping) = match factor {
            Factored::FreeLoop(free) => {
                // The rows pin a node that `H` does not: the iteration runs
                // in the loop's own coordinates, the mode's part of the
                // product from its stiffness ([`FreeLoop::add_mode_product`]).
                free.split_step(w, split_step);
                free.split_gradient(g, split_gradient);
                let apply = |z: &mut [Vector3<f64>], out: &mut Vec<Vector3<f64>>| {
                    rows(&mut z[..w.len()], out);
                    free.add_mode_product(z, &system.damping, less, out);
                };
                let precondition = |r: &mut [Vector3<f64>]| free.solve_split_watched(r, watch);
                let quadratic = conjugate_gradients(
                    apply,
                    precondition,
                    split_gradient,
                    split_step,
                    iteration,
                    watch,
                );
                free.joined_step(split_step, w);
                // The damping at every node, the pin's too (its mode's).
                let damping = system
                    .damping
                    .iter()
                    .zip(w.iter())
                    .map(|(d, w)| d * w.norm_squared())
                    .sum();
                (quadratic, damping)
            }
            _ => {
                let precondition = |r: &mut [Vector3<f64>]| factor.solve_watched(r, watch);
                let quadratic = conjugate_gradients(rows, precondition, g, w, iteration, watch);
                (quadratic, system.damping_of(w))
            }
        };
        quadratic - keep * damping
    }
}

/// Conjugate gradients for `A w = -g` from `w`, preconditioned by
/// `precondition` (in place), the products by `apply` (which may permute
/// its argument, putting it back); at most [`REFINEMENTS`] steps, until the
/// error in `A`'s norm estimated through the preconditioner is [`REFINED`]
/// of the step, stopping short at a direction of negative curvature or
/// when `watch` says stop. Returns `w^T A w`.
fn conjugate_gradients(
    mut apply: impl FnMut(&mut [Vector3<f64>], &mut Vec<Vector3<f64>>),
    precondition: impl Fn(&mut [Vector3<f64>]),
    g: &[Vector3<f64>],
    w: &mut [Vector3<f64>],
    memory: &mut Iteration,
    watch: &Watch<'_>,
) -> f64 {
    let Iteration {
        residual,
        preconditioned,
        direction,
        product,
    } = memory;
    let dot = |a: &[Vector3<f64>], b: &[Vector3<f64>]| -> f64 {
        a.iter().zip(b).map(|(a, b)| a.dot(b)).sum()
    };
    apply(w, product);
    residual.clear();
    residual.extend(g.iter().zip(product.iter()).map(|(g, p)| -g - p));
    // `w^T A w`, kept as `-g.w - r.w` while the residual `r` is.
    let mut quadratic = dot(w, product);
    direction.clear();
    direction.resize(w.len(), Vector3::zeros());
    let mut previous = 0.0;
    for step in 0..REFINEMENTS {
        preconditioned.clear();
        preconditioned.extend_from_slice(residual);
        precondition(preconditioned);
        // The step's error in the matrix's norm, squared, against the
        // step's own `w^T A w`, about `-g.w`.
        let error = dot(residual, preconditioned);
        let refined = error <= REFINED * REFINED * dot(g, w).abs();
        if watch.stopped().is_some() || refined || error.is_nan() {
            break;
        }
        let beta = if step == 0 { 0.0 } else { error / previous };
        for (d, z) in direction.iter_mut().zip(preconditioned.iter()) {
            *d = z + *d * beta;
        }
        previous = error;
        apply(direction, product);
        let curvature = dot(direction, product);
        if curvature.is_nan() || curvature <= 0.0 {
            break;
        }
        let alpha = error / curvature;
        for (w, d) in w.iter_mut().zip(direction.iter()) {
            *w += d * alpha;
        }
        for (r, p) in residual.iter_mut().zip(product.iter()) {
            *r -= p * alpha;
        }
        quadratic = -dot(g, w) - dot(residual, w);
    }
    quadratic
}

/// `H x` (damped as factored) from a square root's rows
/// ([`square_root::multiply`]), in node order, into `out`; `x` is put back
/// in node order.
fn rows_product(
    system: &RotationSystem<'_>,
    cut: Option<&CutRows>,
    x: &mut [Vector3<f64>],
    out: &mut Vec<Vector3<f64>>,
) {
    let order = system.frame.order;
    order.put_in_positions(x);
    square_root::multiply(system, cut, x, out);
    order.put_in_nodes(x);
    order.put_in_nodes(out);
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::motion::Problem;
    use crate::motion::linalg::LoopBlocks;
    use crate::motion::linalg::systems::FlatSystem;
    use crate::motion::setup::tests::perturbed;
    use crate::motion::testing::{
        SAMPLE_ENERGIES, Stream, random_problem, with_keys_between_nodes, with_twists,
    };

    #[test]
    fn square_root_newton_system_is_the_formed_hessian() {
        let energies = SAMPLE_ENERGIES;
        // (Seeds 15 to 18 and 27 to 30 with twists at the interpolated keys
        // (with E3: prescribed states, their springs and pinned nodes), 19
        // to 22 and 31, 32 with approximated keys between nodes; 23 to 32
        // with E3's four-node rows, whose cut has two wrapping rows.)
        for (seed, closed, energy) in [
            (11, false, 0),
            (12, true, 0),
            (13, false, 2),
            (14, true, 2),
            (15, false, 0),
            (16, true, 0),
            (17, false, 2),
            (18, true, 2),
            (19, false, 0),
            (20, true, 0),
            (21, false, 2),
            (22, true, 2),
            (23, false, 3),
            (24, true, 3),
            (25, false, 4),
            (26, true, 4),
            (27, false, 3),
            (28, true, 3),
            (29, false, 4),
            (30, true, 4),
            (31, false, 4),
            (32, true, 3),
        ] {
            let mut problem = random_problem(seed, closed, energies[energy]);
            if [14, 18, 26, 30].contains(&seed) {
                // Cut the loop at an inner key: key 0 is approximated.
                problem.keys[0].weight = Some(2.0);
                problem.keys[1].weight = None;
            }
            if (15..19).contains(&seed) || (27..31).contains(&seed) {
                problem = with_twists(problem, seed);
            }
            if (19..23).contains(&seed) || seed >= 31 {
                problem = with_keys_between_nodes(problem, seed);
            }
            let setup = Setup::new(&problem);
            let mut rng = Stream(seed + 100);
            let r = setup.matrices(&perturbed(&setup, &mut rng));
            let (euclidean, g) = setup.gradient(&r);
            let point = Point {
                r: &r,
                euclidean: &euclidean,
            };
            let mut formed = NewtonMatrix::Formed(setup.hessian(&r, &euclidean), None, point);
            let order = Order::new(&setup.grid, &setup.fixed).expect("an interpolated key");
            let mut root = NewtonMatrix::square_root(&setup, order, &r, &euclidean);
            let NewtonMatrix::SquareRoot(system) = &root else {
                unreachable!()
            };
            for _ in 0..3 {
                let w: Vec<Vector3<f64>> = setup
                    .fixed
                    .iter()
                    .map(|&f| if f { Vector3::zeros() } else { rng.vector(1.0) })
                    .collect();
                let a = formed.curvature(&setup, &w).expect("formed");
                let b = square_root::quadratic(&**system, &order.gather(&w));
                assert!((a - b).abs() < 1e-10 * a.abs(), "seed {seed}: {a} vs {b}");
                // The rows' product against the formed matrix's.
                let NewtonMatrix::Formed(hessian, ..) = &formed else {
                    unreachable!()
                };
                let mut product = Vec::new();
                let mut x = w.clone();
                rows_product(system, system.cut_rows().as_ref(), &mut x, &mut product);
                assert_eq!(x, w);
                let expected = hessian.mul(&w);
                let scale = expected.iter().map(|v| v.amax()).fold(0.0, f64::max);
                for (a, b) in expected.iter().zip(&product) {
                    assert!((a - b).amax() < 1e-10 * scale, "seed {seed}: {a} vs {b}");
                }
            }
            // Damped enough to be positive definite at this perturbed point.
            // (Positive definite for any multiple >= 1 of the metric.)
            let damping = setup.damping_metric(&r, &euclidean);
            let solve = |m: &mut NewtonMatrix<'_>| {
                let mut w: Vec<Vector3<f64>> = g.iter().map(|g| -g).collect();
                m.factor(&setup, &damping, Default::default())
                    .unwrap()
                    .solve_watched(&mut w, &Default::default());
                w
            };
            let (a, b) = (solve(&mut formed), solve(&mut root));
            let scale = a.iter().map(|v| v.amax()).fold(0.0, f64::max);
            for (a, b) in a.iter().zip(&b) {
                assert!((a - b).amax() < 1e-9 * scale, "seed {seed}: {a} vs {b}");
            }
            let (qa, qb) = (
                formed.curvature(&setup, &a).expect("formed"),
                root.curvature(&setup, &b).expect("open or cut"),
            );
            assert!(
                (qa - qb).abs() < 1e-9 * qa.abs(),
                "seed {seed}: {qa} vs {qb}"
            );
            // Refined with a factor of another damping (1.1 times the metric,
            // so only a preconditioner): the conjugate gradients still find
            // the step of the matrix's own damping, and its model.
            let factor = {
                let other: Vec<f64> = damping.iter().map(|d| 1.1 * d).collect();
                root.factor(&setup, &other, Default::default()).unwrap()
            };
            if let NewtonMatrix::SquareRoot(system) = &mut root {
                system.damping.clone_from(&damping);
            }
            // (Errors in the damped matrix's norm, from the rows.)
            let damped_norm = |root: &NewtonMatrix<'_>, v: &[Vector3<f64>]| {
                let NewtonMatrix::SquareRoot(system) = root else {
                    unreachable!()
                };
                square_root::quadratic(&**system, &order.gather(v))
            };
            let error = |c: &[Vector3<f64>]| -> Vec<Vector3<f64>> {
                a.iter().zip(c).map(|(a, c)| a - c).collect()
            };
            let size = damped_norm(&root, &a);
            // With the matrix's damping itself kept, and towards less
            // damping than the matrix's own (1.25 times, 0.8 of it kept):
            // the same step and model.
            for (multiple, keep) in [(1.0, 1.0), (1.25, 0.8)] {
                let mut c: Vec<Vector3<f64>> = g.iter().map(|g| -g).collect();
                factor.solve_watched(&mut c, &Default::default());
                let missed = damped_norm(&root, &error(&c));
                assert!(
                    missed > 100.0 * REFINED * REFINED * size,
                    "seed {seed}: {missed:e}"
                );
                if let NewtonMatrix::SquareRoot(system) = &mut root {
                    system.damping = damping.iter().map(|d| multiple * d).collect();
                }
                let qc = root.refine(
                    &setup,
                    &factor,
                    keep,
                    &g,
                    &mut c,
                    &mut Refinement::default(),
                );
                if let NewtonMatrix::SquareRoot(system) = &mut root {
                    system.damping.clone_from(&damping);
                }
                let missed = damped_norm(&root, &error(&c));
                assert!(
                    missed < 4.0 * REFINED * REFINED * size,
                    "seed {seed}, {keep} kept: {missed:e}"
                );
                assert!(
                    (qa - qc).abs() < 4.0 * REFINED * qa.abs(),
                    "seed {seed}, {keep} kept: {qa} vs {qc}"
                );
            }
            // The barycenter's flat system: its rows against the formed matrix.
            let flat = setup.flat_matrix();
            let system = FlatSystem {
                frame: setup.frame(order, &setup.fixed),
            };
            let w: Vec<Vector3<f64>> = (0..r.len()).map(|_| rng.vector(1.0)).collect();
            let aw = flat.mul(&w);
            let a: f64 = w.iter().zip(&aw).map(|(w, a)| w.dot(a)).sum();
            let b = square_root::quadratic(&system, &order.gather(&w));
            assert!((a - b).abs() < 1e-10 * a.abs(), "seed {seed}: {a} vs {b}");
            let mut x = w.clone();
            flat.factor().unwrap().solve_in_place(&mut x);
            let mut y = w.clone();
            OrderedFactor::new(&system, order, &Default::default(), Default::default())
                .unwrap()
                .solve_watched(&mut y, &Default::default());
            let scale = x.iter().map(|v| v.amax()).fold(0.0, f64::max);
            for (x, y) in x.iter().zip(&y) {
                assert!((x - y).amax() < 1e-9 * scale, "seed {seed}: {x} vs {y}");
            }
        }
    }

    /// A closed random problem whose keys are all approximated, by
    /// `weight`, with energy `SAMPLE_ENERGIES[energy]`.
    fn free_loop(seed: u64, weight: f64, energy: usize) -> Problem {
        let mut problem = random_problem(seed, true, SAMPLE_ENERGIES[energy]);
        for key in &mut problem.keys {
            key.weight = Some(weight);
        }
        problem
    }

    #[test]
    fn a_free_loop_is_solved_through_its_pin_and_rigid_mode() {
        // Closed loops of approximated keys (weights 1e-4 to 10, E2 with
        // and without E1, formed): the pinned solve with its rigid mode
        // taken out solves the whole damped and undamped matrix, where that
        // matrix is well conditioned enough to check against (few nodes).
        for (seed, weight, energy) in [(41, 1e-4, 0), (42, 1.0, 0), (43, 10.0, 2), (44, 1e-2, 2)] {
            let problem = free_loop(seed, weight, energy);
            let setup = Setup::new(&problem);
            assert!(setup.free_loop.is_some());
            let mut rng = Stream(seed + 100);
            let r = setup.matrices(&perturbed(&setup, &mut rng));
            let (euclidean, _) = setup.gradient(&r);
            let hessian = setup.hessian(&r, &euclidean);
            let metric = setup.damping_metric(&r, &euclidean);
            for multiple in [0.0, 1.0] {
                let damping: Vec<f64> = metric.iter().map(|d| d * multiple).collect();
                let mut matrix = NewtonMatrix::new(&setup, &r, &euclidean, &mut Spare::default());
                let Ok(factor) = matrix.factor(&setup, &damping, FactorBlocks::default()) else {
                    // Undamped, away from the optimum, it may be indefinite.
                    assert_eq!(multiple, 0.0, "seed {seed}: damped enough to factor");
                    continue;
                };
                let mut damped = hessian.clone();
                for (k, d) in damping.iter().enumerate() {
                    *damped.diag_mut(k) += Matrix3::identity() * *d;
                }
                let rhs: Vec<Vector3<f64>> = (0..r.len()).map(|_| rng.vector(1.0)).collect();
                let mut x = rhs.clone();
                factor.solve_watched(&mut x, &Default::default());
                let back = damped.mul(&x);
                let size = rhs.iter().map(|v| v.amax()).fold(0.0, f64::max);
                for (a, b) in back.iter().zip(&rhs) {
                    assert!(
                        (a - b).amax() < 1e-8 * size,
                        "seed {seed} x{multiple}: {a} vs {b}"
                    );
                }
            }
        }
    }

    /// A free loop's square-root step is refined too, in the loop's own
    /// coordinates (its rows pin a node that `H` does not): from a solve
    /// whose pinned factor has another damping (1.1 times the metric), the
    /// conjugate gradients find the formed matrix's step and its model.
    /// (Sweep case 560 of close keys, seed 7 932: a thin plate's loop of
    /// approximated keys 2e-9 apart, whose pinned factor missed the step
    /// so that each gained 1.4 times its model, linearly, for 30
    /// iterations.)
    #[test]
    fn a_free_loops_square_root_step_is_refined() {
        for (seed, weight, energy) in [(45, 1e-3, 0), (46, 1.0, 0), (47, 3.0, 2), (48, 1e-2, 2)] {
            let problem = free_loop(seed, weight, energy);
            let setup = Setup::new(&problem);
            let pin = setup.free_loop.as_ref().expect("a free loop");
            let mut rng = Stream(seed + 200);
            let r = setup.matrices(&perturbed(&setup, &mut rng));
            let (euclidean, g) = setup.gradient(&r);
            let damping = setup.damping_metric(&r, &euclidean);
            // The formed loop's step (checked against the whole matrix by
            // the test above) and the errors in its damped matrix's norm.
            let mut formed = NewtonMatrix::new(&setup, &r, &euclidean, &mut Spare::default());
            assert!(matches!(formed, NewtonMatrix::Formed(..)));
            let mut a: Vec<Vector3<f64>> = g.iter().map(|g| -g).collect();
            formed
                .factor(&setup, &damping, FactorBlocks::default())
                .unwrap()
                .solve_watched(&mut a, &Default::default());
            let mut damped = setup.hessian(&r, &euclidean);
            for (k, d) in damping.iter().enumerate() {
                *damped.diag_mut(k) += Matrix3::identity() * *d;
            }
            let norm = |v: &[Vector3<f64>]| damped.quadratic(v);
            let error = |c: &[Vector3<f64>]| -> Vec<Vector3<f64>> {
                a.iter().zip(c).map(|(a, c)| a - c).collect()
            };
            let qa = formed.curvature(&setup, &a).expect("formed");
            // The square root's solve: its pinned factor at 1.1 times the
            // damping, its mode's stiffness at the damping itself.
            let order = Order::new(&setup.grid, &pin.fixed).expect("the pin");
            let mut root = NewtonMatrix::square_root(&setup, order, &r, &euclidean);
            let other: Vec<f64> = damping.iter().map(|d| 1.1 * d).collect();
            let pinned = root
                .factor_pinned(&setup, &other, FactorBlocks::default())
                .unwrap();
            let mut blocks = LoopBlocks::default();
            setup.loop_rotation_mode_into(pin, &r, &euclidean, &damping, &mut blocks);
            let factor = Factored::FreeLoop(Box::new(
                FreeLoop::new(pin.node, pinned, blocks, &Default::default()).unwrap(),
            ));
            if let NewtonMatrix::SquareRoot(system) = &mut root {
                system.damping.clone_from(&damping);
            }
            let size = norm(&a);
            let mut c: Vec<Vector3<f64>> = g.iter().map(|g| -g).collect();
            factor.solve_watched(&mut c, &Default::default());
            let missed = norm(&error(&c));
            assert!(
                missed > 100.0 * REFINED * REFINED * size,
                "seed {seed}: {missed:e}"
            );
            let qc = root.refine(&setup, &factor, 1.0, &g, &mut c, &mut Refinement::default());
            let missed = norm(&error(&c));
            assert!(
                missed < 4.0 * REFINED * REFINED * size,
                "seed {seed}: {missed:e} of {size:e}"
            );
            assert!(
                (qa - qc).abs() < 4.0 * REFINED * qa.abs(),
                "seed {seed}: {qa} vs {qc}"
            );
        }
    }
}
