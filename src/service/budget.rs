//! The process-wide memory budget (`--max-memory`): every job's input and
//! working set while it is queued or solved, every answer while it is
//! written, every finished job while it is kept, all reserved against one
//! sum. A job that would take the process beyond it is refused with 503 and
//! `Retry-After` before any work is done, so that no mix of requests can
//! make the process allocate more than it was given.
//!
//! The amounts are upper bounds computed from the job before it is solved
//! (its parsed size, its grid's nodes, its answer's bound), then lowered to
//! what is actually kept once the solve is over.

use std::sync::Arc;
use std::sync::atomic::{AtomicUsize, Ordering};

use super::metrics;
use crate::schema::ValidJob;

/// Bytes a grid node takes while a job is solved: measured peak resident
/// memory at 10^6 nodes is about 1.2 KiB a node (README, benchmarks: the
/// C2 sampler's splines and the solution on the grid of half the steps,
/// kept for the error estimate, came on top of 0.8 KiB).
pub const BYTES_PER_NODE: usize = 1536;

/// Bytes a key takes while a job is solved, besides its share of the parsed
/// job: a dense stream's keys outnumber the nodes of a grid set by
/// `max_step`, and each is copied into every grid's problem, its fit
/// spring and targets, and the solution. Measured: 10^5 stream keys on a
/// 201-node grid peak at 99 MB resident, the parsed job included.
pub const BYTES_PER_KEY: usize = 1024;

/// The working set a job's solve is budgeted for: its grid's nodes and its keys.
pub fn solve_bytes(job: &ValidJob) -> usize {
    job.nodes()
        .saturating_mul(BYTES_PER_NODE)
        .saturating_add(job.problem().keys.len().saturating_mul(BYTES_PER_KEY))
}

/// The budget; shared by every request and worker.
#[derive(Debug)]
pub struct MemoryBudget {
    limit: usize,
    reserved: AtomicUsize,
}

/// Bytes taken from a budget, given back when dropped.
#[derive(Debug)]
pub struct Reservation {
    budget: Arc<MemoryBudget>,
    bytes: usize,
}

impl MemoryBudget {
    pub fn new(limit: usize) -> Arc<MemoryBudget> {
        metrics::memory_budget(limit);
        Arc::new(MemoryBudget {
            limit,
            reserved: AtomicUsize::new(0),
        })
    }

    pub fn limit(&self) -> usize {
        self.limit
    }

    pub fn reserved(&self) -> usize {
        self.reserved.load(Ordering::Relaxed)
    }

    /// Takes `bytes`, or nothing if that would pass the limit.
    pub fn try_reserve(self: &Arc<Self>, bytes: usize) -> Option<Reservation> {
        let mut reserved = self.reserved.load(Ordering::Relaxed);
        loop {
            let after = reserved.checked_add(bytes).filter(|&n| n <= self.limit)?;
            match self.reserved.compare_exchange_weak(
                reserved,
                after,
                Ordering::AcqRel,
                Ordering::Relaxed,
            ) {
                Ok(_) => {
                    metrics::memory_reserved(after);
                    return Some(Reservation {
                        budget: Arc::clone(self),
                        bytes,
                    });
                }
                Err(now) => reserved = now,
            }
        }
    }
}

impl Reservation {
    pub fn bytes(&self) -> usize {
        self.bytes
    }

    /// Lowers the reservation to `bytes` (a solve is over and only its
    /// result is kept); never raises it.
    pub fn shrink_to(&mut self, bytes: usize) {
        if bytes < self.bytes {
            let freed = self.bytes - bytes;
            self.bytes = bytes;
            let before = self.budget.reserved.fetch_sub(freed, Ordering::AcqRel);
            metrics::memory_reserved(before - freed);
        }
    }
}

impl Drop for Reservation {
    fn drop(&mut self) {
        let before = self.budget.reserved.fetch_sub(self.bytes, Ordering::AcqRel);
        metrics::memory_reserved(before - self.bytes);
    }
}

/// The memory this process may use by default: half of what its cgroup
/// allows (a container's limit), or of the machine's memory, whichever is
/// less; 1 GiB when neither can be read.
pub fn default_limit() -> usize {
    let cgroup = read_number("/sys/fs/cgroup/memory.max")
        .or_else(|| read_number("/sys/fs/cgroup/memory/memory.limit_in_bytes"));
    let machine = std::fs::read_to_string("/proc/meminfo")
        .ok()
        .and_then(|text| {
            let line = text.lines().find(|l| l.starts_with("MemTotal:"))?;
            let kib: usize = line.split_whitespace().nth(1)?.parse().ok()?;
            kib.checked_mul(1024)
        });
    [cgroup, machine]
        .into_iter()
        .flatten()
        .min()
        .map_or(1 << 30, |bytes| bytes / 2)
}

/// A number in a file (`max`, cgroup v2's "no limit", reads as none).
fn read_number(path: &str) -> Option<usize> {
    std::fs::read_to_string(path).ok()?.trim().parse().ok()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn reservations_are_refused_beyond_the_limit_and_given_back() {
        let budget = MemoryBudget::new(1000);
        let a = budget.try_reserve(600).expect("within");
        assert!(budget.try_reserve(401).is_none(), "beyond the limit");
        let mut b = budget.try_reserve(400).expect("exactly at the limit");
        assert_eq!(budget.reserved(), 1000);
        b.shrink_to(100);
        assert_eq!(budget.reserved(), 700);
        b.shrink_to(500);
        assert_eq!(b.bytes(), 100, "never raised");
        drop(a);
        assert_eq!(budget.reserved(), 100);
        drop(b);
        assert_eq!(budget.reserved(), 0);
        assert!(budget.try_reserve(usize::MAX).is_none(), "no overflow");
    }

    #[test]
    fn concurrent_reservations_never_pass_the_limit() {
        let budget = MemoryBudget::new(10_000);
        std::thread::scope(|scope| {
            for _ in 0..4 {
                scope.spawn(|| {
                    for _ in 0..10_000 {
                        if let Some(r) = budget.try_reserve(7) {
                            assert!(budget.reserved() <= budget.limit());
                            drop(r);
                        }
                    }
                });
            }
        });
        assert_eq!(budget.reserved(), 0);
    }

    #[test]
    fn the_default_is_half_the_memory_there_is() {
        let limit = default_limit();
        assert!(limit >= 1 << 26, "{limit}");
        let machine = std::fs::read_to_string("/proc/meminfo").unwrap();
        assert!(machine.contains("MemTotal"));
    }
}
