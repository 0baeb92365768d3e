//! `jeans validate`: the standard test problems of self-gravitating gas, each run against
//! a reference that cannot agree by accident (an analytic solution, a published figure).
//! A problem draws its figures and returns its checks (a measured value against a
//! tolerance); the checks go to a markdown table and the exit status is non-zero if any
//! fails.

use indicatif::{ProgressBar, ProgressStyle};
use jeans::boundary::Boundary;
use jeans::gravity::fmm::GravityParams;
use jeans::hydro::EquationOfState;
use jeans::integrate::timestep::TimestepParams;
use jeans::kernel::KernelKind;
use jeans::sim::{GravityConfig, Simulation, SphConfig};
use jeans_io::plot::{xy_figure, Curve, XyPanel, COLOURS, MORE_COLOURS};
use std::fmt::Write as _;
use std::io::IsTerminal;
use std::path::{Path, PathBuf};
use std::time::Instant;

/// The problems `jeans validate` knows, in the order `all` runs them.
pub const PROBLEMS: [&str; 1] = ["free_fall"];

/// One measured figure of a problem against its tolerance.
pub struct Check {
    pub problem: &'static str,
    pub name: String,
    pub value: f64,
    pub tolerance: f64,
    /// Why the tolerance is what it is.
    pub why: String,
}

impl Check {
    pub fn passed(&self) -> bool {
        self.value.is_finite() && self.value <= self.tolerance
    }
}

/// What a problem leaves: its checks and the figures it wrote (paths).
struct Outcome {
    checks: Vec<Check>,
    figures: Vec<PathBuf>,
    /// One line on the run: particles, steps, wall time.
    summary: String,
}

/// Runs `problem` (a name of [`PROBLEMS`] or `all`) with about `n` particles (each problem's
/// own default if None), writes the figures into `out_dir` and the table of checks to
/// `table` (default `out_dir/validation.md`). Returns whether every check passed.
pub fn validate(
    problem: &str,
    n: Option<usize>,
    out_dir: &Path,
    table: Option<&Path>,
    threads: usize,
) -> Result<bool, String> {
    let name = problem.replace('-', "_");
    let chosen: Vec<&str> = if name == "all" {
        PROBLEMS.to_vec()
    } else if let Some(p) = PROBLEMS.iter().find(|p| **p == name) {
        vec![*p]
    } else {
        return Err(format!(
            "validate: unknown problem {problem:?} (one of {}, or all)",
            PROBLEMS.join(", ")
        ));
    };
    if n == Some(0) {
        return Err("validate: --n 0: need at least one particle".into());
    }
    std::fs::create_dir_all(out_dir)
        .map_err(|e| format!("cannot create output folder {}: {e}", out_dir.display()))?;
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(threads)
        .build()
        .map_err(|e| format!("cannot start {threads} threads: {e}"))?;
    let mut outcomes = Vec::new();
    for p in chosen {
        let o = pool.install(|| match p {
            "free_fall" => free_fall(n.unwrap_or(FREE_FALL_N), out_dir),
            _ => unreachable!("every name of PROBLEMS has a run"),
        })?;
        for c in &o.checks {
            println!(
                "{}: {}: {:.3e} (tolerance {:.1e}) {}",
                c.problem,
                c.name,
                c.value,
                c.tolerance,
                if c.passed() { "ok" } else { "FAILED" }
            );
        }
        outcomes.push((p, o));
    }
    let table_path = table
        .map(Path::to_path_buf)
        .unwrap_or_else(|| out_dir.join("validation.md"));
    // The command as a user types it (not the binary's path).
    let args: Vec<String> = std::env::args().skip(1).collect();
    let command = format!("jeans {}", args.join(" "));
    let md = table_markdown(&outcomes, &table_path, &command);
    if let Some(dir) = table_path.parent().filter(|d| !d.as_os_str().is_empty()) {
        std::fs::create_dir_all(dir)
            .map_err(|e| format!("cannot create folder {}: {e}", dir.display()))?;
    }
    std::fs::write(&table_path, md)
        .map_err(|e| format!("cannot write {}: {e}", table_path.display()))?;
    let failed: Vec<&Check> = outcomes
        .iter()
        .flat_map(|(_, o)| &o.checks)
        .filter(|c| !c.passed())
        .collect();
    println!(
        "validate: {} checks, {} failed; table {}",
        outcomes.iter().map(|(_, o)| o.checks.len()).sum::<usize>(),
        failed.len(),
        table_path.display()
    );
    Ok(failed.is_empty())
}

/// The markdown table of every check, with links to the figures relative to the table.
fn table_markdown(outcomes: &[(&str, Outcome)], table: &Path, command: &str) -> String {
    let mut s = String::new();
    let _ = writeln!(s, "# Validation\n");
    let _ = writeln!(
        s,
        "Made by `{command}`. Each check is a measured figure against its tolerance; the run \
         fails if any is out of it.\n"
    );
    let _ = writeln!(
        s,
        "| problem | check | measured | tolerance | result | why this tolerance |"
    );
    let _ = writeln!(s, "|---|---|---|---|---|---|");
    for (_, o) in outcomes {
        for c in &o.checks {
            let _ = writeln!(
                s,
                "| {} | {} | {:.3e} | {:.1e} | {} | {} |",
                c.problem,
                c.name,
                c.value,
                c.tolerance,
                if c.passed() { "ok" } else { "**failed**" },
                c.why
            );
        }
    }
    for (p, o) in outcomes {
        let _ = writeln!(s, "\n## {p}\n\n{}\n", o.summary);
        for f in &o.figures {
            let _ = writeln!(s, "![{p}]({})", relative_to(f, table));
        }
    }
    s
}

/// `path` as a link from the folder of `from` where it lies below it, else as given.
fn relative_to(path: &Path, from: &Path) -> String {
    let base = from.parent().unwrap_or(Path::new(""));
    path.strip_prefix(base)
        .unwrap_or(path)
        .to_string_lossy()
        .into_owned()
}

/// A progress bar over simulated time (hidden when stderr is not a terminal).
fn progress(t_end: f64, what: &str) -> ProgressBar {
    let bar = if std::io::stderr().is_terminal() {
        ProgressBar::new(1000)
    } else {
        ProgressBar::hidden()
    };
    bar.set_style(
        ProgressStyle::with_template("{bar:40.cyan/blue} {percent:>3}% {msg}")
            .unwrap_or_else(|_| ProgressStyle::default_bar()),
    );
    bar.set_message(format!("{what}: t = 0 / {t_end:.4}"));
    bar
}

/// Updates the bar: simulated time, step and the ETA from simulated time per wall second.
fn tick(bar: &ProgressBar, what: &str, sim: &Simulation, t_end: f64, start: Instant) {
    let wall = start.elapsed().as_secs_f64();
    let eta = (sim.time > 0.0).then(|| (t_end - sim.time).max(0.0) * wall / sim.time);
    bar.set_position((sim.time / t_end * 1000.0).clamp(0.0, 1000.0) as u64);
    bar.set_message(format!(
        "{what}: t = {:.4} / {t_end:.4}, step {}, ETA {}",
        sim.time,
        sim.step,
        eta.map_or("?".into(), |e| format!("{e:.0} s"))
    ));
}

/// Default particle number of the free-fall problem (a 2 x 2 x 2 glass tiling cut to the
/// sphere gives 17,167).
const FREE_FALL_N: usize = 17_000;

/// Mass fractions whose Lagrangian radii the free-fall problem follows; the first
/// `INTERIOR` are the interior shells.
const SHELLS: [f64; 5] = [0.1, 0.25, 0.5, 0.75, 0.9];
const INTERIOR: usize = 3;

/// The free fall is followed to this fraction of t_ff ("until near t_ff"): the sphere has
/// shrunk to 0.35 of its radius and its density risen 23-fold.
const FREE_FALL_END: f64 = 0.9;

/// `r(t) / r(0)` of a pressure-free uniform sphere, for every shell alike: `r = r0 cos^2
/// beta` with `beta + sin(beta) cos(beta) = (pi/2) t / t_ff` (e.g. Binney & Tremaine 2008,
/// eq. 2.264, the radial Kepler orbit of zero energy at apocentre `r0`), solved by
/// bisection (the left side rises monotonically from 0 to pi/2). Zero at and after t_ff.
pub fn free_fall_radius(t_over_tff: f64) -> f64 {
    if t_over_tff >= 1.0 {
        return 0.0;
    }
    let target = std::f64::consts::FRAC_PI_2 * t_over_tff.max(0.0);
    let (mut lo, mut hi) = (0.0f64, std::f64::consts::FRAC_PI_2);
    for _ in 0..80 {
        let mid = 0.5 * (lo + hi);
        if mid + mid.sin() * mid.cos() < target {
            lo = mid;
        } else {
            hi = mid;
        }
    }
    let beta = 0.5 * (lo + hi);
    beta.cos().powi(2)
}

/// Radii about the centre of mass enclosing the mass fractions `shells`.
fn lagrangian_radii(sim: &Simulation, shells: &[f64]) -> Vec<f64> {
    let p = &sim.particles;
    let m: f64 = p.mass.iter().sum();
    let mut c = [0.0; 3];
    for (x, &mi) in p.pos.iter().zip(&p.mass) {
        for k in 0..3 {
            c[k] += mi * x[k] / m;
        }
    }
    let mut r: Vec<(f64, f64)> = p
        .pos
        .iter()
        .zip(&p.mass)
        .map(|(x, &mi)| {
            let d = [x[0] - c[0], x[1] - c[1], x[2] - c[2]];
            ((d[0] * d[0] + d[1] * d[1] + d[2] * d[2]).sqrt(), mi)
        })
        .collect();
    r.sort_by(|a, b| a.0.total_cmp(&b.0));
    let mut out = Vec::with_capacity(shells.len());
    let (mut acc, mut k) = (0.0, 0);
    for &q in shells {
        while k < r.len() && acc + r[k].1 < q * m {
            acc += r[k].1;
            k += 1;
        }
        out.push(r[k.min(r.len() - 1)].0);
    }
    out
}

/// One free-fall run: `r / r(0)` of every shell at every step (time in t_ff), the largest
/// energy error relative to |W(0)|, the particle and step counts.
struct FreeFallRun {
    track: Vec<(f64, Vec<f64>)>,
    energy_error: f64,
    n: usize,
    steps: u64,
}

impl FreeFallRun {
    /// The largest |r / r_exact - 1| of the shells `shells` up to `upto` t_ff.
    fn worst(&self, shells: std::ops::Range<usize>, upto: f64) -> f64 {
        self.track
            .iter()
            .filter(|(t, _)| *t <= upto + 1e-12)
            .flat_map(|(t, r)| {
                let want = free_fall_radius(*t);
                r[shells.clone()]
                    .iter()
                    .map(move |r| (r / want - 1.0).abs())
            })
            .fold(0.0, f64::max)
    }
}

/// Pressure-free collapse of a uniform sphere (M = R = G = 1, at rest) from a glass of
/// about `n` particles, to [`FREE_FALL_END`] t_ff. "Pressure-free" is gas at E_th/|W| =
/// 1e-4 (isothermal, c_s = 0.00632): its pressure gradient is ~1e-4 of gravity at the
/// start and falls relative to it as the sphere contracts (rho against rho^(4/3)).
fn free_fall_run(n: usize, label: &str) -> Result<FreeFallRun, String> {
    // rotating_cloud cuts a glass tiling of 4096 particles per tile of [-1, 1]^3 to the
    // unit sphere: 4096 k^3 pi/6 particles.
    let per_tile = 4096.0 * std::f64::consts::PI / 6.0;
    let k = ((n as f64 / per_tile).cbrt().round() as usize).max(1);
    let mut p = jeans::ics::sphere::rotating_cloud(k, 0.0, 0.0, 1);
    let t_ff = std::f64::consts::PI / 8f64.sqrt();
    // |W| = 3/5 G M^2 / R; E_th = 3/2 M c_s^2 for an isothermal gas.
    let c_s = (1e-4 * 0.6 / 1.5f64).sqrt();
    p.u = vec![1.5 * c_s * c_s; p.len()];
    let config = SphConfig::with_kernel(
        KernelKind::WendlandC2,
        EquationOfState::Isothermal { sound_speed: c_s },
    );
    let gravity = GravityConfig {
        params: GravityParams::default(),
        softening: 0.0,
        collisionless_softening: 0.0,
        adaptive_softening: true,
    };
    let n = p.len();
    let start = Instant::now();
    let mut sim = Simulation::with_gravity(
        p,
        jeans::Particles::default(),
        Boundary::Open,
        config,
        TimestepParams::default(),
        0.0,
        gravity,
    )
    .map_err(|e| format!("{label}: {e}"))?;
    let r0 = lagrangian_radii(&sim, &SHELLS);
    let e0 = sim.budget();
    let t_end = FREE_FALL_END * t_ff;
    let bar = progress(t_end, label);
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
        let b = sim.budget();
        energy_error =
            energy_error.max((b.total_energy() - e0.total_energy()).abs() / e0.potential.abs());
        tick(&bar, label, &sim, t_end, start);
    }
    bar.finish_and_clear();
    Ok(FreeFallRun {
        track,
        energy_error,
        n,
        steps: sim.step,
    })
}

/// The free-fall problem: a run at about `n` particles and one at n/8 (the edge's
/// convergence), checked against the analytic free fall; the figure `free_fall.png`.
fn free_fall(n: usize, out_dir: &Path) -> Result<Outcome, String> {
    const PROBLEM: &str = "free_fall";
    let start = Instant::now();
    let fine = free_fall_run(n, PROBLEM)?;
    let coarse = free_fall_run((n / 8).max(1), "free_fall (n/8)")?;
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
                  noise and the softening near the centre (0.3% measured at N = 1.7e4, 0.8% \
                  at 2e3)"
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
    let figure = out_dir.join("free_fall.png");
    let colours: Vec<_> = COLOURS.iter().chain(&MORE_COLOURS).copied().collect();
    let names: Vec<String> = SHELLS
        .iter()
        .map(|q| format!("{:.0}% of the mass", 100.0 * q))
        .collect();
    let curves_of = |run: &FreeFallRun, error: bool| -> Vec<Curve> {
        let stride = (run.track.len() / 60).max(1);
        all.clone()
            .map(|s| Curve {
                name: &names[s],
                colour: colours[s % colours.len()],
                points: run
                    .track
                    .iter()
                    .step_by(stride)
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
        name: "analytic free fall",
        colour: [0, 0, 0],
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
    let err_fine = format!("error, percent (N = {})", fine.n);
    let err_coarse = format!("error, percent (N = {})", coarse.n);
    xy_figure(
        &title,
        &[
            XyPanel {
                xlabel,
                ylabel: "r / r(0)",
                curves: radii,
            },
            XyPanel {
                xlabel,
                ylabel: &err_fine,
                curves: curves_of(&fine, true),
            },
            XyPanel {
                xlabel,
                ylabel: &err_coarse,
                curves: curves_of(&coarse, true),
            },
        ],
    )
    .write_png(&figure)?;
    Ok(Outcome {
        checks,
        figures: vec![figure],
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

#[cfg(test)]
mod tests {
    use super::*;

    /// The analytic free fall against its own closed forms: r(0) = 1, t(r = 1/2) =
    /// (pi/4 + 1/2) / (pi/2) t_ff (beta = pi/4), and r -> 0 at t_ff.
    #[test]
    fn free_fall_radius_matches_the_cycloid() {
        assert!((free_fall_radius(0.0) - 1.0).abs() < 1e-15);
        let t_half = (std::f64::consts::FRAC_PI_4 + 0.5) / std::f64::consts::FRAC_PI_2;
        assert!((free_fall_radius(t_half) - 0.5).abs() < 1e-12);
        assert!(free_fall_radius(0.999_999) < 1e-2);
        assert_eq!(free_fall_radius(1.0), 0.0);
        // Early on r = 1 - (t/t_ff)^2 pi^2/8 + ... (constant deceleration GM/R^2 = 1).
        let t = 1e-3;
        let expect = 1.0 - 0.5 * (t * std::f64::consts::PI / 8f64.sqrt()).powi(2);
        assert!((free_fall_radius(t) - expect).abs() < 1e-9);
    }
}
