//! `jeans forces`: gravity of every particle of a snapshot or initial-conditions file, once,
//! by the FMM or the direct sum, written back as the same file with `Accelerations` and
//! `Potentials` added to each particle group (a SWIFT or GADGET file: as the Jeans snapshot
//! of its particles).

use jeans::boundary::Boundary;
use jeans::gravity::direct::direct_gravity;
use jeans::gravity::fmm::{fmm_gravity, GravityParams};
use jeans::tree::{SplitRule, Tree};
use jeans_io::hdf5_snapshot::{
    read_snapshot, write_snapshot, Dataset, DatasetValues, Snapshot, UnitExponents,
};
use std::path::Path;
use std::time::Instant;

/// A Jeans snapshot as it is; a SWIFT or GADGET file (snapshot or initial conditions)
/// through the initial-conditions reader, as the Jeans snapshot of its particles (gas,
/// collisionless, sinks; in the file's units), so that a peer's file can be timed directly.
fn read_any(input: &Path) -> Result<Snapshot, String> {
    use jeans_io::initial_conditions::{read_initial_conditions, BoundaryChoice, IcFormat};
    let opts = jeans_io::initial_conditions::IcOptions {
        kernel: jeans::kernel::KernelKind::WendlandC2,
        boundary: BoundaryChoice::Auto,
        gamma: None,
        units: jeans_io::snapshot::CODE_UNITS,
    };
    let ic = read_initial_conditions(input, &opts)?;
    if ic.format == IcFormat::Jeans {
        return read_snapshot(input).map_err(|e| e.to_string());
    }
    for note in &ic.notes {
        eprintln!("jeans forces: {}: {note}", input.display());
    }
    let meta = jeans_io::snapshot::SnapshotMeta {
        time: ic.time,
        boundary: ic.boundary,
        kernel: opts.kernel,
        gamma: 5.0 / 3.0,
        run_name: "jeans forces",
        units: jeans_io::snapshot::CODE_UNITS,
        parameters: Vec::new(),
    };
    Ok(jeans_io::snapshot::snapshot_with_sinks(
        &ic.gas,
        &ic.collisionless,
        &ic.sinks,
        &meta,
    ))
}

pub fn forces(
    input: &Path,
    output: &Path,
    params: GravityParams,
    softening: f64,
    direct: bool,
) -> Result<(), String> {
    if !(softening.is_finite() && softening >= 0.0) {
        return Err(format!("--softening {softening}: must be finite and >= 0"));
    }
    let mut snap = read_any(input)?;
    if snap.header.periodic {
        return Err(format!(
            "{}: periodic box: gravity needs Ewald summation, which is not implemented",
            input.display()
        ));
    }
    // All particle types together: (group, index in group) for every particle.
    let mut pos = Vec::new();
    let mut mass = Vec::new();
    let mut owner = Vec::new();
    for (g, group) in snap.groups.iter().enumerate() {
        let find = |name: &str| {
            group
                .datasets
                .iter()
                .find(|d| d.name == name)
                .map(|d| &d.values)
        };
        let Some(DatasetValues::F64x3(x)) = find("Coordinates") else {
            return Err(format!(
                "{}: /PartType{}/Coordinates missing or not N x 3",
                input.display(),
                group.part_type
            ));
        };
        let Some(DatasetValues::F64(m)) = find("Masses") else {
            return Err(format!(
                "{}: /PartType{}/Masses missing (per-particle masses are required)",
                input.display(),
                group.part_type
            ));
        };
        for (i, (xi, mi)) in x.iter().zip(m).enumerate() {
            if !xi.iter().all(|v| v.is_finite()) {
                return Err(format!(
                    "{}: /PartType{}/Coordinates of particle index {i} = {xi:?}: must be finite",
                    input.display(),
                    group.part_type
                ));
            }
            if !(mi.is_finite() && *mi > 0.0) {
                return Err(format!(
                    "{}: /PartType{}/Masses of particle index {i} = {mi}: must be finite and > 0",
                    input.display(),
                    group.part_type
                ));
            }
            pos.push(*xi);
            mass.push(*mi);
            owner.push((g, i));
        }
    }
    let n = pos.len();
    let t0 = Instant::now();
    let (acc, pot) = if direct {
        let d = direct_gravity(&pos, &mass, &vec![softening; n], params.g);
        (d.acc, d.pot)
    } else {
        let (tree, order) = Tree::build(
            &pos,
            jeans::tree::DEFAULT_LEAF_SIZE,
            SplitRule::Midpoint,
            Boundary::Open,
        );
        let tpos: Vec<[f64; 3]> = order.iter().map(|&i| pos[i]).collect();
        let tmass: Vec<f64> = order.iter().map(|&i| mass[i]).collect();
        let r = fmm_gravity(&tree, &tpos, &tmass, &vec![softening; n], &params)?;
        // Back to file order.
        let mut acc = vec![[0.0; 3]; n];
        let mut pot = vec![0.0; n];
        for (k, &i) in order.iter().enumerate() {
            acc[i] = r.acc[k];
            pot[i] = r.pot[k];
        }
        (acc, pot)
    };
    let wall = t0.elapsed().as_secs_f64();
    let mut per_group: Vec<(Vec<[f64; 3]>, Vec<f64>)> = snap
        .groups
        .iter()
        .map(|_| (Vec::new(), Vec::new()))
        .collect();
    for (k, &(g, _)) in owner.iter().enumerate() {
        per_group[g].0.push(acc[k]);
        per_group[g].1.push(pot[k]);
    }
    let units_acc = UnitExponents {
        length: 1.0,
        time: -2.0,
        ..Default::default()
    };
    let units_pot = UnitExponents {
        length: 2.0,
        time: -2.0,
        ..Default::default()
    };
    for (group, (a, p)) in snap.groups.iter_mut().zip(per_group) {
        group
            .datasets
            .retain(|d| d.name != "Accelerations" && d.name != "Potentials");
        let how = if direct {
            "direct summation"
        } else {
            "fast multipole method"
        };
        group.datasets.push(Dataset {
            name: "Accelerations".into(),
            values: DatasetValues::F64x3(a),
            units: units_acc,
            description: format!("Gravitational accelerations ({how})"),
        });
        group.datasets.push(Dataset {
            name: "Potentials".into(),
            values: DatasetValues::F64(p),
            units: units_pot,
            description: format!("Gravitational potentials ({how})"),
        });
    }
    write_snapshot(output, &snap).map_err(|e| format!("cannot write the result: {e}"))?;
    let w = 0.5 * mass.iter().zip(&pot).map(|(m, p)| m * p).sum::<f64>();
    eprintln!(
        "jeans forces: {n} particles, {} in {wall:.2} s; potential energy {w:.8e}; written to {}",
        if direct {
            "direct sum".to_string()
        } else {
            format!("FMM order {} theta {}", params.order, params.theta)
        },
        output.display()
    );
    Ok(())
}
