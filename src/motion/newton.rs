//! The globalized Riemannian Newton loop and its stopping rules.
//!
//! The barycenter path is the minimizer of a quadratic (seed, Theorem 3: for
//! E2 it is the cubic spline) and is solved directly. The node rotations live
//! on SO(3)^n, the seed's M^6 with the J-weighted metric; they are optimized
//! through the retraction `R_k <- R_k exp([w_k]x)` with body-frame `w_k`:
//!
//! - Euclidean gradient `G_k = 2 (L R)_k J + 2 rho_k (R_k - P_k) J`,
//! - Riemannian gradient `g_k = vee(R_k^T G_k - G_k^T R_k)`: the moment of the
//!   force system the gradient attaches to the feature points (seed, Theorem 1),
//! - exact Hessian of the pullback `w -> F(R exp([w]x))` at `w = 0`:
//!   `H_kl = 2 L_kl B(R_l^T R_k)` with `B(C) e_b = 2 vee(J [e_b]x C)`, and
//!   `H_kk = 2 (L_kk + rho_k) I + sym(M_k) - tr(M_k) 1`, `M_k = G_k^T R_k`, where
//!   `I = tr(J) 1 - J` is the inertia tensor and the `M_k` term is the curvature
//!   term from the retraction's second order (`exp([w]x) = 1 + [w]x + [w]x^2 / 2 + ...`).
//!
//! Newton steps solve `(H + nu D) w = -g`, `D = diag(c_k I)` with `c_k` the
//! node's dual length (the motion's kinetic metric, so that damping shifts
//! every mode alike) and `nu` in units of the curvature term, with the
//! damping `nu` adapted Levenberg-Marquardt style by the ratio of actual to
//! predicted decrease: far from the optimum this is a trust-region method that
//! always decreases the objective, near it `nu = 0` and the steps are pure
//! Newton steps, which converge quadratically.
//!
//! With E2 the Hessian is never formed on fine grids: its entries reach
//! `h^-3` while its smallest eigenvalues are of order `h`, so at 10^5 steps
//! between interpolated keys the formed matrix has lost them to rounding.
//! It is factored from its square root instead ([`super::linalg::square_root`], rows
//! built in [`super::linalg::systems`], chosen in [`super::setup`]), which keeps the steps accurate to about
//! `eps N^2`. So is E3's beyond 512 steps (entries `h^-5`; from the square
//! root, `eps N^3`). Large grids also start from the solution on a grid ten times
//! coarser (grid sequencing, [`super::sequencing`]), so that they need only the last two or three
//! Newton steps.
use std::sync::atomic::AtomicBool;
use std::time::Duration;

use nalgebra::{Matrix3, UnitQuaternion, Vector3};

use super::linalg::banded::FactorError;
use super::linalg::{FactorBlocks, Factored};
use super::newton_system::{NewtonMatrix, Refinement, Spare};
use super::report::{self, HistoryEntry, Reason};
use super::rotations::{Compensated, RotationMatrices};
use super::setup::{Decrease, Setup};
use super::watch::Stop;

/// How a caller steers and observes a run.
pub struct Control<'a> {
    /// Converged when a full Newton step rotates no node by more than this
    /// (radians, so the same number fits every body and every unit of length).
    pub tolerance: f64,
    pub max_iterations: usize,
    /// Wall-clock limit from the start of [`crate::motion::solve`].
    pub time_limit: Option<Duration>,
    /// When set, the run stops with `Reason::Cancelled`. The flag and the
    /// time limit are looked at inside every phase ([`super::watch`]).
    pub cancel: Option<&'a AtomicBool>,
    /// Called when a grid's setup begins and after every iteration.
    pub progress: Option<&'a mut dyn FnMut(&Progress)>,
}

impl Default for Control<'_> {
    fn default() -> Self {
        Control {
            tolerance: 1e-10,
            max_iterations: 100,
            time_limit: None,
            cancel: None,
            progress: None,
        }
    }
}

/// What the progress callback sees.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Progress {
    pub phase: Phase,
    /// The nodes of the grid the report is about.
    pub nodes: usize,
    /// Newton iterations on that grid so far (0 in [`Phase::Setup`]).
    pub iteration: usize,
    /// The objective and the gradient norm there (none yet in
    /// [`Phase::Setup`]).
    pub objective: Option<f64>,
    pub gradient_norm: Option<f64>,
    /// Whether the iteration factored its Newton matrix: false where it
    /// solved with the last iteration's factorization (`REUSE_BELOW`), and
    /// in [`Phase::Setup`].
    pub factored: bool,
}

/// What a run is doing.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Phase {
    /// Building a grid's problem and solving its barycenter path.
    Setup,
    /// Iterating on a grid coarser than the answer's: grid sequencing, the
    /// error estimate's grid of half the steps.
    Coarse,
    /// Iterating on the answer's grid (in the accuracy mode, on each grid
    /// that may be the answer).
    Newton,
}

/// The largest rotation (radians) one step may give a node: keeps the
/// exponential retraction far from its cut locus at pi.
const MAX_STEP_ROTATION: f64 = 1.0;
/// Damping (in units of [`Setup::damping_metric`]) below this is switched off,
/// so that steps become pure Newton steps.
const MIN_DAMPING: f64 = 1e-8;
/// Damping used when an undamped step fails.
const FIRST_DAMPING: f64 = 1e-4;
/// Nearly undamped full steps in a row whose predicted gains the objective
/// cannot tell, after which a run is at its rounding floor: steps driven by
/// the gradient's rounding, whose damping (about `FIRST_DAMPING`) keeps them
/// from the undamped floor test and whose length from the tolerance (sweep
/// case 728 took steps of 3e-6 rad with damping 1e-5, each predicting a
/// third of what the objective can tell, from its 12th iteration on). One
/// such step alone may be a last Newton step that still gains: the next
/// ones tell.
const UNTOLD_STEPS: usize = 3;
const MAX_DAMPING: f64 = 1e16;
/// The first step along a direction of negative curvature (radians at the
/// node moved most), doubled after each that realizes its prediction and
/// quartered after each that fails.
const FIRST_ESCAPE: f64 = 0.1;
/// Inverse iterations, at most, for the direction of most negative
/// curvature, and how many go between looks at its curvature.
const CURVATURE_ITERATIONS: usize = 64;
const CURVATURE_CHECK: usize = 8;
/// An undamped full step taken no longer than this (radians at the node
/// moved most) leaves its factorization to the next iteration, which then
/// solves with it instead of factoring its own matrix (once: the one after
/// factors again). The matrix has moved by a relative `O(step)` since, so
/// the step so found errs by that fraction of itself, and a factorization
/// with its reuse converges at third order; and it costs a solve where a
/// factorization costs about two thirds of an iteration (the last,
/// confirming step on a fine grid started from the grid of half its steps
/// is such a step).
const REUSE_BELOW: f64 = 1e-6;

/// The relative imbalance ([`report::relative_imbalance_into`]) at which a
/// step whose gain the objective cannot hold ends the run: a few hundred
/// ulps of the moments that net out at each node.
const CERTIFIED: f64 = 1e-13;

/// A full, nearly undamped step whose gain exceeds its model's prediction
/// by more than this is tried longer ([`stretched`]).
const STRETCH_RATIO: f64 = 1.1;
/// The longest such a step is stretched to, in multiples of itself.
const MAX_STRETCH: f64 = 1024.0;

/// The rotation (radians) of the node a step `w` moves most.
fn largest_rotation(w: &[Vector3<f64>]) -> f64 {
    w.iter().map(|w| w.norm()).fold(0.0, f64::max)
}

/// The factor a step of largest rotation `largest` is taken at, so that no
/// node turns by more than [`MAX_STEP_ROTATION`].
fn step_scale(largest: f64) -> f64 {
    (MAX_STEP_ROTATION / largest).min(1.0)
}

/// `g . w`: the objective's slope along the step `w`.
fn slope(g: &[Vector3<f64>], w: &[Vector3<f64>]) -> f64 {
    g.iter().zip(w).map(|(g, w)| g.dot(w)).sum()
}

/// The step `w` that solves `F w = -g` with the factorization `F`, into
/// the loop's memory `w`.
fn solve_step(setup: &Setup<'_>, factor: &Factored, g: &[Vector3<f64>], w: &mut Vec<Vector3<f64>>) {
    w.clear();
    w.extend(g.iter().map(|g| -g));
    factor.solve_watched(w, &setup.watch);
}

/// The direction of most negative curvature of `H` in the damping metric
/// `D`, scaled to move its node moved most by one radian and turned
/// downhill, where `H` has one that the damping `damping` was needed for;
/// `None` otherwise.
///
/// Found by inverse iteration with the damped matrix `H + nu D` already
/// factored: its smallest eigenvalue belongs to `H`'s most negative one.
/// Started from the damped step, which already leans that way. The
/// damping's tenfold steps leave `nu` up to ten times that curvature,
/// where the next eigenvalue may be close (main sweep of seed 47 527, case
/// 218: -0.107 and 0.157 at `nu = 1`, so each solve gains a factor of 1.3
/// on the rest, and 8 solves found a positive curvature): the solves go on
/// until the direction shows the curvature, looked at every
/// [`CURVATURE_CHECK`] solves.
fn negative_curvature(
    setup: &Setup<'_>,
    hessian: &NewtonMatrix<'_>,
    factor: &Factored,
    metric: &[f64],
    damping: f64,
    g: &[Vector3<f64>],
    w: &[Vector3<f64>],
) -> Option<Vec<Vector3<f64>>> {
    // Only a curvature of the size of the damping it took to factor (the
    // matrix failed at a smaller one): a formed matrix indefinite by its
    // rounding alone (its entries reach `h^-3`) shows one far smaller, and
    // a step along it would follow noise.
    let negative = |v: &[Vector3<f64>]| -> Option<bool> {
        let metric_size: f64 = v
            .iter()
            .zip(metric)
            .map(|(v, d)| d * v.norm_squared())
            .sum();
        Some(hessian.curvature(setup, v)? < -0.01 * damping * metric_size)
    };
    let mut v: Vec<Vector3<f64>> = w.to_vec();
    let mut found = false;
    for solve in 1..=CURVATURE_ITERATIONS {
        let size = v.iter().map(|v| v.amax()).fold(0.0, f64::max);
        if !(size > 0.0 && size.is_finite()) {
            return None;
        }
        for (v, d) in v.iter_mut().zip(metric) {
            *v *= d / size;
        }
        factor.solve_watched(&mut v, &setup.watch);
        if setup.watch.stopped().is_some() {
            return None;
        }
        if solve % CURVATURE_CHECK == 0 && negative(&v)? {
            found = true;
            break;
        }
    }
    let largest = largest_rotation(&v);
    if !(found && largest > 0.0 && largest.is_finite()) {
        return None;
    }
    for v in v.iter_mut() {
        *v /= largest;
    }
    if slope(g, &v) > 0.0 {
        for v in v.iter_mut() {
            *v = -*v;
        }
    }
    Some(v)
}

/// The iterate after `step` (within [`MAX_STEP_ROTATION`]) into `trial`,
/// and its largest node rotation, its reduction ratio and the objective's
/// decrease, if the ratio test accepts it. (`trial` and `delta`: the loop's
/// memory.)
#[allow(clippy::too_many_arguments)]
fn escaped(
    setup: &Setup<'_>,
    hessian: &NewtonMatrix<'_>,
    x: &Iterate,
    euclidean: &[Matrix3<f64>],
    g: &[Vector3<f64>],
    step: &[Vector3<f64>],
    trial: &mut Iterate,
    delta: &mut RotationMatrices,
) -> Option<(f64, f64, f64)> {
    let largest = largest_rotation(step);
    let scale = step_scale(largest);
    let curvature = hessian.curvature(setup, step)?;
    let predicted = -(scale * slope(g, step) + 0.5 * scale * scale * curvature);
    x.retract_into(setup, step, scale, trial);
    setup.watch.stopped().is_none().then_some(())?;
    let decrease = setup.decrease(&x.matrices, euclidean, &trial.matrices, delta);
    setup.watch.stopped().is_none().then_some(())?;
    let reduction = Reduction::new(predicted, &decrease);
    // (Only a real gain: a step this long below the rounding is no escape.)
    let gains = !reduction.negligible && reduction.accepts();
    let ratio = reduction.ratio;
    (trial.objective.is_finite() && gains).then_some((largest * scale, ratio, reduction.actual))
}

/// The state of the rotation iteration at one iterate.
pub(super) struct Iterate {
    /// The node rotations, their quaternions held compensated.
    pub(super) matrices: RotationMatrices,
    pub(super) objective: f64,
}

impl Iterate {
    pub(super) fn new(setup: &Setup<'_>, rotations: Vec<UnitQuaternion<f64>>) -> Iterate {
        Iterate::compensated(setup, rotations.iter().map(Compensated::new).collect())
    }

    pub(super) fn compensated(setup: &Setup<'_>, quaternions: Vec<Compensated>) -> Iterate {
        let mut x = Iterate {
            matrices: RotationMatrices {
                quaternions,
                ..RotationMatrices::default()
            },
            objective: f64::NAN,
        };
        x.settle(setup);
        x
    }

    /// The node rotations, each rounded to a unit quaternion.
    pub(super) fn rotations(&self) -> Vec<UnitQuaternion<f64>> {
        self.matrices.rotations()
    }

    /// Its matrices and objective from its rotations, with the nodes E3's
    /// prescribed states fix put back, wherever a guess put them.
    fn settle(&mut self, setup: &Setup<'_>) {
        let quaternions = &mut self.matrices.quaternions;
        for (node, pose) in &setup.clamp.pinned {
            let q = pose.rotation;
            quaternions[*node] =
                Compensated::new(&if q.coords.dot(&quaternions[*node].hi.coords) < 0.0 {
                    UnitQuaternion::new_unchecked(-q.into_inner())
                } else {
                    q
                });
        }
        self.matrices.fill(&setup.grid, &setup.watch);
        self.objective = setup.objective(&self.matrices);
    }

    /// An iterate of no nodes: the storage [`Iterate::retract_into`] fills.
    fn empty() -> Iterate {
        Iterate {
            matrices: RotationMatrices::default(),
            objective: f64::NAN,
        }
    }

    /// The iterate moved by `scale w` (each node by the exponential of its
    /// step), into `trial`, whose memory it reuses.
    fn retract_into(&self, setup: &Setup<'_>, w: &[Vector3<f64>], scale: f64, trial: &mut Iterate) {
        setup
            .watch
            .map_nodes_into(&mut trial.matrices.quaternions, w.len(), |k| {
                // A fixed node keeps its key's rotation to the bit: renormalizing
                // it would move it by rounding at every step, which the decrease
                // (zero gradient there) does not see, and between keys 1e-9
                // apart such a move changes the objective by 1e-8 of itself.
                let q = &self.matrices.quaternions[k];
                if setup.fixed[k] {
                    return *q;
                }
                setup.retract(q, &(w[k] * scale))
            });
        trial.settle(setup);
    }
}

/// The full step `w` from `x`, which gained `gained` (more than its model
/// promised), doubled while each doubling gains more than the step before
/// it by more than the decrease's rounding, up to [`MAX_STRETCH`] and
/// [`MAX_STEP_ROTATION`]: the stretch taken, with `trial` the iterate
/// moved by it. (Measured on the close keys' sweep: its last crawlers took
/// full Newton steps of 1e-7 to 5e-6 rad for a hundred iterations, each
/// realizing one to two times its predicted gain. That came from the
/// square root's inaccurate solve, since refined ([`NewtonMatrix::refine`]);
/// a step whose model undersells it is still tried longer.)
#[allow(clippy::too_many_arguments)]
fn stretched(
    setup: &Setup<'_>,
    x: &Iterate,
    w: &[Vector3<f64>],
    euclidean: &[Matrix3<f64>],
    trial: &mut Iterate,
    delta: &mut RotationMatrices,
    largest: f64,
    gained: f64,
) -> Result<f64, Stop> {
    let (mut best, mut best_gain) = (1.0, gained);
    let mut held = 1.0;
    while held * 2.0 <= MAX_STRETCH && largest * held * 2.0 <= MAX_STEP_ROTATION {
        held *= 2.0;
        x.retract_into(setup, w, held, trial);
        setup.watch.stopped().map_or(Ok(()), Err)?;
        let decrease = setup.decrease(&x.matrices, euclidean, &trial.matrices, delta);
        setup.watch.stopped().map_or(Ok(()), Err)?;
        if !(trial.objective.is_finite() && decrease.value > best_gain + decrease.rounding) {
            break;
        }
        (best, best_gain) = (held, decrease.value);
    }
    if held != best {
        x.retract_into(setup, w, best, trial);
        setup.watch.stopped().map_or(Ok(()), Err)?;
    }
    Ok(best)
}

/// Takes the trial step: `trial` becomes the iterate (the old one's memory
/// left in `trial` for the next), with its gradients.
fn take(
    setup: &Setup<'_>,
    x: &mut Iterate,
    trial: &mut Iterate,
    euclidean: &mut Vec<Matrix3<f64>>,
    g: &mut Vec<Vector3<f64>>,
) {
    std::mem::swap(x, trial);
    setup.gradient_into(&x.matrices, euclidean, g);
}

impl HistoryEntry {
    /// The entry of iteration `iteration`, at whole objective `objective`
    /// with Riemannian gradient `g`, after a step of `step` radians.
    fn at(
        iteration: usize,
        objective: f64,
        setup: &Setup<'_>,
        g: &[Vector3<f64>],
        step: f64,
    ) -> Self {
        HistoryEntry {
            iteration,
            objective,
            gradient_norm: setup.gradient_norm(g),
            step,
        }
    }
}

/// What the loop reports besides the final iterate.
pub(super) struct Run {
    pub(super) reason: Reason,
    pub(super) iterations: usize,
    pub(super) history: Vec<HistoryEntry>,
}

/// Keeps an iteration in the history and reports it as the run's progress.
fn record(
    history: &mut Vec<HistoryEntry>,
    control: &mut Control<'_>,
    phase: Phase,
    nodes: usize,
    entry: HistoryEntry,
    factored: bool,
) {
    report(control, phase, nodes, &entry, factored);
    history.push(entry);
}

/// Reports an iteration (or the start, iteration 0) as the run's progress.
fn report(
    control: &mut Control<'_>,
    phase: Phase,
    nodes: usize,
    entry: &HistoryEntry,
    factored: bool,
) {
    if let Some(progress) = control.progress.as_mut() {
        progress(&Progress {
            phase,
            nodes,
            iteration: entry.iteration,
            objective: Some(entry.objective),
            gradient_norm: Some(entry.gradient_norm),
            factored,
        });
    }
}

/// The iteration on the rotations. `barycentric` is the barycenter path's
/// part of the objective, a constant here, added to what the history and
/// the progress report so that they name the whole objective; `phase` is
/// what the progress reports call it. Stops when the setup's watch says so,
/// looked at between the passes over the nodes and inside factorizations.
/// Its start is reported too, as iteration 0: a grid's first iteration is
/// seen to begin (and timed, by the solver benchmark).
pub(super) fn newton(
    setup: &Setup<'_>,
    control: &mut Control<'_>,
    phase: Phase,
    x: &mut Iterate,
    barycentric: f64,
) -> Run {
    let (mut euclidean, mut g) = setup.gradient(&x.matrices);
    if let Some(stop) = setup.watch.stopped() {
        return Run {
            reason: stop.into(),
            iterations: 0,
            history: Vec::new(),
        };
    }
    let start = HistoryEntry::at(0, barycentric + x.objective, setup, &g, 0.0);
    report(control, phase, setup.grid.len(), &start, false);
    let mut history = vec![start];
    let mut damping = Damping {
        next: 0.0,
        last: FIRST_DAMPING,
        escape_radius: FIRST_ESCAPE,
    };
    // Nearly undamped full steps in a row whose gains the objective could
    // not tell (see `UNTOLD_STEPS`).
    let mut untold = 0;
    let mut iterations = 0;
    let mut storage = Storage::default();
    let finish = |reason, iterations, history| Run {
        reason,
        iterations,
        history,
    };
    if setup.free_count() == 0 || g.iter().all(|g| *g == Vector3::zeros()) {
        return finish(Reason::Tolerance, 0, history);
    }
    loop {
        // (The watch is looked at between the passes over the nodes, each
        // a few milliseconds at 10^6 nodes, and inside factorizations.)
        if let Some(stop) = setup.watch.stopped() {
            return finish(stop.into(), iterations, history);
        }
        if iterations >= control.max_iterations {
            return finish(Reason::MaxIterations, iterations, history);
        }
        iterations += 1;
        // The step: from the kept factor where it finds one short enough,
        // else from this iteration's factorization.
        let reused = match storage.kept.take() {
            Some(factor) => match reused_step(setup, &g, factor, &mut storage) {
                Ok(step) => step,
                Err(stop) => return finish(stop.into(), iterations, history),
            },
            None => None,
        };
        let factored = reused.is_none();
        let step = match reused {
            Some(step) => step,
            None => match factored_step(setup, x, &euclidean, &g, &mut storage, &mut damping) {
                Factoring::Step(step) => step,
                Factoring::Escaped {
                    length,
                    ratio,
                    used_damping,
                } => {
                    take(setup, x, &mut storage.trial, &mut euclidean, &mut g);
                    if let Some(stop) = setup.watch.stopped() {
                        return finish(stop.into(), iterations, history);
                    }
                    let entry =
                        HistoryEntry::at(iterations, barycentric + x.objective, setup, &g, length);
                    record(&mut history, control, phase, setup.grid.len(), entry, true);
                    if ratio > 0.75 {
                        damping.escape_radius =
                            (damping.escape_radius * 2.0).min(MAX_STEP_ROTATION);
                    }
                    damping.next = next_damping(used_damping, true, ratio, false);
                    untold = 0;
                    continue;
                }
                Factoring::Ends(reason) => return finish(reason, iterations, history),
            },
        };
        let Step {
            used_damping,
            largest,
            scale,
            predicted,
            factor,
        } = step;
        if let Some(stop) = setup.watch.stopped() {
            return finish(stop.into(), iterations, history);
        }
        let Storage {
            trial, delta, w, ..
        } = &mut storage;
        x.retract_into(setup, w, scale, trial);
        if let Some(stop) = setup.watch.stopped() {
            return finish(stop.into(), iterations, history);
        }
        let decrease = setup.decrease(&x.matrices, &euclidean, &trial.matrices, delta);
        if let Some(stop) = setup.watch.stopped() {
            return finish(stop.into(), iterations, history);
        }
        let reduction = Reduction::new(predicted, &decrease);
        let ratio = reduction.ratio;
        let accepted = trial.objective.is_finite() && reduction.accepts();
        let nearly_undamped = scale == 1.0 && used_damping <= FIRST_DAMPING;
        // A full step that gained clearly more than its model promised is
        // tried longer.
        let stretch =
            if accepted && nearly_undamped && !reduction.negligible && ratio > STRETCH_RATIO {
                match stretched(
                    setup,
                    x,
                    w,
                    &euclidean,
                    trial,
                    delta,
                    largest,
                    decrease.value,
                ) {
                    Ok(stretch) => stretch,
                    Err(stop) => return finish(stop.into(), iterations, history),
                }
            } else {
                1.0
            };
        // The step is at the rounding floor: a full step within the
        // tolerance, pure Newton or damped too little to matter (where the
        // undamped matrix does not factor, being singular to rounding), that
        // either was taken or could not be told from rounding. Nothing is
        // left to gain.
        // So is an undamped Newton step whose predicted gain is far below
        // what the objective can tell, however long: its length lies along
        // directions the objective hardly sees (a slender body's own axis),
        // driven by the gradient's rounding. And so are `UNTOLD_STEPS`
        // nearly undamped steps in a row whose gains it cannot tell at all.
        untold = if nearly_undamped && reduction.negligible {
            untold + 1
        } else {
            0
        };
        let at_floor = nearly_undamped
            && (largest <= control.tolerance && (accepted || reduction.negligible)
                || used_damping == 0.0 && predicted.abs() <= 1e-6 * reduction.noise
                || untold >= UNTOLD_STEPS);
        if let Some(factor) = factor {
            if accepted
                && used_damping == 0.0
                && scale == 1.0
                && stretch == 1.0
                && largest <= REUSE_BELOW
            {
                storage.kept = Some(factor);
            } else {
                storage.spare = factor.into_blocks();
            }
        }
        if accepted {
            take(setup, x, &mut storage.trial, &mut euclidean, &mut g);
            if let Some(stop) = setup.watch.stopped() {
                return finish(stop.into(), iterations, history);
            }
        }
        let step = if accepted {
            largest * scale * stretch
        } else {
            0.0
        };
        let entry = HistoryEntry::at(iterations, barycentric + x.objective, setup, &g, step);
        record(
            &mut history,
            control,
            phase,
            setup.grid.len(),
            entry,
            factored,
        );
        // Or at the objective's own rounding floor, however damped: a step
        // whose predicted gain is below the objective's last digit, at an
        // iterate whose forces balance to rounding. (There, steps along a
        // direction whose curvature is far below the rest's each gain
        // 1e-20 of the objective, their decreases resolved by compensated
        // sums, for as long as the iterations last: the close keys' sweeps
        // of seeds 110 879, case 772, and 205 907, case 663, E1 alone with
        // keys 1e-9 apart, formed, their certificate at 4e-16 and 1.4e-15.)
        let certified = !at_floor
            && predicted.abs() <= f64::EPSILON * x.objective.abs()
            && report::relative_imbalance_into(setup, &x.matrices, &g, &mut storage.pulls)
                <= CERTIFIED;
        if at_floor || certified {
            return finish(Reason::Tolerance, iterations, history);
        }
        damping.next = next_damping(
            used_damping,
            accepted,
            ratio,
            largest * scale <= control.tolerance,
        );
    }
}

/// The Newton loop's per-node storage, kept from one iteration to the
/// next: an iteration factors into memory it already has
/// ([`FactorBlocks`]), and so do its other per-node vectors.
struct Storage {
    /// The last factorization's blocks, for the next.
    spare: FactorBlocks,
    /// The last iteration's factorization, where its step leaves it to
    /// this one (`REUSE_BELOW`).
    kept: Option<Factored>,
    /// The formed matrices' and the square root's storage.
    spare_matrix: Spare,
    /// The damping metric.
    metric: Vec<f64>,
    /// Its multiple by the damping, the damped matrix's diagonal.
    diagonal: Vec<f64>,
    /// The step.
    w: Vec<Vector3<f64>>,
    /// The trial iterate (swapped with the iterate when taken).
    trial: Iterate,
    /// The square root's step refinement.
    refinement: Refinement,
    /// The step's matrix differences.
    delta: RotationMatrices,
    /// The pulls toward targets at each node, for the certificate.
    pulls: Vec<f64>,
}

impl Default for Storage {
    fn default() -> Self {
        Storage {
            spare: FactorBlocks::default(),
            kept: None,
            spare_matrix: Spare::default(),
            metric: Vec::new(),
            diagonal: Vec::new(),
            w: Vec::new(),
            trial: Iterate::empty(),
            delta: RotationMatrices::default(),
            refinement: Refinement::default(),
            pulls: Vec::new(),
        }
    }
}

/// The damping's state from one iteration to the next.
struct Damping {
    /// The damping the next factorization starts from.
    next: f64,
    /// The last damping that factored (where an undamped step that fails
    /// restarts from).
    last: f64,
    /// How far (radians, at the node moved most) a step goes along a
    /// direction of negative curvature.
    escape_radius: f64,
}

/// How an iteration that factors its matrix ends.
enum Factoring {
    /// With a step to try.
    Step(Step),
    /// With a step along a direction of negative curvature that gains
    /// more than the damped step promises: its iterate in
    /// `Storage::trial`, for the caller to take, and its length, reduction
    /// ratio and damping.
    Escaped {
        length: f64,
        ratio: f64,
        used_damping: f64,
    },
    /// With the run's end.
    Ends(Reason),
}

/// The step from the last iteration's factorization `factor`, if it is
/// short enough to take from it (`REUSE_BELOW`); its blocks go back to
/// the storage either way.
fn reused_step(
    setup: &Setup<'_>,
    g: &[Vector3<f64>],
    factor: Factored,
    storage: &mut Storage,
) -> Result<Option<Step>, Stop> {
    let w = &mut storage.w;
    solve_step(setup, &factor, g, w);
    storage.spare = factor.into_blocks();
    if let Some(stop) = setup.watch.stopped() {
        return Err(stop);
    }
    let largest = largest_rotation(w);
    // The model is the factored matrix's, whose step solves `H w = -g`:
    // its predicted gain is `-g.w / 2`.
    Ok((largest <= REUSE_BELOW).then_some(Step {
        used_damping: 0.0,
        largest,
        scale: 1.0,
        predicted: -0.5 * slope(g, w),
        factor: None,
    }))
}

/// The iteration's own factorization and its step into `storage.w`: the
/// damping starts at `damping.next` and grows until the system is positive
/// definite, at the latest once it passes 1 (see `Setup::damping_metric`):
/// tenfold, or from none to `damping.last`; near a saddle, a step along
/// the most negative curvature is tried first.
fn factored_step(
    setup: &Setup<'_>,
    x: &Iterate,
    euclidean: &[Matrix3<f64>],
    g: &[Vector3<f64>],
    storage: &mut Storage,
    damping: &mut Damping,
) -> Factoring {
    let mut hessian = NewtonMatrix::new(setup, &x.matrices, euclidean, &mut storage.spare_matrix);
    let Storage {
        spare,
        spare_matrix,
        metric,
        diagonal,
        w,
        trial,
        delta,
        refinement,
        ..
    } = storage;
    setup.damping_metric_into(&x.matrices, euclidean, metric);
    if let Some(stop) = setup.watch.stopped() {
        return Factoring::Ends(stop.into());
    }
    // Whether a smaller damping was found indefinite this iteration.
    let mut indefinite = false;
    let mut trying = damping.next;
    let (used_damping, factor) = loop {
        diagonal.clear();
        diagonal.extend(metric.iter().map(|d| d * trying));
        match hessian.factor(setup, diagonal, std::mem::take(spare)) {
            Ok(factor) => {
                solve_step(setup, &factor, g, w);
                if let Some(stop) = setup.watch.stopped() {
                    return Factoring::Ends(stop.into());
                }
                if w.iter().all(|w| w.iter().all(|c| c.is_finite())) {
                    break (trying, factor);
                }
                *spare = factor.into_blocks();
            }
            Err(FactorError::Stopped(stop)) => return Factoring::Ends(stop.into()),
            Err(FactorError::NotPositiveDefinite { .. }) => {
                indefinite = true;
                // An undamped formed matrix that fails may be one indefinite
                // only by its rounding: its square root first. (Should that
                // fail too, the matrix is indefinite, and the square root is
                // damped: its damped steps are as accurate as its undamped
                // ones.)
                if trying == 0.0
                    && let Some(root) = hessian.rooted(setup, &x.matrices, euclidean)
                {
                    hessian = root;
                    continue;
                }
            }
        }
        // Grow from where we are: jumping back to a fixed floor would
        // over-damp the escape from a saddle, where the needed damping is
        // small; an undamped step that fails restarts from the last damping
        // that worked, not from the first.
        trying = if trying == 0.0 {
            damping.last
        } else {
            trying * 10.0
        };
        if trying > MAX_DAMPING {
            // Only non-finite data gets here; stop with what we have.
            return Factoring::Ends(Reason::MaxIterations);
        }
    };
    if used_damping > 0.0 {
        damping.last = used_damping;
    }
    // Damping below `FIRST_DAMPING` that the factorization needed beyond
    // the damping asked for is there only to factor (the model was
    // trusted): the step is refined towards the one asked for. (Towards
    // the undamped Newton step whatever the damping asked for, the
    // damping could not shorten a step below `FIRST_DAMPING`: close keys'
    // sweep case 880, whose undamped steps of 1.5 rad along a direction
    // of curvature 1e-9 failed and whose steps damped at `FIRST_DAMPING`,
    // of 2e-5 rad, crept, one in turn with the other.)
    let asked = if used_damping < FIRST_DAMPING {
        damping.next.min(used_damping)
    } else {
        used_damping
    };
    let keep = if used_damping > 0.0 {
        asked / used_damping
    } else {
        1.0
    };
    let whw = hessian.refine(setup, &factor, keep, g, w, refinement);
    if let Some(stop) = setup.watch.stopped() {
        return Factoring::Ends(stop.into());
    }
    let largest = largest_rotation(w);
    let scale = step_scale(largest);
    let predicted = -(scale * slope(g, w) + 0.5 * scale * scale * whw);
    // Near a saddle the damped step hardly moves along the negative
    // curvature (the gradient is small there, and the damping shrinks the
    // step most where the curvature is least), so it escapes only linearly.
    // A step that goes on along that direction, as far as a radius the
    // outcomes adapt, is tried first, and taken where it gains more than
    // the damped step promises; else the damped step is tried in the same
    // iteration, so that a negative curvature the model does not hold far
    // costs no iteration.
    // (Damping up to `FIRST_DAMPING` is what a formed matrix singular to
    // rounding needs, as `at_floor` takes it: no saddle.)
    let escape = if indefinite && used_damping > FIRST_DAMPING {
        negative_curvature(setup, &hessian, &factor, metric, used_damping, g, w)
    } else {
        None
    };
    let Some(v) = escape else {
        hessian.into_spare(spare_matrix);
        return Factoring::Step(Step {
            used_damping,
            largest,
            scale,
            predicted,
            factor: Some(factor),
        });
    };
    *spare = factor.into_blocks();
    let step: Vec<Vector3<f64>> = w
        .iter()
        .zip(&v)
        .map(|(w, v)| w + v * damping.escape_radius)
        .collect();
    let outcome = escaped(setup, &hessian, x, euclidean, g, &step, trial, delta);
    hessian.into_spare(spare_matrix);
    match outcome {
        Some((length, ratio, gain)) if gain > predicted => {
            return Factoring::Escaped {
                length,
                ratio,
                used_damping,
            };
        }
        _ => damping.escape_radius /= 4.0,
    }
    if let Some(stop) = setup.watch.stopped() {
        return Factoring::Ends(stop.into());
    }
    Factoring::Step(Step {
        used_damping,
        largest,
        scale,
        predicted,
        factor: None,
    })
}

/// An iteration's step `w` (kept beside it): the damping it took, its
/// largest node rotation, the scale it is taken at, the gain the model
/// predicts, and the factorization it came from (none when it came from
/// the last iteration's, which is not kept twice).
struct Step {
    used_damping: f64,
    largest: f64,
    scale: f64,
    predicted: f64,
    factor: Option<Factored>,
}

/// The reduction ratio of a trial step: actual over predicted decrease of
/// the objective, with a step whose predicted change is below the rounding
/// of the decrease counted as a perfect prediction.
struct Reduction {
    ratio: f64,
    negligible: bool,
    actual: f64,
    /// The change below which the objective cannot tell.
    noise: f64,
}

impl Reduction {
    fn new(predicted: f64, decrease: &Decrease) -> Reduction {
        let actual = decrease.value;
        let noise = decrease.rounding;
        let negligible = predicted.abs() <= noise;
        let ratio = if negligible { 1.0 } else { actual / predicted };
        Reduction {
            ratio,
            negligible,
            actual,
            noise,
        }
    }

    /// Whether the step is taken (given a finite trial objective): only on
    /// a decrease, and on a predicted one, unless the prediction is below
    /// what the objective can tell; then on no change it can tell. (A ratio
    /// test alone took a step whose actual and predicted changes were both
    /// increases: their ratio is positive. And an objective test alone
    /// cannot take the last Newton steps, whose gains, second order in the
    /// error, are below the decrease's rounding where the gradient, first
    /// order, still resolves the error.)
    fn accepts(&self) -> bool {
        if self.negligible {
            self.actual >= -self.noise
        } else {
            self.actual >= 0.0 && self.ratio >= 1e-4
        }
    }
}

/// The damping update, Levenberg-Marquardt style, from the damping the step
/// used, whether it was accepted and its reduction ratio; `tiny` says the
/// step was within the tolerance. Not bounded by 1, the most positive
/// definiteness needs: past it, damping shortens the step, which is what
/// repeated rejections ask for (at 1 a rejected step would be tried again
/// unchanged).
fn next_damping(used_damping: f64, accepted: bool, ratio: f64, tiny: bool) -> f64 {
    if !accepted {
        (used_damping * 4.0).max(FIRST_DAMPING)
    } else if tiny {
        // A damped step this small: the pure Newton step decides convergence.
        0.0
    } else if ratio > 0.9 {
        // The quadratic model is trustworthy: head for pure Newton steps.
        let less = used_damping / 100.0;
        if less < MIN_DAMPING { 0.0 } else { less }
    } else if ratio > 0.75 {
        let less = used_damping / 10.0;
        if less < MIN_DAMPING { 0.0 } else { less }
    } else if ratio < 0.25 {
        (used_damping * 2.0).max(FIRST_DAMPING)
    } else {
        used_damping
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::motion::Discretization;
    use crate::motion::testing::{SAMPLE_ENERGIES, random_problem};
    /// A short undamped step leaves its factorization to the next
    /// iteration, once; the steps still shrink faster than quadratically,
    /// and the run ends at the certificate's rounding level. On formed
    /// (16 steps) and square-root (2 500 steps) grids, open and closed.
    #[test]
    fn a_short_step_leaves_its_factorization_to_the_next_iteration() {
        let mut reused = 0;
        for seed in 0..8 {
            let energy = SAMPLE_ENERGIES[seed as usize % 3];
            let mut problem = random_problem(seed, seed % 2 == 0, energy);
            let steps = if seed < 4 { 16 } else { 2500 };
            problem.discretization = Discretization::StepsPerInterval(steps);
            problem.max_nodes = 100_000;
            let nodes = problem.count_nodes();
            let mut heard = Vec::new();
            let mut listen = |p: &Progress| {
                if p.phase == Phase::Newton && p.nodes == nodes {
                    heard.push((p.iteration, p.factored));
                }
            };
            let control = &mut Control {
                // The rounding floor ends the run, not the tolerance.
                tolerance: 1e-14,
                progress: Some(&mut listen),
                ..Control::default()
            };
            let solution = crate::motion::solve(&problem, control).unwrap();
            let c = &solution.convergence;
            assert_eq!(c.reason, Reason::Tolerance, "seed {seed}: {:#?}", c.history);
            assert!(c.relative_imbalance <= 1e-9, "seed {seed}: {c:#?}");
            let step = |i: usize| c.history[i].step;
            // Steps' rounding floor (measured: 2.5e-13 rad at 2 500 steps).
            let floor = if steps == 16 { 1e-13 } else { 1e-11 };
            for pair in heard.windows(2) {
                let ((before, factored_before), (i, factored)) = (pair[0], pair[1]);
                assert_eq!(i, before + 1, "seed {seed}: {heard:?}");
                if !factored {
                    reused += 1;
                    // After a factored, taken step within the bound.
                    assert!(factored_before && before > 0, "seed {seed}: {heard:?}");
                    let last = step(before);
                    assert!(last > 0.0 && last <= REUSE_BELOW, "seed {seed}: {last}");
                    if step(i) > floor {
                        assert!(
                            step(i) < 100.0 * last * last,
                            "seed {seed}: {:#?}",
                            c.history
                        );
                    }
                }
            }
        }
        assert!(reused >= 4, "{reused} iterations reused a factorization");
    }

    #[test]
    fn newton_converges_quadratically_on_random_problems() {
        for seed in 0..12 {
            let energy = SAMPLE_ENERGIES[seed as usize % 3];
            let mut problem = random_problem(seed, seed % 2 == 0, energy);
            problem.discretization = Discretization::StepsPerInterval(16);
            let solution = crate::motion::solve(&problem, &mut Control::default()).unwrap();
            let c = &solution.convergence;
            assert_eq!(c.reason, Reason::Tolerance, "seed {seed}: {:#?}", c.history);
            // Once close, each step is at most a constant times the square of
            // the one before (until steps reach round-off).
            let steps: Vec<f64> = c
                .history
                .iter()
                .map(|h| h.step)
                .filter(|s| *s > 0.0)
                .collect();
            for pair in steps.windows(2) {
                if pair[0] < 1e-3 && pair[1] > 1e-13 {
                    assert!(
                        pair[1] < 100.0 * pair[0] * pair[0],
                        "seed {seed}: {steps:?}"
                    );
                }
            }
        }
    }
}
