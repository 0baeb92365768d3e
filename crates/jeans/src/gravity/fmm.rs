//! Fast multipole method on the binary tree (Dehnen 2000 ApJ 536, L39; 2002 JCP 179, 27;
//! 2014 ComAC 1:1): multipoles about each node's centre of mass, a symmetric dual-tree walk
//! in which every accepted cell pair does one mutual M2L (both local expansions from one set
//! of Green-function derivatives) and every near leaf pair one mutual P2P, then L2L down the
//! tree and L2P at the particles. Every interaction acts on both sides with opposite signs,
//! so total momentum is conserved to round-off.
//!
//! The walk is split across threads as in [`crate::tree::walk`]: tasks that run at once own
//! disjoint subtrees, hence disjoint nodes and particles, and each receives its
//! contributions in an order fixed by the tree alone.
//!
//! With a subset of targets (the active particles of individual time steps,
//! [`fmm_gravity_active`]) the walk leaves out every interaction whose two sides hold no
//! target, and of the others the half that no target receives; the downward pass visits only
//! nodes with targets. Each target thus takes the same terms in the same order as in
//! [`fmm_gravity`], hence the same bits.

use super::multipole::Tables;
use super::simd;
use super::softening::pair_potential_and_force;
use crate::arch;
use crate::boundary::Boundary;
use crate::tree::Tree;

/// Accuracy and constants of the gravity solve.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct GravityParams {
    /// Expansion order p (1..=8).
    pub order: usize,
    /// Opening angle of the most massive cell: cells A, B interact by M2L when
    /// `r_A/theta_A + r_B/theta_B < |z_A - z_B|`, with `theta(M)` growing for cells of lower
    /// mass M as in Dehnen (2002, eq. 13): `theta^(p+2)/(1-theta)^2 =
    /// theta_0^(p+2)/(1-theta_0)^2 (M/M_total)^(-1/3)`, so that every cell's contribution has
    /// about the same absolute error.
    pub theta: f64,
    /// Use the mass-dependent theta(M) (true) or the same theta for every cell (default:
    /// theta(M) evens out absolute errors, which on a Plummer sphere made the tail of the
    /// *relative* errors worse: 99th percentile 1.1e-2 against 6.8e-3 at p = 4, theta 0.5).
    pub mass_dependent_theta: bool,
    /// Accuracy-driven acceptance (relative force tolerance, as GADGET's relative criterion
    /// in mutual form): a cell pair is accepted only if, for both sides, the estimated error
    /// `G M (r_A + r_B)^p / d^(p+2)` of the expansion is below `tolerance` times the
    /// smallest acceleration in the receiving cell, taken from a first, cheap solve. `None`:
    /// the geometric criterion alone. With the particle-cell interactions for wide leaves the
    /// 99th percentile error follows the tolerance (Plummer N = 1e5, p = 5: 1.1e-3 at 1e-3,
    /// 5.2e-4 at 5e-4, 1.6e-4 at 1e-4), 15-25% cheaper than the geometric default for a
    /// similar error at N = 1e5, the first solve included.
    pub tolerance: Option<f64>,
    /// Newton's constant in code units.
    pub g: f64,
    /// The walk treats every node of at most this many particles as a leaf (0: the tree's
    /// own leaves), so that the FMM can take larger leaves than the SPH search's tree.
    pub leaf_size: usize,
}

impl Default for GravityParams {
    fn default() -> Self {
        // Measured (jeans bench gravity, Plummer, FMM leaves of 32, every particle up to
        // N = 2e4): p = 5, theta = 0.55 gives a 99th percentile relative force error of
        // 5.2e-4 at N = 1e4, 2e4 and 1e5 (1.7e-4 at 1e6): the 1e-3 goal with a margin of 2
        // at every N. theta = 0.6 reaches 8.3e-4 to 8.9e-4 at 1e4-2e4 (margin 1.2); theta =
        // 0.5 costs 20% more for 2.7e-4 to 3.2e-4.
        GravityParams {
            order: 5,
            theta: 0.55,
            mass_dependent_theta: false,
            tolerance: None,
            g: 1.0,
            leaf_size: DEFAULT_FMM_LEAF,
        }
    }
}

/// Default [`GravityParams::leaf_size`]. With the vector P2P a leaf pair is cheap and an M2L
/// is not: measured (`jeans bench gravity --n 1000000 --theta 0.65`, Plummer, one thread,
/// AVX-512, before the batched M2L) leaves of 12, 24 and 32 cost 3.8, 2.9 and 2.8 us of CPU
/// time per particle.
pub const DEFAULT_FMM_LEAF: usize = 32;

/// Accelerations and potentials (tree order) and what the walk did.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct GravityResult {
    pub acc: Vec<[f64; 3]>,
    pub pot: Vec<f64>,
    pub m2l: u64,
    /// Particle-cell interactions (M2P with its mutual P2L).
    pub m2p: u64,
    pub p2p_pairs: u64,
}

/// Per-node data of the upward pass (read-only during the walk).
pub(super) struct Upward {
    /// Expansion centre, radii, mass and softening support of each node.
    pub(super) geom: Vec<Geom>,
    /// Each node's position among the nodes the walk visits (`u32::MAX` below the gravity
    /// leaves): the multipoles are stored densely by it, so that the walk's reads stay in
    /// fewer cache lines and pages.
    pub(super) slot: Vec<u32>,
    /// The multipoles in the reduced form the M2L uses ([`Tables::reduce_multipoles`]), in
    /// the compact layout ([`Tables::compact`]: `(p + 1)^2` per node instead of
    /// `(p + 1)(p + 2)(p + 3)/6`), by slot.
    pub(super) reduced: Vec<f64>,
    /// Visited nodes in each visited node's subtree (pre-order: the subtree of i holds
    /// slots `slot[i]..slot[i] + nsub[i]`).
    nsub: Vec<u32>,
    /// Accuracy-driven acceptance: tolerance, smallest |a| per node, order, G.
    tolerance: Option<(f64, Vec<f64>, i32, f64)>,
}

/// A node's expansion centre, radii, mass and softening support, in one cache line (the
/// walk reads them together for every pair it tests).
#[derive(Clone, Copy, Default)]
#[repr(align(64))]
pub(super) struct Geom {
    pub(super) z: [f64; 3],
    pub(super) rmax: f64,
    /// `r_max / theta(M)`: the MAC radius.
    pub(super) rcrit: f64,
    pub(super) mass: f64,
    /// Largest softening support `3 eps` in the node.
    pub(super) hsoft: f64,
}

#[derive(Clone, Copy, Debug, Default)]
struct ParticleAcc {
    acc: [f64; 3],
    pot: f64,
}

/// Interaction counts of a node (by slot).
#[derive(Clone, Copy, Debug, Default)]
struct Counts {
    m2l: u64,
    m2p: u64,
    p2p: u64,
}

/// What the walk writes for one subtree: per visited node (by slot, the subtree's root
/// first) its counts and its local expansion (compact layout: the walk writes only
/// `k_z <= 1`; `(p + 1)^2` values per slot, all in one array), and per particle (tree
/// order) its potential and acceleration. Tasks that run at once own disjoint `Sub`s.
struct Sub<'s> {
    counts: &'s mut [Counts],
    local: &'s mut [f64],
    parts: &'s mut [ParticleAcc],
}

/// Below this many particles in a task the walk runs on one thread.
pub(super) const TASK_CUTOFF: usize = 4096;

/// Softened self-gravity of the particles (tree order) by the FMM. `eps` is each particle's
/// Plummer-equivalent softening (support `3 eps`). Isolated boundary only.
pub fn fmm_gravity(
    tree: &Tree,
    pos: &[[f64; 3]],
    mass: &[f64],
    eps: &[f64],
    params: &GravityParams,
) -> Result<GravityResult, String> {
    solve(tree, pos, mass, eps, params, None)
}

/// As [`fmm_gravity`], but accelerations and potentials are computed only for the particles
/// with `active[i]` (tree order); the others' entries are zero. Every particle is a source,
/// at its given position (the targets of individual time steps, with all particles drifted to
/// the current time).
///
/// An active particle's acceleration and potential equal [`fmm_gravity`]'s bit for bit: the
/// walk takes the same interactions in the same order and only leaves out those no target
/// receives, and of a mutual one the side without targets: the P2P rows or target-buffer
/// entries of its particles, its M2P, its L2L and L2P. (The vector kernels' lanes are
/// independent, so a target's sums do not depend on which particles share its lanes; only
/// AVX2's P2P takes the exact division for a group of four lanes when one has `r^2` outside
/// `[1e-30, 1e30]`, where equality may fail.) An M2L with targets on one side only runs the
/// one-sided kernel of that side, an M2P with a cell without targets the M2P alone and one
/// with a leaf (or a batch of its particles) without targets the P2L alone: each the mutual
/// kernel's own statements for that side, so the same bits.
/// The counts are of the work done (one per M2L, M2P particle and P2P pair computed).
/// Cost: the upward pass is over all nodes, as are the tolerance criterion's first solve
/// and O(N) bookkeeping; the walk and the downward pass scale with the cells and leaves
/// that hold targets, so clustered targets are cheap and scattered ones less so (Plummer
/// N = 2e5, one thread, `bench_targets` in `tests/gravity_active.rs`, on an AVX2 machine
/// (one M2L at a time): the innermost 1% in 0.03 of `fmm_gravity`'s time, a random 1% in
/// 0.17-0.18, a random 10% in 0.43-0.45, where nearly every cell pair has a target side;
/// 0.23-0.25 and 0.56-0.59 with mutual kernels only; the batched AVX-512 path is
/// unmeasured).
pub fn fmm_gravity_active(
    tree: &Tree,
    pos: &[[f64; 3]],
    mass: &[f64],
    eps: &[f64],
    params: &GravityParams,
    active: &[bool],
) -> Result<GravityResult, String> {
    if active.len() != pos.len() {
        return Err(format!(
            "gravity: {} activity flags for {} particles",
            active.len(),
            pos.len()
        ));
    }
    solve(tree, pos, mass, eps, params, Some(active))
}

/// [`fmm_gravity_active`], every particle a target where `active` is `None`.
fn solve(
    tree: &Tree,
    pos: &[[f64; 3]],
    mass: &[f64],
    eps: &[f64],
    params: &GravityParams,
    active: Option<&[bool]>,
) -> Result<GravityResult, String> {
    let batched = arch::isa() == arch::Isa::Avx512;
    solve_with(tree, pos, mass, eps, params, active, batched)
}

/// [`solve`] with the batched (AVX-512) M2L, M2P and L2P paths or without: the unit tests
/// take them on any CPU, with the kernels emulated lane by lane ([`simd::emulated`]).
fn solve_with(
    tree: &Tree,
    pos: &[[f64; 3]],
    mass: &[f64],
    eps: &[f64],
    params: &GravityParams,
    active: Option<&[bool]>,
    batched: bool,
) -> Result<GravityResult, String> {
    check(tree, params)?;
    let n = pos.len();
    if n == 0 {
        return Ok(GravityResult::default());
    }
    if let Some(tol) = params.tolerance {
        if !(tol > 0.0 && tol.is_finite()) {
            return Err(format!("gravity: tolerance = {tol} must be finite and > 0"));
        }
    }
    if active.is_some_and(|a| !a.contains(&true)) {
        return Ok(GravityResult {
            acc: vec![[0.0; 3]; n],
            pot: vec![0.0; n],
            ..GravityResult::default()
        });
    }
    let leaves = GravityLeaves::new(tree, params.leaf_size);
    let amin = match params.tolerance {
        None => None,
        Some(tol) => {
            // A cheap first solve (order 2, theta 0.7: 99th percentile error ~1e-1) estimates
            // |a| well enough for the criterion, whose error estimate is itself good to a
            // factor of a few. It is done for every particle, also with few targets: the
            // criterion is mutual (`acceptable` bounds the error on both sides), so the
            // smallest |a| of a cell without targets still decides whether a cell with targets
            // takes it by M2L; leaving it out would change the interaction list, and the
            // targets' results would no longer equal those of `fmm_gravity`.
            let rough = GravityParams {
                order: 2,
                theta: 0.7,
                mass_dependent_theta: false,
                tolerance: None,
                g: params.g,
                leaf_size: params.leaf_size,
            };
            let first = solve_with(tree, pos, mass, eps, &rough, None, batched)?;
            let mut amin = vec![f64::INFINITY; tree.nodes.len()];
            for i in (0..tree.nodes.len()).rev() {
                let node = tree.nodes[i];
                if !leaves.active[i] {
                    continue;
                }
                amin[i] = if leaves.leaf[i] {
                    node.range()
                        .map(|a| {
                            (first.acc[a][0].powi(2)
                                + first.acc[a][1].powi(2)
                                + first.acc[a][2].powi(2))
                            .sqrt()
                        })
                        .fold(f64::INFINITY, f64::min)
                } else {
                    amin[i + 1].min(amin[node.right as usize])
                };
            }
            Some((tol, amin))
        }
    };
    let t = Tables::new(params.order);
    let mut up = upward(tree, &leaves, &t, pos, mass, eps);
    set_critical_radii(&mut up, params);
    if let Some((tol, amin)) = amin {
        up.tolerance = Some((tol, amin, params.order as i32, params.g));
    }
    let targets = Targets::new(tree, &leaves, &up.slot, up.nsub[0] as usize, n, active);
    let walk = Walk {
        tree,
        t: &t,
        up: &up,
        pos,
        mass,
        eps,
        g: params.g,
        soa: Soa {
            x: pos.iter().map(|p| p[0]).collect(),
            y: pos.iter().map(|p| p[1]).collect(),
            z: pos.iter().map(|p| p[2]).collect(),
            gm: mass.iter().map(|m| params.g * m).collect(),
        },
        isa: arch::isa(),
        batched,
        leaf: &leaves.leaf,
        targets: &targets,
    };
    // Local expansions only where the walk goes (not below gravity leaves).
    let n_active = up.nsub[0] as usize;
    let mut counts = vec![Counts::default(); n_active];
    // Written out here rather than left to calloc: untouched pages would be faulted in by
    // the walk's threads at once, which contend in the kernel (measured at N = 1e6, p = 6,
    // theta = 0.75, 2 threads: 1.96 us CPU per particle that way, 1.65-1.69 written out).
    let mut local = Vec::with_capacity(n_active * t.compact_len());
    local.resize(n_active * t.compact_len(), 0.0);
    let mut parts = vec![ParticleAcc::default(); n];
    let mut root = Sub {
        counts: &mut counts,
        local: &mut local,
        parts: &mut parts,
    };
    walk.self_interaction(0, &mut root);
    // Downward pass: each parent's expansion is complete before its children's.
    let mut scratch = DownScratch::new(t.len());
    walk.downward(0, &mut root, &mut scratch);
    // The walk may leave partial sums at particles that are not targets (of mutual kernels
    // it ran whole): zero them.
    let target = |i: usize| active.is_none_or(|a| a[i]);
    Ok(GravityResult {
        acc: (parts.iter().enumerate())
            .map(|(i, p)| if target(i) { p.acc } else { [0.0; 3] })
            .collect(),
        pot: (parts.iter().enumerate())
            .map(|(i, p)| if target(i) { p.pot } else { 0.0 })
            .collect(),
        m2l: counts.iter().map(|n| n.m2l).sum(),
        m2p: counts.iter().map(|n| n.m2p).sum(),
        p2p_pairs: counts.iter().map(|n| n.p2p).sum(),
    })
}

/// The boundary, theta and order checks every FMM solve makes.
pub(super) fn check(tree: &Tree, params: &GravityParams) -> Result<(), String> {
    if let Boundary::Periodic(_) = tree.boundary {
        return Err("gravity: periodic boxes need Ewald summation, which is not implemented; use an open boundary".into());
    }
    if !(params.theta > 0.0 && params.theta < 1.0) {
        return Err(format!(
            "gravity: theta = {} must be in (0, 1)",
            params.theta
        ));
    }
    if !(1..=super::multipole::MAX_ORDER).contains(&params.order) {
        return Err(format!(
            "gravity: order = {} must be in 1..={}",
            params.order,
            super::multipole::MAX_ORDER
        ));
    }
    Ok(())
}

/// A node holds no targets, some, or only targets ([`Targets::node`]).
const NO_SINKS: u8 = 0;
const SOME_SINKS: u8 = 1;
const ALL_SINKS: u8 = 2;

/// The particles whose field is wanted (the targets), per node: the walk skips what no target
/// receives.
struct Targets {
    /// Per tree node (visited ones only): [`NO_SINKS`], [`SOME_SINKS`] or [`ALL_SINKS`].
    node: Vec<u8>,
    /// The same by slot, for the M2L queue (which holds slots).
    slot: Vec<u8>,
    /// Targets before each tree-order particle (`n + 1` entries): those of node i are
    /// `list[before[start]..before[end]]`.
    before: Vec<u32>,
    /// The targets' tree-order indices, increasing.
    list: Vec<u32>,
}

impl Targets {
    fn new(
        tree: &Tree,
        leaves: &GravityLeaves,
        slot: &[u32],
        n_slots: usize,
        n: usize,
        active: Option<&[bool]>,
    ) -> Targets {
        let mut before = Vec::with_capacity(n + 1);
        let mut list = Vec::with_capacity(active.map_or(n, |_| 0));
        before.push(0);
        for i in 0..n {
            if active.is_none_or(|a| a[i]) {
                list.push(i as u32);
            }
            before.push(list.len() as u32);
        }
        let mut node = vec![NO_SINKS; tree.nodes.len()];
        let mut by_slot = vec![NO_SINKS; n_slots];
        for (i, nd) in tree.nodes.iter().enumerate() {
            if !leaves.active[i] {
                continue;
            }
            let r = nd.range();
            let k = (before[r.end] - before[r.start]) as usize;
            node[i] = match k {
                0 => NO_SINKS,
                k if k == r.len() => ALL_SINKS,
                _ => SOME_SINKS,
            };
            by_slot[slot[i] as usize] = node[i];
        }
        Targets {
            node,
            slot: by_slot,
            before,
            list,
        }
    }

    /// The targets of node i (tree-order indices).
    fn of(&self, tree: &Tree, i: usize) -> &[u32] {
        let r = tree.nodes[i].range();
        &self.list[self.before[r.start] as usize..self.before[r.end] as usize]
    }
}

/// Which nodes the FMM treats as leaves (`leaf`: a tree leaf, or at most `leaf_size`
/// particles under a parent with more) and which it visits at all (`active`: not below a
/// gravity leaf).
pub(super) struct GravityLeaves {
    pub(super) leaf: Vec<bool>,
    pub(super) active: Vec<bool>,
}

impl GravityLeaves {
    pub(super) fn new(tree: &Tree, leaf_size: usize) -> Self {
        let nn = tree.nodes.len();
        let mut leaf = vec![false; nn];
        let mut active = vec![false; nn];
        active[0] = true;
        // Pre-order: a parent is decided before its children.
        for i in 0..nn {
            let node = &tree.nodes[i];
            if !active[i] {
                continue;
            }
            leaf[i] = node.is_leaf() || node.count as usize <= leaf_size;
            if !leaf[i] {
                active[i + 1] = true;
                active[node.right as usize] = true;
            }
        }
        GravityLeaves { leaf, active }
    }
}

pub(super) fn upward(
    tree: &Tree,
    leaves: &GravityLeaves,
    t: &Tables,
    pos: &[[f64; 3]],
    mass: &[f64],
    eps: &[f64],
) -> Upward {
    let nn = tree.nodes.len();
    let nt = t.len();
    let mut slot = vec![u32::MAX; nn];
    let mut n_active = 0;
    for i in 0..nn {
        if leaves.active[i] {
            slot[i] = n_active as u32;
            n_active += 1;
        }
    }
    // Full multipoles for the M2M, by slot; pre-order, so a parent's slot precedes its
    // children's.
    let mut mult = vec![0.0; n_active * nt];
    let mut up = Upward {
        geom: vec![Geom::default(); nn],
        slot,
        reduced: vec![0.0; n_active * t.compact_len()],
        nsub: vec![0; nn],
        tolerance: None,
    };
    for i in (0..nn).rev() {
        let node = tree.nodes[i];
        if !leaves.active[i] {
            continue;
        }
        if leaves.leaf[i] {
            let (mut m, mut c) = (0.0, [0.0; 3]);
            for a in node.range() {
                m += mass[a];
                for k in 0..3 {
                    c[k] += mass[a] * pos[a][k];
                }
                up.geom[i].hsoft = up.geom[i]
                    .hsoft
                    .max(super::softening::SUPPORT_PER_EPS * eps[a]);
            }
            let z = if m > 0.0 {
                [c[0] / m, c[1] / m, c[2] / m]
            } else {
                centre(&node.lo, &node.hi)
            };
            let mut r2: f64 = 0.0;
            let si = up.slot[i] as usize;
            let mult = &mut mult[si * nt..(si + 1) * nt];
            for a in node.range() {
                let d = [pos[a][0] - z[0], pos[a][1] - z[1], pos[a][2] - z[2]];
                r2 = r2.max(d[0] * d[0] + d[1] * d[1] + d[2] * d[2]);
                t.p2m(mass[a], pos[a], z, mult);
            }
            up.geom[i].z = z;
            up.geom[i].rmax = r2.sqrt();
            up.geom[i].mass = m;
        } else {
            let (l, r) = (i + 1, node.right as usize);
            let m = up.geom[l].mass + up.geom[r].mass;
            let z = if m > 0.0 {
                [0, 1, 2].map(|k| {
                    (up.geom[l].mass * up.geom[l].z[k] + up.geom[r].mass * up.geom[r].z[k]) / m
                })
            } else {
                centre(&node.lo, &node.hi)
            };
            // Children come after their parent in pre-order: M2M straight into the parent's slot.
            let si = up.slot[i] as usize;
            let (head, tail) = mult.split_at_mut((si + 1) * nt);
            let parent = &mut head[si * nt..];
            let mut rmax: f64 = 0.0;
            for c in [l, r] {
                let d = [
                    up.geom[c].z[0] - z[0],
                    up.geom[c].z[1] - z[1],
                    up.geom[c].z[2] - z[2],
                ];
                let off = (up.slot[c] as usize - si - 1) * nt;
                t.m2m(&tail[off..off + nt], d, parent);
                rmax = rmax.max((d[0] * d[0] + d[1] * d[1] + d[2] * d[2]).sqrt() + up.geom[c].rmax);
            }
            // The box's farthest corner bounds the radius too; take the tighter bound.
            let corner = (0..3)
                .map(|k| {
                    (z[k] - node.lo[k])
                        .abs()
                        .max((node.hi[k] - z[k]).abs())
                        .powi(2)
                })
                .sum::<f64>()
                .sqrt();
            up.geom[i].rmax = rmax.min(corner);

            up.geom[i].z = z;
            up.geom[i].hsoft = up.geom[l].hsoft.max(up.geom[r].hsoft);
            up.geom[i].mass = m;
        }
    }
    // Visited nodes per subtree (the walk slices its outputs by them).
    for i in (0..nn).rev() {
        if leaves.active[i] {
            up.nsub[i] = 1;
            if !leaves.leaf[i] {
                up.nsub[i] += up.nsub[i + 1] + up.nsub[tree.nodes[i].right as usize];
            }
        }
    }
    let mut full = vec![0.0; nt];
    for (m, r) in mult
        .chunks_exact(nt)
        .zip(up.reduced.chunks_exact_mut(t.compact_len()))
    {
        t.reduce_multipoles(m, &mut full);
        t.to_compact(&full, r);
    }
    up
}

/// theta(M) per cell (Dehnen 2002 eq. 13, written for order p) and the MAC radii.
pub(super) fn set_critical_radii(up: &mut Upward, params: &GravityParams) {
    let p = params.order as i32;
    let t0 = params.theta;
    let total = up.geom[0].mass;
    let lhs0 = t0.powi(p + 2) / (1.0 - t0).powi(2);
    for i in 0..up.geom.len() {
        let theta = if params.mass_dependent_theta && total > 0.0 && up.geom[i].mass > 0.0 {
            let target = lhs0 * (up.geom[i].mass / total).powf(-1.0 / 3.0);
            // theta^(p+2)/(1-theta)^2 increases from 0 to infinity on (0, 1): bisect.
            let (mut lo, mut hi): (f64, f64) = (t0, 0.99);
            if hi.powi(p + 2) / (1.0 - hi).powi(2) <= target {
                hi
            } else {
                for _ in 0..60 {
                    let mid = 0.5 * (lo + hi);
                    if mid.powi(p + 2) / (1.0 - mid).powi(2) < target {
                        lo = mid;
                    } else {
                        hi = mid;
                    }
                }
                0.5 * (lo + hi)
            }
        } else {
            t0
        };
        up.geom[i].rcrit = up.geom[i].rmax / theta;
    }
}

fn centre(lo: &[f64; 3], hi: &[f64; 3]) -> [f64; 3] {
    [
        0.5 * (lo[0] + hi[0]),
        0.5 * (lo[1] + hi[1]),
        0.5 * (lo[2] + hi[2]),
    ]
}

struct Walk<'a> {
    tree: &'a Tree,
    t: &'a Tables,
    up: &'a Upward,
    pos: &'a [[f64; 3]],
    mass: &'a [f64],
    eps: &'a [f64],
    g: f64,
    soa: Soa,
    isa: arch::Isa,
    /// Whether the M2L, M2P and L2P take the batched kernels (AVX-512).
    batched: bool,
    /// Gravity leaves ([`GravityLeaves`]).
    leaf: &'a [bool],
    targets: &'a Targets,
}

/// An accepted cell pair whose M2L waits for a full batch: the slots of a, in the first
/// subtree of the recursion that queued it, and of b, in the second; `r = z_a - z_b`.
#[derive(Clone, Copy)]
struct M2lPair {
    a: u32,
    b: u32,
    r: [f64; 3],
}

/// Positions and `G m` as separate arrays, for the vectorised leaf-pair kernel.
struct Soa {
    x: Vec<f64>,
    y: Vec<f64>,
    z: Vec<f64>,
    gm: Vec<f64>,
}

/// One side of the multipole acceptance test: a cell, or a single particle (radius 0).
#[derive(Clone, Copy)]
struct Side {
    radius: f64,
    /// `radius / theta`.
    rcrit: f64,
    mass: f64,
    /// The node whose smallest |a| bounds this side's (tolerance criterion).
    node: usize,
    /// Largest softening support.
    soft: f64,
}

/// Largest leaf the vectorised P2P takes (larger ones use the scalar loop).
const P2P_MAX: usize = 64;

/// [`arch::add_lanes_to_rows`] of the first `len` lanes for the lanes with their bit set in
/// `want` only. Each coefficient takes its lanes' terms in increasing lane order, as there,
/// so the sums are the same bit for bit.
fn add_wanted_lanes(
    isa: arch::Isa,
    lanes: &[arch::Lane8],
    at: &[usize; arch::BATCH],
    len: usize,
    want: u32,
    dst: &mut [f64],
) {
    if want == (1u32 << len) - 1 {
        arch::add_lanes_to_rows(isa, lanes, at, len, dst);
        return;
    }
    for (l, &a) in at.iter().enumerate().take(len) {
        if want >> l & 1 == 1 {
            for (d, v) in dst[a..a + lanes.len()].iter_mut().zip(lanes) {
                *d += v[l];
            }
        }
    }
}

/// Pairs of an M2L window ([`Walk::m2l_window_mixed`]): enough batches that splitting
/// them by kind leaves few lanes unused, few enough that their results stay in cache.
const M2L_WINDOW: usize = 16 * arch::BATCH;

/// The lane buffers of a batched M2L: both sides' multipoles and local expansions.
struct M2lLanes<'a> {
    ma: &'a mut [arch::Lane8],
    mb: &'a mut [arch::Lane8],
    la: &'a mut [arch::Lane8],
    lb: &'a mut [arch::Lane8],
}

impl Walk<'_> {
    /// Splits the outputs of subtree `i` (whose first entries are node i's) into those of
    /// its children's subtrees.
    fn split<'s>(&self, i: usize, sub: &'s mut Sub<'_>) -> Split<'s> {
        let l = i + 1;
        let nl = self.up.nsub[l] as usize;
        let nc = self.t.compact_len();
        let (cl, cr) = sub.counts[1..].split_at_mut(nl);
        let (ll, lr) = sub.local[nc..].split_at_mut(nl * nc);
        let (pl, pr) = sub.parts.split_at_mut(self.tree.nodes[l].count as usize);
        Split {
            left: (
                l,
                Sub {
                    counts: cl,
                    local: ll,
                    parts: pl,
                },
            ),
            right: (
                self.tree.nodes[i].right as usize,
                Sub {
                    counts: cr,
                    local: lr,
                    parts: pr,
                },
            ),
        }
    }

    fn self_interaction(&self, i: usize, sub: &mut Sub) {
        let node = &self.tree.nodes[i];
        if self.targets.node[i] == NO_SINKS {
            // Every pair within has no target on either side.
            return;
        }
        if self.leaf[i] {
            self.p2p_self(i, &mut sub.counts[0], sub.parts);
            return;
        }
        let big = node.count as usize > TASK_CUTOFF;
        let s = self.split(i, sub);
        let ((l, mut sl), (r, mut sr)) = (s.left, s.right);
        if big {
            rayon::join(
                || self.self_interaction(l, &mut sl),
                || self.self_interaction(r, &mut sr),
            );
        } else {
            self.self_interaction(l, &mut sl);
            self.self_interaction(r, &mut sr);
        }
        self.mutual_root(l, &mut sl, r, &mut sr);
    }

    /// The mutual interactions of subtrees a and b, the M2Ls of cell pairs queued and done
    /// in batches of [`arch::BATCH`] at the end (in queue order, so the sums do not depend on
    /// the thread count).
    fn mutual_root(&self, a: usize, sa: &mut Sub, b: usize, sb: &mut Sub) {
        let mut q = Vec::new();
        self.mutual(a, sa, b, sb, &mut q);
        self.flush_m2l(&q, a, sa, b, sb);
    }

    /// The queued M2Ls, [`arch::BATCH`] pairs per call of the generated kernel: gather the
    /// pairs' reduced multipoles into lanes, then add each lane's result to its cells.
    /// A pair with targets on one side only takes the one-sided kernel of that side (the
    /// walk queued only pairs with targets on at least one side).
    fn flush_m2l(&self, q: &[M2lPair], a0: usize, sa: &mut Sub, b0: usize, sb: &mut Sub) {
        if q.is_empty() {
            return;
        }
        let (nt, nc) = (self.t.len(), self.t.compact_len());
        sa.counts[0].m2l += q.len() as u64;
        let (sa0, sb0) = (self.up.slot[a0] as usize, self.up.slot[b0] as usize);
        let reduced = &self.up.reduced;
        let wanted = |slot: u32| self.targets.slot[slot as usize] != NO_SINKS;
        if !self.batched {
            // Eight lanes of f64 fill 16 AVX2 registers twice over: the batched kernel
            // spills and is slower there than one pair at a time (measured, N = 1e6,
            // p = 5, theta 0.65, one thread, CPU time of the whole force: AVX2 3.25
            // against 3.13 us per particle, portable code 6.87 against 5.36).
            let mut d = [0.0; 165];
            for e in q {
                let (ia, ib) = (e.a as usize * nc, e.b as usize * nc);
                let (oa, ob) = ((e.a as usize - sa0) * nc, (e.b as usize - sb0) * nc);
                self.t.derivatives_reduced(e.r, &mut d[..nt]);
                let (ma, mb) = (&reduced[ia..ia + nc], &reduced[ib..ib + nc]);
                let (la, lb) = (&mut sa.local[oa..oa + nc], &mut sb.local[ob..ob + nc]);
                match (wanted(e.a), wanted(e.b)) {
                    (true, true) => self.t.m2l_mutual_reduced(&d[..nt], self.g, ma, mb, la, lb),
                    (true, false) => self.t.m2l_into_a_reduced(&d[..nt], self.g, mb, la),
                    _ => self.t.m2l_into_b_reduced(&d[..nt], self.g, ma, lb),
                }
            }
            return;
        }
        const B: usize = arch::BATCH;
        LANE_SCRATCH.with_borrow_mut(|buf| {
            if buf.len() < 4 * nc {
                buf.resize(4 * nc, [0.0; B]);
            }
            let (ma, rest) = buf.split_at_mut(nc);
            let (mb, rest) = rest.split_at_mut(nc);
            let (la, lb) = rest.split_at_mut(nc);
            let mut lanes = M2lLanes {
                ma: &mut ma[..nc],
                mb: &mut mb[..nc],
                la: &mut la[..nc],
                lb: &mut lb[..nc],
            };
            ROW_SCRATCH.with_borrow_mut(|rows| {
                for w in q.chunks(M2L_WINDOW) {
                    // Split by kind only where that saves a whole batch or more (the
                    // one-sided ones being cheaper still): the results then take a detour
                    // through the row buffer.
                    let one_a = w.iter().filter(|e| !wanted(e.b)).count();
                    let one_b = w.iter().filter(|e| !wanted(e.a)).count();
                    let two = w.len() - one_a - one_b;
                    let split = two.div_ceil(B) + one_a.div_ceil(B) + one_b.div_ceil(B);
                    if split < w.len().div_ceil(B) {
                        self.m2l_window_mixed(w, sa0, sa, sb0, sb, &mut lanes, rows);
                    } else {
                        self.m2l_window_mutual(w, sa0, sa, sb0, sb, &mut lanes);
                    }
                }
            });
        });
    }

    /// Batched mutual M2Ls of a window of pairs, each lane added to its cells where they
    /// hold targets.
    fn m2l_window_mutual(
        &self,
        w: &[M2lPair],
        sa0: usize,
        sa: &mut Sub,
        sb0: usize,
        sb: &mut Sub,
        x: &mut M2lLanes,
    ) {
        const B: usize = arch::BATCH;
        let nc = self.t.compact_len();
        let reduced = &self.up.reduced;
        let wanted = |slot: u32| self.targets.slot[slot as usize] != NO_SINKS;
        for chunk in w.chunks(B) {
            // Unused lanes compute a harmless pair at unit distance with the first pair's
            // multipoles; they are not added.
            let mut r = [[1.0; B], [0.0; B], [0.0; B]];
            let (mut ia, mut ib) = ([chunk[0].a as usize * nc; B], [chunk[0].b as usize * nc; B]);
            let (mut oa, mut ob) = ([0; B], [0; B]);
            // The lanes whose side a (b) has targets.
            let (mut want_a, mut want_b) = (0u32, 0u32);
            for (l, e) in chunk.iter().enumerate() {
                for k in 0..3 {
                    r[k][l] = e.r[k];
                }
                (ia[l], ib[l]) = (e.a as usize * nc, e.b as usize * nc);
                (oa[l], ob[l]) = ((e.a as usize - sa0) * nc, (e.b as usize - sb0) * nc);
                want_a |= (wanted(e.a) as u32) << l;
                want_b |= (wanted(e.b) as u32) << l;
            }
            arch::rows_to_lanes(self.isa, reduced, &ia, x.ma);
            arch::rows_to_lanes(self.isa, reduced, &ib, x.mb);
            simd::m2l_batch(self.isa, self.t.order, r, self.g, x.ma, x.mb, x.la, x.lb);
            // sa and sb are disjoint, so adding all of a's lanes first keeps each
            // coefficient's order of terms.
            add_wanted_lanes(self.isa, x.la, &oa, chunk.len(), want_a, sa.local);
            add_wanted_lanes(self.isa, x.lb, &ob, chunk.len(), want_b, sb.local);
        }
    }

    /// Batched M2Ls of a window of pairs of which some have targets on one side only: the
    /// two-sided pairs, those for a alone and those for b alone each fill their own lanes
    /// (the one-sided kernels compute only the wanted side), the results are stored as rows
    /// by the pair's place in the window and then added to the cells in window order, so
    /// that each coefficient takes its terms in queue order as in
    /// [`Self::m2l_window_mutual`] (the same bits; lanes are independent).
    #[allow(clippy::too_many_arguments)]
    fn m2l_window_mixed(
        &self,
        w: &[M2lPair],
        sa0: usize,
        sa: &mut Sub,
        sb0: usize,
        sb: &mut Sub,
        x: &mut M2lLanes,
        rows: &mut Vec<f64>,
    ) {
        const B: usize = arch::BATCH;
        let nc = self.t.compact_len();
        let reduced = &self.up.reduced;
        let wanted = |slot: u32| self.targets.slot[slot as usize] != NO_SINKS;
        if rows.len() < 2 * M2L_WINDOW * nc {
            rows.resize(2 * M2L_WINDOW * nc, 0.0);
        }
        let (rows_a, rows_b) = rows.split_at_mut(M2L_WINDOW * nc);
        // The pairs' places in the window by kind: both sides, a alone, b alone.
        let mut kind = [[0u16; M2L_WINDOW]; 3];
        let mut len = [0usize; 3];
        for (i, e) in w.iter().enumerate() {
            let k = match (wanted(e.a), wanted(e.b)) {
                (true, true) => 0,
                (true, false) => 1,
                _ => 2,
            };
            kind[k][len[k]] = i as u16;
            len[k] += 1;
        }
        for k in 0..3 {
            for chunk in kind[k][..len[k]].chunks(B) {
                // Unused lanes as in `m2l_window_mutual`; they are not stored.
                let first = &w[chunk[0] as usize];
                let mut r = [[1.0; B], [0.0; B], [0.0; B]];
                let (mut ia, mut ib) = ([first.a as usize * nc; B], [first.b as usize * nc; B]);
                let mut at = [0; B];
                for (l, &i) in chunk.iter().enumerate() {
                    let e = &w[i as usize];
                    for c in 0..3 {
                        r[c][l] = e.r[c];
                    }
                    (ia[l], ib[l]) = (e.a as usize * nc, e.b as usize * nc);
                    at[l] = i as usize * nc;
                }
                let (p, g, n) = (self.t.order, self.g, chunk.len());
                if k != 2 {
                    arch::rows_to_lanes(self.isa, reduced, &ib, x.mb);
                }
                if k != 1 {
                    arch::rows_to_lanes(self.isa, reduced, &ia, x.ma);
                }
                match k {
                    0 => simd::m2l_batch(self.isa, p, r, g, x.ma, x.mb, x.la, x.lb),
                    1 => simd::m2l_batch_a(self.isa, p, r, g, x.mb, x.la),
                    _ => simd::m2l_batch_b(self.isa, p, r, g, x.ma, x.lb),
                }
                if k != 2 {
                    arch::store_lanes_to_rows(self.isa, x.la, &at, n, rows_a);
                }
                if k != 1 {
                    arch::store_lanes_to_rows(self.isa, x.lb, &at, n, rows_b);
                }
            }
        }
        for (i, e) in w.iter().enumerate() {
            let row = i * nc..(i + 1) * nc;
            if wanted(e.a) {
                let oa = (e.a as usize - sa0) * nc;
                for (d, v) in sa.local[oa..oa + nc].iter_mut().zip(&rows_a[row.clone()]) {
                    *d += v;
                }
            }
            if wanted(e.b) {
                let ob = (e.b as usize - sb0) * nc;
                for (d, v) in sb.local[ob..ob + nc].iter_mut().zip(&rows_b[row]) {
                    *d += v;
                }
            }
        }
    }

    /// The separation `z_a - z_b` if cells a and b are accepted for an M2L
    /// ([`Self::acceptable`]).
    fn accept(&self, a: usize, b: usize) -> Option<[f64; 3]> {
        let r = [
            self.up.geom[a].z[0] - self.up.geom[b].z[0],
            self.up.geom[a].z[1] - self.up.geom[b].z[1],
            self.up.geom[a].z[2] - self.up.geom[b].z[2],
        ];
        let dist = (r[0] * r[0] + r[1] * r[1] + r[2] * r[2]).sqrt();
        self.acceptable(dist, self.cell(a), self.cell(b))
            .then_some(r)
    }

    /// A node as one side of the acceptance test.
    fn cell(&self, i: usize) -> Side {
        Side {
            radius: self.up.geom[i].rmax,
            rcrit: self.up.geom[i].rcrit,
            mass: self.up.geom[i].mass,
            node: i,
            soft: self.up.geom[i].hsoft,
        }
    }

    /// Multipole acceptance of two sides at distance `dist` between their expansion centres:
    /// well separated by theta (or, with a tolerance, by the error estimate, with theta
    /// only capping how close they may be so that the expansion converges), and beyond the
    /// softening, so that the Newtonian expansion is exact for every pair it replaces.
    fn acceptable(&self, dist: f64, a: Side, b: Side) -> bool {
        let up = self.up;
        let sum = a.radius + b.radius;
        let separated = match &up.tolerance {
            Some((tol, amin, p, g)) => {
                let err = g * sum.powi(*p) / dist.powi(*p + 2);
                sum < 0.8 * dist
                    && err * b.mass <= tol * amin[a.node]
                    && err * a.mass <= tol * amin[b.node]
            }
            None => a.rcrit + b.rcrit < dist,
        };
        separated && dist - sum > a.soft.max(b.soft)
    }

    fn mutual(&self, a: usize, sa: &mut Sub, b: usize, sb: &mut Sub, q: &mut Vec<M2lPair>) {
        if self.targets.node[a] == NO_SINKS && self.targets.node[b] == NO_SINKS {
            return;
        }
        if let Some(r) = self.accept(a, b) {
            q.push(M2lPair {
                a: self.up.slot[a],
                b: self.up.slot[b],
                r,
            });
            return;
        }
        let (ta, tb) = (&self.tree.nodes[a], &self.tree.nodes[b]);
        match (self.leaf[a], self.leaf[b]) {
            (true, true) => self.p2p_mutual(a, &mut sa.counts[0], sa.parts, b, sb.parts),
            (false, true) => {
                if !self.leaf_cell(b, sb.parts, a, sa) {
                    self.split_first(a, sa, b, sb, q)
                }
            }
            (true, false) => {
                if !self.leaf_cell(a, sa.parts, b, sb) {
                    self.split_second(a, sa, b, sb, q)
                }
            }
            (false, false) => {
                let (ra, rb) = (self.up.geom[a].rmax, self.up.geom[b].rmax);
                if (ta.count + tb.count) as usize > TASK_CUTOFF && ra < 2.0 * rb && rb < 2.0 * ra {
                    // Both split; the two pairs of each round touch disjoint subtrees.
                    let xa = self.split(a, sa);
                    let xb = self.split(b, sb);
                    let ((a1, mut sa1), (a2, mut sa2)) = (xa.left, xa.right);
                    let ((b1, mut sb1), (b2, mut sb2)) = (xb.left, xb.right);
                    rayon::join(
                        || self.mutual_root(a1, &mut sa1, b1, &mut sb1),
                        || self.mutual_root(a2, &mut sa2, b2, &mut sb2),
                    );
                    rayon::join(
                        || self.mutual_root(a1, &mut sa1, b2, &mut sb2),
                        || self.mutual_root(a2, &mut sa2, b1, &mut sb1),
                    );
                } else if ra >= rb {
                    self.split_first(a, sa, b, sb, q);
                } else {
                    self.split_second(a, sa, b, sb, q);
                }
            }
        }
    }

    fn split_first(&self, a: usize, sa: &mut Sub, b: usize, sb: &mut Sub, q: &mut Vec<M2lPair>) {
        let s = self.split(a, sa);
        let ((a1, mut sa1), (a2, mut sa2)) = (s.left, s.right);
        self.mutual(a1, &mut sa1, b, sb, q);
        self.mutual(a2, &mut sa2, b, sb, q);
    }

    fn split_second(&self, a: usize, sa: &mut Sub, b: usize, sb: &mut Sub, q: &mut Vec<M2lPair>) {
        let s = self.split(b, sb);
        let ((b1, mut sb1), (b2, mut sb2)) = (s.left, s.right);
        self.mutual(a, sa, b1, &mut sb1, q);
        self.mutual(a, sa, b2, &mut sb2, q);
    }

    /// Leaf `a` against cell `b` particle by particle (M2P and its mutual P2L), if B's
    /// expansion is acceptable as seen from each particle of A: then A's own extent, which
    /// limits the accuracy of an M2L (a sparse leaf can be wide), does not enter, and B need
    /// not be opened down to its leaves. Returns false (nothing done) otherwise.
    fn leaf_cell(&self, a: usize, pa: &mut [ParticleAcc], b: usize, sb: &mut Sub) -> bool {
        let zb = self.up.geom[b].z;
        let rb = self.up.geom[b].rmax;
        let range = self.tree.nodes[a].range();
        if self.up.geom[a].rmax < rb {
            return false;
        }
        for i in range.clone() {
            let r = [
                self.pos[i][0] - zb[0],
                self.pos[i][1] - zb[1],
                self.pos[i][2] - zb[2],
            ];
            let dist = (r[0] * r[0] + r[1] * r[1] + r[2] * r[2]).sqrt();
            // Particle i is a side of radius zero, with its leaf's smallest |a|.
            let point = Side {
                radius: 0.0,
                rcrit: 0.0,
                mass: self.mass[i],
                node: a,
                soft: super::softening::SUPPORT_PER_EPS * self.eps[i],
            };
            if !self.acceptable(dist, point, self.cell(b)) {
                return false;
            }
        }
        let (nt, nc) = (self.t.len(), self.t.compact_len());
        let ib = self.up.slot[b] as usize * nc;
        let mb = &self.up.reduced[ib..ib + nc];
        if self.targets.node[b] == NO_SINKS {
            self.m2p_targets(a, pa, zb, mb, &mut sb.counts[0]);
            return true;
        }
        sb.counts[0].m2p += range.len() as u64;
        let lb_node = &mut sb.local[..nc];
        // Particles (or batches of them) without a target take the P2L alone.
        let before = &self.targets.before;
        let has_target = |r: std::ops::Range<usize>| before[r.end] > before[r.start];
        if !self.batched {
            // One particle at a time, as for the M2L (see `flush_m2l`).
            let mut d = [0.0; 165];
            for (i, oi) in range.zip(pa.iter_mut()) {
                let r = [
                    self.pos[i][0] - zb[0],
                    self.pos[i][1] - zb[1],
                    self.pos[i][2] - zb[2],
                ];
                self.t.derivatives_reduced(r, &mut d[..nt]);
                if !has_target(i..i + 1) {
                    self.t.p2l_reduced(&d[..nt], self.g, self.mass[i], lb_node);
                    continue;
                }
                let (phi, acc) =
                    self.t
                        .m2p_p2l_reduced(&d[..nt], self.g, self.mass[i], mb, lb_node);
                oi.pot += phi;
                for k in 0..3 {
                    oi.acc[k] += acc[k];
                }
            }
            return true;
        }
        const B: usize = arch::BATCH;
        // The kernel accumulates into its lanes.
        zeroed_lanes(nc, |lb| {
            let start = range.start;
            for (c, chunk) in pa.chunks_mut(B).enumerate() {
                // Unused lanes: a massless particle at unit distance (no P2L, result not used).
                let mut r = [[1.0; B], [0.0; B], [0.0; B]];
                let mut gm = [0.0; B];
                for l in 0..chunk.len() {
                    let i = start + c * B + l;
                    for k in 0..3 {
                        r[k][l] = self.pos[i][k] - zb[k];
                    }
                    gm[l] = self.g * self.mass[i];
                }
                // The same lanes take the same particles either way: the P2L's sums keep
                // their order.
                let i0 = start + c * B;
                if !has_target(i0..i0 + chunk.len()) {
                    simd::p2l_batch(self.isa, self.t.order, r, gm, lb);
                    continue;
                }
                let f = simd::m2p_batch(self.isa, self.t.order, r, self.g, gm, mb, lb);
                for (l, oi) in chunk.iter_mut().enumerate() {
                    oi.pot += f[0][l];
                    for k in 0..3 {
                        oi.acc[k] += f[1 + k][l];
                    }
                }
            }
            for (dst, lane) in lb_node.iter_mut().zip(lb.iter()) {
                *dst += lane.iter().sum::<f64>();
            }
        });
        true
    }

    /// The M2P of [`Self::leaf_cell`] at leaf A's targets alone, for a cell B without targets
    /// (whose P2L no one wants): the M2P kernel without its P2L, the same arithmetic per
    /// lane or particle, so the same bits.
    fn m2p_targets(
        &self,
        a: usize,
        pa: &mut [ParticleAcc],
        zb: [f64; 3],
        mb: &[f64],
        nb: &mut Counts,
    ) {
        let list = self.targets.of(self.tree, a);
        let start = self.tree.nodes[a].start as usize;
        nb.m2p += list.len() as u64;
        let nt = self.t.len();
        let rel = |i: usize| {
            [
                self.pos[i][0] - zb[0],
                self.pos[i][1] - zb[1],
                self.pos[i][2] - zb[2],
            ]
        };
        if !self.batched {
            let mut d = [0.0; 165];
            for &i in list {
                let i = i as usize;
                self.t.derivatives_reduced(rel(i), &mut d[..nt]);
                let (phi, acc) = self.t.m2p_reduced(&d[..nt], self.g, mb);
                let oi = &mut pa[i - start];
                oi.pot += phi;
                for k in 0..3 {
                    oi.acc[k] += acc[k];
                }
            }
            return;
        }
        const B: usize = arch::BATCH;
        for chunk in list.chunks(B) {
            let mut r = [[1.0; B], [0.0; B], [0.0; B]];
            for (l, &i) in chunk.iter().enumerate() {
                let x = rel(i as usize);
                for k in 0..3 {
                    r[k][l] = x[k];
                }
            }
            let f = simd::m2p_only_batch(self.isa, self.t.order, r, self.g, mb);
            for (l, &i) in chunk.iter().enumerate() {
                let oi = &mut pa[i as usize - start];
                oi.pot += f[0][l];
                for k in 0..3 {
                    oi.acc[k] += f[1 + k][l];
                }
            }
        }
    }

    #[inline(always)]
    fn pair(&self, i: usize, j: usize, oi: &mut ParticleAcc, oj: &mut ParticleAcc) {
        let (xi, xj) = (self.pos[i], self.pos[j]);
        let d = [xi[0] - xj[0], xi[1] - xj[1], xi[2] - xj[2]];
        let r2 = d[0] * d[0] + d[1] * d[1] + d[2] * d[2];
        let (phi, f) = pair_potential_and_force(r2, self.eps[i], self.eps[j]);
        let (gi, gj) = (self.g * self.mass[j], self.g * self.mass[i]);
        for k in 0..3 {
            oi.acc[k] -= gi * f * d[k];
            oj.acc[k] += gj * f * d[k];
        }
        oi.pot += gi * phi;
        oj.pot += gj * phi;
    }

    fn p2p_self(&self, a: usize, na: &mut Counts, pa: &mut [ParticleAcc]) {
        let rg = self.tree.nodes[a].range();
        na.p2p += (rg.len() * rg.len().saturating_sub(1) / 2) as u64;
        if rg.len() <= P2P_MAX {
            self.p2p_near(rg, pa, None);
            return;
        }
        for i in 0..rg.len() {
            for j in i + 1..rg.len() {
                let (lo, hi) = pa.split_at_mut(j);
                self.pair(rg.start + i, rg.start + j, &mut lo[i], &mut hi[0]);
            }
        }
    }

    fn p2p_mutual(
        &self,
        a: usize,
        na: &mut Counts,
        pa: &mut [ParticleAcc],
        b: usize,
        pb: &mut [ParticleAcc],
    ) {
        let (ra, rb) = (self.tree.nodes[a].range(), self.tree.nodes[b].range());
        let (ka, kb) = (self.targets.of(self.tree, a), self.targets.of(self.tree, b));
        // A's targets against all of B and all of A against B's targets, when that is no more
        // pairs than the whole mutual kernel (whose sums at non-targets are dropped): the
        // one-sided row kernels do less per pair.
        let one_sided = ka.len() * rb.len() + ra.len() * kb.len();
        if one_sided <= ra.len() * rb.len() {
            na.p2p += one_sided as u64;
            self.p2p_targets(ra, ka, pa, a, rb, kb, pb, b);
            return;
        }
        na.p2p += (ra.len() * rb.len()) as u64;
        if rb.len() <= P2P_MAX {
            if self.beyond_softening(a, b) {
                self.p2p_newtonian(ra, pa, rb, pb);
            } else {
                self.p2p_near(ra, pa, Some((rb, pb)));
            }
            return;
        }
        for (i, oi) in ra.clone().zip(pa.iter_mut()) {
            for (j, oj) in rb.clone().zip(pb.iter_mut()) {
                self.pair(i, j, oi, oj);
            }
        }
    }
}

impl Walk<'_> {
    /// Whether every particle pair of leaves `a` and `b` is farther apart than the softening
    /// support (their boxes are), so that the force is exactly Newtonian and `r > 0`.
    fn beyond_softening(&self, a: usize, b: usize) -> bool {
        let (na, nb) = (&self.tree.nodes[a], &self.tree.nodes[b]);
        let mut gap2 = 0.0;
        for k in 0..3 {
            let g = (nb.lo[k] - na.hi[k]).max(na.lo[k] - nb.hi[k]).max(0.0);
            gap2 += g * g;
        }
        let h = self.up.geom[a].hsoft.max(self.up.geom[b].hsoft);
        gap2 > h * h && gap2 > 0.0
    }

    /// Newtonian mutual P2P of two leaves: each particle of A against all of B at once in
    /// vector registers ([`super::simd`]), B padded to a multiple of the lane count with
    /// zero-mass copies of its first particle (finite `r`, no contribution).
    fn p2p_newtonian(
        &self,
        ra: std::ops::Range<usize>,
        pa: &mut [ParticleAcc],
        rb: std::ops::Range<usize>,
        pb: &mut [ParticleAcc],
    ) {
        let s = &self.soa;
        let nb = rb.len();
        let padded = nb.div_ceil(simd::PAD) * simd::PAD;
        P2P_SCRATCH.with_borrow_mut(|w| {
            fill_target(w, s, nb, padded, |j| rb.start + j);
            let (mut buf, _) = w.buffers(padded);
            let add = |oi: &mut ParticleAcc, a: [f64; 4]| {
                oi.acc[0] += a[0];
                oi.acc[1] += a[1];
                oi.acc[2] += a[2];
                oi.pot += a[3];
            };
            // Two source rows per pass over B (the same sums as one at a time).
            let row = |i: usize| [s.x[i], s.y[i], s.z[i], s.gm[i]];
            let mut pairs = pa[..ra.len()].chunks_exact_mut(2);
            for (c, o) in (&mut pairs).enumerate() {
                let i = ra.start + 2 * c;
                let [a0, a1] = simd::p2p_rows2(self.isa, [row(i), row(i + 1)], &mut buf);
                add(&mut o[0], a0);
                add(&mut o[1], a1);
            }
            if let [oi] = pairs.into_remainder() {
                let [x, y, z, g] = row(ra.end - 1);
                add(oi, simd::p2p_row(self.isa, x, y, z, g, &mut buf));
            }
            w.add_to(pb, nb);
        });
    }
}

impl Walk<'_> {
    /// The one-sided halves of [`Self::p2p_mutual`] for leaves with few targets: the rows of
    /// A's targets `ka` against all of B, then every row of A against B's targets `kb` alone in
    /// the target buffer. The kernels' lanes are independent and every sum takes its terms in
    /// the mutual kernel's order, so each target gets the same bits.
    #[allow(clippy::too_many_arguments)]
    fn p2p_targets(
        &self,
        ra: std::ops::Range<usize>,
        ka: &[u32],
        pa: &mut [ParticleAcc],
        a: usize,
        rb: std::ops::Range<usize>,
        kb: &[u32],
        pb: &mut [ParticleAcc],
        b: usize,
    ) {
        if rb.len() <= P2P_MAX {
            let newtonian = self.beyond_softening(a, b);
            if !ka.is_empty() {
                self.p2p_rows(ka, ra.start, pa, rb.clone(), newtonian);
            }
            if !kb.is_empty() {
                self.p2p_to_targets(ra, kb, rb.start, pb, newtonian);
            }
            return;
        }
        let mut spare = ParticleAcc::default();
        for &i in ka {
            let i = i as usize;
            for j in rb.clone() {
                self.pair(i, j, &mut pa[i - ra.start], &mut spare);
            }
        }
        for i in ra {
            for &j in kb {
                let j = j as usize;
                self.pair(i, j, &mut spare, &mut pb[j - rb.start]);
            }
        }
    }

    /// The rows of particles `rows` (of leaf A, whose outputs `pa` start at particle `a0`)
    /// against all of leaf B, as in [`Self::p2p_newtonian`] (`newtonian`) or
    /// [`Self::p2p_near`]; B's sums are dropped.
    fn p2p_rows(
        &self,
        rows: &[u32],
        a0: usize,
        pa: &mut [ParticleAcc],
        rb: std::ops::Range<usize>,
        newtonian: bool,
    ) {
        let s = &self.soa;
        let nb = rb.len();
        let padded = nb.div_ceil(simd::PAD) * simd::PAD;
        let support2 = |i: usize| (super::softening::SUPPORT_PER_EPS * self.eps[i]).powi(2);
        let row = |i: usize| [s.x[i], s.y[i], s.z[i], s.gm[i]];
        P2P_SCRATCH.with_borrow_mut(|w| {
            fill_target(w, s, nb, padded, |j| rb.start + j);
            if newtonian {
                let (mut buf, _) = w.buffers(padded);
                // The rows' sums alone: B's are not wanted.
                let mut two = rows.chunks_exact(2);
                for c in &mut two {
                    let (i, k) = (c[0] as usize, c[1] as usize);
                    let [f0, f1] =
                        simd::p2p_rows2_sides::<true, false>(self.isa, [row(i), row(k)], &mut buf);
                    add_field(&mut pa[i - a0], f0);
                    add_field(&mut pa[k - a0], f1);
                }
                if let [i] = two.remainder() {
                    let i = *i as usize;
                    let f = simd::p2p_row_sides::<true, false>(self.isa, row(i), &mut buf);
                    add_field(&mut pa[i - a0], f);
                }
                return;
            }
            for j in 0..padded {
                w.h2[j] = support2(rb.start + if j < nb { j } else { 0 });
            }
            let (mut buf, h2) = w.buffers(padded);
            let mut spare = ParticleAcc::default();
            for &i in rows {
                let i = i as usize;
                let oi = &mut pa[i - a0];
                let (f, mut left) =
                    simd::p2p_row_near(self.isa, row(i), support2(i), 0, nb, &mut buf, h2);
                add_field(oi, f);
                while left != 0 {
                    let j = left.trailing_zeros() as usize;
                    left &= left - 1;
                    self.pair(i, rb.start + j, oi, &mut spare);
                }
            }
        });
    }

    /// Every row of leaf A against B's particles `targets` alone (outputs `pb` start at
    /// particle `b0`), in the row order of [`Self::p2p_newtonian`] (`newtonian`) or
    /// [`Self::p2p_near`]; A's sums are dropped.
    fn p2p_to_targets(
        &self,
        ra: std::ops::Range<usize>,
        targets: &[u32],
        b0: usize,
        pb: &mut [ParticleAcc],
        newtonian: bool,
    ) {
        let s = &self.soa;
        let nb = targets.len();
        // Few targets: the buffer padded to the kernels' own lane count (the rows' sums,
        // which the padding would touch, are dropped here).
        let pad = simd::pad_for(self.isa);
        let padded = nb.div_ceil(pad) * pad;
        let support2 = |i: usize| (super::softening::SUPPORT_PER_EPS * self.eps[i]).powi(2);
        let row = |i: usize| [s.x[i], s.y[i], s.z[i], s.gm[i]];
        P2P_SCRATCH.with_borrow_mut(|w| {
            fill_target(w, s, nb, padded, |j| targets[j] as usize);
            if newtonian {
                // The target buffer's sums alone: the rows' are not wanted.
                let (mut buf, _) = w.buffers(padded);
                let mut i = ra.start;
                while i + 1 < ra.end {
                    simd::p2p_rows2_sides::<false, true>(self.isa, [row(i), row(i + 1)], &mut buf);
                    i += 2;
                }
                if i < ra.end {
                    simd::p2p_row_sides::<false, true>(self.isa, row(i), &mut buf);
                }
            } else {
                for j in 0..padded {
                    w.h2[j] = support2(targets[if j < nb { j } else { 0 }] as usize);
                }
                let (mut buf, h2) = w.buffers(padded);
                let mut spare = ParticleAcc::default();
                for i in ra {
                    let (_, mut left) =
                        simd::p2p_row_near(self.isa, row(i), support2(i), 0, nb, &mut buf, h2);
                    while left != 0 {
                        let j = targets[left.trailing_zeros() as usize] as usize;
                        left &= left - 1;
                        self.pair(i, j, &mut spare, &mut pb[j - b0]);
                    }
                }
            }
            for (k, &j) in targets.iter().enumerate() {
                let oj = &mut pb[j as usize - b0];
                oj.acc[0] += w.ax[k];
                oj.acc[1] += w.ay[k];
                oj.acc[2] += w.az[k];
                oj.pot += w.pot[k];
            }
        });
    }

    /// Mutual P2P of leaf A with leaf B (`Some`), or of leaf A with itself (`None`: each
    /// pair once), when some pairs may lie within the softening: the vector kernel takes the
    /// Newtonian pairs ([`simd::p2p_row_near`]) and the exact softened kernel the rest.
    /// B has at most [`P2P_MAX`] particles.
    fn p2p_near(
        &self,
        ra: std::ops::Range<usize>,
        pa: &mut [ParticleAcc],
        mut other: Option<(std::ops::Range<usize>, &mut [ParticleAcc])>,
    ) {
        let s = &self.soa;
        let rb = other.as_ref().map_or(ra.clone(), |o| o.0.clone());
        let nb = rb.len();
        let padded = nb.div_ceil(simd::PAD) * simd::PAD;
        let support2 = |i: usize| (super::softening::SUPPORT_PER_EPS * self.eps[i]).powi(2);
        P2P_SCRATCH.with_borrow_mut(|w| {
            fill_target(w, s, nb, padded, |j| rb.start + j);
            for j in 0..padded {
                w.h2[j] = support2(rb.start + if j < nb { j } else { 0 });
            }
            let (mut buf, h2) = w.buffers(padded);
            for (k, i) in ra.clone().enumerate() {
                let xi = [s.x[i], s.y[i], s.z[i], s.gm[i]];
                let j0 = if other.is_none() { k + 1 } else { 0 };
                let (a, mut left) =
                    simd::p2p_row_near(self.isa, xi, support2(i), j0, nb, &mut buf, h2);
                for (d, v) in pa[k].acc.iter_mut().zip(a) {
                    *d += v;
                }
                pa[k].pot += a[3];
                // The pairs within the softening, by the exact kernel.
                while left != 0 {
                    let j = left.trailing_zeros() as usize;
                    left &= left - 1;
                    match other.as_mut() {
                        Some((_, pb)) => self.pair(i, rb.start + j, &mut pa[k], &mut pb[j]),
                        None => {
                            let (lo, hi) = pa.split_at_mut(j);
                            self.pair(i, rb.start + j, &mut lo[k], &mut hi[0]);
                        }
                    }
                }
            }
            let pb = match other {
                Some((_, pb)) => pb,
                None => pa,
            };
            w.add_to(pb, nb);
        });
    }
}

/// Adds a kernel's `[a_x, a_y, a_z, phi]` to a particle.
#[inline(always)]
fn add_field(o: &mut ParticleAcc, f: [f64; 4]) {
    o.acc[0] += f[0];
    o.acc[1] += f[1];
    o.acc[2] += f[2];
    o.pot += f[3];
}

/// Copies the target leaf's `nb` particles (entry j is particle `src(j)`) into the scratch,
/// padded to `padded` entries with zero-mass copies of its first particle, and zeroes its
/// accumulators (every entry below `padded` is written: no zeroing of the whole buffer).
fn fill_target(
    w: &mut P2pScratch,
    s: &Soa,
    nb: usize,
    padded: usize,
    src: impl Fn(usize) -> usize,
) {
    for j in 0..padded {
        let src = src(if j < nb { j } else { 0 });
        w.x[j] = s.x[src];
        w.y[j] = s.y[src];
        w.z[j] = s.z[src];
        w.gm[j] = if j < nb { s.gm[src] } else { 0.0 };
    }
    for acc in [&mut w.ax, &mut w.ay, &mut w.az, &mut w.pot] {
        acc[..padded].fill(0.0);
    }
}

impl P2pScratch {
    /// The first `padded` entries as the vector kernels' target buffer, and the squared
    /// softening supports.
    fn buffers(&mut self, padded: usize) -> (simd::LeafBuf<'_>, &[f64]) {
        (
            simd::LeafBuf {
                x: &self.x[..padded],
                y: &self.y[..padded],
                z: &self.z[..padded],
                gm: &self.gm[..padded],
                ax: &mut self.ax[..padded],
                ay: &mut self.ay[..padded],
                az: &mut self.az[..padded],
                pot: &mut self.pot[..padded],
            },
            &self.h2[..padded],
        )
    }

    /// Adds the target buffer's accumulated field to the leaf's first `nb` particles.
    fn add_to(&self, pb: &mut [ParticleAcc], nb: usize) {
        for (j, oj) in pb.iter_mut().enumerate().take(nb) {
            oj.acc[0] += self.ax[j];
            oj.acc[1] += self.ay[j];
            oj.acc[2] += self.az[j];
            oj.pot += self.pot[j];
        }
    }
}

/// The target leaf's padded positions, masses, squared softening supports and accumulators of
/// [`Walk::p2p_newtonian`] and [`Walk::p2p_near`], one per thread (a fresh 4 KB of zeroed
/// arrays per leaf pair showed as 2% memset in perf).
struct P2pScratch {
    x: [f64; P2P_MAX],
    y: [f64; P2P_MAX],
    z: [f64; P2P_MAX],
    gm: [f64; P2P_MAX],
    h2: [f64; P2P_MAX],
    ax: [f64; P2P_MAX],
    ay: [f64; P2P_MAX],
    az: [f64; P2P_MAX],
    pot: [f64; P2P_MAX],
}

thread_local! {
    static P2P_SCRATCH: std::cell::RefCell<P2pScratch> = const {
        std::cell::RefCell::new(P2pScratch {
            x: [0.0; P2P_MAX],
            y: [0.0; P2P_MAX],
            z: [0.0; P2P_MAX],
            gm: [0.0; P2P_MAX],
            h2: [0.0; P2P_MAX],
            ax: [0.0; P2P_MAX],
            ay: [0.0; P2P_MAX],
            az: [0.0; P2P_MAX],
            pot: [0.0; P2P_MAX],
        })
    };
    /// Lane buffers of the batched M2L and M2P (`4 nt` lanes-of-8), grown once per thread;
    /// neither kernel reads an entry it has not written in the same call.
    static LANE_SCRATCH: std::cell::RefCell<Vec<arch::Lane8>> = const {
        std::cell::RefCell::new(Vec::new())
    };
    /// Result rows of a mixed M2L window (`2 M2L_WINDOW nc`), grown once per thread.
    static ROW_SCRATCH: std::cell::RefCell<Vec<f64>> = const {
        std::cell::RefCell::new(Vec::new())
    };
}

/// `f` on `n` zeroed lane buffers of this thread's [`LANE_SCRATCH`] (grown as needed).
fn zeroed_lanes<R>(n: usize, f: impl FnOnce(&mut [arch::Lane8]) -> R) -> R {
    LANE_SCRATCH.with_borrow_mut(|buf| {
        if buf.len() < n {
            buf.resize(n, [0.0; arch::BATCH]);
        }
        let lanes = &mut buf[..n];
        lanes.fill([0.0; arch::BATCH]);
        f(lanes)
    })
}

/// Buffers of the downward pass: a node's full local expansion and a child's share of it.
struct DownScratch {
    local: Vec<f64>,
    child_local: Vec<f64>,
}

impl DownScratch {
    fn new(nt: usize) -> Self {
        DownScratch {
            local: vec![0.0; nt],
            child_local: vec![0.0; nt],
        }
    }
}

impl Walk<'_> {
    /// L2L and L2P over subtree `i` (whose node slice starts with node i), parallel over
    /// subtrees like the walk, into the nodes and particles that are targets only. Each
    /// node's arithmetic is the same for any thread count.
    fn downward(&self, i: usize, sub: &mut Sub, s: &mut DownScratch) {
        let (t, up) = (self.t, self.up);
        let node = self.tree.nodes[i];
        // The walk filled only the coefficients with k_z <= 1; the rest follow from them.
        let nc = t.compact_len();
        t.local_from_compact(&sub.local[..nc], &mut s.local);
        if self.leaf[i] && self.targets.node[i] != ALL_SINKS {
            self.l2p_targets(i, sub.parts, &s.local);
            return;
        }
        if self.leaf[i] {
            let z = self.up.geom[i].z;
            if self.batched {
                // Eight particles per L2P, one per lane (the same bits as one at a time);
                // unused lanes evaluate at the centre and are dropped.
                const B: usize = arch::BATCH;
                let start = node.start as usize;
                for (c, chunk) in sub.parts[..node.count as usize].chunks_mut(B).enumerate() {
                    let mut r = [[0.0; B]; 3];
                    for l in 0..chunk.len() {
                        let x = self.pos[start + c * B + l];
                        for k in 0..3 {
                            r[k][l] = x[k] - z[k];
                        }
                    }
                    let f = simd::l2p_batch(self.isa, t.order, &s.local, r);
                    for (l, pa) in chunk.iter_mut().enumerate() {
                        pa.pot += f[0][l];
                        for k in 0..3 {
                            pa.acc[k] += f[1 + k][l];
                        }
                    }
                }
                return;
            }
            for (a, pa) in node.range().zip(sub.parts.iter_mut()) {
                let x = self.pos[a];
                let (phi, acc) = t.l2p(&s.local, [x[0] - z[0], x[1] - z[1], x[2] - z[2]]);
                pa.pot += phi;
                for k in 0..3 {
                    pa.acc[k] += acc[k];
                }
            }
            return;
        }
        let (l, r) = (i + 1, node.right as usize);
        {
            let tail = &mut sub.local[nc..];
            // The shifted expansion is harmonic too: its compact part carries it all.
            for (c, slot) in [(l, 0), (r, up.nsub[l] as usize)] {
                if self.targets.node[c] == NO_SINKS {
                    continue;
                }
                let d = [
                    self.up.geom[c].z[0] - self.up.geom[i].z[0],
                    self.up.geom[c].z[1] - self.up.geom[i].z[1],
                    self.up.geom[c].z[2] - self.up.geom[i].z[2],
                ];
                s.child_local.iter_mut().for_each(|v| *v = 0.0);
                t.l2l(&s.local, d, &mut s.child_local);
                for (dst, &k) in tail[slot * nc..(slot + 1) * nc].iter_mut().zip(&t.compact) {
                    *dst += s.child_local[k];
                }
            }
        }
        let sp = self.split(i, sub);
        let ((l, mut sl), (r, mut sr)) = (sp.left, sp.right);
        let (go_l, go_r) = (
            self.targets.node[l] != NO_SINKS,
            self.targets.node[r] != NO_SINKS,
        );
        if node.count as usize > TASK_CUTOFF && go_l && go_r {
            rayon::join(
                || self.downward(l, &mut sl, s),
                || self.downward(r, &mut sr, &mut DownScratch::new(t.len())),
            );
        } else {
            if go_l {
                self.downward(l, &mut sl, s);
            }
            if go_r {
                self.downward(r, &mut sr, s);
            }
        }
    }

    /// The L2P of [`Self::downward`] at the targets of leaf `i` alone (eight to a batch on
    /// AVX-512, whose lanes are independent: the same bits as at every particle).
    fn l2p_targets(&self, i: usize, parts: &mut [ParticleAcc], local: &[f64]) {
        let z = self.up.geom[i].z;
        let start = self.tree.nodes[i].start as usize;
        let list = self.targets.of(self.tree, i);
        if self.batched {
            const B: usize = arch::BATCH;
            for chunk in list.chunks(B) {
                let mut r = [[0.0; B]; 3];
                for (l, &a) in chunk.iter().enumerate() {
                    let x = self.pos[a as usize];
                    for k in 0..3 {
                        r[k][l] = x[k] - z[k];
                    }
                }
                let f = simd::l2p_batch(self.isa, self.t.order, local, r);
                for (l, &a) in chunk.iter().enumerate() {
                    let pa = &mut parts[a as usize - start];
                    pa.pot += f[0][l];
                    for k in 0..3 {
                        pa.acc[k] += f[1 + k][l];
                    }
                }
            }
            return;
        }
        for &a in list {
            let x = self.pos[a as usize];
            let (phi, acc) = self.t.l2p(local, [x[0] - z[0], x[1] - z[1], x[2] - z[2]]);
            let pa = &mut parts[a as usize - start];
            pa.pot += phi;
            for k in 0..3 {
                pa.acc[k] += acc[k];
            }
        }
    }
}

/// A subtree's outputs split into those of its two children (the node's own entries,
/// first in its slices, are not needed while walking below it).
struct Split<'s> {
    left: (usize, Sub<'s>),
    right: (usize, Sub<'s>),
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::ics::random::SplitMix64;
    use crate::ics::sphere::plummer;
    use crate::tree::{SplitRule, DEFAULT_LEAF_SIZE};

    /// The one-sided kernels in the walk, on both paths (the batched one emulated lane by
    /// lane where this CPU has no AVX-512): the targets take the full solve's bits, for
    /// scattered targets (windows of mixed M2L kinds), a clustered run of them and all.
    #[test]
    fn one_sided_walk_gives_the_targets_the_full_solve_s_bits() {
        let n = 12_000;
        let (pos, _, mass) = plummer(n, 1.0, 1.0, 20.0, 3);
        let (tree, order) = Tree::build_with_masses(
            &pos,
            &mass,
            DEFAULT_LEAF_SIZE,
            SplitRule::Midpoint,
            Boundary::Open,
        );
        let pos: Vec<[f64; 3]> = order.iter().map(|&i| pos[i]).collect();
        let mass: Vec<f64> = order.iter().map(|&i| mass[i]).collect();
        let mut rng = SplitMix64::new(17);
        let eps: Vec<f64> = (0..n).map(|_| 0.005 + 0.01 * rng.next_f64()).collect();
        let u: Vec<f64> = (0..n).map(|_| rng.next_f64()).collect();
        let mut masks: Vec<Vec<bool>> = [0.01, 0.1, 0.5]
            .iter()
            .map(|&f| u.iter().map(|&x| x < f).collect())
            .collect();
        masks.push((0..n).map(|i| (n / 3..n / 3 + 150).contains(&i)).collect());
        masks.push(vec![true; n]);
        let settings = [
            GravityParams::default(),
            GravityParams {
                order: 3,
                leaf_size: 16,
                ..GravityParams::default()
            },
            GravityParams {
                order: 8,
                theta: 0.7,
                ..GravityParams::default()
            },
        ];
        for batched in [false, true] {
            for params in &settings {
                let full = solve_with(&tree, &pos, &mass, &eps, params, None, batched).unwrap();
                for mask in &masks {
                    let part =
                        solve_with(&tree, &pos, &mass, &eps, params, Some(mask), batched).unwrap();
                    for i in (0..n).filter(|&i| mask[i]) {
                        assert_eq!(
                            (part.acc[i].map(f64::to_bits), part.pot[i].to_bits()),
                            (full.acc[i].map(f64::to_bits), full.pot[i].to_bits()),
                            "batched {batched}, {params:?}, particle {i}"
                        );
                    }
                    assert!(part.m2l <= full.m2l && part.m2p <= full.m2p);
                }
            }
        }
    }
}
