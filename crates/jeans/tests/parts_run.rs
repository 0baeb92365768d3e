//! Simulations in the distributed form ([`Simulation::in_parts`]: each rank holds only its
//! domain, the tree is built in parts and the particles migrate every step) give the bits
//! of one process on any number of ranks: ranks as threads of this process, the same
//! collective calls as MPI. The rank's particles gathered on rank 0 are compared field by
//! field with one process's; the budgets (exact sums merged over the ranks) to the bit.
//! Equal bits mean that momentum is conserved to round-off on any number of ranks, as on one.

use jeans::boundary::Boundary;
use jeans::domain::{Communicator, ThreadRanks};
use jeans::gravity::fmm::GravityParams;
use jeans::hydro::EquationOfState;
use jeans::integrate::timestep::TimestepParams;
use jeans::kernel::KernelKind;
use jeans::sim::{GravityConfig, SimError, Simulation, SphConfig};
use jeans::Particles;
use std::sync::Arc;

mod common;
use common::{difference, evrard_ball};

fn gravity(softening: Option<f64>) -> GravityConfig {
    GravityConfig {
        params: GravityParams::default(),
        softening: softening.unwrap_or(0.0),
        collisionless_softening: 0.0,
        adaptive_softening: softening.is_none(),
    }
}

/// Evrard's collapse of an adiabatic gas sphere, fixed softening, one global step.
fn evrard() -> Simulation {
    evrard_with(0, Some(0.02))
}

/// Evrard's collapse at `bins` levels of individual steps (0: one global step), with the
/// fixed `softening` or adaptive softening.
fn evrard_with(bins: u32, softening: Option<f64>) -> Simulation {
    let config = SphConfig::with_kernel(
        KernelKind::WendlandC2,
        EquationOfState::Adiabatic { gamma: 5.0 / 3.0 },
    );
    let ts = TimestepParams {
        bins,
        ..TimestepParams::default()
    };
    let (gas, none) = (evrard_ball(14), Particles::default());
    let g = gravity(softening);
    Simulation::with_gravity(gas, none, Boundary::Open, config, ts, 0.0, g).unwrap()
}

/// The BB79 cloud (barotropic, rotating) with the Cullen & Dehnen switch and the adaptive
/// softening's correction term, one global step.
fn rotating_collapse() -> Simulation {
    rotating_collapse_with(0)
}

/// The same at `bins` levels of individual steps.
fn rotating_collapse_with(bins: u32) -> Simulation {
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
    let ts = TimestepParams {
        bins,
        ..TimestepParams::default()
    };
    let (gas, none) = (rc::cloud_on_tiles(10, 7), Particles::default());
    Simulation::with_gravity(gas, none, Boundary::Open, config, ts, 0.0, gravity(None)).unwrap()
}

/// Isothermal gas in a periodic box with a shear flow: no gravity, particles crossing the
/// box's faces.
fn periodic_shear() -> Simulation {
    let (p, b, config) = periodic_shear_state();
    Simulation::new(p, b, config, TimestepParams::default(), 0.0).unwrap()
}

fn periodic_shear_state() -> (Particles, Boundary, SphConfig) {
    let (mut p, b) = jeans::ics::lattice::uniform_box(12, 1.0, 1.0, 0.2, 5, 1.3);
    for (v, x) in p.vel.iter_mut().zip(&p.pos) {
        let s = (2.0 * std::f64::consts::PI * x[1]).sin();
        *v = [0.8 * s, 0.1, -0.3 * s];
    }
    let config = SphConfig::with_kernel(
        KernelKind::WendlandC2,
        EquationOfState::Isothermal { sound_speed: 1.0 },
    );
    (p, b, config)
}

/// What a rank ends with: its state gathered (rank 0: every particle), its budget.
struct RankEnd {
    whole: Simulation,
    budget: jeans::diagnostics::Budget,
    own: usize,
    bytes_sent: u64,
    cuts: u64,
}

/// `steps` steps of `make`'s simulation in the distributed form on `ranks` ranks.
fn on_ranks(make: &(dyn Fn() -> Simulation + Sync), ranks: usize, steps: usize) -> Vec<RankEnd> {
    started_on_ranks(&|comm| make().in_parts(comm).unwrap(), ranks, steps)
}

/// `steps` steps of the simulation `start` makes in the distributed form on the ranks of
/// its communicator, on `ranks` ranks.
fn started_on_ranks(
    start: &(dyn Fn(Arc<dyn Communicator>) -> Simulation + Sync),
    ranks: usize,
    steps: usize,
) -> Vec<RankEnd> {
    std::thread::scope(|s| {
        let runs: Vec<_> = ThreadRanks::new(ranks)
            .into_iter()
            .map(|comm| {
                s.spawn(move || {
                    let mut sim = start(Arc::new(comm));
                    for _ in 0..steps {
                        sim.step(f64::INFINITY).unwrap();
                    }
                    let budget = sim.budget();
                    let own = sim.particles.len();
                    let bytes_sent = sim.parts.as_ref().unwrap().stats.bytes_sent;
                    let cuts = sim.parts.as_ref().unwrap().cuts;
                    let whole = sim.gathered().unwrap();
                    RankEnd {
                        whole,
                        budget,
                        own,
                        bytes_sent,
                        cuts,
                    }
                })
            })
            .collect();
        runs.into_iter().map(|r| r.join().unwrap()).collect()
    })
}

fn same_bits(what: &str, make: &(dyn Fn() -> Simulation + Sync), steps: usize) {
    same_bits_started(what, make, &|comm| make().in_parts(comm).unwrap(), steps);
}

/// One process's `make` against `start`'s in the distributed form, after `steps` steps.
fn same_bits_started(
    what: &str,
    make: &(dyn Fn() -> Simulation + Sync),
    start: &(dyn Fn(Arc<dyn Communicator>) -> Simulation + Sync),
    steps: usize,
) {
    let mut alone = make();
    for _ in 0..steps {
        alone.step(f64::INFINITY).unwrap();
    }
    let budget = alone.budget();
    for ranks in 1..=4 {
        let ends = started_on_ranks(start, ranks, steps);
        let owned: usize = ends.iter().map(|e| e.own).sum();
        assert_eq!(
            owned,
            alone.particles.len(),
            "{what}: every particle on one rank"
        );
        for (r, end) in ends.iter().enumerate() {
            let at = format!("{what}: rank {r} of {ranks}");
            let sim = &end.whole;
            assert_eq!(sim.step, alone.step, "{at}: steps");
            assert_eq!(sim.time.to_bits(), alone.time.to_bits(), "{at}: time");
            assert_eq!(
                sim.radiated.to_bits(),
                alone.radiated.to_bits(),
                "{at}: radiated"
            );
            assert_eq!(sim.last_density, alone.last_density, "{at}: density report");
            // Every field to the bit (PartialEq of f64 would let -0 and 0 pass).
            let bits = |b: &jeans::diagnostics::Budget| format!("{b:?}");
            assert_eq!(bits(&end.budget), bits(&budget), "{at}: budget");
            if r == 0 {
                if let Some(d) = difference(&sim.particles, &alone.particles) {
                    panic!("{at}: {d}");
                }
            } else {
                assert!(sim.particles.is_empty(), "{at}: gathered on rank 0 only");
            }
            if ranks > 1 {
                assert!(end.own < alone.particles.len(), "{at}: holds a domain only");
                assert!(end.bytes_sent > 0, "{at}: nothing sent");
            }
        }
    }
}

#[test]
fn evrard_collapse_in_parts_has_the_bits_of_one_process() {
    same_bits("Evrard, global steps", &evrard, 6);
}

#[test]
fn rotating_collapse_in_parts_has_the_bits_of_one_process() {
    same_bits(
        "rotating collapse, switch, adaptive softening",
        &rotating_collapse,
        6,
    );
}

/// Individual time steps: each tick's active particles, the block state moving with them,
/// the cycle's length and the next tick agreed by all ranks; with the adaptive softening's
/// correction (its start-of-cycle pass on the essential tree) and the neighbour limiter.
#[test]
fn individual_steps_in_parts_have_the_bits_of_one_process() {
    same_bits(
        "Evrard, bins, adaptive softening",
        &|| evrard_with(6, None),
        24,
    );
    same_bits(
        "rotating collapse, bins, switch",
        &|| rotating_collapse_with(6),
        24,
    );
}

/// The domains cut again by the measured work at every build (any imbalance triggers it):
/// the particles move to their new ranks with their leapfrog or block state, and the run
/// keeps the bits of one process, the cuts being wherever the ranks' timers put them.
#[test]
fn domains_cut_by_work_keep_the_bits_of_one_process() {
    let eager = |sim: Simulation, comm| {
        let mut sim = sim.in_parts(comm).unwrap();
        sim.parts.as_mut().unwrap().rebalance = 1.0;
        sim
    };
    let global = |comm| eager(evrard(), comm);
    let bins = |comm| eager(evrard_with(6, None), comm);
    same_bits_started("Evrard, cut by work", &evrard, &global, 6);
    same_bits_started(
        "Evrard, bins, cut by work",
        &|| evrard_with(6, None),
        &bins,
        24,
    );
    let ends = started_on_ranks(&global, 3, 6);
    assert!(
        ends.iter().all(|e| e.cuts > 0),
        "the domains were cut by work"
    );
}

/// A simulation started in the distributed form (`with_gravity_on`, `new_on`: the first
/// forces computed in parts) is the one started on one process.
#[test]
fn a_simulation_started_in_parts_has_the_bits_of_one_process() {
    let start = |comm: Arc<dyn Communicator>| {
        let config = SphConfig::with_kernel(
            KernelKind::WendlandC2,
            EquationOfState::Adiabatic { gamma: 5.0 / 3.0 },
        );
        let ts = TimestepParams {
            bins: 6,
            ..TimestepParams::default()
        };
        let state = (evrard_ball(14), Particles::default(), Boundary::Open);
        Simulation::with_gravity_on(state, (config, ts, 0.0), gravity(None), Some(comm)).unwrap()
    };
    same_bits_started(
        "started in parts, bins",
        &|| evrard_with(6, None),
        &start,
        8,
    );
    let start = |comm: Arc<dyn Communicator>| {
        let (p, b, config) = periodic_shear_state();
        let ts = TimestepParams::default();
        Simulation::new_on(p, b, config, ts, 0.0, Some(comm)).unwrap()
    };
    same_bits_started("started in parts, periodic", &periodic_shear, &start, 3);
}

#[test]
fn periodic_box_in_parts_has_the_bits_of_one_process() {
    same_bits("periodic shear", &periodic_shear, 8);
}

/// A checkpoint is the gathered state: resumed on another number of ranks (or alone) it
/// continues to the bits of the uninterrupted run.
#[test]
fn a_gathered_state_resumes_on_another_number_of_ranks() {
    let steps = (3, 3);
    let mut alone = evrard();
    for _ in 0..steps.0 + steps.1 {
        alone.step(f64::INFINITY).unwrap();
    }
    let first = on_ranks(&evrard, 2, steps.0);
    let saved = &first[0].whole;
    let resumed = |s: &Simulation| {
        Simulation::from_saved_state(
            s.particles.clone(),
            Particles::default(),
            s.boundary,
            s.config,
            s.timestep,
            s.gravity,
            (s.time, s.step, s.radiated),
            s.timers,
            s.last_density,
        )
        .unwrap()
    };
    let ends = on_ranks(&|| resumed(saved), 3, steps.1);
    let d = difference(&ends[0].whole.particles, &alone.particles);
    assert!(d.is_none(), "resumed on 3 ranks: {}", d.unwrap());
}

/// What the distributed form does not run yet is refused with a message, not run wrong.
#[test]
fn the_distributed_form_refuses_what_it_lacks() {
    let comm = || -> Arc<dyn Communicator> { Arc::new(ThreadRanks::new(1).remove(0)) };
    let mut sim = evrard();
    let sinks = jeans::sinks::SinkParams::new(1e6, 0.01);
    sim.enable_sinks(jeans::sinks::Sinks::default(), sinks)
        .unwrap();
    let e = sim.in_parts(comm()).unwrap_err();
    assert!(
        matches!(&e, SimError::InvalidConfig(m) if m.contains("sinks")),
        "{e}"
    );
    // More ranks than particles: refused before any exchange, so one rank can be asked.
    let sim = evrard();
    let n = sim.particles.len();
    let rank0 = ThreadRanks::new(n + 1).remove(0);
    let e = sim.in_parts(Arc::new(rank0)).unwrap_err();
    assert!(e.to_string().contains("cannot be shared among"), "{e}");
}
