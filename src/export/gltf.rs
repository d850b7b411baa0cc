//! The motion as a glTF 2.0 document (`model/gltf+json`), for animation tools
//! (Blender, three.js, Godot) to open as it is.
//!
//! The document has one node, `body`, whose mesh marks the body's feature
//! points (a small octahedron at each, in body coordinates, and a line from
//! the barycenter to each) and which carries one animation, `motion`, with a
//! `translation` and a `rotation` channel. By default (`output.gltf.interpolation`
//! `"linear"`) the channels are LINEAR with a key at every sample time; with
//! `"cubicspline"` they are CUBICSPLINE (glTF 2.0, Appendix C) on the fewest
//! samples, kept greedily, whose Hermite curves stay within
//! `output.gltf.tolerance` of every sample ([`cubic`]), the tangents being the
//! motion's own derivatives: the velocity, and the quaternion's
//! `q' = 1/2 (0, w) q` for the angular velocity `w` in the fixed frame. A
//! single sample is written LINEAR, since CUBICSPLINE needs two keys. A
//! second, static node draws the barycenter path in world coordinates
//! through every sample. Everything lives in one buffer, embedded as a base64
//! `data:` URI.
//!
//! Conventions, as glTF needs them and as the [schema](crate::schema) defines them:
//! - Everything is written in glTF's own frame, whose `y` axis is up, while
//!   the job's `z` axis is taken as up (as the pictures take it): a job
//!   vector `(x, y, z)` is written `(x, z, -y)` ([`job_to_gltf`], a turn by
//!   -90 degrees about `x`). Poses are conjugated by that turn: rotation
//!   `C R C^T`, translation `C p`, body points `C x0`, so the body node's
//!   transform is the sample's pose seen in glTF's frame, and no parent node
//!   is needed. An importer that turns glTF's y-up into z-up (Blender) thus
//!   shows the job's own values on the body itself; a y-up viewer (three.js)
//!   shows the job's z up.
//! - Rotations are glTF's `[x, y, z, w]` quaternions; consecutive ones lie in
//!   the same hemisphere so that LINEAR (spherical) interpolation takes the
//!   short way.
//! - One time unit of the job is one glTF second and one length unit one
//!   glTF unit (a metre to most tools). By default (`output.gltf.time`
//!   `"relative"`) animation time 0 is the first key's time, which
//!   `asset.extras.time_offset` records; with `"absolute"` the animation
//!   times are the job's times and the offset is 0.
//! - glTF stores 32-bit floats. Samples are written in increasing time (the
//!   result lists explicit `samples.times` in the job's order); a sample whose
//!   time equals the previous one's in single precision is left out, since
//!   glTF animation times must increase strictly. A motion whose numbers do
//!   not fit single precision is refused (422 at `/output/format`).

mod cubic;

use base64::Engine;
use base64::engine::general_purpose::STANDARD as BASE64;
use nalgebra::{Quaternion, UnitQuaternion, Vector3};
use serde::{Deserialize, Serialize};

use crate::motion::Body;
use crate::schema::{
    EnergyOut, FieldError, GltfInterpolation, GltfTime, MotionResult, ProblemDetails, ValidJob,
};

/// The media type of a glTF 2.0 JSON document.
pub const MEDIA_TYPE: &str = "model/gltf+json";

/// The size of a feature point's marker, as a fraction of the body's radius
/// (the largest distance of a feature point from the barycenter).
const MARKER_SIZE: f64 = 0.06;

/// glTF's `componentType` for 32-bit floats.
const FLOAT: u32 = 5126;
/// glTF's buffer-view `target` for vertex attributes.
const ARRAY_BUFFER: u32 = 34962;

/// A glTF 2.0 document: the parts of the schema this export uses.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "camelCase")]
pub struct Gltf {
    pub asset: Asset,
    /// The scene to show: always 0.
    pub scene: usize,
    pub scenes: Vec<Scene>,
    pub nodes: Vec<Node>,
    pub meshes: Vec<Mesh>,
    pub materials: Vec<Material>,
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub animations: Vec<Animation>,
    pub accessors: Vec<Accessor>,
    pub buffer_views: Vec<BufferView>,
    pub buffers: Vec<Buffer>,
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Asset {
    /// `"2.0"`.
    pub version: String,
    pub generator: String,
    pub extras: AssetExtras,
}

/// What a tool cannot know from the glTF alone.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct AssetExtras {
    /// The job's time at animation time 0 (the first key's time).
    pub time_offset: f64,
    /// Whether the motion is closed (its last sample is its first pose).
    pub closed: bool,
    /// The result's energies.
    pub energy: EnergyOut,
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Scene {
    pub name: String,
    pub nodes: Vec<usize>,
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Node {
    pub name: String,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub mesh: Option<usize>,
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub children: Vec<usize>,
    /// The rest pose: for the body, its pose at the first sample.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub translation: Option<[f64; 3]>,
    /// `[x, y, z, w]`.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub rotation: Option<[f64; 4]>,
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Mesh {
    pub name: String,
    pub primitives: Vec<Primitive>,
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Primitive {
    pub attributes: Attributes,
    pub mode: PrimitiveMode,
    pub material: usize,
}

/// Vertex attributes: accessor indices.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Attributes {
    #[serde(rename = "POSITION")]
    pub position: usize,
    #[serde(rename = "NORMAL", default, skip_serializing_if = "Option::is_none")]
    pub normal: Option<usize>,
}

/// glTF's primitive `mode`, written as its number.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(into = "u32", try_from = "u32")]
pub enum PrimitiveMode {
    Lines,
    LineStrip,
    Triangles,
}

impl From<PrimitiveMode> for u32 {
    fn from(mode: PrimitiveMode) -> u32 {
        match mode {
            PrimitiveMode::Lines => 1,
            PrimitiveMode::LineStrip => 3,
            PrimitiveMode::Triangles => 4,
        }
    }
}

impl TryFrom<u32> for PrimitiveMode {
    type Error = String;

    fn try_from(mode: u32) -> Result<Self, String> {
        match mode {
            1 => Ok(PrimitiveMode::Lines),
            3 => Ok(PrimitiveMode::LineStrip),
            4 => Ok(PrimitiveMode::Triangles),
            other => Err(format!(
                "primitive mode {other} is not one this export writes"
            )),
        }
    }
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "camelCase")]
pub struct Material {
    pub name: String,
    pub pbr_metallic_roughness: PbrMetallicRoughness,
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "camelCase")]
pub struct PbrMetallicRoughness {
    /// Linear RGBA.
    pub base_color_factor: [f64; 4],
    pub metallic_factor: f64,
    pub roughness_factor: f64,
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Animation {
    pub name: String,
    pub channels: Vec<Channel>,
    pub samplers: Vec<AnimationSampler>,
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Channel {
    /// Index into the animation's samplers.
    pub sampler: usize,
    pub target: ChannelTarget,
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct ChannelTarget {
    pub node: usize,
    pub path: TargetPath,
}

#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum TargetPath {
    Translation,
    Rotation,
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct AnimationSampler {
    /// The accessor of the key times (seconds).
    pub input: usize,
    /// The accessor of the values at those times.
    pub output: usize,
    pub interpolation: Interpolation,
}

#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "UPPERCASE")]
pub enum Interpolation {
    Linear,
    /// Each output element is three: in-tangent, value, out-tangent.
    CubicSpline,
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "camelCase")]
pub struct Accessor {
    pub name: String,
    pub buffer_view: usize,
    /// Always 5126 (FLOAT) here.
    pub component_type: u32,
    pub count: usize,
    #[serde(rename = "type")]
    pub kind: AccessorType,
    /// Per component, exactly the smallest stored (single-precision) value.
    pub min: Vec<f64>,
    pub max: Vec<f64>,
}

#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "UPPERCASE")]
pub enum AccessorType {
    Scalar,
    Vec3,
    Vec4,
}

impl AccessorType {
    /// The number of components of one element.
    pub fn components(self) -> usize {
        match self {
            AccessorType::Scalar => 1,
            AccessorType::Vec3 => 3,
            AccessorType::Vec4 => 4,
        }
    }
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "camelCase")]
pub struct BufferView {
    pub name: String,
    pub buffer: usize,
    pub byte_offset: usize,
    pub byte_length: usize,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub target: Option<u32>,
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "camelCase")]
pub struct Buffer {
    pub byte_length: usize,
    /// `data:application/octet-stream;base64,...`
    pub uri: String,
}

impl Gltf {
    /// The document as one line of JSON.
    pub fn to_json(&self) -> Result<String, ProblemDetails> {
        serde_json::to_string(self).map_err(|error| {
            ProblemDetails::internal(format!("could not write the glTF document: {error}"))
        })
    }
}

/// The glTF 2.0 document of a solved job: `result` must be what `job.run`
/// returned (its samples are the animation's frames, `job` gives the body).
///
/// Refused (422 at `/output/format`) when the motion's numbers do not fit the
/// single precision glTF stores, or when there is no sample to animate.
pub fn document(job: &ValidJob, result: &MotionResult) -> Result<Gltf, ProblemDetails> {
    let problem = job.problem();
    let time_offset = match job.gltf_time() {
        GltfTime::Relative => problem.keys.first().map_or(0.0, |k| k.time),
        GltfTime::Absolute => 0.0,
    };
    let frames = frames(result, time_offset);
    let Some(first) = frames.first() else {
        return Err(refusal(
            "a glTF animation needs at least one sample time".into(),
        ));
    };
    let barycenter = job_to_gltf(&problem.body.barycenter());

    let mut buffer = BufferBuilder::default();
    let mut meshes = vec![feature_point_mesh(&mut buffer, &problem.body)?];
    let mut materials = vec![
        material("feature points", [0.9, 0.35, 0.05, 1.0]),
        material("wireframe", [0.15, 0.15, 0.15, 1.0]),
    ];
    let mut nodes = vec![body_node(first, 0)];
    let animation = match job.gltf_interpolation() {
        GltfInterpolation::Cubicspline if frames.len() >= 2 => {
            cubic_animation(&mut buffer, &frames, job.gltf_tolerance(), 0)?
        }
        _ => linear_animation(&mut buffer, &frames, 0)?,
    };
    if let Some(path) = barycenter_path_mesh(&mut buffer, &frames, &barycenter, materials.len())? {
        nodes.push(Node {
            name: "barycenter path".into(),
            mesh: Some(meshes.len()),
            children: Vec::new(),
            translation: None,
            rotation: None,
        });
        meshes.push(path);
        materials.push(material("barycenter path", [0.05, 0.3, 0.8, 1.0]));
    }
    let roots = (0..nodes.len()).collect();

    let (buffer, buffer_views, accessors) = buffer.finish();
    Ok(Gltf {
        asset: asset(time_offset, problem.is_closed(), result),
        scene: 0,
        scenes: vec![Scene {
            name: "motion".into(),
            nodes: roots,
        }],
        nodes,
        meshes,
        materials,
        animations: vec![animation],
        accessors,
        buffer_views,
        buffers: vec![buffer],
    })
}

/// Buffer bytes per feature point: an octahedron marker (8 faces of 3
/// vertices, a position and a normal each) and a wireframe line from the
/// barycenter (two positions), 3 single-precision floats a vertex.
const BYTES_PER_FEATURE_POINT: usize = (8 * 3 * 2 + 2) * 3 * 4;
/// Buffer bytes per sample: its time, translation and rotation, and its
/// vertex of the barycenter path.
const BYTES_PER_SAMPLE: usize = (1 + 3 + 4 + 3) * 4;
/// The same for CUBICSPLINE should every sample be kept as a key: each
/// translation and rotation comes with an in- and an out-tangent.
const BYTES_PER_CUBIC_SAMPLE: usize = (1 + 3 * 3 + 3 * 4 + 3) * 4;
/// The document's JSON around the buffer: nodes, meshes, accessors with
/// their bounds, materials, the asset with its energies (widest numbers).
const FRAME_BYTES: usize = 16 * 1024;

/// An upper bound on the length of [`document`]'s JSON for a body of
/// `feature_points` points sampled `samples` times, known before solving:
/// the buffer, base64-encoded (4 characters per 3 bytes), and its frame. For
/// CUBICSPLINE, the bound is that of the worst case, no sample thinned out.
pub fn max_bytes(feature_points: usize, samples: usize, interpolation: GltfInterpolation) -> usize {
    let per_sample = match interpolation {
        GltfInterpolation::Linear => BYTES_PER_SAMPLE,
        GltfInterpolation::Cubicspline => BYTES_PER_CUBIC_SAMPLE,
    };
    let buffer = feature_points
        .saturating_mul(BYTES_PER_FEATURE_POINT)
        .saturating_add(samples.saturating_mul(per_sample));
    buffer
        .div_ceil(3)
        .saturating_mul(4)
        .saturating_add(FRAME_BYTES)
}

/// What the document says about itself and what a tool cannot know from the
/// glTF alone.
fn asset(time_offset: f64, closed: bool, result: &MotionResult) -> Asset {
    Asset {
        version: "2.0".into(),
        generator: concat!("motion-design ", env!("CARGO_PKG_VERSION")).into(),
        extras: AssetExtras {
            time_offset,
            closed,
            energy: result.energy,
        },
    }
}

/// The body's mesh, in body coordinates: a small octahedron at each feature
/// point (material 0) and a line from the barycenter to each (material 1).
fn feature_point_mesh(buffer: &mut BufferBuilder, body: &Body) -> Result<Mesh, ProblemDetails> {
    let barycenter = job_to_gltf(&body.barycenter());
    let points: Vec<Vector3<f64>> = body
        .feature_points()
        .iter()
        .map(|(p, _)| job_to_gltf(p))
        .collect();
    let radius = points
        .iter()
        .map(|p| (p - barycenter).norm())
        .fold(0.0, f64::max);
    let (positions, normals) = octahedra(&points, MARKER_SIZE * radius);
    let marker_positions = buffer.push(
        "feature point markers: positions",
        AccessorType::Vec3,
        &flatten(&positions),
        Some(ARRAY_BUFFER),
    )?;
    let marker_normals = buffer.push(
        "feature point markers: normals",
        AccessorType::Vec3,
        &flatten(&normals),
        Some(ARRAY_BUFFER),
    )?;
    let star: Vec<Vector3<f64>> = points.iter().flat_map(|p| [barycenter, *p]).collect();
    let star_positions = buffer.push(
        "wireframe: barycenter to each feature point",
        AccessorType::Vec3,
        &flatten(&star),
        Some(ARRAY_BUFFER),
    )?;
    Ok(Mesh {
        name: "feature points".into(),
        primitives: vec![
            Primitive {
                attributes: Attributes {
                    position: marker_positions,
                    normal: Some(marker_normals),
                },
                mode: PrimitiveMode::Triangles,
                material: 0,
            },
            Primitive {
                attributes: Attributes {
                    position: star_positions,
                    normal: None,
                },
                mode: PrimitiveMode::Lines,
                material: 1,
            },
        ],
    })
}

/// The body node (mesh `mesh`), resting at the first frame's pose.
fn body_node(first: &Frame, mesh: usize) -> Node {
    Node {
        name: "body".into(),
        mesh: Some(mesh),
        children: Vec::new(),
        translation: Some(array(&first.translation)),
        rotation: Some(xyzw(&first.rotation)),
    }
}

/// The animation `motion`: LINEAR translation and rotation channels of node
/// `body` at the frames' times.
fn linear_animation(
    buffer: &mut BufferBuilder,
    frames: &[Frame],
    body: usize,
) -> Result<Animation, ProblemDetails> {
    let times: Vec<f64> = frames.iter().map(|f| f.time).collect();
    let translations: Vec<Vector3<f64>> = frames.iter().map(|f| f.translation).collect();
    let rotations: Vec<f64> = frames.iter().flat_map(|f| xyzw(&f.rotation)).collect();
    animation(
        buffer,
        body,
        [&times, &flatten(&translations), &rotations],
        Interpolation::Linear,
    )
}

/// The animation `motion`: CUBICSPLINE translation and rotation channels of
/// node `body` on the frames [`cubic::keys`] keeps for `tolerance`. Needs two
/// frames or more.
fn cubic_animation(
    buffer: &mut BufferBuilder,
    frames: &[Frame],
    tolerance: f64,
    body: usize,
) -> Result<Animation, ProblemDetails> {
    let keys = cubic::keys(frames, tolerance);
    let times: Vec<f64> = keys.iter().map(|&k| frames[k].time).collect();
    let translations = cubic::output(frames, &keys, |f| f.translation, |f| f.velocity);
    let rotations = cubic::output(
        frames,
        &keys,
        |f| f.rotation.coords,
        |f| f.rotation_rate.coords,
    );
    animation(
        buffer,
        body,
        [&times, &translations, &rotations],
        Interpolation::CubicSpline,
    )
}

/// The animation `motion` of node `body`: a translation and a rotation
/// channel on the key times, their outputs (components in order) as
/// `interpolation` lays them out.
fn animation(
    buffer: &mut BufferBuilder,
    body: usize,
    [times, translations, rotations]: [&[f64]; 3],
    interpolation: Interpolation,
) -> Result<Animation, ProblemDetails> {
    let layout = match interpolation {
        Interpolation::Linear => "",
        Interpolation::CubicSpline => "; in-tangent, value, out-tangent a key",
    };
    let time_input = buffer.push("animation: times (s)", AccessorType::Scalar, times, None)?;
    let translation_output = buffer.push(
        &format!("animation: translations{layout}"),
        AccessorType::Vec3,
        translations,
        None,
    )?;
    let rotation_output = buffer.push(
        &format!("animation: rotations (x, y, z, w{layout})"),
        AccessorType::Vec4,
        rotations,
        None,
    )?;
    let channel = |sampler: usize, path: TargetPath| Channel {
        sampler,
        target: ChannelTarget { node: body, path },
    };
    let sampler = |output: usize| AnimationSampler {
        input: time_input,
        output,
        interpolation,
    };
    Ok(Animation {
        name: "motion".into(),
        channels: vec![
            channel(0, TargetPath::Translation),
            channel(1, TargetPath::Rotation),
        ],
        samplers: vec![sampler(translation_output), sampler(rotation_output)],
    })
}

/// The barycenter's path through the frames as a line strip in world
/// coordinates (material `material`); none for a single frame, since a line
/// strip needs two vertices.
fn barycenter_path_mesh(
    buffer: &mut BufferBuilder,
    frames: &[Frame],
    barycenter: &Vector3<f64>,
    material: usize,
) -> Result<Option<Mesh>, ProblemDetails> {
    if frames.len() < 2 {
        return Ok(None);
    }
    let path: Vec<Vector3<f64>> = frames
        .iter()
        .map(|f| f.rotation * barycenter + f.translation)
        .collect();
    let positions = buffer.push(
        "barycenter path",
        AccessorType::Vec3,
        &flatten(&path),
        Some(ARRAY_BUFFER),
    )?;
    Ok(Some(Mesh {
        name: "barycenter path".into(),
        primitives: vec![Primitive {
            attributes: Attributes {
                position: positions,
                normal: None,
            },
            mode: PrimitiveMode::LineStrip,
            material,
        }],
    }))
}

/// One animation frame: animation time, pose and its time derivatives, in
/// glTF's frame.
struct Frame {
    time: f64,
    rotation: UnitQuaternion<f64>,
    translation: Vector3<f64>,
    /// The translation's derivative: the body frame origin's velocity.
    velocity: Vector3<f64>,
    /// The quaternion's derivative `1/2 (0, w) q`, `w` the angular velocity
    /// in the fixed frame (of the same sign as `rotation`, which it follows).
    rotation_rate: Quaternion<f64>,
}

/// The result's samples in increasing time (less `time_offset`), without
/// single-precision duplicates, their quaternions in one hemisphere from
/// frame to frame, in glTF's frame.
fn frames(result: &MotionResult, time_offset: f64) -> Vec<Frame> {
    let mut samples: Vec<_> = result.samples.iter().collect();
    samples.sort_by(|a, b| a.time.total_cmp(&b.time));
    let mut frames: Vec<Frame> = Vec::with_capacity(samples.len());
    let mut last_time: Option<f32> = None;
    for sample in samples {
        let time = sample.time - time_offset;
        let stored = time as f32;
        if last_time.is_some_and(|last| stored <= last) {
            continue;
        }
        last_time = Some(stored);
        let r = sample.rotation;
        // Compared in glTF's frame, where the previous frame is: the axis
        // change turns the vector part, so a dot product across the two
        // frames would not tell the hemisphere.
        let mut rotation = rotation_to_gltf(&UnitQuaternion::new_normalize(Quaternion::new(
            r.w, r.x, r.y, r.z,
        )));
        let flip = match frames.last() {
            Some(previous) => previous.rotation.coords.dot(&rotation.coords) < 0.0,
            None => rotation.scalar() < 0.0,
        };
        if flip {
            rotation = UnitQuaternion::new_unchecked(-rotation.into_inner());
        }
        // Conjugating by the axis change is a quaternion automorphism, so
        // `q' = 1/2 (0, w) q` holds in glTF's frame with `w` turned too.
        let angular_velocity = job_to_gltf(&Vector3::from(sample.angular_velocity));
        let rotation_rate =
            Quaternion::from_parts(0.0, angular_velocity) * rotation.into_inner() * 0.5;
        frames.push(Frame {
            time,
            rotation,
            translation: job_to_gltf(&Vector3::from(sample.translation)),
            velocity: job_to_gltf(&Vector3::from(sample.velocity)),
            rotation_rate,
        });
    }
    frames
}

/// The axis change from the job's frame (z up) to glTF's (y up):
/// `(x, y, z) -> (x, z, -y)`, the turn `C` by -90 degrees about `x`.
pub fn job_to_gltf(v: &Vector3<f64>) -> Vector3<f64> {
    Vector3::new(v.x, v.z, -v.y)
}

/// A rotation `R` of the job's frame as glTF's frame sees it, `C R C^T`: the
/// same angle about the turned axis, so the quaternion's vector part turns
/// and its scalar part stays (the hemisphere is kept).
fn rotation_to_gltf(rotation: &UnitQuaternion<f64>) -> UnitQuaternion<f64> {
    let axis = job_to_gltf(&rotation.vector().into_owned());
    UnitQuaternion::new_unchecked(Quaternion::from_parts(rotation.scalar(), axis))
}

/// Eight outward-facing triangles around each point, with their normals.
fn octahedra(points: &[Vector3<f64>], size: f64) -> (Vec<Vector3<f64>>, Vec<Vector3<f64>>) {
    let mut positions = Vec::with_capacity(points.len() * 24);
    let mut normals = Vec::with_capacity(points.len() * 24);
    for center in points {
        for sx in [1.0, -1.0] {
            for sy in [1.0, -1.0] {
                for sz in [1.0, -1.0] {
                    let mut corners = [
                        Vector3::new(sx, 0.0, 0.0),
                        Vector3::new(0.0, sy, 0.0),
                        Vector3::new(0.0, 0.0, sz),
                    ];
                    let outward = Vector3::new(sx, sy, sz);
                    // glTF's front faces wind counter-clockwise seen from outside.
                    if (corners[1] - corners[0])
                        .cross(&(corners[2] - corners[0]))
                        .dot(&outward)
                        < 0.0
                    {
                        corners.swap(1, 2);
                    }
                    let normal = outward / 3f64.sqrt();
                    for corner in corners {
                        positions.push(center + corner * size);
                        normals.push(normal);
                    }
                }
            }
        }
    }
    (positions, normals)
}

/// The one buffer, its views (one per accessor) and accessors.
#[derive(Default)]
struct BufferBuilder {
    bytes: Vec<u8>,
    views: Vec<BufferView>,
    accessors: Vec<Accessor>,
}

impl BufferBuilder {
    /// The buffer, embedded as a base64 `data:` URI, its views and accessors.
    fn finish(self) -> (Buffer, Vec<BufferView>, Vec<Accessor>) {
        let buffer = Buffer {
            byte_length: self.bytes.len(),
            uri: format!(
                "data:application/octet-stream;base64,{}",
                BASE64.encode(&self.bytes)
            ),
        };
        (buffer, self.views, self.accessors)
    }

    /// Appends `values` (components in order) as single-precision floats and
    /// returns the accessor's index; refuses values beyond single precision.
    fn push(
        &mut self,
        name: &str,
        kind: AccessorType,
        values: &[f64],
        target: Option<u32>,
    ) -> Result<usize, ProblemDetails> {
        let components = kind.components();
        let stored: Vec<f32> = values.iter().map(|&v| v as f32).collect();
        if let Some(bad) = stored.iter().zip(values).find(|(s, _)| !s.is_finite()) {
            return Err(refusal(format!(
                "glTF stores single-precision numbers, and the motion's {name} include {}, \
                 beyond their range of 3.4e38: choose units nearer the job's own sizes",
                bad.1
            )));
        }
        let mut min = vec![f64::INFINITY; components];
        let mut max = vec![f64::NEG_INFINITY; components];
        for element in stored.chunks_exact(components) {
            for (c, &v) in element.iter().enumerate() {
                // Exactly the stored value, as the validator reads it back.
                min[c] = min[c].min(f64::from(v));
                max[c] = max[c].max(f64::from(v));
            }
        }
        // Every view starts on a 4-byte boundary: all data here are f32.
        let byte_offset = self.bytes.len();
        for v in &stored {
            self.bytes.extend_from_slice(&v.to_le_bytes());
        }
        self.views.push(BufferView {
            name: name.into(),
            buffer: 0,
            byte_offset,
            byte_length: self.bytes.len() - byte_offset,
            target,
        });
        self.accessors.push(Accessor {
            name: name.into(),
            buffer_view: self.views.len() - 1,
            component_type: FLOAT,
            count: stored.len() / components,
            kind,
            min,
            max,
        });
        Ok(self.accessors.len() - 1)
    }
}

fn flatten(vectors: &[Vector3<f64>]) -> Vec<f64> {
    vectors.iter().flat_map(|v| [v.x, v.y, v.z]).collect()
}

fn array(v: &Vector3<f64>) -> [f64; 3] {
    [v.x, v.y, v.z]
}

/// glTF's order of a quaternion's components.
fn xyzw(q: &UnitQuaternion<f64>) -> [f64; 4] {
    let v = q.vector();
    [v[0], v[1], v[2], q.scalar()]
}

fn material(name: &str, base_color_factor: [f64; 4]) -> Material {
    Material {
        name: name.into(),
        pbr_metallic_roughness: PbrMetallicRoughness {
            base_color_factor,
            metallic_factor: 0.0,
            roughness_factor: 0.8,
        },
    }
}

/// A motion this export cannot write: the job's choice of format is at fault.
fn refusal(message: String) -> ProblemDetails {
    ProblemDetails::invalid_job(vec![FieldError {
        pointer: "/output/format".into(),
        message,
    }])
}
