//! No allocation the size of the grid inside the Newton loop (issue 8,
//! part 7): every per-node vector an iteration needs is kept from the
//! iteration before. Counted by a global allocator that adds up the bytes
//! asked for, between two successive iterations' progress reports on the
//! job's grid. (One test in this binary, so that no other test allocates
//! beside it.)

mod motion_support;

use std::alloc::{GlobalAlloc, Layout, System};
use std::sync::atomic::{AtomicUsize, Ordering};

use motion_design::motion::{Control, Phase, Progress, solve};
use motion_support::*;

struct Counting;

static ALLOCATED: AtomicUsize = AtomicUsize::new(0);

// SAFETY: every call is passed on to the system allocator unchanged; the
// counter only adds up the sizes asked for.
unsafe impl GlobalAlloc for Counting {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        ALLOCATED.fetch_add(layout.size(), Ordering::Relaxed);
        // SAFETY: the caller's layout, as `GlobalAlloc::alloc` takes it.
        unsafe { System.alloc(layout) }
    }

    unsafe fn alloc_zeroed(&self, layout: Layout) -> *mut u8 {
        ALLOCATED.fetch_add(layout.size(), Ordering::Relaxed);
        // SAFETY: as above.
        unsafe { System.alloc_zeroed(layout) }
    }

    unsafe fn realloc(&self, ptr: *mut u8, layout: Layout, new_size: usize) -> *mut u8 {
        ALLOCATED.fetch_add(new_size, Ordering::Relaxed);
        // SAFETY: the caller's pointer and layout, as `GlobalAlloc::realloc` takes them.
        unsafe { System.realloc(ptr, layout, new_size) }
    }

    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        // SAFETY: the caller's pointer and layout.
        unsafe { System.dealloc(ptr, layout) }
    }
}

#[global_allocator]
static GLOBAL: Counting = Counting;

/// The bytes allocated between successive iterations on the answer's grid,
/// and its node count.
fn allocated_per_iteration(closed: bool, steps: usize, free: bool) -> (Vec<usize>, usize) {
    let mut rng = Rng(5);
    let points = random_points(&mut rng, 4);
    let mut keys = random_keys(&mut rng, 4, 1.5);
    if free {
        // A loop without an interpolated key, solved pinned.
        for key in &mut keys {
            key.weight = Some(1.0);
        }
    }
    let period = closed.then(|| keys[3].time - keys[0].time + 1.0);
    let problem = problem(&points, keys, E2, period, steps);
    // (Reserved ahead, so that the reports' own growth is not counted.)
    let mut reports: Vec<(usize, usize)> = Vec::with_capacity(1000);
    let mut progress = |report: &Progress| {
        if report.phase == Phase::Newton && report.iteration > 0 {
            reports.push((report.nodes, ALLOCATED.load(Ordering::Relaxed)));
        }
    };
    // A tolerance the rounding floor reaches: the run iterates to its end.
    let control = &mut Control {
        tolerance: 1e-14,
        progress: Some(&mut progress),
        ..Control::default()
    };
    let solution = solve(&problem, control).expect("a valid job");
    let nodes = solution.grid.len();
    let on_grid: Vec<usize> = reports
        .iter()
        .filter(|(n, _)| *n == nodes)
        .map(|&(_, bytes)| bytes)
        .collect();
    (on_grid.windows(2).map(|w| w[1] - w[0]).collect(), nodes)
}

#[test]
fn an_iteration_allocates_nothing_the_size_of_the_grid() {
    // Formed (1 500 steps between keys), and from the square root (3 000),
    // open and closed (the closed square root's solve adds a correction);
    // a loop without an interpolated key formed and from its square root
    // at 6 000 steps, 24 000 nodes: its iteration's allocations of fixed
    // size (the boxed factors, the cut's Woodbury matrices: about 13 KB,
    // since its steps are refined in the loop's own coordinates) would
    // cross the bound at 12 000.
    for (closed, steps, free) in [
        (false, 1_500, false),
        (true, 1_500, false),
        (false, 3_000, false),
        (true, 3_000, false),
        (true, 300, true),
        (true, 6_000, true),
    ] {
        let (per_iteration, nodes) = allocated_per_iteration(closed, steps, free);
        assert!(
            !per_iteration.is_empty(),
            "closed {closed} free {free} steps {steps}: fewer than two iterations on the grid"
        );
        // One vector of a double a node would be 8 bytes a node.
        let bound = nodes;
        assert!(
            per_iteration.iter().all(|&bytes| bytes < bound),
            "closed {closed} free {free} steps {steps} ({nodes} nodes): bytes allocated per iteration \
             {per_iteration:?}, not below {bound}"
        );
    }
}
