//! The seed's theorems and the physics of the discrete solution, checked
//! independently of the solver: against cubic splines computed here, against
//! conservation laws of free rigid-body motion, against invariances, against
//! refinement rates, and against energies, force systems and finite
//! differences recomputed here from the node poses (tests/motion_support).

mod motion_support;

use motion_design::motion::{EnergyWeights, Key, Pose, Problem, Solution, guess};
use motion_support::*;
use nalgebra::{Matrix3, UnitQuaternion, Vector3};

fn key_barycenters(points: &Points, keys: &[Key]) -> Vec<Vector3<f64>> {
    let (_, s, _) = moments(points);
    keys.iter()
        .map(|k| k.pose.rotation * s + k.pose.translation)
        .collect()
}

/// The largest distance of the node barycenters from the cubic spline through
/// the key barycenters, and the spline's size.
fn spline_error(points: &Points, problem: &Problem) -> (f64, f64) {
    let solution = solved(problem);
    let period = period_of(problem);
    let times: Vec<f64> = problem.keys.iter().map(|k| k.time).collect();
    let spline = Spline::new(&times, &key_barycenters(points, &problem.keys), period);
    let q = barycenters(points, &solution.nodes);
    let error = solution
        .grid
        .times
        .iter()
        .zip(&q)
        .map(|(&t, q)| (q - spline.eval(t)[0]).norm())
        .fold(0.0, f64::max);
    let size = spline
        .curvature()
        .iter()
        .map(|m| m.norm())
        .fold(0.0, f64::max);
    (error, size)
}

// ---------------------------------------------------------------------------
// 1. Seed Theorem 3: the barycenter path of the E2 motion is the cubic spline.

fn theorem3(period: Option<f64>, seed: u64) -> Vec<f64> {
    let mut rng = Rng(seed);
    let points = random_points(&mut rng, 5);
    let keys = random_keys(&mut rng, 5, 2.5);
    let period = period.map(|p| p + keys[4].time - keys[0].time);
    let errors: Vec<f64> = [8, 16, 32, 64, 128]
        .iter()
        .map(|&steps| {
            let problem = problem(&points, keys.clone(), E2, period, steps);
            let (error, size) = spline_error(&points, &problem);
            assert!(size > 0.5, "the spline is not trivial: {size}");
            error
        })
        .collect();
    // O(h^2): each halving of the step divides the error by about 4.
    assert_ratios("barycenter vs cubic spline", &errors, 3.5, 4.5);
    assert!(errors[errors.len() - 1] < 1e-3, "{errors:?}");
    errors
}

#[test]
fn theorem3_open_barycenter_path_is_the_natural_cubic_spline() {
    theorem3(None, 11);
}

#[test]
fn theorem3_closed_barycenter_path_is_the_periodic_cubic_spline() {
    theorem3(Some(1.3), 12);
}

/// The largest distance of the sampled barycenter acceleration from the
/// second derivative of the cubic spline through the key barycenters, over
/// sample times at least 15 % of a key interval away from every key, and
/// over all sample times; and the spline's size.
fn spline_acceleration_errors(points: &Points, problem: &Problem) -> (f64, f64, f64) {
    let solution = solved(problem);
    let times: Vec<f64> = problem.keys.iter().map(|k| k.time).collect();
    let period = period_of(problem);
    let spline = Spline::new(&times, &key_barycenters(points, &problem.keys), period);
    let (_, s, _) = moments(points);
    let (start, end) = solution.range();
    let mut key_times = times.clone();
    key_times.extend(period.map(|p| times[0] + p));
    let shortest = key_times
        .windows(2)
        .map(|w| w[1] - w[0])
        .fold(f64::INFINITY, f64::min);
    let (mut away, mut all) = (0.0f64, 0.0f64);
    for i in 0..=1000 {
        let t = start + (end - start) * f64::from(i) / 1000.0;
        let sample = solution.sample(t);
        // The barycenter is the origin plus the arm R s, which turns with
        // the body.
        let arm = sample.pose.rotation * s;
        let (omega, alpha) = (sample.angular_velocity, sample.angular_acceleration);
        let acceleration =
            sample.acceleration + alpha.cross(&arm) + omega.cross(&omega.cross(&arm));
        let error = (acceleration - spline.eval(t)[2]).norm();
        all = all.max(error);
        if key_times.iter().all(|k| (t - k).abs() >= 0.15 * shortest) {
            away = away.max(error);
        }
    }
    let size = spline
        .curvature()
        .iter()
        .map(|m| m.norm())
        .fold(0.0, f64::max);
    (away, all, size)
}

#[test]
fn theorem3_barycenter_acceleration_is_the_splines_second_derivative() {
    // The node barycenters are the spline's to O(h^2), but at an
    // interpolated key their error has a kink (it is zero at the key node
    // and grows linearly on both sides with different slopes), so the
    // nodes' own second differences there, and the acceleration of any C2
    // curve through them, are off by O(h) in a neighbourhood of a few steps.
    for (period, seed) in [(None, 11), (Some(1.3), 12)] {
        let mut rng = Rng(seed);
        let points = random_points(&mut rng, 5);
        let keys = random_keys(&mut rng, 5, 2.5);
        let period = period.map(|p| p + keys[4].time - keys[0].time);
        let (away, all): (Vec<f64>, Vec<f64>) = [32, 64, 128, 256]
            .iter()
            .map(|&steps| {
                let problem = problem(&points, keys.clone(), E2, period, steps);
                let (away, all, size) = spline_acceleration_errors(&points, &problem);
                assert!(size > 0.5, "the spline is not trivial: {size}");
                (away / size, all / size)
            })
            .unzip();
        eprintln!(
            "closed {}: relative errors away from the keys {}, ratios {:.2?}; \
             anywhere {}, ratios {:.2?}",
            period.is_some(),
            scientific(&away),
            ratios(&away),
            scientific(&all),
            ratios(&all)
        );
        // O(h^2), as the node barycenters: each halving divides by about 4.
        assert_ratios("barycenter acceleration vs spline", &away, 3.5, 4.5);
        // At least O(h) anywhere, the keys included.
        assert_ratios("the same near the keys", &all, 1.8, 4.5);
        assert!(all[all.len() - 1] < 0.01, "{all:?}");
    }
}

#[test]
fn theorem3_holds_at_fifty_thousand_steps_per_interval() {
    // Far beyond where the formed E2 matrix can be factored (its condition
    // number grows like the fourth power of the steps between interpolated
    // keys, about 10^19 here): the barycenter path is still the spline, to
    // the discretization's O(h^2) (about 1e-10 here; 1e-11 at 200 000 steps). The keys share one rotation, so that the
    // rotations' part is trivial and the test stays fast.
    let mut rng = Rng(21);
    let points = random_points(&mut rng, 5);
    let mut keys = random_keys(&mut rng, 4, 0.0);
    for key in &mut keys {
        key.pose.rotation = keys_rotation();
    }
    for period in [None, Some(keys[3].time - keys[0].time + 1.1)] {
        let mut fine = problem(&points, keys.clone(), E2, period, 50_000);
        fine.max_nodes = 1_000_000;
        let (error, size) = spline_error(&points, &fine);
        assert!(size > 0.5, "the spline is not trivial: {size}");
        assert!(error < 1e-9, "closed {}: {error}", period.is_some());
    }
}

fn keys_rotation() -> UnitQuaternion<f64> {
    UnitQuaternion::from_scaled_axis(Vector3::new(0.3, -0.2, 0.5))
}

#[test]
fn theorem3_spline_boundary_conditions_matter() {
    // The spline check has teeth: the closed motion's barycenter path is far
    // from the natural spline through the same keys (first key repeated at
    // the end of the period), the answer of a solver that ignored the seam.
    let mut rng = Rng(11);
    let points = random_points(&mut rng, 5);
    let keys = random_keys(&mut rng, 5, 2.5);
    let closed = problem(&points, keys.clone(), E2, Some(keys[4].time + 1.3), 64);
    let solution = solved(&closed);
    let mut times: Vec<f64> = keys.iter().map(|k| k.time).collect();
    let mut values = key_barycenters(&points, &keys);
    times.push(keys[0].time + period_of(&closed).unwrap());
    values.push(values[0]);
    let natural = Spline::new(&times, &values, None);
    let q = barycenters(&points, &solution.nodes);
    let distance = solution
        .grid
        .times
        .iter()
        .zip(&q)
        .map(|(&t, q)| (q - natural.eval(t)[0]).norm())
        .fold(0.0, f64::max);
    let (periodic_error, _) = spline_error(&points, &closed);
    assert!(
        distance > 100.0 * periodic_error,
        "{distance} vs {periodic_error}"
    );
}

// ---------------------------------------------------------------------------
// 2. Seed Theorem 4: the E1 motion between two poses is a free motion.

/// Body-frame angular velocity at interior node k by the central difference
/// on the group, `log(R_{k-1}^T R_{k+1}) / (t_{k+1} - t_{k-1})` (O(h^2)).
fn body_angular_velocity(poses: &[Pose], times: &[f64], k: usize) -> Vector3<f64> {
    (poses[k - 1].rotation.inverse() * poses[k + 1].rotation).scaled_axis()
        / (times[k + 1] - times[k - 1])
}

/// The spread of the angular momentum `L = R I Omega` (fixed frame) and the
/// kinetic energy `Omega^T I Omega / 2` over the interior nodes, each relative
/// to its mean, and the spread of the fixed-frame angular velocity.
fn conservation(points: &Points, poses: &[Pose], times: &[f64]) -> (f64, f64, f64) {
    let (_, _, j) = moments(points);
    let inertia = Matrix3::identity() * j.trace() - j;
    let n = poses.len();
    let mut momenta = Vec::new();
    let mut kinetic = Vec::new();
    let mut spatial = Vec::new();
    for k in 1..n - 1 {
        let omega = body_angular_velocity(poses, times, k);
        momenta.push(poses[k].rotation * (inertia * omega));
        kinetic.push(0.5 * omega.dot(&(inertia * omega)));
        spatial.push(poses[k].rotation * omega);
    }
    let spread = |v: &[Vector3<f64>]| {
        let mean = v.iter().sum::<Vector3<f64>>() / v.len() as f64;
        v.iter().map(|x| (x - mean).norm()).fold(0.0, f64::max) / mean.norm()
    };
    let mean_t = kinetic.iter().sum::<f64>() / kinetic.len() as f64;
    let spread_t = kinetic
        .iter()
        .map(|t| (t - mean_t).abs())
        .fold(0.0, f64::max)
        / mean_t;
    (spread(&momenta), spread_t, spread(&spatial))
}

fn two_keys(turn: Vector3<f64>) -> Vec<Key> {
    let start = Pose::new(
        UnitQuaternion::from_scaled_axis(Vector3::new(0.2, -0.4, 0.1)),
        Vector3::new(0.5, -1.0, 0.3),
    );
    let end = Pose::new(
        start.rotation * UnitQuaternion::from_scaled_axis(turn),
        Vector3::new(2.5, 0.5, -1.2),
    );
    vec![
        Key {
            time: 0.5,
            pose: start,
            weight: None,
            twist: None,
        },
        Key {
            time: 2.0,
            pose: end,
            twist: None,
            weight: None,
        },
    ]
}

#[test]
fn theorem4_e1_motion_is_a_free_rigid_body_motion() {
    let points = gripper_points();
    let keys = two_keys(Vector3::new(0.9, 1.4, -0.8));
    let (qa, qb) = {
        let q = key_barycenters(&points, &keys);
        (q[0], q[1])
    };
    let (ta, tb) = (keys[0].time, keys[1].time);
    let mut momentum = Vec::new();
    let mut energy = Vec::new();
    let mut sampled = Vec::new();
    for steps in [16, 32, 64, 128] {
        let problem = problem(&points, keys.clone(), E1, None, steps);
        let solution = solved(&problem);
        let times = &solution.grid.times;
        // The barycenter on the line from qa to qb, at constant speed.
        for (t, q) in times.iter().zip(barycenters(&points, &solution.nodes)) {
            let line = qa + (qb - qa) * ((t - ta) / (tb - ta));
            assert!((q - line).norm() < 1e-11, "t = {t}: {q} vs {line}");
        }
        let (dl, dt, dw) = conservation(&points, &solution.nodes, times);
        momentum.push(dl);
        energy.push(dt);
        // Not a trivial motion: the anisotropic body precesses, so its
        // fixed-frame angular velocity is far from constant.
        assert!(dw > 0.05, "angular velocity spread {dw}");
        // The same through the sampler, between nodes: L = R I R^T w_world
        // and the barycenter velocity v + w x (R s).
        let (_, s, j) = moments(&points);
        let inertia = Matrix3::identity() * j.trace() - j;
        let speed = (qb - qa) / (tb - ta);
        let mut l = Vec::new();
        let mut worst_speed: f64 = 0.0;
        for i in 0..40 {
            let t = ta + (tb - ta) * (i as f64 + 0.37) / 40.0;
            let sample = solution.sample(t);
            let r = sample.pose.rotation.to_rotation_matrix().into_inner();
            l.push(r * inertia * r.transpose() * sample.angular_velocity);
            let arm = sample.pose.rotation * s;
            let v = sample.velocity + sample.angular_velocity.cross(&arm);
            worst_speed = worst_speed.max((v - speed).norm() / speed.norm());
        }
        assert!(
            worst_speed < 1e-9,
            "barycenter speed through sample: {worst_speed}"
        );
        let mean = l.iter().sum::<Vector3<f64>>() / l.len() as f64;
        sampled.push(l.iter().map(|x| (x - mean).norm()).fold(0.0, f64::max) / mean.norm());
    }
    // Conserved up to O(h^2) discretization error.
    assert_ratios("angular momentum", &momentum, 3.5, 4.5);
    assert_ratios("kinetic energy", &energy, 3.5, 4.5);
    assert!(
        momentum[3] < 1e-4 && energy[3] < 1e-4,
        "{momentum:?} {energy:?}"
    );
    assert_ratios("sampled angular momentum", &sampled, 3.0, 5.0);
    assert!(sampled[3] < 1e-3, "{sampled:?}");
}

#[test]
fn theorem4_conservation_test_rejects_a_non_free_motion() {
    // The conservation check has teeth: slerp between the same keys (a
    // constant fixed-frame angular velocity, not a free motion of this
    // anisotropic body) violates it by far more than the E1 motion does.
    let points = gripper_points();
    let keys = two_keys(Vector3::new(0.9, 1.4, -0.8));
    let problem = problem(&points, keys.clone(), E1, None, 64);
    let solution = solved(&problem);
    let slerp = poses_from(
        &points,
        &guess::slerp_rotations(&problem),
        &barycenters(&points, &solution.nodes),
    );
    // (Its kinetic energy is constant too: slerp turns about a fixed body axis
    // at constant rate; only the momentum tells it apart.)
    let (dl, _, _) = conservation(&points, &slerp, &solution.grid.times);
    let (free_dl, _, _) = conservation(&points, &solution.nodes, &solution.grid.times);
    assert!(dl > 1e-2 && dl > 1e3 * free_dl, "{dl} vs {free_dl}");
}

#[test]
fn theorem4_isotropic_body_rotates_about_one_axis_at_constant_speed() {
    // J = 2 a^2 1: every axis is principal, the free motion is the
    // one-parameter subgroup R_a exp(s log(R_a^T R_b)).
    let a = 0.7;
    let offset = Vector3::new(0.3, -0.2, 0.5);
    let points: Points = [Vector3::x(), -Vector3::x(), Vector3::y(), -Vector3::y()]
        .into_iter()
        .chain([Vector3::z(), -Vector3::z()])
        .map(|e| (offset + e * a, 1.5))
        .collect();
    let turn = Vector3::new(1.1, -1.6, 1.3); // 2.35 rad
    let keys = two_keys(turn);
    let (ta, tb) = (keys[0].time, keys[1].time);
    let omega = keys[0].pose.rotation * turn / (tb - ta);
    let errors: Vec<f64> = [50, 100]
        .iter()
        .map(|&steps| {
            let solution = solved(&problem(&points, keys.clone(), E1, None, steps));
            for (t, pose) in solution.grid.times.iter().zip(&solution.nodes) {
                let s = (t - ta) / (tb - ta);
                let expected = keys[0].pose.rotation * UnitQuaternion::from_scaled_axis(turn * s);
                let error = angle_between(&pose.rotation, &expected);
                assert!(error < 1e-9, "t = {t}: {error}");
            }
            // And through the sampler: a constant fixed-frame angular
            // velocity, to the accuracy of a cubic spline through the nodes'
            // quaternions (on a great circle of S^3): O(h^3) between nodes.
            (0..=200)
                .map(|i| {
                    let t = ta + (tb - ta) * f64::from(i) / 200.0;
                    (solution.sample(t).angular_velocity - omega).norm() / omega.norm()
                })
                .fold(0.0, f64::max)
        })
        .collect();
    eprintln!(
        "sampled angular velocity, relative error at 50 and 100 steps: {}",
        scientific(&errors)
    );
    assert!(errors[0] < 1e-6, "{errors:?}");
    assert!(
        errors[1] < errors[0] / 6.0,
        "third order at least: {errors:?}"
    );
}

// ---------------------------------------------------------------------------
// 3. Keys that differ only by translation: a pure translation.

#[test]
fn translated_keys_give_a_pure_translation() {
    let mut rng = Rng(31);
    let points = random_points(&mut rng, 4);
    let rotation = rng.rotation(3.0);
    let mut keys = random_keys(&mut rng, 5, 1.0);
    for key in &mut keys {
        key.pose.rotation = rotation;
    }
    let mut mixed = keys.clone();
    mixed[1].weight = Some(3.0);
    mixed[4].weight = Some(0.5);
    let span = keys[4].time - keys[0].time;
    let tension = EnergyWeights {
        e3: 0.0,
        e2: 1.0,
        e1: 0.3,
    };
    for (keys, energy, period) in [
        (&keys, E2, None),
        (&keys, E1, None),
        (&keys, tension, Some(span + 1.0)),
        (&mixed, E2, Some(span + 0.5)),
        (&mixed, tension, None),
    ] {
        let problem = problem(&points, keys.clone(), energy, period, 16);
        let solution = solved(&problem);
        for pose in &solution.nodes {
            assert!(angle_between(&pose.rotation, &rotation) < 1e-12);
        }
        // The motion does move: the nodes' translations are not all equal.
        let first = solution.nodes[0].translation;
        assert!(
            solution
                .nodes
                .iter()
                .any(|p| (p.translation - first).norm() > 0.5)
        );
    }
}

// ---------------------------------------------------------------------------
// 4. Invariances.

fn mixed_problem(seed: u64, energy: EnergyWeights, closed: bool) -> (Points, Problem) {
    let mut rng = Rng(seed);
    let points = random_points(&mut rng, 5);
    let mut keys = random_keys(&mut rng, 4, 2.0);
    keys[2].weight = Some(4.0);
    let period = closed.then(|| keys[3].time - keys[0].time + 1.2);
    let problem = problem(&points, keys, energy, period, 12);
    (points, problem)
}

fn assert_same_energies(a: &Solution, b: &Solution, tolerance: f64) {
    let (x, y) = (a.energies, b.energies);
    for (name, u, v) in [
        ("objective", x.objective, y.objective),
        ("e1", x.e1, y.e1),
        ("e2", x.e2, y.e2),
        ("e2_barycentric", x.e2_barycentric, y.e2_barycentric),
        ("e2_rotational", x.e2_rotational, y.e2_rotational),
        ("fit", x.fit, y.fit),
    ] {
        assert!(
            (u - v).abs() <= tolerance * u.abs().max(v.abs()).max(1e-300),
            "{name}: {u} vs {v}"
        );
    }
}

#[test]
fn moving_every_key_by_a_rigid_motion_moves_the_solution() {
    let tension = EnergyWeights {
        e3: 0.0,
        e2: 1.0,
        e1: 0.4,
    };
    for (seed, energy, closed) in [(41, E2, false), (42, tension, true), (43, E1, false)] {
        let (_, problem) = mixed_problem(seed, energy, closed);
        let base = solved(&problem);
        let g = Pose::new(
            UnitQuaternion::from_scaled_axis(Vector3::new(-1.9, 0.8, 2.2)),
            Vector3::new(10.0, -4.0, 7.5),
        );
        let mut moved = problem.clone();
        for key in &mut moved.keys {
            key.pose = key.pose.then(&g);
        }
        let other = solved(&moved);
        assert_eq!(base.nodes.len(), other.nodes.len());
        for (a, b) in base.nodes.iter().zip(&other.nodes) {
            let expected = a.then(&g);
            assert!(angle_between(&expected.rotation, &b.rotation) < 1e-9);
            assert!((expected.translation - b.translation).norm() < 1e-9);
        }
        assert_same_energies(&base, &other, 1e-9);
        for (a, b) in base.key_deviations.iter().zip(&other.key_deviations) {
            assert!((a - b).abs() < 1e-9 * (1.0 + a));
        }
    }
}

#[test]
fn shifting_all_times_changes_nothing() {
    for (seed, closed) in [(44, false), (45, true)] {
        let (_, problem) = mixed_problem(
            seed,
            EnergyWeights {
                e3: 0.0,
                e2: 1.0,
                e1: 0.2,
            },
            closed,
        );
        let base = solved(&problem);
        let mut shifted = problem.clone();
        let shift = 123.456;
        for key in &mut shifted.keys {
            key.time += shift;
        }
        let other = solved(&shifted);
        for (k, (a, b)) in base.nodes.iter().zip(&other.nodes).enumerate() {
            assert!((base.grid.times[k] + shift - other.grid.times[k]).abs() < 1e-11);
            assert!(angle_between(&a.rotation, &b.rotation) < 1e-8);
            assert!((a.translation - b.translation).norm() < 1e-8);
        }
        assert_same_energies(&base, &other, 1e-8);
    }
}

#[test]
fn scaling_times_scales_e2_by_s_cubed_inverse_and_e1_by_s_inverse() {
    // With interpolated keys, X(t) -> X(t / s) maps admissible motions onto
    // admissible motions; E2 scales by s^-3 and E1 by s^-1, so the node poses
    // of the E2 and E1 motions stay, and the tension motion stays when e1 is
    // divided by s^2.
    let s = 2.5;
    let mut rng = Rng(46);
    let points = random_points(&mut rng, 5);
    let keys = random_keys(&mut rng, 4, 2.0);
    let scaled_keys: Vec<Key> = keys
        .iter()
        .map(|k| Key {
            time: k.time * s,
            ..k.clone()
        })
        .collect();
    let tension = EnergyWeights {
        e3: 0.0,
        e2: 1.0,
        e1: 0.7,
    };
    let scaled_tension = EnergyWeights {
        e3: 0.0,
        e2: 1.0,
        e1: 0.7 / (s * s),
    };
    let span = keys[3].time - keys[0].time;
    for (energy, scaled_energy, period) in [
        (E2, E2, None),
        (E1, E1, None),
        (tension, scaled_tension, None),
        (E2, E2, Some(span + 1.0)),
        (tension, scaled_tension, Some(span + 1.0)),
    ] {
        let base = solved(&problem(&points, keys.clone(), energy, period, 16));
        let other = solved(&problem(
            &points,
            scaled_keys.clone(),
            scaled_energy,
            period.map(|p| p * s),
            16,
        ));
        for (a, b) in base.nodes.iter().zip(&other.nodes) {
            assert!(angle_between(&a.rotation, &b.rotation) < 1e-8);
            assert!((a.translation - b.translation).norm() < 1e-8);
        }
        let (x, y) = (base.energies, other.energies);
        assert!((y.e2 * s.powi(3) - x.e2).abs() < 1e-9 * x.e2, "{x:?} {y:?}");
        assert!((y.e1 * s - x.e1).abs() < 1e-9 * x.e1, "{x:?} {y:?}");
    }
}

// ---------------------------------------------------------------------------
// 5. Refinement: the energies converge at O(h^2).

/// The solutions of one problem at 8, 16, ..., 128 steps per key interval.
fn refinements(seed: u64, energy: EnergyWeights, closed: bool) -> (Points, Vec<Solution>) {
    let mut rng = Rng(seed);
    let points = random_points(&mut rng, 5);
    let keys = random_keys(&mut rng, 4, 2.0);
    let period = closed.then(|| keys[3].time - keys[0].time + 1.0);
    let solutions = [8, 16, 32, 64, 128]
        .iter()
        .map(|&steps| solved(&problem(&points, keys.clone(), energy, period, steps)))
        .collect();
    (points, solutions)
}

fn successive_differences(values: &[f64]) -> Vec<f64> {
    values.windows(2).map(|w| (w[1] - w[0]).abs()).collect()
}

/// The largest change of the node rotations at the common times (the
/// coarsest grid's nodes) from one refinement to the next.
fn rotation_changes(solutions: &[Solution]) -> Vec<f64> {
    solutions
        .windows(2)
        .map(|w| {
            let (coarse, fine) = (&w[0], &w[1]);
            let ratio = (fine.nodes.len() - 1) / (coarse.nodes.len() - 1).max(1);
            let ratio = if coarse.grid.closed {
                fine.nodes.len() / coarse.nodes.len()
            } else {
                ratio
            };
            (0..coarse.nodes.len())
                .map(|k| {
                    assert!((coarse.grid.times[k] - fine.grid.times[k * ratio]).abs() < 1e-12);
                    angle_between(&coarse.nodes[k].rotation, &fine.nodes[k * ratio].rotation)
                })
                .fold(0.0, f64::max)
        })
        .collect()
}

#[test]
fn halving_the_step_changes_the_energies_by_o_h_squared() {
    let tension = EnergyWeights {
        e3: 0.0,
        e2: 1.0,
        e1: 0.5,
    };
    for (seed, energy, closed) in [(52, tension, true), (54, E2, true), (53, E1, false)] {
        let (_, solutions) = refinements(seed, energy, closed);
        let e1: Vec<f64> = solutions.iter().map(|s| s.energies.e1).collect();
        let e2: Vec<f64> = solutions.iter().map(|s| s.energies.e2).collect();
        if energy.e2 > 0.0 {
            assert_ratios(
                &format!("seed {seed} E2"),
                &successive_differences(&e2),
                3.5,
                4.5,
            );
        }
        assert_ratios(
            &format!("seed {seed} E1"),
            &successive_differences(&e1),
            3.5,
            4.5,
        );
        assert_ratios(
            &format!("seed {seed} rotations"),
            &rotation_changes(&solutions),
            3.5,
            4.5,
        );
    }
}

#[test]
fn open_e2_motion_refines_at_second_order() {
    // The end half-cells (w_1 = c_1 + h_0 / 2, w_{N-1} = c_{N-1} + h_{N-1} / 2)
    // make the open E2 a second-order quadrature: without them the energy
    // differences shrank by 3.09, 2.80, 2.51 and the rotations' by 2.07,
    // 2.05, 2.02 under halving (seed Theorem 2: at an open end the rotations'
    // second derivative is only normal to M^6, not zero).
    let (_, solutions) = refinements(51, E2, false);
    let e2: Vec<f64> = solutions.iter().map(|s| s.energies.e2).collect();
    assert_ratios("open E2", &successive_differences(&e2), 3.5, 4.5);
    let bary: Vec<f64> = solutions
        .iter()
        .map(|s| s.energies.e2_barycentric)
        .collect();
    assert_ratios("barycentric E2", &successive_differences(&bary), 3.5, 4.5);
    assert_ratios("open E2 rotations", &rotation_changes(&solutions), 3.5, 4.5);
}

// ---------------------------------------------------------------------------
// 6. The optimum beats other interpolants.

#[test]
fn the_optimum_has_lower_e2_than_slerp_and_the_projected_spline() {
    for (seed, closed) in [(61, false), (62, true), (63, false)] {
        let mut rng = Rng(seed);
        let points = random_points(&mut rng, 5);
        let keys = random_keys(&mut rng, 5, 2.5);
        let period = closed.then(|| keys[4].time - keys[0].time + 1.0);
        let problem = problem(&points, keys, E2, period, 24);
        let solution = solved(&problem);
        let nodes = Nodes::of(&solution, period);
        let q = barycenters(&points, &solution.nodes);
        let (_, optimum) = energies(&points, &nodes, &solution.nodes);
        for (name, rotations) in [
            ("slerp", guess::slerp_rotations(&problem)),
            (
                "projected spline",
                guess::projected_spline_rotations(&problem),
            ),
        ] {
            let poses = poses_from(&points, &rotations, &q);
            // The alternatives interpolate the same keys.
            for (key, node) in problem
                .keys
                .iter()
                .zip(key_nodes(&nodes.times, &problem.keys))
            {
                assert!(distance_squared(&points, &poses[node], &key.pose) < 1e-20);
            }
            let (_, e2) = energies(&points, &nodes, &poses);
            assert!(
                e2 > optimum * (1.0 + 1e-6),
                "seed {seed} {name}: {e2} vs {optimum}"
            );
        }
        // And every small perturbation of the free nodes raises E2: a minimum,
        // not only a critical point.
        let fixed = fixed_nodes(&nodes, &problem.keys);
        for trial in 0..5 {
            let scale = 1e-3 * (trial + 1) as f64;
            let perturbed: Vec<Pose> = solution
                .nodes
                .iter()
                .zip(&fixed)
                .map(|(p, &fixed)| {
                    if fixed {
                        *p
                    } else {
                        Pose::new(
                            p.rotation * UnitQuaternion::from_scaled_axis(rng.vector(scale)),
                            p.translation + rng.vector(scale),
                        )
                    }
                })
                .collect();
            let (_, e2) = energies(&points, &nodes, &perturbed);
            assert!(
                e2 > optimum,
                "seed {seed} perturbation {scale}: {e2} vs {optimum}"
            );
        }
    }
}

// ---------------------------------------------------------------------------
// 7. Optimality: balanced force systems, energies as reported, zero gradient.

#[test]
fn reported_energies_equal_their_recomputation_from_the_nodes() {
    let tension = EnergyWeights {
        e3: 0.0,
        e2: 1.0,
        e1: 0.3,
    };
    for (seed, energy, closed) in [(71, E2, false), (72, tension, true), (73, E1, true)] {
        let (points, problem) = mixed_problem(seed, energy, closed);
        let period = period_of(&problem);
        let solution = solved(&problem);
        let nodes = Nodes::of(&solution, period);
        // The grid is the one the issue describes: every key time a node,
        // equal steps within each key interval.
        let key_node = key_nodes(&nodes.times, &problem.keys);
        for (i, w) in key_node.windows(2).enumerate() {
            let h = (problem.keys[i + 1].time - problem.keys[i].time) / 12.0;
            assert_eq!(w[1] - w[0], 12);
            assert!(
                nodes.steps[w[0]..w[1]]
                    .iter()
                    .all(|s| (s - h).abs() < 1e-13)
            );
        }
        let (e1, e2) = energies(&points, &nodes, &solution.nodes);
        let fit = fit(&points, &problem.keys, &key_node, &solution.nodes);
        let (m, _, _) = moments(&points);
        let q = barycenters(&points, &solution.nodes);
        let e2_bary = m * nodes.path_energies(&q).1;
        let reported = solution.energies;
        let close = |a: f64, b: f64| (a - b).abs() <= 1e-12 * a.abs().max(b.abs()).max(1e-300);
        assert!(close(reported.e1, e1), "e1 {} vs {e1}", reported.e1);
        assert!(close(reported.e2, e2), "e2 {} vs {e2}", reported.e2);
        assert!(close(reported.fit, fit), "fit {} vs {fit}", reported.fit);
        assert!(close(reported.e2_barycentric, e2_bary));
        assert!(close(reported.e2_rotational, e2 - e2_bary) || e2 < 1e-300);
        let objective = energy.e2 * e2 + energy.e1 * e1 + fit;
        assert!(close(reported.objective, objective));
        // Deviations: RMS feature-point distance from each key.
        for (i, key) in problem.keys.iter().enumerate() {
            let d = (distance_squared(&points, &solution.nodes[key_node[i]], &key.pose) / m).sqrt();
            assert!((d - solution.key_deviations[i]).abs() < 1e-12 * (1.0 + d));
            if key.weight.is_none() {
                assert!(d < 1e-12, "interpolated key {i}: {d}");
            } else {
                assert!(d > 1e-6, "approximated key {i}: {d}");
            }
        }
    }
}

#[test]
fn force_systems_are_balanced_at_the_solution() {
    let tension = EnergyWeights {
        e3: 0.0,
        e2: 1.0,
        e1: 0.3,
    };
    for (seed, energy, closed) in [(74, E2, false), (75, tension, true), (76, E1, false)] {
        let (points, problem) = mixed_problem(seed, energy, closed);
        let period = period_of(&problem);
        let solution = solved(&problem);
        let nodes = Nodes::of(&solution, period);
        let (force, moment) =
            max_imbalance(&points, &nodes, energy, &problem.keys, &solution.nodes);
        let slerp = poses_from(
            &points,
            &guess::slerp_rotations(&problem),
            &barycenters(&points, &solution.nodes),
        );
        let (_, slerp_moment) = max_imbalance(&points, &nodes, energy, &problem.keys, &slerp);
        let scale = slerp_moment;
        assert!(
            scale > 1e-2,
            "seed {seed}: the slerp guess is unbalanced: {scale}"
        );
        assert!(
            moment < 1e-8 * scale,
            "seed {seed}: moment {moment} vs {scale}"
        );
        assert!(
            force < 1e-8 * scale,
            "seed {seed}: force {force} vs {scale}"
        );
        let reported = solution.convergence.max_imbalance;
        assert!(
            reported < 1e-8 * scale,
            "seed {seed}: reported {reported} vs {scale}"
        );
        assert!(solution.convergence.constraint_violation < 1e-13);
    }
}

/// The derivative at 0 of `f`, by the fourth-order central difference.
fn derivative(f: impl Fn(f64) -> f64, eps: f64) -> f64 {
    (8.0 * (f(eps) - f(-eps)) - (f(2.0 * eps) - f(-2.0 * eps))) / (12.0 * eps)
}

/// The objective's derivatives at node k along the body-frame retraction
/// `R_k exp([w]x)` (body origin fixed) and along translations.
fn node_gradient(
    points: &Points,
    nodes: &Nodes,
    energy: EnergyWeights,
    keys: &[Key],
    poses: &[Pose],
    k: usize,
) -> [f64; 6] {
    let mut out = [0.0; 6];
    for (i, out) in out.iter_mut().enumerate() {
        let f = |t: f64| {
            let mut moved = poses.to_vec();
            let e = Vector3::ith(i % 3, t);
            if i < 3 {
                moved[k].rotation = poses[k].rotation * UnitQuaternion::from_scaled_axis(e);
            } else {
                moved[k].translation = poses[k].translation + e;
            }
            objective(points, nodes, energy, keys, &moved)
        };
        *out = derivative(f, 1e-3);
    }
    out
}

#[test]
fn finite_difference_gradient_vanishes_at_free_nodes() {
    let tension = EnergyWeights {
        e3: 0.0,
        e2: 1.0,
        e1: 0.3,
    };
    for (seed, energy, closed) in [(77, E2, false), (78, tension, true)] {
        let (points, problem) = mixed_problem(seed, energy, closed);
        let period = period_of(&problem);
        let solution = solved(&problem);
        let nodes = Nodes::of(&solution, period);
        let key_node = key_nodes(&nodes.times, &problem.keys);
        let slerp = poses_from(
            &points,
            &guess::slerp_rotations(&problem),
            &barycenters(&points, &solution.nodes),
        );
        // A node next to an interpolated key, one mid-interval, the
        // approximated key's node, and the end node (free only when closed).
        let mut probe = vec![key_node[0] + 1, key_node[1] + 5, key_node[2]];
        if closed {
            probe.push(nodes.len() - 1);
        }
        let norm = |v: &[f64; 6]| v.iter().map(|x| x * x).sum::<f64>().sqrt();
        let at = |poses: &[Pose], k: usize| {
            norm(&node_gradient(
                &points,
                &nodes,
                energy,
                &problem.keys,
                poses,
                k,
            ))
        };
        // The scale: the same derivatives at the slerp guess.
        let reference = probe.iter().map(|&k| at(&slerp, k)).fold(0.0, f64::max);
        assert!(reference > 1e-1, "seed {seed}: {reference}");
        for &k in &probe {
            let g = at(&solution.nodes, k);
            assert!(
                g < 1e-8 * reference,
                "seed {seed} node {k}: {g:e} vs {reference:e}"
            );
        }
    }
}
