//! The linear solves of the method: the block-banded Cholesky factorization
//! of a formed matrix ([`banded`]), the banded QR of a matrix's square root
//! ([`square_root`], its rows built by [`systems`]), and the choice between
//! them.
//!
//! With E2 the formed matrices lose their smallest eigenvalues to rounding on
//! fine grids: their entries reach `h^-3` while those eigenvalues are of
//! order `h`. Factoring them from their square root keeps a solve accurate to
//! about `eps N^2`, at about twice the cost, so it is chosen only where the
//! formed matrix is too ill-conditioned ([`FORMED_RUN`]).

pub(super) mod banded;
pub(super) mod square_root;
pub(super) mod systems;

use nalgebra::Vector3;

use super::problem::Problem;
use super::watch::Watch;
use banded::Factor;
use systems::OrderedFactor;

/// The longest run of steps between interpolated keys of an E2 grid whose
/// Newton and flat matrices are still formed and Cholesky-factored: their
/// relative solve error, about eps N^3.5, is below 1e-4 here.
pub(super) const FORMED_RUN: usize = 2000;

/// The longest run of steps between interpolated keys of an E3 grid (whose
/// matrices are always formed: the square root has no E3 rows yet).
///
/// Why so much shorter than E2's [`FORMED_RUN`]: the formed E3 matrix's
/// entries reach `h^-5` while its smallest eigenvalues are of order `h`, so
/// its condition number grows like `N^6` (E2's like `N^4`) and a Cholesky
/// solve's relative error like `eps N^6`: a tenfold longer run costs six
/// digits, not four. Measured on an open three-key E3 job of the gripper
/// with the limit lifted (a one-off probe at commit 7f80f3b, not kept:
/// `random_keys(Rng(5), 3, 2.0)` of tests/motion_support, `steps_per_interval`
/// 64 to 2048): Newton reaches its tolerance in 3 iterations at
/// 512 steps, takes 100 iterations without reaching it at 1024 (its steps
/// from the inexact solve no longer converge), and at 2048 the matrix no
/// longer factors in double precision. The barycenter's flat solve, with
/// its iterative refinement from residuals formed by differences, keeps
/// second-order accuracy to 1024 (the Flash-Hogan profile). Longer runs
/// need the square-root factorization with four-block E3 rows.
pub(super) const FORMED_E3_RUN: usize = 512;

/// Whether the problem's Newton and flat matrices are factored from their
/// square root (E2 without E3 with a free run longer than [`FORMED_RUN`],
/// E3 with one longer than [`FORMED_E3_RUN`]) rather than formed.
pub(super) fn uses_square_root(problem: &Problem) -> bool {
    let run = problem.longest_free_run();
    if problem.energy.e3 != 0.0 {
        run > FORMED_E3_RUN
    } else {
        problem.energy.e2 != 0.0 && run > FORMED_RUN
    }
}

/// A factored symmetric positive definite matrix, formed or from its square
/// root: the one interface the iteration solves with.
pub(super) enum Factored {
    Formed(Box<Factor>),
    SquareRoot(Box<OrderedFactor>),
}

impl Factored {
    /// Overwrites `x` with the solution of `A y = x`, ending early (`x`
    /// partly solved) when `watch` says stop: each substitution is a pass
    /// over the nodes.
    pub(super) fn solve_watched(&self, x: &mut [Vector3<f64>], watch: &Watch<'_>) {
        match self {
            Factored::Formed(f) => f.solve_watched(x, watch),
            Factored::SquareRoot(f) => f.solve_watched(x, watch),
        }
    }
}
