//! Fixtures shared by the integration tests.

use serde_json::Value;

/// The job of issue 2 (`examples/issue-example.json`), as a person would send it.
pub fn example() -> Value {
    serde_json::from_str(include_str!("../../examples/issue-example.json"))
        .expect("the example job is JSON")
}
