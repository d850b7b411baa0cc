//! How far the answer is from the continuous minimizer, and an answer as
//! close as asked.
//!
//! The discrete motion converges to the continuous one at second order in
//! the step, its energies and its rotations alike (for open E2 motions
//! thanks to the end half-cells, `energy.rs`). So the solution on the grid of
//! half the steps estimates the error of every answer by Richardson: with
//! step ratio `r`, the fine grid's error is about `(x_h - x_H) / (r^2 - 1)`.
//! The half grid also gives the fine grid its first iterate, so the estimate
//! costs about half a solve.
//!
//! [`Discretization::Accuracy`] halves the steps from
//! [`ACCURACY_FIRST_STEPS`] per key interval, each grid starting from the
//! one before, until the estimate of the extrapolated objective
//! `E* = E_h + (E_h - E_2h) / 3` meets the target. Extrapolated twice over
//! three grids, the objective's error falls like `h^4`, so six digits take
//! a few thousand nodes where the second-order grids alone need ten times
//! more. It answers with the extrapolated energies and the finest grid's
//! motion.

use std::time::Instant;

use super::energy::Energies;
use super::newton::{Control, Phase};
use super::problem::{ACCURACY_FIRST_STEPS, Discretization, Problem};
use super::sample::Solution;
use super::sequencing;
use super::watch::Watch;
use super::{Failure, solve_grid};

/// The estimated distance of an answer from the continuous minimizer.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct EstimatedError {
    /// Of the reported objective, relative.
    pub objective: f64,
    /// The largest angle (radians) between the motion and the continuous one,
    /// over the nodes of the coarser grid.
    pub rotation: f64,
    /// The largest distance of the body frame's origin from the continuous
    /// motion's, in the job's length unit.
    pub translation: f64,
}

/// Richardson's estimate is asymptotically exact; before the asymptotic
/// regime successive differences shrink by less than `r^2`, and the factor
/// keeps the estimate from being overconfident there (it covers ratios of
/// successive differences down to 2.5 at `r = 2`).
const SAFETY: f64 = 2.0;

/// The same factor for the extrapolated objective, whose error falls like
/// `h^4` (`15 = 2^4 - 1`) or, where the grid's steps jump at keys, nearer
/// `h^3` (`7`): so its estimate is the successive difference over 4.
const EXTRAPOLATED_DIVISOR: f64 = 4.0;

/// The answer with its estimated error; a stop fails with the finest grid
/// solved before it as the best motion.
pub(super) fn solve(
    problem: &Problem,
    control: &mut Control<'_>,
    watch: &Watch<'_>,
    start: Instant,
) -> Result<Solution, Failure> {
    match problem.discretization {
        Discretization::Accuracy(target) => to_accuracy(problem, target, control, watch, start),
        _ => with_estimate(problem, control, watch, start),
    }
}

/// The problem on the grid of `factor` times the steps (1/2: half the
/// steps, 2: twice), and the smallest ratio of the finer grid's steps to the
/// coarser's over the key intervals whose steps differ; `None` where that
/// ratio is below 1.5 (intervals of one step either way) or the grid is not
/// a valid problem. (An interval held at the shortest step,
/// [`Discretization::steps_in`], keeps its steps
/// on both grids: its discretization error, about `(h / T)^2`, is below
/// 1e-13 of the objective there, under any estimate's.)
fn regridded(problem: &Problem, factor: f64) -> Option<(Problem, f64)> {
    let discretization = match problem.discretization {
        Discretization::StepsPerInterval(s) if factor < 1.0 => {
            Discretization::StepsPerInterval(s.div_ceil(2))
        }
        Discretization::StepsPerInterval(s) => Discretization::StepsPerInterval(2 * s),
        Discretization::MaxStep(h) => Discretization::MaxStep(h / factor),
        Discretization::Accuracy(_) => return None,
    };
    let other = Problem {
        discretization,
        ..problem.clone()
    };
    let (fine, coarse) = if factor < 1.0 {
        (problem, &other)
    } else {
        (&other, problem)
    };
    let ratio = fine
        .interval_steps()
        .iter()
        .zip(coarse.interval_steps())
        .filter(|&(&f, c)| f != c)
        .map(|(&f, c)| f as f64 / c as f64)
        .fold(f64::INFINITY, f64::min);
    (ratio.is_finite() && ratio >= 1.5 && other.check().is_empty()).then_some((other, ratio))
}

/// `|a - b|` relative to the larger (0 when both vanish).
fn relative(a: f64, b: f64) -> f64 {
    let size = a.abs().max(b.abs());
    if size == 0.0 {
        0.0
    } else {
        (a - b).abs() / size
    }
}

/// Richardson's estimate of the fine solution's error from the coarse one;
/// `None` when the watch says stop first (the answer is complete without it),
/// and when either run ended short of its tolerance: the difference of two
/// unconverged motions measures where their iterations stopped, not the
/// discretization (two runs crawling side by side far from the optimum
/// differ little: sweep case 79 of `tests/motion_robust.rs`, capped at 30
/// iterations, estimated 0.87 rad where its answer lies 2.8 rad from the
/// converged one).
fn estimate(
    fine: &Solution,
    coarse: &Solution,
    ratio: f64,
    watch: &Watch<'_>,
) -> Option<EstimatedError> {
    if !(fine.convergence.converged && coarse.convergence.converged) {
        return None;
    }
    let factor = SAFETY / (ratio * ratio - 1.0);
    fine.interpolate(watch).ok()?;
    let (mut rotation, mut translation) = (0.0f64, 0.0f64);
    for (k, (&t, pose)) in coarse.grid.times.iter().zip(&coarse.nodes).enumerate() {
        if watch.stopped_at(k).is_some() {
            return None;
        }
        let at = fine.sample(t).pose;
        rotation = rotation.max(at.rotation.angle_to(&pose.rotation));
        translation = translation.max((at.translation - pose.translation).norm());
    }
    Some(EstimatedError {
        objective: factor * relative(fine.energies.objective, coarse.energies.objective),
        rotation: factor * rotation,
        translation: factor * translation,
    })
}

/// A fixed grid, with its error estimated from the grid of half the steps
/// (or, where the steps cannot be halved, from the grid of twice the steps:
/// then the answer is the coarse one, whose error is `r^2` times the fine
/// one's).
fn with_estimate(
    problem: &Problem,
    control: &mut Control<'_>,
    watch: &Watch<'_>,
    start: Instant,
) -> Result<Solution, Failure> {
    if let Some((coarse_problem, ratio)) = regridded(problem, 0.5) {
        let coarse = match sequencing::solve(&coarse_problem, control, watch, start, Phase::Coarse)
        {
            Ok(coarse) => coarse,
            Err(Failure::Refused(_)) => {
                return sequencing::solve(problem, control, watch, start, Phase::Newton);
            }
            Err(stopped) => return Err(stopped),
        };
        let mut fine =
            match solve_grid(problem, control, watch, start, Phase::Newton, Some(&coarse)) {
                Ok(fine) => fine,
                Err(failure) => return Err(failure.or_best(coarse)),
            };
        fine.estimated_error = if coarse.convergence.converged {
            estimate(&fine, &coarse, ratio, watch)
        } else {
            // The half grid stopped short of its optimum: where the answer
            // reached its own, the half grid again, started from the answer
            // (near its optimum, as the answer is near the half grid's).
            estimate_around(problem, &fine, control, watch, start)
        };
        return Ok(fine);
    }
    let mut answer = sequencing::solve(problem, control, watch, start, Phase::Newton)?;
    // The steps cannot be halved: the estimate from twice the steps.
    answer.estimated_error = estimate_around(problem, &answer, control, watch, start);
    Ok(answer)
}

/// The estimated error of `answer`, a solution of `problem` on its own
/// grid, from the grid of half the steps started from it (or, where the
/// steps cannot be halved, of twice the steps, as [`with_estimate`] does);
/// `None` when that grid is not solved (refused, or the watch stops first),
/// and, without solving it, when `answer` did not converge ([`estimate`]).
/// The robust loss's later rounds (`robust.rs`) are solved on a fixed grid
/// and estimated this way.
pub(super) fn estimate_around(
    problem: &Problem,
    answer: &Solution,
    control: &mut Control<'_>,
    watch: &Watch<'_>,
    start: Instant,
) -> Option<EstimatedError> {
    if !answer.convergence.converged {
        return None;
    }
    if let Some((coarse_problem, ratio)) = regridded(problem, 0.5) {
        let coarse = solve_grid(
            &coarse_problem,
            control,
            watch,
            start,
            Phase::Coarse,
            Some(answer),
        )
        .ok()?;
        return estimate(answer, &coarse, ratio, watch);
    }
    let (fine_problem, ratio) = regridded(problem, 2.0)?;
    let fine = solve_grid(
        &fine_problem,
        control,
        watch,
        start,
        Phase::Coarse,
        Some(answer),
    )
    .ok()?;
    let error = estimate(&fine, answer, ratio, watch)?;
    let coarse = ratio * ratio;
    Some(EstimatedError {
        objective: error.objective * coarse,
        rotation: error.rotation * coarse,
        translation: error.translation * coarse,
    })
}

/// Richardson's extrapolation of the energies from grids `h` and `2h`.
fn extrapolated(fine: &Energies, coarse: &Energies) -> Energies {
    let e = |f: f64, c: f64| f + (f - c) / 3.0;
    Energies {
        objective: e(fine.objective, coarse.objective),
        e1: e(fine.e1, coarse.e1),
        e2: e(fine.e2, coarse.e2),
        e2_barycentric: e(fine.e2_barycentric, coarse.e2_barycentric),
        e2_rotational: e(fine.e2_rotational, coarse.e2_rotational),
        e3: e(fine.e3, coarse.e3),
        e3_barycentric: e(fine.e3_barycentric, coarse.e3_barycentric),
        e3_rotational: e(fine.e3_rotational, coarse.e3_rotational),
        fit: e(fine.fit, coarse.fit),
    }
}

/// The grids halved until the extrapolated objective meets `target`. A stop
/// answers the finest grid solved before it, and a grid whose run reaches
/// the iteration cap answers itself, each with its own energies and no
/// estimate.
fn to_accuracy(
    problem: &Problem,
    target: f64,
    control: &mut Control<'_>,
    watch: &Watch<'_>,
    start: Instant,
) -> Result<Solution, Failure> {
    // The last three grids' solutions, coarsest first.
    let mut grids: Vec<Solution> = Vec::with_capacity(3);
    let mut steps = ACCURACY_FIRST_STEPS;
    let mut objective_error = f64::INFINITY;
    loop {
        let grid = Problem {
            discretization: Discretization::StepsPerInterval(steps),
            ..problem.clone()
        };
        // The node cap (or the finest grid the solver is verified for)
        // stops the halving: the finest grid allowed is the answer.
        if !grid.check().is_empty() && !grids.is_empty() {
            break;
        }
        let solved = match grids.last() {
            None => sequencing::solve(&grid, control, watch, start, Phase::Newton),
            Some(last) => solve_grid(&grid, control, watch, start, Phase::Newton, Some(last)),
        };
        let solution = match solved {
            Ok(solution) => solution,
            Err(failure) => {
                return Err(match grids.pop() {
                    Some(last) => failure.or_best(last),
                    None => failure,
                });
            }
        };
        if !solution.convergence.converged {
            // Richardson's extrapolation is of optimal motions: a grid whose
            // run stopped short (the iteration cap) is answered as it
            // stands, with its own energies and no estimate.
            return Ok(solution);
        }
        if grids.len() == 3 {
            grids.remove(0);
        }
        grids.push(solution);
        objective_error = match grids.as_slice() {
            [.., c, m, f] => {
                let fine = extrapolated(&f.energies, &m.energies).objective;
                let middle = extrapolated(&m.energies, &c.energies).objective;
                relative(fine, middle) / EXTRAPOLATED_DIVISOR
            }
            [m, f] => SAFETY / 3.0 * relative(f.energies.objective, m.energies.objective),
            _ => f64::INFINITY,
        };
        if objective_error <= target {
            break;
        }
        steps *= 2;
    }
    let mut finest = grids.pop().expect("the first grid is always solved");
    if let Some(middle) = grids.last() {
        if let Some(mut error) = estimate(&finest, middle, 2.0, watch) {
            error.objective = objective_error;
            finest.estimated_error = Some(error);
        }
        finest.energies = extrapolated(&finest.energies, &middle.energies);
    }
    Ok(finest)
}
