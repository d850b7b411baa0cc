//! Prescribed velocities at keys (issue 9, part 1), checked independently:
//! the barycenter against clamped cubic splines computed here (in the slope
//! form, not the solver's curvature form), the twist against the samples
//! and against the nodes' own difference quotients under refinement, the
//! rotations' second-order convergence, and Newton's convergence from the
//! default guess with near half-turn keys.

mod motion_support;

use motion_design::motion::{Key, Problem, Solution, Twist};
use motion_support::*;
use nalgebra::{DMatrix, DVector, UnitQuaternion, Vector3};

/// The C2 cubic through `values` at `times` with the slope `start` at the
/// first knot and `end` at the last: the unknown slopes `m_i` at the inner
/// knots solve `h_i m_{i-1} + 2 (h_{i-1} + h_i) m_i + h_{i-1} m_{i+1}
/// = 3 (h_i d_{i-1} + h_{i-1} d_i)` (`d` the chords' slopes), the
/// condition that the Hermite pieces' second derivatives agree.
struct Clamped {
    times: Vec<f64>,
    values: Vec<Vector3<f64>>,
    slopes: Vec<Vector3<f64>>,
}

impl Clamped {
    fn new(times: &[f64], values: &[Vector3<f64>], start: Vector3<f64>, end: Vector3<f64>) -> Self {
        let n = times.len();
        let h: Vec<f64> = times.windows(2).map(|w| w[1] - w[0]).collect();
        let d: Vec<Vector3<f64>> = (0..n - 1)
            .map(|i| (values[i + 1] - values[i]) / h[i])
            .collect();
        let mut a = DMatrix::<f64>::zeros(n, n);
        let mut rhs = vec![DVector::<f64>::zeros(n); 3];
        a[(0, 0)] = 1.0;
        a[(n - 1, n - 1)] = 1.0;
        for c in 0..3 {
            rhs[c][0] = start[c];
            rhs[c][n - 1] = end[c];
        }
        for i in 1..n - 1 {
            a[(i, i - 1)] = h[i];
            a[(i, i)] = 2.0 * (h[i - 1] + h[i]);
            a[(i, i + 1)] = h[i - 1];
            let r = (d[i - 1] * h[i] + d[i] * h[i - 1]) * 3.0;
            for c in 0..3 {
                rhs[c][i] = r[c];
            }
        }
        let lu = a.lu();
        let columns: Vec<DVector<f64>> = rhs.iter().map(|r| lu.solve(r).unwrap()).collect();
        Clamped {
            times: times.to_vec(),
            values: values.to_vec(),
            slopes: (0..n)
                .map(|i| Vector3::new(columns[0][i], columns[1][i], columns[2][i]))
                .collect(),
        }
    }

    /// The Hermite cubic of the knot interval holding `t`.
    fn at(&self, t: f64) -> Vector3<f64> {
        let i = self
            .times
            .partition_point(|&ti| ti <= t)
            .saturating_sub(1)
            .min(self.times.len() - 2);
        let h = self.times[i + 1] - self.times[i];
        let s = (t - self.times[i]) / h;
        let (s2, s3) = (s * s, s * s * s);
        self.values[i] * (2.0 * s3 - 3.0 * s2 + 1.0)
            + self.slopes[i] * (h * (s3 - 2.0 * s2 + s))
            + self.values[i + 1] * (-2.0 * s3 + 3.0 * s2)
            + self.slopes[i + 1] * (h * (s3 - s2))
    }
}

/// The barycenter velocity a twist gives: `q' = v + omega x (R s)`.
fn barycenter_rate(points: &Points, key: &Key) -> Vector3<f64> {
    let (_, s, _) = moments(points);
    let twist = key.twist.expect("a twist");
    twist.velocity + twist.angular_velocity.cross(&(key.pose.rotation * s))
}

fn rest() -> Option<Twist> {
    Some(Twist {
        velocity: Vector3::zeros(),
        angular_velocity: Vector3::zeros(),
        acceleration: None,
    })
}

/// Five keys, open, from rest to rest with a moving twist at key 2.
fn handover(steps: usize) -> (Points, Problem) {
    let points = gripper_points();
    let mut keys = random_keys(&mut Rng(7), 5, 1.2);
    keys[0].twist = rest();
    keys[2].twist = Some(Twist {
        velocity: Vector3::new(1.5, -0.5, 0.8),
        angular_velocity: Vector3::new(0.3, 0.9, -0.4),
        acceleration: None,
    });
    keys[4].twist = rest();
    let problem = problem(&points, keys, E2, None, steps);
    (points, problem)
}

/// The largest distance of the node barycenters from the clamped splines
/// through the key barycenters, split at key 2.
fn clamped_error(points: &Points, problem: &Problem, solution: &Solution) -> f64 {
    let (_, s, _) = moments(points);
    let keys = &problem.keys;
    let q: Vec<Vector3<f64>> = keys
        .iter()
        .map(|k| k.pose.rotation * s + k.pose.translation)
        .collect();
    let times: Vec<f64> = keys.iter().map(|k| k.time).collect();
    let rates: Vec<Vector3<f64>> = [0, 2, 4]
        .iter()
        .map(|&i| barycenter_rate(points, &keys[i]))
        .collect();
    let left = Clamped::new(&times[..3], &q[..3], rates[0], rates[1]);
    let right = Clamped::new(&times[2..], &q[2..], rates[1], rates[2]);
    let nodes = barycenters(points, &solution.nodes);
    solution
        .grid
        .times
        .iter()
        .zip(&nodes)
        .map(|(&t, q)| {
            let spline = if t <= times[2] { &left } else { &right };
            (q - spline.at(t)).norm()
        })
        .fold(0.0, f64::max)
}

#[test]
fn the_barycenter_is_the_clamped_spline_and_refines_at_second_order() {
    let mut errors = Vec::new();
    for steps in [16, 32, 64] {
        let (points, problem) = handover(steps);
        let solution = solved(&problem);
        errors.push(clamped_error(&points, &problem, &solution));
    }
    assert!(errors[2] < 1e-3, "{}", scientific(&errors));
    assert_ratios("barycenter against the clamped spline", &errors, 3.5, 4.5);
}

#[test]
fn the_samples_have_the_twist_at_its_key_and_the_nodes_converge_to_it() {
    let mut misses = Vec::new();
    for steps in [16, 32, 64] {
        let (_, problem) = handover(steps);
        let solution = solved(&problem);
        for key in problem.keys.iter().filter(|k| k.twist.is_some()) {
            let twist = key.twist.unwrap();
            let at = solution.sample(key.time);
            // The samples take the twist exactly (their splines are clamped).
            assert!((at.velocity - twist.velocity).norm() < 1e-9, "{at:?}");
            assert!(
                (at.angular_velocity - twist.angular_velocity).norm() < 1e-9,
                "{at:?}"
            );
            assert!(at.pose.rotation.angle_to(&key.pose.rotation) < 1e-12);
            assert!((at.pose.translation - key.pose.translation).norm() < 1e-12);
        }
        // The nodes' own one-sided second-order difference after the
        // interior key, an estimate of the discrete motion's angular
        // velocity there: with `phi_k = log(R_{n+k} R_n^-1) = k h omega +
        // (k h)^2 alpha / 2 + O(h^3)`, `(4 phi_1 - phi_2) / 2h = omega +
        // O(h^2)`. (A central difference would be first order: the
        // minimizer's acceleration jumps at a twist.)
        let n = solution.grid.key_nodes[2];
        let at = |k: usize| {
            (solution.nodes[n + k].rotation * solution.nodes[n].rotation.inverse()).scaled_axis()
        };
        let h = solution.grid.times[n + 1] - solution.grid.times[n];
        let turn = (at(1) * 4.0 - at(2)) / (2.0 * h);
        misses.push((turn - problem.keys[2].twist.unwrap().angular_velocity).norm());
    }
    assert!(misses[2] < 1e-2, "{}", scientific(&misses));
    assert_ratios(
        "angular velocity at the key from the nodes",
        &misses,
        3.3,
        4.7,
    );
}

#[test]
fn rotations_refine_at_second_order_with_twists() {
    let solutions: Vec<Solution> = [16, 32, 64, 128]
        .iter()
        .map(|&steps| solved(&handover(steps).1))
        .collect();
    // Successive differences at the coarsest grid's nodes.
    let differences = rotation_differences(&solutions);
    assert_ratios("rotations", &differences, 3.3, 4.7);
}

#[test]
fn rest_to_rest_through_near_half_turns_converges_fast() {
    let points = gripper_points();
    let axis = Vector3::new(0.2, 1.0, 0.4).normalize();
    let keys: Vec<Key> = (0..4)
        .map(|i| Key {
            time: i as f64,
            pose: motion_design::motion::Pose::new(
                UnitQuaternion::from_scaled_axis(axis * (179f64.to_radians() * i as f64)),
                Vector3::new(i as f64, 0.5 * (i as f64).sin(), 0.0),
            ),
            weight: None,
            twist: if i == 0 || i == 3 { rest() } else { None },
        })
        .collect();
    for period in [None, Some(4.0)] {
        let problem = problem(&points, keys.clone(), E2, period, 32);
        let solution = solved(&problem);
        let c = &solution.convergence;
        assert!(c.iterations <= 30, "{period:?}: {:?}", c.history);
        assert!(
            c.relative_imbalance <= 1e-9,
            "{period:?}: {}",
            c.relative_imbalance
        );
        for key in [&keys[0], &keys[3]] {
            let at = solution.sample(key.time);
            assert!(at.velocity.norm() < 1e-9 && at.angular_velocity.norm() < 1e-9);
        }
        // The objective never rose.
        for pair in c.history.windows(2) {
            assert!(pair[1].objective <= pair[0].objective * (1.0 + 1e-12));
        }
    }
}

#[test]
fn a_closed_motion_with_a_twist_is_continuous_round_the_seam() {
    let points = gripper_points();
    let mut keys = random_keys(&mut Rng(11), 4, 1.0);
    keys[1].twist = Some(Twist {
        velocity: Vector3::new(0.0, 1.0, 0.5),
        angular_velocity: Vector3::new(0.5, 0.0, -0.2),
        acceleration: None,
    });
    let period = keys[3].time - keys[0].time + 1.3;
    let problem = problem(&points, keys.clone(), E2, Some(period), 32);
    let solution = solved(&problem);
    let (start, end) = solution.range();
    let (a, b) = (solution.sample(start), solution.sample(end));
    assert!(a.pose.rotation.angle_to(&b.pose.rotation) < 1e-9);
    assert!(
        (a.velocity - b.velocity).norm() < 1e-9 && (a.acceleration - b.acceleration).norm() < 1e-7
    );
    let at = solution.sample(keys[1].time);
    assert!((at.velocity - keys[1].twist.unwrap().velocity).norm() < 1e-9);
    // Sampling is continuous at every node (the pieces meet at the key).
    for w in solution.grid.times.windows(2) {
        let (before, after) = (solution.sample(w[1] - 1e-9), solution.sample(w[1] + 1e-9));
        assert!(before.pose.rotation.angle_to(&after.pose.rotation) < 1e-6);
        assert!((before.velocity - after.velocity).norm() < 1e-5);
    }
}

#[test]
fn unconstrained_keys_are_unchanged_by_a_twist_that_the_motion_already_has() {
    // The E2 motion's own velocity at a key, prescribed, changes nothing
    // but the discretization of that key's neighborhood.
    let points = gripper_points();
    let keys = random_keys(&mut Rng(3), 4, 1.0);
    let free = solved(&problem(&points, keys.clone(), E2, None, 64));
    let own = free.sample(keys[1].time);
    let mut constrained = keys.clone();
    constrained[1].twist = Some(Twist {
        velocity: own.velocity,
        angular_velocity: own.angular_velocity,
        acceleration: None,
    });
    let clamped = solved(&problem(&points, constrained, E2, None, 64));
    let largest = free
        .grid
        .times
        .iter()
        .map(|&t| {
            free.sample(t)
                .pose
                .rotation
                .angle_to(&clamped.sample(t).pose.rotation)
        })
        .fold(0.0, f64::max);
    assert!(largest < 1e-3, "{largest}");
    let (a, b) = (free.energies.objective, clamped.energies.objective);
    assert!((a - b).abs() < 1e-3 * a, "{a} against {b}");
}
