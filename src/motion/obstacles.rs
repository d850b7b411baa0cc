//! Obstacles: what the body's feature points must keep clear of, and their
//! signed distances.
//!
//! The seed's closing section leaves obstacle avoidance open and points to
//! barrier surfaces (Hofer and Pottmann, SIGGRAPH 2004). Here every feature
//! point `x_j` carries a ball of radius `r_j`, and at every node the ball
//! must lie outside every obstacle: the clearance
//!
//! `c = phi(x_j) - r_j >= 0`, `x_j = q + R (p_j - s)`,
//!
//! with `phi` the obstacle's signed distance (positive outside). Outside an
//! obstacle `phi` is the exact Euclidean distance for all three shapes: a
//! sphere's `|x - c| - rho`, a half-space's `(x - p) . n`, and a box's
//! distance to its nearest face, edge or corner, which is continuously
//! differentiable outside the box with a piecewise constant-rank Hessian
//! (zero over a face, a cylinder's along an edge, a sphere's at a
//! corner). So a ball of radius `r` is clear of a box exactly when the
//! point is clear of the box rounded by `r`: no smoothing is applied, and
//! none is needed because the solver's iterates stay outside (inside a box
//! `phi` is minus the depth below the nearest face, used only to report
//! penetration). The constrained solve is in [`super::constrained`].

use nalgebra::{Matrix3, UnitQuaternion, Vector3};

use super::pose::Pose;
use super::sample::Solution;

/// One obstacle, in world coordinates of the job's length unit.
#[derive(Clone, Debug, PartialEq)]
pub enum Obstacle {
    Sphere {
        center: Vector3<f64>,
        radius: f64,
    },
    /// A box: `half_extents` along its own axes, turned by `rotation` (box
    /// frame to world) about `center`.
    Box {
        center: Vector3<f64>,
        half_extents: Vector3<f64>,
        rotation: UnitQuaternion<f64>,
    },
    /// The body stays on the side `normal` (non-zero, any length) points to.
    HalfSpace {
        point: Vector3<f64>,
        normal: Vector3<f64>,
    },
}

/// The most obstacles a job may list: every one is a constraint at every
/// node and feature point, so the barrier's cost per Newton iteration is
/// nodes x points x obstacles (and the per-node Hessian blocks sum over
/// them); 64 keeps a 10^4-node job's constraints under 10^7 with a few
/// points, a few milliseconds a pass.
pub const MAX_OBSTACLES: usize = 64;

/// The most constraints (nodes x feature points x obstacles) an obstacle
/// job may have on its largest grid: bounds a solve's memory (the list of
/// constraints and a pass over them per line-search step, tens of
/// megabytes here) and time (tens of milliseconds a pass).
pub const MAX_CONSTRAINTS: usize = 1_000_000;

/// The obstacles of a problem and the radii of the feature points' balls.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct Obstacles {
    pub shapes: Vec<Obstacle>,
    /// One radius per feature point of the body (empty: all 0).
    pub radii: Vec<f64>,
    /// The check of the motion between nodes, if asked for.
    pub refine: Option<Refine>,
}

/// The check of the samples' clearance: the constraint holds at the nodes,
/// and between them the motion may dip below it by `O(h^2)`. After a solve,
/// the motion's clearance is evaluated at `times`; wherever it is below
/// `-depth`, the anchor intervals holding those times get twice the steps
/// (`Problem::refinement`) and the job is solved again, until no time dips
/// that deep, or after [`MAX_REFINEMENTS`] rounds, or when the next grid
/// would pass [`REFINED_NODES`] times the job's own nodes or the node cap.
#[derive(Clone, Debug, PartialEq)]
pub struct Refine {
    pub times: Vec<f64>,
    /// How deep (length units, > 0) a sample may dip into an obstacle.
    pub depth: f64,
}

/// The most rounds of refinement of [`Refine`].
pub const MAX_REFINEMENTS: usize = 6;

/// The most nodes a refined grid may have, in multiples of the job's own
/// (what the memory budget and the answer's bound reserve for such a job).
pub const REFINED_NODES: usize = 16;

/// A signed distance with its gradient and Hessian in world coordinates.
#[derive(Clone, Copy, Debug)]
pub(super) struct Distance {
    pub value: f64,
    pub gradient: Vector3<f64>,
    pub hessian: Matrix3<f64>,
}

impl Obstacle {
    /// The obstacle scaled about the origin by `factor` (the internal units).
    pub(super) fn scaled(&self, factor: f64) -> Obstacle {
        match *self {
            Obstacle::Sphere { center, radius } => Obstacle::Sphere {
                center: center * factor,
                radius: radius * factor,
            },
            Obstacle::Box {
                center,
                half_extents,
                rotation,
            } => Obstacle::Box {
                center: center * factor,
                half_extents: half_extents * factor,
                rotation,
            },
            Obstacle::HalfSpace { point, normal } => Obstacle::HalfSpace {
                point: point * factor,
                normal,
            },
        }
    }

    /// The signed distance of `x` (positive outside).
    pub fn signed_distance(&self, x: &Vector3<f64>) -> f64 {
        self.distance(x).value
    }

    /// The signed distance of `x` with its derivatives.
    pub(super) fn distance(&self, x: &Vector3<f64>) -> Distance {
        match *self {
            Obstacle::Sphere { center, radius } => {
                let d = x - center;
                let norm = d.norm();
                if norm == 0.0 {
                    // The center: any direction is steepest; inside anyway.
                    return Distance {
                        value: -radius,
                        gradient: Vector3::x(),
                        hessian: Matrix3::zeros(),
                    };
                }
                let n = d / norm;
                Distance {
                    value: norm - radius,
                    gradient: n,
                    hessian: (Matrix3::identity() - n * n.transpose()) / norm,
                }
            }
            Obstacle::HalfSpace { point, normal } => {
                let n = normal / normal.norm();
                Distance {
                    value: (x - point).dot(&n),
                    gradient: n,
                    hessian: Matrix3::zeros(),
                }
            }
            Obstacle::Box {
                center,
                half_extents,
                rotation,
            } => {
                let local = rotation.inverse_transform_vector(&(x - center));
                let excess = local.abs() - half_extents;
                let sign = local.map(|c| if c < 0.0 { -1.0 } else { 1.0 });
                if excess.iter().any(|e| *e > 0.0) {
                    let outside = excess.map(|e| e.max(0.0));
                    let value = outside.norm();
                    let g = outside.component_mul(&sign) / value;
                    let mask = Matrix3::from_diagonal(&excess.map(|e| f64::from(e > 0.0)));
                    let h = (mask - g * g.transpose()) / value;
                    let r = rotation.to_rotation_matrix().into_inner();
                    Distance {
                        value,
                        gradient: r * g,
                        hessian: r * h * r.transpose(),
                    }
                } else {
                    // Inside: minus the depth below the nearest face.
                    let axis = excess.imax();
                    let mut g = Vector3::zeros();
                    g[axis] = sign[axis];
                    Distance {
                        value: excess[axis],
                        gradient: rotation * g,
                        hessian: Matrix3::zeros(),
                    }
                }
            }
        }
    }
}

/// Where the smallest clearance of a set of poses is.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Contact {
    /// `phi(x_j) - r_j`: negative is a penetration by that depth.
    pub clearance: f64,
    /// Index into the body's feature points.
    pub point: usize,
    /// Index into the obstacles.
    pub obstacle: usize,
}

impl Obstacles {
    pub fn is_empty(&self) -> bool {
        self.shapes.is_empty()
    }

    /// The radius of feature point `j`'s ball.
    pub fn radius(&self, j: usize) -> f64 {
        self.radii.get(j).copied().unwrap_or(0.0)
    }

    /// The smallest clearance of the body's balls at `pose`, or `None`
    /// without obstacles. `points` are the body's feature points (body
    /// coordinates).
    pub fn contact(&self, points: &[Vector3<f64>], pose: &Pose) -> Option<Contact> {
        let mut best: Option<Contact> = None;
        for (j, p) in points.iter().enumerate() {
            let x = pose.apply(p);
            for (o, obstacle) in self.shapes.iter().enumerate() {
                let clearance = obstacle.signed_distance(&x) - self.radius(j);
                if best.is_none_or(|b| clearance < b.clearance) {
                    best = Some(Contact {
                        clearance,
                        point: j,
                        obstacle: o,
                    });
                }
            }
        }
        best
    }

    /// Every (point, obstacle) pair whose ball penetrates at `pose`, with
    /// the depth: for refusing a key that collides.
    pub fn penetrations(&self, points: &[Vector3<f64>], pose: &Pose) -> Vec<Contact> {
        let mut found = Vec::new();
        for (j, p) in points.iter().enumerate() {
            let x = pose.apply(p);
            for (o, obstacle) in self.shapes.iter().enumerate() {
                let clearance = obstacle.signed_distance(&x) - self.radius(j);
                if clearance < 0.0 {
                    found.push(Contact {
                        clearance,
                        point: j,
                        obstacle: o,
                    });
                }
            }
        }
        found
    }

    /// The obstacles in internal units (lengths times `factor`).
    pub(super) fn scaled(&self, factor: f64) -> Obstacles {
        Obstacles {
            shapes: self.shapes.iter().map(|o| o.scaled(factor)).collect(),
            radii: self.radii.iter().map(|r| r * factor).collect(),
            // (The check runs around the grid solves, in the job's units.)
            refine: None,
        }
    }
}

/// The clearance report of a solved motion, in the job's units.
#[derive(Clone, Debug, PartialEq)]
pub struct Clearance {
    /// The smallest clearance over the nodes, and where it is.
    pub minimum: f64,
    pub time: f64,
    pub point: usize,
    pub obstacle: usize,
    /// How far the motion between nodes dips below the clearance of the
    /// nodes around it, as measured at the middle of every node interval:
    /// the largest `min(c_k, c_k+1) - c(t_k+1/2)` over the intervals,
    /// points and obstacles (0 if none dips). It shrinks with the grid
    /// (like `h^2`: the samples' cubic pieces bow away from their chords
    /// by `h^2 |x''| / 8`).
    pub between_nodes: f64,
    /// Constraints the solve held at equality (with a multiplier).
    pub active_constraints: usize,
    /// The largest multiplier of an active constraint (objective per
    /// length), and the smallest (>= 0 at a KKT point).
    pub max_multiplier: f64,
    pub min_multiplier: f64,
    /// Rounds of refinement where samples dipped too deep ([`Refine`]).
    pub refinements: usize,
    /// With [`Refine`], the smallest clearance of the motion at its check
    /// times, after the last round.
    pub sample_minimum: Option<f64>,
    /// The KKT residual: the norm of the Lagrangian's gradient (both
    /// halves, the barycenters' per square root of mass, the rotations'
    /// per square root of inertia), relative to the objective gradient's.
    pub kkt_residual: f64,
    /// Whether the feasibility phase pushed every node clear of every
    /// obstacle (false: its penalty reached its last raise with some node
    /// still inside, `minimum` is negative and the run's reason is
    /// `infeasible`).
    pub feasible: bool,
}

/// The clearance report of a solved motion from its nodes and samples
/// (job units); the solve's own numbers (active constraints, multipliers,
/// residual, feasibility) are the caller's to fill in.
pub(super) fn clearance(obstacles: &Obstacles, solution: &Solution) -> Clearance {
    let points: Vec<Vector3<f64>> = solution
        .body
        .feature_points()
        .iter()
        .map(|(p, _)| *p)
        .collect();
    let pairs = points.len() * obstacles.shapes.len();
    // Every (point, obstacle) clearance at a pose, point-major.
    let all = |pose: &Pose| -> Vec<f64> {
        let mut out = Vec::with_capacity(pairs);
        for (j, p) in points.iter().enumerate() {
            let x = pose.apply(p);
            for obstacle in &obstacles.shapes {
                out.push(obstacle.signed_distance(&x) - obstacles.radius(j));
            }
        }
        out
    };
    let grid = &solution.grid;
    let at_nodes: Vec<Vec<f64>> = solution.nodes.iter().map(all).collect();
    let mut report = Clearance {
        minimum: f64::INFINITY,
        time: grid.times[0],
        point: 0,
        obstacle: 0,
        between_nodes: 0.0,
        active_constraints: 0,
        max_multiplier: 0.0,
        min_multiplier: 0.0,
        kkt_residual: 0.0,
        feasible: true,
        refinements: 0,
        sample_minimum: None,
    };
    for (k, values) in at_nodes.iter().enumerate() {
        for (i, &c) in values.iter().enumerate() {
            if c < report.minimum {
                report.minimum = c;
                report.time = grid.times[k];
                report.point = i / obstacles.shapes.len();
                report.obstacle = i % obstacles.shapes.len();
            }
        }
    }
    let intervals = if grid.closed {
        grid.len()
    } else {
        grid.len() - 1
    };
    for k in 0..intervals {
        let next = (k + 1) % grid.len();
        let middle = all(&solution.sample(grid.times[k] + 0.5 * grid.steps[k]).pose);
        for (i, c) in middle.iter().enumerate() {
            let dip = at_nodes[k][i].min(at_nodes[next][i]) - c;
            report.between_nodes = report.between_nodes.max(dip);
        }
    }
    report
}
