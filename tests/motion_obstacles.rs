//! Obstacles (issue 10, part 1): the constrained motion checked against
//! mathematics computed here, not by the solver: clearances recomputed from
//! the feature points, the objective from the feature points' paths
//! (`motion_support`), the KKT conditions by finite differences, and a
//! small dense interior-point reference solver.

mod motion_support;

use motion_design::motion::{
    Control, EnergyWeights, Key, Obstacle, Obstacles, Pose, Problem, ProblemError, Reason, Refine,
    Solution, solve,
};
use motion_support::{Nodes, Points, fixed_nodes, gripper_points, objective, problem};
use nalgebra::{DMatrix, DVector, UnitQuaternion, Vector3};

fn key(time: f64, translation: Vector3<f64>, angle: f64) -> Key {
    Key {
        time,
        pose: Pose::new(
            UnitQuaternion::from_scaled_axis(Vector3::z() * angle),
            translation,
        ),
        weight: None,
        twist: None,
    }
}

/// The seed's gripper at a third of its size.
fn small_gripper() -> Points {
    gripper_points()
        .into_iter()
        .map(|(p, w)| (p * 0.3, w))
        .collect()
}

fn sphere(center: [f64; 3], radius: f64) -> Obstacle {
    Obstacle::Sphere {
        center: Vector3::from(center),
        radius,
    }
}

/// A straight E2 motion along x, through a sphere a little below its line.
fn through_sphere(steps: usize) -> Problem {
    through_sphere_with(&small_gripper(), steps)
}

/// [`through_sphere`] with the body of `points`.
fn through_sphere_with(points: &Points, steps: usize) -> Problem {
    let keys = vec![
        key(0.0, Vector3::new(-3.0, 0.0, 0.0), 0.0),
        key(2.0, Vector3::new(3.0, 0.0, 0.0), 1.0),
    ];
    let mut p = problem(points, keys, EnergyWeights::default(), None, steps);
    p.obstacles = Obstacles {
        shapes: vec![sphere([0.0, -0.2, 0.0], 1.0)],
        radii: vec![],
        refine: None,
    };
    p
}

/// The clearance of a ball of radius `r` at `x`, written from each shape's
/// definition (not the crate's code).
fn clearance(obstacle: &Obstacle, x: &Vector3<f64>, r: f64) -> f64 {
    match obstacle {
        Obstacle::Sphere { center, radius } => (x - center).norm() - radius - r,
        Obstacle::HalfSpace { point, normal } => (x - point).dot(normal) / normal.norm() - r,
        Obstacle::Box {
            center,
            half_extents,
            rotation,
        } => {
            let y = rotation.inverse() * (x - center);
            let d = Vector3::new(
                y.x.abs() - half_extents.x,
                y.y.abs() - half_extents.y,
                y.z.abs() - half_extents.z,
            );
            let outside = Vector3::new(d.x.max(0.0), d.y.max(0.0), d.z.max(0.0)).norm();
            let inside = d.x.max(d.y).max(d.z).min(0.0);
            outside + inside - r
        }
    }
}

/// Every (node, point, obstacle) clearance of a set of node poses.
fn node_clearances(problem: &Problem, poses: &[Pose]) -> Vec<Vec<f64>> {
    poses
        .iter()
        .map(|pose| {
            let mut out = Vec::new();
            for (j, (p, _)) in problem.body.feature_points().iter().enumerate() {
                let x = pose.rotation * p + pose.translation;
                for o in &problem.obstacles.shapes {
                    out.push(clearance(o, &x, problem.obstacles.radius(j)));
                }
            }
            out
        })
        .collect()
}

fn smallest(values: &[Vec<f64>]) -> f64 {
    values
        .iter()
        .flatten()
        .copied()
        .fold(f64::INFINITY, f64::min)
}

fn solved(problem: &Problem) -> Solution {
    let solution = solve(problem, &mut Control::default()).expect("a well-posed problem");
    assert_eq!(
        solution.convergence.reason,
        Reason::Tolerance,
        "{:#?}",
        solution.clearance
    );
    solution
}

fn without_obstacles(problem: &Problem) -> Problem {
    Problem {
        obstacles: Obstacles::default(),
        refinement: Vec::new(),
        ..problem.clone()
    }
}

fn points_of(problem: &Problem) -> Points {
    problem.body.feature_points().to_vec()
}

/// The reference objective of node poses (feature-point paths, seed eq. 2).
fn reference_objective(problem: &Problem, times: &[f64], poses: &[Pose]) -> f64 {
    let nodes = Nodes::new(times, None);
    objective(
        &points_of(problem),
        &nodes,
        problem.energy,
        &problem.keys,
        poses,
    )
}

/// Node `k`'s pose moved by `z = (dt, w)`: translation plus `dt`, rotation
/// times `exp(w)`.
fn moved(pose: &Pose, z: &[f64]) -> Pose {
    Pose::new(
        pose.rotation * UnitQuaternion::from_scaled_axis(Vector3::new(z[3], z[4], z[5])),
        pose.translation + Vector3::new(z[0], z[1], z[2]),
    )
}

/// The poses with the free nodes moved by `z` (six numbers per free node).
fn apply(poses: &[Pose], free: &[usize], z: &DVector<f64>) -> Vec<Pose> {
    let mut out = poses.to_vec();
    for (f, &k) in free.iter().enumerate() {
        out[k] = moved(&poses[k], &z.as_slice()[6 * f..6 * f + 6]);
    }
    out
}

/// Central-difference gradient of `f` at 0 in `n` unknowns.
fn gradient(f: &dyn Fn(&DVector<f64>) -> f64, n: usize, h: f64) -> DVector<f64> {
    DVector::from_fn(n, |i, _| {
        let mut plus = DVector::zeros(n);
        plus[i] = h;
        (f(&plus) - f(&-plus.clone())) / (2.0 * h)
    })
}

/// The KKT conditions at a solver's answer, checked by finite differences
/// of the reference objective and of the clearances recomputed here: the
/// constraints with clearance below `1e-9` are active, their multipliers
/// solve `grad F = J^T lambda` in the least-squares sense; they must be
/// non-negative and leave no residual. Returns the multipliers.
fn assert_kkt(problem: &Problem, solution: &Solution) -> Vec<f64> {
    let times = &solution.grid.times;
    let nodes = Nodes::new(times, None);
    let fixed = fixed_nodes(&nodes, &problem.keys);
    let free: Vec<usize> = (0..times.len()).filter(|&k| !fixed[k]).collect();
    let poses = solution.nodes.clone();
    let n = 6 * free.len();
    let f = |z: &DVector<f64>| reference_objective(problem, times, &apply(&poses, &free, z));
    let g = gradient(&f, n, 1e-6);
    let clearances = node_clearances(problem, &poses);
    let pairs = problem.obstacles.shapes.len();
    let mut rows = Vec::new();
    for (fi, &k) in free.iter().enumerate() {
        for (i, &c) in clearances[k].iter().enumerate() {
            if c < 1e-9 {
                let (j, o) = (i / pairs, i % pairs);
                let p = problem.body.feature_points()[j].0;
                let r = problem.obstacles.radius(j);
                let obstacle = &problem.obstacles.shapes[o];
                let local = |z: &DVector<f64>| {
                    let pose = moved(&poses[k], &z.as_slice()[6 * fi..6 * fi + 6]);
                    clearance(obstacle, &(pose.rotation * p + pose.translation), r)
                };
                rows.push(gradient(&local, n, 1e-6));
            }
        }
    }
    assert!(!rows.is_empty(), "some constraint is active");
    let jt = DMatrix::from_columns(&rows);
    let lambda = jt
        .clone()
        .svd(true, true)
        .solve(&g, 1e-12)
        .expect("least squares");
    let residual = (&g - &jt * &lambda).norm();
    assert!(
        residual < 1e-5 * g.norm(),
        "Lagrangian gradient {residual} vs objective gradient {}",
        g.norm()
    );
    let largest = lambda.amax();
    for l in lambda.iter() {
        assert!(*l > -1e-5 * largest, "multipliers {lambda}");
    }
    lambda.iter().copied().collect()
}

#[test]
fn the_motion_that_passed_through_a_sphere_goes_around_it() {
    let p = through_sphere(16);
    let free = solved(&without_obstacles(&p));
    let before = node_clearances(&p, &free.nodes);
    assert!(
        smallest(&before) < -0.5,
        "the unconstrained motion passes through: {}",
        smallest(&before)
    );
    let around = solved(&p);
    let after = node_clearances(&p, &around.nodes);
    let least = smallest(&after);
    // Every node clear to rounding, and the constraint active (touching).
    assert!((-1e-12..1e-12).contains(&least), "least clearance {least}");
    let report = around.clearance.as_ref().expect("a clearance report");
    assert!((report.minimum - least).abs() < 1e-12, "{report:?}");
    assert!(report.active_constraints >= 1, "{report:?}");
    assert!(report.min_multiplier >= 0.0, "{report:?}");
    assert!(report.kkt_residual < 1e-10, "{report:?}");
    assert!(report.feasible);
    // It goes over the top (the sphere sits below the line): the middle
    // node's barycenter is above the sphere's center.
    let middle = around.body.barycenter_at(&around.nodes[8]);
    assert!(middle.y > 0.5, "{middle}");
    // Going around costs energy.
    assert!(around.energies.objective > free.energies.objective);
    assert_kkt(&p, &around);
}

/// A slender rod (its least inertia 3e-4 of its largest), whose steps
/// spin about its own axis apart from the rest (the split retraction, with
/// its spin term in every constraint's Hessian), goes around the sphere at
/// a KKT point too.
#[test]
fn a_slender_rod_goes_around_the_sphere_at_a_kkt_point() {
    let rod: Points = [
        [0.0, 0.0, 0.6],
        [0.0, 0.0, -0.6],
        [0.01, 0.0, 0.0],
        [-0.01, 0.0, 0.0],
    ]
    .iter()
    .map(|p| (Vector3::from(*p), 1.0))
    .collect();
    let p = through_sphere_with(&rod, 16);
    let free = solved(&without_obstacles(&p));
    assert!(smallest(&node_clearances(&p, &free.nodes)) < -0.2);
    let around = solved(&p);
    let least = smallest(&node_clearances(&p, &around.nodes));
    assert!((-1e-12..1e-12).contains(&least), "least clearance {least}");
    let report = around.clearance.as_ref().expect("a clearance report");
    assert!(report.active_constraints >= 1, "{report:?}");
    assert!(report.kkt_residual < 1e-10, "{report:?}");
    assert!(report.feasible);
    assert!(around.energies.objective > free.energies.objective);
    assert_kkt(&p, &around);
}

#[test]
fn inactive_obstacles_change_nothing() {
    let mut p = through_sphere(16);
    p.obstacles.shapes = vec![
        sphere([0.0, 5.0, 0.0], 1.0),
        Obstacle::HalfSpace {
            point: Vector3::new(0.0, 0.0, -2.0),
            normal: Vector3::new(0.0, 0.0, 3.0),
        },
        Obstacle::Box {
            center: Vector3::new(0.0, -4.0, 0.0),
            half_extents: Vector3::new(1.0, 0.5, 2.0),
            rotation: UnitQuaternion::from_scaled_axis(Vector3::new(0.3, 0.2, 0.1)),
        },
    ];
    let free = solved(&without_obstacles(&p));
    let constrained = solved(&p);
    assert_eq!(
        constrained.clearance.as_ref().unwrap().active_constraints,
        0
    );
    for (a, b) in free.nodes.iter().zip(&constrained.nodes) {
        assert!((a.translation - b.translation).amax() < 1e-12);
        assert!(a.rotation.angle_to(&b.rotation) < 1e-12);
    }
    let (a, b) = (free.energies.objective, constrained.energies.objective);
    assert!((a - b).abs() < 1e-12 * a, "{a} vs {b}");
}

const FLOOR: f64 = 0.2;
const BALL: f64 = 0.1;

/// Down to a key just above a floor, along it, and up again: the cubic
/// spline overshoots below the floor between the low keys.
fn over_a_floor(steps: usize) -> Problem {
    let keys = vec![
        key(0.0, Vector3::new(-2.0, 0.0, 2.0), 0.0),
        key(1.0, Vector3::new(-0.5, 0.0, 0.4), 0.3),
        key(2.0, Vector3::new(0.5, 0.0, 0.4), -0.3),
        key(3.0, Vector3::new(2.0, 0.0, 2.0), 0.0),
    ];
    let mut p = problem(
        &small_gripper(),
        keys,
        EnergyWeights::default(),
        None,
        steps,
    );
    p.obstacles = Obstacles {
        shapes: vec![Obstacle::HalfSpace {
            point: Vector3::new(0.0, 0.0, FLOOR),
            normal: Vector3::z(),
        }],
        radii: vec![BALL; 4],
        refine: None,
    };
    p
}

#[test]
fn a_half_space_keeps_every_ball_above_the_floor() {
    let p = over_a_floor(12);
    let (floor, radius) = (FLOOR, BALL);
    let height = |s: &Solution| {
        s.nodes
            .iter()
            .flat_map(|pose| {
                s.body
                    .feature_points()
                    .iter()
                    .map(move |(x, _)| (pose.rotation * x + pose.translation).z)
            })
            .fold(f64::INFINITY, f64::min)
    };
    let free = solved(&without_obstacles(&p));
    assert!(
        height(&free) < floor + radius - 0.01,
        "the spline dips: {}",
        height(&free)
    );
    let kept = solved(&p);
    assert!(
        height(&kept) >= floor + radius - 1e-12,
        "lowest ball center {}",
        height(&kept)
    );
    assert!(kept.clearance.as_ref().unwrap().active_constraints >= 1);
    assert_kkt(&p, &kept);
}

#[test]
fn a_closed_loop_keeps_clear_of_a_turned_box() {
    // A loop through four keys around a box whose corner pokes into it.
    let keys = vec![
        key(0.0, Vector3::new(2.0, 0.0, 0.0), 0.0),
        key(1.0, Vector3::new(0.0, 2.0, 0.0), 1.57),
        key(2.0, Vector3::new(-2.0, 0.0, 0.0), std::f64::consts::PI),
        key(3.0, Vector3::new(0.0, -2.0, 0.0), 4.71),
    ];
    let mut p = problem(
        &small_gripper(),
        keys,
        EnergyWeights::default(),
        Some(4.0),
        8,
    );
    p.obstacles = Obstacles {
        shapes: vec![Obstacle::Box {
            center: Vector3::new(1.2, 1.2, 0.0),
            half_extents: Vector3::new(0.4, 0.4, 0.4),
            rotation: UnitQuaternion::from_scaled_axis(Vector3::z() * 0.785),
        }],
        radii: vec![0.05; 4],
        refine: None,
    };
    let free = solved(&without_obstacles(&p));
    assert!(smallest(&node_clearances(&p, &free.nodes)) < -0.05);
    let kept = solved(&p);
    let least = smallest(&node_clearances(&p, &kept.nodes));
    assert!((-1e-12..1e-9).contains(&least), "least clearance {least}");
}

#[test]
fn a_key_inside_an_obstacle_is_refused_with_its_depth() {
    let mut p = through_sphere(8);
    p.obstacles.shapes = vec![sphere([3.0, 0.0, 0.0], 0.5)];
    let errors = solve(&p, &mut Control::default()).unwrap_err();
    // The key's origin is at the center: the point farthest from it (the
    // fourth, 0.27 away) is deepest at... every point is inside; the
    // deepest is the one nearest the center.
    let nearest = p
        .body
        .feature_points()
        .iter()
        .map(|(x, _)| (p.keys[1].pose.rotation * x).norm())
        .fold(f64::INFINITY, f64::min);
    let expected = 0.5 - nearest;
    match errors.as_slice() {
        [
            ProblemError::KeyCollides {
                key: 1,
                obstacle: 0,
                depth,
                ..
            },
        ] => assert!((depth - expected).abs() < 1e-12, "{depth} vs {expected}"),
        other => panic!("{other:?}"),
    }
}

/// Central-difference Hessian of `f` at 0 in `n` unknowns.
fn hessian(f: &dyn Fn(&DVector<f64>) -> f64, n: usize, h: f64) -> DMatrix<f64> {
    let mut out = DMatrix::zeros(n, n);
    for i in 0..n {
        let mut e = DVector::zeros(n);
        e[i] = h;
        let gp = gradient(&|z: &DVector<f64>| f(&(z + &e)), n, h);
        let gm = gradient(&|z: &DVector<f64>| f(&(z - &e)), n, h);
        out.set_column(i, &((gp - gm) / (2.0 * h)));
    }
    (&out + out.transpose()) * 0.5
}

/// A small dense reference solver on the free nodes' `(dt, w)`, with
/// finite-difference derivatives of the reference objective and of the
/// clearances written here: log-barrier Newton (`mu` 1e-2, then 1e-3) from
/// a feasible start to find the active constraints, then sequential
/// quadratic programming on them (Newton on the KKT system, dense LU) to
/// the constrained minimum. Returns the objective and the multipliers.
fn reference_minimum(problem: &Problem, times: &[f64], start: Vec<Pose>) -> (f64, Vec<f64>) {
    let nodes = Nodes::new(times, None);
    let fixed = fixed_nodes(&nodes, &problem.keys);
    let free: Vec<usize> = (0..times.len()).filter(|&k| !fixed[k]).collect();
    let n = 6 * free.len();
    let pairs = problem.obstacles.shapes.len();
    let mut poses = start;
    let barrier = |poses: &[Pose], mu: f64| -> f64 {
        let mut b = 0.0;
        for (k, row) in node_clearances(problem, poses).iter().enumerate() {
            if fixed[k] {
                continue;
            }
            for c in row {
                if *c <= 0.0 {
                    return f64::NAN;
                }
                b -= c.ln();
            }
        }
        reference_objective(problem, times, poses) + mu * b
    };
    for mu in [1e-2, 1e-3] {
        for _ in 0..200 {
            let f = |z: &DVector<f64>| barrier(&apply(&poses, &free, z), mu);
            let g = gradient(&f, n, 1e-6);
            let h = hessian(&f, n, 1e-5);
            // Levenberg damping where the Hessian is not positive definite.
            let mut tau = 0.0;
            let scale = h.diagonal().amax();
            let step = loop {
                let damped = &h + DMatrix::identity(n, n) * tau;
                if let Some(ch) = damped.cholesky() {
                    break Some(ch.solve(&-&g));
                }
                tau = if tau == 0.0 { 1e-8 * scale } else { tau * 10.0 };
                if tau.is_nan() || tau >= 1e20 * scale {
                    break None;
                }
            };
            let Some(step) = step.filter(|s| s.iter().all(|v| v.is_finite())) else {
                break;
            };
            if -g.dot(&step) < 1e-9 {
                break;
            }
            let current = f(&DVector::zeros(n));
            let mut alpha = 1.0;
            while alpha > 1e-12 {
                if f(&(&step * alpha)) < current {
                    break;
                }
                alpha *= 0.5;
            }
            poses = apply(&poses, &free, &(&step * alpha));
        }
    }
    // The active constraints: (free node, point, obstacle) near contact.
    let clearances = node_clearances(problem, &poses);
    let active: Vec<(usize, usize)> = free
        .iter()
        .enumerate()
        .flat_map(|(f, &k)| {
            clearances[k]
                .iter()
                .enumerate()
                .filter(|(_, c)| **c < 1e-2)
                .map(move |(i, _)| (f, i))
                .collect::<Vec<_>>()
        })
        .collect();
    let m = active.len();
    let constraint = |poses: &[Pose], z: &DVector<f64>, a: (usize, usize)| {
        let (f, i) = a;
        let (j, o) = (i / pairs, i % pairs);
        let pose = moved(&poses[free[f]], &z.as_slice()[6 * f..6 * f + 6]);
        let p = problem.body.feature_points()[j].0;
        clearance(
            &problem.obstacles.shapes[o],
            &(pose.rotation * p + pose.translation),
            problem.obstacles.radius(j),
        )
    };
    let mut lambda = DVector::zeros(m);
    for _ in 0..12 {
        let f = |z: &DVector<f64>| reference_objective(problem, times, &apply(&poses, &free, z));
        let g = gradient(&f, n, 1e-6);
        let mut lagrangian_hessian = hessian(&f, n, 1e-4);
        let mut kkt = DMatrix::zeros(n + m, n + m);
        let mut rhs = DVector::zeros(n + m);
        for (r, &a) in active.iter().enumerate() {
            let c = |z: &DVector<f64>| constraint(&poses, z, a);
            let jc = gradient(&c, n, 1e-6);
            lagrangian_hessian -= hessian(&c, n, 1e-4) * lambda[r];
            for i in 0..n {
                kkt[(n + r, i)] = jc[i];
                kkt[(i, n + r)] = -jc[i];
            }
            rhs[n + r] = -c(&DVector::zeros(n));
        }
        kkt.view_mut((0, 0), (n, n)).copy_from(&lagrangian_hessian);
        rhs.rows_mut(0, n).copy_from(&-&g);
        let solution = kkt.lu().solve(&rhs).expect("a regular KKT matrix");
        let step = solution.rows(0, n).into_owned();
        lambda = solution.rows(n, m).into_owned();
        poses = apply(&poses, &free, &step);
        if step.amax() < 1e-12 {
            break;
        }
    }
    (
        reference_objective(problem, times, &poses),
        lambda.iter().copied().collect(),
    )
}

#[test]
fn the_objective_equals_a_dense_interior_point_reference() {
    // Three steps per interval: 6 free nodes, 36 unknowns.
    let p = over_a_floor(3);
    let solution = solved(&p);
    assert!(solution.clearance.as_ref().unwrap().active_constraints >= 1);
    let times = solution.grid.times.clone();
    // The start: the keys' poses interpolated piecewise linearly, lifted
    // 0.3 between keys (clear of the floor).
    let start: Vec<Pose> = times
        .iter()
        .map(|&t| {
            let i = (t.floor() as usize).min(p.keys.len() - 2);
            let s = t - i as f64;
            let (a, b) = (p.keys[i].pose, p.keys[i + 1].pose);
            let lift = 0.3 * (std::f64::consts::PI * s).sin();
            Pose::new(
                a.rotation.slerp(&b.rotation, s),
                a.translation.lerp(&b.translation, s) + Vector3::z() * lift,
            )
        })
        .collect();
    let (reference, multipliers) = reference_minimum(&p, &times, start);
    assert!(!multipliers.is_empty() && multipliers.iter().all(|l| *l > 0.0));
    // The same largest and smallest multipliers (the reference's by
    // finite differences, so to 1e-6).
    let report = solution.clearance.as_ref().unwrap();
    let largest = multipliers.iter().copied().fold(0.0, f64::max);
    let least = multipliers.iter().copied().fold(f64::INFINITY, f64::min);
    assert!(
        (report.max_multiplier - largest).abs() < 1e-6 * largest,
        "{report:?} {multipliers:?}"
    );
    assert!(
        (report.min_multiplier - least).abs() < 1e-6 * largest,
        "{report:?} {multipliers:?}"
    );
    let ours = reference_objective(&p, &times, &solution.nodes);
    assert!(
        (ours - reference).abs() < 1e-6 * reference,
        "solver {ours} vs reference {reference}"
    );
    assert!(
        (solution.energies.objective - ours).abs() < 1e-9 * ours,
        "reported {} vs recomputed {ours}",
        solution.energies.objective
    );
}

/// Three keys along x, the first interval through a sphere, the second far
/// from it; `steps` a key interval.
fn past_a_sphere_then_on(steps: usize) -> Problem {
    let keys = vec![
        key(0.0, Vector3::new(-3.0, 0.0, 0.0), 0.0),
        key(2.0, Vector3::new(3.0, 0.0, 0.0), 1.0),
        key(4.0, Vector3::new(9.0, 1.0, 0.0), 1.5),
    ];
    let mut p = problem(
        &small_gripper(),
        keys,
        EnergyWeights::default(),
        None,
        steps,
    );
    p.obstacles.shapes = vec![sphere([0.0, -0.2, 0.0], 1.0)];
    p
}

/// The smallest clearance of the motion at `times`, from its samples'
/// poses and the shapes' own definitions.
fn sampled_minimum(problem: &Problem, solution: &Solution, times: &[f64]) -> f64 {
    let poses: Vec<Pose> = times.iter().map(|&t| solution.sample(t).pose).collect();
    smallest(&node_clearances(problem, &poses))
}

#[test]
fn a_sample_that_dips_into_an_obstacle_refines_the_grid_where_it_does() {
    let times: Vec<f64> = (0..=400).map(|i| f64::from(i) * 0.01).collect();
    let depth = 1e-3;
    // On 6 steps a key interval the constraint holds at the nodes, and the
    // motion between them dips into the sphere deeper than allowed.
    let coarse = past_a_sphere_then_on(6);
    let unrefined = solved(&coarse);
    let dip = sampled_minimum(&coarse, &unrefined, &times);
    assert!(dip < -depth, "the test needs a dip: {dip}");
    assert_eq!(unrefined.clearance.as_ref().unwrap().refinements, 0);

    let mut checked = coarse.clone();
    checked.obstacles.refine = Some(Refine {
        times: times.clone(),
        depth,
    });
    let refined = solved(&checked);
    let report = refined.clearance.as_ref().expect("a clearance report");
    assert!(report.refinements >= 1, "{report:?}");
    let after = sampled_minimum(&checked, &refined, &times);
    assert!(
        after >= -depth,
        "still dips {after} after {} rounds",
        report.refinements
    );
    let reported = report.sample_minimum.expect("reported with the check");
    assert!((reported - after).abs() < 1e-12, "{reported} vs {after}");
    // Only where it dipped: the first interval's steps halved each round,
    // the second's kept (the grid's steps, from its node times).
    let steps = &refined.grid.steps;
    let first = 6 * (1 << report.refinements);
    assert_eq!(refined.grid.len(), first + 6 + 1);
    assert!((steps[0] - 2.0 / first as f64).abs() < 1e-12);
    assert!((steps[steps.len() - 1] - 2.0 / 6.0).abs() < 1e-12);
    // Every node still clear, the answer a KKT point of its refined grid.
    assert!(smallest(&node_clearances(&checked, &refined.nodes)) > -1e-12);
}

#[test]
fn the_constrained_phase_reports_its_progress() {
    // Every constrained iteration is told, numbered on from the
    // unconstrained run's, on the answer's grid: a job that spends its
    // time keeping clear is seen working, not stalled at its last
    // unconstrained iteration.
    let p = through_sphere(16);
    let mut reports = Vec::new();
    let mut progress = |report: &motion_design::motion::Progress| {
        reports.push((report.phase, report.nodes, report.iteration));
    };
    let control = &mut Control {
        progress: Some(&mut progress),
        ..Control::default()
    };
    let solution = solve(&p, control).expect("a well-posed problem");
    let nodes = solution.grid.len();
    let last = reports
        .iter()
        .filter(|(phase, n, _)| *phase == motion_design::motion::Phase::Newton && *n == nodes)
        .map(|&(_, _, iteration)| iteration)
        .collect::<Vec<_>>();
    assert_eq!(
        last.last().copied(),
        Some(solution.convergence.iterations),
        "{reports:?}"
    );
    assert!(last.windows(2).all(|w| w[1] > w[0]), "{last:?}");
    // More reports than the unconstrained run alone makes.
    let free = solve(&without_obstacles(&p), &mut Control::default()).unwrap();
    assert!(
        last.len() > free.convergence.iterations + 5,
        "{} reports, {} unconstrained iterations",
        last.len(),
        free.convergence.iterations
    );
}
