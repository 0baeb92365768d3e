//! `jeans info`: the header of a snapshot and summary numbers of its particles.

use crate::hdf5_snapshot::{read_snapshot, DatasetValues};
use crate::snapshot::{particles_from_snapshot, CODE_UNITS};
use jeans::diagnostics::Budget;
use jeans::kernel::{KernelKind, SUPPORT};
use jeans::sinks::Sinks;
use jeans::Particles;
use std::fmt::Write;
use std::path::Path;

/// The report printed by `jeans info`, one `key: value` per line.
pub fn summary(path: &Path) -> Result<String, String> {
    let snap = read_snapshot(path).map_err(|e| e.to_string())?;
    let h = &snap.header;
    // An unknown kernel name only changes the h conversion, and says so.
    let kernel = KernelKind::from_name(&h.kernel_name);
    let read = particles_from_snapshot(&snap, path, kernel.unwrap_or_default())?;
    let (gas, coll) = (&read.gas, &read.collisionless);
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
    let phys = Physical::of(&snap);
    match &phys {
        None => {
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
        }
        Some(p) => {
            let _ = writeln!(
                s,
                "units: mass {:e} g ({}), length {:e} cm ({}), time {:e} s ({} {}), G = {} in code units",
                u.mass_cgs,
                p.mass_label,
                u.length_cgs,
                p.length_label,
                u.time_cgs,
                short(u.time_cgs / p.time.1),
                p.time.0,
                short(jeans::units::cgs::G * u.mass_cgs * u.time_cgs.powi(2) / u.length_cgs.powi(3)),
            );
            let _ = writeln!(
                s,
                "time in {}: {}",
                p.time.0,
                num(h.time * u.time_cgs / p.time.1)
            );
        }
    }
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
    describe(&mut s, "gas (PartType0)", gas, rho.as_deref(), true);
    if let (Some(p), false) = (&phys, gas.is_empty()) {
        let mass: f64 = gas.mass.iter().sum();
        let (_, hi, _) = rho
            .as_deref()
            .filter(|r| !r.is_empty())
            .map_or((0.0, 0.0, 0.0), range);
        let _ = writeln!(
            s,
            "  in physical units: total mass {} {}, max density {:e} g/cm^3, max h {} {}",
            num(mass * u.mass_cgs / p.mass.1),
            p.mass.0,
            hi * u.mass_cgs / u.length_cgs.powi(3),
            num(gas.h.iter().fold(0.0, |a: f64, &b| a.max(b)) * u.length_cgs / p.length.1),
            p.length.0,
        );
    }
    describe(&mut s, "collisionless (PartType1)", coll, None, false);
    let scale = phys.as_ref().map(|p| {
        let u = &snap.units;
        (
            p,
            [
                u.mass_cgs / p.mass.1,
                u.length_cgs / p.length.1,
                u.time_cgs / p.time.1,
            ],
        )
    });
    describe_sinks(&mut s, &read.sinks, scale);
    Ok(s)
}

/// How a snapshot in physical units is shown: its `[units]` labels (from `/Parameters`)
/// and the named units values are given in.
struct Physical {
    mass_label: String,
    length_label: String,
    mass: (String, f64),
    length: (String, f64),
    time: (String, f64),
}

impl Physical {
    fn of(snap: &crate::hdf5_snapshot::Snapshot) -> Option<Physical> {
        let param = |k: &str| {
            snap.parameters
                .iter()
                .find(|(key, _)| key == k)
                .map(|(_, v)| v.clone())
                .filter(|v| !v.is_empty())
        };
        let (mass_label, length_label) = (param("units:mass")?, param("units:length")?);
        let u = &snap.units;
        let mass = jeans::units::label_unit(&mass_label).unwrap_or(("g".into(), 1.0));
        let length = jeans::units::label_unit(&length_label).unwrap_or(("cm".into(), 1.0));
        let time = match param("units:time").and_then(|t| jeans::units::label_unit(&t)) {
            Some(t) => t,
            None => {
                jeans::units::Units::from_mass_length_time(u.mass_cgs, u.length_cgs, u.time_cgs)
                    .time_display_auto()
            }
        };
        Some(Physical {
            mass_label,
            length_label,
            mass,
            length,
            time,
        })
    }
}

/// Rows of the sink table before "... and K more".
const SINK_ROWS: usize = 20;

/// Count, total mass and one row per sink (at most [`SINK_ROWS`], in file order, which is
/// ID order for Jeans's snapshots); with physical units, masses, positions and times in the
/// run's named units (`scale`: code value to those units, for mass, length and time).
fn describe_sinks(s: &mut String, sinks: &Sinks, scale: Option<(&Physical, [f64; 3])>) {
    if sinks.is_empty() {
        return;
    }
    let (m, l, t) = match scale {
        Some((_, k)) => (k[0], k[1], k[2]),
        None => (1.0, 1.0, 1.0),
    };
    let unit = |i: usize| match scale {
        Some((p, _)) => format!(" [{}]", [&p.mass.0, &p.length.0, &p.time.0][i]),
        None => String::new(),
    };
    let _ = writeln!(s, "sinks (PartType3):");
    let _ = writeln!(s, "  number: {}", sinks.len());
    let _ = writeln!(
        s,
        "  total mass{}: {}",
        unit(0),
        num(sinks.mass.iter().sum::<f64>() * m)
    );
    let _ = writeln!(
        s,
        "  total accreted mass{}: {}",
        unit(0),
        num(sinks.accreted_mass.iter().sum::<f64>() * m)
    );
    let _ = writeln!(
        s,
        "  {:>8}  {:>12}  {:>36}  {:>16}  {:>16}",
        "id",
        format!("mass{}", unit(0)),
        format!("position{}", unit(1)),
        format!("accreted{}", unit(0)),
        format!("formed at{}", unit(2))
    );
    for i in 0..sinks.len().min(SINK_ROWS) {
        let _ = writeln!(
            s,
            "  {:>8}  {:>12}  {:>36}  {:>16}  {:>16}",
            sinks.id[i],
            short(sinks.mass[i] * m),
            format!(
                "[{}, {}, {}]",
                short(sinks.pos[i][0] * l),
                short(sinks.pos[i][1] * l),
                short(sinks.pos[i][2] * l)
            ),
            short(sinks.accreted_mass[i] * m),
            short(sinks.formation_time[i] * t)
        );
    }
    if sinks.len() > SINK_ROWS {
        let _ = writeln!(s, "  ... and {} more", sinks.len() - SINK_ROWS);
    }
}

/// Six significant digits, for the table's columns.
fn short(v: f64) -> String {
    if v == 0.0 {
        "0".into()
    } else if (1e-3..1e6).contains(&v.abs()) {
        let digits = (5 - v.abs().log10().floor() as i32).clamp(0, 8) as usize;
        let t = format!("{v:.digits$}");
        if t.contains('.') {
            t.trim_end_matches('0').trim_end_matches('.').to_string()
        } else {
            t
        }
    } else {
        let t = format!("{v:.5e}");
        match t.split_once('e') {
            Some((m, e)) if m.contains('.') => {
                format!("{}e{e}", m.trim_end_matches('0').trim_end_matches('.'))
            }
            _ => t,
        }
    }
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
        assert!(!s.contains("sinks"), "{s}");
        std::fs::remove_dir_all(&dir).ok();
    }

    #[test]
    fn summary_lists_the_sinks() {
        use crate::snapshot::snapshot_with_sinks;
        use jeans::sinks::Sink;
        let (p, b) = jeans::ics::lattice::uniform_box(3, 1.0, 1.0, 0.0, 1, 1.2);
        let mut sinks = Sinks::default();
        for i in 0..25 {
            sinks.push(Sink {
                id: 100 + i,
                pos: [0.5, 0.25, 0.125 * (i % 8) as f64],
                vel: [0.0; 3],
                mass: 0.5,
                r_acc: 0.01,
                spin: [0.0; 3],
                accreted_mass: 0.25,
                formation_time: 1e-9 * i as f64,
                acc: [0.0; 3],
                pot: 0.0,
            });
        }
        let meta = SnapshotMeta {
            time: 1.0,
            boundary: b,
            kernel: KernelKind::WendlandC2,
            gamma: 5.0 / 3.0,
            run_name: "sinks",
            units: CODE_UNITS,
            parameters: vec![],
        };
        let dir = std::env::temp_dir().join(format!("jeans-info-sinks-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let path = dir.join("s.hdf5");
        let snap = snapshot_with_sinks(&p, &Particles::default(), &sinks, &meta);
        write_snapshot(&path, &snap).unwrap();
        let s = summary(&path).unwrap();
        for needle in [
            "particles: PartType0 27, PartType3 25",
            "sinks (PartType3):",
            "number: 25",
            "total mass: 12.5",
            "total accreted mass: 6.25",
            "id mass position accreted formed at",
            "100 0.5 [0.5, 0.25, 0] 0.25 0",
            "103 0.5 [0.5, 0.25, 0.375] 0.25 3e-9",
            "119 0.5 [0.5, 0.25, 0.375] 0.25 1.9e-8",
            "... and 5 more",
        ] {
            let squeezed: Vec<String> = s
                .lines()
                .map(|l| l.split_whitespace().collect::<Vec<_>>().join(" "))
                .collect();
            assert!(
                squeezed.iter().any(|l| l == needle),
                "{needle:?} missing from\n{s}"
            );
        }
        assert!(!s.contains(" 120 "), "{s}");
        std::fs::remove_dir_all(&dir).ok();
    }
}
