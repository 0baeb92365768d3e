//! Neighbour search on the tree: range queries grouped by leaf, the symmetric
//! query that SPH forces need, all-k-nearest neighbours for a first guess of h, and the
//! brute-force references the tests compare against.

use crate::boundary::Boundary;
use crate::kernel::SUPPORT;
use crate::tree::{PairVisitor, Tree};
use rayon::prelude::*;
use std::ops::Range;

/// Appends to `out` the particle ranges of every leaf whose box comes within `radius` of the
/// box `lo..hi`: a superset of all particles within `radius` of any point of that box.
pub fn ranges_within(
    tree: &Tree,
    lo: &[f64; 3],
    hi: &[f64; 3],
    radius: f64,
    out: &mut Vec<Range<usize>>,
) {
    let r2 = radius * radius;
    let mut stack = Vec::with_capacity(64);
    stack.push(0u32);
    while let Some(i) = stack.pop() {
        let n = &tree.nodes[i as usize];
        if box_distance2(&tree.boundary, lo, hi, &n.lo, &n.hi) >= r2 {
            continue;
        }
        if n.is_leaf() {
            tree.note_reached(i as usize);
            push_range(out, n.range());
        } else {
            stack.push(n.right);
            stack.push(i + 1);
        }
    }
}

/// Merges consecutive ranges, which are common because leaves are stored in order.
#[inline]
fn push_range(out: &mut Vec<Range<usize>>, r: Range<usize>) {
    if let Some(last) = out.last_mut() {
        if last.end == r.start {
            last.end = r.end;
            return;
        }
    }
    out.push(r);
}

/// The candidate neighbours of one leaf, copied into contiguous arrays with each position
/// moved to its periodic image nearest the leaf's centre, so that the per-pair loops are
/// plain subtractions (no minimum-image branches) over memory that streams.
#[derive(Clone, Debug, Default)]
pub struct Candidates {
    pub x: Vec<f64>,
    pub y: Vec<f64>,
    pub z: Vec<f64>,
    /// Tree-order index of each candidate.
    pub idx: Vec<u32>,
    /// Positions relative to the leaf centre in f32, for the branch-free pre-filter.
    rx: Vec<f32>,
    ry: Vec<f32>,
    rz: Vec<f32>,
    centre: [f64; 3],
    /// True when the shift to the nearest image is not valid for every pair of this leaf
    /// (search radius plus leaf size beyond half the box): pairs must then use
    /// [`Boundary::separation`].
    pub needs_min_image: bool,
}

impl Candidates {
    pub fn len(&self) -> usize {
        self.idx.len()
    }

    pub fn is_empty(&self) -> bool {
        self.idx.is_empty()
    }

    /// Fills the set from `ranges` for a leaf with box `lo..hi`, searched to `radius`.
    pub fn gather(
        &mut self,
        boundary: &Boundary,
        pos: &[[f64; 3]],
        ranges: &[Range<usize>],
        lo: &[f64; 3],
        hi: &[f64; 3],
        radius: f64,
    ) {
        self.x.clear();
        self.y.clear();
        self.z.clear();
        self.idx.clear();
        self.rx.clear();
        self.ry.clear();
        self.rz.clear();
        let c = [
            0.5 * (lo[0] + hi[0]),
            0.5 * (lo[1] + hi[1]),
            0.5 * (lo[2] + hi[2]),
        ];
        self.centre = c;
        // The nearest image of b to the centre is the nearest to any a of the leaf when the
        // pair distance that matters (< radius) plus the leaf's half-extent is below L/2.
        self.needs_min_image = match boundary {
            Boundary::Open => false,
            Boundary::Periodic(l) => (0..3).any(|k| radius + 0.5 * (hi[k] - lo[k]) >= 0.5 * l[k]),
        };
        for r in ranges {
            for b in r.clone() {
                let mut x = pos[b];
                if let Boundary::Periodic(l) = boundary {
                    if !self.needs_min_image {
                        for k in 0..3 {
                            let d = x[k] - c[k];
                            if d > 0.5 * l[k] {
                                x[k] -= l[k];
                            } else if d < -0.5 * l[k] {
                                x[k] += l[k];
                            }
                        }
                    }
                }
                self.x.push(x[0]);
                self.y.push(x[1]);
                self.z.push(x[2]);
                self.rx.push((x[0] - c[0]) as f32);
                self.ry.push((x[1] - c[1]) as f32);
                self.rz.push((x[2] - c[2]) as f32);
                self.idx.push(b as u32);
            }
        }
    }

    /// Candidates that may lie within `sqrt(r2max)` of `xa` (a superset: an f32 pre-filter
    /// with a relative margin of 1e-4 far above f32 round-off; callers test exactly in f64).
    /// Branch-free and in blocks of 8 that the compiler vectorises.
    pub fn prefilter(&self, xa: [f64; 3], r2max: f64, out: &mut Vec<u32>) {
        let r2 = (r2max * (1.0 + 1e-4)) as f32;
        self.prefilter_with(xa, out, |_, d2| d2 < r2);
    }

    #[inline(always)]
    fn prefilter_with(&self, xa: [f64; 3], out: &mut Vec<u32>, keep: impl Fn(usize, f32) -> bool) {
        const B: usize = 8;
        let n = self.len();
        out.clear();
        if self.needs_min_image {
            out.extend(0..n as u32);
            return;
        }
        out.resize(n + B, 0);
        let q = self.relative(xa);
        let (xs, ys, zs) = (&self.rx[..n], &self.ry[..n], &self.rz[..n]);
        let mut k = 0;
        let mut base = 0;
        for ((cx, cy), cz) in xs
            .chunks_exact(B)
            .zip(ys.chunks_exact(B))
            .zip(zs.chunks_exact(B))
        {
            let mut d2 = [0f32; B];
            for l in 0..B {
                let (dx, dy, dz) = (q[0] - cx[l], q[1] - cy[l], q[2] - cz[l]);
                d2[l] = dx * dx + dy * dy + dz * dz;
            }
            for l in 0..B {
                out[k] = (base + l) as u32;
                k += keep(base + l, d2[l]) as usize;
            }
            base += B;
        }
        for j in base..n {
            let (dx, dy, dz) = (q[0] - xs[j], q[1] - ys[j], q[2] - zs[j]);
            out[k] = j as u32;
            k += keep(j, dx * dx + dy * dy + dz * dz) as usize;
        }
        out.truncate(k);
    }

    #[inline]
    fn relative(&self, xa: [f64; 3]) -> [f32; 3] {
        [
            (xa[0] - self.centre[0]) as f32,
            (xa[1] - self.centre[1]) as f32,
            (xa[2] - self.centre[2]) as f32,
        ]
    }

    /// Separation `x_a - x_b` of candidate `j` from the point `xa` of the leaf.
    #[inline(always)]
    pub fn separation(&self, boundary: &Boundary, xa: [f64; 3], j: usize) -> [f64; 3] {
        let d = [xa[0] - self.x[j], xa[1] - self.y[j], xa[2] - self.z[j]];
        if self.needs_min_image {
            boundary.separation(d, [0.0; 3])
        } else {
            d
        }
    }
}

/// For each particle `a` (tree order), the sorted indices `b != a` with
/// `|r_ab| < SUPPORT * h_a` (the gather neighbours that enter the density sum): leaf ranges
/// from [`ranges_within`] (as the density solve uses them), [`Candidates`] with periodic
/// images resolved per leaf, the f32 pre-filter, then the exact f64 test. (The density solve
/// keeps its own arrays with the same image rule and tests in f64 only.)
pub fn gather_neighbours(tree: &Tree, pos: &[[f64; 3]], h: &[f64]) -> Vec<Vec<u32>> {
    tree.leaves
        .par_iter()
        .flat_map_iter(|&leaf| {
            let node = &tree.nodes[leaf as usize];
            let radius = SUPPORT * h[node.range()].iter().cloned().fold(0.0, f64::max);
            let mut ranges = Vec::new();
            ranges_within(tree, &node.lo, &node.hi, radius, &mut ranges);
            let mut set = Candidates::default();
            set.gather(&tree.boundary, pos, &ranges, &node.lo, &node.hi, radius);
            let mut sel = Vec::new();
            node.range()
                .map(|a| {
                    let r2max = (SUPPORT * h[a]).powi(2);
                    set.prefilter(pos[a], r2max, &mut sel);
                    let mut list: Vec<u32> = sel
                        .iter()
                        .filter(|&&j| {
                            let d = set.separation(&tree.boundary, pos[a], j as usize);
                            set.idx[j as usize] as usize != a
                                && d[0] * d[0] + d[1] * d[1] + d[2] * d[2] < r2max
                        })
                        .map(|&j| set.idx[j as usize])
                        .collect();
                    list.sort_unstable();
                    list
                })
                .collect::<Vec<_>>()
        })
        .collect()
}

/// The pairs of the symmetric SPH loops, `r_ab < SUPPORT max(h_a, h_b)`, each visited once
/// by the dual-tree walk ([`Tree::mutual_walk`]). Implementors say where a particle is, how
/// far its kernel reaches, and what a pair does; [`SymmetricSearch`] finds the pairs.
pub trait SphPairs: Sync {
    type Acc: Send;
    fn position(&self, i: usize) -> [f64; 3];
    /// `(SUPPORT h_i)^2`.
    fn support2(&self, i: usize) -> f64;
    /// The pair `i, j` (tree order) with `d = x_i - x_j` for the interacting image.
    fn pair(
        &self,
        i: usize,
        j: usize,
        d: [f64; 3],
        r2: f64,
        oi: &mut Self::Acc,
        oj: &mut Self::Acc,
    );
}

/// The symmetric neighbour search as a [`PairVisitor`]: nodes interact when their boxes come
/// within `SUPPORT max(h_max)`; leaf pairs use one periodic image shift when it is right for
/// every pair. Needs [`Tree::update_h_max`].
pub struct SymmetricSearch<'a, P>(pub &'a P);

impl<P: SphPairs> PairVisitor for SymmetricSearch<'_, P> {
    type Acc = P::Acc;
    type Scratch = ();

    fn interacts(&self, tree: &Tree, a: usize, b: usize) -> bool {
        nodes_within(tree, a, b)
    }

    fn leaf_self(&self, tree: &Tree, a: usize, out: &mut [P::Acc], _: &mut ()) {
        let rg = tree.nodes[a].range();
        for i in rg.clone() {
            for j in i + 1..rg.end {
                let d = tree
                    .boundary
                    .separation(self.0.position(i), self.0.position(j));
                let r2 = d[0] * d[0] + d[1] * d[1] + d[2] * d[2];
                if r2 < self.0.support2(i) || r2 < self.0.support2(j) {
                    let (lo, hi) = out.split_at_mut(j - rg.start);
                    self.0.pair(i, j, d, r2, &mut lo[i - rg.start], &mut hi[0]);
                }
            }
        }
    }

    fn leaf_pair(
        &self,
        tree: &Tree,
        a: usize,
        b: usize,
        out_a: &mut [P::Acc],
        out_b: &mut [P::Acc],
        _: &mut (),
    ) {
        let (na, nb) = (&tree.nodes[a], &tree.nodes[b]);
        let shift = image_shift(tree, na, nb);
        for (i, oi) in na.range().zip(out_a.iter_mut()) {
            let xi = self.0.position(i);
            for (j, oj) in nb.range().zip(out_b.iter_mut()) {
                let xj = self.0.position(j);
                let d = match shift {
                    Some(s) => [
                        xi[0] - xj[0] - s[0],
                        xi[1] - xj[1] - s[1],
                        xi[2] - xj[2] - s[2],
                    ],
                    None => tree.boundary.separation(xi, xj),
                };
                let r2 = d[0] * d[0] + d[1] * d[1] + d[2] * d[2];
                if r2 < self.0.support2(i) || r2 < self.0.support2(j) {
                    self.0.pair(i, j, d, r2, oi, oj);
                }
            }
        }
    }
}

/// Whether nodes `a` and `b` come within `SUPPORT max(h_max)` of each other: the symmetric
/// search's node test. Needs [`Tree::update_h_max`].
#[inline(always)]
pub(crate) fn nodes_within(tree: &Tree, a: usize, b: usize) -> bool {
    let (na, nb) = (&tree.nodes[a], &tree.nodes[b]);
    let h = if na.h_max > nb.h_max {
        na.h_max
    } else {
        nb.h_max
    };
    let r = SUPPORT * h;
    box_distance2(&tree.boundary, &na.lo, &na.hi, &nb.lo, &nb.hi) < r * r
}

/// [`Boundary::box_distance2`] (the same arithmetic, so the same result) written with
/// selects, inlined into the walks, where it is called once per node pair.
#[inline(always)]
pub(crate) fn box_distance2(
    boundary: &Boundary,
    lo_a: &[f64; 3],
    hi_a: &[f64; 3],
    lo_b: &[f64; 3],
    hi_b: &[f64; 3],
) -> f64 {
    let l = match boundary {
        Boundary::Periodic(l) => *l,
        Boundary::Open => [f64::INFINITY; 3],
    };
    let mut d2 = 0.0;
    for k in 0..3 {
        let ca = 0.5 * (lo_a[k] + hi_a[k]);
        let cb = 0.5 * (lo_b[k] + hi_b[k]);
        let half = 0.5 * (hi_a[k] - lo_a[k]) + 0.5 * (hi_b[k] - lo_b[k]);
        let d = (ca - cb).abs();
        // Nearest image per axis; never taken when open (L = infinity).
        let d = if d > l[k] - d { l[k] - d } else { d };
        let gap = d - half;
        d2 += if gap > 0.0 { gap * gap } else { 0.0 };
    }
    d2
}

/// The periodic shift to add to leaf b's positions so that they are the images nearest to
/// leaf a, if one shift is right for every pair that can interact (the two leaves plus the
/// largest support fit in half the box); otherwise each pair takes its own minimum image.
pub(crate) fn image_shift(
    tree: &Tree,
    na: &crate::tree::Node,
    nb: &crate::tree::Node,
) -> Option<[f64; 3]> {
    let Boundary::Periodic(l) = tree.boundary else {
        return Some([0.0; 3]);
    };
    let reach = SUPPORT * na.h_max.max(nb.h_max);
    let mut s = [0.0; 3];
    for k in 0..3 {
        let ext = 0.5 * (na.hi[k] - na.lo[k]) + 0.5 * (nb.hi[k] - nb.lo[k]);
        if reach + ext >= 0.5 * l[k] {
            return None;
        }
        let dc = 0.5 * (na.lo[k] + na.hi[k]) - 0.5 * (nb.lo[k] + nb.hi[k]);
        s[k] = if dc > 0.5 * l[k] {
            l[k]
        } else if dc < -0.5 * l[k] {
            -l[k]
        } else {
            0.0
        };
    }
    Some(s)
}

/// For each particle `a`, the sorted indices `b != a` with `|r_ab| < SUPPORT max(h_a, h_b)`,
/// found by [`SymmetricSearch`], the search the SPH force runs on. Needs
/// [`Tree::update_h_max`].
pub fn symmetric_neighbours(tree: &Tree, pos: &[[f64; 3]], h: &[f64]) -> Vec<Vec<u32>> {
    struct Lists<'a> {
        pos: &'a [[f64; 3]],
        h: &'a [f64],
    }
    impl SphPairs for Lists<'_> {
        type Acc = Vec<u32>;
        fn position(&self, i: usize) -> [f64; 3] {
            self.pos[i]
        }
        fn support2(&self, i: usize) -> f64 {
            (SUPPORT * self.h[i]).powi(2)
        }
        fn pair(
            &self,
            i: usize,
            j: usize,
            _: [f64; 3],
            _: f64,
            oi: &mut Vec<u32>,
            oj: &mut Vec<u32>,
        ) {
            oi.push(j as u32);
            oj.push(i as u32);
        }
    }
    let mut out = vec![Vec::new(); pos.len()];
    tree.mutual_walk(&SymmetricSearch(&Lists { pos, h }), &mut out);
    for l in out.iter_mut() {
        l.sort_unstable();
    }
    out
}

/// Brute-force reference for [`gather_neighbours`] (O(N^2); tests only).
pub fn brute_force_gather(pos: &[[f64; 3]], h: &[f64], boundary: Boundary) -> Vec<Vec<u32>> {
    brute_force(pos, |a, _| SUPPORT * h[a], boundary)
}

/// Brute-force reference for [`symmetric_neighbours`] (O(N^2); tests only).
pub fn brute_force_symmetric(pos: &[[f64; 3]], h: &[f64], boundary: Boundary) -> Vec<Vec<u32>> {
    brute_force(pos, |a, b| SUPPORT * h[a].max(h[b]), boundary)
}

fn brute_force(
    pos: &[[f64; 3]],
    radius: impl Fn(usize, usize) -> f64 + Sync,
    boundary: Boundary,
) -> Vec<Vec<u32>> {
    (0..pos.len())
        .into_par_iter()
        .map(|a| {
            (0..pos.len())
                .filter(|&b| {
                    let d = boundary.separation(pos[a], pos[b]);
                    let r = radius(a, b);
                    b != a && d[0] * d[0] + d[1] * d[1] + d[2] * d[2] < r * r
                })
                .map(|b| b as u32)
                .collect()
        })
        .collect()
}

/// Distance from each particle to its k-th nearest other particle (all-k-nearest-neighbours
/// on the tree, best-first with pruning; O(k N log N) for bounded density contrast). Returns
/// `f64::INFINITY` where fewer than k others exist.
pub fn knn_distance(tree: &Tree, pos: &[[f64; 3]], k: usize) -> Vec<f64> {
    if k == 0 {
        return vec![0.0; pos.len()];
    }
    (0..pos.len())
        .into_par_iter()
        .map_init(
            || (Vec::with_capacity(2 * k), Vec::with_capacity(64)),
            |(best, stack): &mut (Vec<f64>, Vec<(f64, u32)>), a| {
                best.clear();
                stack.clear();
                let x = pos[a];
                // `best` collects squared distances below `bound`, unsorted; at 2k it is cut
                // to its k smallest (a selection, O(k)), whose largest is the new bound. This
                // keeps inserts O(1) amortised (a sorted insert moved up to k values).
                let mut bound = f64::INFINITY;
                let cut = |best: &mut Vec<f64>| {
                    best.select_nth_unstable_by(k - 1, f64::total_cmp);
                    best.truncate(k);
                    // The selection leaves the k-th smallest last, the others not above it.
                    best[k - 1]
                };
                stack.push((0.0, 0));
                while let Some((d2, i)) = stack.pop() {
                    if d2 >= bound {
                        continue;
                    }
                    let n = &tree.nodes[i as usize];
                    if n.is_leaf() {
                        for b in n.range() {
                            if b == a {
                                continue;
                            }
                            let d = tree.boundary.separation(x, pos[b]);
                            let r2 = d[0] * d[0] + d[1] * d[1] + d[2] * d[2];
                            if r2 < bound {
                                best.push(r2);
                                if best.len() == 2 * k {
                                    bound = cut(best);
                                }
                            }
                        }
                    } else {
                        let l = &tree.nodes[i as usize + 1];
                        let r = &tree.nodes[n.right as usize];
                        let dl = tree.boundary.box_distance2(&x, &x, &l.lo, &l.hi);
                        let dr = tree.boundary.box_distance2(&x, &x, &r.lo, &r.hi);
                        // Nearer child popped first.
                        if dl < dr {
                            stack.push((dr, n.right));
                            stack.push((dl, i + 1));
                        } else {
                            stack.push((dl, i + 1));
                            stack.push((dr, n.right));
                        }
                    }
                }
                if best.len() < k {
                    f64::INFINITY
                } else {
                    cut(best).sqrt()
                }
            },
        )
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::ics::random::SplitMix64;
    use crate::tree::SplitRule;

    /// A Plummer-like cloud (core radius 0.05) with h varying by more than 100x from centre
    /// to edge, as the issue asks.
    fn plummer_like(n: usize, seed: u64) -> (Vec<[f64; 3]>, Vec<f64>) {
        let mut rng = SplitMix64::new(seed);
        let mut pos = Vec::with_capacity(n);
        let mut h = Vec::with_capacity(n);
        while pos.len() < n {
            let u: f64 = rng.next_f64().max(1e-12);
            let r = 0.05 / (u.powf(-2.0 / 3.0) - 1.0).sqrt();
            if r > 3.0 {
                continue;
            }
            let g = rng.gaussian3();
            let gn = (g[0] * g[0] + g[1] * g[1] + g[2] * g[2]).sqrt();
            pos.push([
                r * g[0] / gn + 1.5,
                r * g[1] / gn + 1.5,
                r * g[2] / gn + 1.5,
            ]);
            // Local density of Plummer ~ (1 + r^2/a^2)^(-5/2): h ~ rho^(-1/3).
            h.push(0.004 * (1.0 + r * r / 0.0025).powf(5.0 / 6.0).min(400.0));
        }
        (pos, h)
    }

    #[test]
    fn gather_and_symmetric_match_brute_force_on_clustered_variable_h() {
        let (pos, h) = plummer_like(6000, 5);
        let ratio =
            h.iter().cloned().fold(0.0, f64::max) / h.iter().cloned().fold(f64::INFINITY, f64::min);
        assert!(ratio > 100.0, "h varies by {ratio}");
        // Every tree builder, the clustering ones included, serves the same search.
        for (boundary, split) in [Boundary::Open, Boundary::Periodic([3.0; 3])]
            .into_iter()
            .flat_map(|b| SplitRule::ALL.map(|s| (b, s)))
        {
            let pos: Vec<_> = pos.iter().map(|&p| boundary.wrap(p)).collect();
            let (mut tree, order) = Tree::build(&pos, 12, split, boundary);
            let tpos: Vec<_> = order.iter().map(|&i| pos[i]).collect();
            let th: Vec<_> = order.iter().map(|&i| h[i]).collect();
            tree.update_h_max(&th);
            let bg = brute_force_gather(&tpos, &th, boundary);
            assert_eq!(gather_neighbours(&tree, &tpos, &th), bg, "{split:?}");
            assert_eq!(
                symmetric_neighbours(&tree, &tpos, &th),
                brute_force_symmetric(&tpos, &th, boundary),
                "{split:?}"
            );
        }
    }

    #[test]
    fn knn_matches_brute_force() {
        let (pos, _) = plummer_like(3000, 9);
        for boundary in [Boundary::Open, Boundary::Periodic([3.0; 3])] {
            let pos: Vec<_> = pos.iter().map(|&p| boundary.wrap(p)).collect();
            let (tree, order) = Tree::build(&pos, 8, SplitRule::Midpoint, boundary);
            let tpos: Vec<_> = order.iter().map(|&i| pos[i]).collect();
            let k = 32;
            let fast = knn_distance(&tree, &tpos, k);
            for a in (0..tpos.len()).step_by(7) {
                let mut d: Vec<f64> = (0..tpos.len())
                    .filter(|&b| b != a)
                    .map(|b| {
                        let s = boundary.separation(tpos[a], tpos[b]);
                        s[0] * s[0] + s[1] * s[1] + s[2] * s[2]
                    })
                    .collect();
                d.sort_by(f64::total_cmp);
                assert_eq!(fast[a], d[k - 1].sqrt());
            }
        }
    }
}
