//! The inside-out collapse of the singular isothermal sphere onto a sink (Shu 1977, ApJ
//! 214, 488): while the expansion wave `r = c_s t` runs out through the static envelope,
//! the centre must grow at `m_0 c_s^3 / G`, `m_0 = 0.975` (Shu's table 2;
//! [`crate::exact::shu`]).
//!
//! Units G = c_s = R = 1: the SIS `rho = 1 / (2 pi r^2)` has `M(r) = 2 r`, total mass 2,
//! and the wave is at r = t. The sphere is held at R by `P_ext = c_s^2 rho(R)`.
//!
//! The sink is placed at t = 0 rather than left to form: the SIS's centre is singular and
//! SPH smooths it, so a sink that forms would do so at a time set by `rho_create` and the
//! smoothing, and the thermal check refuses any piece of an SIS (`E_th / |E_grav| = 3/4`
//! for a sphere of it, above 1/2) until its centre has already collapsed. A sink of the
//! SIS's own mass inside `r_acc` in place of that gas leaves the gravity outside as it was,
//! and the gas next to it loses the pressure of the gas inside: the collapse starts at
//! the centre at t = 0, as Shu's does.

/// The particle number of the published figures (docs/validation.md).
/// About 4 CPU minutes with its N/4 companion (docs/validation.md: larger N).
pub const DEFAULT_N: usize = 8_000;

use super::{
    isolated_gas_with, nan_max, radial_bins, since, thinned, Check, Colour, Curve, Figure, Method,
    Outcome, Panel, Plot, Progress,
};
use crate::exact::shu::ExpansionWave;
use crate::hydro::EquationOfState;
use crate::kernel::KernelKind;
use crate::sim::{Simulation, SphConfig};
use crate::sinks::{Sink, SinkParams, Sinks};
use std::collections::HashMap;
use std::f64::consts::PI;
use std::time::Instant;

const PROBLEM: &str = "shu_collapse";

/// Shu's m_0 to the three digits he gives.
const M0: f64 = 0.975;

/// The sink's accretion radius: 6.7x inside the wave when the fit starts (Shu's own mass
/// inside it then grows at 0.968, not 0.975: the envelope inside r_acc, computed from the
/// similarity solution and reported), and 2 smoothing lengths of the SIS there at the default
/// N = 8000 (3 at 3e4).
const R_ACC: f64 = 0.03;

/// The rate is fitted while the wave is between these radii (times, here): from where it
/// is 6.7 r_acc out, so that the start (the gas at the sink's edge falling in at once, a
/// burst that Shu's solution does not have) is behind (the rates over the window's two
/// halves are checked), to before the wave reaches the outer layer that the kernel's
/// deficit at the surface disturbs (~2h thick: 0.3 at N = 8000, 0.2 at 3e4). The gas accreted by
/// t = 0.6 started inside r = 0.29 (Shu: M = 0.975 t is the SIS's mass inside 0.49 t).
const WINDOW: (f64, f64) = (0.2, 0.6);

/// The run ends a little after the window (the figure shows the rate past it).
const T_END: f64 = 0.62;

/// Times of the profiles (the steps stop there).
const PROFILE_TIMES: [f64; 3] = [0.2, 0.4, 0.6];

/// Times of the envelope check (at the first step ending at or after each; no stop).
const ENVELOPE_TIMES: [f64; 3] = [0.1, 0.15, 0.2];

/// The envelope is checked from this far ahead of the wave (the SPH wave front is spread
/// over ~2h: 0.14 at r = 0.3 at N = 8000).
const ENVELOPE_MARGIN: f64 = 0.15;

/// ... and inside `1 - ENVELOPE_SURFACE - c_s t`: the kernel's deficit at the surface
/// disturbs a layer ~2h thick (0.3 at N = 8000, 0.2 at 3e4), and that disturbance runs in
/// at c_s (in Shu's solution the SIS is static there: P = P_ext at its edge).
const ENVELOPE_SURFACE: f64 = 0.3;

/// Width in initial radius of the envelope's bins.
const ENVELOPE_BIN: f64 = 0.05;

/// The coarse companion run has N / COARSE.
const COARSE: usize = 4;

/// The extrapolation to infinite N is checked from this N on (its companion then has 5000
/// or more, where the error is measured to fall as N^-0.53; at 2000 it is already above
/// that law's, 27.0% against 21.7%, and the extrapolation from 8000 and 2000 overshoots).
const EXTRAPOLATION_MIN_N: usize = 20_000;

/// Binned log10 r against (log10 rho, v_r).
type Profile = Vec<(f64, [f64; 2])>;

struct ShuRun {
    /// Gas particles at the start (the sink replaces the rest of the n asked for).
    gas: usize,
    steps: u64,
    /// Time and sink mass after each step.
    track: Vec<(f64, f64)>,
    mass_error: f64,
    /// At t = 0 and each profile time: log10 r, log10 rho and v_r of the gas binned about
    /// the sink.
    profiles: Vec<(f64, Profile)>,
    /// At each of [`ENVELOPE_TIMES`]: the envelope's mean radial displacement per bin of
    /// initial radius (see [`envelope_displacement`]).
    envelope: Vec<(f64, Vec<(f64, f64)>)>,
    wall: f64,
}

impl ShuRun {
    /// The least-squares slope of the sink's mass over the window (81 times, linear
    /// between steps).
    fn rate(&self) -> f64 {
        fitted_rate(|t| mass_at(&self.track, t))
    }

    fn rate_error(&self) -> f64 {
        (self.rate() / M0 - 1.0).abs()
    }

    /// NaN (a failed check) if no bin held gas.
    fn worst_envelope(&self) -> f64 {
        if self.envelope.iter().all(|(_, bins)| bins.is_empty()) {
            return f64::NAN;
        }
        super::max_or_nan(
            self.envelope
                .iter()
                .flat_map(|(_, bins)| bins.iter().map(|b| b.1.abs())),
        )
    }
}

fn dist(x: [f64; 3], c: [f64; 3]) -> f64 {
    let d = [x[0] - c[0], x[1] - c[1], x[2] - c[2]];
    (d[0] * d[0] + d[1] * d[1] + d[2] * d[2]).sqrt()
}

/// The envelope's radial displacement at time t: for the gas whose initial radius r0 lies
/// ahead of the wave and inside the surface's signal, from `t + ENVELOPE_MARGIN` to
/// `1 - ENVELOPE_SURFACE - t`, in bins [`ENVELOPE_BIN`] wide, the mean of `r / r0 - 1`
/// (r about the sink); (bin centre, mean) for bins holding particles.
fn envelope_displacement(sim: &Simulation, r0: &HashMap<u64, f64>, t: f64) -> Vec<(f64, f64)> {
    let (lo, hi) = (t + ENVELOPE_MARGIN, 1.0 - ENVELOPE_SURFACE - t);
    let bins = ((hi - lo) / ENVELOPE_BIN).round().max(0.0) as usize;
    if bins == 0 {
        return Vec::new();
    }
    let c = sim.sinks.pos[0];
    let mut sums = vec![(0.0, 0usize); bins];
    for (id, x) in sim.particles.id.iter().zip(&sim.particles.pos) {
        let Some(&r0) = r0.get(id) else {
            continue;
        };
        let b = ((r0 - lo) / (hi - lo) * bins as f64).floor();
        if b >= 0.0 && b < bins as f64 {
            let s = &mut sums[b as usize];
            s.0 += dist(*x, c) / r0 - 1.0;
            s.1 += 1;
        }
    }
    sums.iter()
        .enumerate()
        .filter(|(_, s)| s.1 > 0)
        .map(|(b, s)| {
            let centre = lo + (b as f64 + 0.5) * (hi - lo) / bins as f64;
            (centre, s.0 / s.1 as f64)
        })
        .collect()
}

/// log10 rho and v_r of the gas in 30 bins of log10 r from -2 to 0, about the gas's
/// centre of mass ([`radial_bins`]): the sink's place to the shells' noise (both start at
/// the origin, and the total momentum is zero).
fn profile(sim: &Simulation) -> Profile {
    let p = &sim.particles;
    radial_bins(p, (-2.0, 0.0, 30), f64::log10, |i, _, vr| [p.rho[i], vr])
        .into_iter()
        .flatten()
        .map(|(lr, [rho, vr])| (lr, [rho.log10(), vr]))
        .collect()
}

fn sis_run(
    n: usize,
    method: Method,
    label: &str,
    progress: &dyn Progress,
) -> Result<ShuRun, String> {
    let start = Instant::now();
    let p = crate::ics::sphere::singular_isothermal_sphere(n, R_ACC, 1);
    let gas = p.len();
    // The SIS's mass inside the innermost shell (2 minus the gas's) is the sink's, at the
    // centre and at rest like the gas.
    let m_sink = 2.0 - p.mass.iter().sum::<f64>();
    if !(m_sink > 0.0) {
        return Err(format!(
            "{label}: N = {n} is too few particles: the shells leave no SIS mass inside r_acc = {R_ACC} for the sink"
        ));
    }
    let eos = EquationOfState::Isothermal { sound_speed: 1.0 };
    let config = SphConfig {
        external_pressure: 1.0 / (2.0 * PI),
        ..SphConfig::with_kernel(KernelKind::WendlandC2, eos)
    };
    let mut sim = isolated_gas_with(p, config, label, method)?;
    let mut sinks = Sinks::default();
    sinks.push(Sink {
        // Gas ids are 0..gas: the sink's is the next.
        id: gas as u64,
        pos: [0.0; 3],
        vel: [0.0; 3],
        mass: m_sink,
        r_acc: R_ACC,
        spin: [0.0; 3],
        accreted_mass: 0.0,
        formation_time: 0.0,
        acc: [0.0; 3],
        pot: 0.0,
    });
    // No new sinks (rho_create far above any density reached: the centre is the only
    // singular point); Newtonian sink gravity (PHANTOM's default): gas inside r_acc is
    // taken before any kick, so no pair comes closer than a step's drift inside it.
    let params = SinkParams::new(1e300, R_ACC);
    sim.enable_sinks(sinks, params)
        .map_err(|e| format!("{label}: {e}"))?;
    let mass0 = sim.budget().mass;
    let r0: HashMap<u64, f64> = sim
        .particles
        .id
        .iter()
        .zip(&sim.particles.pos)
        .map(|(&id, x)| (id, dist(*x, [0.0; 3])))
        .collect();
    progress.begin(label, T_END);
    let mut out = ShuRun {
        gas,
        steps: 0,
        track: vec![(0.0, m_sink)],
        mass_error: 0.0,
        profiles: vec![(0.0, profile(&sim))],
        envelope: Vec::new(),
        wall: 0.0,
    };
    let mut next = 0;
    let mut next_envelope = 0;
    while sim.time < T_END * (1.0 - 1e-12) {
        let stop = PROFILE_TIMES.get(next).copied().unwrap_or(T_END);
        sim.step(stop - sim.time)
            .map_err(|e| format!("{label}: step {}: {e}", sim.step))?;
        if sim.sinks.len() != 1 {
            return Err(format!(
                "{label}: {} sinks at t = {} (one expected)",
                sim.sinks.len(),
                sim.time
            ));
        }
        out.mass_error = nan_max(out.mass_error, (sim.budget().mass - mass0).abs() / mass0);
        out.track.push((sim.time, sim.sinks.mass[0]));
        if next < PROFILE_TIMES.len() && sim.time >= PROFILE_TIMES[next] * (1.0 - 1e-12) {
            out.profiles.push((sim.time, profile(&sim)));
            next += 1;
        }
        if next_envelope < ENVELOPE_TIMES.len() && sim.time >= ENVELOPE_TIMES[next_envelope] {
            out.envelope
                .push((sim.time, envelope_displacement(&sim, &r0, sim.time)));
            next_envelope += 1;
        }
        progress.step(label, &sim, T_END, since(start));
    }
    progress.end();
    out.steps = sim.step;
    out.wall = start.elapsed().as_secs_f64();
    Ok(out)
}

/// The sink's mass at time t (linear between steps; NaN past the end).
fn mass_at(track: &[(f64, f64)], t: f64) -> f64 {
    let k = track.partition_point(|s| s.0 < t);
    if k == 0 {
        return track[0].1;
    }
    if k >= track.len() {
        return f64::NAN;
    }
    let (a, b) = (track[k - 1], track[k]);
    a.1 + (b.1 - a.1) * (t - a.0) / (b.0 - a.0)
}

/// The least-squares slope of `f` sampled at 81 equally spaced times over [`WINDOW`].
fn fitted_rate(f: impl Fn(f64) -> f64) -> f64 {
    fitted_rate_over(WINDOW, f)
}

/// The least-squares slope of `f` at 81 equally spaced times over `(t0, t1)`.
fn fitted_rate_over((t0, t1): (f64, f64), f: impl Fn(f64) -> f64) -> f64 {
    let k = 81;
    let ts: Vec<f64> = (0..k)
        .map(|i| t0 + (t1 - t0) * i as f64 / (k - 1) as f64)
        .collect();
    let ys: Vec<f64> = ts.iter().map(|&t| f(t)).collect();
    let tm = ts.iter().sum::<f64>() / k as f64;
    let ym = ys.iter().sum::<f64>() / k as f64;
    let num: f64 = ts.iter().zip(&ys).map(|(t, y)| (t - tm) * (y - ym)).sum();
    let den: f64 = ts.iter().map(|t| (t - tm) * (t - tm)).sum();
    num / den
}

/// The rate check's tolerance at n particles: 10% at n = 2e4, as n^(-1/2) elsewhere (the
/// measured error falls as n^(-0.53), see the check).
fn rate_tolerance(n: usize) -> f64 {
    0.10 * (2e4 / n.max(1) as f64).sqrt()
}

/// The envelope check's tolerance: 2% at n = 8000, as n^(-1/2) elsewhere (see the check).
fn envelope_tolerance(n: usize) -> f64 {
    0.02 * (8e3 / n.max(1) as f64).sqrt()
}

/// Order in N of the rate's error assumed by the extrapolation (measured 0.53, see the
/// check).
const ORDER: f64 = 0.5;

/// `bins` levels of individual time steps go to the simulation as in the other problems
/// (on this base the sinks refuse `bins > 0` with one line).
pub fn run(n: usize, method: Method, progress: &dyn Progress) -> Result<Outcome, String> {
    let start = Instant::now();
    let wave = ExpansionWave::new();
    let fine = sis_run(n, method, PROBLEM, progress)?;
    let n_coarse = (n / COARSE).max(1);
    let label = format!("{PROBLEM} (N/{COARSE})");
    let coarse = sis_run(n_coarse, method, &label, progress)?;
    let wall = start.elapsed().as_secs_f64();
    let (rate, rate_coarse) = (fine.rate(), coarse.rate());
    // What the sink would gain in Shu's solution itself: the mass inside r_acc, central
    // point mass and the envelope still falling inside r_acc, over the same window.
    let shu_sink = fitted_rate(|t| wave.mass_inside(R_ACC, t, 1.0, 1.0));
    let mid = 0.5 * (WINDOW.0 + WINDOW.1);
    let halves = [(WINDOW.0, mid), (mid, WINDOW.1)]
        .map(|w| fitted_rate_over(w, |t| mass_at(&fine.track, t)));
    let extrapolated = rate + (rate - rate_coarse) / ((COARSE as f64).powf(ORDER) - 1.0);
    let mut checks = vec![
        Check {
            problem: PROBLEM,
            name: format!(
                "sink's accretion rate fitted over t = {}-{} R/c_s (wave at {}-{} R) against 0.975 c_s^3/G, N = {n}: abs(rate / 0.975 - 1) (rate {rate:.4})",
                WINDOW.0, WINDOW.1, WINDOW.0, WINDOW.1
            ),
            value: fine.rate_error(),
            tolerance: rate_tolerance(n),
            why: "SPH resolves the infall inside the wave with a few smoothing lengths, and \
                  the rate falls short of Shu's by an error that shrinks with N: measured \
                  27.0% at N = 2000, 16.6% at 4000, 9.96% at 8000, 6.4% at 2e4 and 5.0% at \
                  3e4 (order 0.72 in N from 2000 to 8000, 0.52 from 8000 to 3e4); 10% at \
                  N = 2e4 scaled as N^(-1/2) lies above each of them (by 1.17x at 2000, \
                  1.6x at 8000 and above)"
                .into(),
        },
        Check {
            problem: PROBLEM,
            name: format!(
                "that error at N = {n} over the one at N = {n_coarse} (rate {rate_coarse:.4})"
            ),
            value: fine.rate_error() / coarse.rate_error(),
            tolerance: 0.75,
            why: "converging with N: an error falling only as the smoothing length, h ~ \
                  N^(-1/3), gives 0.63 for 4x the particles, none 1; 0.75 leaves room for \
                  the rate's noise (measured 0.37 for 8000 over 2000, 0.34 for 2000 over \
                  500)"
                .into(),
        },
        Check {
            problem: PROBLEM,
            name: format!(
                "rate over t = {mid}-{} against t = {}-{mid}, N = {n}: abs(late / early - 1) ({:.4} and {:.4})",
                WINDOW.1, WINDOW.0, halves[1], halves[0]
            ),
            value: (halves[1] / halves[0] - 1.0).abs(),
            tolerance: 0.1,
            why: "Shu's rate is constant while the wave runs through the static envelope; \
                  measured 4.2% faster in the later half at N = 2000 and 8000 (the infall \
                  inside the wave holds more particles as it grows); 10% is over twice \
                  that"
                .into(),
        },
        Check {
            problem: PROBLEM,
            name: format!("largest abs(M - M0) / M0 of gas and sink to t = {T_END}, N = {n}"),
            value: fine.mass_error,
            tolerance: n as f64 * f64::EPSILON,
            why: "accretion moves mass from gas to sink: each accreted particle rounds the \
                  sink's mass once (half an ulp, eps/2 of the total at most), and fewer than \
                  N are accreted, so N eps bounds it; one particle lost or doubled is 1/N, \
                  over 1e7 times that at N = 1e4"
                .into(),
        },
        Check {
            problem: PROBLEM,
            name: format!(
                "envelope ahead of the wave and inside the surface's inward signal (initial radius from c_s t + {ENVELOPE_MARGIN} to 1 - {ENVELOPE_SURFACE} - c_s t) at t = 0.1, 0.15, 0.2: largest abs(mean r / r0 - 1) in bins {ENVELOPE_BIN} wide, N = {n}"
            ),
            value: fine.worst_envelope(),
            tolerance: envelope_tolerance(n),
            why: "Shu's SIS is static there; the SPH pressure of the shells is not exactly \
                  the SIS's and the wave front is spread over ~2h: measured 1.33% at N = \
                  2000 (out to 0.8 R at t = 0.2-0.6, the surface's signal included: 1.9% at \
                  2000, 1.5% at 8000); 2% at N = 8000, scaled as N^(-1/2)"
                .into(),
        },
    ];
    if n >= EXTRAPOLATION_MIN_N {
        checks.push(Check {
            problem: PROBLEM,
            name: format!(
                "rate extrapolated to infinite N from N = {n} and N/{COARSE} with an error ~ N^-{ORDER}: abs(rate_inf / 0.975 - 1) (rate_inf {extrapolated:.4})"
            ),
            value: (extrapolated / M0 - 1.0).abs(),
            tolerance: 0.03,
            why: format!(
                "the converged rate must be Shu's: the finite r_acc alone moves it to \
                 {shu_sink:.4} (Shu's own mass inside r_acc, -0.7%), and orders of 0.46-0.6 \
                 (the range measured from 5000 up) instead of 1/2 move the extrapolation by \
                 +0.6% to -1%; 3% holds both with room"
            ),
        });
    }
    let extrapolation_text = if n >= EXTRAPOLATION_MIN_N {
        format!("extrapolated to infinite N (error ~ N^-{ORDER}): {extrapolated:.4}")
    } else {
        format!(
            "the extrapolation to infinite N ({extrapolated:.4}) is not checked at N < \
             {EXTRAPOLATION_MIN_N}"
        )
    };
    let figures = figures(&fine, &coarse, &wave, n, n_coarse);
    let envelope_text = fine
        .envelope
        .iter()
        .map(|(t, bins)| {
            let worst = super::max_or_nan(bins.iter().map(|b| b.1.abs()));
            format!("{:.2e} at t = {t:.2}", worst)
        })
        .collect::<Vec<_>>()
        .join(", ");
    let steps_text = match method.bins {
        0 => "one global step".to_string(),
        b => format!("individual time steps in {b} levels of bins"),
    };
    Ok(Outcome {
        checks,
        figures,
        summary: format!(
            "Shu (1977) expansion-wave collapse: the singular isothermal sphere rho = c_s^2 / \
             (2 pi G r^2), G = c_s = R = 1 (M = 2), at rest, held by P_ext = c_s^2 rho(R) \
             (`[hydro] external_pressure`), isothermal; on concentric shells one local \
             spacing apart, each a Fibonacci lattice turned at random \
             (`jeans::ics::sphere::singular_isothermal_sphere`), of N = {n} for the whole \
             sphere: {} gas particles outside r_acc = {R_ACC}, and inside it a sink of the \
             SIS's own mass there ({:.4}) placed at t = 0 (see crates/jeans/src/problems/\
             validation/shu_collapse.rs for why not formed); no new sinks; Wendland C2, {viscosity}, \
             adaptive softening, {steps_text}. To t = \
             {T_END}: {} steps in {:.0} s; N = {n_coarse}: {} steps in {:.0} s; {wall:.0} s \
             in all. Rates fitted over t = {}-{}: {rate:.4} (N = {n}; {:.4} and {:.4} over \
             the two halves) and {rate_coarse:.4} (N = {n_coarse}) against 0.975; Shu's own mass inside r_acc grows at \
             {shu_sink:.4} over the window, and the similarity solution integrated here \
             gives m_0 = {:.5} (crates/jeans/src/exact/shu.rs); {extrapolation_text}. \
             Envelope ahead of the wave: largest mean displacement {envelope_text}.",
            fine.gas,
            fine.track[0].1,
            fine.steps,
            fine.wall,
            coarse.steps,
            coarse.wall,
            WINDOW.0,
            WINDOW.1,
            halves[0],
            halves[1],
            wave.m0(),
            viscosity = super::viscosity_text(method),
        ),
    })
}

/// `shu_collapse.png`: the sink's mass against time; `shu_collapse_profiles.png`: density
/// and infall speed at the profile times, against Shu's.
fn figures(
    fine: &ShuRun,
    coarse: &ShuRun,
    wave: &ExpansionWave,
    n: usize,
    n_coarse: usize,
) -> Vec<Figure> {
    let track = |r: &ShuRun| -> Vec<(f64, f64)> { thinned(&r.track, 300).copied().collect() };
    let times: Vec<f64> = (0..=130).map(|k| T_END * k as f64 / 130.0).collect();
    let central: Vec<(f64, f64)> = times.iter().map(|&t| (t, M0 * t)).collect();
    let inside: Vec<(f64, f64)> = times
        .iter()
        .filter(|&&t| t > 0.0)
        .map(|&t| (t, wave.mass_inside(R_ACC, t, 1.0, 1.0)))
        .collect();
    let lr: Vec<f64> = (0..=60).map(|k| -2.0 + 2.0 * k as f64 / 60.0).collect();
    let names = ["t = 0", "t = 0.2", "t = 0.4", "t = 0.6"];
    let shu_names = ["Shu, t = 0.2", "Shu, t = 0.4", "Shu, t = 0.6"];
    let mut density = vec![Curve {
        name: "SIS (t = 0)".into(),
        colour: Colour::Black,
        points: lr
            .iter()
            .map(|&l| (l, (1.0 / (2.0 * PI)).log10() - 2.0 * l))
            .collect(),
    }];
    let mut velocity = Vec::new();
    for (k, (_, prof)) in fine.profiles.iter().enumerate().take(4) {
        density.push(Curve {
            name: names[k].into(),
            colour: Colour::Series(k),
            points: prof.iter().map(|(l, v)| (*l, v[0])).collect(),
        });
        velocity.push(Curve {
            name: names[k].into(),
            colour: Colour::Series(k),
            points: prof.iter().map(|(l, v)| (*l, v[1])).collect(),
        });
    }
    for (k, &t) in PROFILE_TIMES.iter().enumerate() {
        let grey = Colour::Series(7);
        density.push(Curve {
            name: shu_names[k].into(),
            colour: grey,
            points: lr
                .iter()
                .map(|&l| (l, wave.density(10f64.powf(l), t, 1.0, 1.0).log10()))
                .collect(),
        });
        velocity.push(Curve {
            name: shu_names[k].into(),
            colour: grey,
            points: lr
                .iter()
                .filter(|&&l| 10f64.powf(l) >= R_ACC)
                .map(|&l| (l, wave.velocity(10f64.powf(l), t, 1.0)))
                .collect(),
        });
    }
    let figure = Plot {
        file: "shu_collapse.png".into(),
        title: format!(
            "Shu collapse (G = c_s = R = 1): sink mass against time, r_acc = {R_ACC}, wave r = c_s t"
        ),
        panels: vec![Panel {
            xlabel: "t c_s / R".into(),
            ylabel: "sink mass".into(),
            curves: vec![
                Curve {
                    name: "0.975 t (Shu's central mass)".into(),
                    colour: Colour::Black,
                    points: central,
                },
                Curve {
                    name: "Shu: mass inside r_acc".into(),
                    colour: Colour::Series(7),
                    points: inside,
                },
                Curve {
                    name: format!("sink, N = {n}"),
                    colour: Colour::Series(0),
                    points: track(fine),
                },
                Curve {
                    name: format!("sink, N = {n_coarse}"),
                    colour: Colour::Series(1),
                    points: track(coarse),
                },
            ],
        }],
    };
    let profiles = Plot {
        file: "shu_collapse_profiles.png".into(),
        title: format!(
            "Shu collapse, N = {n}: gas density and radial velocity about the sink, against Shu (1977)"
        ),
        panels: vec![
            Panel {
                xlabel: "log10 r".into(),
                ylabel: "log10 rho".into(),
                curves: density,
            },
            Panel {
                xlabel: "log10 r".into(),
                ylabel: "v_r / c_s".into(),
                curves: velocity,
            },
        ],
    };
    vec![Figure::Plot(figure), Figure::Plot(profiles)]
}
