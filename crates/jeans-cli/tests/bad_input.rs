//! Bad input through the whole program: truncated and corrupt HDF5 files, snapshots missing
//! a required dataset, output that cannot be written (a folder that is a file, a read-only
//! folder, a full disk) and parameter-file mistakes not covered by cli.rs. Each gives a
//! non-zero exit and an error naming the file (and the object or key), never a panic, and
//! leaves files written before untouched.

#[allow(dead_code)]
mod common;
use common::{jeans, jeans_ok, run, run_ok, s, scratch, stderr, write_file};
use jeans_io::hdf5_snapshot::{read_snapshot, write_snapshot, Snapshot};
use std::path::{Path, PathBuf};

/// Runs `args`, which must fail without a panic; the last stderr line is the error and
/// must contain every needle. Returns that line.
fn fails(args: &[&str], needles: &[&str]) -> String {
    let o = jeans(args);
    let err = stderr(&o);
    assert!(!o.status.success(), "{args:?} succeeded: {err}");
    assert!(!err.contains("panicked"), "{args:?} panicked: {err}");
    let last = err.trim().lines().last().unwrap_or_default().to_owned();
    assert!(last.starts_with("jeans: error: "), "{args:?}: {err}");
    for n in needles {
        assert!(last.contains(n), "{args:?}: {n:?} missing from {last:?}");
    }
    last
}

/// A small valid initial-conditions file (512 gas particles, periodic box).
fn good_ics(dir: &Path) -> PathBuf {
    let good = dir.join("good.hdf5");
    jeans_ok(&["ic", "uniform-box", "--resolution", "8", "-o", s(&good)]);
    good
}

/// `needle` as a run's initial conditions, and given to forces, info and render: every one
/// fails naming the file, and the outputs written before (a forces result, a picture, a
/// run's snapshot) keep their bytes.
fn refused_everywhere(dir: &Path, bad: &Path, needles: &[&str]) {
    let name = bad.file_name().unwrap().to_str().unwrap();
    let mut all = vec![name];
    all.extend_from_slice(needles);
    let params = dir.join("run.toml");
    std::fs::write(
        &params,
        format!("[initial_conditions]\nkind = \"file\"\nfile = \"{name}\"\n"),
    )
    .unwrap();
    let out = dir.join("out");
    let earlier = out.join("snapshot_0000.hdf5");
    let forces_out = dir.join("forces.hdf5");
    let png = dir.join("picture.png");
    let before = [
        std::fs::read(&earlier).unwrap(),
        std::fs::read(&forces_out).unwrap(),
        std::fs::read(&png).unwrap(),
    ];
    fails(&["run", s(&params), "--output", s(&out)], &all);
    fails(&["forces", s(bad), "-o", s(&forces_out)], &all);
    fails(&["info", s(bad)], &all);
    fails(&["render", s(bad), "-o", s(&png)], &all);
    let after = [
        std::fs::read(&earlier).unwrap(),
        std::fs::read(&forces_out).unwrap(),
        std::fs::read(&png).unwrap(),
    ];
    assert!(before == after, "{name}: an earlier output changed");
    assert!(!dir.join("forces.hdf5.tmp").exists());
}

/// Earlier outputs for [`refused_everywhere`] to protect: a run's first snapshot, a forces
/// result and a picture.
fn earlier_outputs(dir: &Path, good: &Path) {
    std::fs::create_dir_all(dir.join("out")).unwrap();
    std::fs::copy(good, dir.join("out/snapshot_0000.hdf5")).unwrap();
    std::fs::copy(good, dir.join("forces.hdf5")).unwrap();
    std::fs::write(dir.join("picture.png"), b"an earlier picture").unwrap();
}

#[test]
fn truncated_files_are_refused_everywhere() {
    let dir = scratch("truncated");
    let good = good_ics(&dir);
    earlier_outputs(&dir, &good);
    let bytes = std::fs::read(&good).unwrap();
    let len = bytes.len();
    let bad = dir.join("cut.hdf5");
    for cut in [0, 7, 47, 300, len / 3, len / 2, len - 8, len - 1] {
        std::fs::write(&bad, &bytes[..cut]).unwrap();
        refused_everywhere(&dir, &bad, &[]);
    }
    // The cut that spares every object is reported as such.
    std::fs::write(&bad, &bytes[..len - 1]).unwrap();
    fails(&["info", s(&bad)], &["truncated", &format!("{}", len - 1)]);
    std::fs::remove_dir_all(&dir).ok();
}

#[test]
fn corrupt_files_are_refused_everywhere() {
    let dir = scratch("corrupt");
    let good = good_ics(&dir);
    earlier_outputs(&dir, &good);
    let bytes = std::fs::read(&good).unwrap();
    let bad = dir.join("corrupt.hdf5");
    let flipped = |at: usize, mask: u8| {
        let mut b = bytes.clone();
        b[at] ^= mask;
        std::fs::write(&bad, &b).unwrap();
    };
    // The signature.
    flipped(0, 0xff);
    refused_everywhere(&dir, &bad, &["signature"]);
    // The superblock version.
    flipped(8, 0xff);
    refused_everywhere(&dir, &bad, &["superblock"]);
    // A byte of the root group's object header, and of the last one (a particle group's):
    // their checksums no longer match.
    let headers: Vec<usize> = (0..bytes.len() - 4)
        .filter(|&i| &bytes[i..i + 4] == b"OHDR")
        .collect();
    assert!(headers.len() > 2, "object headers at {headers:?}");
    flipped(headers[0] + 12, 0x5a);
    refused_everywhere(&dir, &bad, &["checksum"]);
    flipped(headers[headers.len() - 1] + 20, 0x01);
    refused_everywhere(&dir, &bad, &["checksum"]);
    // Random bytes behind a valid signature.
    let mut junk = bytes[..8].to_vec();
    let mut rng = jeans::ics::random::SplitMix64::new(11);
    junk.extend((0..4096).map(|_| rng.next_u64() as u8));
    std::fs::write(&bad, &junk).unwrap();
    refused_everywhere(&dir, &bad, &[]);
    std::fs::remove_dir_all(&dir).ok();
}

/// Snapshot-layout files without Coordinates, or without Masses (no MassTable to fall back
/// on), and a GADGET-layout file without either masses or a MassTable entry.
#[test]
fn missing_required_datasets_are_named() {
    use jeans_io::hdf5_snapshot::{write_raw, AttrValue, DatasetValues, RawDataset, RawGroup};
    let dir = scratch("missing");
    let good = good_ics(&dir);
    earlier_outputs(&dir, &good);
    let base: Snapshot = read_snapshot(&good).unwrap();
    for dataset in ["Coordinates", "Masses"] {
        let mut snap = base.clone();
        snap.groups[0].datasets.retain(|d| d.name != dataset);
        let bad = dir.join(format!("no-{dataset}.hdf5"));
        write_snapshot(&bad, &snap).unwrap();
        let what = format!("missing dataset /PartType0/{dataset}");
        let params = dir.join("run.toml");
        std::fs::write(
            &params,
            format!("[initial_conditions]\nkind = \"file\"\nfile = \"no-{dataset}.hdf5\"\n"),
        )
        .unwrap();
        fails(
            &["run", s(&params), "--output", s(&dir.join("out"))],
            &[&format!("no-{dataset}.hdf5"), &what],
        );
        fails(
            &["forces", s(&bad), "-o", s(&dir.join("forces.hdf5"))],
            &[&format!("no-{dataset}.hdf5"), dataset],
        );
        fails(
            &["render", s(&bad), "-o", s(&dir.join("picture.png"))],
            &[&format!("no-{dataset}.hdf5"), dataset],
        );
    }
    // GADGET: no Masses and MassTable[0] = 0.
    let n = 8;
    let counts = AttrValue::U32Array(vec![n as u32, 0, 0, 0, 0, 0]);
    let groups = vec![
        RawGroup {
            name: "Header".into(),
            attrs: vec![
                ("NumPart_ThisFile".into(), counts.clone()),
                ("NumPart_Total".into(), counts),
                ("MassTable".into(), AttrValue::F64Array(vec![0.0; 6])),
                ("BoxSize".into(), AttrValue::F64(1.0)),
            ],
            datasets: vec![],
        },
        RawGroup {
            name: "PartType0".into(),
            attrs: vec![],
            datasets: vec![RawDataset {
                name: "Coordinates".into(),
                values: DatasetValues::F64x3(vec![[0.5; 3]; n]),
                single_precision: true,
            }],
        },
    ];
    write_raw(&dir.join("gadget.hdf5"), &groups).unwrap();
    let params = dir.join("gadget.toml");
    std::fs::write(
        &params,
        "[initial_conditions]\nkind = \"file\"\nfile = \"gadget.hdf5\"\n",
    )
    .unwrap();
    fails(
        &["run", s(&params), "--output", s(&dir.join("out"))],
        &["gadget.hdf5", "/PartType0/Masses", "MassTable[0] = 0"],
    );
    std::fs::remove_dir_all(&dir).ok();
}

/// Outputs under a path whose parent is a regular file (refused even for root), the output
/// folder itself a file, and, where permissions bind (not as root), a read-only folder.
#[test]
fn unwritable_outputs_are_clear_errors() {
    let dir = scratch("unwritable");
    let good = good_ics(&dir);
    let blocker = write_file(&dir, "plain-file", "not a folder");
    let under = blocker.join("x.hdf5");
    fails(
        &["ic", "sod", "--resolution", "4", "-o", s(&under)],
        &["cannot write initial conditions", "plain-file/x.hdf5"],
    );
    // forces needs an isolated system.
    let sphere = dir.join("sphere.hdf5");
    let o = jeans(&["ic", "plummer", "--n", "200", "-o", s(&sphere)]);
    assert!(o.status.success());
    fails(
        &["forces", s(&sphere), "-o", s(&under)],
        &["plain-file/x.hdf5"],
    );
    fails(
        &["render", s(&good), "-o", s(&blocker.join("x.png"))],
        &["plain-file/x.png"],
    );
    fails(
        &["run", "--output", s(&blocker)],
        &["cannot create output folder", "plain-file"],
    );
    assert_eq!(std::fs::read(&blocker).unwrap(), b"not a folder");

    let locked = dir.join("read-only");
    std::fs::create_dir(&locked).unwrap();
    set_mode(&locked, 0o555);
    // Root writes regardless of the mode bits: check only where they bind.
    let probe = locked.join("probe");
    if std::fs::write(&probe, b"x").is_err() {
        fails(
            &[
                "ic",
                "sod",
                "--resolution",
                "4",
                "-o",
                s(&locked.join("x.hdf5")),
            ],
            &["read-only/x.hdf5.tmp", "creating the temporary file"],
        );
        fails(
            &["run", "--output", s(&locked.join("run"))],
            &["cannot create output folder", "read-only/run"],
        );
    } else {
        eprintln!("running as root: the read-only folder case is not checked");
        std::fs::remove_file(&probe).unwrap();
    }
    set_mode(&locked, 0o755);
    std::fs::remove_dir_all(&dir).ok();
}

#[cfg(unix)]
fn set_mode(path: &Path, mode: u32) {
    use std::os::unix::fs::PermissionsExt;
    std::fs::set_permissions(path, std::fs::Permissions::from_mode(mode)).unwrap();
}

#[cfg(not(unix))]
fn set_mode(_path: &Path, _mode: u32) {}

const SMALL_RUN: &str = "[initial_conditions]\nkind = \"uniform_box\"\nresolution = 8\n[time]\nt_end = 0.05\n[output]\nsnapshot_interval = 0.025\n";

/// A run whose second snapshot cannot be written: the disk is full (the temporary file is a
/// link to /dev/full) or the temporary name is taken by a folder. The run stops with an
/// error naming the file and the cause; the snapshots of an earlier run in the same folder
/// keep their bytes and no temporary file is left.
#[cfg(target_os = "linux")]
#[test]
fn failed_snapshot_write_mid_run_keeps_earlier_snapshots() {
    let dir = scratch("full");
    let params = write_file(&dir, "run.toml", SMALL_RUN);
    let out = dir.join("out");
    run_ok(&params, &out);
    let second = out.join("snapshot_0001.hdf5");
    let third = out.join("snapshot_0002.hdf5");
    let before = [
        std::fs::read(&second).unwrap(),
        std::fs::read(&third).unwrap(),
    ];
    let tmp = out.join("snapshot_0001.hdf5.tmp");

    std::os::unix::fs::symlink("/dev/full", &tmp).unwrap();
    fails(
        &["run", s(&params), "--output", s(&out)],
        &[
            "cannot write snapshot",
            "snapshot_0001.hdf5.tmp",
            "No space left on device",
        ],
    );
    assert!(std::fs::symlink_metadata(&tmp).is_err(), "temp link left");
    let after = [
        std::fs::read(&second).unwrap(),
        std::fs::read(&third).unwrap(),
    ];
    assert!(before == after, "an earlier snapshot changed");

    std::fs::create_dir(&tmp).unwrap();
    fails(
        &["run", s(&params), "--output", s(&out)],
        &["snapshot_0001.hdf5.tmp", "creating the temporary file"],
    );
    std::fs::remove_dir(&tmp).unwrap();
    let after = [
        std::fs::read(&second).unwrap(),
        std::fs::read(&third).unwrap(),
    ];
    assert!(before == after, "an earlier snapshot changed");
    std::fs::remove_dir_all(&dir).ok();
}

/// Parameter mistakes beyond those of cli.rs: each one line naming the file, the key and
/// the value, exiting before any output folder is made.
#[test]
fn more_bad_parameter_files() {
    let dir = scratch("params");
    let cases: &[(&str, &[&str])] = &[
        (
            "[hydra]\nx = 1\n",
            &["unknown section [hydra]", "did you mean [hydro]"],
        ),
        (
            "[hydro]\nviscosity = \"yes\"\n",
            &["[hydro] viscosity", "\"yes\"", "boolean"],
        ),
        (
            "[initial_conditions]\nresolution = 8.5\n",
            &["resolution", "8.5"],
        ),
        (
            "[initial_conditions]\nresolution = -4\n",
            &["resolution", "-4"],
        ),
        (
            "[initial_conditions]\nresolution = 99999999999999999999\n",
            &["resolution", "99999999999999999999"],
        ),
        (
            "[initial_conditions]\nresolution = 2\n",
            &["resolution = 2", "[4, 4096]"],
        ),
        (
            "[initial_conditions]\ndensity = -1.0\n",
            &["density = -1.0", "> 0"],
        ),
        (
            "[hydro]\nsound_speed = \"nan\"\n",
            &["sound_speed", "\"nan\""],
        ),
        (
            "[hydro]\nsound_speed = -0.0\n",
            &["sound_speed = -0.0", "> 0"],
        ),
        ("[hydro]\ngamma = nan\n", &["gamma = nan", "NaN"]),
        ("[time]\nt_end = inf\n", &["t_end = inf", "finite"]),
        ("[time]\nt_end = 1e400\n", &["t_end", "overflow"]),
        ("[gravity]\nsoftening = -0.01\n", &["softening = -0.01"]),
        ("hydro = 3\n", &["[hydro]", "must be a table"]),
        ("[hydro]\n[hydro]\n", &["hydro"]),
        (
            "[initial_conditions]\nkind = \"file\"\n",
            &["file", "must name an HDF5 file"],
        ),
        (
            "[initial_conditions]\nkind = \"plummer\"\n",
            &["kind", "plummer"],
        ),
    ];
    for (i, (text, needles)) in cases.iter().enumerate() {
        let path = dir.join(format!("case{i}.toml"));
        std::fs::write(&path, text).unwrap();
        let o = run(&path, &dir.join("never"));
        let err = stderr(&o);
        assert!(!o.status.success(), "{text:?} accepted");
        assert_eq!(err.trim().lines().count(), 1, "{text:?}: {err}");
        assert!(err.contains(&format!("case{i}.toml")), "{text:?}: {err}");
        for n in *needles {
            assert!(err.contains(n), "{text:?}: {n:?} missing from {err}");
        }
    }
    // Not UTF-8: the line and column of the first bad byte.
    let path = write_file(&dir, "binary.toml", b"[hydro]\nkernel = \"\xff\"\n");
    fails(
        &["run", s(&path), "--output", s(&dir.join("never"))],
        &["binary.toml:2:11", "not valid UTF-8"],
    );
    // A missing initial-conditions file is named with the folder it was looked for in.
    let path = dir.join("nofile.toml");
    std::fs::write(
        &path,
        "[initial_conditions]\nkind = \"file\"\nfile = \"absent.hdf5\"\n",
    )
    .unwrap();
    fails(
        &["run", s(&path), "--output", s(&dir.join("never"))],
        &["absent.hdf5", "reading the file"],
    );
    assert!(!dir.join("never").exists(), "a refused run made its folder");
    std::fs::remove_dir_all(&dir).ok();
}

/// Nonsense `[sinks]` settings: one line each naming the key and the value.
#[test]
fn bad_sink_parameters_are_refused() {
    let dir = scratch("bad-sinks");
    let base = "[initial_conditions]\nkind = \"collapse\"\nresolution = 16\n[gravity]\nenabled = true\n[sinks]\nenabled = true\n";
    let cases: [(&str, &[&str]); 6] = [
        (
            "r_acc = 0.05\n",
            &["[sinks] rho_create", "must be finite and > 0"],
        ),
        (
            "rho_create = 100.0\nr_acc = -0.1\n",
            &["[sinks] r_acc = -0.1"],
        ),
        (
            "rho_create = 100.0\nr_acc = 0.05\nf_acc = 1.5\n",
            &["[sinks] f_acc = 1.5", "(0, 1]"],
        ),
        (
            "rho_create = 100.0\nr_acc = 0.05\nsink_sink_softening = -0.01\n",
            &["[sinks] sink_sink_softening", "-0.01"],
        ),
        (
            "rho_create = 0.01\nr_acc = 0.05\n",
            &["rho_create = 0.01", "initial maximum gas density"],
        ),
        (
            "rho_create = 100.0\nr_acc = 0.05\nsoftening = nan\n",
            &["[sinks] softening"],
        ),
    ];
    for (k, (extra, needles)) in cases.iter().enumerate() {
        let params = write_file(&dir, &format!("p{k}.toml"), format!("{base}{extra}"));
        let out = dir.join(format!("out{k}"));
        let line = fails(&["run", s(&params), "--output", s(&out)], needles);
        assert_eq!(line.lines().count(), 1, "{line}");
    }
    // Sinks without gravity.
    let params = write_file(
        &dir,
        "nograv.toml",
        base.replace("enabled = true\n[sinks]", "enabled = false\n[sinks]")
            + "rho_create = 100.0\nr_acc = 0.05\n",
    );
    fails(
        &["run", s(&params), "--output", s(&dir.join("o"))],
        &["[sinks] enabled", "[gravity] enabled = true"],
    );
    std::fs::remove_dir_all(&dir).ok();
}

/// A turbulent cloud's mistakes (issue: a virial parameter < 0, a grid too coarse for the
/// particle number, a wrong dimension, an unknown unit): one line each naming the key and
/// the value, and an output folder already there is left as it was.
#[test]
fn bad_turbulent_cloud_parameters_are_refused() {
    let dir = scratch("bad-turbulence");
    let base = "[units]\nmass = \"Msun\"\nlength = \"pc\"\nvelocity = \"km/s\"\n[initial_conditions]\nkind = \"turbulent_cloud\"\nmass = \"50 Msun\"\nradius = \"0.1875 pc\"\n[gravity]\nenabled = true\n[time]\nmax_steps = 1\n";
    let cases: [(&str, &[&str]); 5] = [
        (
            "virial_parameter = -0.5\n",
            &["[initial_conditions] virial_parameter = -0.5", ">= 0"],
        ),
        (
            "particles = 2000000\nturbulence_grid = 16\n",
            &[
                "p1.toml",
                "turbulence_grid = 16",
                "too coarse",
                "turbulence_grid >= 79",
            ],
        ),
        (
            "solenoidal_fraction = 1.5\n",
            &["solenoidal_fraction = 1.5", "[0, 1]"],
        ),
        (
            "omega = \"3 km/s\"\n",
            &["[initial_conditions] omega = \"3 km/s\"", "angular speed"],
        ),
        (
            "radius = \"0.2 parsecs\"\n",
            &["radius = \"0.2 parsecs\"", "unknown unit 'parsecs'"],
        ),
    ];
    let out = dir.join("out");
    std::fs::create_dir_all(&out).unwrap();
    let kept = out.join("snapshot_0000.hdf5");
    std::fs::write(&kept, b"an earlier run's snapshot").unwrap();
    for (k, (extra, needles)) in cases.iter().enumerate() {
        // The case's keys replace the base's (TOML refuses a key given twice).
        let mut text = base.to_owned();
        for line in extra.lines() {
            let key = line.split('=').next().unwrap();
            text = text
                .lines()
                .filter(|l| !l.starts_with(key))
                .map(|l| format!("{l}\n"))
                .collect();
            text = text.replace(
                "kind = \"turbulent_cloud\"\n",
                &format!("kind = \"turbulent_cloud\"\n{line}\n"),
            );
        }
        let params = write_file(&dir, &format!("p{k}.toml"), text);
        let line = fails(&["run", s(&params), "--output", s(&out)], needles);
        assert_eq!(line.trim().lines().count(), 1, "{line}");
    }
    let names: Vec<_> = std::fs::read_dir(&out).unwrap().collect();
    assert_eq!(names.len(), 1, "a refused run wrote into the output folder");
    assert_eq!(std::fs::read(&kept).unwrap(), b"an earlier run's snapshot");
    std::fs::remove_dir_all(&dir).ok();
}

/// A jeans built without MPI that mpirun starts as one of several ranks (mpirun says so in
/// its environment) refuses in one line, rather than run R copies into one folder.
#[cfg(not(feature = "mpi"))]
#[test]
fn mpirun_without_the_mpi_feature_is_refused() {
    let o = std::process::Command::new(env!("CARGO_BIN_EXE_jeans"))
        .args(["run", "--output", "never"])
        .env("OMPI_COMM_WORLD_SIZE", "2")
        .output()
        .unwrap();
    let err = stderr(&o);
    assert!(!o.status.success());
    assert_eq!(err.trim().lines().count(), 1, "{err}");
    assert!(
        err.contains("built without MPI, but mpirun started it as one of 2 ranks")
            && err.contains("--features mpi"),
        "{err}"
    );
    assert!(!Path::new("never").exists());
}
