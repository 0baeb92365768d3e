//! Upward pass: the FMM's leaves, then P2M at the leaves and M2M up the tree, with each
//! node's centre of mass, radius and softening support.

use super::Softening;
use crate::gravity::multipole::{Tables, MAX_ORDER};
use crate::tree::Tree;

/// Per-node data of the upward pass (read-only during the walk).
pub(in crate::gravity) struct Upward {
    /// Expansion centre, radii, mass and softening support of each visited node, by slot
    /// ([`Upward::geom_of`] by node): held for every tree node it was 9.5 bytes a particle
    /// more at the solve's peak (issue 27), for nodes below the gravity leaves never read.
    pub(in crate::gravity) geom: Vec<Geom>,
    /// Each node's position among the nodes the walk visits (`u32::MAX` below the gravity
    /// leaves): the multipoles are stored densely by it, so that the walk's reads stay in
    /// fewer cache lines and pages.
    pub(in crate::gravity) slot: Vec<u32>,
    /// The multipoles in the reduced form the M2L uses ([`Tables::reduce_multipoles`]), in
    /// the compact layout ([`Tables::compact`]: `(p + 1)^2` per node instead of
    /// `(p + 1)(p + 2)(p + 3)/6`), by slot.
    pub(in crate::gravity) reduced: Vec<f64>,
    /// Visited nodes in each visited node's subtree (pre-order: the subtree of i holds
    /// slots `slot[i]..slot[i] + nsub[i]`).
    pub(in crate::gravity) nsub: Vec<u32>,
    /// Accuracy-driven acceptance: tolerance, smallest |a| per node, order, G.
    pub(in crate::gravity) tolerance: Option<(f64, Vec<f64>, i32, f64)>,
    /// The full multipoles of [`Given::roots_only`]'s roots, in their order (else empty).
    pub(in crate::gravity) roots_full: Vec<Vec<f64>>,
}

impl Upward {
    /// The geometry of visited node `i` (by its index in the tree).
    #[inline(always)]
    pub(in crate::gravity) fn geom_of(&self, i: usize) -> &Geom {
        &self.geom[self.slot[i] as usize]
    }

    /// [`Self::geom_of`], or the zeros of [`Geom::default`] for a node the walk does not
    /// visit (below a gravity leaf: what a node's geometry held before it was stored by slot).
    pub(in crate::gravity) fn geom_or_default(&self, i: usize) -> Geom {
        match self.slot[i] {
            u32::MAX => Geom::default(),
            s => self.geom[s as usize],
        }
    }
}

/// A node's expansion centre, radii, mass and softening support, in one cache line (the
/// walk reads them together for every pair it tests).
#[derive(Clone, Copy, Default)]
#[repr(align(64))]
pub(in crate::gravity) struct Geom {
    pub(in crate::gravity) z: [f64; 3],
    pub(in crate::gravity) rmax: f64,
    /// `r_max / theta(M)`: the MAC radius.
    pub(in crate::gravity) rcrit: f64,
    pub(in crate::gravity) mass: f64,
    /// Largest softening support `3 eps` in the node.
    pub(in crate::gravity) hsoft: f64,
}

/// Which nodes the FMM treats as leaves (`leaf`: a tree leaf, or at most `leaf_size`
/// particles under a parent with more) and which it visits at all (`active`: not below a
/// gravity leaf).
pub(in crate::gravity) struct GravityLeaves {
    pub(in crate::gravity) leaf: Vec<bool>,
    pub(in crate::gravity) active: Vec<bool>,
}

impl GravityLeaves {
    pub(in crate::gravity) fn new(tree: &Tree, leaf_size: usize) -> Self {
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
            // On one rank's part of a global tree: the global tree's leaves and counts, and
            // no children where only the node's bounds are known.
            leaf[i] = tree.global_leaf(i) || tree.walk_count(i) as usize <= leaf_size;
            if !leaf[i] && !node.is_leaf() {
                active[i + 1] = true;
                active[node.right as usize] = true;
            }
        }
        GravityLeaves { leaf, active }
    }
}

/// The upward pass, in parallel over subtrees as the walk (each node's arithmetic is the
/// same for any thread count; serial it was a quarter of the solve's wall time at 1e6 on 2
/// threads).
pub(in crate::gravity) fn upward(
    tree: &Tree,
    leaves: &GravityLeaves,
    t: &Tables,
    pos: &[[f64; 3]],
    mass: &[f64],
    eps: Softening<'_>,
) -> Upward {
    upward_from(tree, leaves, t, pos, mass, eps, &Given::default(), None)
}

/// Each visited node's slot ([`Upward::slot`]), the visited nodes in each subtree
/// ([`Upward::nsub`]) and their number.
pub(in crate::gravity) fn slots(
    tree: &Tree,
    leaves: &GravityLeaves,
) -> (Vec<u32>, Vec<u32>, usize) {
    let nn = tree.nodes.len();
    let mut slot = vec![u32::MAX; nn];
    let mut n_active = 0;
    for i in 0..nn {
        if leaves.active[i] {
            slot[i] = n_active as u32;
            n_active += 1;
        }
    }
    // Visited nodes per subtree (the walk slices its outputs by them, and so does this pass).
    let mut nsub = vec![0; nn];
    for i in (0..nn).rev() {
        if leaves.active[i] {
            nsub[i] = 1;
            if !leaves.leaf[i] && !tree.nodes[i].is_leaf() {
                nsub[i] += nsub[i + 1] + nsub[tree.nodes[i].right as usize];
            }
        }
    }
    (slot, nsub, n_active)
}

/// Nodes of a rank's part of a global tree whose expansions come from elsewhere
/// ([`upward_from`]), by the node's index in this tree.
#[derive(Default)]
pub(in crate::gravity) struct Given<'a> {
    /// Subtree roots: geometry and full (not reduced) multipoles, which the M2M of the top
    /// nodes above them reads.
    pub(in crate::gravity) roots: std::collections::HashMap<usize, (Geom, &'a [f64])>,
    /// Whether only the listed `roots` are computed here (their subtrees from the particles):
    /// the first stage, before any rank knows the others' roots.
    pub(in crate::gravity) roots_only: Option<&'a [usize]>,
}

/// [`upward`] on a tree that may be one rank's part of a global tree: a node whose
/// particles are all here is computed from them; a node in `given.roots` takes its
/// expansion from there; the top nodes above follow by M2M, left then right, as one
/// process does, so every node gets one process's bits. Nodes below a given root are not
/// touched (their callers fill them). With `prior`, its arrays are kept where this pass
/// does not write (the subtrees of the given roots).
pub(in crate::gravity) fn upward_from(
    tree: &Tree,
    leaves: &GravityLeaves,
    t: &Tables,
    pos: &[[f64; 3]],
    mass: &[f64],
    eps: Softening<'_>,
    given: &Given,
    prior: Option<Upward>,
) -> Upward {
    let nt = t.len();
    let nc = t.compact_len();
    let (slot, nsub, mut geom, mut reduced) = match prior {
        Some(up) => (up.slot, up.nsub, up.geom, up.reduced),
        None => {
            let (slot, nsub, n_active) = slots(tree, leaves);
            let geom = vec![Geom::default(); n_active];
            (slot, nsub, geom, vec![0.0; n_active * nc])
        }
    };
    let pass = Pass {
        tree,
        leaves,
        t,
        pos,
        mass,
        eps,
        nsub: &nsub,
        given,
    };
    let mut roots_full = Vec::new();
    match given.roots_only {
        None => pass.node(0, &mut geom, &mut reduced, &mut [0.0; MAX_LEN][..nt]),
        Some(roots) => {
            for &i in roots {
                let at = slot[i] as usize;
                let mut m = vec![0.0; nt];
                pass.node(i, &mut geom[at..], &mut reduced[at * nc..], &mut m);
                roots_full.push(m);
            }
        }
    }
    Upward {
        geom,
        slot,
        reduced,
        nsub,
        tolerance: None,
        roots_full,
    }
}

/// What [`upward`]'s recursion reads.
struct Pass<'a> {
    tree: &'a Tree,
    leaves: &'a GravityLeaves,
    t: &'a Tables,
    pos: &'a [[f64; 3]],
    mass: &'a [f64],
    eps: Softening<'a>,
    nsub: &'a [u32],
    given: &'a Given<'a>,
}

impl Pass<'_> {
    /// Subtree `i`: `geom` and `reduced` start at its slot (its subtree's slots follow it,
    /// pre-order); node i's full multipoles are
    /// added to `m` (zero on entry). A node's full multipoles live only until its parent's
    /// M2M, on the stack: stored for every node they were 100 MB at 1e6, whose first-touch
    /// page faults cost more than the P2M.
    fn node(&self, i: usize, geom: &mut [Geom], reduced: &mut [f64], m: &mut [f64]) {
        let (t, pos, mass) = (self.t, self.pos, self.mass);
        let (nt, nc) = (t.len(), t.compact_len());
        let node = self.tree.nodes[i];
        let (g, geom) = geom.split_first_mut().expect("node i's geometry");
        if let Some(&(gi, full)) = self.given.roots.get(&i) {
            *g = gi;
            m.copy_from_slice(full);
        } else if self.leaves.leaf[i] {
            let (mut mt, mut c) = (0.0, [0.0; 3]);
            for a in node.range() {
                mt += mass[a];
                for k in 0..3 {
                    c[k] += mass[a] * pos[a][k];
                }
                g.hsoft = g
                    .hsoft
                    .max(crate::gravity::softening::SUPPORT_PER_EPS * self.eps.at(a));
            }
            let z = if mt > 0.0 {
                [c[0] / mt, c[1] / mt, c[2] / mt]
            } else {
                centre(&node.lo, &node.hi)
            };
            let mut r2: f64 = 0.0;
            for a in node.range() {
                let d = [pos[a][0] - z[0], pos[a][1] - z[1], pos[a][2] - z[2]];
                r2 = r2.max(d[0] * d[0] + d[1] * d[1] + d[2] * d[2]);
                t.p2m(mass[a], pos[a], z, m);
            }
            g.z = z;
            g.rmax = r2.sqrt();
            g.mass = mt;
        } else {
            let (l, r) = (i + 1, node.right as usize);
            let (gl, gr) = geom.split_at_mut(self.nsub[l] as usize);
            let (rl, rr) = reduced[nc..].split_at_mut(self.nsub[l] as usize * nc);
            let (mut ml, mut mr) = ([0.0; MAX_LEN], [0.0; MAX_LEN]);
            let (ml, mr) = (&mut ml[..nt], &mut mr[..nt]);
            if node.count as usize > super::TASK_CUTOFF {
                rayon::join(|| self.node(l, gl, rl, ml), || self.node(r, gr, rr, mr));
            } else {
                self.node(l, gl, rl, ml);
                self.node(r, gr, rr, mr);
            }
            let (cl, cr) = (gl[0], gr[0]);
            let mt = cl.mass + cr.mass;
            let z = if mt > 0.0 {
                [0, 1, 2].map(|k| (cl.mass * cl.z[k] + cr.mass * cr.z[k]) / mt)
            } else {
                centre(&node.lo, &node.hi)
            };
            // M2M of each child into the parent, left then right.
            let mut rmax: f64 = 0.0;
            for (c, src) in [(cl, &*ml), (cr, &*mr)] {
                let d = [c.z[0] - z[0], c.z[1] - z[1], c.z[2] - z[2]];
                t.m2m(src, d, m);
                rmax = rmax.max((d[0] * d[0] + d[1] * d[1] + d[2] * d[2]).sqrt() + c.rmax);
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
            g.rmax = rmax.min(corner);
            g.z = z;
            g.hsoft = cl.hsoft.max(cr.hsoft);
            g.mass = mt;
        }
        let mut full = [0.0; MAX_LEN];
        t.reduce_multipoles(m, &mut full[..nt]);
        t.to_compact(&full[..nt], &mut reduced[..nc]);
    }
}

/// Coefficients of a full expansion at the highest order.
const MAX_LEN: usize = (MAX_ORDER + 1) * (MAX_ORDER + 2) * (MAX_ORDER + 3) / 6;

pub(in crate::gravity) fn centre(lo: &[f64; 3], hi: &[f64; 3]) -> [f64; 3] {
    [
        0.5 * (lo[0] + hi[0]),
        0.5 * (lo[1] + hi[1]),
        0.5 * (lo[2] + hi[2]),
    ]
}
