//! The lane type of the batched kernels.

/// Lanes per batch: one AVX-512 vector of f64.
pub(crate) const BATCH: usize = 8;
/// One value of each of `BATCH` items (cell pairs, particles).
pub(crate) type Lane8 = [f64; BATCH];

/// Arithmetic of lane-generic code (the FMM's generated batched kernels, `build.rs`).
pub(crate) trait Lanes:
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

/// One lane: the same IEEE operations as each lane of [`F8`] (add, mul, div, sqrt and fused
/// multiply-add), so that tests can run lane-generic code one lane at a time on any CPU and
/// compare its bits.
impl Lanes for f64 {
    fn splat(x: f64) -> Self {
        x
    }
    fn fma(a: Self, b: Self, c: Self) -> Self {
        a.mul_add(b, c)
    }
    fn sqrt(self) -> Self {
        f64::sqrt(self)
    }
    fn recip(self) -> Self {
        1.0 / self
    }
}

/// Eight lanes that load from and store to an array: [`F8`] in AVX-512 code, [`L8`]
/// elsewhere, so that lane-generic code is written once for both builds of a
/// [`super::dispatch!`] function.
pub(crate) trait Lanes8: Lanes {
    fn from_array(x: Lane8) -> Self;
    fn to_array(self) -> Lane8;
}

/// `BATCH` lanes as a plain array, one lane at a time (which the compiler vectorises for
/// the baseline as it can).
#[derive(Clone, Copy)]
pub(crate) struct L8(pub(crate) Lane8);

macro_rules! l8_op {
    ($tr:ident, $f:ident, $op:tt) => {
        impl std::ops::$tr for L8 {
            type Output = Self;
            #[inline(always)]
            fn $f(self, o: Self) -> Self {
                L8(std::array::from_fn(|l| self.0[l] $op o.0[l]))
            }
        }
    };
}
l8_op!(Add, add, +);
l8_op!(Sub, sub, -);
l8_op!(Mul, mul, *);

impl std::ops::Neg for L8 {
    type Output = Self;
    #[inline(always)]
    fn neg(self) -> Self {
        L8(self.0.map(|x| -x))
    }
}

impl Lanes for L8 {
    #[inline(always)]
    fn splat(x: f64) -> Self {
        L8([x; BATCH])
    }
    #[inline(always)]
    fn fma(a: Self, b: Self, c: Self) -> Self {
        L8(std::array::from_fn(|l| a.0[l].mul_add(b.0[l], c.0[l])))
    }
    #[inline(always)]
    fn sqrt(self) -> Self {
        L8(self.0.map(f64::sqrt))
    }
    #[inline(always)]
    fn recip(self) -> Self {
        L8(self.0.map(|x| 1.0 / x))
    }
}

impl Lanes8 for L8 {
    #[inline(always)]
    fn from_array(x: Lane8) -> Self {
        L8(x)
    }
    #[inline(always)]
    fn to_array(self) -> Lane8 {
        self.0
    }
}

impl Lanes8 for F8 {
    #[inline(always)]
    fn from_array(x: Lane8) -> Self {
        F8(x)
    }
    #[inline(always)]
    fn to_array(self) -> Lane8 {
        self.0
    }
}

/// `BATCH` lanes, whose arithmetic is written as AVX-512 intrinsics: built only inside
/// AVX-512 code of [`super::dispatch!`], whose callers checked the CPU. (As plain
/// `[f64; 8]` maps, LLVM's SLP vectoriser took ~190 s of the crate's release build to find
/// the same vector instructions in the FMM's generated straight-line code.)
#[derive(Clone, Copy)]
#[repr(transparent)]
pub(crate) struct F8(pub(crate) Lane8);

impl F8 {
    /// Views lanes as the lane type (same layout: `F8` is `repr(transparent)`).
    #[inline(always)]
    pub(crate) fn slice(x: &[Lane8]) -> &[F8] {
        // SAFETY: F8 is repr(transparent) over Lane8: same size, alignment and validity.
        unsafe { std::slice::from_raw_parts(x.as_ptr().cast(), x.len()) }
    }

    #[inline(always)]
    pub(crate) fn slice_mut(x: &mut [Lane8]) -> &mut [F8] {
        // SAFETY: as in `slice`; the borrow is unique.
        unsafe { std::slice::from_raw_parts_mut(x.as_mut_ptr().cast(), x.len()) }
    }
}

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

/// Off x86-64 (no AVX-512 build, so never run but type-checked): [`L8`]'s arithmetic.
#[cfg(not(target_arch = "x86_64"))]
mod f8_portable {
    use super::{Lanes, F8, L8};

    macro_rules! lane_op {
        ($tr:ident, $f:ident) => {
            impl std::ops::$tr for F8 {
                type Output = Self;
                fn $f(self, o: Self) -> Self {
                    F8(std::ops::$tr::$f(L8(self.0), L8(o.0)).0)
                }
            }
        };
    }
    lane_op!(Add, add);
    lane_op!(Sub, sub);
    lane_op!(Mul, mul);

    impl std::ops::Neg for F8 {
        type Output = Self;
        fn neg(self) -> Self {
            F8((-L8(self.0)).0)
        }
    }

    impl Lanes for F8 {
        fn splat(x: f64) -> Self {
            F8([x; 8])
        }
        fn fma(a: Self, b: Self, c: Self) -> Self {
            F8(L8::fma(L8(a.0), L8(b.0), L8(c.0)).0)
        }
        fn sqrt(self) -> Self {
            F8(L8(self.0).sqrt().0)
        }
        fn recip(self) -> Self {
            F8(L8(self.0).recip().0)
        }
    }
}
