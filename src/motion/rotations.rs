//! The node rotations as the objective reads them: each node's matrix and
//! each step's first difference, the difference formed from the
//! quaternions themselves.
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

use std::ops::Index;

use nalgebra::{Matrix3, Quaternion, UnitQuaternion};

use super::energy::Nodes;
use super::grid::Grid;
use super::watch::Watch;

/// Node rotation matrices `X_k` and the steps' first differences
/// `X_{k+1} - X_k` (wrapping when closed; zero after an open grid's last node).
#[derive(Clone, Debug, Default)]
pub(super) struct RotationMatrices {
    pub(super) at: Vec<Matrix3<f64>>,
    pub(super) steps: Vec<Matrix3<f64>>,
}

impl RotationMatrices {
    /// The matrices and differences of unit quaternions `q` on `grid`, into
    /// this memory, which it reuses.
    pub(super) fn fill(&mut self, grid: &Grid, q: &[UnitQuaternion<f64>], watch: &Watch<'_>) {
        watch.map_nodes_into(&mut self.at, q.len(), |k| {
            q[k].to_rotation_matrix().into_inner()
        });
        watch.map_nodes_into(&mut self.steps, q.len(), |k| match grid.neighbor(k, 1) {
            Some(l) => difference(q[l].quaternion(), q[k].quaternion(), &self.at[k]),
            None => Matrix3::zeros(),
        });
    }

    /// Of rotations `trial` from rotations `base` on the same grid: each
    /// node's change, and the changes' first differences as the difference
    /// of the two motions' own (into this memory, which it reuses).
    pub(super) fn change(
        &mut self,
        trial: &RotationMatrices,
        base: &RotationMatrices,
        watch: &Watch<'_>,
    ) {
        watch.map_nodes_into(&mut self.at, base.len(), |k| trial.at[k] - base.at[k]);
        watch.map_nodes_into(&mut self.steps, base.len(), |k| {
            trial.steps[k] - base.steps[k]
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
    fn len(&self) -> usize {
        self.at.len()
    }

    fn step(&self, k: usize, _end: usize) -> Matrix3<f64> {
        self.steps[k]
    }
}

/// `X(a) - X(b)` for the rotation matrices `X(q) = Q(q) / |q|^2` of two
/// quaternions (`Q` the quadratic form of the rotation formula), accurate to
/// rounding of itself.
///
/// With `s = a + b` and `d = a - b` (taken on one hemisphere: `q` and `-q` are
/// one rotation), `Q(a) - Q(b) = B(s, d)` for `B` the symmetric bilinear
/// form of `Q`, and `|a|^2 - |b|^2 = s.d`, so
/// `X(a) - X(b) = (B(s, d) - X(b) s.d) / |a|^2`: each term is a product with
/// `d`, which is exact to rounding of itself. (`x_b`, `X(b)` as the caller
/// has it: `s.d` is of the order of the quaternions' own rounding, so its
/// product with `X(b)` is of that order squared however `X(b)` rounds.)
pub(super) fn difference(
    a: &Quaternion<f64>,
    b: &Quaternion<f64>,
    x_b: &Matrix3<f64>,
) -> Matrix3<f64> {
    let a = if a.coords.dot(&b.coords) < 0.0 {
        -a
    } else {
        *a
    };
    let s = a.coords + b.coords;
    let d = a.coords - b.coords;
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
    (bilinear - x_b * s.dot(&d)) / a.coords.norm_squared()
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::motion::pose::hat;
    use nalgebra::Vector3;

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
        let found = difference(far.quaternion(), b.quaternion(), &x_b);
        assert!((found - exact).norm() < 1e-15, "{}", (found - exact).norm());
        // Its sign: q and -q are one rotation.
        let flipped = difference(&-far.quaternion(), b.quaternion(), &x_b);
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
            let found = difference(near.quaternion(), b.quaternion(), &x_b);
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
        let mut r = RotationMatrices::default();
        r.fill(&grid, &q, &Watch::default());
        let n = grid.len();
        for k in 0..n {
            for d in 1..=3 {
                let l = grid.neighbor(k, d as isize).unwrap();
                let direct = r[l] - r[k];
                assert!((r.span(&grid, k, d) - direct).norm() < 1e-14, "{k} {d}");
            }
        }
    }
}
