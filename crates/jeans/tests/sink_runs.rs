//! Sink particles in a running [`Simulation`]: a binary of two sinks on an eccentric Kepler
//! orbit against the closed form, and a cold gas sphere collapsing onto sinks, whose mass,
//! momentum, angular momentum (orbits and spins) and energy (with what the sinks took in)
//! are conserved, bit-identically on 1 and 2 threads.

use jeans::boundary::Boundary;
use jeans::gravity::fmm::GravityParams;
use jeans::hydro::EquationOfState;
use jeans::integrate::timestep::TimestepParams;
use jeans::kernel::KernelKind;
use jeans::sim::{GravityConfig, Simulation, SphConfig};
use jeans::sinks::{Sink, SinkParams, Sinks};
use jeans::Particles;

fn gravity() -> GravityConfig {
    GravityConfig {
        params: GravityParams::default(),
        softening: 0.0,
        collisionless_softening: 0.0,
        adaptive_softening: true,
    }
}

fn config(c_s: f64) -> SphConfig {
    SphConfig::with_kernel(
        KernelKind::WendlandC2,
        EquationOfState::Isothermal { sound_speed: c_s },
    )
}

/// Isolated self-gravitating isothermal gas (`c_s`) on the default method with `timestep`.
fn isolated(p: Particles, c_s: f64, timestep: TimestepParams) -> Simulation {
    Simulation::with_gravity(
        p,
        Particles::default(),
        Boundary::Open,
        config(c_s),
        timestep,
        0.0,
        gravity(),
    )
    .unwrap()
}

fn on_threads<T: Send>(k: usize, f: impl FnOnce() -> T + Send) -> T {
    rayon::ThreadPoolBuilder::new()
        .num_threads(k)
        .build()
        .unwrap()
        .install(f)
}

fn sink(id: u64, pos: [f64; 3], vel: [f64; 3], mass: f64) -> Sink {
    Sink {
        id,
        pos,
        vel,
        mass,
        r_acc: 0.01,
        spin: [0.0; 3],
        accreted_mass: 0.0,
        formation_time: 0.0,
        acc: [0.0; 3],
        pot: 0.0,
    }
}

/// Two sinks of mass 1/2 (G = 1) on an e = 0.5 orbit of semi-major axis 1, started at
/// apocentre, no gas, one global step (the sinks' encounter criterion at the step's
/// predicted middle, C_enc = 0.05, ~130 steps per orbit), for 100 periods of 2 pi.
/// Measured: the mean period from the pericentre passages 3.7e-4 off the closed form,
/// energy error 1.08e-3 after one period and no larger after 100 (bounded: the step is
/// nearly time-symmetric; chosen at the step's start it drifted to 6.1e-3), angular
/// momentum 3e-16. Bounds: the period 1e-3 (a wrong mass or G gives percents), energy 2e-3
/// (a drift of the start-of-step kind fails it), L 1e-12 (central pair forces).
#[test]
fn eccentric_binary_keeps_its_orbit() {
    let (a, e, m) = (1.0f64, 0.5f64, 0.5f64);
    let r_apo = a * (1.0 + e);
    let v_rel = ((2.0 * m) * (1.0 - e) / (a * (1.0 + e))).sqrt();
    let mut sinks = Sinks::default();
    sinks.push(sink(1, [0.5 * r_apo, 0.0, 0.0], [0.0, 0.5 * v_rel, 0.0], m));
    sinks.push(sink(
        2,
        [-0.5 * r_apo, 0.0, 0.0],
        [0.0, -0.5 * v_rel, 0.0],
        m,
    ));
    let ts = TimestepParams {
        dt_max: 1.0,
        ..TimestepParams::default()
    };
    let mut sim = isolated(Particles::default(), 1.0, ts);
    sim.enable_sinks(sinks, SinkParams::new(1e10, 0.01))
        .unwrap();
    let b0 = sim.budget();
    let period = 2.0 * std::f64::consts::PI * (a.powi(3) / (2.0 * m)).sqrt();
    let t_end = 100.0 * period;
    let sep = |s: &Simulation| {
        let d = [
            s.sinks.pos[0][0] - s.sinks.pos[1][0],
            s.sinks.pos[0][1] - s.sinks.pos[1][1],
            s.sinks.pos[0][2] - s.sinks.pos[1][2],
        ];
        (d[0] * d[0] + d[1] * d[1] + d[2] * d[2]).sqrt()
    };
    // Pericentre passages: the separation's local minima, timed by a parabola through
    // the three steps around each.
    let mut hist: Vec<(f64, f64)> = vec![(0.0, sep(&sim))];
    let mut passages = Vec::new();
    let (mut de_first, mut de_worst) = (f64::NAN, 0.0f64);
    while sim.time < t_end * (1.0 - 1e-12) {
        sim.step(t_end - sim.time).unwrap();
        hist.push((sim.time, sep(&sim)));
        let k = hist.len();
        if k >= 3 && hist[k - 2].1 < hist[k - 3].1 && hist[k - 2].1 <= hist[k - 1].1 {
            let ((t0, r0), (t1, r1), (t2, r2)) = (hist[k - 3], hist[k - 2], hist[k - 1]);
            // Vertex of the parabola through the three points.
            let num = (t1 - t0).powi(2) * (r1 - r2) - (t1 - t2).powi(2) * (r1 - r0);
            let den = (t1 - t0) * (r1 - r2) - (t1 - t2) * (r1 - r0);
            passages.push(t1 - 0.5 * num / den);
        }
        let de = ((sim.budget().total_energy() - b0.total_energy()) / b0.total_energy()).abs();
        de_worst = de_worst.max(de);
        if de_first.is_nan() && sim.time >= period {
            de_first = de_worst;
        }
    }
    let b1 = sim.budget();
    let n = passages.len();
    assert_eq!(n, 100, "pericentre passages: {passages:?}");
    let measured = (passages[n - 1] - passages[0]) / (n - 1) as f64;
    let dp = (measured / period - 1.0).abs();
    let dl = (b1.angular_momentum[2] - b0.angular_momentum[2]).abs() / b0.angular_momentum[2];
    println!(
        "binary: {} steps, period {measured:.6} against {period:.6} ({dp:.2e}), energy error {de_first:.2e} after one period, {de_worst:.2e} at worst, L_z {dl:.2e}",
        sim.step
    );
    assert!(dp < 1e-3, "period {measured} against {period}");
    assert!(de_worst < 2e-3, "energy error {de_worst}");
    assert!(dl < 1e-12, "angular momentum error {dl}");
}

/// A uniform isothermal sphere, M = R = G = 1, ~2000 particles on a glass, E_th/|W| = 0.05,
/// in slow solid-body rotation (omega = 0.3, E_rot/|W| = 0.03), collapsing for 1.15
/// free-fall times with sinks (rho_create = 1000 rho_0, r_acc = 0.05, sink softening 0.01):
/// a sink forms at the centre and takes most of the gas.
fn collapsing_sphere() -> (jeans::diagnostics::Budget, Simulation) {
    collapsing_sphere_with_bins(0)
}

/// [`collapsing_sphere`] with `bins` levels of individual time steps (0: one global step).
fn collapsing_sphere_with_bins(bins: u32) -> (jeans::diagnostics::Budget, Simulation) {
    let c_s = (0.05f64 * 0.6 / 1.5).sqrt();
    let mut p = jeans::ics::sphere::uniform_gas_sphere(2000, 1.5 * c_s * c_s, 3);
    for (v, x) in p.vel.iter_mut().zip(&p.pos) {
        *v = [-0.3 * x[1], 0.3 * x[0], 0.0];
    }
    let ts = TimestepParams {
        bins,
        ..TimestepParams::default()
    };
    let mut sim = isolated(p, c_s, ts);
    let rho0 = 3.0 / (4.0 * std::f64::consts::PI);
    let params = SinkParams {
        softening: 0.01,
        sink_sink_softening: 0.01,
        ..SinkParams::new(1000.0 * rho0, 0.05)
    };
    sim.enable_sinks(Sinks::default(), params).unwrap();
    let b0 = sim.budget();
    let t_end = 1.15 * jeans::exact::spherical::unit_sphere_free_fall_time();
    while sim.time < t_end * (1.0 - 1e-12) {
        sim.step(t_end - sim.time).unwrap();
    }
    (b0, sim)
}

/// The collapse with `bins` on 1 and 2 threads, checked bit-identical: the start's budget,
/// the run, and its relative changes of mass, momentum (of sum m|v|), angular momentum (of
/// L_z(0)) and energy (of |W(0)|).
fn on_one_and_two_threads(bins: u32) -> (jeans::diagnostics::Budget, Simulation, [f64; 4]) {
    let (b0, one) = on_threads(1, || collapsing_sphere_with_bins(bins));
    let (_, two) = on_threads(2, || collapsing_sphere_with_bins(bins));
    assert_eq!(one.sinks, two.sinks, "sinks differ between 1 and 2 threads");
    assert_eq!(
        one.particles, two.particles,
        "gas differs between 1 and 2 threads"
    );
    let b = one.budget();
    let dm = (b.mass - b0.mass).abs() / b0.mass;
    let dp = (0..3)
        .map(|k| (b.momentum[k] - b0.momentum[k]).abs())
        .fold(0.0, f64::max)
        / b.momentum_scale;
    let dl = (0..3)
        .map(|k| (b.angular_momentum[k] - b0.angular_momentum[k]).abs())
        .fold(0.0, f64::max)
        / b0.angular_momentum[2];
    let de = (b.total_energy() - b0.total_energy()).abs() / b0.potential.abs();
    (b0, one, [dm, dp, dl, de])
}

/// Measured (one sink of 0.78 forms at t = 1.10 and takes 1562 of the 2000 particles by
/// t = 1.28): mass 4e-15 (exact up to the sums' rounding; bound 1e-14), momentum 9e-17 of
/// sum m|v| (pair forces equal and opposite to rounding; bound 1e-10), L_z 2e-6 of L_z(0)
/// with the spin (the FMM's forces are not central; bound 1e-4), energy 4.6e-3 of |W(0)|
/// with what the sink took in booked (the sink-free first free-fall time alone drifts
/// 5e-3 at these steps; bound 1e-2). The same bits on 1 and 2 threads.
#[test]
fn collapse_onto_sinks_conserves_mass_momentum_and_energy() {
    let (b0, sim, [dm, dp, dl, de]) = on_one_and_two_threads(0);
    let b = sim.budget();
    let n_gas = sim.particles.len();
    println!(
        "collapse: t = {:.3}, {} steps, {} sinks (masses {:?}), {} gas left; dM/M {dm:.2e}, dP {dp:.2e}, dL {dl:.2e}, dE/|W0| {de:.2e}; accreted energy {:.3e}, W {:.3} -> {:.3}",
        sim.time,
        sim.step,
        sim.sinks.len(),
        sim.sinks.mass,
        n_gas,
        b.accreted,
        b0.potential,
        b.potential
    );
    assert!(!sim.sinks.is_empty(), "no sink formed");
    assert!(
        n_gas < 1990,
        "the sinks took only {} particles",
        2000 - n_gas
    );
    assert!(dm < 1e-14, "mass {dm}");
    assert!(dp < 1e-10, "momentum {dp}");
    assert!(dl < 1e-4, "angular momentum {dl}");
    assert!(de < 1e-2, "energy {de}");
}

/// The same collapse with individual time steps (6 levels): the sinks on the finest bin,
/// accretion and creation at every tick among the gas whose step ends there, the energy
/// the events take booked from the bodies they change and from the new softenings of the
/// active gas. Measured: the same sink, 0.781 (1562 particles, as with the global step),
/// in 0.26 of the global step's particle updates; mass 5e-15 (bound 1e-14, rounding);
/// momentum 3.4e-5 of sum m|v| and L_z 3.6e-5, which the block scheme does not conserve to
/// rounding (a particle's kicks use the forces at its own steps' ends; bounds 1e-4 and
/// 1e-3); energy 9.5e-3 of |W(0)|, of which 3.6e-3 is the scheme's before the sink forms
/// and most of the rest the softening change of gas that is mid-step when its neighbours
/// leave (not booked; 3.8e-2 when the active gas's was not booked either): bound 2e-2.
/// The same bits on 1 and 2 threads; the sinks' mass within 10% of the global step's.
#[test]
fn collapse_onto_sinks_with_individual_time_steps() {
    let (_, sim, [dm, dp, dl, de]) = on_one_and_two_threads(6);
    let b = sim.budget();
    let n_gas = sim.particles.len();
    let (_, global) = collapsing_sphere();
    let m_sinks: f64 = sim.sinks.mass.iter().sum();
    let m_global: f64 = global.sinks.mass.iter().sum();
    println!(
        "collapse with bins: t = {:.3}, {} ticks, {} particle updates ({:.2} of the global step's {} x 2000), {} sinks (masses {:?}; global step {:?}), {} gas left; dM/M {dm:.2e}, dP {dp:.2e}, dL {dl:.2e}, dE/|W0| {de:.2e}; accreted energy {:.3e}",
        sim.time,
        sim.step,
        sim.particle_updates(),
        sim.particle_updates() as f64 / (global.step as f64 * 2000.0),
        global.step,
        sim.sinks.len(),
        sim.sinks.mass,
        global.sinks.mass,
        n_gas,
        b.accreted,
    );
    assert!(!sim.sinks.is_empty(), "no sink formed");
    assert!(dm < 1e-14, "mass {dm}");
    assert!(dp < 1e-4, "momentum {dp}");
    assert!(dl < 1e-3, "angular momentum {dl}");
    assert!(de < 2e-2, "energy {de}");
    assert!(
        (m_sinks / m_global - 1.0).abs() < 0.1,
        "sink mass {m_sinks} against {m_global} with one global step"
    );
}

/// A gas sphere (2000 particles) with 16 sinks of 0.01 scattered in it, no creation: more
/// than `FMM_MIN_SINKS`, so the sink-gas gravity goes through the FMM. Its forces against
/// the direct sums (sink-sink plus sink-gas): the sinks' accelerations and potentials, and
/// the sinks' potential at the gas (the gas's `pot` less the gas-gas FMM's), measured worst
/// 2.9e-5; bound 3e-4 (the sink-gas FMM's worst errors at p = 5, theta 0.55 reach 1e-4 in
/// docs/sinks.md); the sinks' forces are those of `add_sink_gas_fmm_on` bit for bit. Then
/// 20 steps, global and with 3 levels of individual steps, bit-identical on 1 and 2 threads;
/// with the global step momentum is conserved to rounding (all three interactions
/// mutual), measured 4.9e-18 of sum m|v|, bound 1e-10.
#[test]
fn many_sinks_take_the_fmm_path() {
    use jeans::gravity::fmm::fmm_gravity;
    use jeans::sinks::gravity::{
        add_sink_gas_direct, add_sink_gas_fmm_on, sink_sink_gravity, FMM_MIN_SINKS,
    };
    let n_sinks = 16;
    assert!(n_sinks >= FMM_MIN_SINKS);
    let start = |bins: u32| {
        let c_s = 0.2;
        let p = jeans::ics::sphere::uniform_gas_sphere(2000, 1.5 * c_s * c_s, 5);
        let ts = TimestepParams {
            bins,
            ..TimestepParams::default()
        };
        let mut sim = isolated(p, c_s, ts);
        let mut rng = jeans::ics::random::SplitMix64::new(4);
        let mut sinks = Sinks::default();
        for id in 0..n_sinks {
            let x = [0, 1, 2].map(|_| 1.2 * (rng.next_f64() - 0.5));
            sinks.push(sink(id as u64, x, [0.0; 3], 0.01));
        }
        let params = SinkParams {
            softening: 0.02,
            sink_sink_softening: 0.02,
            ..SinkParams::new(1e12, 0.01)
        };
        sim.enable_sinks(sinks, params).unwrap();
        sim
    };
    let sim = start(0);
    let g = sim.gravity.unwrap();
    let gg = fmm_gravity(
        &sim.tree,
        &sim.particles.pos,
        &sim.particles.mass,
        &sim.gas_softening(&g),
        &g.params,
    )
    .unwrap();
    let (mut gas, mut reference) = (sim.particles.clone(), sim.sinks.clone());
    gas.pot = vec![0.0; gas.len()];
    reference.clear_forces();
    sink_sink_gravity(&mut reference, 0.02, g.params.g);
    let eps = vec![0.02; gas.len()];
    let mut by_fmm = reference.clone();
    let mut gas_fmm = gas.clone();
    add_sink_gas_fmm_on(
        &sim.tree,
        &mut gas_fmm,
        &eps,
        &mut by_fmm,
        0.02,
        &g.params,
        None,
    )
    .unwrap();
    assert_eq!(by_fmm.acc, sim.sinks.acc);
    assert_eq!(by_fmm.pot, sim.sinks.pot);
    add_sink_gas_direct(&mut gas, &eps, &mut reference, 0.02, g.params.g);
    let rel = |a: f64, b: f64| (a - b).abs() / b.abs();
    let mut worst: f64 = 0.0;
    for s in 0..n_sinks {
        let (a, b) = (sim.sinks.acc[s], reference.acc[s]);
        let d = (0..3).map(|k| (a[k] - b[k]).powi(2)).sum::<f64>().sqrt();
        worst = worst.max(d / b.iter().map(|x| x * x).sum::<f64>().sqrt());
        worst = worst.max(rel(sim.sinks.pot[s], reference.pot[s]));
    }
    for i in 0..gas.len() {
        worst = worst.max(rel(sim.particles.pot[i] - gg.pot[i], gas.pot[i]));
    }
    println!("16 sinks: worst relative error against the direct sums {worst:.2e}");
    assert!(worst < 3e-4, "{worst}");
    for bins in [0, 3] {
        let run = || {
            let mut sim = start(bins);
            let b0 = sim.budget();
            for _ in 0..20 {
                sim.step(1.0).unwrap();
            }
            (b0, sim)
        };
        let (b0, one) = on_threads(1, run);
        let (_, two) = on_threads(2, run);
        assert_eq!(one.sinks, two.sinks, "bins {bins}: sinks differ");
        assert_eq!(one.particles, two.particles, "bins {bins}: gas differs");
        let b = one.budget();
        let dp = (0..3)
            .map(|k| (b.momentum[k] - b0.momentum[k]).abs())
            .fold(0.0, f64::max)
            / b.momentum_scale;
        println!("bins {bins}: t = {:.3}, dP {dp:.2e}", one.time);
        if bins == 0 {
            assert!(dp < 1e-10, "momentum {dp}");
        }
    }
}
