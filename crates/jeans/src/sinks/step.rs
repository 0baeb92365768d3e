//! The sinks' part of a [`Simulation`]: turning them on, and at each synchronised state
//! (before a step, with the forces of that time) accretion by the existing sinks, then
//! creation of new ones, with the energy they take out of the budget booked in
//! [`Simulation::accreted`].
//!
//! Booked (so that `K + U + W + radiated + external + accreted` stays conserved): the change
//! of the budget across the events, measured with the forces of this state before and fresh
//! forces after (the forces are computed again after gas leaves in any case, so that the
//! next kick has no pressure or pull from particles that are gone). It holds the kinetic
//! energy of the merged gas relative to its new centre of mass, its `sum m u`, its binding
//! energy to the sink and within itself, the change of its interaction with the rest of the
//! gas between where it was and where the sink is (not small in dense gas: the rest's
//! potential is far from linear over `r_acc`), and, with adaptive softening, the change of
//! the softened potentials of the gas that lost neighbours and so changed h (in the
//! collapse of tests/sink_runs.rs ~8e-6 per accreted particle of mass 5e-4; with a fixed
//! softening the sum of the first four terms, computed from the pairs and the potentials,
//! matched the measured change to 1e-6 per event).
//!
//! Simplifications, stated: events happen only at synchronised states, and the individual
//! time steps of `[time] bins` are refused with sinks for now.

use super::accretion::accrete;
use super::creation::create_sinks;
use super::{remove_gas, SinkParams, Sinks};
use crate::sim::{SimError, Simulation};

/// What the sinks did at one synchronised state.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct SinkEvents {
    /// Gas particles accreted by existing sinks, and their mass.
    pub accreted_particles: usize,
    pub accreted_mass: f64,
    /// Sinks created, and the gas particles they took.
    pub created: usize,
    pub creation_particles: usize,
}

impl Simulation {
    /// Turns sink particles on with `params`, starting from `sinks` (possibly empty, or
    /// those of the initial conditions), and computes the forces again with their gravity.
    /// Needs self-gravity (hence an open box) and, for now, one global time step.
    pub fn enable_sinks(&mut self, sinks: Sinks, params: SinkParams) -> Result<(), SimError> {
        let bad = |why: String| Err(SimError::InvalidConfig(why));
        if self.gravity.is_none() {
            return bad("sinks need self-gravity ([gravity] enabled = true)".into());
        }
        if self.timestep.bins > 0 {
            return bad(format!(
                "sinks with individual time steps ([time] bins = {}) are not implemented yet: use bins = 0",
                self.timestep.bins
            ));
        }
        let rho_max = self.particles.rho.iter().copied().fold(0.0, f64::max);
        params.validate(rho_max).map_err(SimError::InvalidConfig)?;
        for i in 0..sinks.len() {
            let ok = sinks.pos[i]
                .iter()
                .chain(&sinks.vel[i])
                .all(|v| v.is_finite())
                && sinks.mass[i].is_finite()
                && sinks.mass[i] > 0.0
                && sinks.r_acc[i].is_finite()
                && sinks.r_acc[i] > 0.0;
            if !ok {
                return bad(format!(
                    "initial conditions: sink {} has position {:?}, velocity {:?}, mass {}, r_acc {} (finite, mass and r_acc > 0 needed)",
                    sinks.id[i], sinks.pos[i], sinks.vel[i], sinks.mass[i], sinks.r_acc[i]
                ));
            }
        }
        self.sinks = sinks;
        self.sink_params = Some(params);
        self.compute_forces()?;
        self.check_finite()
    }

    /// Accretion by the existing sinks, then creation (module doc), at a synchronised state
    /// whose forces are current. Nothing happens without sink parameters.
    pub(crate) fn sink_events(&mut self) -> Result<SinkEvents, SimError> {
        let mut ev = SinkEvents::default();
        let (Some(sp), Some(g)) = (self.sink_params, self.gravity) else {
            return Ok(ev);
        };
        let big_g = g.params.g;
        let candidates = self.particles.rho.iter().any(|&r| r > sp.rho_create);
        if self.sinks.is_empty() && !candidates {
            return Ok(ev);
        }
        // The searches need a tree over these positions: a resumed run has none, and the
        // same rebuild in a continuous run keeps the two bit-identical.
        self.rebuild_tree();
        let e_before = self.budget().total_energy();
        if !self.sinks.is_empty() {
            let acc = accrete(
                &self.particles,
                &self.tree,
                &mut self.sinks,
                sp.f_acc,
                big_g,
            );
            if !acc.remove.is_empty() {
                ev.accreted_particles = acc.report.particles;
                ev.accreted_mass = acc.report.mass;
                remove_gas(&mut self.particles, &acc.remove);
                self.rebuild_tree();
            }
        }
        let removed = ev.accreted_particles > 0;
        if !self.particles.rho.iter().any(|&r| r > sp.rho_create) {
            return self.forces_after(removed, e_before).map(|_| ev);
        }
        let eps = self.gas_softening(&g);
        let eos = self.config.eos;
        let c = create_sinks(
            &self.particles,
            &self.tree,
            &eps,
            &eos,
            &self.sinks,
            &sp,
            big_g,
            self.time,
        );
        if c.sinks.is_empty() {
            return self.forces_after(removed, e_before).map(|_| ev);
        }
        ev.created = c.sinks.len();
        ev.creation_particles = c.remove.len();
        for s in c.sinks {
            self.sinks.push(s);
        }
        remove_gas(&mut self.particles, &c.remove);
        self.forces_after(true, e_before).map(|_| ev)
    }

    /// Forces again after gas was taken out, so that the next kick has no pressure or pull
    /// from particles that are gone (with the old forces, the collapse test of
    /// tests/sink_runs.rs lost 4e-4 of |W| at each accreting step), and the change of the
    /// budget since `e_before` booked in [`Simulation::accreted`]. The cost is a second
    /// force pass on such steps.
    fn forces_after(&mut self, removed: bool, e_before: f64) -> Result<(), SimError> {
        if removed {
            self.compute_forces()?;
            self.accreted += e_before - self.budget().total_energy();
        }
        Ok(())
    }
}
