//! The two halves of `d^2` (seed, eqs. 2-4) that every term is measured in:
//! `m |v|^2` on barycenters and `tr(V J V^T)` on rotation matrices.

use nalgebra::{Matrix3, Vector3};

/// One half of `d^2` (seed, eqs. 2-4), times a weight.
pub(in crate::motion) trait Metric<T> {
    fn weighted(&self, weight: f64, v: &T) -> f64;
}

/// The barycentric half, `m |v|^2`.
pub(in crate::motion) struct Barycentric {
    pub mass: f64,
}

impl Metric<Vector3<f64>> for Barycentric {
    fn weighted(&self, weight: f64, v: &Vector3<f64>) -> f64 {
        weight * self.mass * v.norm_squared()
    }
}

/// The rotational half, `tr(V J V^T)`.
pub(in crate::motion) struct Rotational {
    pub second_moment: Matrix3<f64>,
}

impl Metric<Matrix3<f64>> for Rotational {
    fn weighted(&self, weight: f64, v: &Matrix3<f64>) -> f64 {
        // tr(V J V^T) = <V J, V>_F: one matrix product, not two.
        weight * (v * self.second_moment).dot(v)
    }
}
