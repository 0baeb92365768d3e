//! The Newtonian leaf-pair kernel of the FMM with explicit vector instructions, chosen once at
//! run time: AVX-512 (8 lanes, `1/sqrt` from `vrsqrt14pd` refined by two Newton steps),
//! else AVX2 + FMA (4 lanes), else portable code the compiler vectorises for the baseline.
//! The result differs between the paths by rounding only (a few ulp); on one machine it is
//! the same for every run and thread count.
//!
//! The only module allowed `unsafe`: calling a `#[target_feature]` function after detecting
//! the feature, and unaligned vector loads and stores within the slices' bounds.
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
pub(super) enum Isa {
    Avx512,
    Avx2,
    Portable,
}

/// The best instruction set this CPU has, detected once. The environment variable
/// `JEANS_ISA=portable|avx2|avx512` caps it (to compare the paths in one build).
pub(super) fn isa() -> Isa {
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

/// Adds to `b` the Newtonian attraction of particle `(xi, yi, zi)` of `G m_i = gmi` and
/// returns the attraction of `b` on it, `[a_x, a_y, a_z, phi]` (both per unit G m of the
/// receiver's partner already folded in). `b.x.len()` is a multiple of [`PAD`].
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

#[inline(always)]
fn row_generic<const L: usize>(xi: f64, yi: f64, zi: f64, gmi: f64, b: &mut LeafBuf) -> [f64; 4] {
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

fn row_portable(xi: f64, yi: f64, zi: f64, gmi: f64, b: &mut LeafBuf) -> [f64; 4] {
    row_generic::<4>(xi, yi, zi, gmi, b)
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
    use std::arch::x86_64::*;
    let n = b.x.len();
    let (vx, vy, vz, vg) = (
        _mm512_set1_pd(xi),
        _mm512_set1_pd(yi),
        _mm512_set1_pd(zi),
        _mm512_set1_pd(gmi),
    );
    let (half, three_halves) = (_mm512_set1_pd(0.5), _mm512_set1_pd(1.5));
    let mut ax = _mm512_setzero_pd();
    let mut ay = _mm512_setzero_pd();
    let mut az = _mm512_setzero_pd();
    let mut pot = _mm512_setzero_pd();
    let mut c = 0;
    while c < n {
        // SAFETY: c + 8 <= n for every slice (all have the padded length n).
        let (bx, by, bz, bg) = (
            _mm512_loadu_pd(b.x.as_ptr().add(c)),
            _mm512_loadu_pd(b.y.as_ptr().add(c)),
            _mm512_loadu_pd(b.z.as_ptr().add(c)),
            _mm512_loadu_pd(b.gm.as_ptr().add(c)),
        );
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
    [
        _mm512_reduce_add_pd(ax),
        _mm512_reduce_add_pd(ay),
        _mm512_reduce_add_pd(az),
        _mm512_reduce_add_pd(pot),
    ]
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

/// `BATCH` lanes; `FUSED` chooses `f64::mul_add` (one instruction with FMA, a slow library
/// call without) or a separate multiply and add.
#[derive(Clone, Copy)]
#[repr(transparent)]
pub(super) struct F8<const FUSED: bool>(Lane8);

macro_rules! lane_op {
    ($tr:ident, $f:ident, $op:tt) => {
        impl<const FUSED: bool> std::ops::$tr for F8<FUSED> {
            type Output = Self;
            #[inline(always)]
            fn $f(self, o: Self) -> Self {
                F8(std::array::from_fn(|l| self.0[l] $op o.0[l]))
            }
        }
    };
}
lane_op!(Add, add, +);
lane_op!(Sub, sub, -);
lane_op!(Mul, mul, *);

impl<const FUSED: bool> std::ops::Neg for F8<FUSED> {
    type Output = Self;
    #[inline(always)]
    fn neg(self) -> Self {
        F8(self.0.map(|x| -x))
    }
}

impl<const FUSED: bool> Lanes for F8<FUSED> {
    #[inline(always)]
    fn splat(x: f64) -> Self {
        F8([x; BATCH])
    }
    #[inline(always)]
    fn fma(a: Self, b: Self, c: Self) -> Self {
        if FUSED {
            F8(std::array::from_fn(|l| a.0[l].mul_add(b.0[l], c.0[l])))
        } else {
            F8(std::array::from_fn(|l| a.0[l] * b.0[l] + c.0[l]))
        }
    }
    #[inline(always)]
    fn sqrt(self) -> Self {
        F8(self.0.map(f64::sqrt))
    }
    #[inline(always)]
    fn recip(self) -> Self {
        F8(self.0.map(|x| 1.0 / x))
    }
}

/// Views lanes as the lane type (same layout: `F8` is `repr(transparent)`).
#[inline(always)]
fn lanes<const B: bool>(x: &[Lane8]) -> &[F8<B>] {
    // SAFETY: F8<B> is repr(transparent) over Lane8: same size, alignment and validity.
    unsafe { std::slice::from_raw_parts(x.as_ptr().cast(), x.len()) }
}

#[inline(always)]
fn lanes_mut<const B: bool>(x: &mut [Lane8]) -> &mut [F8<B>] {
    // SAFETY: as in `lanes`; the borrow is unique.
    unsafe { std::slice::from_raw_parts_mut(x.as_mut_ptr().cast(), x.len()) }
}

/// Defines `$name(isa, args)`: the lane-generic `$generic` compiled for AVX-512 or AVX2 (both
/// with FMA) where `isa` says the CPU has it, else the portable build without fused
/// multiply-adds.
macro_rules! lane_dispatch {
    ($(#[$meta:meta])* $name:ident = $generic:ident($($arg:ident: $ty:ty),*) -> $ret:ty) => {
        $(#[$meta])*
        #[allow(clippy::too_many_arguments, clippy::unused_unit)]
        pub(super) fn $name(isa: Isa, $($arg: $ty),*) -> $ret {
            #[cfg(target_arch = "x86_64")]
            #[target_feature(enable = "avx512f,fma")]
            unsafe fn avx512($($arg: $ty),*) -> $ret {
                $generic::<true>($($arg),*)
            }
            #[cfg(target_arch = "x86_64")]
            #[target_feature(enable = "avx2,fma")]
            unsafe fn avx2($($arg: $ty),*) -> $ret {
                $generic::<true>($($arg),*)
            }
            match isa {
                #[cfg(target_arch = "x86_64")]
                // SAFETY: `isa()` returned Avx512 only where the CPU has AVX-512F (and FMA).
                Isa::Avx512 => unsafe { avx512($($arg),*) },
                #[cfg(target_arch = "x86_64")]
                // SAFETY: `isa()` returned Avx2 only where the CPU has AVX2 and FMA.
                Isa::Avx2 => unsafe { avx2($($arg),*) },
                _ => $generic::<false>($($arg),*),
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

#[inline(always)]
fn m2l_batch_generic<const B: bool>(
    p: usize,
    r: [Lane8; 3],
    g: f64,
    ma: &[Lane8],
    mb: &[Lane8],
    la: &mut [Lane8],
    lb: &mut [Lane8],
) {
    super::multipole::m2l_batch_of_order::<F8<B>>(
        p,
        r.map(F8),
        F8::splat(g),
        lanes(ma),
        lanes(mb),
        lanes_mut(la),
        lanes_mut(lb),
    );
}

#[inline(always)]
fn m2p_batch_generic<const B: bool>(
    p: usize,
    r: [Lane8; 3],
    g: f64,
    gm: Lane8,
    mb: &[f64],
    lb: &mut [Lane8],
) -> [Lane8; 4] {
    super::multipole::m2p_batch_of_order::<F8<B>>(
        p,
        r.map(F8),
        F8::splat(g),
        F8(gm),
        mb,
        lanes_mut(lb),
    )
    .map(|v| v.0)
}

#[cfg(test)]
mod tests {
    use super::*;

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
        let mut isas = vec![Isa::Portable];
        if isa() != Isa::Portable {
            isas.push(Isa::Avx2);
        }
        if isa() == Isa::Avx512 {
            isas.push(Isa::Avx512);
        }
        for isa in isas {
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
}
