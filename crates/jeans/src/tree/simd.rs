//! The two passes of a midpoint bisection over a node's particles held by coordinate
//! (columns): [`side_bounds`] counts the particles left of the cut and takes both sides'
//! tight bounds; [`partition`] copies them, stably, into the other buffer, left side first.
//! Each has a portable loop and an AVX-512 one (a compare gives the side mask of 8
//! particles; masked min/max grow the bounds; compress and masked stores move them), and
//! both give the same bits: the partition is stable, so its output is fully determined, and
//! min/max are exact (the bounds' zeros are made +0 so that their sign does not depend on
//! the order the lanes were reduced in).
//!
//! With `gravity/simd.rs` and `hydro/simd.rs`, a module allowed `unsafe`: calling the
//! `#[target_feature]` functions after detecting the features, and vector loads and
//! stores, masked to the slices' bounds.
#![allow(unsafe_code)]

use super::Bounds;

/// Whether the AVX-512 loops run: where `gravity::simd::isa` chose AVX-512 (`JEANS_ISA`
/// caps it) and the CPU also has the VL subset (the 8-lane index compress).
pub(super) fn avx512() -> bool {
    static ON: std::sync::OnceLock<bool> = std::sync::OnceLock::new();
    *ON.get_or_init(|| {
        #[cfg(target_arch = "x86_64")]
        {
            crate::gravity::simd::isa() == crate::gravity::simd::Isa::Avx512
                && is_x86_feature_detected!("avx512vl")
        }
        #[cfg(not(target_arch = "x86_64"))]
        false
    })
}

/// The particles of a node on either side of the cut ([`side_bounds`]).
#[derive(Clone, Copy, Debug, PartialEq)]
pub(super) struct Sides {
    /// How many have `x[axis] < cut` (the left side).
    pub nl: usize,
    /// Whether every left particle comes before every right one already (nothing to move).
    pub in_order: bool,
    pub left: Bounds,
    pub right: Bounds,
}

/// The number of particles with `x[axis] < cut`, whether they already come first, and the
/// tight bounds of those (left) and of the others (right). A NaN coordinate compares false,
/// so such a particle goes right, and it never enters a bound. `x` has three columns of one
/// length.
pub(super) fn side_bounds(x: [&[f64]; 3], axis: usize, cut: f64, simd: bool) -> Sides {
    let n = x[0].len();
    assert!(x[1].len() == n && x[2].len() == n && axis < 3);
    #[cfg(target_arch = "x86_64")]
    if simd {
        // SAFETY: `simd` is true only where `avx512()` is (AVX-512F and VL).
        return unsafe { side_bounds_avx512(x, axis, cut) };
    }
    let _ = simd;
    let (mut l, mut r) = (super::EMPTY, super::EMPTY);
    let (mut nl, mut in_order) = (0, true);
    for i in 0..n {
        let p = [x[0][i], x[1][i], x[2][i]];
        if p[axis] < cut {
            super::grow(&mut l, p);
            in_order &= nl == i;
            nl += 1;
        } else {
            super::grow(&mut r, p);
        }
    }
    Sides {
        nl,
        in_order,
        left: positive_zeros(l),
        right: positive_zeros(r),
    }
}

/// `-0.0 + 0.0 = +0.0`; every other value is unchanged.
fn positive_zeros(b: Bounds) -> Bounds {
    (b.0.map(|v| v + 0.0), b.1.map(|v| v + 0.0))
}

/// Copies the particles `src` (coordinates, input indices) into `dst`: the `nl` with
/// `x[axis] < cut` to the front, then the others, each side in its order in `src`.
/// `nl` must be that count ([`side_bounds`]).
pub(super) fn partition(
    src: [&[f64]; 3],
    src_idx: &[u32],
    dst: [&mut [f64]; 3],
    dst_idx: &mut [u32],
    axis: usize,
    cut: f64,
    nl: usize,
    simd: bool,
) {
    let n = src_idx.len();
    assert!(src.iter().all(|c| c.len() == n) && dst.iter().all(|c| c.len() == n));
    assert!(dst_idx.len() == n && nl <= n && axis < 3);
    #[cfg(target_arch = "x86_64")]
    if simd {
        // SAFETY: `simd` is true only where `avx512()` is (AVX-512F and VL).
        unsafe { partition_avx512(src, src_idx, dst, dst_idx, axis, cut, nl) };
        return;
    }
    let _ = simd;
    let [d0, d1, d2] = dst;
    let (mut l, mut r) = (0, nl);
    for i in 0..n {
        // Branch-free: the write position is selected, not the code path.
        let left = src[axis][i] < cut;
        let at = if left { l } else { r };
        d0[at] = src[0][i];
        d1[at] = src[1][i];
        d2[at] = src[2][i];
        dst_idx[at] = src_idx[i];
        l += left as usize;
        r += !left as usize;
    }
    assert_eq!(
        l, nl,
        "partition: nl is not the number of particles left of the cut"
    );
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f,avx512vl,popcnt")]
fn side_bounds_avx512(x: [&[f64]; 3], axis: usize, cut: f64) -> Sides {
    use std::arch::x86_64::*;
    let n = x[0].len();
    let cutv = _mm512_set1_pd(cut);
    let inf = _mm512_set1_pd(f64::INFINITY);
    let ninf = _mm512_set1_pd(f64::NEG_INFINITY);
    let (mut llo, mut lhi, mut rlo, mut rhi) = ([inf; 3], [ninf; 3], [inf; 3], [ninf; 3]);
    let (mut nl, mut in_order) = (0usize, true);
    let mut i = 0;
    while i < n {
        let valid: __mmask8 = if n - i >= 8 {
            0xff
        } else {
            (1u8 << (n - i)) - 1
        };
        // SAFETY: the loads are masked to lanes i..min(i + 8, n), within the columns.
        let v = unsafe {
            [
                _mm512_maskz_loadu_pd(valid, x[0].as_ptr().add(i)),
                _mm512_maskz_loadu_pd(valid, x[1].as_ptr().add(i)),
                _mm512_maskz_loadu_pd(valid, x[2].as_ptr().add(i)),
            ]
        };
        let left = _mm512_mask_cmp_pd_mask::<_CMP_LT_OQ>(valid, v[axis], cutv);
        let right = valid & !left;
        for k in 0..3 {
            // min(v, acc) keeps acc where v is NaN, as `grow` does.
            llo[k] = _mm512_mask_min_pd(llo[k], left, v[k], llo[k]);
            lhi[k] = _mm512_mask_max_pd(lhi[k], left, v[k], lhi[k]);
            rlo[k] = _mm512_mask_min_pd(rlo[k], right, v[k], rlo[k]);
            rhi[k] = _mm512_mask_max_pd(rhi[k], right, v[k], rhi[k]);
        }
        let cl = left.count_ones() as usize;
        // In order so far if all left particles up to here are the first nl + cl: this
        // block's left lanes are its first cl, and no right particle came before.
        in_order &= left as u32 == (1u32 << cl) - 1 && (nl == i || left == 0);
        nl += cl;
        i += 8;
    }
    let lo = |a: [__m512d; 3]| a.map(|v| _mm512_reduce_min_pd(v));
    let hi = |a: [__m512d; 3]| a.map(|v| _mm512_reduce_max_pd(v));
    Sides {
        nl,
        in_order,
        left: positive_zeros((lo(llo), hi(lhi))),
        right: positive_zeros((lo(rlo), hi(rhi))),
    }
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f,avx512vl,popcnt")]
fn partition_avx512(
    src: [&[f64]; 3],
    src_idx: &[u32],
    dst: [&mut [f64]; 3],
    dst_idx: &mut [u32],
    axis: usize,
    cut: f64,
    nl: usize,
) {
    use std::arch::x86_64::*;
    let n = src_idx.len();
    let cutv = _mm512_set1_pd(cut);
    let dp = dst.map(|c| c.as_mut_ptr());
    let ip = dst_idx.as_mut_ptr() as *mut i32;
    let (mut l, mut r) = (0usize, nl);
    let mut i = 0;
    while i < n {
        let valid: __mmask8 = if n - i >= 8 {
            0xff
        } else {
            (1u8 << (n - i)) - 1
        };
        // SAFETY: loads are masked to lanes i..min(i + 8, n) of the sources; the stores
        // write `left.count_ones()` lanes from l and `right.count_ones()` from r, and the
        // asserts below check l <= nl and r <= n after each block, so every store lies
        // within the destinations whenever nl is the true count (checked at the end).
        unsafe {
            let v = [
                _mm512_maskz_loadu_pd(valid, src[0].as_ptr().add(i)),
                _mm512_maskz_loadu_pd(valid, src[1].as_ptr().add(i)),
                _mm512_maskz_loadu_pd(valid, src[2].as_ptr().add(i)),
            ];
            let iv = _mm256_maskz_loadu_epi32(valid, src_idx.as_ptr().add(i) as *const i32);
            let left = _mm512_mask_cmp_pd_mask::<_CMP_LT_OQ>(valid, v[axis], cutv);
            let right = valid & !left;
            let (cl, cr) = (left.count_ones() as usize, right.count_ones() as usize);
            assert!(
                l + cl <= nl && r + cr <= n,
                "partition: nl is not the left count"
            );
            let (ml, mr) = (((1u16 << cl) - 1) as u8, ((1u16 << cr) - 1) as u8);
            for (p, v) in dp.into_iter().zip(v) {
                _mm512_mask_storeu_pd(p.add(l), ml, _mm512_maskz_compress_pd(left, v));
                _mm512_mask_storeu_pd(p.add(r), mr, _mm512_maskz_compress_pd(right, v));
            }
            _mm256_mask_storeu_epi32(ip.add(l), ml, _mm256_maskz_compress_epi32(left, iv));
            _mm256_mask_storeu_epi32(ip.add(r), mr, _mm256_maskz_compress_epi32(right, iv));
            l += cl;
            r += cr;
        }
        i += 8;
    }
    assert_eq!(
        l, nl,
        "partition: nl is not the number of particles left of the cut"
    );
}
