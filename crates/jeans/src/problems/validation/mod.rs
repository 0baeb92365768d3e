//! The problems of `jeans validate`, each run against a reference that cannot agree by
//! accident (an analytic solution, a 1D solution, a published figure): one module per
//! problem, whose run returns its [`Check`]s (a measured value against a tolerance), the
//! data of its figures and a summary. Nothing here draws or writes files (jeans-io draws
//! the [`Figure`]s), so that the program, the tests and other front ends share one copy.

use crate::boundary::Boundary;
use crate::gravity::fmm::GravityParams;
use crate::hydro::EquationOfState;
use crate::integrate::timestep::TimestepParams;
use crate::kernel::KernelKind;
use crate::problems::Validation;
use crate::sim::{GravityConfig, Simulation, SphConfig};

pub mod bonnor_ebert;
pub mod evrard;
pub mod free_fall;
pub mod jeans_stability;
pub mod polytrope;
pub mod rotating_collapse;
pub mod rotating_collapse_sinks;
pub mod shu_collapse;
pub mod sink_binary;

/// One measured figure of a problem against its tolerance.
#[derive(Clone, Debug)]
pub struct Check {
    pub problem: &'static str,
    pub name: String,
    pub value: f64,
    pub tolerance: f64,
    /// Why the tolerance is what it is.
    pub why: String,
}

impl Check {
    /// Within the tolerance; a NaN (a run that produced one, a comparison over nothing)
    /// fails.
    pub fn passed(&self) -> bool {
        self.value.is_finite() && self.value <= self.tolerance
    }
}

/// What a problem leaves: its checks, its figures (in the order the table lists them) and
/// one paragraph on the run (particles, steps, wall time, the reference).
pub struct Outcome {
    pub checks: Vec<Check>,
    pub figures: Vec<Figure>,
    pub summary: String,
}

/// A figure of a problem, to be drawn into the file `file` of the output folder.
pub enum Figure {
    Plot(Plot),
    Map(Map),
}

impl Figure {
    /// The file name the figure is drawn to.
    pub fn file(&self) -> &str {
        match self {
            Figure::Plot(p) => &p.file,
            Figure::Map(m) => &m.file,
        }
    }
}

/// Panels of x-y curves side by side under one title.
pub struct Plot {
    pub file: String,
    pub title: String,
    pub panels: Vec<Panel>,
}

pub struct Panel {
    pub xlabel: String,
    pub ylabel: String,
    pub curves: Vec<Curve>,
}

impl Panel {
    /// One curve per named run, coloured by its place in `runs`, its points from `points`.
    pub(crate) fn per_run<R>(
        xlabel: &str,
        ylabel: &str,
        runs: &[(String, &R)],
        points: impl Fn(&R) -> Vec<(f64, f64)>,
    ) -> Panel {
        Panel {
            xlabel: xlabel.into(),
            ylabel: ylabel.into(),
            curves: runs
                .iter()
                .enumerate()
                .map(|(i, (name, r))| Curve {
                    name: name.clone(),
                    colour: Colour::Series(i),
                    points: points(r),
                })
                .collect(),
        }
    }
}

/// Points joined in the order given.
pub struct Curve {
    pub name: String,
    pub colour: Colour,
    pub points: Vec<(f64, f64)>,
}

/// A curve's colour, by its place in the figures' palette (the drawing side owns the
/// palette itself).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Colour {
    Black,
    /// The `i`-th of the palette's 8 colours (modulo 8).
    Series(usize),
    /// That colour at half brightness (a reference drawn beside its simulation).
    Dark(usize),
}

/// A column-density map along z of the gas at one time, `width` across about `centre`
/// (its centre of mass), titled `title`: the gas's fields copied when the map was asked for.
pub struct Map {
    pub file: String,
    pub title: String,
    pub width: f64,
    pub centre: [f64; 3],
    pub time: f64,
    pub kernel: KernelKind,
    pub pos: Vec<[f64; 3]>,
    pub mass: Vec<f64>,
    pub h: Vec<f64>,
    pub u: Vec<f64>,
    /// The sinks' positions and accretion radii (marked on the map).
    pub sinks: Vec<([f64; 3], f64)>,
}

/// How a run tells its caller where it is (a progress bar); every problem may run several
/// simulations, each between one `begin` and one `end`.
pub trait Progress: Sync {
    /// A simulation called `what` begins, to be run to simulated time `t_end`.
    fn begin(&self, what: &str, t_end: f64);
    /// After each of its steps (`t_end` may have moved); `wall` seconds since the problem
    /// began.
    fn step(&self, what: &str, sim: &Simulation, t_end: f64, wall: f64);
    /// That simulation is over.
    fn end(&self);
}

/// No report.
impl Progress for () {
    fn begin(&self, _: &str, _: f64) {}
    fn step(&self, _: &str, _: &Simulation, _: f64, _: f64) {}
    fn end(&self) {}
}

/// The choices of `jeans validate` that every problem's gas takes: the levels of individual
/// time steps (`--bins`, else the problem's own [`Validation::default_bins`]) and the
/// viscosity switch (`--viscosity-switch cullen_dehnen`).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Method {
    pub bins: u32,
    pub cullen_dehnen: bool,
}

impl Method {
    /// The problem's own levels of time steps and the constant-alpha viscosity.
    pub fn default_for(problem: Validation) -> Method {
        Method {
            bins: problem.default_bins(),
            cullen_dehnen: false,
        }
    }
}

/// Runs `problem` with about `n` particles (see [`Validation::default_n`]) on the current
/// rayon pool. An error is a run that could not go on (a failed step, a bad N), not a
/// failed check.
pub fn run(
    problem: Validation,
    n: usize,
    method: Method,
    progress: &dyn Progress,
) -> Result<Outcome, String> {
    if n == 0 {
        return Err(format!("{}: need at least one particle", problem.name()));
    }
    match problem {
        Validation::FreeFall => free_fall::run(n, method, progress),
        Validation::Evrard => evrard::run(n, method, progress),
        Validation::Polytrope => polytrope::run(n, method, progress),
        Validation::BonnorEbert => bonnor_ebert::run(n, method, progress),
        Validation::JeansStability => jeans_stability::run(n, method, progress),
        Validation::RotatingCollapse => rotating_collapse::run(n, method, progress),
        Validation::SinkBinary => sink_binary::run(n, method, progress),
        Validation::ShuCollapse => shu_collapse::run(n, method, progress),
        Validation::RotatingCollapseSinks => rotating_collapse_sinks::run(n, method, progress),
    }
}

/// Seconds since `start`, for [`Progress::step`].
pub(crate) fn since(start: std::time::Instant) -> f64 {
    start.elapsed().as_secs_f64()
}

/// The larger of `a` and `b`, NaN if either is: a check's worst case must fail where the
/// run produced a NaN, which `f64::max` would skip.
pub(crate) fn nan_max(a: f64, b: f64) -> f64 {
    if a.is_nan() || b.is_nan() {
        f64::NAN
    } else {
        a.max(b)
    }
}

/// The largest of `values` by [`nan_max`] (0 if none).
pub(crate) fn max_or_nan(values: impl Iterator<Item = f64>) -> f64 {
    values.fold(0.0, nan_max)
}

/// The mean of `values`; NaN if there are none (so that a check over nothing fails).
/// Every k-th entry of `v`, k chosen so that about `n` remain (all of a shorter `v`): the
/// points of a curve that a figure draws.
pub(crate) fn thinned<T>(v: &[T], n: usize) -> std::iter::StepBy<std::slice::Iter<'_, T>> {
    v.iter().step_by((v.len() / n.max(1)).max(1))
}

pub(crate) fn mean(values: impl Iterator<Item = f64>) -> f64 {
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
pub(crate) fn isolated_gas(
    p: crate::Particles,
    eos: EquationOfState,
    label: &str,
    method: Method,
) -> Result<Simulation, String> {
    let config = SphConfig::with_kernel(KernelKind::WendlandC2, eos);
    isolated_gas_with(p, config, label, method)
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
pub(crate) fn isolated_gas_with(
    p: crate::Particles,
    mut config: SphConfig,
    label: &str,
    method: Method,
) -> Result<Simulation, String> {
    if let (Some(v), true) = (config.viscosity.as_mut(), method.cullen_dehnen) {
        v.switch = Some(crate::hydro::viscosity::CullenDehnen::default());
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
        crate::Particles::default(),
        Boundary::Open,
        config,
        timestep,
        0.0,
        gravity,
    )
    .map_err(|e| format!("{label}: {e}"))
}

/// The column-density map of the gas now, `width` across about its centre of mass, for
/// the file `file`.
pub(crate) fn column_density(sim: &Simulation, width: f64, file: &str, title: &str) -> Map {
    let p = &sim.particles;
    let (_, centre, _) = centre_of_mass(p);
    Map {
        file: file.into(),
        title: title.into(),
        width,
        centre,
        time: sim.time,
        kernel: sim.config.kernel,
        pos: p.pos.clone(),
        mass: p.mass.clone(),
        h: p.h.clone(),
        u: p.u.clone(),
        sinks: (0..sim.sinks.len())
            .map(|k| (sim.sinks.pos[k], sim.sinks.r_acc[k]))
            .collect(),
    }
}

/// The total mass and the mass-weighted mean position and velocity of the gas.
pub(crate) fn centre_of_mass(p: &crate::Particles) -> (f64, [f64; 3], [f64; 3]) {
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
pub(crate) fn radial_samples(p: &crate::Particles) -> Vec<(f64, f64)> {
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
pub(crate) fn radial_bins<const K: usize>(
    p: &crate::Particles,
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
pub(crate) fn binned_density_error(
    p: &crate::Particles,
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
pub(crate) fn lagrangian_radii(sim: &Simulation, shells: &[f64]) -> Vec<f64> {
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
