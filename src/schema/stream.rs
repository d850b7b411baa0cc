//! Key streams: poses in a trajectory text format, each an approximated key.
//!
//! The TUM format (the TUM RGB-D benchmark's ground-truth files, and what
//! the evo tool reads and writes as `tum`) is one pose a line,
//! `timestamp tx ty tz qx qy qz qw` separated by blanks: the translation of
//! the body frame's origin and the unit quaternion, scalar part last. Lines
//! whose first non-blank character is `#` are comments; blank lines are
//! skipped. Line numbers count from 1, comments and blank lines included,
//! as an editor shows them.
//!
//! One pass over the text, O(1) work and memory per line beyond the keys
//! themselves, so a stream of 10^5 lines parses in milliseconds.

use nalgebra::{Quaternion, UnitQuaternion, Vector3};

use super::validate::ROTATION_TOLERANCE;
use crate::motion::Pose;

/// One pose of a stream, at its line.
#[derive(Clone, Debug)]
pub(super) struct StreamPose {
    pub line: usize,
    pub time: f64,
    pub pose: Pose,
}

/// What parsing a stream found: the poses of its good lines, every bad
/// line's message (each starting "line N: ", at most [`MAX_LINE_ERRORS`]
/// of them, then a count of the rest), and the largest change made in
/// normalizing a quaternion, with its line.
#[derive(Default)]
pub(super) struct Parsed {
    pub poses: Vec<StreamPose>,
    pub errors: Vec<String>,
    pub normalized: Option<(usize, f64)>,
}

/// A stream with thousands of bad lines (the wrong format, say) is reported
/// by its first few: the problem document stays small.
pub(super) const MAX_LINE_ERRORS: usize = 20;

/// Below this, a quaternion's departure from unit norm is the rounding of
/// its printed digits' doubles, not worth a warning.
const ROUNDING_LEVEL: f64 = 1e-12;

/// The fields of a TUM line, in order.
const TUM_FIELDS: usize = 8;

/// Parses a TUM text. Timestamps must strictly increase from line to line.
pub(super) fn parse_tum(text: &str) -> Parsed {
    let mut parsed = Parsed::default();
    let mut bad_lines = 0usize;
    // The last good line's time and number, for the order check.
    let mut previous: Option<(f64, usize)> = None;
    for (index, raw) in text.split('\n').enumerate() {
        let line = index + 1;
        let content = raw.trim();
        if content.is_empty() || content.starts_with('#') {
            continue;
        }
        match tum_line(content, previous) {
            Ok((time, pose, off)) => {
                if off > ROUNDING_LEVEL && parsed.normalized.is_none_or(|(_, most)| off > most) {
                    parsed.normalized = Some((line, off));
                }
                previous = Some((time, line));
                parsed.poses.push(StreamPose { line, time, pose });
            }
            Err(message) => {
                bad_lines += 1;
                if parsed.errors.len() < MAX_LINE_ERRORS {
                    parsed.errors.push(format!("line {line}: {message}"));
                }
                // A line out of order still moves the order check on, so
                // that one misplaced line is one error, not all after it.
                if let Some(time) = first_number(content) {
                    previous = Some((time, line));
                }
            }
        }
    }
    if bad_lines > MAX_LINE_ERRORS {
        parsed.errors.push(format!(
            "{} more bad lines (only the first {MAX_LINE_ERRORS} are listed)",
            bad_lines - MAX_LINE_ERRORS
        ));
    }
    parsed
}

/// The time of a line whose time at least is a finite number.
fn first_number(content: &str) -> Option<f64> {
    let time: f64 = content.split_whitespace().next()?.parse().ok()?;
    time.is_finite().then_some(time)
}

/// One non-blank, non-comment line: its time, pose and how far its
/// quaternion's norm was from 1.
fn tum_line(content: &str, previous: Option<(f64, usize)>) -> Result<(f64, Pose, f64), String> {
    let mut numbers = [0.0f64; TUM_FIELDS];
    let mut count = 0;
    for field in content.split_whitespace() {
        if count < TUM_FIELDS {
            numbers[count] = field.parse().map_err(|_| {
                format!(
                    "field {} `{}` is not a number (a line is `timestamp tx ty tz qx qy qz qw`)",
                    count + 1,
                    super::shape::quoted(field)
                )
            })?;
        }
        count += 1;
    }
    if count != TUM_FIELDS {
        return Err(format!(
            "expected {TUM_FIELDS} numbers `timestamp tx ty tz qx qy qz qw`, got {count}"
        ));
    }
    if let Some(i) = numbers.iter().position(|x| !x.is_finite()) {
        return Err(format!("field {} must be a finite number", i + 1));
    }
    let [time, tx, ty, tz, qx, qy, qz, qw] = numbers;
    if let Some((before, before_line)) = previous
        && time <= before
    {
        return Err(format!(
            "timestamp {time} is not later than line {before_line}'s {before}: timestamps must \
             strictly increase"
        ));
    }
    let q = Quaternion::new(qw, qx, qy, qz);
    let norm = q.norm();
    let off = (norm - 1.0).abs();
    // (NaN cannot occur: every number is finite, and so is the norm of four.)
    if off > ROTATION_TOLERANCE {
        return Err(format!(
            "the quaternion (qx qy qz qw) has norm {norm}, not 1 (to within \
             {ROTATION_TOLERANCE:e})"
        ));
    }
    let pose = Pose::new(UnitQuaternion::new_normalize(q), Vector3::new(tx, ty, tz));
    Ok((time, pose, off))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn lines_count_comments_and_blanks() {
        let parsed =
            parse_tum("# t x y z qx qy qz qw\n\n0 1 2 3 0 0 0 1\r\n  # more\n1 0 0 0 0 0 1 0\n");
        assert!(parsed.errors.is_empty(), "{:?}", parsed.errors);
        let lines: Vec<usize> = parsed.poses.iter().map(|p| p.line).collect();
        assert_eq!(lines, [3, 5]);
        assert_eq!(
            parsed.poses[0].pose.translation,
            Vector3::new(1.0, 2.0, 3.0)
        );
        // qz = 1: a half turn about z.
        let r = parsed.poses[1].pose.rotation;
        assert!((r.angle() - std::f64::consts::PI).abs() < 1e-12);
        assert!(parsed.normalized.is_none());
    }

    #[test]
    fn one_misplaced_line_is_one_error() {
        let parsed =
            parse_tum("0 0 0 0 0 0 0 1\n2 0 0 0 0 0 0 1\n1 0 0 0 0 0 0 1\n3 0 0 0 0 0 0 1");
        assert_eq!(parsed.errors.len(), 1, "{:?}", parsed.errors);
        assert!(parsed.errors[0].starts_with("line 3: timestamp 1"));
    }

    #[test]
    fn many_bad_lines_are_listed_by_the_first() {
        let text = "x\n".repeat(100);
        let parsed = parse_tum(&text);
        assert_eq!(parsed.errors.len(), MAX_LINE_ERRORS + 1);
        assert!(parsed.errors[MAX_LINE_ERRORS].starts_with("80 more bad lines"));
    }
}
