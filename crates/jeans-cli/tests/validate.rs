//! `jeans validate` end to end: a problem runs and passes its checks, the table and figures
//! are written, and bad arguments give one clear error. The other problems' physics at small
//! N is tested through the library (crates/jeans/tests/validation.rs).

#[allow(dead_code)]
mod common;
use common::{jeans, s, scratch, stderr};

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
