//! The fit of approximated keys: `sum_i rho_i d^2(X(t_i), P_i)` (the seed's
//! approximation variant), which splits into a barycentric and a rotational
//! half like every `d^2`.
//!
//! A key on a node is a spring on that node. A key between nodes (a dense
//! stream on a grid set by `max_step`) evaluates the motion by the chord
//! between its neighboring nodes, `X(t_i) = (1 - a) X_k + a X_{k+1}`
//! ([`Grid::key_stencil`]): still a quadratic form with scalar weights, so
//! the split of `d^2` and the decoupled barycenter solve hold, and it adds
//! only a coupling of neighbors, inside the band. It differs from the
//! samples' C2 spline by at most `h^2 |X''| / 8`, the order of the grid.

use super::metric::Metric;
use crate::motion::energy::{NodeValue, Nodes, QuadraticForm};
use crate::motion::grid::Grid;
use crate::motion::problem::Problem;

/// One approximated key's spring.
#[derive(Clone, Copy, Debug)]
pub(in crate::motion) struct FitSpring {
    /// The key's index in the problem.
    pub key: usize,
    pub weight: f64,
    /// The node at or before the key.
    pub node: usize,
    /// The node after it and the key's fraction `a` of the step between
    /// them, for a key between nodes.
    pub next: Option<(usize, f64)>,
}

impl FitSpring {
    /// The motion at the key's time, by the chord between its nodes.
    pub(in crate::motion) fn at<T: NodeValue>(&self, x: &(impl Nodes<T> + ?Sized)) -> T {
        match self.next {
            None => x[self.node],
            Some((l, a)) => x[self.node] * (1.0 - a) + x[l] * a,
        }
    }

    /// The motion at the key's time less the key's value `y`, `(X_k - y) +
    /// a (X_l - X_k)`: each part formed as a difference (`Nodes::offset`,
    /// `Nodes::step`), so that a node close to its key keeps the digits of
    /// their offset.
    pub(in crate::motion) fn deviation<T: NodeValue, N: Nodes<T> + ?Sized>(
        &self,
        x: &N,
        y: &N::Target,
    ) -> T {
        let offset = x.offset(self.node, y);
        match self.next {
            None => offset,
            Some((l, a)) => offset + x.step(self.node, l) * a,
        }
    }
}

pub(in crate::motion) struct Fit {
    /// One per approximated key, in key order.
    pub springs: Vec<FitSpring>,
}

impl Fit {
    pub(in crate::motion) fn new(problem: &Problem, grid: &Grid) -> Fit {
        let springs = problem
            .keys
            .iter()
            .enumerate()
            .filter_map(|(i, key)| {
                let weight = key.weight?;
                let (node, next) = grid.key_stencil(i);
                Some(FitSpring {
                    key: i,
                    weight,
                    node,
                    next,
                })
            })
            .collect();
        Fit { springs }
    }

    /// `targets[j]` is spring `j`'s key value.
    pub(in crate::motion) fn value<T: NodeValue, N: Nodes<T> + ?Sized>(
        &self,
        x: &N,
        targets: &[N::Target],
        metric: &impl Metric<T>,
    ) -> f64 {
        self.springs
            .iter()
            .zip(targets)
            .map(|(s, y)| metric.weighted(s.weight, &s.deviation(x, y)))
            // Not `sum()`: the sum of no f64 terms is -0.0, which a result would print.
            .fold(0.0, |a, b| a + b)
    }

    /// `sum rho_i |X(t_i)|^2` in the metric.
    pub(super) fn quadratic_part<T: NodeValue>(
        &self,
        x: &(impl Nodes<T> + ?Sized),
        metric: &impl Metric<T>,
    ) -> f64 {
        self.springs
            .iter()
            .map(|s| metric.weighted(s.weight, &s.at(x)))
            .fold(0.0, |a, b| a + b)
    }

    /// `rho_i (X(t_i) - y_i)`, shared by the key's nodes by their weights.
    pub(super) fn add_half_gradient<T: NodeValue, N: Nodes<T> + ?Sized>(
        &self,
        x: &N,
        targets: &[N::Target],
        out: &mut [T],
    ) {
        for (s, y) in self.springs.iter().zip(targets) {
            let pull = s.deviation(x, y) * s.weight;
            match s.next {
                None => out[s.node] = out[s.node] + pull,
                Some((l, a)) => {
                    out[s.node] = out[s.node] + pull * (1.0 - a);
                    out[l] = out[l] + pull * a;
                }
            }
        }
    }

    /// Whether some key falls between nodes (coupling them).
    pub(in crate::motion) fn couples_neighbors(&self) -> bool {
        self.springs.iter().any(|s| s.next.is_some())
    }

    /// The Hessian weights of the springs on nodes (`on_node`) or between
    /// nodes (`!on_node`): the square-root systems take the first as rows of
    /// one node and the second with the small part.
    pub(in crate::motion) fn add_weights_where(&self, weights: &mut QuadraticForm, on_node: bool) {
        for s in self.springs.iter().filter(|s| s.next.is_none() == on_node) {
            match s.next {
                None => weights.diag[s.node] += s.weight,
                Some((l, a)) => {
                    weights.diag[s.node] += s.weight * (1.0 - a) * (1.0 - a);
                    weights.diag[l] += s.weight * a * a;
                    weights.band[s.node][0] += s.weight * a * (1.0 - a);
                }
            }
        }
    }

    pub(super) fn add_weights(&self, weights: &mut QuadraticForm) {
        self.add_weights_where(weights, true);
        self.add_weights_where(weights, false);
    }
}
