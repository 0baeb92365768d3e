//! Checkpoints and `jeans run --resume`: a run killed with SIGKILL or stopped with SIGTERM
//! and resumed ends with the same snapshots, bit for bit, and the same log rows as one that
//! was never interrupted; bad checkpoints and failed checkpoint writes give clear errors and
//! lose nothing.

#[allow(dead_code)]
mod common;
use common::{collapse_example, jeans, jeans_ok, run_ok, s, scratch, stderr, write_file};
use jeans_io::checkpoint::{read_checkpoint, CHECKPOINT_FILE};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

/// The collapse example (self-gravity) at 2135 particles: 26 steps to t = 0.9.
fn collapse_params() -> String {
    collapse_example()
        .replace("resolution = 32", "resolution = 16")
        .replace("name = \"collapse\"", "name = \"collapse\"\nthreads = 1")
        .replace(
            "snapshot_interval = 0.1",
            "snapshot_interval = 0.1\ncheckpoint_every_steps = 8",
        )
}

/// An adiabatic Sod tube (periodic box, evolving u).
const SOD: &str = r#"
[simulation]
threads = 1
[initial_conditions]
kind = "sod"
resolution = 16
lattice = "cubic"
[hydro]
eos = "adiabatic"
[time]
t_end = 0.15
[output]
snapshot_interval = 0.05
checkpoint_every_steps = 4
"#;

/// A few quick steps of an isothermal tube.
const SMALL: &str = r#"
[simulation]
threads = 1
[initial_conditions]
kind = "isothermal_shock"
resolution = 16
[time]
t_end = 1.0
max_steps = 8
[output]
snapshot_interval = 0.025
checkpoint_every_steps = 4
"#;

/// Runs SMALL in `dir/out`; returns that folder and its checkpoint's path.
fn small_run(dir: &Path) -> (PathBuf, PathBuf) {
    let params = write_file(dir, "small.toml", SMALL);
    let out = dir.join("out");
    run_ok(&params, &out);
    let ck_path = out.join(CHECKPOINT_FILE);
    (out, ck_path)
}

fn spawn(params: &Path, out: &Path) -> Child {
    let err = std::fs::File::create(out.with_extension("stderr")).unwrap();
    Command::new(env!("CARGO_BIN_EXE_jeans"))
        .args(["run", s(params), "--output", s(out)])
        .stdout(Stdio::null())
        .stderr(err)
        .spawn()
        .expect("the jeans binary starts")
}

/// The last step of `log.txt` (complete lines only).
fn logged_step(out: &Path) -> Option<u64> {
    let text = std::fs::read_to_string(out.join("log.txt")).ok()?;
    let complete = &text[..text.rfind('\n')? + 1];
    complete
        .lines()
        .last()?
        .split_whitespace()
        .nth(1)?
        .parse()
        .ok()
}

/// Polls the log until the run has completed step `k`; the run must still be going.
fn wait_for_step(child: &mut Child, out: &Path, k: u64) {
    let t0 = Instant::now();
    while logged_step(out).is_none_or(|s| s < k) {
        if let Some(status) = child.try_wait().unwrap() {
            panic!("the run ended ({status}) before step {k}");
        }
        assert!(
            t0.elapsed() < Duration::from_secs(600),
            "no step {k} in 10 minutes"
        );
        std::thread::sleep(Duration::from_millis(10));
    }
}

fn snapshot_names(dir: &Path) -> Vec<String> {
    let mut v: Vec<String> = std::fs::read_dir(dir)
        .unwrap()
        .filter_map(|e| e.ok())
        .map(|e| e.file_name().to_string_lossy().into_owned())
        .filter(|n| n.ends_with(".hdf5"))
        .collect();
    v.sort();
    v
}

/// log.csv without its wall-time columns.
fn csv_without_wall(dir: &Path) -> Vec<Vec<String>> {
    let text = std::fs::read_to_string(dir.join("log.csv")).unwrap();
    let mut lines = text.lines();
    let header: Vec<&str> = lines.next().unwrap().split(',').collect();
    let keep: Vec<usize> = (0..header.len())
        .filter(|&i| !header[i].starts_with("wall_"))
        .collect();
    assert!(keep.len() < header.len() && header.contains(&"wall_gravity"));
    lines
        .map(|l| {
            let f: Vec<&str> = l.split(',').collect();
            assert_eq!(f.len(), header.len(), "{l}");
            keep.iter().map(|&i| f[i].to_string()).collect()
        })
        .collect()
}

/// log.txt without the wall time at the end of each line.
fn txt_without_wall(dir: &Path) -> Vec<String> {
    let text = std::fs::read_to_string(dir.join("log.txt")).unwrap();
    text.lines()
        .map(|l| l[..l.rfind("wall").unwrap_or(l.len())].to_string())
        .collect()
}

/// One log row per step, 0..=last, in order: nothing duplicated, nothing lost.
fn assert_rows_are_steps(dir: &Path, last: u64) {
    let steps: Vec<u64> = csv_without_wall(dir)
        .iter()
        .map(|r| r[0].parse().unwrap())
        .collect();
    assert_eq!(steps, (0..=last).collect::<Vec<_>>(), "{}", dir.display());
}

/// The same snapshots byte for byte, and the same log rows apart from wall times.
fn assert_same_run(a: &Path, b: &Path) {
    let names = snapshot_names(a);
    assert!(names.len() >= 2, "{names:?}");
    assert_eq!(names, snapshot_names(b));
    for n in &names {
        let (x, y) = (
            std::fs::read(a.join(n)).unwrap(),
            std::fs::read(b.join(n)).unwrap(),
        );
        assert!(
            x == y,
            "{n} differs between {} and {}",
            a.display(),
            b.display()
        );
    }
    assert_eq!(csv_without_wall(a), csv_without_wall(b));
    assert_eq!(txt_without_wall(a), txt_without_wall(b));
}

/// SIGKILL at an arbitrary step between checkpoints, then --resume: the snapshots and logs
/// are those of the uninterrupted run (self-gravity on).
#[test]
fn killed_run_resumes_bit_identically() {
    let dir = scratch("kill");
    let params = write_file(&dir, "collapse.toml", collapse_params());
    let full = dir.join("full");
    run_ok(&params, &full);
    let last = logged_step(&full).unwrap();
    assert!(last >= 20, "only {last} steps");

    let killed = dir.join("killed");
    let mut child = spawn(&params, &killed);
    wait_for_step(&mut child, &killed, 10);
    child.kill().unwrap();
    child.wait().unwrap();
    let ck = read_checkpoint(&killed.join(CHECKPOINT_FILE)).unwrap();
    let at_kill = logged_step(&killed).unwrap();
    assert!(ck.step >= 8 && ck.step.is_multiple_of(8) && ck.step <= at_kill && at_kill < last);

    let o = jeans_ok(&["run", "--resume", s(&killed)]);
    assert!(
        stderr(&o).contains(&format!("step {}", ck.step)),
        "{}",
        stderr(&o)
    );
    assert_same_run(&full, &killed);
    assert_rows_are_steps(&killed, last);
    std::fs::remove_dir_all(&dir).ok();
}

/// SIGTERM: the run finishes its step, writes a checkpoint of it, exits with 143 (128 +
/// SIGTERM), and the resumed run ends as the uninterrupted one (adiabatic, periodic).
#[test]
fn sigterm_writes_a_checkpoint_and_resumes() {
    let dir = scratch("term");
    let params = write_file(&dir, "sod.toml", SOD);
    let full = dir.join("full");
    run_ok(&params, &full);
    let last = logged_step(&full).unwrap();
    assert!(last >= 12, "only {last} steps");

    let stopped = dir.join("stopped");
    let mut child = spawn(&params, &stopped);
    wait_for_step(&mut child, &stopped, 5);
    // The shell's builtin kill: no dependence on a kill binary being installed.
    let kill = Command::new("sh")
        .args(["-c", "kill -TERM \"$1\"", "sh", &child.id().to_string()])
        .status()
        .unwrap();
    assert!(kill.success());
    let status = child.wait().unwrap();
    let err = std::fs::read_to_string(stopped.with_extension("stderr")).unwrap();
    assert_eq!(status.code(), Some(143), "{err}");
    assert!(
        err.contains("SIGTERM received") && err.contains("--resume"),
        "{err}"
    );
    // The checkpoint holds the last step that was logged: nothing after it ran.
    let ck = read_checkpoint(&stopped.join(CHECKPOINT_FILE)).unwrap();
    assert_eq!(Some(ck.step), logged_step(&stopped));
    assert!(ck.step >= 5 && ck.step < last, "step {}", ck.step);

    jeans_ok(&["run", "--resume", s(&stopped)]);
    assert_same_run(&full, &stopped);
    std::fs::remove_dir_all(&dir).ok();
}

/// A missing, truncated or corrupt checkpoint, or a parameter file that changes the run, is
/// an error naming the file (and the key); the run does not start and nothing panics.
#[test]
fn bad_resumes_give_clear_errors() {
    let dir = scratch("bad");
    let (out, ck_path) = small_run(&dir);
    let good = std::fs::read(&ck_path).unwrap();
    let fails = |args: &[&str], needles: &[&str]| {
        let o = jeans(args);
        let e = stderr(&o);
        assert_eq!(o.status.code(), Some(1), "{args:?}: {e}");
        assert!(!e.contains("panicked"), "{e}");
        for n in needles {
            assert!(e.contains(n), "{args:?}: {e:?} lacks {n:?}");
        }
    };
    fails(
        &["run", "--resume", s(&dir)],
        &["no checkpoint", s(&dir.join(CHECKPOINT_FILE))],
    );
    std::fs::write(&ck_path, &good[..good.len() / 2]).unwrap();
    fails(&["run", "--resume", s(&out)], &[s(&ck_path), "truncated"]);
    let mut flipped = good.clone();
    flipped[good.len() / 3] ^= 0x10;
    std::fs::write(&ck_path, &flipped).unwrap();
    fails(&["run", "--resume", s(&out)], &[s(&ck_path), "corrupt"]);
    std::fs::write(&ck_path, b"not a checkpoint").unwrap();
    fails(
        &["run", "--resume", s(&out)],
        &[s(&ck_path), "not a Jeans checkpoint"],
    );
    std::fs::write(&ck_path, &good).unwrap();
    let changed = write_file(
        &dir,
        "changed.toml",
        SMALL.replace("resolution = 16", "resolution = 16\n[hydro]\nalpha = 0.5"),
    );
    fails(
        &["run", s(&changed), "--resume", s(&out)],
        &["changed.toml", "[hydro] alpha = 0.5", "1.0", "t_end"],
    );
    let o = jeans(&["run", "--resume", s(&out), "--output", s(&dir)]);
    assert_eq!(o.status.code(), Some(2), "clap's usage error");
    assert!(stderr(&o).contains("--output"), "{}", stderr(&o));
    // None of it touched the run.
    assert_eq!(std::fs::read(&ck_path).unwrap(), good);
    assert_rows_are_steps(&out, 8);
    std::fs::remove_dir_all(&dir).ok();
}

/// A checkpoint that cannot be written stops the run with an error naming it and leaves
/// the previous checkpoint as it was; resuming from that one cuts the logs back, so the
/// rows the failed run wrote after it are not duplicated.
#[test]
fn failed_checkpoint_write_keeps_the_previous_one() {
    let dir = scratch("fail");
    let (out, ck_path) = small_run(&dir);
    let before = std::fs::read(&ck_path).unwrap();
    assert_eq!(read_checkpoint(&ck_path).unwrap().step, 8);

    // Longer, and the temporary file cannot be created: a folder sits at its name.
    let longer = write_file(
        &dir,
        "longer.toml",
        SMALL.replace("max_steps = 8", "max_steps = 12"),
    );
    let blocker = out.join(format!("{CHECKPOINT_FILE}.tmp"));
    std::fs::create_dir(&blocker).unwrap();
    std::fs::write(blocker.join("x"), b"x").unwrap();
    let o = jeans(&["run", s(&longer), "--resume", s(&out)]);
    let e = stderr(&o);
    assert_eq!(o.status.code(), Some(1), "{e}");
    assert!(
        e.contains("checkpoint.jeans.tmp") && e.contains("intact") && !e.contains("panicked"),
        "{e}"
    );
    assert_eq!(std::fs::read(&ck_path).unwrap(), before);
    assert_eq!(logged_step(&out), Some(12));

    std::fs::remove_dir_all(&blocker).unwrap();
    jeans_ok(&["run", s(&longer), "--resume", s(&out)]);
    assert_eq!(read_checkpoint(&ck_path).unwrap().step, 12);
    assert_rows_are_steps(&out, 12);
    // Resuming a finished run does nothing more.
    jeans_ok(&["run", s(&longer), "--resume", s(&out)]);
    assert_rows_are_steps(&out, 12);
    std::fs::remove_dir_all(&dir).ok();
}

/// Collisionless particles (a Plummer sphere from `jeans ic`) and a run extended on resume:
/// stopped by `max_steps`, resumed with `max_steps` lifted, it ends with the particles of the
/// run that was never stopped, bit for bit.
#[test]
fn extended_collisionless_run_matches_the_uninterrupted_one() {
    use jeans_io::hdf5_snapshot::read_snapshot;
    let dir = scratch("nbody");
    jeans_ok(&[
        "ic",
        "plummer",
        "--n",
        "1000",
        "-o",
        s(&dir.join("plummer.hdf5")),
    ]);
    let text = "[simulation]\nthreads = 1\n[initial_conditions]\nkind = \"file\"\nfile = \"plummer.hdf5\"\n[gravity]\nenabled = true\nsoftening = 0.05\n[time]\nt_end = 2.0\n[output]\nsnapshot_interval = 0.5\n";
    let params = write_file(&dir, "run.toml", text);
    let short = write_file(
        &dir,
        "short.toml",
        text.replace("t_end = 2.0", "t_end = 2.0\nmax_steps = 13"),
    );
    let (full, ext) = (dir.join("full"), dir.join("ext"));
    run_ok(&params, &full);
    run_ok(&short, &ext);
    assert_eq!(
        read_checkpoint(&ext.join(CHECKPOINT_FILE)).unwrap().step,
        13
    );
    jeans_ok(&["run", s(&params), "--resume", s(&ext)]);
    let last = |d: &Path| read_snapshot(&d.join(snapshot_names(d).last().unwrap())).unwrap();
    let (a, b) = (last(&full), last(&ext));
    assert_eq!(a.header.time, 2.0);
    assert_eq!(b.header.time, a.header.time);
    assert!(a.groups.iter().any(|g| g.part_type == 1));
    assert!(a.groups == b.groups, "the particles differ at the end");
    assert_eq!(csv_without_wall(&full), csv_without_wall(&ext));
    std::fs::remove_dir_all(&dir).ok();
}

/// The BB79 cloud, cold (c_s = 0.1), with sinks: it collapses to a binary of two sinks by
/// t = 1.25 (80 steps at 2135 particles). Stopped by max_steps before the sinks form and
/// after, and resumed to the end: the last snapshot (sinks in PartType3), log.csv and
/// sinks.csv are those of the uninterrupted run, bit for bit (the stopped run writes one
/// snapshot more, where it stopped).
#[test]
fn run_with_sinks_resumes_bit_identically() {
    resumes_with_sinks("sinks", "");
}

/// The same with individual time steps (`bins = 4`): stopped and resumed at cycle ends,
/// with sinks forming and accreting at the ticks within the cycles.
#[test]
fn run_with_sinks_and_bins_resumes_bit_identically() {
    resumes_with_sinks("sinks-bins", "bins = 4\n");
}

fn resumes_with_sinks(name: &str, time_extra: &str) {
    let dir = scratch(name);
    let text = format!("[simulation]\nthreads = 2\n[initial_conditions]\nkind = \"collapse\"\nresolution = 16\n[hydro]\neos = \"isothermal\"\nsound_speed = 0.1\n[gravity]\nenabled = true\nadaptive_softening = true\n[sinks]\nenabled = true\nrho_create = 100.0\nr_acc = 0.05\nsoftening = 0.01\nsink_sink_softening = 0.01\n[time]\n{time_extra}t_end = 1.25\n[output]\nsnapshot_interval = 0.25\n");
    let text = text.as_str();
    let params = write_file(&dir, "run.toml", text);
    let full = dir.join("full");
    run_ok(&params, &full);
    let ck = read_checkpoint(&full.join(CHECKPOINT_FILE)).unwrap();
    assert!(ck.sinks.len() >= 2, "{} sinks at the end", ck.sinks.len());
    let sinks_csv = |d: &Path| std::fs::read_to_string(d.join("sinks.csv")).unwrap();
    if !time_extra.is_empty() {
        // Individual time steps: rows between log.csv's, at ticks inside the cycles.
        let first = |t: &str| -> Vec<String> {
            t.lines()
                .skip(1)
                .map(|l| l.split(',').next().unwrap().to_owned())
                .collect()
        };
        let logged = first(&std::fs::read_to_string(full.join("log.csv")).unwrap());
        let between = first(&sinks_csv(&full))
            .into_iter()
            .filter(|t| !logged.iter().any(|l| l == t))
            .count();
        assert!(between > 0, "no sinks.csv row between log.csv's rows");
    }
    for stop in [40, ck.step - 3] {
        let short = write_file(
            &dir,
            "short.toml",
            text.replace("t_end = 1.25", &format!("t_end = 1.25\nmax_steps = {stop}")),
        );
        let ext = dir.join(format!("ext{stop}"));
        run_ok(&short, &ext);
        jeans_ok(&["run", s(&params), "--resume", s(&ext)]);
        let last = |d: &Path| {
            jeans_io::hdf5_snapshot::read_snapshot(&d.join(snapshot_names(d).last().unwrap()))
                .unwrap()
        };
        let (a, b) = (last(&full), last(&ext));
        assert_eq!(b.header.time, a.header.time);
        assert!(
            a.groups.iter().any(|g| g.part_type == 3),
            "no sinks written"
        );
        assert!(
            a.groups == b.groups,
            "the particles differ at the end, stopped at {stop}"
        );
        assert_eq!(csv_without_wall(&full), csv_without_wall(&ext));
        assert_eq!(
            sinks_csv(&full),
            sinks_csv(&ext),
            "sinks.csv, stopped at {stop}"
        );
    }
    std::fs::remove_dir_all(&dir).ok();
}

/// The Sod tube with the time-dependent viscosity switch (each particle's alpha is state),
/// with one global step and with individual time steps: stopped by max_steps and resumed,
/// the last snapshot (with its ViscosityParameters) and log.csv are those of the run that
/// was never stopped, bit for bit.
#[test]
fn run_with_the_viscosity_switch_resumes_bit_identically() {
    let dir = scratch("visc_switch");
    for bins in [0, 3] {
        let text = SOD
            .replace(
                "eos = \"adiabatic\"",
                "eos = \"adiabatic\"\nviscosity_switch = \"cullen_dehnen\"",
            )
            .replace("t_end = 0.15", &format!("t_end = 0.15\nbins = {bins}"));
        let params = write_file(&dir, &format!("run{bins}.toml"), &text);
        let short = write_file(
            &dir,
            &format!("short{bins}.toml"),
            text.replace("t_end = 0.15", "t_end = 0.15\nmax_steps = 7"),
        );
        let (full, ext) = (
            dir.join(format!("full{bins}")),
            dir.join(format!("ext{bins}")),
        );
        run_ok(&params, &full);
        run_ok(&short, &ext);
        jeans_ok(&["run", s(&params), "--resume", s(&ext)]);
        let last = |d: &Path| {
            jeans_io::hdf5_snapshot::read_snapshot(&d.join(snapshot_names(d).last().unwrap()))
                .unwrap()
        };
        let (a, b) = (last(&full), last(&ext));
        assert_eq!(b.header.time, a.header.time);
        let gas = a.groups.iter().find(|g| g.part_type == 0).unwrap();
        assert!(
            gas.datasets.iter().any(|d| d.name == "ViscosityParameters"),
            "bins {bins}: no ViscosityParameters written"
        );
        assert!(a.groups == b.groups, "bins {bins}: the particles differ");
        assert_eq!(csv_without_wall(&full), csv_without_wall(&ext));
    }
    std::fs::remove_dir_all(&dir).ok();
}
