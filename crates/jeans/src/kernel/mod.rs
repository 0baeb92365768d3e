//! SPH smoothing kernels (Monaghan 1992 §2; Dehnen & Aly 2012 for the Wendland functions).
//!
//! **Convention, stated once:** every kernel has compact support of radius `H = 2h`, where `h`
//! is the smoothing length that the particles carry. A kernel is written as
//! `W(r, h) = C / H^3 * f(q)` with `q = r / H` in `[0, 1]` and `f(0) > 0 = f(1)`;
//! `C` normalises `W` to unit integral in 3D. SWIFT's files use `H = gamma_K h_swift`, GADGET's
//! store `H` itself; the snapshot writer converts.
//!
//! The hot loops are generic over [`Kernel`] so that each kernel monomorphises.

/// Ratio of support radius to smoothing length, `H = SUPPORT * h`.
pub const SUPPORT: f64 = 2.0;

/// A 3D SPH kernel of compact support `H = 2h`.
pub trait Kernel: Copy + Send + Sync + Default + std::fmt::Debug + 'static {
    /// Name used in parameter files.
    const NAME: &'static str;
    /// Normalisation `C` of `W = C/H^3 f(q)`.
    const NORM: f64;
    /// `f(q)` for `q = r/H`, zero for `q >= 1`.
    fn f(q: f64) -> f64;
    /// `f'(q) / q`, finite at `q = 0`, zero for `q >= 1`.
    fn df_over_q(q: f64) -> f64;
    /// `f'(q)`.
    #[inline(always)]
    fn df(q: f64) -> f64 {
        q * Self::df_over_q(q)
    }

    /// `W(r, h)`.
    #[inline(always)]
    fn w(r: f64, h: f64) -> f64 {
        let hinv = 1.0 / (SUPPORT * h);
        Self::NORM * hinv * hinv * hinv * Self::f(r * hinv)
    }

    /// `(1/r) dW/dr`, so that `grad_a W_ab = (r_a - r_b) * grad_over_r`; finite at r = 0.
    #[inline(always)]
    fn grad_over_r(r: f64, h: f64) -> f64 {
        Self::grad_over_r_hinv(r, 1.0 / (SUPPORT * h))
    }

    /// [`Self::grad_over_r`] given `hinv = 1/H = 1/(SUPPORT h)`, for loops that reuse it.
    #[inline(always)]
    fn grad_over_r_hinv(r: f64, hinv: f64) -> f64 {
        let h2 = hinv * hinv;
        Self::NORM * h2 * h2 * hinv * Self::df_over_q(r * hinv)
    }

    /// [`Self::grad_over_r_hinv`] given also `rinv = 1/r` and `hsup = 1/hinv = SUPPORT h`,
    /// for pair loops that have them: kernels whose `f'(q)/q` divides by `q` (the cubic
    /// spline) multiply instead, which may differ from it by rounding.
    #[inline(always)]
    fn grad_over_r_rinv(r: f64, rinv: f64, hinv: f64, hsup: f64) -> f64 {
        let _ = (rinv, hsup);
        Self::grad_over_r_hinv(r, hinv)
    }

    /// `dW/dr`.
    #[inline(always)]
    fn dw_dr(r: f64, h: f64) -> f64 {
        r * Self::grad_over_r(r, h)
    }

    /// `dW/dh` at fixed r: `-SUPPORT * C/H^4 (3 f + q f')`.
    #[inline(always)]
    fn dw_dh(r: f64, h: f64) -> f64 {
        let hinv = 1.0 / (SUPPORT * h);
        let q = r * hinv;
        let h2 = hinv * hinv;
        -SUPPORT * Self::NORM * h2 * h2 * (3.0 * Self::f(q) + q * Self::df(q))
    }

    /// `(W, dW/dh, (1/r) dW/dr)` at once, sharing `q` and the kernel's branch.
    #[inline(always)]
    fn w_dwdh_grad(r: f64, h: f64) -> (f64, f64, f64) {
        Self::w_dwdh_grad_hinv(r, 1.0 / (SUPPORT * h))
    }

    /// [`Self::w_dwdh_grad`] given `hinv = 1/(SUPPORT h)`.
    #[inline(always)]
    fn w_dwdh_grad_hinv(r: f64, hinv: f64) -> (f64, f64, f64) {
        let q = r * hinv;
        let h2 = hinv * hinv;
        let f = Self::f(q);
        let dfq = Self::df_over_q(q);
        let c = Self::NORM * h2 * hinv;
        (
            c * f,
            -SUPPORT * c * hinv * (3.0 * f + q * q * dfq),
            c * h2 * dfq,
        )
    }

    /// Expected number of neighbours inside the support for `h = eta (m/rho)^(1/3)`.
    fn neighbours_for_eta(eta: f64) -> f64 {
        4.0 / 3.0 * std::f64::consts::PI * (SUPPORT * eta).powi(3)
    }
}

/// `(x)_+ = max(x, 0)` as a select (0 for NaN), which vectorises on plain SSE2 where
/// `f64::max`'s NaN rules cost enough for the compiler to keep the neighbour loops scalar.
#[inline(always)]
fn plus(x: f64) -> f64 {
    if x > 0.0 {
        x
    } else {
        0.0
    }
}

/// Cubic spline M4 (Monaghan & Lattanzio 1985; Monaghan 1992 eq. 2.6), `u = r/h = 2q`:
/// `1 - 3/2 u^2 + 3/4 u^3` for `u < 1`, `(2 - u)^3 / 4` for `1 <= u < 2`, times `1/(pi h^3)`.
#[derive(Clone, Copy, Debug, Default)]
pub struct CubicSpline;

impl Kernel for CubicSpline {
    const NAME: &'static str = "cubic_spline";
    // 1/(pi h^3) = 8/(pi H^3)
    const NORM: f64 = 8.0 / std::f64::consts::PI;
    // Both pieces evaluated and one selected, with t = (2-u)_+ zero outside the support:
    // no branch, so the neighbour loops vectorise and do not mispredict on r < h.
    #[inline(always)]
    fn f(q: f64) -> f64 {
        let u = 2.0 * q;
        let t = plus(2.0 - u);
        let inner = 1.0 - 1.5 * u * u + 0.75 * u * u * u;
        let outer = 0.25 * t * t * t;
        if u < 1.0 {
            inner
        } else {
            outer
        }
    }
    #[inline(always)]
    fn df_over_q(q: f64) -> f64 {
        // d/dq f(2q) = 2 f_u'(u); divided by q = u/2 gives 4 f_u'(u)/u.
        let u = 2.0 * q;
        let t = plus(2.0 - u);
        let inner = 4.0 * (-3.0 + 2.25 * u);
        // u >= 1 wherever this piece is selected; 0 - x keeps +0 outside the support.
        let outer = 0.0 - 4.0 * (0.75 * t * t) / u;
        if u < 1.0 {
            inner
        } else {
            outer
        }
    }
    /// `1/u = hsup rinv / 2` replaces the division of the outer piece.
    #[inline(always)]
    fn grad_over_r_rinv(r: f64, rinv: f64, hinv: f64, hsup: f64) -> f64 {
        let h2 = hinv * hinv;
        let u = 2.0 * (r * hinv);
        let t = plus(2.0 - u);
        let inner = 4.0 * (-3.0 + 2.25 * u);
        let outer = 0.0 - 4.0 * (0.75 * t * t) * (0.5 * hsup * rinv);
        let dfq = if u < 1.0 { inner } else { outer };
        Self::NORM * h2 * h2 * hinv * dfq
    }
    /// `f'(q) = 2 f_u'(u)` directly, without the division of `q * df_over_q`.
    #[inline(always)]
    fn df(q: f64) -> f64 {
        let u = 2.0 * q;
        let t = plus(2.0 - u);
        let inner = 2.0 * (-3.0 * u + 2.25 * u * u);
        let outer = 0.0 - 2.0 * (0.75 * t * t);
        if u < 1.0 {
            inner
        } else {
            outer
        }
    }
}

/// Wendland C2 in 3D (Dehnen & Aly 2012, Table 1): `21/(2 pi) (1-q)^4 (1+4q)`.
#[derive(Clone, Copy, Debug, Default)]
pub struct WendlandC2;

impl Kernel for WendlandC2 {
    const NAME: &'static str = "wendland_c2";
    const NORM: f64 = 21.0 / (2.0 * std::f64::consts::PI);
    // t = (1-q)_+ makes the functions vanish outside the support without a branch.
    #[inline(always)]
    fn f(q: f64) -> f64 {
        let t = plus(1.0 - q);
        let t2 = t * t;
        t2 * t2 * (1.0 + 4.0 * q)
    }
    #[inline(always)]
    fn df_over_q(q: f64) -> f64 {
        let t = plus(1.0 - q);
        -20.0 * t * t * t
    }
}

/// Wendland C4 in 3D (Dehnen & Aly 2012, Table 1): `495/(32 pi) (1-q)^6 (1+6q+35/3 q^2)`.
#[derive(Clone, Copy, Debug, Default)]
pub struct WendlandC4;

impl Kernel for WendlandC4 {
    const NAME: &'static str = "wendland_c4";
    const NORM: f64 = 495.0 / (32.0 * std::f64::consts::PI);
    #[inline(always)]
    fn f(q: f64) -> f64 {
        let t = plus(1.0 - q);
        let t2 = t * t;
        t2 * t2 * t2 * (1.0 + 6.0 * q + 35.0 / 3.0 * q * q)
    }
    #[inline(always)]
    fn df_over_q(q: f64) -> f64 {
        // f' = -(56/3) q (1-q)^5 (1+5q)
        let t = plus(1.0 - q);
        let t2 = t * t;
        -56.0 / 3.0 * t2 * t2 * t * (1.0 + 5.0 * q)
    }
}

/// Wendland C6 in 3D (Dehnen & Aly 2012, Table 1): `1365/(64 pi) (1-q)^8 (1+8q+25q^2+32q^3)`.
#[derive(Clone, Copy, Debug, Default)]
pub struct WendlandC6;

impl Kernel for WendlandC6 {
    const NAME: &'static str = "wendland_c6";
    const NORM: f64 = 1365.0 / (64.0 * std::f64::consts::PI);
    #[inline(always)]
    fn f(q: f64) -> f64 {
        let t = plus(1.0 - q);
        let t2 = t * t;
        let t4 = t2 * t2;
        t4 * t4 * (1.0 + 8.0 * q + 25.0 * q * q + 32.0 * q * q * q)
    }
    #[inline(always)]
    fn df_over_q(q: f64) -> f64 {
        // f' = -22 q (1-q)^7 (1 + 7q + 16 q^2)
        let t = plus(1.0 - q);
        let t2 = t * t;
        let t4 = t2 * t2;
        -22.0 * t4 * t2 * t * (1.0 + 7.0 * q + 16.0 * q * q)
    }
}

/// The kernel chosen at run time; the simulation dispatches once per stage to a generic loop.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Default)]
pub enum KernelKind {
    CubicSpline,
    #[default]
    WendlandC2,
    WendlandC4,
    WendlandC6,
}

impl KernelKind {
    pub const ALL: [KernelKind; 4] = [
        KernelKind::CubicSpline,
        KernelKind::WendlandC2,
        KernelKind::WendlandC4,
        KernelKind::WendlandC6,
    ];

    pub const fn name(self) -> &'static str {
        match self {
            KernelKind::CubicSpline => CubicSpline::NAME,
            KernelKind::WendlandC2 => WendlandC2::NAME,
            KernelKind::WendlandC4 => WendlandC4::NAME,
            KernelKind::WendlandC6 => WendlandC6::NAME,
        }
    }

    pub fn from_name(name: &str) -> Option<Self> {
        Self::ALL.into_iter().find(|k| k.name() == name)
    }

    /// Default `eta` of `h = eta (m/rho)^(1/3)`: 1.2 (58 neighbours) for M4; more for the
    /// Wendland kernels, whose wider shape needs more neighbours for the same density error
    /// (Dehnen & Aly 2012 §4; measured on a lattice: C2 at 1.3 (74 neighbours), C4 at 1.4 (92)
    /// and C6 at 1.5 (113) reach 0.2% with the bias correction).
    pub fn default_eta(self) -> f64 {
        match self {
            KernelKind::CubicSpline => 1.2,
            KernelKind::WendlandC2 => 1.3,
            KernelKind::WendlandC4 => 1.4,
            KernelKind::WendlandC6 => 1.5,
        }
    }

    /// `W(r, h)` through the run-time choice (not for hot loops).
    pub fn w(self, r: f64, h: f64) -> f64 {
        with_kernel!(self, K, K::w(r, h))
    }
}

/// Runs `$body` with the type alias `$k` bound to the kernel type of `$kind`.
#[macro_export]
macro_rules! with_kernel {
    ($kind:expr, $k:ident, $body:expr) => {
        match $kind {
            $crate::kernel::KernelKind::CubicSpline => {
                type $k = $crate::kernel::CubicSpline;
                $body
            }
            $crate::kernel::KernelKind::WendlandC2 => {
                type $k = $crate::kernel::WendlandC2;
                $body
            }
            $crate::kernel::KernelKind::WendlandC4 => {
                type $k = $crate::kernel::WendlandC4;
                $body
            }
            $crate::kernel::KernelKind::WendlandC6 => {
                type $k = $crate::kernel::WendlandC6;
                $body
            }
        }
    };
}
pub use with_kernel;

#[cfg(test)]
mod tests {
    use super::*;

    /// 3D normalisation by 16-point Gauss–Legendre on 64 sub-intervals of [0, H]: the
    /// integrand is piecewise polynomial of degree <= 13 with a knot at H/2 (cubic spline),
    /// so the rule is exact up to round-off; 1e-6 is the bound and leaves no room for
    /// a wrong constant (a wrong C changes the integral at the 1e-2 level or more).
    fn normalisation<K: Kernel>() -> f64 {
        use crate::quadrature::{composite, gauss_legendre};
        let h = 0.37;
        let w = |r: f64| 4.0 * std::f64::consts::PI * r * r * K::w(r, h);
        composite(w, 0.0, SUPPORT * h, 64, &gauss_legendre(16))
    }

    fn check_kernel<K: Kernel>() {
        let norm = normalisation::<K>();
        assert!((norm - 1.0).abs() < 1e-6, "{}: integral {norm}", K::NAME);
        assert_eq!(K::f(1.0), 0.0);
        assert_eq!(K::w(2.0, 1.0), 0.0);
        let h = 0.8;
        // Central differences with step 1e-6 have truncation error ~1e-12 * W''' and
        // round-off ~1e-16/1e-6 relative: 1e-6 relative to the peak slope separates a right
        // derivative from any wrong coefficient.
        let eps = 1e-6;
        let scale_r = K::NORM / (SUPPORT * h).powi(4);
        for i in 1..200 {
            let r = 1.6 * i as f64 / 200.0 - 1e-3;
            let fd_r = (K::w(r + eps, h) - K::w(r - eps, h)) / (2.0 * eps);
            assert!(
                (fd_r - K::dw_dr(r, h)).abs() < 1e-6 * scale_r * 10.0,
                "{} dW/dr at r={r}: fd {fd_r} analytic {}",
                K::NAME,
                K::dw_dr(r, h)
            );
            let fd_h = (K::w(r, h + eps) - K::w(r, h - eps)) / (2.0 * eps);
            assert!(
                (fd_h - K::dw_dh(r, h)).abs() < 1e-6 * scale_r * 10.0,
                "{} dW/dh at r={r}: fd {fd_h} analytic {}",
                K::NAME,
                K::dw_dh(r, h)
            );
        }
        for i in 0..50 {
            let r = 1.7 * i as f64 / 50.0;
            let (w, dh, g) = K::w_dwdh_grad(r, h);
            let close = |a: f64, b: f64| (a - b).abs() <= 1e-13 * (a.abs() + b.abs()) + 1e-300;
            assert!(
                close(w, K::w(r, h)) && close(dh, K::dw_dh(r, h)) && close(g, K::grad_over_r(r, h)),
                "{} fused evaluation at r={r}",
                K::NAME
            );
        }
        // The pair loops' form with 1/r and H given agrees to rounding.
        for i in 1..100 {
            let r = 1.7 * i as f64 / 100.0;
            let (hinv, hsup) = (1.0 / (SUPPORT * h), SUPPORT * h);
            let (a, b) = (
                K::grad_over_r_rinv(r, 1.0 / r, hinv, hsup),
                K::grad_over_r_hinv(r, hinv),
            );
            assert!(
                (a - b).abs() <= 1e-14 * b.abs(),
                "{} grad_over_r_rinv at r={r}: {a} vs {b}",
                K::NAME
            );
        }
        // The finite limit of (1/r) dW/dr at r -> 0 matches a tiny r.
        let g0 = K::grad_over_r(0.0, h);
        let g1 = K::dw_dr(1e-9, h) / 1e-9;
        assert!((g0 - g1).abs() <= 1e-6 * g0.abs());
    }

    #[test]
    fn cubic_spline() {
        check_kernel::<CubicSpline>();
        // Classic value: W(0, h) = 1/(pi h^3).
        assert!((CubicSpline::w(0.0, 1.0) - 1.0 / std::f64::consts::PI).abs() < 1e-15);
    }

    #[test]
    fn wendland_c2() {
        check_kernel::<WendlandC2>();
    }

    #[test]
    fn wendland_c4() {
        check_kernel::<WendlandC4>();
    }

    #[test]
    fn wendland_c6() {
        check_kernel::<WendlandC6>();
    }

    #[test]
    fn names_round_trip() {
        for k in KernelKind::ALL {
            assert_eq!(KernelKind::from_name(k.name()), Some(k));
        }
        // eta = 1.2 with support 2h: the classic ~58 neighbours.
        assert!((CubicSpline::neighbours_for_eta(1.2) - 57.9).abs() < 0.1);
    }
}
