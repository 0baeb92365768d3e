//! `jeans ic` writes every built-in problem, and running the file gives the same t = 0
//! snapshot as the run generating the problem itself; every examples/*/params.toml runs.

#[allow(dead_code)]
mod common;
use common::{jeans, s, scratch, stderr};
use jeans_io::hdf5_snapshot::{read_snapshot, DatasetValues, Snapshot};
use jeans_io::params::RunParams;
use std::path::{Path, PathBuf};

fn run_ok(params: &Path, out: &Path) {
    let o = jeans(&["run", s(params), "--output", s(out), "--threads", "1"]);
    assert!(o.status.success(), "{}: {}", params.display(), stderr(&o));
}

/// Largest difference between two snapshots' particle data, relative to each dataset's
/// largest magnitude; the header must agree exactly.
fn max_difference(a: &Snapshot, b: &Snapshot) -> (f64, String) {
    assert_eq!(a.header.time, b.header.time);
    assert_eq!(a.header.periodic, b.header.periodic);
    assert_eq!(a.header.kernel_name, b.header.kernel_name);
    assert_eq!(a.header.gamma, b.header.gamma);
    assert_eq!(a.groups.len(), b.groups.len());
    let mut worst = (0.0, String::new());
    for (ga, gb) in a.groups.iter().zip(&b.groups) {
        assert_eq!(ga.part_type, gb.part_type);
        let names = |g: &jeans_io::hdf5_snapshot::ParticleGroup| {
            g.datasets
                .iter()
                .map(|d| d.name.clone())
                .collect::<Vec<_>>()
        };
        assert_eq!(names(ga), names(gb));
        for (da, db) in ga.datasets.iter().zip(&gb.datasets) {
            let flat = |v: &DatasetValues| -> Vec<f64> {
                match v {
                    DatasetValues::F64(x) => x.clone(),
                    DatasetValues::F64x3(x) => x.iter().flatten().copied().collect(),
                    DatasetValues::U64(x) => x.iter().map(|&i| i as f64).collect(),
                }
            };
            let (x, y) = (flat(&da.values), flat(&db.values));
            assert_eq!(x.len(), y.len(), "{}", da.name);
            let scale = x.iter().fold(0.0f64, |m, v| m.max(v.abs())).max(1e-300);
            let d = x
                .iter()
                .zip(&y)
                .fold(0.0f64, |m, (p, q)| m.max((p - q).abs() / scale));
            if d > worst.0 {
                worst = (d, da.name.clone());
            }
        }
    }
    worst
}

/// For each gas problem `jeans run` can generate: `jeans ic KIND --params P` then a run of P
/// with `kind = "file"` gives the t = 0 snapshot of the run of P itself, to round-off (the
/// isolated collapse is shifted into a positive box on writing and back on reading).
#[test]
fn ic_file_runs_give_the_built_in_initial_snapshot() {
    let dir = scratch("ic-roundtrip");
    // (problem, more [initial_conditions] keys, further sections)
    let cases = [
        ("isothermal_shock", "", ""),
        (
            "sod",
            "lattice = \"cubic\"\n",
            "[hydro]\neos = \"adiabatic\"\ngamma = 1.4\nkernel = \"cubic_spline\"\n",
        ),
        (
            "uniform_box",
            "jitter = 0.2\nvelocity_dispersion = 0.3\nseed = 7\n",
            "[hydro]\neos = \"adiabatic\"\n",
        ),
        (
            "collapse",
            "resolution = 16\n",
            "[gravity]\nenabled = true\nsoftening = 0.01\n",
        ),
        (
            "turbulent_cloud",
            "particles = 500\nturbulence_grid = 16\nomega = 0.5\n",
            "[gravity]\nenabled = true\n",
        ),
    ];
    // Every problem `jeans run` generates (all but "file") is covered.
    let built_in: Vec<&str> = jeans::problems::Kind::ALL
        .into_iter()
        .filter(|k| k.is_built_in())
        .map(|k| k.name())
        .collect();
    let tested: Vec<&str> = cases.iter().map(|c| c.0).collect();
    assert_eq!(tested, built_in, "a problem is not tested");

    for (kind, ic_keys, sections) in cases {
        // Tiny resolution (the collapse's tiles are 16 layers) and one step.
        let base = format!(
            "[initial_conditions]\nkind = \"{kind}\"\nresolution = 8\n{ic_keys}[time]\nmax_steps = 1\n{sections}"
        );
        let base = if ic_keys.starts_with("resolution") {
            base.replacen("resolution = 8\n", "", 1)
        } else {
            base
        };
        let mut params = RunParams::from_toml_str(&base, kind).unwrap_or_else(|e| {
            panic!("{kind}: {e}\n{base}");
        });
        let p_builtin = dir.join(format!("{kind}.toml"));
        std::fs::write(&p_builtin, params.to_toml_string()).unwrap();
        let ic = dir.join(format!("{kind}.hdf5"));
        let o = jeans(&[
            "ic",
            kind,
            "--params",
            p_builtin.to_str().unwrap(),
            "-o",
            ic.to_str().unwrap(),
        ]);
        assert!(o.status.success(), "{kind}: {}", stderr(&o));
        params.initial_conditions.kind = "file".into();
        params.initial_conditions.file = ic.file_name().unwrap().to_str().unwrap().into();
        let p_file = dir.join(format!("{kind}-file.toml"));
        std::fs::write(&p_file, params.to_toml_string()).unwrap();

        let (out_a, out_b) = (dir.join(format!("{kind}-a")), dir.join(format!("{kind}-b")));
        run_ok(&p_builtin, &out_a);
        run_ok(&p_file, &out_b);
        let a = read_snapshot(&out_a.join("snapshot_0000.hdf5")).unwrap();
        let b = read_snapshot(&out_b.join("snapshot_0000.hdf5")).unwrap();
        assert_eq!(a.header.time, 0.0);
        let n = a.groups[0].datasets[0].values.len();
        assert!(n > 100, "{kind}: {n} particles");
        let (diff, name) = max_difference(&a, &b);
        eprintln!("{kind}: {n} particles, largest relative difference {diff:e} ({name})");
        assert!(
            diff < 1e-12,
            "{kind}: {name} differs by {diff:e} (relative)"
        );
    }
    std::fs::remove_dir_all(&dir).ok();
}

/// Every examples/*/params.toml runs at tiny resolution for two steps (a copy with
/// resolution 8 or 16 and max_steps = 2) and writes its snapshots; every problem has one.
#[test]
fn every_example_runs() {
    let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../examples");
    let dir = scratch("examples");
    let mut kinds = Vec::new();
    let mut examples: Vec<PathBuf> = std::fs::read_dir(&root)
        .unwrap()
        .map(|e| e.unwrap().path())
        .filter(|p| p.join("params.toml").exists())
        .collect();
    examples.sort();
    assert!(examples.len() >= 4, "{examples:?}");
    for ex in examples {
        let name = ex.file_name().unwrap().to_str().unwrap().to_owned();
        assert!(ex.join("README.md").exists(), "{name} has no README.md");
        let mut p = RunParams::from_file(&ex.join("params.toml")).unwrap();
        kinds.push(p.initial_conditions.kind.clone());
        let ic = &mut p.initial_conditions;
        ic.resolution = if ic.kind == "collapse" { 16 } else { 8 };
        ic.particles = 1000;
        if ic.kind == "file" {
            // The copy lives elsewhere: the file is found from the example's folder.
            ic.file = ex.join(&ic.file).to_str().unwrap().into();
        }
        p.time.max_steps = 2;
        let params = dir.join(format!("{name}.toml"));
        std::fs::write(&params, p.to_toml_string()).unwrap();
        let out = dir.join(&name);
        run_ok(&params, &out);
        let first = read_snapshot(&out.join("snapshot_0000.hdf5")).unwrap();
        assert_eq!(first.header.time, 0.0, "{name}");
        let last = read_snapshot(&out.join("snapshot_0001.hdf5")).unwrap();
        assert!(last.header.time > 0.0, "{name}: no step taken");
    }
    for kind in [
        "isothermal_shock",
        "sod",
        "uniform_box",
        "collapse",
        "turbulent_cloud",
    ] {
        assert!(kinds.iter().any(|k| k == kind), "no example of {kind}");
    }
    std::fs::remove_dir_all(&dir).ok();
}
