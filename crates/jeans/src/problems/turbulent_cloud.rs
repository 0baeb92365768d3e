//! A uniform sphere of gas with a turbulent velocity field: the initial conditions of the
//! star-cluster calculations of Bate, Bonnell & Bromm (2003, MNRAS 339, 577), where a
//! 50 M_sun cloud of radius 0.1875 pc gets a divergence-free Gaussian field with
//! `P(k) ~ k^-4` and a kinetic energy equal to its gravitational energy (`alpha_vir = 2`).
//! `kind = "turbulent_cloud"` sets it up from here, in whatever units the run uses.
//!
//! The gas sits on a glass ([`crate::ics::sphere::glass_sphere`]), so the density has no
//! lattice axes; the field is drawn on a periodic grid over the cube that holds the sphere
//! ([`crate::ics::turbulence`]), sampled at the particles, rid of its net momentum and
//! scaled so that `E_kin = alpha_vir |E_grav| / 2` exactly, with the uniform sphere's
//! `E_grav = -3/5 G M^2 / R`. A solid-body rotation about z, if any, is added after the
//! scaling: the virial parameter is the turbulence's alone.

use crate::ics::turbulence::{
    check_grid_resolution, kinetic_energy_from_virial_parameter, scale_to_kinetic_energy,
    turbulent_velocities, TurbulenceParams, VelocityGrid,
};
use crate::Particles;

/// The cloud's parameters, in code units (`[initial_conditions]` of a turbulent cloud).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct TurbulentCloud {
    /// About this many particles (the glass sphere holds this many on average).
    pub particles: usize,
    pub mass: f64,
    pub radius: f64,
    /// `alpha_vir = 2 E_kin / |E_grav|` of the turbulence (Bertoldi & McKee 1992).
    pub virial_parameter: f64,
    /// `n` of `P(k) ~ k^-n`.
    pub spectral_index: f64,
    /// Federrath et al. (2008)'s zeta: 1 solenoidal, 0 compressive.
    pub solenoidal_fraction: f64,
    /// Cells per side of the velocity grid over the cube `[-R, R]^3`.
    pub grid: usize,
    /// Solid-body angular speed about z (0: none).
    pub omega: f64,
    pub seed: u64,
}

impl Default for TurbulentCloud {
    /// Bate et al. (2003)'s cloud in units of its own mass and radius.
    fn default() -> Self {
        TurbulentCloud {
            particles: 30_000,
            mass: 1.0,
            radius: 1.0,
            virial_parameter: 2.0,
            spectral_index: 4.0,
            solenoidal_fraction: 1.0,
            grid: 64,
            omega: 0.0,
            seed: 1,
        }
    }
}

/// The gravitational energy of a uniform sphere, `-3/5 G M^2 / R`.
pub fn uniform_sphere_energy(g: f64, mass: f64, radius: f64) -> f64 {
    -0.6 * g * mass * mass / radius
}

/// The cloud's particles at rest frame centre 0, specific internal energy `u0` each, with
/// Newton's constant `g`. Errors name the parameter and its value.
pub fn set_up(c: &TurbulentCloud, g: f64, u0: f64) -> Result<Particles, String> {
    let bad = |key: &str, value: String, why: &str| {
        Err(format!(
            "[initial_conditions] {key} = {value}: {why} (turbulent_cloud)"
        ))
    };
    if c.particles < 100 {
        return bad("particles", c.particles.to_string(), "need at least 100");
    }
    if !(c.mass > 0.0 && c.mass.is_finite()) {
        return bad("mass", c.mass.to_string(), "must be finite and > 0");
    }
    if !(c.radius > 0.0 && c.radius.is_finite()) {
        return bad("radius", c.radius.to_string(), "must be finite and > 0");
    }
    if !(c.virial_parameter >= 0.0 && c.virial_parameter.is_finite()) {
        let v = c.virial_parameter.to_string();
        return bad("virial_parameter", v, "must be finite and >= 0");
    }
    if !(g > 0.0 && g.is_finite()) {
        return bad(
            "[gravity] g",
            g.to_string(),
            "a turbulent cloud needs G > 0",
        );
    }
    let field = TurbulenceParams {
        grid: c.grid,
        spectral_index: c.spectral_index,
        solenoidal_fraction: c.solenoidal_fraction,
        seed: c.seed,
        ..TurbulenceParams::default()
    };
    let r = c.radius;
    let grid = VelocityGrid::generate(&field, 2.0 * r, [0.0; 3]).map_err(|e| cloud_error(&e))?;
    // Checked for the asked number, before the glass is made.
    let volume = 4.0 / 3.0 * std::f64::consts::PI * r.powi(3);
    check_grid_resolution(&grid, c.particles, volume).map_err(|e| cloud_error(&e))?;
    let unit = crate::ics::sphere::glass_sphere(c.particles, c.seed);
    let n = unit.len();
    let pos: Vec<[f64; 3]> = unit.iter().map(|x| x.map(|v| v * r)).collect();
    let mass = vec![c.mass / n as f64; n];
    let mut vel = turbulent_velocities(&pos, &mass, &grid);
    let e_grav = uniform_sphere_energy(g, c.mass, r);
    let e_kin = kinetic_energy_from_virial_parameter(c.virial_parameter, e_grav)
        .map_err(|e| cloud_error(&e))?;
    scale_to_kinetic_energy(&mut vel, &mass, e_kin).map_err(|e| cloud_error(&e))?;
    for (v, x) in vel.iter_mut().zip(&pos) {
        v[0] -= c.omega * x[1];
        v[1] += c.omega * x[0];
    }
    let mut p = Particles::from_state(pos, vel, mass);
    p.u = vec![u0; n];
    Ok(p)
}

/// A turbulence error in the parameter file's words.
fn cloud_error(e: &crate::ics::turbulence::TurbulenceError) -> String {
    use crate::ics::turbulence::TurbulenceError;
    match e {
        TurbulenceError::GridTooCoarse {
            grid,
            cell,
            spacing,
            n_particles,
            needed,
        } => format!(
            "[initial_conditions] turbulence_grid = {grid}: too coarse for {n_particles} particles (cell {cell:.3e} > 2 x their mean spacing {spacing:.3e}); need turbulence_grid >= {needed}"
        ),
        TurbulenceError::Invalid { name, value, why } => {
            let key = match *name {
                "grid" => "turbulence_grid",
                "solenoidal_fraction (zeta)" => "solenoidal_fraction",
                other => other,
            };
            format!("[initial_conditions] {key} = {value}: {why} (turbulent_cloud)")
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::ics::turbulence::kinetic_energy;

    fn small() -> TurbulentCloud {
        TurbulentCloud {
            particles: 4000,
            mass: 50.0,
            radius: 0.2,
            grid: 16,
            ..TurbulentCloud::default()
        }
    }

    fn sum(x: impl Iterator<Item = f64>) -> f64 {
        x.sum()
    }

    /// Mass, extent, momentum and kinetic energy as asked, to round-off: the scaling is
    /// exact by construction (compensated sums), so anything above a few ulps is a bug.
    #[test]
    fn cloud_has_the_asked_mass_radius_and_energy() {
        let c = small();
        let g = 4.3e-3;
        let p = set_up(&c, g, 0.1).unwrap();
        let n = p.len();
        assert!((n as f64 / 4000.0 - 1.0).abs() < 0.05, "{n} particles");
        let m = sum(p.mass.iter().copied());
        assert!((m / 50.0 - 1.0).abs() < 1e-13, "mass {m}");
        let r_max = p
            .pos
            .iter()
            .map(|x| (x[0] * x[0] + x[1] * x[1] + x[2] * x[2]).sqrt())
            .fold(0.0, f64::max);
        assert!(
            r_max <= 0.2 && r_max > 0.19,
            "outermost particle at {r_max}"
        );
        for d in 0..3 {
            let pd = sum(p.vel.iter().zip(&p.mass).map(|(v, m)| m * v[d]));
            assert!(pd.abs() < 1e-12, "momentum {d}: {pd}");
        }
        let e_kin = kinetic_energy(&p.vel, &p.mass);
        let want = -uniform_sphere_energy(g, 50.0, 0.2);
        assert!((e_kin / want - 1.0).abs() < 1e-13, "{e_kin} vs {want}");
        assert!(p.u.iter().all(|&u| u == 0.1));
    }

    /// The rotation adds `omega L_z + 1/2 I_z omega^2` to the turbulence's kinetic energy
    /// (`L_z` the turbulence's own angular momentum): an identity, so to round-off of the
    /// energy sums (1e-10 relative to the turbulent energy). And the field is the same bits
    /// for any thread count.
    #[test]
    fn rotation_and_thread_count() {
        let c = small();
        let still = set_up(&c, 1.0, 0.0).unwrap();
        let omega = 3.0;
        let spun = set_up(&TurbulentCloud { omega, ..small() }, 1.0, 0.0).unwrap();
        let (x, v, m) = (&still.pos, &still.vel, &still.mass);
        let i_z = sum((0..x.len()).map(|i| m[i] * (x[i][0] * x[i][0] + x[i][1] * x[i][1])));
        let l_z = sum((0..x.len()).map(|i| m[i] * (x[i][0] * v[i][1] - x[i][1] * v[i][0])));
        let e0 = kinetic_energy(&still.vel, &still.mass);
        let de = kinetic_energy(&spun.vel, &spun.mass) - e0;
        let want = omega * l_z + 0.5 * i_z * omega * omega;
        assert!((de - want).abs() < 1e-10 * e0, "{de} vs {want}");
        assert!(
            want.abs() > 1e-3 * e0,
            "rotation too small to test: {want} vs {e0}"
        );
        let one = rayon::ThreadPoolBuilder::new()
            .num_threads(1)
            .build()
            .unwrap()
            .install(|| set_up(&c, 1.0, 0.0).unwrap());
        assert_eq!(one.pos, still.pos);
        assert_eq!(one.vel, still.vel);
    }

    #[test]
    fn bad_parameters_are_named() {
        let err = |c: TurbulentCloud| set_up(&c, 1.0, 0.0).unwrap_err();
        let e = err(TurbulentCloud {
            virial_parameter: -1.0,
            ..small()
        });
        assert!(e.contains("virial_parameter = -1"), "{e}");
        let e = err(TurbulentCloud {
            particles: 200_000,
            grid: 8,
            ..small()
        });
        assert!(e.contains("turbulence_grid") && e.contains(">= "), "{e}");
        let e = err(TurbulentCloud {
            solenoidal_fraction: 2.0,
            ..small()
        });
        assert!(e.contains("solenoidal_fraction = 2"), "{e}");
        let e = err(TurbulentCloud {
            radius: 0.0,
            ..small()
        });
        assert!(e.contains("radius = 0"), "{e}");
    }
}
