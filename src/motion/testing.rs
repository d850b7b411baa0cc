//! What the module's unit tests share: a deterministic random stream and
//! the general dense solve that the banded factorizations are checked against.

use faer::Side;
use faer::linalg::solvers::Solve;
use nalgebra::{DMatrix, UnitQuaternion, Vector3};

use super::body::Body;
use super::pose::Pose;
use super::problem::{Acceleration, Closure, Discretization, EnergyWeights, Key, Problem, Twist};

/// A deterministic pseudo-random stream in [-1, 1) (a 64-bit LCG's high bits).
pub struct Stream(pub u64);

impl Stream {
    pub fn next(&mut self) -> f64 {
        self.0 = self
            .0
            .wrapping_mul(6364136223846793005)
            .wrapping_add(1442695040888963407);
        ((self.0 >> 11) as f64 / (1u64 << 53) as f64) * 2.0 - 1.0
    }

    pub fn vector(&mut self, scale: f64) -> Vector3<f64> {
        Vector3::new(self.next(), self.next(), self.next()) * scale
    }
}

/// `dense x = rhs` by faer's dense Cholesky, `rhs` as 3-vectors per node.
pub fn dense_cholesky_solve(dense: &DMatrix<f64>, rhs: &[Vector3<f64>]) -> Vec<f64> {
    let m = faer::Mat::from_fn(dense.nrows(), dense.ncols(), |i, j| dense[(i, j)]);
    let mut x = faer::Mat::from_fn(dense.nrows(), 1, |i, _| rhs[i / 3][i % 3]);
    let llt = m.llt(Side::Lower).expect("reference matrix is SPD");
    llt.solve_in_place(x.as_mut());
    (0..dense.nrows()).map(|i| x[(i, 0)]).collect()
}

/// A random problem of four keys, every other approximated, with a
/// five-point body.
pub fn random_problem(seed: u64, closed: bool, energy: EnergyWeights) -> Problem {
    let mut rng = Stream(seed);
    let points: Vec<Vector3<f64>> = (0..5).map(|_| rng.vector(1.0)).collect();
    let weights: Vec<f64> = (0..5).map(|_| 1.5 + rng.next()).collect();
    let body = Body::from_points(&points, Some(&weights)).unwrap();
    let mut time = 0.0;
    let keys = (0..4)
        .map(|i| {
            time += 0.5 + 0.5 * (rng.next() + 1.0);
            Key {
                time,
                pose: Pose::new(
                    UnitQuaternion::from_scaled_axis(rng.vector(1.5)),
                    rng.vector(2.0),
                ),
                weight: (i % 2 == 1).then(|| 3.0 + rng.next()),
                twist: None,
            }
        })
        .collect();
    Problem {
        body,
        keys,
        energy,
        closure: if closed {
            Closure::Closed { period: time + 1.0 }
        } else {
            Closure::Open
        },
        discretization: Discretization::StepsPerInterval(3),
        max_nodes: 1000,
        loss: Default::default(),
        obstacles: Default::default(),
        refinement: Vec::new(),
    }
}

/// The problem with a random twist at each interpolated key (with E3, a
/// random acceleration too at every other key, so that both kinds of E3
/// rows are there).
pub fn with_twists(mut problem: Problem, seed: u64) -> Problem {
    let mut rng = Stream(seed);
    let e3 = problem.energy.e3 > 0.0;
    let interpolated = problem.keys.iter_mut().filter(|k| k.weight.is_none());
    for (i, key) in interpolated.enumerate() {
        let jerk = e3 && i % 2 == 0;
        let (velocity, angular_velocity) = (rng.vector(2.0), rng.vector(1.5));
        key.twist = Some(Twist {
            velocity,
            angular_velocity,
            acceleration: jerk.then(|| Acceleration {
                linear: rng.vector(2.0),
                angular: rng.vector(1.5),
            }),
        });
    }
    problem
}

/// The problem on a grid set by `max_step`, with three more approximated
/// keys at random times: its approximated keys fall between nodes
/// ([`Problem::is_anchor`]).
pub fn with_keys_between_nodes(mut problem: Problem, seed: u64) -> Problem {
    let mut rng = Stream(seed);
    let (first, last) = (
        problem.keys[0].time,
        problem.keys[problem.keys.len() - 1].time,
    );
    for _ in 0..3 {
        let time = first + (last - first) * (0.5 + 0.45 * rng.next());
        let at = problem.keys.partition_point(|k| k.time < time);
        problem.keys.insert(
            at,
            Key {
                time,
                pose: Pose::new(
                    UnitQuaternion::from_scaled_axis(rng.vector(1.5)),
                    rng.vector(2.0),
                ),
                weight: Some(2.0 + rng.next()),
                twist: None,
            },
        );
    }
    problem.discretization =
        Discretization::MaxStep(0.37 * (last - first) / problem.keys.len() as f64);
    problem
}

/// The energy weights the unit tests sweep: E2, E1, tension, E3, and all
/// three.
pub const SAMPLE_ENERGIES: [EnergyWeights; 5] = [
    EnergyWeights {
        e3: 0.0,
        e2: 1.0,
        e1: 0.0,
    },
    EnergyWeights {
        e3: 0.0,
        e2: 0.0,
        e1: 1.0,
    },
    EnergyWeights {
        e3: 0.0,
        e2: 1.0,
        e1: 0.3,
    },
    EnergyWeights {
        e3: 1.0,
        e2: 0.0,
        e1: 0.0,
    },
    EnergyWeights {
        e3: 0.4,
        e2: 1.0,
        e1: 0.3,
    },
];
