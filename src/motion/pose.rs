//! Poses and the small SO(3) toolkit of the solver.

use nalgebra::{Matrix3, Rotation3, UnitQuaternion, Vector3};

/// A rigid pose: a body point `x0` goes to `rotation * x0 + translation`.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Pose {
    pub rotation: UnitQuaternion<f64>,
    pub translation: Vector3<f64>,
}

impl Pose {
    pub fn new(rotation: UnitQuaternion<f64>, translation: Vector3<f64>) -> Pose {
        Pose {
            rotation,
            translation,
        }
    }

    pub fn identity() -> Pose {
        Pose::new(UnitQuaternion::identity(), Vector3::zeros())
    }

    /// Where the pose puts the body point `x0`.
    pub fn apply(&self, x0: &Vector3<f64>) -> Vector3<f64> {
        self.rotation * x0 + self.translation
    }

    /// The pose `self` followed by `other`: `x -> other(self(x))`.
    pub fn then(&self, other: &Pose) -> Pose {
        Pose::new(
            other.rotation * self.rotation,
            other.rotation * self.translation + other.translation,
        )
    }

    pub fn matrix(&self) -> Matrix3<f64> {
        self.rotation.to_rotation_matrix().into_inner()
    }
}

/// The skew matrix `[w]x` with `[w]x v = w x v`.
pub fn hat(w: &Vector3<f64>) -> Matrix3<f64> {
    Matrix3::new(0.0, -w.z, w.y, w.z, 0.0, -w.x, -w.y, w.x, 0.0)
}

/// The vector of the skew part: `vee([w]x) = w`; for any `A`,
/// `vee(A) = (A32 - A23, A13 - A31, A21 - A12) / 2`.
pub fn vee(a: &Matrix3<f64>) -> Vector3<f64> {
    Vector3::new(a.m32 - a.m23, a.m13 - a.m31, a.m21 - a.m12) * 0.5
}

/// The exponential map of SO(3).
pub fn so3_exp(w: &Vector3<f64>) -> Matrix3<f64> {
    Rotation3::new(*w).into_inner()
}

/// The principal logarithm of a rotation matrix (angle in [0, pi]).
pub fn so3_log(r: &Matrix3<f64>) -> Vector3<f64> {
    // Direct (Shepperd) conversion: `r` is a rotation to rounding, so the
    // iterative nearest-rotation search of `from_matrix` is not needed.
    UnitQuaternion::from_rotation_matrix(&Rotation3::from_matrix_unchecked(*r)).scaled_axis()
}

#[cfg(test)]
mod tests {
    use super::*;

    fn sample_vectors() -> Vec<Vector3<f64>> {
        vec![
            Vector3::new(0.3, -0.2, 0.5),
            Vector3::new(1e-5, 2e-5, -1e-5),
            Vector3::new(2.0, 1.0, -0.4),
            Vector3::new(0.0, 0.0, 3.0),
        ]
    }

    #[test]
    fn hat_is_the_cross_product_and_vee_inverts_it() {
        let a = Vector3::new(0.3, -1.2, 2.0);
        let b = Vector3::new(-0.7, 0.4, 0.1);
        assert!((hat(&a) * b - a.cross(&b)).norm() < 1e-15);
        assert!((vee(&hat(&a)) - a).norm() < 1e-15);
    }

    #[test]
    fn log_inverts_exp() {
        for w in sample_vectors() {
            assert!((so3_log(&so3_exp(&w)) - w).norm() < 1e-12, "{w}");
        }
    }
}
