//! Time integration: kick–drift–kick leapfrog (in [`crate::sim`]), the timestep criteria and
//! the individual time steps' bins.

pub mod blocks;
pub mod timestep;
