//! Moving data between rows and lanes: 8x8 register transposes for the FMM's coefficient
//! rows ([`rows_to_lanes`], [`add_lanes_to_rows`], [`store_lanes_to_rows`]) and the SPH
//! passes' 64-byte particle records ([`load_records`], [`load_pairs`]). Every path moves
//! the same values (and adds them in the same order) as the scalar loops.

use super::{Avx512, Isa, Lane8, BATCH};

/// Eight f64 fields of a particle in one 64-byte record (one cache line), so that a block
/// of 8 particles is loaded by 8 vector loads and an 8x8 register transpose
/// ([`load_records`]) rather than by one gather per field.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
#[repr(C, align(64))]
pub(crate) struct Record(pub(crate) [f64; 8]);

/// The records `rec[idx[l]]` of 8 particles, by field: `out[f][l] = rec[idx[l]].0[f]`.
/// With `wide` (got once per loop in the AVX-512 build of a [`super::dispatch!`] function,
/// into which this inlines), eight 64-byte loads and an 8x8 register transpose.
#[inline(always)]
pub(crate) fn load_records(
    rec: &[Record],
    idx: &[usize; 8],
    wide: Option<Avx512>,
) -> [[f64; 8]; 8] {
    assert!(idx.iter().all(|&i| i < rec.len()));
    #[cfg(target_arch = "x86_64")]
    if wide.is_some() {
        // SAFETY: the indices are in bounds (asserted); the CPU has AVX-512 (`wide`).
        return unsafe { records_avx512(rec, idx) };
    }
    let _ = wide;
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

/// As [`load_records`] for two-field records: `out[f][l] = v[idx[l]][f]`.
#[inline(always)]
pub(crate) fn load_pairs(v: &[[f64; 2]], idx: &[usize; 8], wide: Option<Avx512>) -> [[f64; 8]; 2] {
    assert!(idx.iter().all(|&i| i < v.len()));
    #[cfg(target_arch = "x86_64")]
    if wide.is_some() {
        // SAFETY: as in load_records.
        return unsafe { pairs_avx512(v, idx) };
    }
    let _ = wide;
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

/// Gathers `BATCH` coefficient rows into lanes for the batched kernels:
/// `out[n][l] = src[at[l] + n]` for `n < out.len()`. Every `at[l] + out.len()` must lie
/// within `src` (checked). On AVX-512, eight rows at a time by an 8x8 register transpose
/// instead of 64 scalar loads and stores; the values moved are the same on every path.
pub(crate) fn rows_to_lanes(isa: Isa, src: &[f64], at: &[usize; BATCH], out: &mut [Lane8]) {
    let nc = out.len();
    assert!(at.iter().all(|&a| a + nc <= src.len()), "row out of bounds");
    let mut n0 = 0;
    #[cfg(target_arch = "x86_64")]
    if isa == Isa::Avx512 {
        // SAFETY: the CPU has AVX-512F (`isa`); every load reads src[at[l] + n0..+8] with
        // n0 + 8 <= nc, within src by the assertion, and every store writes out[n0..n0 + 8].
        unsafe { rows_to_lanes_avx512(src, at, out) };
        n0 = nc / 8 * 8;
    }
    let _ = isa;
    for (n, o) in out.iter_mut().enumerate().skip(n0) {
        for l in 0..BATCH {
            o[l] = src[at[l] + n];
        }
    }
}

/// Adds the first `len` lanes back to their rows: `dst[at[l] + n] += lanes[n][l]`, lane by
/// lane in increasing `l` for each coefficient, so that rows repeated in `at` receive their
/// terms in the same order (the same sums, bit for bit) on every path.
pub(crate) fn add_lanes_to_rows(
    isa: Isa,
    lanes: &[Lane8],
    at: &[usize; BATCH],
    len: usize,
    dst: &mut [f64],
) {
    lanes_to_rows::<true>(isa, lanes, at, len, dst);
}

/// Stores the first `len` lanes as rows: `dst[at[l] + n] = lanes[n][l]` (the transpose of
/// [`add_lanes_to_rows`] without the add), the same values on every path.
pub(crate) fn store_lanes_to_rows(
    isa: Isa,
    lanes: &[Lane8],
    at: &[usize; BATCH],
    len: usize,
    dst: &mut [f64],
) {
    lanes_to_rows::<false>(isa, lanes, at, len, dst);
}

/// [`add_lanes_to_rows`] (`ADD`) or [`store_lanes_to_rows`].
fn lanes_to_rows<const ADD: bool>(
    isa: Isa,
    lanes: &[Lane8],
    at: &[usize; BATCH],
    len: usize,
    dst: &mut [f64],
) {
    let nc = lanes.len();
    let len = len.min(BATCH);
    assert!(
        at[..len].iter().all(|&a| a + nc <= dst.len()),
        "row out of bounds"
    );
    let mut n0 = 0;
    #[cfg(target_arch = "x86_64")]
    if isa == Isa::Avx512 {
        // SAFETY: AVX-512F as above; every access is dst[at[l] + n0..+8] for l < len with
        // n0 + 8 <= nc, within dst by the assertion.
        unsafe { lanes_to_rows_avx512::<ADD>(lanes, at, len, dst) };
        n0 = nc / 8 * 8;
    }
    let _ = isa;
    for l in 0..len {
        for (n, v) in lanes.iter().enumerate().skip(n0) {
            let d = &mut dst[at[l] + n];
            *d = if ADD { *d + v[l] } else { v[l] };
        }
    }
}

/// Transposes eight rows of eight f64 (`r[i][j]` to `[j][i]`): unpacks within 128-bit lanes,
/// then two rounds of 128-bit lane shuffles, 24 shuffles in all.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f")]
#[inline]
pub(crate) unsafe fn transpose8(
    r: [std::arch::x86_64::__m512d; 8],
) -> [std::arch::x86_64::__m512d; 8] {
    use std::arch::x86_64::*;
    let t = [
        _mm512_unpacklo_pd(r[0], r[1]),
        _mm512_unpackhi_pd(r[0], r[1]),
        _mm512_unpacklo_pd(r[2], r[3]),
        _mm512_unpackhi_pd(r[2], r[3]),
        _mm512_unpacklo_pd(r[4], r[5]),
        _mm512_unpackhi_pd(r[4], r[5]),
        _mm512_unpacklo_pd(r[6], r[7]),
        _mm512_unpackhi_pd(r[6], r[7]),
    ];
    // u[0]: columns 0 and 4 of rows 0-3 (as pairs), u[1]: 2 and 6, u[2]: 1 and 5, u[3]: 3
    // and 7; u[4..8] the same for rows 4-7.
    let u = [
        _mm512_shuffle_f64x2::<0x88>(t[0], t[2]),
        _mm512_shuffle_f64x2::<0xDD>(t[0], t[2]),
        _mm512_shuffle_f64x2::<0x88>(t[1], t[3]),
        _mm512_shuffle_f64x2::<0xDD>(t[1], t[3]),
        _mm512_shuffle_f64x2::<0x88>(t[4], t[6]),
        _mm512_shuffle_f64x2::<0xDD>(t[4], t[6]),
        _mm512_shuffle_f64x2::<0x88>(t[5], t[7]),
        _mm512_shuffle_f64x2::<0xDD>(t[5], t[7]),
    ];
    [
        _mm512_shuffle_f64x2::<0x88>(u[0], u[4]),
        _mm512_shuffle_f64x2::<0x88>(u[2], u[6]),
        _mm512_shuffle_f64x2::<0x88>(u[1], u[5]),
        _mm512_shuffle_f64x2::<0x88>(u[3], u[7]),
        _mm512_shuffle_f64x2::<0xDD>(u[0], u[4]),
        _mm512_shuffle_f64x2::<0xDD>(u[2], u[6]),
        _mm512_shuffle_f64x2::<0xDD>(u[1], u[5]),
        _mm512_shuffle_f64x2::<0xDD>(u[3], u[7]),
    ]
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f")]
unsafe fn rows_to_lanes_avx512(src: &[f64], at: &[usize; BATCH], out: &mut [Lane8]) {
    use std::arch::x86_64::*;
    let p = src.as_ptr();
    let mut n0 = 0;
    while n0 + 8 <= out.len() {
        let rows = std::array::from_fn(|l| _mm512_loadu_pd(p.add(at[l] + n0)));
        let cols = transpose8(rows);
        for (j, c) in cols.into_iter().enumerate() {
            _mm512_storeu_pd(out[n0 + j].as_mut_ptr(), c);
        }
        n0 += 8;
    }
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f")]
unsafe fn lanes_to_rows_avx512<const ADD: bool>(
    lanes: &[Lane8],
    at: &[usize; BATCH],
    len: usize,
    dst: &mut [f64],
) {
    use std::arch::x86_64::*;
    let p = dst.as_mut_ptr();
    let mut n0 = 0;
    while n0 + 8 <= lanes.len() {
        let rows = std::array::from_fn(|j| _mm512_loadu_pd(lanes[n0 + j].as_ptr()));
        let cols = transpose8(rows);
        for (l, c) in cols.into_iter().enumerate().take(len) {
            let d = p.add(at[l] + n0);
            let v = if ADD {
                _mm512_add_pd(_mm512_loadu_pd(d), c)
            } else {
                c
            };
            _mm512_storeu_pd(d, v);
        }
        n0 += 8;
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::arch::available_isas;

    /// The lane transposes move exactly the values the scalar loops move, repeated rows
    /// adding (or stored) in lane order, for a coefficient count with a remainder (49 = 6 x 8 + 1) and
    /// a partial batch: compared bit for bit (a wrong shuffle moves a whole value).
    #[test]
    fn lane_transposes_match_the_scalar_loops() {
        let mut rng = crate::ics::random::SplitMix64::new(11);
        let nc = 49;
        let src: Vec<f64> = (0..21 * nc).map(|_| rng.next_f64() - 0.5).collect();
        let at = [3, 0, 7, 7, 19, 2, 11, 5].map(|i: usize| i * nc + (i % 3));
        let lanes: Vec<Lane8> = (0..nc)
            .map(|_| std::array::from_fn(|_| rng.next_f64()))
            .collect();
        let mut want_rows = vec![[0.0; BATCH]; nc];
        let mut want_dst = src.clone();
        for n in 0..nc {
            for l in 0..BATCH {
                want_rows[n][l] = src[at[l] + n];
            }
        }
        for l in 0..6 {
            for n in 0..nc {
                want_dst[at[l] + n] += lanes[n][l];
            }
        }
        for isa in available_isas() {
            let mut rows = vec![[0.0; BATCH]; nc];
            rows_to_lanes(isa, &src, &at, &mut rows);
            assert!(
                rows.iter()
                    .flatten()
                    .zip(want_rows.iter().flatten())
                    .all(|(a, b)| a.to_bits() == b.to_bits()),
                "{isa:?}"
            );
            let mut dst = src.clone();
            add_lanes_to_rows(isa, &lanes, &at, 6, &mut dst);
            assert!(
                dst.iter()
                    .zip(&want_dst)
                    .all(|(a, b)| a.to_bits() == b.to_bits()),
                "{isa:?}"
            );
            // Stores: rows repeated in `at` keep the last lane's values on every path.
            let mut want_store = src.clone();
            for l in 0..6 {
                for n in 0..nc {
                    want_store[at[l] + n] = lanes[n][l];
                }
            }
            let mut dst = src.clone();
            store_lanes_to_rows(isa, &lanes, &at, 6, &mut dst);
            assert!(
                dst.iter()
                    .zip(&want_store)
                    .all(|(a, b)| a.to_bits() == b.to_bits()),
                "{isa:?} store"
            );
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
        let r = load_records(&rec, &idx, Avx512::get());
        let q = load_pairs(&pairs, &idx, Avx512::get());
        for (l, &i) in idx.iter().enumerate() {
            for f in 0..8 {
                assert_eq!(r[f][l], rec[i].0[f]);
            }
            assert_eq!([q[0][l], q[1][l]], pairs[i]);
        }
        assert_eq!(r, load_records(&rec, &idx, None));
        assert_eq!(q, load_pairs(&pairs, &idx, None));
    }
}
