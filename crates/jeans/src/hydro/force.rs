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
use crate::neighbours::{image_shift, nodes_within};
use crate::tree::{PairVisitor, Tree};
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
/// dual-tree walk ([`Tree::mutual_walk`]) and applied to both particles with opposite signs;
/// the pairs are found as [`crate::neighbours::SymmetricSearch`] finds them, on positions and
/// supports held as struct of arrays so that the distance tests are branch-free.
pub fn compute_hydro_forces<K: Kernel>(
    tree: &Tree,
    p: &mut Particles,
    viscosity: Option<&ViscosityParams>,
    extra: Option<&[f64]>,
) {
    let n = p.len();
    let balsara_on = matches!(viscosity, Some(v) if v.balsara);
    let pterm = |p: &Particles, i: usize| p.pressure[i] / (p.omega[i] * p.rho[i] * p.rho[i]);
    let visitor = {
        let p = &*p;
        // Everything the pair loop reads about a partner, in one record; positions and
        // supports, which the tests read, by coordinate.
        let gas: Vec<Gas> = (0..n)
            .into_par_iter()
            .map(|i| Gas {
                v: p.vel[i],
                m: p.mass[i],
                hinv: 1.0 / (SUPPORT * p.h[i]),
                fterm: pterm(p, i) + extra.map_or(0.0, |e| e[i] / p.omega[i]),
                c: p.sound_speed[i],
                rho: p.rho[i],
                fswitch: if balsara_on {
                    balsara(p.div_v[i], p.curl_v[i], p.sound_speed[i], p.h[i])
                } else {
                    1.0
                },
            })
            .collect();
        HydroPairs::<K> {
            x: [0, 1, 2].map(|k| p.pos.par_iter().map(|x| x[k]).collect()),
            support2: p.h.par_iter().map(|&h| (SUPPORT * h).powi(2)).collect(),
            gas,
            visc: viscosity.copied(),
            kernel: std::marker::PhantomData,
        }
    };
    let mut out = vec![Acc::default(); n];
    tree.mutual_walk(&visitor, &mut out);
    let du: Vec<(f64, f64)> = (0..n)
        .into_par_iter()
        .map(|i| {
            let o = &out[i];
            (
                pterm(p, i) * o.du_p + o.du_visc,
                o.vsig.max(2.0 * p.sound_speed[i]),
            )
        })
        .collect();
    for (i, (o, (du_dt, v_sig))) in out.iter().zip(du).enumerate() {
        p.acc[i] = o.acc;
        p.du_dt[i] = du_dt;
        p.v_sig[i] = v_sig;
    }
}

/// What the pair loop reads about a particle besides position and support (72 bytes).
#[derive(Clone, Copy, Debug)]
struct Gas {
    v: [f64; 3],
    m: f64,
    hinv: f64,
    /// The momentum equation's factor: `P/(Omega rho^2)`, plus `extra / Omega` with adaptive
    /// softening.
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

struct HydroPairs<K> {
    /// Positions and `(SUPPORT h)^2` by coordinate, tree order: the pair tests' data.
    x: [Vec<f64>; 3],
    support2: Vec<f64>,
    gas: Vec<Gas>,
    visc: Option<ViscosityParams>,
    kernel: std::marker::PhantomData<K>,
}

/// Partners of one particle tested per block in the leaf loops (a stack buffer).
const BLOCK: usize = 16;

impl<K: Kernel> HydroPairs<K> {
    /// One pair: `d = x_a - x_b`, both sides updated. Branch-free: for a receding pair
    /// `w = 0`, so the viscous terms add exact zeros.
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
        oa.vsig = if vsig > oa.vsig { vsig } else { oa.vsig };
        ob.vsig = if vsig > ob.vsig { vsig } else { ob.vsig };
        if let Some(vp) = self.visc {
            // Monaghan 1997 eq. 4.8 form: Pi_ab = -(alpha/2) v_sig w_ab / rho_ab, zero unless
            // approaching (w < 0).
            let alpha = vp.alpha * 0.5 * (ga.fswitch + gb.fswitch);
            let pi = -alpha * vsig * w / (ga.rho + gb.rho);
            let gbar = 0.5 * (wa + wb);
            scal += pi * gbar;
            // Viscous heating, shared equally: du_a = du_b = 1/2 m Pi v_ab . grad W.
            let heat = 0.5 * pi * gbar * vdotr;
            oa.du_visc += gb.m * heat;
            ob.du_visc += ga.m * heat;
        }
        let sa = gb.m * scal;
        let sb = ga.m * scal;
        for k in 0..3 {
            oa.acc[k] -= sa * d[k];
            ob.acc[k] += sb * d[k];
        }
    }

    /// Particle `i` (at `xi`, image-shifted) against the particles `js` (ascending, all
    /// after `i` in the accumulation order), whose accumulators are `out_js`: the squared
    /// distances and the test `r < SUPPORT max(h_i, h_j)` branch-free per block, then the
    /// pairs that pass, in order.
    #[inline(always)]
    fn one_against(
        &self,
        i: usize,
        xi: [f64; 3],
        js: std::ops::Range<usize>,
        oi: &mut Acc,
        out_js: &mut [Acc],
        min_image: Option<&crate::boundary::Boundary>,
    ) {
        let [x, y, z] = &self.x;
        let s2i = self.support2[i];
        let gi = &self.gas[i];
        let mut start = js.start;
        while start < js.end {
            let end = (start + BLOCK).min(js.end);
            let mut hits = [0u32; BLOCK];
            let mut nh = 0;
            for j in start..end {
                let mut d = [xi[0] - x[j], xi[1] - y[j], xi[2] - z[j]];
                if let Some(b) = min_image {
                    d = b.separation(d, [0.0; 3]);
                }
                let r2 = d[0] * d[0] + d[1] * d[1] + d[2] * d[2];
                let s2j = self.support2[j];
                let lim = if s2j > s2i { s2j } else { s2i };
                hits[nh] = j as u32;
                nh += (r2 < lim) as usize;
            }
            for &j in &hits[..nh] {
                let j = j as usize;
                let mut d = [xi[0] - x[j], xi[1] - y[j], xi[2] - z[j]];
                if let Some(b) = min_image {
                    d = b.separation(d, [0.0; 3]);
                }
                let r2 = d[0] * d[0] + d[1] * d[1] + d[2] * d[2];
                self.interact(gi, &self.gas[j], d, r2, oi, &mut out_js[j - js.start]);
            }
            start = end;
        }
    }
}

impl<K: Kernel> PairVisitor for HydroPairs<K> {
    type Acc = Acc;

    #[inline(always)]
    fn interacts(&self, tree: &Tree, a: usize, b: usize) -> bool {
        nodes_within(tree, a, b)
    }

    fn leaf_self(&self, tree: &Tree, a: usize, out: &mut [Acc]) {
        let na = &tree.nodes[a];
        let rg = na.range();
        // Shift zero when the leaf and its reach fit in half the box; else minimum images.
        let min_image = image_shift(tree, na, na)
            .is_none()
            .then_some(&tree.boundary);
        for i in rg.clone() {
            let xi = [self.x[0][i], self.x[1][i], self.x[2][i]];
            let (lo, hi) = out.split_at_mut(i + 1 - rg.start);
            let oi = &mut lo[i - rg.start];
            self.one_against(i, xi, i + 1..rg.end, oi, hi, min_image);
        }
    }

    fn leaf_pair(&self, tree: &Tree, a: usize, b: usize, out_a: &mut [Acc], out_b: &mut [Acc]) {
        let (na, nb) = (&tree.nodes[a], &tree.nodes[b]);
        let (s, min_image) = match image_shift(tree, na, nb) {
            Some(s) => (s, None),
            None => ([0.0; 3], Some(&tree.boundary)),
        };
        let reach2 = (SUPPORT * nb.h_max).powi(2);
        for (i, oi) in na.range().zip(out_a.iter_mut()) {
            // d = x_i - (x_j + s)
            let xi = [
                self.x[0][i] - s[0],
                self.x[1][i] - s[1],
                self.x[2][i] - s[2],
            ];
            // Skip b's particles at once when i is out of reach of b's box (most i of a leaf
            // pair that touches only at a corner); with minimum images test them all.
            if min_image.is_none() {
                let mut g2 = 0.0;
                for k in 0..3 {
                    let g = nb.lo[k] - xi[k];
                    let g = if xi[k] - nb.hi[k] > g {
                        xi[k] - nb.hi[k]
                    } else {
                        g
                    };
                    g2 += if g > 0.0 { g * g } else { 0.0 };
                }
                let s2i = self.support2[i];
                if !(g2 < if s2i > reach2 { s2i } else { reach2 }) {
                    continue;
                }
            }
            self.one_against(i, xi, nb.range(), oi, out_b, min_image);
        }
    }
}
