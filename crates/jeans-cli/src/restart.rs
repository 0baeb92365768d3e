//! `jeans run --resume`: loading a checkpoint, checking a new parameter file against it, the
//! checkpoint schedule and the SIGINT/SIGTERM handling (docs/restarts.md).

use jeans_io::checkpoint::{read_checkpoint, Checkpoint, CHECKPOINT_FILE};
use jeans_io::params::RunParams;
use std::path::Path;
use std::sync::atomic::{AtomicBool, AtomicUsize, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant};

/// Parameters a resumed run may take from a new parameter file: none changes the physics
/// of a step. Anything else must match the checkpoint.
pub const MAY_CHANGE: &[&str] = &[
    "simulation:threads",
    "time:t_end",
    "time:max_steps",
    "output:directory",
    "output:checkpoint_every_steps",
    "output:checkpoint_every_minutes",
];

/// The checkpoint in `dir` and the parameters to continue with: the checkpoint's own, or
/// those of `params_path` where they differ only in [`MAY_CHANGE`].
pub fn load(
    dir: &Path,
    params_path: Option<&Path>,
) -> Result<(RunParams, Checkpoint<'static>), String> {
    let path = dir.join(CHECKPOINT_FILE);
    if !path.exists() {
        return Err(format!(
            "no checkpoint to resume from: {} does not exist (a run writes one every [output] checkpoint_every_minutes or checkpoint_every_steps, at its end and on SIGINT/SIGTERM)",
            path.display()
        ));
    }
    let ck = read_checkpoint(&path).map_err(|e| format!("{e}; cannot resume from it"))?;
    let stored = RunParams::from_toml_str(
        &ck.parameters,
        &format!("{} (its stored parameters)", path.display()),
    )
    .map_err(|e| e.to_string())?;
    if ck.code_version != env!("CARGO_PKG_VERSION") {
        eprintln!(
            "jeans: warning: {} was written by jeans {}, this is {}: the continuation may differ in the last bits from an uninterrupted run",
            path.display(),
            ck.code_version,
            env!("CARGO_PKG_VERSION")
        );
    }
    let Some(new_path) = params_path else {
        return Ok((stored, ck));
    };
    let new = RunParams::from_file(new_path).map_err(|e| e.to_string())?;
    let old = stored.flatten();
    let changed: Vec<String> = new
        .flatten()
        .into_iter()
        .zip(&old)
        .filter(|((k, v), (_, o))| v != o && !MAY_CHANGE.contains(&k.as_str()))
        .map(|((k, v), (_, o))| {
            let (section, key) = k.split_once(':').unwrap_or(("", &k));
            format!("[{section}] {key} = {v} (the checkpoint's is {o})")
        })
        .collect();
    if !changed.is_empty() {
        let allowed: Vec<String> = MAY_CHANGE
            .iter()
            .map(|k| {
                let (s, k) = k.split_once(':').unwrap_or(("", k));
                format!("[{s}] {k}")
            })
            .collect();
        return Err(format!(
            "{}: {} differs from the run in {}; a resumed run keeps the parameters of the run it continues (only {} may change)",
            new_path.display(),
            changed.join(", "),
            path.display(),
            allowed.join(", ")
        ));
    }
    let mut params = stored;
    params.simulation.threads = new.simulation.threads;
    params.time.t_end = new.time.t_end;
    params.time.max_steps = new.time.max_steps;
    params.output.checkpoint_every_steps = new.output.checkpoint_every_steps;
    params.output.checkpoint_every_minutes = new.output.checkpoint_every_minutes;
    Ok((params, ck))
}

/// When the next checkpoint is due: every `steps` steps (counted from step 0, so a resumed
/// run keeps the same schedule) and every `minutes` of wall time.
pub struct Schedule {
    steps: u64,
    every: Option<Duration>,
    last: Instant,
}

impl Schedule {
    pub fn new(params: &RunParams) -> Schedule {
        let m = params.output.checkpoint_every_minutes;
        Schedule {
            steps: params.output.checkpoint_every_steps,
            // Too long to represent: never.
            every: (m > 0.0)
                .then(|| Duration::try_from_secs_f64(m * 60.0).ok())
                .flatten(),
            last: Instant::now(),
        }
    }

    pub fn due(&self, step: u64) -> bool {
        (self.steps > 0 && step.is_multiple_of(self.steps))
            || self.every.is_some_and(|e| self.last.elapsed() >= e)
    }

    pub fn written(&mut self) {
        self.last = Instant::now();
    }
}

/// SIGINT and SIGTERM ask the run to stop after the current step with a checkpoint; a
/// second one stops it at once (exit status 128 + signal number).
pub struct Signals {
    got: Arc<AtomicUsize>,
}

impl Signals {
    pub fn install() -> Result<Signals, String> {
        use signal_hook::consts::{SIGINT, SIGTERM};
        let got = Arc::new(AtomicUsize::new(0));
        let seen = Arc::new(AtomicBool::new(false));
        for sig in [SIGINT, SIGTERM] {
            // Handlers run in registration order: the shutdown sees the flag of a first
            // signal only when the second arrives.
            signal_hook::flag::register_conditional_shutdown(sig, 128 + sig, Arc::clone(&seen))
                .and_then(|_| signal_hook::flag::register(sig, Arc::clone(&seen)))
                .and_then(|_| {
                    signal_hook::flag::register_usize(sig, Arc::clone(&got), sig as usize)
                })
                .map_err(|e| format!("cannot install the handler of signal {sig}: {e}"))?;
        }
        Ok(Signals { got })
    }

    /// The signal received, if any.
    pub fn received(&self) -> Option<i32> {
        match self.got.load(Ordering::SeqCst) {
            0 => None,
            s => i32::try_from(s).ok(),
        }
    }
}

pub fn signal_name(sig: i32) -> String {
    match sig {
        signal_hook::consts::SIGINT => "SIGINT".into(),
        signal_hook::consts::SIGTERM => "SIGTERM".into(),
        s => format!("signal {s}"),
    }
}
