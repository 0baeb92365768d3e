//! The M2L queue: accepted cell pairs wait in a queue per mutual task and are done
//! [`arch::BATCH`] at a time by the generated kernels (AVX-512), or one at a time; pairs
//! with targets on one side only take the one-sided kernels.

use super::targets::NO_SINKS;
use super::walk::{Sub, Walk};
use crate::arch;
use crate::gravity::simd;

/// An accepted cell pair whose M2L waits for a full batch: the slots of a, in the first
/// subtree of the recursion that queued it, and of b, in the second; `r = z_a - z_b`.
#[derive(Clone, Copy)]
pub(super) struct M2lPair {
    pub(super) a: u32,
    pub(super) b: u32,
    pub(super) r: [f64; 3],
}

/// [`arch::add_lanes_to_rows`] of the first `len` lanes for the lanes with their bit set in
/// `want` only. Each coefficient takes its lanes' terms in increasing lane order, as there,
/// so the sums are the same bit for bit.
pub(super) fn add_wanted_lanes(
    isa: arch::Isa,
    lanes: &[arch::Lane8],
    at: &[usize; arch::BATCH],
    len: usize,
    want: u32,
    dst: &mut [f64],
) {
    if want == (1u32 << len) - 1 {
        arch::add_lanes_to_rows(isa, lanes, at, len, dst);
        return;
    }
    for (l, &a) in at.iter().enumerate().take(len) {
        if want >> l & 1 == 1 {
            for (d, v) in dst[a..a + lanes.len()].iter_mut().zip(lanes) {
                *d += v[l];
            }
        }
    }
}

/// Pairs of an M2L window ([`Walk::m2l_window_mixed`]): enough batches that splitting
/// them by kind leaves few lanes unused, few enough that their results stay in cache.
pub(super) const M2L_WINDOW: usize = 16 * arch::BATCH;

/// The lane buffers of a batched M2L: both sides' multipoles and local expansions.
pub(super) struct M2lLanes<'a> {
    pub(super) ma: &'a mut [arch::Lane8],
    pub(super) mb: &'a mut [arch::Lane8],
    pub(super) la: &'a mut [arch::Lane8],
    pub(super) lb: &'a mut [arch::Lane8],
}

impl Walk<'_> {
    /// The queued M2Ls, [`arch::BATCH`] pairs per call of the generated kernel: gather the
    /// pairs' reduced multipoles into lanes, then add each lane's result to its cells.
    /// A pair with targets on one side only takes the one-sided kernel of that side (the
    /// walk queued only pairs with targets on at least one side).
    pub(super) fn flush_m2l(
        &self,
        q: &[M2lPair],
        a0: usize,
        sa: &mut Sub,
        b0: usize,
        sb: &mut Sub,
    ) {
        if q.is_empty() {
            return;
        }
        let (nt, nc) = (self.t.len(), self.t.compact_len());
        sa.counts[0].m2l += q.len() as u64;
        let (sa0, sb0) = (self.up.slot[a0] as usize, self.up.slot[b0] as usize);
        let reduced = &self.up.reduced;
        let wanted = |slot: u32| self.targets.slot[slot as usize] != NO_SINKS;
        if !self.batched {
            // Eight lanes of f64 fill 16 AVX2 registers twice over: the batched kernel
            // spills and is slower there than one pair at a time (docs/gravity-accuracy.md).
            let mut d = [0.0; 165];
            for e in q {
                let (ia, ib) = (e.a as usize * nc, e.b as usize * nc);
                let (oa, ob) = ((e.a as usize - sa0) * nc, (e.b as usize - sb0) * nc);
                self.t.derivatives_reduced(e.r, &mut d[..nt]);
                let (ma, mb) = (&reduced[ia..ia + nc], &reduced[ib..ib + nc]);
                let (la, lb) = (&mut sa.local[oa..oa + nc], &mut sb.local[ob..ob + nc]);
                match (wanted(e.a), wanted(e.b)) {
                    (true, true) => self.t.m2l_mutual_reduced(&d[..nt], self.g, ma, mb, la, lb),
                    (true, false) => self.t.m2l_into_a_reduced(&d[..nt], self.g, mb, la),
                    _ => self.t.m2l_into_b_reduced(&d[..nt], self.g, ma, lb),
                }
            }
            return;
        }
        const B: usize = arch::BATCH;
        LANE_SCRATCH.with_borrow_mut(|buf| {
            if buf.len() < 4 * nc {
                buf.resize(4 * nc, [0.0; B]);
            }
            let (ma, rest) = buf.split_at_mut(nc);
            let (mb, rest) = rest.split_at_mut(nc);
            let (la, lb) = rest.split_at_mut(nc);
            let mut lanes = M2lLanes {
                ma: &mut ma[..nc],
                mb: &mut mb[..nc],
                la: &mut la[..nc],
                lb: &mut lb[..nc],
            };
            ROW_SCRATCH.with_borrow_mut(|rows| {
                for w in q.chunks(M2L_WINDOW) {
                    // Split by kind only where that saves a whole batch or more (the
                    // one-sided ones being cheaper still): the results then take a detour
                    // through the row buffer.
                    let one_a = w.iter().filter(|e| !wanted(e.b)).count();
                    let one_b = w.iter().filter(|e| !wanted(e.a)).count();
                    let two = w.len() - one_a - one_b;
                    let split = two.div_ceil(B) + one_a.div_ceil(B) + one_b.div_ceil(B);
                    if split < w.len().div_ceil(B) {
                        self.m2l_window_mixed(w, sa0, sa, sb0, sb, &mut lanes, rows);
                    } else {
                        self.m2l_window_mutual(w, sa0, sa, sb0, sb, &mut lanes);
                    }
                }
            });
        });
    }

    /// Batched mutual M2Ls of a window of pairs, each lane added to its cells where they
    /// hold targets.
    pub(super) fn m2l_window_mutual(
        &self,
        w: &[M2lPair],
        sa0: usize,
        sa: &mut Sub,
        sb0: usize,
        sb: &mut Sub,
        x: &mut M2lLanes,
    ) {
        const B: usize = arch::BATCH;
        let nc = self.t.compact_len();
        let reduced = &self.up.reduced;
        let wanted = |slot: u32| self.targets.slot[slot as usize] != NO_SINKS;
        for chunk in w.chunks(B) {
            // Unused lanes compute a harmless pair at unit distance with the first pair's
            // multipoles; they are not added.
            let mut r = [[1.0; B], [0.0; B], [0.0; B]];
            let (mut ia, mut ib) = ([chunk[0].a as usize * nc; B], [chunk[0].b as usize * nc; B]);
            let (mut oa, mut ob) = ([0; B], [0; B]);
            // The lanes whose side a (b) has targets.
            let (mut want_a, mut want_b) = (0u32, 0u32);
            for (l, e) in chunk.iter().enumerate() {
                for k in 0..3 {
                    r[k][l] = e.r[k];
                }
                (ia[l], ib[l]) = (e.a as usize * nc, e.b as usize * nc);
                (oa[l], ob[l]) = ((e.a as usize - sa0) * nc, (e.b as usize - sb0) * nc);
                want_a |= (wanted(e.a) as u32) << l;
                want_b |= (wanted(e.b) as u32) << l;
            }
            arch::rows_to_lanes(self.isa, reduced, &ia, x.ma);
            arch::rows_to_lanes(self.isa, reduced, &ib, x.mb);
            simd::m2l_batch(self.isa, self.t.order, r, self.g, x.ma, x.mb, x.la, x.lb);
            // sa and sb are disjoint, so adding all of a's lanes first keeps each
            // coefficient's order of terms.
            add_wanted_lanes(self.isa, x.la, &oa, chunk.len(), want_a, sa.local);
            add_wanted_lanes(self.isa, x.lb, &ob, chunk.len(), want_b, sb.local);
        }
    }

    /// Batched M2Ls of a window of pairs of which some have targets on one side only: the
    /// two-sided pairs, those for a alone and those for b alone each fill their own lanes
    /// (the one-sided kernels compute only the wanted side), the results are stored as rows
    /// by the pair's place in the window and then added to the cells in window order, so
    /// that each coefficient takes its terms in queue order as in
    /// [`Self::m2l_window_mutual`] (the same bits; lanes are independent).
    #[allow(clippy::too_many_arguments)]
    pub(super) fn m2l_window_mixed(
        &self,
        w: &[M2lPair],
        sa0: usize,
        sa: &mut Sub,
        sb0: usize,
        sb: &mut Sub,
        x: &mut M2lLanes,
        rows: &mut Vec<f64>,
    ) {
        const B: usize = arch::BATCH;
        let nc = self.t.compact_len();
        let reduced = &self.up.reduced;
        let wanted = |slot: u32| self.targets.slot[slot as usize] != NO_SINKS;
        if rows.len() < 2 * M2L_WINDOW * nc {
            rows.resize(2 * M2L_WINDOW * nc, 0.0);
        }
        let (rows_a, rows_b) = rows.split_at_mut(M2L_WINDOW * nc);
        // The pairs' places in the window by kind: both sides, a alone, b alone.
        let mut kind = [[0u16; M2L_WINDOW]; 3];
        let mut len = [0usize; 3];
        for (i, e) in w.iter().enumerate() {
            let k = match (wanted(e.a), wanted(e.b)) {
                (true, true) => 0,
                (true, false) => 1,
                _ => 2,
            };
            kind[k][len[k]] = i as u16;
            len[k] += 1;
        }
        for k in 0..3 {
            for chunk in kind[k][..len[k]].chunks(B) {
                // Unused lanes as in `m2l_window_mutual`; they are not stored.
                let first = &w[chunk[0] as usize];
                let mut r = [[1.0; B], [0.0; B], [0.0; B]];
                let (mut ia, mut ib) = ([first.a as usize * nc; B], [first.b as usize * nc; B]);
                let mut at = [0; B];
                for (l, &i) in chunk.iter().enumerate() {
                    let e = &w[i as usize];
                    for c in 0..3 {
                        r[c][l] = e.r[c];
                    }
                    (ia[l], ib[l]) = (e.a as usize * nc, e.b as usize * nc);
                    at[l] = i as usize * nc;
                }
                let (p, g, n) = (self.t.order, self.g, chunk.len());
                if k != 2 {
                    arch::rows_to_lanes(self.isa, reduced, &ib, x.mb);
                }
                if k != 1 {
                    arch::rows_to_lanes(self.isa, reduced, &ia, x.ma);
                }
                match k {
                    0 => simd::m2l_batch(self.isa, p, r, g, x.ma, x.mb, x.la, x.lb),
                    1 => simd::m2l_batch_a(self.isa, p, r, g, x.mb, x.la),
                    _ => simd::m2l_batch_b(self.isa, p, r, g, x.ma, x.lb),
                }
                if k != 2 {
                    arch::store_lanes_to_rows(self.isa, x.la, &at, n, rows_a);
                }
                if k != 1 {
                    arch::store_lanes_to_rows(self.isa, x.lb, &at, n, rows_b);
                }
            }
        }
        for (i, e) in w.iter().enumerate() {
            let row = i * nc..(i + 1) * nc;
            if wanted(e.a) {
                let oa = (e.a as usize - sa0) * nc;
                for (d, v) in sa.local[oa..oa + nc].iter_mut().zip(&rows_a[row.clone()]) {
                    *d += v;
                }
            }
            if wanted(e.b) {
                let ob = (e.b as usize - sb0) * nc;
                for (d, v) in sb.local[ob..ob + nc].iter_mut().zip(&rows_b[row]) {
                    *d += v;
                }
            }
        }
    }
}

thread_local! {
    /// Lane buffers of the batched M2L and M2P (`4 nt` lanes-of-8), grown once per thread;
    /// neither kernel reads an entry it has not written in the same call.
    static LANE_SCRATCH: std::cell::RefCell<Vec<arch::Lane8>> = const {
        std::cell::RefCell::new(Vec::new())
    };
    /// Result rows of a mixed M2L window (`2 M2L_WINDOW nc`), grown once per thread.
    static ROW_SCRATCH: std::cell::RefCell<Vec<f64>> = const {
        std::cell::RefCell::new(Vec::new())
    };
}

/// `f` on `n` zeroed lane buffers of this thread's [`LANE_SCRATCH`] (grown as needed).
pub(super) fn zeroed_lanes<R>(n: usize, f: impl FnOnce(&mut [arch::Lane8]) -> R) -> R {
    LANE_SCRATCH.with_borrow_mut(|buf| {
        if buf.len() < n {
            buf.resize(n, [0.0; arch::BATCH]);
        }
        let lanes = &mut buf[..n];
        lanes.fill([0.0; arch::BATCH]);
        f(lanes)
    })
}
