//! The rotating collapse of `jeans validate rotating_collapse` (Boss & Bodenheimer 1979 in
//! the form of Burkert & Bodenheimer 1993, barotropic above 1e-14 g/cm^3) run past
//! fragmentation with sink particles (Bate, Bonnell & Price 1995), to 1.5 free-fall times:
//! the fragments at the ends of the bar become sinks, which then accrete. Checked: a binary
//! of sinks forms, the run reaches 1.5 t_ff, mass and angular momentum (gas, sink orbits
//! and spins) are conserved, and the sinks' masses converge from N/5 to N.
//!
//! Sinks form above [`cloud::SINK_RHO_CREATE_CGS`] (in the stiff barotropic gas, where the
//! fragments' cores are) with accretion radius [`cloud::SINK_R_ACC_CGS`], on the individual
//! time steps of [`cloud::BINS`] levels.

use super::{
    column_density, isolated_gas, max_or_nan, since, thinned, Check, Colour, Curve, Figure, Map,
    Method, Outcome, Panel, Plot, Progress,
};
use crate::exact::spherical::unit_sphere_free_fall_time;
use crate::hydro::EquationOfState;
use crate::problems::rotating_collapse::{self as cloud, rho_crit, sound_speed, time_unit};
use crate::sim::Simulation;
use crate::sinks::{SinkParams, Sinks};
use std::time::Instant;

const PROBLEM: &str = "rotating_collapse_sinks";

/// The run ends here (t / t_ff): the "at least 1.5 t_ff".
const T_END: f64 = 1.5;

/// The sinks' masses are compared from this N on (the companion at N/5 = 2e4, the
/// smallest N at which `rotating_collapse` finds the fragmentation converged).
const CONVERGENCE_MIN_N: usize = super::rotating_collapse::CONVERGENCE_MIN_N;

fn t_ff() -> f64 {
    unit_sphere_free_fall_time()
}

/// Code units of the sinks' parameters (G = M = R = 1).
fn sink_params() -> SinkParams {
    let rho_unit = cloud::MASS_CGS / cloud::RADIUS_CGS.powi(3);
    let r_acc = cloud::SINK_R_ACC_CGS / cloud::RADIUS_CGS;
    SinkParams {
        softening: 0.5 * r_acc,
        sink_sink_softening: 0.5 * r_acc,
        ..SinkParams::new(cloud::SINK_RHO_CREATE_CGS / rho_unit, r_acc)
    }
}

/// One synchronised state of a run.
#[derive(Clone, Copy)]
struct State {
    /// t / t_ff.
    t: f64,
    /// |M - M(0)| / M(0), max_k |L_k - L_k(0)| / |L(0)|, |E - E(0)| / |W(0)|.
    dm: f64,
    dl: f64,
    de: f64,
    sinks: usize,
    /// The sinks' total mass and the two largest (0 where there are fewer).
    m_sinks: f64,
    m_first: f64,
    m_second: f64,
}

struct Run {
    n: usize,
    steps: u64,
    updates: u64,
    track: Vec<State>,
    /// (t / t_ff, sink id) of each creation, in order.
    formed: Vec<(f64, u64)>,
    renders: Vec<Map>,
    end: f64,
}

fn largest_two(m: &[f64]) -> (f64, f64) {
    let mut v = m.to_vec();
    v.sort_by(|a, b| b.total_cmp(a));
    (
        v.first().copied().unwrap_or(0.0),
        v.get(1).copied().unwrap_or(0.0),
    )
}

/// One run of the cloud with sinks at about `n` particles, mapped (`renders`) when the
/// second sink forms and at the end.
fn cloud_run(
    n: usize,
    label: &str,
    renders: bool,
    method: Method,
    progress: &dyn Progress,
) -> Result<Run, String> {
    let p = cloud::cloud_on_glass(n, 1);
    let n = p.len();
    let eos = EquationOfState::Barotropic {
        sound_speed: sound_speed(),
        rho_crit: rho_crit(),
    };
    let start = Instant::now();
    let mut sim = isolated_gas(p, eos, label, method)?;
    sim.enable_sinks(Sinks::default(), sink_params())
        .map_err(|e| format!("{label}: {e}"))?;
    let b0 = sim.budget();
    let l0 = (0..3)
        .map(|k| b0.angular_momentum[k].powi(2))
        .sum::<f64>()
        .sqrt();
    let (m0, e0, w0) = (b0.mass, b0.total_energy(), b0.potential.abs());
    let t_end = T_END * t_ff();
    progress.begin(label, t_end);
    let mut track = Vec::new();
    let mut formed = Vec::new();
    let mut rendered = Vec::new();
    while sim.time < t_end * (1.0 - 1e-12) {
        let before = sim.sinks.len();
        sim.step(t_end - sim.time)
            .map_err(|e| format!("{label}: step {}: {e}", sim.step))?;
        for k in before..sim.sinks.len() {
            formed.push((sim.time / t_ff(), sim.sinks.id[k]));
        }
        if renders && before < 2 && sim.sinks.len() >= 2 {
            rendered.push(render_frame(&sim, "rotating_collapse_sinks_binary.png", n));
        }
        // Budgets at synchronised states only (cycle ends of the individual steps).
        if sim.synchronised() {
            let b = sim.budget();
            let dl = (0..3)
                .map(|k| (b.angular_momentum[k] - b0.angular_momentum[k]).abs())
                .fold(0.0, f64::max)
                / l0;
            let (m_first, m_second) = largest_two(&sim.sinks.mass);
            track.push(State {
                t: sim.time / t_ff(),
                dm: (b.mass - m0).abs() / m0,
                dl,
                de: (b.total_energy() - e0).abs() / w0,
                sinks: sim.sinks.len(),
                m_sinks: sim.sinks.mass.iter().sum(),
                m_first,
                m_second,
            });
        }
        progress.step(label, &sim, t_end, since(start));
    }
    progress.end();
    if renders {
        rendered.push(render_frame(&sim, "rotating_collapse_sinks_end.png", n));
    }
    Ok(Run {
        n,
        steps: sim.step,
        updates: sim.particle_updates(),
        track,
        formed,
        renders: rendered,
        end: sim.time / t_ff(),
    })
}

fn render_frame(sim: &Simulation, file: &str, n: usize) -> Map {
    let name = format!(
        "BB79 collapse with sinks, N = {n}, t = {:.3} t_ff, {} sinks",
        sim.time / t_ff(),
        sim.sinks.len()
    );
    column_density(sim, 0.3, file, &name)
}

fn masses_text(r: &Run) -> String {
    let last = r.track.last();
    match last {
        Some(s) => format!(
            "{} sinks at {:.3} t_ff, the two largest {:.4} and {:.4} of the cloud's mass, all \
             together {:.4}",
            s.sinks, s.t, s.m_first, s.m_second, s.m_sinks
        ),
        None => "no state recorded".into(),
    }
}

pub fn run(n: usize, method: Method, progress: &dyn Progress) -> Result<Outcome, String> {
    let start = Instant::now();
    let mut fine = cloud_run(n, PROBLEM, true, method, progress)?;
    let coarse = if n >= CONVERGENCE_MIN_N {
        let label = "rotating_collapse_sinks (N/5)";
        Some(cloud_run(n / 5, label, false, method, progress)?)
    } else {
        None
    };
    let wall = start.elapsed().as_secs_f64();
    let worst = |f: fn(&State) -> f64| max_or_nan(fine.track.iter().map(f));
    let last = fine.track.last().copied();
    let end_sinks = last.map_or(0, |s| s.sinks);
    let mut checks = vec![
        Check {
            problem: PROBLEM,
            name: format!(
                "sinks at {T_END} t_ff, N = {}: 2 or more (value: 2 / count)",
                fine.n
            ),
            value: 2.0 / end_sinks as f64,
            tolerance: 1.0,
            why: "the published outcome of the test is a binary: the fragments at the ends \
                  of the bar collapse into sinks"
                .into(),
        },
        Check {
            problem: PROBLEM,
            name: format!("{T_END} t_ff over the time reached, N = {}", fine.n),
            value: T_END / fine.end,
            tolerance: 1.0,
            why: "the run must go on past fragmentation to at least 1.5 t_ff (the issue)".into(),
        },
        Check {
            problem: PROBLEM,
            name: format!(
                "largest abs(M - M(0)) / M(0), gas and sinks, N = {}",
                fine.n
            ),
            value: worst(|s| s.dm),
            tolerance: 1e-12,
            why: "accretion and creation move mass exactly; what is left is the rounding \
                  of sums over 1e5 masses"
                .into(),
        },
        Check {
            problem: PROBLEM,
            name: format!(
                "largest max_k abs(L_k - L_k(0)) / abs(L(0)), gas, sink orbits and spins, N = {}",
                fine.n
            ),
            value: worst(|s| s.dl),
            tolerance: 1e-2,
            why: "the bound of rotating_collapse (the issue's); accretion and creation \
                  conserve L to rounding, and the individual time steps do not conserve \
                  it exactly"
                .into(),
        },
    ];
    let convergence;
    if let Some(c) = &coarse {
        let (a, b) = (last, c.track.last().copied());
        let pair = |s: Option<State>| s.map_or(f64::NAN, |s| s.m_first + s.m_second);
        checks.push(Check {
            problem: PROBLEM,
            name: format!(
                "the two largest sinks' mass at {T_END} t_ff, N = {} against N = {}: abs(difference) / mass(N)",
                fine.n, c.n
            ),
            value: (pair(a) - pair(b)).abs() / pair(a),
            tolerance: 0.1,
            why: "converged sink masses: both runs resolve the Jeans mass at rho_c \
                  (rotating_collapse's fragmentation converges from N = 2e4); 10% allows \
                  for when each sink forms and what each accretes from a bar resolved \
                  5 times more finely"
                .into(),
        });
        convergence = format!(
            " N = {}: {} ({} steps, {:.2e} force evaluations).",
            c.n,
            masses_text(c),
            c.steps,
            c.updates as f64
        );
    } else {
        convergence = format!(
            " The sinks' masses against N are not compared at N < {CONVERGENCE_MIN_N} \
             (the N/5 companion would not resolve the fragmentation)."
        );
    }
    let runs: Vec<(String, &Run)> = std::iter::once(&fine)
        .chain(coarse.as_ref())
        .map(|r| (format!("N = {}", r.n), r))
        .collect();
    let series = |r: &Run, f: fn(&State) -> f64| -> Vec<(f64, f64)> {
        thinned(&r.track, 400).map(|s| (s.t, f(s))).collect()
    };
    let mut mass_curves = Vec::new();
    let names: Vec<[String; 2]> = runs
        .iter()
        .map(|(name, _)| [format!("{name}: all sinks"), format!("{name}: largest two")])
        .collect();
    for (i, (_, r)) in runs.iter().enumerate() {
        mass_curves.push(Curve {
            name: names[i][0].clone(),
            colour: Colour::Series(i),
            points: series(r, |s| s.m_sinks),
        });
        mass_curves.push(Curve {
            name: names[i][1].clone(),
            colour: Colour::Series(4 + i),
            points: series(r, |s| s.m_first + s.m_second),
        });
    }
    let panel = |ylabel: &str, f: fn(&State) -> f64| {
        Panel::per_run("t / t_ff", ylabel, &runs, |r| series(r, f))
    };
    let figure = Plot {
        file: "rotating_collapse_sinks.png".into(),
        title: "Rotating collapse with sinks (BB79; barotropic above 1e-14 g/cm^3)".into(),
        panels: vec![
            Panel {
                xlabel: "t / t_ff".into(),
                ylabel: "sink mass / cloud mass".into(),
                curves: mass_curves,
            },
            panel("number of sinks", |s| s.sinks as f64),
            panel("max_k abs(L_k - L_k(0)) / abs(L(0))", |s| s.dl),
            panel("abs(E - E(0)) / abs(W(0))", |s| s.de),
        ],
    };
    let mut figures = vec![Figure::Plot(figure)];
    figures.extend(
        std::mem::take(&mut fine.renders)
            .into_iter()
            .map(Figure::Map),
    );
    let sp = sink_params();
    let formed = fine
        .formed
        .iter()
        .map(|(t, id)| format!("{id} at {t:.4}"))
        .collect::<Vec<_>>()
        .join(", ");
    Ok(Outcome {
        checks,
        figures,
        summary: format!(
            "The BB79 cloud of rotating_collapse with sinks: created above {:.0e} g/cm^3 \
             (code {:.3e}, {:.0} rho_c), r_acc = {:.2e} cm (code {:.4}), sink softening r_acc/2; \
             t_ff = {:.3e} s. N = {}: sinks formed (id at t / t_ff) {formed}; {} ({} steps, \
             individual time steps in {} levels; {:.2e} force evaluations); largest \
             energy error {:.2e} of |W(0)| with what the sinks took booked.{convergence} \
             {wall:.0} s wall.",
            cloud::SINK_RHO_CREATE_CGS,
            sp.rho_create,
            sp.rho_create / rho_crit(),
            cloud::SINK_R_ACC_CGS,
            sp.r_acc,
            t_ff() * time_unit(),
            fine.n,
            masses_text(&fine),
            fine.steps,
            method.bins,
            fine.updates as f64,
            worst(|s| s.de),
        ),
    })
}
