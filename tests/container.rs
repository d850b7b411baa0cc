//! What the container image relies on, checked against the code: no engine
//! runs here to build the image, so its contract with the binary is tested.

use std::net::SocketAddr;
use std::process::Command;

use clap::Args;
use motion_design::service::{Config, HealthcheckArgs};

const BINARY: &str = env!("CARGO_BIN_EXE_motion-design");
const DOCKERFILE: &str = include_str!("../Dockerfile");
const DOCKERIGNORE: &str = include_str!("../.dockerignore");

/// The instructions of the final stage, continuation lines joined.
fn final_stage() -> Vec<(String, String)> {
    let joined = DOCKERFILE.replace("\\\n", " ");
    let instructions: Vec<(String, String)> = joined
        .lines()
        .map(str::trim)
        .filter(|l| !l.is_empty() && !l.starts_with('#'))
        .filter_map(|l| {
            let (word, rest) = l.split_once(char::is_whitespace)?;
            Some((word.to_uppercase(), rest.trim().to_string()))
        })
        .collect();
    let start = instructions
        .iter()
        .rposition(|(word, _)| word == "FROM")
        .expect("a FROM line");
    instructions[start..].to_vec()
}

fn instruction(word: &str) -> String {
    final_stage()
        .into_iter()
        .find(|(w, _)| w == word)
        .unwrap_or_else(|| panic!("the final stage has {word}"))
        .1
}

/// An exec-form JSON array.
fn exec_form(text: &str) -> Vec<String> {
    serde_json::from_str(text).unwrap_or_else(|e| panic!("{text} is exec form: {e}"))
}

fn env_names(command: clap::Command) -> Vec<String> {
    command
        .get_arguments()
        .filter_map(|a| a.get_env().map(|e| e.to_string_lossy().into_owned()))
        .collect()
}

#[test]
fn entrypoint_is_the_binary_in_exec_form_and_runs_serve() {
    let entrypoint = exec_form(&instruction("ENTRYPOINT"));
    let binary_name = std::path::Path::new(BINARY)
        .file_name()
        .unwrap()
        .to_str()
        .unwrap();
    assert!(
        entrypoint[0].ends_with(&format!("/{binary_name}")),
        "{entrypoint:?}"
    );
    let copy = instruction("COPY");
    assert!(
        copy.ends_with(&entrypoint[0]),
        "the binary is copied to {copy}"
    );
    assert!(copy.contains(&format!("target/release/{binary_name}")));
    assert_eq!(exec_form(&instruction("CMD")), vec!["serve"]);
}

#[test]
fn listen_address_comes_from_the_variable_the_server_reads() {
    let env = instruction("ENV");
    let (name, value) = env.split_once('=').expect("ENV NAME=value");
    let names = env_names(Config::augment_args(clap::Command::new("serve")));
    assert!(
        names.contains(&name.to_string()),
        "{name} is one of {names:?}"
    );
    assert_eq!(name, "MOTION_DESIGN_LISTEN");
    let address: SocketAddr = value.parse().expect("a socket address");
    assert!(
        address.ip().is_unspecified(),
        "reachable from outside the container"
    );
    let exposed: u16 = instruction("EXPOSE").parse().expect("one port");
    assert_eq!(address.port(), exposed);
}

#[test]
fn healthcheck_uses_the_subcommand_on_the_exposed_port() {
    let check = instruction("HEALTHCHECK");
    let command = check
        .split_once("CMD")
        .expect("HEALTHCHECK ... CMD")
        .1
        .trim();
    let argv = exec_form(command);
    assert_eq!(argv[0], exec_form(&instruction("ENTRYPOINT"))[0]);
    assert_eq!(argv[1], "healthcheck");
    let exposed = instruction("EXPOSE");
    let url = argv
        .iter()
        .skip_while(|a| *a != "--url")
        .nth(1)
        .expect("--url");
    assert!(url.contains(&format!(":{exposed}/healthz")), "{url}");
    // The flag exists, and the subcommand fails when nothing answers.
    let names: Vec<String> = HealthcheckArgs::augment_args(clap::Command::new("healthcheck"))
        .get_arguments()
        .filter_map(|a| a.get_long().map(str::to_string))
        .collect();
    assert!(names.contains(&"url".to_string()), "{names:?}");
    let status = Command::new(BINARY)
        .args(["healthcheck", "--url", "http://127.0.0.1:9/healthz"])
        .status()
        .expect("the binary runs");
    assert!(!status.success(), "no server on port 9");
}

#[test]
fn the_image_runs_as_a_non_root_user_and_keeps_target_out() {
    let user = instruction("USER");
    assert!(user != "root" && user != "0", "{user}");
    assert!(
        DOCKERIGNORE
            .lines()
            .any(|l| l.trim().trim_end_matches('/') == "target")
    );
}
