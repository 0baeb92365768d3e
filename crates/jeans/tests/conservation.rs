//! Conservation laws of the symmetric SPH equations and bit-for-bit determinism.

use jeans::boundary::Boundary;
use jeans::hydro::EquationOfState;
use jeans::ics::lattice::{cubic_lattice, uniform_box};
use jeans::ics::random::SplitMix64;
use jeans::integrate::timestep::TimestepParams;
use jeans::kernel::KernelKind;
use jeans::sim::{Simulation, SphConfig};
use jeans::Particles;

fn config(eos: EquationOfState) -> SphConfig {
    SphConfig::with_kernel(KernelKind::WendlandC2, eos)
}

/// An isolated, rotating, randomly stirred ball of gas (lattice cut to a sphere).
fn stirred_ball(seed: u64) -> Particles {
    let mut rng = SplitMix64::new(seed);
    let pos: Vec<[f64; 3]> = cubic_lattice([20; 3], [-1.0; 3], [0.1; 3])
        .into_iter()
        .filter(|x| x[0] * x[0] + x[1] * x[1] + x[2] * x[2] < 1.0)
        .collect();
    let n = pos.len();
    let vel = pos
        .iter()
        .map(|x| {
            let g = rng.gaussian3();
            [
                -0.5 * x[1] + 0.2 * g[0],
                0.5 * x[0] + 0.2 * g[1],
                0.2 * g[2],
            ]
        })
        .collect();
    let mut p = Particles::from_state(pos, vel, vec![1e-3; n]);
    p.u = vec![1.0; n];
    p
}

/// Pair forces are equal, opposite and central and the leapfrog's kick and drift each
/// conserve linear and angular momentum exactly, so only round-off remains: ~1e-16 per
/// operation, accumulated over 100 steps of ~1e3 particles and ~100 neighbours gives
/// ~1e-14 relative, and the 1e-12 leaves margin while catching any asymmetric term
/// (a missing P_b term or one-sided viscosity gives ~1e-3).
#[test]
fn momentum_and_angular_momentum_conserved_isolated() {
    for eos in [
        EquationOfState::Isothermal { sound_speed: 0.5 },
        EquationOfState::Adiabatic { gamma: 5.0 / 3.0 },
    ] {
        let mut sim = Simulation::new(
            stirred_ball(3),
            Boundary::Open,
            config(eos),
            TimestepParams::default(),
            0.0,
        )
        .unwrap();
        let b0 = sim.budget();
        for _ in 0..100 {
            sim.step(f64::INFINITY).unwrap();
        }
        let b1 = sim.budget();
        for k in 0..3 {
            let dp = (b1.momentum[k] - b0.momentum[k]).abs() / b0.momentum_scale;
            let dl =
                (b1.angular_momentum[k] - b0.angular_momentum[k]).abs() / b0.angular_momentum_scale;
            println!("{eos:?} axis {k}: dP/P {dp:.2e} dL/L {dl:.2e}");
            assert!(dp < 1e-12, "momentum {k} drifted by {dp}");
            assert!(dl < 1e-12, "angular momentum {k} drifted by {dl}");
        }
    }
}

/// Total energy of an adiabatic gas with viscosity (kinetic -> heat) in a periodic box:
/// the symmetric forms conserve it exactly in continuous time, and the leapfrog's error at
/// Courant number 0.3 is ~1e-4 over 100 steps; 1e-3 is the bound.
#[test]
fn total_energy_conserved_adiabatic() {
    let (mut p, boundary) = uniform_box(12, 1.0, 1.0, 0.3, 5, 1.3);
    let mut rng = SplitMix64::new(9);
    for i in 0..p.len() {
        let g = rng.gaussian3();
        p.vel[i] = [0.5 * g[0], 0.5 * g[1], 0.5 * g[2]];
        p.u[i] = 1.5;
    }
    let mut sim = Simulation::new(
        p,
        boundary,
        config(EquationOfState::Adiabatic { gamma: 5.0 / 3.0 }),
        TimestepParams::default(),
        0.0,
    )
    .unwrap();
    let e0 = sim.budget().total_energy();
    let k0 = sim.budget().kinetic;
    for _ in 0..100 {
        sim.step(f64::INFINITY).unwrap();
    }
    let b = sim.budget();
    let de = (b.total_energy() - e0).abs() / e0;
    println!(
        "energy: dE/E = {de:.2e}, kinetic {k0:.4} -> {:.4} (dissipated into heat)",
        b.kinetic
    );
    assert!(de < 1e-3, "energy drifted by {de}");
    // The viscosity must have done something, or the test shows nothing.
    assert!(b.kinetic < 0.9 * k0);
}

fn run_box(threads: usize) -> Particles {
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(threads)
        .build()
        .unwrap();
    pool.install(|| {
        // 21^3 particles: more than twice the 4096 per task of the parallel per-particle
        // loops (leapfrog, permutation), so that 2 threads do split them.
        let (mut p, boundary) = uniform_box(21, 1.0, 1.0, 0.3, 2, 1.3);
        let mut rng = SplitMix64::new(4);
        for v in p.vel.iter_mut() {
            let g = rng.gaussian3();
            *v = [0.3 * g[0], 0.3 * g[1], 0.3 * g[2]];
        }
        p.u = vec![1.0; p.len()];
        let mut sim = Simulation::new(
            p,
            boundary,
            config(EquationOfState::Adiabatic { gamma: 1.4 }),
            TimestepParams::default(),
            0.0,
        )
        .unwrap();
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

/// Same input, same thread count: bit-identical state. And, since every parallel loop
/// writes each particle's result independently and all reductions are order-fixed, 1 and 2
/// threads agree bit for bit too.
#[test]
fn deterministic_and_thread_count_independent() {
    let a = run_box(2);
    let b = run_box(2);
    assert_eq!(a, b);
    let c = run_box(1);
    assert_eq!(a, c, "1 and 2 threads differ");
}
