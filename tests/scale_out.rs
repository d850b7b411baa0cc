//! The job stores end to end, with real processes: a real `redis-server`
//! (Debian's package; each test starts its own on a free loopback port, with
//! its own key prefix) and the real binary as replicas
//! (`target/release/motion-design serve`), killed, stopped and restarted
//! the way a deployment would.
//!
//! Leases are 1 s here so that a crash is noticed within about a second.

use std::path::PathBuf;
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

use reqwest::StatusCode;
use serde_json::{Value, json};

#[path = "common/busy.rs"]
mod busy;
use busy::slow_job;

const BINARY: &str = env!("CARGO_BIN_EXE_motion-design");

/// A loopback port free now and never handed out before in this run: the
/// kernel may give a port it just freed to the next bind, and a replica on
/// a port meant for a Redis would answer its probe (and the Redis not start).
fn free_port() -> u16 {
    static GIVEN: std::sync::Mutex<Vec<u16>> = std::sync::Mutex::new(Vec::new());
    let mut given = GIVEN
        .lock()
        .unwrap_or_else(std::sync::PoisonError::into_inner);
    loop {
        let port = std::net::TcpListener::bind("127.0.0.1:0")
            .unwrap()
            .local_addr()
            .unwrap()
            .port();
        if !given.contains(&port) {
            given.push(port);
            return port;
        }
    }
}

fn scratch(name: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!(
        "motion-design-{name}-{}-{}",
        std::process::id(),
        uuid_like()
    ));
    std::fs::create_dir_all(&dir).unwrap();
    dir
}

fn uuid_like() -> u128 {
    std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .unwrap()
        .as_nanos()
}

fn signal(child: &Child, name: &str) {
    let sent = Command::new("kill")
        .args([name, &child.id().to_string()])
        .status()
        .unwrap();
    assert!(sent.success());
}

// ---------------------------------------------------------------- redis

/// A redis-server of the test's own, append-only with an fsync per write,
/// so that a stop and a start on the same directory keep every job.
struct Redis {
    child: Option<Child>,
    port: u16,
    dir: PathBuf,
}

impl Redis {
    fn start(name: &str) -> Redis {
        let mut redis = Redis {
            child: None,
            port: free_port(),
            dir: scratch(name),
        };
        redis.resume();
        redis
    }

    fn url(&self) -> String {
        format!("redis://127.0.0.1:{}/0", self.port)
    }

    /// Starts it again on the same port and directory.
    fn resume(&mut self) {
        let child = Command::new("redis-server")
            .args(["--port", &self.port.to_string(), "--bind", "127.0.0.1"])
            .args([
                "--save",
                "",
                "--appendonly",
                "yes",
                "--appendfsync",
                "always",
            ])
            .arg("--dir")
            .arg(&self.dir)
            .stdout(Stdio::null())
            .stderr(Stdio::null())
            .spawn()
            .expect("redis-server is installed (.ci/run installs Debian's package)");
        self.child = Some(child);
        let deadline = Instant::now() + Duration::from_secs(10);
        while std::net::TcpStream::connect(("127.0.0.1", self.port)).is_err() {
            assert!(Instant::now() < deadline, "redis-server did not start");
            std::thread::sleep(Duration::from_millis(10));
        }
    }

    /// Stops it (SIGTERM: it writes its append-only file and exits).
    fn stop(&mut self) {
        if let Some(mut child) = self.child.take() {
            signal(&child, "-TERM");
            let _ = child.wait();
        }
    }

    async fn connection(&self) -> redis::aio::MultiplexedConnection {
        redis::Client::open(self.url())
            .unwrap()
            .get_multiplexed_async_connection()
            .await
            .unwrap()
    }

    /// A field of a job's hash.
    async fn job_field(&self, prefix: &str, id: &str, field: &str) -> Option<String> {
        let mut connection = self.connection().await;
        redis::cmd("HGET")
            .arg(format!("{prefix}:job:{id}"))
            .arg(field)
            .query_async(&mut connection)
            .await
            .unwrap()
    }
}

impl Drop for Redis {
    fn drop(&mut self) {
        if let Some(mut child) = self.child.take() {
            let _ = child.kill();
            let _ = child.wait();
        }
        let _ = std::fs::remove_dir_all(&self.dir);
    }
}

// ---------------------------------------------------------------- replicas

/// One server process; killed when dropped.
struct Replica {
    child: Option<Child>,
    base: String,
    log: PathBuf,
}

/// The settings every replica of a test shares.
#[derive(Clone)]
struct Fleet {
    env: Vec<(String, String)>,
    dir: PathBuf,
}

impl Fleet {
    /// Replicas on `redis` under their own prefix, 1 s leases.
    fn on(redis: &Redis, prefix: &str) -> Fleet {
        Fleet::embedded(prefix).with(&[
            ("MOTION_DESIGN_REDIS_URL", &redis.url()),
            ("MOTION_DESIGN_REDIS_PREFIX", prefix),
            ("MOTION_DESIGN_JOB_LEASE", "1s"),
            ("MOTION_DESIGN_REDIS_TIMEOUT", "500ms"),
        ])
    }

    /// Replicas of the embedded store (each its own).
    fn embedded(name: &str) -> Fleet {
        Fleet {
            env: vec![
                ("MOTION_DESIGN_WORKERS".into(), "1".into()),
                ("MOTION_DESIGN_QUEUE_CAPACITY".into(), "8".into()),
                ("MOTION_DESIGN_DRAIN_TIMEOUT".into(), "10s".into()),
                ("MOTION_DESIGN_SHUTDOWN_GRACE".into(), "100ms".into()),
            ],
            dir: scratch(name),
        }
    }

    fn with(mut self, env: &[(&str, &str)]) -> Fleet {
        for (name, value) in env {
            self.env.retain(|(n, _)| n != name);
            self.env.push(((*name).into(), (*value).into()));
        }
        self
    }

    /// A replica that is ready: alive and connected to its store, so a
    /// first submit does not race its first connection to Redis.
    async fn start(&self) -> Replica {
        let replica = self.start_alive().await;
        replica.until_ok("/readyz").await;
        replica
    }

    /// A replica that is alive (`/healthz`), whether or not its store can
    /// be reached.
    async fn start_alive(&self) -> Replica {
        let port = free_port();
        let log = self.dir.join(format!("replica-{port}.log"));
        let mut command = Command::new(BINARY);
        command.arg("serve");
        for (name, _) in std::env::vars() {
            if name.starts_with("MOTION_DESIGN_") {
                command.env_remove(name);
            }
        }
        command
            .envs(self.env.iter().map(|(n, v)| (n, v)))
            .env("MOTION_DESIGN_LISTEN", format!("127.0.0.1:{port}"))
            .env("RUST_LOG", "info")
            .stdout(Stdio::null())
            .stderr(std::fs::File::create(&log).unwrap());
        let child = command.spawn().unwrap();
        let replica = Replica {
            child: Some(child),
            base: format!("http://127.0.0.1:{port}"),
            log,
        };
        replica.until_ok("/healthz").await;
        replica
    }
}

impl Drop for Fleet {
    fn drop(&mut self) {
        let _ = std::fs::remove_dir_all(&self.dir);
    }
}

impl Replica {
    fn url(&self, path: &str) -> String {
        format!("{}{path}", self.base)
    }

    /// Waits (up to 10 s) until `path` answers 200.
    async fn until_ok(&self, path: &str) {
        let deadline = Instant::now() + Duration::from_secs(10);
        loop {
            if let Ok(answer) = client().get(self.url(path)).send().await
                && answer.status() == StatusCode::OK
            {
                return;
            }
            assert!(Instant::now() < deadline, "{path} never answered 200");
            tokio::time::sleep(Duration::from_millis(20)).await;
        }
    }

    fn pid(&self) -> u32 {
        self.child.as_ref().map_or(0, Child::id)
    }

    fn kill(&mut self) {
        if let Some(mut child) = self.child.take() {
            let _ = child.kill();
            let _ = child.wait();
        }
    }

    /// SIGTERM, then waits for the exit; true if it exited 0.
    async fn terminate(&mut self) -> bool {
        let Some(mut child) = self.child.take() else {
            return false;
        };
        signal(&child, "-TERM");
        tokio::task::spawn_blocking(move || child.wait().unwrap().success())
            .await
            .unwrap()
    }

    fn logs(&self) -> String {
        std::fs::read_to_string(&self.log).unwrap_or_default()
    }

    async fn submit(&self, job: &Value) -> String {
        let answer = client()
            .post(self.url("/v1/jobs"))
            .json(job)
            .send()
            .await
            .unwrap();
        let status = answer.status();
        let body: Value = answer.json().await.unwrap();
        assert_eq!(status, StatusCode::ACCEPTED, "{body}");
        body["id"].as_str().unwrap().to_owned()
    }

    async fn job(&self, id: &str) -> (StatusCode, Value) {
        let answer = client()
            .get(self.url(&format!("/v1/jobs/{id}")))
            .send()
            .await
            .unwrap();
        let status = answer.status();
        (status, answer.json().await.unwrap_or(Value::Null))
    }

    /// Polls job `id` until `done` holds for its document.
    async fn until(&self, id: &str, within: Duration, done: impl Fn(&Value) -> bool) -> Value {
        let deadline = Instant::now() + within;
        loop {
            let (status, body) = self.job(id).await;
            if status == StatusCode::OK && done(&body) {
                return body;
            }
            assert!(
                Instant::now() < deadline,
                "job {id} not there in {within:?}: {status} {body}"
            );
            tokio::time::sleep(Duration::from_millis(25)).await;
        }
    }

    async fn metrics(&self) -> String {
        client()
            .get(self.url("/metrics"))
            .send()
            .await
            .unwrap()
            .text()
            .await
            .unwrap()
    }
}

impl Drop for Replica {
    fn drop(&mut self) {
        self.kill();
    }
}

/// Sends a request: its status, headers and body (JSON, or the text as a string).
async fn send(request: reqwest::RequestBuilder) -> (StatusCode, reqwest::header::HeaderMap, Value) {
    let answer = request.send().await.unwrap();
    let (status, headers) = (answer.status(), answer.headers().clone());
    let text = answer.text().await.unwrap();
    let body = serde_json::from_str(&text).unwrap_or(Value::String(text));
    (status, headers, body)
}

fn client() -> reqwest::Client {
    reqwest::Client::builder()
        .timeout(Duration::from_secs(5))
        .build()
        .unwrap()
}

fn status_is(status: &'static str) -> impl Fn(&Value) -> bool {
    move |job| job["status"] == status
}

// ---------------------------------------------------------------- jobs

/// Solved in a few milliseconds.
fn small_job() -> Value {
    json!({
        "body": {"points": [[0.6, 0, 0], [-0.6, 0, 0], [0, 0.25, 0], [0, 0, 0.9]]},
        "keys": [
            {"time": 0, "rotation": {"w": 1, "x": 0, "y": 0, "z": 0}, "translation": [0, 0, 0]},
            {"time": 1, "rotation": {"axis": [0, 0, 1], "angle": 2.5}, "translation": [1, 0, 0]},
            {"time": 2, "rotation": {"axis": [1, 0, 0], "angle": 2.0}, "translation": [2, 1, 0]}
        ],
        "samples": {"count": 5}
    })
}

/// A finished job's run ended by itself (converged or at its own time
/// limit), not cancelled.
fn assert_ran_to_its_end(done: &Value) {
    let reason = &done["result"]["convergence"]["reason"];
    assert!(reason == "tolerance" || reason == "time_limit", "{done}");
}

/// The replica among `replicas` whose process holds job `id` (a consumer's
/// name starts with its process id).
async fn owner<'a>(
    redis: &Redis,
    prefix: &str,
    id: &str,
    replicas: &'a mut [Replica],
) -> &'a mut Replica {
    let deadline = Instant::now() + Duration::from_secs(5);
    loop {
        if let Some(owner) = redis.job_field(prefix, id, "owner").await {
            let pid = owner.split('-').next().unwrap_or_default().to_owned();
            if let Some(index) = replicas.iter().position(|r| r.pid().to_string() == pid) {
                return &mut replicas[index];
            }
        }
        assert!(Instant::now() < deadline, "job {id} has no owner");
        tokio::time::sleep(Duration::from_millis(20)).await;
    }
}

async fn attempts(redis: &Redis, prefix: &str, id: &str) -> u32 {
    redis
        .job_field(prefix, id, "attempts")
        .await
        .and_then(|n| n.parse().ok())
        .unwrap_or(0)
}

// ---------------------------------------------------------------- one suite, two stores

/// The lifecycle both stores keep: submitted on `a`, read, drawn, cancelled
/// and deleted on `b` (the same server for the embedded store).
async fn lifecycle(a: &Replica, b: &Replica) {
    let id = a.submit(&small_job()).await;
    let done = b
        .until(&id, Duration::from_secs(10), status_is("succeeded"))
        .await;
    assert_eq!(
        done["result"]["samples"].as_array().map(Vec::len),
        Some(5),
        "{done}"
    );
    assert!(done["started_at"].is_string() && done["finished_at"].is_string());
    let result = client()
        .get(b.url(&format!("/v1/jobs/{id}/result")))
        .send()
        .await
        .unwrap();
    assert_eq!(result.status(), StatusCode::OK);
    let result: Value = result.json().await.unwrap();
    assert_eq!(result["convergence"]["reason"], "tolerance");
    let plot = client()
        .get(b.url(&format!("/v1/jobs/{id}/plot.svg")))
        .send()
        .await
        .unwrap();
    assert_eq!(plot.status(), StatusCode::OK);
    assert!(plot.text().await.unwrap().contains("<svg"));

    // A big result (kept in a key of its own by the Redis store) and a glTF
    // answer (kept as text) read back whole.
    let mut big = small_job();
    big["samples"] = json!({"count": 2000});
    let big_id = a.submit(&big).await;
    let done = b
        .until(&big_id, Duration::from_secs(10), status_is("succeeded"))
        .await;
    assert_eq!(
        done["result"]["samples"].as_array().map(Vec::len),
        Some(2000)
    );
    let mut gltf = small_job();
    gltf["output"] = json!({"format": "gltf"});
    let gltf_id = a.submit(&gltf).await;
    let done = b
        .until(&gltf_id, Duration::from_secs(10), status_is("succeeded"))
        .await;
    assert_eq!(done["result"]["asset"]["version"], "2.0", "{done}");
    let (status, headers, _) =
        send(client().get(b.url(&format!("/v1/jobs/{gltf_id}/result")))).await;
    assert_eq!(status, StatusCode::OK);
    assert_eq!(headers["content-type"], "model/gltf+json");

    // Cancelled mid-run from `b`: stops within the cancellation latency.
    let slow = a.submit(&slow_job(20_000)).await;
    // Its progress shows on either replica while it runs.
    b.until(&slow, Duration::from_secs(5), |job| {
        job["status"] == "running" && job["progress"]["iteration"].is_u64()
    })
    .await;
    let asked = Instant::now();
    let cancel = client()
        .post(b.url(&format!("/v1/jobs/{slow}/cancel")))
        .send()
        .await
        .unwrap();
    assert_eq!(cancel.status(), StatusCode::ACCEPTED);
    let cancelled = a
        .until(&slow, Duration::from_secs(5), status_is("cancelled"))
        .await;
    assert!(
        asked.elapsed() < Duration::from_secs(2),
        "{:?}",
        asked.elapsed()
    );
    assert!(cancelled["finished_at"].is_string());

    // Deleted on `b`: gone everywhere, as an id of the past.
    let gone = client()
        .delete(b.url(&format!("/v1/jobs/{id}")))
        .send()
        .await
        .unwrap();
    assert_eq!(gone.status(), StatusCode::NO_CONTENT);
    let (status, body) = a.job(&id).await;
    assert_eq!(status, StatusCode::NOT_FOUND);
    assert_eq!(body["type"], "urn:motion-design:problem:job-not-found");
    let (status, _) = b.job("0190a6b4-0000-7000-8000-000000000000").await;
    assert_eq!(status, StatusCode::NOT_FOUND);
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_embedded_store_keeps_the_lifecycle() {
    let fleet = Fleet::embedded("lifecycle-memory");
    let server = fleet.start().await;
    lifecycle(&server, &server).await;
    let (_, _, ready) = send(client().get(server.url("/readyz"))).await;
    assert_eq!(ready["store"], "memory");
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_redis_store_keeps_the_lifecycle_across_replicas() {
    let redis = Redis::start("lifecycle-redis");
    let fleet = Fleet::on(&redis, "lifecycle");
    let a = fleet.start().await;
    let b = fleet.start().await;
    lifecycle(&a, &b).await;
    let (_, _, ready) = send(client().get(b.url("/readyz"))).await;
    assert_eq!(ready["store"], "redis");
    // The big result went to a key of its own, with the job's TTL.
    let mut connection = redis.connection().await;
    let keys: Vec<String> = redis::cmd("KEYS")
        .arg("lifecycle:result:*")
        .query_async(&mut connection)
        .await
        .unwrap();
    assert_eq!(keys.len(), 1, "{keys:?}");
    let ttl: i64 = redis::cmd("PTTL")
        .arg(&keys[0])
        .query_async(&mut connection)
        .await
        .unwrap();
    assert!(ttl > 0, "{ttl}");
    let claims = "motion_design_store_events_total{event=\"claim\"}";
    assert!(a.metrics().await.contains(claims) || b.metrics().await.contains(claims));
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_retention_bounds_hold_across_replicas() {
    let redis = Redis::start("retention");
    // At most two finished jobs, in all replicas together.
    let fleet = Fleet::on(&redis, "count").with(&[("MOTION_DESIGN_MAX_FINISHED_JOBS", "2")]);
    let (a, b) = (fleet.start().await, fleet.start().await);
    let mut ids = Vec::new();
    for replica in [&a, &b, &a] {
        let id = replica.submit(&small_job()).await;
        replica
            .until(&id, Duration::from_secs(10), status_is("succeeded"))
            .await;
        ids.push(id);
    }
    assert_eq!(
        b.job(&ids[0]).await.0,
        StatusCode::NOT_FOUND,
        "the oldest is forgotten"
    );
    for id in &ids[1..] {
        assert_eq!(b.job(id).await.0, StatusCode::OK);
    }
    // Results beyond the byte budget: only the newest is kept.
    let fleet = Fleet::on(&redis, "bytes").with(&[("MOTION_DESIGN_MAX_RETAINED_BYTES", "100")]);
    let c = fleet.start().await;
    let first = c.submit(&small_job()).await;
    c.until(&first, Duration::from_secs(10), status_is("succeeded"))
        .await;
    let second = c.submit(&small_job()).await;
    c.until(&second, Duration::from_secs(10), status_is("succeeded"))
        .await;
    assert_eq!(c.job(&first).await.0, StatusCode::NOT_FOUND);
    // And by age: the job's keys expire after --job-retention.
    let fleet = Fleet::on(&redis, "age").with(&[("MOTION_DESIGN_JOB_RETENTION", "300ms")]);
    let d = fleet.start().await;
    let id = d.submit(&small_job()).await;
    d.until(&id, Duration::from_secs(10), status_is("succeeded"))
        .await;
    tokio::time::sleep(Duration::from_millis(400)).await;
    let (status, body) = d.job(&id).await;
    assert_eq!(status, StatusCode::NOT_FOUND, "{body}");
    let mut connection = redis.connection().await;
    let keys: Vec<String> = redis::cmd("KEYS")
        .arg("age:job:*")
        .query_async(&mut connection)
        .await
        .unwrap();
    assert!(keys.is_empty(), "{keys:?}");
}

// ---------------------------------------------------------------- failures

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_job_of_a_killed_replica_is_finished_by_another() {
    let redis = Redis::start("crash");
    let prefix = "crash";
    let fleet = Fleet::on(&redis, prefix);
    let mut replicas = vec![fleet.start().await, fleet.start().await];
    let id = replicas[0].submit(&slow_job(1500)).await;
    replicas[0]
        .until(&id, Duration::from_secs(5), status_is("running"))
        .await;
    let victim = owner(&redis, prefix, &id, &mut replicas).await;
    let victim_pid = victim.pid();
    victim.kill();
    let survivor = replicas
        .iter()
        .find(|r| r.pid() != victim_pid && r.pid() != 0)
        .unwrap();
    let done = survivor
        .until(&id, Duration::from_secs(10), status_is("succeeded"))
        .await;
    assert_ran_to_its_end(&done);
    assert_eq!(attempts(&redis, prefix, &id).await, 2);
    assert!(
        survivor
            .metrics()
            .await
            .contains("motion_design_store_events_total{event=\"reclaim\"} 1")
    );
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn jobs_queued_when_every_replica_died_complete_after_a_restart() {
    let redis = Redis::start("restart");
    let fleet = Fleet::on(&redis, "restart");
    let mut a = fleet.start().await;
    let mut b = fleet.start().await;
    let mut ids = Vec::new();
    for replica in [&a, &b, &a, &b] {
        ids.push(replica.submit(&slow_job(300)).await);
    }
    a.kill();
    b.kill();
    let c = fleet.start().await;
    for id in &ids {
        c.until(id, Duration::from_secs(15), status_is("succeeded"))
            .await;
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_job_that_keeps_killing_its_worker_fails_as_poison() {
    let redis = Redis::start("poison");
    let prefix = "poison";
    // Two attempts allowed: the third claim fails the job.
    let fleet = Fleet::on(&redis, prefix).with(&[("MOTION_DESIGN_JOB_MAX_ATTEMPTS", "2")]);
    let id = {
        let first = fleet.start().await;
        first.submit(&slow_job(30_000)).await
    };
    // Each replica that claims the job dies of it (here: is killed while solving it).
    for attempt in 1..=2 {
        let mut replica = fleet.start().await;
        let deadline = Instant::now() + Duration::from_secs(10);
        while attempts(&redis, prefix, &id).await < attempt {
            assert!(Instant::now() < deadline, "attempt {attempt} never came");
            tokio::time::sleep(Duration::from_millis(20)).await;
        }
        replica.kill();
    }
    let last = fleet.start().await;
    let failed = last
        .until(&id, Duration::from_secs(10), status_is("failed"))
        .await;
    assert_eq!(
        failed["error"]["type"], "urn:motion-design:problem:job-crashed-workers",
        "{failed}"
    );
    assert_eq!(failed["error"]["status"], 500);
    assert!(
        failed["error"]["detail"]
            .as_str()
            .unwrap()
            .contains("--job-max-attempts 2")
    );
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_queue_bound_holds_across_replicas() {
    let redis = Redis::start("admission");
    let fleet = Fleet::on(&redis, "admission").with(&[("MOTION_DESIGN_QUEUE_CAPACITY", "2")]);
    let a = fleet.start().await;
    let b = fleet.start().await;
    // One job running on each replica's single worker...
    let first = a.submit(&slow_job(20_000)).await;
    let second = b.submit(&slow_job(20_000)).await;
    for id in [&first, &second] {
        a.until(id, Duration::from_secs(5), status_is("running"))
            .await;
    }
    // ...then two waiting, one submitted on each replica: the shared bound.
    let waiting = a.submit(&small_job()).await;
    b.submit(&small_job()).await;
    for replica in [&a, &b] {
        let refused = client()
            .post(replica.url("/v1/jobs"))
            .json(&small_job())
            .send()
            .await
            .unwrap();
        assert_eq!(refused.status(), StatusCode::SERVICE_UNAVAILABLE);
        assert!(refused.headers().contains_key("retry-after"));
        assert_eq!(
            refused.headers()["content-type"],
            "application/problem+json"
        );
        let problem: Value = refused.json().await.unwrap();
        assert_eq!(problem["type"], "urn:motion-design:problem:overloaded");
    }
    // A waiting job cancelled on one replica gives its place to a job
    // submitted on the other.
    let (status, _, _) = send(client().post(b.url(&format!("/v1/jobs/{waiting}/cancel")))).await;
    assert_eq!(status, StatusCode::ACCEPTED);
    a.submit(&small_job()).await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_redis_outage_is_503_and_not_ready_then_recovers() {
    let mut redis = Redis::start("outage");
    let fleet = Fleet::on(&redis, "outage");
    let a = fleet.start().await;
    let id = a.submit(&slow_job(2000)).await;
    a.until(&id, Duration::from_secs(5), status_is("running"))
        .await;
    redis.stop();

    let asked = Instant::now();
    let (status, body) = a.job(&id).await;
    assert_eq!(status, StatusCode::SERVICE_UNAVAILABLE, "{body}");
    assert_eq!(body["type"], "urn:motion-design:problem:store-unavailable");
    assert!(
        asked.elapsed() < Duration::from_secs(2),
        "{:?}",
        asked.elapsed()
    );
    let submitted = client()
        .post(a.url("/v1/jobs"))
        .json(&small_job())
        .send()
        .await
        .unwrap();
    assert_eq!(submitted.status(), StatusCode::SERVICE_UNAVAILABLE);
    assert_eq!(
        submitted.headers()["content-type"],
        "application/problem+json"
    );
    let ready = client().get(a.url("/readyz")).send().await.unwrap();
    assert_eq!(ready.status(), StatusCode::SERVICE_UNAVAILABLE);
    assert!(ready.text().await.unwrap().contains("store-unavailable"));
    // The synchronous route needs no store.
    let solved = client()
        .post(a.url("/v1/motions"))
        .json(&small_job())
        .send()
        .await
        .unwrap();
    assert_eq!(solved.status(), StatusCode::OK);

    redis.resume();
    a.until_ok("/readyz").await;
    // The run went on meanwhile; its final state is written once Redis is back.
    let done = a
        .until(&id, Duration::from_secs(15), status_is("succeeded"))
        .await;
    assert_ran_to_its_end(&done);
    let again = a.submit(&small_job()).await;
    a.until(&again, Duration::from_secs(10), status_is("succeeded"))
        .await;
    assert!(
        a.metrics()
            .await
            .contains("motion_design_redis_errors_total")
    );
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_replica_started_before_redis_is_not_ready_until_redis_is_up() {
    let mut redis = Redis::start("late");
    redis.stop();
    let fleet = Fleet::on(&redis, "late");
    // It starts (alive) without Redis, and says why it is not ready.
    let a = fleet.start_alive().await;
    let (status, headers, problem) = send(client().get(a.url("/readyz"))).await;
    assert_eq!(status, StatusCode::SERVICE_UNAVAILABLE);
    assert!(headers.contains_key("retry-after"));
    assert_eq!(
        problem["type"],
        "urn:motion-design:problem:store-unavailable"
    );
    assert!(
        problem["detail"].as_str().unwrap().contains("Redis"),
        "{problem}"
    );
    let asked = Instant::now();
    let (status, _, _) = send(client().post(a.url("/v1/jobs")).json(&small_job())).await;
    assert_eq!(status, StatusCode::SERVICE_UNAVAILABLE);
    assert!(
        asked.elapsed() < Duration::from_secs(2),
        "{:?}",
        asked.elapsed()
    );
    redis.resume();
    a.until_ok("/readyz").await;
    let id = a.submit(&small_job()).await;
    a.until(&id, Duration::from_secs(10), status_is("succeeded"))
        .await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn sigterm_hands_a_running_job_to_the_other_replica() {
    let redis = Redis::start("handover");
    let prefix = "handover";
    let fleet = Fleet::on(&redis, prefix).with(&[("MOTION_DESIGN_DRAIN_TIMEOUT", "500ms")]);
    let mut replicas = vec![fleet.start().await, fleet.start().await];
    let id = replicas[0].submit(&slow_job(2500)).await;
    replicas[0]
        .until(&id, Duration::from_secs(5), status_is("running"))
        .await;
    let leaving = owner(&redis, prefix, &id, &mut replicas).await;
    let leaving_pid = leaving.pid();
    let asked = Instant::now();
    assert!(leaving.terminate().await, "a clean exit after the handover");
    assert!(asked.elapsed() < Duration::from_secs(5));
    let staying = replicas
        .iter()
        .find(|r| r.pid() != leaving_pid && r.pid() != 0)
        .unwrap();
    let done = staying
        .until(&id, Duration::from_secs(10), status_is("succeeded"))
        .await;
    assert_ran_to_its_end(&done);
    // Released with its attempt counted, then claimed again.
    assert_eq!(attempts(&redis, prefix, &id).await, 2);
    // The replica that left holds nothing, and left the consumer group.
    let mut connection = redis.connection().await;
    let consumers: Vec<std::collections::HashMap<String, redis::Value>> = redis::cmd("XINFO")
        .arg("CONSUMERS")
        .arg(format!("{prefix}:stream"))
        .arg("solvers")
        .query_async(&mut connection)
        .await
        .unwrap();
    let names: Vec<String> = consumers
        .iter()
        .map(|consumer| redis::from_redis_value_ref(&consumer["name"]).unwrap())
        .collect();
    assert!(!names.is_empty(), "the staying replica is there");
    assert!(
        names
            .iter()
            .all(|name| !name.starts_with(&format!("{leaving_pid}-"))),
        "{names:?}"
    );
}

// ---------------------------------------------------------------- tokens

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn v1_needs_a_bearer_token_and_the_probes_stay_open() {
    let fleet = Fleet::embedded("tokens");
    let token_file = fleet.dir.join("tokens");
    std::fs::write(&token_file, "# mounted secret\nfile-token-9\n").unwrap();
    let fleet = fleet.with(&[
        (
            "MOTION_DESIGN_API_TOKEN",
            &format!("first-token-1,{}", token_file.display()),
        ),
        ("MOTION_DESIGN_METRICS_TOKEN", "metrics-token-5"),
    ]);
    let mut server = fleet.start().await;
    let openapi = server.url("/v1/openapi.yaml");

    let (status, headers, problem) = send(client().get(&openapi)).await;
    assert_eq!(status, StatusCode::UNAUTHORIZED);
    let challenge = headers["www-authenticate"].to_str().unwrap();
    assert!(challenge.starts_with("Bearer"), "{challenge}");
    assert_eq!(headers["content-type"], "application/problem+json");
    assert_eq!(problem["type"], "urn:motion-design:problem:unauthorized");

    // (route, token, status): a wrong token, another route's token, a
    // basic credential, and the right ones (given directly, or in the file).
    let bearer = |path: &str, token: &str| client().get(server.url(path)).bearer_auth(token);
    let cases = [
        (
            bearer("/v1/openapi.yaml", "first-token-2"),
            StatusCode::UNAUTHORIZED,
        ),
        (
            bearer("/v1/openapi.yaml", "first-token-1x"),
            StatusCode::UNAUTHORIZED,
        ),
        (bearer("/v1/openapi.yaml", ""), StatusCode::UNAUTHORIZED),
        (
            bearer("/v1/openapi.yaml", "metrics-token-5"),
            StatusCode::UNAUTHORIZED,
        ),
        (
            client()
                .get(&openapi)
                .basic_auth("first-token-1", Some("x")),
            StatusCode::UNAUTHORIZED,
        ),
        (bearer("/v1/openapi.yaml", "first-token-1"), StatusCode::OK),
        (bearer("/v1/openapi.yaml", "file-token-9"), StatusCode::OK),
        (
            client().post(server.url("/v1/jobs")).json(&small_job()),
            StatusCode::UNAUTHORIZED,
        ),
        (
            client()
                .post(server.url("/v1/jobs"))
                .bearer_auth("first-token-1")
                .json(&small_job()),
            StatusCode::ACCEPTED,
        ),
        // The probes stay open; /metrics has its own token.
        (client().get(server.url("/healthz")), StatusCode::OK),
        (client().get(server.url("/readyz")), StatusCode::OK),
        (
            client().get(server.url("/metrics")),
            StatusCode::UNAUTHORIZED,
        ),
        (
            bearer("/metrics", "first-token-1"),
            StatusCode::UNAUTHORIZED,
        ),
        (bearer("/metrics", "metrics-token-5"), StatusCode::OK),
    ];
    for (index, (request, expected)) in cases.into_iter().enumerate() {
        let (status, _, body) = send(request).await;
        assert_eq!(status, expected, "case {index}: {body}");
    }

    assert!(server.terminate().await);
    let logs = server.logs();
    assert!(logs.contains("listening"), "{logs}");
    for token in ["first-token", "file-token-9", "metrics-token-5"] {
        assert!(!logs.contains(token), "a token was logged: {logs}");
    }
}

#[test]
fn a_lease_too_short_to_renew_is_refused_at_start() {
    let started = Command::new(BINARY)
        .args(["serve", "--listen", "127.0.0.1:0", "--job-lease", "100ms"])
        .args(["--redis-url", "redis://127.0.0.1:9/0"])
        .env_remove("MOTION_DESIGN_LISTEN")
        .output()
        .unwrap();
    assert!(!started.status.success());
    let logs = String::from_utf8_lossy(&started.stderr);
    assert!(
        logs.contains("--job-lease must be at least 300ms"),
        "{logs}"
    );
}

#[test]
fn the_help_never_shows_a_token_from_the_environment() {
    let help = Command::new(BINARY)
        .args(["serve", "--help"])
        .env("MOTION_DESIGN_API_TOKEN", "help-token-3")
        .env("MOTION_DESIGN_REDIS_URL", "redis://user:pass-7@127.0.0.1/0")
        .output()
        .unwrap();
    let text = String::from_utf8_lossy(&help.stdout);
    assert!(text.contains("--api-token"), "{text}");
    assert!(
        !text.contains("help-token-3") && !text.contains("pass-7"),
        "{text}"
    );
}
