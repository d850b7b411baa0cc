//! Accuracy on demand (issue 8, part 2): every answer's estimated
//! discretization error is never below the true error, and
//! `discretization.accuracy` meets its target against a continuous reference
//! computed here independently (Richardson extrapolation of two very fine
//! grids of the second-order scheme).

mod motion_support;

use motion_design::motion::{Closure, Control, Discretization, Problem, Reason, Solution, solve};
use motion_design::schema::{Limits, parse_job};
use motion_support::*;

fn solved(problem: &Problem) -> Solution {
    solve(problem, &mut Control::default()).expect("a valid job")
}

fn with_steps(problem: &Problem, steps: usize) -> Problem {
    Problem {
        discretization: Discretization::StepsPerInterval(steps),
        max_nodes: 1_000_000,
        ..problem.clone()
    }
}

/// The continuous minimizer's objective: Richardson on `steps` and
/// `2 steps` per interval, whose error falls like `h^4`.
fn reference_objective(problem: &Problem, steps: usize) -> f64 {
    let coarse = solved(&with_steps(problem, steps)).energies.objective;
    let fine = solved(&with_steps(problem, 2 * steps)).energies.objective;
    fine + (fine - coarse) / 3.0
}

fn example(name: &str) -> Problem {
    let path = format!("{}/examples/{name}.json", env!("CARGO_MANIFEST_DIR"));
    let bytes = std::fs::read(&path).unwrap();
    parse_job(&bytes, &Limits::default())
        .unwrap_or_else(|p| panic!("{}", p.to_json()))
        .problem()
        .clone()
}

/// A closed E2 motion through 5 random keys, turning at most 1 rad between
/// keys (with larger turns the coarsest grids can find another local
/// minimum than the fine ones: no estimate from grids can see that).
fn closed_five() -> Problem {
    let mut rng = Rng(5);
    let points = random_points(&mut rng, 5);
    let keys = random_keys(&mut rng, 5, 1.0);
    let period = keys[4].time - keys[0].time + 1.0;
    problem(&points, keys, E2, Some(period), 32)
}

fn test_set() -> Vec<(String, Problem)> {
    let mut set = vec![
        ("fig2".to_string(), example("fig2-e2")),
        ("fig1 tension".to_string(), example("fig1-tension")),
        ("closed five".to_string(), closed_five()),
    ];
    for (seed, closed, energy) in [
        (91, false, E1),
        (
            92,
            true,
            EnergyWeights {
                e3: 0.0,
                e2: 1.0,
                e1: 0.5,
            },
        ),
        (93, false, E2),
    ] {
        let mut rng = Rng(seed);
        let points = random_points(&mut rng, 4);
        let mut keys = random_keys(&mut rng, 4, 2.0);
        keys[1].weight = Some(5.0);
        let period = closed.then(|| keys[3].time - keys[0].time + 1.0);
        set.push((
            format!("seed {seed}"),
            problem(&points, keys, energy, period, 16),
        ));
    }
    set
}

use motion_design::motion::EnergyWeights;

#[test]
fn the_estimated_error_is_never_overconfident() {
    for (name, base) in test_set() {
        let reference = reference_objective(&base, 1024);
        let finest = solved(&with_steps(&base, 2048));
        for steps in [4, 8, 16, 32, 64] {
            let solution = solved(&with_steps(&base, steps));
            let estimate = solution
                .estimated_error
                .unwrap_or_else(|| panic!("{name}: an estimate at {steps} steps"));
            let true_objective = (solution.energies.objective - reference).abs() / reference.abs();
            assert!(
                estimate.objective >= true_objective,
                "{name} {steps} steps: objective estimate {:e} below the true {:e}",
                estimate.objective,
                true_objective
            );
            // The motion against the 2048-step one at the nodes (whose own
            // error is (steps / 2048)^2 of this one's).
            let true_rotation = solution
                .grid
                .times
                .iter()
                .zip(&solution.nodes)
                .map(|(&t, pose)| finest.sample(t).pose.rotation.angle_to(&pose.rotation))
                .fold(0.0, f64::max);
            assert!(
                estimate.rotation >= true_rotation,
                "{name} {steps} steps: rotation estimate {:e} below the true {:e}",
                estimate.rotation,
                true_rotation
            );
            // And not wildly above: within a factor 30 where the error is
            // well above rounding.
            if true_objective > 1e-10 {
                assert!(
                    estimate.objective < 30.0 * true_objective,
                    "{name} {steps}: {:e} vs {true_objective:e}",
                    estimate.objective
                );
            }
        }
    }
}

#[test]
fn one_step_per_interval_is_estimated_from_two() {
    let base = with_steps(&closed_five(), 1);
    let solution = solved(&base);
    let estimate = solution.estimated_error.expect("an estimate");
    let reference = reference_objective(&closed_five(), 1024);
    let true_objective = (solution.energies.objective - reference).abs() / reference;
    assert!(
        estimate.objective >= true_objective,
        "{estimate:?} vs {true_objective:e}"
    );
}

#[test]
fn the_accuracy_mode_meets_its_target_in_few_nodes() {
    for (name, base, max_nodes) in [
        ("fig2", example("fig2-e2"), 10_000),
        ("closed five", closed_five(), 10_000),
    ] {
        let reference = reference_objective(&base, 4096);
        for target in [1e-4, 1e-6] {
            let job = Problem {
                discretization: Discretization::Accuracy(target),
                ..base.clone()
            };
            let solution = solved(&job);
            let estimate = solution.estimated_error.expect("an estimate");
            let error = (solution.energies.objective - reference).abs() / reference;
            eprintln!(
                "{name} at {target:e}: {} nodes, error {error:e}, estimate {:e}",
                solution.grid.len(),
                estimate.objective
            );
            assert!(
                estimate.objective <= target,
                "{name} {target}: {estimate:?}"
            );
            assert!(error <= target, "{name} {target}: error {error:e}");
            assert!(
                error <= estimate.objective,
                "{name} {target}: overconfident"
            );
            assert!(
                solution.grid.len() <= max_nodes,
                "{name} {target}: {} nodes",
                solution.grid.len()
            );
        }
    }
}

#[test]
fn the_accuracy_mode_stops_at_the_node_cap_with_its_estimate() {
    let mut job = closed_five();
    job.discretization = Discretization::Accuracy(1e-13);
    job.max_nodes = 2_000;
    let solution = solved(&job);
    assert!(solution.grid.len() <= 2_000);
    let estimate = solution.estimated_error.expect("an estimate");
    assert!(estimate.objective > 1e-13, "{estimate:?}");
    assert!(matches!(job.closure, Closure::Closed { .. }));
}

/// An estimate is the difference of two optima: an answer whose run ends at
/// the iteration cap carries none, and one whose half grid's run ended
/// there is estimated from the half grid solved again from the answer, as
/// if that run had converged (in the sweep of `tests/motion_robust.rs`, two
/// capped runs crawling side by side were estimated 0.87 rad off where the
/// answer was 2.8 rad from the optimum).
#[test]
fn an_estimate_comes_from_converged_grids_only() {
    let mut rng = Rng(5);
    for closed in [true, false] {
        let points = random_points(&mut rng, 4);
        let keys = random_keys(&mut rng, 4, 3.0);
        let period = closed.then(|| keys[3].time - keys[0].time + 1.0);
        let job = problem(&points, keys, E2, period, 16);
        let capped = |problem: &Problem, cap: usize| {
            let control = &mut Control {
                max_iterations: cap,
                ..Control::default()
            };
            solve(problem, control).unwrap()
        };
        // The accuracy mode: a grid that ends at the cap is the answer as
        // it stands, its energies its own (the last iterate's objective)
        // rather than extrapolated.
        let to_accuracy = Problem {
            discretization: Discretization::Accuracy(1e-6),
            ..job.clone()
        };
        let stopped_short = capped(&to_accuracy, 1);
        assert_eq!(stopped_short.convergence.reason, Reason::MaxIterations);
        assert!(stopped_short.estimated_error.is_none(), "closed {closed}");
        let last = stopped_short.convergence.history.last().expect("a history");
        assert_eq!(
            stopped_short.energies.objective, last.objective,
            "closed {closed}"
        );
        let uncapped = solved(&job);
        let reference = uncapped.estimated_error.expect("an estimate");
        let unconverged = capped(&job, 1);
        assert_eq!(unconverged.convergence.reason, Reason::MaxIterations);
        assert!(unconverged.estimated_error.is_none(), "closed {closed}");
        // The caps where the half grid's run stops short (it needs more
        // iterations from the initial guess, as the uncapped run counts
        // them) and the answer's converges (its start is the half grid's
        // motion, near the answer's optimum).
        let half_needs = uncapped.convergence.coarse_iterations;
        let caps: Vec<usize> = (2..half_needs)
            .filter(|&cap| capped(&job, cap).convergence.converged)
            .collect();
        assert!(!caps.is_empty(), "closed {closed}: no such cap");
        for cap in caps {
            let answer = capped(&job, cap);
            let estimate = answer
                .estimated_error
                .unwrap_or_else(|| panic!("closed {closed} cap {cap}: an estimate"));
            // The same optima as the uncapped run's, to their tolerance
            // (measured within 1e-10; from the half grid as it stopped,
            // 1.8e-6 off).
            for (a, b, what) in [
                (estimate.objective, reference.objective, "objective"),
                (estimate.rotation, reference.rotation, "rotation"),
                (estimate.translation, reference.translation, "translation"),
            ] {
                assert!(
                    (a - b).abs() <= 1e-8 * b.abs(),
                    "closed {closed} cap {cap}: {what} {a:e} vs {b:e}"
                );
            }
        }
    }
}
