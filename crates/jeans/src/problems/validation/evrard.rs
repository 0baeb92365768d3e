//! The Evrard (1988, MNRAS 235, 911) collapse of a cold gas sphere, rho ~ 1/r, against the
//! 1D Lagrangian solution of the same sphere ([`SphericalGas`]): the shock, the binned
//! profiles at t = 0.8 and the energy to t = 3.

/// The particle number of the published figures (docs/validation.md).
pub const DEFAULT_N: usize = 10_000;

use super::{
    column_density, isolated_gas, mean, radial_bins, since, thinned, viscosity_text, Check, Colour,
    Curve, Figure, Method, Outcome, Panel, Plot, Progress,
};
use crate::exact::spherical::{interpolate, SphericalGas, Zone};
use crate::hydro::EquationOfState;
use crate::sim::Simulation;
use std::time::Instant;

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
pub fn run(n: usize, method: Method, progress: &dyn Progress) -> Result<Outcome, String> {
    const PROBLEM: &str = "evrard";
    let start = Instant::now();
    let gamma = 5.0 / 3.0;
    let mut reference = SphericalGas::evrard(EVRARD_ZONES, gamma, 0.05);
    reference.advance_to(0.8);
    let (r_shock, v_ahead) = reference.shock();
    let ref_profile = reference.profile();
    let p = crate::ics::sphere::evrard_sphere(n, 0.05, 1);
    let n = p.len();
    let eos = EquationOfState::Adiabatic { gamma };
    let mut sim = isolated_gas(p, eos, PROBLEM, method)?;
    let e0 = sim.budget();
    let t_compare = 0.8;
    let t_end = 3.0;
    progress.begin(PROBLEM, t_end);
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
    let mut map_compare = None;
    let mut shock: Option<ShockWidth> = None;
    let mut energy_error: f64 = 0.0;
    while sim.time < t_end * (1.0 - 1e-12) {
        let stop = if binned.is_none() { t_compare } else { t_end };
        sim.step(stop - sim.time)
            .map_err(|e| format!("{PROBLEM}: step {}: {e}", sim.step))?;
        if binned.is_none() && sim.time >= t_compare * (1.0 - 1e-12) {
            binned = Some(binned_profiles(&sim, &ref_profile));
            shock = Some(shock_width(&sim, &ref_profile, r_shock));
            map_compare = Some(column_density(
                &sim,
                1.0,
                "evrard_t0.8.png",
                "Evrard collapse",
            ));
        }
        if sim.synchronised() {
            record(&sim, &mut budget);
            let e = budget[budget.len() - 1].1[3];
            energy_error =
                energy_error.max((e - e0.total_energy()).abs() / e0.total_energy().abs());
        }
        progress.step(PROBLEM, &sim, t_end, since(start));
    }
    progress.end();
    let map_end = column_density(&sim, 2.0, "evrard_t3.png", "Evrard collapse");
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
    let panels: Vec<Panel> = (0..3)
        .map(|q| Panel {
            xlabel: "log10 r".into(),
            ylabel: QUANTITIES[q].into(),
            curves: vec![
                Curve {
                    name: "Jeans (SPH), binned".into(),
                    colour: Colour::Series(0),
                    points: binned.iter().map(|b| (b.0, b.1[q])).collect(),
                },
                Curve {
                    name: "1D reference".into(),
                    colour: Colour::Black,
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
    let profiles = Plot {
        file: "evrard_profiles.png".into(),
        title: format!(
            "Evrard collapse at t = 0.8, N = {n}, against the 1D reference ({EVRARD_ZONES} shells)"
        ),
        panels,
    };
    let series =
        |i: usize| -> Vec<(f64, f64)> { thinned(&budget, 200).map(|(t, e)| (*t, e[i])).collect() };
    let energy = Plot {
        file: "evrard_energy.png".into(),
        title: format!("Evrard collapse, N = {n}: energy budget to t = 3"),
        panels: vec![Panel {
            xlabel: "t".into(),
            ylabel: "energy".into(),
            curves: vec![
                Curve {
                    name: "kinetic".into(),
                    colour: Colour::Series(0),
                    points: series(0),
                },
                Curve {
                    name: "thermal".into(),
                    colour: Colour::Series(1),
                    points: series(1),
                },
                Curve {
                    name: "potential".into(),
                    colour: Colour::Series(2),
                    points: series(2),
                },
                Curve {
                    name: "total".into(),
                    colour: Colour::Black,
                    points: series(3),
                },
            ],
        }],
    };
    let wall = start.elapsed().as_secs_f64();
    let mut figures = vec![Figure::Plot(profiles), Figure::Plot(energy)];
    figures.extend(map_compare.map(Figure::Map));
    figures.push(Figure::Map(map_end));
    Ok(Outcome {
        checks,
        figures,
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
