//! Internal units: the solver works on the problem rescaled so that the
//! body's mass and radius of gyration, the mean key interval and the
//! smoothness weight are all of order one, and reports in the job's units.
//!
//! Why: the discrete problem is equivariant under changes of the units of
//! mass, length and time, but floating point is not. Hessian entries of
//! order `m L^2 / h^3` square inside a factorization, so a job in
//! nanoseconds or across centuries under- or overflows there, and every
//! threshold of the iteration would otherwise have to be made scale-free one
//! by one. Every factor is a power of two, so the scaling is exact in both
//! directions (barring subnormals): the internal grid is the job's grid
//! times `2^-p` to the last bit, and the same job in other units differs
//! internally by at most a factor of `sqrt 2` in each unit.

use super::energy::Energies;
use super::newton::Progress;
use super::pose::Pose;
use super::problem::{
    Acceleration, Closure, Discretization, EnergyWeights, Key, Loss, Problem, Twist,
};
use super::report::{Convergence, HistoryEntry};

/// Binary exponents of the internal units, in the job's units: a time of
/// `2^time`, a length of `2^length`, a mass of `4^half_mass`, and the
/// objective's unit `2^objective`.
#[derive(Clone, Copy, Debug, PartialEq)]
pub(super) struct Units {
    time: i32,
    length: i32,
    /// Half the mass exponent: `sqrt(mass)` is a power of two too, so the
    /// gradient norm (per square root of inertia) converts exactly.
    half_mass: i32,
    /// The smoothness weight's exponent: the largest of `e2`, `e1 T^2` and
    /// `e3 / T^2`.
    weight: i32,
}

/// The binary exponent nearest to `x > 0` (in the log sense).
fn exponent(x: f64) -> i32 {
    nearest(x.log2())
}

/// The integer nearest to a binary logarithm, kept where every power of two
/// is a normal number (the inputs are finite and positive by Problem::check).
fn nearest(log2: f64) -> i32 {
    log2.round().clamp(-1000.0, 1000.0) as i32
}

/// `x 2^e` for any `e` a product of the exponents here can reach: applied in
/// steps, so that no factor itself overflows or underflows.
pub(super) fn ldexp(x: f64, e: i32) -> f64 {
    let mut x = x;
    let mut e = e;
    while e != 0 {
        let step = e.clamp(-1000, 1000);
        x *= 2f64.powi(step);
        e -= step;
    }
    x
}

impl Units {
    pub(super) fn of(problem: &Problem) -> Units {
        let intervals: Vec<f64> = problem.intervals().collect();
        let mean = intervals.iter().sum::<f64>() / intervals.len() as f64;
        let time = exponent(mean);
        let body = &problem.body;
        let half_mass = exponent(body.mass()) / 2;
        let gyration = (body.second_moment().trace() / body.mass()).sqrt();
        let length = exponent(gyration);
        let EnergyWeights { e3, e2, e1 } = problem.energy;
        // The largest of the smoothness weights in internal time: e2, e1 T^2
        // (a tension job in long time units is nearly all E1), or e3 / T^2.
        let tension = (e1 > 0.0).then(|| e1.log2() + 2.0 * time as f64);
        let jerk = (e3 > 0.0).then(|| e3.log2() - 2.0 * time as f64);
        let weight = [(e2 > 0.0).then(|| e2.log2()), tension, jerk]
            .into_iter()
            .flatten()
            .map(nearest)
            .max()
            .unwrap_or(0);
        Units {
            time,
            length,
            half_mass,
            weight,
        }
    }

    /// The objective's unit in the job's units: `sigma M L^2 / T^3`.
    fn objective(&self) -> i32 {
        self.weight + 2 * self.half_mass + 2 * self.length - 3 * self.time
    }

    /// The problem in internal units; `None` if a number leaves double
    /// precision on the way (translations far beyond the body's size).
    pub(super) fn internal(&self, problem: &Problem) -> Option<Problem> {
        let t = |x: f64| ldexp(x, -self.time);
        let l = |x: f64| ldexp(x, -self.length);
        let body = problem
            .body
            .scaled(ldexp(1.0, -self.length), ldexp(1.0, -2 * self.half_mass));
        // e2' = e2 / sigma, e1' = e1 T^2 / sigma, e3' = e3 / (T^2 sigma),
        // rho' = rho T^3 / sigma.
        let energy = EnergyWeights {
            e3: ldexp(problem.energy.e3, -2 * self.time - self.weight),
            e2: ldexp(problem.energy.e2, -self.weight),
            e1: ldexp(problem.energy.e1, 2 * self.time - self.weight),
        };
        let keys: Vec<Key> = problem
            .keys
            .iter()
            .map(|key| Key {
                time: t(key.time),
                pose: Pose::new(key.pose.rotation, key.pose.translation.map(l)),
                weight: key
                    .weight
                    .map(|rho| ldexp(rho, 3 * self.time - self.weight)),
                // A velocity is a length per time, an angular one per time.
                twist: key.twist.map(|twist| Twist {
                    velocity: twist.velocity.map(|c| ldexp(c, self.time - self.length)),
                    angular_velocity: twist.angular_velocity.map(|c| ldexp(c, self.time)),
                    // An acceleration per time squared.
                    acceleration: twist.acceleration.map(|a| Acceleration {
                        linear: a.linear.map(|c| ldexp(c, 2 * self.time - self.length)),
                        angular: a.angular.map(|c| ldexp(c, 2 * self.time)),
                    }),
                }),
            })
            .collect();
        let finite = keys.iter().all(|k| {
            k.time.is_finite()
                && k.pose.translation.iter().all(|c| c.is_finite())
                && k.twist.is_none_or(|t| {
                    let a = t
                        .acceleration
                        .iter()
                        .flat_map(|a| a.linear.iter().chain(&a.angular));
                    t.velocity
                        .iter()
                        .chain(&t.angular_velocity)
                        .chain(a)
                        .all(|c| c.is_finite())
                })
                && k.weight.is_none_or(|w| w.is_finite() && w > 0.0)
        });
        let closure = match problem.closure {
            Closure::Open => Closure::Open,
            Closure::Closed { period } => Closure::Closed { period: t(period) },
        };
        let discretization = match problem.discretization {
            Discretization::MaxStep(h) => Discretization::MaxStep(t(h)),
            steps => steps,
        };
        finite.then_some(Problem {
            body,
            keys,
            energy,
            closure,
            discretization,
            max_nodes: problem.max_nodes,
            // The loss is applied outside the grid solves, in the job's
            // units (`robust.rs`): each grid solves a weighted least squares.
            loss: Loss::LeastSquares,
            obstacles: problem.obstacles.scaled(ldexp(1.0, -self.length)),
            refinement: problem.refinement.clone(),
        })
    }

    /// A node pose back in the job's units.
    pub(super) fn pose(&self, pose: &Pose) -> Pose {
        Pose::new(
            pose.rotation,
            pose.translation.map(|c| ldexp(c, self.length)),
        )
    }

    pub(super) fn length(&self, x: f64) -> f64 {
        ldexp(x, self.length)
    }

    pub(super) fn energies(&self, e: &Energies) -> Energies {
        // E1 ~ M L^2 / T, E2 ~ M L^2 / T^3; the fit and the objective are in
        // the objective's unit.
        let mass_length = 2 * self.half_mass + 2 * self.length;
        let e1 = |x: f64| ldexp(x, mass_length - self.time);
        let e2 = |x: f64| ldexp(x, mass_length - 3 * self.time);
        // E3 ~ M L^2 / T^5.
        let e3 = |x: f64| ldexp(x, mass_length - 5 * self.time);
        Energies {
            objective: ldexp(e.objective, self.objective()),
            e1: e1(e.e1),
            e2: e2(e.e2),
            e2_barycentric: e2(e.e2_barycentric),
            e2_rotational: e2(e.e2_rotational),
            e3: e3(e.e3),
            e3_barycentric: e3(e.e3_barycentric),
            e3_rotational: e3(e.e3_rotational),
            fit: ldexp(e.fit, self.objective()),
        }
    }

    /// A clearance constraint's multiplier: objective per length.
    pub(super) fn multiplier(&self, x: f64) -> f64 {
        ldexp(x, self.objective() - self.length)
    }

    /// The objective's value.
    pub(super) fn objective_value(&self, x: f64) -> f64 {
        ldexp(x, self.objective())
    }

    /// The gradient norm `sqrt(g^T I^-1 g)`: objective per square root of
    /// inertia (`sqrt(M) L`).
    pub(super) fn gradient_norm(&self, x: f64) -> f64 {
        ldexp(x, self.objective() - self.half_mass - self.length)
    }

    pub(super) fn progress(&self, p: &Progress) -> Progress {
        Progress {
            objective: p.objective.map(|o| self.objective_value(o)),
            gradient_norm: p.gradient_norm.map(|g| self.gradient_norm(g)),
            ..*p
        }
    }

    pub(super) fn convergence(&self, c: Convergence) -> Convergence {
        Convergence {
            gradient_norm: self.gradient_norm(c.gradient_norm),
            // A moment (objective per radian) per unit time.
            max_imbalance: ldexp(c.max_imbalance, self.objective() - self.time),
            history: c
                .history
                .iter()
                .map(|h| HistoryEntry {
                    objective: self.objective_value(h.objective),
                    gradient_norm: self.gradient_norm(h.gradient_norm),
                    ..*h
                })
                .collect(),
            ..c
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::motion::testing::random_problem;

    #[test]
    fn ldexp_reaches_past_the_range_of_one_factor() {
        assert_eq!(ldexp(3.0, 2), 12.0);
        assert_eq!(ldexp(ldexp(1e-300, 1500), -1500), 1e-300);
        assert_eq!(
            ldexp(1e300, -2000),
            1e300 * 2f64.powi(-1000) * 2f64.powi(-1000)
        );
    }

    #[test]
    fn internal_grid_is_the_jobs_grid_scaled_exactly() {
        for (seed, closed) in [(1, false), (2, true)] {
            let mut problem = random_problem(
                seed,
                closed,
                EnergyWeights {
                    e3: 0.0,
                    e2: 1.0,
                    e1: 0.3,
                },
            );
            problem.discretization = Discretization::MaxStep(0.037);
            for key in &mut problem.keys {
                key.time *= 1e-7;
            }
            if let Closure::Closed { period } = problem.closure {
                problem.closure = Closure::Closed {
                    period: period * 1e-7,
                };
            }
            problem.discretization = Discretization::MaxStep(0.037e-7);
            let units = Units::of(&problem);
            let internal = units.internal(&problem).unwrap();
            let user = super::super::grid::Grid::new(&problem);
            let grid = super::super::grid::Grid::new(&internal);
            assert_eq!(user.len(), grid.len());
            for (a, b) in user.times.iter().zip(&grid.times) {
                assert_eq!(*a, ldexp(*b, units.time));
            }
            for (a, b) in user.steps.iter().zip(&grid.steps) {
                assert_eq!(*a, ldexp(*b, units.time));
            }
            // The internal mean interval is within a factor sqrt 2 of one.
            let mean: f64 = internal.intervals().sum::<f64>() / internal.intervals().count() as f64;
            assert!((0.7..1.42).contains(&mean), "{mean}");
        }
    }
}
