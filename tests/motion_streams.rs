//! Dense noisy pose streams (issue 10, part 2): a known smooth motion,
//! sampled at 100 Hz, with Gaussian noise (and outliers), given as a TUM
//! `key_stream`, is smoothed by the solver; the errors are measured against
//! the true motion, not against anything the solver computes.

use std::io::Write;
use std::process::{Command, Stdio};

use motion_design::schema::{Limits, MotionResult, QuaternionOut, parse_job};
use nalgebra::{UnitQuaternion, Vector3};
use serde_json::{Value, json};

const BINARY: &str = env!("CARGO_BIN_EXE_motion-design");

/// The stream's rate and length: 400 keys.
const RATE: f64 = 100.0;
const COUNT: usize = 400;

/// The true motion: an analytic path of the body frame's origin and the
/// rotation `exp(t w0 + sin(t) w1)`.
fn truth(t: f64) -> (Vector3<f64>, UnitQuaternion<f64>) {
    let p = Vector3::new(t.sin(), 0.3 * t * t, 0.5 * (2.0 * t).cos());
    let w0 = Vector3::new(0.3, 0.1, 0.5);
    let w1 = Vector3::new(0.2, -0.4, 0.1);
    (p, UnitQuaternion::from_scaled_axis(w0 * t + w1 * t.sin()))
}

/// A deterministic generator (splitmix64) with Gaussian draws (Box-Muller).
struct Rng(u64);

impl Rng {
    fn uniform(&mut self) -> f64 {
        self.0 = self.0.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        z ^= z >> 31;
        // In (0, 1]: the logarithm below stays finite.
        ((z >> 11) as f64 + 1.0) / (1u64 << 53) as f64
    }

    fn gaussian(&mut self) -> f64 {
        let (u, v) = (self.uniform(), self.uniform());
        (-2.0 * u.ln()).sqrt() * (std::f64::consts::TAU * v).cos()
    }

    fn gaussian3(&mut self, sigma: f64) -> Vector3<f64> {
        Vector3::new(self.gaussian(), self.gaussian(), self.gaussian()) * sigma
    }
}

/// Noise of the positions (length units) and of the rotations (radians,
/// per axis).
const POSITION_NOISE: f64 = 0.01;
const ROTATION_NOISE: f64 = 0.01;

/// The noisy stream: every pose perturbed, and the keys at `outliers`
/// moved far (a marker swap: 0.5 length units and half a radian).
fn stream(seed: u64, outliers: &[usize]) -> Vec<(f64, Vector3<f64>, UnitQuaternion<f64>)> {
    let mut rng = Rng(seed);
    (0..COUNT)
        .map(|i| {
            let t = i as f64 / RATE;
            let (p, r) = truth(t);
            let mut p = p + rng.gaussian3(POSITION_NOISE);
            let mut r = UnitQuaternion::from_scaled_axis(rng.gaussian3(ROTATION_NOISE)) * r;
            if outliers.contains(&i) {
                p += Vector3::new(0.5, -0.3, 0.2);
                r = UnitQuaternion::from_scaled_axis(Vector3::new(0.0, 0.5, 0.0)) * r;
            }
            (t, p, r)
        })
        .collect()
}

/// The stream as TUM text (`timestamp tx ty tz qx qy qz qw`), with a header
/// comment and a blank line as real files have.
fn tum(poses: &[(f64, Vector3<f64>, UnitQuaternion<f64>)]) -> String {
    let mut text = String::from("# timestamp tx ty tz qx qy qz qw\n\n");
    for (t, p, r) in poses {
        let q = r.quaternion();
        text.push_str(&format!(
            "{t:.4} {:.9} {:.9} {:.9} {:.12} {:.12} {:.12} {:.12}\n",
            p.x, p.y, p.z, q.i, q.j, q.k, q.w
        ));
    }
    text
}

/// The weight of every stream key: with E2 and the gripper-sized body, it
/// balances the noise against the motion's curvature at this rate.
const WEIGHT: f64 = 1e4;

fn job(text: &str, fit: Option<Value>) -> Value {
    let mut job = json!({
        "body": {"points": [[0.3, 0, 0], [-0.3, 0, 0], [0, 0.2, 0], [0, 0, 0.25]]},
        "key_stream": {"format": "tum", "text": text, "weight": WEIGHT},
        "energy": {"e2": 1},
        "discretization": {"steps_per_interval": 1},
        "samples": {"count": 2},
        "output": {"nodes": true}
    });
    if let Some(fit) = fit {
        job["fit"] = fit;
    }
    job
}

fn solve(job: &Value) -> MotionResult {
    let job = parse_job(job.to_string().as_bytes(), &Limits::default()).expect("a valid job");
    job.run(None, None, None).expect("solved")
}

/// RMS position and rotation (radians) errors of poses at the stream's
/// times against the true motion.
fn errors(poses: impl Iterator<Item = (f64, Vector3<f64>, UnitQuaternion<f64>)>) -> (f64, f64) {
    let (mut position, mut rotation, mut n) = (0.0, 0.0, 0.0);
    for (t, p, r) in poses {
        let (tp, tr) = truth(t);
        position += (p - tp).norm_squared();
        rotation += r.angle_to(&tr).powi(2);
        n += 1.0;
    }
    ((position / n).sqrt(), (rotation / n).sqrt())
}

fn raw_errors(poses: &[(f64, Vector3<f64>, UnitQuaternion<f64>)]) -> (f64, f64) {
    errors(poses.iter().copied())
}

fn solved_errors(result: &MotionResult) -> (f64, f64) {
    let nodes = result.nodes.as_ref().expect("nodes asked for");
    assert_eq!(
        nodes.len(),
        COUNT,
        "one node a key at one step per interval"
    );
    errors(nodes.iter().map(|n| {
        let q = n.rotation;
        (
            n.time,
            Vector3::from(n.translation),
            UnitQuaternion::new_normalize(nalgebra::Quaternion::new(q.w, q.x, q.y, q.z)),
        )
    }))
}

#[test]
fn a_noisy_stream_is_smoothed_three_times_closer_to_the_true_motion() {
    let poses = stream(7, &[]);
    let (raw_p, raw_r) = raw_errors(&poses);
    let result = solve(&job(&tum(&poses), None));
    assert!(result.convergence.converged, "{:?}", result.convergence);
    assert!(result.fit.is_none(), "least squares reports no robust fit");
    assert_eq!(result.keys.len(), COUNT);
    let (p, r) = solved_errors(&result);
    eprintln!("raw {raw_p:e} {raw_r:e}, smoothed {p:e} {r:e}");
    assert!(p * 3.0 <= raw_p, "position: raw {raw_p:e}, smoothed {p:e}");
    assert!(r * 3.0 <= raw_r, "rotation: raw {raw_r:e}, smoothed {r:e}");
}

/// 1% outliers, spread over the stream (not at its ends).
fn planted() -> Vec<usize> {
    vec![37, 121, 205, 288]
}

#[test]
fn with_outliers_the_huber_loss_keeps_the_smoothing_and_least_squares_does_not() {
    let outliers = planted();
    let poses = stream(11, &outliers);
    // The raw stream's error without its outliers: what the noise alone is.
    let clean: Vec<_> = poses
        .iter()
        .enumerate()
        .filter(|(i, _)| !outliers.contains(i))
        .map(|(_, p)| *p)
        .collect();
    let (raw_p, raw_r) = raw_errors(&clean);
    let text = tum(&poses);

    // The scale: about three times a key's typical deviation from the
    // noise (the RMS feature-point distance of a noisy pose).
    let huber = solve(&job(&text, Some(json!({"loss": "huber", "scale": 0.05}))));
    let (p, r) = solved_errors(&huber);
    eprintln!("raw (clean) {raw_p:e} {raw_r:e}, huber {p:e} {r:e}");
    assert!(p * 3.0 <= raw_p, "position: raw {raw_p:e}, huber {p:e}");
    assert!(r * 3.0 <= raw_r, "rotation: raw {raw_r:e}, huber {r:e}");
    let fit = huber.fit.expect("the huber loss reports its fit");
    assert!(fit.settled, "{fit:?}");
    assert!(fit.rounds > 1 && fit.rounds <= 20, "{fit:?}");
    // The planted ones, and at most a few noisy keys beyond the scale.
    assert!(
        (outliers.len()..=outliers.len() + 4).contains(&fit.outliers),
        "{fit:?}"
    );
    for &i in &outliers {
        assert!(
            huber.keys[i].deviation > 0.05,
            "key {i}: {:?}",
            huber.keys[i]
        );
    }
    // The reported objective is the Huber one: `rho m h(d)` summed over the
    // keys (m = 4, the points' total weight), plus the smoothness.
    let m = 4.0;
    let h = |d: f64| {
        if d <= 0.05 {
            d * d
        } else {
            0.05 * (2.0 * d - 0.05)
        }
    };
    let fit_term: f64 = huber.keys.iter().map(|k| WEIGHT * m * h(k.deviation)).sum();
    let e = &huber.energy;
    assert!(
        (e.fit - fit_term).abs() <= 1e-9 * fit_term,
        "{} {fit_term}",
        e.fit
    );
    assert!((e.objective - (e.e2 + e.fit)).abs() <= 1e-9 * e.objective);

    // Least squares on the same stream is dragged by the outliers.
    let squares = solve(&job(&text, None));
    let (lp, lr) = solved_errors(&squares);
    eprintln!("least squares {lp:e} {lr:e}");
    assert!(lp > 2.0 * p, "position: least squares {lp:e}, huber {p:e}");
    assert!(lr > 2.0 * r, "rotation: least squares {lr:e}, huber {r:e}");
    // And its fit, the least-squares sum, is above the Huber objective's.
    assert!(squares.energy.fit > e.fit);
}

#[test]
fn a_time_limit_before_any_round_still_answers_with_the_huber_fit() {
    let poses = stream(13, &planted());
    let mut job = job(&tum(&poses), Some(json!({"loss": "huber", "scale": 0.05})));
    job["solver"] = json!({"time_limit_ms": 1e-3});
    let result = solve(&job);
    assert!(!result.convergence.converged);
    let fit = result.fit.expect("reported even when stopped");
    assert!(!fit.settled);
    // (A microsecond: stopped before the first round, or at the latest in
    // the second.)
    assert!(fit.rounds <= 1, "{fit:?}");
    assert!(result.energy.objective.is_finite());
    assert!(result.energy.fit > 0.0);
}

#[test]
fn a_cancel_during_the_second_round_answers_the_first() {
    use motion_design::motion::{Phase, Progress};
    use motion_design::schema::ReasonOut;
    use std::sync::atomic::{AtomicBool, Ordering};

    let poses = stream(23, &planted());
    let text = tum(&poses);
    let huber = job(&text, Some(json!({"loss": "huber", "scale": 0.05})));
    let valid = parse_job(huber.to_string().as_bytes(), &Limits::default()).unwrap();
    // The first round solves the job's grid, then the grid of twice its
    // steps for the estimate; the second round's setup is the job's grid
    // again: cancel there.
    let cancel = AtomicBool::new(false);
    let mut setups = 0;
    let mut progress = |p: &Progress| {
        if p.phase == Phase::Setup && p.nodes == COUNT {
            setups += 1;
            if setups == 2 {
                cancel.store(true, Ordering::Relaxed);
            }
        }
    };
    let stopped = valid.run(Some(&cancel), Some(&mut progress), None).unwrap();
    assert_eq!(stopped.convergence.reason, ReasonOut::Cancelled);
    let fit = stopped.fit.expect("reported");
    assert_eq!((fit.rounds, fit.settled), (1, false), "{fit:?}");
    // The first round is the least-squares motion, its energies the Huber
    // loss's.
    let squares = solve(&job(&text, None));
    let apart = stopped
        .nodes
        .as_ref()
        .unwrap()
        .iter()
        .zip(squares.nodes.as_ref().unwrap())
        .map(|(a, b)| (Vector3::from(a.translation) - Vector3::from(b.translation)).norm())
        .fold(0.0, f64::max);
    assert!(apart < 1e-12, "{apart:e}");
    assert!(stopped.energy.fit < squares.energy.fit);
    assert_eq!(stopped.energy.e2, squares.energy.e2);
}

#[test]
fn stream_keys_merge_with_interpolated_keys_with_twists() {
    let poses = stream(17, &[]);
    let text = tum(&poses[1..poses.len() - 1]);
    let (p0, r0) = truth(0.0);
    let end = (COUNT - 1) as f64 / RATE;
    let (p1, r1) = truth(end);
    let key = |t: f64, p: Vector3<f64>, r: UnitQuaternion<f64>| {
        let q = r.quaternion();
        json!({"time": t, "translation": [p.x, p.y, p.z],
               "rotation": {"w": q.w, "x": q.i, "y": q.j, "z": q.k}})
    };
    let mut job = job(&text, None);
    job["keys"] = json!([key(0.0, p0, r0), key(end, p1, r1)]);
    job["keys"][0]["velocity"] = json!([0, 0, 0]);
    job["keys"][0]["angular_velocity"] = json!([0, 0, 0]);
    job["discretization"] = json!({"steps_per_interval": 2});
    let result = solve(&job);
    assert_eq!(result.keys.len(), COUNT);
    // The interpolated ends are met exactly; the start at rest.
    assert!(result.keys[0].deviation < 1e-12);
    assert!(result.keys[COUNT - 1].deviation < 1e-12);
    assert!(result.keys[1].deviation > 0.0);
    let start = &result.samples[0];
    assert!(Vector3::from(start.velocity).norm() < 1e-9, "{start:?}");
}

#[test]
fn the_cli_reads_a_tum_file_into_the_job() {
    let poses = stream(19, &[]);
    let dir = std::env::temp_dir().join(format!("motion-streams-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let file = dir.join("stream.tum");
    std::fs::write(&file, tum(&poses)).unwrap();
    let mut document = job("", None);
    document.as_object_mut().unwrap().remove("key_stream");
    let run = |args: &[&str], document: &Value| {
        let mut child = Command::new(BINARY)
            .args(args)
            .stdin(Stdio::piped())
            .stdout(Stdio::piped())
            .stderr(Stdio::piped())
            .spawn()
            .unwrap();
        child
            .stdin
            .take()
            .unwrap()
            .write_all(document.to_string().as_bytes())
            .unwrap();
        child.wait_with_output().unwrap()
    };
    let path = file.to_str().unwrap();
    let weight = WEIGHT.to_string();
    let out = run(
        &[
            "solve",
            "--key-stream",
            path,
            "--stream-weight",
            &weight,
            "-",
        ],
        &document,
    );
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let cli: MotionResult = serde_json::from_slice(&out.stdout).unwrap();
    // The same as the job with the text inline.
    let inline = solve(&job(&tum(&poses), None));
    let (a, b) = (cli.nodes.unwrap(), inline.nodes.unwrap());
    assert_eq!(a.len(), b.len());
    let apart = a
        .iter()
        .zip(&b)
        .map(|(a, b)| {
            let d: Vector3<f64> = Vector3::from(a.translation) - Vector3::from(b.translation);
            d.norm()
        })
        .fold(0.0, f64::max);
    // (The same job; the solves may round differently, as on another machine.)
    assert!(apart < 1e-9, "{apart:e}");
    assert_eq!(cli.keys.len(), COUNT);

    // Without a weight anywhere: refused at the stream's weight.
    let out = run(&["solve", "--key-stream", path, "-"], &document);
    assert_eq!(out.status.code(), Some(2));
    let problem: Value = serde_json::from_slice(&out.stderr).unwrap();
    assert_eq!(problem["errors"][0]["pointer"], "/key_stream/weight");

    // A bad line in the file: refused with its line number (a header and a
    // blank line come first, so pose 5 is line 7).
    let mut lines: Vec<String> = tum(&poses).lines().map(String::from).collect();
    lines[6] = "0.05 1 2 3 0 0 0".into();
    std::fs::write(&file, lines.join("\n")).unwrap();
    let out = run(
        &[
            "solve",
            "--key-stream",
            path,
            "--stream-weight",
            &weight,
            "-",
        ],
        &document,
    );
    assert_eq!(out.status.code(), Some(2));
    let problem: Value = serde_json::from_slice(&out.stderr).unwrap();
    assert_eq!(problem["errors"][0]["pointer"], "/key_stream/text");
    let message = problem["errors"][0]["message"].as_str().unwrap();
    assert!(
        message.starts_with("line 7: expected 8 numbers"),
        "{message}"
    );
    std::fs::remove_dir_all(&dir).ok();
}

#[test]
fn a_stream_of_a_hundred_thousand_lines_validates_in_well_under_a_second() {
    let mut text = String::with_capacity(100_000 * 60);
    for i in 0..100_000 {
        let t = i as f64 / 1000.0;
        text.push_str(&format!("{t:.3} {} 0 0 0 0 0 1\n", t.sin()));
    }
    let mut document = job(&text, None);
    // Accuracy on the keys' grid: 10^5 nodes.
    document["output"] = json!({});
    let bytes = document.to_string();
    let start = std::time::Instant::now();
    let valid = parse_job(bytes.as_bytes(), &Limits::default()).expect("valid");
    let elapsed = start.elapsed();
    assert_eq!(valid.problem().keys.len(), 100_000);
    assert_eq!(valid.nodes(), 100_000);
    assert!(elapsed.as_secs_f64() < 0.5, "{elapsed:?}");

    // At the default 32 steps a key interval the stream is 3.2 million
    // nodes: over the default cap, refused at the discretization.
    document.as_object_mut().unwrap().remove("discretization");
    let refused = parse_job(document.to_string().as_bytes(), &Limits::default()).unwrap_err();
    assert_eq!(refused.errors[0].pointer, "/discretization");
    assert!(
        refused.errors[0].message.contains("3199969 nodes"),
        "{:?}",
        refused.errors
    );
}

/// The stream on a grid set by `max_step` alone: 400 keys on 201 nodes.
fn coarse_job(text: &str, max_step: f64) -> Value {
    let mut job = job(text, None);
    job["discretization"] = json!({"max_step": max_step});
    job
}

/// The body's feature points at a pose, as the result gives it.
fn feature_points(rotation: &QuaternionOut, translation: &[f64; 3]) -> Vec<Vector3<f64>> {
    let r = UnitQuaternion::new_normalize(nalgebra::Quaternion::new(
        rotation.w, rotation.x, rotation.y, rotation.z,
    ));
    let points = [
        [0.3, 0.0, 0.0],
        [-0.3, 0.0, 0.0],
        [0.0, 0.2, 0.0],
        [0.0, 0.0, 0.25],
    ];
    points
        .iter()
        .map(|p| r * Vector3::from(*p) + Vector3::from(*translation))
        .collect()
}

#[test]
fn a_stream_fitted_between_the_nodes_of_a_coarser_grid_is_smoothed_as_well() {
    let poses = stream(7, &[]);
    let (raw_p, raw_r) = raw_errors(&poses);
    let mut job = coarse_job(&tum(&poses), 0.02);
    job["samples"] = json!({"times": poses.iter().map(|p| p.0).collect::<Vec<f64>>()});
    let result = solve(&job);
    assert!(result.convergence.converged, "{:?}", result.convergence);
    // The grid is the step's alone: 3.99 s in 200 steps, whatever the keys.
    let nodes = result.nodes.as_ref().expect("nodes asked for");
    assert_eq!(nodes.len(), 201);
    assert_eq!(result.discretization.nodes, 201);
    assert_eq!(result.keys.len(), COUNT);
    // The errors at the stream's own times, from the samples there.
    let (p, r) = errors(result.samples.iter().map(|s| {
        let q = s.rotation;
        (
            s.time,
            Vector3::from(s.translation),
            UnitQuaternion::new_normalize(nalgebra::Quaternion::new(q.w, q.x, q.y, q.z)),
        )
    }));
    assert_eq!(result.samples.len(), COUNT);
    eprintln!("raw {raw_p:e} {raw_r:e}, smoothed on 201 nodes {p:e} {r:e}");
    assert!(p * 3.0 <= raw_p, "position: raw {raw_p:e}, smoothed {p:e}");
    assert!(r * 3.0 <= raw_r, "rotation: raw {raw_r:e}, smoothed {r:e}");

    // The reported fit, recomputed from the nodes: each key against the
    // chord between the feature points of its two neighboring nodes.
    let mut fit = 0.0;
    for (key, (t, p, q)) in result.keys.iter().zip(as_written(&poses)) {
        let (t, p, q) = (&t, &p, &q);
        assert_eq!(key.time, *t);
        let k = nodes.partition_point(|n| n.time <= *t) - 1;
        let here = feature_points(&nodes[k].rotation, &nodes[k].translation);
        let (a, next) = if nodes[k].time == *t {
            (0.0, here.clone())
        } else {
            let a = (t - nodes[k].time) / (nodes[k + 1].time - nodes[k].time);
            (
                a,
                feature_points(&nodes[k + 1].rotation, &nodes[k + 1].translation),
            )
        };
        let quaternion = QuaternionOut {
            w: q.w,
            x: q.i,
            y: q.j,
            z: q.k,
        };
        let target = feature_points(&quaternion, &[p.x, p.y, p.z]);
        let d2: f64 = (0..4)
            .map(|i| (here[i] * (1.0 - a) + next[i] * a - target[i]).norm_squared())
            .sum();
        let deviation = (d2 / 4.0).sqrt();
        assert!(
            (key.deviation - deviation).abs() <= 1e-9 * deviation.max(1e-6),
            "{} vs {deviation}",
            key.deviation
        );
        fit += WEIGHT * d2;
    }
    let reported = result.energy.fit;
    assert!((reported - fit).abs() < 1e-8 * fit, "{reported} vs {fit}");
}

/// The poses as the TUM text carries them: rounded to its digits.
fn as_written(
    poses: &[(f64, Vector3<f64>, UnitQuaternion<f64>)],
) -> Vec<(f64, Vector3<f64>, UnitQuaternion<f64>)> {
    let text = tum(poses);
    text.lines()
        .filter(|l| !l.is_empty() && !l.starts_with('#'))
        .map(|line| {
            let v: Vec<f64> = line.split(' ').map(|x| x.parse().unwrap()).collect();
            let q = nalgebra::Quaternion::new(v[7], v[4], v[5], v[6]);
            (
                v[0],
                Vector3::new(v[1], v[2], v[3]),
                UnitQuaternion::new_normalize(q),
            )
        })
        .collect()
}

/// The cubic smoothing spline of data `(t_i, y_i)` with weights `w_i`:
/// the minimizer of `sum w_i (y_i - g(t_i))^2 + lambda int g''^2`, a
/// natural cubic spline with knots at the data, by Reinsch's formulation
/// `(W + lambda Q R^-1 Q^T) g = W y`, solved densely.
fn smoothing_spline(t: &[f64], y: &[f64], w: &[f64], lambda: f64) -> Vec<f64> {
    let n = t.len();
    let h: Vec<f64> = t.windows(2).map(|p| p[1] - p[0]).collect();
    let mut q = nalgebra::DMatrix::<f64>::zeros(n, n - 2);
    let mut r = nalgebra::DMatrix::<f64>::zeros(n - 2, n - 2);
    for j in 0..n - 2 {
        q[(j, j)] = 1.0 / h[j];
        q[(j + 1, j)] = -1.0 / h[j] - 1.0 / h[j + 1];
        q[(j + 2, j)] = 1.0 / h[j + 1];
        r[(j, j)] = (h[j] + h[j + 1]) / 3.0;
        if j + 1 < n - 2 {
            r[(j, j + 1)] = h[j + 1] / 6.0;
            r[(j + 1, j)] = h[j + 1] / 6.0;
        }
    }
    let k = &q * r.try_inverse().expect("R is diagonally dominant") * q.transpose();
    let wm = nalgebra::DMatrix::from_diagonal(&nalgebra::DVector::from_column_slice(w));
    let a = &wm + k * lambda;
    let b = &wm * nalgebra::DVector::from_column_slice(y);
    a.lu().solve(&b).expect("SPD").iter().copied().collect()
}

#[test]
fn keys_between_nodes_converge_to_the_cubic_smoothing_spline_at_second_order() {
    // Seed, Theorem 3: the barycenter path splits off and, for E2 with
    // approximated keys, is the continuous cubic smoothing spline of the
    // keys' barycenters; the grid's nodes do not sit at the keys.
    let times = [0.0, 0.31, 0.7, 1.13, 1.4, 2.02, 2.5, 2.77, 3.3];
    let weights = [40.0, 25.0, 60.0, 30.0, 80.0, 45.0, 20.0, 55.0, 35.0];
    let position = |t: f64| [t.sin() + 0.2 * t, (1.7 * t).cos(), 0.3 * t * t - t];
    let lambda = 0.7;
    let reference: Vec<Vec<f64>> = (0..3)
        .map(|c| {
            let y: Vec<f64> = times.iter().map(|&t| position(t)[c]).collect();
            smoothing_spline(&times, &y, &weights, lambda)
        })
        .collect();
    let keys: Vec<Value> = times
        .iter()
        .zip(&weights)
        .map(|(&t, &w)| {
            json!({
                "time": t,
                "rotation": {"w": 1, "x": 0, "y": 0, "z": 0},
                "translation": position(t),
                "weight": w
            })
        })
        .collect();
    let mut errors = Vec::new();
    for steps in [20.0, 40.0, 80.0, 160.0] {
        let job = json!({
            "body": {"points": [[1, 0, 0], [-1, 0, 0], [0, 1, 0], [0, -1, 0]]},
            "keys": keys,
            "energy": {"e2": lambda},
            "discretization": {"max_step": 3.3 / steps},
            "samples": {"times": times},
        });
        let result = solve(&job);
        assert!(result.convergence.converged);
        assert_eq!(result.discretization.nodes, steps as usize + 1);
        let error = result
            .samples
            .iter()
            .enumerate()
            .flat_map(|(i, s)| (0..3).map(move |c| (i, c, s.translation[c])))
            .map(|(i, c, x)| (x - reference[c][i]).abs())
            .fold(0.0, f64::max);
        errors.push(error);
    }
    eprintln!("errors against the smoothing spline: {errors:?}");
    // Second order: the error is `C h^2` with a `C` that varies with where
    // the keys fall between the nodes (a key at fraction `a` of a step is
    // off the chord by `a (1 - a) h^2 g'' / 2`), so the ratios of single
    // halvings scatter about 4; over three halvings the order is 2.
    let order = (errors[0] / errors[3]).log2() / 3.0;
    assert!(order > 1.9, "order {order}: {errors:?}");
    for (i, e) in errors.iter().enumerate() {
        assert!(*e <= 1.5 * errors[0] / 4f64.powi(i as i32), "{errors:?}");
    }
}

#[test]
fn a_stream_stopped_before_any_grid_keeps_its_keys_between_nodes() {
    // The answer of a run stopped at once is the motion on the keys' own
    // grid; with `max_step` that is one step between anchors (here the two
    // ends), never finer than the job's grid, nor the stream's keys as nodes.
    let poses = stream(7, &[]);
    let mut job = coarse_job(&tum(&poses), 0.5);
    job["solver"] = json!({"time_limit_ms": 1e-6});
    let result = solve(&job);
    assert!(!result.convergence.converged);
    assert_eq!(result.convergence.iterations, 0);
    assert_eq!(result.discretization.nodes, 2, "one step over 3.99 s");
    assert_eq!(result.keys.len(), COUNT);
    assert!(result.energy.objective.is_finite());
    assert!(result.keys.iter().all(|k| k.deviation.is_finite()));
}
