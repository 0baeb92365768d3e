//! Initial conditions from an HDF5 file: a Jeans snapshot, or the initial conditions (or
//! snapshots) of GADGET-2/3/4 and SWIFT. docs/snapshots.md, "Reading initial conditions
//! from other codes", states the conventions; the differences that matter are the meaning
//! of `SmoothingLength` and where the units are.

use crate::hdf5_snapshot::{read_raw, AttrValue, DatasetValues, RawGroup, UnitSystem};
use crate::snapshot::{
    check_sinks, check_values, particles_from_file, swift_kernel_gamma, SINK_DATASETS,
    SINK_PART_TYPE,
};
use jeans::boundary::Boundary;
use jeans::kernel::{KernelKind, SUPPORT};
use jeans::sinks::Sinks;
use jeans::Particles;
use std::path::Path;

/// Which code's layout a file was read as.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum IcFormat {
    /// Jeans's own snapshot layout (`/Code` "Code" = "Jeans").
    Jeans,
    /// SWIFT: `Header/Dimension` present, or `Header/Code` = "SWIFT", or a `/Units` group.
    Swift,
    /// GADGET-2/3/4: any other file with a `/Header`.
    Gadget,
}

impl IcFormat {
    pub fn name(self) -> &'static str {
        match self {
            IcFormat::Jeans => "Jeans",
            IcFormat::Swift => "SWIFT",
            IcFormat::Gadget => "GADGET",
        }
    }
}

crate::params::table::named! {
    /// `[initial_conditions] boundary`: the file's own statement (or, where it has none, what
    /// its BoxSize and coordinates show), or forced.
    pub enum BoundaryChoice {
        Auto = "auto",
        Periodic = "periodic",
        Open = "open",
    }
}

/// What the reader needs to know of the run.
#[derive(Clone, Copy, Debug)]
pub struct IcOptions {
    /// The run's kernel: converts SWIFT smoothing lengths when the file does not name one.
    pub kernel: KernelKind,
    pub boundary: BoundaryChoice,
    /// The adiabatic index of an adiabatic run (entropy ICs are converted with it); `None`
    /// when the run does not use the internal energy.
    pub gamma: Option<f64>,
    /// The run's code units, which values in the file's stated units are converted to.
    pub units: UnitSystem,
}

/// Particles and run state read from a file, in Jeans's code units.
#[derive(Clone, Debug)]
pub struct InitialConditions {
    pub gas: Particles,
    /// PartType1 and, from other codes, every further collisionless type (2, 4, 5, 6).
    pub collisionless: Particles,
    /// PartType3, SWIFT's sink type, in whichever layout (docs/snapshots.md).
    pub sinks: Sinks,
    pub boundary: Boundary,
    pub time: f64,
    pub format: IcFormat,
    /// What was assumed or converted, one line each, for the run's log.
    pub notes: Vec<String>,
}

/// Datasets read from other codes' particle groups (singular names: GADGET and SWIFT ICs;
/// plural: SWIFT snapshots).
const WANTED: &[&str] = &[
    "Coordinates",
    "Velocities",
    "Masses",
    "ParticleIDs",
    "SmoothingLength",
    "SmoothingLengths",
    "InternalEnergy",
    "InternalEnergies",
    "Density",
    "Densities",
    // Sinks (PartType3): SWIFT's names, then Jeans's own.
    "BirthTime",
    "BirthTimes",
    "SwallowedAngularMomentum",
    "AccretionRadii",
    "AccretedMasses",
];

/// SWIFT's `HydroScheme` "Kernel function" names and gamma_K = H / h (kernel_hydro.h);
/// the quartic and quintic splines are not Jeans kernels but their files still convert.
const SWIFT_KERNELS: [(&str, f64); 6] = [
    ("Cubic spline (M4)", 1.825742),
    ("Quartic spline (M5)", 2.018932),
    ("Quintic spline (M6)", 2.195775),
    ("Wendland C2", 1.936492),
    ("Wendland C4", 2.207940),
    ("Wendland C6", 2.449490),
];

/// Reads the initial conditions in `path`, recognising the layout (see [`IcFormat`]).
/// Every error names the file and the group, dataset or attribute concerned.
pub fn read_initial_conditions(path: &Path, opts: &IcOptions) -> Result<InitialConditions, String> {
    // The attributes alone tell the layout; a Jeans file's datasets are read once, below.
    let groups = read_raw(path, &[]).map_err(|e| e.to_string())?;
    let file = path.display().to_string();
    let find = |name: &str| groups.iter().find(|g| g.name == name);
    let header = find("Header").ok_or_else(|| {
        format!("{file}: no /Header group: not a Jeans, SWIFT or GADGET HDF5 file")
    })?;
    let header_code = header.attr("Code").and_then(|v| v.as_str());
    let code_name = find("Code")
        .and_then(|g| g.attr("Code"))
        .and_then(|v| v.as_str());
    let swift_code = header_code == Some("SWIFT");
    if swift_code && code_name == Some("Jeans") {
        return jeans_file(path, &file, opts);
    }
    let groups = read_raw(path, WANTED).map_err(|e| e.to_string())?;
    let find = |name: &str| groups.iter().find(|g| g.name == name);
    let header = find("Header").ok_or_else(|| {
        format!("{file}: no /Header group: not a Jeans, SWIFT or GADGET HDF5 file")
    })?;
    let format = if header.attr("Dimension").is_some() || swift_code || find("Units").is_some() {
        IcFormat::Swift
    } else {
        IcFormat::Gadget
    };
    Foreign {
        file: &file,
        format,
        groups: &groups,
        header,
        opts,
        notes: Vec::new(),
    }
    .read()
}

/// A Jeans snapshot: read losslessly by the snapshot reader; `boundary` may only drop
/// periodicity, since an isolated run's box is only the cube it was written into.
fn jeans_file(path: &Path, file: &str, opts: &IcOptions) -> Result<InitialConditions, String> {
    let read = particles_from_file(path, opts.kernel)?;
    let boundary = match (opts.boundary, read.boundary) {
        (BoundaryChoice::Open, _) => Boundary::Open,
        (BoundaryChoice::Periodic, Boundary::Open) => {
            return Err(format!(
                "{file}: [initial_conditions] boundary = \"periodic\", but the file holds an isolated run (Header/Periodic = 0), whose BoxSize is no period"
            ))
        }
        (_, b) => b,
    };
    Ok(InitialConditions {
        gas: read.gas,
        collisionless: read.collisionless,
        sinks: read.sinks,
        boundary,
        time: read.time,
        format: IcFormat::Jeans,
        notes: Vec::new(),
    })
}

/// Numbers of an attribute, floating-point or integer, as f64.
fn numbers(v: &AttrValue) -> Option<Vec<f64>> {
    v.to_f64s().or_else(|| {
        v.to_i64s()
            .map(|x| x.into_iter().map(|x| x as f64).collect())
    })
}

struct Foreign<'a> {
    file: &'a str,
    format: IcFormat,
    groups: &'a [RawGroup],
    header: &'a RawGroup,
    opts: &'a IcOptions,
    notes: Vec<String>,
}

/// cgs values of the file's unit mass, length and time.
type Units = [f64; 3];

impl<'a> Foreign<'a> {
    fn group(&self, name: &str) -> Option<&'a RawGroup> {
        self.groups.iter().find(|g| g.name == name)
    }

    /// The numbers of attribute `name` of `group`, if present; an error if it is not numeric.
    fn attr(&self, group: &RawGroup, name: &str) -> Result<Option<Vec<f64>>, String> {
        match group.attr(name) {
            None => Ok(None),
            Some(v) => match numbers(v) {
                Some(x) if !x.is_empty() => Ok(Some(x)),
                _ => Err(format!(
                    "{}: attribute \"{name}\" of /{}: expected numbers, found {v:?}",
                    self.file, group.name
                )),
            },
        }
    }

    /// A flag that may be a number or a string ("1", "true", ...), if present.
    fn flag(&self, group: &RawGroup, name: &str) -> Result<Option<bool>, String> {
        if let Some(s) = group.attr(name).and_then(|v| v.as_str()) {
            return match s.trim() {
                "1" | "true" | "True" | "yes" => Ok(Some(true)),
                "0" | "false" | "False" | "no" => Ok(Some(false)),
                other => Err(format!(
                    "{}: attribute \"{name}\" of /{}: \"{other}\" is not a boolean",
                    self.file, group.name
                )),
            };
        }
        Ok(self.attr(group, name)?.map(|v| v[0] != 0.0))
    }

    fn read(mut self) -> Result<InitialConditions, String> {
        let file = self.file;
        let h = self.header;
        if let Some(n) = self.attr(h, "NumFilesPerSnapshot")? {
            if n[0] > 1.0 {
                return Err(format!("{file}: Header NumFilesPerSnapshot = {}: Jeans reads initial conditions from one file; join the files first", n[0]));
            }
        }
        if let Some(d) = self.attr(h, "Dimension")? {
            if d[0] != 3.0 {
                return Err(format!(
                    "{file}: Header Dimension = {}: Jeans is three-dimensional",
                    d[0]
                ));
            }
        }
        let counts = self.counts()?;
        self.refuse_cosmology()?;
        let units = self.units()?;
        let mass_table = self.attr(h, "MassTable")?.unwrap_or_default();
        let box_size = match self.attr(h, "BoxSize")? {
            None => None,
            Some(b) if b.len() == 1 => Some([b[0]; 3]),
            Some(b) if b.len() == 3 => Some([b[0], b[1], b[2]]),
            Some(b) => {
                return Err(format!(
                    "{file}: Header BoxSize: expected 1 or 3 values, found {}",
                    b.len()
                ))
            }
        }
        .map(|b| b.map(|x| x * units[1] / self.opts.units.length_cgs));
        let time =
            self.attr(h, "Time")?.map_or(0.0, |t| t[0]) * units[2] / self.opts.units.time_cgs;

        let mut gas = Particles::default();
        let mut collisionless = Particles::default();
        let mut sinks = Sinks::default();
        let mut others = Vec::new();
        for (pt, &n) in counts.iter().enumerate() {
            if n == 0 {
                continue;
            }
            let table_mass = mass_table.get(pt).copied().unwrap_or(0.0);
            let first_id = (gas.len() + collisionless.len() + sinks.len()) as u64;
            let p = self.particles(pt, n, table_mass, first_id, &units)?;
            if pt == 0 {
                gas = p;
            } else if pt == SINK_PART_TYPE {
                sinks = self.sinks(p, &units)?;
            } else {
                if pt > 1 {
                    others.push(format!("{n} of PartType{pt}"));
                }
                append(&mut collisionless, p);
            }
        }
        if !others.is_empty() {
            self.notes.push(format!(
                "{} evolved as collisionless particles with PartType1",
                others.join(", ")
            ));
        }
        if gas.is_empty() && collisionless.is_empty() && sinks.is_empty() {
            return Err(format!("{file}: the Header counts no particles"));
        }
        let boundary = self.boundary(box_size, &gas, &collisionless, &sinks)?;
        Ok(InitialConditions {
            gas,
            collisionless,
            sinks,
            boundary,
            time,
            format: self.format,
            notes: self.notes,
        })
    }

    /// Particles per type: `NumPart_ThisFile`, else `NumPart_Total` (with its high word);
    /// a file whose two counts differ is one of several.
    fn counts(&self) -> Result<Vec<u64>, String> {
        let file = self.file;
        let h = self.header;
        let as_counts = |name: &str, v: Vec<f64>| -> Result<Vec<u64>, String> {
            v.into_iter()
                .map(|x| {
                    if x >= 0.0 && x.fract() == 0.0 {
                        Ok(x as u64)
                    } else {
                        Err(format!("{file}: Header {name} holds {x}, not a count"))
                    }
                })
                .collect()
        };
        let this = self
            .attr(h, "NumPart_ThisFile")?
            .map(|v| as_counts("NumPart_ThisFile", v))
            .transpose()?;
        let total = match self.attr(h, "NumPart_Total")? {
            None => None,
            Some(low) => {
                let low = as_counts("NumPart_Total", low)?;
                let high = match self.attr(h, "NumPart_Total_HighWord")? {
                    Some(v) => as_counts("NumPart_Total_HighWord", v)?,
                    None => vec![0; low.len()],
                };
                // A corrupt high word must not overflow the sum.
                let mut total = Vec::with_capacity(low.len());
                for (i, &l) in low.iter().enumerate() {
                    let h = high.get(i).copied().unwrap_or(0);
                    let n = (h >> 32 == 0)
                        .then(|| l.checked_add(h << 32))
                        .flatten()
                        .ok_or_else(|| {
                            format!("{file}: Header NumPart_Total[{i}] = {l} with NumPart_Total_HighWord[{i}] = {h} is not a particle count")
                        })?;
                    total.push(n);
                }
                Some(total)
            }
        };
        match (this, total) {
            (Some(this), Some(total)) if this.iter().zip(&total).any(|(a, b)| a != b) => Err(format!(
                "{file}: Header NumPart_ThisFile = {this:?} but NumPart_Total = {total:?}: one file of several; Jeans reads initial conditions from one file"
            )),
            (Some(c), _) | (None, Some(c)) => Ok(c),
            (None, None) => Err(format!(
                "{file}: missing attribute \"NumPart_ThisFile\" (or \"NumPart_Total\") of /Header"
            )),
        }
    }

    /// Comoving coordinates and scale-factor time would be read as physical ones.
    fn refuse_cosmology(&self) -> Result<(), String> {
        let checks = [
            ("Cosmology", "Cosmological run"),
            ("Parameters", "ComovingIntegrationOn"),
        ];
        for (group, attr) in checks {
            if let Some(g) = self.group(group) {
                if self.flag(g, attr)? == Some(true) {
                    return Err(format!(
                        "{}: /{group} \"{attr}\" = 1: a cosmological file (comoving coordinates, time = scale factor); Jeans runs are not cosmological",
                        self.file
                    ));
                }
            }
        }
        Ok(())
    }

    /// The file's units in cgs: SWIFT's `/Units`, GADGET-4's `/Parameters` UnitLength_in_cm,
    /// UnitMass_in_g and UnitVelocity_in_cm_per_s; else Jeans's code units.
    fn units(&mut self) -> Result<Units, String> {
        let file = self.file;
        let units = match (self.format, self.group("Units"), self.group("Parameters")) {
            (IcFormat::Swift, Some(g), _) => {
                let mut u = [0.0; 3];
                let names = [
                    "Unit mass in cgs (U_M)",
                    "Unit length in cgs (U_L)",
                    "Unit time in cgs (U_t)",
                ];
                for (u, name) in u.iter_mut().zip(names) {
                    *u = self
                        .attr(g, name)?
                        .ok_or_else(|| format!("{file}: missing attribute \"{name}\" of /Units"))?
                        [0];
                }
                Some(u)
            }
            (IcFormat::Gadget, _, Some(g)) => {
                let m = self.attr(g, "UnitMass_in_g")?;
                let l = self.attr(g, "UnitLength_in_cm")?;
                let v = self.attr(g, "UnitVelocity_in_cm_per_s")?;
                match (m, l, v) {
                    (Some(m), Some(l), Some(v)) => Some([m[0], l[0], l[0] / v[0]]),
                    _ => None,
                }
            }
            _ => None,
        };
        let code = [
            self.opts.units.mass_cgs,
            self.opts.units.length_cgs,
            self.opts.units.time_cgs,
        ];
        match units {
            None => {
                self.notes.push(
                    "the file states no units: its values are taken as Jeans's code units".into(),
                );
                Ok(code)
            }
            Some(u) => {
                if let Some(bad) = u.iter().find(|x| !(x.is_finite() && **x > 0.0)) {
                    return Err(format!(
                        "{file}: a unit of the file is {bad}: units must be finite and > 0"
                    ));
                }
                if u != code {
                    self.notes.push(format!(
                        "converted from the file's units (mass {:e} g, length {:e} cm, time {:e} s) to Jeans's code units ({} g, {} cm, {} s); [gravity] g must be given in the latter",
                        u[0], u[1], u[2], code[0], code[1], code[2]
                    ));
                }
                Ok(u)
            }
        }
    }

    /// One particle type's `n` particles, in Jeans's code units.
    fn particles(
        &mut self,
        pt: usize,
        n: u64,
        table_mass: f64,
        first_id: u64,
        units: &Units,
    ) -> Result<Particles, String> {
        let file = self.file;
        let gname = format!("PartType{pt}");
        let g = self.group(&gname).ok_or_else(|| {
            format!("{file}: missing group /{gname} (Header counts {n} particles of type {pt})")
        })?;
        let lookup = |names: &[&'static str]| {
            names
                .iter()
                .find_map(|&name| g.dataset(name).map(|d| (name, d)))
        };
        let length_of = |name: &str, v: &DatasetValues| -> Result<(), String> {
            if v.len() as u64 == n {
                Ok(())
            } else {
                Err(format!(
                    "{file}: /{gname}/{name} has {} entries where the Header counts {n} particles",
                    v.len()
                ))
            }
        };
        let vec3 = |name: &'static str, scale: f64| -> Result<Option<Vec<[f64; 3]>>, String> {
            match lookup(&[name]) {
                None => Ok(None),
                Some((_, d)) => match &d.values {
                    DatasetValues::F64x3(v) => {
                        length_of(name, &d.values)?;
                        Ok(Some(v.iter().map(|x| x.map(|c| c * scale)).collect()))
                    }
                    _ => Err(format!(
                        "{file}: /{gname}/{name} must be an N x 3 float dataset"
                    )),
                },
            }
        };
        let scalar = |names: &[&'static str],
                      scale: f64|
         -> Result<Option<(&'static str, Vec<f64>)>, String> {
            match lookup(names) {
                None => Ok(None),
                Some((name, d)) => match &d.values {
                    DatasetValues::F64(v) => {
                        length_of(name, &d.values)?;
                        Ok(Some((name, v.iter().map(|x| x * scale).collect())))
                    }
                    _ => Err(format!(
                        "{file}: /{gname}/{name} must be a 1-D float dataset"
                    )),
                },
            }
        };
        let [um, ul, ut] = *units;
        let (m0, l0, t0) = (
            self.opts.units.mass_cgs,
            self.opts.units.length_cgs,
            self.opts.units.time_cgs,
        );
        let length = ul / l0;
        let velocity = (ul / ut) / (l0 / t0);
        let mass_unit = um / m0;
        let pos = vec3("Coordinates", length)?.ok_or_else(|| format!("{file}: missing dataset /{gname}/Coordinates (Header counts {n} particles of type {pt})"))?;
        let n = pos.len();
        let vel = vec3("Velocities", velocity)?.unwrap_or_else(|| vec![[0.0; 3]; n]);
        let mass = match scalar(&["Masses"], mass_unit)? {
            Some((_, m)) => m,
            None if table_mass > 0.0 => vec![table_mass * mass_unit; n],
            None => {
                return Err(format!(
                    "{file}: no dataset /{gname}/Masses and Header MassTable[{pt}] = {table_mass}: the particles' masses are given nowhere"
                ))
            }
        };
        let ids = match lookup(&["ParticleIDs"]) {
            None => (first_id..first_id + n as u64).collect(),
            Some((name, d)) => match &d.values {
                DatasetValues::U64(v) => {
                    length_of(name, &d.values)?;
                    v.clone()
                }
                _ => return Err(format!("{file}: /{gname}/ParticleIDs must be integers")),
            },
        };
        let mut p = Particles::from_state(pos, vel, mass);
        p.id = ids;
        if pt > 0 {
            check_values(
                file,
                pt,
                ["Coordinates", "Velocities", "Masses", "-", "-"],
                &p,
            )?;
            return Ok(p);
        }
        let h_name = if g.dataset("SmoothingLength").is_some() {
            "SmoothingLength"
        } else {
            "SmoothingLengths"
        };
        let u_name = if g.dataset("InternalEnergy").is_some() {
            "InternalEnergy"
        } else {
            "InternalEnergies"
        };
        if let Some((_, hs)) = scalar(&["SmoothingLength", "SmoothingLengths"], length)? {
            let to_support = self.support_per_smoothing_length()?;
            p.h = hs.iter().map(|&x| x * to_support / SUPPORT).collect();
        } else {
            self.notes
                .push("no SmoothingLength: h from the nearest neighbours".into());
        }
        let specific_energy = velocity * velocity;
        if let Some((name, u)) = scalar(&["InternalEnergy", "InternalEnergies"], 1.0)? {
            let entropy = self
                .attr(self.header, "Flag_Entropy_ICs")?
                .is_some_and(|f| f[0] != 0.0);
            p.u = if !entropy {
                u.iter().map(|x| x * specific_energy).collect()
            } else {
                self.entropy_to_energy(g, name, &u, &p, specific_energy)?
            };
        }
        check_values(
            file,
            0,
            ["Coordinates", "Velocities", "Masses", h_name, u_name],
            &p,
        )?;
        Ok(p)
    }

    /// PartType3 as sinks: `p` holds what every type has (positions, velocities, masses,
    /// IDs, already checked); the accretion radius is Jeans's `AccretionRadii`, else SWIFT's
    /// `SmoothingLength(s)` times gamma_K (SWIFT's h of a sink with a fixed cut-off radius),
    /// else 0 (noted); `SwallowedAngularMomentum`, `BirthTime(s)` and `AccretedMasses` are
    /// read where present, else 0.
    fn sinks(&mut self, p: Particles, units: &Units) -> Result<Sinks, String> {
        let file = self.file;
        let gname = format!("PartType{SINK_PART_TYPE}");
        let g = self
            .group(&gname)
            .ok_or_else(|| format!("{file}: missing group /{gname}"))?;
        let n = p.len();
        let [um, ul, ut] = *units;
        let length = ul / self.opts.units.length_cgs;
        let time = ut / self.opts.units.time_cgs;
        let mass = um / self.opts.units.mass_cgs;
        let velocity = length / time;
        let values = |name: &str| -> Result<Option<&DatasetValues>, String> {
            match g.dataset(name) {
                None => Ok(None),
                Some(d) if d.values.len() == n => Ok(Some(&d.values)),
                Some(d) => Err(format!(
                    "{file}: /{gname}/{name} has {} entries where the Header counts {n} particles",
                    d.values.len()
                )),
            }
        };
        let scalar = |name: &str, scale: f64| -> Result<Option<Vec<f64>>, String> {
            match values(name)? {
                None => Ok(None),
                Some(DatasetValues::F64(v)) => Ok(Some(v.iter().map(|x| x * scale).collect())),
                Some(_) => Err(format!(
                    "{file}: /{gname}/{name} must be a 1-D float dataset"
                )),
            }
        };
        let mut names = SINK_DATASETS;
        let r_acc = if let Some(r) = scalar("AccretionRadii", length)? {
            r
        } else if let Some(name) = ["SmoothingLength", "SmoothingLengths"]
            .into_iter()
            .find(|name| g.dataset(name).is_some())
        {
            names[4] = name;
            let gamma_k = if self.format == IcFormat::Gadget {
                1.0
            } else {
                self.support_per_smoothing_length()?
            };
            scalar(name, length * gamma_k)?.unwrap_or_default()
        } else {
            self.notes.push(format!(
                "{n} sinks (PartType{SINK_PART_TYPE}) without an accretion radius: r_acc = 0"
            ));
            vec![0.0; n]
        };
        let spin = match values("SwallowedAngularMomentum")? {
            None => vec![[0.0; 3]; n],
            Some(DatasetValues::F64x3(v)) => {
                let l = mass * length * velocity;
                v.iter().map(|x| x.map(|c| c * l)).collect()
            }
            Some(_) => {
                return Err(format!(
                    "{file}: /{gname}/SwallowedAngularMomentum must be an N x 3 float dataset"
                ))
            }
        };
        let birth = ["BirthTime", "BirthTimes"]
            .into_iter()
            .find(|name| g.dataset(name).is_some());
        if let Some(name) = birth {
            names[7] = name;
        }
        let formation_time = match birth {
            Some(name) => scalar(name, time)?.unwrap_or_default(),
            None => vec![0.0; n],
        };
        let sinks = Sinks {
            id: p.id,
            pos: p.pos,
            vel: p.vel,
            mass: p.mass,
            r_acc,
            spin,
            accreted_mass: scalar("AccretedMasses", mass)?.unwrap_or_else(|| vec![0.0; n]),
            formation_time,
            acc: vec![[0.0; 3]; n],
            pot: vec![0.0; n],
        };
        check_sinks(file, SINK_PART_TYPE, &sinks, names)?;
        Ok(sinks)
    }

    /// H / value of the file's smoothing length: 1 for GADGET (its SmoothingLength is the
    /// support radius), gamma_K of the file's kernel (else the run's) for SWIFT.
    fn support_per_smoothing_length(&mut self) -> Result<f64, String> {
        if self.format == IcFormat::Gadget {
            return Ok(1.0);
        }
        let named = self
            .group("HydroScheme")
            .and_then(|g| g.attr("Kernel function"))
            .and_then(|v| v.as_str());
        match named {
            Some(name) => match SWIFT_KERNELS.iter().find(|(k, _)| *k == name) {
                Some(&(_, gamma)) => Ok(gamma),
                None => match KernelKind::from_name(name) {
                    Some(k) => Ok(swift_kernel_gamma(k)),
                    None => Err(format!("{}: /HydroScheme \"Kernel function\" = \"{name}\": unknown kernel, so its SmoothingLength cannot be converted", self.file)),
                },
            },
            None => {
                self.notes.push(format!("SmoothingLength read as SWIFT's h = H / gamma_K of the run's kernel ({})", self.opts.kernel.name()));
                Ok(swift_kernel_gamma(self.opts.kernel))
            }
        }
    }

    /// `Flag_Entropy_ICs`: the energies are entropies A = P / rho^gamma, so
    /// u = A rho^(gamma-1) / (gamma-1), which needs the file's densities.
    fn entropy_to_energy(
        &mut self,
        g: &RawGroup,
        name: &str,
        a: &[f64],
        p: &Particles,
        specific_energy: f64,
    ) -> Result<Vec<f64>, String> {
        let file = self.file;
        let gname = &g.name;
        let Some(gamma) = self.opts.gamma else {
            self.notes.push(format!(
                "Flag_Entropy_ICs: /{gname}/{name} holds entropies, which this run does not use"
            ));
            return Ok(vec![0.0; p.len()]);
        };
        let rho = match ["Density", "Densities"].iter().find_map(|&d| g.dataset(d).map(|x| (d, x))) {
            Some((dn, d)) => match &d.values {
                DatasetValues::F64(v) if v.len() == p.len() => v.clone(),
                _ => return Err(format!("{file}: /{gname}/{dn} must be a 1-D float dataset of {} entries", p.len())),
            },
            None => {
                return Err(format!(
                    "{file}: Header Flag_Entropy_ICs = 1: /{gname}/{name} holds entropies A = P / rho^gamma, and converting them to energies needs /{gname}/Density, which the file lacks; write internal energies (Flag_Entropy_ICs = 0) instead"
                ))
            }
        };
        // With A and rho in the file's units, u = A rho^(gamma-1)/(gamma-1) is in the file's
        // unit of specific energy, P / rho.
        self.notes.push(format!("Flag_Entropy_ICs: /{gname}/{name} converted from entropy with gamma = {gamma} and the file's densities"));
        Ok(a.iter()
            .zip(&rho)
            .map(|(&a, &r)| a * r.powf(gamma - 1.0) / (gamma - 1.0) * specific_energy)
            .collect())
    }

    /// The file's periodicity where it states one (SWIFT's InitialConditions:periodic,
    /// GADGET-4's Config PERIODIC), else periodic exactly when BoxSize > 0 holds every
    /// particle; `[initial_conditions] boundary` overrides.
    fn boundary(
        &mut self,
        box_size: Option<[f64; 3]>,
        gas: &Particles,
        c: &Particles,
        sinks: &Sinks,
    ) -> Result<Boundary, String> {
        let file = self.file;
        let periodic_box = |why: &str| -> Result<Boundary, String> {
            match box_size {
                Some(b) if b.iter().all(|x| x.is_finite() && *x > 0.0) => Ok(Boundary::Periodic(b)),
                _ => Err(format!("{file}: {why}, but Header BoxSize is {box_size:?}: a periodic box needs BoxSize > 0")),
            }
        };
        match self.opts.boundary {
            BoundaryChoice::Open => return Ok(Boundary::Open),
            BoundaryChoice::Periodic => {
                return periodic_box("[initial_conditions] boundary = \"periodic\"")
            }
            BoundaryChoice::Auto => {}
        }
        let stated = match (self.group("Parameters"), self.group("Config")) {
            (Some(p), _) if p.attr("InitialConditions:periodic").is_some() => {
                self.flag(p, "InitialConditions:periodic")?
            }
            (_, Some(c)) => Some(c.attr("PERIODIC").is_some()),
            _ => None,
        };
        match stated {
            Some(true) => periodic_box("the file says its box is periodic"),
            Some(false) => Ok(Boundary::Open),
            None => {
                let inside = |b: &[f64; 3]| {
                    gas.pos
                        .iter()
                        .chain(&c.pos)
                        .chain(&sinks.pos)
                        .all(|x| (0..3).all(|k| (0.0..=b[k]).contains(&x[k])))
                };
                let boundary = match box_size {
                    Some(b) if b.iter().all(|x| *x > 0.0) && inside(&b) => Boundary::Periodic(b),
                    _ => Boundary::Open,
                };
                self.notes.push(format!(
                    "the file does not say whether its box is periodic: {} (set [initial_conditions] boundary to choose)",
                    match boundary {
                        Boundary::Periodic(b) => format!("periodic, since BoxSize = {b:?} holds every particle"),
                        Boundary::Open => "isolated, since no BoxSize > 0 holds every particle".into(),
                    }
                ));
                Ok(boundary)
            }
        }
    }
}

/// Appends `q` to `p` (positions, velocities, masses, IDs: all a collisionless particle has).
fn append(p: &mut Particles, q: Particles) {
    let mut pos = std::mem::take(&mut p.pos);
    let mut vel = std::mem::take(&mut p.vel);
    let mut mass = std::mem::take(&mut p.mass);
    let mut id = std::mem::take(&mut p.id);
    pos.extend(q.pos);
    vel.extend(q.vel);
    mass.extend(q.mass);
    id.extend(q.id);
    *p = Particles::from_state(pos, vel, mass);
    p.id = id;
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::hdf5_snapshot::{write_raw, write_snapshot, RawDataset};
    use crate::snapshot::{gas_snapshot, SnapshotMeta, CODE_UNITS};
    use std::path::PathBuf;

    /// A scratch file path of its own for each test, in one folder that each run reuses (so
    /// that runs do not pile up folders in the temporary directory).
    fn scratch(name: &str) -> PathBuf {
        let d = std::env::temp_dir().join("jeans-io-ic-tests");
        std::fs::create_dir_all(&d).unwrap();
        d.join(format!("{name}.hdf5"))
    }

    fn opts(kernel: KernelKind) -> IcOptions {
        IcOptions {
            kernel,
            boundary: BoundaryChoice::Auto,
            gamma: Some(5.0 / 3.0),
            units: CODE_UNITS,
        }
    }

    fn group(name: &str, attrs: Vec<(&str, AttrValue)>, datasets: Vec<RawDataset>) -> RawGroup {
        RawGroup {
            name: name.into(),
            attrs: attrs.into_iter().map(|(k, v)| (k.into(), v)).collect(),
            datasets,
        }
    }

    fn ds(name: &str, values: DatasetValues, single_precision: bool) -> RawDataset {
        RawDataset {
            name: name.into(),
            values,
            single_precision,
        }
    }

    /// Four gas particles at positions exact in f32, inside a unit box.
    fn gas_pos() -> Vec<[f64; 3]> {
        vec![
            [0.125, 0.25, 0.5],
            [0.75, 0.5, 0.25],
            [0.5, 0.875, 0.625],
            [0.25, 0.125, 0.875],
        ]
    }

    /// A GADGET-2 style file: scalar BoxSize and Time, six-entry tables, f32 data, u32 IDs,
    /// gas masses in the datasets' absence from MassTable[0], three dark matter particles
    /// (PartType1) with MassTable[1].
    fn gadget_groups() -> Vec<RawGroup> {
        let counts = AttrValue::U32Array(vec![4, 3, 0, 0, 0, 0]);
        let header = group(
            "Header",
            vec![
                ("NumPart_ThisFile", counts.clone()),
                ("NumPart_Total", counts),
                ("NumPart_Total_HighWord", AttrValue::U32Array(vec![0; 6])),
                (
                    "MassTable",
                    AttrValue::F64Array(vec![0.5, 2.0, 0.0, 0.0, 0.0, 0.0]),
                ),
                ("Time", AttrValue::F64(0.25)),
                ("Redshift", AttrValue::F64(0.0)),
                ("BoxSize", AttrValue::F64(1.0)),
                ("NumFilesPerSnapshot", AttrValue::I32(1)),
                ("Flag_Entropy_ICs", AttrValue::I32(0)),
            ],
            vec![],
        );
        let gas = group(
            "PartType0",
            vec![],
            vec![
                ds("Coordinates", DatasetValues::F64x3(gas_pos()), true),
                ds(
                    "Velocities",
                    DatasetValues::F64x3(vec![[1.0, -2.0, 0.5]; 4]),
                    true,
                ),
                ds(
                    "ParticleIDs",
                    DatasetValues::U64(vec![10, 11, 12, 13]),
                    true,
                ),
                ds(
                    "InternalEnergy",
                    DatasetValues::F64(vec![1.5, 2.5, 3.5, 4.5]),
                    true,
                ),
                ds(
                    "SmoothingLength",
                    DatasetValues::F64(vec![0.25, 0.5, 0.75, 1.0]),
                    true,
                ),
            ],
        );
        let dm = group(
            "PartType1",
            vec![],
            vec![
                ds(
                    "Coordinates",
                    DatasetValues::F64x3(vec![[0.5; 3], [0.25; 3], [0.75; 3]]),
                    true,
                ),
                ds("ParticleIDs", DatasetValues::U64(vec![1, 2, 3]), true),
            ],
        );
        vec![header, gas, dm]
    }

    /// A SWIFT IC file as SWIFT's example scripts write it: 3-vector BoxSize, Dimension,
    /// per-type Flag_Entropy_ICs, a /Units group, f64 data with masses and h = H / gamma_K.
    fn swift_groups(units: [f64; 3]) -> Vec<RawGroup> {
        let header = group(
            "Header",
            vec![
                ("BoxSize", AttrValue::F64Array(vec![1.0; 3])),
                (
                    "NumPart_Total",
                    AttrValue::U32Array(vec![4, 0, 0, 0, 0, 0, 0]),
                ),
                ("NumPart_Total_HighWord", AttrValue::U32Array(vec![0; 7])),
                (
                    "NumPart_ThisFile",
                    AttrValue::I64Array(vec![4, 0, 0, 0, 0, 0, 0]),
                ),
                ("MassTable", AttrValue::F64Array(vec![0.0; 7])),
                ("Flag_Entropy_ICs", AttrValue::I32Array(vec![0; 7])),
                ("NumFilesPerSnapshot", AttrValue::I32Array(vec![1])),
                ("Dimension", AttrValue::I32Array(vec![3])),
                ("Time", AttrValue::F64Array(vec![0.5])),
            ],
            vec![],
        );
        let u = group(
            "Units",
            vec![
                (
                    "Unit mass in cgs (U_M)",
                    AttrValue::F64Array(vec![units[0]]),
                ),
                (
                    "Unit length in cgs (U_L)",
                    AttrValue::F64Array(vec![units[1]]),
                ),
                (
                    "Unit time in cgs (U_t)",
                    AttrValue::F64Array(vec![units[2]]),
                ),
                ("Unit current in cgs (U_I)", AttrValue::F64Array(vec![1.0])),
                (
                    "Unit temperature in cgs (U_T)",
                    AttrValue::F64Array(vec![1.0]),
                ),
            ],
            vec![],
        );
        let gas = group(
            "PartType0",
            vec![],
            vec![
                ds("Coordinates", DatasetValues::F64x3(gas_pos()), false),
                ds(
                    "Velocities",
                    DatasetValues::F64x3(vec![[1.0, -2.0, 0.5]; 4]),
                    false,
                ),
                ds(
                    "Masses",
                    DatasetValues::F64(vec![0.25, 0.5, 0.75, 1.0]),
                    false,
                ),
                ds(
                    "SmoothingLength",
                    DatasetValues::F64(vec![0.1, 0.2, 0.3, 0.4]),
                    false,
                ),
                ds(
                    "InternalEnergy",
                    DatasetValues::F64(vec![1.0, 2.0, 3.0, 4.0]),
                    false,
                ),
                ds("ParticleIDs", DatasetValues::U64(vec![1, 2, 3, 4]), false),
            ],
        );
        vec![header, u, gas]
    }

    fn write_read(
        name: &str,
        groups: &[RawGroup],
        o: &IcOptions,
    ) -> Result<InitialConditions, String> {
        let path = scratch(name);
        write_raw(&path, groups).unwrap();
        read_initial_conditions(&path, o)
    }

    fn assert_err(result: Result<InitialConditions, String>, needles: &[&str]) {
        let err = result.expect_err("the file must be refused");
        for n in needles {
            assert!(err.contains(n), "error lacks {n:?}: {err}");
        }
    }

    fn dataset_mut<'a>(groups: &'a mut [RawGroup], g: &str) -> &'a mut Vec<RawDataset> {
        &mut groups.iter_mut().find(|x| x.name == g).unwrap().datasets
    }

    fn set_attr(groups: &mut [RawGroup], g: &str, name: &str, v: AttrValue) {
        let attrs = &mut groups.iter_mut().find(|x| x.name == g).unwrap().attrs;
        attrs.retain(|(k, _)| k != name);
        attrs.push((name.into(), v));
    }

    #[test]
    fn gadget_file_reads_with_mass_table_and_support_radius() {
        let ic = write_read("gadget", &gadget_groups(), &opts(KernelKind::WendlandC2)).unwrap();
        assert_eq!(ic.format, IcFormat::Gadget);
        let g = &ic.gas;
        assert_eq!(g.pos, gas_pos());
        assert_eq!(g.vel, vec![[1.0, -2.0, 0.5]; 4]);
        assert_eq!(g.id, vec![10, 11, 12, 13]);
        assert_eq!(g.mass, vec![0.5; 4]);
        // GADGET's SmoothingLength is the support radius H = 2h.
        assert_eq!(g.h, vec![0.125, 0.25, 0.375, 0.5]);
        assert_eq!(g.u, vec![1.5, 2.5, 3.5, 4.5]);
        assert_eq!(ic.collisionless.mass, vec![2.0; 3]);
        assert_eq!(ic.collisionless.id, vec![1, 2, 3]);
        assert_eq!(ic.collisionless.pos[1], [0.25; 3]);
        assert_eq!(ic.time, 0.25);
        // No statement of periodicity, and BoxSize = 1 holds every particle.
        assert_eq!(ic.boundary, Boundary::Periodic([1.0; 3]));
        assert!(
            ic.notes.iter().any(|n| n.contains("periodic")),
            "{:?}",
            ic.notes
        );
        assert!(
            ic.notes.iter().any(|n| n.contains("no units")),
            "{:?}",
            ic.notes
        );
    }

    /// Two sinks as SWIFT's GEAR model writes them (SmoothingLengths = r_cut / gamma_K,
    /// SwallowedAngularMomentum, BirthTimes; f32), with 2 as the counts' entry 3.
    fn with_swift_sinks(mut groups: Vec<RawGroup>) -> Vec<RawGroup> {
        for name in ["NumPart_Total", "NumPart_ThisFile"] {
            let v = match groups[0].attr(name) {
                Some(AttrValue::U32Array(v)) => {
                    let mut v = v.clone();
                    v[3] = 2;
                    AttrValue::U32Array(v)
                }
                Some(AttrValue::I64Array(v)) => {
                    let mut v = v.clone();
                    v[3] = 2;
                    AttrValue::I64Array(v)
                }
                other => panic!("{other:?}"),
            };
            set_attr(&mut groups, "Header", name, v);
        }
        groups.push(group(
            "PartType3",
            vec![],
            vec![
                ds(
                    "Coordinates",
                    DatasetValues::F64x3(vec![[0.5; 3], [0.25, 0.5, 0.75]]),
                    true,
                ),
                ds(
                    "Velocities",
                    DatasetValues::F64x3(vec![[0.0; 3], [1.0, 0.0, -1.0]]),
                    true,
                ),
                ds("Masses", DatasetValues::F64(vec![2.0, 4.0]), true),
                ds("ParticleIDs", DatasetValues::U64(vec![90, 91]), true),
                ds(
                    "SmoothingLengths",
                    DatasetValues::F64(vec![0.125, 0.25]),
                    true,
                ),
                ds(
                    "SwallowedAngularMomentum",
                    DatasetValues::F64x3(vec![[0.0, 0.0, 1.0], [0.5, 0.0, 0.0]]),
                    true,
                ),
                ds("BirthTimes", DatasetValues::F64(vec![0.25, 0.5]), true),
            ],
        ));
        groups
    }

    #[test]
    fn swift_sinks_are_read_with_their_units() {
        let (um, ul, ut) = (3.0, 2.0, 4.0);
        let groups = with_swift_sinks(swift_groups([um, ul, ut]));
        let ic = write_read("swift-sinks", &groups, &opts(KernelKind::CubicSpline)).unwrap();
        let s = &ic.sinks;
        assert_eq!(s.id, vec![90, 91]);
        assert_eq!(s.pos[1], [0.25 * ul, 0.5 * ul, 0.75 * ul]);
        assert_eq!(s.vel[1], [ul / ut, 0.0, -ul / ut]);
        assert_eq!(s.mass, vec![2.0 * um, 4.0 * um]);
        // r_acc = gamma_K h_swift with the run's kernel (the file names none).
        let gamma = swift_kernel_gamma(KernelKind::CubicSpline);
        assert_eq!(s.r_acc, vec![0.125 * ul * gamma, 0.25 * ul * gamma]);
        assert_eq!(s.spin[0], [0.0, 0.0, um * ul * ul / ut]);
        assert_eq!(s.formation_time, vec![0.25 * ut, 0.5 * ut]);
        assert_eq!(s.accreted_mass, vec![0.0; 2]);
        assert!(ic.collisionless.is_empty());
        assert_eq!(ic.gas.len(), 4);
    }

    /// GADGET has no sink type; PartType3 is read as sinks all the same, without an
    /// accretion radius (noted), not as collisionless particles.
    #[test]
    fn gadget_part_type_3_is_read_as_sinks() {
        let mut groups = with_swift_sinks(gadget_groups());
        dataset_mut(&mut groups, "PartType3")
            .retain(|d| d.name != "SmoothingLengths" && d.name != "ParticleIDs");
        let ic = write_read("gadget-sinks", &groups, &opts(KernelKind::WendlandC2)).unwrap();
        assert_eq!(ic.sinks.len(), 2);
        assert_eq!(ic.collisionless.len(), 3);
        assert_eq!(ic.sinks.r_acc, vec![0.0; 2]);
        // IDs continue after the gas and dark matter, as for every type without them.
        assert_eq!(ic.sinks.id, vec![7, 8]);
        assert!(
            ic.notes
                .iter()
                .any(|n| n.contains("without an accretion radius")),
            "{:?}",
            ic.notes
        );
        assert!(
            ic.notes
                .iter()
                .all(|n| !n.contains("evolved as collisionless")),
            "{:?}",
            ic.notes
        );
    }

    #[test]
    fn bad_foreign_sinks_are_one_clear_line() {
        let base = with_swift_sinks(swift_groups([1.0; 3]));
        let cases: [(&str, DatasetValues, &[&str]); 3] = [
            (
                "Masses",
                DatasetValues::F64(vec![2.0, -4.0]),
                &["/PartType3/Masses of particle 91", "-4"],
            ),
            (
                "SmoothingLengths",
                DatasetValues::F64(vec![f64::NAN, 0.25]),
                &["/PartType3/SmoothingLengths of sink 90", "NaN"],
            ),
            (
                "BirthTimes",
                DatasetValues::F64(vec![0.0, f64::INFINITY]),
                &["/PartType3/BirthTimes of sink 91", "inf"],
            ),
        ];
        for (name, values, needles) in cases {
            let mut groups = base.clone();
            let d = dataset_mut(&mut groups, "PartType3");
            d.iter_mut().find(|d| d.name == name).unwrap().values = values;
            let r = write_read("swift-bad-sinks", &groups, &opts(KernelKind::WendlandC2));
            let e = r.as_ref().expect_err("refused");
            assert!(!e.contains('\n'), "{e}");
            assert!(e.contains("swift-bad-sinks.hdf5"), "{e}");
            assert_err(r, needles);
        }
        let mut groups = base;
        dataset_mut(&mut groups, "PartType3").retain(|d| d.name != "Coordinates");
        assert_err(
            write_read("swift-bad-sinks", &groups, &opts(KernelKind::WendlandC2)),
            &["missing dataset /PartType3/Coordinates"],
        );
    }

    #[test]
    fn swift_smoothing_length_is_h_times_gamma_k_over_two() {
        for kernel in KernelKind::ALL {
            let ic = write_read("swift", &swift_groups([1.0; 3]), &opts(kernel)).unwrap();
            assert_eq!(ic.format, IcFormat::Swift);
            let gamma = swift_kernel_gamma(kernel);
            for (h, h_swift) in ic.gas.h.iter().zip([0.1, 0.2, 0.3, 0.4]) {
                assert!((h - h_swift * gamma / 2.0).abs() < 1e-15, "{kernel:?}: {h}");
            }
            assert_eq!(ic.gas.mass, vec![0.25, 0.5, 0.75, 1.0]);
            assert_eq!(ic.gas.u, vec![1.0, 2.0, 3.0, 4.0]);
            assert_eq!(ic.time, 0.5);
            assert!(
                ic.notes.iter().all(|n| !n.contains("converted")),
                "{:?}",
                ic.notes
            );
        }
        // The file's own kernel wins over the run's.
        let mut groups = swift_groups([1.0; 3]);
        groups.push(group(
            "HydroScheme",
            vec![(
                "Kernel function",
                AttrValue::AsciiString("Quartic spline (M5)".into()),
            )],
            vec![],
        ));
        let ic = write_read("swift-m5", &groups, &opts(KernelKind::WendlandC2)).unwrap();
        assert!((ic.gas.h[0] - 0.1 * 2.018932 / 2.0).abs() < 1e-15);
    }

    #[test]
    fn swift_units_are_converted_to_code_units() {
        let (um, ul, ut) = (3.0, 2.0, 4.0);
        let ic = write_read(
            "swift-units",
            &swift_groups([um, ul, ut]),
            &opts(KernelKind::WendlandC2),
        )
        .unwrap();
        let g = &ic.gas;
        assert_eq!(g.pos[0], [0.125 * ul, 0.25 * ul, 0.5 * ul]);
        assert_eq!(g.vel[0], [ul / ut, -2.0 * ul / ut, 0.5 * ul / ut]);
        assert_eq!(g.mass[1], 0.5 * um);
        assert_eq!(g.u[3], 4.0 * (ul / ut) * (ul / ut));
        assert!(
            (g.h[0] - 0.1 * ul * swift_kernel_gamma(KernelKind::WendlandC2) / 2.0).abs() < 1e-15
        );
        assert_eq!(ic.time, 0.5 * ut);
        assert_eq!(ic.boundary, Boundary::Periodic([ul; 3]));
        assert!(
            ic.notes
                .iter()
                .any(|n| n.contains("converted from the file's units")),
            "{:?}",
            ic.notes
        );
    }

    #[test]
    fn missing_coordinates_and_masses_are_named() {
        let mut groups = gadget_groups();
        dataset_mut(&mut groups, "PartType0").retain(|d| d.name != "Coordinates");
        let path = scratch("no-coords");
        write_raw(&path, &groups).unwrap();
        let err = read_initial_conditions(&path, &opts(KernelKind::WendlandC2)).unwrap_err();
        assert!(
            err.contains(&path.display().to_string()) && err.contains("/PartType0/Coordinates"),
            "{err}"
        );

        let mut groups = gadget_groups();
        set_attr(
            &mut groups,
            "Header",
            "MassTable",
            AttrValue::F64Array(vec![0.0; 6]),
        );
        assert_err(
            write_read("no-mass", &groups, &opts(KernelKind::WendlandC2)),
            &["/PartType0/Masses", "MassTable[0] = 0"],
        );

        let mut groups = gadget_groups();
        groups.retain(|g| g.name != "PartType1");
        assert_err(
            write_read("no-group", &groups, &opts(KernelKind::WendlandC2)),
            &["missing group /PartType1", "3 particles"],
        );

        let mut groups = gadget_groups();
        dataset_mut(&mut groups, "PartType0")[1] =
            ds("Velocities", DatasetValues::F64x3(vec![[0.0; 3]; 3]), false);
        assert_err(
            write_read("short", &groups, &opts(KernelKind::WendlandC2)),
            &["/PartType0/Velocities has 3 entries", "4 particles"],
        );

        let mut groups = gadget_groups();
        dataset_mut(&mut groups, "PartType0")[4] = ds(
            "SmoothingLength",
            DatasetValues::F64(vec![0.1, -0.2, 0.3, 0.4]),
            false,
        );
        assert_err(
            write_read("neg-h", &groups, &opts(KernelKind::WendlandC2)),
            &["/PartType0/SmoothingLength of particle 11", "-0.1"],
        );

        let groups = vec![group("Foo", vec![], vec![])];
        assert_err(
            write_read("no-header", &groups, &opts(KernelKind::WendlandC2)),
            &["no /Header group"],
        );
    }

    #[test]
    fn missing_smoothing_lengths_are_left_to_the_neighbour_search() {
        let mut groups = gadget_groups();
        dataset_mut(&mut groups, "PartType0").retain(|d| d.name != "SmoothingLength");
        let ic = write_read("no-h", &groups, &opts(KernelKind::WendlandC2)).unwrap();
        // h = 0 is what Simulation::new fills from the k nearest neighbours.
        assert_eq!(ic.gas.h, vec![0.0; 4]);
        assert!(ic.notes.iter().any(|n| n.contains("nearest neighbours")));
    }

    #[test]
    fn entropy_ics_are_converted_with_densities_or_refused() {
        let mut groups = gadget_groups();
        set_attr(&mut groups, "Header", "Flag_Entropy_ICs", AttrValue::I32(1));
        assert_err(
            write_read("entropy", &groups, &opts(KernelKind::WendlandC2)),
            &["Flag_Entropy_ICs = 1", "/PartType0/Density", "lacks"],
        );
        // An isothermal run does not use u: the entropies are dropped.
        let isothermal = IcOptions {
            gamma: None,
            units: CODE_UNITS,
            ..opts(KernelKind::WendlandC2)
        };
        let ic = write_read("entropy-iso", &groups, &isothermal).unwrap();
        assert_eq!(ic.gas.u, vec![0.0; 4]);
        dataset_mut(&mut groups, "PartType0").push(ds(
            "Density",
            DatasetValues::F64(vec![8.0; 4]),
            false,
        ));
        let ic = write_read("entropy-rho", &groups, &opts(KernelKind::WendlandC2)).unwrap();
        // u = A rho^(gamma-1) / (gamma-1) = 1.5 * 4 * 1.5 for A = 1.5, rho = 8, gamma = 5/3.
        assert!((ic.gas.u[0] - 9.0).abs() < 1e-12, "{}", ic.gas.u[0]);
    }

    #[test]
    fn boundary_from_the_file_or_forced() {
        let mut groups = gadget_groups();
        dataset_mut(&mut groups, "PartType1")[0] = ds(
            "Coordinates",
            DatasetValues::F64x3(vec![[0.5; 3], [0.25; 3], [1.5; 3]]),
            false,
        );
        let ic = write_read("outside", &groups, &opts(KernelKind::WendlandC2)).unwrap();
        assert_eq!(ic.boundary, Boundary::Open);
        let forced = IcOptions {
            boundary: BoundaryChoice::Periodic,
            ..opts(KernelKind::WendlandC2)
        };
        assert_eq!(
            write_read("forced", &groups, &forced).unwrap().boundary,
            Boundary::Periodic([1.0; 3])
        );
        // GADGET-4 states periodicity in /Config.
        let mut g4 = gadget_groups();
        g4.push(group("Config", vec![("NTYPES", AttrValue::I32(6))], vec![]));
        assert_eq!(
            write_read("config", &g4, &opts(KernelKind::WendlandC2))
                .unwrap()
                .boundary,
            Boundary::Open
        );
        // SWIFT snapshots state it among the parameters.
        let mut sw = swift_groups([1.0; 3]);
        sw.push(group(
            "Parameters",
            vec![(
                "InitialConditions:periodic",
                AttrValue::AsciiString("0".into()),
            )],
            vec![],
        ));
        assert_eq!(
            write_read("params", &sw, &opts(KernelKind::WendlandC2))
                .unwrap()
                .boundary,
            Boundary::Open
        );
        let mut zero_box = gadget_groups();
        set_attr(&mut zero_box, "Header", "BoxSize", AttrValue::F64(0.0));
        assert_eq!(
            write_read("zero-box", &zero_box, &opts(KernelKind::WendlandC2))
                .unwrap()
                .boundary,
            Boundary::Open
        );
        assert_err(
            write_read("zero-box-forced", &zero_box, &forced),
            &["boundary = \"periodic\"", "BoxSize"],
        );
    }

    #[test]
    fn unsupported_files_are_refused_clearly() {
        let mut groups = gadget_groups();
        set_attr(
            &mut groups,
            "Header",
            "NumFilesPerSnapshot",
            AttrValue::I32(2),
        );
        assert_err(
            write_read("multi", &groups, &opts(KernelKind::WendlandC2)),
            &["NumFilesPerSnapshot = 2"],
        );
        let mut groups = gadget_groups();
        set_attr(
            &mut groups,
            "Header",
            "NumPart_ThisFile",
            AttrValue::U32Array(vec![2, 3, 0, 0, 0, 0]),
        );
        assert_err(
            write_read("part", &groups, &opts(KernelKind::WendlandC2)),
            &["NumPart_ThisFile", "NumPart_Total", "one file of several"],
        );
        let mut groups = swift_groups([1.0; 3]);
        set_attr(
            &mut groups,
            "Header",
            "Dimension",
            AttrValue::I32Array(vec![2]),
        );
        assert_err(
            write_read("2d", &groups, &opts(KernelKind::WendlandC2)),
            &["Dimension = 2"],
        );
        let mut groups = gadget_groups();
        groups.push(group(
            "Parameters",
            vec![("ComovingIntegrationOn", AttrValue::I32(1))],
            vec![],
        ));
        assert_err(
            write_read("cosmo", &groups, &opts(KernelKind::WendlandC2)),
            &["ComovingIntegrationOn", "cosmological"],
        );
        // A count whose high word would overflow 64 bits (wider attribute types than GADGET's).
        let mut groups = gadget_groups();
        groups
            .iter_mut()
            .find(|g| g.name == "Header")
            .unwrap()
            .attrs
            .retain(|(k, _)| k != "NumPart_ThisFile");
        set_attr(
            &mut groups,
            "Header",
            "NumPart_Total",
            AttrValue::F64Array(vec![1e19, 3.0, 0.0, 0.0, 0.0, 0.0]),
        );
        set_attr(
            &mut groups,
            "Header",
            "NumPart_Total_HighWord",
            AttrValue::F64Array(vec![4294967295.0, 0.0, 0.0, 0.0, 0.0, 0.0]),
        );
        assert_err(
            write_read("overflow", &groups, &opts(KernelKind::WendlandC2)),
            &[
                "NumPart_Total[0]",
                "NumPart_Total_HighWord[0] = 4294967295",
                "not a particle count",
            ],
        );
    }

    #[test]
    fn jeans_snapshots_still_read_as_before() {
        let mut p = Particles::from_state(gas_pos(), vec![[0.0; 3]; 4], vec![1.0; 4]);
        p.h = vec![0.1; 4];
        p.u = vec![2.0; 4];
        let meta = SnapshotMeta {
            time: 0.75,
            boundary: Boundary::Periodic([1.0; 3]),
            kernel: KernelKind::CubicSpline,
            gamma: 5.0 / 3.0,
            run_name: "t",
            units: CODE_UNITS,
            parameters: vec![],
        };
        let path = scratch("jeans");
        write_snapshot(&path, &gas_snapshot(&p, &meta)).unwrap();
        let ic = read_initial_conditions(&path, &opts(KernelKind::WendlandC2)).unwrap();
        assert_eq!(ic.format, IcFormat::Jeans);
        assert_eq!(
            (ic.gas.pos.clone(), ic.time, ic.boundary),
            (gas_pos(), 0.75, Boundary::Periodic([1.0; 3]))
        );
        assert!(ic.gas.h.iter().all(|h| (h - 0.1).abs() < 1e-15));
        let open = IcOptions {
            boundary: BoundaryChoice::Open,
            ..opts(KernelKind::WendlandC2)
        };
        assert_eq!(
            read_initial_conditions(&path, &open).unwrap().boundary,
            Boundary::Open
        );
    }
}
