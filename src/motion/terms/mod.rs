//! The objective as a sum of terms: the smoothness energies (E1, E2, E3),
//! the fit of approximated keys and the clamped end rows of prescribed
//! velocities and accelerations today; later energies (obstacle barriers,
//! dense fits) are each one more file here and one more
//! arm of [`Term`]'s matches, with no change to the iteration.
//!
//! Each of today's terms is a quadratic form in the node poses with scalar
//! weights. By the exact split of `d^2` (seed, eqs. 2-4) such a term acts
//! alike on the two halves of the motion, the barycenters (metric
//! `m |v|^2`) and the rotation matrices (metric `tr(V J V^T)`), so each term
//! gives, on either half: its value, half its gradient in the flat
//! coordinates, and the scalar weights of its Hessian blocks (the block of
//! weight `w` is `2 w` times the metric).

mod clamp;
mod fit;
mod metric;
mod smoothness;

use super::energy::{NodeValue, Nodes, QuadraticForm};
use super::grid::Grid;
use super::watch::Watch;
pub(super) use clamp::{Clamp, Order};
pub(super) use fit::{Fit, FitSpring};
pub(super) use metric::{Barycentric, Metric, Rotational};
pub(super) use smoothness::Smoothness;

/// What the terms pull toward on one half of the motion: the approximated
/// keys' values, one per fit spring ([`Fit`]), each a target `K` of the
/// nodes' kind ([`Nodes::Target`]), and the clamped end rows' targets, one
/// per clamped end row.
pub(super) struct Targets<'a, T, K = T> {
    pub keys: &'a [K],
    pub clamp: &'a [T],
}

// (Not derived: a derive would ask `T` and `K` to be `Copy`, where only
// references are copied.)
impl<T, K> Clone for Targets<'_, T, K> {
    fn clone(&self) -> Self {
        *self
    }
}

impl<T, K> Copy for Targets<'_, T, K> {}

/// One term of the objective.
pub(super) enum Term {
    Smoothness(Smoothness),
    Fit(Fit),
    Clamp(Clamp),
}

impl Term {
    /// The term's value on node values `x`.
    fn value<T: NodeValue, N: Nodes<T> + ?Sized>(
        &self,
        grid: &Grid,
        x: &N,
        targets: Targets<'_, T, N::Target>,
        metric: &impl Metric<T>,
        watch: &Watch<'_>,
    ) -> f64 {
        match self {
            Term::Smoothness(term) => term.value(grid, x, metric, watch),
            Term::Fit(term) => term.value(x, targets.keys, metric),
            Term::Clamp(term) => term.value(x, targets.clamp, metric),
        }
    }

    /// The term's quadratic part at `x`: its value with every target at
    /// zero (the change of a quadratic term along a step `x` is its
    /// gradient's part plus this).
    fn quadratic_part<T: NodeValue>(
        &self,
        grid: &Grid,
        x: &(impl Nodes<T> + ?Sized),
        metric: &impl Metric<T>,
        watch: &Watch<'_>,
    ) -> f64 {
        match self {
            Term::Smoothness(term) => term.value(grid, x, metric, watch),
            Term::Fit(term) => term.quadratic_part(x, metric),
            Term::Clamp(term) => term.quadratic_part(x, metric),
        }
    }

    /// Adds half the term's gradient in the flat coordinates to `out`.
    fn add_half_gradient<T: NodeValue, N: Nodes<T> + ?Sized>(
        &self,
        grid: &Grid,
        x: &N,
        targets: Targets<'_, T, N::Target>,
        out: &mut [T],
        watch: &Watch<'_>,
    ) {
        match self {
            Term::Smoothness(term) => term.add_half_gradient(grid, x, out, watch),
            Term::Fit(term) => term.add_half_gradient(x, targets.keys, out),
            Term::Clamp(term) => term.add_half_gradient(x, targets.clamp, out),
        }
    }

    /// How far apart two nodes the term couples can be.
    fn bandwidth(&self) -> usize {
        match self {
            Term::Smoothness(term) => term.form.bandwidth,
            Term::Fit(term) => usize::from(term.couples_neighbors()),
            Term::Clamp(term) => term.bandwidth(),
        }
    }

    /// Adds the term's Hessian weights: `weights.diag[k]` for node `k`'s own
    /// block, `weights.band[k][d - 1]` for its coupling to node `k + d`.
    fn add_weights(&self, weights: &mut QuadraticForm) {
        match self {
            Term::Smoothness(term) => term.add_weights(weights),
            Term::Fit(term) => term.add_weights(weights),
            Term::Clamp(term) => term.add_weights(weights),
        }
    }
}

/// The objective: the sum of its terms, in a fixed order (so that every sum
/// rounds alike wherever it is taken). Its passes over the nodes end early
/// when its run's watch says stop, with partial values that the run looks
/// at the watch before using ([`super::watch`]).
pub(super) struct Objective<'w> {
    terms: Vec<Term>,
    /// The Hessian weights of the whole objective.
    pub weights: QuadraticForm,
    watch: Watch<'w>,
}

impl<'w> Objective<'w> {
    pub(super) fn new(grid: &Grid, terms: Vec<Term>, watch: Watch<'w>) -> Objective<'w> {
        let bandwidth = terms.iter().map(Term::bandwidth).max().unwrap_or(0);
        let mut weights = QuadraticForm {
            diag: vec![0.0; grid.len()],
            band: vec![[0.0; crate::motion::linalg::banded::MAX_BANDWIDTH]; grid.len()],
            bandwidth,
        };
        for term in &terms {
            term.add_weights(&mut weights);
        }
        Objective {
            terms,
            weights,
            watch,
        }
    }

    /// The objective's value on one half of the motion.
    pub(super) fn value<T: NodeValue, N: Nodes<T> + ?Sized>(
        &self,
        grid: &Grid,
        x: &N,
        targets: Targets<'_, T, N::Target>,
        metric: &impl Metric<T>,
    ) -> f64 {
        self.terms
            .iter()
            .map(|term| term.value(grid, x, targets, metric, &self.watch))
            .fold(0.0, |a, b| a + b)
    }

    /// How stiffly each node holds a common shift of every node: the row
    /// sums of the Hessian weights of every term but the smoothness
    /// energies, whose differences a shift does not change (so their row
    /// sums are zero in exact arithmetic, and in floating point the rounding
    /// of entries of `h^-3`).
    pub(super) fn shift_stiffness(&self, grid: &Grid) -> Vec<f64> {
        let n = grid.len();
        let mut weights = QuadraticForm {
            diag: vec![0.0; n],
            band: vec![[0.0; crate::motion::linalg::banded::MAX_BANDWIDTH]; n],
            bandwidth: self.weights.bandwidth,
        };
        for term in &self.terms {
            if !matches!(term, Term::Smoothness(_)) {
                term.add_weights(&mut weights);
            }
        }
        let mut sums = weights.diag.clone();
        for k in 0..n {
            for d in 1..=weights.bandwidth {
                if let Some(l) = grid.neighbor(k, d as isize) {
                    let w = weights.band[k][d - 1];
                    sums[k] += w;
                    sums[l] += w;
                }
            }
        }
        sums
    }

    /// The fit of approximated keys.
    pub(super) fn fit(&self) -> &Fit {
        self.terms
            .iter()
            .find_map(|term| match term {
                Term::Fit(fit) => Some(fit),
                _ => None,
            })
            .expect("every objective has a fit term")
    }

    /// The objective's quadratic part at `x` ([`Term::quadratic_part`]).
    pub(super) fn quadratic_part<T: NodeValue>(
        &self,
        grid: &Grid,
        x: &(impl Nodes<T> + ?Sized),
        metric: &impl Metric<T>,
    ) -> f64 {
        self.terms
            .iter()
            .map(|term| term.quadratic_part(grid, x, metric, &self.watch))
            .fold(0.0, |a, b| a + b)
    }

    /// Half the objective's gradient in the flat coordinates, at every node.
    pub(super) fn half_gradient<T: NodeValue, N: Nodes<T> + ?Sized>(
        &self,
        grid: &Grid,
        x: &N,
        targets: Targets<'_, T, N::Target>,
    ) -> Vec<T> {
        let mut out = Vec::with_capacity(x.len());
        self.half_gradient_into(grid, x, targets, &mut out);
        out
    }

    /// [`Objective::half_gradient`] into `out`, whose memory it reuses.
    pub(super) fn half_gradient_into<T: NodeValue, N: Nodes<T> + ?Sized>(
        &self,
        grid: &Grid,
        x: &N,
        targets: Targets<'_, T, N::Target>,
        out: &mut Vec<T>,
    ) {
        out.clear();
        out.resize(x.len(), T::zero());
        for term in &self.terms {
            term.add_half_gradient(grid, x, targets, out, &self.watch);
        }
    }
}
