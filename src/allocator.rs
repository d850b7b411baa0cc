//! The process's allocator: the system's, with large blocks asked to live
//! on transparent huge pages.
//!
//! Why: a 10^6-node grid allocates a few hundred MB of per-node vectors
//! and factor storage. On 4 KiB pages, first touching them costs a page
//! fault per 4 KiB (about 10% of a run), and freeing them when a grid ends
//! or a run stops unmaps every page while holding the process's memory
//! map: stops of such runs came 20-80 ms late, all of it in the kernel.
//! On 2 MiB pages both are 512 times fewer (README, "Measured": stops
//! within 13 ms, runs about a tenth faster at 10^6 nodes).
//!
//! Only blocks allocated at [`LARGE`] or more are advised, and only the 2 MiB-aligned
//! pages wholly inside a block. A block glibc maps on its own (above its
//! mmap threshold, which it raises up to 32 MiB as large blocks are freed)
//! takes its advice away when it is freed. One glibc serves from its heap
//! (4 to 32 MiB, after a larger one was freed) leaves the advice on its
//! range: smaller allocations that reuse the range may then fault in a
//! whole huge page where 4 KiB would do, on memory the large block had made
//! resident already. Advice splits a block's mapping, so growing an
//! advised block copies it instead of remapping its pages; blocks grown by
//! reallocation are not advised, and the solver sizes its large vectors
//! once per grid. On kernels without transparent huge pages
//! (or with them set to `never`), and off Linux, there is no advice and the
//! allocator is the system's.
//!
//! The binaries install it (`#[global_allocator]` in `main.rs`, the
//! benchmarks and `tests/motion_stops.rs`); a program embedding the library
//! can do the same.

use std::alloc::{GlobalAlloc, Layout, System};

/// The smallest block advised onto huge pages: two of them, so that every
/// such block holds at least one whole aligned huge page.
pub const LARGE: usize = 2 * HUGE_PAGE;

/// The size of a transparent huge page (a PMD mapping) on x86-64 and on
/// arm64 with 4 KiB pages. Fixed rather than read from /sys, because an
/// allocator cannot allocate to read a file; on a kernel whose huge pages
/// are larger (arm64 with 64 KiB pages: 512 MiB) the advice still covers
/// the range given, and only the huge pages wholly inside it can be used.
const HUGE_PAGE: usize = 2 << 20;

/// The system allocator, with blocks allocated at [`LARGE`] bytes or more advised
/// onto transparent huge pages (`madvise(MADV_HUGEPAGE)`).
#[derive(Debug, Default, Clone, Copy)]
pub struct LargeOnHugePages;

impl LargeOnHugePages {
    /// Advises the whole huge pages inside `[block, block + size)`.
    fn advise(block: *mut u8, size: usize) {
        if block.is_null() {
            return;
        }
        #[cfg(any(target_os = "linux", target_os = "android"))]
        if let Some((start, end)) = huge_pages_inside(block as usize, size) {
            // SAFETY: `[start, end)` lies inside the block just allocated
            // (page-aligned, as madvise asks), and MADV_HUGEPAGE changes no
            // contents and no access rights: it is advice the kernel may
            // refuse, so its result is ignored, and `errno`, which a refusal
            // sets, is put back as the allocation's caller left it.
            unsafe {
                let errno = libc::__errno_location();
                let before = *errno;
                if libc::madvise(start as *mut libc::c_void, end - start, libc::MADV_HUGEPAGE) != 0
                {
                    *errno = before;
                }
            }
        }
    }
}

/// The whole huge pages inside a block of `size` bytes at address `block`,
/// as `[start, end)`, if the block is [`LARGE`] (and its end an address).
fn huge_pages_inside(block: usize, size: usize) -> Option<(usize, usize)> {
    if size < LARGE {
        return None;
    }
    let start = block.checked_next_multiple_of(HUGE_PAGE)?;
    let end = block.checked_add(size)? / HUGE_PAGE * HUGE_PAGE;
    (end > start).then_some((start, end))
}

// SAFETY: every method returns what `System` returns for the same call;
// the advice only changes how the kernel backs pages of a block the caller
// now owns.
unsafe impl GlobalAlloc for LargeOnHugePages {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        // SAFETY: the caller's contract for `alloc` is `System`'s.
        let block = unsafe { System.alloc(layout) };
        Self::advise(block, layout.size());
        block
    }

    unsafe fn alloc_zeroed(&self, layout: Layout) -> *mut u8 {
        // SAFETY: as for `alloc`.
        let block = unsafe { System.alloc_zeroed(layout) };
        Self::advise(block, layout.size());
        block
    }

    unsafe fn dealloc(&self, block: *mut u8, layout: Layout) {
        // SAFETY: `block` came from `System` with `layout` (via the above).
        unsafe { System.dealloc(block, layout) }
    }

    /// Not advised: a block grown by reallocation (a vector grown by
    /// pushes, a serialized answer) stays one mapping, which the system
    /// grows by remapping its pages; advice would split it, and each growth
    /// would copy it. The solver sizes its large vectors once.
    unsafe fn realloc(&self, block: *mut u8, layout: Layout, new_size: usize) -> *mut u8 {
        // SAFETY: as for `dealloc`; `new_size` is the caller's to vouch for.
        unsafe { System.realloc(block, layout, new_size) }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The advised range is whole huge pages inside the block, and a block
    /// of [`LARGE`] has one wherever it starts; smaller ones have none.
    #[test]
    fn only_whole_huge_pages_inside_a_block_are_advised() {
        for start in [0, 16, 4096, HUGE_PAGE - 16, HUGE_PAGE, HUGE_PAGE + 16] {
            for size in [LARGE, LARGE + 1, 3 * HUGE_PAGE - 1, 7 * HUGE_PAGE] {
                let (first, end) = huge_pages_inside(start, size).expect("a whole huge page");
                assert!(first >= start && end <= start + size, "{start} {size}");
                assert_eq!((first % HUGE_PAGE, end % HUGE_PAGE), (0, 0));
                // No whole huge page inside the block is left out.
                assert!(first - start < HUGE_PAGE && start + size - end < HUGE_PAGE);
            }
            assert_eq!(huge_pages_inside(start, LARGE - 1), None);
        }
        // A block whose end would not be an address has none.
        assert_eq!(huge_pages_inside(usize::MAX - LARGE, 2 * LARGE), None);
    }

    /// The kernel's own account (`/proc/self/smaps`): a large block from
    /// this allocator, once touched, is backed by huge pages; one from the
    /// system allocator is not where huge pages are given only on advice.
    #[test]
    fn a_large_block_is_backed_by_huge_pages() {
        let Ok(mode) = std::fs::read_to_string("/sys/kernel/mm/transparent_hugepage/enabled")
        else {
            return; // no transparent huge pages here: nothing to check
        };
        if mode.contains("[never]") {
            return;
        }
        // (Where the kernel may not compact memory for a huge page, a
        // fragmented machine could have none to give.)
        let defrag = std::fs::read_to_string("/sys/kernel/mm/transparent_hugepage/defrag")
            .unwrap_or_default();
        let layout = Layout::from_size_align(64 << 20, 64).unwrap();
        let touched = |allocator: &dyn Fn(Layout) -> *mut u8| {
            let block = allocator(layout);
            assert!(!block.is_null());
            // SAFETY: the block is `layout.size()` bytes, just allocated.
            unsafe { std::ptr::write_bytes(block, 1, layout.size()) };
            // The middle: advice splits the mapping, and the block's first
            // bytes (before its first whole huge page) stay outside it.
            (block, anon_huge_bytes(block as usize + layout.size() / 2))
        };
        // SAFETY: `layout` has a non-zero size.
        let (advised, huge) = touched(&|l| unsafe { LargeOnHugePages.alloc(l) });
        // SAFETY: `layout` has a non-zero size.
        let (plain, plain_huge) = touched(&|l| unsafe { System.alloc(l) });
        // Half the block at least: the kernel may lack free huge pages for
        // some of it, but not on a machine with memory to spare.
        assert!(
            huge >= layout.size() / 2 || defrag.contains("[never]"),
            "{huge} bytes on huge pages"
        );
        if mode.contains("[madvise]") {
            assert_eq!(
                plain_huge, 0,
                "the system allocator's block is on huge pages"
            );
        }
        // SAFETY: each block came from its allocator with `layout`.
        unsafe {
            LargeOnHugePages.dealloc(advised, layout);
            System.dealloc(plain, layout);
        }
    }

    /// `AnonHugePages` of the mapping holding `address`, in bytes.
    fn anon_huge_bytes(address: usize) -> usize {
        let smaps = std::fs::read_to_string("/proc/self/smaps").expect("smaps");
        let mut inside = false;
        for line in smaps.lines() {
            let mut fields = line.split_whitespace();
            let first = fields.next().unwrap_or_default();
            if let Some((low, high)) = first.split_once('-')
                && let (Ok(low), Ok(high)) = (
                    usize::from_str_radix(low, 16),
                    usize::from_str_radix(high, 16),
                )
            {
                inside = (low..high).contains(&address);
            } else if inside && first == "AnonHugePages:" {
                let kib: usize = fields.next().unwrap().parse().unwrap();
                return kib << 10;
            }
        }
        panic!("no mapping holds {address:#x}")
    }
}
