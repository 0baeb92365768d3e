//! The SPH passes' AVX-512 kernels, each with the portable loop it replaces: the h–rho
//! solve's candidate gather and filter ([`gather_near`], [`filter_near`]) and selection
//! ([`select_within`]), written with AVX-512 permutes and compress, and the force pass's
//! pair test ([`hits`]). They run inside the AVX-512 builds of the `dispatch!` functions
//! of [`super::density`] and [`super::force`] (see [`crate::arch`]).
//!
//! Each writes what its scalar loop writes, so the paths give identical bits.
//!
//! With [`crate::arch`], `gravity/simd.rs` and `tree/simd.rs`, the only modules allowed
//! `unsafe`: here, calling the `#[target_feature]` functions after detecting the
//! features, and vector loads and stores within the slices' bounds.
#![allow(unsafe_code)]

#[cfg(target_arch = "x86_64")]
use crate::arch::transpose8;
use crate::arch::{avx512, Record};
use crate::Particles;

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
        // SAFETY: avx512() is true only where the CPU has AVX-512 F and VL.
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
        // SAFETY: avx512() is true only where the CPU has AVX-512 F and VL.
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
        // SAFETY: avx512() is true only where the CPU has AVX-512 F and VL.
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
/// `(SUPPORT h)^2` in `s2`): the pairs that pass are appended to `out` as the scalar loop
/// appends them. `out` needs room for `js.len()` rounded up to a multiple of 8. Returns
/// false, doing nothing, off the AVX-512 path.
#[inline(always)]
pub(super) fn hits<const N: usize>(
    i: usize,
    xi: [f64; 3],
    x: [&[f64]; 3],
    s2: &[f64],
    js: std::ops::Range<usize>,
    out: Found<N>,
) -> bool {
    #[cfg(target_arch = "x86_64")]
    if avx512() {
        // SAFETY: avx512() is true only where the CPU has AVX-512 F and VL.
        unsafe { hits_avx512(i, xi, x, s2, js, out) };
        return true;
    }
    let _ = (i, xi, x, s2, js, out);
    false
}

/// Where [`hits`] appends the pairs that pass, from entry `*n` on (which it advances): the
/// particles (tree order), `d = x_i - x_j` by coordinate and `r^2`.
pub(super) struct Found<'a, const N: usize> {
    pub i: &'a mut [u32; N],
    pub j: &'a mut [u32; N],
    pub d: &'a mut [[f64; N]; 3],
    pub r2: &'a mut [f64; N],
    pub n: &'a mut usize,
}

/// Eight partners at a time: masked loads past the end of `js`, the passing lanes
/// compressed to the front and stored eight wide at the write position.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f,avx512vl")]
#[inline]
fn hits_avx512<const N: usize>(
    i: usize,
    xi: [f64; 3],
    x: [&[f64]; 3],
    s2: &[f64],
    js: std::ops::Range<usize>,
    bt: Found<N>,
) {
    use std::arch::x86_64::*;
    let [x, y, z] = x;
    assert!(js.end <= x.len().min(y.len()).min(z.len()).min(s2.len()));
    assert!(*bt.n + js.len().div_ceil(8) * 8 <= N);
    let (xv, yv, zv) = (
        _mm512_set1_pd(xi[0]),
        _mm512_set1_pd(xi[1]),
        _mm512_set1_pd(xi[2]),
    );
    let s2iv = _mm512_set1_pd(s2[i]);
    let iv = _mm256_set1_epi32(i as i32);
    let lane = _mm256_setr_epi32(0, 1, 2, 3, 4, 5, 6, 7);
    let mut n = *bt.n;
    let mut j = js.start;
    while j < js.end {
        let left = js.end - j;
        let valid: __mmask8 = if left >= 8 { 0xff } else { (1u8 << left) - 1 };
        // SAFETY: j < js.end <= every input's length, and the masked-off lanes past it are
        // not read; n + 8 <= N by the assertion (n grows by at most 8 per pass).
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
    *bt.n = n;
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::ics::random::SplitMix64;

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
