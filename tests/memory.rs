//! The server's resident memory stays bounded by its budgets, whatever the
//! jobs hold: the real binary, its memory read from /proc.
//!
//! Before the memory budget, 30 finished asynchronous jobs of 8 MB each held
//! 1 085 MiB resident, though their results total about 1 MB: every
//! finished job kept its parsed input, which no limit counted.

use std::io::{BufRead, BufReader};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

use serde_json::{Value, json};

struct Server {
    child: Child,
    base: String,
}

impl Drop for Server {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

/// Starts `motion-design serve` on a free loopback port with `flags`.
fn serve(flags: &[&str]) -> Server {
    let port = std::net::TcpListener::bind("127.0.0.1:0")
        .unwrap()
        .local_addr()
        .unwrap()
        .port();
    let listen = format!("127.0.0.1:{port}");
    let mut child = Command::new(env!("CARGO_BIN_EXE_motion-design"))
        .args(["serve", "--listen", &listen])
        .args(flags)
        .env("RUST_LOG", "warn")
        .stderr(Stdio::piped())
        .spawn()
        .expect("the binary starts");
    // Drain its log so that it never blocks on a full pipe.
    let stderr = child.stderr.take().unwrap();
    std::thread::spawn(move || for _ in BufReader::new(stderr).lines() {});
    let started = Instant::now();
    while std::net::TcpStream::connect(&listen).is_err() {
        assert!(
            started.elapsed() < Duration::from_secs(10),
            "never listened"
        );
        std::thread::sleep(Duration::from_millis(20));
    }
    Server {
        child,
        base: format!("http://{listen}"),
    }
}

/// The process's resident memory, in MiB.
fn resident_mib(pid: u32) -> f64 {
    let status = std::fs::read_to_string(format!("/proc/{pid}/status")).unwrap();
    let line = status.lines().find(|l| l.starts_with("VmRSS:")).unwrap();
    let kib: f64 = line.split_whitespace().nth(1).unwrap().parse().unwrap();
    kib / 1024.0
}

/// A job of almost `bytes` bytes: a body of that many feature points, solved
/// on a tiny grid with a tiny answer.
fn big_input_job(bytes: usize) -> Vec<u8> {
    let mut points = String::with_capacity(bytes);
    let mut i = 0usize;
    while points.len() + 64 < bytes {
        if i > 0 {
            points.push(',');
        }
        let angle = i as f64 * 0.37;
        points.push_str(&format!(
            "[{:.6},{:.6},{:.6}]",
            angle.cos(),
            angle.sin(),
            (i % 1000) as f64 * 1e-3
        ));
        i += 1;
    }
    let job = json!({
        "body": {"points": "POINTS"},
        "keys": [
            {"time": 0, "rotation": {"w": 1, "x": 0, "y": 0, "z": 0}, "translation": [0, 0, 0]},
            {"time": 1, "rotation": {"axis": [0, 0, 1], "angle": 1.0}, "translation": [1, 0, 0]}
        ],
        "discretization": {"steps_per_interval": 4},
        "samples": {"count": 3}
    })
    .to_string();
    job.replace("\"POINTS\"", &format!("[{points}]"))
        .into_bytes()
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn finished_jobs_with_large_inputs_keep_resident_memory_bounded() {
    let retained_mib = 64;
    let server = serve(&[
        "--workers",
        "1",
        "--max-retained-bytes",
        &(retained_mib << 20).to_string(),
    ]);
    let client = reqwest::Client::new();
    let job = big_input_job(8_000_000);
    let before = resident_mib(server.child.id());
    let mut ids = Vec::new();
    for _ in 0..30 {
        let answer = client
            .post(format!("{}/v1/jobs", server.base))
            .header("content-type", "application/json")
            .body(job.clone())
            .send()
            .await
            .unwrap();
        assert_eq!(answer.status(), 202);
        let id = answer.json::<Value>().await.unwrap()["id"]
            .as_str()
            .unwrap()
            .to_owned();
        // One at a time, as the attack's client did, each to its end.
        let started = Instant::now();
        loop {
            let view: Value = client
                .get(format!("{}/v1/jobs/{id}", server.base))
                .send()
                .await
                .unwrap()
                .json()
                .await
                .unwrap();
            if view["status"] == "succeeded" {
                break;
            }
            assert!(started.elapsed() < Duration::from_secs(30), "{view}");
            tokio::time::sleep(Duration::from_millis(20)).await;
        }
        ids.push(id);
    }
    let after = resident_mib(server.child.id());
    // 30 jobs of 8 MB each: 240 MB of input, 290 000 feature points each.
    // What is kept is bounded by the retention's budget; what parsing takes
    // is taken again by each job, not added up.
    assert!(
        after < before + 3.0 * retained_mib as f64 + 120.0,
        "resident {before:.0} -> {after:.0} MiB"
    );
    // The newest jobs are still readable; the oldest were forgotten.
    let newest = client
        .get(format!("{}/v1/jobs/{}", server.base, ids[29]))
        .send()
        .await
        .unwrap();
    assert_eq!(newest.status(), 200);
    let oldest = client
        .get(format!("{}/v1/jobs/{}", server.base, ids[0]))
        .send()
        .await
        .unwrap();
    assert_eq!(oldest.status(), 404);
    eprintln!("resident memory: {before:.0} MiB before, {after:.0} MiB after 30 jobs");
}
