//! `jeans.ics.turbulent_cloud`: the built-in turbulent cloud
//! (crates/jeans/src/problems/turbulent_cloud.rs) from Python, with the keys of its
//! `[initial_conditions]` as keyword arguments.

use jeans::problems::turbulent_cloud::{set_up, TurbulentCloud};
use pyo3::exceptions::{PyRuntimeError, PyValueError};
use pyo3::prelude::*;

use crate::{integer, number, opt, particle_dict, threads_arg, with_threads};

fn finite(v: f64, name: &str, ok: bool, why: &str) -> PyResult<f64> {
    if v.is_finite() && ok {
        Ok(v)
    } else {
        Err(PyValueError::new_err(format!("{name} = {v} must be {why}")))
    }
}

fn count(v: i64, name: &str, lo: i64, hi: i64) -> PyResult<usize> {
    if (lo..=hi).contains(&v) {
        Ok(v as usize)
    } else {
        Err(PyValueError::new_err(format!(
            "{name} = {v} must be {lo} to {hi}"
        )))
    }
}

/// A uniform sphere of gas on a glass with a turbulent velocity field (Bate, Bonnell &
/// Bromm 2003), as ``kind = "turbulent_cloud"`` sets it up: a Gaussian random field with
/// ``P(k) ~ k^-spectral_index`` drawn on a periodic grid of ``turbulence_grid`` cells per
/// side over the cube ``[-R, R]^3``, sampled at the particles, rid of its net momentum and
/// scaled so that ``2 E_kin / |E_grav| = virial_parameter`` exactly with the uniform sphere's
/// ``E_grav = -3/5 G M^2 / R``; then a solid-body rotation ``omega`` about z, if any.
/// Code units; ``u`` is every particle's specific internal energy. The same particles as a
/// run with these ``[initial_conditions]`` (and ``[gravity] g = G``) for any thread count.
/// Returns a dict of ``pos``, ``vel`` (N, 3), ``mass``, ``u`` (N,); N is about ``particles``.
#[pyfunction]
#[pyo3(
    signature = (particles=None, mass=None, radius=None, virial_parameter=None, spectral_index=None, solenoidal_fraction=None, turbulence_grid=None, omega=None, seed=None, G=None, u=None, threads=None),
    text_signature = "(particles=30000, mass=1.0, radius=1.0, virial_parameter=2.0, spectral_index=4.0, solenoidal_fraction=1.0, turbulence_grid=64, omega=0.0, seed=1, G=1.0, u=0.0, threads=0)"
)]
#[allow(clippy::too_many_arguments, non_snake_case)]
pub fn ics_turbulent_cloud<'py>(
    py: Python<'py>,
    particles: Option<&Bound<'py, PyAny>>,
    mass: Option<&Bound<'py, PyAny>>,
    radius: Option<&Bound<'py, PyAny>>,
    virial_parameter: Option<&Bound<'py, PyAny>>,
    spectral_index: Option<&Bound<'py, PyAny>>,
    solenoidal_fraction: Option<&Bound<'py, PyAny>>,
    turbulence_grid: Option<&Bound<'py, PyAny>>,
    omega: Option<&Bound<'py, PyAny>>,
    seed: Option<&Bound<'py, PyAny>>,
    G: Option<&Bound<'py, PyAny>>,
    u: Option<&Bound<'py, PyAny>>,
    threads: Option<&Bound<'py, PyAny>>,
) -> PyResult<Bound<'py, pyo3::types::PyDict>> {
    let d = TurbulentCloud::default();
    let num = |o, name: &str, default: f64| opt(o, name, number).map(|v| v.unwrap_or(default));
    let int =
        |o, name: &str, default: usize| opt(o, name, integer).map(|v| v.unwrap_or(default as i64));
    let particles = count(
        int(particles, "particles", d.particles)?,
        "particles",
        100,
        1_000_000_000,
    )?;
    let mass = num(mass, "mass", d.mass)?;
    let mass = finite(mass, "mass", mass > 0.0, "finite and > 0")?;
    let radius = num(radius, "radius", d.radius)?;
    let radius = finite(radius, "radius", radius > 0.0, "finite and > 0")?;
    let alpha = num(virial_parameter, "virial_parameter", d.virial_parameter)?;
    let alpha = finite(alpha, "virial_parameter", alpha >= 0.0, "finite and >= 0")?;
    let n_k = num(spectral_index, "spectral_index", d.spectral_index)?;
    let n_k = finite(n_k, "spectral_index", true, "finite")?;
    let zeta = num(
        solenoidal_fraction,
        "solenoidal_fraction",
        d.solenoidal_fraction,
    )?;
    let zeta = finite(
        zeta,
        "solenoidal_fraction",
        (0.0..=1.0).contains(&zeta),
        "in [0, 1]",
    )?;
    let grid = count(
        int(turbulence_grid, "turbulence_grid", d.grid)?,
        "turbulence_grid",
        8,
        1024,
    )?;
    let omega = num(omega, "omega", d.omega)?;
    let omega = finite(omega, "omega", true, "finite")?;
    let seed = int(seed, "seed", d.seed as usize)?;
    let seed = u64::try_from(seed)
        .map_err(|_| PyValueError::new_err(format!("seed = {seed} must be >= 0")))?;
    let g = num(G, "G", 1.0)?;
    let g = finite(
        g,
        "G",
        g > 0.0,
        "finite and > 0 (the energy scale of the turbulence)",
    )?;
    let u0 = num(u, "u", 0.0)?;
    let u0 = finite(u0, "u", u0 >= 0.0, "finite and >= 0")?;
    let threads = threads_arg(threads)?;
    let cloud = TurbulentCloud {
        particles,
        mass,
        radius,
        virial_parameter: alpha,
        spectral_index: n_k,
        solenoidal_fraction: zeta,
        grid,
        omega,
        seed,
    };
    let p = py
        .detach(|| with_threads(threads, || set_up(&cloud, g, u0)))
        .map_err(PyRuntimeError::new_err)?
        // In Python's words: the key without its section.
        .map_err(|e| PyValueError::new_err(e.replace("[initial_conditions] ", "")))?;
    particle_dict(py, p.pos, p.vel, p.mass, Some(p.u))
}

pub fn register(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add_function(wrap_pyfunction!(ics_turbulent_cloud, m)?)
}
