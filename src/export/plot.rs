//! A picture of a solved motion as SVG (`image/svg+xml`), drawn like the
//! seed's Fig. 1: an oblique 3D view with axes; the body (each feature point
//! joined to the barycenter) at every key pose and at a few sample poses
//! between; the barycenter path; the path of one feature point; and, for
//! comparison, the plain cubic spline through that point's key positions
//! (natural for an open motion, periodic for a closed one). A legend names
//! each, and the caption gives the energies.
//!
//! The paths are drawn through the result's samples (sorted by time), and
//! the poses between keys are samples too, so the picture shows exactly the
//! motion the result reports. Each key pose is labelled with its time. The
//! body is drawn at each key's own pose; an approximated key's pose is a
//! target the motion passes near, not through, so it is drawn thin in its own
//! colour, the feature point there as a hollow ring, with a dot where the
//! point actually is at that time. Arrowheads on both paths, one per key
//! interval, show the direction of motion.
//!
//! The view keeps the world's proportions (the same scale on all axes) with
//! the world's `z` axis up. Drawing uses plotters' SVG backend without any
//! font: text goes into the SVG as `<text>` elements for the viewer to set,
//! and plotters only estimates its extent for the layout, so no font files
//! or fontconfig are needed on the machine that draws.

use nalgebra::{Quaternion, UnitQuaternion, Vector3};
use plotters::coord::Shift;
use plotters::coord::ranged3d::Cartesian3d;
use plotters::coord::types::RangedCoordf64;
use plotters::prelude::*;

use crate::motion::{Closure, CubicSpline, Obstacle, Pose};
use crate::schema::{FieldError, MotionResult, ProblemDetails, ValidJob};

/// The media type of the picture.
pub const MEDIA_TYPE: &str = "image/svg+xml";

/// The colours of the picture's series (`stroke`/`fill` in the SVG, written
/// `#RRGGBB`), distinct from each other and from the axes' black and grey.
pub mod colors {
    /// The body at the key poses.
    pub const KEY_POSE: [u8; 3] = [0x1B, 0x2A, 0x49];
    /// The body between keys.
    pub const BETWEEN_POSE: [u8; 3] = [0x9A, 0xA5, 0xB8];
    pub const BARYCENTER_PATH: [u8; 3] = [0x1F, 0x77, 0xB4];
    /// The chosen feature point's path, its key positions (filled circles
    /// at interpolated keys, hollow at approximated keys' targets, with a
    /// filled dot where the point passes at that time), and the arrowheads
    /// on its path.
    pub const FEATURE_PATH: [u8; 3] = [0xD6, 0x27, 0x28];
    /// The body at an approximated key's pose: a target the motion passes
    /// near, not through; and the dots of a dense stream's keys.
    pub const KEY_TARGET: [u8; 3] = [0x8C, 0x56, 0x4B];
    /// The cubic spline through the feature point's key positions.
    pub const SPLINE: [u8; 3] = [0x2C, 0xA0, 0x2C];
    /// The obstacles' wireframes.
    pub const OBSTACLE: [u8; 3] = [0x6A, 0x3D, 0x9A];
}

/// The picture is drawn at this many times its size, then declared at its
/// size (the view box keeps the drawing's grid): plotters' SVG backend writes
/// whole numbers only (its coordinates are `i32`), and on this grid a
/// coordinate is a multiple of 1/32 of a pixel, so that curves stay smooth
/// zoomed in 32 times.
const SUPERSAMPLE: u32 = 32;

/// A length in the picture's pixels as drawn.
fn px(pixels: u32) -> u32 {
    pixels * SUPERSAMPLE
}

/// The spline is drawn through this many points per key interval, and
/// through at most `MAX_SPLINE_POINTS` (but at least its knots) in all.
const SPLINE_POINTS_PER_INTERVAL: usize = 48;
const MAX_SPLINE_POINTS: usize = 20_000;

/// The most key poses drawn; a job with more has every n-th drawn.
const MAX_DRAWN_KEYS: usize = 200;

/// With more keys than [`MAX_DRAWN_KEYS`] (a dense stream), the feature
/// point at the approximated keys is drawn as a dot each, the raw stream
/// the motion smooths; beyond this many, every n-th.
const MAX_STREAM_DOTS: usize = 5000;

/// SVG bytes of one dot, counted in vertices.
const VERTICES_PER_DOT: usize = 3;

/// Bytes of SVG per drawn vertex at most: two coordinates with their
/// decimals and separators.
const SVG_BYTES_PER_VERTEX: usize = 40;
/// Bytes of SVG besides the drawn vertices: axes, legend, caption, labels.
const SVG_FRAME_BYTES: usize = 256 * 1024;

/// An upper bound on the length of [`svg`]'s picture of `job`, known before
/// solving: the bodies drawn (at most [`MAX_DRAWN_KEYS`] key poses and,
/// when every key is drawn, the default poses between keys), each a line
/// from the barycenter to every feature point; the two sampled paths; the
/// spline; a label and a marker per drawn key.
pub fn max_bytes(job: &ValidJob) -> usize {
    let problem = job.problem();
    let points = problem.body.feature_points().len();
    let keys = problem.keys.len();
    let drawn_keys = keys.min(MAX_DRAWN_KEYS);
    let intervals = keys;
    let between = if keys <= MAX_DRAWN_KEYS {
        intervals.saturating_mul(PlotOptions::default().poses_between_keys)
    } else {
        0
    };
    let body_vertices = drawn_keys
        .saturating_add(between)
        .saturating_mul(points.saturating_mul(2).saturating_add(1));
    let path_vertices = job.sample_count().saturating_mul(2);
    let spline_vertices = MAX_SPLINE_POINTS + SPLINE_POINTS_PER_INTERVAL + 1;
    let dot_vertices = if keys > MAX_DRAWN_KEYS {
        MAX_STREAM_DOTS * VERTICES_PER_DOT
    } else {
        0
    };
    body_vertices
        .saturating_add(dot_vertices)
        .saturating_add(path_vertices)
        .saturating_add(spline_vertices)
        .saturating_add(drawn_keys.saturating_mul(8))
        .saturating_mul(SVG_BYTES_PER_VERTEX)
        .saturating_add(SVG_FRAME_BYTES)
}
/// The most key poses labelled with their times; beyond, every n-th drawn.
const MAX_KEY_LABELS: usize = 40;

/// What to draw, beyond what the job and its result say.
#[derive(Clone, Debug, PartialEq)]
pub struct PlotOptions {
    /// The feature point whose path and spline are drawn.
    pub feature_point: usize,
    /// How many sample poses to draw in each key interval (fewer where the
    /// interval has fewer samples inside it).
    pub poses_between_keys: usize,
    /// Picture size in pixels, each within 200..=8000.
    pub width: u32,
    pub height: u32,
}

impl Default for PlotOptions {
    fn default() -> Self {
        PlotOptions {
            feature_point: 0,
            poses_between_keys: 2,
            width: 960,
            height: 760,
        }
    }
}

impl PlotOptions {
    /// The defaults, with the job's `output.plot_point`.
    pub fn for_job(job: &ValidJob) -> PlotOptions {
        PlotOptions {
            feature_point: job.plot_point(),
            ..PlotOptions::default()
        }
    }
}

/// The picture of a solved job as an SVG document, with the job's
/// `output.plot_point`; `result` must be what `job.run` returned.
pub fn svg(job: &ValidJob, result: &MotionResult) -> Result<String, ProblemDetails> {
    svg_with(job, result, &PlotOptions::for_job(job))
}

/// [`svg`] with explicit options. Refused (422) when the feature point does
/// not exist or the motion's coordinates are too large to draw.
pub fn svg_with(
    job: &ValidJob,
    result: &MotionResult,
    options: &PlotOptions,
) -> Result<String, ProblemDetails> {
    let scene = Scene::new(job, result, options)?;
    let view = View::fit(&scene.all_points()).ok_or_else(|| {
        refusal(
            "",
            "the motion's coordinates are too large to draw: choose units nearer the job's own \
             sizes"
                .into(),
        )
    })?;
    let width = options.width.clamp(200, 8000);
    let height = options.height.clamp(200, 8000);
    let mut out = String::new();
    {
        let root = SVGBackend::with_string(&mut out, (px(width), px(height))).into_drawing_area();
        draw(&root, &scene, &view, job, result).map_err(|error| {
            ProblemDetails::internal(format!("could not draw the motion: {error}"))
        })?;
        root.present().map_err(|error| {
            ProblemDetails::internal(format!("could not draw the motion: {error}"))
        })?;
    }
    // Declare the picture at its size; the view box keeps the drawing's grid.
    let drawn = format!("<svg width=\"{}\" height=\"{}\" ", px(width), px(height));
    let declared = format!("<svg width=\"{width}\" height=\"{height}\" ");
    Ok(match out.strip_prefix(&drawn) {
        Some(rest) => declared + rest,
        None => out,
    })
}

/// Everything drawn, in world coordinates.
struct Scene {
    feature_point: usize,
    /// The body's wireframe at each key pose drawn.
    key_bodies: Vec<Vec<Vector3<f64>>>,
    /// Each drawn key's time.
    key_times: Vec<f64>,
    /// Where the feature point passes at each drawn key's time, for an
    /// approximated key (its pose is a target); `None` for an interpolated
    /// key (the motion goes through it) or beyond the samples.
    key_passes: Vec<Option<Vector3<f64>>>,
    /// Whether each drawn key is approximated.
    key_approximated: Vec<bool>,
    /// Every how many keys a key pose is drawn (1: all).
    key_stride: usize,
    /// With a key stride above 1, the feature point at (up to
    /// [`MAX_STREAM_DOTS`] of) the approximated keys: the raw stream.
    stream_dots: Vec<Vector3<f64>>,
    /// The body's wireframe at the poses between keys.
    between_bodies: Vec<Vec<Vector3<f64>>>,
    barycenter_path: Vec<Vector3<f64>>,
    feature_path: Vec<Vector3<f64>>,
    /// The feature point at each key drawn.
    key_positions: Vec<Vector3<f64>>,
    spline: Vec<Vector3<f64>>,
    /// Indices `i` into the paths where an arrowhead shows the direction of
    /// motion, from point `i` towards point `i + 1`: one per drawn interval.
    direction_marks: Vec<usize>,
    closed: bool,
    /// Each obstacle's wireframe, as polylines.
    obstacles: Vec<Vec<Vec<Vector3<f64>>>>,
}

/// One sample of the motion, as the picture reads it.
struct Moment {
    time: f64,
    pose: Pose,
    velocity: Vector3<f64>,
    angular_velocity: Vector3<f64>,
}

impl Moment {
    /// Where body point `x0` is and how fast it moves (origin's velocity plus
    /// the world angular velocity crossed with the point's offset).
    fn point(&self, x0: &Vector3<f64>) -> (Vector3<f64>, Vector3<f64>) {
        let offset = self.pose.rotation * x0;
        (
            offset + self.pose.translation,
            self.velocity + self.angular_velocity.cross(&offset),
        )
    }
}

impl Scene {
    fn new(
        job: &ValidJob,
        result: &MotionResult,
        options: &PlotOptions,
    ) -> Result<Scene, ProblemDetails> {
        let problem = job.problem();
        let body = &problem.body;
        let points: Vec<Vector3<f64>> = body.feature_points().iter().map(|(p, _)| *p).collect();
        let Some(&feature) = points.get(options.feature_point) else {
            return Err(refusal(
                "/output/plot_point",
                format!(
                    "the body has {} feature points (numbered from 0), so there is no point {}",
                    points.len(),
                    options.feature_point
                ),
            ));
        };
        let barycenter = body.barycenter();
        let wireframe = |pose: &Pose| -> Vec<Vector3<f64>> {
            let center = pose.apply(&barycenter);
            points
                .iter()
                .flat_map(|p| [center, pose.apply(p)])
                .collect()
        };

        // Samples in time order, each time once.
        let mut samples: Vec<Moment> = result
            .samples
            .iter()
            .map(|s| {
                let r = s.rotation;
                let rotation = UnitQuaternion::new_normalize(Quaternion::new(r.w, r.x, r.y, r.z));
                Moment {
                    time: s.time,
                    pose: Pose::new(rotation, Vector3::from(s.translation)),
                    velocity: Vector3::from(s.velocity),
                    angular_velocity: Vector3::from(s.angular_velocity),
                }
            })
            .collect();
        samples.sort_by(|a, b| a.time.total_cmp(&b.time));
        samples.dedup_by(|a, b| a.time == b.time);

        let keys = &problem.keys;
        let mut intervals: Vec<(f64, f64)> =
            keys.windows(2).map(|w| (w[0].time, w[1].time)).collect();
        let period = match problem.closure {
            Closure::Closed { period } => Some(period),
            Closure::Open => None,
        };
        if let (Some(period), Some(first), Some(last)) = (period, keys.first(), keys.last()) {
            intervals.push((last.time, first.time + period));
        }
        // Beyond a few hundred keys the bodies would hide each other and make
        // the picture huge: then every stride-th key's body, none between.
        let key_stride = keys.len().div_ceil(MAX_DRAWN_KEYS).max(1);
        let between_bodies = if key_stride == 1 {
            intervals
                .iter()
                .flat_map(|&(start, end)| {
                    poses_between(&samples, start, end, options.poses_between_keys)
                })
                .map(|pose| wireframe(&pose))
                .collect()
        } else {
            Vec::new()
        };

        let key_times: Vec<f64> = keys.iter().map(|k| k.time).collect();
        let key_positions: Vec<Vector3<f64>> =
            keys.iter().map(|k| k.pose.apply(&feature)).collect();
        let spline = match period {
            Some(period) => CubicSpline::periodic(key_times, key_positions.as_slice(), period),
            None => CubicSpline::natural(key_times, key_positions.as_slice()),
        }
        .map_err(|error| {
            ProblemDetails::internal(format!("no spline through the key positions: {error}"))
        })?;
        let per_interval =
            (MAX_SPLINE_POINTS / intervals.len().max(1)).clamp(1, SPLINE_POINTS_PER_INTERVAL);
        let spline_points = intervals
            .iter()
            .flat_map(|&(start, end)| {
                (0..per_interval)
                    .map(move |i| start + (end - start) * (i as f64 / per_interval as f64))
            })
            .chain(intervals.last().map(|&(_, end)| end))
            .map(|t| spline.value(t))
            .collect();

        let stream_dots = if key_stride > 1 {
            let approximated = || keys.iter().filter(|k| k.weight.is_some());
            let dot_stride = approximated().count().div_ceil(MAX_STREAM_DOTS).max(1);
            approximated()
                .step_by(dot_stride)
                .map(|k| k.pose.apply(&feature))
                .collect()
        } else {
            Vec::new()
        };
        let drawn_keys = || keys.iter().step_by(key_stride);
        let direction_marks = intervals
            .iter()
            .step_by(key_stride)
            .filter_map(|&(start, end)| direction_mark(&samples, start, end))
            .collect();

        Ok(Scene {
            feature_point: options.feature_point,
            key_bodies: drawn_keys().map(|k| wireframe(&k.pose)).collect(),
            key_times: drawn_keys().map(|k| k.time).collect(),
            key_passes: drawn_keys()
                .map(|k| {
                    k.weight
                        .and_then(|_| passes_at(&samples, k.time, period, &feature))
                })
                .collect(),
            key_approximated: drawn_keys().map(|k| k.weight.is_some()).collect(),
            key_stride,
            stream_dots,
            between_bodies,
            barycenter_path: samples.iter().map(|m| m.pose.apply(&barycenter)).collect(),
            feature_path: samples.iter().map(|m| m.pose.apply(&feature)).collect(),
            key_positions: key_positions.into_iter().step_by(key_stride).collect(),
            spline: spline_points,
            direction_marks,
            closed: period.is_some(),
            obstacles: problem
                .obstacles
                .shapes
                .iter()
                .map(|o| obstacle_wireframe(o, &samples))
                .collect(),
        })
    }

    fn all_points(&self) -> Vec<Vector3<f64>> {
        self.key_bodies
            .iter()
            .chain(&self.between_bodies)
            .flatten()
            .chain(&self.barycenter_path)
            .chain(&self.feature_path)
            .chain(&self.key_positions)
            .chain(&self.stream_dots)
            .chain(self.key_passes.iter().flatten())
            .chain(&self.spline)
            .chain(self.obstacles.iter().flatten().flatten())
            .copied()
            .collect()
    }
}

/// Segments of a drawn circle.
const CIRCLE_SEGMENTS: usize = 48;

/// An obstacle as polylines: a sphere's three great circles, a box's twelve
/// edges, a half-space's boundary as a square as wide as the motion's
/// origin path, around the point nearest its middle, with a tick along the
/// normal.
fn obstacle_wireframe(obstacle: &Obstacle, samples: &[Moment]) -> Vec<Vec<Vector3<f64>>> {
    match obstacle {
        Obstacle::Sphere { center, radius } => (0..3)
            .map(|axis| {
                let (u, v) = (
                    Vector3::ith((axis + 1) % 3, 1.0),
                    Vector3::ith((axis + 2) % 3, 1.0),
                );
                (0..=CIRCLE_SEGMENTS)
                    .map(|i| {
                        let a = std::f64::consts::TAU * i as f64 / CIRCLE_SEGMENTS as f64;
                        center + (u * a.cos() + v * a.sin()) * *radius
                    })
                    .collect()
            })
            .collect(),
        Obstacle::Box {
            center,
            half_extents,
            rotation,
        } => {
            let corner = |x: f64, y: f64, z: f64| {
                center + rotation * Vector3::new(x, y, z).component_mul(half_extents)
            };
            let face = |z: f64| {
                vec![
                    corner(-1.0, -1.0, z),
                    corner(1.0, -1.0, z),
                    corner(1.0, 1.0, z),
                    corner(-1.0, 1.0, z),
                    corner(-1.0, -1.0, z),
                ]
            };
            let mut lines = vec![face(-1.0), face(1.0)];
            for (x, y) in [(-1.0, -1.0), (1.0, -1.0), (1.0, 1.0), (-1.0, 1.0)] {
                lines.push(vec![corner(x, y, -1.0), corner(x, y, 1.0)]);
            }
            lines
        }
        Obstacle::HalfSpace { point, normal } => {
            let n = normal.normalize();
            let origins: Vec<Vector3<f64>> = samples.iter().map(|m| m.pose.translation).collect();
            let middle = origins.iter().sum::<Vector3<f64>>() / origins.len().max(1) as f64;
            let size = origins
                .iter()
                .map(|p| (p - middle).norm())
                .fold(1e-3, f64::max);
            let foot = middle - n * (middle - point).dot(&n);
            // Two directions in the plane.
            let helper = if n.x.abs() < 0.9 {
                Vector3::x()
            } else {
                Vector3::y()
            };
            let u = n.cross(&helper).normalize() * size;
            let v = n.cross(&u);
            vec![
                vec![
                    foot - u - v,
                    foot + u - v,
                    foot + u + v,
                    foot - u + v,
                    foot - u - v,
                ],
                vec![foot, foot + n * (0.2 * size)],
            ]
        }
    }
}

/// Up to `count` sample poses strictly inside `(start, end)`, those nearest
/// to the times that divide the interval evenly; `samples` sorted by time.
fn poses_between(samples: &[Moment], start: f64, end: f64, count: usize) -> Vec<Pose> {
    let first = samples.partition_point(|m| m.time <= start);
    let last = samples.partition_point(|m| m.time < end);
    let inside = &samples[first..last.max(first)];
    let count = count.min(inside.len());
    let mut chosen: Vec<usize> = (1..=count)
        .map(|j| {
            nearest(
                inside,
                start + (end - start) * (j as f64 / (count + 1) as f64),
            )
        })
        .collect();
    chosen.dedup();
    chosen.into_iter().map(|i| inside[i].pose).collect()
}

/// The index of the sample nearest to `time` (the earlier on a tie);
/// `samples` sorted by time and not empty.
fn nearest(samples: &[Moment], time: f64) -> usize {
    let after = samples.partition_point(|m| m.time < time);
    match (after.checked_sub(1), samples.get(after)) {
        (Some(before), Some(next)) if time - samples[before].time <= next.time - time => before,
        (Some(before), None) => before,
        _ => after,
    }
}

/// Where an arrowhead marks the direction of motion in `(start, end)`: the
/// sample nearest the middle that has a next sample inside the interval.
fn direction_mark(samples: &[Moment], start: f64, end: f64) -> Option<usize> {
    if samples.is_empty() {
        return None;
    }
    let i = nearest(samples, start / 2.0 + end / 2.0);
    let next = samples.get(i + 1)?;
    (samples[i].time >= start && next.time <= end).then_some(i)
}

/// Where body point `x0` is at `time`, between the samples around it: the
/// cubic Hermite curve through their positions and velocities (exact at a
/// sample, and off by O(h^4) between samples h apart, far below a pixel).
/// A closed motion's times are taken modulo its period. `None` beyond the
/// samples.
fn passes_at(
    samples: &[Moment],
    time: f64,
    period: Option<f64>,
    x0: &Vector3<f64>,
) -> Option<Vector3<f64>> {
    let (first, last) = (samples.first()?, samples.last()?);
    let time = match period {
        Some(period) if time < first.time => time + period,
        Some(period) if time > last.time => time - period,
        _ => time,
    };
    let after = samples.partition_point(|m| m.time < time);
    let next = samples.get(after)?;
    if next.time == time {
        return Some(next.point(x0).0);
    }
    let previous = &samples[after.checked_sub(1)?];
    let h = next.time - previous.time;
    let s = (time - previous.time) / h;
    let ((p0, v0), (p1, v1)) = (previous.point(x0), next.point(x0));
    let (s2, s3) = (s * s, s * s * s);
    Some(
        p0 * (2.0 * s3 - 3.0 * s2 + 1.0)
            + v0 * (h * (s3 - 2.0 * s2 + s))
            + p1 * (3.0 * s2 - 2.0 * s3)
            + v1 * (h * (s3 - s2)),
    )
}

/// From world coordinates to the plot's: world `z` is up (plotters' `y`),
/// world `y` goes into the picture (plotters' `-z`, which keeps the frame
/// right-handed), and all three are shifted and scaled by a power of ten so
/// that plotters only ever sees numbers of order one.
struct View {
    /// A round world point near the scene's center.
    origin: Vector3<f64>,
    /// A power of ten: one plot unit in world units.
    unit: f64,
    /// Plot-coordinate ranges, all of the same length.
    ranges: [(f64, f64); 3],
}

impl View {
    fn fit(points: &[Vector3<f64>]) -> Option<View> {
        let mut low = Vector3::repeat(f64::INFINITY);
        let mut high = Vector3::repeat(f64::NEG_INFINITY);
        for p in points {
            if !p.iter().all(|c| c.is_finite()) {
                return None;
            }
            low = low.inf(p);
            high = high.sup(p);
        }
        if !low.iter().all(|c| c.is_finite()) {
            return None;
        }
        // Halves first, so that neither sum nor difference overflows.
        let center = low / 2.0 + high / 2.0;
        let half = (high / 2.0 - low / 2.0).max() * 1.08;
        if !(half.is_finite() && center.iter().all(|c| c.is_finite())) {
            return None;
        }
        let half = if half.is_normal() {
            half
        } else {
            // A single point: any size shows it.
            center.amax().max(1.0) * 0.1
        };
        let unit = 10f64.powf(half.log10().floor());
        let unit = if unit.is_normal() { unit } else { half };
        let origin = center.map(|c| {
            let rounded = (c / unit).round() * unit;
            if (c / unit).abs() < 1e15 && rounded.is_finite() {
                rounded
            } else {
                c
            }
        });
        let plot_center = (center - origin) / unit;
        let half = half / unit;
        // Plot axes: x = world x, y = world z, z = -(world y).
        let axes = [plot_center.x, plot_center.z, -plot_center.y];
        Some(View {
            origin,
            unit,
            ranges: axes.map(|c| (c - half, c + half)),
        })
    }

    fn project(&self, p: &Vector3<f64>) -> (f64, f64, f64) {
        let u = (p - self.origin) / self.unit;
        (u.x, u.z, -u.y)
    }

    /// The world value at `plot_value` on plot axis `axis` (plotters' x, y
    /// or z: world x, z or y).
    fn label(&self, axis: usize, plot_value: f64) -> String {
        let world = match axis {
            0 => self.origin.x + plot_value * self.unit,
            1 => self.origin.z + plot_value * self.unit,
            _ => self.origin.y - plot_value * self.unit,
        };
        let world = if world.abs() < self.unit * 1e-9 {
            0.0
        } else {
            world
        };
        let decimals = (1.0 - self.unit.log10()).clamp(0.0, 12.0) as usize;
        if world != 0.0 && (world.abs() >= 1e6 || self.unit < 1e-4) {
            format!("{world:.2e}")
        } else {
            trim_zeros(format!("{world:.decimals$}"))
        }
    }
}

fn rgb(c: [u8; 3]) -> RGBColor {
    RGBColor(c[0], c[1], c[2])
}

/// plotters' 3D chart on the picture's SVG.
type Chart<'a, 'b> =
    ChartContext<'a, SVGBackend<'b>, Cartesian3d<RangedCoordf64, RangedCoordf64, RangedCoordf64>>;

type Drawn = Result<(), DrawingAreaErrorKind<std::io::Error>>;

/// The whole picture: caption, axes, the motion's series, legend and footer.
fn draw(
    root: &DrawingArea<SVGBackend<'_>, Shift>,
    scene: &Scene,
    view: &View,
    job: &ValidJob,
    result: &MotionResult,
) -> Drawn {
    root.fill(&WHITE)?;
    let (x, y, z) = (view.ranges[0], view.ranges[1], view.ranges[2]);
    let mut chart = ChartBuilder::on(root)
        .caption(caption(job, result), ("sans-serif", px(20)))
        .margin(px(16))
        .build_cartesian_3d(x.0..x.1, y.0..y.1, z.0..z.1)?;
    chart.with_projection(|mut projection| {
        projection.yaw = 0.65;
        projection.pitch = 0.35;
        projection.scale = 0.8;
        projection.into_matrix()
    });
    draw_axes(&mut chart, view)?;
    draw_obstacles(&mut chart, scene, view)?;
    draw_bodies_between_keys(&mut chart, scene, view)?;
    draw_spline(&mut chart, scene, view)?;
    draw_stream(&mut chart, scene, view)?;
    draw_paths(&mut chart, scene, view)?;
    draw_key_poses(&mut chart, scene, view)?;
    draw_key_positions(&mut chart, scene, view)?;
    draw_key_labels(&mut chart, scene, view)?;
    draw_direction_of_motion(root, &chart, scene, view)?;
    draw_legend(&mut chart)?;
    let (_, height) = root.dim_in_pixel();
    root.draw(&Text::new(
        footer(scene, job.problem().keys.len()),
        (px(16) as i32, height as i32 - px(24) as i32),
        ("sans-serif", px(13)).into_font().color(&BLACK.mix(0.7)),
    ))?;
    Ok(())
}

/// The energies, and the objective named by its weighted terms.
fn caption(job: &ValidJob, result: &MotionResult) -> String {
    let energy = &result.energy;
    let weights = job.problem().energy;
    let term = |weight: f64, name: &str| {
        if weight == 1.0 {
            name.to_string()
        } else {
            format!("{} {name}", number(weight))
        }
    };
    let objective_name = match (weights.e2 > 0.0, weights.e1 > 0.0) {
        (true, true) => format!("{} + {}", term(weights.e2, "E2"), term(weights.e1, "E1")),
        (true, false) => term(weights.e2, "E2"),
        _ => term(weights.e1, "E1"),
    };
    let mut caption = format!(
        "E1 = {}, E2 = {}, objective ({objective_name}{}) = {}",
        number(energy.e1),
        number(energy.e2),
        if energy.fit > 0.0 { " + fit" } else { "" },
        number(energy.objective),
    );
    if energy.fit > 0.0 {
        caption.push_str(&format!(", fit = {}", number(energy.fit)));
    }
    caption
}

/// What kind of motion it is and which bodies are drawn.
fn footer(scene: &Scene, keys: usize) -> String {
    let kind = if scene.closed { "Closed" } else { "Open" };
    if scene.key_stride == 1 {
        format!(
            "{kind} motion through {keys} key poses; the body at each key (dark) and between keys \
             (light); arrows point the way it moves"
        )
    } else {
        format!(
            "{kind} motion through {keys} key poses; the body at one key pose in {}; arrows point \
             the way it moves",
            scene.key_stride,
        )
    }
}

/// The axes with ticks in world units, and their names beside the middle of
/// each axis, outside the box.
fn draw_axes(chart: &mut Chart<'_, '_>, view: &View) -> Drawn {
    let x_labels = |v: &f64| view.label(0, *v);
    let y_labels = |v: &f64| view.label(1, *v);
    let z_labels = |v: &f64| view.label(2, *v);
    chart
        .configure_axes()
        .x_labels(5)
        .y_labels(5)
        .z_labels(5)
        .max_light_lines(1)
        .label_style(("sans-serif", px(12)))
        .x_formatter(&x_labels)
        .y_formatter(&y_labels)
        .z_formatter(&z_labels)
        .draw()?;

    let (x, y, z) = (view.ranges[0], view.ranges[1], view.ranges[2]);
    let name_style = TextStyle::from(("sans-serif", px(16)).into_font()).color(&BLACK);
    let middle = |r: (f64, f64)| r.0 / 2.0 + r.1 / 2.0;
    let outside = |r: (f64, f64), by: f64| r.1 + (r.1 - r.0) * by;
    let below = |r: (f64, f64), by: f64| r.0 - (r.1 - r.0) * by;
    for (name, at) in [
        ("x", (middle(x), y.0, outside(z, 0.22))),
        ("y", (outside(x, 0.22), y.0, middle(z))),
        ("z", (below(x, 0.2), middle(y), z.1)),
    ] {
        chart.draw_series(std::iter::once(Text::new(name, at, name_style.clone())))?;
    }
    Ok(())
}

fn project(view: &View, points: &[Vector3<f64>]) -> Vec<(f64, f64, f64)> {
    points.iter().map(|p| view.project(p)).collect()
}

/// A legend entry's sample: a short line.
fn legend_line(color: RGBColor, width: u32) -> impl Fn((i32, i32)) -> PathElement<(i32, i32)> {
    move |(x, y): (i32, i32)| {
        PathElement::new(
            vec![(x, y), (x + px(24) as i32, y)],
            color.stroke_width(px(width)),
        )
    }
}

/// The body at the sample poses between keys, light and thin.
fn draw_bodies_between_keys(chart: &mut Chart<'_, '_>, scene: &Scene, view: &View) -> Drawn {
    let between = rgb(colors::BETWEEN_POSE);
    for (i, body) in scene.between_bodies.iter().enumerate() {
        let series = chart.draw_series(LineSeries::new(
            project(view, body),
            between.stroke_width(px(1)),
        ))?;
        if i == 0 {
            series
                .label("body between keys (sample poses)")
                .legend(legend_line(between, 1));
        }
    }
    Ok(())
}

/// The raw stream: a small dot at the feature point of each approximated key.
fn draw_stream(chart: &mut Chart<'_, '_>, scene: &Scene, view: &View) -> Drawn {
    let dots = project(view, &scene.stream_dots);
    let style = ShapeStyle::from(rgb(colors::KEY_TARGET)).filled();
    let name = format!("point {} at the stream's keys", scene.feature_point);
    draw_marks(chart, dots, px(1), style, name)
}

/// The plain cubic spline through the feature point's key positions.
fn draw_spline(chart: &mut Chart<'_, '_>, scene: &Scene, view: &View) -> Drawn {
    let color = rgb(colors::SPLINE);
    let name = format!(
        "{} cubic spline through point {}'s key positions",
        if scene.closed { "periodic" } else { "natural" },
        scene.feature_point
    );
    draw_curve(chart, view, &scene.spline, color, name)
}

/// A named curve through `points`, two pixels wide.
fn draw_curve(
    chart: &mut Chart<'_, '_>,
    view: &View,
    points: &[Vector3<f64>],
    color: RGBColor,
    name: String,
) -> Drawn {
    chart
        .draw_series(LineSeries::new(
            project(view, points),
            color.stroke_width(px(2)),
        ))?
        .label(name)
        .legend(legend_line(color, 2));
    Ok(())
}

/// The obstacles' wireframes, one legend entry for all.
fn draw_obstacles(chart: &mut Chart<'_, '_>, scene: &Scene, view: &View) -> Drawn {
    let color = rgb(colors::OBSTACLE);
    for (i, lines) in scene.obstacles.iter().enumerate() {
        for (j, line) in lines.iter().enumerate() {
            let series = chart.draw_series(LineSeries::new(
                project(view, line),
                color.stroke_width(px(1)),
            ))?;
            if i == 0 && j == 0 {
                series
                    .label(format!("obstacles ({})", scene.obstacles.len()))
                    .legend(legend_line(color, 1));
            }
        }
    }
    Ok(())
}

/// The barycenter's and the feature point's paths through the samples.
fn draw_paths(chart: &mut Chart<'_, '_>, scene: &Scene, view: &View) -> Drawn {
    for (path, color, name) in [
        (
            &scene.barycenter_path,
            colors::BARYCENTER_PATH,
            "barycenter path".to_string(),
        ),
        (
            &scene.feature_path,
            colors::FEATURE_PATH,
            format!("path of feature point {}", scene.feature_point),
        ),
    ] {
        if !path.is_empty() {
            draw_curve(chart, view, path, rgb(color), name)?;
        }
    }
    Ok(())
}

/// The body at the key poses: dark at interpolated keys, which the motion
/// goes through; in the target colour, thin, at approximated keys, which it
/// only passes near.
fn draw_key_poses(chart: &mut Chart<'_, '_>, scene: &Scene, view: &View) -> Drawn {
    let mut named = [false; 2];
    for (body, &approximated) in scene.key_bodies.iter().zip(&scene.key_approximated) {
        let (color, width, name) = if approximated {
            (
                rgb(colors::KEY_TARGET),
                1,
                "approximated key poses (targets)",
            )
        } else {
            (rgb(colors::KEY_POSE), 2, "body at the key poses")
        };
        let series = chart.draw_series(LineSeries::new(
            project(view, body),
            color.stroke_width(px(width)),
        ))?;
        if !std::mem::replace(&mut named[usize::from(approximated)], true) {
            series.label(name).legend(legend_line(color, width));
        }
    }
    Ok(())
}

/// The feature point at each key: a filled circle where the motion goes
/// through it, a hollow ring (a target) at an approximated key with a small
/// filled dot where the point actually is at that time.
fn draw_key_positions(chart: &mut Chart<'_, '_>, scene: &Scene, view: &View) -> Drawn {
    let color = rgb(colors::FEATURE_PATH);
    let point = scene.feature_point;
    let at = |approximated: bool| {
        scene
            .key_positions
            .iter()
            .zip(&scene.key_approximated)
            .filter(move |(_, a)| **a == approximated)
            .map(|(p, _)| view.project(p))
    };
    let filled = ShapeStyle::from(color).filled();
    draw_marks(
        chart,
        at(false).collect(),
        px(4),
        filled,
        format!("point {point} at the keys"),
    )?;
    let targets: Vec<_> = at(true).collect();
    if !targets.is_empty() {
        let ring = color.stroke_width(px(2));
        let name = format!("point {point} at approximated keys (targets)");
        draw_marks(chart, targets, px(5), ring, name)?;
        let passes = scene
            .key_passes
            .iter()
            .flatten()
            .map(|p| view.project(p))
            .collect();
        let name = format!("where point {point} passes at those keys' times");
        draw_marks(chart, passes, px(2), filled, name)?;
    }
    Ok(())
}

/// Circles of `radius` at `points` (plot coordinates), named in the legend;
/// nothing, not even a legend entry, when there are none.
fn draw_marks(
    chart: &mut Chart<'_, '_>,
    points: Vec<(f64, f64, f64)>,
    radius: u32,
    style: ShapeStyle,
    name: String,
) -> Drawn {
    if points.is_empty() {
        return Ok(());
    }
    chart
        .draw_series(points.into_iter().map(|p| Circle::new(p, radius, style)))?
        .label(name)
        .legend(move |(x, y)| Circle::new((x + px(12) as i32, y), radius, style));
    Ok(())
}

/// Each drawn key's time beside its feature point position (at most
/// [`MAX_KEY_LABELS`] labels, evenly chosen).
fn draw_key_labels(chart: &mut Chart<'_, '_>, scene: &Scene, view: &View) -> Drawn {
    let stride = scene.key_times.len().div_ceil(MAX_KEY_LABELS).max(1);
    let color = rgb(colors::KEY_POSE);
    let style = TextStyle::from(("sans-serif", px(12)).into_font()).color(&color);
    let offset = (px(7) as i32, -(px(14) as i32));
    chart.draw_series(
        scene
            .key_times
            .iter()
            .zip(&scene.key_positions)
            .step_by(stride)
            .map(|(time, position)| {
                EmptyElement::at(view.project(position))
                    + Text::new(format!("t = {}", number(*time)), offset, style.clone())
            }),
    )?;
    Ok(())
}

/// Arrowheads on the barycenter's and the feature point's paths, one per
/// drawn key interval, pointing the way the body moves: from the projected
/// sample towards the next one. Drawn on `root` in its own pixels, since an
/// arrowhead's shape belongs to the picture plane, not to the 3D scene.
fn draw_direction_of_motion(
    root: &DrawingArea<SVGBackend<'_>, Shift>,
    chart: &Chart<'_, '_>,
    scene: &Scene,
    view: &View,
) -> Drawn {
    let area = chart.plotting_area();
    for (path, color) in [
        (&scene.barycenter_path, colors::BARYCENTER_PATH),
        (&scene.feature_path, colors::FEATURE_PATH),
    ] {
        for &i in &scene.direction_marks {
            let (Some(at), Some(next)) = (path.get(i), path.get(i + 1)) else {
                continue;
            };
            let (x0, y0) = area.map_coordinate(&view.project(at));
            let (x1, y1) = area.map_coordinate(&view.project(next));
            let (dx, dy) = (f64::from(x1 - x0), f64::from(y1 - y0));
            let length = dx.hypot(dy);
            if length < 1.0 {
                continue;
            }
            let (ux, uy) = (dx / length, dy / length);
            let (long, wide) = (f64::from(px(11)), f64::from(px(4)));
            let tip = (
                f64::from(x0) + ux * long / 2.0,
                f64::from(y0) + uy * long / 2.0,
            );
            let corner = |side: f64| {
                (
                    (tip.0 - ux * long - uy * wide * side).round() as i32,
                    (tip.1 - uy * long + ux * wide * side).round() as i32,
                )
            };
            let head = vec![
                (tip.0.round() as i32, tip.1.round() as i32),
                corner(1.0),
                corner(-1.0),
            ];
            root.draw(&Polygon::new(head, rgb(color).filled()))?;
        }
    }
    Ok(())
}

fn draw_legend<'b>(chart: &mut Chart<'b, 'b>) -> Drawn {
    chart
        .configure_series_labels()
        .position(SeriesLabelPosition::UpperLeft)
        .label_font(("sans-serif", px(13)))
        .legend_area_size(px(30))
        .margin(px(8))
        .background_style(WHITE.mix(0.85))
        .border_style(BLACK.mix(0.4))
        .draw()
}

/// A number as the caption shows it: five significant digits.
pub fn number(value: f64) -> String {
    if value == 0.0 || !value.is_finite() {
        return format!("{value}");
    }
    let exponent = value.abs().log10().floor();
    if (-3.0..6.0).contains(&exponent) {
        let decimals = (4.0 - exponent).max(0.0) as usize;
        trim_zeros(format!("{value:.decimals$}"))
    } else {
        format!("{value:.4e}")
    }
}

/// `1.5000` -> `1.5`, `2.000` -> `2`, `-0.0` -> `0`; integers keep their digits.
fn trim_zeros(text: String) -> String {
    let trimmed = if text.contains('.') {
        text.trim_end_matches('0').trim_end_matches('.')
    } else {
        &text
    };
    if trimmed == "-0" {
        "0".into()
    } else {
        trimmed.into()
    }
}

fn refusal(pointer: &str, message: String) -> ProblemDetails {
    ProblemDetails::invalid_job(vec![FieldError {
        pointer: pointer.into(),
        message,
    }])
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A body turning about z at angular speed 1 while its origin moves along
    /// x at speed 2, sampled every `h`.
    fn turning(h: f64, count: usize) -> Vec<Moment> {
        (0..count)
            .map(|i| {
                let time = i as f64 * h;
                Moment {
                    time,
                    pose: Pose::new(
                        UnitQuaternion::from_axis_angle(&Vector3::z_axis(), time),
                        Vector3::new(2.0 * time, 0.0, 0.0),
                    ),
                    velocity: Vector3::new(2.0, 0.0, 0.0),
                    angular_velocity: Vector3::new(0.0, 0.0, 1.0),
                }
            })
            .collect()
    }

    #[test]
    fn where_a_point_passes_between_samples_follows_the_motion_to_fourth_order() {
        let x0 = Vector3::new(1.0, 0.0, 0.5);
        let exact = |t: f64| Vector3::new(2.0 * t + t.cos(), t.sin(), 0.5);
        let error = |h: f64| {
            let samples = turning(h, 4);
            let t = 1.3 * h;
            (passes_at(&samples, t, None, &x0).expect("inside") - exact(t)).norm()
        };
        let (coarse, fine) = (error(0.2), error(0.1));
        assert!(coarse < 1e-4, "{coarse}");
        // Halving the spacing divides a fourth-order error by about 16.
        assert!(coarse / fine > 12.0, "{coarse} / {fine}");
        let samples = turning(0.2, 4);
        assert_eq!(
            passes_at(&samples, 0.4, None, &x0),
            Some(samples[2].point(&x0).0),
            "exact at a sample"
        );
        assert_eq!(
            passes_at(&samples, 0.7, None, &x0),
            None,
            "beyond the samples"
        );
        // A closed motion's time one period later is the same moment.
        assert!(passes_at(&samples, 0.3 + 10.0, Some(10.0), &x0).is_some());
    }
}
