//! The solved motion, evaluated at any time with velocities and
//! accelerations.
//!
//! The barycenter is the C2 cubic spline through the node barycenters, knots
//! at the node times: natural for an open motion (the barycenter path of
//! every energy here has zero acceleration at free ends; for E2 it is the
//! natural spline itself, seed Theorem 3), periodic for a closed one.
//!
//! The rotation is the C2 cubic spline `p(t)` through the node quaternions,
//! made sign-continuous (`q_k . q_{k+1} >= 0`), normalized:
//! `u(t) = p(t) / |p(t)|`. It is unit (orthonormal matrices) everywhere,
//! hits the nodes (to rounding), is C2 wherever `p != 0` (the spline stays
//! within O(h^2) of the chords between neighboring unit quaternions, which
//! keep at least `cos(pi/4)` from 0), and commutes with changes of the fixed and the body
//! frame, which act on quaternions linearly. A closed loop whose quaternions
//! come back as `-q_0` (an odd number of full turns in the double cover)
//! takes the antiperiodic spline, `p(t + T) = -p(t)`, the same rotations.
//! An open motion's quaternion spline takes its end second derivatives from
//! the nodes' second differences: the optimum's angular acceleration at a
//! free end is not zero (it balances `omega x J omega`), so the natural end
//! condition would be wrong there by O(1) in the angular acceleration.
//!
//! Both splines interpolate second-order accurate nodes to fourth order, so
//! the samples are as accurate as the nodes: `O(h^2)` in the poses and
//! velocities, and in the accelerations away from interpolated keys. At such
//! a key the nodes' own error has a kink (zero at the key node), so their
//! second differences, and any C2 curve's accelerations through them, are
//! O(h) off within a few steps of it (tests/motion_theorems.rs, Theorem 3).
//!
//! That is for a motion whose objective has E2, which is C2. A pure E1
//! motion is not: it is a free motion between keys (seed Theorem 4) whose
//! velocity jumps at every key, so it is interpolated the same way key
//! interval by key interval, each piece open (natural barycenter, whose
//! path is straight there, and extrapolated quaternion ends), C2 between
//! the keys and with the motion's own kink at each.

use std::sync::OnceLock;

use nalgebra::{Quaternion, UnitQuaternion, Vector3, Vector4};

use super::body::Body;
use super::energy::Energies;
use super::grid::Grid;
use super::obstacles::{Clearance, Obstacles};
use super::pose::Pose;
use super::problem::{EnergyWeights, Key, Problem};
use super::refinement::EstimatedError;
use super::report::Convergence;
use super::robust::RobustFit;
use super::spline::{self, CubicSpline, End, SplineError};
use super::watch::{Stop, Watch};

/// The motion at one time.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Sample {
    pub time: f64,
    pub pose: Pose,
    /// The velocity of the body frame's origin (the point the translation moves).
    pub velocity: Vector3<f64>,
    /// The angular velocity in the fixed frame.
    pub angular_velocity: Vector3<f64>,
    /// The acceleration of the body frame's origin.
    pub acceleration: Vector3<f64>,
    /// The angular acceleration in the fixed frame: the derivative of
    /// `angular_velocity`.
    pub angular_acceleration: Vector3<f64>,
}

/// A solved motion: node poses on the grid, energies and the run's report.
#[derive(Clone, Debug)]
pub struct Solution {
    pub body: Body,
    pub keys: Vec<Key>,
    pub grid: Grid,
    /// One pose per node (one period, no repeated first node, when closed).
    pub nodes: Vec<Pose>,
    pub energies: Energies,
    /// RMS feature-point distance of the motion from each key.
    pub key_deviations: Vec<f64>,
    pub convergence: Convergence,
    /// The discretization error, estimated from the grid of half the steps
    /// (`None` where there is none).
    pub estimated_error: Option<EstimatedError>,
    /// The Huber loss's report (`None` for least squares).
    pub robust: Option<RobustFit>,
    /// The obstacles' clearance report (`None` without obstacles).
    pub clearance: Option<Clearance>,
    /// The problem's obstacles (job units), for the samples' clearance.
    pub obstacles: Obstacles,
    /// The objective's weights, which choose the interpolant.
    energy: EnergyWeights,
    /// The barycenter and rotation paths through the nodes, made at the
    /// first sample: a grid a stop discards is never interpolated (at 10^6
    /// nodes the splines take about 100 ms, which would delay the stop).
    paths: OnceLock<Paths>,
}

/// The interpolants.
#[derive(Clone, Debug)]
enum Paths {
    /// Piece `i` holds from `starts[i]` on: one piece in all, C2, for a
    /// motion whose objective has E2; one per key interval for a pure E1
    /// motion, which is a free rigid-body motion between keys (seed
    /// Theorem 4) whose velocity jumps at every key, a kink that a C2 curve
    /// through the nodes would round off with an O(h) error.
    Pieces {
        starts: Vec<f64>,
        pieces: Vec<Piece>,
        /// A closed motion whose pieces start at a later node than the
        /// first (split at twists): times before `starts[0]` are those one
        /// period later, on the last piece, which runs round the seam.
        wrap: Option<f64>,
    },
    /// One node, or nodes whose times cannot be told apart.
    Still(Pose),
    /// Nodes no spline takes (a number in them is not finite): every sample
    /// is NaN, which the result refuses as any non-finite answer (422).
    NotFinite,
}

#[derive(Clone, Debug)]
struct Piece {
    barycenter: CubicSpline<3>,
    /// Quaternion coordinates `(x, y, z, w)`, sign-continuous.
    rotation: CubicSpline<4>,
}

/// Why no paths were made: a spline refused its knots, or the watch said
/// stop (the paths of a grid that a stop discards are not needed).
enum Unmade {
    Spline,
    Stopped,
}

impl From<SplineError> for Unmade {
    fn from(_: SplineError) -> Unmade {
        Unmade::Spline
    }
}

/// `Err(Stopped)` when the watch says stop: looked at between the splines,
/// each one or two passes over the nodes (about 40 ms at 10^6 nodes).
fn look(watch: &Watch<'_>) -> Result<(), Unmade> {
    watch.stopped().map_or(Ok(()), |_| Err(Unmade::Stopped))
}

/// The nodes a piece runs through.
struct Knots {
    times: Vec<f64>,
    barycenters: Vec<Vector3<f64>>,
    quaternions: Vec<Vector4<f64>>,
}

impl Knots {
    /// Keeps only the nodes whose time exceeds the last one kept: on a grid
    /// whose steps are below the resolution of its times (keys 1e-20 apart
    /// at time 1 pass validation) no sample time can tell such nodes apart
    /// either, and a spline needs increasing knots.
    fn increasing(mut self) -> Knots {
        let mut kept = 0;
        for k in 0..self.times.len() {
            if kept == 0 || self.times[k] > self.times[kept - 1] {
                self.times[kept] = self.times[k];
                self.barycenters[kept] = self.barycenters[k];
                self.quaternions[kept] = self.quaternions[k];
                kept += 1;
            }
        }
        self.truncate(kept);
        self
    }

    fn truncate(&mut self, len: usize) {
        self.times.truncate(len);
        self.barycenters.truncate(len);
        self.quaternions.truncate(len);
    }

    /// The open splines through the knots: the barycenter natural, the
    /// quaternions with extrapolated end curvatures (module doc).
    fn open(self, watch: &Watch<'_>) -> Result<Piece, Unmade> {
        let barycenter = CubicSpline::natural(self.times.clone(), self.barycenters)?;
        look(watch)?;
        Ok(Piece {
            barycenter,
            rotation: CubicSpline::extrapolated(self.times, self.quaternions)?,
        })
    }

    /// The periodic splines through the knots of a whole closed grid;
    /// antiperiodic in the quaternions when the loop comes back as `-q_0`.
    fn closed(self, period: f64, watch: &Watch<'_>) -> Result<Piece, Unmade> {
        let q = &self.quaternions;
        let flipped = q[0].dot(&q[q.len() - 1]) < 0.0;
        let barycenter = CubicSpline::periodic(self.times.clone(), self.barycenters, period)?;
        look(watch)?;
        let rotation = if flipped {
            CubicSpline::antiperiodic(self.times, self.quaternions, period)?
        } else {
            CubicSpline::periodic(self.times, self.quaternions, period)?
        };
        Ok(Piece {
            barycenter,
            rotation,
        })
    }
}

/// The nodes' quaternions, each flipped into its predecessor's hemisphere.
fn sign_continuous(nodes: &[Pose]) -> Vec<Vector4<f64>> {
    let mut quaternions: Vec<Vector4<f64>> = Vec::with_capacity(nodes.len());
    for pose in nodes {
        let q = pose.rotation.coords;
        let q = match quaternions.last() {
            Some(previous) if previous.dot(&q) < 0.0 => -q,
            _ => q,
        };
        quaternions.push(q);
    }
    quaternions
}

impl Paths {
    /// The paths through `nodes`; `None` when `watch` says stop first.
    fn new(
        energy: &EnergyWeights,
        keys: &[Key],
        body: &Body,
        grid: &Grid,
        nodes: &[Pose],
        watch: &Watch<'_>,
    ) -> Option<Paths> {
        let Some(&first) = nodes.first() else {
            return Some(Paths::Still(Pose::identity()));
        };
        let barycenters: Vec<Vector3<f64>> = nodes.iter().map(|p| body.barycenter_at(p)).collect();
        let mut wrap = None;
        let n = nodes.len();
        let times = &grid.times;
        let (_, end) = grid.range();
        let quaternions = sign_continuous(nodes);
        if watch.stopped().is_some() {
            return None;
        }
        let pieces: Result<Vec<(f64, Piece)>, Unmade> =
            if (energy.e2 > 0.0 || energy.e3 > 0.0) && !grid.twist_nodes.is_empty() {
                if grid.closed && grid.twist_nodes[0] > 0 {
                    wrap = Some(end - times[0]);
                }
                clamped_pieces(keys, body, grid, barycenters, quaternions, watch)
            } else if energy.e2 > 0.0 || energy.e3 > 0.0 {
                let mut all = Knots {
                    times: times.clone(),
                    barycenters,
                    quaternions,
                }
                .increasing();
                if grid.closed {
                    // The closing step must be one a time can tell too.
                    let closing = all.times.partition_point(|&t| t < end).max(1);
                    all.truncate(closing);
                }
                match all.times.len() {
                    0 | 1 => Ok(Vec::new()),
                    _ if grid.closed => all
                        .closed(end - times[0], watch)
                        .map(|p| vec![(times[0], p)]),
                    _ => all.open(watch).map(|p| vec![(times[0], p)]),
                }
            } else {
                // One piece per key interval, from its first key's node to the
                // next key's; a closed grid's last one reaches node 0 again at
                // the end of the period, its quaternion in the last node's
                // hemisphere.
                // (A key between nodes, of a stream fitted on a coarser
                // grid, spreads its pull over two nodes and ends no piece.)
                let mut ends: Vec<usize> = grid
                    .key_nodes
                    .iter()
                    .zip(&grid.key_fractions)
                    .filter(|(_, a)| **a == 0.0)
                    .map(|(&node, _)| node)
                    .collect();
                if grid.closed {
                    ends.push(n);
                }
                ends.windows(2)
                    .filter_map(|w| {
                        let range = w[0]..(w[1] + 1).min(n);
                        let mut piece = Knots {
                            times: times[range.clone()].to_vec(),
                            barycenters: barycenters[range.clone()].to_vec(),
                            quaternions: quaternions[range].to_vec(),
                        };
                        if w[1] == n {
                            let q = quaternions[0];
                            piece.times.push(end);
                            piece.barycenters.push(barycenters[0]);
                            piece.quaternions.push(if q.dot(&quaternions[n - 1]) < 0.0 {
                                -q
                            } else {
                                q
                            });
                        }
                        let piece = piece.increasing();
                        let start = piece.times[0];
                        // A key interval no time falls in needs no piece.
                        (piece.times.len() > 1).then(|| piece.open(watch).map(|p| (start, p)))
                    })
                    .collect()
            };
        Some(match pieces {
            Ok(pieces) if pieces.is_empty() => Paths::Still(first),
            Ok(pieces) => {
                let (starts, pieces) = pieces.into_iter().unzip();
                Paths::Pieces {
                    starts,
                    pieces,
                    wrap,
                }
            }
            Err(Unmade::Spline) => Paths::NotFinite,
            Err(Unmade::Stopped) => return None,
        })
    }
}

/// The pieces of an E2 motion split at its twist keys: between consecutive
/// ones (and the ends of an open grid), each clamped to the key's velocity
/// where it ends at one, the motion's own C2 splines elsewhere. A closed
/// grid's last piece runs from its last twist key round the seam to its
/// first. The quaternion's derivative at a key is `q' = omega q / 2`
/// (fixed-frame `omega` as a pure quaternion), the barycenter's
/// `q' = v + omega x (R s)`: sampled there, the motion has the key's twist
/// exactly.
fn clamped_pieces(
    keys: &[Key],
    body: &Body,
    grid: &Grid,
    barycenters: Vec<Vector3<f64>>,
    quaternions: Vec<Vector4<f64>>,
    watch: &Watch<'_>,
) -> Result<Vec<(f64, Piece)>, Unmade> {
    let n = grid.len();
    let (start, end) = grid.range();
    let period = end - start;
    let twists = &grid.twist_nodes;
    let mut bounds: Vec<usize> = Vec::with_capacity(twists.len() + 2);
    if grid.closed {
        bounds.extend(twists);
        bounds.push(twists[0] + n);
    } else {
        bounds.push(0);
        bounds.extend(twists.iter().filter(|&&k| k > 0 && k + 1 < n));
        bounds.push(n - 1);
    }
    let twist_at = |node: usize| {
        // (Key nodes ascend, and a key on a node comes before those
        // between it and the next.)
        let key = grid.key_nodes.partition_point(|&k| k < node);
        (grid.key_nodes.get(key) == Some(&node) && grid.key_fractions[key] == 0.0).then_some(())?;
        Some((&keys[key], keys[key].twist?))
    };
    let s = body.barycenter();
    bounds
        .windows(2)
        .filter_map(|w| {
            let mut knots = Knots {
                times: Vec::with_capacity(w[1] - w[0] + 1),
                barycenters: Vec::with_capacity(w[1] - w[0] + 1),
                quaternions: Vec::with_capacity(w[1] - w[0] + 1),
            };
            for i in w[0]..=w[1] {
                let (k, laps) = (i % n, (i / n) as f64);
                let q = quaternions[k];
                let q = match knots.quaternions.last() {
                    Some(previous) if previous.dot(&q) < 0.0 => -q,
                    _ => q,
                };
                knots.times.push(grid.times[k] + laps * period);
                knots.barycenters.push(barycenters[k]);
                knots.quaternions.push(q);
            }
            let knots = knots.increasing();
            // A key interval no time falls in needs no piece.
            let last = knots.times.len().checked_sub(1).filter(|&l| l > 0)?;
            let end_of = |node: usize, index: usize| match twist_at(node % n) {
                Some((key, twist)) => {
                    let arm = key.pose.rotation * s;
                    let q = knots.quaternions[index];
                    let omega = Quaternion::from_imag(twist.angular_velocity);
                    let q_dot = (omega * Quaternion::from(q)).coords * 0.5;
                    (
                        End::Derivative(twist.velocity + twist.angular_velocity.cross(&arm)),
                        End::Derivative(q_dot),
                    )
                }
                None => (
                    End::SecondDerivative(Vector3::zeros()),
                    End::SecondDerivative(spline::extrapolated_second_derivative(
                        &knots.times,
                        &knots.quaternions,
                        index > 0,
                    )),
                ),
            };
            let (bary_start, rot_start) = end_of(w[0], 0);
            let (bary_end, rot_end) = end_of(w[1], last);
            let first_time = knots.times[0];
            let piece = || -> Result<Piece, Unmade> {
                look(watch)?;
                let barycenter = CubicSpline::with_ends(
                    knots.times.clone(),
                    knots.barycenters,
                    bary_start,
                    bary_end,
                )?;
                look(watch)?;
                let rotation =
                    CubicSpline::with_ends(knots.times, knots.quaternions, rot_start, rot_end)?;
                Ok(Piece {
                    barycenter,
                    rotation,
                })
            };
            Some(piece().map(|p| (first_time, p)))
        })
        .collect()
}

impl Solution {
    pub(super) fn new(
        problem: &Problem,
        grid: Grid,
        nodes: Vec<Pose>,
        energies: Energies,
        key_deviations: Vec<f64>,
        convergence: Convergence,
    ) -> Solution {
        Solution {
            body: problem.body.clone(),
            keys: problem.keys.clone(),
            grid,
            nodes,
            energies,
            key_deviations,
            convergence,
            estimated_error: None,
            robust: None,
            clearance: None,
            obstacles: problem.obstacles.clone(),
            energy: problem.energy,
            paths: OnceLock::new(),
        }
    }

    fn paths(&self) -> &Paths {
        self.paths.get_or_init(|| {
            Paths::new(
                &self.energy,
                &self.keys,
                &self.body,
                &self.grid,
                &self.nodes,
                &Watch::default(),
            )
            .expect("an unwatched interpolation never stops")
        })
    }

    /// Makes the interpolant now, looking at `watch` between its splines:
    /// for a run about to sample this motion at every node of another grid
    /// (the next grid's start, the error estimate). `Err` when it says stop.
    pub(super) fn interpolate(&self, watch: &Watch<'_>) -> Result<(), Stop> {
        if self.paths.get().is_none() {
            let paths = Paths::new(
                &self.energy,
                &self.keys,
                &self.body,
                &self.grid,
                &self.nodes,
                watch,
            );
            match paths {
                Some(paths) => {
                    let _ = self.paths.set(paths);
                }
                None => return Err(watch.stopped().unwrap_or(Stop::Cancelled)),
            }
        }
        Ok(())
    }

    /// The time span: `[t_first, t_last]`, or one period for a closed motion.
    pub fn range(&self) -> (f64, f64) {
        self.grid.range()
    }

    /// The motion at time `t` (clamped into [`Solution::range`]).
    pub fn sample(&self, t: f64) -> Sample {
        let (start, end) = self.range();
        let t = if t.is_nan() {
            start
        } else {
            t.clamp(start, end)
        };
        let (barycenter, rotation, at) = match self.paths() {
            Paths::NotFinite => {
                let nan = Vector3::repeat(f64::NAN);
                return Sample {
                    time: t,
                    pose: Pose::new(
                        UnitQuaternion::new_unchecked(Quaternion::new(f64::NAN, 0.0, 0.0, 0.0)),
                        nan,
                    ),
                    velocity: nan,
                    angular_velocity: nan,
                    acceleration: nan,
                    angular_acceleration: nan,
                };
            }
            Paths::Still(pose) => {
                return Sample {
                    time: t,
                    pose: *pose,
                    velocity: Vector3::zeros(),
                    angular_velocity: Vector3::zeros(),
                    acceleration: Vector3::zeros(),
                    angular_acceleration: Vector3::zeros(),
                };
            }
            Paths::Pieces {
                starts,
                pieces,
                wrap,
            } => {
                let at = match wrap {
                    Some(period) if t < starts[0] => t + period,
                    _ => t,
                };
                let piece = &pieces[starts.partition_point(|&s| s <= at).saturating_sub(1)];
                (&piece.barycenter, &piece.rotation, at)
            }
        };
        let (q, q_dot, q_ddot) = barycenter.evaluate(at);
        let (p, p_dot, p_ddot) = rotation.evaluate(at);
        let turning = normalized(p, p_dot, p_ddot);

        // The body frame's origin is the barycenter less the arm `R s`,
        // which turns with the body: `arm' = omega x arm`.
        let arm = turning.rotation * self.body.barycenter();
        let (omega, alpha) = (turning.angular_velocity, turning.angular_acceleration);
        Sample {
            time: t,
            pose: Pose::new(turning.rotation, q - arm),
            velocity: q_dot - omega.cross(&arm),
            angular_velocity: omega,
            acceleration: q_ddot - alpha.cross(&arm) - omega.cross(&omega.cross(&arm)),
            angular_acceleration: alpha,
        }
    }
}

/// A rotation with its fixed-frame angular velocity and acceleration.
struct Turning {
    rotation: UnitQuaternion<f64>,
    angular_velocity: Vector3<f64>,
    angular_acceleration: Vector3<f64>,
}

/// `u = p / |p|` and its motion, from `p` and its first two derivatives.
///
/// With `r = |p|`, `a = p . p'`, `b = p' . p' + p . p''`:
/// `u' = p' / r - p a / r^3`,
/// `u'' = p'' / r - 2 p' a / r^3 - p b / r^3 + 3 p a^2 / r^5`.
/// A unit quaternion moves by `u' = omega u / 2` (fixed-frame `omega` as a
/// pure quaternion), so `omega = 2 u' conj(u)`; differentiating,
/// `alpha = 2 (u'' conj(u) + u' conj(u'))`, whose second term `|u'|^2` is
/// real: `alpha = 2 vec(u'' conj(u))`.
fn normalized(p: Vector4<f64>, p_dot: Vector4<f64>, p_ddot: Vector4<f64>) -> Turning {
    let r = p.norm();
    let u = p / r;
    // `a / r^2` and `b / r^2`: the relative rates.
    let a = p.dot(&p_dot) / (r * r);
    let b = (p_dot.norm_squared() + p.dot(&p_ddot)) / (r * r);
    let u_dot = p_dot / r - u * a;
    let u_ddot = p_ddot / r - p_dot * (2.0 * a / r) - u * b + u * (3.0 * a * a);
    let conjugate = Quaternion::from(u).conjugate();
    let angular =
        |derivative: Vector4<f64>| (Quaternion::from(derivative) * conjugate).vector() * 2.0;
    Turning {
        rotation: UnitQuaternion::new_normalize(Quaternion::from(u)),
        angular_velocity: angular(u_dot),
        angular_acceleration: angular(u_ddot),
    }
}
