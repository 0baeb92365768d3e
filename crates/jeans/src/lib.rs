//! Jeans: smoothed-particle hydrodynamics of self-gravitating gas.
//!
//! The crate follows the pipeline of ARCHITECTURE.md: initial conditions
//! -> tree -> neighbours, smoothing lengths and density -> forces -> integrator -> outputs.

mod arch;
pub mod kernel;
pub mod particles;
pub mod quadrature;

pub use particles::Particles;
pub mod boundary;
pub mod clumps;
pub mod diagnostics;
pub mod distributed;
pub mod domain;
pub mod exact;
pub mod forces;
pub mod gravity;
pub mod hydro;
pub mod ics;
pub mod integrate;
pub mod neighbours;
pub mod problems;
pub mod sim;
pub mod sinks;
pub mod tree;
pub mod units;
