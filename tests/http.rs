//! The service end to end: the real server on a loopback port, spoken to
//! with a real HTTP client, every response checked against `api/openapi.yaml`.
//!
//! The contract test is of the "validate real responses" kind: the committed
//! spec is parsed, every route and method in it is probed on the running
//! server (and every other method must be refused with 405), and every
//! response a test sees is validated against the schema the spec declares
//! for its operation, status and media type.

use std::collections::BTreeSet;
use std::sync::OnceLock;
use std::time::{Duration, Instant};

use motion_design::service::Config;
use reqwest::StatusCode;
use serde_json::{Value, json};

// ---------------------------------------------------------------- the server

#[path = "common/server.rs"]
mod server;
use server::{TestApp, spawn_app, spawn_app_with, test_config};
#[path = "common/busy.rs"]
mod busy;
use busy::slow_job;

/// A response with its body read, checked against the spec on the way.
struct Answer {
    status: StatusCode,
    headers: reqwest::header::HeaderMap,
    text: String,
}

impl Answer {
    fn json(&self) -> Value {
        serde_json::from_str(&self.text).unwrap_or_else(|e| panic!("not JSON ({e}): {}", self.text))
    }

    fn header(&self, name: &str) -> Option<&str> {
        self.headers.get(name).and_then(|v| v.to_str().ok())
    }

    fn content_type(&self) -> &str {
        self.header("content-type").unwrap_or_default()
    }

    fn problem_type(&self) -> String {
        self.json()["type"].as_str().unwrap_or_default().to_owned()
    }
}

impl TestApp {
    /// Sends a request and validates the response against the spec's
    /// operation `template` (the path with `{id}`, as the spec writes it).
    async fn send(
        &self,
        method: &str,
        path: &str,
        template: &str,
        body: Option<(&str, Vec<u8>)>,
    ) -> Answer {
        self.send_accepting(method, path, template, body, None)
            .await
    }

    /// As `send`, with an `Accept` header when one is given.
    async fn send_accepting(
        &self,
        method: &str,
        path: &str,
        template: &str,
        body: Option<(&str, Vec<u8>)>,
        accept: Option<&str>,
    ) -> Answer {
        let method = reqwest::Method::from_bytes(method.as_bytes()).expect("method");
        let mut request = self.client.request(method.clone(), self.url(path));
        if let Some(accept) = accept {
            request = request.header("accept", accept);
        }
        if let Some((content_type, bytes)) = body {
            request = request.header("content-type", content_type).body(bytes);
        }
        let response = request.send().await.expect("the server answers");
        let answer = Answer {
            status: response.status(),
            headers: response.headers().clone(),
            text: response.text().await.expect("a body"),
        };
        spec().check(method.as_str(), template, &answer);
        answer
    }

    async fn get(&self, path: &str, template: &str) -> Answer {
        self.send("GET", path, template, None).await
    }

    async fn post_json(&self, path: &str, job: &Value) -> Answer {
        let bytes = serde_json::to_vec(job).expect("serializable");
        self.send("POST", path, path, Some(("application/json", bytes)))
            .await
    }

    /// Solves `job` now, asking for `accept`.
    async fn solve_accepting(&self, job: &Value, accept: &str) -> Answer {
        let bytes = serde_json::to_vec(job).expect("serializable");
        self.send_accepting(
            "POST",
            "/v1/motions",
            "/v1/motions",
            Some(("application/json", bytes)),
            Some(accept),
        )
        .await
    }

    async fn job(&self, id: &str) -> Answer {
        self.get(&format!("/v1/jobs/{id}"), "/v1/jobs/{id}").await
    }

    async fn cancel(&self, id: &str) -> Answer {
        self.send(
            "POST",
            &format!("/v1/jobs/{id}/cancel"),
            "/v1/jobs/{id}/cancel",
            None,
        )
        .await
    }

    async fn delete(&self, id: &str) -> Answer {
        self.send("DELETE", &format!("/v1/jobs/{id}"), "/v1/jobs/{id}", None)
            .await
    }

    async fn readiness(&self) -> Answer {
        self.get("/readyz", "/readyz").await
    }

    /// Polls a job until `done` holds for it, or panics after `limit`.
    async fn poll_job(&self, id: &str, limit: Duration, done: impl Fn(&Value) -> bool) -> Value {
        let started = Instant::now();
        loop {
            let answer = self.job(id).await;
            assert_eq!(answer.status, StatusCode::OK, "{}", answer.text);
            let job = answer.json();
            if done(&job) {
                return job;
            }
            assert!(started.elapsed() < limit, "job never got there: {job}");
            tokio::time::sleep(Duration::from_millis(20)).await;
        }
    }

    /// Waits until the pool runs `running` jobs.
    async fn wait_running(&self, running: u64) {
        let started = Instant::now();
        loop {
            let ready = self.readiness().await.json();
            if ready["running"] == running {
                return;
            }
            assert!(
                started.elapsed() < Duration::from_secs(10),
                "never {running} running: {ready}"
            );
            tokio::time::sleep(Duration::from_millis(10)).await;
        }
    }
}

// ---------------------------------------------------------------- jobs

/// The job of the solver-core issue, as the spec's example carries it.
fn example_job() -> Value {
    spec().doc["components"]["requestBodies"]["Job"]["content"]["application/json"]["examples"]["threeKeys"]["value"]
        .clone()
}

/// A job whose solve alone takes about 60 MiB (40 001 nodes of about
/// 1.5 KiB each), solved in about half a second.
fn big_job() -> Value {
    json!({
        "body": {"points": [[0.6, 0, 0], [-0.6, 0, 0], [0, 0.25, 0], [0, 0, 0.9]]},
        "keys": [
            {"time": 0.0, "rotation": {"w": 1, "x": 0, "y": 0, "z": 0}, "translation": [0, 0, 0]},
            {"time": 1.0, "rotation": {"axis": [0, 0, 1], "angle": 2.5}, "translation": [1, 0, 0]},
            {"time": 2.0, "rotation": {"axis": [1, 0, 0], "angle": 2.0}, "translation": [2, 1, 0]}
        ],
        "energy": {"e2": 1.0, "e1": 0.1},
        "discretization": {"steps_per_interval": 20000},
        "samples": {"count": 11}
    })
}

// ---------------------------------------------------------------- solving

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_sync_call_answers_with_the_solved_motion() {
    let app = spawn_app().await;
    let answer = app.post_json("/v1/motions", &example_job()).await;
    assert_eq!(answer.status, StatusCode::OK, "{}", answer.text);
    assert_eq!(answer.content_type(), "application/json");
    let result = answer.json();
    assert_eq!(result["samples"].as_array().map(Vec::len), Some(101));
    assert_eq!(result["convergence"]["converged"], true);
    assert_eq!(result["convergence"]["reason"], "tolerance");
    // 32 steps in each of the two key intervals.
    assert_eq!(result["discretization"]["nodes"], 65);

    // Nodes and feature paths only when asked for (and then as the spec says).
    assert!(result.get("nodes").is_none() && result.get("feature_paths").is_none());
    let mut job = example_job();
    job["output"] = json!({"nodes": true, "feature_paths": true});
    let result = app.post_json("/v1/motions", &job).await.json();
    assert_eq!(result["nodes"].as_array().map(Vec::len), Some(65));
    assert_eq!(result["feature_paths"].as_array().map(Vec::len), Some(4));
    app.shut_down(Duration::from_secs(10)).await.unwrap();
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn an_async_job_is_queued_then_polled_to_its_result() {
    let app = spawn_app().await;
    let answer = app.post_json("/v1/jobs", &example_job()).await;
    assert_eq!(answer.status, StatusCode::ACCEPTED, "{}", answer.text);
    let job = answer.json();
    let id = job["id"].as_str().expect("an id").to_owned();
    // A UUIDv7: its time tells a later 404 whether it was issued before a restart.
    assert_eq!(uuid::Uuid::parse_str(&id).unwrap().get_version_num(), 7);
    assert_eq!(job["status"], "queued");
    assert_eq!(
        answer.header("location"),
        Some(format!("/v1/jobs/{id}").as_str())
    );

    let done = app
        .poll_job(&id, Duration::from_secs(20), |job| {
            job["status"] != "queued" && job["status"] != "running"
        })
        .await;
    assert_eq!(done["status"], "succeeded", "{done}");
    assert_eq!(done["result"]["convergence"]["converged"], true);
    let time =
        |field: &str| humantime::parse_rfc3339(done[field].as_str().expect(field)).expect(field);
    assert!(time("created_at") <= time("started_at"));
    assert!(time("started_at") <= time("finished_at"));

    // The same job solved synchronously gives the same motion.
    let sync = app.post_json("/v1/motions", &example_job()).await.json();
    assert_eq!(sync["samples"], done["result"]["samples"]);
    app.shut_down(Duration::from_secs(10)).await.unwrap();
}

// ---------------------------------------------------------------- exports

/// The glTF animation's sample times and translations, read back from its
/// embedded buffer as a tool reads them (accessor -> buffer view -> bytes).
fn gltf_translations(gltf: &Value) -> (Vec<f32>, Vec<[f32; 3]>) {
    use base64::Engine;
    let uri = gltf["buffers"][0]["uri"].as_str().expect("a data URI");
    let data = uri
        .split_once(";base64,")
        .map(|(_, data)| data)
        .expect("base64 data URI");
    let bytes = base64::engine::general_purpose::STANDARD
        .decode(data)
        .expect("base64");
    let floats = |accessor: &Value| -> Vec<f32> {
        let view = &gltf["bufferViews"][accessor["bufferView"].as_u64().unwrap() as usize];
        let start = view["byteOffset"].as_u64().unwrap_or(0) as usize
            + accessor["byteOffset"].as_u64().unwrap_or(0) as usize;
        let width = match accessor["type"].as_str().unwrap() {
            "SCALAR" => 1,
            "VEC3" => 3,
            "VEC4" => 4,
            other => panic!("{other}"),
        };
        let count = accessor["count"].as_u64().unwrap() as usize * width;
        bytes[start..start + 4 * count]
            .chunks_exact(4)
            .map(|b| f32::from_le_bytes([b[0], b[1], b[2], b[3]]))
            .collect()
    };
    let animation = &gltf["animations"][0];
    let channel = animation["channels"]
        .as_array()
        .unwrap()
        .iter()
        .find(|c| c["target"]["path"] == "translation")
        .expect("a translation channel");
    let sampler = &animation["samplers"][channel["sampler"].as_u64().unwrap() as usize];
    let accessor = |i: &Value| &gltf["accessors"][i.as_u64().unwrap() as usize];
    let times = floats(accessor(&sampler["input"]));
    let values = floats(accessor(&sampler["output"]));
    let translations = values.chunks_exact(3).map(|v| [v[0], v[1], v[2]]).collect();
    (times, translations)
}

/// The JSON result's sample translations match the glTF's, to single
/// precision, once glTF's y-up (x, y, z) is turned back into the job's z-up
/// (x, -z, y).
fn assert_same_motion(result: &Value, gltf: &Value) {
    let samples = result["samples"].as_array().expect("samples");
    let (times, translations) = gltf_translations(gltf);
    assert_eq!(times.len(), samples.len());
    let first = samples[0]["time"].as_f64().unwrap();
    for ((sample, time), translation) in samples.iter().zip(&times).zip(&translations) {
        let t = sample["time"].as_f64().unwrap() - first;
        assert!((f64::from(*time) - t).abs() <= 1e-6 * (1.0 + t.abs()));
        let job_frame = [translation[0], -translation[2], translation[1]];
        for (axis, value) in job_frame.iter().enumerate() {
            let expected = sample["translation"][axis].as_f64().unwrap();
            assert!(
                (f64::from(*value) - expected).abs() <= 1e-6 * (1.0 + expected.abs()),
                "{value} vs {expected}"
            );
        }
    }
}

fn assert_svg(answer: &Answer) {
    assert_eq!(answer.status, StatusCode::OK, "{}", answer.text);
    assert_eq!(answer.content_type(), "image/svg+xml");
    let text = answer.text.trim();
    assert!(
        text.contains("<svg") && text.ends_with("</svg>"),
        "{text:.200}"
    );
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_sync_call_answers_in_the_document_accept_prefers() {
    let app = spawn_app().await;
    let json_answer = app
        .solve_accepting(&example_job(), "application/json")
        .await;
    assert_eq!(json_answer.content_type(), "application/json");
    let result = json_answer.json();

    let gltf = app.solve_accepting(&example_job(), "model/gltf+json").await;
    assert_eq!(gltf.status, StatusCode::OK, "{}", gltf.text);
    assert_eq!(gltf.content_type(), "model/gltf+json");
    assert_eq!(gltf.json()["asset"]["version"], "2.0");
    assert_same_motion(&result, &gltf.json());

    assert_svg(&app.solve_accepting(&example_job(), "image/svg+xml").await);
    assert_svg(
        &app.solve_accepting(&example_job(), "text/html, image/*;q=0.9, */*;q=0.1")
            .await,
    );

    // The job's own output.format wins when the client takes anything.
    let mut job = example_job();
    job["output"]["format"] = json!("gltf");
    for accept in ["*/*", "model/*, application/json;q=0.5"] {
        let answer = app.solve_accepting(&job, accept).await;
        assert_eq!(answer.content_type(), "model/gltf+json", "{accept}");
    }
    let answer = app.post_json("/v1/motions", &job).await;
    assert_eq!(answer.content_type(), "model/gltf+json", "no Accept at all");
    assert_same_motion(&result, &answer.json());
    let answer = app.solve_accepting(&job, "application/json").await;
    assert_eq!(answer.json()["samples"], result["samples"]);

    // Nothing acceptable: 406 naming what there is, before any solving.
    let answer = app.solve_accepting(&example_job(), "text/csv").await;
    assert_eq!(answer.status, StatusCode::NOT_ACCEPTABLE);
    assert_eq!(
        answer.problem_type(),
        "urn:motion-design:problem:not-acceptable"
    );
    assert!(
        answer.json()["detail"]
            .as_str()
            .unwrap()
            .contains("model/gltf+json")
    );
    // An invalid job is still 422 whatever the client accepts.
    let mut invalid = example_job();
    invalid["keys"][1]["time"] = json!(-1.0);
    let answer = app.solve_accepting(&invalid, "image/svg+xml").await;
    assert_eq!(answer.status, StatusCode::UNPROCESSABLE_ENTITY);
    app.shut_down(Duration::from_secs(10)).await.unwrap();
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn an_async_job_answers_as_its_output_format_and_draws_its_picture() {
    let app = spawn_app().await;
    let mut job = example_job();
    job["output"]["format"] = json!("gltf");
    let id = app.post_json("/v1/jobs", &job).await.json()["id"]
        .as_str()
        .unwrap()
        .to_owned();
    let result_path = format!("/v1/jobs/{id}/result");
    let plot_path = format!("/v1/jobs/{id}/plot.svg");
    let done = app
        .poll_job(&id, Duration::from_secs(20), |job| {
            job["status"] == "succeeded"
        })
        .await;
    assert_eq!(done["result"]["asset"]["version"], "2.0", "{done}");

    let alone = app.get(&result_path, "/v1/jobs/{id}/result").await;
    assert_eq!(alone.status, StatusCode::OK, "{}", alone.text);
    assert_eq!(alone.content_type(), "model/gltf+json");
    assert_eq!(alone.json(), done["result"]);
    let as_json = app
        .send_accepting(
            "GET",
            &result_path,
            "/v1/jobs/{id}/result",
            None,
            Some("application/json"),
        )
        .await;
    assert_eq!(as_json.content_type(), "application/json");
    assert_same_motion(&as_json.json(), &done["result"]);
    let sync = app
        .solve_accepting(&example_job(), "application/json")
        .await
        .json();
    assert_eq!(as_json.json()["samples"], sync["samples"]);

    assert_svg(&app.get(&plot_path, "/v1/jobs/{id}/plot.svg").await);
    let answer = app
        .send_accepting(
            "GET",
            &plot_path,
            "/v1/jobs/{id}/plot.svg",
            None,
            Some("application/json"),
        )
        .await;
    assert_eq!(answer.status, StatusCode::NOT_ACCEPTABLE);
    app.shut_down(Duration::from_secs(10)).await.unwrap();
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_job_without_a_motion_has_no_result_or_picture_yet() {
    let app = spawn_app_with(Config {
        workers: std::num::NonZeroUsize::new(1),
        ..test_config()
    })
    .await;
    let blocker = app.post_json("/v1/jobs", &slow_job(30_000)).await.json();
    let blocker_id = blocker["id"].as_str().unwrap().to_owned();
    let queued = app.post_json("/v1/jobs", &example_job()).await.json();
    let queued_id = queued["id"].as_str().unwrap().to_owned();
    for (path, template) in [
        (
            format!("/v1/jobs/{queued_id}/result"),
            "/v1/jobs/{id}/result",
        ),
        (
            format!("/v1/jobs/{queued_id}/plot.svg"),
            "/v1/jobs/{id}/plot.svg",
        ),
    ] {
        let answer = app.get(&path, template).await;
        assert_eq!(answer.status, StatusCode::CONFLICT, "{}", answer.text);
        assert_eq!(
            answer.problem_type(),
            "urn:motion-design:problem:no-motion-yet"
        );
        assert!(answer.json()["detail"].as_str().unwrap().contains("queued"));
    }
    // Cancelled before it ran: never a motion. The blocker, cancelled
    // mid-run, has its best motion so far.
    app.cancel(&queued_id).await;
    let answer = app
        .get(
            &format!("/v1/jobs/{queued_id}/plot.svg"),
            "/v1/jobs/{id}/plot.svg",
        )
        .await;
    assert_eq!(answer.status, StatusCode::CONFLICT);
    app.poll_job(&blocker_id, Duration::from_secs(10), |job| {
        job.get("progress").is_some()
    })
    .await;
    app.cancel(&blocker_id).await;
    app.poll_job(&blocker_id, Duration::from_secs(10), |job| {
        job["status"] == "cancelled"
    })
    .await;
    assert_svg(
        &app.get(
            &format!("/v1/jobs/{blocker_id}/plot.svg"),
            "/v1/jobs/{id}/plot.svg",
        )
        .await,
    );
    let unknown = uuid::Uuid::new_v4();
    let answer = app
        .get(
            &format!("/v1/jobs/{unknown}/result"),
            "/v1/jobs/{id}/result",
        )
        .await;
    assert_eq!(answer.status, StatusCode::NOT_FOUND);
    app.shut_down(Duration::from_secs(10)).await.unwrap();
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn finished_jobs_are_forgotten_after_their_retention_time() {
    let app = spawn_app_with(Config {
        job_retention: Duration::from_millis(300),
        ..test_config()
    })
    .await;
    let id = app.post_json("/v1/jobs", &example_job()).await.json()["id"]
        .as_str()
        .unwrap()
        .to_owned();
    app.poll_job(&id, Duration::from_secs(20), |job| {
        job["status"] == "succeeded"
    })
    .await;
    tokio::time::sleep(Duration::from_millis(400)).await;
    let answer = app.job(&id).await;
    assert_eq!(answer.status, StatusCode::NOT_FOUND);
    assert_eq!(
        answer.problem_type(),
        "urn:motion-design:problem:job-not-found"
    );
    let detail = answer.json()["detail"].as_str().unwrap().to_owned();
    assert!(detail.contains("retention time (300ms)"), "{detail}");
    app.shut_down(Duration::from_secs(10)).await.unwrap();
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_long_job_reports_progress_and_stops_when_cancelled() {
    let app = spawn_app().await;
    let job = app.post_json("/v1/jobs", &slow_job(30_000)).await.json();
    let id = job["id"].as_str().unwrap().to_owned();
    let running = app
        .poll_job(&id, Duration::from_secs(10), |job| {
            job.get("progress").is_some()
                || !["queued", "running"].contains(&job["status"].as_str().unwrap_or_default())
        })
        .await;
    assert_eq!(
        running["status"], "running",
        "slow_job finished too soon: make it bigger"
    );
    assert!(running["progress"]["iteration"].is_u64());

    let cancelled_at = Instant::now();
    let answer = app.cancel(&id).await;
    assert_eq!(answer.status, StatusCode::ACCEPTED, "{}", answer.text);
    let cancelled = app
        .poll_job(&id, Duration::from_secs(10), |job| {
            job["status"] != "running"
        })
        .await;
    assert_eq!(cancelled["status"], "cancelled");
    assert!(cancelled_at.elapsed() < Duration::from_secs(10));
    assert!(cancelled.get("progress").is_none());
    // A cancelled run still returns its best motion.
    assert_eq!(cancelled["result"]["convergence"]["reason"], "cancelled");
    // Cancelling again changes nothing.
    let again = app.cancel(&id).await;
    assert_eq!(again.status, StatusCode::OK);
    assert_eq!(again.json()["status"], "cancelled");
    app.shut_down(Duration::from_secs(10)).await.unwrap();
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_queued_job_reads_cancelled_at_once() {
    let app = spawn_app_with(Config {
        workers: std::num::NonZeroUsize::new(1),
        ..test_config()
    })
    .await;
    let blocker = app.post_json("/v1/jobs", &slow_job(30_000)).await.json();
    let queued = app.post_json("/v1/jobs", &example_job()).await.json();
    let queued_id = queued["id"].as_str().unwrap();
    let answer = app.cancel(queued_id).await;
    assert_eq!(answer.status, StatusCode::ACCEPTED, "{}", answer.text);
    assert_eq!(answer.json()["status"], "cancelled");
    assert!(answer.json().get("started_at").is_none());
    // Cancelled, it stays readable.
    assert_eq!(app.job(queued_id).await.json()["status"], "cancelled");
    app.cancel(blocker["id"].as_str().unwrap()).await;
    app.shut_down(Duration::from_secs(10)).await.unwrap();
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn delete_cancels_a_running_job_and_forgets_it() {
    let app = spawn_app_with(Config {
        workers: std::num::NonZeroUsize::new(1),
        ..test_config()
    })
    .await;
    let running = app.post_json("/v1/jobs", &slow_job(30_000)).await.json();
    let running_id = running["id"].as_str().unwrap();
    app.wait_running(1).await;
    let answer = app.delete(running_id).await;
    assert_eq!(answer.status, StatusCode::NO_CONTENT, "{}", answer.text);
    assert!(answer.text.is_empty(), "204 has no body");
    let gone = app.job(running_id).await;
    assert_eq!(gone.status, StatusCode::NOT_FOUND);
    assert!(gone.json()["detail"].as_str().unwrap().contains("deleted"));
    // Its solver stopped: the pool is free again long before the job's
    // own 30-s limit.
    let started = Instant::now();
    app.wait_running(0).await;
    assert!(started.elapsed() < Duration::from_secs(5));
    // A finished job is deleted the same way.
    let done = app.post_json("/v1/jobs", &example_job()).await.json();
    let done_id = done["id"].as_str().unwrap();
    app.poll_job(done_id, Duration::from_secs(10), |job| {
        job["status"] == "succeeded"
    })
    .await;
    assert_eq!(app.delete(done_id).await.status, StatusCode::NO_CONTENT);
    assert_eq!(app.delete(done_id).await.status, StatusCode::NOT_FOUND);
    app.shut_down(Duration::from_secs(10)).await.unwrap();
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_404_tells_a_job_lost_in_a_restart_from_one_never_issued() {
    let first = spawn_app().await;
    let job = first.post_json("/v1/jobs", &example_job()).await.json();
    let id = job["id"].as_str().unwrap().to_owned();
    first.shut_down(Duration::from_secs(10)).await.unwrap();
    // The ids' time has millisecond resolution.
    tokio::time::sleep(Duration::from_millis(5)).await;
    let restarted = spawn_app().await;
    let lost = restarted.job(&id).await;
    assert_eq!(lost.status, StatusCode::NOT_FOUND);
    let detail = lost.json()["detail"].as_str().unwrap().to_owned();
    assert!(detail.contains("restarted at"), "{detail}");
    assert!(!detail.contains("retention"), "{detail}");
    for never in [uuid::Uuid::new_v4().to_string(), "not-an-id".to_owned()] {
        let answer = restarted.job(&never).await;
        assert_eq!(answer.status, StatusCode::NOT_FOUND);
        let detail = answer.json()["detail"].as_str().unwrap().to_owned();
        assert!(detail.contains("never issued"), "{detail}");
    }
    // A huge id is quoted only in part.
    let huge = "x".repeat(5000);
    let answer = restarted.job(&huge).await;
    assert_eq!(answer.status, StatusCode::NOT_FOUND);
    assert!(answer.text.len() < 1000, "{} bytes", answer.text.len());
    assert!(answer.text.contains("5000 characters"), "{}", answer.text);
    restarted.shut_down(Duration::from_secs(10)).await.unwrap();
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_client_that_disconnects_cancels_its_job() {
    let app = spawn_app_with(Config {
        workers: std::num::NonZeroUsize::new(1),
        queue_capacity: 0,
        ..test_config()
    })
    .await;
    let impatient = reqwest::Client::builder()
        .timeout(Duration::from_millis(500))
        .build()
        .unwrap();
    let gave_up = impatient
        .post(app.url("/v1/motions"))
        .json(&slow_job(30_000))
        .send()
        .await;
    assert!(gave_up.is_err(), "the client timed out");
    // The one worker is free again long before the job's 30 s budget.
    let freed_at = Instant::now();
    app.wait_running(0).await;
    assert!(freed_at.elapsed() < Duration::from_secs(10));
    let answer = app.post_json("/v1/motions", &example_job()).await;
    assert_eq!(answer.status, StatusCode::OK, "{}", answer.text);
    app.shut_down(Duration::from_secs(10)).await.unwrap();
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_flooded_pool_refuses_at_once_and_finishes_what_it_took() {
    let app = spawn_app_with(Config {
        workers: std::num::NonZeroUsize::new(1),
        queue_capacity: 1,
        retry_after_secs: 2,
        ..test_config()
    })
    .await;
    let app = std::sync::Arc::new(app);
    let flood: Vec<_> = (0..8)
        .map(|_| {
            let app = std::sync::Arc::clone(&app);
            tokio::spawn(async move {
                let sent = Instant::now();
                let answer = app.post_json("/v1/motions", &slow_job(400)).await;
                (answer, sent.elapsed())
            })
        })
        .collect();
    let mut accepted = 0;
    let mut refused = 0;
    for request in flood {
        let (answer, took) = request.await.unwrap();
        match answer.status {
            StatusCode::OK => accepted += 1,
            StatusCode::SERVICE_UNAVAILABLE => {
                refused += 1;
                assert_eq!(answer.header("retry-after"), Some("2"));
                assert_eq!(answer.content_type(), "application/problem+json");
                assert_eq!(
                    answer.problem_type(),
                    "urn:motion-design:problem:overloaded"
                );
                assert!(
                    took < Duration::from_secs(2),
                    "refused at once, not after {took:?}"
                );
            }
            other => panic!("unexpected {other}: {}", answer.text),
        }
    }
    assert!(
        refused >= 1,
        "a one-worker, one-slot pool cannot take 8 slow jobs"
    );
    assert!(accepted >= 2, "the running and the queued job finish");
    let metrics = app.get("/metrics", "/metrics").await.text;
    assert!(metrics.contains("motion_design_jobs_rejected_total{reason=\"queue_full\"}"));
    let app = std::sync::Arc::into_inner(app).expect("all requests done");
    app.shut_down(Duration::from_secs(10)).await.unwrap();
}

// ---------------------------------------------------------------- shutdown

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn shutdown_drains_the_job_in_flight_and_refuses_new_work() {
    let mut app = spawn_app().await;
    let in_flight = {
        let client = app.client.clone();
        let url = app.url("/v1/motions");
        tokio::spawn(async move { client.post(url).json(&slow_job(1500)).send().await })
    };
    app.wait_running(1).await;
    app.signal_shutdown();

    let started = Instant::now();
    loop {
        let ready = app.readiness().await;
        if ready.status == StatusCode::SERVICE_UNAVAILABLE {
            assert_eq!(
                ready.problem_type(),
                "urn:motion-design:problem:shutting-down"
            );
            break;
        }
        assert!(
            started.elapsed() < Duration::from_secs(5),
            "readyz never said 503"
        );
        tokio::time::sleep(Duration::from_millis(5)).await;
    }
    let refused = app.post_json("/v1/jobs", &example_job()).await;
    assert_eq!(refused.status, StatusCode::SERVICE_UNAVAILABLE);
    assert!(refused.header("retry-after").is_some());

    let finished = in_flight
        .await
        .unwrap()
        .expect("the in-flight job is answered");
    assert_eq!(finished.status(), StatusCode::OK);
    let result: Value = finished.json().await.unwrap();
    assert_eq!(result["convergence"]["reason"], "time_limit");
    tokio::time::timeout(Duration::from_secs(10), app.server)
        .await
        .expect("the server stops after the drain")
        .unwrap()
        .expect("a clean exit");
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn jobs_left_at_the_drain_deadline_are_cancelled_not_dropped() {
    let mut app = spawn_app_with(Config {
        workers: std::num::NonZeroUsize::new(1),
        drain_timeout: Duration::from_millis(300),
        ..test_config()
    })
    .await;
    let in_flight = {
        let client = app.client.clone();
        let url = app.url("/v1/motions");
        tokio::spawn(async move { client.post(url).json(&slow_job(30_000)).send().await })
    };
    app.wait_running(1).await;
    let queued = app.post_json("/v1/jobs", &slow_job(30_000)).await.json();
    assert_eq!(queued["status"], "queued");
    let stopping = Instant::now();
    app.signal_shutdown();
    let answer = in_flight
        .await
        .unwrap()
        .expect("the in-flight job is answered");
    assert_eq!(answer.status(), StatusCode::SERVICE_UNAVAILABLE);
    let problem: Value = answer.json().await.unwrap();
    assert_eq!(
        problem["type"],
        "urn:motion-design:problem:cancelled-by-shutdown"
    );
    tokio::time::timeout(Duration::from_secs(10), app.server)
        .await
        .expect("the server stops")
        .unwrap()
        .expect("a clean exit");
    assert!(
        stopping.elapsed() < Duration::from_secs(10),
        "long before the jobs' 30 s budgets"
    );
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn clients_polling_at_shutdown_see_their_jobs_end_state() {
    let mut app = spawn_app_with(Config {
        workers: std::num::NonZeroUsize::new(1),
        drain_timeout: Duration::from_millis(300),
        shutdown_grace: Duration::from_secs(2),
        ..test_config()
    })
    .await;
    let running = app.post_json("/v1/jobs", &slow_job(30_000)).await.json();
    app.wait_running(1).await;
    let queued = app.post_json("/v1/jobs", &slow_job(30_000)).await.json();
    let ids = [
        running["id"].as_str().unwrap(),
        queued["id"].as_str().unwrap(),
    ];
    app.signal_shutdown();
    // Polling every 100 ms, as a client would: both jobs are seen to end.
    let started = Instant::now();
    let mut seen = [false, false];
    while !(seen[0] && seen[1]) {
        assert!(started.elapsed() < Duration::from_secs(5), "{seen:?}");
        for (index, id) in ids.iter().enumerate() {
            let answer = app.job(id).await;
            assert_eq!(answer.status, StatusCode::OK, "{}", answer.text);
            seen[index] |= answer.json()["status"] == "cancelled";
        }
        tokio::time::sleep(Duration::from_millis(100)).await;
    }
    // Still answering, and not ready.
    assert_eq!(
        app.readiness().await.status,
        StatusCode::SERVICE_UNAVAILABLE
    );
    tokio::time::timeout(Duration::from_secs(10), app.server)
        .await
        .expect("the server stops after its grace period")
        .unwrap()
        .expect("a clean exit");
}

// ---------------------------------------------------------------- errors

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn malformed_json_is_400() {
    let app = spawn_app().await;
    for path in ["/v1/motions", "/v1/jobs"] {
        let answer = app
            .send(
                "POST",
                path,
                path,
                Some(("application/json", b"{\"keys\": [".to_vec())),
            )
            .await;
        assert_eq!(answer.status, StatusCode::BAD_REQUEST, "{}", answer.text);
        assert_eq!(answer.content_type(), "application/problem+json");
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn an_invalid_job_is_422_with_every_pointer() {
    let app = spawn_app().await;
    let mut job = example_job();
    job["keys"][1]["time"] = json!(0.0); // not after key 0
    job["keys"][2]["rotation"] = json!({"w": 2, "x": 0, "y": 0, "z": 0}); // not a unit quaternion
    let answer = app.post_json("/v1/motions", &job).await;
    assert_eq!(
        answer.status,
        StatusCode::UNPROCESSABLE_ENTITY,
        "{}",
        answer.text
    );
    let pointers: BTreeSet<String> = answer.json()["errors"]
        .as_array()
        .expect("field errors")
        .iter()
        .filter_map(|e| e["pointer"].as_str().map(str::to_owned))
        .collect();
    assert!(
        pointers.iter().any(|p| p.starts_with("/keys/1")),
        "{pointers:?}"
    );
    assert!(
        pointers.iter().any(|p| p.starts_with("/keys/2/rotation")),
        "{pointers:?}"
    );
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn unknown_jobs_and_routes_are_404() {
    let app = spawn_app().await;
    let unknown = uuid::Uuid::new_v4().to_string();
    let answer = app.job(&unknown).await;
    assert_eq!(answer.status, StatusCode::NOT_FOUND);
    assert_eq!(
        answer.problem_type(),
        "urn:motion-design:problem:job-not-found"
    );
    assert_eq!(app.cancel(&unknown).await.status, StatusCode::NOT_FOUND);
    assert_eq!(
        app.job("../../etc/passwd").await.status,
        StatusCode::NOT_FOUND
    );

    let answer = app.get("/v1/nothing", "").await;
    assert_eq!(answer.status, StatusCode::NOT_FOUND);
    assert_eq!(
        answer.problem_type(),
        "urn:motion-design:problem:route-not-found"
    );
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_wrong_method_is_405_with_allow() {
    let app = spawn_app().await;
    let answer = app.send("PUT", "/v1/jobs", "", None).await;
    assert_eq!(answer.status, StatusCode::METHOD_NOT_ALLOWED);
    assert_eq!(answer.header("allow"), Some("POST"));
    assert_eq!(answer.content_type(), "application/problem+json");
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn invented_methods_are_405_and_share_one_metrics_series() {
    let app = spawn_app().await;
    for method in ["BREW", "BREW2", "XYZZY"] {
        let answer = app.send(method, "/healthz", "", None).await;
        assert_eq!(answer.status, StatusCode::METHOD_NOT_ALLOWED, "{method}");
    }
    let metrics = app.get("/metrics", "/metrics").await.text;
    let other =
        "motion_design_http_requests_total{method=\"other\",route=\"/healthz\",status=\"405\"}";
    assert!(metrics.contains(other), "{other} missing from\n{metrics}");
    assert!(
        !metrics.contains("BREW") && !metrics.contains("XYZZY"),
        "{metrics}"
    );
}

/// Sends `head` and the start of a body on a raw connection, then waits;
/// returns what the server wrote until it closed the connection, and when.
async fn send_and_stall(app: &TestApp, head: &str, limit: Duration) -> (String, Duration) {
    use tokio::io::{AsyncReadExt, AsyncWriteExt};
    let address = app.base.trim_start_matches("http://");
    let mut stream = tokio::net::TcpStream::connect(address)
        .await
        .expect("connect");
    let started = Instant::now();
    stream.write_all(head.as_bytes()).await.expect("write");
    let mut written = Vec::new();
    tokio::time::timeout(limit, stream.read_to_end(&mut written))
        .await
        .expect("the server closes the connection")
        .expect("read");
    (
        String::from_utf8_lossy(&written).into_owned(),
        started.elapsed(),
    )
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_client_too_slow_with_its_head_or_idle_is_disconnected() {
    let app = spawn_app_with(Config {
        header_read_timeout: Duration::from_millis(300),
        ..test_config()
    })
    .await;
    let (written, elapsed) = send_and_stall(
        &app,
        "POST /v1/motions HTTP/1.1\r\nHost: test\r\nContent-Type: appl",
        Duration::from_secs(5),
    )
    .await;
    // The server's timer starts when it first reads the connection, which
    // can be a little before this client's clock starts (after connect) and
    // the timer wheel has millisecond granularity: closed after about the
    // timeout, not at once (a CI run saw 297.6 ms).
    assert!(elapsed >= Duration::from_millis(250), "{elapsed:?}");
    // hyper may say 408 before it closes; it must never answer otherwise.
    assert!(
        written.is_empty() || written.starts_with("HTTP/1.1 408"),
        "{written}"
    );
    // A connection left idle after its answer is closed the same way.
    let (written, elapsed) = send_and_stall(
        &app,
        "GET /healthz HTTP/1.1\r\nHost: test\r\n\r\n",
        Duration::from_secs(5),
    )
    .await;
    assert!(written.starts_with("HTTP/1.1 200"), "{written}");
    assert!(elapsed >= Duration::from_millis(250), "{elapsed:?}");
    // The server still serves everybody else.
    assert_eq!(app.get("/healthz", "/healthz").await.status, StatusCode::OK);
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_body_too_slow_is_408_and_the_connection_closes() {
    let app = spawn_app_with(Config {
        body_read_timeout: Duration::from_millis(300),
        ..test_config()
    })
    .await;
    for (path, template) in [("/v1/motions", "/v1/motions"), ("/v1/jobs", "/v1/jobs")] {
        let head = format!(
            "POST {path} HTTP/1.1\r\nHost: test\r\nContent-Type: application/json\r\n\
             Content-Length: 1000\r\n\r\n{{\"body\": "
        );
        let (written, elapsed) = send_and_stall(&app, &head, Duration::from_secs(5)).await;
        assert!(elapsed >= Duration::from_millis(300), "{elapsed:?}");
        let (head, body) = written.split_once("\r\n\r\n").expect("a response");
        let mut lines = head.lines();
        let status = lines.next().unwrap_or_default();
        assert!(status.starts_with("HTTP/1.1 408"), "{written}");
        let mut headers = reqwest::header::HeaderMap::new();
        for line in lines {
            let (name, value) = line.split_once(':').expect("a header line");
            headers.append(
                reqwest::header::HeaderName::from_bytes(name.trim().as_bytes()).unwrap(),
                value.trim().parse().unwrap(),
            );
        }
        let answer = Answer {
            status: StatusCode::REQUEST_TIMEOUT,
            headers,
            text: body.to_owned(),
        };
        spec().check("POST", template, &answer);
        assert_eq!(answer.header("connection"), Some("close"));
        assert_eq!(
            answer.problem_type(),
            "urn:motion-design:problem:body-timed-out"
        );
    }
}

/// Writes a raw request on a new connection and reads until the server
/// closes it (or `limit` passes: then what came so far, and false).
async fn raw_exchange(address: &str, request: &[u8], limit: Duration) -> (String, bool) {
    use tokio::io::{AsyncReadExt, AsyncWriteExt};
    let mut stream = tokio::net::TcpStream::connect(address)
        .await
        .expect("connect");
    stream.write_all(request).await.expect("write");
    let mut written = Vec::new();
    let closed = tokio::time::timeout(limit, stream.read_to_end(&mut written))
        .await
        .is_ok();
    (String::from_utf8_lossy(&written).into_owned(), closed)
}

const HEALTH_AND_CLOSE: &[u8] = b"GET /healthz HTTP/1.1\r\nHost: test\r\nConnection: close\r\n\r\n";

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn connections_beyond_the_limit_wait_while_all_are_busy() {
    let app = spawn_app_with(Config {
        max_connections: std::num::NonZeroUsize::new(2).unwrap(),
        ..test_config()
    })
    .await;
    let address = app.base.trim_start_matches("http://").to_owned();
    // Two clients whose jobs are being solved hold both connections.
    let busy: Vec<_> = (0..2)
        .map(|_| {
            let client = reqwest::Client::new();
            let url = app.url("/v1/motions");
            tokio::spawn(async move { client.post(url).json(&slow_job(1500)).send().await })
        })
        .collect();
    // Both heads are in once their jobs run (the pool is idle otherwise).
    tokio::time::sleep(Duration::from_millis(300)).await;
    // A third is held, not served...
    let started = Instant::now();
    let third = {
        let address = address.clone();
        tokio::spawn(async move {
            raw_exchange(&address, HEALTH_AND_CLOSE, Duration::from_secs(10)).await
        })
    };
    tokio::time::sleep(Duration::from_millis(300)).await;
    assert!(!third.is_finished(), "served beyond the limit");
    // ...until one of the two is answered.
    let (written, closed) = third.await.unwrap();
    assert!(closed && written.starts_with("HTTP/1.1 200"), "{written}");
    assert!(started.elapsed() >= Duration::from_millis(900));
    for job in busy {
        assert_eq!(job.await.unwrap().unwrap().status(), StatusCode::OK);
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn at_the_cap_the_longest_waiting_connection_makes_room() {
    use tokio::io::AsyncReadExt;
    let app = spawn_app_with(Config {
        max_connections: std::num::NonZeroUsize::new(2).unwrap(),
        ..test_config()
    })
    .await;
    let address = app.base.trim_start_matches("http://").to_owned();
    // Two clients that send nothing hold both connections...
    let mut oldest = tokio::net::TcpStream::connect(&address).await.unwrap();
    tokio::time::sleep(Duration::from_millis(50)).await;
    let _newer = tokio::net::TcpStream::connect(&address).await.unwrap();
    tokio::time::sleep(Duration::from_millis(50)).await;
    // ...and a client with a whole request is served at once: the one that
    // waited longest for a head is closed to make room.
    let started = Instant::now();
    let (written, closed) = raw_exchange(&address, HEALTH_AND_CLOSE, Duration::from_secs(5)).await;
    assert!(closed && written.starts_with("HTTP/1.1 200"), "{written}");
    assert!(started.elapsed() < Duration::from_secs(1));
    let mut buffer = [0u8; 16];
    let read = tokio::time::timeout(Duration::from_secs(1), oldest.read(&mut buffer))
        .await
        .expect("the oldest is closed");
    assert!(matches!(read, Ok(0) | Err(_)), "{read:?}");
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn slow_header_clients_over_the_cap_do_not_lock_others_out() {
    use tokio::io::AsyncWriteExt;
    let app = spawn_app_with(Config {
        max_connections: std::num::NonZeroUsize::new(64).unwrap(),
        // Only the cap's rule at work here; the rate rule has its own test.
        min_header_rate: 0,
        ..test_config()
    })
    .await;
    let address = app.base.trim_start_matches("http://").to_owned();
    let attack_ends = Instant::now() + Duration::from_secs(6);
    // 200 clients that send a header line every half second, reconnecting
    // when they are closed, as a slowloris tool does.
    let attackers: Vec<_> = (0..200)
        .map(|_| {
            let address = address.clone();
            tokio::spawn(async move {
                while Instant::now() < attack_ends {
                    let Ok(mut stream) = tokio::net::TcpStream::connect(&address).await else {
                        tokio::time::sleep(Duration::from_millis(50)).await;
                        continue;
                    };
                    if stream
                        .write_all(b"GET /healthz HTTP/1.1\r\n")
                        .await
                        .is_err()
                    {
                        continue;
                    }
                    while Instant::now() < attack_ends {
                        tokio::time::sleep(Duration::from_millis(500)).await;
                        if stream.write_all(b"X-Slow: 1\r\n").await.is_err() {
                            break;
                        }
                    }
                }
            })
        })
        .collect();
    tokio::time::sleep(Duration::from_secs(1)).await;
    // Meanwhile another client's health check is answered every time.
    let probe = reqwest::Client::builder()
        .pool_max_idle_per_host(0)
        .build()
        .unwrap();
    let mut slowest = Duration::ZERO;
    while Instant::now() + Duration::from_secs(1) < attack_ends {
        let asked = Instant::now();
        let answer = tokio::time::timeout(
            Duration::from_secs(2),
            probe.get(app.url("/healthz")).send(),
        )
        .await
        .expect("answered within 2 s")
        .expect("answered");
        assert_eq!(answer.status(), StatusCode::OK);
        slowest = slowest.max(asked.elapsed());
        tokio::time::sleep(Duration::from_millis(200)).await;
    }
    assert!(slowest < Duration::from_secs(2), "{slowest:?}");
    for attacker in attackers {
        attacker.await.unwrap();
    }
    let metrics = app.get("/metrics", "/metrics").await.text;
    assert!(
        metrics.contains("motion_design_http_connections_refused_total{reason=\"waiting_at_cap\"}"),
        "{metrics}"
    );
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_head_trickling_below_the_minimum_rate_is_closed() {
    use tokio::io::{AsyncReadExt, AsyncWriteExt};
    let app = spawn_app_with(Config {
        min_header_rate: 128,
        ..test_config()
    })
    .await;
    let address = app.base.trim_start_matches("http://").to_owned();
    let mut slow = tokio::net::TcpStream::connect(&address).await.unwrap();
    slow.write_all(b"GET /healthz HTTP/1.1\r\n").await.unwrap();
    let started = Instant::now();
    // About 20 bytes a second: the connection is closed within a few seconds
    // (long before the 30-s header timeout).
    let closed = loop {
        tokio::time::sleep(Duration::from_millis(500)).await;
        if slow.write_all(b"X-Slow: 1\r\n").await.is_err() {
            break started.elapsed();
        }
        let mut buffer = [0u8; 64];
        if let Ok(Ok(0) | Err(_)) =
            tokio::time::timeout(Duration::from_millis(1), slow.read(&mut buffer)).await
        {
            break started.elapsed();
        }
        assert!(started.elapsed() < Duration::from_secs(6), "never closed");
    };
    assert!(closed >= Duration::from_secs(1), "{closed:?}");
    // An idle connection is not slow: it is only subject to the timeout.
    let mut idle = tokio::net::TcpStream::connect(&address).await.unwrap();
    tokio::time::sleep(Duration::from_millis(2500)).await;
    idle.write_all(HEALTH_AND_CLOSE).await.unwrap();
    let mut written = Vec::new();
    idle.read_to_end(&mut written).await.unwrap();
    assert!(String::from_utf8_lossy(&written).starts_with("HTTP/1.1 200"));
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn an_address_over_its_share_of_connections_gets_429() {
    let app = spawn_app_with(Config {
        max_connections_per_ip: std::num::NonZeroUsize::new(3),
        ..test_config()
    })
    .await;
    let address = app.base.trim_start_matches("http://").to_owned();
    let mut held = Vec::new();
    for _ in 0..3 {
        held.push(tokio::net::TcpStream::connect(&address).await.unwrap());
    }
    tokio::time::sleep(Duration::from_millis(100)).await;
    let (written, closed) = raw_exchange(&address, HEALTH_AND_CLOSE, Duration::from_secs(5)).await;
    assert!(closed, "{written}");
    assert!(written.starts_with("HTTP/1.1 429"), "{written}");
    assert!(written.to_ascii_lowercase().contains("connection: close"));
    let body = written.split_once("\r\n\r\n").unwrap().1;
    let problem: Value = serde_json::from_str(body).unwrap();
    assert_eq!(problem["status"], 429);
    assert!(problem["detail"].as_str().unwrap().contains('3'));
    // Once one is given back, the address is served again.
    held.pop();
    tokio::time::sleep(Duration::from_millis(100)).await;
    let (written, _) = raw_exchange(&address, HEALTH_AND_CLOSE, Duration::from_secs(5)).await;
    assert!(written.starts_with("HTTP/1.1 200"), "{written}");
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_refused_body_closes_its_connection_cleanly_and_says_so() {
    use tokio::io::{AsyncReadExt, AsyncWriteExt};
    let app = spawn_app_with(Config {
        max_body_bytes: 1024,
        ..test_config()
    })
    .await;
    let address = app.base.trim_start_matches("http://").to_owned();
    // The whole over-long body is sent before the answer is read: its rest
    // is unread when the server answers 413.
    let body = vec![b' '; 256 * 1024];
    let mut stream = tokio::net::TcpStream::connect(&address).await.unwrap();
    let head = format!(
        "POST /v1/jobs HTTP/1.1\r\nHost: test\r\nContent-Type: application/json\r\n\
         Content-Length: {}\r\n\r\n",
        body.len()
    );
    stream.write_all(head.as_bytes()).await.unwrap();
    let _ = stream.write_all(&body).await;
    let mut written = Vec::new();
    let read = tokio::time::timeout(Duration::from_secs(5), stream.read_to_end(&mut written))
        .await
        .expect("the server closes the connection");
    // A clean end of stream, not a reset that could lose the answer.
    assert!(read.is_ok(), "{read:?}");
    let written = String::from_utf8_lossy(&written);
    assert!(written.starts_with("HTTP/1.1 413"), "{written}");
    assert!(
        written
            .to_ascii_lowercase()
            .contains("\r\nconnection: close\r\n"),
        "{written}"
    );
    // A keep-alive client's next request after a 413 is answered, every
    // time, whether the server read the whole body (and keeps the
    // connection) or not (and says `Connection: close`).
    let client = reqwest::Client::new();
    for size in [4096, 1 << 20].into_iter().cycle().take(10) {
        let refused = client
            .post(app.url("/v1/jobs"))
            .header("content-type", "application/json")
            .body(vec![b' '; size])
            .send()
            .await
            .expect("answered");
        assert_eq!(refused.status(), StatusCode::PAYLOAD_TOO_LARGE);
        let health = client
            .get(app.url("/healthz"))
            .send()
            .await
            .expect("the next request is answered");
        assert_eq!(health.status(), StatusCode::OK);
    }
    // A body the route never reads (415) closes the connection the same way.
    let (written, closed) = raw_exchange(
        &address,
        b"POST /v1/motions HTTP/1.1\r\nHost: test\r\nContent-Type: text/plain\r\nContent-Length: 5\r\n\r\nhello",
        Duration::from_secs(5),
    )
    .await;
    assert!(closed && written.starts_with("HTTP/1.1 415"), "{written}");
    assert!(
        written.to_ascii_lowercase().contains("connection: close"),
        "{written}"
    );
}

/// A body of `points` feature points (on a helix, so never collinear).
fn many_points(points: usize) -> Value {
    let coordinates: Vec<Value> = (0..points)
        .map(|i| {
            let angle = i as f64 * 0.37;
            json!([angle.cos(), angle.sin(), i as f64 / points as f64])
        })
        .collect();
    json!({ "points": coordinates })
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_job_whose_answer_could_be_too_large_is_refused_before_solving() {
    let app = spawn_app().await;
    // The attack's 25-kB job: 1000 feature paths of 10^5 samples.
    let mut job = example_job();
    job["body"] = many_points(1000);
    job["samples"] = json!({"count": 100_000});
    job["output"] = json!({"feature_paths": true});
    let started = Instant::now();
    let answer = app.post_json("/v1/motions", &job).await;
    assert_eq!(
        answer.status,
        StatusCode::UNPROCESSABLE_ENTITY,
        "{}",
        answer.text
    );
    assert!(
        started.elapsed() < Duration::from_secs(2),
        "refused before any work"
    );
    let problem = answer.json();
    assert_eq!(problem["errors"][0]["pointer"], "/output/feature_paths");
    let message = problem["errors"][0]["message"].as_str().unwrap().to_owned();
    assert!(
        message.contains("100000 samples of 1000 feature paths"),
        "{message}"
    );
    assert!(
        message.contains(&format!("{}", Config::DEFAULT_MAX_ANSWER_BYTES)),
        "{message}"
    );
    // The same job as an asynchronous one is refused the same way.
    let answer = app.post_json("/v1/jobs", &job).await;
    assert_eq!(answer.status, StatusCode::UNPROCESSABLE_ENTITY);
    // A body of many points is too large as glTF (its markers), not as JSON.
    let mut job = example_job();
    job["body"] = many_points(100_000);
    job["samples"] = json!({"count": 11});
    let answer = app.solve_accepting(&job, "model/gltf+json").await;
    assert_eq!(
        answer.status,
        StatusCode::UNPROCESSABLE_ENTITY,
        "{}",
        answer.text
    );
    assert_eq!(answer.json()["errors"][0]["pointer"], "/body");
    let answer = app.solve_accepting(&job, "application/json").await;
    assert_eq!(
        answer.status,
        StatusCode::OK,
        "{}",
        &answer.text[..200.min(answer.text.len())]
    );
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_large_result_is_streamed_as_it_is_written() {
    let app = spawn_app().await;
    let mut job = example_job();
    job["body"] = many_points(20);
    job["samples"] = json!({"count": 20_000});
    job["output"] = json!({"feature_paths": true});
    let response = app
        .client
        .post(app.url("/v1/motions"))
        .json(&job)
        .send()
        .await
        .unwrap();
    assert_eq!(response.status(), StatusCode::OK);
    // Streamed: no length known in advance, sent in chunks.
    assert!(response.headers().get("content-length").is_none());
    assert_eq!(response.headers()["transfer-encoding"], "chunked");
    let text = response.text().await.unwrap();
    assert!(text.len() > 10_000_000, "{} bytes", text.len());
    let result: Value = serde_json::from_str(&text).expect("one JSON document");
    let paths = result["feature_paths"].as_array().unwrap();
    assert_eq!(paths.len(), 20);
    assert!(paths.iter().all(|p| p.as_array().unwrap().len() == 20_000));
    assert_eq!(result["samples"].as_array().unwrap().len(), 20_000);
}

/// A stream job of `lines` poses at 100 Hz fitted on a grid of step 0.1.
fn stream_job(lines: usize) -> Value {
    let mut text = String::with_capacity(lines * 40);
    for i in 0..lines {
        let t = i as f64 / 100.0;
        text.push_str(&format!("{t:.2} {:.4} 0 0 0 0 0 1\n", t.sin()));
    }
    json!({
        "body": {"points": [[1, 0, 0], [-1, 0, 0], [0, 1, 0]]},
        "key_stream": {"format": "tum", "text": text, "weight": 100},
        "discretization": {"max_step": 0.1},
        "samples": {"count": 2}
    })
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_dense_streams_keys_count_against_the_memory_budget_not_only_its_nodes() {
    let app = spawn_app_with(Config {
        max_memory: Some(32 << 20),
        ..test_config()
    })
    .await;
    // 3 10^4 keys on 3 001 nodes: about 4.6 MB for the grid, but 30 MB for
    // the keys' working set (1 KiB a key), past the budget with the input.
    let answer = app.post_json("/v1/motions", &stream_job(30_000)).await;
    assert_eq!(
        answer.status,
        StatusCode::SERVICE_UNAVAILABLE,
        "{}",
        answer.text
    );
    assert_eq!(
        answer.problem_type(),
        "urn:motion-design:problem:memory-budget"
    );
    // A tenth of it fits, and is fitted between the nodes.
    let answer = app.post_json("/v1/motions", &stream_job(3_000)).await;
    assert_eq!(answer.status, StatusCode::OK, "{}", answer.text);
    let result = answer.json();
    assert_eq!(result["discretization"]["nodes"], 301);
    assert_eq!(result["keys"].as_array().unwrap().len(), 3_000);
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn jobs_beyond_the_memory_budget_wait_for_room() {
    let app = spawn_app_with(Config {
        max_memory: Some(32 << 20),
        ..test_config()
    })
    .await;
    // A job whose solve alone would pass the budget is refused now, with
    // Retry-After.
    let answer = app.post_json("/v1/motions", &big_job()).await;
    assert_eq!(
        answer.status,
        StatusCode::SERVICE_UNAVAILABLE,
        "{}",
        answer.text
    );
    assert_eq!(
        answer.problem_type(),
        "urn:motion-design:problem:memory-budget"
    );
    assert!(answer.header("retry-after").is_some());
    // Small jobs fit.
    assert_eq!(
        app.post_json("/v1/motions", &example_job()).await.status,
        StatusCode::OK
    );
    // Finished jobs keep their reservation: kept results fill the budget
    // until some are deleted.
    let mut job = example_job();
    job["samples"] = json!({"count": 10_000});
    let mut kept = Vec::new();
    let refused = loop {
        let answer = app.post_json("/v1/jobs", &job).await;
        if answer.status != StatusCode::ACCEPTED {
            break answer;
        }
        let id = answer.json()["id"].as_str().unwrap().to_owned();
        app.poll_job(&id, Duration::from_secs(20), |job| {
            job["status"] == "succeeded"
        })
        .await;
        kept.push(id);
        assert!(kept.len() < 100, "the budget never filled");
    };
    assert_eq!(refused.status, StatusCode::SERVICE_UNAVAILABLE);
    assert_eq!(
        refused.problem_type(),
        "urn:motion-design:problem:memory-budget"
    );
    assert!(kept.len() >= 6, "{} kept", kept.len());
    // Each kept job holds about a fifth of what a new one reserves for its
    // answer's bound while it runs.
    for id in &kept[..6] {
        assert_eq!(app.delete(id).await.status, StatusCode::NO_CONTENT);
    }
    let answer = app.post_json("/v1/jobs", &job).await;
    assert_eq!(answer.status, StatusCode::ACCEPTED, "{}", answer.text);
    let metrics = app.get("/metrics", "/metrics").await.text;
    // (Every server of this test process shares one recorder: the gauge is
    // the last server's budget.)
    assert!(
        metrics.contains("motion_design_memory_reserved_bytes"),
        "{metrics}"
    );
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_body_over_the_limit_is_413() {
    let app = spawn_app_with(Config {
        max_body_bytes: 1024,
        ..test_config()
    })
    .await;
    let mut job = example_job();
    job["samples"] = json!({"times": vec![0.5; 400]});
    let answer = app.post_json("/v1/jobs", &job).await;
    assert_eq!(answer.status, StatusCode::PAYLOAD_TOO_LARGE);
    assert_eq!(
        answer.problem_type(),
        "urn:motion-design:problem:body-too-large"
    );
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_job_not_sent_as_json_is_415() {
    let app = spawn_app().await;
    let body = serde_json::to_vec(&example_job()).unwrap();
    let answer = app
        .send(
            "POST",
            "/v1/motions",
            "/v1/motions",
            Some(("text/plain", body.clone())),
        )
        .await;
    assert_eq!(answer.status, StatusCode::UNSUPPORTED_MEDIA_TYPE);
    let answer = app
        .send(
            "POST",
            "/v1/jobs",
            "/v1/jobs",
            Some(("application/x-www-form-urlencoded", body)),
        )
        .await;
    assert_eq!(answer.status, StatusCode::UNSUPPORTED_MEDIA_TYPE);
}

// ---------------------------------------------------------------- operations

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn health_readiness_and_metrics_answer() {
    let app = spawn_app().await;
    assert_eq!(app.get("/healthz", "/healthz").await.json()["status"], "ok");
    let ready = app.readiness().await;
    assert_eq!(ready.status, StatusCode::OK);
    assert_eq!(ready.json()["workers"], 2);
    let metrics = app.get("/metrics", "/metrics").await;
    assert!(metrics.content_type().starts_with("text/plain"));
    for name in [
        "motion_design_http_requests_total{method=\"GET\",route=\"/healthz\",status=\"200\"}",
        "motion_design_http_request_duration_seconds_bucket",
        "motion_design_http_connections",
        "motion_design_workers",
        "motion_design_queue_capacity",
    ] {
        assert!(
            metrics.text.contains(name),
            "{name} missing from\n{}",
            metrics.text
        );
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn job_metrics_count_submissions_outcomes_and_solve_times() {
    let app = spawn_app().await;
    app.post_json("/v1/motions", &example_job()).await;
    let metrics = app.get("/metrics", "/metrics").await.text;
    for name in [
        "motion_design_jobs_submitted_total{mode=\"sync\"}",
        "motion_design_jobs_finished_total{mode=\"sync\",outcome=\"succeeded\"}",
        "motion_design_solve_seconds_bucket",
        "motion_design_queue_depth",
        "motion_design_jobs_running",
    ] {
        assert!(metrics.contains(name), "{name} missing from\n{metrics}");
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn request_ids_are_echoed_or_generated() {
    let app = spawn_app().await;
    let echoed = app
        .client
        .get(app.url("/healthz"))
        .header("x-request-id", "trace-me-42")
        .send()
        .await
        .unwrap();
    assert_eq!(echoed.headers()["x-request-id"], "trace-me-42");
    let generated = app.client.get(app.url("/healthz")).send().await.unwrap();
    let id = generated.headers()["x-request-id"].to_str().unwrap();
    assert!(uuid::Uuid::parse_str(id).is_ok(), "{id}");
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_served_spec_is_the_committed_file() {
    let app = spawn_app().await;
    let served = app.get("/v1/openapi.yaml", "/v1/openapi.yaml").await;
    assert_eq!(served.status, StatusCode::OK);
    assert_eq!(served.content_type(), "application/yaml");
    assert_eq!(served.text, std::fs::read_to_string(spec_path()).unwrap());
}

/// Every route and method of the spec is served, every other method on
/// those routes is refused with 405 and an `Allow` listing exactly the
/// spec's, and every answer fits the spec (checked inside `send`).
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_routes_are_exactly_those_of_the_spec() {
    let app = spawn_app().await;
    let paths = spec().doc["paths"].as_object().expect("paths");
    assert!(paths.len() >= 7);
    for (template, item) in paths {
        let path = template.replace("{id}", &uuid::Uuid::new_v4().to_string());
        let declared: BTreeSet<String> = ["get", "post", "put", "patch", "delete"]
            .into_iter()
            .filter(|m| item.get(*m).is_some())
            .map(str::to_uppercase)
            .collect();
        for method in ["GET", "POST", "PUT", "PATCH", "DELETE"] {
            if declared.contains(method) {
                // No body: POSTs answer 415, which the spec must declare.
                let answer = app.send(method, &path, template, None).await;
                assert_ne!(
                    answer.status,
                    StatusCode::METHOD_NOT_ALLOWED,
                    "{method} {template}"
                );
                assert_ne!(
                    answer.problem_type_if_json(),
                    "urn:motion-design:problem:route-not-found",
                    "{method} {template}"
                );
            } else {
                let answer = app.send(method, &path, "", None).await;
                assert_eq!(
                    answer.status,
                    StatusCode::METHOD_NOT_ALLOWED,
                    "{method} {template}"
                );
                let allowed: BTreeSet<String> = answer
                    .header("allow")
                    .unwrap_or_default()
                    .split(',')
                    .map(|m| m.trim().to_owned())
                    .filter(|m| m != "HEAD")
                    .collect();
                assert_eq!(allowed, declared, "Allow of {template}");
            }
        }
    }
}

#[test]
fn the_spec_example_is_a_valid_job_document() {
    let spec = spec();
    let schema = &spec.doc["components"]["schemas"]["JobDocument"];
    let mut errors = Vec::new();
    spec.validate(schema, &example_job(), "", &mut errors);
    assert!(errors.is_empty(), "{errors:#?}");
    // And the validator is not a yes-machine.
    let mut broken = example_job();
    broken["keys"] = json!([{"time": 0}]);
    broken["typo"] = json!(1);
    spec.validate(schema, &broken, "", &mut errors);
    assert!(errors.len() >= 3, "{errors:#?}");
}

impl Answer {
    fn problem_type_if_json(&self) -> String {
        if self.content_type().contains("json") {
            self.problem_type()
        } else {
            String::new()
        }
    }
}

// ---------------------------------------------------------------- the binary

fn binary() -> std::process::Command {
    std::process::Command::new(env!("CARGO_BIN_EXE_motion-design"))
}

fn free_port() -> u16 {
    std::net::TcpListener::bind("127.0.0.1:0")
        .unwrap()
        .local_addr()
        .unwrap()
        .port()
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_binary_serves_answers_its_healthcheck_and_exits_0_on_sigterm() {
    let port = free_port();
    let server = binary()
        .args([
            "serve",
            "--listen",
            &format!("127.0.0.1:{port}"),
            "--workers",
            "1",
            "--log-format",
            "json",
        ])
        .env_remove("MOTION_DESIGN_LISTEN")
        .env("RUST_LOG", "info")
        .stderr(std::process::Stdio::piped())
        .spawn()
        .expect("the binary starts");
    let url = format!("http://127.0.0.1:{port}/healthz");
    let started = Instant::now();
    loop {
        let probe = binary()
            .args(["healthcheck", "--url", &url])
            .output()
            .unwrap();
        if probe.status.success() {
            break;
        }
        assert!(started.elapsed() < Duration::from_secs(10), "never healthy");
        tokio::time::sleep(Duration::from_millis(50)).await;
    }
    let sent = std::process::Command::new("kill")
        .args(["-TERM", &server.id().to_string()])
        .status()
        .unwrap();
    assert!(sent.success());
    let exited = tokio::task::spawn_blocking(move || server.wait_with_output())
        .await
        .unwrap()
        .unwrap();
    assert!(exited.status.success(), "{:?}", exited.status);
    // --log-format json: every log line is one JSON object.
    let logs = String::from_utf8(exited.stderr).unwrap();
    let lines: Vec<Value> = logs
        .lines()
        .map(|line| serde_json::from_str(line).unwrap_or_else(|e| panic!("{e}: {line}")))
        .collect();
    let said = |message: &str| lines.iter().any(|l| l["fields"]["message"] == message);
    assert!(
        said("listening") && said("SIGTERM received") && said("stopped"),
        "{logs}"
    );
    let probe = binary()
        .args(["healthcheck", "--url", &url, "--timeout", "1s"])
        .output()
        .unwrap();
    assert!(!probe.status.success(), "nobody answers any more");
}

// ---------------------------------------------------------------- the spec

fn spec_path() -> std::path::PathBuf {
    std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("api/openapi.yaml")
}

struct Spec {
    doc: Value,
}

fn spec() -> &'static Spec {
    static SPEC: OnceLock<Spec> = OnceLock::new();
    SPEC.get_or_init(|| {
        let text = std::fs::read_to_string(spec_path()).expect("api/openapi.yaml");
        let doc: Value = serde_yaml_ng::from_str(&text).expect("the spec is YAML");
        assert_eq!(doc["openapi"], "3.1.0");
        Spec { doc }
    })
}

impl Spec {
    fn resolve<'a>(&'a self, node: &'a Value) -> &'a Value {
        match node.get("$ref").and_then(Value::as_str) {
            Some(reference) => {
                let pointer = reference.strip_prefix('#').expect("local references only");
                let target = self
                    .doc
                    .pointer(pointer)
                    .unwrap_or_else(|| panic!("dangling {reference}"));
                self.resolve(target)
            }
            None => node,
        }
    }

    /// Checks an answer: the operation exists, declares the status, and the
    /// body fits the schema of its media type. An empty template means "no
    /// operation": the answer must then be a problem document.
    fn check(&self, method: &str, template: &str, answer: &Answer) {
        let media = answer
            .content_type()
            .split(';')
            .next()
            .unwrap_or_default()
            .trim()
            .to_owned();
        let schema = if template.is_empty() {
            assert_eq!(
                media, "application/problem+json",
                "{method}: {}",
                answer.text
            );
            &self.doc["components"]["schemas"]["Problem"]
        } else {
            let operation = &self.doc["paths"][template][method.to_lowercase()];
            assert!(
                operation.is_object(),
                "{method} {template} is not in the spec"
            );
            let status = answer.status.as_str();
            let response = self.resolve(operation["responses"].get(status).unwrap_or_else(|| {
                panic!(
                    "{method} {template} does not declare {status}: {}",
                    answer.text
                )
            }));
            if response.get("content").is_none() {
                // A response declared without content (204) has none.
                assert!(
                    answer.text.is_empty() && media.is_empty(),
                    "{method} {template} {status} declares no content: {media} {}",
                    answer.text
                );
                return;
            }
            let content = &response["content"][&media];
            assert!(
                content.is_object(),
                "{method} {template} {status} does not declare {media}: {}",
                answer.text
            );
            for (name, _) in response
                .get("headers")
                .and_then(Value::as_object)
                .into_iter()
                .flatten()
            {
                if name == "Location" || name == "Retry-After" {
                    assert!(
                        answer.header(name).is_some(),
                        "{method} {template} {status} lacks {name}"
                    );
                }
            }
            &content["schema"]
        };
        if media.ends_with("json") {
            let mut errors = Vec::new();
            self.validate(schema, &answer.json(), "", &mut errors);
            assert!(
                errors.is_empty(),
                "{method} {template}: {errors:#?}\n{}",
                answer.text
            );
        }
    }

    /// A JSON Schema (2020-12) validator for the keywords the spec uses.
    fn validate(&self, schema: &Value, value: &Value, at: &str, errors: &mut Vec<String>) {
        let schema = self.resolve(schema);
        let mut fail = |message: String| errors.push(format!("{at}: {message}"));
        if let Some(types) = schema.get("type") {
            let types: Vec<&str> = match types {
                Value::String(one) => vec![one.as_str()],
                Value::Array(many) => many.iter().filter_map(Value::as_str).collect(),
                _ => panic!("bad type keyword at {at}"),
            };
            let fits = types.iter().any(|t| match *t {
                "null" => value.is_null(),
                "boolean" => value.is_boolean(),
                "string" => value.is_string(),
                "number" => value.is_number(),
                "integer" => value.is_i64() || value.is_u64(),
                "array" => value.is_array(),
                "object" => value.is_object(),
                other => panic!("unknown type {other}"),
            });
            if !fits {
                fail(format!("{value} is not {types:?}"));
                return;
            }
        }
        if let Some(allowed) = schema.get("enum").and_then(Value::as_array)
            && !allowed.contains(value)
        {
            fail(format!("{value} is not one of {allowed:?}"));
        }
        if let (Some(format), Some(text)) =
            (schema.get("format").and_then(Value::as_str), value.as_str())
        {
            let ok = match format {
                "uuid" => uuid::Uuid::parse_str(text).is_ok(),
                "date-time" => humantime::parse_rfc3339(text).is_ok(),
                "uri" => text.contains(':'),
                _ => true,
            };
            if !ok {
                fail(format!("{text:?} is not a {format}"));
            }
        }
        if let Some(number) = value.as_f64() {
            if let Some(min) = schema.get("minimum").and_then(Value::as_f64)
                && number < min
            {
                fail(format!("{number} < minimum {min}"));
            }
            if let Some(max) = schema.get("maximum").and_then(Value::as_f64)
                && number > max
            {
                fail(format!("{number} > maximum {max}"));
            }
        }
        if let Some(object) = value.as_object() {
            let properties = schema.get("properties").and_then(Value::as_object);
            for name in schema
                .get("required")
                .and_then(Value::as_array)
                .into_iter()
                .flatten()
            {
                let name = name.as_str().unwrap_or_default();
                if !object.contains_key(name) {
                    fail(format!("missing required {name}"));
                }
            }
            for (name, item) in object {
                match properties.and_then(|p| p.get(name)) {
                    Some(property) => {
                        self.validate(property, item, &format!("{at}/{name}"), errors)
                    }
                    None if schema.get("additionalProperties") == Some(&Value::Bool(false)) => {
                        errors.push(format!("{at}: unexpected property {name}"))
                    }
                    None => {}
                }
            }
        }
        if let Some(array) = value.as_array() {
            let mut fail = |message: String| errors.push(format!("{at}: {message}"));
            if let Some(min) = schema.get("minItems").and_then(Value::as_u64)
                && (array.len() as u64) < min
            {
                fail(format!("{} items, fewer than {min}", array.len()));
            }
            if let Some(max) = schema.get("maxItems").and_then(Value::as_u64)
                && (array.len() as u64) > max
            {
                fail(format!("{} items, more than {max}", array.len()));
            }
            if let Some(items) = schema.get("items") {
                for (index, item) in array.iter().enumerate() {
                    self.validate(items, item, &format!("{at}/{index}"), errors);
                }
            }
        }
        for part in schema
            .get("allOf")
            .and_then(Value::as_array)
            .into_iter()
            .flatten()
        {
            self.validate(part, value, at, errors);
        }
        if let Some(choices) = schema.get("oneOf").and_then(Value::as_array) {
            let fitting = choices
                .iter()
                .filter(|choice| {
                    let mut trial = Vec::new();
                    self.validate(choice, value, at, &mut trial);
                    trial.is_empty()
                })
                .count();
            if fitting != 1 {
                errors.push(format!(
                    "{at}: {value} fits {fitting} of the oneOf choices, not exactly one"
                ));
            }
        }
    }
}

// -------------------------------------------------------------- obstacles

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_job_with_an_obstacle_round_trips_with_its_clearance() {
    let app = spawn_app().await;
    let mut job: Value =
        serde_json::from_str(include_str!("../examples/fig1-around-post.json")).unwrap();
    job["discretization"] = json!({"steps_per_interval": 16});
    job["samples"] = json!({"count": 41});
    job["output"] = json!({"sample_clearance": true});
    let answer = app.post_json("/v1/motions", &job).await;
    assert_eq!(answer.status, StatusCode::OK, "{}", answer.text);
    let result = answer.json();
    assert_eq!(result["convergence"]["reason"], "tolerance", "{result}");
    let clearance = &result["clearance"];
    assert!(
        clearance["minimum"].as_f64().unwrap().abs() < 1e-12,
        "{clearance}"
    );
    assert!(clearance["active_constraints"].as_u64().unwrap() >= 1);
    let dip = clearance["between_nodes"].as_f64().unwrap();
    let samples = result["sample_clearance"].as_array().unwrap();
    assert_eq!(samples.len(), 41);
    // Samples between nodes dip below the nodes' clearance by at most
    // about the reported estimate (it is measured at interval midpoints).
    for s in samples {
        assert!(s["clearance"].as_f64().unwrap() > -2.0 * dip - 1e-12, "{s}");
    }

    // A key inside the obstacle is refused at the key.
    job["obstacles"] = json!([{"sphere": {"center": [2.0, 0.0, 0.0], "radius": 0.5}}]);
    let answer = app.post_json("/v1/motions", &job).await;
    assert_eq!(
        answer.status,
        StatusCode::UNPROCESSABLE_ENTITY,
        "{}",
        answer.text
    );
    assert_eq!(answer.json()["errors"][0]["pointer"], "/keys/0");
    app.shut_down(Duration::from_secs(10)).await.unwrap();
}
