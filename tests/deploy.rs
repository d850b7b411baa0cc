//! The deployment files against the code they deploy: `compose.yaml` and
//! `deploy/kubernetes/` name only settings the server has, probe the routes
//! it serves, and keep the properties the README promises. (Their schemas are
//! checked in CI by `.ci/kubernetes`; no container engine or cluster runs here.)

use serde_yaml_ng::Value;

const COMPOSE: &str = include_str!("../compose.yaml");
const KUBERNETES: &str = include_str!("../deploy/kubernetes/motion-design.yaml");
const CONFIG_SOURCE: &str = include_str!("../src/service/config.rs");

fn documents(text: &str) -> Vec<Value> {
    serde_yaml_ng::Deserializer::from_str(text)
        .map(|document| serde::Deserialize::deserialize(document).expect("valid YAML"))
        .collect()
}

/// Every `MOTION_DESIGN_*` variable a file sets is one the server reads.
fn assert_known_variables(names: impl IntoIterator<Item = String>) {
    for name in names {
        if name.starts_with("MOTION_DESIGN_") {
            assert!(
                CONFIG_SOURCE.contains(&format!("env = \"{name}\"")),
                "{name} is not a setting of the server"
            );
        }
    }
}

#[test]
fn compose_runs_redis_and_two_replicas_with_healthchecks() {
    let compose = &documents(COMPOSE)[0];
    let services = &compose["services"];
    assert!(services["redis"]["healthcheck"]["test"].is_sequence());
    let service = &services["motion-design"];
    assert_eq!(service["deploy"]["replicas"], 2);
    let probe = format!("{:?}", service["healthcheck"]["test"]);
    assert!(
        probe.contains("healthcheck") && probe.contains("/readyz"),
        "{probe}"
    );
    let environment = service["environment"].as_mapping().unwrap();
    assert!(environment.contains_key("MOTION_DESIGN_REDIS_URL"));
    assert_known_variables(
        environment
            .keys()
            .map(|key| key.as_str().unwrap().to_owned()),
    );
}

#[test]
fn the_deployment_probes_and_confines_the_server() {
    let documents = documents(KUBERNETES);
    let kinds: Vec<&str> = documents
        .iter()
        .map(|d| d["kind"].as_str().unwrap())
        .collect();
    assert_eq!(kinds, ["Deployment", "Service", "PodDisruptionBudget"]);
    let pod = &documents[0]["spec"]["template"]["spec"];
    assert_eq!(pod["securityContext"]["runAsNonRoot"], true);
    // The image's numeric USER (Dockerfile), so runAsNonRoot can be verified.
    assert_eq!(pod["securityContext"]["runAsUser"], 65532);
    let container = &pod["containers"][0];
    let security = &container["securityContext"];
    assert_eq!(security["readOnlyRootFilesystem"], true);
    assert_eq!(security["allowPrivilegeEscalation"], false);
    assert_eq!(container["readinessProbe"]["httpGet"]["path"], "/readyz");
    assert_eq!(container["livenessProbe"]["httpGet"]["path"], "/healthz");
    assert!(container["resources"]["requests"]["cpu"].is_string());
    assert!(container["resources"]["requests"]["memory"].is_string());
    let variables = container["env"].as_sequence().unwrap();
    assert_known_variables(
        variables
            .iter()
            .map(|v| v["name"].as_str().unwrap().to_owned()),
    );
    // The grace period outlasts the drain, so running jobs are handed over.
    let drain = variables
        .iter()
        .find(|v| v["name"] == "MOTION_DESIGN_DRAIN_TIMEOUT")
        .and_then(|v| v["value"].as_str())
        .and_then(|v| v.strip_suffix('s'))
        .and_then(|v| v.parse::<u64>().ok())
        .unwrap();
    assert!(pod["terminationGracePeriodSeconds"].as_u64().unwrap() > drain);
    assert_eq!(documents[2]["spec"]["minAvailable"], 1);
}

#[test]
fn the_image_user_is_numeric() {
    let dockerfile = include_str!("../Dockerfile");
    let user = dockerfile
        .lines()
        .find_map(|line| line.strip_prefix("USER "))
        .unwrap()
        .trim();
    assert_eq!(user, "65532:65532");
}
