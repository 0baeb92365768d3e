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
//!
//! By stage: [`upward`] (P2M, M2M), [`accept`] (the MACs), [`walk`] (the dual-tree walk),
//! [`m2l`] (the M2L queue), [`m2p`] (leaf-cell), [`p2p`] (leaf pairs), [`downward`] (L2L,
//! L2P), [`targets`] (which nodes hold targets).

mod accept;
mod downward;
mod m2l;
mod m2p;
mod p2p;
mod parts;
mod targets;
mod upward;
mod walk;

pub(super) use accept::set_critical_radii;
pub use parts::{fmm_gravity_in_parts, PartsGravity};
pub(super) use upward::{upward, Geom, GravityLeaves};

use super::multipole::Tables;
use crate::arch;
use crate::boundary::Boundary;
use crate::tree::Tree;
use accept::smallest_acceleration;
use downward::DownScratch;
use p2p::Soa;
use targets::Targets;
use walk::{Counts, ParticleAcc, Sub, Walk};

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
    /// 5.2e-4 at 5e-4, 1.6e-4 at 1e-4; its cost in docs/gravity-accuracy.md).
    pub tolerance: Option<f64>,
    /// Newton's constant in code units.
    pub g: f64,
    /// The walk treats every node of at most this many particles as a leaf (0: the tree's
    /// own leaves), so that the FMM can take larger leaves than the SPH search's tree.
    pub leaf_size: usize,
    /// Arithmetic of the leaf-pair (P2P) sums ([`Precision`]).
    pub precision: Precision,
}

/// Arithmetic of the FMM's leaf-pair sums.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub enum Precision {
    /// Everything in f64 (the default; simulations' bits).
    #[default]
    Double,
    /// The Newtonian leaf pairs (those beyond the softening, most of the P2P work) in f32,
    /// positions relative to the pair's frame, sums added to the f64 totals per leaf pair
    /// (SWIFT's choice); all else in f64. Accelerations move by ~1e-6 of themselves, far
    /// below the expansions' error (1e-4 to 1e-3); the same bits on any thread count, but
    /// momentum is conserved to f32 round-off only (a pair's two sides round apart).
    Mixed,
}

impl Precision {
    /// Every [`Precision::name`].
    pub const NAMES: &'static [&'static str] = &["double", "mixed"];

    /// The name of the parameter files and `jeans.gravity`: "double" or "mixed".
    pub fn name(self) -> &'static str {
        match self {
            Precision::Double => "double",
            Precision::Mixed => "mixed",
        }
    }

    /// The FMM leaf size ([`GravityParams::leaf_size`]) to take with this precision unless
    /// told otherwise: [`DEFAULT_FMM_LEAF`] in double; 64 in mixed, whose leaf pairs cost
    /// less, so that larger leaves, with fewer M2Ls, pay (1e6 Plummer, p = 7, theta 0.8: CPU
    /// time 0.91x that of leaves of 32, and the 99th percentile error 6.5e-4 against 8.1e-4;
    /// docs/design-notes.md).
    pub fn default_leaf_size(self) -> usize {
        match self {
            Precision::Double => DEFAULT_FMM_LEAF,
            Precision::Mixed => 64,
        }
    }

    /// [`Precision`] by its [`Precision::name`]; the error names the values allowed.
    pub fn parse(s: &str) -> Result<Precision, String> {
        match s {
            "double" => Ok(Precision::Double),
            "mixed" => Ok(Precision::Mixed),
            _ => Err(format!(
                "precision = \"{s}\": must be one of \"double\", \"mixed\""
            )),
        }
    }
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
            precision: Precision::Double,
        }
    }
}

/// Default [`GravityParams::leaf_size`]: larger than the tree's leaves, since with the
/// vector P2P a leaf pair is cheap and an M2L is not (measured in docs/gravity-accuracy.md).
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

/// Below this many particles in a task the walk runs on one thread.
pub(super) const TASK_CUTOFF: usize = 4096;

/// The particles' Plummer-equivalent softenings (support `3 eps`) as the FMM takes them.
#[derive(Clone, Copy, Debug)]
pub enum Softening<'a> {
    /// One per particle (tree order).
    Each(&'a [f64]),
    /// The same for every particle: no array (8 bytes a particle at the solve's peak,
    /// issue 27), the same bits as [`Softening::Each`] of that value.
    All(f64),
}

impl Softening<'_> {
    /// Particle i's softening.
    #[inline(always)]
    pub fn at(&self, i: usize) -> f64 {
        match *self {
            Softening::Each(e) => e[i],
            Softening::All(e) => e,
        }
    }
}

/// Softened self-gravity of the particles (tree order) by the FMM. `eps` is each particle's
/// Plummer-equivalent softening (support `3 eps`). Isolated boundary only.
pub fn fmm_gravity(
    tree: &Tree,
    pos: &[[f64; 3]],
    mass: &[f64],
    eps: &[f64],
    params: &GravityParams,
) -> Result<GravityResult, String> {
    solve(tree, pos, mass, Softening::Each(eps), params, None)
}

/// [`fmm_gravity`] (`active` None) or [`fmm_gravity_active`] with the softenings as a
/// [`Softening`], so that a constant one needs no array.
pub fn fmm_gravity_softened(
    tree: &Tree,
    pos: &[[f64; 3]],
    mass: &[f64],
    eps: Softening<'_>,
    params: &GravityParams,
    active: Option<&[bool]>,
) -> Result<GravityResult, String> {
    if let Softening::Each(e) = eps {
        if e.len() != pos.len() {
            return Err(format!(
                "gravity: {} softenings for {} particles",
                e.len(),
                pos.len()
            ));
        }
    }
    match active {
        Some(a) => active_solve(tree, pos, mass, eps, params, a),
        None => solve(tree, pos, mass, eps, params, None),
    }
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
/// that hold targets, so clustered targets are cheap and scattered ones less so (measured
/// by `bench_targets` in `tests/gravity_active.rs`; figures in docs/design-notes.md).
pub fn fmm_gravity_active(
    tree: &Tree,
    pos: &[[f64; 3]],
    mass: &[f64],
    eps: &[f64],
    params: &GravityParams,
    active: &[bool],
) -> Result<GravityResult, String> {
    active_solve(tree, pos, mass, Softening::Each(eps), params, active)
}

/// [`fmm_gravity_active`] with a [`Softening`].
fn active_solve(
    tree: &Tree,
    pos: &[[f64; 3]],
    mass: &[f64],
    eps: Softening<'_>,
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
    eps: Softening<'_>,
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
    eps: Softening<'_>,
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
                precision: params.precision,
            };
            let first = solve_with(tree, pos, mass, eps, &rough, None, batched)?;
            Some((tol, smallest_acceleration(tree, &leaves, &first.acc)))
        }
    };
    let t = Tables::new(params.order);
    let mut up = upward(tree, &leaves, &t, pos, mass, eps);
    set_critical_radii(&mut up, params);
    if let Some((tol, amin)) = amin {
        up.tolerance = Some((tol, amin, params.order as i32, params.g));
    }
    let sources = Sources { pos, mass, eps };
    Ok(walk_down(
        tree, &leaves, &t, up, sources, params, active, batched,
    ))
}

/// The particles that source the field (tree order).
#[derive(Clone, Copy)]
pub(super) struct Sources<'a> {
    pub(super) pos: &'a [[f64; 3]],
    pub(super) mass: &'a [f64],
    pub(super) eps: Softening<'a>,
}

/// The walk and the downward pass, after the upward pass `up`: the field at the targets.
#[allow(clippy::too_many_arguments)]
pub(super) fn walk_down(
    tree: &Tree,
    leaves: &GravityLeaves,
    t: &Tables,
    up: upward::Upward,
    sources: Sources,
    params: &GravityParams,
    active: Option<&[bool]>,
    batched: bool,
) -> GravityResult {
    let Sources { pos, mass, eps } = sources;
    let n = pos.len();
    let targets = Targets::new(tree, leaves, &up.slot, up.nsub[0] as usize, n, active);
    let mixed = params.precision == Precision::Mixed;
    let leaf32 = if mixed {
        p2p::Leaf32::new(tree, &up, &leaves.leaf, pos, mass, params.g)
    } else {
        p2p::Leaf32::default()
    };
    let walk = Walk {
        tree,
        t,
        up: &up,
        pos,
        mass,
        eps,
        g: params.g,
        soa: Soa::new(pos, mass, params.g),
        isa: arch::isa(),
        batched,
        mixed,
        leaf32: &leaf32,
        leaf: &leaves.leaf,
        targets: &targets,
    };
    // Local expansions only where the walk goes (not below gravity leaves).
    let n_active = up.nsub[0] as usize;
    let mut counts = vec![Counts::default(); n_active];
    // Written out here rather than left to calloc: untouched pages would be faulted in by
    // the walk's threads at once, which contend in the kernel (docs/gravity-accuracy.md).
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
    let (m2l, m2p, p2p_pairs) = (
        counts.iter().map(|n| n.m2l).sum(),
        counts.iter().map(|n| n.m2p).sum(),
        counts.iter().map(|n| n.p2p).sum(),
    );
    // Freed before the results are copied out, which would otherwise sit beside them.
    drop((up, local, counts, targets, leaf32));
    // Copied out in parallel (64 bytes a particle read and written; on one thread the
    // others wait).
    use rayon::prelude::*;
    GravityResult {
        acc: (parts.par_iter().enumerate())
            .map(|(i, p)| if target(i) { p.acc } else { [0.0; 3] })
            .collect(),
        pot: (parts.par_iter().enumerate())
            .map(|(i, p)| if target(i) { p.pot } else { 0.0 })
            .collect(),
        m2l,
        m2p,
        p2p_pairs,
    }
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

#[cfg(test)]
mod tests {
    use super::*;
    use crate::ics::random::SplitMix64;
    use crate::ics::sphere::plummer;
    use crate::tree::{SplitRule, DEFAULT_LEAF_SIZE};

    /// A Plummer sphere of `n` particles (seed `seed`) and its midpoint tree, in tree order.
    fn plummer_in_tree_order(n: usize, seed: u64) -> (Tree, Vec<[f64; 3]>, Vec<f64>) {
        let (pos, _, mass) = plummer(n, 1.0, 1.0, 20.0, seed);
        let (tree, order) = Tree::build_with_masses(
            &pos,
            &mass,
            DEFAULT_LEAF_SIZE,
            SplitRule::Midpoint,
            Boundary::Open,
        );
        let pos: Vec<[f64; 3]> = order.iter().map(|&i| pos[i]).collect();
        let mass: Vec<f64> = order.iter().map(|&i| mass[i]).collect();
        (tree, pos, mass)
    }

    /// A constant softening given as one value takes the bits of the same value per
    /// particle, for every particle and for a subset of targets, in both precisions.
    #[test]
    fn one_softening_for_all_gives_the_per_particle_bits() {
        let n = 6_000;
        let (tree, pos, mass) = plummer_in_tree_order(n, 5);
        // Large enough that many leaf pairs lie within the softening.
        let eps = 0.05;
        let each = vec![eps; n];
        let mask: Vec<bool> = (0..n).map(|i| i % 7 == 0).collect();
        for precision in [Precision::Double, Precision::Mixed] {
            let params = GravityParams {
                precision,
                ..GravityParams::default()
            };
            for active in [None, Some(&mask[..])] {
                let one =
                    fmm_gravity_softened(&tree, &pos, &mass, Softening::All(eps), &params, active)
                        .unwrap();
                let per = match active {
                    None => fmm_gravity(&tree, &pos, &mass, &each, &params),
                    Some(a) => fmm_gravity_active(&tree, &pos, &mass, &each, &params, a),
                }
                .unwrap();
                assert_eq!(one, per, "{precision:?}, active {}", active.is_some());
            }
        }
    }

    /// The one-sided kernels in the walk, on both paths (the batched one emulated lane by
    /// lane where this CPU has no AVX-512): the targets take the full solve's bits, for
    /// scattered targets (windows of mixed M2L kinds), a clustered run of them and all.
    #[test]
    fn one_sided_walk_gives_the_targets_the_full_solve_s_bits() {
        let n = 12_000;
        let (tree, pos, mass) = plummer_in_tree_order(n, 3);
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
            GravityParams {
                precision: Precision::Mixed,
                ..GravityParams::default()
            },
        ];
        for batched in [false, true] {
            for params in &settings {
                let eps = Softening::Each(&eps);
                let full = solve_with(&tree, &pos, &mass, eps, params, None, batched).unwrap();
                for mask in &masks {
                    let part =
                        solve_with(&tree, &pos, &mass, eps, params, Some(mask), batched).unwrap();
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
