//! Input and output for Jeans: parameter files, HDF5 snapshots, logs.

pub mod hdf5_snapshot;
pub mod initial_conditions;
pub mod params;
pub mod snapshot;
