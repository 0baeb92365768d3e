//! A run's set-up from its parameters, in one place for every front end (`jeans run`,
//! `jeans ic`, `jeans.Simulation`): the method's configuration, the initial conditions, the
//! [`Simulation`] at t = 0 or from a checkpoint, and what a snapshot or a checkpoint records
//! about the run. Errors are the one-line messages the program prints.

use crate::checkpoint::Checkpoint;
use crate::hdf5_snapshot::UnitSystem;
use crate::initial_conditions::{read_initial_conditions, IcFormat, IcOptions};
use crate::params::RunParams;
use crate::snapshot::{write_particles_snapshot, SnapshotMeta, CODE_UNITS};
use jeans::boundary::Boundary;
use jeans::hydro::EquationOfState;
use jeans::integrate::timestep::TimestepParams;
use jeans::problems::{Kind, Reference, SetupParams};
use jeans::sim::{GravityConfig, Simulation, SphConfig};
use jeans::sinks::{SinkParams, Sinks};
use jeans::Particles;
use std::path::Path;

/// The method's choices from the parameters ([`RunParams::sph_config`]).
pub fn sph_config(params: &RunParams) -> Result<SphConfig, String> {
    params.sph_config()
}

/// The `[initial_conditions]` a built-in set-up reads, with the method's choices
/// ([`RunParams::setup_params`]).
pub fn setup_params(params: &RunParams, config: &SphConfig) -> Result<SetupParams, String> {
    params.setup_params(config)
}

/// The problem of `[initial_conditions] kind`.
pub fn problem_kind(params: &RunParams) -> Result<Kind, String> {
    params.initial_conditions.problem_kind()
}

/// The t = 0 state of a run: gas, collisionless particles, sinks (from a file only), the
/// boundary and the exact reference.
pub struct InitialState {
    pub gas: Particles,
    pub collisionless: Particles,
    pub sinks: Sinks,
    pub boundary: Boundary,
    pub reference: Reference,
    /// What the reader of a file noticed (layout, boundary, defaults taken), for the log.
    pub notes: Vec<String>,
}

/// The gas, collisionless particles and sinks of `[initial_conditions]`: a built-in problem's
/// set-up, or a file read relative to `base` (the parameter file's folder).
pub fn initial_conditions(
    params: &RunParams,
    config: &SphConfig,
    base: &Path,
) -> Result<InitialState, String> {
    let ic = &params.initial_conditions;
    let setup = setup_params(params, config)?;
    let kind = problem_kind(params)?;
    if let Some(s) = jeans::problems::set_up(kind, &setup)? {
        return Ok(InitialState {
            gas: s.gas,
            collisionless: Particles::default(),
            sinks: Sinks::default(),
            boundary: s.boundary,
            reference: s.reference,
            notes: Vec::new(),
        });
    }
    let path = base.join(&ic.file);
    let boundary = ic.boundary_choice()?;
    let adiabatic = match config.eos {
        EquationOfState::Adiabatic { gamma } => Some(gamma),
        _ => None,
    };
    let opts = IcOptions {
        kernel: config.kernel,
        boundary,
        gamma: adiabatic,
        units: unit_system(params),
    };
    let read = read_initial_conditions(&path, &opts)?;
    let mut p = read.gas;
    let place = match read.boundary {
        Boundary::Open => "isolated".to_string(),
        Boundary::Periodic(b) => format!("periodic box {b:?}"),
    };
    let mut notes = vec![format!(
        "{} ({} layout): {} gas, {} collisionless particles, {} sinks, {place}",
        path.display(),
        read.format.name(),
        p.len(),
        read.collisionless.len(),
        read.sinks.len(),
    )];
    notes.extend(read.notes.iter().cloned());
    let u_name = if read.format == IcFormat::Jeans {
        "InternalEnergies"
    } else {
        "InternalEnergy"
    };
    if adiabatic.is_some() {
        if let Some(i) = p.u.iter().position(|&u| !(u > 0.0)) {
            return Err(format!(
                "{}: /PartType0/{u_name} of particle {} = {}: an adiabatic run needs u > 0",
                path.display(),
                p.id[i],
                p.u[i]
            ));
        }
    } else {
        p.u.iter_mut().for_each(|u| *u = 0.0);
    }
    let mut sinks = read.sinks;
    if !sinks.is_empty() {
        if !params.sinks.enabled {
            return Err(format!(
                "{}: the initial conditions hold {} sinks (PartType3): set [sinks] enabled = true",
                path.display(),
                sinks.len()
            ));
        }
        // Files without an accretion radius (GADGET layout) take [sinks] r_acc.
        let unset = sinks.r_acc.iter().filter(|&&r| !(r > 0.0)).count();
        if unset > 0 {
            notes.push(format!(
                "{unset} sinks without an accretion radius take [sinks] r_acc = {}",
                params.sinks.r_acc
            ));
            for r in sinks.r_acc.iter_mut().filter(|r| !(**r > 0.0)) {
                *r = params.sinks.r_acc;
            }
        }
    }
    Ok(InitialState {
        gas: p,
        collisionless: read.collisionless,
        sinks,
        boundary: read.boundary,
        reference: Reference::None,
        notes,
    })
}

/// The reference of a resumed run, without building its initial conditions again.
pub fn reference_of(params: &RunParams, config: &SphConfig) -> Result<Reference, String> {
    let kind = problem_kind(params)?;
    Ok(jeans::problems::reference(
        kind,
        &setup_params(params, config)?,
    ))
}

/// The code units snapshots state: `[units]`, else 1 g, 1 cm, 1 s.
pub fn unit_system(params: &RunParams) -> UnitSystem {
    params.physical_units().map_or(CODE_UNITS, |u| UnitSystem {
        mass_cgs: u.mass_cgs,
        length_cgs: u.length_cgs,
        time_cgs: u.time_cgs,
    })
}

/// The time-step criteria of `[time]` ([`TimeSection::timestep_params`]).
///
/// [`TimeSection::timestep_params`]: crate::params::TimeSection::timestep_params
pub fn timestep_params(params: &RunParams) -> TimestepParams {
    params.time.timestep_params()
}

/// The sink rules of `[sinks]` (None when off; [`SinksSection::sink_params`]).
///
/// [`SinksSection::sink_params`]: crate::params::SinksSection::sink_params
pub fn sink_params(params: &RunParams) -> Option<SinkParams> {
    params.sinks.sink_params()
}

/// The FMM and softening of `[gravity]` (None when off; [`GravitySection::gravity_config`]).
///
/// [`GravitySection::gravity_config`]: crate::params::GravitySection::gravity_config
pub fn gravity_config(params: &RunParams) -> Option<GravityConfig> {
    params.gravity.gravity_config()
}

/// Whether the clock `t` has reached `target` (an output time, `t_end`), to a relative 1e-12
/// that absorbs the round-off of summed steps. Every driver of a run uses this one test, so
/// that they take the same steps.
pub fn reached(t: f64, target: f64) -> bool {
    t >= target - 1e-12 * target.abs().max(1e-300)
}

/// What the parameters refuse in initial conditions that read well: collisionless particles
/// without gravity (the simulation's own checks come when it is made).
pub fn check_initial_state(params: &RunParams, state: &InitialState) -> Result<(), String> {
    if !state.collisionless.is_empty() && !params.gravity.enabled {
        return Err(format!("the initial conditions hold {} collisionless particles (PartType1), which move by gravity alone: set [gravity] enabled = true", state.collisionless.len()));
    }
    Ok(())
}

/// The [`Simulation`] at t = 0 of `state` under `params` (`config` from [`sph_config`]):
/// gravity, sinks and their checks as `jeans run` starts them.
pub fn start_simulation(
    params: &RunParams,
    config: SphConfig,
    state: InitialState,
) -> Result<Simulation, String> {
    start_simulation_on(params, config, state, None)
}

/// [`start_simulation`], in the distributed form on the ranks of `comm` if given
/// (`Simulation::new_on`): every rank gives the same initial state.
pub fn start_simulation_on(
    params: &RunParams,
    config: SphConfig,
    state: InitialState,
    comm: Option<std::sync::Arc<dyn jeans::domain::Communicator>>,
) -> Result<Simulation, String> {
    check_initial_state(params, &state)?;
    let InitialState {
        gas,
        collisionless,
        sinks,
        boundary,
        ..
    } = state;
    let ts = timestep_params(params);
    let mut sim = match gravity_config(params) {
        Some(g) => {
            let state = (gas, collisionless, boundary);
            Simulation::with_gravity_on(state, (config, ts, 0.0), g, comm)
        }
        None => Simulation::new_on(gas, boundary, config, ts, 0.0, comm),
    }
    .map_err(|e| e.to_string())?;
    if let Some(sp) = sink_params(params) {
        sim.enable_sinks(sinks, sp)
            .map_err(|e| format!("[sinks]: {e}"))?;
    }
    Ok(sim)
}

/// The [`Simulation`] a checkpoint holds, under `params` (the checkpoint's own, or those a
/// resumed run may change). `source` names the checkpoint in errors.
pub fn resume_simulation(
    params: &RunParams,
    ck: Checkpoint<'static>,
    source: &str,
) -> Result<Simulation, String> {
    let config = sph_config(params)?;
    let mut sim = Simulation::from_saved_state(
        ck.gas.into_owned(),
        ck.collisionless.into_owned(),
        ck.boundary,
        config,
        timestep_params(params),
        gravity_config(params),
        (ck.time, ck.step, ck.radiated),
        ck.timers,
        ck.last_density,
    )
    .map_err(|e| format!("{source}: {e}"))?;
    sim.sink_params = sink_params(params);
    sim.sinks = ck.sinks.into_owned();
    sim.accreted = ck.accreted;
    Ok(sim)
}

/// Writes the snapshot of `sim`'s present state to `path` with the run's name, units and
/// parameters (the bytes depend on nothing else).
pub fn write_simulation_snapshot(
    path: &Path,
    sim: &Simulation,
    params: &RunParams,
) -> Result<(), String> {
    let meta = SnapshotMeta {
        time: sim.time,
        boundary: sim.boundary,
        kernel: sim.config.kernel,
        gamma: sim.config.eos.gamma(),
        run_name: &params.simulation.name,
        units: unit_system(params),
        parameters: params.flatten(),
    };
    write_particles_snapshot(path, &sim.particles, &sim.collisionless, &sim.sinks, &meta)
        .map_err(|e| format!("cannot write snapshot: {e}"))
}

/// What the output schedule adds to a checkpoint besides the state (see [`checkpoint_of`]).
#[derive(Clone, Debug, Default)]
pub struct OutputState {
    /// Snapshots written so far (the next one's number).
    pub snapshot_count: u64,
    /// The last snapshot's file name and time.
    pub last_snapshot: Option<(String, f64)>,
    /// The time of the next snapshot.
    pub next_output: f64,
    /// The logs' names and lengths at this state.
    pub logs: Vec<(String, u64)>,
    /// Wall seconds of the run so far, across resumes.
    pub wall_seconds: f64,
}

/// The checkpoint of `sim`'s state (borrowed), with its parameters and output schedule.
pub fn checkpoint_of<'a>(
    params: &RunParams,
    sim: &'a Simulation,
    out: OutputState,
) -> Checkpoint<'a> {
    use std::borrow::Cow;
    Checkpoint {
        parameters: params.to_toml_string(),
        code_version: env!("CARGO_PKG_VERSION").into(),
        time: sim.time,
        step: sim.step,
        radiated: sim.radiated,
        boundary: sim.boundary,
        gas: Cow::Borrowed(&sim.particles),
        collisionless: Cow::Borrowed(&sim.collisionless),
        sinks: Cow::Borrowed(&sim.sinks),
        accreted: sim.accreted,
        timers: sim.timers,
        last_density: sim.last_density,
        snapshot_count: out.snapshot_count,
        last_snapshot: out.last_snapshot,
        next_output: out.next_output,
        logs: out.logs,
        wall_seconds: out.wall_seconds,
    }
}
