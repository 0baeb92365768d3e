//! Jeans particles <-> the SWIFT/GADGET snapshot layout of [`crate::hdf5_snapshot`]
//! (docs/snapshots.md says what is written and why).

use crate::hdf5_snapshot::{
    Dataset, DatasetValues, Header, ParticleGroup, Snapshot, UnitExponents, UnitSystem,
};
use jeans::boundary::Boundary;
use jeans::kernel::{KernelKind, SUPPORT};
use jeans::Particles;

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
    let mut order: Vec<usize> = (0..p.len()).collect();
    order.sort_by_key(|&i| p.id[i]);
    let (box_size, shift) = match meta.boundary {
        Boundary::Periodic(l) => (l, [0.0; 3]),
        Boundary::Open => {
            let mut lo = [f64::INFINITY; 3];
            let mut hi = [f64::NEG_INFINITY; 3];
            for x in p.pos.iter().chain(&c.pos) {
                for k in 0..3 {
                    lo[k] = lo[k].min(x[k]);
                    hi[k] = hi[k].max(x[k]);
                }
            }
            if p.is_empty() && c.is_empty() {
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
    let f = |v: &[f64]| DatasetValues::F64(order.iter().map(|&i| v[i]).collect());
    let f3 = |v: &[[f64; 3]]| DatasetValues::F64x3(order.iter().map(|&i| v[i]).collect());
    let h_swift = SUPPORT / swift_kernel_gamma(meta.kernel);
    let coords: Vec<[f64; 3]> = order
        .iter()
        .map(|&i| [0, 1, 2].map(|k| p.pos[i][k] + shift[k]))
        .collect();
    let ds = |name: &str, values, units, description: &str| Dataset {
        name: name.into(),
        values,
        units,
        description: description.into(),
    };
    let gas = ParticleGroup {
        part_type: 0,
        datasets: vec![
            ds(
                "Coordinates",
                DatasetValues::F64x3(coords),
                ue(0.0, 1.0, 0.0),
                "Co-moving positions of the particles (shifted by Header/Shift for isolated runs)",
            ),
            ds(
                "Velocities",
                f3(&p.vel),
                ue(0.0, 1.0, -1.0),
                "Peculiar velocities of the particles",
            ),
            ds(
                "Masses",
                f(&p.mass),
                ue(1.0, 0.0, 0.0),
                "Masses of the particles",
            ),
            ds(
                "ParticleIDs",
                DatasetValues::U64(order.iter().map(|&i| p.id[i]).collect()),
                ue(0.0, 0.0, 0.0),
                "Unique IDs of the particles",
            ),
            ds(
                "SmoothingLengths",
                DatasetValues::F64(order.iter().map(|&i| p.h[i] * h_swift).collect()),
                ue(0.0, 1.0, 0.0),
                "SWIFT smoothing lengths h_swift = H / gamma_K (H the kernel support radius)",
            ),
            ds(
                "Densities",
                f(&p.rho),
                ue(1.0, -3.0, 0.0),
                "SPH densities of the particles",
            ),
            ds(
                "InternalEnergies",
                f(&p.u),
                ue(0.0, 2.0, -2.0),
                "Specific internal energies of the particles",
            ),
            ds(
                "Pressures",
                f(&p.pressure),
                ue(1.0, -1.0, -2.0),
                "Pressures of the particles",
            ),
            ds(
                "Accelerations",
                f3(&p.acc),
                ue(0.0, 1.0, -2.0),
                "Accelerations of the particles",
            ),
            ds(
                "Potentials",
                f(&p.pot),
                ue(0.0, 2.0, -2.0),
                "Gravitational potentials of the particles (zero without self-gravity)",
            ),
        ],
    };
    let mut groups = Vec::new();
    if !p.is_empty() || c.is_empty() {
        groups.push(gas);
    }
    if !c.is_empty() {
        let mut corder: Vec<usize> = (0..c.len()).collect();
        corder.sort_by_key(|&i| c.id[i]);
        let cf = |v: &[f64]| DatasetValues::F64(corder.iter().map(|&i| v[i]).collect());
        let cf3 = |v: &[[f64; 3]]| DatasetValues::F64x3(corder.iter().map(|&i| v[i]).collect());
        let coords = corder
            .iter()
            .map(|&i| [0, 1, 2].map(|k| c.pos[i][k] + shift[k]))
            .collect();
        groups.push(ParticleGroup {
            part_type: 1,
            datasets: vec![
                ds("Coordinates", DatasetValues::F64x3(coords), ue(0.0, 1.0, 0.0), "Co-moving positions of the particles (shifted by Header/Shift for isolated runs)"),
                ds("Velocities", cf3(&c.vel), ue(0.0, 1.0, -1.0), "Peculiar velocities of the particles"),
                ds("Masses", cf(&c.mass), ue(1.0, 0.0, 0.0), "Masses of the particles"),
                ds("ParticleIDs", DatasetValues::U64(corder.iter().map(|&i| c.id[i]).collect()), ue(0.0, 0.0, 0.0), "Unique IDs of the particles"),
                ds("Accelerations", cf3(&c.acc), ue(0.0, 1.0, -2.0), "Accelerations of the particles"),
                ds("Potentials", cf(&c.pot), ue(0.0, 2.0, -2.0), "Gravitational potentials of the particles"),
            ],
        });
    }
    Snapshot {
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
        groups,
        parameters: meta.parameters.clone(),
    }
}

/// Gas (PartType0) and collisionless (PartType1) particles from one file; either group may
/// be absent, not both. Coordinates of an isolated run are shifted back by `Header/Shift`.
/// In each group `Coordinates` and `Masses` are required; `Velocities`, `ParticleIDs`,
/// `SmoothingLengths` (SWIFT convention, converted with the file's kernel) and
/// `InternalEnergies` are optional (zero, 0..N, from k nearest neighbours, zero). Every bad
/// value is reported with the file, the dataset, the particle and the value.
pub fn particles_from_file(
    path: &std::path::Path,
    kernel: KernelKind,
) -> Result<(Particles, Particles, Boundary, f64), String> {
    let snap = crate::hdf5_snapshot::read_snapshot(path).map_err(|e| e.to_string())?;
    particles_from_snapshot(&snap, path, kernel)
}

/// [`particles_from_file`] on a snapshot already read from `path` (named in the errors).
pub fn particles_from_snapshot(
    snap: &Snapshot,
    path: &std::path::Path,
    kernel: KernelKind,
) -> Result<(Particles, Particles, Boundary, f64), String> {
    let group = |pt: usize| -> Result<Particles, String> {
        match snap.groups.iter().find(|g| g.part_type == pt) {
            Some(g) => group_particles(snap, g, path, kernel),
            None => Ok(Particles::default()),
        }
    };
    let (gas, collisionless) = (group(0)?, group(1)?);
    if gas.is_empty() && collisionless.is_empty() {
        return Err(format!(
            "{}: no gas (/PartType0) or collisionless (/PartType1) particles",
            path.display()
        ));
    }
    let boundary = if snap.header.periodic {
        Boundary::Periodic(snap.header.box_size)
    } else {
        Boundary::Open
    };
    Ok((gas, collisionless, boundary, snap.header.time))
}

fn group_particles(
    snap: &crate::hdf5_snapshot::Snapshot,
    gas: &crate::hdf5_snapshot::ParticleGroup,
    path: &std::path::Path,
    kernel: KernelKind,
) -> Result<Particles, String> {
    let where_ = path.display();
    let pt = gas.part_type;
    let find = |name: &str| gas.datasets.iter().find(|d| d.name == name);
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
            Some(DatasetValues::U64(v)) => Ok(Some(v.iter().map(|&x| x as f64).collect())),
            Some(_) => Err(format!(
                "{where_}: /PartType{pt}/{name} must be a 1-D dataset"
            )),
        }
    };
    let mut pos = vec3("Coordinates")?
        .ok_or_else(|| format!("{where_}: missing dataset /PartType{pt}/Coordinates"))?;
    let n = pos.len();
    let mass = scalar("Masses")?
        .ok_or_else(|| format!("{where_}: missing dataset /PartType{pt}/Masses"))?;
    let vel = vec3("Velocities")?.unwrap_or_else(|| vec![[0.0; 3]; n]);
    let ids: Vec<u64> = match find("ParticleIDs").map(|d| &d.values) {
        Some(DatasetValues::U64(v)) => v.clone(),
        Some(_) => {
            return Err(format!(
                "{where_}: /PartType{pt}/ParticleIDs must be integers"
            ))
        }
        None => (0..n as u64).collect(),
    };
    let file_kernel = KernelKind::from_name(&snap.header.kernel_name).unwrap_or(kernel);
    let h = scalar("SmoothingLengths")?
        .map(|h| {
            h.into_iter()
                .map(|h| h * swift_kernel_gamma(file_kernel) / SUPPORT)
                .collect()
        })
        .unwrap_or_else(|| vec![0.0; n]);
    let u = scalar("InternalEnergies")?.unwrap_or_else(|| vec![0.0; n]);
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
    if !snap.header.periodic {
        let s = snap.header.coordinate_offset;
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
