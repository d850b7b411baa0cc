//! Prescribed velocities and accelerations at keys: the clamped end rows of
//! E2 and E3.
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
//!
//! E3 (a key with a twist must then prescribe its acceleration too,
//! [`crate::motion::Problem::check`]) is split at the key alike: the two
//! third-difference rows whose stencils cross the key have weight 0
//! ([`crate::motion::Grid::third_difference_weight`]). On each side, with
//! `l1 = n + s` and `l2 = n + 2 s`:
//! - the ghost `X_{n-s} = 2 X_n - X_l1 + h^2 X''` (the second central
//!   difference at the key is the prescribed `X''`, so the ghost is exact to
//!   `O(h^4)`, as a third difference through it needs) turns the end cell's
//!   row into `T = (D_l1 - X'') / h`: the first difference of the second
//!   differences, whose start `X''` is given. Its weights at the free
//!   nodes sum to zero like the interior rows' (so that a smooth motion
//!   leaves no `1/h^2` residual there), which a one-sided Taylor row
//!   through `X_l1` alone does not: measured, that one does not converge.
//! - the velocity is the constraint that pins `X_l1` at the Taylor
//!   polynomial of the prescribed state,
//!   `X_l1 = X_n + s h X' + h^2 X'' / 2` (the barycenter; the rotation is
//!   `exp(s h [omega]x + h^2 [alpha]x / 2) R_n`, on SO(3) and of the same
//!   expansion): node `l1` is fixed like a key ([`Clamp::pinned`]). It errs
//!   by `O(h^3)`, a velocity off by `O(h^2)`, so the order is kept.
//!
//! With `X_l1` fixed the end row is a spring on `X_l2` alone,
//!
//! `h |T|^2 = (1 / h^5) |X_l2 - T_l2|^2`, `T_l2 = 2 X_l1 - X_n + h^2 X''`,
//!
//! with `X'' = ([alpha]x + [omega]x^2) R` for the rotation (`alpha` the
//! angular acceleration, fixed frame) and
//! `q'' = a + alpha x (R s) + omega x (omega x (R s))` for the barycenter
//! (`a` the body frame origin's acceleration). With E2 too, E2's own spring
//! on the now fixed `X_l1` is a constant: `(2 / h^3) |h^2 X'' / 2|^2`, its
//! end half-cell `(h / 2) |X''|^2`.

use nalgebra::{Matrix3, UnitQuaternion, Vector3};

use super::metric::Metric;
use crate::motion::body::Body;
use crate::motion::energy::{NodeValue, QuadraticForm};
use crate::motion::grid::Grid;
use crate::motion::pose::{Pose, hat};
use crate::motion::problem::Problem;

/// Which energy a clamped end row belongs to.
#[derive(Clone, Copy, Debug, PartialEq)]
pub(in crate::motion) enum Order {
    E2,
    E3,
}

/// One clamped end row: a spring on `node` toward the target pose halves.
#[derive(Clone, Debug)]
pub(in crate::motion) struct ClampSpring {
    pub node: usize,
    /// The energy it is a row of.
    pub order: Order,
    /// `2 / h^3` (E2) or `1 / h^5` (E3): the spring's weight in its energy
    /// (the objective's is `e2` or `e3` times it).
    pub weight: f64,
    pub barycenter: Vector3<f64>,
    pub rotation: Matrix3<f64>,
}

#[derive(Clone, Debug, Default)]
pub(in crate::motion) struct Clamp {
    pub e2: f64,
    pub e3: f64,
    pub springs: Vec<ClampSpring>,
    /// E3's nodes next to a key with a prescribed state, fixed at the
    /// state's Taylor pose (see the module's comment), with that pose.
    pub pinned: Vec<(usize, Pose)>,
}

impl Clamp {
    pub(in crate::motion) fn new(problem: &Problem, grid: &Grid, body: &Body) -> Clamp {
        let s = body.barycenter();
        let mut springs = Vec::new();
        let mut pinned = Vec::new();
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
                // (Also with e2 = 0: the objective weighs it 0, and the
                // reported E2 of the motion keeps its end half-cells.)
                springs.push(ClampSpring {
                    node,
                    order: Order::E2,
                    weight: 2.0 / (h * h * h),
                    barycenter: barycenter + barycenter_rate * (side * h),
                    rotation: rotation + rotation_rate * (side * h),
                });
                if let (true, Some(acceleration), Some(far)) = (
                    problem.energy.e3 != 0.0,
                    twist.acceleration,
                    grid.neighbor(n, 2 * side as isize),
                ) {
                    let omega = hat(&twist.angular_velocity);
                    let rotation_acceleration =
                        (hat(&acceleration.angular) + omega * omega) * rotation;
                    let barycenter_acceleration = acceleration.linear
                        + acceleration.angular.cross(&arm)
                        + twist
                            .angular_velocity
                            .cross(&twist.angular_velocity.cross(&arm));
                    let square = h * h;
                    let near_barycenter = barycenter
                        + barycenter_rate * (side * h)
                        + barycenter_acceleration * (0.5 * square);
                    let turn = UnitQuaternion::from_scaled_axis(
                        twist.angular_velocity * (side * h) + acceleration.angular * (0.5 * square),
                    );
                    let near_rotation = turn * key.pose.rotation;
                    let near = Pose::new(near_rotation, near_barycenter - near_rotation * s);
                    springs.push(ClampSpring {
                        node: far,
                        order: Order::E3,
                        weight: 1.0 / (square * square * h),
                        barycenter: near_barycenter * 2.0 - barycenter
                            + barycenter_acceleration * square,
                        rotation: near.matrix() * 2.0 - rotation + rotation_acceleration * square,
                    });
                    pinned.push((node, near));
                }
            }
        }
        Clamp {
            e2: problem.energy.e2,
            e3: problem.energy.e3,
            springs,
            pinned,
        }
    }

    /// The objective's weight of one spring: its energy's weight times its own.
    pub(in crate::motion) fn weight(&self, spring: &ClampSpring) -> f64 {
        match spring.order {
            Order::E2 => self.e2 * spring.weight,
            Order::E3 => self.e3 * spring.weight,
        }
    }

    /// The rows' part of E2 or E3 (without the weight `e2` or `e3`),
    /// `targets` one per spring.
    pub(in crate::motion) fn part<T: NodeValue>(
        &self,
        order: Order,
        x: &[T],
        targets: &[T],
        metric: &impl Metric<T>,
    ) -> f64 {
        self.springs
            .iter()
            .zip(targets)
            .filter(|(s, _)| s.order == order)
            .map(|(s, target)| metric.weighted(s.weight, &(x[s.node] - *target)))
            .fold(0.0, |a, b| a + b)
    }

    pub(super) fn value<T: NodeValue>(
        &self,
        x: &[T],
        targets: &[T],
        metric: &impl Metric<T>,
    ) -> f64 {
        // (Weighted as a whole, as before E3, so E2 jobs round alike.)
        let e2 = self.e2 * self.part(Order::E2, x, targets, metric);
        if self.e3 == 0.0 {
            e2
        } else {
            e2 + self.e3 * self.part(Order::E3, x, targets, metric)
        }
    }

    pub(super) fn quadratic_part<T: NodeValue>(&self, x: &[T], metric: &impl Metric<T>) -> f64 {
        self.springs
            .iter()
            .map(|s| metric.weighted(self.weight(s), &x[s.node]))
            .fold(0.0, |a, b| a + b)
    }

    pub(super) fn add_half_gradient<T: NodeValue>(&self, x: &[T], targets: &[T], out: &mut [T]) {
        for (s, target) in self.springs.iter().zip(targets) {
            out[s.node] = out[s.node] + (x[s.node] - *target) * self.weight(s);
        }
    }

    pub(super) fn add_weights(&self, weights: &mut QuadraticForm) {
        for s in &self.springs {
            weights.diag[s.node] += self.weight(s);
        }
    }
}
