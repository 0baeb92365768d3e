//! The sinks' time step: the shortest of
//!
//! * encounters, `dt = C_enc min_{a<b} sqrt(r_ab^3 / (G (M_a + M_b)))`: `C_enc / Omega` for
//!   a circular binary and, for an eccentric one, `C_enc` times the dynamical time at the
//!   current separation, so that periastron passages get as many steps per radian of
//!   orbit as the rest (PHANTOM's sink-sink criterion `dtfacphi sqrt(|phi|)/|a|` equals
//!   this for an isolated pair; its leapfrog factor is 0.05);
//! * the acceleration with the softening as the length, `dt = C_a sqrt(eps / |a|)`, as for
//!   collisionless particles in `Simulation::next_timestep` (GADGET-2 eq. 34 form), with
//!   the sink-gas softening: it resolves a sink's passage through softened gas. Skipped for
//!   `eps = 0`, where it would give 0.
//!
//! The criterion depends on the state, so a step chosen at its start alone is not
//! time-symmetric and the leapfrog loses its bounded energy error: for an e = 0.5 binary at
//! `C_enc = 0.05` (~130 steps per orbit) the energy error grows linearly, ~5e-5 per period,
//! to 6e-3 after 100 periods (tests/sinks.rs). Taking the mean of the criterion at the start
//! and at the end of a trial step, twice (Hut, Makino & McMillan 1995, ApJ 443, L93), keeps
//! it bounded at 1.1e-3 for the same cost in forces per accepted step plus the trials
//! (cheap for sinks alone). With the power-of-two bins of individual time steps the sinks
//! take the finest bin in use (`crate::integrate::blocks`), so their step changes with the
//! gas's too and is not symmetrised: a binary's energy error there is not bounded.

use super::Sinks;

/// The constants of the sinks' step criteria.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct SinkTimestepParams {
    /// `C_enc` of the encounter criterion.
    pub encounter: f64,
    /// `C_a` of the acceleration criterion (the gas's `TimestepParams::acceleration`).
    pub acceleration: f64,
}

impl Default for SinkTimestepParams {
    fn default() -> Self {
        SinkTimestepParams {
            encounter: 0.05,
            acceleration: 0.25,
        }
    }
}

/// The step of the encounter criterion alone (infinite for fewer than two massive sinks,
/// NaN if a separation or mass is).
pub fn encounter_timestep(s: &Sinks, c_enc: f64, g: f64) -> f64 {
    let mut t2_min = f64::INFINITY;
    for a in 0..s.len() {
        for b in a + 1..s.len() {
            let d = super::sub(s.pos[a], s.pos[b]);
            let r2 = super::dot(d, d);
            let gm = g * (s.mass[a] + s.mass[b]);
            if gm > 0.0 {
                let t2 = r2 * r2.sqrt() / gm;
                // f64::min would drop a NaN: pass it on instead.
                if t2.is_nan() {
                    return f64::NAN;
                }
                t2_min = t2_min.min(t2);
            }
        }
    }
    c_enc * t2_min.sqrt()
}

/// The sinks' step: the shorter of the encounter and the acceleration criteria, with `eps`
/// the sink-gas softening ([`super::SinkParams::softening`]). Infinite when nothing limits
/// it (one sink, no force, or `eps = 0` and no pair); 0 if a value is NaN, so that the
/// caller's `dt_min` check stops the run.
pub fn sink_timestep(s: &Sinks, params: &SinkTimestepParams, eps: f64, g: f64) -> f64 {
    let enc = encounter_timestep(s, params.encounter, g);
    let acc = acceleration_timestep(s, params.acceleration, eps);
    // f64::min would drop a NaN: a NaN sink gives 0, which stops the run.
    if enc.is_nan() || acc.is_nan() {
        0.0
    } else {
        enc.min(acc)
    }
}

/// The acceleration criterion alone, `C_a sqrt(eps / |a|)` (infinite for `eps = 0` or no
/// force; NaN if an acceleration is).
pub fn acceleration_timestep(s: &Sinks, c_a: f64, eps: f64) -> f64 {
    let mut dt = f64::INFINITY;
    if eps > 0.0 {
        for a in &s.acc {
            let amag = super::dot(*a, *a).sqrt();
            if amag.is_nan() {
                return f64::NAN;
            }
            if amag > 0.0 {
                dt = dt.min(c_a * (eps / amag).sqrt());
            }
        }
    }
    dt
}

/// [`encounter_timestep`] at the middle of the step it gives, the sinks' positions
/// predicted there (`x + v dt/2 + a dt^2/8`) and the step taken again, twice: a step that
/// depends on the middle of the interval, not on its start, is close to time-symmetric,
/// so the leapfrog's energy error stays bounded instead of drifting (the start-of-step
/// choice drifts by ~5e-5 per orbit of an e = 0.5 binary at C_enc = 0.05). Costs two more
/// pair sweeps of the sinks, no force.
pub fn encounter_timestep_midpoint(s: &Sinks, c_enc: f64, g: f64) -> f64 {
    let mut dt = encounter_timestep(s, c_enc, g);
    let mut mid = s.clone();
    for _ in 0..2 {
        if !dt.is_finite() {
            break;
        }
        for i in 0..s.len() {
            for k in 0..3 {
                mid.pos[i][k] =
                    s.pos[i][k] + 0.5 * dt * s.vel[i][k] + 0.125 * dt * dt * s.acc[i][k];
            }
        }
        dt = encounter_timestep(&mid, c_enc, g);
    }
    dt
}

/// The gas particles' encounters with sinks, `dt = C_enc min_{a, s} sqrt(r^3 / (G (M_s +
/// m_a)))` with `r` at least `r_min`: gas falling onto a sink gets as many steps per
/// dynamical time at its distance as a sink pair does (PHANTOM limits gas near sinks the
/// same way). Gas closer than `r_min` (the unconditional accretion radius) is accreted at
/// the next step's start, so it need not set this one. `O(N_gas N_sinks)`, in parallel; a
/// minimum, so the same for any thread count.
pub fn gas_encounter_timestep(
    gas_pos: &[[f64; 3]],
    gas_mass: &[f64],
    s: &Sinks,
    c_enc: f64,
    r_min: f64,
    g: f64,
) -> f64 {
    use rayon::prelude::*;
    if s.is_empty() {
        return f64::INFINITY;
    }
    let r2_min = r_min * r_min;
    let t2 = (0..gas_pos.len())
        .into_par_iter()
        .with_min_len(1024)
        .map(|i| encounter_t2(gas_pos[i], gas_mass[i], s, r2_min, g))
        .reduce(|| f64::INFINITY, f64::min);
    c_enc * t2.sqrt()
}

/// One gas particle's step of [`gas_encounter_timestep`] (individual time steps: each
/// particle near a sink takes its own).
pub fn gas_encounter_timestep_of(
    x: [f64; 3],
    m: f64,
    s: &Sinks,
    c_enc: f64,
    r_min: f64,
    g: f64,
) -> f64 {
    c_enc * encounter_t2(x, m, s, r_min * r_min, g).sqrt()
}

/// `min_s r^3 / (G (M_s + m))`, `r^2` at least `r2_min`.
#[inline]
fn encounter_t2(x: [f64; 3], m: f64, s: &Sinks, r2_min: f64, g: f64) -> f64 {
    let mut t2 = f64::INFINITY;
    for k in 0..s.len() {
        let d = super::sub(x, s.pos[k]);
        let r2 = super::dot(d, d).max(r2_min);
        t2 = t2.min(r2 * r2.sqrt() / (g * (s.mass[k] + m)));
    }
    t2
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A pair 4 apart, G (M_a + M_b) = 1: sqrt(64) = 8 exactly, times C_enc. With |a| = 4
    /// and eps = 1: C_a sqrt(1/4) = C_a / 2 wins when smaller.
    #[test]
    fn criteria_values() {
        let mut s = Sinks::with_len(2);
        s.pos = vec![[0.0; 3], [4.0, 0.0, 0.0]];
        s.mass = vec![0.25, 0.75];
        let p = SinkTimestepParams {
            encounter: 0.1,
            acceleration: 0.2,
        };
        assert_eq!(encounter_timestep(&s, 0.1, 1.0), 0.8);
        assert_eq!(sink_timestep(&s, &p, 0.0, 1.0), 0.8);
        s.acc[1] = [0.0, 4.0, 0.0];
        assert_eq!(sink_timestep(&s, &p, 1.0, 1.0), 0.1);
        assert_eq!(sink_timestep(&s, &p, 0.0, 1.0), 0.8);
        // One sink and no force: nothing limits the step.
        let one = Sinks::with_len(1);
        assert_eq!(sink_timestep(&one, &p, 1.0, 1.0), f64::INFINITY);
        s.pos[1][0] = f64::NAN;
        assert_eq!(sink_timestep(&s, &p, 0.0, 1.0), 0.0);
    }
}
