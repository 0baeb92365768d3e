//! The global scheme: one kick–drift–kick leapfrog step for every particle (Springel 2005,
//! MNRAS 364, 1105, eqs. 26–28 in KDK order) with the adaptive step of
//! [`super::timestep::global_timestep`].

use super::timestep::global_timestep;
use super::{advance, positive_energy};
use crate::diagnostics::ExactSum;
use crate::forces::StepSpan;
use crate::particles::PAR_MIN_LEN;
use crate::sim::{SimError, Simulation, StepInfo};
use rayon::prelude::*;
use std::time::Instant;

/// `v` (in the order before the tree build) in tree order, `v` freed (empty stays empty).
fn in_tree_order<T: Copy + Send + Sync>(v: Vec<T>, order: &[usize]) -> Vec<T> {
    if v.is_empty() {
        return v;
    }
    order
        .par_iter()
        .with_min_len(PAR_MIN_LEN)
        .map(|&o| v[o])
        .collect()
}

impl Simulation {
    /// The next global timestep from the current forces.
    pub fn next_timestep(&self) -> (f64, usize) {
        let (mut dt, i) = global_timestep(
            &self.particles,
            &self.timestep,
            self.config.eos.evolves_internal_energy(),
        );
        if let Some(g) = self.gravity {
            // Collisionless particles: dt = C_a sqrt(eps / |a|), the acceleration criterion
            // with the softening as the length (GADGET-2 eq. 34 form).
            for a in &self.collisionless.acc {
                let amag = (a[0] * a[0] + a[1] * a[1] + a[2] * a[2]).sqrt();
                if amag > 0.0 {
                    dt = dt.min(
                        self.timestep.acceleration * (g.collisionless_softening / amag).sqrt(),
                    );
                }
            }
            if let (Some(sp), false) = (self.sink_params, self.sinks.is_empty()) {
                let p = &self.particles;
                // A non-finite sink stops the step at its end (check_finite).
                let dt_sinks =
                    self.sinks_own_timestep()
                        .min(crate::sinks::timestep::gas_encounter_timestep(
                            &p.pos,
                            &p.mass,
                            &self.sinks,
                            crate::sinks::timestep::SinkTimestepParams::default().encounter,
                            sp.f_acc * sp.r_acc,
                            g.params.g,
                        ));
                if dt_sinks < dt {
                    return (dt_sinks.min(self.timestep.dt_max), usize::MAX);
                }
            }
        }
        (dt.min(self.timestep.dt_max), i)
    }

    /// One step of the global scheme ([`Self::step`] with `bins = 0`).
    pub(crate) fn global_step(&mut self, dt_limit: f64) -> Result<StepInfo, SimError> {
        let (dt_free, limiting_id, h) = self.timestep_everywhere(self.next_timestep());
        let dt = dt_free.min(dt_limit);
        if !(dt >= self.timestep.dt_min) && dt_free < dt_limit {
            return Err(SimError::TimestepCollapse {
                dt,
                dt_min: self.timestep.dt_min,
                time: self.time,
                step: self.step,
                limiting_id,
                h,
            });
        }
        let t0 = Instant::now();
        let evolve_u = self.config.eos.evolves_internal_energy();
        let (u_start, du_start) = if evolve_u {
            (0.0, 0.0)
        } else {
            self.internal_energy_and_rate()
        };
        let p = &mut self.particles;
        let half = 0.5 * dt;
        let boundary = self.boundary;
        // Each particle's kick and drift reads and writes only its own entries, so they run
        // in parallel with the same bits for any thread count.
        let v_half: Vec<[f64; 3]> = p
            .vel
            .par_iter()
            .zip(&p.acc)
            .with_min_len(PAR_MIN_LEN)
            .map(|(v, a)| advance(*v, *a, half))
            .collect();
        p.pos
            .par_iter_mut()
            .zip(&mut p.h)
            .zip(&mut p.vel)
            .zip(&v_half)
            .zip(&p.div_v)
            .zip(&p.acc)
            .with_min_len(PAR_MIN_LEN)
            .for_each(|(((((x, h), v), vh), &div_v), a)| {
                *x = boundary.wrap(advance(*x, *vh, dt));
                // First guess of the new h from continuity, dh/dt = (h/3) div v: most
                // particles then converge at the first trial of the h-rho solve.
                *h *= (dt * div_v / 3.0).clamp(-0.7, 0.7).exp();
                // Predicted velocity at the end of the step, for the viscosity.
                *v = advance(*vh, *a, half);
            });
        // Half-step and predicted end-of-step energy, for the EOS.
        let u_half: Vec<f64> = if evolve_u {
            let uh: Vec<f64> =
                p.u.par_iter()
                    .zip(&p.du_dt)
                    .with_min_len(PAR_MIN_LEN)
                    .map(|(&u, &du)| positive_energy(u, u + half * du))
                    .collect();
            p.u.par_iter_mut()
                .zip(&uh)
                .zip(&p.du_dt)
                .with_min_len(PAR_MIN_LEN)
                .for_each(|((u, &uh), &du)| *u = positive_energy(uh, uh + half * du));
            uh
        } else {
            Vec::new()
        };
        // Sinks: the same kick and drift (Sinks::kick, Sinks::drift; no periodic box).
        self.sinks.kick(half);
        self.sinks.drift(dt);
        let c = &mut self.collisionless;
        let c_half: Vec<[f64; 3]> = c
            .vel
            .iter()
            .zip(&c.acc)
            .map(|(v, a)| advance(*v, *a, half))
            .collect();
        for (x, vh) in c.pos.iter_mut().zip(&c_half) {
            *x = advance(*x, *vh, dt);
        }
        self.timers.integrate += t0.elapsed();
        let (v_half, u_half) = match self.parts.is_some() {
            true => self.rebuild_in_parts(v_half, u_half),
            false => {
                let order = self.rebuild_tree();
                // The half-step values in tree order now, so that the permutation is not
                // held through the force stage (issue 27: peak memory).
                let v_half: Vec<[f64; 3]> = in_tree_order(v_half, &order);
                (v_half, in_tree_order(u_half, &order))
            }
        };
        if let Err(e) = self.compute_forces_active(None, StepSpan::All(dt)) {
            // A failed step leaves the half-step velocities (the predicted ones are freed).
            let p = &mut self.particles;
            if p.vel.is_empty() {
                p.vel = v_half;
            }
            return Err(e);
        }
        self.sinks.kick(half);
        let c = &mut self.collisionless;
        for ((v, vh), a) in c.vel.iter_mut().zip(&c_half).zip(&c.acc) {
            *v = advance(*vh, *a, half);
        }
        let t1 = Instant::now();
        let p = &mut self.particles;
        // The closing kick, per particle in tree order, in parallel as above (the force
        // stage freed the predicted velocities).
        p.vel = v_half
            .par_iter()
            .zip(&p.acc)
            .with_min_len(PAR_MIN_LEN)
            .map(|(vh, a)| advance(*vh, *a, half))
            .collect();
        drop(v_half);
        if evolve_u {
            p.u.par_iter_mut()
                .zip(&u_half)
                .zip(&p.du_dt)
                .with_min_len(PAR_MIN_LEN)
                .for_each(|((u, &uh), &du)| *u = positive_energy(uh, uh + half * du));
        }
        if !evolve_u {
            // The trapezoid, as the leapfrog integrates u of an adiabatic gas.
            let (u_end, du_end) = self.internal_energy_and_rate();
            self.radiated += 0.5 * dt * (du_start + du_end) - (u_end - u_start);
        }
        self.time += dt;
        self.step += 1;
        self.timers.integrate += t1.elapsed();
        self.step_done(dt)
    }

    /// `sum m u` and `sum m du/dt` of the gas (exact sums; over every rank's particles in
    /// the distributed form, collective there).
    pub(crate) fn internal_energy_and_rate(&self) -> (f64, f64) {
        let p = &self.particles;
        let mut s = [ExactSum::default(), ExactSum::default()];
        for i in 0..p.len() {
            s[0].add(p.mass[i] * p.u[i]);
            s[1].add(p.mass[i] * p.du_dt[i]);
        }
        if let Some(parts) = &self.parts {
            parts.merge_sums(&mut s);
        }
        (s[0].total(), s[1].total())
    }
}
