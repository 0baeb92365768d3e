//! The vector layer shared by the tree, hydro and gravity: which instruction set this CPU
//! runs ([`isa`], [`avx512`], detected once), the [`dispatch!`] macro that compiles a
//! function body twice (baseline and AVX-512) and picks one at run time, the lane types of
//! lane-generic code ([`Lanes`], [`F8`] for AVX-512, [`L8`] portable) and the 8x8 register transposes and record
//! loads that move data between rows and lanes.
//!
//! Nothing here knows any physics: the kernels that use it live with the physics they
//! serve (`tree/simd.rs`, `hydro/simd.rs`, `gravity/simd.rs`), and depend on this module,
//! never the other way round.
//!
//! With those three kernel modules, the only code allowed `unsafe`: calling
//! `#[target_feature]` functions after detecting the features, vector loads and stores
//! within the slices' bounds, and the lane type's layout casts.
#![allow(unsafe_code)]

mod detect;
mod dispatch;
mod lanes;
mod transpose;

#[cfg(test)]
pub(crate) use detect::{available_isas, set_portable};
pub(crate) use detect::{avx512, isa, Avx512, Isa};
pub(crate) use dispatch::dispatch;
pub(crate) use lanes::{Lane8, Lanes, Lanes8, BATCH, F8, L8};
#[cfg(target_arch = "x86_64")]
pub(crate) use transpose::transpose8;
pub(crate) use transpose::{
    add_lanes_to_rows, load_pairs, load_records, rows_to_lanes, store_lanes_to_rows, Record,
};
