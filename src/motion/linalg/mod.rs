//! The linear solves of the method: the block-banded Cholesky factorization
//! of a formed matrix ([`banded`]), the banded QR of a matrix's square root
//! ([`square_root`], its rows built by [`systems`]), and the choice between
//! them.
//!
//! With E2 the formed matrices lose their smallest eigenvalues to rounding on
//! fine grids: their entries reach `h^-3` (E3: `h^-5`) while those
//! eigenvalues are of order `h`. Factoring them from their square root keeps
//! a solve accurate to about `eps N^2` (E3: `eps N^3`), at about twice the
//! cost, so it is chosen only where the formed matrix is too ill-conditioned
//! ([`FORMED_RUN`], [`FORMED_E3_RUN`]).

pub(super) mod banded;
pub(super) mod free_loop;
pub(super) mod square_root;
pub(super) mod systems;

use nalgebra::Vector3;

use super::problem::Problem;
use super::watch::Watch;
use banded::Factor;
use free_loop::FreeLoop;
use systems::OrderedFactor;

/// The longest run of steps between interpolated keys of an E2 grid whose
/// Newton and flat matrices are still formed and Cholesky-factored: their
/// relative solve error, about eps N^3.5, is below 1e-4 here.
pub(super) const FORMED_RUN: usize = 2000;

/// The longest run of steps between interpolated keys of an E3 grid whose
/// Newton and flat matrices are still formed and Cholesky-factored; longer
/// runs are factored from their square root (E3's four-node rows, seed's
/// minimum-jerk energy), whose condition number grows like `N^3` only.
///
/// Why so much shorter than E2's [`FORMED_RUN`]: the formed E3 matrix's
/// entries reach `h^-5` while its smallest eigenvalues are of order `h`, so
/// its condition number grows like `N^6` (E2's like `N^4`) and a Cholesky
/// solve's relative error like `eps N^6`: a tenfold longer run costs six
/// digits, not four. Measured on an open three-key E3 job of the gripper
/// (`random_keys(Rng(5), 3, 2.0)` of tests/motion_support): with the
/// formed matrix Newton reaches its tolerance in 3 iterations at 512 steps
/// per interval and takes 100 without reaching it at 1024 (at 2048 the
/// matrix no longer factors); with the square root, 3 iterations at 1024.
/// Why not the square root everywhere: it costs more per factorization,
/// and below this the formed matrix still converges in as many or a few
/// more iterations: an open E3 job of 10^5 nodes took 1.2 s formed
/// against 1.8 s from the square root at 250 steps per interval, 1.7 s
/// against 2.0 s at 350, 1.7 s (5 iterations) against 2.0 s (3) at 500
/// (2026-12-15, the 2-core machine under a load of about 4).
pub(super) const FORMED_E3_RUN: usize = 512;

/// Whether the problem's Newton and flat matrices are factored from their
/// square root (E2 without E3 with a free run longer than [`FORMED_RUN`],
/// or as ill-conditioned by uneven steps; E3 with a run longer than
/// [`FORMED_E3_RUN`]) rather than formed.
///
/// Uneven steps: the formed E2 matrix's entries reach `h_min^-3` where its
/// soft modes are set by the long steps, so its rounding grows like the
/// cube of the step ratio against an even run's `N^3.5` ([`FORMED_RUN`]).
/// Keys 1e-8 of the span apart made it useless at small damping: the
/// damped steps were taken (the model held at damping 1e-5) but gained
/// only linearly, 15 percent an iteration, and undamped ones were wrong
/// (sweeps of close keys, 2026-12-21).
pub(super) fn uses_square_root(problem: &Problem) -> bool {
    let run = problem.longest_free_run();
    if problem.energy.e3 != 0.0 {
        run > FORMED_E3_RUN
    } else {
        let ratio = problem.step_ratio();
        problem.energy.e2 != 0.0
            && (run as f64).powf(3.5) * ratio.powi(3) > (FORMED_RUN as f64).powf(3.5)
    }
}

/// A factored symmetric positive definite matrix, formed or from its square
/// root: the one interface the iteration solves with.
pub(super) enum Factored {
    Formed(Box<Factor>),
    SquareRoot(Box<OrderedFactor>),
    /// A closed loop without a fixed node, through its pinned factor.
    FreeLoop(Box<FreeLoop>),
}

impl Factored {
    /// The factor's storage, for the next factorization of a matrix of
    /// the same size ([`FactorBlocks`]).
    pub(super) fn into_blocks(self) -> FactorBlocks {
        match self {
            Factored::Formed(f) => f.into_blocks(),
            Factored::SquareRoot(f) => f.factor.into_blocks(),
            Factored::FreeLoop(f) => f.into_blocks(),
        }
    }

    /// Overwrites `x` with the solution of `A y = x`, ending early (`x`
    /// partly solved) when `watch` says stop: each substitution is a pass
    /// over the nodes.
    pub(super) fn solve_watched(&self, x: &mut [Vector3<f64>], watch: &Watch<'_>) {
        match self {
            Factored::Formed(f) => f.solve_watched(x, watch),
            Factored::SquareRoot(f) => f.solve_watched(x, watch),
            Factored::FreeLoop(f) => f.solve_watched(x, watch),
        }
    }
}

/// A factor's storage, handed from one factorization to the next of the
/// same size, so that an iteration factors into memory it already has:
/// fresh memory costs page faults on every write (216 bytes a node for a
/// bandwidth-2 factor), more than the factorization's own stores.
/// `Default` holds none. A factorization writes every block it later
/// reads, so the blocks handed over need no zeroing.
#[derive(Default)]
pub struct FactorBlocks {
    pub(super) lower: Vec<nalgebra::Matrix3<f64>>,
    pub(super) diag_inverse: Vec<nalgebra::Matrix3<f64>>,
    /// A closed square root's solve's correction vector (its memory only).
    pub(super) scratch: Vec<nalgebra::Vector3<f64>>,
    /// A periodic formed factor's border rows, two or three nodes wide.
    pub(super) border_two: Vec<nalgebra::SMatrix<f64, 3, 6>>,
    pub(super) border_three: Vec<nalgebra::SMatrix<f64, 3, 9>>,
    /// A free loop's rigid mode, its stiffness and a right-hand side
    /// ([`free_loop::FreeLoop`]).
    pub(super) free_loop: LoopBlocks,
}

/// The per-node storage of a free loop's solve beside its pinned factor:
/// its rigid mode, the mode's stiffness and a right-hand side's memory.
#[derive(Default)]
pub struct LoopBlocks {
    pub(super) mode: Vec<nalgebra::Matrix3<f64>>,
    pub(super) stiffness: Vec<nalgebra::Matrix3<f64>>,
    pub(super) column: Vec<Vector3<f64>>,
}

impl FactorBlocks {
    /// `blocks` if it holds `n` blocks, else `n` fresh zero ones.
    pub(super) fn sized(
        blocks: Vec<nalgebra::Matrix3<f64>>,
        n: usize,
    ) -> Vec<nalgebra::Matrix3<f64>> {
        if blocks.len() == n {
            blocks
        } else {
            zero_blocks(n)
        }
    }
}

/// `n` zero 3x3 blocks, for a factor's or a matrix's storage. Taken from
/// the allocator already zeroed (`calloc`, fresh pages from the system for
/// large sizes) rather than written zero by zero: at 10^6 nodes a factor's
/// 3 x 10^6 blocks are 216 MB, whose filling took 50-90 ms before the
/// factorization's first look at the watch. Zeroed pages cost nothing
/// until the factorization writes them, inside its watched loop.
pub(super) fn zero_blocks(n: usize) -> Vec<nalgebra::Matrix3<f64>> {
    bytemuck::zeroed_vec(n)
}
