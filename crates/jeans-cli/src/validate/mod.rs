//! `jeans validate`: the standard test problems of self-gravitating gas, each run against
//! a reference that cannot agree by accident (an analytic solution, a published figure).
//! A problem draws its figures and returns its checks (a measured value against a
//! tolerance); the checks go to a markdown table and the exit status is non-zero if any
//! fails.

use indicatif::ProgressBar;
use jeans::boundary::Boundary;
use jeans::exact::spherical::{
    free_fall_radius, interpolate, unit_sphere_free_fall_time, SphericalGas, Zone,
};
use jeans::gravity::fmm::GravityParams;
use jeans::hydro::EquationOfState;
use jeans::integrate::timestep::TimestepParams;
use jeans::kernel::KernelKind;
use jeans::problems::Validation;
use jeans::sim::{GravityConfig, Simulation, SphConfig};
use jeans_io::plot::{xy_figure, Curve, XyPanel, COLOURS, MORE_COLOURS};
use std::fmt::Write as _;
use std::path::{Path, PathBuf};
use std::time::Instant;

mod bonnor_ebert;
mod jeans_stability;
mod rotating_collapse;
mod rotating_collapse_sinks;
mod shu_collapse;
mod sink_binary;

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

/// Runs `problem` (a name of [`Validation`] or `all`) with about `n` particles (each problem's
/// own default if None), writes the figures into `out_dir` and the table of checks to
/// `table` (default `out_dir/validation.md`), with `bins` levels of individual time steps
/// for every problem (each problem's own if None). Returns whether every check passed.
pub fn validate(
    problem: &str,
    n: Option<usize>,
    out_dir: &Path,
    table: Option<&Path>,
    threads: usize,
    (bins, viscosity_switch): (Option<u32>, &str),
) -> Result<bool, String> {
    let switch = match viscosity_switch {
        "constant" => false,
        "cullen_dehnen" => true,
        other => {
            return Err(format!(
                "validate: --viscosity-switch {other:?}: must be \"constant\" or \"cullen_dehnen\""
            ))
        }
    };
    let chosen: Vec<Validation> = if problem == "all" {
        Validation::ALL.to_vec()
    } else if let Some(p) = Validation::from_name(problem) {
        vec![p]
    } else {
        let names: Vec<&str> = Validation::ALL.iter().map(|p| p.name()).collect();
        return Err(format!(
            "validate: unknown problem {problem:?} (one of {}, or all)",
            names.join(", ")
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
        // The options reach each problem as arguments: N, and the method.
        let n = n.unwrap_or(p.default_n());
        let method = Method {
            bins: bins.unwrap_or(p.default_bins()),
            cullen_dehnen: switch,
        };
        let o = pool.install(|| match p {
            Validation::FreeFall => free_fall(n, out_dir, method),
            Validation::Evrard => evrard(n, out_dir, method),
            Validation::Polytrope => polytrope(n, out_dir, method),
            Validation::BonnorEbert => bonnor_ebert::bonnor_ebert(n, out_dir, method),
            Validation::JeansStability => jeans_stability::jeans_stability(n, out_dir, method),
            Validation::RotatingCollapse => {
                rotating_collapse::rotating_collapse(n, out_dir, method)
            }
            Validation::SinkBinary => sink_binary::sink_binary(n, out_dir, method),
            Validation::ShuCollapse => shu_collapse::shu_collapse(n, out_dir, method),
            Validation::RotatingCollapseSinks => {
                rotating_collapse_sinks::rotating_collapse_sinks(n, out_dir, method)
            }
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
        outcomes.push((p.name(), o));
    }
    let table_path = table
        .map(Path::to_path_buf)
        .unwrap_or_else(|| out_dir.join("validation.md"));
    // The command as a user types it (not the binary's path).
    let args: Vec<String> = std::env::args().skip(1).collect();
    let command = format!("jeans {}", args.join(" "));
    // Problems not run now keep their rows and sections from an existing table.
    let previous = std::fs::read_to_string(&table_path).unwrap_or_default();
    let md = table_markdown(&outcomes, &table_path, &command, &previous);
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
/// The problems of `outcomes` replace their rows and sections in `previous` (an earlier
/// table at the same place, or empty); the others' are kept as they were, each section
/// naming the command that made it, so that one problem can be validated again alone.
fn table_markdown(
    outcomes: &[(&str, Outcome)],
    table: &Path,
    command: &str,
    previous: &str,
) -> String {
    let old = PreviousTable::parse(previous);
    let mut rows = String::new();
    let mut sections = String::new();
    for p in Validation::ALL.map(Validation::name) {
        if let Some((_, o)) = outcomes.iter().find(|(q, _)| *q == p) {
            for c in &o.checks {
                let _ = writeln!(
                    rows,
                    "| {} | {} | {:.3e} | {:.1e} | {} | {} |",
                    c.problem,
                    c.name,
                    c.value,
                    c.tolerance,
                    if c.passed() { "ok" } else { "**failed**" },
                    c.why
                );
            }
            let _ = writeln!(
                sections,
                "\n## {p}\n\nMade by `{command}`.\n\n{}\n",
                o.summary
            );
            for f in &o.figures {
                let _ = writeln!(sections, "![{p}]({})", relative_to(f, table));
            }
        } else if let Some((r, sec)) = old.problem(p) {
            rows.push_str(&r);
            sections.push_str(&sec);
        }
    }
    let mut s = String::new();
    let _ = writeln!(s, "# Validation\n");
    let _ = writeln!(
        s,
        "Each section below names the command that made it. Each check is a measured figure \
         against its tolerance; the run fails if any is out of it.\n"
    );
    let _ = writeln!(
        s,
        "| problem | check | measured | tolerance | result | why this tolerance |"
    );
    let _ = writeln!(s, "|---|---|---|---|---|---|");
    s.push_str(&rows);
    s.push_str(&sections);
    s
}

/// An earlier docs table, read back by problem.
struct PreviousTable<'a> {
    text: &'a str,
    /// The one command of a table from before the sections named theirs.
    command: Option<&'a str>,
}

impl<'a> PreviousTable<'a> {
    fn parse(text: &'a str) -> Self {
        let command = text
            .lines()
            .find_map(|l| l.strip_prefix("Made by `"))
            .and_then(|l| l.split('`').next());
        PreviousTable { text, command }
    }

    /// Problem `p`'s table rows and its section (from its heading to the next), with the
    /// command line added where the section lacks one.
    fn problem(&self, p: &str) -> Option<(String, String)> {
        let prefix = format!("| {p} |");
        let rows: String = self
            .text
            .lines()
            .filter(|l| l.starts_with(&prefix))
            .map(|l| format!("{l}\n"))
            .collect();
        let heading = format!("\n## {p}\n");
        let start = self.text.find(&heading)?;
        let rest = &self.text[start + heading.len()..];
        let body = &rest[..rest.find("\n## ").map_or(rest.len(), |e| e + 1)];
        let body = body.trim_start_matches('\n');
        let named = body.starts_with("Made by `");
        let section = match (named, self.command) {
            (false, Some(c)) => format!("{heading}\nMade by `{c}`.\n\n{body}"),
            _ => format!("{heading}\n{body}"),
        };
        let section = format!("{}\n", section.trim_end_matches('\n'));
        Some((rows, section))
    }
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
    let bar = crate::run::time_bar();
    bar.set_message(format!("{what}: t = 0 / {t_end:.4}"));
    bar
}

/// Updates the bar: simulated time, step and the ETA from simulated time per wall second.
fn tick(bar: &ProgressBar, what: &str, sim: &Simulation, t_end: f64, start: Instant) {
    let eta = crate::run::eta_text(sim.time, t_end - sim.time, start.elapsed().as_secs_f64());
    bar.set_position(crate::run::bar_position(sim.time, t_end));
    bar.set_message(format!(
        "{what}: t = {:.4} / {t_end:.4}, step {}, ETA {eta}",
        sim.time, sim.step
    ));
}

/// Mass fractions whose Lagrangian radii the free-fall problem follows; the first
/// `INTERIOR` are the interior shells.
const SHELLS: [f64; 5] = [0.1, 0.25, 0.5, 0.75, 0.9];
const INTERIOR: usize = 3;

/// The free fall is followed to this fraction of t_ff ("until near t_ff"): the sphere has
/// shrunk to 0.35 of its radius and its density risen 23-fold.
const FREE_FALL_END: f64 = 0.9;

/// The larger of `a` and `b`, NaN if either is: a check's worst case must fail where the
/// run produced a NaN, which `f64::max` would skip.
fn nan_max(a: f64, b: f64) -> f64 {
    if a.is_nan() || b.is_nan() {
        f64::NAN
    } else {
        a.max(b)
    }
}

/// The largest of `values` by [`nan_max`] (0 if none).
fn max_or_nan(values: impl Iterator<Item = f64>) -> f64 {
    values.fold(0.0, nan_max)
}

/// The mean of `values`; NaN if there are none (so that a check over nothing fails).
fn mean(values: impl Iterator<Item = f64>) -> f64 {
    let (sum, n) = values.fold((0.0, 0usize), |(s, n), v| (s + v, n + 1));
    if n == 0 {
        f64::NAN
    } else {
        sum / n as f64
    }
}

/// The validation problems' gas: isolated, self-gravitating, Wendland C2 with the default
/// viscosity, adaptive softening (eps = 2h/3), FMM at its defaults, default time-step
/// criteria, with `bins` levels of individual time steps (0: one global step; a problem
/// passes its own unless `jeans validate --bins` gave one).
fn isolated_gas(
    p: jeans::Particles,
    eos: EquationOfState,
    label: &str,
    method: Method,
) -> Result<Simulation, String> {
    let config = SphConfig::with_kernel(KernelKind::WendlandC2, eos);
    isolated_gas_with(p, config, label, method)
}

/// The choices of `jeans validate` that every problem's gas takes: the levels of individual
/// time steps (`--bins`, else the problem's own) and the viscosity switch
/// (`--viscosity-switch cullen_dehnen`).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Method {
    pub bins: u32,
    pub cullen_dehnen: bool,
}

/// The viscosity the problems run with, for their summaries.
pub(crate) fn viscosity_text(method: Method) -> &'static str {
    if method.cullen_dehnen {
        "viscosity by the Cullen & Dehnen (2010) switch (alpha in [0, 1])"
    } else {
        "viscosity alpha = 1 with the Balsara switch"
    }
}

/// [`isolated_gas`] with SPH settings of its own (e.g. an external pressure).
fn isolated_gas_with(
    p: jeans::Particles,
    mut config: SphConfig,
    label: &str,
    method: Method,
) -> Result<Simulation, String> {
    if let (Some(v), true) = (config.viscosity.as_mut(), method.cullen_dehnen) {
        v.switch = Some(jeans::hydro::viscosity::CullenDehnen::default());
    }
    let timestep = TimestepParams {
        bins: method.bins,
        ..TimestepParams::default()
    };
    let gravity = GravityConfig {
        params: GravityParams::default(),
        softening: 0.0,
        collisionless_softening: 0.0,
        adaptive_softening: true,
    };
    Simulation::with_gravity(
        p,
        jeans::Particles::default(),
        Boundary::Open,
        config,
        timestep,
        0.0,
        gravity,
    )
    .map_err(|e| format!("{label}: {e}"))
}

/// A column-density render of the gas along z, `width` across, centred on its centre of
/// mass, to `path`.
fn render_column_density(
    sim: &Simulation,
    width: f64,
    path: &Path,
    name: &str,
) -> Result<(), String> {
    use jeans_io::render::{figure, picture, Frame, Gas, Quantity, RenderOptions};
    let p = &sim.particles;
    let (_, c, _) = centre_of_mass(p);
    let frame = Frame {
        gas: Gas {
            pos: p.pos.clone(),
            mass: p.mass.clone(),
            h: p.h.clone(),
            u: p.u.clone(),
        },
        sinks: (0..sim.sinks.len())
            .map(|k| jeans_io::render::SinkMark {
                pos: sim.sinks.pos[k],
                r_acc: sim.sinks.r_acc[k],
            })
            .collect(),
        time: sim.time,
        periodic: None,
        kernel: sim.config.kernel,
        units: jeans_io::snapshot::CODE_UNITS,
        gamma: 5.0 / 3.0,
        run_name: name.into(),
        eos: None,
    };
    let opts = RenderOptions {
        quantity: Quantity::ColumnDensity,
        axis: 2,
        centre: Some(c),
        width: Some(width),
        resolution: 400,
        mu: 2.33,
        range: None,
        mass_fraction: jeans_io::render::DEFAULT_MASS_FRACTION,
    };
    figure(&picture(&frame, &opts), None).write_png(path)
}

/// The total mass and the mass-weighted mean position and velocity of the gas.
fn centre_of_mass(p: &jeans::Particles) -> (f64, [f64; 3], [f64; 3]) {
    let m: f64 = p.mass.iter().sum();
    let (mut c, mut v) = ([0.0; 3], [0.0; 3]);
    for i in 0..p.len() {
        for k in 0..3 {
            c[k] += p.mass[i] * p.pos[i][k] / m;
            v[k] += p.mass[i] * p.vel[i][k] / m;
        }
    }
    (m, c, v)
}

/// Each particle's radius and radial velocity about the centre of mass (and its velocity).
fn radial_samples(p: &jeans::Particles) -> Vec<(f64, f64)> {
    let (_, c, v) = centre_of_mass(p);
    (0..p.len())
        .map(|i| {
            let d = [p.pos[i][0] - c[0], p.pos[i][1] - c[1], p.pos[i][2] - c[2]];
            let r = (d[0] * d[0] + d[1] * d[1] + d[2] * d[2]).sqrt();
            let vr = (0..3).map(|k| (p.vel[i][k] - v[k]) * d[k]).sum::<f64>() / r;
            (r, vr)
        })
        .collect()
}

/// The means of `K` quantities of the particles in `bins` equal bins from `lo` to `hi` of
/// `coordinate(r)` (r, or log10 r): `value(i, r, v_r)` of particle `i` at radius `r` about
/// the centre of mass. Each bin gives its centre and means, or None if it holds no
/// particle.
fn radial_bins<const K: usize>(
    p: &jeans::Particles,
    (lo, hi, bins): (f64, f64, usize),
    coordinate: impl Fn(f64) -> f64,
    value: impl Fn(usize, f64, f64) -> [f64; K],
) -> Vec<Option<(f64, [f64; K])>> {
    let mut sums = vec![([0.0; K], 0usize); bins];
    for (i, (r, vr)) in radial_samples(p).into_iter().enumerate() {
        let b = ((coordinate(r) - lo) / (hi - lo) * bins as f64).floor();
        if !(b >= 0.0 && b < bins as f64) {
            continue;
        }
        let s = &mut sums[b as usize];
        for (acc, x) in s.0.iter_mut().zip(value(i, r, vr)) {
            *acc += x;
        }
        s.1 += 1;
    }
    sums.iter()
        .enumerate()
        .map(|(b, s)| {
            let centre = lo + (b as f64 + 0.5) * (hi - lo) / bins as f64;
            (s.1 > 0).then(|| (centre, s.0.map(|x| x / s.1 as f64)))
        })
        .collect()
}

/// The density against a spherical `reference(r)` (r about the centre of mass) in `bins`
/// equal bins of r inside `r_max`: each bin's mean over its particles of
/// `rho / reference(r) - 1` (None for bins that hold none).
fn binned_density_error(
    p: &jeans::Particles,
    reference: impl Fn(f64) -> f64,
    r_max: f64,
    bins: usize,
) -> Vec<Option<(f64, f64)>> {
    radial_bins(
        p,
        (0.0, r_max, bins),
        |r| r,
        |i, r, _| [p.rho[i] / reference(r) - 1.0],
    )
    .into_iter()
    .map(|b| b.map(|(r, [e])| (r, e)))
    .collect()
}

/// Radii about the centre of mass enclosing the mass fractions `shells`.
fn lagrangian_radii(sim: &Simulation, shells: &[f64]) -> Vec<f64> {
    let p = &sim.particles;
    let (m, c, _) = centre_of_mass(p);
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
/// last state is rendered (column density) to `render` if given.
fn free_fall_run(
    n: usize,
    label: &str,
    render: Option<&Path>,
    method: Method,
) -> Result<FreeFallRun, String> {
    let t_ff = unit_sphere_free_fall_time();
    // |W| = 3/5 G M^2 / R; E_th = 3/2 M c_s^2 for an isothermal gas.
    let c_s = (1e-4 * 0.6 / 1.5f64).sqrt();
    let p = jeans::ics::sphere::uniform_gas_sphere(n, 1.5 * c_s * c_s, 1);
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
        if sim.synchronised() {
            let b = sim.budget();
            energy_error = nan_max(
                energy_error,
                (b.total_energy() - e0.total_energy()).abs() / e0.potential.abs(),
            );
        }
        tick(&bar, label, &sim, t_end, start);
    }
    bar.finish_and_clear();
    if let Some(path) = render {
        render_column_density(&sim, 1.0, path, "Free fall")?;
    }
    Ok(FreeFallRun {
        track,
        energy_error,
        n,
        steps: sim.step,
    })
}

/// The free-fall problem: a run at about `n` particles and one at n/8 (the edge's
/// convergence), checked against the analytic free fall; the figure `free_fall.png`.
fn free_fall(n: usize, out_dir: &Path, method: Method) -> Result<Outcome, String> {
    const PROBLEM: &str = "free_fall";
    let start = Instant::now();
    let render = out_dir.join("free_fall_end.png");
    let fine = free_fall_run(n, PROBLEM, Some(&render), method)?;
    let coarse = free_fall_run((n / 8).max(1), "free_fall (n/8)", None, method)?;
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
        figures: vec![figure, render],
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

/// Shells of the 1D reference (the inner one 0.0005 thick at t = 0): at 2000 the shock sits
/// at r = 0.137 with infall -1.60 at t = 0.8, the converged figures (0.136, -1.6).
const EVRARD_ZONES: usize = 2000;

/// The profile comparison's bins: 40 in log r from 0.01 to 1 (the issue's).
const EVRARD_BINS: usize = 40;

/// L1 errors of the binned log10 rho, v_r and log10 P that SWIFT (SPHENIX) reaches at N =
/// 1e4 at t = 0.8 (the issue's figures): Jeans must do better at the same N.
const SWIFT_L1: [f64; 3] = [0.28, 0.17, 0.51];

/// The profiles compared, in the order of [`SWIFT_L1`] and of [`Binned`]'s arrays.
const QUANTITIES: [&str; 3] = ["log10 rho", "v_r", "log10 P"];

/// Binned radial profiles of the gas about its centre of mass, against `reference`: per
/// bin of log r that holds particles, the mean over its particles of log10 rho, v_r and
/// log10 P, and the mean of the reference's at the same radii. Returns (bin centre
/// log10 r, simulated [3], reference [3]) per bin.
type Binned = Vec<(f64, [f64; 3], [f64; 3])>;

fn binned_profiles(sim: &Simulation, reference: &[Zone]) -> Binned {
    let p = &sim.particles;
    radial_bins(p, (-2.0, 0.0, EVRARD_BINS), f64::log10, |i, r, vr| {
        [
            p.rho[i].log10(),
            vr,
            p.pressure[i].log10(),
            interpolate(reference, r, |z| z.rho.log10()),
            interpolate(reference, r, |z| z.v),
            interpolate(reference, r, |z| z.pressure.log10()),
        ]
    })
    .into_iter()
    .flatten()
    .map(|(x, m)| (x, [m[0], m[1], m[2]], [m[3], m[4], m[5]]))
    .collect()
}

/// How far the accretion shock is spread at t = 0.8: the radial distance over which the
/// binned infall speed goes from 10% to 90% of its own jump across the shock, for the SPH
/// particles and for the 1D reference sampled at the same particles' radii (so that the
/// reference is spread by the binning alone), and the mean smoothing length of the
/// particles at the SPH shock's middle.
struct ShockWidth {
    sph: f64,
    reference: f64,
    h: f64,
    /// The fastest binned infall within 0.2 outside the shock.
    sph_fastest: f64,
    ref_fastest: f64,
}

/// Linear bins of r for [`shock_width`]: 0.004 wide from 0.04 to 0.40.
const SHOCK_BINS: (f64, f64, usize) = (0.04, 0.40, 90);

fn shock_width(sim: &Simulation, reference: &[Zone], r_shock: f64) -> ShockWidth {
    let p = &sim.particles;
    // Per bin with particles: [r, SPH v_r, reference v, h].
    let bins: Vec<[f64; 4]> = radial_bins(
        p,
        SHOCK_BINS,
        |r| r,
        |i, r, vr| [vr, interpolate(reference, r, |z| z.v), p.h[i]],
    )
    .into_iter()
    .flatten()
    .map(|(r, [v, vref, h])| [r, v, vref, h])
    .collect();
    // The jump: from the reference's post-shock speed (0.02 inside the shock) to each
    // profile's own fastest infall within 0.2 outside it (SPH's is slower: the smeared
    // shock eats into the infall ahead of it).
    let v_post = interpolate(reference, r_shock - 0.02, |z| z.v);
    let near = |b: &&[f64; 4]| b[0] >= r_shock - 0.1 && b[0] <= r_shock + 0.2;
    // For the speed at index `q` of the bins: the first radius outward from 0.1 inside the
    // shock where it falls below `f` of the jump (linear between bin centres; NaN where it
    // never does), and the fastest infall.
    let crossing = |q: usize, f: f64| -> (f64, f64) {
        let fastest = bins.iter().filter(near).map(|b| b[q]).fold(0.0, f64::min);
        let l = v_post + f * (fastest - v_post);
        let r = bins
            .windows(2)
            .filter(|w| w[0][0] >= r_shock - 0.1)
            .find(|w| w[0][q] > l && w[1][q] <= l)
            .map_or(f64::NAN, |w| {
                let (a, b) = (w[0][q], w[1][q]);
                w[0][0] + (w[1][0] - w[0][0]) * (a - l) / (a - b)
            });
        (r, fastest)
    };
    let (sph, refv) = (1, 2);
    let (middle, sph_fastest) = crossing(sph, 0.5);
    let ref_fastest = crossing(refv, 0.5).1;
    let h = mean(
        bins.iter()
            .filter(|b| (b[0] - middle).abs() <= 0.01)
            .map(|b| b[3]),
    );
    ShockWidth {
        sph: crossing(sph, 0.9).0 - crossing(sph, 0.1).0,
        reference: crossing(refv, 0.9).0 - crossing(refv, 0.1).0,
        h,
        sph_fastest,
        ref_fastest,
    }
}

/// The Evrard (1988) collapse: gamma = 5/3, u = 0.05, rho ~ 1/r, at rest (M = R = G = 1),
/// run to t = 3. At t = 0.8 the binned profiles are compared with the 1D reference
/// ([`SphericalGas`], run here at [`EVRARD_ZONES`] shells), whose shock position and
/// infall are checked against the literature's first; the total energy is followed to
/// t = 3.
fn evrard(n: usize, out_dir: &Path, method: Method) -> Result<Outcome, String> {
    const PROBLEM: &str = "evrard";
    let start = Instant::now();
    let gamma = 5.0 / 3.0;
    let mut reference = SphericalGas::evrard(EVRARD_ZONES, gamma, 0.05);
    reference.advance_to(0.8);
    let (r_shock, v_ahead) = reference.shock();
    let ref_profile = reference.profile();
    let p = jeans::ics::sphere::evrard_sphere(n, 0.05, 1);
    let n = p.len();
    let eos = EquationOfState::Adiabatic { gamma };
    let mut sim = isolated_gas(p, eos, PROBLEM, method)?;
    let e0 = sim.budget();
    let t_compare = 0.8;
    let t_end = 3.0;
    let bar = progress(t_end, PROBLEM);
    let mut budget: Vec<(f64, [f64; 4])> = Vec::new();
    let record = |sim: &Simulation, budget: &mut Vec<(f64, [f64; 4])>| {
        let b = sim.budget();
        budget.push((
            sim.time,
            [b.kinetic, b.thermal, b.potential, b.total_energy()],
        ));
    };
    record(&sim, &mut budget);
    let mut binned: Option<Binned> = None;
    let mut shock: Option<ShockWidth> = None;
    let mut energy_error: f64 = 0.0;
    while sim.time < t_end * (1.0 - 1e-12) {
        let stop = if binned.is_none() { t_compare } else { t_end };
        sim.step(stop - sim.time)
            .map_err(|e| format!("{PROBLEM}: step {}: {e}", sim.step))?;
        if binned.is_none() && sim.time >= t_compare * (1.0 - 1e-12) {
            binned = Some(binned_profiles(&sim, &ref_profile));
            shock = Some(shock_width(&sim, &ref_profile, r_shock));
            render_column_density(
                &sim,
                1.0,
                &out_dir.join("evrard_t0.8.png"),
                "Evrard collapse",
            )?;
        }
        if sim.synchronised() {
            record(&sim, &mut budget);
            let e = budget[budget.len() - 1].1[3];
            energy_error =
                energy_error.max((e - e0.total_energy()).abs() / e0.total_energy().abs());
        }
        tick(&bar, PROBLEM, &sim, t_end, start);
    }
    bar.finish_and_clear();
    render_column_density(&sim, 2.0, &out_dir.join("evrard_t3.png"), "Evrard collapse")?;
    let binned =
        binned.ok_or_else(|| format!("{PROBLEM}: the run never reached t = {t_compare}"))?;
    let shock = shock.ok_or_else(|| format!("{PROBLEM}: the run never reached t = {t_compare}"))?;
    // No bin, no comparison: NaN fails the check rather than a mean over nothing passing it.
    let l1 = |q: usize| mean(binned.iter().map(|b| (b.1[q] - b.2[q]).abs()));
    let mut checks = vec![
        Check {
            problem: PROBLEM,
            name: format!("1D reference ({EVRARD_ZONES} shells): shock radius at t = 0.8 against 0.136"),
            value: (r_shock / 0.136 - 1.0).abs(),
            tolerance: 0.03,
            why: "the converged 1D solution's shock (Steinmetz & Müller 1993, as the issue \
                  quotes it); the reference moves its shock by 0.4% from 1000 to 2000 \
                  shells, and the literature's figures have two digits"
                .into(),
        },
        Check {
            problem: PROBLEM,
            name: format!("1D reference: infall just outside the shock at t = 0.8 against -1.6 (measured {v_ahead:.3})"),
            value: (v_ahead / -1.6 - 1.0).abs(),
            tolerance: 0.03,
            why: "as for the shock radius".into(),
        },
    ];
    for q in 0..3 {
        checks.push(Check {
            problem: PROBLEM,
            name: format!(
                "L1 error of binned {} at t = 0.8 against the 1D reference, N = {n} ({} bins)",
                QUANTITIES[q],
                binned.len()
            ),
            value: l1(q),
            tolerance: SWIFT_L1[q] * (n as f64 / 1e4).min(1.0).powf(-1.0 / 3.0),
            why: "SWIFT (SPHENIX) reaches this at N = 1e4 (the issue's figures): Jeans must do \
                  better at the same N; below 1e4 the bound is scaled by (N/1e4)^(-1/3), as \
                  a smoothing length (the smallest, CI runs)"
                .into(),
        });
    }
    checks.push(Check {
        problem: PROBLEM,
        name: format!("largest energy error abs(E(t) - E(0)) / abs(E(0)) up to t = 3, N = {n}"),
        value: energy_error,
        tolerance: 1e-2,
        why: "the issue's bound: total energy conserved to better than 1% up to t = 3".into(),
    });
    let figure = out_dir.join("evrard_profiles.png");
    let panels: Vec<XyPanel> = (0..3)
        .map(|q| XyPanel {
            xlabel: "log10 r",
            ylabel: QUANTITIES[q],
            curves: vec![
                Curve {
                    name: "Jeans (SPH), binned",
                    colour: COLOURS[0],
                    points: binned.iter().map(|b| (b.0, b.1[q])).collect(),
                },
                Curve {
                    name: "1D reference",
                    colour: [0, 0, 0],
                    points: ref_profile
                        .iter()
                        .filter(|z| z.r >= 0.01 && z.r <= 1.0)
                        .map(|z| {
                            let v = [z.rho.log10(), z.v, z.pressure.log10()];
                            (z.r.log10(), v[q])
                        })
                        .collect(),
                },
            ],
        })
        .collect();
    xy_figure(
        &format!(
            "Evrard collapse at t = 0.8, N = {n}, against the 1D reference ({EVRARD_ZONES} shells)"
        ),
        &panels,
    )
    .write_png(&figure)?;
    let energy_figure = out_dir.join("evrard_energy.png");
    let stride = (budget.len() / 200).max(1);
    let series = |i: usize| -> Vec<(f64, f64)> {
        budget
            .iter()
            .step_by(stride)
            .map(|(t, e)| (*t, e[i]))
            .collect()
    };
    xy_figure(
        &format!("Evrard collapse, N = {n}: energy budget to t = 3"),
        &[XyPanel {
            xlabel: "t",
            ylabel: "energy",
            curves: vec![
                Curve {
                    name: "kinetic",
                    colour: COLOURS[0],
                    points: series(0),
                },
                Curve {
                    name: "thermal",
                    colour: COLOURS[1],
                    points: series(1),
                },
                Curve {
                    name: "potential",
                    colour: COLOURS[2],
                    points: series(2),
                },
                Curve {
                    name: "total",
                    colour: [0, 0, 0],
                    points: series(3),
                },
            ],
        }],
    )
    .write_png(&energy_figure)?;
    let wall = start.elapsed().as_secs_f64();
    Ok(Outcome {
        checks,
        figures: vec![
            figure,
            energy_figure,
            out_dir.join("evrard_t0.8.png"),
            out_dir.join("evrard_t3.png"),
        ],
        summary: format!(
            "Evrard (1988): M = R = G = 1, rho ~ 1/r, gamma = 5/3, u = 0.05, at rest; {n} \
             particles (a glass sphere stretched r -> r^1.5), Wendland C2, {}, adaptive \
             softening, FMM p = 5, theta = 0.55; {} steps to t = 3 in {wall:.0} s wall. Reference: 1D Lagrangian hydrodynamics \
             with shell gravity (crates/jeans/src/exact/spherical.rs) at {EVRARD_ZONES} \
             shells, shock at r = {r_shock:.4} with infall {v_ahead:.3} at t = 0.8. Profiles: \
             the mean over the particles of each of 40 bins in log r (0.01 to 1) that holds \
             any, against the reference's mean at the same radii; L1 = the mean over those \
             bins of the absolute difference. The shock at t = 0.8, in bins of r 0.004 \
             wide: the infall speed rises from 10% to 90% of its jump over {:.4} in SPH \
             ({:.1} smoothing lengths, h = {:.4} there) against {:.4} for the reference at \
             the same radii (its binning alone); the fastest infall ahead of it is {:.3} in \
             SPH against {:.3}. No SWIFT profile at this N was at hand to measure the same \
             way.",
            viscosity_text(method),
            sim.step,
            shock.sph,
            shock.sph / shock.h,
            shock.h,
            shock.reference,
            shock.sph_fastest,
            shock.ref_fastest,
        ),
    })
}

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
                2.0 * jeans::ics::sphere::POLYTROPE_K * jeans::ics::sphere::lane_emden_density(r);
            2.0 * x / c2.sqrt() / n as f64
        })
        .sum()
}

/// The hydrostatic n = 1 polytrope (gamma = 2, adiabatic) set up from the Lane-Emden
/// solution and run for 10 sound-crossing times: the kinetic energy must stay below 1e-3
/// of |W| and the density profile within 5% (L1, 20 bins inside 0.8 R) of Lane-Emden.
fn polytrope(n: usize, out_dir: &Path, method: Method) -> Result<Outcome, String> {
    const PROBLEM: &str = "polytrope";
    let start = Instant::now();
    let k_poly = jeans::ics::sphere::POLYTROPE_K;
    let p = jeans::ics::sphere::polytrope_sphere(n, 1);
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
    let bar = progress(t_end, PROBLEM);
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
        tick(&bar, PROBLEM, &sim, t_end, start);
    }
    bar.finish_and_clear();
    let used: Vec<(f64, f64)> = binned_density_error(
        &sim.particles,
        jeans::ics::sphere::lane_emden_density,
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
    let figure = out_dir.join("polytrope.png");
    xy_figure(
        &format!("n = 1 polytrope, N = {n}: after 10 sound-crossing times"),
        &[
            XyPanel {
                xlabel: "r",
                ylabel: "rho / rho_Lane-Emden - 1",
                curves: vec![Curve {
                    name: "SPH density, binned",
                    colour: COLOURS[0],
                    points: used.clone(),
                }],
            },
            XyPanel {
                xlabel: "t / t_sound-crossing",
                ylabel: "kinetic / |W|",
                curves: vec![Curve {
                    name: "kinetic / |W|",
                    colour: COLOURS[1],
                    points: kinetic
                        .iter()
                        .step_by((kinetic.len() / 200).max(1))
                        .copied()
                        .collect(),
                }],
            },
        ],
    )
    .write_png(&figure)?;
    let wall = start.elapsed().as_secs_f64();
    Ok(Outcome {
        checks,
        figures: vec![figure],
        summary: format!(
            "n = 1 polytrope, M = R = G = 1, gamma = 2, P = (2/pi) rho^2, from the \
             Lane-Emden solution on a stretched glass of {n} particles, u set to K rho at \
             the SPH density; {} steps to 10 sound-crossing times (t = {t_end:.2}) in \
             {wall:.0} s.",
            sim.step
        ),
    })
}
