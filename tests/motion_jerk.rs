//! Minimum-jerk motions (E3, issue 9 part 2), checked independently of the
//! solver: the barycenter path against quintic splines computed here by a
//! dense piecewise-quintic solve (natural, clamped rest to rest, periodic)
//! and against the Flash-Hogan profile; the discrete E3 recomputed from the
//! nodes by the README's formula; optimality against perturbations; and
//! Newton's convergence from the default guess with near half-turn keys.
//! Errors must shrink at the discretization's second order.

mod motion_support;

use motion_design::motion::{
    Acceleration, EnergyWeights, Key, Pose, Problem, Reason, Solution, Twist,
};
use motion_support::*;
use nalgebra::{DMatrix, DVector, UnitQuaternion, Vector3};

const E3: EnergyWeights = EnergyWeights {
    e3: 1.0,
    e2: 0.0,
    e1: 0.0,
};

/// A key's state at rest: zero velocity and acceleration.
fn rest() -> Option<Twist> {
    Some(Twist {
        velocity: Vector3::zeros(),
        angular_velocity: Vector3::zeros(),
        acceleration: Some(Acceleration {
            linear: Vector3::zeros(),
            angular: Vector3::zeros(),
        }),
    })
}

/// How a quintic spline ends.
#[derive(Clone, Copy)]
enum Ends {
    /// Third and fourth derivatives zero at both ends.
    Natural,
    /// First and second derivatives zero at both ends.
    Rest,
    /// Derivatives 1 to 4 continuous across the seam, one period long.
    Periodic(f64),
}

/// The C4 piecewise quintic through `values` at `times`, one component,
/// by a dense solve: piece `i` is `sum_p c_ip u^p` in `u = (t - t_i) / h_i`.
struct Quintic {
    times: Vec<f64>,
    coefficients: Vec<[f64; 6]>,
}

/// `d^k/du^k u^p` at `u`.
fn monomial(p: usize, k: usize, u: f64) -> f64 {
    if k > p {
        return 0.0;
    }
    let falling: f64 = (p - k + 1..=p).map(|f| f as f64).product();
    falling * u.powi((p - k) as i32)
}

impl Quintic {
    fn new(times: &[f64], values: &[f64], ends: Ends) -> Quintic {
        Quintic::with_velocities(times, values, ends, &[])
    }

    /// The same with a first derivative given at some keys
    /// (`velocities[i]`, none past the slice's end): there the pieces meet
    /// with that slope on both sides and continuous second and third
    /// derivatives (the minimizer's natural conditions when `x, x'` are
    /// fixed and `x''` is free), and at a natural end `x' = v, x''' = 0`.
    fn with_velocities(
        times: &[f64],
        values: &[f64],
        ends: Ends,
        velocities: &[Option<f64>],
    ) -> Quintic {
        let velocity = |i: usize| velocities.get(i).copied().flatten();
        let mut knots = times.to_vec();
        let mut values = values.to_vec();
        if let Ends::Periodic(period) = ends {
            knots.push(times[0] + period);
            values.push(values[0]);
        }
        let m = knots.len() - 1;
        let h: Vec<f64> = knots.windows(2).map(|w| w[1] - w[0]).collect();
        let mut a = DMatrix::<f64>::zeros(6 * m, 6 * m);
        let mut b = DVector::<f64>::zeros(6 * m);
        let mut row = 0;
        // The k-th time derivative of piece i at u, as a row.
        let put = |a: &mut DMatrix<f64>, row: usize, i: usize, k: usize, u: f64, sign: f64| {
            for p in 0..6 {
                a[(row, 6 * i + p)] += sign * monomial(p, k, u) / h[i].powi(k as i32);
            }
        };
        for i in 0..m {
            put(&mut a, row, i, 0, 0.0, 1.0);
            b[row] = values[i];
            row += 1;
            put(&mut a, row, i, 0, 1.0, 1.0);
            b[row] = values[i + 1];
            row += 1;
        }
        let joins: Vec<(usize, usize)> = match ends {
            Ends::Periodic(_) => (0..m).map(|i| (i, (i + 1) % m)).collect(),
            _ => (0..m - 1).map(|i| (i, i + 1)).collect(),
        };
        for (left, right) in joins {
            let orders = if let Some(v) = velocity(right) {
                for (piece, u) in [(left, 1.0), (right, 0.0)] {
                    put(&mut a, row, piece, 1, u, 1.0);
                    b[row] = v;
                    row += 1;
                }
                2..=3
            } else {
                1..=4
            };
            for k in orders {
                put(&mut a, row, left, k, 1.0, 1.0);
                put(&mut a, row, right, k, 0.0, -1.0);
                row += 1;
            }
        }
        for (piece, u, key) in [(0, 0.0, 0), (m - 1, 1.0, m)] {
            let orders = match (ends, velocity(key)) {
                (Ends::Natural, None) => vec![(3, 0.0), (4, 0.0)],
                (Ends::Natural, Some(v)) => vec![(1, v), (3, 0.0)],
                (Ends::Rest, _) => vec![(1, 0.0), (2, 0.0)],
                (Ends::Periodic(_), _) => vec![],
            };
            for (k, value) in orders {
                put(&mut a, row, piece, k, u, 1.0);
                b[row] = value;
                row += 1;
            }
        }
        assert_eq!(row, 6 * m);
        let c = a.lu().solve(&b).expect("the quintic spline exists");
        Quintic {
            times: knots,
            coefficients: (0..m)
                .map(|i| std::array::from_fn(|p| c[6 * i + p]))
                .collect(),
        }
    }

    fn at(&self, t: f64) -> f64 {
        let i = self
            .times
            .partition_point(|&ti| ti <= t)
            .saturating_sub(1)
            .min(self.coefficients.len() - 1);
        let u = (t - self.times[i]) / (self.times[i + 1] - self.times[i]);
        (0..6)
            .map(|p| self.coefficients[i][p] * u.powi(p as i32))
            .sum()
    }
}

/// The three components' quintic splines through the key barycenters.
fn barycenter_spline(points: &Points, keys: &[Key], ends: Ends) -> [Quintic; 3] {
    let (_, s, _) = moments(points);
    let times: Vec<f64> = keys.iter().map(|k| k.time).collect();
    let q: Vec<Vector3<f64>> = keys
        .iter()
        .map(|k| k.pose.rotation * s + k.pose.translation)
        .collect();
    std::array::from_fn(|c| {
        let values: Vec<f64> = q.iter().map(|q| q[c]).collect();
        Quintic::new(&times, &values, ends)
    })
}

/// The largest distance of the node barycenters from the splines.
fn spline_error(points: &Points, splines: &[Quintic; 3], solution: &Solution) -> f64 {
    let nodes = barycenters(points, &solution.nodes);
    solution
        .grid
        .times
        .iter()
        .zip(&nodes)
        .map(|(&t, q)| {
            let spline = Vector3::new(splines[0].at(t), splines[1].at(t), splines[2].at(t));
            (q - spline).norm()
        })
        .fold(0.0, f64::max)
}

fn quintic_case(ends: Ends, seed: u64) -> (Points, Vec<Key>, Option<f64>) {
    let points = gripper_points();
    let mut keys = random_keys(&mut Rng(seed), 5, 1.0);
    let period = match ends {
        Ends::Periodic(extra) => Some(keys[4].time - keys[0].time + extra),
        _ => None,
    };
    if let Ends::Rest = ends {
        keys[0].twist = rest();
        keys[4].twist = rest();
    }
    (points, keys, period)
}

/// The node barycenters converge to the spline at second order, with
/// natural, clamped and periodic ends, through key intervals of uneven
/// lengths (so uneven steps at the keys), to 128 steps. With row weights `v_k = h_k` the errors there had fallen to first
/// order (6.2e-3, 1.4e-3, 2.9e-4, 6.2e-5, 2.9e-5, 1.6e-5 for 8 to 256
/// steps), from the jump of the second derivative those weights leave at
/// keys between uneven steps (`Grid::third_difference_weight`).
fn assert_barycenter_is_the_quintic_spline(ends: Ends, seed: u64) {
    let (points, keys, period) = quintic_case(ends, seed);
    let ends = match (ends, period) {
        (Ends::Periodic(_), Some(p)) => Ends::Periodic(p),
        (e, _) => e,
    };
    let splines = barycenter_spline(&points, &keys, ends);
    let errors: Vec<f64> = [8, 16, 32, 64, 128]
        .iter()
        .map(|&steps| {
            let solution = solved(&problem(&points, keys.clone(), E3, period, steps));
            spline_error(&points, &splines, &solution)
        })
        .collect();
    assert!(errors[2] < 1e-2, "{}", scientific(&errors));
    assert_ratios("barycenter against the quintic spline", &errors, 3.3, 4.7);
}

#[test]
fn natural_ends_give_the_natural_quintic_spline() {
    assert_barycenter_is_the_quintic_spline(Ends::Natural, 5);
}

#[test]
fn rest_to_rest_gives_the_clamped_quintic_spline() {
    assert_barycenter_is_the_quintic_spline(Ends::Rest, 6);
}

#[test]
fn closed_motions_give_the_periodic_quintic_spline() {
    assert_barycenter_is_the_quintic_spline(Ends::Periodic(1.4), 7);
}

/// Past the formed matrix's reach (512 steps between interpolated keys,
/// where its Newton steps stop converging) the Newton and flat matrices are
/// factored from their square root: the motion still converges, and its
/// barycenter to the spline at second order, through `quintic_case`'s key
/// intervals of different lengths (with row weights `v_k = h_k` instead of
/// `e_k`, measured: 3.3e-5, 1.6e-5, 8.0e-6 at 512, 1024, 2048 steps, first
/// order).
fn assert_fine_barycenter_is_the_quintic_spline(ends: Ends, seed: u64) {
    let (points, keys, period) = quintic_case(ends, seed);
    let ends = match (ends, period) {
        (Ends::Periodic(_), Some(p)) => Ends::Periodic(p),
        (e, _) => e,
    };
    let splines = barycenter_spline(&points, &keys, ends);
    let errors: Vec<f64> = [512, 1024, 2048]
        .iter()
        .map(|&steps| {
            let solution = solved(&problem(&points, keys.clone(), E3, period, steps));
            assert!(solution.convergence.iterations <= 12, "{steps} steps");
            spline_error(&points, &splines, &solution)
        })
        .collect();
    assert!(errors[2] < 1e-6, "{}", scientific(&errors));
    assert_ratios(
        "fine barycenter against the quintic spline",
        &errors,
        3.3,
        4.7,
    );
}

#[test]
fn rest_to_rest_past_the_formed_reach_is_the_clamped_quintic_spline() {
    assert_fine_barycenter_is_the_quintic_spline(Ends::Rest, 6);
}

#[test]
fn closed_past_the_formed_reach_is_the_periodic_quintic_spline() {
    assert_fine_barycenter_is_the_quintic_spline(Ends::Periodic(1.4), 7);
}

#[test]
fn two_keys_rest_to_rest_translating_is_the_flash_hogan_profile() {
    let points = gripper_points();
    let rotation = UnitQuaternion::from_scaled_axis(Vector3::new(0.3, -0.2, 0.5));
    let (x0, x1) = (Vector3::new(0.2, -1.0, 0.5), Vector3::new(2.0, 0.5, -0.3));
    let (t0, t1) = (0.4, 2.9);
    let keys = vec![
        Key {
            time: t0,
            pose: Pose::new(rotation, x0),
            weight: None,
            twist: rest(),
        },
        Key {
            time: t1,
            pose: Pose::new(rotation, x1),
            weight: None,
            twist: rest(),
        },
    ];
    let mut errors = Vec::new();
    for steps in [16, 32, 64] {
        let solution = solved(&problem(&points, keys.clone(), E3, None, steps));
        let mut largest = 0.0f64;
        for (t, pose) in solution.grid.times.iter().zip(&solution.nodes) {
            let tau = (t - t0) / (t1 - t0);
            let profile = x0 + (x1 - x0) * (tau.powi(3) * (10.0 - 15.0 * tau + 6.0 * tau * tau));
            largest = largest.max((pose.translation - profile).norm());
            // A pure translation: the rotation never moves.
            assert!(pose.rotation.angle_to(&rotation) < 1e-9);
        }
        errors.push(largest);
    }
    assert!(errors[2] < 1e-3, "{}", scientific(&errors));
    assert_ratios("translation against Flash-Hogan", &errors, 3.3, 4.7);
}

/// The README's E3 of one unit-weight point path on the grid:
/// `sum_k v_k |T_k|^2`, `T_k = (D_{k+1} - D_k) / e_k` over steps whose
/// nodes `k - 1 .. k + 2` exist, `e_k` a third of their span, and
/// `v_k = e_k`, plus the end steps' share at an open grid's first and last
/// rows: `(2 h_0 + h_1) / 3` and `(h_{N-2} + 2 h_{N-1}) / 3`. Recomputed
/// here from the node times, unwrapped across a closed grid's seam.
fn path_jerk(nodes: &Nodes, x: &[Vector3<f64>]) -> f64 {
    let d = nodes.second_differences(x);
    let n = nodes.len() as isize;
    let period = nodes.steps.iter().sum::<f64>();
    // Node time `j` for any `j`, continued across the seam when closed.
    let time = |j: isize| {
        let wraps = j.div_euclid(n) as f64;
        nodes.times[j.rem_euclid(n) as usize] + wraps * period
    };
    let rows: Vec<isize> = if nodes.closed {
        (0..n).collect()
    } else {
        (1..n - 2).collect()
    };
    rows.iter()
        .map(|&k| {
            let e = (time(k + 2) - time(k - 1)) / 3.0;
            let mut v = e;
            if !nodes.closed && k == 1 {
                v += (time(2) + time(1) - 2.0 * time(0)) / 3.0;
            }
            if !nodes.closed && k == n - 3 {
                v += (2.0 * time(n - 1) - time(n - 2) - time(n - 3)) / 3.0;
            }
            let at = |j: isize| d[j.rem_euclid(n) as usize];
            v * ((at(k + 1) - at(k)) / e).norm_squared()
        })
        .sum()
}

/// E3 of a motion: the weighted sum over the feature points' paths.
fn motion_jerk(points: &Points, nodes: &Nodes, poses: &[Pose]) -> f64 {
    points
        .iter()
        .map(|(x0, w)| w * path_jerk(nodes, &path(poses, x0)))
        .sum()
}

#[test]
fn reported_e3_is_the_formula_on_the_nodes_and_split_in_two() {
    for period in [None, Some(5.5)] {
        let points = gripper_points();
        let keys = random_keys(&mut Rng(21), 4, 1.5);
        let energy = EnergyWeights {
            e3: 0.7,
            e2: 0.4,
            e1: 0.1,
        };
        let solution = solved(&problem(&points, keys, energy, period, 12));
        let nodes = Nodes::of(&solution, period);
        let e3 = motion_jerk(&points, &nodes, &solution.nodes);
        let e = &solution.energies;
        assert!((e.e3 - e3).abs() < 1e-9 * e3, "{} vs {e3}", e.e3);
        assert!((e.e3_barycentric + e.e3_rotational - e.e3).abs() < 1e-12 * e.e3);
        assert!(e.e3_barycentric > 0.0 && e.e3_rotational > 0.0);
        let (e1, e2) = energies(&points, &nodes, &solution.nodes);
        let objective = 0.7 * e3 + 0.4 * e2 + 0.1 * e1;
        assert!((e.objective - objective).abs() < 1e-9 * objective);
    }
}

#[test]
fn the_minimizer_beats_small_perturbations() {
    let points = gripper_points();
    let keys = random_keys(&mut Rng(23), 4, 2.0);
    for period in [None, Some(5.0)] {
        let solution = solved(&problem(&points, keys.clone(), E3, period, 10));
        let nodes = Nodes::of(&solution, period);
        let fixed = fixed_nodes(&nodes, &keys);
        let best = motion_jerk(&points, &nodes, &solution.nodes);
        let mut rng = Rng(99);
        for trial in 0..20 {
            let size = 1e-3 * (1 + trial % 4) as f64;
            let moved: Vec<Pose> = solution
                .nodes
                .iter()
                .zip(&fixed)
                .map(|(p, &f)| {
                    if f {
                        *p
                    } else {
                        let turn = UnitQuaternion::from_scaled_axis(rng.vector(size));
                        Pose::new(turn * p.rotation, p.translation + rng.vector(size))
                    }
                })
                .collect();
            let value = motion_jerk(&points, &nodes, &moved);
            assert!(value > best, "{period:?} trial {trial}: {value} <= {best}");
        }
    }
}

/// Taken steps of a history (rejected trials report 0).
fn taken_steps(solution: &Solution) -> Vec<f64> {
    solution
        .convergence
        .history
        .iter()
        .map(|h| h.step)
        .filter(|s| *s > 0.0)
        .collect()
}

/// Converged by the tolerance in few iterations, the objective never rising,
/// and the endgame quadratic: each step in `[1e-5, 1e-2]` rad is followed
/// by one at most `500 step^2` (a linear rate of 0.1 would show 10^4).
fn assert_quadratic(solution: &Solution, label: &str) {
    let c = &solution.convergence;
    assert_eq!(c.reason, Reason::Tolerance, "{label}: {:#?}", c.history);
    assert!(c.iterations <= 30, "{label}: {:#?}", c.history);
    assert!(
        c.relative_imbalance <= 1e-9,
        "{label}: {}",
        c.relative_imbalance
    );
    for pair in c.history.windows(2) {
        assert!(
            pair[1].objective <= pair[0].objective * (1.0 + 1e-12),
            "{label}"
        );
    }
    let steps = taken_steps(solution);
    let start = (1..steps.len())
        .rev()
        .find(|&i| steps[i] > steps[i - 1])
        .unwrap_or(0);
    for w in steps[start..].windows(2) {
        if (1e-5..=1e-2).contains(&w[0]) {
            assert!(w[1] <= 500.0 * w[0] * w[0], "{label}: {steps:?}");
        }
    }
}

#[test]
fn near_half_turn_keys_converge_quadratically_natural_and_rest_to_rest() {
    let points = gripper_points();
    let axis = Vector3::new(0.2, 1.0, 0.4).normalize();
    let keys = |clamped: bool| -> Vec<Key> {
        (0..4)
            .map(|i| Key {
                time: i as f64,
                pose: Pose::new(
                    UnitQuaternion::from_scaled_axis(axis * (179f64.to_radians() * i as f64)),
                    Vector3::new(i as f64, 0.5 * (i as f64).sin(), 0.0),
                ),
                weight: None,
                twist: if clamped && (i == 0 || i == 3) {
                    rest()
                } else {
                    None
                },
            })
            .collect()
    };
    for clamped in [false, true] {
        for period in [None, Some(4.0)] {
            let problem = problem(&points, keys(clamped), E3, period, 24);
            let solution = solved(&problem);
            assert_quadratic(&solution, &format!("clamped {clamped}, period {period:?}"));
            if clamped {
                for key in [&problem.keys[0], &problem.keys[3]] {
                    let at = solution.sample(key.time);
                    assert!(at.velocity.norm() < 1e-9 && at.angular_velocity.norm() < 1e-9);
                }
            }
        }
    }
}

/// A problem that starts at rest with its acceleration free and passes key
/// 2 at a given velocity alone (E3 alone, a natural end at key 4).
fn velocity_only(steps: usize) -> (Points, Problem) {
    let points = gripper_points();
    let mut keys = random_keys(&mut Rng(23), 5, 1.2);
    keys[0].twist = Some(Twist {
        velocity: Vector3::zeros(),
        angular_velocity: Vector3::zeros(),
        acceleration: None,
    });
    keys[2].twist = Some(Twist {
        velocity: Vector3::new(1.0, -0.5, 0.6),
        angular_velocity: Vector3::new(0.3, 0.7, -0.4),
        acceleration: None,
    });
    let problem = problem(&points, keys, E3, None, steps);
    (points, problem)
}

#[test]
fn a_velocity_alone_gives_the_quintic_spline_with_that_slope() {
    let (points, problem) = velocity_only(8);
    let (_, s, _) = moments(&points);
    let keys = &problem.keys;
    let times: Vec<f64> = keys.iter().map(|k| k.time).collect();
    // The barycenter's velocity at a key: q' = v + omega x (R s).
    let slopes: Vec<Option<Vector3<f64>>> = keys
        .iter()
        .map(|k| {
            k.twist
                .map(|t| t.velocity + t.angular_velocity.cross(&(k.pose.rotation * s)))
        })
        .collect();
    let splines: [Quintic; 3] = std::array::from_fn(|c| {
        let values: Vec<f64> = keys
            .iter()
            .map(|k| (k.pose.rotation * s + k.pose.translation)[c])
            .collect();
        let velocities: Vec<Option<f64>> = slopes.iter().map(|v| v.map(|v| v[c])).collect();
        Quintic::with_velocities(&times, &values, Ends::Natural, &velocities)
    });
    let mut errors = Vec::new();
    let mut rotations = Vec::new();
    for steps in [8, 16, 32, 64, 128, 256] {
        let (_, problem) = velocity_only(steps);
        let solution = solved(&problem);
        assert_quadratic(&solution, &format!("velocity alone, {steps} steps"));
        errors.push(spline_error(&points, &splines, &solution));
        // The samples take the twist exactly at both keys.
        for i in [0, 2] {
            let twist = problem.keys[i].twist.unwrap();
            let at = solution.sample(problem.keys[i].time);
            assert!((at.velocity - twist.velocity).norm() < 1e-9);
            assert!((at.angular_velocity - twist.angular_velocity).norm() < 1e-9);
        }
        rotations.push(solution);
    }
    assert!(errors[2] < 1e-2, "{}", scientific(&errors));
    assert_ratios("barycenter against the quintic spline", &errors, 3.3, 4.7);
    // Past the formed reach the velocity rows are row blocks of the square
    // root: four times the steps, a sixteenth of the error.
    let (_, fine) = velocity_only(1024);
    let solution = solved(&fine);
    assert_quadratic(&solution, "velocity alone, 1024 steps");
    let ratio = errors[errors.len() - 1] / spline_error(&points, &splines, &solution);
    assert!((11.0..23.0).contains(&ratio), "256 to 1024 steps: {ratio}");
    // The rotations refine at second order too, the key's angular
    // velocity among them: the nodes' central difference at key 2 meets it.
    let differences = rotation_differences(&rotations);
    assert_ratios("rotations", &differences, 3.3, 4.7);
    let misses: Vec<f64> = rotations
        .iter()
        .map(|solution| {
            let n = solution.grid.key_nodes[2];
            let h = solution.grid.times[n + 1] - solution.grid.times[n];
            let (before, after) = (
                &solution.nodes[n - 1].rotation,
                &solution.nodes[n + 1].rotation,
            );
            // Equal steps on both sides here (key intervals of one length
            // would be a coincidence; these are not): the quadratic's slope
            // through three nodes, from the two one-sided ones.
            let h_before = solution.grid.times[n] - solution.grid.times[n - 1];
            let key = &solution.nodes[n].rotation;
            let ahead = (key.inverse() * after).scaled_axis() / h;
            let behind = (before.inverse() * key).scaled_axis() / h_before;
            let body = (ahead * h_before + behind * h) / (h + h_before);
            (key * body - problem.keys[2].twist.unwrap().angular_velocity).norm()
        })
        .collect();
    assert!(misses[4] < 1e-3, "{}", scientific(&misses));
    assert!(
        misses.windows(2).all(|w| w[1] < 0.5 * w[0]),
        "{}",
        scientific(&misses)
    );
}

/// A problem whose key 2 hands over at a given state (velocity and
/// acceleration), from rest to rest.
fn handover(steps: usize) -> (Points, Problem) {
    let points = gripper_points();
    let mut keys = random_keys(&mut Rng(17), 5, 1.2);
    keys[0].twist = rest();
    keys[2].twist = Some(Twist {
        velocity: Vector3::new(1.0, -0.5, 0.6),
        angular_velocity: Vector3::new(0.3, 0.7, -0.4),
        acceleration: Some(Acceleration {
            linear: Vector3::new(-0.5, 0.8, 0.2),
            angular: Vector3::new(0.2, -0.3, 0.5),
        }),
    });
    keys[4].twist = rest();
    let problem = problem(&points, keys, E3, None, steps);
    (points, problem)
}

#[test]
fn a_prescribed_state_is_met_by_the_nodes_at_second_order() {
    let mut misses = Vec::new();
    for steps in [8, 16, 32] {
        let (_, problem) = handover(steps);
        let solution = solved(&problem);
        assert_quadratic(&solution, &format!("handover {steps}"));
        let n = solution.grid.key_nodes[2];
        let twist = problem.keys[2].twist.unwrap();
        let acceleration = twist.acceleration.unwrap();
        // One-sided differences of the node translations after the key, of
        // second order: x' = (-3 x_0 + 4 x_1 - x_2) / 2h and
        // x'' = (2 x_0 - 5 x_1 + 4 x_2 - x_3) / h^2.
        let h = solution.grid.times[n + 1] - solution.grid.times[n];
        let x = |k: usize| solution.nodes[n + k].translation;
        let velocity = (x(0) * -3.0 + x(1) * 4.0 - x(2)) / (2.0 * h);
        let second = (x(0) * 2.0 - x(1) * 5.0 + x(2) * 4.0 - x(3)) / (h * h);
        misses.push(
            (velocity - twist.velocity)
                .norm()
                .max((second - acceleration.linear).norm()),
        );
        // The samples take the velocity exactly (their splines are clamped).
        let at = solution.sample(problem.keys[2].time);
        assert!((at.velocity - twist.velocity).norm() < 1e-9);
    }
    // (The one-sided acceleration's error constant is large: 11/12 x''''.)
    assert!(misses[2] < 0.5, "{}", scientific(&misses));
    assert_ratios("state at the key from the nodes", &misses, 3.0, 5.0);
}

#[test]
fn samples_are_c2_across_nodes_and_the_seam() {
    let points = gripper_points();
    let keys = random_keys(&mut Rng(31), 4, 1.2);
    let period = keys[3].time - keys[0].time + 1.1;
    for period in [None, Some(period)] {
        let solution = solved(&problem(&points, keys.clone(), E3, period, 16));
        let (start, end) = solution.range();
        if period.is_some() {
            let (a, b) = (solution.sample(start), solution.sample(end));
            assert!(a.pose.rotation.angle_to(&b.pose.rotation) < 1e-9);
            assert!((a.velocity - b.velocity).norm() < 1e-8);
            assert!((a.acceleration - b.acceleration).norm() < 1e-6);
            assert!((a.angular_acceleration - b.angular_acceleration).norm() < 1e-6);
        }
        for w in solution.grid.times.windows(2) {
            let (before, after) = (solution.sample(w[1] - 1e-9), solution.sample(w[1] + 1e-9));
            assert!(before.pose.rotation.angle_to(&after.pose.rotation) < 1e-7);
            assert!((before.velocity - after.velocity).norm() < 1e-6);
            assert!((before.acceleration - after.acceleration).norm() < 1e-4);
            assert!((before.angular_acceleration - after.angular_acceleration).norm() < 1e-4);
        }
    }
}

#[test]
fn rotations_refine_at_second_order_rest_to_rest() {
    let points = gripper_points();
    let mut keys = random_keys(&mut Rng(41), 4, 1.5);
    keys[0].twist = rest();
    keys[3].twist = rest();
    let solutions: Vec<Solution> = [8, 16, 32, 64]
        .iter()
        .map(|&steps| solved(&problem(&points, keys.clone(), E3, None, steps)))
        .collect();
    let differences = rotation_differences(&solutions);
    assert_ratios("rotations", &differences, 3.3, 4.7);
}

#[test]
fn misuses_are_refused() {
    use motion_design::motion::ProblemError;
    let points = gripper_points();
    let keys = random_keys(&mut Rng(3), 3, 1.0);
    let check = |keys: Vec<Key>, energy: EnergyWeights, steps: usize| -> Vec<ProblemError> {
        problem(&points, keys, energy, None, steps).check()
    };
    // An acceleration without E3.
    let mut with_acceleration = keys.clone();
    with_acceleration[0].twist = rest();
    assert_eq!(
        check(with_acceleration.clone(), E2, 8),
        vec![ProblemError::AccelerationWithoutE3 { key: 0 }]
    );
    // A state on an approximated key.
    with_acceleration[0].weight = Some(2.0);
    assert_eq!(
        check(with_acceleration, E3, 8),
        vec![ProblemError::TwistOnApproximated { key: 0 }]
    );
    // Two keys alone leave a quadratic free.
    assert_eq!(
        check(keys[..2].to_vec(), E3, 8),
        vec![ProblemError::E3Underdetermined]
    );
    // A negative weight, and a run past the solver's reach.
    let negative = EnergyWeights { e3: -1.0, ..E2 };
    assert_eq!(
        check(keys.clone(), negative, 8),
        vec![ProblemError::EnergyWeight]
    );
    let max = motion_design::motion::MAX_E3_RUN;
    assert!(check(keys.clone(), E3, max).is_empty());
    assert_eq!(
        check(keys.clone(), E3, max + 1),
        vec![ProblemError::TooFineE3 { run: max + 1, max }]
    );
    // A loop without an interpolated key is one run (solved pinned at a
    // node, `linalg::free_loop`): the same limit on the whole loop.
    let mut approximated = keys;
    for key in &mut approximated {
        key.weight = Some(10.0);
    }
    let loop_of = |steps: usize| {
        let mut p = problem(&points, approximated.clone(), E3, Some(4.0), steps);
        p.max_nodes = 1_000_000;
        p
    };
    assert!(loop_of(max / 3).check().is_empty());
    let run = 3 * (max / 3 + 1);
    assert_eq!(
        loop_of(max / 3 + 1).check(),
        vec![ProblemError::TooFineE3 { run, max }]
    );
    // Past the formed matrix's reach (512 steps), from the square root.
    let solution =
        motion_design::motion::solve(&loop_of(200), &mut Default::default()).expect("a valid job");
    assert_eq!(
        solution.convergence.reason,
        motion_design::motion::Reason::Tolerance
    );
    assert!(solution.convergence.iterations <= 30);
}
