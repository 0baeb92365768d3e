//! The midpoint tree of particles that several ranks hold in parts, built as one process
//! builds it ([`super::Tree::build`]): the same nodes, the same tree order.
//!
//! The particles are one global array, each rank holding a contiguous range of its slots.
//! Nodes whose slots lie in more than one rank are split together: their tight bounds and
//! left counts are reductions (min, max and integer sums: exact), and the in-place split of
//! [`super::Columns`] swaps the `t`-th particle of the left part that belongs right with
//! the `t`-th of the right part that belongs left, both lists in slot order, so each rank
//! knows from the ranks' counts where its misplaced particles go and which ones replace
//! them. A node whose slots lie in one rank is built there by the one-process code. The top
//! nodes' pre-order indices then follow from the sizes of those subtrees.
//!
//! This is the first part of the distributed domain decomposition (docs/mpi.md): the
//! domains are whole subtrees of the global tree, so that the walks over a rank's own nodes
//! and the ones it receives can visit them in the global order. The misplaced particles of
//! each level's splits go point to point (an all-to-all), each to the rank whose slot it
//! takes; only the counts are all-gathered. (The rare split by count, where rounding put a
//! cut on an extreme, gathers that node's particles on every rank.)

use super::bounds::{grow, Bounds, EMPTY};
use super::{build_subtree, longest_axis, median_partition, Columns, Item, Node};
use crate::domain::Communicator;
use std::ops::Range;

/// One rank's part: the particles in its slots, in slot order, with their global input
/// indices.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct Part {
    pub x: [Vec<f64>; 3],
    pub idx: Vec<u32>,
}

/// What a rank knows of the global tree after [`build_midpoint_in_parts`].
#[derive(Clone, Debug, PartialEq)]
pub struct TreeInParts {
    /// The top nodes (those whose slots span ranks, and the roots and leaves among them),
    /// known to every rank, and this rank's own subtrees: `(global pre-order index, node)`,
    /// ascending.
    pub nodes: Vec<(usize, Node)>,
    /// The particles now in this rank's slots, in tree order (`idx` is the global build's
    /// `order` over these slots).
    pub part: Part,
    /// Every rank's slots after the build: those given, unless a group was moved whole to
    /// one rank (see [`build_midpoint_in_parts`]'s `group_size`).
    pub slots: Vec<Range<usize>>,
    /// This rank's subtrees: the global pre-order index of each root and its number of
    /// nodes (the subtree's nodes are the indices `root..root + size`).
    pub roots: Vec<(usize, usize)>,
    /// The rank this is.
    pub rank: usize,
}

/// A node of the top tree while it is built.
#[derive(Clone, Copy, Debug)]
struct Top {
    start: usize,
    count: usize,
    bounds: Bounds,
    kind: Kind,
}

#[derive(Clone, Copy, Debug, PartialEq)]
enum Kind {
    /// Not decided yet (split at the next level).
    Open,
    /// Split; its children's indices in the top list.
    Split(usize, usize),
    /// A leaf whose slots span ranks.
    Leaf,
    /// A subtree within one rank's slots, built there.
    Local(usize),
}

/// The global midpoint tree over the particles that the ranks of `comm` hold: rank r holds
/// `part` in the global slots `slots[r]` (contiguous, in rank order, covering `0..n`). Every
/// rank must call it with the same `slots`, `leaf_size` and `group_size`.
///
/// With `group_size`, no group of the density solve ([`Node::is_group`]) is left spanning
/// ranks: such a node's particles all move to the rank holding its first slot, which
/// shifts the slot boundaries inside it (by fewer than `group_size` particles unless the
/// node is a leaf of coincident particles). A group solved in parts would search to
/// another radius, and so change its particles' sums' bits.
pub fn build_midpoint_in_parts(
    comm: &dyn Communicator,
    slots: &[Range<usize>],
    mut part: Part,
    leaf_size: usize,
    group_size: Option<usize>,
) -> TreeInParts {
    let leaf_size = leaf_size.max(1);
    let me = comm.rank();
    let mut slots = slots.to_vec();
    assert_eq!(part.idx.len(), slots[me].len(), "a part fills its slots");
    let n = slots.last().map_or(0, |s| s.end);
    // The root's tight bounds: a reduction of the parts' bounds.
    let (b, _, _) = local_bounds(&part, 0..part.idx.len(), None);
    let all = comm.all_gather(&[b.0, b.1].concat());
    let root = combine(all.chunks(6).map(<[f64]>::to_vec));
    let mut top = vec![Top {
        start: 0,
        count: n,
        bounds: root,
        kind: Kind::Open,
    }];
    if n == 0 {
        return TreeInParts {
            nodes: Vec::new(),
            part,
            slots,
            roots: Vec::new(),
            rank: me,
        };
    }
    classify(&mut top, 0, leaf_size, &slots);
    align(comm, &mut slots, &mut part, &mut top, 0, group_size);
    let mut level: Vec<usize> = (top[0].kind == Kind::Open)
        .then_some(0)
        .into_iter()
        .collect();
    while !level.is_empty() {
        let mine = slots[me].clone();
        let mut next = Vec::new();
        // Counts and bounds of both sides of each node's cut, reduced over the ranks.
        let cuts: Vec<(usize, f64)> = level
            .iter()
            .map(|&t| {
                let (lo, hi) = top[t].bounds;
                let axis = longest_axis(lo, hi).expect("open nodes have an extent");
                (axis, 0.5 * (lo[axis] + hi[axis]))
            })
            .collect();
        let mut mine_sides = Vec::new();
        for (&t, &(axis, cut)) in level.iter().zip(&cuts) {
            let r = overlap(&top[t], &mine);
            let (l, rt, nl) = local_bounds(&part, r, Some((axis, cut)));
            // [left lo, left hi, nl, right lo, right hi]
            mine_sides.extend(l.0.iter().chain(&l.1));
            mine_sides.push(nl as f64);
            mine_sides.extend(rt.0.iter().chain(&rt.1));
        }
        let width = 13 * level.len();
        let all = comm.all_gather(&mine_sides);
        let per_rank: Vec<&[f64]> = all.chunks(width.max(1)).collect();
        let mut swaps = Vec::new();
        let mut by_count = Vec::new();
        for (j, &t) in level.iter().enumerate() {
            let at = |r: &[f64]| r[13 * j..13 * j + 13].to_vec();
            let nl: usize = per_rank.iter().map(|r| r[13 * j + 6] as usize).sum();
            let left = combine(per_rank.iter().map(|r| at(r)[..6].to_vec()));
            let right = combine(per_rank.iter().map(|r| at(r)[7..13].to_vec()));
            if nl > 0 && nl < top[t].count {
                swaps.push((t, cuts[j], nl));
                let (s, c) = (top[t].start, top[t].count);
                push_children(&mut top, t, (s, nl, left), (s + nl, c - nl, right));
            } else {
                // Rounding put the cut on an extreme: split by count, as one process does.
                by_count.push((t, cuts[j].0));
            }
        }
        exchange_misplaced(comm, &slots, &mut part, &top, &swaps);
        for (t, axis) in by_count {
            let (l, r) = split_by_count(comm, &slots, &mut part, &top[t], axis);
            let s = top[t].start;
            push_children(&mut top, t, l_child(s, l), l_child(s + l.0, r));
        }
        for &t in &level {
            if let Kind::Split(a, b) = top[t].kind {
                for c in [a, b] {
                    classify(&mut top, c, leaf_size, &slots);
                    align(comm, &mut slots, &mut part, &mut top, c, group_size);
                    if top[c].kind == Kind::Open {
                        next.push(c);
                    }
                }
            }
        }
        level = next;
    }
    finish(comm, slots, part, &top, leaf_size)
}

/// After [`build_midpoint_in_parts`] from the slots `before`: the values of the particles
/// now in this rank's slots (`idx`, the tree in parts' `part.idx`: indices into the global
/// array of `before`), `width` each, as `pack(i, out)` wrote them on the rank that held
/// them (its part's `i`-th particle). The particles' other fields follow their positions
/// so: one all-to-all of the indices wanted, one of the values, each rank's answers in the
/// order asked.
pub fn fetch(
    comm: &dyn Communicator,
    before: &[Range<usize>],
    idx: &[u32],
    width: usize,
    pack: impl Fn(usize, &mut Vec<f64>),
) -> Vec<f64> {
    let holder = |i: usize| before.partition_point(|s| s.end <= i);
    let me = comm.rank();
    let start = before[me].start;
    // The particles that stay on this rank are packed here, not sent.
    let mut asks: Vec<Vec<f64>> = vec![Vec::new(); comm.size()];
    for &i in idx {
        let r = holder(i as usize);
        if r != me {
            asks[r].push(i as f64);
        }
    }
    let asked = comm.all_to_all(&asks);
    drop(asks);
    let answers: Vec<Vec<f64>> = asked
        .iter()
        .map(|m| {
            let mut out = Vec::with_capacity(m.len() * width);
            for &i in m {
                pack(i as usize - start, &mut out);
            }
            out
        })
        .collect();
    let got = comm.all_to_all(&answers);
    drop(answers);
    let mut at = vec![0usize; comm.size()];
    let mut out = Vec::with_capacity(idx.len() * width);
    for &i in idx {
        let r = holder(i as usize);
        if r == me {
            pack(i as usize - start, &mut out);
        } else {
            out.extend_from_slice(&got[r][at[r]..at[r] + width]);
            at[r] += width;
        }
    }
    out
}

/// The rank whose slots hold all of `a..b`, if one does.
fn owner(slots: &[Range<usize>], a: usize, b: usize) -> Option<usize> {
    slots.iter().position(|s| s.start <= a && b <= s.end)
}

/// With `group_size`: if top node `t` spans ranks and is a group, its particles move to
/// the rank of its first slot, which then builds it. Every rank takes the same decision
/// from the shared top nodes; the particles moved travel by one all-gather.
fn align(
    comm: &dyn Communicator,
    slots: &mut [Range<usize>],
    part: &mut Part,
    top: &mut [Top],
    t: usize,
    group_size: Option<usize>,
) {
    let Some(group) = group_size else {
        return;
    };
    let node = top[t];
    let (s, e) = (node.start, node.start + node.count);
    let is_group = match node.kind {
        Kind::Leaf => true,
        Kind::Open => node.count <= group,
        _ => false,
    };
    if !is_group {
        return;
    }
    let first = slots
        .iter()
        .position(|r| r.start <= s && s < r.end)
        .expect("a node's first slot has a rank");
    let me = comm.rank();
    // Rank q > first gives up the slots it holds of s..e: a prefix of its part.
    let give =
        |slots: &[Range<usize>], q: usize| slots[q].end.min(e).max(slots[q].start) - slots[q].start;
    let mut buf = Vec::new();
    if me > first {
        let k = give(slots, me);
        for i in 0..k {
            buf.extend([part.x[0][i], part.x[1][i], part.x[2][i], part.idx[i] as f64]);
        }
        for k_ in 0..3 {
            part.x[k_].drain(..k);
        }
        part.idx.drain(..k);
    }
    let all = comm.all_gather(&buf);
    if me == first {
        for c in all.chunks(4) {
            put_end(part, [c[0], c[1], c[2], c[3]]);
        }
    }
    for q in first + 1..slots.len() {
        let k = give(slots, q);
        slots[q].start += k;
    }
    slots[first].end = slots[first].end.max(e);
    top[t].kind = Kind::Local(first);
}

fn put_end(part: &mut Part, v: [f64; 4]) {
    for k in 0..3 {
        part.x[k].push(v[k]);
    }
    part.idx.push(v[3] as u32);
}

fn l_child(start: usize, (count, bounds): (usize, Bounds)) -> (usize, usize, Bounds) {
    (start, count, bounds)
}

fn push_children(
    top: &mut Vec<Top>,
    t: usize,
    l: (usize, usize, Bounds),
    r: (usize, usize, Bounds),
) {
    let child = |(start, count, bounds): (usize, usize, Bounds)| Top {
        start,
        count,
        bounds,
        kind: Kind::Open,
    };
    top.push(child(l));
    top.push(child(r));
    top[t].kind = Kind::Split(top.len() - 2, top.len() - 1);
}

/// A new node's kind: built by its rank if its slots are one rank's, a leaf if one process
/// would stop there, else open.
fn classify(top: &mut [Top], t: usize, leaf_size: usize, slots: &[Range<usize>]) {
    let node = top[t];
    top[t].kind = match owner(slots, node.start, node.start + node.count) {
        Some(r) => Kind::Local(r),
        None if node.count <= leaf_size => Kind::Leaf,
        None if longest_axis(node.bounds.0, node.bounds.1).is_none() => Kind::Leaf,
        None => Kind::Open,
    };
}

/// This rank's positions (local indices) among the slots of `node`.
fn overlap(node: &Top, mine: &Range<usize>) -> Range<usize> {
    let a = node.start.max(mine.start);
    let b = (node.start + node.count).min(mine.end).max(a);
    a - mine.start..b - mine.start
}

/// Bounds of the part's particles `r` (all on the left without a cut), as the split's
/// side pass grows them, with the left count.
fn local_bounds(
    part: &Part,
    r: Range<usize>,
    cut: Option<(usize, f64)>,
) -> (Bounds, Bounds, usize) {
    let (mut l, mut rt, mut nl) = (EMPTY, EMPTY, 0);
    for i in r {
        let p = [part.x[0][i], part.x[1][i], part.x[2][i]];
        match cut {
            Some((axis, c)) if !(p[axis] < c) => grow(&mut rt, p),
            _ => {
                grow(&mut l, p);
                nl += 1;
            }
        }
    }
    (l, rt, nl)
}

/// The union of the ranks' bounds `[lo, hi]`, with -0 made +0 as the one-process pass does.
fn combine(parts: impl Iterator<Item = Vec<f64>>) -> Bounds {
    let mut b = EMPTY;
    for p in parts {
        // A rank with none of the particles sends EMPTY, which changes nothing here.
        for k in 0..3 {
            b.0[k] = if p[k] < b.0[k] { p[k] } else { b.0[k] };
            b.1[k] = if p[3 + k] > b.1[k] { p[3 + k] } else { b.1[k] };
        }
    }
    (b.0.map(|v| v + 0.0), b.1.map(|v| v + 0.0))
}

/// The swaps of the splits `(node, (axis, cut), nl)`: the `t`-th misplaced particle of a
/// split's left part (in slot order over all ranks) trades places with the `t`-th of its
/// right part. The ranks' counts are all-gathered, so each rank knows where its misplaced
/// particles' partners are; the particles then go point to point (one all-to-all), each
/// to the rank whose slot it takes.
fn exchange_misplaced(
    comm: &dyn Communicator,
    slots: &[Range<usize>],
    part: &mut Part,
    top: &[Top],
    swaps: &[(usize, (usize, f64), usize)],
) {
    if swaps.is_empty() {
        return;
    }
    let (me, size) = (comm.rank(), comm.size());
    let mine = slots[me].clone();
    // Per split: this rank's misplaced local positions on the left and on the right.
    let lists: Vec<(Vec<usize>, Vec<usize>)> = swaps
        .iter()
        .map(|&(t, (axis, cut), nl)| {
            let node = &top[t];
            let left = overlap(&Top { count: nl, ..*node }, &mine);
            let right = overlap(
                &Top {
                    start: node.start + nl,
                    count: node.count - nl,
                    ..*node
                },
                &mine,
            );
            let x = &part.x[axis];
            (
                left.filter(|&i| !(x[i] < cut)).collect(),
                right.filter(|&i| x[i] < cut).collect(),
            )
        })
        .collect();
    let counts: Vec<f64> = lists
        .iter()
        .flat_map(|(l, r)| [l.len() as f64, r.len() as f64])
        .collect();
    let all = comm.all_gather(&counts);
    // prefix[j][side][r]: where rank r's misplaced particles start in split j's list.
    let prefix: Vec<[Vec<usize>; 2]> = (0..swaps.len())
        .map(|j| {
            std::array::from_fn(|side| {
                let mut p = vec![0usize; size + 1];
                for r in 0..size {
                    p[r + 1] = p[r] + all[r * 2 * swaps.len() + 2 * j + side] as usize;
                }
                p
            })
        })
        .collect();
    let holder = |p: &[usize], t: usize| p.partition_point(|&a| a <= t) - 1;
    assert!(
        prefix.iter().all(|p| p[0][size] == p[1][size]),
        "the two misplaced lists pair up"
    );
    // Each misplaced particle to the rank holding its partner: split by split, this
    // rank's left ones, then its right ones, each in list order.
    let mut send: Vec<Vec<f64>> = vec![Vec::new(); size];
    for (j, (l, r)) in lists.iter().enumerate() {
        for (side, list) in [l, r].into_iter().enumerate() {
            let other = &prefix[j][1 - side];
            for (q, &i) in list.iter().enumerate() {
                let t = prefix[j][side][me] + q;
                let to = holder(other, t);
                send[to].extend([part.x[0][i], part.x[1][i], part.x[2][i], part.idx[i] as f64]);
            }
        }
    }
    let got = comm.all_to_all(&send);
    let mut at = vec![0usize; size];
    let mut take = |from: usize| {
        let m = &got[from];
        let v = [
            m[at[from]],
            m[at[from] + 1],
            m[at[from] + 2],
            m[at[from] + 3],
        ];
        at[from] += 4;
        v
    };
    for (j, (l, r)) in lists.iter().enumerate() {
        // What each sender sent for split j: its left ones (for this rank's right slots)
        // before its right ones (for the left slots).
        for (q, &i) in r.iter().enumerate() {
            let t = prefix[j][1][me] + q;
            let v = take(holder(&prefix[j][0], t));
            put(part, i, v);
        }
        for (q, &i) in l.iter().enumerate() {
            let t = prefix[j][0][me] + q;
            let v = take(holder(&prefix[j][1], t));
            put(part, i, v);
        }
    }
    assert!(
        (0..size).all(|r| at[r] == got[r].len()),
        "every particle received has its slot"
    );
}

fn put(part: &mut Part, i: usize, v: [f64; 4]) {
    for k in 0..3 {
        part.x[k][i] = v[k];
    }
    part.idx[i] = v[3] as u32;
}

/// The one-process fallback of a split whose cut left one side empty: the node's particles
/// gathered, split at the median by [`median_partition`], each rank keeping its slots.
/// Returns the sides' counts and bounds.
fn split_by_count(
    comm: &dyn Communicator,
    slots: &[Range<usize>],
    part: &mut Part,
    node: &Top,
    axis: usize,
) -> ((usize, Bounds), (usize, Bounds)) {
    let mine = slots[comm.rank()].clone();
    let r = overlap(node, &mine);
    let mut buf = Vec::new();
    for i in r.clone() {
        buf.extend([part.x[0][i], part.x[1][i], part.x[2][i], part.idx[i] as f64]);
    }
    let all = comm.all_gather(&buf);
    let mut items: Vec<Item> = all
        .chunks(4)
        .map(|c| Item {
            x: [c[0], c[1], c[2]],
            idx: c[3] as u32,
        })
        .collect();
    let mid = median_partition(&mut items, axis);
    let offset = mine.start.max(node.start) - node.start;
    for (q, i) in r.enumerate() {
        let it = items[offset + q];
        put(part, i, [it.x[0], it.x[1], it.x[2], it.idx as f64]);
    }
    let (l, rt) = items.split_at(mid);
    (
        (mid, super::bounds(l)),
        (items.len() - mid, super::bounds(rt)),
    )
}

/// The local subtrees built, the top nodes numbered in pre-order from the subtrees' sizes.
fn finish(
    comm: &dyn Communicator,
    slots: Vec<Range<usize>>,
    mut part: Part,
    top: &[Top],
    leaf_size: usize,
) -> TreeInParts {
    let me = comm.rank();
    let mine = slots[me].clone();
    // This rank's subtrees, in top order.
    let mut built: Vec<(usize, Vec<Node>)> = Vec::new();
    for (t, node) in top.iter().enumerate() {
        if node.kind != Kind::Local(me) {
            continue;
        }
        let r = overlap(node, &mine);
        let mut order = vec![0usize; r.len()];
        let mut scratch = vec![0u32; r.len()];
        let [x0, x1, x2] = &mut part.x;
        let cols = Columns {
            x: [&mut x0[r.clone()], &mut x1[r.clone()], &mut x2[r.clone()]],
            idx: &mut part.idx[r.clone()],
            scratch: &mut scratch,
            order: &mut order,
            simd: super::simd::avx512(),
        };
        let nodes = build_subtree(cols, node.start, node.bounds.0, node.bounds.1, leaf_size);
        // The leaves wrote the tree order into `order`; the part takes it as its indices.
        for (q, i) in r.clone().enumerate() {
            part.idx[i] = order[q] as u32;
        }
        built.push((t, nodes));
    }
    let sizes: Vec<f64> = built.iter().map(|(_, v)| v.len() as f64).collect();
    let all = comm.all_gather(&sizes);
    // Every rank's subtree sizes in top order, rank by rank.
    let mut size = vec![1usize; top.len()];
    let mut at = 0;
    for r in 0..comm.size() {
        for (t, node) in top.iter().enumerate() {
            if node.kind == Kind::Local(r) {
                size[t] = all[at] as usize;
                at += 1;
            }
        }
    }
    // Subtree sizes of the top nodes, children before parents (children come later in top).
    for t in (0..top.len()).rev() {
        if let Kind::Split(a, b) = top[t].kind {
            size[t] = 1 + size[a] + size[b];
        }
    }
    let mut index = vec![0usize; top.len()];
    let mut stack = vec![(0usize, 0usize)];
    let mut nodes = Vec::new();
    while let Some((t, i)) = stack.pop() {
        index[t] = i;
        let node = &top[t];
        let right = match node.kind {
            Kind::Split(a, b) => {
                stack.push((b, i + 1 + size[a]));
                stack.push((a, i + 1));
                (i + 1 + size[a]) as u32
            }
            _ => 0,
        };
        if !matches!(node.kind, Kind::Local(_)) {
            nodes.push((
                i,
                Node {
                    lo: node.bounds.0,
                    hi: node.bounds.1,
                    start: node.start as u32,
                    count: node.count as u32,
                    right,
                    h_max: 0.0,
                },
            ));
        }
    }
    let mut roots = Vec::new();
    for (t, sub) in built {
        let base = index[t];
        roots.push((base, sub.len()));
        for (q, mut node) in sub.into_iter().enumerate() {
            if node.right != 0 {
                node.right += base as u32;
            }
            nodes.push((base + q, node));
        }
    }
    nodes.sort_by_key(|(i, _)| *i);
    TreeInParts {
        nodes,
        part,
        slots,
        roots,
        rank: me,
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::boundary::Boundary;
    use crate::domain::ThreadRanks;
    use crate::tree::{SplitRule, Tree};

    /// Every rank's nodes and tree order against the one-process build, for parts of
    /// several sizes, on a clustered set with duplicates (the by-count fallback).
    fn check(pos: &[[f64; 3]], ranks: usize, leaf_size: usize, group: Option<usize>) {
        let (tree, order) = Tree::build(pos, leaf_size, SplitRule::Midpoint, Boundary::Open);
        let n = pos.len();
        let slots = crate::domain::even_slots(n, ranks);
        let results: Vec<TreeInParts> = ThreadRanks::run(ranks, |comm| {
            let r = slots[comm.rank()].clone();
            let part = Part {
                x: std::array::from_fn(|k| pos[r.clone()].iter().map(|p| p[k]).collect()),
                idx: r.clone().map(|i| i as u32).collect(),
            };
            build_midpoint_in_parts(comm, &slots, part, leaf_size, group)
        });
        let mut seen = vec![false; tree.nodes.len()];
        // Every rank ends with the same slots, which cover 0..n in rank order; with groups
        // aligned, each nonempty rank's slots start at a group of the one-process tree.
        let slots = results[0].slots.clone();
        assert!(results.iter().all(|r| r.slots == slots));
        assert_eq!((slots[0].start, slots[ranks - 1].end), (0, n));
        assert!(slots.windows(2).all(|w| w[0].end == w[1].start));
        if let Some(g) = group {
            let starts = tree.group_starts(g);
            for s in slots.iter().filter(|s| !s.is_empty()) {
                assert!(
                    starts.binary_search(&s.start).is_ok(),
                    "{ranks} ranks: slots {s:?} cut a group"
                );
            }
            // A group is moved whole only where it spans a boundary: fewer than g slots.
            for (s, given) in slots.iter().zip(0..ranks) {
                let given = given * n / ranks;
                assert!(
                    s.start.abs_diff(given) < g.max(40),
                    "{ranks} ranks: {s:?} from {given}"
                );
            }
        } else {
            assert!((0..ranks).all(|r| slots[r].start == r * n / ranks));
        }
        for (r, res) in results.iter().enumerate() {
            let want: Vec<u32> = order[slots[r].clone()].iter().map(|&i| i as u32).collect();
            let bad: Vec<usize> = (0..want.len())
                .filter(|&q| res.part.idx[q] != want[q])
                .collect();
            assert!(bad.is_empty(), "{ranks} ranks, leaves of {leaf_size}: rank {r}'s tree order differs at slots {:?} of {:?}", bad.iter().map(|q| q + slots[r].start).collect::<Vec<_>>(), slots[r]);
            for (i, node) in &res.nodes {
                assert_eq!(node, &tree.nodes[*i], "{ranks} ranks: rank {r}, node {i}");
                seen[*i] = true;
            }
        }
        assert!(seen.iter().all(|&s| s), "{ranks} ranks: a node no rank has");
    }

    /// Every field of every particle arrives where the tree in parts put it, the same bits.
    #[test]
    fn the_particles_follow_their_positions_with_all_their_fields() {
        let (pos, vel, mass) = crate::ics::sphere::plummer(5000, 1.0, 1.0, 20.0, 11);
        let n = pos.len();
        let mut p = crate::Particles::from_state(pos, vel, mass);
        for i in 0..n {
            p.id[i] = (1u64 << 60) + 3 * i as u64;
            p.n_neighbours[i] = i as u32;
            p.u[i] = (i as f64).sqrt();
            p.alpha[i] = -(i as f64);
        }
        let (_, order) = Tree::build(&p.pos, 8, SplitRule::Midpoint, Boundary::Open);
        let mut want = p.clone();
        want.permute(&order);
        for ranks in [1, 2, 3, 5] {
            let before = crate::domain::even_slots(n, ranks);
            let got: Vec<(Range<usize>, crate::Particles)> = ThreadRanks::run(ranks, |comm| {
                let r = before[comm.rank()].clone();
                let part = Part {
                    x: std::array::from_fn(|k| p.pos[r.clone()].iter().map(|x| x[k]).collect()),
                    idx: r.clone().map(|i| i as u32).collect(),
                };
                let tip = build_midpoint_in_parts(comm, &before, part, 8, Some(32));
                let pack = |i: usize, out: &mut Vec<f64>| p.pack(r.start + i, out);
                let v = fetch(comm, &before, &tip.part.idx, crate::Particles::PACKED, pack);
                (
                    tip.slots[comm.rank()].clone(),
                    crate::Particles::from_packed(&v),
                )
            });
            for (slots, mine) in got {
                let mut v = Vec::new();
                for s in slots.clone() {
                    want.pack(s, &mut v);
                }
                assert_eq!(
                    mine,
                    crate::Particles::from_packed(&v),
                    "{ranks} ranks, {slots:?}"
                );
                // Field by field, not only through the packing.
                for (q, s) in slots.enumerate() {
                    assert_eq!(
                        (mine.id[q], mine.pos[q], mine.n_neighbours[q], mine.alpha[q]),
                        (want.id[s], want.pos[s], want.n_neighbours[s], want.alpha[s])
                    );
                }
            }
        }
    }

    #[test]
    fn the_tree_in_parts_is_the_tree_of_one_process() {
        let (mut pos, _, _) = crate::ics::sphere::plummer(3000, 1.0, 1.0, 100.0, 5);
        // Coincident particles: a node of them is a leaf; near-coincident ones make the cut
        // fall on an extreme.
        for i in 0..40 {
            pos[i] = [0.25, 0.25, 0.25];
            pos[100 + i] = [0.5, 0.5, 0.5 + i as f64 * 1e-17];
        }
        for ranks in [1, 2, 3, 5, 8] {
            for leaf in [1, 8, 12] {
                check(&pos, ranks, leaf, None);
                check(&pos, ranks, leaf, Some(32));
            }
        }
    }
}
