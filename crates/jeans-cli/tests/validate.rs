//! `jeans validate` end to end: the small-N validation problems run and pass their checks
//! (the CI's validation runs: issue 5), the table and figures are written, and bad
//! arguments give one clear error.

#[allow(dead_code)]
mod common;
use common::{jeans, s, scratch, stderr};
use std::path::PathBuf;

/// The free fall at its default N (and its N/8 companion), as `.ci/run` runs it through
/// the test command: every check within its tolerance, the table lists each check, and the
/// figures are PNGs. The table already holds another problem (from an older table, made
/// by one command): its row and section stay, the section now naming that command.
#[test]
fn free_fall_passes_its_checks() {
    let dir = scratch("validate-free-fall");
    let table = dir.join("table.md");
    std::fs::write(
        &table,
        "# Validation\n\nMade by `jeans validate all --n 7`. Each check...\n\n\
         | problem | check | measured | tolerance | result | why this tolerance |\n\
         |---|---|---|---|---|---|\n\
         | polytrope | kept row | 1.000e-3 | 1.0e-2 | ok | why |\n\
         | free_fall | stale row | 9.000e0 | 1.0e-2 | **failed** | why |\n\n\
         ## free_fall\n\nstale summary\n\n\
         ## polytrope\n\nkept summary\n\n![polytrope](polytrope.png)\n",
    )
    .unwrap();
    let o = jeans(&["validate", "free_fall", "-o", s(&dir), "--table", s(&table)]);
    let out = String::from_utf8_lossy(&o.stdout).into_owned();
    assert!(o.status.success(), "{out}\n{}", stderr(&o));
    assert!(out.contains("3 checks, 0 failed"), "{out}");
    let md = std::fs::read_to_string(&table).unwrap();
    assert_eq!(md.matches("| free_fall |").count(), 3, "{md}");
    assert!(!md.contains("stale"), "{md}");
    assert!(md.contains("| polytrope | kept row |"), "{md}");
    assert!(
        md.contains("## polytrope\n\nMade by `jeans validate all --n 7`.\n\nkept summary\n\n![polytrope](polytrope.png)\n"),
        "{md}"
    );
    assert!(
        md.contains("## free_fall\n\nMade by `jeans validate free_fall -o "),
        "{md}"
    );
    // The figure link is relative to the table (both in `dir`).
    assert!(md.contains("](free_fall.png)"), "{md}");
    for f in ["free_fall.png", "free_fall_end.png"] {
        let png = std::fs::read(dir.join(f)).unwrap();
        assert_eq!(&png[..8], b"\x89PNG\r\n\x1a\n", "{f}");
    }
}

/// Runs `jeans validate PROBLEM [--n N]` into a scratch folder, asserts that it exits 0
/// with `checks` checks and none failed and that `figures` were written; the folder.
fn validate_passes(problem: &str, n: Option<&str>, checks: usize, figures: &[&str]) -> PathBuf {
    let dir = scratch(&format!("validate-{problem}"));
    let mut args = vec!["validate", problem, "-o", s(&dir)];
    if let Some(n) = n {
        args.extend(["--n", n]);
    }
    let o = jeans(&args);
    let out = String::from_utf8_lossy(&o.stdout).into_owned();
    assert!(o.status.success(), "{out}\n{}", stderr(&o));
    assert!(out.contains(&format!("{checks} checks, 0 failed")), "{out}");
    for f in figures {
        assert!(dir.join(f).is_file(), "{f} missing");
    }
    dir
}

/// The Evrard collapse at N = 2000 (the CI's small-N run, ~60 s on 2 cores): the 1D
/// reference's shock where the literature puts it, the binned profiles within the (N-scaled)
/// SWIFT figures, the energy to 1% up to t = 3; both figures written.
#[test]
fn evrard_small_n_passes_its_checks() {
    validate_passes(
        "evrard",
        Some("2000"),
        6,
        &[
            "evrard_profiles.png",
            "evrard_energy.png",
            "evrard_t0.8.png",
            "evrard_t3.png",
            "validation.md",
        ],
    );
}

/// The Bonnor-Ebert sphere at N = 4000 (~2 min on one core): relaxed, then in
/// equilibrium for 10 sound-crossing times, its density within the N-scaled tolerance of
/// the isothermal Lane-Emden profile, energy with `P_ext V` conserved.
#[test]
fn bonnor_ebert_sphere_stays_in_equilibrium() {
    validate_passes("bonnor_ebert", Some("4000"), 4, &["bonnor_ebert.png"]);
}

/// The n = 1 polytrope at its default N = 4000 (~90 s on 2 cores; at N = 2000 the kinetic
/// energy peaks at 8.2e-4 of |W|, too near the 1e-3 for a CI check): in equilibrium
/// for 10 sound-crossing times, the density within 5% of Lane-Emden.
#[test]
fn polytrope_stays_in_equilibrium() {
    validate_passes("polytrope", None, 2, &["polytrope.png"]);
}

/// Jeans stability at N = 8000 per sphere (and its N/8 companions; 81 s on one core):
/// half a Jeans mass rebounds, two Jeans masses collapse on the 1D reference's time, both
/// converging with N; the figure and the two renders written.
#[test]
fn jeans_stability_small_n_passes_its_checks() {
    validate_passes(
        "jeans_stability",
        Some("8000"),
        6,
        &[
            "jeans_stability.png",
            "jeans_stability_below.png",
            "jeans_stability_above.png",
        ],
    );
}

/// The rotating collapse at N = 20,000 with its individual time steps (~90 s on 2 cores,
/// against 190-245 s with one global step; at 4000 it fragments only late, at 1.47 t_ff,
/// and its smallest fragment is 5 Jeans masses): the bar forms fragments, angular momentum
/// and energy hold to 1%; the convergence in N is not checked below 1e5 (and the summary
/// says so).
#[test]
fn rotating_collapse_small_n_passes_its_checks() {
    let dir = validate_passes(
        "rotating_collapse",
        Some("20000"),
        3,
        &["rotating_collapse.png", "rotating_collapse_end.png"],
    );
    let md = std::fs::read_to_string(dir.join("validation.md")).unwrap();
    assert!(md.contains("not checked at N < 100000"), "{md}");
    assert!(
        md.contains("individual time steps in 10 levels of bins"),
        "{md}"
    );
}

/// The Shu collapse at N = 2000 and its N/4 companion (30 s of CPU): the sink's accretion
/// rate within the N-scaled band about 0.975 c_s^3/G (27% low here, the band 32%: a sink
/// at 2/3 of Shu's rate or above it by a third is out of it), converging with N and
/// constant over the window, mass conserved to rounding, the envelope ahead of the wave at
/// rest; the extrapolation to infinite N is not checked at this N (the summary says so).
#[test]
fn shu_collapse_small_n_passes_its_checks() {
    let dir = validate_passes(
        "shu_collapse",
        Some("2000"),
        5,
        &["shu_collapse.png", "shu_collapse_profiles.png"],
    );
    let md = std::fs::read_to_string(dir.join("validation.md")).unwrap();
    assert!(md.contains("is not checked at N < 20000"), "{md}");
}

/// The rotating collapse with sinks at N = 20,000 to 1.5 t_ff: a binary (or more) of sinks,
/// mass and angular momentum conserved; the sinks' masses against N are not compared below
/// 1e5 (and the summary says so).
#[test]
fn rotating_collapse_with_sinks_small_n_passes_its_checks() {
    let dir = validate_passes(
        "rotating_collapse_sinks",
        Some("20000"),
        4,
        &[
            "rotating_collapse_sinks.png",
            "rotating_collapse_sinks_binary.png",
            "rotating_collapse_sinks_end.png",
        ],
    );
    let md = std::fs::read_to_string(dir.join("validation.md")).unwrap();
    assert!(md.contains("not compared at N < 100000"), "{md}");
}

#[test]
fn unknown_problem_and_zero_particles_are_clear_errors() {
    let dir = scratch("validate-bad");
    for (args, needle) in [
        (
            vec!["validate", "evrad", "-o", s(&dir)],
            "unknown problem \"evrad\" (one of free_fall, evrard, polytrope, bonnor_ebert, jeans_stability, rotating_collapse, sink_binary, shu_collapse, rotating_collapse_sinks, or all)",
        ),
        (
            vec!["validate", "free_fall", "--n", "0", "-o", s(&dir)],
            "--n 0",
        ),
    ] {
        let o = jeans(&args);
        let err = stderr(&o);
        assert!(!o.status.success(), "{args:?}");
        assert!(!err.contains("panicked"), "{err}");
        assert!(err.contains(needle), "{args:?}: {err}");
    }
}

/// The binary of two sinks at its default (2 s): every check within its tolerance.
#[test]
fn sink_binary_passes_its_checks() {
    let dir = scratch("validate-sink-binary");
    let o = jeans(&["validate", "sink_binary", "-o", s(&dir)]);
    let out = String::from_utf8_lossy(&o.stdout).into_owned();
    assert!(o.status.success(), "{out}\n{}", stderr(&o));
    assert!(out.contains("7 checks, 0 failed"), "{out}");
    assert!(dir.join("sink_binary.png").exists());
    std::fs::remove_dir_all(&dir).ok();
}
