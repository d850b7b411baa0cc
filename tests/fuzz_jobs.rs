//! A structure-aware mutation fuzzer over the job parser, validator, solver
//! and exporters (issue 12, "A fuzz target"), built on proptest.
//!
//! Each case takes a job of the committed corpus (`tests/fuzz-corpus/*.json`:
//! the examples on small grids, and hand-made edge cases), edits its JSON
//! (numbers replaced by extremes, members dropped, repeated or added, values
//! of another type, nesting, subtrees grafted from elsewhere) and sometimes
//! its bytes (truncated, flipped, inserted, deleted), and runs the result
//! through `fuzz_support::check_job`.
//!
//! Bounded: it stops after `MOTION_DESIGN_FUZZ_SECONDS` (default 20) or
//! `MOTION_DESIGN_FUZZ_CASES` cases (default 200 000), whichever comes first.
//! `MOTION_DESIGN_FUZZ_SEED` picks the random seed (default fixed, so that
//! `cargo test` repeats itself; `random` for a new one each run). A failing
//! case is shrunk by proptest, stripped of the members it does not need,
//! and written to `tests/fuzz-corpus/regressions/`,
//! which `regressions_keep_the_promises` then runs every time.

mod fuzz_support;

use std::collections::hash_map::DefaultHasher;
use std::fs;
use std::hash::{Hash, Hasher};
use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

use fuzz_support::{Outcome, check_job, first_non_finite, known_open};
use proptest::prelude::*;
use proptest::test_runner::{Config, RngSeed, TestCaseError, TestError, TestRunner};
use serde_json::{Map, Value, json};

/// Regression files that still fail, each with the reason it is left open.
/// `open_regressions_keep_the_promises` (ignored) runs them.
const OPEN: &[(&str, &str)] = &[
    // Were open until the schema refused node steps beyond 1e100 time units
    // (issue 12 finding 4): "closed-period-1e160.json" (a closed E1 job of
    // period 1e160 gave 48 NaN samples), "open-key-time-1e160.json" (24).
];

fn corpus_dir() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/fuzz-corpus")
}

/// The files of `dir` (only `*.json` if `only_json`), by name.
fn files_in(dir: &Path, only_json: bool) -> Vec<PathBuf> {
    let mut files: Vec<PathBuf> = fs::read_dir(dir)
        .unwrap_or_else(|e| panic!("{}: {e}", dir.display()))
        .map(|entry| entry.expect("a directory entry").path())
        .filter(|path| path.is_file())
        .filter(|path| !only_json || path.extension().is_some_and(|e| e == "json"))
        .collect();
    files.sort();
    files
}

/// The seed corpus, each file a JSON document.
fn seeds() -> Vec<Value> {
    files_in(&corpus_dir(), true)
        .iter()
        .map(|path| {
            let text = fs::read(path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
            serde_json::from_slice(&text)
                .unwrap_or_else(|e| panic!("{} is not JSON: {e}", path.display()))
        })
        .collect()
}

// ---------------------------------------------------------------------------
// Mutations

/// Numbers as raw JSON text, so that `-0`, integers beyond 2^64 and numbers
/// beyond double precision reach the parser as a client would send them.
const EXTREMES: &[&str] = &[
    "0",
    "-0",
    "-0.0",
    "1",
    "-1",
    "2",
    "0.5",
    "3.14159",
    "1e-12",
    "1e-160",
    "1e-300",
    "5e-324",
    "1e6",
    "1e20",
    "1e160",
    "1e300",
    "-1e300",
    "1.7976931348623157e308",
    "1e309",
    "-1e400",
    "4294967296",
    "9007199254740993",
    "18446744073709551615",
    "18446744073709551616",
    "-9223372036854775808",
    "123456789012345678901234567890",
];

/// Member names of every object of the job, so that inserted members are
/// often ones the parser knows.
const KEYS: &[&str] = &[
    "body",
    "keys",
    "energy",
    "closed",
    "period",
    "discretization",
    "samples",
    "solver",
    "output",
    "points",
    "weights",
    "mass",
    "barycenter",
    "second_moment",
    "time",
    "rotation",
    "translation",
    "weight",
    "w",
    "x",
    "y",
    "z",
    "matrix",
    "axis",
    "angle",
    "e1",
    "e2",
    "steps_per_interval",
    "max_step",
    "count",
    "rate",
    "times",
    "tolerance",
    "max_iterations",
    "time_limit_ms",
    "nodes",
    "feature_paths",
    "format",
    "plot_point",
    "key_stream",
    "text",
    "fit",
    "loss",
    "scale",
    "unknown",
    "",
];

/// Values that inserted members and type changes take.
fn vocabulary() -> Vec<Value> {
    vec![
        Value::Null,
        json!(true),
        json!(false),
        json!(""),
        json!("gltf"),
        json!("json"),
        json!("1"),
        json!([]),
        json!({}),
        json!([0, 0, 0]),
        json!([1e300, -1e300, 1e-300]),
        json!([[1, 0, 0], [0, 1, 0], [0, 0, 1]]),
        json!([[0, 0, 0], [0, 0, 0], [0, 0, 0]]),
        json!({"w": 1, "x": 0, "y": 0, "z": 0}),
        json!({"axis": [0, 0, 0], "angle": 1}),
        json!({"count": 2}),
        json!({"rate": 1e-300}),
        json!({"times": []}),
        json!({"max_step": 1e-300}),
        json!({"steps_per_interval": 1}),
        json!({"e1": 1e300}),
        json!({"time_limit_ms": null, "max_iterations": 0}),
        json!({"format": "gltf", "feature_paths": true, "nodes": true}),
        json!("tum"),
        json!("huber"),
        json!("0 0 0 0 0 0 0 1\n# c\n\n0.5 1e300 0 0 0.6 0 0 0.8\n0.5 x"),
        json!({"format": "tum", "text": "0 0 0 0 0 0 0 1\n1 1 0 0 0 0 1 0", "weight": 1}),
        json!({"loss": "huber", "scale": 1e-300}),
    ]
}

/// One edit of a job's JSON. `at` picks a node (a member, or an array
/// element) among those the edit applies to, modulo their number, so that
/// shrinking moves it toward the document's first ones.
#[derive(Clone, Debug)]
enum Edit {
    /// A number becomes one of `EXTREMES`.
    Number { at: usize, extreme: usize },
    /// A member, or an array element, is removed.
    Drop { at: usize },
    /// A member's key is repeated (same value), or an element repeated.
    Repeat { at: usize },
    /// A value becomes one of the vocabulary (another type, mostly).
    Retype { at: usize, value: usize },
    /// A value is wrapped in an array or an object (`{"": v}`).
    Nest { at: usize, in_array: bool },
    /// A value is replaced by a copy of another node of the document.
    Graft { at: usize, from: usize },
    /// An object gains a member of a known name, valued from the vocabulary
    /// or the extremes.
    Insert { at: usize, key: usize, value: usize },
}

/// One edit of the bytes, after the JSON is written.
#[derive(Clone, Debug)]
enum ByteEdit {
    Truncate { at: usize },
    Flip { at: usize, bit: u8 },
    Insert { at: usize, byte: u8 },
    Delete { at: usize, len: usize },
}

/// A fuzz case: which seed, and what is done to it.
#[derive(Clone, Debug)]
struct Case {
    seed: usize,
    edits: Vec<Edit>,
    byte_edits: Vec<ByteEdit>,
}

fn edit() -> impl Strategy<Value = Edit> {
    let at = any::<usize>();
    prop_oneof![
        4 => (at, 0..EXTREMES.len()).prop_map(|(at, extreme)| Edit::Number { at, extreme }),
        2 => at.prop_map(|at| Edit::Drop { at }),
        1 => at.prop_map(|at| Edit::Repeat { at }),
        2 => (at, any::<usize>()).prop_map(|(at, value)| Edit::Retype { at, value }),
        1 => (at, any::<bool>()).prop_map(|(at, in_array)| Edit::Nest { at, in_array }),
        2 => (at, any::<usize>()).prop_map(|(at, from)| Edit::Graft { at, from }),
        2 => (at, 0..KEYS.len(), any::<usize>())
            .prop_map(|(at, key, value)| Edit::Insert { at, key, value }),
    ]
}

fn byte_edit() -> impl Strategy<Value = ByteEdit> {
    let at = any::<usize>();
    // Bytes that matter to a JSON parser, and some that are never JSON.
    let byte = prop::sample::select(b"{}[],:\"\\-+.eE0190 \n\x00\x7f\xc3\xff".to_vec());
    prop_oneof![
        at.prop_map(|at| ByteEdit::Truncate { at }),
        (at, 0..8u8).prop_map(|(at, bit)| ByteEdit::Flip { at, bit }),
        (at, byte).prop_map(|(at, byte)| ByteEdit::Insert { at, byte }),
        (at, 1..16usize).prop_map(|(at, len)| ByteEdit::Delete { at, len }),
    ]
}

fn case(seed_count: usize) -> impl Strategy<Value = Case> {
    (
        0..seed_count,
        prop::collection::vec(edit(), 0..6),
        // Most cases stay JSON, so that they reach the validator and solver.
        prop_oneof![
            4 => Just(Vec::new()),
            1 => prop::collection::vec(byte_edit(), 1..4),
        ],
    )
        .prop_map(|(seed, edits, byte_edits)| Case {
            seed,
            edits,
            byte_edits,
        })
}

/// Where a node is: the path of keys and indices from the root.
#[derive(Clone, Debug)]
enum Step {
    Key(String),
    Index(usize),
}

/// Every node below the root, in document order, with its path.
fn nodes(value: &Value) -> Vec<Vec<Step>> {
    fn walk(value: &Value, path: &mut Vec<Step>, out: &mut Vec<Vec<Step>>) {
        match value {
            Value::Object(members) => {
                for (key, member) in members {
                    path.push(Step::Key(key.clone()));
                    out.push(path.clone());
                    walk(member, path, out);
                    path.pop();
                }
            }
            Value::Array(items) => {
                for (i, item) in items.iter().enumerate() {
                    path.push(Step::Index(i));
                    out.push(path.clone());
                    walk(item, path, out);
                    path.pop();
                }
            }
            _ => {}
        }
    }
    let mut out = Vec::new();
    walk(value, &mut Vec::new(), &mut out);
    out
}

fn node_mut<'a>(value: &'a mut Value, path: &[Step]) -> Option<&'a mut Value> {
    path.iter().try_fold(value, |value, step| match step {
        Step::Key(key) => value.get_mut(key.as_str()),
        Step::Index(i) => value.get_mut(*i),
    })
}

fn node<'a>(value: &'a Value, path: &[Step]) -> Option<&'a Value> {
    path.iter().try_fold(value, |value, step| match step {
        Step::Key(key) => value.get(key.as_str()),
        Step::Index(i) => value.get(*i),
    })
}

/// Removes the member or element at `path` (below the root).
fn remove(document: &mut Value, path: &[Step]) {
    let Some((last, parent)) = path.split_last() else {
        return;
    };
    match (node_mut(document, parent), last) {
        (Some(Value::Object(members)), Step::Key(key)) => {
            members.remove(key);
        }
        (Some(Value::Array(items)), Step::Index(i)) => {
            items.remove(*i);
        }
        _ => {}
    }
}

/// Proptest shrinks the edits; this then drops every member and element of
/// a failing JSON input that the failure does not need (the same broken
/// promise, told by the failure's text up to its first colon), so that a
/// regression file shows only what matters.
fn minimize(input: Vec<u8>) -> Vec<u8> {
    let broken = |input: &[u8]| {
        check_job(input)
            .err()
            .map(|failure| failure.split(':').next().unwrap_or_default().to_string())
    };
    let Some(promise) = broken(&input) else {
        return input;
    };
    let fails_alike = |document: &Value| {
        broken(&serde_json::to_vec(document).expect("a Value writes")).as_ref() == Some(&promise)
    };
    let mut document = match serde_json::from_slice::<Value>(&input) {
        Ok(document) if fuzz_support::unique_keys(&input) && fails_alike(&document) => document,
        _ => return input,
    };
    let mut next = 0;
    while let Some(path) = nodes(&document).get(next).cloned() {
        let mut smaller = document.clone();
        remove(&mut smaller, &path);
        if fails_alike(&smaller) {
            document = smaller;
        } else {
            next += 1;
        }
    }
    serde_json::to_vec(&document).expect("a Value writes")
}

/// A document being edited, with the raw text that stands in for markers
/// (a string `"\u{1}raw{i}"`) once it is written.
struct Draft {
    document: Value,
    raw: Vec<String>,
}

impl Draft {
    /// A string the writing replaces with `text`, verbatim (with its quotes).
    fn marker(&mut self, text: String) -> String {
        self.raw.push(text);
        format!("\u{1}raw{}", self.raw.len() - 1)
    }

    fn raw(&mut self, text: String) -> Value {
        Value::String(self.marker(text))
    }

    fn apply(&mut self, edit: &Edit, vocabulary: &[Value]) {
        let all = nodes(&self.document);
        let pick = |at: usize, among: &[Vec<Step>]| -> Option<Vec<Step>> {
            (!among.is_empty()).then(|| among[at % among.len()].clone())
        };
        match *edit {
            Edit::Number { at, extreme } => {
                let numbers: Vec<Vec<Step>> = all
                    .iter()
                    .filter(|p| node(&self.document, p).is_some_and(Value::is_number))
                    .cloned()
                    .collect();
                if let Some(path) = pick(at, &numbers) {
                    let value = self.raw(EXTREMES[extreme].to_string());
                    if let Some(slot) = node_mut(&mut self.document, &path) {
                        *slot = value;
                    }
                }
            }
            Edit::Drop { at } => {
                if let Some(path) = pick(at, &all) {
                    remove(&mut self.document, &path);
                }
            }
            Edit::Repeat { at } => {
                if let Some(path) = pick(at, &all) {
                    let (last, parent) = path.split_last().expect("a node below the root");
                    let copy = node(&self.document, &path).cloned().unwrap_or(Value::Null);
                    match last {
                        Step::Key(key) => {
                            // A second member of the same name: only text can say it.
                            let marker = self.marker(Value::String(key.clone()).to_string());
                            if let Some(Value::Object(members)) =
                                node_mut(&mut self.document, parent)
                            {
                                members.insert(marker, copy);
                            }
                        }
                        Step::Index(i) => {
                            if let Some(Value::Array(items)) = node_mut(&mut self.document, parent)
                            {
                                items.insert(*i, copy);
                            }
                        }
                    }
                }
            }
            Edit::Retype { at, value } => {
                if let Some(path) = pick(at, &all)
                    && let Some(slot) = node_mut(&mut self.document, &path)
                {
                    *slot = vocabulary[value % vocabulary.len()].clone();
                }
            }
            Edit::Nest { at, in_array } => {
                if let Some(path) = pick(at, &all)
                    && let Some(slot) = node_mut(&mut self.document, &path)
                {
                    let inner = slot.take();
                    *slot = if in_array {
                        Value::Array(vec![inner])
                    } else {
                        Value::Object(Map::from_iter([(String::new(), inner)]))
                    };
                }
            }
            Edit::Graft { at, from } => {
                if let (Some(path), Some(source)) = (pick(at, &all), pick(from, &all)) {
                    let copy = node(&self.document, &source).cloned();
                    if let (Some(copy), Some(slot)) = (copy, node_mut(&mut self.document, &path)) {
                        *slot = copy;
                    }
                }
            }
            Edit::Insert { at, key, value } => {
                let objects: Vec<Vec<Step>> = std::iter::once(Vec::new())
                    .chain(all.iter().cloned())
                    .filter(|p| node(&self.document, p).is_some_and(Value::is_object))
                    .collect();
                let path = objects[at % objects.len()].clone();
                let choices = vocabulary.len() + EXTREMES.len();
                let value = match value % choices {
                    v if v < vocabulary.len() => vocabulary[v].clone(),
                    v => self.raw(EXTREMES[v - vocabulary.len()].to_string()),
                };
                if let Some(Value::Object(members)) = node_mut(&mut self.document, &path) {
                    members.insert(KEYS[key].to_string(), value);
                }
            }
        }
    }

    /// The document as bytes, markers replaced by their raw text.
    fn write(&self) -> Vec<u8> {
        let mut text = self.document.to_string();
        for (i, raw) in self.raw.iter().enumerate() {
            text = text.replace(&format!("\"\\u0001raw{i}\""), raw);
        }
        text.into_bytes()
    }
}

impl Case {
    fn input(&self, seeds: &[Value], vocabulary: &[Value]) -> Vec<u8> {
        let mut draft = Draft {
            document: seeds[self.seed].clone(),
            raw: Vec::new(),
        };
        for edit in &self.edits {
            draft.apply(edit, vocabulary);
        }
        let mut bytes = draft.write();
        for edit in &self.byte_edits {
            let at = |at: usize, len: usize| at % (len + 1);
            match *edit {
                ByteEdit::Truncate { at: a } => bytes.truncate(at(a, bytes.len())),
                ByteEdit::Flip { at: a, bit } => {
                    if !bytes.is_empty() {
                        let i = a % bytes.len();
                        bytes[i] ^= 1 << bit;
                    }
                }
                ByteEdit::Insert { at: a, byte } => bytes.insert(at(a, bytes.len()), byte),
                ByteEdit::Delete { at: a, len } => {
                    let start = at(a, bytes.len());
                    let end = (start + len).min(bytes.len());
                    bytes.drain(start..end);
                }
            }
        }
        bytes
    }
}

// ---------------------------------------------------------------------------
// Tests

fn env_number(name: &str, default: u64) -> u64 {
    match std::env::var(name) {
        Ok(text) => text
            .parse()
            .unwrap_or_else(|_| panic!("{name}={text:?} is not a whole number")),
        Err(_) => default,
    }
}

/// Writes a failing input where `regressions_keep_the_promises` finds it.
fn record(input: &[u8]) -> PathBuf {
    let mut hasher = DefaultHasher::new();
    input.hash(&mut hasher);
    let path = corpus_dir()
        .join("regressions")
        .join(format!("found-{:016x}.json", hasher.finish()));
    fs::write(&path, input).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    path
}

#[derive(Debug, Default)]
struct Tally {
    cases: u64,
    malformed: u64,
    invalid: u64,
    unsolvable: u64,
    solved: u64,
    known_open: u64,
}

#[test]
fn mutated_jobs_keep_the_promises() {
    let budget = Duration::from_secs(env_number("MOTION_DESIGN_FUZZ_SECONDS", 20));
    let max_cases = env_number("MOTION_DESIGN_FUZZ_CASES", 200_000);
    let base_seed = match std::env::var("MOTION_DESIGN_FUZZ_SEED").as_deref() {
        Ok("random") => std::time::SystemTime::now()
            .duration_since(std::time::UNIX_EPOCH)
            .map_or(12, |d| d.as_nanos() as u64),
        Ok(text) => text
            .parse()
            .unwrap_or_else(|_| panic!("MOTION_DESIGN_FUZZ_SEED={text:?}: a number or random")),
        Err(_) => 12,
    };
    let seeds = seeds();
    let vocabulary = vocabulary();
    let strategy = case(seeds.len());
    let started = Instant::now();
    let tally = std::cell::RefCell::new(Tally::default());

    // Rounds of a few cases each, so that the time budget is checked often;
    // each round has its own seed, derived from the base one.
    const ROUND: u32 = 32;
    let mut round = 0u64;
    while started.elapsed() < budget && tally.borrow().cases < max_cases {
        let mut runner = TestRunner::new(Config {
            cases: ROUND,
            rng_seed: RngSeed::Fixed(base_seed.wrapping_add(round)),
            failure_persistence: None,
            max_shrink_time: 120_000,
            max_shrink_iters: 4096,
            ..Config::default()
        });
        let outcome = runner.run(&strategy, |case| {
            let input = case.input(&seeds, &vocabulary);
            let result = check_job(&input);
            let mut tally = tally.borrow_mut();
            tally.cases += 1;
            match result {
                Ok(Outcome::Malformed) => tally.malformed += 1,
                Ok(Outcome::Invalid) => tally.invalid += 1,
                Ok(Outcome::Unsolvable) => tally.unsolvable += 1,
                Ok(Outcome::Solved) => tally.solved += 1,
                Err(failure) if known_open(&input, &failure) => tally.known_open += 1,
                Err(failure) => return Err(TestCaseError::fail(failure)),
            }
            Ok(())
        });
        if let Err(error) = outcome {
            match error {
                TestError::Fail(reason, case) => {
                    let input = minimize(case.input(&seeds, &vocabulary));
                    let path = record(&input);
                    panic!(
                        "seed {base_seed} round {round}: {reason}\nshrunk input written to {}:\n{}",
                        path.display(),
                        String::from_utf8_lossy(&input)
                    );
                }
                TestError::Abort(reason) => panic!("the fuzzer stopped: {reason}"),
            }
        }
        round += 1;
    }
    let tally = tally.into_inner();
    eprintln!(
        "fuzz_jobs: seed {base_seed}, {:.1} s: {tally:?}",
        started.elapsed().as_secs_f64()
    );
    // The mutations must reach every stage, or the run checked little.
    assert!(
        tally.malformed > 0 && tally.invalid > 0 && tally.solved > 0,
        "the fuzzer did not reach every stage: {tally:?}"
    );
}

/// Every file of `dir` (all of them, or only `*.json`) through `check_job`:
/// how many solved, and of how many.
fn check_files(dir: &Path, only_json: bool) -> (usize, usize) {
    let files = files_in(dir, only_json);
    let mut solved = 0;
    for path in &files {
        let input = fs::read(path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
        match check_job(&input) {
            Ok(Outcome::Solved) => solved += 1,
            Ok(_) => {}
            Err(failure) if known_open(&input, &failure) => {}
            Err(failure) => panic!("{}: {failure}", path.display()),
        }
    }
    (solved, files.len())
}

#[test]
fn seed_corpus_keeps_the_promises() {
    let (solved, files) = check_files(&corpus_dir(), true);
    // The examples are valid jobs; mutations of them start at the solver.
    assert!(solved >= files / 2, "only {solved} of {files} seeds solve");
}

#[test]
fn libfuzzer_corpus_keeps_the_promises() {
    // What `cargo fuzz` found and kept (fuzz/corpus/job), replayed without it.
    let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("fuzz/corpus/job");
    let (solved, files) = check_files(&dir, false);
    eprintln!("fuzz/corpus/job: {solved} of {files} inputs solve");
    assert!(
        solved > 0,
        "none of the {files} inputs of {} solve",
        dir.display()
    );
}

fn check_regressions(open: bool) {
    let dir = corpus_dir().join("regressions");
    let mut failures = Vec::new();
    for path in files_in(&dir, true) {
        let name = path.file_name().and_then(|n| n.to_str()).unwrap_or("");
        if OPEN.iter().any(|(open_name, _)| *open_name == name) != open {
            continue;
        }
        let input = fs::read(&path).expect("a regression file");
        if let Err(failure) = check_job(&input) {
            failures.push(format!("{name}: {failure}"));
        }
    }
    assert!(failures.is_empty(), "{}", failures.join("\n"));
}

#[test]
fn regressions_keep_the_promises() {
    check_regressions(false);
}

#[test]
fn every_open_regression_is_a_file() {
    let dir = corpus_dir().join("regressions");
    for (name, reason) in OPEN {
        assert!(dir.join(name).is_file(), "{name} ({reason}) is missing");
    }
}

#[test]
fn the_checks_see_what_they_look_for() {
    // The walk finds NaN as serde writes it.
    let result = json!({"samples": [{"time": 0, "translation": [0, null, 0]}], "a/b": [1]});
    assert_eq!(
        first_non_finite(&result).as_deref(),
        Some("/samples/0/translation/1")
    );
    assert_eq!(first_non_finite(&json!({"a/b": [1.5, "x"]})), None);
    // Pointers: present places, and a missing member of a present object.
    let job = json!({"body": {"points": []}, "keys": [{"time": 0}]});
    assert!(fuzz_support::names_a_place(&job, ""));
    assert!(fuzz_support::names_a_place(&job, "/keys/0/time"));
    assert!(fuzz_support::names_a_place(&job, "/period"));
    assert!(!fuzz_support::names_a_place(&job, "/keys/1/time"));
    assert!(!fuzz_support::names_a_place(&job, "/energy/e1"));
    assert!(!fuzz_support::names_a_place(&job, "keys"));
    // Repeated member names make pointers ambiguous, at any depth.
    assert!(fuzz_support::unique_keys(
        br#"{"a": [{"b": 1, "c": 1}], "b": 2}"#
    ));
    assert!(!fuzz_support::unique_keys(br#"{"a": [{"b": 1, "b": 1}]}"#));
    assert!(!fuzz_support::unique_keys(b"{"));
    // The mutator's raw text reaches the bytes.
    let mut draft = Draft {
        document: json!({"period": 1}),
        raw: Vec::new(),
    };
    draft.apply(&Edit::Number { at: 0, extreme: 18 }, &vocabulary());
    draft.apply(&Edit::Repeat { at: 0 }, &vocabulary());
    assert_eq!(
        String::from_utf8(draft.write()).unwrap(),
        r#"{"period":1e309,"period":1e309}"#
    );
}

/// Found by this fuzzer: serde_json calls these shapes bad syntax, but in a
/// well-formed document they are bad values at their pointer.
#[test]
fn wrong_shapes_in_well_formed_json_are_invalid_at_their_pointer() {
    use motion_design::schema::parse_job;
    let job = |translation: &str, output: &str| {
        format!(
            r#"{{"body": {{"points": [[1, 0, 0], [0, 1, 0], [0, 0, 1]]}},
                "keys": [{{"time": 0, "rotation": {{"axis": [0, 0, 1], "angle": 0}},
                           "translation": {translation}}},
                         {{"time": 1, "rotation": {{"axis": [0, 0, 1], "angle": 1}},
                           "translation": [1, 0, 0]}}],
                "output": {output}}}"#
        )
    };
    let limits = fuzz_support::limits();
    assert!(parse_job(job("[0, 0, 0]", "{}").as_bytes(), &limits).is_ok());
    for (document, pointer) in [
        (job("[0, 0, 0, 0]", "{}"), "/keys/0/translation"),
        (job("[0, 0, 0]", r#"{"format": 0}"#), "/output/format"),
        (job("[0, 0, 0]", r#"{"format": []}"#), "/output/format"),
    ] {
        let problem = parse_job(document.as_bytes(), &limits).expect_err("an invalid job");
        assert_eq!(
            (problem.status, problem.errors.len()),
            (422, 1),
            "{document}"
        );
        assert_eq!(problem.errors[0].pointer, pointer, "{document}");
    }
    // Still bad syntax when the document is not JSON after all.
    let broken = job("[0, 0, 0, 0 x", "{}");
    let problem = parse_job(broken.as_bytes(), &limits).expect_err("not JSON");
    assert_eq!(problem.status, 400, "{broken}");
}
