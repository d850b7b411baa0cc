//! Grid sequencing: a grid with many steps per key interval starts from the
//! motion solved on a grid ten times coarser, sampled at its nodes (by the
//! C2 interpolant of [`Solution::sample`]: a piecewise geodesic would not
//! do, its kinks cost E2 of order one on the fine grid), so that it needs
//! only the last, quadratically convergent Newton steps; the coarsest grid
//! starts from an initial guess ([`super::guess`]). Every grid of the
//! sequence is a whole solution, so a stop on one answers the one before.

use std::time::Instant;

use super::linalg;
use super::newton::{Control, Phase};
use super::problem::{Discretization, Problem};
use super::sample::Solution;
use super::watch::Watch;
use super::{Failure, solve_grid};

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
        // The accuracy mode solves grids of given steps (refinement.rs).
        Discretization::Accuracy(_) => return None,
    };
    Some(Problem {
        discretization,
        ..problem.clone()
    })
}

/// The problem solved on its grid, starting from the solution on a grid
/// [`COARSENING`] times coarser (itself solved the same way) where
/// [`coarser`] gives one, else from the initial guess. A stop on this grid
/// answers the coarser grid's solution.
pub(super) fn solve(
    problem: &Problem,
    control: &mut Control<'_>,
    watch: &Watch<'_>,
    start: Instant,
    phase: Phase,
) -> Result<Solution, Failure> {
    let Some(coarse_problem) = coarser(problem) else {
        return solve_grid(problem, control, watch, start, phase, None);
    };
    // The caller hears the coarse iterations too: a large job is seen to be
    // alive from its first second.
    let mut coarse_control = Control {
        tolerance: control.tolerance.max(COARSE_TOLERANCE),
        max_iterations: control.max_iterations,
        time_limit: None,
        cancel: None,
        progress: match control.progress.as_mut() {
            Some(progress) => Some(&mut **progress),
            None => None,
        },
    };
    match solve(
        &coarse_problem,
        &mut coarse_control,
        watch,
        start,
        Phase::Coarse,
    ) {
        Ok(coarse) => solve_grid(problem, control, watch, start, phase, Some(&coarse))
            .map_err(|failure| failure.or_best(coarse)),
        // A coarse grid out of range: the fine grid's own start decides.
        Err(Failure::Refused(_)) => solve_grid(problem, control, watch, start, phase, None),
        Err(stopped) => Err(stopped),
    }
}

#[cfg(test)]
mod tests {
    use crate::motion::testing::random_problem;
    use crate::motion::{Control, Discretization, EnergyWeights, Reason};
    #[test]
    fn fine_grids_start_from_the_coarse_solution() {
        for closed in [false, true] {
            let mut problem = random_problem(
                31,
                closed,
                EnergyWeights {
                    e3: 0.0,
                    e2: 1.0,
                    e1: 0.1,
                },
            );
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
            // (The fine grid starts from the grid of half its steps, the
            // error estimate's, so its first step is already small: the
            // second is at the rounding floor of a 5000-step interval,
            // about 3e-12 rad, and not a sign of slow convergence.)
            let steps: Vec<f64> = c.history[1..].iter().map(|h| h.step).collect();
            for pair in steps.windows(2) {
                if pair[1] > 1e-11 {
                    assert!(
                        pair[1] < 50.0 * pair[0] * pair[0],
                        "closed {closed}: {steps:?}"
                    );
                }
            }
        }
    }
}
