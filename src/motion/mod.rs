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
//! steers a run through [`Control`], and a stop takes effect inside any
//! phase of it ([`watch`]).

use std::time::Instant;

use nalgebra::UnitQuaternion;

mod body;
mod constrained;
mod energy;
mod grid;
pub mod guess;
mod linalg;
mod newton;
mod newton_system;
mod obstacles;
mod pose;
mod problem;
mod refinement;
mod report;
mod robust;
mod rotations;
mod sample;
mod sequencing;
mod setup;
mod spline;
mod terms;
#[cfg(test)]
mod testing;
mod units;
mod watch;

pub use body::{Body, BodyError};
pub use energy::Energies;
pub use grid::Grid;
pub use linalg::banded::{BlockBanded, Factor, FactorError};
pub use newton::{Control, Phase, Progress};
pub use obstacles::{
    Clearance, Contact, MAX_CONSTRAINTS, MAX_OBSTACLES, MAX_REFINEMENTS, Obstacle, Obstacles,
    REFINED_NODES, Refine,
};
pub use pose::{Pose, hat, so3_exp, so3_log, vee};
pub use problem::{
    ACCURACY_FIRST_STEPS, Acceleration, Closure, DEFAULT_MAX_NODES, Discretization, EnergyWeights,
    Key, Loss, MAX_E3_RUN, MAX_FORMED_E3_RUN, Problem, ProblemError, Twist,
};
pub use refinement::EstimatedError;
pub use report::{Convergence, HistoryEntry, Reason};
pub use robust::{MAX_ROUNDS, RobustFit, WEIGHT_TOLERANCE, huber};
pub use sample::{Sample, Solution};
pub use spline::{CubicSpline, End, SplineError};

use setup::Setup;
use units::Units;
use watch::{Stop, Watch};

/// Solves a motion-design problem.
///
/// Returns an error only for a problem that fails [`Problem::check`] (or
/// whose numbers leave double precision on the way); a run that stops early
/// (iteration cap, time limit, cancellation) still returns its best motion,
/// with the reason in [`Solution::convergence`].
///
/// A cancellation or the time limit takes effect within milliseconds, in any
/// phase: the answer is then the finest grid's motion solved before the stop
/// (a coarser grid than asked for; its node count says which), or, stopped
/// before any grid was solved, the motion on the keys' own grid
/// ([`key_motion`]). The iteration cap instead stops the answer's own grid,
/// which is then answered as it stands.
///
/// Every answer carries the estimate of its discretization error from the
/// grid of half the steps, and [`Discretization::Accuracy`] picks the grids
/// itself ([`refinement`]).
pub fn solve(problem: &Problem, control: &mut Control<'_>) -> Result<Solution, Vec<ProblemError>> {
    let errors = problem.check();
    if !errors.is_empty() {
        return Err(errors);
    }
    let start = Instant::now();
    let watch = Watch::new(control.cancel, control.time_limit, start);
    let answer = solve_watched(problem, control, &watch, start)?;
    match &problem.obstacles.refine {
        None => Ok(answer),
        Some(refine) => Ok(refine_collisions(
            problem, refine, answer, control, &watch, start,
        )),
    }
}

/// [`Obstacles::refine`]: the job solved again, with twice the steps in
/// every anchor interval where the motion dips into an obstacle deeper
/// than allowed at a check time, until none does (or the rounds, the node
/// bound or the watch end it). A stop during a round answers the round
/// before, with the stop's reason.
fn refine_collisions(
    problem: &Problem,
    refine: &obstacles::Refine,
    mut answer: Solution,
    control: &mut Control<'_>,
    watch: &Watch<'_>,
    start: Instant,
) -> Solution {
    let limit = problem
        .count_nodes()
        .saturating_mul(obstacles::REFINED_NODES)
        .min(problem.max_nodes);
    let mut current = problem.clone();
    let mut rounds = 0;
    loop {
        let deep = deep_intervals(&current, refine, &mut answer);
        if let Some(clearance) = answer.clearance.as_mut() {
            clearance.refinements = rounds;
        }
        let stopped = matches!(
            answer.convergence.reason,
            Reason::Cancelled | Reason::TimeLimit
        );
        if deep.is_empty() || rounds == obstacles::MAX_REFINEMENTS || stopped {
            return answer;
        }
        let mut next = current.clone();
        next.refinement.resize(next.intervals().count(), 1);
        for i in deep {
            next.refinement[i] *= 2;
        }
        if next.count_nodes() > limit || !next.check().is_empty() {
            return answer;
        }
        match solve_watched(&next, control, watch, start) {
            Ok(refined)
                if !matches!(
                    refined.convergence.reason,
                    Reason::Cancelled | Reason::TimeLimit
                ) =>
            {
                answer = refined;
                current = next;
                rounds += 1;
            }
            Ok(stopped) => {
                answer.convergence.reason = stopped.convergence.reason;
                answer.convergence.converged = false;
                answer.convergence.solve_time = start.elapsed();
                return answer;
            }
            Err(_) => return answer,
        }
    }
}

/// The anchor intervals ([`Problem::intervals`]) holding a check time where
/// the motion's clearance is below `-refine.depth`; records the smallest
/// clearance at the check times in `answer`'s report.
fn deep_intervals(
    problem: &Problem,
    refine: &obstacles::Refine,
    answer: &mut Solution,
) -> Vec<usize> {
    let points: Vec<nalgebra::Vector3<f64>> = problem
        .body
        .feature_points()
        .iter()
        .map(|(p, _)| *p)
        .collect();
    let anchors: Vec<f64> = problem
        .anchors()
        .iter()
        .map(|&i| problem.keys[i].time)
        .collect();
    let mut deep = Vec::new();
    let mut minimum = f64::INFINITY;
    for &t in &refine.times {
        let Some(contact) = problem.obstacles.contact(&points, &answer.sample(t).pose) else {
            continue;
        };
        minimum = minimum.min(contact.clearance);
        if contact.clearance < -refine.depth {
            // (Before the first anchor only a closed motion's seam can be,
            // which is the last interval.)
            let i = anchors.partition_point(|&a| a <= t);
            let interval = if i == 0 { anchors.len() - 1 } else { i - 1 };
            if !deep.contains(&interval) {
                deep.push(interval);
            }
        }
    }
    if let Some(clearance) = answer.clearance.as_mut() {
        clearance.sample_minimum = minimum.is_finite().then_some(minimum);
    }
    deep
}

/// [`solve`] of a checked problem under `watch`.
fn solve_watched(
    problem: &Problem,
    control: &mut Control<'_>,
    watch: &Watch<'_>,
    start: Instant,
) -> Result<Solution, Vec<ProblemError>> {
    let watch = *watch;
    // With the Huber loss the answer's energies are put in its terms, stop
    // or not (`robust::report`).
    match robust::solve(problem, control, &watch, start) {
        Ok(mut solution) => {
            robust::report(problem, &mut solution);
            Ok(solution)
        }
        Err(Failure::Refused(errors)) => Err(errors),
        Err(Failure::Stopped { stop, best }) => {
            let mut answer = match best {
                Some(best) => *best,
                None => key_motion(problem, start)?,
            };
            answer.convergence.reason = stop.into();
            answer.convergence.converged = false;
            answer.convergence.solve_time = start.elapsed();
            robust::report(problem, &mut answer);
            Ok(answer)
        }
    }
}

/// Why a grid was not solved.
pub(crate) enum Failure {
    Refused(Vec<ProblemError>),
    /// The watch said stop; `best` is the finest grid solved before, if any.
    Stopped {
        stop: Stop,
        best: Option<Box<Solution>>,
    },
}

impl Failure {
    fn stopped(stop: Stop) -> Failure {
        Failure::Stopped { stop, best: None }
    }

    /// A stop with `solved` as its best motion where it has none finer.
    fn or_best(self, solved: Solution) -> Failure {
        match self {
            Failure::Stopped { stop, best: None } => Failure::Stopped {
                stop,
                best: Some(Box::new(solved)),
            },
            other => other,
        }
    }

    fn out_of_range() -> Failure {
        Failure::Refused(vec![ProblemError::OutOfRange])
    }

    /// The barycenters' system did not factor: refused naming the closest
    /// keys, where such systems have been seen to fail.
    fn unfactorable(problem: &Problem) -> Failure {
        let keys = &problem.keys;
        let last = keys.len() - 1;
        // (A closed motion's seam is a pair too: its last key, then its first.)
        let seam = match problem.closure {
            Closure::Closed { period } => Some((last, 0, keys[0].time + period - keys[last].time)),
            Closure::Open => None,
        };
        let (earlier, later, gap) = (0..last)
            .map(|i| (i, i + 1, keys[i + 1].time - keys[i].time))
            .chain(seam)
            .fold((0, 1, f64::INFINITY), |best, pair| {
                if pair.2 < best.2 { pair } else { best }
            });
        Failure::Refused(vec![ProblemError::Unfactorable {
            earlier,
            later,
            ratio: gap / problem.time_span(),
        }])
    }
}

/// `Err` with the stop when the watch says so.
fn look(watch: &Watch<'_>) -> Result<(), Failure> {
    watch
        .stopped()
        .map_or(Ok(()), |stop| Err(Failure::stopped(stop)))
}

/// The answer of a run stopped before any grid was solved: the motion on
/// the keys' own grid (one step per key interval, enough for a closed
/// grid's stencil), from the initial guess with no Newton iteration. It
/// costs a few passes over the keys, and its samples interpolate the keys
/// smoothly ([`Solution::sample`]). A grid set by `max_step` keeps its
/// approximated keys between nodes: then one step per interval between
/// anchors, or the job's own step where that is longer, so that the grid
/// is never finer than the job's (a dense stream's keys as nodes would be,
/// past the memory the job was admitted with).
fn key_motion(problem: &Problem, start: Instant) -> Result<Solution, Vec<ProblemError>> {
    let steps = if problem.is_closed() {
        problem
            .min_closed_nodes()
            .div_ceil(problem.intervals().count())
    } else {
        1
    };
    let discretization = match problem.discretization {
        Discretization::MaxStep(h) => {
            let shortest = problem.intervals().fold(f64::INFINITY, f64::min);
            Discretization::MaxStep(h.max(shortest / steps as f64))
        }
        _ => Discretization::StepsPerInterval(steps),
    };
    let keys = Problem {
        discretization,
        ..problem.clone()
    };
    let mut control = Control {
        max_iterations: 0,
        ..Control::default()
    };
    let unwatched = Watch::default();
    match solve_grid(&keys, &mut control, &unwatched, start, Phase::Newton, None) {
        Ok(solution) => Ok(solution),
        Err(Failure::Refused(errors)) => Err(errors),
        Err(Failure::Stopped { .. }) => unreachable!("an unwatched grid never stops"),
    }
}

/// The motion on one grid: solved in internal units ([`units`]), answered
/// in the job's. `initial`, a solution on a coarser grid, gives the first
/// iterate (and its Newton iterations are counted as the answer's coarse
/// ones); without it the grid starts from the initial guess ([`guess`]).
/// `phase` is what its progress reports call its iterations.
fn solve_grid(
    problem: &Problem,
    control: &mut Control<'_>,
    watch: &Watch<'_>,
    start: Instant,
    phase: Phase,
    initial: Option<&Solution>,
) -> Result<Solution, Failure> {
    let units = Units::of(problem);
    let internal = units.internal(problem).ok_or_else(Failure::out_of_range)?;
    let grid = Grid::new(problem);
    if let Some(progress) = control.progress.as_mut() {
        progress(&Progress {
            phase: Phase::Setup,
            nodes: grid.len(),
            iteration: 0,
            objective: None,
            gradient_norm: None,
            factored: false,
        });
    }
    look(watch)?;
    let rotations = match initial {
        Some(coarse) => Some(interpolated(problem, &grid, coarse, watch)?),
        None => None,
    };
    let (tolerance, max_iterations) = (control.tolerance, control.max_iterations);
    // The caller hears progress in its own units.
    let mut report = |p: &Progress| {
        if let Some(progress) = control.progress.as_mut() {
            progress(&units.progress(p));
        }
    };
    let mut inner = Control {
        tolerance,
        max_iterations,
        time_limit: None,
        cancel: None,
        progress: Some(&mut report),
    };
    let raw = solve_internal(&internal, &mut inner, watch, phase, rotations)?;
    let nodes = raw.nodes.iter().map(|p| units.pose(p)).collect();
    let mut convergence = units.convergence(raw.convergence);
    convergence.solve_time = start.elapsed();
    if let Some(coarse) = initial {
        convergence.coarse_iterations =
            coarse.convergence.iterations + coarse.convergence.coarse_iterations;
    }
    let mut solution = Solution::new(
        problem,
        grid,
        nodes,
        units.energies(&raw.energies),
        raw.key_deviations
            .iter()
            .map(|d| units.length(*d))
            .collect(),
        convergence,
    );
    if let Some(run) = &raw.obstacles {
        look(watch)?;
        let mut clearance = obstacles::clearance(&problem.obstacles, &solution);
        clearance.active_constraints = run.active;
        clearance.max_multiplier = units.multiplier(run.max_multiplier);
        clearance.min_multiplier = units.multiplier(run.min_multiplier);
        clearance.kkt_residual = run.kkt_residual;
        clearance.feasible = run.feasible;
        solution.clearance = Some(clearance);
    }
    look(watch)?;
    Ok(solution)
}

/// A coarser grid's motion at the nodes of `grid`, with the interpolated
/// keys exact, as the iteration keeps them.
fn interpolated(
    problem: &Problem,
    grid: &Grid,
    coarse: &Solution,
    watch: &Watch<'_>,
) -> Result<Vec<UnitQuaternion<f64>>, Failure> {
    coarse.interpolate(watch).map_err(Failure::stopped)?;
    let mut rotations = Vec::with_capacity(grid.len());
    for (k, &t) in grid.times.iter().enumerate() {
        if let Some(stop) = watch.stopped_at(k) {
            return Err(Failure::stopped(stop));
        }
        rotations.push(coarse.sample(t).pose.rotation);
    }
    for (key, &node) in problem.keys.iter().zip(&grid.key_nodes) {
        if key.weight.is_none() {
            rotations[node] = key.pose.rotation;
        }
    }
    Ok(rotations)
}

/// What the solver finds, in the units of the problem it was given.
struct Raw {
    nodes: Vec<Pose>,
    energies: Energies,
    key_deviations: Vec<f64>,
    convergence: Convergence,
    obstacles: Option<ObstacleRun>,
}

/// What the constrained solve reports, in internal units.
struct ObstacleRun {
    active: usize,
    max_multiplier: f64,
    min_multiplier: f64,
    kkt_residual: f64,
    feasible: bool,
}

fn solve_internal(
    problem: &Problem,
    control: &mut Control<'_>,
    watch: &Watch<'_>,
    phase: Phase,
    initial: Option<Vec<UnitQuaternion<f64>>>,
) -> Result<Raw, Failure> {
    let mut setup = Setup::watched(problem, *watch).map_err(Failure::stopped)?;
    // One job is one thread (the service runs jobs side by side): the
    // barycenter path first, then the rotations.
    let barycenters = setup.barycenters();
    look(watch)?;
    let barycenters = barycenters.ok_or_else(|| Failure::unfactorable(problem))?;
    let given = initial
        .map(|rotations| newton::Iterate::new(&setup, rotations))
        .filter(|x| x.objective.is_finite());
    let x = given.or_else(|| guess::best(&setup));
    look(watch)?;
    let mut x = x.ok_or_else(Failure::out_of_range)?;
    let barycentric = setup.barycentric_objective(&barycenters);
    look(watch)?;
    // The flat factor served the barycenters and the guess; the Newton
    // loop's memory need not hold it as well (a sixth of the peak).
    setup.release_flat();
    let mut run = newton::newton(&setup, control, phase, &mut x, barycentric);
    look(watch)?;
    let (_, mut g) = setup.gradient(&x.matrices);
    look(watch)?;
    let mut barycenters = barycenters;
    // With obstacles, the unconstrained motion is the constrained solve's
    // start (`constrained.rs`); without, nothing below changes.
    let mut obstacles = None;
    if !problem.obstacles.is_empty() {
        // Progress goes on from the unconstrained run's iterations.
        let (nodes, before) = (setup.grid.len(), run.iterations);
        let mut progress = |iteration: usize, objective: f64, gradient_norm: f64| {
            if let Some(report) = control.progress.as_mut() {
                report(&Progress {
                    phase,
                    nodes,
                    iteration: before + iteration,
                    objective: Some(objective),
                    gradient_norm: Some(gradient_norm),
                    factored: true,
                });
            }
        };
        let outcome = constrained::solve(
            &setup,
            &problem.obstacles,
            watch,
            &mut progress,
            barycenters,
            x,
        )
        .map_err(Failure::stopped)?;
        // (The history stays within the iteration cap that bounds the
        // answer's size; the count below is the whole.)
        for (objective, gradient_norm) in &outcome.history {
            if run.history.len() > control.max_iterations {
                break;
            }
            run.history.push(HistoryEntry {
                iteration: run.history.len(),
                objective: *objective,
                gradient_norm: *gradient_norm,
                step: 0.0,
            });
        }
        run.iterations += outcome.iterations;
        if run.reason == Reason::Tolerance && !outcome.converged {
            run.reason = if outcome.feasible {
                Reason::MaxIterations
            } else {
                Reason::Infeasible
            };
        }
        barycenters = outcome.barycenters;
        x = outcome.x;
        g = outcome.rotational_gradient;
        obstacles = Some(ObstacleRun {
            active: outcome.active,
            max_multiplier: outcome.max_multiplier,
            min_multiplier: outcome.min_multiplier,
            kkt_residual: outcome.kkt_residual,
            feasible: outcome.feasible,
        });
    }
    let s = problem.body.barycenter();
    let nodes: Vec<Pose> = x
        .rotations()
        .iter()
        .zip(&barycenters)
        .map(|(rotation, q)| Pose::new(*rotation, q - rotation * s))
        .collect();
    look(watch)?;
    let energies = report::energies(&setup, &barycenters, &x.matrices);
    let key_deviations = report::key_deviations(&setup, &barycenters, &x.matrices);
    look(watch)?;
    let relative_imbalance = report::relative_imbalance(&setup, &x.matrices, &g);
    look(watch)?;
    let convergence = Convergence {
        converged: run.reason == Reason::Tolerance,
        reason: run.reason,
        iterations: run.iterations,
        coarse_iterations: 0,
        gradient_norm: setup.gradient_norm(&g),
        max_imbalance: report::max_imbalance(&setup, &g),
        relative_imbalance,
        constraint_violation: report::constraint_violation(&setup, &x.matrices.at),
        solve_time: Default::default(),
        history: run.history,
    };
    Ok(Raw {
        nodes,
        energies,
        key_deviations,
        convergence,
        obstacles,
    })
}
