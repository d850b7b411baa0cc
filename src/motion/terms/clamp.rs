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
//! E3, at a key that prescribes its acceleration too (a full state,
//! [`crate::motion::Grid::has_state`]), is split at the key alike: the two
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
//!
//! A key with a velocity and no acceleration under E3 splits no third
//! difference: the minimizer keeps a continuous `X''` and `X'''` there
//! (its natural conditions; only `X''''` jumps), and at an open end only
//! `X''' = 0`. The velocity is then one row of E3 of its own, the
//! quadratic's derivative at the key through the key's node and two
//! neighbors (`n - 1, n, n + 1`, or the two after or before an open end),
//! `Y = sum_j a_j X_j`, exact for quadratics on uneven steps:
//!
//! `E3 += (40 / (h^2 L)) |Y - X'|^2`, `h` half the three nodes' span, `L`
//! the mean key interval (which keeps the row in E3's units).
//!
//! Why `1 / h^2` and not as stiff as E3's own rows (`1 / h^3` here): on
//! rotation matrices `Y` has an `O(h^2)` part normal to SO(3), set by the
//! acceleration at the key, which no pose can remove; a row of weight
//! `1 / h^p` then pulls that acceleration off by `O(h^(4-p))`, while it
//! holds the velocity to `O(h^p)`. Only `p = 2` keeps both at second
//! order. Measured (a gripper through a velocity at an inner key, 8 to 256
//! steps): with `1 / h^3` the rotations' refinement ratios fell 3.8, 3.1,
//! 2.9, 2.7, to first order; with `1 / h^2` they stay at 3.6-3.8 and the
//! barycenter's at 3.8-4.0 against the quintic spline with that slope. The
//! factor 40 is a measured middle: 4 leaves a large error on coarse grids,
//! 400 and up approaches the hard constraint, whose barycenter errs about
//! half as much and whose rotations refine more slowly at first. Its two
//! free nodes are at most two apart, inside E3's band.

use nalgebra::{Matrix3, UnitQuaternion, Vector3};

use super::metric::Metric;
use crate::motion::body::Body;
use crate::motion::energy::{NodeValue, Nodes, QuadraticForm};
use crate::motion::grid::Grid;
use crate::motion::pose::{Pose, hat};
use crate::motion::problem::Problem;

/// Which energy a clamped end row belongs to.
#[derive(Clone, Copy, Debug, PartialEq)]
pub(in crate::motion) enum Order {
    E2,
    E3,
}

/// One clamped end row, `c X_node (+ c' X_partner) - T`, with the target
/// `T` in its two halves: a spring on `node` (`c = 1`) for the end rows, a
/// row on two nodes for a velocity alone under E3.
#[derive(Clone, Debug)]
pub(in crate::motion) struct ClampSpring {
    pub node: usize,
    /// `c`: 1 but for a velocity row.
    pub coefficient: f64,
    /// A velocity row's second free node, its coefficient and how many
    /// nodes after `node` it is (wrapping when closed).
    pub partner: Option<(usize, f64, usize)>,
    /// The energy it is a row of.
    pub order: Order,
    /// `2 / h^3` (E2), `1 / h^5` (E3's end row) or `40 / (h^2 L)` (the
    /// velocity row): the row's weight in its energy (the objective's is `e2` or
    /// `e3` times it).
    pub weight: f64,
    pub barycenter: Vector3<f64>,
    pub rotation: Matrix3<f64>,
}

impl ClampSpring {
    /// A spring on one node toward a target.
    fn on(node: usize, order: Order, weight: f64, target: (Vector3<f64>, Matrix3<f64>)) -> Self {
        ClampSpring {
            node,
            coefficient: 1.0,
            partner: None,
            order,
            weight,
            barycenter: target.0,
            rotation: target.1,
        }
    }

    /// The row's nodal part `c X_node (+ c' X_partner)`.
    pub(in crate::motion) fn at<T: NodeValue>(&self, x: &(impl Nodes<T> + ?Sized)) -> T {
        let own = x[self.node] * self.coefficient;
        match self.partner {
            None => own,
            Some((l, c, _)) => own + x[l] * c,
        }
    }
}

/// The velocity row's factor (see the module's comment).
const VELOCITY_ROW_STIFFNESS: f64 = 40.0;

/// The weights `a_j` of the derivative at 0 of the quadratic through the
/// values at `offsets` (times from the key; one of them 0).
fn derivative_weights(offsets: [f64; 3]) -> [f64; 3] {
    std::array::from_fn(|i| {
        let (j, k) = ((i + 1) % 3, (i + 2) % 3);
        let (di, dj, dk) = (offsets[i], offsets[j], offsets[k]);
        // d/dt of (t - dj)(t - dk) / ((di - dj)(di - dk)) at t = 0.
        -(dj + dk) / ((di - dj) * (di - dk))
    })
}

#[derive(Clone, Debug, Default)]
pub(in crate::motion) struct Clamp {
    pub e2: f64,
    pub e3: f64,
    pub springs: Vec<ClampSpring>,
    /// E3's nodes next to a key with a prescribed state, fixed at the
    /// state's Taylor pose (see the module's comment), with that pose.
    pub pinned: Vec<(usize, Pose)>,
    /// The velocity rows as three-node stencils for the square-root
    /// systems' row blocks: the middle node, the coefficients on it and its
    /// two neighbors (0 on the key's own, fixed node) and the row's weight in
    /// E3; ascending by middle node.
    pub velocity_stencils: Vec<(usize, [f64; 3], f64)>,
}

impl Clamp {
    pub(in crate::motion) fn new(problem: &Problem, grid: &Grid, body: &Body) -> Clamp {
        let s = body.barycenter();
        let mut springs = Vec::new();
        let mut pinned = Vec::new();
        let mut velocity_stencils = Vec::new();
        let mean_interval = {
            let (sum, count) = problem
                .intervals()
                .fold((0.0, 0), |(s, c), l| (s + l, c + 1));
            sum / count as f64
        };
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
                springs.push(ClampSpring::on(
                    node,
                    Order::E2,
                    2.0 / (h * h * h),
                    (
                        barycenter + barycenter_rate * (side * h),
                        rotation + rotation_rate * (side * h),
                    ),
                ));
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
                    springs.push(ClampSpring::on(
                        far,
                        Order::E3,
                        1.0 / (square * square * h),
                        (
                            near_barycenter * 2.0 - barycenter + barycenter_acceleration * square,
                            near.matrix() * 2.0 - rotation + rotation_acceleration * square,
                        ),
                    ));
                    pinned.push((node, near));
                }
            }
            if problem.energy.e3 != 0.0 && twist.acceleration.is_none() {
                let row = velocity_row(
                    grid,
                    mean_interval,
                    n,
                    (barycenter, rotation),
                    (barycenter_rate, rotation_rate),
                );
                if let Some((spring, (middle, coefficients))) = row {
                    velocity_stencils.push((middle, coefficients, spring.weight));
                    springs.push(spring);
                }
            }
        }
        velocity_stencils.sort_by_key(|v| v.0);
        Clamp {
            e2: problem.energy.e2,
            e3: problem.energy.e3,
            springs,
            pinned,
            velocity_stencils,
        }
    }

    /// Whether a row couples two nodes, and how far apart (at most 2).
    pub(in crate::motion) fn bandwidth(&self) -> usize {
        self.springs
            .iter()
            .filter_map(|s| s.partner.map(|(_, _, d)| d))
            .max()
            .unwrap_or(0)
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
        x: &(impl Nodes<T> + ?Sized),
        targets: &[T],
        metric: &impl Metric<T>,
    ) -> f64 {
        self.springs
            .iter()
            .zip(targets)
            .filter(|(s, _)| s.order == order)
            .map(|(s, target)| metric.weighted(s.weight, &(s.at(x) - *target)))
            .fold(0.0, |a, b| a + b)
    }

    pub(super) fn value<T: NodeValue>(
        &self,
        x: &(impl Nodes<T> + ?Sized),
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

    pub(super) fn quadratic_part<T: NodeValue>(
        &self,
        x: &(impl Nodes<T> + ?Sized),
        metric: &impl Metric<T>,
    ) -> f64 {
        self.springs
            .iter()
            .map(|s| metric.weighted(self.weight(s), &s.at(x)))
            .fold(0.0, |a, b| a + b)
    }

    pub(super) fn add_half_gradient<T: NodeValue>(
        &self,
        x: &(impl Nodes<T> + ?Sized),
        targets: &[T],
        out: &mut [T],
    ) {
        for (s, target) in self.springs.iter().zip(targets) {
            let pull = (s.at(x) - *target) * self.weight(s);
            out[s.node] = out[s.node] + pull * s.coefficient;
            if let Some((l, c, _)) = s.partner {
                out[l] = out[l] + pull * c;
            }
        }
    }

    /// The Hessian weights of the one-node rows (`!coupled`: the square-root
    /// systems' diagonal rows) or of the velocity rows (`coupled`).
    pub(in crate::motion) fn add_weights_where(&self, weights: &mut QuadraticForm, coupled: bool) {
        for s in self
            .springs
            .iter()
            .filter(|s| s.partner.is_some() == coupled)
        {
            let w = self.weight(s);
            weights.diag[s.node] += w * s.coefficient * s.coefficient;
            if let Some((l, c, d)) = s.partner {
                weights.diag[l] += w * c * c;
                weights.band[s.node][d - 1] += w * s.coefficient * c;
            }
        }
    }

    pub(super) fn add_weights(&self, weights: &mut QuadraticForm) {
        self.add_weights_where(weights, false);
        self.add_weights_where(weights, true);
    }
}

/// The velocity row of a key at node `n` with a velocity alone under E3
/// (see the module's comment): the derivative at the key of the quadratic
/// through its node and two neighbors, toward the key's `X'`, with the key's
/// own (fixed) node moved into the target. `key` and `rate` are `X` and
/// `X'` at the key in the two halves (barycenter, rotation matrix). With it
/// the row as a stencil on its middle node and that node's neighbors (0 on
/// the key's). `None` where the grid has no two nodes on either side.
fn velocity_row(
    grid: &Grid,
    interval: f64,
    n: usize,
    key: (Vector3<f64>, Matrix3<f64>),
    rate: (Vector3<f64>, Matrix3<f64>),
) -> Option<(ClampSpring, (usize, [f64; 3]))> {
    let node = |offset: isize| grid.neighbor(n, offset);
    // The stencil's first node relative to the key: centered where there
    // are nodes on both sides, else the two after (before) an open end.
    let first: isize = match (node(-1), node(1)) {
        (Some(_), Some(_)) => -1,
        (None, Some(_)) => 0,
        (Some(_), None) => -2,
        (None, None) => return None,
    };
    let nodes = [node(first)?, node(first + 1)?, node(first + 2)?];
    // Node times from the key's by the steps between them.
    let mut offsets = [0.0; 3];
    let key_at = (-first) as usize;
    for j in key_at + 1..3 {
        offsets[j] = offsets[j - 1] + grid.step_after(nodes[j - 1])?;
    }
    for j in (0..key_at).rev() {
        offsets[j] = offsets[j + 1] - grid.step_after(nodes[j])?;
    }
    let a = derivative_weights(offsets);
    let half_span = 0.5 * (offsets[2] - offsets[0]);
    let free: Vec<usize> = (0..3).filter(|&j| j != key_at).collect();
    let (i, k) = (free[0], free[1]);
    let mut stencil = a;
    stencil[key_at] = 0.0;
    let spring = ClampSpring {
        node: nodes[i],
        coefficient: a[i],
        partner: Some((nodes[k], a[k], k - i)),
        order: Order::E3,
        weight: VELOCITY_ROW_STIFFNESS / (half_span * half_span * interval),
        barycenter: rate.0 - key.0 * a[key_at],
        rotation: rate.1 - key.1 * a[key_at],
    };
    Some((spring, (nodes[1], stencil)))
}
