//! Downward pass: L2L from each node to its children and L2P at the leaves' particles, at
//! the nodes and particles that hold targets only.

use super::targets::{ALL_SINKS, NO_SINKS};
use super::walk::{ParticleAcc, Sub, Walk};
use super::TASK_CUTOFF;
use crate::arch;
use crate::gravity::simd;

/// Buffers of the downward pass: a node's full local expansion and a child's share of it.
pub(super) struct DownScratch {
    pub(super) local: Vec<f64>,
    pub(super) child_local: Vec<f64>,
}

impl DownScratch {
    pub(super) fn new(nt: usize) -> Self {
        DownScratch {
            local: vec![0.0; nt],
            child_local: vec![0.0; nt],
        }
    }
}

impl Walk<'_> {
    /// L2L and L2P over subtree `i` (whose node slice starts with node i), parallel over
    /// subtrees like the walk, into the nodes and particles that are targets only. Each
    /// node's arithmetic is the same for any thread count.
    pub(super) fn downward(&self, i: usize, sub: &mut Sub, s: &mut DownScratch) {
        let (t, up) = (self.t, self.up);
        let node = self.tree.nodes[i];
        // The walk filled only the coefficients with k_z <= 1; the rest follow from them.
        let nc = t.compact_len();
        t.local_from_compact(&sub.local[..nc], &mut s.local);
        if self.leaf[i] && self.targets.node[i] != ALL_SINKS {
            self.l2p_targets(i, sub.parts, &s.local);
            return;
        }
        if self.leaf[i] {
            let z = self.up.geom_of(i).z;
            if self.batched {
                // Eight particles per L2P, one per lane (the same bits as one at a time);
                // unused lanes evaluate at the centre and are dropped.
                const B: usize = arch::BATCH;
                let start = node.start as usize;
                for (c, chunk) in sub.parts[..node.count as usize].chunks_mut(B).enumerate() {
                    let mut r = [[0.0; B]; 3];
                    for l in 0..chunk.len() {
                        let x = self.pos[start + c * B + l];
                        for k in 0..3 {
                            r[k][l] = x[k] - z[k];
                        }
                    }
                    let f = simd::l2p_batch(self.isa, t.order, &s.local, r);
                    for (l, pa) in chunk.iter_mut().enumerate() {
                        pa.pot += f[0][l];
                        for k in 0..3 {
                            pa.acc[k] += f[1 + k][l];
                        }
                    }
                }
                return;
            }
            for (a, pa) in node.range().zip(sub.parts.iter_mut()) {
                let x = self.pos[a];
                let (phi, acc) = t.l2p(&s.local, [x[0] - z[0], x[1] - z[1], x[2] - z[2]]);
                pa.pot += phi;
                for k in 0..3 {
                    pa.acc[k] += acc[k];
                }
            }
            return;
        }
        let (l, r) = (i + 1, node.right as usize);
        {
            let tail = &mut sub.local[nc..];
            // The shifted expansion is harmonic too: its compact part carries it all.
            for (c, slot) in [(l, 0), (r, up.nsub[l] as usize)] {
                if self.targets.node[c] == NO_SINKS {
                    continue;
                }
                let (zc, zi) = (self.up.geom_of(c).z, self.up.geom_of(i).z);
                let d = [zc[0] - zi[0], zc[1] - zi[1], zc[2] - zi[2]];
                s.child_local.iter_mut().for_each(|v| *v = 0.0);
                t.l2l(&s.local, d, &mut s.child_local);
                for (dst, &k) in tail[slot * nc..(slot + 1) * nc].iter_mut().zip(&t.compact) {
                    *dst += s.child_local[k];
                }
            }
        }
        let sp = self.split(i, sub);
        let ((l, mut sl), (r, mut sr)) = (sp.left, sp.right);
        let (go_l, go_r) = (
            self.targets.node[l] != NO_SINKS,
            self.targets.node[r] != NO_SINKS,
        );
        if node.count as usize > TASK_CUTOFF && go_l && go_r {
            rayon::join(
                || self.downward(l, &mut sl, s),
                || self.downward(r, &mut sr, &mut DownScratch::new(t.len())),
            );
        } else {
            if go_l {
                self.downward(l, &mut sl, s);
            }
            if go_r {
                self.downward(r, &mut sr, s);
            }
        }
    }

    /// The L2P of [`Self::downward`] at the targets of leaf `i` alone (eight to a batch on
    /// AVX-512, whose lanes are independent: the same bits as at every particle).
    pub(super) fn l2p_targets(&self, i: usize, parts: &mut [ParticleAcc], local: &[f64]) {
        let z = self.up.geom_of(i).z;
        let start = self.tree.nodes[i].start as usize;
        let list = self.targets.of(self.tree, i);
        if self.batched {
            const B: usize = arch::BATCH;
            for chunk in list.chunks(B) {
                let mut r = [[0.0; B]; 3];
                for (l, a) in chunk.iter().enumerate() {
                    let x = self.pos[a];
                    for k in 0..3 {
                        r[k][l] = x[k] - z[k];
                    }
                }
                let f = simd::l2p_batch(self.isa, self.t.order, local, r);
                for (l, a) in chunk.iter().enumerate() {
                    let pa = &mut parts[a - start];
                    pa.pot += f[0][l];
                    for k in 0..3 {
                        pa.acc[k] += f[1 + k][l];
                    }
                }
            }
            return;
        }
        for a in list.iter() {
            let x = self.pos[a];
            let (phi, acc) = self.t.l2p(local, [x[0] - z[0], x[1] - z[1], x[2] - z[2]]);
            let pa = &mut parts[a - start];
            pa.pot += phi;
            for k in 0..3 {
                pa.acc[k] += acc[k];
            }
        }
    }
}
