//! Global adaptive timestep: the minimum over particles of the Courant condition with the
//! signal velocity (Monaghan 1997 eq. 4.12: `dt = C h / v_sig`), the acceleration criterion
//! `dt = C_a sqrt(h/|a|)`, and, for an evolved energy, `dt = C_u u / |du/dt|` where u falls.

use crate::Particles;
use rayon::prelude::*;

#[derive(Clone, Copy, Debug, PartialEq)]
pub struct TimestepParams {
    pub courant: f64,
    pub acceleration: f64,
    pub energy: f64,
    pub dt_max: f64,
    /// A step shorter than this stops the run with an error (h or timestep collapse).
    pub dt_min: f64,
    /// Individual time steps: each particle steps by `dt_cycle / 2^k` for the smallest k in
    /// `0..=bins` that its criteria allow (power-of-two bins, [`super::blocks`]). 0: one
    /// global step for all.
    pub bins: u32,
}

impl Default for TimestepParams {
    fn default() -> Self {
        TimestepParams {
            courant: 0.3,
            acceleration: 0.25,
            energy: 0.3,
            dt_max: f64::INFINITY,
            dt_min: 1e-12,
            bins: 0,
        }
    }
}

/// The step particle `i` allows by its own criteria (0 if they give NaN).
#[inline]
pub fn particle_timestep(p: &Particles, i: usize, params: &TimestepParams, evolve_u: bool) -> f64 {
    let h = p.h[i];
    let mut dt = params.courant * h / p.v_sig[i];
    let a = p.acc[i];
    let amag = (a[0] * a[0] + a[1] * a[1] + a[2] * a[2]).sqrt();
    if amag > 0.0 {
        dt = dt.min(params.acceleration * (h / amag).sqrt());
    }
    if evolve_u && p.du_dt[i] < 0.0 {
        dt = dt.min(params.energy * p.u[i] / -p.du_dt[i]);
    }
    if dt.is_nan() {
        0.0
    } else {
        dt
    }
}

/// The smallest allowed step and the particle that sets it.
pub fn global_timestep(p: &Particles, params: &TimestepParams, evolve_u: bool) -> (f64, usize) {
    let (dt, i) = (0..p.len())
        .into_par_iter()
        .map(|i| (particle_timestep(p, i, params, evolve_u), i))
        .reduce(
            || (f64::INFINITY, usize::MAX),
            |a, b| {
                if b.0 < a.0 || (b.0 == a.0 && b.1 < a.1) {
                    b
                } else {
                    a
                }
            },
        );
    (dt.min(params.dt_max), if i == usize::MAX { 0 } else { i })
}
