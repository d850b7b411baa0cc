//! The obstacles' refusals through the library: the status and the JSON
//! pointer of each offending field (issue 10). None of these needs the
//! solver.

use motion_design::schema::{Limits, parse_job};
use serde_json::{Value, json};

fn around_post() -> Value {
    serde_json::from_str(include_str!("../examples/fig1-around-post.json")).unwrap()
}

/// The pointers and messages of a 422 refusal.
fn refused(job: &Value) -> Vec<(String, String)> {
    let problem = match parse_job(job.to_string().as_bytes(), &Limits::default()) {
        Ok(_) => panic!("accepted: {job}"),
        Err(problem) => problem,
    };
    assert_eq!(problem.status, 422, "{problem:#?}");
    problem
        .errors
        .into_iter()
        .map(|e| (e.pointer, e.message))
        .collect()
}

fn pointers(job: &Value) -> Vec<String> {
    refused(job).into_iter().map(|(p, _)| p).collect()
}

fn with_obstacles(obstacles: Value) -> Value {
    let mut job = around_post();
    job["obstacles"] = obstacles;
    job
}

#[test]
fn the_example_is_accepted() {
    let job =
        parse_job(around_post().to_string().as_bytes(), &Limits::default()).expect("accepted");
    assert_eq!(job.problem().obstacles.shapes.len(), 1);
    assert_eq!(job.problem().obstacles.radii, vec![0.1; 4]);
}

#[test]
fn every_shape_refuses_its_bad_numbers_at_its_field() {
    let job = with_obstacles(json!([
        {"sphere": {"center": [9, 9, 9], "radius": 0}},
        {"sphere": {"center": [9, 9, 9], "radius": -1}},
        {"box": {"center": [9, 9, 9], "half_extents": [1, 0, 1]}},
        {"half_space": {"point": [0, 0, -9], "normal": [0, 0, 0]}},
        {"sphere": {"center": [9, 9, 9], "radius": 1}, "half_space": {"point": [0, 0, 0], "normal": [0, 0, 1]}},
        {},
        {"box": {"center": [9, 9, 9], "half_extents": [1, 1, 1], "rotation": {"axis": [0, 0, 0], "angle": 1}}}
    ]));
    assert_eq!(
        pointers(&job),
        [
            "/obstacles/0/sphere/radius",
            "/obstacles/1/sphere/radius",
            "/obstacles/2/box/half_extents",
            "/obstacles/3/half_space/normal",
            "/obstacles/4",
            "/obstacles/5",
            "/obstacles/6/box/rotation/axis",
        ]
        .map(String::from)
    );
}

#[test]
fn wrong_members_and_types_are_found_by_the_shape_check() {
    let job = with_obstacles(json!([
        {"sphere": {"centre": [0, 0, 0], "radius": 1}},
        {"box": {"center": [0, 0], "half_extents": [1, 1, 1]}},
        {"cylinder": {}}
    ]));
    let found = pointers(&job);
    for pointer in [
        "/obstacles/0/sphere/centre",
        "/obstacles/0/sphere/center",
        "/obstacles/1/box/center",
        "/obstacles/2/cylinder",
    ] {
        assert!(
            found.contains(&pointer.to_string()),
            "{pointer} in {found:?}"
        );
    }
}

#[test]
fn a_key_inside_an_obstacle_is_refused_at_the_key_with_the_obstacle_point_and_depth() {
    // Key 1's body frame origin is at (0.618, 1.3315, 0.3527): a ball of
    // radius 0.5 there holds its points near the origin.
    let job = with_obstacles(json!([
        {"half_space": {"point": [0, 0, -5], "normal": [0, 0, 1]}},
        {"sphere": {"center": [0.618, 1.3315, 0.3527], "radius": 0.5}}
    ]));
    let errors = refused(&job);
    assert_eq!(errors.len(), 1, "{errors:?}");
    let (pointer, message) = &errors[0];
    assert_eq!(pointer, "/keys/1");
    assert!(message.contains("obstacle 1"), "{message}");
    assert!(message.contains("feature point"), "{message}");
    assert!(message.contains("penetrates it by"), "{message}");
}

#[test]
fn radii_are_checked_against_the_points() {
    let mut job = around_post();
    job["body"]["radius"] = json!(-0.1);
    assert_eq!(pointers(&job), ["/body/radius"]);
    let mut job = around_post();
    job["body"].as_object_mut().unwrap().remove("radius");
    job["body"]["radii"] = json!([0.1, 0.1, 0.1]);
    assert_eq!(pointers(&job), ["/body/radii"]);
    job["body"]["radii"] = json!([0.1, -1, 0.1, 0.1]);
    assert_eq!(pointers(&job), ["/body/radii/1"]);
    job["body"]["radii"] = json!([0.1, 0.1, 0.1, 0.1]);
    job["body"]["radius"] = json!(0.1);
    assert_eq!(pointers(&job), ["/body/radii"]);
}

#[test]
fn the_number_of_obstacles_is_limited_to_64() {
    let far = json!({"sphere": {"center": [50, 50, 50], "radius": 1}});
    let job = with_obstacles(Value::Array(vec![far.clone(); 64]));
    parse_job(job.to_string().as_bytes(), &Limits::default()).expect("64 are accepted");
    let job = with_obstacles(Value::Array(vec![far; 65]));
    let errors = refused(&job);
    assert_eq!(errors.len(), 1);
    assert_eq!(errors[0].0, "/obstacles");
    assert!(errors[0].1.contains("at most 64"), "{errors:?}");
}

#[test]
fn obstacles_need_points_and_sample_clearance_needs_obstacles() {
    let mut job = around_post();
    job["body"] = json!({
        "mass": 5, "barycenter": [0, 0, 0],
        "second_moment": [[1, 0, 0], [0, 1, 0], [0, 0, 1]]
    });
    assert_eq!(pointers(&job), ["/obstacles"]);
    let mut job = around_post();
    job.as_object_mut().unwrap().remove("obstacles");
    job["output"]["sample_clearance"] = json!(true);
    assert_eq!(pointers(&job), ["/output/sample_clearance"]);
}

#[test]
fn obstacle_grids_are_limited_to_formed_matrices() {
    let mut job = around_post();
    job["discretization"] = json!({"steps_per_interval": 2001});
    let errors = refused(&job);
    assert_eq!(errors[0].0, "/discretization", "{errors:?}");
}

#[test]
fn the_number_of_constraints_is_limited() {
    // 5 intervals of 2000 steps, 4 points, 64 obstacles: 2.56 million.
    let far = json!({"sphere": {"center": [50, 50, 50], "radius": 1}});
    let mut job = with_obstacles(Value::Array(vec![far; 64]));
    job["discretization"] = json!({"steps_per_interval": 2000});
    let errors = refused(&job);
    assert_eq!(errors.len(), 1, "{errors:?}");
    assert_eq!(errors[0].0, "/obstacles");
    assert!(errors[0].1.contains("2560000"), "{errors:?}");
}

#[test]
fn the_check_between_nodes_is_refused_where_it_cannot_work() {
    for depth in [json!(0), json!(-1e-3)] {
        let mut job = around_post();
        job["solver"] = json!({"refine_collisions": depth});
        assert_eq!(pointers(&job), ["/solver/refine_collisions"]);
    }
    let mut job = around_post();
    job["solver"] = json!({"refine_collisions": 1e-3});
    job.as_object_mut().unwrap().remove("obstacles");
    let refusals = refused(&job);
    assert_eq!(refusals.len(), 1, "{refusals:?}");
    assert_eq!(refusals[0].0, "/solver/refine_collisions");
    assert!(refusals[0].1.contains("needs obstacles"), "{refusals:?}");
    let mut job = around_post();
    job["solver"] = json!({"refine_collisions": 1e-3});
    job["discretization"] = json!({"accuracy": 1e-4});
    // (Beside the accuracy mode's own refusal with obstacles at this node cap.)
    assert!(pointers(&job).contains(&"/solver/refine_collisions".to_string()));
}

#[test]
fn the_check_between_nodes_reports_its_rounds_in_the_result() {
    // The example on 8 steps a key interval dips between nodes; asked to
    // keep its samples within 1e-3 of clear, it refines.
    let depth = 1e-3;
    let mut job = around_post();
    job["discretization"] = json!({"steps_per_interval": 8});
    job["samples"] = json!({"count": 501});
    job["output"] = json!({"sample_clearance": true});
    let plain = parse_job(job.to_string().as_bytes(), &Limits::default())
        .expect("accepted")
        .run(None, None, None)
        .expect("solved");
    let dip = plain
        .sample_clearance
        .as_ref()
        .unwrap()
        .iter()
        .map(|c| c.clearance)
        .fold(f64::INFINITY, f64::min);
    assert!(dip < -depth, "the test needs a dip: {dip}");
    assert_eq!(plain.clearance.as_ref().unwrap().refinements, 0);
    assert!(plain.clearance.as_ref().unwrap().sample_minimum.is_none());

    job["solver"] = json!({"refine_collisions": depth});
    let valid = parse_job(job.to_string().as_bytes(), &Limits::default()).expect("accepted");
    // The memory and answer bounds are the refined grid's largest.
    assert_eq!(valid.nodes(), 16 * 40);
    let result = valid.run(None, None, None).expect("solved");
    assert!(result.convergence.converged);
    let clearance = result.clearance.as_ref().unwrap();
    assert!(clearance.refinements >= 1, "{clearance:?}");
    let samples = result.sample_clearance.as_ref().unwrap();
    let after = samples
        .iter()
        .map(|c| c.clearance)
        .fold(f64::INFINITY, f64::min);
    assert!(after >= -depth, "{after}");
    assert_eq!(clearance.sample_minimum, Some(after));
    assert!(result.discretization.nodes > 40 && result.discretization.nodes <= 16 * 40);
    let text = serde_json::to_value(&result).unwrap();
    assert!(text["clearance"]["refinements"].as_u64().unwrap() >= 1);
}
