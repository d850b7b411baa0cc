//! The glTF export read back as a tool reads it: the JSON as plain values, the
//! embedded buffer decoded, the accessors sliced out of it. Its animation must
//! be the JSON result's motion.

mod common;

use base64::Engine;
use base64::engine::general_purpose::STANDARD as BASE64;
use motion_design::export::{self, Representation, gltf};
use motion_design::schema::{
    Limits, MotionResult, OutputFormat, ProblemDetails, ValidJob, parse_job,
};
use serde_json::{Value, json};

/// The job of issue 2 (mixed rotation forms, one approximated key, tension).
fn gripper_job() -> Value {
    let mut job = common::example();
    job["output"]["format"] = json!("gltf");
    job
}

/// A closed motion that turns by more than pi between keys, so that the
/// quaternions' signs matter, sampled at unordered and repeated times.
fn tumbling_job() -> Value {
    json!({
        "body": {"mass": 2, "barycenter": [0.1, 0.2, 0.3], "second_moment": [[1, 0, 0], [0, 0.5, 0], [0, 0, 0.2]]},
        "keys": [
            {"time": 10, "rotation": {"w": 1, "x": 0, "y": 0, "z": 0}, "translation": [0, 0, 0]},
            {"time": 11, "rotation": {"axis": [1, 0, 0], "angle": 3.0}, "translation": [1, 0, 0]},
            {"time": 12, "rotation": {"axis": [0, 1, 0], "angle": -3.0}, "translation": [1, 1, 0]}
        ],
        "closed": true,
        "period": 3,
        "samples": {"times": [13, 10, 11.5, 11.5, 10.25, 11, 12.75, 10.5, 12.2, 12.1, 11.9]},
        "output": {"format": "gltf"}
    })
}

fn solve(job: &Value) -> (ValidJob, MotionResult) {
    let job = parse_job(job.to_string().as_bytes(), &Limits::default()).expect("a valid job");
    let result = job.run(None, None, None).expect("a solved job");
    (job, result)
}

fn export(job: &ValidJob, result: &MotionResult) -> Value {
    let document = gltf::document(job, result).expect("an exportable motion");
    serde_json::from_str(&document.to_json().expect("serializable")).expect("JSON")
}

/// The glTF document with its buffer decoded.
struct Document {
    json: Value,
    buffer: Vec<u8>,
}

impl Document {
    fn new(json: Value) -> Document {
        let buffers = json["buffers"].as_array().expect("buffers");
        assert_eq!(buffers.len(), 1, "one buffer");
        let uri = buffers[0]["uri"].as_str().expect("a buffer uri");
        let data = uri
            .strip_prefix("data:application/octet-stream;base64,")
            .expect("an embedded base64 buffer");
        let buffer = BASE64.decode(data).expect("valid base64");
        assert_eq!(
            buffers[0]["byteLength"].as_u64(),
            Some(buffer.len() as u64),
            "byteLength is the decoded buffer's length"
        );
        Document { json, buffer }
    }

    /// The accessor's elements, checked against its view and its min/max.
    fn accessor(&self, index: u64) -> Vec<Vec<f32>> {
        let accessor = &self.json["accessors"][index as usize];
        assert_eq!(accessor["componentType"], 5126, "FLOAT");
        let components = match accessor["type"].as_str() {
            Some("SCALAR") => 1,
            Some("VEC3") => 3,
            Some("VEC4") => 4,
            other => panic!("unexpected accessor type {other:?}"),
        };
        let count = accessor["count"].as_u64().expect("count") as usize;
        assert!(count >= 1, "glTF accessors hold at least one element");
        let view =
            &self.json["bufferViews"][accessor["bufferView"].as_u64().expect("view") as usize];
        assert_eq!(view["buffer"], 0);
        let offset = view["byteOffset"].as_u64().unwrap_or(0) as usize
            + accessor["byteOffset"].as_u64().unwrap_or(0) as usize;
        let length = view["byteLength"].as_u64().expect("byteLength") as usize;
        assert_eq!(offset % 4, 0, "floats are 4-byte aligned");
        assert_eq!(
            length,
            count * components * 4,
            "the view holds exactly the accessor"
        );
        assert!(
            offset + length <= self.buffer.len(),
            "the view lies in the buffer"
        );
        let values: Vec<f32> = self.buffer[offset..offset + length]
            .chunks_exact(4)
            .map(|b| f32::from_le_bytes([b[0], b[1], b[2], b[3]]))
            .collect();
        let elements: Vec<Vec<f32>> = values.chunks(components).map(<[f32]>::to_vec).collect();
        // serde_json's default parser may miss the written value by an ulp of
        // f64 (the Khronos validator's does not): exact at f32, within an ulp.
        let same = |declared: &Value, actual: f32| {
            let declared = declared.as_f64().expect("a number");
            declared as f32 == actual
                && (declared - f64::from(actual)).abs() <= f64::EPSILON * declared.abs()
        };
        for c in 0..components {
            let actual_min = elements.iter().map(|e| e[c]).fold(f32::INFINITY, f32::min);
            let actual_max = elements
                .iter()
                .map(|e| e[c])
                .fold(f32::NEG_INFINITY, f32::max);
            assert!(
                same(&accessor["min"][c], actual_min),
                "accessor {index} min[{c}] {} is the smallest stored value {actual_min}",
                accessor["min"][c]
            );
            assert!(
                same(&accessor["max"][c], actual_max),
                "accessor {index} max[{c}] {} is the largest stored value {actual_max}",
                accessor["max"][c]
            );
        }
        elements
    }

    fn body_node(&self) -> u64 {
        let nodes = self.json["nodes"].as_array().expect("nodes");
        nodes
            .iter()
            .position(|n| n["name"] == "body")
            .expect("a node named body") as u64
    }

    /// The animation's frames: times, translations, rotations `[x, y, z, w]`.
    fn frames(&self) -> (Vec<f32>, Vec<Vec<f32>>, Vec<Vec<f32>>) {
        let animations = self.json["animations"].as_array().expect("animations");
        assert_eq!(animations.len(), 1, "one animation");
        let animation = &animations[0];
        let channels = animation["channels"].as_array().expect("channels");
        assert_eq!(channels.len(), 2);
        let body = self.body_node();
        let sampler_of = |path: &str| {
            let channel = channels
                .iter()
                .find(|c| c["target"]["path"] == path)
                .unwrap_or_else(|| panic!("a {path} channel"));
            assert_eq!(channel["target"]["node"].as_u64(), Some(body));
            let sampler =
                &animation["samplers"][channel["sampler"].as_u64().expect("sampler") as usize];
            assert_eq!(sampler["interpolation"], "LINEAR");
            (
                sampler["input"].as_u64().expect("input"),
                sampler["output"].as_u64().expect("output"),
            )
        };
        let (time_input, translation_output) = sampler_of("translation");
        let (rotation_input, rotation_output) = sampler_of("rotation");
        assert_eq!(time_input, rotation_input, "both channels share the times");
        let times: Vec<f32> = self
            .accessor(time_input)
            .into_iter()
            .map(|e| e[0])
            .collect();
        let translations = self.accessor(translation_output);
        let rotations = self.accessor(rotation_output);
        assert_eq!(translations.len(), times.len());
        assert_eq!(rotations.len(), times.len());
        (times, translations, rotations)
    }
}

fn close(a: f64, b: f64, scale: f64) -> bool {
    (a - b).abs() <= 1e-6 * scale.max(1.0)
}

/// Each glTF frame is the result's sample at the same time: the same
/// translation and the same rotation up to the quaternion's sign.
fn assert_frames_are_the_samples(document: &Document, result: &MotionResult, time_offset: f64) {
    let (times, translations, rotations) = document.frames();
    for (i, &time) in times.iter().enumerate() {
        let job_time = f64::from(time) + time_offset;
        let sample = result
            .samples
            .iter()
            .find(|s| close(s.time, job_time, s.time.abs()))
            .unwrap_or_else(|| panic!("frame {i} at {job_time} is a sample time"));
        for c in 0..3 {
            assert!(
                close(f64::from(translations[i][c]), sample.translation[c], 10.0),
                "frame {i}: translation {:?} vs {:?}",
                translations[i],
                sample.translation
            );
        }
        let r = sample.rotation;
        let q = &rotations[i];
        let dot = f64::from(q[0]) * r.x
            + f64::from(q[1]) * r.y
            + f64::from(q[2]) * r.z
            + f64::from(q[3]) * r.w;
        assert!(
            dot.abs() > 1.0 - 1e-6,
            "frame {i}: rotation [x, y, z, w] {q:?} is not the sample's {r:?} up to sign"
        );
        let norm: f32 = q.iter().map(|c| c * c).sum::<f32>().sqrt();
        assert!((norm - 1.0).abs() < 1e-6, "frame {i}: unit quaternion");
    }
    for (i, pair) in rotations.windows(2).enumerate() {
        let dot: f32 = pair[0].iter().zip(&pair[1]).map(|(a, b)| a * b).sum();
        assert!(
            dot >= 0.0,
            "frames {i} and {}: consecutive quaternions in one hemisphere",
            i + 1
        );
    }
    for (i, pair) in times.windows(2).enumerate() {
        assert!(pair[0] < pair[1], "frame times increase strictly at {i}");
    }
}

#[test]
fn the_animation_is_the_json_results_samples() {
    let (job, result) = solve(&gripper_job());
    let document = Document::new(export(&job, &result));
    let (times, _, _) = document.frames();
    assert_eq!(times.len(), result.samples.len(), "one frame per sample");
    for (time, sample) in times.iter().zip(&result.samples) {
        assert!(close(f64::from(*time), sample.time, 1.0));
    }
    assert_eq!(times[0], 0.0, "animation time 0 is the first key");
    assert_frames_are_the_samples(&document, &result, 0.0);
}

#[test]
fn unordered_and_repeated_sample_times_become_increasing_frames_in_one_hemisphere() {
    let (job, result) = solve(&tumbling_job());
    let json = export(&job, &result);
    assert_eq!(json["asset"]["extras"]["time_offset"], 10.0);
    assert_eq!(json["asset"]["extras"]["closed"], true);
    let document = Document::new(json);
    let (times, _, _) = document.frames();
    let mut distinct: Vec<f64> = result.samples.iter().map(|s| s.time).collect();
    distinct.sort_by(f64::total_cmp);
    distinct.dedup();
    assert_eq!(times.len(), distinct.len(), "each sample time once");
    for (time, expected) in times.iter().zip(&distinct) {
        assert!(close(f64::from(*time) + 10.0, *expected, 10.0));
    }
    assert_frames_are_the_samples(&document, &result, 10.0);
}

#[test]
fn the_body_node_rests_at_the_first_frame_and_its_mesh_marks_the_feature_points() {
    let (job, result) = solve(&gripper_job());
    let document = Document::new(export(&job, &result));
    let json = &document.json;
    assert_eq!(json["asset"]["version"], "2.0");
    let scene = &json["scenes"][json["scene"].as_u64().expect("a default scene") as usize];
    let body_node = document.body_node();
    let roots = scene["nodes"].as_array().expect("scene nodes");
    assert_eq!(roots.len(), 1, "one root");
    let root = &json["nodes"][roots[0].as_u64().expect("a node") as usize];
    assert_eq!(root["name"], gltf::WORLD_NODE);
    assert!(
        root["children"]
            .as_array()
            .expect("children")
            .contains(&json!(body_node)),
        "the body is in the scene, in the job's frame"
    );
    // -90 degrees about x: the job's z is glTF's y (up).
    let half = std::f64::consts::FRAC_1_SQRT_2;
    assert_eq!(root["rotation"], json!([-half, 0.0, 0.0, half]));
    assert!(root.get("translation").is_none());
    let node = &json["nodes"][body_node as usize];
    let first = &result.samples[0];
    assert_eq!(node["translation"], json!(first.translation));
    let r = first.rotation;
    let rest: Vec<f64> = serde_json::from_value(node["rotation"].clone()).expect("rotation");
    let dot = rest[0] * r.x + rest[1] * r.y + rest[2] * r.z + rest[3] * r.w;
    assert!(dot.abs() > 1.0 - 1e-12, "the rest pose is the first sample");

    let points = [
        [0.6, 0.0, 0.0],
        [-0.6, 0.0, 0.0],
        [0.0, 0.25, 0.0],
        [0.0, 0.0, 0.9],
    ];
    let barycenter = [0.0, 0.05, 0.36];
    let mesh = &json["meshes"][node["mesh"].as_u64().expect("a mesh") as usize];
    let primitives = mesh["primitives"].as_array().expect("primitives");
    let triangles = primitives
        .iter()
        .find(|p| p["mode"] == 4)
        .expect("marker triangles");
    let positions = document.accessor(
        triangles["attributes"]["POSITION"]
            .as_u64()
            .expect("positions"),
    );
    let normals = document.accessor(triangles["attributes"]["NORMAL"].as_u64().expect("normals"));
    assert_eq!(
        positions.len(),
        24 * points.len(),
        "an octahedron per point"
    );
    assert_eq!(normals.len(), positions.len());
    for (j, point) in points.iter().enumerate() {
        let marker = &positions[24 * j..24 * (j + 1)];
        for c in 0..3 {
            let mean: f64 = marker.iter().map(|v| f64::from(v[c])).sum::<f64>() / 24.0;
            assert!(
                close(mean, point[c], 1.0),
                "marker {j} is centred on its point"
            );
        }
        for (k, face) in marker.chunks(3).enumerate() {
            let [a, b, c] =
                [&face[0], &face[1], &face[2]].map(|v| [0, 1, 2].map(|i| f64::from(v[i])));
            let ab = [b[0] - a[0], b[1] - a[1], b[2] - a[2]];
            let ac = [c[0] - a[0], c[1] - a[1], c[2] - a[2]];
            let n = [
                ab[1] * ac[2] - ab[2] * ac[1],
                ab[2] * ac[0] - ab[0] * ac[2],
                ab[0] * ac[1] - ab[1] * ac[0],
            ];
            let outward: f64 = (0..3).map(|i| n[i] * (a[i] - point[i])).sum();
            assert!(
                outward > 0.0,
                "marker {j} face {k} winds counter-clockwise outside"
            );
            let normal = &normals[24 * j + 3 * k];
            let along: f64 = (0..3).map(|i| f64::from(normal[i]) * n[i]).sum();
            assert!(along > 0.0, "marker {j} face {k}: its normal points out");
        }
    }
    let lines = primitives
        .iter()
        .find(|p| p["mode"] == 1)
        .expect("wireframe lines");
    let segments = document.accessor(lines["attributes"]["POSITION"].as_u64().expect("positions"));
    assert_eq!(segments.len(), 2 * points.len());
    for (j, point) in points.iter().enumerate() {
        for c in 0..3 {
            assert!(close(f64::from(segments[2 * j][c]), barycenter[c], 1.0));
            assert!(close(f64::from(segments[2 * j + 1][c]), point[c], 1.0));
        }
    }
}

#[test]
fn the_barycenter_path_node_follows_the_samples() {
    let (job, result) = solve(&gripper_job());
    let document = Document::new(export(&job, &result));
    let json = &document.json;
    let node = json["nodes"]
        .as_array()
        .expect("nodes")
        .iter()
        .find(|n| n["name"] == "barycenter path")
        .expect("a barycenter path node");
    assert!(node.get("translation").is_none(), "in world coordinates");
    let mesh = &json["meshes"][node["mesh"].as_u64().expect("mesh") as usize];
    let strip = &mesh["primitives"][0];
    assert_eq!(strip["mode"], 3, "LINE_STRIP");
    let path = document.accessor(strip["attributes"]["POSITION"].as_u64().expect("positions"));
    assert_eq!(path.len(), result.samples.len());
    // The barycenter (0, 0.05, 0.36) in body coordinates, moved by each sample.
    for (vertex, sample) in path.iter().zip(&result.samples) {
        let r = sample.rotation;
        let q = nalgebra::UnitQuaternion::from_quaternion(nalgebra::Quaternion::new(
            r.w, r.x, r.y, r.z,
        ));
        let world = q * nalgebra::Vector3::new(0.0, 0.05, 0.36)
            + nalgebra::Vector3::from(sample.translation);
        for c in 0..3 {
            assert!(close(f64::from(vertex[c]), world[c], 10.0));
        }
    }
}

#[test]
fn the_job_format_selects_the_document() {
    let body = gripper_job().to_string();
    let answer = export::solve_document(body.as_bytes(), &Limits::default()).expect("solved");
    let answer: Value = serde_json::from_str(&answer).expect("JSON");
    assert_eq!(
        answer["asset"]["version"], "2.0",
        "output.format gltf answers glTF"
    );

    let mut job = gripper_job();
    job["output"]["format"] = json!("json");
    let (job, result) = solve(&job);
    assert_eq!(job.output_format(), OutputFormat::Json);
    assert_eq!(
        export::write_result(&job, &result, Representation::Json).expect("json"),
        result.to_json().expect("json")
    );
    let gltf: Value = serde_json::from_str(
        &export::write_result(&job, &result, Representation::Gltf).expect("gltf"),
    )
    .expect("JSON");
    assert_eq!(
        gltf["asset"]["version"], "2.0",
        "a server may override the format"
    );
    assert_eq!(
        Representation::from(OutputFormat::Gltf).media_type(),
        "model/gltf+json"
    );
    assert_eq!(
        Representation::from(OutputFormat::Json).media_type(),
        "application/json"
    );
    assert_eq!(Representation::Svg.media_type(), "image/svg+xml");
}

fn refusal(job: Value) -> ProblemDetails {
    parse_job(job.to_string().as_bytes(), &Limits::default()).expect_err("refused")
}

#[test]
fn an_unknown_format_is_refused_at_its_pointer() {
    let mut job = gripper_job();
    job["output"]["format"] = json!("obj");
    let problem = refusal(job);
    assert_eq!(problem.status, 422);
    assert_eq!(problem.errors.len(), 1);
    assert_eq!(problem.errors[0].pointer, "/output/format");
    assert!(
        problem.errors[0].message.contains("gltf"),
        "{}",
        problem.errors[0].message
    );
}

#[test]
fn a_gltf_animation_needs_a_sample() {
    let mut job = gripper_job();
    job["samples"] = json!({"times": []});
    let problem = refusal(job.clone());
    assert_eq!(problem.errors[0].pointer, "/samples/times");
    // A JSON result of no samples is still allowed.
    job["output"]["format"] = json!("json");
    assert!(parse_job(job.to_string().as_bytes(), &Limits::default()).is_ok());
}

#[test]
fn coordinates_beyond_single_precision_are_refused_not_written_as_infinities() {
    let mut job = gripper_job();
    for (i, key) in job["keys"]
        .as_array_mut()
        .expect("keys")
        .iter_mut()
        .enumerate()
    {
        key["translation"] = json!([1e39 * (i as f64 + 1.0), 0, 0]);
    }
    let (job, result) = solve(&job);
    let problem = gltf::document(&job, &result).expect_err("refused");
    assert_eq!(problem.status, 422);
    assert_eq!(problem.errors[0].pointer, "/output/format");
    assert!(problem.errors[0].message.contains("single-precision"));
}
