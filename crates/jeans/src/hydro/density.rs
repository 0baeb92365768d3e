//! Density by summation and the smoothing length, solved together (Price 2012, §2.3–2.4):
//! `rho_a = sum_b m_b W(r_ab, h_a)` (Monaghan 1992 eq. 2.6) and `h_a = eta (m_a/rho_a)^(1/3)`,
//! by Newton–Raphson on `f(h) = rho_sum(h) - m_a (eta/h)^3` with a bisection bracket as
//! fallback, then the grad-h term `Omega_a = 1 + h_a/(3 rho_a) d rho_a/d h_a` (Price 2012
//! eq. 29; Springel & Hernquist 2002) and the velocity divergence and curl at the new h.

use super::simd::{filter_near, gather_near, select_within};
use crate::arch::{dispatch, load_records, Avx512, Lanes8, Record, F8, L8};
use crate::boundary::Boundary;
use crate::gravity::softening::potential_dh_polynomial;
use crate::kernel::{Kernel, SUPPORT};
use crate::neighbours::ranges_within;
use crate::tree::essential::Reach;
use crate::tree::{ActiveSet, Tree};
use crate::Particles;
use std::ops::Range;

/// Parameters of the h–rho solve.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct DensityParams {
    /// `h = eta (m/rho)^(1/3)`; 1.2 gives about 58 neighbours inside `2h`.
    pub eta: f64,
    /// Relative change of h at which the Newton iteration stops.
    pub tolerance: f64,
    pub max_iterations: usize,
    /// Bounds on h: a particle that reaches one is accepted there and counted.
    pub h_min: f64,
    pub h_max: f64,
    /// Subtract part of the self-contribution for Wendland kernels (Dehnen & Aly 2012, eq. 18),
    /// which removes their density bias at finite neighbour number.
    pub wendland_bias_correction: bool,
}

impl Default for DensityParams {
    fn default() -> Self {
        DensityParams {
            eta: 1.2,
            tolerance: 1e-4,
            max_iterations: 60,
            h_min: 0.0,
            h_max: f64::INFINITY,
            wendland_bias_correction: true,
        }
    }
}

/// What the solve did, for the log and for error checks.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct DensityReport {
    /// Largest number of Newton/bisection iterations any particle needed.
    pub max_iterations: usize,
    /// Mean number of trial h per particle (1 when the predicted h already satisfies the
    /// tolerance).
    pub mean_iterations: f64,
    /// Particles that did not converge within `max_iterations` (kept at their last h).
    pub unconverged: usize,
    /// Particles held at `h_min` or `h_max`.
    pub h_limited: usize,
    /// Particles whose neighbour search had to be widened because h grew past it.
    pub researches: usize,
    pub min_neighbours: u32,
    pub max_neighbours: u32,
    pub mean_neighbours: f64,
}

/// Fraction of the self-contribution removed for a Wendland kernel at `n_h` neighbours inside
/// the support (Dehnen & Aly 2012, eq. 18); zero for other kernels.
pub fn self_contribution_correction(kernel_name: &str, n_h: f64) -> f64 {
    let x = n_h / 100.0;
    match kernel_name {
        "wendland_c2" => 0.0294 * x.powf(-0.977),
        "wendland_c4" => 0.01342 * x.powf(-1.579),
        "wendland_c6" => 0.0116 * x.powf(-2.236),
        _ => 0.0,
    }
}

#[derive(Clone, Copy, Debug, Default)]
struct Solved {
    h: f64,
    rho: f64,
    omega: f64,
    div_v: f64,
    curl_v: f64,
    n: u32,
    iterations: usize,
    converged: bool,
    limited: bool,
    researches: usize,
    /// `sum_{b != a} m_b dphi(r_ab, H_a)/dH_a` of the adaptive softening, if asked for.
    dphi_dh: f64,
}

/// What the solve adds to the density sums: the Wendland self-contribution correction, and
/// whether to sum the adaptive softening's `dphi/dH` at the accepted h.
#[derive(Clone, Copy)]
struct Sums {
    self_eps: f64,
    softening_dh: bool,
}

/// Solves h and rho for every particle (in tree order), using `p.h` as the first guess, and
/// sets `h, rho, omega, div_v, curl_v, n_neighbours`. Update the tree's `h_max` afterwards.
pub fn compute_density<K: Kernel>(
    tree: &Tree,
    p: &mut Particles,
    params: &DensityParams,
) -> DensityReport {
    compute_density_active::<K>(tree, p, params, None, None)
}

/// As [`compute_density`], for the particles of `active` only (all if `None`): the
/// active particles of a block time step. The others keep their fields; their positions and
/// velocities (drifted and predicted to the current time) are what the active ones sum over.
/// The report counts the active particles only. With `dphi_dh`, also the sums
/// `sum_{b != a} m_b dphi(r_ab, H_a)/dH_a` of the adaptive softening's correction term
/// ([`crate::gravity::adaptive`]) over the same neighbours at the accepted h, one per
/// particle (the inactive ones' left 0).
pub fn compute_density_active<K: Kernel>(
    tree: &Tree,
    p: &mut Particles,
    params: &DensityParams,
    active: Option<&ActiveSet>,
    dphi_dh: Option<&mut Vec<f64>>,
) -> DensityReport {
    compute_density_counted::<K>(tree, p, params, active, dphi_dh).0
}

/// The sums behind a [`DensityReport`]'s means, so that the reports of several ranks'
/// shares combine into the report of the whole ([`DensityReport::combine`]).
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct DensityCounts {
    pub solved: u64,
    pub neighbours: u64,
    pub iterations: u64,
}

impl DensityReport {
    /// The report of the union of disjoint shares, with the bits one pass over all of
    /// them gives.
    pub fn combine(parts: &[(DensityReport, DensityCounts)]) -> DensityReport {
        let mut r = DensityReport {
            min_neighbours: u32::MAX,
            ..Default::default()
        };
        let mut c = DensityCounts::default();
        for (p, n) in parts {
            r.max_iterations = r.max_iterations.max(p.max_iterations);
            r.unconverged += p.unconverged;
            r.h_limited += p.h_limited;
            r.researches += p.researches;
            r.max_neighbours = r.max_neighbours.max(p.max_neighbours);
            if n.solved > 0 {
                r.min_neighbours = r.min_neighbours.min(p.min_neighbours);
            }
            c.solved += n.solved;
            c.neighbours += n.neighbours;
            c.iterations += n.iterations;
        }
        if c.solved == 0 {
            r.min_neighbours = 0;
        }
        r.mean_neighbours = c.neighbours as f64 / c.solved.max(1) as f64;
        r.mean_iterations = c.iterations as f64 / c.solved.max(1) as f64;
        r
    }
}

/// [`compute_density_active`] with the counts of its report.
pub fn compute_density_counted<K: Kernel>(
    tree: &Tree,
    p: &mut Particles,
    params: &DensityParams,
    active: Option<&ActiveSet>,
    dphi_dh: Option<&mut Vec<f64>>,
) -> (DensityReport, DensityCounts) {
    let params = &capped(tree, p, params);
    let eps = if params.wendland_bias_correction {
        self_contribution_correction(K::NAME, K::neighbours_for_eta(params.eta))
    } else {
        0.0
    };
    let sums = Sums {
        self_eps: eps,
        softening_dh: dphi_dh.is_some(),
    };
    let mut solved = vec![Solved::default(); p.len()];
    {
        let p = &*p;
        tree.for_each_group(
            outer_group_size(),
            &mut solved,
            &Scratch::default,
            &|scratch: &mut Scratch, outer, out: &mut [Solved]| {
                solve_group_dispatch::<K>(tree, p, outer, params, sums, active, scratch, out)
            },
        );
    }
    let mut report = DensityReport {
        min_neighbours: u32::MAX,
        ..Default::default()
    };
    let mut total_n = 0u64;
    let mut total_it = 0usize;
    let mut n_solved = 0usize;
    for (i, s) in solved.iter().enumerate() {
        if active.is_some_and(|m| !m.mask[i]) {
            continue;
        }
        n_solved += 1;
        p.h[i] = s.h;
        p.rho[i] = s.rho;
        p.omega[i] = s.omega;
        p.div_v[i] = s.div_v;
        p.curl_v[i] = s.curl_v;
        p.n_neighbours[i] = s.n;
        report.max_iterations = report.max_iterations.max(s.iterations);
        total_it += s.iterations;
        report.unconverged += !s.converged as usize;
        report.h_limited += s.limited as usize;
        report.researches += (s.researches > 0) as usize;
        report.min_neighbours = report.min_neighbours.min(s.n);
        report.max_neighbours = report.max_neighbours.max(s.n);
        total_n += s.n as u64;
    }
    if let Some(out) = dphi_dh {
        out.clear();
        out.extend(solved.iter().map(|s| s.dphi_dh));
    }
    let counts = DensityCounts {
        solved: n_solved as u64,
        neighbours: total_n,
        iterations: total_it as u64,
    };
    // The means (and the minimum of no particle) as for the union of ranks' shares.
    (DensityReport::combine(&[(report, counts)]), counts)
}

/// The parameters with `h_max` capped: h may not grow without bound, as an isolated particle
/// would search forever. The cap is where the support covers the whole system (open) or
/// half the box (periodic images).
fn capped(tree: &Tree, p: &Particles, params: &DensityParams) -> DensityParams {
    let root = tree.root();
    let diag = ((root.hi[0] - root.lo[0]).powi(2)
        + (root.hi[1] - root.lo[1]).powi(2)
        + (root.hi[2] - root.lo[2]).powi(2))
    .sqrt();
    let cap = match tree.boundary.box_size() {
        Some(l) => 0.5 * l[0].min(l[1]).min(l[2]) / SUPPORT,
        None if diag > 0.0 => diag,
        // All particles at one point (on one rank: of the ones it holds).
        None => p.h.iter().cloned().fold(f64::MIN_POSITIVE, f64::max),
    };
    DensityParams {
        h_max: params.h_max.min(cap),
        ..*params
    }
}

/// The first searches of the h-rho solve of the `active` particles (all if None): the box
/// and first search radius of each outer block that is not one group, and of each group,
/// as [`compute_density_counted`] makes them. A rank's halo must cover these; the wider
/// searches that follow when h grows past them are flagged by the essential tree
/// ([`crate::tree::essential`]) if they reach beyond it.
pub fn first_searches(
    tree: &Tree,
    p: &Particles,
    params: &DensityParams,
    active: Option<&ActiveSet>,
) -> Vec<Reach> {
    let params = &capped(tree, p, params);
    let mut out = Vec::new();
    if p.is_empty() {
        return out;
    }
    let reach = |i: usize| {
        let n = &tree.nodes[i];
        Reach {
            lo: n.lo,
            hi: n.hi,
            r: SUPPORT * search_h(p, params, n.range(), active),
        }
    };
    let (outer, mut stack) = (outer_group_size(), vec![0usize]);
    while let Some(i) = stack.pop() {
        let n = &tree.nodes[i];
        if active.is_some_and(|m| !m.any_in(tree, i)) || n.count == 0 {
            continue;
        }
        if tree.is_group(i, outer) {
            if !tree.is_group(i, GROUP_SIZE) {
                out.push(reach(i));
            }
            let mut inner = vec![i];
            while let Some(j) = inner.pop() {
                if active.is_some_and(|m| !m.any_in(tree, j)) {
                    continue;
                }
                if tree.is_group(j, GROUP_SIZE) {
                    out.push(reach(j));
                } else {
                    inner.push(tree.nodes[j].right as usize);
                    inner.push(j + 1);
                }
            }
        } else {
            stack.push(n.right as usize);
            stack.push(i + 1);
        }
    }
    out
}

/// Margin of a particle's candidate list over its support `2h`: the lattice bench's h
/// changes by ~1e-3 a step, so 5% rarely needs a refill, and the list is a third shorter
/// than the group's search sphere (15% beyond the largest h).
const LIST_MARGIN: f64 = 1.05;

/// Particles per neighbour-search group: larger groups share one tree walk and candidate
/// gather among more particles, at the price of more candidates for each particle to scan;
/// 32 was the fastest of 16, 32 and 64 in `jeans bench sph` (docs/design-notes.md).
pub const GROUP_SIZE: usize = 32;

/// Groups are solved in blocks of up to this many particles (a node of the tree): one tree
/// walk and gather per block, which its groups filter (a walk from the root per group took
/// 8% of the step). `jeans bench sph --n 1000000 --threads 1`, two runs side by side, density
/// stage: 0.89-0.91x of a walk per group in one pair, 0.99x (with blocks of 256) in another;
/// 64, 128 and 256 within this box's noise of each other.
const OUTER_GROUP_SIZE: usize = 128;

#[cfg(test)]
thread_local! {
    /// Set by the tests to give every group its own walk and gather (no outer blocks).
    pub(super) static UNBLOCKED: std::cell::Cell<bool> = const { std::cell::Cell::new(false) };
}

fn outer_group_size() -> usize {
    #[cfg(test)]
    if UNBLOCKED.with(|u| u.get()) {
        return GROUP_SIZE;
    }
    OUTER_GROUP_SIZE
}

/// Per-task buffers of the h-rho solve, reused from group to group (no allocation per group).
#[derive(Default)]
struct Scratch {
    ranges: Vec<Range<usize>>,
    /// The candidates of the block of groups (see [`OUTER_GROUP_SIZE`]).
    outer: Group,
    group: Group,
    /// Squared distances from the current particle to every group candidate.
    d2: Vec<f64>,
    /// The candidates in reach of the current particle and their squared distances.
    sel: Vec<u32>,
    sel_r2: Vec<f64>,
    list: List,
    pending: Vec<usize>,
    still: Vec<usize>,
    /// The nodes of a block still to be split into groups (kept to reuse its allocation).
    nodes: Vec<usize>,
}

/// The candidates of a group: the particles within the search radius of its box, struct of
/// arrays, each position at its periodic image nearest the box centre (plain subtractions in
/// the pair loops) unless `min_image` says that one image is not right for every pair.
#[derive(Default)]
struct Group {
    /// Positions by coordinate, for the distance pass over every candidate.
    x: [Vec<f64>; 3],
    /// Each candidate's position (as in `x`), velocity and mass: [`REC_X`], [`REC_V`],
    /// [`REC_M`]; what the list fill reads for the few candidates it selects.
    rec: Vec<Record>,
    idx: Vec<u32>,
    min_image: bool,
    /// The candidates are the first `len` entries (the vectors only grow, so that no
    /// group re-zeroes them).
    len: usize,
}

impl Group {
    /// Room for `n` candidates and the vector paths' eight-wide stores past the last.
    fn reserve(&mut self, n: usize) {
        let room = n + 8;
        if self.idx.len() < room {
            for k in 0..3 {
                self.x[k].resize(room, 0.0);
            }
            self.rec.resize(room, Record::default());
            self.idx.resize(room, 0);
        }
    }

    /// Fills the group from the leaf `ranges` of [`ranges_within`], keeping only particles
    /// within `radius` of the box `lo..hi` (about half of what the leaves hold), branch-free.
    #[inline(always)]
    fn gather(
        &mut self,
        boundary: &Boundary,
        p: &Particles,
        ranges: &[Range<usize>],
        lo: &[f64; 3],
        hi: &[f64; 3],
        radius: f64,
    ) {
        let c = [
            0.5 * (lo[0] + hi[0]),
            0.5 * (lo[1] + hi[1]),
            0.5 * (lo[2] + hi[2]),
        ];
        // As in Candidates::gather: the image nearest the centre is the nearest to every
        // particle of the box when radius plus the box's half-extent is below L/2.
        let (shift, l) = match boundary {
            Boundary::Open => (false, [0.0; 3]),
            Boundary::Periodic(l) => (true, *l),
        };
        self.min_image = shift && (0..3).any(|k| radius + 0.5 * (hi[k] - lo[k]) >= 0.5 * l[k]);
        let total: usize = ranges.iter().map(|r| r.len()).sum();
        self.reserve(total);
        let r2 = radius * radius;
        if !self.min_image {
            let [x0, x1, x2] = &mut self.x;
            if let Some(n) = gather_near(
                p,
                ranges,
                c,
                shift.then_some(l),
                lo,
                hi,
                r2,
                [x0, x1, x2],
                &mut self.rec,
                &mut self.idx,
            ) {
                self.len = n;
                return;
            }
        }
        let mut n = 0;
        for b in ranges.iter().flat_map(|r| r.clone()) {
            let mut x = p.pos[b];
            for k in 0..3 {
                if shift && !self.min_image {
                    let d = x[k] - c[k];
                    if d > 0.5 * l[k] {
                        x[k] -= l[k];
                    } else if d < -0.5 * l[k] {
                        x[k] += l[k];
                    }
                }
            }
            let g2 = box_gap2(lo, hi, x);
            for k in 0..3 {
                self.x[k][n] = x[k];
            }
            let v = p.vel[b];
            self.rec[n] = Record([x[0], x[1], x[2], v[0], v[1], v[2], p.mass[b], 0.0]);
            self.idx[n] = b as u32;
            n += (self.min_image || g2 < r2) as usize;
        }
        self.len = n;
    }

    /// Fills the group of box `lo..hi` and search `radius` from `outer`, gathered (without
    /// minimum images) for a box that contains this one, to a radius at least `radius`: the
    /// same candidates as [`Self::gather`] keeps, in the same (tree) order, at the same
    /// images (the one within `radius` of this box is the one nearest either centre), with
    /// the same gap arithmetic, so the solve gives the same bits either way. The records are
    /// copied, so that the list fills read the group's compact set (it stays in L1).
    #[inline(always)]
    fn filter(&mut self, outer: &Group, lo: &[f64; 3], hi: &[f64; 3], radius: f64) {
        let no = outer.len;
        self.reserve(no);
        self.min_image = false;
        let r2 = radius * radius;
        let [ox, oy, oz] = &outer.x;
        let (ox, oy, oz) = (&ox[..no], &oy[..no], &oz[..no]);
        let (orec, oidx) = (&outer.rec[..no], &outer.idx[..no]);
        let [x0, x1, x2] = &mut self.x;
        let (rec, idx) = (&mut self.rec, &mut self.idx);
        let xs = [ox, oy, oz];
        if let Some(n) = filter_near(xs, orec, oidx, no, lo, hi, r2, [x0, x1, x2], rec, idx) {
            self.len = n;
            return;
        }
        let mut n = 0;
        for j in 0..no {
            let x = [ox[j], oy[j], oz[j]];
            let g2 = box_gap2(lo, hi, x);
            (x0[n], x1[n], x2[n]) = (x[0], x[1], x[2]);
            rec[n] = orec[j];
            idx[n] = oidx[j];
            n += (g2 < r2) as usize;
        }
        self.len = n;
    }
}

/// Squared distance from `x` to the box `lo..hi` (zero inside), summed over the axes in
/// order: the arithmetic that the gather and the filter, and their vector paths lane by lane
/// ([`gather_near`], [`filter_near`]), must share so that each keeps the same candidates.
#[inline(always)]
fn box_gap2(lo: &[f64; 3], hi: &[f64; 3], x: [f64; 3]) -> f64 {
    let mut g2 = 0.0;
    for k in 0..3 {
        let g = (lo[k] - x[k]).max(x[k] - hi[k]).max(0.0);
        g2 += g * g;
    }
    g2
}

/// Where a group record holds the position, velocity and mass.
const REC_X: usize = 0;
const REC_V: usize = 3;
const REC_M: usize = 6;

/// One particle's candidates within the search radius, struct of arrays padded to a
/// multiple of [`LANES`] with massless entries at `r_search` (outside every trial support),
/// so that the sums run in fixed blocks the compiler vectorises.
#[derive(Default)]
struct List {
    r: Vec<f64>,
    m: Vec<f64>,
    /// `x_a - x_b` and `v_a - v_b`.
    d: [Vec<f64>; 3],
    v: [Vec<f64>; 3],
    /// Kernel values `f(q)` and `q f'(q)` at the current trial h.
    f: Vec<f64>,
    qdf: Vec<f64>,
}

/// Block width of the candidate sums (independent partial sums, combined in a fixed order):
/// one AVX-512 vector, two SSE2 ones.
const LANES: usize = 8;

/// The lanes' partial sums combined pairwise, in a fixed order.
#[inline(always)]
fn lane_sum(a: [f64; LANES]) -> f64 {
    ((a[0] + a[1]) + (a[2] + a[3])) + ((a[4] + a[5]) + (a[6] + a[7]))
}

impl List {
    /// Fills the list with the `k` group candidates `sel[..k]` of particle `xa, va`, whose
    /// squared distances are `sel_r2[..k]`; `sel` past `k` may be overwritten. With `WIDE`
    /// (the AVX-512 variant of the solve), the records are loaded 8 at a time and
    /// transposed in registers.
    #[inline(always)]
    #[allow(clippy::too_many_arguments)]
    fn fill<const WIDE: bool>(
        &mut self,
        group: &Group,
        boundary: &Boundary,
        sel: &mut Vec<u32>,
        k: usize,
        sel_r2: &[f64],
        xa: [f64; 3],
        va: [f64; 3],
        r_search: f64,
    ) {
        let np = k.div_ceil(LANES) * LANES;
        for a in [&mut self.r, &mut self.m, &mut self.f, &mut self.qdf]
            .into_iter()
            .chain(&mut self.d)
            .chain(&mut self.v)
        {
            a.resize(np, 0.0);
        }
        let [dx, dy, dz] = &mut self.d;
        let [vx, vy, vz] = &mut self.v;
        let (r, m) = (&mut self.r[..np], &mut self.m[..np]);
        let (dx, dy, dz) = (&mut dx[..np], &mut dy[..np], &mut dz[..np]);
        let (vx, vy, vz) = (&mut vx[..np], &mut vy[..np], &mut vz[..np]);
        r[..k].copy_from_slice(&sel_r2[..k]);
        let ng = group.len;
        let rec = &group.rec[..ng.min(group.rec.len())];
        if ng > 0 && !group.min_image {
            // Whole blocks of 8: the padding entries read candidate 0 and are overwritten
            // below. Each block is computed into local arrays, then stored (vectorised, no
            // scalar remainder).
            if sel.len() < np {
                sel.resize(np, 0);
            }
            sel[k..np].fill(0);
            let wide = if WIDE { Avx512::get() } else { None };
            for b0 in (0..np).step_by(LANES) {
                let blk = b0..b0 + LANES;
                let s8: &[u32; LANES] = sel[blk.clone()].try_into().unwrap();
                // sel indexes the group (the load asserts it).
                let idx = s8.map(|j| j as usize);
                let g = load_records(rec, &idx, wide);
                let mut o = [[0.0; LANES]; 7];
                for l in 0..LANES {
                    o[0][l] = g[REC_M][l];
                    for c in 0..3 {
                        o[1 + c][l] = xa[c] - g[REC_X + c][l];
                        o[4 + c][l] = va[c] - g[REC_V + c][l];
                    }
                }
                m[blk.clone()].copy_from_slice(&o[0]);
                dx[blk.clone()].copy_from_slice(&o[1]);
                dy[blk.clone()].copy_from_slice(&o[2]);
                dz[blk.clone()].copy_from_slice(&o[3]);
                vx[blk.clone()].copy_from_slice(&o[4]);
                vy[blk.clone()].copy_from_slice(&o[5]);
                vz[blk].copy_from_slice(&o[6]);
            }
        } else {
            for (i, &j) in sel[..k].iter().enumerate() {
                let g = &rec[j as usize].0;
                let d = [xa[0] - g[REC_X], xa[1] - g[REC_X + 1], xa[2] - g[REC_X + 2]];
                let d = boundary.separation(d, [0.0; 3]);
                m[i] = g[REC_M];
                (dx[i], dy[i], dz[i]) = (d[0], d[1], d[2]);
                (vx[i], vy[i], vz[i]) =
                    (va[0] - g[REC_V], va[1] - g[REC_V + 1], va[2] - g[REC_V + 2]);
            }
        }
        for i in k..np {
            r[i] = r_search * r_search;
            m[i] = 0.0;
            (dx[i], dy[i], dz[i]) = (0.0, 0.0, 0.0);
            (vx[i], vy[i], vz[i]) = (0.0, 0.0, 0.0);
        }
        for r in r.iter_mut() {
            *r = r.sqrt();
        }
    }

    /// `f(q)` and `q f'(q)` at `q = r hinv` for every entry: a plain map that vectorises,
    /// the piecewise kernels becoming blends.
    #[inline(always)]
    fn kernel<K: Kernel>(&mut self, hinv: f64) {
        for ((f, g), &r) in self.f.iter_mut().zip(self.qdf.iter_mut()).zip(&self.r) {
            let q = r * hinv;
            *f = K::f(q);
            *g = q * K::df(q);
        }
    }
}

dispatch! {
    /// [`solve_group`] on the best instruction set.
    fn solve_group_dispatch[K: Kernel](
        tree: &Tree,
        p: &Particles,
        outer: usize,
        params: &DensityParams,
        sums: Sums,
        active: Option<&ActiveSet>,
        scratch: &mut Scratch,
        out: &mut [Solved],
    ) => |WIDE| {
        solve_group::<K, WIDE>(tree, p, outer, params, sums, active, scratch, out)
    }
}

/// The h-rho solve of the particles of node `outer`: one tree walk and gather for the whole
/// node (see [`OUTER_GROUP_SIZE`]), then its groups of up to [`GROUP_SIZE`], each filtered
/// from that gather; inlined into the two builds of [`solve_group_dispatch`].
#[inline(always)]
fn solve_group<K: Kernel, const WIDE: bool>(
    tree: &Tree,
    p: &Particles,
    outer: usize,
    params: &DensityParams,
    sums: Sums,
    active: Option<&ActiveSet>,
    scratch: &mut Scratch,
    out: &mut [Solved],
) {
    let node = &tree.nodes[outer];
    let range = node.range();
    if active.is_some_and(|m| !m.any_in(tree, outer)) {
        return;
    }
    // A node that is one group is searched directly (the filter would copy it whole).
    let blocked = !tree.is_group(outer, GROUP_SIZE);
    let mut from_outer = false;
    if blocked {
        let r_outer = SUPPORT * search_h(p, params, range.clone(), active);
        scratch.ranges.clear();
        ranges_within(tree, &node.lo, &node.hi, r_outer, &mut scratch.ranges);
        let o = &mut scratch.outer;
        o.gather(
            &tree.boundary,
            p,
            &scratch.ranges,
            &node.lo,
            &node.hi,
            r_outer,
        );
        from_outer = !o.min_image;
    }
    let mut stack = std::mem::take(&mut scratch.nodes);
    stack.clear();
    stack.push(outer);
    while let Some(i) = stack.pop() {
        let n = &tree.nodes[i];
        if tree.is_group(i, GROUP_SIZE) {
            let r = n.range();
            let out = &mut out[r.start - range.start..r.end - range.start];
            solve_one_group::<K, WIDE>(tree, p, i, from_outer, params, sums, active, scratch, out);
        } else {
            stack.push(n.right as usize);
            stack.push(i + 1);
        }
    }
    scratch.nodes = stack;
}

/// The first guess of h: the particle's h (predicted by the drift), within the bounds.
#[inline(always)]
fn first_guess(p: &Particles, params: &DensityParams, a: usize) -> f64 {
    p.h[a].clamp(params.h_min.max(f64::MIN_POSITIVE), params.h_max)
}

/// The h whose support a set of particles is first searched to: a little beyond the largest
/// guess, so that the usual small change of h between steps needs no second search (8%: 2%
/// less CPU per step than 15% on the bench, whose h changes by ~1e-3 a step; a larger change
/// costs one more gather, not accuracy). Monotone in the set, so an outer block's search
/// covers each of its groups'. Only the active particles of the set are solved, so only
/// they count.
#[inline(always)]
fn search_h(
    p: &Particles,
    params: &DensityParams,
    set: Range<usize>,
    active: Option<&ActiveSet>,
) -> f64 {
    set.filter(|&a| active.is_none_or(|m| m.mask[a]))
        .map(|a| first_guess(p, params, a))
        .fold(0.0, f64::max)
        * 1.08
}

/// The h-rho solve of the particles of group `leaf`; its first candidates are filtered from
/// the outer gather if `from_outer`, else (and on every widened search) gathered afresh.
#[inline(always)]
fn solve_one_group<K: Kernel, const WIDE: bool>(
    tree: &Tree,
    p: &Particles,
    leaf: usize,
    from_outer: bool,
    params: &DensityParams,
    sums: Sums,
    active: Option<&ActiveSet>,
    scratch: &mut Scratch,
    out: &mut [Solved],
) {
    let node = &tree.nodes[leaf];
    let range = node.range();
    let Scratch {
        ranges,
        outer,
        group,
        d2,
        sel,
        sel_r2,
        list,
        pending,
        still,
        nodes: _,
    } = scratch;
    pending.clear();
    pending.extend(range.clone().filter(|&a| active.is_none_or(|m| m.mask[a])));
    let mut h_search = search_h(p, params, range.clone(), active);
    let mut researches = 0;
    while !pending.is_empty() {
        let r_search = SUPPORT * h_search;
        if from_outer && researches == 0 {
            group.filter(outer, &node.lo, &node.hi, r_search);
        } else {
            ranges.clear();
            ranges_within(tree, &node.lo, &node.hi, r_search, ranges);
            group.gather(&tree.boundary, p, ranges, &node.lo, &node.hi, r_search);
        }
        let ng = group.len;
        let gidx = &group.idx[..ng];
        still.clear();
        let mut grow_to: f64 = 0.0;
        for &a in pending.iter() {
            let (xa, va) = (p.pos[a], p.vel[a]);
            // Squared distances to every group candidate (plain subtractions: vectorised),
            // then the indices of those inside the search sphere, branch-free.
            let [gx, gy, gz] = &group.x;
            let (gx, gy, gz) = (&gx[..ng], &gy[..ng], &gz[..ng]);
            d2.clear();
            if group.min_image {
                d2.extend((0..ng).map(|j| {
                    let d = tree.boundary.separation(xa, [gx[j], gy[j], gz[j]]);
                    d[0] * d[0] + d[1] * d[1] + d[2] * d[2]
                }));
            } else {
                d2.extend(gx.iter().zip(gy).zip(gz).map(|((x, y), z)| {
                    let d = [xa[0] - x, xa[1] - y, xa[2] - z];
                    d[0] * d[0] + d[1] * d[1] + d[2] * d[2]
                }));
            }
            let h0 = if out[a - range.start].h > 0.0 {
                out[a - range.start].h
            } else {
                first_guess(p, params, a)
            };
            // The list holds the candidates within LIST_MARGIN of this particle's own support
            // (every trial sum runs over it), not the group's whole search sphere; when h
            // outgrows it, it is refilled wider from the group, up to the search sphere.
            let mut r_list = (SUPPORT * h0 * LIST_MARGIN).min(r_search);
            let (mut h0, mut trials) = (h0, 0);
            loop {
                let k = select_within(d2, gidx, a as u32, r_list * r_list, sel, sel_r2);
                list.fill::<WIDE>(group, &tree.boundary, sel, k, sel_r2, xa, va, r_list);
                match newton::<K, WIDE>(p.mass[a], h0, list, r_list, params, sums) {
                    Ok(mut s) => {
                        s.researches = researches;
                        s.iterations += trials;
                        out[a - range.start] = s;
                    }
                    Err((h_needed, it)) if r_list < r_search && SUPPORT * h_needed <= r_search => {
                        r_list = (SUPPORT * h_needed * LIST_MARGIN).min(r_search);
                        (h0, trials) = (h_needed, trials + it);
                        continue;
                    }
                    Err((h_needed, _)) => {
                        out[a - range.start].h = h_needed;
                        grow_to = grow_to.max(h_needed);
                        still.push(a);
                    }
                }
                break;
            }
        }
        // A particle whose support grew past the search sphere: search again, wider. A
        // non-finite h (NaN input) cannot make progress: give up on it, leaving rho NaN for
        // the caller's finiteness check to report, rather than loop.
        let stuck = !(grow_to.is_finite() && grow_to * 1.25 > h_search);
        if stuck && !still.is_empty() {
            for &a in still.iter() {
                out[a - range.start] = Solved {
                    h: grow_to,
                    rho: f64::NAN,
                    omega: f64::NAN,
                    ..Default::default()
                };
            }
            break;
        }
        std::mem::swap(pending, still);
        h_search = grow_to * 1.25;
        researches += 1;
    }
}

/// Newton–Raphson with bisection bracket on `f(h) = rho(h) - m (eta/h)^3`. `f < 0` as
/// `h -> 0` (only the self term, and `eta^3 > W(0)` normalisation) and `f > 0` for large h,
/// so a bracket always exists. Returns `Err((h, sums done))` if the support `2h` leaves the
/// candidate sphere of radius `r_search` (the caller searches again from `h`). Each trial sums rho and
/// `d rho/d h` only; the velocity divergence and curl are summed once, at the accepted h.
#[inline(always)]
fn newton<K: Kernel, const WIDE: bool>(
    m_a: f64,
    h0: f64,
    list: &mut List,
    r_search: f64,
    params: &DensityParams,
    sums: Sums,
) -> Result<Solved, (f64, usize)> {
    let eta3 = params.eta.powi(3);
    let self_w = 1.0 - sums.self_eps;
    let (mut lo, mut hi) = (0.0f64, f64::INFINITY);
    let mut h = h0;
    let mut it = 0;
    loop {
        it += 1;
        if SUPPORT * h > r_search {
            return Err((h, it - 1));
        }
        let (rho, drho_dh) = rho_sums::<K, WIDE>(m_a, h, list, self_w);
        let rho_h = m_a * eta3 / (h * h * h);
        let f = rho - rho_h;
        let fp = drho_dh + 3.0 * rho_h / h;
        if f < 0.0 {
            lo = lo.max(h);
        } else {
            hi = hi.min(h);
        }
        let mut h_new = h - f / fp;
        if !(fp > 0.0 && h_new > lo && h_new < hi) {
            h_new = if hi.is_finite() {
                0.5 * (lo + hi)
            } else {
                2.0 * h
            };
        }
        let mut limited = false;
        if h_new >= params.h_max {
            h_new = params.h_max;
            limited = true;
        }
        if h_new <= params.h_min {
            h_new = params.h_min;
            limited = true;
        }
        // Converged when the next step would change h by less than the tolerance: h and the
        // rho just computed at it are then consistent and satisfy the h-rho relation to
        // within that tolerance, so no further rho sum is needed.
        let converged = (h_new - h).abs() <= params.tolerance * h;
        if converged || it >= params.max_iterations || (limited && h_new == h) {
            let omega = 1.0 + h / (3.0 * rho) * drho_dh;
            let norm = 1.0 / (omega * rho);
            let (n, div, c) = velocity_sums::<K, WIDE>(h, list);
            let dphi_dh = if sums.softening_dh {
                softening_dh_sum(h, list)
            } else {
                0.0
            };
            return Ok(Solved {
                dphi_dh,
                h,
                rho,
                omega,
                div_v: -div * norm,
                curl_v: norm * (c[0] * c[0] + c[1] * c[1] + c[2] * c[2]).sqrt(),
                n,
                iterations: it,
                converged: converged || limited,
                limited,
                ..Default::default()
            });
        }
        h = h_new;
    }
}

/// `rho(h) = sum_b m_b W(r_ab, h)` with the (bias-corrected) self term, and
/// `d rho/d h = sum_b m_b dW/dh` (Price 2012 eq. 29's sum), in [`LANES`] partial sums.
/// `W = C/H^3 f(q)` and `dW/dh = -SUPPORT C/H^4 (3 f + q f')` with `H = SUPPORT h`, so the
/// common factors leave the loop.
#[inline(always)]
fn rho_sums<K: Kernel, const WIDE: bool>(
    m_a: f64,
    h: f64,
    list: &mut List,
    self_w: f64,
) -> (f64, f64) {
    let hinv = 1.0 / (SUPPORT * h);
    list.kernel::<K>(hinv);
    let n = list.r.len();
    let (m, f, qdf) = (&list.m[..n], &list.f[..n], &list.qdf[..n]);
    let (sw, sd) = if WIDE {
        rho_lanes::<F8>(m, f, qdf)
    } else {
        rho_lanes::<L8>(m, f, qdf)
    };
    let f0 = self_w * m_a * K::f(0.0);
    let sum_w = f0 + lane_sum(sw);
    let sum_d = 3.0 * f0 + lane_sum(sd);
    let c = K::NORM * hinv * hinv * hinv;
    (c * sum_w, -SUPPORT * c * hinv * sum_d)
}

/// Neighbours inside the support and the raw velocity divergence and curl sums at h:
/// `sum_b m_b v_ab . grad_a W_ab` and `sum_b m_b v_ab x grad_a W_ab` (Price 2012
/// eqs. 62–63), normalised by the caller.
#[inline(always)]
fn velocity_sums<K: Kernel, const WIDE: bool>(h: f64, list: &mut List) -> (u32, f64, [f64; 3]) {
    let rmax = SUPPORT * h;
    let hinv = 1.0 / rmax;
    // f'(q)/q into the q f' buffer (done with), as a map that vectorises.
    for (g, &r) in list.qdf.iter_mut().zip(&list.r) {
        *g = K::df_over_q(r * hinv);
    }
    let [dx, dy, dz] = &list.d;
    let [vx, vy, vz] = &list.v;
    let (r, m, dfq) = (&list.r[..], &list.m[..], &list.qdf[..]);
    let (d, v) = ([&dx[..], dy, dz], [&vx[..], vy, vz]);
    let (n, div, curl) = if WIDE {
        velocity_lanes::<F8>(r, m, dfq, d, v, rmax)
    } else {
        velocity_lanes::<L8>(r, m, dfq, d, v, rmax)
    };
    // grad_a W = (x_a - x_b) C/H^5 f'(q)/q.
    let h2 = hinv * hinv;
    let c = K::NORM * h2 * h2 * hinv;
    let sum = |a: [f64; LANES]| c * lane_sum(a);
    (
        n.iter().sum(),
        sum(div),
        [sum(curl[0]), sum(curl[1]), sum(curl[2])],
    )
}

/// `sum_b m_b dphi(r_ab, H)/dH` over the list at `H = SUPPORT h`: the sum of the adaptive
/// softening's correction term ([`crate::gravity::softening::potential_dh`], whose
/// support is the SPH kernel's), in [`LANES`] partial sums. Padding entries are massless.
#[inline(always)]
fn softening_dh_sum(h: f64, list: &List) -> f64 {
    let big_h = SUPPORT * h;
    let hinv = 1.0 / big_h;
    let mut acc = [0.0; LANES];
    for (m, r) in list.m.chunks_exact(LANES).zip(list.r.chunks_exact(LANES)) {
        for l in 0..LANES {
            let q = r[l] * hinv;
            let poly = potential_dh_polynomial(q);
            acc[l] += if q < 1.0 { m[l] * poly } else { 0.0 };
        }
    }
    lane_sum(acc) * hinv * hinv
}

/// The density sums' lanes over blocks of [`LANES`] list entries (`m.len()` a multiple of
/// it): `sw[l] = sum m f` and `sd[l] = sum m (3 f + q f')` over the entries `l, l + 8, ...`,
/// in lanes `V` ([`F8`] in the AVX-512 build of the solve: one vector per sum).
#[inline(always)]
fn rho_lanes<V: Lanes8>(m: &[f64], f: &[f64], qdf: &[f64]) -> ([f64; LANES], [f64; LANES]) {
    let n = m.len();
    assert!(n.is_multiple_of(LANES) && f.len() >= n && qdf.len() >= n);
    let nb = n / LANES;
    let (m, f, qdf) = (blocks(m, nb), blocks(f, nb), blocks(qdf, nb));
    let three = V::splat(3.0);
    let (mut sw, mut sd) = (V::splat(0.0), V::splat(0.0));
    for c in 0..nb {
        let (m, f, g) = (
            V::from_array(m[c]),
            V::from_array(f[c]),
            V::from_array(qdf[c]),
        );
        sw = sw + m * f;
        sd = sd + m * (three * f + g);
    }
    (sw.to_array(), sd.to_array())
}

/// The velocity sums' lanes over blocks of [`LANES`] list entries (`r.len()` a multiple of
/// it), with `g = m f'(q)/q` and `dv . d`, `dv x d` per entry: `n[l]` entries with
/// `r < rmax`, `div[l] = sum g (v . d)`, `curl[k][l] = sum g (v x d)_k`, in lanes `V`.
#[inline(always)]
fn velocity_lanes<V: Lanes8>(
    r: &[f64],
    m: &[f64],
    dfq: &[f64],
    d: [&[f64]; 3],
    v: [&[f64]; 3],
    rmax: f64,
) -> ([u32; LANES], [f64; LANES], [[f64; LANES]; 3]) {
    let n = r.len();
    assert!(n.is_multiple_of(LANES) && m.len() >= n && dfq.len() >= n);
    assert!(d.iter().chain(&v).all(|c| c.len() >= n));
    let nb = n / LANES;
    let (r, m, dfq) = (blocks(r, nb), blocks(m, nb), blocks(dfq, nb));
    let (d, v) = (d.map(|s| blocks(s, nb)), v.map(|s| blocks(s, nb)));
    let mut cnt = [0u32; LANES];
    let mut div = V::splat(0.0);
    let mut curl = [V::splat(0.0); 3];
    for c in 0..nb {
        for l in 0..LANES {
            cnt[l] += (r[c][l] < rmax) as u32;
        }
        let g = V::from_array(m[c]) * V::from_array(dfq[c]);
        let ld = |s: &[[f64; LANES]]| V::from_array(s[c]);
        let ([dx, dy, dz], [vx, vy, vz]) = (d.map(ld), v.map(ld));
        div = div + g * (vx * dx + vy * dy + vz * dz);
        curl[0] = curl[0] + g * (vy * dz - vz * dy);
        curl[1] = curl[1] + g * (vz * dx - vx * dz);
        curl[2] = curl[2] + g * (vx * dy - vy * dx);
    }
    (cnt, div.to_array(), curl.map(V::to_array))
}

/// The first `nb` whole blocks of [`LANES`] entries of `s`.
#[inline(always)]
fn blocks(s: &[f64], nb: usize) -> &[[f64; LANES]] {
    &s.as_chunks::<LANES>().0[..nb]
}
