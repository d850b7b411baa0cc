//! The Newton iteration on random problems (quadratic convergence, as issue 2
//! requires), and the approximation weights' meaning: large weights approach
//! interpolation, small ones trade fit for a lower E2.

mod motion_support;

use motion_design::motion::{Control, EnergyWeights, Problem, Reason, Solution, solve};
use motion_support::Rng;
use motion_support::*;
use proptest::prelude::*;

/// The largest `step_{k+1} / step_k^2` (1/rad) a quadratic endgame may show.
/// It depends on the problem; fine grids now start from the solution on the
/// grid of half their steps (the error estimate's), so their first steps
/// are already small (1e-5 rad), where the measured constants reach about
/// 300. A linear history at rate 0.1 shows 10^4 there.
const MAX_NEWTON_CONSTANT: f64 = 500.0;

/// Steps of the history that were taken (rejected trials report 0).
fn taken_steps(solution: &Solution) -> Vec<f64> {
    solution
        .convergence
        .history
        .iter()
        .map(|h| h.step)
        .filter(|s| *s > 0.0)
        .collect()
}

/// The largest `step_{k+1} / step_k^2` in the endgame: the final run of
/// shrinking steps (earlier small steps may be the slow start of an escape
/// from near a saddle, where the Hessian is indefinite), over steps well
/// above rounding (a >= 1e-5, so C a^2 >= 1e-8 for C near 1) and small
/// enough to be in Newton's basin (a <= 1e-2).
fn newton_constant(steps: &[f64]) -> f64 {
    let start = (1..steps.len())
        .rev()
        .find(|&i| steps[i] > steps[i - 1])
        .unwrap_or(0);
    steps[start..]
        .windows(2)
        .filter(|w| (1e-5..=1e-2).contains(&w[0]))
        .map(|w| w[1] / (w[0] * w[0]))
        .fold(0.0, f64::max)
}

/// Checks the end of a Newton history: converged by the tolerance, and the
/// last steps shrinking quadratically.
fn assert_quadratic(solution: &Solution, label: &str) -> Result<(), TestCaseError> {
    let c = &solution.convergence;
    prop_assert_eq!(c.reason, Reason::Tolerance, "{}: {:#?}", label, c.history);
    prop_assert!(c.converged);
    let steps = taken_steps(solution);
    prop_assert!(!steps.is_empty() || c.iterations == 0, "{}", label);
    // In the quadratic regime a step is at most C times the square of the one
    // before (C is about 4 to 6 on most of these problems).
    let constant = newton_constant(&steps);
    prop_assert!(
        constant <= MAX_NEWTON_CONSTANT,
        "{}: step_k+1 / step_k^2 = {:e}: {:?}",
        label,
        constant,
        steps
    );
    // And it is reached quickly: from the first step below 1e-3 to the end
    // takes at most three more steps above the rounding floor (linear
    // convergence at rate 0.1 would need seven). Steps at the floor are
    // wasted but not slow convergence; the 1500-problem sweep below counts them.
    if let Some(first) = steps.iter().position(|s| *s < 1e-3) {
        let more = steps[first + 1..].iter().filter(|s| **s > 1e-14).count();
        prop_assert!(
            more <= 3,
            "{}: {} steps after the first below 1e-3: {:?}",
            label,
            more,
            steps
        );
    }
    prop_assert!(c.constraint_violation < 1e-13, "{}", label);
    Ok(())
}

fn random_problem(
    seed: u64,
    key_count: usize,
    closed: bool,
    energy: EnergyWeights,
    approximated: &[Option<f64>],
    steps: usize,
) -> (Points, Problem) {
    let mut rng = Rng(seed);
    let points = random_points(&mut rng, 3 + (seed % 4) as usize);
    let mut keys = random_keys(&mut rng, key_count, 3.0);
    for (key, weight) in keys.iter_mut().zip(approximated) {
        key.weight = *weight;
    }
    let span = keys[key_count - 1].time - keys[0].time;
    let period = closed.then(|| span + 0.5 + 0.5 * (rng.uniform() + 1.0));
    let problem = problem(&points, keys, energy, period, steps);
    (points, problem)
}

fn energy_strategy() -> impl Strategy<Value = EnergyWeights> {
    prop_oneof![
        (0.1..10.0f64).prop_map(|e2| EnergyWeights {
            e3: 0.0,
            e2,
            e1: 0.0
        }),
        (0.1..10.0f64).prop_map(|e1| EnergyWeights {
            e3: 0.0,
            e2: 0.0,
            e1
        }),
        (0.1..10.0f64, 0.01..10.0f64).prop_map(|(e2, e1)| EnergyWeights { e3: 0.0, e2, e1 }),
    ]
}

fn key_weight_strategy() -> impl Strategy<Value = Option<f64>> {
    prop_oneof![
        2 => Just(None),
        1 => (-1.0..4.0f64).prop_map(|l| Some(10f64.powf(l))),
    ]
}

proptest! {
    // A fixed seed keeps CI deterministic; the 1500-problem sweep below
    // covers breadth (it found the saddle and damped-endgame cases, now fixed).
    #![proptest_config(ProptestConfig {
        cases: 16,
        rng_seed: proptest::test_runner::RngSeed::Fixed(20_240_611),
        failure_persistence: None,
        ..ProptestConfig::default()
    })]

    #[test]
    fn newton_converges_quadratically_on_random_problems(
        seed in any::<u64>(),
        key_count in 2usize..=5,
        closed in any::<bool>(),
        energy in energy_strategy(),
        weights in proptest::collection::vec(key_weight_strategy(), 5),
        steps in 6usize..=24,
    ) {
        let (points, problem) = random_problem(seed, key_count, closed, energy, &weights, steps);
        let solution = solve(&problem, &mut Control::default()).expect("a well-posed problem");
        let label = format!("seed {seed} keys {key_count} closed {closed} {energy:?} {weights:?} steps {steps}");
        assert_quadratic(&solution, &label)?;
        // Converged means optimal: the force systems recomputed here balance,
        // relative to the imbalance a unit rotation of one node would cause
        // (its stiffness, `2 (e2 6/h^3 + e1 2/h + rho) tr(J)`, per dual length h).
        let nodes = Nodes::of(&solution, period_of(&problem));
        let (force, moment) =
            max_imbalance(&points, &nodes, energy, &problem.keys, &solution.nodes);
        let (m, _, j) = moments(&points);
        let h = nodes.steps.iter().cloned().fold(f64::INFINITY, f64::min);
        let rho = weights.iter().flatten().fold(0.0, |a: f64, w| a.max(*w));
        let scale = 2.0 * (energy.e2 * 6.0 / h.powi(3) + energy.e1 * 2.0 / h + rho) / h;
        prop_assert!(moment < 1e-12 * scale * j.trace(), "{}: moment {:e}, scale {:e}", label, moment, scale);
        prop_assert!(force < 1e-12 * scale * m, "{}: force {:e}, scale {:e}", label, force, scale);
        // Interpolated keys are hit exactly.
        for (key, d) in problem.keys.iter().zip(&solution.key_deviations) {
            if key.weight.is_none() {
                prop_assert!(*d < 1e-12, "{}: deviation {:e}", label, d);
            }
        }
    }
}

#[test]
fn quadratic_convergence_check_rejects_a_linear_history() {
    // The step test above can fail: a linearly converging history (each step
    // a tenth of the one before) violates it, a quadratic one passes.
    assert!(newton_constant(&[1e-1, 1e-2, 1e-3, 1e-4, 1e-5, 1e-6]) > MAX_NEWTON_CONSTANT);
    assert!(newton_constant(&[1e-1, 1e-2, 1e-4, 1e-8, 1e-15]) <= MAX_NEWTON_CONSTANT);
}

fn with_weights(problem: &Problem, weight: Option<f64>, which: &[usize]) -> Problem {
    let mut p = problem.clone();
    for &i in which {
        p.keys[i].weight = weight;
    }
    p
}

#[test]
fn approximation_weights_interpolate_as_they_grow_and_smooth_as_they_shrink() {
    for (seed, closed, which) in [
        (81, false, vec![0, 1, 2, 3, 4]),
        (82, true, vec![1, 3]),
        (83, false, vec![0, 2, 4]),
    ] {
        let mut rng = Rng(seed);
        let points = random_points(&mut rng, 5);
        let keys = random_keys(&mut rng, 5, 2.0);
        let period = closed.then(|| keys[4].time - keys[0].time + 1.0);
        let base = problem(&points, keys, E2, period, 16);
        let interpolated = solved(&base);
        let deviation = |s: &Solution| -> f64 {
            which
                .iter()
                .map(|&i| s.key_deviations[i].powi(2))
                .sum::<f64>()
                .sqrt()
        };
        let rhos = [1e-2, 1e-1, 1.0, 10.0, 1e2, 1e4, 1e6];
        let runs: Vec<Solution> = rhos
            .iter()
            .map(|&rho| solved(&with_weights(&base, Some(rho), &which)))
            .collect();
        for (i, w) in runs.windows(2).enumerate() {
            let (a, b) = (&w[0], &w[1]);
            // A stronger pull: E2 does not drop, the deviation does not grow
            // (the penalty method's monotonicity, for minimizers).
            assert!(
                b.energies.e2 >= a.energies.e2 * (1.0 - 1e-9),
                "seed {seed} rho {}: E2 {} after {}",
                rhos[i + 1],
                b.energies.e2,
                a.energies.e2
            );
            assert!(deviation(b) <= deviation(a) * (1.0 + 1e-9) + 1e-15);
        }
        for s in &runs {
            // Never more E2 than interpolation, and never a higher objective
            // (the interpolating motion is admissible with zero fit).
            assert!(s.energies.e2 <= interpolated.energies.e2 * (1.0 + 1e-9));
            assert!(s.energies.objective <= interpolated.energies.objective * (1.0 + 1e-9));
        }
        // Small weights: a markedly smoother motion that misses the keys.
        assert!(
            runs[0].energies.e2 < 0.5 * interpolated.energies.e2,
            "seed {seed}"
        );
        assert!(
            deviation(&runs[0]) > 1e-1,
            "seed {seed}: {}",
            deviation(&runs[0])
        );
        // Large weights: the deviation falls like 1 / rho ...
        let (d4, d6) = (deviation(&runs[5]), deviation(&runs[6]));
        assert!(
            d6 < 1e-4 && (50.0..200.0).contains(&(d4 / d6)),
            "seed {seed}: {d4} {d6}"
        );
        // ... and the motion approaches the interpolating one.
        let far = runs[6]
            .nodes
            .iter()
            .zip(&interpolated.nodes)
            .map(|(a, b)| distance_squared(&points, a, b).sqrt())
            .fold(0.0, f64::max);
        assert!(far < 1e-4, "seed {seed}: {far}");
        let e2 = interpolated.energies.e2;
        assert!((runs[6].energies.e2 - e2).abs() < 1e-4 * e2);
    }
}

/// One random problem of the sweep below, with its description.
fn sweep_case(rng: &mut Rng) -> (String, Problem) {
    let seed = rng.next_u64();
    let key_count = 2 + (rng.next_u64() % 4) as usize;
    let closed = rng.next_u64().is_multiple_of(2);
    let energy = random_energy(rng);
    let weights: Vec<Option<f64>> = (0..5)
        .map(|_| {
            rng.next_u64()
                .is_multiple_of(3)
                .then(|| 10f64.powf(-1.0 + 2.5 * (rng.uniform() + 1.0)))
        })
        .collect();
    let steps = 6 + (rng.next_u64() % 19) as usize;
    let (_, problem) = random_problem(seed, key_count, closed, energy, &weights, steps);
    let label = format!(
        "seed {seed} keys {key_count} closed {closed} {energy:?} {weights:?} steps {steps}"
    );
    (label, problem)
}

/// Solves problems `cases` of the deterministic sweep; describes each that
/// does not converge by the tolerance, whose endgame is not quadratic, or that
/// spends more than one step at the rounding floor (below 1e-14).
fn sweep(cases: std::ops::Range<usize>) -> Vec<String> {
    let mut rng = Rng(12345);
    let mut failures = Vec::new();
    for case in 0..cases.end {
        let (label, problem) = sweep_case(&mut rng);
        if case < cases.start {
            continue;
        }
        let solution = solve(&problem, &mut Control::default()).expect("a well-posed problem");
        if solution.convergence.reason != Reason::Tolerance {
            failures.push(format!(
                "case {case} ({label}): {:?} after {} iterations, gradient norm {:e}",
                solution.convergence.reason,
                solution.convergence.iterations,
                solution.convergence.gradient_norm
            ));
            continue;
        }
        let steps = taken_steps(&solution);
        let c = newton_constant(&steps);
        let floor = steps.iter().filter(|s| **s < 1e-14).count();
        if c > MAX_NEWTON_CONSTANT || floor > 1 {
            failures.push(format!(
                "case {case} ({label}): C {c:.3e}, {floor} steps below 1e-14, {} iterations: {steps:?}",
                solution.convergence.iterations
            ));
        }
    }
    failures
}

#[test]
fn newton_endgame_is_quadratic_on_300_random_problems() {
    // The solver at 34a6a6c failed 44 of these: its damping decayed only
    // tenfold per step and had to reach exactly 0 before the stopping rule
    // applied, so endgames ran damped (superlinear, C up to 250) and wasted
    // steps at the rounding floor.
    let failures = sweep(0..300);
    assert!(
        failures.is_empty(),
        "{} problems:\n{}",
        failures.len(),
        failures.join("\n")
    );
}

#[test]
fn newton_endgame_is_quadratic_on_1500_random_problems() {
    let failures = sweep(300..1500);
    assert!(
        failures.is_empty(),
        "{} problems:\n{}",
        failures.len(),
        failures.join("\n")
    );
}

#[test]
fn newton_escapes_a_saddle_within_the_default_iteration_cap() {
    let energy = EnergyWeights {
        e3: 0.0,
        e2: 7.441862783627305,
        e1: 0.010490837621641961,
    };
    let weights = [
        Some(0.16296586281231942),
        None,
        Some(4431.3022067853735),
        None,
        None,
    ];
    let (_, problem) = random_problem(5610440164305650076, 3, true, energy, &weights, 12);
    let solution = solve(&problem, &mut Control::default()).expect("a well-posed problem");
    assert_eq!(
        solution.convergence.reason,
        Reason::Tolerance,
        "{} iterations, gradient norm {:e}",
        solution.convergence.iterations,
        solution.convergence.gradient_norm
    );
}

#[test]
fn newton_endgame_is_quadratic_on_a_small_closed_motion() {
    // Found by proptest against the solver at 34a6a6c (damped endgame: steps
    // 7.3e-4, 3.8e-6, 2.1e-9, 1.2e-13, then 5.4e-16 and 2.8e-16 three times).
    let energy = EnergyWeights {
        e3: 0.0,
        e2: 2.166024092602697,
        e1: 0.01,
    };
    let (_, problem) = random_problem(838757737322218696, 2, true, energy, &[None; 5], 6);
    let solution = solved(&problem);
    let steps = taken_steps(&solution);
    assert!(newton_constant(&steps) <= MAX_NEWTON_CONSTANT, "{steps:?}");
    assert!(
        steps.iter().filter(|s| **s < 1e-14).count() <= 1,
        "{steps:?}"
    );
}

#[test]
fn newton_endgame_is_quadratic_on_a_fine_strongly_curved_closed_motion() {
    // Closed, cut at an interpolated key next to a 90 000-step run through a
    // weakly pinned key: without its cut's penalty rows the banded part of
    // the square-root solve was indefinite at the optimum (damping never
    // reached zero and the run stopped at max_iterations).
    let energy = EnergyWeights {
        e3: 0.0,
        e2: 1.764876862709765,
        e1: 0.02968782723284127,
    };
    let weights = [Some(0.36544985969301585), None, None, None, None];
    let (_, mut problem) = random_problem(15985658026365446380, 3, true, energy, &weights, 30_000);
    problem.max_nodes = 1_000_000;
    let solution = solved(&problem);
    let steps = taken_steps(&solution);
    assert!(solution.convergence.iterations <= 3, "{steps:?}");
    // From the interpolated coarse motion each step is about the square of
    // the one before (above the rounding floor).
    // (The rounding floor of a 90 000-step run is near 1e-13 rad.)
    for pair in steps.windows(2).filter(|w| w[1] > 1e-12) {
        assert!(pair[1] <= 50.0 * pair[0] * pair[0], "{steps:?}");
    }
}
