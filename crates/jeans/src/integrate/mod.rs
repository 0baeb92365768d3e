//! Time integration: the kick–drift–kick leapfrog of the global scheme ([`global`]) and of
//! individual time steps in power-of-two bins ([`blocks`]), and the timestep criteria.

pub mod blocks;
pub mod global;
pub mod timestep;

/// `x + s r` per component: a kick (`v + dt/2 a`) or a drift (`x + dt v`).
#[inline(always)]
pub(crate) fn advance(x: [f64; 3], r: [f64; 3], s: f64) -> [f64; 3] {
    [x[0] + s * r[0], x[1] + s * r[1], x[2] + s * r[2]]
}

/// Keeps the leapfrog from driving `u` negative in strong expansion: at most a tenfold drop
/// per half step (then the energy timestep criterion takes over).
#[inline]
pub(crate) fn positive_energy(before: f64, after: f64) -> f64 {
    after.max(0.1 * before)
}
