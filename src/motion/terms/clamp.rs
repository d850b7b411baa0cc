//! Prescribed velocities at keys: the clamped end rows of E2.
//!
//! A key with a twist splits the motion in two, each side ending at the
//! key with the given velocity. Each side's end half-cell is the second
//! difference through a ghost node placed so that the central difference
//! at the key is the prescribed derivative `X'` (X the barycenter or the
//! rotation matrix): on the side of neighbor `l` at step `h` (`s = -1`
//! before the key, `+1` after it), the ghost is `X_g = X_l - 2 s h X'`,
//! and the row `D = (X_l - 2 X_n + X_g) / h^2 = 2 (X_l - T) / h^2` with the
//! target `T = X_n + s h X'`. Weighted by its half-cell `h / 2`, it is a
//! spring on the neighbor alone,
//!
//! `(h / 2) |D|^2 = (2 / h^3) |X_l - T|^2`,
//!
//! in the same two halves of `d^2` as every term (seed, eqs. 2-4):
//! `q' = v + omega x (R s)` for the barycenter (`v` the body frame
//! origin's velocity, `s` the body's barycenter) and `R' = [omega]x R` for
//! the rotation (`omega` in the fixed frame). The key's own row has weight
//! 0 ([`crate::motion::Grid::second_difference_weight`]). The ghost row is
//! `X''(t_n) + O(h)` over a half-cell, so E2 keeps its second order, and
//! the minimizer's velocity at the key converges to the prescribed one.

use nalgebra::{Matrix3, Vector3};

use super::metric::Metric;
use crate::motion::body::Body;
use crate::motion::energy::{NodeValue, QuadraticForm};
use crate::motion::grid::Grid;
use crate::motion::pose::hat;
use crate::motion::problem::Problem;

/// One clamped end row: a spring on `node` toward the target pose halves.
#[derive(Clone, Debug)]
pub(in crate::motion) struct ClampSpring {
    pub node: usize,
    /// `2 / h^3`: the spring's weight in E2 (the objective's is `e2` times it).
    pub weight: f64,
    pub barycenter: Vector3<f64>,
    pub rotation: Matrix3<f64>,
}

#[derive(Clone, Debug, Default)]
pub(in crate::motion) struct Clamp {
    pub e2: f64,
    pub springs: Vec<ClampSpring>,
}

impl Clamp {
    pub(in crate::motion) fn new(problem: &Problem, grid: &Grid, body: &Body) -> Clamp {
        let s = body.barycenter();
        let mut springs = Vec::new();
        for (key, &n) in problem.keys.iter().zip(&grid.key_nodes) {
            let Some(twist) = key.twist else { continue };
            let rotation = key.pose.matrix();
            let arm = rotation * s;
            let barycenter = arm + key.pose.translation;
            let barycenter_rate = twist.velocity + twist.angular_velocity.cross(&arm);
            let rotation_rate = hat(&twist.angular_velocity) * rotation;
            for (side, step) in [(-1.0, grid.step_before(n)), (1.0, grid.step_after(n))] {
                let (Some(h), Some(node)) = (step, grid.neighbor(n, side as isize)) else {
                    continue;
                };
                springs.push(ClampSpring {
                    node,
                    weight: 2.0 / (h * h * h),
                    barycenter: barycenter + barycenter_rate * (side * h),
                    rotation: rotation + rotation_rate * (side * h),
                });
            }
        }
        Clamp {
            e2: problem.energy.e2,
            springs,
        }
    }

    /// The rows' part of E2 (without the weight `e2`), `targets` one per spring.
    pub(in crate::motion) fn e2<T: NodeValue>(
        &self,
        x: &[T],
        targets: &[T],
        metric: &impl Metric<T>,
    ) -> f64 {
        self.springs
            .iter()
            .zip(targets)
            .map(|(s, target)| metric.weighted(s.weight, &(x[s.node] - *target)))
            .fold(0.0, |a, b| a + b)
    }

    pub(super) fn value<T: NodeValue>(
        &self,
        x: &[T],
        targets: &[T],
        metric: &impl Metric<T>,
    ) -> f64 {
        self.e2 * self.e2(x, targets, metric)
    }

    pub(super) fn quadratic_part<T: NodeValue>(&self, x: &[T], metric: &impl Metric<T>) -> f64 {
        self.springs
            .iter()
            .map(|s| metric.weighted(self.e2 * s.weight, &x[s.node]))
            .fold(0.0, |a, b| a + b)
    }

    pub(super) fn add_half_gradient<T: NodeValue>(&self, x: &[T], targets: &[T], out: &mut [T]) {
        for (s, target) in self.springs.iter().zip(targets) {
            out[s.node] = out[s.node] + (x[s.node] - *target) * (self.e2 * s.weight);
        }
    }

    pub(super) fn add_weights(&self, weights: &mut QuadraticForm) {
        for s in &self.springs {
            weights.diag[s.node] += self.e2 * s.weight;
        }
    }
}
