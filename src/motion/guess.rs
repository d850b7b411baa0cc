//! The initial guesses for the node rotations: slerp between consecutive
//! keys, and the unconstrained R^12 minimizer (every matrix entry a flat
//! spline) projected onto SO(3). The iteration starts from the better of the
//! two, unless grid sequencing (`sequencing.rs`) gives it a coarse
//! solution. Public so that tests can compare the optimum with them.

use nalgebra::{Matrix3, UnitQuaternion, Vector3};

use super::newton::Iterate;
use super::pose::{so3_exp, so3_log};
use super::problem::Problem;
use super::setup::Setup;
use super::terms::Targets;

/// The initial guess by slerp between consecutive keys along the shorter rotation.
pub fn slerp_rotations(problem: &Problem) -> Vec<Matrix3<f64>> {
    slerp(&Setup::new(problem))
}

/// The initial guess by the unconstrained R^12 minimizer projected onto SO(3)
/// by the J-weighted polar decomposition.
pub fn projected_spline_rotations(problem: &Problem) -> Vec<Matrix3<f64>> {
    projected_spline(&Setup::new(problem))
}

/// The better of the slerp and projected-spline guesses (by the objective),
/// `None` when neither is finite.
pub(super) fn best(setup: &Setup<'_>) -> Option<Iterate> {
    [slerp(setup), projected_spline(setup)]
        .into_iter()
        .map(|r| {
            let q: Vec<UnitQuaternion<f64>> = r
                .iter()
                .map(|m| {
                    UnitQuaternion::from_rotation_matrix(
                        &nalgebra::Rotation3::from_matrix_unchecked(*m),
                    )
                })
                .collect();
            Iterate::new(setup, q)
        })
        .filter(|x| x.objective.is_finite())
        .min_by(|a, b| a.objective.total_cmp(&b.objective))
}

/// The slerp guess: between consecutive keys along the shorter rotation.
pub(super) fn slerp(setup: &Setup<'_>) -> Vec<Matrix3<f64>> {
    let keys: Vec<Matrix3<f64>> = setup.problem.keys.iter().map(|k| k.pose.matrix()).collect();
    let logs: Vec<Vector3<f64>> = (0..keys.len())
        .map(|a| so3_log(&(keys[a].transpose() * keys[(a + 1) % keys.len()])))
        .collect();
    setup.watch.map_nodes(setup.grid.len(), |k| {
        let (a, _, s) = setup.key_segment(k);
        if s == 0.0 {
            keys[a]
        } else {
            keys[a] * so3_exp(&(logs[a] * s))
        }
    })
}

/// The unconstrained R^12 minimizer (every matrix entry a flat spline)
/// projected back onto SO(3) by the J-weighted polar decomposition.
pub(super) fn projected_spline(setup: &Setup<'_>) -> Vec<Matrix3<f64>> {
    let mut y = slerp(setup);
    let targets: Vec<Matrix3<f64>> = setup.target.iter().map(|p| p.matrix()).collect();
    let rotation_targets = setup.rotation_targets();
    for column in 0..3 {
        let mut x: Vec<Vector3<f64>> = y.iter().map(|m| m.column(column).into_owned()).collect();
        let of = |m: &[Matrix3<f64>]| -> Vec<Vector3<f64>> {
            m.iter().map(|m| m.column(column).into_owned()).collect()
        };
        let key_matrices: Vec<Matrix3<f64>> =
            rotation_targets.keys.iter().map(|y| y.matrix).collect();
        let (keys, clamp) = (of(&key_matrices), of(rotation_targets.clamp));
        // A guess: one round is as good as two.
        let column_targets = Targets {
            keys: &keys,
            clamp: &clamp,
        };
        if setup.solve_flat(&mut x, column_targets, 1).is_none() {
            // Out of range: the slerp guess stands in.
            return slerp(setup);
        }
        for (m, x) in y.iter_mut().zip(&x) {
            m.set_column(column, x);
        }
    }
    y.iter()
        .zip(&setup.fixed)
        .zip(&targets)
        .map(|((y, &fixed), target)| {
            if fixed {
                *target
            } else {
                polar_rotation(&(y * setup.second_moment))
            }
        })
        .collect()
}

/// The rotation closest to `a` in the Frobenius sense, `argmax_R tr(R^T a)`.
///
/// Newton's iteration for the polar factor, `X <- (X + X^-T) / 2`, converges
/// quadratically from a matrix with positive determinant and costs a few 3x3
/// inverses; a singular or reflecting `a` (possible with a planar body, whose
/// `J` has rank 2) takes the SVD with the determinant fixed.
fn polar_rotation(a: &Matrix3<f64>) -> Matrix3<f64> {
    let scale = a.norm();
    if scale > 0.0 && a.determinant() > 1e-6 * scale.powi(3) {
        let mut x = a / scale;
        for _ in 0..30 {
            let Some(inverse) = x.try_inverse() else {
                break;
            };
            let next = (x + inverse.transpose()) * 0.5;
            let change = (next - x).norm();
            x = next;
            if change < 1e-15 {
                return x;
            }
        }
    }
    let svd = a.svd(true, true);
    match (svd.u, svd.v_t) {
        (Some(u), Some(v_t)) => {
            let sign = (u * v_t).determinant().signum();
            u * Matrix3::from_diagonal(&Vector3::new(1.0, 1.0, sign)) * v_t
        }
        _ => Matrix3::identity(),
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::motion::testing::Stream;
    #[test]
    fn polar_rotation_is_the_closest_rotation() {
        let mut rng = Stream(9);
        for _ in 0..20 {
            let r = UnitQuaternion::from_scaled_axis(rng.vector(3.0))
                .to_rotation_matrix()
                .into_inner();
            let s = Matrix3::from_fn(|i, j| if i == j { 1.5 + rng.next() } else { 0.0 });
            let planar = Matrix3::from_diagonal(&Vector3::new(2.0, 0.5, 0.0));
            for stretch in [s, planar] {
                // a = R S with S symmetric positive semidefinite: the polar factor is R.
                let p = polar_rotation(&(r * stretch));
                assert!((p - r).norm() < 1e-12, "{p} vs {r}");
            }
        }
    }
}
