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
    /// Each node's index in the global tree.
    pub global: Vec<usize>,
    /// The values an owner sent with each node it answered with (`node_width` each, NaN
    /// for the nodes not received so: this rank's own, the top nodes, the roots).
    pub node_extra: Vec<f64>,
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
#[derive(Clone, Copy, Debug, PartialEq, Eq, PartialOrd, Ord)]
pub(crate) enum Known {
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
    let halo = Halo::new(comm, tip, boundary);
    let within = |q: &Reach, n: &Node| searches.within(&boundary, q, n);
    let whole = |n: &Node| n.is_leaf() || n.count <= searches.whole_below;
    let requests: Vec<Vec<f64>> = (0..halo.size)
        .map(|r| {
            let mut m = Vec::new();
            if r != halo.me {
                for q in searches.reach {
                    if halo.roots_of[r].iter().any(|(_, n)| within(q, n)) {
                        m.extend(q.lo.iter().chain(&q.hi));
                        m.push(q.r);
                    }
                }
            }
            m
        })
        .collect();
    // For each own root, the small top nodes above it (come whole if a search reaches them).
    let small_tops: Vec<Vec<usize>> = tip
        .roots
        .iter()
        .map(|&(root, _)| {
            let rn = halo.node(root);
            (halo.top.iter().copied())
                .filter(|&t| {
                    let tn = halo.node(t);
                    tn.start <= rn.start && rn.start + rn.count <= tn.start + tn.count && whole(tn)
                })
                .collect()
        })
        .collect();
    // The nodes of this rank's subtrees that a requester's searches open, their children,
    // and the leaves they reach.
    // (An own subtree's nodes are consecutive in `halo.known`, so its walk goes by
    // positions: node `i` at `p` has its right child at `p + right - i`.)
    let root_at: Vec<usize> = tip.roots.iter().map(|&(r, _)| halo.at(r)).collect();
    let mark = |m: &[f64]| {
        let mut marks = halo.marks();
        let mut stack = Vec::new();
        for c in m.chunks(7) {
            let q = Reach {
                lo: [c[0], c[1], c[2]],
                hi: [c[3], c[4], c[5]],
                r: c[6],
            };
            for (&at, tops) in root_at.iter().zip(&small_tops) {
                // A root inside a small top node that the search reaches comes whole.
                let inside_whole = tops.iter().any(|&t| within(&q, halo.node(t)));
                // (node's position, its whole subtree wanted)
                stack.push((at, inside_whole));
                while let Some((p, all)) = stack.pop() {
                    let (i, node, _) = &halo.known[p];
                    let reached = all || within(&q, node);
                    let k = match (reached, node.is_leaf()) {
                        (false, _) => Known::Bounds,
                        (true, true) => Known::Held,
                        (true, false) => {
                            let all = all || whole(node);
                            stack.push((p + node.right as usize - i, all));
                            stack.push((p + 1, all));
                            Known::Opened
                        }
                    };
                    marks.raise_at(p, k);
                }
            }
        }
        marks
    };
    halo.exchange(leaf_size, &requests, mark, width, pack, 0, |_, _| {})
}

/// What an owner's answer will send of each node it knows, by position in
/// [`Halo::known`] (None: not sent).
pub(crate) struct Marks(Vec<Option<Known>>);

impl Marks {
    /// Raises what is marked of the node at position `p` to at least `k`.
    pub(crate) fn raise_at(&mut self, p: usize, k: Known) {
        let e = &mut self.0[p];
        if e.is_none_or(|e| k > e) {
            *e = Some(k);
        }
    }
}

/// What every rank knows before it asks for a halo: the top nodes, its own subtrees and
/// every rank's subtree roots (by their bounds), and which rank owns each root.
pub(crate) struct Halo<'a> {
    pub(crate) comm: &'a dyn Communicator,
    pub(crate) tip: &'a TreeInParts,
    pub(crate) boundary: Boundary,
    pub(crate) me: usize,
    pub(crate) size: usize,
    /// Every node known, by increasing global index (the tree's pre-order), with the
    /// global tree's own fields (`right` is the global index).
    pub(crate) known: Vec<(usize, Node, Known)>,
    /// Each rank's subtree roots.
    pub(crate) roots_of: Vec<Vec<(usize, Node)>>,
    /// The top nodes (those not in this rank's subtrees, roots of others excepted), by
    /// increasing index.
    pub(crate) top: Vec<usize>,
}

impl<'a> Halo<'a> {
    /// Gathers every rank's subtree roots and sets the top nodes' `h_max`. Collective.
    pub(crate) fn new(
        comm: &'a dyn Communicator,
        tip: &'a TreeInParts,
        boundary: Boundary,
    ) -> Self {
        let me = comm.rank();
        let size = comm.size();
        let own_sub: Vec<Range<usize>> = tip.roots.iter().map(|&(r, s)| r..r + s).collect();
        let is_own = |i: usize| own_sub.iter().any(|s| s.contains(&i));
        let mine: Vec<(usize, Node, Known)> = (tip.nodes.iter())
            .map(|&(i, node)| {
                let k = match (is_own(i), node.is_leaf()) {
                    (true, true) => Known::Held,
                    (_, false) => Known::Opened,
                    (false, true) => {
                        unreachable!("a top leaf spans ranks: build with the groups aligned")
                    }
                };
                (i, node, k)
            })
            .collect();
        let at_in = |v: &[(usize, Node, Known)], g: usize| v.binary_search_by_key(&g, |e| e.0);
        // Every rank's subtree roots, so that a walk can tell which ranks its searches reach.
        let mut buf = Vec::new();
        for &(r, _) in &tip.roots {
            let node = mine[at_in(&mine, r).expect("an own root")].1;
            push_node(&mut buf, r, Known::Bounds, &node);
        }
        let all = comm.all_gather(&buf);
        let mut roots_of: Vec<Vec<(usize, Node)>> = vec![Vec::new(); size];
        let mut others = Vec::new();
        for c in all.chunks(NODE_WIDTH) {
            let (i, _, node) = read_node(c);
            roots_of[tip.owner(&node)].push((i, node));
            if at_in(&mine, i).is_err() {
                others.push((i, node, Known::Bounds));
            }
        }
        // (Each rank's roots come in the order of its build, not the global one.)
        others.sort_unstable_by_key(|e| e.0);
        let mut known = merge(mine, others);
        // The top nodes' h_max from their children's (children come later in pre-order).
        let top: Vec<usize> = (tip.nodes.iter().map(|&(i, _)| i))
            .filter(|&i| !is_own(i))
            .collect();
        for &i in top.iter().rev() {
            let p = at_in(&known, i).expect("a top node");
            let right = known[p].1.right as usize;
            let h_of = |g: usize| known[at_in(&known, g).expect("a top node's child")].1.h_max;
            known[p].1.h_max = h_of(i + 1).max(h_of(right));
        }
        Halo {
            comm,
            tip,
            boundary,
            me,
            size,
            known,
            roots_of,
            top,
        }
    }

    /// The position in [`Self::known`] of global node `g`, which must be known.
    pub(crate) fn at(&self, g: usize) -> usize {
        (self.known.binary_search_by_key(&g, |e| e.0)).expect("a known node")
    }

    /// Known global node `g`.
    pub(crate) fn node(&self, g: usize) -> &Node {
        &self.known[self.at(g)].1
    }

    /// No node marked.
    pub(crate) fn marks(&self) -> Marks {
        Marks(vec![None; self.known.len()])
    }

    /// Raises what is marked of global node `g` to at least `k`.
    pub(crate) fn raise(&self, marks: &mut Marks, g: usize, k: Known) {
        marks.raise_at(self.at(g), k);
    }

    /// Sends each rank `r` its `requests[r]`; each owner answers a request with the nodes
    /// of its subtrees that `mark(request)` names (an opened node's children come too, as
    /// bounds), each followed by the `node_width` values `node_pack(global index, out)`
    /// appends, and the particles of the held leaves with their `width` values from `pack`.
    /// Then lays out the essential tree. Collective.
    #[allow(clippy::too_many_arguments)]
    pub(crate) fn exchange(
        &self,
        leaf_size: usize,
        requests: &[Vec<f64>],
        mark: impl Fn(&[f64]) -> Marks,
        width: usize,
        pack: impl Fn(usize, &mut Vec<f64>),
        node_width: usize,
        node_pack: impl Fn(usize, &mut Vec<f64>),
    ) -> Essential {
        let (me, size) = (self.me, self.size);
        let mine = self.tip.slots[me].clone();
        let asked = self.comm.all_to_all(requests);
        let answers: Vec<Vec<f64>> = asked
            .iter()
            .map(|m| {
                if m.is_empty() {
                    return Vec::new();
                }
                let mut marks = mark(m);
                // An opened node's children are known by their bounds at least (children
                // come after their parent: one pass in order sees every opened node).
                for p in 0..marks.0.len() {
                    if marks.0[p] == Some(Known::Opened) {
                        let (_, n, _) = self.known[p];
                        marks.raise_at(p + 1, Known::Bounds);
                        self.raise(&mut marks, n.right as usize, Known::Bounds);
                    }
                }
                let ids: Vec<(usize, Known)> = (marks.0.iter().enumerate())
                    .filter_map(|(p, k)| k.map(|k| (p, k)))
                    .collect();
                let mut out = vec![ids.len() as f64];
                for &(p, k) in &ids {
                    let (i, node, _) = &self.known[p];
                    push_node(&mut out, *i, k, node);
                    node_pack(*i, &mut out);
                }
                for &(p, k) in &ids {
                    if k == Known::Held {
                        for s in self.known[p].1.range() {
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
        let got = self.comm.all_to_all(&answers);
        // The received nodes, each with where its extra values are, and the halo
        // particles by slot with where their values are.
        let mut received = Vec::new();
        let mut extra_of = Vec::new();
        let mut halo_at: Vec<(usize, usize, usize)> = Vec::new();
        let record = NODE_WIDTH + node_width;
        for (r, m) in got.iter().enumerate() {
            if m.is_empty() {
                continue;
            }
            let n = m[0] as usize;
            let mut at = 1 + n * record;
            for (j, c) in m[1..at].chunks(record).enumerate() {
                let (i, k, node) = read_node(c);
                received.push((i, node, k));
                extra_of.push((i, (r, 1 + j * record + NODE_WIDTH)));
                if k == Known::Held {
                    for _ in node.range() {
                        halo_at.push((m[at] as usize, r, at + 1));
                        at += 1 + width;
                    }
                }
            }
            assert_eq!(at, m.len(), "an answer's particles follow its nodes");
        }
        received.sort_unstable_by_key(|e| e.0);
        extra_of.sort_unstable_by_key(|e| e.0);
        halo_at.sort_unstable_by_key(|e| e.0);
        let known = merge(self.known.clone(), received);
        // The tree in global pre-order, each node's particles those held here; the held
        // leaves come in slot order, so the halo particles are taken in turn.
        let mut lay = Layout::default();
        let mut halo = Vec::new();
        let mut own = usize::MAX..usize::MAX;
        if !known.is_empty() {
            let mut next = halo_at.iter();
            let mut put = |s: usize, slot: &mut Vec<usize>| {
                if mine.contains(&s) {
                    if own.start == usize::MAX {
                        own = slot.len()..slot.len();
                    }
                    own.end = slot.len() + 1;
                } else {
                    let &(s_at, r, at) = next.next().expect("a halo particle's values");
                    assert_eq!(s_at, s, "the halo particles come in slot order");
                    halo.extend_from_slice(&got[r][at..at + width]);
                }
                slot.push(s);
            };
            lay_out(0, &known, &mut lay, &mut put);
        }
        if own.start == usize::MAX {
            own = 0..0;
        }
        let mut node_extra = vec![f64::NAN; lay.nodes.len() * node_width];
        if node_width > 0 {
            for (l, g) in lay.global.iter().enumerate() {
                if let Ok(e) = extra_of.binary_search_by_key(g, |e| e.0) {
                    let (r, at) = extra_of[e].1;
                    node_extra[l * node_width..(l + 1) * node_width]
                        .copy_from_slice(&got[r][at..at + node_width]);
                }
            }
        }
        let leaves = (lay.nodes.iter().enumerate())
            .filter(|(_, n): &(usize, &Node)| n.is_leaf())
            .map(|(i, _)| i as u32)
            .collect();
        Essential {
            tree: Tree {
                nodes: lay.nodes,
                leaves,
                boundary: self.boundary,
                leaf_size,
                part_of: Some(PartOf {
                    global_count: lay.global_count,
                    leaf: lay.leaf,
                    missing: Default::default(),
                }),
            },
            slot: lay.slot,
            own,
            halo,
            global: lay.global,
            node_extra,
            bytes_sent,
        }
    }
}

impl TreeInParts {
    /// The rank whose slots hold `node` (a node of one rank's subtrees).
    pub(crate) fn owner(&self, node: &Node) -> usize {
        (self.slots.iter())
            .position(|s| {
                s.start <= node.start as usize && (node.start + node.count) as usize <= s.end
            })
            .expect("a subtree lies in one rank's slots")
    }
}

/// The essential tree while [`lay_out`] builds it.
#[derive(Default)]
struct Layout {
    nodes: Vec<Node>,
    global_count: Vec<u32>,
    leaf: Vec<bool>,
    global: Vec<usize>,
    slot: Vec<usize>,
}

/// `a` and `b` (each by increasing global index) as one list; a node in both keeps `a`'s
/// fields and the more that either knows of it.
fn merge(a: Vec<(usize, Node, Known)>, b: Vec<(usize, Node, Known)>) -> Vec<(usize, Node, Known)> {
    let mut out: Vec<(usize, Node, Known)> = Vec::with_capacity(a.len() + b.len());
    let (mut a, mut b) = (a.into_iter().peekable(), b.into_iter().peekable());
    loop {
        let next = match (a.peek(), b.peek()) {
            (Some(x), Some(y)) if x.0 == y.0 => {
                let k = x.2.max(y.2);
                b.next();
                a.next().map(|(i, n, _)| (i, n, k))
            }
            (Some(x), Some(y)) if y.0 < x.0 => b.next(),
            (Some(_), _) => a.next(),
            (None, _) => b.next(),
        };
        match next {
            Some(e) => match out.last_mut() {
                // Within `b`, one node from two answers: the more known.
                Some(l) if l.0 == e.0 => l.2 = l.2.max(e.2),
                _ => out.push(e),
            },
            None => return out,
        }
    }
}

/// Appends the node at position `p` of `known` and its subtree as far as it is known, in
/// pre-order, with local particle ranges; `put(slot)` takes each held particle in order.
fn lay_out(
    p: usize,
    known: &[(usize, Node, Known)],
    lay: &mut Layout,
    put: &mut impl FnMut(usize, &mut Vec<usize>),
) {
    let (i, node, k) = known[p];
    let at = lay.nodes.len();
    let start = lay.slot.len();
    lay.nodes.push(Node {
        start: start as u32,
        count: 0,
        right: 0,
        ..node
    });
    lay.global_count.push(node.count);
    lay.leaf.push(node.is_leaf());
    lay.global.push(i);
    match k {
        Known::Bounds => {}
        Known::Held => {
            for s in node.range() {
                put(s, &mut lay.slot);
            }
        }
        Known::Opened => {
            let at_of = |g: usize| {
                (known.binary_search_by_key(&g, |e| e.0)).expect("an opened node's children")
            };
            lay_out(at_of(i + 1), known, lay, put);
            let right = lay.nodes.len();
            lay_out(at_of(node.right as usize), known, lay, put);
            lay.nodes[at].right = right as u32;
        }
    }
    lay.nodes[at].count = (lay.slot.len() - start) as u32;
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
