//! The rotating collapse of Boss & Bodenheimer (1979, ApJ 234, 289), the "standard
//! isothermal test case" of Burkert & Bodenheimer (1993, MNRAS 264, 798), with the
//! barotropic stiffening above rho_c = 1e-14 g/cm^3 that lets it pass the first free-fall
//! time: the cloud collapses to a bar whose ends become a binary. Checked: the fragments
//! form, angular momentum and energy are conserved, and the time of first fragmentation
//! converges with N (a run at N against one at N/5, and that against N/25 where N/25 is
//! 2e4 or more: the series 2e4, 1e5, 5e5). Individual time steps
//! ([`cloud::BINS`] levels): at N = 5e5 they make 0.28 of the force evaluations of
//! stepping every particle at every step (docs/validation.md).

use super::{
    column_density, isolated_gas, max_or_nan, since, thinned, Check, Figure, Map, Method, Outcome,
    Panel, Plot, Progress,
};
use crate::clumps::{dense_clumps, Clump};
use crate::exact::spherical::{jeans_mass, unit_sphere_free_fall_time};
use crate::hydro::EquationOfState;
use crate::problems::rotating_collapse::{self as cloud, rho_crit, sound_speed, time_unit};
use crate::sim::Simulation;
use std::time::Instant;

const PROBLEM: &str = "rotating_collapse";

/// The smallest companion run of the series.
const SERIES_MIN_N: usize = 20_000;

/// The convergence of the fragmentation time is checked from this N on (its companion at
/// N/5 = 2e4, the smallest N of the series): below it the companion's smallest
/// resolvable mass (a kernel's worth of particles, Bate & Burkert 1997) is several Jeans
/// masses at rho_c and its fragmentation is the resolution's, not the physics'.
pub const CONVERGENCE_MIN_N: usize = 100_000;

/// The cloud ([`crate::problems::rotating_collapse`]) in code units, G = M = R = 1.
fn t_ff() -> f64 {
    unit_sphere_free_fall_time()
}

/// A run is stopped this long after its first fragmentation (the binary's members have
/// separated by then), or at `LATEST` if it never fragments.
const AFTER_FRAGMENTATION: f64 = 0.02;
const LATEST: f64 = 1.6;

/// What a run leaves.
struct Run {
    n: usize,
    steps: u64,
    /// Time (t_ff) of the first step with two or more fragments; NaN if none.
    t_frag: f64,
    /// The fragments at the end.
    fragments: Vec<Clump>,
    /// Per step: t / t_ff, |L_z - L_z(0)| / L_z(0), |E - E(0)| / |W(0)|, log10 max rho / rho_c.
    track: Vec<[f64; 4]>,
    /// The minimum fragment mass used (code units).
    min_mass: f64,
    /// The maps asked for.
    renders: Vec<Map>,
    /// Particle force evaluations (`N * steps` with one global step).
    updates: u64,
    bins: u32,
}

/// The Jeans mass at the critical density: the smallest mass that can fragment in the
/// isothermal phase, and so the smallest fragment counted, at any N.
fn jeans_mass_at_crit() -> f64 {
    jeans_mass(sound_speed(), rho_crit(), 1.0)
}

/// Peak over saddle density for two fragments to count apart.
const CONTRAST: f64 = 2.0;

/// The fragments of the gas now ([`dense_clumps`]): gas denser than rho_c, split at
/// saddles below half the lower peak, each fragment holding at least the Jeans mass at
/// rho_c and one kernel's worth of particles (the mean neighbour number).
fn fragments(sim: &Simulation) -> (Vec<Clump>, f64) {
    let p = &sim.particles;
    let support: Vec<f64> = p.h.iter().map(|h| crate::kernel::SUPPORT * h).collect();
    let m_mean = p.mass.iter().sum::<f64>() / p.len().max(1) as f64;
    let ngb = sim.last_density.mean_neighbours.max(1.0);
    let min_mass = jeans_mass_at_crit().max(ngb * m_mean);
    let clumps = dense_clumps(
        &p.pos,
        &p.mass,
        &p.rho,
        &support,
        rho_crit(),
        CONTRAST,
        min_mass,
    );
    (clumps, min_mass)
}

/// One run of the cloud at about `n` particles, mapped (`renders`) at t_ff, at the first
/// fragmentation and at the end.
fn cloud_run(
    n: usize,
    label: &str,
    renders: bool,
    method: Method,
    progress: &dyn Progress,
) -> Result<Run, String> {
    let p = cloud::cloud_on_glass(n, 1);
    let n = p.len();
    let c_s = sound_speed();
    let eos = EquationOfState::Barotropic {
        sound_speed: c_s,
        rho_crit: rho_crit(),
    };
    let start = Instant::now();
    let mut sim = isolated_gas(p, eos, label, method)?;
    let b0 = sim.budget();
    let (l0, e0, w0) = (
        b0.angular_momentum[2],
        b0.total_energy(),
        b0.potential.abs(),
    );
    let mut t_end = LATEST * t_ff();
    progress.begin(label, t_end);
    let mut track = Vec::new();
    let mut t_frag = f64::NAN;
    let mut next_render = [1.0, f64::NAN];
    let mut rendered = Vec::new();
    let mut min_mass = f64::NAN;
    let mut last = Vec::new();
    while sim.time < t_end * (1.0 - 1e-12) {
        sim.step(t_end - sim.time)
            .map_err(|e| format!("{label}: step {}: {e}", sim.step))?;
        let rho_max = sim.particles.rho.iter().copied().fold(0.0, f64::max);
        let t = sim.time / t_ff();
        // Budgets at synchronised states only (individual time steps: cycle ends); the
        // fragments at every step, from the predicted densities of inactive particles.
        if sim.synchronised() {
            let b = sim.budget();
            track.push([
                t,
                (b.angular_momentum[2] - l0).abs() / l0.abs(),
                (b.total_energy() - e0).abs() / w0,
                (rho_max / rho_crit()).log10(),
            ]);
        }
        if rho_max > rho_crit() {
            let (f, m) = fragments(&sim);
            min_mass = m;
            if f.len() >= 2 && t_frag.is_nan() {
                t_frag = t;
                t_end = (t + AFTER_FRAGMENTATION).min(LATEST) * t_ff();
                next_render[1] = t;
            }
            last = f;
        }
        if renders {
            // Renders at t_ff (the bar) and at the first fragmentation.
            let k = rendered.len();
            if k < 2 && t >= next_render[k] {
                let name = [
                    "rotating_collapse_tff.png",
                    "rotating_collapse_fragmentation.png",
                ];
                rendered.push(render_frame(&sim, name[k], n));
            }
        }
        progress.step(label, &sim, t_end, since(start));
    }
    progress.end();
    if renders {
        rendered.push(render_frame(&sim, "rotating_collapse_end.png", n));
    }
    Ok(Run {
        n,
        updates: sim.particle_updates(),
        bins: sim.timestep.bins,
        steps: sim.step,
        t_frag,
        fragments: last,
        track,
        min_mass,
        renders: rendered,
    })
}

fn render_frame(sim: &Simulation, file: &str, n: usize) -> Map {
    let name = format!("BB79 collapse, N = {n}, t = {:.3} t_ff", sim.time / t_ff());
    column_density(sim, 0.6, file, &name)
}

pub fn run(n: usize, method: Method, progress: &dyn Progress) -> Result<Outcome, String> {
    let start = Instant::now();
    let mut fine = cloud_run(n, PROBLEM, true, method, progress)?;
    // The series: N/5 from CONVERGENCE_MIN_N on, N/25 too where it is 2e4 or more.
    let mut coarse = Vec::new();
    if n >= CONVERGENCE_MIN_N {
        let label = "rotating_collapse (N/5)";
        coarse.push(cloud_run(n / 5, label, false, method, progress)?);
        if n / 25 >= SERIES_MIN_N {
            let label = "rotating_collapse (N/25)";
            coarse.push(cloud_run(n / 25, label, false, method, progress)?);
        }
    }
    let wall = start.elapsed().as_secs_f64();
    let worst = |r: &Run, k: usize| max_or_nan(r.track.iter().map(|s| s[k]));
    let frag_text = |r: &Run| {
        r.fragments
            .iter()
            .map(|c| format!("{:.3}", c.mass))
            .collect::<Vec<_>>()
            .join(", ")
    };
    let mut checks = vec![
        Check {
            problem: PROBLEM,
            name: format!(
                "fragments at the end (t_frag + {AFTER_FRAGMENTATION} t_ff), N = {}: 2 or more (value: 2 / count)",
                fine.n
            ),
            value: 2.0 / fine.fragments.len() as f64,
            tolerance: 1.0,
            why: "the published outcome of the test is a binary (two fragments at the ends \
                  of the bar); a fragment is gas above rho_c with a peak at least twice \
                  the saddle that joins it to another, of at least the Jeans mass at rho_c \
                  and one kernel's worth of particles"
                .into(),
        },
        Check {
            problem: PROBLEM,
            name: format!(
                "largest abs(L_z - L_z(0)) / L_z(0) up to the end, N = {}",
                fine.n
            ),
            value: worst(&fine, 1),
            tolerance: 0.01,
            why: "the issue's bound; the SPH forces are central and pairwise (L exact), \
                  so what is left is the FMM's force error"
                .into(),
        },
        Check {
            problem: PROBLEM,
            name: format!(
                "largest abs(E - E(0)) / abs(W(0)) up to the end, the EOS's work included, N = {}",
                fine.n
            ),
            value: worst(&fine, 2),
            tolerance: 0.01,
            why: "1%, the bound of the Evrard test; the barotropic EOS's change of u is \
                  booked as radiated energy"
                .into(),
        },
    ];
    let mut convergence = String::new();
    let mut finer = &fine;
    for c in &coarse {
        checks.push(Check {
            problem: PROBLEM,
            name: format!(
                "time of first fragmentation, N = {} against N = {}: abs(difference) / t_frag(N)",
                finer.n, c.n
            ),
            value: (finer.t_frag - c.t_frag).abs() / finer.t_frag,
            tolerance: 0.05,
            why: "converged fragmentation (Bate & Burkert 1997, MNRAS 288, 1060: the \
                  minimum resolvable mass below the Jeans mass); NaN (failure) if \
                  either run does not fragment"
                .into(),
        });
        finer = c;
    }
    for c in &coarse {
        convergence += &format!(
            " N = {}: first fragmentation at {:.4} t_ff ({} steps, {:.2e} force \
             evaluations), fragment masses at the end {}.",
            c.n,
            c.t_frag,
            c.steps,
            c.updates as f64,
            frag_text(c)
        );
    }
    if coarse.is_empty() {
        convergence = format!(
            " The convergence of the fragmentation time with N is not checked at N < \
             {CONVERGENCE_MIN_N} (its N/5 companion would not resolve the Jeans mass at \
             rho_c)."
        );
    }
    let series = |r: &Run, k: usize| -> Vec<(f64, f64)> {
        thinned(&r.track, 300).map(|s| (s[0], s[k])).collect()
    };
    let runs: Vec<(String, &Run)> = std::iter::once(&fine)
        .chain(&coarse)
        .map(|r| (format!("N = {}", r.n), r))
        .collect();
    let panel =
        |ylabel: &str, k: usize| Panel::per_run("t / t_ff", ylabel, &runs, |r| series(r, k));
    let figure = Plot {
        file: "rotating_collapse.png".into(),
        title: "Rotating collapse (Boss & Bodenheimer 1979; barotropic above 1e-14 g/cm^3)".into(),
        panels: vec![
            panel("log10 max rho / rho_c", 3),
            panel("abs(L_z - L_z(0)) / L_z(0)", 1),
            panel("abs(E - E(0)) / abs(W(0))", 2),
        ],
    };
    let mut figures = vec![Figure::Plot(figure)];
    figures.extend(
        std::mem::take(&mut fine.renders)
            .into_iter()
            .map(Figure::Map),
    );
    Ok(Outcome {
        checks,
        figures,
        summary: format!(
            "BB79 cloud: 1 Msun, R = 5e16 cm, rho0 = 3.80e-18 g/cm^3, Omega = 7.2e-13 rad/s \
             (code {:.4}), c_s = 1.66e4 cm/s (code {:.4}; E_th/|W| = {:.3}), 10% m = 2 \
             perturbation of the masses; barotropic P = c_s^2 rho sqrt(1 + (rho / \
             rho_c)^(4/3)), rho_c = 1e-14 g/cm^3 (code {:.1}); t_ff = {:.3e} s. First \
             fragmentation (two fragments of at least {:.2e} M each) at {:.4} t_ff \
             (N = {}, {} steps, {}; {:.2e} force evaluations, {:.2} of N times the \
             steps); fragment masses at the end {}.{convergence} {wall:.0} s wall.",
            cloud::omega(),
            sound_speed(),
            2.5 * sound_speed().powi(2),
            rho_crit(),
            t_ff() * time_unit(),
            fine.min_mass,
            fine.t_frag,
            fine.n,
            fine.steps,
            match fine.bins {
                0 => "one global step".to_string(),
                b => format!("individual time steps in {b} levels of bins"),
            },
            fine.updates as f64,
            fine.updates as f64 / (fine.n as f64 * fine.steps.max(1) as f64),
            frag_text(&fine),
        ),
    })
}
