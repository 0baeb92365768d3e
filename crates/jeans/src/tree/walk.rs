//! Symmetric dual-tree walk: every pair of nodes that may interact is visited once and both
//! sides are updated (Newton's third law by construction). Parallel and deterministic by the
//! task splitting of Dehnen (2014, ComAC 1:1, §4.1): the self-interaction of a node is
//! `self(L) || self(R)` followed by `mutual(L, R)`, and `mutual(A, B)` with both split is
//! `mutual(A1, B1) || mutual(A2, B2)` followed by `mutual(A1, B2) || mutual(A2, B1)`; the
//! tasks that run at once never write the same particle, and every particle receives its
//! contributions in an order fixed by the tree alone, whatever the number of threads.
//! Each task carries a visitor scratch buffer, made fresh where a task is split off.

use super::Tree;

/// What the walk does at the nodes and leaves.
pub trait PairVisitor: Sync {
    /// Per-particle accumulator (tree order).
    type Acc: Send;
    /// Working space of the leaf calls, one per task (made once per parallel task, not per
    /// leaf).
    type Scratch: Default + Send;
    /// Whether any particle of node `a` may interact with any of node `b`.
    fn interacts(&self, tree: &Tree, a: usize, b: usize) -> bool;
    /// Whether the pairs inside node `a` are wanted at all (false skips its subtree's self
    /// interactions; its pairs with other nodes are still offered to [`Self::interacts`]).
    fn wants_self(&self, _tree: &Tree, _a: usize) -> bool {
        true
    }
    /// Nodes of at most this many particles are visited as leaves (their whole range at
    /// once); the tree's own leaves always are.
    fn walk_leaf_size(&self) -> u32 {
        0
    }
    /// All pairs inside leaf `a`; `out` is the leaf's part of the accumulators.
    fn leaf_self(&self, tree: &Tree, a: usize, out: &mut [Self::Acc], s: &mut Self::Scratch);
    /// All pairs between leaves `a` and `b`.
    fn leaf_pair(
        &self,
        tree: &Tree,
        a: usize,
        b: usize,
        out_a: &mut [Self::Acc],
        out_b: &mut [Self::Acc],
        s: &mut Self::Scratch,
    );
}

/// A visitor's pairs restricted to those with a target (an active particle, or a rank's own
/// on its essential tree): node pairs and self-interactions without one are skipped, so
/// every target's pairs, and the order its sums take them in, are those of the walk over
/// all particles.
pub struct OnTargets<'a, V>(pub &'a V, pub &'a super::ActiveSet);

impl<V: PairVisitor> PairVisitor for OnTargets<'_, V> {
    type Acc = V::Acc;
    type Scratch = V::Scratch;

    fn interacts(&self, tree: &Tree, a: usize, b: usize) -> bool {
        (self.1.any_in(tree, a) || self.1.any_in(tree, b)) && self.0.interacts(tree, a, b)
    }

    fn wants_self(&self, tree: &Tree, a: usize) -> bool {
        self.1.any_in(tree, a) && self.0.wants_self(tree, a)
    }

    fn walk_leaf_size(&self) -> u32 {
        self.0.walk_leaf_size()
    }

    fn leaf_self(&self, tree: &Tree, a: usize, out: &mut [Self::Acc], s: &mut Self::Scratch) {
        self.0.leaf_self(tree, a, out, s)
    }

    fn leaf_pair(
        &self,
        tree: &Tree,
        a: usize,
        b: usize,
        out_a: &mut [Self::Acc],
        out_b: &mut [Self::Acc],
        s: &mut Self::Scratch,
    ) {
        self.0.leaf_pair(tree, a, b, out_a, out_b, s)
    }
}

/// Below this many particles in a task the walk runs on one thread.
const TASK_CUTOFF: usize = 2048;

impl Tree {
    /// Visits every interacting pair of particles once (see the module documentation).
    pub fn mutual_walk<V: PairVisitor>(&self, v: &V, out: &mut [V::Acc]) {
        assert_eq!(out.len(), self.root().count as usize);
        if !out.is_empty() {
            self.walk_self(v, 0, out, &mut V::Scratch::default());
        }
    }

    fn walk_self<V: PairVisitor>(&self, v: &V, i: usize, out: &mut [V::Acc], s: &mut V::Scratch) {
        if !v.wants_self(self, i) {
            return;
        }
        let n = &self.nodes[i];
        if n.is_leaf() || self.walk_count(i) <= v.walk_leaf_size() {
            if self.incomplete(i) {
                return self.flag_missing();
            }
            v.leaf_self(self, i, out, s);
            return;
        }
        let (l, r) = (i + 1, n.right as usize);
        let (out_l, out_r) = out.split_at_mut(self.nodes[l].count as usize);
        if n.count as usize > TASK_CUTOFF {
            rayon::join(
                || self.walk_self(v, l, out_l, s),
                || self.walk_self(v, r, out_r, &mut V::Scratch::default()),
            );
        } else {
            self.walk_self(v, l, out_l, s);
            self.walk_self(v, r, out_r, s);
        }
        self.walk_mutual(v, l, r, out_l, out_r, s);
    }

    fn walk_mutual<V: PairVisitor>(
        &self,
        v: &V,
        a: usize,
        b: usize,
        out_a: &mut [V::Acc],
        out_b: &mut [V::Acc],
        s: &mut V::Scratch,
    ) {
        if !v.interacts(self, a, b) {
            return;
        }
        // On a rank's part of the global tree: a node it lacks the inside of, in reach of a
        // wanted walk leaf, would lose the pairs the global walk finds there. A larger node
        // against it is split first: it may hold other ranks' particles (not wanted) next
        // to it and this rank's (which its searches cover) further off.
        if self.pruned(a) || self.pruned(b) {
            let (p, o, out_o, swapped) = match self.pruned(a) {
                true => (a, b, out_b, true),
                false => (b, a, out_a, false),
            };
            let no = &self.nodes[o];
            // (Two pruned nodes hold no wanted particle: `interacts` said no.)
            if no.is_leaf() || self.walk_count(o) <= v.walk_leaf_size() {
                return self.flag_missing();
            }
            let (o1, o2) = (o + 1, no.right as usize);
            let (oo1, oo2) = out_o.split_at_mut(self.nodes[o1].count as usize);
            let mut none: [V::Acc; 0] = [];
            for (c, oc) in [(o1, oo1), (o2, oo2)] {
                match swapped {
                    true => self.walk_mutual(v, p, c, &mut none, oc, s),
                    false => self.walk_mutual(v, c, p, oc, &mut none, s),
                }
            }
            return;
        }
        let (na, nb) = (&self.nodes[a], &self.nodes[b]);
        let w = v.walk_leaf_size();
        let (ca, cb) = (self.walk_count(a), self.walk_count(b));
        match (na.is_leaf() || ca <= w, nb.is_leaf() || cb <= w) {
            (true, true) => {
                if self.incomplete(a) || self.incomplete(b) {
                    return self.flag_missing();
                }
                v.leaf_pair(self, a, b, out_a, out_b, s)
            }
            (false, true) => self.split_one(v, a, b, out_a, out_b, false, s),
            (true, false) => self.split_one(v, b, a, out_b, out_a, true, s),
            (false, false) => {
                // Split the larger node alone while the two differ much in size; this keeps
                // the walk close to pairs of similar cells.
                if ca > 2 * cb {
                    return self.split_one(v, a, b, out_a, out_b, false, s);
                }
                if cb > 2 * ca {
                    return self.split_one(v, b, a, out_b, out_a, true, s);
                }
                let (a1, a2) = (a + 1, na.right as usize);
                let (b1, b2) = (b + 1, nb.right as usize);
                let (oa1, oa2) = out_a.split_at_mut(self.nodes[a1].count as usize);
                let (ob1, ob2) = out_b.split_at_mut(self.nodes[b1].count as usize);
                if (na.count + nb.count) as usize > TASK_CUTOFF {
                    rayon::join(
                        || self.walk_mutual(v, a1, b1, oa1, ob1, s),
                        || self.walk_mutual(v, a2, b2, oa2, ob2, &mut V::Scratch::default()),
                    );
                    rayon::join(
                        || self.walk_mutual(v, a1, b2, oa1, ob2, s),
                        || self.walk_mutual(v, a2, b1, oa2, ob1, &mut V::Scratch::default()),
                    );
                } else {
                    self.walk_mutual(v, a1, b1, oa1, ob1, s);
                    self.walk_mutual(v, a2, b2, oa2, ob2, s);
                    self.walk_mutual(v, a1, b2, oa1, ob2, s);
                    self.walk_mutual(v, a2, b1, oa2, ob1, s);
                }
            }
        }
    }

    /// Splits node `sn` (internal) against `o`; `swapped` says that `sn` stands for the walk's
    /// second argument, so that visitors always see the pair in the same orientation.
    fn split_one<V: PairVisitor>(
        &self,
        v: &V,
        sn: usize,
        o: usize,
        out_s: &mut [V::Acc],
        out_o: &mut [V::Acc],
        swapped: bool,
        s: &mut V::Scratch,
    ) {
        let ns = &self.nodes[sn];
        let (s1, s2) = (sn + 1, ns.right as usize);
        let (os1, os2) = out_s.split_at_mut(self.nodes[s1].count as usize);
        if swapped {
            self.walk_mutual(v, o, s1, out_o, os1, s);
            self.walk_mutual(v, o, s2, out_o, os2, s);
        } else {
            self.walk_mutual(v, s1, o, os1, out_o, s);
            self.walk_mutual(v, s2, o, os2, out_o, s);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::boundary::Boundary;
    use crate::ics::random::SplitMix64;
    use crate::tree::SplitRule;

    /// Counts, for every particle, its partners within distance `r`: the walk must find
    /// every pair exactly once, i.e. the brute-force count.
    struct CountWithin {
        pos: Vec<[f64; 3]>,
        r: f64,
    }

    impl PairVisitor for CountWithin {
        type Acc = u32;
        type Scratch = ();
        fn interacts(&self, tree: &Tree, a: usize, b: usize) -> bool {
            let (na, nb) = (&tree.nodes[a], &tree.nodes[b]);
            tree.boundary.box_distance2(&na.lo, &na.hi, &nb.lo, &nb.hi) < self.r * self.r
        }
        fn leaf_self(&self, tree: &Tree, a: usize, out: &mut [u32], _: &mut ()) {
            let rg = tree.nodes[a].range();
            for i in rg.clone() {
                for j in i + 1..rg.end {
                    if self.close(tree, i, j) {
                        out[i - rg.start] += 1;
                        out[j - rg.start] += 1;
                    }
                }
            }
        }
        fn leaf_pair(
            &self,
            tree: &Tree,
            a: usize,
            b: usize,
            out_a: &mut [u32],
            out_b: &mut [u32],
            _: &mut (),
        ) {
            let (ra, rb) = (tree.nodes[a].range(), tree.nodes[b].range());
            for i in ra.clone() {
                for j in rb.clone() {
                    if self.close(tree, i, j) {
                        out_a[i - ra.start] += 1;
                        out_b[j - rb.start] += 1;
                    }
                }
            }
        }
    }

    impl CountWithin {
        fn close(&self, tree: &Tree, i: usize, j: usize) -> bool {
            let d = tree.boundary.separation(self.pos[i], self.pos[j]);
            d[0] * d[0] + d[1] * d[1] + d[2] * d[2] < self.r * self.r
        }
    }

    #[test]
    fn every_pair_once() {
        let mut rng = SplitMix64::new(2);
        let pos: Vec<[f64; 3]> = (0..5000)
            .map(|_| [rng.next_f64(), rng.next_f64().powi(3), rng.next_f64()])
            .collect();
        for boundary in [Boundary::Open, Boundary::Periodic([1.0; 3])] {
            let (tree, order) = Tree::build(&pos, 8, SplitRule::Midpoint, boundary);
            let tpos: Vec<_> = order.iter().map(|&i| pos[i]).collect();
            let v = CountWithin {
                pos: tpos.clone(),
                r: 0.05,
            };
            let mut out = vec![0u32; tpos.len()];
            tree.mutual_walk(&v, &mut out);
            let brute: Vec<u32> = (0..tpos.len())
                .map(|i| {
                    (0..tpos.len())
                        .filter(|&j| j != i && v.close(&tree, i, j))
                        .count() as u32
                })
                .collect();
            assert_eq!(out, brute);
        }
    }
}
