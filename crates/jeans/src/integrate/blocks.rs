//! Individual time steps in power-of-two bins (the block scheme of GADGET-2, Springel 2005
//! §4, and SWIFT): a *cycle* of length `dt_cycle` is cut into `2^bins` ticks of an integer
//! timeline, a particle in bin k steps `2^(bins - k)` ticks, and at each tick only the
//! particles whose step ends there (the *active* ones) get new densities and forces. Each
//! particle runs its own kick-drift-kick leapfrog: half kick at the start of its step, the
//! drift of all particles from tick to tick with their half-step velocities, half kick at the
//! end. The others are predicted to the tick (velocity, density, smoothing length and
//! internal energy, to first order in their own rates) so that the active ones see them at the
//! right time. All particles meet at the cycle's end, where the state is what the global
//! leapfrog keeps (positions, velocities and forces at one time), so budgets, snapshots and
//! checkpoints are taken there.
//!
//! A particle's step is chosen at the end of each of its steps: the finest bin its criteria
//! ask for, at most [`LIMITER`] times the step of its fastest neighbour (Saitoh & Makino
//! 2009, ApJ 697, L99, the neighbour limiter, applied when the particle chooses; inactive
//! particles are not woken early, which that paper adds for blast waves), and a coarser bin
//! only where the timeline is aligned to it (one level at a time), so that every step ends
//! on a tick.

use crate::kernel::SUPPORT;
use crate::neighbours::{SphPairs, SymmetricSearch};
use crate::tree::Tree;

/// A particle's step is at most this many times its fastest neighbour's (Saitoh & Makino
/// 2009 found 4 keeps strong shocks right).
pub const LIMITER: f64 = 4.0;

/// The deepest bin allowed: the timeline's ticks are `dt_cycle / 2^MAX_BINS`.
pub const MAX_BINS: u32 = 40;

/// The block scheme's state: the cycle and, per particle (tree order, permuted with the
/// particles), its bin, the tick its step began, and what its leapfrog carries between kicks.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct BlockState {
    /// Start time and length of the current cycle.
    pub cycle_start: f64,
    pub cycle_dt: f64,
    /// Ticks per cycle, `2^bins`.
    pub ticks: u64,
    /// The current tick; `ticks` (or an empty state) when all particles are synchronised.
    pub tick: u64,
    pub bin: Vec<u8>,
    pub tick_begin: Vec<u64>,
    /// Velocity after the opening half kick (the drift velocity of the step).
    pub v_kick: Vec<[f64; 3]>,
    /// The same for an evolved internal energy.
    pub u_kick: Vec<f64>,
    /// `u` and `du/dt` at the start of the step: the radiated-energy book of EOSs that fix u
    /// (the trapezoid of the global scheme, per particle).
    pub u_begin: Vec<f64>,
    pub du_begin: Vec<f64>,
    /// The adaptive softening's correction term of each particle from its last force pass
    /// (inactive neighbours' terms enter the active ones' forces).
    pub zeta: Vec<f64>,
    /// The largest step rate `1/dt` among each particle's neighbours at its last force pass.
    pub rate_neighbours: Vec<f64>,
    /// Particle force evaluations so far (the work, against particles times ticks).
    pub updates: u64,
}

impl BlockState {
    /// Whether every particle's step ends now (no cycle under way).
    pub fn synchronised(&self) -> bool {
        self.tick >= self.ticks
    }

    /// Ticks in a step of bin `k`.
    #[inline]
    pub fn step_ticks(&self, k: u8) -> u64 {
        self.ticks >> k
    }

    /// The step length of bin `k`.
    #[inline]
    pub fn step_dt(&self, k: u8) -> f64 {
        self.cycle_dt * (self.step_ticks(k) as f64 / self.ticks as f64)
    }

    /// The time of tick `t` in the current cycle (exactly the cycle's end at its last tick).
    #[inline]
    pub fn time_of(&self, t: u64) -> f64 {
        if t >= self.ticks {
            self.cycle_start + self.cycle_dt
        } else {
            self.cycle_start + self.cycle_dt * (t as f64 / self.ticks as f64)
        }
    }

    /// Reorders the per-particle arrays as [`crate::Particles::permute`] does.
    pub fn permute(&mut self, order: &[usize]) {
        fn apply<T: Copy>(v: &mut Vec<T>, order: &[usize]) {
            if !v.is_empty() {
                *v = order.iter().map(|&i| v[i]).collect();
            }
        }
        apply(&mut self.bin, order);
        apply(&mut self.tick_begin, order);
        apply(&mut self.v_kick, order);
        apply(&mut self.u_kick, order);
        apply(&mut self.u_begin, order);
        apply(&mut self.du_begin, order);
        apply(&mut self.zeta, order);
        apply(&mut self.rate_neighbours, order);
    }
}

/// For every particle (tree order) the largest `rate` among its SPH neighbours (pairs within
/// either's support, as the force pass finds them). Needs [`Tree::update_h_max`].
pub fn neighbour_max_rate(tree: &Tree, pos: &[[f64; 3]], h: &[f64], rate: &[f64]) -> Vec<f64> {
    struct MaxRate<'a> {
        pos: &'a [[f64; 3]],
        support2: Vec<f64>,
        rate: &'a [f64],
    }
    impl SphPairs for MaxRate<'_> {
        type Acc = f64;
        fn position(&self, i: usize) -> [f64; 3] {
            self.pos[i]
        }
        fn support2(&self, i: usize) -> f64 {
            self.support2[i]
        }
        fn pair(&self, i: usize, j: usize, _: [f64; 3], _: f64, oi: &mut f64, oj: &mut f64) {
            *oi = oi.max(self.rate[j]);
            *oj = oj.max(self.rate[i]);
        }
    }
    let visitor = MaxRate {
        pos,
        support2: h.iter().map(|&h| (SUPPORT * h).powi(2)).collect(),
        rate,
    };
    let mut out = vec![0.0; pos.len()];
    tree.mutual_walk(&SymmetricSearch(&visitor), &mut out);
    out
}

/// The finest bin a step of `dt` needs in a cycle of `cycle_dt` with `bins` levels: the
/// smallest k with `cycle_dt / 2^k <= dt`, at most `bins`.
#[inline]
pub fn bin_for(dt: f64, cycle_dt: f64, bins: u32) -> u8 {
    if !(dt > 0.0) {
        return bins as u8;
    }
    let mut k = 0u32;
    let mut step = cycle_dt;
    while step > dt && k < bins {
        step *= 0.5;
        k += 1;
    }
    k as u8
}

/// The bin a particle in bin `old` takes for its next step, which would allow `wanted`
/// (from [`bin_for`]), at `tick` of the timeline: any finer bin, or one coarser where the
/// tick is aligned to that bin's steps.
#[inline]
pub fn next_bin(old: u8, wanted: u8, tick: u64, state: &BlockState) -> u8 {
    if wanted >= old {
        return wanted;
    }
    let coarser = old - 1;
    if tick.is_multiple_of(state.step_ticks(coarser)) {
        coarser
    } else {
        old
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn bins_halve_and_cap() {
        assert_eq!(bin_for(1.0, 1.0, 10), 0);
        assert_eq!(bin_for(0.99, 1.0, 10), 1);
        assert_eq!(bin_for(0.5, 1.0, 10), 1);
        assert_eq!(bin_for(0.26, 1.0, 10), 2);
        assert_eq!(bin_for(1e-9, 1.0, 10), 10);
        assert_eq!(bin_for(f64::NAN, 1.0, 10), 10);
        let s = BlockState {
            cycle_dt: 2.0,
            ticks: 1 << 4,
            ..Default::default()
        };
        assert_eq!(s.step_ticks(0), 16);
        assert_eq!(s.step_ticks(4), 1);
        assert_eq!(s.step_dt(2), 0.5);
        // Coarser only one level at a time, and only on an aligned tick.
        assert_eq!(next_bin(3, 0, 4, &s), 2);
        assert_eq!(next_bin(3, 0, 2, &s), 3);
        assert_eq!(next_bin(3, 4, 2, &s), 4);
        assert_eq!(next_bin(3, 3, 2, &s), 3);
    }
}
