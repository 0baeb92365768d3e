//! The shock tubes (Sod 1978; the isothermal tube) with their exact Riemann solutions.

use super::{Reference, SetupParams};
use crate::boundary::Boundary;
use crate::exact::isothermal::{IsothermalRiemann, IsothermalState};
use crate::exact::riemann::{IdealRiemann, PrimitiveState};
use crate::hydro::EquationOfState;
use crate::ics::shock_tube::{Arrangement, ShockTube, TubeState};
use crate::Particles;

/// The tube a run sets up: Sod's (`sod`) or the isothermal one, at the run's resolution,
/// arrangement, eta, seed and gamma.
pub fn tube(sod: bool, s: &SetupParams) -> ShockTube {
    let mut tube = if sod {
        ShockTube::sod(s.resolution)
    } else {
        ShockTube::isothermal(s.resolution)
    };
    tube.arrangement = if s.glass {
        Arrangement::Glass
    } else {
        Arrangement::Cubic
    };
    tube.eta = s.eta;
    tube.seed = s.seed;
    tube.gamma = s.eos.gamma();
    tube
}

/// The tube's particles, its periodic box and its exact solution.
pub fn set_up(sod: bool, s: &SetupParams) -> (Particles, Boundary, Reference) {
    let tube = tube(sod, s);
    let (p, b) = tube.build();
    (p, b, reference(&tube, &s.eos))
}

/// The exact solution of a tube's initial states for the run's gas (ideal: Toro ch. 4;
/// isothermal); none for a barotropic gas.
pub fn reference(tube: &ShockTube, eos: &EquationOfState) -> Reference {
    match *eos {
        EquationOfState::Adiabatic { gamma } => {
            let st = |s: &TubeState| PrimitiveState {
                rho: s.rho,
                u: s.vx,
                p: s.pressure,
            };
            IdealRiemann::new(st(&tube.left), st(&tube.right), gamma)
                .map(Reference::Ideal)
                .unwrap_or(Reference::None)
        }
        EquationOfState::Isothermal { sound_speed } => IsothermalRiemann::new(
            IsothermalState::new(tube.left.rho, tube.left.vx),
            IsothermalState::new(tube.right.rho, tube.right.vx),
            sound_speed,
        )
        .map(Reference::Isothermal)
        .unwrap_or(Reference::None),
        _ => Reference::None,
    }
}
