//! The discrete functionals E1, E2, E3 and the fit term.
//!
//! With node poses `X_k`, steps `h_k` and dual lengths `c_k = (h_{k-1} + h_k) / 2`:
//! - `E1 = sum_k |X_{k+1} - X_k|^2 / h_k`
//! - `E2 = sum_k w_k |D_k|^2` over interior nodes (all nodes when closed), with
//!   `D_k = ((X_{k+1} - X_k) / h_k - (X_k - X_{k-1}) / h_{k-1}) / c_k` and row
//!   weights `w_k = c_k`, except `w_1 = c_1 + h_0 / 2` and
//!   `w_{N-1} = c_{N-1} + h_{N-1} / 2` on an open grid (the end half-cells,
//!   [`Grid::second_difference_weight`]).
//! - `E3 = sum_k v_k |T_k|^2` over the steps `k` whose nodes `k - 1 .. k + 2`
//!   exist (all steps when closed), with `T_k = (D_{k+1} - D_k) / e_k`,
//!   `e_k = (h_{k-1} + h_k + h_{k+1}) / 3`, and row weights `v_k = e_k`,
//!   plus `(2 h_0 + h_1) / 3` at `v_1` and `(h_{N-2} + 2 h_{N-1}) / 3` at
//!   `v_{N-2}` on an open grid ([`Grid::third_difference_weight`]: these
//!   weights keep second order where the steps change). `D_k` is twice the second
//!   divided difference on nodes `k - 1, k, k + 1`, so `T_k` is six times
//!   the third divided difference on `k - 1 .. k + 2`: exact for a cubic,
//!   whose E3 the row weights (adding up to the span) then give exactly.
//!
//! All three are `sum_kl L_kl <X_k, X_l>` for one scalar banded matrix `L`
//! ([`QuadraticForm`], bandwidth 1, 2 or 3), applied to the barycenters
//! (metric `m |.|^2`) and to the rotation matrices (metric `tr(. J .^T)`).
//!
//! Why the differences are formed before dividing by steps: at fine grids the
//! entries of `L` reach `1/h^3` (E3: `1/h^5`) and `L X` is a fourth (sixth)
//! difference; summing
//! `L_kl X_l` directly loses every digit to cancellation, while differences of
//! neighboring nodes are exact to rounding of themselves ([`Nodes::step`]:
//! for rotations, formed from the quaternions) and keep the gradient exact
//! to rounding of the result. Equal steps give ratios of exactly 1.

use std::ops::{Add, Index, Mul, Sub};

use nalgebra::{Matrix3, Vector3};

use super::grid::Grid;
use super::linalg::banded::MAX_BANDWIDTH;
use super::problem::EnergyWeights;
use super::watch::Watch;

/// The energies of a motion, as the result reports them.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct Energies {
    /// `e3 * E3 + e2 * E2 + e1 * E1 + fit`.
    pub objective: f64,
    pub e1: f64,
    pub e2: f64,
    pub e2_barycentric: f64,
    pub e2_rotational: f64,
    pub e3: f64,
    pub e3_barycentric: f64,
    pub e3_rotational: f64,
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

/// Node values as the functionals read them: each node's value, and each
/// step's first difference `X_l - X_k` (`l` the node after `k`), which the
/// functionals form everything else from. Plain values subtract; rotation
/// matrices take theirs from the quaternions
/// ([`crate::motion::rotations`]), where subtracting would round them to eps
/// of the matrices, not of the difference.
pub trait Nodes<T>: Index<usize, Output = T> {
    /// What a key pulls a node toward: a value of the nodes' kind, or a
    /// rotation with its quaternion.
    type Target;
    fn len(&self) -> usize;
    fn step(&self, k: usize, l: usize) -> T;
    /// `X_k - y`, node `k`'s offset from target `y`, to rounding of itself
    /// where the two are close (a heavily weighted key's node).
    fn offset(&self, k: usize, y: &Self::Target) -> T;
}

impl<T: NodeValue> Nodes<T> for [T] {
    type Target = T;

    fn len(&self) -> usize {
        <[T]>::len(self)
    }

    fn step(&self, k: usize, l: usize) -> T {
        self[l] - self[k]
    }

    fn offset(&self, k: usize, y: &T) -> T {
        self[k] - *y
    }
}

/// (So that a vector need not be sliced at every call.)
impl<T: NodeValue> Nodes<T> for Vec<T> {
    type Target = T;

    fn len(&self) -> usize {
        Vec::len(self)
    }

    fn step(&self, k: usize, l: usize) -> T {
        self.as_slice().step(k, l)
    }

    fn offset(&self, k: usize, y: &T) -> T {
        self.as_slice().offset(k, y)
    }
}

/// E1 and E2 of one component (barycentric or rotational) of a motion.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct Parts {
    pub e1: f64,
    pub e2: f64,
}

/// The first difference `V_k = X_{k+1} - X_k` of step `k` (wrapping when closed).
fn first_difference<T: NodeValue>(grid: &Grid, x: &(impl Nodes<T> + ?Sized), k: usize) -> T {
    x.step(k, grid.neighbor(k, 1).expect("step has an end node"))
}

/// `D_k` (zero at the ends of an open grid).
///
/// The functionals below form the differences node by node as they go, with
/// no vector of them: at 10^6 nodes each such vector is 72 MB of fresh
/// memory, and filling fresh memory cost more than the arithmetic.
fn second_difference<T: NodeValue>(grid: &Grid, x: &(impl Nodes<T> + ?Sized), k: usize) -> T {
    match (grid.step_before(k), grid.step_after(k)) {
        (Some(before), Some(after)) => {
            let previous = first_difference(grid, x, grid.neighbor(k, -1).expect("interior node"));
            let c = 0.5 * (before + after);
            (first_difference(grid, x, k) * (before / after) - previous) * (1.0 / (before * c))
        }
        _ => T::zero(),
    }
}

/// `e_k`, a third of the span of step `k`'s third difference.
fn third_length(grid: &Grid, k: usize) -> f64 {
    let before = grid.step_before(k).expect("a row's step before");
    let next = grid.neighbor(k, 1).expect("a row's next node");
    let after = grid.step_after(next).expect("a row's step after");
    (before + grid.steps[k] + after) / 3.0
}

/// E3 of node values under a squared norm (a pass that `watch` stops ends
/// early with a partial sum, as [`parts`]).
pub fn jerk<T: NodeValue>(
    grid: &Grid,
    x: &(impl Nodes<T> + ?Sized),
    norm_squared: impl Fn(&T) -> f64,
    watch: &Watch<'_>,
) -> f64 {
    let mut here = if grid.is_empty() {
        T::zero()
    } else {
        second_difference(grid, x, 0)
    };
    let mut total = 0.0;
    for k in 0..grid.steps.len() {
        if watch.stopped_at(k).is_some() {
            break;
        }
        let next = grid.neighbor(k, 1).expect("step has an end node");
        let ahead = second_difference(grid, x, next);
        if let Some(v) = grid.third_difference_weight(k) {
            let t = (ahead - here) * (1.0 / third_length(grid, k));
            total += v * norm_squared(&t);
        }
        here = ahead;
    }
    total
}

/// Half the gradient of `sum_j <a_j, D_j>` at a node with steps `before`
/// and `after`, given `D~_j = a_j / c_j` at the node behind, here and ahead
/// (zero at an open grid's ends): the second difference's adjoint.
fn second_difference_adjoint<T: NodeValue>(
    before: Option<f64>,
    after: Option<f64>,
    behind_d: T,
    here_d: T,
    ahead_d: T,
) -> T {
    // (D~_{k+1} - D~_k) / h_k - (D~_k - D~_{k-1}) / h_{k-1}
    let ahead = after.map(|_| ahead_d - here_d);
    let behind = before.map(|_| here_d - behind_d);
    match (ahead, behind, before, after) {
        (Some(a), Some(b), Some(hb), Some(ha)) => (a - b * (ha / hb)) * (1.0 / ha),
        (Some(a), None, _, Some(ha)) => a * (1.0 / ha),
        (None, Some(b), Some(hb), _) => b * (-1.0 / hb),
        _ => T::zero(),
    }
}

/// Adds `e3 (L3 X)_k`, half the gradient of `e3 E3`, to `out`.
///
/// `E3 = sum_k v_k |T_k|^2` is `sum_j <a_j, D_j>`-shaped: its half gradient
/// is the second difference's adjoint applied to `a_j = U_{j-1} - U_j`,
/// `U_k = v_k T_k / e_k` (the row's own adjoint), so it is formed from
/// differences like E2's: a window sliding along the nodes carries `D` at
/// `k + 1`, `U` at step `k`, and `a_j / c_j` at `k - 1, k, k + 1`.
fn add_jerk_gradient<T: NodeValue>(
    grid: &Grid,
    e3: f64,
    x: &(impl Nodes<T> + ?Sized),
    out: &mut [T],
    watch: &Watch<'_>,
) {
    let n = grid.len();
    if n == 0 {
        return;
    }
    let d = |j: Option<usize>| j.map_or(T::zero(), |j| second_difference(grid, x, j));
    // U of step `k` from D at its nodes `k` and `k + 1`.
    let u = |k: Option<usize>, dk: T, dk1: T| match k
        .and_then(|k| grid.third_difference_weight(k).map(|v| (k, v)))
    {
        Some((k, v)) if v != 0.0 => {
            let e = third_length(grid, k);
            (dk1 - dk) * (v / (e * e))
        }
        _ => T::zero(),
    };
    // a_j / c_j at node `j`, from U of the steps before and after it.
    let scaled = |j: Option<usize>, u_before: T, u_after: T| match j {
        Some(j) if grid.step_before(j).is_some() && grid.step_after(j).is_some() => {
            (u_before - u_after) * (1.0 / grid.dual_length(j))
        }
        _ => T::zero(),
    };
    let behind = grid.neighbor(0, -1);
    let behind2 = grid.neighbor(0, -2);
    let (d_behind2, d_behind, d_here) = (d(behind2), d(behind), d(Some(0)));
    let mut d_ahead = d(grid.neighbor(0, 1));
    let u_behind2 = u(behind2, d_behind2, d_behind);
    let u_behind = u(behind, d_behind, d_here);
    let mut u_here = u(Some(0), d_here, d_ahead);
    let mut behind_scaled = scaled(behind, u_behind2, u_behind);
    let mut here_scaled = scaled(Some(0), u_behind, u_here);
    for (k, out) in out.iter_mut().enumerate().take(n) {
        if watch.stopped_at(k).is_some() {
            break;
        }
        let next = grid.neighbor(k, 1);
        let d_ahead2 = d(grid.neighbor(k, 2));
        let u_ahead = u(next, d_ahead, d_ahead2);
        let ahead_scaled = scaled(next, u_here, u_ahead);
        let part = second_difference_adjoint(
            grid.step_before(k),
            grid.step_after(k),
            behind_scaled,
            here_scaled,
            ahead_scaled,
        );
        *out = *out + part * e3;
        behind_scaled = here_scaled;
        here_scaled = ahead_scaled;
        u_here = u_ahead;
        d_ahead = d_ahead2;
    }
}

/// E1 and E2 of node values under a squared norm, in one pass: each first
/// difference is formed once, for E1's step and both second differences
/// it is part of. A pass that `watch` stops ends early with a partial sum
/// (its caller looks at the watch before using it).
pub fn parts<T: NodeValue>(
    grid: &Grid,
    x: &(impl Nodes<T> + ?Sized),
    norm_squared: impl Fn(&T) -> f64,
    watch: &Watch<'_>,
) -> Parts {
    // Step `k`'s first difference (`None` past an open end).
    let difference = |k: usize| grid.neighbor(k, 1).map(|l| x.step(k, l));
    let mut behind = grid.neighbor(0, -1).and_then(difference);
    let (mut e1, mut e2) = (0.0, 0.0);
    for k in 0..grid.len() {
        if watch.stopped_at(k).is_some() {
            break;
        }
        let ahead = difference(k);
        if let Some(v) = &ahead {
            e1 += norm_squared(v) / grid.steps[k];
        }
        if let (Some(w), Some(behind), Some(ahead)) =
            (grid.second_difference_weight(k), &behind, &ahead)
        {
            // (As `second_difference`, from the same first differences.)
            let before = grid.step_before(k).expect("interior node");
            let after = grid.steps[k];
            let c = 0.5 * (before + after);
            let d = (*ahead * (before / after) - *behind) * (1.0 / (before * c));
            e2 += w * norm_squared(&d);
        }
        behind = ahead;
    }
    Parts { e1, e2 }
}

/// Adds `(L X)_k`, half the gradient of `e3 E3 + e2 E2 + e1 E1` in the flat
/// coordinates, to `out` (no vector of its own: a pass over fresh memory
/// costs more than its arithmetic). A pass that `watch` stops ends early,
/// the rest unchanged (its caller looks at the watch before using it).
pub fn add_apply<T: NodeValue>(
    grid: &Grid,
    weights: EnergyWeights,
    x: &(impl Nodes<T> + ?Sized),
    out: &mut [T],
    watch: &Watch<'_>,
) {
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
    for (k, sum) in out.iter_mut().enumerate().take(n) {
        if watch.stopped_at(k).is_some() {
            return;
        }
        let ahead_d = scaled_at(grid.neighbor(k, 1));
        let before = grid.step_before(k);
        let after = grid.step_after(k);
        let mut value = T::zero();
        if weights.e2 != 0.0 {
            let e2_part = second_difference_adjoint(before, after, behind_d, here_d, ahead_d);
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
        *sum = *sum + value;
        behind_d = here_d;
        here_d = ahead_d;
    }
    if weights.e3 != 0.0 {
        add_jerk_gradient(grid, weights.e3, x, out, watch);
    }
}

/// The scalar matrix `L` of `e3 E3 + e2 E2 + e1 E1 = sum_kl L_kl <X_k, X_l>`, by bands.
#[derive(Clone, Debug)]
pub struct QuadraticForm {
    /// `L_kk`.
    pub diag: Vec<f64>,
    /// `band[k][d - 1] = L_{k, k+d}` (column wrapping when closed).
    pub band: Vec<[f64; MAX_BANDWIDTH]>,
    /// 3 when E3 is present, else 2 when E2 is, else 1.
    pub bandwidth: usize,
}

impl QuadraticForm {
    pub fn new(grid: &Grid, weights: EnergyWeights) -> QuadraticForm {
        let n = grid.len();
        let mut form = QuadraticForm {
            diag: vec![0.0; n],
            band: vec![[0.0; MAX_BANDWIDTH]; n],
            bandwidth: if weights.e3 != 0.0 {
                3
            } else if weights.e2 != 0.0 {
                2
            } else {
                1
            },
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
        if weights.e3 != 0.0 {
            for k in 0..grid.steps.len() {
                let Some((stencil, v)) = third_difference_row(grid, k) else {
                    continue;
                };
                let previous = grid.neighbor(k, -1).expect("a row's node before");
                add(previous, &stencil, weights.e3 * v);
            }
        }
        form
    }
}

/// Step `k`'s third difference `T_k` as a row: its stencil on nodes
/// `k - 1 .. k + 2` and its weight `v_k` in E3 (`None` where E3 has no row,
/// [`Grid::third_difference_weight`]). The formed matrix and the square
/// root's rows (`linalg::systems`) are built from the same numbers.
pub fn third_difference_row(grid: &Grid, k: usize) -> Option<([f64; 4], f64)> {
    let v = grid.third_difference_weight(k)?;
    // D_j's stencil on nodes j - 1, j, j + 1.
    let second = |j: usize| {
        let (hb, ha) = (grid.step_before(j), grid.step_after(j));
        let (hb, ha) = (hb.expect("interior node"), ha.expect("interior node"));
        let c = 0.5 * (hb + ha);
        [1.0 / (hb * c), -(1.0 / hb + 1.0 / ha) / c, 1.0 / (ha * c)]
    };
    let next = grid.neighbor(k, 1).expect("a row's next node");
    let (a, b) = (second(k), second(next));
    let e = third_length(grid, k);
    Some((
        [-a[0] / e, (b[0] - a[1]) / e, (b[1] - a[2]) / e, b[2] / e],
        v,
    ))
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
            refinement: Vec::new(),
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
        let e2_e1 = EnergyWeights {
            e3: 0.0,
            e2: 1.3,
            e1: 0.4,
        };
        let all = EnergyWeights { e3: 0.7, ..e2_e1 };
        for (closed, weights) in [(false, e2_e1), (true, e2_e1), (false, all), (true, all)] {
            let grid = grid(closed, &[0.0, 0.5, 2.0], 3);
            let x = values(grid.len());
            let form = QuadraticForm::new(&grid, weights);
            let n = grid.len();
            let mut lx: Vec<Vector3<f64>> = (0..n).map(|k| x[k] * form.diag[k]).collect();
            for k in 0..n {
                for d in 1..=form.bandwidth {
                    let Some(l) = grid.neighbor(k, d as isize) else {
                        continue;
                    };
                    lx[k] += x[l] * form.band[k][d - 1];
                    lx[l] += x[k] * form.band[k][d - 1];
                }
            }
            let mut applied = vec![Vector3::zeros(); n];
            add_apply(&grid, weights, &x, &mut applied, &Watch::default());
            let scale = lx.iter().map(|v| v.norm()).fold(1.0, f64::max);
            for k in 0..n {
                assert!(
                    (applied[k] - lx[k]).norm() < 1e-13 * scale,
                    "closed={closed} {weights:?} k={k}: {} vs {}",
                    applied[k],
                    lx[k]
                );
            }
            // And the form's value is the energy.
            let p = parts(&grid, &x, |v| v.norm_squared(), &Watch::default());
            let quadratic: f64 = (0..n).map(|k| x[k].dot(&lx[k])).sum();
            let e3 = jerk(&grid, &x, |v| v.norm_squared(), &Watch::default());
            let energy = weights.e3 * e3 + weights.e2 * p.e2 + weights.e1 * p.e1;
            assert!(
                (quadratic - energy).abs() < 1e-12 * energy,
                "{quadratic} vs {energy}"
            );
            assert_eq!(form.bandwidth, if weights.e3 > 0.0 { 3 } else { 2 });
        }
    }

    #[test]
    fn jerk_of_a_cubic_path_is_exact() {
        // x(t) = (t^3, t^2 - t^3 / 2, 1): x''' = (6, -3, 0), E3 = 45 per time,
        // on a grid whose steps change at the keys.
        for steps in [1, 2, 5] {
            let grid = grid(false, &[0.0, 1.0, 3.0, 3.5], steps);
            let x: Vec<Vector3<f64>> = grid
                .times
                .iter()
                .map(|&t| Vector3::new(t * t * t, t * t - 0.5 * t * t * t, 1.0))
                .collect();
            let e3 = jerk(&grid, &x, |v| v.norm_squared(), &Watch::default());
            assert!((e3 - 45.0 * 3.5).abs() < 1e-9, "steps {steps}: {e3}");
        }
        // A quadratic has none.
        let grid = grid(false, &[0.0, 0.5, 2.0], 3);
        let x: Vec<Vector3<f64>> = grid.times.iter().map(|&t| Vector3::x() * (t * t)).collect();
        assert!(jerk(&grid, &x, |v| v.norm_squared(), &Watch::default()) < 1e-18);
    }

    /// `|x'''|^2` of the smooth test path.
    fn jerk_density(t: f64) -> f64 {
        // x = (sin t, cos 2t, exp(t / 2)): x''' = (-cos t, 8 sin 2t, exp(t / 2) / 8).
        let (a, b, c) = (-t.cos(), 8.0 * (2.0 * t).sin(), (0.5 * t).exp() / 8.0);
        a * a + b * b + c * c
    }

    #[test]
    fn jerk_refines_at_second_order() {
        let path = |t: f64| Vector3::new(t.sin(), (2.0 * t).cos(), (0.5 * t).exp());
        // The continuous E3 over [0, 2] by composite Simpson (error ~1e-14).
        let m = 20_000;
        let h = 2.0 / m as f64;
        let exact: f64 = (0..=m)
            .map(|i| {
                let w = if i == 0 || i == m {
                    1.0
                } else if i % 2 == 1 {
                    4.0
                } else {
                    2.0
                };
                w * jerk_density(i as f64 * h)
            })
            .sum::<f64>()
            * h
            / 3.0;
        let errors: Vec<f64> = [16, 32, 64, 128]
            .iter()
            .map(|&steps| {
                let grid = grid(false, &[0.0, 0.7, 2.0], steps);
                let x: Vec<Vector3<f64>> = grid.times.iter().map(|&t| path(t)).collect();
                jerk(&grid, &x, |v| v.norm_squared(), &Watch::default()) - exact
            })
            .collect();
        for w in errors.windows(2) {
            let ratio = w[0] / w[1];
            assert!((3.5..4.6).contains(&ratio), "{errors:?}");
        }
    }

    #[test]
    fn closed_jerk_refines_at_second_order() {
        // A path of period 4 on a grid whose steps change at the keys.
        let omega = std::f64::consts::TAU / 4.0;
        let path = |t: f64| Vector3::new((omega * t).sin(), (2.0 * omega * t).cos(), 0.0);
        // x''' = (-w^3 cos wt, 8 w^3 sin 2wt, 0): E3 = w^6 (1 + 64) * 4 / 2.
        let exact = omega.powi(6) * 65.0 * 2.0;
        let errors: Vec<f64> = [16, 32, 64, 128]
            .iter()
            .map(|&steps| {
                let grid = grid(true, &[0.0, 0.5, 2.0], steps);
                let x: Vec<Vector3<f64>> = grid.times.iter().map(|&t| path(t)).collect();
                jerk(&grid, &x, |v| v.norm_squared(), &Watch::default()) - exact
            })
            .collect();
        for w in errors.windows(2) {
            let ratio = w[0] / w[1];
            assert!((3.5..4.6).contains(&ratio), "{errors:?}");
        }
    }

    #[test]
    fn energies_of_a_quadratic_path_are_exact() {
        // x(t) = t^2 e: E1 = sum (t_{k+1}^2 - t_k^2)^2 / h, and E2 = 4 * 3, the
        // continuous E2 over the whole span: the row weights with the end
        // half-cells add up to it.
        let grid = grid(false, &[0.0, 1.0, 3.0], 4);
        let x: Vec<Vector3<f64>> = grid.times.iter().map(|&t| Vector3::x() * (t * t)).collect();
        let p = parts(&grid, &x, |v| v.norm_squared(), &Watch::default());
        assert!((p.e2 - 4.0 * 3.0).abs() < 1e-12, "{}", p.e2);
        let e1: f64 = grid
            .times
            .windows(2)
            .map(|w| (w[1] * w[1] - w[0] * w[0]).powi(2) / (w[1] - w[0]))
            .sum();
        assert!((p.e1 - e1).abs() < 1e-12);
    }
}
