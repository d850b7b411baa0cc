//! Prompt stops (issue 8, part 5): a cancellation or a time limit takes
//! effect within milliseconds of solver time in any phase of a 10^6-node
//! run (setup, barycenter solves, coarse grids, factorizations), progress
//! is heard from the start with its phase, and a stopped run still answers
//! a motion through its keys. The bounds here are generous (the suite runs
//! tests side by side on two cores); `cargo bench --bench solver --
//! --stops-only` measures the real figures (README).

mod motion_support;

use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

use motion_design::motion::{
    Closure, Control, Discretization, EnergyWeights, Key, Phase, Pose, Problem, Progress, Reason,
    Solution, solve,
};
use motion_support::*;
use nalgebra::{UnitQuaternion, Vector3};

/// The binaries' allocator, whose large blocks are freed quickly enough
/// for the stops measured here (`motion_design::allocator`).
#[global_allocator]
static ALLOCATOR: motion_design::allocator::LargeOnHugePages =
    motion_design::allocator::LargeOnHugePages;

/// How late a stop may take effect here, in wall time beside the other
/// tests on two cores. The benchmark's real figures are in the README: on
/// 2026-12-22 96 stops of 10^6-node runs, the latest 13.3 ms after it was
/// due (the issue asks 50). Before the watch, stops came 4 to 58 s late.
const GENEROUS: Duration = Duration::from_millis(400);

fn key(time: f64, axis_angle: [f64; 3], translation: [f64; 3]) -> Key {
    Key {
        time,
        pose: Pose::new(
            UnitQuaternion::from_scaled_axis(Vector3::from(axis_angle)),
            Vector3::from(translation),
        ),
        weight: None,
        twist: None,
    }
}

/// Eight keys, open, or five, closed, at about `nodes` nodes.
fn big(closed: bool, nodes: usize) -> Problem {
    let count = if closed { 5 } else { 8 };
    let keys: Vec<Key> = (0..count)
        .map(|i| {
            let t = i as f64;
            key(
                t,
                [0.5 * (0.7 * t).sin(), 0.9 * (0.4 * t).cos(), 0.6 * t],
                [2.0 * t, 1.5 * (0.8 * t).sin(), 0.5 * t * (0.3 * t).cos()],
            )
        })
        .collect();
    let intervals = if closed { count } else { count - 1 };
    Problem {
        body: body_of(&gripper_points()),
        keys,
        energy: EnergyWeights {
            e3: 0.0,
            e2: 1.0,
            e1: 0.0,
        },
        closure: if closed {
            Closure::Closed {
                period: count as f64,
            }
        } else {
            Closure::Open
        },
        discretization: Discretization::StepsPerInterval(nodes / intervals),
        max_nodes: 2_000_000,
        loss: Default::default(),
        obstacles: Default::default(),
        refinement: Vec::new(),
    }
}

/// The answer of a stopped run is a motion through the job's keys: every
/// sample finite, each interpolated key hit.
fn assert_through_keys(problem: &Problem, solution: &Solution, label: &str) {
    for key in &problem.keys {
        let at = solution.sample(key.time);
        let angle = at.pose.rotation.angle_to(&key.pose.rotation);
        let distance = (at.pose.translation - key.pose.translation).norm();
        assert!(
            angle < 1e-9 && distance < 1e-9,
            "{label}: key at {} missed by {angle:e} rad, {distance:e}",
            key.time
        );
    }
    let (start, end) = solution.range();
    for i in 0..=200 {
        let s = solution.sample(start + (end - start) * i as f64 / 200.0);
        assert!(
            s.pose.translation.iter().all(|c| c.is_finite())
                && s.velocity.iter().all(|c| c.is_finite())
                && s.angular_acceleration.iter().all(|c| c.is_finite()),
            "{label}: {s:?}"
        );
    }
    assert!(!solution.convergence.converged, "{label}");
    assert!(solution.energies.objective.is_finite(), "{label}");
}

/// Solves `problem`, cancelling `at` after the start (or with that time
/// limit), and returns the answer and how late the solver returned.
fn stopped(problem: &Problem, at: Duration, cancel: bool) -> (Solution, Duration) {
    let flag = AtomicBool::new(false);
    let start = Instant::now();
    std::thread::scope(|scope| {
        if cancel {
            scope.spawn(|| {
                std::thread::sleep(at);
                flag.store(true, Ordering::Relaxed);
            });
        }
        let mut control = Control {
            cancel: Some(&flag),
            time_limit: (!cancel).then_some(at),
            ..Control::default()
        };
        let solution = solve(problem, &mut control).expect("a valid job");
        (solution, start.elapsed().saturating_sub(at))
    })
}

#[test]
fn a_million_node_run_stops_promptly_in_every_phase() {
    // The moments fall in the fine grid's setup, the coarse grids, the
    // barycenter solve and the Newton factorizations of the half grid.
    for closed in [false, true] {
        let problem = big(closed, 1_000_000);
        for (at_ms, cancel) in [(20, true), (250, false), (700, true), (1500, false)] {
            let label = format!("closed {closed}, stop at {at_ms} ms (cancel {cancel})");
            let (solution, late) = stopped(&problem, Duration::from_millis(at_ms), cancel);
            assert!(late <= GENEROUS, "{label}: {late:?} late");
            let reason = if cancel {
                Reason::Cancelled
            } else {
                Reason::TimeLimit
            };
            assert_eq!(solution.convergence.reason, reason, "{label}");
            // The answer is a grid solved before the stop: never the
            // requested one this early.
            assert!(solution.nodes.len() < 1_000_000, "{label}");
            assert_through_keys(&problem, &solution, &label);
        }
    }
}

#[test]
fn a_run_cancelled_before_it_starts_answers_the_motion_on_the_keys() {
    for closed in [false, true] {
        let problem = big(closed, 1_000_000);
        let flag = AtomicBool::new(true);
        let mut control = Control {
            cancel: Some(&flag),
            ..Control::default()
        };
        let start = Instant::now();
        let solution = solve(&problem, &mut control).expect("a valid job");
        let label = format!("closed {closed}");
        assert!(
            start.elapsed() <= GENEROUS,
            "{label}: {:?}",
            start.elapsed()
        );
        assert_eq!(solution.convergence.reason, Reason::Cancelled, "{label}");
        assert_eq!(solution.convergence.iterations, 0, "{label}");
        // One step per key interval (a closed grid needs five nodes).
        let expected = if closed { 5 } else { 8 };
        assert_eq!(solution.nodes.len(), expected, "{label}");
        assert_through_keys(&problem, &solution, &label);
    }
}

#[test]
fn a_stopped_run_answers_the_finest_grid_it_solved() {
    // Stopped once the grid of half the steps is solved, and before the
    // job's own grid is: the answer is that half grid's converged motion.
    let problem = big(false, 70_000);
    let mut half = problem.clone();
    half.discretization = Discretization::StepsPerInterval(5_000);
    let alone = solve(&half, &mut Control::default()).expect("solves");
    assert_eq!(alone.convergence.reason, Reason::Tolerance);
    let flag = AtomicBool::new(false);
    let mut stop_on_fine_setup = |p: &Progress| {
        if p.phase == Phase::Setup && p.nodes == 70_001 {
            flag.store(true, Ordering::Relaxed);
        }
    };
    let mut control = Control {
        cancel: Some(&flag),
        progress: Some(&mut stop_on_fine_setup),
        ..Control::default()
    };
    let solution = solve(&problem, &mut control).expect("solves");
    assert_eq!(solution.convergence.reason, Reason::Cancelled);
    assert_eq!(solution.nodes.len(), alone.nodes.len());
    // The same discrete optimum (reached from another start).
    let (a, b) = (solution.energies.objective, alone.energies.objective);
    assert!((a - b).abs() <= 1e-9 * b, "{a} against {b}");
    assert!(solution.convergence.relative_imbalance <= 1e-9);
    assert_through_keys(&problem, &solution, "half grid");
}

#[test]
fn progress_is_heard_from_the_start_with_its_phase_and_grid() {
    let problem = big(true, 1_000_000);
    let flag = AtomicBool::new(false);
    let start = Instant::now();
    let mut heard: Vec<(Duration, Progress)> = Vec::new();
    let mut listen = |p: &Progress| {
        heard.push((start.elapsed(), *p));
        // Enough to see the coarse grids: stop at the first Newton report.
        if p.phase == Phase::Newton {
            flag.store(true, Ordering::Relaxed);
        }
    };
    let mut control = Control {
        cancel: Some(&flag),
        time_limit: Some(Duration::from_secs(2)),
        progress: Some(&mut listen),
        ..Control::default()
    };
    solve(&problem, &mut control).expect("solves");
    let (first, report) = heard[0];
    assert!(
        first <= Duration::from_millis(100),
        "first heard at {first:?}"
    );
    assert_eq!(report.phase, Phase::Setup);
    // The coarsest grid first, every grid's setup before its iterations,
    // and the grids growing (here 5 000, 50 000 and 500 000 nodes: the
    // sequence of the grid of half the steps, each iterated as `coarse`,
    // then the job's 10^6).
    let mut grids: Vec<usize> = Vec::new();
    for (_, p) in &heard {
        match p.phase {
            Phase::Setup => grids.push(p.nodes),
            Phase::Coarse | Phase::Newton => {
                assert_eq!(Some(&p.nodes), grids.last(), "{p:?}");
                assert!(p.objective.is_some_and(f64::is_finite), "{p:?}");
            }
        }
    }
    assert!(grids.windows(2).all(|w| w[0] < w[1]), "{grids:?}");
    assert!(grids.len() >= 3, "{grids:?}");
    for (at, p) in &heard {
        assert!(*at < Duration::from_secs(60), "{p:?}");
    }
}
