//! The convergence report of a run: why it ended, its history, and the
//! optimality measures of the motion it returns (seed, Theorems 1 and 3: at
//! an optimum the force system at every free node is in equilibrium).

use std::time::Duration;

use nalgebra::{Matrix3, Vector3};

use super::energy::{self, Energies};
use super::grid::Grid;
use super::pose::{Pose, vee};
use super::setup::Setup;
use super::terms::{Barycentric, Metric};
use super::watch::Stop;

/// Why a run ended.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Reason {
    Tolerance,
    MaxIterations,
    TimeLimit,
    Cancelled,
    /// Obstacles: the feasibility phase could not push the motion clear of
    /// every obstacle (see `constrained.rs`).
    Infeasible,
}

impl From<Stop> for Reason {
    fn from(stop: Stop) -> Reason {
        match stop {
            Stop::Cancelled => Reason::Cancelled,
            Stop::TimeLimit => Reason::TimeLimit,
        }
    }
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
    /// Newton iterations on the coarser grids that gave the job's grid its
    /// initial motion: the grid of half the steps (`refinement.rs`), grid
    /// sequencing below it, every grid before the finest in the accuracy mode.
    pub coarse_iterations: usize,
    /// The norm of the Riemannian gradient of the objective in the J-metric,
    /// `sqrt(sum_k g_k^T I^-1 g_k)`.
    pub gradient_norm: f64,
    /// Seed, Theorems 1 and 3: the largest moment, per unit time, of the
    /// discrete force system at a free node, `|g_k| / (2 c_k)`; zero at an
    /// exact optimum.
    pub max_imbalance: f64,
    /// The largest, over the free nodes, net moment of the force system
    /// divided by the sum of the magnitudes of the moments that net out
    /// there (one per node coupled to it, and the fit's pull): dimensionless,
    /// the same in any units, and at rounding level at a converged optimum,
    /// except where neighboring nodes differ by less than about 1e-7 rad
    /// (then the stored rotations' rounding sets a floor near eps / angle).
    pub relative_imbalance: f64,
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

/// [`Convergence::relative_imbalance`]. The Riemannian gradient at node `k`
/// is `g_k = 2 vee(R_k^T F_k J - J F_k^T R_k)` with `F_k = sum_l L_kl R_l +
/// rho_k (R_k - P_k)` (seed, Theorem 1: the net moment of the forces the
/// other nodes' feature points exert on node `k`'s). Each `l` (and the key's
/// pull `-rho_k P_k`) contributes the moment `2 a vee(R_k^T A J - J A^T R_k)`
/// of its term `a A`; at a fine grid these are of order `h^-2` and cancel to
/// order `h`, so their net over their sum is the imbalance that rounding
/// leaves, whatever the grid or the units. (The term `L_kk R_k` has no moment.)
pub(super) fn relative_imbalance(setup: &Setup<'_>, r: &[Matrix3<f64>], g: &[Vector3<f64>]) -> f64 {
    let j = setup.second_moment;
    let moment = |rk: &Matrix3<f64>, a: &Matrix3<f64>| {
        let m = rk.tr_mul(a) * j;
        vee(&(m - m.transpose())).norm()
    };
    let weights = &setup.objective.weights;
    let grid = &setup.grid;
    // The clamped end rows' pulls, node by node (few nodes have one).
    let mut clamp_pulls = vec![
        0.0;
        if setup.clamp.springs.is_empty() {
            0
        } else {
            r.len()
        }
    ];
    for s in &setup.clamp.springs {
        clamp_pulls[s.node] += setup.clamp.e2 * s.weight * moment(&r[s.node], &s.rotation);
    }
    (0..r.len())
        .filter(|&k| !setup.fixed[k])
        .map(|k| {
            let mut total = 0.0;
            for d in 1..=weights.bandwidth {
                let ahead = grid.neighbor(k, d as isize);
                let behind = grid.neighbor(k, -(d as isize));
                if let Some(l) = ahead {
                    total += weights.band[k][d - 1].abs() * moment(&r[k], &r[l]);
                }
                if let Some(l) = behind {
                    total += weights.band[l][d - 1].abs() * moment(&r[k], &r[l]);
                }
            }
            if setup.spring[k] > 0.0 {
                total += setup.spring[k] * moment(&r[k], &setup.target[k].matrix());
            }
            total += clamp_pulls.get(k).copied().unwrap_or(0.0);
            let net = 0.5 * g[k].norm();
            if net == 0.0 { 0.0 } else { net / total }
        })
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
    let mut bary = energy::parts(&setup.grid, q, |v| barycentric.weighted(1.0, v));
    let mut rot = energy::parts(&setup.grid, r, |v| rotational.weighted(1.0, v));
    // The clamped end rows are E2's too.
    bary.e2 += setup
        .clamp
        .e2(q, setup.barycenter_targets().clamp, &barycentric);
    rot.e2 += setup
        .clamp
        .e2(r, setup.rotation_targets().clamp, &rotational);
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
