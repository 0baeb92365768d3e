//! SPH hydrodynamics: density and smoothing length, equation of state, forces, viscosity and
//! the general-purpose SPH operators.

pub mod density;
pub mod eos;
pub mod force;
pub mod operators;
mod simd;
pub mod viscosity;

pub use density::{compute_density, compute_density_active, DensityParams, DensityReport};
pub use eos::EquationOfState;
pub use force::{
    apply_eos, compute_hydro_forces, compute_hydro_forces_active, eos_pressure, ActiveForces,
};
pub use viscosity::ViscosityParams;

/// The two builds of the `dispatch!` passes (density and force) give the same bits, and
/// so do the density's blocked and unblocked group gathers.
#[cfg(test)]
mod tests {
    use super::EquationOfState;
    use crate::boundary::Boundary;
    use crate::ics::lattice::uniform_box;
    use crate::ics::random::SplitMix64;
    use crate::ics::sphere::plummer;
    use crate::integrate::timestep::TimestepParams;
    use crate::kernel::KernelKind;
    use crate::sim::{Simulation, SphConfig};
    use crate::Particles;

    /// A stirred periodic box: groups of one image per candidate (the wrap) and of
    /// minimum images.
    fn stirred_box() -> (Particles, Boundary) {
        let (mut p, boundary) = uniform_box(10, 1.0, 1.0, 0.3, 2, 1.3);
        let mut rng = SplitMix64::new(4);
        for v in p.vel.iter_mut() {
            let g = rng.gaussian3();
            *v = [0.3 * g[0], 0.3 * g[1], 0.3 * g[2]];
        }
        p.u = vec![1.0; p.len()];
        (p, boundary)
    }

    /// A larger stirred box, whose blocks of groups are gathered at one image each (the
    /// small box's blocks need minimum images and are solved group by group).
    fn stirred_large_box() -> (Particles, Boundary) {
        let (mut p, boundary) = uniform_box(16, 1.0, 1.0, 0.3, 3, 1.3);
        let mut rng = SplitMix64::new(5);
        for v in p.vel.iter_mut() {
            let g = rng.gaussian3();
            *v = [0.3 * g[0], 0.3 * g[1], 0.3 * g[2]];
        }
        p.u = vec![1.0; p.len()];
        (p, boundary)
    }

    /// A centrally concentrated Plummer ball with open boundaries: h varies by ~10x, the
    /// group gather runs unshifted, and many lists are refilled wider.
    fn plummer_ball() -> (Particles, Boundary) {
        let (pos, vel, mass) = plummer(1500, 1.0, 0.2, 2.0, 5);
        let mut p = Particles::from_state(pos, vel, mass);
        p.u = vec![1.0; p.len()];
        (p, Boundary::Open)
    }

    /// A few steps on one thread, on the portable path or not, with the density's groups
    /// in outer blocks or not.
    fn run_with(
        kernel: KernelKind,
        portable: bool,
        unblocked: bool,
        ic: fn() -> (Particles, Boundary),
    ) -> Particles {
        let pool = rayon::ThreadPoolBuilder::new()
            .num_threads(1)
            .build()
            .unwrap();
        pool.install(|| {
            crate::arch::set_portable(portable);
            super::density::UNBLOCKED.with(|u| u.set(unblocked));
            let (p, boundary) = ic();
            let config = SphConfig::with_kernel(kernel, EquationOfState::Adiabatic { gamma: 1.4 });
            let mut sim =
                Simulation::new(p, boundary, config, TimestepParams::default(), 0.0).unwrap();
            for _ in 0..5 {
                sim.step(f64::INFINITY).unwrap();
            }
            crate::arch::set_portable(false);
            super::density::UNBLOCKED.with(|u| u.set(false));
            sim.particles
        })
    }

    fn run(kernel: KernelKind, portable: bool, ic: fn() -> (Particles, Boundary)) -> Particles {
        run_with(kernel, portable, false, ic)
    }

    /// Filtering each group's candidates from its block's gather gives the same bits as a
    /// walk and gather per group: the same candidates, order and images (open, periodic at
    /// one image per block, periodic with minimum images), on both paths.
    #[test]
    fn outer_blocks_agree_bit_for_bit() {
        for portable in [false, true] {
            for (name, ic) in [
                ("periodic box", stirred_box as fn() -> _),
                ("large periodic box", stirred_large_box),
                ("Plummer ball", plummer_ball),
            ] {
                let kernel = KernelKind::CubicSpline;
                let blocked = run_with(kernel, portable, false, ic);
                let unblocked = run_with(kernel, portable, true, ic);
                assert!(blocked.rho.iter().all(|r| r.is_finite()), "{name}");
                assert_eq!(blocked, unblocked, "{name}, portable {portable}");
            }
        }
    }

    /// The AVX-512 and portable paths give the same bits (where the CPU has AVX-512; a test
    /// that cannot fail elsewhere, as both sides then run the portable code).
    #[test]
    fn paths_agree_bit_for_bit() {
        for kernel in [KernelKind::CubicSpline, KernelKind::WendlandC2] {
            for (name, ic) in [
                ("periodic box", stirred_box as fn() -> _),
                ("Plummer ball", plummer_ball),
            ] {
                let (wide, portable) = (run(kernel, false, ic), run(kernel, true, ic));
                assert!(wide.rho.iter().all(|r| r.is_finite()), "{name}");
                assert_eq!(wide, portable, "{} {name}", kernel.name());
            }
        }
    }
}
