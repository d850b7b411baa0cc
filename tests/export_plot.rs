//! The SVG picture read as XML: one polyline per drawn body pose and path
//! (told apart by their colours), the key positions as circles (filled or
//! hollow), arrowheads as polygons, the legend's names, the keys' time labels
//! and the energies in the caption.

mod common;

use motion_design::export::plot::{self, PlotOptions, colors};
use motion_design::schema::{Limits, MotionResult, ValidJob, parse_job};
use serde_json::{Value, json};

/// The job of issue 2 (mixed rotation forms, one approximated key, tension).
fn open_job() -> Value {
    common::example()
}

fn closed_job() -> Value {
    json!({
        "body": {"points": [[0.6, 0, 0], [-0.6, 0, 0], [0, 0.25, 0], [0, 0, 0.9]], "weights": [1, 1, 1, 2]},
        "keys": [
            {"time": 0, "rotation": {"w": 1, "x": 0, "y": 0, "z": 0}, "translation": [0, 0, 0]},
            {"time": 1, "rotation": {"axis": [0, 0, 1], "angle": 1.2}, "translation": [3, 1, 0.5]},
            {"time": 2, "rotation": {"axis": [1, 1, 0], "angle": 0.9}, "translation": [4, 4, 1.5]},
            {"time": 3, "rotation": {"axis": [0, 1, 1], "angle": -1.0}, "translation": [1, 5, 1]},
            {"time": 4, "rotation": {"axis": [1, 0, 0], "angle": 0.6}, "translation": [-1, 2, 0.5]}
        ],
        "closed": true,
        "period": 5,
        "samples": {"rate": 30},
        "output": {"plot_point": 3}
    })
}

fn solve(job: &Value) -> (ValidJob, MotionResult) {
    let job = parse_job(job.to_string().as_bytes(), &Limits::default()).expect("a valid job");
    let result = job.run(None, None, None).expect("a solved job");
    (job, result)
}

fn hex(color: [u8; 3]) -> String {
    format!("#{:02X}{:02X}{:02X}", color[0], color[1], color[2])
}

/// A circle of the picture, in declared pixels.
struct CircleMark {
    fill: String,
    stroke: String,
    centre: (f64, f64),
    radius: f64,
}

/// The picture's elements, as an XML reader sees them; coordinates in the
/// picture's declared pixels (the view box's units scaled to `width`).
struct Picture {
    polylines: Vec<(String, usize)>,
    /// Every polyline's vertices, by stroke colour.
    vertices: Vec<(String, Vec<(f64, f64)>)>,
    circles: Vec<String>,
    marks: Vec<CircleMark>,
    /// Filled polygons: fill colour and vertices.
    polygons: Vec<(String, Vec<(f64, f64)>)>,
    texts: Vec<String>,
    /// View-box units per declared pixel.
    resolution: f64,
}

fn numbers(text: &str) -> Vec<f64> {
    text.split([' ', ','])
        .filter(|t| !t.is_empty())
        .map(|t| t.parse().expect("a number"))
        .collect()
}

impl Picture {
    fn parse(svg: &str) -> Picture {
        let document = roxmltree::Document::parse(svg).expect("well-formed XML");
        let root = document.root_element();
        assert_eq!(root.tag_name().name(), "svg");
        let width: f64 = root
            .attribute("width")
            .expect("width")
            .parse()
            .expect("a number");
        let view_box = numbers(root.attribute("viewBox").expect("a view box"));
        let resolution = view_box[2] / width;
        let pair = |values: Vec<f64>| -> Vec<(f64, f64)> {
            values
                .chunks_exact(2)
                .map(|p| (p[0] / resolution, p[1] / resolution))
                .collect()
        };
        let mut picture = Picture {
            polylines: Vec::new(),
            vertices: Vec::new(),
            circles: Vec::new(),
            marks: Vec::new(),
            polygons: Vec::new(),
            texts: Vec::new(),
            resolution,
        };
        let upper =
            |node: &roxmltree::Node, name| node.attribute(name).unwrap_or("").to_uppercase();
        for node in document.descendants().filter(|n| n.is_element()) {
            match node.tag_name().name() {
                "polyline" => {
                    let points = node.attribute("points").unwrap_or("");
                    picture
                        .polylines
                        .push((upper(&node, "stroke"), points.split_whitespace().count()));
                    picture
                        .vertices
                        .push((upper(&node, "stroke"), pair(numbers(points))));
                }
                "polygon" => picture.polygons.push((
                    upper(&node, "fill"),
                    pair(numbers(node.attribute("points").unwrap_or(""))),
                )),
                "circle" => {
                    picture.circles.push(upper(&node, "fill"));
                    let at = |name| -> f64 {
                        node.attribute(name)
                            .expect("circle geometry")
                            .parse()
                            .expect("a number")
                    };
                    picture.marks.push(CircleMark {
                        fill: upper(&node, "fill"),
                        stroke: upper(&node, "stroke"),
                        centre: (at("cx") / resolution, at("cy") / resolution),
                        radius: at("r") / resolution,
                    });
                }
                "text" => picture
                    .texts
                    .push(node.text().unwrap_or("").trim().to_string()),
                _ => {}
            }
        }
        picture
    }

    /// Polylines of a series' colour (one of them is its legend sample).
    fn lines(&self, color: [u8; 3]) -> Vec<usize> {
        self.polylines
            .iter()
            .filter(|(stroke, _)| *stroke == hex(color))
            .map(|(_, points)| *points)
            .collect()
    }

    fn circles(&self, color: [u8; 3]) -> usize {
        self.circles
            .iter()
            .filter(|fill| **fill == hex(color))
            .count()
    }

    fn has_text(&self, needle: &str) -> bool {
        self.texts.iter().any(|t| t.contains(needle))
    }

    /// The number after `name = ` in the caption.
    fn caption_value(&self, name: &str) -> f64 {
        let marker = format!("{name} = ");
        let text = self
            .texts
            .iter()
            .find(|t| t.contains(&marker))
            .unwrap_or_else(|| panic!("a caption with {marker}"));
        let rest = &text[text.find(&marker).expect("marker") + marker.len()..];
        let number: String = rest
            .chars()
            .take_while(|c| c.is_ascii_digit() || matches!(c, '.' | '-' | 'e' | '+'))
            .collect();
        number
            .parse()
            .unwrap_or_else(|_| panic!("a number after {marker}: {rest}"))
    }
}

fn assert_relative(actual: f64, expected: f64, what: &str) {
    assert!(
        (actual - expected).abs() <= 1e-4 * expected.abs().max(1e-12),
        "{what}: caption {actual} vs result {expected}"
    );
}

#[test]
fn an_open_motion_draws_every_key_pose_poses_between_the_paths_and_the_natural_spline() {
    let (job, result) = solve(&open_job());
    let svg = plot::svg(&job, &result).expect("a picture");
    let picture = Picture::parse(&svg);

    // One polyline per pose or path, plus one legend sample per series; the
    // third key is approximated, drawn as a target.
    let keys = 3;
    assert_eq!(picture.lines(colors::KEY_POSE).len(), 2 + 1);
    assert_eq!(picture.lines(colors::KEY_TARGET).len(), 1 + 1);
    let between = PlotOptions::default().poses_between_keys * (keys - 1);
    assert_eq!(picture.lines(colors::BETWEEN_POSE).len(), between + 1);
    // The star wireframe: barycenter and point, for each of the 4 points.
    assert!(picture.lines(colors::KEY_POSE)[..2].iter().all(|&n| n == 8));
    assert_eq!(picture.lines(colors::KEY_TARGET)[0], 8);
    let barycenter = picture.lines(colors::BARYCENTER_PATH);
    assert_eq!(barycenter.len(), 2);
    assert_eq!(barycenter[0], result.samples.len(), "through every sample");
    let feature = picture.lines(colors::FEATURE_PATH);
    assert_eq!(feature.len(), 2);
    assert_eq!(feature[0], result.samples.len());
    assert_eq!(picture.lines(colors::SPLINE).len(), 2);
    assert_eq!(
        picture.circles(colors::FEATURE_PATH),
        2 + 1 + 2,
        "interpolated key positions, where the point passes at the approximated key, and their \
         legend samples"
    );

    for name in [
        "body at the key poses",
        "body between keys",
        "barycenter path",
        "path of feature point 0",
        "natural cubic spline through point 0's key positions",
    ] {
        assert!(picture.has_text(name), "the legend names {name}");
    }
    assert!(picture.has_text("Open motion through 3 key poses"));
    for axis in ["x", "y", "z"] {
        assert!(
            picture.texts.iter().any(|t| t == axis),
            "axis {axis} is named"
        );
    }

    let energy = result.energy;
    assert_relative(picture.caption_value("E1"), energy.e1, "E1");
    assert_relative(picture.caption_value("E2"), energy.e2, "E2");
    assert_relative(picture.caption_value("fit"), energy.fit, "fit");
    assert!(picture.has_text("objective (E2 + 0.05 E1 + fit) = "));
    let objective_text = picture
        .texts
        .iter()
        .find(|t| t.contains("objective"))
        .expect("objective");
    let objective: f64 = objective_text
        .split("fit) = ")
        .nth(1)
        .and_then(|rest| rest.split(',').next())
        .and_then(|n| n.parse().ok())
        .expect("the objective's value");
    assert_relative(objective, energy.objective, "objective");
}

#[test]
fn a_closed_motion_uses_the_periodic_spline_and_the_jobs_plot_point() {
    let (job, result) = solve(&closed_job());
    assert_eq!(job.plot_point(), 3);
    let picture = Picture::parse(&plot::svg(&job, &result).expect("a picture"));
    let keys = 5;
    assert_eq!(picture.lines(colors::KEY_POSE).len(), keys + 1);
    // The closing interval from the last key back to the first has its poses too.
    let between = PlotOptions::default().poses_between_keys * keys;
    assert_eq!(picture.lines(colors::BETWEEN_POSE).len(), between + 1);
    assert!(picture.has_text("periodic cubic spline through point 3's key positions"));
    assert!(picture.has_text("path of feature point 3"));
    assert!(picture.has_text("Closed motion through 5 key poses"));
    assert_relative(picture.caption_value("E2"), result.energy.e2, "E2");
    assert!(
        !picture.has_text("fit"),
        "no fit term without approximated keys"
    );
}

#[test]
fn options_choose_the_point_and_the_poses_between_keys() {
    let (job, result) = solve(&open_job());
    let options = PlotOptions {
        feature_point: 2,
        poses_between_keys: 5,
        ..PlotOptions::default()
    };
    let picture = Picture::parse(&plot::svg_with(&job, &result, &options).expect("a picture"));
    assert_eq!(picture.lines(colors::BETWEEN_POSE).len(), 5 * 2 + 1);
    assert!(picture.has_text("path of feature point 2"));

    let missing = PlotOptions {
        feature_point: 4,
        ..PlotOptions::default()
    };
    let problem = plot::svg_with(&job, &result, &missing).expect_err("no point 4");
    assert_eq!(problem.status, 422);
    assert_eq!(problem.errors[0].pointer, "/output/plot_point");
}

#[test]
fn sparse_samples_give_only_the_poses_there_are() {
    let mut job = open_job();
    // Interval (0, 1) holds one sample, (1, 2.5) none.
    job["samples"] = json!({"times": [2.5, 0.5, 0.0, 0.5, 1.0]});
    let (job, result) = solve(&job);
    let picture = Picture::parse(&plot::svg(&job, &result).expect("a picture"));
    assert_eq!(picture.lines(colors::BETWEEN_POSE).len(), 1 + 1);
    // Sorted, each time once: 0, 0.5, 1, 2.5.
    assert_eq!(picture.lines(colors::FEATURE_PATH)[0], 4);

    let mut none = open_job();
    none["samples"] = json!({"times": []});
    let (job, result) = solve(&none);
    let picture = Picture::parse(&plot::svg(&job, &result).expect("a picture"));
    assert!(
        picture.lines(colors::FEATURE_PATH).is_empty(),
        "no path without samples"
    );
    assert_eq!(picture.lines(colors::KEY_POSE).len(), 2 + 1);
    assert_eq!(picture.lines(colors::KEY_TARGET).len(), 1 + 1);
    assert!(
        picture.polygons.iter().all(|(fill, _)| *fill == "#000000"),
        "no arrowheads"
    );
    assert!(
        picture.marks.iter().all(|m| m.radius > 3.0),
        "no dot where the point passes: there is no sample to say"
    );
}

#[test]
fn a_job_refuses_a_plot_point_its_body_does_not_have() {
    let mut job = open_job();
    job["output"] = json!({"plot_point": 4});
    let problem = parse_job(job.to_string().as_bytes(), &Limits::default()).expect_err("refused");
    assert_eq!(problem.errors.len(), 1);
    assert_eq!(problem.errors[0].pointer, "/output/plot_point");
    // A mass distribution has six equivalent points.
    let mut moments = open_job();
    moments["body"] = json!({"mass": 2, "barycenter": [0, 0, 0], "second_moment": [[1, 0, 0], [0, 1, 0], [0, 0, 0]]});
    moments["output"] = json!({"plot_point": 5});
    assert!(parse_job(moments.to_string().as_bytes(), &Limits::default()).is_ok());
    moments["output"] = json!({"plot_point": 6});
    assert!(parse_job(moments.to_string().as_bytes(), &Limits::default()).is_err());
}

#[test]
fn extreme_scales_still_draw_well_formed_pictures_with_their_own_numbers() {
    for scale in [1e-30, 1e30] {
        let mut job = open_job();
        let scaled = |v: &Value| -> Value {
            json!(
                v.as_array()
                    .expect("a vector")
                    .iter()
                    .map(|c| c.as_f64().expect("number") * scale)
                    .collect::<Vec<_>>()
            )
        };
        job["body"]["points"] = json!(
            job["body"]["points"]
                .as_array()
                .expect("points")
                .iter()
                .map(scaled)
                .collect::<Vec<_>>()
        );
        for key in job["keys"].as_array_mut().expect("keys") {
            key["translation"] = scaled(&key["translation"]);
        }
        let (job, result) = solve(&job);
        let svg = plot::svg(&job, &result).expect("a picture");
        assert!(
            !svg.contains("NaN") && !svg.contains("inf"),
            "scale {scale}"
        );
        let picture = Picture::parse(&svg);
        assert_eq!(picture.lines(colors::KEY_POSE).len(), 3, "scale {scale}");
        assert_eq!(picture.lines(colors::KEY_TARGET).len(), 2, "scale {scale}");
        assert!(
            picture
                .texts
                .iter()
                .any(|t| t.contains("e-") || t.contains("e3")),
            "scale {scale}: tick labels in world units: {:?}",
            picture.texts
        );
    }
}

#[test]
fn caption_numbers_have_five_significant_digits() {
    assert_eq!(plot::number(12.637_21), "12.637");
    assert_eq!(plot::number(661.492_93), "661.49");
    assert_eq!(plot::number(2.0), "2");
    assert_eq!(plot::number(0.05), "0.05");
    assert_eq!(plot::number(1.234_567e-7), "1.2346e-7");
    assert_eq!(plot::number(0.0), "0");
}

#[test]
fn hundreds_of_keys_draw_every_nth_body_and_a_bounded_spline() {
    let keys: Vec<Value> = (0..450)
        .map(|i| {
            let t = f64::from(i) * 0.1;
            json!({"time": t, "rotation": {"axis": [0, 0, 1], "angle": t.sin()}, "translation": [t.cos(), t.sin(), 0.1 * t]})
        })
        .collect();
    let job = json!({
        "body": {"points": [[1, 0, 0], [0, 1, 0], [0, 0, 0]]},
        "keys": keys,
        "discretization": {"steps_per_interval": 2},
        "samples": {"count": 1000}
    });
    let (job, result) = solve(&job);
    let picture = Picture::parse(&plot::svg(&job, &result).expect("a picture"));
    // 450 keys, at most 200 drawn: every 3rd.
    assert_eq!(picture.lines(colors::KEY_POSE).len(), 150 + 1);
    assert!(picture.lines(colors::BETWEEN_POSE).is_empty());
    assert_eq!(picture.circles(colors::FEATURE_PATH), 150 + 1);
    let spline = picture.lines(colors::SPLINE);
    assert!(spline[0] <= 20_000 + 1 && spline[0] > 449, "{}", spline[0]);
    assert!(picture.has_text("the body at one key pose in 3"));
    // 150 keys drawn, at most 40 labelled: every 4th drawn key.
    let labels = picture
        .texts
        .iter()
        .filter(|t| t.starts_with("t = "))
        .count();
    assert_eq!(labels, 38);
    // Drawn: keys 0, 3, 6, ... (every 0.3); labelled: drawn 0, 4, 8, ...
    let labelled = |label: &str| picture.texts.iter().any(|t| t == label);
    assert!(labelled("t = 0") && labelled("t = 1.2") && labelled("t = 2.4"));
    assert!(!labelled("t = 0.3"), "drawn but not labelled");
}

/// The polyline vertices of `color` with the most points (the path itself,
/// not its legend sample).
fn path_of(picture: &Picture, color: [u8; 3]) -> Vec<(f64, f64)> {
    picture
        .vertices
        .iter()
        .filter(|(stroke, _)| *stroke == hex(color))
        .map(|(_, points)| points.clone())
        .max_by_key(Vec::len)
        .expect("a path")
}

fn distance(a: (f64, f64), b: (f64, f64)) -> f64 {
    (a.0 - b.0).hypot(a.1 - b.1)
}

#[test]
fn key_poses_carry_their_times_and_approximated_keys_are_hollow_targets_apart_from_the_path() {
    let (job, result) = solve(&open_job());
    let picture = Picture::parse(&plot::svg(&job, &result).expect("a picture"));
    for time in ["0", "1", "2.5"] {
        assert!(
            picture.texts.iter().any(|t| *t == format!("t = {time}")),
            "key at {time} is labelled: {:?}",
            picture.texts
        );
    }
    let red = hex(colors::FEATURE_PATH);
    let hollow: Vec<&CircleMark> = picture
        .marks
        .iter()
        .filter(|m| m.fill == "NONE" && m.stroke == red)
        .collect();
    assert_eq!(
        hollow.len(),
        1 + 1,
        "the approximated key's target and its legend sample"
    );
    let filled: Vec<&CircleMark> = picture.marks.iter().filter(|m| m.fill == red).collect();
    // The key at 2.5 is approximated; a sample is at 2.5, so the point's
    // actual position there is a vertex of its drawn path.
    let path = path_of(&picture, colors::FEATURE_PATH);
    let last = *path.last().expect("a vertex");
    let passes: Vec<_> = filled
        .iter()
        .filter(|m| m.radius < 3.0 && distance(m.centre, last) < 0.05)
        .collect();
    assert_eq!(passes.len(), 1, "a dot where the point passes at t = 2.5");
    let target = hollow
        .iter()
        .map(|m| m.centre)
        .min_by(|a, b| distance(*a, last).total_cmp(&distance(*b, last)))
        .expect("a target");
    assert!(
        distance(target, last) > 1.0,
        "the target is drawn where the key puts the point, apart from the path's end"
    );
    assert!(picture.has_text("point 0 at approximated keys (targets)"));
    assert!(picture.has_text("approximated key poses (targets)"));

    // Without approximated keys, no hollow marks.
    let (job, result) = solve(&closed_job());
    let picture = Picture::parse(&plot::svg(&job, &result).expect("a picture"));
    assert!(!picture.marks.iter().any(|m| m.fill == "NONE"));
    assert!(picture.lines(colors::KEY_TARGET).is_empty());
}

/// An arrowhead's tip (its sharpest corner, the one farthest from the
/// other two's midpoint) and its axis from that midpoint to the tip.
fn arrow_axis(head: &[(f64, f64)]) -> ((f64, f64), (f64, f64)) {
    assert_eq!(head.len(), 3, "a triangle");
    let base_of = |i: usize| {
        let (a, b) = (head[(i + 1) % 3], head[(i + 2) % 3]);
        ((a.0 + b.0) / 2.0, (a.1 + b.1) / 2.0)
    };
    let tip = (0..3)
        .max_by(|&i, &j| distance(head[i], base_of(i)).total_cmp(&distance(head[j], base_of(j))))
        .expect("three corners");
    let base = base_of(tip);
    (head[tip], (head[tip].0 - base.0, head[tip].1 - base.1))
}

#[test]
fn arrowheads_on_the_paths_point_the_way_the_body_moves() {
    for (job, intervals) in [(open_job(), 2), (closed_job(), 5)] {
        let (job, result) = solve(&job);
        let picture = Picture::parse(&plot::svg(&job, &result).expect("a picture"));
        for color in [colors::FEATURE_PATH, colors::BARYCENTER_PATH] {
            let heads: Vec<_> = picture
                .polygons
                .iter()
                .filter(|(fill, _)| *fill == hex(color))
                .map(|(_, points)| points.clone())
                .collect();
            assert_eq!(heads.len(), intervals, "one arrowhead per key interval");
            // The path's vertices are the samples in time order.
            let path = path_of(&picture, color);
            for head in &heads {
                let (tip, axis) = arrow_axis(head);
                let k = (1..path.len() - 1)
                    .min_by(|&i, &j| distance(path[i], tip).total_cmp(&distance(path[j], tip)))
                    .expect("an inner vertex");
                assert!(
                    distance(path[k], tip) < 12.0,
                    "the arrowhead sits on its path"
                );
                let forward = (path[k + 1].0 - path[k - 1].0, path[k + 1].1 - path[k - 1].1);
                let cos = (axis.0 * forward.0 + axis.1 * forward.1)
                    / (axis.0.hypot(axis.1) * forward.0.hypot(forward.1));
                assert!(
                    cos > 0.9,
                    "the arrowhead points along the motion: cos {cos}"
                );
            }
        }
        assert!(picture.has_text("arrows point the way it moves"));
    }
}

#[test]
fn path_coordinates_are_finer_than_whole_pixels() {
    let (job, result) = solve(&closed_job());
    let picture = Picture::parse(&plot::svg(&job, &result).expect("a picture"));
    assert!(
        picture.resolution >= 16.0,
        "{} units per pixel",
        picture.resolution
    );
    let path = path_of(&picture, colors::FEATURE_PATH);
    let mut fractions: Vec<u64> = path
        .iter()
        .flat_map(|&(x, y)| [x, y])
        .map(|c| ((c - c.floor()) * 1024.0).round() as u64)
        .collect();
    fractions.sort_unstable();
    fractions.dedup();
    assert!(
        fractions.len() >= 16,
        "the path's coordinates take {} distinct fractions of a pixel, not whole or half pixels",
        fractions.len()
    );
}

#[test]
fn a_dense_stream_draws_its_raw_keys_as_dots_around_the_smoothed_path() {
    // 1000 poses of a helix with a deterministic jitter, fitted on 101 nodes.
    let mut text = String::from("# timestamp tx ty tz qx qy qz qw\n");
    let mut state = 12345u64;
    let mut jitter = || {
        state = state.wrapping_mul(6364136223846793005).wrapping_add(1);
        ((state >> 11) as f64 / (1u64 << 53) as f64 - 0.5) * 0.02
    };
    for i in 0..1000 {
        let t = f64::from(i) / 100.0;
        let (x, y, z) = (
            (0.5 * t).cos() + jitter(),
            (0.5 * t).sin() + jitter(),
            0.1 * t + jitter(),
        );
        text.push_str(&format!("{t:.2} {x} {y} {z} 0 0 0 1\n"));
    }
    let job = json!({
        "body": {"points": [[0.1, 0, 0], [-0.1, 0, 0], [0, 0.1, 0]]},
        "key_stream": {"format": "tum", "text": text, "weight": 1000},
        "discretization": {"max_step": 0.1},
        "samples": {"count": 2000}
    });
    let (job, result) = solve(&job);
    assert_eq!(result.discretization.nodes, 101);
    let picture = Picture::parse(&plot::svg(&job, &result).expect("a picture"));
    let brown = hex(colors::KEY_TARGET);
    let dots: Vec<&CircleMark> = picture.marks.iter().filter(|m| m.fill == brown).collect();
    assert_eq!(dots.len(), 1000 + 1, "one dot a key and the legend's");
    assert!(picture.has_text("point 0 at the stream's keys"));
    // The dots scatter about the drawn path of the same point: near it on
    // the whole (the jitter is 1 % of the helix's radius), not on it.
    let path = path_of(&picture, colors::FEATURE_PATH);
    let mut gaps: Vec<f64> = dots
        .iter()
        .map(|d| {
            path.iter()
                .map(|p| distance(d.centre, *p))
                .fold(f64::INFINITY, f64::min)
        })
        .collect();
    gaps.sort_by(f64::total_cmp);
    let median = gaps[gaps.len() / 2];
    assert!(median > 0.05 && median < 5.0, "median gap {median} px");
}
