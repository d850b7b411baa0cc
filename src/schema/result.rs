//! The result document, built from a [`motion::Solution`], in the units and
//! conventions of the [schema](super). Consecutive quaternions of `samples`,
//! and of `nodes`, lie in the same hemisphere, so that animation tools
//! interpolate between them the short way. So the last sample of a closed
//! motion may be `-q` where the first key is `q`: the same rotation.
//!
//! Every number of a result is finite: one that is not makes the run fail
//! (JSON has no infinity or NaN; serde would write `null`).

use nalgebra::{UnitQuaternion, Vector3};
use serde::{Deserialize, Serialize};

use super::job::OutputSpec;
use super::{FieldError, ProblemDetails};
use crate::motion::{self, Pose, Reason};

/// The solved motion, as the CLI prints it and the service returns it.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct MotionResult {
    /// The motion at the requested sample times, in that order.
    pub samples: Vec<SampleOut>,
    pub energy: EnergyOut,
    /// One entry per key in time order: the job's keys, and with a
    /// `key_stream` its lines, merged by time.
    pub keys: Vec<KeyOut>,
    pub convergence: ConvergenceOut,
    pub discretization: DiscretizationOut,
    /// The robust fit's report: present only for a job with
    /// `fit.loss: "huber"`.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub fit: Option<FitOut>,
    /// The clearance report: present only for a job with `obstacles`.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub clearance: Option<ClearanceOut>,
    /// Each sample's smallest clearance, in the samples' order; only when
    /// `output.sample_clearance` is true.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub sample_clearance: Option<Vec<ContactOut>>,
    /// The node poses of the grid (one period, without repeating the first
    /// node, for a closed motion); only when `output.nodes` is true.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub nodes: Option<Vec<NodeOut>>,
    /// `feature_paths[j][i]`: where feature point `j` is (world coordinates)
    /// at sample time `i`; only when `output.feature_paths` is true. A body
    /// given as a mass distribution has the six equivalent points of seed eq. (5).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub feature_paths: Option<Vec<Vec<[f64; 3]>>>,
    /// What was changed in the job or looks like a mistake in it, each at
    /// its pointer into the job: a rounded quaternion normalized, a matrix
    /// replaced by the nearest rotation, an angle beyond a full turn. Always
    /// present, empty when the job was taken as written.
    #[serde(default)]
    pub warnings: Vec<FieldError>,
}

/// How close the motion comes to the obstacles (length units: the
/// clearance is the signed distance of a feature point's ball, its center's
/// distance minus its radius, negative inside).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct ClearanceOut {
    /// The smallest clearance over the nodes, at node time `time`, of
    /// feature point `point` (index into the body's points) from obstacle
    /// `obstacle` (index into `obstacles`). Active constraints hold at 0 to
    /// rounding.
    pub minimum: f64,
    pub time: f64,
    pub point: usize,
    pub obstacle: usize,
    /// How far the motion between nodes dips below its nodes' clearance,
    /// measured at the middle of every node interval (0 if it does not):
    /// it shrinks like the square of the step.
    pub between_nodes: f64,
    /// Constraints (node, point, obstacle) held at equality.
    pub active_constraints: usize,
    /// The largest and smallest multiplier of an active constraint
    /// (objective per length; >= 0 at a KKT point, 0 with none active).
    pub max_multiplier: f64,
    pub min_multiplier: f64,
    /// The Lagrangian's gradient norm relative to the objective's gradient
    /// and the constraint forces: about 1e-12 or less at a KKT point.
    pub kkt_residual: f64,
    /// False when the motion could not be pushed clear of every obstacle
    /// (then `convergence.reason` is `"infeasible"`).
    pub feasible: bool,
    /// Rounds of refinement where the motion dipped into an obstacle deeper
    /// than `solver.refine_collisions` at a sample time.
    pub refinements: usize,
    /// With `solver.refine_collisions`, the smallest clearance at the
    /// sample times after the last round.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub sample_minimum: Option<f64>,
}

/// The smallest clearance at one time, and where.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct ContactOut {
    pub time: f64,
    pub clearance: f64,
    pub point: usize,
    pub obstacle: usize,
}

/// A unit quaternion; `w` is the scalar part.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct QuaternionOut {
    pub w: f64,
    pub x: f64,
    pub y: f64,
    pub z: f64,
}

impl From<&UnitQuaternion<f64>> for QuaternionOut {
    fn from(q: &UnitQuaternion<f64>) -> Self {
        let v = q.vector();
        QuaternionOut {
            w: q.scalar(),
            x: v[0],
            y: v[1],
            z: v[2],
        }
    }
}

/// The motion at one time.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct SampleOut {
    pub time: f64,
    pub rotation: QuaternionOut,
    pub translation: [f64; 3],
    /// Velocity of the body frame's origin (world frame).
    pub velocity: [f64; 3],
    /// Angular velocity in the fixed (world) frame, radians per time unit.
    pub angular_velocity: [f64; 3],
    /// Acceleration of the body frame's origin (world frame).
    pub acceleration: [f64; 3],
    /// Angular acceleration in the fixed (world) frame: the time derivative
    /// of `angular_velocity`, radians per time unit squared.
    pub angular_acceleration: [f64; 3],
}

/// The pose at one grid node.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct NodeOut {
    pub time: f64,
    pub rotation: QuaternionOut,
    pub translation: [f64; 3],
}

/// The discrete energies of the node poses (issue 2's formulas), so that
/// anyone can recompute them from `nodes`.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct EnergyOut {
    /// `e3 * E3 + e2 * E2 + e1 * E1 + fit`.
    pub objective: f64,
    pub e1: f64,
    pub e2: f64,
    /// The barycenter path's part of E2 (mass times the squared differences).
    pub e2_barycentric: f64,
    /// The rotations' part of E2 (the second-moment-weighted differences).
    pub e2_rotational: f64,
    /// E3 (the third differences; 0 for a job without E3) and its parts.
    pub e3: f64,
    pub e3_barycentric: f64,
    pub e3_rotational: f64,
    /// `sum rho_i d^2(X(t_i), P_i)` over the approximated keys.
    pub fit: f64,
}

#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct KeyOut {
    pub time: f64,
    /// RMS distance of the feature points from where the key puts them
    /// (length units; 0 up to rounding for an interpolated key).
    pub deviation: f64,
}

/// Why the Newton iteration stopped.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum ReasonOut {
    /// A full Newton step rotated no node by more than the tolerance.
    Tolerance,
    MaxIterations,
    TimeLimit,
    Cancelled,
    /// Obstacles: the motion could not be pushed clear of every obstacle.
    Infeasible,
}

impl From<Reason> for ReasonOut {
    fn from(reason: Reason) -> Self {
        match reason {
            Reason::Tolerance => ReasonOut::Tolerance,
            Reason::MaxIterations => ReasonOut::MaxIterations,
            Reason::TimeLimit => ReasonOut::TimeLimit,
            Reason::Cancelled => ReasonOut::Cancelled,
            Reason::Infeasible => ReasonOut::Infeasible,
        }
    }
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct ConvergenceOut {
    pub converged: bool,
    pub reason: ReasonOut,
    /// Newton iterations on the job's own grid (those `history` lists).
    pub iterations: usize,
    /// Newton iterations spent first on coarser grids, whose solution
    /// started the job's own grid: the grid of half the steps (the error
    /// estimate's), grid sequencing below it, and in the accuracy mode every
    /// grid before the finest.
    pub coarse_iterations: usize,
    /// Norm of the objective's Riemannian gradient.
    pub gradient_norm: f64,
    /// Seed, Theorems 1 and 3: the largest imbalance of the force system at a
    /// free node, a moment per unit time in the job's units; zero at an
    /// exact optimum.
    pub max_imbalance: f64,
    /// The largest, over the free nodes, net moment of the force system
    /// divided by the sum of the magnitudes of the moments that net out
    /// there: dimensionless, the same in any units; at rounding level
    /// (at most 1e-9) for a converged job, except where neighboring nodes
    /// differ by less than about 1e-7 rad (README, known limits).
    pub relative_imbalance: f64,
    /// The largest `|R^T R - 1|` over the node rotations.
    pub constraint_violation: f64,
    /// Wall-clock time of the solve, in milliseconds.
    pub solve_ms: f64,
    pub history: Vec<HistoryOut>,
}

#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct HistoryOut {
    pub iteration: usize,
    pub objective: f64,
    pub gradient_norm: f64,
    /// The largest node rotation (radians) of the step that led here.
    pub step: f64,
}

#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct DiscretizationOut {
    /// The number of grid nodes (one period's worth for a closed motion).
    pub nodes: usize,
    /// The distance from the continuous minimizer, estimated from the grid
    /// of half the steps; absent where no second grid can be had, or the run
    /// was stopped (cancelled, timed out) before it was.
    #[serde(skip_serializing_if = "Option::is_none", default)]
    pub estimated_error: Option<EstimatedErrorOut>,
}

/// How the Huber loss was met (`fit`).
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct FitOut {
    /// Always `"huber"` (a least-squares result has no `fit`).
    pub loss: LossOut,
    /// The job's `fit.scale`, in length units.
    pub scale: f64,
    /// The approximated keys whose deviation exceeds the scale: those
    /// treated as outliers (the fit grows only linearly in their deviation).
    pub outliers: usize,
    /// The reweighted least-squares rounds solved, the first (plain least
    /// squares) included.
    pub rounds: usize,
    /// Whether the keys' weights settled (changed by less than 1e-3,
    /// relative, in the last round) before the round cap of 20 or a stop.
    pub settled: bool,
}

#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum LossOut {
    Huber,
}

#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct EstimatedErrorOut {
    /// Of `energy.objective`, relative.
    pub objective: f64,
    /// The largest angle (radians) between the motion and the continuous one.
    pub rotation: f64,
    /// The largest distance of the body frame's origin from the continuous
    /// motion's (length units).
    pub translation: f64,
}

/// Keeps consecutive quaternions in one hemisphere: `q` and `-q` are the same
/// rotation, and the one nearer the previous quaternion is kept.
#[derive(Default)]
pub(super) struct Hemisphere {
    previous: Option<UnitQuaternion<f64>>,
}

impl Hemisphere {
    pub(super) fn next(&mut self, q: UnitQuaternion<f64>) -> UnitQuaternion<f64> {
        let flip = match &self.previous {
            Some(p) => p.coords.dot(&q.coords) < 0.0,
            // The first one with a non-negative scalar part, so that equal
            // jobs give equal documents.
            None => q.scalar() < 0.0,
        };
        let q = if flip {
            UnitQuaternion::new_unchecked(-q.into_inner())
        } else {
            q
        };
        self.previous = Some(q);
        q
    }
}

fn array(v: &Vector3<f64>) -> [f64; 3] {
    [v.x, v.y, v.z]
}

impl MotionResult {
    /// The result of a solution; a 422 problem if a number in it is not
    /// finite (validation refuses the jobs known to overflow; this is the
    /// last line of defence, so that no answer ever holds a `null` number).
    pub(super) fn new(
        solution: &motion::Solution,
        sample_times: &[f64],
        output: &OutputSpec,
        warnings: &[FieldError],
    ) -> Result<MotionResult, ProblemDetails> {
        let samples: Vec<motion::Sample> =
            sample_times.iter().map(|&t| solution.sample(t)).collect();

        let mut hemisphere = Hemisphere::default();
        let samples_out = samples
            .iter()
            .zip(sample_times)
            .map(|(sample, &time)| SampleOut {
                // The requested time, even where the sampler clamped it.
                time,
                rotation: QuaternionOut::from(&hemisphere.next(sample.pose.rotation)),
                translation: array(&sample.pose.translation),
                velocity: array(&sample.velocity),
                angular_velocity: array(&sample.angular_velocity),
                acceleration: array(&sample.acceleration),
                angular_acceleration: array(&sample.angular_acceleration),
            })
            .collect();

        let nodes = output.nodes.then(|| {
            let mut hemisphere = Hemisphere::default();
            solution
                .nodes
                .iter()
                .zip(&solution.grid.times)
                .map(|(pose, &time)| NodeOut {
                    time,
                    rotation: QuaternionOut::from(&hemisphere.next(pose.rotation)),
                    translation: array(&pose.translation),
                })
                .collect()
        });

        let feature_paths = output.feature_paths.then(|| {
            solution
                .body
                .feature_points()
                .iter()
                .map(|(point, _)| {
                    samples
                        .iter()
                        .map(|sample| array(&sample.pose.apply(point)))
                        .collect()
                })
                .collect()
        });

        let points: Vec<nalgebra::Vector3<f64>> = solution
            .body
            .feature_points()
            .iter()
            .map(|(p, _)| *p)
            .collect();
        let sample_clearance = output.sample_clearance.then(|| {
            samples
                .iter()
                .zip(sample_times)
                .filter_map(|(sample, &time)| {
                    let contact = solution.obstacles.contact(&points, &sample.pose)?;
                    Some(ContactOut {
                        time,
                        clearance: contact.clearance,
                        point: contact.point,
                        obstacle: contact.obstacle,
                    })
                })
                .collect()
        });
        let clearance = solution.clearance.as_ref().map(|c| ClearanceOut {
            minimum: c.minimum,
            time: c.time,
            point: c.point,
            obstacle: c.obstacle,
            between_nodes: c.between_nodes,
            active_constraints: c.active_constraints,
            max_multiplier: c.max_multiplier,
            min_multiplier: c.min_multiplier,
            kkt_residual: c.kkt_residual,
            feasible: c.feasible,
            refinements: c.refinements,
            sample_minimum: c.sample_minimum,
        });

        let e = &solution.energies;
        let c = &solution.convergence;
        let result = MotionResult {
            clearance,
            sample_clearance,
            samples: samples_out,
            energy: EnergyOut {
                objective: e.objective,
                e1: e.e1,
                e2: e.e2,
                e2_barycentric: e.e2_barycentric,
                e2_rotational: e.e2_rotational,
                e3: e.e3,
                e3_barycentric: e.e3_barycentric,
                e3_rotational: e.e3_rotational,
                fit: e.fit,
            },
            keys: solution
                .keys
                .iter()
                .zip(&solution.key_deviations)
                .map(|(key, &deviation)| KeyOut {
                    time: key.time,
                    deviation,
                })
                .collect(),
            convergence: ConvergenceOut {
                converged: c.converged,
                reason: c.reason.into(),
                iterations: c.iterations,
                coarse_iterations: c.coarse_iterations,
                gradient_norm: c.gradient_norm,
                max_imbalance: c.max_imbalance,
                relative_imbalance: c.relative_imbalance,
                constraint_violation: c.constraint_violation,
                solve_ms: c.solve_time.as_secs_f64() * 1e3,
                history: c
                    .history
                    .iter()
                    .map(|h| HistoryOut {
                        iteration: h.iteration,
                        objective: h.objective,
                        gradient_norm: h.gradient_norm,
                        step: h.step,
                    })
                    .collect(),
            },
            discretization: DiscretizationOut {
                nodes: solution.grid.len(),
                estimated_error: solution.estimated_error.map(|e| EstimatedErrorOut {
                    objective: e.objective,
                    rotation: e.rotation,
                    translation: e.translation,
                }),
            },
            fit: solution.robust.map(|r| FitOut {
                loss: LossOut::Huber,
                scale: r.scale,
                outliers: r.outliers,
                rounds: r.rounds,
                settled: r.settled,
            }),
            nodes,
            feature_paths,
            warnings: warnings.to_vec(),
        };
        match result.first_non_finite() {
            None => Ok(result),
            Some(at) => Err(ProblemDetails::invalid_job(vec![FieldError {
                pointer: String::new(),
                message: format!(
                    "the job's numbers overflow double precision once combined: the result \
                     would hold a non-finite number at {at}; choose units of length and time \
                     nearer the job's own sizes"
                ),
            }])),
        }
    }

    /// The pointer (into the result) of its first non-finite number.
    fn first_non_finite(&self) -> Option<String> {
        fn finite(numbers: &[f64]) -> bool {
            numbers.iter().all(|x| x.is_finite())
        }
        /// The first of `parts` (named numbers of the item at `at`) that is
        /// not finite, as a pointer.
        fn first(at: &str, parts: &[(&str, &[f64])]) -> Option<String> {
            parts
                .iter()
                .find(|(_, numbers)| !finite(numbers))
                .map(|(name, _)| format!("{at}/{name}"))
        }
        for (i, s) in self.samples.iter().enumerate() {
            let q = s.rotation;
            let parts: [(&str, &[f64]); 7] = [
                ("time", &[s.time]),
                ("rotation", &[q.w, q.x, q.y, q.z]),
                ("translation", &s.translation),
                ("velocity", &s.velocity),
                ("angular_velocity", &s.angular_velocity),
                ("acceleration", &s.acceleration),
                ("angular_acceleration", &s.angular_acceleration),
            ];
            if let found @ Some(_) = first(&format!("/samples/{i}"), &parts) {
                return found;
            }
        }
        let e = &self.energy;
        let c = &self.convergence;
        let scalars: [(&str, &[f64]); 15] = [
            ("energy/objective", &[e.objective]),
            ("energy/e1", &[e.e1]),
            ("energy/e2", &[e.e2]),
            ("energy/e2_barycentric", &[e.e2_barycentric]),
            ("energy/e2_rotational", &[e.e2_rotational]),
            ("energy/e3", &[e.e3]),
            ("energy/e3_barycentric", &[e.e3_barycentric]),
            ("energy/e3_rotational", &[e.e3_rotational]),
            ("energy/fit", &[e.fit]),
            ("convergence/gradient_norm", &[c.gradient_norm]),
            ("convergence/max_imbalance", &[c.max_imbalance]),
            ("convergence/relative_imbalance", &[c.relative_imbalance]),
            (
                "convergence/constraint_violation",
                &[c.constraint_violation],
            ),
            ("convergence/solve_ms", &[c.solve_ms]),
            ("fit/scale", &[self.fit.map_or(0.0, |f| f.scale)]),
        ];
        if let found @ Some(_) = first("", &scalars) {
            return found;
        }
        if let Some(d) = &self.discretization.estimated_error {
            let parts: [(&str, &[f64]); 3] = [
                ("objective", &[d.objective]),
                ("rotation", &[d.rotation]),
                ("translation", &[d.translation]),
            ];
            if let found @ Some(_) = first("/discretization/estimated_error", &parts) {
                return found;
            }
        }
        for (i, k) in self.keys.iter().enumerate() {
            let parts: [(&str, &[f64]); 2] = [("time", &[k.time]), ("deviation", &[k.deviation])];
            if let found @ Some(_) = first(&format!("/keys/{i}"), &parts) {
                return found;
            }
        }
        for (i, h) in c.history.iter().enumerate() {
            let parts: [(&str, &[f64]); 3] = [
                ("objective", &[h.objective]),
                ("gradient_norm", &[h.gradient_norm]),
                ("step", &[h.step]),
            ];
            if let found @ Some(_) = first(&format!("/convergence/history/{i}"), &parts) {
                return found;
            }
        }
        for (i, n) in self.nodes.iter().flatten().enumerate() {
            let q = n.rotation;
            let parts: [(&str, &[f64]); 3] = [
                ("time", &[n.time]),
                ("rotation", &[q.w, q.x, q.y, q.z]),
                ("translation", &n.translation),
            ];
            if let found @ Some(_) = first(&format!("/nodes/{i}"), &parts) {
                return found;
            }
        }
        for (j, path) in self.feature_paths.iter().flatten().enumerate() {
            if let Some(i) = path.iter().position(|p| !finite(p)) {
                return Some(format!("/feature_paths/{j}/{i}"));
            }
        }
        if let Some(c) = &self.clearance {
            let sample_minimum: &[f64] = match &c.sample_minimum {
                Some(m) => std::slice::from_ref(m),
                None => &[],
            };
            let parts: [(&str, &[f64]); 7] = [
                ("minimum", &[c.minimum]),
                ("time", &[c.time]),
                ("between_nodes", &[c.between_nodes]),
                ("max_multiplier", &[c.max_multiplier]),
                ("min_multiplier", &[c.min_multiplier]),
                ("kkt_residual", &[c.kkt_residual]),
                ("sample_minimum", sample_minimum),
            ];
            if let found @ Some(_) = first("/clearance", &parts) {
                return found;
            }
        }
        for (i, c) in self.sample_clearance.iter().flatten().enumerate() {
            if !finite(&[c.time, c.clearance]) {
                return Some(format!("/sample_clearance/{i}/clearance"));
            }
        }
        None
    }
}

/// The most characters serde_json writes for one number: an `f64` at its
/// longest (`-2.2250738585072014e-308`); integers here are `usize`, at most 20.
const MAX_NUMBER_CHARS: usize = 24;

/// An upper bound on the length of any document shaped like `template`:
/// its text with every number written at its longest. Strings (the stop
/// reason) get some slack for their longest variant.
fn widest<T: Serialize>(template: &T) -> usize {
    fn numbers(value: &serde_json::Value) -> usize {
        match value {
            serde_json::Value::Number(_) => 1,
            serde_json::Value::Array(items) => items.iter().map(numbers).sum(),
            serde_json::Value::Object(members) => members.values().map(numbers).sum(),
            _ => 0,
        }
    }
    let value = serde_json::to_value(template).unwrap_or_default();
    let text = serde_json::to_string(&value).unwrap_or_default();
    text.len() + numbers(&value) * MAX_NUMBER_CHARS + 16
}

/// What an answer document holds, counted before any work is done.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct AnswerShape {
    pub samples: usize,
    /// Feature points whose paths are reported (0 unless asked for).
    pub feature_paths: usize,
    /// Node poses reported (0 unless asked for).
    pub nodes: usize,
    pub keys: usize,
    /// The most history entries (Newton iterations on the job's grid).
    pub iterations: usize,
    /// Warnings of the validation.
    pub warnings: usize,
    /// Samples whose clearance is reported (0 unless asked for).
    pub sample_clearance: usize,
}

/// The longest warning: a pointer into the job and a sentence.
const MAX_WARNING_BYTES: usize = 1024;

impl AnswerShape {
    /// An upper bound on the result document's length in bytes, from the
    /// widest text of each of its parts times how many there are.
    pub fn max_json_bytes(&self) -> usize {
        let quaternion = QuaternionOut {
            w: 0.0,
            x: 0.0,
            y: 0.0,
            z: 0.0,
        };
        let sample = widest(&SampleOut {
            time: 0.0,
            rotation: quaternion,
            translation: [0.0; 3],
            velocity: [0.0; 3],
            angular_velocity: [0.0; 3],
            acceleration: [0.0; 3],
            angular_acceleration: [0.0; 3],
        });
        let node = widest(&NodeOut {
            time: 0.0,
            rotation: quaternion,
            translation: [0.0; 3],
        });
        let point = widest(&[0.0f64; 3]);
        let key = widest(&KeyOut {
            time: 0.0,
            deviation: 0.0,
        });
        let history = widest(&HistoryOut {
            iteration: 0,
            objective: 0.0,
            gradient_norm: 0.0,
            step: 0.0,
        });
        let frame = widest(&MotionResult {
            samples: Vec::new(),
            energy: EnergyOut {
                objective: 0.0,
                e1: 0.0,
                e2: 0.0,
                e2_barycentric: 0.0,
                e2_rotational: 0.0,
                e3: 0.0,
                e3_barycentric: 0.0,
                e3_rotational: 0.0,
                fit: 0.0,
            },
            keys: Vec::new(),
            convergence: ConvergenceOut {
                converged: false,
                reason: ReasonOut::MaxIterations,
                iterations: 0,
                coarse_iterations: 0,
                gradient_norm: 0.0,
                max_imbalance: 0.0,
                relative_imbalance: 0.0,
                constraint_violation: 0.0,
                solve_ms: 0.0,
                history: Vec::new(),
            },
            discretization: DiscretizationOut {
                nodes: 0,
                estimated_error: Some(EstimatedErrorOut {
                    objective: 0.0,
                    rotation: 0.0,
                    translation: 0.0,
                }),
            },
            fit: Some(FitOut {
                loss: LossOut::Huber,
                scale: 0.0,
                outliers: 0,
                rounds: 0,
                settled: false,
            }),
            nodes: Some(Vec::new()),
            feature_paths: Some(Vec::new()),
            clearance: Some(ClearanceOut {
                minimum: 0.0,
                time: 0.0,
                point: usize::MAX,
                obstacle: usize::MAX,
                between_nodes: 0.0,
                active_constraints: usize::MAX,
                max_multiplier: 0.0,
                min_multiplier: 0.0,
                kkt_residual: 0.0,
                feasible: false,
                refinements: usize::MAX,
                sample_minimum: Some(0.0),
            }),
            sample_clearance: Some(Vec::new()),
            warnings: Vec::new(),
        });
        let contact = widest(&ContactOut {
            time: 0.0,
            clearance: 0.0,
            point: usize::MAX,
            obstacle: usize::MAX,
        });
        // Each element is followed by a comma, each path has its brackets.
        let paths = self
            .feature_paths
            .saturating_mul(self.samples.saturating_mul(point + 1).saturating_add(3));
        frame
            .saturating_add(self.samples.saturating_mul(sample + 1))
            .saturating_add(paths)
            .saturating_add(self.nodes.saturating_mul(node + 1))
            .saturating_add(self.keys.saturating_mul(key + 1))
            .saturating_add(self.iterations.saturating_mul(history + 1))
            .saturating_add(self.warnings.saturating_mul(MAX_WARNING_BYTES))
            .saturating_add(self.sample_clearance.saturating_mul(contact + 1))
    }
}

/// How much text [`JsonChunks`] writes at a time.
pub const JSON_CHUNK_BYTES: usize = 64 * 1024;

/// The result document as a sequence of chunks of about
/// [`JSON_CHUNK_BYTES`], written one at a time as they are asked for, so
/// that a server can stream a large answer without ever holding its text:
/// the samples, nodes and feature paths an element at a time, the rest at
/// once. Concatenated, the chunks are exactly `serde_json::to_string` of the
/// result.
pub struct JsonChunks {
    result: std::sync::Arc<MotionResult>,
    stage: Stage,
}

#[derive(Clone, Copy)]
enum Stage {
    Start,
    Samples(usize),
    Rest,
    Contacts(usize),
    Nodes(usize),
    Path { path: usize, sample: usize },
    End,
    Done,
}

impl JsonChunks {
    pub fn new(result: std::sync::Arc<MotionResult>) -> JsonChunks {
        JsonChunks {
            result,
            stage: Stage::Start,
        }
    }

    /// What follows the samples' clearance: the nodes, the paths, or the end.
    fn after_contacts(result: &MotionResult, out: &mut Vec<u8>) -> Stage {
        match (&result.nodes, &result.feature_paths) {
            (Some(_), _) => {
                out.extend_from_slice(b",\"nodes\":[");
                Stage::Nodes(0)
            }
            (None, Some(_)) => {
                out.extend_from_slice(b",\"feature_paths\":[");
                Stage::Path { path: 0, sample: 0 }
            }
            (None, None) => Stage::End,
        }
    }

    /// Writes the next element into `out` and moves on.
    fn step(&mut self, out: &mut Vec<u8>) -> serde_json::Result<()> {
        let result = &*self.result;
        self.stage = match self.stage {
            Stage::Start => {
                out.extend_from_slice(b"{\"samples\":[");
                Stage::Samples(0)
            }
            Stage::Samples(i) if i < result.samples.len() => {
                if i > 0 {
                    out.push(b',');
                }
                serde_json::to_writer(&mut *out, &result.samples[i])?;
                Stage::Samples(i + 1)
            }
            Stage::Samples(_) => {
                out.push(b']');
                Stage::Rest
            }
            Stage::Rest => {
                let rest = serde_json::to_vec(&Rest {
                    energy: &result.energy,
                    keys: &result.keys,
                    convergence: &result.convergence,
                    discretization: &result.discretization,
                    fit: &result.fit,
                    clearance: &result.clearance,
                })?;
                out.push(b',');
                // The members of `{...}`, without its braces.
                out.extend_from_slice(&rest[1..rest.len() - 1]);
                if result.sample_clearance.is_some() {
                    out.extend_from_slice(b",\"sample_clearance\":[");
                    Stage::Contacts(0)
                } else {
                    Self::after_contacts(result, out)
                }
            }
            Stage::Contacts(i) => {
                let contacts = result.sample_clearance.as_deref().unwrap_or_default();
                if i < contacts.len() {
                    if i > 0 {
                        out.push(b',');
                    }
                    serde_json::to_writer(&mut *out, &contacts[i])?;
                    Stage::Contacts(i + 1)
                } else {
                    out.push(b']');
                    Self::after_contacts(result, out)
                }
            }
            Stage::Nodes(i) => {
                let nodes = result.nodes.as_deref().unwrap_or_default();
                if i < nodes.len() {
                    if i > 0 {
                        out.push(b',');
                    }
                    serde_json::to_writer(&mut *out, &nodes[i])?;
                    Stage::Nodes(i + 1)
                } else {
                    out.push(b']');
                    if result.feature_paths.is_some() {
                        out.extend_from_slice(b",\"feature_paths\":[");
                        Stage::Path { path: 0, sample: 0 }
                    } else {
                        Stage::End
                    }
                }
            }
            Stage::Path { path, sample } => {
                let paths = result.feature_paths.as_deref().unwrap_or_default();
                match paths.get(path) {
                    None => {
                        out.push(b']');
                        Stage::End
                    }
                    Some(points) => {
                        if sample == 0 {
                            if path > 0 {
                                out.push(b',');
                            }
                            out.push(b'[');
                        }
                        if let Some(point) = points.get(sample) {
                            if sample > 0 {
                                out.push(b',');
                            }
                            serde_json::to_writer(&mut *out, point)?;
                            Stage::Path {
                                path,
                                sample: sample + 1,
                            }
                        } else {
                            out.push(b']');
                            Stage::Path {
                                path: path + 1,
                                sample: 0,
                            }
                        }
                    }
                }
            }
            Stage::End => {
                out.extend_from_slice(b",\"warnings\":");
                serde_json::to_writer(&mut *out, &result.warnings)?;
                out.push(b'}');
                Stage::Done
            }
            Stage::Done => Stage::Done,
        };
        Ok(())
    }
}

/// The result's members other than its long lists, in the document's order.
#[derive(Serialize)]
struct Rest<'a> {
    energy: &'a EnergyOut,
    keys: &'a [KeyOut],
    convergence: &'a ConvergenceOut,
    discretization: &'a DiscretizationOut,
    #[serde(skip_serializing_if = "Option::is_none")]
    fit: &'a Option<FitOut>,
    #[serde(skip_serializing_if = "Option::is_none")]
    clearance: &'a Option<ClearanceOut>,
}

impl Iterator for JsonChunks {
    type Item = serde_json::Result<Vec<u8>>;

    fn next(&mut self) -> Option<Self::Item> {
        let mut out = Vec::with_capacity(JSON_CHUNK_BYTES + 1024);
        while out.len() < JSON_CHUNK_BYTES && !matches!(self.stage, Stage::Done) {
            if let Err(error) = self.step(&mut out) {
                self.stage = Stage::Done;
                return Some(Err(error));
            }
        }
        (!out.is_empty()).then_some(Ok(out))
    }
}

/// The pose a sample or node reports, as the job would give it.
impl From<&NodeOut> for Pose {
    fn from(node: &NodeOut) -> Pose {
        let r = node.rotation;
        Pose::new(
            UnitQuaternion::new_normalize(nalgebra::Quaternion::new(r.w, r.x, r.y, r.z)),
            Vector3::from(node.translation),
        )
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    use std::sync::Arc;

    /// A result with `samples` samples, `paths` feature paths and `nodes`
    /// nodes, its numbers spread over many magnitudes.
    fn result_of_shape(samples: usize, paths: usize, nodes: usize) -> MotionResult {
        let number = |i: usize| (i as f64 * 0.7373).sin() * 10f64.powi((i % 40) as i32 - 20);
        let quaternion = |i: usize| QuaternionOut {
            w: number(i),
            x: number(i + 1),
            y: -number(i + 2),
            z: number(i + 3),
        };
        MotionResult {
            samples: (0..samples)
                .map(|i| SampleOut {
                    time: number(i),
                    rotation: quaternion(i),
                    translation: [number(i + 4), -number(i + 5), number(i + 6)],
                    velocity: [number(i + 7), 0.0, -0.0],
                    angular_velocity: [f64::MIN_POSITIVE, -f64::MAX, number(i)],
                    acceleration: [-f64::MIN_POSITIVE, number(i + 8), -1e-308],
                    angular_acceleration: [number(i + 9), f64::MAX, -number(i + 10)],
                })
                .collect(),
            energy: EnergyOut {
                objective: 1.0,
                e1: -2.2250738585072014e-308,
                e2: 3.0,
                e2_barycentric: 4.0,
                e2_rotational: 5.0,
                e3: 6.0,
                e3_barycentric: 2.0,
                e3_rotational: 4.0,
                fit: 0.0,
            },
            keys: (0..3)
                .map(|i| KeyOut {
                    time: number(i),
                    deviation: number(i + 9),
                })
                .collect(),
            convergence: ConvergenceOut {
                converged: false,
                reason: ReasonOut::MaxIterations,
                iterations: usize::MAX,
                coarse_iterations: 7,
                gradient_norm: 1e-300,
                max_imbalance: -1e300,
                relative_imbalance: 1e-300,
                constraint_violation: 0.5,
                solve_ms: 12.25,
                history: (0..5)
                    .map(|i| HistoryOut {
                        iteration: usize::MAX - i,
                        objective: number(i),
                        gradient_norm: -number(i + 1),
                        step: number(i + 2),
                    })
                    .collect(),
            },
            discretization: DiscretizationOut {
                nodes: usize::MAX,
                estimated_error: Some(EstimatedErrorOut {
                    objective: 1e-300,
                    rotation: -2.5e-7,
                    translation: f64::MAX,
                }),
            },
            // Streamed in its place too (the chunks' tests compare).
            fit: (paths > 0).then_some(FitOut {
                loss: LossOut::Huber,
                scale: -number(5),
                outliers: usize::MAX,
                rounds: 20,
                settled: true,
            }),
            // And the obstacles' report, with one contact a sample.
            clearance: (paths > 0).then_some(ClearanceOut {
                minimum: -number(6),
                time: number(7),
                point: usize::MAX,
                obstacle: usize::MAX,
                between_nodes: number(8),
                active_constraints: usize::MAX,
                max_multiplier: number(9),
                min_multiplier: -number(10),
                kkt_residual: number(11),
                feasible: false,
                refinements: usize::MAX,
                sample_minimum: Some(-number(12)),
            }),
            sample_clearance: (paths > 0).then(|| {
                (0..samples)
                    .map(|i| ContactOut {
                        time: number(i),
                        clearance: -number(i + 1),
                        point: usize::MAX,
                        obstacle: usize::MAX,
                    })
                    .collect()
            }),
            nodes: (nodes > 0).then(|| {
                (0..nodes)
                    .map(|i| NodeOut {
                        time: number(i),
                        rotation: quaternion(i + 3),
                        translation: [number(i), number(i + 1), -1e-308],
                    })
                    .collect()
            }),
            feature_paths: (paths > 0).then(|| {
                (0..paths)
                    .map(|j| {
                        (0..samples)
                            .map(|i| [number(i + j), -number(i), 1e22])
                            .collect()
                    })
                    .collect()
            }),
            warnings: (0..samples.min(3))
                .map(|i| FieldError {
                    pointer: format!("/keys/{i}/rotation"),
                    message: "a quaternion of norm 0.99999041, normalized \"as given\"".into(),
                })
                .collect(),
        }
    }

    fn streamed(result: &MotionResult) -> (String, Vec<usize>) {
        let chunks: Vec<Vec<u8>> = JsonChunks::new(Arc::new(result.clone()))
            .collect::<Result<_, _>>()
            .unwrap();
        let sizes = chunks.iter().map(Vec::len).collect();
        (String::from_utf8(chunks.concat()).unwrap(), sizes)
    }

    #[test]
    fn the_streamed_document_is_exactly_serde_jsons() {
        for (samples, paths, nodes) in [
            (0, 0, 0),
            (1, 0, 0),
            (3, 2, 0),
            (0, 0, 4),
            (5, 0, 6),
            (2, 3, 2),
            (4000, 5, 3000),
        ] {
            let result = result_of_shape(samples, paths, nodes);
            let (text, sizes) = streamed(&result);
            assert_eq!(
                text,
                serde_json::to_string(&result).unwrap(),
                "{samples} {paths} {nodes}"
            );
            // Chunks are about the chunk size, never the whole of a large answer.
            assert!(
                sizes.iter().all(|&size| size < JSON_CHUNK_BYTES + 4096),
                "{sizes:?}"
            );
        }
    }

    #[test]
    fn the_answer_bound_is_never_below_the_document() {
        for (samples, paths, nodes) in [(0, 0, 0), (1, 1, 1), (17, 4, 33), (500, 9, 200)] {
            let result = result_of_shape(samples, paths, nodes);
            let length = serde_json::to_string(&result).unwrap().len();
            let shape = AnswerShape {
                samples,
                feature_paths: paths,
                nodes,
                keys: result.keys.len(),
                iterations: result.convergence.history.len(),
                warnings: result.warnings.len(),
                sample_clearance: result.sample_clearance.as_ref().map_or(0, Vec::len),
            };
            let bound = shape.max_json_bytes();
            assert!(bound >= length, "{bound} < {length}");
            // And not wildly above: at most twice plus a constant.
            assert!(bound <= 2 * length + 4096, "{bound} vs {length}");
        }
    }

    #[test]
    fn hemisphere_flips_only_across_the_equator() {
        let mut hemisphere = Hemisphere::default();
        let a = UnitQuaternion::from_scaled_axis(Vector3::new(0.0, 0.0, 0.1));
        let b = UnitQuaternion::new_unchecked(-a.into_inner());
        let first = hemisphere.next(b);
        assert!(first.scalar() > 0.0, "the first quaternion has w >= 0");
        let near = UnitQuaternion::from_scaled_axis(Vector3::new(0.0, 0.0, 0.2));
        let second = hemisphere.next(UnitQuaternion::new_unchecked(-near.into_inner()));
        assert!(first.coords.dot(&second.coords) > 0.0);
        assert!(second.angle_to(&near) < 1e-15);
        // A rotation by more than pi from the start still keeps continuity
        // with its predecessor, whatever the sign of w.
        let far = UnitQuaternion::from_scaled_axis(Vector3::new(0.0, 0.0, 3.5));
        let third = hemisphere.next(far);
        assert!(second.coords.dot(&third.coords) >= 0.0);
    }
}
