//! From a parsed [`Job`] to a [`ValidJob`], collecting every problem at once.
//!
//! Parts that are themselves invalid are replaced by harmless stand-ins (an
//! identity rotation, a regular body) so that the rest of the job is still
//! checked: `Problem::check` never looks at the body or the rotations, so the
//! stand-ins cannot cause or hide an error of their own.

use std::cmp::Ordering;
use std::time::Duration;

use nalgebra::{Matrix3, Quaternion, Rotation3, Unit, UnitQuaternion, Vector3};

use super::job::{
    BodySpec, DEFAULT_SAMPLE_COUNT, DEFAULT_STEPS_PER_INTERVAL, DiscretizationSpec, FitSpec, Job,
    KeySpec, KeyStreamSpec, LossSpec, ObstacleSpec, OutputFormat, OutputSpec, RotationSpec,
    SamplesSpec, SolverSpec, StreamFormat,
};
use super::result::QuaternionOut;
use super::shape::ROTATION_FORMS;
use super::stream;
use super::{FieldError, Limits, ValidJob};
use crate::motion::{
    Acceleration, Body, BodyError, Closure, Discretization, EnergyWeights, Key, Loss,
    MAX_OBSTACLES, Obstacle, Obstacles, Pose, Problem, ProblemError, Refine, Twist,
};

/// How far a quaternion's norm, or a matrix's orthonormality and determinant,
/// may be off before the rotation is refused rather than normalized: a
/// quaternion or matrix rounded to 4 decimals, as a GUI shows it, is within
/// about 1e-4.
pub const ROTATION_TOLERANCE: f64 = 1e-3;

/// Below this, a rotation's departure from unit norm or orthonormality is
/// rounding of double-precision numbers (a few thousand ulps), and its
/// normalization changes nothing a job means; above it, a warning says so.
const ROUNDING_LEVEL: f64 = 1e-12;

/// An angle beyond a full turn is allowed, but it is usually degrees.
const FULL_TURN: f64 = std::f64::consts::TAU;

/// The most Newton iterations a job may ask for (a quadratically convergent
/// method needs tens; this only keeps a typo from meaning "forever").
pub const MAX_ITERATIONS_LIMIT: u64 = 10_000;

/// A node step must be at least this fraction of the largest time's magnitude,
/// so that consecutive node times stay distinct floating-point numbers.
const TIME_RESOLUTION: f64 = 1e-12;

/// The longest and shortest node step, in the job's time unit: E2 divides by
/// the steps' cubes and the samples' Hermite cubics multiply by them, so a
/// step's cube and its reciprocal must both stay finite and non-zero
/// (1e-300..1e300, inside f64's 2.2e-308..1.8e308).
const STEP_RANGE: (f64, f64) = (1e-100, 1e100);

/// Every offending field of a job, and every change made to one, in the
/// order found.
#[derive(Default)]
struct Findings {
    errors: Vec<FieldError>,
    warnings: Vec<FieldError>,
}

impl Findings {
    /// The field is refused.
    fn push(&mut self, pointer: impl Into<String>, message: impl Into<String>) {
        self.errors.push(FieldError {
            pointer: pointer.into(),
            message: message.into(),
        });
    }

    /// The field is taken, changed or questionable as the message says.
    fn warn(&mut self, pointer: impl Into<String>, message: impl Into<String>) {
        self.warnings.push(FieldError {
            pointer: pointer.into(),
            message: message.into(),
        });
    }

    /// How many refusals so far.
    fn len(&self) -> usize {
        self.errors.len()
    }
}

/// Which form the body came in, so that its errors point at what was given.
#[derive(Clone, Copy, PartialEq)]
enum BodyForm {
    Points,
    Moments,
}

/// A key's twist: `velocity` and `angular_velocity` together or not at all,
/// and `acceleration` and `angular_acceleration` likewise, only with a
/// velocity (whether E3 is there to honour them, [`Problem::check`] says).
fn twist(key: &KeySpec, i: usize, errors: &mut Findings) -> Option<Twist> {
    let acceleration = match (key.acceleration, key.angular_acceleration) {
        (Some(a), Some(alpha)) => Some(Acceleration {
            linear: Vector3::from(a),
            angular: Vector3::from(alpha),
        }),
        (None, None) => None,
        // (No twist then, so that the half is refused once, not again as missing.)
        (Some(_), None) => {
            errors.push(
                format!("/keys/{i}/angular_acceleration"),
                "an acceleration needs its angular_acceleration too (give [0, 0, 0] for none): \
                 both or neither",
            );
            return None;
        }
        (None, Some(_)) => {
            errors.push(
                format!("/keys/{i}/acceleration"),
                "an angular_acceleration needs its acceleration too (give [0, 0, 0] for none): \
                 both or neither",
            );
            return None;
        }
    };
    if acceleration.is_some() && key.velocity.is_none() && key.angular_velocity.is_none() {
        errors.push(
            format!("/keys/{i}/acceleration"),
            "an acceleration needs the key's velocity and angular_velocity too: a minimum-jerk \
             motion is split at a key with a prescribed state, which is its velocity and \
             acceleration together",
        );
    }
    match (key.velocity, key.angular_velocity) {
        (Some(v), Some(w)) => Some(Twist {
            velocity: Vector3::from(v),
            angular_velocity: Vector3::from(w),
            acceleration,
        }),
        (None, None) => None,
        (Some(_), None) => {
            errors.push(
                format!("/keys/{i}/angular_velocity"),
                "a velocity needs its angular_velocity too (give [0, 0, 0] for none): a twist is \
                 both or neither",
            );
            None
        }
        (None, Some(_)) => {
            errors.push(
                format!("/keys/{i}/velocity"),
                "an angular_velocity needs its velocity too (give [0, 0, 0] for none): a twist is \
                 both or neither",
            );
            None
        }
    }
}

pub(super) fn validate(job: Job, limits: &Limits) -> Result<ValidJob, Vec<FieldError>> {
    let mut errors = Findings::default();

    let body = body(&job.body, &mut errors);
    let body_ok = body.is_some();

    let mut rotations_ok = true;
    let given: Vec<Key> = job
        .keys
        .iter()
        .enumerate()
        .map(|(i, key)| {
            let before = errors.len();
            let rotation = rotation(&key.rotation, &format!("/keys/{i}/rotation"), &mut errors);
            rotations_ok &= errors.len() == before;
            Key {
                time: key.time,
                pose: Pose::new(
                    rotation.unwrap_or_else(UnitQuaternion::identity),
                    Vector3::from(key.translation),
                ),
                weight: key.weight,
                twist: twist(key, i, &mut errors),
            }
        })
        .collect();
    let streamed = job
        .key_stream
        .as_ref()
        .map(|spec| stream_keys(spec, &mut errors))
        .unwrap_or_default();
    let (keys, origins) = merged(given, streamed);
    // Absent: e2 = 1, e1 = 0; present: exactly the weights it names.
    let energy = job
        .energy
        .as_ref()
        .map_or_else(EnergyWeights::default, |spec| EnergyWeights {
            e3: spec.e3,
            e2: spec.e2,
            e1: spec.e1,
        });

    let closed = job.closed.unwrap_or(false);
    let closure = match (closed, job.period) {
        (true, Some(period)) => Some(Closure::Closed { period }),
        (true, None) => {
            errors.push("/period", "a closed motion needs a period (closed is true)");
            None
        }
        (false, Some(_)) => {
            errors.push(
                "/period",
                "period is only for closed motions: set closed to true, or leave period out",
            );
            Some(Closure::Open)
        }
        (false, None) => Some(Closure::Open),
    };

    let discretization = discretization(job.discretization.as_ref(), &mut errors);
    let before = errors.len();
    let obstacles = obstacles(&job, &mut errors);
    rotations_ok &= errors.len() == before;

    let mut problem = Problem {
        body: body.unwrap_or_else(stand_in_body),
        keys,
        energy,
        // Without a usable period, check the rest as an open motion.
        closure: closure.unwrap_or(Closure::Open),
        discretization: discretization.unwrap_or_default(),
        max_nodes: limits.max_nodes,
        loss: loss(job.fit.as_ref(), &mut errors),
        obstacles,
        refinement: Vec::new(),
    };

    let problem_errors = problem.check();
    for error in &problem_errors {
        let (pointer, message) = problem_error(error, &problem, &origins);
        // A missing discretization form was already reported; the stand-in's
        // node count would only confuse.
        if discretization.is_none() && pointer == "/discretization" {
            continue;
        }
        errors.push(pointer, message);
    }

    // The time range is known once the key times and the closure are valid.
    let times_ok = !problem_errors.iter().any(|e| {
        matches!(
            e,
            ProblemError::TooFewKeys { .. }
                | ProblemError::TimeNotFinite { .. }
                | ProblemError::TimesNotIncreasing { .. }
                | ProblemError::Period { .. }
        )
    });
    let range = if times_ok && closure.is_some() {
        time_range(&problem, &origins, &mut errors)
    } else {
        None
    };

    if problem_errors.is_empty() && range.is_some() && discretization.is_some() {
        let smallest_step = check_time_resolution(&problem, &origins, &mut errors);
        if let (Some(step), true) = (smallest_step, body_ok) {
            check_scales(&problem, step, &mut errors);
        }
    }

    let sample_times = sample_times(job.samples.as_ref(), range, limits, &mut errors);
    let solver = job.solver.clone().unwrap_or_default();
    let (tolerance, max_iterations, time_limit) = solver_settings(&solver, &mut errors);
    if let Some(depth) = solver.refine_collisions {
        let pointer = "/solver/refine_collisions";
        if !(depth.is_finite() && depth > 0.0) {
            errors.push(
                pointer,
                "must be a positive length: how deep a sample may dip into an obstacle",
            );
        } else if job.obstacles.is_empty() {
            errors.push(
                pointer,
                "the check of the samples' clearance needs obstacles: the job lists none",
            );
        } else if matches!(problem.discretization, Discretization::Accuracy(_)) {
            errors.push(
                pointer,
                "not with discretization.accuracy, whose grids are halved everywhere: give \
                 steps_per_interval or max_step",
            );
        } else if let Some(times) = &sample_times {
            problem.obstacles.refine = Some(Refine {
                times: times.clone(),
                depth,
            });
        }
    }
    let output = job.output.clone().unwrap_or_default();
    if output.sample_clearance && job.obstacles.is_empty() {
        errors.push(
            "/output/sample_clearance",
            "the samples' clearance needs obstacles: the job lists none",
        );
    }
    check_output(
        &output,
        body_ok.then_some(&problem.body),
        sample_times.as_deref(),
        &mut errors,
    );

    if errors.errors.is_empty() && body_ok && rotations_ok {
        Ok(ValidJob {
            problem,
            sample_times: sample_times.unwrap_or_default(),
            tolerance,
            max_iterations,
            time_limit,
            output,
            warnings: errors.warnings,
            origins,
        })
    } else {
        Err(errors.errors)
    }
}

/// The obstacles and the feature points' radii. Invalid obstacles are
/// refused here by form; their numbers are checked by `Problem::check`
/// (mapped to pointers in [`problem_error`]). The body's radii are
/// checked here, where it is known whether they came as one `radius`.
fn obstacles(job: &Job, errors: &mut Findings) -> Obstacles {
    let spec = &job.body;
    let points = spec.points.as_ref().map(Vec::len);
    let mut radii = Vec::new();
    match (spec.radius, &spec.radii) {
        (Some(_), Some(_)) => errors.push(
            "/body/radii",
            "give either radius (one for every point) or radii (one per point), not both",
        ),
        (Some(r), None) => {
            if !(r.is_finite() && r >= 0.0) {
                errors.push(
                    "/body/radius",
                    "radius must be a finite, non-negative length",
                );
            } else if let Some(n) = points {
                radii = vec![r; n];
            }
        }
        (None, Some(given)) => {
            let mut ok = true;
            for (j, r) in given.iter().enumerate() {
                if !(r.is_finite() && *r >= 0.0) {
                    ok = false;
                    errors.push(
                        format!("/body/radii/{j}"),
                        "a radius must be a finite, non-negative length",
                    );
                }
            }
            match points {
                Some(n) if n != given.len() => errors.push(
                    "/body/radii",
                    format!(
                        "{} radii for {n} points: give one radius per point",
                        given.len()
                    ),
                ),
                _ if ok => radii = given.clone(),
                _ => {}
            }
        }
        (None, None) => {}
    }
    let moments = spec.mass.is_some() || spec.barycenter.is_some() || spec.second_moment.is_some();
    if moments && (spec.radius.is_some() || spec.radii.is_some() || !job.obstacles.is_empty()) {
        let at = if job.obstacles.is_empty() {
            "/body"
        } else {
            "/obstacles"
        };
        errors.push(
            at,
            "obstacles and radii need a body given by its points: a mass distribution's \
             equivalent points are not where the body is",
        );
        return Obstacles::default();
    }
    if job.obstacles.len() > MAX_OBSTACLES {
        // Problem::check refuses the count (and checks nothing else of
        // them); reading thousands is not needed.
        return Obstacles {
            refine: None,
            shapes: vec![
                Obstacle::HalfSpace {
                    point: Vector3::zeros(),
                    normal: Vector3::z(),
                };
                job.obstacles.len()
            ],
            radii: Vec::new(),
        };
    }
    let shapes = job
        .obstacles
        .iter()
        .enumerate()
        .filter_map(|(i, o)| obstacle(o, i, errors))
        .collect();
    Obstacles {
        shapes,
        radii,
        refine: None,
    }
}

/// One obstacle from its form (exactly one of sphere, box, half_space).
fn obstacle(spec: &ObstacleSpec, i: usize, errors: &mut Findings) -> Option<Obstacle> {
    let forms = usize::from(spec.sphere.is_some())
        + usize::from(spec.cuboid.is_some())
        + usize::from(spec.half_space.is_some());
    if forms != 1 {
        errors.push(
            format!("/obstacles/{i}"),
            "an obstacle is exactly one of {\"sphere\": {center, radius}}, {\"box\": {center, \
             half_extents, rotation}} or {\"half_space\": {point, normal}}",
        );
        return None;
    }
    if let Some(sphere) = &spec.sphere {
        return Some(Obstacle::Sphere {
            center: Vector3::from(sphere.center),
            radius: sphere.radius,
        });
    }
    if let Some(cuboid) = &spec.cuboid {
        let rotation = match &cuboid.rotation {
            Some(r) => rotation(r, &format!("/obstacles/{i}/box/rotation"), errors)?,
            None => UnitQuaternion::identity(),
        };
        return Some(Obstacle::Box {
            center: Vector3::from(cuboid.center),
            half_extents: Vector3::from(cuboid.half_extents),
            rotation,
        });
    }
    spec.half_space.as_ref().map(|h| Obstacle::HalfSpace {
        point: Vector3::from(h.point),
        normal: Vector3::from(h.normal),
    })
}

/// A regular body standing in for an invalid one while the rest is checked.
fn stand_in_body() -> Body {
    let points = [Vector3::x(), Vector3::y(), Vector3::z(), Vector3::zeros()];
    // Four points not on one plane always make a valid body.
    Body::from_points(&points, None).unwrap_or_else(|_| unreachable!("a tetrahedron has full rank"))
}

fn body(spec: &BodySpec, errors: &mut Findings) -> Option<Body> {
    let has_points = spec.points.is_some() || spec.weights.is_some();
    let has_moments =
        spec.mass.is_some() || spec.barycenter.is_some() || spec.second_moment.is_some();
    match (has_points, has_moments) {
        (true, true) => {
            errors.push(
                "/body",
                "give either points (with optional weights) or mass, barycenter and second_moment, \
                 not both",
            );
            None
        }
        (false, false) => {
            errors.push(
                "/body",
                "a body needs points (with optional weights), or mass, barycenter and second_moment",
            );
            None
        }
        (true, false) => points_body(spec, errors),
        (false, true) => moments_body(spec, errors),
    }
}

fn points_body(spec: &BodySpec, errors: &mut Findings) -> Option<Body> {
    let before = errors.len();
    let Some(points) = &spec.points else {
        errors.push(
            "/body",
            "missing field `points` (weights alone do not make a body)",
        );
        return None;
    };
    if points.is_empty() {
        errors.push("/body/points", "a body needs at least one feature point");
    }
    for (i, point) in points.iter().enumerate() {
        if !point.iter().all(|c| c.is_finite()) {
            errors.push(
                format!("/body/points/{i}"),
                "coordinates must be finite numbers",
            );
        }
    }
    if let Some(weights) = &spec.weights {
        if weights.len() != points.len() {
            errors.push(
                "/body/weights",
                format!(
                    "there are {} weights for {} points: give one weight per point",
                    weights.len(),
                    points.len()
                ),
            );
        }
        for (i, w) in weights.iter().enumerate() {
            if !(w.is_finite() && *w > 0.0) {
                errors.push(format!("/body/weights/{i}"), "weight must be positive");
            }
        }
    }
    if errors.len() > before {
        return None;
    }
    let points: Vec<Vector3<f64>> = points.iter().map(|p| Vector3::from(*p)).collect();
    match Body::from_points(&points, spec.weights.as_deref()) {
        Ok(body) => Some(body),
        Err(error) => {
            let (pointer, message) = body_error(&error, BodyForm::Points);
            errors.push(pointer, message);
            None
        }
    }
}

fn moments_body(spec: &BodySpec, errors: &mut Findings) -> Option<Body> {
    let missing: Vec<&str> = [
        ("mass", spec.mass.is_none()),
        ("barycenter", spec.barycenter.is_none()),
        ("second_moment", spec.second_moment.is_none()),
    ]
    .into_iter()
    .filter_map(|(name, missing)| missing.then_some(name))
    .collect();
    if !missing.is_empty() {
        errors.push(
            "/body",
            format!(
                "missing {}: a mass distribution needs mass, barycenter and second_moment",
                missing.join(", ")
            ),
        );
        return None;
    }
    let (Some(mass), Some(barycenter), Some(second_moment)) =
        (spec.mass, spec.barycenter, spec.second_moment)
    else {
        return None;
    };
    let second_moment = Matrix3::from_fn(|i, j| second_moment[i][j]);
    match Body::from_moments(mass, Vector3::from(barycenter), second_moment) {
        Ok(body) => Some(body),
        Err(error) => {
            let (pointer, message) = body_error(&error, BodyForm::Moments);
            errors.push(pointer, message);
            None
        }
    }
}

fn body_error(error: &BodyError, form: BodyForm) -> (String, String) {
    let whole = match form {
        BodyForm::Points => "/body/points",
        BodyForm::Moments => "/body/second_moment",
    };
    match error {
        BodyError::NoPoints => ("/body/points".into(), error.to_string()),
        BodyError::WeightCount { .. } => ("/body/weights".into(), error.to_string()),
        BodyError::Weight { index } => (
            format!("/body/weights/{index}"),
            "weight must be positive".into(),
        ),
        BodyError::Point { index } => (
            format!("/body/points/{index}"),
            "coordinates must be finite numbers".into(),
        ),
        // In the points form, mass and barycenter are sums that can overflow.
        BodyError::Mass if form == BodyForm::Points => (
            "/body/weights".into(),
            "the weights' sum overflows: the weights are too large".into(),
        ),
        BodyError::Barycenter if form == BodyForm::Points => (
            whole.into(),
            "the points' barycenter overflows: the coordinates or weights are too large".into(),
        ),
        BodyError::Mass => ("/body/mass".into(), "mass must be positive".into()),
        BodyError::Barycenter => ("/body/barycenter".into(), error.to_string()),
        BodyError::SecondMomentNotSymmetric if form == BodyForm::Points => (
            whole.into(),
            "the points' second moment overflows: the coordinates or weights are too large".into(),
        ),
        BodyError::SecondMomentNotSymmetric => {
            (whole.into(), "second moment must be symmetric".into())
        }
        BodyError::SecondMomentNotSemidefinite { .. } => (whole.into(), error.to_string()),
        BodyError::RankDeficient { rank } => (
            whole.into(),
            match form {
                BodyForm::Points => format!(
                    "the feature points lie on one line (second moment of rank {rank}), so they do \
                     not determine rotations about it: give at least three points not on one line"
                ),
                BodyForm::Moments => format!(
                    "the second moment has rank {rank} < 2 (a body on one line), so it does not \
                     determine rotations"
                ),
            },
        ),
    }
}

/// The unit quaternion of a rotation in any of its three forms.
fn rotation(
    spec: &RotationSpec,
    pointer: &str,
    errors: &mut Findings,
) -> Option<UnitQuaternion<f64>> {
    let quaternion = [spec.w, spec.x, spec.y, spec.z];
    let forms = [
        (
            "quaternion {w, x, y, z}",
            quaternion.iter().any(Option::is_some),
        ),
        ("matrix", spec.matrix.is_some()),
        (
            "axis and angle",
            spec.axis.is_some() || spec.angle.is_some() || spec.degrees.is_some(),
        ),
    ];
    let given: Vec<&str> = forms.iter().filter(|f| f.1).map(|f| f.0).collect();
    match given.len() {
        0 => {
            errors.push(
                pointer,
                format!("a rotation needs one of the forms {ROTATION_FORMS}"),
            );
            return None;
        }
        1 => {}
        _ => {
            errors.push(
                pointer,
                format!(
                    "give exactly one form of rotation, not {}",
                    given.join(" and ")
                ),
            );
            return None;
        }
    }

    if let Some(matrix) = spec.matrix {
        return rotation_matrix(&matrix, &format!("{pointer}/matrix"), errors);
    }

    if spec.axis.is_some() || spec.angle.is_some() || spec.degrees.is_some() {
        let angle = match (spec.angle, spec.degrees) {
            (Some(_), Some(_)) => {
                errors.push(
                    pointer,
                    "give the angle either in radians (angle) or in degrees (degrees), not both",
                );
                return None;
            }
            (Some(radians), None) => {
                if radians.abs() > FULL_TURN {
                    errors.warn(
                        format!("{pointer}/angle"),
                        format!(
                            "angle {radians} is more than a full turn (2 pi radians); angle is \
                             in radians: for {radians} degrees write \"degrees\": {radians}"
                        ),
                    );
                }
                Some(radians)
            }
            (None, degrees) => degrees.map(f64::to_radians),
        };
        let (Some(axis), Some(angle)) = (spec.axis, angle) else {
            let missing = if spec.axis.is_none() {
                "`axis`"
            } else {
                "`angle` (radians) or `degrees`"
            };
            errors.push(
                pointer,
                format!("missing field {missing}: give an axis and an angle"),
            );
            return None;
        };
        let mut ok = true;
        let axis = Vector3::from(axis);
        // Scaling by the largest component first keeps tiny axes from
        // underflowing to zero length.
        let largest = axis.amax();
        if !axis.iter().all(|c| c.is_finite()) || largest == 0.0 {
            errors.push(
                format!("{pointer}/axis"),
                "axis must be a non-zero vector of finite numbers",
            );
            ok = false;
        }
        if !angle.is_finite() {
            let (name, unit) = match spec.angle {
                Some(_) => ("angle", "radians"),
                None => ("degrees", "degrees"),
            };
            errors.push(
                format!("{pointer}/{name}"),
                format!("{name} must be a finite number of {unit}"),
            );
            ok = false;
        }
        return ok
            .then(|| UnitQuaternion::from_axis_angle(&Unit::new_normalize(axis / largest), angle));
    }

    let names = ["w", "x", "y", "z"];
    let missing: Vec<&str> = names
        .iter()
        .zip(&quaternion)
        .filter_map(|(name, c)| c.is_none().then_some(*name))
        .collect();
    if !missing.is_empty() {
        errors.push(
            pointer,
            format!(
                "the quaternion is missing {}: give all of w, x, y, z",
                missing.join(", ")
            ),
        );
        return None;
    }
    let [w, x, y, z] = quaternion.map(|c| c.unwrap_or(0.0));
    let q = Quaternion::new(w, x, y, z);
    let norm = q.norm();
    if !at_most((norm - 1.0).abs(), ROTATION_TOLERANCE) {
        errors.push(
            pointer,
            format!(
                "the quaternion's norm is {norm}, not 1 (to within {ROTATION_TOLERANCE:e}): give \
                 a unit quaternion"
            ),
        );
        return None;
    }
    let unit = UnitQuaternion::new_normalize(q);
    if (norm - 1.0).abs() > ROUNDING_LEVEL {
        let u = QuaternionOut::from(&unit);
        errors.warn(
            pointer,
            format!(
                "the quaternion's norm is {norm}, not 1: it was normalized to \
                 {{w: {}, x: {}, y: {}, z: {}}}",
                u.w, u.x, u.y, u.z
            ),
        );
    }
    Some(unit)
}

fn rotation_matrix(
    rows: &[[f64; 3]; 3],
    pointer: &str,
    errors: &mut Findings,
) -> Option<UnitQuaternion<f64>> {
    let m = Matrix3::from_fn(|i, j| rows[i][j]);
    if !m.iter().all(|c| c.is_finite()) {
        errors.push(pointer, "matrix entries must be finite numbers");
        return None;
    }
    let orthonormality = (m.transpose() * m - Matrix3::identity()).amax();
    if !at_most(orthonormality, ROTATION_TOLERANCE) {
        errors.push(
            pointer,
            format!(
                "the matrix is not orthonormal (M^T M differs from the identity by \
                 {orthonormality:e}, more than {ROTATION_TOLERANCE:e}): give a rotation matrix"
            ),
        );
        return None;
    }
    let det = m.determinant();
    if !at_most((det - 1.0).abs(), ROTATION_TOLERANCE) {
        errors.push(
            pointer,
            format!("the matrix has determinant {det}, not +1: a reflection is not a rotation"),
        );
        return None;
    }
    let rotation = nearest_rotation(&m);
    let moved = (rotation - m).amax();
    if moved > ROUNDING_LEVEL {
        let rows: Vec<String> = rotation
            .row_iter()
            .map(|r| format!("[{}, {}, {}]", r[0], r[1], r[2]))
            .collect();
        errors.warn(
            pointer,
            format!(
                "the matrix is not exactly a rotation (M^T M differs from the identity by \
                 {orthonormality:e}): it was replaced by the nearest rotation [{}], whose \
                 entries differ by up to {moved:e}",
                rows.join(", ")
            ),
        );
    }
    let q = UnitQuaternion::from_rotation_matrix(&Rotation3::from_matrix_unchecked(rotation));
    Some(UnitQuaternion::new_normalize(q.into_inner()))
}

/// The rotation nearest `m` in the Frobenius norm: the orthogonal factor
/// `U V^T` of its polar decomposition, from the SVD `m = U S V^T`. For `m`
/// near a rotation (determinant near +1, as checked) it is itself a rotation.
fn nearest_rotation(m: &Matrix3<f64>) -> Matrix3<f64> {
    let svd = m.svd(true, true);
    match (svd.u, svd.v_t) {
        (Some(u), Some(v_t)) => u * v_t,
        // nalgebra computes both factors when asked; keep m if it ever did not.
        _ => *m,
    }
}

fn discretization(
    spec: Option<&DiscretizationSpec>,
    errors: &mut Findings,
) -> Option<Discretization> {
    let Some(spec) = spec else {
        return Some(Discretization::StepsPerInterval(
            DEFAULT_STEPS_PER_INTERVAL as usize,
        ));
    };
    match (spec.steps_per_interval, spec.max_step, spec.accuracy) {
        (Some(steps), None, None) => Some(Discretization::StepsPerInterval(
            usize::try_from(steps).unwrap_or(usize::MAX),
        )),
        (None, Some(h), None) => Some(Discretization::MaxStep(h)),
        (None, None, Some(a)) => Some(Discretization::Accuracy(a)),
        (None, None, None) => {
            errors.push(
                "/discretization",
                "discretization needs steps_per_interval, max_step or accuracy (leave it out for the default)",
            );
            None
        }
        _ => {
            errors.push(
                "/discretization",
                "give one of steps_per_interval, max_step and accuracy, not several",
            );
            None
        }
    }
}

/// Where a key of the problem came from: the job's `keys[i]`, or a line of
/// its `key_stream` (numbered from 1). The problem's keys are both merged
/// by time, so the motion layer's key indices are not the job's; pointers
/// are made from these.
#[derive(Clone, Copy, Debug, PartialEq)]
pub(crate) enum Origin {
    Key(usize),
    Line(usize),
}

impl Origin {
    /// How a message names the key.
    fn describe(self) -> String {
        match self {
            Origin::Key(i) => format!("keys[{i}]"),
            Origin::Line(line) => format!("stream line {line}"),
        }
    }
}

fn origin(origins: &[Origin], key: usize) -> Origin {
    origins.get(key).copied().unwrap_or(Origin::Key(key))
}

/// The pointer of a key's time: `/keys/i/time`, or the stream's text (whose
/// messages then name the line).
fn time_pointer(origins: &[Origin], key: usize) -> String {
    match origin(origins, key) {
        Origin::Key(i) => format!("/keys/{i}/time"),
        Origin::Line(_) => "/key_stream/text".into(),
    }
}

/// The pointer and plain-words message of a problem the motion layer found,
/// its key indices mapped to where the keys came from.
pub(crate) fn problem_error(
    error: &ProblemError,
    problem: &Problem,
    origins: &[Origin],
) -> (String, String) {
    let message = error.to_string();
    let from_stream = |key: usize| matches!(origin(origins, key), Origin::Line(_));
    let pointer = match *error {
        ProblemError::TooFewKeys { .. } => "/keys".to_string(),
        ProblemError::TimesNotIncreasing { key } if from_stream(key) || from_stream(key - 1) => {
            let (this, before) = (origin(origins, key), origin(origins, key - 1));
            let time = |k: usize| problem.keys.get(k).map_or(f64::NAN, |k| k.time);
            let message = format!(
                "{}: time {} is not later than {}'s {}: the stream's lines and the keys must \
                 have distinct times",
                this.describe(),
                time(key),
                before.describe(),
                time(key - 1)
            );
            // At the key of the job, where there is one: it is the one to move.
            let at = match (this, before) {
                (Origin::Key(i), _) | (_, Origin::Key(i)) => format!("/keys/{i}/time"),
                _ => "/key_stream/text".into(),
            };
            return (at, message);
        }
        ProblemError::TimeNotFinite { key } | ProblemError::TimesNotIncreasing { key } => {
            time_pointer(origins, key)
        }
        ProblemError::KeyWeight { key } if from_stream(key) => "/key_stream/weight".into(),
        ProblemError::KeyWeight { key } => format!("/keys/{key}/weight"),
        ProblemError::TranslationNotFinite { key } => match origin(origins, key) {
            Origin::Key(i) => format!("/keys/{i}/translation"),
            Origin::Line(_) => "/key_stream/text".into(),
        },
        ProblemError::TwistNotFinite { key }
        | ProblemError::TwistOnApproximated { key }
        | ProblemError::TwistWithoutE2 { key }
        | ProblemError::TwistNeedsSteps { key } => match origin(origins, key) {
            Origin::Key(i) => format!("/keys/{i}/velocity"),
            // (Stream keys have no twist.)
            Origin::Line(_) => "/key_stream".into(),
        },
        ProblemError::AccelerationNotFinite { key }
        | ProblemError::AccelerationWithoutE3 { key } => match origin(origins, key) {
            Origin::Key(i) => format!("/keys/{i}/acceleration"),
            Origin::Line(_) => "/key_stream".into(),
        },
        ProblemError::LossScale => "/fit/scale".to_string(),
        ProblemError::EnergyWeight => {
            let valid = |w: f64| w.is_finite() && w >= 0.0;
            let field = if !valid(problem.energy.e3) {
                "e3"
            } else if !valid(problem.energy.e2) {
                "e2"
            } else {
                "e1"
            };
            return (
                format!("/energy/{field}"),
                format!("{field} must be a non-negative number"),
            );
        }
        ProblemError::EnergyZero | ProblemError::E3Underdetermined => "/energy".to_string(),
        ProblemError::Period { .. } => "/period".to_string(),
        ProblemError::Steps => "/discretization/steps_per_interval".to_string(),
        ProblemError::MaxStep => "/discretization/max_step".to_string(),
        ProblemError::Accuracy => "/discretization/accuracy".to_string(),
        ProblemError::TooManyNodes { .. }
        | ProblemError::TooFewNodes { .. }
        | ProblemError::TooFine { .. }
        | ProblemError::TooFineE3 { .. } => "/discretization".to_string(),
        ProblemError::TooManyObstacles { .. } | ProblemError::TooManyConstraints { .. } => {
            "/obstacles".to_string()
        }
        ProblemError::ObstacleNotFinite { obstacle } => format!("/obstacles/{obstacle}"),
        ProblemError::ObstacleRadius { obstacle } => format!("/obstacles/{obstacle}/sphere/radius"),
        ProblemError::ObstacleHalfExtents { obstacle } => {
            format!("/obstacles/{obstacle}/box/half_extents")
        }
        ProblemError::ObstacleNormal { obstacle } => {
            format!("/obstacles/{obstacle}/half_space/normal")
        }
        ProblemError::RadiiLength { .. } => "/body/radii".to_string(),
        ProblemError::PointRadius { point } => format!("/body/radii/{point}"),
        ProblemError::KeyCollides {
            key,
            obstacle,
            point,
            depth,
        } => {
            let this = origin(origins, key);
            let message = format!(
                "{}: the key pose collides with obstacle {obstacle} (/obstacles/{obstacle}): \
                 feature point {point}'s ball penetrates it by {depth} length units; an \
                 interpolated key must be clear of every obstacle",
                this.describe()
            );
            let at = match this {
                Origin::Key(i) => format!("/keys/{i}"),
                Origin::Line(_) => "/key_stream/text".into(),
            };
            return (at, message);
        }
        ProblemError::ObstaclesTooFine { .. } => "/discretization".to_string(),
        ProblemError::OutOfRange => String::new(),
        ProblemError::Unfactorable {
            earlier,
            later,
            ratio,
        } => {
            let message = format!(
                "the barycenter path's linear system does not factor in double precision: {} \
                 and {}, the closest keys, lie {ratio:e} of the motion's time span apart; \
                 space them further apart, or interpolate one of them",
                origin(origins, earlier).describe(),
                origin(origins, later).describe(),
            );
            return (time_pointer(origins, later), message);
        }
    };
    (pointer, message)
}

/// The stream's keys (each approximated with the stream's weight), its
/// refusals at `/key_stream/...`, and one warning for its normalized
/// quaternions (one a line would swamp the result).
fn stream_keys(spec: &KeyStreamSpec, errors: &mut Findings) -> Vec<(Key, usize)> {
    let weight_ok = spec.weight.is_finite() && spec.weight > 0.0;
    if !weight_ok {
        errors.push(
            "/key_stream/weight",
            "weight must be positive and finite: every line of the stream is an approximated key \
             of this weight",
        );
    }
    let parsed = match spec.format {
        StreamFormat::Tum => stream::parse_tum(&spec.text),
    };
    for message in parsed.errors.iter() {
        errors.push("/key_stream/text", message.clone());
    }
    if parsed.errors.is_empty() && parsed.poses.is_empty() {
        errors.push(
            "/key_stream/text",
            "the stream holds no pose lines (only comments or blank lines)",
        );
    }
    if let Some((line, off)) = parsed.normalized {
        errors.warn(
            "/key_stream/text",
            format!(
                "quaternions whose norm is not 1 were normalized; the farthest, at line {line}, \
                 by {off:e}"
            ),
        );
    }
    // A stand-in weight for an invalid one, already refused.
    let weight = if weight_ok { spec.weight } else { 1.0 };
    parsed
        .poses
        .into_iter()
        .map(|p| {
            let key = Key {
                time: p.time,
                pose: p.pose,
                weight: Some(weight),
                twist: None,
            };
            (key, p.line)
        })
        .collect()
}

/// The job's keys and the stream's merged by time (in one pass: each is in
/// time order, or refused for it), with where each came from. At equal
/// times the job's key comes first, and `Problem::check` refuses the pair.
fn merged(given: Vec<Key>, streamed: Vec<(Key, usize)>) -> (Vec<Key>, Vec<Origin>) {
    let total = given.len() + streamed.len();
    let mut keys = Vec::with_capacity(total);
    let mut origins = Vec::with_capacity(total);
    let mut given = given.into_iter().enumerate().peekable();
    let mut streamed = streamed.into_iter().peekable();
    loop {
        let take_given = match (given.peek(), streamed.peek()) {
            (Some((_, key)), Some((line, _))) => key.time <= line.time,
            (Some(_), None) => true,
            (None, Some(_)) => false,
            (None, None) => break,
        };
        if take_given {
            if let Some((i, key)) = given.next() {
                keys.push(key);
                origins.push(Origin::Key(i));
            }
        } else if let Some((key, line)) = streamed.next() {
            keys.push(key);
            origins.push(Origin::Line(line));
        }
    }
    (keys, origins)
}

/// The loss of `fit`: least squares unless it says huber, which needs a
/// scale.
fn loss(spec: Option<&FitSpec>, errors: &mut Findings) -> Loss {
    let Some(spec) = spec else {
        return Loss::LeastSquares;
    };
    match (spec.loss, spec.scale) {
        (LossSpec::LeastSquares, None) => Loss::LeastSquares,
        (LossSpec::LeastSquares, Some(_)) => {
            errors.push(
                "/fit/scale",
                "scale is the huber loss's: give \"loss\": \"huber\", or leave scale out",
            );
            Loss::LeastSquares
        }
        (LossSpec::Huber, None) => {
            errors.push(
                "/fit/scale",
                "the huber loss needs a scale: the key deviation (length units) beyond which a \
                 key counts as an outlier",
            );
            Loss::LeastSquares
        }
        // Its range is checked with the problem (`ProblemError::LossScale`).
        (LossSpec::Huber, Some(scale)) => Loss::Huber { scale },
    }
}

/// `[t_first, t_last]`, or `[t_first, t_first + period]`, of a problem whose
/// times passed `Problem::check`; `None` (with an error) if it overflows.
fn time_range(problem: &Problem, origins: &[Origin], errors: &mut Findings) -> Option<(f64, f64)> {
    let first = problem.keys.first()?.time;
    let last = problem.keys.last()?.time;
    let (end, pointer) = match problem.closure {
        Closure::Open => (last, time_pointer(origins, problem.keys.len() - 1)),
        Closure::Closed { period } => (first + period, "/period".to_string()),
    };
    if (end - first).is_finite() && end.is_finite() {
        Some((first, end))
    } else {
        errors.push(pointer, "the motion's time span is too large to represent");
        None
    }
}

/// Refuses grids whose node steps would be lost in the rounding of the node
/// times themselves (the energies divide by the steps). Returns the smallest
/// node step when every step is resolved.
fn check_time_resolution(
    problem: &Problem,
    origins: &[Origin],
    errors: &mut Findings,
) -> Option<f64> {
    let keys = &problem.keys;
    let first = keys[0].time;
    let mut intervals: Vec<(f64, f64, String)> = keys
        .windows(2)
        .enumerate()
        .map(|(i, w)| (w[0].time, w[1].time, time_pointer(origins, i + 1)))
        .collect();
    if let Closure::Closed { period } = problem.closure {
        intervals.push((
            keys[keys.len() - 1].time,
            first + period,
            "/period".to_string(),
        ));
    }
    let span = problem.time_span();
    let mut smallest = Some(f64::INFINITY);
    for (start, end, pointer) in intervals {
        let length = end - start;
        // (In the accuracy mode, the first grid: the finer ones are bounded
        // by the node cap.)
        let steps = problem.discretization.steps_in(length, span, 1) as f64;
        let step = length / steps;
        let resolution = TIME_RESOLUTION * start.abs().max(end.abs());
        let (shortest, longest) = STEP_RANGE;
        if step > longest {
            errors.push(
                pointer,
                format!(
                    "the interval [{start}, {end}] gives node steps of {step:e} time units, longer \
                     than {longest:e}: their cubes overflow; choose a larger unit of time"
                ),
            );
            smallest = None;
            continue;
        }
        if !(step > resolution && step.is_normal()) {
            errors.push(
                pointer,
                format!(
                    "the interval [{start}, {end}] split into {steps} steps gives steps of {step:e}, \
                     too short to resolve at times of this size: move the times toward 0, \
                     or use fewer steps"
                ),
            );
            smallest = None;
        } else if step < shortest {
            errors.push(
                pointer,
                format!(
                    "the interval [{start}, {end}] split into {steps} steps gives steps of {step:e} \
                     time units, shorter than {shortest:e}: their cubes underflow; choose a smaller \
                     unit of time, or use fewer steps"
                ),
            );
            smallest = None;
        } else if steps < problem.discretization.steps_for(length) as f64 {
            errors.warn(
                pointer,
                format!(
                    "the interval [{start}, {end}] gets {steps} steps of {step:e}, fewer than \
                     asked: no node step is shorter than 2^-22 of the motion's time span \
                     ({span:e}), below which the rounding of the stored poses swamps the \
                     energy's differences"
                ),
            );
        }
        smallest = smallest.map(|s| s.min(step));
    }
    smallest
}

/// The range of the trace of the body's second moment the solver computes
/// with (its squares and inverses stay finite and non-zero).
const SECOND_MOMENT_RANGE: (f64, f64) = (1e-150, 1e150);

/// The largest energy a job may be expected to reach, about. The solver
/// squares energies' derivatives, so this stays far below `f64::MAX` (1.8e308).
const MAX_ENERGY_SCALE: f64 = 1e100;

/// Refuses jobs whose units make the energies overflow: with mass `m`, a
/// length `L` by which the keys move the feature points and the smallest node
/// step `h`, E2 is about `m L^2 / h^3`, E1 about `m L^2 / h` and the fit term
/// about `rho m L^2`. Worked in logarithms, so the estimate cannot overflow.
fn check_scales(problem: &Problem, smallest_step: f64, errors: &mut Findings) {
    let body = &problem.body;
    // The solver's metric is J (mass times size squared) and its gradient
    // norm squares J's products: J itself must stay far inside f64's range.
    let (least, most) = SECOND_MOMENT_RANGE;
    let second_moment = body.second_moment().trace();
    if !(least..=most).contains(&second_moment) {
        errors.push(
            "/body",
            format!(
                "the body's second moment (trace {second_moment:e}, its mass times its size \
                 squared) is outside {least:e}..{most:e}: choose units of length or mass nearer \
                 the body's own size"
            ),
        );
        return;
    }
    let origin = problem.keys[0].pose.translation;
    let travel = problem
        .keys
        .iter()
        .map(|k| (k.pose.translation - origin).amax())
        .fold(0.0, f64::max);
    let radius = (body.second_moment().trace() / body.mass()).sqrt();
    let length = travel.max(radius).max(body.barycenter().amax());
    let largest_key_weight = problem
        .keys
        .iter()
        .filter_map(|k| k.weight)
        .fold(0.0, f64::max);
    let energy = problem.energy;
    let ln = |x: f64| if x > 0.0 { x.ln() } else { f64::NEG_INFINITY };
    let base = ln(body.mass()) + 2.0 * ln(length);
    let ln_h = ln(smallest_step);
    let estimate = [
        ln(energy.e3) + base - 5.0 * ln_h,
        ln(energy.e2) + base - 3.0 * ln_h,
        ln(energy.e1) + base - ln_h,
        ln(largest_key_weight) + base,
    ]
    .into_iter()
    .fold(f64::NEG_INFINITY, f64::max);
    if estimate > MAX_ENERGY_SCALE.ln() {
        errors.push(
            "",
            format!(
                "the job's units are too extreme to compute with: its energies would reach about \
                 1e{:.0} (mass {:e}, lengths {length:e}, node steps {smallest_step:e}); \
                 choose units of length, time or mass nearer the job's own sizes",
                estimate / std::f64::consts::LN_10,
                body.mass(),
            ),
        );
    }
}

/// The sample times the result reports; `None` when they cannot be known yet.
fn sample_times(
    spec: Option<&SamplesSpec>,
    range: Option<(f64, f64)>,
    limits: &Limits,
    errors: &mut Findings,
) -> Option<Vec<f64>> {
    let default = SamplesSpec {
        count: Some(DEFAULT_SAMPLE_COUNT),
        ..SamplesSpec::default()
    };
    let spec = spec.unwrap_or(&default);
    let given = [
        spec.count.is_some(),
        spec.rate.is_some(),
        spec.times.is_some(),
    ]
    .iter()
    .filter(|&&g| g)
    .count();
    if given != 1 {
        errors.push(
            "/samples",
            if given == 0 {
                "samples needs count, rate or times (leave it out for the default)"
            } else {
                "give exactly one of count, rate and times"
            },
        );
        return None;
    }
    let max = limits.max_samples;

    if let Some(count) = spec.count {
        let mut ok = true;
        if count < 2 {
            errors.push(
                "/samples/count",
                "count must be at least 2 (both ends of the range are samples)",
            );
            ok = false;
        } else if count > max as u64 {
            errors.push(
                "/samples/count",
                format!("count {count} is more than the limit of {max} samples"),
            );
            ok = false;
        }
        let (first, end) = range?;
        return ok.then(|| evenly_spaced(first, end, count as usize));
    }

    if let Some(rate) = spec.rate {
        if !(rate.is_finite() && rate > 0.0) {
            errors.push(
                "/samples/rate",
                "rate must be a positive number of samples per time unit",
            );
            return None;
        }
        let (first, end) = range?;
        // The tolerance keeps the last frame when the span is a whole number
        // of frames up to rounding.
        let frames = ((end - first) * rate * (1.0 + 1e-12)).floor() + 1.0;
        if !at_most(frames, max as f64) {
            errors.push(
                "/samples/rate",
                format!(
                    "rate {rate} over the range [{first}, {end}] gives {frames} samples, more than \
                     the limit of {max}"
                ),
            );
            return None;
        }
        return Some(
            (0..frames as usize)
                .map(|k| (first + k as f64 / rate).min(end))
                .collect(),
        );
    }

    let times = spec.times.as_deref().unwrap_or_default();
    if times.len() > max {
        errors.push(
            "/samples/times",
            format!(
                "{} sample times are more than the limit of {max}",
                times.len()
            ),
        );
        return None;
    }
    let (first, end) = range?;
    let before = errors.len();
    for (i, &t) in times.iter().enumerate() {
        if !(first..=end).contains(&t) {
            errors.push(
                format!("/samples/times/{i}"),
                format!("time {t} is outside the motion's range [{first}, {end}]"),
            );
        }
    }
    (errors.len() == before).then(|| times.to_vec())
}

/// The output options that depend on the rest of the job: the plotted
/// feature point must exist, and a glTF animation needs a sample.
fn check_output(
    output: &OutputSpec,
    body: Option<&Body>,
    sample_times: Option<&[f64]>,
    errors: &mut Findings,
) {
    if let (Some(index), Some(body)) = (output.plot_point, body) {
        let count = body.feature_points().len();
        if index >= count as u64 {
            errors.push(
                "/output/plot_point",
                format!(
                    "the body has {count} feature points (numbered from 0), so there is no point \
                     {index}"
                ),
            );
        }
    }
    if output.format == OutputFormat::Gltf && sample_times.is_some_and(<[f64]>::is_empty) {
        errors.push(
            "/samples/times",
            "a glTF animation needs at least one sample time",
        );
    }
    check_gltf_time(output, sample_times, errors);
    check_gltf_tolerance(output, errors);
}

/// The curves' tolerance is a distance: positive, and finite so that
/// thinning has a bound to keep to.
fn check_gltf_tolerance(output: &OutputSpec, errors: &mut Findings) {
    let tolerance = output.gltf.as_ref().and_then(|g| g.tolerance);
    if let Some(tolerance) = tolerance
        && !(tolerance.is_finite() && tolerance > 0.0)
    {
        errors.push(
            "/output/gltf/tolerance",
            format!(
                "tolerance must be a positive number (radians and length units), not {tolerance}"
            ),
        );
    }
}

/// glTF animation times cannot be negative, so absolute times need samples
/// at times >= 0 (checked whatever `format` is: `Accept` may ask for glTF).
fn check_gltf_time(output: &OutputSpec, sample_times: Option<&[f64]>, errors: &mut Findings) {
    let absolute = output
        .gltf
        .as_ref()
        .is_some_and(|g| g.time == super::job::GltfTime::Absolute);
    let earliest = sample_times.and_then(|t| t.iter().copied().reduce(f64::min));
    if let (true, Some(earliest)) = (absolute, earliest)
        && earliest < 0.0
    {
        errors.push(
            "/output/gltf/time",
            format!(
                "glTF animation times cannot be negative, and a sample is at {earliest}: use \
                 \"relative\" (times from the first key) or shift the job's times"
            ),
        );
    }
}

/// `count >= 2` times from `first` to `end`, both ends exact.
pub(super) fn evenly_spaced(first: f64, end: f64, count: usize) -> Vec<f64> {
    let last = count.saturating_sub(1).max(1) as f64;
    (0..count)
        .map(|i| {
            if i + 1 == count {
                end
            } else {
                first + (end - first) * (i as f64 / last)
            }
        })
        .collect()
}

fn solver_settings(spec: &SolverSpec, errors: &mut Findings) -> (f64, usize, Option<Duration>) {
    if !(spec.tolerance.is_finite() && spec.tolerance > 0.0) {
        errors.push(
            "/solver/tolerance",
            "tolerance must be a positive number of radians",
        );
    }
    if spec.max_iterations > MAX_ITERATIONS_LIMIT {
        errors.push(
            "/solver/max_iterations",
            format!("max_iterations must be at most {MAX_ITERATIONS_LIMIT}"),
        );
    }
    let time_limit = spec.time_limit_ms.and_then(|ms| {
        if !(ms.is_finite() && ms > 0.0) {
            errors.push(
                "/solver/time_limit_ms",
                "time_limit_ms must be a positive number of milliseconds (or null for none)",
            );
            return None;
        }
        match Duration::try_from_secs_f64(ms / 1000.0) {
            Ok(limit) => Some(limit),
            Err(_) => {
                errors.push("/solver/time_limit_ms", "time_limit_ms is too large");
                None
            }
        }
    });
    (
        spec.tolerance,
        usize::try_from(spec.max_iterations).unwrap_or(usize::MAX),
        time_limit,
    )
}

/// `x <= bound`, false for NaN.
fn at_most(x: f64, bound: f64) -> bool {
    x.partial_cmp(&bound).is_some_and(Ordering::is_le)
}

/// Orders pointers segment by segment, array indices numerically, so that
/// `/keys/2` comes before `/keys/10`.
pub(super) fn compare_pointers(a: &str, b: &str) -> Ordering {
    let mut a = a.split('/');
    let mut b = b.split('/');
    loop {
        match (a.next(), b.next()) {
            (None, None) => return Ordering::Equal,
            (None, Some(_)) => return Ordering::Less,
            (Some(_), None) => return Ordering::Greater,
            (Some(x), Some(y)) => {
                let order = match (x.parse::<u64>(), y.parse::<u64>()) {
                    (Ok(i), Ok(j)) => i.cmp(&j),
                    _ => x.cmp(y),
                };
                if order != Ordering::Equal {
                    return order;
                }
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn evenly_spaced_includes_both_ends_exactly() {
        let times = evenly_spaced(0.1, 0.7, 4);
        assert_eq!(times.len(), 4);
        assert_eq!(times[0], 0.1);
        assert_eq!(times[3], 0.7);
        assert!((times[1] - 0.3).abs() < 1e-15);
        assert!((times[2] - 0.5).abs() < 1e-15);
    }

    /// A system that does not factor points at the later of the closest
    /// keys' times and names both, where they came from.
    #[test]
    fn an_unfactorable_system_points_at_the_closest_keys() {
        let problem = Problem {
            body: stand_in_body(),
            keys: Vec::new(),
            energy: EnergyWeights::default(),
            closure: Closure::Open,
            discretization: Discretization::default(),
            max_nodes: 1,
            loss: Loss::default(),
            obstacles: Obstacles::default(),
            refinement: Vec::new(),
        };
        let error = ProblemError::Unfactorable {
            earlier: 2,
            later: 3,
            ratio: 1.5e-10,
        };
        let (pointer, message) = problem_error(&error, &problem, &[]);
        assert_eq!(pointer, "/keys/3/time");
        assert!(message.contains("keys[2] and keys[3]"), "{message}");
        assert!(
            message.contains("1.5e-10 of the motion's time span"),
            "{message}"
        );
        let streamed = [
            Origin::Key(0),
            Origin::Key(1),
            Origin::Line(7),
            Origin::Line(8),
        ];
        let (pointer, message) = problem_error(&error, &problem, &streamed);
        assert_eq!(pointer, "/key_stream/text");
        assert!(
            message.contains("stream line 7 and stream line 8"),
            "{message}"
        );
    }

    #[test]
    fn pointers_sort_indices_numerically() {
        let mut pointers = vec!["/keys/10/time", "/body", "/keys/2/time", "/keys/2"];
        pointers.sort_by(|a, b| compare_pointers(a, b));
        assert_eq!(
            pointers,
            ["/body", "/keys/2", "/keys/2/time", "/keys/10/time"]
        );
    }
}
