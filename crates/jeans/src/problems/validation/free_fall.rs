//! Pressure-free collapse of a uniform sphere (M = R = G = 1, at rest) against the analytic
//! free fall `r = r0 cos^2(beta)`, `beta + sin(beta) cos(beta) = (pi/2) t / t_ff`: the
//! interior shells to the shell theorem's accuracy, the edge converging with N.

/// The particle number of the published figures (docs/validation.md).
pub const DEFAULT_N: usize = 16_000;

use super::{
    column_density, isolated_gas, lagrangian_radii, max_or_nan, nan_max, since, thinned, Check,
    Colour, Curve, Figure, Map, Method, Outcome, Panel, Plot, Progress,
};
use crate::exact::spherical::{free_fall_radius, unit_sphere_free_fall_time};
use crate::hydro::EquationOfState;
use std::time::Instant;

/// Mass fractions whose Lagrangian radii the free-fall problem follows; the first
/// `INTERIOR` are the interior shells.
const SHELLS: [f64; 5] = [0.1, 0.25, 0.5, 0.75, 0.9];
const INTERIOR: usize = 3;

/// The free fall is followed to this fraction of t_ff ("until near t_ff"): the sphere has
/// shrunk to 0.35 of its radius and its density risen 23-fold.
const FREE_FALL_END: f64 = 0.9;

/// One free-fall run: `r / r(0)` of every shell at every step (time in t_ff), the largest
/// energy error relative to |W(0)|, the particle and step counts.
struct FreeFallRun {
    track: Vec<(f64, Vec<f64>)>,
    energy_error: f64,
    n: usize,
    steps: u64,
    /// The last state's map, if asked for.
    map: Option<Map>,
}

impl FreeFallRun {
    /// The largest |r / r_exact - 1| of the shells `shells` up to `upto` t_ff.
    fn worst(&self, shells: std::ops::Range<usize>, upto: f64) -> f64 {
        max_or_nan(
            self.track
                .iter()
                .filter(|(t, _)| *t <= upto + 1e-12)
                .flat_map(|(t, r)| {
                    let want = free_fall_radius(*t);
                    r[shells.clone()]
                        .iter()
                        .map(move |r| (r / want - 1.0).abs())
                }),
        )
    }
}

/// Pressure-free collapse of a uniform sphere (M = R = G = 1, at rest) from a glass of
/// about `n` particles, to [`FREE_FALL_END`] t_ff. "Pressure-free" is gas at E_th/|W| =
/// 1e-4 (isothermal, c_s = 0.00632): its pressure gradient is ~1e-4 of gravity at the
/// start and falls relative to it as the sphere contracts (rho against rho^(4/3)). The
/// last state is mapped (column density) for the file `render` if given.
fn free_fall_run(
    n: usize,
    label: &str,
    render: Option<&str>,
    method: Method,
    progress: &dyn Progress,
) -> Result<FreeFallRun, String> {
    let t_ff = unit_sphere_free_fall_time();
    // |W| = 3/5 G M^2 / R; E_th = 3/2 M c_s^2 for an isothermal gas.
    let c_s = (1e-4 * 0.6 / 1.5f64).sqrt();
    let p = crate::ics::sphere::uniform_gas_sphere(n, 1.5 * c_s * c_s, 1);
    let n = p.len();
    let start = Instant::now();
    let mut sim = isolated_gas(
        p,
        EquationOfState::Isothermal { sound_speed: c_s },
        label,
        method,
    )?;
    let r0 = lagrangian_radii(&sim, &SHELLS);
    let e0 = sim.budget();
    let t_end = FREE_FALL_END * t_ff;
    progress.begin(label, t_end);
    let mut track: Vec<(f64, Vec<f64>)> = vec![(0.0, vec![1.0; SHELLS.len()])];
    let mut energy_error: f64 = 0.0;
    while sim.time < t_end * (1.0 - 1e-12) {
        sim.step(t_end - sim.time)
            .map_err(|e| format!("{label}: step {}: {e}", sim.step))?;
        let r = lagrangian_radii(&sim, &SHELLS);
        track.push((
            sim.time / t_ff,
            r.iter().zip(&r0).map(|(r, r0)| r / r0).collect(),
        ));
        if sim.synchronised() {
            let b = sim.budget();
            energy_error = nan_max(
                energy_error,
                (b.total_energy() - e0.total_energy()).abs() / e0.potential.abs(),
            );
        }
        progress.step(label, &sim, t_end, since(start));
    }
    progress.end();
    Ok(FreeFallRun {
        track,
        energy_error,
        n,
        steps: sim.step,
        map: render.map(|file| column_density(&sim, 1.0, file, "Free fall")),
    })
}

/// The free-fall problem: a run at about `n` particles and one at n/8 (the edge's
/// convergence), checked against the analytic free fall; the figure `free_fall.png`.
pub fn run(n: usize, method: Method, progress: &dyn Progress) -> Result<Outcome, String> {
    const PROBLEM: &str = "free_fall";
    let start = Instant::now();
    let mut fine = free_fall_run(n, PROBLEM, Some("free_fall_end.png"), method, progress)?;
    let coarse = free_fall_run((n / 8).max(1), "free_fall (n/8)", None, method, progress)?;
    let wall = start.elapsed().as_secs_f64();
    let all = 0..SHELLS.len();
    let outer = SHELLS.len() - 1;
    let edge = |r: &FreeFallRun| r.worst(outer..outer + 1, FREE_FALL_END);
    let checks = vec![
        Check {
            problem: PROBLEM,
            name: format!(
                "largest relative error of the 10, 25 and 50% Lagrangian radii up to {FREE_FALL_END} t_ff, N = {}",
                fine.n
            ),
            value: fine.worst(0..INTERIOR, FREE_FALL_END),
            tolerance: 0.02,
            why: "by the shell theorem an interior shell feels only the mass inside it, so \
                  the edge's errors do not reach it; what is left is the glass's density \
                  noise and the softening near the centre (measured 0.13% at N = 16,000 and \
                  0.07% at N = 1.4e5)"
                .into(),
        },
        Check {
            problem: PROBLEM,
            name: format!(
                "error of the 90% shell at {FREE_FALL_END} t_ff, N = {} against N = {}",
                fine.n, coarse.n
            ),
            value: edge(&fine) / edge(&coarse),
            tolerance: 0.6,
            why: "the outer shells lag the free fall by the softened, smoothed free surface \
                  and the viscosity there (both act over ~h), an error that must shrink at \
                  least like h ~ N^(-1/3) (0.5 for 8x the particles; 0.6 leaves room for \
                  noise)"
                .into(),
        },
        Check {
            problem: PROBLEM,
            name: format!(
                "largest energy error abs(E(t) - E(0)) / abs(W(0)) up to {FREE_FALL_END} t_ff, N = {}",
                fine.n
            ),
            value: fine.energy_error,
            tolerance: 1e-2,
            why: "the global leapfrog step as the collapse speeds up and the FMM's \
                  1e-3-level force errors; 1% is the issue's bound for the Evrard collapse"
                .into(),
        },
    ];
    let names: Vec<String> = SHELLS
        .iter()
        .map(|q| format!("{:.0}% of the mass", 100.0 * q))
        .collect();
    let curves_of = |run: &FreeFallRun, error: bool| -> Vec<Curve> {
        all.clone()
            .map(|s| Curve {
                name: names[s].clone(),
                colour: Colour::Series(s),
                points: thinned(&run.track, 60)
                    .map(|(t, r)| {
                        let y = if error {
                            100.0 * (r[s] / free_fall_radius(*t) - 1.0)
                        } else {
                            r[s]
                        };
                        (*t, y)
                    })
                    .collect(),
            })
            .collect()
    };
    let mut radii = curves_of(&fine, false);
    radii.push(Curve {
        name: "analytic free fall".into(),
        colour: Colour::Black,
        points: (0..=90)
            .map(|i| {
                let t = i as f64 / 90.0 * FREE_FALL_END;
                (t, free_fall_radius(t))
            })
            .collect(),
    });
    let title = format!(
        "Pressure-free collapse of a uniform sphere: Lagrangian radii against the analytic free fall (N = {} and {})",
        fine.n, coarse.n
    );
    let xlabel = "t / t_ff";
    let plot = Plot {
        file: "free_fall.png".into(),
        title,
        panels: vec![
            Panel {
                xlabel: xlabel.into(),
                ylabel: "r / r(0)".into(),
                curves: radii,
            },
            Panel {
                xlabel: xlabel.into(),
                ylabel: format!("error, percent (N = {})", fine.n),
                curves: curves_of(&fine, true),
            },
            Panel {
                xlabel: xlabel.into(),
                ylabel: format!("error, percent (N = {})", coarse.n),
                curves: curves_of(&coarse, true),
            },
        ],
    };
    let mut figures = vec![Figure::Plot(plot)];
    figures.extend(fine.map.take().map(Figure::Map));
    Ok(Outcome {
        checks,
        figures,
        summary: format!(
            "Uniform sphere, M = R = G = 1, at rest, E_th/|W| = 1e-4 (isothermal), from a \
             glass; Wendland C2, artificial viscosity (alpha = 1, Balsara), adaptive \
             softening, FMM p = 5, theta = 0.55. N = {} ({} steps) and N = {} ({} steps) to \
             t = {FREE_FALL_END} t_ff, {wall:.0} s wall in all. The 90% shell lags the \
             free fall by {:.1}% at N = {} and {:.1}% at N = {}. Reference: every shell \
             follows r = r0 cos^2(beta), beta + sin(beta) cos(beta) = (pi/2) t / t_ff, \
             t_ff = pi / sqrt(8).",
            fine.n,
            fine.steps,
            coarse.n,
            coarse.steps,
            100.0 * edge(&fine),
            fine.n,
            100.0 * edge(&coarse),
            coarse.n
        ),
    })
}
