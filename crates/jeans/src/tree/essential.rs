//! One rank's part of the global tree for the SPH walks, with the halo: the nodes and
//! particles of other ranks that its searches reach (docs/mpi.md, "the distributed form").
//!
//! The global tree is built in parts ([`super::distributed::build_midpoint_in_parts`]):
//! every rank knows the top nodes and its own subtrees. A rank states what its walks will
//! search, as boxes with a radius ([`Reach`]); each owner answers with the nodes of its
//! subtrees that those searches open, with their children's bounds, and the particles of
//! the leaves they reach, decided by the same box test as the walks
//! ([`crate::neighbours::ranges_within`]). The rank then lays out, in the global pre-order,
//! every node it has: a node whose particles it was not sent becomes an empty leaf with its
//! true bounds. The walks run on this tree unchanged and visit the leaves they would visit
//! in the global tree, in the same order, so their sums are the bits of one process; a walk
//! that reaches an empty leaf raises [`super::PartOf::missing`], and the caller asks again,
//! wider.

use super::distributed::TreeInParts;
use super::{Node, PartOf, Tree};
use crate::boundary::Boundary;
use crate::domain::Communicator;
use crate::neighbours::box_distance2;
use std::collections::HashMap;
use std::ops::Range;
use std::sync::atomic::Ordering;

/// A search a walk will make: every leaf whose box comes within `r` of the box `lo..hi`
/// (or, with [`Searches::h_scale`], within `h_scale` times the leaf's `h_max`).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Reach {
    pub lo: [f64; 3],
    pub hi: [f64; 3],
    pub r: f64,
}

/// What a rank asks its halo for.
#[derive(Clone, Copy, Debug)]
pub struct Searches<'a> {
    pub reach: &'a [Reach],
    /// The symmetric search of the force pass (`r < 2 max(h_a, h_b)`): a node is also
    /// reached within `h_scale` times its own `h_max` (0: the gather of the density).
    pub h_scale: f64,
    /// A node of at most this many particles that a search reaches comes whole: the force
    /// walk takes such nodes as its leaves (0: none).
    pub whole_below: u32,
}

impl Searches<'_> {
    /// Whether search `q` reaches node `n`: the walks' test, the same arithmetic.
    fn within(&self, boundary: &Boundary, q: &Reach, n: &Node) -> bool {
        let r = q.r.max(self.h_scale * n.h_max);
        box_distance2(boundary, &q.lo, &q.hi, &n.lo, &n.hi) < r * r
    }
}

/// The symmetric searches of the force pass on a rank's tree `bare` (an [`Essential`] of
/// its own particles, which knows the global `h_max` of every node it has): one per node of
/// its own subtrees, its box with `scale` times its `h_max`. Every node the walk pairs
/// with one of these then comes with its inside; the top nodes above them, which hold
/// other ranks' particles too, are not searches (the root's would reach everything).
///
/// With `active` (the rank's own particles, in `bare`'s order), only the nodes holding an
/// active particle: the pairs of a block step's force pass have an active side, and the
/// pairs of another rank's active particles with this rank's are that rank's searches.
///
/// A top node of at most `whole_below` particles that holds some of this rank's is a
/// search too: the walk takes it as one leaf, whose pairs need all its particles.
pub fn symmetric_searches(
    bare: &Essential,
    scale: f64,
    whole_below: u32,
    active: Option<&super::ActiveSet>,
) -> Vec<Reach> {
    let t = &bare.tree;
    t.nodes
        .iter()
        .enumerate()
        .filter(|&(i, n)| {
            let whole = !t.incomplete(i) || t.walk_count(i) <= whole_below;
            n.count > 0 && whole && active.is_none_or(|a| a.any_in(t, i))
        })
        .map(|(_, n)| Reach {
            lo: n.lo,
            hi: n.hi,
            r: scale * n.h_max,
        })
        .collect()
}

impl TreeInParts {
    /// Sets the `h_max` of this rank's subtrees' nodes from `h`, its particles' smoothing
    /// lengths in slot order (the top nodes' follow in [`essential_tree`]).
    pub fn update_h_max(&mut self, h: &[f64]) {
        let start = self.slots[self.rank].start;
        for &(root, size) in &self.roots {
            let at = self.nodes.partition_point(|(i, _)| *i < root);
            for q in (at..at + size).rev() {
                let n = self.nodes[q].1;
                let hm = if n.is_leaf() {
                    let r = n.range();
                    h[r.start - start..r.end - start]
                        .iter()
                        .fold(0.0f64, |a, &b| a.max(b))
                } else {
                    let child = |g: usize| self.nodes[at + (g - root)].1.h_max;
                    child(self.nodes[q].0 + 1).max(child(n.right as usize))
                };
                self.nodes[q].1.h_max = hm;
            }
        }
    }
}

/// A rank's tree over its own particles and its halo, in the global tree order.
#[derive(Clone, Debug)]
pub struct Essential {
    pub tree: Tree,
    /// The global slot (tree-order position) of each particle of `tree`.
    pub slot: Vec<usize>,
    /// The particles of `tree` that are this rank's own: the rest are the halo.
    pub own: Range<usize>,
    /// The halo particles' values (`width` each, as the owners' `pack` wrote them), in the
    /// order of `tree` with the own particles left out.
    pub halo: Vec<f64>,
    /// Bytes this rank sent to others: its searches, and its answers to theirs.
    pub bytes_sent: u64,
}

impl Essential {
    /// Whether a walk on this tree reached particles that this rank was not sent.
    pub fn missing(&self) -> bool {
        self.tree
            .part_of
            .as_ref()
            .is_some_and(|p| p.missing.load(Ordering::Relaxed))
    }
}

/// What a rank knows of a node.
#[derive(Clone, Copy, Debug, PartialEq, PartialOrd)]
enum Known {
    /// Its bounds only: a walk that reaches it lacks its particles.
    Bounds,
    /// Its children are known.
    Opened,
    /// A leaf whose particles are here.
    Held,
}

/// Values per node in an answer: index, kind, lo, hi, start, count, right, h_max.
const NODE_WIDTH: usize = 12;

/// This rank's essential tree: its own particles (`tip.part`, in slot order) and the halo
/// that its `searches` need, each halo particle carrying the `width` values `pack(i, out)`
/// appends for its owner's particle `i` (an index into the owner's part). Collective:
/// every rank calls it, with its own searches. `tip` must come from a build with the
/// groups aligned, so that no leaf spans ranks; the nodes' `h_max` are the subtrees' own
/// ([`TreeInParts::update_h_max`]) and the top nodes' follow from every rank's roots.
pub fn essential_tree(
    comm: &dyn Communicator,
    tip: &TreeInParts,
    boundary: Boundary,
    leaf_size: usize,
    searches: Searches,
    width: usize,
    pack: impl Fn(usize, &mut Vec<f64>),
) -> Essential {
    let reach = searches.reach;
    let me = comm.rank();
    let size = comm.size();
    let mine = tip.slots[me].clone();
    let mut known: HashMap<usize, (Node, Known)> = HashMap::new();
    let own_sub: Vec<Range<usize>> = tip.roots.iter().map(|&(r, s)| r..r + s).collect();
    let is_own = |i: usize| own_sub.iter().any(|s| s.contains(&i));
    for &(i, node) in &tip.nodes {
        let k = match (is_own(i), node.is_leaf()) {
            (true, true) => Known::Held,
            (_, false) => Known::Opened,
            (false, true) => unreachable!("a top leaf spans ranks: build with the groups aligned"),
        };
        known.insert(i, (node, k));
    }
    // Every rank's subtree roots, so that a walk can tell which ranks its searches reach.
    let mut buf = Vec::new();
    for &(r, _) in &tip.roots {
        let node = known[&r].0;
        push_node(&mut buf, r, Known::Bounds, &node);
    }
    let all = comm.all_gather(&buf);
    let mut roots_of: Vec<Vec<(usize, Node)>> = vec![Vec::new(); size];
    for c in all.chunks(NODE_WIDTH) {
        let (i, _, node) = read_node(c);
        let r = tip
            .slots
            .iter()
            .position(|s| {
                s.start <= node.start as usize && (node.start + node.count) as usize <= s.end
            })
            .expect("a subtree lies in one rank's slots");
        roots_of[r].push((i, node));
        known.entry(i).or_insert((node, Known::Bounds));
    }
    // The top nodes' h_max from their children's (children come later in pre-order).
    let mut top: Vec<usize> = tip
        .nodes
        .iter()
        .map(|&(i, _)| i)
        .filter(|&i| !is_own(i))
        .collect();
    top.sort_unstable();
    for &i in top.iter().rev() {
        let n = known[&i].0;
        let h = known[&(i + 1)]
            .0
            .h_max
            .max(known[&(n.right as usize)].0.h_max);
        known.get_mut(&i).expect("a top node").0.h_max = h;
    }
    let within = |q: &Reach, n: &Node| searches.within(&boundary, q, n);
    let whole = |n: &Node| n.is_leaf() || n.count <= searches.whole_below;
    let requests: Vec<Vec<f64>> = (0..size)
        .map(|r| {
            let mut m = Vec::new();
            if r != me {
                for q in reach {
                    if roots_of[r].iter().any(|(_, n)| within(q, n)) {
                        m.extend(q.lo.iter().chain(&q.hi));
                        m.push(q.r);
                    }
                }
            }
            m
        })
        .collect();
    let asked = comm.all_to_all(&requests);
    // For each own root, the small top nodes above it (come whole if a search reaches them).
    let small_tops: Vec<Vec<usize>> = tip
        .roots
        .iter()
        .map(|&(root, _)| {
            let rn = known[&root].0;
            top.iter()
                .copied()
                .filter(|t| {
                    let tn = &known[t].0;
                    tn.start <= rn.start && rn.start + rn.count <= tn.start + tn.count && whole(tn)
                })
                .collect()
        })
        .collect();
    // The answers: the nodes of this rank's subtrees that each requester's searches open,
    // their children, and the particles of the leaves they reach.
    let answers: Vec<Vec<f64>> = asked
        .iter()
        .map(|m| {
            if m.is_empty() {
                return Vec::new();
            }
            let mut marks: HashMap<usize, Known> = HashMap::new();
            for c in m.chunks(7) {
                let q = Reach {
                    lo: [c[0], c[1], c[2]],
                    hi: [c[3], c[4], c[5]],
                    r: c[6],
                };
                for (&(root, _), tops) in tip.roots.iter().zip(&small_tops) {
                    // A root inside a small top node that the search reaches comes whole.
                    let inside_whole = tops.iter().any(|t| within(&q, &known[t].0));
                    // (node, its whole subtree wanted)
                    let mut stack = vec![(root, inside_whole)];
                    while let Some((i, all)) = stack.pop() {
                        let node = known[&i].0;
                        let reached = all || within(&q, &node);
                        let k = match (reached, node.is_leaf()) {
                            (false, _) => Known::Bounds,
                            (true, true) => Known::Held,
                            (true, false) => {
                                let all = all || whole(&node);
                                stack.push((node.right as usize, all));
                                stack.push((i + 1, all));
                                Known::Opened
                            }
                        };
                        let e = marks.entry(i).or_insert(k);
                        if k > *e {
                            *e = k;
                        }
                    }
                }
            }
            let mut ids: Vec<(usize, Known)> = marks.into_iter().collect();
            ids.sort_by_key(|&(i, _)| i);
            let mut out = vec![ids.len() as f64];
            for &(i, k) in &ids {
                push_node(&mut out, i, k, &known[&i].0);
            }
            for &(i, k) in &ids {
                if k == Known::Held {
                    for s in known[&i].0.range() {
                        out.push(s as f64);
                        pack(s - mine.start, &mut out);
                    }
                }
            }
            out
        })
        .collect();
    let bytes_sent = 8 * requests
        .iter()
        .chain(&answers)
        .enumerate()
        .filter(|(q, _)| q % size != me)
        .map(|(_, m)| m.len() as u64)
        .sum::<u64>();
    let got = comm.all_to_all(&answers);
    // The halo particles by slot, with where their values are.
    let mut halo_at: HashMap<usize, (usize, usize)> = HashMap::new();
    for (r, m) in got.iter().enumerate() {
        if m.is_empty() {
            continue;
        }
        let n = m[0] as usize;
        let mut at = 1 + n * NODE_WIDTH;
        for c in m[1..at].chunks(NODE_WIDTH) {
            let (i, k, node) = read_node(c);
            let e = known.entry(i).or_insert((node, k));
            if k > e.1 {
                e.1 = k;
            }
            if k == Known::Held {
                for _ in node.range() {
                    halo_at.insert(m[at] as usize, (r, at + 1));
                    at += 1 + width;
                }
            }
        }
        assert_eq!(at, m.len(), "an answer's particles follow its nodes");
    }
    // The tree in global pre-order, each node's particles those held here.
    let mut nodes = Vec::new();
    let mut global_count = Vec::new();
    let mut slot = Vec::new();
    let mut halo = Vec::new();
    let mut own = usize::MAX..usize::MAX;
    if !known.is_empty() {
        let mut put = |s: usize, slot: &mut Vec<usize>| {
            if mine.contains(&s) {
                if own.start == usize::MAX {
                    own = slot.len()..slot.len();
                }
                own.end = slot.len() + 1;
            } else {
                let (r, at) = halo_at[&s];
                halo.extend_from_slice(&got[r][at..at + width]);
            }
            slot.push(s);
        };
        lay_out(
            0,
            &known,
            &mut nodes,
            &mut global_count,
            &mut slot,
            &mut put,
        );
    }
    if own.start == usize::MAX {
        own = 0..0;
    }
    let leaves = nodes
        .iter()
        .enumerate()
        .filter(|(_, n): &(usize, &Node)| n.is_leaf())
        .map(|(i, _)| i as u32)
        .collect();
    Essential {
        tree: Tree {
            nodes,
            leaves,
            boundary,
            leaf_size,
            part_of: Some(PartOf {
                global_count,
                missing: Default::default(),
            }),
        },
        slot,
        own,
        halo,
        bytes_sent,
    }
}

/// Appends node `i` (global) and its subtree as far as it is known, in pre-order, with
/// local particle ranges; `put(slot)` takes each held particle in order.
fn lay_out(
    i: usize,
    known: &HashMap<usize, (Node, Known)>,
    nodes: &mut Vec<Node>,
    global_count: &mut Vec<u32>,
    slot: &mut Vec<usize>,
    put: &mut impl FnMut(usize, &mut Vec<usize>),
) {
    let (node, k) = known[&i];
    let at = nodes.len();
    let start = slot.len();
    nodes.push(Node {
        start: start as u32,
        count: 0,
        right: 0,
        ..node
    });
    global_count.push(node.count);
    match k {
        Known::Bounds => {}
        Known::Held => {
            for s in node.range() {
                put(s, slot);
            }
        }
        Known::Opened => {
            lay_out(i + 1, known, nodes, global_count, slot, put);
            let right = nodes.len();
            lay_out(node.right as usize, known, nodes, global_count, slot, put);
            nodes[at].right = right as u32;
        }
    }
    nodes[at].count = (slot.len() - start) as u32;
}

fn push_node(out: &mut Vec<f64>, i: usize, k: Known, n: &Node) {
    out.extend([i as f64, k as u8 as f64]);
    out.extend(n.lo.iter().chain(&n.hi));
    out.extend([n.start as f64, n.count as f64, n.right as f64, n.h_max]);
}

fn read_node(c: &[f64]) -> (usize, Known, Node) {
    let k = match c[1] as u8 {
        0 => Known::Bounds,
        1 => Known::Opened,
        _ => Known::Held,
    };
    let node = Node {
        lo: [c[2], c[3], c[4]],
        hi: [c[5], c[6], c[7]],
        start: c[8] as u32,
        count: c[9] as u32,
        right: c[10] as u32,
        h_max: c[11],
    };
    (c[0] as usize, k, node)
}
