//! The seed's examples as fixtures (examples/*.json, see examples/README.md):
//! loaded through the schema, solved, and checked against what the seed says
//! about them (Fig. 1: the E1, tension and E2 motions of a gripper through 5
//! positions of a cycle; Fig. 2: an open E2 motion through 8 positions) and
//! against the meaning of approximation.

mod motion_support;

use motion_design::export::solve_document;
use motion_design::motion::{Closure, Discretization, Pose, Problem, Solution};
use motion_design::schema::{Limits, parse_job};
use motion_support::*;
use nalgebra::Vector3;
use serde_json::Value;

fn read(name: &str) -> (Value, Problem) {
    let path = format!("{}/examples/{name}.json", env!("CARGO_MANIFEST_DIR"));
    let bytes = std::fs::read(&path).unwrap_or_else(|e| panic!("{path}: {e}"));
    let job = parse_job(&bytes, &Limits::default())
        .unwrap_or_else(|p| panic!("{path} is not a valid job: {}", p.to_json()));
    // The whole document path works too, and reports convergence.
    let result: Value = serde_json::from_str(&solve_document(&bytes, &Limits::default()).unwrap())
        .expect("a JSON result");
    assert_eq!(
        result["convergence"]["converged"],
        Value::Bool(true),
        "{name}"
    );
    let value: Value = serde_json::from_slice(&bytes).unwrap();
    (value, job.problem().clone())
}

/// The body's feature points as the job file gives them.
fn points_of(job: &Value) -> Points {
    let body = &job["body"];
    let points = body["points"].as_array().expect("points");
    points
        .iter()
        .enumerate()
        .map(|(i, p)| {
            let c: Vec<f64> = p
                .as_array()
                .unwrap()
                .iter()
                .map(|x| x.as_f64().unwrap())
                .collect();
            let w = body["weights"]
                .get(i)
                .and_then(Value::as_f64)
                .unwrap_or(1.0);
            (Vector3::new(c[0], c[1], c[2]), w)
        })
        .collect()
}

fn refined(problem: &Problem, factor: usize) -> Problem {
    let mut p = problem.clone();
    let Discretization::StepsPerInterval(steps) = p.discretization else {
        panic!("the examples use steps_per_interval");
    };
    p.discretization = Discretization::StepsPerInterval(steps * factor);
    p
}

fn assert_keys_hit(name: &str, problem: &Problem, solution: &Solution) {
    for (i, (key, d)) in problem
        .keys
        .iter()
        .zip(&solution.key_deviations)
        .enumerate()
    {
        if key.weight.is_none() {
            assert!(*d < 1e-9, "{name} key {i}: deviation {d}");
        }
    }
}

#[test]
fn fig1_gripper_cycle_e1_tension_and_e2() {
    let (e1_job, e1_problem) = read("fig1-e1");
    let (tension_job, tension_problem) = read("fig1-tension");
    let (e2_job, e2_problem) = read("fig1-e2");
    // One body, one set of keys, one cycle and one grid; only the energy differs.
    for job in [&tension_job, &e2_job] {
        for field in ["body", "keys", "closed", "period", "discretization"] {
            assert_eq!(job[field], e1_job[field], "{field}");
        }
    }
    assert_eq!(e1_problem.keys.len(), 5);
    assert!(matches!(e1_problem.closure, Closure::Closed { .. }));
    let w = tension_problem.energy.e1 / tension_problem.energy.e2;
    assert!((w - 0.05).abs() < 1e-15 && e1_problem.energy.e2 == 0.0 && e2_problem.energy.e1 == 0.0);

    let e1 = solved(&e1_problem);
    let tension = solved(&tension_problem);
    let e2 = solved(&e2_problem);
    for (name, problem, solution) in [
        ("E1", &e1_problem, &e1),
        ("tension", &tension_problem, &tension),
        ("E2", &e2_problem, &e2),
    ] {
        assert_keys_hit(name, problem, solution);
    }
    // Each motion minimizes its own functional, so the E1 motion has the
    // least E1, the E2 motion the least E2, and the tension motion, which
    // minimizes E2 + w E1, lies between them on both.
    let (a, b, c) = (e1.energies, tension.energies, e2.energies);
    assert!(a.e1 < b.e1 && b.e1 < c.e1, "E1: {} {} {}", a.e1, b.e1, c.e1);
    assert!(c.e2 < b.e2 && b.e2 < a.e2, "E2: {} {} {}", c.e2, b.e2, a.e2);
    // Recomputed from the nodes, the ordering is the same.
    let points = points_of(&e1_job);
    let period = period_of(&e1_problem);
    let own = |s: &Solution| energies(&points, &Nodes::of(s, period), &s.nodes);
    let (oa, ob, oc) = (own(&e1), own(&tension), own(&e2));
    assert!(oa.0 < ob.0 && ob.0 < oc.0 && oc.1 < ob.1 && ob.1 < oa.1);

    // Seed Theorem 3: the E2 motion's barycenter path is the periodic cubic
    // spline through the key barycenters, up to O(h^2).
    let (_, s, _) = moments(&points);
    let times: Vec<f64> = e2_problem.keys.iter().map(|k| k.time).collect();
    let values: Vec<Vector3<f64>> = e2_problem.keys.iter().map(|k| k.pose.apply(&s)).collect();
    let spline = Spline::new(&times, &values, period);
    let error = |solution: &Solution| {
        let q = barycenters(&points, &solution.nodes);
        solution
            .grid
            .times
            .iter()
            .zip(&q)
            .map(|(&t, q)| (q - spline.eval(t)[0]).norm())
            .fold(0.0, f64::max)
    };
    let coarse = error(&e2);
    let fine = error(&solved(&refined(&e2_problem, 2)));
    let size = values
        .iter()
        .map(|v| (v - values[0]).norm())
        .fold(0.0, f64::max);
    assert!(coarse < 1e-3 * size, "{coarse} vs {size}");
    assert!((3.5..4.5).contains(&(coarse / fine)), "{coarse} {fine}");
}

#[test]
fn fig2_open_e2_motion_has_natural_ends() {
    let (job, problem) = read("fig2-e2");
    assert_eq!(problem.keys.len(), 8);
    assert!(matches!(problem.closure, Closure::Open));
    let points = points_of(&job);
    let solution = solved(&problem);
    assert_keys_hit("fig2", &problem, &solution);

    // Theorem 3: the barycenter path is the natural cubic spline.
    let (_, s, _) = moments(&points);
    let times: Vec<f64> = problem.keys.iter().map(|k| k.time).collect();
    let values: Vec<Vector3<f64>> = problem.keys.iter().map(|k| k.pose.apply(&s)).collect();
    let spline = Spline::new(&times, &values, None);
    let q = barycenters(&points, &solution.nodes);
    for (&t, q) in solution.grid.times.iter().zip(&q) {
        assert!((q - spline.eval(t)[0]).norm() < 2e-3, "t = {t}");
    }

    // Theorems 2 and 3 at the end positions: the force system of second
    // derivatives is balanced. The second derivatives at an end, by linear
    // extrapolation of the second differences at the first two interior
    // nodes: 2 D_1 - D_2 (and the same at the other end).
    let ends = |solution: &Solution| {
        let nodes = Nodes::of(solution, None);
        let n = nodes.len();
        let q = barycenters(&points, &solution.nodes);
        let mut out = Vec::new();
        for (end, inner, next) in [(0, 1, 2), (n - 1, n - 2, n - 3)] {
            let mut force = Vector3::zeros();
            let mut moment = Vector3::zeros();
            let mut discrete = Vector3::zeros();
            let mut scale = 0.0;
            for (x0, w) in &points {
                let x = path(&solution.nodes, x0);
                let d = nodes.second_differences(&x);
                let second = d[inner] * 2.0 - d[next];
                force += second * *w;
                moment += (x[end] - q[end]).cross(&second) * *w;
                discrete += (x[inner] - q[inner]).cross(&second) * *w;
                scale += w * (x[end] - q[end]).norm() * second.norm();
            }
            out.push((force.norm(), moment.norm(), discrete.norm(), scale));
        }
        out
    };
    let coarse = ends(&solution);
    let fine = ends(&solved(&refined(&problem, 4)));
    let barycentric_scale = spline
        .curvature()
        .iter()
        .map(|m| m.norm())
        .fold(0.0, f64::max);
    let mass: f64 = points.iter().map(|p| p.1).sum();
    for (i, ((f0, m0, _, s0), (f1, m1, _, s1))) in coarse.iter().zip(&fine).enumerate() {
        // The barycenter's second derivative vanishes at the ends (natural
        // spline): small, and gone with refinement (4x finer, 4x smaller measured,
        // 3x asserted). (With the end half-cells of E2 the
        // discrete ends are the quadrature of D_0 = D_1, so the linear
        // extrapolation here is no longer zero to rounding on a coarse grid.)
        assert!(*f0 < 0.05 * mass * barycentric_scale, "end {i}: force {f0}");
        assert!(*f1 < *f0 / 3.0, "end {i}: force {f0} then {f1}");
        // ... but the feature points' second derivatives do not: they are
        // normal to M^6 (Theorem 2), so their moment vanishes while the
        // vectors themselves are large.
        assert!(*s0 > 0.1 && *s1 > 0.1, "end {i}: {s0} {s1}");
        assert!(*m0 < 0.1 * s0, "end {i}: moment {m0} of {s0}");
        // The moment vanishes with refinement at O(h) (the extrapolated
        // vectors attached at the end positions; 4x finer, 3x smaller at least).
        assert!(m1 / s1 < m0 / s0 / 3.0, "end {i}: {m0}/{s0} then {m1}/{s1}");
    }
}

#[test]
fn approximation_smooths_noisy_keys() {
    let (job, problem) = read("approximation");
    let points = points_of(&job);
    assert!(problem.keys.iter().filter(|k| k.weight.is_some()).count() >= 5);
    let solution = solved(&problem);
    let mut interpolating = problem.clone();
    for key in &mut interpolating.keys {
        key.weight = None;
    }
    let exact = solved(&interpolating);
    for (i, (key, d)) in problem
        .keys
        .iter()
        .zip(&solution.key_deviations)
        .enumerate()
    {
        match key.weight {
            Some(_) => assert!(*d > 1e-3, "approximated key {i}: deviation {d}"),
            None => assert!(*d < 1e-9, "interpolated key {i}: deviation {d}"),
        }
    }
    // Smoother than interpolating the noise, and the smoothing pays off:
    // E2 + fit is below the interpolant's E2 (zero fit).
    let (a, b) = (solution.energies, exact.energies);
    assert!(a.e2 < 0.5 * b.e2, "{} vs {}", a.e2, b.e2);
    assert!(a.objective < b.objective);
    // The reported fit is the weighted squared feature-point distance.
    let nodes = Nodes::of(&solution, None);
    let key_node = key_nodes(&nodes.times, &problem.keys);
    let own = fit(&points, &problem.keys, &key_node, &solution.nodes);
    assert!((own - a.fit).abs() < 1e-12 * own);
    let poses: Vec<Pose> = key_node.iter().map(|&k| solution.nodes[k]).collect();
    assert!(
        poses
            .iter()
            .zip(&problem.keys)
            .any(|(p, k)| distance_squared(&points, p, &k.pose) > 1e-4)
    );
}

#[test]
fn interpolation_reports_a_fit_of_plus_zero() {
    let (_, problem) = read("fig1-e2");
    assert!(problem.keys.iter().all(|k| k.weight.is_none()));
    let fit = solved(&problem).energies.fit;
    assert!(fit == 0.0 && fit.is_sign_positive(), "fit = {fit:?}");
    let path = format!("{}/examples/fig1-e2.json", env!("CARGO_MANIFEST_DIR"));
    let text = solve_document(&std::fs::read(path).unwrap(), &Limits::default()).unwrap();
    let result: Value = serde_json::from_str(&text).unwrap();
    assert_eq!(result["energy"]["fit"].to_string(), "0.0");
}

#[test]
fn pick_and_place_starts_and_stops_at_rest() {
    let (_, problem) = read("pick-and-place");
    let solution = solved(&problem);
    let (start, end) = solution.range();
    for t in [start, end] {
        let at = solution.sample(t);
        assert!(at.velocity.norm() < 1e-9, "{at:?}");
        assert!(at.angular_velocity.norm() < 1e-9, "{at:?}");
    }
    for key in &problem.keys {
        let at = solution.sample(key.time);
        assert!(at.pose.rotation.angle_to(&key.pose.rotation) < 1e-9);
        assert!((at.pose.translation - key.pose.translation).norm() < 1e-9);
    }
    // The nodes themselves come to rest: the first step moves the body by
    // O(h^2) of the motion's scale (h = 1/160 here), not O(h).
    let first = solution.nodes[1].translation - solution.nodes[0].translation;
    let h = solution.grid.times[1] - solution.grid.times[0];
    assert!(first.norm() < 50.0 * h * h, "{first:?} over {h}");
    // A constraint never lowers the minimum: the same keys without the
    // rest constraints have less E2.
    let mut free = problem.clone();
    for key in &mut free.keys {
        key.twist = None;
    }
    let unconstrained = solved(&free);
    assert!(unconstrained.energies.e2 < solution.energies.e2);
}

/// The true motion behind `stream-smoothing.json` (examples/README.md).
fn tracked_gripper(t: f64) -> Pose {
    let rotation = nalgebra::UnitQuaternion::from_scaled_axis(Vector3::new(0.0, 0.0, 0.5 * t))
        * nalgebra::UnitQuaternion::from_scaled_axis(Vector3::new(0.2 * (0.7 * t).sin(), 0.0, 0.0));
    let translation = Vector3::new(
        0.8 * (0.5 * t).cos(),
        0.8 * (0.5 * t).sin(),
        0.3 + 0.1 * t.sin(),
    );
    Pose::new(rotation, translation)
}

#[test]
fn stream_smoothing_finds_the_tracked_motion_and_its_marker_swaps() {
    let path = format!(
        "{}/examples/stream-smoothing.json",
        env!("CARGO_MANIFEST_DIR")
    );
    let bytes = std::fs::read(&path).unwrap();
    let job = parse_job(&bytes, &Limits::default()).expect("a valid job");
    let result = job.run(None, None, None).expect("solved");
    assert!(result.convergence.converged);
    // 600 keys on the grid of the step alone: 6 s in steps of 0.05.
    assert_eq!(result.keys.len(), 600);
    assert_eq!(result.discretization.nodes, 121);
    // The six planted swaps, and only they, are the outliers.
    let fit = result.fit.as_ref().expect("a huber fit");
    assert_eq!(fit.outliers, 6);
    let swaps = [100, 250, 251, 400, 520, 580];
    for (i, key) in result.keys.iter().enumerate() {
        assert_eq!(
            key.deviation > 0.05,
            swaps.contains(&i),
            "key {i}: {}",
            key.deviation
        );
    }
    // Against the true motion, at the keys' times (samples every 0.01):
    // at least 3x closer than the stream's good lines.
    let problem = job.problem();
    let (mut raw, mut smoothed, mut n) = ([0.0; 2], [0.0; 2], 0.0);
    for (i, key) in problem.keys.iter().enumerate() {
        if swaps.contains(&i) {
            continue;
        }
        let truth = tracked_gripper(key.time);
        let sample = &result.samples[i];
        assert!((sample.time - key.time).abs() < 1e-9);
        let q = sample.rotation;
        let rotation =
            nalgebra::UnitQuaternion::new_normalize(nalgebra::Quaternion::new(q.w, q.x, q.y, q.z));
        raw[0] += (key.pose.translation - truth.translation).norm_squared();
        raw[1] += key.pose.rotation.angle_to(&truth.rotation).powi(2);
        smoothed[0] += (Vector3::from(sample.translation) - truth.translation).norm_squared();
        smoothed[1] += rotation.angle_to(&truth.rotation).powi(2);
        n += 1.0;
    }
    for c in 0..2 {
        let (raw, smoothed) = ((raw[c] / n).sqrt(), (smoothed[c] / n).sqrt());
        eprintln!("raw {raw:e}, smoothed {smoothed:e}");
        assert!(
            3.0 * smoothed < raw,
            "{c}: raw {raw:e}, smoothed {smoothed:e}"
        );
    }
}

#[test]
fn minimum_jerk_pick_and_place_starts_and_stops_at_rest_and_exports() {
    let (job, problem) = read("pick-and-place-e3");
    let solution = solved(&problem);
    let (start, end) = solution.range();
    for t in [start, end] {
        let at = solution.sample(t);
        assert!(at.velocity.norm() < 1e-9, "{at:?}");
        assert!(at.angular_velocity.norm() < 1e-9, "{at:?}");
    }
    for key in &problem.keys {
        let at = solution.sample(key.time);
        assert!(at.pose.rotation.angle_to(&key.pose.rotation) < 1e-9);
        assert!((at.pose.translation - key.pose.translation).norm() < 1e-9);
    }
    // At rest to second order in the acceleration too: the first two steps
    // move the body by O(h^3) of the motion's scale.
    let h = solution.grid.times[1] - solution.grid.times[0];
    let second = solution.nodes[2].translation - solution.nodes[0].translation;
    // (The jerk there is about 100: without the rest acceleration, the
    // body would have moved about 2 h^2 |a|, some 1e-3.)
    assert!(second.norm() < 500.0 * h * h * h, "{second:?} over {h}");
    // A state never lowers the minimum: without the rest states, less E3.
    let mut free = problem.clone();
    for key in &mut free.keys {
        key.twist = None;
    }
    let unconstrained = solved(&free);
    assert!(unconstrained.energies.e3 < solution.energies.e3);
    // The exports take E3 motions unchanged: the result, a picture, glTF.
    let path = format!(
        "{}/examples/pick-and-place-e3.json",
        env!("CARGO_MANIFEST_DIR")
    );
    let bytes = std::fs::read(path).unwrap();
    let text = solve_document(&bytes, &Limits::default()).unwrap();
    let result: Value = serde_json::from_str(&text).unwrap();
    let energy = &result["energy"];
    // (E2 and E1 are reported as the nodes have them, whatever their weights.)
    assert!(energy["e2"].as_f64().unwrap() > 0.0, "{energy}");
    let e3 = energy["e3"].as_f64().unwrap();
    let parts =
        energy["e3_barycentric"].as_f64().unwrap() + energy["e3_rotational"].as_f64().unwrap();
    assert!(e3 > 0.0 && (parts - e3).abs() < 1e-12 * e3, "{energy}");
    let valid = parse_job(&bytes, &Limits::default()).unwrap();
    let answer = valid.run(None, None, None).expect("a solved job");
    let svg = motion_design::export::plot::svg(&valid, &answer).expect("a picture");
    assert!(
        svg.starts_with("<svg") || svg.starts_with("<?xml"),
        "{}",
        &svg[..40]
    );
    let gltf = motion_design::export::gltf::document(&valid, &answer).expect("a glTF motion");
    assert!(gltf.to_json().expect("serializable").contains("animations"));
    let _ = job;
}
