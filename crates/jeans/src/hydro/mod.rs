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
pub use force::{apply_eos, compute_hydro_forces, compute_hydro_forces_active, ActiveForces};
pub use viscosity::ViscosityParams;
