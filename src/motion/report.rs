//! The convergence report of a run: why it ended, its history, and the
//! optimality measures of the motion it returns (seed, Theorems 1 and 3: at
//! an optimum the force system at every free node is in equilibrium).

use std::time::Duration;

use nalgebra::{Matrix3, Vector3};

use super::energy::{self, Energies};
use super::grid::Grid;
use super::pose::Pose;
use super::setup::Setup;
use super::terms::{Barycentric, Metric};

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

/// The energies of the solved motion, each part reported apart.
pub(super) fn energies(
    setup: &Setup<'_>,
    q: &[Vector3<f64>],
    r: &[Matrix3<f64>],
    nodes: &[Pose],
) -> Energies {
    let body = &setup.problem.body;
    let barycentric = Barycentric { mass: body.mass() };
    let rotational = setup.rotational();
    let bary = energy::parts(&setup.grid, q, |v| barycentric.weighted(1.0, v));
    let rot = energy::parts(&setup.grid, r, |v| rotational.weighted(1.0, v));
    let fit: f64 = (0..nodes.len())
        .filter(|&k| setup.spring[k] > 0.0)
        .map(|k| setup.spring[k] * body.distance_squared(&nodes[k], &setup.target[k]))
        // Not `sum()`: the sum of no f64 terms is -0.0, which a result would print.
        .fold(0.0, |a, b| a + b);
    let weights = setup.problem.energy;
    let e1 = bary.e1 + rot.e1;
    let e2 = bary.e2 + rot.e2;
    Energies {
        objective: weights.e2 * e2 + weights.e1 * e1 + fit,
        e1,
        e2,
        e2_barycentric: bary.e2,
        e2_rotational: rot.e2,
        fit,
    }
}
