//! Initial-condition generators.

pub mod glass;
pub mod lattice;
pub mod random;
pub mod shock_tube;
pub mod sphere;
pub mod turbulence;
