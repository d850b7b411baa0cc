//! Independent reference mathematics for the motion tests: the discrete
//! energies, their force systems and cubic splines, written from the formulas
//! of issue 2 and the seed, without using the crate's own energy code.
//!
//! Everything here works on the feature points' trajectories directly
//! (seed, eq. 2: the energies are sums of the feature points' energies), not
//! on the barycenter / second-moment split the solver uses, so that agreement
//! with the solver means something.

#![allow(dead_code)]

use motion_design::motion::{
    Body, Closure, Control, Discretization, EnergyWeights, Key, Pose, Problem, Reason, Solution,
    solve,
};
use nalgebra::{DMatrix, DVector, Matrix3, Rotation3, UnitQuaternion, Vector3};

/// Weighted feature points in body coordinates.
pub type Points = Vec<(Vector3<f64>, f64)>;

/// The gripper-like body of the seed's Fig. 1 (and of issue 2's example job).
pub fn gripper_points() -> Points {
    vec![
        (Vector3::new(0.6, 0.0, 0.0), 1.0),
        (Vector3::new(-0.6, 0.0, 0.0), 1.0),
        (Vector3::new(0.0, 0.25, 0.0), 1.0),
        (Vector3::new(0.0, 0.0, 0.9), 2.0),
    ]
}

pub fn body_of(points: &Points) -> Body {
    let xs: Vec<Vector3<f64>> = points.iter().map(|p| p.0).collect();
    let ws: Vec<f64> = points.iter().map(|p| p.1).collect();
    Body::from_points(&xs, Some(&ws)).expect("a valid body")
}

/// Total weight, barycenter and second moment about the barycenter, from the points.
pub fn moments(points: &Points) -> (f64, Vector3<f64>, Matrix3<f64>) {
    let m: f64 = points.iter().map(|p| p.1).sum();
    let s = points.iter().fold(Vector3::zeros(), |a, p| a + p.0 * p.1) / m;
    let j = points.iter().fold(Matrix3::zeros(), |a, p| {
        let d = p.0 - s;
        a + d * d.transpose() * p.1
    });
    (m, s, j)
}

/// A deterministic pseudo-random stream (splitmix64).
pub struct Rng(pub u64);

impl Rng {
    pub fn next_u64(&mut self) -> u64 {
        self.0 = self.0.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        z ^ (z >> 31)
    }

    /// Uniform in [-1, 1).
    pub fn uniform(&mut self) -> f64 {
        (self.next_u64() >> 11) as f64 / (1u64 << 53) as f64 * 2.0 - 1.0
    }

    pub fn vector(&mut self, scale: f64) -> Vector3<f64> {
        Vector3::new(self.uniform(), self.uniform(), self.uniform()) * scale
    }

    /// A rotation by an angle of at most `max_angle` about a random axis.
    pub fn rotation(&mut self, max_angle: f64) -> UnitQuaternion<f64> {
        let axis = loop {
            let v = self.vector(1.0);
            let n = v.norm();
            if n > 0.1 && n <= 1.0 {
                break v / n;
            }
        };
        let angle = max_angle * 0.5 * (self.uniform() + 1.0);
        UnitQuaternion::from_scaled_axis(axis * angle)
    }
}

/// Random weighted feature points: a non-degenerate, anisotropic body whose
/// barycenter is away from the body origin.
pub fn random_points(rng: &mut Rng, count: usize) -> Points {
    let offset = rng.vector(0.5);
    (0..count)
        .map(|_| {
            (
                offset + Vector3::new(rng.uniform(), 0.6 * rng.uniform(), 0.3 * rng.uniform()),
                1.0 + 0.5 * rng.uniform(),
            )
        })
        .collect()
}

/// Keys at increasing times with random poses; each consecutive relative
/// rotation is at most `max_turn` radians.
pub fn random_keys(rng: &mut Rng, count: usize, max_turn: f64) -> Vec<Key> {
    let mut time = 0.3 * rng.uniform();
    let mut rotation = rng.rotation(std::f64::consts::PI);
    let mut translation = rng.vector(1.0);
    (0..count)
        .map(|i| {
            if i > 0 {
                time += 0.7 + 0.3 * (rng.uniform() + 1.0);
                rotation *= rng.rotation(max_turn);
                translation += rng.vector(1.5);
            }
            Key {
                time,
                pose: Pose::new(rotation, translation),
                weight: None,
                twist: None,
            }
        })
        .collect()
}

/// The solution of a well-posed problem, which must converge.
pub fn solved(problem: &Problem) -> Solution {
    let solution = solve(problem, &mut Control::default()).expect("a well-posed problem");
    assert_eq!(
        solution.convergence.reason,
        Reason::Tolerance,
        "history {:#?}",
        solution.convergence.history
    );
    solution
}

pub fn problem(
    points: &Points,
    keys: Vec<Key>,
    energy: EnergyWeights,
    period: Option<f64>,
    steps: usize,
) -> Problem {
    Problem {
        body: body_of(points),
        keys,
        energy,
        closure: match period {
            Some(period) => Closure::Closed { period },
            None => Closure::Open,
        },
        discretization: Discretization::StepsPerInterval(steps),
        max_nodes: 100_000,
        loss: Default::default(),
        obstacles: Default::default(),
        refinement: Vec::new(),
    }
}

pub fn period_of(problem: &Problem) -> Option<f64> {
    match problem.closure {
        Closure::Closed { period } => Some(period),
        Closure::Open => None,
    }
}

pub const E2: EnergyWeights = EnergyWeights {
    e3: 0.0,
    e2: 1.0,
    e1: 0.0,
};
pub const E1: EnergyWeights = EnergyWeights {
    e3: 0.0,
    e2: 0.0,
    e1: 1.0,
};

/// The node grid as the issue defines it: node times, and the steps
/// `h_k = tau_{k+1} - tau_k`, the last one closing the loop when closed.
#[derive(Clone, Debug)]
pub struct Nodes {
    pub times: Vec<f64>,
    pub steps: Vec<f64>,
    pub closed: bool,
}

impl Nodes {
    pub fn new(times: &[f64], period: Option<f64>) -> Nodes {
        let mut steps: Vec<f64> = times.windows(2).map(|w| w[1] - w[0]).collect();
        if let Some(period) = period {
            steps.push(times[0] + period - times[times.len() - 1]);
        }
        Nodes {
            times: times.to_vec(),
            steps,
            closed: period.is_some(),
        }
    }

    pub fn of(solution: &Solution, period: Option<f64>) -> Nodes {
        Nodes::new(&solution.grid.times, period)
    }

    pub fn len(&self) -> usize {
        self.times.len()
    }

    /// Index `k + d`, wrapped when closed.
    pub fn at(&self, k: usize, d: isize) -> Option<usize> {
        let n = self.len() as isize;
        let j = k as isize + d;
        if self.closed {
            Some(j.rem_euclid(n) as usize)
        } else if (0..n).contains(&j) {
            Some(j as usize)
        } else {
            None
        }
    }

    /// Whether node `k` carries a second difference (interior, or any when closed).
    pub fn interior(&self, k: usize) -> bool {
        self.closed || (k > 0 && k + 1 < self.len())
    }

    /// `(h_{k-1}, h_k)` at an interior node.
    pub fn steps_around(&self, k: usize) -> (f64, f64) {
        let before = self.steps[self.at(k, -1).expect("interior")];
        (before, self.steps[k])
    }

    /// The dual length `c_k = (h_{k-1} + h_k) / 2` (half a step at open ends).
    pub fn dual(&self, k: usize) -> f64 {
        let before = if k > 0 || self.closed {
            self.steps[self.at(k, -1).unwrap()]
        } else {
            0.0
        };
        let after = self.steps.get(k).copied().unwrap_or(0.0);
        0.5 * (before + after)
    }

    /// The row weight `w_k` of `E2 = sum w_k |D_k|^2` at an interior node:
    /// `c_k`, plus the end half-cell `h_0 / 2` (`h_{N-1} / 2`) at the first
    /// (last) interior node of an open grid, the quadrature of `D_0 = D_1`.
    pub fn row_weight(&self, k: usize) -> f64 {
        let mut w = self.dual(k);
        if !self.closed {
            let n = self.len();
            if k == 1 {
                w += 0.5 * self.steps[0];
            }
            if k == n - 2 {
                w += 0.5 * self.steps[n - 2];
            }
        }
        w
    }

    /// First differences `x_{k+1} - x_k` (one per step).
    pub fn first_differences(&self, x: &[Vector3<f64>]) -> Vec<Vector3<f64>> {
        (0..self.steps.len())
            .map(|k| x[self.at(k, 1).unwrap()] - x[k])
            .collect()
    }

    /// `D_k = ((x_{k+1} - x_k)/h_k - (x_k - x_{k-1})/h_{k-1}) / c_k` at interior
    /// nodes, zero elsewhere.
    pub fn second_differences(&self, x: &[Vector3<f64>]) -> Vec<Vector3<f64>> {
        let v = self.first_differences(x);
        (0..self.len())
            .map(|k| {
                if !self.interior(k) {
                    return Vector3::zeros();
                }
                let (hb, ha) = self.steps_around(k);
                let c = 0.5 * (hb + ha);
                (v[k] / ha - v[self.at(k, -1).unwrap()] / hb) / c
            })
            .collect()
    }

    /// `(E1, E2)` of one point path with unit weight.
    pub fn path_energies(&self, x: &[Vector3<f64>]) -> (f64, f64) {
        let v = self.first_differences(x);
        let d = self.second_differences(x);
        let e1 = v
            .iter()
            .zip(&self.steps)
            .map(|(v, h)| v.norm_squared() / h)
            .sum();
        let e2 = (0..self.len())
            .filter(|&k| self.interior(k))
            .map(|k| self.row_weight(k) * d[k].norm_squared())
            .sum();
        (e1, e2)
    }

    /// Half the gradient of `e2 E2 + e1 E1` of one unit-weight path with
    /// respect to each node position: the discrete fourth (and second)
    /// difference vectors of seed Theorem 3.
    pub fn half_gradient(&self, x: &[Vector3<f64>], energy: EnergyWeights) -> Vec<Vector3<f64>> {
        let v = self.first_differences(x);
        let d = self.second_differences(x);
        (0..self.len())
            .map(|k| {
                let mut g = Vector3::zeros();
                // d/dx_k of sum_i w_i |D_i|^2 / 2 = sum_i (w_i / c_i) D_i c_i dD_i/dx_k,
                // and c_i dD_i/dx_{i+1} = 1/h_i, c_i dD_i/dx_{i-1} = 1/h_{i-1}.
                for offset in [-1isize, 0, 1] {
                    let Some(i) = self.at(k, offset) else {
                        continue;
                    };
                    if !self.interior(i) {
                        continue;
                    }
                    let (hb, ha) = self.steps_around(i);
                    let coefficient = match offset {
                        -1 => 1.0 / ha,
                        0 => -(1.0 / ha + 1.0 / hb),
                        _ => 1.0 / hb,
                    };
                    g += d[i] * (coefficient * energy.e2 * self.row_weight(i) / self.dual(i));
                }
                // d/dx_k of sum_i |v_i|^2 / (2 h_i).
                if let Some(before) = self.at(k, -1) {
                    g += v[before] / self.steps[before] * energy.e1;
                }
                if k < self.steps.len() {
                    g -= v[k] / self.steps[k] * energy.e1;
                }
                g
            })
            .collect()
    }
}

/// Where the poses put one body point.
pub fn path(poses: &[Pose], x0: &Vector3<f64>) -> Vec<Vector3<f64>> {
    poses
        .iter()
        .map(|p| p.rotation * x0 + p.translation)
        .collect()
}

/// `(E1, E2)` of a motion: weighted sums over the feature points' paths.
pub fn energies(points: &Points, nodes: &Nodes, poses: &[Pose]) -> (f64, f64) {
    points.iter().fold((0.0, 0.0), |(a, b), (x0, w)| {
        let (e1, e2) = nodes.path_energies(&path(poses, x0));
        (a + w * e1, b + w * e2)
    })
}

/// The weighted feature-point distance `d^2` of two poses (seed, eq. 2).
pub fn distance_squared(points: &Points, a: &Pose, b: &Pose) -> f64 {
    points
        .iter()
        .map(|(x0, w)| {
            w * ((a.rotation * x0 + a.translation) - (b.rotation * x0 + b.translation))
                .norm_squared()
        })
        .sum()
}

/// The fit term `sum rho_i d^2(X(t_i), P_i)` over approximated keys.
pub fn fit(points: &Points, keys: &[Key], key_nodes: &[usize], poses: &[Pose]) -> f64 {
    keys.iter()
        .zip(key_nodes)
        .filter_map(|(key, &node)| {
            key.weight
                .map(|rho| rho * distance_squared(points, &poses[node], &key.pose))
        })
        .sum()
}

/// The key nodes, found by time (every key time is a node).
pub fn key_nodes(times: &[f64], keys: &[Key]) -> Vec<usize> {
    keys.iter()
        .map(|key| {
            let (index, gap) = times
                .iter()
                .enumerate()
                .map(|(i, t)| (i, (t - key.time).abs()))
                .min_by(|a, b| a.1.total_cmp(&b.1))
                .unwrap();
            assert!(
                gap < 1e-12 * (1.0 + key.time.abs()),
                "key time {} is a node",
                key.time
            );
            index
        })
        .collect()
}

/// `e2 E2 + e1 E1 + fit`.
pub fn objective(
    points: &Points,
    nodes: &Nodes,
    energy: EnergyWeights,
    keys: &[Key],
    poses: &[Pose],
) -> f64 {
    let (e1, e2) = energies(points, nodes, poses);
    energy.e2 * e2 + energy.e1 * e1 + fit(points, keys, &key_nodes(&nodes.times, keys), poses)
}

/// The force system the objective's gradient attaches to the feature points
/// at each node (seed, Theorems 1 and 3): its force (the sum of the vectors)
/// and its moment about the node's barycenter.
pub fn force_systems(
    points: &Points,
    nodes: &Nodes,
    energy: EnergyWeights,
    keys: &[Key],
    poses: &[Pose],
) -> Vec<(Vector3<f64>, Vector3<f64>)> {
    let (_, s, _) = moments(points);
    let key_node = key_nodes(&nodes.times, keys);
    let mut systems = vec![(Vector3::zeros(), Vector3::zeros()); nodes.len()];
    for (x0, w) in points {
        let x = path(poses, x0);
        let mut g: Vec<Vector3<f64>> = nodes
            .half_gradient(&x, energy)
            .into_iter()
            .map(|g| g * (2.0 * w))
            .collect();
        for (key, &node) in keys.iter().zip(&key_node) {
            if let Some(rho) = key.weight {
                let target = key.pose.rotation * x0 + key.pose.translation;
                g[node] += (x[node] - target) * (2.0 * rho * w);
            }
        }
        for k in 0..nodes.len() {
            let q = poses[k].rotation * s + poses[k].translation;
            systems[k].0 += g[k];
            systems[k].1 += (x[k] - q).cross(&g[k]);
        }
    }
    systems
}

/// The largest moment per unit time at a free node, `|moment| / (2 c_k)`:
/// the quantity issue 2 calls the imbalance (the force part is reported apart).
pub fn max_imbalance(
    points: &Points,
    nodes: &Nodes,
    energy: EnergyWeights,
    keys: &[Key],
    poses: &[Pose],
) -> (f64, f64) {
    let systems = force_systems(points, nodes, energy, keys, poses);
    let fixed = fixed_nodes(nodes, keys);
    let mut moment: f64 = 0.0;
    let mut force: f64 = 0.0;
    for k in (0..nodes.len()).filter(|k| !fixed[*k]) {
        let c = nodes.dual(k);
        moment = moment.max(systems[k].1.norm() / (2.0 * c));
        force = force.max(systems[k].0.norm() / (2.0 * c));
    }
    (force, moment)
}

pub fn fixed_nodes(nodes: &Nodes, keys: &[Key]) -> Vec<bool> {
    let mut fixed = vec![false; nodes.len()];
    for (key, node) in keys.iter().zip(key_nodes(&nodes.times, keys)) {
        if key.weight.is_none() {
            fixed[node] = true;
        }
    }
    fixed
}

/// Poses from rotation matrices and barycenter positions.
pub fn poses_from(points: &Points, rotations: &[Matrix3<f64>], q: &[Vector3<f64>]) -> Vec<Pose> {
    let (_, s, _) = moments(points);
    rotations
        .iter()
        .zip(q)
        .map(|(r, q)| {
            let rotation =
                UnitQuaternion::from_rotation_matrix(&Rotation3::from_matrix_unchecked(*r));
            Pose::new(rotation, q - rotation * s)
        })
        .collect()
}

pub fn barycenters(points: &Points, poses: &[Pose]) -> Vec<Vector3<f64>> {
    let (_, s, _) = moments(points);
    path(poses, &s)
}

/// The rotation angle between two rotations.
pub fn angle_between(a: &UnitQuaternion<f64>, b: &UnitQuaternion<f64>) -> f64 {
    a.angle_to(b)
}

/// A cubic C2 spline through `values` at `times`: natural (zero second
/// derivative at both ends) when `period` is `None`, periodic otherwise
/// (`values[0]` again at `times[0] + period`).
pub struct Spline {
    times: Vec<f64>,
    values: Vec<Vector3<f64>>,
    /// Second derivatives at the knots.
    curvature: Vec<Vector3<f64>>,
    period: Option<f64>,
}

impl Spline {
    pub fn new(times: &[f64], values: &[Vector3<f64>], period: Option<f64>) -> Spline {
        let n = times.len();
        let mut h: Vec<f64> = times.windows(2).map(|w| w[1] - w[0]).collect();
        if let Some(period) = period {
            h.push(times[0] + period - times[n - 1]);
        }
        let slope = |i: usize| (values[(i + 1) % n] - values[i]) / h[i];
        // Rows: h_{i-1} M_{i-1} + 2 (h_{i-1} + h_i) M_i + h_i M_{i+1} = 6 (slope_i - slope_{i-1}).
        let mut a = DMatrix::<f64>::zeros(n, n);
        let mut rhs = [
            DVector::<f64>::zeros(n),
            DVector::zeros(n),
            DVector::zeros(n),
        ];
        for i in 0..n {
            let interior = period.is_some() || (i > 0 && i + 1 < n);
            if !interior {
                a[(i, i)] = 1.0;
                continue;
            }
            let before = (i + n - 1) % n;
            let after = (i + 1) % n;
            a[(i, before)] += h[before];
            a[(i, i)] += 2.0 * (h[before] + h[i]);
            a[(i, after)] += h[i];
            let r = (slope(i) - slope(before)) * 6.0;
            for c in 0..3 {
                rhs[c][i] = r[c];
            }
        }
        let lu = a.lu();
        let columns: Vec<DVector<f64>> = rhs.iter().map(|r| lu.solve(r).unwrap()).collect();
        let curvature = (0..n)
            .map(|i| Vector3::new(columns[0][i], columns[1][i], columns[2][i]))
            .collect();
        Spline {
            times: times.to_vec(),
            values: values.to_vec(),
            curvature,
            period,
        }
    }

    /// Value, first and second derivative at `t` (inside the range).
    pub fn eval(&self, t: f64) -> [Vector3<f64>; 3] {
        let n = self.times.len();
        let mut i = self.times.partition_point(|&ti| ti <= t).saturating_sub(1);
        if self.period.is_none() {
            i = i.min(n - 2);
        }
        let (t0, t1, j) = if i + 1 < n {
            (self.times[i], self.times[i + 1], i + 1)
        } else {
            (self.times[i], self.times[0] + self.period.unwrap(), 0)
        };
        let h = t1 - t0;
        let (a, b) = ((t1 - t) / h, (t - t0) / h);
        let (y0, y1) = (self.values[i], self.values[j]);
        let (m0, m1) = (self.curvature[i], self.curvature[j]);
        let value = y0 * a + y1 * b + (m0 * (a * a * a - a) + m1 * (b * b * b - b)) * (h * h / 6.0);
        let first =
            (y1 - y0) / h + (m1 * (3.0 * b * b - 1.0) - m0 * (3.0 * a * a - 1.0)) * (h / 6.0);
        let second = m0 * a + m1 * b;
        [value, first, second]
    }

    pub fn curvature(&self) -> &[Vector3<f64>] {
        &self.curvature
    }
}

/// Geometric rate of a sequence of errors under halving steps: `e_i / e_{i+1}`.
pub fn ratios(errors: &[f64]) -> Vec<f64> {
    errors.windows(2).map(|w| w[0] / w[1]).collect()
}

/// Numbers in scientific notation with three digits, for a test's log.
pub fn scientific(values: &[f64]) -> String {
    let shown: Vec<String> = values.iter().map(|v| format!("{v:.2e}")).collect();
    format!("[{}]", shown.join(", "))
}

/// Asserts that every ratio lies in `[low, high]`.
pub fn assert_ratios(label: &str, errors: &[f64], low: f64, high: f64) {
    let r = ratios(errors);
    assert!(
        r.iter().all(|r| (low..=high).contains(r)),
        "{label}: errors {errors:?} have ratios {r:?}, expected in [{low}, {high}]"
    );
}

/// Random energy weights for sweeps: E2, E1 or both, each weight across
/// two decades (the draws in a fixed order, so a sweep's stream is stable).
pub fn random_energy(rng: &mut Rng) -> EnergyWeights {
    let a = 0.1 * 100f64.powf(0.5 * (rng.uniform() + 1.0));
    let b = 0.01 * 1000f64.powf(0.5 * (rng.uniform() + 1.0));
    match rng.next_u64() % 3 {
        0 => EnergyWeights {
            e3: 0.0,
            e2: a,
            e1: 0.0,
        },
        1 => EnergyWeights {
            e3: 0.0,
            e2: 0.0,
            e1: a,
        },
        _ => EnergyWeights {
            e3: 0.0,
            e2: a,
            e1: b,
        },
    }
}

/// The largest angle between successive solutions' rotations, sampled at
/// the coarsest one's node times (which every finer grid has as nodes):
/// one entry per pair, for refinement ratios.
pub fn rotation_differences(solutions: &[Solution]) -> Vec<f64> {
    let coarse = &solutions[0];
    solutions
        .windows(2)
        .map(|w| {
            coarse
                .grid
                .times
                .iter()
                .map(|&t| {
                    w[0].sample(t)
                        .pose
                        .rotation
                        .angle_to(&w[1].sample(t).pose.rotation)
                })
                .fold(0.0, f64::max)
        })
        .collect()
}
