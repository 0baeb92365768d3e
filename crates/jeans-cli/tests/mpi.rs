//! `mpirun -np R jeans run`: the rotating collapse and the Evrard collapse write the
//! snapshots of one process on 2 and 3 ranks, byte for byte (so momentum is conserved to
//! round-off as on one); a 2-rank run killed between checkpoints continues on 3 ranks to
//! the same snapshots; a set-up with fewer particles than ranks is refused in one line; the
//! distributed form's SPH passes (`jeans bench halo`) give the bits of one process; runs in
//! the distributed form (`jeans run --distributed`) write one process's snapshots, and one
//! killed on 2 ranks continues on 3.
//!
//! Built with `--features mpi` only (`cargo test --release -p jeans-cli --features mpi
//! --test mpi`; `.ci/run` does). mpirun runs in a network namespace of its own with only
//! the loopback device (`unshare -n`, which needs root or user namespaces), and OpenMPI
//! is told to use shared memory and `lo`: it would otherwise listen on every interface.
#![cfg(feature = "mpi")]

#[allow(dead_code)]
mod common;

use common::{jeans_ok, s, scratch, stderr, write_file};
use std::path::Path;
use std::process::{Command, Output, Stdio};
use std::time::{Duration, Instant};

/// `mpirun -np NP jeans ARGS` with one thread per rank, run from `dir`.
fn mpirun_command(np: usize, dir: &Path, args: &[&str]) -> Command {
    let mut c = Command::new("unshare");
    c.current_dir(dir).args([
        "-n",
        "bash",
        "-c",
        r#"ip link set lo up && exec mpirun --allow-run-as-root --oversubscribe --mca btl self,vader --mca btl_tcp_if_include lo --mca oob_tcp_if_include lo -np "$@""#,
        "bash",
        &np.to_string(),
        env!("CARGO_BIN_EXE_jeans"),
    ]);
    c.args(args);
    c
}

fn mpirun(np: usize, dir: &Path, args: &[&str]) -> Output {
    mpirun_command(np, dir, args)
        .output()
        .expect("unshare and mpirun run")
}

fn snapshots(dir: &Path) -> Vec<(String, Vec<u8>)> {
    let mut v: Vec<(String, Vec<u8>)> = std::fs::read_dir(dir)
        .unwrap()
        .filter_map(|e| e.ok())
        .map(|e| e.file_name().to_string_lossy().into_owned())
        .filter(|n| n.ends_with(".hdf5"))
        .map(|n| (n.clone(), std::fs::read(dir.join(&n)).unwrap()))
        .collect();
    v.sort();
    v
}

/// log.csv without its wall-time columns.
fn log_rows(dir: &Path) -> Vec<Vec<String>> {
    let text = std::fs::read_to_string(dir.join("log.csv")).unwrap();
    let mut lines = text.lines();
    let header: Vec<&str> = lines.next().unwrap().split(',').collect();
    lines
        .map(|l| {
            l.split(',')
                .zip(&header)
                .filter(|(_, h)| !h.starts_with("wall_"))
                .map(|(v, _)| v.to_string())
                .collect()
        })
        .collect()
}

/// The same snapshots byte for byte, and the same log rows apart from wall times.
fn assert_same_run(one: &Path, many: &Path) {
    let (a, b) = (snapshots(one), snapshots(many));
    assert!(a.len() >= 2, "{} snapshots in {}", a.len(), one.display());
    assert_eq!(
        a.iter().map(|x| &x.0).collect::<Vec<_>>(),
        b.iter().map(|x| &x.0).collect::<Vec<_>>()
    );
    for ((name, x), (_, y)) in a.iter().zip(&b) {
        assert!(
            x == y,
            "{name} differs between {} and {}",
            one.display(),
            many.display()
        );
    }
    assert_eq!(log_rows(one), log_rows(many));
}

/// One process, then 2 and 3 ranks, of the parameter file `params` in `dir`.
fn same_on_ranks(dir: &Path, params: &str) {
    same_on_ranks_with(dir, params, &[]);
}

/// [`same_on_ranks`] with `form` added to the ranks' `jeans run` (`--distributed`).
fn same_on_ranks_with(dir: &Path, params: &str, form: &[&str]) {
    let file = write_file(dir, "params.toml", params);
    jeans_ok(&[
        "run",
        s(&file),
        "--output",
        s(&dir.join("one")),
        "--threads",
        "1",
    ]);
    for np in [2, 3] {
        let out = format!("ranks{np}");
        let mut args = vec!["run", "params.toml", "--output", &out, "--threads", "1"];
        args.extend_from_slice(form);
        let o = mpirun(np, dir, &args);
        assert!(o.status.success(), "{np} ranks: {}", stderr(&o));
        // Rank 0 alone prints.
        assert_eq!(
            stderr(&o).matches("jeans: done").count(),
            1,
            "{}",
            stderr(&o)
        );
        if !form.is_empty() {
            assert!(
                stderr(&o).contains("the distributed form"),
                "{}",
                stderr(&o)
            );
        }
        assert_same_run(&dir.join("one"), &dir.join(&out));
    }
    // The total momentum (px, py, pz) keeps its initial value to round-off.
    let rows = log_rows(&dir.join("one"));
    for row in &rows {
        for k in 8..11 {
            let (p, p0): (f64, f64) = (row[k].parse().unwrap(), rows[0][k].parse().unwrap());
            assert!(
                (p - p0).abs() < 1e-13,
                "momentum {p} at step {}, {p0} at 0",
                row[0]
            );
        }
    }
}

/// The barotropic BB79 cloud with individual time steps (bins) and adaptive softening.
fn rotating_collapse(resolution: usize, t_end: f64) -> String {
    std::fs::read_to_string(concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/../../examples/rotating_collapse/params.toml"
    ))
    .unwrap()
    .replace("resolution = 32", &format!("resolution = {resolution}"))
    .replace("t_end = 1.45", &format!("t_end = {t_end}"))
    .replace("snapshot_interval = 0.05", "snapshot_interval = 0.1")
}

#[test]
fn the_rotating_collapse_on_2_and_3_ranks_writes_the_snapshots_of_one() {
    let dir = scratch("rotating");
    same_on_ranks(&dir, &rotating_collapse(14, 0.3));
    std::fs::remove_dir_all(&dir).ok();
}

/// Evrard's sphere of 2000 particles written as an IC file in `dir`, and the parameters of
/// its collapse to `t_end` (adiabatic, fixed softening, one global step).
fn evrard_set_up(dir: &Path, t_end: f64) -> String {
    use jeans_io::snapshot::{gas_snapshot, SnapshotMeta, CODE_UNITS};
    let gas = jeans::ics::sphere::evrard_sphere(2000, 0.05, 1);
    let meta = SnapshotMeta {
        time: 0.0,
        boundary: jeans::boundary::Boundary::Open,
        kernel: jeans::kernel::KernelKind::WendlandC2,
        gamma: 5.0 / 3.0,
        run_name: "evrard",
        units: CODE_UNITS,
        parameters: Vec::new(),
    };
    jeans_io::hdf5_snapshot::write_snapshot(&dir.join("evrard.hdf5"), &gas_snapshot(&gas, &meta))
        .unwrap();
    r#"
[initial_conditions]
kind = "file"
file = "evrard.hdf5"
[hydro]
eos = "adiabatic"
gamma = 1.6666666666666667
[gravity]
enabled = true
softening = 0.02
[time]
t_end = T_END
[output]
snapshot_interval = 0.1
"#
    .replace("T_END", &t_end.to_string())
}

#[test]
fn the_evrard_collapse_on_2_and_3_ranks_writes_the_snapshots_of_one() {
    let dir = scratch("evrard");
    same_on_ranks(&dir, &evrard_set_up(&dir, 0.3));
    std::fs::remove_dir_all(&dir).ok();
}

/// The distributed form (`--distributed`: each rank holds its domain, the tree built in
/// parts, the particles migrating): the Evrard collapse (one global step) and the rotating
/// collapse (individual steps, adaptive softening, the viscosity switch) write one
/// process's snapshots and logs on 2 and 3 ranks.
#[test]
fn the_distributed_form_on_2_and_3_ranks_writes_the_snapshots_of_one() {
    let dir = scratch("distributed-evrard");
    same_on_ranks_with(&dir, &evrard_set_up(&dir, 0.3), &["--distributed"]);
    std::fs::remove_dir_all(&dir).ok();
    let dir = scratch("distributed-rotating");
    same_on_ranks_with(&dir, &rotating_collapse(12, 0.2), &["--distributed"]);
    std::fs::remove_dir_all(&dir).ok();
}

/// The last step in log.csv.
fn logged_step(dir: &Path) -> Option<u64> {
    let text = std::fs::read_to_string(dir.join("log.csv")).ok()?;
    text.lines().last()?.split(',').next()?.parse().ok()
}

/// SIGKILL to every process of a 2-rank run between checkpoints, then `--resume` on 3
/// ranks: the snapshots and logs of the uninterrupted run on one process.
#[test]
fn a_killed_2_rank_run_continues_on_3_ranks() {
    let dir = scratch("kill");
    let params = rotating_collapse(14, 1.2);
    killed_and_resumed(&dir, &params, &[]);
    std::fs::remove_dir_all(&dir).ok();
}

/// The same in the distributed form: the checkpoint holds the particles gathered on rank
/// 0, and the 3 ranks resume from it.
#[test]
fn a_killed_2_rank_distributed_run_continues_on_3_ranks() {
    let dir = scratch("kill-distributed");
    let params = rotating_collapse(12, 1.2);
    killed_and_resumed(&dir, &params, &["--distributed"]);
    std::fs::remove_dir_all(&dir).ok();
}

/// The run of `params` in `dir` on one process, on 2 ranks (with `form`) killed after step
/// 17 with checkpoints every 8 steps, and resumed on 3: the same snapshots and logs.
fn killed_and_resumed(dir: &Path, params: &str, form: &[&str]) {
    use std::os::unix::process::CommandExt;
    let params = params.replace("[output]", "[output]\ncheckpoint_every_steps = 8");
    let file = write_file(dir, "params.toml", &params);
    let full = dir.join("full");
    jeans_ok(&["run", s(&file), "--output", s(&full), "--threads", "1"]);
    let last = logged_step(&full).unwrap();
    assert!(last >= 24, "only {last} steps");

    let mut args = vec!["run", "params.toml", "--output", "killed", "--threads", "1"];
    args.extend_from_slice(form);
    let mut child = mpirun_command(2, dir, &args)
        .process_group(0)
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .spawn()
        .unwrap();
    let t0 = Instant::now();
    while logged_step(&dir.join("killed")).is_none_or(|s| s < 17) {
        assert!(
            t0.elapsed() < Duration::from_secs(300),
            "the 2-rank run did not reach step 17"
        );
        if child.try_wait().unwrap().is_some() {
            panic!("the 2-rank run ended before it was killed");
        }
        std::thread::sleep(Duration::from_millis(10));
    }
    // The whole process group: unshare, mpirun and the ranks.
    let pgid = child.id().to_string();
    Command::new("kill")
        .args(["-KILL", "--", &format!("-{pgid}")])
        .status()
        .unwrap();
    child.wait().unwrap();
    let at_kill = logged_step(&dir.join("killed")).unwrap();
    assert!(at_kill < last, "killed at step {at_kill} of {last}");

    let mut args = vec!["run", "--resume", "killed", "--threads", "1"];
    args.extend_from_slice(form);
    let o = mpirun(3, dir, &args);
    assert!(o.status.success(), "{}", stderr(&o));
    assert!(stderr(&o).contains("resuming"), "{}", stderr(&o));
    assert_same_run(&full, &dir.join("killed"));
}

#[test]
fn fewer_particles_than_ranks_is_refused_in_one_line() {
    use jeans_io::snapshot::{gas_snapshot, SnapshotMeta, CODE_UNITS};
    let dir = scratch("few");
    let mut gas = jeans::Particles::from_state(
        vec![[0.0; 3], [0.5, 0.0, 0.0]],
        vec![[0.0; 3]; 2],
        vec![0.5; 2],
    );
    gas.u = vec![1.0; 2];
    gas.h = vec![0.5; 2];
    let meta = SnapshotMeta {
        time: 0.0,
        boundary: jeans::boundary::Boundary::Open,
        kernel: jeans::kernel::KernelKind::WendlandC2,
        gamma: 5.0 / 3.0,
        run_name: "two",
        units: CODE_UNITS,
        parameters: Vec::new(),
    };
    jeans_io::hdf5_snapshot::write_snapshot(&dir.join("two.hdf5"), &gas_snapshot(&gas, &meta))
        .unwrap();
    write_file(
        &dir,
        "params.toml",
        "[initial_conditions]\nkind = \"file\"\nfile = \"two.hdf5\"\n",
    );
    let o = mpirun(3, &dir, &["run", "params.toml", "--threads", "1"]);
    assert!(!o.status.success());
    let err = stderr(&o);
    assert!(
        err.contains("jeans: error: 2 particles cannot be shared among 3 ranks"),
        "{err}"
    );
    std::fs::remove_dir_all(&dir).ok();
}

/// A checkpoint of another format version, and a command that runs as one process, are
/// refused under mpirun with one line from rank 0 (and no rank left waiting).
#[test]
fn bad_set_ups_under_mpirun_are_refused_in_one_line() {
    let dir = scratch("bad");
    write_file(&dir, "params.toml", rotating_collapse(10, 0.05));
    let o = mpirun(
        2,
        &dir,
        &["run", "params.toml", "--output", "out", "--threads", "1"],
    );
    assert!(o.status.success(), "{}", stderr(&o));
    let ck = dir.join("out").join("checkpoint.jeans");
    let mut bytes = std::fs::read(&ck).unwrap();
    bytes[8..12].copy_from_slice(&999u32.to_le_bytes());
    std::fs::write(&ck, bytes).unwrap();
    let o = mpirun(2, &dir, &["run", "--resume", "out", "--threads", "1"]);
    assert!(!o.status.success());
    let err = stderr(&o);
    assert_eq!(err.matches("jeans: error:").count(), 1, "{err}");
    assert!(err.contains("format version 999"), "{err}");

    let o = mpirun(2, &dir, &["info", "out/snapshot_0000.hdf5"]);
    assert!(!o.status.success());
    let err = stderr(&o);
    assert_eq!(err.matches("jeans: error:").count(), 1, "{err}");
    assert!(err.contains("this command runs as one process"), "{err}");
    std::fs::remove_dir_all(&dir).ok();
}

/// The distributed form's SPH passes (`jeans bench halo`) and gravity (`jeans bench
/// gravity --distributed`, the locally essential tree) on 2 and 3 real ranks, through MPI's
/// all-to-all: each rank holds only its particles and a halo, and every particle's
/// density, forces and gravity are the bits of one process.
#[test]
fn the_distributed_passes_on_2_and_3_ranks_give_the_bits_of_one_process() {
    let dir = scratch("halo");
    let gravity = [
        "bench",
        "gravity",
        "--distributed",
        "--n",
        "6000",
        "--threads",
        "1",
    ];
    for np in [2, 3] {
        for args in [&["bench", "halo", "--n", "8000"][..], &gravity] {
            let o = mpirun(np, &dir, args);
            let out = String::from_utf8_lossy(&o.stdout).to_string();
            assert!(o.status.success(), "{np} ranks: {}{}", out, stderr(&o));
            assert!(out.contains(&format!("{np} ranks x 1 threads")), "{out}");
            assert!(out.contains("the same bits as one process: yes"), "{out}");
        }
    }
    std::fs::remove_dir_all(&dir).ok();
}
