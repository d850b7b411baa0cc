//! libFuzzer on raw bytes as a job document: the same promises as the
//! proptest fuzzer (`tests/fuzz_jobs.rs`), checked by the same code.

#![no_main]

use libfuzzer_sys::fuzz_target;

#[path = "../../tests/fuzz_support/mod.rs"]
mod fuzz_support;

fuzz_target!(|input: &[u8]| {
    if let Err(failure) = fuzz_support::check_job(input)
        && !fuzz_support::known_open(input, &failure)
    {
        panic!("{failure}");
    }
});
