//! The expansion-wave collapse of the singular isothermal sphere (Shu 1977, ApJ 214, 488).
//!
//! The singular isothermal sphere (SIS), `rho = c_s^2 / (2 pi G r^2)`, is in hydrostatic
//! equilibrium everywhere but at its centre. Once the centre gives way (at t = 0), the
//! collapse is self-similar in `x = r / (c_s t)`, with `rho = alpha(x) / (4 pi G t^2)`,
//! radial velocity `u = c_s v(x)` and mass inside r `M = (c_s^3 t / G) m(x)`, where
//! (Shu 1977, eqs. 11, 12 and 10)
//! ```text
//!   [(x - v)^2 - 1] dv/dx          = [alpha (x - v) - 2/x] (x - v)
//!   [(x - v)^2 - 1] (1/alpha) dalpha/dx = [alpha - (2/x)(x - v)] (x - v)
//!   m = x^2 alpha (x - v)
//! ```
//! The expansion-wave solution is the static SIS (`alpha = 2/x^2`, `v = 0`, `m = 2x`) for
//! `x >= 1`; inside the wave front `r = c_s t` the gas falls in, and at the centre a point
//! mass `m_0 c_s^3 t / G` grows at the constant rate `m_0 c_s^3 / G`, `m_0 = 0.975`
//! (Shu 1977, eq. 25 and table 2). Near the centre the infall is free fall onto it:
//! `v -> -(2 m_0 / x)^(1/2)`, `alpha -> (m_0 / (2 x^3))^(1/2)` (eq. 23).
//!
//! The solution leaves the SIS at the critical point x = 1, where both sides of the
//! equations vanish. It is started just inside from its expansion in `e = 1 - x`,
//! `v = -e - e^2/2`, `alpha = 2 + 2e + 2e^2` (derived here by putting the series into the
//! equations: at order `e^2` it fixes alpha's `e^2` term, at order `e^3` it leaves the SIS
//! branch's `v`'s `e^2` coefficient 0 or this one, -1/2; the terms left out are `O(e^3)`),
//! and integrated inward by fourth-order Runge-Kutta with steps `STEP x (1 - x)`, small
//! near x = 1 where the equations' two sides are both `O(e^2)`.

/// Where the integration starts, `x = 1 - START`: the series' error there shifts `m_0` by
/// ~3e-6 (measured: 0.975394, 0.975466 and 0.975469 from 0.03, 0.01 and 0.003).
const START: f64 = 0.01;

/// The step factor: `dx = STEP x min(1 - x, 1)`. At 1e-3 `m_0` is the same to 1e-10 as at
/// 3e-4; at 1e-2 the start, where the slopes are ratios of `O(e^2)` terms, still holds.
const STEP: f64 = 1e-3;

/// The innermost x tabulated; below it the free-fall asymptotes are used.
const X_MIN: f64 = 1e-5;

/// The expansion-wave solution, tabulated from x = 1 inward to [`X_MIN`].
#[derive(Clone, Debug)]
pub struct ExpansionWave {
    /// Decreasing x, and v and alpha there.
    x: Vec<f64>,
    v: Vec<f64>,
    alpha: Vec<f64>,
    /// The central point mass's reduced rate, `m(x)` at `x -> 0`.
    m0: f64,
}

impl Default for ExpansionWave {
    fn default() -> Self {
        Self::new()
    }
}

impl ExpansionWave {
    pub fn new() -> Self {
        let rhs = |x: f64, y: [f64; 2]| {
            let (v, a) = (y[0], y[1]);
            let w = x - v;
            let d = w * w - 1.0;
            [(a * w - 2.0 / x) * w / d, a * (a - 2.0 / x * w) * w / d]
        };
        let e = START;
        let (mut x, mut y) = (1.0 - e, [-e - 0.5 * e * e, 2.0 + 2.0 * e + 2.0 * e * e]);
        let (mut xs, mut vs, mut als) = (vec![1.0, x], vec![0.0, y[0]], vec![2.0, y[1]]);
        while x > X_MIN {
            let h = -STEP * x * (1.0 - x).min(1.0);
            let k1 = rhs(x, y);
            let k2 = rhs(
                x + 0.5 * h,
                [y[0] + 0.5 * h * k1[0], y[1] + 0.5 * h * k1[1]],
            );
            let k3 = rhs(
                x + 0.5 * h,
                [y[0] + 0.5 * h * k2[0], y[1] + 0.5 * h * k2[1]],
            );
            let k4 = rhs(x + h, [y[0] + h * k3[0], y[1] + h * k3[1]]);
            for c in 0..2 {
                y[c] += h / 6.0 * (k1[c] + 2.0 * k2[c] + 2.0 * k3[c] + k4[c]);
            }
            x += h;
            xs.push(x);
            vs.push(y[0]);
            als.push(y[1]);
        }
        // m(x) = m0 + int_0^x x'^2 alpha dx' (mass conservation, dm/dx = x^2 alpha), and
        // inside X_MIN alpha is the free-fall asymptote, whose integral is
        // (2/3) (m0/2)^(1/2) x^(3/2): ~5e-8 at X_MIN, taken off once.
        let m_inner = x * x * y[1] * (x - y[0]);
        let m0 = m_inner - 2.0 / 3.0 * (0.5 * m_inner).sqrt() * x.powf(1.5);
        ExpansionWave {
            x: xs,
            v: vs,
            alpha: als,
            m0,
        }
    }

    /// `m_0`: the central mass grows at `m_0 c_s^3 / G` (Shu's 0.975).
    pub fn m0(&self) -> f64 {
        self.m0
    }

    /// `(v, alpha)` at `x > 0`: the SIS for `x >= 1`, the table (linear in ln x) inside,
    /// the free-fall asymptotes below its end.
    pub fn at(&self, x: f64) -> (f64, f64) {
        if x >= 1.0 {
            return (0.0, 2.0 / (x * x));
        }
        let last = self.x.len() - 1;
        if x <= self.x[last] {
            return (
                -(2.0 * self.m0 / x).sqrt(),
                (self.m0 / (2.0 * x * x * x)).sqrt(),
            );
        }
        // x[k] > x >= x[k + 1] (the table decreases).
        let k = self
            .x
            .partition_point(|&t| t > x)
            .saturating_sub(1)
            .min(last - 1);
        let (la, lb) = (self.x[k].ln(), self.x[k + 1].ln());
        let t = (x.ln() - la) / (lb - la);
        let lerp = |a: f64, b: f64| a + t * (b - a);
        (
            lerp(self.v[k], self.v[k + 1]),
            lerp(self.alpha[k].ln(), self.alpha[k + 1].ln()).exp(),
        )
    }

    /// The reduced mass inside x, `m = x^2 alpha (x - v)`, the central point mass included
    /// (`2x` for `x >= 1`; `m_0` at `x -> 0`).
    pub fn reduced_mass(&self, x: f64) -> f64 {
        if x <= 0.0 {
            return self.m0;
        }
        let (v, a) = self.at(x);
        x * x * a * (x - v)
    }

    /// Density at radius `r` and time `t > 0`, for sound speed `c_s` and gravitational
    /// constant `g`: `alpha(x) / (4 pi G t^2)`.
    pub fn density(&self, r: f64, t: f64, c_s: f64, g: f64) -> f64 {
        self.at(r / (c_s * t)).1 / (4.0 * std::f64::consts::PI * g * t * t)
    }

    /// Radial velocity at `r` and `t > 0`: `c_s v(x)`.
    pub fn velocity(&self, r: f64, t: f64, c_s: f64) -> f64 {
        c_s * self.at(r / (c_s * t)).0
    }

    /// Mass inside `r` at `t > 0` (the central point mass included): `(c_s^3 t / G) m(x)`.
    pub fn mass_inside(&self, r: f64, t: f64, c_s: f64, g: f64) -> f64 {
        c_s.powi(3) * t / g * self.reduced_mass(r / (c_s * t))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Shu's m_0 = 0.975 (his table 2 gives three digits; the integration converges to
    /// 0.975469, see START).
    #[test]
    fn central_mass_rate_is_shus() {
        let w = ExpansionWave::new();
        assert!((w.m0() - 0.975).abs() < 5e-4, "m0 = {}", w.m0());
        assert!((w.m0() - 0.975469).abs() < 1e-5, "m0 = {}", w.m0());
    }

    /// The table joins the SIS at x = 1 and the free-fall asymptotes near 0 (the
    /// velocity's approach is slow, O(x^(1/2)) relative, hence 2e-3 at x = 1e-5), and
    /// mass conservation, dm/dx = x^2 alpha, holds along it: m(b) - m(a) against the
    /// integral of x^2 alpha (Simpson's rule in ln x, 2000 panels) to 1e-4 of the
    /// increment. (A difference quotient of m fails near the centre: m is m_0 plus a small
    /// rest there, the product of two steep factors whose interpolated slopes cancel.)
    #[test]
    fn joins_the_static_sphere_and_free_fall() {
        let w = ExpansionWave::new();
        let (v1, a1) = w.at(1.0 - 1e-9);
        assert!(v1.abs() < 1e-6 && (a1 - 2.0).abs() < 1e-6, "{v1} {a1}");
        assert!((w.reduced_mass(1.0) - 2.0).abs() < 1e-12);
        assert!((w.reduced_mass(3.0) - 6.0).abs() < 1e-12);
        let x = 1.0001e-5;
        let (v, a) = w.at(x);
        assert!((v / -(2.0 * w.m0() / x).sqrt() - 1.0).abs() < 2e-3, "{v}");
        assert!(
            (a / (w.m0() / (2.0 * x.powi(3))).sqrt() - 1.0).abs() < 2e-3,
            "{a}"
        );
        for (lo, hi) in [(0.01, 0.1), (0.1, 0.3), (0.3, 0.6), (0.6, 0.95)] {
            let k = 2000;
            let (l0, l1) = (f64::ln(lo), f64::ln(hi));
            let step = (l1 - l0) / k as f64;
            let f = |l: f64| {
                let x = l.exp();
                x * x * x * w.at(x).1
            };
            let simpson: f64 = (0..k)
                .map(|i| {
                    let a = l0 + i as f64 * step;
                    step / 6.0 * (f(a) + 4.0 * f(a + 0.5 * step) + f(a + step))
                })
                .sum();
            let dm = w.reduced_mass(hi) - w.reduced_mass(lo);
            assert!(
                (dm / simpson - 1.0).abs() < 1e-4,
                "[{lo}, {hi}]: m grows by {dm}, the integral is {simpson}"
            );
        }
        // Outside the wave front r = c_s t the sphere is the static SIS in physical units,
        // rho = c_s^2 / (2 pi G r^2), M = 2 c_s^2 r / G, whatever t (c_s = 0.5, G = 2).
        let (c, g) = (0.5, 2.0);
        for (r, t) in [(1.0, 0.5), (3.0, 1.0), (0.2, 0.1)] {
            let sis = c * c / (2.0 * std::f64::consts::PI * g * r * r);
            assert!(
                (w.density(r, t, c, g) / sis - 1.0).abs() < 1e-12,
                "rho({r}, {t})"
            );
            assert_eq!(w.velocity(r, t, c), 0.0);
            assert!((w.mass_inside(r, t, c, g) / (2.0 * c * c * r / g) - 1.0).abs() < 1e-12);
        }
        // Inside the wave the gas falls in and the mass grows outward.
        for x in [0.05, 0.2, 0.5, 0.8] {
            assert!(w.at(x).0 < 0.0);
            assert!(w.reduced_mass(x) < w.reduced_mass(x * 1.1));
        }
    }
}
