//! Run-time instruction-set dispatch of the SPH hot loops: the h–rho solve of a group and
//! the force pass's batched pair evaluation are the same generic Rust, compiled a second time with
//! AVX-512 enabled, where the compiler vectorises their maps 8 wide and gathers by index;
//! and the group's candidate gather and selection of the h–rho solve, written with AVX-512
//! permutes and compress.
//!
//! The paths give identical bits: the vectorised code performs the same IEEE operations in
//! the same order (Rust never contracts `a * b + c` into an FMA, and the sums run in the
//! same explicit lanes), and the gather and selection write what the scalar loops write.
//!
//! With `gravity/simd.rs`, the only modules allowed `unsafe`: here, calling the
//! `#[target_feature]` functions after detecting the features, and vector loads and stores
//! within the slices' bounds.
#![allow(unsafe_code)]

use super::density::{solve_group, DensityParams, Scratch, Solved};
use super::force::{Acc, Batch, HydroPairs, BATCH};
#[cfg(target_arch = "x86_64")]
use crate::gravity::simd::transpose8;
use crate::kernel::Kernel;
use crate::tree::{ActiveSet, Tree};
use crate::Particles;

#[cfg(test)]
thread_local! {
    /// Set by the tests to run this thread on the portable path.
    static PORTABLE: std::cell::Cell<bool> = const { std::cell::Cell::new(false) };
}

/// Eight f64 fields of a particle in one 64-byte record (one cache line), so that a block
/// of 8 particles is loaded by 8 vector loads and an 8x8 register transpose
/// ([`load_records`]) rather than by one gather per field.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
#[repr(C, align(64))]
pub(super) struct Record(pub(super) [f64; 8]);

/// Whether the AVX-512 paths run: where `gravity::simd::isa` chose AVX-512 (so that
/// `JEANS_ISA` caps both) and the CPU also has the VL and DQ subsets they use.
pub(super) fn avx512() -> bool {
    #[cfg(test)]
    if PORTABLE.with(|p| p.get()) {
        return false;
    }
    static ON: std::sync::OnceLock<bool> = std::sync::OnceLock::new();
    *ON.get_or_init(|| {
        #[cfg(target_arch = "x86_64")]
        {
            crate::gravity::simd::isa() == crate::gravity::simd::Isa::Avx512
                && is_x86_feature_detected!("avx512vl")
                && is_x86_feature_detected!("avx512dq")
        }
        #[cfg(not(target_arch = "x86_64"))]
        false
    })
}

/// [`solve_group`] on the best instruction set.
pub(super) fn solve_group_dispatch<K: Kernel>(
    tree: &Tree,
    p: &Particles,
    leaf: usize,
    params: &DensityParams,
    eps: f64,
    active: Option<&ActiveSet>,
    scratch: &mut Scratch,
    out: &mut [Solved],
) {
    #[cfg(target_arch = "x86_64")]
    if avx512() {
        // SAFETY: avx512() is true only where the CPU has AVX-512 F, VL and DQ.
        return unsafe {
            solve_group_avx512::<K>(tree, p, leaf, params, eps, active, scratch, out)
        };
    }
    solve_group::<K, false>(tree, p, leaf, params, eps, active, scratch, out)
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f,avx512vl,avx512dq,avx2,fma,popcnt")]
fn solve_group_avx512<K: Kernel>(
    tree: &Tree,
    p: &Particles,
    leaf: usize,
    params: &DensityParams,
    eps: f64,
    active: Option<&ActiveSet>,
    scratch: &mut Scratch,
    out: &mut [Solved],
) {
    solve_group::<K, true>(tree, p, leaf, params, eps, active, scratch, out)
}

/// [`HydroPairs::evaluate_any`] on the best instruction set.
pub(super) fn evaluate_dispatch<K: Kernel>(v: &HydroPairs<K>, bt: &mut Batch) {
    #[cfg(target_arch = "x86_64")]
    if avx512() {
        // SAFETY: as in solve_group_dispatch.
        return unsafe { evaluate_avx512(v, bt) };
    }
    v.evaluate_any::<false>(bt)
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f,avx512vl,avx512dq,avx2,fma,popcnt")]
fn evaluate_avx512<K: Kernel>(v: &HydroPairs<K>, bt: &mut Batch) {
    v.evaluate_any::<true>(bt)
}

/// The force pass's leaf loops (pair tests, batching, accumulation) on the best instruction
/// set: with AVX-512 the box tests of a leaf pair vectorise and the batch evaluation and
/// pair test inline into them.
pub(super) fn leaf_self_dispatch<K: Kernel>(
    v: &HydroPairs<K>,
    tree: &Tree,
    a: usize,
    out: &mut [Acc],
    bt: &mut Batch,
) {
    #[cfg(target_arch = "x86_64")]
    if avx512() {
        // SAFETY: as in solve_group_dispatch.
        return unsafe { leaf_self_avx512(v, tree, a, out, bt) };
    }
    v.leaf_self_impl(tree, a, out, bt)
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f,avx512vl,avx512dq,avx2,fma,popcnt")]
fn leaf_self_avx512<K: Kernel>(
    v: &HydroPairs<K>,
    tree: &Tree,
    a: usize,
    out: &mut [Acc],
    bt: &mut Batch,
) {
    v.leaf_self_impl(tree, a, out, bt)
}

/// As [`leaf_self_dispatch`] for the pairs between leaves `a` and `b`.
pub(super) fn leaf_pair_dispatch<K: Kernel>(
    v: &HydroPairs<K>,
    tree: &Tree,
    a: usize,
    b: usize,
    out_a: &mut [Acc],
    out_b: &mut [Acc],
    bt: &mut Batch,
) {
    #[cfg(target_arch = "x86_64")]
    if avx512() {
        // SAFETY: as in solve_group_dispatch.
        return unsafe { leaf_pair_avx512(v, tree, a, b, out_a, out_b, bt) };
    }
    v.leaf_pair_impl(tree, a, b, out_a, out_b, bt)
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f,avx512vl,avx512dq,avx2,fma,popcnt")]
fn leaf_pair_avx512<K: Kernel>(
    v: &HydroPairs<K>,
    tree: &Tree,
    a: usize,
    b: usize,
    out_a: &mut [Acc],
    out_b: &mut [Acc],
    bt: &mut Batch,
) {
    v.leaf_pair_impl(tree, a, b, out_a, out_b, bt)
}

/// The records `rec[idx[l]]` of a block of 8 pairs' side, by field: `out[f][l] =
/// rec[idx[l]].0[f]`. With `WIDE` (passed by the AVX-512 variant of [`evaluate_dispatch`],
/// into which it inlines), eight 64-byte loads and an 8x8 register transpose.
#[inline(always)]
pub(super) fn load_records<const WIDE: bool>(rec: &[Record], idx: &[usize; 8]) -> [[f64; 8]; 8] {
    assert!(idx.iter().all(|&i| i < rec.len()));
    #[cfg(target_arch = "x86_64")]
    if WIDE && avx512() {
        // SAFETY: the indices are in bounds (asserted); the CPU has AVX-512 (checked).
        return unsafe { records_avx512(rec, idx) };
    }
    let mut out = [[0.0; 8]; 8];
    for (l, &i) in idx.iter().enumerate() {
        for (f, o) in out.iter_mut().enumerate() {
            o[l] = rec[i].0[f];
        }
    }
    out
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f")]
#[inline]
unsafe fn records_avx512(rec: &[Record], idx: &[usize; 8]) -> [[f64; 8]; 8] {
    use std::arch::x86_64::*;
    let p = rec.as_ptr() as *const f64;
    // SAFETY: idx[l] < rec.len() (the caller's assertion); records are 64-byte aligned.
    let rows = unsafe {
        [
            _mm512_load_pd(p.add(8 * idx[0])),
            _mm512_load_pd(p.add(8 * idx[1])),
            _mm512_load_pd(p.add(8 * idx[2])),
            _mm512_load_pd(p.add(8 * idx[3])),
            _mm512_load_pd(p.add(8 * idx[4])),
            _mm512_load_pd(p.add(8 * idx[5])),
            _mm512_load_pd(p.add(8 * idx[6])),
            _mm512_load_pd(p.add(8 * idx[7])),
        ]
    };
    // SAFETY: this function's target features.
    let cols = unsafe { transpose8(rows) };
    let mut out = [[0.0; 8]; 8];
    for f in 0..8 {
        // SAFETY: out[f] holds 8 f64.
        unsafe { _mm512_storeu_pd(out[f].as_mut_ptr(), cols[f]) };
    }
    out
}

/// The density sums' lanes over blocks of 8 list entries (`m.len()` a multiple of 8):
/// `sw[l] = sum m f` and `sd[l] = sum m (3 f + q f')` over the entries `l, l + 8, ...`.
/// With `WIDE` (the AVX-512 variant of the solve, into which it inlines), one vector per
/// sum; the same operations lane by lane, so the same bits as the portable loop.
#[inline(always)]
pub(super) fn rho_lanes<const WIDE: bool>(
    m: &[f64],
    f: &[f64],
    qdf: &[f64],
) -> ([f64; 8], [f64; 8]) {
    let n = m.len();
    assert!(n.is_multiple_of(8) && f.len() >= n && qdf.len() >= n);
    #[cfg(target_arch = "x86_64")]
    if WIDE && avx512() {
        // SAFETY: the lengths are asserted; the CPU has AVX-512 (checked).
        return unsafe { rho_lanes_avx512(m, f, qdf) };
    }
    let (mut sw, mut sd) = ([0.0; 8], [0.0; 8]);
    for i in (0..n).step_by(8) {
        for l in 0..8 {
            let k = i + l;
            sw[l] += m[k] * f[k];
            sd[l] += m[k] * (3.0 * f[k] + qdf[k]);
        }
    }
    (sw, sd)
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f")]
#[inline]
unsafe fn rho_lanes_avx512(m: &[f64], f: &[f64], qdf: &[f64]) -> ([f64; 8], [f64; 8]) {
    use std::arch::x86_64::*;
    let three = _mm512_set1_pd(3.0);
    let (mut sw, mut sd) = (_mm512_setzero_pd(), _mm512_setzero_pd());
    for i in (0..m.len()).step_by(8) {
        // SAFETY: i + 8 <= m.len() <= f.len(), qdf.len() (the caller's assertion).
        let (mv, fv, gv) = unsafe {
            (
                _mm512_loadu_pd(m.as_ptr().add(i)),
                _mm512_loadu_pd(f.as_ptr().add(i)),
                _mm512_loadu_pd(qdf.as_ptr().add(i)),
            )
        };
        sw = _mm512_add_pd(sw, _mm512_mul_pd(mv, fv));
        sd = _mm512_add_pd(
            sd,
            _mm512_mul_pd(mv, _mm512_add_pd(_mm512_mul_pd(three, fv), gv)),
        );
    }
    let (mut a, mut b) = ([0.0; 8], [0.0; 8]);
    // SAFETY: a and b hold 8 f64.
    unsafe {
        _mm512_storeu_pd(a.as_mut_ptr(), sw);
        _mm512_storeu_pd(b.as_mut_ptr(), sd);
    }
    (a, b)
}

/// The velocity sums' lanes over blocks of 8 list entries (`r.len()` a multiple of 8), with
/// `g = m f'(q)/q` and `dv . d`, `dv x d` per entry: `n[l]` entries with `r < rmax`,
/// `div[l] = sum g (v . d)`, `curl[k][l] = sum g (v x d)_k`. With `WIDE`, AVX-512, the same
/// bits as the portable loop.
#[inline(always)]
pub(super) fn velocity_lanes<const WIDE: bool>(
    r: &[f64],
    m: &[f64],
    dfq: &[f64],
    d: [&[f64]; 3],
    v: [&[f64]; 3],
    rmax: f64,
) -> ([u32; 8], [f64; 8], [[f64; 8]; 3]) {
    let n = r.len();
    assert!(n.is_multiple_of(8) && m.len() >= n && dfq.len() >= n);
    assert!(d.iter().chain(&v).all(|c| c.len() >= n));
    #[cfg(target_arch = "x86_64")]
    if WIDE && avx512() {
        // SAFETY: the lengths are asserted; the CPU has AVX-512 (checked).
        return unsafe { velocity_lanes_avx512(r, m, dfq, d, v, rmax) };
    }
    let mut cnt = [0u32; 8];
    let mut div = [0.0; 8];
    let mut curl = [[0.0; 8]; 3];
    let ([dx, dy, dz], [vx, vy, vz]) = (d, v);
    for i in (0..n).step_by(8) {
        for l in 0..8 {
            let k = i + l;
            cnt[l] += (r[k] < rmax) as u32;
            let g = m[k] * dfq[k];
            div[l] += g * (vx[k] * dx[k] + vy[k] * dy[k] + vz[k] * dz[k]);
            curl[0][l] += g * (vy[k] * dz[k] - vz[k] * dy[k]);
            curl[1][l] += g * (vz[k] * dx[k] - vx[k] * dz[k]);
            curl[2][l] += g * (vx[k] * dy[k] - vy[k] * dx[k]);
        }
    }
    (cnt, div, curl)
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f")]
#[inline]
unsafe fn velocity_lanes_avx512(
    r: &[f64],
    m: &[f64],
    dfq: &[f64],
    d: [&[f64]; 3],
    v: [&[f64]; 3],
    rmax: f64,
) -> ([u32; 8], [f64; 8], [[f64; 8]; 3]) {
    use std::arch::x86_64::*;
    let rmaxv = _mm512_set1_pd(rmax);
    let one = _mm512_set1_epi64(1);
    let mut cnt = _mm512_setzero_si512();
    let mut div = _mm512_setzero_pd();
    let mut curl = [_mm512_setzero_pd(); 3];
    for i in (0..r.len()).step_by(8) {
        // SAFETY: i + 8 <= r.len() <= every other slice's length (the caller's assertions).
        let ld = |s: &[f64]| unsafe { _mm512_loadu_pd(s.as_ptr().add(i)) };
        let inside = _mm512_cmp_pd_mask::<_CMP_LT_OQ>(ld(r), rmaxv);
        cnt = _mm512_mask_add_epi64(cnt, inside, cnt, one);
        let g = _mm512_mul_pd(ld(m), ld(dfq));
        let (dx, dy, dz) = (ld(d[0]), ld(d[1]), ld(d[2]));
        let (vx, vy, vz) = (ld(v[0]), ld(v[1]), ld(v[2]));
        let dot = _mm512_add_pd(
            _mm512_add_pd(_mm512_mul_pd(vx, dx), _mm512_mul_pd(vy, dy)),
            _mm512_mul_pd(vz, dz),
        );
        div = _mm512_add_pd(div, _mm512_mul_pd(g, dot));
        let cross = [
            _mm512_sub_pd(_mm512_mul_pd(vy, dz), _mm512_mul_pd(vz, dy)),
            _mm512_sub_pd(_mm512_mul_pd(vz, dx), _mm512_mul_pd(vx, dz)),
            _mm512_sub_pd(_mm512_mul_pd(vx, dy), _mm512_mul_pd(vy, dx)),
        ];
        for k in 0..3 {
            curl[k] = _mm512_add_pd(curl[k], _mm512_mul_pd(g, cross[k]));
        }
    }
    let mut c64 = [0u64; 8];
    let (mut dv, mut cv) = ([0.0; 8], [[0.0; 8]; 3]);
    // SAFETY: the arrays hold 8 lanes each.
    unsafe {
        _mm512_storeu_si512(c64.as_mut_ptr() as *mut __m512i, cnt);
        _mm512_storeu_pd(dv.as_mut_ptr(), div);
        for k in 0..3 {
            _mm512_storeu_pd(cv[k].as_mut_ptr(), curl[k]);
        }
    }
    (c64.map(|c| c as u32), dv, cv)
}

/// As [`load_records`] for two-field records: `out[f][l] = v[idx[l]][f]`.
#[inline(always)]
pub(super) fn load_pairs<const WIDE: bool>(v: &[[f64; 2]], idx: &[usize; 8]) -> [[f64; 8]; 2] {
    assert!(idx.iter().all(|&i| i < v.len()));
    #[cfg(target_arch = "x86_64")]
    if WIDE && avx512() {
        // SAFETY: as in load_records.
        return unsafe { pairs_avx512(v, idx) };
    }
    let mut out = [[0.0; 8]; 2];
    for (l, &i) in idx.iter().enumerate() {
        out[0][l] = v[i][0];
        out[1][l] = v[i][1];
    }
    out
}

/// Four 16-byte records per register, then the even and the odd words picked out.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f,avx512dq")]
#[inline]
unsafe fn pairs_avx512(v: &[[f64; 2]], idx: &[usize; 8]) -> [[f64; 8]; 2] {
    use std::arch::x86_64::*;
    let p = v.as_ptr() as *const f64;
    let mut q = [_mm512_setzero_pd(); 2];
    for (h, q) in q.iter_mut().enumerate() {
        let at = |l: usize| 2 * idx[4 * h + l];
        // SAFETY: idx[l] < v.len() (the caller's assertion), so each 16-byte load is inside.
        unsafe {
            let z = _mm512_castpd128_pd512(_mm_loadu_pd(p.add(at(0))));
            let z = _mm512_insertf64x2::<1>(z, _mm_loadu_pd(p.add(at(1))));
            let z = _mm512_insertf64x2::<2>(z, _mm_loadu_pd(p.add(at(2))));
            *q = _mm512_insertf64x2::<3>(z, _mm_loadu_pd(p.add(at(3))));
        }
    }
    let (lo, hi) = (q[0], q[1]);
    let even = _mm512_setr_epi64(0, 2, 4, 6, 8, 10, 12, 14);
    let odd = _mm512_setr_epi64(1, 3, 5, 7, 9, 11, 13, 15);
    let mut out = [[0.0; 8]; 2];
    // SAFETY: out[f] holds 8 f64.
    unsafe {
        _mm512_storeu_pd(out[0].as_mut_ptr(), _mm512_permutex2var_pd(lo, even, hi));
        _mm512_storeu_pd(out[1].as_mut_ptr(), _mm512_permutex2var_pd(lo, odd, hi));
    }
    out
}

/// Writes to `sel[..k]` the indices `j` (ascending) with `d2[j] < r2` and `idx[j] != a`,
/// and to `sel_r2[..k]` their `d2[j]`; returns `k`. The buffers only grow (no clearing).
#[inline(always)]
pub(super) fn select_within(
    d2: &[f64],
    idx: &[u32],
    a: u32,
    r2: f64,
    sel: &mut Vec<u32>,
    sel_r2: &mut Vec<f64>,
) -> usize {
    let n = d2.len().min(idx.len());
    if sel.len() < n {
        sel.resize(n, 0);
    }
    if sel_r2.len() < n {
        sel_r2.resize(n, 0.0);
    }
    let (d2, idx, sel, sel_r2) = (&d2[..n], &idx[..n], &mut sel[..n], &mut sel_r2[..n]);
    #[cfg(target_arch = "x86_64")]
    if avx512() {
        // SAFETY: as in solve_group_dispatch.
        return unsafe { select_avx512(d2, idx, a, r2, sel, sel_r2) };
    }
    select_scalar(d2, idx, a, r2, sel, sel_r2, 0, 0)
}

/// The group gather's inner loop for a group that uses one image per candidate: every
/// particle of `ranges`, moved (if `shift`) to its periodic image nearest `c` (box `l`),
/// kept if its box gap to `lo..hi` squared is below `r2`; the positions (by coordinate), the
/// records (position, velocity, mass) and the indices of those kept written from 0 on, as
/// `Group::gather` writes them. Returns the
/// count, or None, doing nothing, off the AVX-512 path. The outputs need room for the
/// ranges' total plus 8.
#[inline(always)]
pub(super) fn gather_near(
    p: &Particles,
    ranges: &[std::ops::Range<usize>],
    c: [f64; 3],
    shift: Option<[f64; 3]>,
    lo: &[f64; 3],
    hi: &[f64; 3],
    r2: f64,
    x: [&mut [f64]; 3],
    rec: &mut [Record],
    idx: &mut [u32],
) -> Option<usize> {
    #[cfg(target_arch = "x86_64")]
    if avx512() {
        // SAFETY: as in solve_group_dispatch.
        return Some(unsafe { gather_near_avx512(p, ranges, c, shift, lo, hi, r2, x, rec, idx) });
    }
    let _ = (p, ranges, c, shift, lo, hi, r2, x, rec, idx);
    None
}

/// Eight particles at a time: their positions and velocities loaded as three vectors each and
/// transposed to coordinates, the scalar loop's wrap (`d > L/2`: `x - L`; `d < -L/2`:
/// `x + L`) and gap test lane by lane, the kept lanes compressed and stored eight wide at
/// the write position.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f,avx512vl")]
fn gather_near_avx512(
    p: &Particles,
    ranges: &[std::ops::Range<usize>],
    c: [f64; 3],
    shift: Option<[f64; 3]>,
    lo: &[f64; 3],
    hi: &[f64; 3],
    r2: f64,
    x: [&mut [f64]; 3],
    rec: &mut [Record],
    idx: &mut [u32],
) -> usize {
    use std::arch::x86_64::*;
    let total: usize = ranges.iter().map(|r| r.len()).sum();
    let np = p.pos.len();
    assert!(p.vel.len() == np && p.mass.len() == np);
    assert!(ranges.iter().all(|r| r.start <= r.end && r.end <= np));
    let room = total + 8;
    assert!(x.iter().all(|a| a.len() >= room) && rec.len() >= room && idx.len() >= room);
    let [x0, x1, x2] = x;
    // Source lanes of coordinate k of eight packed triples a|b|c: first from a|b, then the
    // rest from c (indices 8.. of the second table).
    let first = [
        _mm512_setr_epi64(0, 3, 6, 9, 12, 15, 0, 0),
        _mm512_setr_epi64(1, 4, 7, 10, 13, 0, 0, 0),
        _mm512_setr_epi64(2, 5, 8, 11, 14, 0, 0, 0),
    ];
    let second = [
        _mm512_setr_epi64(0, 1, 2, 3, 4, 5, 10, 13),
        _mm512_setr_epi64(0, 1, 2, 3, 4, 8, 11, 14),
        _mm512_setr_epi64(0, 1, 2, 3, 4, 9, 12, 15),
    ];
    let transpose = |a: __m512d, b: __m512d, cc: __m512d| {
        [0, 1, 2]
            .map(|k| _mm512_permutex2var_pd(_mm512_permutex2var_pd(a, first[k], b), second[k], cc))
    };
    let cv = c.map(|c| _mm512_set1_pd(c));
    let (lv, hv) = (lo.map(|c| _mm512_set1_pd(c)), hi.map(|c| _mm512_set1_pd(c)));
    let (lbox, half) = match shift {
        Some(l) => (l, l.map(|l| 0.5 * l)),
        None => ([0.0; 3], [0.0; 3]),
    };
    let lboxv = lbox.map(|c| _mm512_set1_pd(c));
    let halfv = half.map(|c| _mm512_set1_pd(c));
    let nhalfv = half.map(|c| _mm512_set1_pd(-c));
    let zero = _mm512_setzero_pd();
    let r2v = _mm512_set1_pd(r2);
    let lane = _mm256_setr_epi32(0, 1, 2, 3, 4, 5, 6, 7);
    let mut n = 0;
    for r in ranges {
        let mut j = r.start;
        while j < r.end {
            let left = r.end - j;
            let cnt = left.min(8);
            let valid: __mmask8 = ((1u32 << cnt) - 1) as u8;
            let words = 3 * cnt;
            let wm = |w: usize| -> __mmask8 {
                let k = words.saturating_sub(8 * w).min(8);
                ((1u32 << k) - 1) as u8
            };
            // SAFETY: the masked loads read the 3 cnt words of particles j..j + cnt and the
            // cnt masses, within the slices (j + cnt <= r.end <= np); the stores reach
            // n + 8 <= total + 8 <= every output's length, as n <= the particles read.
            unsafe {
                let pp = p.pos.as_ptr().add(j) as *const f64;
                let vp = p.vel.as_ptr().add(j) as *const f64;
                let xs = transpose(
                    _mm512_maskz_loadu_pd(wm(0), pp),
                    _mm512_maskz_loadu_pd(wm(1), pp.add(8)),
                    _mm512_maskz_loadu_pd(wm(2), pp.add(16)),
                );
                let vs = transpose(
                    _mm512_maskz_loadu_pd(wm(0), vp),
                    _mm512_maskz_loadu_pd(wm(1), vp.add(8)),
                    _mm512_maskz_loadu_pd(wm(2), vp.add(16)),
                );
                let mut g2 = zero;
                let mut xo = xs;
                for k in 0..3 {
                    if shift.is_some() {
                        let d = _mm512_sub_pd(xs[k], cv[k]);
                        let up = _mm512_cmp_pd_mask::<_CMP_GT_OQ>(d, halfv[k]);
                        let down = _mm512_cmp_pd_mask::<_CMP_LT_OQ>(d, nhalfv[k]) & !up;
                        xo[k] = _mm512_mask_sub_pd(xo[k], up, xo[k], lboxv[k]);
                        xo[k] = _mm512_mask_add_pd(xo[k], down, xo[k], lboxv[k]);
                    }
                    let g = _mm512_max_pd(_mm512_sub_pd(lv[k], xo[k]), _mm512_sub_pd(xo[k], hv[k]));
                    let g = _mm512_max_pd(g, zero);
                    g2 = _mm512_add_pd(g2, _mm512_mul_pd(g, g));
                }
                let keep = _mm512_mask_cmp_pd_mask::<_CMP_LT_OQ>(valid, g2, r2v);
                let mv = _mm512_maskz_loadu_pd(valid, p.mass.as_ptr().add(j));
                let jv = _mm256_add_epi32(_mm256_set1_epi32(j as i32), lane);
                let pick = |v: __m512d| _mm512_maskz_compress_pd(keep, v);
                for (o, val) in [&mut *x0, &mut *x1, &mut *x2].into_iter().zip(xo) {
                    _mm512_storeu_pd(o.as_mut_ptr().add(n), pick(val));
                }
                // The kept particles' records: their fields compressed, then transposed
                // from fields to records.
                let rows = transpose8([
                    pick(xo[0]),
                    pick(xo[1]),
                    pick(xo[2]),
                    pick(vs[0]),
                    pick(vs[1]),
                    pick(vs[2]),
                    pick(mv),
                    zero,
                ]);
                let rp = rec.as_mut_ptr().add(n) as *mut f64;
                for (l, row) in rows.into_iter().enumerate() {
                    _mm512_store_pd(rp.add(8 * l), row);
                }
                _mm256_storeu_si256(
                    idx.as_mut_ptr().add(n) as *mut __m256i,
                    _mm256_maskz_compress_epi32(keep, jv),
                );
                n += keep.count_ones() as usize;
            }
            j += cnt;
        }
    }
    n
}

/// [`super::density`]'s `Group::filter` inner loop: the candidates `0..n` of an outer group
/// (positions by coordinate, records, tree indices) whose box gap to `lo..hi` squared is
/// below `r2`, copied (positions, records, indices) from 0 on; the same gap arithmetic as
/// [`gather_near`]. Returns the count, or None, doing nothing, off the AVX-512 path. The
/// inputs hold at least `n` entries; the outputs need room for `n + 8`.
#[inline(always)]
pub(super) fn filter_near(
    x: [&[f64]; 3],
    rec: &[Record],
    idx: &[u32],
    n: usize,
    lo: &[f64; 3],
    hi: &[f64; 3],
    r2: f64,
    out_x: [&mut [f64]; 3],
    out_rec: &mut [Record],
    out_idx: &mut [u32],
) -> Option<usize> {
    #[cfg(target_arch = "x86_64")]
    if avx512() {
        // SAFETY: as in solve_group_dispatch.
        return Some(unsafe {
            filter_near_avx512(x, rec, idx, n, lo, hi, r2, out_x, out_rec, out_idx)
        });
    }
    let _ = (x, rec, idx, n, lo, hi, r2, out_x, out_rec, out_idx);
    None
}

/// Eight candidates at a time: masked loads past the last, the gap test, the kept lanes'
/// positions and indices compressed and stored eight wide at the write position, their
/// records copied one by one.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f,avx512vl")]
fn filter_near_avx512(
    x: [&[f64]; 3],
    rec: &[Record],
    idx: &[u32],
    n: usize,
    lo: &[f64; 3],
    hi: &[f64; 3],
    r2: f64,
    out_x: [&mut [f64]; 3],
    out_rec: &mut [Record],
    out_idx: &mut [u32],
) -> usize {
    use std::arch::x86_64::*;
    assert!(x.iter().all(|a| a.len() >= n) && idx.len() >= n && rec.len() >= n);
    assert!(out_x.iter().all(|a| a.len() >= n + 8));
    assert!(out_idx.len() >= n + 8 && out_rec.len() >= n);
    let (lv, hv) = (lo.map(|c| _mm512_set1_pd(c)), hi.map(|c| _mm512_set1_pd(c)));
    let zero = _mm512_setzero_pd();
    let r2v = _mm512_set1_pd(r2);
    let [o0, o1, o2] = out_x;
    let mut k = 0;
    let mut j = 0;
    while j < n {
        let valid: __mmask8 = ((1u32 << (n - j).min(8)) - 1) as u8;
        // SAFETY: the masked loads read entries j..min(j + 8, n), within the inputs; the
        // stores reach k + 8 <= j + 8 <= n + 8, within the outputs (k <= j).
        let keep = unsafe {
            let xs = [x[0], x[1], x[2]].map(|a| _mm512_maskz_loadu_pd(valid, a.as_ptr().add(j)));
            let mut g2 = zero;
            for c in 0..3 {
                let g = _mm512_max_pd(_mm512_sub_pd(lv[c], xs[c]), _mm512_sub_pd(xs[c], hv[c]));
                let g = _mm512_max_pd(g, zero);
                g2 = _mm512_add_pd(g2, _mm512_mul_pd(g, g));
            }
            let keep = _mm512_mask_cmp_pd_mask::<_CMP_LT_OQ>(valid, g2, r2v);
            for (o, v) in [&mut *o0, &mut *o1, &mut *o2].into_iter().zip(xs) {
                _mm512_storeu_pd(o.as_mut_ptr().add(k), _mm512_maskz_compress_pd(keep, v));
            }
            let iv = _mm256_maskz_loadu_epi32(valid, idx.as_ptr().add(j) as *const i32);
            _mm256_storeu_si256(
                out_idx.as_mut_ptr().add(k) as *mut __m256i,
                _mm256_maskz_compress_epi32(keep, iv),
            );
            keep
        };
        let mut m = keep;
        while m != 0 {
            out_rec[k] = rec[j + m.trailing_zeros() as usize];
            k += 1;
            m &= m - 1;
        }
        j += 8;
    }
    k
}

/// Branch-free selection of the entries from `from` on, written from `k` on; returns the
/// new count.
#[inline(always)]
fn select_scalar(
    d2: &[f64],
    idx: &[u32],
    a: u32,
    r2: f64,
    sel: &mut [u32],
    sel_r2: &mut [f64],
    from: usize,
    mut k: usize,
) -> usize {
    for j in from..d2.len() {
        sel[k] = j as u32;
        sel_r2[k] = d2[j];
        k += (d2[j] < r2 && idx[j] != a) as usize;
    }
    k
}

/// Eight candidates at a time: compare, compress the passing lanes to the front, store all
/// eight at the write position (never past the input's length, as it trails the read one).
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f,avx512vl")]
fn select_avx512(
    d2: &[f64],
    idx: &[u32],
    a: u32,
    r2: f64,
    sel: &mut [u32],
    sel_r2: &mut [f64],
) -> usize {
    use std::arch::x86_64::*;
    let n = d2.len();
    assert!(idx.len() == n && sel.len() == n && sel_r2.len() == n);
    let r2v = _mm512_set1_pd(r2);
    let av = _mm256_set1_epi32(a as i32);
    let mut jv = _mm256_setr_epi32(0, 1, 2, 3, 4, 5, 6, 7);
    let eight = _mm256_set1_epi32(8);
    let (mut j, mut k) = (0, 0);
    while j + 8 <= n {
        // SAFETY: j + 8 <= n and k <= j, so every access lies within the slices.
        unsafe {
            let d = _mm512_loadu_pd(d2.as_ptr().add(j));
            let iv = _mm256_loadu_si256(idx.as_ptr().add(j) as *const __m256i);
            let m = _mm512_cmp_pd_mask::<_CMP_LT_OQ>(d, r2v) & _mm256_cmpneq_epi32_mask(iv, av);
            _mm256_storeu_si256(
                sel.as_mut_ptr().add(k) as *mut __m256i,
                _mm256_maskz_compress_epi32(m, jv),
            );
            _mm512_storeu_pd(sel_r2.as_mut_ptr().add(k), _mm512_maskz_compress_pd(m, d));
            k += m.count_ones() as usize;
        }
        jv = _mm256_add_epi32(jv, eight);
        j += 8;
    }
    select_scalar(d2, idx, a, r2, sel, sel_r2, j, k)
}

/// The pair test of the force pass's leaf loops, `r < SUPPORT max(h_i, h_j)` without
/// minimum images, for particle `i` at `xi` against the particles `js` (positions `x`,
/// `(SUPPORT h)^2` in `s2`): the pairs that pass are appended to `bt` as the scalar loop
/// appends them. `bt` needs room for `js.len()` rounded up to a multiple of 8. Returns
/// false, doing nothing, off the AVX-512 path.
#[inline(always)]
pub(super) fn hits(
    i: usize,
    xi: [f64; 3],
    x: [&[f64]; 3],
    s2: &[f64],
    js: std::ops::Range<usize>,
    bt: &mut Batch,
) -> bool {
    #[cfg(target_arch = "x86_64")]
    if avx512() {
        // SAFETY: as in solve_group_dispatch.
        unsafe { hits_avx512(i, xi, x, s2, js, bt) };
        return true;
    }
    let _ = (i, xi, x, s2, js, bt);
    false
}

/// Eight partners at a time: masked loads past the end of `js`, the passing lanes
/// compressed to the front and stored eight wide at the write position.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f,avx512vl")]
fn hits_avx512(
    i: usize,
    xi: [f64; 3],
    x: [&[f64]; 3],
    s2: &[f64],
    js: std::ops::Range<usize>,
    bt: &mut Batch,
) {
    use std::arch::x86_64::*;
    let [x, y, z] = x;
    assert!(js.end <= x.len().min(y.len()).min(z.len()).min(s2.len()));
    assert!(bt.n + js.len().div_ceil(8) * 8 <= BATCH);
    let (xv, yv, zv) = (
        _mm512_set1_pd(xi[0]),
        _mm512_set1_pd(xi[1]),
        _mm512_set1_pd(xi[2]),
    );
    let s2iv = _mm512_set1_pd(s2[i]);
    let iv = _mm256_set1_epi32(i as i32);
    let lane = _mm256_setr_epi32(0, 1, 2, 3, 4, 5, 6, 7);
    let mut n = bt.n;
    let mut j = js.start;
    while j < js.end {
        let left = js.end - j;
        let valid: __mmask8 = if left >= 8 { 0xff } else { (1u8 << left) - 1 };
        // SAFETY: j < js.end <= every input's length, and the masked-off lanes past it are
        // not read; n + 8 <= BATCH by the assertion (n grows by at most 8 per pass).
        unsafe {
            let d0 = _mm512_sub_pd(xv, _mm512_maskz_loadu_pd(valid, x.as_ptr().add(j)));
            let d1 = _mm512_sub_pd(yv, _mm512_maskz_loadu_pd(valid, y.as_ptr().add(j)));
            let d2 = _mm512_sub_pd(zv, _mm512_maskz_loadu_pd(valid, z.as_ptr().add(j)));
            let s2j = _mm512_maskz_loadu_pd(valid, s2.as_ptr().add(j));
            // The scalar loop's operations in its order: (d0 d0 + d1 d1) + d2 d2, and
            // lim = s2j if s2j > s2i else s2i.
            let r2 = _mm512_add_pd(
                _mm512_add_pd(_mm512_mul_pd(d0, d0), _mm512_mul_pd(d1, d1)),
                _mm512_mul_pd(d2, d2),
            );
            let gt = _mm512_cmp_pd_mask::<_CMP_GT_OQ>(s2j, s2iv);
            let lim = _mm512_mask_blend_pd(gt, s2iv, s2j);
            let m = _mm512_mask_cmp_pd_mask::<_CMP_LT_OQ>(valid, r2, lim);
            let jv = _mm256_add_epi32(_mm256_set1_epi32(j as i32), lane);
            _mm256_storeu_si256(bt.i.as_mut_ptr().add(n) as *mut __m256i, iv);
            _mm256_storeu_si256(
                bt.j.as_mut_ptr().add(n) as *mut __m256i,
                _mm256_maskz_compress_epi32(m, jv),
            );
            _mm512_storeu_pd(bt.d[0].as_mut_ptr().add(n), _mm512_maskz_compress_pd(m, d0));
            _mm512_storeu_pd(bt.d[1].as_mut_ptr().add(n), _mm512_maskz_compress_pd(m, d1));
            _mm512_storeu_pd(bt.d[2].as_mut_ptr().add(n), _mm512_maskz_compress_pd(m, d2));
            _mm512_storeu_pd(bt.r2.as_mut_ptr().add(n), _mm512_maskz_compress_pd(m, r2));
            n += m.count_ones() as usize;
        }
        j += 8;
    }
    bt.n = n;
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::boundary::Boundary;
    use crate::hydro::EquationOfState;
    use crate::ics::lattice::uniform_box;
    use crate::ics::random::SplitMix64;
    use crate::ics::sphere::plummer;
    use crate::integrate::timestep::TimestepParams;
    use crate::kernel::KernelKind;
    use crate::sim::{Simulation, SphConfig};

    /// A stirred periodic box: groups of one image per candidate (the wrap) and of
    /// minimum images.
    fn stirred_box() -> (Particles, Boundary) {
        let (mut p, boundary) = uniform_box(10, 1.0, 1.0, 0.3, 2, 1.3);
        let mut rng = SplitMix64::new(4);
        for v in p.vel.iter_mut() {
            let g = rng.gaussian3();
            *v = [0.3 * g[0], 0.3 * g[1], 0.3 * g[2]];
        }
        p.u = vec![1.0; p.len()];
        (p, boundary)
    }

    /// A larger stirred box, whose blocks of groups are gathered at one image each (the
    /// small box's blocks need minimum images and are solved group by group).
    fn stirred_large_box() -> (Particles, Boundary) {
        let (mut p, boundary) = uniform_box(16, 1.0, 1.0, 0.3, 3, 1.3);
        let mut rng = SplitMix64::new(5);
        for v in p.vel.iter_mut() {
            let g = rng.gaussian3();
            *v = [0.3 * g[0], 0.3 * g[1], 0.3 * g[2]];
        }
        p.u = vec![1.0; p.len()];
        (p, boundary)
    }

    /// A centrally concentrated Plummer ball with open boundaries: h varies by ~10x, the
    /// group gather runs unshifted, and many lists are refilled wider.
    fn plummer_ball() -> (Particles, Boundary) {
        let (pos, vel, mass) = plummer(1500, 1.0, 0.2, 2.0, 5);
        let mut p = Particles::from_state(pos, vel, mass);
        p.u = vec![1.0; p.len()];
        (p, Boundary::Open)
    }

    /// A few steps on one thread, on the portable path or not, with the density's groups
    /// in outer blocks or not.
    fn run_with(
        kernel: KernelKind,
        portable: bool,
        unblocked: bool,
        ic: fn() -> (Particles, Boundary),
    ) -> Particles {
        let pool = rayon::ThreadPoolBuilder::new()
            .num_threads(1)
            .build()
            .unwrap();
        pool.install(|| {
            PORTABLE.with(|p| p.set(portable));
            crate::hydro::density::UNBLOCKED.with(|u| u.set(unblocked));
            let (p, boundary) = ic();
            let config = SphConfig::with_kernel(kernel, EquationOfState::Adiabatic { gamma: 1.4 });
            let mut sim =
                Simulation::new(p, boundary, config, TimestepParams::default(), 0.0).unwrap();
            for _ in 0..5 {
                sim.step(f64::INFINITY).unwrap();
            }
            PORTABLE.with(|p| p.set(false));
            crate::hydro::density::UNBLOCKED.with(|u| u.set(false));
            sim.particles
        })
    }

    fn run(kernel: KernelKind, portable: bool, ic: fn() -> (Particles, Boundary)) -> Particles {
        run_with(kernel, portable, false, ic)
    }

    /// Filtering each group's candidates from its block's gather gives the same bits as a
    /// walk and gather per group: the same candidates, order and images (open, periodic at
    /// one image per block, periodic with minimum images), on both paths.
    #[test]
    fn outer_blocks_agree_bit_for_bit() {
        for portable in [false, true] {
            for (name, ic) in [
                ("periodic box", stirred_box as fn() -> _),
                ("large periodic box", stirred_large_box),
                ("Plummer ball", plummer_ball),
            ] {
                let kernel = KernelKind::CubicSpline;
                let blocked = run_with(kernel, portable, false, ic);
                let unblocked = run_with(kernel, portable, true, ic);
                assert!(blocked.rho.iter().all(|r| r.is_finite()), "{name}");
                assert_eq!(blocked, unblocked, "{name}, portable {portable}");
            }
        }
    }

    /// The AVX-512 and portable paths give the same bits (where the CPU has AVX-512; a test
    /// that cannot fail elsewhere, as both sides then run the portable code).
    #[test]
    fn paths_agree_bit_for_bit() {
        for kernel in [KernelKind::CubicSpline, KernelKind::WendlandC2] {
            for (name, ic) in [
                ("periodic box", stirred_box as fn() -> _),
                ("Plummer ball", plummer_ball),
            ] {
                let (wide, portable) = (run(kernel, false, ic), run(kernel, true, ic));
                assert!(wide.rho.iter().all(|r| r.is_finite()), "{name}");
                assert_eq!(wide, portable, "{} {name}", kernel.name());
            }
        }
    }

    /// The record loads give what indexing gives, for indices repeated and in any order.
    #[test]
    fn record_loads_match_indexing() {
        let rec: Vec<Record> = (0..20)
            .map(|i| Record(std::array::from_fn(|f| (10 * i + f) as f64)))
            .collect();
        let pairs: Vec<[f64; 2]> = (0..20).map(|i| [i as f64, -(i as f64)]).collect();
        let idx = [19, 0, 3, 3, 7, 12, 0, 5];
        let r = load_records::<true>(&rec, &idx);
        let q = load_pairs::<true>(&pairs, &idx);
        for (l, &i) in idx.iter().enumerate() {
            for f in 0..8 {
                assert_eq!(r[f][l], rec[i].0[f]);
            }
            assert_eq!([q[0][l], q[1][l]], pairs[i]);
        }
        assert_eq!(r, load_records::<false>(&rec, &idx));
        assert_eq!(q, load_pairs::<false>(&pairs, &idx));
    }

    #[test]
    fn selection_matches_scalar() {
        let mut rng = SplitMix64::new(9);
        for n in [0, 1, 7, 8, 9, 31, 200] {
            let d2: Vec<f64> = (0..n).map(|_| rng.next_f64()).collect();
            let idx: Vec<u32> = (0..n as u32).map(|j| j % 5).collect();
            let (mut sel, mut sel_r2) = (vec![7; 3], vec![2.0; 300]);
            let k = select_within(&d2, &idx, 3, 0.5, &mut sel, &mut sel_r2);
            let want: Vec<u32> = (0..n as u32)
                .filter(|&j| d2[j as usize] < 0.5 && idx[j as usize] != 3)
                .collect();
            assert_eq!(sel[..k], want);
            let want_r2: Vec<f64> = want.iter().map(|&j| d2[j as usize]).collect();
            assert_eq!(sel_r2[..k], want_r2);
        }
    }
}
