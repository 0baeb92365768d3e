//! SPH with self-gravity (FMM): conservation laws and the potential energy of a uniform
//! sphere.

use jeans::boundary::Boundary;
use jeans::gravity::fmm::{fmm_gravity, GravityParams};
use jeans::hydro::EquationOfState;
use jeans::ics::lattice::cubic_lattice;
use jeans::ics::sphere::uniform_sphere;
use jeans::integrate::timestep::TimestepParams;
use jeans::kernel::KernelKind;
use jeans::sim::{GravityConfig, SimError, Simulation, SphConfig};
use jeans::tree::{SplitRule, Tree};
use jeans::Particles;

/// A gas ball of unit mass and radius (lattice cut to a sphere), slowly rotating.
fn ball(u: f64) -> Particles {
    let pos: Vec<[f64; 3]> = cubic_lattice([20; 3], [-1.0; 3], [0.1; 3])
        .into_iter()
        .filter(|x| x[0] * x[0] + x[1] * x[1] + x[2] * x[2] < 1.0)
        .collect();
    let n = pos.len();
    let vel = pos
        .iter()
        .map(|x| [-0.2 * x[1], 0.2 * x[0], 0.05 * x[2]])
        .collect();
    let mut p = Particles::from_state(pos, vel, vec![1.0 / n as f64; n]);
    p.u = vec![u; n];
    p
}

fn config(eos: EquationOfState) -> SphConfig {
    SphConfig::with_kernel(KernelKind::WendlandC2, eos)
}

const GRAVITY: GravityConfig = GravityConfig {
    params: GravityParams {
        order: 5,
        theta: 0.5,
        mass_dependent_theta: false,
        tolerance: None,
        g: 1.0,
        leaf_size: jeans::gravity::fmm::DEFAULT_FMM_LEAF,
        precision: jeans::gravity::fmm::Precision::Double,
    },
    softening: 0.02,
    collisionless_softening: 0.02,
    adaptive_softening: false,
};

/// Every FMM interaction (M2L and P2P) and every SPH pair acts on both sides with opposite
/// signs, so total momentum stays at round-off (bound 1e-12, the issue's) while the ball
/// collapses for 100 steps; total energy K + U + W of the adiabatic gas drifts only by the
/// integrator and the force errors (~1e-4 relative forces): bound 2e-3 over 100 steps.
#[test]
fn self_gravitating_ball_conserves_momentum_and_energy() {
    let mut sim = Simulation::with_gravity(
        ball(0.1),
        Particles::default(),
        Boundary::Open,
        config(EquationOfState::Adiabatic { gamma: 5.0 / 3.0 }),
        TimestepParams::default(),
        0.0,
        GRAVITY,
    )
    .unwrap();
    let b0 = sim.budget();
    assert!(b0.potential < -0.3, "no potential energy: {}", b0.potential);
    for _ in 0..100 {
        sim.step(f64::INFINITY).unwrap();
    }
    let b1 = sim.budget();
    let dp = (0..3)
        .map(|k| (b1.momentum[k] - b0.momentum[k]).abs())
        .fold(0.0, f64::max)
        / b1.momentum_scale;
    let de = (b1.total_energy() - b0.total_energy()).abs() / b0.potential.abs();
    let dl = (0..3)
        .map(|k| (b1.angular_momentum[k] - b0.angular_momentum[k]).abs())
        .fold(0.0, f64::max)
        / b0.angular_momentum_scale;
    println!("t = {:.3}: dP/P {dp:.2e}, dE/|W| {de:.2e}, dL/L {dl:.2e} (FMM forces are not central: L is conserved only to the force accuracy); W {:.4} -> {:.4}", sim.time, b0.potential, b1.potential);
    assert!(dp < 1e-12, "momentum drifted by {dp}");
    assert!(de < 2e-3, "energy drifted by {de}");
    assert!(b1.potential < b0.potential, "the ball did not contract");
}

/// W = -3/5 G M^2 / R for a uniform sphere. A random sphere of N points deviates by its
/// Poisson noise, sigma = 1.5e-3 at N = 2e4 (see gravity/direct.rs), and the FMM's own
/// potential error is ~1e-4: 1% is over 6 sigma.
#[test]
fn uniform_sphere_potential_energy() {
    let n = 20_000;
    let (pos, mass) = uniform_sphere(n, 1.0, 1.0, 4);
    let (tree, order) = Tree::build(
        &pos,
        jeans::tree::DEFAULT_LEAF_SIZE,
        SplitRule::Midpoint,
        Boundary::Open,
    );
    let tpos: Vec<_> = order.iter().map(|&i| pos[i]).collect();
    let tmass: Vec<_> = order.iter().map(|&i| mass[i]).collect();
    let res = fmm_gravity(
        &tree,
        &tpos,
        &tmass,
        &vec![1e-3; n],
        &GravityParams::default(),
    )
    .unwrap();
    let w = 0.5 * (0..n).map(|i| tmass[i] * res.pot[i]).sum::<f64>();
    println!("W = {w:.5}, exact -0.6");
    assert!((w / -0.6 - 1.0).abs() < 0.01, "W = {w}");
}

#[test]
fn gravity_in_a_periodic_box_is_refused() {
    let (p, b) = jeans::ics::lattice::uniform_box(6, 1.0, 1.0, 0.0, 1, 1.3);
    let e = Simulation::with_gravity(
        p,
        Particles::default(),
        b,
        config(EquationOfState::Isothermal { sound_speed: 1.0 }),
        TimestepParams::default(),
        0.0,
        GRAVITY,
    )
    .unwrap_err();
    assert!(matches!(e, SimError::InvalidConfig(_)), "{e}");
    assert!(e.to_string().contains("periodic"), "{e}");
}

fn lagrangian_radii(p: &Particles) -> [f64; 3] {
    let mut r: Vec<f64> = p
        .pos
        .iter()
        .map(|x| (x[0] * x[0] + x[1] * x[1] + x[2] * x[2]).sqrt())
        .collect();
    r.sort_by(f64::total_cmp);
    [0.1, 0.5, 0.9].map(|q| r[((r.len() - 1) as f64 * q) as usize])
}

/// A Plummer sphere (G = M = a = 1, truncated at `r_max`) of `n` collisionless particles with
/// softening `eps`, the default FMM and the step 0.1 sqrt(eps/|a|).
fn collisionless_plummer(n: usize, r_max: f64, seed: u64, eps: f64) -> Simulation {
    let (pos, vel, mass) = jeans::ics::sphere::plummer(n, 1.0, 1.0, r_max, seed);
    let g = GravityConfig {
        params: GravityParams::default(),
        softening: eps,
        collisionless_softening: eps,
        adaptive_softening: false,
    };
    let ts = TimestepParams {
        acceleration: 0.1,
        ..TimestepParams::default()
    };
    Simulation::with_gravity(
        Particles::default(),
        Particles::from_state(pos, vel, mass),
        Boundary::Open,
        config(EquationOfState::Isothermal { sound_speed: 1.0 }),
        ts,
        0.0,
        g,
    )
    .unwrap()
}

/// A Plummer sphere of collisionless particles in virial equilibrium stays in equilibrium:
/// over 5 time units (about 2 crossing times of the half-mass radius, far below the
/// two-body relaxation time ~N/(8 ln N) t_cross = 30 t_cross at N = 2000) the 10%, 50% and
/// 90% Lagrangian radii change by less than their sampling noise allows (10%; measured a
/// few per cent), total energy is kept to 1e-3 of |E| with the step 0.1 sqrt(eps/|a|), and
/// momentum to round-off (1e-12).
#[test]
fn plummer_sphere_of_collisionless_particles_stays_in_equilibrium() {
    let mut sim = collisionless_plummer(2000, 20.0, 21, 0.05);
    let (b0, r0) = (sim.budget(), lagrangian_radii(&sim.collisionless));
    while sim.time < 5.0 {
        sim.step(5.0 - sim.time).unwrap();
    }
    let (b1, r1) = (sim.budget(), lagrangian_radii(&sim.collisionless));
    let de = (b1.total_energy() - b0.total_energy()).abs() / b0.total_energy().abs();
    let dp = (0..3)
        .map(|k| (b1.momentum[k] - b0.momentum[k]).abs())
        .fold(0.0, f64::max)
        / b1.momentum_scale;
    println!("{} steps: dE/E {de:.2e}, dP {dp:.2e}, virial 2K/|W| {:.3} -> {:.3}, Lagrangian radii {r0:.3?} -> {r1:.3?}", sim.step, 2.0 * b0.kinetic / b0.potential.abs(), 2.0 * b1.kinetic / b1.potential.abs());
    assert!(de < 1e-3, "energy drifted by {de}");
    assert!(dp < 1e-12, "momentum drifted by {dp}");
    for k in 0..3 {
        assert!(
            (r1[k] / r0[k] - 1.0).abs() < 0.1,
            "Lagrangian radius {k}: {} -> {}",
            r0[k],
            r1[k]
        );
    }
}

/// Adaptive softening (eps = 2h/3) with the Price & Monaghan (2007) correction conserves
/// energy as the Lagrangian it comes from says: the only energy error left is the
/// integrator's, which falls as dt^2 in the leapfrog. A collapsing adiabatic ball is run to
/// the same time with fixed steps dt and dt/2; the relative energy error must fall by at least
/// 3 (the dt^2 law gives 4; measured 3.5e-5 -> 9.2e-6). Without the correction term the
/// force is not the gradient of the potential and the error does not fall (measured with the
/// term switched off: -9.5e-4 -> -9.8e-4). The FMM
/// runs at p = 6, theta = 0.3 so that its force error (~1e-6) stays below the integrator's.
#[test]
fn adaptive_softening_conserves_energy_to_the_integrators_order() {
    let g = GravityConfig {
        params: GravityParams {
            order: 6,
            theta: 0.3,
            ..GRAVITY.params
        },
        adaptive_softening: true,
        ..GRAVITY
    };
    let run = |dt: f64| {
        let ts = TimestepParams {
            courant: 1e3,
            acceleration: 1e3,
            energy: 1e3,
            dt_max: dt,
            ..TimestepParams::default()
        };
        let mut sim = Simulation::with_gravity(
            ball(0.05),
            Particles::default(),
            Boundary::Open,
            config(EquationOfState::Adiabatic { gamma: 5.0 / 3.0 }),
            ts,
            0.0,
            g,
        )
        .unwrap();
        let b0 = sim.budget();
        while sim.time < 0.6 - 1e-12 {
            sim.step(0.6 - sim.time).unwrap();
        }
        let b1 = sim.budget();
        (
            (b1.total_energy() - b0.total_energy()) / b0.potential.abs(),
            b0.potential,
            b1.potential,
        )
    };
    let (e1, w0, w1) = run(0.02);
    let (e2, _, _) = run(0.01);
    println!(
        "adaptive softening: dE/|W| = {e1:.3e} (dt 0.02), {e2:.3e} (dt 0.01); W {w0:.4} -> {w1:.4}"
    );
    assert!(w1 < 1.1 * w0, "the ball did not collapse: W {w0} -> {w1}");
    assert!(
        e2.abs() * 3.0 < e1.abs(),
        "energy error {e1} -> {e2}: not dt^2"
    );
}

/// The long check, run by hand (`cargo test --release --test self_gravity --
/// --ignored`; ~10 min on 2 cores): a Plummer sphere of 1e5 collisionless particles for 10
/// crossing times (t = 25, crossing time ~2.5 at the half-mass radius in G = M = a = 1) with
/// the default FMM. Two-body relaxation (~N/(8 ln N) = 1000 crossing times) is negligible,
/// so the 10%, 50% and 90% Lagrangian radii must stay within 3% (their sampling noise at
/// N = 1e5 is < 1%) and the total energy within 1e-3.
#[test]
#[ignore]
fn plummer_1e5_ten_crossing_times() {
    let mut sim = collisionless_plummer(100_000, 50.0, 5, 0.01);
    let (b0, r0) = (sim.budget(), lagrangian_radii(&sim.collisionless));
    let t_end = 25.0;
    let mut worst_r: f64 = 0.0;
    while sim.time < t_end - 1e-12 {
        sim.step(t_end - sim.time).unwrap();
        if sim.step.is_multiple_of(100) {
            let r = lagrangian_radii(&sim.collisionless);
            worst_r = (0..3).fold(worst_r, |w, k| w.max((r[k] / r0[k] - 1.0).abs()));
            let de = (sim.budget().total_energy() - b0.total_energy()) / b0.total_energy().abs();
            println!(
                "t = {:.2}, step {}: radii {r:.4?}, dE/E {de:.2e}",
                sim.time, sim.step
            );
        }
    }
    let (b1, r1) = (sim.budget(), lagrangian_radii(&sim.collisionless));
    let de = (b1.total_energy() - b0.total_energy()).abs() / b0.total_energy().abs();
    for k in 0..3 {
        worst_r = worst_r.max((r1[k] / r0[k] - 1.0).abs());
    }
    println!("{} steps: dE/E {de:.2e}, Lagrangian radii {r0:.4?} -> {r1:.4?}, largest change on the way {worst_r:.3}", sim.step);
    assert!(de < 1e-3, "energy drifted by {de}");
    assert!(worst_r < 0.03, "a Lagrangian radius changed by {worst_r}");
}

/// An isothermal gas keeps u fixed, so compression work and viscous heating leave the gas:
/// `Simulation::radiated` books them, and `K + U + W + radiated` is conserved like the
/// adiabatic total (bound 2e-3 of |W| over 100 steps, as there), while `K + U + W` alone
/// changes by the radiated energy (measured: 7.7e-4 of |W| with it, -0.61 without, for a
/// ball at c_s = 0.3 collapsing to t = 1.16). A collapsing ball radiates: the booked energy
/// must be positive and far larger than the residual.
#[test]
fn isothermal_energy_budget_closes_with_the_radiated_energy() {
    let mut sim = Simulation::with_gravity(
        ball(0.0),
        Particles::default(),
        Boundary::Open,
        config(EquationOfState::Isothermal { sound_speed: 0.3 }),
        TimestepParams::default(),
        0.0,
        GRAVITY,
    )
    .unwrap();
    let b0 = sim.budget();
    for _ in 0..100 {
        sim.step(f64::INFINITY).unwrap();
    }
    let b1 = sim.budget();
    let w = b0.potential.abs();
    let de = (b1.total_energy() - b0.total_energy()) / w;
    let de_open = (b1.total_energy() - b1.radiated - b0.total_energy()) / w;
    println!(
        "isothermal: t = {:.3}, radiated {:.3e}; dE/|W| with it {de:.2e}, without {de_open:.2e}",
        sim.time, b1.radiated
    );
    assert!(
        b1.radiated > 0.0,
        "a collapsing isothermal ball must radiate"
    );
    assert!(de.abs() < 2e-3, "energy budget off by {de}");
    assert!(
        de_open.abs() > 5.0 * de.abs(),
        "the radiated energy was negligible"
    );
}

/// A gravity solve that refuses mid-run stops the step with an error naming the cause,
/// with one global step and with individual steps, instead of a step without gravity.
/// (The settings are checked at the start, so the failure is made by changing them after.)
#[test]
fn failing_gravity_solve_stops_the_run() {
    for bins in [0, 3] {
        let ts = TimestepParams {
            bins,
            ..TimestepParams::default()
        };
        let eos = EquationOfState::Isothermal { sound_speed: 0.3 };
        let mut sim = Simulation::with_gravity(
            ball(0.0),
            Particles::default(),
            Boundary::Open,
            config(eos),
            ts,
            0.0,
            GRAVITY,
        )
        .unwrap();
        sim.step(f64::INFINITY).unwrap();
        sim.gravity.as_mut().unwrap().params.tolerance = Some(f64::NAN);
        let e = sim.step(f64::INFINITY).unwrap_err();
        assert!(matches!(e, SimError::Gravity { .. }), "bins {bins}: {e}");
        let text = e.to_string();
        assert!(
            text.starts_with("gravity solve failed at t = ") && text.contains("tolerance = NaN"),
            "bins {bins}: {text}"
        );
    }
    // The same setting is refused before the first step.
    let mut g = GRAVITY;
    g.params.tolerance = Some(-1.0);
    let e = Simulation::with_gravity(
        ball(0.0),
        Particles::default(),
        Boundary::Open,
        config(EquationOfState::Isothermal { sound_speed: 0.3 }),
        TimestepParams::default(),
        0.0,
        g,
    )
    .unwrap_err();
    assert_eq!(
        e.to_string(),
        "gravity: tolerance = -1 must be finite and > 0"
    );
}
