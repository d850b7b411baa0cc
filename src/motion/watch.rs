//! When a run must stop: the caller's cancellation flag and the deadline of
//! its time limit, looked at inside every loop over the nodes, not only
//! between Newton iterations, so that a stop takes effect within
//! milliseconds on any grid (a factorization at 10^6 nodes alone takes
//! about a second).

use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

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
    /// once it says stop, the rest are `rest` (the caller looks at the
    /// watch before using them).
    pub fn map_nodes<T: Clone>(&self, n: usize, rest: T, node: impl FnMut(usize) -> T) -> Vec<T> {
        let mut out = Vec::with_capacity(n);
        self.map_nodes_into(&mut out, n, rest, node);
        out
    }

    /// [`Watch::map_nodes`] into `out`, whose memory it reuses (the Newton
    /// loop's buffers: no allocation once they have grown to the grid).
    pub fn map_nodes_into<T: Clone>(
        &self,
        out: &mut Vec<T>,
        n: usize,
        rest: T,
        mut node: impl FnMut(usize) -> T,
    ) {
        out.clear();
        // One allocation, not the doublings of a vector grown by pushes
        // (and their copies).
        out.reserve(n);
        for k in 0..n {
            if self.stopped_at(k).is_some() {
                out.resize(n, rest);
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
}
