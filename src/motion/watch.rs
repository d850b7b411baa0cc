//! When a run must stop: the caller's cancellation flag and the deadline of
//! its time limit, looked at inside every loop over the nodes, not only
//! between Newton iterations, so that a stop takes effect within
//! milliseconds on any grid (a factorization at 10^6 nodes alone takes
//! about a second).

use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

use bytemuck::Zeroable;

/// Loops over nodes look at the watch once per this many nodes: a few tens
/// of microseconds of work between looks, and a look (a clock read) costs
/// well under 0.1 % of that.
pub(super) const NODES_PER_LOOK: usize = 4096;

/// Why a watched computation stopped.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Stop {
    Cancelled,
    TimeLimit,
}

/// The conditions a run stops on; `Watch::default()` never stops.
#[derive(Clone, Copy, Debug, Default)]
pub struct Watch<'a> {
    cancel: Option<&'a AtomicBool>,
    deadline: Option<Instant>,
}

impl<'a> Watch<'a> {
    /// Stops when `cancel` is set or `time_limit` has passed since `start`.
    pub fn new(
        cancel: Option<&'a AtomicBool>,
        time_limit: Option<Duration>,
        start: Instant,
    ) -> Watch<'a> {
        Watch {
            cancel,
            // A limit too far to represent is no limit.
            deadline: time_limit.and_then(|limit| start.checked_add(limit)),
        }
    }

    /// Whether to stop now, and why (cancellation first).
    pub fn stopped(&self) -> Option<Stop> {
        if self.cancel.is_some_and(|c| c.load(Ordering::Relaxed)) {
            return Some(Stop::Cancelled);
        }
        if self.deadline.is_some_and(|d| Instant::now() >= d) {
            return Some(Stop::TimeLimit);
        }
        None
    }

    /// [`Watch::stopped`] at every [`NODES_PER_LOOK`]-th node `k`.
    pub fn stopped_at(&self, k: usize) -> Option<Stop> {
        if k.is_multiple_of(NODES_PER_LOOK) {
            self.stopped()
        } else {
            None
        }
    }

    /// `node(k)` for every node `k < n`, looking at the watch as it goes;
    /// once it says stop, the rest are zero (the caller looks at the watch
    /// before using them).
    pub fn map_nodes<T: Zeroable>(&self, n: usize, node: impl FnMut(usize) -> T) -> Vec<T> {
        let mut out = Vec::new();
        self.map_nodes_into(&mut out, n, node);
        out
    }

    /// [`Watch::map_nodes`] into `out`, whose memory it reuses (the Newton
    /// loop's buffers: no allocation once they have grown to the grid).
    ///
    /// Storage too small for `n` is replaced by storage taken zeroed from
    /// the allocator, so that a stop leaves the nodes not yet reached
    /// untouched: writing zeros into fresh pages costs their page faults,
    /// and at 10^6 nodes filling one stopped vector so took up to 60 ms
    /// after the stop. (A block the allocator maps afresh comes zeroed by
    /// the system, untouched; one it recycles it zeroes itself, memory
    /// already resident, before the first node.)
    pub fn map_nodes_into<T: Zeroable>(
        &self,
        out: &mut Vec<T>,
        n: usize,
        mut node: impl FnMut(usize) -> T,
    ) {
        let zeroed = out.capacity() < n;
        if zeroed {
            // (The old storage goes first: a 10^6-node grid's peak memory
            // holds one of them, not both.)
            *out = Vec::new();
            *out = bytemuck::zeroed_vec(n);
        }
        out.clear();
        for k in 0..n {
            if self.stopped_at(k).is_some() {
                if zeroed {
                    // SAFETY: the capacity is at least `n`, and its memory
                    // past `k` is as the allocator zeroed it (`clear` and
                    // `push` up to `k` wrote only below), which is a value
                    // of `T: Zeroable`.
                    unsafe { out.set_len(n) };
                } else {
                    out.resize_with(n, T::zeroed);
                }
                break;
            }
            out.push(node(k));
        }
    }

    /// The sum of `node(k)` over the nodes `k < n`, looking at the watch as
    /// it goes; once it says stop, the partial sum.
    pub fn sum_nodes(&self, n: usize, node: impl FnMut(usize) -> f64) -> f64 {
        (0..n)
            .take_while(|&k| self.stopped_at(k).is_none())
            .map(node)
            .fold(0.0, |a, b| a + b)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_watch_stops_on_its_flag_and_its_deadline() {
        let flag = AtomicBool::new(false);
        let start = Instant::now();
        let watch = Watch::new(Some(&flag), Some(Duration::from_secs(3600)), start);
        assert_eq!(watch.stopped(), None);
        assert_eq!(watch.stopped_at(1), None);
        flag.store(true, Ordering::Relaxed);
        assert_eq!(watch.stopped(), Some(Stop::Cancelled));
        // Between looks it does not look.
        assert_eq!(watch.stopped_at(1), None);
        assert_eq!(watch.stopped_at(NODES_PER_LOOK), Some(Stop::Cancelled));
        let past = Watch::new(None, Some(Duration::ZERO), start);
        assert_eq!(past.stopped(), Some(Stop::TimeLimit));
        let far = Watch::new(None, Some(Duration::MAX), start);
        assert_eq!(far.stopped(), None);
        assert_eq!(Watch::default().stopped(), None);
    }

    /// A stopped map is `n` long, the nodes it reached mapped and the rest
    /// zero, on fresh storage and on reused storage alike; an unstopped one
    /// maps every node.
    #[test]
    fn a_stopped_map_leaves_the_rest_zero() {
        let n = 3 * NODES_PER_LOOK + 5;
        let flag = AtomicBool::new(false);
        let watch = Watch::new(Some(&flag), None, Instant::now());
        let one = |k: usize| (k + 1) as f64;
        let mapped = watch.map_nodes(n, one);
        assert!(mapped.iter().enumerate().all(|(k, &v)| v == one(k)));
        let stop_after = NODES_PER_LOOK + 7;
        let stopping = |k: usize| {
            if k == stop_after {
                flag.store(true, Ordering::Relaxed);
            }
            one(k)
        };
        // Fresh storage, then storage reused (filled before with ones).
        let fresh = watch.map_nodes(n, stopping);
        flag.store(false, Ordering::Relaxed);
        let mut reused = vec![1.0; n];
        watch.map_nodes_into(&mut reused, n, stopping);
        for stopped in [fresh, reused] {
            assert_eq!(stopped.len(), n);
            let reached = 2 * NODES_PER_LOOK;
            assert!((0..reached).all(|k| stopped[k] == one(k)));
            assert!(stopped[reached..].iter().all(|&v| v == 0.0));
        }
    }
}
