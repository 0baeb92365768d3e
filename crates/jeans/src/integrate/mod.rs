//! Time integration: the kick–drift–kick leapfrog of the global scheme ([`global`]) and of
//! individual time steps in power-of-two bins ([`blocks`]), and the timestep criteria.

pub mod blocks;
pub mod global;
pub mod timestep;

use blocks::BlockState;

/// How the particles are advanced, with the state that scheme carries from step to step.
/// `[time] bins` chooses it; [`crate::sim::Simulation::step`] follows a change of
/// `timestep.bins` at the next synchronised state.
#[derive(Clone, Debug, Default)]
pub enum Scheme {
    /// One adaptive step for every particle ([`global`]; `bins = 0`): no state between steps.
    #[default]
    Global,
    /// Individual steps in power-of-two bins ([`blocks`]): the cycle under way.
    Blocks(Box<BlockState>),
}

impl Scheme {
    /// The scheme `[time] bins` asks for, at a synchronised state.
    pub fn for_bins(bins: u32) -> Scheme {
        if bins > 0 {
            Scheme::Blocks(Box::default())
        } else {
            Scheme::Global
        }
    }

    /// Whether every particle is at the same point of its leapfrog: always with one global
    /// step, at the end of each cycle with individual steps.
    pub fn synchronised(&self) -> bool {
        match self {
            Scheme::Global => true,
            Scheme::Blocks(b) => b.synchronised(),
        }
    }

    /// The block scheme's state, if that is the scheme.
    pub fn blocks(&self) -> Option<&BlockState> {
        match self {
            Scheme::Global => None,
            Scheme::Blocks(b) => Some(b),
        }
    }

    /// Reorders the per-particle state as [`crate::Particles::permute`] does.
    pub fn permute(&mut self, order: &[usize]) {
        if let Scheme::Blocks(b) = self {
            b.permute(order);
        }
    }
}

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
