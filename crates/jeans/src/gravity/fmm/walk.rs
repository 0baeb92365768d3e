//! The symmetric dual-tree walk (Dehnen 2002 JCP 179, 27; task split as Dehnen 2014 ComAC
//! 1:1, §4.1): the self-interaction of a node is that of its children, then their mutual
//! interaction; a mutual pair is accepted (its M2L queued), taken leaf by leaf (P2P) or
//! particle by cell (M2P), or split. Tasks that run at once own disjoint subtrees ([`Sub`]).

use super::m2l::M2lPair;
use super::p2p::Soa;
use super::targets::{Targets, NO_SINKS};
use super::upward::Upward;
use super::Softening;
use super::TASK_CUTOFF;
use crate::arch;
use crate::gravity::multipole::Tables;
use crate::tree::Tree;

/// A particle's field, summed over the walk and the downward pass.
#[derive(Clone, Copy, Debug, Default)]
pub(super) struct ParticleAcc {
    pub(super) acc: [f64; 3],
    pub(super) pot: f64,
}

/// Interaction counts of a node (by slot).
#[derive(Clone, Copy, Debug, Default)]
pub(super) struct Counts {
    pub(super) m2l: u64,
    pub(super) m2p: u64,
    pub(super) p2p: u64,
}

/// What the walk writes for one subtree: per visited node (by slot, the subtree's root
/// first) its counts and its local expansion (compact layout: the walk writes only
/// `k_z <= 1`; `(p + 1)^2` values per slot, all in one array), and per particle (tree
/// order) its potential and acceleration. Tasks that run at once own disjoint `Sub`s.
pub(super) struct Sub<'s> {
    pub(super) counts: &'s mut [Counts],
    pub(super) local: &'s mut [f64],
    pub(super) parts: &'s mut [ParticleAcc],
}

/// What the walk, its kernels and the downward pass read.
pub(super) struct Walk<'a> {
    pub(super) tree: &'a Tree,
    pub(super) t: &'a Tables,
    pub(super) up: &'a Upward,
    pub(super) pos: &'a [[f64; 3]],
    pub(super) mass: &'a [f64],
    pub(super) eps: Softening<'a>,
    pub(super) g: f64,
    pub(super) soa: Soa<'a>,
    pub(super) isa: arch::Isa,
    /// Whether the M2L, M2P and L2P take the batched kernels (AVX-512).
    pub(super) batched: bool,
    /// Whether the Newtonian leaf pairs take the f32 kernels ([`super::Precision::Mixed`]).
    pub(super) mixed: bool,
    /// The particles in their leaves' f32 frames ([`super::p2p::Leaf32`]; empty in double).
    pub(super) leaf32: &'a super::p2p::Leaf32,
    /// Gravity leaves ([`super::upward::GravityLeaves`]).
    pub(super) leaf: &'a [bool],
    pub(super) targets: &'a Targets,
}

impl Walk<'_> {
    /// Splits the outputs of subtree `i` (whose first entries are node i's) into those of
    /// its children's subtrees.
    pub(super) fn split<'s>(&self, i: usize, sub: &'s mut Sub<'_>) -> Split<'s> {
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

    pub(super) fn self_interaction(&self, i: usize, sub: &mut Sub) {
        let node = &self.tree.nodes[i];
        if self.targets.node[i] == NO_SINKS {
            // Every pair within has no target on either side.
            return;
        }
        if self.lacks(i) {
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
    pub(super) fn mutual_root(&self, a: usize, sa: &mut Sub, b: usize, sb: &mut Sub) {
        let mut q = Vec::new();
        self.mutual(a, sa, b, sb, &mut q);
        self.flush_m2l(&q, a, sa, b, sb);
    }

    pub(super) fn mutual(
        &self,
        a: usize,
        sa: &mut Sub,
        b: usize,
        sb: &mut Sub,
        q: &mut Vec<M2lPair>,
    ) {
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
        match (self.leaf[a], self.leaf[b]) {
            (true, true) => {
                if !self.lacks(a) && !self.lacks(b) {
                    self.p2p_mutual(a, &mut sa.counts[0], sa.parts, b, sb.parts)
                }
            }
            // The leaf-cell test reads the leaf's particles only for a leaf at least as wide
            // as the cell.
            (false, true) => {
                if self.up.geom_of(b).rmax >= self.up.geom_of(a).rmax && self.lacks(b) {
                    return;
                }
                if !self.leaf_cell(b, sb.parts, a, sa) {
                    self.split_first(a, sa, b, sb, q)
                }
            }
            (true, false) => {
                if self.up.geom_of(a).rmax >= self.up.geom_of(b).rmax && self.lacks(a) {
                    return;
                }
                if !self.leaf_cell(a, sa.parts, b, sb) {
                    self.split_second(a, sa, b, sb, q)
                }
            }
            (false, false) => {
                let (ra, rb) = (self.up.geom_of(a).rmax, self.up.geom_of(b).rmax);
                // The global tree's counts, so that a rank's part walks as one process.
                let count = self.tree.walk_count(a) + self.tree.walk_count(b);
                if count as usize > TASK_CUTOFF && ra < 2.0 * rb && rb < 2.0 * ra {
                    if self.lacks(a) || self.lacks(b) {
                        return;
                    }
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

    pub(super) fn split_first(
        &self,
        a: usize,
        sa: &mut Sub,
        b: usize,
        sb: &mut Sub,
        q: &mut Vec<M2lPair>,
    ) {
        if self.lacks(a) {
            return;
        }
        let s = self.split(a, sa);
        let ((a1, mut sa1), (a2, mut sa2)) = (s.left, s.right);
        self.mutual(a1, &mut sa1, b, sb, q);
        self.mutual(a2, &mut sa2, b, sb, q);
    }

    pub(super) fn split_second(
        &self,
        a: usize,
        sa: &mut Sub,
        b: usize,
        sb: &mut Sub,
        q: &mut Vec<M2lPair>,
    ) {
        if self.lacks(b) {
            return;
        }
        let s = self.split(b, sb);
        let ((b1, mut sb1), (b2, mut sb2)) = (s.left, s.right);
        self.mutual(a, sa, b1, &mut sb1, q);
        self.mutual(a, sa, b2, &mut sb2, q);
    }
}

impl Walk<'_> {
    /// On one rank's part of a global tree: whether the walk lacks what it needs of node
    /// `i` (a leaf's particles, a cell's children) to go on; if so it flags the tree's
    /// [`crate::tree::PartOf::missing`], and the caller's answers would be wrong.
    #[inline(always)]
    fn lacks(&self, i: usize) -> bool {
        let tree = self.tree;
        if tree.part_of.is_none() {
            return false;
        }
        let lacks = if self.leaf[i] {
            tree.incomplete(i)
        } else {
            tree.nodes[i].is_leaf()
        };
        if lacks {
            tree.flag_missing();
        }
        lacks
    }
}

/// A subtree's outputs split into those of its two children (the node's own entries,
/// first in its slices, are not needed while walking below it).
pub(super) struct Split<'s> {
    pub(super) left: (usize, Sub<'s>),
    pub(super) right: (usize, Sub<'s>),
}
