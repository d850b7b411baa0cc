//! The solved motion, evaluated at any time with velocities.
//!
//! Between nodes `k` and `k + 1` the barycenter is the cubic Hermite
//! interpolant of node barycenters and velocities, and the rotation is
//! `R_k exp([Omega(s)]x)` with `Omega` the cubic Hermite curve in the Lie
//! algebra from 0 to `phi_k = log(R_k^T R_{k+1})` whose end tangents match the
//! node angular velocities (through the right Jacobian of SO(3)). Both are C1,
//! hit the nodes exactly, and the rotation stays orthonormal. Node velocities
//! are second-order three-point differences.

use nalgebra::{UnitQuaternion, Vector3};

use super::body::Body;
use super::energy::Energies;
use super::grid::Grid;
use super::pose::{Pose, right_jacobian, right_jacobian_inverse};
use super::problem::{Key, Problem};
use super::refinement::EstimatedError;
use super::report::Convergence;

/// The motion at one time.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Sample {
    pub time: f64,
    pub pose: Pose,
    /// The velocity of the body frame's origin (the point the translation moves).
    pub velocity: Vector3<f64>,
    /// The angular velocity in the fixed frame.
    pub angular_velocity: Vector3<f64>,
}

/// A solved motion: node poses on the grid, energies and the run's report.
#[derive(Clone, Debug)]
pub struct Solution {
    pub body: Body,
    pub keys: Vec<Key>,
    pub grid: Grid,
    /// One pose per node (one period, no repeated first node, when closed).
    pub nodes: Vec<Pose>,
    pub energies: Energies,
    /// RMS feature-point distance of the motion from each key.
    pub key_deviations: Vec<f64>,
    pub convergence: Convergence,
    /// The discretization error, estimated from the grid of half the steps
    /// (`None` where there is none: one step per key interval).
    pub estimated_error: Option<EstimatedError>,
    /// Barycenter at each node.
    barycenters: Vec<Vector3<f64>>,
    /// Barycenter velocity at each node.
    barycenter_velocities: Vec<Vector3<f64>>,
    /// `log(R_k^T R_{k+1})` for each step.
    relative_rotations: Vec<Vector3<f64>>,
    /// Body-frame angular velocity at each node.
    angular_velocities: Vec<Vector3<f64>>,
}

/// The derivative at a node from its neighbors' differences: the three-point
/// formula inside, its one-sided second-order variant at open ends.
fn node_derivatives(grid: &Grid, secants: &[Vector3<f64>]) -> Vec<Vector3<f64>> {
    let n = grid.len();
    let inner = |k: usize| -> Option<Vector3<f64>> {
        let (hb, ha) = (grid.step_before(k)?, grid.step_after(k)?);
        let before = secants[grid.neighbor(k, -1)?];
        Some((secants[k] * hb + before * ha) / (ha + hb))
    };
    (0..n)
        .map(|k| {
            inner(k).unwrap_or_else(|| {
                if n < 3 {
                    // Two nodes: the only slope there is.
                    secants[0]
                } else if k == 0 {
                    secants[0] * 2.0 - inner(1).unwrap_or(secants[0])
                } else {
                    secants[n - 2] * 2.0 - inner(n - 2).unwrap_or(secants[n - 2])
                }
            })
        })
        .collect()
}

/// Cubic Hermite basis at `s` in [0, 1]: values and derivatives (per unit s).
fn hermite(s: f64) -> ([f64; 4], [f64; 4]) {
    let s2 = s * s;
    let s3 = s2 * s;
    (
        [
            2.0 * s3 - 3.0 * s2 + 1.0,
            s3 - 2.0 * s2 + s,
            -2.0 * s3 + 3.0 * s2,
            s3 - s2,
        ],
        [
            6.0 * s2 - 6.0 * s,
            3.0 * s2 - 4.0 * s + 1.0,
            -6.0 * s2 + 6.0 * s,
            3.0 * s2 - 2.0 * s,
        ],
    )
}

impl Solution {
    pub(super) fn new(
        problem: &Problem,
        grid: Grid,
        nodes: Vec<Pose>,
        energies: Energies,
        key_deviations: Vec<f64>,
        convergence: Convergence,
    ) -> Solution {
        let body = problem.body.clone();
        let barycenters: Vec<Vector3<f64>> = nodes.iter().map(|p| body.barycenter_at(p)).collect();
        let next = |k: usize| grid.neighbor(k, 1).expect("every step has an end node");
        let barycenter_secants: Vec<Vector3<f64>> = grid
            .steps
            .iter()
            .enumerate()
            .map(|(k, h)| (barycenters[next(k)] - barycenters[k]) / *h)
            .collect();
        let relative_rotations: Vec<Vector3<f64>> = (0..grid.steps.len())
            .map(|k| (nodes[k].rotation.inverse() * nodes[next(k)].rotation).scaled_axis())
            .collect();
        let rotation_secants: Vec<Vector3<f64>> = relative_rotations
            .iter()
            .zip(&grid.steps)
            .map(|(phi, h)| phi / *h)
            .collect();
        let (barycenter_velocities, angular_velocities) = if grid.steps.is_empty() {
            (
                vec![Vector3::zeros(); nodes.len()],
                vec![Vector3::zeros(); nodes.len()],
            )
        } else {
            (
                node_derivatives(&grid, &barycenter_secants),
                node_derivatives(&grid, &rotation_secants),
            )
        };
        Solution {
            body,
            keys: problem.keys.clone(),
            grid,
            nodes,
            energies,
            key_deviations,
            convergence,
            estimated_error: None,
            barycenters,
            barycenter_velocities,
            relative_rotations,
            angular_velocities,
        }
    }

    /// The time span: `[t_first, t_last]`, or one period for a closed motion.
    pub fn range(&self) -> (f64, f64) {
        self.grid.range()
    }

    /// The motion at time `t` (clamped into [`Solution::range`]).
    pub fn sample(&self, t: f64) -> Sample {
        let (start, end) = self.range();
        let t = if t.is_nan() {
            start
        } else {
            t.clamp(start, end)
        };
        let times = &self.grid.times;
        let k = times.partition_point(|&tau| tau <= t).saturating_sub(1);
        let Some(h) = self.grid.step_after(k) else {
            // The last node of an open motion (or a single node).
            let pose = self.nodes[k];
            return self.compose(
                t,
                pose.rotation,
                self.barycenters[k],
                self.barycenter_velocities[k],
                self.angular_velocities[k],
            );
        };
        let l = self.grid.neighbor(k, 1).expect("step has an end node");
        let s = ((t - times[k]) / h).clamp(0.0, 1.0);
        let (value, slope) = hermite(s);
        let q = self.barycenters[k] * value[0]
            + self.barycenter_velocities[k] * (h * value[1])
            + self.barycenters[l] * value[2]
            + self.barycenter_velocities[l] * (h * value[3]);
        let q_dot = (self.barycenters[k] * slope[0]
            + self.barycenter_velocities[k] * (h * slope[1])
            + self.barycenters[l] * slope[2]
            + self.barycenter_velocities[l] * (h * slope[3]))
            / h;
        let phi = self.relative_rotations[k];
        let start_tangent = self.angular_velocities[k] * h;
        let end_tangent = right_jacobian_inverse(&phi) * self.angular_velocities[l] * h;
        let omega = start_tangent * value[1] + phi * value[2] + end_tangent * value[3];
        let omega_slope = start_tangent * slope[1] + phi * slope[2] + end_tangent * slope[3];
        let rotation = self.nodes[k].rotation * UnitQuaternion::from_scaled_axis(omega);
        let body_angular_velocity = right_jacobian(&omega) * omega_slope / h;
        self.compose(t, rotation, q, q_dot, body_angular_velocity)
    }

    /// A sample from the barycenter's position and velocity and the rotation
    /// with its body-frame angular velocity.
    fn compose(
        &self,
        time: f64,
        rotation: UnitQuaternion<f64>,
        barycenter: Vector3<f64>,
        barycenter_velocity: Vector3<f64>,
        body_angular_velocity: Vector3<f64>,
    ) -> Sample {
        let arm = rotation * self.body.barycenter();
        let angular_velocity = rotation * body_angular_velocity;
        Sample {
            time,
            pose: Pose::new(rotation, barycenter - arm),
            velocity: barycenter_velocity - angular_velocity.cross(&arm),
            angular_velocity,
        }
    }
}
