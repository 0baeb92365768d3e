//! The isothermal sphere bounded by pressure (Bonnor-Ebert): a stable one, cut at
//! `xi_0 = 5` (below the critical 6.451), set up from the isothermal Lane-Emden solution and
//! held by the external pressure of its edge, must stay in equilibrium for 10
//! sound-crossing times.

/// The particle number of the published figures (docs/validation.md).
pub const DEFAULT_N: usize = 20_000;

use super::{
    binned_density_error, isolated_gas_with, mean, nan_max, radial_bins, since, thinned, Check,
    Colour, Curve, Figure, Method, Outcome, Panel, Plot, Progress,
};
use crate::exact::lane_emden::BonnorEbert;
use crate::hydro::EquationOfState;
use crate::kernel::KernelKind;
use crate::sim::SphConfig;
use std::time::Instant;

const PROBLEM: &str = "bonnor_ebert";

/// The dimensionless radius of the sphere: stable (< 6.451), with a centre-to-edge
/// density contrast of 7.7, so that the profile is far from uniform.
const XI0: f64 = 5.0;

/// The relaxation before the run: this many sound-crossing times with the velocities
/// damped on the time scale `DAMPING` t_sc, then set to zero.
const RELAX_CROSSINGS: f64 = 3.0;
const DAMPING: f64 = 0.25;

/// The density is compared inside this radius (R = 1): the outer layer, where the
/// kernel's deficit at the free surface is met by the external pressure, is left out as
/// in the polytrope.
const R_COMPARED: f64 = 0.8;

/// At the default N of 2e4: ~17 min on 2 cores (the CI runs 4000).
pub fn run(n: usize, method: Method, progress: &dyn Progress) -> Result<Outcome, String> {
    let start = Instant::now();
    let sphere = BonnorEbert::new(XI0);
    let p = crate::ics::sphere::bonnor_ebert_sphere(n, &sphere, 1);
    let n = p.len();
    let eos = EquationOfState::Isothermal {
        sound_speed: sphere.sound_speed,
    };
    let config = SphConfig {
        external_pressure: sphere.external_pressure,
        ..SphConfig::with_kernel(KernelKind::WendlandC2, eos)
    };
    let mut sim = isolated_gas_with(p, config, PROBLEM, method)?;
    let t_sc = sphere.sound_crossing_time();
    // Relaxation: the glass stretched to the Lane-Emden profile is not the SPH
    // equilibrium at the free surface, where the kernel's missing neighbours leave the
    // outer layer's SPH pressure below P_ext; damped, it settles there instead of ringing.
    let t_relax = RELAX_CROSSINGS * t_sc;
    progress.begin("bonnor_ebert relaxation", t_relax);
    while sim.time < t_relax * (1.0 - 1e-12) {
        let t0 = sim.time;
        sim.step(t_relax - sim.time)
            .map_err(|e| format!("{PROBLEM}: relaxation step {}: {e}", sim.step))?;
        let damping = (-(sim.time - t0) / (DAMPING * t_sc)).exp();
        for v in sim.particles.vel.iter_mut() {
            *v = v.map(|x| x * damping);
        }
        progress.step(PROBLEM, &sim, t_relax, since(start));
    }
    progress.end();
    for v in sim.particles.vel.iter_mut() {
        *v = [0.0; 3];
    }
    let relaxed = binned_density_error(&sim.particles, |r| sphere.density(r), R_COMPARED, 20);
    let relaxed_profile = log_density_profile(&sim.particles, 30, 1.2);
    let relax_steps = sim.step;
    let t_end = t_relax + 10.0 * t_sc;
    progress.begin(PROBLEM, t_end);
    let b0 = sim.budget();
    let mut kinetic: Vec<(f64, f64)> = vec![(0.0, 0.0)];
    let (mut worst_kinetic, mut worst_energy) = (0.0f64, 0.0f64);
    while sim.time < t_end * (1.0 - 1e-12) {
        sim.step(t_end - sim.time)
            .map_err(|e| format!("{PROBLEM}: step {}: {e}", sim.step))?;
        if sim.synchronised() {
            let b = sim.budget();
            let ratio = b.kinetic / b.potential.abs();
            worst_kinetic = nan_max(worst_kinetic, ratio);
            worst_energy = nan_max(
                worst_energy,
                (b.total_energy() - b0.total_energy()).abs() / b0.potential.abs(),
            );
            kinetic.push(((sim.time - t_relax) / t_sc, ratio));
        }
        progress.step(PROBLEM, &sim, t_end, since(start));
    }
    progress.end();
    let at_end = binned_density_error(&sim.particles, |r| sphere.density(r), R_COMPARED, 20);
    let used: Vec<(f64, f64)> = at_end.iter().flatten().copied().collect();
    let l1 = mean(used.iter().map(|u| u.1.abs()));
    // How far the profile moved over the run: (1 + e_end) / (1 + e_relaxed) - 1 per bin
    // holding particles at both times (paired by bin, not by place in a filtered list).
    let moved = mean(at_end.iter().zip(&relaxed).filter_map(|b| match b {
        (Some(e), Some(r)) => Some(((1.0 + e.1) / (1.0 + r.1) - 1.0).abs()),
        _ => None,
    }));
    let profile = log_density_profile(&sim.particles, 30, 1.2);
    let checks = vec![
        Check {
            problem: PROBLEM,
            name: format!("largest kinetic energy / abs(W) over 10 sound-crossing times, N = {n}"),
            value: worst_kinetic,
            tolerance: 1e-3,
            why: "the issue's bound for a sphere in equilibrium".into(),
        },
        Check {
            problem: PROBLEM,
            name: format!(
                "L1 relative density error against Bonnor-Ebert inside {R_COMPARED} R after 10 \
                 sound-crossing times, N = {n}"
            ),
            value: l1,
            tolerance: density_tolerance(n),
            why: "the kernel's deficit at the free surface compresses the outer layer (~2h \
                  thick) and takes its mass from the core: measured 6.5% at N = 4000 and \
                  2.4% at 2e4 (as N^-0.6); 5% at N >= 2e4, 5% (2e4/N)^(1/2) below"
                .into(),
        },
        Check {
            problem: PROBLEM,
            name: format!(
                "L1 relative change of the density profile inside {R_COMPARED} R from the \
                 relaxed state over 10 sound-crossing times, N = {n}"
            ),
            value: moved,
            tolerance: 0.01,
            why: "the relaxed sphere must stay as it is: measured 0.22% at N = 4000 and 0.21% at \
                  2e4; 1% is about 5x that"
                .into(),
        },
        Check {
            problem: PROBLEM,
            name: format!(
                "largest abs(E - E0) / abs(W0) with E = K + U + W + P_ext V, over 10 \
                 sound-crossing times, N = {n}"
            ),
            value: worst_energy,
            tolerance: 1e-2,
            why: "the issue's energy bound of the Evrard collapse; the external term P_ext V \
                  is conserved with the rest (crates/jeans/tests/external_pressure.rs)"
                .into(),
        },
    ];
    let reference: Vec<(f64, f64)> = (0..=200)
        .map(|k| {
            let r = k as f64 / 200.0;
            (r, sphere.density(r).log10())
        })
        .collect();
    let figure = Plot {
        file: "bonnor_ebert.png".into(),
        title: format!("Bonnor-Ebert sphere, xi0 = {XI0}, N = {n}: relaxed, and 10 t_sc later"),
        panels: vec![
            Panel {
                xlabel: "r".into(),
                ylabel: "log10 rho".into(),
                curves: vec![
                    Curve {
                        name: "Bonnor-Ebert".into(),
                        colour: Colour::Series(1),
                        points: reference,
                    },
                    Curve {
                        name: "SPH relaxed".into(),
                        colour: Colour::Series(0),
                        points: relaxed_profile,
                    },
                    Curve {
                        name: "SPH 10 t_sc later".into(),
                        colour: Colour::Series(2),
                        points: profile,
                    },
                ],
            },
            Panel {
                xlabel: "r".into(),
                ylabel: "rho / rho_BE - 1".into(),
                curves: vec![
                    Curve {
                        name: "SPH relaxed".into(),
                        colour: Colour::Series(0),
                        points: relaxed.iter().flatten().copied().collect(),
                    },
                    Curve {
                        name: "SPH 10 t_sc later".into(),
                        colour: Colour::Series(2),
                        points: used,
                    },
                ],
            },
            Panel {
                xlabel: "t / t_sc after the relaxation".into(),
                ylabel: "kinetic / |W|".into(),
                curves: vec![Curve {
                    name: "kinetic / |W|".into(),
                    colour: Colour::Series(4),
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
            "Bonnor-Ebert sphere cut at xi_0 = {XI0} (stable below 6.451; density contrast \
             {:.2}), M = R = G = 1: isothermal, c_s = {:.4}, held by the external pressure \
             P_ext = c_s^2 rho(R) = {:.4e} (the momentum equation's P - P_ext, \
             `[hydro] external_pressure`), from the isothermal Lane-Emden solution \
             (crates/jeans/src/exact/lane_emden.rs) on a stretched glass of {n} particles. \
             Relaxed for {RELAX_CROSSINGS} sound-crossing times (t_sc = R/c_s = {t_sc:.4}) \
             with the velocities damped on {DAMPING} t_sc ({relax_steps} steps), then run \
             undamped from rest for 10 t_sc ({} steps); {wall:.0} s in all.",
            sphere.contrast(),
            sphere.sound_speed,
            sphere.external_pressure,
            sim.step - relax_steps
        ),
    })
}

/// `log10` of the mean density of the particles in each of `bins` equal bins of r (about
/// the centre of mass) out to `r_max`, at the bins' centres (empty bins left out).
fn log_density_profile(p: &crate::Particles, bins: usize, r_max: f64) -> Vec<(f64, f64)> {
    radial_bins(p, (0.0, r_max, bins), |r| r, |i, _, _| [p.rho[i]])
        .into_iter()
        .flatten()
        .map(|(r, [rho])| (r, rho.log10()))
        .collect()
}

/// The density check's tolerance at N particles: 5% at N >= 2e4, growing as N^-1/2 below,
/// as the surface layer's error does (see the check).
fn density_tolerance(n: usize) -> f64 {
    0.05 * (2e4 / n as f64).sqrt().max(1.0)
}
