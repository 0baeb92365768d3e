//! Agglomerative (bottom-up) tree build: binary hierarchical clustering of the particles by
//! the nearest-neighbour chain algorithm (Murtagh 1983, Comput. J. 26, 354), with an R*-tree
//! of the cluster centres of mass (`rstar`) for the nearest-neighbour queries under insertion
//! and removal. The merge dendrogram is cut where a cluster holds at most `leaf_size`
//! particles and laid out as the same pre-order [`Tree`] the bisection builders make, so the
//! FMM walk and the SPH neighbour search run on it unchanged.
//!
//! Three dissimilarities between clusters a, b (masses m, centres of mass c, separation
//! d = |c_a - c_b|, bounding radii r about the centre of mass):
//! - centroid: d. Not reducible in the Lance-Williams sense (a merged centroid can lie
//!   closer to a third cluster than either part did: dendrogram inversions).
//! - Ward (1963, JASA 58, 236): growth of the mass-weighted second moment,
//!   `m_a m_b / (m_a + m_b) d^2`. Reducible, so NN-chain gives exactly the greedy
//!   (closest pair first) hierarchy.
//! - radius: the radius of the merged sphere about the merged centre of mass, in the
//!   sphere-of-spheres form the FMM's upward pass uses,
//!   `max(d m_b/M + r_a, d m_a/M + r_b)` with `M = m_a + m_b`: the r_max in the multipole
//!   error bound. Not reducible: the sphere of (a, b) can already hold a small third cluster
//!   k, and then `D(ab, k) < min(D(a, k), D(b, k))` (a, b at -1, +1, a light k at (0, 0.1):
//!   D(a, k) ~ 1.005, D(ab, k) ~ 1).
//!
//! NN-chain needs reducibility for its result to equal the greedy one and for the chain to
//! stay a chain: after a merge, an old chain entry's nearest neighbour can become the new
//! cluster, and then the top of the chain can find an earlier entry (not its predecessor) as
//! its nearest neighbour. For the non-reducible dissimilarities we then merge the top with
//! that entry and drop the chain above it ("merge on revisit"): every step still pushes a new
//! cluster or merges, so the build ends, and it is deterministic (ties go to the predecessor,
//! then to the lower cluster index). The hierarchy then is a valid binary tree that can differ
//! from the greedy one; [`ClusterStats::revisits`] counts how often that happened.
//!
//! The queries (measured in docs/tree-study.md; the build time per particle went from
//! growing 3x per decade of N to about the midpoint builder's own cache-driven growth):
//! - One R*-tree of all clusters whose node envelopes ([`Bounds`]) carry, besides the box of
//!   the centres of mass, the range of the clusters' masses and their smallest radius, so
//!   that each node gives its own lower bound on D ([`lower_bound`]). (One tree per mass bin,
//!   bounded by the bin's lightest mass, made every query search every bin: O(log^2 N).)
//! - A query is rstar's depth-first selection iterator, pruned at every node whose bound
//!   exceeds the best D found so far, seeded with the chain's predecessor or with a cluster
//!   that holds a neighbouring particle, so that it starts with a tight bound and needs no
//!   priority queue.
//! - The particles are clustered in Morton order, and the chains start in a greedy-like
//!   order (smallest estimated D first, [`StartQueue`]). Starting chains in index order let
//!   a large, sparse cluster of the Plummer halo grow by absorbing, one at a time, particles
//!   of a still unmerged dense core: each of its queries then had to rule out the thousands
//!   of core particles whose D lies within a factor 2 of the nearest, and the candidates per
//!   query grew with N (docs/tree-study.md).
//! - The tree is bulk-loaded again after as many edits as it has entries.
//!
//! The start order does not change a reducible (Ward) hierarchy, which is the greedy one
//! whatever the order; for centroid and radius it can change which pairs merge after an
//! inversion.
//!
//! The build is serial and deterministic (the same input gives the same tree).

use super::{Node, Tree};
use crate::boundary::Boundary;
use rstar::{Envelope, PointDistance, RTree, RTreeObject, RTreeParams, SelectionFunction, AABB};
use std::cell::Cell;
use std::marker::PhantomData;

/// How two clusters' dissimilarity is measured (see the module documentation).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Dissimilarity {
    Centroid,
    Ward,
    Radius,
}

impl Dissimilarity {
    pub const ALL: [Dissimilarity; 3] = [
        Dissimilarity::Centroid,
        Dissimilarity::Ward,
        Dissimilarity::Radius,
    ];

    pub fn name(self) -> &'static str {
        match self {
            Dissimilarity::Centroid => "centroid",
            Dissimilarity::Ward => "ward",
            Dissimilarity::Radius => "radius",
        }
    }
}

/// What the clustering build did.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct ClusterStats {
    /// Nearest-neighbour queries.
    pub queries: u64,
    /// Candidates whose dissimilarity was evaluated, over all queries.
    pub candidates: u64,
    /// R*-tree nodes and clusters whose bound was evaluated by the queries' searches.
    pub visits: u64,
    /// Merges of the chain's top with an entry other than its predecessor (only possible for
    /// a non-reducible dissimilarity).
    pub revisits: u64,
}

#[inline(always)]
fn dist2(a: [f64; 3], b: [f64; 3]) -> f64 {
    (a[0] - b[0]).powi(2) + (a[1] - b[1]).powi(2) + (a[2] - b[2]).powi(2)
}

/// D between clusters of masses `ma`, `mb` and radii `ra`, `rb` whose centres of mass are
/// `d2` apart (squared). Exactly symmetric in (a, b): every operation is commutative or the
/// two terms of a max swap.
#[inline(always)]
fn dissim(kind: Dissimilarity, d2: f64, ma: f64, ra: f64, mb: f64, rb: f64) -> f64 {
    match kind {
        Dissimilarity::Centroid => d2,
        Dissimilarity::Ward => ma * mb / (ma + mb) * d2,
        Dissimilarity::Radius => {
            let d = d2.sqrt();
            let m = ma + mb;
            (d * (mb / m) + ra).max(d * (ma / m) + rb)
        }
    }
}

/// A lower bound on D(a, b) over every cluster b at squared centroid distance >= `d2` with
/// mass in `[m_lo, m_hi]` and radius >= `r_lo`, for a cluster a of mass `ma`, radius `ra`.
#[inline(always)]
fn lower_bound(
    kind: Dissimilarity,
    d2: f64,
    ma: f64,
    ra: f64,
    m_lo: f64,
    m_hi: f64,
    r_lo: f64,
) -> f64 {
    let bound = match kind {
        Dissimilarity::Centroid => d2,
        // m_a m_b/(m_a + m_b) grows with m_b, and m_b >= m_lo.
        Dissimilarity::Ward => ma * m_lo / (ma + m_lo) * d2,
        // D = max(d f + r_a, d (1 - f) + r_b) with f = m_b/M: increasing in d and r_b, so
        // D >= max(d f + r_a, d (1 - f) + r_lo) at the smallest d, minimised over f in
        // [f(m_lo), f(m_hi)]: an increasing and a decreasing function of f, so the minimum is
        // at their crossing f* = (d + r_lo - r_a)/(2d), clamped to the interval.
        Dissimilarity::Radius => {
            let d = d2.sqrt();
            let (f_lo, f_hi) = (m_lo / (ma + m_lo), (m_hi / (ma + m_hi)).min(1.0));
            let f = if d > 0.0 {
                ((d + r_lo - ra) / (2.0 * d)).clamp(f_lo, f_hi.max(f_lo))
            } else {
                f_lo
            };
            (d * f + ra).max(d * (1.0 - f) + r_lo)
        }
    };
    // Round-off margin: the bound must not exceed a D computed the other way.
    bound * (1.0 - 1e-12)
}

/// The dissimilarity as a type, so that the R*-tree's envelopes can compute its bound.
trait Linkage: Copy + Clone + PartialEq + std::fmt::Debug + 'static {
    const KIND: Dissimilarity;
}
#[derive(Clone, Copy, Debug, PartialEq)]
struct CentroidLinkage;
#[derive(Clone, Copy, Debug, PartialEq)]
struct WardLinkage;
#[derive(Clone, Copy, Debug, PartialEq)]
struct RadiusLinkage;
impl Linkage for CentroidLinkage {
    const KIND: Dissimilarity = Dissimilarity::Centroid;
}
impl Linkage for WardLinkage {
    const KIND: Dissimilarity = Dissimilarity::Ward;
}
impl Linkage for RadiusLinkage {
    const KIND: Dissimilarity = Dissimilarity::Radius;
}

/// A point of the R*-tree: a centre of mass, and for a query point the querying cluster's
/// mass and radius, which the bounds need. rstar sees the three coordinates only (points it
/// makes itself, such as envelope centres, carry zero mass and radius and are never queried).
#[derive(Clone, Copy, Debug, PartialEq, Default)]
struct At {
    x: [f64; 3],
    m: f64,
    r: f64,
}

impl rstar::Point for At {
    type Scalar = f64;
    const DIMENSIONS: usize = 3;
    fn generate(mut f: impl FnMut(usize) -> f64) -> Self {
        At {
            x: [f(0), f(1), f(2)],
            m: 0.0,
            r: 0.0,
        }
    }
    fn nth(&self, i: usize) -> f64 {
        self.x[i]
    }
    fn nth_mut(&mut self, i: usize) -> &mut f64 {
        &mut self.x[i]
    }
}

/// The envelope of an R*-tree node: the bounding box of its clusters' centres of mass (all
/// that the R* insertion, split and bulk load look at), with the range of their masses and
/// their smallest radius. Its "distance" to a query cluster is the lower bound on D over the
/// node ([`lower_bound`]), and a cluster's distance to the query is D itself, so rstar's
/// best-first `nearest_neighbor_iter` yields the clusters in increasing D and its selection
/// iterator can prune by D: one R*-tree whose every node bounds the dissimilarity with its
/// own masses.
#[derive(Clone, Copy, Debug, PartialEq)]
struct Bounds<K> {
    aabb: AABB<[f64; 3]>,
    m_lo: f64,
    m_hi: f64,
    r_lo: f64,
    kind: PhantomData<K>,
}

impl<K: Linkage> Envelope for Bounds<K> {
    type Point = At;
    fn new_empty() -> Self {
        Bounds {
            aabb: AABB::new_empty(),
            m_lo: f64::INFINITY,
            m_hi: f64::NEG_INFINITY,
            r_lo: f64::INFINITY,
            kind: PhantomData,
        }
    }
    fn contains_point(&self, p: &At) -> bool {
        self.aabb.contains_point(&p.x)
    }
    fn contains_envelope(&self, o: &Self) -> bool {
        self.aabb.contains_envelope(&o.aabb)
            && self.m_lo <= o.m_lo
            && self.m_hi >= o.m_hi
            && self.r_lo <= o.r_lo
    }
    fn merge(&mut self, o: &Self) {
        self.aabb.merge(&o.aabb);
        self.m_lo = self.m_lo.min(o.m_lo);
        self.m_hi = self.m_hi.max(o.m_hi);
        self.r_lo = self.r_lo.min(o.r_lo);
    }
    fn merged(&self, o: &Self) -> Self {
        let mut m = *self;
        m.merge(o);
        m
    }
    fn intersects(&self, o: &Self) -> bool {
        self.aabb.intersects(&o.aabb)
    }
    fn intersection_area(&self, o: &Self) -> f64 {
        self.aabb.intersection_area(&o.aabb)
    }
    fn area(&self) -> f64 {
        self.aabb.area()
    }
    fn distance_2(&self, q: &At) -> f64 {
        lower_bound(
            K::KIND,
            self.aabb.distance_2(&q.x),
            q.m,
            q.r,
            self.m_lo,
            self.m_hi,
            self.r_lo,
        )
    }
    /// Only rstar's single `nearest_neighbor` uses this (an upper bound); never called here.
    fn min_max_dist_2(&self, _q: &At) -> f64 {
        f64::INFINITY
    }
    fn center(&self) -> At {
        At {
            x: self.aabb.center(),
            m: 0.0,
            r: 0.0,
        }
    }
    fn perimeter_value(&self) -> f64 {
        self.aabb.perimeter_value()
    }
    fn sort_envelopes<T: RTreeObject<Envelope = Self>>(axis: usize, envelopes: &mut [T]) {
        envelopes.sort_unstable_by(|l, r| {
            l.envelope().aabb.lower()[axis].total_cmp(&r.envelope().aabb.lower()[axis])
        });
    }
    fn partition_envelopes<T: RTreeObject<Envelope = Self>>(
        axis: usize,
        envelopes: &mut [T],
        selection_size: usize,
    ) {
        envelopes.select_nth_unstable_by(selection_size, |l, r| {
            l.envelope().aabb.lower()[axis].total_cmp(&r.envelope().aabb.lower()[axis])
        });
    }
}

/// A cluster in the R*-tree.
#[derive(Clone, Copy, Debug, PartialEq)]
struct Entry<K> {
    c: [f64; 3],
    m: f64,
    r: f64,
    id: u32,
    kind: PhantomData<K>,
}

impl<K: Linkage> RTreeObject for Entry<K> {
    type Envelope = Bounds<K>;
    fn envelope(&self) -> Bounds<K> {
        Bounds {
            aabb: AABB::from_point(self.c),
            m_lo: self.m,
            m_hi: self.m,
            r_lo: self.r,
            kind: PhantomData,
        }
    }
}

impl<K: Linkage> PointDistance for Entry<K> {
    fn distance_2(&self, q: &At) -> f64 {
        dissim(K::KIND, dist2(q.x, self.c), q.m, q.r, self.m, self.r)
    }
    fn contains_point(&self, q: &At) -> bool {
        self.c == q.x
    }
}

/// R*-tree node sizes: rstar's defaults (6 children at most, 3 at least, 2 reinserted).
struct Params;
impl RTreeParams for Params {
    const MIN_SIZE: usize = 3;
    const MAX_SIZE: usize = 6;
    const REINSERTION_COUNT: usize = 2;
    type DefaultInsertionStrategy = rstar::RStarInsertionStrategy;
}

/// Prunes an R*-tree search to the nodes whose bound is at most the best D found so far (a
/// cell that the search loop lowers as it goes): rstar's depth-first selection iterator.
struct Within<'a, K> {
    q: At,
    best: &'a Cell<f64>,
    visits: &'a Cell<u64>,
    kind: PhantomData<K>,
}

impl<K: Linkage> SelectionFunction<Entry<K>> for Within<'_, K> {
    fn should_unpack_parent(&self, env: &Bounds<K>) -> bool {
        self.visits.set(self.visits.get() + 1);
        env.distance_2(&self.q) <= self.best.get()
    }
    fn should_unpack_leaf(&self, e: &Entry<K>) -> bool {
        self.visits.set(self.visits.get() + 1);
        e.distance_2(&self.q) <= self.best.get()
    }
}

struct Clusters {
    mass: Vec<f64>,
    c: Vec<[f64; 3]>,
    r: Vec<f64>,
    count: Vec<u32>,
    /// Children of merged clusters (index >= n), `[u32::MAX; 2]` for particles.
    child: Vec<[u32; 2]>,
    kind: Dissimilarity,
}

impl Clusters {
    /// D(a, b), evaluated in an order that makes it exactly symmetric.
    fn dissimilarity(&self, a: usize, b: usize) -> f64 {
        let (a, b) = (a.min(b), a.max(b));
        let d2 = dist2(self.c[a], self.c[b]);
        dissim(
            self.kind,
            d2,
            self.mass[a],
            self.r[a],
            self.mass[b],
            self.r[b],
        )
    }

    fn entry<K: Linkage>(&self, k: usize) -> Entry<K> {
        Entry {
            c: self.c[k],
            m: self.mass[k],
            r: self.r[k],
            id: k as u32,
            kind: PhantomData,
        }
    }

    fn query(&self, k: usize) -> At {
        At {
            x: self.c[k],
            m: self.mass[k],
            r: self.r[k],
        }
    }

    fn merge(&mut self, a: usize, b: usize) -> usize {
        let k = self.mass.len();
        let m = self.mass[a] + self.mass[b];
        let (wa, wb) = (self.mass[a] / m, self.mass[b] / m);
        let c = [0, 1, 2].map(|q| wa * self.c[a][q] + wb * self.c[b][q]);
        // The FMM's own bound on the merged radius (sphere of the two spheres).
        let r =
            (dist2(c, self.c[a]).sqrt() + self.r[a]).max(dist2(c, self.c[b]).sqrt() + self.r[b]);
        self.mass.push(m);
        self.c.push(c);
        self.r.push(r);
        self.count.push(self.count[a] + self.count[b]);
        self.child.push([a.min(b) as u32, a.max(b) as u32]);
        k
    }
}

impl Clusters {
    /// One cluster per particle, before any merge.
    fn singletons(pos: &[[f64; 3]], mass: &[f64], kind: Dissimilarity) -> Clusters {
        let n = pos.len();
        Clusters {
            mass: mass.to_vec(),
            c: pos.to_vec(),
            r: vec![0.0; n],
            count: vec![1; n],
            child: vec![[u32::MAX; 2]; n],
            kind,
        }
    }
}

/// The merge dendrogram of `pos` (weights `mass`): clusters 0..n are the particles, cluster
/// n + j the j-th merge; the root is the last one.
fn dendrogram(pos: &[[f64; 3]], mass: &[f64], kind: Dissimilarity) -> (Clusters, ClusterStats) {
    match kind {
        Dissimilarity::Centroid => dendrogram_with::<CentroidLinkage>(pos, mass),
        Dissimilarity::Ward => dendrogram_with::<WardLinkage>(pos, mass),
        Dissimilarity::Radius => dendrogram_with::<RadiusLinkage>(pos, mass),
    }
}

/// The cluster that `x` is now part of (`parent`: the merge each cluster went into, with
/// the paths shortened as they are walked).
fn root(parent: &mut [u32], x: usize) -> usize {
    let mut r = x;
    while parent[r] != u32::MAX {
        r = parent[r] as usize;
    }
    let mut y = x;
    while parent[y] != u32::MAX {
        let next = parent[y] as usize;
        parent[y] = r as u32;
        y = next;
    }
    r
}

/// A bucket queue of clusters by key, a quarter octave a bucket (the key's exponent and two
/// leading mantissa bits; a non-negative float's bits order as its value), last in first out
/// within a bucket: an O(1) priority queue, as exact as the chain starts need.
#[derive(Default)]
struct StartQueue {
    buckets: Vec<Vec<u32>>,
    lowest: usize,
}

impl StartQueue {
    fn push(&mut self, key: f64, k: usize) {
        let b = (key.max(0.0).to_bits() >> 50) as usize;
        if self.buckets.len() <= b {
            self.buckets.resize_with(b + 1, Vec::new);
        }
        self.buckets[b].push(k as u32);
        self.lowest = self.lowest.min(b);
    }

    fn pop(&mut self) -> Option<usize> {
        while self.lowest < self.buckets.len() {
            if let Some(k) = self.buckets[self.lowest].pop() {
                return Some(k as usize);
            }
            self.lowest += 1;
        }
        None
    }
}

/// The nearest neighbour of cluster `a` under D, ties to `prev` (the chain's predecessor),
/// then to the lower index: a depth-first search of the R*-tree that skips every node whose
/// bound exceeds the best D so far. The predecessor and `seed` (any other cluster, or
/// `usize::MAX`) give the first bound; a search with neither visits every node.
fn nearest<K: Linkage>(
    cl: &Clusters,
    tree: &RTree<Entry<K>, Params>,
    a: usize,
    prev: Option<usize>,
    seed: usize,
    stats: &mut ClusterStats,
) -> usize {
    let rank = |b: usize| {
        if Some(b) == prev {
            0
        } else {
            b.saturating_add(1)
        }
    };
    let mut best = usize::MAX;
    let best_d = Cell::new(f64::INFINITY);
    let mut consider = |b: usize, best: &mut usize| {
        stats.candidates += 1;
        let d = cl.dissimilarity(a, b);
        if d < best_d.get() || (d == best_d.get() && rank(b) < rank(*best)) {
            *best = b;
            best_d.set(d);
        }
    };
    for s in prev.into_iter().chain((seed != usize::MAX).then_some(seed)) {
        consider(s, &mut best);
    }
    let visits = Cell::new(0);
    let within = Within {
        q: cl.query(a),
        best: &best_d,
        visits: &visits,
        kind: PhantomData,
    };
    for e in tree.locate_with_selection_function(within) {
        if e.id as usize != a {
            consider(e.id as usize, &mut best);
        }
    }
    stats.queries += 1;
    stats.visits += visits.get();
    best
}

/// How many insertions and removals a tree of `size` clusters takes before it is bulk-loaded
/// again: rstar's removal leaves nodes underfull and R* insertion lets boxes overlap, so a
/// tree that has been edited as often as it has entries is deeper and looser than a packed
/// one. Re-packing then costs O(N log N) over the whole build.
fn repack_after(size: usize) -> usize {
    size.max(64)
}

fn dendrogram_with<K: Linkage>(pos: &[[f64; 3]], mass: &[f64]) -> (Clusters, ClusterStats) {
    let n = pos.len();
    let mut cl = Clusters::singletons(pos, mass, K::KIND);
    let mut stats = ClusterStats::default();
    let mut tree: RTree<Entry<K>, Params> =
        RTree::bulk_load_with_params((0..n).map(|i| cl.entry(i)).collect());
    let mut edits = 0;
    // The merge each cluster went into (u32::MAX: still active), and a particle of each
    // cluster.
    let mut parent = vec![u32::MAX; 2 * n - 1];
    let mut rep: Vec<u32> = (0..n as u32).collect();
    // A cluster other than a near it, to seed a search without a predecessor: the cluster
    // holding the particle next to a's first particle along the input order (the builder
    // passes the particles in Morton order), or failing that rstar's best-first nearest.
    let near = |cl: &Clusters,
                a: usize,
                rep: &[u32],
                parent: &mut [u32],
                tree: &RTree<Entry<K>, Params>| {
        let p = rep[a] as usize;
        for q in [p + 1, p.wrapping_sub(1), p + 2, p.wrapping_sub(2)] {
            if q < n {
                let r = root(parent, q);
                if r != a {
                    return r;
                }
            }
        }
        tree.nearest_neighbor_iter_with_distance_2(cl.query(a))
            .find(|(e, _)| e.id as usize != a)
            .map_or(usize::MAX, |(e, _)| e.id as usize)
    };
    // Chain starts, the smallest key first: a particle's key is D to the nearest of its
    // neighbours along the Morton order, a merged cluster's the D of its merge (a lower bound
    // on D to its nearest neighbour for a reducible dissimilarity). The chains then run
    // roughly in the greedy (closest pair first) order, and never start in a sparse region
    // while a dense one next to it is still unmerged: there, every query would have to rule
    // out the many small clusters of the dense region, at nearly the same D. Keys are
    // bucketed (a quarter octave each), which is order enough and O(1) a step.
    let mut starts = StartQueue::default();
    for i in 0..n {
        let key = [i.wrapping_sub(1), i + 1]
            .into_iter()
            .filter(|&j| j < n)
            .map(|j| cl.dissimilarity(i, j))
            .fold(f64::INFINITY, f64::min);
        starts.push(key, i);
    }
    let mut in_chain = vec![false; 2 * n - 1];
    let mut chain: Vec<usize> = Vec::new();
    for _ in 0..n - 1 {
        loop {
            if chain.is_empty() {
                let s = loop {
                    let s = starts.pop().expect("an active cluster");
                    if parent[s] == u32::MAX {
                        break s;
                    }
                };
                chain.push(s);
                in_chain[s] = true;
            }
            let a = *chain.last().unwrap();
            let prev = (chain.len() >= 2).then(|| chain[chain.len() - 2]);
            let seed = match prev {
                Some(_) => usize::MAX,
                None => near(&cl, a, &rep, &mut parent, &tree),
            };
            let b = nearest(&cl, &tree, a, prev, seed, &mut stats);
            if Some(b) == prev || in_chain[b] {
                if Some(b) != prev {
                    stats.revisits += 1;
                }
                // Pop the chain down to and including b (a is the top).
                while let Some(x) = chain.pop() {
                    in_chain[x] = false;
                    if x == b {
                        break;
                    }
                }
                let d = cl.dissimilarity(a, b);
                for x in [a, b] {
                    tree.remove(&cl.entry(x));
                }
                let k = cl.merge(a, b);
                parent[a] = k as u32;
                parent[b] = k as u32;
                rep.push(rep[a]);
                tree.insert(cl.entry(k));
                starts.push(d, k);
                edits += 3;
                if edits > repack_after(tree.size()) {
                    tree = RTree::bulk_load_with_params(tree.iter().copied().collect());
                    edits = 0;
                }
                break;
            }
            chain.push(b);
            in_chain[b] = true;
        }
    }
    (cl, stats)
}

/// Builds the clustering tree over `pos` with particle masses `mass` (the weights of Ward and
/// of the centre of mass; a wrong length, or any non-positive or non-finite mass, makes every
/// particle weigh the same) and returns it with the permutation into tree order, as
/// [`Tree::build`], and what the build did.
pub fn build(
    pos: &[[f64; 3]],
    mass: &[f64],
    leaf_size: usize,
    kind: Dissimilarity,
    boundary: Boundary,
) -> (Tree, Vec<usize>, ClusterStats) {
    if pos.len() <= 1 {
        let (t, o) = Tree::build(pos, leaf_size, super::SplitRule::Midpoint, boundary);
        return (t, o, ClusterStats::default());
    }
    let (tree, order, stats, _, _) = build_impl(pos, mass, leaf_size.max(1), kind, boundary);
    (tree, order, stats)
}

/// The particles in Morton (Z-curve) order of their positions, 21 bits a coordinate in the
/// bounding box (ties in input order).
fn morton_order(pos: &[[f64; 3]]) -> Vec<usize> {
    let (mut lo, mut hi) = ([f64::INFINITY; 3], [f64::NEG_INFINITY; 3]);
    for p in pos {
        for q in 0..3 {
            lo[q] = lo[q].min(p[q]);
            hi[q] = hi[q].max(p[q]);
        }
    }
    let spread = |v: u64| {
        let mut x = v & 0x1f_ffff;
        x = (x | x << 32) & 0x1f_0000_0000_ffff;
        x = (x | x << 16) & 0x1f_0000_ff00_00ff;
        x = (x | x << 8) & 0x100f_00f0_0f00_f00f;
        x = (x | x << 4) & 0x10c3_0c30_c30c_30c3;
        (x | x << 2) & 0x1249_2492_4924_9249
    };
    let key = |p: &[f64; 3]| {
        let mut k = 0;
        for q in 0..3 {
            let w = hi[q] - lo[q];
            let t = if w > 0.0 { (p[q] - lo[q]) / w } else { 0.0 };
            let c = (t * 2_097_151.0).clamp(0.0, 2_097_151.0) as u64;
            k |= spread(c) << q;
        }
        k
    };
    let mut keyed: Vec<(u64, usize)> = pos.iter().enumerate().map(|(i, p)| (key(p), i)).collect();
    keyed.sort_unstable();
    keyed.into_iter().map(|(_, i)| i).collect()
}

/// The build, also returning the dendrogram and each node's cluster (for the tests).
fn build_impl(
    pos: &[[f64; 3]],
    mass: &[f64],
    leaf_size: usize,
    kind: Dissimilarity,
    boundary: Boundary,
) -> (Tree, Vec<usize>, ClusterStats, Clusters, Vec<usize>) {
    let n = pos.len();
    let weights: Vec<f64> = if mass.len() == n && mass.iter().all(|&m| m > 0.0 && m.is_finite()) {
        mass.to_vec()
    } else {
        vec![1.0; n]
    };
    // Cluster in Morton order: chains then start next to where the last one ended, and the
    // cluster arrays and R*-tree leaves that a query touches lie close in memory.
    let perm = morton_order(pos);
    let ppos: Vec<[f64; 3]> = perm.iter().map(|&i| pos[i]).collect();
    let pw: Vec<f64> = perm.iter().map(|&i| weights[i]).collect();
    let (cl, stats) = dendrogram(&ppos, &pw, kind);
    // Pre-order layout of the cut dendrogram, iteratively (a chained dendrogram can be deep).
    let mut nodes: Vec<Node> = Vec::new();
    let mut node_cluster = Vec::new();
    let mut order: Vec<usize> = Vec::with_capacity(n);
    // (cluster, parent node whose `right` this fills, or usize::MAX)
    let mut stack = vec![(2 * n - 2, usize::MAX)];
    let mut sub = Vec::new();
    while let Some((k, parent)) = stack.pop() {
        let me = nodes.len();
        if parent != usize::MAX {
            nodes[parent].right = me as u32;
        }
        let start = order.len() as u32;
        let count = cl.count[k];
        nodes.push(Node {
            lo: [0.0; 3],
            hi: [0.0; 3],
            start,
            count,
            right: 0,
            h_max: 0.0,
        });
        node_cluster.push(k);
        if count as usize <= leaf_size {
            // Particles of the cluster, in dendrogram order.
            sub.push(k);
            while let Some(q) = sub.pop() {
                if q < n {
                    order.push(perm[q]);
                } else {
                    let [l, r] = cl.child[q];
                    sub.push(r as usize);
                    sub.push(l as usize);
                }
            }
        } else {
            let [l, r] = cl.child[k];
            // The right child is laid out after the whole left subtree.
            stack.push((r as usize, me));
            stack.push((l as usize, usize::MAX));
        }
    }
    // Tight bounds bottom-up (children follow their parent in pre-order).
    for i in (0..nodes.len()).rev() {
        let nd = nodes[i];
        let (mut lo, mut hi) = ([f64::INFINITY; 3], [f64::NEG_INFINITY; 3]);
        if nd.is_leaf() {
            for &p in &order[nd.range()] {
                for q in 0..3 {
                    lo[q] = lo[q].min(pos[p][q]);
                    hi[q] = hi[q].max(pos[p][q]);
                }
            }
        } else {
            for c in [i + 1, nd.right as usize] {
                for q in 0..3 {
                    lo[q] = lo[q].min(nodes[c].lo[q]);
                    hi[q] = hi[q].max(nodes[c].hi[q]);
                }
            }
        }
        nodes[i].lo = lo;
        nodes[i].hi = hi;
    }
    let leaves = nodes
        .iter()
        .enumerate()
        .filter(|(_, nd)| nd.is_leaf())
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
        stats,
        cl,
        node_cluster,
    )
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::gravity::direct::direct_gravity;
    use crate::gravity::fmm::{fmm_gravity, GravityParams};
    use crate::ics::random::SplitMix64;
    use crate::ics::sphere::plummer;

    /// Three Gaussian clumps of different widths plus a sprinkling of uniform background, with
    /// masses varying by 10x.
    fn clumpy(n: usize, seed: u64) -> (Vec<[f64; 3]>, Vec<f64>) {
        let mut rng = SplitMix64::new(seed);
        let pos = (0..n)
            .map(|i| {
                if i % 10 == 0 {
                    [0, 1, 2].map(|_| 4.0 * rng.next_f64() - 2.0)
                } else {
                    let c = [(i % 3) as f64, 0.5 * (i % 2) as f64, 0.0];
                    let s = 0.02 + 0.1 * (i % 3) as f64;
                    let g = rng.gaussian3();
                    [c[0] + s * g[0], c[1] + s * g[1], c[2] + s * g[2]]
                }
            })
            .collect();
        let mass = (0..n).map(|_| 1.0 + 9.0 * rng.next_f64()).collect();
        (pos, mass)
    }

    #[test]
    fn every_dissimilarity_gives_a_valid_tree_with_tight_bounds_and_right_moments() {
        for kind in Dissimilarity::ALL {
            for &n in &[2usize, 3, 13, 100, 3000] {
                let (pos, mass) = clumpy(n, 5);
                let (tree, order, _, cl, node_cluster) =
                    build_impl(&pos, &mass, 8, kind, Boundary::Open);
                let tpos: Vec<_> = order.iter().map(|&i| pos[i]).collect();
                tree.validate(&tpos).unwrap();
                let mut sorted = order.clone();
                sorted.sort();
                assert_eq!(sorted, (0..n).collect::<Vec<_>>());
                assert_eq!(tree.nodes.len(), node_cluster.len());
                for (i, nd) in tree.nodes.iter().enumerate() {
                    // Bounds tight: exactly the extremes of the node's particles.
                    let mut lo = [f64::INFINITY; 3];
                    let mut hi = [f64::NEG_INFINITY; 3];
                    let (mut m, mut c) = (0.0, [0.0; 3]);
                    for &p in &order[nd.range()] {
                        for q in 0..3 {
                            lo[q] = lo[q].min(pos[p][q]);
                            hi[q] = hi[q].max(pos[p][q]);
                            c[q] += mass[p] * pos[p][q];
                        }
                        m += mass[p];
                    }
                    assert_eq!((nd.lo, nd.hi), (lo, hi), "{kind:?} n {n} node {i}");
                    // The dendrogram's mass, centre of mass and radius bound hold for the
                    // node's particles.
                    let k = node_cluster[i];
                    assert_eq!(cl.count[k], nd.count);
                    assert!((cl.mass[k] - m).abs() <= 1e-12 * m);
                    let z = c.map(|v| v / m);
                    assert!(dist2(z, cl.c[k]).sqrt() <= 1e-12 * (1.0 + cl.r[k]));
                    let rtrue = order[nd.range()]
                        .iter()
                        .map(|&p| dist2(pos[p], z).sqrt())
                        .fold(0.0, f64::max);
                    assert!(
                        rtrue <= cl.r[k] * (1.0 + 1e-12) + 1e-14,
                        "{kind:?} node {i}"
                    );
                    if nd.is_leaf() {
                        assert!(nd.count as usize <= 8);
                    } else {
                        assert!(nd.count as usize > 8);
                    }
                }
                // Deterministic.
                let (again, order2, ..) = build_impl(&pos, &mass, 8, kind, Boundary::Open);
                assert_eq!(order, order2);
                assert_eq!(tree.nodes, again.nodes);
            }
        }
    }

    /// Greedy agglomeration (merge the globally closest pair, ties to the lowest indices):
    /// the sets of particles of every merge.
    fn greedy(pos: &[[f64; 3]], mass: &[f64], kind: Dissimilarity) -> Vec<Vec<usize>> {
        let n = pos.len();
        let mut cl = Clusters::singletons(pos, mass, kind);
        let mut members: Vec<Vec<usize>> = (0..n).map(|i| vec![i]).collect();
        let mut active: Vec<usize> = (0..n).collect();
        let mut merges = Vec::new();
        while active.len() > 1 {
            let mut best = (f64::INFINITY, 0, 0);
            for (x, &a) in active.iter().enumerate() {
                for &b in &active[x + 1..] {
                    let d = cl.dissimilarity(a, b);
                    if d < best.0 {
                        best = (d, a, b);
                    }
                }
            }
            let (_, a, b) = best;
            let k = cl.merge(a, b);
            let mut m = [members[a].clone(), members[b].clone()].concat();
            m.sort();
            members.push(m.clone());
            merges.push(m);
            active.retain(|&x| x != a && x != b);
            active.push(k);
        }
        merges.sort();
        merges
    }

    fn merges_of(cl: &Clusters, n: usize) -> Vec<Vec<usize>> {
        let mut members: Vec<Vec<usize>> = (0..n).map(|i| vec![i]).collect();
        for k in n..cl.count.len() {
            let [a, b] = cl.child[k];
            let mut m = [members[a as usize].clone(), members[b as usize].clone()].concat();
            m.sort();
            members.push(m);
        }
        let mut merges = members.split_off(n);
        merges.sort();
        merges
    }

    #[test]
    fn ward_is_reducible_so_the_chain_gives_the_greedy_hierarchy() {
        let (pos, mass) = clumpy(150, 3);
        let (cl, stats) = dendrogram(&pos, &mass, Dissimilarity::Ward);
        assert_eq!(stats.revisits, 0);
        assert_eq!(
            merges_of(&cl, pos.len()),
            greedy(&pos, &mass, Dissimilarity::Ward)
        );
    }

    #[test]
    fn merged_radius_is_not_reducible() {
        // a, b at -1, +1 (mass 1 each), a light k just off their midpoint: a and b are each
        // other's nearest, and the merged sphere of (a, b) already holds k.
        let pos = [[-1.0, 0.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.1, 0.0]];
        let mass = [1.0, 1.0, 1e-3];
        let mut cl = Clusters {
            mass: mass.to_vec(),
            c: pos.to_vec(),
            r: vec![0.0; 3],
            count: vec![1; 3],
            child: vec![[u32::MAX; 2]; 3],
            kind: Dissimilarity::Radius,
        };
        let (ab, ak, bk) = (
            cl.dissimilarity(0, 1),
            cl.dissimilarity(0, 2),
            cl.dissimilarity(1, 2),
        );
        assert!(ab <= ak.min(bk));
        let m = cl.merge(0, 1);
        assert!(cl.dissimilarity(m, 2) < ak.min(bk));
    }

    /// The node bound (an envelope's "distance") never exceeds D to any cluster the node
    /// holds: over random groups of a dendrogram's clusters (masses from one particle to
    /// all, radii from zero up) and every query cluster, inside and outside the group's box.
    fn node_bounds_hold_for<K: Linkage>() {
        let (pos, mass) = clumpy(400, 8);
        let (cl, _) = dendrogram(&pos, &mass, K::KIND);
        let k = cl.count.len();
        let mut rng = SplitMix64::new(3);
        let mut tight = 0;
        for _ in 0..400 {
            let size = 1 + (rng.next_f64() * 12.0) as usize;
            let group: Vec<usize> = (0..size)
                .map(|_| (rng.next_f64() * k as f64) as usize % k)
                .collect();
            let env = group.iter().fold(Bounds::<K>::new_empty(), |e, &b| {
                e.merged(&cl.entry::<K>(b).envelope())
            });
            for a in (0..k).step_by(3) {
                let lb = env.distance_2(&cl.query(a));
                let d = group
                    .iter()
                    .map(|&b| cl.dissimilarity(a, b))
                    .fold(f64::INFINITY, f64::min);
                assert!(lb <= d, "{:?}: a {a} group {group:?}: {lb} > {d}", K::KIND);
                // A single cluster's envelope bounds within the round-off margin.
                if size == 1 {
                    assert!(lb >= d * (1.0 - 1e-9) - 1e-300, "{:?}", K::KIND);
                    tight += 1;
                }
            }
        }
        assert!(tight > 0);
    }

    #[test]
    fn lower_bounds_hold() {
        node_bounds_hold_for::<CentroidLinkage>();
        node_bounds_hold_for::<WardLinkage>();
        node_bounds_hold_for::<RadiusLinkage>();
    }

    /// With the node bounds as envelope distances, rstar's best-first iterator yields the
    /// clusters in nondecreasing D, each with its D, all of them: what the nearest-neighbour
    /// query relies on.
    fn rstar_yields_increasing_dissimilarity_for<K: Linkage>() {
        let (pos, mass) = clumpy(300, 4);
        let (cl, _) = dendrogram(&pos, &mass, K::KIND);
        let k = cl.count.len();
        let tree: RTree<Entry<K>, Params> =
            RTree::bulk_load_with_params((0..k).map(|i| cl.entry(i)).collect());
        for a in (0..k).step_by(11) {
            let got: Vec<(usize, f64)> = tree
                .nearest_neighbor_iter_with_distance_2(cl.query(a))
                .map(|(e, key)| (e.id as usize, key))
                .collect();
            assert_eq!(got.len(), k);
            for w in got.windows(2) {
                assert!(w[0].1 <= w[1].1, "{:?}", K::KIND);
            }
            for &(b, key) in &got {
                assert_eq!(key, cl.dissimilarity(a, b), "{:?}", K::KIND);
            }
        }
    }

    #[test]
    fn rstar_yields_increasing_dissimilarity() {
        rstar_yields_increasing_dissimilarity_for::<CentroidLinkage>();
        rstar_yields_increasing_dissimilarity_for::<WardLinkage>();
        rstar_yields_increasing_dissimilarity_for::<RadiusLinkage>();
    }

    /// The work per particle (nearest-neighbour queries, candidates examined, R*-tree nodes
    /// and clusters visited) stays flat, or for the visits grows like the tree's depth, as N
    /// grows tenfold on a Plummer sphere with a halo to r = 50: the build is O(N log N).
    /// (Before the node bounds, the seeded depth-first search and the greedy-like chain
    /// starts, Ward's candidates per query grew from 1.7 at N = 1e4 to 8.9 at 1e5.)
    #[test]
    fn work_per_particle_is_flat_in_n() {
        for kind in Dissimilarity::ALL {
            let per = |n: usize| {
                let (pos, _, mass) = plummer(n, 1.0, 1.0, 50.0, 4);
                let (_, _, s) = build(&pos, &mass, 12, kind, Boundary::Open);
                let n = n as f64;
                (
                    s.queries as f64 / n,
                    s.candidates as f64 / n,
                    s.visits as f64 / n,
                )
            };
            let (q1, c1, v1) = per(2_000);
            let (q2, c2, v2) = per(20_000);
            println!(
                "{kind:?}: queries/particle {q1:.2} -> {q2:.2}, candidates {c1:.1} -> {c2:.1}, \
                 visits {v1:.0} -> {v2:.0}"
            );
            assert!(q2 < 1.2 * q1 && c2 < 1.2 * c1, "{kind:?}");
            // log(2e4)/log(2e3) = 1.3
            assert!(v2 < 1.5 * v1, "{kind:?}");
        }
    }

    #[test]
    fn start_queue_pops_by_quarter_octave() {
        let mut q = StartQueue::default();
        for (k, key) in [4.0, 0.0, 1.0, 1.1, f64::INFINITY, 1e-300, 2.0]
            .into_iter()
            .enumerate()
        {
            q.push(key, k);
        }
        let order: Vec<usize> = std::iter::from_fn(|| q.pop()).collect();
        // 1.0 and 1.1 share a bucket (last in, first out); every other key is alone.
        assert_eq!(order, vec![1, 5, 3, 2, 6, 0, 4]);
        q.push(3.0, 7);
        q.push(0.5, 8);
        assert_eq!((q.pop(), q.pop(), q.pop()), (Some(8), Some(7), None));
    }

    #[test]
    fn fmm_on_a_clustered_tree_matches_the_direct_sum() {
        let n = 5000;
        let (pos, _, mass) = plummer(n, 1.0, 1.0, 50.0, 2);
        let eps = vec![1e-3; n];
        for kind in Dissimilarity::ALL {
            let (tree, order, _) = build(&pos, &mass, 12, kind, Boundary::Open);
            let tpos: Vec<_> = order.iter().map(|&i| pos[i]).collect();
            let tmass: Vec<_> = order.iter().map(|&i| mass[i]).collect();
            let f = fmm_gravity(&tree, &tpos, &tmass, &eps, &GravityParams::default()).unwrap();
            let d = direct_gravity(&tpos, &tmass, &eps, 1.0);
            let mut e: Vec<f64> = (0..n)
                .map(|i| dist2(f.acc[i], d.acc[i]).sqrt() / dist2(d.acc[i], [0.0; 3]).sqrt())
                .collect();
            e.sort_by(f64::total_cmp);
            let p99 = e[(n - 1) * 99 / 100];
            println!("{kind:?}: 99th percentile {p99:.2e}");
            assert!(p99 <= 2e-3, "{kind:?}: {p99}");
        }
    }
}
