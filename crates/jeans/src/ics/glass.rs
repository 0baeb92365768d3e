//! Glass-like initial conditions: random points in a periodic box relaxed by SPH pressure
//! forces until the density is nearly uniform (the usual way glasses are made for GADGET and
//! SWIFT, here by damped pressure relaxation instead of reversed gravity).

use super::random::SplitMix64;
use crate::boundary::Boundary;
use crate::hydro::EquationOfState;
use crate::integrate::timestep::TimestepParams;
use crate::kernel::KernelKind;
use crate::sim::{Simulation, SphConfig};
use crate::Particles;

/// `n` points in the periodic cube of side `box_size` (unit density), relaxed for
/// `iterations` steps. Each step moves every particle along its pressure acceleration by
/// `dx = gain h^2 a / c_s^2`, capped at `cap h` (overdamped: no velocities, so nothing
/// oscillates). Gain and cap 0.3 reach 0.3% rms in about 150 steps at 4096 particles.
/// Returns the positions and the final relative rms density deviation.
pub fn glass_box(
    n: usize,
    box_size: f64,
    seed: u64,
    iterations: usize,
    kernel: KernelKind,
) -> (Vec<[f64; 3]>, f64) {
    glass_box_with(n, box_size, seed, iterations, kernel, 0.3, 0.3)
}

fn glass_box_with(
    n: usize,
    box_size: f64,
    seed: u64,
    iterations: usize,
    kernel: KernelKind,
    gain: f64,
    cap: f64,
) -> (Vec<[f64; 3]>, f64) {
    let mut rng = SplitMix64::new(seed);
    let pos: Vec<[f64; 3]> = (0..n)
        .map(|_| {
            [
                rng.next_f64() * box_size,
                rng.next_f64() * box_size,
                rng.next_f64() * box_size,
            ]
        })
        .collect();
    let boundary = Boundary::Periodic([box_size; 3]);
    let m = box_size.powi(3) / n as f64;
    let mut p = Particles::from_state(pos, vec![[0.0; 3]; n], vec![m; n]);
    p.h = vec![kernel.default_eta() * m.cbrt(); n];
    let density = crate::hydro::DensityParams {
        eta: kernel.default_eta(),
        ..Default::default()
    };
    let config = SphConfig {
        kernel,
        density,
        eos: EquationOfState::Isothermal { sound_speed: 1.0 },
        viscosity: None,
        ..SphConfig::default()
    };
    let mut sim = Simulation::new(p, boundary, config, TimestepParams::default(), 0.0)
        .expect("generated glass particles are valid");
    for _ in 0..iterations {
        let p = &mut sim.particles;
        for i in 0..p.len() {
            let h = p.h[i];
            let mut d = [
                gain * h * h * p.acc[i][0],
                gain * h * h * p.acc[i][1],
                gain * h * h * p.acc[i][2],
            ];
            let len = (d[0] * d[0] + d[1] * d[1] + d[2] * d[2]).sqrt();
            if len > cap * h {
                let s = cap * h / len;
                d = [d[0] * s, d[1] * s, d[2] * s];
            }
            p.pos[i] = boundary.wrap([p.pos[i][0] + d[0], p.pos[i][1] + d[1], p.pos[i][2] + d[2]]);
        }
        // Hydrodynamics only: gravity, the one stage that can refuse, is off.
        sim.compute_forces()
            .expect("a glass without gravity has no failing stage");
    }
    let rms = (sim
        .particles
        .rho
        .iter()
        .map(|r| (r - 1.0).powi(2))
        .sum::<f64>()
        / n as f64)
        .sqrt();
    let mut p = sim.particles;
    // Return in id order so that a glass does not depend on the tree's numbering.
    let mut order: Vec<usize> = (0..n).collect();
    order.sort_by_key(|&i| p.id[i]);
    p.permute(&order);
    (p.pos, rms)
}
