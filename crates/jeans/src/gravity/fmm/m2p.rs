//! Particle-cell interactions: a leaf against a cell particle by particle (M2P and its
//! mutual P2L), where the cell's expansion is acceptable from each particle of the leaf.

use super::accept::Side;
use super::m2l::zeroed_lanes;
use super::targets::NO_SINKS;
use super::walk::{Counts, ParticleAcc, Sub, Walk};
use crate::arch;
use crate::gravity::simd;
use crate::gravity::softening::SUPPORT_PER_EPS;

impl Walk<'_> {
    /// Leaf `a` against cell `b` particle by particle (M2P and its mutual P2L), if B's
    /// expansion is acceptable as seen from each particle of A: then A's own extent, which
    /// limits the accuracy of an M2L (a sparse leaf can be wide), does not enter, and B need
    /// not be opened down to its leaves. Returns false (nothing done) otherwise.
    pub(super) fn leaf_cell(
        &self,
        a: usize,
        pa: &mut [ParticleAcc],
        b: usize,
        sb: &mut Sub,
    ) -> bool {
        let zb = self.up.geom_of(b).z;
        let rb = self.up.geom_of(b).rmax;
        let range = self.tree.nodes[a].range();
        if self.up.geom_of(a).rmax < rb {
            return false;
        }
        for i in range.clone() {
            let r = [
                self.pos[i][0] - zb[0],
                self.pos[i][1] - zb[1],
                self.pos[i][2] - zb[2],
            ];
            let dist = (r[0] * r[0] + r[1] * r[1] + r[2] * r[2]).sqrt();
            // Particle i is a side of radius zero, with its leaf's smallest |a|.
            let point = Side {
                radius: 0.0,
                rcrit: 0.0,
                mass: self.mass[i],
                node: a,
                soft: SUPPORT_PER_EPS * self.eps.at(i),
            };
            if !self.acceptable(dist, point, self.cell(b)) {
                return false;
            }
        }
        let (nt, nc) = (self.t.len(), self.t.compact_len());
        let ib = self.up.slot[b] as usize * nc;
        let mb = &self.up.reduced[ib..ib + nc];
        if self.targets.node[b] == NO_SINKS {
            self.m2p_targets(a, pa, zb, mb, &mut sb.counts[0]);
            return true;
        }
        sb.counts[0].m2p += range.len() as u64;
        let lb_node = &mut sb.local[..nc];
        // Particles (or batches of them) without a target take the P2L alone.
        let has_target = |r: std::ops::Range<usize>| self.targets.any_in(r);
        if !self.batched {
            // One particle at a time, as for the M2L (see `flush_m2l`).
            let mut d = [0.0; 165];
            for (i, oi) in range.zip(pa.iter_mut()) {
                let r = [
                    self.pos[i][0] - zb[0],
                    self.pos[i][1] - zb[1],
                    self.pos[i][2] - zb[2],
                ];
                self.t.derivatives_reduced(r, &mut d[..nt]);
                if !has_target(i..i + 1) {
                    self.t.p2l_reduced(&d[..nt], self.g, self.mass[i], lb_node);
                    continue;
                }
                let (phi, acc) =
                    self.t
                        .m2p_p2l_reduced(&d[..nt], self.g, self.mass[i], mb, lb_node);
                oi.pot += phi;
                for k in 0..3 {
                    oi.acc[k] += acc[k];
                }
            }
            return true;
        }
        const B: usize = arch::BATCH;
        // The kernel accumulates into its lanes.
        zeroed_lanes(nc, |lb| {
            let start = range.start;
            for (c, chunk) in pa.chunks_mut(B).enumerate() {
                // Unused lanes: a massless particle at unit distance (no P2L, result not used).
                let mut r = [[1.0; B], [0.0; B], [0.0; B]];
                let mut gm = [0.0; B];
                for l in 0..chunk.len() {
                    let i = start + c * B + l;
                    for k in 0..3 {
                        r[k][l] = self.pos[i][k] - zb[k];
                    }
                    gm[l] = self.g * self.mass[i];
                }
                // The same lanes take the same particles either way: the P2L's sums keep
                // their order.
                let i0 = start + c * B;
                if !has_target(i0..i0 + chunk.len()) {
                    simd::p2l_batch(self.isa, self.t.order, r, gm, lb);
                    continue;
                }
                let f = simd::m2p_batch(self.isa, self.t.order, r, self.g, gm, mb, lb);
                for (l, oi) in chunk.iter_mut().enumerate() {
                    oi.pot += f[0][l];
                    for k in 0..3 {
                        oi.acc[k] += f[1 + k][l];
                    }
                }
            }
            for (dst, lane) in lb_node.iter_mut().zip(lb.iter()) {
                *dst += lane.iter().sum::<f64>();
            }
        });
        true
    }

    /// The M2P of [`Self::leaf_cell`] at leaf A's targets alone, for a cell B without targets
    /// (whose P2L no one wants): the M2P kernel without its P2L, the same arithmetic per
    /// lane or particle, so the same bits.
    pub(super) fn m2p_targets(
        &self,
        a: usize,
        pa: &mut [ParticleAcc],
        zb: [f64; 3],
        mb: &[f64],
        nb: &mut Counts,
    ) {
        let list = self.targets.of(self.tree, a);
        let start = self.tree.nodes[a].start as usize;
        nb.m2p += list.len() as u64;
        let nt = self.t.len();
        let rel = |i: usize| {
            [
                self.pos[i][0] - zb[0],
                self.pos[i][1] - zb[1],
                self.pos[i][2] - zb[2],
            ]
        };
        if !self.batched {
            let mut d = [0.0; 165];
            for i in list.iter() {
                self.t.derivatives_reduced(rel(i), &mut d[..nt]);
                let (phi, acc) = self.t.m2p_reduced(&d[..nt], self.g, mb);
                let oi = &mut pa[i - start];
                oi.pot += phi;
                for k in 0..3 {
                    oi.acc[k] += acc[k];
                }
            }
            return;
        }
        const B: usize = arch::BATCH;
        for chunk in list.chunks(B) {
            let mut r = [[1.0; B], [0.0; B], [0.0; B]];
            for (l, i) in chunk.iter().enumerate() {
                let x = rel(i);
                for k in 0..3 {
                    r[k][l] = x[k];
                }
            }
            let f = simd::m2p_only_batch(self.isa, self.t.order, r, self.g, mb);
            for (l, i) in chunk.iter().enumerate() {
                let oi = &mut pa[i - start];
                oi.pot += f[0][l];
                for k in 0..3 {
                    oi.acc[k] += f[1 + k][l];
                }
            }
        }
    }
}
