//! The node rotations as the objective reads them: each node's quaternion,
//! held to twice the working precision, its matrix and each step's first
//! difference, the difference formed from the quaternions themselves.
//!
//! Why not subtract the matrices: a matrix computed from its quaternion
//! is rounded to eps of itself, so the difference of two neighbors' matrices
//! carries an absolute error of eps, not a relative one: `eps / angle` of
//! the difference for neighbors `angle` apart, as on fine grids (1e-6 rad
//! per step at 10^6 nodes) and next to keys close in time (1e-9 rad). E2's
//! forces, fourth differences over steps cubed, carry that error's growth
//! (measured on `fig2` at 7 x 10^5 nodes: its E2 five times further from
//! its exact value than with the differences below). The difference of two
//! quaternions is exact in floating point to rounding of itself, and the
//! matrix is quadratic in the quaternion, so its difference is a bilinear
//! form in their sum and difference, accurate
//! to eps of its own size ([`difference`]).
//!
//! Why twice the precision: a quaternion stored to eps of itself is off
//! from the one intended by eps absolute, so two neighbors `angle` apart
//! differ by `eps / angle` of their difference however that difference is
//! formed; next to keys 1e-9 apart (nodes down to 1e-16 rad apart) no
//! stored motion is closer to the optimum than that, and the net moments
//! (`relative_imbalance`, measured at up to 2.4 `eps / angle` on the close
//! keys' sweep) and the decrease the solver tests steps by stall there. Held
//! as the unevaluated sum of two quaternions ([`Compensated`]), a node
//! moves by its step's own rounding (eps of the step) only, which the next
//! step corrects, as Newton's steps shrink.

use std::ops::Index;

use bytemuck::Zeroable;
use nalgebra::{Matrix3, Quaternion, UnitQuaternion, Vector3, Vector4};

use super::energy::Nodes;
use super::grid::Grid;
use super::watch::Watch;

/// A unit quaternion as the unevaluated sum `hi + lo` of two, `lo` below
/// the rounding of `hi`: twice the working precision, where it matters
/// (the differences of neighbors; [`difference`]). `hi` alone is unit to
/// rounding, and gives the node's matrix.
#[derive(Clone, Copy, Debug, PartialEq)]
#[repr(C)]
pub(super) struct Compensated {
    pub(super) hi: Quaternion<f64>,
    pub(super) lo: Quaternion<f64>,
}

// SAFETY: two quaternions of `f64`, for which all-zero bytes are zeros.
// (Storage a stopped pass leaves: `Watch::map_nodes_into`.)
unsafe impl Zeroable for Compensated {}

impl Compensated {
    pub(super) fn new(q: &UnitQuaternion<f64>) -> Compensated {
        Compensated {
            hi: *q.quaternion(),
            lo: Quaternion::from(Vector4::zeros()),
        }
    }

    /// The unit quaternion nearest, to working precision. (A key's
    /// rotation, given unit to rounding and never turned, comes back to the
    /// bit: normalizing it could move its last bits.)
    pub(super) fn rounded(&self) -> UnitQuaternion<f64> {
        let q = self.hi + self.lo;
        if (q.norm_squared() - 1.0).abs() <= 4.0 * f64::EPSILON {
            UnitQuaternion::new_unchecked(q)
        } else {
            UnitQuaternion::new_normalize(q)
        }
    }

    /// `self (1 + u)` (`1 + u` the unit quaternion of a step, `u` formed
    /// apart so that a small step keeps its digits: [`step_minus_one`]).
    /// The products round to eps of the step; the sums are error-free.
    /// Not normalized at every step: a normalization is a scalar factor
    /// within eps of one, no rotation, but the difference it leaves between
    /// the two quaternions (eps of them) rounds in [`difference`] to eps
    /// squared whatever the step, where the step's own part rounds to eps
    /// of the step; so a step of 1e-18 rad could not be told from that.
    /// The norm drifts by eps of each step only; past `NORM_DRIFT` it is
    /// normalized.
    pub(super) fn turned(&self, u: &Quaternion<f64>) -> Compensated {
        let t = self.hi * u + self.lo + self.lo * u;
        let (hi, lo) = two_sum(&self.hi.coords, &t.coords);
        let norm2 = hi.norm_squared() + 2.0 * hi.dot(&lo);
        if (norm2 - 1.0).abs() <= NORM_DRIFT {
            return Compensated {
                hi: Quaternion::from(hi),
                lo: Quaternion::from(lo),
            };
        }
        // `c = 1 / |q|` rounds to a scalar factor, which is no rotation;
        // its product with `hi` is split exactly.
        let c = 1.0 / norm2.sqrt();
        let scaled = hi * c;
        let split = hi.zip_map(&scaled, |a, p| a.mul_add(c, -p));
        let (hi, lo) = two_sum(&scaled, &(lo * c + split));
        Compensated {
            hi: Quaternion::from(hi),
            lo: Quaternion::from(lo),
        }
    }

    /// The same rotation on the other hemisphere.
    fn flipped(&self) -> Compensated {
        Compensated {
            hi: -self.hi,
            lo: -self.lo,
        }
    }

    /// Its matrix, from `hi` normalized (zero for the zero quaternion that a
    /// stopped pass leaves, whose values are never used).
    fn matrix(&self) -> Matrix3<f64> {
        UnitQuaternion::try_new(self.hi, 0.0)
            .map_or_else(Matrix3::zeros, |q| q.to_rotation_matrix().into_inner())
    }
}

/// How far a turned quaternion's squared norm may drift from one before it
/// is normalized ([`Compensated::turned`]): a drift of eps a step takes
/// 10^4 steps to get there, and the matrices, formed from the normalized
/// `hi`, do not see it.
const NORM_DRIFT: f64 = 1e-12;

/// Componentwise `a + b` as a rounded sum and its exact error (Knuth's
/// two-sum).
fn two_sum(a: &Vector4<f64>, b: &Vector4<f64>) -> (Vector4<f64>, Vector4<f64>) {
    let s = a + b;
    let error = Vector4::from_fn(|i, _| {
        let back = s[i] - a[i];
        (a[i] - (s[i] - back)) + (b[i] - back)
    });
    (s, error)
}

/// `exp(v / 2) - 1` for the quaternion exponential: the unit quaternion of
/// the rotation by `v` (its axis times its angle) less the identity, each
/// part to eps of itself (`cos - 1` as `-2 sin^2`, which subtracting 1
/// would round to eps absolute).
pub(super) fn step_minus_one(v: &Vector3<f64>) -> Quaternion<f64> {
    let angle = v.norm();
    let (real, imaginary) = if angle < 1e-8 {
        // (Where the angle's square may underflow: the series.)
        (-angle * angle / 8.0, 0.5 * (1.0 - angle * angle / 24.0))
    } else {
        let quarter = (angle / 4.0).sin();
        (-2.0 * quarter * quarter, (angle / 2.0).sin() / angle)
    };
    Quaternion::from_parts(real, v * imaginary)
}

/// Node rotations: each node's quaternion, its rotation matrix `X_k` and
/// the steps' first differences `X_{k+1} - X_k` (wrapping when closed; zero
/// after an open grid's last node). A change of rotations
/// ([`RotationMatrices::change`]) holds no quaternions.
#[derive(Clone, Debug, Default)]
pub(super) struct RotationMatrices {
    pub(super) quaternions: Vec<Compensated>,
    pub(super) at: Vec<Matrix3<f64>>,
    pub(super) steps: Vec<Matrix3<f64>>,
}

impl RotationMatrices {
    /// The matrices and differences of `quaternions` on `grid`, whose
    /// memory it reuses.
    pub(super) fn fill(&mut self, grid: &Grid, watch: &Watch<'_>) {
        let q = &self.quaternions;
        watch.map_nodes_into(&mut self.at, q.len(), |k| q[k].matrix());
        watch.map_nodes_into(&mut self.steps, q.len(), |k| match grid.neighbor(k, 1) {
            Some(l) => difference(&q[l], &q[k], &self.at[k]),
            None => Matrix3::zeros(),
        });
    }

    /// The node rotations, each rounded to a unit quaternion.
    pub(super) fn rotations(&self) -> Vec<UnitQuaternion<f64>> {
        self.quaternions.iter().map(Compensated::rounded).collect()
    }

    /// Of rotations `trial` from rotations `base` on `grid`: each node's
    /// change, formed from the quaternions, and the changes' first
    /// differences (into this memory, which it reuses). Those are the
    /// changes' own differences, rounded to eps of the change: the
    /// difference of the two motions' steps would round to eps of the
    /// steps, and a run's last steps, far shorter, would see the square of
    /// that error as a rise of the objective by about eps^2 of it however
    /// short they were.
    pub(super) fn change(
        &mut self,
        grid: &Grid,
        trial: &RotationMatrices,
        base: &RotationMatrices,
        watch: &Watch<'_>,
    ) {
        watch.map_nodes_into(&mut self.at, base.len(), |k| {
            difference(&trial.quaternions[k], &base.quaternions[k], &base.at[k])
        });
        let at = &self.at;
        watch.map_nodes_into(&mut self.steps, base.len(), |k| match grid.neighbor(k, 1) {
            Some(l) => at[l] - at[k],
            None => Matrix3::zeros(),
        });
    }

    pub(super) fn len(&self) -> usize {
        self.at.len()
    }

    /// `X_l - X_k` for node `l` the `d`-th after node `k`, from the steps'
    /// differences.
    pub(super) fn span(&self, grid: &Grid, k: usize, d: usize) -> Matrix3<f64> {
        let mut sum = Matrix3::zeros();
        let mut node = k;
        for _ in 0..d {
            sum += self.steps[node];
            node = grid.neighbor(node, 1).expect("a span within the grid");
        }
        sum
    }

    /// `X_l - X_k` for node `l` at `offset` from node `k` (either side).
    pub(super) fn between(&self, grid: &Grid, k: usize, offset: isize) -> Matrix3<f64> {
        if offset >= 0 {
            self.span(grid, k, offset as usize)
        } else {
            let l = grid.neighbor(k, offset).expect("a node within the grid");
            -self.span(grid, l, offset.unsigned_abs())
        }
    }
}

impl Index<usize> for RotationMatrices {
    type Output = Matrix3<f64>;

    fn index(&self, k: usize) -> &Matrix3<f64> {
        &self.at[k]
    }
}

impl Nodes<Matrix3<f64>> for RotationMatrices {
    type Target = KeyRotation;

    fn len(&self) -> usize {
        self.at.len()
    }

    fn step(&self, k: usize, _end: usize) -> Matrix3<f64> {
        self.steps[k]
    }

    fn offset(&self, k: usize, y: &KeyRotation) -> Matrix3<f64> {
        difference(&self.quaternions[k], &y.quaternion, &y.matrix)
    }
}

/// A key's rotation as a target of the nodes': its matrix, and its
/// quaternion, which a node's offset from it is formed from.
#[derive(Clone, Copy, Debug)]
pub(super) struct KeyRotation {
    pub(super) matrix: Matrix3<f64>,
    pub(super) quaternion: Compensated,
}

impl KeyRotation {
    pub(super) fn new(q: &UnitQuaternion<f64>) -> KeyRotation {
        KeyRotation {
            matrix: q.to_rotation_matrix().into_inner(),
            quaternion: Compensated::new(q),
        }
    }
}

/// `X(a) - X(b)` for the rotation matrices `X(q) = Q(q) / |q|^2` of two
/// quaternions (`Q` the quadratic form of the rotation formula), accurate to
/// rounding of itself and of the quaternions' difference.
///
/// With `s = a + b` and `d = a - b` (taken on one hemisphere: `q` and `-q` are
/// one rotation), `Q(a) - Q(b) = B(s, d)` for `B` the symmetric bilinear
/// form of `Q`, and `|a|^2 - |b|^2 = s.d`, so
/// `X(a) - X(b) = (B(s, d) - X(b) s.d) / |a|^2`: each term is a product with
/// `d`, which is exact to rounding of itself. (`x_b`, `X(b)` as the caller
/// has it: `s.d` is of the order of the quaternions' own rounding, so its
/// product with `X(b)` is of that order squared however `X(b)` rounds.)
pub(super) fn difference(a: &Compensated, b: &Compensated, x_b: &Matrix3<f64>) -> Matrix3<f64> {
    let a = if a.hi.coords.dot(&b.hi.coords) < 0.0 {
        a.flipped()
    } else {
        *a
    };
    let s = a.hi.coords + b.hi.coords;
    // (Each subtraction rounds to eps of its result: `d` to eps of itself.)
    let d = (a.hi.coords - b.hi.coords) + (a.lo.coords - b.lo.coords);
    // (nalgebra's coordinates are [i, j, k, w].)
    let (sx, sy, sz, sw) = (s[0], s[1], s[2], s[3]);
    let (dx, dy, dz, dw) = (d[0], d[1], d[2], d[3]);
    // Polarized products: a_u a_v - b_u b_v = (s_u d_v + d_u s_v) / 2.
    let p = |su: f64, du: f64, sv: f64, dv: f64| su * dv + du * sv;
    let (ww, xx, yy, zz) = (sw * dw, sx * dx, sy * dy, sz * dz);
    let (xy, xz, yz) = (p(sx, dx, sy, dy), p(sx, dx, sz, dz), p(sy, dy, sz, dz));
    let (wx, wy, wz) = (p(sw, dw, sx, dx), p(sw, dw, sy, dy), p(sw, dw, sz, dz));
    #[rustfmt::skip]
    let bilinear = Matrix3::new(
        ww + xx - yy - zz, xy - wz, xz + wy,
        xy + wz, ww - xx + yy - zz, yz - wx,
        xz - wy, yz + wx, ww - xx - yy + zz,
    );
    (bilinear - x_b * s.dot(&d)) / a.hi.coords.norm_squared()
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::motion::pose::hat;

    /// The difference of two rotations far apart is the matrices'
    /// difference; of two 1e-10 rad apart it agrees with an independent
    /// form to rounding of itself, where the matrices' difference is off by
    /// eps / 1e-10 of itself.
    #[test]
    fn differences_are_accurate_to_their_own_size() {
        let b = UnitQuaternion::from_scaled_axis(Vector3::new(0.3, -1.1, 0.7));
        let far = b * UnitQuaternion::from_scaled_axis(Vector3::new(-0.4, 0.2, 0.9));
        let exact = far.to_rotation_matrix().into_inner() - b.to_rotation_matrix().into_inner();
        let x_b = b.to_rotation_matrix().into_inner();
        let (far_q, b_q) = (Compensated::new(&far), Compensated::new(&b));
        let found = difference(&far_q, &b_q, &x_b);
        assert!((found - exact).norm() < 1e-15, "{}", (found - exact).norm());
        // Its sign: q and -q are one rotation.
        let flipped = difference(&far_q.flipped(), &b_q, &x_b);
        assert!((flipped - exact).norm() < 1e-15);

        let mut worst_naive: f64 = 0.0;
        for (i, axis) in [
            Vector3::new(1.0, 0.0, 0.0),
            Vector3::new(0.3, 0.5, -0.8),
            Vector3::new(-0.2, 0.9, 0.1),
        ]
        .iter()
        .enumerate()
        {
            let v = axis.normalize() * 1e-10;
            let near = b * UnitQuaternion::from_scaled_axis(v);
            // An independent form: X(a) - X(b) = X(b) (X(u) - 1) for the
            // unit quaternion u of conj(b) a = |b|^2 + conj(b) d, d = a - b,
            // and X(u) - 1 = 2 w [v]x + 2 [v]x^2 for u = (w, v).
            let d = Quaternion::from(near.quaternion().coords - b.quaternion().coords);
            let bq = b.quaternion();
            let u = (Quaternion::identity() + bq.conjugate() * d / bq.norm_squared()).normalize();
            let v = u.imag();
            let turn = hat(&v) * (2.0 * u.w) + hat(&v) * hat(&v) * 2.0;
            let independent = x_b * turn;
            let found = difference(&Compensated::new(&near), &b_q, &x_b);
            let size = found.norm();
            assert!(size > 1e-10 && size < 1e-9, "{i}: {size}");
            assert!(
                (found - independent).norm() < 1e-14 * size,
                "{i}: {:e}",
                (found - independent).norm() / size
            );
            let naive =
                near.to_rotation_matrix().into_inner() - b.to_rotation_matrix().into_inner();
            worst_naive = worst_naive.max((naive - found).norm() / size);
        }
        // (What the matrices' own difference would have carried.)
        assert!(worst_naive > 1e-8, "{worst_naive:e}");
    }

    /// On a closed grid the last step wraps to node 0, and spans add steps.
    #[test]
    fn spans_add_the_steps() {
        use crate::motion::problem::EnergyWeights;
        use crate::motion::testing::{Stream, random_problem};
        let problem = random_problem(5, true, EnergyWeights::default());
        let grid = Grid::new(&problem);
        let mut rng = Stream(9);
        let q: Vec<UnitQuaternion<f64>> = (0..grid.len())
            .map(|_| UnitQuaternion::from_scaled_axis(rng.vector(3.0)))
            .collect();
        let mut r = RotationMatrices {
            quaternions: q.iter().map(Compensated::new).collect(),
            ..RotationMatrices::default()
        };
        r.fill(&grid, &Watch::default());
        let n = grid.len();
        for k in 0..n {
            for d in 1..=3 {
                let l = grid.neighbor(k, d as isize).unwrap();
                let direct = r[l] - r[k];
                assert!((r.span(&grid, k, d) - direct).norm() < 1e-14, "{k} {d}");
            }
        }
    }

    /// Two nodes 1e-12 rad apart, both turned by the same steps of 1e-8
    /// rad again and again (a converging run's last steps), keep their
    /// difference to 1e-9 of itself held compensated (against the
    /// independent form: the small turn between them carried along, `b = a
    /// exp(v)` becoming `a e exp(R(e)^T v)`), where plain unit quaternions
    /// lose it to rounding (off by more than 1e-6 of itself). (A step's
    /// product rounds to eps of the step, apart at each node: after steps of
    /// 0.8 rad the difference is off by 1e-3 of itself, which the next
    /// Newton steps correct.)
    #[test]
    fn compensated_neighbors_keep_their_difference_through_many_steps() {
        let a = UnitQuaternion::from_scaled_axis(Vector3::new(0.2, 0.4, -1.3));
        let v = Vector3::new(0.3, -0.9, 0.4) * 1e-12;
        let (mut ca, mut cb) = (
            Compensated::new(&a),
            Compensated::new(&a).turned(&step_minus_one(&v)),
        );
        let (mut pa, mut pb) = (a, a * UnitQuaternion::from_scaled_axis(v));
        let mut carried = v;
        let mut rng = crate::motion::testing::Stream(3);
        for _ in 0..40 {
            let w = rng.vector(1e-8);
            let u = step_minus_one(&w);
            (ca, cb) = (ca.turned(&u), cb.turned(&u));
            let e = UnitQuaternion::from_scaled_axis(w);
            (pa, pb) = (pa * e, pb * e);
            carried = e.inverse() * carried;
        }
        let x_a = ca.matrix();
        let turn = hat(&carried) + hat(&carried) * hat(&carried) * 0.5;
        let independent = x_a * turn;
        let size = independent.norm();
        let found = difference(&cb, &ca, &x_a);
        assert!(
            (found - independent).norm() < 1e-9 * size,
            "{:e}",
            (found - independent).norm() / size
        );
        let plain = difference(&Compensated::new(&pb), &Compensated::new(&pa), &x_a);
        assert!(
            (plain - independent).norm() > 1e-6 * size,
            "{:e}",
            (plain - independent).norm() / size
        );
        // Unit to rounding, and where plain quaternions put it.
        assert!(((ca.hi + ca.lo).norm() - 1.0).abs() < 4.0 * f64::EPSILON);
        assert!(ca.rounded().angle_to(&pa) < 1e-14);
    }

    /// Turned 10^5 times by steps up to 1 rad, a quaternion stays unit to
    /// `NORM_DRIFT` (normalized when it drifts past it) and on the rotation
    /// the same steps give plain unit quaternions, to the latter's own
    /// rounding.
    #[test]
    fn turned_quaternions_stay_unit_and_on_course() {
        let start = UnitQuaternion::from_scaled_axis(Vector3::new(0.1, -0.7, 0.4));
        let (mut q, mut plain) = (Compensated::new(&start), start);
        let mut rng = crate::motion::testing::Stream(8);
        for _ in 0..100_000 {
            let w = rng.vector(0.6);
            q = q.turned(&step_minus_one(&w));
            plain *= UnitQuaternion::from_scaled_axis(w);
            plain.renormalize();
            let norm2 = (q.hi + q.lo).norm_squared();
            assert!(
                (norm2 - 1.0).abs() <= NORM_DRIFT + 4.0 * f64::EPSILON,
                "{norm2}"
            );
        }
        assert!(
            q.rounded().angle_to(&plain) < 1e-10,
            "{}",
            q.rounded().angle_to(&plain)
        );
        assert!((q.rounded().norm() - 1.0).abs() < 2.0 * f64::EPSILON);
    }

    /// The step's quaternion less one keeps a small step's digits.
    #[test]
    fn step_minus_one_is_the_exponential_less_one() {
        for v in [
            Vector3::new(0.3, -1.2, 0.8),
            Vector3::new(1e-3, 2e-3, -1e-3),
            Vector3::new(3e-9, -1e-9, 2e-9),
            Vector3::new(1e-200, 0.0, 0.0),
        ] {
            let u = step_minus_one(&v);
            let e = UnitQuaternion::from_scaled_axis(v);
            let direct = e.quaternion() - Quaternion::identity();
            assert!((u.imag() - direct.imag()).norm() <= 1e-15 * v.norm(), "{v}");
            // (Subtracting one is accurate where the half angle is not
            // small; the series, to its sixth power, where it is.)
            let half = v.norm() / 2.0;
            let h2 = half * half;
            let real = if half > 0.1 {
                half.cos() - 1.0
            } else {
                -h2 / 2.0 * (1.0 - h2 / 12.0 + h2 * h2 / 360.0)
            };
            assert!((u.w - real).abs() <= 1e-15 * h2, "{v}: {} vs {real}", u.w);
        }
    }
}
