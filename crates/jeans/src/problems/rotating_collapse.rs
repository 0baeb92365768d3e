//! The rotating cloud of Boss & Bodenheimer (1979, ApJ 234, 289) in the form of Burkert &
//! Bodenheimer (1993, MNRAS 264, 798), their "standard isothermal test case": 1 M_sun inside
//! R = 5e16 cm in solid-body rotation at 7.2e-13 rad/s with a 10% m = 2 perturbation,
//! isothermal at 1.66e4 cm/s, with the barotropic stiffening above 1e-14 g/cm^3 (Bate &
//! Burkert 1997) that lets it pass the first free-fall time. In code units G = M = R = 1.
//! `kind = "collapse"` and `jeans validate rotating_collapse` both set it up from here.

use crate::Particles;

/// Newton's constant, the cloud's mass and radius, angular speed, sound speed and the
/// barotropic critical density, in cgs.
pub const G_CGS: f64 = 6.674e-8;
pub const MASS_CGS: f64 = 1.989e33;
pub const RADIUS_CGS: f64 = 5e16;
pub const OMEGA_CGS: f64 = 7.2e-13;
pub const SOUND_SPEED_CGS: f64 = 1.66e4;
pub const RHO_CRIT_CGS: f64 = 1e-14;
/// The m = 2 perturbation's amplitude: `m_i ~ 1 + A cos(2 phi_i)`.
pub const AMPLITUDE: f64 = 0.1;

/// `jeans validate rotating_collapse`'s particle number (its companion runs have a fifth and
/// a twenty-fifth of it).
pub const DEFAULT_N: usize = 500_000;
/// Levels of individual time steps the validation runs with.
pub const BINS: u32 = 10;

/// `jeans validate rotating_collapse_sinks`'s particle number (its companion has a fifth).
pub const SINKS_DEFAULT_N: usize = 100_000;
/// Sinks in that run: created above 1e-13 g/cm^3 (ten times rho_c: the fragments' first
/// cores), accretion radius 1e15 cm (67 au, 0.02 R), the sinks' softening half of it. The
/// creation checks need a group that holds more than the stiff core. Measured: with
/// r_acc = 0.005 R (17 au) and 1e-12 g/cm^3, no sink formed by 1.5 t_ff at N = 2e4; with
/// 17 au and 1e-13 g/cm^3 the cores had reached 20 rho_c by 1.31 t_ff at N = 1.7e4 without a
/// sink (the run was stopped there), where with 67 au three sinks had formed by 1.30 t_ff.
/// Estimated, not measured: the 17 au group is the stiff core itself, alpha_th ~ 1.5.
pub const SINK_RHO_CREATE_CGS: f64 = 1e-13;
pub const SINK_R_ACC_CGS: f64 = 1e15;

/// The time unit `sqrt(R^3 / (G M))` in seconds (9.70e11 s).
pub fn time_unit() -> f64 {
    (RADIUS_CGS.powi(3) / (G_CGS * MASS_CGS)).sqrt()
}

/// The angular speed in code units (0.6987: beta = E_rot/|W| = omega^2 / 3 = 0.163, which
/// the papers round to 0.16).
pub fn omega() -> f64 {
    OMEGA_CGS * time_unit()
}

/// The isothermal sound speed in code units (0.3222: alpha = E_th/|W| = 2.5 c_s^2 = 0.26).
pub fn sound_speed() -> f64 {
    SOUND_SPEED_CGS * time_unit() / RADIUS_CGS
}

/// The barotropic critical density in code units (628.5).
pub fn rho_crit() -> f64 {
    RHO_CRIT_CGS * RADIUS_CGS.powi(3) / MASS_CGS
}

/// The cloud on glass tiles of 16 layers, `resolution` layers across its diameter (rounded
/// up to whole tiles): `[initial_conditions] kind = "collapse"`.
pub fn cloud_on_tiles(resolution: usize, seed: u64) -> Particles {
    let tiles = resolution.div_ceil(16).max(1);
    crate::ics::sphere::rotating_cloud(tiles, omega(), AMPLITUDE, seed)
}

/// The cloud on a glass sphere of about `n` particles, isothermal at [`sound_speed`]
/// (`u = 3/2 c_s^2`, only reported): the validation's cloud at any N.
pub fn cloud_on_glass(n: usize, seed: u64) -> Particles {
    let mut p = crate::ics::sphere::rotating_glass_cloud(n, omega(), AMPLITUDE, seed);
    let c_s = sound_speed();
    p.u = vec![1.5 * c_s * c_s; p.len()];
    p
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The code-unit figures the examples' parameter files quote (to their 4 digits).
    #[test]
    fn code_units_of_the_cloud() {
        assert!(
            (time_unit() / 9.704e11 - 1.0).abs() < 1e-3,
            "{}",
            time_unit()
        );
        assert!((omega() - 0.6987).abs() < 1e-4, "{}", omega());
        assert!((sound_speed() - 0.3222).abs() < 1e-4, "{}", sound_speed());
        assert!((rho_crit() - 628.5).abs() < 0.1, "{}", rho_crit());
    }
}
