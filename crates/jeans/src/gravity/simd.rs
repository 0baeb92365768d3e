//! The FMM's vector kernels, the instruction set chosen once at run time ([`isa`]):
//! - the Newtonian leaf-pair kernel: AVX-512 (8 lanes, `1/sqrt` from `vrsqrt14pd` refined by
//!   two Newton steps), AVX2 + FMA (4 lanes, the f32 `rsqrtps` refined by three), else
//!   portable code the compiler vectorises for the baseline; on AVX-512 two source
//!   particles per pass over the sink leaf ([`p2p_rows2`]);
//! - the batched M2L, M2P and L2P (`m2l_batch`, `m2p_batch`, `l2p_batch`; AVX-512 only):
//!   eight cell pairs or particles per call, one per lane, from lane-generic code generated
//!   by `build.rs`, their coefficient rows moved into and out of the lanes by 8x8 register
//!   transposes ([`rows_to_lanes`], [`add_lanes_to_rows`]; the same values and sums as the
//!   scalar loops).
//!
//! The result differs between the paths by rounding only (a few ulp); on one machine it is
//! the same for every run and thread count.
//!
//! With `hydro/simd.rs`, the only modules allowed `unsafe`: calling a `#[target_feature]`
//! function after detecting the feature, and unaligned vector loads and stores within the
//! slices' bounds.
#![allow(unsafe_code)]

/// Sink-side buffers of one leaf, padded to a multiple of [`PAD`] with zero-mass copies of
/// its first particle (finite `r`, no contribution).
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

#[derive(Clone, Copy, PartialEq, Eq, Debug)]
pub(crate) enum Isa {
    Avx512,
    Avx2,
    Portable,
}

/// The best instruction set this CPU has, detected once. The environment variable
/// `JEANS_ISA=portable|avx2|avx512` caps it (to compare the paths in one build).
pub(crate) fn isa() -> Isa {
    static ISA: std::sync::OnceLock<Isa> = std::sync::OnceLock::new();
    *ISA.get_or_init(|| {
        let cap = std::env::var("JEANS_ISA").unwrap_or_default();
        #[cfg(target_arch = "x86_64")]
        {
            if (cap.is_empty() || cap == "avx512") && is_x86_feature_detected!("avx512f") {
                return Isa::Avx512;
            }
            if cap != "portable"
                && is_x86_feature_detected!("avx2")
                && is_x86_feature_detected!("fma")
            {
                return Isa::Avx2;
            }
        }
        let _ = cap;
        Isa::Portable
    })
}

/// Adds to `b`'s accumulators the acceleration and potential due to particle
/// `(xi, yi, zi)` of `G m_i = gmi`, and returns those due to `b` at the particle,
/// `[a_x, a_y, a_z, phi]`. `b.x.len()` is a multiple of [`PAD`].
#[inline]
pub(super) fn p2p_row(isa: Isa, xi: f64, yi: f64, zi: f64, gmi: f64, b: &mut LeafBuf) -> [f64; 4] {
    debug_assert_eq!(b.x.len() % PAD, 0);
    match isa {
        #[cfg(target_arch = "x86_64")]
        // SAFETY: `isa()` returned Avx512 only where the CPU has AVX-512F.
        Isa::Avx512 => unsafe { row_avx512(xi, yi, zi, gmi, b) },
        #[cfg(target_arch = "x86_64")]
        // SAFETY: `isa()` returned Avx2 only where the CPU has AVX2 and FMA.
        Isa::Avx2 => unsafe { row_avx2(xi, yi, zi, gmi, b) },
        _ => row_portable(xi, yi, zi, gmi, b),
    }
}

/// Four lanes in fixed-size arrays, which the compiler turns into SSE2 (or other) vectors.
fn row_portable(xi: f64, yi: f64, zi: f64, gmi: f64, b: &mut LeafBuf) -> [f64; 4] {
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
            ax[l] -= b.gm[j] * fx;
            ay[l] -= b.gm[j] * fy;
            az[l] -= b.gm[j] * fz;
            pot[l] -= b.gm[j] * rinv;
            b.ax[j] += gmi * fx;
            b.ay[j] += gmi * fy;
            b.az[j] += gmi * fz;
            b.pot[j] -= gmi * rinv;
        }
    }
    let sum = |v: [f64; L]| v.iter().sum::<f64>();
    [sum(ax), sum(ay), sum(az), sum(pot)]
}

/// AVX2 has no f64 reciprocal square root: take the f32 one (12 bits) and refine it by
/// three Newton steps (24, 48, then ~1 ulp). r^2 outside [1e-30, 1e30] (beyond f32's range
/// or near it) takes the exact division instead, for the whole group of four.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
unsafe fn row_avx2(xi: f64, yi: f64, zi: f64, gmi: f64, b: &mut LeafBuf) -> [f64; 4] {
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
        // SAFETY: c + 4 <= n for every slice (all have the padded length n, a multiple of 8).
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
        ax = _mm256_fnmadd_pd(bg, fx, ax);
        ay = _mm256_fnmadd_pd(bg, fy, ay);
        az = _mm256_fnmadd_pd(bg, fz, az);
        pot = _mm256_fnmadd_pd(bg, y, pot);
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
        c += 4;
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
unsafe fn row_avx512(xi: f64, yi: f64, zi: f64, gmi: f64, b: &mut LeafBuf) -> [f64; 4] {
    rows_avx512::<1>([[xi, yi, zi, gmi]], b)[0]
}

/// `R` particles `[x, y, z, G m]` against `b` in one pass: `b`'s coordinates are loaded and
/// its accumulators read and written once per `R` rows. Each accumulator takes the rows'
/// terms in row order, so the result equals `R` calls of the one-row kernel bit for bit.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f")]
#[inline]
unsafe fn rows_avx512<const R: usize>(xs: [[f64; 4]; R], b: &mut LeafBuf) -> [[f64; 4]; R] {
    use std::arch::x86_64::*;
    let n = b.x.len();
    let v: [[__m512d; 4]; R] = xs.map(|x| x.map(|c| _mm512_set1_pd(c)));
    let (half, three_halves) = (_mm512_set1_pd(0.5), _mm512_set1_pd(1.5));
    let mut acc = [[_mm512_setzero_pd(); 4]; R];
    let mut c = 0;
    while c < n {
        // SAFETY: c + 8 <= n for every slice (all have the padded length n).
        let (bx, by, bz, bg) = (
            _mm512_loadu_pd(b.x.as_ptr().add(c)),
            _mm512_loadu_pd(b.y.as_ptr().add(c)),
            _mm512_loadu_pd(b.z.as_ptr().add(c)),
            _mm512_loadu_pd(b.gm.as_ptr().add(c)),
        );
        let (pax, pay, paz, pp) = (
            b.ax.as_mut_ptr().add(c),
            b.ay.as_mut_ptr().add(c),
            b.az.as_mut_ptr().add(c),
            b.pot.as_mut_ptr().add(c),
        );
        let mut sink = [
            _mm512_loadu_pd(pax),
            _mm512_loadu_pd(pay),
            _mm512_loadu_pd(paz),
            _mm512_loadu_pd(pp),
        ];
        for r in 0..R {
            let [vx, vy, vz, vg] = v[r];
            let (dx, dy, dz) = (
                _mm512_sub_pd(vx, bx),
                _mm512_sub_pd(vy, by),
                _mm512_sub_pd(vz, bz),
            );
            let r2 = _mm512_fmadd_pd(dx, dx, _mm512_fmadd_pd(dy, dy, _mm512_mul_pd(dz, dz)));
            // 1/sqrt(r2): 14-bit estimate, two Newton steps y <- y (3/2 - r2/2 y^2) to ~1 ulp.
            let hr2 = _mm512_mul_pd(half, r2);
            let mut y = _mm512_rsqrt14_pd(r2);
            y = _mm512_mul_pd(y, _mm512_fnmadd_pd(hr2, _mm512_mul_pd(y, y), three_halves));
            y = _mm512_mul_pd(y, _mm512_fnmadd_pd(hr2, _mm512_mul_pd(y, y), three_halves));
            let f = _mm512_mul_pd(_mm512_mul_pd(y, y), y);
            let (fx, fy, fz) = (
                _mm512_mul_pd(f, dx),
                _mm512_mul_pd(f, dy),
                _mm512_mul_pd(f, dz),
            );
            let a = &mut acc[r];
            a[0] = _mm512_fnmadd_pd(bg, fx, a[0]);
            a[1] = _mm512_fnmadd_pd(bg, fy, a[1]);
            a[2] = _mm512_fnmadd_pd(bg, fz, a[2]);
            a[3] = _mm512_fnmadd_pd(bg, y, a[3]);
            sink[0] = _mm512_fmadd_pd(vg, fx, sink[0]);
            sink[1] = _mm512_fmadd_pd(vg, fy, sink[1]);
            sink[2] = _mm512_fmadd_pd(vg, fz, sink[2]);
            sink[3] = _mm512_fnmadd_pd(vg, y, sink[3]);
        }
        _mm512_storeu_pd(pax, sink[0]);
        _mm512_storeu_pd(pay, sink[1]);
        _mm512_storeu_pd(paz, sink[2]);
        _mm512_storeu_pd(pp, sink[3]);
        c += 8;
    }
    acc.map(|a| a.map(|v| _mm512_reduce_add_pd(v)))
}

/// Two rows of [`p2p_row`] at once (`[x, y, z, G m]` each), equal to two calls bit for bit;
/// fused on AVX-512, where it halves the sink buffer's loads and stores.
#[inline]
pub(super) fn p2p_rows2(isa: Isa, xs: [[f64; 4]; 2], b: &mut LeafBuf) -> [[f64; 4]; 2] {
    debug_assert_eq!(b.x.len() % PAD, 0);
    #[cfg(target_arch = "x86_64")]
    if isa == Isa::Avx512 {
        // SAFETY: `isa()` returned Avx512 only where the CPU has AVX-512F.
        return unsafe { rows_avx512::<2>(xs, b) };
    }
    xs.map(|[x, y, z, g]| p2p_row(isa, x, y, z, g, b))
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
    debug_assert!(nb <= 64 && b.x.len().is_multiple_of(PAD) && h2.len() == b.x.len());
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

/// Cell pairs per batched M2L.
pub(super) const BATCH: usize = 8;
/// One coefficient of `BATCH` cell pairs.
pub(super) type Lane8 = [f64; BATCH];

/// Arithmetic of the generated batched kernels (`m2l_batch_{p}` in `build.rs`).
pub(super) trait Lanes:
    Copy
    + std::ops::Add<Output = Self>
    + std::ops::Sub<Output = Self>
    + std::ops::Mul<Output = Self>
    + std::ops::Neg<Output = Self>
{
    fn splat(x: f64) -> Self;
    /// `a * b + c`, fused where the instruction set has it.
    fn fma(a: Self, b: Self, c: Self) -> Self;
    fn sqrt(self) -> Self;
    fn recip(self) -> Self;
}

/// `BATCH` lanes, whose arithmetic is written as AVX-512 intrinsics: built only inside
/// the AVX-512 kernels of [`lane_dispatch`], whose callers checked the CPU. (As plain
/// `[f64; 8]` maps, LLVM's SLP vectoriser took ~190 s of the crate's release build to
/// find the same vector instructions in the generated straight-line code.)
#[derive(Clone, Copy)]
#[repr(transparent)]
pub(super) struct F8(Lane8);

#[cfg(target_arch = "x86_64")]
mod f8_avx512 {
    use super::{Lanes, F8};
    use std::arch::x86_64::*;
    use std::mem::transmute;

    // SAFETY (every block below): an F8 exists only inside the AVX-512 kernels, reached
    // after `isa()` found AVX-512F and FMA; `__m512d` and `[f64; 8]` are both 64 plain bytes.
    #[inline(always)]
    fn v(x: F8) -> __m512d {
        unsafe { transmute::<[f64; 8], __m512d>(x.0) }
    }
    #[inline(always)]
    fn f8(x: __m512d) -> F8 {
        F8(unsafe { transmute::<__m512d, [f64; 8]>(x) })
    }

    macro_rules! lane_op {
        ($tr:ident, $f:ident, $intrinsic:ident) => {
            impl std::ops::$tr for F8 {
                type Output = Self;
                #[inline(always)]
                fn $f(self, o: Self) -> Self {
                    f8(unsafe { $intrinsic(v(self), v(o)) })
                }
            }
        };
    }
    lane_op!(Add, add, _mm512_add_pd);
    lane_op!(Sub, sub, _mm512_sub_pd);
    lane_op!(Mul, mul, _mm512_mul_pd);

    impl std::ops::Neg for F8 {
        type Output = Self;
        /// The sign bit flipped, as `-x` does (not `0 - x`, which differs at zero).
        #[inline(always)]
        fn neg(self) -> Self {
            f8(unsafe {
                _mm512_castsi512_pd(_mm512_xor_si512(
                    _mm512_castpd_si512(v(self)),
                    _mm512_set1_epi64(i64::MIN),
                ))
            })
        }
    }

    impl Lanes for F8 {
        #[inline(always)]
        fn splat(x: f64) -> Self {
            F8([x; 8])
        }
        #[inline(always)]
        fn fma(a: Self, b: Self, c: Self) -> Self {
            f8(unsafe { _mm512_fmadd_pd(v(a), v(b), v(c)) })
        }
        #[inline(always)]
        fn sqrt(self) -> Self {
            f8(unsafe { _mm512_sqrt_pd(v(self)) })
        }
        #[inline(always)]
        fn recip(self) -> Self {
            f8(unsafe { _mm512_div_pd(_mm512_set1_pd(1.0), v(self)) })
        }
    }
}

/// Views lanes as the lane type (same layout: `F8` is `repr(transparent)`).
#[cfg(target_arch = "x86_64")]
#[inline(always)]
fn lanes(x: &[Lane8]) -> &[F8] {
    // SAFETY: F8 is repr(transparent) over Lane8: same size, alignment and validity.
    unsafe { std::slice::from_raw_parts(x.as_ptr().cast(), x.len()) }
}

#[cfg(target_arch = "x86_64")]
#[inline(always)]
fn lanes_mut(x: &mut [Lane8]) -> &mut [F8] {
    // SAFETY: as in `lanes`; the borrow is unique.
    unsafe { std::slice::from_raw_parts_mut(x.as_mut_ptr().cast(), x.len()) }
}

/// Defines `$name(isa, args)`: the lane-generic `$generic` compiled for AVX-512 with FMA.
/// The FMM batches only there (on AVX2 and in portable code the eight lanes spill and one
/// pair at a time is faster, `FmmWalk::flush_m2l`), so no other build of these kernels is
/// made: each costs minutes of LLVM's SLP vectoriser (the three builds were ~480 s of a
/// ~580 s release build of this crate, `-Z llvm-time-trace`).
macro_rules! lane_dispatch {
    ($(#[$meta:meta])* $name:ident = $generic:ident($($arg:ident: $ty:ty),*) -> $ret:ty) => {
        $(#[$meta])*
        ///
        /// Only for `isa == Isa::Avx512` (panics otherwise: an internal misuse).
        #[allow(clippy::too_many_arguments, clippy::unused_unit)]
        pub(super) fn $name(isa: Isa, $($arg: $ty),*) -> $ret {
            #[cfg(target_arch = "x86_64")]
            #[target_feature(enable = "avx512f,fma")]
            unsafe fn avx512($($arg: $ty),*) -> $ret {
                $generic($($arg),*)
            }
            match isa {
                #[cfg(target_arch = "x86_64")]
                // SAFETY: `isa()` returned Avx512 only where the CPU has AVX-512F (and FMA).
                Isa::Avx512 => unsafe { avx512($($arg),*) },
                _ => panic!(concat!(stringify!($name), " is built for AVX-512 only")),
            }
        }
    };
}

lane_dispatch! {
    /// `BATCH` mutual M2Ls at order `p` (lane l: separation `r[.][l]`, reduced multipoles
    /// `ma[.][l]`, `mb[.][l]`); writes each pair's contributions to `la`, `lb` (k_z <= 1).
    m2l_batch = m2l_batch_generic(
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
    /// `BATCH` particle-cell interactions with one cell (lane l: particle at `z_B + r[.][l]`
    /// of `G m = gm[l]`; zero for unused lanes): each particle's `[phi, a_x, a_y, a_z]`, and
    /// each lane's P2L added to `lb`.
    m2p_batch = m2p_batch_generic(
        p: usize,
        r: [Lane8; 3],
        g: f64,
        gm: Lane8,
        mb: &[f64],
        lb: &mut [Lane8]
    ) -> [Lane8; 4]
}

lane_dispatch! {
    /// The local expansion `l` (full layout) at `BATCH` particles (lane l at offset
    /// `x[.][l]` from its centre): each particle's `[phi, a_x, a_y, a_z]`, the same bits as
    /// one `l2p` per particle.
    l2p_batch = l2p_batch_generic(p: usize, l: &[f64], x: [Lane8; 3]) -> [Lane8; 4]
}

#[cfg(target_arch = "x86_64")]
#[inline(always)]
fn l2p_batch_generic(p: usize, l: &[f64], x: [Lane8; 3]) -> [Lane8; 4] {
    super::multipole::l2p_batch_of_order::<F8>(p, l, x.map(F8)).map(|v| v.0)
}

#[cfg(target_arch = "x86_64")]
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
        lanes(ma),
        lanes(mb),
        lanes_mut(la),
        lanes_mut(lb),
    );
}

#[cfg(target_arch = "x86_64")]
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
        lanes_mut(lb),
    )
    .map(|v| v.0)
}

/// Gathers `BATCH` coefficient rows into lanes for the batched kernels:
/// `out[n][l] = src[at[l] + n]` for `n < out.len()`. Every `at[l] + out.len()` must lie
/// within `src` (checked). On AVX-512, eight rows at a time by an 8x8 register transpose
/// instead of 64 scalar loads and stores; the values moved are the same on every path.
pub(super) fn rows_to_lanes(isa: Isa, src: &[f64], at: &[usize; BATCH], out: &mut [Lane8]) {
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
pub(super) fn add_lanes_to_rows(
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
        unsafe { add_lanes_to_rows_avx512(lanes, at, len, dst) };
        n0 = nc / 8 * 8;
    }
    let _ = isa;
    for l in 0..len {
        for (n, v) in lanes.iter().enumerate().skip(n0) {
            dst[at[l] + n] += v[l];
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
unsafe fn add_lanes_to_rows_avx512(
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
            _mm512_storeu_pd(d, _mm512_add_pd(_mm512_loadu_pd(d), c));
        }
        n0 += 8;
    }
}

/// Every instruction set this CPU can run, for tests that compare the paths.
#[cfg(test)]
pub(super) fn available_isas() -> Vec<Isa> {
    let mut isas = vec![Isa::Portable];
    if isa() != Isa::Portable {
        isas.push(Isa::Avx2);
    }
    if isa() == Isa::Avx512 {
        isas.push(Isa::Avx512);
    }
    isas
}

#[cfg(test)]
mod tests {
    use super::*;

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

    /// The lane transposes move exactly the values the scalar loops move, repeated rows
    /// adding in lane order, for a coefficient count with a remainder (49 = 6 x 8 + 1) and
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
}
