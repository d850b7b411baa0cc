//! The solved motion, evaluated at any time with velocities.

use nalgebra::Vector3;

use super::body::Body;
use super::energy::Energies;
use super::grid::Grid;
use super::newton::Convergence;
use super::pose::Pose;
use super::problem::Key;

/// The motion at one time.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Sample {
    pub time: f64,
    pub pose: Pose,
    /// The velocity of the body frame's origin (the point the translation moves).
    pub velocity: Vector3<f64>,
    /// The angular velocity in the fixed frame.
    pub angular_velocity: Vector3<f64>,
}

/// A solved motion: node poses on the grid, energies and the run's report.
#[derive(Clone, Debug)]
pub struct Solution {
    pub body: Body,
    pub keys: Vec<Key>,
    pub grid: Grid,
    /// One pose per node (one period, no repeated first node, when closed).
    pub nodes: Vec<Pose>,
    pub energies: Energies,
    /// RMS feature-point distance of the motion from each key.
    pub key_deviations: Vec<f64>,
    pub convergence: Convergence,
}

impl Solution {
    /// The motion at time `t` (clamped into [`Solution::range`]).
    pub fn sample(&self, t: f64) -> Sample {
        let _ = t;
        todo!()
    }

    /// The time span: `[t_first, t_last]`, or one period for a closed motion.
    pub fn range(&self) -> (f64, f64) {
        self.grid.range()
    }
}
