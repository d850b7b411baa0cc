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

mod body;
mod energy;
mod grid;
pub mod guess;
mod linalg;
mod newton;
mod newton_system;
mod pose;
mod problem;
mod report;
mod sample;
mod sequencing;
mod setup;
mod spline;
mod terms;
#[cfg(test)]
mod testing;

pub use body::{Body, BodyError};
pub use energy::Energies;
pub use grid::Grid;
pub use linalg::banded::{BlockBanded, Factor, FactorError};
pub use newton::{Control, Progress};
pub use pose::{Pose, hat, so3_exp, so3_log, vee};
pub use problem::{
    Closure, DEFAULT_MAX_NODES, Discretization, EnergyWeights, Key, Problem, ProblemError,
};
pub use report::{Convergence, HistoryEntry, Reason};
pub use sample::{Sample, Solution};
pub use spline::{CubicSpline, SplineError};

use setup::Setup;

/// Solves a motion-design problem.
///
/// Returns an error only for a problem that fails [`Problem::check`]; a run
/// that stops early (iteration cap, time limit, cancellation) still returns
/// its best motion, with the reason in [`Solution::convergence`].
pub fn solve(problem: &Problem, control: &mut Control<'_>) -> Result<Solution, Vec<ProblemError>> {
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
    let Some((mut x, coarse_iterations)) = sequencing::initial_iterate(&setup, control, start)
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
