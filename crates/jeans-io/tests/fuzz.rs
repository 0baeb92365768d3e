//! Deterministic fuzz tests of the two readers of untrusted input: the snapshot / initial
//! conditions reader and the parameter-file reader. Each returns `Ok` or `Err` on any bytes;
//! a panic anywhere, or a panic inside our own code that the parser guard would otherwise
//! report as a "corrupt file", fails the test with the seed's case number.
//!
//! Seeds and case counts are fixed (`SNAPSHOT_SEED`, `SNAPSHOT_CASES`, `PARAMS_SEED`,
//! `PARAMS_CASES`), so a failure reproduces exactly; `JEANS_FUZZ_CASES=N` runs N cases of
//! each instead, for a longer search.

use jeans::ics::random::SplitMix64;
use jeans::kernel::KernelKind;
use jeans_io::hdf5_snapshot::{read_raw, read_snapshot, write_snapshot, SnapshotError};
use jeans_io::initial_conditions::{read_initial_conditions, BoundaryChoice, IcOptions};
use jeans_io::params::RunParams;
use jeans_io::snapshot::{particles_from_file, snapshot_with_sinks, SnapshotMeta, CODE_UNITS};
use std::cell::RefCell;
use std::panic::{self, AssertUnwindSafe};
use std::path::{Path, PathBuf};
use std::sync::Once;

const SNAPSHOT_SEED: u64 = 0x5EED_0001;
const SNAPSHOT_CASES: usize = 3000;
const PARAMS_SEED: u64 = 0x5EED_0002;
const PARAMS_CASES: usize = 3000;

thread_local! {
    /// Source file and line of each panic on this thread since the last `take_panics`.
    static PANICS: RefCell<Vec<String>> = const { RefCell::new(Vec::new()) };
}

/// Records where panics happen (the guard in hdf5_snapshot.rs turns them into errors, so
/// the location is the only way to tell a bug of ours from one of the third-party parser).
/// A caught panic of the third-party parser is counted, not printed.
fn record_panics() {
    static HOOK: Once = Once::new();
    HOOK.call_once(|| {
        let default = panic::take_hook();
        panic::set_hook(Box::new(move |info| {
            let at = info
                .location()
                .map(|l| format!("{}:{}", l.file(), l.line()))
                .unwrap_or_default();
            // Ours (a bug, or a failing assertion of this test): shown as usual.
            if ours(&at) {
                default(info);
            }
            PANICS.with(|p| p.borrow_mut().push(format!("{at}: {info}")));
        }));
    });
}

fn take_panics() -> Vec<String> {
    PANICS.with(|p| std::mem::take(&mut *p.borrow_mut()))
}

/// A panic located in this workspace's sources is our bug: rustc names them relative to the
/// workspace root, dependencies and std by absolute paths.
fn ours(location: &str) -> bool {
    location.starts_with("crates/")
}

/// `default`, or `JEANS_FUZZ_CASES` where set.
fn cases(default: usize) -> usize {
    std::env::var("JEANS_FUZZ_CASES")
        .ok()
        .and_then(|n| n.parse().ok())
        .unwrap_or(default)
}

fn below(rng: &mut SplitMix64, n: usize) -> usize {
    (rng.next_u64() % n.max(1) as u64) as usize
}

/// 1 to 4 edits: byte overwrite (random or an interesting value), insertion, removal, a
/// zeroed or 0xff run, a copied block, or truncation.
fn mutate(rng: &mut SplitMix64, bytes: &mut Vec<u8>) {
    const SPECIAL: [u8; 8] = [0x00, 0x01, 0x7f, 0x80, 0xfe, 0xff, 0x08, 0x10];
    for _ in 0..1 + below(rng, 4) {
        if bytes.is_empty() {
            return;
        }
        let at = below(rng, bytes.len());
        match below(rng, 8) {
            0 | 1 => bytes[at] = rng.next_u64() as u8,
            2 => bytes[at] = SPECIAL[below(rng, SPECIAL.len())],
            3 => bytes.insert(at, rng.next_u64() as u8),
            4 => {
                bytes.remove(at);
            }
            5 => {
                let fill = if rng.next_u64() & 1 == 0 { 0x00 } else { 0xff };
                let end = (at + 1 + below(rng, 16)).min(bytes.len());
                bytes[at..end].iter_mut().for_each(|b| *b = fill);
            }
            6 => {
                let from = below(rng, bytes.len());
                let len = (1 + below(rng, 32))
                    .min(bytes.len() - from)
                    .min(bytes.len() - at);
                let block = bytes[from..from + len].to_vec();
                bytes[at..at + len].copy_from_slice(&block);
            }
            _ => bytes.truncate(at),
        }
    }
}

struct Scratch(PathBuf);

impl Scratch {
    fn new(tag: &str) -> Self {
        let d = std::env::temp_dir().join(format!("jeans-fuzz-{tag}-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&d);
        std::fs::create_dir_all(&d).unwrap();
        Self(d)
    }
}

impl Drop for Scratch {
    fn drop(&mut self) {
        let _ = std::fs::remove_dir_all(&self.0);
    }
}

/// A small valid snapshot with gas, collisionless particles and two sinks, as `jeans run`
/// writes it.
fn valid_snapshot(path: &Path) {
    let (mut gas, boundary) = jeans::ics::lattice::uniform_box(3, 1.0, 1.0, 0.2, 5, 1.3);
    gas.u = vec![1.0; gas.len()];
    gas.h = vec![0.4; gas.len()];
    let (pos, vel, mass) = jeans::ics::sphere::plummer(5, 1.0, 1.0, 10.0, 9);
    let mut dm = jeans::Particles::from_state(pos, vel, mass);
    dm.id = (1000..1005).collect();
    let meta = SnapshotMeta {
        time: 0.25,
        boundary,
        kernel: KernelKind::WendlandC2,
        gamma: 5.0 / 3.0,
        run_name: "fuzz",
        units: CODE_UNITS,
        parameters: vec![("time:t_end".into(), "1.0".into())],
    };
    let mut sinks = jeans::sinks::Sinks::with_len(2);
    sinks.id = vec![2000, 2001];
    sinks.pos = vec![[0.25, 0.5, 0.75], [0.5, 0.5, 0.5]];
    sinks.mass = vec![0.5, 0.25];
    sinks.r_acc = vec![0.05, 0.1];
    sinks.formation_time = vec![0.1, 0.2];
    write_snapshot(path, &snapshot_with_sinks(&gas, &dm, &sinks, &meta)).unwrap();
}

/// Every reader of an HDF5 file on the same bytes; returns how many succeeded and how many
/// reported a (caught) parser panic.
fn read_all(path: &Path) -> (usize, usize) {
    let opts = IcOptions {
        kernel: KernelKind::WendlandC2,
        boundary: BoundaryChoice::Auto,
        gamma: Some(5.0 / 3.0),
        units: jeans_io::snapshot::CODE_UNITS,
    };
    let shown = path.display().to_string();
    let mut ok = 0;
    let mut parser_panics = 0;
    let mut check = |r: Result<(), String>, is_panic: bool| match r {
        Ok(()) => ok += 1,
        Err(msg) => {
            assert!(msg.contains(&shown), "error does not name the file: {msg}");
            parser_panics += usize::from(is_panic);
        }
    };
    let s = read_snapshot(path);
    let p = matches!(s, Err(SnapshotError::ParserPanic { .. }));
    check(s.map(|_| ()).map_err(|e| e.to_string()), p);
    let r = read_raw(path, &["Coordinates", "Masses", "ParticleIDs"]);
    let p = matches!(r, Err(SnapshotError::ParserPanic { .. }));
    check(r.map(|_| ()).map_err(|e| e.to_string()), p);
    let f = particles_from_file(path, KernelKind::CubicSpline);
    check(f.map(|_| ()), false);
    let i = read_initial_conditions(path, &opts);
    check(i.map(|_| ()), false);
    (ok, parser_panics)
}

/// A GADGET-layout initial-conditions file (single precision, dark matter masses from the
/// MassTable, GADGET-4 units), which `read_initial_conditions` reads by its own code path.
fn valid_gadget_file(path: &Path) {
    use jeans_io::hdf5_snapshot::{write_raw, AttrValue, DatasetValues, RawDataset, RawGroup};
    let (gas, _) = jeans::ics::lattice::uniform_box(3, 1.0, 1.0, 0.2, 5, 1.3);
    let n = gas.len();
    let counts = AttrValue::U32Array(vec![n as u32, 4, 0, 0, 0, 0]);
    let ds = |name: &str, values| RawDataset {
        name: name.into(),
        values,
        single_precision: true,
    };
    let groups = vec![
        RawGroup {
            name: "Header".into(),
            attrs: vec![
                ("NumPart_ThisFile".into(), counts.clone()),
                ("NumPart_Total".into(), counts),
                (
                    "NumPart_Total_HighWord".into(),
                    AttrValue::U32Array(vec![0; 6]),
                ),
                (
                    "MassTable".into(),
                    AttrValue::F64Array(vec![0.0, 0.5, 0.0, 0.0, 0.0, 0.0]),
                ),
                ("BoxSize".into(), AttrValue::F64(1.0)),
                ("Time".into(), AttrValue::F64(0.0)),
                ("NumFilesPerSnapshot".into(), AttrValue::I32Array(vec![1])),
                ("Flag_Entropy_ICs".into(), AttrValue::I32Array(vec![0])),
            ],
            datasets: vec![],
        },
        RawGroup {
            name: "Parameters".into(),
            attrs: vec![
                ("UnitLength_in_cm".into(), AttrValue::F64(3.085678e21)),
                ("UnitMass_in_g".into(), AttrValue::F64(1.989e43)),
                ("UnitVelocity_in_cm_per_s".into(), AttrValue::F64(1e5)),
                ("ComovingIntegrationOn".into(), AttrValue::I32Array(vec![0])),
            ],
            datasets: vec![],
        },
        RawGroup {
            name: "PartType0".into(),
            attrs: vec![],
            datasets: vec![
                ds("Coordinates", DatasetValues::F64x3(gas.pos.clone())),
                ds("Velocities", DatasetValues::F64x3(vec![[0.1; 3]; n])),
                ds("Masses", DatasetValues::F64(vec![1.0 / n as f64; n])),
                ds("ParticleIDs", DatasetValues::U64((1..=n as u64).collect())),
                ds("InternalEnergy", DatasetValues::F64(vec![1.0; n])),
                ds("SmoothingLength", DatasetValues::F64(vec![0.5; n])),
            ],
        },
        RawGroup {
            name: "PartType1".into(),
            attrs: vec![],
            datasets: vec![
                ds(
                    "Coordinates",
                    DatasetValues::F64x3(vec![[0.25; 3], [0.5; 3], [0.75; 3], [0.9; 3]]),
                ),
                ds("ParticleIDs", DatasetValues::U64(vec![100, 101, 102, 103])),
            ],
        },
    ];
    write_raw(path, &groups).unwrap();
}

/// `cases` mutations of `original`: every reader returns Ok or an error naming the file,
/// and no panic comes from our code. Returns (reads ok, errors, caught parser panics).
fn fuzz_file(dir: &Path, original: &[u8], seed: u64, n_cases: usize) -> (usize, usize, usize) {
    let path = dir.join("mutated.hdf5");
    let mut rng = SplitMix64::new(seed);
    let (mut ok, mut failed, mut parser_panics) = (0, 0, 0);
    for case in 0..n_cases {
        let mut bytes = original.to_vec();
        mutate(&mut rng, &mut bytes);
        std::fs::write(&path, &bytes).unwrap();
        let outcome = panic::catch_unwind(AssertUnwindSafe(|| read_all(&path)));
        let panics = take_panics();
        let Ok((n_ok, n_panic)) = outcome else {
            panic!("seed {seed:#x} case {case}: a reader panicked through our API: {panics:?}");
        };
        if let Some(p) = panics.iter().find(|p| ours(p)) {
            panic!(
                "seed {seed:#x} case {case}: panic in our code (reported as a corrupt file): {p}"
            );
        }
        ok += n_ok;
        failed += 4 - n_ok;
        parser_panics += n_panic;
    }
    (ok, failed, parser_panics)
}

/// Random mutations and truncations of a valid Jeans snapshot and of a valid GADGET file.
#[test]
fn snapshot_readers_survive_mutated_files() {
    record_panics();
    let dir = Scratch::new("snapshot");
    let jeans_file = dir.0.join("jeans.hdf5");
    valid_snapshot(&jeans_file);
    // All four readers take a Jeans snapshot; the GADGET file is for read_raw and
    // read_initial_conditions.
    assert_eq!(read_all(&jeans_file), (4, 0));
    let gadget_file = dir.0.join("gadget.hdf5");
    valid_gadget_file(&gadget_file);
    assert_eq!(read_all(&gadget_file), (2, 0));
    let n_cases = cases(SNAPSHOT_CASES);
    for (file, seed) in [
        (jeans_file, SNAPSHOT_SEED),
        (gadget_file, SNAPSHOT_SEED + 1),
    ] {
        let original = std::fs::read(&file).unwrap();
        let (ok, failed, parser_panics) = fuzz_file(&dir.0, &original, seed, n_cases / 2);
        eprintln!(
            "{} mutations of {} (seed {seed:#x}): {ok} reads ok, {failed} errors, {parser_panics} hdf5-pure panics caught",
            n_cases / 2,
            file.file_name().unwrap().to_string_lossy()
        );
        // Both outcomes occur: the mutations neither always spare nor always break the file.
        assert!(ok > 50 && failed > 500, "ok {ok}, failed {failed}");
    }
}

/// Cuts of the file at many lengths: the truncation check refuses each one.
#[test]
fn every_truncation_is_an_error() {
    record_panics();
    let dir = Scratch::new("truncate");
    let good = dir.0.join("good.hdf5");
    valid_snapshot(&good);
    let original = std::fs::read(&good).unwrap();
    let path = dir.0.join("cut.hdf5");
    // Every 97th cut and the last 64: about 400 files.
    let cuts = (0..original.len())
        .step_by(97)
        .chain(original.len().saturating_sub(64)..original.len());
    for cut in cuts {
        std::fs::write(&path, &original[..cut]).unwrap();
        let (ok, _) = read_all(&path);
        assert_eq!(
            ok,
            0,
            "a file cut at {cut} of {} bytes was read",
            original.len()
        );
        let panics = take_panics();
        assert!(!panics.iter().any(|p| ours(p)), "cut {cut}: {panics:?}");
    }
}

const VALID_TOML: &str = r#"
[simulation]
name = "fuzz"
threads = 1

[initial_conditions]
kind = "uniform_box"
resolution = 8
density = 2.5
jitter = 0.1
velocity_dispersion = 0.01

[hydro]
kernel = "cubic_spline"
eta = 1.2
eos = "adiabatic"
gamma = 1.4
viscosity = true

[gravity]
enabled = true
softening = 0.01
order = 4
theta = 0.6

[tree]
leaf_size = 16

[time]
t_end = 0.5
courant = 0.3
dt_max = inf
max_steps = 10

[output]
directory = "out"
snapshot_interval = 0.1
"#;

/// Random byte edits of a valid parameter file (on top of the edit fuzz in params.rs, this
/// also feeds non-UTF-8 bytes through `from_file`).
#[test]
fn parameter_reader_survives_mutated_files() {
    record_panics();
    let dir = Scratch::new("params");
    let path = dir.0.join("params.toml");
    let shown = path.display().to_string();
    assert!(RunParams::from_toml_str(VALID_TOML, "x").is_ok());
    let mut rng = SplitMix64::new(PARAMS_SEED);
    let (mut ok, mut failed) = (0, 0);
    let n_cases = cases(PARAMS_CASES / 2);
    for case in 0..n_cases {
        let mut bytes = VALID_TOML.as_bytes().to_vec();
        mutate(&mut rng, &mut bytes);
        std::fs::write(&path, &bytes).unwrap();
        let r = panic::catch_unwind(|| RunParams::from_file(&path));
        let Ok(r) = r else {
            panic!(
                "case {case}: the parameter reader panicked: {:?}",
                take_panics()
            );
        };
        match r {
            Ok(p) => {
                ok += 1;
                assert_accepted_is_sane(&p, case);
            }
            Err(e) => {
                failed += 1;
                let msg = e.to_string();
                assert!(msg.starts_with(&shown), "case {case}: {msg}");
                assert!(!msg.contains('\n'), "case {case}: not one line: {msg:?}");
            }
        }
    }
    eprintln!("{n_cases} mutated parameter files (seed {PARAMS_SEED:#x}): {ok} accepted, {failed} refused");
    assert!(ok > 20 && failed > 200, "ok {ok}, failed {failed}");
}

/// What any accepted parameter set satisfies: no numeric parameter is NaN, and it writes
/// out and reads back to itself.
fn assert_accepted_is_sane(p: &RunParams, case: usize) {
    let defaults = RunParams::default().flatten();
    for ((key, value), (_, default)) in p.flatten().into_iter().zip(defaults) {
        if default.parse::<f64>().is_ok() {
            assert!(
                value.parse::<f64>().is_ok_and(|x| !x.is_nan()),
                "case {case}: accepted {key} = {value}"
            );
        }
    }
    let back = RunParams::from_toml_str(&p.to_toml_string(), "back.toml");
    assert_eq!(back.ok().as_ref(), Some(p), "case {case}: no round trip");
}

/// Values a user might write by mistake, each of the wrong type or range for some key.
const ODD_VALUES: &[&str] = &[
    "0",
    "-1",
    "1",
    "4",
    "-0.0",
    "1e308",
    "-1e308",
    "1e-320",
    "9223372036854775807",
    "-9223372036854775808",
    "18446744073709551615",
    "1e999",
    "nan",
    "+nan",
    "-nan",
    "inf",
    "-inf",
    "\"nan\"",
    "\"inf\"",
    "\"1.0\"",
    "\"\"",
    "\"glass\"",
    "\"file\"",
    "\"sod\"",
    "\"adiabatic\"",
    "true",
    "false",
    "[]",
    "[1, 2]",
    "{}",
    "{ a = 1 }",
    "1979-05-27T07:32:00Z",
    "0x10",
    "1_000",
    "0.5",
    "2.0",
];

/// Random TOML documents of known keys, unknown keys, empty and duplicated tables, and odd
/// values: the reader never panics; what it accepts is sane.
#[test]
fn parameter_reader_survives_odd_values() {
    record_panics();
    let keys = RunParams::default().flatten();
    let mut rng = SplitMix64::new(PARAMS_SEED ^ 0xABCD);
    let (mut ok, mut failed) = (0, 0);
    let n_cases = cases(PARAMS_CASES / 2);
    for case in 0..n_cases {
        let mut text = String::new();
        let mut section = "";
        for _ in 0..1 + below(&mut rng, 6) {
            let (key, _) = &keys[below(&mut rng, keys.len())];
            let (s, k) = key.split_once(':').unwrap();
            match below(&mut rng, 12) {
                // An empty table, perhaps one already opened (a duplicate-table error).
                0 => text.push_str(&format!("[{s}]\n")),
                1 => text.push_str(&format!("[{s}]\nnot_a_key = 1\n")),
                2 => text.push_str(&format!(
                    "{s}.{k} = {}\n",
                    ODD_VALUES[below(&mut rng, ODD_VALUES.len())]
                )),
                _ => {
                    if s != section {
                        text.push_str(&format!("[{s}]\n"));
                        section = s;
                    }
                    let v = ODD_VALUES[below(&mut rng, ODD_VALUES.len())];
                    text.push_str(&format!("{k} = {v}\n"));
                }
            }
            if text.contains(&format!("[{s}]\n")) {
                section = s;
            }
        }
        let r = panic::catch_unwind(|| RunParams::from_toml_str(&text, "odd.toml"));
        let Ok(r) = r else {
            panic!("case {case}: panicked on:\n{text}\n{:?}", take_panics());
        };
        match r {
            Ok(p) => {
                ok += 1;
                assert_accepted_is_sane(&p, case);
            }
            Err(e) => {
                failed += 1;
                let msg = e.to_string();
                assert!(msg.starts_with("odd.toml"), "case {case}: {msg}");
                assert!(!msg.contains('\n'), "case {case}: {msg:?}");
            }
        }
    }
    eprintln!(
        "{n_cases} odd parameter files (seed {:#x}): {ok} accepted, {failed} refused",
        PARAMS_SEED ^ 0xABCD
    );
    assert!(ok > 50 && failed > 200, "ok {ok}, failed {failed}");
}
