//! A job that keeps a solver thread busy, for the service tests that need
//! one running while they queue, cancel, disconnect or shut down.

use serde_json::{Value, json};

/// Fig. 1's loop kept clear of a post (`examples/fig1-around-post.json`)
/// on 1280 nodes: its barrier continuation takes about 1600 Newton steps,
/// some 20 s of one core on the 2-core test machine, so it runs until its
/// `time_limit_ms` or until the test stops it. A tolerance out of reach no
/// longer keeps a run going (a run ends at its rounding floor: the
/// 40 001-node grid this was stopped within a second), and a grid whose
/// work alone took that long would pass the node cap and, in memory, the
/// budget of the tests that run several at once (10^6 nodes: about 7 s
/// and 1.2 GB).
pub fn slow_job(time_limit_ms: u64) -> Value {
    let mut job: Value = serde_json::from_str(include_str!("../../examples/fig1-around-post.json"))
        .expect("the example job is JSON");
    job["discretization"] = json!({"steps_per_interval": 256});
    job["samples"] = json!({"count": 11});
    job["output"] = json!({});
    job["solver"] = json!({"max_iterations": 10000, "time_limit_ms": time_limit_ms});
    job
}
