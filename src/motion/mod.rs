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

mod body;
mod energy;
mod grid;
mod linalg;
mod newton;
mod pose;
mod problem;
mod report;
mod sample;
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

/// Solves a motion-design problem.
///
/// Returns an error only for a problem that fails [`Problem::check`]; a run
/// that stops early (iteration cap, time limit, cancellation) still returns
/// its best motion, with the reason in [`Solution::convergence`].
pub fn solve(problem: &Problem, control: &mut Control<'_>) -> Result<Solution, Vec<ProblemError>> {
    newton::solve(problem, control)
}

/// Initial guesses, exposed so that tests can compare the optimum with them.
pub mod guess {
    pub use super::newton::{projected_spline_rotations, slerp_rotations};
}
