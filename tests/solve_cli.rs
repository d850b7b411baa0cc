//! `motion-design solve` as a person runs it: the job from a file or stdin,
//! the result alone on stdout, refusals as a problem document on stderr
//! with exit code 2.

use std::io::Write;
use std::path::PathBuf;
use std::process::{Command, Output, Stdio};

use serde_json::{Value, json};

mod common;
use common::example;

const BINARY: &str = env!("CARGO_BIN_EXE_motion-design");

fn command() -> Command {
    let mut command = Command::new(BINARY);
    command.env_remove("RUST_LOG");
    command
}

/// Runs `motion-design solve ARGS` with `stdin` as its standard input.
fn solve_stdin(args: &[&str], stdin: &[u8]) -> Output {
    let mut child = command()
        .arg("solve")
        .args(args)
        .stdin(Stdio::piped())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .expect("the binary starts");
    child
        .stdin
        .take()
        .expect("stdin")
        .write_all(stdin)
        .expect("job written");
    child.wait_with_output().expect("the binary ends")
}

/// A job file that removes itself when dropped.
struct JobFile(PathBuf);

impl JobFile {
    fn new(name: &str, contents: &[u8]) -> JobFile {
        let path =
            std::env::temp_dir().join(format!("motion-design-{}-{name}.json", std::process::id()));
        std::fs::write(&path, contents).expect("job file written");
        JobFile(path)
    }
}

impl Drop for JobFile {
    fn drop(&mut self) {
        let _ = std::fs::remove_file(&self.0);
    }
}

/// The problem document: the last line of stderr (any log lines come before it).
fn problem(output: &Output) -> Value {
    let stderr = String::from_utf8_lossy(&output.stderr);
    let last = stderr
        .lines()
        .rev()
        .find(|l| !l.trim().is_empty())
        .unwrap_or("");
    serde_json::from_str(last)
        .unwrap_or_else(|e| panic!("stderr is not a problem document ({e}): {stderr}"))
}

fn pointers(problem: &Value) -> Vec<String> {
    problem["errors"]
        .as_array()
        .map(|errors| {
            errors
                .iter()
                .map(|e| e["pointer"].as_str().expect("a pointer").to_string())
                .collect()
        })
        .unwrap_or_default()
}

/// Refuses `job` through stdin: exit code 2, nothing on stdout, a 422 problem
/// on stderr; returns its pointers.
fn refused(job: &Value) -> Vec<String> {
    let output = solve_stdin(&[], job.to_string().as_bytes());
    assert_eq!(output.status.code(), Some(2), "{output:?}");
    assert!(
        output.stdout.is_empty(),
        "stdout: {}",
        String::from_utf8_lossy(&output.stdout)
    );
    let problem = problem(&output);
    assert_eq!(problem["status"], 422, "{problem}");
    assert_eq!(
        problem["type"],
        motion_design::schema::problem_type::INVALID_JOB
    );
    pointers(&problem)
}

fn set(mut job: Value, pointer: &str, value: Value) -> Value {
    *job.pointer_mut(pointer)
        .unwrap_or_else(|| panic!("{pointer} exists")) = value;
    job
}

#[test]
fn non_increasing_times_are_refused() {
    assert_eq!(
        refused(&set(example(), "/keys/2/time", json!(1.0))),
        ["/keys/2/time"]
    );
}

#[test]
fn fewer_than_two_keys_are_refused() {
    let one = set(example(), "/keys", json!([example()["keys"][0]]));
    assert_eq!(refused(&one), ["/keys"]);
}

#[test]
fn a_non_unit_quaternion_is_refused() {
    assert_eq!(
        refused(&set(example(), "/keys/0/rotation/w", json!(1.1))),
        ["/keys/0/rotation"]
    );
}

#[test]
fn a_matrix_that_is_no_rotation_is_refused() {
    let reflection = json!([[0, 1, 0], [1, 0, 0], [0, 0, 1]]);
    assert_eq!(
        refused(&set(example(), "/keys/1/rotation/matrix", reflection)),
        ["/keys/1/rotation/matrix"]
    );
}

#[test]
fn a_rank_deficient_body_is_refused() {
    let line = json!({"points": [[0, 0, 0], [0, 0, 1], [0, 0, 2]], "weights": [1, 2, 3]});
    assert_eq!(refused(&set(example(), "/body", line)), ["/body/points"]);
}

#[test]
fn out_of_range_sample_times_are_refused() {
    let samples = json!({"times": [0, 2.5, 2.75]});
    assert_eq!(
        refused(&set(example(), "/samples", samples)),
        ["/samples/times/2"]
    );
}

#[test]
fn too_many_nodes_are_refused_and_the_limit_is_configurable() {
    let job = set(
        example(),
        "/discretization/steps_per_interval",
        json!(600_000),
    );
    assert_eq!(refused(&job), ["/discretization"]);
    let output = solve_stdin(&["--max-nodes", "64"], example().to_string().as_bytes());
    assert_eq!(output.status.code(), Some(2));
    assert_eq!(pointers(&problem(&output)), ["/discretization"]);
    let output = command()
        .args(["solve", "--max-nodes", "not-a-number"])
        .output()
        .expect("runs");
    assert_eq!(
        output.status.code(),
        Some(2),
        "a bad command line is a usage error"
    );
}

#[test]
fn too_many_samples_are_refused() {
    let job = set(example(), "/samples/count", json!(100_001));
    assert_eq!(refused(&job), ["/samples/count"]);
    let output = solve_stdin(&["--max-samples", "100"], example().to_string().as_bytes());
    assert_eq!(output.status.code(), Some(2));
    assert_eq!(pointers(&problem(&output)), ["/samples/count"]);
}

#[test]
fn a_closed_motion_without_period_is_refused() {
    assert_eq!(
        refused(&set(example(), "/closed", json!(true))),
        ["/period"]
    );
}

#[test]
fn an_unknown_field_is_refused() {
    let mut job = example();
    job["output"]["feature_path"] = json!(true);
    assert_eq!(refused(&job), ["/output/feature_path"]);
}

#[test]
fn a_wrong_type_is_refused() {
    assert_eq!(
        refused(&set(example(), "/keys/0/translation/1", json!("0"))),
        ["/keys/0/translation/1"]
    );
}

#[test]
fn a_negative_weight_is_refused() {
    assert_eq!(
        refused(&set(example(), "/keys/2/weight", json!(-50))),
        ["/keys/2/weight"]
    );
    assert_eq!(
        refused(&set(example(), "/body/weights/3", json!(-2))),
        ["/body/weights/3"]
    );
}

#[test]
fn zero_energies_are_refused() {
    assert_eq!(
        refused(&set(example(), "/energy", json!({"e2": 0, "e1": 0}))),
        ["/energy"]
    );
}

#[test]
fn all_problems_come_at_once() {
    let job = set(example(), "/keys/2/time", json!(0.5));
    let job = set(job, "/keys/0/rotation/w", json!(3));
    let job = set(job, "/energy/e1", json!(-1));
    assert_eq!(
        refused(&job),
        ["/energy/e1", "/keys/0/rotation", "/keys/2/time"]
    );
}

#[test]
fn malformed_json_exits_2_with_a_400_problem() {
    for stdin in [&b"{\"body\": "[..], b"", b"\xff\xfe"] {
        let output = solve_stdin(&[], stdin);
        assert_eq!(output.status.code(), Some(2));
        assert!(output.stdout.is_empty());
        let problem = problem(&output);
        assert_eq!(problem["status"], 400);
        assert_eq!(
            problem["type"],
            motion_design::schema::problem_type::MALFORMED_JSON
        );
    }
}

#[test]
fn a_job_file_and_dash_read_like_stdin() {
    let bad = set(example(), "/keys/1/time", json!(0));
    let file = JobFile::new("bad", bad.to_string().as_bytes());
    let output = command()
        .arg("solve")
        .arg(&file.0)
        .stdin(Stdio::null())
        .output()
        .expect("runs");
    assert_eq!(output.status.code(), Some(2));
    assert_eq!(pointers(&problem(&output)), ["/keys/1/time"]);
    let output = solve_stdin(&["-"], bad.to_string().as_bytes());
    assert_eq!(output.status.code(), Some(2));
    assert_eq!(pointers(&problem(&output)), ["/keys/1/time"]);
}

#[test]
fn a_missing_file_is_an_io_error_with_exit_code_1() {
    let output = command()
        .args(["solve", "/nonexistent/motion-design/job.json"])
        .output()
        .expect("runs");
    assert_eq!(output.status.code(), Some(1));
    assert!(output.stdout.is_empty());
    let stderr = String::from_utf8_lossy(&output.stderr);
    assert!(
        stderr.contains("/nonexistent/motion-design/job.json"),
        "{stderr}"
    );
}

#[test]
fn logs_never_reach_stdout() {
    let bad = set(example(), "/keys/1/time", json!(0));
    let output = command()
        .arg("solve")
        .env("RUST_LOG", "trace")
        .stdin(Stdio::piped())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .and_then(|mut child| {
            child
                .stdin
                .take()
                .expect("stdin")
                .write_all(bad.to_string().as_bytes())?;
            child.wait_with_output()
        })
        .expect("runs");
    assert_eq!(output.status.code(), Some(2));
    assert!(output.stdout.is_empty());
    assert_eq!(pointers(&problem(&output)), ["/keys/1/time"]);
}

/// Solves `job` through stdin: exit code 0, one JSON document on stdout.
fn solved(output: &Output) -> Value {
    assert_eq!(
        output.status.code(),
        Some(0),
        "stderr: {}",
        String::from_utf8_lossy(&output.stderr)
    );
    let stdout = String::from_utf8(output.stdout.clone()).expect("UTF-8");
    assert_eq!(
        stdout.lines().count(),
        1,
        "one line of JSON and nothing else"
    );
    serde_json::from_str(&stdout).expect("stdout is the result document")
}

#[test]
fn the_issues_example_solves_with_only_the_result_on_stdout() {
    let output = solve_stdin(&[], example().to_string().as_bytes());
    let result = solved(&output);
    assert!(output.stderr.is_empty(), "no logs at the default level");
    assert_eq!(result["convergence"]["reason"], "tolerance");
    assert_eq!(result["convergence"]["converged"], true);
    assert_eq!(result["samples"].as_array().map(Vec::len), Some(101));
    assert_eq!(result["discretization"]["nodes"], 65);
    assert!(result.get("nodes").is_none() && result.get("feature_paths").is_none());
}

#[test]
fn a_job_file_gives_the_same_motion_as_stdin() {
    let job = set(example(), "/samples", json!({"rate": 10}));
    let file = JobFile::new("good", job.to_string().as_bytes());
    let from_file = command()
        .arg("solve")
        .arg(&file.0)
        .stdin(Stdio::null())
        .output()
        .expect("runs");
    let from_stdin = solve_stdin(&["-"], job.to_string().as_bytes());
    let (from_file, from_stdin) = (solved(&from_file), solved(&from_stdin));
    assert_eq!(from_file["samples"], from_stdin["samples"]);
    assert_eq!(from_file["energy"], from_stdin["energy"]);
    assert_eq!(from_file["samples"].as_array().map(Vec::len), Some(26));
}

#[test]
fn info_logs_go_to_stderr_while_stdout_stays_clean() {
    let output = command()
        .arg("solve")
        .env("RUST_LOG", "debug")
        .stdin(Stdio::piped())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .and_then(|mut child| {
            child
                .stdin
                .take()
                .expect("stdin")
                .write_all(example().to_string().as_bytes())?;
            child.wait_with_output()
        })
        .expect("runs");
    let result = solved(&output);
    assert_eq!(result["convergence"]["reason"], "tolerance");
    let stderr = String::from_utf8_lossy(&output.stderr);
    assert!(stderr.contains("progress phase=Newton"), "{stderr}");
    assert!(!stderr.contains('\u{1b}'), "no colour codes in a pipe");
}

#[test]
// 0.7071 is 1/sqrt(2) rounded on purpose: the rounding is what is tested.
#[allow(clippy::approx_constant)]
fn a_rounded_quaternion_is_solved_with_a_warning_on_stderr_and_in_the_result() {
    let job = set(
        example(),
        "/keys/0/rotation",
        json!({"w": 0.7071, "x": 0, "y": 0, "z": 0.7071}),
    );
    let output = solve_stdin(&["-"], job.to_string().as_bytes());
    assert!(output.status.success(), "{output:?}");
    let result: Value = serde_json::from_slice(&output.stdout).expect("the result");
    assert_eq!(result["warnings"][0]["pointer"], "/keys/0/rotation");
    let stderr = String::from_utf8_lossy(&output.stderr);
    assert!(stderr.contains("normalized"), "{stderr}");
}

#[test]
fn a_huge_period_exits_2_instead_of_answering_null_samples() {
    let job = set(
        set(example(), "/closed", json!(true)),
        "/period",
        json!(1e160),
    );
    assert_eq!(refused(&job), ["/period"]);
}
