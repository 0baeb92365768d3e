//! Input and output for Jeans: parameter files, HDF5 snapshots, logs.

pub mod chart;
pub mod checkpoint;
pub mod font;
pub mod hdf5_snapshot;
pub mod info;
pub mod initial_conditions;
pub mod params;
pub mod plot;
pub mod raster;
pub mod render;
pub mod setup;
pub mod sinkplot;
pub mod snapshot;
pub mod validate;
