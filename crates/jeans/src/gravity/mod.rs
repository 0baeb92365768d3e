//! Self-gravity: Cartesian fast multipole method on the binary tree shared with the
//! neighbour search, with compact-kernel softening and the direct-summation reference.

pub mod adaptive;
pub mod combined;
pub mod direct;
pub mod fmm;
pub mod multipole;
pub mod point_masses;
pub(crate) mod simd;
pub mod softening;
