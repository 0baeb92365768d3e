//! `jeans info`: the header of a snapshot and summary numbers of its particles.

use crate::hdf5_snapshot::{read_snapshot, DatasetValues};
use crate::snapshot::{particles_from_snapshot, CODE_UNITS};
use jeans::diagnostics::Budget;
use jeans::kernel::{KernelKind, SUPPORT};
use jeans::Particles;
use std::fmt::Write;
use std::path::Path;

/// The report printed by `jeans info`, one `key: value` per line.
pub fn summary(path: &Path) -> Result<String, String> {
    let snap = read_snapshot(path).map_err(|e| e.to_string())?;
    let h = &snap.header;
    // An unknown kernel name only changes the h conversion, and says so.
    let kernel = KernelKind::from_name(&h.kernel_name);
    let (gas, coll, _, _) = particles_from_snapshot(&snap, path, kernel.unwrap_or_default())?;
    let mut s = String::new();
    let u = &snap.units;
    let _ = writeln!(s, "file: {}", path.display());
    let _ = writeln!(s, "run name: {}", h.run_name);
    let _ = writeln!(s, "code: {} {}", h.code_name, h.code_version);
    let _ = writeln!(s, "time: {}", h.time);
    let _ = writeln!(
        s,
        "box: {} x {} x {}, periodic: {}",
        h.box_size[0],
        h.box_size[1],
        h.box_size[2],
        if h.periodic { "yes" } else { "no" }
    );
    if !h.periodic {
        let o = h.coordinate_offset;
        let _ = writeln!(
            s,
            "coordinate shift (undone on reading): [{}, {}, {}]",
            o[0], o[1], o[2]
        );
    }
    let _ = writeln!(
        s,
        "kernel: {}{} (support H = {SUPPORT} h)",
        h.kernel_name,
        if kernel.is_none() {
            " (not a Jeans kernel: h read as wendland_c2)"
        } else {
            ""
        }
    );
    let _ = writeln!(s, "adiabatic index: {}", h.gamma);
    let _ = writeln!(
        s,
        "units: mass {} g, length {} cm, time {} s{}",
        u.mass_cgs,
        u.length_cgs,
        u.time_cgs,
        if *u == CODE_UNITS {
            " (code units: dimensionless)"
        } else {
            ""
        }
    );
    if let Some((_, eos)) = snap.parameters.iter().find(|(k, _)| k == "hydro:eos") {
        let _ = writeln!(s, "equation of state: {eos}");
    }
    let counts: Vec<String> = snap
        .groups
        .iter()
        .map(|g| {
            format!(
                "PartType{} {}",
                g.part_type,
                g.datasets.first().map_or(0, |d| d.values.len())
            )
        })
        .collect();
    let _ = writeln!(s, "particles: {}", counts.join(", "));
    let rho = snap
        .groups
        .iter()
        .find(|g| g.part_type == 0)
        .and_then(|g| g.datasets.iter().find(|d| d.name == "Densities"))
        .and_then(|d| match &d.values {
            DatasetValues::F64(v) => Some(v.clone()),
            _ => None,
        });
    describe(&mut s, "gas (PartType0)", &gas, rho.as_deref(), true);
    describe(&mut s, "collisionless (PartType1)", &coll, None, false);
    Ok(s)
}

/// Plain digits for moderate magnitudes, exponent notation for the rest (no 1e-18 written
/// out as twenty zeros); full precision either way.
fn num(v: f64) -> String {
    if v == 0.0 || (1e-4..1e7).contains(&v.abs()) {
        format!("{v}")
    } else {
        format!("{v:e}")
    }
}

fn vec3(v: [f64; 3]) -> String {
    format!("[{}, {}, {}]", num(v[0]), num(v[1]), num(v[2]))
}

fn range(v: &[f64]) -> (f64, f64, f64) {
    let lo = v.iter().copied().fold(f64::INFINITY, f64::min);
    let hi = v.iter().copied().fold(f64::NEG_INFINITY, f64::max);
    (lo, hi, v.iter().sum::<f64>() / v.len() as f64)
}

fn describe(s: &mut String, name: &str, p: &Particles, rho: Option<&[f64]>, gas: bool) {
    if p.is_empty() {
        return;
    }
    let b = Budget::of(p);
    let com = (0..3)
        .map(|k| (0..p.len()).map(|i| p.mass[i] * p.pos[i][k]).sum::<f64>() / b.mass)
        .collect::<Vec<_>>();
    let _ = writeln!(s, "{name}:");
    let _ = writeln!(s, "  number: {}", p.len());
    let _ = writeln!(s, "  total mass: {}", num(b.mass));
    if let Some(rho) = rho.filter(|r| !r.is_empty()) {
        let (lo, hi, mean) = range(rho);
        let _ = writeln!(
            s,
            "  density: min {}, max {}, mean {}",
            num(lo),
            num(hi),
            num(mean)
        );
    }
    if gas {
        let (lo, hi, mean) = range(&p.h);
        let _ = writeln!(
            s,
            "  smoothing length h: min {}, max {}, mean {}",
            num(lo),
            num(hi),
            num(mean)
        );
    }
    let _ = writeln!(s, "  centre of mass: {}", vec3([com[0], com[1], com[2]]));
    let _ = writeln!(s, "  total momentum: {}", vec3(b.momentum));
    let _ = writeln!(s, "  kinetic energy: {}", num(b.kinetic));
    if gas {
        let _ = writeln!(s, "  thermal energy: {}", num(b.thermal));
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::hdf5_snapshot::write_snapshot;
    use crate::snapshot::{gas_snapshot, SnapshotMeta};
    use jeans::boundary::Boundary;

    #[test]
    fn summary_reports_what_was_written() {
        let (mut p, b) = jeans::ics::lattice::uniform_box(4, 2.0, 3.0, 0.0, 1, 1.2);
        p.rho = vec![3.0; p.len()];
        p.u = vec![0.5; p.len()];
        p.vel = vec![[1.0, 0.0, 0.0]; p.len()];
        let meta = SnapshotMeta {
            time: 0.25,
            boundary: b,
            kernel: KernelKind::CubicSpline,
            gamma: 5.0 / 3.0,
            run_name: "box",
            units: CODE_UNITS,
            parameters: vec![],
        };
        let dir = std::env::temp_dir().join(format!("jeans-info-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let path = dir.join("s.hdf5");
        write_snapshot(&path, &gas_snapshot(&p, &meta)).unwrap();
        let s = summary(&path).unwrap();
        // 64 particles of mass 3 * 0.5^3 = 0.375: total 24 = rho L^3.
        for needle in [
            "run name: box",
            "time: 0.25",
            "box: 2 x 2 x 2, periodic: yes",
            "kernel: cubic_spline",
            "particles: PartType0 64",
            "total mass: 24",
            "density: min 3, max 3, mean 3",
            "centre of mass: [1, 1, 1]",
            "total momentum: [24, 0, 0]",
            "kinetic energy: 12",
            "thermal energy: 12",
        ] {
            assert!(s.contains(needle), "{needle:?} missing from\n{s}");
        }
        assert!(matches!(b, Boundary::Periodic(_)));
        std::fs::remove_dir_all(&dir).ok();
    }
}
