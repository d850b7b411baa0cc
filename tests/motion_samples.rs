//! The sampled motion between the nodes: C2 (nothing jumps across a node,
//! nor across a closed motion's seam), exact at the nodes, orthonormal, with
//! velocities and accelerations that are the derivatives of the sampled
//! poses, and as accurate as the nodes. Everything is checked against the
//! samples themselves (finite differences) or a finer grid, not against the
//! sampler's own formulas.

mod motion_support;

use std::f64::consts::PI;

use motion_design::motion::{Control, EnergyWeights, Pose, Problem, Sample, Solution, solve};
use motion_support::*;
use nalgebra::{Matrix3, UnitQuaternion, Vector3};

const TENSION: EnergyWeights = EnergyWeights {
    e3: 0.0,
    e2: 1.0,
    e1: 0.5,
};

/// Random keys (one approximated), open or closed.
fn random_problem(seed: u64, energy: EnergyWeights, closed: bool, steps: usize) -> Problem {
    let mut rng = Rng(seed);
    let points = random_points(&mut rng, 5);
    let mut keys = random_keys(&mut rng, 5, 2.0);
    keys[2].weight = Some(4.0);
    let period = closed.then(|| keys[4].time - keys[0].time + 1.2);
    problem(&points, keys, energy, period, steps)
}

/// A closed loop that turns the body once around a tilted axis (with a
/// wobble): its sign-continuous node quaternions come back as `-q_0`.
fn full_turn_problem(steps: usize) -> Problem {
    let mut rng = Rng(77);
    let points = random_points(&mut rng, 5);
    let axis = Vector3::new(0.2, 0.4, 1.0).normalize();
    let mut keys = random_keys(&mut rng, 3, 0.0);
    for (k, key) in keys.iter_mut().enumerate() {
        let turn = UnitQuaternion::from_scaled_axis(axis * (2.0 * PI * k as f64 / 3.0));
        key.pose.rotation = turn * rng.rotation(0.3);
    }
    let period = keys[2].time - keys[0].time + 1.1;
    problem(&points, keys, E2, Some(period), steps)
}

/// Whether a closed motion's node quaternions, each in its predecessor's
/// hemisphere, end in the hemisphere of `-q_0`.
fn loop_flips(solution: &Solution) -> bool {
    let mut previous = solution.nodes[0].rotation.coords;
    for node in &solution.nodes[1..] {
        let q = node.rotation.coords;
        previous = if previous.dot(&q) < 0.0 { -q } else { q };
    }
    previous.dot(&solution.nodes[0].rotation.coords) < 0.0
}

/// Solved motions: whose objective has E2 (C2 everywhere), and pure E1
/// ones (free motions between keys, whose velocity jumps at each key).
fn cases() -> Vec<(&'static str, Solution)> {
    let full_turn = solved(&full_turn_problem(16));
    assert!(loop_flips(&full_turn), "the full turn's quaternions flip");
    let closed = solved(&random_problem(72, TENSION, true, 16));
    assert!(!loop_flips(&closed), "the random loop's quaternions do not");
    vec![
        ("open", solved(&random_problem(71, TENSION, false, 16))),
        ("open E2", solved(&random_problem(73, E2, false, 16))),
        ("closed", closed),
        ("closed full turn", full_turn),
        ("open E1", solved(&random_problem(74, E1, false, 16))),
        ("closed E1", solved(&random_problem(75, E1, true, 16))),
    ]
}

fn is_e1(label: &str) -> bool {
    label.ends_with("E1")
}

/// What a sample says besides its rotation: the origin's position, velocity
/// and acceleration, the angular velocity and acceleration.
const PARTS: [&str; 5] = [
    "position",
    "velocity",
    "acceleration",
    "angular velocity",
    "angular acceleration",
];

fn parts(s: &Sample) -> [Vector3<f64>; 5] {
    [
        s.pose.translation,
        s.velocity,
        s.acceleration,
        s.angular_velocity,
        s.angular_acceleration,
    ]
}

/// The largest size of each part over `count` samples spread over the range.
fn scales(solution: &Solution, count: usize) -> [f64; 5] {
    let (start, end) = solution.range();
    let mut scales = [0.0f64; 5];
    for i in 0..=count {
        let sample = solution.sample(start + (end - start) * i as f64 / count as f64);
        for (scale, part) in scales.iter_mut().zip(parts(&sample)) {
            *scale = scale.max(part.norm());
        }
    }
    scales
}

/// The largest difference of each part and of the rotation (radians)
/// between `a` and `b`, relative to `scales`.
fn relative_differences(a: &Sample, b: &Sample, scales: &[f64; 5]) -> [f64; 6] {
    let mut out = [0.0; 6];
    for (i, (x, y)) in parts(a).iter().zip(parts(b)).enumerate() {
        out[i] = (x - y).norm() / scales[i];
    }
    out[5] = a.pose.rotation.angle_to(&b.pose.rotation);
    out
}

#[test]
fn nothing_jumps_across_a_node_or_the_seam() {
    // Nor across a key of a motion with E2; a pure E1 motion's velocities
    // do jump there, and must (the free motions on either side differ).
    for (label, solution) in cases() {
        let scales = scales(&solution, 1000);
        assert!(
            scales.iter().all(|&s| s > 1e-3),
            "{label}: every part moves: {scales:?}"
        );
        let times = &solution.grid.times;
        let keys = &solution.grid.key_nodes;
        if is_e1(label) {
            let (start, end) = solution.range();
            let eps = 1e-9 * solution.grid.steps[0];
            for &k in keys {
                let (before, after) = match k {
                    0 if solution.grid.closed => (end - eps, start + eps),
                    // The open ends.
                    0 => continue,
                    k if k + 1 == times.len() => continue,
                    k => (times[k] - eps, times[k] + eps),
                };
                let jumps = relative_differences(
                    &solution.sample(before),
                    &solution.sample(after),
                    &scales,
                );
                assert!(jumps[0] < 1e-6, "{label}: the position jumps at node {k}");
                assert!(
                    jumps[1] > 1e-3,
                    "{label}: the velocity does not jump at key node {k}"
                );
            }
        }
        let mut pairs: Vec<(f64, f64, String)> = (0..times.len())
            .filter(|k| !(is_e1(label) && keys.contains(k)))
            .map(|k| {
                let step = solution.grid.steps[k.min(solution.grid.steps.len() - 1)];
                let eps = 1e-9 * step;
                (times[k] - eps, times[k] + eps, format!("node {k}"))
            })
            .collect();
        if solution.grid.closed && !is_e1(label) {
            let (start, end) = solution.range();
            let eps = 1e-9 * solution.grid.steps[0];
            pairs.push((end - eps, start + eps, "the seam".into()));
        }
        let mut worst = [0.0f64; 6];
        for (before, after, at) in &pairs {
            let jumps =
                relative_differences(&solution.sample(*before), &solution.sample(*after), &scales);
            for (i, &jump) in jumps.iter().enumerate() {
                let what = PARTS.get(i).copied().unwrap_or("rotation");
                assert!(jump < 1e-6, "{label}: {what} jumps by {jump:e} at {at}");
                worst[i] = worst[i].max(jump);
            }
        }
        eprintln!("{label}: largest relative jumps {}", scientific(&worst));
    }
}

#[test]
fn samples_at_the_nodes_are_the_nodes_and_rotations_stay_orthonormal() {
    for (label, solution) in cases() {
        let size = solution
            .nodes
            .iter()
            .map(|p| p.translation.norm())
            .fold(1.0, f64::max);
        let mut at_nodes: Vec<(f64, &Pose)> = solution
            .grid
            .times
            .iter()
            .copied()
            .zip(&solution.nodes)
            .collect();
        if solution.grid.closed {
            at_nodes.push((solution.range().1, &solution.nodes[0]));
        }
        for (k, (t, node)) in at_nodes.into_iter().enumerate() {
            let sample = solution.sample(t);
            let (q, p) = (sample.pose.rotation.coords, node.rotation.coords);
            let rotation = (q - p).norm().min((q + p).norm());
            let translation = (sample.pose.translation - node.translation).norm() / size;
            assert!(
                rotation < 1e-14,
                "{label}: node {k}: rotation off by {rotation:e}"
            );
            assert!(
                translation < 1e-14,
                "{label}: node {k}: translation off by {translation:e}"
            );
        }
        let (start, end) = solution.range();
        for i in 0..=1000 {
            let t = start + (end - start) * (i as f64 + 0.5) / 1001.0;
            let r = solution.sample(t).pose.matrix();
            let off = (r.transpose() * r - Matrix3::identity()).amax();
            assert!(off < 1e-14, "{label}: R^T R - I = {off:e} at {t}");
            assert!((r.determinant() - 1.0).abs() < 1e-14, "{label}: det at {t}");
        }
    }
}

#[test]
fn velocities_and_accelerations_are_the_derivatives_of_the_samples() {
    for (label, solution) in cases() {
        let scales = scales(&solution, 1000);
        let (start, end) = solution.range();
        let at = |t: f64| solution.sample(t);
        let mut worst = [0.0f64; 5];
        for i in 0..97 {
            let t = start + (end - start) * (i as f64 + 0.37) / 97.0;
            let dt = 1e-6;
            let (before, now, after) = (at(t - dt), at(t), at(t + dt));
            let central = |f: fn(&Sample) -> Vector3<f64>| (f(&after) - f(&before)) / (2.0 * dt);
            // R(t + dt) R(t - dt)^T = exp(2 dt [omega]x) in the fixed frame.
            let turn = after.pose.rotation * before.pose.rotation.inverse();
            let checks = [
                (central(|s| s.pose.translation), now.velocity, scales[1]),
                (central(|s| s.velocity), now.acceleration, scales[2]),
                (
                    turn.scaled_axis() / (2.0 * dt),
                    now.angular_velocity,
                    scales[3],
                ),
                (
                    central(|s| s.angular_velocity),
                    now.angular_acceleration,
                    scales[4],
                ),
            ];
            for (j, (difference, reported, scale)) in checks.into_iter().enumerate() {
                let error = (difference - reported).norm() / scale;
                assert!(
                    error < 1e-6,
                    "{label}: {} off by {error:e} at {t}: {difference} vs {reported}",
                    [
                        "velocity",
                        "acceleration",
                        "angular velocity",
                        "angular acceleration"
                    ][j]
                );
                worst[j] = worst[j].max(error);
            }
            // The acceleration from the positions alone.
            let dt = 1e-4;
            let second = (at(t + dt).pose.translation - now.pose.translation * 2.0
                + at(t - dt).pose.translation)
                / (dt * dt);
            let error = (second - now.acceleration).norm() / scales[2];
            assert!(
                error < 1e-5,
                "{label}: second difference off by {error:e} at {t}"
            );
            worst[4] = worst[4].max(error);
        }
        eprintln!(
            "{label}: largest relative derivative errors {}",
            scientific(&worst)
        );
    }
}

/// The largest angle between the rotations, and the largest difference of
/// the angular velocities and accelerations (relative to the reference's
/// size), of `solution` and `reference` at times between the coarsest nodes.
fn sample_errors(solution: &Solution, reference: &Solution) -> [f64; 3] {
    let scales = scales(reference, 1000);
    let (start, end) = reference.range();
    let mut errors = [0.0f64; 3];
    for i in 0..=400 {
        let t = start + (end - start) * (i as f64 + 0.29) / 401.0;
        let (a, b) = (solution.sample(t), reference.sample(t));
        let differences = relative_differences(&a, &b, &scales);
        for (error, difference) in
            errors
                .iter_mut()
                .zip([differences[5], differences[3], differences[4]])
        {
            *error = error.max(difference);
        }
    }
    errors
}

#[test]
fn sampled_rotations_converge_at_second_order() {
    // Motions whose nodes refine at second order, open and closed. Between the nodes the samples keep
    // that order in the rotations and their angular velocities; the angular
    // accelerations converge at first order at least: at an interpolated
    // key the nodes' error has a kink, so their second differences there
    // are O(h) off (motion_theorems' Theorem 3 test shows the same in the
    // barycenter).
    let cases: [(&str, &dyn Fn(usize) -> Problem); 4] = [
        ("closed", &|steps| random_problem(72, TENSION, true, steps)),
        ("closed full turn", &full_turn_problem),
        ("open E1", &|steps| random_problem(74, E1, false, steps)),
        ("open E2", &|steps| random_problem(73, E2, false, steps)),
    ];
    for (label, problem_at) in cases {
        let reference = solved(&problem_at(1024));
        let errors: Vec<[f64; 3]> = [16, 32, 64, 128]
            .iter()
            .map(|&steps| sample_errors(&solved(&problem_at(steps)), &reference))
            .collect();
        for (i, (what, order)) in [
            ("rotation", 3.5),
            ("angular velocity", 3.5),
            ("angular acceleration", 1.8),
        ]
        .into_iter()
        .enumerate()
        {
            let series: Vec<f64> = errors.iter().map(|e| e[i]).collect();
            eprintln!(
                "{label} {what}: errors {}, ratios {:.2?}",
                scientific(&series),
                ratios(&series)
            );
            assert!(
                ratios(&series).iter().all(|&r| r > order),
                "{label} {what}: errors {series:?} ratios {:?}",
                ratios(&series)
            );
        }
    }
}

#[test]
fn nodes_closer_than_their_times_resolve_are_sampled_without_them() {
    // Keys near time 2^40 (times resolved to 2.4e-4), two of them 1e-3
    // apart: the grid's 32 steps between them, 3e-5 long (above the
    // shortest step the grid allows, 2^-22 of the span), are below the
    // resolution of the times, which the library lets through (the
    // service refuses them); the samples skip the nodes no time can tell
    // apart.
    for (energy, closed) in [(E2, false), (E2, true), (E1, false), (E1, true)] {
        let mut rng = Rng(79);
        let points = random_points(&mut rng, 5);
        let mut keys = random_keys(&mut rng, 4, 1.0);
        for key in &mut keys {
            key.time += 2f64.powi(40);
        }
        keys[2].time = keys[1].time + 1e-3;
        let period = closed.then(|| keys[3].time - keys[0].time + 1.0);
        let solution = solve(
            &problem(&points, keys, energy, period, 32),
            &mut Control::default(),
        )
        .expect("a valid problem");
        let times = &solution.grid.times;
        assert!(
            times.windows(2).any(|w| w[1] <= w[0]),
            "some node times coincide"
        );
        let (start, end) = solution.range();
        for i in 0..=200 {
            let sample = solution.sample(start + (end - start) * f64::from(i) / 200.0);
            assert!(
                parts(&sample)
                    .iter()
                    .all(|p| p.iter().all(|x| x.is_finite())),
                "{energy:?} closed {closed}: {sample:?}"
            );
        }
        let sample = solution.sample(times[0]);
        assert!(
            (sample.pose.translation - solution.nodes[0].translation).norm() < 1e-12,
            "{energy:?} closed {closed}: {:?} vs {:?}, {:?}",
            sample.pose,
            solution.nodes[0],
            solution.convergence.reason
        );
    }
}
