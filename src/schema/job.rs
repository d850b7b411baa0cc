//! The job document as it arrives: serde types that mirror the JSON exactly.
//!
//! Every object rejects unknown fields, so a typo is an error instead of a
//! silently ignored setting ([`super::shape`] finds them all first). `null`
//! for an optional member is the member left out; only
//! `solver.time_limit_ms` gives `null` a meaning of its own. Objects that come in one of several forms
//! (rotation, body, discretization, samples) are read as a struct of optional
//! fields; [`super::validate`] then checks that exactly one form is present, so
//! that the error can name the object by its JSON pointer (an untagged enum
//! would only say that "no variant matched").
//!
//! Units: the job chooses one unit of length and one of time and uses them
//! throughout; angles are radians. All numbers must be finite.

use std::fmt;
use std::marker::PhantomData;

use serde::de::value::MapAccessDeserializer;
use serde::de::{MapAccess, Visitor};
use serde::{Deserialize, Deserializer};

/// A motion-design job: a body, its key poses and how to solve.
#[derive(Clone, Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Job {
    #[serde(deserialize_with = "object")]
    pub body: BodySpec,
    /// Key poses with strictly increasing times: two or more in all with
    /// the stream's (absent or `null`: none, then the stream gives them all).
    #[serde(default, deserialize_with = "optional_objects")]
    pub keys: Vec<KeySpec>,
    /// Approximated keys in a trajectory text format, merged with `keys`
    /// by time ([`super::stream`]).
    #[serde(default, deserialize_with = "optional_object")]
    pub key_stream: Option<KeyStreamSpec>,
    /// How the approximated keys' fit counts deviations; absent: least
    /// squares.
    #[serde(default, deserialize_with = "optional_object")]
    pub fit: Option<FitSpec>,
    /// Absent: `{"e3": 0, "e2": 1, "e1": 0}`.
    #[serde(default, deserialize_with = "optional_object")]
    pub energy: Option<EnergySpec>,
    /// A closed (cyclic) motion returns to the first key at `t_first + period`.
    #[serde(default)]
    pub closed: Option<bool>,
    /// Required when `closed` is true, refused otherwise (`null` is absent).
    #[serde(default)]
    pub period: Option<f64>,
    /// Absent: `{"steps_per_interval": 32}`.
    #[serde(default, deserialize_with = "optional_object")]
    pub discretization: Option<DiscretizationSpec>,
    /// Absent: `{"count": 101}`.
    #[serde(default, deserialize_with = "optional_object")]
    pub samples: Option<SamplesSpec>,
    #[serde(default, deserialize_with = "optional_object")]
    pub solver: Option<SolverSpec>,
    #[serde(default, deserialize_with = "optional_object")]
    pub output: Option<OutputSpec>,
    /// What the body's feature points (balls of `body.radius` or
    /// `body.radii`) must keep clear of at every node (absent or `null`:
    /// nothing). At most [`crate::motion::MAX_OBSTACLES`].
    #[serde(default, deserialize_with = "optional_objects")]
    pub obstacles: Vec<ObstacleSpec>,
}

/// One obstacle, in one of three forms (exactly one member), world
/// coordinates in the job's length unit:
/// - `sphere`: `{center, radius}`, radius > 0;
/// - `box`: `{center, half_extents, rotation}`, half extents > 0 along the
///   box's own axes, `rotation` (box to world, any rotation form; absent:
///   none);
/// - `half_space`: `{point, normal}`: the body stays on the side the
///   (non-zero, any length) normal points to.
#[derive(Clone, Debug, Default, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ObstacleSpec {
    #[serde(default, deserialize_with = "optional_object")]
    pub sphere: Option<SphereSpec>,
    #[serde(default, rename = "box", deserialize_with = "optional_object")]
    pub cuboid: Option<BoxSpec>,
    #[serde(default, deserialize_with = "optional_object")]
    pub half_space: Option<HalfSpaceSpec>,
}

#[derive(Clone, Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SphereSpec {
    pub center: [f64; 3],
    pub radius: f64,
}

#[derive(Clone, Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct BoxSpec {
    pub center: [f64; 3],
    pub half_extents: [f64; 3],
    #[serde(default, deserialize_with = "optional_object")]
    pub rotation: Option<RotationSpec>,
}

#[derive(Clone, Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct HalfSpaceSpec {
    pub point: [f64; 3],
    pub normal: [f64; 3],
}

/// The moving body, in body coordinates, in one of two forms:
/// - `points` (each `[x, y, z]`) with optional positive `weights` (default 1
///   each): the feature points whose trajectories define the energy;
/// - `mass`, `barycenter` and `second_moment` `J = sum w (x - s)(x - s)^T`
///   about the barycenter (symmetric, positive semidefinite, row-major): the
///   mass distribution, which is all the metric depends on (seed, eq. 4).
///
/// Either way the second moment must have rank 2 or more: a body whose
/// points all lie on one line does not determine rotations about that line.
#[derive(Clone, Debug, Default, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct BodySpec {
    pub points: Option<Vec<[f64; 3]>>,
    pub weights: Option<Vec<f64>>,
    pub mass: Option<f64>,
    pub barycenter: Option<[f64; 3]>,
    pub second_moment: Option<[[f64; 3]; 3]>,
    /// The radius (length units, >= 0) of the ball every feature point
    /// carries against obstacles; absent: 0. Only with `points`.
    pub radius: Option<f64>,
    /// One radius per point instead (not with `radius`).
    pub radii: Option<Vec<f64>>,
}

/// A key pose: at `time`, the body point `x0` (body coordinates) is at
/// `R x0 + translation` (world coordinates). So `translation` is where the
/// body frame's origin goes, not where the barycenter goes.
#[derive(Clone, Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct KeySpec {
    pub time: f64,
    #[serde(deserialize_with = "object")]
    pub rotation: RotationSpec,
    pub translation: [f64; 3],
    /// Present: the key is approximated with this weight `rho > 0` (the
    /// objective adds `rho d^2(X(time), key)`). Absent or `null`: interpolated.
    #[serde(default)]
    pub weight: Option<f64>,
    /// The motion's velocity at an interpolated key (a constraint): that of
    /// the body frame's origin and the angular velocity, fixed frame, in
    /// the job's units; both or neither.
    #[serde(default)]
    pub velocity: Option<[f64; 3]>,
    #[serde(default)]
    pub angular_velocity: Option<[f64; 3]>,
    /// The motion's acceleration at an interpolated key of an E3 job (a
    /// constraint): that of the body frame's origin and the angular
    /// acceleration (the derivative of the fixed-frame angular velocity),
    /// fixed frame, in the job's units; both or neither, only with the
    /// velocities, and required with them when `e3 > 0`.
    #[serde(default)]
    pub acceleration: Option<[f64; 3]>,
    #[serde(default)]
    pub angular_acceleration: Option<[f64; 3]>,
}

/// A stream of poses (`key_stream`), each line an approximated key of
/// weight `weight`.
#[derive(Clone, Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct KeyStreamSpec {
    pub format: StreamFormat,
    /// The stream's text, lines separated by `\n` (or `\r\n`).
    pub text: String,
    /// `rho > 0`, the weight of every line's key.
    pub weight: f64,
}

/// The text formats of a key stream.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum StreamFormat {
    /// The TUM RGB-D benchmark's trajectory format (the evo tool's `tum`):
    /// `timestamp tx ty tz qx qy qz qw` a line, `#` comments.
    Tum,
}

/// The fit's loss (`fit`).
#[derive(Clone, Debug, Default, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct FitSpec {
    #[serde(default, deserialize_with = "or_default")]
    pub loss: LossSpec,
    /// The Huber loss's scale, in length units of a key's deviation (the
    /// RMS feature-point distance); required for `"huber"`, refused for
    /// least squares.
    #[serde(default)]
    pub scale: Option<f64>,
}

#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum LossSpec {
    #[default]
    LeastSquares,
    Huber,
}

/// A rotation (body to world) in one of three forms:
/// - a unit quaternion `{"w", "x", "y", "z"}` (`w` the scalar part; its norm
///   must be 1 to within 1e-3, as a quaternion rounded to 4 digits is; it is
///   then normalized, with a warning in the result if it was not 1);
/// - `{"matrix": [[..], [..], [..]]}`, row-major: `matrix[i][j]` is row `i`,
///   column `j`; orthonormal with determinant +1 to within 1e-3, then
///   replaced by the nearest rotation (with a warning if it was not one);
/// - `{"axis": [x, y, z], "angle": a}` or `{"axis": [x, y, z], "degrees": d}`:
///   a right-handed rotation by `a` radians (or `d` degrees) about the
///   (non-zero, not necessarily unit) axis. An angle beyond a full turn
///   (2 pi) is warned about: it is usually degrees written as radians.
#[derive(Clone, Debug, Default, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RotationSpec {
    pub w: Option<f64>,
    pub x: Option<f64>,
    pub y: Option<f64>,
    pub z: Option<f64>,
    pub matrix: Option<[[f64; 3]; 3]>,
    pub axis: Option<[f64; 3]>,
    pub angle: Option<f64>,
    pub degrees: Option<f64>,
}

/// The objective `e3 E3 + e2 E2 + e1 E1` (+ the fit term of approximated
/// keys): `e1 = 0` gives the cubic-spline analogue, `e2 = 0` geodesics (free
/// motions), both the splines in tension; `e3` alone minimum-jerk motions
/// (the quintic-spline analogue). A weight left out of a given object is 0,
/// so `{"e1": 1}` is the pure E1 motion; all may not be 0.
#[derive(Clone, Debug, Default, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct EnergySpec {
    #[serde(default, deserialize_with = "or_default")]
    pub e3: f64,
    #[serde(default, deserialize_with = "or_default")]
    pub e2: f64,
    #[serde(default, deserialize_with = "or_default")]
    pub e1: f64,
}

/// The time grid, in one of three forms:
/// - `steps_per_interval`: each key interval split into this many equal steps;
/// - `max_step` (time units): the grid of the step alone, its nodes at the
///   interpolated keys and the span's ends, each interval between them
///   split into the fewest equal steps no longer than this; approximated
///   keys fall between nodes wherever their times are;
/// - `accuracy`: the objective of the continuous minimizer to this relative
///   accuracy; the solver picks the grids.
///
/// With `steps_per_interval` and `accuracy` every key time is a node.
#[derive(Clone, Debug, Default, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct DiscretizationSpec {
    pub steps_per_interval: Option<u64>,
    pub max_step: Option<f64>,
    pub accuracy: Option<f64>,
}

/// The times at which the result reports the motion, in one of three forms:
/// - `count`: evenly spaced over the whole range, both ends included;
/// - `rate` (samples per time unit): frames at `t_first + k / rate` up to the
///   end of the range;
/// - `times`: explicit times, each inside the range, in any order.
///
/// The range is `[t_first, t_last]`, or `[t_first, t_first + period]` for a
/// closed motion.
#[derive(Clone, Debug, Default, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SamplesSpec {
    pub count: Option<u64>,
    pub rate: Option<f64>,
    pub times: Option<Vec<f64>>,
}

/// How the Newton iteration stops.
#[derive(Clone, Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SolverSpec {
    /// Converged when a full Newton step rotates no node by more than this
    /// many radians (or at the motion's rounding floor: README, "The
    /// method").
    #[serde(
        default = "default_tolerance",
        deserialize_with = "tolerance_or_default"
    )]
    pub tolerance: f64,
    #[serde(
        default = "default_max_iterations",
        deserialize_with = "max_iterations_or_default"
    )]
    pub max_iterations: u64,
    /// Wall-clock limit in milliseconds; `null` for none of the job's own
    /// (a server still applies its cap).
    #[serde(default = "default_time_limit_ms", deserialize_with = "nullable")]
    pub time_limit_ms: Option<f64>,
    /// With obstacles: check the motion's clearance at the sample times and
    /// refine the grid where it dips into an obstacle deeper than this
    /// (length units); `null` for no check.
    #[serde(default, deserialize_with = "nullable")]
    pub refine_collisions: Option<f64>,
}

impl Default for SolverSpec {
    fn default() -> Self {
        SolverSpec {
            tolerance: default_tolerance(),
            max_iterations: default_max_iterations(),
            time_limit_ms: default_time_limit_ms(),
            refine_collisions: None,
        }
    }
}

/// Optional parts of the result.
#[derive(Clone, Debug, Default, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct OutputSpec {
    /// Report the node poses of the grid.
    #[serde(default, deserialize_with = "or_default")]
    pub nodes: bool,
    /// Report each feature point's world position at every sample time.
    #[serde(default, deserialize_with = "or_default")]
    pub feature_paths: bool,
    /// With obstacles: report each sample's clearance (the smallest over
    /// points and obstacles, and where).
    #[serde(default, deserialize_with = "or_default")]
    pub sample_clearance: bool,
    /// The document the job answers with: `"json"` (the result document,
    /// the default) or `"gltf"` (a glTF 2.0 animation of the samples, see
    /// [`crate::export::gltf`]).
    #[serde(default, deserialize_with = "or_default")]
    pub format: OutputFormat,
    /// The feature point (index into the body's points, or into the six
    /// equivalent points of a mass distribution) whose path a picture of the
    /// motion draws, see [`crate::export::plot`]; absent: the first.
    #[serde(default)]
    pub plot_point: Option<u64>,
    /// How a glTF answer is written; absent: the defaults.
    #[serde(default, deserialize_with = "optional_object")]
    pub gltf: Option<GltfSpec>,
}

/// How a glTF answer is written (`output.gltf`), whichever way glTF was
/// chosen (`output.format` or `Accept`).
#[derive(Clone, Debug, Default, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct GltfSpec {
    #[serde(default, deserialize_with = "or_default")]
    pub time: GltfTime,
    #[serde(default, deserialize_with = "or_default")]
    pub interpolation: GltfInterpolation,
    /// For `"cubicspline"`: how far (radians and length units) the written
    /// curves may stray from the motion; absent: [`DEFAULT_GLTF_TOLERANCE`].
    /// LINEAR keys are every sample and take no tolerance.
    #[serde(default, deserialize_with = "or_default")]
    pub tolerance: Option<f64>,
}

/// How the glTF animation's samplers interpolate (`output.gltf.interpolation`).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum GltfInterpolation {
    /// A key at every sample: what every importer reads alike (Blender too).
    #[default]
    Linear,
    /// glTF's CUBICSPLINE (Hermite curves with the motion's own derivatives
    /// as tangents), on the fewest keys that keep within the tolerance.
    Cubicspline,
}

/// Which times the glTF animation keeps (`output.gltf.time`).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum GltfTime {
    /// Animation time 0 is the first key's time (recorded in
    /// `asset.extras.time_offset`, which tools ignore).
    #[default]
    Relative,
    /// Animation times are the job's times, so that a tool's frame
    /// `time * fps` is the job's time; they must not be negative.
    Absolute,
}

/// The document a job answers with (`output.format`).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum OutputFormat {
    /// The result document ([`super::MotionResult`]), `application/json`.
    #[default]
    Json,
    /// A glTF 2.0 document with the motion as an animation, `model/gltf+json`.
    Gltf,
}

pub const DEFAULT_TOLERANCE: f64 = 1e-10;
pub const DEFAULT_MAX_ITERATIONS: u64 = 100;
pub const DEFAULT_TIME_LIMIT_MS: f64 = 30_000.0;
pub const DEFAULT_STEPS_PER_INTERVAL: u64 = 32;
pub const DEFAULT_SAMPLE_COUNT: u64 = 101;
/// `output.gltf.tolerance` when absent: a tenth of a milliradian, far below
/// what a viewer's pixels show.
pub const DEFAULT_GLTF_TOLERANCE: f64 = 1e-4;

fn default_tolerance() -> f64 {
    DEFAULT_TOLERANCE
}

fn default_max_iterations() -> u64 {
    DEFAULT_MAX_ITERATIONS
}

fn default_time_limit_ms() -> Option<f64> {
    Some(DEFAULT_TIME_LIMIT_MS)
}

/// A member whose `null` is its absence: its default.
fn or_default<'de, D: Deserializer<'de>, T: Deserialize<'de> + Default>(
    deserializer: D,
) -> Result<T, D::Error> {
    Option::<T>::deserialize(deserializer).map(Option::unwrap_or_default)
}

fn tolerance_or_default<'de, D: Deserializer<'de>>(deserializer: D) -> Result<f64, D::Error> {
    Option::<f64>::deserialize(deserializer).map(|t| t.unwrap_or(DEFAULT_TOLERANCE))
}

fn max_iterations_or_default<'de, D: Deserializer<'de>>(deserializer: D) -> Result<u64, D::Error> {
    Option::<u64>::deserialize(deserializer).map(|n| n.unwrap_or(DEFAULT_MAX_ITERATIONS))
}

/// A field whose absence means its default but whose `null` means "none".
fn nullable<'de, D: Deserializer<'de>>(deserializer: D) -> Result<Option<f64>, D::Error> {
    Option::<f64>::deserialize(deserializer)
}

/// Reads `T` from a JSON object only. Derived struct deserializers also take
/// an array of the fields in order, which would be an undocumented second
/// syntax for every object of the job; this refuses it.
pub(super) struct Object<T>(pub T);

impl<'de, T: Deserialize<'de>> Deserialize<'de> for Object<T> {
    fn deserialize<D: Deserializer<'de>>(deserializer: D) -> Result<Self, D::Error> {
        struct ObjectVisitor<T>(PhantomData<T>);

        impl<'de, T: Deserialize<'de>> Visitor<'de> for ObjectVisitor<T> {
            type Value = T;

            fn expecting(&self, formatter: &mut fmt::Formatter) -> fmt::Result {
                formatter.write_str("an object")
            }

            fn visit_map<A: MapAccess<'de>>(self, map: A) -> Result<T, A::Error> {
                T::deserialize(MapAccessDeserializer::new(map))
            }
        }

        deserializer
            .deserialize_map(ObjectVisitor(PhantomData))
            .map(Object)
    }
}

fn object<'de, D: Deserializer<'de>, T: Deserialize<'de>>(deserializer: D) -> Result<T, D::Error> {
    Object::deserialize(deserializer).map(|o| o.0)
}

fn optional_object<'de, D: Deserializer<'de>, T: Deserialize<'de>>(
    deserializer: D,
) -> Result<Option<T>, D::Error> {
    Option::<Object<T>>::deserialize(deserializer).map(|o| o.map(|o| o.0))
}

fn optional_objects<'de, D: Deserializer<'de>, T: Deserialize<'de>>(
    deserializer: D,
) -> Result<Vec<T>, D::Error> {
    Option::<Vec<Object<T>>>::deserialize(deserializer)
        .map(|v| v.unwrap_or_default().into_iter().map(|o| o.0).collect())
}
