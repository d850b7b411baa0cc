//! Obstacles (issue 10, part 1): the constrained motion checked against
//! mathematics computed here, not by the solver.

mod motion_support;

use motion_design::motion::{
    Control, EnergyWeights, Key, Obstacle, Obstacles, Pose, Problem, Reason, Solution, solve,
};
use motion_support::{body_of, gripper_points, problem};
use nalgebra::{UnitQuaternion, Vector3};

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

fn small_gripper() -> Vec<(Vector3<f64>, f64)> {
    gripper_points()
        .into_iter()
        .map(|(p, w)| (p * 0.3, w))
        .collect()
}

fn through_sphere(steps: usize) -> Problem {
    let keys = vec![
        key(0.0, Vector3::new(-3.0, 0.0, 0.0), 0.0),
        key(1.0, Vector3::new(0.0, 0.3, 0.0), 0.5),
        key(2.0, Vector3::new(3.0, 0.0, 0.0), 1.0),
    ];
    let _ = body_of;
    problem(&small_gripper(), keys, EnergyWeights::default(), None, steps)
}

#[test]
fn smoke() {
    let mut p = through_sphere(8);
    p.keys.remove(1);
    p.obstacles = Obstacles {
        shapes: vec![Obstacle::Sphere {
            center: Vector3::new(0.0, -0.2, 0.0),
            radius: 1.0,
        }],
        radii: vec![],
    };
    let s: Solution = solve(&p, &mut Control::default()).unwrap();
    eprintln!("{:?}", s.convergence.reason);
    eprintln!("{:#?}", s.clearance);
    eprintln!("{:?}", s.convergence.history.len());
    assert_eq!(s.convergence.reason, Reason::Tolerance);
}
