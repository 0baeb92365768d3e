//! Hydrodynamic accelerations and the energy equation.
//!
//! Momentum: the symmetric grad-h form (Springel & Hernquist 2002 eq. 7; Price 2012 eq. 43)
//! `dv_a/dt = -sum_b m_b [P_a/(Omega_a rho_a^2) grad_a W_ab(h_a) + P_b/(Omega_b rho_b^2) grad_a W_ab(h_b)]`,
//! whose pair terms are equal and opposite and central, so linear and angular momentum are
//! conserved to round-off. Energy: `du_a/dt = P_a/(Omega_a rho_a^2) sum_b m_b v_ab . grad_a W_ab(h_a)`
//! (Price 2012 eq. 44). Shocks: the viscosity of [`super::viscosity`].

use super::eos::EquationOfState;
use super::viscosity::{balsara, ViscosityParams};
use crate::kernel::{Kernel, SUPPORT};
use crate::neighbours::{SphPairs, SymmetricSearch};
use crate::tree::Tree;
use crate::Particles;
use rayon::prelude::*;

/// Sets `pressure` and `sound_speed` from the EOS (and `u` for EOSs that fix it).
pub fn apply_eos(p: &mut Particles, eos: &EquationOfState) {
    let out: Vec<(f64, f64)> = p
        .rho
        .par_iter()
        .zip(p.u.par_iter())
        .map(|(&rho, &u)| eos.pressure_and_sound_speed(rho, u))
        .collect();
    for (i, (pr, c)) in out.into_iter().enumerate() {
        p.pressure[i] = pr;
        p.sound_speed[i] = c;
    }
    if !eos.evolves_internal_energy() {
        for i in 0..p.len() {
            p.u[i] = eos.internal_energy(p.rho[i], p.u[i]);
        }
    }
}

/// Computes `acc`, `du_dt` and `v_sig` for every particle (tree order). Needs density,
/// `omega`, `pressure`, `sound_speed`, `div_v`, `curl_v` and the tree's `h_max`.
/// With `viscosity = None` the gas is inviscid. `extra`, if given, is added to
/// `P_a / rho_a^2` in the momentum equation only (not in the energy equation): the adaptive
/// softening's correction term `G zeta_a / 2` ([`crate::gravity::adaptive`]), which has the
/// same grad-h pair form.
///
/// Each interacting pair (`r < 2 max(h_a, h_b)`) is evaluated once by the symmetric
/// dual-tree walk ([`Tree::mutual_walk`]) and applied to both particles with opposite signs.
pub fn compute_hydro_forces<K: Kernel>(
    tree: &Tree,
    p: &mut Particles,
    viscosity: Option<&ViscosityParams>,
    extra: Option<&[f64]>,
) {
    let n = p.len();
    let fswitch: Vec<f64> = match viscosity {
        Some(v) if v.balsara => (0..n)
            .map(|i| balsara(p.div_v[i], p.curl_v[i], p.sound_speed[i], p.h[i]))
            .collect(),
        _ => vec![1.0; n],
    };
    // Everything the pair loop reads about a particle, in one record.
    let gas: Vec<Gas> = (0..n)
        .map(|i| Gas {
            x: p.pos[i],
            v: p.vel[i],
            m: p.mass[i],
            hinv: 1.0 / (SUPPORT * p.h[i]),
            support2: (SUPPORT * p.h[i]).powi(2),
            pterm: p.pressure[i] / (p.omega[i] * p.rho[i] * p.rho[i]),
            fterm: p.pressure[i] / (p.omega[i] * p.rho[i] * p.rho[i])
                + extra.map_or(0.0, |e| e[i] / p.omega[i]),
            c: p.sound_speed[i],
            rho: p.rho[i],
            fswitch: fswitch[i],
        })
        .collect();
    let mut out = vec![
        Acc {
            vsig: 0.0,
            ..Acc::default()
        };
        n
    ];
    let visitor = HydroPairs::<K> {
        gas: &gas,
        visc: viscosity.copied(),
        kernel: std::marker::PhantomData,
    };
    tree.mutual_walk(&SymmetricSearch(&visitor), &mut out);
    for (i, o) in out.into_iter().enumerate() {
        p.acc[i] = o.acc;
        p.du_dt[i] = gas[i].pterm * o.du_p + o.du_visc;
        p.v_sig[i] = o.vsig.max(2.0 * gas[i].c);
    }
}

#[derive(Clone, Copy, Debug)]
struct Gas {
    x: [f64; 3],
    v: [f64; 3],
    m: f64,
    hinv: f64,
    support2: f64,
    /// `P/(Omega rho^2)`, the energy equation's factor.
    pterm: f64,
    /// The momentum equation's factor: `pterm`, plus `extra / Omega` with adaptive softening.
    fterm: f64,
    c: f64,
    rho: f64,
    fswitch: f64,
}

#[derive(Clone, Copy, Debug, Default)]
struct Acc {
    acc: [f64; 3],
    /// `sum_b m_b v_ab . grad_a W_ab(h_a)`, multiplied by `P_a/(Omega_a rho_a^2)` at the end.
    du_p: f64,
    du_visc: f64,
    vsig: f64,
}

struct HydroPairs<'a, K> {
    gas: &'a [Gas],
    visc: Option<ViscosityParams>,
    kernel: std::marker::PhantomData<K>,
}

impl<K: Kernel> HydroPairs<'_, K> {
    /// One pair: `d = x_a - x_b`, both sides updated.
    #[inline(always)]
    fn interact(&self, ga: &Gas, gb: &Gas, d: [f64; 3], r2: f64, oa: &mut Acc, ob: &mut Acc) {
        let rr = r2.sqrt();
        let wa = K::grad_over_r_hinv(rr, ga.hinv);
        let wb = K::grad_over_r_hinv(rr, gb.hinv);
        let v = [ga.v[0] - gb.v[0], ga.v[1] - gb.v[1], ga.v[2] - gb.v[2]];
        let vdotr = v[0] * d[0] + v[1] * d[1] + v[2] * d[2];
        // Pressure part; the bracket is symmetric in a <-> b.
        let mut scal = ga.fterm * wa + gb.fterm * wb;
        oa.du_p += gb.m * vdotr * wa;
        ob.du_p += ga.m * vdotr * wb;
        let w = if vdotr < 0.0 { vdotr / rr } else { 0.0 };
        let beta = self.visc.map_or(3.0, |vp| vp.beta);
        let vsig = ga.c + gb.c - beta * w;
        oa.vsig = oa.vsig.max(vsig);
        ob.vsig = ob.vsig.max(vsig);
        if let Some(vp) = self.visc {
            if w < 0.0 {
                // Monaghan 1997 eq. 4.8 form: Pi_ab = -(alpha/2) v_sig w_ab / rho_ab.
                let alpha = vp.alpha * 0.5 * (ga.fswitch + gb.fswitch);
                let pi = -alpha * vsig * w / (ga.rho + gb.rho);
                let gbar = 0.5 * (wa + wb);
                scal += pi * gbar;
                // Viscous heating, shared equally: du_a = du_b = 1/2 m Pi v_ab . grad W.
                let heat = 0.5 * pi * gbar * vdotr;
                oa.du_visc += gb.m * heat;
                ob.du_visc += ga.m * heat;
            }
        }
        let sa = gb.m * scal;
        let sb = ga.m * scal;
        for k in 0..3 {
            oa.acc[k] -= sa * d[k];
            ob.acc[k] += sb * d[k];
        }
    }
}

impl<K: Kernel> SphPairs for HydroPairs<'_, K> {
    type Acc = Acc;

    #[inline(always)]
    fn position(&self, i: usize) -> [f64; 3] {
        self.gas[i].x
    }

    #[inline(always)]
    fn support2(&self, i: usize) -> f64 {
        self.gas[i].support2
    }

    #[inline(always)]
    fn pair(&self, i: usize, j: usize, d: [f64; 3], r2: f64, oi: &mut Acc, oj: &mut Acc) {
        self.interact(&self.gas[i], &self.gas[j], d, r2, oi, oj);
    }
}
