//! The force stage shared among ranks ([`jeans::domain`]) gives every rank the bits one
//! process computes: ranks as threads of this process (the same collective calls as MPI),
//! on a self-gravitating collapse with one global step and with individual steps, and on
//! the barotropic rotating collapse with the viscosity switch. Equal bits also mean that
//! momentum is conserved to round-off on any number of ranks, as on one.

use jeans::boundary::Boundary;
use jeans::domain::{Domains, ThreadRanks};
use jeans::gravity::fmm::GravityParams;
use jeans::hydro::EquationOfState;
use jeans::integrate::timestep::TimestepParams;
use jeans::kernel::KernelKind;
use jeans::sim::{GravityConfig, Simulation, SphConfig};
use jeans::Particles;
use std::sync::Arc;

mod common;
use common::{difference, evrard_ball};

/// Self-gravity of the gas on `config`'s method at `bins` levels of individual steps (0:
/// one global step), adaptive softening or the fixed `softening`.
fn self_gravitating(
    p: Particles,
    config: SphConfig,
    bins: u32,
    softening: Option<f64>,
) -> Simulation {
    Simulation::with_gravity(
        p,
        Particles::default(),
        Boundary::Open,
        config,
        TimestepParams {
            bins,
            ..TimestepParams::default()
        },
        0.0,
        GravityConfig {
            params: GravityParams::default(),
            softening: softening.unwrap_or(0.0),
            collisionless_softening: 0.0,
            adaptive_softening: softening.is_none(),
        },
    )
    .unwrap()
}

fn evrard(bins: u32, adaptive_softening: bool) -> Simulation {
    let config = SphConfig::with_kernel(
        KernelKind::WendlandC2,
        EquationOfState::Adiabatic { gamma: 5.0 / 3.0 },
    );
    let softening = (!adaptive_softening).then_some(0.02);
    self_gravitating(evrard_ball(14), config, bins, softening)
}

/// The BB79 cloud (barotropic, rotating, m = 2 perturbation) with the Cullen & Dehnen
/// switch and individual steps.
fn rotating_collapse() -> Simulation {
    use jeans::problems::rotating_collapse as rc;
    let mut config = SphConfig::with_kernel(
        KernelKind::WendlandC2,
        EquationOfState::Barotropic {
            sound_speed: rc::sound_speed(),
            rho_crit: rc::rho_crit(),
        },
    );
    if let Some(v) = config.viscosity.as_mut() {
        v.switch = Some(Default::default());
    }
    self_gravitating(rc::cloud_on_tiles(10, 7), config, 6, None)
}

/// `steps` steps of the simulation `make` gives, on `ranks` ranks: each rank's final state.
fn on_ranks(make: &(dyn Fn() -> Simulation + Sync), ranks: usize, steps: usize) -> Vec<Simulation> {
    std::thread::scope(|s| {
        let runs: Vec<_> = ThreadRanks::new(ranks)
            .into_iter()
            .map(|comm| {
                s.spawn(move || {
                    let mut sim = make();
                    sim.domains = Some(Domains::new(Arc::new(comm)));
                    for _ in 0..steps {
                        sim.step(f64::INFINITY).unwrap();
                    }
                    sim
                })
            })
            .collect();
        runs.into_iter().map(|r| r.join().unwrap()).collect()
    })
}

fn same_bits(what: &str, make: &(dyn Fn() -> Simulation + Sync), steps: usize) {
    let mut alone = make();
    for _ in 0..steps {
        alone.step(f64::INFINITY).unwrap();
    }
    same_bits_as(what, make, &alone, &[2, 3, 4]);
}

/// Each rank's state after the steps `alone` took, on each count of `ranks`, against it.
fn same_bits_as(
    what: &str,
    make: &(dyn Fn() -> Simulation + Sync),
    alone: &Simulation,
    ranks: &[usize],
) {
    let steps = alone.step as usize;
    for &ranks in ranks {
        for (r, sim) in on_ranks(make, ranks, steps).iter().enumerate() {
            let at = format!("{what}: rank {r} of {ranks}");
            assert_eq!(sim.step, alone.step, "{at}: steps");
            assert_eq!(sim.time.to_bits(), alone.time.to_bits(), "{at}: time");
            if let Some(d) = difference(&sim.particles, &alone.particles) {
                panic!("{at}: {d}");
            }
            assert_eq!(sim.last_density, alone.last_density, "{at}: density report");
            assert_eq!(sim.sinks, alone.sinks, "{at}: sinks");
            let d = sim.domains.as_ref().unwrap();
            assert!(d.stats.bytes_sent > 0, "{at}: nothing sent");
        }
    }
}

#[test]
fn a_global_step_collapse_has_the_same_bits_on_any_number_of_ranks() {
    same_bits("global steps", &|| evrard(0, false), 8);
}

#[test]
fn individual_steps_have_the_same_bits_on_any_number_of_ranks() {
    same_bits("bins, adaptive softening", &|| evrard(6, true), 24);
}

#[test]
fn the_rotating_collapse_has_the_same_bits_on_any_number_of_ranks() {
    same_bits("rotating collapse", &rotating_collapse, 24);
}

/// Isothermal gas in slow rotation collapsing onto a sink (individual steps, adaptive
/// softening): creation and accretion, done by every rank alike, and the sinks' gravity
/// after the exchange.
fn collapse_onto_a_sink() -> Simulation {
    use jeans::sinks::{SinkParams, Sinks};
    let c_s = (0.05f64 * 0.6 / 1.5).sqrt();
    let mut p = jeans::ics::sphere::uniform_gas_sphere(2000, 1.5 * c_s * c_s, 3);
    for (v, x) in p.vel.iter_mut().zip(&p.pos) {
        *v = [-0.3 * x[1], 0.3 * x[0], 0.0];
    }
    let config = SphConfig::with_kernel(
        KernelKind::WendlandC2,
        EquationOfState::Isothermal { sound_speed: c_s },
    );
    let mut sim = self_gravitating(p, config, 6, None);
    let rho0 = 3.0 / (4.0 * std::f64::consts::PI);
    let params = SinkParams {
        softening: 0.01,
        sink_sink_softening: 0.01,
        ..SinkParams::new(1000.0 * rho0, 0.05)
    };
    sim.enable_sinks(Sinks::default(), params).unwrap();
    sim
}

#[test]
fn sinks_have_the_same_bits_on_any_number_of_ranks() {
    let mut alone = collapse_onto_a_sink();
    // Until a sink has formed and accreted for a while.
    let mut after = None;
    while after.is_none_or(|s| alone.step < s + 40) {
        alone.step(f64::INFINITY).unwrap();
        if after.is_none() && !alone.sinks.is_empty() {
            after = Some(alone.step);
        }
        assert!(alone.time < 2.0, "no sink formed");
    }
    assert!(
        alone.particles.len() < 1990,
        "the sink took only a few particles"
    );
    same_bits_as("sinks", &collapse_onto_a_sink, &alone, &[2, 3]);
}

/// Hydrodynamics alone in a periodic box (no potential exchanged), with random velocities.
fn periodic_box() -> Simulation {
    let (mut p, boundary) = jeans::ics::lattice::uniform_box(10, 1.0, 1.0, 0.1, 7, 1.3);
    let mut rng = jeans::ics::random::SplitMix64::new(8);
    for v in p.vel.iter_mut() {
        let g = rng.gaussian3();
        *v = [0.3 * g[0], 0.3 * g[1], 0.3 * g[2]];
    }
    let config = SphConfig::with_kernel(
        KernelKind::WendlandC2,
        EquationOfState::Isothermal { sound_speed: 1.0 },
    );
    Simulation::new(p, boundary, config, TimestepParams::default(), 0.0).unwrap()
}

#[test]
fn a_periodic_box_without_gravity_has_the_same_bits_on_any_number_of_ranks() {
    same_bits("periodic box", &periodic_box, 10);
}
