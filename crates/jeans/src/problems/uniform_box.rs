//! A uniform periodic box of unit side: a lattice, optionally jittered, with Gaussian
//! random velocities (a subsonic turbulent box when they are small).

use super::SetupParams;
use crate::boundary::Boundary;
use crate::hydro::EquationOfState;
use crate::ics::lattice::uniform_box;
use crate::ics::random::SplitMix64;
use crate::Particles;

/// `resolution`^3 particles at `density`, velocities of dispersion `velocity_dispersion`
/// per component (seed + 1, so that they do not repeat the jitter's draws); an adiabatic
/// gas starts at the sound speed `sound_speed`, `u = c^2 / (gamma (gamma - 1))`.
pub fn set_up(s: &SetupParams) -> (Particles, Boundary) {
    let (mut p, b) = uniform_box(s.resolution, 1.0, s.density, s.jitter, s.seed, s.eta);
    let mut rng = SplitMix64::new(s.seed.wrapping_add(1));
    let sigma = s.velocity_dispersion;
    for v in p.vel.iter_mut() {
        let g = rng.gaussian3();
        *v = [sigma * g[0], sigma * g[1], sigma * g[2]];
    }
    let u0 = match s.eos {
        EquationOfState::Adiabatic { gamma } => s.sound_speed.powi(2) / (gamma * (gamma - 1.0)),
        _ => 0.0,
    };
    p.u = vec![u0; p.len()];
    (p, b)
}
