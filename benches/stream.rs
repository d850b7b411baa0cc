//! Dense noisy pose streams fitted on a coarser grid (issue 10): 10^5
//! poses at 100 Hz, a known smooth motion with Gaussian noise, fitted as
//! approximated keys between the nodes of a 2 10^4-node grid (`max_step`
//! 0.05), then ten times both. Prints time, Newton iterations, the RMS
//! errors of the raw and the smoothed poses against the true motion, and
//! the process's peak memory.
//!
//! `cargo bench --bench stream` (add `-- --max-keys 100000` to skip the
//! 10^6-key run).

mod support;

use std::time::Instant;

use motion_design::motion::{
    self, Body, Closure, Control, Discretization, EnergyWeights, Key, Pose, Problem,
};
use nalgebra::{UnitQuaternion, Vector3};

const RATE: f64 = 100.0;
const NOISE: f64 = 0.01;

/// The true motion: slow drifts in position and rotation.
fn truth(t: f64) -> Pose {
    let p = Vector3::new(
        (0.1 * t).sin(),
        0.5 * (0.07 * t).cos(),
        0.2 * (0.13 * t).sin(),
    );
    let w = Vector3::new(
        0.2 * (0.05 * t).sin(),
        0.1 * (0.02 * t).sin(),
        0.3 * (0.01 * t).sin(),
    );
    Pose::new(UnitQuaternion::from_scaled_axis(w * 3.0), p)
}

/// A deterministic Gaussian stream (splitmix64, Box-Muller).
struct Rng(u64);

impl Rng {
    fn uniform(&mut self) -> f64 {
        self.0 = self.0.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        z ^= z >> 31;
        ((z >> 11) as f64 + 1.0) / (1u64 << 53) as f64
    }

    fn gaussian3(&mut self) -> Vector3<f64> {
        let mut g = || {
            let (u, v) = (self.uniform(), self.uniform());
            (-2.0 * u.ln()).sqrt() * (std::f64::consts::TAU * v).cos()
        };
        Vector3::new(g(), g(), g()) * NOISE
    }
}

/// RMS position and rotation errors of poses at times against the truth.
fn rms(poses: impl Iterator<Item = (f64, Pose)>) -> (f64, f64) {
    let (mut p, mut r, mut n) = (0.0, 0.0, 0.0);
    for (t, pose) in poses {
        let true_pose = truth(t);
        p += (pose.translation - true_pose.translation).norm_squared();
        r += pose.rotation.angle_to(&true_pose.rotation).powi(2);
        n += 1.0;
    }
    ((p / n).sqrt(), (r / n).sqrt())
}

fn fit(keys: usize) {
    let mut rng = Rng(keys as u64);
    let stream: Vec<Key> = (0..keys)
        .map(|i| {
            let t = i as f64 / RATE;
            let pose = truth(t);
            Key {
                time: t,
                pose: Pose::new(
                    UnitQuaternion::from_scaled_axis(rng.gaussian3()) * pose.rotation,
                    pose.translation + rng.gaussian3(),
                ),
                weight: Some(1e4),
                twist: None,
            }
        })
        .collect();
    let raw = rms(stream.iter().map(|k| (k.time, k.pose)));
    let points = [
        Vector3::new(0.3, 0.0, 0.0),
        Vector3::new(-0.3, 0.0, 0.0),
        Vector3::new(0.0, 0.2, 0.0),
        Vector3::new(0.0, 0.0, 0.25),
    ];
    let problem = Problem {
        body: Body::from_points(&points, None).expect("a body"),
        keys: stream,
        energy: EnergyWeights {
            e3: 0.0,
            e2: 1.0,
            e1: 0.0,
        },
        closure: Closure::Open,
        discretization: Discretization::MaxStep(0.05),
        max_nodes: 1_000_000,
        loss: Default::default(),
        obstacles: Default::default(),
        refinement: Vec::new(),
    };
    let start = Instant::now();
    let solution = motion::solve(&problem, &mut Control::default()).expect("solved");
    let elapsed = start.elapsed();
    let smoothed = rms(problem
        .keys
        .iter()
        .map(|k| (k.time, solution.sample(k.time).pose)));
    let c = &solution.convergence;
    println!(
        "{:>8} {:>8} {:>10.1} {:>6} {:>7} {:>10.2e} {:>10.2e} {:>10.2e} {:>10.2e} {:>9.0}",
        keys,
        solution.nodes.len(),
        elapsed.as_secs_f64() * 1e3,
        c.iterations,
        c.coarse_iterations,
        raw.0,
        smoothed.0,
        raw.1,
        smoothed.1,
        support::peak_memory_mib()
    );
}

fn main() {
    let args: Vec<String> = std::env::args().collect();
    let max_keys = args
        .iter()
        .position(|a| a == "--max-keys")
        .and_then(|i| args.get(i + 1)?.parse().ok())
        .unwrap_or(1_000_000usize);
    println!(
        "{:>8} {:>8} {:>10} {:>6} {:>7} {:>10} {:>10} {:>10} {:>10} {:>9}",
        "keys",
        "nodes",
        "time_ms",
        "iters",
        "coarse",
        "raw_pos",
        "fit_pos",
        "raw_rot",
        "fit_rot",
        "peak_MiB"
    );
    // Ascending, so that the peak memory belongs to the last run.
    for keys in [100_000usize, 1_000_000] {
        if keys <= max_keys {
            fit(keys);
        }
    }
}
