//! The convergence report of a run: why it ended, its history, and the
//! optimality measures of the motion it returns (seed, Theorems 1 and 3: at
//! an optimum the force system at every free node is in equilibrium).

use std::time::Duration;

use nalgebra::{Matrix3, Vector3};

use super::grid::Grid;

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
    /// Newton iterations on the coarser grids that gave a fine grid its
    /// initial motion (grid sequencing; zero for grids of moderate size).
    pub coarse_iterations: usize,
    /// The norm of the Riemannian gradient of the objective in the J-metric,
    /// `sqrt(sum_k g_k^T I^-1 g_k)`.
    pub gradient_norm: f64,
    /// Seed, Theorems 1 and 3: the largest moment, per unit time, of the
    /// discrete force system at a free node, `|g_k| / (2 c_k)`; zero at an
    /// exact optimum.
    pub max_imbalance: f64,
    /// The largest `|R^T R - 1|` over the node rotations.
    pub constraint_violation: f64,
    pub solve_time: Duration,
    pub history: Vec<HistoryEntry>,
}

/// Seed, Theorems 1 and 3: the largest moment per unit time of the discrete
/// force system at a free node, `|g_k| / (2 c_k)` with `g` the Riemannian
/// gradient and `c_k` the node's dual length.
pub(super) fn max_imbalance(grid: &Grid, fixed: &[bool], g: &[Vector3<f64>]) -> f64 {
    (0..g.len())
        .filter(|&k| !fixed[k])
        .map(|k| g[k].norm() / (2.0 * grid.dual_length(k)))
        .fold(0.0, f64::max)
}

/// The largest `|R^T R - 1|` over the node rotations.
pub(super) fn constraint_violation(rotations: &[Matrix3<f64>]) -> f64 {
    rotations
        .iter()
        .map(|r| (r.tr_mul(r) - Matrix3::identity()).norm())
        .fold(0.0, f64::max)
}
