//! Equations of state: isothermal, adiabatic (ideal gas) and barotropic.

/// The gas equation of state.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum EquationOfState {
    /// `P = c_s^2 rho` with constant sound speed: gas that radiates its compression work at
    /// once, as molecular clouds do below ~1e-13 g/cm^3 (Larson 1969, MNRAS 145, 271).
    Isothermal { sound_speed: f64 },
    /// Ideal gas `P = (gamma - 1) rho u`, evolved with the energy equation.
    Adiabatic { gamma: f64 },
    /// Barotropic law of star-formation runs: `P = c_s^2 rho sqrt(1 + (rho/rho_c)^(4/3))`,
    /// isothermal below `rho_c`, effectively `gamma = 5/3` above.
    Barotropic { sound_speed: f64, rho_crit: f64 },
}

impl EquationOfState {
    /// Pressure and sound speed `c = sqrt(dP/drho)` (at constant entropy for the ideal gas).
    #[inline(always)]
    pub fn pressure_and_sound_speed(&self, rho: f64, u: f64) -> (f64, f64) {
        match *self {
            EquationOfState::Isothermal { sound_speed } => {
                (sound_speed * sound_speed * rho, sound_speed)
            }
            EquationOfState::Adiabatic { gamma } => {
                let p = (gamma - 1.0) * rho * u;
                (p, (gamma * p / rho).max(0.0).sqrt())
            }
            EquationOfState::Barotropic {
                sound_speed,
                rho_crit,
            } => {
                let x = (rho / rho_crit).powf(4.0 / 3.0);
                let s = (1.0 + x).sqrt();
                let c2 = sound_speed * sound_speed;
                // dP/drho = c_s^2 [sqrt(1+x) + (2/3) x / sqrt(1+x)]
                (c2 * rho * s, (c2 * (s + 2.0 / 3.0 * x / s)).sqrt())
            }
        }
    }

    /// Whether `u` is evolved by the energy equation.
    pub fn evolves_internal_energy(&self) -> bool {
        matches!(self, EquationOfState::Adiabatic { .. })
    }

    /// The adiabatic index used to report thermal energy: the gas's gamma for an ideal gas,
    /// 5/3 (a monatomic gas) otherwise.
    pub fn gamma(&self) -> f64 {
        match *self {
            EquationOfState::Adiabatic { gamma } => gamma,
            _ => 5.0 / 3.0,
        }
    }

    /// Specific internal energy implied by the EOS where `u` is not evolved: `u = P/((gamma-1) rho)`
    /// with gamma = 5/3, i.e. `u = 3/2 c_s^2` for the isothermal gas (a monatomic gas at the
    /// temperature `kT / (mu m_H) = c_s^2`). Returns `u` unchanged for the ideal gas.
    pub fn internal_energy(&self, rho: f64, u: f64) -> f64 {
        match self {
            EquationOfState::Adiabatic { .. } => u,
            _ => {
                let (p, _) = self.pressure_and_sound_speed(rho, u);
                1.5 * p / rho
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn sound_speed_is_dp_drho() {
        // Centred difference with relative step 1e-6: truncation ~1e-12, round-off ~1e-10,
        // so 1e-7 relative separates the analytic dP/drho from any slip in the formula.
        let eos = EquationOfState::Barotropic {
            sound_speed: 0.2,
            rho_crit: 1e3,
        };
        for rho in [1.0, 1e3, 1e5] {
            let e = 1e-6 * rho;
            let dp = (eos.pressure_and_sound_speed(rho + e, 0.0).0
                - eos.pressure_and_sound_speed(rho - e, 0.0).0)
                / (2.0 * e);
            let c = eos.pressure_and_sound_speed(rho, 0.0).1;
            assert!(
                (c * c - dp).abs() < 1e-7 * dp,
                "rho {rho}: c^2 {} dP/drho {dp}",
                c * c
            );
        }
        let ad = EquationOfState::Adiabatic { gamma: 1.4 };
        let (p, c) = ad.pressure_and_sound_speed(1.0, 2.5);
        assert!((p - 1.0).abs() < 1e-15);
        assert!((c - 1.4f64.sqrt()).abs() < 1e-15);
        let iso = EquationOfState::Isothermal { sound_speed: 3.0 };
        assert_eq!(iso.pressure_and_sound_speed(2.0, 0.0), (18.0, 3.0));
        assert_eq!(iso.internal_energy(2.0, 0.0), 13.5);
    }
}
