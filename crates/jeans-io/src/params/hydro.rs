//! `[hydro]`: SPH kernel, equation of state, viscosity, smoothing lengths; and the
//! [`SphConfig`] they give with `[tree]`.

use jeans::hydro::viscosity::CullenDehnen;
use jeans::hydro::{DensityParams, EquationOfState, ViscosityParams};
use jeans::kernel::KernelKind;
use jeans::sim::SphConfig;

use super::table::{named, section};
use super::RunParams;

/// The kernels in the order the docs list them (the default first).
pub const KERNELS: [KernelKind; 4] = [
    KernelKind::WendlandC2,
    KernelKind::CubicSpline,
    KernelKind::WendlandC4,
    KernelKind::WendlandC6,
];

/// The names of [`KERNELS`].
pub const KERNEL_NAMES: [&str; 4] = [
    KERNELS[0].name(),
    KERNELS[1].name(),
    KERNELS[2].name(),
    KERNELS[3].name(),
];

named! {
    /// `[hydro] eos`: the equation of state (its constants are keys of their own).
    pub enum Eos {
        Isothermal = "isothermal",
        Adiabatic = "adiabatic",
        Barotropic = "barotropic",
    }
}

named! {
    /// `[hydro] viscosity_switch`: how each particle's viscosity alpha is set.
    pub enum ViscositySwitch {
        /// `alpha` with the Balsara switch.
        Constant = "constant",
        /// The time-dependent switch of Cullen & Dehnen 2010 (docs/viscosity.md).
        CullenDehnen = "cullen_dehnen",
    }
}

section! {
    /// `[hydro]`: SPH kernel, equation of state, viscosity, smoothing lengths.
    [hydro] HydroSection {
        kernel: String = KERNELS[0].name().to_owned(), rule OneOf(&KERNEL_NAMES),
            "{names}";
        eta: Option<f64> = None, rule Real("in [0.8, 3.0]"),
            "h = eta (m/rho)^(1/3), {range}; leave out for the kernel's default";
        eos: String = Eos::Isothermal.name().to_owned(), rule OneOf(Eos::NAMES),
            "{names}";
        sound_speed: f64 = 1.0, dim Velocity, rule Real("> 0"),
            "isothermal sound speed, {range}";
        gamma: f64 = 5.0 / 3.0, rule Real("> 1"),
            "adiabatic index, {range}";
        rho_crit: f64 = 1e10, dim Density, rule Real("> 0"),
            "barotropic critical density, {range}";
        external_pressure: f64 = 0.0, dim Pressure, rule Real(">= 0"),
            "pressure of the medium around the gas (momentum equation uses P - P_ext), {range}";
        viscosity: bool = true, rule Any,
            "artificial viscosity on/off";
        alpha: f64 = 1.0, rule Real(">= 0"),
            "viscosity alpha, {range}";
        beta: f64 = 2.0, rule Real(">= 0"),
            "viscosity beta, {range}";
        balsara: bool = true, rule Any,
            "Balsara switch on/off (constant alpha only)";
        viscosity_switch: String = ViscositySwitch::Constant.name().to_owned(),
            rule OneOf(ViscositySwitch::NAMES),
            "{names}";
        alpha_min: f64 = 0.0, rule Compared(check_alpha_min, "alpha_max"),
            "cullen_dehnen: floor of alpha, in [0, alpha_max]";
        alpha_max: f64 = 1.0, rule Real("> 0"),
            "cullen_dehnen: ceiling of alpha, {range}";
        alpha_decay: f64 = 0.1, rule Real("> 0"),
            "cullen_dehnen: decay time h / (alpha_decay c), {range}";
        h_tolerance: f64 = 1e-4, rule Real("in (0, 0.1)"),
            "relative tolerance of the h iteration, {range}";
        max_h_iterations: usize = 60, rule Int(">= 1"),
            "maximum iterations of the h solve, {range}";
        wendland_bias_correction: bool = true, rule Any,
            "Wendland self-contribution bias correction on/off";
    }
}

fn check_alpha_min(p: &RunParams) -> Option<String> {
    let h = &p.hydro;
    super::table::real_rule(
        h.alpha_min,
        h.alpha_min >= 0.0 && h.alpha_min <= h.alpha_max,
        "finite, >= 0 and <= alpha_max",
    )
}

impl HydroSection {
    /// The kernel of `kernel`.
    pub fn kernel_kind(&self) -> Result<KernelKind, String> {
        KernelKind::from_name(&self.kernel)
            .ok_or_else(|| format!("[hydro] kernel = {:?}: unknown kernel", self.kernel))
    }

    /// The equation of state of `eos` with its constants.
    pub fn equation_of_state(&self) -> Result<EquationOfState, String> {
        let eos = Eos::from_name(&self.eos)
            .ok_or_else(|| format!("[hydro] eos = {:?}: unknown equation of state", self.eos))?;
        Ok(match eos {
            Eos::Isothermal => EquationOfState::Isothermal {
                sound_speed: self.sound_speed,
            },
            Eos::Adiabatic => EquationOfState::Adiabatic { gamma: self.gamma },
            Eos::Barotropic => EquationOfState::Barotropic {
                sound_speed: self.sound_speed,
                rho_crit: self.rho_crit,
            },
        })
    }

    /// The artificial viscosity (None when off).
    pub fn viscosity_params(&self) -> Result<Option<ViscosityParams>, String> {
        let switch = ViscositySwitch::from_name(&self.viscosity_switch).ok_or_else(|| {
            format!(
                "[hydro] viscosity_switch = {:?}: unknown viscosity switch",
                self.viscosity_switch
            )
        })?;
        Ok(self.viscosity.then_some(ViscosityParams {
            alpha: self.alpha,
            beta: self.beta,
            balsara: self.balsara,
            switch: match switch {
                ViscositySwitch::Constant => None,
                ViscositySwitch::CullenDehnen => Some(CullenDehnen {
                    alpha_min: self.alpha_min,
                    alpha_max: self.alpha_max,
                    decay: self.alpha_decay,
                }),
            },
        }))
    }

    /// The smoothing-length solve with `kernel` (whose default `eta` applies when unset).
    pub fn density_params(&self, kernel: KernelKind) -> DensityParams {
        DensityParams {
            eta: self.eta.unwrap_or_else(|| kernel.default_eta()),
            tolerance: self.h_tolerance,
            max_iterations: self.max_h_iterations,
            wendland_bias_correction: self.wendland_bias_correction,
            ..DensityParams::default()
        }
    }
}

impl RunParams {
    /// The method's choices: `[hydro]` and `[tree]` (names were checked when the file was
    /// read; the errors are for parameters built otherwise).
    pub fn sph_config(&self) -> Result<SphConfig, String> {
        let h = &self.hydro;
        let kernel = h.kernel_kind()?;
        let eos = h.equation_of_state()?;
        let split = self.tree.split_rule()?;
        Ok(SphConfig {
            kernel,
            eos,
            density: h.density_params(kernel),
            viscosity: h.viscosity_params()?,
            leaf_size: self.tree.leaf_size,
            split,
            external_pressure: h.external_pressure,
        })
    }
}
