//! Jeans particles <-> the SWIFT/GADGET snapshot layout of [`crate::hdf5_snapshot`]
//! (docs/snapshots.md says what is written and why).

use crate::hdf5_snapshot::{
    write_snapshot_from, DatasetSource, DatasetValues, GroupSource, Header, ParticleGroup,
    Snapshot, SnapshotError, UnitExponents, UnitSystem, ValueKind, Values,
};
use jeans::boundary::Boundary;
use jeans::kernel::{KernelKind, SUPPORT};
use jeans::sinks::Sinks;
use jeans::Particles;
use std::rc::Rc;

/// SWIFT's ratio `gamma_K = H / h_swift` of support radius to its smoothing length
/// (Dehnen & Aly 2012 Table 1, as SWIFT's kernel_hydro.h): SWIFT files store `h_swift`.
pub fn swift_kernel_gamma(kernel: KernelKind) -> f64 {
    match kernel {
        KernelKind::CubicSpline => 1.825742,
        KernelKind::WendlandC2 => 1.936492,
        KernelKind::WendlandC4 => 2.207940,
        KernelKind::WendlandC6 => 2.449490,
    }
}

const fn ue(mass: f64, length: f64, time: f64) -> UnitExponents {
    UnitExponents {
        mass,
        length,
        time,
        current: 0.0,
        temperature: 0.0,
    }
}

/// What a snapshot needs besides the particles.
#[derive(Clone, Debug)]
pub struct SnapshotMeta<'a> {
    pub time: f64,
    pub boundary: Boundary,
    pub kernel: KernelKind,
    pub gamma: f64,
    pub run_name: &'a str,
    pub units: UnitSystem,
    pub parameters: Vec<(String, String)>,
}

/// Code units as written until a unit system is configurable: 1 g, 1 cm, 1 s (dimensionless
/// problems such as the shock tubes are then read as cgs numbers, unchanged).
pub const CODE_UNITS: UnitSystem = UnitSystem {
    mass_cgs: 1.0,
    length_cgs: 1.0,
    time_cgs: 1.0,
};

/// Builds the snapshot of the gas particles, in particle-ID order. For an open boundary the
/// coordinates are shifted into a positive box holding every particle (yt drops particles
/// outside [0, BoxSize]) and the shift is stored in `Header/Shift`.
pub fn gas_snapshot(p: &Particles, meta: &SnapshotMeta) -> Snapshot {
    snapshot(p, &Particles::default(), meta)
}

/// Gas (PartType0) and collisionless particles (PartType1, if any) in one snapshot, each in
/// ID order, coordinates shifted into one positive box for an open boundary.
pub fn snapshot(p: &Particles, c: &Particles, meta: &SnapshotMeta) -> Snapshot {
    snapshot_with_sinks(p, c, &Sinks::default(), meta)
}

/// [`snapshot`] with sink particles as SWIFT's PartType3 (no group when there are none, so
/// a sink-free snapshot is byte for byte what [`snapshot`] always wrote). Sinks are in ID
/// order and count in the open-boundary shift.
pub fn snapshot_with_sinks(
    p: &Particles,
    c: &Particles,
    sinks: &Sinks,
    meta: &SnapshotMeta,
) -> Snapshot {
    let (mut snap, groups) = snapshot_sources(p, c, sinks, meta);
    snap.groups = groups
        .iter()
        .map(|g| ParticleGroup {
            part_type: g.part_type,
            datasets: g.datasets.iter().map(DatasetSource::to_dataset).collect(),
        })
        .collect();
    snap
}

/// Writes [`snapshot_with_sinks`] to `path` gathering one field into ID order at a time
/// (the same bytes; a run's peak memory at a snapshot is then the state and the file's
/// builder, not also a copy of every field).
pub fn write_particles_snapshot(
    path: &std::path::Path,
    p: &Particles,
    c: &Particles,
    sinks: &Sinks,
    meta: &SnapshotMeta,
) -> Result<(), SnapshotError> {
    let (snap, groups) = snapshot_sources(p, c, sinks, meta);
    write_snapshot_from(path, &snap, &groups)
}

/// The header, units and parameters of [`snapshot_with_sinks`] (no groups) and its particle
/// groups as sources that gather each field when asked.
fn snapshot_sources<'a>(
    p: &'a Particles,
    c: &'a Particles,
    sinks: &'a Sinks,
    meta: &SnapshotMeta,
) -> (Snapshot, Vec<GroupSource<'a>>) {
    let mut order: Vec<usize> = (0..p.len()).collect();
    order.sort_by_key(|&i| p.id[i]);
    let order = Rc::new(order);
    let (box_size, shift) = match meta.boundary {
        Boundary::Periodic(l) => (l, [0.0; 3]),
        Boundary::Open => {
            let mut lo = [f64::INFINITY; 3];
            let mut hi = [f64::NEG_INFINITY; 3];
            for x in p.pos.iter().chain(&c.pos).chain(&sinks.pos) {
                for k in 0..3 {
                    lo[k] = lo[k].min(x[k]);
                    hi[k] = hi[k].max(x[k]);
                }
            }
            if p.is_empty() && c.is_empty() && sinks.is_empty() {
                ([1.0; 3], [0.0; 3])
            } else {
                // A margin of 5% of the extent (at least 1 code unit of round-off room).
                let ext = (0..3).map(|k| hi[k] - lo[k]).fold(0.0, f64::max).max(1e-30);
                let margin = 0.05 * ext;
                let side = ext + 2.0 * margin;
                (
                    [side; 3],
                    [0, 1, 2].map(|k| margin - lo[k] + 0.5 * (ext - (hi[k] - lo[k]))),
                )
            }
        }
    };
    let h_swift = SUPPORT / swift_kernel_gamma(meta.kernel);
    let ds = dataset;
    let mut datasets = body_datasets(&order, &p.pos, &p.vel, &p.mass, &p.id, shift, "particles");
    datasets.extend([
        ds(
            "SmoothingLengths",
            map(&order, &p.h, move |h| h * h_swift),
            ue(0.0, 1.0, 0.0),
            "SWIFT smoothing lengths h_swift = H / gamma_K (H the kernel support radius)",
        ),
        ds(
            "Densities",
            gather(&order, &p.rho),
            ue(1.0, -3.0, 0.0),
            "SPH densities of the particles",
        ),
        ds(
            "InternalEnergies",
            gather(&order, &p.u),
            ue(0.0, 2.0, -2.0),
            "Specific internal energies of the particles",
        ),
        ds(
            "Pressures",
            gather(&order, &p.pressure),
            ue(1.0, -1.0, -2.0),
            "Pressures of the particles",
        ),
        ds(
            "Accelerations",
            gather3(&order, &p.acc),
            ue(0.0, 1.0, -2.0),
            "Accelerations of the particles",
        ),
        ds(
            "Potentials",
            gather(&order, &p.pot),
            ue(0.0, 2.0, -2.0),
            "Gravitational potentials of the particles (zero without self-gravity)",
        ),
    ]);
    // The switch's per-particle alpha, under SWIFT's name; the constant alpha leaves the
    // field zero and the snapshot as it always was.
    if p.alpha.iter().any(|&a| a != 0.0) {
        datasets.push(ds(
            "ViscosityParameters",
            gather(&order, &p.alpha),
            ue(0.0, 0.0, 0.0),
            "Viscosity alpha of the particles (the Cullen & Dehnen 2010 switch)",
        ));
    }
    let mut groups = Vec::new();
    if !p.is_empty() || c.is_empty() {
        groups.push(GroupSource {
            part_type: 0,
            datasets,
        });
    }
    if !c.is_empty() {
        let mut corder: Vec<usize> = (0..c.len()).collect();
        corder.sort_by_key(|&i| c.id[i]);
        let corder = Rc::new(corder);
        let mut datasets =
            body_datasets(&corder, &c.pos, &c.vel, &c.mass, &c.id, shift, "particles");
        datasets.extend([
            ds(
                "Accelerations",
                gather3(&corder, &c.acc),
                ue(0.0, 1.0, -2.0),
                "Accelerations of the particles",
            ),
            ds(
                "Potentials",
                gather(&corder, &c.pot),
                ue(0.0, 2.0, -2.0),
                "Gravitational potentials of the particles",
            ),
        ]);
        groups.push(GroupSource {
            part_type: 1,
            datasets,
        });
    }
    if !sinks.is_empty() {
        groups.push(sink_group(sinks, shift, meta.kernel));
    }
    let snap = Snapshot {
        header: Header {
            time: meta.time,
            box_size,
            periodic: matches!(meta.boundary, Boundary::Periodic(_)),
            dimension: 3,
            run_name: meta.run_name.into(),
            code_name: "Jeans".into(),
            code_version: env!("CARGO_PKG_VERSION").into(),
            coordinate_offset: shift,
            kernel_name: meta.kernel.name().into(),
            gamma: meta.gamma,
        },
        units: meta.units,
        groups: Vec::new(),
        parameters: meta.parameters.clone(),
    };
    (snap, groups)
}

/// `v` in the order `order`, gathered when the file is written.
fn gather<'a>(order: &Rc<Vec<usize>>, v: &'a [f64]) -> (usize, Values<'a>) {
    map(order, v, |x| x)
}

/// `f` of `v` in the order `order`, gathered when the file is written.
fn map<'a>(
    order: &Rc<Vec<usize>>,
    v: &'a [f64],
    f: impl Fn(f64) -> f64 + 'a,
) -> (usize, Values<'a>) {
    let o = Rc::clone(order);
    let make = move || DatasetValues::F64(o.iter().map(|&i| f(v[i])).collect());
    (order.len(), Values::Make(ValueKind::F64, Box::new(make)))
}

fn gather3<'a>(order: &Rc<Vec<usize>>, v: &'a [[f64; 3]]) -> (usize, Values<'a>) {
    let o = Rc::clone(order);
    let make = move || DatasetValues::F64x3(o.iter().map(|&i| v[i]).collect());
    (order.len(), Values::Make(ValueKind::F64x3, Box::new(make)))
}

/// The PartType3 group: SWIFT's sink datasets (src/sink/*/sink_io.h) where SWIFT has one,
/// and Jeans's own for what it lacks (docs/snapshots.md).
fn sink_group(s: &Sinks, shift: [f64; 3], kernel: KernelKind) -> GroupSource<'_> {
    let order = Rc::new(s.id_order());
    let gamma_k = swift_kernel_gamma(kernel);
    let ds = dataset;
    let mut datasets = body_datasets(&order, &s.pos, &s.vel, &s.mass, &s.id, shift, "sinks");
    datasets.extend([
        ds(
            "SmoothingLengths",
            map(&order, &s.r_acc, move |r| r / gamma_k),
            ue(0.0, 1.0, 0.0),
            "Accretion radius / gamma_K (SWIFT's h of a sink with a fixed cut-off radius)",
        ),
        ds(
            "AccretionRadii",
            gather(&order, &s.r_acc),
            ue(0.0, 1.0, 0.0),
            "Accretion radii r_acc of the sinks (Jeans)",
        ),
        ds(
            "SwallowedAngularMomentum",
            gather3(&order, &s.spin),
            ue(1.0, 2.0, -1.0),
            "Angular momentum about the sink of the gas it swallowed",
        ),
        ds(
            "BirthTimes",
            gather(&order, &s.formation_time),
            ue(0.0, 0.0, 1.0),
            "Times at which the sinks were born",
        ),
        ds(
            "AccretedMasses",
            gather(&order, &s.accreted_mass),
            ue(1.0, 0.0, 0.0),
            "Gas mass taken in, the group the sink formed from included (Jeans)",
        ),
        ds(
            "Accelerations",
            gather3(&order, &s.acc),
            ue(0.0, 1.0, -2.0),
            "Accelerations of the sinks",
        ),
        ds(
            "Potentials",
            gather(&order, &s.pot),
            ue(0.0, 2.0, -2.0),
            "Gravitational potentials at the sinks",
        ),
    ]);
    GroupSource {
        part_type: SINK_PART_TYPE,
        datasets,
    }
}

/// The datasets every particle type has, in ID order (`order`): coordinates shifted into
/// the box, velocities, masses and IDs; `noun` names the bodies ("particles", "sinks").
fn body_datasets<'a>(
    order: &Rc<Vec<usize>>,
    pos: &'a [[f64; 3]],
    vel: &'a [[f64; 3]],
    mass: &'a [f64],
    id: &'a [u64],
    shift: [f64; 3],
    noun: &str,
) -> Vec<DatasetSource<'a>> {
    let o = Rc::clone(order);
    let coords = move || {
        DatasetValues::F64x3(
            o.iter()
                .map(|&i| [0, 1, 2].map(|k| pos[i][k] + shift[k]))
                .collect(),
        )
    };
    let o = Rc::clone(order);
    let ids = move || DatasetValues::U64(o.iter().map(|&i| id[i]).collect());
    let n = order.len();
    vec![
        dataset(
            "Coordinates",
            (n, Values::Make(ValueKind::F64x3, Box::new(coords))),
            ue(0.0, 1.0, 0.0),
            &format!(
                "Co-moving positions of the {noun} (shifted by Header/Shift for isolated runs)"
            ),
        ),
        dataset(
            "Velocities",
            gather3(order, vel),
            ue(0.0, 1.0, -1.0),
            &format!("Peculiar velocities of the {noun}"),
        ),
        dataset(
            "Masses",
            gather(order, mass),
            ue(1.0, 0.0, 0.0),
            &format!("Masses of the {noun}"),
        ),
        dataset(
            "ParticleIDs",
            (n, Values::Make(ValueKind::U64, Box::new(ids))),
            ue(0.0, 0.0, 0.0),
            &format!("Unique IDs of the {noun}"),
        ),
    ]
}

fn dataset<'a>(
    name: &str,
    (len, values): (usize, Values<'a>),
    units: UnitExponents,
    description: &str,
) -> DatasetSource<'a> {
    DatasetSource {
        name: name.into(),
        len,
        values,
        units,
        description: description.into(),
    }
}

/// SWIFT's particle type of sinks (`swift_type_sink`, src/part_type.h).
pub const SINK_PART_TYPE: usize = 3;

/// What a snapshot file holds, in Jeans's variables.
#[derive(Clone, Debug)]
pub struct SnapshotParticles {
    pub gas: Particles,
    pub collisionless: Particles,
    /// PartType3, in file (ID) order; empty when the file has none.
    pub sinks: Sinks,
    pub boundary: Boundary,
    pub time: f64,
}

/// Gas (PartType0) and collisionless (PartType1) particles from one file; either group may
/// be absent, not both (a file of sinks alone is read too), and sinks (PartType3, see
/// [`sinks_from_group`]). Coordinates of an isolated run are shifted back by `Header/Shift`.
/// In each group `Coordinates` and `Masses` are required; `Velocities`, `ParticleIDs`,
/// `SmoothingLengths` (SWIFT convention, converted with the file's kernel) and
/// `InternalEnergies` are optional (zero, 0..N, from k nearest neighbours, zero). Every bad
/// value is reported with the file, the dataset, the particle and the value.
pub fn particles_from_file(
    path: &std::path::Path,
    kernel: KernelKind,
) -> Result<SnapshotParticles, String> {
    take_particles(&mut read_particle_datasets(path)?, path, kernel)
}

/// The snapshot in `path` with only the datasets that [`particles_from_snapshot`] reads.
pub fn read_particle_datasets(path: &std::path::Path) -> Result<Snapshot, String> {
    crate::hdf5_snapshot::read_snapshot_datasets(path, &particle_dataset).map_err(|e| e.to_string())
}

/// [`particles_from_snapshot`], the datasets moved out of `snap` (its groups are left
/// empty) rather than copied.
pub fn take_particles(
    snap: &mut Snapshot,
    path: &std::path::Path,
    kernel: KernelKind,
) -> Result<SnapshotParticles, String> {
    let groups = std::mem::take(&mut snap.groups);
    particles_from_groups(&snap.header, groups, path, kernel)
}

/// The datasets [`particles_from_snapshot`] reads of a group of type `part_type`.
fn particle_dataset(part_type: usize, name: &str) -> bool {
    if part_type == SINK_PART_TYPE {
        SINK_DATASETS.contains(&name) || name == "SmoothingLengths"
    } else {
        matches!(
            name,
            "Coordinates"
                | "Velocities"
                | "Masses"
                | "ParticleIDs"
                | "SmoothingLengths"
                | "InternalEnergies"
        )
    }
}

/// [`particles_from_file`] on a snapshot already read from `path` (named in the errors).
pub fn particles_from_snapshot(
    snap: &Snapshot,
    path: &std::path::Path,
    kernel: KernelKind,
) -> Result<SnapshotParticles, String> {
    let groups = (snap.groups.iter())
        .map(|g| ParticleGroup {
            part_type: g.part_type,
            datasets: (g.datasets.iter())
                .filter(|d| particle_dataset(g.part_type, &d.name))
                .cloned()
                .collect(),
        })
        .collect();
    particles_from_groups(&snap.header, groups, path, kernel)
}

/// [`particles_from_snapshot`] of `groups` (taken apart) under `header`.
fn particles_from_groups(
    header: &Header,
    mut groups: Vec<ParticleGroup>,
    path: &std::path::Path,
    kernel: KernelKind,
) -> Result<SnapshotParticles, String> {
    let mut group = |pt: usize| -> Result<Particles, String> {
        match groups.iter_mut().find(|g| g.part_type == pt) {
            Some(g) => group_particles(header, g, path, kernel),
            None => Ok(Particles::default()),
        }
    };
    let (gas, collisionless) = (group(0)?, group(1)?);
    let sinks = match groups.iter().find(|g| g.part_type == SINK_PART_TYPE) {
        Some(g) => sinks_from_group(header, g, path, kernel)?,
        None => Sinks::default(),
    };
    if gas.is_empty() && collisionless.is_empty() && sinks.is_empty() {
        return Err(format!(
            "{}: no gas (/PartType0), collisionless (/PartType1) or sink (/PartType3) particles",
            path.display()
        ));
    }
    let boundary = if header.periodic {
        Boundary::Periodic(header.box_size)
    } else {
        Boundary::Open
    };
    Ok(SnapshotParticles {
        gas,
        collisionless,
        sinks,
        boundary,
        time: header.time,
    })
}

/// The sinks of a Jeans (or SWIFT) snapshot's PartType3. `Coordinates` and `Masses` are
/// required, as for gas; `Velocities` and `ParticleIDs` default as for gas; the accretion
/// radius is `AccretionRadii`, else SWIFT's `SmoothingLengths` times gamma_K of the file's
/// kernel (else `kernel`'s), else 0; `SwallowedAngularMomentum`, `BirthTimes`, `AccretedMasses`,
/// `Accelerations` and `Potentials` default to 0. Bad values: [`check_sinks`].
pub fn sinks_from_group(
    header: &Header,
    g: &ParticleGroup,
    path: &std::path::Path,
    kernel: KernelKind,
) -> Result<Sinks, String> {
    let where_ = path.display();
    let pt = g.part_type;
    let find = |name: &str| g.datasets.iter().find(|d| d.name == name);
    let vec3 = |name: &str| -> Result<Option<Vec<[f64; 3]>>, String> {
        match find(name).map(|d| &d.values) {
            None => Ok(None),
            Some(DatasetValues::F64x3(v)) => Ok(Some(v.clone())),
            Some(_) => Err(format!(
                "{where_}: /PartType{pt}/{name} must be an N x 3 float dataset"
            )),
        }
    };
    let scalar = |name: &str| -> Result<Option<Vec<f64>>, String> {
        match find(name).map(|d| &d.values) {
            None => Ok(None),
            Some(DatasetValues::F64(v)) => Ok(Some(v.clone())),
            Some(_) => Err(format!(
                "{where_}: /PartType{pt}/{name} must be a 1-D float dataset"
            )),
        }
    };
    let mut pos = vec3("Coordinates")?
        .ok_or_else(|| format!("{where_}: missing dataset /PartType{pt}/Coordinates"))?;
    let n = pos.len();
    let mass = scalar("Masses")?
        .ok_or_else(|| format!("{where_}: missing dataset /PartType{pt}/Masses"))?;
    let id = match find("ParticleIDs").map(|d| &d.values) {
        Some(DatasetValues::U64(v)) => v.clone(),
        Some(_) => {
            return Err(format!(
                "{where_}: /PartType{pt}/ParticleIDs must be integers"
            ))
        }
        None => (0..n as u64).collect(),
    };
    let mut names = SINK_DATASETS;
    let r_acc = match scalar("AccretionRadii")? {
        Some(r) => r,
        None => {
            names[4] = "SmoothingLengths";
            let file_kernel = KernelKind::from_name(&header.kernel_name).unwrap_or(kernel);
            let gamma_k = swift_kernel_gamma(file_kernel);
            scalar("SmoothingLengths")?
                .map(|h| h.into_iter().map(|h| h * gamma_k).collect())
                .unwrap_or_else(|| vec![0.0; n])
        }
    };
    if !header.periodic {
        let s = header.coordinate_offset;
        for x in pos.iter_mut() {
            *x = [x[0] - s[0], x[1] - s[1], x[2] - s[2]];
        }
    }
    let zero3 = || vec![[0.0; 3]; n];
    let zero = || vec![0.0; n];
    let sinks = Sinks {
        id,
        pos,
        vel: vec3("Velocities")?.unwrap_or_else(zero3),
        mass,
        r_acc,
        spin: vec3("SwallowedAngularMomentum")?.unwrap_or_else(zero3),
        accreted_mass: scalar("AccretedMasses")?.unwrap_or_else(zero),
        formation_time: scalar("BirthTimes")?.unwrap_or_else(zero),
        acc: vec3("Accelerations")?.unwrap_or_else(zero3),
        pot: scalar("Potentials")?.unwrap_or_else(zero),
    };
    check_sinks(&where_.to_string(), pt, &sinks, names)?;
    Ok(sinks)
}

/// Dataset names of the [`Sinks`] fields, in the order [`check_sinks`] takes them: id,
/// position, velocity, mass, r_acc, spin, accreted mass, formation time, acc, pot.
pub(crate) const SINK_DATASETS: [&str; 10] = [
    "ParticleIDs",
    "Coordinates",
    "Velocities",
    "Masses",
    "AccretionRadii",
    "SwallowedAngularMomentum",
    "AccretedMasses",
    "BirthTimes",
    "Accelerations",
    "Potentials",
];

/// Refuses sinks whose fields do not all have one entry per sink, non-finite values, a mass
/// <= 0 or a negative accretion radius or accreted mass, naming the file, the dataset
/// (`names`, in [`SINK_DATASETS`] order), the sink and the value.
pub(crate) fn check_sinks(
    file: &str,
    pt: usize,
    s: &Sinks,
    names: [&str; 10],
) -> Result<(), String> {
    let n = s.pos.len();
    let lens = [
        s.id.len(),
        n,
        s.vel.len(),
        s.mass.len(),
        s.r_acc.len(),
        s.spin.len(),
        s.accreted_mass.len(),
        s.formation_time.len(),
        s.acc.len(),
        s.pot.len(),
    ];
    if let Some(k) = (0..10).find(|&k| lens[k] != n) {
        return Err(format!(
            "{file}: /PartType{pt}/{} has {} entries for {n} coordinates",
            names[k], lens[k]
        ));
    }
    let bad = |k: usize, i: usize, value: String, why: &str| {
        Err(format!(
            "{file}: /PartType{pt}/{} of sink {} (index {i}) = {value}: {why}",
            names[k], s.id[i]
        ))
    };
    let finite3 = |v: &[f64; 3]| v.iter().all(|x| x.is_finite());
    for i in 0..n {
        for (k, v) in [
            (1, &s.pos[i]),
            (2, &s.vel[i]),
            (5, &s.spin[i]),
            (8, &s.acc[i]),
        ] {
            if !finite3(v) {
                return bad(k, i, format!("{v:?}"), "must be finite");
            }
        }
        if !(s.mass[i].is_finite() && s.mass[i] > 0.0) {
            return bad(3, i, format!("{}", s.mass[i]), "must be finite and > 0");
        }
        for (k, v) in [(4, s.r_acc[i]), (6, s.accreted_mass[i])] {
            if !(v.is_finite() && v >= 0.0) {
                return bad(k, i, format!("{v}"), "must be finite and >= 0");
            }
        }
        for (k, v) in [(7, s.formation_time[i]), (9, s.pot[i])] {
            if !v.is_finite() {
                return bad(k, i, format!("{v}"), "must be finite");
            }
        }
    }
    Ok(())
}

fn group_particles(
    header: &Header,
    gas: &mut ParticleGroup,
    path: &std::path::Path,
    kernel: KernelKind,
) -> Result<Particles, String> {
    let where_ = path.display();
    let pt = gas.part_type;
    // Each dataset's values are moved out, so that they are not held twice.
    let mut take = |name: &str| {
        (gas.datasets.iter_mut())
            .find(|d| d.name == name)
            .map(|d| std::mem::replace(&mut d.values, DatasetValues::F64(Vec::new())))
    };
    let vec3 = |name: &str, v: Option<DatasetValues>| -> Result<Option<Vec<[f64; 3]>>, String> {
        match v {
            None => Ok(None),
            Some(DatasetValues::F64x3(v)) => Ok(Some(v)),
            Some(_) => Err(format!(
                "{where_}: /PartType{pt}/{name} must be an N x 3 float dataset"
            )),
        }
    };
    let scalar = |name: &str, v: Option<DatasetValues>| -> Result<Option<Vec<f64>>, String> {
        match v {
            None => Ok(None),
            Some(DatasetValues::F64(v)) => Ok(Some(v)),
            Some(DatasetValues::U64(v)) => Ok(Some(v.into_iter().map(|x| x as f64).collect())),
            Some(_) => Err(format!(
                "{where_}: /PartType{pt}/{name} must be a 1-D dataset"
            )),
        }
    };
    let mut pos = vec3("Coordinates", take("Coordinates"))?
        .ok_or_else(|| format!("{where_}: missing dataset /PartType{pt}/Coordinates"))?;
    let n = pos.len();
    let mass = scalar("Masses", take("Masses"))?
        .ok_or_else(|| format!("{where_}: missing dataset /PartType{pt}/Masses"))?;
    let vel = vec3("Velocities", take("Velocities"))?.unwrap_or_else(|| vec![[0.0; 3]; n]);
    let ids: Vec<u64> = match take("ParticleIDs") {
        Some(DatasetValues::U64(v)) => v,
        Some(_) => {
            return Err(format!(
                "{where_}: /PartType{pt}/ParticleIDs must be integers"
            ))
        }
        None => (0..n as u64).collect(),
    };
    let file_kernel = KernelKind::from_name(&header.kernel_name).unwrap_or(kernel);
    let h = scalar("SmoothingLengths", take("SmoothingLengths"))?
        .map(|h| {
            h.into_iter()
                .map(|h| h * swift_kernel_gamma(file_kernel) / SUPPORT)
                .collect()
        })
        .unwrap_or_else(|| vec![0.0; n]);
    let u = scalar("InternalEnergies", take("InternalEnergies"))?.unwrap_or_else(|| vec![0.0; n]);
    for (name, len) in [
        ("Masses", mass.len()),
        ("Velocities", vel.len()),
        ("ParticleIDs", ids.len()),
        ("SmoothingLengths", h.len()),
        ("InternalEnergies", u.len()),
    ] {
        if len != n {
            return Err(format!(
                "{where_}: /PartType{pt}/{name} has {len} entries for {n} coordinates"
            ));
        }
    }
    if !header.periodic {
        let s = header.coordinate_offset;
        for x in pos.iter_mut() {
            *x = [x[0] - s[0], x[1] - s[1], x[2] - s[2]];
        }
    }
    let mut p = Particles::from_state(pos, vel, mass);
    p.id = ids;
    p.h = h;
    p.u = u;
    check_values(
        &where_.to_string(),
        pt,
        [
            "Coordinates",
            "Velocities",
            "Masses",
            "SmoothingLengths",
            "InternalEnergies",
        ],
        &p,
    )?;
    Ok(p)
}

/// Refuses non-finite positions and velocities, masses <= 0, negative smoothing lengths or
/// energies, naming the file, the dataset (`names`: coordinates, velocities, masses, h, u),
/// the particle and the value.
pub(crate) fn check_values(
    file: &str,
    pt: usize,
    names: [&str; 5],
    p: &Particles,
) -> Result<(), String> {
    let bad = |k: usize, i: usize, value: String, why: &str| {
        Err(format!(
            "{file}: /PartType{pt}/{} of particle {} (index {i}) = {value}: {why}",
            names[k], p.id[i]
        ))
    };
    for i in 0..p.len() {
        if !p.pos[i].iter().all(|x| x.is_finite()) {
            return bad(0, i, format!("{:?}", p.pos[i]), "must be finite");
        }
        if !p.vel[i].iter().all(|x| x.is_finite()) {
            return bad(1, i, format!("{:?}", p.vel[i]), "must be finite");
        }
        if !(p.mass[i].is_finite() && p.mass[i] > 0.0) {
            return bad(2, i, format!("{}", p.mass[i]), "must be finite and > 0");
        }
        if !(p.h[i].is_finite() && p.h[i] >= 0.0) {
            return bad(3, i, format!("{}", p.h[i]), "must be finite and >= 0");
        }
        if !(p.u[i].is_finite() && p.u[i] >= 0.0) {
            return bad(4, i, format!("{}", p.u[i]), "must be finite and >= 0");
        }
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::hdf5_snapshot::write_snapshot;

    /// The streamed writer of a run's snapshots writes the bytes of the snapshot built in
    /// memory: gas with the switch's alpha, collisionless particles and sinks, isolated
    /// (shifted coordinates) and periodic.
    #[test]
    fn streamed_snapshot_is_the_built_one() {
        let (mut gas, periodic) = jeans::ics::lattice::uniform_box(3, 1.0, 1.0, 0.2, 5, 1.3);
        gas.u = vec![1.0; gas.len()];
        gas.h = vec![0.4; gas.len()];
        gas.alpha = (0..gas.len()).map(|i| 0.1 + 0.01 * i as f64).collect();
        gas.id.reverse();
        let (pos, vel, mass) = jeans::ics::sphere::plummer(5, 1.0, 1.0, 10.0, 9);
        let mut dm = Particles::from_state(pos, vel, mass);
        dm.id = vec![1004, 1001, 1003, 1000, 1002];
        let mut sinks = Sinks::with_len(2);
        sinks.id = vec![2001, 2000];
        sinks.pos = vec![[0.25, 0.5, 0.75], [0.5, 0.5, 0.5]];
        sinks.mass = vec![0.5, 0.25];
        sinks.r_acc = vec![0.05, 0.1];
        let dir = std::env::temp_dir().join(format!("jeans-streamed-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        for (k, boundary) in [Boundary::Open, periodic].into_iter().enumerate() {
            let meta = SnapshotMeta {
                time: 0.25,
                boundary,
                kernel: KernelKind::CubicSpline,
                gamma: 5.0 / 3.0,
                run_name: "streamed",
                units: CODE_UNITS,
                parameters: vec![("time:t_end".into(), "1.0".into())],
            };
            let (a, b) = (
                dir.join(format!("a{k}.hdf5")),
                dir.join(format!("b{k}.hdf5")),
            );
            write_snapshot(&a, &snapshot_with_sinks(&gas, &dm, &sinks, &meta)).unwrap();
            write_particles_snapshot(&b, &gas, &dm, &sinks, &meta).unwrap();
            assert_eq!(
                std::fs::read(&a).unwrap(),
                std::fs::read(&b).unwrap(),
                "{boundary:?}"
            );
        }
        std::fs::remove_dir_all(&dir).ok();
    }
}
