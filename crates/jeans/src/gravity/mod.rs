//! Self-gravity: Cartesian fast multipole method on the binary tree (DESIGN.md §3), with
//! compact-kernel softening and the direct-summation reference.

pub mod adaptive;
pub mod direct;
pub mod fmm;
pub mod multipole;
pub(crate) mod simd;
pub mod softening;
