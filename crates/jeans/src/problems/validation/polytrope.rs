//! The hydrostatic n = 1 polytrope (gamma = 2) from the Lane-Emden solution, which must
//! stay in equilibrium for 10 sound-crossing times.

/// The particle number of the published figures (docs/validation.md).
pub const DEFAULT_N: usize = 4_000;

use super::{
    binned_density_error, isolated_gas, mean, nan_max, since, thinned, Check, Colour, Curve,
    Figure, Method, Outcome, Panel, Plot, Progress,
};
use crate::hydro::EquationOfState;
use std::time::Instant;

/// The sound-crossing time of that polytrope, `int_0^R dr / c_s` with `c_s^2 = 2 K rho =
/// sin(pi r)/(pi r)`, by the midpoint rule in `x` where `r = 1 - x^2` (the integrand is then
/// finite at the surface).
fn polytrope_crossing_time() -> f64 {
    let n = 100_000;
    (0..n)
        .map(|i| {
            let x = (i as f64 + 0.5) / n as f64;
            let r = 1.0 - x * x;
            let c2 =
                2.0 * crate::ics::sphere::POLYTROPE_K * crate::ics::sphere::lane_emden_density(r);
            2.0 * x / c2.sqrt() / n as f64
        })
        .sum()
}

/// The hydrostatic n = 1 polytrope (gamma = 2, adiabatic) set up from the Lane-Emden
/// solution and run for 10 sound-crossing times: the kinetic energy must stay below 1e-3
/// of |W| and the density profile within 5% (L1, 20 bins inside 0.8 R) of Lane-Emden.
pub fn run(n: usize, method: Method, progress: &dyn Progress) -> Result<Outcome, String> {
    const PROBLEM: &str = "polytrope";
    let start = Instant::now();
    let k_poly = crate::ics::sphere::POLYTROPE_K;
    let p = crate::ics::sphere::polytrope_sphere(n, 1);
    let n = p.len();
    let eos = EquationOfState::Adiabatic { gamma: 2.0 };
    let mut sim = isolated_gas(p, eos, PROBLEM, method)?;
    // P = K rho^2 at the SPH density, not at the Lane-Emden one the set-up used (the two
    // differ most at the smoothed surface): u = K rho (gamma = 2), and the forces again.
    for i in 0..sim.particles.len() {
        sim.particles.u[i] = k_poly * sim.particles.rho[i];
    }
    sim.compute_forces()
        .map_err(|e| format!("{PROBLEM}: {e}"))?;
    let t_sc = polytrope_crossing_time();
    let t_end = 10.0 * t_sc;
    progress.begin(PROBLEM, t_end);
    let mut kinetic: Vec<(f64, f64)> = vec![(0.0, 0.0)];
    let mut worst_kinetic: f64 = 0.0;
    while sim.time < t_end * (1.0 - 1e-12) {
        sim.step(t_end - sim.time)
            .map_err(|e| format!("{PROBLEM}: step {}: {e}", sim.step))?;
        if sim.synchronised() {
            let b = sim.budget();
            let ratio = b.kinetic / b.potential.abs();
            worst_kinetic = nan_max(worst_kinetic, ratio);
            kinetic.push((sim.time / t_sc, ratio));
        }
        progress.step(PROBLEM, &sim, t_end, since(start));
    }
    progress.end();
    let used: Vec<(f64, f64)> = binned_density_error(
        &sim.particles,
        crate::ics::sphere::lane_emden_density,
        0.8,
        20,
    )
    .into_iter()
    .flatten()
    .collect();
    let l1 = mean(used.iter().map(|u| u.1.abs()));
    let checks = vec![
        Check {
            problem: PROBLEM,
            name: format!("largest kinetic energy / abs(W) over 10 sound-crossing times, N = {n}"),
            value: worst_kinetic,
            tolerance: 1e-3,
            why: "the issue's bound for a star in equilibrium".into(),
        },
        Check {
            problem: PROBLEM,
            name: format!("L1 relative density error against Lane-Emden inside 0.8 R after 10 sound-crossing times, N = {n}"),
            value: l1,
            tolerance: 0.05,
            why: "measured: the whole profile settles ~1.7% below Lane-Emden at N = 4000 \
                  (2.4% at 2000), as the star expands a little at its smoothed surface; 5% \
                  bounds that with room; the surface itself, where the kernel's deficit is \
                  larger, is left out"
                .into(),
        },
    ];
    let figure = Plot {
        file: "polytrope.png".into(),
        title: format!("n = 1 polytrope, N = {n}: after 10 sound-crossing times"),
        panels: vec![
            Panel {
                xlabel: "r".into(),
                ylabel: "rho / rho_Lane-Emden - 1".into(),
                curves: vec![Curve {
                    name: "SPH density, binned".into(),
                    colour: Colour::Series(0),
                    points: used.clone(),
                }],
            },
            Panel {
                xlabel: "t / t_sound-crossing".into(),
                ylabel: "kinetic / |W|".into(),
                curves: vec![Curve {
                    name: "kinetic / |W|".into(),
                    colour: Colour::Series(1),
                    points: thinned(&kinetic, 200).copied().collect(),
                }],
            },
        ],
    };
    let wall = start.elapsed().as_secs_f64();
    Ok(Outcome {
        checks,
        figures: vec![Figure::Plot(figure)],
        summary: format!(
            "n = 1 polytrope, M = R = G = 1, gamma = 2, P = (2/pi) rho^2, from the \
             Lane-Emden solution on a stretched glass of {n} particles, u set to K rho at \
             the SPH density; {} steps to 10 sound-crossing times (t = {t_end:.2}) in \
             {wall:.0} s.",
            sim.step
        ),
    })
}
