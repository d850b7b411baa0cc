//! `motion-design solve` with the export options: `output.format: "gltf"`
//! answers glTF on stdout, `--plot FILE.svg` also draws the motion.

use std::path::PathBuf;
use std::process::{Command, Output};

use serde_json::Value;

const BINARY: &str = env!("CARGO_BIN_EXE_motion-design");

fn example(name: &str) -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .join("examples")
        .join(name)
}

fn solve(args: &[&std::ffi::OsStr]) -> Output {
    Command::new(BINARY)
        .env_remove("RUST_LOG")
        .arg("solve")
        .args(args)
        .output()
        .expect("the binary runs")
}

/// A file path in the temporary folder, removed when dropped.
struct TempPath(PathBuf);

impl TempPath {
    fn new(name: &str) -> TempPath {
        TempPath(std::env::temp_dir().join(format!("motion-design-{}-{name}", std::process::id())))
    }
}

impl Drop for TempPath {
    fn drop(&mut self) {
        let _ = std::fs::remove_file(&self.0);
    }
}

#[test]
fn the_export_demo_answers_gltf_and_draws_its_picture() {
    let picture = TempPath::new("demo.svg");
    let output = solve(&[
        example("export-demo.json").as_os_str(),
        "--plot".as_ref(),
        picture.0.as_os_str(),
    ]);
    assert!(
        output.status.success(),
        "{}",
        String::from_utf8_lossy(&output.stderr)
    );
    let gltf: Value = serde_json::from_slice(&output.stdout).expect("glTF JSON on stdout");
    assert_eq!(gltf["asset"]["version"], "2.0");
    assert_eq!(gltf["animations"][0]["name"], "motion");
    let svg = std::fs::read_to_string(&picture.0).expect("the picture is written");
    let document = roxmltree::Document::parse(&svg).expect("well-formed SVG");
    assert_eq!(document.root_element().tag_name().name(), "svg");
}

#[test]
fn a_picture_that_cannot_be_written_fails_the_run_with_nothing_on_stdout() {
    let output = solve(&[
        example("export-demo.json").as_os_str(),
        "--plot".as_ref(),
        "/nonexistent-folder/picture.svg".as_ref(),
    ]);
    assert_eq!(output.status.code(), Some(1));
    assert!(output.stdout.is_empty(), "all or nothing");
    let stderr = String::from_utf8_lossy(&output.stderr);
    assert!(
        stderr.contains("/nonexistent-folder/picture.svg"),
        "{stderr}"
    );
}

#[test]
fn an_unknown_format_is_a_usage_error_at_its_pointer() {
    let job = TempPath::new("bad-format.json");
    let mut document: Value = serde_json::from_str(
        &std::fs::read_to_string(example("export-demo.json")).expect("example"),
    )
    .expect("JSON");
    document["output"]["format"] = "svg".into();
    std::fs::write(&job.0, document.to_string()).expect("job written");
    let output = solve(&[job.0.as_os_str()]);
    assert_eq!(output.status.code(), Some(2));
    let stderr = String::from_utf8_lossy(&output.stderr);
    let problem: Value = serde_json::from_str(stderr.lines().last().expect("a problem"))
        .expect("a problem document");
    assert_eq!(problem["errors"][0]["pointer"], "/output/format");
}
