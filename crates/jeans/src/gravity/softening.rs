//! Compact gravitational softening: the potential and force of a point mass smeared out by the
//! Wendland C2 kernel, exactly Newtonian beyond the kernel's support, as in SWIFT (Schaller et
//! al. 2024, MNRAS 530, 2378; its `src/kernel_gravity.h`). The kernel is Wendland's C2
//! function in the normalisation of Dehnen & Aly 2012 (MNRAS 425, 1068).
//!
//! **Convention, stated once:** users give the *Plummer-equivalent* softening `eps`; the kernel
//! has compact support `H = SUPPORT_PER_EPS * eps = 3 eps` (SWIFT's
//! `kernel_gravity_softening_plummer_equivalent`): the softened potential at `r = 0` is then
//! `-G m / eps`, that of a Plummer sphere of scale `eps`.
//!
//! With `q = r / H` and the density `W_C2(r) = 21 / (2 pi H^3) (1 - q)^4 (1 + 4 q)`:
//!
//! * mass inside `r`: `mu(q) = 14 q^3 - 84 q^5 + 140 q^6 - 90 q^7 + 21 q^8`, `mu(1) = 1`;
//! * potential per unit `G m`: `phi = -(1/H) (3 - 7 q^2 + 21 q^4 - 28 q^5 + 15 q^6 - 3 q^7)`
//!   for `q < 1`, `-1/r` beyond;
//! * force factor `f = mu(q) / r^3 = (1/H^3) (14 - 84 q^2 + 140 q^3 - 90 q^4 + 21 q^5)` for
//!   `q < 1`, `1/r^3` beyond, so that the acceleration of `a` due to `b` is
//!   `-G m_b f(r) (x_a - x_b)` and `dphi/dr = r f`.
//!
//! Since `1 - mu(q) = (1 - q)^5 (1 + 5 q + 15 q^2 + 21 q^3)`, `f` and its first four derivatives
//! (and `phi` with its first five) are continuous at `r = H`.
//!
//! Two particles of different softenings interact through the mean of their two kernels
//! ([`pair_potential_and_force`]), the form adaptive softening needs (Price & Monaghan 2007).

/// Softening support per unit Plummer-equivalent softening: `H = SUPPORT_PER_EPS * eps`.
pub const SUPPORT_PER_EPS: f64 = 3.0;

/// `(phi, f)` from both `r` and `r^2`, so that every public entry point evaluates the same
/// floating-point expressions (`sqrt(r * r) == r` exactly in IEEE arithmetic).
#[inline(always)]
fn eval(r: f64, r2: f64, big_h: f64) -> (f64, f64) {
    if r < big_h {
        // Inside the support (never taken for big_h == 0). The polynomials are the closed
        // forms above re-expanded about q = 1 in v = 1 - q: in the monomial basis they cancel
        // catastrophically near q = 1 (coefficients summing to 349 in magnitude for a value of
        // 1), in v every term but the last two adds up.
        let hinv = 1.0 / big_h;
        let v = 1.0 - r * hinv;
        // 3 - 7q^2 + 21q^4 - 28q^5 + 15q^6 - 3q^7
        //   = 1 + v + v^2 + v^3 + v^4 + v^5 - 6 v^6 + 3 v^7
        let p =
            1.0 + v * (1.0 + v * (1.0 + v * (1.0 + v * (1.0 + v * (1.0 + v * (-6.0 + v * 3.0))))));
        // 14 - 84q^2 + 140q^3 - 90q^4 + 21q^5 = 1 + 3v + 6v^2 + 10v^3 + 15v^4 - 21v^5
        let g = 1.0 + v * (3.0 + v * (6.0 + v * (10.0 + v * (15.0 - v * 21.0))));
        (-hinv * p, hinv * hinv * hinv * g)
    } else if r > 0.0 {
        // Exactly Newtonian: the kernel's mass is all inside r. (Unsoftened, the force
        // factor is inf once r^3 underflows, below r ~ 1e-103: Newton's limit.)
        (-1.0 / r, 1.0 / (r2 * r))
    } else {
        // Unsoftened coincident pair (big_h == 0, r == 0): the limit is infinite and its
        // direction undefined; it contributes nothing rather than inf/NaN.
        (0.0, 0.0)
    }
}

/// Potential per unit `G m` at distance `r >= 0` for softening support `big_h = 3 eps`
/// (negative, `-1/r` for `r >= big_h`), finite at `r = 0` where it is `-3/H`.
///
/// `big_h == 0` is no softening: `-1/r`, and 0 for `r == 0` (a coincident unsoftened pair
/// contributes nothing rather than an infinity).
#[inline]
pub fn potential(r: f64, big_h: f64) -> f64 {
    eval(r, r * r, big_h).0
}

/// Force factor `f(r)` such that the acceleration of `a` due to a mass `m` at `x_b` is
/// `-G m f(r) (x_a - x_b)`, `r = |x_a - x_b| >= 0`; `1/r^3` for `r >= big_h`, finite at
/// `r = 0` where it is `14/H^3`.
///
/// `big_h == 0` is no softening: `1/r^3`, and 0 for `r == 0` (a coincident unsoftened pair
/// exerts no force rather than an infinite one of undefined direction).
#[inline]
pub fn force_factor(r: f64, big_h: f64) -> f64 {
    eval(r, r * r, big_h).1
}

/// `(potential, force_factor)` at once from `r2 = r^2`: the hot-loop form, with one square root
/// and, inside the support, no division beyond `1/H` (beyond it, `1/r` and `1/r^3`).
///
/// Bit-identical to [`potential`] and [`force_factor`] at `r` when `r2 == r * r`.
#[inline]
pub fn potential_and_force(r2: f64, big_h: f64) -> (f64, f64) {
    eval(r2.sqrt(), r2, big_h)
}

/// `(phi, f)` of the pair `(a, b)` with softenings `eps_a`, `eps_b`: the mean of the two
/// kernels' values, `phi_ab = [phi(r, H_a) + phi(r, H_b)] / 2` (Price & Monaghan 2007, MNRAS
/// 374, 1347, eq. 17), symmetric in a and b so that the pair's forces stay equal and opposite,
/// and smooth in each softening, which adaptive softening (eps = h) differentiates.
#[inline(always)]
pub fn pair_potential_and_force(r2: f64, eps_a: f64, eps_b: f64) -> (f64, f64) {
    let (ha, hb) = (SUPPORT_PER_EPS * eps_a, SUPPORT_PER_EPS * eps_b);
    if ha == hb {
        return potential_and_force(r2, ha);
    }
    let r = r2.sqrt();
    // Order by support so that (a, b) and (b, a) add the same two numbers in the same order.
    let (lo, hi) = if ha < hb { (ha, hb) } else { (hb, ha) };
    let (p1, f1) = eval(r, r2, lo);
    let (p2, f2) = eval(r, r2, hi);
    (0.5 * (p1 + p2), 0.5 * (f1 + f2))
}

/// `d phi / dH` per unit `G m` at distance `r` for support `big_h` (zero beyond it): with
/// `phi = -P(q)/H`, `dphi/dH = [P(q) + q P'(q)] / H^2`
/// `= (3 - 21 q^2 + 105 q^4 - 168 q^5 + 105 q^6 - 24 q^7) / H^2`, which vanishes at q = 1.
/// The h-derivative of the adaptive softening's Lagrangian (Price & Monaghan 2007, eq. 28).
#[inline]
pub fn potential_dh(r: f64, big_h: f64) -> f64 {
    if !(r < big_h) {
        return 0.0;
    }
    let hinv = 1.0 / big_h;
    potential_dh_polynomial(r * hinv) * hinv * hinv
}

/// `H^2 dphi/dH` at `q = r/H < 1`: the polynomial of [`potential_dh`].
#[inline(always)]
pub fn potential_dh_polynomial(q: f64) -> f64 {
    let q2 = q * q;
    3.0 + q2 * (-21.0 + q2 * (105.0 + q * (-168.0 + q * (105.0 - 24.0 * q))))
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Supports tried: powers of two, and values whose reciprocals round.
    const SUPPORTS: [f64; 5] = [1.0, 0.25, 3.0 * 0.0137, 3.0 * 1.0e-3, 3.0 * 7.3];

    fn rel(a: f64, b: f64) -> f64 {
        if a == b {
            0.0
        } else {
            (a - b).abs() / a.abs().max(b.abs())
        }
    }

    // ---- double-double arithmetic, for a reference free of the cancellation in the closed form.
    #[derive(Clone, Copy)]
    struct Dd(f64, f64);
    fn two_sum(a: f64, b: f64) -> Dd {
        let s = a + b;
        let bb = s - a;
        Dd(s, (a - (s - bb)) + (b - bb))
    }
    fn dd_add(x: Dd, y: Dd) -> Dd {
        let s = two_sum(x.0, y.0);
        two_sum(s.0, s.1 + x.1 + y.1)
    }
    fn dd_mul(x: Dd, y: Dd) -> Dd {
        let p = x.0 * y.0;
        let e = x.0.mul_add(y.0, -p) + (x.0 * y.1 + x.1 * y.0);
        two_sum(p, e)
    }
    fn dd_div_f(x: Dd, y: f64) -> Dd {
        let q1 = x.0 / y;
        let rem = dd_add(x, dd_mul(Dd(-q1, 0.0), Dd(y, 0.0)));
        two_sum(q1, rem.0 / y)
    }
    /// Horner in double-double of `sum_k c[k] q^k`.
    fn dd_poly(c: &[f64], q: Dd) -> Dd {
        let mut p = Dd(0.0, 0.0);
        for &ck in c.iter().rev() {
            p = dd_add(dd_mul(p, q), Dd(ck, 0.0));
        }
        p
    }
    /// The closed forms of the brief, monomial basis in q, coefficients by power.
    const PHI_Q: [f64; 8] = [3.0, 0.0, -7.0, 0.0, 21.0, -28.0, 15.0, -3.0];
    const F_Q: [f64; 6] = [14.0, 0.0, -84.0, 140.0, -90.0, 21.0];
    const MU_Q: [f64; 9] = [0.0, 0.0, 0.0, 14.0, 0.0, -84.0, 140.0, -90.0, 21.0];

    /// `(phi, f)` from the closed forms in double-double from the exact `r` and `H`.
    fn closed_form(r: f64, big_h: f64) -> (f64, f64) {
        let q = dd_div_f(Dd(r, 0.0), big_h);
        let hinv = dd_div_f(Dd(1.0, 0.0), big_h);
        let phi = dd_mul(Dd(-hinv.0, -hinv.1), dd_poly(&PHI_Q, q));
        let h3 = dd_mul(dd_mul(hinv, hinv), hinv);
        let f = dd_mul(h3, dd_poly(&F_Q, q));
        (phi.0 + phi.1, f.0 + f.1)
    }

    /// `int_a^b g` by `n`-point Gauss–Legendre.
    fn integrate(g: impl Fn(f64) -> f64, a: f64, b: f64, n: usize) -> f64 {
        crate::quadrature::composite(g, a, b, 1, &crate::quadrature::gauss_legendre(n))
    }

    /// The Wendland C2 density of unit mass and support `big_h` (Dehnen & Aly 2012, Table 1).
    fn w_c2(r: f64, big_h: f64) -> f64 {
        let q = r / big_h;
        if q >= 1.0 {
            0.0
        } else {
            21.0 / (2.0 * std::f64::consts::PI * big_h.powi(3))
                * (1.0 - q).powi(4)
                * (1.0 + 4.0 * q)
        }
    }

    /// 0 <= r <= H on a grid of 4001 points, against the closed forms evaluated in
    /// double-double. 1e-14 relative: the implementation's own error is a few ulps (1/H, its
    /// cube, q, and a well-conditioned Horner sum — condition number <= 5 in v = 1 - q), i.e.
    /// ~1e-15; 1e-14 leaves room without admitting a wrong coefficient (which shows at 1e-3).
    #[test]
    fn matches_closed_forms_inside_support() {
        let mut worst: f64 = 0.0;
        for &big_h in &SUPPORTS {
            let n = 4000;
            for k in 0..=n {
                let r = big_h * k as f64 / n as f64;
                let (phi_ref, f_ref) = closed_form(r, big_h);
                let (phi, f) = (potential(r, big_h), force_factor(r, big_h));
                worst = worst.max(rel(phi, phi_ref)).max(rel(f, f_ref));
                assert!(
                    rel(phi, phi_ref) < 1e-14,
                    "phi r={r} H={big_h}: {phi} vs {phi_ref}"
                );
                assert!(rel(f, f_ref) < 1e-14, "f r={r} H={big_h}: {f} vs {f_ref}");
                // The r^2 form evaluates the same expressions.
                let (p2, f2) = potential_and_force(r * r, big_h);
                assert_eq!((p2.to_bits(), f2.to_bits()), (phi.to_bits(), f.to_bits()));
            }
        }
        eprintln!("worst relative error vs closed form: {worst:e}");
    }

    /// r >= H: the Newtonian expressions, bit for bit (r = H itself included).
    #[test]
    fn exactly_newtonian_beyond_support() {
        for &big_h in &SUPPORTS {
            for k in 0..=2000 {
                let r = big_h * (1.0 + k as f64 * 0.01);
                assert_eq!(potential(r, big_h).to_bits(), (-1.0 / r).to_bits());
                assert_eq!(
                    force_factor(r, big_h).to_bits(),
                    (1.0 / (r * r * r)).to_bits()
                );
                let r2 = r * r;
                let (p, f) = potential_and_force(r2, big_h);
                assert_eq!(p.to_bits(), (-1.0 / r2.sqrt()).to_bits());
                assert_eq!(f.to_bits(), (1.0 / (r2 * r2.sqrt())).to_bits());
            }
        }
        // No softening at all.
        for &r in &[1e-300, 1e-8, 0.5, 1.0, 3.7, 1e200] {
            assert_eq!(potential(r, 0.0), -1.0 / r);
            assert_eq!(force_factor(r, 0.0), 1.0 / (r * r * r));
        }
    }

    /// Continuity at r = H. phi and f: the largest float below H (inner polynomials) against
    /// the Newtonian value at H, 1e-12 relative (the one-ulp step in r moves f by ~3 ulps).
    /// f': the derivative of the closed form, (1/H^4)(-168 q + 420 q^2 - 360 q^3 + 105 q^4),
    /// equals -3/H^4 at q = 1, 1e-12. And the implementation itself: 1 - mu(q) ~ 42 (1 - q)^5
    /// means its inner f differs from 1/r^3 by ~42 d^5 relatively at q = 1 - d, and phi from
    /// -1/r by ~7 d^6; seeing that scaling (within 20%) shows f, f', ..., f'''' continuous.
    #[test]
    fn continuous_at_support() {
        for &big_h in &SUPPORTS {
            let below = f64::from_bits(big_h.to_bits() - 1);
            assert!(rel(potential(below, big_h), -1.0 / big_h) < 1e-12);
            assert!(rel(force_factor(below, big_h), 1.0 / big_h.powi(3)) < 1e-12);

            let dfdr_inner = |r: f64| {
                let q = r / big_h;
                (-168.0 * q + 420.0 * q * q - 360.0 * q.powi(3) + 105.0 * q.powi(4)) / big_h.powi(4)
            };
            let dfdr_newton = |r: f64| -3.0 / r.powi(4);
            assert!(rel(dfdr_inner(big_h), dfdr_newton(big_h)) < 1e-12);

            for &d in &[0.2, 0.1, 0.05, 0.02] {
                let r = big_h * (1.0 - d);
                let df = force_factor(r, big_h) * r.powi(3) - 1.0; // = mu - 1
                let expect_f = -d.powi(5)
                    * (21.0 * (1.0 - d).powi(3) + 15.0 * (1.0 - d).powi(2) + 5.0 * (1.0 - d) + 1.0);
                assert!(rel(df, expect_f) < 1e-6, "d={d}: {df} vs {expect_f}");
                assert!(df.abs() / (42.0 * d.powi(5)) > 0.3 && df.abs() / (42.0 * d.powi(5)) < 1.2);
                let dp = potential(r, big_h) * r + 1.0; // r (phi - phi_newton)
                let lead = 7.0 * d.powi(6) * (1.0 - d);
                assert!(
                    dp > 0.0 && dp / lead > 0.3 && dp / lead < 1.2,
                    "d={d}: {dp} vs {lead}"
                );
            }
        }
    }

    /// f = (1/r) dphi/dr (the brief's "-(1/r) dphi/dr" has the sign flipped: phi < 0 rises
    /// outward, f > 0) by central differences with step 1e-5 H, for 0.01 H <= r <= 3 H.
    /// 1e-7 relative: truncation ~ (1e-5)^2 phi''' ~ 1e-10, rounding ~ 1e-16 |phi| / (1e-5 H)
    /// against dphi/dr >= 0.14/H^2 at r = 0.01 H, ~ 2e-10.
    #[test]
    fn force_is_potential_gradient() {
        for &big_h in &SUPPORTS {
            let h = 1e-5 * big_h;
            for k in 1..=300 {
                let r = 0.01 * big_h * k as f64;
                let dphi = (potential(r + h, big_h) - potential(r - h, big_h)) / (2.0 * h);
                let f = force_factor(r, big_h);
                assert!(
                    rel(dphi / r, f) < 1e-7,
                    "r={r} H={big_h}: {} vs {f}",
                    dphi / r
                );
            }
        }
    }

    /// mu(q) = int_0^r 4 pi s^2 W_C2(s) ds by 8-point Gauss–Legendre (exact for the degree-7
    /// integrand up to rounding, hence 1e-12), against r^3 f(r); and phi(r) = -1/H -
    /// int_r^H mu(s)/s^2 ds (degree-6 integrand) against the potential.
    #[test]
    fn mass_profile_from_kernel() {
        let mu = |q: f64| MU_Q.iter().rev().fold(0.0, |p, &c| p * q + c);
        assert_eq!(mu(1.0), 1.0);
        for &big_h in &SUPPORTS {
            for k in 1..=200 {
                let r = big_h * k as f64 / 200.0;
                let q = r / big_h;
                let m = integrate(
                    |s| 4.0 * std::f64::consts::PI * s * s * w_c2(s, big_h),
                    0.0,
                    r,
                    8,
                );
                assert!(rel(m, mu(q)) < 1e-12, "q={q}: {m} vs {}", mu(q));
                assert!(rel(m, force_factor(r, big_h) * r.powi(3)) < 1e-12);
                // Potential from the enclosed mass; integrate mu(s)/s^2 written in q to keep the
                // integrand polynomial (mu(q)/q^2 has no pole).
                let tail = integrate(|t| mu(t) / (t * t), q, 1.0, 8) / big_h;
                let phi = -1.0 / big_h - tail;
                assert!(rel(phi, potential(r, big_h)) < 1e-12);
            }
            // All the mass is inside H.
            let m_all = integrate(
                |s| 4.0 * std::f64::consts::PI * s * s * w_c2(s, big_h),
                0.0,
                big_h,
                8,
            );
            assert!(rel(m_all, 1.0) < 1e-13);
        }
    }

    /// r -> 0: finite, -3/H and 14/H^3 (to a couple of ulps: 1/H and its cube round).
    #[test]
    fn finite_at_origin() {
        for &big_h in &SUPPORTS {
            assert!(rel(potential(0.0, big_h), -3.0 / big_h) < 1e-15);
            assert!(rel(force_factor(0.0, big_h), 14.0 / big_h.powi(3)) < 1e-15);
            let (p, f) = potential_and_force(0.0, big_h);
            assert!(rel(p, -3.0 / big_h) < 1e-15 && rel(f, 14.0 / big_h.powi(3)) < 1e-15);
            let (p, f) = potential_and_force(1e-300, big_h);
            assert!(p.is_finite() && f.is_finite());
            // Plummer-equivalent: phi(0) = -G m / eps.
            let eps = big_h / SUPPORT_PER_EPS;
            assert!(rel(potential(0.0, big_h), -1.0 / eps) < 1e-15);
        }
    }

    /// No softening and coincident: zero, not inf or NaN (documented).
    #[test]
    fn unsoftened_coincident_is_zero() {
        assert_eq!(potential(0.0, 0.0), 0.0);
        assert_eq!(force_factor(0.0, 0.0), 0.0);
        assert_eq!(potential_and_force(0.0, 0.0), (0.0, 0.0));
    }

    /// The pair rule is the mean of the two kernels, bit-symmetric in (a, b), the single
    /// kernel for equal softenings, and Newtonian beyond the larger support.
    #[test]
    fn pair_rule_is_the_symmetric_mean() {
        for &(ea, eb) in &[(0.1, 0.3), (0.02, 0.0), (0.5, 0.5)] {
            for k in 0..200 {
                let r = 0.01 * k as f64;
                let (pab, fab) = pair_potential_and_force(r * r, ea, eb);
                let (pba, fba) = pair_potential_and_force(r * r, eb, ea);
                assert_eq!(
                    (pab.to_bits(), fab.to_bits()),
                    (pba.to_bits(), fba.to_bits())
                );
                let (ha, hb) = (SUPPORT_PER_EPS * ea, SUPPORT_PER_EPS * eb);
                let want_p = 0.5 * (potential(r, ha) + potential(r, hb));
                let want_f = 0.5 * (force_factor(r, ha) + force_factor(r, hb));
                if r > 0.0 || (ha > 0.0 && hb > 0.0) {
                    assert!(
                        rel(pab, want_p) < 1e-15 && rel(fab, want_f) < 1e-15,
                        "r {r}"
                    );
                }
                if r >= ha.max(hb) && r > 0.0 {
                    assert!(rel(pab, -1.0 / r) < 1e-15 && rel(fab, 1.0 / (r * r * r)) < 1e-15);
                }
            }
        }
    }

    /// dphi/dH against a central difference of phi in H (1e-7 relative to 3/H^2, the
    /// difference's truncation error at step 1e-5 H), zero at and beyond the support.
    #[test]
    fn potential_dh_is_the_derivative_in_h() {
        for &big_h in &SUPPORTS {
            let dh = 1e-5 * big_h;
            for k in 0..=100 {
                let r = big_h * 1.2 * k as f64 / 100.0;
                let fd = (potential(r, big_h + dh) - potential(r, big_h - dh)) / (2.0 * dh);
                let want = potential_dh(r, big_h);
                assert!(
                    (fd - want).abs() <= 1e-7 * 3.0 / (big_h * big_h),
                    "H {big_h} r {r}: {want} vs {fd}"
                );
                if r >= big_h {
                    assert_eq!(want, 0.0);
                }
            }
        }
    }
}
