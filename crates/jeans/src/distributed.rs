//! The SPH passes of the distributed form on one rank (docs/mpi.md): the rank holds only
//! its domain, a contiguous range of the global tree order; the global tree is built in
//! parts, the particles move to where it puts them with all their fields, and the density
//! and force passes run on the rank's essential tree, whose halo brings the other ranks'
//! particles that its searches reach. Each rank's particles get the bits one process gives
//! them (`tests/halo.rs`).
//!
//! Gravity runs on the rank's locally essential tree
//! ([`crate::gravity::fmm::fmm_gravity_in_parts`]). Not yet here: the adaptive softening's
//! correction term, and the rest of a step (time steps, kick and drift, outputs); runs use
//! the replicated form ([`crate::domain`]).

use crate::boundary::Boundary;
use crate::domain::Communicator;
use crate::gravity::fmm::{fmm_gravity_in_parts, GravityParams, PartsGravity};
use crate::hydro::density::{
    compute_density_counted, first_searches, DensityCounts, DensityParams, DensityReport,
    GROUP_SIZE,
};
use crate::hydro::force::{compute_hydro_forces_active, ActiveForces, WALK_LEAF};
use crate::hydro::viscosity::ViscosityParams;
use crate::kernel::{Kernel, SUPPORT};
use crate::tree::distributed::{build_midpoint_in_parts, fetch, Part, TreeInParts};
use crate::tree::essential::{essential_tree, symmetric_searches, Essential, Reach, Searches};
use crate::tree::{ActiveSet, DEFAULT_LEAF_SIZE};
use crate::Particles;
use std::ops::Range;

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
            let out =
                compute_density_counted::<K>(&ess.tree, &mut local, params, Some(&mask), None);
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
            return Ok(out);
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
        self.tip.update_h_max(&self.own.h);
        let bare = self.bare();
        let own = &self.own;
        let rate_of = |i: usize| active.map_or(0.0, |(_, r)| r[i]);
        // Position, velocity, mass, h, rho, Omega, P, c_s, div v, curl v, alpha, rate.
        const W: usize = 16;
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
            out.extend([own.alpha[i], rate_of(i)]);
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
            let mut h = ess.halo.chunks(W);
            let mut buf = Vec::with_capacity(W);
            for l in 0..m {
                let v: &[f64] = if ess.own.contains(&l) {
                    buf.clear();
                    pack(l - ess.own.start, &mut buf);
                    &buf
                } else {
                    h.next().expect("a halo particle's values")
                };
                local.pos[l] = [v[0], v[1], v[2]];
                local.vel[l] = [v[3], v[4], v[5]];
                (local.mass[l], local.h[l], local.rho[l], local.omega[l]) =
                    (v[6], v[7], v[8], v[9]);
                (local.pressure[l], local.sound_speed[l]) = (v[10], v[11]);
                (local.div_v[l], local.curl_v[l], local.alpha[l]) = (v[12], v[13], v[14]);
                rate[l] = v[15];
            }
            let mask = targets(&ess, active.map(|a| a.0));
            let set = ActiveForces {
                set: &mask,
                rate: &rate,
            };
            let rates = compute_hydro_forces_active::<K>(
                &ess.tree,
                &mut local,
                viscosity,
                None,
                Some(&set),
                false,
            );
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
        self.stats.set(st);
        Ok(out)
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

/// The targets on an essential tree: its own particles, the `active` ones (over `own`).
fn targets(ess: &Essential, active: Option<&ActiveSet>) -> ActiveSet {
    let o = ess.own.clone();
    ActiveSet::new(
        (0..ess.slot.len())
            .map(|l| o.contains(&l) && active.is_none_or(|a| a.mask[l - o.start]))
            .collect(),
    )
}
