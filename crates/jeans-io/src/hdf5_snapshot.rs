//! Particle snapshots as HDF5 files in the SWIFT/GADGET layout.
//!
//! The file is laid out the way SWIFT writes its snapshots, so that yt (which
//! picks its SWIFT reader from `Header/Code == "SWIFT"`), swiftsimio and
//! pynbody open it without a Jeans-specific reader:
//!
//! ```text
//! /Header               NumPart_*, MassTable, Time, BoxSize, Dimension, Code = "SWIFT", ...
//! /Units                "Unit mass in cgs (U_M)", ... (also /InternalCodeUnits)
//! /Cosmology            "Cosmological run" = 0 and the usual SWIFT keys
//! /Policy               engine policies ("hydro" = 1, "cosmological integration" = 0, ...)
//! /HydroScheme          "Kernel function", "Adiabatic index", "Dimension"
//! /GravityScheme        empty (yt and swiftsimio look the group up)
//! /SubgridScheme        empty (yt reads its attributes unconditionally)
//! /Parameters           one string attribute per "section:key"
//! /Code                 "Code" = code name, "Code Version", "Jeans parameter order"
//! /PartTypeN/<dataset>  one dataset per particle property, with SWIFT's unit attributes
//! ```
//!
//! Everything [`Snapshot`] holds is stored losslessly, so
//! `read_snapshot(write_snapshot(s)) == s` bit for bit. Two Jeans-only
//! attributes keep the orders HDF5 does not: `/Code` "Jeans parameter order"
//! lists the parameter keys and each `/PartTypeN` carries "Jeans dataset order".
//!
//! Only `std`, `hdf5-pure` (pure Rust, no C HDF5) and `thiserror` are used.

use std::collections::{HashMap, HashSet};
use std::fs;
use std::io::Write;
use std::panic::{self, AssertUnwindSafe};
use std::path::{Path, PathBuf};

pub use hdf5_pure::AttrValue;
use hdf5_pure::{DType, FileBuilder, GroupBuilder};

/// Number of SWIFT particle types (gas, dark matter, background dark matter,
/// sinks, stars, black holes, neutrinos): the length of every `NumPart_*` array.
pub const NUM_PART_TYPES: usize = 7;

/// The value yt and swiftsimio key their SWIFT support on (`/Header` "Code").
const SWIFT_CODE: &str = "SWIFT";
/// The `/Parameters` key yt reads to decide periodicity; added when absent.
const PERIODIC_PARAMETER: &str = "InitialConditions:periodic";
/// `/Code` attribute listing the parameter keys in their original order.
const PARAMETER_ORDER_ATTR: &str = "Jeans parameter order";
/// `/PartTypeN` attribute listing the dataset names in their original order.
const DATASET_ORDER_ATTR: &str = "Jeans dataset order";

/// Names of the SWIFT unit attributes, in [`UnitExponents`] field order.
const UNIT_EXPONENT_ATTRS: [&str; 5] = [
    "U_M exponent",
    "U_L exponent",
    "U_t exponent",
    "U_I exponent",
    "U_T exponent",
];
/// Names of the unit-system attributes of `/Units` and `/InternalCodeUnits`.
const UNIT_SYSTEM_ATTRS: [&str; 5] = [
    "Unit mass in cgs (U_M)",
    "Unit length in cgs (U_L)",
    "Unit time in cgs (U_t)",
    "Unit current in cgs (U_I)",
    "Unit temperature in cgs (U_T)",
];
const CONVERSION_ATTR: &str = "Conversion factor to CGS (not including cosmological corrections)";
const PHYSICAL_CONVERSION_ATTR: &str =
    "Conversion factor to physical CGS (including cosmological corrections)";

/// Exponents of the five SWIFT base units (mass, length, time, current, temperature).
#[derive(Clone, Copy, Debug, PartialEq, Default)]
pub struct UnitExponents {
    /// Exponent of the unit mass (`U_M`).
    pub mass: f64,
    /// Exponent of the unit length (`U_L`).
    pub length: f64,
    /// Exponent of the unit time (`U_t`).
    pub time: f64,
    /// Exponent of the unit current (`U_I`).
    pub current: f64,
    /// Exponent of the unit temperature (`U_T`).
    pub temperature: f64,
}

impl UnitExponents {
    fn as_array(&self) -> [f64; 5] {
        [
            self.mass,
            self.length,
            self.time,
            self.current,
            self.temperature,
        ]
    }

    fn from_array(a: [f64; 5]) -> Self {
        Self {
            mass: a[0],
            length: a[1],
            time: a[2],
            current: a[3],
            temperature: a[4],
        }
    }
}

/// The values of one dataset: one entry per particle.
#[derive(Clone, Debug, PartialEq)]
pub enum DatasetValues {
    /// A scalar per particle (`N` doubles).
    F64(Vec<f64>),
    /// A 3-vector per particle, stored as an `N x 3` dataset.
    F64x3(Vec<[f64; 3]>),
    /// An integer per particle (particle IDs), stored as unsigned 64-bit.
    U64(Vec<u64>),
}

impl DatasetValues {
    /// Number of particles the dataset holds.
    pub fn len(&self) -> usize {
        match self {
            Self::F64(v) => v.len(),
            Self::F64x3(v) => v.len(),
            Self::U64(v) => v.len(),
        }
    }

    /// Whether the dataset holds no particle.
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    /// The kind of values held.
    pub fn kind(&self) -> ValueKind {
        match self {
            Self::F64(_) => ValueKind::F64,
            Self::F64x3(_) => ValueKind::F64x3,
            Self::U64(_) => ValueKind::U64,
        }
    }

    /// Writes the values as the file stores them: little-endian, row by row.
    fn write_le(&self, w: &mut impl Write) -> std::io::Result<()> {
        match self {
            Self::F64(v) => v.iter().try_for_each(|x| w.write_all(&x.to_le_bytes())),
            Self::F64x3(v) => v
                .iter()
                .flatten()
                .try_for_each(|x| w.write_all(&x.to_le_bytes())),
            Self::U64(v) => v.iter().try_for_each(|x| w.write_all(&x.to_le_bytes())),
        }
    }
}

/// What a [`DatasetValues`] holds, without the values: the file's layout of a dataset
/// made only when it is written ([`Values::Make`]).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum ValueKind {
    F64,
    F64x3,
    U64,
}

impl ValueKind {
    /// Bytes per particle in the file.
    fn width(self) -> usize {
        match self {
            ValueKind::F64 | ValueKind::U64 => 8,
            ValueKind::F64x3 => 24,
        }
    }
}

/// One particle property of a particle type, e.g. `Coordinates` or `Masses`.
#[derive(Clone, Debug, PartialEq)]
pub struct Dataset {
    /// HDF5 dataset name (SWIFT's names: `Coordinates`, `Velocities`, `ParticleIDs`, ...).
    pub name: String,
    /// The values, one per particle.
    pub values: DatasetValues,
    /// Units of the values, as exponents of the code's base units.
    pub units: UnitExponents,
    /// Free-text description, stored as the `Description` attribute.
    pub description: String,
}

/// All datasets of one particle type, stored as `/PartType{part_type}`.
#[derive(Clone, Debug, PartialEq)]
pub struct ParticleGroup {
    /// SWIFT particle type, `0..NUM_PART_TYPES` (0 = gas).
    pub part_type: usize,
    /// The datasets; all must have the same number of particles.
    pub datasets: Vec<Dataset>,
}

/// Where a dataset's values come from when a file is written: held, or made on demand, so
/// that a writer of many datasets holds one made at a time (a run's snapshot gathers each
/// field into ID order only while it is written).
pub enum Values<'a> {
    Ready(&'a DatasetValues),
    /// Values of this kind, made by the function.
    Make(ValueKind, Box<dyn Fn() -> DatasetValues + 'a>),
}

impl Values<'_> {
    fn kind(&self) -> ValueKind {
        match self {
            Values::Ready(v) => v.kind(),
            Values::Make(k, _) => *k,
        }
    }

    fn get(&self) -> std::borrow::Cow<'_, DatasetValues> {
        match self {
            Values::Ready(v) => std::borrow::Cow::Borrowed(*v),
            Values::Make(_, f) => std::borrow::Cow::Owned(f()),
        }
    }
}

/// A [`Dataset`] to be written: its values ([`Values`]) and their number.
pub struct DatasetSource<'a> {
    pub name: String,
    pub len: usize,
    pub values: Values<'a>,
    pub units: UnitExponents,
    pub description: String,
}

/// A [`ParticleGroup`] to be written.
pub struct GroupSource<'a> {
    pub part_type: usize,
    pub datasets: Vec<DatasetSource<'a>>,
}

impl DatasetSource<'_> {
    /// The dataset itself (its values made).
    pub fn to_dataset(&self) -> Dataset {
        Dataset {
            name: self.name.clone(),
            values: self.values.get().into_owned(),
            units: self.units,
            description: self.description.clone(),
        }
    }
}

/// The groups of `snap` as sources of their (held) values.
fn sources(snap: &Snapshot) -> Vec<GroupSource<'_>> {
    snap.groups
        .iter()
        .map(|g| GroupSource {
            part_type: g.part_type,
            datasets: g
                .datasets
                .iter()
                .map(|d| DatasetSource {
                    name: d.name.clone(),
                    len: d.values.len(),
                    values: Values::Ready(&d.values),
                    units: d.units,
                    description: d.description.clone(),
                })
                .collect(),
        })
        .collect()
}

/// cgs values of the code's unit mass, length, time (current and temperature units are 1).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct UnitSystem {
    /// Unit mass in grams.
    pub mass_cgs: f64,
    /// Unit length in centimetres.
    pub length_cgs: f64,
    /// Unit time in seconds.
    pub time_cgs: f64,
}

impl UnitSystem {
    /// cgs value of a quantity of the given units: the product of unit^exponent.
    pub fn conversion_to_cgs(&self, units: &UnitExponents) -> f64 {
        // Current and temperature units are 1 cgs unit, so their factors are 1.
        self.mass_cgs.powf(units.mass)
            * self.length_cgs.powf(units.length)
            * self.time_cgs.powf(units.time)
    }
}

/// Run-wide metadata stored mainly in `/Header`.
#[derive(Clone, Debug, PartialEq)]
pub struct Header {
    /// Simulation time in code units (`Header/Time`).
    pub time: f64,
    /// Box side lengths in code units (`Header/BoxSize`).
    pub box_size: [f64; 3],
    /// Whether the box is periodic (`Header/Periodic`).
    pub periodic: bool,
    /// Number of spatial dimensions (`Header/Dimension`).
    pub dimension: u32,
    /// Name of the run (`Header/RunName`).
    pub run_name: String,
    /// Name of the writing code, "Jeans" (`/Code` "Code"; `Header/Code` is always "SWIFT").
    pub code_name: String,
    /// Version of the writing code (`/Code` "Code Version").
    pub code_version: String,
    /// Offset added to coordinates on writing an isolated run so all lie in [0, BoxSize]
    /// (recorded so readers can undo it; `Header/Shift`).
    pub coordinate_offset: [f64; 3],
    /// SPH kernel name (`/HydroScheme` "Kernel function").
    pub kernel_name: String,
    /// Adiabatic index (`/HydroScheme` "Adiabatic index").
    pub gamma: f64,
}

/// A whole snapshot: header, unit system, particles and run parameters.
#[derive(Clone, Debug, PartialEq)]
pub struct Snapshot {
    /// Run-wide metadata.
    pub header: Header,
    /// The code's unit system.
    pub units: UnitSystem,
    /// Particle groups, in strictly increasing `part_type` order.
    pub groups: Vec<ParticleGroup>,
    /// flat "section:key" -> value strings of the run's parameters
    pub parameters: Vec<(String, String)>,
}

/// Why a snapshot could not be written or read. Every message names the file.
#[derive(Debug, thiserror::Error)]
pub enum SnapshotError {
    /// An operating-system call on the file, its temporary file or its folder failed.
    #[error("{}: {action}: {source}", .path.display())]
    Io {
        /// The snapshot file (or its temporary file or folder).
        path: PathBuf,
        /// What was being done, e.g. "creating the temporary file".
        action: String,
        /// The underlying error.
        #[source]
        source: std::io::Error,
    },
    /// hdf5-pure could not encode or parse the file or one of its objects.
    #[error("{}: HDF5 error at {object}: {source}", .path.display())]
    Hdf5 {
        /// The snapshot file.
        path: PathBuf,
        /// The HDF5 object concerned, e.g. `/PartType0/Masses`, or `file`.
        object: String,
        /// The underlying error.
        #[source]
        source: hdf5_pure::Error,
    },
    /// A group, dataset or attribute the layout needs is absent.
    #[error("{}: missing {what}", .path.display())]
    Missing {
        /// The snapshot file.
        path: PathBuf,
        /// What is missing, e.g. `dataset /PartType0/Masses`.
        what: String,
    },
    /// An object is present but of the wrong type, shape or value, or the file is truncated.
    #[error("{}: {object}: {reason}", .path.display())]
    Invalid {
        /// The snapshot file.
        path: PathBuf,
        /// The object concerned, e.g. `attribute "Time" of /Header`.
        object: String,
        /// What is wrong with it.
        reason: String,
    },
    /// The [`Snapshot`] cannot be stored faithfully in this layout (nothing was written).
    #[error("{}: cannot write {object}: {reason}", .path.display())]
    Unwritable {
        /// The snapshot file that was to be written.
        path: PathBuf,
        /// The part of the snapshot concerned.
        object: String,
        /// Why it cannot be written.
        reason: String,
    },
    /// The HDF5 parser panicked on the file's contents (a corrupt file).
    #[error("{}: the HDF5 parser failed unexpectedly (corrupt file?): {message}", .path.display())]
    ParserPanic {
        /// The snapshot file.
        path: PathBuf,
        /// The panic message, where there was one.
        message: String,
    },
}

// ---------------------------------------------------------------------------
// Writing
// ---------------------------------------------------------------------------

/// Writes `snap` to `path` atomically.
///
/// The file is written to `<path>.tmp` in the same folder, synced, renamed over
/// `path`, and the folder is synced; on any error the temporary file is removed
/// and an existing file at `path` is left untouched. The same snapshot always
/// gives the same bytes (nothing time-dependent is stored).
///
/// Groups must come in strictly increasing `part_type` order, below
/// [`NUM_PART_TYPES`]; dataset names and parameter keys must be unique, and no
/// string may contain a NUL byte (fixed-length HDF5 strings are NUL-padded).
pub fn write_snapshot(path: &Path, snap: &Snapshot) -> Result<(), SnapshotError> {
    write_snapshot_from(path, snap, &sources(snap))
}

/// [`write_snapshot`] of `snap`'s header, units and parameters with the particle groups of
/// `groups` (`snap.groups` is not read): the same bytes as the snapshot whose groups hold
/// those datasets, with one made dataset in memory at a time beside the file's builder.
pub fn write_snapshot_from(
    path: &Path,
    snap: &Snapshot,
    groups: &[GroupSource<'_>],
) -> Result<(), SnapshotError> {
    let builder = build_file(path, snap, groups, IN_PLACE_BYTES)?;
    write_atomically(path, |file, tmp| {
        builder
            .finish_to(&mut *file)
            .map_err(|e| (e, "file".into()))?;
        fill_in_place(file, tmp, groups, IN_PLACE_BYTES)
    })
}

/// Datasets of at least this many bytes are laid out by the builder with zeros (calloc's
/// untouched pages, not resident) and their values written into the file afterwards, one
/// dataset at a time: the builder would otherwise hold a copy of every dataset until the
/// file is written (issue 27: peak memory). The bytes are the same either way.
const IN_PLACE_BYTES: usize = 1 << 16;

fn in_place(ds: &DatasetSource<'_>, min_bytes: usize) -> bool {
    ds.len * ds.values.kind().width() >= min_bytes
}

/// Writes the values of the datasets [`in_place`] at their contiguous storage in the file
/// just written (read back from its metadata).
fn fill_in_place(
    file: &mut fs::File,
    tmp: &Path,
    groups: &[GroupSource<'_>],
    min_bytes: usize,
) -> Result<(), (hdf5_pure::Error, String)> {
    use std::io::{BufWriter, Seek, SeekFrom};
    let in_place = |d: &&DatasetSource<'_>| in_place(d, min_bytes);
    if !groups
        .iter()
        .flat_map(|g| &g.datasets)
        .any(|d| in_place(&d))
    {
        return Ok(());
    }
    file.flush().map_err(|e| (e.into(), "file".into()))?;
    let written = hdf5_pure::File::open_streaming(tmp).map_err(|e| (e, "file".into()))?;
    for group in groups {
        for ds in group.datasets.iter().filter(in_place) {
            let object = format!("PartType{}/{}", group.part_type, ds.name);
            let layout = written
                .dataset(&object)
                .and_then(|d| d.layout())
                .map_err(|e| (e, object.clone()))?;
            let values = ds.values.get();
            let bytes = (values.len() * values.kind().width()) as u64;
            let address = match layout {
                hdf5_pure::Layout::Contiguous {
                    address: Some(a),
                    size,
                } if size == bytes => a,
                other => {
                    let why = format!("not the contiguous storage of its values: {other:?}");
                    return Err((hdf5_pure::Error::Io(std::io::Error::other(why)), object));
                }
            };
            file.seek(SeekFrom::Start(address))
                .and_then(|_| {
                    let mut w = BufWriter::with_capacity(1 << 20, &mut *file);
                    values.write_le(&mut w)?;
                    w.flush()
                })
                .map_err(|e| (e.into(), object))?;
        }
    }
    Ok(())
}

/// Reads a snapshot written by [`write_snapshot`] (or a SWIFT snapshot of the
/// same shape).
///
/// Every `/PartTypeN` group is read; each dataset must be a 1-D float (f32 is
/// widened to f64), an `N x 3` float or a 1-D non-negative integer dataset.
/// A missing group, dataset or attribute, a truncated or corrupt file, gives an
/// error naming the file and the object concerned; this never panics.
pub fn read_snapshot(path: &Path) -> Result<Snapshot, SnapshotError> {
    guard_parser(path, || parse_snapshot(path, &|_, _| true))
}

/// [`read_snapshot`] with only the datasets for which `keep(part_type, name)` holds (the
/// others are checked to be present where the group lists them, not read): a reader that
/// needs a few fields of a large file holds only those.
pub fn read_snapshot_datasets(
    path: &Path,
    keep: &dyn Fn(usize, &str) -> bool,
) -> Result<Snapshot, SnapshotError> {
    guard_parser(path, || parse_snapshot(path, keep))
}

/// One dataset of a [`RawGroup`], stored in single precision (f32 floats, u32 integers)
/// where `single_precision`, as GADGET's files often are.
#[derive(Clone, Debug, PartialEq)]
pub struct RawDataset {
    /// Dataset name inside its group.
    pub name: String,
    /// The values (read back widened to f64 and u64).
    pub values: DatasetValues,
    /// Stored as f32 / u32 rather than f64 / u64.
    pub single_precision: bool,
}

/// A root-level group with any attributes and datasets: the shape of the initial-conditions
/// files other codes (GADGET, SWIFT) write, which the Jeans layout above does not cover.
#[derive(Clone, Debug, PartialEq)]
pub struct RawGroup {
    /// Group name, e.g. `Header` or `PartType0`.
    pub name: String,
    /// Attributes in name order (as read back).
    pub attrs: Vec<(String, AttrValue)>,
    /// The datasets written, or those read (see [`read_raw`]).
    pub datasets: Vec<RawDataset>,
}

impl RawGroup {
    /// The attribute `name`, if present.
    pub fn attr(&self, name: &str) -> Option<&AttrValue> {
        self.attrs.iter().find(|(n, _)| n == name).map(|(_, v)| v)
    }

    /// The dataset `name`, if present (and read).
    pub fn dataset(&self, name: &str) -> Option<&RawDataset> {
        self.datasets.iter().find(|d| d.name == name)
    }
}

/// Writes root-level groups of attributes and datasets, atomically as [`write_snapshot`]:
/// for tests that need files laid out as other codes write them.
pub fn write_raw(path: &Path, groups: &[RawGroup]) -> Result<(), SnapshotError> {
    let unwritable = |object: String, reason: &str| SnapshotError::Unwritable {
        path: path.to_path_buf(),
        object,
        reason: reason.into(),
    };
    let mut b = FileBuilder::new();
    for group in groups {
        if group.name.is_empty() || group.name.contains('/') {
            return Err(unwritable(
                format!("group {:?}", group.name),
                "a group name must be non-empty and hold no '/'",
            ));
        }
        let mut g = b.create_group(&group.name);
        for (name, value) in &group.attrs {
            g.set_attr(name, value.clone());
        }
        for ds in &group.datasets {
            if ds.name.is_empty() || ds.name.contains('/') {
                return Err(unwritable(
                    format!("/{}/{:?}", group.name, ds.name),
                    "a dataset name must be non-empty and hold no '/'",
                ));
            }
            let d = g.create_dataset(&ds.name);
            match (&ds.values, ds.single_precision) {
                (DatasetValues::F64(v), false) => {
                    d.with_f64_data(v);
                }
                (DatasetValues::F64(v), true) => {
                    d.with_f32_data(&v.iter().map(|&x| x as f32).collect::<Vec<_>>());
                }
                (DatasetValues::F64x3(v), single) => {
                    let flat: Vec<f64> = v.iter().flatten().copied().collect();
                    if single {
                        d.with_f32_data(&flat.iter().map(|&x| x as f32).collect::<Vec<_>>());
                    } else {
                        d.with_f64_data(&flat);
                    }
                    d.with_shape(&[v.len() as u64, 3]);
                }
                (DatasetValues::U64(v), false) => {
                    d.with_u64_data(v);
                }
                (DatasetValues::U64(v), true) => {
                    let narrow: Result<Vec<u32>, _> = v.iter().map(|&x| u32::try_from(x)).collect();
                    let narrow = narrow.map_err(|_| {
                        unwritable(
                            format!("/{}/{}", group.name, ds.name),
                            "an integer does not fit 32 bits",
                        )
                    })?;
                    d.with_u32_data(&narrow);
                }
            }
        }
        b.add_group(g.finish());
    }
    write_atomically(path, |file, _| {
        b.finish_to(file).map_err(|e| (e, "file".into()))
    })
}

/// Reads every root-level group's attributes, and of each group the datasets that `wanted`
/// names (others are not read, so datasets of shapes Jeans has no use for do no harm).
/// Errors name the file and object; this never panics.
pub fn read_raw(path: &Path, wanted: &[&str]) -> Result<Vec<RawGroup>, SnapshotError> {
    guard_parser(path, || parse_raw(path, wanted))
}

fn parse_raw(path: &Path, wanted: &[&str]) -> Result<Vec<RawGroup>, SnapshotError> {
    let file = open_checked(path)?;
    let r = Reader { path, file };
    let mut groups = Vec::new();
    for name in r.root_groups()? {
        let object = format!("/{name}");
        let group = r.file.group(&name).map_err(|e| r.hdf5(&object, e))?;
        let mut attrs: Vec<(String, AttrValue)> = group
            .attrs()
            .map_err(|e| r.hdf5(&object, e))?
            .into_iter()
            .collect();
        attrs.sort_by(|a, b| a.0.cmp(&b.0));
        let mut present = group.datasets().map_err(|e| r.hdf5(&object, e))?;
        present.sort();
        let mut datasets = Vec::new();
        for ds_name in present.into_iter().filter(|d| wanted.contains(&d.as_str())) {
            let dname = format!("{object}/{ds_name}");
            let ds = group.dataset(&ds_name).map_err(|e| r.hdf5(&dname, e))?;
            let dtype = ds.dtype().map_err(|e| r.hdf5(&dname, e))?;
            let single_precision = matches!(
                dtype,
                DType::F32
                    | DType::U32
                    | DType::I32
                    | DType::U16
                    | DType::I16
                    | DType::U8
                    | DType::I8
            );
            datasets.push(RawDataset {
                values: read_values(&r, &ds, &dname)?,
                name: ds_name,
                single_precision,
            });
        }
        groups.push(RawGroup {
            name,
            attrs,
            datasets,
        });
    }
    Ok(groups)
}

/// Runs a parse of untrusted bytes, turning a parser panic into an error naming the file.
fn guard_parser<T>(
    path: &Path,
    parse: impl FnOnce() -> Result<T, SnapshotError>,
) -> Result<T, SnapshotError> {
    // hdf5-pure did not panic on any truncation or byte corruption tried, but a
    // parser of untrusted input panicking must not take the simulation down.
    // The hook is not silenced: the panic message on stderr helps a bug report.
    match panic::catch_unwind(AssertUnwindSafe(parse)) {
        Ok(result) => result,
        Err(payload) => {
            let message = payload
                .downcast_ref::<&str>()
                .map(|s| s.to_string())
                .or_else(|| payload.downcast_ref::<String>().cloned())
                .unwrap_or_default();
            Err(SnapshotError::ParserPanic {
                path: path.to_path_buf(),
                message,
            })
        }
    }
}

/// Temporary name beside `path`: `<file name>.tmp`.
fn temp_path(path: &Path) -> Option<PathBuf> {
    let mut name = path.file_name()?.to_os_string();
    name.push(".tmp");
    Some(path.with_file_name(name))
}

/// Writes through `fill` (given the file and its path; an error names the object it was
/// writing) to a temporary file, then renames it over `path`.
fn write_atomically(
    path: &Path,
    fill: impl FnOnce(&mut fs::File, &Path) -> Result<(), (hdf5_pure::Error, String)>,
) -> Result<(), SnapshotError> {
    let io_err = |p: &Path, action: &str, source| SnapshotError::Io {
        path: p.to_path_buf(),
        action: action.into(),
        source,
    };
    let tmp = temp_path(path).ok_or_else(|| SnapshotError::Unwritable {
        path: path.to_path_buf(),
        object: "file".into(),
        reason: "the path has no file name".into(),
    })?;
    let mut file = fs::OpenOptions::new()
        .write(true)
        .create(true)
        .truncate(true)
        .open(&tmp)
        .map_err(|e| io_err(&tmp, "creating the temporary file", e))?;
    let result = (|| {
        fill(&mut file, &tmp).map_err(|(source, object)| match source {
            hdf5_pure::Error::Io(e) => io_err(&tmp, "writing the temporary file", e),
            source => SnapshotError::Hdf5 {
                path: path.to_path_buf(),
                object,
                source,
            },
        })?;
        file.flush()
            .map_err(|e| io_err(&tmp, "writing the temporary file", e))?;
        file.sync_all()
            .map_err(|e| io_err(&tmp, "syncing the temporary file", e))?;
        drop(file);
        fs::rename(&tmp, path).map_err(|e| {
            io_err(
                path,
                &format!("renaming {} over the file", tmp.display()),
                e,
            )
        })
    })();
    if let Err(e) = result {
        // Best effort: the write already failed, and that error is the one to report.
        let _ = fs::remove_file(&tmp);
        return Err(e);
    }
    sync_parent_dir(path)
}

/// Syncs the folder holding `path` so the rename survives a crash.
#[cfg(unix)]
fn sync_parent_dir(path: &Path) -> Result<(), SnapshotError> {
    let dir = match path.parent() {
        Some(d) if !d.as_os_str().is_empty() => d,
        _ => Path::new("."),
    };
    fs::File::open(dir)
        .and_then(|d| d.sync_all())
        .map_err(|source| SnapshotError::Io {
            path: dir.to_path_buf(),
            action: "syncing the folder after renaming the snapshot into it".into(),
            source,
        })
}

/// Folders cannot be opened for syncing here; the rename itself is atomic.
#[cfg(not(unix))]
fn sync_parent_dir(_path: &Path) -> Result<(), SnapshotError> {
    Ok(())
}

/// A fixed-length string attribute: ASCII where possible (h5py reads both as `bytes`).
fn string_attr(s: &str) -> AttrValue {
    if s.is_ascii() {
        AttrValue::AsciiString(s.to_string())
    } else {
        AttrValue::String(s.to_string())
    }
}

fn string_array_attr(v: Vec<String>) -> AttrValue {
    if v.iter().all(|s| s.is_ascii()) {
        AttrValue::AsciiStringArray(v)
    } else {
        AttrValue::StringArray(v)
    }
}

/// SWIFT stores scalars as 1-element arrays; readers index them with `[0]`.
fn f64_1(x: f64) -> AttrValue {
    AttrValue::F64Array(vec![x])
}

fn i32_1(x: i32) -> AttrValue {
    AttrValue::I32Array(vec![x])
}

/// SWIFT's "Expression for physical CGS units", e.g. `U_M U_L^-3.0000  [ g cm^-3.0000 ]`.
fn cgs_expression(units: &UnitExponents) -> String {
    let exps = units.as_array();
    if exps.iter().all(|&e| e == 0.0) {
        return "[ - ] ".into();
    }
    let term = |symbol: &str, e: f64| {
        if e == 1.0 {
            format!("{symbol} ")
        } else {
            format!("{symbol}^{e:7.4} ")
        }
    };
    let internal = ["U_M", "U_L", "U_t", "U_I", "U_T"];
    let cgs = ["g", "cm", "s", "A", "K"];
    let mut out = String::new();
    for (i, &e) in exps.iter().enumerate() {
        if e != 0.0 {
            out.push_str(&term(internal[i], e));
        }
    }
    out.push_str(" [ ");
    for (i, &e) in exps.iter().enumerate() {
        if e != 0.0 {
            out.push_str(&term(cgs[i], e));
        }
    }
    out.push(']');
    out
}

/// Checks what HDF5 or this layout cannot store faithfully, before any byte is written.
fn validate(
    path: &Path,
    snap: &Snapshot,
    groups: &[GroupSource<'_>],
) -> Result<Vec<u64>, SnapshotError> {
    let unwritable = |object: String, reason: String| SnapshotError::Unwritable {
        path: path.to_path_buf(),
        object,
        reason,
    };
    let check_str = |object: &str, s: &str| {
        if s.contains('\0') {
            Err(unwritable(object.into(), "contains a NUL byte".into()))
        } else {
            Ok(())
        }
    };
    let h = &snap.header;
    check_str("header run_name", &h.run_name)?;
    check_str("header code_name", &h.code_name)?;
    check_str("header code_version", &h.code_version)?;
    check_str("header kernel_name", &h.kernel_name)?;
    if i32::try_from(h.dimension).is_err() {
        return Err(unwritable(
            "header dimension".into(),
            format!("{} does not fit a 32-bit integer", h.dimension),
        ));
    }

    let mut counts = vec![0u64; NUM_PART_TYPES];
    let mut previous: Option<usize> = None;
    for group in groups {
        let gname = format!("/PartType{}", group.part_type);
        if group.part_type >= NUM_PART_TYPES {
            return Err(unwritable(
                gname,
                format!("particle type must be below {NUM_PART_TYPES}"),
            ));
        }
        if previous.is_some_and(|p| p >= group.part_type) {
            return Err(unwritable(
                gname,
                "groups must be in strictly increasing part_type order".into(),
            ));
        }
        previous = Some(group.part_type);
        let mut names = HashSet::new();
        let mut n: Option<usize> = None;
        for ds in &group.datasets {
            let dname = format!("{gname}/{}", ds.name);
            if ds.name.is_empty() || ds.name == "." || ds.name.contains('/') {
                return Err(unwritable(
                    dname,
                    "a dataset name must be non-empty, not \".\" and hold no '/'".into(),
                ));
            }
            check_str(&dname, &ds.name)?;
            check_str(&format!("description of {dname}"), &ds.description)?;
            if !names.insert(ds.name.as_str()) {
                return Err(unwritable(dname, "duplicate dataset name".into()));
            }
            let len = ds.len;
            match n {
                Some(n) if n != len => {
                    return Err(unwritable(
                        dname,
                        format!("has {len} particles where the group's other datasets have {n}"),
                    ))
                }
                _ => n = Some(len),
            }
        }
        counts[group.part_type] = n.unwrap_or(0) as u64;
    }

    let mut keys = HashSet::new();
    for (key, value) in &snap.parameters {
        let object = format!("parameter \"{key}\"");
        if key.is_empty() {
            return Err(unwritable(object, "empty key".into()));
        }
        check_str(&object, key)?;
        check_str(&object, value)?;
        if !keys.insert(key.as_str()) {
            return Err(unwritable(object, "duplicate key".into()));
        }
    }
    Ok(counts)
}

/// Builds the whole file in an hdf5-pure builder (nothing is written yet).
/// Datasets of `min_in_place` bytes or more get zeros, for [`fill_in_place`].
fn build_file(
    path: &Path,
    snap: &Snapshot,
    groups: &[GroupSource<'_>],
    min_in_place: usize,
) -> Result<FileBuilder, SnapshotError> {
    let counts = validate(path, snap, groups)?;
    let h = &snap.header;
    let u = &snap.units;
    let dimension = h.dimension as i32; // checked by `validate`
    let mut b = FileBuilder::new();

    let mut header = b.create_group("Header");
    header.set_attr("BoxSize", AttrValue::F64Array(h.box_size.to_vec()));
    header.set_attr("Time", f64_1(h.time));
    header.set_attr("Redshift", f64_1(0.0));
    header.set_attr("Scale-factor", f64_1(1.0));
    // Fixed-length, not variable-length: yt calls `.decode()` on it and picks
    // its SWIFT frontend only for "SWIFT".
    header.set_attr("Code", AttrValue::AsciiString(SWIFT_CODE.into()));
    header.set_attr("RunName", string_attr(&h.run_name));
    header.set_attr("Dimension", i32_1(dimension));
    header.set_attr("Periodic", i32_1(i32::from(h.periodic)));
    header.set_attr("Shift", AttrValue::F64Array(h.coordinate_offset.to_vec()));
    // As SWIFT: ThisFile/TotalNumberOfParticles are long long, Total and
    // HighWord the unsigned low and high 32-bit words.
    let signed: Vec<i64> = counts.iter().map(|&c| c as i64).collect();
    header.set_attr("NumPart_ThisFile", AttrValue::I64Array(signed.clone()));
    header.set_attr(
        "NumPart_Total",
        AttrValue::U32Array(counts.iter().map(|&c| c as u32).collect()),
    );
    header.set_attr(
        "NumPart_Total_HighWord",
        AttrValue::U32Array(counts.iter().map(|&c| (c >> 32) as u32).collect()),
    );
    header.set_attr("TotalNumberOfParticles", AttrValue::I64Array(signed));
    // Masses are per particle, so the tables are zero.
    header.set_attr("MassTable", AttrValue::F64Array(vec![0.0; NUM_PART_TYPES]));
    header.set_attr(
        "InitialMassTable",
        AttrValue::F64Array(vec![0.0; NUM_PART_TYPES]),
    );
    header.set_attr(
        "Flag_Entropy_ICs",
        AttrValue::I32Array(vec![0; NUM_PART_TYPES]),
    );
    let mut can_have = vec![0i32; NUM_PART_TYPES];
    for g in groups {
        can_have[g.part_type] = 1;
    }
    header.set_attr("CanHaveTypes", AttrValue::I32Array(can_have));
    header.set_attr("NumFilesPerSnapshot", i32_1(1));
    header.set_attr("ThisFile", i32_1(0));
    header.set_attr("Virtual", i32_1(0));
    header.set_attr("OutputType", AttrValue::AsciiString("FullVolume".into()));
    header.set_attr("SelectOutput", AttrValue::AsciiString("Default".into()));
    b.add_group(header.finish());

    for name in ["Units", "InternalCodeUnits"] {
        let mut g = b.create_group(name);
        let values = [u.mass_cgs, u.length_cgs, u.time_cgs, 1.0, 1.0];
        for (attr, v) in UNIT_SYSTEM_ATTRS.iter().zip(values) {
            g.set_attr(attr, f64_1(v));
        }
        b.add_group(g.finish());
    }

    // What SWIFT writes for a run without cosmology (swiftsimio reads the group).
    let mut cosmo = b.create_group("Cosmology");
    cosmo.set_attr("Cosmological run", i32_1(0));
    for (name, v) in [
        ("a_beg", 1.0),
        ("a_end", 1.0),
        ("h", 1.0),
        ("H0 [internal units]", 0.0),
        ("H [internal units]", 0.0),
        ("Omega_m", 0.0),
        ("Omega_cdm", 0.0),
        ("Omega_b", 0.0),
        ("Omega_r", 0.0),
        ("Omega_k", 0.0),
        ("Omega_lambda", 0.0),
        ("Omega_nu_0", 0.0),
        ("N_eff", 0.0),
        ("N_nu", 0.0),
        ("T_CMB_0 [K]", 0.0),
        ("w_0", -1.0),
        ("w_a", 0.0),
        ("Redshift", 0.0),
        ("Scale-factor", 1.0),
    ] {
        cosmo.set_attr(name, f64_1(v));
    }
    b.add_group(cosmo.finish());

    let mut policy = b.create_group("Policy");
    // Sinks are SWIFT's PartType3 (src/part_type.h).
    let sinks = i32::from(groups.iter().any(|g| g.part_type == 3));
    for (name, on) in [
        ("hydro", 1),
        ("self gravity", 0),
        ("external gravity", 0),
        ("cosmological integration", 0),
        ("cooling", 0),
        ("star formation", 0),
        ("feedback", 0),
        ("black holes", 0),
        ("sinks", sinks),
        ("rt", 0),
    ] {
        policy.set_attr(name, i32_1(on));
    }
    b.add_group(policy.finish());

    let mut hydro = b.create_group("HydroScheme");
    hydro.set_attr("Kernel function", string_attr(&h.kernel_name));
    hydro.set_attr("Adiabatic index", f64_1(h.gamma));
    hydro.set_attr("Dimension", i32_1(dimension));
    b.add_group(hydro.finish());
    for name in ["GravityScheme", "SubgridScheme"] {
        let g = b.create_group(name);
        b.add_group(g.finish());
    }

    let mut params = b.create_group("Parameters");
    for (key, value) in &snap.parameters {
        params.set_attr(key, string_attr(value));
    }
    if !snap.parameters.iter().any(|(k, _)| k == PERIODIC_PARAMETER) {
        // yt reads periodicity only from here, as `int(...)`.
        let flag = if h.periodic { "1" } else { "0" };
        params.set_attr(PERIODIC_PARAMETER, string_attr(flag));
    }
    b.add_group(params.finish());

    let mut code = b.create_group("Code");
    code.set_attr("Code", string_attr(&h.code_name));
    code.set_attr("Code Version", string_attr(&h.code_version));
    // Attributes come back unordered; this list restores the order (and leaves
    // out the periodicity key added above for yt).
    code.set_attr(
        PARAMETER_ORDER_ATTR,
        string_array_attr(snap.parameters.iter().map(|(k, _)| k.clone()).collect()),
    );
    b.add_group(code.finish());

    for group in groups {
        let mut g = b.create_group(&format!("PartType{}", group.part_type));
        add_datasets(&mut g, &group.datasets, u, min_in_place);
        b.add_group(g.finish());
    }
    Ok(b)
}

fn add_datasets(
    g: &mut GroupBuilder,
    datasets: &[DatasetSource<'_>],
    units: &UnitSystem,
    min_in_place: usize,
) {
    g.set_attr(
        DATASET_ORDER_ATTR,
        string_array_attr(datasets.iter().map(|d| d.name.clone()).collect()),
    );
    for ds in datasets {
        let d = g.create_dataset(&ds.name);
        if in_place(ds, min_in_place) {
            // Zeros in the layout of the values, filled in later (`fill_in_place`).
            let (kind, n) = (ds.values.kind(), ds.len as u64);
            let zeros = vec![0u8; ds.len * kind.width()];
            match kind {
                ValueKind::F64 => d.with_raw_data(hdf5_pure::make_f64_type(), zeros, n),
                ValueKind::F64x3 => d
                    .with_raw_data(hdf5_pure::make_f64_type(), zeros, 3 * n)
                    .with_shape(&[n, 3]),
                ValueKind::U64 => d.with_raw_data(hdf5_pure::make_u64_type(), zeros, n),
            };
            set_dataset_attrs(d, ds, units);
            continue;
        }
        // The builder copies the values: a made dataset is dropped once it is in.
        let values = ds.values.get();
        match &*values {
            DatasetValues::F64(v) => {
                d.with_f64_data(v);
            }
            DatasetValues::F64x3(v) => {
                let flat: Vec<f64> = v.iter().flatten().copied().collect();
                d.with_f64_data(&flat).with_shape(&[v.len() as u64, 3]);
            }
            DatasetValues::U64(v) => {
                d.with_u64_data(v);
            }
        }
        set_dataset_attrs(d, ds, units);
    }
}

fn set_dataset_attrs(
    d: &mut hdf5_pure::DatasetBuilder,
    ds: &DatasetSource<'_>,
    units: &UnitSystem,
) {
    {
        for (attr, e) in UNIT_EXPONENT_ATTRS.iter().zip(ds.units.as_array()) {
            d.set_attr(attr, f64_1(e));
        }
        d.set_attr("h-scale exponent", f64_1(0.0));
        d.set_attr("a-scale exponent", f64_1(0.0));
        let factor = units.conversion_to_cgs(&ds.units);
        d.set_attr(CONVERSION_ATTR, f64_1(factor));
        d.set_attr(PHYSICAL_CONVERSION_ATTR, f64_1(factor));
        d.set_attr(
            "Expression for physical CGS units",
            string_attr(&cgs_expression(&ds.units)),
        );
        d.set_attr("Description", string_attr(&ds.description));
        // Non-cosmological: a = 1, so comoving and physical values coincide.
        d.set_attr("Value stored as physical", i32_1(0));
        d.set_attr("Property can be converted to comoving", i32_1(1));
        d.set_attr(
            "Lossy compression filter",
            AttrValue::AsciiString("None".into()),
        );
    }
}

// ---------------------------------------------------------------------------
// Reading
// ---------------------------------------------------------------------------

/// Context for error messages while parsing one file.
struct Reader<'a> {
    path: &'a Path,
    file: hdf5_pure::File,
}

type Attrs = HashMap<String, AttrValue>;

impl Reader<'_> {
    fn hdf5(&self, object: &str, source: hdf5_pure::Error) -> SnapshotError {
        SnapshotError::Hdf5 {
            path: self.path.to_path_buf(),
            object: object.into(),
            source,
        }
    }

    fn missing(&self, what: String) -> SnapshotError {
        SnapshotError::Missing {
            path: self.path.to_path_buf(),
            what,
        }
    }

    fn invalid(&self, object: String, reason: impl Into<String>) -> SnapshotError {
        SnapshotError::Invalid {
            path: self.path.to_path_buf(),
            object,
            reason: reason.into(),
        }
    }

    fn root_groups(&self) -> Result<Vec<String>, SnapshotError> {
        self.file.root().groups().map_err(|e| self.hdf5("/", e))
    }

    /// Attributes of the root-level group `name`, or a Missing error naming it.
    fn group_attrs(&self, roots: &[String], name: &str) -> Result<Attrs, SnapshotError> {
        if !roots.iter().any(|g| g == name) {
            return Err(self.missing(format!("group /{name}")));
        }
        let object = format!("/{name}");
        self.file
            .group(name)
            .and_then(|g| g.attrs())
            .map_err(|e| self.hdf5(&object, e))
    }

    fn attr<'v>(
        &self,
        attrs: &'v Attrs,
        object: &str,
        name: &str,
    ) -> Result<&'v AttrValue, SnapshotError> {
        attrs
            .get(name)
            .ok_or_else(|| self.missing(format!("attribute \"{name}\" of {object}")))
    }

    fn f64s(
        &self,
        attrs: &Attrs,
        object: &str,
        name: &str,
        len: usize,
    ) -> Result<Vec<f64>, SnapshotError> {
        let v = self.attr(attrs, object, name)?;
        match v.to_f64s() {
            Some(x) if x.len() == len => Ok(x),
            _ => Err(self.invalid(
                format!("attribute \"{name}\" of {object}"),
                format!("expected {len} floating-point value(s), found {v:?}"),
            )),
        }
    }

    fn f64(&self, attrs: &Attrs, object: &str, name: &str) -> Result<f64, SnapshotError> {
        Ok(self.f64s(attrs, object, name, 1)?[0])
    }

    fn i64s(&self, attrs: &Attrs, object: &str, name: &str) -> Result<Vec<i64>, SnapshotError> {
        let v = self.attr(attrs, object, name)?;
        v.to_i64s().ok_or_else(|| {
            self.invalid(
                format!("attribute \"{name}\" of {object}"),
                format!("expected integers, found {v:?}"),
            )
        })
    }

    fn i64(&self, attrs: &Attrs, object: &str, name: &str) -> Result<i64, SnapshotError> {
        let v = self.i64s(attrs, object, name)?;
        match v[..] {
            [x] => Ok(x),
            _ => Err(self.invalid(
                format!("attribute \"{name}\" of {object}"),
                format!("expected one integer, found {}", v.len()),
            )),
        }
    }

    fn string(&self, attrs: &Attrs, object: &str, name: &str) -> Result<String, SnapshotError> {
        let v = self.attr(attrs, object, name)?;
        v.as_str().map(str::to_string).ok_or_else(|| {
            self.invalid(
                format!("attribute \"{name}\" of {object}"),
                format!("expected a string, found {v:?}"),
            )
        })
    }

    fn strings(
        &self,
        attrs: &Attrs,
        object: &str,
        name: &str,
    ) -> Result<Option<Vec<String>>, SnapshotError> {
        match attrs.get(name) {
            None => Ok(None),
            Some(v) => v.as_strings().map(|s| Some(s.to_vec())).ok_or_else(|| {
                self.invalid(
                    format!("attribute \"{name}\" of {object}"),
                    format!("expected strings, found {v:?}"),
                )
            }),
        }
    }
}

/// Opens the file as HDF5 and refuses a truncated one. Streaming: datasets are read from
/// the file when asked for, so reading a snapshot does not hold the whole file in memory
/// beside the arrays read from it.
fn open_checked(path: &Path) -> Result<hdf5_pure::File, SnapshotError> {
    let io = |source| SnapshotError::Io {
        path: path.to_path_buf(),
        action: "reading the file".into(),
        source,
    };
    let meta = fs::metadata(path).map_err(io)?;
    if meta.is_dir() {
        return Err(io(std::io::ErrorKind::IsADirectory.into()));
    }
    let len = meta.len();
    let file = hdf5_pure::File::open_streaming(path).map_err(|source| SnapshotError::Hdf5 {
        path: path.to_path_buf(),
        object: "file".into(),
        source,
    })?;
    // A cut that spares every object read would otherwise go unnoticed.
    let sb = file.superblock();
    let end = sb.base_address.get().saturating_add(sb.eof_address);
    if len < end {
        return Err(SnapshotError::Invalid {
            path: path.to_path_buf(),
            object: "file".into(),
            reason: format!("truncated: {len} bytes where the superblock records {end}"),
        });
    }
    Ok(file)
}

fn parse_snapshot(
    path: &Path,
    keep: &dyn Fn(usize, &str) -> bool,
) -> Result<Snapshot, SnapshotError> {
    let file = open_checked(path)?;
    let r = Reader { path, file };
    let roots = r.root_groups()?;

    let hattrs = r.group_attrs(&roots, "Header")?;
    let ho = "/Header";
    let code = r.string(&hattrs, ho, "Code")?;
    if code != SWIFT_CODE {
        return Err(r.invalid(
            format!("attribute \"Code\" of {ho}"),
            format!("expected \"{SWIFT_CODE}\", found \"{code}\""),
        ));
    }
    let dimension = r.i64(&hattrs, ho, "Dimension")?;
    let dimension = u32::try_from(dimension).map_err(|_| {
        r.invalid(
            format!("attribute \"Dimension\" of {ho}"),
            format!("{dimension} is not a dimension"),
        )
    })?;
    let box_size = r.f64s(&hattrs, ho, "BoxSize", 3)?;
    let shift = match hattrs.get("Shift") {
        Some(_) => r.f64s(&hattrs, ho, "Shift", 3)?,
        None => vec![0.0; 3], // SWIFT omits it when nothing was shifted
    };
    let num_part = r.i64s(&hattrs, ho, "NumPart_ThisFile")?;

    let uattrs = r.group_attrs(&roots, "Units")?;
    let uo = "/Units";
    let units = UnitSystem {
        mass_cgs: r.f64(&uattrs, uo, UNIT_SYSTEM_ATTRS[0])?,
        length_cgs: r.f64(&uattrs, uo, UNIT_SYSTEM_ATTRS[1])?,
        time_cgs: r.f64(&uattrs, uo, UNIT_SYSTEM_ATTRS[2])?,
    };

    let pattrs = r.group_attrs(&roots, "Parameters")?;
    let periodic = match hattrs.get("Periodic") {
        Some(_) => r.i64(&hattrs, ho, "Periodic")? != 0,
        // SWIFT keeps it only among the parameters.
        None => {
            let p = r.string(&pattrs, "/Parameters", PERIODIC_PARAMETER)?;
            match p.trim() {
                "1" | "true" | "True" | "yes" => true,
                "0" | "false" | "False" | "no" => false,
                other => {
                    return Err(r.invalid(
                        format!("attribute \"{PERIODIC_PARAMETER}\" of /Parameters"),
                        format!("\"{other}\" is not a boolean"),
                    ))
                }
            }
        }
    };

    let cattrs = r.group_attrs(&roots, "Code")?;
    let co = "/Code";
    let key_order = match r.strings(&cattrs, co, PARAMETER_ORDER_ATTR)? {
        Some(keys) => keys,
        None => {
            // Not written by Jeans: take every parameter, in a stable order.
            let mut keys: Vec<String> = pattrs.keys().cloned().collect();
            keys.sort();
            keys
        }
    };
    let mut parameters = Vec::with_capacity(key_order.len());
    for key in key_order {
        let value = r.string(&pattrs, "/Parameters", &key)?;
        parameters.push((key, value));
    }

    let sattrs = r.group_attrs(&roots, "HydroScheme")?;
    let so = "/HydroScheme";
    let header = Header {
        time: r.f64(&hattrs, ho, "Time")?,
        box_size: [box_size[0], box_size[1], box_size[2]],
        periodic,
        dimension,
        run_name: r.string(&hattrs, ho, "RunName")?,
        code_name: r.string(&cattrs, co, "Code")?,
        code_version: r.string(&cattrs, co, "Code Version")?,
        coordinate_offset: [shift[0], shift[1], shift[2]],
        kernel_name: r.string(&sattrs, so, "Kernel function")?,
        gamma: r.f64(&sattrs, so, "Adiabatic index")?,
    };

    // Particle groups, by type number.
    let mut types: Vec<usize> = roots
        .iter()
        .filter_map(|g| g.strip_prefix("PartType")?.parse().ok())
        .collect();
    types.sort_unstable();
    for (t, &n) in num_part.iter().enumerate() {
        if n > 0 && !types.contains(&t) {
            return Err(r.missing(format!(
                "group /PartType{t} (Header NumPart_ThisFile[{t}] = {n})"
            )));
        }
    }
    let mut groups = Vec::with_capacity(types.len());
    for t in types {
        let count = num_part.get(t).copied().ok_or_else(|| {
            r.invalid(
                format!("attribute \"NumPart_ThisFile\" of {ho}"),
                format!("has no entry for particle type {t}"),
            )
        })?;
        groups.push(read_group(&r, t, count, keep)?);
    }

    Ok(Snapshot {
        header,
        units,
        groups,
        parameters,
    })
}

fn read_group(
    r: &Reader,
    part_type: usize,
    count: i64,
    keep: &dyn Fn(usize, &str) -> bool,
) -> Result<ParticleGroup, SnapshotError> {
    let gname = format!("/PartType{part_type}");
    let group = r.file.group(&gname[1..]).map_err(|e| r.hdf5(&gname, e))?;
    let gattrs = group.attrs().map_err(|e| r.hdf5(&gname, e))?;
    let present = group.datasets().map_err(|e| r.hdf5(&gname, e))?;
    let names = match r.strings(&gattrs, &gname, DATASET_ORDER_ATTR)? {
        Some(order) => {
            // Listed datasets are required; any extra (added by hand) follow by name.
            let mut extra: Vec<String> = present
                .iter()
                .filter(|p| !order.contains(p))
                .cloned()
                .collect();
            extra.sort();
            order.into_iter().chain(extra).collect()
        }
        None => {
            let mut p = present.clone();
            p.sort();
            p
        }
    };
    let mut datasets = Vec::with_capacity(names.len());
    for name in names {
        let dname = format!("{gname}/{name}");
        if !present.contains(&name) {
            return Err(r.missing(format!("dataset {dname}")));
        }
        if !keep(part_type, &name) {
            continue;
        }
        let ds = group.dataset(&name).map_err(|e| r.hdf5(&dname, e))?;
        let values = read_values(r, &ds, &dname)?;
        if values.len() as u64 != count as u64 {
            return Err(r.invalid(
                dname,
                format!(
                    "has {} particles where Header NumPart_ThisFile[{part_type}] = {count}",
                    values.len()
                ),
            ));
        }
        let attrs = ds.attrs().map_err(|e| r.hdf5(&dname, e))?;
        let mut exps = [0.0; 5];
        for (e, attr) in exps.iter_mut().zip(UNIT_EXPONENT_ATTRS) {
            *e = r.f64(&attrs, &dname, attr)?;
        }
        datasets.push(Dataset {
            description: r.string(&attrs, &dname, "Description")?,
            name,
            values,
            units: UnitExponents::from_array(exps),
        });
    }
    Ok(ParticleGroup {
        part_type,
        datasets,
    })
}

fn read_values(
    r: &Reader,
    ds: &hdf5_pure::Dataset,
    dname: &str,
) -> Result<DatasetValues, SnapshotError> {
    let hdf5 = |e| r.hdf5(dname, e);
    let shape = ds.shape().map_err(hdf5)?;
    let dtype = ds.dtype().map_err(hdf5)?;
    let float = matches!(dtype, DType::F64 | DType::F32);
    let signed = matches!(dtype, DType::I8 | DType::I16 | DType::I32 | DType::I64);
    let unsigned = matches!(dtype, DType::U8 | DType::U16 | DType::U32 | DType::U64);
    match shape[..] {
        [_] if float => Ok(DatasetValues::F64(ds.read_f64().map_err(hdf5)?)),
        [n, 3] if float => {
            let flat = ds.read_f64().map_err(hdf5)?;
            if flat.len() as u64 != n.saturating_mul(3) {
                return Err(r.invalid(dname.into(), "fewer values than its shape"));
            }
            Ok(DatasetValues::F64x3(
                flat.chunks_exact(3).map(|c| [c[0], c[1], c[2]]).collect(),
            ))
        }
        [_] if unsigned => Ok(DatasetValues::U64(ds.read_u64().map_err(hdf5)?)),
        [_] if signed => {
            let v = ds.read_i64().map_err(hdf5)?;
            let v: Result<Vec<u64>, _> = v.into_iter().map(u64::try_from).collect();
            v.map(DatasetValues::U64)
                .map_err(|_| r.invalid(dname.into(), "negative integer where IDs are expected"))
        }
        _ => Err(r.invalid(
            dname.into(),
            format!("unsupported dataset of type {dtype} and shape {shape:?}"),
        )),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A scratch folder of its own for each test, removed on drop.
    struct TempDir(PathBuf);

    impl TempDir {
        fn new(tag: &str) -> Self {
            let dir = std::env::temp_dir()
                .join(format!("jeans-hdf5-snapshot-{tag}-{}", std::process::id()));
            let _ = fs::remove_dir_all(&dir);
            fs::create_dir_all(&dir).unwrap();
            Self(dir)
        }
    }

    impl Drop for TempDir {
        fn drop(&mut self) {
            let _ = fs::remove_dir_all(&self.0);
        }
    }

    /// Deterministic pseudo-random doubles over many magnitudes (xorshift64*).
    struct Rng(u64);

    impl Rng {
        fn next_u64(&mut self) -> u64 {
            self.0 ^= self.0 >> 12;
            self.0 ^= self.0 << 25;
            self.0 ^= self.0 >> 27;
            self.0.wrapping_mul(0x2545_F491_4F6C_DD1D)
        }

        fn f64(&mut self) -> f64 {
            loop {
                // Random bit patterns: every exponent, subnormals, -0.0, infinities.
                let x = f64::from_bits(self.next_u64());
                if !x.is_nan() {
                    return x;
                }
            }
        }
    }

    fn sample_snapshot() -> Snapshot {
        let mut rng = Rng(0x9E37_79B9_7F4A_7C15);
        let n_gas = 37;
        let n_dm = 11;
        let vec3 = |rng: &mut Rng, n: usize| -> Vec<[f64; 3]> {
            (0..n).map(|_| [rng.f64(), rng.f64(), rng.f64()]).collect()
        };
        let scalars = |rng: &mut Rng, n: usize| -> Vec<f64> { (0..n).map(|_| rng.f64()).collect() };
        let length = UnitExponents {
            length: 1.0,
            ..Default::default()
        };
        let velocity = UnitExponents {
            length: 1.0,
            time: -1.0,
            ..Default::default()
        };
        let mass = UnitExponents {
            mass: 1.0,
            ..Default::default()
        };
        let gas = ParticleGroup {
            part_type: 0,
            datasets: vec![
                Dataset {
                    name: "Coordinates".into(),
                    values: DatasetValues::F64x3(vec3(&mut rng, n_gas)),
                    units: length,
                    description: "Co-moving positions of the particles".into(),
                },
                Dataset {
                    name: "Velocities".into(),
                    values: DatasetValues::F64x3(vec3(&mut rng, n_gas)),
                    units: velocity,
                    description: "Peculiar velocities".into(),
                },
                Dataset {
                    name: "Masses".into(),
                    values: DatasetValues::F64(scalars(&mut rng, n_gas)),
                    units: mass,
                    description: "Masses of the particles".into(),
                },
                Dataset {
                    name: "InternalEnergies".into(),
                    values: DatasetValues::F64(scalars(&mut rng, n_gas)),
                    units: UnitExponents {
                        length: 2.0,
                        time: -2.0,
                        ..Default::default()
                    },
                    description: "Specific internal energies (ünïcode)".into(),
                },
                Dataset {
                    name: "ParticleIDs".into(),
                    values: DatasetValues::U64(
                        (0..n_gas as u64)
                            .map(|i| i.wrapping_mul(0x1234_5678_9ABC_DEF1) | (1 << 63))
                            .collect(),
                    ),
                    units: UnitExponents::default(),
                    description: "Unique IDs".into(),
                },
            ],
        };
        let dm = ParticleGroup {
            part_type: 1,
            datasets: vec![
                Dataset {
                    name: "Masses".into(),
                    values: DatasetValues::F64(scalars(&mut rng, n_dm)),
                    units: mass,
                    description: String::new(),
                },
                Dataset {
                    name: "Coordinates".into(),
                    values: DatasetValues::F64x3(vec3(&mut rng, n_dm)),
                    units: UnitExponents {
                        mass: 0.5,
                        length: -1.25,
                        time: 3.0,
                        current: 1.0,
                        temperature: -1.0,
                    },
                    description: "Positions".into(),
                },
                Dataset {
                    name: "ParticleIDs".into(),
                    values: DatasetValues::U64(vec![u64::MAX, 0, 1, 2, 3, 4, 5, 6, 7, 8, 9]),
                    units: UnitExponents::default(),
                    description: "IDs".into(),
                },
            ],
        };
        let mut parameters = vec![
            ("Hydro:CFL_condition".to_string(), "0.1".to_string()),
            ("TimeIntegration:time_end".to_string(), "1e-2".to_string()),
            ("Snapshots:basename".to_string(), "jeans_ünï".to_string()),
            ("Empty:value".to_string(), String::new()),
            (
                "A:key with spaces/and slash".to_string(),
                "  padded value  ".to_string(),
            ),
        ];
        // Many parameters: more attributes than fit a small object header.
        for i in 0..300 {
            parameters.push((format!("Many:key_{i:03}"), format!("{}", i * 7)));
        }
        Snapshot {
            header: Header {
                time: 0.123_456_789_012_345_67,
                box_size: [1.0, 2.5, 1e-300],
                periodic: false,
                dimension: 3,
                run_name: "Jeans instability test".into(),
                code_name: "Jeans".into(),
                code_version: "0.1.0 (abc123)".into(),
                coordinate_offset: [0.5, -0.25, std::f64::consts::PI],
                kernel_name: "Wendland C2".into(),
                gamma: 5.0 / 3.0,
            },
            units: UnitSystem {
                mass_cgs: 1.988_41e43,
                length_cgs: 3.085_677_581_491_367e24,
                time_cgs: 3.085_677_581_491_367e19,
            },
            groups: vec![gas, dm],
            parameters,
        }
    }

    #[test]
    fn round_trip_is_exact() {
        let dir = TempDir::new("roundtrip");
        let path = dir.0.join("snap_0000.hdf5");
        let snap = sample_snapshot();
        write_snapshot(&path, &snap).unwrap();
        let back = read_snapshot(&path).unwrap();
        // Compare bit patterns too: `==` treats -0.0 and 0.0 alike.
        assert_eq!(format!("{back:?}"), format!("{snap:?}"));
        assert_eq!(back, snap);
        for (a, b) in back.groups.iter().zip(&snap.groups) {
            for (da, db) in a.datasets.iter().zip(&b.datasets) {
                if let (DatasetValues::F64(x), DatasetValues::F64(y)) = (&da.values, &db.values) {
                    assert!(x.iter().zip(y).all(|(p, q)| p.to_bits() == q.to_bits()));
                }
            }
        }
        assert!(!temp_path(&path).unwrap().exists());
    }

    /// The datasets written in place after the builder's layout give the bytes of the file
    /// whose builder held every value, for any threshold (every non-empty dataset in place,
    /// some, none), and large gas datasets as a run writes them.
    #[test]
    fn in_place_values_give_the_same_bytes() {
        let dir = TempDir::new("inplace");
        let mut snap = sample_snapshot();
        let n = 20_000;
        snap.groups[0].datasets = vec![
            Dataset {
                name: "Coordinates".into(),
                values: DatasetValues::F64x3((0..n).map(|i| [i as f64, -0.5, 1e-300]).collect()),
                units: UnitExponents::default(),
                description: "positions".into(),
            },
            Dataset {
                name: "Masses".into(),
                values: DatasetValues::F64((0..n).map(|i| 1.0 / (1 + i) as f64).collect()),
                units: UnitExponents::default(),
                description: "masses".into(),
            },
            Dataset {
                name: "ParticleIDs".into(),
                values: DatasetValues::U64((0..n as u64).rev().collect()),
                units: UnitExponents::default(),
                description: "IDs".into(),
            },
        ];
        let write = |name: &str, min: usize| {
            let path = dir.0.join(name);
            let groups = sources(&snap);
            let b = build_file(&path, &snap, &groups, min).unwrap();
            write_atomically(&path, |file, tmp| {
                b.finish_to(&mut *file).map_err(|e| (e, "file".into()))?;
                fill_in_place(file, tmp, &groups, min)
            })
            .unwrap();
            fs::read(&path).unwrap()
        };
        let held = write("held.hdf5", usize::MAX);
        for min in [1, 1000, IN_PLACE_BYTES] {
            assert!(write("in_place.hdf5", min) == held, "threshold {min}");
        }
        let path = dir.0.join("snap.hdf5");
        write_snapshot(&path, &snap).unwrap();
        assert!(fs::read(&path).unwrap() == held);
        assert_eq!(read_snapshot(&path).unwrap(), snap);
    }

    #[test]
    fn empty_and_periodic_snapshot_round_trips() {
        let dir = TempDir::new("empty");
        let path = dir.0.join("empty.hdf5");
        let mut snap = sample_snapshot();
        snap.groups = vec![ParticleGroup {
            part_type: 4,
            datasets: vec![],
        }];
        snap.parameters.clear();
        snap.header.periodic = true;
        write_snapshot(&path, &snap).unwrap();
        assert_eq!(read_snapshot(&path).unwrap(), snap);
    }

    #[test]
    fn bytes_are_deterministic() {
        let dir = TempDir::new("determinism");
        let a = dir.0.join("a.hdf5");
        let b = dir.0.join("b.hdf5");
        let snap = sample_snapshot();
        write_snapshot(&a, &snap).unwrap();
        write_snapshot(&b, &snap.clone()).unwrap();
        let bytes_a = fs::read(&a).unwrap();
        assert_eq!(bytes_a, fs::read(&b).unwrap());
        // Rewriting in place gives the same bytes again.
        write_snapshot(&a, &snap).unwrap();
        assert_eq!(bytes_a, fs::read(&a).unwrap());
    }

    #[test]
    fn swift_layout_attributes_are_present() {
        let dir = TempDir::new("layout");
        let path = dir.0.join("snap.hdf5");
        write_snapshot(&path, &sample_snapshot()).unwrap();
        let f = hdf5_pure::File::open(&path).unwrap();
        let h = f.group("Header").unwrap().attrs().unwrap();
        // Fixed-length "SWIFT", as yt needs.
        assert_eq!(h["Code"], AttrValue::AsciiString("SWIFT".into()));
        assert_eq!(
            h["Time"],
            AttrValue::F64Array(vec![0.123_456_789_012_345_67])
        );
        assert_eq!(
            h["NumPart_ThisFile"],
            AttrValue::I64Array(vec![37, 11, 0, 0, 0, 0, 0])
        );
        assert_eq!(
            h["NumPart_Total"],
            AttrValue::U32Array(vec![37, 11, 0, 0, 0, 0, 0])
        );
        assert_eq!(h["MassTable"], AttrValue::F64Array(vec![0.0; 7]));
        let p = f.group("Parameters").unwrap().attrs().unwrap();
        assert_eq!(p[PERIODIC_PARAMETER].as_str(), Some("0"));
        let c = f.group("Cosmology").unwrap().attrs().unwrap();
        assert_eq!(c["Cosmological run"], AttrValue::I32Array(vec![0]));
        let d = f.dataset("PartType0/Velocities").unwrap();
        assert_eq!(d.shape().unwrap(), vec![37, 3]);
        let a = d.attrs().unwrap();
        assert_eq!(a["U_L exponent"], AttrValue::F64Array(vec![1.0]));
        assert_eq!(a["U_t exponent"], AttrValue::F64Array(vec![-1.0]));
        let factor = 3.085_677_581_491_367e24 / 3.085_677_581_491_367e19;
        assert_eq!(a[CONVERSION_ATTR], AttrValue::F64Array(vec![factor]));
        assert_eq!(
            a["Expression for physical CGS units"].as_str(),
            Some("U_L U_t^-1.0000  [ cm s^-1.0000 ]")
        );
        let ids = f.dataset("PartType1/ParticleIDs").unwrap();
        assert_eq!(ids.dtype().unwrap(), DType::U64);
    }

    fn assert_err_names(err: &SnapshotError, needles: &[&str]) {
        let msg = err.to_string();
        for n in needles {
            assert!(msg.contains(n), "error {msg:?} does not name {n:?}");
        }
    }

    #[test]
    fn truncated_file_is_an_error_naming_the_path() {
        let dir = TempDir::new("truncated");
        let path = dir.0.join("cut.hdf5");
        write_snapshot(&path, &sample_snapshot()).unwrap();
        let bytes = fs::read(&path).unwrap();
        fs::write(&path, &bytes[..bytes.len() / 2]).unwrap();
        let err = read_snapshot(&path).unwrap_err();
        assert_err_names(&err, &[&path.display().to_string()]);
        // Any cut, even one that spares every object, is noticed.
        for cut in [0, 1, 8, 100, bytes.len() - 1] {
            fs::write(&path, &bytes[..cut]).unwrap();
            let err = read_snapshot(&path).unwrap_err();
            assert_err_names(&err, &[&path.display().to_string()]);
        }
    }

    #[test]
    fn garbage_and_missing_files_are_errors_naming_the_path() {
        let dir = TempDir::new("garbage");
        let path = dir.0.join("garbage.hdf5");
        let mut rng = Rng(42);
        let garbage: Vec<u8> = (0..4096).map(|_| rng.next_u64() as u8).collect();
        fs::write(&path, &garbage).unwrap();
        assert_err_names(&read_snapshot(&path).unwrap_err(), &["garbage.hdf5"]);
        // A valid HDF5 signature followed by garbage.
        let mut fake = b"\x89HDF\r\n\x1a\n".to_vec();
        fake.extend_from_slice(&garbage);
        fs::write(&path, &fake).unwrap();
        assert_err_names(&read_snapshot(&path).unwrap_err(), &["garbage.hdf5"]);
        let absent = dir.0.join("absent.hdf5");
        assert_err_names(&read_snapshot(&absent).unwrap_err(), &["absent.hdf5"]);
    }

    #[test]
    fn corrupted_bytes_never_panic() {
        let dir = TempDir::new("corrupt");
        let path = dir.0.join("c.hdf5");
        let mut snap = sample_snapshot();
        snap.parameters.truncate(3);
        write_snapshot(&path, &snap).unwrap();
        let bytes = fs::read(&path).unwrap();
        let mut rng = Rng(7);
        for _ in 0..300 {
            let mut c = bytes.clone();
            let i = (rng.next_u64() as usize) % c.len();
            c[i] = rng.next_u64() as u8;
            fs::write(&path, &c).unwrap();
            // Either an error or (for a byte no read depends on) a snapshot.
            if let Err(SnapshotError::ParserPanic { .. }) = read_snapshot(&path) {
                panic!("hdf5-pure panicked on a corrupted byte at {i}");
            }
        }
    }

    #[test]
    fn missing_dataset_is_an_error_naming_it() {
        let dir = TempDir::new("missing");
        let path = dir.0.join("m.hdf5");
        write_snapshot(&path, &sample_snapshot()).unwrap();
        let f = hdf5_pure::File::open_rw(&path).unwrap();
        f.root().delete("PartType1/Masses").unwrap();
        f.commit().unwrap();
        f.close().unwrap();
        let err = read_snapshot(&path).unwrap_err();
        assert!(matches!(err, SnapshotError::Missing { .. }), "{err}");
        assert_err_names(&err, &["m.hdf5", "/PartType1/Masses"]);

        let f = hdf5_pure::File::open_rw(&path).unwrap();
        f.root().delete("PartType1").unwrap();
        f.root().delete("Units").unwrap();
        f.commit().unwrap();
        f.close().unwrap();
        assert_err_names(&read_snapshot(&path).unwrap_err(), &["m.hdf5", "/Units"]);
    }

    #[test]
    fn missing_group_and_attribute_are_errors_naming_them() {
        let dir = TempDir::new("missing-group");
        let path = dir.0.join("g.hdf5");
        write_snapshot(&path, &sample_snapshot()).unwrap();
        let f = hdf5_pure::File::open_rw(&path).unwrap();
        f.root().delete("PartType1").unwrap();
        f.commit().unwrap();
        f.close().unwrap();
        // The header still counts 11 particles of type 1.
        assert_err_names(
            &read_snapshot(&path).unwrap_err(),
            &["g.hdf5", "/PartType1"],
        );

        write_snapshot(&path, &sample_snapshot()).unwrap();
        let f = hdf5_pure::File::open_rw(&path).unwrap();
        let mut d = f.dataset("PartType0/Velocities").unwrap();
        d.remove_attr("U_t exponent").unwrap();
        drop(d);
        f.commit().unwrap();
        f.close().unwrap();
        assert_err_names(
            &read_snapshot(&path).unwrap_err(),
            &["g.hdf5", "U_t exponent", "/PartType0/Velocities"],
        );
    }

    #[test]
    fn failed_write_leaves_no_temp_file() {
        let dir = TempDir::new("nodir");
        let path = dir.0.join("does-not-exist").join("snap.hdf5");
        let err = write_snapshot(&path, &sample_snapshot()).unwrap_err();
        assert_err_names(&err, &["does-not-exist"]);
        assert!(!temp_path(&path).unwrap().exists());
        assert_eq!(fs::read_dir(&dir.0).unwrap().count(), 0);
    }

    #[test]
    fn failed_write_leaves_existing_file_intact() {
        let dir = TempDir::new("intact");
        let path = dir.0.join("snap.hdf5");
        let snap = sample_snapshot();
        write_snapshot(&path, &snap).unwrap();
        let before = fs::read(&path).unwrap();

        // Refused before any byte is written.
        let mut bad = snap.clone();
        bad.groups[1].datasets[0].values = DatasetValues::F64(vec![1.0]);
        let err = write_snapshot(&path, &bad).unwrap_err();
        assert!(matches!(err, SnapshotError::Unwritable { .. }), "{err}");
        assert_err_names(
            &err,
            &["snap.hdf5", "/PartType1/Coordinates", "11 particles"],
        );
        let mut bad = snap.clone();
        bad.parameters.push(("Dup:key".into(), "1".into()));
        bad.parameters.push(("Dup:key".into(), "2".into()));
        assert_err_names(&write_snapshot(&path, &bad).unwrap_err(), &["Dup:key"]);
        // The temporary file cannot be created: a folder sits at its name.
        fs::create_dir(temp_path(&path).unwrap()).unwrap();
        assert!(write_snapshot(&path, &snap).is_err());
        fs::remove_dir(temp_path(&path).unwrap()).unwrap();

        assert_eq!(fs::read(&path).unwrap(), before);
        assert!(!temp_path(&path).unwrap().exists());
        assert_eq!(read_snapshot(&path).unwrap(), snap);
    }

    /// A disk that fills after `left` bytes: ENOSPC from then on, as a full file system.
    struct FillsAfter<W> {
        inner: W,
        left: usize,
    }

    impl<W: Write> Write for FillsAfter<W> {
        fn write(&mut self, buf: &[u8]) -> std::io::Result<usize> {
            if self.left == 0 {
                return Err(std::io::Error::from_raw_os_error(28)); // ENOSPC
            }
            let n = buf.len().min(self.left);
            let n = self.inner.write(&buf[..n])?;
            self.left -= n;
            Ok(n)
        }

        fn flush(&mut self) -> std::io::Result<()> {
            self.inner.flush()
        }
    }

    /// The disk fills part-way through the file (at the first byte, inside a block, one
    /// byte short of the end): the error names the temporary file and the cause, the
    /// temporary file is removed and the earlier snapshot is untouched.
    #[test]
    fn full_disk_mid_write_leaves_earlier_snapshot_intact() {
        let dir = TempDir::new("fills");
        let path = dir.0.join("snap_0003.hdf5");
        let snap = sample_snapshot();
        write_snapshot(&path, &snap).unwrap();
        let before = fs::read(&path).unwrap();
        let mut newer = snap.clone();
        newer.header.time = 9.0;
        for left in [0, 1, 5000, before.len() - 1] {
            let err = write_atomically(&path, |file, _| {
                build_file(&path, &newer, &sources(&newer), IN_PLACE_BYTES)
                    .unwrap()
                    .finish_to(FillsAfter { inner: file, left })
                    .map_err(|e| (e, "file".into()))
            })
            .unwrap_err();
            assert!(matches!(err, SnapshotError::Io { .. }), "{err}");
            assert_err_names(
                &err,
                &[
                    "snap_0003.hdf5.tmp",
                    "writing the temporary file",
                    "os error 28",
                ],
            );
            assert!(
                !temp_path(&path).unwrap().exists(),
                "temp file left at {left}"
            );
            assert_eq!(
                fs::read(&path).unwrap(),
                before,
                "snapshot changed at {left}"
            );
        }
        // With the whole file let through, the same path writes the newer snapshot.
        write_atomically(&path, |file, _| {
            build_file(&path, &newer, &sources(&newer), IN_PLACE_BYTES)
                .unwrap()
                .finish_to(FillsAfter {
                    inner: file,
                    left: usize::MAX,
                })
                .map_err(|e| (e, "file".into()))
        })
        .unwrap();
        assert_eq!(read_snapshot(&path).unwrap(), newer);
    }

    /// A real ENOSPC from the kernel: the temporary file is a link to /dev/full.
    #[cfg(target_os = "linux")]
    #[test]
    fn dev_full_write_error_is_reported_and_cleaned_up() {
        let dir = TempDir::new("devfull");
        let path = dir.0.join("snap.hdf5");
        let snap = sample_snapshot();
        write_snapshot(&path, &snap).unwrap();
        let before = fs::read(&path).unwrap();
        let tmp = temp_path(&path).unwrap();
        std::os::unix::fs::symlink("/dev/full", &tmp).unwrap();
        let err = write_snapshot(&path, &snap).unwrap_err();
        assert!(matches!(err, SnapshotError::Io { .. }), "{err}");
        assert_err_names(&err, &["snap.hdf5.tmp", "No space left on device"]);
        assert!(fs::symlink_metadata(&tmp).is_err(), "the link is left");
        assert_eq!(fs::read(&path).unwrap(), before);
    }

    #[test]
    fn failed_rename_removes_the_written_temp_file() {
        let dir = TempDir::new("rename");
        // A non-empty folder at the target: the temporary file is written in
        // full, then the rename over the folder fails.
        let path = dir.0.join("snap.hdf5");
        fs::create_dir(&path).unwrap();
        fs::write(path.join("keep"), b"x").unwrap();
        let err = write_snapshot(&path, &sample_snapshot()).unwrap_err();
        assert!(matches!(err, SnapshotError::Io { .. }), "{err}");
        assert_err_names(&err, &["snap.hdf5"]);
        assert!(!temp_path(&path).unwrap().exists());
        assert_eq!(fs::read(path.join("keep")).unwrap(), b"x");
    }

    #[test]
    fn invalid_snapshots_are_refused() {
        let dir = TempDir::new("invalid");
        let path = dir.0.join("x.hdf5");
        let snap = sample_snapshot();
        let mut s = snap.clone();
        s.groups.swap(0, 1);
        assert!(write_snapshot(&path, &s).is_err());
        let mut s = snap.clone();
        s.groups[1].part_type = 7;
        assert!(write_snapshot(&path, &s).is_err());
        let mut s = snap.clone();
        s.groups[0].datasets[1].name = "Coordinates".into();
        assert!(write_snapshot(&path, &s).is_err());
        let mut s = snap.clone();
        s.groups[0].datasets[1].name = "a/b".into();
        assert!(write_snapshot(&path, &s).is_err());
        let mut s = snap;
        s.header.run_name = "nul\0byte".into();
        assert!(write_snapshot(&path, &s).is_err());
        assert_eq!(fs::read_dir(&dir.0).unwrap().count(), 0);
    }
}
