//! The moving body: its mass distribution is all the metric needs (seed, eq. 4).

use nalgebra::{Matrix3, SymmetricEigen, Vector3};

use super::pose::Pose;

/// A body given by its mass, barycenter and second moment
/// `J = sum w (x - s)(x - s)^T` about the barycenter.
#[derive(Clone, Debug)]
pub struct Body {
    mass: f64,
    barycenter: Vector3<f64>,
    second_moment: Matrix3<f64>,
    /// Weighted feature points, for drawing and feature paths: the given ones,
    /// or the six equivalent points of seed eq. (5) for a mass distribution.
    feature_points: Vec<(Vector3<f64>, f64)>,
}

#[derive(Clone, Debug, PartialEq, thiserror::Error)]
pub enum BodyError {
    #[error("a body needs at least one feature point")]
    NoPoints,
    #[error("weights has {weights} entries for {points} points")]
    WeightCount { points: usize, weights: usize },
    #[error("weight {index} must be positive and finite")]
    Weight { index: usize },
    #[error("point {index} has a coordinate that is not finite")]
    Point { index: usize },
    #[error("mass must be positive and finite")]
    Mass,
    #[error("barycenter must be finite")]
    Barycenter,
    #[error("second moment must be finite and symmetric")]
    SecondMomentNotSymmetric,
    #[error("second moment must be positive semidefinite (smallest eigenvalue {smallest:e})")]
    SecondMomentNotSemidefinite { smallest: f64 },
    #[error(
        "the body's second moment has rank {rank} < 2 (all feature points on one line): \
         it does not determine rotations about that line"
    )]
    RankDeficient { rank: usize },
}

/// Eigenvalues below this fraction of the largest count as zero for the rank.
const RANK_TOLERANCE: f64 = 1e-10;

impl Body {
    /// The body of weighted feature points (weights default to 1).
    pub fn from_points(
        points: &[Vector3<f64>],
        weights: Option<&[f64]>,
    ) -> Result<Body, BodyError> {
        if points.is_empty() {
            return Err(BodyError::NoPoints);
        }
        if let Some(w) = weights {
            if w.len() != points.len() {
                return Err(BodyError::WeightCount {
                    points: points.len(),
                    weights: w.len(),
                });
            }
            if let Some(index) = w.iter().position(|w| !(w.is_finite() && *w > 0.0)) {
                return Err(BodyError::Weight { index });
            }
        }
        if let Some(index) = points.iter().position(|p| !p.iter().all(|c| c.is_finite())) {
            return Err(BodyError::Point { index });
        }
        let weight = |i: usize| weights.map_or(1.0, |w| w[i]);
        let mass: f64 = (0..points.len()).map(weight).sum();
        let barycenter = points
            .iter()
            .enumerate()
            .fold(Vector3::zeros(), |acc, (i, p)| acc + p * weight(i))
            / mass;
        let second_moment = points
            .iter()
            .enumerate()
            .fold(Matrix3::zeros(), |acc, (i, p)| {
                let d = p - barycenter;
                acc + d * d.transpose() * weight(i)
            });
        let feature_points = points
            .iter()
            .enumerate()
            .map(|(i, p)| (*p, weight(i)))
            .collect();
        Body::checked(mass, barycenter, second_moment, Some(feature_points))
    }

    /// The body of a mass distribution.
    pub fn from_moments(
        mass: f64,
        barycenter: Vector3<f64>,
        second_moment: Matrix3<f64>,
    ) -> Result<Body, BodyError> {
        Body::checked(mass, barycenter, second_moment, None)
    }

    fn checked(
        mass: f64,
        barycenter: Vector3<f64>,
        second_moment: Matrix3<f64>,
        feature_points: Option<Vec<(Vector3<f64>, f64)>>,
    ) -> Result<Body, BodyError> {
        if !(mass.is_finite() && mass > 0.0) {
            return Err(BodyError::Mass);
        }
        if !barycenter.iter().all(|c| c.is_finite()) {
            return Err(BodyError::Barycenter);
        }
        let scale = second_moment.abs().max();
        if !second_moment.iter().all(|c| c.is_finite())
            || (second_moment - second_moment.transpose()).abs().max() > 1e-9 * scale
        {
            return Err(BodyError::SecondMomentNotSymmetric);
        }
        let second_moment = (second_moment + second_moment.transpose()) * 0.5;
        let eigen = SymmetricEigen::new(second_moment);
        let largest = eigen.eigenvalues.max();
        let smallest = eigen.eigenvalues.min();
        if smallest < -RANK_TOLERANCE * largest.max(0.0) || largest <= 0.0 && smallest < 0.0 {
            return Err(BodyError::SecondMomentNotSemidefinite { smallest });
        }
        let rank = eigen
            .eigenvalues
            .iter()
            .filter(|&&l| largest > 0.0 && l > RANK_TOLERANCE * largest)
            .count();
        if rank < 2 {
            return Err(BodyError::RankDeficient { rank });
        }
        let feature_points = feature_points.unwrap_or_else(|| {
            // Seed eq. (5): six points of mass m/6 at s +- f_j e_j have the same
            // barycenter and second moment when 2 (m/6) f_j^2 = lambda_j.
            let mut points = Vec::with_capacity(6);
            for j in 0..3 {
                let f = (3.0 * eigen.eigenvalues[j].max(0.0) / mass).sqrt();
                let axis = eigen.eigenvectors.column(j).into_owned();
                for sign in [1.0, -1.0] {
                    points.push((barycenter + axis * (sign * f), mass / 6.0));
                }
            }
            points
        });
        Ok(Body {
            mass,
            barycenter,
            second_moment,
            feature_points,
        })
    }

    /// The same body with lengths times `length` and masses times `mass`
    /// (exact for powers of two, as [`super::units`] passes).
    pub(super) fn scaled(&self, length: f64, mass: f64) -> Body {
        Body {
            mass: self.mass * mass,
            barycenter: self.barycenter * length,
            second_moment: self.second_moment * mass * length * length,
            feature_points: self
                .feature_points
                .iter()
                .map(|(x, w)| (x * length, w * mass))
                .collect(),
        }
    }

    pub fn mass(&self) -> f64 {
        self.mass
    }

    pub fn barycenter(&self) -> Vector3<f64> {
        self.barycenter
    }

    pub fn second_moment(&self) -> Matrix3<f64> {
        self.second_moment
    }

    /// The inertia tensor about the barycenter, `tr(J) 1 - J`: the metric of
    /// body-frame angular velocities, `|R [w]x|^2_J = w^T I w`.
    pub fn inertia(&self) -> Matrix3<f64> {
        Matrix3::identity() * self.second_moment.trace() - self.second_moment
    }

    pub fn feature_points(&self) -> &[(Vector3<f64>, f64)] {
        &self.feature_points
    }

    /// Where a pose puts the barycenter: `q = R s + p`.
    pub fn barycenter_at(&self, pose: &Pose) -> Vector3<f64> {
        pose.apply(&self.barycenter)
    }

    /// Seed eq. (2): the weighted sum of squared feature-point distances.
    pub fn distance_squared(&self, a: &Pose, b: &Pose) -> f64 {
        let dq = self.barycenter_at(a) - self.barycenter_at(b);
        let dr = a.matrix() - b.matrix();
        self.mass * dq.norm_squared() + (dr * self.second_moment * dr.transpose()).trace()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::UnitQuaternion;

    fn gripper() -> Body {
        let points = [
            Vector3::new(0.6, 0.0, 0.0),
            Vector3::new(-0.6, 0.0, 0.0),
            Vector3::new(0.0, 0.25, 0.0),
            Vector3::new(0.0, 0.0, 0.9),
        ];
        Body::from_points(&points, Some(&[1.0, 1.0, 1.0, 2.0])).unwrap()
    }

    #[test]
    fn distance_splits_into_barycentric_and_rotational_parts() {
        // Seed eq. (3): the metric depends only on mass, barycenter and J.
        let body = gripper();
        let a = Pose::new(
            UnitQuaternion::from_scaled_axis(Vector3::new(0.3, -0.5, 1.1)),
            Vector3::new(1.0, 2.0, -0.5),
        );
        let b = Pose::new(
            UnitQuaternion::from_scaled_axis(Vector3::new(-1.0, 0.2, 0.4)),
            Vector3::new(-0.3, 0.7, 0.2),
        );
        let direct: f64 = body
            .feature_points()
            .iter()
            .map(|(x, w)| w * (a.apply(x) - b.apply(x)).norm_squared())
            .sum();
        assert!((body.distance_squared(&a, &b) - direct).abs() < 1e-12 * direct);
    }

    #[test]
    fn six_equivalent_points_have_the_same_moments() {
        let body = gripper();
        let equivalent =
            Body::from_moments(body.mass(), body.barycenter(), body.second_moment()).unwrap();
        let points: Vec<_> = equivalent.feature_points().iter().map(|p| p.0).collect();
        let weights: Vec<_> = equivalent.feature_points().iter().map(|p| p.1).collect();
        let rebuilt = Body::from_points(&points, Some(&weights)).unwrap();
        assert!((rebuilt.mass() - body.mass()).abs() < 1e-12);
        assert!((rebuilt.barycenter() - body.barycenter()).norm() < 1e-12);
        assert!((rebuilt.second_moment() - body.second_moment()).norm() < 1e-12);
    }

    #[test]
    fn collinear_points_are_refused() {
        let points = [
            Vector3::new(0.0, 0.0, 0.0),
            Vector3::new(1.0, 1.0, 1.0),
            Vector3::new(2.0, 2.0, 2.0),
        ];
        assert_eq!(
            Body::from_points(&points, None).unwrap_err(),
            BodyError::RankDeficient { rank: 1 }
        );
        assert_eq!(
            Body::from_points(&points[..1], None).unwrap_err(),
            BodyError::RankDeficient { rank: 0 }
        );
    }

    #[test]
    fn planar_body_is_accepted() {
        let points = [
            Vector3::new(1.0, 0.0, 0.0),
            Vector3::new(0.0, 1.0, 0.0),
            Vector3::new(-1.0, -1.0, 0.0),
        ];
        let body = Body::from_points(&points, None).unwrap();
        assert!(body.inertia().symmetric_eigenvalues().min() > 0.0);
    }
}
