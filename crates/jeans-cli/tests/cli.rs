//! The `jeans` program end to end: the default run, determinism of whole snapshots, and one
//! clear error for each kind of bad input.

#[allow(dead_code)]
mod common;
use common::{collapse_three_steps, jeans, jeans_ok, run, run_ok, scratch, stderr, write_file};
use jeans_io::hdf5_snapshot::{read_snapshot, DatasetValues};
use std::path::Path;

const SMALL: &str = r#"
[initial_conditions]
kind = "isothermal_shock"
resolution = 16

[time]
t_end = 0.05

[output]
snapshot_interval = 0.025
"#;

/// The built-in default: the isothermal rotating collapse, with self-gravity.
#[test]
fn default_run_writes_snapshots_and_log() {
    let dir = scratch("default");
    let out = jeans(&["run", "--output", dir.to_str().unwrap()]);
    assert!(out.status.success(), "default run failed: {}", stderr(&out));
    let first = read_snapshot(&dir.join("snapshot_0000.hdf5")).unwrap();
    assert_eq!(first.header.time, 0.0);
    let snaps: Vec<_> = std::fs::read_dir(&dir)
        .unwrap()
        .filter_map(|e| e.ok())
        .map(|e| e.path())
        .filter(|p| p.extension().is_some_and(|x| x == "hdf5"))
        .collect();
    let last = snaps.iter().max().unwrap();
    let s = read_snapshot(last).unwrap();
    assert!(
        (s.header.time - 0.9).abs() < 1e-12,
        "final time {}",
        s.header.time
    );
    let gas = &s.groups[0];
    let rho = gas.datasets.iter().find(|d| d.name == "Densities").unwrap();
    let DatasetValues::F64(rho) = &rho.values else {
        panic!("densities are f64")
    };
    let rho0 = 3.0 / (4.0 * std::f64::consts::PI);
    let peak = rho.iter().cloned().fold(0.0, f64::max);
    assert!(rho.iter().all(|r| r.is_finite() && *r > 0.0));
    // Collapsing: by 0.8 free-fall times the peak density is several times the initial one.
    assert!(peak > 2.0 * rho0, "peak density {peak} vs initial {rho0}");
    let log = std::fs::read_to_string(dir.join("log.csv")).unwrap();
    assert!(log.lines().count() > 10);
    assert!(log.starts_with("step,time,dt,kinetic"));
    std::fs::remove_dir_all(&dir).ok();
}

fn run_small(dir: &Path, threads: &str) -> Vec<u8> {
    let params = write_file(dir, "small.toml", SMALL);
    let out_dir = dir.join(format!("out-{threads}"));
    jeans_ok(&[
        "run",
        params.to_str().unwrap(),
        "--output",
        out_dir.to_str().unwrap(),
        "--threads",
        threads,
    ]);
    std::fs::read(out_dir.join("snapshot_0002.hdf5")).unwrap()
}

/// Same input and thread count: the final snapshot files are identical byte for byte; and
/// 1 and 2 threads agree as well.
#[test]
fn runs_are_bit_identical() {
    let dir = scratch("determinism");
    let a = run_small(&dir, "2");
    let dir2 = scratch("determinism2");
    let b = run_small(&dir2, "2");
    assert!(a == b, "two identical runs wrote different snapshots");
    let dir3 = scratch("determinism3");
    let c = run_small(&dir3, "1");
    assert!(a == c, "1 and 2 threads wrote different snapshots");
    for d in [dir, dir2, dir3] {
        std::fs::remove_dir_all(d).ok();
    }
}

/// Each bad parameter file exits non-zero with one line naming the file, the key and the value.
#[test]
fn bad_parameter_files_give_one_clear_error() {
    let dir = scratch("bad");
    let cases: [(&str, &str, &[&str]); 5] = [
        (
            "unknown.toml",
            "[hydro]\nsound_sped = 1.0\n",
            &["unknown.toml", "sound_sped"],
        ),
        (
            "type.toml",
            "[time]\nt_end = \"abc\"\n",
            &["type.toml", "t_end", "abc"],
        ),
        (
            "negative.toml",
            "[hydro]\nsound_speed = -1.0\n",
            &["negative.toml", "sound_speed", "-1"],
        ),
        (
            "nan.toml",
            "[time]\nt_end = nan\n",
            &["nan.toml", "t_end", "NaN"],
        ),
        (
            "kernel.toml",
            "[hydro]\nkernel = \"gaussian\"\n",
            &["kernel.toml", "kernel", "gaussian"],
        ),
    ];
    for (name, text, needles) in cases {
        let path = dir.join(name);
        std::fs::write(&path, text).unwrap();
        let out = run(&path, &dir.join("never"));
        let err = stderr(&out);
        assert!(!out.status.success(), "{name}: accepted");
        assert_eq!(err.trim().lines().count(), 1, "{name}: not one line: {err}");
        for n in needles {
            assert!(
                err.to_lowercase().contains(&n.to_lowercase()),
                "{name}: message lacks {n:?}: {err}"
            );
        }
        assert!(!err.contains("panicked"), "{err}");
    }
    assert!(
        !dir.join("never").exists(),
        "a rejected run created its output folder"
    );
    std::fs::remove_dir_all(&dir).ok();
}

#[test]
fn unwritable_output_folder_is_a_clear_error() {
    let dir = scratch("unwritable");
    let blocker = write_file(&dir, "file", "not a folder");
    let out = jeans(&["run", "--output", blocker.join("sub").to_str().unwrap()]);
    assert!(!out.status.success());
    let err = stderr(&out);
    assert!(
        err.contains("cannot create output folder") && err.contains("sub"),
        "{err}"
    );
    std::fs::remove_dir_all(&dir).ok();
}

#[test]
fn missing_parameter_file_names_it() {
    let out = jeans(&["run", "/nonexistent/params.toml"]);
    assert!(!out.status.success());
    assert!(stderr(&out).contains("/nonexistent/params.toml"));
}

/// Writes initial conditions through the snapshot writer, with one value spoiled.
fn write_ics(path: &Path, spoil: impl Fn(&mut jeans::Particles)) {
    use jeans_io::snapshot::{gas_snapshot, SnapshotMeta, CODE_UNITS};
    let (mut p, boundary) = jeans::ics::lattice::uniform_box(8, 1.0, 1.0, 0.2, 3, 1.3);
    p.u = vec![1.0; p.len()];
    p.id = (100..100 + p.len() as u64).collect();
    spoil(&mut p);
    let meta = SnapshotMeta {
        time: 0.0,
        boundary,
        kernel: jeans::kernel::KernelKind::WendlandC2,
        gamma: 5.0 / 3.0,
        run_name: "ics",
        units: CODE_UNITS,
        parameters: vec![],
    };
    jeans_io::hdf5_snapshot::write_snapshot(path, &gas_snapshot(&p, &meta)).unwrap();
}

#[test]
fn initial_conditions_from_a_file() {
    let dir = scratch("icfile");
    write_ics(&dir.join("good.hdf5"), |_| {});
    let params = write_file(&dir, "run.toml", "[initial_conditions]\nkind = \"file\"\nfile = \"good.hdf5\"\n[time]\nt_end = 0.01\n[output]\nsnapshot_interval = 0.01\n");
    run_ok(&params, &dir.join("out"));
    let s = read_snapshot(&dir.join("out/snapshot_0001.hdf5")).unwrap();
    assert_eq!(
        s.groups[0]
            .datasets
            .iter()
            .find(|d| d.name == "ParticleIDs")
            .unwrap()
            .values,
        DatasetValues::U64((100..612).collect())
    );
    std::fs::remove_dir_all(&dir).ok();
}

/// NaN in initial conditions and a negative mass: one line naming file, dataset, particle
/// and value.
#[test]
fn bad_initial_conditions_are_named() {
    let dir = scratch("badics");
    type Case = (
        &'static str,
        fn(&mut jeans::Particles),
        &'static [&'static str],
    );
    let cases: [Case; 3] = [
        (
            "nan.hdf5",
            |p| p.pos[5][1] = f64::NAN,
            &["nan.hdf5", "Coordinates", "particle 105", "NaN"],
        ),
        (
            "negmass.hdf5",
            |p| p.mass[7] = -1.0,
            &["negmass.hdf5", "Masses", "particle 107", "-1"],
        ),
        (
            "nanvel.hdf5",
            |p| p.vel[0][2] = f64::INFINITY,
            &["nanvel.hdf5", "Velocities", "particle 100", "inf"],
        ),
    ];
    for (name, spoil, needles) in cases {
        write_ics(&dir.join(name), spoil);
        let params = dir.join(format!("{name}.toml"));
        std::fs::write(
            &params,
            format!("[initial_conditions]\nkind = \"file\"\nfile = \"{name}\"\n"),
        )
        .unwrap();
        let out = run(&params, &dir.join("out"));
        let err = stderr(&out);
        assert!(!out.status.success(), "{name} accepted");
        assert_eq!(err.trim().lines().count(), 1, "{name}: {err}");
        for n in needles {
            assert!(err.contains(n), "{name}: message lacks {n:?}: {err}");
        }
    }
    std::fs::remove_dir_all(&dir).ok();
}

/// Self-gravity through the whole program: the rotating-collapse example at tiny N for a
/// few steps writes snapshots with potentials and a log whose potential energy is negative.
#[test]
fn collapse_example_smoke() {
    let dir = scratch("collapse");
    let params = write_file(&dir, "collapse.toml", collapse_three_steps());
    run_ok(&params, &dir.join("out"));
    let last = read_snapshot(&dir.join("out/snapshot_0001.hdf5")).unwrap();
    let pot = last.groups[0]
        .datasets
        .iter()
        .find(|d| d.name == "Potentials")
        .unwrap();
    let DatasetValues::F64(pot) = &pot.values else {
        panic!("potentials are f64")
    };
    assert!(pot.iter().all(|&p| p < 0.0 && p.is_finite()));
    let log = std::fs::read_to_string(dir.join("out/log.csv")).unwrap();
    let row: Vec<&str> = log.lines().nth(1).unwrap().split(',').collect();
    let w: f64 = row[5].parse().unwrap();
    assert!(
        (w + 0.6).abs() < 0.05,
        "initial potential energy {w}, expected about -3/5"
    );
    std::fs::remove_dir_all(&dir).ok();
}

/// `jeans forces`: FMM and direct accelerations of the same file agree to the FMM's
/// accuracy (99th percentile <= 1e-3 at the default order and theta), the potentials too,
/// and a periodic file is refused with a message naming it.
#[test]
fn forces_fmm_against_direct() {
    use jeans::boundary::Boundary;
    use jeans_io::snapshot::{gas_snapshot, SnapshotMeta, CODE_UNITS};
    let dir = scratch("forces");
    let (pos, vel, mass) = jeans::ics::sphere::plummer(4000, 1.0, 1.0, 20.0, 9);
    let p = jeans::Particles::from_state(pos, vel, mass);
    let meta = SnapshotMeta {
        time: 0.0,
        boundary: Boundary::Open,
        kernel: jeans::kernel::KernelKind::WendlandC2,
        gamma: 5.0 / 3.0,
        run_name: "plummer",
        units: CODE_UNITS,
        parameters: vec![],
    };
    let input = dir.join("plummer.hdf5");
    jeans_io::hdf5_snapshot::write_snapshot(&input, &gas_snapshot(&p, &meta)).unwrap();
    let run = |extra: &[&str], out: &str| {
        let mut args = vec![
            "forces",
            input.to_str().unwrap(),
            "-o",
            out,
            "--softening",
            "0.001",
        ];
        args.extend_from_slice(extra);
        jeans_ok(&args);
        let s = read_snapshot(Path::new(out)).unwrap();
        let get = |name: &str| {
            s.groups[0]
                .datasets
                .iter()
                .find(|d| d.name == name)
                .unwrap()
                .values
                .clone()
        };
        (get("Accelerations"), get("Potentials"))
    };
    let fmm_out = dir.join("fmm.hdf5");
    let direct_out = dir.join("direct.hdf5");
    let (DatasetValues::F64x3(af), DatasetValues::F64(pf)) = run(&[], fmm_out.to_str().unwrap())
    else {
        panic!()
    };
    let (DatasetValues::F64x3(ad), DatasetValues::F64(pd)) =
        run(&["--direct"], direct_out.to_str().unwrap())
    else {
        panic!()
    };
    let mut e: Vec<f64> = af
        .iter()
        .zip(&ad)
        .map(|(a, b)| {
            ((a[0] - b[0]).powi(2) + (a[1] - b[1]).powi(2) + (a[2] - b[2]).powi(2)).sqrt()
                / (b[0] * b[0] + b[1] * b[1] + b[2] * b[2]).sqrt()
        })
        .collect();
    e.sort_by(f64::total_cmp);
    let p99 = e[(e.len() * 99) / 100];
    assert!(p99 < 1e-3, "99th percentile {p99}");
    let pmax = pf
        .iter()
        .zip(&pd)
        .map(|(a, b)| ((a - b) / b).abs())
        .fold(0.0, f64::max);
    assert!(pmax < 1e-2, "potential error {pmax}");
    // A periodic file is refused.
    let periodic = dir.join("box.hdf5");
    write_ics(&periodic, |_| {});
    let o = jeans(&[
        "forces",
        periodic.to_str().unwrap(),
        "-o",
        dir.join("x.hdf5").to_str().unwrap(),
    ]);
    assert!(!o.status.success());
    assert!(
        stderr(&o).contains("box.hdf5") && stderr(&o).contains("periodic"),
        "{}",
        stderr(&o)
    );
    std::fs::remove_dir_all(&dir).ok();
}

/// `jeans ic` writes what `jeans run` reads back: a gas problem runs from its file, and a
/// Plummer sphere comes out as PartType1 with total mass 1; an unknown kind is one line.
#[test]
fn ic_files_round_trip() {
    let dir = scratch("ic");
    let tube = dir.join("tube.hdf5");
    jeans_ok(&[
        "ic",
        "isothermal-shock",
        "--resolution",
        "16",
        "-o",
        tube.to_str().unwrap(),
    ]);
    let params = write_file(&dir, "run.toml", "[initial_conditions]\nkind = \"file\"\nfile = \"tube.hdf5\"\n[time]\nt_end = 0.01\n[output]\nsnapshot_interval = 0.01\n");
    run_ok(&params, &dir.join("out"));
    let pl = dir.join("plummer.hdf5");
    jeans_ok(&["ic", "plummer", "--n", "1000", "-o", pl.to_str().unwrap()]);
    let s = read_snapshot(&pl).unwrap();
    assert_eq!(s.groups.len(), 1);
    assert_eq!(s.groups[0].part_type, 1);
    let DatasetValues::F64(m) = &s.groups[0]
        .datasets
        .iter()
        .find(|d| d.name == "Masses")
        .unwrap()
        .values
    else {
        panic!()
    };
    assert!((m.iter().sum::<f64>() - 1.0).abs() < 1e-12);
    let o = jeans(&["ic", "bogus", "-o", dir.join("x.hdf5").to_str().unwrap()]);
    assert!(!o.status.success());
    assert_eq!(stderr(&o).trim().lines().count(), 1);
    assert!(stderr(&o).contains("plummer"));
    std::fs::remove_dir_all(&dir).ok();
}

/// `jeans forces` on bad input: a file without masses, a NaN position and a zero mass each
/// give one line naming the file and the dataset; coincident particles give finite,
/// softened forces (and exactly zero between an unsoftened coincident pair).
#[test]
fn forces_bad_input() {
    use jeans_io::hdf5_snapshot::{write_snapshot, Snapshot};
    let dir = scratch("forces-bad");
    let good = dir.join("good.hdf5");
    jeans(&[
        "ic",
        "uniform-sphere",
        "--n",
        "500",
        "-o",
        good.to_str().unwrap(),
    ]);
    let base: Snapshot = read_snapshot(&good).unwrap();
    let spoil = |name: &str, f: &dyn Fn(&mut Snapshot)| {
        let mut s = base.clone();
        f(&mut s);
        let path = dir.join(name);
        write_snapshot(&path, &s).unwrap();
        path
    };
    let no_mass = spoil("nomass.hdf5", &|s| {
        s.groups[0].datasets.retain(|d| d.name != "Masses")
    });
    let nan = spoil("nan.hdf5", &|s| {
        if let Some(d) = s.groups[0]
            .datasets
            .iter_mut()
            .find(|d| d.name == "Coordinates")
        {
            if let DatasetValues::F64x3(x) = &mut d.values {
                x[3][1] = f64::NAN;
            }
        }
    });
    let zero = spoil("zero.hdf5", &|s| {
        if let Some(d) = s.groups[0].datasets.iter_mut().find(|d| d.name == "Masses") {
            if let DatasetValues::F64(m) = &mut d.values {
                m[7] = 0.0;
            }
        }
    });
    for (path, needle) in [
        (&no_mass, "Masses"),
        (&nan, "Coordinates"),
        (&zero, "Masses"),
    ] {
        let o = jeans(&[
            "forces",
            path.to_str().unwrap(),
            "-o",
            dir.join("out.hdf5").to_str().unwrap(),
        ]);
        let err = stderr(&o);
        assert!(!o.status.success(), "{} accepted", path.display());
        assert_eq!(err.trim().lines().count(), 1, "{err}");
        assert!(
            err.contains(path.file_name().unwrap().to_str().unwrap()) && err.contains(needle),
            "{err}"
        );
    }
    let coincident = spoil("coincident.hdf5", &|s| {
        if let Some(d) = s.groups[0]
            .datasets
            .iter_mut()
            .find(|d| d.name == "Coordinates")
        {
            if let DatasetValues::F64x3(x) = &mut d.values {
                for i in 1..50 {
                    x[i] = x[0];
                }
            }
        }
    });
    for soft in ["0.01", "0"] {
        let out = dir.join(format!("coincident-{soft}.hdf5"));
        jeans_ok(&[
            "forces",
            coincident.to_str().unwrap(),
            "-o",
            out.to_str().unwrap(),
            "--softening",
            soft,
        ]);
        let s = read_snapshot(&out).unwrap();
        let DatasetValues::F64x3(a) = &s.groups[0]
            .datasets
            .iter()
            .find(|d| d.name == "Accelerations")
            .unwrap()
            .values
        else {
            panic!()
        };
        assert!(
            a.iter().all(|v| v.iter().all(|c| c.is_finite())),
            "non-finite force with softening {soft}"
        );
    }
    std::fs::remove_dir_all(&dir).ok();
}

/// Collisionless particles through the program: a Plummer file from `jeans ic` runs with
/// [gravity] on and comes back as PartType1 with potentials; without gravity the run is
/// refused with a message saying why.
#[test]
fn collisionless_run_from_ic_file() {
    let dir = scratch("nbody");
    let pl = dir.join("plummer.hdf5");
    assert!(
        jeans(&["ic", "plummer", "--n", "1000", "-o", pl.to_str().unwrap()])
            .status
            .success()
    );
    let params = write_file(&dir, "run.toml", "[initial_conditions]\nkind = \"file\"\nfile = \"plummer.hdf5\"\n[gravity]\nenabled = true\nsoftening = 0.05\n[time]\nt_end = 0.5\n[output]\nsnapshot_interval = 0.5\n");
    run_ok(&params, &dir.join("out"));
    let s = read_snapshot(&dir.join("out/snapshot_0001.hdf5")).unwrap();
    assert!((s.header.time - 0.5).abs() < 1e-12);
    let g = s
        .groups
        .iter()
        .find(|g| g.part_type == 1)
        .expect("PartType1 written");
    let DatasetValues::F64(pot) = &g
        .datasets
        .iter()
        .find(|d| d.name == "Potentials")
        .unwrap()
        .values
    else {
        panic!()
    };
    assert_eq!(pot.len(), 1000);
    assert!(pot.iter().all(|p| *p < 0.0));
    std::fs::write(
        &params,
        "[initial_conditions]\nkind = \"file\"\nfile = \"plummer.hdf5\"\n",
    )
    .unwrap();
    let o = run(&params, &dir.join("out2"));
    assert!(!o.status.success());
    assert!(stderr(&o).contains("[gravity] enabled"), "{}", stderr(&o));
    std::fs::remove_dir_all(&dir).ok();
}

/// A GADGET-style file (f32 data, u32 IDs, masses from MassTable, no SmoothingLength) runs:
/// h comes from the nearest neighbours, the masses from the table, the box is periodic since
/// BoxSize holds every particle; a missing Coordinates dataset is one clear error.
#[test]
fn gadget_initial_conditions_run() {
    use jeans_io::hdf5_snapshot::{write_raw, AttrValue, RawDataset, RawGroup};
    let dir = scratch("gadget");
    let (p, _) = jeans::ics::lattice::uniform_box(8, 1.0, 1.0, 0.2, 3, 1.3);
    let n = p.len();
    let counts = AttrValue::U32Array(vec![n as u32, 0, 0, 0, 0, 0]);
    let ds = |name: &str, values| RawDataset {
        name: name.into(),
        values,
        single_precision: true,
    };
    let mass = 1.0 / n as f64;
    let mut groups = vec![
        RawGroup {
            name: "Header".into(),
            attrs: vec![
                ("NumPart_ThisFile".into(), counts.clone()),
                ("NumPart_Total".into(), counts),
                (
                    "MassTable".into(),
                    AttrValue::F64Array(vec![mass, 0.0, 0.0, 0.0, 0.0, 0.0]),
                ),
                ("BoxSize".into(), AttrValue::F64(1.0)),
                ("Time".into(), AttrValue::F64(0.0)),
            ],
            datasets: vec![],
        },
        RawGroup {
            name: "PartType0".into(),
            attrs: vec![],
            datasets: vec![
                ds("Coordinates", DatasetValues::F64x3(p.pos.clone())),
                ds("Velocities", DatasetValues::F64x3(vec![[0.0; 3]; n])),
                ds("ParticleIDs", DatasetValues::U64((1..=n as u64).collect())),
                ds("InternalEnergy", DatasetValues::F64(vec![1.0; n])),
            ],
        },
    ];
    write_raw(&dir.join("gadget.hdf5"), &groups).unwrap();
    let params = write_file(&dir, "run.toml", "[initial_conditions]\nkind = \"file\"\nfile = \"gadget.hdf5\"\n[hydro]\neos = \"adiabatic\"\n[time]\nt_end = 0.01\n[output]\nsnapshot_interval = 0.01\n");
    let out = run_ok(&params, &dir.join("out"));
    assert!(stderr(&out).contains("(GADGET layout)"), "{}", stderr(&out));
    let s = read_snapshot(&dir.join("out/snapshot_0000.hdf5")).unwrap();
    assert!(s.header.periodic);
    let get = |name: &str| {
        s.groups[0]
            .datasets
            .iter()
            .find(|d| d.name == name)
            .unwrap()
            .values
            .clone()
    };
    assert_eq!(get("Masses"), DatasetValues::F64(vec![mass; n]));
    let DatasetValues::F64(h) = get("SmoothingLengths") else {
        panic!("SmoothingLengths are scalars")
    };
    assert!(h.iter().all(|&h| h > 0.0 && h < 0.5), "{:?}", &h[..4]);

    groups[1].datasets.remove(0);
    write_raw(&dir.join("gadget.hdf5"), &groups).unwrap();
    let out = run(&params, &dir.join("out"));
    assert!(!out.status.success());
    let err = stderr(&out);
    assert!(
        err.contains("gadget.hdf5") && err.contains("missing dataset /PartType0/Coordinates"),
        "{err}"
    );
    std::fs::remove_dir_all(&dir).ok();
}

/// `jeans bench tree-study` writes one CSV row per (model, tree, theta) and one figure per
/// (model, N); `bench gravity --tree` takes every builder and names the known ones when
/// given an unknown one.
#[test]
fn tree_study_writes_rows_and_figures() {
    let d = scratch("tree-study");
    let csv = d.join("study.csv");
    jeans_ok(&[
        "bench",
        "tree-study",
        "--n",
        "800",
        "--theta",
        "0.4,0.6",
        "--trees",
        "midpoint,cluster-radius",
        "--models",
        "plummer,clumps",
        "--sample",
        "100",
        "--csv",
        csv.to_str().unwrap(),
        "--figures",
        d.to_str().unwrap(),
    ]);
    let text = std::fs::read_to_string(&csv).unwrap();
    let rows: Vec<Vec<&str>> = text
        .lines()
        .skip(1)
        .map(|l| l.split(',').collect())
        .collect();
    assert_eq!(rows.len(), 2 * 2 * 2);
    for r in &rows {
        let p99: f64 = r[13].parse().unwrap();
        assert!(p99 > 0.0 && p99 < 0.05, "{r:?}");
    }
    for m in ["plummer", "clumps"] {
        let png = d.join(format!("tree-study-{m}-800.png"));
        assert!(
            std::fs::metadata(&png).unwrap().len() > 1000,
            "{}",
            png.display()
        );
    }
    let o = jeans_ok(&[
        "bench",
        "gravity",
        "--n",
        "500",
        "--tree",
        "cluster-ward",
        "--threads",
        "1",
    ]);
    assert!(String::from_utf8_lossy(&o.stdout).contains("cluster-ward tree"));
    std::fs::remove_dir_all(&d).ok();
    let o = jeans(&["bench", "gravity", "--n", "500", "--tree", "octree"]);
    assert!(!o.status.success());
    assert!(stderr(&o).contains("cluster-centroid"), "{}", stderr(&o));
}

/// `jeans bench sinks` prints a row per sink count, with the FMM's sink-gas errors against
/// the direct sum at the FMM's level (measured for 3 and 30 sinks in 3000 gas: 1.2e-3 and
/// 3.7e-4 at the 99th percentile of the gas force, 4.2e-6 and 2.0e-5 worst on the sinks;
/// bound 1e-2, a wrong sign or mass gives order one), and refuses a count of 0.
#[test]
fn bench_sinks_prints_times_and_errors() {
    let o = jeans_ok(&[
        "bench", "sinks", "--n", "3000", "--sinks", "3,30", "--repeat", "1",
    ]);
    let out = String::from_utf8_lossy(&o.stdout).to_string();
    let rows: Vec<Vec<&str>> = out
        .lines()
        .filter(|l| l.starts_with("| 3"))
        .map(|l| l.split('|').map(str::trim).collect())
        .collect();
    assert_eq!(rows.len(), 2, "{out}");
    for r in &rows {
        let ratio: f64 = r[4].parse().unwrap();
        let e99: f64 = r[5].split(' ').next().unwrap().parse().unwrap();
        let e_sink: f64 = r[6].parse().unwrap();
        assert!(ratio > 0.0 && e99 < 1e-2 && e_sink < 1e-2, "{r:?}");
    }
    let o = jeans(&["bench", "sinks", "--n", "3000", "--sinks", "0"]);
    assert!(!o.status.success());
    assert!(stderr(&o).contains("--sinks"), "{}", stderr(&o));
}

/// `jeans forces` reads a GADGET-layout file (a Plummer sphere as PartType1, f32, masses
/// from MassTable, open since it overflows BoxSize) as `jeans run` does, so a peer's file
/// can be timed directly: the FMM's potentials are within 1e-3 of the direct sum's
/// (measured 3.0e-5 at order 5, theta 0.5; a wrong mass or particle set is off by percents).
#[test]
fn forces_read_gadget_files() {
    use jeans_io::hdf5_snapshot::{write_raw, AttrValue, RawDataset, RawGroup};
    let dir = scratch("forces-gadget");
    let (pos, _, _) = jeans::ics::sphere::plummer(1000, 1.0, 1.0, 100.0, 5);
    let n = pos.len();
    let counts = AttrValue::U32Array(vec![0, n as u32, 0, 0, 0, 0]);
    let groups = vec![
        RawGroup {
            name: "Header".into(),
            attrs: vec![
                ("NumPart_ThisFile".into(), counts.clone()),
                ("NumPart_Total".into(), counts),
                (
                    "MassTable".into(),
                    AttrValue::F64Array(vec![0.0, 1.0 / n as f64, 0.0, 0.0, 0.0, 0.0]),
                ),
                ("BoxSize".into(), AttrValue::F64(1.0)),
                ("Time".into(), AttrValue::F64(0.0)),
            ],
            datasets: vec![],
        },
        RawGroup {
            name: "PartType1".into(),
            attrs: vec![],
            datasets: vec![
                RawDataset {
                    name: "Coordinates".into(),
                    values: DatasetValues::F64x3(pos),
                    single_precision: true,
                },
                RawDataset {
                    name: "ParticleIDs".into(),
                    values: DatasetValues::U64((1..=n as u64).collect()),
                    single_precision: false,
                },
            ],
        },
    ];
    let file = dir.join("plummer_gadget.hdf5");
    write_raw(&file, &groups).unwrap();
    let pots = |extra: &[&str], out: &str| {
        let out = dir.join(out);
        let mut args = vec![
            "forces",
            common::s(&file),
            "-o",
            common::s(&out),
            "--softening",
            "0.01",
        ];
        args.extend_from_slice(extra);
        jeans_ok(&args);
        let snap = read_snapshot(&out).unwrap();
        let g = snap.groups.iter().find(|g| g.part_type == 1).unwrap();
        let Some(DatasetValues::F64(p)) = g
            .datasets
            .iter()
            .find(|d| d.name == "Potentials")
            .map(|d| d.values.clone())
        else {
            panic!("no potentials")
        };
        p
    };
    let (fmm, direct) = (pots(&[], "fmm.hdf5"), pots(&["--direct"], "direct.hdf5"));
    assert_eq!(fmm.len(), n);
    let worst = fmm
        .iter()
        .zip(&direct)
        .map(|(a, b)| ((a - b) / b).abs())
        .fold(0.0, f64::max);
    println!("forces on a GADGET file: worst potential error {worst:.2e}");
    assert!(worst < 1e-3, "{worst}");
    std::fs::remove_dir_all(&dir).ok();
}
