//! Upward pass: the FMM's leaves, then P2M at the leaves and M2M up the tree, with each
//! node's centre of mass, radius and softening support.

use crate::gravity::multipole::Tables;
use crate::tree::Tree;

/// Per-node data of the upward pass (read-only during the walk).
pub(in crate::gravity) struct Upward {
    /// Expansion centre, radii, mass and softening support of each node.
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
            leaf[i] = node.is_leaf() || node.count as usize <= leaf_size;
            if !leaf[i] {
                active[i + 1] = true;
                active[node.right as usize] = true;
            }
        }
        GravityLeaves { leaf, active }
    }
}

pub(in crate::gravity) fn upward(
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
                    .max(crate::gravity::softening::SUPPORT_PER_EPS * eps[a]);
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

pub(in crate::gravity) fn centre(lo: &[f64; 3], hi: &[f64; 3]) -> [f64; 3] {
    [
        0.5 * (lo[0] + hi[0]),
        0.5 * (lo[1] + hi[1]),
        0.5 * (lo[2] + hi[2]),
    ]
}
