//! The interpolating cubic spline: the sampler's interpolant of the nodes,
//! and the plain spline the pictures compare the motion with.

use motion_design::motion::{CubicSpline, SplineError};
use nalgebra::{Vector3, Vector4};

/// A cubic per coordinate, with its first and second derivatives.
fn cubic(t: f64) -> (Vector3<f64>, Vector3<f64>, Vector3<f64>) {
    let value = Vector3::new(
        1.0 - 2.0 * t + 0.5 * t * t + 0.25 * t.powi(3),
        -3.0 + t - 1.5 * t.powi(3),
        2.0 * t * t - 0.125 * t.powi(3),
    );
    let slope = Vector3::new(
        -2.0 + t + 0.75 * t * t,
        1.0 - 4.5 * t * t,
        4.0 * t - 0.375 * t * t,
    );
    let curvature = Vector3::new(1.0 + 1.5 * t, -9.0 * t, 4.0 - 0.75 * t);
    (value, slope, curvature)
}

fn assert_near(a: Vector3<f64>, b: Vector3<f64>, tolerance: f64, what: &str) {
    assert!((a - b).amax() <= tolerance, "{what}: {a} vs {b}");
}

const KNOTS: [f64; 6] = [-1.0, -0.2, 0.5, 0.9, 2.0, 3.25];

#[test]
fn with_a_cubics_own_end_curvatures_the_spline_is_that_cubic() {
    let values: Vec<Vector3<f64>> = KNOTS.iter().map(|&t| cubic(t).0).collect();
    let spline = CubicSpline::with_end_second_derivatives(
        KNOTS,
        values.as_slice(),
        cubic(KNOTS[0]).2,
        cubic(KNOTS[5]).2,
    )
    .expect("a spline");
    for i in 0..=400 {
        let t = -1.0 + 4.25 * f64::from(i) / 400.0;
        let (value, slope, curvature) = cubic(t);
        assert_near(spline.value(t), value, 1e-12, "value");
        assert_near(spline.derivative(t), slope, 1e-11, "slope");
        assert_near(spline.second_derivative(t), curvature, 1e-10, "curvature");
    }
}

#[test]
fn the_natural_spline_interpolates_is_c2_and_straight_at_its_ends() {
    let values: Vec<Vector3<f64>> = KNOTS.iter().map(|&t| cubic(t).0).collect();
    let spline = CubicSpline::natural(KNOTS, values.as_slice()).expect("a spline");
    for (t, y) in KNOTS.iter().zip(&values) {
        assert_near(spline.value(*t), *y, 1e-12, "interpolates");
    }
    assert_near(
        spline.second_derivative(KNOTS[0]),
        Vector3::zeros(),
        1e-12,
        "natural start",
    );
    assert_near(
        spline.second_derivative(KNOTS[5]),
        Vector3::zeros(),
        1e-12,
        "natural end",
    );
    let h = 1e-7;
    for &t in &KNOTS[1..5] {
        assert_near(spline.value(t - h), spline.value(t + h), 1e-5, "C0");
        assert_near(
            spline.derivative(t - h),
            spline.derivative(t + h),
            1e-5,
            "C1",
        );
        assert_near(
            spline.second_derivative(t - h),
            spline.second_derivative(t + h),
            1e-5,
            "C2",
        );
    }
    // A straight line has zero curvature everywhere: the natural spline is it.
    let line = |t: f64| Vector3::new(2.0 * t - 1.0, -t, 0.5);
    let straight: Vec<Vector3<f64>> = KNOTS.iter().map(|&t| line(t)).collect();
    let spline = CubicSpline::natural(KNOTS, straight.as_slice()).expect("a spline");
    for i in 0..=100 {
        let t = -1.0 + 4.25 * f64::from(i) / 100.0;
        assert_near(spline.value(t), line(t), 1e-12, "a line");
    }
    // Two knots: the line through them.
    let spline = CubicSpline::natural([0.0, 2.0], [Vector3::zeros(), Vector3::new(2.0, 4.0, 0.0)])
        .expect("a spline");
    assert_near(
        spline.value(0.5),
        Vector3::new(0.5, 1.0, 0.0),
        1e-15,
        "two knots",
    );
}

#[test]
fn with_extrapolated_ends_the_spline_reproduces_a_cubic_on_even_knots() {
    // On evenly spaced knots a cubic's second differences are its second
    // derivatives, which are linear: extrapolated, they are its own end
    // curvatures, so the spline is the cubic itself (where the natural one
    // is not).
    for count in [4, 5, 9] {
        let times: Vec<f64> = (0..count).map(|i| -1.0 + 0.6 * f64::from(i)).collect();
        let values: Vec<Vector3<f64>> = times.iter().map(|&t| cubic(t).0).collect();
        let spline =
            CubicSpline::extrapolated(times.as_slice(), values.as_slice()).expect("a spline");
        let natural = CubicSpline::natural(times.as_slice(), values.as_slice()).expect("a spline");
        let (start, end) = spline.range();
        for i in 0..=200 {
            let t = start + (end - start) * f64::from(i) / 200.0;
            let (value, slope, curvature) = cubic(t);
            assert_near(spline.value(t), value, 1e-12, "value");
            assert_near(spline.derivative(t), slope, 1e-11, "slope");
            assert_near(spline.second_derivative(t), curvature, 1e-10, "curvature");
        }
        let off = (natural.second_derivative(start) - cubic(start).2).amax();
        assert!(
            off > 0.5,
            "the natural spline's end curvature is wrong: {off}"
        );
    }
    // Three knots: the one second difference at both ends, so a parabola.
    let parabola = |t: f64| Vector3::new(t * t, 1.0 - t, 3.0 * t * t - t);
    let times = [0.0, 0.4, 1.3];
    let values: Vec<Vector3<f64>> = times.iter().map(|&t| parabola(t)).collect();
    let spline = CubicSpline::extrapolated(times.as_slice(), values.as_slice()).expect("a spline");
    for t in [0.0, 0.2, 0.9, 1.3] {
        assert_near(spline.value(t), parabola(t), 1e-13, "parabola");
        assert_near(
            spline.second_derivative(t),
            Vector3::new(2.0, 0.0, 6.0),
            1e-12,
            "its curvature",
        );
    }
    // Two knots: the straight line.
    let ends = [Vector3::new(1.0, 2.0, 3.0), Vector3::new(-1.0, 0.0, 5.0)];
    let line = CubicSpline::extrapolated([1.0, 2.0], ends).expect("a spline");
    assert_near(line.value(1.5), (ends[0] + ends[1]) / 2.0, 1e-15, "a line");
}

#[test]
fn the_antiperiodic_spline_is_the_periodic_one_of_the_doubled_loop() {
    // Knots at uneven times over one period, their values continued by
    // y(t + T) = -y(t): the periodic spline of period 2T through both halves
    // must be the antiperiodic spline (the same C2 conditions).
    for count in [2, 3, 6] {
        let period = 2.5;
        let times: Vec<f64> = (0..count)
            .map(|i| 0.1 + period * (f64::from(i) + 0.3 * f64::from(i % 2)) / f64::from(count))
            .collect();
        let values: Vec<Vector4<f64>> = times
            .iter()
            .map(|&t| Vector4::new(t.cos(), (0.5 * t).sin(), 1.0 + t * t, -t))
            .collect();
        let spline = CubicSpline::antiperiodic(times.as_slice(), values.as_slice(), period)
            .expect("a spline");
        let doubled_times: Vec<f64> = times
            .iter()
            .copied()
            .chain(times.iter().map(|t| t + period))
            .collect();
        let doubled_values: Vec<Vector4<f64>> = values
            .iter()
            .copied()
            .chain(values.iter().map(|y| -y))
            .collect();
        let doubled = CubicSpline::periodic(
            doubled_times.as_slice(),
            doubled_values.as_slice(),
            2.0 * period,
        )
        .expect("a spline");
        for (t, y) in times.iter().zip(&values) {
            assert!((spline.value(*t) - y).amax() < 1e-13, "interpolates");
        }
        for i in 0..=300 {
            let t = times[0] - period + 3.0 * period * f64::from(i) / 300.0;
            let (value, slope, curvature) = spline.evaluate(t);
            let (v, s, c) = doubled.evaluate(t);
            assert!((value - v).amax() < 1e-12, "{count} knots, value at {t}");
            assert!((slope - s).amax() < 1e-11, "{count} knots, slope at {t}");
            assert!(
                (curvature - c).amax() < 1e-10,
                "{count} knots, curvature at {t}"
            );
        }
        // And it changes sign over a period, smoothly across the seam.
        let (start, end) = spline.range();
        let h = 1e-8;
        let (a, b) = (spline.evaluate(end - h), spline.evaluate(start + h));
        assert!((a.0 + b.0).amax() < 1e-6, "value across the seam");
        assert!((a.1 + b.1).amax() < 1e-5, "slope across the seam");
        assert!((a.2 + b.2).amax() < 1e-4, "curvature across the seam");
    }
}

#[test]
fn the_periodic_spline_interpolates_and_closes_smoothly() {
    for count in [2, 3, 5, 8] {
        let period = 2.0 * std::f64::consts::PI;
        // Uneven knots within one period.
        let times: Vec<f64> = (0..count)
            .map(|i| 0.3 + period * (f64::from(i) + 0.2 * f64::from(i % 2)) / f64::from(count))
            .collect();
        let curve = |t: f64| Vector3::new(t.cos(), t.sin(), (2.0 * t).sin() * 0.3);
        let values: Vec<Vector3<f64>> = times.iter().map(|&t| curve(t)).collect();
        let spline =
            CubicSpline::periodic(times.as_slice(), values.as_slice(), period).expect("a spline");
        for (t, y) in times.iter().zip(&values) {
            assert_near(spline.value(*t), *y, 1e-12, "interpolates");
            assert_near(spline.value(*t + period), *y, 1e-12, "repeats");
        }
        let (start, end) = spline.range();
        assert_eq!((start, end), (times[0], times[0] + period));
        let h = 1e-7;
        for &t in &times {
            let (before, after) = (t - h, t + h);
            assert_near(spline.value(before), spline.value(after), 1e-5, "C0");
            assert_near(
                spline.derivative(before),
                spline.derivative(after),
                1e-5,
                "C1",
            );
            assert_near(
                spline.second_derivative(before),
                spline.second_derivative(after),
                1e-5,
                "C2 at every knot, the wrap included",
            );
        }
        if count == 8 {
            // Eight knots follow a smooth closed curve closely.
            for i in 0..100 {
                let t = 0.3 + period * f64::from(i) / 100.0;
                assert_near(spline.value(t), curve(t), 2e-2, "close to the curve");
            }
        }
    }
    // A constant is reproduced exactly.
    let constant = vec![Vector3::new(1.0, -2.0, 3.0); 4];
    let spline =
        CubicSpline::periodic([0.0, 1.0, 1.5, 3.0], constant.as_slice(), 4.0).expect("a spline");
    assert_near(spline.value(3.7), constant[0], 1e-14, "constant");
}

#[test]
fn knots_that_make_no_spline_are_refused() {
    let y = Vector3::zeros();
    assert_eq!(
        CubicSpline::natural([0.0], [y]),
        Err(SplineError::TooFewKnots)
    );
    assert_eq!(
        CubicSpline::natural([0.0, 1.0], [y]),
        Err(SplineError::LengthMismatch {
            times: 2,
            values: 1
        })
    );
    assert_eq!(
        CubicSpline::natural([0.0, 1.0, 1.0], [y; 3]),
        Err(SplineError::NotIncreasing { index: 2 })
    );
    assert_eq!(
        CubicSpline::natural([0.0, f64::NAN], [y; 2]),
        Err(SplineError::NotFinite { index: 1 })
    );
    assert_eq!(
        CubicSpline::periodic([0.0, 1.0, 2.0], [y; 3], 2.0),
        Err(SplineError::Period)
    );
    assert_eq!(
        CubicSpline::periodic([0.0, 1.0], [y; 2], f64::INFINITY),
        Err(SplineError::Period)
    );
}
