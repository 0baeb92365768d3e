//! `jeans.Simulation`: a run of `jeans run` driven from Python. The set-up (parameters ->
//! method, initial conditions, the `Simulation` at t = 0 or from a checkpoint, snapshots) is
//! jeans-io's `setup`, the one `jeans run` uses, so a run from Python writes the same bits.

use std::path::{Path, PathBuf};

use jeans::sim::{Simulation, StepInfo};
use jeans::Particles;
use jeans_io::checkpoint::{read_checkpoint, write_checkpoint};
use jeans_io::params::RunParams;
use jeans_io::setup::{self, reached, InitialState, OutputState};
use numpy::ndarray::Array2;
use numpy::{IntoPyArray, PyArray1};
use pyo3::exceptions::{PyRuntimeError, PyTypeError, PyValueError};
use pyo3::prelude::*;
use pyo3::types::{PyBool, PyDict, PyFloat, PyInt, PyList, PyString, PyTuple};

use crate::{float_array, positions, threads_arg, values};

/// A Python value of a parameters dict as TOML.
fn toml_value(obj: &Bound<'_, PyAny>, key: &str) -> PyResult<toml::Value> {
    // bool before int: Python's True is an int.
    if let Ok(b) = obj.cast::<PyBool>() {
        return Ok(toml::Value::Boolean(b.is_true()));
    }
    if obj.is_instance_of::<PyInt>() {
        return Ok(toml::Value::Integer(obj.extract::<i64>().map_err(
            |_| PyValueError::new_err(format!("params: {key} = {obj}: too large an integer")),
        )?));
    }
    if obj.is_instance_of::<PyFloat>() {
        return Ok(toml::Value::Float(obj.extract::<f64>()?));
    }
    if let Ok(s) = obj.cast::<PyString>() {
        return Ok(toml::Value::String(s.to_cow()?.into_owned()));
    }
    if let Ok(d) = obj.cast::<PyDict>() {
        return Ok(toml::Value::Table(toml_table(d, key)?));
    }
    if obj.is_instance_of::<PyList>() || obj.is_instance_of::<PyTuple>() {
        let items: PyResult<Vec<toml::Value>> =
            obj.try_iter()?.map(|v| toml_value(&v?, key)).collect();
        return Ok(toml::Value::Array(items?));
    }
    // numpy scalars and other numbers.
    if let Ok(v) = obj.extract::<f64>() {
        return Ok(toml::Value::Float(v));
    }
    Err(PyTypeError::new_err(format!(
        "params: {key} = {obj}: expected a bool, number, string, list or dict"
    )))
}

fn toml_table(d: &Bound<'_, PyDict>, prefix: &str) -> PyResult<toml::Table> {
    let mut t = toml::Table::new();
    for (k, v) in d.iter() {
        let k: String = k.extract().map_err(|_| {
            PyTypeError::new_err(format!("params: the keys of {prefix} must be strings"))
        })?;
        let name = if prefix == "params" {
            format!("[{k}]")
        } else {
            format!("{prefix} {k}")
        };
        t.insert(k, toml_value(&v, &name)?);
    }
    Ok(t)
}

/// The parameters of `params`: None (the built-in default), a path, or a dict of sections;
/// and the folder files named in them are relative to.
fn read_params(params: Option<&Bound<'_, PyAny>>) -> PyResult<(RunParams, PathBuf)> {
    let err = |e: String| PyValueError::new_err(e);
    let Some(obj) = params.filter(|p| !p.is_none()) else {
        return Ok((RunParams::builtin_default(), PathBuf::new()));
    };
    if let Ok(d) = obj.cast::<PyDict>() {
        let text = toml::to_string(&toml_table(d, "params")?)
            .map_err(|e| PyValueError::new_err(format!("params: {e}")))?;
        let p =
            RunParams::from_toml_str(&text, "the params dict").map_err(|e| err(e.to_string()))?;
        return Ok((p, PathBuf::new()));
    }
    let path: PathBuf = obj.extract().map_err(|_| {
        PyTypeError::new_err(format!(
            "params: expected a parameter file's path, a dict of sections or None, got {}",
            obj.get_type()
                .name()
                .map(|n| n.to_string())
                .unwrap_or_default()
        ))
    })?;
    let p = RunParams::from_file(&path).map_err(|e| err(e.to_string()))?;
    let base = path.parent().map(Path::to_path_buf).unwrap_or_default();
    Ok((p, base))
}

fn rows(py: Python<'_>, v: &[[f64; 3]], order: &[usize]) -> Py<PyAny> {
    let flat: Vec<f64> = order.iter().flat_map(|&i| v[i]).collect();
    Array2::from_shape_vec((order.len(), 3), flat)
        .expect("N x 3")
        .into_pyarray(py)
        .into_any()
        .unbind()
}

fn column<T: Copy + numpy::Element>(py: Python<'_>, v: &[T], order: &[usize]) -> Py<PyAny> {
    PyArray1::from_vec(py, order.iter().map(|&i| v[i]).collect())
        .into_any()
        .unbind()
}

/// The order that sorts `ids` (particles are kept in tree order, renumbered every step; the
/// arrays Python sees are in ID order, as in snapshots).
fn id_order(ids: &[u64]) -> Vec<usize> {
    let mut order: Vec<usize> = (0..ids.len()).collect();
    order.sort_by_key(|&i| ids[i]);
    order
}

/// What every kind of body has, in the order `o`: IDs, positions, velocities, masses.
fn body_dict<'py>(
    py: Python<'py>,
    o: &[usize],
    id: &[u64],
    pos: &[[f64; 3]],
    vel: &[[f64; 3]],
    mass: &[f64],
) -> PyResult<Bound<'py, PyDict>> {
    let d = PyDict::new(py);
    d.set_item("particle_ids", column(py, id, o))?;
    d.set_item("coordinates", rows(py, pos, o))?;
    d.set_item("velocities", rows(py, vel, o))?;
    d.set_item("masses", column(py, mass, o))?;
    Ok(d)
}

/// Sinks from a dict of arrays (`pos`, `vel`, `mass`, optional `r_acc`), IDs from `first_id`.
fn sink_arrays(
    py: Python<'_>,
    d: &Bound<'_, PyDict>,
    params: &RunParams,
    first_id: u64,
) -> PyResult<jeans::sinks::Sinks> {
    let get = |key: &str| -> PyResult<Option<Bound<'_, PyAny>>> { d.get_item(key) };
    for (k, _) in d.iter() {
        let k: String = k.extract()?;
        if !["pos", "vel", "mass", "r_acc"].contains(&k.as_str()) {
            return Err(PyValueError::new_err(format!(
                "sinks: unknown key {k:?} (expected pos, vel, mass, r_acc)"
            )));
        }
    }
    let need = |key: &str| -> PyResult<Bound<'_, PyAny>> {
        get(key)?.ok_or_else(|| PyValueError::new_err(format!("sinks: {key} is missing")))
    };
    if !params.sinks.enabled {
        return Err(PyValueError::new_err(
            "sinks given but [sinks] enabled = false in params",
        ));
    }
    let pos_a = float_array(py, &need("pos")?, "sinks pos")?;
    let pos = positions(&pos_a, "sinks pos")?.into_owned();
    let n = pos.len();
    let vel_a = float_array(py, &need("vel")?, "sinks vel")?;
    let vel = positions(&vel_a, "sinks vel")?.into_owned();
    if vel.len() != n {
        return Err(PyValueError::new_err(format!(
            "sinks vel: expected shape ({n}, 3), one row per sink, got ({}, 3)",
            vel.len()
        )));
    }
    let mass_a = float_array(py, &need("mass")?, "sinks mass")?;
    let mass = values(&mass_a, "sinks mass", n)?.into_owned();
    crate::check_masses(&mass, "sinks mass", false)?;
    let r_acc = match get("r_acc")? {
        Some(r) => {
            let a = float_array(py, &r, "sinks r_acc")?;
            values(&a, "sinks r_acc", n)?.into_owned()
        }
        None => vec![params.sinks.r_acc; n],
    };
    if let Some(i) = r_acc.iter().position(|r| !(r.is_finite() && *r > 0.0)) {
        return Err(PyValueError::new_err(format!(
            "sinks r_acc: sink {i} has r_acc = {} (must be finite and > 0)",
            r_acc[i]
        )));
    }
    let mut s = jeans::sinks::Sinks::with_len(n);
    s.id = (first_id..first_id + n as u64).collect();
    s.pos = pos;
    s.vel = vel;
    s.mass = mass;
    s.r_acc = r_acc;
    Ok(s)
}

fn step_dict<'py>(py: Python<'py>, info: &StepInfo) -> PyResult<Bound<'py, PyDict>> {
    let d = PyDict::new(py);
    d.set_item("step", info.step)?;
    d.set_item("time", info.time)?;
    d.set_item("dt", info.dt)?;
    d.set_item("h_iterations_max", info.density.max_iterations)?;
    d.set_item("h_unconverged", info.density.unconverged)?;
    d.set_item("neighbours_mean", info.density.mean_neighbours)?;
    Ok(d)
}

/// A simulation: the state of `jeans run` from a parameter file, a dict of its sections or
/// numpy arrays, advanced by :meth:`step` or :meth:`run`, read as arrays in particle-ID
/// order, written as snapshots and checkpoints.
#[pyclass(module = "jeans._jeans", name = "Simulation")]
pub struct PySimulation {
    sim: Simulation,
    params: RunParams,
    /// `None`: rayon's global pool (all cores, or RAYON_NUM_THREADS).
    pool: Option<rayon::ThreadPool>,
}

impl PySimulation {
    fn make(
        py: Python<'_>,
        params: RunParams,
        threads: Option<&Bound<'_, PyAny>>,
        build: impl FnOnce(&RunParams) -> Result<Simulation, String> + Send,
    ) -> PyResult<Self> {
        let threads = match threads.filter(|t| !t.is_none()) {
            Some(_) => threads_arg(threads)?,
            None => params.simulation.threads,
        };
        let pool = (threads > 0)
            .then(|| {
                rayon::ThreadPoolBuilder::new()
                    .num_threads(threads)
                    .build()
                    .map_err(|e| PyRuntimeError::new_err(format!("threads = {threads}: {e}")))
            })
            .transpose()?;
        let sim = py
            .detach(|| match &pool {
                Some(p) => p.install(|| build(&params)),
                None => build(&params),
            })
            .map_err(PyValueError::new_err)?;
        Ok(PySimulation { sim, params, pool })
    }

    /// Runs `f` on the simulation's threads with the GIL released.
    fn compute<T: Send>(
        &mut self,
        py: Python<'_>,
        f: impl FnOnce(&mut Simulation) -> T + Send,
    ) -> T {
        let (sim, pool) = (&mut self.sim, &self.pool);
        py.detach(|| match pool {
            Some(p) => p.install(|| f(sim)),
            None => f(sim),
        })
    }

    fn step_to(&mut self, py: Python<'_>, target: f64) -> PyResult<StepInfo> {
        let dt_limit = target - self.sim.time;
        self.compute(py, |sim| sim.step(dt_limit)).map_err(|e| {
            PyRuntimeError::new_err(format!(
                "the run stopped at t = {}, step {}: {e} (a step refused before it moved keeps the state; one stopped by a non-finite value leaves it as that step made it: resume from a checkpoint)",
                self.sim.time, self.sim.step
            ))
        })
    }

    fn particle_fields<'py>(
        &self,
        py: Python<'py>,
        p: &Particles,
        gas: bool,
    ) -> PyResult<Bound<'py, PyDict>> {
        let o = id_order(&p.id);
        let d = body_dict(py, &o, &p.id, &p.pos, &p.vel, &p.mass)?;
        d.set_item("accelerations", rows(py, &p.acc, &o))?;
        d.set_item("potentials", column(py, &p.pot, &o))?;
        if gas {
            d.set_item("smoothing_lengths", column(py, &p.h, &o))?;
            d.set_item("densities", column(py, &p.rho, &o))?;
            d.set_item("internal_energies", column(py, &p.u, &o))?;
            d.set_item("pressures", column(py, &p.pressure, &o))?;
            d.set_item("sound_speeds", column(py, &p.sound_speed, &o))?;
            d.set_item("velocity_divergences", column(py, &p.div_v, &o))?;
            d.set_item("viscosity_parameters", column(py, &p.alpha, &o))?;
            d.set_item("neighbour_numbers", column(py, &p.n_neighbours, &o))?;
        }
        Ok(d)
    }
}

#[pymethods]
impl PySimulation {
    /// ``Simulation(params=None, threads=None)``: the run a parameter file describes
    /// (``params`` a path), or a dict of its sections (``{"hydro": {"eos": "adiabatic"}}``,
    /// keys and values as in the file), or the built-in default (None). Initial conditions
    /// come from ``[initial_conditions]``; a ``file`` there is relative to the parameter
    /// file's folder (the working folder for a dict). ``threads``: None takes
    /// ``[simulation] threads``; 0 all cores. Densities and forces at t = 0 are computed here.
    #[new]
    #[pyo3(signature = (params=None, threads=None))]
    fn new(
        py: Python<'_>,
        params: Option<&Bound<'_, PyAny>>,
        threads: Option<&Bound<'_, PyAny>>,
    ) -> PyResult<Self> {
        let (params, base) = read_params(params)?;
        let mut notes = Vec::new();
        let s = Self::make(py, params, threads, |params| {
            let config = setup::sph_config(params)?;
            let mut state = setup::initial_conditions(params, &config, &base)?;
            notes = std::mem::take(&mut state.notes);
            setup::start_simulation(params, config, state)
        })?;
        let warnings = py.import("warnings")?;
        for note in notes {
            let msg = format!("initial conditions: {note}");
            // Informational: the file's layout, defaults taken; shown once per place.
            warnings.call_method1(
                "warn",
                (msg, py.get_type::<pyo3::exceptions::PyUserWarning>(), 2),
            )?;
        }
        Ok(s)
    }

    /// ``Simulation.from_arrays(pos, vel, mass, u=None, h=None, ids=None, box=None,
    /// params=None, threads=None)``: gas particles from arrays (``pos``, ``vel`` (N, 3),
    /// ``mass``, ``u`` (internal energy per mass; needed for an adiabatic gas), ``h``
    /// (0 or absent: from the neighbours), ``ids`` (default 0..N-1)), in an open box or the
    /// periodic ``box`` (a side or three), with the method of ``params`` (its
    /// ``[initial_conditions]`` unused). ``sinks``: a dict of ``pos``, ``vel``, ``mass`` and
    /// optionally ``r_acc`` (default ``[sinks] r_acc``), which needs ``[sinks] enabled``;
    /// their IDs follow the gas's.
    #[staticmethod]
    #[pyo3(signature = (pos, vel, mass, u=None, h=None, ids=None, r#box=None, sinks=None, params=None, threads=None))]
    #[allow(clippy::too_many_arguments)]
    fn from_arrays(
        py: Python<'_>,
        pos: &Bound<'_, PyAny>,
        vel: &Bound<'_, PyAny>,
        mass: &Bound<'_, PyAny>,
        u: Option<&Bound<'_, PyAny>>,
        h: Option<&Bound<'_, PyAny>>,
        ids: Option<&Bound<'_, PyAny>>,
        r#box: Option<&Bound<'_, PyAny>>,
        sinks: Option<&Bound<'_, PyDict>>,
        params: Option<&Bound<'_, PyAny>>,
        threads: Option<&Bound<'_, PyAny>>,
    ) -> PyResult<Self> {
        let (params, _) = read_params(params)?;
        let pos_a = float_array(py, pos, "pos")?;
        let pos = positions(&pos_a, "pos")?.into_owned();
        let n = pos.len();
        let vel_a = float_array(py, vel, "vel")?;
        let vel = positions(&vel_a, "vel")?.into_owned();
        if vel.len() != n {
            return Err(PyValueError::new_err(format!(
                "vel: expected shape ({n}, 3), one row per row of pos, got ({}, 3)",
                vel.len()
            )));
        }
        let mass_a = float_array(py, mass, "mass")?;
        let mass = values(&mass_a, "mass", n)?.into_owned();
        let mut p = Particles::from_state(pos, vel, mass);
        let field = |obj: Option<&Bound<'_, PyAny>>, name: &str| -> PyResult<Option<Vec<f64>>> {
            match obj.filter(|o| !o.is_none()) {
                None => Ok(None),
                Some(o) => {
                    let a = float_array(py, o, name)?;
                    Ok(Some(values(&a, name, n)?.into_owned()))
                }
            }
        };
        if let Some(u) = field(u, "u")? {
            p.u = u;
        }
        if let Some(h) = field(h, "h")? {
            p.h = h;
        }
        if let Some(ids) = ids.filter(|o| !o.is_none()) {
            let ids: Vec<u64> = ids.extract().map_err(|_| {
                PyTypeError::new_err("ids: expected a sequence of non-negative integers")
            })?;
            if ids.len() != n {
                return Err(PyValueError::new_err(format!(
                    "ids: expected {n} values, one per row of pos, got {}",
                    ids.len()
                )));
            }
            let mut sorted = ids.clone();
            sorted.sort_unstable();
            if let Some(w) = sorted.windows(2).find(|w| w[0] == w[1]) {
                return Err(PyValueError::new_err(format!(
                    "ids: {} appears more than once (particle IDs must be unique)",
                    w[0]
                )));
            }
            p.id = ids;
        }
        let sinks = match sinks {
            None => jeans::sinks::Sinks::default(),
            Some(d) => sink_arrays(py, d, &params, p.id.iter().max().map_or(0, |m| m + 1))?,
        };
        let boundary = crate::boundary_arg(r#box)?;
        Self::make(py, params, threads, move |params| {
            let config = setup::sph_config(params)?;
            let state = InitialState {
                gas: p,
                collisionless: Particles::default(),
                sinks,
                boundary,
                reference: jeans::problems::Reference::None,
                notes: Vec::new(),
            };
            setup::start_simulation(params, config, state)
        })
    }

    /// ``Simulation.resume(path, threads=None)``: the state a checkpoint holds (one written
    /// by :meth:`checkpoint` or by ``jeans run``), with its parameters; continuing it gives
    /// the same bits as the run that wrote it would have.
    #[staticmethod]
    #[pyo3(signature = (path, threads=None))]
    fn resume(py: Python<'_>, path: PathBuf, threads: Option<&Bound<'_, PyAny>>) -> PyResult<Self> {
        let ck = read_checkpoint(&path)
            .map_err(|e| PyValueError::new_err(format!("{e}; cannot resume from it")))?;
        let source = path.display().to_string();
        let params =
            RunParams::from_toml_str(&ck.parameters, &format!("{source} (its stored parameters)"))
                .map_err(|e| PyValueError::new_err(e.to_string()))?;
        Self::make(py, params, threads, move |params| {
            setup::resume_simulation(params, ck, &source)
        })
    }

    /// One step (with individual time steps, one tick of the bins), no longer than to
    /// ``until`` (default ``[time] t_end``). Returns ``step``, ``time``, ``dt`` and the
    /// density solve's report.
    #[pyo3(signature = (until=None))]
    fn step<'py>(&mut self, py: Python<'py>, until: Option<f64>) -> PyResult<Bound<'py, PyDict>> {
        let target = until.unwrap_or(self.params.time.t_end);
        if reached(self.sim.time, target) {
            return Err(PyValueError::new_err(format!(
                "step: the simulation is already at t = {} (until = {target})",
                self.sim.time
            )));
        }
        let info = self.step_to(py, target)?;
        step_dict(py, &info)
    }

    /// Steps until ``until`` (default ``[time] t_end``), landing on it exactly as
    /// ``jeans run`` lands on an output time: ``run(0.1); write_snapshot(...)`` writes what
    /// ``jeans run`` writes at t = 0.1 with ``snapshot_interval = 0.1``. ``max_steps`` stops
    /// earlier (at a synchronised state). ``callback(info)`` is called every ``every``
    /// steps with the step's dict (returning False stops the run). Ctrl-C stops between
    /// steps. Returns the number of steps taken.
    #[pyo3(signature = (until=None, max_steps=None, callback=None, every=1))]
    fn run(
        &mut self,
        py: Python<'_>,
        until: Option<f64>,
        max_steps: Option<u64>,
        callback: Option<Bound<'_, PyAny>>,
        every: u64,
    ) -> PyResult<u64> {
        let target = until.unwrap_or(self.params.time.t_end);
        if !target.is_finite() {
            return Err(PyValueError::new_err(format!(
                "until = {target} must be finite"
            )));
        }
        let mut taken = 0;
        while !reached(self.sim.time, target) {
            if max_steps.is_some_and(|m| taken >= m) && self.sim.synchronised() {
                break;
            }
            let info = self.step_to(py, target)?;
            taken += 1;
            py.check_signals()?;
            if let Some(cb) = &callback {
                if taken % every.max(1) == 0 {
                    let r = cb.call1((step_dict(py, &info)?,))?;
                    if r.cast::<PyBool>().is_ok_and(|b| !b.is_true()) {
                        break;
                    }
                }
            }
        }
        Ok(taken)
    }

    /// The simulated time.
    #[getter]
    fn time(&self) -> f64 {
        self.sim.time
    }

    /// Steps taken since t = 0.
    #[getter]
    fn steps(&self) -> u64 {
        self.sim.step
    }

    /// Whether every particle is at the same time (always with one global step; at the end
    /// of each cycle with individual time steps): budgets and checkpoints hold then.
    #[getter]
    fn synchronised(&self) -> bool {
        self.sim.synchronised()
    }

    /// The parameters in force, as the TOML of ``used_parameters.toml``.
    #[getter]
    fn parameters(&self) -> String {
        self.params.to_toml_string()
    }

    /// The gas: a dict of arrays in particle-ID order with swiftsimio's names
    /// (``coordinates``, ``velocities``, ``masses``, ``densities``, ``smoothing_lengths``
    /// (h, kernel support 2h), ``internal_energies``, ``pressures``, ``sound_speeds``,
    /// ``accelerations``, ``potentials``, ``velocity_divergences``,
    /// ``viscosity_parameters``, ``neighbour_numbers``, ``particle_ids``), copies.
    #[getter]
    fn gas<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyDict>> {
        self.particle_fields(py, &self.sim.particles, true)
    }

    /// The collisionless particles (PartType1): ``coordinates``, ``velocities``,
    /// ``masses``, ``accelerations``, ``potentials``, ``particle_ids``.
    #[getter]
    fn collisionless<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyDict>> {
        self.particle_fields(py, &self.sim.collisionless, false)
    }

    /// The sink particles in ID order: ``coordinates``, ``velocities``, ``masses``,
    /// ``accretion_radii``, ``spins`` (angular momentum), ``accreted_masses``,
    /// ``formation_times``, ``particle_ids`` (empty arrays without sinks).
    #[getter]
    fn sinks<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyDict>> {
        let s = &self.sim.sinks;
        let o = id_order(&s.id);
        let d = body_dict(py, &o, &s.id, &s.pos, &s.vel, &s.mass)?;
        d.set_item("accretion_radii", column(py, &s.r_acc, &o))?;
        d.set_item("spins", rows(py, &s.spin, &o))?;
        d.set_item("accreted_masses", column(py, &s.accreted_mass, &o))?;
        d.set_item("formation_times", column(py, &s.formation_time, &o))?;
        Ok(d)
    }

    /// The conserved quantities now (as in log.csv): ``mass``, ``kinetic``, ``thermal``,
    /// ``potential``, ``radiated``, ``external``, ``accreted``, ``total`` (their sum, the
    /// conserved energy), ``momentum`` and ``angular_momentum`` (about the origin). With
    /// individual time steps, meaningful when :attr:`synchronised`.
    fn budget<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyDict>> {
        let b = self.sim.budget();
        let d = PyDict::new(py);
        d.set_item("mass", b.mass)?;
        d.set_item("kinetic", b.kinetic)?;
        d.set_item("thermal", b.thermal)?;
        d.set_item("potential", b.potential)?;
        d.set_item("radiated", b.radiated)?;
        d.set_item("external", b.external)?;
        d.set_item("accreted", b.accreted)?;
        d.set_item("total", b.total_energy())?;
        d.set_item("momentum", PyArray1::from_vec(py, b.momentum.to_vec()))?;
        d.set_item(
            "angular_momentum",
            PyArray1::from_vec(py, b.angular_momentum.to_vec()),
        )?;
        Ok(d)
    }

    /// Writes the snapshot of the present state to ``path`` (HDF5, the layout of
    /// ``jeans run``'s snapshots, which yt, swiftsimio and pynbody read).
    fn write_snapshot(&self, py: Python<'_>, path: PathBuf) -> PyResult<()> {
        let (sim, params) = (&self.sim, &self.params);
        py.detach(|| setup::write_simulation_snapshot(&path, sim, params))
            .map_err(PyRuntimeError::new_err)
    }

    /// Writes a checkpoint of the present state to ``path`` (the format of ``jeans run``'s
    /// ``checkpoint.jeans``), which :meth:`resume` reads. With individual time steps the
    /// state must be :attr:`synchronised`.
    fn checkpoint(&self, py: Python<'_>, path: PathBuf) -> PyResult<()> {
        if !self.sim.synchronised() {
            return Err(PyRuntimeError::new_err(format!(
                "checkpoint: step {} is inside a cycle of the time-step bins; a checkpoint holds a synchronised state (run(until=...) or step on to the cycle's end)",
                self.sim.step
            )));
        }
        let out = OutputState {
            next_output: self.sim.time,
            ..OutputState::default()
        };
        let ck = setup::checkpoint_of(&self.params, &self.sim, out);
        py.detach(|| write_checkpoint(&path, &ck))
            .map_err(|e| PyRuntimeError::new_err(e.to_string()))
    }

    fn __repr__(&self) -> String {
        format!(
            "<jeans.Simulation {}: {} gas, {} collisionless, {} sinks, t = {}, step {}>",
            self.params.simulation.name,
            self.sim.particles.len(),
            self.sim.collisionless.len(),
            self.sim.sinks.len(),
            self.sim.time,
            self.sim.step
        )
    }
}
