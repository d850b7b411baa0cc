//! The discrete functionals E1, E2 and the fit term.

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
