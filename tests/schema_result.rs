//! The result document of solved jobs: what it contains, and that its
//! numbers mean what the schema's conventions say (checked against the job's
//! own poses and by finite differences, not against the code that made them).

use std::sync::atomic::AtomicBool;
use std::time::Duration;

use motion_design::export::solve_document;
use motion_design::schema::{Limits, MotionResult, QuaternionOut, ReasonOut, parse_job};
use nalgebra::{Quaternion, UnitQuaternion, Vector3};
use proptest::prelude::*;
use serde_json::{Value, json};

mod common;
use common::example;

fn set(mut job: Value, pointer: &str, value: Value) -> Value {
    *job.pointer_mut(pointer)
        .unwrap_or_else(|| panic!("{pointer} exists")) = value;
    job
}

/// Solves through the shared document path; returns the text and the document.
fn solve_text(job: &Value) -> (String, MotionResult) {
    let text = solve_document(job.to_string().as_bytes(), &Limits::default())
        .unwrap_or_else(|problem| panic!("refused: {problem:#?}"));
    assert_no_nulls(
        &serde_json::from_str(&text).expect("the result is JSON"),
        "",
    );
    let result = serde_json::from_str(&text).expect("the result has the documented shape");
    (text, result)
}

fn solve(job: &Value) -> MotionResult {
    solve_text(job).1
}

/// serde_json writes NaN and infinities as null: a null anywhere is a
/// number that is not one.
fn assert_no_nulls(value: &Value, at: &str) {
    match value {
        Value::Null => panic!("null (a non-finite number) at {at}"),
        Value::Array(items) => {
            for (i, item) in items.iter().enumerate() {
                assert_no_nulls(item, &format!("{at}/{i}"));
            }
        }
        Value::Object(map) => {
            for (key, item) in map {
                assert_no_nulls(item, &format!("{at}/{key}"));
            }
        }
        _ => {}
    }
}

fn rotation(q: &QuaternionOut) -> UnitQuaternion<f64> {
    let q = Quaternion::new(q.w, q.x, q.y, q.z);
    assert!((q.norm() - 1.0).abs() < 1e-12, "unit quaternions out: {q}");
    UnitQuaternion::new_unchecked(q)
}

fn dot(a: &QuaternionOut, b: &QuaternionOut) -> f64 {
    a.w * b.w + a.x * b.x + a.y * b.y + a.z * b.z
}

fn vector(v: [f64; 3]) -> Vector3<f64> {
    Vector3::from(v)
}

#[test]
fn the_issues_example_solves_and_reports_every_part() {
    let (text, result) = solve_text(&example());
    let c = &result.convergence;
    assert!(c.converged, "{c:#?}");
    assert_eq!(c.reason, ReasonOut::Tolerance);
    assert!(text.contains(r#""reason":"tolerance""#));
    assert!(c.iterations >= 1 && c.iterations <= 100);
    assert_eq!(
        c.history.len(),
        c.iterations + 1,
        "the start and every iteration"
    );
    assert_eq!(c.history[0].iteration, 0);
    assert!(c.solve_ms > 0.0 && c.solve_ms < 30_000.0);
    assert!(c.constraint_violation < 1e-12);

    assert_eq!(result.discretization.nodes, 2 * 32 + 1);
    assert_eq!(result.samples.len(), 101);
    assert_eq!(result.keys.len(), 3);
    let times: Vec<f64> = result.keys.iter().map(|k| k.time).collect();
    assert_eq!(times, [0.0, 1.0, 2.5]);
    // Keys without a weight are interpolated; the weighted one is approximated.
    assert!(result.keys[0].deviation < 1e-9);
    assert!(result.keys[1].deviation < 1e-9);
    assert!(result.keys[2].deviation > 1e-9);

    let e = &result.energy;
    assert!(e.e2 > 0.0 && e.e1 > 0.0 && e.fit > 0.0);
    assert!((e.objective - (1.0 * e.e2 + 0.05 * e.e1 + e.fit)).abs() < 1e-9 * e.objective);
    assert!((e.e2 - (e.e2_barycentric + e.e2_rotational)).abs() < 1e-9 * e.e2);
    // Optional parts are left out unless asked for.
    let document: Value = serde_json::from_str(&text).expect("JSON");
    assert!(document.get("nodes").is_none());
    assert!(document.get("feature_paths").is_none());
}

#[test]
fn the_motion_passes_through_the_interpolated_keys_as_given() {
    let result = solve(&example());
    let at = |t: f64| {
        result
            .samples
            .iter()
            .find(|s| (s.time - t).abs() < 1e-12)
            .unwrap_or_else(|| panic!("a sample at {t}"))
    };
    let start = at(0.0);
    assert!(rotation(&start.rotation).angle() < 1e-9);
    assert!(vector(start.translation).norm() < 1e-9);
    // Key 1: the row-major matrix [[0,-1,0],[1,0,0],[0,0,1]], +90 degrees about z.
    let key = at(1.0);
    let quarter = UnitQuaternion::from_axis_angle(&Vector3::z_axis(), std::f64::consts::FRAC_PI_2);
    assert!(rotation(&key.rotation).angle_to(&quarter) < 1e-9);
    assert!((vector(key.translation) - Vector3::new(1.0, 0.0, 0.0)).norm() < 1e-9);
}

#[test]
fn samples_are_at_the_requested_times_in_the_requested_order() {
    let times = [2.5, 0.0, 1.3, 0.7, 1.3];
    let result = solve(&set(example(), "/samples", json!({"times": times})));
    let got: Vec<f64> = result.samples.iter().map(|s| s.time).collect();
    assert_eq!(got, times);
    assert_eq!(result.samples[2], result.samples[4], "one time, one pose");
}

#[test]
fn a_rate_gives_frames_one_over_the_rate_apart() {
    let result = solve(&set(example(), "/samples", json!({"rate": 30})));
    assert_eq!(
        result.samples.len(),
        76,
        "2.5 time units at 30 frames each, both ends"
    );
    for (k, sample) in result.samples.iter().enumerate() {
        assert!((sample.time - k as f64 / 30.0).abs() < 1e-12, "frame {k}");
    }
}

#[test]
fn velocities_and_accelerations_are_those_of_the_body_origin_and_the_world_frame() {
    // The example's barycenter (0, 0.05, 0.36) is not the body origin, so
    // the origin's velocity differs from the barycenter's.
    let t = 1.7;
    let dt = 1e-6;
    let result = solve(&set(
        example(),
        "/samples",
        json!({"times": [t - dt, t, t + dt]}),
    ));
    let [before, now, after] = [&result.samples[0], &result.samples[1], &result.samples[2]];
    let velocity = (vector(after.translation) - vector(before.translation)) / (2.0 * dt);
    assert!(
        (velocity - vector(now.velocity)).norm() < 1e-6 * velocity.norm().max(1.0),
        "{velocity} vs {:?}",
        now.velocity
    );
    // World-frame angular velocity: R(t + dt) R(t - dt)^T = exp(2 dt [w]x).
    let turn = rotation(&after.rotation) * rotation(&before.rotation).inverse();
    let omega = turn.scaled_axis() / (2.0 * dt);
    assert!(
        (omega - vector(now.angular_velocity)).norm() < 1e-6 * omega.norm().max(1.0),
        "{omega} vs {:?}",
        now.angular_velocity
    );
    assert!(omega.norm() > 0.1, "the body does turn here");
    // The accelerations are the velocities' derivatives, in the same frames.
    let acceleration = (vector(after.velocity) - vector(before.velocity)) / (2.0 * dt);
    assert!(
        (acceleration - vector(now.acceleration)).norm() < 1e-5 * acceleration.norm().max(1.0),
        "{acceleration} vs {:?}",
        now.acceleration
    );
    let alpha = (vector(after.angular_velocity) - vector(before.angular_velocity)) / (2.0 * dt);
    assert!(
        (alpha - vector(now.angular_acceleration)).norm() < 1e-5 * alpha.norm().max(1.0),
        "{alpha} vs {:?}",
        now.angular_acceleration
    );
    assert!(alpha.norm() > 1e-3, "the turning does change here: {alpha}");
}

#[test]
fn consecutive_quaternions_never_flip_sign() {
    // Three and a half turns about z, with keys given with either sign.
    let keys: Vec<Value> = (0..8)
        .map(|i| {
            let angle = i as f64 * 2.8;
            let (s, c) = (angle / 2.0).sin_cos();
            let sign = if i % 2 == 0 { 1.0 } else { -1.0 };
            json!({
                "time": i as f64,
                "rotation": {"w": sign * c, "x": 0.0, "y": sign * 0.0, "z": sign * s},
                "translation": [i as f64, 0, 0]
            })
        })
        .collect();
    let job = set(example(), "/keys", Value::Array(keys));
    let job = set(job, "/output", json!({"nodes": true}));
    let result = solve(&job);
    assert!(result.convergence.converged, "{:#?}", result.convergence);
    for pair in result.samples.windows(2) {
        assert!(dot(&pair[0].rotation, &pair[1].rotation) > 0.0, "{pair:?}");
    }
    let nodes = result.nodes.expect("nodes asked for");
    for pair in nodes.windows(2) {
        assert!(dot(&pair[0].rotation, &pair[1].rotation) > 0.0, "{pair:?}");
    }
    // The motion does turn through more than pi, so a naive sign would have flipped.
    let last = result.samples.last().expect("samples");
    assert!(last.rotation.w < -0.5, "{last:?}");
}

#[test]
fn nodes_and_feature_paths_come_only_when_asked() {
    let job = set(
        example(),
        "/output",
        json!({"nodes": true, "feature_paths": true}),
    );
    let job = set(job, "/samples", json!({"times": [0.0, 1.0, 2.0]}));
    let result = solve(&job);

    let nodes = result.nodes.as_ref().expect("nodes");
    assert_eq!(nodes.len(), result.discretization.nodes);
    assert_eq!(
        (nodes[0].time, nodes[32].time, nodes[64].time),
        (0.0, 1.0, 2.5)
    );
    for (k, pair) in nodes.windows(2).enumerate() {
        let step = if k < 32 { 1.0 / 32.0 } else { 1.5 / 32.0 };
        assert!(
            (pair[1].time - pair[0].time - step).abs() < 1e-12,
            "step {k}"
        );
    }
    let quarter = UnitQuaternion::from_axis_angle(&Vector3::z_axis(), std::f64::consts::FRAC_PI_2);
    assert!(rotation(&nodes[32].rotation).angle_to(&quarter) < 1e-9);

    let paths = result.feature_paths.as_ref().expect("feature paths");
    let points = [
        [0.6, 0.0, 0.0],
        [-0.6, 0.0, 0.0],
        [0.0, 0.25, 0.0],
        [0.0, 0.0, 0.9],
    ];
    assert_eq!(paths.len(), points.len(), "one path per feature point");
    for (path, point) in paths.iter().zip(points) {
        assert_eq!(path.len(), 3, "one position per sample time");
        for (position, sample) in path.iter().zip(&result.samples) {
            let expected = rotation(&sample.rotation) * vector(point) + vector(sample.translation);
            assert!((vector(*position) - expected).norm() < 1e-12);
        }
    }
    // At key 1 (+90 degrees about z, then 1 along x) the first point is at (1, 0.6, 0).
    assert!((vector(paths[0][1]) - Vector3::new(1.0, 0.6, 0.0)).norm() < 1e-9);

    let only_nodes = solve(&set(example(), "/output", json!({"nodes": true})));
    assert!(only_nodes.nodes.is_some() && only_nodes.feature_paths.is_none());
    let only_paths = solve(&set(example(), "/output", json!({"feature_paths": true})));
    assert!(only_paths.nodes.is_none() && only_paths.feature_paths.is_some());
}

#[test]
fn a_closed_motion_returns_to_its_start_after_one_period() {
    let job = set(example(), "/closed", json!(true));
    let job = set(job, "/period", json!(4.0));
    let job = set(job, "/output", json!({"nodes": true}));
    let result = solve(&job);
    assert!(result.convergence.converged);
    let nodes = result.nodes.expect("nodes");
    assert_eq!(
        nodes.len(),
        3 * 32,
        "one period, the first node not repeated"
    );
    assert!(nodes.last().expect("nodes").time < 4.0);
    let first = &result.samples[0];
    let last = result.samples.last().expect("samples");
    assert_eq!((first.time, last.time), (0.0, 4.0));
    assert!(rotation(&first.rotation).angle_to(&rotation(&last.rotation)) < 1e-9);
    assert!((vector(first.translation) - vector(last.translation)).norm() < 1e-9);
    assert!((vector(first.velocity) - vector(last.velocity)).norm() < 1e-6);
}

#[test]
fn a_mass_distribution_body_reports_its_six_equivalent_feature_paths() {
    let body = json!({"mass": 5, "barycenter": [0, 0.05, 0.36], "second_moment": [[0.72, 0, 0], [0, 0.3, -0.09], [0, -0.09, 1.5]]});
    let job = set(example(), "/body", body);
    let job = set(job, "/output", json!({"feature_paths": true}));
    let result = solve(&job);
    assert!(result.convergence.converged);
    let paths = result.feature_paths.expect("feature paths");
    assert_eq!(paths.len(), 6);
    assert!(paths.iter().all(|p| p.len() == 101));
}

#[test]
fn a_run_that_stops_early_says_why_and_still_returns_its_motion() {
    let job = parse_job(example().to_string().as_bytes(), &Limits::default()).expect("valid");

    let cancel = AtomicBool::new(true);
    let cancelled = job.run(Some(&cancel), None, None).expect("solves");
    assert_eq!(cancelled.convergence.reason, ReasonOut::Cancelled);
    assert!(!cancelled.convergence.converged);
    assert_eq!(cancelled.samples.len(), 101);

    let capped = job.run(None, None, Some(Duration::ZERO)).expect("solves");
    assert_eq!(capped.convergence.reason, ReasonOut::TimeLimit);
    assert_eq!(capped.samples.len(), 101);

    let one = set(example(), "/solver/max_iterations", json!(1));
    let (text, result) = solve_text(&one);
    assert_eq!(result.convergence.reason, ReasonOut::MaxIterations);
    assert!(text.contains(r#""reason":"max_iterations""#));
    assert_eq!(result.convergence.iterations, 1);
}

#[test]
fn progress_hears_every_grid_and_every_iteration_with_its_phase() {
    use motion_design::motion::{Phase, Progress};
    let job = parse_job(example().to_string().as_bytes(), &Limits::default()).expect("valid");
    let mut heard: Vec<Progress> = Vec::new();
    let mut listen = |p: &Progress| heard.push(*p);
    let result = job.run(None, Some(&mut listen), None).expect("solves");
    let c = &result.convergence;
    let nodes = job.problem().count_nodes();
    // The grid of half the steps (the error estimate's) first: its setup,
    // then its start and iterations as `coarse`; then the job's own grid's
    // setup and its start and iterations as `newton`.
    let phases: Vec<(Phase, usize)> = heard.iter().map(|p| (p.phase, p.iteration)).collect();
    let mut expected = vec![(Phase::Setup, 0)];
    expected.extend((0..=c.coarse_iterations).map(|i| (Phase::Coarse, i)));
    expected.push((Phase::Setup, 0));
    expected.extend((0..=c.iterations).map(|i| (Phase::Newton, i)));
    assert_eq!(phases, expected);
    let half = heard[0].nodes;
    assert!(half < nodes && heard[1].nodes == half, "{heard:?}");
    let fine = &heard[c.coarse_iterations + 2..];
    assert!(fine.iter().all(|p| p.nodes == nodes), "{fine:?}");
    // A setup has no objective yet; every iteration reports finite ones,
    // the last the result's own.
    for p in &heard {
        assert_eq!(p.objective.is_some(), p.phase != Phase::Setup, "{p:?}");
        assert_eq!(p.gradient_norm.is_some(), p.phase != Phase::Setup, "{p:?}");
        assert!(p.objective.is_none_or(f64::is_finite), "{p:?}");
    }
    let last = heard.last().expect("heard");
    assert_eq!(last.gradient_norm, Some(c.gradient_norm));
}

#[test]
fn the_result_document_has_exactly_the_issues_members() {
    let job = set(
        example(),
        "/output",
        json!({"nodes": true, "feature_paths": true}),
    );
    let (text, _) = solve_text(&job);
    let document: Value = serde_json::from_str(&text).expect("JSON");
    let keys = |v: &Value| -> Vec<String> {
        let mut keys: Vec<String> = v.as_object().expect("an object").keys().cloned().collect();
        keys.sort();
        keys
    };
    assert_eq!(
        keys(&document),
        [
            "convergence",
            "discretization",
            "energy",
            "feature_paths",
            "keys",
            "nodes",
            "samples",
            "warnings"
        ]
    );
    assert_eq!(document["warnings"], json!([]));
    assert_eq!(
        keys(&document["samples"][0]),
        [
            "acceleration",
            "angular_acceleration",
            "angular_velocity",
            "rotation",
            "time",
            "translation",
            "velocity"
        ]
    );
    assert_eq!(
        keys(&document["samples"][0]["rotation"]),
        ["w", "x", "y", "z"]
    );
    assert_eq!(
        keys(&document["energy"]),
        [
            "e1",
            "e2",
            "e2_barycentric",
            "e2_rotational",
            "e3",
            "e3_barycentric",
            "e3_rotational",
            "fit",
            "objective"
        ]
    );
    assert_eq!(keys(&document["keys"][0]), ["deviation", "time"]);
    assert_eq!(
        keys(&document["convergence"]),
        [
            "coarse_iterations",
            "constraint_violation",
            "converged",
            "gradient_norm",
            "history",
            "iterations",
            "max_imbalance",
            "reason",
            "relative_imbalance",
            "solve_ms"
        ]
    );
    assert_eq!(
        keys(&document["convergence"]["history"][0]),
        ["gradient_norm", "iteration", "objective", "step"]
    );
    assert_eq!(
        keys(&document["discretization"]),
        ["estimated_error", "nodes"]
    );
    assert_eq!(
        keys(&document["discretization"]["estimated_error"]),
        ["objective", "rotation", "translation"]
    );
    assert_eq!(
        keys(&document["nodes"][0]),
        ["rotation", "time", "translation"]
    );
    assert!(
        document["feature_paths"][0][0]
            .as_array()
            .is_some_and(|p| p.len() == 3)
    );
}

/// The example with its times, translations, body size and weights scaled.
fn scaled(time: f64, translation: f64, size: f64, weight: f64) -> Value {
    let points: Vec<Vec<f64>> = example()["body"]["points"]
        .as_array()
        .expect("points")
        .iter()
        .map(|p| {
            p.as_array()
                .expect("a point")
                .iter()
                .map(|c| c.as_f64().expect("a number") * size)
                .collect()
        })
        .collect();
    let mut job = set(example(), "/body/points", json!(points));
    job = set(
        job,
        "/body/weights",
        json!([weight, weight, weight, 2.0 * weight]),
    );
    for (i, (t, p)) in [
        (0.0, [0.0, 0.0, 0.0]),
        (1.0, [1.0, 0.0, 0.0]),
        (2.5, [2.0, 1.0, 0.0]),
    ]
    .into_iter()
    .enumerate()
    {
        job = set(job, &format!("/keys/{i}/time"), json!(t * time));
        let p = p.map(|c| c * translation);
        job = set(job, &format!("/keys/{i}/translation"), json!(p));
    }
    job
}

#[test]
fn sizable_units_solve_and_extreme_ones_are_refused_never_panic_or_nan() {
    let sensible = [
        (1.0, 1.0, 1.0, 1.0),
        (1e-3, 1e3, 1e3, 1.0),
        (1e3, 1e-3, 1e-3, 1e3),
        (1e-9, 1e9, 1e9, 1e-6),
        (60.0, 1e-2, 1e-2, 1e6),
    ];
    for (time, translation, size, weight) in sensible {
        let job = scaled(time, translation, size, weight);
        let result = solve(&job);
        assert!(
            result.convergence.converged,
            "{time} {translation} {size} {weight}: {:#?}",
            result.convergence
        );
    }
    let extreme = [
        (1e-90, 1.0, 1.0, 1.0),
        (1e-60, 1.0, 1.0, 1.0),
        (1.0, 1.0, 1e150, 1.0),
        (1.0, 1.0, 1.0, 1e300),
        (1.0, 1e150, 1.0, 1.0),
        (1e150, 1.0, 1.0, 1.0),
        (1.0, 1.0, 1e-150, 1.0),
        (1.0, 1.0, 1.0, 1e-300),
        (1e-150, 1e150, 1e150, 1e300),
        (1e150, 1e-150, 1e-150, 1e-300),
    ];
    for (time, translation, size, weight) in extreme {
        let job = scaled(time, translation, size, weight);
        match parse_job(job.to_string().as_bytes(), &Limits::default()) {
            Err(problem) => assert_eq!(problem.status, 422, "{problem:?}"),
            Ok(valid) => {
                let text = valid
                    .run(None, None, None)
                    .expect("solves")
                    .to_json()
                    .expect("serializes");
                let document: Value = serde_json::from_str(&text).expect("JSON");
                assert_no_nulls(&document, "");
            }
        }
    }
}

#[test]
fn the_history_reports_the_same_objective_as_the_energy() {
    // E2 and E1 both, an approximated key (the example's last), and an
    // off-centre body whose barycenter path carries much of the objective.
    for job in [
        example(),
        set(example(), "/body/points/0", json!([0.6, 0.4, 0.2])),
        set(
            set(example(), "/closed", json!(true)),
            "/period",
            json!(4.0),
        ),
    ] {
        let result = solve(&job);
        let e = &result.energy;
        assert!(e.fit > 0.0 && e.e1 > 0.0 && e.e2_barycentric > 0.0, "{e:?}");
        let last = result.convergence.history.last().expect("a history");
        let scale = e.objective.abs().max(1.0);
        assert!(
            (last.objective - e.objective).abs() <= 1e-9 * scale,
            "history {} against energy {}",
            last.objective,
            e.objective
        );
        // The objective, recomputed from its parts.
        let weights = job["energy"].clone();
        let (e2, e1) = (
            weights["e2"].as_f64().unwrap(),
            weights["e1"].as_f64().unwrap(),
        );
        let sum = e2 * e.e2 + e1 * e.e1 + e.fit;
        assert!((sum - e.objective).abs() <= 1e-12 * scale, "{e:?}");
        // The iteration only lowers it.
        for pair in result.convergence.history.windows(2) {
            assert!(pair[1].objective <= pair[0].objective * (1.0 + 1e-12));
        }
    }
}

/// A small closed or open version of the example, its sizes scaled by
/// powers of ten: every number in the job spans 1e-150..1e150.
fn extreme_job() -> impl Strategy<Value = Value> {
    // Mostly everyday sizes, so that one extreme number at a time is tried
    // as often as many together.
    let exponent = || prop_oneof![2 => -2i32..=2, 1 => -150i32..=150];
    (
        (exponent(), exponent(), exponent(), exponent()),
        (exponent(), exponent(), exponent()),
        any::<bool>(),
        1u64..=4,
    )
        .prop_map(
            |((time, translation, size, weight), (period, key_weight, energy), closed, steps)| {
                let p = |e: i32| 10f64.powi(e);
                let mut job = scaled(p(time), p(translation), p(size), p(weight));
                job = set(job, "/keys/2/weight", json!(p(key_weight)));
                job = set(job, "/energy", json!({"e2": 1.0, "e1": p(energy)}));
                job = set(job, "/discretization", json!({"steps_per_interval": steps}));
                job = set(job, "/samples", json!({"count": 7}));
                job = set(job, "/solver/max_iterations", json!(8));
                if closed {
                    job = set(job, "/closed", json!(true));
                    // Longer than the keys' span (2.5 time units), by a factor
                    // of 1..1e150.
                    job = set(job, "/period", json!(2.6 * p(time) * p(period.abs())));
                }
                job
            },
        )
}

proptest! {
    #![proptest_config(ProptestConfig {
        cases: 96,
        rng_seed: proptest::test_runner::RngSeed::Fixed(20_261_215),
        failure_persistence: None,
        ..ProptestConfig::default()
    })]

    /// Issue 12: a job either is refused before solving, with a pointer, or
    /// solves to finite numbers only (the result's own last check, which
    /// would turn a non-finite number into a failed run, never fires).
    #[test]
    fn jobs_at_extreme_scales_are_refused_or_give_only_finite_numbers(job in extreme_job()) {
        match parse_job(job.to_string().as_bytes(), &Limits::default()) {
            Err(problem) => {
                prop_assert_eq!(problem.status, 422, "{:?}", problem);
                prop_assert!(!problem.errors.is_empty());
            }
            Ok(valid) => {
                let result = valid.run(None, None, None);
                prop_assert!(result.is_ok(), "{}: {:?}", job, result.err());
                let text = result.unwrap().to_json().expect("serializes");
                let document: Value = serde_json::from_str(&text).expect("JSON");
                assert_no_nulls(&document, "");
            }
        }
    }
}

#[test]
fn a_closed_motion_with_a_huge_period_is_refused_before_solving() {
    // Issue 12's finding: period 1e160 answered 200 with null samples.
    for period in [1e160, 1e200, 1e300] {
        let job = set(
            set(example(), "/closed", json!(true)),
            "/period",
            json!(period),
        );
        let problem = parse_job(job.to_string().as_bytes(), &Limits::default())
            .expect_err("refused before solving");
        assert_eq!(problem.status, 422);
        assert!(
            problem.errors.iter().any(|e| e.pointer == "/period"),
            "{problem:#?}"
        );
    }
}

#[test]
fn a_body_too_large_for_its_second_moment_to_be_squared_is_refused() {
    // Found by the property test above: points near 1e77 (second moment about
    // 1e155) over steps of 1e87 passed every other check, and the gradient
    // norm overflowed.
    let mut job = scaled(1e87, 1.0, 1e77, 10.0);
    job = set(job, "/discretization/steps_per_interval", json!(1));
    job = set(job, "/keys/2/weight", json!(1e-56));
    job = set(job, "/energy", json!({"e2": 1.0, "e1": 1.0}));
    let problem = parse_job(job.to_string().as_bytes(), &Limits::default())
        .expect_err("refused before solving");
    assert_eq!(
        problem
            .errors
            .iter()
            .map(|e| e.pointer.as_str())
            .collect::<Vec<_>>(),
        ["/body"],
        "{problem:#?}"
    );
    assert!(problem.errors[0].message.contains("second moment"));
}

#[test]
fn the_accuracy_mode_answers_within_its_target_or_says_it_could_not() {
    let accurate = set(example(), "/discretization", json!({"accuracy": 1e-6}));
    let result = solve(&accurate);
    let estimate = result.discretization.estimated_error.expect("an estimate");
    assert!(estimate.objective <= 1e-6, "{estimate:?}");
    assert!(result.warnings.is_empty(), "{:?}", result.warnings);
    // Under a node cap too small for the target: the finest grid allowed,
    // and a warning naming the field.
    let limits = Limits {
        max_nodes: 200,
        ..Limits::default()
    };
    let strict = set(example(), "/discretization", json!({"accuracy": 1e-12}));
    let job = parse_job(strict.to_string().as_bytes(), &limits).expect("valid");
    let capped = job.run(None, None, None).expect("solves");
    assert!(capped.discretization.nodes <= 200);
    let warning = capped
        .warnings
        .iter()
        .find(|w| w.pointer == "/discretization/accuracy")
        .expect("a warning at /discretization/accuracy");
    assert!(warning.message.contains("not met"), "{}", warning.message);
    // A grid whose run ends at the iteration cap: answered as it stands,
    // with no estimate, and a warning naming the field.
    let short = set(accurate, "/solver/max_iterations", json!(1));
    let result = solve(&short);
    assert!(result.discretization.estimated_error.is_none());
    let warning = result
        .warnings
        .iter()
        .find(|w| w.pointer == "/discretization/accuracy")
        .expect("a warning at /discretization/accuracy");
    assert!(
        warning.message.contains("not met") && warning.message.contains("max_iterations"),
        "{}",
        warning.message
    );
}

#[test]
fn an_accuracy_out_of_range_or_beside_another_form_is_refused_by_pointer() {
    for (discretization, pointer) in [
        (json!({"accuracy": 0.0}), "/discretization/accuracy"),
        (json!({"accuracy": 2.0}), "/discretization/accuracy"),
        (json!({"accuracy": 1e-20}), "/discretization/accuracy"),
        (
            json!({"accuracy": 1e-6, "steps_per_interval": 8}),
            "/discretization",
        ),
    ] {
        let job = set(example(), "/discretization", discretization.clone());
        let problem =
            parse_job(job.to_string().as_bytes(), &Limits::default()).expect_err("refused");
        assert!(
            problem.errors.iter().any(|e| e.pointer == pointer),
            "{discretization}: {:?}",
            problem.errors
        );
    }
}
