//! The globalized Riemannian Newton loop, its stopping rules and its report.

use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

use nalgebra::Matrix3;

use super::problem::{Problem, ProblemError};
use super::sample::Solution;

/// How a caller steers and observes a run.
pub struct Control<'a> {
    /// Converged when a full Newton step rotates no node by more than this
    /// (radians, so the same number fits every body and every unit of length).
    pub tolerance: f64,
    pub max_iterations: usize,
    /// Wall-clock limit from the start of [`solve`].
    pub time_limit: Option<Duration>,
    /// Checked at every iteration; when set, the run stops with `Reason::Cancelled`.
    pub cancel: Option<&'a AtomicBool>,
    /// Called after every iteration.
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

impl Control<'_> {
    fn cancelled(&self) -> bool {
        self.cancel.is_some_and(|c| c.load(Ordering::Relaxed))
    }
}

/// What the progress callback sees.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Progress {
    pub iteration: usize,
    pub objective: f64,
    pub gradient_norm: f64,
}

/// Why a run ended.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Reason {
    Tolerance,
    MaxIterations,
    TimeLimit,
    Cancelled,
}

#[derive(Clone, Copy, Debug, PartialEq)]
pub struct HistoryEntry {
    pub iteration: usize,
    pub objective: f64,
    pub gradient_norm: f64,
    /// The largest node rotation (radians) of the step that led here.
    pub step: f64,
}

#[derive(Clone, Debug)]
pub struct Convergence {
    pub converged: bool,
    pub reason: Reason,
    pub iterations: usize,
    /// The norm of the Riemannian gradient of the objective (J-metric).
    pub gradient_norm: f64,
    /// Seed, Theorems 1 and 3: the largest moment of the discrete force system
    /// at a free node (per unit time), zero at an exact optimum.
    pub max_imbalance: f64,
    /// The largest `|R^T R - 1|` over the node rotations.
    pub constraint_violation: f64,
    pub solve_time: Duration,
    pub history: Vec<HistoryEntry>,
}

pub(super) fn solve(problem: &Problem, control: &mut Control<'_>) -> Result<Solution, Vec<ProblemError>> {
    let _ = (problem, control, Instant::now(), Matrix3::<f64>::zeros());
    todo!()
}

/// The initial guess by slerp between consecutive keys along the shorter rotation.
pub fn slerp_rotations(problem: &Problem) -> Vec<Matrix3<f64>> {
    let _ = problem;
    todo!()
}

/// The initial guess by the unconstrained R^12 minimizer projected onto SO(3)
/// by the J-weighted polar decomposition.
pub fn projected_spline_rotations(problem: &Problem) -> Vec<Matrix3<f64>> {
    let _ = problem;
    todo!()
}
