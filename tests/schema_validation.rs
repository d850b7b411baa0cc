//! Every refusal of a job, through the library: the status, and the exact
//! JSON pointers of the offending fields. None of these needs the solver.

use motion_design::schema::{Limits, ProblemDetails, ValidJob, parse_job, problem_type};
use serde_json::{Value, json};

mod common;
use common::example;

/// The example with the value at `pointer` replaced (or added).
fn with(mut job: Value, pointer: &str, value: Value) -> Value {
    let (parent, key) = pointer.rsplit_once('/').expect("a pointer below the root");
    let parent = job.pointer_mut(parent).expect("the parent exists");
    match parent {
        Value::Object(map) => {
            map.insert(key.to_string(), value);
        }
        Value::Array(items) => items[key.parse::<usize>().expect("an index")] = value,
        _ => panic!("{pointer} is not inside an object or array"),
    }
    job
}

/// The example with the field at `pointer` removed.
fn without(mut job: Value, pointer: &str) -> Value {
    let (parent, key) = pointer.rsplit_once('/').expect("a pointer below the root");
    match job.pointer_mut(parent).expect("the parent exists") {
        Value::Object(map) => {
            map.remove(key);
        }
        Value::Array(items) => {
            items.remove(key.parse::<usize>().expect("an index"));
        }
        _ => panic!("{pointer} is not inside an object or array"),
    }
    job
}

fn parse(job: &Value) -> Result<ValidJob, ProblemDetails> {
    parse_job(job.to_string().as_bytes(), &Limits::default())
}

fn accepted(job: &Value) -> ValidJob {
    match parse(job) {
        Ok(job) => job,
        Err(problem) => panic!("refused: {problem:#?}"),
    }
}

/// The pointers of a 422 refusal, in the problem's order.
fn refused_with(job: &Value, limits: &Limits) -> Vec<String> {
    let problem = match parse_job(job.to_string().as_bytes(), limits) {
        Ok(_) => panic!("accepted: {job}"),
        Err(problem) => problem,
    };
    assert_eq!(problem.status, 422, "{problem:#?}");
    assert_eq!(problem.kind, problem_type::INVALID_JOB);
    assert!(!problem.errors.is_empty());
    for error in &problem.errors {
        assert!(!error.message.is_empty(), "{problem:#?}");
    }
    problem.errors.into_iter().map(|e| e.pointer).collect()
}

fn refused(job: &Value) -> Vec<String> {
    refused_with(job, &Limits::default())
}

fn message_at(job: &Value, pointer: &str) -> String {
    let problem = parse(job).expect_err("refused");
    problem
        .errors
        .into_iter()
        .find(|e| e.pointer == pointer)
        .unwrap_or_else(|| panic!("no error at {pointer}"))
        .message
}

#[test]
fn the_issues_example_is_accepted_with_its_grid_and_samples() {
    let job = accepted(&example());
    assert_eq!(job.nodes(), 2 * 32 + 1);
    assert_eq!(job.sample_count(), 101);
    assert_eq!(job.time_limit(), Some(std::time::Duration::from_secs(30)));
    let times = job.sample_times();
    assert_eq!((times[0], times[100]), (0.0, 2.5));
    assert!((times[40] - 1.0).abs() < 1e-15);
}

#[test]
fn defaults_fill_what_is_left_out() {
    let mut job = example();
    for field in [
        "energy",
        "closed",
        "period",
        "discretization",
        "samples",
        "solver",
        "output",
    ] {
        job = without(job, &format!("/{field}"));
    }
    let job = accepted(&job);
    assert_eq!(job.nodes(), 2 * 32 + 1, "32 steps per interval");
    assert_eq!(job.sample_count(), 101);
    assert_eq!(
        job.time_limit(),
        Some(std::time::Duration::from_millis(30_000))
    );
    let energy = job.problem().energy;
    assert_eq!((energy.e2, energy.e1), (1.0, 0.0));
}

#[test]
fn the_three_rotation_forms_give_the_same_rotations_a_person_means() {
    let job = accepted(&example());
    let keys = &job.problem().keys;
    let z = nalgebra::Vector3::z_axis();
    let quarter_turn = nalgebra::UnitQuaternion::from_axis_angle(&z, std::f64::consts::FRAC_PI_2);
    assert!(keys[0].pose.rotation.angle() < 1e-15);
    // The row-major matrix [[0,-1,0],[1,0,0],[0,0,1]] maps x to y: +90 degrees about z.
    assert!(keys[1].pose.rotation.angle_to(&quarter_turn) < 1e-12);
    let x = keys[1].pose.rotation * nalgebra::Vector3::x();
    assert!((x - nalgebra::Vector3::y()).norm() < 1e-12);
    let turn = nalgebra::UnitQuaternion::from_axis_angle(&z, 1.2);
    assert!(keys[2].pose.rotation.angle_to(&turn) < 1e-12);
    assert_eq!(keys[2].weight, Some(50.0));
    assert_eq!(keys[1].weight, None);
}

#[test]
fn an_interval_held_at_the_shortest_step_is_named_in_a_warning() {
    let mut job = example();
    let first = job["keys"][0]["time"].as_f64().unwrap();
    job["keys"][1]["time"] = json!(first + 1e-9);
    let valid = accepted(&job);
    let warnings = valid.warnings();
    assert_eq!(warnings.len(), 1, "{warnings:?}");
    assert_eq!(warnings[0].pointer, "/keys/1/time");
    assert!(warnings[0].message.contains("gets 1 steps"), "{warnings:?}");
    assert!(warnings[0].message.contains("2^-22"), "{warnings:?}");
    // The grid is the one warned of: that interval is one step.
    let problem = valid.problem();
    assert_eq!(problem.count_nodes(), 32 * (problem.keys.len() - 2) + 1 + 1);
}

#[test]
// 0.7071 is 1/sqrt(2) rounded on purpose: the rounding is what is tested.
#[allow(clippy::approx_constant)]
fn a_quaternion_rounded_to_four_digits_is_normalized_with_a_warning() {
    // As a GUI shows a quarter turn about z: norm 0.99999041.
    let job = with(
        example(),
        "/keys/0/rotation",
        json!({"w": 0.7071, "x": 0, "y": 0, "z": 0.7071}),
    );
    let valid = accepted(&job);
    let rotation = valid.problem().keys[0].pose.rotation;
    assert!((rotation.quaternion().norm() - 1.0).abs() < 1e-15);
    assert!((rotation.angle() - std::f64::consts::FRAC_PI_2).abs() < 1e-12);
    let warnings = valid.warnings();
    assert_eq!(warnings.len(), 1, "{warnings:?}");
    assert_eq!(warnings[0].pointer, "/keys/0/rotation");
    assert!(warnings[0].message.contains("0.99999"), "{warnings:?}");
    assert!(warnings[0].message.contains("normalized"), "{warnings:?}");
    // Within 1e-3 still; a unit quaternion to double precision warns of nothing.
    let s = (1.0 + 9e-4) / 2f64.sqrt();
    let near = with(
        example(),
        "/keys/0/rotation",
        json!({"w": s, "x": 0, "y": 0, "z": s}),
    );
    assert_eq!(accepted(&near).warnings().len(), 1);
    let h = std::f64::consts::FRAC_1_SQRT_2;
    let exact = with(
        example(),
        "/keys/0/rotation",
        json!({"w": h, "x": 0, "y": 0, "z": h}),
    );
    assert_eq!(accepted(&exact).warnings(), []);
    assert_eq!(accepted(&example()).warnings(), []);
}

#[test]
fn a_quaternion_off_unit_norm_is_refused_not_normalized() {
    for w in [2.0, 1.0 + 2e-3, 1.0 - 1.1e-3, 0.0] {
        let job = with(
            example(),
            "/keys/0/rotation",
            json!({"w": w, "x": 0, "y": 0, "z": 0}),
        );
        assert_eq!(refused(&job), ["/keys/0/rotation"], "w = {w}");
    }
    assert!(
        message_at(
            &with(example(), "/keys/0/rotation/w", json!(2)),
            "/keys/0/rotation"
        )
        .contains("norm")
    );
}

#[test]
fn a_quaternion_missing_a_component_is_refused() {
    let job = with(
        example(),
        "/keys/0/rotation",
        json!({"w": 1, "x": 0, "y": 0}),
    );
    assert_eq!(refused(&job), ["/keys/0/rotation"]);
    assert!(message_at(&job, "/keys/0/rotation").contains('z'));
}

#[test]
fn a_matrix_that_is_not_a_rotation_is_refused() {
    let reflection = json!([[1, 0, 0], [0, 1, 0], [0, 0, -1]]);
    let scaled = json!([[2, 0, 0], [0, 2, 0], [0, 0, 2]]);
    let sheared = json!([[1, 0.01, 0], [0, 1, 0], [0, 0, 1]]);
    for matrix in [reflection, scaled, sheared] {
        let job = with(example(), "/keys/1/rotation/matrix", matrix.clone());
        assert_eq!(refused(&job), ["/keys/1/rotation/matrix"], "{matrix}");
    }
    let job = with(
        example(),
        "/keys/1/rotation/matrix",
        json!([[1, 0, 0], [0, 1, 0], [0, 0, -1]]),
    );
    assert!(message_at(&job, "/keys/1/rotation/matrix").contains("determinant"));
}

#[test]
fn an_almost_orthonormal_matrix_is_accepted() {
    let c = (0.3f64).cos();
    let s = (0.3f64).sin() + 4e-7;
    let job = with(
        example(),
        "/keys/1/rotation/matrix",
        json!([[c, -s, 0], [s, c, 0], [0, 0, 1]]),
    );
    let rotation = accepted(&job).problem().keys[1].pose.rotation;
    assert!((rotation.angle() - 0.3).abs() < 1e-6);
}

#[test]
fn a_rounded_matrix_is_replaced_by_the_nearest_rotation_with_a_warning() {
    // A rotation by 0.3 about z, rounded to 4 digits; and one scaled by
    // 1 + 4e-4 along x (M^T M off by 8e-4).
    let rounded = json!([[0.9553, -0.2955, 0], [0.2955, 0.9553, 0], [0, 0, 1]]);
    let (c, s) = (0.3f64.cos(), 0.3f64.sin());
    let stretched = json!([[c * 1.0004, -s, 0], [s * 1.0004, c, 0], [0, 0, 1]]);
    for matrix in [rounded, stretched] {
        let job = with(example(), "/keys/1/rotation/matrix", matrix.clone());
        let valid = accepted(&job);
        let rotation = valid.problem().keys[1].pose.rotation;
        // The nearest rotation of a matrix this close to Rz(0.3) is Rz(a)
        // with a within its rounding of 0.3; polar decomposition keeps the axis.
        assert!((rotation.angle() - 0.3).abs() < 2e-4, "{matrix}");
        let axis = rotation.axis().expect("a rotation").into_inner();
        assert!((axis.z - 1.0).abs() < 1e-12, "{matrix}: {axis}");
        let m = rotation.to_rotation_matrix().into_inner();
        assert!((m.transpose() * m - nalgebra::Matrix3::identity()).amax() < 1e-14);
        let warnings = valid.warnings();
        assert_eq!(warnings.len(), 1, "{warnings:?}");
        assert_eq!(warnings[0].pointer, "/keys/1/rotation/matrix");
        assert!(warnings[0].message.contains("nearest rotation"));
    }
    let off = json!([[1.002, 0, 0], [0, 1, 0], [0, 0, 1]]);
    assert_eq!(
        refused(&with(example(), "/keys/1/rotation/matrix", off)),
        ["/keys/1/rotation/matrix"]
    );
}

#[test]
fn an_angle_may_be_given_in_degrees_and_an_angle_beyond_a_turn_is_warned_about() {
    let degrees = with(
        example(),
        "/keys/2/rotation",
        json!({"axis": [0, 0, 1], "degrees": 90}),
    );
    let valid = accepted(&degrees);
    let rotation = valid.problem().keys[2].pose.rotation;
    assert!((rotation.angle() - std::f64::consts::FRAC_PI_2).abs() < 1e-15);
    assert_eq!(valid.warnings(), []);

    let both = with(example(), "/keys/2/rotation/degrees", json!(90));
    assert_eq!(refused(&both), ["/keys/2/rotation"]);
    assert!(message_at(&both, "/keys/2/rotation").contains("not both"));
    let neither = without(example(), "/keys/2/rotation/angle");
    assert!(message_at(&neither, "/keys/2/rotation").contains("degrees"));

    let ninety = with(example(), "/keys/2/rotation/angle", json!(90));
    let valid = accepted(&ninety);
    let warnings = valid.warnings();
    assert_eq!(warnings.len(), 1, "{warnings:?}");
    assert_eq!(warnings[0].pointer, "/keys/2/rotation/angle");
    assert!(warnings[0].message.contains("degrees"));
    // Up to a full turn, radians are taken as they are.
    let turn = with(example(), "/keys/2/rotation/angle", json!(-6.2));
    assert_eq!(accepted(&turn).warnings(), []);
}

#[test]
fn a_rotation_written_as_an_array_is_told_the_accepted_forms() {
    let job = with(example(), "/keys/0/rotation", json!([0, 0, 0, 1]));
    assert_eq!(refused(&job), ["/keys/0/rotation"]);
    let message = message_at(&job, "/keys/0/rotation");
    for form in [
        "{w, x, y, z}",
        "{matrix}",
        "{axis, angle}",
        "{axis, degrees}",
    ] {
        assert!(message.contains(form), "{message}");
    }
    assert!(message.contains("an array of 4 items"), "{message}");
}

#[test]
fn a_zero_axis_is_refused() {
    let job = with(example(), "/keys/2/rotation/axis", json!([0, 0, 0]));
    assert_eq!(refused(&job), ["/keys/2/rotation/axis"]);
}

#[test]
fn a_tiny_but_non_zero_axis_is_a_direction() {
    let job = with(example(), "/keys/2/rotation/axis", json!([0, 0, 1e-300]));
    let rotation = accepted(&job).problem().keys[2].pose.rotation;
    assert!((rotation.angle() - 1.2).abs() < 1e-12);
}

#[test]
fn a_rotation_needs_exactly_one_form() {
    let none = with(example(), "/keys/0/rotation", json!({}));
    assert_eq!(refused(&none), ["/keys/0/rotation"]);
    let two = with(example(), "/keys/1/rotation/angle", json!(0.5));
    assert_eq!(refused(&two), ["/keys/1/rotation"]);
    let axis_alone = without(example(), "/keys/2/rotation/angle");
    assert_eq!(refused(&axis_alone), ["/keys/2/rotation"]);
}

#[test]
fn non_increasing_times_are_refused_at_the_later_key() {
    let equal = with(example(), "/keys/2/time", json!(1.0));
    assert_eq!(refused(&equal), ["/keys/2/time"]);
    let decreasing = with(example(), "/keys/1/time", json!(3.0));
    assert_eq!(refused(&decreasing), ["/keys/2/time"]);
}

#[test]
fn fewer_than_two_keys_are_refused() {
    let one = with(example(), "/keys", json!([example()["keys"][0]]));
    assert_eq!(refused(&one), ["/keys"]);
    let none = with(example(), "/keys", json!([]));
    assert_eq!(refused(&none), ["/keys"]);
}

#[test]
fn points_on_one_line_are_refused_because_they_do_not_fix_rotations() {
    let collinear = with(
        example(),
        "/body",
        json!({"points": [[0, 0, 0], [1, 1, 1], [2, 2, 2]]}),
    );
    assert_eq!(refused(&collinear), ["/body/points"]);
    assert!(message_at(&collinear, "/body/points").contains("line"));
    let single = with(example(), "/body", json!({"points": [[1, 2, 3]]}));
    assert_eq!(refused(&single), ["/body/points"]);
    let none = with(example(), "/body", json!({"points": []}));
    assert_eq!(refused(&none), ["/body/points"]);
}

#[test]
fn a_mass_distribution_is_a_body_and_its_rank_is_checked() {
    let good = with(
        example(),
        "/body",
        json!({"mass": 5, "barycenter": [0, 0, 0.3], "second_moment": [[1, 0, 0], [0, 0.5, 0], [0, 0, 0]]}),
    );
    assert_eq!(accepted(&good).problem().body.mass(), 5.0);
    let rank_one = with(
        good.clone(),
        "/body/second_moment",
        json!([[1, 0, 0], [0, 0, 0], [0, 0, 0]]),
    );
    assert_eq!(refused(&rank_one), ["/body/second_moment"]);
    let indefinite = with(
        good.clone(),
        "/body/second_moment",
        json!([[1, 0, 0], [0, 1, 0], [0, 0, -1]]),
    );
    assert_eq!(refused(&indefinite), ["/body/second_moment"]);
    let asymmetric = with(
        good.clone(),
        "/body/second_moment",
        json!([[1, 0.5, 0], [0, 1, 0], [0, 0, 1]]),
    );
    assert_eq!(refused(&asymmetric), ["/body/second_moment"]);
    let massless = with(good.clone(), "/body/mass", json!(0));
    assert_eq!(refused(&massless), ["/body/mass"]);
    let incomplete = without(good, "/body/barycenter");
    assert_eq!(refused(&incomplete), ["/body"]);
}

#[test]
fn a_body_whose_sums_overflow_is_refused_at_what_was_given() {
    let heavy = with(
        example(),
        "/body/weights",
        json!([1e308, 1e308, 1e308, 1e308]),
    );
    assert_eq!(refused(&heavy), ["/body/weights"]);
    let far = with(
        example(),
        "/body/weights",
        json!([1e300, 1e300, 1e300, 1e300]),
    );
    let far = with(far, "/body/points/0", json!([1e150, 0, 0]));
    assert_eq!(refused(&far), ["/body/points"]);
}

#[test]
fn a_body_needs_exactly_one_form() {
    let both = with(example(), "/body/mass", json!(1));
    assert_eq!(refused(&both), ["/body"]);
    let neither = with(example(), "/body", json!({}));
    assert_eq!(refused(&neither), ["/body"]);
    let weights_alone = without(example(), "/body/points");
    assert_eq!(refused(&weights_alone), ["/body"]);
}

#[test]
fn every_non_positive_body_weight_is_named() {
    let job = with(example(), "/body/weights", json!([1, -1, 1, 0]));
    assert_eq!(refused(&job), ["/body/weights/1", "/body/weights/3"]);
    let short = with(example(), "/body/weights", json!([1, 1, 1]));
    assert_eq!(refused(&short), ["/body/weights"]);
}

#[test]
fn a_key_weight_must_be_positive() {
    for weight in [json!(-1), json!(0)] {
        let job = with(example(), "/keys/2/weight", weight);
        assert_eq!(refused(&job), ["/keys/2/weight"]);
    }
    // null is the same as leaving it out: the key is interpolated.
    let job = with(example(), "/keys/2/weight", Value::Null);
    assert_eq!(accepted(&job).problem().keys[2].weight, None);
}

#[test]
fn energy_weights_must_be_non_negative_and_not_both_zero() {
    let zero = with(example(), "/energy", json!({"e2": 0, "e1": 0}));
    assert_eq!(refused(&zero), ["/energy"]);
    let empty = with(example(), "/energy", json!({}));
    assert_eq!(refused(&empty), ["/energy"]);
    let negative = with(example(), "/energy/e1", json!(-0.5));
    assert_eq!(refused(&negative), ["/energy/e1"]);
    let negative = with(example(), "/energy/e2", json!(-1));
    assert_eq!(refused(&negative), ["/energy/e2"]);
    // A weight left out of a given object is zero: pure E1, geodesics.
    let geodesic = accepted(&with(example(), "/energy", json!({"e1": 1})))
        .problem()
        .energy;
    assert_eq!((geodesic.e2, geodesic.e1), (0.0, 1.0));
}

#[test]
fn a_closed_motion_needs_a_period_longer_than_its_keys_span() {
    let missing = with(example(), "/closed", json!(true));
    assert_eq!(refused(&missing), ["/period"]);
    let short = with(missing.clone(), "/period", json!(2.5));
    assert_eq!(refused(&short), ["/period"]);
    let good = with(missing, "/period", json!(4.0));
    let job = accepted(&good);
    assert_eq!(
        job.nodes(),
        3 * 32,
        "the seam is a key interval and the first node is not repeated"
    );
    let times = job.sample_times();
    assert_eq!((times[0], times[100]), (0.0, 4.0));
}

#[test]
fn a_period_on_an_open_motion_is_refused() {
    let job = with(example(), "/period", json!(4.0));
    assert_eq!(refused(&job), ["/period"]);
}

#[test]
fn sample_times_must_lie_in_the_motions_range() {
    let job = with(
        example(),
        "/samples",
        json!({"times": [-0.1, 0.0, 1.7, 2.5, 2.6]}),
    );
    assert_eq!(refused(&job), ["/samples/times/0", "/samples/times/4"]);
    let closed = with(
        with(example(), "/closed", json!(true)),
        "/period",
        json!(4.0),
    );
    let ends = with(
        closed.clone(),
        "/samples",
        json!({"times": [0.0, 4.0, 3.0]}),
    );
    assert_eq!(
        accepted(&ends).sample_times(),
        [0.0, 4.0, 3.0],
        "in the job's order, ends included"
    );
    let beyond = with(closed, "/samples", json!({"times": [4.01]}));
    assert_eq!(refused(&beyond), ["/samples/times/0"]);
}

#[test]
fn samples_need_exactly_one_form_and_a_sensible_count_or_rate() {
    assert_eq!(
        refused(&with(example(), "/samples", json!({}))),
        ["/samples"]
    );
    assert_eq!(
        refused(&with(example(), "/samples", json!({"count": 5, "rate": 2}))),
        ["/samples"]
    );
    assert_eq!(
        refused(&with(example(), "/samples/count", json!(1))),
        ["/samples/count"]
    );
    assert_eq!(
        refused(&with(example(), "/samples", json!({"rate": 0}))),
        ["/samples/rate"]
    );
    assert_eq!(
        refused(&with(example(), "/samples", json!({"rate": -24}))),
        ["/samples/rate"]
    );
}

#[test]
fn a_rate_gives_frames_one_over_the_rate_apart() {
    let job = accepted(&with(example(), "/samples", json!({"rate": 24})));
    let times = job.sample_times();
    assert_eq!(times.len(), 61, "2.5 time units at 24 per unit, both ends");
    for (k, t) in times.iter().enumerate() {
        assert!((t - k as f64 / 24.0).abs() < 1e-14, "frame {k} at {t}");
    }
    let job = accepted(&with(example(), "/samples", json!({"rate": 1})));
    assert_eq!(job.sample_times(), [0.0, 1.0, 2.0], "no frame past the end");
}

#[test]
fn too_many_samples_are_refused() {
    let limits = Limits {
        max_samples: 50,
        ..Limits::default()
    };
    let count = with(example(), "/samples/count", json!(51));
    assert_eq!(refused_with(&count, &limits), ["/samples/count"]);
    let rate = with(example(), "/samples", json!({"rate": 20}));
    assert_eq!(refused_with(&rate, &limits), ["/samples/rate"]);
    let times = with(example(), "/samples", json!({"times": vec![1.0; 51]}));
    assert_eq!(refused_with(&times, &limits), ["/samples/times"]);
    assert!(
        parse_job(
            with(example(), "/samples/count", json!(50))
                .to_string()
                .as_bytes(),
            &limits
        )
        .is_ok()
    );
    let huge = with(example(), "/samples", json!({"rate": 1e300}));
    assert_eq!(refused(&huge), ["/samples/rate"]);
}

#[test]
fn too_many_nodes_are_refused_before_any_memory_is_spent() {
    let limits = Limits {
        max_nodes: 1000,
        ..Limits::default()
    };
    let steps = with(
        example(),
        "/discretization",
        json!({"steps_per_interval": 500}),
    );
    assert_eq!(refused_with(&steps, &limits), ["/discretization"]);
    let problem = parse_job(steps.to_string().as_bytes(), &limits).expect_err("refused");
    assert!(problem.errors[0].message.contains("1001"), "{problem:?}");
    let fine = with(example(), "/discretization", json!({"max_step": 1e-3}));
    assert_eq!(refused_with(&fine, &limits), ["/discretization"]);
    let absurd = with(
        example(),
        "/discretization",
        json!({"steps_per_interval": u64::MAX}),
    );
    assert_eq!(refused(&absurd), ["/discretization"]);
    let absurd = with(example(), "/discretization", json!({"max_step": 1e-300}));
    assert_eq!(refused(&absurd), ["/discretization"]);
    let at_limit = with(
        example(),
        "/discretization",
        json!({"steps_per_interval": 1000 / 2 - 1}),
    );
    assert_eq!(
        parse_job(at_limit.to_string().as_bytes(), &limits)
            .map(|j| j.nodes())
            .ok(),
        Some(999)
    );
}

#[test]
fn the_discretization_needs_exactly_one_valid_form() {
    let max_step = accepted(&with(
        example(),
        "/discretization",
        json!({"max_step": 0.25}),
    ));
    assert_eq!(max_step.nodes(), 4 + 6 + 1);
    let uneven = accepted(&with(
        example(),
        "/discretization",
        json!({"max_step": 0.4}),
    ));
    assert_eq!(
        uneven.nodes(),
        3 + 4 + 1,
        "the fewest equal steps no longer than max_step"
    );
    assert_eq!(
        refused(&with(
            example(),
            "/discretization/steps_per_interval",
            json!(0)
        )),
        ["/discretization/steps_per_interval"]
    );
    assert_eq!(
        refused(&with(example(), "/discretization", json!({"max_step": 0}))),
        ["/discretization/max_step"]
    );
    assert_eq!(
        refused(&with(example(), "/discretization/max_step", json!(0.1))),
        ["/discretization"]
    );
    assert_eq!(
        refused(&with(example(), "/discretization", json!({}))),
        ["/discretization"]
    );
}

#[test]
fn node_steps_too_short_for_the_size_of_the_times_are_refused() {
    let mut job = example();
    for (i, t) in [1e12, 1e12 + 1e-3, 1e12 + 2e-3].iter().enumerate() {
        job = with(job, &format!("/keys/{i}/time"), json!(t));
    }
    assert_eq!(refused(&job), ["/keys/1/time", "/keys/2/time"]);
}

#[test]
fn units_that_would_overflow_the_energies_are_refused() {
    let mut job = example();
    for (i, t) in [0.0, 1e-90, 2.5e-90].iter().enumerate() {
        job = with(job, &format!("/keys/{i}/time"), json!(t));
    }
    assert_eq!(refused(&job), [""]);
    assert!(message_at(&job, "").contains("units"));
    let far = with(example(), "/keys/2/translation", json!([1e150, 0, 0]));
    assert_eq!(refused(&far), [""]);
    // Nanometres and nanoseconds are still fine.
    let mut small = example();
    for (i, t) in [0.0, 1e-9, 2.5e-9].iter().enumerate() {
        small = with(small, &format!("/keys/{i}/time"), json!(t));
    }
    accepted(&small);
}

#[test]
fn solver_settings_are_checked() {
    assert_eq!(
        refused(&with(example(), "/solver/tolerance", json!(0))),
        ["/solver/tolerance"]
    );
    assert_eq!(
        refused(&with(example(), "/solver/time_limit_ms", json!(-5))),
        ["/solver/time_limit_ms"]
    );
    assert_eq!(
        refused(&with(example(), "/solver/time_limit_ms", json!(1e300))),
        ["/solver/time_limit_ms"]
    );
    assert_eq!(
        refused(&with(
            example(),
            "/solver/max_iterations",
            json!(1_000_000_000u64)
        )),
        ["/solver/max_iterations"]
    );
    let unlimited = accepted(&with(example(), "/solver/time_limit_ms", Value::Null));
    assert_eq!(unlimited.time_limit(), None);
}

#[test]
fn an_unknown_field_is_refused_at_its_own_pointer() {
    assert_eq!(
        refused(&with(example(), "/colsed", json!(true))),
        ["/colsed"]
    );
    assert_eq!(
        refused(&with(example(), "/keys/1/rotation/q", json!(1))),
        ["/keys/1/rotation/q"]
    );
    assert_eq!(
        refused(&with(example(), "/solver/tol", json!(1e-8))),
        ["/solver/tol"]
    );
    assert_eq!(
        refused(&with(example(), "/output/node", json!(true))),
        ["/output/node"]
    );
    // RFC 6901 escapes "/" and "~" in keys.
    assert_eq!(
        refused(&with(example(), "/body/a~b", json!(1))),
        ["/body/a~0b"]
    );
    let mut job = example();
    job["a/b"] = json!(1);
    assert_eq!(refused(&job), ["/a~1b"]);
}

#[test]
fn a_value_of_the_wrong_type_is_refused_at_its_pointer() {
    assert_eq!(
        refused(&with(example(), "/keys/1/time", json!("1.0"))),
        ["/keys/1/time"]
    );
    assert!(
        message_at(
            &with(example(), "/keys/1/time", json!("1.0")),
            "/keys/1/time"
        )
        .contains("number")
    );
    assert_eq!(
        refused(&with(example(), "/keys/0/translation", json!([0, 0]))),
        ["/keys/0/translation"]
    );
    assert_eq!(
        refused(&with(
            example(),
            "/discretization/steps_per_interval",
            json!(1.5)
        )),
        ["/discretization/steps_per_interval"]
    );
    assert_eq!(
        refused(&with(example(), "/closed", json!("no"))),
        ["/closed"]
    );
    assert_eq!(
        refused(&with(example(), "/body/points/2/1", json!(null))),
        ["/body/points/2/1"]
    );
    // An array where an object goes is not a second syntax for the object.
    assert_eq!(
        refused(&with(example(), "/keys/0", json!([0, {"w": 1}, [0, 0, 0]]))),
        ["/keys/0"]
    );
    assert_eq!(
        refused(&with(example(), "/keys/0/rotation", json!([1, 0, 0, 0]))),
        ["/keys/0/rotation"]
    );
    assert_eq!(refused(&json!([1, 2])), [""]);
    // A member given twice is refused, not the last one taken.
    let text =
        example()
            .to_string()
            .replacen("\"closed\":false", "\"closed\":false,\"closed\":true", 1);
    let problem = parse_job(text.as_bytes(), &Limits::default()).expect_err("refused");
    // serde finds it at the object that holds it.
    assert_eq!(problem.errors[0].pointer, "");
    assert!(
        problem.errors[0]
            .message
            .contains("duplicate field `closed`")
    );
}

#[test]
fn a_missing_required_field_is_refused_at_the_pointer_it_would_have() {
    assert_eq!(
        refused(&without(example(), "/keys/1/translation")),
        ["/keys/1/translation"]
    );
    assert_eq!(refused(&without(example(), "/body")), ["/body"]);
    assert_eq!(
        refused(&with(example(), "/keys/1/time", Value::Null)),
        ["/keys/1/time"]
    );
}

#[test]
fn every_structural_error_is_reported_at_once() {
    // Two misspelled members.
    let mut job = example();
    let samples = job.as_object_mut().unwrap().remove("samples").unwrap();
    job["sampels"] = samples;
    let translation = job["keys"][0]
        .as_object_mut()
        .unwrap()
        .remove("translation");
    job["keys"][0]["translaton"] = translation.unwrap();
    assert_eq!(
        refused(&job),
        ["/keys/0/translation", "/keys/0/translaton", "/sampels"]
    );

    // Unknown members, wrong types and missing members of every kind.
    let mut job = with(example(), "/colsed", json!(true));
    job = with(job, "/keys/1/time", json!("1.0"));
    job = with(job, "/keys/2/rotation/axis", json!([0, 1]));
    job = without(job, "/keys/0/rotation");
    job = with(job, "/output/format", json!("png"));
    job = with(job, "/discretization/steps_per_interval", json!(-3));
    job = with(job, "/body/points/1/2", json!(true));
    assert_eq!(
        refused(&job),
        [
            "/body/points/1/2",
            "/colsed",
            "/discretization/steps_per_interval",
            "/keys/0/rotation",
            "/keys/1/time",
            "/keys/2/rotation/axis",
            "/output/format",
        ]
    );
    assert!(message_at(&job, "/output/format").contains("\"gltf\""));
    assert!(message_at(&job, "/keys/2/rotation/axis").contains("3 numbers"));
    assert!(message_at(&job, "/keys/0/rotation").contains("missing"));
}

#[test]
fn unknown_members_and_invalid_values_are_reported_together() {
    let job = with(example(), "/solver/tol", json!(1e-8));
    let job = with(job, "/keys/0/rotation/w", json!(0.5));
    let job = with(job, "/keys/2/time", json!(1.0));
    assert_eq!(
        refused(&job),
        ["/keys/0/rotation", "/keys/2/time", "/solver/tol"]
    );
}

#[test]
fn error_documents_quote_at_most_100_characters_of_a_value_or_key() {
    let huge = "x".repeat(1 << 20);
    for job in [
        with(example(), "/keys/1/time", json!(huge)),
        with(example(), &format!("/keys/1/{huge}"), json!(huge)),
        with(example(), &format!("/{huge}"), json!(1)),
    ] {
        let problem = parse(&job).expect_err("refused");
        let document = serde_json::to_string(&problem).unwrap();
        assert!(document.len() < 1000, "{} bytes", document.len());
        assert_eq!(problem.errors.len(), 1);
        let message = &problem.errors[0].message;
        assert!(message.contains(&"x".repeat(100)), "{message}");
        assert!(!message.contains(&"x".repeat(101)), "{message}");
        assert!(message.contains(&format!("... ({} characters)", 1 << 20)));
        assert!(problem.detail.len() < 500);
    }
    // A key too long to repeat is reported at its object.
    let job = with(example(), &format!("/keys/1/{huge}"), json!(1));
    assert_eq!(refused(&job), ["/keys/1"]);
}

#[test]
fn a_number_beyond_f64_is_refused_at_its_pointer() {
    let text = example()
        .to_string()
        .replace("\"angle\":1.2", "\"angle\":1e400");
    let problem = parse_job(text.as_bytes(), &Limits::default()).expect_err("refused");
    assert_eq!(problem.status, 422);
    assert_eq!(problem.errors[0].pointer, "/keys/2/rotation/angle");
}

#[test]
fn malformed_json_is_a_400_without_field_errors() {
    for text in [
        "",
        "{",
        "{\"body\": }",
        "not json",
        "{\"body\": {},}",
        "\u{feff}{}",
    ] {
        let problem = parse_job(text.as_bytes(), &Limits::default()).expect_err("refused");
        assert_eq!(problem.status, 400, "{text:?}: {problem:?}");
        assert_eq!(problem.kind, problem_type::MALFORMED_JSON);
        assert!(problem.errors.is_empty());
        assert!(!problem.detail.is_empty());
    }
    let problem = parse_job(&[0xff, 0xfe, b'{'], &Limits::default()).expect_err("refused");
    assert_eq!(problem.status, 400);
}

#[test]
fn every_problem_of_a_job_is_reported_at_once() {
    let job = json!({
        "body": {"points": [[0, 0, 0], [1, 0, 0], [2, 0, 0]], "weights": [1, -2, 1]},
        "keys": [
            {"time": 0, "rotation": {"w": 0.5, "x": 0, "y": 0, "z": 0}, "translation": [0, 0, 0]},
            {"time": 0, "rotation": {"matrix": [[1, 0, 0], [0, 1, 0], [0, 0, -1]]}, "translation": [0, 0, 0], "weight": -1},
            {"time": 2, "rotation": {"axis": [0, 0, 0], "angle": 1}, "translation": [0, 0, 0]}
        ],
        "energy": {"e2": 0, "e1": 0},
        "closed": true,
        "discretization": {"steps_per_interval": 0},
        "samples": {"count": 1},
        "solver": {"tolerance": -1}
    });
    let problem = parse(&job).expect_err("refused");
    assert_eq!(problem.status, 422);
    let pointers: Vec<&str> = problem.errors.iter().map(|e| e.pointer.as_str()).collect();
    assert_eq!(
        pointers,
        [
            "/body/weights/1",
            "/discretization/steps_per_interval",
            "/energy",
            "/keys/0/rotation",
            "/keys/1/rotation/matrix",
            "/keys/1/time",
            "/keys/1/weight",
            "/keys/2/rotation/axis",
            "/period",
            "/samples/count",
            "/solver/tolerance",
        ]
    );
    assert!(problem.detail.contains("11"));
}

#[test]
fn the_problem_document_has_the_rfc_9457_members() {
    let problem = parse(&with(example(), "/keys/2/time", json!(1.0))).expect_err("refused");
    let document: Value = serde_json::to_value(&problem).expect("serializes");
    assert_eq!(document["type"], problem_type::INVALID_JOB);
    assert_eq!(document["status"], 422);
    assert!(document["title"].is_string());
    assert!(
        document["detail"]
            .as_str()
            .is_some_and(|d| d.contains("/keys/2/time"))
    );
    assert_eq!(document["errors"][0]["pointer"], "/keys/2/time");
}

#[test]
fn a_twist_is_taken_at_interpolated_keys_and_the_samples_have_it() {
    let twisted = with(
        with(example(), "/keys/0/velocity", json!([0.5, -0.25, 1.0])),
        "/keys/0/angular_velocity",
        json!([0.0, 0.0, 2.0]),
    );
    let job = accepted(&twisted);
    let twist = job.problem().keys[0].twist.expect("a twist");
    assert_eq!(twist.angular_velocity.z, 2.0);
    let result = job.run(None, None, None).expect("solves");
    let first = &result.samples[0];
    for (got, want) in first.velocity.iter().zip([0.5, -0.25, 1.0]) {
        assert!((got - want).abs() < 1e-9, "{:?}", first.velocity);
    }
    assert!((first.angular_velocity[2] - 2.0).abs() < 1e-9);
}

#[test]
fn a_twist_is_refused_by_pointer_when_it_cannot_be_honoured() {
    let velocity = json!([1.0, 0.0, 0.0]);
    let spin = json!([0.0, 0.0, 1.0]);
    // Half a twist, either half.
    let half = with(example(), "/keys/0/velocity", velocity.clone());
    assert_eq!(refused(&half), ["/keys/0/angular_velocity"]);
    let half = with(example(), "/keys/1/angular_velocity", spin.clone());
    assert_eq!(refused(&half), ["/keys/1/velocity"]);
    let whole = |job: Value, key: usize| {
        with(
            with(job, &format!("/keys/{key}/velocity"), velocity.clone()),
            &format!("/keys/{key}/angular_velocity"),
            spin.clone(),
        )
    };
    // On an approximated key (key 2 has a weight).
    let approximated = whole(example(), 2);
    assert_eq!(refused(&approximated), ["/keys/2/velocity"]);
    assert!(message_at(&approximated, "/keys/2/velocity").contains("approximated"));
    // Accelerations come in pairs (and need E3: the test of E3's fields).
    let accelerated = with(
        whole(example(), 0),
        "/keys/0/acceleration",
        json!([0, 0, 0]),
    );
    assert_eq!(refused(&accelerated), ["/keys/0/angular_acceleration"]);
    let spun_up = with(example(), "/keys/1/angular_acceleration", json!([0, 0, 1]));
    assert_eq!(refused(&spun_up), ["/keys/1/acceleration"]);
    // The pure E1 motion cannot take one.
    let e1 = with(whole(example(), 0), "/energy", json!({"e1": 1.0}));
    assert_eq!(refused(&e1), ["/keys/0/velocity"]);
    assert!(message_at(&e1, "/keys/0/velocity").contains("e2"));
    // Its neighbor node must be free: one step to another interpolated key is not.
    let coarse = with(
        whole(example(), 1),
        "/discretization",
        json!({"steps_per_interval": 1}),
    );
    assert_eq!(refused(&coarse), ["/keys/1/velocity"]);
    // Twice the steps take it.
    accepted(&with(
        whole(example(), 1),
        "/discretization",
        json!({"steps_per_interval": 2}),
    ));
}

// Key streams and the robust fit (issue 10, part 2).

/// A job whose keys all come from a TUM stream of these lines.
fn streamed(lines: &[&str]) -> Value {
    json!({
        "body": {"points": [[1, 0, 0], [-1, 0, 0], [0, 1, 0]]},
        "key_stream": {"format": "tum", "text": lines.join("\n"), "weight": 10},
        "discretization": {"steps_per_interval": 1}
    })
}

/// The messages at `/key_stream/text`.
fn stream_messages(job: &Value) -> Vec<String> {
    let problem = parse(job).expect_err("refused");
    assert_eq!(problem.status, 422);
    problem
        .errors
        .into_iter()
        .filter(|e| e.pointer == "/key_stream/text")
        .map(|e| e.message)
        .collect()
}

const GOOD: &str = "0 0 0 0 0 0 0 1";

#[test]
fn a_stream_with_comments_and_blank_lines_gives_one_approximated_key_a_line() {
    let job = accepted(&streamed(&[
        "# timestamp tx ty tz qx qy qz qw",
        "",
        "0.0 1 2 3 0 0 0 1",
        "   # an indented comment",
        "0.5 1 2 3 0 0 0.7071068 0.7071068\r",
        "1.0\t2 2 3 0 0 1 0",
        "",
    ]));
    let keys = &job.problem().keys;
    assert_eq!(keys.len(), 3);
    assert!(keys.iter().all(|k| k.weight == Some(10.0)));
    assert_eq!(keys[1].time, 0.5);
    // qz qw = sin, cos of 45 degrees: a quarter turn about z.
    let angle = keys[1].pose.rotation.angle();
    assert!(
        (angle - std::f64::consts::FRAC_PI_2).abs() < 1e-6,
        "{angle}"
    );
    assert_eq!(
        keys[2].pose.translation,
        nalgebra::Vector3::new(2.0, 2.0, 3.0)
    );
    // Seven-digit quaternions are normalized, with one warning for all.
    let warnings: Vec<_> = job
        .warnings()
        .iter()
        .filter(|w| w.pointer == "/key_stream/text")
        .collect();
    assert_eq!(warnings.len(), 1, "{:?}", job.warnings());
    assert!(warnings[0].message.contains("line 5"), "{warnings:?}");
}

#[test]
fn malformed_stream_lines_are_refused_with_their_line_numbers() {
    let messages = stream_messages(&streamed(&[
        "# header",
        GOOD,
        "0.1 1 2 3 0 0 1",
        "0.2 1 2 3 0 0 0 1 9",
        "0.3 1 two 3 0 0 0 1",
        "0.4 1 2 3 0 0 0 nan",
        "0.5 1 2 3 0 0 0 1",
    ]));
    assert_eq!(messages.len(), 4, "{messages:?}");
    assert!(
        messages[0].starts_with("line 3: expected 8 numbers"),
        "{messages:?}"
    );
    assert!(messages[0].contains("got 7"), "{messages:?}");
    assert!(
        messages[1].starts_with("line 4: expected 8 numbers"),
        "{messages:?}"
    );
    assert!(messages[1].contains("got 9"), "{messages:?}");
    assert!(
        messages[2].starts_with("line 5: field 3 `two`"),
        "{messages:?}"
    );
    assert!(
        messages[3].starts_with("line 6: field 8 must be a finite"),
        "{messages:?}"
    );
}

#[test]
fn non_increasing_timestamps_are_refused_at_their_line() {
    let messages = stream_messages(&streamed(&[
        "0 0 0 0 0 0 0 1",
        "1 0 0 0 0 0 0 1",
        "1 0 0 0 0 0 0 1",
        "2 0 0 0 0 0 0 1",
        "1.5 0 0 0 0 0 0 1",
        "3 0 0 0 0 0 0 1",
    ]));
    assert_eq!(messages.len(), 2, "{messages:?}");
    assert!(
        messages[0].starts_with("line 3: timestamp 1 is not later than line 2's 1"),
        "{messages:?}"
    );
    assert!(
        messages[1].starts_with("line 5: timestamp 1.5 is not later than line 4's 2"),
        "{messages:?}"
    );
}

#[test]
fn a_stream_quaternion_off_unit_norm_is_refused_at_its_line() {
    let messages = stream_messages(&streamed(&[GOOD, "1 0 0 0 0 0 0 1.01", "2 0 0 0 0 0 0 0"]));
    assert_eq!(messages.len(), 2, "{messages:?}");
    assert!(
        messages[0].starts_with("line 2: the quaternion"),
        "{messages:?}"
    );
    assert!(messages[0].contains("norm 1.01"), "{messages:?}");
    assert!(
        messages[1].starts_with("line 3: the quaternion"),
        "{messages:?}"
    );
}

#[test]
fn a_stream_of_only_comments_and_a_bad_weight_or_format_are_refused() {
    let empty = streamed(&["# nothing", ""]);
    assert_eq!(refused(&empty), ["/key_stream/text", "/keys"]);
    for weight in [json!(0), json!(-1)] {
        let job = with(
            streamed(&[GOOD, "1 0 0 0 0 0 0 1"]),
            "/key_stream/weight",
            weight,
        );
        assert_eq!(refused(&job), ["/key_stream/weight"]);
    }
    let job = with(streamed(&[GOOD]), "/key_stream/format", json!("kitti"));
    assert_eq!(refused(&job), ["/key_stream/format"]);
    let job = without(streamed(&[GOOD]), "/key_stream/text");
    assert_eq!(refused(&job), ["/key_stream/text"]);
    let job = with(
        streamed(&[GOOD, "1 0 0 0 0 0 0 1"]),
        "/key_stream/extra",
        json!(1),
    );
    assert_eq!(refused(&job), ["/key_stream/extra"]);
}

#[test]
fn stream_lines_merge_with_keys_by_time_and_equal_times_are_refused() {
    let key = |t: f64| json!({"time": t, "rotation": {"w": 1, "x": 0, "y": 0, "z": 0}, "translation": [0, 0, 0]});
    let mut job = streamed(&["0.5 0 0 0 0 0 0 1", "1.5 0 0 0 0 0 0 1"]);
    job["keys"] = json!([key(0.0), key(1.0), key(2.0)]);
    let valid = accepted(&job);
    let times: Vec<f64> = valid.problem().keys.iter().map(|k| k.time).collect();
    assert_eq!(times, [0.0, 0.5, 1.0, 1.5, 2.0]);
    let interpolated: Vec<bool> = valid
        .problem()
        .keys
        .iter()
        .map(|k| k.weight.is_none())
        .collect();
    assert_eq!(interpolated, [true, false, true, false, true]);

    // A line at a key's time: refused at the key, naming the line.
    job["keys"][1] = key(1.5);
    job["keys"][2] = key(3.0);
    assert_eq!(refused(&job), ["/keys/1/time"]);
    let message = message_at(&job, "/keys/1/time");
    assert!(message.contains("stream line 2"), "{message}");
    // The keys' own order still points at the keys.
    job["keys"] = json!([key(0.0), key(2.0), key(1.8)]);
    assert_eq!(refused(&job), ["/keys/2/time"]);
    // A twist on a key beside stream lines keeps its pointer (refused
    // here because a pure E1 motion takes none).
    job["energy"] = json!({"e1": 1});
    job["keys"] = json!([key(0.0), key(2.0)]);
    job["keys"][1]["velocity"] = json!([0, 0, 0]);
    job["keys"][1]["angular_velocity"] = json!([0, 0, 0]);
    assert_eq!(refused(&job), ["/keys/1/velocity"]);
}

#[test]
fn the_fit_loss_needs_a_positive_scale_for_huber_and_none_otherwise() {
    let base = streamed(&[GOOD, "1 0 0 0 0 0 0 1"]);
    let ok = with(base.clone(), "/fit", json!({"loss": "huber", "scale": 0.1}));
    assert_eq!(
        accepted(&ok).problem().loss,
        motion_design::motion::Loss::Huber { scale: 0.1 }
    );
    let ls = with(base.clone(), "/fit", json!({"loss": "least_squares"}));
    assert_eq!(
        accepted(&ls).problem().loss,
        motion_design::motion::Loss::LeastSquares
    );
    for scale in [json!(0), json!(-1), json!(1e-320)] {
        let job = with(
            base.clone(),
            "/fit",
            json!({"loss": "huber", "scale": scale}),
        );
        if scale == json!(1e-320) {
            // Subnormal but positive: taken.
            accepted(&job);
            continue;
        }
        assert_eq!(refused(&job), ["/fit/scale"], "{scale}");
    }
    let job = with(base.clone(), "/fit", json!({"loss": "huber"}));
    assert_eq!(refused(&job), ["/fit/scale"]);
    let job = with(base.clone(), "/fit", json!({"scale": 1}));
    assert_eq!(refused(&job), ["/fit/scale"]);
    let job = with(base, "/fit", json!({"loss": "cauchy"}));
    assert_eq!(refused(&job), ["/fit/loss"]);
}

#[test]
fn a_long_stream_counts_against_the_node_cap() {
    let lines: Vec<String> = (0..2000).map(|i| format!("{i} 0 0 0 0 0 0 1")).collect();
    let lines: Vec<&str> = lines.iter().map(String::as_str).collect();
    let job = with(
        streamed(&lines),
        "/discretization",
        json!({"steps_per_interval": 2}),
    );
    let limits = Limits {
        max_nodes: 3000,
        ..Limits::default()
    };
    assert_eq!(refused_with(&job, &limits), ["/discretization"]);
    let problem = parse_job(job.to_string().as_bytes(), &limits).unwrap_err();
    assert!(
        problem.errors[0].message.contains("3999 nodes"),
        "{:?}",
        problem.errors
    );
}

#[test]
fn e3_weights_and_accelerations_are_read_and_every_misuse_is_refused_at_its_field() {
    let e3 = with(example(), "/energy", json!({"e3": 2.0}));
    let energy = accepted(&e3).problem().energy;
    assert_eq!((energy.e3, energy.e2, energy.e1), (2.0, 0.0, 0.0));
    let negative = with(example(), "/energy/e3", json!(-1));
    assert_eq!(refused(&negative), ["/energy/e3"]);
    let zero = with(example(), "/energy", json!({"e3": 0, "e2": 0, "e1": 0}));
    assert_eq!(refused(&zero), ["/energy"]);
    // A full state at key 0: read in the job's units, fixed frame.
    let state = |job: Value, key: usize| {
        let mut job = job;
        for (field, value) in [
            ("velocity", json!([0.5, 0, 0])),
            ("angular_velocity", json!([0, 0, 1])),
            ("acceleration", json!([0, -2, 0])),
            ("angular_acceleration", json!([0.25, 0, 0])),
        ] {
            job = with(job, &format!("/keys/{key}/{field}"), value);
        }
        job
    };
    let job = accepted(&state(e3.clone(), 0));
    let twist = job.problem().keys[0].twist.expect("a twist");
    let acceleration = twist.acceleration.expect("an acceleration");
    assert_eq!(acceleration.linear.y, -2.0);
    assert_eq!(acceleration.angular.x, 0.25);
    // Half an acceleration, in either order.
    let half = without(state(e3.clone(), 0), "/keys/0/angular_acceleration");
    assert_eq!(refused(&half), ["/keys/0/angular_acceleration"]);
    let half = without(state(e3.clone(), 0), "/keys/0/acceleration");
    assert_eq!(refused(&half), ["/keys/0/acceleration"]);
    // An acceleration without a velocity.
    let bare = without(
        without(state(e3.clone(), 0), "/keys/0/velocity"),
        "/keys/0/angular_velocity",
    );
    assert_eq!(refused(&bare), ["/keys/0/acceleration"]);
    // An acceleration without E3.
    let e2 = state(example(), 0);
    assert_eq!(refused(&e2), ["/keys/0/acceleration"]);
    assert!(message_at(&e2, "/keys/0/acceleration").contains("e3"));
    // A velocity without its acceleration under E3 is a job (the
    // acceleration is then the minimizer's own).
    let velocity_only = without(
        without(state(e3.clone(), 0), "/keys/0/acceleration"),
        "/keys/0/angular_acceleration",
    );
    accepted(&velocity_only);
    // A state on an approximated key.
    let approximated = with(state(e3.clone(), 1), "/keys/1/weight", json!(2.0));
    assert_eq!(refused(&approximated), ["/keys/1/velocity"]);
    // Too few steps beside a state.
    let coarse = with(
        state(e3.clone(), 0),
        "/discretization",
        json!({"steps_per_interval": 2}),
    );
    assert_eq!(refused(&coarse), ["/keys/0/velocity"]);
    // A run the formed E3 solver is not verified for.
    let fine = with(
        e3.clone(),
        "/discretization",
        json!({"steps_per_interval": motion_design::motion::MAX_E3_RUN + 1}),
    );
    assert_eq!(refused(&fine), ["/discretization"]);
    // Two keys alone leave a quadratic free.
    let mut two = e3;
    two["keys"] = json!([two["keys"][0].clone(), two["keys"][1].clone()]);
    assert_eq!(refused(&two), ["/energy"]);
}
