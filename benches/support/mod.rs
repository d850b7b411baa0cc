//! What the benchmarks share.

/// The binary's allocator, so that the figures are the shipped binary's.
#[global_allocator]
static ALLOCATOR: motion_design::allocator::LargeOnHugePages =
    motion_design::allocator::LargeOnHugePages;

/// The process's peak resident memory in MiB (Linux), monotone over the run.
pub fn peak_memory_mib() -> f64 {
    std::fs::read_to_string("/proc/self/status")
        .ok()
        .and_then(|s| {
            s.lines()
                .find(|l| l.starts_with("VmHWM:"))
                .and_then(|l| l.split_whitespace().nth(1)?.parse::<f64>().ok())
        })
        .map_or(f64::NAN, |kib| kib / 1024.0)
}
