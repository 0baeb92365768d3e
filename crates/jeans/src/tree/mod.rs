//! Binary space-partitioning tree: each node splits its particles in two along
//! the longest side of their tight bounding box, at the midpoint (default) or at the median;
//! or, built bottom-up, the dendrogram of agglomerative clustering ([`cluster`]).
//! Cells follow the particles, not a global mesh. Nodes are stored in pre-order (left child
//! at `i + 1`), and the particles are renumbered into tree order so that every node owns a
//! contiguous range. The same tree serves the SPH neighbour search and (later) gravity.

use crate::boundary::Boundary;
use bounds::Bounds;

mod bounds;
pub mod cluster;
pub mod distributed;
pub mod essential;
mod simd;
pub mod walk;
pub use cluster::Dissimilarity;
pub use walk::PairVisitor;

/// How the tree is built: top-down bisection (a node chooses its splitting plane) or
/// bottom-up clustering.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Default)]
pub enum SplitRule {
    /// Midpoint of the longest side of the node's tight bounding box.
    #[default]
    Midpoint,
    /// Median particle along the longest side (balanced tree).
    Median,
    /// Agglomerative clustering under this dissimilarity (serial, O(N log N) queries).
    Cluster(Dissimilarity),
}

impl SplitRule {
    /// Every rule, in the order of [`SplitRule::NAMES`].
    pub const ALL: [SplitRule; 5] = [
        SplitRule::Midpoint,
        SplitRule::Median,
        SplitRule::Cluster(Dissimilarity::Centroid),
        SplitRule::Cluster(Dissimilarity::Ward),
        SplitRule::Cluster(Dissimilarity::Radius),
    ];
    /// The parameter-file names of [`SplitRule::ALL`].
    pub const NAMES: [&'static str; 5] = [
        "midpoint",
        "median",
        "cluster-centroid",
        "cluster-ward",
        "cluster-radius",
    ];

    pub fn from_name(s: &str) -> Option<Self> {
        let k = Self::NAMES.iter().position(|&n| n == s)?;
        Some(Self::ALL[k])
    }

    pub fn name(self) -> &'static str {
        let k = Self::ALL.iter().position(|&r| r == self).unwrap();
        Self::NAMES[k]
    }
}

/// One tree node: the tight bounding box of its particles and their range in tree order.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Node {
    pub lo: [f64; 3],
    pub hi: [f64; 3],
    pub start: u32,
    pub count: u32,
    /// Index of the right child; 0 for a leaf (the root is nobody's child). Left child is
    /// `self + 1`.
    pub right: u32,
    /// Largest smoothing length of the node's particles (set by [`Tree::update_h_max`]).
    pub h_max: f64,
}

impl Node {
    #[inline(always)]
    pub fn is_leaf(&self) -> bool {
        self.right == 0
    }
    /// Whether this node is one group of [`Tree::for_each_group`]: a leaf, or a node of at
    /// most `group_size` particles (the largest such nodes tile the particles).
    #[inline(always)]
    pub fn is_group(&self, group_size: usize) -> bool {
        self.is_leaf() || self.count as usize <= group_size
    }

    #[inline(always)]
    pub fn range(&self) -> std::ops::Range<usize> {
        self.start as usize..(self.start + self.count) as usize
    }
}

/// The tree over a particle set already permuted into tree order.
#[derive(Clone, Debug)]
pub struct Tree {
    pub nodes: Vec<Node>,
    /// Indices of the leaves in pre-order, i.e. in increasing particle order.
    pub leaves: Vec<u32>,
    pub boundary: Boundary,
    pub leaf_size: usize,
    /// Where this is one rank's part of a global tree ([`essential::Essential`]): each
    /// node's particle count in the global tree, which decides the groups (the nodes' own
    /// counts are of the particles this rank holds), and the flag a walk raises when it
    /// reaches a node whose particles this rank was not sent.
    pub part_of: Option<PartOf>,
}

/// See [`Tree::part_of`].
#[derive(Clone, Debug, Default)]
pub struct PartOf {
    pub global_count: Vec<u32>,
    /// Whether each node is a leaf of the global tree (a node known by its bounds alone
    /// is a leaf here whatever it is there).
    pub leaf: Vec<bool>,
    pub missing: std::sync::Arc<std::sync::atomic::AtomicBool>,
}

impl Tree {
    /// Whether node `i` is one group of [`Self::for_each_group`] ([`Node::is_group`] on the
    /// global tree's count where this tree is part of one).
    #[inline(always)]
    pub fn is_group(&self, i: usize, group_size: usize) -> bool {
        let n = &self.nodes[i];
        match &self.part_of {
            None => n.is_group(group_size),
            Some(g) => n.is_leaf() || g.global_count[i] as usize <= group_size,
        }
    }

    /// A walk reached leaf `i` within its search: if this rank holds none of a node the
    /// global tree has particles in, the walk's answer would be wrong; flag it.
    #[inline(always)]
    pub fn note_reached(&self, i: usize) {
        if self.incomplete(i) {
            self.flag_missing();
        }
    }

    /// Node `i`'s particle count in the global tree: what the walks' decisions read.
    #[inline(always)]
    pub fn walk_count(&self, i: usize) -> u32 {
        match &self.part_of {
            None => self.nodes[i].count,
            Some(g) => g.global_count[i],
        }
    }

    /// Whether this rank lacks some of node `i`'s particles.
    #[inline(always)]
    pub fn incomplete(&self, i: usize) -> bool {
        self.part_of
            .as_ref()
            .is_some_and(|g| self.nodes[i].count < g.global_count[i])
    }

    /// Whether node `i` is known by its bounds only: none of its particles or children here.
    #[inline(always)]
    pub fn pruned(&self, i: usize) -> bool {
        self.nodes[i].is_leaf() && self.nodes[i].count == 0 && self.incomplete(i)
    }

    /// Whether node `i` is a leaf of the global tree.
    #[inline(always)]
    pub fn global_leaf(&self, i: usize) -> bool {
        match &self.part_of {
            None => self.nodes[i].is_leaf(),
            Some(g) => g.leaf[i],
        }
    }

    pub(crate) fn flag_missing(&self) {
        if let Some(g) = &self.part_of {
            g.missing.store(true, std::sync::atomic::Ordering::Relaxed);
        }
    }
}

/// A subset of the particles (tree order), the active ones of a block time step, with the
/// prefix counts that answer "does node i hold any?" in O(1).
#[derive(Clone, Debug, Default)]
pub struct ActiveSet {
    pub mask: Vec<bool>,
    /// `prefix[k]`: active particles among the first k.
    prefix: Vec<u32>,
}

impl ActiveSet {
    pub fn new(mask: Vec<bool>) -> Self {
        let mut prefix = Vec::with_capacity(mask.len() + 1);
        let mut c = 0u32;
        prefix.push(0);
        for &m in &mask {
            c += m as u32;
            prefix.push(c);
        }
        ActiveSet { mask, prefix }
    }

    /// Active particles in all.
    pub fn count(&self) -> usize {
        self.prefix.last().copied().unwrap_or(0) as usize
    }

    /// Whether node `node` of `tree` (built over these particles) holds an active particle.
    #[inline(always)]
    pub fn any_in(&self, tree: &Tree, node: usize) -> bool {
        let n = &tree.nodes[node];
        self.prefix[(n.start + n.count) as usize] > self.prefix[n.start as usize]
    }
}

/// Default maximum particles per leaf (the SPH search's groups build on it; the FMM takes
/// nodes of up to `gravity::fmm::DEFAULT_FMM_LEAF` particles as its leaves): 12 keeps the
/// SPH gather lists short.
pub const DEFAULT_LEAF_SIZE: usize = 12;

/// Below this many particles a subtree is built on one thread.
const PARALLEL_CUTOFF: usize = 8192;

#[derive(Clone, Copy)]
struct Item {
    x: [f64; 3],
    idx: u32,
}

impl Tree {
    /// Builds the tree over `pos` and returns it with the permutation `order` such that tree
    /// position `i` holds input particle `order[i]`. Apply it to the particle set with
    /// [`crate::Particles::permute`] before using the tree. O(N log N), parallel by subtrees,
    /// and deterministic: the result does not depend on the number of threads. The clustering
    /// rules weigh every particle the same here; [`Tree::build_with_masses`] weighs them by
    /// mass.
    pub fn build(
        pos: &[[f64; 3]],
        leaf_size: usize,
        split: SplitRule,
        boundary: Boundary,
    ) -> (Tree, Vec<usize>) {
        Self::build_with_masses(pos, &[], leaf_size, split, boundary)
    }

    /// As [`Tree::build`], with the particle masses that the clustering rules weigh centres
    /// of mass and Ward's criterion by (the bisection rules ignore them).
    pub fn build_with_masses(
        pos: &[[f64; 3]],
        mass: &[f64],
        leaf_size: usize,
        split: SplitRule,
        boundary: Boundary,
    ) -> (Tree, Vec<usize>) {
        assert!(pos.len() < u32::MAX as usize, "tree indices are u32");
        let leaf_size = leaf_size.max(1);
        if let SplitRule::Cluster(kind) = split {
            let (tree, order, _) = cluster::build(pos, mass, leaf_size, kind, boundary);
            return (tree, order);
        }
        let empty = || {
            vec![Node {
                lo: [0.0; 3],
                hi: [0.0; 3],
                start: 0,
                count: 0,
                right: 0,
                h_max: 0.0,
            }]
        };
        let (nodes, order) = if split == SplitRule::Midpoint {
            build_midpoint(pos, leaf_size, simd::avx512())
        } else {
            let mut items: Vec<Item> = pos
                .iter()
                .enumerate()
                .map(|(i, &x)| Item { x, idx: i as u32 })
                .collect();
            let nodes = if items.is_empty() {
                Vec::new()
            } else {
                let (lo, hi) = bounds(&items);
                build_subtree(&mut items[..], 0, lo, hi, leaf_size)
            };
            (nodes, items.iter().map(|it| it.idx as usize).collect())
        };
        let nodes = if nodes.is_empty() { empty() } else { nodes };
        let leaves = nodes
            .iter()
            .enumerate()
            .filter(|(_, n)| n.is_leaf())
            .map(|(i, _)| i as u32)
            .collect();
        (
            Tree {
                nodes,
                leaves,
                boundary,
                leaf_size,
                part_of: None,
            },
            order,
        )
    }

    pub fn root(&self) -> &Node {
        &self.nodes[0]
    }

    /// Recomputes every node's `h_max` from smoothing lengths in tree order (bottom-up:
    /// in reverse pre-order children come before parents).
    pub fn update_h_max(&mut self, h: &[f64]) {
        for i in (0..self.nodes.len()).rev() {
            let n = self.nodes[i];
            let hm = if n.is_leaf() {
                h[n.range()].iter().fold(0.0f64, |a, &b| a.max(b))
            } else {
                self.nodes[i + 1]
                    .h_max
                    .max(self.nodes[n.right as usize].h_max)
            };
            self.nodes[i].h_max = hm;
        }
    }

    /// Calls `f(scratch, node, out)` for every *group*, in parallel: the largest nodes of at
    /// most `group_size` particles (or leaves), which tile the particles in order; `out` is
    /// the part of `out_all` (one entry per particle, tree order) that belongs to the group.
    /// Subtrees are split across threads with `rayon::join` down to about
    /// `PARALLEL_CUTOFF / 4` particles, each task with one `scratch` from `init`: no
    /// allocation per group, no collection afterwards, and the result independent of the
    /// thread count.
    pub fn for_each_group<T: Send, S>(
        &self,
        group_size: usize,
        out_all: &mut [T],
        init: &(impl Fn() -> S + Sync),
        f: &(impl Fn(&mut S, usize, &mut [T]) + Sync),
    ) {
        assert_eq!(out_all.len(), self.root().count as usize);
        if out_all.is_empty() {
            return;
        }
        self.groups_rec(0, group_size, out_all, init, f);
    }

    fn groups_rec<T: Send, S>(
        &self,
        i: usize,
        group: usize,
        out: &mut [T],
        init: &(impl Fn() -> S + Sync),
        f: &(impl Fn(&mut S, usize, &mut [T]) + Sync),
    ) {
        let n = &self.nodes[i];
        if n.is_leaf() || (n.count as usize) <= PARALLEL_CUTOFF / 4 {
            let mut scratch = init();
            self.groups_serial(i, group, out, &mut scratch, f);
            return;
        }
        let left = &self.nodes[i + 1];
        let (lo, hi) = out.split_at_mut(left.count as usize);
        rayon::join(
            || self.groups_rec(i + 1, group, lo, init, f),
            || self.groups_rec(n.right as usize, group, hi, init, f),
        );
    }

    fn groups_serial<T, S>(
        &self,
        i: usize,
        group: usize,
        out: &mut [T],
        scratch: &mut S,
        f: &impl Fn(&mut S, usize, &mut [T]),
    ) {
        let n = &self.nodes[i];
        if self.is_group(i, group) {
            f(scratch, i, out);
            return;
        }
        let left = &self.nodes[i + 1];
        let (lo, hi) = out.split_at_mut(left.count as usize);
        self.groups_serial(i + 1, group, lo, scratch, f);
        self.groups_serial(n.right as usize, group, hi, scratch, f);
    }

    /// The first particle of every group of [`Self::for_each_group`] (`group_size`), in
    /// order, and the particle count at the end.
    pub fn group_starts(&self, group_size: usize) -> Vec<usize> {
        let mut starts = Vec::new();
        let mut stack = vec![0usize];
        while let Some(i) = stack.pop() {
            let Some(n) = self.nodes.get(i) else {
                continue;
            };
            if self.is_group(i, group_size) {
                starts.push(n.start as usize);
            } else {
                stack.push(n.right as usize);
                stack.push(i + 1);
            }
        }
        starts.push(self.nodes.first().map_or(0, |r| r.count as usize));
        starts
    }

    /// Checks the structural invariants (used by tests): ranges partition the particles,
    /// boxes contain their particles and their children, leaves are small enough.
    pub fn validate(&self, pos: &[[f64; 3]]) -> Result<(), String> {
        let mut seen = vec![0u32; pos.len()];
        for (i, n) in self.nodes.iter().enumerate() {
            for p in n.range() {
                for k in 0..3 {
                    if pos[p][k] < n.lo[k] || pos[p][k] > n.hi[k] {
                        return Err(format!("particle {p} outside node {i}"));
                    }
                }
            }
            if n.is_leaf() {
                for p in n.range() {
                    seen[p] += 1;
                }
                if n.count as usize > self.leaf_size && !coincident(&pos[n.range()]) {
                    return Err(format!(
                        "leaf {i} has {} > {} particles",
                        n.count, self.leaf_size
                    ));
                }
            } else {
                let (l, r) = (&self.nodes[i + 1], &self.nodes[n.right as usize]);
                if l.start != n.start
                    || l.start + l.count != r.start
                    || r.start + r.count != n.start + n.count
                {
                    return Err(format!("children of node {i} do not split its range"));
                }
                if l.count == 0 || r.count == 0 {
                    return Err(format!("node {i} has an empty child"));
                }
            }
        }
        if let Some(p) = seen.iter().position(|&c| c != 1) {
            return Err(format!("particle {p} is in {} leaves", seen[p]));
        }
        Ok(())
    }
}

fn coincident(pos: &[[f64; 3]]) -> bool {
    pos.iter().all(|p| *p == pos[0])
}

fn bounds(items: &[Item]) -> ([f64; 3], [f64; 3]) {
    let mut lo = [f64::INFINITY; 3];
    let mut hi = [f64::NEG_INFINITY; 3];
    for it in items {
        for k in 0..3 {
            lo[k] = lo[k].min(it.x[k]);
            hi[k] = hi[k].max(it.x[k]);
        }
    }
    (lo, hi)
}

/// The particles of one node during a top-down build: split in place (`&mut [Item]`) or
/// from one buffer into the other ([`Columns`]).
trait Bisect: Sized + Send {
    fn len(&self) -> usize;
    /// Splits the particles (tight bounds `lo..hi`) in two along the longest side; returns
    /// both parts, in order, with their tight bounds, or gives them back if all coincide.
    fn bisect(self, lo: [f64; 3], hi: [f64; 3]) -> Result<(Self, Bounds, Self, Bounds), Self>;
    /// Called once for every leaf.
    fn leaf(self);
}

impl Bisect for &mut [Item] {
    fn len(&self) -> usize {
        <[Item]>::len(self)
    }
    fn bisect(self, lo: [f64; 3], hi: [f64; 3]) -> Result<(Self, Bounds, Self, Bounds), Self> {
        let Some(axis) = longest_axis(lo, hi) else {
            return Err(self);
        };
        let mid = median_partition(self, axis);
        let (l, r) = self.split_at_mut(mid);
        let (lb, rb) = (bounds(l), bounds(r));
        Ok((l, lb, r, rb))
    }
    fn leaf(self) {}
}

/// A node's particles by coordinate and input index, and as much scratch room for the
/// split's lists of misplaced particles. A midpoint split swaps the particles on the wrong
/// side of the split position pairwise, in place: a step's rebuild over particles that
/// moved a little since the last tree moves only the few that crossed a cut. A leaf writes
/// its indices into its range of the tree order.
struct Columns<'a> {
    x: [&'a mut [f64]; 3],
    idx: &'a mut [u32],
    scratch: &'a mut [u32],
    order: &'a mut [usize],
    simd: bool,
}

impl<'a> Columns<'a> {
    fn split_at(self, mid: usize) -> (Columns<'a>, Columns<'a>) {
        let [a, b, c] = self.x.map(|c| c.split_at_mut(mid));
        let (il, ir) = self.idx.split_at_mut(mid);
        let (sl, sr) = self.scratch.split_at_mut(mid);
        let (ol, or) = self.order.split_at_mut(mid);
        let simd = self.simd;
        (
            Columns {
                x: [a.0, b.0, c.0],
                idx: il,
                scratch: sl,
                order: ol,
                simd,
            },
            Columns {
                x: [a.1, b.1, c.1],
                idx: ir,
                scratch: sr,
                order: or,
                simd,
            },
        )
    }
}

impl Bisect for Columns<'_> {
    fn len(&self) -> usize {
        self.idx.len()
    }
    fn bisect(self, lo: [f64; 3], hi: [f64; 3]) -> Result<(Self, Bounds, Self, Bounds), Self> {
        let Some(axis) = longest_axis(lo, hi) else {
            return Err(self);
        };
        let n = self.len();
        let cut = 0.5 * (lo[axis] + hi[axis]);
        let mut me = self;
        let x = [&*me.x[0], &*me.x[1], &*me.x[2]];
        let sides = simd::side_bounds(x, axis, cut, me.simd);
        let nl = sides.nl;
        let (mid, lb, rb) = if nl > 0 && nl < n {
            if !sides.in_order {
                let k = simd::misplaced(x[axis], cut, nl, me.scratch, me.simd);
                for t in 0..k {
                    let (a, b) = (me.scratch[t] as usize, me.scratch[nl + t] as usize);
                    for c in me.x.iter_mut() {
                        c.swap(a, b);
                    }
                    me.idx.swap(a, b);
                }
            }
            (nl, sides.left, sides.right)
        } else {
            // Rounding put the cut on an extreme (both sides are non-empty otherwise, as
            // the bounds are tight and the extent > 0): split by count.
            let mut items: Vec<Item> = (0..n)
                .map(|i| Item {
                    x: [x[0][i], x[1][i], x[2][i]],
                    idx: me.idx[i],
                })
                .collect();
            let mid = median_partition(&mut items, axis);
            for (i, it) in items.iter().enumerate() {
                for k in 0..3 {
                    me.x[k][i] = it.x[k];
                }
                me.idx[i] = it.idx;
            }
            (mid, bounds(&items[..mid]), bounds(&items[mid..]))
        };
        let (l, r) = me.split_at(mid);
        Ok((l, lb, r, rb))
    }
    fn leaf(self) {
        for (o, &i) in self.order.iter_mut().zip(self.idx.iter()) {
            *o = i as usize;
        }
    }
}

/// The midpoint tree over `pos` by [`Columns`]: its nodes and the tree order.
fn build_midpoint(pos: &[[f64; 3]], leaf_size: usize, simd: bool) -> (Vec<Node>, Vec<usize>) {
    let n = pos.len();
    let mut order = vec![0usize; n];
    if n == 0 {
        return (Vec::new(), order);
    }
    let mut x: [Vec<f64>; 3] = std::array::from_fn(|k| pos.iter().map(|p| p[k]).collect());
    let mut idx: Vec<u32> = (0..n as u32).collect();
    let mut scratch = vec![0u32; n];
    let (lo, hi) = {
        let x = [&x[0][..], &x[1][..], &x[2][..]];
        simd::side_bounds(x, 0, f64::INFINITY, simd).left
    };
    let [x0, x1, x2] = &mut x;
    let root = Columns {
        x: [x0, x1, x2],
        idx: &mut idx,
        scratch: &mut scratch,
        order: &mut order,
        simd,
    };
    let (pieces, total) = build_pieces(root, 0, lo, hi, leaf_size);
    // The coordinate columns and index buffers are freed before the pieces are joined, which
    // holds the nodes twice: beside them it was the tree build's peak, 32 bytes a particle
    // above what is left (issue 27).
    drop((x, idx, scratch));
    (join_pieces(pieces, total), order)
}

/// Builds the subtree over `items` (tight bounds `lo..hi`), whose first particle has global
/// index `offset`; returns its nodes in pre-order with child indices relative to the subtree.
fn build_subtree<B: Bisect>(
    items: B,
    offset: usize,
    lo: [f64; 3],
    hi: [f64; 3],
    leaf_size: usize,
) -> Vec<Node> {
    let (pieces, total) = build_pieces(items, offset, lo, hi, leaf_size);
    join_pieces(pieces, total)
}

/// [`build_pieces`]'s pieces (`total` nodes) as one pre-order array, `right` made relative
/// to the subtree's root.
fn join_pieces(pieces: Vec<Vec<Node>>, total: usize) -> Vec<Node> {
    let mut nodes = Vec::with_capacity(total);
    for p in pieces {
        nodes.extend_from_slice(&p);
    }
    for (g, n) in nodes.iter_mut().enumerate() {
        if n.right != 0 {
            n.right += g as u32;
        }
    }
    nodes
}

/// The subtree's nodes in pre-order as consecutive pieces (one per serial subtree and one
/// per node above them), with `right` relative to the node itself, so that pieces join
/// without renumbering.
fn build_pieces<B: Bisect>(
    items: B,
    offset: usize,
    lo: [f64; 3],
    hi: [f64; 3],
    leaf_size: usize,
) -> (Vec<Vec<Node>>, usize) {
    let len = items.len();
    if len <= PARALLEL_CUTOFF {
        let mut nodes = Vec::with_capacity(2 * len / leaf_size.max(1) + 1);
        build_serial(items, offset, lo, hi, leaf_size, &mut nodes);
        let len = nodes.len();
        return (vec![nodes], len);
    }
    let node = Node {
        lo,
        hi,
        start: offset as u32,
        count: len as u32,
        right: 0,
        h_max: 0.0,
    };
    let (left_items, left_box, right_items, right_box) = match items.bisect(lo, hi) {
        Ok(parts) => parts,
        Err(items) => {
            items.leaf();
            return (vec![vec![node]], 1);
        }
    };
    let mid = left_items.len();
    let ((left, nl), (right, nr)) = rayon::join(
        || build_pieces(left_items, offset, left_box.0, left_box.1, leaf_size),
        || {
            build_pieces(
                right_items,
                offset + mid,
                right_box.0,
                right_box.1,
                leaf_size,
            )
        },
    );
    let mut pieces = Vec::with_capacity(1 + left.len() + right.len());
    pieces.push(vec![Node {
        right: 1 + nl as u32,
        ..node
    }]);
    pieces.extend(left);
    pieces.extend(right);
    (pieces, 1 + nl + nr)
}

fn build_serial<B: Bisect>(
    items: B,
    offset: usize,
    lo: [f64; 3],
    hi: [f64; 3],
    leaf_size: usize,
    nodes: &mut Vec<Node>,
) {
    let me = nodes.len();
    let len = items.len();
    nodes.push(Node {
        lo,
        hi,
        start: offset as u32,
        count: len as u32,
        right: 0,
        h_max: 0.0,
    });
    if len <= leaf_size {
        items.leaf();
        return;
    }
    let (left_items, left_box, right_items, right_box) = match items.bisect(lo, hi) {
        Ok(parts) => parts,
        Err(items) => {
            items.leaf();
            return;
        }
    };
    let mid = left_items.len();
    build_serial(left_items, offset, left_box.0, left_box.1, leaf_size, nodes);
    nodes[me].right = (nodes.len() - me) as u32;
    build_serial(
        right_items,
        offset + mid,
        right_box.0,
        right_box.1,
        leaf_size,
        nodes,
    );
}

/// The longest side of `lo..hi`, or `None` if the box is a point (all particles coincide).
fn longest_axis(lo: [f64; 3], hi: [f64; 3]) -> Option<usize> {
    let ext = [hi[0] - lo[0], hi[1] - lo[1], hi[2] - lo[2]];
    let axis = if ext[0] >= ext[1] && ext[0] >= ext[2] {
        0
    } else if ext[1] >= ext[2] {
        1
    } else {
        2
    };
    (ext[axis] > 0.0).then_some(axis)
}

fn median_partition(items: &mut [Item], axis: usize) -> usize {
    let mid = items.len() / 2;
    // Ties broken by original index so that the result is fully determined.
    items.select_nth_unstable_by(mid, |a, b| {
        a.x[axis].total_cmp(&b.x[axis]).then(a.idx.cmp(&b.idx))
    });
    mid
}

#[cfg(test)]
mod tests {
    use super::bounds::{grow, EMPTY};
    use super::*;
    use crate::ics::random::SplitMix64;

    fn clustered(n: usize, seed: u64) -> Vec<[f64; 3]> {
        let mut rng = SplitMix64::new(seed);
        (0..n)
            .map(|i| {
                let c = [(i % 3) as f64, 0.5 * (i % 2) as f64, 0.0];
                let s = 0.01 + 0.3 * rng.next_f64().powi(4);
                let g = rng.gaussian3();
                [c[0] + s * g[0], c[1] + s * g[1], c[2] + s * g[2]]
            })
            .collect()
    }

    #[test]
    fn tree_is_valid_for_both_rules() {
        for split in [SplitRule::Midpoint, SplitRule::Median] {
            for &n in &[1usize, 2, 7, 100, 20_000] {
                let pos = clustered(n, 7);
                let (tree, order) = Tree::build(&pos, 8, split, Boundary::Open);
                let tpos: Vec<_> = order.iter().map(|&i| pos[i]).collect();
                tree.validate(&tpos).unwrap();
                let mut sorted = order.clone();
                sorted.sort();
                assert_eq!(sorted, (0..n).collect::<Vec<_>>());
            }
        }
    }

    /// The midpoint tree built the obvious way, as the builders' reference: each node's
    /// `nl` particles with `x < cut` go to its first nl places, the k-th misplaced one
    /// (going right, among the first nl) trading places with the k-th misplaced one among
    /// the others. Returns the nodes in pre-order (with absolute `right`) and the tree
    /// order.
    fn reference_midpoint(pos: &[[f64; 3]], leaf_size: usize) -> (Vec<Node>, Vec<usize>) {
        fn rec(
            pos: &[[f64; 3]],
            ids: Vec<usize>,
            start: usize,
            leaf: usize,
            nodes: &mut Vec<Node>,
            order: &mut Vec<usize>,
        ) {
            let mut b = EMPTY;
            for &i in &ids {
                grow(&mut b, pos[i]);
            }
            let me = nodes.len();
            nodes.push(Node {
                lo: b.0,
                hi: b.1,
                start: start as u32,
                count: ids.len() as u32,
                right: 0,
                h_max: 0.0,
            });
            let axis = match longest_axis(b.0, b.1) {
                Some(a) if ids.len() > leaf => a,
                _ => {
                    order.extend(&ids);
                    return;
                }
            };
            let cut = 0.5 * (b.0[axis] + b.1[axis]);
            let mut ids = ids;
            swap_misplaced(&mut ids, |i| pos[i][axis] < cut);
            let nl = ids.iter().filter(|&&i| pos[i][axis] < cut).count();
            assert!(
                nl > 0 && nl < ids.len(),
                "test data hit the split-by-count fallback"
            );
            let r = ids.split_off(nl);
            let l = ids;
            rec(pos, l, start, leaf, nodes, order);
            nodes[me].right = nodes.len() as u32;
            rec(pos, r, start + nl, leaf, nodes, order);
        }
        let (mut nodes, mut order) = (Vec::new(), Vec::new());
        rec(
            pos,
            (0..pos.len()).collect(),
            0,
            leaf_size,
            &mut nodes,
            &mut order,
        );
        (nodes, order)
    }

    /// The reference partition: the k-th particle among the first nl that goes right
    /// trades places with the k-th among the others that goes left.
    fn swap_misplaced<T: Copy>(ids: &mut [T], left: impl Fn(T) -> bool) {
        let nl = ids.iter().filter(|&&i| left(i)).count();
        let wrong_l: Vec<usize> = (0..nl).filter(|&p| !left(ids[p])).collect();
        let wrong_r: Vec<usize> = (nl..ids.len()).filter(|&p| left(ids[p])).collect();
        assert_eq!(wrong_l.len(), wrong_r.len());
        for (&a, &b) in wrong_l.iter().zip(&wrong_r) {
            ids.swap(a, b);
        }
    }

    /// Both partition paths (portable and, where the CPU has it, AVX-512) build exactly the
    /// reference tree: the same nodes, bounds bit for bit, and the same tree order,
    /// on one and two threads, above and below the parallel cut-off, with lengths that
    /// leave every remainder of 8.
    #[test]
    fn midpoint_build_matches_the_reference_on_every_path() {
        let paths: &[bool] = if simd::avx512() {
            &[false, true]
        } else {
            &[false]
        };
        for (n, leaf) in [
            (1usize, 8usize),
            (9, 1),
            (13, 4),
            (1000, 12),
            (30_001, 12),
            (70_000, 7),
        ] {
            let mut pos = clustered(n, 5 + n as u64);
            // A signed zero and a repeated position.
            if n > 3 {
                pos[1] = [-0.0, 0.0, -0.0];
                pos[2] = pos[0];
            }
            let (ref_nodes, ref_order) = reference_midpoint(&pos, leaf);
            for &simd in paths {
                for threads in [1, 2] {
                    let pool = rayon::ThreadPoolBuilder::new()
                        .num_threads(threads)
                        .build()
                        .unwrap();
                    let (nodes, order) = pool.install(|| build_midpoint(&pos, leaf, simd));
                    assert_eq!(order, ref_order, "n {n}, simd {simd}, {threads} threads");
                    assert_eq!(nodes.len(), ref_nodes.len());
                    for (a, b) in nodes.iter().zip(&ref_nodes) {
                        assert_eq!((a.start, a.count, a.right), (b.start, b.count, b.right));
                        let bits = |v: [f64; 3]| v.map(f64::to_bits);
                        // +0 in the built bounds where the reference may hold -0.
                        assert_eq!(bits(a.lo), bits(b.lo.map(|v| v + 0.0)));
                        assert_eq!(bits(a.hi), bits(b.hi.map(|v| v + 0.0)));
                    }
                    // A rebuild over the particles in tree order (where nothing moves)
                    // keeps that order and the nodes.
                    let tpos: Vec<[f64; 3]> = order.iter().map(|&i| pos[i]).collect();
                    let (renodes, reorder) = pool.install(|| build_midpoint(&tpos, leaf, simd));
                    assert!(reorder.iter().enumerate().all(|(k, &i)| k == i));
                    assert_eq!(renodes, nodes);
                }
            }
        }
    }

    /// Two positions one ulp apart along x: the midpoint 1 + ulp/2 rounds (to even) onto the
    /// lower one, so no particle lies left of the cut and the split falls back to the
    /// median by count. The tree must still split them, the lower positions first, into
    /// two coincident halves (leaves over the leaf size are allowed only when coincident),
    /// the same on every path and thread count.
    #[test]
    fn midpoint_cut_on_an_extreme_splits_by_count() {
        let (a, b) = (1.0f64, f64::from_bits(1.0f64.to_bits() + 1));
        assert_eq!(
            0.5 * (a + b),
            a,
            "the cut must round onto the lower position"
        );
        let n = 50;
        let pos: Vec<[f64; 3]> = (0..n)
            .map(|i| [if i % 2 == 0 { b } else { a }, 0.5, 0.5])
            .collect();
        let paths: &[bool] = if simd::avx512() {
            &[false, true]
        } else {
            &[false]
        };
        let tree = Tree::build(&pos, 8, SplitRule::Midpoint, Boundary::Open).0;
        let mut first = None;
        for &simd in paths {
            for threads in [1, 2] {
                let pool = rayon::ThreadPoolBuilder::new()
                    .num_threads(threads)
                    .build()
                    .unwrap();
                let (nodes, order) = pool.install(|| build_midpoint(&pos, 8, simd));
                assert_eq!(nodes.len(), 3, "one split into two coincident leaves");
                assert_eq!((nodes[1].count, nodes[2].count), (25, 25));
                assert_eq!((nodes[1].hi[0], nodes[2].lo[0]), (a, b));
                let tpos: Vec<[f64; 3]> = order.iter().map(|&i| pos[i]).collect();
                assert!(tpos[..25].iter().all(|x| x[0] == a));
                let mut sorted = order.clone();
                sorted.sort();
                assert_eq!(sorted, (0..n).collect::<Vec<_>>());
                tree.validate(&tpos).unwrap();
                match &first {
                    None => first = Some((nodes, order)),
                    Some(f) => assert_eq!(f, &(nodes, order), "simd {simd}, {threads} threads"),
                }
            }
        }
    }

    /// The two passes on their own: counts, bounds and the misplaced lists against scalar
    /// filtering, for every length up to 40 and cuts that put 0..=n particles left,
    /// NaN coordinates included (they go right and stay out of the bounds).
    #[test]
    fn partition_passes_match_filtering() {
        let paths: &[bool] = if simd::avx512() {
            &[false, true]
        } else {
            &[false]
        };
        let mut rng = SplitMix64::new(99);
        for n in 0..40usize {
            let mut x: [Vec<f64>; 3] =
                std::array::from_fn(|_| (0..n).map(|_| rng.next_f64()).collect());
            if n % 3 == 0 {
                // Sorted along the cut axis: already partitioned for every cut.
                x[0].sort_by(f64::total_cmp);
            } else if n > 5 {
                x[0][3] = f64::NAN;
                x[2][5] = f64::NAN;
            }
            for cut in [-1.0, 0.25, 0.5, 0.9, 2.0] {
                let left: Vec<usize> = (0..n).filter(|&i| x[0][i] < cut).collect();
                let right: Vec<usize> = (0..n).filter(|&i| !(x[0][i] < cut)).collect();
                let bound = |ids: &[usize]| {
                    let mut b = EMPTY;
                    for &i in ids {
                        grow(&mut b, [x[0][i], x[1][i], x[2][i]]);
                    }
                    b
                };
                for &simd in paths {
                    let cols = [&x[0][..], &x[1][..], &x[2][..]];
                    let sides = simd::side_bounds(cols, 0, cut, simd);
                    let nl = sides.nl;
                    assert_eq!(nl, left.len());
                    assert_eq!(
                        sides.in_order,
                        left.iter().enumerate().all(|(k, &i)| k == i)
                    );
                    assert_eq!(
                        (sides.left, sides.right),
                        (bound(&left), bound(&right)),
                        "n {n} cut {cut} simd {simd}"
                    );
                    let mut out = vec![u32::MAX; n];
                    let k = simd::misplaced(&x[0], cut, nl, &mut out, simd);
                    let wrong_l: Vec<u32> = (0..nl as u32)
                        .filter(|&p| !(x[0][p as usize] < cut))
                        .collect();
                    let wrong_r: Vec<u32> = (nl as u32..n as u32)
                        .filter(|&p| x[0][p as usize] < cut)
                        .collect();
                    assert_eq!(&out[..k], &wrong_l[..], "n {n} cut {cut} simd {simd}");
                    assert_eq!(&out[nl..nl + k], &wrong_r[..]);
                    // Swapping them partitions.
                    let mut ids: Vec<usize> = (0..n).collect();
                    for t in 0..k {
                        ids.swap(out[t] as usize, out[nl + t] as usize);
                    }
                    assert!(ids
                        .iter()
                        .enumerate()
                        .all(|(p, &i)| (x[0][i] < cut) == (p < nl)));
                }
            }
        }
    }

    #[test]
    fn every_rule_name_round_trips() {
        for (rule, name) in SplitRule::ALL.iter().zip(SplitRule::NAMES) {
            assert_eq!(SplitRule::from_name(name), Some(*rule));
            assert_eq!(rule.name(), name);
        }
        assert_eq!(SplitRule::from_name("cluster"), None);
    }

    #[test]
    fn coincident_particles_terminate() {
        let pos = vec![[0.5; 3]; 100];
        for split in SplitRule::ALL {
            let (tree, order) = Tree::build(&pos, 8, split, Boundary::Open);
            tree.validate(&order.iter().map(|&i| pos[i]).collect::<Vec<_>>())
                .unwrap();
        }
    }

    #[test]
    fn build_is_independent_of_thread_count() {
        let pos = clustered(50_000, 3);
        let one = rayon::ThreadPoolBuilder::new()
            .num_threads(1)
            .build()
            .unwrap();
        let two = rayon::ThreadPoolBuilder::new()
            .num_threads(2)
            .build()
            .unwrap();
        let (a, oa) = one.install(|| Tree::build(&pos, 8, SplitRule::Midpoint, Boundary::Open));
        let (b, ob) = two.install(|| Tree::build(&pos, 8, SplitRule::Midpoint, Boundary::Open));
        assert_eq!(oa, ob);
        assert_eq!(a.nodes, b.nodes);
    }

    #[test]
    fn h_max_is_the_maximum_over_each_node() {
        let pos = clustered(5000, 11);
        let (mut tree, order) = Tree::build(&pos, 8, SplitRule::Midpoint, Boundary::Open);
        let h: Vec<f64> = order
            .iter()
            .map(|&i| 0.01 + (i % 97) as f64 * 1e-3)
            .collect();
        tree.update_h_max(&h);
        for n in &tree.nodes {
            let m = h[n.range()].iter().cloned().fold(0.0, f64::max);
            assert_eq!(n.h_max, m);
        }
    }
}
