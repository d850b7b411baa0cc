//! The mathematics: energy-minimizing rigid-body motions (the seed,
//! "Variational motion design").
//!
//! A pose `X = (R, p)` maps a body point `x0` to `R x0 + p`. With the body's
//! feature points (weights `w_j`), total mass `m`, barycenter `s` and second
//! moment `J = sum w_j (x_j - s)(x_j - s)^T`, the squared distance of two poses
//! (seed, eqs. 2-4) splits exactly into a barycentric and a rotational part:
//!
//! `d^2(A, B) = m |q_A - q_B|^2 + tr((R_A - R_B) J (R_A - R_B)^T)`, `q = R s + p`.
//!
//! The discrete energies E1, E2 are quadratic forms in the node poses with one
//! scalar banded matrix, so the barycenter path is a linear problem (solved
//! exactly) and only the node rotations need the Riemannian Newton method.
//!
//! Everything here is synchronous and deterministic; the caller observes and
//! steers a run through [`Control`].

use std::time::Instant;

use nalgebra::UnitQuaternion;

mod body;
mod energy;
mod grid;
pub mod guess;
mod linalg;
mod newton;
mod newton_system;
mod pose;
mod problem;
mod refinement;
mod report;
mod sample;
mod sequencing;
mod setup;
mod spline;
mod terms;
#[cfg(test)]
mod testing;
mod units;

pub use body::{Body, BodyError};
pub use energy::Energies;
pub use grid::Grid;
pub use linalg::banded::{BlockBanded, Factor, FactorError};
pub use newton::{Control, Progress};
pub use pose::{Pose, hat, so3_exp, so3_log, vee};
pub use problem::{
    ACCURACY_FIRST_STEPS, Closure, DEFAULT_MAX_NODES, Discretization, EnergyWeights, Key, Problem,
    ProblemError,
};
pub use refinement::EstimatedError;
pub use report::{Convergence, HistoryEntry, Reason};
pub use sample::{Sample, Solution};
pub use spline::{CubicSpline, SplineError};

use setup::Setup;
use units::Units;

/// Solves a motion-design problem.
///
/// Returns an error only for a problem that fails [`Problem::check`] (or
/// whose numbers leave double precision on the way); a run that stops early
/// (iteration cap, time limit, cancellation) still returns its best motion,
/// with the reason in [`Solution::convergence`].
///
/// Every answer carries the estimate of its discretization error from the
/// grid of half the steps, and [`Discretization::Accuracy`] picks the grids
/// itself ([`refinement`]).
pub fn solve(problem: &Problem, control: &mut Control<'_>) -> Result<Solution, Vec<ProblemError>> {
    let errors = problem.check();
    if !errors.is_empty() {
        return Err(errors);
    }
    refinement::solve(problem, control, Instant::now())
}

/// The motion on one grid: solved in internal units ([`units`]), answered
/// in the job's. `initial`, a solution on a coarser grid, gives the first
/// iterate; without it the grid finds its own ([`sequencing`]).
fn solve_grid(
    problem: &Problem,
    control: &mut Control<'_>,
    start: Instant,
    initial: Option<&Solution>,
) -> Result<Solution, Vec<ProblemError>> {
    let units = Units::of(problem);
    let internal = units
        .internal(problem)
        .ok_or_else(|| vec![ProblemError::OutOfRange])?;
    let grid = Grid::new(problem);
    let initial = initial.map(|coarse| {
        let mut rotations: Vec<UnitQuaternion<f64>> = grid
            .times
            .iter()
            .map(|&t| coarse.sample(t).pose.rotation)
            .collect();
        // Interpolated keys exactly, as the iteration keeps them.
        for (key, &node) in problem.keys.iter().zip(&grid.key_nodes) {
            if key.weight.is_none() {
                rotations[node] = key.pose.rotation;
            }
        }
        rotations
    });
    let (tolerance, max_iterations, time_limit, cancel) = (
        control.tolerance,
        control.max_iterations,
        control.time_limit,
        control.cancel,
    );
    // The caller hears progress in its own units.
    let mut report = |p: &Progress| {
        if let Some(progress) = control.progress.as_mut() {
            progress(&units.progress(p));
        }
    };
    let mut inner = Control {
        tolerance,
        max_iterations,
        time_limit,
        cancel,
        progress: Some(&mut report),
    };
    let raw = solve_internal(&internal, &mut inner, start, initial)?;
    let nodes = raw.nodes.iter().map(|p| units.pose(p)).collect();
    Ok(Solution::new(
        problem,
        grid,
        nodes,
        units.energies(&raw.energies),
        raw.key_deviations
            .iter()
            .map(|d| units.length(*d))
            .collect(),
        units.convergence(raw.convergence),
    ))
}

/// What the solver finds, in the units of the problem it was given.
struct Raw {
    nodes: Vec<Pose>,
    energies: Energies,
    key_deviations: Vec<f64>,
    convergence: Convergence,
}

fn solve_internal(
    problem: &Problem,
    control: &mut Control<'_>,
    start: Instant,
    initial: Option<Vec<UnitQuaternion<f64>>>,
) -> Result<Raw, Vec<ProblemError>> {
    let setup = Setup::new(problem);
    // One job is one thread (the service runs jobs side by side): the
    // barycenter path first, then the rotations.
    let Some(barycenters) = setup.barycenters() else {
        return Err(vec![ProblemError::OutOfRange]);
    };
    let given = initial
        .map(|rotations| newton::Iterate::new(&setup, rotations))
        .filter(|x| x.objective.is_finite())
        .map(|x| (x, 0));
    let Some((mut x, coarse_iterations)) =
        given.or_else(|| sequencing::initial_iterate(&setup, control, start))
    else {
        return Err(vec![ProblemError::OutOfRange]);
    };
    let run = newton::newton(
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
    let energies = report::energies(&setup, &barycenters, &x.matrices, &nodes);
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
        relative_imbalance: report::relative_imbalance(&setup, &x.matrices, &g),
        constraint_violation: report::constraint_violation(&x.matrices),
        solve_time: start.elapsed(),
        history: run.history,
    };
    Ok(Raw {
        nodes,
        energies,
        key_deviations,
        convergence,
    })
}
