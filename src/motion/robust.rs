//! The Huber loss for approximated keys, by iteratively reweighted least
//! squares (IRLS).
//!
//! With a key's deviation `d` (the RMS feature-point distance, so that
//! `d^2(X, P) = m d^2` for the body's mass `m`), its weight `rho` and the
//! scale `s`, the Huber fit term is
//!
//! `rho m h(d)`, `h(d) = d^2` for `d <= s`, `2 s d - s^2` beyond,
//!
//! the least-squares term near the motion and linear far from it: a key
//! beyond `s` pulls with a bounded force (`2 rho m s`), so an outlier, a
//! marker swap say, no longer drags the motion towards it.
//!
//! Each round solves the least-squares problem whose keys have the weights
//! `rho min(1, s / d)` at the deviations `d` of the round before (the first
//! round is plain least squares). At the deviation `d` of the round before,
//! `rho min(1, s / d) d'^2` plus a constant lies above `rho h(d')` and
//! touches it at `d' = d`, so every round lowers the Huber objective
//! (majorize-minimize), and a fixed point of the weights is a stationary
//! point of it. The rounds stop when no weight moves by more than
//! [`WEIGHT_TOLERANCE`] relative, or after [`MAX_ROUNDS`].
//!
//! Rounds after the first keep the first round's grid and start from the
//! motion of the round before, so they take a few Newton steps each. The
//! whole run is one watch: a stop during a round answers the last completed
//! round (with the stop's reason).

use std::time::Instant;

use super::newton::{Control, Phase};
use super::problem::{Discretization, Key, Loss, Problem};
use super::refinement;
use super::sample::Solution;
use super::watch::Watch;
use super::{Failure, solve_grid};

/// The most rounds (the first, least-squares one included).
pub const MAX_ROUNDS: usize = 20;

/// The rounds stop when every weight changed by less than this, relative.
pub const WEIGHT_TOLERANCE: f64 = 1e-3;

/// What the robust fit reports beside the motion.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct RobustFit {
    /// The Huber scale, in the job's length unit.
    pub scale: f64,
    /// Approximated keys whose deviation exceeds the scale: those the loss
    /// treats as outliers (their pull is bounded).
    pub outliers: usize,
    /// Reweighted least-squares rounds solved (the first is plain least
    /// squares).
    pub rounds: usize,
    /// Whether the weights settled within [`WEIGHT_TOLERANCE`] before
    /// [`MAX_ROUNDS`] (or a stop).
    pub settled: bool,
}

/// The problem solved under its loss: least squares as it is, Huber by IRLS.
pub(super) fn solve(
    problem: &Problem,
    control: &mut Control<'_>,
    watch: &Watch<'_>,
    start: Instant,
) -> Result<Solution, Failure> {
    let Loss::Huber { scale } = problem.loss else {
        return refinement::solve(problem, control, watch, start);
    };
    let mut current = refinement::solve(problem, control, watch, start)?;
    let mut rounds = 1;
    let mut settled = !problem.keys.iter().any(|k| k.weight.is_some());
    let on_grid = on_grid_of(problem, &current);
    // The weights the next round solves with.
    let mut weights = huber_weights(problem, &current.key_deviations, scale);
    while !settled && rounds < MAX_ROUNDS {
        let reweighted = with_weights(&on_grid, &weights);
        let next = match solve_grid(
            &reweighted,
            control,
            watch,
            start,
            Phase::Newton,
            Some(&current),
        ) {
            Ok(next) => next,
            Err(Failure::Stopped { stop, .. }) => {
                mark(&mut current, scale, rounds, false);
                return Err(Failure::Stopped {
                    stop,
                    best: Some(Box::new(current)),
                });
            }
            Err(refused) => return Err(refused),
        };
        rounds += 1;
        let following = huber_weights(problem, &next.key_deviations, scale);
        settled = largest_change(&weights, &following) < WEIGHT_TOLERANCE;
        current = next;
        if settled || rounds == MAX_ROUNDS {
            // The answer's discretization error, for the weights it was
            // solved with (the first round's estimate was for others).
            let estimate =
                refinement::estimate_around(&reweighted, &current, control, watch, start);
            if let Some(stop) = watch.stopped() {
                mark(&mut current, scale, rounds, settled);
                return Err(Failure::Stopped {
                    stop,
                    best: Some(Box::new(current)),
                });
            }
            current.estimated_error = estimate;
        } else {
            weights = following;
        }
    }
    mark(&mut current, scale, rounds, settled);
    Ok(current)
}

fn mark(solution: &mut Solution, scale: f64, rounds: usize, settled: bool) {
    solution.robust = Some(RobustFit {
        scale,
        outliers: 0,
        rounds,
        settled,
    });
}

/// Puts an answer in the terms of its problem's loss: for Huber, the keys'
/// own weights back, the fit and the objective as the Huber loss counts
/// them (at the answer's deviations), and the outliers counted. A no-op
/// for least squares.
pub(super) fn report(problem: &Problem, solution: &mut Solution) {
    let Loss::Huber { scale } = problem.loss else {
        return;
    };
    let mass = problem.body.mass();
    let mut fit = 0.0;
    let mut outliers = 0;
    for (key, &d) in problem.keys.iter().zip(&solution.key_deviations) {
        if let Some(rho) = key.weight {
            fit += rho * mass * huber(d, scale);
            outliers += usize::from(d > scale);
        }
    }
    let energies = &mut solution.energies;
    energies.objective += fit - energies.fit;
    energies.fit = fit;
    solution.keys = problem.keys.clone();
    let robust = solution.robust.get_or_insert(RobustFit {
        scale,
        outliers: 0,
        // Stopped before the first round was solved.
        rounds: 0,
        settled: false,
    });
    robust.outliers = outliers;
}

/// `h(d)`: `d^2` up to the scale, `2 s d - s^2` beyond (the two agree, with
/// their slopes, at `d = s`).
pub fn huber(d: f64, scale: f64) -> f64 {
    if d <= scale {
        d * d
    } else {
        scale * (2.0 * d - scale)
    }
}

/// The IRLS weight of each key: `rho min(1, s / d)` for an approximated
/// key (`rho` at `d = 0`), `None` for an interpolated one.
fn huber_weights(problem: &Problem, deviations: &[f64], scale: f64) -> Vec<Option<f64>> {
    problem
        .keys
        .iter()
        .zip(deviations)
        .map(|(key, &d)| {
            key.weight
                .map(|rho| if d > scale { rho * (scale / d) } else { rho })
        })
        .collect()
}

/// The largest relative change between two rounds' weights.
fn largest_change(before: &[Option<f64>], after: &[Option<f64>]) -> f64 {
    before
        .iter()
        .zip(after)
        .filter_map(|(a, b)| Some((a.as_ref()?, b.as_ref()?)))
        .map(|(a, b)| (a - b).abs() / a)
        .fold(0.0, f64::max)
}

fn with_weights(problem: &Problem, weights: &[Option<f64>]) -> Problem {
    Problem {
        keys: problem
            .keys
            .iter()
            .zip(weights)
            .map(|(key, &weight)| Key {
                weight,
                ..key.clone()
            })
            .collect(),
        ..problem.clone()
    }
}

/// The problem on the grid `solved` was solved on: the accuracy mode's
/// finest grid as fixed steps (the later rounds keep it), other grids as
/// they are.
fn on_grid_of(problem: &Problem, solved: &Solution) -> Problem {
    let Discretization::Accuracy(_) = problem.discretization else {
        return problem.clone();
    };
    // Every grid of the accuracy mode has the same steps in each interval.
    let intervals = problem.intervals().count().max(1);
    let ends = usize::from(!problem.is_closed());
    let steps = (solved.grid.len().saturating_sub(ends) / intervals).max(1);
    Problem {
        discretization: Discretization::StepsPerInterval(steps),
        ..problem.clone()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn huber_is_quadratic_then_linear_and_smooth_at_the_scale() {
        assert_eq!(huber(0.5, 1.0), 0.25);
        assert_eq!(huber(1.0, 1.0), 1.0);
        assert_eq!(huber(3.0, 1.0), 5.0);
        let h = 1e-6;
        let slope = |d: f64| (huber(d + h, 2.0) - huber(d - h, 2.0)) / (2.0 * h);
        assert!((slope(2.0) - 4.0).abs() < 1e-5);
        assert!((slope(10.0) - 4.0).abs() < 1e-5);
    }

    #[test]
    fn weights_change_relative_to_the_former() {
        let a = [Some(1.0), None, Some(2.0)];
        let b = [Some(1.0005), None, Some(1.0)];
        assert_eq!(largest_change(&a, &b), 0.5);
    }
}
