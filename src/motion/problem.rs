//! What a caller asks for, and the checks that make it a well-posed problem.

use nalgebra::Vector3;

use super::body::Body;
use super::linalg::FORMED_RUN;
use super::obstacles::{MAX_CONSTRAINTS, MAX_OBSTACLES, Obstacle, Obstacles, REFINED_NODES};
use super::pose::Pose;

/// A key pose at a time. A key with a weight is approximated (the objective
/// adds `weight * d^2(X(time), pose)`); a key without one is interpolated.
#[derive(Clone, Debug)]
pub struct Key {
    pub time: f64,
    pub pose: Pose,
    pub weight: Option<f64>,
    /// The motion's velocity at the key, a constraint (interpolated keys of
    /// an E2 or E3 job only: [`Problem::check`]).
    pub twist: Option<Twist>,
}

/// A rigid body's velocity: that of the body frame's origin and the angular
/// velocity, both in the fixed frame (the quantities the samples report);
/// with E3, also its acceleration.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Twist {
    pub velocity: Vector3<f64>,
    pub angular_velocity: Vector3<f64>,
    /// The motion's acceleration at the key, a constraint too. Required with
    /// E3 (`e3 > 0`), refused without it ([`Problem::check`]).
    pub acceleration: Option<Acceleration>,
}

/// The second derivative of a pose: the acceleration of the body frame's
/// origin and the angular acceleration (the derivative of the fixed-frame
/// angular velocity), both in the fixed frame.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Acceleration {
    pub linear: Vector3<f64>,
    pub angular: Vector3<f64>,
}

/// The objective's weights: `e3 * E3 + e2 * E2 + e1 * E1` (seed: E2 gives
/// the cubic spline analogue, E1 geodesics, both the splines in tension with
/// w = e1/e2; E3, the integral of the squared jerk, the quintic spline
/// analogue of minimum-jerk motions, one of the seed's "other spline types").
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct EnergyWeights {
    pub e3: f64,
    pub e2: f64,
    pub e1: f64,
}

impl Default for EnergyWeights {
    fn default() -> Self {
        EnergyWeights {
            e3: 0.0,
            e2: 1.0,
            e1: 0.0,
        }
    }
}

#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Closure {
    Open,
    /// A cyclic motion that returns to the first key at `t_first + period`.
    Closed {
        period: f64,
    },
}

#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Discretization {
    /// Every key interval split into this many equal steps.
    StepsPerInterval(usize),
    /// Every key interval split into the fewest equal steps no longer than this.
    MaxStep(f64),
    /// The objective of the continuous minimizer to this relative accuracy:
    /// the solver halves the steps, from [`ACCURACY_FIRST_STEPS`] per key
    /// interval, until the Richardson estimate meets it (or the node cap
    /// stops it); see `refinement.rs`.
    Accuracy(f64),
}

/// The steps per key interval of the first grid of [`Discretization::Accuracy`].
pub const ACCURACY_FIRST_STEPS: usize = 4;

/// The shortest node step, as a fraction of the motion's time span `T`:
/// `2^-22`, about 2.4e-7.
///
/// Each node's pose is stored to `eps` on its own, so a second difference
/// over steps `h` carries a rounding of `eps / h^2` (in the span's units,
/// against accelerations of order one), and the energy a bias of about
/// `eps^2 T^3 sum_k h_k^-3`. Steps far below their neighbors gain nothing
/// (their interval's discretization error is already `(h / T)^2`), but
/// below about 1e-9 T their second differences are rounding alone: keys
/// 1e-7 and 1e-9 apart at 32 steps each (4e-10 T and less) never
/// converged, the objective moving by 1e-8 of itself from rounding. The
/// floor sits below the steps of every even grid under the node cap (T /
/// 10^6), which it leaves alone, and an interval shorter than it still
/// gets one step.
pub const MIN_STEP_FRACTION: f64 = 1.0 / (1u64 << 22) as f64;

/// The most steps an interval of length `length` can take no shorter than
/// [`MIN_STEP_FRACTION`] of the span `span`; at least one.
fn resolvable_steps(length: f64, span: f64) -> usize {
    // `as` saturates: an interval of many floors gives usize::MAX, no cap.
    ((length / (MIN_STEP_FRACTION * span)).floor() as usize).max(1)
}

impl Default for Discretization {
    fn default() -> Self {
        Discretization::StepsPerInterval(32)
    }
}

impl Discretization {
    /// The steps of an interval of length `length` in a motion of time
    /// span `span`, refined by `factor`: as many as asked, but none shorter
    /// than [`MIN_STEP_FRACTION`] of the span.
    pub fn steps_in(self, length: f64, span: f64, factor: usize) -> usize {
        self.steps_for(length)
            .saturating_mul(factor)
            .min(resolvable_steps(length, span))
    }

    /// The steps of a key interval of this length, as asked (before the
    /// floor of [`Discretization::steps_in`]).
    pub fn steps_for(self, length: f64) -> usize {
        match self {
            Discretization::StepsPerInterval(s) => s,
            // `as` saturates, so an absurd ratio becomes usize::MAX, not UB.
            Discretization::MaxStep(h) => ((length / h).ceil() as usize).max(1),
            // The first grid; the solver picks the finer ones.
            Discretization::Accuracy(_) => ACCURACY_FIRST_STEPS,
        }
    }
}

/// How the fit of approximated keys counts a key's deviation `d` (the RMS
/// feature-point distance, `d^2 = d^2(X(t), P) / m`).
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub enum Loss {
    /// `rho m d^2`: the seed's approximation.
    #[default]
    LeastSquares,
    /// `rho m d^2` for `d <= scale`, `rho m (2 scale d - scale^2)` beyond:
    /// quadratic near the motion, linear (so an outlier pulls with a bounded
    /// force) beyond `scale` (length units). Solved by iteratively
    /// reweighted least squares (`robust.rs`).
    Huber { scale: f64 },
}

#[derive(Clone, Debug)]
pub struct Problem {
    pub body: Body,
    pub keys: Vec<Key>,
    pub energy: EnergyWeights,
    pub closure: Closure,
    pub discretization: Discretization,
    /// The node count above which the problem is refused rather than solved.
    pub max_nodes: usize,
    /// How the approximated keys' fit counts their deviations.
    pub loss: Loss,
    /// What the body's feature points must keep clear of at every node
    /// (empty: nothing; the solve is then exactly the unconstrained one).
    pub obstacles: Obstacles,
    /// A factor on the steps of each anchor interval (empty, or missing
    /// entries: 1): where the check of the samples' clearance refined the
    /// grid (`Obstacles::refine`).
    pub refinement: Vec<usize>,
}

/// Default cap on the number of nodes.
pub const DEFAULT_MAX_NODES: usize = 1_000_000;

/// The most grid steps an E2 problem may have between interpolated keys.
/// The E2 matrix's condition number grows like the fourth power of this run
/// and passes 1/eps at about 10^5, so the solver never forms it: it factors
/// its square root, whose condition number grows like the square (see
/// `linalg/square_root.rs`). Verified up to here: Newton converges quadratically to
/// the tolerance (benches/solver.rs at 10^6 nodes: 142 857 steps per open
/// interval, 200 000 per closed one; and a closed motion with strong
/// curvature next to a run through a weakly pinned key, 90 000 steps in
/// that run); beyond it, untested.
pub const MAX_FREE_RUN: usize = 200_000;

/// The most grid steps an E3 problem may have between interpolated keys
/// (beyond `linalg::FORMED_E3_RUN` its matrices are factored from their
/// square root, accurate to about `eps N^3`).
///
/// What limits it now is the gradient, not the solve: E3's half gradient
/// is a sixth difference, formed from differences but rounded relative to
/// terms that grow like `h^-5` (an estimate, not measured), and the Newton
/// steps it drives stall at a floor that grows with the run, reaching the
/// step tolerance (1e-10 radians). Measured on open three-key E3 jobs of the gripper
/// (`random_keys(Rng(seed), 3, 2.0)` of tests/motion_support, 2026-12-15):
/// Newton reaches its tolerance in 3 iterations at 1024 steps per interval
/// (seeds 5 to 8: 3, 2, 3, 2), in 4, 1, 9 and 4 at 2048, in 5 at 1536 and
/// 12 at 3000 (seed 5), its steps stalling between 1e-10 and 6e-10
/// radians; at 2500 it took 73 and at 4096 it did not reach the tolerance
/// in 100 (steps stalled at 3e-10 to 1e-9), though the motion was as
/// balanced (relative imbalance 1e-11). Closed three-key jobs converged in
/// 3 iterations up to 4096, the limit is the open one's.
pub const MAX_E3_RUN: usize = 2048;

/// The same limit for an E3 problem whose matrices are always formed and
/// Cholesky-factored: a job with obstacles (whose KKT matrix is formed). The formed E3 matrix's entries reach `h^-5` while its
/// smallest eigenvalues are of order `h`: its condition number grows like
/// the sixth power of the run (E2's like the fourth), so a solve's relative
/// error grows like `eps N^6`. See `linalg::FORMED_E3_RUN` for the measure.
pub const MAX_FORMED_E3_RUN: usize = super::linalg::FORMED_E3_RUN;

/// Why a problem is not well posed; `key` indices refer to `Problem::keys`.
#[derive(Clone, Debug, PartialEq, thiserror::Error)]
pub enum ProblemError {
    #[error("at least two keys are needed, got {count}")]
    TooFewKeys { count: usize },
    #[error("time must be finite")]
    TimeNotFinite { key: usize },
    #[error("times must strictly increase: key {key} is not later than key {}", key - 1)]
    TimesNotIncreasing { key: usize },
    #[error("weight must be positive and finite (leave it out to interpolate the key)")]
    KeyWeight { key: usize },
    #[error("translation must be finite")]
    TranslationNotFinite { key: usize },
    #[error("velocity and angular_velocity must be finite")]
    TwistNotFinite { key: usize },
    #[error(
        "an approximated key (one with a weight) cannot prescribe a velocity: the motion does not pass through it"
    )]
    TwistOnApproximated { key: usize },
    #[error(
        "a prescribed velocity needs e2 > 0 or e3 > 0: the pure E1 motion is a free motion between keys, which the poses alone determine"
    )]
    TwistWithoutE2 { key: usize },
    #[error(
        "a prescribed acceleration needs e3 > 0: without E3 the minimizer cannot honour it smoothly (E2 motions are only C1 at a key with a velocity)"
    )]
    AccelerationWithoutE3 { key: usize },
    #[error("acceleration and angular_acceleration must be finite")]
    AccelerationNotFinite { key: usize },
    #[error(
        "a prescribed velocity needs at least two grid steps on each side of its key (three with e3 > 0), and an interval next to it has fewer: ask for more steps"
    )]
    TwistNeedsSteps { key: usize },
    #[error("the huber loss's scale must be a positive, finite length")]
    LossScale,
    #[error("energy weights must be finite and non-negative")]
    EnergyWeight,
    #[error("energy weights e3, e2 and e1 must not all be zero")]
    EnergyZero,
    #[error(
        "a pure E3 motion needs at least three conditions to be unique (interpolated or approximated keys, prescribed velocities and accelerations): quadratic motions have no jerk; add keys, or e2 or e1"
    )]
    E3Underdetermined,
    #[error("period {period} must be finite and longer than the keys' time span {span}")]
    Period { period: f64, span: f64 },
    #[error("steps per interval must be at least 1")]
    Steps,
    #[error("max_step must be positive and finite")]
    MaxStep,
    #[error("accuracy must be a relative accuracy between 1e-14 and 1 (1e-6 asks for six digits)")]
    Accuracy,
    #[error("the grid would have {nodes} nodes, more than the limit of {max}")]
    TooManyNodes { nodes: usize, max: usize },
    #[error("a closed motion needs at least {min} nodes, the grid has {nodes}: use more steps")]
    TooFewNodes { nodes: usize, min: usize },
    #[error(
        "{run} grid steps between interpolated keys is finer than the E2 solver is verified for \
         in double precision: at most {max}; use fewer steps or more interpolated keys"
    )]
    TooFine { run: usize, max: usize },
    #[error(
        "{run} grid steps between interpolated keys is finer than the E3 solver is verified for \
         in double precision: at most {max}; use fewer steps or more interpolated keys"
    )]
    TooFineE3 { run: usize, max: usize },
    #[error("at most {max} obstacles, got {count}")]
    TooManyObstacles { count: usize, max: usize },
    #[error("an obstacle's numbers must be finite")]
    ObstacleNotFinite { obstacle: usize },
    #[error("a sphere's radius must be positive")]
    ObstacleRadius { obstacle: usize },
    #[error("a box's half extents must all be positive")]
    ObstacleHalfExtents { obstacle: usize },
    #[error("a half-space's normal must not be zero")]
    ObstacleNormal { obstacle: usize },
    #[error("there are {count} radii for {points} feature points: give one per point")]
    RadiiLength { count: usize, points: usize },
    #[error("a feature point's radius must be finite and non-negative")]
    PointRadius { point: usize },
    #[error(
        "the key pose collides: feature point {point}'s ball penetrates obstacle {obstacle} by {depth} (length units)"
    )]
    KeyCollides {
        key: usize,
        obstacle: usize,
        point: usize,
        depth: f64,
    },
    #[error(
        "{run} grid steps between interpolated keys is finer than the obstacle solver takes \
         (at most {max}: its Newton matrix is formed, see the README's limits); use fewer steps"
    )]
    ObstaclesTooFine { run: usize, max: usize },
    #[error(
        "{count} clearance constraints (free nodes x feature points x obstacles), more than \
         the limit of {max}: use fewer nodes, points or obstacles"
    )]
    TooManyConstraints { count: usize, max: usize },
    /// Found while solving, not by [`Problem::check`]: the energies of this
    /// combination of lengths, masses and times overflow double precision.
    #[error(
        "the job's energies overflow double precision at this scale: rescale its units of length, mass or time"
    )]
    OutOfRange,
    /// Found while solving: the barycenter path's linear system, positive
    /// definite in exact arithmetic, does not factor in double precision,
    /// formed or from its square root. Seen where approximated keys lie
    /// 1e-10 of the time span apart (`later`, the later of the closest
    /// pair, with their spacing's `ratio` to the span).
    #[error(
        "the barycenter path's linear system does not factor in double precision: keys \
         {earlier} and {later}, the closest pair, lie {ratio:e} of the motion's time span \
         apart; space them further apart, or interpolate one of them"
    )]
    Unfactorable {
        earlier: usize,
        later: usize,
        ratio: f64,
    },
}

impl Problem {
    /// The fewest nodes of a closed grid: below this, the E2 stencil
    /// `k-2..k+2` would wrap onto itself.
    pub const MIN_CLOSED_NODES: usize = 5;

    /// The same for E3, whose stencil is `k-3..k+3`.
    pub const MIN_CLOSED_NODES_E3: usize = 7;

    /// The fewest nodes of this problem's closed grid.
    pub fn min_closed_nodes(&self) -> usize {
        if self.energy.e3 > 0.0 {
            Problem::MIN_CLOSED_NODES_E3
        } else {
            Problem::MIN_CLOSED_NODES
        }
    }

    /// Whether key `i` is a node of every grid of this problem: an
    /// interpolated key is; so are the first key and an open motion's last
    /// (the span's ends); and every key unless the grid is set by
    /// `max_step`, whose grid is the step's alone, its approximated keys
    /// falling between nodes wherever their times are (issue: dense
    /// streams, 10^5 keys fitted on 2 10^4 nodes). A step count per key
    /// interval and the accuracy mode's halvings are counted per interval
    /// between keys, so there every key is a node.
    pub(super) fn is_anchor(&self, i: usize) -> bool {
        !matches!(self.discretization, Discretization::MaxStep(_))
            || self.keys[i].weight.is_none()
            || i == 0
            || (i + 1 == self.keys.len() && !self.is_closed())
    }

    /// The indices of the keys that are nodes ([`Problem::is_anchor`]), ascending.
    pub(super) fn anchors(&self) -> Vec<usize> {
        (0..self.keys.len())
            .filter(|&i| self.is_anchor(i))
            .collect()
    }

    /// The anchor intervals' lengths: between consecutive anchors (keys
    /// that are nodes), plus the seam back to the first for a closed motion.
    /// Every such interval is split into equal steps.
    pub(super) fn intervals(&self) -> impl Iterator<Item = f64> + '_ {
        let times: Vec<f64> = self.anchors().iter().map(|&i| self.keys[i].time).collect();
        let seam = match self.closure {
            Closure::Open => None,
            Closure::Closed { period } => Some(times[0] + period - times[times.len() - 1]),
        };
        let inner: Vec<f64> = times.windows(2).map(|w| w[1] - w[0]).collect();
        inner.into_iter().chain(seam)
    }

    /// The steps of each anchor interval ([`Problem::intervals`]): the
    /// discretization's, times the interval's refinement, but never shorter
    /// than [`MIN_STEP_FRACTION`] of the time span ([`resolvable_steps`]).
    pub(super) fn interval_steps(&self) -> Vec<usize> {
        let span = self.time_span();
        self.intervals()
            .enumerate()
            .map(|(i, l)| {
                let factor = self.refinement.get(i).copied().unwrap_or(1);
                self.discretization.steps_in(l, span, factor)
            })
            .collect()
    }

    /// The longest node step over the shortest (1 on an even grid).
    pub(super) fn step_ratio(&self) -> f64 {
        let steps: Vec<f64> = self
            .intervals()
            .zip(self.interval_steps())
            .map(|(length, steps)| length / steps as f64)
            .collect();
        let longest = steps.iter().copied().fold(0.0, f64::max);
        let shortest = steps.iter().copied().fold(f64::INFINITY, f64::min);
        if longest > 0.0 && shortest > 0.0 {
            longest / shortest
        } else {
            1.0
        }
    }

    /// The motion's time span: the period of a closed motion, else from the
    /// first key to the last.
    pub fn time_span(&self) -> f64 {
        match self.closure {
            Closure::Closed { period } => period,
            Closure::Open => self.keys[self.keys.len() - 1].time - self.keys[0].time,
        }
    }

    /// The node count of a checked problem, without building the grid.
    pub fn count_nodes(&self) -> usize {
        let steps = self
            .interval_steps()
            .into_iter()
            .fold(0usize, usize::saturating_add);
        if self.is_closed() {
            steps
        } else {
            steps.saturating_add(1)
        }
    }

    /// The most nodes any grid of the solve may have: the job's grid, or in
    /// the accuracy mode the finest grid its halvings can reach under the
    /// node cap (what memory and answer bounds must be sized for).
    pub fn max_grid_nodes(&self) -> usize {
        let Discretization::Accuracy(_) = self.discretization else {
            // The check between nodes may refine up to a bound (obstacles.rs).
            let nodes = self.count_nodes();
            return match self.obstacles.refine {
                Some(_) => nodes
                    .saturating_mul(REFINED_NODES)
                    .min(self.max_nodes)
                    .max(nodes),
                None => nodes,
            };
        };
        // Every grid of the accuracy mode has the same steps in each interval.
        let intervals = self.intervals().count();
        let ends = usize::from(!self.is_closed());
        let nodes = |steps: usize| intervals.saturating_mul(steps).saturating_add(ends);
        let mut steps = ACCURACY_FIRST_STEPS;
        while steps < usize::MAX / 2 && nodes(2 * steps) <= self.max_nodes {
            steps *= 2;
        }
        nodes(steps)
    }

    /// The most steps in one key interval.
    pub fn max_interval_steps(&self) -> usize {
        self.interval_steps().into_iter().max().unwrap_or(0)
    }

    /// The most steps between two interpolated keys (across approximated
    /// ones), wrapping around a closed grid.
    pub fn longest_free_run(&self) -> usize {
        let steps = self.interval_steps();
        let anchors = self.anchors();
        let pinned = |i: usize| self.keys[anchors[i % anchors.len()]].weight.is_none();
        if !(0..anchors.len()).any(pinned) {
            return steps.iter().fold(0, |a, &b| a.saturating_add(b));
        }
        // Interval i runs from anchor i to anchor i + 1 (the seam back to anchor 0 when closed).
        let laps = if self.is_closed() { 2 } else { 1 };
        let (mut longest, mut run) = (0usize, 0usize);
        for i in 0..steps.len() * laps {
            if pinned(i) {
                run = 0;
            }
            run = run.saturating_add(steps[i % steps.len()]);
            longest = longest.max(run);
        }
        longest
    }

    /// The longest run between interpolated keys an E3 job may have: its
    /// matrices are factored from their square root beyond the formed
    /// matrix's reach ([`MAX_E3_RUN`]), unless obstacles need the formed
    /// matrix ([`MAX_FORMED_E3_RUN`]).
    pub fn max_e3_run(&self) -> usize {
        if !self.obstacles.is_empty() {
            MAX_FORMED_E3_RUN
        } else {
            MAX_E3_RUN
        }
    }

    /// All reasons why this problem is not well posed (empty when it is).
    /// The body was checked when it was built.
    pub fn check(&self) -> Vec<ProblemError> {
        let mut errors = Vec::new();
        if self.keys.len() < 2 {
            errors.push(ProblemError::TooFewKeys {
                count: self.keys.len(),
            });
        }
        for (i, key) in self.keys.iter().enumerate() {
            if !key.time.is_finite() {
                errors.push(ProblemError::TimeNotFinite { key: i });
            } else if i > 0
                && self.keys[i - 1].time.is_finite()
                && key.time <= self.keys[i - 1].time
            {
                errors.push(ProblemError::TimesNotIncreasing { key: i });
            }
            if key.weight.is_some_and(|w| !(w.is_finite() && w > 0.0)) {
                errors.push(ProblemError::KeyWeight { key: i });
            }
            if !key.pose.translation.iter().all(|c| c.is_finite()) {
                errors.push(ProblemError::TranslationNotFinite { key: i });
            }
            if let Some(twist) = key.twist {
                let finite = twist.velocity.iter().chain(&twist.angular_velocity);
                if !finite.into_iter().all(|c| c.is_finite()) {
                    errors.push(ProblemError::TwistNotFinite { key: i });
                } else if key.weight.is_some() {
                    errors.push(ProblemError::TwistOnApproximated { key: i });
                } else if self.energy.e2 == 0.0 && self.energy.e3 == 0.0 {
                    errors.push(ProblemError::TwistWithoutE2 { key: i });
                } else if let Some(a) = twist.acceleration {
                    if !a.linear.iter().chain(&a.angular).all(|c| c.is_finite()) {
                        errors.push(ProblemError::AccelerationNotFinite { key: i });
                    } else if self.energy.e3 == 0.0 {
                        errors.push(ProblemError::AccelerationWithoutE3 { key: i });
                    }
                }
            }
        }
        if let Loss::Huber { scale } = self.loss
            && !(scale.is_finite() && scale > 0.0)
        {
            errors.push(ProblemError::LossScale);
        }
        let EnergyWeights { e3, e2, e1 } = self.energy;
        let valid = |w: f64| w.is_finite() && w >= 0.0;
        if !(valid(e3) && valid(e2) && valid(e1)) {
            errors.push(ProblemError::EnergyWeight);
        } else if e3 == 0.0 && e2 == 0.0 && e1 == 0.0 {
            errors.push(ProblemError::EnergyZero);
        } else if e2 == 0.0 && e1 == 0.0 && !self.is_closed() && self.conditions() < 3 {
            // E3's null space on an open grid is the quadratics (a closed
            // grid's, the constants, which one key fixes).
            errors.push(ProblemError::E3Underdetermined);
        }
        match self.discretization {
            Discretization::StepsPerInterval(0) => errors.push(ProblemError::Steps),
            Discretization::MaxStep(h) if !(h.is_finite() && h > 0.0) => {
                errors.push(ProblemError::MaxStep)
            }
            Discretization::Accuracy(a) if !(1e-14..1.0).contains(&a) => {
                errors.push(ProblemError::Accuracy)
            }
            _ => {}
        }
        self.check_obstacles(&mut errors);
        let times_ok = errors.iter().all(|e| {
            !matches!(
                e,
                ProblemError::TooFewKeys { .. }
                    | ProblemError::TimeNotFinite { .. }
                    | ProblemError::TimesNotIncreasing { .. }
            )
        });
        if let (true, Closure::Closed { period }) = (times_ok, self.closure) {
            let span = self.keys[self.keys.len() - 1].time - self.keys[0].time;
            if !(period.is_finite() && period > span) {
                errors.push(ProblemError::Period { period, span });
            }
        }
        if errors.is_empty() {
            let nodes = self.count_nodes();
            if nodes > self.max_nodes {
                errors.push(ProblemError::TooManyNodes {
                    nodes,
                    max: self.max_nodes,
                });
            } else if matches!(self.closure, Closure::Closed { .. })
                && nodes < self.min_closed_nodes()
            {
                errors.push(ProblemError::TooFewNodes {
                    nodes,
                    min: self.min_closed_nodes(),
                });
            } else if let Some(key) = self.twist_next_to_one_step() {
                errors.push(ProblemError::TwistNeedsSteps { key });
            } else if self.energy.e3 > 0.0 && self.longest_free_run() > self.max_e3_run() {
                errors.push(ProblemError::TooFineE3 {
                    run: self.longest_free_run(),
                    max: self.max_e3_run(),
                });
            } else if !self.obstacles.is_empty() && self.longest_free_run() > FORMED_RUN {
                errors.push(ProblemError::ObstaclesTooFine {
                    run: self.longest_free_run(),
                    max: FORMED_RUN,
                });
            } else if !self.obstacles.is_empty() && self.constraint_count() > MAX_CONSTRAINTS {
                errors.push(ProblemError::TooManyConstraints {
                    count: self.constraint_count(),
                    max: MAX_CONSTRAINTS,
                });
            } else if self.energy.e2 > 0.0 {
                let run = self.longest_free_run();
                if run > MAX_FREE_RUN {
                    errors.push(ProblemError::TooFine {
                        run,
                        max: MAX_FREE_RUN,
                    });
                }
            }
        }
        errors
    }

    /// The conditions the keys put on a motion: one per key, and one per
    /// prescribed derivative (velocity, acceleration).
    fn conditions(&self) -> usize {
        self.keys
            .iter()
            .map(|k| match k.twist {
                None => 1,
                Some(Twist {
                    acceleration: None, ..
                }) => 2,
                Some(_) => 3,
            })
            .sum()
    }

    /// The clearance constraints of the largest grid: nodes x points x
    /// obstacles (an upper bound: the interpolated keys' nodes are fixed).
    pub fn constraint_count(&self) -> usize {
        self.max_grid_nodes()
            .saturating_mul(self.body.feature_points().len())
            .saturating_mul(self.obstacles.shapes.len())
    }

    /// The obstacles' own checks, and every interpolated key's clearance
    /// (an approximated key may lie inside: the motion need not pass
    /// through it).
    fn check_obstacles(&self, errors: &mut Vec<ProblemError>) {
        let obstacles = &self.obstacles;
        if obstacles.shapes.len() > MAX_OBSTACLES {
            errors.push(ProblemError::TooManyObstacles {
                count: obstacles.shapes.len(),
                max: MAX_OBSTACLES,
            });
            return;
        }
        let finite = |v: &Vector3<f64>| v.iter().all(|c| c.is_finite());
        let mut shapes_ok = true;
        for (i, obstacle) in obstacles.shapes.iter().enumerate() {
            let error = match obstacle {
                Obstacle::Sphere { center, radius } => {
                    if !(finite(center) && radius.is_finite()) {
                        Some(ProblemError::ObstacleNotFinite { obstacle: i })
                    } else if *radius <= 0.0 {
                        Some(ProblemError::ObstacleRadius { obstacle: i })
                    } else {
                        None
                    }
                }
                Obstacle::Box {
                    center,
                    half_extents,
                    rotation,
                } => {
                    let q = rotation.coords;
                    if !(finite(center) && finite(half_extents) && q.iter().all(|c| c.is_finite()))
                    {
                        Some(ProblemError::ObstacleNotFinite { obstacle: i })
                    } else if half_extents.iter().any(|h| *h <= 0.0) {
                        Some(ProblemError::ObstacleHalfExtents { obstacle: i })
                    } else {
                        None
                    }
                }
                Obstacle::HalfSpace { point, normal } => {
                    if !(finite(point) && finite(normal) && normal.norm().is_finite()) {
                        Some(ProblemError::ObstacleNotFinite { obstacle: i })
                    } else if normal.norm() == 0.0 {
                        Some(ProblemError::ObstacleNormal { obstacle: i })
                    } else {
                        None
                    }
                }
            };
            if let Some(error) = error {
                shapes_ok = false;
                errors.push(error);
            }
        }
        let points = self.body.feature_points().len();
        let mut radii_ok = true;
        if !obstacles.radii.is_empty() && obstacles.radii.len() != points {
            radii_ok = false;
            errors.push(ProblemError::RadiiLength {
                count: obstacles.radii.len(),
                points,
            });
        }
        for (j, r) in obstacles.radii.iter().enumerate() {
            if !(r.is_finite() && *r >= 0.0) {
                radii_ok = false;
                errors.push(ProblemError::PointRadius { point: j });
            }
        }
        if !(shapes_ok && radii_ok) || obstacles.is_empty() {
            return;
        }
        let body_points: Vec<Vector3<f64>> =
            self.body.feature_points().iter().map(|(p, _)| *p).collect();
        for (k, key) in self.keys.iter().enumerate() {
            if key.weight.is_some() || !key.pose.translation.iter().all(|c| c.is_finite()) {
                continue;
            }
            // The deepest penetration of each obstacle, one error per obstacle.
            let mut deepest: Vec<Option<(usize, f64)>> = vec![None; obstacles.shapes.len()];
            for contact in obstacles.penetrations(&body_points, &key.pose) {
                let slot = &mut deepest[contact.obstacle];
                if slot.is_none_or(|(_, c)| contact.clearance < c) {
                    *slot = Some((contact.point, contact.clearance));
                }
            }
            for (o, found) in deepest.iter().enumerate() {
                if let Some((point, clearance)) = found {
                    errors.push(ProblemError::KeyCollides {
                        key: k,
                        obstacle: o,
                        point: *point,
                        depth: -clearance,
                    });
                }
            }
        }
    }

    pub fn is_closed(&self) -> bool {
        matches!(self.closure, Closure::Closed { .. })
    }

    /// The first key with a twist that an interval of one step joins to
    /// another interpolated key: the twist is imposed through the node next
    /// to its own (`terms/clamp.rs`), which must then be free. With E3, the
    /// first key with a twist next to an interval of fewer than three steps:
    /// its state fixes the next node and puts a spring on the one after
    /// (`terms/clamp.rs`), neither of which may be another key's.
    fn twist_next_to_one_step(&self) -> Option<usize> {
        let steps = self.interval_steps();
        // (Keys with a twist are interpolated, so anchors.)
        let anchors = self.anchors();
        let n = anchors.len();
        let pinned = |a: usize| self.keys[anchors[a % n]].weight.is_none();
        let jerk = self.energy.e3 > 0.0;
        let short = |s: usize, other: usize| if jerk { s < 3 } else { s == 1 && pinned(other) };
        (0..n).map(|a| (a, anchors[a])).find_map(|(a, i)| {
            let twisted = self.keys[i].twist.is_some() && {
                // Interval a follows anchor a, interval a - 1 precedes it.
                let after = steps.get(a).is_some_and(|&s| short(s, a + 1));
                let before_index = if a > 0 {
                    Some(a - 1)
                } else if self.is_closed() {
                    Some(steps.len() - 1)
                } else {
                    None
                };
                let before = before_index.is_some_and(|b| short(steps[b], b));
                after || before
            };
            twisted.then_some(i)
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::Vector3;

    fn problem(weights: &[Option<f64>], steps: usize, closure: Closure) -> Problem {
        let body = Body::from_points(&[Vector3::x(), Vector3::y(), -Vector3::x()], None).unwrap();
        let keys = weights
            .iter()
            .enumerate()
            .map(|(i, &weight)| Key {
                time: i as f64,
                pose: Pose::identity(),
                weight,
                twist: None,
            })
            .collect();
        Problem {
            body,
            keys,
            energy: EnergyWeights::default(),
            closure,
            discretization: Discretization::StepsPerInterval(steps),
            max_nodes: DEFAULT_MAX_NODES,
            loss: Loss::LeastSquares,
            obstacles: Obstacles::default(),
            refinement: Vec::new(),
        }
    }

    #[test]
    fn no_step_is_shorter_than_the_floor() {
        let mut close = problem(&[None, None, None, None], 32, Closure::Open);
        close.keys[2].time = 1.0 + 1e-9;
        close.keys[3].time = 3.0;
        // Keys 1e-9 apart: one step; the others keep the 32 asked.
        assert_eq!(close.interval_steps(), vec![32, 1, 32]);
        let span = 3.0;
        let floor = MIN_STEP_FRACTION * span;
        // 1e-5 apart: as many steps as the floor allows, each no shorter.
        close.keys[2].time = 1.0 + 1e-5;
        let held = close.interval_steps()[1];
        assert_eq!(held, (1e-5 / floor).floor() as usize);
        assert!(1e-5 / held as f64 >= floor && 1e-5 / ((held + 1) as f64) < floor);
        assert!(held < 32);
        // An even grid at the node cap is left alone.
        let even = problem(&[None; 8], 142_857, Closure::Open);
        assert_eq!(even.count_nodes(), 1_000_000);
        let closed = problem(&[None; 5], 200_000, Closure::Closed { period: 5.0 });
        assert_eq!(closed.count_nodes(), 1_000_000);
        // The accuracy mode's and max_step's grids are held the same way.
        close.keys[2].time = 1.0 + 1e-9;
        close.discretization = Discretization::MaxStep(1e-10);
        assert_eq!(close.interval_steps()[1], 1);
        close.discretization = Discretization::Accuracy(1e-6);
        assert_eq!(close.interval_steps(), vec![4, 1, 4]);
    }

    #[test]
    fn too_fine_counts_steps_between_interpolated_keys() {
        let fine = |weights: &[Option<f64>], steps, closure| {
            problem(weights, steps, closure)
                .check()
                .iter()
                .find_map(|e| match e {
                    ProblemError::TooFine { run, max } => Some((*run, *max)),
                    _ => None,
                })
        };
        let open = Closure::Open;
        assert_eq!(fine(&[None, None, None], 120_000, open), None);
        assert_eq!(
            fine(&[None, Some(1.0), None], 120_000, open),
            Some((240_000, MAX_FREE_RUN))
        );
        assert_eq!(fine(&[None, Some(1.0), None], 100_000, open), None);
        // Closed: the seam joins the last interval to the first.
        let closed = Closure::Closed { period: 3.0 };
        assert_eq!(
            fine(&[None, Some(1.0), Some(1.0)], 120_000, closed),
            Some((360_000, MAX_FREE_RUN))
        );
        assert_eq!(fine(&[None, Some(1.0), Some(1.0)], 60_000, closed), None);
        // Without an interpolated key the whole loop is one run (solved
        // pinned at a node, `linalg::free_loop`).
        assert_eq!(
            fine(&[Some(1.0), Some(1.0), Some(1.0)], 80_000, closed),
            Some((240_000, MAX_FREE_RUN))
        );
        assert_eq!(
            fine(&[Some(1.0), Some(1.0), Some(1.0)], 60_000, closed),
            None
        );
        // The accuracy mode's grids halve up to the node cap.
        let mut accurate = problem(&[None, None, None], 4, Closure::Open);
        accurate.discretization = Discretization::Accuracy(1e-6);
        accurate.max_nodes = 1_000;
        // Two intervals: 4, 8, ... 256 steps (513 nodes; 1025 would pass the cap).
        assert_eq!(accurate.max_grid_nodes(), 513);
        let mut e1 = problem(&[None, Some(1.0), None], 120_000, Closure::Open);
        e1.energy = EnergyWeights {
            e3: 0.0,
            e2: 0.0,
            e1: 1.0,
        };
        assert!(e1.check().is_empty(), "E1 alone is well conditioned");
    }
}
