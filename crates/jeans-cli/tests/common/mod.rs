//! Helpers shared by the integration tests of the `jeans` program: running the built
//! binary, scratch folders and parameter files.

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

/// Runs the built `jeans` binary with `args` and waits for it.
pub fn jeans(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_jeans"))
        .args(args)
        .output()
        .expect("the jeans binary runs")
}

/// Runs `jeans` with `args`, which must succeed.
pub fn jeans_ok(args: &[&str]) -> Output {
    let o = jeans(args);
    assert!(o.status.success(), "{}", stderr(&o));
    o
}

/// `jeans run PARAMS --output OUT`.
pub fn run(params: &Path, out: &Path) -> Output {
    jeans(&["run", s(params), "--output", s(out)])
}

/// `jeans run PARAMS --output OUT`, which must succeed.
pub fn run_ok(params: &Path, out: &Path) -> Output {
    let o = run(params, out);
    assert!(o.status.success(), "{}", stderr(&o));
    o
}

/// An empty scratch folder, one per test file and `name`, under cargo's scratch folder for
/// tests (target/tmp): a rerun empties and reuses it, so that runs leave at most one folder
/// per test behind (most tests remove theirs), and none outside the target folder.
pub fn scratch(name: &str) -> PathBuf {
    let d = Path::new(env!("CARGO_TARGET_TMPDIR"))
        .join(format!("jeans-{}-{name}", env!("CARGO_CRATE_NAME")));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).unwrap();
    d
}

/// Writes `contents` (a parameter file, say) to `dir/name` and returns that path.
pub fn write_file(dir: &Path, name: &str, contents: impl AsRef<[u8]>) -> PathBuf {
    let path = dir.join(name);
    std::fs::write(&path, contents).unwrap();
    path
}

/// The text of examples/collapse/params.toml.
pub fn collapse_example() -> String {
    std::fs::read_to_string(concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/../../examples/collapse/params.toml"
    ))
    .unwrap()
}

/// The collapse example at the smallest resolution, stopped after 3 steps.
pub fn collapse_three_steps() -> String {
    collapse_example()
        .replace("resolution = 32", "resolution = 16")
        .replace("t_end = 0.9", "t_end = 0.9\nmax_steps = 3")
}

pub fn stderr(o: &Output) -> String {
    String::from_utf8_lossy(&o.stderr).into_owned()
}

pub fn s(p: &Path) -> &str {
    p.to_str().unwrap()
}
