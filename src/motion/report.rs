//! The convergence report of a run: why it ended, its history, and the
//! optimality measures of the motion it returns (seed, Theorems 1 and 3: at
//! an optimum the force system at every free node is in equilibrium).

use std::time::Duration;

use nalgebra::{Matrix3, Vector3};

use super::energy::{self, Energies, Nodes};
use super::pose::vee;
use super::rotations::{KeyRotation, RotationMatrices};
use super::setup::Setup;
use super::terms::{Barycentric, FitSpring, Metric, Order};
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
pub(super) fn max_imbalance(setup: &Setup<'_>, g: &[Vector3<f64>]) -> f64 {
    let (grid, fixed) = (&setup.grid, &setup.fixed);
    (0..g.len())
        .take_while(|&k| setup.watch.stopped_at(k).is_none())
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
/// leaves, whatever the grid or the units. (The term `L_kk R_k` has no moment;
/// nor has `R_k` itself, so a neighbor's moment is that of its difference
/// from `R_k`, formed from the quaternions to rounding of itself where the
/// two are close.)
pub(super) fn relative_imbalance(
    setup: &Setup<'_>,
    r: &RotationMatrices,
    g: &[Vector3<f64>],
) -> f64 {
    relative_imbalance_into(setup, r, g, &mut Vec::new())
}

/// [`relative_imbalance`], the pulls toward targets summed in `pulls`
/// (memory only).
pub(super) fn relative_imbalance_into(
    setup: &Setup<'_>,
    r: &RotationMatrices,
    g: &[Vector3<f64>],
    pulls: &mut Vec<f64>,
) -> f64 {
    let j = setup.second_moment;
    let moment = |rk: &Matrix3<f64>, a: &Matrix3<f64>| {
        let m = rk.tr_mul(a) * j;
        vee(&(m - m.transpose())).norm()
    };
    let weights = &setup.objective.weights;
    let grid = &setup.grid;
    // The pulls toward targets, node by node: the fit's springs (a key
    // between nodes pulls on both by their weights) and the clamped end rows.
    pulls.clear();
    pulls.resize(r.len(), 0.0);
    let targets = setup.rotation_targets();
    // (A rotation has no moment about itself: a pull's moment at node `k`
    // is that of its target's offset from `R_k`, formed from the
    // quaternions.)
    for (s, p) in setup.objective.fit().springs.iter().zip(targets.keys) {
        let offset = r.offset(s.node, p);
        match s.next {
            None => pulls[s.node] += s.weight * moment(&r[s.node], &offset),
            Some((l, a)) => {
                pulls[s.node] += s.weight * (1.0 - a) * moment(&r[s.node], &offset);
                let beyond = offset + r.step(s.node, l);
                pulls[l] += s.weight * a * moment(&r[l], &beyond);
            }
        }
    }
    for s in &setup.clamp.springs {
        // Node `k`'s row pull is `w c_k (sum_j c_j R_j - T)`.
        let w = setup.clamp.weight(s);
        pulls[s.node] += w * s.coefficient.abs() * moment(&r[s.node], &s.rotation);
        if let Some((l, c, _)) = s.partner {
            let between = w * (s.coefficient * c).abs();
            let apart = r.between(&setup.grid, l, s.node as isize - l as isize);
            pulls[l] += w * c.abs() * moment(&r[l], &s.rotation) + between * moment(&r[l], &apart);
            pulls[s.node] += between * moment(&r[s.node], &-apart);
        }
    }
    (0..r.len())
        .take_while(|&k| setup.watch.stopped_at(k).is_none())
        .filter(|&k| !setup.fixed[k])
        .map(|k| {
            let mut total = 0.0;
            for d in 1..=weights.bandwidth {
                let ahead = grid.neighbor(k, d as isize);
                let behind = grid.neighbor(k, -(d as isize));
                if ahead.is_some() {
                    total += weights.band[k][d - 1].abs() * moment(&r[k], &r.span(grid, k, d));
                }
                if let Some(l) = behind {
                    total += weights.band[l][d - 1].abs() * moment(&r[k], &-r.span(grid, l, d));
                }
            }
            total += pulls[k];
            let net = 0.5 * g[k].norm();
            if net == 0.0 { 0.0 } else { net / total }
        })
        .fold(0.0, f64::max)
}

/// The largest `|R^T R - 1|` over the node rotations.
pub(super) fn constraint_violation(setup: &Setup<'_>, rotations: &[Matrix3<f64>]) -> f64 {
    (0..rotations.len())
        .take_while(|&k| setup.watch.stopped_at(k).is_none())
        .map(|k| (rotations[k].tr_mul(&rotations[k]) - Matrix3::identity()).norm())
        .fold(0.0, f64::max)
}

/// The energies of the solved motion, each part reported apart.
pub(super) fn energies(setup: &Setup<'_>, q: &[Vector3<f64>], r: &RotationMatrices) -> Energies {
    let body = &setup.problem.body;
    let barycentric = Barycentric { mass: body.mass() };
    let rotational = setup.rotational();
    let watch = &setup.watch;
    let mut bary = energy::parts(&setup.grid, q, |v| barycentric.weighted(1.0, v), watch);
    let mut rot = energy::parts(&setup.grid, r, |v| rotational.weighted(1.0, v), watch);
    // The clamped end rows are E2's and E3's too.
    let (bary_clamp, rot_clamp) = (
        setup.barycenter_targets().clamp,
        setup.rotation_targets().clamp,
    );
    bary.e2 += setup.clamp.part(Order::E2, q, bary_clamp, &barycentric);
    rot.e2 += setup.clamp.part(Order::E2, r, rot_clamp, &rotational);
    let weights = setup.problem.energy;
    let (bary_e3, rot_e3) = if weights.e3 != 0.0 {
        (
            energy::jerk(&setup.grid, q, |v| barycentric.weighted(1.0, v), watch)
                + setup.clamp.part(Order::E3, q, bary_clamp, &barycentric),
            energy::jerk(&setup.grid, r, |v| rotational.weighted(1.0, v), watch)
                + setup.clamp.part(Order::E3, r, rot_clamp, &rotational),
        )
    } else {
        (0.0, 0.0)
    };
    // `d^2` in its two halves (seed, eqs. 2-4), at the keys' times.
    let fit_term = setup.objective.fit();
    let fit = fit_term.value(q, setup.barycenter_targets().keys, &barycentric)
        + fit_term.value(r, setup.rotation_targets().keys, &rotational);
    let e1 = bary.e1 + rot.e1;
    let e2 = bary.e2 + rot.e2;
    let e3 = bary_e3 + rot_e3;
    Energies {
        objective: weights.e3 * e3 + weights.e2 * e2 + weights.e1 * e1 + fit,
        e1,
        e2,
        e2_barycentric: bary.e2,
        e2_rotational: rot.e2,
        e3,
        e3_barycentric: bary_e3,
        e3_rotational: rot_e3,
        fit,
    }
}

/// The RMS feature-point distance of the motion from each key,
/// `sqrt(d^2(X(t_i), P_i) / m)`, with the motion at the key's time as the
/// fit takes it ([`super::grid::Grid::key_stencil`]).
pub(super) fn key_deviations(
    setup: &Setup<'_>,
    q: &[Vector3<f64>],
    r: &RotationMatrices,
) -> Vec<f64> {
    let body = &setup.problem.body;
    let barycentric = Barycentric { mass: body.mass() };
    let rotational = setup.rotational();
    setup
        .problem
        .keys
        .iter()
        .enumerate()
        .map(|(i, key)| {
            let (node, next) = setup.grid.key_stencil(i);
            let spring = FitSpring {
                key: i,
                weight: 1.0,
                node,
                next,
            };
            let d2 = barycentric
                .weighted(1.0, &spring.deviation(q, &body.barycenter_at(&key.pose)))
                + rotational.weighted(
                    1.0,
                    &spring.deviation(r, &KeyRotation::new(&key.pose.rotation)),
                );
            (d2.max(0.0) / body.mass()).sqrt()
        })
        .collect()
}
