//! The glTF export read back as a tool reads it: the JSON as plain values, the
//! embedded buffer decoded, the accessors sliced out of it. Its animation,
//! turned back by hand from glTF's y-up frame into the job's z-up one, must
//! be the JSON result's motion.

mod common;

use base64::Engine;
use base64::engine::general_purpose::STANDARD as BASE64;
use motion_design::export::{self, Representation, gltf};
use motion_design::schema::{
    Limits, MotionResult, OutputFormat, ProblemDetails, ValidJob, parse_job,
};
use nalgebra::{Quaternion, UnitQuaternion, Vector3};
use serde_json::{Value, json};

/// glTF's frame (y up) back to the job's (z up), written out by hand: the
/// export writes a job vector (x, y, z) as (x, z, -y), so glTF's (x, y, z)
/// is the job's (x, -z, y).
fn gltf_to_job(v: &[f32]) -> Vector3<f64> {
    Vector3::new(f64::from(v[0]), -f64::from(v[2]), f64::from(v[1]))
}

/// A glTF quaternion `[x, y, z, w]` as a rotation of glTF's frame.
fn gltf_rotation(q: &[f32]) -> UnitQuaternion<f64> {
    let [x, y, z, w] = [q[0], q[1], q[2], q[3]].map(f64::from);
    UnitQuaternion::from_quaternion(Quaternion::new(w, x, y, z))
}

/// A result sample's pose applied to a body point (job frame).
fn sample_pose_applied(
    sample: &motion_design::schema::SampleOut,
    x0: &Vector3<f64>,
) -> Vector3<f64> {
    let r = sample.rotation;
    UnitQuaternion::from_quaternion(Quaternion::new(r.w, r.x, r.y, r.z)) * x0
        + Vector3::from(sample.translation)
}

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

    /// The centres of the body mesh's feature point markers (glTF frame, body
    /// coordinates): the mean of each octahedron's 24 vertices.
    fn marker_centres(&self) -> Vec<[f32; 3]> {
        self.body_primitive(4, "POSITION")
            .expect("marker triangles")
            .chunks(24)
            .map(|marker| [0, 1, 2].map(|c| marker.iter().map(|v| v[c]).sum::<f32>() / 24.0))
            .collect()
    }

    /// The elements of attribute `attribute` of the body mesh's primitive
    /// of glTF mode `mode` (1 lines, 4 triangles).
    fn body_primitive(&self, mode: u64, attribute: &str) -> Option<Vec<Vec<f32>>> {
        let node = &self.json["nodes"][self.body_node() as usize];
        let mesh = &self.json["meshes"][node["mesh"].as_u64().expect("a mesh") as usize];
        let primitive = mesh["primitives"]
            .as_array()
            .expect("primitives")
            .iter()
            .find(|p| p["mode"] == mode)?;
        Some(self.accessor(primitive["attributes"][attribute].as_u64()?))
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
            assert_eq!(sampler["interpolation"], self.interpolation());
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
        // CUBICSPLINE stores an in-tangent, a value and an out-tangent a key.
        let per_key = if self.interpolation() == "CUBICSPLINE" {
            3
        } else {
            1
        };
        assert_eq!(translations.len(), per_key * times.len());
        assert_eq!(rotations.len(), per_key * times.len());
        (times, translations, rotations)
    }

    /// The first sampler's interpolation (both samplers are checked to share it).
    fn interpolation(&self) -> String {
        self.json["animations"][0]["samplers"][0]["interpolation"]
            .as_str()
            .expect("an interpolation")
            .to_string()
    }
}

fn close(a: f64, b: f64, scale: f64) -> bool {
    (a - b).abs() <= 1e-6 * scale.max(1.0)
}

/// Each glTF frame, evaluated independently (its quaternion and translation
/// applied to the mesh's feature points, then turned back into the job's
/// frame by hand), puts the feature points where the result's sample at the
/// same time does.
fn assert_frames_are_the_samples(document: &Document, result: &MotionResult, time_offset: f64) {
    assert_eq!(document.interpolation(), "LINEAR", "LINEAR is the default");
    let (times, translations, rotations) = document.frames();
    for (i, pair) in rotations.windows(2).enumerate() {
        let dot: f32 = pair[0].iter().zip(&pair[1]).map(|(a, b)| a * b).sum();
        assert!(dot > 0.0, "frames {i} and {} in one hemisphere", i + 1);
    }
    let centres = document.marker_centres();
    assert!(!centres.is_empty());
    for (i, &time) in times.iter().enumerate() {
        let job_time = f64::from(time) + time_offset;
        let sample = result
            .samples
            .iter()
            .find(|s| close(s.time, job_time, s.time.abs()))
            .unwrap_or_else(|| panic!("frame {i} at {job_time} is a sample time"));
        let rotation = gltf_rotation(&rotations[i]);
        let translation = Vector3::from_iterator(translations[i].iter().map(|&c| f64::from(c)));
        for (j, centre) in centres.iter().enumerate() {
            let drawn = rotation * Vector3::from(centre.map(f64::from)) + translation;
            let drawn = gltf_to_job(drawn.map(|c| c as f32).as_slice());
            let expected = sample_pose_applied(sample, &gltf_to_job(centre));
            for c in 0..3 {
                assert!(
                    (drawn[c] - expected[c]).abs() <= 1e-5 * expected.norm().max(1.0),
                    "frame {i}, point {j}: drawn at {drawn:?} (job frame), the sample puts it \
                     at {expected:?}"
                );
            }
        }
        let q = &rotations[i];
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

/// A motion through a half turn (fig. 1's, near time 2.5), densely sampled:
/// the hemisphere must be judged in glTF's frame, where the frames are.
#[test]
fn a_dense_half_turn_keeps_its_frames_in_one_hemisphere() {
    let mut job: Value = serde_json::from_str(FIG1_E2).expect("an example job");
    job["samples"] = json!({"count": 401});
    job["output"] = json!({"format": "gltf"});
    let (job, result) = solve(&job);
    assert_frames_are_the_samples(&Document::new(export(&job, &result)), &result, 0.0);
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
    assert!(
        roots.contains(&json!(body_node)),
        "the body is a root: no parent turns its frame"
    );
    for node in json["nodes"].as_array().expect("nodes") {
        assert!(node.get("children").is_none(), "no hierarchy: {node}");
    }
    let node = &json["nodes"][body_node as usize];
    let first = &result.samples[0];
    let rest_translation: Vec<f32> =
        serde_json::from_value(node["translation"].clone()).expect("translation");
    let rest_rotation: Vec<f32> =
        serde_json::from_value(node["rotation"].clone()).expect("rotation");
    let (_, translations, rotations) = document.frames();
    assert_eq!(
        rest_translation, translations[0],
        "the rest pose is the first frame"
    );
    let dot: f32 = rest_rotation
        .iter()
        .zip(&rotations[0])
        .map(|(a, b)| a * b)
        .sum();
    assert!(dot.abs() > 1.0 - 1e-6, "the rest pose is the first frame");
    // The job's translation of the first sample, in glTF's frame: (x, z, -y).
    let p = first.translation;
    for (c, expected) in [p[0], p[2], -p[1]].into_iter().enumerate() {
        assert!(close(f64::from(rest_translation[c]), expected, 1.0));
    }

    let points = [
        [0.6, 0.0, 0.0],
        [-0.6, 0.0, 0.0],
        [0.0, 0.25, 0.0],
        [0.0, 0.0, 0.9],
    ];
    let barycenter = [0.0, 0.05, 0.36];
    let positions = document
        .body_primitive(4, "POSITION")
        .expect("marker triangles");
    let normals = document
        .body_primitive(4, "NORMAL")
        .expect("marker normals");
    assert_eq!(
        positions.len(),
        24 * points.len(),
        "an octahedron per point"
    );
    assert_eq!(normals.len(), positions.len());
    for (j, point) in points.iter().enumerate() {
        let marker = &positions[24 * j..24 * (j + 1)];
        let centre = gltf_to_job(&document.marker_centres()[j]);
        for c in 0..3 {
            assert!(
                close(centre[c], point[c], 1.0),
                "marker {j} is centred on its point (in the job's frame)"
            );
        }
        // The faces' check below is in glTF's frame.
        let point = &[0, 1, 2].map(|c| f64::from(document.marker_centres()[j][c]));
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
    let segments = document
        .body_primitive(1, "POSITION")
        .expect("wireframe lines");
    assert_eq!(segments.len(), 2 * points.len());
    for (j, point) in points.iter().enumerate() {
        let (from, to) = (
            gltf_to_job(&segments[2 * j]),
            gltf_to_job(&segments[2 * j + 1]),
        );
        for c in 0..3 {
            assert!(close(from[c], barycenter[c], 1.0));
            assert!(close(to[c], point[c], 1.0));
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
        let world = sample_pose_applied(sample, &Vector3::new(0.0, 0.05, 0.36));
        let drawn = gltf_to_job(vertex);
        for c in 0..3 {
            assert!(close(drawn[c], world[c], 10.0));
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

#[test]
fn absolute_time_keeps_the_jobs_times_as_animation_times() {
    let mut job = tumbling_job();
    job["output"]["gltf"] = json!({"time": "absolute"});
    let (job, result) = solve(&job);
    let json = export(&job, &result);
    assert_eq!(json["asset"]["extras"]["time_offset"], 0.0);
    let document = Document::new(json);
    let (times, _, _) = document.frames();
    assert_eq!(times[0], 10.0, "the first sample's own time");
    assert_frames_are_the_samples(&document, &result, 0.0);

    let mut relative = tumbling_job();
    relative["output"]["gltf"] = json!({"time": "relative"});
    let (job, result) = solve(&relative);
    assert_eq!(
        export(&job, &result)["asset"]["extras"]["time_offset"],
        10.0
    );
}

#[test]
fn absolute_time_refuses_negative_sample_times_and_unknown_gltf_options() {
    let mut job = gripper_job();
    for (key, time) in job["keys"]
        .as_array_mut()
        .expect("keys")
        .iter_mut()
        .zip([-1.0, 0.5, 2.0])
    {
        key["time"] = json!(time);
    }
    job["output"]["gltf"] = json!({"time": "absolute"});
    let problem = refusal(job.clone());
    assert_eq!(problem.errors.len(), 1, "{problem:?}");
    assert_eq!(problem.errors[0].pointer, "/output/gltf/time");
    assert!(problem.errors[0].message.contains("-1"), "{problem:?}");
    // The same job is fine with relative times, and so whatever format it asks.
    job["output"]["gltf"] = json!({"time": "relative"});
    assert!(parse_job(job.to_string().as_bytes(), &Limits::default()).is_ok());

    let mut unknown = gripper_job();
    unknown["output"]["gltf"] = json!({"time": "frames"});
    assert_eq!(
        refusal(unknown.clone()).errors[0].pointer,
        "/output/gltf/time"
    );
    unknown["output"]["gltf"] = json!({"fps": 24});
    assert_eq!(refusal(unknown).errors[0].pointer, "/output/gltf/fps");
}

// CUBICSPLINE (glTF 2.0, Appendix C), read back and evaluated here by the
// spec's own formula, not by the exporter's code.

/// The seed's E2 examples, sampled densely, answered as CUBICSPLINE glTF.
fn cubic_job(example: &str, samples: u64, tolerance: f64) -> Value {
    let mut job: Value = serde_json::from_str(example).expect("an example job");
    job["samples"] = json!({"count": samples});
    job["output"] = json!({
        "format": "gltf",
        "gltf": {"interpolation": "cubicspline", "tolerance": tolerance}
    });
    job
}

const FIG1_E2: &str = include_str!("../examples/fig1-e2.json");
const FIG2_E2: &str = include_str!("../examples/fig2-e2.json");

/// The spec's cubic Hermite spline at `t` (animation seconds) over key times
/// `times` and CUBICSPLINE elements `elements` (in-tangent, value,
/// out-tangent per key): `p(s) = (2s^3 - 3s^2 + 1) v_k + td (s^3 - 2s^2 + s)
/// b_k + (-2s^3 + 3s^2) v_{k+1} + td (s^3 - s^2) a_{k+1}`, `td` the key
/// interval and `s = (t - t_k) / td`.
fn spec_hermite(times: &[f32], elements: &[Vec<f32>], t: f64) -> Vec<f64> {
    let times: Vec<f64> = times.iter().map(|&t| f64::from(t)).collect();
    let k = times
        .windows(2)
        .position(|w| t <= w[1])
        .unwrap_or(times.len() - 2);
    let td = times[k + 1] - times[k];
    let s = (t - times[k]) / td;
    let v0 = &elements[3 * k + 1];
    let b0 = &elements[3 * k + 2];
    let a1 = &elements[3 * (k + 1)];
    let v1 = &elements[3 * (k + 1) + 1];
    (0..v0.len())
        .map(|c| {
            let [v0, b0, a1, v1] = [v0[c], b0[c], a1[c], v1[c]].map(f64::from);
            (2.0 * s.powi(3) - 3.0 * s.powi(2) + 1.0) * v0
                + td * (s.powi(3) - 2.0 * s.powi(2) + s) * b0
                + (-2.0 * s.powi(3) + 3.0 * s.powi(2)) * v1
                + td * (s.powi(3) - s.powi(2)) * a1
        })
        .collect()
}

/// The rotation matrix of a quaternion `[x, y, z, w]` after normalization
/// (as an engine normalizes the spline's value), in the job's frame.
fn rotation_matrix(q: &[f64], in_gltf_frame: bool) -> nalgebra::Matrix3<f64> {
    let n = (q.iter().map(|c| c * c).sum::<f64>()).sqrt();
    let [x, y, z, w] = [q[0] / n, q[1] / n, q[2] / n, q[3] / n];
    let r = nalgebra::Matrix3::new(
        1.0 - 2.0 * (y * y + z * z),
        2.0 * (x * y - w * z),
        2.0 * (x * z + w * y),
        2.0 * (x * y + w * z),
        1.0 - 2.0 * (x * x + z * z),
        2.0 * (y * z - w * x),
        2.0 * (x * z - w * y),
        2.0 * (y * z + w * x),
        1.0 - 2.0 * (x * x + y * y),
    );
    if in_gltf_frame {
        // glTF's R_g = C R C^T with C: (x, y, z) -> (x, z, -y).
        let c = nalgebra::Matrix3::new(1.0, 0.0, 0.0, 0.0, 0.0, 1.0, 0.0, -1.0, 0.0);
        c.transpose() * r * c
    } else {
        r
    }
}

/// The angle of the rotation `a^T b`, from its trace.
fn angle(a: &nalgebra::Matrix3<f64>, b: &nalgebra::Matrix3<f64>) -> f64 {
    (((a.transpose() * b).trace() - 1.0) / 2.0)
        .clamp(-1.0, 1.0)
        .acos()
}

/// The largest deviations (length units, radians) of the curves decoded
/// from `document` from the result's samples, and the number of keys.
fn cubic_deviation(document: &Document, result: &MotionResult, offset: f64) -> (f64, f64, usize) {
    assert_eq!(document.interpolation(), "CUBICSPLINE");
    let (times, translations, rotations) = document.frames();
    let (mut worst_translation, mut worst_rotation) = (0.0_f64, 0.0_f64);
    for sample in &result.samples {
        let t = sample.time - offset;
        let p = spec_hermite(&times, &translations, t);
        // glTF's (x, y, z) is the job's (x, -z, y).
        let p = Vector3::new(p[0], -p[2], p[1]);
        worst_translation = worst_translation.max((p - Vector3::from(sample.translation)).norm());
        let q = spec_hermite(&times, &rotations, t);
        let r = sample.rotation;
        let exact = rotation_matrix(&[r.x, r.y, r.z, r.w], false);
        worst_rotation = worst_rotation.max(angle(&rotation_matrix(&q, true), &exact));
    }
    (worst_translation, worst_rotation, times.len())
}

/// The fewest LINEAR keys among `result`'s samples (greedy) with which lerp
/// and slerp stay within `tolerance` of every sample: LINEAR's key count for
/// the same error.
fn linear_keys_for(result: &MotionResult, tolerance: f64) -> usize {
    let samples = &result.samples;
    let pose = |i: usize| {
        let r = samples[i].rotation;
        (
            UnitQuaternion::from_quaternion(Quaternion::new(r.w, r.x, r.y, r.z)),
            Vector3::from(samples[i].translation),
        )
    };
    let fits = |a: usize, b: usize| {
        let ((qa, pa), (qb, pb)) = (pose(a), pose(b));
        (a + 1..b).all(|k| {
            let s = (samples[k].time - samples[a].time) / (samples[b].time - samples[a].time);
            let (q, p) = pose(k);
            (pa.lerp(&pb, s) - p).norm() <= tolerance && qa.slerp(&qb, s).angle_to(&q) <= tolerance
        })
    };
    let (mut keys, mut key) = (1, 0);
    while key + 1 < samples.len() {
        let mut next = key + 1;
        while next + 1 < samples.len() && fits(key, next + 1) {
            next += 1;
        }
        keys += 1;
        key = next;
    }
    keys
}

#[test]
fn cubicspline_curves_from_the_buffer_keep_within_the_tolerance_on_far_fewer_keys() {
    let tolerance = 1e-4;
    for (name, example) in [("fig1-e2", FIG1_E2), ("fig2-e2", FIG2_E2)] {
        let (job, result) = solve(&cubic_job(example, 1001, tolerance));
        let document = Document::new(export(&job, &result));
        let offset = document.json["asset"]["extras"]["time_offset"]
            .as_f64()
            .expect("time_offset");
        let (translation, rotation, keys) = cubic_deviation(&document, &result, offset);
        let linear = linear_keys_for(&result, tolerance);
        println!(
            "{name}: 1001 samples; CUBICSPLINE {keys} keys, deviation {translation:.2e} \
             (length), {rotation:.2e} rad; LINEAR needs {linear} keys for {tolerance:e}"
        );
        // The trace's acos resolves angles to ~1e-8 near 1e-4: a margin for it.
        assert!(
            translation <= tolerance,
            "{name}: translation {translation}"
        );
        assert!(rotation <= tolerance * 1.001, "{name}: rotation {rotation}");
        assert!(
            keys >= 2 && keys * 10 <= linear,
            "{name}: {keys} keys, LINEAR {linear}"
        );
        assert!(keys * 10 <= result.samples.len(), "{name}: {keys} keys");
    }
}

#[test]
fn cubicspline_keys_hold_the_exact_poses_and_derivatives_in_one_hemisphere() {
    let (job, result) = solve(&cubic_job(FIG1_E2, 401, 1e-4));
    let document = Document::new(export(&job, &result));
    let (times, translations, rotations) = document.frames();
    let offset = document.json["asset"]["extras"]["time_offset"]
        .as_f64()
        .unwrap();
    let keys = times.len();
    assert!(keys >= 2);
    // The first in-tangent and the last out-tangent, which no curve uses, are zero.
    for unused in [0, 3 * keys - 1] {
        assert!(translations[unused].iter().all(|&c| c == 0.0));
        assert!(rotations[unused].iter().all(|&c| c == 0.0));
    }
    let f = |v: &[f32]| v.iter().map(|&c| f64::from(c)).collect::<Vec<_>>();
    for k in 0..keys {
        let time = f64::from(times[k]) + offset;
        let sample = result
            .samples
            .iter()
            .find(|s| close(s.time, time, 1.0))
            .unwrap_or_else(|| panic!("key {k} at {time} is a sample time"));
        // The value: the sample's pose (glTF frame: (x, y, z) -> (x, z, -y)).
        let [x, y, z] = sample.translation;
        let value = f(&translations[3 * k + 1]);
        for (a, b) in value.iter().zip([x, z, -y]) {
            assert!(close(*a, b, b.abs()), "key {k} translation");
        }
        let q = f(&rotations[3 * k + 1]);
        let norm: f64 = q.iter().map(|c| c * c).sum::<f64>().sqrt();
        assert!((norm - 1.0).abs() < 1e-6, "key {k}: a unit quaternion");
        if k > 0 {
            let previous = f(&rotations[3 * k - 2]);
            let dot: f64 = previous.iter().zip(&q).map(|(a, b)| a * b).sum();
            assert!(
                dot > 0.0,
                "keys {} and {k} in one hemisphere: {dot} {previous:?} {q:?}",
                k - 1
            );
        }
        let r = sample.rotation;
        assert!(
            angle(
                &rotation_matrix(&q, true),
                &rotation_matrix(&[r.x, r.y, r.z, r.w], false)
            ) < 1e-6
        );
        // The tangents: the velocity, and q' = 1/2 (0, w) q in x, y, z, w
        // order, both in glTF's frame; in and out alike where both are used.
        let [vx, vy, vz] = sample.velocity;
        let [wx, wy, wz] = sample.angular_velocity;
        let (wx, wy, wz) = (wx, wz, -wy);
        let [qx, qy, qz, qw] = [q[0], q[1], q[2], q[3]];
        let rate = [
            0.5 * (wx * qw + wy * qz - wz * qy),
            0.5 * (wy * qw + wz * qx - wx * qz),
            0.5 * (wz * qw + wx * qy - wy * qx),
            0.5 * (-wx * qx - wy * qy - wz * qz),
        ];
        let mut tangents = Vec::new();
        if k > 0 {
            tangents.push(3 * k);
        }
        if k + 1 < keys {
            tangents.push(3 * k + 2);
        }
        for t in tangents {
            for (a, b) in f(&translations[t]).iter().zip([vx, vz, -vy]) {
                assert!(close(*a, b, b.abs()), "key {k} velocity");
            }
            for (a, b) in f(&rotations[t]).iter().zip(rate) {
                assert!(close(*a, b, b.abs()), "key {k} quaternion rate");
            }
        }
    }
}

#[test]
fn cubicspline_needs_two_keys_so_a_single_sample_is_written_linear() {
    let mut job = cubic_job(FIG1_E2, 2, 1e-4);
    job["samples"] = json!({"times": [1.5]});
    let (job, result) = solve(&job);
    let document = Document::new(export(&job, &result));
    assert_eq!(document.interpolation(), "LINEAR");
    assert_eq!(document.frames().0.len(), 1);
}

#[test]
fn the_cubicspline_options_are_checked_at_their_pointers() {
    for (gltf, pointer) in [
        (
            json!({"interpolation": "cubicspline", "tolerance": 0}),
            "/output/gltf/tolerance",
        ),
        (
            json!({"interpolation": "cubicspline", "tolerance": -1e-3}),
            "/output/gltf/tolerance",
        ),
        (json!({"tolerance": "small"}), "/output/gltf/tolerance"),
        (
            json!({"interpolation": "bezier"}),
            "/output/gltf/interpolation",
        ),
    ] {
        let mut job = gripper_job();
        job["output"]["gltf"] = gltf.clone();
        let problem = refusal(job);
        assert_eq!(problem.errors.len(), 1, "{gltf}: {:?}", problem.errors);
        assert_eq!(problem.errors[0].pointer, pointer, "{gltf}");
    }
    // null is absence: the defaults.
    let mut job = gripper_job();
    job["output"]["gltf"] = json!({"interpolation": null, "tolerance": null});
    let (job, result) = solve(&job);
    assert_eq!(
        Document::new(export(&job, &result)).interpolation(),
        "LINEAR"
    );
}
