//! `jeans run`: parameters -> initial conditions -> evolution -> snapshots and logs.

use crate::ranks::{note, World};
use crate::restart::Signals;
use crate::sinklog::{SinkCsv, SINKS_CSV};
use indicatif::{HumanDuration, ProgressBar, ProgressStyle};
use jeans::diagnostics::Budget;
use jeans::exact::l1_error;
use jeans::hydro::EquationOfState;
use jeans::problems::Reference;
use jeans::sim::Simulation;
use jeans::units::Dim;
use jeans_io::checkpoint::{write_checkpoint, Checkpoint, CHECKPOINT_FILE};
use jeans_io::params::RunParams;
use jeans_io::setup::{
    check_initial_state, checkpoint_of, initial_conditions, reached, reference_of,
    resume_simulation, sph_config, start_simulation, start_simulation_on,
    write_simulation_snapshot, OutputState,
};
use std::fs::File;
use std::io::{BufWriter, IsTerminal, Seek, SeekFrom, Write};
use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

/// How a run ended without an error.
pub enum RunEnd {
    /// Reached `t_end` or `max_steps`.
    Finished,
    /// Stopped by this signal after writing a checkpoint.
    Interrupted(i32),
}

/// Where a run starts.
enum Start {
    /// From the initial conditions of the parameters.
    Fresh,
    /// From the checkpoint in the output folder.
    Resume(Box<Checkpoint<'static>>),
}

pub fn run(
    params_path: Option<&Path>,
    output: Option<PathBuf>,
    threads: Option<usize>,
    resume: Option<&Path>,
    world: &World,
    distributed: bool,
) -> Result<RunEnd, String> {
    let (params, source, out_dir, start) = match resume {
        None => {
            let params = match params_path {
                Some(p) => RunParams::from_file(p).map_err(|e| e.to_string())?,
                None => RunParams::builtin_default(),
            };
            let source = params_path
                .map(|p| p.display().to_string())
                .unwrap_or_else(|| "the built-in default".into());
            let out_dir = output.unwrap_or_else(|| PathBuf::from(&params.output.directory));
            (params, source, out_dir, Start::Fresh)
        }
        Some(dir) => {
            let (params, ck) = crate::restart::load(dir, params_path)?;
            let source = dir.join(CHECKPOINT_FILE).display().to_string();
            (
                params,
                source,
                dir.to_path_buf(),
                Start::Resume(Box::new(ck)),
            )
        }
    };
    let threads = threads.unwrap_or(params.simulation.threads);
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(threads)
        .build()
        .map_err(|e| format!("cannot start {threads} threads: {e}"))?;
    let base = params_path
        .and_then(|p| p.parent())
        .map(Path::to_path_buf)
        .unwrap_or_default();
    let signals = crate::restart::Signals::install()?;
    let world = (world, distributed);
    pool.install(|| drive(&params, &source, &out_dir, &base, start, &signals, world))
}

/// " (0.3 Myr)" after a code time in the log, with `[units]`; "" without.
/// A time as the run's user reads it: `0.0930 Myr` with `[units]`, else `0.09300`.
fn time_text(params: &RunParams, t: f64) -> String {
    match params.physical_units() {
        Some(u) => {
            let (v, name) = u.show_time(t);
            format!("{v:.4} {name}")
        }
        None => format!("{t:.5}"),
    }
}

/// Four decimals where that shows the value, else four significant digits.
fn four_digits(v: f64) -> String {
    if v == 0.0 || (0.01..1e4).contains(&v.abs()) {
        format!("{v:.4}")
    } else {
        format!("{v:.3e}")
    }
}

/// The equation of state in words, in the run's units.
fn eos_text(params: &RunParams, eos: &EquationOfState) -> String {
    let h = &params.hydro;
    let speed = |c: f64| match params.physical_units() {
        Some(u) => format!("{} km/s", four_digits(u.to_cgs(c, Dim::VELOCITY) / 1e5)),
        None => format!("{c}"),
    };
    let density = |rho: f64| match params.physical_units() {
        Some(u) => format!("{:.3e} g/cm^3", u.to_cgs(rho, Dim::DENSITY)),
        None => format!("{rho:e}"),
    };
    match eos {
        EquationOfState::Isothermal { .. } => {
            format!("isothermal, c_s = {}", speed(h.sound_speed))
        }
        EquationOfState::Adiabatic { gamma } => format!("adiabatic, gamma = {gamma}"),
        EquationOfState::Barotropic {
            sound_speed,
            rho_crit,
        } => format!(
            "barotropic, c_s = {} below rho_crit = {}",
            speed(*sound_speed),
            density(*rho_crit)
        ),
    }
}

/// A fresh run up to its first step: initial conditions, forces, snapshot 0, log row 0.
fn start_fresh(
    params: &RunParams,
    source: &str,
    out_dir: &Path,
    base: &Path,
    (world, distributed): (&World, bool),
) -> Result<(Simulation, Snapshots, Option<Log>, f64, Reference), String> {
    let config = sph_config(params)?;
    let state = initial_conditions(params, &config, base).map_err(|e| format!("{source}: {e}"))?;
    let reference = state.reference;
    for line in &state.notes {
        note!("jeans: initial conditions: {line}");
    }
    let n = state.gas.len();
    let eos = config.eos;
    let kernel = config.kernel;
    // Before the output folder is made, so that a refused set-up leaves none.
    check_initial_state(params, &state)?;
    check_ranks(n, world)?;
    world.on_root(|| {
        std::fs::create_dir_all(out_dir)
            .map_err(|e| format!("cannot create output folder {}: {e}", out_dir.display()))?;
        write_used_parameters(params, out_dir)
    })?;
    note!(
        "jeans: {} from {source}: {n} particles, kernel {}, {}, t_end = {}, output in {}",
        params.initial_conditions.kind,
        kernel.name(),
        eos_text(params, &eos),
        time_text(params, params.time.t_end),
        out_dir.display()
    );
    if let Some(u) = params.physical_units() {
        note!(
            "jeans: units: mass {} ({:e} g), length {} ({:e} cm), time {:e} s, G = {:e} in code units",
            u.mass_name, u.mass_cgs, u.length_name, u.length_cgs, u.time_cgs, u.g_code
        );
    }
    // The distributed form computes the first forces in parts already.
    let mut sim = match distributed {
        true => start_simulation_on(params, config, state, Some(world.parts()))?,
        false => world.share(start_simulation(params, config, state)?, false)?,
    };
    let mut snapshots = Snapshots::new(params, out_dir);
    snapshots.write(&mut sim, params, world)?;
    let mut log = None;
    let budget = sim.budget();
    world.on_root(|| {
        let mut l = Log::create(out_dir)?;
        l.write(&sim, &budget, 0.0, 0.0)?;
        log = Some(l);
        Ok(())
    })?;
    let next_output = params.output.snapshot_interval.min(params.time.t_end);
    Ok((sim, snapshots, log, next_output, reference))
}

/// A resumed run: the checkpoint's state, its snapshot counter, its logs cut back to it.
fn start_resumed(
    params: &RunParams,
    source: &str,
    out_dir: &Path,
    ck: Checkpoint<'static>,
    (world, distributed): (&World, bool),
) -> Result<(Simulation, Snapshots, Option<Log>, f64, Reference), String> {
    let mut log = None;
    world.on_root(|| {
        log = Some(Log::resume(out_dir, &ck.logs, ck.step)?);
        Ok(())
    })?;
    let (snapshot_count, last_snapshot, next_output) =
        (ck.snapshot_count, ck.last_snapshot.clone(), ck.next_output);
    let sim = resume_simulation(params, ck, source)?;
    check_ranks(sim.particles.len(), world)?;
    let n = sim.particles.len() + sim.collisionless.len();
    let sim = world.share(sim, distributed)?;
    world.on_root(|| write_used_parameters(params, out_dir))?;
    note!(
        "jeans: resuming {} from {source}: step {}, t = {} of t_end = {}, {} particles",
        params.simulation.name,
        sim.step,
        time_text(params, sim.time),
        time_text(params, params.time.t_end),
        n,
    );
    let mut snapshots = Snapshots::new(params, out_dir);
    snapshots.count = usize::try_from(snapshot_count).unwrap_or(usize::MAX);
    if let Some((name, time)) = last_snapshot {
        snapshots.last = Some(out_dir.join(name));
        snapshots.last_time = Some(time);
    }
    // min: the schedule is unchanged unless a new t_end cuts it short.
    let next_output = next_output.min(params.time.t_end);
    let reference = reference_of(params, &sph_config(params)?)?;
    Ok((sim, snapshots, log, next_output, reference))
}

/// Every rank needs particles to share: fewer particles than ranks is a set-up error.
fn check_ranks(n: usize, world: &World) -> Result<(), String> {
    match world.size() {
        r if r > 1 && n < r => Err(format!(
            "{n} particles cannot be shared among {r} ranks: run on fewer ranks (mpirun -np), or with more particles"
        )),
        _ => Ok(()),
    }
}

fn write_used_parameters(params: &RunParams, out_dir: &Path) -> Result<(), String> {
    let used = out_dir.join("used_parameters.toml");
    std::fs::write(&used, params.to_toml_string())
        .map_err(|e| format!("cannot write {}: {e}", used.display()))
}

/// Writes the checkpoint of the state after the last completed step.
fn save_checkpoint(
    params: &RunParams,
    sim: &Simulation,
    snapshots: &Snapshots,
    log: &mut Option<Log>,
    next_output: f64,
    wall_seconds: f64,
) -> Result<(), String> {
    // Only rank 0 holds the logs and writes the checkpoint.
    let Some(log) = log.as_mut() else {
        return Ok(());
    };
    let path = snapshots.dir.join(CHECKPOINT_FILE);
    // The logs reach the disk first, so the lengths recorded are there after a crash.
    let logs = log.sync()?;
    let out = OutputState {
        snapshot_count: snapshots.count as u64,
        last_snapshot: snapshots
            .last
            .as_ref()
            .zip(snapshots.last_time)
            .and_then(|(p, t)| Some((p.file_name()?.to_string_lossy().into_owned(), t))),
        next_output,
        logs,
        wall_seconds,
    };
    let ck = checkpoint_of(params, sim, out);
    write_checkpoint(&path, &ck).map_err(|e| {
        format!(
            "{e}. The run stopped at step {}; the previous checkpoint, if any, is intact: fix the cause and continue with `jeans run --resume {}`",
            sim.step,
            snapshots.dir.display()
        )
    })
}

fn drive(
    params: &RunParams,
    source: &str,
    out_dir: &Path,
    base: &Path,
    start: Start,
    signals: &Signals,
    (world, distributed): (&World, bool),
) -> Result<RunEnd, String> {
    let wall0 = Instant::now();
    let shared = (world, distributed);
    let (mut sim, mut snapshots, mut log, mut next_output, reference, wall_before) = match start {
        Start::Fresh => {
            let (sim, s, l, o, r) = start_fresh(params, source, out_dir, base, shared)?;
            (sim, s, l, o, r, 0.0)
        }
        Start::Resume(ck) => {
            let wall = ck.wall_seconds;
            let (sim, s, l, o, r) = start_resumed(params, source, out_dir, *ck, shared)?;
            (sim, s, l, o, r, wall)
        }
    };
    let wall = || wall_before + wall0.elapsed().as_secs_f64();
    let step0 = sim.step;
    let loop_start = Instant::now();
    let mut eta_clock = crate::eta::EtaClock::new(0.0, sim.time);
    let mut schedule = crate::restart::Schedule::new(params);

    let t_end = params.time.t_end;
    let interval = params.output.snapshot_interval;
    let max_steps = params.time.max_steps;
    let bar = progress_bar(t_end, sim.time);
    let mut last_line = Instant::now();
    // The log's last row's time, and the wall time of the steps since.
    let (mut logged_time, mut steps_wall) = (sim.time, 0.0);
    while !reached(sim.time, t_end) {
        if max_steps > 0 && sim.step >= max_steps && sim.synchronised() {
            note!("jeans: stopping at [time] max_steps = {max_steps}");
            break;
        }
        let step_start = Instant::now();
        let info = match sim.step(next_output - sim.time) {
            Ok(i) => i,
            Err(e) => {
                bar.abandon();
                let kept = snapshots
                    .last
                    .as_ref()
                    .map(|p| p.display().to_string())
                    .unwrap_or_else(|| "none".into());
                return Err(format!(
                    "the run stopped at t = {}, step {}: {e}. Last good snapshot: {kept}",
                    sim.time, sim.step
                ));
            }
        };
        // With individual time steps the budget is that of one time only at the end of a
        // cycle: the log has a row per cycle, its dt and wall time the cycle's.
        steps_wall += step_start.elapsed().as_secs_f64();
        let synchronised = sim.synchronised();
        // Every rank: in the distributed form the budget sums over all of them.
        let budget = synchronised.then(|| sim.budget());
        world.on_root(|| match (log.as_mut(), budget) {
            (Some(log), Some(b)) => log.write(&sim, &b, sim.time - logged_time, steps_wall),
            (Some(log), None) => {
                log.write_sinks_between(&sim, interval / crate::sinklog::ROWS_PER_SNAPSHOT)
            }
            (None, _) => Ok(()),
        })?;
        if synchronised {
            (logged_time, steps_wall) = (sim.time, 0.0);
        }
        if info.density.unconverged > 0 && crate::ranks::is_root() {
            bar.suspend(|| {
                eprintln!(
                    "jeans: warning: step {}: {} particles' h did not converge",
                    info.step, info.density.unconverged
                )
            });
        }
        if reached(sim.time, next_output) {
            snapshots.write(&mut sim, params, world)?;
            next_output = (next_output + interval).min(t_end);
        }
        eta_clock.record(loop_start.elapsed().as_secs_f64(), sim.time);
        let eta = duration_text(eta_clock.seconds_left(t_end));
        bar.set_position(bar_position(sim.time, t_end));
        bar.set_message(format!(
            "t = {} / {}  step {}  dt = {:.2e}  ETA {eta}",
            time_text(params, sim.time),
            time_text(params, t_end),
            sim.step,
            info.dt
        ));
        if bar.is_hidden() && last_line.elapsed().as_secs_f64() > 2.0 && crate::ranks::is_root() {
            eprintln!(
                "jeans: t = {} / {}, step {}, dt = {:.3e}, wall {:.1} s, ETA {eta}",
                time_text(params, sim.time),
                time_text(params, t_end),
                sim.step,
                info.dt,
                wall(),
            );
            last_line = Instant::now();
        }
        // A checkpoint holds a synchronised state (individual time steps: a cycle's end),
        // so a signal mid-cycle stops the run at the cycle's end.
        let (signal, due) = match sim.synchronised() {
            true => world.agree(signals.received(), schedule.due(sim.step)),
            false => (None, false),
        };
        if signal.is_some() || due {
            let whole = sim.gathered();
            let state = whole.as_ref().unwrap_or(&sim);
            world.on_root(|| {
                save_checkpoint(params, state, &snapshots, &mut log, next_output, wall())
            })?;
            schedule.written();
        }
        if let Some(sig) = signal {
            bar.abandon();
            note!(
                "jeans: {} received: stopped after step {} at t = {}, checkpoint written to {}; continue with `jeans run --resume {}`",
                crate::restart::signal_name(sig),
                sim.step,
                time_text(params, sim.time),
                out_dir.join(CHECKPOINT_FILE).display(),
                out_dir.display()
            );
            return Ok(RunEnd::Interrupted(sig));
        }
    }
    bar.finish_and_clear();
    if snapshots.last_time != Some(sim.time) {
        snapshots.write(&mut sim, params, world)?;
    }
    let ck = out_dir.join(CHECKPOINT_FILE);
    // The distributed form's particles gathered on rank 0: what one process holds.
    let whole = sim.gathered();
    let sim = whole.unwrap_or(sim);
    world.on_root(|| save_checkpoint(params, &sim, &snapshots, &mut log, next_output, wall()))?;
    if !crate::ranks::is_root() {
        return Ok(RunEnd::Finished);
    }
    let n = sim.particles.len() + sim.collisionless.len();
    let steps = sim.step - step0;
    let wall_here = wall0.elapsed().as_secs_f64();
    eprintln!(
        "jeans: done: t = {}, {} steps, {:.1} s wall ({:.2} us per particle-step), checkpoint {}",
        time_text(params, sim.time),
        sim.step,
        wall(),
        wall_here * 1e6 / (n.max(1) as f64 * steps.max(1) as f64),
        ck.display()
    );
    report_against_reference(&sim, &reference);
    // The pictures read the last snapshot back: the state is no longer needed, and keeping
    // it would double the run's peak memory there.
    drop(sim);
    crate::render::after_run(out_dir, snapshots.last.as_deref());
    Ok(RunEnd::Finished)
}

/// Seconds left at the rate of simulated time per wall second so far (since the start or
/// the resume): steps that shrink as a collapse proceeds make it an underestimate.
fn eta_seconds(simulated: f64, left: f64, wall: f64) -> Option<f64> {
    let eta = left.max(0.0) * wall / simulated;
    (simulated > 0.0 && eta.is_finite()).then_some(eta)
}

/// [`eta_seconds`] as a person reads it ("unknown" before any time has passed).
pub(crate) fn eta_text(simulated: f64, left: f64, wall: f64) -> String {
    duration_text(eta_seconds(simulated, left, wall))
}

/// Seconds as a person reads them, "unknown" for None.
fn duration_text(seconds: Option<f64>) -> String {
    seconds
        .and_then(|s| Duration::try_from_secs_f64(s).ok())
        .map(|d| HumanDuration(d).to_string())
        .unwrap_or_else(|| "unknown".into())
}

pub(crate) fn bar_position(t: f64, t_end: f64) -> u64 {
    (t / t_end.max(1e-300) * 1000.0).clamp(0.0, 1000.0) as u64
}

/// L1 errors of density, velocity and pressure against the exact solution in the region
/// 0.5 <= x <= 1.5 that the mirrored second interface of the periodic tube does not reach.
fn report_against_reference(sim: &Simulation, reference: &Reference) {
    let p = &sim.particles;
    let t = sim.time;
    if t <= 0.0 {
        return;
    }
    let sample: Box<dyn Fn(f64) -> (f64, f64, f64)> = match reference {
        Reference::None => return,
        Reference::Ideal(r) => {
            let r = *r;
            Box::new(move |x| {
                let s = r.sample((x - 1.0) / t);
                (s.rho, s.u, s.p)
            })
        }
        Reference::Isothermal(r) => {
            let r = *r;
            let c2 = r.sound_speed().powi(2);
            Box::new(move |x| {
                let s = r.sample((x - 1.0) / t);
                (s.rho, s.u, c2 * s.rho)
            })
        }
    };
    let sel: Vec<usize> = (0..p.len())
        .filter(|&i| (0.5..=1.5).contains(&p.pos[i][0]))
        .collect();
    let x: Vec<f64> = sel.iter().map(|&i| p.pos[i][0]).collect();
    let pick = |f: &dyn Fn(usize) -> f64| sel.iter().map(|&i| f(i)).collect::<Vec<f64>>();
    let e_rho = l1_error(&x, &pick(&|i| p.rho[i]), |x| sample(x).0);
    let e_v = l1_error(&x, &pick(&|i| p.vel[i][0]), |x| sample(x).1);
    let e_p = l1_error(&x, &pick(&|i| p.pressure[i]), |x| sample(x).2);
    println!("L1 error against the exact Riemann solution at t = {t} (0.5 <= x <= 1.5, {} particles): density {e_rho:.4}, velocity {e_v:.4}, pressure {e_p:.4}", sel.len());
}

/// A bar of 1000 ticks over simulated time, with a message, on a terminal (hidden
/// otherwise).
pub(crate) fn time_bar() -> ProgressBar {
    let bar = if std::io::stderr().is_terminal() && crate::ranks::is_root() {
        ProgressBar::new(1000)
    } else {
        ProgressBar::hidden()
    };
    bar.set_style(
        // The ETA is ours (in the message), from simulated time per wall second: the bar's
        // own counts position ticks, which say little about the wall time of a step.
        ProgressStyle::with_template("{bar:40.cyan/blue} {percent:>3}% {msg}")
            .unwrap_or_else(|_| ProgressStyle::default_bar()),
    );
    bar
}

fn progress_bar(t_end: f64, t: f64) -> ProgressBar {
    let bar = time_bar();
    bar.set_message(format!("t = {t} / {t_end}"));
    // A resumed run starts part-way.
    bar.set_position(bar_position(t, t_end));
    bar
}

struct Snapshots {
    dir: PathBuf,
    prefix: String,
    count: usize,
    last: Option<PathBuf>,
    last_time: Option<f64>,
}

impl Snapshots {
    fn new(params: &RunParams, dir: &Path) -> Snapshots {
        Snapshots {
            dir: dir.to_path_buf(),
            prefix: params.output.snapshot_prefix.clone(),
            count: 0,
            last: None,
            last_time: None,
        }
    }

    /// Collective in the distributed form, whose particles are gathered on rank 0 for it.
    fn write(
        &mut self,
        sim: &mut Simulation,
        params: &RunParams,
        world: &World,
    ) -> Result<(), String> {
        let path = self
            .dir
            .join(format!("{}_{:04}.hdf5", self.prefix, self.count));
        let whole = sim.gathered();
        let sim = whole.as_ref().unwrap_or(sim);
        world.on_root(|| write_simulation_snapshot(&path, sim, params))?;
        self.count += 1;
        self.last = Some(path);
        self.last_time = Some(sim.time);
        Ok(())
    }
}

/// `log.csv` (one row per step), `log.txt` (one human-readable line per step) and, with
/// sinks, `sinks.csv` ([`crate::sinklog`]).
struct Log {
    csv: BufWriter<File>,
    txt: BufWriter<File>,
    path: PathBuf,
    sinks: Option<SinkCsv>,
}

impl Log {
    fn create(dir: &Path) -> Result<Log, String> {
        let open = |name: &str| {
            File::create(dir.join(name))
                .map(BufWriter::new)
                .map_err(|e| format!("cannot create {}: {e}", dir.join(name).display()))
        };
        let mut log = Log {
            csv: open("log.csv")?,
            txt: open("log.txt")?,
            path: dir.join("log.csv"),
            sinks: None,
        };
        writeln!(log.csv, "step,time,dt,kinetic,thermal,potential,radiated,total,px,py,pz,lx,ly,lz,wall_step,wall_tree,wall_density,wall_force,wall_gravity,wall_integrate,h_iterations_max,h_unconverged,neighbours_mean").map_err(|e| log.err(e))?;
        Ok(log)
    }

    /// The logs of a resumed run, cut back to their `lengths` at the checkpoint: rows a
    /// killed run wrote after it are dropped, since the resumed run writes them again.
    fn resume(dir: &Path, lengths: &[(String, u64)], step: u64) -> Result<Log, String> {
        let open = |name: &str| -> Result<BufWriter<File>, String> {
            let path = dir.join(name);
            let want = lengths
                .iter()
                .find(|(n, _)| n == name)
                .map(|(_, l)| *l)
                .ok_or_else(|| {
                    format!(
                        "the checkpoint in {} records no length of {name}",
                        dir.display()
                    )
                })?;
            let io = |e: std::io::Error| format!("cannot continue {}: {e}", path.display());
            let mut f = std::fs::OpenOptions::new()
                .write(true)
                .open(&path)
                .map_err(io)?;
            let have = f.metadata().map_err(io)?.len();
            if have < want {
                return Err(format!("cannot continue {}: it is {have} bytes, shorter than the {want} bytes it had at the checkpoint (step {step}), so it was changed since", path.display()));
            }
            f.set_len(want).map_err(io)?;
            f.seek(SeekFrom::End(0)).map_err(io)?;
            Ok(BufWriter::new(f))
        };
        // sinks.csv exists once a run with sinks wrote a row (an older checkpoint has none).
        let sinks = match lengths.iter().any(|(n, _)| n == SINKS_CSV) {
            true => Some(SinkCsv::resume(open(SINKS_CSV)?, dir.join(SINKS_CSV))?),
            false => None,
        };
        Ok(Log {
            csv: open("log.csv")?,
            txt: open("log.txt")?,
            path: dir.join("log.csv"),
            sinks,
        })
    }

    /// Flushes both logs to the disk; their names and lengths.
    fn sync(&mut self) -> Result<Vec<(String, u64)>, String> {
        self.flush()?;
        let mut lengths = Vec::new();
        let mut files = vec![
            ("log.csv", self.csv.get_ref()),
            ("log.txt", self.txt.get_ref()),
        ];
        if let Some(s) = &self.sinks {
            files.push((SINKS_CSV, s.file()));
        }
        for (name, f) in files {
            let len = f
                .sync_data()
                .and_then(|_| f.metadata())
                .map_err(|e| {
                    format!(
                        "cannot write {}: {e}",
                        self.path.with_file_name(name).display()
                    )
                })?
                .len();
            lengths.push((name.to_string(), len));
        }
        Ok(lengths)
    }

    fn err(&self, e: std::io::Error) -> String {
        format!("cannot write {}: {e}", self.path.display())
    }

    /// A row of the state `sim` with its budget `b` ([`Simulation::budget`]).
    fn write(
        &mut self,
        sim: &Simulation,
        b: &Budget,
        dt: f64,
        wall_step: f64,
    ) -> Result<(), String> {
        let t = &sim.timers;
        let d = &sim.last_density;
        let potential = b.potential;
        let total = b.total_energy();
        let row = format!(
            "{},{:e},{:e},{:e},{:e},{:e},{:e},{:e},{:e},{:e},{:e},{:e},{:e},{:e},{:.6},{:.6},{:.6},{:.6},{:.6},{:.6},{},{},{:.2}",
            sim.step,
            sim.time,
            dt,
            b.kinetic,
            b.thermal,
            potential,
            b.radiated,
            total,
            b.momentum[0],
            b.momentum[1],
            b.momentum[2],
            b.angular_momentum[0],
            b.angular_momentum[1],
            b.angular_momentum[2],
            wall_step,
            t.tree.as_secs_f64(),
            t.density.as_secs_f64(),
            t.force.as_secs_f64(),
            t.gravity.as_secs_f64(),
            t.integrate.as_secs_f64(),
            d.max_iterations,
            d.unconverged,
            d.mean_neighbours
        );
        writeln!(self.csv, "{row}").map_err(|e| self.err(e))?;
        writeln!(self.txt, "step {:6}  t = {:.6e}  dt = {:.3e}  E = {:.8e}  (kin {:.4e}, th {:.4e})  h-iter {}  ngb {:.1}  wall {:.3} s", sim.step, sim.time, dt, total, b.kinetic, b.thermal, d.max_iterations, d.mean_neighbours, wall_step)
            .map_err(|e| self.err(e))?;
        self.write_sink_rows(sim)?;
        // Every row reaches the file at once: `tail -f` follows the run, and a killed run
        // loses no row (a resumed one cuts them back to its checkpoint).
        self.flush()
    }

    /// Sink rows between log rows (a tick inside a cycle, where the sinks are synchronised):
    /// when the latest row is at least `gap` old.
    fn write_sinks_between(&mut self, sim: &Simulation, gap: f64) -> Result<(), String> {
        match self.sinks.as_ref().and_then(SinkCsv::last_time) {
            Some(t) if sim.time - t < gap => Ok(()),
            _ => self.write_sink_rows(sim),
        }
    }

    /// A row per sink at the simulation's time (sinks.csv is made with the first sinks).
    fn write_sink_rows(&mut self, sim: &Simulation) -> Result<(), String> {
        if sim.sinks.is_empty() {
            return Ok(());
        }
        let csv = match self.sinks.as_mut() {
            Some(csv) => csv,
            None => {
                let dir = self.path.parent().unwrap_or(Path::new("."));
                self.sinks.insert(SinkCsv::create(dir)?)
            }
        };
        csv.write(sim.time, &sim.sinks)
    }

    fn flush(&mut self) -> Result<(), String> {
        self.csv.flush().map_err(|e| self.err(e))?;
        self.txt.flush().map_err(|e| self.err(e))?;
        match self.sinks.as_mut() {
            Some(s) => s.flush(),
            None => Ok(()),
        }
    }
}
