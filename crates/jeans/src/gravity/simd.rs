//! The FMM's vector kernels, the instruction set chosen once at run time ([`crate::arch::isa`]):
//! - the Newtonian leaf-pair kernel: AVX-512 (8 lanes, `1/sqrt` from `vrsqrt14pd` refined by
//!   two Newton steps), AVX2 + FMA (4 lanes, the f32 `rsqrtps` refined by three), else
//!   portable code the compiler vectorises for the baseline; on AVX-512 two source
//!   particles per pass over the target leaf ([`p2p_rows2`]);
//! - the mixed-precision leaf-pair kernels (`Precision::Mixed`: [`p2p_rows2_mixed`],
//!   [`p2p_row_near_mixed`]): f32 in 16 AVX-512 lanes, `1/sqrt` from `vrsqrt14ps` and one
//!   Newton step, or portable code;
//! - the batched M2L, M2P and L2P (`m2l_batch`, `m2p_batch`, `l2p_batch`, and the
//!   one-sided `m2l_batch_a`, `m2l_batch_b`, `m2p_only_batch`, `p2l_batch` for
//!   interactions with targets on one side; AVX-512 only): eight cell pairs or particles per
//!   call, one per lane ([`crate::arch::F8`]), from the lane-generic code that `build.rs`
//!   generates into [`super::multipole`]; the caller moves the coefficient rows into and
//!   out of the lanes with the transposes of [`crate::arch`].
//!
//! The result differs between the paths by rounding only (a few ulp); on one machine it is
//! the same for every run and thread count.
//!
//! With [`crate::arch`], `hydro/simd.rs` and `tree/simd.rs`, the only modules allowed
//! `unsafe`: calling a `#[target_feature]` function after detecting the feature, and
//! unaligned vector loads and stores within the slices' bounds.
#![allow(unsafe_code)]

#[cfg(test)]
use crate::arch::available_isas;
use crate::arch::{dispatch, Isa, Lane8, Lanes, F8};

/// Target-side buffers of one leaf, padded to a multiple of [`PAD`] (or of [`pad_for`] the
/// instruction set) with zero-mass copies of its first particle (finite `r`, no
/// contribution).
pub(super) struct LeafBuf<'a> {
    pub x: &'a [f64],
    pub y: &'a [f64],
    pub z: &'a [f64],
    pub gm: &'a [f64],
    pub ax: &'a mut [f64],
    pub ay: &'a mut [f64],
    pub az: &'a mut [f64],
    pub pot: &'a mut [f64],
}

/// Every path pads to this many lanes.
pub(super) const PAD: usize = 8;

/// The multiple of lanes a target buffer needs on `isa`: [`PAD`] on AVX-512, 4 for the
/// four-lane AVX2 and portable kernels (which take [`PAD`] too; the smaller multiple saves
/// half the work for a buffer of one to four targets, whose lanes are independent).
pub(super) fn pad_for(isa: Isa) -> usize {
    if isa == Isa::Avx512 {
        PAD
    } else {
        4
    }
}

/// Adds to `b`'s accumulators the acceleration and potential due to particle
/// `(xi, yi, zi)` of `G m_i = gmi`, and returns those due to `b` at the particle,
/// `[a_x, a_y, a_z, phi]`. `b.x.len()` is a multiple of [`pad_for`]`(isa)`.
#[inline]
pub(super) fn p2p_row(isa: Isa, xi: f64, yi: f64, zi: f64, gmi: f64, b: &mut LeafBuf) -> [f64; 4] {
    debug_assert_eq!(b.x.len() % pad_for(isa), 0);
    match isa {
        #[cfg(target_arch = "x86_64")]
        // SAFETY: `isa()` returned Avx512 only where the CPU has AVX-512F.
        Isa::Avx512 => unsafe { row_avx512::<true, true>(xi, yi, zi, gmi, b) },
        #[cfg(target_arch = "x86_64")]
        // SAFETY: `isa()` returned Avx2 only where the CPU has AVX2 and FMA.
        Isa::Avx2 => unsafe { row_avx2::<true, true>(xi, yi, zi, gmi, b) },
        _ => row_portable::<true, true>(xi, yi, zi, gmi, b),
    }
}

/// [`p2p_row`] keeping the row's sums (`ROW`; else they are returned as zero) and `b`'s
/// accumulators (`SINK`; else left as they are), for a side without targets: the side kept
/// takes the same operations as in [`p2p_row`], so the same bits.
#[inline]
pub(super) fn p2p_row_sides<const ROW: bool, const SINK: bool>(
    isa: Isa,
    x: [f64; 4],
    b: &mut LeafBuf,
) -> [f64; 4] {
    debug_assert_eq!(b.x.len() % pad_for(isa), 0);
    let [xi, yi, zi, gmi] = x;
    match isa {
        #[cfg(target_arch = "x86_64")]
        // SAFETY: `isa()` returned Avx512 only where the CPU has AVX-512F.
        Isa::Avx512 => unsafe { row_avx512::<ROW, SINK>(xi, yi, zi, gmi, b) },
        #[cfg(target_arch = "x86_64")]
        // SAFETY: `isa()` returned Avx2 only where the CPU has AVX2 and FMA.
        Isa::Avx2 => unsafe { row_avx2::<ROW, SINK>(xi, yi, zi, gmi, b) },
        _ => row_portable::<ROW, SINK>(xi, yi, zi, gmi, b),
    }
}

/// Four lanes in fixed-size arrays, which the compiler turns into SSE2 (or other) vectors.
/// `ROW`, `SINK`: whether the row's sums and `b`'s accumulators are kept (the other
/// kernels alike).
fn row_portable<const ROW: bool, const SINK: bool>(
    xi: f64,
    yi: f64,
    zi: f64,
    gmi: f64,
    b: &mut LeafBuf,
) -> [f64; 4] {
    const L: usize = 4;
    let mut ax = [0.0; L];
    let mut ay = [0.0; L];
    let mut az = [0.0; L];
    let mut pot = [0.0; L];
    for c in (0..b.x.len()).step_by(L) {
        for l in 0..L {
            let j = c + l;
            let (dx, dy, dz) = (xi - b.x[j], yi - b.y[j], zi - b.z[j]);
            let r2 = dx * dx + dy * dy + dz * dz;
            let rinv = 1.0 / r2.sqrt();
            let f = rinv * rinv * rinv;
            let (fx, fy, fz) = (f * dx, f * dy, f * dz);
            if ROW {
                ax[l] -= b.gm[j] * fx;
                ay[l] -= b.gm[j] * fy;
                az[l] -= b.gm[j] * fz;
                pot[l] -= b.gm[j] * rinv;
            }
            if SINK {
                b.ax[j] += gmi * fx;
                b.ay[j] += gmi * fy;
                b.az[j] += gmi * fz;
                b.pot[j] -= gmi * rinv;
            }
        }
    }
    if !ROW {
        return [0.0; 4];
    }
    let sum = |v: [f64; L]| v.iter().sum::<f64>();
    [sum(ax), sum(ay), sum(az), sum(pot)]
}

/// AVX2 has no f64 reciprocal square root: take the f32 one (12 bits) and refine it by
/// three Newton steps (24, 48, then ~1 ulp). r^2 outside [1e-30, 1e30] (beyond f32's range
/// or near it) takes the exact division instead, for the whole group of four.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
unsafe fn row_avx2<const ROW: bool, const SINK: bool>(
    xi: f64,
    yi: f64,
    zi: f64,
    gmi: f64,
    b: &mut LeafBuf,
) -> [f64; 4] {
    use std::arch::x86_64::*;
    let n = b.x.len();
    let (vx, vy, vz, vg) = (
        _mm256_set1_pd(xi),
        _mm256_set1_pd(yi),
        _mm256_set1_pd(zi),
        _mm256_set1_pd(gmi),
    );
    let (half, three_halves, one) = (
        _mm256_set1_pd(0.5),
        _mm256_set1_pd(1.5),
        _mm256_set1_pd(1.0),
    );
    let (lo, hi) = (_mm256_set1_pd(1e-30), _mm256_set1_pd(1e30));
    let mut ax = _mm256_setzero_pd();
    let mut ay = _mm256_setzero_pd();
    let mut az = _mm256_setzero_pd();
    let mut pot = _mm256_setzero_pd();
    let mut c = 0;
    while c < n {
        // SAFETY: c + 4 <= n for every slice (all have the padded length n, a multiple of 4).
        let (bx, by, bz, bg) = (
            _mm256_loadu_pd(b.x.as_ptr().add(c)),
            _mm256_loadu_pd(b.y.as_ptr().add(c)),
            _mm256_loadu_pd(b.z.as_ptr().add(c)),
            _mm256_loadu_pd(b.gm.as_ptr().add(c)),
        );
        let (dx, dy, dz) = (
            _mm256_sub_pd(vx, bx),
            _mm256_sub_pd(vy, by),
            _mm256_sub_pd(vz, bz),
        );
        let r2 = _mm256_fmadd_pd(dx, dx, _mm256_fmadd_pd(dy, dy, _mm256_mul_pd(dz, dz)));
        let out_of_range = _mm256_movemask_pd(_mm256_or_pd(
            _mm256_cmp_pd::<_CMP_LT_OQ>(r2, lo),
            _mm256_cmp_pd::<_CMP_GT_OQ>(r2, hi),
        ));
        let y = if out_of_range == 0 {
            let hr2 = _mm256_mul_pd(half, r2);
            let mut y = _mm256_cvtps_pd(_mm_rsqrt_ps(_mm256_cvtpd_ps(r2)));
            for _ in 0..3 {
                y = _mm256_mul_pd(y, _mm256_fnmadd_pd(hr2, _mm256_mul_pd(y, y), three_halves));
            }
            y
        } else {
            _mm256_div_pd(one, _mm256_sqrt_pd(r2))
        };
        let f = _mm256_mul_pd(_mm256_mul_pd(y, y), y);
        let (fx, fy, fz) = (
            _mm256_mul_pd(f, dx),
            _mm256_mul_pd(f, dy),
            _mm256_mul_pd(f, dz),
        );
        if ROW {
            ax = _mm256_fnmadd_pd(bg, fx, ax);
            ay = _mm256_fnmadd_pd(bg, fy, ay);
            az = _mm256_fnmadd_pd(bg, fz, az);
            pot = _mm256_fnmadd_pd(bg, y, pot);
        }
        if SINK {
            let (pax, pay, paz, pp) = (
                b.ax.as_mut_ptr().add(c),
                b.ay.as_mut_ptr().add(c),
                b.az.as_mut_ptr().add(c),
                b.pot.as_mut_ptr().add(c),
            );
            _mm256_storeu_pd(pax, _mm256_fmadd_pd(vg, fx, _mm256_loadu_pd(pax)));
            _mm256_storeu_pd(pay, _mm256_fmadd_pd(vg, fy, _mm256_loadu_pd(pay)));
            _mm256_storeu_pd(paz, _mm256_fmadd_pd(vg, fz, _mm256_loadu_pd(paz)));
            _mm256_storeu_pd(pp, _mm256_fnmadd_pd(vg, y, _mm256_loadu_pd(pp)));
        }
        c += 4;
    }
    if !ROW {
        return [0.0; 4];
    }
    let sum = |v: __m256d| {
        let mut a = [0.0; 4];
        _mm256_storeu_pd(a.as_mut_ptr(), v);
        (a[0] + a[1]) + (a[2] + a[3])
    };
    [sum(ax), sum(ay), sum(az), sum(pot)]
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f")]
unsafe fn row_avx512<const ROW: bool, const SINK: bool>(
    xi: f64,
    yi: f64,
    zi: f64,
    gmi: f64,
    b: &mut LeafBuf,
) -> [f64; 4] {
    rows_avx512::<1, ROW, SINK>([[xi, yi, zi, gmi]], b)[0]
}

/// Defines `$name::<R, ROW, SINK>(xs, b)`: `R` particles `[x, y, z, G m]` against `b` in
/// one pass on AVX-512, in f64 ([`LeafBuf`], 8 lanes) or f32 ([`LeafBuf32`], 16 lanes), the
/// one loop of both: `b`'s coordinates are loaded and its accumulators read and written
/// once per `R` rows. Each accumulator takes the rows' terms in row order, so the result
/// equals `R` calls of the one-row kernel bit for bit, and `ROW`, `SINK` (whether the
/// rows' sums and `b`'s accumulators are kept) leave the kept side's operations as they are.
/// `$inv_r(r2)` gives `(1/r, 1/r^3)` up to constant factors; `fold` takes `G m / r^3`
/// first (one multiplication fewer per pair and side; f64 keeps its bits without it);
/// `$reduce` sums each row's lanes.
macro_rules! rows_avx512 {
    ($name:ident: $buf:ident, $t:ty, $lanes:literal, fold $fold:literal,
     $set1:ident, $zero:ident, $load:ident, $store:ident, $sub:ident, $mul:ident,
     $fmadd:ident, $fnmadd:ident, $inv_r:ident, $reduce:ident) => {
        #[cfg(target_arch = "x86_64")]
        #[target_feature(enable = "avx512f")]
        #[inline]
        unsafe fn $name<const R: usize, const ROW: bool, const SINK: bool>(
            xs: [[$t; 4]; R],
            b: &mut $buf,
        ) -> [[$t; 4]; R] {
            use std::arch::x86_64::*;
            let n = b.x.len();
            // Loops, not `map` closures: a closure in a `#[target_feature]` function was
            // left out of line (perf).
            let mut v = [[$zero(); 4]; R];
            for r in 0..R {
                for c in 0..4 {
                    v[r][c] = $set1(xs[r][c]);
                }
            }
            let mut acc = [[$zero(); 4]; R];
            let mut c = 0;
            while c < n {
                // SAFETY: c + $lanes <= n for every slice (all have the padded length n).
                let (bx, by, bz, bg) = (
                    $load(b.x.as_ptr().add(c)),
                    $load(b.y.as_ptr().add(c)),
                    $load(b.z.as_ptr().add(c)),
                    $load(b.gm.as_ptr().add(c)),
                );
                let (pax, pay, paz, pp) = (
                    b.ax.as_mut_ptr().add(c),
                    b.ay.as_mut_ptr().add(c),
                    b.az.as_mut_ptr().add(c),
                    b.pot.as_mut_ptr().add(c),
                );
                let mut target = if SINK {
                    [$load(pax), $load(pay), $load(paz), $load(pp)]
                } else {
                    [$zero(); 4]
                };
                for r in 0..R {
                    let [vx, vy, vz, vg] = v[r];
                    let d = [$sub(vx, bx), $sub(vy, by), $sub(vz, bz)];
                    let r2 = $fmadd(d[0], d[0], $fmadd(d[1], d[1], $mul(d[2], d[2])));
                    let (y, f) = $inv_r(r2);
                    if $fold {
                        if ROW {
                            let (a, bf) = (&mut acc[r], $mul(bg, f));
                            for k in 0..3 {
                                a[k] = $fnmadd(bf, d[k], a[k]);
                            }
                            a[3] = $fnmadd(bg, y, a[3]);
                        }
                        if SINK {
                            let gf = $mul(vg, f);
                            for k in 0..3 {
                                target[k] = $fmadd(gf, d[k], target[k]);
                            }
                            target[3] = $fnmadd(vg, y, target[3]);
                        }
                    } else {
                        let fd = [$mul(f, d[0]), $mul(f, d[1]), $mul(f, d[2])];
                        if ROW {
                            let a = &mut acc[r];
                            for k in 0..3 {
                                a[k] = $fnmadd(bg, fd[k], a[k]);
                            }
                            a[3] = $fnmadd(bg, y, a[3]);
                        }
                        if SINK {
                            for k in 0..3 {
                                target[k] = $fmadd(vg, fd[k], target[k]);
                            }
                            target[3] = $fnmadd(vg, y, target[3]);
                        }
                    }
                }
                if SINK {
                    $store(pax, target[0]);
                    $store(pay, target[1]);
                    $store(paz, target[2]);
                    $store(pp, target[3]);
                }
                c += $lanes;
            }
            if !ROW {
                return [[0.0; 4]; R];
            }
            $reduce(acc)
        }
    };
}

rows_avx512!(rows_avx512: LeafBuf, f64, 8, fold false,
    _mm512_set1_pd, _mm512_setzero_pd, _mm512_loadu_pd, _mm512_storeu_pd, _mm512_sub_pd,
    _mm512_mul_pd, _mm512_fmadd_pd, _mm512_fnmadd_pd, inv_r_pd, reduce_rows_pd);

rows_avx512!(rows32_avx512: LeafBuf32, f32, 16, fold true,
    _mm512_set1_ps, _mm512_setzero_ps, _mm512_loadu_ps, _mm512_storeu_ps, _mm512_sub_ps,
    _mm512_mul_ps, _mm512_fmadd_ps, _mm512_fnmadd_ps, inv_r_ps, reduce_rows_ps);

/// `(1/r, 1/r^3)` in f64: the 14-bit estimate and two Newton steps `y (3/2 - r2/2 y^2)`, to
/// ~1 ulp.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f")]
#[inline]
unsafe fn inv_r_pd(
    r2: std::arch::x86_64::__m512d,
) -> (std::arch::x86_64::__m512d, std::arch::x86_64::__m512d) {
    use std::arch::x86_64::*;
    let (half, three_halves) = (_mm512_set1_pd(0.5), _mm512_set1_pd(1.5));
    let hr2 = _mm512_mul_pd(half, r2);
    let mut y = _mm512_rsqrt14_pd(r2);
    y = _mm512_mul_pd(y, _mm512_fnmadd_pd(hr2, _mm512_mul_pd(y, y), three_halves));
    y = _mm512_mul_pd(y, _mm512_fnmadd_pd(hr2, _mm512_mul_pd(y, y), three_halves));
    (y, _mm512_mul_pd(_mm512_mul_pd(y, y), y))
}

/// Each row's lane sums, register by register.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f")]
#[inline]
unsafe fn reduce_rows_pd<const R: usize>(
    acc: [[std::arch::x86_64::__m512d; 4]; R],
) -> [[f64; 4]; R] {
    use std::arch::x86_64::*;
    let mut out = [[0.0; 4]; R];
    for r in 0..R {
        for c in 0..4 {
            out[r][c] = _mm512_reduce_add_pd(acc[r][c]);
        }
    }
    out
}

/// Each row's lane sums, up to two rows' eight registers at once ([`reduce8_ps`]).
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f")]
#[inline]
unsafe fn reduce_rows_ps<const R: usize>(
    acc: [[std::arch::x86_64::__m512; 4]; R],
) -> [[f32; 4]; R] {
    use std::arch::x86_64::*;
    debug_assert!(R <= 2);
    let mut all = [_mm512_setzero_ps(); 8];
    for r in 0..R {
        all[4 * r..4 * r + 4].copy_from_slice(&acc[r]);
    }
    let s = reduce8_ps(all);
    let mut out = [[0.0; 4]; R];
    for r in 0..R {
        out[r].copy_from_slice(&s[4 * r..4 * r + 4]);
    }
    out
}

/// Two rows of [`p2p_row`] at once (`[x, y, z, G m]` each), equal to two calls bit for bit;
/// fused on AVX-512, where it halves the target buffer's loads and stores.
#[inline]
pub(super) fn p2p_rows2(isa: Isa, xs: [[f64; 4]; 2], b: &mut LeafBuf) -> [[f64; 4]; 2] {
    debug_assert_eq!(b.x.len() % pad_for(isa), 0);
    #[cfg(target_arch = "x86_64")]
    if isa == Isa::Avx512 {
        // SAFETY: `isa()` returned Avx512 only where the CPU has AVX-512F.
        return unsafe { rows_avx512::<2, true, true>(xs, b) };
    }
    xs.map(|[x, y, z, g]| p2p_row(isa, x, y, z, g, b))
}

/// [`p2p_rows2`] keeping the sides of [`p2p_row_sides`], each kept sum bit for bit as
/// there.
#[inline]
pub(super) fn p2p_rows2_sides<const ROW: bool, const SINK: bool>(
    isa: Isa,
    xs: [[f64; 4]; 2],
    b: &mut LeafBuf,
) -> [[f64; 4]; 2] {
    debug_assert_eq!(b.x.len() % pad_for(isa), 0);
    #[cfg(target_arch = "x86_64")]
    if isa == Isa::Avx512 {
        // SAFETY: `isa()` returned Avx512 only where the CPU has AVX-512F.
        return unsafe { rows_avx512::<2, ROW, SINK>(xs, b) };
    }
    xs.map(|x| p2p_row_sides::<ROW, SINK>(isa, x, b))
}

/// As [`p2p_row`] for a particle near (or inside) leaf `b`: only the pairs `j0 <= j < nb`
/// whose separation is at least both softening supports (`r^2 >= max(h2i, h2[j])`, and
/// `r > 0`) are done here, where the force is exactly Newtonian; the others are returned as
/// bit `j` of the mask for the caller's softened scalar kernel. `h2` holds `(3 eps_j)^2`,
/// padded like `b`; `nb <= 64`.
#[allow(clippy::too_many_arguments)]
#[inline]
pub(super) fn p2p_row_near(
    isa: Isa,
    xi: [f64; 4],
    h2i: f64,
    j0: usize,
    nb: usize,
    b: &mut LeafBuf,
    h2: &[f64],
) -> ([f64; 4], u64) {
    debug_assert!(nb <= 64 && b.x.len().is_multiple_of(pad_for(isa)) && h2.len() == b.x.len());
    if j0 >= nb {
        return ([0.0; 4], 0);
    }
    match isa {
        #[cfg(target_arch = "x86_64")]
        // SAFETY: `isa()` returned Avx512 only where the CPU has AVX-512F.
        Isa::Avx512 => unsafe { row_near_avx512(xi, h2i, j0, nb, b, h2) },
        _ => row_near_portable(xi, h2i, j0, nb, b, h2),
    }
}

/// [`p2p_row_near`] one pair at a time (the exact `1/sqrt`).
fn row_near_portable(
    xi: [f64; 4],
    h2i: f64,
    j0: usize,
    nb: usize,
    b: &mut LeafBuf,
    h2: &[f64],
) -> ([f64; 4], u64) {
    let [x, y, z, gmi] = xi;
    let mut out = [0.0; 4];
    let mut left = 0u64;
    for j in j0..nb {
        let (dx, dy, dz) = (x - b.x[j], y - b.y[j], z - b.z[j]);
        let r2 = dx * dx + dy * dy + dz * dz;
        if !(r2 >= h2i.max(h2[j]) && r2 > 0.0) {
            left |= 1 << j;
            continue;
        }
        let rinv = 1.0 / r2.sqrt();
        let f = rinv * rinv * rinv;
        let (fx, fy, fz) = (f * dx, f * dy, f * dz);
        out[0] -= b.gm[j] * fx;
        out[1] -= b.gm[j] * fy;
        out[2] -= b.gm[j] * fz;
        out[3] -= b.gm[j] * rinv;
        b.ax[j] += gmi * fx;
        b.ay[j] += gmi * fy;
        b.az[j] += gmi * fz;
        b.pot[j] -= gmi * rinv;
    }
    (out, left)
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f")]
unsafe fn row_near_avx512(
    xi: [f64; 4],
    h2i: f64,
    j0: usize,
    nb: usize,
    b: &mut LeafBuf,
    h2: &[f64],
) -> ([f64; 4], u64) {
    use std::arch::x86_64::*;
    let n = b.x.len();
    let (vx, vy, vz, vg) = (
        _mm512_set1_pd(xi[0]),
        _mm512_set1_pd(xi[1]),
        _mm512_set1_pd(xi[2]),
        _mm512_set1_pd(xi[3]),
    );
    let vh2 = _mm512_set1_pd(h2i);
    let (half, three_halves, zero) = (
        _mm512_set1_pd(0.5),
        _mm512_set1_pd(1.5),
        _mm512_setzero_pd(),
    );
    // Lanes j in [j0, nb) as a 64-bit mask over the whole buffer.
    let lanes = (if nb >= 64 { u64::MAX } else { (1u64 << nb) - 1 }) & !((1u64 << j0) - 1);
    let mut left = 0u64;
    let mut ax = _mm512_setzero_pd();
    let mut ay = _mm512_setzero_pd();
    let mut az = _mm512_setzero_pd();
    let mut pot = _mm512_setzero_pd();
    let mut c = j0 / 8 * 8;
    while c < n {
        let valid = (lanes >> c) as u8;
        if valid == 0 {
            break;
        }
        // SAFETY: c + 8 <= n for every slice (all have the padded length n).
        let (bx, by, bz, bg, bh2) = (
            _mm512_loadu_pd(b.x.as_ptr().add(c)),
            _mm512_loadu_pd(b.y.as_ptr().add(c)),
            _mm512_loadu_pd(b.z.as_ptr().add(c)),
            _mm512_loadu_pd(b.gm.as_ptr().add(c)),
            _mm512_loadu_pd(h2.as_ptr().add(c)),
        );
        let (dx, dy, dz) = (
            _mm512_sub_pd(vx, bx),
            _mm512_sub_pd(vy, by),
            _mm512_sub_pd(vz, bz),
        );
        let r2 = _mm512_fmadd_pd(dx, dx, _mm512_fmadd_pd(dy, dy, _mm512_mul_pd(dz, dz)));
        let newtonian = _mm512_cmp_pd_mask::<_CMP_GE_OQ>(r2, _mm512_max_pd(vh2, bh2))
            & _mm512_cmp_pd_mask::<_CMP_GT_OQ>(r2, zero);
        let act = valid & newtonian;
        left |= ((valid & !newtonian) as u64) << c;
        // 1/sqrt(r2) as in `row_avx512`; zero in the lanes not done here (an r2 of 0
        // would give inf).
        let hr2 = _mm512_mul_pd(half, r2);
        let mut y = _mm512_rsqrt14_pd(r2);
        y = _mm512_mul_pd(y, _mm512_fnmadd_pd(hr2, _mm512_mul_pd(y, y), three_halves));
        y = _mm512_mul_pd(y, _mm512_fnmadd_pd(hr2, _mm512_mul_pd(y, y), three_halves));
        let y = _mm512_maskz_mov_pd(act, y);
        let f = _mm512_mul_pd(_mm512_mul_pd(y, y), y);
        let (fx, fy, fz) = (
            _mm512_mul_pd(f, dx),
            _mm512_mul_pd(f, dy),
            _mm512_mul_pd(f, dz),
        );
        ax = _mm512_fnmadd_pd(bg, fx, ax);
        ay = _mm512_fnmadd_pd(bg, fy, ay);
        az = _mm512_fnmadd_pd(bg, fz, az);
        pot = _mm512_fnmadd_pd(bg, y, pot);
        let (pax, pay, paz, pp) = (
            b.ax.as_mut_ptr().add(c),
            b.ay.as_mut_ptr().add(c),
            b.az.as_mut_ptr().add(c),
            b.pot.as_mut_ptr().add(c),
        );
        _mm512_storeu_pd(pax, _mm512_fmadd_pd(vg, fx, _mm512_loadu_pd(pax)));
        _mm512_storeu_pd(pay, _mm512_fmadd_pd(vg, fy, _mm512_loadu_pd(pay)));
        _mm512_storeu_pd(paz, _mm512_fmadd_pd(vg, fz, _mm512_loadu_pd(paz)));
        _mm512_storeu_pd(pp, _mm512_fnmadd_pd(vg, y, _mm512_loadu_pd(pp)));
        c += 8;
    }
    (
        [
            _mm512_reduce_add_pd(ax),
            _mm512_reduce_add_pd(ay),
            _mm512_reduce_add_pd(az),
            _mm512_reduce_add_pd(pot),
        ],
        left,
    )
}

/// Target-side buffers of one leaf for the mixed-precision kernels: positions relative to a
/// reference point and scaled by a power of two, and scaled `G m`, in f32, padded to a
/// multiple of [`PAD32`] with zero-mass copies of its first particle.
pub(super) struct LeafBuf32<'a> {
    pub x: &'a [f32],
    pub y: &'a [f32],
    pub z: &'a [f32],
    pub gm: &'a [f32],
    pub ax: &'a mut [f32],
    pub ay: &'a mut [f32],
    pub az: &'a mut [f32],
    pub pot: &'a mut [f32],
}

/// Every mixed-precision path pads to this many lanes (16 f32 in an AVX-512 register).
pub(super) const PAD32: usize = 16;

/// The mixed-precision [`p2p_rows2_sides`]: two rows `[x, y, z, G m]` (f32, in the buffer's
/// frame and scale) against `b`; each row's `[a_x, a_y, a_z, phi]` in that scale (zero
/// unless `ROW`) and, with `SINK`, `b`'s accumulators updated. As in the f64 kernels, each
/// accumulator takes its terms in row order and lanes are independent, so the one-sided
/// forms give the same bits as the mutual one.
#[inline]
pub(super) fn p2p_rows2_mixed<const ROW: bool, const SINK: bool>(
    isa: Isa,
    xs: [[f32; 4]; 2],
    b: &mut LeafBuf32,
) -> [[f32; 4]; 2] {
    debug_assert_eq!(b.x.len() % PAD32, 0);
    #[cfg(target_arch = "x86_64")]
    if isa == Isa::Avx512 {
        // SAFETY: `isa()` returned Avx512 only where the CPU has AVX-512F.
        return unsafe { rows32_avx512::<2, ROW, SINK>(xs, b) };
    }
    let _ = isa;
    rows32_portable::<2, ROW, SINK>(xs, b)
}

/// One row of [`p2p_rows2_mixed`].
#[inline]
pub(super) fn p2p_row_mixed<const ROW: bool, const SINK: bool>(
    isa: Isa,
    x: [f32; 4],
    b: &mut LeafBuf32,
) -> [f32; 4] {
    debug_assert_eq!(b.x.len() % PAD32, 0);
    #[cfg(target_arch = "x86_64")]
    if isa == Isa::Avx512 {
        // SAFETY: `isa()` returned Avx512 only where the CPU has AVX-512F.
        return unsafe { rows32_avx512::<1, ROW, SINK>([x], b)[0] };
    }
    let _ = isa;
    rows32_portable::<1, ROW, SINK>([x], b)[0]
}

/// The f32 kernels' `(2/r, 8/r^3)` from `1/r`: the AVX-512 Newton step gives `2/r` without
/// its factor 1/2 (one operation fewer), and the powers of two go to [`PAIR_SCALE`].
#[inline(always)]
fn inv_r_scaled(rinv: f32) -> (f32, f32) {
    let y = 2.0 * rinv;
    (y, y * y * y)
}

/// What the f32 kernels' sums are in units of: `[a_x, a_y, a_z, phi]` come out times
/// `PAIR_SCALE` (the factors of [`inv_r_scaled`]; exact powers of two).
pub(super) const PAIR_SCALE: [f32; 4] = [8.0, 8.0, 8.0, 2.0];

/// [`p2p_rows2_mixed`] in portable code: the exact f32 `1/sqrt`, 16 lanes summed in order.
fn rows32_portable<const R: usize, const ROW: bool, const SINK: bool>(
    xs: [[f32; 4]; R],
    b: &mut LeafBuf32,
) -> [[f32; 4]; R] {
    const L: usize = PAD32;
    let mut acc = [[[0.0f32; L]; 4]; R];
    for c in (0..b.x.len()).step_by(L) {
        for (r, &[xi, yi, zi, gmi]) in xs.iter().enumerate() {
            for l in 0..L {
                let j = c + l;
                let (dx, dy, dz) = (xi - b.x[j], yi - b.y[j], zi - b.z[j]);
                let (y, f) = inv_r_scaled(1.0 / (dx * dx + dy * dy + dz * dz).sqrt());
                if ROW {
                    let (a, bf) = (&mut acc[r], b.gm[j] * f);
                    a[0][l] -= bf * dx;
                    a[1][l] -= bf * dy;
                    a[2][l] -= bf * dz;
                    a[3][l] -= b.gm[j] * y;
                }
                if SINK {
                    let gf = gmi * f;
                    b.ax[j] += gf * dx;
                    b.ay[j] += gf * dy;
                    b.az[j] += gf * dz;
                    b.pot[j] -= gmi * y;
                }
            }
        }
    }
    acc.map(|a| a.map(|v| v.iter().sum::<f32>()))
}

/// [`inv_r_scaled`] on 16 lanes: `y = vrsqrt14ps(r2)` and one Newton step `y (3 - r2 y^2)`
/// (relative error ~1e-8, below f32's rounding), which is `2/r`: the step's factor 1/2 is
/// left out, as the 8 of its cube ([`PAIR_SCALE`]). As SWIFT's gravity pair kernels
/// (Schaller et al. 2024, MNRAS 530, 2378: single precision relative to the cell).
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f")]
#[inline]
unsafe fn inv_r_ps(
    r2: std::arch::x86_64::__m512,
) -> (std::arch::x86_64::__m512, std::arch::x86_64::__m512) {
    use std::arch::x86_64::*;
    let y = _mm512_rsqrt14_ps(r2);
    let y = _mm512_mul_ps(
        y,
        _mm512_fnmadd_ps(r2, _mm512_mul_ps(y, y), _mm512_set1_ps(3.0)),
    );
    (y, _mm512_mul_ps(_mm512_mul_ps(y, y), y))
}

/// The mixed-precision [`p2p_row_near`]: row `xi` (f32, the buffer's frame) against the
/// entries `j0 <= j < nb` of `b`, those with `r^2 >= max(h2i, h2[j])` and `r^2 > 0` (the
/// squared supports in the same scale) done here, the others returned as bits of the mask.
/// `ROW`, `SINK` as in [`p2p_rows2_mixed`].
#[allow(clippy::too_many_arguments)]
#[inline]
pub(super) fn p2p_row_near_mixed<const ROW: bool, const SINK: bool>(
    isa: Isa,
    xi: [f32; 4],
    h2i: f32,
    j0: usize,
    nb: usize,
    b: &mut LeafBuf32,
    h2: &[f32],
) -> ([f32; 4], u64) {
    debug_assert!(nb <= 64 && b.x.len().is_multiple_of(PAD32) && h2.len() == b.x.len());
    if j0 >= nb {
        return ([0.0; 4], 0);
    }
    #[cfg(target_arch = "x86_64")]
    if isa == Isa::Avx512 {
        // SAFETY: `isa()` returned Avx512 only where the CPU has AVX-512F.
        return unsafe { row_near32_avx512::<ROW, SINK>(xi, h2i, j0, nb, b, h2) };
    }
    let _ = isa;
    row_near32_portable::<ROW, SINK>(xi, h2i, j0, nb, b, h2)
}

/// [`p2p_row_near_mixed`] one pair at a time, the row's sum in 16 partial sums as on
/// AVX-512's lanes.
fn row_near32_portable<const ROW: bool, const SINK: bool>(
    xi: [f32; 4],
    h2i: f32,
    j0: usize,
    nb: usize,
    b: &mut LeafBuf32,
    h2: &[f32],
) -> ([f32; 4], u64) {
    let [x, y, z, gmi] = xi;
    let mut out = [[0.0f32; PAD32]; 4];
    let mut left = 0u64;
    for j in j0..nb {
        let (dx, dy, dz) = (x - b.x[j], y - b.y[j], z - b.z[j]);
        let r2 = dx * dx + dy * dy + dz * dz;
        if !(r2 >= h2i.max(h2[j]) && r2 > 0.0) {
            left |= 1 << j;
            continue;
        }
        let (y, f) = inv_r_scaled(1.0 / r2.sqrt());
        let l = j % PAD32;
        if ROW {
            let bf = b.gm[j] * f;
            out[0][l] -= bf * dx;
            out[1][l] -= bf * dy;
            out[2][l] -= bf * dz;
            out[3][l] -= b.gm[j] * y;
        }
        if SINK {
            let gf = gmi * f;
            b.ax[j] += gf * dx;
            b.ay[j] += gf * dy;
            b.az[j] += gf * dz;
            b.pot[j] -= gmi * y;
        }
    }
    (out.map(|v| v.iter().sum::<f32>()), left)
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f")]
unsafe fn row_near32_avx512<const ROW: bool, const SINK: bool>(
    xi: [f32; 4],
    h2i: f32,
    j0: usize,
    nb: usize,
    b: &mut LeafBuf32,
    h2: &[f32],
) -> ([f32; 4], u64) {
    use std::arch::x86_64::*;
    let n = b.x.len();
    let (vx, vy, vz, vg) = (
        _mm512_set1_ps(xi[0]),
        _mm512_set1_ps(xi[1]),
        _mm512_set1_ps(xi[2]),
        _mm512_set1_ps(xi[3]),
    );
    let vh2 = _mm512_set1_ps(h2i);
    let zero = _mm512_setzero_ps();
    // Lanes j in [j0, nb) as a 64-bit mask over the whole buffer.
    let lanes = (if nb >= 64 { u64::MAX } else { (1u64 << nb) - 1 }) & !((1u64 << j0) - 1);
    let mut left = 0u64;
    let mut acc = [_mm512_setzero_ps(); 4];
    let mut c = j0 / PAD32 * PAD32;
    while c < n {
        let valid = (lanes >> c) as u16;
        if valid == 0 {
            break;
        }
        // SAFETY: c + 16 <= n for every slice (all have the padded length n).
        let (bx, by, bz, bg, bh2) = (
            _mm512_loadu_ps(b.x.as_ptr().add(c)),
            _mm512_loadu_ps(b.y.as_ptr().add(c)),
            _mm512_loadu_ps(b.z.as_ptr().add(c)),
            _mm512_loadu_ps(b.gm.as_ptr().add(c)),
            _mm512_loadu_ps(h2.as_ptr().add(c)),
        );
        let (dx, dy, dz) = (
            _mm512_sub_ps(vx, bx),
            _mm512_sub_ps(vy, by),
            _mm512_sub_ps(vz, bz),
        );
        let r2 = _mm512_fmadd_ps(dx, dx, _mm512_fmadd_ps(dy, dy, _mm512_mul_ps(dz, dz)));
        let newtonian = _mm512_cmp_ps_mask::<_CMP_GE_OQ>(r2, _mm512_max_ps(vh2, bh2))
            & _mm512_cmp_ps_mask::<_CMP_GT_OQ>(r2, zero);
        let act = valid & newtonian;
        left |= ((valid & !newtonian) as u64) << c;
        let (y, f) = inv_r_ps(r2);
        // Zero in the lanes not done here (an r2 of 0 gives inf).
        let (y, f) = (_mm512_maskz_mov_ps(act, y), _mm512_maskz_mov_ps(act, f));
        if ROW {
            let bf = _mm512_mul_ps(bg, f);
            acc[0] = _mm512_fnmadd_ps(bf, dx, acc[0]);
            acc[1] = _mm512_fnmadd_ps(bf, dy, acc[1]);
            acc[2] = _mm512_fnmadd_ps(bf, dz, acc[2]);
            acc[3] = _mm512_fnmadd_ps(bg, y, acc[3]);
        }
        if SINK {
            let (pax, pay, paz, pp) = (
                b.ax.as_mut_ptr().add(c),
                b.ay.as_mut_ptr().add(c),
                b.az.as_mut_ptr().add(c),
                b.pot.as_mut_ptr().add(c),
            );
            let gf = _mm512_mul_ps(vg, f);
            _mm512_storeu_ps(pax, _mm512_fmadd_ps(gf, dx, _mm512_loadu_ps(pax)));
            _mm512_storeu_ps(pay, _mm512_fmadd_ps(gf, dy, _mm512_loadu_ps(pay)));
            _mm512_storeu_ps(paz, _mm512_fmadd_ps(gf, dz, _mm512_loadu_ps(paz)));
            _mm512_storeu_ps(pp, _mm512_fnmadd_ps(vg, y, _mm512_loadu_ps(pp)));
        }
        c += PAD32;
    }
    if !ROW {
        return ([0.0; 4], left);
    }
    let z = _mm512_setzero_ps();
    let s = reduce8_ps([acc[0], acc[1], acc[2], acc[3], z, z, z, z]);
    ([s[0], s[1], s[2], s[3]], left)
}

/// The lane sums of eight registers at once, by shuffles between them (24 instructions
/// instead of eight separate reductions of ~9 each).
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f")]
#[inline]
unsafe fn reduce8_ps(v: [std::arch::x86_64::__m512; 8]) -> [f32; 8] {
    use std::arch::x86_64::*;
    // Pairs: the halves of a and b added, a in the low 256 bits and b in the high.
    macro_rules! blocks {
        ($a:expr, $b:expr, $lo:literal, $hi:literal) => {
            _mm512_add_ps(
                _mm512_shuffle_f32x4::<$lo>($a, $b),
                _mm512_shuffle_f32x4::<$hi>($a, $b),
            )
        };
    }
    let s01 = blocks!(v[0], v[1], 0b01_00_01_00, 0b11_10_11_10);
    let s23 = blocks!(v[2], v[3], 0b01_00_01_00, 0b11_10_11_10);
    let s45 = blocks!(v[4], v[5], 0b01_00_01_00, 0b11_10_11_10);
    let s67 = blocks!(v[6], v[7], 0b01_00_01_00, 0b11_10_11_10);
    // Quads: 128-bit block k holds four partial sums of register k (of the four).
    let t0 = blocks!(s01, s23, 0b10_00_10_00, 0b11_01_11_01);
    let t4 = blocks!(s45, s67, 0b10_00_10_00, 0b11_01_11_01);
    // Block k: [v_k two sums, v_{k+4} two sums], then one each.
    let u = _mm512_add_ps(
        _mm512_shuffle_ps::<0b01_00_01_00>(t0, t4),
        _mm512_shuffle_ps::<0b11_10_11_10>(t0, t4),
    );
    let w = _mm512_add_ps(u, _mm512_shuffle_ps::<0b10_11_00_01>(u, u));
    let mut a = [0.0f32; 16];
    _mm512_storeu_ps(a.as_mut_ptr(), w);
    [a[0], a[4], a[8], a[12], a[2], a[6], a[10], a[14]]
}

/// Defines `$name(isa, args)`: the lane-generic `$generic` on [`F8`], compiled for AVX-512
/// by [`dispatch!`]. The FMM batches only there (on AVX2 and in portable code the eight
/// lanes spill and one pair at a time is faster, `FmmWalk::flush_m2l`), so the baseline
/// build holds no copy of these kernels: each costs minutes of LLVM's SLP vectoriser (the
/// three builds were ~480 s of a ~580 s release build of this crate,
/// `-Z llvm-time-trace`).
macro_rules! lane_dispatch {
    ($(#[$meta:meta])* $name:ident = $generic:ident / $emulated:ident($($arg:ident: $ty:ty),*) -> $ret:ty) => {
        dispatch! {
            $(#[$meta])*
            ///
            /// Only for `isa == Isa::Avx512` (panics otherwise: an internal misuse; the unit
            /// tests take `$emulated` instead, the same bits one lane at a time).
            #[allow(clippy::unused_unit)]
            pub(super) fn $name(isa: Isa, $($arg: $ty),*) -> $ret where isa == Isa::Avx512 => |WIDE| {
                let _ = isa;
                if WIDE {
                    $generic($($arg),*)
                } else {
                    baseline!($emulated($($arg),*))
                }
            }
        }
    };
}

/// What a batched kernel does off AVX-512: the unit tests' emulation...
#[cfg(test)]
macro_rules! baseline {
    ($name:ident($($arg:expr),*)) => {
        emulated::$name($($arg),*)
    };
}

/// ...else an internal misuse.
#[cfg(not(test))]
macro_rules! baseline {
    ($name:ident($($arg:expr),*)) => {{
        let _ = ($($arg),*);
        panic!(concat!(stringify!($name), " is built for AVX-512 only"))
    }};
}

lane_dispatch! {
    /// `BATCH` mutual M2Ls at order `p` (lane l: separation `r[.][l]`, reduced multipoles
    /// `ma[.][l]`, `mb[.][l]`); writes each pair's contributions to `la`, `lb` (k_z <= 1).
    m2l_batch = m2l_batch_generic / m2l_batch(
        p: usize,
        r: [Lane8; 3],
        g: f64,
        ma: &[Lane8],
        mb: &[Lane8],
        la: &mut [Lane8],
        lb: &mut [Lane8]
    ) -> ()
}

lane_dispatch! {
    /// A's side alone of [`m2l_batch`] (for pairs whose B holds no targets): the same
    /// derivatives and statements for `la`, so the same bits.
    m2l_batch_a = m2l_batch_a_generic / m2l_batch_a(
        p: usize,
        r: [Lane8; 3],
        g: f64,
        mb: &[Lane8],
        la: &mut [Lane8]
    ) -> ()
}

lane_dispatch! {
    /// B's side alone of [`m2l_batch`] (pairs whose A holds no targets), the same bits.
    m2l_batch_b = m2l_batch_b_generic / m2l_batch_b(
        p: usize,
        r: [Lane8; 3],
        g: f64,
        ma: &[Lane8],
        lb: &mut [Lane8]
    ) -> ()
}

lane_dispatch! {
    /// `BATCH` particle-cell interactions with one cell (lane l: particle at `z_B + r[.][l]`
    /// of `G m = gm[l]`; zero for unused lanes): each particle's `[phi, a_x, a_y, a_z]`, and
    /// each lane's P2L added to `lb`.
    m2p_batch = m2p_batch_generic / m2p_batch(
        p: usize,
        r: [Lane8; 3],
        g: f64,
        gm: Lane8,
        mb: &[f64],
        lb: &mut [Lane8]
    ) -> [Lane8; 4]
}

lane_dispatch! {
    /// The M2P of [`m2p_batch`] alone (for a cell without targets), the same bits.
    m2p_only_batch = m2p_only_batch_generic / m2p_only_batch(
        p: usize,
        r: [Lane8; 3],
        g: f64,
        mb: &[f64]
    ) -> [Lane8; 4]
}

lane_dispatch! {
    /// The P2L of [`m2p_batch`] alone (for particles that are no targets): adds to `lb` what
    /// that adds, the same bits.
    p2l_batch = p2l_batch_generic / p2l_batch(
        p: usize,
        r: [Lane8; 3],
        gm: Lane8,
        lb: &mut [Lane8]
    ) -> ()
}

lane_dispatch! {
    /// The local expansion `l` (full layout) at `BATCH` particles (lane l at offset
    /// `x[.][l]` from its centre): each particle's `[phi, a_x, a_y, a_z]`, the same bits as
    /// one `l2p` per particle.
    l2p_batch = l2p_batch_generic / l2p_batch(p: usize, l: &[f64], x: [Lane8; 3]) -> [Lane8; 4]
}

#[inline(always)]
fn l2p_batch_generic(p: usize, l: &[f64], x: [Lane8; 3]) -> [Lane8; 4] {
    super::multipole::l2p_batch_of_order::<F8>(p, l, x.map(F8)).map(|v| v.0)
}

#[inline(always)]
fn m2l_batch_generic(
    p: usize,
    r: [Lane8; 3],
    g: f64,
    ma: &[Lane8],
    mb: &[Lane8],
    la: &mut [Lane8],
    lb: &mut [Lane8],
) {
    super::multipole::m2l_batch_of_order::<F8>(
        p,
        r.map(F8),
        F8::splat(g),
        F8::slice(ma),
        F8::slice(mb),
        F8::slice_mut(la),
        F8::slice_mut(lb),
    );
}

#[inline(always)]
fn m2p_batch_generic(
    p: usize,
    r: [Lane8; 3],
    g: f64,
    gm: Lane8,
    mb: &[f64],
    lb: &mut [Lane8],
) -> [Lane8; 4] {
    super::multipole::m2p_batch_of_order::<F8>(
        p,
        r.map(F8),
        F8::splat(g),
        F8(gm),
        mb,
        F8::slice_mut(lb),
    )
    .map(|v| v.0)
}

#[inline(always)]
fn m2l_batch_a_generic(p: usize, r: [Lane8; 3], g: f64, mb: &[Lane8], la: &mut [Lane8]) {
    super::multipole::m2l_batch_a_of_order::<F8>(
        p,
        r.map(F8),
        F8::splat(g),
        F8::slice(mb),
        F8::slice_mut(la),
    );
}

#[inline(always)]
fn m2l_batch_b_generic(p: usize, r: [Lane8; 3], g: f64, ma: &[Lane8], lb: &mut [Lane8]) {
    super::multipole::m2l_batch_b_of_order::<F8>(
        p,
        r.map(F8),
        F8::splat(g),
        F8::slice(ma),
        F8::slice_mut(lb),
    );
}

#[inline(always)]
fn m2p_only_batch_generic(p: usize, r: [Lane8; 3], g: f64, mb: &[f64]) -> [Lane8; 4] {
    super::multipole::m2p_only_batch_of_order::<F8>(p, r.map(F8), F8::splat(g), mb).map(|v| v.0)
}

#[inline(always)]
fn p2l_batch_generic(p: usize, r: [Lane8; 3], gm: Lane8, lb: &mut [Lane8]) {
    super::multipole::p2l_batch_of_order::<F8>(p, r.map(F8), F8(gm), F8::slice_mut(lb));
}

/// The batched kernels one lane at a time, in f64 (`Lanes for f64`: the same operations as
/// the AVX-512 lanes), so that the unit tests can run the FMM's batched paths on any CPU
/// and compare their bits.
#[cfg(test)]
pub(super) mod emulated {
    use super::super::multipole as k;
    use crate::arch::{Lane8, BATCH};

    fn col(x: &[Lane8], l: usize) -> Vec<f64> {
        x.iter().map(|v| v[l]).collect()
    }

    fn set_col(x: &mut [Lane8], l: usize, v: &[f64]) {
        for (d, s) in x.iter_mut().zip(v) {
            d[l] = *s;
        }
    }

    fn at(r: [Lane8; 3], l: usize) -> [f64; 3] {
        r.map(|x| x[l])
    }

    pub(crate) fn m2l_batch(
        p: usize,
        r: [Lane8; 3],
        g: f64,
        ma: &[Lane8],
        mb: &[Lane8],
        la: &mut [Lane8],
        lb: &mut [Lane8],
    ) {
        for l in 0..BATCH {
            let (mut a, mut b) = (col(la, l), col(lb, l));
            k::m2l_batch_of_order::<f64>(p, at(r, l), g, &col(ma, l), &col(mb, l), &mut a, &mut b);
            set_col(la, l, &a);
            set_col(lb, l, &b);
        }
    }

    pub(crate) fn m2l_batch_a(p: usize, r: [Lane8; 3], g: f64, mb: &[Lane8], la: &mut [Lane8]) {
        for l in 0..BATCH {
            let mut a = col(la, l);
            k::m2l_batch_a_of_order::<f64>(p, at(r, l), g, &col(mb, l), &mut a);
            set_col(la, l, &a);
        }
    }

    pub(crate) fn m2l_batch_b(p: usize, r: [Lane8; 3], g: f64, ma: &[Lane8], lb: &mut [Lane8]) {
        for l in 0..BATCH {
            let mut b = col(lb, l);
            k::m2l_batch_b_of_order::<f64>(p, at(r, l), g, &col(ma, l), &mut b);
            set_col(lb, l, &b);
        }
    }

    pub(crate) fn m2p_batch(
        p: usize,
        r: [Lane8; 3],
        g: f64,
        gm: Lane8,
        mb: &[f64],
        lb: &mut [Lane8],
    ) -> [Lane8; 4] {
        let mut out = [[0.0; BATCH]; 4];
        for l in 0..BATCH {
            let mut b = col(lb, l);
            let f = k::m2p_batch_of_order::<f64>(p, at(r, l), g, gm[l], mb, &mut b);
            set_col(lb, l, &b);
            for c in 0..4 {
                out[c][l] = f[c];
            }
        }
        out
    }

    pub(crate) fn m2p_only_batch(p: usize, r: [Lane8; 3], g: f64, mb: &[f64]) -> [Lane8; 4] {
        let mut out = [[0.0; BATCH]; 4];
        for l in 0..BATCH {
            let f = k::m2p_only_batch_of_order::<f64>(p, at(r, l), g, mb);
            for c in 0..4 {
                out[c][l] = f[c];
            }
        }
        out
    }

    pub(crate) fn p2l_batch(p: usize, r: [Lane8; 3], gm: Lane8, lb: &mut [Lane8]) {
        for l in 0..BATCH {
            let mut b = col(lb, l);
            k::p2l_batch_of_order::<f64>(p, at(r, l), gm[l], &mut b);
            set_col(lb, l, &b);
        }
    }

    pub(crate) fn l2p_batch(p: usize, l: &[f64], x: [Lane8; 3]) -> [Lane8; 4] {
        let mut out = [[0.0; BATCH]; 4];
        for j in 0..BATCH {
            let f = k::l2p_batch_of_order::<f64>(p, l, at(x, j));
            for c in 0..4 {
                out[c][j] = f[c];
            }
        }
        out
    }
}

#[cfg(test)]
mod tests {
    use super::super::multipole::tests::{bits, random_moments, random_reduced};
    use super::super::multipole::{Tables, MAX_ORDER};
    use super::*;
    use crate::arch::BATCH;
    use crate::ics::random::SplitMix64;

    /// The fused two-row kernel gives what two one-row calls give, bit for bit: the sums on
    /// both sides take the same terms in the same order.
    #[test]
    fn two_rows_equal_two_single_rows() {
        let n = 24;
        let mut rng = crate::ics::random::SplitMix64::new(5);
        let src: Vec<Vec<f64>> = (0..4)
            .map(|k| (0..n).map(|_| rng.next_f64() + k as f64 * 0.5).collect())
            .collect();
        let xs = [[2.5, -1.0, 0.3, 0.7], [-0.4, 1.9, 0.8, 1.3]];
        for isa in available_isas() {
            let run = |fused: bool| {
                let mut acc = vec![vec![0.1; n]; 4];
                let [ax, ay, az, pot] = &mut acc[..] else {
                    unreachable!()
                };
                let mut b = LeafBuf {
                    x: &src[0],
                    y: &src[1],
                    z: &src[2],
                    gm: &src[3],
                    ax,
                    ay,
                    az,
                    pot,
                };
                let rows = if fused {
                    p2p_rows2(isa, xs, &mut b)
                } else {
                    xs.map(|[x, y, z, g]| p2p_row(isa, x, y, z, g, &mut b))
                };
                (rows, acc)
            };
            let (fused, single) = (run(true), run(false));
            let bits = |v: &[f64]| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
            assert_eq!(
                bits(fused.0.as_flattened()),
                bits(single.0.as_flattened()),
                "{isa:?}"
            );
            assert_eq!(bits(&fused.1.concat()), bits(&single.1.concat()), "{isa:?}");
        }
    }

    /// The one-sided row kernels keep their side's sums exactly as the mutual ones (one row
    /// and two fused), leave the other's untouched (or zero), also for a buffer padded to
    /// the instruction set's own lane count only.
    #[test]
    fn one_sided_rows_equal_their_side_of_the_mutual_ones() {
        let mut rng = crate::ics::random::SplitMix64::new(9);
        let xs = [
            [2.5, -1.0, 0.3, 0.7],
            [-0.4, 1.9, 0.8, 1.3],
            [0.9, 0.2, -1.6, 0.4],
        ];
        for isa in available_isas() {
            for n in [pad_for(isa), 24] {
                let src: Vec<Vec<f64>> = (0..4)
                    .map(|k| (0..n).map(|_| rng.next_f64() + k as f64 * 0.5).collect())
                    .collect();
                // `sides`: 0 mutual, 1 rows only, 2 target buffer only.
                let run = |sides: usize| {
                    let mut acc = vec![vec![0.1; n]; 4];
                    let [ax, ay, az, pot] = &mut acc[..] else {
                        unreachable!()
                    };
                    let mut b = LeafBuf {
                        x: &src[0],
                        y: &src[1],
                        z: &src[2],
                        gm: &src[3],
                        ax,
                        ay,
                        az,
                        pot,
                    };
                    let (two, one) = ([xs[0], xs[1]], xs[2]);
                    let mut rows = match sides {
                        0 => p2p_rows2(isa, two, &mut b).to_vec(),
                        1 => p2p_rows2_sides::<true, false>(isa, two, &mut b).to_vec(),
                        _ => p2p_rows2_sides::<false, true>(isa, two, &mut b).to_vec(),
                    };
                    rows.push(match sides {
                        0 => p2p_row(isa, one[0], one[1], one[2], one[3], &mut b),
                        1 => p2p_row_sides::<true, false>(isa, one, &mut b),
                        _ => p2p_row_sides::<false, true>(isa, one, &mut b),
                    });
                    (rows, acc)
                };
                let bits = |v: &[f64]| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
                let (mutual, rows, target) = (run(0), run(1), run(2));
                assert_eq!(
                    bits(rows.0.as_flattened()),
                    bits(mutual.0.as_flattened()),
                    "{isa:?} {n}"
                );
                assert_eq!(
                    bits(&rows.1.concat()),
                    bits(&vec![0.1; 4 * n]),
                    "{isa:?} {n}"
                );
                assert_eq!(
                    bits(&target.1.concat()),
                    bits(&mutual.1.concat()),
                    "{isa:?} {n}"
                );
                assert_eq!(target.0, vec![[0.0; 4]; 3], "{isa:?} {n}");
            }
        }
    }

    /// Every path this CPU has gives the exact Newtonian sums to a few ulp (the 1e-14 bound
    /// allows ~50 ulp of rounding in 16-term sums; a wrong lane or a missing Newton step
    /// would be off by 1e-4 or more).
    #[test]
    fn every_path_matches_the_scalar_sum() {
        let n = 16;
        let mut rng = crate::ics::random::SplitMix64::new(3);
        let bx: Vec<f64> = (0..n).map(|_| rng.next_f64()).collect();
        let by: Vec<f64> = (0..n).map(|_| rng.next_f64()).collect();
        let bz: Vec<f64> = (0..n).map(|_| rng.next_f64()).collect();
        let mut bgm: Vec<f64> = (0..n).map(|_| 0.5 + rng.next_f64()).collect();
        bgm[n - 1] = 0.0;
        // One source 1e16 away takes the AVX2 path's exact fallback for its group.
        let (mut bx, mut by) = (bx, by);
        bx[5] = 1e16;
        by[5] = -3e15;
        let (xi, yi, zi, gmi) = (2.5, -1.0, 0.3, 0.7);
        for isa in available_isas() {
            let (mut ax, mut ay, mut az, mut pot) =
                (vec![0.0; n], vec![0.0; n], vec![0.0; n], vec![0.0; n]);
            let mut b = LeafBuf {
                x: &bx,
                y: &by,
                z: &bz,
                gm: &bgm,
                ax: &mut ax,
                ay: &mut ay,
                az: &mut az,
                pot: &mut pot,
            };
            let got = p2p_row(isa, xi, yi, zi, gmi, &mut b);
            let mut want = [0.0; 4];
            for j in 0..n {
                let d = [xi - bx[j], yi - by[j], zi - bz[j]];
                let r = (d[0] * d[0] + d[1] * d[1] + d[2] * d[2]).sqrt();
                for k in 0..3 {
                    want[k] -= bgm[j] * d[k] / r.powi(3);
                }
                want[3] -= bgm[j] / r;
                let bj = [ax[j], ay[j], az[j], pot[j]];
                for k in 0..3 {
                    let w = gmi * d[k] / r.powi(3);
                    assert!((bj[k] - w).abs() <= 1e-14 * w.abs(), "{isa:?} b[{j}][{k}]");
                }
                assert!(
                    (bj[3] + gmi / r).abs() <= 1e-14 * gmi / r,
                    "{isa:?} pot[{j}]"
                );
            }
            for k in 0..4 {
                assert!(
                    (got[k] - want[k]).abs() <= 1e-14 * want[k].abs(),
                    "{isa:?} {k}: {} vs {}",
                    got[k],
                    want[k]
                );
            }
        }
    }

    /// The near-field row leaves to the caller exactly the pairs inside either softening
    /// support, the coincident one and those below `j0` or beyond `nb` (the padding), and
    /// gives the others' Newtonian sums to a few ulp as above, on every path.
    #[test]
    fn near_row_hands_back_the_softened_pairs() {
        let n = 24;
        let nb = 21;
        let mut rng = crate::ics::random::SplitMix64::new(5);
        let mut bx: Vec<f64> = (0..n).map(|_| rng.next_f64()).collect();
        let mut by: Vec<f64> = (0..n).map(|_| rng.next_f64()).collect();
        let mut bz: Vec<f64> = (0..n).map(|_| rng.next_f64()).collect();
        let bgm: Vec<f64> = (0..n)
            .map(|j| if j < nb { 0.5 + rng.next_f64() } else { 0.0 })
            .collect();
        let h2: Vec<f64> = (0..n)
            .map(|j| if j % 3 == 0 { 0.09 } else { 0.01 })
            .collect();
        let xi = [bx[4], by[4], bz[4], 0.7];
        // Particle 4 itself is in the row (r = 0); particle 9 sits just inside its support.
        (bx[9], by[9], bz[9]) = (xi[0] + 0.095, xi[1], xi[2]);
        let h2i = 0.01;
        let j0 = 2;
        for isa in available_isas() {
            let (mut ax, mut ay, mut az, mut pot) =
                (vec![0.0; n], vec![0.0; n], vec![0.0; n], vec![0.0; n]);
            let mut b = LeafBuf {
                x: &bx,
                y: &by,
                z: &bz,
                gm: &bgm,
                ax: &mut ax,
                ay: &mut ay,
                az: &mut az,
                pot: &mut pot,
            };
            let (got, left) = p2p_row_near(isa, xi, h2i, j0, nb, &mut b, &h2);
            let mut want = [0.0; 4];
            let mut want_left = 0u64;
            for j in j0..nb {
                let d = [xi[0] - bx[j], xi[1] - by[j], xi[2] - bz[j]];
                let r2 = d[0] * d[0] + d[1] * d[1] + d[2] * d[2];
                if !(r2 >= h2i.max(h2[j]) && r2 > 0.0) {
                    want_left |= 1 << j;
                    assert_eq!([ax[j], ay[j], az[j], pot[j]], [0.0; 4], "{isa:?} {j}");
                    continue;
                }
                let r = r2.sqrt();
                for k in 0..3 {
                    want[k] -= bgm[j] * d[k] / r.powi(3);
                    let w = xi[3] * d[k] / r.powi(3);
                    let bj = [ax[j], ay[j], az[j]][k];
                    assert!((bj - w).abs() <= 1e-14 * w.abs(), "{isa:?} b[{j}][{k}]");
                }
                want[3] -= bgm[j] / r;
            }
            assert!(want_left & (1 << 4) != 0 && want_left & (1 << 9) != 0);
            assert_eq!(left, want_left, "{isa:?}: {left:b} vs {want_left:b}");
            for k in 0..4 {
                assert!(
                    (got[k] - want[k]).abs() <= 1e-14 * want[k].abs(),
                    "{isa:?} {k}: {} vs {}",
                    got[k],
                    want[k]
                );
            }
            for j in (0..j0).chain(nb..n) {
                assert_eq!([ax[j], ay[j], az[j], pot[j]], [0.0; 4], "{isa:?} {j}");
            }
        }
    }

    /// The batched L2P (AVX-512 only) gives each lane the bits of the scalar L2P of that
    /// particle: the same operations in the same order, so exact equality is the right test.
    #[test]
    fn batched_l2p_equals_the_scalar_one_bit_for_bit() {
        if !available_isas().contains(&Isa::Avx512) {
            eprintln!("no AVX-512 on this CPU: the batched L2P is not built for it");
            return;
        }
        let mut rng = SplitMix64::new(29);
        for p in 1..=MAX_ORDER {
            let t = Tables::new(p);
            let l: Vec<f64> = (0..t.len()).map(|_| rng.next_f64() - 0.5).collect();
            let x: Vec<[f64; 3]> = (0..BATCH)
                .map(|_| [0.0; 3].map(|_: f64| rng.next_f64() - 0.5))
                .collect();
            let mut lanes = [[0.0; BATCH]; 3];
            for (i, xi) in x.iter().enumerate() {
                for k in 0..3 {
                    lanes[k][i] = xi[k];
                }
            }
            let f = l2p_batch(Isa::Avx512, p, &l, lanes);
            for (i, &xi) in x.iter().enumerate() {
                let (phi, acc) = t.l2p(&l, xi);
                let got = [f[0][i], f[1][i], f[2][i], f[3][i]];
                let want = [phi, acc[0], acc[1], acc[2]];
                assert_eq!(
                    got.map(f64::to_bits),
                    want.map(f64::to_bits),
                    "order {p}, lane {i}"
                );
            }
        }
    }

    /// The batched M2L and M2P (each lane a different pair; built for AVX-512 only, the one
    /// instruction set the FMM batches on) equal the scalar reduced kernels lane by lane: the
    /// same products summed in another order (two chains, fused multiply-adds), so to 1e-12
    /// of the largest term.
    #[test]
    fn batched_kernels_equal_the_scalar_ones() {
        let mut rng = SplitMix64::new(23);
        if !available_isas().contains(&Isa::Avx512) {
            eprintln!("no AVX-512 on this CPU: the batched kernels are not built for it");
            return;
        }
        let isa = Isa::Avx512;
        for p in 1..=MAX_ORDER {
            let t = Tables::new(p);
            let nt = t.len();
            let nc = t.compact_len();
            let mut reduced = || {
                let m = random_moments(&t, &mut rng);
                let mut r = vec![0.0; nt];
                t.reduce_multipoles(&m, &mut r);
                let mut c = vec![0.0; nc];
                t.to_compact(&r, &mut c);
                c
            };
            let ma: Vec<Vec<f64>> = (0..BATCH).map(|_| reduced()).collect();
            let mb: Vec<Vec<f64>> = (0..BATCH).map(|_| reduced()).collect();
            let r: Vec<[f64; 3]> = (0..BATCH)
                .map(|l| {
                    [
                        1.0 + 0.1 * l as f64,
                        -0.4 + 0.05 * l as f64,
                        0.9 - 0.2 * l as f64,
                    ]
                })
                .collect();
            let gm: Vec<f64> = (0..BATCH).map(|l| 0.5 + 0.1 * l as f64).collect();
            let g = 1.3;
            let mut rl = [[0.0; BATCH]; 3];
            let (mut mal, mut mbl) = (vec![[0.0; BATCH]; nc], vec![[0.0; BATCH]; nc]);
            for l in 0..BATCH {
                for k in 0..3 {
                    rl[k][l] = r[l][k];
                }
                for n in 0..nc {
                    mal[n][l] = ma[l][n];
                    mbl[n][l] = mb[l][n];
                }
            }
            let (mut la, mut lb) = (vec![[0.0; BATCH]; nc], vec![[0.0; BATCH]; nc]);
            m2l_batch(isa, p, rl, g, &mal, &mbl, &mut la, &mut lb);
            let mut pl = vec![[0.0; BATCH]; nc];
            let f = m2p_batch(
                isa,
                p,
                rl,
                g,
                gm.clone().try_into().unwrap(),
                &mb[0],
                &mut pl,
            );
            let mut p2l = vec![0.0; nc];
            for l in 0..BATCH {
                let mut d = vec![0.0; nt];
                t.derivatives_reduced(r[l], &mut d);
                let (mut sa, mut sb) = (vec![0.0; nc], vec![0.0; nc]);
                t.m2l_mutual_reduced(&d, g, &ma[l], &mb[l], &mut sa, &mut sb);
                let scale = sa.iter().chain(&sb).fold(0.0f64, |a, v| a.max(v.abs()));
                for k in 0..nc {
                    assert!(
                        (la[k][l] - sa[k]).abs() <= 1e-12 * scale,
                        "{isa:?} p {p} la[{k}] lane {l}"
                    );
                    assert!(
                        (lb[k][l] - sb[k]).abs() <= 1e-12 * scale,
                        "{isa:?} p {p} lb[{k}] lane {l}"
                    );
                }
                let (phi, acc) = t.m2p_p2l_reduced(&d, g, gm[l] / g, &mb[0], &mut p2l);
                let want = [phi, acc[0], acc[1], acc[2]];
                let scale = want.iter().fold(0.0f64, |a, v| a.max(v.abs()));
                for k in 0..4 {
                    assert!(
                        (f[k][l] - want[k]).abs() <= 1e-12 * scale,
                        "{isa:?} p {p} m2p {k} lane {l}"
                    );
                }
            }
            let scale = p2l.iter().fold(0.0f64, |a, v| a.max(v.abs()));
            for k in 0..nc {
                let got: f64 = pl[k].iter().sum();
                assert!(
                    (got - p2l[k]).abs() <= 1e-12 * scale,
                    "{isa:?} p {p} p2l[{k}]"
                );
            }
        }
    }

    /// The one-sided batched kernels (the M2L for one side, the M2P or the P2L alone) give
    /// each lane the bits of the mutual batched kernels' side, on AVX-512 where this CPU has
    /// it and in the unit tests' lane-by-lane emulation (which, with AVX-512, also equals
    /// the vector kernels bit for bit: the same IEEE operations).
    #[test]
    fn one_sided_batched_kernels_equal_their_side_of_the_mutual_ones() {
        let mut rng = SplitMix64::new(43);
        let mut isas = vec![Isa::Portable];
        if available_isas().contains(&Isa::Avx512) {
            isas.push(Isa::Avx512);
        }
        let lanes = |rows: &[Vec<f64>]| -> Vec<Lane8> {
            (0..rows[0].len())
                .map(|n| std::array::from_fn(|l| rows[l][n]))
                .collect()
        };
        let flat = |v: &[Lane8]| bits(v.as_flattened());
        for p in 1..=MAX_ORDER {
            let t = Tables::new(p);
            let nc = t.compact_len();
            let ma: Vec<Vec<f64>> = (0..BATCH).map(|_| random_reduced(&t, &mut rng)).collect();
            let mb: Vec<Vec<f64>> = (0..BATCH).map(|_| random_reduced(&t, &mut rng)).collect();
            let (ma, mb) = (lanes(&ma), lanes(&mb));
            let mut r = [[0.0; BATCH]; 3];
            for l in 0..BATCH {
                r[0][l] = 1.0 + 0.3 * l as f64;
                r[1][l] = -0.7 + 0.2 * l as f64;
                r[2][l] = 0.4 - 0.25 * l as f64;
            }
            let gm: Lane8 = std::array::from_fn(|l| 0.3 + 0.1 * l as f64);
            let mc = random_reduced(&t, &mut rng);
            let lb0: Vec<Lane8> = (0..nc)
                .map(|_| std::array::from_fn(|_| rng.next_f64() - 0.5))
                .collect();
            let mut got = Vec::new();
            for &isa in &isas {
                let (mut la, mut lb) = (vec![[0.0; BATCH]; nc], vec![[0.0; BATCH]; nc]);
                m2l_batch(isa, p, r, 1.3, &ma, &mb, &mut la, &mut lb);
                let (mut la1, mut lb1) = (vec![[7.0; BATCH]; nc], vec![[7.0; BATCH]; nc]);
                m2l_batch_a(isa, p, r, 1.3, &mb, &mut la1);
                m2l_batch_b(isa, p, r, 1.3, &ma, &mut lb1);
                assert_eq!(flat(&la1), flat(&la), "{isa:?} p {p}: M2L a");
                assert_eq!(flat(&lb1), flat(&lb), "{isa:?} p {p}: M2L b");
                let mut pl = lb0.clone();
                let f = m2p_batch(isa, p, r, 1.3, gm, &mc, &mut pl);
                let f1 = m2p_only_batch(isa, p, r, 1.3, &mc);
                let mut pl1 = lb0.clone();
                p2l_batch(isa, p, r, gm, &mut pl1);
                assert_eq!(flat(&f1), flat(&f), "{isa:?} p {p}: M2P");
                assert_eq!(flat(&pl1), flat(&pl), "{isa:?} p {p}: P2L");
                got.push([flat(&la), flat(&lb), flat(&f), flat(&pl)]);
            }
            if let [emulated, avx512] = &got[..] {
                assert_eq!(emulated, avx512, "p {p}: the emulation against AVX-512");
            }
        }
    }
}
