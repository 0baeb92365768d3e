//! P2P: leaf pairs and a leaf with itself, by the vector row kernels of [`crate::gravity::simd`]
//! (Newtonian, or with the pairs inside the softening handed back to the exact kernel), and
//! their one-sided forms for leaves with few targets.

use super::targets::Ids;
use super::upward::Upward;
use super::walk::{Counts, ParticleAcc, Walk};
use crate::arch::{dispatch, Isa};
use crate::gravity::simd;
use crate::gravity::softening::{pair_potential_and_force, SUPPORT_PER_EPS};
use crate::tree::Tree;

/// Each particle's position and `G m` as the vectorised leaf-pair kernels take them, read
/// from the particle arrays in place (a struct-of-arrays copy cost 32 bytes per particle;
/// the kernels copy each leaf into their own buffers anyway).
pub(super) struct Soa<'a> {
    pos: &'a [[f64; 3]],
    mass: &'a [f64],
    g: f64,
}

impl<'a> Soa<'a> {
    pub(super) fn new(pos: &'a [[f64; 3]], mass: &'a [f64], g: f64) -> Soa<'a> {
        Soa { pos, mass, g }
    }

    /// `[x, y, z, G m]` of particle `i`.
    #[inline(always)]
    pub(super) fn row(&self, i: usize) -> [f64; 4] {
        let x = self.pos[i];
        [x[0], x[1], x[2], self.g * self.mass[i]]
    }
}

/// Largest leaf the vectorised P2P takes (larger ones use the scalar loop).
pub(super) const P2P_MAX: usize = 64;

/// The f32 P2P's cost of `rows` particles against `lanes` ones, in passes of one lane
/// vector: two rows at a time, each pair of rows also reduced and converted (about one
/// pass, perf). Beyond [`P2P_MAX`] lanes, the scalar loop (never chosen).
fn rows_cost(rows: usize, lanes: usize) -> usize {
    if lanes > P2P_MAX {
        return usize::MAX;
    }
    rows.div_ceil(2) * (lanes.div_ceil(simd::PAD32) + 1)
}

impl Walk<'_> {
    #[inline(always)]
    pub(super) fn pair(&self, i: usize, j: usize, oi: &mut ParticleAcc, oj: &mut ParticleAcc) {
        let (xi, xj) = (self.pos[i], self.pos[j]);
        let d = [xi[0] - xj[0], xi[1] - xj[1], xi[2] - xj[2]];
        let r2 = d[0] * d[0] + d[1] * d[1] + d[2] * d[2];
        let (phi, f) = pair_potential_and_force(r2, self.eps.at(i), self.eps.at(j));
        let (gi, gj) = (self.g * self.mass[j], self.g * self.mass[i]);
        for k in 0..3 {
            oi.acc[k] -= gi * f * d[k];
            oj.acc[k] += gj * f * d[k];
        }
        oi.pot += gi * phi;
        oj.pot += gj * phi;
    }

    pub(super) fn p2p_self(&self, a: usize, na: &mut Counts, pa: &mut [ParticleAcc]) {
        let rg = self.tree.nodes[a].range();
        na.p2p += (rg.len() * rg.len().saturating_sub(1) / 2) as u64;
        if rg.len() <= P2P_MAX {
            if self.mixed {
                self.p2p_near_mixed(a, rg, pa, None);
            } else {
                self.p2p_near(rg, pa, None);
            }
            return;
        }
        for i in 0..rg.len() {
            for j in i + 1..rg.len() {
                let (lo, hi) = pa.split_at_mut(j);
                self.pair(rg.start + i, rg.start + j, &mut lo[i], &mut hi[0]);
            }
        }
    }

    pub(super) fn p2p_mutual(
        &self,
        a: usize,
        na: &mut Counts,
        pa: &mut [ParticleAcc],
        b: usize,
        pb: &mut [ParticleAcc],
    ) {
        let (ra, rb) = (self.tree.nodes[a].range(), self.tree.nodes[b].range());
        if self.mixed && rows_cost(rb.len(), ra.len()) < rows_cost(ra.len(), rb.len()) {
            // B's rows against A's lanes: the same pair, fewer passes (the one-sided paths
            // below take the same roles, so targets keep the full solve's bits).
            self.p2p_oriented(b, na, pb, a, pa);
        } else {
            self.p2p_oriented(a, na, pa, b, pb);
        }
    }

    /// [`Self::p2p_mutual`] with A's particles as the kernels' rows and B's as their lanes.
    fn p2p_oriented(
        &self,
        a: usize,
        na: &mut Counts,
        pa: &mut [ParticleAcc],
        b: usize,
        pb: &mut [ParticleAcc],
    ) {
        let (ra, rb) = (self.tree.nodes[a].range(), self.tree.nodes[b].range());
        let (ka, kb) = (self.targets.of(self.tree, a), self.targets.of(self.tree, b));
        // A's targets against all of B and all of A against B's targets, when that is no more
        // pairs than the whole mutual kernel (whose sums at non-targets are dropped): the
        // one-sided row kernels do less per pair.
        let one_sided = ka.len() * rb.len() + ra.len() * kb.len();
        if one_sided <= ra.len() * rb.len() {
            na.p2p += one_sided as u64;
            self.p2p_targets(ra, ka, pa, a, rb, kb, pb, b);
            return;
        }
        na.p2p += (ra.len() * rb.len()) as u64;
        if rb.len() <= P2P_MAX {
            if self.beyond_softening(a, b) {
                if self.mixed {
                    self.p2p_newtonian_mixed(a, ra, pa, b, rb, pb);
                } else {
                    self.p2p_newtonian(ra, pa, rb, pb);
                }
            } else if self.mixed {
                self.p2p_near_mixed(a, ra, pa, Some((b, rb, pb)));
            } else {
                self.p2p_near(ra, pa, Some((rb, pb)));
            }
            return;
        }
        for (i, oi) in ra.clone().zip(pa.iter_mut()) {
            for (j, oj) in rb.clone().zip(pb.iter_mut()) {
                self.pair(i, j, oi, oj);
            }
        }
    }
}

impl Walk<'_> {
    /// Whether every particle pair of leaves `a` and `b` is farther apart than the softening
    /// support (their boxes are), so that the force is exactly Newtonian and `r > 0`.
    pub(super) fn beyond_softening(&self, a: usize, b: usize) -> bool {
        let (na, nb) = (&self.tree.nodes[a], &self.tree.nodes[b]);
        let mut gap2 = 0.0;
        for k in 0..3 {
            let g = (nb.lo[k] - na.hi[k]).max(na.lo[k] - nb.hi[k]).max(0.0);
            gap2 += g * g;
        }
        let h = self.up.geom_of(a).hsoft.max(self.up.geom_of(b).hsoft);
        gap2 > h * h && gap2 > 0.0
    }

    /// Newtonian mutual P2P of two leaves: each particle of A against all of B at once in
    /// vector registers ([`crate::gravity::simd`]), B padded to a multiple of the lane count with
    /// zero-mass copies of its first particle (finite `r`, no contribution).
    pub(super) fn p2p_newtonian(
        &self,
        ra: std::ops::Range<usize>,
        pa: &mut [ParticleAcc],
        rb: std::ops::Range<usize>,
        pb: &mut [ParticleAcc],
    ) {
        let s = &self.soa;
        let nb = rb.len();
        let padded = nb.div_ceil(simd::PAD) * simd::PAD;
        P2P_SCRATCH.with_borrow_mut(|w| {
            fill_target(w, s, nb, padded, |j| rb.start + j);
            let (mut buf, _) = w.buffers(padded);
            let add = |oi: &mut ParticleAcc, a: [f64; 4]| {
                oi.acc[0] += a[0];
                oi.acc[1] += a[1];
                oi.acc[2] += a[2];
                oi.pot += a[3];
            };
            // Two source rows per pass over B (the same sums as one at a time).
            let row = |i: usize| s.row(i);
            let mut pairs = pa[..ra.len()].chunks_exact_mut(2);
            for (c, o) in (&mut pairs).enumerate() {
                let i = ra.start + 2 * c;
                let [a0, a1] = simd::p2p_rows2(self.isa, [row(i), row(i + 1)], &mut buf);
                add(&mut o[0], a0);
                add(&mut o[1], a1);
            }
            if let [oi] = pairs.into_remainder() {
                let [x, y, z, g] = row(ra.end - 1);
                add(oi, simd::p2p_row(self.isa, x, y, z, g, &mut buf));
            }
            w.add_to(pb, nb);
        });
    }
}

impl Walk<'_> {
    /// The one-sided halves of [`Self::p2p_mutual`] for leaves with few targets: the rows of
    /// A's targets `ka` against all of B, then every row of A against B's targets `kb` alone in
    /// the target buffer. The kernels' lanes are independent and every sum takes its terms in
    /// the mutual kernel's order, so each target gets the same bits.
    #[allow(clippy::too_many_arguments)]
    pub(super) fn p2p_targets(
        &self,
        ra: std::ops::Range<usize>,
        ka: Ids<'_>,
        pa: &mut [ParticleAcc],
        a: usize,
        rb: std::ops::Range<usize>,
        kb: Ids<'_>,
        pb: &mut [ParticleAcc],
        b: usize,
    ) {
        if rb.len() <= P2P_MAX {
            let newtonian = self.beyond_softening(a, b);
            if self.mixed {
                let fr = self.frame(a, b);
                if !ka.is_empty() {
                    self.p2p_rows_mixed(ka, ra.start, pa, rb.clone(), &fr, newtonian);
                }
                if !kb.is_empty() {
                    self.p2p_to_targets_mixed(ra, kb, rb.start, pb, &fr, newtonian);
                }
                return;
            }
            if !ka.is_empty() {
                self.p2p_rows(ka, ra.start, pa, rb.clone(), newtonian);
            }
            if !kb.is_empty() {
                self.p2p_to_targets(ra, kb, rb.start, pb, newtonian);
            }
            return;
        }
        let mut spare = ParticleAcc::default();
        for i in ka.iter() {
            for j in rb.clone() {
                self.pair(i, j, &mut pa[i - ra.start], &mut spare);
            }
        }
        for i in ra {
            for j in kb.iter() {
                self.pair(i, j, &mut spare, &mut pb[j - rb.start]);
            }
        }
    }

    /// The rows of particles `rows` (of leaf A, whose outputs `pa` start at particle `a0`)
    /// against all of leaf B, as in [`Self::p2p_newtonian`] (`newtonian`) or
    /// [`Self::p2p_near`]; B's sums are dropped.
    pub(super) fn p2p_rows(
        &self,
        rows: Ids<'_>,
        a0: usize,
        pa: &mut [ParticleAcc],
        rb: std::ops::Range<usize>,
        newtonian: bool,
    ) {
        let s = &self.soa;
        let nb = rb.len();
        let padded = nb.div_ceil(simd::PAD) * simd::PAD;
        let support2 = |i: usize| (SUPPORT_PER_EPS * self.eps.at(i)).powi(2);
        let row = |i: usize| s.row(i);
        P2P_SCRATCH.with_borrow_mut(|w| {
            fill_target(w, s, nb, padded, |j| rb.start + j);
            if newtonian {
                let (mut buf, _) = w.buffers(padded);
                // The rows' sums alone: B's are not wanted.
                let nr = rows.len();
                for c in 0..nr / 2 {
                    let (i, k) = (rows.get(2 * c), rows.get(2 * c + 1));
                    let [f0, f1] =
                        simd::p2p_rows2_sides::<true, false>(self.isa, [row(i), row(k)], &mut buf);
                    add_field(&mut pa[i - a0], f0);
                    add_field(&mut pa[k - a0], f1);
                }
                if nr % 2 == 1 {
                    let i = rows.get(nr - 1);
                    let f = simd::p2p_row_sides::<true, false>(self.isa, row(i), &mut buf);
                    add_field(&mut pa[i - a0], f);
                }
                return;
            }
            for j in 0..padded {
                w.h2[j] = support2(rb.start + if j < nb { j } else { 0 });
            }
            let (mut buf, h2) = w.buffers(padded);
            let mut spare = ParticleAcc::default();
            for i in rows.iter() {
                let oi = &mut pa[i - a0];
                let (f, mut left) =
                    simd::p2p_row_near(self.isa, row(i), support2(i), 0, nb, &mut buf, h2);
                add_field(oi, f);
                while left != 0 {
                    let j = left.trailing_zeros() as usize;
                    left &= left - 1;
                    self.pair(i, rb.start + j, oi, &mut spare);
                }
            }
        });
    }

    /// Every row of leaf A against B's particles `targets` alone (outputs `pb` start at
    /// particle `b0`), in the row order of [`Self::p2p_newtonian`] (`newtonian`) or
    /// [`Self::p2p_near`]; A's sums are dropped.
    pub(super) fn p2p_to_targets(
        &self,
        ra: std::ops::Range<usize>,
        targets: Ids<'_>,
        b0: usize,
        pb: &mut [ParticleAcc],
        newtonian: bool,
    ) {
        let s = &self.soa;
        let nb = targets.len();
        // Few targets: the buffer padded to the kernels' own lane count (the rows' sums,
        // which the padding would touch, are dropped here).
        let pad = simd::pad_for(self.isa);
        let padded = nb.div_ceil(pad) * pad;
        let support2 = |i: usize| (SUPPORT_PER_EPS * self.eps.at(i)).powi(2);
        let row = |i: usize| s.row(i);
        P2P_SCRATCH.with_borrow_mut(|w| {
            fill_target(w, s, nb, padded, |j| targets.get(j));
            if newtonian {
                // The target buffer's sums alone: the rows' are not wanted.
                let (mut buf, _) = w.buffers(padded);
                let mut i = ra.start;
                while i + 1 < ra.end {
                    simd::p2p_rows2_sides::<false, true>(self.isa, [row(i), row(i + 1)], &mut buf);
                    i += 2;
                }
                if i < ra.end {
                    simd::p2p_row_sides::<false, true>(self.isa, row(i), &mut buf);
                }
            } else {
                for j in 0..padded {
                    w.h2[j] = support2(targets.get(if j < nb { j } else { 0 }));
                }
                let (mut buf, h2) = w.buffers(padded);
                let mut spare = ParticleAcc::default();
                for i in ra {
                    let (_, mut left) =
                        simd::p2p_row_near(self.isa, row(i), support2(i), 0, nb, &mut buf, h2);
                    while left != 0 {
                        let j = targets.get(left.trailing_zeros() as usize);
                        left &= left - 1;
                        self.pair(i, j, &mut spare, &mut pb[j - b0]);
                    }
                }
            }
            for (k, j) in targets.iter().enumerate() {
                let oj = &mut pb[j - b0];
                oj.acc[0] += w.ax[k];
                oj.acc[1] += w.ay[k];
                oj.acc[2] += w.az[k];
                oj.pot += w.pot[k];
            }
        });
    }

    /// Mutual P2P of leaf A with leaf B (`Some`), or of leaf A with itself (`None`: each
    /// pair once), when some pairs may lie within the softening: the vector kernel takes the
    /// Newtonian pairs ([`simd::p2p_row_near`]) and the exact softened kernel the rest.
    /// B has at most [`P2P_MAX`] particles.
    pub(super) fn p2p_near(
        &self,
        ra: std::ops::Range<usize>,
        pa: &mut [ParticleAcc],
        mut other: Option<(std::ops::Range<usize>, &mut [ParticleAcc])>,
    ) {
        let s = &self.soa;
        let rb = other.as_ref().map_or(ra.clone(), |o| o.0.clone());
        let nb = rb.len();
        let padded = nb.div_ceil(simd::PAD) * simd::PAD;
        let support2 = |i: usize| (SUPPORT_PER_EPS * self.eps.at(i)).powi(2);
        P2P_SCRATCH.with_borrow_mut(|w| {
            fill_target(w, s, nb, padded, |j| rb.start + j);
            for j in 0..padded {
                w.h2[j] = support2(rb.start + if j < nb { j } else { 0 });
            }
            let (mut buf, h2) = w.buffers(padded);
            for (k, i) in ra.clone().enumerate() {
                let xi = s.row(i);
                let j0 = if other.is_none() { k + 1 } else { 0 };
                let (a, mut left) =
                    simd::p2p_row_near(self.isa, xi, support2(i), j0, nb, &mut buf, h2);
                for (d, v) in pa[k].acc.iter_mut().zip(a) {
                    *d += v;
                }
                pa[k].pot += a[3];
                // The pairs within the softening, by the exact kernel.
                while left != 0 {
                    let j = left.trailing_zeros() as usize;
                    left &= left - 1;
                    match other.as_mut() {
                        Some((_, pb)) => self.pair(i, rb.start + j, &mut pa[k], &mut pb[j]),
                        None => {
                            let (lo, hi) = pa.split_at_mut(j);
                            self.pair(i, rb.start + j, &mut lo[k], &mut hi[0]);
                        }
                    }
                }
            }
            let pb = match other {
                Some((_, pb)) => pb,
                None => pa,
            };
            w.add_to(pb, nb);
        });
    }
}

/// Each particle's position and `G m` in f32 relative to its gravity leaf L, for the
/// mixed-precision leaf pairs: `x' = (x - c_L) / s_L` about L's box centre `c_L`, with `s_L`
/// the power of two at least L's extent, and `G m k_L`, `k_L` the power of two with
/// `k_L G M_L <= 1` ([`leaf_scales`]). Made once per solve (16 bytes a particle, mixed only),
/// so that a leaf pair's [`Frame`] takes its particles by exact power-of-two products
/// instead of f64 conversions per pair, and as arrays (tree order) that the leaf buffers
/// copy in vector registers.
#[derive(Default)]
pub(super) struct Leaf32 {
    x: Vec<f32>,
    y: Vec<f32>,
    z: Vec<f32>,
    gm: Vec<f32>,
}

/// `(c_L, s_L, k_L, whether L has extent, whether it has mass)` of gravity leaf `l` ([`Leaf32`]).
fn leaf_scales(tree: &Tree, up: &Upward, g: f64, l: usize) -> ([f64; 3], f64, f64, bool, bool) {
    let nd = &tree.nodes[l];
    let ext = (0..3).map(|k| nd.hi[k] - nd.lo[k]).fold(0.0, f64::max);
    let gm = g * up.geom_of(l).mass;
    let c = [0, 1, 2].map(|d| 0.5 * (nd.lo[d] + nd.hi[d]));
    (
        c,
        pow2_above(ext),
        1.0 / pow2_above(gm),
        ext > 0.0,
        gm > 0.0,
    )
}

impl Leaf32 {
    /// The [`Leaf32`] of every particle (tree order), by the gravity leaves `leaf` (which
    /// tile the particles), in parallel over them.
    pub(super) fn new(
        tree: &Tree,
        up: &Upward,
        leaf: &[bool],
        pos: &[[f64; 3]],
        mass: &[f64],
        g: f64,
    ) -> Leaf32 {
        use rayon::prelude::*;
        let n = pos.len();
        let mut out = Leaf32 {
            x: vec![0.0; n],
            y: vec![0.0; n],
            z: vec![0.0; n],
            gm: vec![0.0; n],
        };
        // One leaf's particles `range` into its slices of the four arrays.
        let one = |l: usize, range: std::ops::Range<usize>, dst: [&mut [f32]; 4]| {
            let (c, s, k, _, _) = leaf_scales(tree, up, g, l);
            let inv_s = 1.0 / s;
            let [x, y, z, gm] = dst;
            for (j, i) in range.enumerate() {
                let p = pos[i];
                x[j] = ((p[0] - c[0]) * inv_s) as f32;
                y[j] = ((p[1] - c[1]) * inv_s) as f32;
                z[j] = ((p[2] - c[2]) * inv_s) as f32;
                gm[j] = (g * mass[i] * k) as f32;
            }
        };
        // Pre-order leaves follow each other in the particle order: the arrays split into
        // their slices, filled in parallel.
        let leaves: Vec<usize> = (0..tree.nodes.len()).filter(|&l| leaf[l]).collect();
        let range = |l: usize| tree.nodes[l].range();
        let tiled = leaves.first().is_none_or(|&l| range(l).start == 0)
            && leaves
                .windows(2)
                .all(|w| range(w[0]).end == range(w[1]).start)
            && leaves.last().map_or(0, |&l| range(l).end) == n;
        if !tiled {
            for &l in &leaves {
                let r = range(l);
                let [x, y, z, gm] = [&mut out.x, &mut out.y, &mut out.z, &mut out.gm];
                let dst = [x, y, z, gm].map(|a| &mut a[r.clone()]);
                one(l, r, dst);
            }
            return out;
        }
        let mut jobs = Vec::with_capacity(leaves.len());
        let mut rest = [
            &mut out.x[..],
            &mut out.y[..],
            &mut out.z[..],
            &mut out.gm[..],
        ];
        for &l in &leaves {
            let len = range(l).len();
            let mut head: [&mut [f32]; 4] = Default::default();
            for (h, r) in head.iter_mut().zip(rest.iter_mut()) {
                let (a, b) = std::mem::take(r).split_at_mut(len);
                (*h, *r) = (a, b);
            }
            jobs.push((l, head));
        }
        jobs.into_par_iter()
            .for_each(|(l, dst)| one(l, range(l), dst));
        out
    }
}

/// The frame of the mixed-precision leaf-pair kernels for leaves A and B: positions
/// relative to B's box centre `c` divided by a power of two `s` at least the pair's extent
/// (so |x'| <= 1 and nothing over- or underflows f32 whatever the units), and `G m` times a
/// power of two `k` with `k G (M_A + M_B) <= 1`; the kernels' sums are then `8 k s^2` times
/// the acceleration and `2 k s` times the potential ([`simd::PAIR_SCALE`]). A particle's
/// entries are its [`Leaf32`] times the powers of two `s_L / s` and `k / k_L` (exact), A's
/// plus the f32 offset `(c_A - c)/s` (one rounding, as the f64 conversion had). Computed
/// from the two nodes alone, so the mutual and the one-sided kernels of a pair share it (and
/// the same bits).
pub(super) struct Frame {
    /// A's `s_A / s`, B's `s_B / s` (0 for a leaf without extent, whose entries are 0).
    sa: f32,
    sb: f32,
    /// A's `k / k_A`, B's `k / k_B` (0 for a leaf without mass).
    ka: f32,
    kb: f32,
    delta: [f32; 3],
    inv_s: f64,
    acc: f64,
    pot: f64,
}

impl Frame {
    /// Row `[x', y', z', k G m]` of particle `i` of leaf A.
    #[inline(always)]
    fn row_a(&self, w: &Walk<'_>, i: usize) -> [f32; 4] {
        let l = w.leaf32;
        [
            l.x[i] * self.sa + self.delta[0],
            l.y[i] * self.sa + self.delta[1],
            l.z[i] * self.sa + self.delta[2],
            l.gm[i] * self.ka,
        ]
    }

    /// Entry `[x', y', z', k G m]` of particle `j` of leaf B.
    #[inline(always)]
    fn row_b(&self, w: &Walk<'_>, j: usize) -> [f32; 4] {
        let l = w.leaf32;
        [
            l.x[j] * self.sb,
            l.y[j] * self.sb,
            l.z[j] * self.sb,
            l.gm[j] * self.kb,
        ]
    }

    /// Particle `i`'s squared softening support `(3 eps)^2` in the frame's scale.
    #[inline(always)]
    fn support2(&self, w: &Walk<'_>, i: usize) -> f32 {
        let h = SUPPORT_PER_EPS * w.eps.at(i) * self.inv_s;
        (h * h) as f32
    }

    /// Adds a kernel's scaled `[a_x, a_y, a_z, phi]` to a particle.
    #[inline(always)]
    fn add(&self, o: &mut ParticleAcc, f: [f32; 4]) {
        o.acc[0] += f[0] as f64 * self.acc;
        o.acc[1] += f[1] as f64 * self.acc;
        o.acc[2] += f[2] as f64 * self.acc;
        o.pot += f[3] as f64 * self.pot;
    }
}

/// The power of two `2^ceil(log2 x)` for finite `x > 0` (by the exponent bits: libm's
/// `log2` and `exp2` per leaf pair showed in perf), else 1; capped at `2^1023`, and
/// `2^-1022` for subnormal `x`.
fn pow2_above(x: f64) -> f64 {
    if !(x > 0.0 && x.is_finite()) {
        return 1.0;
    }
    let bits = x.to_bits();
    let (e, frac) = (bits >> 52, bits & ((1 << 52) - 1));
    if e == 0 {
        return f64::MIN_POSITIVE;
    }
    let e = if frac == 0 { e } else { (e + 1).min(2046) };
    f64::from_bits(e << 52)
}

impl Walk<'_> {
    /// [`Frame`] of leaves a and b.
    pub(super) fn frame(&self, a: usize, b: usize) -> Frame {
        let (na, nb) = (&self.tree.nodes[a], &self.tree.nodes[b]);
        let ext = (0..3)
            .map(|k| na.hi[k].max(nb.hi[k]) - na.lo[k].min(nb.lo[k]))
            .fold(0.0, f64::max);
        let s = pow2_above(ext);
        let k = 1.0 / pow2_above(self.g * (self.up.geom_of(a).mass + self.up.geom_of(b).mass));
        let [kacc, _, _, kp] = simd::PAIR_SCALE.map(f64::from);
        let (ca, sa, ka, xa, ma) = leaf_scales(self.tree, self.up, self.g, a);
        let (cb, sb, kb, xb, mb) = leaf_scales(self.tree, self.up, self.g, b);
        let inv_s = 1.0 / s;
        // Powers of two at most 1 (a leaf's extent and mass are at most the pair's), exact
        // in f32 but where they underflow, for a leaf 2^126 times smaller than the pair.
        let ratio = |on: bool, r: f64| if on { r as f32 } else { 0.0 };
        Frame {
            sa: ratio(xa, sa * inv_s),
            sb: ratio(xb, sb * inv_s),
            ka: ratio(ma, k / ka),
            kb: ratio(mb, k / kb),
            delta: [0, 1, 2].map(|d| ((ca[d] - cb[d]) * inv_s) as f32),
            inv_s,
            acc: 1.0 / (kacc * k * s * s),
            pot: 1.0 / (kp * k * s),
        }
    }

    /// [`Self::p2p_newtonian`] in single precision (`Precision::Mixed`): positions relative
    /// to B's centre in f32, 16 lanes, the sums in f32 per leaf pair and added to the f64
    /// totals ([`Frame`]).
    pub(super) fn p2p_newtonian_mixed(
        &self,
        a: usize,
        ra: std::ops::Range<usize>,
        pa: &mut [ParticleAcc],
        b: usize,
        rb: std::ops::Range<usize>,
        pb: &mut [ParticleAcc],
    ) {
        let fr = self.frame(a, b);
        P2P_SCRATCH32.with_borrow_mut(|w| newtonian_mixed_wide(self, &fr, ra, pa, rb, pb, w));
    }

    /// The rows of A's particles `rows` against all of B in single precision, B's sums
    /// dropped: the rows' half of [`Self::p2p_newtonian_mixed`], the same bits.
    pub(super) fn p2p_rows_mixed(
        &self,
        rows: Ids<'_>,
        a0: usize,
        pa: &mut [ParticleAcc],
        rb: std::ops::Range<usize>,
        fr: &Frame,
        newtonian: bool,
    ) {
        let nb = rb.len();
        let padded = nb.div_ceil(simd::PAD32) * simd::PAD32;
        P2P_SCRATCH32.with_borrow_mut(|w| {
            w.fill_range(self, fr, rb.start, nb, padded);
            if !newtonian {
                w.fill_h2(self, fr, nb, padded, |j| rb.start + j);
                let (mut buf, h2) = w.buffers(padded);
                let mut spare = ParticleAcc::default();
                for i in rows.iter() {
                    let (row, h2i) = (fr.row_a(self, i), fr.support2(self, i));
                    let (f, mut left) = simd::p2p_row_near_mixed::<true, false>(
                        self.isa, row, h2i, 0, nb, &mut buf, h2,
                    );
                    let oi = &mut pa[i - a0];
                    fr.add(oi, f);
                    while left != 0 {
                        let j = left.trailing_zeros() as usize;
                        left &= left - 1;
                        self.pair(i, rb.start + j, oi, &mut spare);
                    }
                }
                return;
            }
            let mut buf = w.buffer(padded);
            let nr = rows.len();
            for c in 0..nr / 2 {
                let (i, k) = (rows.get(2 * c), rows.get(2 * c + 1));
                let x = [fr.row_a(self, i), fr.row_a(self, k)];
                let [f0, f1] = simd::p2p_rows2_mixed::<true, false>(self.isa, x, &mut buf);
                fr.add(&mut pa[i - a0], f0);
                fr.add(&mut pa[k - a0], f1);
            }
            if nr % 2 == 1 {
                let i = rows.get(nr - 1);
                let f = simd::p2p_row_mixed::<true, false>(self.isa, fr.row_a(self, i), &mut buf);
                fr.add(&mut pa[i - a0], f);
            }
        });
    }

    /// Every row of A against B's particles `targets` alone in single precision, A's sums
    /// dropped: B's half of [`Self::p2p_newtonian_mixed`], the same bits.
    pub(super) fn p2p_to_targets_mixed(
        &self,
        ra: std::ops::Range<usize>,
        targets: Ids<'_>,
        b0: usize,
        pb: &mut [ParticleAcc],
        fr: &Frame,
        newtonian: bool,
    ) {
        let nb = targets.len();
        let padded = nb.div_ceil(simd::PAD32) * simd::PAD32;
        P2P_SCRATCH32.with_borrow_mut(|w| {
            w.fill(self, fr, nb, padded, |j| targets.get(j));
            if !newtonian {
                w.fill_h2(self, fr, nb, padded, |j| targets.get(j));
                let (mut buf, h2) = w.buffers(padded);
                let mut spare = ParticleAcc::default();
                for i in ra {
                    let (row, h2i) = (fr.row_a(self, i), fr.support2(self, i));
                    let (_, mut left) = simd::p2p_row_near_mixed::<false, true>(
                        self.isa, row, h2i, 0, nb, &mut buf, h2,
                    );
                    while left != 0 {
                        let j = targets.get(left.trailing_zeros() as usize);
                        left &= left - 1;
                        self.pair(i, j, &mut spare, &mut pb[j - b0]);
                    }
                }
                for (k, j) in targets.iter().enumerate() {
                    fr.add(&mut pb[j - b0], [w.ax[k], w.ay[k], w.az[k], w.pot[k]]);
                }
                return;
            }
            let mut buf = w.buffer(padded);
            let mut i = ra.start;
            while i + 1 < ra.end {
                let x = [fr.row_a(self, i), fr.row_a(self, i + 1)];
                simd::p2p_rows2_mixed::<false, true>(self.isa, x, &mut buf);
                i += 2;
            }
            if i < ra.end {
                simd::p2p_row_mixed::<false, true>(self.isa, fr.row_a(self, i), &mut buf);
            }
            for (k, j) in targets.iter().enumerate() {
                fr.add(&mut pb[j - b0], [w.ax[k], w.ay[k], w.az[k], w.pot[k]]);
            }
        });
    }
}

impl Walk<'_> {
    /// [`Self::p2p_near`] in single precision: leaf A (node `a`) with leaf B (`Some`) or with
    /// itself (`None`), the pairs beyond the softening by the f32 kernel
    /// ([`simd::p2p_row_near_mixed`], [`Frame`]), the others by the exact f64 kernel.
    pub(super) fn p2p_near_mixed(
        &self,
        a: usize,
        ra: std::ops::Range<usize>,
        pa: &mut [ParticleAcc],
        other: Option<(usize, std::ops::Range<usize>, &mut [ParticleAcc])>,
    ) {
        let b = other.as_ref().map_or(a, |o| o.0);
        let fr = self.frame(a, b);
        P2P_SCRATCH32.with_borrow_mut(|w| near_mixed_wide(self, &fr, ra, pa, other, w));
    }
}

// The mixed leaf-pair paths' bookkeeping (the frame's conversions to f32 and back, the
// buffers) compiled for AVX-512 with the kernels inlined: in baseline code it was a third of
// the kernels' own time (perf). The same operations in the same order: the same bits.

/// The body of [`Walk::p2p_newtonian_mixed`].
#[inline(always)]
fn newtonian_mixed(
    walk: &Walk<'_>,
    fr: &Frame,
    ra: std::ops::Range<usize>,
    pa: &mut [ParticleAcc],
    rb: std::ops::Range<usize>,
    pb: &mut [ParticleAcc],
    w: &mut P2pScratch32,
) {
    let nb = rb.len();
    let padded = nb.div_ceil(simd::PAD32) * simd::PAD32;
    w.fill_range(walk, fr, rb.start, nb, padded);
    let mut buf = w.buffer(padded);
    let mut pairs = pa[..ra.len()].chunks_exact_mut(2);
    for (c, o) in (&mut pairs).enumerate() {
        let i = ra.start + 2 * c;
        let rows = [fr.row_a(walk, i), fr.row_a(walk, i + 1)];
        let [f0, f1] = simd::p2p_rows2_mixed::<true, true>(walk.isa, rows, &mut buf);
        fr.add(&mut o[0], f0);
        fr.add(&mut o[1], f1);
    }
    if let [oi] = pairs.into_remainder() {
        let row = fr.row_a(walk, ra.end - 1);
        fr.add(
            oi,
            simd::p2p_row_mixed::<true, true>(walk.isa, row, &mut buf),
        );
    }
    for (k, o) in pb.iter_mut().enumerate().take(nb) {
        fr.add(o, [w.ax[k], w.ay[k], w.az[k], w.pot[k]]);
    }
}

dispatch! {
    /// [`newtonian_mixed`], for AVX-512 where the CPU has it.
    fn newtonian_mixed_wide(
        walk: &Walk<'_>,
        fr: &Frame,
        ra: std::ops::Range<usize>,
        pa: &mut [ParticleAcc],
        rb: std::ops::Range<usize>,
        pb: &mut [ParticleAcc],
        w: &mut P2pScratch32
    ) where walk.isa == Isa::Avx512 => |WIDE| {
        newtonian_mixed(walk, fr, ra, pa, rb, pb, w)
    }
}

/// The body of [`Walk::p2p_near_mixed`].
#[inline(always)]
fn near_mixed(
    walk: &Walk<'_>,
    fr: &Frame,
    ra: std::ops::Range<usize>,
    pa: &mut [ParticleAcc],
    mut other: Option<(usize, std::ops::Range<usize>, &mut [ParticleAcc])>,
    w: &mut P2pScratch32,
) {
    let rb = other.as_ref().map_or(ra.clone(), |o| o.1.clone());
    let nb = rb.len();
    let padded = nb.div_ceil(simd::PAD32) * simd::PAD32;
    w.fill_range(walk, fr, rb.start, nb, padded);
    w.fill_h2(walk, fr, nb, padded, |j| rb.start + j);
    let (mut buf, h2) = w.buffers(padded);
    for (k, i) in ra.clone().enumerate() {
        let j0 = if other.is_none() { k + 1 } else { 0 };
        let (row, h2i) = (fr.row_a(walk, i), fr.support2(walk, i));
        let (f, mut left) =
            simd::p2p_row_near_mixed::<true, true>(walk.isa, row, h2i, j0, nb, &mut buf, h2);
        fr.add(&mut pa[k], f);
        // The pairs within the softening, by the exact kernel.
        while left != 0 {
            let j = left.trailing_zeros() as usize;
            left &= left - 1;
            match other.as_mut() {
                Some((_, _, pb)) => walk.pair(i, rb.start + j, &mut pa[k], &mut pb[j]),
                None => {
                    let (lo, hi) = pa.split_at_mut(j);
                    walk.pair(i, rb.start + j, &mut lo[k], &mut hi[0]);
                }
            }
        }
    }
    let pb = match other {
        Some((_, _, pb)) => pb,
        None => pa,
    };
    for (k, o) in pb.iter_mut().enumerate().take(nb) {
        fr.add(o, [w.ax[k], w.ay[k], w.az[k], w.pot[k]]);
    }
}

dispatch! {
    /// [`near_mixed`], for AVX-512 where the CPU has it.
    fn near_mixed_wide(
        walk: &Walk<'_>,
        fr: &Frame,
        ra: std::ops::Range<usize>,
        pa: &mut [ParticleAcc],
        other: Option<(usize, std::ops::Range<usize>, &mut [ParticleAcc])>,
        w: &mut P2pScratch32
    ) where walk.isa == Isa::Avx512 => |WIDE| {
        near_mixed(walk, fr, ra, pa, other, w)
    }
}

/// [`P2pScratch`] in f32 for the mixed-precision kernels.
pub(super) struct P2pScratch32 {
    h2: [f32; P2P_MAX],
    x: [f32; P2P_MAX],
    y: [f32; P2P_MAX],
    z: [f32; P2P_MAX],
    gm: [f32; P2P_MAX],
    ax: [f32; P2P_MAX],
    ay: [f32; P2P_MAX],
    az: [f32; P2P_MAX],
    pot: [f32; P2P_MAX],
}

impl P2pScratch32 {
    /// As [`fill_target`], in the frame `fr` (B's entries, [`Frame::row_b`]).
    #[inline(always)]
    fn fill(
        &mut self,
        walk: &Walk<'_>,
        fr: &Frame,
        nb: usize,
        padded: usize,
        src: impl Fn(usize) -> usize,
    ) {
        for j in 0..nb {
            [self.x[j], self.y[j], self.z[j], self.gm[j]] = fr.row_b(walk, src(j));
        }
        self.pad(nb, padded);
    }

    /// [`Self::fill`] of the particles `start..start + nb` (a leaf), in vector registers.
    #[inline(always)]
    fn fill_range(&mut self, walk: &Walk<'_>, fr: &Frame, start: usize, nb: usize, padded: usize) {
        let l = walk.leaf32;
        let (s, k) = (fr.sb, fr.kb);
        for (dst, src, f) in [
            (&mut self.x, &l.x, s),
            (&mut self.y, &l.y, s),
            (&mut self.z, &l.z, s),
            (&mut self.gm, &l.gm, k),
        ] {
            for (d, v) in dst[..nb].iter_mut().zip(&src[start..start + nb]) {
                *d = v * f;
            }
        }
        self.pad(nb, padded);
    }

    /// Entries `nb..padded` as zero-mass copies of entry 0, and the accumulators zeroed.
    #[inline(always)]
    fn pad(&mut self, nb: usize, padded: usize) {
        for j in nb..padded {
            (self.x[j], self.y[j], self.z[j], self.gm[j]) = (self.x[0], self.y[0], self.z[0], 0.0);
        }
        // Whole arrays: a fixed length is a few vector stores, not calls of memset.
        for acc in [&mut self.ax, &mut self.ay, &mut self.az, &mut self.pot] {
            *acc = [0.0; P2P_MAX];
        }
    }

    /// The squared softening supports of the entries [`Self::fill`] wrote.
    #[inline(always)]
    fn fill_h2(
        &mut self,
        w: &Walk<'_>,
        fr: &Frame,
        nb: usize,
        padded: usize,
        src: impl Fn(usize) -> usize,
    ) {
        for j in 0..padded {
            self.h2[j] = fr.support2(w, src(if j < nb { j } else { 0 }));
        }
    }

    /// The target buffer and the squared supports, as [`P2pScratch::buffers`].
    fn buffers(&mut self, padded: usize) -> (simd::LeafBuf32<'_>, &[f32]) {
        (
            simd::LeafBuf32 {
                x: &self.x[..padded],
                y: &self.y[..padded],
                z: &self.z[..padded],
                gm: &self.gm[..padded],
                ax: &mut self.ax[..padded],
                ay: &mut self.ay[..padded],
                az: &mut self.az[..padded],
                pot: &mut self.pot[..padded],
            },
            &self.h2[..padded],
        )
    }

    fn buffer(&mut self, padded: usize) -> simd::LeafBuf32<'_> {
        simd::LeafBuf32 {
            x: &self.x[..padded],
            y: &self.y[..padded],
            z: &self.z[..padded],
            gm: &self.gm[..padded],
            ax: &mut self.ax[..padded],
            ay: &mut self.ay[..padded],
            az: &mut self.az[..padded],
            pot: &mut self.pot[..padded],
        }
    }
}

/// Adds a kernel's `[a_x, a_y, a_z, phi]` to a particle.
#[inline(always)]
pub(super) fn add_field(o: &mut ParticleAcc, f: [f64; 4]) {
    o.acc[0] += f[0];
    o.acc[1] += f[1];
    o.acc[2] += f[2];
    o.pot += f[3];
}

/// Copies the target leaf's `nb` particles (entry j is particle `src(j)`) into the scratch,
/// padded to `padded` entries with zero-mass copies of its first particle, and zeroes its
/// accumulators (every entry below `padded` is written: no zeroing of the whole buffer).
pub(super) fn fill_target(
    w: &mut P2pScratch,
    s: &Soa<'_>,
    nb: usize,
    padded: usize,
    src: impl Fn(usize) -> usize,
) {
    for j in 0..padded {
        let src = src(if j < nb { j } else { 0 });
        let r = s.row(src);
        (w.x[j], w.y[j], w.z[j]) = (r[0], r[1], r[2]);
        w.gm[j] = if j < nb { r[3] } else { 0.0 };
    }
    for acc in [&mut w.ax, &mut w.ay, &mut w.az, &mut w.pot] {
        acc[..padded].fill(0.0);
    }
}

impl P2pScratch {
    /// The first `padded` entries as the vector kernels' target buffer, and the squared
    /// softening supports.
    pub(super) fn buffers(&mut self, padded: usize) -> (simd::LeafBuf<'_>, &[f64]) {
        (
            simd::LeafBuf {
                x: &self.x[..padded],
                y: &self.y[..padded],
                z: &self.z[..padded],
                gm: &self.gm[..padded],
                ax: &mut self.ax[..padded],
                ay: &mut self.ay[..padded],
                az: &mut self.az[..padded],
                pot: &mut self.pot[..padded],
            },
            &self.h2[..padded],
        )
    }

    /// Adds the target buffer's accumulated field to the leaf's first `nb` particles.
    pub(super) fn add_to(&self, pb: &mut [ParticleAcc], nb: usize) {
        for (j, oj) in pb.iter_mut().enumerate().take(nb) {
            oj.acc[0] += self.ax[j];
            oj.acc[1] += self.ay[j];
            oj.acc[2] += self.az[j];
            oj.pot += self.pot[j];
        }
    }
}

/// The target leaf's padded positions, masses, squared softening supports and accumulators of
/// [`Walk::p2p_newtonian`] and [`Walk::p2p_near`], one per thread (a fresh 4 KB of zeroed
/// arrays per leaf pair showed as 2% memset in perf).
pub(super) struct P2pScratch {
    pub(super) x: [f64; P2P_MAX],
    pub(super) y: [f64; P2P_MAX],
    pub(super) z: [f64; P2P_MAX],
    pub(super) gm: [f64; P2P_MAX],
    pub(super) h2: [f64; P2P_MAX],
    pub(super) ax: [f64; P2P_MAX],
    pub(super) ay: [f64; P2P_MAX],
    pub(super) az: [f64; P2P_MAX],
    pub(super) pot: [f64; P2P_MAX],
}

thread_local! {
    static P2P_SCRATCH32: std::cell::RefCell<P2pScratch32> = const {
        std::cell::RefCell::new(P2pScratch32 {
            h2: [0.0; P2P_MAX],
            x: [0.0; P2P_MAX],
            y: [0.0; P2P_MAX],
            z: [0.0; P2P_MAX],
            gm: [0.0; P2P_MAX],
            ax: [0.0; P2P_MAX],
            ay: [0.0; P2P_MAX],
            az: [0.0; P2P_MAX],
            pot: [0.0; P2P_MAX],
        })
    };
    static P2P_SCRATCH: std::cell::RefCell<P2pScratch> = const {
        std::cell::RefCell::new(P2pScratch {
            x: [0.0; P2P_MAX],
            y: [0.0; P2P_MAX],
            z: [0.0; P2P_MAX],
            gm: [0.0; P2P_MAX],
            h2: [0.0; P2P_MAX],
            ax: [0.0; P2P_MAX],
            ay: [0.0; P2P_MAX],
            az: [0.0; P2P_MAX],
            pot: [0.0; P2P_MAX],
        })
    };
}
