//! The bound on an answer's size, known before solving, is never below the
//! answer itself, for every document a job can be answered with.

use motion_design::export::{self, Representation};
use motion_design::schema::{Limits, parse_job};
use serde_json::{Value, json};

fn examples() -> Vec<(String, Value)> {
    let mut jobs = Vec::new();
    for entry in std::fs::read_dir(concat!(env!("CARGO_MANIFEST_DIR"), "/examples")).unwrap() {
        let path = entry.unwrap().path();
        if path.extension().is_some_and(|e| e == "json") {
            let job: Value = serde_json::from_slice(&std::fs::read(&path).unwrap()).unwrap();
            jobs.push((path.display().to_string(), job));
        }
    }
    assert!(jobs.len() >= 5);
    jobs
}

#[test]
fn every_answer_fits_its_bound() {
    for (name, mut job) in examples() {
        // The optional parts too, and a body of many points.
        for (variant, output, points) in [
            ("as given", None, None),
            (
                "with paths and nodes",
                Some(json!({"feature_paths": true, "nodes": true})),
                None,
            ),
            (
                // The worst case of CUBICSPLINE: a tolerance no curve meets,
                // so that every sample stays a key.
                "as CUBICSPLINE with every sample kept",
                Some(json!({"gltf": {"interpolation": "cubicspline", "tolerance": 1e-300}})),
                None,
            ),
            (
                "with 300 points",
                Some(json!({"feature_paths": true})),
                Some(300),
            ),
        ] {
            if let Some(output) = output {
                job["output"] = output;
                if job.get("obstacles").is_some() && variant == "with paths and nodes" {
                    job["output"]["sample_clearance"] = json!(true);
                }
            }
            if let Some(count) = points {
                // (Random points would collide with an example's obstacles
                // at its keys.)
                job.as_object_mut().unwrap().remove("obstacles");
                let points: Vec<Value> = (0..count)
                    .map(|i| {
                        let a = f64::from(i) * 0.61;
                        json!([a.cos(), a.sin() * 0.5, f64::from(i % 7) * 0.1])
                    })
                    .collect();
                job["body"] = json!({"points": points});
            }
            let bytes = serde_json::to_vec(&job).unwrap();
            let valid = parse_job(&bytes, &Limits::default()).unwrap();
            let result = valid.run(None, None, None).unwrap();
            for representation in [
                Representation::Json,
                Representation::Gltf,
                Representation::Svg,
            ] {
                let written = export::write_result(&valid, &result, representation).unwrap();
                let bound = export::answer_bytes(&valid, representation);
                assert!(
                    written.len() <= bound,
                    "{name} {variant} as {representation:?}: {} bytes over its bound {bound}",
                    written.len()
                );
                // The bound is not wildly loose where the answer is large.
                if written.len() > 1 << 20 {
                    assert!(
                        bound < 4 * written.len(),
                        "{name} {variant} {representation:?}"
                    );
                }
            }
        }
    }
}

#[test]
fn a_bound_over_the_cap_is_refused_at_the_part_that_makes_it_large() {
    let mut job = examples().remove(0).1;
    job["samples"] = json!({"count": 50_000});
    job["output"] = json!({"feature_paths": true});
    let valid = parse_job(&serde_json::to_vec(&job).unwrap(), &Limits::default()).unwrap();
    let bound = export::answer_bytes(&valid, Representation::Json);
    assert!(export::check_answer_size(&valid, Representation::Json, bound).is_ok());
    let problem = export::check_answer_size(&valid, Representation::Json, bound - 1).unwrap_err();
    assert_eq!(problem.status, 422);
    assert_eq!(problem.errors[0].pointer, "/output/feature_paths");
    job["output"] = json!({});
    let valid = parse_job(&serde_json::to_vec(&job).unwrap(), &Limits::default()).unwrap();
    let problem = export::check_answer_size(&valid, Representation::Json, 1000).unwrap_err();
    assert_eq!(problem.errors[0].pointer, "/samples");
}
