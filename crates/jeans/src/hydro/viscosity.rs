//! Artificial viscosity in the signal-velocity form (Monaghan 1997, J. Comp. Phys. 136, 298,
//! eqs. 4.7–4.8): `Pi_ab = -(alpha_ab/2) v_sig w_ab / rho_ab` for approaching pairs, with
//! `w_ab = v_ab . r_ab / |r_ab|`, `v_sig = c_a + c_b - beta w_ab`, `rho_ab = (rho_a + rho_b)/2`.
//! The pair's alpha is damped in shear flows by the Balsara (1995) switch, or is the mean of
//! the two particles' own alphas of the time-dependent switch [`CullenDehnen`].

/// Viscosity parameters.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ViscosityParams {
    pub alpha: f64,
    pub beta: f64,
    /// Multiply alpha by the mean Balsara factor of the pair (constant alpha only).
    pub balsara: bool,
    /// `None`: the constant `alpha` (with Balsara). Some: each particle's own alpha
    /// ([`crate::Particles::alpha`]) from this switch; `alpha` and `balsara` are unused.
    pub switch: Option<CullenDehnen>,
}

impl Default for ViscosityParams {
    fn default() -> Self {
        ViscosityParams {
            alpha: 1.0,
            beta: 2.0,
            balsara: true,
            switch: None,
        }
    }
}

/// Balsara (1995) factor `|div v| / (|div v| + |curl v| + 1e-4 c/h)`: 1 in pure compression,
/// 0 in pure shear.
#[inline]
pub fn balsara(div_v: f64, curl_v: f64, c: f64, h: f64) -> f64 {
    let d = div_v.abs();
    let denom = d + curl_v + 1e-4 * c / h;
    if denom > 0.0 {
        d / denom
    } else {
        1.0
    }
}

/// The time-dependent switch of Cullen & Dehnen (2010, MNRAS 408, 669) as PHANTOM has it
/// (Price et al. 2018, PASA 35, e031, §2.2.9, eqs. 40-43): each particle carries its own
/// alpha, raised at once where the flow starts to converge and decaying elsewhere, so that
/// subsonic turbulence is not damped where there is no shock.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct CullenDehnen {
    pub alpha_min: f64,
    pub alpha_max: f64,
    /// `sigma_decay` of the decay time `tau = h / (sigma_decay c)` (PHANTOM: 0.1).
    pub decay: f64,
}

impl Default for CullenDehnen {
    fn default() -> Self {
        CullenDehnen {
            alpha_min: 0.0,
            alpha_max: 1.0,
            decay: 0.1,
        }
    }
}

impl CullenDehnen {
    /// Price et al. 2018 eq. 40: `alpha_loc = alpha_max h^2 A / (c^2 + h^2 A)` with
    /// `A = xi max(-d(div v)/dt, 0)` (eq. 41), at least `alpha_min`. The signal speed is the
    /// sound speed, as in PHANTOM. The shear limiter is `xi = (div v)^2 / ((div v)^2 +
    /// |curl v|^2)` (Price et al. 2018 eq. 42): this code's density pass gives div v and
    /// |curl v| only, not the full gradient of Cullen & Dehnen's eq. 18.
    pub fn alpha_loc(&self, ddiv_dt: f64, div_v: f64, curl_v: f64, c: f64, h: f64) -> f64 {
        let d2 = div_v * div_v;
        let s = d2 + curl_v * curl_v;
        let xi = if s > 0.0 { d2 / s } else { 0.0 };
        let a = xi * (-ddiv_dt).max(0.0);
        let ha = h * h * a;
        let denom = c * c + ha;
        let loc = if denom > 0.0 {
            self.alpha_max * ha / denom
        } else {
            0.0
        };
        loc.max(self.alpha_min)
    }

    /// A particle's alpha after a step of `dt` from `alpha` (Price et al. 2018 eq. 43):
    /// `alpha_loc` if that is larger, else the exact solution over the step of
    /// `d alpha/dt = -(alpha - alpha_loc) / tau`, `tau = h / (sigma_decay c)`, with
    /// `alpha_loc` held fixed. `d(div v)/dt` is the change of div v over the particle's
    /// step, `(div_new - div_old) / dt`: the previous step's div v, as SWIFT's SPHENIX
    /// (Borrow et al. 2022, MNRAS 511, 2367), not PHANTOM's gradient of the acceleration,
    /// which would need the full velocity and acceleration gradients in the density pass.
    /// It lags a shock's onset by one step of the particle. `dt <= 0` (no history: the
    /// first force pass, a sink event) leaves alpha as it is.
    #[allow(clippy::too_many_arguments)]
    pub fn update(
        &self,
        alpha: f64,
        div_old: f64,
        div_new: f64,
        curl_v: f64,
        c: f64,
        h: f64,
        dt: f64,
    ) -> f64 {
        if !(dt > 0.0) {
            return alpha;
        }
        let loc = self.alpha_loc((div_new - div_old) / dt, div_new, curl_v, c, h);
        if loc >= alpha {
            return loc;
        }
        let rate = self.decay * c / h;
        loc + (alpha - loc) * (-dt * rate).exp()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const SW: CullenDehnen = CullenDehnen {
        alpha_min: 0.0,
        alpha_max: 1.0,
        decay: 0.1,
    };

    /// A converging flow (div v falling, no curl): alpha jumps at once to eq. 40's
    /// `alpha_max h^2 A / (c^2 + h^2 A)`, here h^2 A = c^2, so 1/2; a sharper compression
    /// drives it to alpha_max; an expanding or steady flow does not raise it.
    #[test]
    fn alpha_rises_at_once_in_a_converging_flow() {
        let (c, h, dt) = (1.0, 0.1, 0.01);
        // d(div v)/dt = -100, h^2 A = 1.
        let a = SW.update(0.0, -0.5, -1.5, 0.0, c, h, dt);
        assert!((a - 0.5).abs() < 1e-15, "{a}");
        let a = SW.update(0.0, -0.5, -100.5, 0.0, c, h, dt);
        assert!(a > 0.99 && a < 1.0, "{a}");
        assert_eq!(SW.update(0.0, -1.5, -0.5, 0.0, c, h, dt), 0.0);
        assert_eq!(SW.update(0.0, -1.0, -1.0, 0.0, c, h, dt), 0.0);
        // A higher alpha than alpha_loc is not lowered at once.
        assert!(SW.update(0.9, -0.5, -1.5, 0.0, c, h, dt) > 0.5);
        // No history (dt = 0): unchanged.
        assert_eq!(SW.update(0.3, 0.0, -5.0, 0.0, c, h, 0.0), 0.3);
    }

    /// A uniform flow (div v steady): alpha decays as exp(-t/tau), tau = h/(0.1 c), whatever
    /// the steps, and to alpha_min where that is not 0.
    #[test]
    fn alpha_decays_at_the_rate_tau() {
        let (c, h) = (2.0, 0.05);
        let tau = h / (0.1 * c);
        for steps in [1, 10, 1000] {
            let dt = 3.0 * tau / steps as f64;
            let mut a = 1.0;
            for _ in 0..steps {
                a = SW.update(a, 0.2, 0.2, 0.0, c, h, dt);
            }
            let want = (-3.0f64).exp();
            assert!(
                (a - want).abs() < 1e-12,
                "{steps} steps: {a} against {want}"
            );
        }
        let floor = CullenDehnen {
            alpha_min: 0.1,
            ..SW
        };
        let a = floor.update(1.0, 0.0, 0.0, 0.0, c, h, tau);
        let want = 0.1 + 0.9 * (-1.0f64).exp();
        assert!((a - want).abs() < 1e-15, "{a}");
    }

    /// Pure shear or solid rotation (curl v, no div v): the limiter xi is 0 and alpha stays
    /// at 0 however fast div v changes; with div v a hundredth of curl v, xi = 1e-4.
    #[test]
    fn shear_and_rotation_leave_alpha_at_zero() {
        let (c, h, dt) = (1.0, 0.1, 0.01);
        assert_eq!(SW.update(0.0, 0.0, 0.0, 5.0, c, h, dt), 0.0);
        assert_eq!(SW.alpha_loc(-1e6, 0.0, 5.0, c, h), 0.0);
        let a = SW.update(0.0, 0.0, -0.05, 5.0, c, h, dt);
        let no_shear = SW.update(0.0, 0.0, -0.05, 0.0, c, h, dt);
        assert!(a < 1.1e-4 * no_shear && no_shear > 0.04, "{a} {no_shear}");
    }
}
