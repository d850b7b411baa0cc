//! The smoothness energies `e3 E3 + e2 E2 + e1 E1` (seed: E2 gives the
//! cubic spline analogue, E1 geodesics, both the splines in tension; E3 the
//! quintic, minimum-jerk analogue), discretized in
//! [`crate::motion::energy`]. They are one term, not three: they share the
//! banded scalar matrix `L`, and one pass gives E1 and E2 (E3 one more).

use super::metric::Metric;
use crate::motion::energy::{self, NodeValue, Nodes, QuadraticForm};
use crate::motion::grid::Grid;
use crate::motion::problem::EnergyWeights;
use crate::motion::watch::Watch;

pub(in crate::motion) struct Smoothness {
    pub weights: EnergyWeights,
    /// `L` of `e3 E3 + e2 E2 + e1 E1 = sum_kl L_kl <X_k, X_l>`.
    pub form: QuadraticForm,
}

impl Smoothness {
    pub(in crate::motion) fn new(grid: &Grid, weights: EnergyWeights) -> Smoothness {
        Smoothness {
            weights,
            form: QuadraticForm::new(grid, weights),
        }
    }

    pub(super) fn value<T: NodeValue>(
        &self,
        grid: &Grid,
        x: &(impl Nodes<T> + ?Sized),
        metric: &impl Metric<T>,
        watch: &Watch<'_>,
    ) -> f64 {
        let parts = energy::parts(grid, x, |v| metric.weighted(1.0, v), watch);
        let smooth = self.weights.e2 * parts.e2 + self.weights.e1 * parts.e1;
        if self.weights.e3 == 0.0 {
            smooth
        } else {
            smooth + self.weights.e3 * energy::jerk(grid, x, |v| metric.weighted(1.0, v), watch)
        }
    }

    /// `(L X)_k`.
    pub(super) fn add_half_gradient<T: NodeValue>(
        &self,
        grid: &Grid,
        x: &(impl Nodes<T> + ?Sized),
        out: &mut [T],
        watch: &Watch<'_>,
    ) {
        energy::add_apply(grid, self.weights, x, out, watch);
    }

    pub(super) fn add_weights(&self, weights: &mut QuadraticForm) {
        for (k, diag) in weights.diag.iter_mut().enumerate() {
            *diag += self.form.diag[k];
        }
        for (k, band) in weights.band.iter_mut().enumerate() {
            for (d, b) in band.iter_mut().enumerate() {
                *b += self.form.band[k][d];
            }
        }
    }
}
