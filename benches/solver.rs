//! Solver scaling: an 8-key open E2 motion and a 5-key closed motion at
//! 10^3 .. 10^6 nodes; then E3 (minimum jerk) against E2 on the same grids
//! of 250 steps per key interval, from 4 to 4 000 keys, and on the open
//! 8-key motion at 2048 steps per interval (E3's limit: both factored from
//! their square root). Prints time, Newton iterations, peak memory and the
//! microseconds per node and Newton iteration (one iteration alone, and the
//! whole run: see [`run`]), and how late a cancellation or a time limit
//! stops a 10^6-node run.
//!
//! `cargo bench --bench solver` (add `-- --max-nodes 100000` for a quick run,
//! `-- --min-nodes 100000` to start the scaling at that size,
//! `-- --scaling-only` for the scaling alone (without E3 and the stops),
//! `-- --stops-only` for the stop latencies alone;
//! `MOTION_DESIGN_BENCH_HISTORY=1` prints each run's Newton history on the
//! requested grid: iteration, objective, gradient norm, step in radians).

mod support;

use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

use motion_design::motion::{
    self, Body, Closure, Control, Discretization, EnergyWeights, Key, Phase, Pose, Problem,
    Progress,
};
use nalgebra::{UnitQuaternion, Vector3};

fn gripper() -> Body {
    let points = [
        Vector3::new(0.6, 0.0, 0.0),
        Vector3::new(-0.6, 0.0, 0.0),
        Vector3::new(0.0, 0.25, 0.0),
        Vector3::new(0.0, 0.0, 0.9),
    ];
    Body::from_points(&points, Some(&[1.0, 1.0, 1.0, 2.0])).expect("gripper is a valid body")
}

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

/// Eight positions on an open path (in the spirit of the seed's Fig. 2).
fn open_eight(steps: usize) -> Problem {
    let keys = (0..8)
        .map(|i| {
            let t = i as f64;
            key(
                t,
                [0.5 * (0.7 * t).sin(), 0.9 * (0.4 * t).cos(), 0.6 * t],
                [2.0 * t, 1.5 * (0.8 * t).sin(), 0.5 * t * (0.3 * t).cos()],
            )
        })
        .collect();
    Problem {
        body: gripper(),
        keys,
        energy: EnergyWeights {
            e3: 0.0,
            e2: 1.0,
            e1: 0.0,
        },
        closure: Closure::Open,
        discretization: Discretization::StepsPerInterval(steps),
        max_nodes: 2_000_000,
        loss: Default::default(),
        obstacles: Default::default(),
        refinement: Vec::new(),
    }
}

/// Five positions on a cyclic path (the seed's Fig. 1).
fn closed_five(steps: usize) -> Problem {
    let keys = (0..5)
        .map(|i| {
            let a = i as f64 * std::f64::consts::TAU / 5.0;
            key(
                i as f64,
                [0.8 * a.cos(), 0.8 * a.sin(), 0.5],
                [3.0 * a.cos(), 3.0 * a.sin(), 0.5 * (2.0 * a).sin()],
            )
        })
        .collect();
    Problem {
        body: gripper(),
        keys,
        energy: EnergyWeights {
            e3: 0.0,
            e2: 1.0,
            e1: 0.0,
        },
        closure: Closure::Closed { period: 5.0 },
        discretization: Discretization::StepsPerInterval(steps),
        max_nodes: 2_000_000,
        loss: Default::default(),
        obstacles: Default::default(),
        refinement: Vec::new(),
    }
}

/// Keys along the open path of [`open_eight`], one per time unit, 250 grid
/// steps apart: the same grid for E2 and E3.
fn open_many(intervals: usize, energy: EnergyWeights) -> Problem {
    let keys = (0..=intervals)
        .map(|i| {
            let t = i as f64;
            key(
                t,
                [0.5 * (0.7 * t).sin(), 0.9 * (0.4 * t).cos(), 0.6 * t],
                [2.0 * t, 1.5 * (0.8 * t).sin(), 0.5 * t * (0.3 * t).cos()],
            )
        })
        .collect();
    Problem {
        body: gripper(),
        keys,
        energy,
        closure: Closure::Open,
        discretization: Discretization::StepsPerInterval(250),
        max_nodes: 2_000_000,
        loss: Default::default(),
        obstacles: Default::default(),
        refinement: Vec::new(),
    }
}

fn main() {
    let args: Vec<String> = std::env::args().collect();
    let nodes = |flag: &str| {
        args.iter()
            .position(|a| a == flag)
            .and_then(|i| args.get(i + 1)?.parse().ok())
    };
    let max_nodes = nodes("--max-nodes").unwrap_or(1_000_000usize);
    let min_nodes = nodes("--min-nodes").unwrap_or(0usize);
    let flag = |name: &str| args.iter().any(|a| a == name);
    if flag("--jerk-only") {
        jerk(max_nodes);
        return;
    }
    if !flag("--stops-only") {
        scaling(min_nodes, max_nodes);
        if flag("--scaling-only") {
            return;
        }
        jerk(max_nodes);
    }
    stops(max_nodes);
}

/// Time to accuracy, then time, iterations and memory from 10^3 to 10^6 nodes.
/// The sizes below `min_nodes` are left out (and, where it is above 10^3,
/// the accuracy and smallest square-root lines).
fn scaling(min_nodes: usize, max_nodes: usize) {
    println!(
        "{:<12} {:>9} {:>11} {:>6} {:>7} {:>13} {:>11} {:>10} {:>10} {:>8} {:>8} {:>8}",
        "problem",
        "nodes",
        "time_ms",
        "iters",
        "coarse",
        "reason",
        "rel_imbal",
        "est_error",
        "peak_MiB",
        "us_iter",
        "us_reuse",
        "us_all"
    );
    // Accuracy on demand first: the continuous objective to 1e-6.
    let small = min_nodes <= 1_000;
    for (name, build) in [
        ("open-8-E2", open_eight as fn(usize) -> Problem),
        ("closed-5-E2", closed_five),
    ] {
        let problem = Problem {
            discretization: Discretization::Accuracy(1e-6),
            ..build(1)
        };
        if small {
            run(&format!("{name}@1e-6"), &problem);
        }
    }
    // The square root at its smallest: one interval of 2048 steps, past
    // the formed matrix's 2000 (the sizes below take the formed matrix).
    let two = open_eight(2048);
    if small {
        run(
            "open-2-E2",
            &Problem {
                keys: two.keys[..2].to_vec(),
                ..two
            },
        );
    }
    // Ascending sizes, so that the process's peak memory belongs to the last run.
    for target in [1_000usize, 10_000, 100_000, 1_000_000] {
        if target > max_nodes {
            break;
        }
        if target < min_nodes {
            continue;
        }
        for (name, intervals, build) in [
            ("open-8-E2", 7, open_eight as fn(usize) -> Problem),
            ("closed-5-E2", 5, closed_five),
        ] {
            run(name, &build(target / intervals));
        }
    }
}

/// E3 against E2 on the same grids (`-- --jerk-only` for this part alone).
fn jerk(max_nodes: usize) {
    println!();
    for target in [1_000usize, 10_000, 100_000, 1_000_000] {
        if target > max_nodes {
            break;
        }
        let intervals = target / 250;
        let e2 = EnergyWeights {
            e3: 0.0,
            e2: 1.0,
            e1: 0.0,
        };
        let e3 = EnergyWeights {
            e3: 1.0,
            e2: 0.0,
            e1: 0.0,
        };
        run("open-k-E2", &open_many(intervals, e2));
        run("open-k-E3", &open_many(intervals, e3));
    }
    // Both from the square root: 2048 steps between interpolated keys is
    // past E2's formed reach (2000) and E3's (512), and E3's limit.
    if 7 * 2048 <= max_nodes {
        let fine = open_eight(2048);
        run("open-8-E2", &fine);
        run(
            "open-8-E3",
            &Problem {
                energy: EnergyWeights {
                    e3: 1.0,
                    e2: 0.0,
                    e1: 0.0,
                },
                ..fine
            },
        );
    }
}

/// Prompt stops at the largest size: a cancellation raised at several
/// moments of the run, and a time limit, each measured from when it was due
/// to when the solver returned.
fn stops(max_nodes: usize) {
    let nodes = max_nodes.min(1_000_000);
    println!(
        "\n{:<12} {:>9} {:>8} {:>9} {:>9} {:>12}",
        "stop", "nodes", "at_ms", "late_ms", "late_cpu", "reason"
    );
    for (name, intervals, build) in [
        ("open-8-E2", 7, open_eight as fn(usize) -> Problem),
        ("closed-5-E2", 5, closed_five),
    ] {
        let problem = build(nodes / intervals);
        for at_ms in [10u64, 50, 100, 200, 400, 800, 1600, 3200] {
            stop(name, &problem, Duration::from_millis(at_ms), true);
            stop(name, &problem, Duration::from_millis(at_ms), false);
        }
    }
}

/// The CPU time a thread has run, by its clock (Linux: `pthread_getcpuclockid`).
fn cpu_time(clock: libc::clockid_t) -> Duration {
    let mut now = libc::timespec {
        tv_sec: 0,
        tv_nsec: 0,
    };
    // SAFETY: `clock` is a thread CPU clock of a live thread (the solver's,
    // which outlives every reading) and `now` is a valid timespec.
    unsafe { libc::clock_gettime(clock, &mut now) };
    Duration::new(now.tv_sec as u64, now.tv_nsec as u32)
}

/// The calling thread's CPU clock.
fn own_cpu_clock() -> libc::clockid_t {
    let mut clock: libc::clockid_t = 0;
    // SAFETY: `pthread_self` is the calling thread, `clock` a valid out pointer.
    unsafe { libc::pthread_getcpuclockid(libc::pthread_self(), &mut clock) };
    clock
}

/// Stops one run `at` after its start, by cancellation or by time limit,
/// and prints how late the solver returned: in wall time, and in the
/// solver thread's own CPU time from the moment the stop was due (what
/// "solver time" means, whatever else the machine runs).
fn stop(name: &str, problem: &Problem, at: Duration, cancel: bool) {
    let flag = AtomicBool::new(false);
    let start = Instant::now();
    let solver_clock = own_cpu_clock();
    let (solution, late, late_cpu) = std::thread::scope(|scope| {
        // At the moment the stop is due: raise the flag (a cancellation)
        // and read the solver's CPU clock.
        let due = scope.spawn(|| {
            std::thread::sleep(at);
            if cancel {
                flag.store(true, Ordering::Relaxed);
            }
            cpu_time(solver_clock)
        });
        let mut control = Control {
            cancel: Some(&flag),
            time_limit: (!cancel).then_some(at),
            ..Control::default()
        };
        let solution = motion::solve(problem, &mut control);
        let (late, end_cpu) = (start.elapsed().saturating_sub(at), cpu_time(solver_clock));
        let due_cpu = due.join().expect("the stop thread");
        (solution, late, end_cpu.saturating_sub(due_cpu))
    });
    let reason = solution.map_or("refused".to_string(), |s| {
        format!("{:?}", s.convergence.reason)
    });
    println!(
        "{:<12} {:>9} {:>8} {:>9.1} {:>9.1} {:>12}",
        format!("{name}:{}", if cancel { "cancel" } else { "limit" }),
        problem.count_nodes(),
        at.as_millis(),
        late.as_secs_f64() * 1e3,
        late_cpu.as_secs_f64() * 1e3,
        reason
    );
}

/// Solves one problem and prints its line (and with
/// `MOTION_DESIGN_BENCH_HISTORY`, its Newton history).
///
/// Three costs per node and Newton iteration, in microseconds, from the
/// progress reports (one after every iteration on every grid):
/// - `us_iter`: one iteration that factors its Newton matrix, the time
///   between its report and the one before on the same grid (or the grid's
///   start, reported as iteration 0, for the grid's first) (the Newton
///   matrix, its factorization and solve, the trial step and its objective
///   and decrease, the new gradient), divided by that grid's nodes: the
///   median over such iterations on the largest grid that has one timed so;
/// - `us_reuse`: the same for an iteration that solves with the last one's
///   factorization instead (`REUSE_BELOW` in `src/motion/newton.rs`);
/// - `us_all`: the whole run's time over the sum, on every grid solved, of
///   nodes times iterations: setup, barycenter solves, interpolation
///   between grids and the error estimate included.
fn run(name: &str, problem: &Problem) {
    let mut reports: Vec<(Instant, Progress)> = Vec::new();
    let mut note = |p: &Progress| reports.push((Instant::now(), *p));
    let mut control = Control {
        progress: Some(&mut note),
        ..Control::default()
    };
    let start = Instant::now();
    let solution = match motion::solve(problem, &mut control) {
        Ok(solution) => solution,
        Err(errors) => {
            let nodes = problem.count_nodes();
            println!("{name:<12} {nodes:>9} refused: {}", errors[0]);
            return;
        }
    };
    let elapsed = start.elapsed();
    let (us_iter, us_reuse, us_all) = iteration_costs(&reports, elapsed);
    let c = &solution.convergence;
    println!(
        "{:<12} {:>9} {:>11.1} {:>6} {:>7} {:>13} {:>11.2e} {:>10.2e} {:>10.0} {:>8.3} {:>8.3} {:>8.3}",
        name,
        solution.nodes.len(),
        elapsed.as_secs_f64() * 1e3,
        c.iterations,
        c.coarse_iterations,
        format!("{:?}", c.reason),
        c.relative_imbalance,
        solution.estimated_error.map_or(f64::NAN, |e| e.objective),
        support::peak_memory_mib(),
        us_iter,
        us_reuse,
        us_all,
    );
    if std::env::var_os("MOTION_DESIGN_BENCH_HISTORY").is_some() {
        println!(
            "    (after {} Newton iterations on coarser grids)",
            c.coarse_iterations
        );
        for h in &c.history {
            println!(
                "    {:>3} {:.15e} {:.3e} {:.3e}",
                h.iteration, h.objective, h.gradient_norm, h.step
            );
        }
    }
}

/// [`run`]'s `us_iter`, `us_reuse` and `us_all` from a run's progress
/// reports and its time (`NaN` for the first two where no grid took such
/// an iteration timed from the one before).
fn iteration_costs(reports: &[(Instant, Progress)], elapsed: Duration) -> (f64, f64, f64) {
    let iterations = |p: &Progress| p.phase != Phase::Setup && p.iteration > 0;
    let node_iterations: usize = reports
        .iter()
        .filter(|(_, p)| iterations(p))
        .map(|(_, p)| p.nodes)
        .sum();
    let all = elapsed.as_secs_f64() * 1e6 / node_iterations as f64;
    // (nodes, us per node, factored) of every iteration timed from the one before.
    let timed: Vec<(usize, f64, bool)> = reports
        .windows(2)
        .filter(|w| {
            let (a, b) = (&w[0].1, &w[1].1);
            // (From the grid's start, iteration 0, for its first.)
            a.phase != Phase::Setup
                && iterations(b)
                && a.nodes == b.nodes
                && b.iteration == a.iteration + 1
        })
        .map(|w| {
            let seconds = w[1].0.duration_since(w[0].0).as_secs_f64();
            let b = &w[1].1;
            (b.nodes, seconds * 1e6 / b.nodes as f64, b.factored)
        })
        .collect();
    // The median over such iterations on the largest grid that has one.
    let median = |factored: bool| {
        let of_kind = || timed.iter().filter(|t| t.2 == factored);
        let largest = of_kind().map(|t| t.0).max()?;
        let mut costs: Vec<f64> = of_kind().filter(|t| t.0 == largest).map(|t| t.1).collect();
        costs.sort_by(f64::total_cmp);
        Some(costs[costs.len() / 2])
    };
    (
        median(true).unwrap_or(f64::NAN),
        median(false).unwrap_or(f64::NAN),
        all,
    )
}
