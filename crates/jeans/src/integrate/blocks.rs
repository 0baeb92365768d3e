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
//!
//! Sinks take the finest bin in use: their own criteria's bin, or the finest gas bin if
//! that is finer (as PHANTOM steps its sinks on the smallest step, Price et al. 2018, PASA
//! 35, e031, sec. 2.8.5), so every tick ends a sink step and the sinks' KDK runs from tick
//! to tick with forces from all the gas at its drifted positions. Gas near a sink takes the
//! gas-sink encounter step too ([`crate::sinks::timestep::gas_encounter_timestep_of`]).
//! Accretion and creation run at every tick among the gas whose step ends there
//! ([`Simulation::sink_events_at_tick`]).

use super::timestep::{particle_timestep, TimestepParams};
use super::{advance, positive_energy};
use crate::diagnostics::ExactSum;
use crate::forces::StepSpan;
use crate::kernel::SUPPORT;
use crate::neighbours::{SphPairs, SymmetricSearch};
use crate::particles::PAR_MIN_LEN;
use crate::sim::{SimError, Simulation, StepInfo};
use crate::sinks::timestep::{gas_encounter_timestep_of, SinkTimestepParams};
use crate::tree::{ActiveSet, Tree};
use rayon::prelude::*;
use std::time::Instant;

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
    /// The sinks' bin (all sinks share it: the finest in use, so their step always began at
    /// `tick`).
    pub sink_bin: u8,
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

    /// Each particle's step rate `1/dt` from its bin (what the neighbour limiter reads).
    pub(crate) fn step_rates(&self) -> Vec<f64> {
        self.bin.iter().map(|&k| 1.0 / self.step_dt(k)).collect()
    }

    /// A force pass's neighbour rates (one per particle) kept for the `set`'s particles.
    pub(crate) fn keep_rate_neighbours(&mut self, set: &ActiveSet, rates: Vec<f64>) {
        for (i, r) in rates.into_iter().enumerate() {
            if set.mask[i] {
                self.rate_neighbours[i] = r;
            }
        }
    }

    /// The per-particle arrays as columns of f64s (each one wide but `v_kick`; the bins
    /// and ticks exactly, below 2^53), the empty ones left out: what moves with a particle
    /// to another rank ([`Self::pack_particle`], [`Self::unpack_particles`]).
    fn columns(&self) -> [(usize, bool); 8] {
        [
            (1, !self.bin.is_empty()),
            (1, !self.tick_begin.is_empty()),
            (3, !self.v_kick.is_empty()),
            (1, !self.u_kick.is_empty()),
            (1, !self.u_begin.is_empty()),
            (1, !self.du_begin.is_empty()),
            (1, !self.zeta.is_empty()),
            (1, !self.rate_neighbours.is_empty()),
        ]
    }

    /// Values per particle of [`Self::pack_particle`].
    pub(crate) fn carried_width(&self) -> usize {
        self.columns().iter().filter(|c| c.1).map(|c| c.0).sum()
    }

    /// Particle `i`'s entries of the non-empty per-particle arrays.
    pub(crate) fn pack_particle(&self, i: usize, out: &mut Vec<f64>) {
        let on = self.columns().map(|c| c.1);
        if on[0] {
            out.push(self.bin[i] as f64);
        }
        if on[1] {
            out.push(self.tick_begin[i] as f64);
        }
        if on[2] {
            out.extend_from_slice(&self.v_kick[i]);
        }
        for (k, v) in [
            &self.u_kick,
            &self.u_begin,
            &self.du_begin,
            &self.zeta,
            &self.rate_neighbours,
        ]
        .into_iter()
        .enumerate()
        {
            if on[3 + k] {
                out.push(v[i]);
            }
        }
    }

    /// The per-particle arrays from [`Self::pack_particle`]'s records (`width` apart), in
    /// their order: the particles' new order after a migration.
    pub(crate) fn unpack_particles(&mut self, values: &[f64], width: usize) {
        let on = self.columns().map(|c| c.1);
        let rows = || values.chunks(width);
        let mut at = 0;
        let mut column = |on: bool, w: usize| {
            let start = at;
            at += if on { w } else { 0 };
            (on, start)
        };
        let (c_bin, c_tick, c_v) = (column(on[0], 1), column(on[1], 1), column(on[2], 3));
        let rest: Vec<(bool, usize)> = (3..8).map(|k| column(on[k], 1)).collect();
        if c_bin.0 {
            self.bin = rows().map(|r| r[c_bin.1] as u8).collect();
        }
        if c_tick.0 {
            self.tick_begin = rows().map(|r| r[c_tick.1] as u64).collect();
        }
        if c_v.0 {
            let k = c_v.1;
            self.v_kick = rows().map(|r| [r[k], r[k + 1], r[k + 2]]).collect();
        }
        let targets = [
            &mut self.u_kick,
            &mut self.u_begin,
            &mut self.du_begin,
            &mut self.zeta,
            &mut self.rate_neighbours,
        ];
        for (v, &(on, k)) in targets.into_iter().zip(&rest) {
            if on {
                *v = rows().map(|r| r[k]).collect();
            }
        }
    }

    /// Empties the per-particle arrays (a cycle's start sets them all afresh).
    pub(crate) fn clear_particles(&mut self) {
        (self.bin, self.tick_begin, self.v_kick) = (Vec::new(), Vec::new(), Vec::new());
        (self.u_kick, self.u_begin, self.du_begin) = (Vec::new(), Vec::new(), Vec::new());
        (self.zeta, self.rate_neighbours) = (Vec::new(), Vec::new());
    }
}

/// For every particle (tree order) the largest `rate` among its SPH neighbours (pairs within
/// either's support, as the force pass finds them). Needs [`Tree::update_h_max`].
pub fn neighbour_max_rate(tree: &Tree, pos: &[[f64; 3]], h: &[f64], rate: &[f64]) -> Vec<f64> {
    neighbour_max_rate_of(tree, pos, h, rate, None)
}

/// [`neighbour_max_rate`] of the `targets` only (the others' entries are partial).
pub(crate) fn neighbour_max_rate_of(
    tree: &Tree,
    pos: &[[f64; 3]],
    h: &[f64],
    rate: &[f64],
    targets: Option<&ActiveSet>,
) -> Vec<f64> {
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
    let search = SymmetricSearch(&visitor);
    match targets {
        None => tree.mutual_walk(&search, &mut out),
        Some(t) => tree.mutual_walk(&crate::tree::walk::OnTargets(&search, t), &mut out),
    }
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

/// The block scheme's steps of a [`Simulation`].
impl Simulation {
    /// Gas particle `i`'s own step: its criteria ([`particle_timestep`]) and, with sinks,
    /// the gas-sink encounter step.
    fn gas_timestep(&self, i: usize, ts: &TimestepParams, evolve_u: bool) -> f64 {
        let p = &self.particles;
        let dt = particle_timestep(p, i, ts, evolve_u);
        match (self.sink_params, self.gravity, self.sinks.is_empty()) {
            (Some(sp), Some(g), false) => dt.min(gas_encounter_timestep_of(
                p.pos[i],
                p.mass[i],
                &self.sinks,
                SinkTimestepParams::default().encounter,
                sp.f_acc * sp.r_acc,
                g.params.g,
            )),
            _ => dt,
        }
    }

    /// Starts a cycle of the block scheme from a synchronised state: its length (at most
    /// `dt_limit`, `dt_max` and the longest step any particle allows, and short enough that
    /// the finest bin holds the shortest), every particle's bin and opening half kick.
    fn start_cycle(&mut self, b: &mut BlockState, dt_limit: f64) -> Result<(), SimError> {
        let evolve_u = self.config.eos.evolves_internal_energy();
        let ts = self.timestep;
        let bins = ts.bins.min(MAX_BINS);
        // A fresh tree over the synchronised state (also after a restart, whose tree is
        // empty): a cycle then starts the same way whether or not the run was resumed.
        let in_parts = self.parts.is_some();
        if in_parts {
            // Every per-particle array is set afresh below: none moves with the particles.
            b.clear_particles();
            self.rebuild_in_parts_blocks(b);
        } else {
            self.rebuild_tree_with(b);
            self.tree.update_h_max(&self.particles.h);
        }
        let zeta = match self.gravity {
            Some(g) if g.adaptive_softening && in_parts => {
                self.correction_terms_in_parts(g.params.g)?
            }
            Some(g) if g.adaptive_softening => {
                crate::gravity::adaptive::correction_terms(&self.tree, &self.particles, g.params.g)
            }
            _ => vec![0.0; self.particles.len()],
        };
        let n = self.particles.len();
        // The particles' own steps, then the neighbour limiter on them (one pass; it spreads
        // further as the particles choose their next steps within the cycle).
        let own: Vec<f64> = (0..n)
            .into_par_iter()
            .with_min_len(PAR_MIN_LEN)
            .map(|i| self.gas_timestep(i, &ts, evolve_u))
            .collect();
        let own_rate: Vec<f64> = own.iter().map(|&dt| 1.0 / dt).collect();
        let nb = match in_parts {
            true => self.neighbour_max_rate_in_parts(&own_rate)?,
            false => neighbour_max_rate(
                &self.tree,
                &self.particles.pos,
                &self.particles.h,
                &own_rate,
            ),
        };
        let wanted: Vec<f64> = own
            .iter()
            .zip(&nb)
            .map(|(&dt, &r)| if r > 0.0 { dt.min(LIMITER / r) } else { dt })
            .collect();
        let (mut dt_min, mut limiting) = (f64::INFINITY, 0);
        let mut dt_longest: f64 = 0.0;
        for (i, &dt) in wanted.iter().enumerate() {
            if dt < dt_min {
                (dt_min, limiting) = (dt, i);
            }
            dt_longest = dt_longest.max(dt);
        }
        let dt_sinks = self.sinks_own_timestep();
        if dt_sinks < dt_min || dt_sinks.is_nan() {
            // A sink limits (usize::MAX: no gas particle to name).
            (dt_min, limiting) = (dt_sinks, usize::MAX);
        }
        if n == 0 && dt_sinks.is_finite() {
            dt_longest = dt_sinks;
        }
        // Over every rank's particles in the distributed form (the first in the global
        // order limits, as on one process).
        let (dt_min, limiting_id, limiting_h) = self.timestep_everywhere((dt_min, limiting));
        let dt_longest = self.max_everywhere(dt_longest);
        let p = &self.particles;
        b.rate_neighbours = vec![0.0; n];
        b.zeta = zeta;
        // The cycle is the shortest step times the largest power of two that the longest
        // allows, so that the finest bin is the global scheme's step: the bins never step
        // a particle more often than one global step would.
        let mut cycle = dt_min;
        for _ in 0..bins {
            if 2.0 * cycle > dt_longest {
                break;
            }
            cycle *= 2.0;
        }
        let cycle = dt_limit.min(ts.dt_max).min(cycle);
        if !(dt_min >= ts.dt_min) && dt_min < dt_limit {
            return Err(SimError::TimestepCollapse {
                dt: dt_min,
                dt_min: ts.dt_min,
                time: self.time,
                step: self.step,
                limiting_id,
                h: limiting_h,
            });
        }
        b.cycle_start = self.time;
        b.cycle_dt = cycle;
        b.ticks = 1u64 << bins;
        b.tick = 0;
        b.bin = wanted.iter().map(|&dt| bin_for(dt, cycle, bins)).collect();
        b.tick_begin = vec![0; n];
        let finest_gas = b.bin.iter().copied().max().unwrap_or(0);
        b.sink_bin = bin_for(dt_sinks, cycle, bins).max(finest_gas);
        b.u_begin = p.u.clone();
        b.du_begin = p.du_dt.clone();
        let half: Vec<f64> = b.bin.iter().map(|&k| 0.5 * b.step_dt(k)).collect();
        b.v_kick = (0..n)
            .map(|i| advance(p.vel[i], p.acc[i], half[i]))
            .collect();
        b.u_kick = if evolve_u {
            (0..n)
                .map(|i| positive_energy(p.u[i], p.u[i] + half[i] * p.du_dt[i]))
                .collect()
        } else {
            Vec::new()
        };
        Ok(())
    }

    /// One tick of the block scheme: drift everyone to the next tick at which some step
    /// ends, predict the others, new forces for the active ones, their closing half kicks,
    /// new bins and opening half kicks (see [`crate::integrate::blocks`]).
    /// [`Simulation::rebuild_tree`] during a tick, whose block state is out of
    /// [`Simulation::scheme`]: `b` is renumbered with the particles.
    pub(crate) fn rebuild_tree_with(&mut self, b: &mut BlockState) -> Vec<usize> {
        let order = self.rebuild_tree();
        b.permute(&order);
        order
    }

    /// The state `b` is the scheme's, taken out of [`Simulation::scheme`] for the tick.
    pub(crate) fn block_step(
        &mut self,
        b: &mut BlockState,
        dt_limit: f64,
    ) -> Result<StepInfo, SimError> {
        if b.synchronised() {
            self.start_cycle(b, dt_limit)?;
        }
        let t0 = Instant::now();
        let evolve_u = self.config.eos.evolves_internal_energy();
        let sinks_on = !self.sinks.is_empty();
        let mut next = (0..b.bin.len())
            .map(|i| b.tick_begin[i] + b.step_ticks(b.bin[i]))
            .min()
            .unwrap_or(b.ticks);
        if sinks_on {
            next = next.min(b.tick + b.step_ticks(b.sink_bin));
        }
        // Ticks are below 2^53: exact as f64s.
        let next = self.min_everywhere(next as f64) as u64;
        let t_next = b.time_of(next);
        let dt = t_next - self.time;
        let boundary = self.boundary;
        // The sinks' opening half kick and drift (every tick ends a sink step).
        self.sinks.kick(0.5 * dt);
        self.sinks.drift(dt);
        {
            let p = &mut self.particles;
            let b = &*b;
            // Drift with the half-step velocities; predict what the force pass reads of
            // every particle (the active ones' density is solved afresh; h is its guess).
            p.pos
                .par_iter_mut()
                .zip(&mut p.vel)
                .zip(&mut p.h)
                .zip(&mut p.rho)
                .zip(&mut p.u)
                .enumerate()
                .with_min_len(PAR_MIN_LEN)
                .for_each(|(i, ((((x, v), h), rho), u))| {
                    let vk = b.v_kick[i];
                    *x = boundary.wrap(advance(*x, vk, dt));
                    let g = (dt * p.div_v[i]).clamp(-2.1, 2.1);
                    *h *= (g / 3.0).exp();
                    *rho *= (-g).exp();
                    let t_begin = b.time_of(b.tick_begin[i]);
                    let since_mid = t_next - (t_begin + 0.5 * b.step_dt(b.bin[i]));
                    *v = advance(vk, p.acc[i], since_mid);
                    if evolve_u {
                        let uk = b.u_kick[i];
                        *u = positive_energy(uk, uk + since_mid * p.du_dt[i]);
                    }
                });
        }
        self.time = t_next;
        b.tick = next;
        self.timers.integrate += t0.elapsed();
        match self.parts.is_some() {
            true => self.rebuild_in_parts_blocks(b),
            false => {
                self.rebuild_tree_with(b);
            }
        }
        let set = ActiveSet::new(
            (0..b.bin.len())
                .map(|i| b.tick_begin[i] + b.step_ticks(b.bin[i]) == next)
                .collect(),
        );
        self.compute_forces_active(Some((&set, &mut *b)), StepSpan::Own)?;
        b.updates += self.count_everywhere(set.count() as u64);
        self.sinks.kick(0.5 * dt);
        let t1 = Instant::now();
        let ts = self.timestep;
        let bins = ts.bins.min(MAX_BINS);
        let p = &mut self.particles;
        let end = b.synchronised();
        let mut radiated = ExactSum::default();
        for i in 0..p.len() {
            if !set.mask[i] {
                continue;
            }
            let half_old = 0.5 * b.step_dt(b.bin[i]);
            // Closing half kick of the step that ends now.
            p.vel[i] = advance(b.v_kick[i], p.acc[i], half_old);
            if evolve_u {
                let uk = b.u_kick[i];
                p.u[i] = positive_energy(uk, uk + half_old * p.du_dt[i]);
            } else {
                // The trapezoid of the global scheme, for this particle's step.
                radiated.add(
                    p.mass[i] * (half_old * (b.du_begin[i] + p.du_dt[i]) - (p.u[i] - b.u_begin[i])),
                );
            }
        }
        // An exact sum, over every rank's particles in the distributed form.
        let mut radiated = [radiated];
        if let Some(parts) = &self.parts {
            parts.merge_sums(&mut radiated);
        }
        self.radiated += radiated[0].total();
        self.timers.integrate += t1.elapsed();
        // Accretion and creation among the gas synchronised now (forces computed again for
        // what remains, if gas left).
        let set = if self.sink_params.is_some() {
            self.sink_events_at_tick(set, b)?.1
        } else {
            set
        };
        let t1 = Instant::now();
        let dt_sinks = self.sinks_own_timestep();
        let gas_dt: Vec<f64> = if end {
            Vec::new()
        } else {
            (0..self.particles.len())
                .into_par_iter()
                .with_min_len(PAR_MIN_LEN)
                .map(|i| {
                    if set.mask[i] {
                        self.gas_timestep(i, &ts, evolve_u)
                    } else {
                        f64::INFINITY
                    }
                })
                .collect()
        };
        let p = &mut self.particles;
        let mut collapse: Option<(f64, usize)> = None;
        for i in 0..p.len() {
            if !set.mask[i] || end {
                continue;
            }
            // The next step: criteria, neighbour limiter, alignment.
            let mut want = gas_dt[i];
            let nb = b.rate_neighbours[i];
            if nb > 0.0 {
                want = want.min(LIMITER / nb);
            }
            if !(want >= ts.dt_min) && collapse.is_none() {
                collapse = Some((want, i));
            }
            let k = next_bin(b.bin[i], bin_for(want, b.cycle_dt, bins), next, b);
            b.bin[i] = k;
            b.tick_begin[i] = next;
            let half = 0.5 * b.step_dt(k);
            b.v_kick[i] = advance(p.vel[i], p.acc[i], half);
            if evolve_u {
                b.u_kick[i] = positive_energy(p.u[i], p.u[i] + half * p.du_dt[i]);
            }
            b.u_begin[i] = p.u[i];
            b.du_begin[i] = p.du_dt[i];
        }
        if !end && !self.sinks.is_empty() {
            // The sinks' next bin: their own, coarser only where aligned, and never coarser
            // than the finest gas bin, so that every tick stays a sink step's end.
            let finest_gas = b.bin.iter().copied().max().unwrap_or(0);
            let own = next_bin(b.sink_bin, bin_for(dt_sinks, b.cycle_dt, bins), next, b);
            b.sink_bin = own.max(finest_gas);
            if !(dt_sinks >= ts.dt_min) && collapse.is_none() {
                collapse = Some((dt_sinks, usize::MAX));
            }
        }
        self.step += 1;
        self.timers.integrate += t1.elapsed();
        // The first collapse in the global order (the first rank's that has one, in the
        // distributed form).
        let p = &self.particles;
        let here = collapse.map(|(dt, i)| {
            let id = p.id.get(i).copied().unwrap_or(0);
            (dt, id, p.h.get(i).copied().unwrap_or(0.0))
        });
        if let Some((dt_bad, limiting_id, h)) = self.first_everywhere(here) {
            return Err(SimError::TimestepCollapse {
                dt: dt_bad,
                dt_min: ts.dt_min,
                time: self.time,
                step: self.step,
                limiting_id,
                h,
            });
        }
        self.step_done(dt)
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
