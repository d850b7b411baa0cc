//! The fit of approximated keys: `sum_k rho_k d^2(X_k, P_k)` over the nodes
//! of keys with a weight `rho_k` (the seed's approximation variant), which
//! splits into a barycentric and a rotational half like every `d^2`.

use super::metric::Metric;
use crate::motion::energy::{NodeValue, QuadraticForm};

pub(in crate::motion) struct Fit {
    /// `rho_k` at an approximated key's node, else 0.
    pub spring: Vec<f64>,
}

impl Fit {
    pub(super) fn value<T: NodeValue>(
        &self,
        x: &[T],
        targets: &[T],
        metric: &impl Metric<T>,
    ) -> f64 {
        (0..x.len())
            .filter(|&k| self.spring[k] > 0.0)
            .map(|k| metric.weighted(self.spring[k], &(x[k] - targets[k])))
            // Not `sum()`: the sum of no f64 terms is -0.0, which a result would print.
            .fold(0.0, |a, b| a + b)
    }

    /// `sum rho_k |x_k|^2` in the metric.
    pub(super) fn quadratic_part<T: NodeValue>(&self, x: &[T], metric: &impl Metric<T>) -> f64 {
        (0..x.len())
            .filter(|&k| self.spring[k] > 0.0)
            .map(|k| metric.weighted(self.spring[k], &x[k]))
            .fold(0.0, |a, b| a + b)
    }

    /// `rho_k (x_k - y_k)`.
    pub(super) fn add_half_gradient<T: NodeValue>(&self, x: &[T], targets: &[T], out: &mut [T]) {
        for k in (0..x.len()).filter(|&k| self.spring[k] > 0.0) {
            out[k] = out[k] + (x[k] - targets[k]) * self.spring[k];
        }
    }

    pub(super) fn add_weights(&self, weights: &mut QuadraticForm) {
        for (diag, rho) in weights.diag.iter_mut().zip(&self.spring) {
            *diag += rho;
        }
    }
}
