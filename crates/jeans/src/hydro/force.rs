//! Hydrodynamic accelerations and the energy equation.
//!
//! Momentum: the symmetric grad-h form (Springel & Hernquist 2002 eq. 7; Price 2012 eq. 43)
//! `dv_a/dt = -sum_b m_b [P_a/(Omega_a rho_a^2) grad_a W_ab(h_a) + P_b/(Omega_b rho_b^2) grad_a W_ab(h_b)]`,
//! whose pair terms are equal and opposite and central, so linear and angular momentum are
//! conserved to round-off. Energy: `du_a/dt = P_a/(Omega_a rho_a^2) sum_b m_b v_ab . grad_a W_ab(h_a)`
//! (Price 2012 eq. 44). Shocks: the viscosity of [`super::viscosity`].

use super::eos::EquationOfState;
use super::simd::{hits, Found};
use super::viscosity::{balsara, ViscosityParams};
use crate::arch::{dispatch, load_pairs, load_records, Avx512, Record};
use crate::kernel::{Kernel, SUPPORT};
use crate::neighbours::{image_shift, nodes_within};
use crate::particles::PAR_MIN_LEN;
use crate::tree::{ActiveSet, PairVisitor, Tree};
use crate::Particles;
use rayon::prelude::*;

/// Sets `pressure` and `sound_speed` from the EOS (and `u` for EOSs that fix it).
pub fn apply_eos(p: &mut Particles, eos: &EquationOfState) {
    eos_pressure(p, eos);
    if !eos.evolves_internal_energy() {
        for i in 0..p.len() {
            p.u[i] = eos.internal_energy(p.rho[i], p.u[i]);
        }
    }
}

/// `pressure` and `sound_speed` made anew from `rho` and `u` by the EOS (which, where it
/// fixes `u`, reads only `rho`: so the same values before and after [`apply_eos`]).
pub fn eos_pressure(p: &mut Particles, eos: &EquationOfState) {
    (p.pressure, p.sound_speed) = p
        .rho
        .par_iter()
        .zip(p.u.par_iter())
        .map(|(&rho, &u)| eos.pressure_and_sound_speed(rho, u))
        .unzip();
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
/// supports held as struct of arrays so that the distance tests are branch-free, and the
/// pairs that pass are evaluated in batches of [`pair_force`] (a map the compiler
/// vectorises, on AVX-512 where the CPU has it: [`crate::arch::dispatch!`]) before they are
/// added up in the order found.
pub fn compute_hydro_forces<K: Kernel>(
    tree: &Tree,
    p: &mut Particles,
    viscosity: Option<&ViscosityParams>,
    extra: Option<&[f64]>,
) {
    compute_hydro_forces_active::<K>(tree, p, viscosity, extra, None, false);
}

/// The particles a block time step's force pass is for, and each particle's current step
/// rate `1/dt` (tree order).
pub struct ActiveForces<'a> {
    pub set: &'a ActiveSet,
    pub rate: &'a [f64],
}

/// As [`compute_hydro_forces`], for the active particles only (all if `active` is None):
/// only pairs with an active side are evaluated and only active particles' `acc`, `du_dt`
/// and `v_sig` are written. With an active set it returns, per particle, the largest step
/// rate `1/dt` among its neighbours (zero for inactive particles): the input of the
/// neighbour time-step limiter (Saitoh & Makino 2009). With `consume_vel` the velocities
/// are left empty: read by this pass only (the predicted ones of a global step, whose
/// closing kick sets them).
pub fn compute_hydro_forces_active<K: Kernel>(
    tree: &Tree,
    p: &mut Particles,
    viscosity: Option<&ViscosityParams>,
    extra: Option<&[f64]>,
    active: Option<&ActiveForces>,
    consume_vel: bool,
) -> Vec<f64> {
    // The neighbour step rates only where they are recorded: 8 bytes a particle less.
    match active.is_some_and(|a| !a.rate.is_empty()) {
        true => forces_with::<K, WithRate>(tree, p, viscosity, extra, active, consume_vel),
        false => forces_with::<K, Acc>(tree, p, viscosity, extra, active, consume_vel),
    }
}

/// [`compute_hydro_forces_active`] with the walk's sums `A`.
fn forces_with<K: Kernel, A: Sums>(
    tree: &Tree,
    p: &mut Particles,
    viscosity: Option<&ViscosityParams>,
    extra: Option<&[f64]>,
    active: Option<&ActiveForces>,
    consume_vel: bool,
) -> Vec<f64> {
    let n = p.len();
    let balsara_on = matches!(viscosity, Some(v) if v.balsara);
    let switch_on = matches!(viscosity, Some(v) if v.switch.is_some());
    let pterm = |p: &Particles, i: usize| p.pressure[i] / (p.omega[i] * p.rho[i] * p.rho[i]);
    // A pass for every particle overwrites these: they are freed while the walk's copies of
    // the particle data are held, and made anew from its sums.
    let all = active.is_none();
    if all {
        (p.acc, p.du_dt, p.v_sig) = (Vec::new(), Vec::new(), Vec::new());
    }
    // The positions, velocities, masses (and with viscosity the densities) live in the
    // walk's copies until it ends: moved there, not copied, and moved back.
    let x: [Vec<f64>; 3] = {
        let pos = std::mem::take(&mut p.pos);
        [0, 1, 2].map(|k| pos.par_iter().map(|x| x[k]).collect())
    };
    let (vel, mass) = (std::mem::take(&mut p.vel), std::mem::take(&mut p.mass));
    let visitor = {
        let p = &*p;
        // The pair's alpha is `alpha` times the mean of the two factors: with the switch,
        // each particle's own alpha times 1 (exact), so the pair takes their mean.
        let fswitch = |i: usize| {
            if switch_on {
                p.alpha[i]
            } else if balsara_on {
                balsara(p.div_v[i], p.curl_v[i], p.sound_speed[i], p.h[i])
            } else {
                1.0
            }
        };
        HydroPairs::<K, A> {
            x,
            support2: p.h.par_iter().map(|&h| (SUPPORT * h).powi(2)).collect(),
            gas: Gas {
                rec: (0..n)
                    .into_par_iter()
                    .map(|i| {
                        let v = vel[i];
                        let hsup = SUPPORT * p.h[i];
                        let fterm = pterm(p, i) + extra.map_or(0.0, |e| e[i] / p.omega[i]);
                        let c = p.sound_speed[i];
                        Record([v[0], v[1], v[2], mass[i], 1.0 / hsup, hsup, fterm, c])
                    })
                    .collect(),
                rho_fswitch: match viscosity {
                    Some(_) => (0..n)
                        .into_par_iter()
                        .map(|i| [p.rho[i], fswitch(i)])
                        .collect(),
                    None => Vec::new(),
                },
            },
            visc: viscosity.map(|v| match v.switch {
                Some(_) => ViscosityParams { alpha: 1.0, ..*v },
                None => *v,
            }),
            active: active.map(|a| a.set),
            rate: active.map_or(&[], |a| a.rate),
            kernel: std::marker::PhantomData,
        }
    };
    drop((vel, mass));
    if viscosity.is_some() {
        p.rho = Vec::new();
    }
    let mut out = vec![A::default(); n];
    tree.mutual_walk(&visitor, &mut out);
    // The walk's copies of the particle data are not needed for the sums below: freed, or
    // moved back into the particles (densities, masses, velocities, positions), one array
    // at a time, each source freed as soon as it is read out. The positions come last:
    // made first, beside the records, densities and sums, they were 16 bytes a particle
    // above the walk's own plateau (issue 27); made last they are not.
    let HydroPairs {
        x, support2, gas, ..
    } = visitor;
    let Gas { rec, rho_fswitch } = gas;
    drop(support2);
    if viscosity.is_some() {
        p.rho = rho_fswitch
            .par_iter()
            .with_min_len(PAR_MIN_LEN)
            .map(|r| r[0])
            .collect();
    }
    drop(rho_fswitch);
    p.mass = rec
        .par_iter()
        .with_min_len(PAR_MIN_LEN)
        .map(|r| r.0[M])
        .collect();
    if !consume_vel {
        p.vel = rec
            .par_iter()
            .with_min_len(PAR_MIN_LEN)
            .map(|r| [r.0[VX], r.0[VY], r.0[VZ]])
            .collect();
    }
    drop(rec);
    p.pos = (0..n)
        .into_par_iter()
        .with_min_len(PAR_MIN_LEN)
        .map(|i| [x[0][i], x[1][i], x[2][i]])
        .collect();
    drop(x);
    let is_active = |i: usize| active.is_none_or(|a| a.set.mask[i]);
    let du_dt = |p: &Particles, i: usize, o: &A| pterm(p, i) * o.get().du_p + o.get().du_visc;
    let v_sig = |p: &Particles, i: usize, o: &A| o.get().vsig.max(2.0 * p.sound_speed[i]);
    if all {
        let each = || out.par_iter().enumerate().with_min_len(PAR_MIN_LEN);
        p.acc = out
            .par_iter()
            .with_min_len(PAR_MIN_LEN)
            .map(|o| o.get().acc)
            .collect();
        p.du_dt = each().map(|(i, o)| du_dt(p, i, o)).collect();
        p.v_sig = each().map(|(i, o)| v_sig(p, i, o)).collect();
    } else {
        let du: Vec<(f64, f64)> = (0..n)
            .into_par_iter()
            .map(|i| (du_dt(p, i, &out[i]), v_sig(p, i, &out[i])))
            .collect();
        for (i, (o, (du_dt, v_sig))) in out.iter().zip(du).enumerate() {
            if is_active(i) {
                p.acc[i] = o.get().acc;
                p.du_dt[i] = du_dt;
                p.v_sig[i] = v_sig;
            }
        }
    }
    match active {
        Some(_) => out
            .iter()
            .enumerate()
            .map(|(i, o)| if is_active(i) { o.rate_max() } else { 0.0 })
            .collect(),
        None => Vec::new(),
    }
}

/// What the pair evaluation reads about a particle besides position and support (tree
/// order): one 64-byte record per particle, so that a block of 8 pairs loads 8 cache lines
/// per side and transposes them in registers (AVX-512) instead of gathering each field from
/// its own array (ten gathers per side and block, which took most of this pass's time).
struct Gas {
    rec: Vec<Record>,
    /// `rho` and the Balsara factor, read (and filled) only with viscosity.
    rho_fswitch: Vec<[f64; 2]>,
}

// A particle's fields for the pair evaluation, at the indices VX..C of its record:
// velocity, mass, `1/(SUPPORT h)`, `SUPPORT h`, the momentum equation's factor
// `P/(Omega rho^2)` (plus `extra / Omega` with adaptive softening) and the sound speed.
const VX: usize = 0;
const VY: usize = 1;
const VZ: usize = 2;
const M: usize = 3;
const HINV: usize = 4;
const HSUP: usize = 5;
const FTERM: usize = 6;
const C: usize = 7;

/// One particle of a pair as [`pair_force`] sees it: its record's fields, and with
/// viscosity its density and switch factor.
#[derive(Clone, Copy)]
struct Side {
    v: [f64; 3],
    m: f64,
    /// `1/(SUPPORT h)` and `SUPPORT h`.
    hinv: f64,
    hsup: f64,
    /// The momentum equation's `P/(Omega rho^2)` (plus `extra / Omega`).
    fterm: f64,
    /// Sound speed.
    c: f64,
    rho: f64,
    /// The factor of the pair's alpha: the Balsara factor, the particle's own alpha of the
    /// Cullen–Dehnen switch, or 1.
    fswitch: f64,
}

/// What one pair adds to its two particles a and b.
#[derive(Clone, Copy)]
struct PairForce {
    /// `m_b v_ab . grad_a W_ab(h_a)` and `m_a v_ab . grad_a W_ab(h_b)`: the energy
    /// equation's pressure sums, multiplied by `P/(Omega rho^2)` at the end.
    du_a: f64,
    du_b: f64,
    /// The pair's signal velocity.
    vsig: f64,
    /// Viscous heating of a and of b (zero without viscosity).
    heat_a: f64,
    heat_b: f64,
    /// `m_b S` and `m_a S` for the pair's scalar `S`: `dv_a/dt -= m_b S d`,
    /// `dv_b/dt += m_a S d`.
    acc_a: f64,
    acc_b: f64,
}

/// The pair physics of the force pass, for particles a and b at separation `d = x_a - x_b`,
/// `r^2 = r2 > 0`, with (`VISC`) or without viscosity; `alpha`, `beta` are the viscosity's
/// parameters (`beta` enters the signal velocity either way). Called lane by lane by the
/// 8-pair blocks of [`HydroPairs::evaluate`]; every term is branch-free (a receding pair's
/// `w = 0` makes the viscous terms exact zeros), so that those blocks vectorise.
///
/// - Pressure, symmetric grad-h form (Springel & Hernquist 2002 eq. 7; Price 2012 eq. 43):
///   `S_p = P_a/(Omega_a rho_a^2) F_ab(h_a) + P_b/(Omega_b rho_b^2) F_ab(h_b)` with
///   `grad_a W_ab(h) = F_ab(h) d`, so that `dv_a/dt = -sum_b m_b S d` is equal and opposite
///   in each pair and central.
/// - Energy (Price 2012 eq. 44): `du_a/dt = P_a/(Omega_a rho_a^2) sum_b m_b v_ab .
///   grad_a W_ab(h_a)`; the pair's two sums here.
/// - Signal velocity and viscosity (Monaghan 1997 eqs. 4.7–4.8, [`super::viscosity`]):
///   `v_sig = c_a + c_b - beta w_ab`, with `w_ab = v_ab . d / r` for approaching pairs,
///   else 0, and `Pi_ab = -(alpha_ab/2) v_sig w_ab / rho_ab`,
///   `rho_ab = (rho_a + rho_b)/2`, `alpha_ab = alpha (f_a + f_b)/2` with the switch factors
///   `f` (Balsara 1995; Cullen & Dehnen 2010); it adds `S_v = Pi_ab (F_ab(h_a) +
///   F_ab(h_b))/2` to `S` and heats both particles equally,
///   `du_a = du_b = m/2 Pi_ab v_ab . grad W`.
#[inline(always)]
fn pair_force<K: Kernel, const VISC: bool>(
    a: &Side,
    b: &Side,
    d: [f64; 3],
    r2: f64,
    alpha: f64,
    beta: f64,
) -> PairForce {
    let r = r2.sqrt();
    // One division for 1/r instead of one per kernel gradient and one in w.
    let rinv = 1.0 / r;
    // F_ab(h_a), F_ab(h_b).
    let grad_a = K::grad_over_r_rinv(r, rinv, a.hinv, a.hsup);
    let grad_b = K::grad_over_r_rinv(r, rinv, b.hinv, b.hsup);
    let v = [a.v[0] - b.v[0], a.v[1] - b.v[1], a.v[2] - b.v[2]];
    let vdotr = v[0] * d[0] + v[1] * d[1] + v[2] * d[2];
    // Pressure; the bracket is symmetric in a <-> b.
    let s_pressure = a.fterm * grad_a + b.fterm * grad_b;
    let du_a = b.m * vdotr * grad_a;
    let du_b = a.m * vdotr * grad_b;
    let w = if vdotr < 0.0 { vdotr * rinv } else { 0.0 };
    let vsig = a.c + b.c - beta * w;
    let (mut s, mut heat_a, mut heat_b) = (s_pressure, 0.0, 0.0);
    if VISC {
        let alpha_ab = alpha * 0.5 * (a.fswitch + b.fswitch);
        let pi_ab = -alpha_ab * vsig * w / (a.rho + b.rho);
        let grad_mean = 0.5 * (grad_a + grad_b);
        let s_visc = pi_ab * grad_mean;
        s = s_pressure + s_visc;
        let heat = 0.5 * pi_ab * grad_mean * vdotr;
        heat_a = b.m * heat;
        heat_b = a.m * heat;
    }
    PairForce {
        du_a,
        du_b,
        vsig,
        heat_a,
        heat_b,
        acc_a: b.m * s,
        acc_b: a.m * s,
    }
}

#[derive(Clone, Copy, Debug, Default)]
struct Acc {
    acc: [f64; 3],
    /// `sum_b m_b v_ab . grad_a W_ab(h_a)`, multiplied by `P_a/(Omega_a rho_a^2)` at the end.
    du_p: f64,
    du_visc: f64,
    vsig: f64,
}

/// [`Acc`] and the largest neighbour step rate `1/dt` (block time steps only).
#[derive(Clone, Copy, Debug, Default)]
struct WithRate {
    acc: Acc,
    rate_max: f64,
}

/// A particle's sums in the force walk: [`Acc`], with or without the step rate.
trait Sums: Copy + Default + Send + Sync {
    fn get(&self) -> &Acc;
    fn get_mut(&mut self) -> &mut Acc;
    /// Raises the largest neighbour step rate to `rate` (not recorded: nothing).
    fn raise_rate(&mut self, rate: f64);
    fn rate_max(&self) -> f64;
}

impl Sums for Acc {
    fn get(&self) -> &Acc {
        self
    }
    fn get_mut(&mut self) -> &mut Acc {
        self
    }
    fn raise_rate(&mut self, _: f64) {}
    fn rate_max(&self) -> f64 {
        0.0
    }
}

impl Sums for WithRate {
    fn get(&self) -> &Acc {
        &self.acc
    }
    fn get_mut(&mut self) -> &mut Acc {
        &mut self.acc
    }
    fn raise_rate(&mut self, rate: f64) {
        self.rate_max = self.rate_max.max(rate);
    }
    fn rate_max(&self) -> f64 {
        self.rate_max
    }
}

struct HydroPairs<'a, K, A> {
    /// Positions and `(SUPPORT h)^2` by coordinate, tree order: the pair tests' data.
    x: [Vec<f64>; 3],
    support2: Vec<f64>,
    gas: Gas,
    visc: Option<ViscosityParams>,
    /// Block time steps: the pass is for these particles only...
    active: Option<&'a ActiveSet>,
    /// ...and records each one's largest neighbour step rate (empty: not recorded).
    rate: &'a [f64],
    kernel: std::marker::PhantomData<(K, A)>,
}

/// Nodes of up to this many particles are the force walk's leaves: fewer, larger leaf pairs
/// cost less walk and per-pair-of-leaves set-up than the tree's leaves of ~8, while the
/// branch-free tests stay cheap. `jeans bench sph --n 1000000 --threads 1`, force stage
/// against the density stage of the same run (the same code, as a control for this box's
/// drift): 1.31-1.38 with the tree's leaves, 0.94-1.02 from 24 to 96 (flat), 48 in the middle.
pub const WALK_LEAF: u32 = 48;

/// Partners of one particle tested per block in the leaf loops.
const BLOCK: usize = 16;

/// Pairs that passed the tests, evaluated together once this many may have gathered.
const BATCH: usize = 128;

/// Pairs found by the tests of one leaf (pair) and waiting for evaluation: the particles
/// (tree order), `d = x_i - x_j` and `r^2`; then each pair's contributions to the two
/// sides. One per walk task (the visitor's scratch), reused from leaf call to leaf call.
struct Batch {
    i: [u32; BATCH],
    j: [u32; BATCH],
    d: [[f64; BATCH]; 3],
    r2: [f64; BATCH],
    n: usize,
    /// `m_j scal` and `m_i scal` (the acceleration is `-/+ that times d`), the `du_p` terms,
    /// the viscous heating terms and the signal velocity.
    sa: [f64; BATCH],
    sb: [f64; BATCH],
    pa: [f64; BATCH],
    pb: [f64; BATCH],
    ha: [f64; BATCH],
    hb: [f64; BATCH],
    vsig: [f64; BATCH],
}

impl Batch {
    fn new() -> Self {
        Batch {
            i: [0; BATCH],
            j: [0; BATCH],
            d: [[0.0; BATCH]; 3],
            r2: [0.0; BATCH],
            n: 0,
            sa: [0.0; BATCH],
            sb: [0.0; BATCH],
            pa: [0.0; BATCH],
            pb: [0.0; BATCH],
            ha: [0.0; BATCH],
            hb: [0.0; BATCH],
            vsig: [0.0; BATCH],
        }
    }
}

impl<K: Kernel, A: Sums> HydroPairs<'_, K, A> {
    /// The contributions of every pair of the batch: [`pair_force`] lane by lane over
    /// blocks of 8 pairs, which the compiler vectorises.
    #[inline(always)]
    fn evaluate<const VISC: bool, const WIDE: bool>(&self, bt: &mut Batch, vp: ViscosityParams) {
        let g = &self.gas;
        let n = g.rec.len();
        if n == 0 {
            return;
        }
        let beta = if VISC { vp.beta } else { 3.0 };
        let wide = if WIDE { Avx512::get() } else { None };
        // Whole 8-pair blocks up to the last pair: the entries past `n` hold stale (finite
        // or not) pairs whose results are never applied. Each block loads both sides'
        // fields into local arrays, computes into local arrays and then stores them, so
        // that the compiler vectorises every block 8 wide with no gathers, no scalar
        // remainder and no run-time alias checks.
        for k0 in (0..bt.n.div_ceil(8).min(BATCH / 8)).map(|c| 8 * c) {
            let blk = k0..k0 + 8;
            // The loads assert that the indices are in bounds.
            let ia: &[u32; 8] = bt.i[blk.clone()].try_into().unwrap();
            let ja: &[u32; 8] = bt.j[blk.clone()].try_into().unwrap();
            let (ia, ja) = (ia.map(|i| i as usize), ja.map(|j| j as usize));
            let (fa, fb) = (
                load_records(&g.rec, &ia, wide),
                load_records(&g.rec, &ja, wide),
            );
            let (va, vb) = if VISC {
                (
                    load_pairs(&g.rho_fswitch, &ia, wide),
                    load_pairs(&g.rho_fswitch, &ja, wide),
                )
            } else {
                ([[0.0; 8]; 2], [[0.0; 8]; 2])
            };
            let dx: &[f64; 8] = bt.d[0][blk.clone()].try_into().unwrap();
            let dy: &[f64; 8] = bt.d[1][blk.clone()].try_into().unwrap();
            let dz: &[f64; 8] = bt.d[2][blk.clone()].try_into().unwrap();
            let r2: &[f64; 8] = bt.r2[blk.clone()].try_into().unwrap();
            let mut o = [[0.0f64; 8]; 7];
            for l in 0..8 {
                let side = |f: &[[f64; 8]; 8], v: &[[f64; 8]; 2]| Side {
                    v: [f[VX][l], f[VY][l], f[VZ][l]],
                    m: f[M][l],
                    hinv: f[HINV][l],
                    hsup: f[HSUP][l],
                    fterm: f[FTERM][l],
                    c: f[C][l],
                    rho: v[0][l],
                    fswitch: v[1][l],
                };
                let d = [dx[l], dy[l], dz[l]];
                let t = pair_force::<K, VISC>(
                    &side(&fa, &va),
                    &side(&fb, &vb),
                    d,
                    r2[l],
                    vp.alpha,
                    beta,
                );
                o[0][l] = t.du_a;
                o[1][l] = t.du_b;
                o[2][l] = t.vsig;
                o[3][l] = t.heat_a;
                o[4][l] = t.heat_b;
                o[5][l] = t.acc_a;
                o[6][l] = t.acc_b;
            }
            bt.pa[blk.clone()].copy_from_slice(&o[0]);
            bt.pb[blk.clone()].copy_from_slice(&o[1]);
            bt.vsig[blk.clone()].copy_from_slice(&o[2]);
            if VISC {
                bt.ha[blk.clone()].copy_from_slice(&o[3]);
                bt.hb[blk.clone()].copy_from_slice(&o[4]);
            }
            bt.sa[blk.clone()].copy_from_slice(&o[5]);
            bt.sb[blk].copy_from_slice(&o[6]);
        }
    }

    /// Evaluates the batch (see [`Self::evaluate`]); inlined into the two builds of
    /// [`evaluate_dispatch`], whose AVX-512 one alone passes `WIDE` (the AVX-512 field
    /// loads).
    #[inline(always)]
    fn evaluate_any<const WIDE: bool>(&self, bt: &mut Batch) {
        match self.visc {
            Some(vp) => self.evaluate::<true, WIDE>(bt, vp),
            None => self.evaluate::<false, WIDE>(bt, ViscosityParams::default()),
        }
    }

    /// Evaluates the batch and adds every pair to both sides, in the order the pairs were
    /// found, so that each particle's sums run in the order of the pair loop whatever the
    /// batch boundaries; `out` holds both particles of every pair (`i < j`), from `base`.
    #[inline(always)]
    fn flush_self(&self, bt: &mut Batch, out: &mut [A], base: usize) {
        evaluate_dispatch(self, bt);
        let visc = self.visc.is_some();
        for k in 0..bt.n {
            let (i, j) = (bt.i[k] as usize - base, bt.j[k] as usize - base);
            let (lo, hi) = out.split_at_mut(j);
            apply(bt, k, visc, lo[i].get_mut(), hi[0].get_mut());
            if !self.rate.is_empty() {
                let (pi, pj) = (bt.i[k] as usize, bt.j[k] as usize);
                lo[i].raise_rate(self.rate[pj]);
                hi[0].raise_rate(self.rate[pi]);
            }
        }
        bt.n = 0;
    }

    /// As [`Self::flush_self`], the pairs' `i` in `out_a` (from `base_a`) and `j` in
    /// `out_b` (from `base_b`).
    #[inline(always)]
    fn flush_pair(
        &self,
        bt: &mut Batch,
        out_a: &mut [A],
        base_a: usize,
        out_b: &mut [A],
        base_b: usize,
    ) {
        evaluate_dispatch(self, bt);
        let visc = self.visc.is_some();
        for k in 0..bt.n {
            let (i, j) = (bt.i[k] as usize - base_a, bt.j[k] as usize - base_b);
            apply(bt, k, visc, out_a[i].get_mut(), out_b[j].get_mut());
            if !self.rate.is_empty() {
                let (pi, pj) = (bt.i[k] as usize, bt.j[k] as usize);
                out_a[i].raise_rate(self.rate[pj]);
                out_b[j].raise_rate(self.rate[pi]);
            }
        }
        bt.n = 0;
    }

    /// Particle `i` (at `xi`, image-shifted) against the particles `js` (ascending, after
    /// `i` in the accumulation order, at most [`BLOCK`] of them, which `bt` has room for):
    /// the test `r < SUPPORT max(h_i, h_j)` branch-free, the pairs that pass into `bt`.
    #[inline(always)]
    fn one_against(
        &self,
        i: usize,
        xi: [f64; 3],
        js: std::ops::Range<usize>,
        bt: &mut Batch,
        min_image: Option<&crate::boundary::Boundary>,
    ) {
        let [x, y, z] = &self.x;
        if min_image.is_none() {
            let found = Found {
                i: &mut bt.i,
                j: &mut bt.j,
                d: &mut bt.d,
                r2: &mut bt.r2,
                n: &mut bt.n,
            };
            if hits(i, xi, [x, y, z], &self.support2, js.clone(), found) {
                return;
            }
        }
        let s2i = self.support2[i];
        let mut nh = bt.n;
        for j in js {
            let mut d = [xi[0] - x[j], xi[1] - y[j], xi[2] - z[j]];
            if let Some(b) = min_image {
                d = b.separation(d, [0.0; 3]);
            }
            let r2 = d[0] * d[0] + d[1] * d[1] + d[2] * d[2];
            let s2j = self.support2[j];
            let lim = if s2j > s2i { s2j } else { s2i };
            let h = nh.min(BATCH - 1);
            bt.i[h] = i as u32;
            bt.j[h] = j as u32;
            (bt.d[0][h], bt.d[1][h], bt.d[2][h]) = (d[0], d[1], d[2]);
            bt.r2[h] = r2;
            nh += (r2 < lim) as usize;
        }
        bt.n = nh;
    }
}

/// Adds pair `k` of an evaluated batch to both sides (Newton's third law: `-/+ s d`).
#[inline(always)]
fn apply(bt: &Batch, k: usize, visc: bool, oa: &mut Acc, ob: &mut Acc) {
    oa.du_p += bt.pa[k];
    ob.du_p += bt.pb[k];
    let vsig = bt.vsig[k];
    oa.vsig = if vsig > oa.vsig { vsig } else { oa.vsig };
    ob.vsig = if vsig > ob.vsig { vsig } else { ob.vsig };
    if visc {
        oa.du_visc += bt.ha[k];
        ob.du_visc += bt.hb[k];
    }
    let (sa, sb) = (bt.sa[k], bt.sb[k]);
    for c in 0..3 {
        oa.acc[c] -= sa * bt.d[c][k];
        ob.acc[c] += sb * bt.d[c][k];
    }
}

/// The force pass's per-task scratch: the pair batch (on the heap, made once per task).
pub(super) struct ForceScratch(Box<Batch>);

impl Default for ForceScratch {
    fn default() -> Self {
        ForceScratch(Box::new(Batch::new()))
    }
}

impl<K: Kernel, A: Sums> HydroPairs<'_, K, A> {
    /// All pairs inside leaf `a`.
    #[inline(always)]
    fn leaf_self_impl(&self, tree: &Tree, a: usize, out: &mut [A], bt: &mut Batch) {
        let na = &tree.nodes[a];
        let rg = na.range();
        // Shift zero when the leaf and its reach fit in half the box; else minimum images.
        let min_image = image_shift(tree, na, na)
            .is_none()
            .then_some(&tree.boundary);
        bt.n = 0;
        for i in rg.clone() {
            let xi = [self.x[0][i], self.x[1][i], self.x[2][i]];
            let mut start = i + 1;
            while start < rg.end {
                if bt.n + BLOCK > BATCH {
                    self.flush_self(bt, out, rg.start);
                }
                let end = (start + BLOCK).min(rg.end);
                self.one_against(i, xi, start..end, bt, min_image);
                start = end;
            }
        }
        self.flush_self(bt, out, rg.start);
    }

    /// All pairs between leaves `a` and `b`.
    #[inline(always)]
    fn leaf_pair_impl(
        &self,
        tree: &Tree,
        a: usize,
        b: usize,
        out_a: &mut [A],
        out_b: &mut [A],
        bt: &mut Batch,
    ) {
        let (na, nb) = (&tree.nodes[a], &tree.nodes[b]);
        let (s, min_image) = match image_shift(tree, na, nb) {
            Some(s) => (s, None),
            None => ([0.0; 3], Some(&tree.boundary)),
        };
        let reach2 = (SUPPORT * nb.h_max).powi(2);
        let (ra, rb) = (na.range(), nb.range());
        bt.n = 0;
        // a's particles in chunks: first, branch-free, those within reach of b's box (most
        // of a leaf pair that touches only at a corner are not; with minimum images, all),
        // then those against b's particles, in order.
        const CHUNK: usize = 32;
        let mut near = [0u32; CHUNK];
        let mut c0 = ra.start;
        while c0 < ra.end {
            let c1 = (c0 + CHUNK).min(ra.end);
            let mut nn = 0;
            for i in c0..c1 {
                let mut g2 = 0.0;
                for k in 0..3 {
                    // d = x_i - (x_j + s)
                    let xik = self.x[k][i] - s[k];
                    let g = nb.lo[k] - xik;
                    let g = if xik - nb.hi[k] > g {
                        xik - nb.hi[k]
                    } else {
                        g
                    };
                    g2 += if g > 0.0 { g * g } else { 0.0 };
                }
                let s2i = self.support2[i];
                near[nn] = i as u32;
                nn +=
                    (min_image.is_some() || g2 < if s2i > reach2 { s2i } else { reach2 }) as usize;
            }
            for &i in &near[..nn] {
                let i = i as usize;
                let xi = [
                    self.x[0][i] - s[0],
                    self.x[1][i] - s[1],
                    self.x[2][i] - s[2],
                ];
                let mut start = rb.start;
                while start < rb.end {
                    if bt.n + BLOCK > BATCH {
                        self.flush_pair(bt, out_a, ra.start, out_b, rb.start);
                    }
                    let end = (start + BLOCK).min(rb.end);
                    self.one_against(i, xi, start..end, bt, min_image);
                    start = end;
                }
            }
            c0 = c1;
        }
        self.flush_pair(bt, out_a, ra.start, out_b, rb.start);
    }
}

dispatch! {
    /// [`HydroPairs::evaluate_any`] on the best instruction set.
    fn evaluate_dispatch[K: Kernel, A: Sums](v: &HydroPairs<K, A>, bt: &mut Batch) => |WIDE| {
        v.evaluate_any::<WIDE>(bt)
    }
}

dispatch! {
    /// The force pass's leaf loops (pair tests, batching, accumulation) on the best
    /// instruction set: with AVX-512 the box tests of a leaf pair vectorise and the batch
    /// evaluation and pair test inline into them.
    fn leaf_self_dispatch[K: Kernel, A: Sums](
        v: &HydroPairs<K, A>,
        tree: &Tree,
        a: usize,
        out: &mut [A],
        bt: &mut Batch,
    ) => |WIDE| {
        v.leaf_self_impl(tree, a, out, bt)
    }
}

dispatch! {
    /// As [`leaf_self_dispatch`] for the pairs between leaves `a` and `b`.
    fn leaf_pair_dispatch[K: Kernel, A: Sums](
        v: &HydroPairs<K, A>,
        tree: &Tree,
        a: usize,
        b: usize,
        out_a: &mut [A],
        out_b: &mut [A],
        bt: &mut Batch,
    ) => |WIDE| {
        v.leaf_pair_impl(tree, a, b, out_a, out_b, bt)
    }
}

impl<K: Kernel, A: Sums> PairVisitor for HydroPairs<'_, K, A> {
    type Acc = A;
    type Scratch = ForceScratch;

    #[inline(always)]
    fn interacts(&self, tree: &Tree, a: usize, b: usize) -> bool {
        let wanted = self
            .active
            .is_none_or(|s| s.any_in(tree, a) || s.any_in(tree, b));
        wanted && nodes_within(tree, a, b)
    }

    fn wants_self(&self, tree: &Tree, a: usize) -> bool {
        self.active.is_none_or(|s| s.any_in(tree, a))
    }

    fn walk_leaf_size(&self) -> u32 {
        WALK_LEAF
    }

    fn leaf_self(&self, tree: &Tree, a: usize, out: &mut [A], s: &mut ForceScratch) {
        leaf_self_dispatch(self, tree, a, out, &mut s.0)
    }

    fn leaf_pair(
        &self,
        tree: &Tree,
        a: usize,
        b: usize,
        out_a: &mut [A],
        out_b: &mut [A],
        s: &mut ForceScratch,
    ) {
        leaf_pair_dispatch(self, tree, a, b, out_a, out_b, &mut s.0)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::boundary::Boundary;
    use crate::ics::random::SplitMix64;
    use crate::kernel::{CubicSpline, WendlandC2};
    use crate::tree::{SplitRule, DEFAULT_LEAF_SIZE};

    /// Clumpy gas with h varying ~30x, in tree order, with every field the force reads set.
    fn gas(n: usize, seed: u64) -> (Tree, Particles) {
        let mut rng = SplitMix64::new(seed);
        let pos: Vec<[f64; 3]> = (0..n)
            .map(|i| {
                let c = [(i % 3) as f64 * 0.4, 0.3 * (i % 2) as f64, 0.0];
                let s = 0.02 + 0.2 * rng.next_f64().powi(3);
                let g = rng.gaussian3();
                [c[0] + s * g[0], c[1] + s * g[1], c[2] + s * g[2]]
            })
            .collect();
        let vel: Vec<[f64; 3]> = (0..n).map(|_| rng.gaussian3()).collect();
        let mass: Vec<f64> = (0..n).map(|_| 0.5 + rng.next_f64()).collect();
        let (mut tree, order) =
            Tree::build(&pos, DEFAULT_LEAF_SIZE, SplitRule::Midpoint, Boundary::Open);
        let mut p = Particles::from_state(pos, vel, mass);
        p.permute(&order);
        for i in 0..n {
            let r = p.pos[i][0].abs() + p.pos[i][1].abs() + p.pos[i][2].abs();
            p.h[i] = 0.01 + 0.05 * r + 0.01 * rng.next_f64();
            p.rho[i] = 1.0 + rng.next_f64();
            p.omega[i] = 0.8 + 0.4 * rng.next_f64();
            p.pressure[i] = 0.5 + rng.next_f64();
            p.sound_speed[i] = 0.5 + rng.next_f64();
            p.div_v[i] = rng.next_f64() - 0.5;
            p.curl_v[i] = rng.next_f64();
        }
        tree.update_h_max(&p.h);
        (tree, p)
    }

    /// The walk's accelerations, heating and signal velocities against the O(N^2) sum of the
    /// same pair terms (Price 2012 eqs. 43-44, Monaghan 1997 eq. 4.8, every pair with
    /// `r < SUPPORT max(h_a, h_b)`), with and without viscosity. The walk visits nodes of up
    /// to [`WALK_LEAF`] as leaves and splits the rest; a pair missed or counted twice changes a
    /// particle's sums by one of its terms (~230 per particle here), while summing in another
    /// order changes them by round-off: the tolerance is 1e-10 of the sum of the terms'
    /// magnitudes.
    fn check<K: Kernel>(visc: Option<ViscosityParams>) {
        let (tree, mut p) = gas(4000, 3);
        compute_hydro_forces::<K>(&tree, &mut p, visc.as_ref(), None);
        let n = p.len();
        let pterm = |i: usize| p.pressure[i] / (p.omega[i] * p.rho[i] * p.rho[i]);
        let mut pairs = 0usize;
        for a in 0..n {
            let (mut acc, mut mag, mut du, mut du_mag) = ([0.0; 3], 0.0, 0.0, 0.0);
            let mut vsig_max = 2.0 * p.sound_speed[a];
            for b in (0..n).filter(|&b| b != a) {
                let d: [f64; 3] = std::array::from_fn(|k| p.pos[a][k] - p.pos[b][k]);
                let r = (d[0] * d[0] + d[1] * d[1] + d[2] * d[2]).sqrt();
                if r >= SUPPORT * p.h[a].max(p.h[b]) {
                    continue;
                }
                pairs += 1;
                let (wa, wb) = (K::grad_over_r(r, p.h[a]), K::grad_over_r(r, p.h[b]));
                let v: [f64; 3] = std::array::from_fn(|k| p.vel[a][k] - p.vel[b][k]);
                let vdotr = v[0] * d[0] + v[1] * d[1] + v[2] * d[2];
                let mut scal = pterm(a) * wa + pterm(b) * wb;
                let w = if vdotr < 0.0 { vdotr / r } else { 0.0 };
                let beta = visc.map_or(3.0, |v| v.beta);
                let vsig = p.sound_speed[a] + p.sound_speed[b] - beta * w;
                vsig_max = vsig_max.max(vsig);
                let mut heat = 0.0;
                if let Some(vp) = visc {
                    let pi = -vp.alpha * vsig * w / (p.rho[a] + p.rho[b]);
                    let gbar = 0.5 * (wa + wb);
                    scal += pi * gbar;
                    heat = 0.5 * pi * gbar * vdotr;
                }
                for k in 0..3 {
                    acc[k] -= p.mass[b] * scal * d[k];
                }
                mag += (p.mass[b] * scal).abs() * r;
                let dterm = pterm(a) * p.mass[b] * vdotr * wa + p.mass[b] * heat;
                du += dterm;
                du_mag += dterm.abs();
            }
            for k in 0..3 {
                assert!(
                    (p.acc[a][k] - acc[k]).abs() <= 1e-10 * mag,
                    "particle {a}: acc {:?} against {acc:?}",
                    p.acc[a]
                );
            }
            assert!(
                (p.du_dt[a] - du).abs() <= 1e-10 * du_mag,
                "particle {a}: du/dt"
            );
            // The walk's w is v.d times 1/r, here v.d / r: they differ by rounding.
            let dv = (p.v_sig[a] - vsig_max).abs();
            assert!(dv <= 1e-12 * vsig_max, "particle {a}: v_sig");
        }
        // Enough pairs that leaf pairs, split nodes and whole walk leaves all occur.
        println!("{} pairs per particle", pairs as f64 / n as f64);
        assert!(pairs > 20 * n, "{pairs} pairs");
    }

    #[test]
    fn walk_forces_match_the_pair_sum() {
        let visc = ViscosityParams {
            balsara: false,
            ..ViscosityParams::default()
        };
        check::<CubicSpline>(None);
        check::<CubicSpline>(Some(visc));
        check::<WendlandC2>(Some(visc));
    }
}
