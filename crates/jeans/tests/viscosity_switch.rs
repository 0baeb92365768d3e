//! The time-dependent viscosity switch (Cullen & Dehnen 2010, as PHANTOM: Price et al.
//! 2018 §2.2.9) against the constant alpha with Balsara: the Sod tube no worse, a subsonic
//! periodic box damped clearly less, alpha high at a shock and low in shear, and the same
//! bits on 1 and 2 threads, with one global step and with individual time steps.

use jeans::exact::l1_error;
use jeans::exact::riemann::{IdealRiemann, PrimitiveState};
use jeans::hydro::viscosity::CullenDehnen;
use jeans::hydro::EquationOfState;
use jeans::ics::lattice::uniform_box;
use jeans::ics::random::SplitMix64;
use jeans::ics::shock_tube::ShockTube;
use jeans::integrate::timestep::TimestepParams;
use jeans::kernel::KernelKind;
use jeans::sim::{Simulation, SphConfig};
use jeans::Particles;

fn config(eos: EquationOfState, switch: bool) -> SphConfig {
    let mut c = SphConfig::with_kernel(KernelKind::WendlandC2, eos);
    if switch {
        c.viscosity.as_mut().unwrap().switch = Some(CullenDehnen::default());
    }
    c
}

fn run_to(mut sim: Simulation, t_end: f64) -> Simulation {
    while sim.time < t_end {
        sim.step(t_end - sim.time).unwrap();
    }
    sim
}

/// Sod at t = 0.2, 32 glass layers per unit length (9216 particles): L1 errors (density,
/// velocity, pressure) over 0.5 <= x <= 1.5 as tests/shock_tube.rs measures them, and the
/// particles' alpha.
fn sod(switch: bool) -> ([f64; 3], Particles) {
    let (p, boundary) = ShockTube::sod(32).build();
    let eos = EquationOfState::Adiabatic { gamma: 1.4 };
    let sim = Simulation::new(p, boundary, config(eos, switch), Default::default(), 0.0);
    let p = run_to(sim.unwrap(), 0.2).particles;
    let left = PrimitiveState {
        rho: 1.0,
        u: 0.0,
        p: 1.0,
    };
    let right = PrimitiveState {
        rho: 0.125,
        u: 0.0,
        p: 0.1,
    };
    let exact = IdealRiemann::new(left, right, 1.4).unwrap();
    let sel: Vec<usize> = (0..p.len())
        .filter(|&i| (0.5..=1.5).contains(&p.pos[i][0]))
        .collect();
    let x: Vec<f64> = sel.iter().map(|&i| p.pos[i][0]).collect();
    let col = |f: &dyn Fn(usize) -> f64| sel.iter().map(|&i| f(i)).collect::<Vec<f64>>();
    let at = |x: f64| exact.sample((x - 1.0) / 0.2);
    let e = [
        l1_error(&x, &col(&|i| p.rho[i]), |x| at(x).rho),
        l1_error(&x, &col(&|i| p.vel[i][0]), |x| at(x).u),
        l1_error(&x, &col(&|i| p.pressure[i]), |x| at(x).p),
    ];
    (e, p)
}

/// The switch's Sod errors are within 5% of the constant alpha's (measured: see
/// docs/viscosity.md); alpha is high at the shock (x = 1 + 1.75 t = 1.35) and near 0 in
/// the dense gas that neither rarefaction has reached yet (0.24 < x < 0.76: the tube is
/// periodic, with a second interface at x = 0).
#[test]
fn sod_no_worse_with_the_switch() {
    let (constant, _) = sod(false);
    let (switched, p) = sod(true);
    println!("Sod L1 (rho, v, P): constant {constant:.4?}, cullen_dehnen {switched:.4?}");
    for k in 0..3 {
        assert!(
            switched[k] <= 1.05 * constant[k],
            "error {k}: {} with the switch against {}",
            switched[k],
            constant[k]
        );
    }
    let max_in = |lo: f64, hi: f64| {
        (0..p.len())
            .filter(|&i| (lo..hi).contains(&p.pos[i][0]))
            .map(|i| p.alpha[i])
            .fold(0.0, f64::max)
    };
    let (at_shock, still) = (max_in(1.3, 1.4), max_in(0.35, 0.65));
    println!("alpha: max {at_shock:.3} at the shock, {still:.2e} in the undisturbed gas");
    assert!(at_shock > 0.3 && still < 0.02, "{at_shock} {still}");
}

/// Kinetic energy left at t = 0.5 of a subsonic periodic box (16^3, jittered lattice,
/// Gaussian velocities of 0.1 per component, isothermal c = 1), as examples/uniform_box.
fn box_kinetic(switch: bool) -> f64 {
    let (mut p, boundary) = uniform_box(16, 1.0, 1.0, 0.1, 1, 1.3);
    let mut rng = SplitMix64::new(2);
    for v in p.vel.iter_mut() {
        let g = rng.gaussian3();
        *v = [0.1 * g[0], 0.1 * g[1], 0.1 * g[2]];
    }
    let eos = EquationOfState::Isothermal { sound_speed: 1.0 };
    let sim = Simulation::new(p, boundary, config(eos, switch), Default::default(), 0.0);
    let sim = sim.unwrap();
    let k0 = sim.budget().kinetic;
    run_to(sim, 0.5).budget().kinetic / k0
}

/// The switch must damp the box clearly less: at least twice the kinetic energy left.
#[test]
fn subsonic_box_is_damped_less() {
    let (constant, switched) = (box_kinetic(false), box_kinetic(true));
    println!("kinetic energy left at t = 0.5: constant {constant:.4}, cullen_dehnen {switched:.4}");
    assert!(
        constant < 0.9,
        "the constant alpha damped nothing: {constant}"
    );
    assert!(switched > 2.0 * constant, "{switched} against {constant}");
}

/// A periodic shear flow `v_x = 0.1 sin(2 pi y)` on a cubic lattice, alpha set to 0 after
/// the first force pass: the SPH div v is small against |curl v| (the limiter xi) and
/// barely changes, so alpha stays near 0.
#[test]
fn shear_flow_keeps_alpha_near_zero() {
    let (mut p, boundary) = uniform_box(16, 1.0, 1.0, 0.0, 1, 1.3);
    for i in 0..p.len() {
        p.vel[i] = [
            0.1 * (2.0 * std::f64::consts::PI * p.pos[i][1]).sin(),
            0.0,
            0.0,
        ];
    }
    let eos = EquationOfState::Isothermal { sound_speed: 1.0 };
    let cfg = config(eos, true);
    let mut sim = Simulation::new(p, boundary, cfg, Default::default(), 0.0).unwrap();
    sim.particles.alpha.iter_mut().for_each(|a| *a = 0.0);
    let sim = run_to(sim, 0.3);
    let max = sim.particles.alpha.iter().cloned().fold(0.0, f64::max);
    println!("shear: max alpha {max:.2e} after {} steps", sim.step);
    assert!(max < 1e-3, "{max}");
}

/// A stirred adiabatic box with the switch, 20 steps: 1 and 2 threads give the same bits,
/// with one global step and with 4 levels of individual time steps.
fn stirred(threads: usize, bins: u32) -> Particles {
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(threads)
        .build()
        .unwrap();
    pool.install(|| {
        // 21^3: more than the 4096 particles per task of the per-particle loops.
        let (mut p, boundary) = uniform_box(21, 1.0, 1.0, 0.3, 2, 1.3);
        let mut rng = SplitMix64::new(4);
        for v in p.vel.iter_mut() {
            let g = rng.gaussian3();
            *v = [0.3 * g[0], 0.3 * g[1], 0.3 * g[2]];
        }
        p.u = vec![1.0; p.len()];
        let ts = TimestepParams {
            bins,
            ..Default::default()
        };
        let eos = EquationOfState::Adiabatic { gamma: 1.4 };
        let mut sim = Simulation::new(p, boundary, config(eos, true), ts, 0.0).unwrap();
        for _ in 0..20 {
            sim.step(f64::INFINITY).unwrap();
        }
        let mut p = sim.particles;
        let mut order: Vec<usize> = (0..p.len()).collect();
        order.sort_by_key(|&i| p.id[i]);
        p.permute(&order);
        p
    })
}

#[test]
fn switch_is_thread_count_independent() {
    for bins in [0, 4] {
        let (a, b) = (stirred(2, bins), stirred(1, bins));
        // The switch did act: alpha rose from 0 where the stirred gas converges.
        let hi = a.alpha.iter().cloned().fold(0.0, f64::max);
        assert!(hi > 0.1, "bins {bins}: alpha never rose ({hi})");
        assert!(a == b, "bins {bins}: 1 and 2 threads differ");
    }
}
