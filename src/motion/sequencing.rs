//! Grid sequencing: a grid with many steps per key interval starts from the
//! motion solved on a grid ten times coarser, interpolated, so that it needs
//! only the last, quadratically convergent Newton steps; the coarsest grid
//! starts from an initial guess ([`super::guess`]).

use std::time::Instant;

use nalgebra::{UnitQuaternion, Vector3};

use super::guess;
use super::linalg;
use super::newton::{Control, Iterate, newton};
use super::problem::{Discretization, Problem};
use super::setup::Setup;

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

/// The initial iterate and the Newton iterations spent on coarser grids:
/// the interpolated coarse solution on a fine grid, else the better of the
/// slerp and projected-spline guesses.
pub(super) fn initial_iterate(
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
    guess::best(setup).map(|x| (x, 0))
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

#[cfg(test)]
mod tests {
    use crate::motion::testing::random_problem;
    use crate::motion::{Control, Discretization, EnergyWeights, Reason};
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
