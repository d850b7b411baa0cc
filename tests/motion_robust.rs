//! Every valid job converges fast (issue 8, part 3): however slender the
//! body (inertia ratios to 1e-8), in whatever units, open or closed,
//! interpolating or approximating, with keys down to 1e-9 of the other
//! intervals apart, in at most 30 iterations, with the objective never
//! rising; and the dimensionless certificate `relative_imbalance` (part 4)
//! at rounding level whenever a job converges.

mod motion_support;

use motion_design::motion::{
    Body, Closure, Control, Discretization, EnergyWeights, Key, Pose, Problem, ProblemError,
    Reason, Solution, solve,
};
use motion_support::*;
use nalgebra::{Matrix3, UnitQuaternion, Vector3};

const MAX_ITERATIONS: usize = 30;

/// The promises of a converged run: by the tolerance, within the iteration
/// budget, never an objective increase, and the certificate at rounding.
fn check(solution: &Solution, label: &str) -> Result<(), String> {
    let c = &solution.convergence;
    // (`max_iterations` caps each grid's own run: Tolerance means at most 30.)
    if c.reason != Reason::Tolerance || c.iterations > MAX_ITERATIONS {
        return Err(format!(
            "{label}: {:?} after {} (+{} coarse) iterations: {:?}",
            c.reason,
            c.iterations,
            c.coarse_iterations,
            c.history
                .iter()
                .map(|h| (h.objective, h.step))
                .collect::<Vec<_>>()
        ));
    }
    // The reported objective is a sum of rounded terms, each to eps of the
    // differences it is formed from: a second difference far below the
    // steps it takes (a nearly geodesic stretch) rounds to eps of the steps
    // (measured on the close keys' sweep: a change of 1.8e-12 of itself
    // where the step's own decrease was 4.7e-13 with a rounding of 8e-11).
    // A change below this is no rise.
    let rounding = 1e-10;
    for pair in c.history.windows(2) {
        let (before, after) = (pair[0].objective, pair[1].objective);
        if after > before + rounding * before.abs() {
            return Err(format!(
                "{label}: objective rose from {before} to {after}: {:?}",
                c.history
                    .iter()
                    .map(|h| (h.objective, h.step))
                    .collect::<Vec<_>>()
            ));
        }
    }
    // The certificate at rounding level on any grid, next to keys 1e-9
    // apart too (nodes down to 1e-16 rad apart: their quaternions are held
    // compensated, `src/motion/rotations.rs`).
    if c.relative_imbalance.is_nan() || c.relative_imbalance > 1e-9 {
        return Err(format!(
            "{label}: relative imbalance {:e} after {} iterations, steps {:?}",
            c.relative_imbalance,
            c.iterations,
            c.history.iter().map(|h| h.step).collect::<Vec<_>>()
        ));
    }
    Ok(())
}

fn solved(problem: &Problem) -> Solution {
    let control = &mut Control {
        max_iterations: MAX_ITERATIONS,
        ..Control::default()
    };
    solve(problem, control).expect("a valid job")
}

/// Points of a stick along x, of thickness `thickness` in y, rotated by `turn`.
fn stick(thickness: f64, turn: &UnitQuaternion<f64>) -> Points {
    [
        [1.0, 0.0, 0.0],
        [-1.0, 0.0, 0.0],
        [0.0, thickness, 0.0],
        [0.0, -thickness, 0.0],
    ]
    .iter()
    .map(|p| (turn * Vector3::from(*p), 1.0))
    .collect()
}

fn keys_of(rng: &mut Rng, count: usize) -> Vec<Key> {
    random_keys(rng, count, 2.5)
}

#[test]
fn slender_bodies_converge_as_fast_as_round_ones() {
    // The stick, and the same at inertia ratios down to 1e-8, in
    // the body frame and turned off it (J not diagonal).
    let mut rng = Rng(7);
    let keys = keys_of(&mut rng, 4);
    for thickness in [1e-1, 1e-2, 1e-3, 1e-4] {
        for turn in [UnitQuaternion::identity(), rng.rotation(3.0)] {
            for closed in [false, true] {
                let points = stick(thickness, &turn);
                let period = closed.then(|| keys[3].time - keys[0].time + 1.5);
                let problem = problem(&points, keys.clone(), E2, period, 32);
                let label = format!("stick {thickness} closed {closed}");
                check(&solved(&problem), &label).unwrap();
            }
        }
    }
    // A mass distribution with J's small eigenvalue 1e-8 (the blade
    // at 1e-7 stopped at max_iterations), and a thin plate.
    for second_moment in [
        Matrix3::from_diagonal(&Vector3::new(1.0, 1e-7, 0.0)),
        Matrix3::from_diagonal(&Vector3::new(1.0, 1e-8, 0.0)),
        Matrix3::from_diagonal(&Vector3::new(1.0, 1e-8, 1e-8)),
        Matrix3::from_diagonal(&Vector3::new(1.0, 1.0, 1e-8)),
    ] {
        let body = Body::from_moments(2.0, Vector3::zeros(), second_moment).unwrap();
        for closed in [false, true] {
            let mut problem = problem(&gripper_points(), keys.clone(), E2, None, 32);
            problem.body = body.clone();
            if closed {
                problem.closure = Closure::Closed {
                    period: keys[3].time - keys[0].time + 1.5,
                };
            }
            let label = format!("J {:?} closed {closed}", second_moment.diagonal());
            check(&solved(&problem), &label).unwrap();
        }
    }
}

fn close_keys(gaps: &[f64]) {
    let mut rng = Rng(11);
    let points = random_points(&mut rng, 4);
    for &gap in gaps {
        for (closed, weight) in [(false, None), (true, None), (false, Some(10.0))] {
            let mut keys = keys_of(&mut rng, 4);
            keys[2].time = keys[1].time + gap;
            keys[2].pose = Pose::new(
                keys[1].pose.rotation * UnitQuaternion::from_scaled_axis(rng.vector(gap * 10.0)),
                keys[1].pose.translation + rng.vector(gap),
            );
            keys[2].weight = weight;
            let period = closed.then(|| keys[3].time - keys[0].time + 1.0);
            let problem = problem(&points, keys, E2, period, 32);
            let label = format!("gap {gap} closed {closed} {weight:?}");
            let solution = solved(&problem);
            check(&solution, &label).unwrap();
            // The grid of half the steps still gives the error estimate,
            // though an interval held at the shortest step keeps its steps.
            assert!(solution.estimated_error.is_some(), "{label}");
            // An interpolated key's node keeps the key's rotation to the bit
            // (a rounding move there, between keys this close, moved the
            // objective by 1e-8 of itself).
            for (key, &node) in problem.keys.iter().zip(&solution.grid.key_nodes) {
                if key.weight.is_none() {
                    let at = solution.nodes[node].rotation;
                    assert_eq!(at.coords, key.pose.rotation.coords, "{label}");
                }
            }
        }
    }
}

#[test]
fn keys_close_in_time_converge() {
    // Two keys 1e-2 to 1e-4 of the other intervals apart, the default 32
    // steps per interval: the grid's steps differ by up to 10^4.
    close_keys(&[1e-2, 1e-3, 1e-4]);
}

#[test]
fn keys_very_close_in_time_converge() {
    // 1e-5 and 1e-6: steps held at the shortest step (2^-22 of the span,
    // `MIN_STEP_FRACTION`) or fewer than asked; 1e-7 and 1e-9: one step.
    close_keys(&[1e-5, 1e-6, 1e-7, 1e-9]);
}

/// The same job with lengths times `length`, masses times `mass` and times
/// times `time` (energy weights kept: the objective then scales uniformly
/// with E2's units, the fit weights with them).
fn in_units(problem: &Problem, length: f64, mass: f64, time: f64) -> Problem {
    let points: Points = problem
        .body
        .feature_points()
        .iter()
        .map(|(x, w)| (x * length, w * mass))
        .collect();
    let mut scaled = problem.clone();
    scaled.body = body_of(&points);
    scaled.energy = EnergyWeights {
        e3: 0.0,
        e2: problem.energy.e2,
        e1: problem.energy.e1 / (time * time),
    };
    for (key, original) in scaled.keys.iter_mut().zip(&problem.keys) {
        key.time = original.time * time;
        key.pose = Pose::new(original.pose.rotation, original.pose.translation * length);
        // rho d^2 scales with d^2 as E2 does when rho carries 1 / time^3.
        key.weight = original.weight.map(|rho| rho / time.powi(3));
    }
    if let Closure::Closed { period } = problem.closure {
        scaled.closure = Closure::Closed {
            period: period * time,
        };
    }
    if let Discretization::MaxStep(h) = problem.discretization {
        scaled.discretization = Discretization::MaxStep(h * time);
    }
    scaled
}

#[test]
fn any_units_the_numbers_can_carry_give_the_same_motion() {
    let mut rng = Rng(23);
    let points = random_points(&mut rng, 5);
    let mut keys = keys_of(&mut rng, 4);
    keys[1].weight = Some(3.0);
    for closed in [false, true] {
        let period = closed.then(|| keys[3].time - keys[0].time + 1.0);
        let base = problem(
            &points,
            keys.clone(),
            EnergyWeights {
                e3: 0.0,
                e2: 1.0,
                e1: 0.2,
            },
            period,
            16,
        );
        let reference = solved(&base);
        check(&reference, "reference").unwrap();
        for (length, mass, time) in [
            (1e3, 1.0, 1e3),
            (1e-3, 1e6, 1e-3),
            (1e-60, 1e-40, 1e-50),
            (1e50, 1e30, 1e50),
            (1.0, 1.0, 1e90),
            (1.0, 1.0, 1e-90),
        ] {
            let job = in_units(&base, length, mass, time);
            let label = format!("units {length:e} {mass:e} {time:e} closed {closed}");
            let solution = solved(&job);
            check(&solution, &label).unwrap();
            // The same motion: rotations equal, translations scaled.
            for (a, b) in solution.nodes.iter().zip(&reference.nodes) {
                assert!(a.rotation.angle_to(&b.rotation) < 1e-9, "{label}");
                let d = (a.translation / length - b.translation).norm();
                assert!(d < 1e-9 * (1.0 + b.translation.norm()), "{label}: {d:e}");
            }
            // Energies in the job's units.
            let unit = mass * length * length / time.powi(3);
            let ratio = solution.energies.e2 / (reference.energies.e2 * unit);
            assert!((ratio - 1.0).abs() < 1e-9, "{label}: E2 ratio {ratio}");
            // The certificate is the same number in any units (both at rounding).
            assert!(solution.convergence.relative_imbalance <= 1e-9, "{label}");
        }
    }
}

#[test]
fn closed_loops_of_approximated_keys_converge_at_the_node_cap() {
    // The case: a closed job of approximated keys only (there 48 000
    // nodes, which stopped at max_iterations after accepting increases), at
    // the finest run the solver takes (200 000 steps, `MAX_FREE_RUN`: such a
    // loop is one run, solved pinned at a node, `linalg::free_loop`).
    let mut rng = Rng(31);
    let points = random_points(&mut rng, 4);
    let mut keys = keys_of(&mut rng, 5);
    for key in &mut keys {
        key.weight = Some(10f64.powf(rng.uniform() * 2.0));
    }
    let period = keys[4].time - keys[0].time + 1.0;
    let mut problem = problem(&points, keys, E2, Some(period), 40_000);
    problem.max_nodes = 1_000_000;
    let solution = solved(&problem);
    assert_eq!(solution.nodes.len(), 200_000);
    check(&solution, "closed approximation loop 200 000").unwrap();
}

#[test]
fn loops_held_by_weak_weights_alone_converge() {
    // Three approximated keys of weight 1e-4 (and 1e-6) on a closed loop of
    // 15 000 and 60 000 steps: the loop's mean and its common rotation are
    // held by the weights alone, so its whole matrix is singular to double
    // precision (before the pinned solve its barycenter matrix did not
    // factor past about 15 000 steps, and the job was refused).
    for (weight, steps) in [(1e-4, 5_000), (1e-6, 5_000), (1e-4, 20_000), (1.0, 20_000)] {
        let mut rng = Rng(37);
        let points = random_points(&mut rng, 4);
        let mut keys = keys_of(&mut rng, 3);
        for key in &mut keys {
            key.weight = Some(weight);
        }
        let period = keys[2].time - keys[0].time + 1.0;
        let mut job = problem(&points, keys.clone(), E2, Some(period), steps);
        job.max_nodes = 1_000_000;
        let label = format!("weight {weight:e}, {} steps", 3 * steps);
        let solution = solved(&job);
        check(&solution, &label).unwrap();
        // The motion holds still on average where the keys pull weakly: the
        // barycenters' mean is the keys' (weighted alike, in the fit alone),
        // against an independent sum.
        let body = job.body.clone();
        let keys_mean: Vector3<f64> = keys
            .iter()
            .map(|k| body.barycenter_at(&k.pose))
            .sum::<Vector3<f64>>()
            / 3.0;
        let fitted_mean: Vector3<f64> = (0..3)
            .map(|i| {
                let node = i * steps;
                body.barycenter_at(&solution.nodes[node])
            })
            .sum::<Vector3<f64>>()
            / 3.0;
        assert!(
            (keys_mean - fitted_mean).norm() < 1e-9 * (1.0 + keys_mean.norm()),
            "{label}: {keys_mean} vs {fitted_mean}"
        );
    }
}

#[test]
fn relative_imbalance_is_large_away_from_the_optimum() {
    // The certificate can fail: one iteration from the initial guess is no optimum.
    let mut rng = Rng(41);
    let points = random_points(&mut rng, 4);
    let keys = keys_of(&mut rng, 4);
    let problem = problem(&points, keys, E2, None, 16);
    let control = &mut Control {
        max_iterations: 1,
        ..Control::default()
    };
    let early = solve(&problem, control).unwrap();
    assert_eq!(early.convergence.reason, Reason::MaxIterations);
    assert!(
        early.convergence.relative_imbalance > 1e-6,
        "{:e}",
        early.convergence.relative_imbalance
    );
}

/// One job of the sweep: slender or thin bodies, close keys, extreme units,
/// open or closed, interpolating or approximating, E2, E1 or both.
/// One job of the sweep; with `close`, every job with a pair of keys 1e-9
/// to 1e-5 of the other intervals apart (else a third of the jobs, 1e-4 to
/// 1).
fn sweep_job(rng: &mut Rng, close: bool) -> (String, Problem) {
    let key_count = if close { 3 } else { 2 } + (rng.next_u64() % 4) as usize;
    let closed = rng.next_u64().is_multiple_of(2);
    let mut keys = keys_of(rng, key_count);
    let gap = if close {
        10f64.powf(-5.0 - 4.0 * (rng.uniform() + 1.0) / 2.0)
    } else {
        10f64.powf(-4.0 * (rng.uniform() + 1.0) / 2.0)
    };
    if key_count >= 3 && (close || rng.next_u64().is_multiple_of(3)) {
        keys[1].time = keys[0].time + gap;
        keys[1].pose = Pose::new(
            keys[0].pose.rotation * UnitQuaternion::from_scaled_axis(rng.vector(gap)),
            keys[0].pose.translation + rng.vector(gap),
        );
    }
    for key in &mut keys {
        if rng.next_u64().is_multiple_of(3) {
            key.weight = Some(10f64.powf(-1.0 + 2.5 * (rng.uniform() + 1.0)));
        }
    }
    let points = match rng.next_u64() % 3 {
        0 => {
            let count = 3 + (rng.next_u64() % 3) as usize;
            random_points(rng, count)
        }
        1 => {
            let thickness = 10f64.powf(-4.0 * (rng.uniform() + 1.0) / 2.0);
            stick(thickness, &rng.rotation(3.0))
        }
        _ => {
            // A thin plate.
            let thin = 10f64.powf(-4.0 * (rng.uniform() + 1.0) / 2.0);
            let turn = rng.rotation(3.0);
            [[1.0, 0.0], [-1.0, 0.0], [0.0, 1.0], [0.0, -1.0]]
                .iter()
                .enumerate()
                .map(|(i, [x, y])| {
                    let z = if i % 2 == 0 { thin } else { -thin };
                    (turn * Vector3::new(*x, *y, z), 1.0)
                })
                .collect()
        }
    };
    let energy = random_energy(rng);
    let period = closed.then(|| keys[key_count - 1].time - keys[0].time + 1.0);
    let steps = 6 + (rng.next_u64() % 19) as usize;
    let base = problem(&points, keys, energy, period, steps);
    let exponent = |rng: &mut Rng, range: f64| 10f64.powf(range * rng.uniform());
    let (length, mass, time) = (
        exponent(rng, 30.0),
        exponent(rng, 30.0),
        exponent(rng, 30.0),
    );
    let job = in_units(&base, length, mass, time);
    let label = format!(
        "keys {key_count} closed {closed} gap {gap:e} {energy:?} steps {steps} units {length:e} {mass:e} {time:e}"
    );
    (label, job)
}

/// Every job of the sweep converges within `MAX_ITERATIONS`. The last to
/// fail were 728, a closed E2 job with keys 1.3e-4 apart whose formed Newton
/// matrix is indefinite by rounding alone (factored from its square root):
/// from its 12th iteration it took damped steps of 3e-6 rad driven by the
/// gradient's rounding, until three in a row that the objective could not
/// tell were taken as the rounding floor; 630 (refused: its formed
/// barycenter matrix indefinite); and 849 and 876 (coarse closed two-key
/// loops near a saddle, now with a step along the most negative curvature).
#[test]
fn a_thousand_hard_random_jobs_converge_fast() {
    sweep(20_261_215, false);
}

/// Every job of a sweep whose every job has a pair of keys 1e-9 to 1e-5 of
/// the other intervals apart converges within `MAX_ITERATIONS`. The last
/// three to crawl (79, 677 and 705; 79 a slender stick) took full
/// Newton steps of 1e-7 to 1e-5 rad each gaining 1e-12 of the objective:
/// the square root's solve missed the step along the body's soft axis by
/// up to its own size, until the step was refined by conjugate gradients
/// with the rows' own product (`NewtonMatrix::refine`). 677 with its pair's
/// gap and turn scaled by 0.6 to 2 converges to local optima 0.2 to 9%
/// above the one that 1.1 and 3 to 10 reach, certified at 1e-16 (README,
/// Known limits). (79 and 86 of an earlier list, slender sticks, crawled
/// until the retraction spun them about their own axis apart from the rest
/// of the step: `Setup::retract`.)
#[test]
fn a_thousand_random_jobs_with_keys_1e_9_to_1e_5_apart() {
    sweep(20_261_221, true);
}

/// A valid job whose barycenter system does not factor in double
/// precision, formed or from its square root, is refused naming its closest
/// keys (it was refused as energies overflowing at its scale, which a
/// change of units cannot help: the solver's own units are normalized). The
/// job: the close keys' sweep's case 677 with its pair's gap and turn
/// scaled by 0.3, keys 1.5e-10 of the period apart, all but one
/// approximated. (Scaled by 0.1 or 0.35 it is solved; where a fix makes
/// this one solvable, this test changes with it.)
#[test]
fn an_unfactorable_barycenter_system_is_refused_naming_the_closest_keys() {
    let mut rng = Rng(20_261_221);
    let job = (0..=677)
        .map(|_| sweep_job(&mut rng, true).1)
        .last()
        .expect("a job");
    let (p0, p1) = (job.keys[0].pose, job.keys[1].pose);
    let turn = (p0.rotation.inverse() * p1.rotation).scaled_axis();
    let mut closer = job.clone();
    closer.keys[1].time = job.keys[0].time + 0.3 * (job.keys[1].time - job.keys[0].time);
    closer.keys[1].pose = Pose::new(
        p0.rotation * UnitQuaternion::from_scaled_axis(turn * 0.3),
        p0.translation + (p1.translation - p0.translation) * 0.3,
    );
    let refused = solve(&closer, &mut Control::default()).err();
    match refused.as_deref() {
        Some(
            [
                ProblemError::Unfactorable {
                    earlier: 0,
                    later: 1,
                    ratio,
                },
            ],
        ) => assert!(*ratio > 1e-10 && *ratio < 2e-10, "{ratio:e}"),
        other => panic!("{other:?}"),
    }
}

/// Solves 1 000 jobs of [`sweep_job`] from `seed`: every one converges.
fn sweep(seed: u64, close: bool) {
    let mut rng = Rng(seed);
    let mut failures = Vec::new();
    for case in 0..1000 {
        let (label, job) = sweep_job(&mut rng, close);
        let control = &mut Control {
            max_iterations: MAX_ITERATIONS,
            ..Control::default()
        };
        let outcome = solve(&job, control)
            .map_err(|e| format!("case {case}: {label}: refused: {e:?}"))
            .and_then(|solution| check(&solution, &format!("case {case}: {label}")));
        if let Err(e) = outcome {
            failures.push(e);
        }
    }
    assert!(
        failures.is_empty(),
        "{} failures of 1000:\n{}",
        failures.len(),
        failures.join("\n")
    );
}

#[test]
fn random_approximations_with_keys_between_nodes_converge_fast() {
    // Grids set by `max_step`: the approximated keys fall between nodes
    // (the fit on the chord between two neighbors), in random numbers,
    // weights and places, open and closed, E2 and tension.
    let mut rng = Rng(10_072_026);
    // (`uniform` is in [-1, 1).)
    let unit = |rng: &mut Rng| 0.5 * (rng.uniform() + 1.0);
    let mut failures = Vec::new();
    for case in 0..200 {
        let count = 3 + (rng.next_u64() % 10) as usize;
        let point_count = 3 + (rng.next_u64() % 4) as usize;
        let points = random_points(&mut rng, point_count);
        let mut keys = random_keys(&mut rng, count, 2.0);
        for key in keys.iter_mut() {
            if unit(&mut rng) < 0.7 {
                key.weight = Some(10f64.powf(3.0 * unit(&mut rng)));
            }
        }
        let closed = rng.next_u64().is_multiple_of(2);
        let span = keys[count - 1].time - keys[0].time;
        let period = closed.then(|| span + 0.5 + unit(&mut rng));
        let energy = if rng.next_u64().is_multiple_of(3) {
            EnergyWeights {
                e3: 0.0,
                e2: 1.0,
                e1: 0.3,
            }
        } else {
            E2
        };
        let mut job = problem(&points, keys, energy, period, 1);
        let nodes = 20.0 + 180.0 * unit(&mut rng);
        job.discretization = Discretization::MaxStep(period.unwrap_or(span) / nodes);
        let label =
            format!("case {case}: {count} keys closed {closed} {energy:?} {nodes:.0} nodes");
        let control = &mut Control {
            max_iterations: MAX_ITERATIONS,
            ..Control::default()
        };
        match solve(&job, control) {
            Ok(solution) => {
                if let Err(e) = check(&solution, &label) {
                    failures.push(e);
                }
            }
            Err(errors) => failures.push(format!("{label}: refused: {errors:?}")),
        }
    }
    assert!(failures.is_empty(), "{}", failures.join("\n"));
}

/// Approximated keys of weights up to 1e12: the certificate stays at
/// rounding level, though their nodes sit 1e-11 from the keys (the pull's
/// offset from its key formed from the quaternions: subtracted as
/// matrices it rounds to eps absolute, and the certificate read 1.5e-8 and
/// 2.3e-8 at 1e12). And the springs obey Hooke's law as they stiffen: the
/// deviation falls like `1 / weight`, `weight d` tending to the force of
/// the interpolating motion at the rate of `1 / weight`.
#[test]
fn heavily_weighted_keys_keep_the_certificate_and_hookes_law() {
    let mut rng = Rng(11);
    let points = random_points(&mut rng, 4);
    for closed in [false, true] {
        let keys = keys_of(&mut rng, 4);
        let period = closed.then(|| keys[3].time - keys[0].time + 1.0);
        let mut forces = Vec::new();
        for weight in [1e6, 1e8, 1e10, 1e12] {
            let mut keys = keys.clone();
            keys[1].weight = Some(weight);
            keys[2].weight = Some(weight);
            let problem = problem(&points, keys, E2, period, 16);
            let solution = solved(&problem);
            let label = format!("closed {closed} weight {weight:e}");
            check(&solution, &label).unwrap();
            forces.push([1, 2].map(|i| weight * solution.key_deviations[i]));
        }
        // `weight d = F + O(1 / weight)`: successive differences fall like
        // the weights rise, a hundredfold (measured 92 to 116), up to 1e10;
        // at 1e12 the deviation, 1e-11, is within a few hundred eps of
        // the barycenters' own rounding (plain doubles), which then rules.
        for i in 0..2 {
            let (d1, d2) = (forces[1][i] - forces[0][i], forces[2][i] - forces[1][i]);
            assert!(
                d1.abs() > 50.0 * d2.abs() && d1.abs() < 1e-4 * forces[0][i],
                "closed {closed} key {}: {forces:?}",
                i + 1
            );
        }
    }
}

/// Jobs that sweeps of other seeds (1 000 jobs each, six seeds of each
/// kind) found failing, each now converging within `MAX_ITERATIONS`:
/// - main sweep of seed 47 527, case 218 (a closed two-key E2 loop): the
///   damping it took to factor, 1, was ten times its most negative
///   curvature (-0.107, the next eigenvalue 0.157 in the damping metric),
///   and 8 inverse iterations found a positive one, so no escape was tried
///   and the damped steps crept (30 iterations, rate 0.86);
/// - close keys' sweeps of seeds 39 608, case 732 and 31 689, case 131: a
///   square root that fails to factor below a damping of 1e-6 although
///   `H` is positive definite (its least curvature 3.4e-8 in the damping
///   metric), so the damped steps crept at 3% a step; the step is now
///   refined towards the undamped one (`NewtonMatrix::refine`);
/// - close keys' sweep of seed 7 932, case 560 (a thin plate's closed loop
///   of three approximated keys, two 2e-9 apart): the pinned square root of
///   a loop without an interpolated key missed its steps, each gaining 1.4
///   times its model, linearly, on every grid (30 iterations without
///   converging on the second); its step is now refined too, in the loop's
///   own coordinates;
/// - close keys' sweeps of seeds 110 879, case 772, and 205 907, case 663
///   (E1 alone, formed, pairs 1.1e-9 and 1.2e-9 apart): certified at
///   4e-16 and 1.4e-15, they went on taking steps of 1e-7 to 1e-5 rad along
///   directions of curvature far below the rest, each gaining 1e-17 to
///   1e-25 of the objective, to the cap; a step whose gain is below the
///   objective's last digit at a certified iterate now ends the run.
#[test]
fn jobs_other_seeds_found_failing_converge() {
    for (seed, close, case) in [
        (47_527, false, 218),
        (39_608, true, 732),
        (31_689, true, 131),
        (7_932, true, 560),
        (110_879, true, 772),
        (205_907, true, 663),
    ] {
        let mut rng = Rng(seed);
        let (label, job) = (0..=case)
            .map(|_| sweep_job(&mut rng, close))
            .last()
            .expect("a job");
        let solution = solved(&job);
        if let Err(e) = check(&solution, &format!("seed {seed} case {case}: {label}")) {
            panic!("{e}");
        }
    }
}
