//! The job's shape, checked on the raw JSON before the typed parse: every
//! unknown member, value of the wrong type and missing member is found in one
//! pass, each at its own JSON pointer. serde's derived parse stops at its
//! first error, so a job with two typos would otherwise need two round trips.
//!
//! The table below is the job's structure as [`super::job`] reads it (and as
//! `api/openapi.yaml` declares it; `tests/schema_contract.rs` checks the
//! three against each other). Which form an object comes in (a quaternion or
//! a matrix, points or moments) is left to [`super::validate`].
//!
//! `null` for an optional member means the member is absent (as serde's
//! `Option` reads it, and as clients that write absent values as `null`
//! send them); only `solver.time_limit_ms` gives `null` a meaning of its own
//! ("no limit"). A required member may not be `null`.

use serde_json::{Map, Value};

use super::FieldError;

/// What a value must be.
#[derive(Clone, Copy)]
enum Shape {
    Number,
    /// A non-negative integer (JSON written without fraction or exponent).
    Count,
    Boolean,
    /// Any string.
    Text,
    /// One of these strings.
    Word(&'static [&'static str]),
    /// `[x, y, z]`.
    Vector3,
    /// Three rows of three numbers.
    Matrix3,
    /// Any number of items of one shape.
    List(&'static Shape),
    Object(&'static Kind),
}

/// An object's members, and how a type error names the object.
struct Kind {
    /// What a wrong value is told it should have been, e.g. "a key pose object".
    expected: &'static str,
    members: &'static [Member],
}

struct Member {
    name: &'static str,
    shape: Shape,
    required: bool,
}

const fn required(name: &'static str, shape: Shape) -> Member {
    Member {
        name,
        shape,
        required: true,
    }
}

const fn optional(name: &'static str, shape: Shape) -> Member {
    Member {
        name,
        shape,
        required: false,
    }
}

const NUMBERS: Shape = Shape::List(&Shape::Number);
const VECTORS: Shape = Shape::List(&Shape::Vector3);

static BODY: Kind = Kind {
    expected: "a body object: {points (, weights)} or {mass, barycenter, second_moment}",
    members: &[
        optional("points", VECTORS),
        optional("weights", NUMBERS),
        optional("mass", Shape::Number),
        optional("barycenter", Shape::Vector3),
        optional("second_moment", Shape::Matrix3),
        optional("radius", Shape::Number),
        optional("radii", NUMBERS),
    ],
};

macro_rules! rotation_forms {
    () => {
        "{w, x, y, z} (a unit quaternion), {matrix}, {axis, angle} (radians) or {axis, degrees}"
    };
}

/// The rotation's forms, named wherever a rotation is written wrongly (an
/// array `[x, y, z, w]` is a common guess).
pub(super) const ROTATION_FORMS: &str = rotation_forms!();

static ROTATION: Kind = Kind {
    expected: concat!("a rotation object: ", rotation_forms!()),
    members: &[
        optional("w", Shape::Number),
        optional("x", Shape::Number),
        optional("y", Shape::Number),
        optional("z", Shape::Number),
        optional("matrix", Shape::Matrix3),
        optional("axis", Shape::Vector3),
        optional("angle", Shape::Number),
        optional("degrees", Shape::Number),
    ],
};

static KEY: Kind = Kind {
    expected: "a key object {time, rotation, translation (, weight) (, velocity, angular_velocity)}",
    members: &[
        required("time", Shape::Number),
        required("rotation", Shape::Object(&ROTATION)),
        required("translation", Shape::Vector3),
        optional("weight", Shape::Number),
        optional("velocity", Shape::Vector3),
        optional("angular_velocity", Shape::Vector3),
        optional("acceleration", Shape::Vector3),
        optional("angular_acceleration", Shape::Vector3),
    ],
};

static KEY_SHAPE: Shape = Shape::Object(&KEY);

static ENERGY: Kind = Kind {
    expected: "an energy object {e3, e2, e1}",
    members: &[
        optional("e3", Shape::Number),
        optional("e2", Shape::Number),
        optional("e1", Shape::Number),
    ],
};

static DISCRETIZATION: Kind = Kind {
    expected: "a discretization object: {steps_per_interval}, {max_step} or {accuracy}",
    members: &[
        optional("steps_per_interval", Shape::Count),
        optional("max_step", Shape::Number),
        optional("accuracy", Shape::Number),
    ],
};

static SAMPLES: Kind = Kind {
    expected: "a samples object: {count}, {rate} or {times}",
    members: &[
        optional("count", Shape::Count),
        optional("rate", Shape::Number),
        optional("times", NUMBERS),
    ],
};

static SOLVER: Kind = Kind {
    expected: "a solver object {tolerance, max_iterations, time_limit_ms, refine_collisions}",
    members: &[
        optional("tolerance", Shape::Number),
        optional("max_iterations", Shape::Count),
        optional("time_limit_ms", Shape::Number),
        optional("refine_collisions", Shape::Number),
    ],
};

static GLTF: Kind = Kind {
    expected: "a glTF options object {time, interpolation, tolerance}",
    members: &[
        optional("time", Shape::Word(&["relative", "absolute"])),
        optional("interpolation", Shape::Word(&["linear", "cubicspline"])),
        optional("tolerance", Shape::Number),
    ],
};

static OUTPUT: Kind = Kind {
    expected: "an output object {nodes, feature_paths, sample_clearance, format, plot_point, gltf}",
    members: &[
        optional("nodes", Shape::Boolean),
        optional("feature_paths", Shape::Boolean),
        optional("sample_clearance", Shape::Boolean),
        optional("format", Shape::Word(&["json", "gltf"])),
        optional("plot_point", Shape::Count),
        optional("gltf", Shape::Object(&GLTF)),
    ],
};

static KEY_STREAM: Kind = Kind {
    expected: "a key stream object {format, text, weight}",
    members: &[
        required("format", Shape::Word(&["tum"])),
        required("text", Shape::Text),
        required("weight", Shape::Number),
    ],
};

static FIT: Kind = Kind {
    expected: "a fit object {loss, scale}",
    members: &[
        optional("loss", Shape::Word(&["least_squares", "huber"])),
        optional("scale", Shape::Number),
    ],
};

static SPHERE: Kind = Kind {
    expected: "a sphere object {center, radius}",
    members: &[
        required("center", Shape::Vector3),
        required("radius", Shape::Number),
    ],
};

static BOX: Kind = Kind {
    expected: "a box object {center, half_extents (, rotation)}",
    members: &[
        required("center", Shape::Vector3),
        required("half_extents", Shape::Vector3),
        optional("rotation", Shape::Object(&ROTATION)),
    ],
};

static HALF_SPACE: Kind = Kind {
    expected: "a half-space object {point, normal}",
    members: &[
        required("point", Shape::Vector3),
        required("normal", Shape::Vector3),
    ],
};

static OBSTACLE: Kind = Kind {
    expected: "an obstacle object: {sphere}, {box} or {half_space}",
    members: &[
        optional("sphere", Shape::Object(&SPHERE)),
        optional("box", Shape::Object(&BOX)),
        optional("half_space", Shape::Object(&HALF_SPACE)),
    ],
};

static OBSTACLE_SHAPE: Shape = Shape::Object(&OBSTACLE);

static JOB: Kind = Kind {
    expected: "a job object {body, keys, ...}",
    members: &[
        required("body", Shape::Object(&BODY)),
        optional("keys", Shape::List(&KEY_SHAPE)),
        optional("key_stream", Shape::Object(&KEY_STREAM)),
        optional("fit", Shape::Object(&FIT)),
        optional("energy", Shape::Object(&ENERGY)),
        optional("closed", Shape::Boolean),
        optional("period", Shape::Number),
        optional("discretization", Shape::Object(&DISCRETIZATION)),
        optional("samples", Shape::Object(&SAMPLES)),
        optional("solver", Shape::Object(&SOLVER)),
        optional("output", Shape::Object(&OUTPUT)),
        optional("obstacles", Shape::List(&OBSTACLE_SHAPE)),
    ],
};

/// What the shape check found.
pub(super) struct Findings {
    /// Every member whose name the job does not know, at its pointer (or at
    /// its object's, for a name too long to repeat). They are removed from
    /// the document, which is otherwise as it was.
    pub unknown: Vec<FieldError>,
    /// Every wrong type and missing member: with any of these, the typed
    /// parse cannot run.
    pub malformed: Vec<FieldError>,
}

/// Checks a job document against the job's shape, removing unknown members.
pub(super) fn check(document: &mut Value) -> Findings {
    let mut findings = Findings {
        unknown: Vec::new(),
        malformed: Vec::new(),
    };
    check_value(document, Shape::Object(&JOB), "", &mut findings);
    findings
}

fn check_value(value: &mut Value, shape: Shape, pointer: &str, findings: &mut Findings) {
    let fits = match (shape, &*value) {
        (Shape::Number, Value::Number(_)) => true,
        (Shape::Count, Value::Number(n)) => n.is_u64(),
        (Shape::Boolean, Value::Bool(_)) => true,
        (Shape::Text, Value::String(_)) => true,
        (Shape::Word(words), Value::String(word)) => words.contains(&word.as_str()),
        (Shape::Vector3, Value::Array(items)) => items.len() == 3,
        (Shape::Matrix3, Value::Array(rows)) => rows.len() == 3,
        (Shape::List(_), Value::Array(_)) | (Shape::Object(_), Value::Object(_)) => true,
        _ => false,
    };
    if !fits {
        findings.malformed.push(FieldError {
            pointer: pointer.to_string(),
            message: format!("expected {}, found {}", expected(shape), found(value)),
        });
        return;
    }
    match (shape, value) {
        (Shape::Vector3, Value::Array(items)) => {
            for (i, item) in items.iter_mut().enumerate() {
                check_value(item, Shape::Number, &format!("{pointer}/{i}"), findings);
            }
        }
        (Shape::Matrix3, Value::Array(rows)) => {
            for (i, row) in rows.iter_mut().enumerate() {
                check_value(row, Shape::Vector3, &format!("{pointer}/{i}"), findings);
            }
        }
        (Shape::List(item_shape), Value::Array(items)) => {
            for (i, item) in items.iter_mut().enumerate() {
                check_value(item, *item_shape, &format!("{pointer}/{i}"), findings);
            }
        }
        (Shape::Object(kind), Value::Object(members)) => {
            check_object(members, kind, pointer, findings)
        }
        _ => {}
    }
}

fn check_object(
    members: &mut Map<String, Value>,
    kind: &Kind,
    pointer: &str,
    findings: &mut Findings,
) {
    let unknown: Vec<String> = members
        .keys()
        .filter(|name| !kind.members.iter().any(|m| m.name == name.as_str()))
        .cloned()
        .collect();
    for name in unknown {
        members.remove(&name);
        let known: Vec<String> = kind
            .members
            .iter()
            .map(|m| format!("`{}`", m.name))
            .collect();
        // A name too long to quote is too long to repeat in the pointer.
        let at = if name.chars().count() > QUOTED_CHARACTERS {
            pointer.to_string()
        } else {
            format!("{pointer}/{}", escape(&name))
        };
        findings.unknown.push(FieldError {
            pointer: at,
            message: format!(
                "unknown field `{}`, expected one of {}",
                quoted(&name),
                known.join(", ")
            ),
        });
    }
    for member in kind.members {
        let at = format!("{pointer}/{}", member.name);
        match members.get_mut(member.name) {
            // null is an absent optional member.
            Some(Value::Null) if !member.required => {}
            Some(value) => check_value(value, member.shape, &at, findings),
            None if member.required => findings.malformed.push(FieldError {
                pointer: at,
                message: format!(
                    "missing field `{}`: {}",
                    member.name,
                    expected(member.shape)
                ),
            }),
            None => {}
        }
    }
}

fn expected(shape: Shape) -> String {
    match shape {
        Shape::Number => "a number".into(),
        Shape::Count => "a non-negative integer".into(),
        Shape::Boolean => "true or false".into(),
        Shape::Text => "a string".into(),
        Shape::Word(words) => {
            let words: Vec<String> = words.iter().map(|w| format!("\"{w}\"")).collect();
            format!("one of {}", words.join(", "))
        }
        Shape::Vector3 => "an array of 3 numbers [x, y, z]".into(),
        Shape::Matrix3 => "a 3x3 matrix, an array of 3 rows of 3 numbers".into(),
        Shape::List(item) => format!("an array, each item {}", expected(*item)),
        Shape::Object(kind) => kind.expected.into(),
    }
}

/// The most characters of a value or key a message quotes: an error
/// document stays small whatever the job holds.
pub(super) const QUOTED_CHARACTERS: usize = 100;

/// `text`, or its first [`QUOTED_CHARACTERS`] characters, an ellipsis and
/// its length.
pub(super) fn quoted(text: &str) -> String {
    let length = text.chars().count();
    if length <= QUOTED_CHARACTERS {
        text.to_string()
    } else {
        let start: String = text.chars().take(QUOTED_CHARACTERS).collect();
        format!("{start}... ({length} characters)")
    }
}

/// A value as a type error describes it, quoting at most a short prefix.
fn found(value: &Value) -> String {
    match value {
        Value::Null => "null".into(),
        Value::Bool(b) => b.to_string(),
        Value::Number(n) => format!("the number {n}"),
        Value::String(s) => format!("the string \"{}\"", quoted(s)),
        Value::Array(items) => format!("an array of {} items", items.len()),
        Value::Object(_) => "an object".into(),
    }
}

/// A key as an RFC 6901 pointer segment.
pub(super) fn escape(key: &str) -> String {
    key.replace('~', "~0").replace('/', "~1")
}
