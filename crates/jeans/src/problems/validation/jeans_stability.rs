//! Jeans stability of a uniform isothermal sphere: one of half the Jeans mass stays
//! bounded (it rebounds and disperses), one of twice the Jeans mass collapses, each against
//! the 1D Lagrangian solution of the same sphere.

/// The particle number of the published figures (docs/validation.md).
pub const DEFAULT_N: usize = 16_000;

use super::{
    column_density, isolated_gas, lagrangian_radii, max_or_nan, since, thinned, Check, Colour,
    Curve, Figure, Map, Method, Outcome, Panel, Plot, Progress,
};
use crate::exact::spherical::{jeans_sound_speed, unit_sphere_free_fall_time, SphericalGas};
use crate::hydro::EquationOfState;
use std::f64::consts::PI;
use std::time::Instant;

const PROBLEM: &str = "jeans_stability";

/// Masses in units of the Jeans mass: the bounded and the collapsing sphere.
const BELOW: f64 = 0.5;
const ABOVE: f64 = 2.0;

/// Mass fractions followed.
const SHELLS: [f64; 3] = [0.1, 0.5, 0.9];

/// Shells of the 1D reference.
const ZONES: usize = 2000;

/// The bounded sphere is followed to this many free-fall times (its inner shell has
/// rebounded to twice its initial radius by then in the reference).
const BELOW_END: f64 = 2.0;

/// The collapse is timed when the inner (10%) shell has shrunk to this fraction of its
/// initial radius (its mean density up 37-fold).
const COLLAPSED: f64 = 0.3;

/// M = R = G = 1: rho0 = 3 / (4 pi).
fn rho0() -> f64 {
    3.0 / (4.0 * PI)
}
fn t_ff() -> f64 {
    unit_sphere_free_fall_time()
}

/// The isothermal sound speed that makes the sphere (M = 1) `mass_over_jeans` Jeans masses.
fn sound_speed(mass_over_jeans: f64) -> f64 {
    jeans_sound_speed(1.0 / mass_over_jeans, rho0(), 1.0)
}

/// A time series of `r / r(0)` of the [`SHELLS`], time in t_ff.
type Track = Vec<(f64, [f64; 3])>;

/// The 1D reference of the sphere to `t_end` (in t_ff), sampled every 0.005 t_ff; it stops
/// early when the shells cross (a collapse the 1D scheme cannot follow).
fn reference(c_s: f64, t_end: f64) -> Track {
    let mut s = SphericalGas::at_rest(ZONES, 1.0, 0.0, |r| r * r * r);
    s.isothermal = Some(c_s * c_s);
    let r0 = SHELLS.map(|q| s.mass_radius(q));
    let mut track = vec![(0.0, [1.0; 3])];
    let samples = (t_end / 0.005).ceil() as usize;
    for i in 1..=samples {
        let t = t_end * i as f64 / samples as f64;
        s.advance_to(t * t_ff());
        let r = SHELLS.map(|q| s.mass_radius(q));
        if r.iter().any(|x| !x.is_finite()) {
            break;
        }
        track.push((t, [r[0] / r0[0], r[1] / r0[1], r[2] / r0[2]]));
    }
    track
}

/// Shell `k` of `track` at time `t` (linear between samples; NaN outside).
fn at(track: &Track, k: usize, t: f64) -> f64 {
    let (first, last) = (track[0].0, track[track.len() - 1].0);
    // A sample within 1e-9 t_ff of an end still counts (the runs end on t_end exactly).
    if t < first - 1e-9 || t > last + 1e-9 {
        return f64::NAN;
    }
    if track.len() == 1 {
        return track[0].1[k];
    }
    let i = track
        .partition_point(|(ti, _)| *ti < t)
        .clamp(1, track.len() - 1);
    let (t0, a) = (track[i - 1].0, track[i - 1].1[k]);
    let (t1, b) = (track[i].0, track[i].1[k]);
    a + (b - a) * (t - t0) / (t1 - t0)
}

/// When shell `k` of `track` first falls to `level` (linear between samples); NaN if never.
fn crossing(track: &Track, k: usize, level: f64) -> f64 {
    track
        .windows(2)
        .find(|w| w[1].1[k] <= level)
        .map(|w| {
            let (t0, a, t1, b) = (w[0].0, w[0].1[k], w[1].0, w[1].1[k]);
            t0 + (t1 - t0) * (a - level) / (a - b)
        })
        .unwrap_or(f64::NAN)
}

/// One SPH run of the sphere of `mass_over_jeans` to `t_end` t_ff, or until its inner
/// shell is at `stop_below` of its initial radius; its track, step count and particle count.
/// Its last state is mapped for the file `render`.
fn sph_run(
    n: usize,
    mass_over_jeans: f64,
    t_end: f64,
    stop_below: f64,
    render: Option<&str>,
    width: f64,
    method: Method,
    progress: &dyn Progress,
) -> Result<SphRun, String> {
    let c_s = sound_speed(mass_over_jeans);
    let label = format!("{PROBLEM} (M = {mass_over_jeans} M_J)");
    let p = crate::ics::sphere::uniform_gas_sphere(n, 1.5 * c_s * c_s, 1);
    let n = p.len();
    let start = Instant::now();
    let mut sim = isolated_gas(
        p,
        EquationOfState::Isothermal { sound_speed: c_s },
        &label,
        method,
    )?;
    let r0 = lagrangian_radii(&sim, &SHELLS);
    let t_stop = t_end * t_ff();
    progress.begin(&label, t_stop);
    let mut track = vec![(0.0, [1.0; 3])];
    while sim.time < t_stop * (1.0 - 1e-12) {
        sim.step(t_stop - sim.time)
            .map_err(|e| format!("{label}: step {}: {e}", sim.step))?;
        let r = lagrangian_radii(&sim, &SHELLS);
        let rel = [r[0] / r0[0], r[1] / r0[1], r[2] / r0[2]];
        track.push((sim.time / t_ff(), rel));
        progress.step(&label, &sim, t_stop, since(start));
        if rel[0] < stop_below {
            break;
        }
    }
    progress.end();
    let name = format!(
        "Uniform isothermal sphere of {mass_over_jeans} Jeans masses, t = {:.2} t_ff",
        sim.time / t_ff()
    );
    Ok(SphRun {
        track,
        steps: sim.step,
        n,
        map: render.map(|file| column_density(&sim, width, file, &name)),
    })
}

/// The largest `|r_sph / r_ref - 1|` of the shells `shells` over the SPH samples up to
/// `upto` t_ff.
fn worst(sph: &Track, reference: &Track, shells: &[usize], upto: f64) -> f64 {
    max_or_nan(
        sph.iter()
            .filter(|(t, _)| *t <= upto + 1e-12)
            .flat_map(|(t, r)| {
                shells
                    .iter()
                    .map(move |&k| (r[k] / at(reference, k, *t) - 1.0).abs())
            }),
    )
}

/// The mass (in M_J) between bounded and collapsing in the 1D reference, by bisection
/// between `BELOW` and `ABOVE` on a coarser grid: collapse is the inner shell below 0.1 of
/// its radius (or the shells crossing) within 3 t_ff.
fn reference_threshold() -> f64 {
    let collapses = |mj: f64| {
        let c_s = sound_speed(mj);
        let mut s = SphericalGas::at_rest(400, 1.0, 0.0, |r| r * r * r);
        s.isothermal = Some(c_s * c_s);
        let r0 = s.mass_radius(SHELLS[0]);
        let mut t = 0.0;
        while t < 3.0 {
            t += 0.02;
            s.advance_to(t * t_ff());
            let r = s.mass_radius(SHELLS[0]) / r0;
            if !r.is_finite() || r < 0.1 {
                return true;
            }
            if r > 2.0 {
                return false;
            }
        }
        false
    };
    let (mut lo, mut hi) = (BELOW, ABOVE);
    for _ in 0..8 {
        let mid = 0.5 * (lo + hi);
        if collapses(mid) {
            hi = mid;
        } else {
            lo = mid;
        }
    }
    0.5 * (lo + hi)
}

/// One SPH run: its track, step and particle counts.
struct SphRun {
    track: Track,
    steps: u64,
    n: usize,
    map: Option<Map>,
}

/// The Jeans-stability problem: each sphere at about `n` particles and at n/8 (the
/// convergence), against the 1D reference; the figure `jeans_stability.png` and renders of
/// the two fine runs' last states.
pub fn run(n: usize, method: Method, progress: &dyn Progress) -> Result<Outcome, String> {
    let start = Instant::now();
    let (c_below, c_above) = (sound_speed(BELOW), sound_speed(ABOVE));
    let ref_below = reference(c_below, BELOW_END);
    let ref_above = reference(c_above, 1.2);
    let t_ref_collapse = crossing(&ref_above, 0, COLLAPSED);
    let t_radii_above = crossing(&ref_above, 0, 0.5);
    let coarse_n = (n / 8).max(1);
    let below_run = |n: usize, render: Option<&str>| {
        sph_run(n, BELOW, BELOW_END, 0.0, render, 6.0, method, progress)
    };
    // Followed a little past the reference's collapse time (or until it is timed).
    let above_run = |n: usize, render: Option<&str>| {
        sph_run(
            n,
            ABOVE,
            1.25 * t_ref_collapse,
            0.8 * COLLAPSED,
            render,
            1.0,
            method,
            progress,
        )
    };
    let mut below = below_run(n, Some("jeans_stability_below.png"))?;
    let below_coarse = below_run(coarse_n, None)?;
    let mut above = above_run(n, Some("jeans_stability_above.png"))?;
    let above_coarse = above_run(coarse_n, None)?;
    let threshold = reference_threshold();
    let collapse_error =
        |r: &SphRun| (crossing(&r.track, 0, COLLAPSED) / t_ref_collapse - 1.0).abs();
    let t_sph_collapse = crossing(&above.track, 0, COLLAPSED);
    let end_below = below.track.last().map(|(_, r)| r[0]).unwrap_or(f64::NAN);
    let min_below = below
        .track
        .iter()
        .map(|(_, r)| r[0])
        .fold(f64::INFINITY, f64::min);
    let min_ref = ref_below
        .iter()
        .map(|(_, r)| r[0])
        .fold(f64::INFINITY, f64::min);
    let all = [0, 1, 2];
    let radii_below = |r: &SphRun| worst(&r.track, &ref_below, &all, BELOW_END);
    let radii_above = |r: &SphRun| worst(&r.track, &ref_above, &all, t_radii_above);
    let (nf, nc) = (below.n, below_coarse.n);
    let convergence_why = "an error that shrinks at least like the smoothing length h ~ \
                           N^(-1/3) gives 0.5 for 8x the particles; 0.6 leaves room for noise";
    let checks = vec![
        Check {
            problem: PROBLEM,
            name: format!(
                "M = {BELOW} M_J stays bounded: r_10%(0) / r_10%({BELOW_END} t_ff), N = {nf}"
            ),
            value: 1.0 / end_below,
            tolerance: 1.0,
            why: format!(
                "below the Jeans mass pressure wins: the inner shell, after contracting to \
                 {min_ref:.2} of its radius (SPH {min_below:.2}), rebounds beyond its start \
                 (the 1D reference: {:.2} of it at {BELOW_END} t_ff); a value above 1 is \
                 a sphere still contracting",
                1.0 / at(&ref_below, 0, BELOW_END)
            ),
        },
        Check {
            problem: PROBLEM,
            name: format!(
                "M = {BELOW} M_J: largest relative error of the 10/50/90% Lagrangian radii against the 1D reference up to {BELOW_END} t_ff, N = {nf}"
            ),
            value: radii_below(&below),
            tolerance: 0.25,
            why: "measured 47%, 23% and 18% at N = 1,000, 8,000 and 16,000, largest on the \
                  inner shell as it rebounds near 1.1 t_ff: the error falls like h (the \
                  next check), and 25% holds from N = 8,000 (the CI's run) up"
                .into(),
        },
        Check {
            problem: PROBLEM,
            name: format!(
                "M = {BELOW} M_J: that radius error at N = {nf} over the one at N = {nc}"
            ),
            value: radii_below(&below) / radii_below(&below_coarse),
            tolerance: 0.6,
            why: convergence_why.into(),
        },
        Check {
            problem: PROBLEM,
            name: format!(
                "M = {ABOVE} M_J collapses: time for the 10% shell to reach {COLLAPSED} of its radius, relative error against the 1D reference ({t_ref_collapse:.3} t_ff), N = {nf}"
            ),
            value: collapse_error(&above),
            tolerance: 0.05,
            why: "the centre of a uniform sphere feels no pressure gradient until the \
                  rarefaction from the surface reaches it, so it falls freely; the SPH \
                  centre is late by 10%, 6.1%, 3.7% and 2.4% at N = 2,000, 4,000, 8,000 \
                  and 16,000 (measured); 5% holds from N = 8,000 (the CI's run) up; NaN \
                  (a failure) if it never collapses"
                .into(),
        },
        Check {
            problem: PROBLEM,
            name: format!(
                "M = {ABOVE} M_J: that collapse-time error at N = {nf} over the one at N = {nc}"
            ),
            value: collapse_error(&above) / collapse_error(&above_coarse),
            tolerance: 0.6,
            why: convergence_why.into(),
        },
        Check {
            problem: PROBLEM,
            name: format!(
                "M = {ABOVE} M_J: largest relative error of the 10/50/90% Lagrangian radii against the 1D reference up to {t_radii_above:.3} t_ff (inner shell at half its radius), N = {nf}"
            ),
            value: radii_above(&above),
            tolerance: 0.12,
            why: "measured 9.3% and 7.2% at N = 8,000 and 16,000; 12% holds from N = 8,000 \
                  (the CI's run) up; compared until the \
                  inner shell has halved its radius, after which its steep fall turns any \
                  delay into a large radius error (the collapse time is checked above)"
                .into(),
        },
    ];
    let runs_text = format!(
        "N = {nf} ({} and {} steps) and N = {nc} ({} and {} steps)",
        below.steps, above.steps, below_coarse.steps, above_coarse.steps
    );
    let maps = [below.map.take(), above.map.take()];
    let (below, above) = (&below.track, &above.track);
    let names_sph = SHELLS.map(|q| format!("SPH, {:.0}% of the mass", 100.0 * q));
    let names_ref = SHELLS.map(|q| format!("1D reference, {:.0}%", 100.0 * q));
    let curves = |sph: &Track, reference: &Track| -> Vec<Curve> {
        let mut c = Vec::new();
        for k in 0..3 {
            c.push(Curve {
                name: names_sph[k].clone(),
                colour: Colour::Series(k),
                points: thinned(sph, 80).map(|(t, r)| (*t, r[k])).collect(),
            });
        }
        for k in 0..3 {
            let dark = Colour::Dark(k);
            c.push(Curve {
                name: names_ref[k].clone(),
                colour: dark,
                points: thinned(reference, 80).map(|(t, r)| (*t, r[k])).collect(),
            });
        }
        c
    };
    let ylabel_below = format!("r / r(0), M = {BELOW} M_J");
    let ylabel_above = format!("r / r(0), M = {ABOVE} M_J");
    let figure = Plot {
        file: "jeans_stability.png".into(),
        title: "Uniform isothermal spheres below and above the Jeans mass: Lagrangian radii, SPH against the 1D solution".into(),
        panels: vec![
            Panel {
                xlabel: "t / t_ff".into(),
                ylabel: ylabel_below,
                curves: curves(below, &ref_below),
            },
            Panel {
                xlabel: "t / t_ff".into(),
                ylabel: ylabel_above,
                curves: curves(above, &ref_above),
            },
        ],
    };
    let wall = start.elapsed().as_secs_f64();
    Ok(Outcome {
        checks,
        figures: std::iter::once(Figure::Plot(figure))
            .chain(maps.into_iter().flatten().map(Figure::Map))
            .collect(),
        summary: format!(
            "Uniform isothermal spheres, M = R = G = 1, at rest, free surface, from a glass: \
             M = {BELOW} M_J (c_s = {c_below:.4}, E_th/|W| = {:.2}; to {BELOW_END} t_ff) \
             and M = {ABOVE} M_J (c_s = {c_above:.4}; until its inner shell has fallen to \
             {:.2} of its radius), each at {runs_text}; M_J = (pi^(5/2)/6) c_s^3 / \
             (G^(3/2) rho0^(1/2)); {wall:.0} s wall. Reference: the project's 1D Lagrangian \
             solver ({ZONES} shells, isothermal, exact shell gravity). Linear theory puts \
             the threshold at M = M_J; in the 1D reference a uniform sphere with a free \
             surface collapses above {threshold:.3} M_J. The collapsing sphere's inner shell \
             reaches {COLLAPSED} of its radius at {t_sph_collapse:.3} t_ff (reference \
             {t_ref_collapse:.3}).",
            2.5 * c_below * c_below,
            0.8 * COLLAPSED,
        ),
    })
}
