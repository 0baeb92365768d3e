//! The two passes of a midpoint bisection over a node's particles held by coordinate
//! (columns): [`side_bounds`] counts the particles left of the cut, takes both sides' tight
//! bounds and says whether they are already in order; [`misplaced`] lists the particles on
//! the wrong side of the split position, which the caller swaps pairwise. Each has a
//! portable loop and an AVX-512 one (a compare gives the side mask of 8 particles; masked
//! min/max grow the bounds; compress writes the positions), and both give the same bits:
//! the lists are in increasing order on both paths, and min/max are exact (the bounds'
//! zeros are made +0 so that their sign does not depend on the order the lanes were reduced
//! in).
//!
//! With [`crate::arch`], `gravity/simd.rs` and `hydro/simd.rs`, a module allowed
//! `unsafe`: calling the `#[target_feature]` functions after detecting the features, and
//! vector loads and stores, masked to the slices' bounds.
#![allow(unsafe_code)]

use super::bounds::{grow, Bounds, EMPTY};

/// Whether the AVX-512 loops run ([`crate::arch::avx512`]; they use the F and VL subsets).
pub(super) fn avx512() -> bool {
    crate::arch::avx512()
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
    let (mut l, mut r) = (EMPTY, EMPTY);
    let (mut nl, mut in_order) = (0, true);
    for i in 0..n {
        let p = [x[0][i], x[1][i], x[2][i]];
        if p[axis] < cut {
            grow(&mut l, p);
            in_order &= nl == i;
            nl += 1;
        } else {
            grow(&mut r, p);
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

/// The misplaced particles of a split with `nl` particles left of the cut (`x < cut` for
/// the split axis' coordinates `x`): writes the positions in `0..nl` of those that go right
/// to `out[..k]` and the positions in `nl..` of those that go left to `out[nl..nl + k]`,
/// both in increasing order, and returns k (the two counts are equal when nl is the left
/// count, which is asserted). Swapping `out[t]` with `out[nl + t]` then partitions.
pub(super) fn misplaced(x: &[f64], cut: f64, nl: usize, out: &mut [u32], simd: bool) -> usize {
    let n = x.len();
    assert!(out.len() == n && nl <= n);
    let (k, k2) = {
        #[cfg(target_arch = "x86_64")]
        if simd {
            // SAFETY: `simd` is true only where `avx512()` is (AVX-512F and VL).
            unsafe { misplaced_avx512(x, cut, nl, out) }
        } else {
            misplaced_portable(x, cut, nl, out)
        }
        #[cfg(not(target_arch = "x86_64"))]
        {
            let _ = simd;
            misplaced_portable(x, cut, nl, out)
        }
    };
    assert_eq!(
        k, k2,
        "misplaced: nl is not the number of particles left of the cut"
    );
    k
}

/// Branch-free: every position is written, and the count advances past the selected ones.
fn misplaced_portable(x: &[f64], cut: f64, nl: usize, out: &mut [u32]) -> (usize, usize) {
    let (mut k, mut k2) = (0, nl);
    for (i, &v) in x[..nl].iter().enumerate() {
        out[k] = i as u32;
        k += !(v < cut) as usize;
    }
    for (i, &v) in x.iter().enumerate().skip(nl) {
        // k2 <= i < n: it advances at most once per position.
        out[k2] = i as u32;
        k2 += (v < cut) as usize;
    }
    (k, k2 - nl)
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
fn misplaced_avx512(x: &[f64], cut: f64, nl: usize, out: &mut [u32]) -> (usize, usize) {
    use std::arch::x86_64::*;
    let n = x.len();
    let cutv = _mm512_set1_pd(cut);
    let op = out.as_mut_ptr() as *mut i32;
    let lane = _mm256_setr_epi32(0, 1, 2, 3, 4, 5, 6, 7);
    // Positions from..to whose side (`x < cut`) is `left`, written from out[at] on.
    let scan = |from: usize, to: usize, left: bool, at: usize| {
        let mut k = at;
        let mut i = from;
        while i < to {
            let valid: __mmask8 = if to - i >= 8 {
                0xff
            } else {
                (1u8 << (to - i)) - 1
            };
            // SAFETY: the load is masked to i..to, within x; the store writes the
            // `m.count_ones()` selected lanes from k on, and at most to - from positions
            // are selected from `at` on, where out has room for them (at + (to - from) is
            // nl or n).
            unsafe {
                let v = _mm512_maskz_loadu_pd(valid, x.as_ptr().add(i));
                let lt = _mm512_mask_cmp_pd_mask::<_CMP_LT_OQ>(valid, v, cutv);
                let m = if left { lt } else { valid & !lt };
                let c = m.count_ones() as usize;
                let pos = _mm256_add_epi32(_mm256_set1_epi32(i as i32), lane);
                _mm256_mask_storeu_epi32(
                    op.add(k),
                    ((1u16 << c) - 1) as u8,
                    _mm256_maskz_compress_epi32(m, pos),
                );
                k += c;
            }
            i += 8;
        }
        k - at
    };
    let k = scan(0, nl, false, 0);
    let k2 = scan(nl, n, true, nl);
    (k, k2)
}
