//! The discrete functionals E1, E2 and the fit term.
//!
//! With node poses `X_k`, steps `h_k` and dual lengths `c_k = (h_{k-1} + h_k) / 2`:
//! - `E1 = sum_k |X_{k+1} - X_k|^2 / h_k`
//! - `E2 = sum_k w_k |D_k|^2` over interior nodes (all nodes when closed), with
//!   `D_k = ((X_{k+1} - X_k) / h_k - (X_k - X_{k-1}) / h_{k-1}) / c_k` and row
//!   weights `w_k = c_k`, except `w_1 = c_1 + h_0 / 2` and
//!   `w_{N-1} = c_{N-1} + h_{N-1} / 2` on an open grid (the end half-cells,
//!   [`Grid::second_difference_weight`]).
//!
//! Both are `sum_kl L_kl <X_k, X_l>` for one scalar banded matrix `L`
//! ([`QuadraticForm`]), applied to the barycenters (metric `m |.|^2`) and to
//! the rotation matrices (metric `tr(. J .^T)`).
//!
//! Why the differences are formed before dividing by steps: at fine grids the
//! entries of `L` reach `1/h^3` and `L X` is a fourth difference; summing
//! `L_kl X_l` directly loses every digit to cancellation, while differences of
//! neighboring nodes are exact in floating point and keep the gradient exact
//! to rounding of the result. Equal steps give ratios of exactly 1.

use std::ops::{Add, Mul, Sub};

use nalgebra::{Matrix3, Vector3};

use super::grid::Grid;
use super::problem::EnergyWeights;

/// The energies of a motion, as the result reports them.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct Energies {
    /// `e2 * E2 + e1 * E1 + fit`.
    pub objective: f64,
    pub e1: f64,
    pub e2: f64,
    pub e2_barycentric: f64,
    pub e2_rotational: f64,
    /// `sum rho_i d^2(X(t_i), P_i)` over the approximated keys.
    pub fit: f64,
}

/// Node values the functionals act on: barycenters and rotation matrices.
pub trait NodeValue:
    Copy + Add<Output = Self> + Sub<Output = Self> + Mul<f64, Output = Self>
{
    fn zero() -> Self;
}

impl NodeValue for Vector3<f64> {
    fn zero() -> Self {
        Vector3::zeros()
    }
}

impl NodeValue for Matrix3<f64> {
    fn zero() -> Self {
        Matrix3::zeros()
    }
}

/// E1 and E2 of one component (barycentric or rotational) of a motion.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct Parts {
    pub e1: f64,
    pub e2: f64,
}

/// The first difference `V_k = X_{k+1} - X_k` of step `k` (wrapping when closed).
fn first_difference<T: NodeValue>(grid: &Grid, x: &[T], k: usize) -> T {
    x[grid.neighbor(k, 1).expect("step has an end node")] - x[k]
}

/// `D_k` (zero at the ends of an open grid).
///
/// The functionals below form the differences node by node as they go, with
/// no vector of them: at 10^6 nodes each such vector is 72 MB of fresh
/// memory, and filling fresh memory cost more than the arithmetic.
fn second_difference<T: NodeValue>(grid: &Grid, x: &[T], k: usize) -> T {
    match (grid.step_before(k), grid.step_after(k)) {
        (Some(before), Some(after)) => {
            let previous = first_difference(grid, x, grid.neighbor(k, -1).expect("interior node"));
            let c = 0.5 * (before + after);
            (first_difference(grid, x, k) * (before / after) - previous) * (1.0 / (before * c))
        }
        _ => T::zero(),
    }
}

/// E1 and E2 of node values under a squared norm.
pub fn parts<T: NodeValue>(grid: &Grid, x: &[T], norm_squared: impl Fn(&T) -> f64) -> Parts {
    let e1 = (0..grid.steps.len())
        .map(|k| norm_squared(&first_difference(grid, x, k)) / grid.steps[k])
        .fold(0.0, |a, b| a + b);
    let e2 = (0..grid.len())
        .filter_map(|k| {
            let w = grid.second_difference_weight(k)?;
            Some(w * norm_squared(&second_difference(grid, x, k)))
        })
        .fold(0.0, |a, b| a + b);
    Parts { e1, e2 }
}

/// `(L X)_k`, half the gradient of `e2 E2 + e1 E1` in the flat coordinates.
pub fn apply<T: NodeValue>(grid: &Grid, weights: EnergyWeights, x: &[T]) -> Vec<T> {
    // `D~_k = (w_k / c_k) D_k`: the ratio is exactly 1 but at an open
    // grid's ends (and 0 at a twist).
    let scaled = |k: usize| {
        let d = second_difference(grid, x, k);
        match grid.second_difference_weight(k) {
            Some(w) => d * (w / grid.dual_length(k)),
            None => d,
        }
    };
    let scaled_at = |k: Option<usize>| k.map_or(T::zero(), scaled);
    let n = grid.len();
    // A window sliding along the nodes: D~ at k - 1, k and k + 1.
    let mut behind_d = scaled_at(grid.neighbor(0, -1));
    let mut here_d = if n > 0 { scaled(0) } else { T::zero() };
    let mut out = Vec::with_capacity(n);
    for k in 0..n {
        let ahead_d = scaled_at(grid.neighbor(k, 1));
        let before = grid.step_before(k);
        let after = grid.step_after(k);
        let mut value = T::zero();
        if weights.e2 != 0.0 {
            // dE2/dX_k / 2 = (D~_{k+1} - D~_k) / h_k - (D~_k - D~_{k-1}) / h_{k-1}
            let ahead = after.map(|_| ahead_d - here_d);
            let behind = before.map(|_| here_d - behind_d);
            let e2_part = match (ahead, behind, before, after) {
                (Some(a), Some(b), Some(hb), Some(ha)) => (a - b * (ha / hb)) * (1.0 / ha),
                (Some(a), None, _, Some(ha)) => a * (1.0 / ha),
                (None, Some(b), Some(hb), _) => b * (-1.0 / hb),
                _ => T::zero(),
            };
            value = value + e2_part * weights.e2;
        }
        if weights.e1 != 0.0 {
            // dE1/dX_k / 2 = V_{k-1} / h_{k-1} - V_k / h_k
            let previous =
                || first_difference(grid, x, grid.neighbor(k, -1).expect("a step before"));
            let e1_part = match (before, after) {
                (Some(hb), Some(ha)) => {
                    (previous() * (ha / hb) - first_difference(grid, x, k)) * (1.0 / ha)
                }
                (Some(hb), None) => previous() * (1.0 / hb),
                (None, Some(ha)) => first_difference(grid, x, k) * (-1.0 / ha),
                (None, None) => T::zero(),
            };
            value = value + e1_part * weights.e1;
        }
        out.push(value);
        behind_d = here_d;
        here_d = ahead_d;
    }
    out
}

/// The scalar matrix `L` of `e2 E2 + e1 E1 = sum_kl L_kl <X_k, X_l>`, by bands.
#[derive(Clone, Debug)]
pub struct QuadraticForm {
    /// `L_kk`.
    pub diag: Vec<f64>,
    /// `band[k][d - 1] = L_{k, k+d}` (column wrapping when closed).
    pub band: Vec<[f64; 2]>,
    /// 2 when E2 is present, else 1.
    pub bandwidth: usize,
}

impl QuadraticForm {
    pub fn new(grid: &Grid, weights: EnergyWeights) -> QuadraticForm {
        let n = grid.len();
        let mut form = QuadraticForm {
            diag: vec![0.0; n],
            band: vec![[0.0; 2]; n],
            bandwidth: if weights.e2 != 0.0 { 2 } else { 1 },
        };
        // Add `weight * u u^T` for the stencil `u` on nodes `first, first+1, ...`.
        let mut add = |first: usize, stencil: &[f64], weight: f64| {
            for (i, a) in stencil.iter().enumerate() {
                let row = (first + i) % n;
                form.diag[row] += weight * a * a;
                for (d, b) in stencil.iter().enumerate().skip(i + 1) {
                    form.band[row][d - i - 1] += weight * a * b;
                }
            }
        };
        for (k, &h) in grid.steps.iter().enumerate() {
            if weights.e1 != 0.0 {
                add(k, &[1.0, -1.0], weights.e1 / h);
            }
        }
        if weights.e2 != 0.0 {
            for k in 0..n {
                if let (Some(hb), Some(ha), Some(w)) = (
                    grid.step_before(k),
                    grid.step_after(k),
                    grid.second_difference_weight(k),
                ) {
                    let c = 0.5 * (hb + ha);
                    let previous = grid.neighbor(k, -1).expect("interior node");
                    add(
                        previous,
                        &[1.0 / hb, -(1.0 / hb + 1.0 / ha), 1.0 / ha],
                        weights.e2 / c * (w / c),
                    );
                }
            }
        }
        form
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::motion::{Body, Closure, Discretization, Key, Pose, Problem};

    fn grid(closed: bool, times: &[f64], steps: usize) -> Grid {
        let body = Body::from_points(&[Vector3::x(), Vector3::y(), -Vector3::x()], None).unwrap();
        let keys = times
            .iter()
            .map(|&time| Key {
                time,
                pose: Pose::identity(),
                weight: None,
                twist: None,
            })
            .collect();
        let problem = Problem {
            body,
            keys,
            energy: EnergyWeights::default(),
            closure: if closed {
                Closure::Closed { period: 4.0 }
            } else {
                Closure::Open
            },
            discretization: Discretization::StepsPerInterval(steps),
            max_nodes: 1000,
            loss: Default::default(),
            obstacles: Default::default(),
        };
        Grid::new(&problem)
    }

    fn values(n: usize) -> Vec<Vector3<f64>> {
        (0..n)
            .map(|k| {
                let t = k as f64;
                Vector3::new(t.sin(), (0.3 * t).cos() * t, 1.0 / (1.0 + t))
            })
            .collect()
    }

    #[test]
    fn difference_form_equals_the_banded_matrix() {
        let weights = EnergyWeights { e2: 1.3, e1: 0.4 };
        for closed in [false, true] {
            let grid = grid(closed, &[0.0, 0.5, 2.0], 3);
            let x = values(grid.len());
            let form = QuadraticForm::new(&grid, weights);
            let n = grid.len();
            let mut lx: Vec<Vector3<f64>> = (0..n).map(|k| x[k] * form.diag[k]).collect();
            for k in 0..n {
                for d in 1..=2 {
                    let Some(l) = grid.neighbor(k, d as isize) else {
                        continue;
                    };
                    lx[k] += x[l] * form.band[k][d - 1];
                    lx[l] += x[k] * form.band[k][d - 1];
                }
            }
            let applied = apply(&grid, weights, &x);
            for k in 0..n {
                assert!((applied[k] - lx[k]).norm() < 1e-12, "closed={closed} k={k}");
            }
            // And the form's value is the energy.
            let p = parts(&grid, &x, |v| v.norm_squared());
            let quadratic: f64 = (0..n).map(|k| x[k].dot(&lx[k])).sum();
            let energy = weights.e2 * p.e2 + weights.e1 * p.e1;
            assert!((quadratic - energy).abs() < 1e-12 * energy);
        }
    }

    #[test]
    fn energies_of_a_quadratic_path_are_exact() {
        // x(t) = t^2 e: E1 = sum (t_{k+1}^2 - t_k^2)^2 / h, and E2 = 4 * 3, the
        // continuous E2 over the whole span: the row weights with the end
        // half-cells add up to it.
        let grid = grid(false, &[0.0, 1.0, 3.0], 4);
        let x: Vec<Vector3<f64>> = grid.times.iter().map(|&t| Vector3::x() * (t * t)).collect();
        let p = parts(&grid, &x, |v| v.norm_squared());
        assert!((p.e2 - 4.0 * 3.0).abs() < 1e-12, "{}", p.e2);
        let e1: f64 = grid
            .times
            .windows(2)
            .map(|w| (w[1] * w[1] - w[0] * w[0]).powi(2) / (w[1] - w[0]))
            .sum();
        assert!((p.e1 - e1).abs() < 1e-12);
    }
}
