//! The plain interpolating cubic spline, which a picture draws through one
//! feature point's key positions for comparison with the optimal motion
//! (seed, Fig. 1): natural for an open motion, periodic for a closed one.
//!
//! The spline is stored by its knot values `y_i` and second derivatives
//! `M_i`; on `[t_i, t_{i+1}]` with `h = t_{i+1} - t_i`, `a = t_{i+1} - t`,
//! `b = t - t_i`:
//!
//! `S(t) = (M_i a^3 + M_{i+1} b^3) / (6h) + (y_i / h - M_i h / 6) a
//!        + (y_{i+1} / h - M_{i+1} h / 6) b`,
//!
//! and C2 continuity at the inner knots gives the tridiagonal equations
//! `h_{i-1} M_{i-1} + 2 (h_{i-1} + h_i) M_i + h_i M_{i+1}
//!  = 6 ((y_{i+1} - y_i) / h_i - (y_i - y_{i-1}) / h_{i-1})`,
//! cyclic for a periodic spline. Their matrix is strictly diagonally dominant,
//! so elimination without pivoting is stable.

use nalgebra::Vector3;

/// An interpolating cubic spline of points in space.
#[derive(Clone, Debug, PartialEq)]
pub struct CubicSpline {
    /// Knot times, strictly increasing; for a periodic spline without the
    /// repeated first knot.
    times: Vec<f64>,
    values: Vec<Vector3<f64>>,
    /// `S''` at each knot.
    second_derivatives: Vec<Vector3<f64>>,
    period: Option<f64>,
}

/// Why knots do not make a spline.
#[derive(Clone, Debug, PartialEq, thiserror::Error)]
pub enum SplineError {
    #[error("a spline needs at least two knots")]
    TooFewKnots,
    #[error("there are {times} knot times for {values} values")]
    LengthMismatch { times: usize, values: usize },
    #[error("knot {index}: times and values must be finite")]
    NotFinite { index: usize },
    #[error("knot {index}: knot times must increase strictly")]
    NotIncreasing { index: usize },
    #[error("the period must be finite and longer than the knots' span")]
    Period,
}

impl CubicSpline {
    /// The natural spline: zero second derivatives at both ends.
    pub fn natural(times: &[f64], values: &[Vector3<f64>]) -> Result<CubicSpline, SplineError> {
        CubicSpline::with_end_second_derivatives(times, values, Vector3::zeros(), Vector3::zeros())
    }

    /// The spline with prescribed second derivatives at the first and last
    /// knot (the natural spline's are zero). With a cubic's own end values it
    /// is that cubic.
    pub fn with_end_second_derivatives(
        times: &[f64],
        values: &[Vector3<f64>],
        start: Vector3<f64>,
        end: Vector3<f64>,
    ) -> Result<CubicSpline, SplineError> {
        check_knots(times, values)?;
        if !(start.iter().all(|c| c.is_finite()) && end.iter().all(|c| c.is_finite())) {
            return Err(SplineError::NotFinite { index: 0 });
        }
        let n = times.len();
        let h: Vec<f64> = times.windows(2).map(|w| w[1] - w[0]).collect();
        let mut second_derivatives = vec![Vector3::zeros(); n];
        second_derivatives[0] = start;
        second_derivatives[n - 1] = end;
        if n > 2 {
            // Unknowns M_1 .. M_{n-2}; the known ends move to the right side.
            let inner = n - 2;
            let mut sub = vec![0.0; inner];
            let mut diag = vec![0.0; inner];
            let mut sup = vec![0.0; inner];
            let mut rhs = vec![Vector3::zeros(); inner];
            for row in 0..inner {
                let i = row + 1;
                sub[row] = h[i - 1];
                diag[row] = 2.0 * (h[i - 1] + h[i]);
                sup[row] = h[i];
                rhs[row] = curvature_rhs(values, &h, i);
            }
            rhs[0] -= start * sub[0];
            rhs[inner - 1] -= end * sup[inner - 1];
            let solution = solve_tridiagonal(&sub, &diag, &sup, rhs);
            second_derivatives[1..n - 1].copy_from_slice(&solution);
        }
        Ok(CubicSpline {
            times: times.to_vec(),
            values: values.to_vec(),
            second_derivatives,
            period: None,
        })
    }

    /// The periodic spline: `S(t + period) = S(t)`, C2 everywhere. The knots
    /// must lie within one period: `t_last - t_first < period`.
    pub fn periodic(
        times: &[f64],
        values: &[Vector3<f64>],
        period: f64,
    ) -> Result<CubicSpline, SplineError> {
        check_knots(times, values)?;
        let n = times.len();
        let span = times[n - 1] - times[0];
        if !(period.is_finite() && period > span && (times[0] + period).is_finite()) {
            return Err(SplineError::Period);
        }
        let closing = times[0] + period - times[n - 1];
        if closing <= 0.0 {
            return Err(SplineError::Period);
        }
        // h[i] from knot i to knot i + 1 (mod n).
        let mut h: Vec<f64> = times.windows(2).map(|w| w[1] - w[0]).collect();
        h.push(closing);
        let previous = |i: usize| (i + n - 1) % n;
        let next = |i: usize| (i + 1) % n;
        let rhs: Vec<Vector3<f64>> = (0..n)
            .map(|i| {
                let (before, after) = (h[previous(i)], h[i]);
                let slope_after = (values[next(i)] - values[i]) / after;
                let slope_before = (values[i] - values[previous(i)]) / before;
                (slope_after - slope_before) * 6.0
            })
            .collect();
        let diag: Vec<f64> = (0..n).map(|i| 2.0 * (h[previous(i)] + h[i])).collect();
        let second_derivatives = if n == 2 {
            // Each knot is the other's neighbor on both sides.
            let off = h[0] + h[1];
            let det = diag[0] * diag[1] - off * off;
            vec![
                (rhs[0] * diag[1] - rhs[1] * off) / det,
                (rhs[1] * diag[0] - rhs[0] * off) / det,
            ]
        } else {
            // Row i: h[i-1] M_{i-1} + diag_i M_i + h[i] M_{i+1}, indices mod n.
            let sub: Vec<f64> = (0..n).map(|i| h[previous(i)]).collect();
            let sup: Vec<f64> = h.clone();
            solve_cyclic_tridiagonal(&sub, &diag, &sup, rhs)
        };
        Ok(CubicSpline {
            times: times.to_vec(),
            values: values.to_vec(),
            second_derivatives,
            period: Some(period),
        })
    }

    /// `S(t)`. An open spline continues its end cubics beyond its knots; a
    /// periodic one repeats.
    pub fn value(&self, t: f64) -> Vector3<f64> {
        self.evaluate(t).0
    }

    /// `S'(t)`.
    pub fn derivative(&self, t: f64) -> Vector3<f64> {
        self.evaluate(t).1
    }

    /// `S''(t)`.
    pub fn second_derivative(&self, t: f64) -> Vector3<f64> {
        self.evaluate(t).2
    }

    /// The knot times.
    pub fn times(&self) -> &[f64] {
        &self.times
    }

    /// The interval `[t_0, t_end]` the knots span (one period when periodic).
    pub fn range(&self) -> (f64, f64) {
        let first = self.times[0];
        match self.period {
            Some(period) => (first, first + period),
            None => (first, self.times[self.times.len() - 1]),
        }
    }

    /// Value, first and second derivative at `t`.
    fn evaluate(&self, t: f64) -> (Vector3<f64>, Vector3<f64>, Vector3<f64>) {
        let n = self.times.len();
        let first = self.times[0];
        let (t, i, start, end, next) = match self.period {
            Some(period) => {
                let t = first + (t - first).rem_euclid(period);
                let i = self.times.partition_point(|&k| k <= t).saturating_sub(1);
                let end = if i + 1 < n {
                    self.times[i + 1]
                } else {
                    first + period
                };
                (t, i, self.times[i], end, (i + 1) % n)
            }
            None => {
                let i = self
                    .times
                    .partition_point(|&k| k <= t)
                    .saturating_sub(1)
                    .min(n - 2);
                (t, i, self.times[i], self.times[i + 1], i + 1)
            }
        };
        let h = end - start;
        let (a, b) = (end - t, t - start);
        let (y0, y1) = (self.values[i], self.values[next]);
        let (m0, m1) = (self.second_derivatives[i], self.second_derivatives[next]);
        let c0 = y0 / h - m0 * (h / 6.0);
        let c1 = y1 / h - m1 * (h / 6.0);
        let value = (m0 * a.powi(3) + m1 * b.powi(3)) / (6.0 * h) + c0 * a + c1 * b;
        let slope = (m1 * b.powi(2) - m0 * a.powi(2)) / (2.0 * h) + c1 - c0;
        let curvature = (m0 * a + m1 * b) / h;
        (value, slope, curvature)
    }
}

fn check_knots(times: &[f64], values: &[Vector3<f64>]) -> Result<(), SplineError> {
    if times.len() != values.len() {
        return Err(SplineError::LengthMismatch {
            times: times.len(),
            values: values.len(),
        });
    }
    if times.len() < 2 {
        return Err(SplineError::TooFewKnots);
    }
    for (index, (t, y)) in times.iter().zip(values).enumerate() {
        if !(t.is_finite() && y.iter().all(|c| c.is_finite())) {
            return Err(SplineError::NotFinite { index });
        }
        if index > 0 && times[index] <= times[index - 1] {
            return Err(SplineError::NotIncreasing { index });
        }
    }
    Ok(())
}

/// `6 ((y_{i+1} - y_i) / h_i - (y_i - y_{i-1}) / h_{i-1})` of an inner knot.
fn curvature_rhs(values: &[Vector3<f64>], h: &[f64], i: usize) -> Vector3<f64> {
    ((values[i + 1] - values[i]) / h[i] - (values[i] - values[i - 1]) / h[i - 1]) * 6.0
}

/// Solves the tridiagonal system `sub[i] x[i-1] + diag[i] x[i] + sup[i] x[i+1]
/// = rhs[i]` (`sub[0]` and `sup[n-1]` unused) by elimination, for a
/// diagonally dominant matrix.
fn solve_tridiagonal(
    sub: &[f64],
    diag: &[f64],
    sup: &[f64],
    mut rhs: Vec<Vector3<f64>>,
) -> Vec<Vector3<f64>> {
    let n = diag.len();
    let mut diag = diag.to_vec();
    for i in 1..n {
        let factor = sub[i] / diag[i - 1];
        diag[i] -= factor * sup[i - 1];
        let above = rhs[i - 1];
        rhs[i] -= above * factor;
    }
    for i in (0..n).rev() {
        if i + 1 < n {
            let below = rhs[i + 1];
            rhs[i] -= below * sup[i];
        }
        rhs[i] /= diag[i];
    }
    rhs
}

/// The cyclic system (row 0 also has `sub[0]` at column `n-1`, row `n-1`
/// `sup[n-1]` at column 0), `n >= 3`, by Sherman-Morrison: the cyclic
/// matrix is a tridiagonal one plus the rank-one `u v^T` with
/// `u = (g, 0, .., 0, sup[n-1])`, `v = (1, 0, .., 0, sub[0] / g)`.
fn solve_cyclic_tridiagonal(
    sub: &[f64],
    diag: &[f64],
    sup: &[f64],
    rhs: Vec<Vector3<f64>>,
) -> Vec<Vector3<f64>> {
    let n = diag.len();
    let corner_top = sub[0];
    let corner_bottom = sup[n - 1];
    let g = -diag[0];
    let mut modified = diag.to_vec();
    modified[0] -= g;
    modified[n - 1] -= corner_bottom * corner_top / g;
    let y = solve_tridiagonal(sub, &modified, sup, rhs);
    let mut u = vec![Vector3::zeros(); n];
    u[0] = Vector3::repeat(g);
    u[n - 1] = Vector3::repeat(corner_bottom);
    let z = solve_tridiagonal(sub, &modified, sup, u);
    // v^T y / (1 + v^T z), componentwise (each coordinate is its own system).
    let numerator = y[0] + y[n - 1] * (corner_top / g);
    let denominator = Vector3::repeat(1.0) + z[0] + z[n - 1] * (corner_top / g);
    let factor = numerator.component_div(&denominator);
    y.iter()
        .zip(&z)
        .map(|(yi, zi)| yi - zi.component_mul(&factor))
        .collect()
}
