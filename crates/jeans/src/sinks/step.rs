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
//! With the individual time steps of `[time] bins` the events happen at every tick of the
//! block scheme instead ([`Simulation::sink_events_at_tick`]), among the gas at the end of
//! its step (accreting gas, which the gas-sink encounter step keeps on fine bins, is never
//! skipped for long), and the energy is booked from the bodies the events change
//! ([`super::energy`]).

use super::accretion::{accrete, accrete_among};
use super::creation::{create_sinks, create_sinks_among};
use super::energy::{event_energy, softening_change_energy};
use super::{remove_gas, SinkParams, Sinks};
use crate::forces::StepSpan;
use crate::integrate::blocks::BlockState;
use crate::sim::{SimError, Simulation};
use crate::tree::ActiveSet;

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
    /// Needs self-gravity (hence an open box) and a synchronised state.
    pub fn enable_sinks(&mut self, sinks: Sinks, params: SinkParams) -> Result<(), SimError> {
        let bad = |why: String| Err(SimError::InvalidConfig(why));
        if self.gravity.is_none() {
            return bad("sinks need self-gravity ([gravity] enabled = true)".into());
        }
        if self.parts.is_some() {
            return bad(
                "sinks cannot run in the distributed form yet (docs/mpi.md): run without it".into(),
            );
        }
        if !self.synchronised() {
            return bad("sinks can be turned on only at the end of a cycle of time steps".into());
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

    /// The sinks' own step with individual time steps: the acceleration criterion and the
    /// encounters at the step's middle ([`super::timestep`]); infinite without sinks.
    pub(crate) fn sinks_own_timestep(&self) -> f64 {
        let (Some(sp), Some(g)) = (self.sink_params, self.gravity) else {
            return f64::INFINITY;
        };
        if self.sinks.is_empty() {
            return f64::INFINITY;
        }
        use super::timestep as st;
        let c = st::SinkTimestepParams {
            acceleration: self.timestep.acceleration,
            ..Default::default()
        };
        st::acceleration_timestep(&self.sinks, c.acceleration, sp.softening).min(
            st::encounter_timestep_midpoint(&self.sinks, c.encounter, g.params.g),
        )
    }

    /// Accretion, then creation, at a tick of individual time steps, among the gas of
    /// `active` (at the end of its step, closing kick done; the sinks, on the finest bin, are
    /// always there too), on the tree of the tick's force pass. Taken gas leaves the
    /// particles, the block state and `active` alike; then the forces of the remaining
    /// active gas and of the sinks are computed again, and the energy the events took is
    /// booked in [`Simulation::accreted`] from the bodies they changed
    /// ([`super::energy`]). Returns what happened and the active set after it.
    pub(crate) fn sink_events_at_tick(
        &mut self,
        active: ActiveSet,
        blocks: &mut BlockState,
    ) -> Result<(SinkEvents, ActiveSet), SimError> {
        let mut ev = SinkEvents::default();
        let (Some(sp), Some(g)) = (self.sink_params, self.gravity) else {
            return Ok((ev, active));
        };
        let big_g = g.params.g;
        let p_ext = self.config.external_pressure;
        let candidates = |sim: &Simulation, mask: &[bool]| {
            (0..sim.particles.len()).any(|i| mask[i] && sim.particles.rho[i] > sp.rho_create)
        };
        if self.sinks.is_empty() && !candidates(self, &active.mask) {
            return Ok((ev, active));
        }
        let mut mask = active.mask;
        let mut removed_any = false;
        if !self.sinks.is_empty() {
            let before = self.sinks.clone();
            let acc = accrete_among(
                &self.particles,
                &self.tree,
                &mut self.sinks,
                sp.f_acc,
                big_g,
                Some(&mask),
            );
            if !acc.remove.is_empty() {
                ev.accreted_particles = acc.report.particles;
                ev.accreted_mass = acc.report.mass;
                let eps = self.gas_softening(&g);
                self.accreted += event_energy(
                    &self.particles,
                    &eps,
                    &acc.remove,
                    &before,
                    &self.sinks,
                    &sp,
                    p_ext,
                    big_g,
                );
                mask = self.take_gas(&acc.remove, mask, blocks);
                removed_any = true;
            }
        }
        if candidates(self, &mask) {
            let eps = self.gas_softening(&g);
            let c = create_sinks_among(
                &self.particles,
                &self.tree,
                &eps,
                &self.config.eos,
                &self.sinks,
                &sp,
                big_g,
                self.time,
                Some(&mask),
            );
            if !c.sinks.is_empty() {
                ev.created = c.sinks.len();
                ev.creation_particles = c.remove.len();
                let before = self.sinks.clone();
                for s in c.sinks {
                    self.sinks.push(s);
                }
                self.accreted += event_energy(
                    &self.particles,
                    &eps,
                    &c.remove,
                    &before,
                    &self.sinks,
                    &sp,
                    p_ext,
                    big_g,
                );
                mask = self.take_gas(&c.remove, mask, blocks);
                removed_any = true;
            }
        }
        let set = ActiveSet::new(mask);
        if removed_any {
            let eps_before = self.gas_softening(&g);
            self.compute_forces_active(Some((&set, &mut *blocks)), StepSpan::None)?;
            if g.adaptive_softening {
                // The active gas's new smoothing lengths change its softened potential
                // energy: booked too (the inactive gas's change, at its next step, is not).
                let eps_after = self.gas_softening(&g);
                let changed: Vec<usize> = (0..eps_after.len())
                    .filter(|&i| set.mask[i] && eps_after[i] != eps_before[i])
                    .collect();
                self.accreted -= softening_change_energy(
                    &self.tree,
                    &self.particles,
                    &changed,
                    &eps_before,
                    &eps_after,
                    big_g,
                );
            }
        }
        Ok((ev, set))
    }

    /// Takes the gas of `remove` out of the particles and the block state, rebuilds the tree
    /// over the rest, and returns `mask` for the particles left, in their new order.
    fn take_gas(
        &mut self,
        remove: &[usize],
        mask: Vec<bool>,
        blocks: &mut BlockState,
    ) -> Vec<bool> {
        let kept = remove_gas(&mut self.particles, remove);
        blocks.permute(&kept);
        let mask: Vec<bool> = kept.iter().map(|&i| mask[i]).collect();
        let order = self.rebuild_tree_with(blocks);
        order.iter().map(|&i| mask[i]).collect()
    }
}
