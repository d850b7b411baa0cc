//! The time grid: node times, which node each key sits on, periodic wrap.

use super::problem::{Problem, Twist};

/// Node times `tau_0 < ... < tau_{n-1}`; every anchor key's time
/// ([`Problem::is_anchor`]) is a node, and other keys fall between nodes. A
/// closed grid wraps: node `n - 1` is followed by node 0 one period later.
#[derive(Clone, Debug)]
pub struct Grid {
    pub times: Vec<f64>,
    /// `steps[k] = tau_{k+1} - tau_k` (to rounding: equal within an interval);
    /// for a closed grid the last step closes the loop.
    pub steps: Vec<f64>,
    /// For each key, the node at its time, or the last node before it.
    pub key_nodes: Vec<usize>,
    /// For each key, how far into the step after its node it falls, in
    /// `[0, 1)`: exactly 0 for a key on its node (every anchor key).
    pub key_fractions: Vec<f64>,
    /// The nodes of keys with a twist, ascending: E2's second difference
    /// there is replaced by one-sided end rows ([`Grid::second_difference_weight`]).
    pub twist_nodes: Vec<usize>,
    /// The nodes of keys with a prescribed acceleration too, ascending: E3's
    /// third differences across them are replaced by end rows
    /// ([`Grid::third_difference_weight`]).
    pub state_nodes: Vec<usize>,
    pub closed: bool,
}

impl Grid {
    pub fn new(problem: &Problem) -> Grid {
        let closed = problem.is_closed();
        let anchors = problem.anchors();
        let mut times = Vec::with_capacity(problem.count_nodes());
        let mut anchor_nodes = Vec::with_capacity(anchors.len() + 1);
        let t0 = problem.keys[0].time;
        // Every step of an interval gets the very same length, so that the
        // energies' difference quotients see exactly equal steps (energy.rs).
        let mut steps = Vec::with_capacity(times.capacity());
        let mut start = t0;
        for (length, count) in problem.intervals().zip(problem.interval_steps()) {
            anchor_nodes.push(times.len());
            let step = length / count as f64;
            for j in 0..count {
                times.push(start + step * j as f64);
                steps.push(step);
            }
            start += length;
        }
        if closed {
            // The seam interval was the last one; its start is the last anchor.
        } else {
            anchor_nodes.push(times.len());
            times.push(problem.keys[problem.keys.len() - 1].time);
        }
        anchor_nodes.truncate(anchors.len());
        // Use the anchors' own times at their nodes, free of accumulated rounding.
        for (&i, &node) in anchors.iter().zip(&anchor_nodes) {
            times[node] = problem.keys[i].time;
        }
        // Every other key on the node before it (the first key is an
        // anchor, so there is one; times ascend, so the node only advances).
        let mut key_nodes = Vec::with_capacity(problem.keys.len());
        let mut key_fractions = Vec::with_capacity(problem.keys.len());
        let mut anchored = anchors.iter().zip(&anchor_nodes).peekable();
        let mut node = 0;
        for (i, key) in problem.keys.iter().enumerate() {
            if let Some((_, &at)) = anchored.next_if(|(a, _)| **a == i) {
                node = at;
                key_nodes.push(node);
                key_fractions.push(0.0);
                continue;
            }
            while node + 1 < times.len() && times[node + 1] <= key.time {
                node += 1;
            }
            let fraction = (key.time - times[node]) / steps[node];
            key_nodes.push(node);
            // (Rounding of a node time just below the key's cannot reach 1.)
            key_fractions.push(fraction.clamp(0.0, 1.0 - f64::EPSILON / 2.0));
        }
        let nodes_where = |has: fn(&Twist) -> bool| -> Vec<usize> {
            problem
                .keys
                .iter()
                .zip(&key_nodes)
                .filter(|(key, _)| key.twist.as_ref().is_some_and(has))
                .map(|(_, &node)| node)
                .collect()
        };
        let twist_nodes = nodes_where(|_| true);
        let state_nodes = nodes_where(|twist| twist.acceleration.is_some());
        Grid {
            times,
            steps,
            key_nodes,
            key_fractions,
            twist_nodes,
            state_nodes,
            closed,
        }
    }

    /// The nodes key `i`'s fit evaluates the motion at, with their
    /// weights: `X(t_i) = (1 - a) X_k + a X_{k+1}` for the key at fraction
    /// `a` of the step after node `k`, the chord between the neighboring
    /// nodes (within `h^2 |X''| / 8` of the samples' spline). A key on its
    /// node has the node alone.
    pub fn key_stencil(&self, i: usize) -> (usize, Option<(usize, f64)>) {
        let k = self.key_nodes[i];
        let a = self.key_fractions[i];
        if a == 0.0 {
            return (k, None);
        }
        let next = self
            .neighbor(k, 1)
            .expect("a key between nodes has a node after it");
        (k, Some((next, a)))
    }

    pub fn len(&self) -> usize {
        self.times.len()
    }

    pub fn is_empty(&self) -> bool {
        self.times.is_empty()
    }

    /// The time span the motion covers: `[t_first, t_last]`, or one period.
    pub fn range(&self) -> (f64, f64) {
        let n = self.len();
        let end = if self.closed {
            self.times[n - 1] + self.steps[n - 1]
        } else {
            self.times[n - 1]
        };
        (self.times[0], end)
    }

    /// The step before node `k` (wrapping when closed); `None` at an open start.
    pub fn step_before(&self, k: usize) -> Option<f64> {
        if k > 0 {
            Some(self.steps[k - 1])
        } else if self.closed {
            Some(self.steps[self.len() - 1])
        } else {
            None
        }
    }

    /// The step after node `k`; `None` at an open end.
    pub fn step_after(&self, k: usize) -> Option<f64> {
        self.steps.get(k).copied()
    }

    /// The length of time node `k` stands for: `c_k = (h_{k-1} + h_k) / 2`,
    /// or half a step at an open end.
    pub fn dual_length(&self, k: usize) -> f64 {
        0.5 * (self.step_before(k).unwrap_or(0.0) + self.step_after(k).unwrap_or(0.0))
    }

    /// The weight `w_k` of node `k`'s second difference in
    /// `E2 = sum_k w_k |D_k|^2`; `None` where there is none (the ends of an
    /// open grid). It is `c_k`, except that an open grid's first and last
    /// rows also take the end half-cells: `w_1 = c_1 + h_0 / 2` and
    /// `w_{N-1} = c_{N-1} + h_{N-1} / 2`, the quadrature of `D_0 = D_1`
    /// and `D_N = D_{N-1}`. Without them the sum leaves out the two end
    /// half-cells, where the rotations' second derivative need not vanish
    /// (seed, Theorem 2: the natural end condition only makes it normal to
    /// M^6), and open E2 motions refine at first order only.
    ///
    /// At a key with a twist the motion is split in two, each side ending
    /// there with a prescribed velocity: the row there has weight 0, and an
    /// open grid's end row keeps `w = c` where its end has a twist. The
    /// half-cells next to a twist are the clamped end rows of
    /// `terms/clamp.rs`.
    pub fn second_difference_weight(&self, k: usize) -> Option<f64> {
        let before = self.step_before(k)?;
        let after = self.step_after(k)?;
        if self.has_twist(k) {
            // Split there: each side ends in its own clamped end row.
            return Some(0.0);
        }
        let mut weight = 0.5 * (before + after);
        if !self.closed {
            // (A clamped end's half-cell is its own end row instead.)
            if k == 1 && !self.has_twist(0) {
                weight += 0.5 * before;
            }
            if k + 2 == self.len() && !self.has_twist(k + 1) {
                weight += 0.5 * after;
            }
        }
        Some(weight)
    }

    /// The weight `v_k` of step `k`'s third difference in
    /// `E3 = sum_k v_k |T_k|^2` (`T_k = (D_{k+1} - D_k) / e_k` on nodes
    /// `k - 1 .. k + 2`, [`crate::motion::energy`]); `None` where there is
    /// none (the first and last steps of an open grid).
    ///
    /// It is `e_k = (h_{k-1} + h_k + h_{k+1}) / 3`, a third of the row's
    /// span, so that `E3 = sum_k |D_{k+1} - D_k|^2 / e_k` as
    /// `E2 = sum_k c_k |D_k|^2` and `E1 = sum_k |X_{k+1} - X_k|^2 / h_k`.
    /// Where the steps change (at a key between intervals of different
    /// lengths) that is what keeps the discrete motion second order: the
    /// discrete Euler-Lagrange equations of the rows around the key, solved
    /// on the two sides' quintics, match the minimizer's C4 junction to
    /// `O(h^2)` only when `sum e_k^2 / v_k = 2 (h_before + h_after)` over
    /// the four rows through the key, and otherwise leave an `O(h)` jump in
    /// the second derivative (a symbolic expansion of those equations; the
    /// simpler `v_k = h_k` fails it, measured: node errors against the
    /// natural quintic spline fall to first order at 64 steps and beyond).
    ///
    /// An open grid's first and last rows also take the end steps' share,
    /// `(2 h_0 + h_1) / 3` and `(h_{N-2} + 2 h_{N-1}) / 3`, so that the
    /// weights add up to the span (E3 of a cubic is exact; on even steps
    /// the end rows weigh `2 h`, the quadrature of `T_0 = T_1`).
    ///
    /// At a key with a prescribed state (velocity and acceleration) the
    /// motion is split in two, each side ending there in that state: the
    /// two rows whose stencil crosses the key have weight 0, and their cells
    /// are the E3 end rows of `terms/clamp.rs`. A key with a velocity alone
    /// splits nothing (the minimizer stays C3 there); its velocity is a row
    /// of its own in `terms/clamp.rs`.
    pub fn third_difference_weight(&self, k: usize) -> Option<f64> {
        let before = self.step_before(k)?;
        let next = self.neighbor(k, 1)?;
        let after = self.step_after(next)?;
        let here = self.steps[k];
        if self.has_state(k) || self.has_state(next) {
            return Some(0.0);
        }
        // Written as `h_k` plus what uneven steps add, so that even steps
        // give `h` (and the end rows `2 h`) to the bit.
        let mut weight = here + ((before - here) + (after - here)) / 3.0;
        if !self.closed {
            if k == 1 && !self.has_state(0) {
                weight += before + (here - before) / 3.0;
            }
            if k + 3 == self.len() && !self.has_state(k + 2) {
                weight += after + (here - after) / 3.0;
            }
        }
        Some(weight)
    }

    /// Whether node `k` is a key with a twist.
    pub fn has_twist(&self, k: usize) -> bool {
        self.twist_nodes.binary_search(&k).is_ok()
    }

    /// Whether node `k` is a key with a prescribed acceleration too.
    pub fn has_state(&self, k: usize) -> bool {
        self.state_nodes.binary_search(&k).is_ok()
    }

    /// Neighbor index `k + offset`, wrapping when closed; `None` off an open end.
    pub fn neighbor(&self, k: usize, offset: isize) -> Option<usize> {
        let n = self.len() as isize;
        let j = k as isize + offset;
        if self.closed {
            Some(j.rem_euclid(n) as usize)
        } else if (0..n).contains(&j) {
            Some(j as usize)
        } else {
            None
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::motion::EnergyWeights;
    use crate::motion::testing::{random_problem, with_keys_between_nodes};

    #[test]
    fn keys_between_nodes_sit_on_the_step_that_holds_their_time() {
        for (seed, closed) in [(1, false), (2, true), (3, false), (4, true)] {
            let problem = with_keys_between_nodes(
                random_problem(seed, closed, EnergyWeights::default()),
                seed + 10,
            );
            let grid = Grid::new(&problem);
            let (_, end) = grid.range();
            for (i, key) in problem.keys.iter().enumerate() {
                let (k, a) = (grid.key_nodes[i], grid.key_fractions[i]);
                let next = if k + 1 < grid.len() {
                    grid.times[k + 1]
                } else {
                    end
                };
                // (An open grid's last key is its last node, with no step after.)
                let on_last = !closed && k + 1 == grid.len() && key.time == grid.times[k];
                assert!(
                    grid.times[k] <= key.time && (key.time < next || on_last),
                    "key {i}"
                );
                if !on_last {
                    let expected = (key.time - grid.times[k]) / grid.steps[k];
                    assert!((a - expected).abs() < 1e-12 && (0.0..1.0).contains(&a));
                }
                if problem.is_anchor(i) {
                    assert_eq!((grid.times[k], a), (key.time, 0.0), "an anchor is a node");
                }
            }
            // The grid is the step's alone: anchors are the interpolated keys
            // and the span's ends.
            let anchors = problem.anchors();
            assert!(anchors.len() < problem.keys.len());
            assert!(anchors.iter().all(|&i| {
                problem.keys[i].weight.is_none() || i == 0 || i + 1 == problem.keys.len()
            }));
        }
    }
}
