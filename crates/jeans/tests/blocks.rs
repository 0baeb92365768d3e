//! Individual time steps (power-of-two bins, `TimestepParams::bins > 0`) against what cannot
//! agree by accident: the exact Riemann solution of a shock tube, the conservation of energy
//! and momentum of a self-gravitating collapse, the global-step run of the same problem, and
//! bit-identical results for any thread count and across a checkpoint.

use jeans::boundary::Boundary;
use jeans::exact::riemann::{IdealRiemann, PrimitiveState};
use jeans::gravity::fmm::GravityParams;
use jeans::hydro::EquationOfState;
use jeans::ics::shock_tube::ShockTube;
use jeans::integrate::timestep::TimestepParams;
use jeans::kernel::KernelKind;
use jeans::sim::{GravityConfig, Simulation, SphConfig};
use jeans::Particles;

mod common;
use common::evrard_ball;

fn timesteps(bins: u32) -> TimestepParams {
    TimestepParams {
        bins,
        ..TimestepParams::default()
    }
}

fn gravity() -> GravityConfig {
    GravityConfig {
        params: GravityParams::default(),
        softening: 0.0,
        collisionless_softening: 0.0,
        adaptive_softening: true,
    }
}

fn collapse(bins: u32, layers: usize) -> Simulation {
    Simulation::with_gravity(
        evrard_ball(layers),
        Particles::default(),
        Boundary::Open,
        SphConfig::with_kernel(
            KernelKind::WendlandC2,
            EquationOfState::Adiabatic { gamma: 5.0 / 3.0 },
        ),
        timesteps(bins),
        0.0,
        gravity(),
    )
    .unwrap()
}

/// Runs to `t_end` and returns the largest relative total-energy error seen at the
/// synchronised states, with the ticks taken.
fn run_to(sim: &mut Simulation, t_end: f64) -> (f64, u64) {
    let e0 = sim.budget().total_energy();
    let mut worst: f64 = 0.0;
    let step0 = sim.step;
    while sim.time < t_end * (1.0 - 1e-12) {
        sim.step(t_end - sim.time).unwrap();
        if sim.synchronised() {
            let e = sim.budget().total_energy();
            worst = worst.max(((e - e0) / e0).abs());
        }
    }
    assert!(sim.synchronised(), "a run to t_end ends synchronised");
    (worst, sim.step - step0)
}

/// The Evrard collapse to t = 0.8 (past the bounce: the accretion shock is at r ~ 0.14)
/// with 10 levels of bins and with one global step, ~4,000 particles:
/// - total energy conserved to 1% with bins (measured 9.2e-4; the global step's 1.2e-4):
///   the individual steps break the symmetry of the pair forces only between a particle's
///   kick and its neighbours', and the error stays of the integrator's order;
/// - the bins do their work: fewer force evaluations than particles times ticks, by more
///   than 2x (measured 4.1x: 1.87e5 evaluations against 4,224 x 184 ticks; the global
///   step made 4,224 x 109 = 4.6e5);
/// - the radial profile of the two runs agrees: mass-weighted mean radius within 2%
///   and the central density (the 32 densest particles' mean) within 15% (measured 0.05%
///   and 0.1%): the bins change the time discretisation, not the solution.
#[test]
fn evrard_collapse_with_bins_conserves_energy_and_agrees_with_global_steps() {
    let t_end = 0.8;
    let mut blocks = collapse(10, 20);
    let mut global = collapse(0, 20);
    let n = blocks.particles.len();
    let (e_blocks, ticks) = run_to(&mut blocks, t_end);
    let (e_global, steps) = run_to(&mut global, t_end);
    let updates = blocks.particle_updates();
    let saving = (n as f64 * ticks as f64) / updates as f64;
    println!(
        "N = {n}: energy error bins {e_blocks:.2e}, global {e_global:.2e}; ticks {ticks}, global steps {steps}, updates {updates} ({saving:.1}x fewer than N x ticks)"
    );
    assert!(e_blocks < 1e-2, "energy error with bins {e_blocks:e}");
    assert!(saving > 2.0, "bins saved only {saving}x");
    let mean_r = |s: &Simulation| {
        let p = &s.particles;
        (0..p.len())
            .map(|i| {
                let x = p.pos[i];
                p.mass[i] * (x[0] * x[0] + x[1] * x[1] + x[2] * x[2]).sqrt()
            })
            .sum::<f64>()
    };
    let rho_c = |s: &Simulation| {
        let mut r = s.particles.rho.clone();
        r.sort_by(|a, b| b.total_cmp(a));
        r[..32].iter().sum::<f64>() / 32.0
    };
    let (rb, rg) = (mean_r(&blocks), mean_r(&global));
    let (cb, cg) = (rho_c(&blocks), rho_c(&global));
    println!("mean radius bins {rb:.4} global {rg:.4}; central density {cb:.1} {cg:.1}");
    assert!((rb / rg - 1.0).abs() < 0.02, "mean radius {rb} vs {rg}");
    assert!((cb / cg - 1.0).abs() < 0.15, "central density {cb} vs {cg}");
}

/// Sod's tube (gamma = 1.4) with bins against the exact solution at t = 0.2, a test of the
/// bins where a shock runs into gas on coarser steps (the neighbour limiter's case): L1
/// errors of density and pressure within 10% of the global-step run's (which the
/// shock-tube tests bound against the exact solution), measured within 1% (0.0183 and
/// 0.0201 against 0.0183 and 0.0202), with 4.7e5 force evaluations against the global
/// step's 4.9e5 (the tube's steps spread little).
#[test]
fn sod_tube_with_bins_matches_the_global_step_run() {
    let t_end = 0.2;
    let run = |bins: u32| {
        let (p, boundary) = ShockTube::sod(24).build();
        let config = SphConfig::with_kernel(
            KernelKind::WendlandC2,
            EquationOfState::Adiabatic { gamma: 1.4 },
        );
        let mut sim = Simulation::new(p, boundary, config, timesteps(bins), 0.0).unwrap();
        while sim.time < t_end * (1.0 - 1e-12) {
            sim.step(t_end - sim.time).unwrap();
        }
        assert!(sim.synchronised());
        sim
    };
    let exact = IdealRiemann::new(
        PrimitiveState::new(1.0, 0.0, 1.0),
        PrimitiveState::new(0.125, 0.0, 0.1),
        1.4,
    )
    .unwrap();
    let l1 = |s: &Simulation| {
        let p = &s.particles;
        let sel: Vec<usize> = (0..p.len())
            .filter(|&i| (0.5..=1.5).contains(&p.pos[i][0]))
            .collect();
        let x: Vec<f64> = sel.iter().map(|&i| p.pos[i][0]).collect();
        let rho: Vec<f64> = sel.iter().map(|&i| p.rho[i]).collect();
        let pr: Vec<f64> = sel.iter().map(|&i| p.pressure[i]).collect();
        let at = |x: f64| exact.sample_at(x, t_end, 1.0);
        [
            jeans::exact::l1_error(&x, &rho, |x| at(x).rho),
            jeans::exact::l1_error(&x, &pr, |x| at(x).p),
        ]
    };
    let (b, g) = (run(8), run(0));
    let (eb, eg) = (l1(&b), l1(&g));
    println!(
        "Sod L1 rho, P: bins {:.4} {:.4}, global {:.4} {:.4}; ticks {} vs steps {}, updates {} (N = {})",
        eb[0],
        eb[1],
        eg[0],
        eg[1],
        b.step,
        g.step,
        b.particle_updates(),
        b.particles.len()
    );
    for k in 0..2 {
        assert!(
            eb[k] < 1.1 * eg[k],
            "L1 {k}: bins {} global {}",
            eb[k],
            eg[k]
        );
    }
}

/// The same run on 1 and 2 threads, and one continued from its saved state at a cycle's
/// end, give the same bits.
#[test]
fn bins_are_reproducible_across_threads_and_checkpoints() {
    let t_mid = 0.3;
    let t_end = 0.4;
    let run = |threads: usize| {
        rayon::ThreadPoolBuilder::new()
            .num_threads(threads)
            .build()
            .unwrap()
            .install(|| {
                let mut sim = collapse(8, 12);
                run_to(&mut sim, t_mid);
                let saved = sim.clone();
                run_to(&mut sim, t_end);
                (saved, sim)
            })
    };
    let (saved, one) = run(1);
    let (_, two) = run(2);
    assert_eq!(one.particles, two.particles, "1 and 2 threads differ");
    let mut resumed = Simulation::from_saved_state(
        saved.particles.clone(),
        Particles::default(),
        saved.boundary,
        saved.config,
        saved.timestep,
        saved.gravity,
        (saved.time, saved.step, saved.radiated),
        saved.timers,
        saved.last_density,
    )
    .unwrap();
    run_to(&mut resumed, t_end);
    assert_eq!(resumed.particles, one.particles, "resumed run differs");
    assert_eq!(resumed.step, one.step);
}
