//! Two sinks on an eccentric Kepler orbit (no gas) for 100 periods, with the simulation's
//! own step (the sinks' encounter criterion at the step's predicted middle), against the
//! closed form: the period, the energy (bounded, not drifting), the angular momentum, and
//! the precession of the periapsis, which the leapfrog makes at second order in the step
//! (checked with two fixed steps a factor 2 apart).

/// The particle number of the published figures (docs/validation.md).
/// The two sinks; the problem has no gas.
pub const DEFAULT_N: usize = 2;

use super::{since, Check, Colour, Curve, Figure, Method, Outcome, Panel, Plot, Progress};
use crate::boundary::Boundary;
use crate::gravity::fmm::GravityParams;
use crate::hydro::EquationOfState;
use crate::integrate::timestep::TimestepParams;
use crate::kernel::KernelKind;
use crate::sim::{GravityConfig, Simulation, SphConfig};
use crate::sinks::{Sink, SinkParams, Sinks};
use std::f64::consts::PI;
use std::time::Instant;

const PROBLEM: &str = "sink_binary";

/// Semi-major axis and eccentricity of the relative orbit, each sink's mass (G = 1): the
/// period is 2 pi, pericentre 0.5 and apocentre 1.5.
const A: f64 = 1.0;
const E: f64 = 0.5;
const M: f64 = 0.5;

/// Periods followed.
const ORBITS: usize = 100;

/// Steps per period of the two fixed-step runs of the precession's order: the finer must
/// stay below the encounter step at pericentre (0.05 sqrt(r^3 / G M) = 0.0177, P / 355),
/// so that dt_max alone sets every step.
const FIXED_STEPS: [f64; 2] = [400.0, 800.0];

fn period() -> f64 {
    2.0 * PI * (A.powi(3) / (2.0 * M)).sqrt()
}

/// What one run leaves: pericentre passages (time and the angle of the relative vector
/// there, unwrapped), the energy error and separation at each step, the relative vector,
/// and the worst angular-momentum error.
struct BinaryRun {
    passages: Vec<(f64, f64)>,
    energy: Vec<(f64, f64)>,
    separation: Vec<(f64, f64)>,
    relative: Vec<(f64, f64)>,
    angular_momentum: f64,
    steps: u64,
}

impl BinaryRun {
    /// The mean period from the first to the last pericentre passage (NaN without two).
    fn period(&self) -> f64 {
        let n = self.passages.len();
        if n < 2 {
            return f64::NAN;
        }
        (self.passages[n - 1].0 - self.passages[0].0) / (n - 1) as f64
    }

    /// The mean advance of the periapsis per orbit, radians (NaN without two passages).
    fn precession(&self) -> f64 {
        let n = self.passages.len();
        if n < 2 {
            return f64::NAN;
        }
        (self.passages[n - 1].1 - self.passages[0].1) / (n - 1) as f64 - 2.0 * PI
    }

    /// The largest abs(dE/E) over the steps whose time lies in `[t0, t1]` periods (NaN
    /// where a value is).
    fn worst_energy(&self, t0: f64, t1: f64) -> f64 {
        let p = period();
        super::max_or_nan(
            self.energy
                .iter()
                .filter(|(t, _)| *t >= t0 * p && *t <= t1 * p)
                .map(|(_, e)| e.abs()),
        )
    }
}

fn sink(id: u64, pos: [f64; 3], vel: [f64; 3]) -> Sink {
    Sink {
        id,
        pos,
        vel,
        mass: M,
        r_acc: 0.01,
        spin: [0.0; 3],
        accreted_mass: 0.0,
        formation_time: 0.0,
        acc: [0.0; 3],
        pot: 0.0,
    }
}

/// The binary from apocentre on the x axis for [`ORBITS`] periods, with steps no longer
/// than `dt_max` (infinite: the simulation's own).
fn binary_run(
    dt_max: f64,
    bins: u32,
    label: &str,
    progress: &dyn Progress,
) -> Result<BinaryRun, String> {
    let r_apo = A * (1.0 + E);
    let v_rel = ((2.0 * M) * (1.0 - E) / (A * (1.0 + E))).sqrt();
    let mut sinks = Sinks::default();
    sinks.push(sink(1, [0.5 * r_apo, 0.0, 0.0], [0.0, 0.5 * v_rel, 0.0]));
    sinks.push(sink(2, [-0.5 * r_apo, 0.0, 0.0], [0.0, -0.5 * v_rel, 0.0]));
    let gravity = GravityConfig {
        params: GravityParams::default(),
        softening: 0.0,
        collisionless_softening: 0.0,
        adaptive_softening: true,
    };
    let config = SphConfig::with_kernel(
        KernelKind::WendlandC2,
        EquationOfState::Isothermal { sound_speed: 1.0 },
    );
    let timestep = TimestepParams {
        dt_max,
        bins,
        ..TimestepParams::default()
    };
    let err = |e: crate::sim::SimError| format!("{label}: {e}");
    let mut sim = Simulation::with_gravity(
        crate::Particles::default(),
        crate::Particles::default(),
        Boundary::Open,
        config,
        timestep,
        0.0,
        gravity,
    )
    .map_err(err)?;
    // Newtonian sinks (no softening): the closed form is the point-mass orbit.
    sim.enable_sinks(sinks, SinkParams::new(1e10, 0.01))
        .map_err(err)?;
    let b0 = sim.budget();
    let t_end = ORBITS as f64 * period();
    let rel = |s: &Simulation| {
        let (a, b) = (s.sinks.pos[0], s.sinks.pos[1]);
        [a[0] - b[0], a[1] - b[1]]
    };
    // Separation and unwrapped angle of the relative vector at each step.
    let mut hist: Vec<(f64, f64, f64)> = vec![(0.0, r_apo, 0.0)];
    let mut out = BinaryRun {
        passages: Vec::new(),
        energy: vec![(0.0, 0.0)],
        separation: vec![(0.0, r_apo)],
        relative: vec![(r_apo, 0.0)],
        angular_momentum: 0.0,
        steps: 0,
    };
    let start = Instant::now();
    progress.begin(label, t_end);
    while sim.time < t_end * (1.0 - 1e-12) {
        sim.step(t_end - sim.time)
            .map_err(|e| format!("{label}: step {}: {e}", sim.step))?;
        let d = rel(&sim);
        let r = d[0].hypot(d[1]);
        let prev = hist[hist.len() - 1].2;
        // The angle advances by less than pi per step (hundreds of steps per orbit).
        let mut phi = d[1].atan2(d[0]);
        phi += 2.0 * PI * ((prev - phi) / (2.0 * PI)).round();
        hist.push((sim.time, r, phi));
        let k = hist.len();
        // A pericentre passage: the separation's local minimum, timed by the vertex of
        // the parabola through the three steps around it, and the angle there from the
        // parabola through the same three angles.
        if k >= 3 && hist[k - 2].1 < hist[k - 3].1 && hist[k - 2].1 <= hist[k - 1].1 {
            let ((t0, r0, p0), (t1, r1, p1), (t2, r2, p2)) =
                (hist[k - 3], hist[k - 2], hist[k - 1]);
            let num = (t1 - t0).powi(2) * (r1 - r2) - (t1 - t2).powi(2) * (r1 - r0);
            let den = (t1 - t0) * (r1 - r2) - (t1 - t2) * (r1 - r0);
            let tp = t1 - 0.5 * num / den;
            let lagrange = p0 * (tp - t1) * (tp - t2) / ((t0 - t1) * (t0 - t2))
                + p1 * (tp - t0) * (tp - t2) / ((t1 - t0) * (t1 - t2))
                + p2 * (tp - t0) * (tp - t1) / ((t2 - t0) * (t2 - t1));
            out.passages.push((tp, lagrange));
        }
        let b = sim.budget();
        out.energy.push((
            sim.time,
            (b.total_energy() - b0.total_energy()) / b0.total_energy().abs(),
        ));
        out.angular_momentum = super::nan_max(
            out.angular_momentum,
            (b.angular_momentum[2] - b0.angular_momentum[2]).abs() / b0.angular_momentum[2],
        );
        out.separation.push((sim.time, r));
        out.relative.push((d[0], d[1]));
        progress.step(label, &sim, t_end, since(start));
    }
    progress.end();
    out.steps = sim.step;
    Ok(out)
}

/// The closed-form separation at time t from apocentre: Kepler's equation
/// `E - e sin E = M` (mean anomaly `M = pi + 2 pi t / P`) by Newton's method, `r = a (1 -
/// e cos E)`.
fn kepler_separation(t: f64) -> f64 {
    let mean = PI + 2.0 * PI * t / period();
    let mut ecc = mean;
    for _ in 0..50 {
        ecc -= (ecc - E * ecc.sin() - mean) / (1.0 - E * ecc.cos());
    }
    A * (1.0 - E * ecc.cos())
}

/// `n` (default 2, the sinks) is not used: the problem has no gas.
pub fn run(_n: usize, method: Method, progress: &dyn Progress) -> Result<Outcome, String> {
    let start = Instant::now();
    let p = period();
    let own = binary_run(f64::INFINITY, method.bins, PROBLEM, progress)?;
    let fixed: Vec<BinaryRun> = FIXED_STEPS
        .iter()
        .map(|&k| {
            let label = format!("{PROBLEM} (P/{k} steps)");
            binary_run(p / k, method.bins, &label, progress)
        })
        .collect::<Result<_, _>>()?;
    let wall = start.elapsed().as_secs_f64();
    let steps_per_orbit = own.steps as f64 / ORBITS as f64;
    let early = own.worst_energy(0.0, 10.0);
    let late = own.worst_energy(ORBITS as f64 - 10.0, ORBITS as f64);
    let order = fixed[0].precession() / fixed[1].precession();
    let checks = vec![
        Check {
            problem: PROBLEM,
            name: format!(
                "pericentre passages in {ORBITS} periods: abs(count - {ORBITS}) (measured {})",
                own.passages.len()
            ),
            value: (own.passages.len() as f64 - ORBITS as f64).abs(),
            tolerance: 0.0,
            why: "from apocentre, one passage per period: a missed or doubled one is a broken \
                  orbit or a broken passage finder"
                .into(),
        },
        Check {
            problem: PROBLEM,
            name: format!(
                "period from the first to the last pericentre passage against 2 pi (a^3 / G M)^(1/2): abs(P / P_Kepler - 1), {steps_per_orbit:.0} steps per orbit"
            ),
            value: (own.period() / p - 1.0).abs(),
            tolerance: 1e-3,
            why: "measured 3.72e-4, the leapfrog's phase error at this step; 1e-3 is under 3x \
                  that, and a wrong mass or G gives percents"
                .into(),
        },
        Check {
            problem: PROBLEM,
            name: format!("largest abs(E - E0) / abs(E0) over {ORBITS} periods"),
            value: own.worst_energy(0.0, ORBITS as f64),
            tolerance: 2e-3,
            why: "measured 1.08e-3, reached at the first pericentre passage (the leapfrog's \
                  error is largest there); 2e-3 holds it with room and fails the linear drift \
                  of a step chosen at its start (6.1e-3 after 100 periods, tests/sink_runs.rs)"
                .into(),
        },
        Check {
            problem: PROBLEM,
            name: "energy error bounded: largest abs(dE/E) over the last 10 periods / over the first 10".into(),
            value: late / early,
            tolerance: 1.2,
            why: "a bounded error gives 1 (measured 1.00: the same pericentre peaks); a \
                  drift of the start-of-step kind gives about 10"
                .into(),
        },
        Check {
            problem: PROBLEM,
            name: format!("largest abs(L_z - L_z(0)) / L_z(0) over {ORBITS} periods"),
            value: own.angular_momentum,
            tolerance: 1e-12,
            why: "the pair force is central and equal and opposite, so kicks and drifts keep \
                  L: what is left is rounding (measured 1.2e-14 at worst over the run)"
                .into(),
        },
        Check {
            problem: PROBLEM,
            name: format!(
                "precession of the periapsis per orbit, radians (measured {:.3e}; Kepler: 0)",
                own.precession()
            ),
            value: own.precession().abs(),
            tolerance: 5e-3,
            why: "the leapfrog precesses at second order in the step (next check); measured \
                  +1.68e-3 rad per orbit at this step, which crowds the steps at pericentre \
                  (a fixed step of as many per orbit precesses ~ -8.8e-3, the P/400 run's \
                  value scaled by the step squared); 5e-3 is 3x the measured value"
                .into(),
        },
        Check {
            problem: PROBLEM,
            name: format!(
                "order of the precession: fixed steps P/{} over P/{} give {order:.3}; abs(ratio / 4 - 1)",
                FIXED_STEPS[0], FIXED_STEPS[1]
            ),
            value: (order / 4.0 - 1.0).abs(),
            tolerance: 0.05,
            why: "second order: halving the step quarters the precession (measured ratio \
                  3.998); 5% leaves room for the next order, and a first-order error gives 2"
                .into(),
        },
    ];
    let three = 3.0 * p;
    let last_start = (ORBITS as f64 - 3.0) * p;
    let orbit = |from: f64, to: f64| -> Vec<(f64, f64)> {
        own.separation
            .iter()
            .zip(&own.relative)
            .filter(|((t, _), _)| *t >= from && *t <= to)
            .map(|(_, r)| *r)
            .collect()
    };
    let ellipse: Vec<(f64, f64)> = (0..=200)
        .map(|k| {
            // Focus at the origin, periapsis on -x (the start is apocentre on +x).
            let nu = 2.0 * PI * k as f64 / 200.0;
            let r = A * (1.0 - E * E) / (1.0 + E * nu.cos());
            (-r * nu.cos(), -r * nu.sin())
        })
        .collect();
    // The energy error's range in each period: a flat band is a bounded error.
    let per_period = |pick: fn(f64, f64) -> f64, init: f64| -> Vec<(f64, f64)> {
        (0..ORBITS)
            .map(|k| {
                let (t0, t1) = (k as f64 * p, (k + 1) as f64 * p);
                let v = own
                    .energy
                    .iter()
                    .filter(|(t, _)| *t >= t0 && *t < t1)
                    .fold(init, |a, (_, e)| pick(a, *e));
                (k as f64 + 0.5, v)
            })
            .collect()
    };
    let separation: Vec<(f64, f64)> = own
        .separation
        .iter()
        .filter(|(t, _)| *t <= three)
        .map(|(t, r)| (t / p, *r))
        .collect();
    let kepler: Vec<(f64, f64)> = (0..=300)
        .map(|k| {
            let t = three * k as f64 / 300.0;
            (t / p, kepler_separation(t))
        })
        .collect();
    let figure = Plot {
        file: "sink_binary.png".into(),
        title: format!(
            "Two sinks, e = {E}, {ORBITS} periods, {steps_per_orbit:.0} steps per orbit: orbit, energy error, separation"
        ),
        panels: vec![
            Panel {
                xlabel: "x1 - x2".into(),
                ylabel: "y1 - y2".into(),
                curves: vec![
                    Curve {
                        name: "Kepler ellipse".into(),
                        colour: Colour::Black,
                        points: ellipse,
                    },
                    Curve {
                        name: "orbits 1-3".into(),
                        colour: Colour::Series(0),
                        points: orbit(0.0, three),
                    },
                    Curve {
                        name: "orbits 98-100".into(),
                        colour: Colour::Series(1),
                        points: orbit(last_start, ORBITS as f64 * p),
                    },
                ],
            },
            Panel {
                xlabel: "period".into(),
                ylabel: "(E - E0) / abs(E0): range in each period".into(),
                curves: vec![
                    Curve {
                        name: "largest".into(),
                        colour: Colour::Series(2),
                        points: per_period(f64::max, f64::NEG_INFINITY),
                    },
                    Curve {
                        name: "smallest".into(),
                        colour: Colour::Series(3),
                        points: per_period(f64::min, f64::INFINITY),
                    },
                ],
            },
            Panel {
                xlabel: "t / P".into(),
                ylabel: "separation".into(),
                curves: vec![
                    Curve {
                        name: "Kepler".into(),
                        colour: Colour::Black,
                        points: kepler,
                    },
                    Curve {
                        name: "sinks".into(),
                        colour: Colour::Series(0),
                        points: separation,
                    },
                ],
            },
        ],
    };
    Ok(Outcome {
        checks,
        figures: vec![Figure::Plot(figure)],
        summary: format!(
            "Two sinks of mass {M} (G = 1, no gas, no softening) on an e = {E} orbit of \
             semi-major axis {A} (period 2 pi), from apocentre, for {ORBITS} periods with \
             one global step set by the sinks' encounter criterion 0.05 (r^3 / G(M_a + \
             M_b))^(1/2) at the step's predicted middle: {} steps ({steps_per_orbit:.0} per \
             orbit). Measured: period {:.6} against {p:.6}, energy error {early:.3e} at \
             worst in the first 10 periods and {late:.3e} in the last 10, periapsis \
             advance {:.3e} rad per orbit. The precession's order from two runs at fixed \
             steps P/{} and P/{} ({:.3e} and {:.3e} rad per orbit). {wall:.1} s wall in \
             all. `--n` is not used (no gas).",
            own.steps,
            own.period(),
            own.precession(),
            FIXED_STEPS[0],
            FIXED_STEPS[1],
            fixed[0].precession(),
            fixed[1].precession(),
        ),
    })
}
