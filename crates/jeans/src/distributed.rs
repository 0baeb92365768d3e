//! The SPH passes of the distributed form on one rank (docs/mpi.md): the rank holds only
//! its domain, a contiguous range of the global tree order; the global tree is built in
//! parts, the particles move to where it puts them with all their fields, and the density
//! and force passes run on the rank's essential tree, whose halo brings the other ranks'
//! particles that its searches reach. Each rank's particles get the bits one process gives
//! them (`tests/halo.rs`).
//!
//! Gravity runs on the rank's locally essential tree
//! ([`crate::gravity::fmm::fmm_gravity_in_parts`]).
//!
//! A [`Simulation`] in this form ([`Simulation::in_parts`], [`Parts`]) runs global steps so:
//! the kick and drift on the rank's own particles, the tree built in parts with the
//! particles (and their half-step values) moving to their new ranks, the force stage on
//! the rank's essential trees, the time step the smallest of all ranks', the budgets exact
//! sums merged over the ranks, and snapshots and checkpoints written from the particles
//! gathered on rank 0 ([`Simulation::gathered`]). Not yet in this form: individual time
//! steps, sinks and collisionless particles (runs with them use the replicated form,
//! [`crate::domain`]).

use crate::boundary::Boundary;
use crate::diagnostics::ExactSum;
use crate::domain::Communicator;
use crate::forces::{advance_switch, combine_reports, fresh_corrections, pressure_terms, StepSpan};
use crate::gravity::fmm::{fmm_gravity_in_parts, GravityParams, PartsGravity};
use crate::hydro::apply_eos;
use crate::hydro::density::{
    compute_density_counted, first_searches, DensityCounts, DensityParams, DensityReport,
    GROUP_SIZE,
};
use crate::hydro::force::{compute_hydro_forces_active, ActiveForces, WALK_LEAF};
use crate::hydro::viscosity::ViscosityParams;
use crate::integrate::blocks::BlockState;
use crate::kernel::with_kernel;
use crate::kernel::{Kernel, SUPPORT};
use crate::sim::{SimError, Simulation};
use crate::tree::distributed::{build_midpoint_in_parts, fetch, Part, TreeInParts};
use crate::tree::essential::{essential_tree, symmetric_searches, Essential, Reach, Searches};
use crate::tree::{ActiveSet, DEFAULT_LEAF_SIZE};
use crate::Particles;
use std::ops::Range;
use std::sync::Arc;
use std::time::Instant;

/// The density's first searches are asked for this much wider: h's usual growth within a
/// step then needs no second ask (the second costs one more exchange, not accuracy).
const DENSITY_MARGIN: f64 = 1.3;

/// A search is asked for again at most this many times, each twice as wide.
const MAX_ASKS: usize = 8;

/// What the halos cost this rank.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct HaloStats {
    /// Bytes sent to other ranks: searches, answers (nodes and particles).
    pub bytes_sent: u64,
    /// Halo particles received, summed over the passes.
    pub halo: u64,
    /// Essential trees built (a pass that asked again counts twice).
    pub asks: u64,
    /// Seconds this rank spent in its passes' own work (the density solve, the force
    /// pass and the gravity walk on its essential trees), not waiting for other ranks.
    pub busy: f64,
}

/// One rank's share of the distributed form.
pub struct Rank<'a> {
    pub comm: &'a dyn Communicator,
    pub boundary: Boundary,
    /// The global tree as this rank knows it, and its slots.
    pub tip: TreeInParts,
    /// This rank's particles, in its slots' order (the global tree order).
    pub own: Particles,
    /// What the halos cost so far ([`Self::stats`]; a cell, so that a pass counts while
    /// `own` is lent to its halo's packing).
    stats: std::cell::Cell<HaloStats>,
}

impl<'a> Rank<'a> {
    /// Takes this rank's particles `mine`, which hold the global array's `slots[rank]`,
    /// builds the global tree in parts (no density group spanning ranks) and moves every
    /// particle with all its fields to the rank and slot the tree gives it. Collective.
    pub fn build(
        comm: &'a dyn Communicator,
        slots: &[Range<usize>],
        mine: &Particles,
        boundary: Boundary,
    ) -> Self {
        let part = Part {
            x: std::array::from_fn(|k| mine.pos.iter().map(|x| x[k]).collect()),
            idx: slots[comm.rank()].clone().map(|i| i as u32).collect(),
        };
        let tip = build_midpoint_in_parts(comm, slots, part, DEFAULT_LEAF_SIZE, Some(GROUP_SIZE));
        let values = fetch(comm, slots, &tip.part.idx, Particles::PACKED, |i, out| {
            mine.pack(i, out)
        });
        Rank {
            comm,
            boundary,
            own: Particles::from_packed(&values),
            tip,
            stats: Default::default(),
        }
    }

    /// What this rank's halos cost so far.
    pub fn stats(&self) -> HaloStats {
        self.stats.get()
    }

    /// The rank's tree of its own particles only, knowing every node's global h_max.
    fn bare(&self) -> Essential {
        let none = Searches {
            reach: &[],
            h_scale: 0.0,
            whole_below: 0,
        };
        essential_tree(
            self.comm,
            &self.tip,
            self.boundary,
            DEFAULT_LEAF_SIZE,
            none,
            0,
            |_, _| {},
        )
    }

    /// Whether any rank's walk reached beyond its halo. Collective.
    fn any_missing(&self, ess: &Essential) -> bool {
        self.comm
            .all_gather(&[ess.missing() as u8 as f64])
            .iter()
            .any(|&v| v != 0.0)
    }

    /// The h-rho solve of this rank's `active` particles (all if None; an index set over
    /// `own`): h, rho, Omega, div v, curl v and the neighbour count written to `own`.
    /// Returns this rank's report and counts (the run's report is
    /// [`DensityReport::combine`] of every rank's). Collective.
    pub fn density<K: Kernel>(
        &mut self,
        params: &DensityParams,
        active: Option<&ActiveSet>,
    ) -> Result<(DensityReport, DensityCounts), String> {
        let (report, counts, _) = self.density_with::<K>(params, active, false)?;
        Ok((report, counts))
    }

    /// [`Self::density`], with the adaptive softening's sums `sum_b m_b dphi/dh` of each own
    /// particle over its density neighbours if `dphi_dh` ([`crate::gravity::adaptive`]).
    pub fn density_with<K: Kernel>(
        &mut self,
        params: &DensityParams,
        active: Option<&ActiveSet>,
        dphi_dh: bool,
    ) -> Result<(DensityReport, DensityCounts, Option<Vec<f64>>), String> {
        let bare = self.bare();
        let first = first_searches(&bare.tree, &self.own, params, active);
        drop(bare);
        let own = &self.own;
        let pack = |i: usize, out: &mut Vec<f64>| {
            out.extend(own.pos[i]);
            out.extend(own.vel[i]);
            out.extend([own.mass[i], own.h[i]]);
        };
        let mut widen = DENSITY_MARGIN;
        for _ in 0..MAX_ASKS {
            let reach: Vec<Reach> = first
                .iter()
                .map(|q| Reach {
                    r: q.r * widen,
                    ..*q
                })
                .collect();
            let searches = Searches {
                reach: &reach,
                h_scale: 0.0,
                whole_below: 0,
            };
            let ess = self.ask(searches, 8, pack);
            let mut local = Particles::with_len(ess.slot.len());
            let mut h = ess.halo.chunks(8);
            for l in 0..local.len() {
                if ess.own.contains(&l) {
                    let i = l - ess.own.start;
                    (local.pos[l], local.vel[l]) = (own.pos[i], own.vel[i]);
                    (local.mass[l], local.h[l]) = (own.mass[i], own.h[i]);
                } else {
                    let v = h.next().expect("a halo particle's values");
                    (local.pos[l], local.vel[l]) = ([v[0], v[1], v[2]], [v[3], v[4], v[5]]);
                    (local.mass[l], local.h[l]) = (v[6], v[7]);
                }
            }
            let mask = targets(&ess, active);
            let mut sums = dphi_dh.then(Vec::new);
            let clock = Instant::now();
            let (report, counts) = compute_density_counted::<K>(
                &ess.tree,
                &mut local,
                params,
                Some(&mask),
                sums.as_mut(),
            );
            self.add_busy(clock.elapsed().as_secs_f64());
            if self.any_missing(&ess) {
                widen *= 2.0;
                continue;
            }
            let o = ess.own.start;
            let p = &mut self.own;
            for i in (0..p.len()).filter(|&i| active.is_none_or(|a| a.mask[i])) {
                let l = o + i;
                (p.h[i], p.rho[i], p.omega[i]) = (local.h[l], local.rho[l], local.omega[l]);
                (p.div_v[i], p.curl_v[i]) = (local.div_v[l], local.curl_v[l]);
                p.n_neighbours[i] = local.n_neighbours[l];
            }
            let sums = sums.map(|s| s[o..o + p.len()].to_vec());
            return Ok((report, counts, sums));
        }
        Err(format!(
            "the density's halo was still short after {MAX_ASKS} asks"
        ))
    }

    /// The hydrodynamic forces of this rank's active particles (all if None), after
    /// [`Self::density`] and the equation of state: acc, du/dt and v_sig written to `own`.
    /// With a block step (`active` and every own particle's step rate `rate`), returns the
    /// neighbours' largest rate per own particle, as
    /// [`compute_hydro_forces_active`] does. Collective.
    pub fn forces<K: Kernel>(
        &mut self,
        viscosity: Option<&ViscosityParams>,
        active: Option<(&ActiveSet, &[f64])>,
    ) -> Result<Vec<f64>, String> {
        self.forces_with::<K>(viscosity, active, None)
    }

    /// [`Self::forces`] with a term added to each particle's `P / rho^2` in the momentum
    /// equation (`extra`, one per own particle: the adaptive softening's correction, an
    /// external pressure's), as [`compute_hydro_forces_active`] takes it.
    pub fn forces_with<K: Kernel>(
        &mut self,
        viscosity: Option<&ViscosityParams>,
        active: Option<(&ActiveSet, &[f64])>,
        extra: Option<&[f64]>,
    ) -> Result<Vec<f64>, String> {
        self.tip.update_h_max(&self.own.h);
        let bare = self.bare();
        let own = &self.own;
        let rate_of = |i: usize| active.map_or(0.0, |(_, r)| r[i]);
        // Position, velocity, mass, h, rho, Omega, P, c_s, div v, curl v, alpha, rate, extra.
        const W: usize = 17;
        let pack = |i: usize, out: &mut Vec<f64>| {
            out.extend(own.pos[i]);
            out.extend(own.vel[i]);
            out.extend([own.mass[i], own.h[i], own.rho[i], own.omega[i]]);
            out.extend([
                own.pressure[i],
                own.sound_speed[i],
                own.div_v[i],
                own.curl_v[i],
            ]);
            out.extend([own.alpha[i], rate_of(i), extra.map_or(0.0, |e| e[i])]);
        };
        let mut widen = 1.0 + 1e-9;
        for _ in 0..MAX_ASKS {
            let reach = symmetric_searches(&bare, SUPPORT * widen, WALK_LEAF, active.map(|a| a.0));
            let searches = Searches {
                reach: &reach,
                h_scale: SUPPORT * widen,
                whole_below: WALK_LEAF,
            };
            let ess = self.ask(searches, W, pack);
            let m = ess.slot.len();
            let mut local = Particles::with_len(m);
            let mut rate = vec![0.0; m];
            let mut local_extra = vec![0.0; if extra.is_some() { m } else { 0 }];
            each_local(&ess, W, &pack, |l, v| {
                local.pos[l] = [v[0], v[1], v[2]];
                local.vel[l] = [v[3], v[4], v[5]];
                (local.mass[l], local.h[l], local.rho[l], local.omega[l]) =
                    (v[6], v[7], v[8], v[9]);
                (local.pressure[l], local.sound_speed[l]) = (v[10], v[11]);
                (local.div_v[l], local.curl_v[l], local.alpha[l]) = (v[12], v[13], v[14]);
                rate[l] = v[15];
                if extra.is_some() {
                    local_extra[l] = v[16];
                }
            });
            let mask = targets(&ess, active.map(|a| a.0));
            let set = ActiveForces {
                set: &mask,
                rate: &rate,
            };
            let clock = Instant::now();
            let rates = compute_hydro_forces_active::<K>(
                &ess.tree,
                &mut local,
                viscosity,
                extra.map(|_| &local_extra[..]),
                Some(&set),
                false,
            );
            self.add_busy(clock.elapsed().as_secs_f64());
            if self.any_missing(&ess) {
                widen *= 2.0;
                continue;
            }
            let o = ess.own.start;
            let p = &mut self.own;
            let mut out = vec![0.0; p.len()];
            for i in (0..p.len()).filter(|&i| active.is_none_or(|a| a.0.mask[i])) {
                let l = o + i;
                (p.acc[i], p.du_dt[i], p.v_sig[i]) = (local.acc[l], local.du_dt[l], local.v_sig[l]);
                out[i] = rates[l];
            }
            return Ok(out);
        }
        Err(format!(
            "the force pass's halo was still short after {MAX_ASKS} asks"
        ))
    }

    /// Softened self-gravity of this rank's active particles (all if None): their
    /// accelerations and potentials (own order, zero where not active), with `eps` each own
    /// particle's softening, as one process's FMM gives them. Collective.
    pub fn gravity(
        &self,
        params: &GravityParams,
        eps: &[f64],
        active: Option<&ActiveSet>,
    ) -> Result<PartsGravity, String> {
        let own = &self.own;
        let out = fmm_gravity_in_parts(
            self.comm,
            &self.tip,
            &own.pos,
            &own.mass,
            eps,
            params,
            active.map(|a| &a.mask[..]),
        )?;
        let mut st = self.stats.get();
        st.bytes_sent += out.bytes_sent;
        st.halo += out.halo;
        st.asks += 1;
        st.busy += out.walk_seconds;
        self.stats.set(st);
        Ok(out)
    }

    /// One output per own particle from a walk over the symmetric SPH pairs (`r < SUPPORT
    /// max(h_a, h_b)`) of this rank's `active` particles (all if None) on its essential
    /// tree: `value` (one per own particle: a mass, a step rate) comes with the halo, and
    /// `walk` gets the tree, the local particles' positions, h and values and the targets,
    /// and returns one output per local particle. Collective.
    pub(crate) fn symmetric_pass(
        &mut self,
        active: Option<&ActiveSet>,
        value: &[f64],
        walk: impl Fn(&crate::tree::Tree, &[[f64; 3]], &[f64], &[f64], &ActiveSet) -> Vec<f64>,
    ) -> Result<Vec<f64>, String> {
        self.tip.update_h_max(&self.own.h);
        let bare = self.bare();
        let own = &self.own;
        let pack = |i: usize, out: &mut Vec<f64>| {
            out.extend(own.pos[i]);
            out.extend([own.h[i], value[i]]);
        };
        let mut widen = 1.0 + 1e-9;
        for _ in 0..MAX_ASKS {
            let reach = symmetric_searches(&bare, SUPPORT * widen, WALK_LEAF, active);
            let searches = Searches {
                reach: &reach,
                h_scale: SUPPORT * widen,
                whole_below: WALK_LEAF,
            };
            let ess = self.ask(searches, 5, pack);
            let m = ess.slot.len();
            let (mut pos, mut h, mut val) = (vec![[0.0; 3]; m], vec![0.0; m], vec![0.0; m]);
            each_local(&ess, 5, &pack, |l, v| {
                (pos[l], h[l], val[l]) = ([v[0], v[1], v[2]], v[3], v[4]);
            });
            let mask = targets(&ess, active);
            let out = walk(&ess.tree, &pos, &h, &val, &mask);
            if self.any_missing(&ess) {
                widen *= 2.0;
                continue;
            }
            return Ok(out[ess.own.clone()].to_vec());
        }
        Err(format!(
            "a neighbour pass's halo was still short after {MAX_ASKS} asks"
        ))
    }

    fn add_busy(&self, seconds: f64) {
        let mut st = self.stats.get();
        st.busy += seconds;
        self.stats.set(st);
    }

    /// The essential tree for `searches`, its halo's values from `pack`; counted.
    fn ask(
        &self,
        searches: Searches,
        width: usize,
        pack: impl Fn(usize, &mut Vec<f64>),
    ) -> Essential {
        let ess = essential_tree(
            self.comm,
            &self.tip,
            self.boundary,
            DEFAULT_LEAF_SIZE,
            searches,
            width,
            pack,
        );
        let mut st = self.stats.get();
        st.bytes_sent += ess.bytes_sent;
        st.halo += (ess.slot.len() - ess.own.len()) as u64;
        st.asks += 1;
        self.stats.set(st);
        ess
    }
}

/// Each particle `l` of `ess`'s tree with its `width` values: an own particle's from
/// `pack` (of its index among the own), a halo particle's as its owner packed them.
fn each_local(
    ess: &Essential,
    width: usize,
    pack: &impl Fn(usize, &mut Vec<f64>),
    mut put: impl FnMut(usize, &[f64]),
) {
    let mut halo = ess.halo.chunks(width);
    let mut buf = Vec::with_capacity(width);
    for l in 0..ess.slot.len() {
        if ess.own.contains(&l) {
            buf.clear();
            pack(l - ess.own.start, &mut buf);
            put(l, &buf);
        } else {
            put(l, halo.next().expect("a halo particle's values"));
        }
    }
}

/// The targets on an essential tree: its own particles, the `active` ones (over `own`).
fn targets(ess: &Essential, active: Option<&ActiveSet>) -> ActiveSet {
    let o = ess.own.clone();
    ActiveSet::new(
        (0..ess.slot.len())
            .map(|l| o.contains(&l) && active.is_none_or(|a| a.mask[l - o.start]))
            .collect(),
    )
}

/// The distributed form's state in a [`Simulation`] (docs/mpi.md): the ranks, every rank's
/// slots of the global tree order, and what this rank knows of the last global tree. The
/// simulation's `particles` are then this rank's only.
#[derive(Clone)]
pub struct Parts {
    pub comm: Arc<dyn Communicator>,
    /// Every rank's slots of the global array (contiguous, in rank order, covering it).
    pub slots: Vec<Range<usize>>,
    /// The global tree of the last build (None before the first step's).
    pub tip: Option<TreeInParts>,
    /// What the halos cost so far.
    pub stats: HaloStats,
    /// `stats.busy` when the work's window began (at the last cut, or [`WINDOW`] builds
    /// ago).
    pub busy_at_window: f64,
    /// The domains are cut again by work when the busiest rank's time in the window
    /// exceeds the mean by this factor ([`DEFAULT_REBALANCE`]).
    pub rebalance: f64,
    /// How many times the domains were cut by work.
    pub cuts: u64,
    /// Builds since the work's window began.
    pub window: usize,
}

/// The builds after which the work's window begins again without a cut.
const WINDOW: usize = 8;

/// The imbalance (busiest rank's work over the mean) above which the domains are cut
/// again: SWIFT's default repartition trigger is 5%; a cut costs one exchange of the
/// particles that cross it, and the ranks' timers on a shared machine wander by a few
/// percent.
pub const DEFAULT_REBALANCE: f64 = 1.1;

/// New slots of equal work: every rank's `busy` seconds since the last cut are its
/// particles' work, shared among them by their cost estimate `n_neighbours + 32` (the
/// density's and force pass's cost grows with the neighbours; gravity's per particle is
/// about constant: [`crate::domain::WORK_PER_PARTICLE`]); `cost` is this rank's estimates, in slot order. None if the ranks are
/// within `rebalance` of the mean or no work was measured. Collective.
fn cut_by_work(
    comm: &dyn Communicator,
    slots: &[Range<usize>],
    busy: f64,
    cost: &[f64],
    rebalance: f64,
) -> Option<Vec<Range<usize>>> {
    let size = comm.size();
    let busy_all = comm.all_gather(&[busy]);
    let mean = busy_all.iter().sum::<f64>() / size as f64;
    let most = busy_all.iter().fold(0.0f64, |a, &b| a.max(b));
    if size < 2 || mean <= 0.0 || most <= rebalance * mean {
        return None;
    }
    let me = comm.rank();
    let total_cost: f64 = cost.iter().sum();
    let scale = if total_cost > 0.0 {
        busy / total_cost
    } else {
        0.0
    };
    // Each goal k W / R is found by the rank whose range of the work holds it: the first
    // slot before which the work reaches it (the same sums on every rank).
    let total: f64 = busy_all.iter().sum();
    let before: f64 = busy_all[..me].iter().sum();
    let after = match me + 1 == size {
        true => f64::INFINITY,
        false => busy_all[..=me].iter().sum(),
    };
    let (mut at, mut j) = (before, 0);
    let mut mine = Vec::new();
    for k in 1..size {
        let goal = total * k as f64 / size as f64;
        if goal < before || goal >= after {
            continue;
        }
        while j < cost.len() && at < goal {
            at += cost[j] * scale;
            j += 1;
        }
        mine.extend([k as f64, (slots[me].start + j) as f64]);
    }
    let all = comm.all_gather(&mine);
    let n = slots.last().map_or(0, |s| s.end);
    let mut bounds = vec![n; size + 1];
    bounds[0] = 0;
    for c in all.chunks(2) {
        bounds[c[0] as usize] = c[1] as usize;
    }
    // Monotone, and every rank keeps at least one particle.
    for r in 1..size {
        bounds[r] = bounds[r].max(bounds[r - 1] + 1).min(n - (size - r));
    }
    Some((0..size).map(|r| bounds[r]..bounds[r + 1]).collect())
}

impl std::fmt::Debug for Parts {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Parts")
            .field("rank", &self.comm.rank())
            .field("size", &self.comm.size())
            .field("slots", &self.slots)
            .field("stats", &self.stats)
            .finish()
    }
}

impl Parts {
    /// The exact sums of every rank's parts merged, in place: on every rank, the whole
    /// set's ([`ExactSum`] does not depend on the order of its terms). Collective.
    pub fn merge_sums(&self, sums: &mut [ExactSum]) {
        let mut mine = Vec::new();
        for s in sums.iter() {
            mine.push(s.partials().len() as f64);
            mine.extend_from_slice(s.partials());
        }
        let all = gather_each(&*self.comm, &mine);
        for s in sums.iter_mut() {
            *s = ExactSum::default();
        }
        for part in &all {
            let mut at = 0;
            for s in sums.iter_mut() {
                let len = part[at] as usize;
                s.merge(&ExactSum::from_partials(&part[at + 1..at + 1 + len]));
                at += 1 + len;
            }
        }
    }

    /// Whether any rank says `yes`. Collective.
    pub fn any(&self, yes: bool) -> bool {
        self.comm
            .all_gather(&[yes as u8 as f64])
            .iter()
            .any(|&v| v != 0.0)
    }
}

/// Every rank's `mine` (of any length), in rank order. Collective.
fn gather_each(comm: &dyn Communicator, mine: &[f64]) -> Vec<Vec<f64>> {
    let mut msg = Vec::with_capacity(mine.len() + 1);
    msg.push(mine.len() as f64);
    msg.extend_from_slice(mine);
    let all = comm.all_gather(&msg);
    let mut out = Vec::with_capacity(comm.size());
    let mut at = 0;
    while at < all.len() {
        let len = all[at] as usize;
        out.push(all[at + 1..at + 1 + len].to_vec());
        at += 1 + len;
    }
    out
}

/// Builds the global tree in parts over `mine` (the particles of `slots[rank]`) and moves
/// every particle with all its fields, and its `width` values of `carried` (in `mine`'s
/// order), to the rank and slot the tree gives it. Collective.
fn migrate(
    comm: &dyn Communicator,
    slots: &[Range<usize>],
    mine: &Particles,
    carried: &[f64],
    width: usize,
) -> (TreeInParts, Particles, Vec<f64>) {
    let stride = Particles::PACKED + width;
    let part = Part {
        x: std::array::from_fn(|k| mine.pos.iter().map(|x| x[k]).collect()),
        idx: slots[comm.rank()].clone().map(|i| i as u32).collect(),
    };
    let tip = build_midpoint_in_parts(comm, slots, part, DEFAULT_LEAF_SIZE, Some(GROUP_SIZE));
    let values = fetch(comm, slots, &tip.part.idx, stride, |i, out| {
        mine.pack(i, out);
        out.extend_from_slice(&carried[i * width..(i + 1) * width]);
    });
    let own = Particles::from_packed_strided(&values, stride);
    let rest = values
        .chunks(stride)
        .flat_map(|v| v[Particles::PACKED..].iter().copied())
        .collect();
    (tip, own, rest)
}

impl Simulation {
    /// This simulation in the distributed form on the ranks of `comm` (docs/mpi.md): every
    /// rank calls it with the same state (a resumed simulation, or a new one with its
    /// forces computed; [`Simulation::new_on`] and [`Simulation::with_gravity_on`] start one
    /// in this form), keeps an even share of the particles in their current order, and
    /// from the next step on holds only its domain, whose tree, halos and gravity are those of
    /// [`Rank`]. The run gives the bits of one process, with one global step or individual
    /// ones. Not yet in this form (refused with a message): sinks, collisionless particles.
    pub fn in_parts(mut self, comm: Arc<dyn Communicator>) -> Result<Simulation, SimError> {
        let refuse = |what: &str| {
            Err(SimError::InvalidConfig(format!(
                "{what} cannot run in the distributed form yet (docs/mpi.md): run without it"
            )))
        };
        if !self.synchronised() {
            return Err(SimError::InvalidConfig(
                "a simulation is shared among ranks at the end of a cycle of time steps only"
                    .into(),
            ));
        }
        if self.sink_params.is_some() || !self.sinks.is_empty() {
            return refuse("sinks");
        }
        if !self.collisionless.is_empty() {
            return refuse("collisionless particles");
        }
        if self.config.split != crate::tree::SplitRule::Midpoint {
            return refuse("a tree split rule other than midpoint ([tree] split)");
        }
        if self.config.leaf_size != DEFAULT_LEAF_SIZE {
            return refuse("a tree leaf size other than the default ([tree] leaf_size)");
        }
        if self.domains.is_some() || self.parts.is_some() {
            return Err(SimError::InvalidConfig(
                "the simulation is already shared among ranks".into(),
            ));
        }
        let (n, size) = (self.particles.len(), comm.size());
        if n < size {
            return Err(SimError::InvalidConfig(format!(
                "{n} particles cannot be shared among {size} ranks: run on fewer ranks, or with more particles"
            )));
        }
        let slots = crate::domain::even_slots(n, size);
        let mut values = Vec::with_capacity(slots[comm.rank()].len() * Particles::PACKED);
        for i in slots[comm.rank()].clone() {
            self.particles.pack(i, &mut values);
        }
        self.particles = Particles::from_packed(&values);
        self.tree = crate::tree::Tree::build(&[], 1, self.config.split, self.boundary).0;
        // A cycle's start sets every particle's block state afresh.
        if let crate::integrate::Scheme::Blocks(b) = &mut self.scheme {
            b.clear_particles();
        }
        self.parts = Some(Parts {
            comm,
            slots,
            tip: None,
            stats: HaloStats::default(),
            busy_at_window: 0.0,
            rebalance: DEFAULT_REBALANCE,
            cuts: 0,
            window: 0,
        });
        Ok(self)
    }

    /// In the distributed form, the whole simulation gathered: on rank 0 every particle
    /// in the global order (what one process holds), on the other ranks none. None
    /// outside the distributed form (the simulation is whole). For writing snapshots and
    /// checkpoints. Collective.
    pub fn gathered(&mut self) -> Option<Simulation> {
        let parts = self.parts.as_ref()?;
        let comm = &*parts.comm;
        let p = &self.particles;
        let mut send = vec![Vec::new(); comm.size()];
        send[0].reserve(p.len() * Particles::PACKED);
        for i in 0..p.len() {
            p.pack(i, &mut send[0]);
        }
        let got = comm.all_to_all(&send);
        drop(send);
        let own = std::mem::take(&mut self.particles);
        let mut whole = self.clone();
        self.particles = own;
        whole.parts = None;
        whole.particles = Particles::from_packed(&got.concat());
        Some(whole)
    }

    /// The tree built in parts at a step's start, the particles moved to their new ranks
    /// with `v_half` and `u_half` (empty or one per particle), returned in the new order.
    pub(crate) fn rebuild_in_parts(
        &mut self,
        v_half: Vec<[f64; 3]>,
        u_half: Vec<f64>,
    ) -> (Vec<[f64; 3]>, Vec<f64>) {
        let with_u = !u_half.is_empty();
        let width = 3 + with_u as usize;
        let rest = self.rebuild_in_parts_with(width, |i, out| {
            out.extend_from_slice(&v_half[i]);
            if with_u {
                out.push(u_half[i]);
            }
        });
        let v_half = rest.chunks(width).map(|c| [c[0], c[1], c[2]]).collect();
        let u_half = match with_u {
            true => rest.chunks(width).map(|c| c[3]).collect(),
            false => Vec::new(),
        };
        (v_half, u_half)
    }

    /// The tree built in parts, the particles moved to their new ranks with `width` more
    /// values each (`carry(i, out)` of the particle now at `i`), which are returned in the
    /// particles' new order. Collective.
    pub(crate) fn rebuild_in_parts_with(
        &mut self,
        width: usize,
        carry: impl Fn(usize, &mut Vec<f64>),
    ) -> Vec<f64> {
        let t0 = Instant::now();
        let parts = self.parts.as_mut().expect("the distributed form");
        let mut carried = Vec::with_capacity(self.particles.len() * width);
        for i in 0..self.particles.len() {
            carry(i, &mut carried);
        }
        parts.tip = None;
        let comm = &*parts.comm;
        // The domains cut again by the work measured since the window began (it begins
        // again after a cut, and every WINDOW builds).
        let busy = parts.stats.busy - parts.busy_at_window;
        let cost: Vec<f64> = (self.particles.n_neighbours.iter())
            .map(|&k| (k as u64 + crate::domain::WORK_PER_PARTICLE) as f64)
            .collect();
        parts.window += 1;
        let cuts_before = parts.cuts;
        if let Some(new) = cut_by_work(comm, &parts.slots, busy, &cost, parts.rebalance) {
            let stride = Particles::PACKED + width;
            let want: Vec<u32> = new[comm.rank()].clone().map(|i| i as u32).collect();
            let values = fetch(comm, &parts.slots, &want, stride, |i, out| {
                self.particles.pack(i, out);
                out.extend_from_slice(&carried[i * width..(i + 1) * width]);
            });
            self.particles = Particles::from_packed_strided(&values, stride);
            carried = (values.chunks(stride))
                .flat_map(|v| v[Particles::PACKED..].iter().copied())
                .collect();
            parts.slots = new;
            parts.cuts += 1;
        }
        if parts.window >= WINDOW || parts.cuts > cuts_before {
            (parts.busy_at_window, parts.window) = (parts.stats.busy, 0);
        }
        let (tip, own, rest) = migrate(comm, &parts.slots, &self.particles, &carried, width);
        drop(carried);
        parts.slots = tip.slots.clone();
        parts.tip = Some(tip);
        self.particles = own;
        self.timers.tree += t0.elapsed();
        rest
    }

    /// [`Self::rebuild_in_parts_with`] carrying the block scheme's per-particle state.
    pub(crate) fn rebuild_in_parts_blocks(&mut self, b: &mut BlockState) {
        let width = b.carried_width();
        let rest = self.rebuild_in_parts_with(width, |i, out| b.pack_particle(i, out));
        b.unpack_particles(&rest, width);
    }

    /// The first forces in the distributed form: the tree built in parts and the passes
    /// over every particle ([`Simulation::compute_forces`]'s). Collective.
    pub(crate) fn compute_forces_in_parts(&mut self) -> Result<(), SimError> {
        self.rebuild_in_parts_with(0, |_, _| {});
        self.force_stage_in_parts(None, StepSpan::None)
    }

    /// `f` on this rank's [`Rank`], which holds the particles meanwhile (the simulation's
    /// `particles` and `parts` are out of it during the call).
    fn with_rank<T>(&mut self, f: impl FnOnce(&mut Simulation, &mut Rank) -> T) -> T {
        let mut parts = self.parts.take().expect("the distributed form");
        let tip = parts.tip.take().expect("the tree is built before a pass");
        let mut rank = Rank {
            comm: &*parts.comm,
            boundary: self.boundary,
            tip,
            own: std::mem::take(&mut self.particles),
            stats: std::cell::Cell::new(parts.stats),
        };
        let out = f(self, &mut rank);
        parts.stats = rank.stats.get();
        self.particles = rank.own;
        parts.tip = Some(rank.tip);
        self.parts = Some(parts);
        out
    }

    /// The force stage of the distributed form for the particles of `blocks`' active set
    /// (all if None), with the block scheme's state: density on the rank's essential tree,
    /// the EOS and the viscosity switch on its own particles, the hydrodynamic forces, then
    /// gravity on its locally essential tree; as [`Simulation::compute_forces_active`].
    pub(crate) fn force_stage_in_parts(
        &mut self,
        blocks: Option<(&ActiveSet, &mut BlockState)>,
        span: StepSpan,
    ) -> Result<(), SimError> {
        self.with_rank(|sim, rank| sim.passes_on(rank, blocks, span))
    }

    fn passes_on(
        &mut self,
        rank: &mut Rank,
        blocks: Option<(&ActiveSet, &mut BlockState)>,
        span: StepSpan,
    ) -> Result<(), SimError> {
        let (active, mut blocks) = match blocks {
            Some((set, b)) => (Some(set), Some(b)),
            None => (None, None),
        };
        let (time, step) = (self.time, self.step);
        let failed = |why: String| SimError::Distributed { why, time, step };
        let t0 = Instant::now();
        let cfg = self.config;
        let switch = cfg.viscosity.and_then(|v| v.switch);
        let div_old = switch
            .filter(|_| span != StepSpan::None)
            .map(|_| rank.own.div_v.clone());
        let adaptive = matches!(self.gravity, Some(g) if g.adaptive_softening);
        let (report, counts, sums) = with_kernel!(
            cfg.kernel,
            K,
            rank.density_with::<K>(&cfg.density, active, adaptive)
        )
        .map_err(failed)?;
        self.last_density = combine_reports(rank.comm, (report, counts));
        apply_eos(&mut rank.own, &cfg.eos);
        if let (Some(sw), Some(div_old)) = (switch, div_old) {
            let b = blocks.as_deref();
            advance_switch(&mut rank.own, sw, &div_old, active, span, b);
        }
        let fresh = fresh_corrections(&rank.own, self.gravity, sums, active, &mut blocks);
        let zeta: Option<&[f64]> = match (blocks.as_deref(), adaptive) {
            (Some(b), true) => Some(&b.zeta),
            _ => fresh.as_deref(),
        };
        let bounded = pressure_terms(&rank.own, zeta, cfg.external_pressure);
        let extra = bounded.as_deref().or(zeta);
        let t1 = Instant::now();
        self.timers.density += t1 - t0;
        let rate = blocks.as_deref().map_or(Vec::new(), BlockState::step_rates);
        let with_rates = active.map(|set| (set, &rate[..]));
        let rate_nb = with_kernel!(
            cfg.kernel,
            K,
            rank.forces_with::<K>(cfg.viscosity.as_ref(), with_rates, extra)
        )
        .map_err(failed)?;
        if let (Some(set), Some(b)) = (active, blocks) {
            b.keep_rate_neighbours(set, rate_nb);
        }
        let t2 = Instant::now();
        self.timers.force += t2 - t1;
        if let Some(g) = self.gravity {
            let eps = self.gas_softening_of(&g, &rank.own);
            let solved = rank.gravity(&g.params, &eps, active);
            self.timers.gravity += t2.elapsed();
            let res = solved.map_err(|why| SimError::Gravity { why, time, step })?;
            let p = &mut rank.own;
            for i in (0..p.len()).filter(|&i| active.is_none_or(|a| a.mask[i])) {
                for k in 0..3 {
                    p.acc[i][k] += res.acc[i][k];
                }
                p.pot[i] = res.pot[i];
            }
        }
        Ok(())
    }

    /// The adaptive softening's correction term of every own particle
    /// ([`crate::gravity::adaptive::correction_terms`]) over the pairs on this rank's
    /// essential tree. Collective.
    pub(crate) fn correction_terms_in_parts(&mut self, g: f64) -> Result<Vec<f64>, SimError> {
        use crate::gravity::adaptive::{correction_from_sums, dphi_dh_sums};
        let (time, step) = (self.time, self.step);
        self.with_rank(|_, rank| {
            let mass = rank.own.mass.clone();
            let sums = rank.symmetric_pass(None, &mass, |tree, pos, h, m, t| {
                dphi_dh_sums(tree, pos, m, h, Some(t))
            })?;
            Ok(correction_from_sums(&rank.own, g, &sums))
        })
        .map_err(|why| SimError::Distributed { why, time, step })
    }

    /// [`crate::integrate::blocks::neighbour_max_rate`] of every own particle over the
    /// pairs on this rank's essential tree (`rate` one per own particle). Collective.
    pub(crate) fn neighbour_max_rate_in_parts(
        &mut self,
        rate: &[f64],
    ) -> Result<Vec<f64>, SimError> {
        use crate::integrate::blocks::neighbour_max_rate_of;
        let (time, step) = (self.time, self.step);
        self.with_rank(|_, rank| {
            rank.symmetric_pass(None, rate, |tree, pos, h, r, t| {
                neighbour_max_rate_of(tree, pos, h, r, Some(t))
            })
        })
        .map_err(|why| SimError::Distributed { why, time, step })
    }

    /// The largest of every rank's `x` (`x` itself outside the distributed form).
    /// Collective in the distributed form.
    pub(crate) fn max_everywhere(&self, x: f64) -> f64 {
        match &self.parts {
            None => x,
            Some(p) => p.comm.all_gather(&[x]).into_iter().fold(x, f64::max),
        }
    }

    /// The first rank's `here` that is given (a time step's collapse: its length, the
    /// particle's id and h). Collective in the distributed form.
    pub(crate) fn first_everywhere(
        &self,
        here: Option<(f64, u64, f64)>,
    ) -> Option<(f64, u64, f64)> {
        let Some(p) = &self.parts else {
            return here;
        };
        let (dt, id, h) = here.unwrap_or((0.0, 0, 0.0));
        let mine = [here.is_some() as u8 as f64, dt, f64::from_bits(id), h];
        p.comm
            .all_gather(&mine)
            .chunks(4)
            .find(|v| v[0] != 0.0)
            .map(|v| (v[1], v[2].to_bits(), v[3]))
    }

    /// The smallest of every rank's `x` (`x` itself outside the distributed form).
    /// Collective in the distributed form.
    pub(crate) fn min_everywhere(&self, x: f64) -> f64 {
        match &self.parts {
            None => x,
            Some(p) => p.comm.all_gather(&[x]).into_iter().fold(x, f64::min),
        }
    }

    /// The sum of every rank's count `k` (exact below 2^53). Collective in the distributed
    /// form.
    pub(crate) fn count_everywhere(&self, k: u64) -> u64 {
        match &self.parts {
            None => k,
            Some(p) => p
                .comm
                .all_gather(&[k as f64])
                .iter()
                .map(|&v| v as u64)
                .sum(),
        }
    }

    /// The global step's limit from every rank's particles: the smallest step, and the id
    /// and h of the particle that sets it (the first in the global order). Collective in
    /// the distributed form.
    pub(crate) fn timestep_everywhere(&self, (dt, i): (f64, usize)) -> (f64, u64, f64) {
        let p = &self.particles;
        let (id, h) = (
            p.id.get(i).copied().unwrap_or(0),
            p.h.get(i).copied().unwrap_or(0.0),
        );
        let Some(parts) = &self.parts else {
            return (dt, id, h);
        };
        // The id's bits travel as an f64's.
        let all = parts.comm.all_gather(&[dt, f64::from_bits(id), h]);
        all.chunks(3).map(|v| (v[0], v[1].to_bits(), v[2])).fold(
            (f64::INFINITY, 0, 0.0),
            |best, v| match v.0 < best.0 {
                true => v,
                false => best,
            },
        )
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::domain::ThreadRanks;

    /// Two ranks of 50 particles each, of equal cost, the first three times as busy: the
    /// cut moves to where the work before it is half the total (2 of 4: 2 / (3/50) = 33.3
    /// particles, the first slot after them is 34); within the threshold, no cut.
    #[test]
    fn the_cut_by_work_halves_the_measured_work() {
        let slots = [0..50, 50..100];
        let cut = |busy: [f64; 2], rebalance: f64| {
            ThreadRanks::run(2, |comm| {
                let r = comm.rank();
                cut_by_work(comm, &slots, busy[r], &[1.0; 50], rebalance)
            })
        };
        for new in cut([3.0, 1.0], 1.1) {
            assert_eq!(new, Some(vec![0..34, 34..100]));
        }
        for new in cut([1.0, 3.0], 1.1) {
            assert_eq!(new, Some(vec![0..67, 67..100]));
        }
        for new in cut([1.05, 1.0], 1.1) {
            assert_eq!(new, None);
        }
        // Nothing measured: no cut.
        for new in cut([0.0, 0.0], 1.0) {
            assert_eq!(new, None);
        }
    }
}
