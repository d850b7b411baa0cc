//! CUBICSPLINE keys (glTF 2.0, Appendix C): which frames to keep so that the
//! Hermite curves through them, with the motion's own derivatives as
//! tangents, stay within a tolerance of every frame.
//!
//! Between keys `k` and `k + 1`, `td = t_{k+1} - t_k` and `s = (t - t_k) / td`,
//! an engine evaluates
//!
//! ```text
//! p(s) = (2s^3 - 3s^2 + 1) v_k + (s^3 - 2s^2 + s) td b_k
//!      + (-2s^3 + 3s^2) v_{k+1} + (s^3 - s^2) td a_{k+1}
//! ```
//!
//! with `v` the key values and `b`, `a` the out- and in-tangents, and
//! normalizes `p` for a rotation. The tangents are derivatives per second
//! (the engine multiplies them by `td`), so the motion's velocity and its
//! quaternion's derivative are both tangents of a key, in and out alike.

use nalgebra::{SVector, Vector4};

use super::Frame;

/// glTF stores every number in single precision; the thinning judges the
/// curves an engine will evaluate, from the stored numbers.
fn stored<const D: usize>(v: &SVector<f64, D>) -> SVector<f64, D> {
    v.map(|x| f64::from(x as f32))
}

/// The Hermite curve from `(p0, m0)` to `(p1, m1)` at `s` in `[0, 1]`, with
/// the tangents already multiplied by the key interval.
fn hermite<const D: usize>(
    p0: &SVector<f64, D>,
    m0: &SVector<f64, D>,
    p1: &SVector<f64, D>,
    m1: &SVector<f64, D>,
    s: f64,
) -> SVector<f64, D> {
    let s2 = s * s;
    let s3 = s2 * s;
    p0 * (2.0 * s3 - 3.0 * s2 + 1.0)
        + m0 * (s3 - 2.0 * s2 + s)
        + p1 * (-2.0 * s3 + 3.0 * s2)
        + m1 * (s3 - s2)
}

/// The angle (radians) between the rotations of unit quaternions `a` and `b`:
/// `2 atan2(|a - (a.b) b|, |a.b|)`, accurate for small angles too.
fn angle_between(a: &Vector4<f64>, b: &Vector4<f64>) -> f64 {
    let dot = a.dot(b);
    2.0 * (a - b * dot).norm().atan2(dot.abs())
}

/// Whether the curves from key `first` to key `last` (indices into
/// `frames`) keep within `tolerance` of every frame between them, in
/// translation (length units) and in rotation angle (radians, after the
/// engine's normalization). Keys themselves are exact up to single
/// precision. Keys in opposite hemispheres are refused: glTF wants
/// consecutive rotation keys in one.
fn fits(frames: &[Frame], first: usize, last: usize, tolerance: f64) -> bool {
    let (a, b) = (&frames[first], &frames[last]);
    let (qa, qb) = (stored(&a.rotation.coords), stored(&b.rotation.coords));
    if qa.dot(&qb) < 0.0 {
        return false;
    }
    let t0 = f64::from(a.time as f32);
    let td = f64::from(b.time as f32) - t0;
    let (pa, pb) = (stored(&a.translation), stored(&b.translation));
    let (va, vb) = (stored(&a.velocity) * td, stored(&b.velocity) * td);
    let (da, db) = (
        stored(&a.rotation_rate.coords) * td,
        stored(&b.rotation_rate.coords) * td,
    );
    frames[first + 1..last].iter().all(|frame| {
        let s = (frame.time - t0) / td;
        let translation = hermite(&pa, &va, &pb, &vb, s);
        let rotation = hermite(&qa, &da, &qb, &db, s);
        let norm = rotation.norm();
        norm > 0.0
            && (translation - frame.translation).norm() <= tolerance
            && angle_between(&(rotation / norm), &frame.rotation.coords) <= tolerance
    })
}

/// The frames to keep as keys (indices, increasing, the first and the last
/// always among them), chosen greedily: from each key, the next is as far on
/// as the curves still fit. The reach is found by doubling the step, then
/// halving between the last fit and the first miss, so that thinning `n`
/// frames costs `O(n log n)` frame checks (a tolerance loose enough to keep
/// two keys of 100 000 samples is no quadratic hang).
pub(super) fn keys(frames: &[Frame], tolerance: f64) -> Vec<usize> {
    let Some(last) = frames.len().checked_sub(1) else {
        return Vec::new();
    };
    let mut keys = vec![0];
    let mut key = 0;
    while key < last {
        let mut reach = key + 1;
        let mut miss = None;
        let mut step = 2;
        while reach < last {
            let next = key.saturating_add(step).min(last);
            if fits(frames, key, next, tolerance) {
                reach = next;
                step = step.saturating_mul(2);
            } else {
                miss = Some(next);
                break;
            }
        }
        if let Some(mut miss) = miss {
            while miss - reach > 1 {
                let middle = reach + (miss - reach) / 2;
                if fits(frames, key, middle, tolerance) {
                    reach = middle;
                } else {
                    miss = middle;
                }
            }
        }
        keys.push(reach);
        key = reach;
    }
    keys
}

/// A CUBICSPLINE output accessor's elements for `keys`: in-tangent, value
/// and out-tangent of each, the derivative `rate` of `value` as both
/// tangents, except the first in-tangent and the last out-tangent, which no
/// curve uses and the spec has zero.
pub(super) fn output<const D: usize>(
    frames: &[Frame],
    keys: &[usize],
    value: impl Fn(&Frame) -> SVector<f64, D>,
    rate: impl Fn(&Frame) -> SVector<f64, D>,
) -> Vec<f64> {
    let mut elements = Vec::with_capacity(keys.len() * 3 * D);
    for (n, &k) in keys.iter().enumerate() {
        let frame = &frames[k];
        let tangent = rate(frame);
        let zero = SVector::<f64, D>::zeros();
        let in_tangent = if n == 0 { zero } else { tangent };
        let out_tangent = if n + 1 == keys.len() { zero } else { tangent };
        for element in [in_tangent, value(frame), out_tangent] {
            elements.extend(element.iter());
        }
    }
    elements
}
