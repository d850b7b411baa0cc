//! What every job document must give, whatever its bytes: the one check of
//! the proptest fuzzer (`tests/fuzz_jobs.rs`) and of the libFuzzer target
//! (`fuzz/fuzz_targets/job.rs`, which includes this file by path).
//!
//! For each input: `schema::parse_job` with small limits and, when the job is
//! valid, `ValidJob::run` under a short time cap, then every answer the CLI
//! or the service could write from the run. It must not panic, and:
//! - a refusal is a problem document with status 400 (only for bytes that are
//!   not JSON) or 422, and every pointer it gives is RFC 6901 and names a
//!   place in the input document;
//! - a solved job's result document, and its glTF document, hold only finite
//!   numbers (serde writes NaN and infinities as `null`, and the result has
//!   no nullable member, so any `null` is one); its SVG picture is XML
//!   without NaN; an answer refused after solving is a 422, never a 500.

#![allow(dead_code)]

use std::time::{Duration, Instant};

use motion_design::export::{self, Representation};
use motion_design::schema::{self, Limits, ProblemDetails, problem_type};
use serde_json::Value;

/// Small grids and few samples keep one solve to milliseconds.
pub fn limits() -> Limits {
    Limits {
        max_nodes: 2000,
        max_samples: 200,
    }
}

/// The cap on each solve's wall-clock time (the job's own limit may be lower).
pub const TIME_CAP: Duration = Duration::from_millis(250);

/// Longer than any input may take from bytes to every answer: a solve stops
/// at `TIME_CAP`, and the rest is linear in at most 2000 nodes and 200
/// samples. Generous, because the fuzzer runs at the lowest priority on a
/// shared machine; what it catches is a hang, not a slow case.
pub const HANG: Duration = Duration::from_secs(30);

/// How an input ended, for the fuzzer's statistics.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Outcome {
    /// Refused with 400: not JSON.
    Malformed,
    /// Refused with 422 while parsing or validating.
    Invalid,
    /// Valid, but the solve refused it (422).
    Unsolvable,
    /// Solved, and every answer written (or refused with 422).
    Solved,
}

/// Runs one input through parser, validator, solver and exporters; `Err`
/// says which promise it broke.
pub fn check_job(input: &[u8]) -> Result<Outcome, String> {
    let started = Instant::now();
    // JSON is UTF-8 (RFC 8259), which skipping a value does not check.
    let json = std::str::from_utf8(input).is_ok()
        && serde_json::from_slice::<serde::de::IgnoredAny>(input).is_ok();
    // RFC 6901 pointers can only be checked against a JSON document, and
    // only one without repeated member names: the parser stops at the first
    // of two, `Value` keeps the last.
    let document: Option<Value> = unique_keys(input)
        .then(|| serde_json::from_slice(input).ok())
        .flatten();
    let outcome = match schema::parse_job(input, &limits()) {
        Err(problem) => {
            if problem.status == 400 && json {
                return Err(format!(
                    "parse_job refused a JSON document as malformed: {}",
                    problem.to_json()
                ));
            }
            check_refusal(&problem, document.as_ref(), "parse_job")?;
            if problem.status == 400 {
                Outcome::Malformed
            } else {
                Outcome::Invalid
            }
        }
        Ok(job) => match job.run(None, None, Some(TIME_CAP)) {
            Err(problem) => {
                check_refusal(&problem, document.as_ref(), "ValidJob::run")?;
                if problem.status != 422 {
                    return Err(format!(
                        "ValidJob::run refused with status {}, not 422",
                        problem.status
                    ));
                }
                Outcome::Unsolvable
            }
            Ok(result) => {
                check_answers(&job, &result, document.as_ref())?;
                Outcome::Solved
            }
        },
    };
    let elapsed = started.elapsed();
    if elapsed > HANG {
        return Err(format!("took {elapsed:?}, more than {HANG:?}"));
    }
    Ok(outcome)
}

fn check_answers(
    job: &schema::ValidJob,
    result: &schema::MotionResult,
    document: Option<&Value>,
) -> Result<(), String> {
    let own = Representation::from(job.output_format());
    for representation in [
        Representation::Json,
        Representation::Gltf,
        Representation::Svg,
    ] {
        let what = format!("the {representation:?} answer");
        match export::write_result(job, result, representation) {
            Ok(text) => match representation {
                Representation::Json | Representation::Gltf => {
                    let answer: Value = serde_json::from_str(&text)
                        .map_err(|e| format!("{what} is not JSON: {e}"))?;
                    if let Some(pointer) = first_non_finite(&answer) {
                        return Err(format!(
                            "{what} has a non-finite number (null) at {pointer}"
                        ));
                    }
                }
                Representation::Svg => {
                    roxmltree::Document::parse(&text)
                        .map_err(|e| format!("{what} is not XML: {e}"))?;
                    if text.contains("NaN") {
                        return Err(format!("{what} draws at NaN"));
                    }
                }
            },
            Err(problem) => {
                if problem.status != 422 {
                    return Err(format!(
                        "{what} was refused with status {} ({}), not 422",
                        problem.status, problem.detail
                    ));
                }
                // Only the job's own format is named by its document; the
                // others are asked for by the client (HTTP Accept).
                let document = if representation == own {
                    document
                } else {
                    None
                };
                check_refusal(&problem, document, &what)?;
            }
        }
    }
    Ok(())
}

/// A refusal's promises: a known status and type, and pointers into `document`.
fn check_refusal(
    problem: &ProblemDetails,
    document: Option<&Value>,
    by: &str,
) -> Result<(), String> {
    let fail = |why: String| Err(format!("{by} refused with {why}: {}", problem.to_json()));
    match problem.status {
        400 => {
            if problem.kind != problem_type::MALFORMED_JSON {
                return fail("status 400 but not the malformed-JSON type".into());
            }
        }
        422 => {
            if problem.kind != problem_type::INVALID_JOB {
                return fail("status 422 but not the invalid-job type".into());
            }
            if problem.errors.is_empty() {
                return fail("status 422 without errors".into());
            }
        }
        status => return fail(format!("status {status}, neither 400 nor 422")),
    }
    if problem.detail.is_empty() {
        return fail("an empty detail".into());
    }
    for error in &problem.errors {
        if error.message.is_empty() {
            return fail(format!("an empty message at {:?}", error.pointer));
        }
        if !error.pointer.is_empty() && !error.pointer.starts_with('/') {
            return fail(format!("{:?}, not an RFC 6901 pointer", error.pointer));
        }
        if let Some(document) = document
            && !names_a_place(document, &error.pointer)
        {
            return fail(format!("pointer {:?}, not in the document", error.pointer));
        }
    }
    Ok(())
}

/// Whether `input` is JSON whose every object has distinct member names.
pub fn unique_keys(input: &[u8]) -> bool {
    struct Unique;

    impl<'de> serde::Deserialize<'de> for Unique {
        fn deserialize<D: serde::Deserializer<'de>>(deserializer: D) -> Result<Self, D::Error> {
            deserializer.deserialize_any(Unique)
        }
    }

    impl<'de> serde::de::Visitor<'de> for Unique {
        type Value = Unique;

        fn expecting(&self, formatter: &mut std::fmt::Formatter) -> std::fmt::Result {
            formatter.write_str("JSON without repeated member names")
        }

        fn visit_bool<E>(self, _: bool) -> Result<Unique, E> {
            Ok(Unique)
        }
        fn visit_i64<E>(self, _: i64) -> Result<Unique, E> {
            Ok(Unique)
        }
        fn visit_u64<E>(self, _: u64) -> Result<Unique, E> {
            Ok(Unique)
        }
        fn visit_f64<E>(self, _: f64) -> Result<Unique, E> {
            Ok(Unique)
        }
        fn visit_str<E>(self, _: &str) -> Result<Unique, E> {
            Ok(Unique)
        }
        fn visit_unit<E>(self) -> Result<Unique, E> {
            Ok(Unique)
        }

        fn visit_seq<A: serde::de::SeqAccess<'de>>(self, mut seq: A) -> Result<Unique, A::Error> {
            while seq.next_element::<Unique>()?.is_some() {}
            Ok(Unique)
        }

        fn visit_map<A: serde::de::MapAccess<'de>>(self, mut map: A) -> Result<Unique, A::Error> {
            let mut names = std::collections::HashSet::new();
            while let Some(name) = map.next_key::<String>()? {
                if !names.insert(name) {
                    return Err(serde::de::Error::custom("a repeated member name"));
                }
                map.next_value::<Unique>()?;
            }
            Ok(Unique)
        }
    }

    serde_json::from_slice::<Unique>(input).is_ok()
}

/// The pointer resolves, or it names a missing member of an object that is
/// there (where a required field belongs, e.g. `/period` of a closed job).
pub fn names_a_place(document: &Value, pointer: &str) -> bool {
    if document.pointer(pointer).is_some() {
        return true;
    }
    match pointer.rsplit_once('/') {
        Some((parent, _)) => document.pointer(parent).is_some_and(Value::is_object),
        None => false,
    }
}

/// The RFC 6901 pointer of the first `null`, or number that is not finite, in
/// `value`.
pub fn first_non_finite(value: &Value) -> Option<String> {
    let escape = |key: &str| key.replace('~', "~0").replace('/', "~1");
    match value {
        Value::Null => Some(String::new()),
        Value::Number(n) => (!n.as_f64().is_some_and(f64::is_finite)).then(String::new),
        Value::Bool(_) | Value::String(_) => None,
        Value::Array(items) => items
            .iter()
            .enumerate()
            .find_map(|(i, item)| first_non_finite(item).map(|rest| format!("/{i}{rest}"))),
        Value::Object(members) => members.iter().find_map(|(key, member)| {
            first_non_finite(member).map(|rest| format!("/{}{rest}", escape(key)))
        }),
    }
}

/// A class of failure the fuzzers may be told to count rather than fail on
/// while a fix is under way elsewhere (unless `MOTION_DESIGN_FUZZ_STRICT` is
/// set): non-finite numbers in the answer to a job whose document has a
/// number beyond 1e100 in magnitude, or a non-zero one below 1e-100. Off
/// since the schema refuses such scales (issue 12, finding 4); a 40-s run
/// with it off found nothing.
pub const EXTREME_SCALES_OPEN: bool = false;

/// Whether `failure` of `input` is of the class left open.
pub fn known_open(input: &[u8], failure: &str) -> bool {
    EXTREME_SCALES_OPEN
        && std::env::var_os("MOTION_DESIGN_FUZZ_STRICT").is_none()
        && failure.contains("non-finite number")
        && has_extreme_scale(input)
}

/// A number of the document beyond 1e100 in magnitude, or non-zero below 1e-100.
fn has_extreme_scale(input: &[u8]) -> bool {
    fn walk(value: &Value) -> bool {
        match value {
            Value::Number(n) => n.as_f64().is_some_and(|x| {
                let x = x.abs();
                x > 1e100 || (x > 0.0 && x < 1e-100)
            }),
            Value::Array(items) => items.iter().any(walk),
            Value::Object(members) => members.values().any(walk),
            _ => false,
        }
    }
    serde_json::from_slice::<Value>(input).is_ok_and(|v| walk(&v))
}
