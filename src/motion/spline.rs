//! The interpolating C2 cubic spline of points in `R^D`: the sampler's
//! interpolant of the node barycenters (`D = 3`) and node quaternions
//! (`D = 4`, [`super::sample`]), and the plain spline a picture draws through
//! one feature point's key positions for comparison with the optimal motion
//! (seed, Fig. 1). Natural, with given or extrapolated end second
//! derivatives, periodic, or antiperiodic (`S(t + T) = -S(t)`, for a loop of
//! quaternions that comes back as `-q`).
//!
//! The spline is stored by its knot values `y_i` and second derivatives
//! `M_i`; on `[t_i, t_{i+1}]` with `h = t_{i+1} - t_i`,
//! `a = (t_{i+1} - t) / h`, `b = (t - t_i) / h`:
//!
//! `S(t) = y_i a + y_{i+1} b + (M_i (a^3 - a) + M_{i+1} (b^3 - b)) h^2 / 6`,
//!
//! written so that it is `y_i` at `t_i` exactly (`a = 1`, `b = 0`), however
//! large the curvatures are against the values. C2 continuity at the inner
//! knots gives the tridiagonal equations
//! `h_{i-1} M_{i-1} + 2 (h_{i-1} + h_i) M_i + h_i M_{i+1}
//!  = 6 ((y_{i+1} - y_i) / h_i - (y_i - y_{i-1}) / h_{i-1})`,
//! cyclic for a periodic spline (with the corners' signs flipped for an
//! antiperiodic one). Their matrix is strictly diagonally dominant, so
//! elimination without pivoting is stable; time and memory are O(n).

use nalgebra::SVector;

/// A point of the spline's space.
type Point<const D: usize> = SVector<f64, D>;

/// An interpolating cubic spline of points in `R^D` (space by default).
#[derive(Clone, Debug, PartialEq)]
pub struct CubicSpline<const D: usize = 3> {
    /// Knot times, strictly increasing; for a periodic spline without the
    /// repeated first knot.
    times: Vec<f64>,
    values: Vec<Point<D>>,
    /// `S''` at each knot.
    second_derivatives: Vec<Point<D>>,
    period: Option<Period>,
}

/// How a cyclic spline repeats: `S(t + length) = sign S(t)`.
#[derive(Clone, Copy, Debug, PartialEq)]
struct Period {
    length: f64,
    /// `1` (periodic) or `-1` (antiperiodic).
    sign: f64,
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

/// The condition at one end of an open spline.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum End<const D: usize> {
    /// `S''` there (zero: the natural end).
    SecondDerivative(Point<D>),
    /// `S'` there: a clamped end.
    Derivative(Point<D>),
}

/// The constructors take the knot times and values as vectors they keep
/// (or slices they copy), so that a caller with a million nodes need not
/// hold them twice.
impl<const D: usize> CubicSpline<D> {
    /// The natural spline: zero second derivatives at both ends.
    pub fn natural(
        times: impl Into<Vec<f64>>,
        values: impl Into<Vec<Point<D>>>,
    ) -> Result<CubicSpline<D>, SplineError> {
        CubicSpline::with_end_second_derivatives(times, values, Point::zeros(), Point::zeros())
    }

    /// The spline whose second derivative at each end is the straight-line
    /// extrapolation of the knots' second differences at the two knots
    /// nearest that end (the one there with three knots, zero with two). For
    /// data from a smooth curve the end second derivatives are then right to
    /// `O(h^2)` on uniform knots (`O(h)` otherwise), where the natural
    /// spline's are off by the curve's own, and so is the spline's second
    /// derivative near the ends.
    pub fn extrapolated(
        times: impl Into<Vec<f64>>,
        values: impl Into<Vec<Point<D>>>,
    ) -> Result<CubicSpline<D>, SplineError> {
        let (times, values) = (times.into(), values.into());
        check_knots(&times, &values)?;
        let start = extrapolated_second_derivative(&times, &values, false);
        let end = extrapolated_second_derivative(&times, &values, true);
        if !(start.iter().all(|c| c.is_finite()) && end.iter().all(|c| c.is_finite())) {
            return Err(SplineError::NotFinite { index: 0 });
        }
        CubicSpline::with_end_second_derivatives(times, values, start, end)
    }

    /// The spline with prescribed second derivatives at the first and last
    /// knot (the natural spline's are zero). With a cubic's own end values it
    /// is that cubic.
    pub fn with_end_second_derivatives(
        times: impl Into<Vec<f64>>,
        values: impl Into<Vec<Point<D>>>,
        start: Point<D>,
        end: Point<D>,
    ) -> Result<CubicSpline<D>, SplineError> {
        CubicSpline::with_ends(
            times,
            values,
            End::SecondDerivative(start),
            End::SecondDerivative(end),
        )
    }

    /// The spline with the given condition at each end. A clamped end
    /// `S'(t_0) = d` is the row `2 h_0 M_0 + h_0 M_1 = 6 ((y_1 - y_0) / h_0 - d)`
    /// (at the last knot `h M_{n-2} + 2 h M_{n-1} = 6 (d - (y_{n-1} - y_{n-2}) / h)`);
    /// a given second derivative the row `M = S''`. Both keep the matrix
    /// diagonally dominant. With a cubic's own end derivatives it is that cubic.
    pub fn with_ends(
        times: impl Into<Vec<f64>>,
        values: impl Into<Vec<Point<D>>>,
        start: End<D>,
        end: End<D>,
    ) -> Result<CubicSpline<D>, SplineError> {
        let (times, values) = (times.into(), values.into());
        check_knots(&times, &values)?;
        let finite = |e: &End<D>| match e {
            End::SecondDerivative(p) | End::Derivative(p) => p.iter().all(|c| c.is_finite()),
        };
        if !(finite(&start) && finite(&end)) {
            return Err(SplineError::NotFinite { index: 0 });
        }
        let n = times.len();
        let h = |i: usize| times[i + 1] - times[i];
        let (last, hl) = (n - 1, h(n - 2));
        // Row i: `sub_i M_{i-1} + diag_i M_i + sup_i M_{i+1} = rhs_i`.
        let row = |i: usize| match i {
            0 => match start {
                End::SecondDerivative(_) => (0.0, 1.0, 0.0),
                End::Derivative(_) => (0.0, 2.0 * h(0), h(0)),
            },
            _ if i == last => match end {
                End::SecondDerivative(_) => (0.0, 1.0, 0.0),
                End::Derivative(_) => (hl, 2.0 * hl, 0.0),
            },
            _ => (h(i - 1), 2.0 * (h(i - 1) + h(i)), h(i)),
        };
        let rhs: Vec<Point<D>> = (0..n)
            .map(|i| match i {
                0 => match start {
                    End::SecondDerivative(m) => m,
                    End::Derivative(d) => ((values[1] - values[0]) / h(0) - d) * 6.0,
                },
                _ if i == last => match end {
                    End::SecondDerivative(m) => m,
                    End::Derivative(d) => (d - (values[last] - values[last - 1]) / hl) * 6.0,
                },
                _ => curvature_rhs(&values, h(i - 1), h(i), i),
            })
            .collect();
        let second_derivatives = solve_tridiagonal(n, row, rhs);
        Ok(CubicSpline {
            times,
            values,
            second_derivatives,
            period: None,
        })
    }

    /// The periodic spline: `S(t + period) = S(t)`, C2 everywhere. The knots
    /// must lie within one period: `t_last - t_first < period`.
    pub fn periodic(
        times: impl Into<Vec<f64>>,
        values: impl Into<Vec<Point<D>>>,
        period: f64,
    ) -> Result<CubicSpline<D>, SplineError> {
        CubicSpline::cyclic(times, values, period, 1.0)
    }

    /// The antiperiodic spline: `S(t + period) = -S(t)`, C2 everywhere: the
    /// spline through the knots continued by `y_{i+n} = -y_i`. A closed loop
    /// of sign-continuous quaternions whose last is nearer `-q_0` than `q_0`
    /// is such data (the loop turns the body by an odd multiple of a full
    /// turn in the double cover).
    pub fn antiperiodic(
        times: impl Into<Vec<f64>>,
        values: impl Into<Vec<Point<D>>>,
        period: f64,
    ) -> Result<CubicSpline<D>, SplineError> {
        CubicSpline::cyclic(times, values, period, -1.0)
    }

    /// `S(t + period) = sign S(t)`: the periodic equations with the values
    /// and second derivatives across the seam taken times `sign`.
    fn cyclic(
        times: impl Into<Vec<f64>>,
        values: impl Into<Vec<Point<D>>>,
        period: f64,
        sign: f64,
    ) -> Result<CubicSpline<D>, SplineError> {
        let (times, values) = (times.into(), values.into());
        check_knots(&times, &values)?;
        let n = times.len();
        let span = times[n - 1] - times[0];
        if !(period.is_finite() && period > span && (times[0] + period).is_finite()) {
            return Err(SplineError::Period);
        }
        let closing = times[0] + period - times[n - 1];
        if closing <= 0.0 {
            return Err(SplineError::Period);
        }
        // h(i) from knot i to knot i + 1 (mod n).
        let h = |i: usize| {
            if i + 1 < n {
                times[i + 1] - times[i]
            } else {
                closing
            }
        };
        let previous = |i: usize| (i + n - 1) % n;
        let next = |i: usize| (i + 1) % n;
        // The neighbors' values, across the seam times `sign`.
        let value_before = |i: usize| {
            let y = values[previous(i)];
            if i == 0 { y * sign } else { y }
        };
        let value_after = |i: usize| {
            let y = values[next(i)];
            if i == n - 1 { y * sign } else { y }
        };
        let rhs: Vec<Point<D>> = (0..n)
            .map(|i| {
                let (before, after) = (h(previous(i)), h(i));
                let slope_after = (value_after(i) - values[i]) / after;
                let slope_before = (values[i] - value_before(i)) / before;
                (slope_after - slope_before) * 6.0
            })
            .collect();
        let diag = |i: usize| 2.0 * (h(previous(i)) + h(i));
        let second_derivatives = if n == 2 {
            // Each knot is the other's neighbor on both sides, once across
            // the seam.
            let off = h(0) + h(1) * sign;
            let det = diag(0) * diag(1) - off * off;
            vec![
                (rhs[0] * diag(1) - rhs[1] * off) / det,
                (rhs[1] * diag(0) - rhs[0] * off) / det,
            ]
        } else {
            // Row i: h(i-1) M_{i-1} + diag_i M_i + h(i) M_{i+1}, indices mod
            // n; the two corners reach across the seam.
            let row = |i: usize| (h(previous(i)), diag(i), h(i));
            let corner = h(n - 1) * sign;
            solve_cyclic_tridiagonal(n, row, corner, corner, rhs)
        };
        Ok(CubicSpline {
            times,
            values,
            second_derivatives,
            period: Some(Period {
                length: period,
                sign,
            }),
        })
    }

    /// `S(t)`. An open spline continues its end cubics beyond its knots; a
    /// periodic one repeats (an antiperiodic one with alternating sign).
    pub fn value(&self, t: f64) -> Point<D> {
        self.evaluate(t).0
    }

    /// `S'(t)`.
    pub fn derivative(&self, t: f64) -> Point<D> {
        self.evaluate(t).1
    }

    /// `S''(t)`.
    pub fn second_derivative(&self, t: f64) -> Point<D> {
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
            Some(period) => (first, first + period.length),
            None => (first, self.times[self.times.len() - 1]),
        }
    }

    /// Value, first and second derivative at `t`.
    pub fn evaluate(&self, t: f64) -> (Point<D>, Point<D>, Point<D>) {
        let n = self.times.len();
        let first = self.times[0];
        // `S(t) = repeat * S(t')` with `t'` in the first period.
        let mut repeat = 1.0;
        // The next knot's value and second derivative are times `seam`.
        let mut seam = 1.0;
        let (t, i, start, end, next) = match self.period {
            Some(Period {
                length: period,
                sign,
            }) => {
                let reduced = (t - first).rem_euclid(period);
                if sign < 0.0 && (((t - first - reduced) / period).round() as i64) % 2 != 0 {
                    repeat = sign;
                }
                let t = first + reduced;
                let i = self.times.partition_point(|&k| k <= t).saturating_sub(1);
                let end = if i + 1 < n {
                    self.times[i + 1]
                } else {
                    seam = sign;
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
        let (a, b) = ((end - t) / h, (t - start) / h);
        let (y0, mut y1) = (self.values[i], self.values[next]);
        let (m0, mut m1) = (self.second_derivatives[i], self.second_derivatives[next]);
        if seam != 1.0 {
            y1 *= seam;
            m1 *= seam;
        }
        let value = y0 * a + y1 * b + (m0 * (a.powi(3) - a) + m1 * (b.powi(3) - b)) * (h * h / 6.0);
        let slope =
            (y1 - y0) / h + (m1 * (3.0 * b * b - 1.0) - m0 * (3.0 * a * a - 1.0)) * (h / 6.0);
        let curvature = m0 * a + m1 * b;
        if repeat != 1.0 {
            return (value * repeat, slope * repeat, curvature * repeat);
        }
        (value, slope, curvature)
    }
}

/// The straight-line extrapolation to the first (or, `at_end`, the last)
/// knot of the knots' second differences `2 [y_{i-1}, y_i, y_{i+1}]` at the
/// two knots nearest it (the one there with three knots, zero with two).
/// For data from a smooth curve it is that end's `S''` to `O(h^2)` on
/// uniform knots (`O(h)` otherwise), where the natural spline's is off by
/// the curve's own. Knots checked, at least two.
pub(super) fn extrapolated_second_derivative<const D: usize>(
    times: &[f64],
    values: &[Point<D>],
    at_end: bool,
) -> Point<D> {
    let n = times.len();
    // `2 [y_{i-1}, y_i, y_{i+1}]`, which is `S''(t_i)` for a quadratic.
    let second_difference = |i: usize| {
        let after = (values[i + 1] - values[i]) / (times[i + 1] - times[i]);
        let before = (values[i] - values[i - 1]) / (times[i] - times[i - 1]);
        (after - before) * (2.0 / (times[i + 1] - times[i - 1]))
    };
    // From the second differences at knots `near` and `far` to `t_end`.
    let extrapolate = |near: usize, far: usize, end: usize| {
        let (d_near, d_far) = (second_difference(near), second_difference(far));
        let ratio = (times[end] - times[near]) / (times[near] - times[far]);
        d_near + (d_near - d_far) * ratio
    };
    match (n, at_end) {
        (0..=2, _) => Point::zeros(),
        (3, _) => second_difference(1),
        (_, false) => extrapolate(1, 2, 0),
        (_, true) => extrapolate(n - 2, n - 3, n - 1),
    }
}

fn check_knots<const D: usize>(times: &[f64], values: &[Point<D>]) -> Result<(), SplineError> {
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
fn curvature_rhs<const D: usize>(
    values: &[Point<D>],
    before: f64,
    after: f64,
    i: usize,
) -> Point<D> {
    ((values[i + 1] - values[i]) / after - (values[i] - values[i - 1]) / before) * 6.0
}

/// Solves the tridiagonal system `sub_i x_{i-1} + diag_i x_i + sup_i x_{i+1}
/// = rhs_i` (`row(i)` gives `(sub_i, diag_i, sup_i)`; `sub_0` and
/// `sup_{n-1}` are not read) by elimination in place, for a diagonally
/// dominant matrix. The rows are formed as they are needed and the one
/// vector besides `rhs` holds the eliminated superdiagonal: at 10^6 knots
/// every vector is 8 to 32 MB of fresh memory, which costs more than the
/// arithmetic.
fn solve_tridiagonal<const D: usize>(
    n: usize,
    row: impl Fn(usize) -> (f64, f64, f64),
    mut rhs: Vec<Point<D>>,
) -> Vec<Point<D>> {
    let mut ratio = vec![0.0; n];
    for i in 0..n {
        let (sub, diag, sup) = row(i);
        let pivot = if i == 0 {
            diag
        } else {
            let above = rhs[i - 1];
            rhs[i] -= above * sub;
            diag - sub * ratio[i - 1]
        };
        rhs[i] /= pivot;
        ratio[i] = sup / pivot;
    }
    for i in (0..n.saturating_sub(1)).rev() {
        let below = rhs[i + 1];
        rhs[i] -= below * ratio[i];
    }
    rhs
}

/// The cyclic system (row 0 also has `corner_top` at column `n-1`, row
/// `n-1` `corner_bottom` at column 0), `n >= 3`, by Sherman-Morrison: the
/// cyclic matrix is a tridiagonal one plus the rank-one `u v^T` with
/// `u = (g, 0, .., 0, corner_bottom)`, `v = (1, 0, .., 0, corner_top / g)`.
/// The correction's system has one right side for every coordinate.
fn solve_cyclic_tridiagonal<const D: usize>(
    n: usize,
    row: impl Fn(usize) -> (f64, f64, f64),
    corner_top: f64,
    corner_bottom: f64,
    rhs: Vec<Point<D>>,
) -> Vec<Point<D>> {
    let g = -row(0).1;
    let modified = |i: usize| {
        let (sub, diag, sup) = row(i);
        let diag = match i {
            0 => diag - g,
            _ if i == n - 1 => diag - corner_bottom * corner_top / g,
            _ => diag,
        };
        (sub, diag, sup)
    };
    let mut y = solve_tridiagonal(n, modified, rhs);
    let mut u = vec![SVector::<f64, 1>::zeros(); n];
    u[0][0] = g;
    u[n - 1][0] = corner_bottom;
    let z = solve_tridiagonal(n, modified, u);
    // v^T y / (1 + v^T z), componentwise.
    let numerator = y[0] + y[n - 1] * (corner_top / g);
    let denominator = 1.0 + z[0][0] + z[n - 1][0] * (corner_top / g);
    let factor = numerator / denominator;
    for (yi, zi) in y.iter_mut().zip(&z) {
        *yi -= factor * zi[0];
    }
    y
}
