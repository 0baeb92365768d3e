//! The driver: a [`Simulation`] holds the particles, the tree and the clock, and
//! [`Simulation::step`] runs the pipeline of ARCHITECTURE.md — tree, the force stage
//! ([`crate::forces`]: density, EOS, hydrodynamic forces, gravity), the leapfrog of the
//! global scheme ([`crate::integrate::global`]) or of individual time steps
//! ([`crate::integrate::blocks`]) — with a timer per stage.

use crate::boundary::Boundary;
use crate::diagnostics::{Budget, BudgetSums, ExactSum};
use crate::hydro::{DensityParams, DensityReport, EquationOfState, ViscosityParams};
use crate::integrate::timestep::TimestepParams;
use crate::integrate::Scheme;
use crate::kernel::{with_kernel, KernelKind};
use crate::sinks::{SinkParams, Sinks};
use crate::tree::{SplitRule, Tree};
use crate::Particles;
use std::time::{Duration, Instant};

/// The SPH method's choices (each a parameter of the run).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct SphConfig {
    pub kernel: KernelKind,
    pub eos: EquationOfState,
    pub density: DensityParams,
    /// `None`: inviscid.
    pub viscosity: Option<ViscosityParams>,
    pub leaf_size: usize,
    pub split: SplitRule,
    /// Pressure `P_ext` of a medium around the gas (0: vacuum). The momentum equation uses
    /// `P - P_ext`: the force that follows from adding `P_ext V`, `V = sum_a m_a / rho_a`,
    /// to the variable-h SPH Lagrangian (Springel & Hernquist 2002, MNRAS 333, 649), so the
    /// interior is unchanged up to the kernel's error and a free surface is held by `P_ext`
    /// (a Bonnor-Ebert sphere). The energy equation keeps `P`; `P_ext V` joins the
    /// conserved total ([`Budget::external`]).
    pub external_pressure: f64,
}

impl Default for SphConfig {
    fn default() -> Self {
        SphConfig::with_kernel(
            KernelKind::WendlandC2,
            EquationOfState::Isothermal { sound_speed: 1.0 },
        )
    }
}

impl SphConfig {
    /// The defaults for a kernel and equation of state, with the kernel's default eta
    /// ([`KernelKind::default_eta`]).
    pub fn with_kernel(kernel: KernelKind, eos: EquationOfState) -> Self {
        SphConfig {
            kernel,
            eos,
            density: DensityParams {
                eta: kernel.default_eta(),
                ..DensityParams::default()
            },
            viscosity: Some(ViscosityParams::default()),
            leaf_size: crate::tree::DEFAULT_LEAF_SIZE,
            split: SplitRule::Midpoint,
            external_pressure: 0.0,
        }
    }
}

/// Self-gravity of the gas.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct GravityConfig {
    pub params: crate::gravity::fmm::GravityParams,
    /// Plummer-equivalent softening length of the gas particles (support 3 eps).
    pub softening: f64,
    /// The same for collisionless particles.
    pub collisionless_softening: f64,
    /// Gas softening `eps = 2h/3` (support = the SPH kernel's `2h`) with the energy-conserving
    /// correction of Price & Monaghan 2007 ([`crate::gravity::adaptive`]) instead of
    /// `softening`.
    pub adaptive_softening: bool,
}

/// Why a simulation cannot start or go on. Every message names the quantity and value.
#[derive(Debug, Clone, PartialEq)]
pub enum SimError {
    /// Initial conditions with a bad value.
    InvalidParticle {
        field: &'static str,
        id: u64,
        value: String,
        why: &'static str,
    },
    /// The timestep fell below the floor: h or the signal speed collapsed somewhere.
    TimestepCollapse {
        dt: f64,
        dt_min: f64,
        time: f64,
        step: u64,
        limiting_id: u64,
        h: f64,
    },
    /// A non-finite value appeared during the run.
    NonFinite {
        field: &'static str,
        id: u64,
        time: f64,
        step: u64,
    },
    /// The combination of settings cannot run.
    InvalidConfig(String),
    /// The gravity solve refused or failed: the step cannot go on without it.
    Gravity { why: String, time: f64, step: u64 },
    /// An exchange between the ranks of the distributed form failed.
    Distributed { why: String, time: f64, step: u64 },
}

impl std::fmt::Display for SimError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            SimError::InvalidParticle { field, id, value, why } => write!(f, "initial conditions: particle {id} has {field} = {value} ({why})"),
            SimError::TimestepCollapse { dt, dt_min, time, step, limiting_id, h } => write!(
                f,
                "timestep collapsed to dt = {dt:e} < dt_min = {dt_min:e} at t = {time}, step {step} (limited by particle {limiting_id}, h = {h:e})"
            ),
            SimError::NonFinite { field, id, time, step } => write!(f, "non-finite {field} of particle {id} at t = {time}, step {step}"),
            SimError::InvalidConfig(why) => write!(f, "{why}"),
            SimError::Gravity { why, time, step } => write!(f, "gravity solve failed at t = {time}, step {step}: {why}"),
            SimError::Distributed { why, time, step } => write!(f, "the ranks' step failed at t = {time}, step {step}: {why}"),
        }
    }
}

impl std::error::Error for SimError {}

/// Wall time spent in each stage since the start.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct StageTimes {
    pub tree: Duration,
    pub density: Duration,
    pub force: Duration,
    pub gravity: Duration,
    pub integrate: Duration,
}

/// The time each stage took between two readings of the timers (`later - earlier`).
impl std::ops::Sub for StageTimes {
    type Output = StageTimes;
    fn sub(self, earlier: StageTimes) -> StageTimes {
        StageTimes {
            tree: self.tree - earlier.tree,
            density: self.density - earlier.density,
            force: self.force - earlier.force,
            gravity: self.gravity - earlier.gravity,
            integrate: self.integrate - earlier.integrate,
        }
    }
}

/// What one step did.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct StepInfo {
    pub step: u64,
    pub time: f64,
    pub dt: f64,
    pub density: DensityReport,
}

/// A running simulation: particles in tree order, the tree, the clock.
#[derive(Clone, Debug)]
pub struct Simulation {
    pub particles: Particles,
    pub boundary: Boundary,
    pub config: SphConfig,
    pub timestep: TimestepParams,
    pub time: f64,
    pub step: u64,
    /// Energy the gas lost so far because its EOS fixes u (isothermal, barotropic): the
    /// compression work and viscous heating an adiabatic gas would have kept, less the
    /// change of `sum m u`. `kinetic + thermal + potential + radiated` is then conserved to
    /// the integrator's accuracy for every EOS ([`Budget::total_energy`]). Zero for
    /// adiabatic gas.
    pub radiated: f64,
    pub tree: Tree,
    pub timers: StageTimes,
    pub last_density: DensityReport,
    /// Self-gravity (None: hydrodynamics only).
    pub gravity: Option<GravityConfig>,
    /// Collisionless particles (PartType1: stars, dark matter), moved by gravity alone;
    /// only `id, pos, vel, mass, acc, pot` are used.
    pub collisionless: Particles,
    /// The global or the block scheme, with the block scheme's state between ticks.
    pub scheme: Scheme,
    /// Sink particles ([`crate::sinks`]); empty without them.
    pub sinks: Sinks,
    /// Creation and accretion rules (None: no sinks form or accrete).
    pub sink_params: Option<SinkParams>,
    /// Energy taken into sinks so far ([`Budget::accreted`]): part of the conserved total.
    pub accreted: f64,
    /// The ranks sharing the force stage ([`crate::domain`]; None: this process alone).
    pub domains: Option<crate::domain::Domains>,
    /// The distributed form ([`Simulation::in_parts`]): `particles` are this rank's only.
    pub parts: Option<crate::distributed::Parts>,
}

impl Simulation {
    /// Checks the initial conditions, then computes densities and forces at `time`.
    pub fn new(
        particles: Particles,
        boundary: Boundary,
        config: SphConfig,
        timestep: TimestepParams,
        time: f64,
    ) -> Result<Self, SimError> {
        Self::new_on(particles, boundary, config, timestep, time, None)
    }

    /// [`Self::new`], in the distributed form on the ranks of `comm` if given
    /// ([`Self::in_parts`]): every rank gives the same particles, keeps its share, and the
    /// first forces are computed in parts.
    pub fn new_on(
        particles: Particles,
        boundary: Boundary,
        config: SphConfig,
        timestep: TimestepParams,
        time: f64,
        comm: Option<std::sync::Arc<dyn crate::domain::Communicator>>,
    ) -> Result<Self, SimError> {
        let sim = Simulation::prepare(particles, boundary, config, timestep, time)?;
        sim.start(comm)
    }

    /// The first forces, on this process or in the distributed form on `comm`.
    fn start(
        mut self,
        comm: Option<std::sync::Arc<dyn crate::domain::Communicator>>,
    ) -> Result<Self, SimError> {
        match comm {
            None => {
                self.compute_forces()?;
            }
            Some(c) => {
                self = self.in_parts(c)?;
                self.compute_forces_in_parts()?;
            }
        }
        self.check_finite()?;
        Ok(self)
    }

    /// Checks and sets up everything but the forces.
    fn prepare(
        mut particles: Particles,
        boundary: Boundary,
        config: SphConfig,
        timestep: TimestepParams,
        time: f64,
    ) -> Result<Self, SimError> {
        validate_initial_conditions(&particles, &config.eos)?;
        validate_external_pressure(&config, boundary)?;
        let n = particles.len();
        if let Boundary::Periodic(_) = boundary {
            for x in particles.pos.iter_mut() {
                *x = boundary.wrap(*x);
            }
        }
        // Particles without a smoothing length get one from their 58-ish nearest neighbours.
        if particles.h.iter().any(|&h| !(h > 0.0)) {
            let (tree, order) =
                Tree::build(&particles.pos, config.leaf_size, config.split, boundary);
            particles.permute(&order);
            let k = with_kernel!(
                config.kernel,
                K,
                <K as crate::kernel::Kernel>::neighbours_for_eta(config.density.eta)
            )
            .round() as usize;
            let d = crate::neighbours::knn_distance(
                &tree,
                &particles.pos,
                k.clamp(1, n.saturating_sub(1).max(1)),
            );
            for i in 0..n {
                if !(particles.h[i] > 0.0) {
                    particles.h[i] = if d[i].is_finite() {
                        d[i] / crate::kernel::SUPPORT
                    } else {
                        1.0
                    };
                }
            }
        }
        // The switch starts at alpha_min, as the flow it spares: alpha_max would damp a
        // subsonic box for the decay time 10 h / c (measured: more than the constant alpha
        // with Balsara, docs/viscosity.md). A shock in the initial conditions is caught
        // at the first step, when div v has a history.
        if let Some(sw) = config.viscosity.and_then(|v| v.switch) {
            particles.alpha = vec![sw.alpha_min; n];
        }
        let tree = Tree::build(&[], 1, config.split, boundary).0;
        Ok(Simulation {
            particles,
            boundary,
            config,
            timestep,
            time,
            step: 0,
            radiated: 0.0,
            tree,
            timers: StageTimes::default(),
            last_density: DensityReport::default(),
            gravity: None,
            collisionless: Particles::default(),
            scheme: Scheme::for_bins(timestep.bins),
            sinks: Sinks::default(),
            sink_params: None,
            accreted: 0.0,
            domains: None,
            parts: None,
        })
    }

    /// As [`Self::new`], with self-gravity computed by the FMM on the same tree.
    /// `collisionless` (possibly empty) are evolved alongside the gas under gravity alone.
    pub fn with_gravity(
        particles: Particles,
        collisionless: Particles,
        boundary: Boundary,
        config: SphConfig,
        timestep: TimestepParams,
        time: f64,
        gravity: GravityConfig,
    ) -> Result<Self, SimError> {
        let (state, setting) = (
            (particles, collisionless, boundary),
            (config, timestep, time),
        );
        Self::with_gravity_on(state, setting, gravity, None)
    }

    /// [`Self::with_gravity`], in the distributed form on the ranks of `comm` if given (as
    /// [`Self::new_on`]).
    pub fn with_gravity_on(
        (particles, collisionless, boundary): (Particles, Particles, Boundary),
        (config, timestep, time): (SphConfig, TimestepParams, f64),
        gravity: GravityConfig,
        comm: Option<std::sync::Arc<dyn crate::domain::Communicator>>,
    ) -> Result<Self, SimError> {
        validate_collisionless(&collisionless)?;
        if let Boundary::Periodic(_) = boundary {
            return Err(SimError::InvalidConfig("self-gravity needs an open boundary: periodic gravity (Ewald summation) is not implemented".into()));
        }
        let soft_ok = |e: f64| e.is_finite() && e >= 0.0;
        if !(soft_ok(gravity.softening) && soft_ok(gravity.collisionless_softening)) {
            return Err(SimError::InvalidConfig(format!(
                "gravity softening = {} (collisionless {}) must be finite and >= 0",
                gravity.softening, gravity.collisionless_softening
            )));
        }
        let order_ok = (1..=crate::gravity::multipole::MAX_ORDER).contains(&gravity.params.order);
        if !(gravity.params.theta > 0.0 && gravity.params.theta < 1.0 && order_ok) {
            return Err(SimError::InvalidConfig(format!(
                "gravity: theta = {} must be in (0, 1) and order = {} in 1..=8",
                gravity.params.theta, gravity.params.order
            )));
        }
        if let Some(tol) = gravity.params.tolerance {
            if !(tol > 0.0 && tol.is_finite()) {
                return Err(SimError::InvalidConfig(format!(
                    "gravity: tolerance = {tol} must be finite and > 0"
                )));
            }
        }
        if timestep.bins > 0 && !collisionless.is_empty() {
            return Err(SimError::InvalidConfig("individual time steps (timestep bins > 0) with collisionless particles are not implemented: use bins = 0".into()));
        }
        let mut sim = Simulation::prepare(particles, boundary, config, timestep, time)?;
        sim.gravity = Some(gravity);
        sim.collisionless = collisionless;
        sim.start(comm)
    }

    /// A simulation continuing from saved state (a checkpoint), bit-identically: the
    /// particles stay in the order given and no force is recomputed, since the saved `acc`,
    /// `du_dt` and `div_v` are what the next [`Self::step`] reads first. The tree is left
    /// empty: `step` rebuilds it before any use. Every per-particle field must have the
    /// same length.
    pub fn from_saved_state(
        particles: Particles,
        collisionless: Particles,
        boundary: Boundary,
        config: SphConfig,
        timestep: TimestepParams,
        gravity: Option<GravityConfig>,
        (time, step, radiated): (f64, u64, f64),
        timers: StageTimes,
        last_density: DensityReport,
    ) -> Result<Self, SimError> {
        validate_external_pressure(&config, boundary)?;
        let sim = Simulation {
            particles,
            boundary,
            config,
            timestep,
            time,
            step,
            radiated,
            tree: Tree::build(&[], 1, config.split, boundary).0,
            timers,
            last_density,
            gravity,
            collisionless,
            scheme: Scheme::for_bins(timestep.bins),
            sinks: Sinks::default(),
            sink_params: None,
            accreted: 0.0,
            domains: None,
            parts: None,
        };
        sim.check_finite()?;
        Ok(sim)
    }

    /// Rebuilds the tree (renumbering the particles into tree order) and returns the
    /// permutation applied, so that callers can reorder their own per-particle arrays.
    pub fn rebuild_tree(&mut self) -> Vec<usize> {
        let t0 = Instant::now();
        // The build does not read the old tree: freed first, so that it does not sit beside
        // the build's scratch and the new tree (issue 27: the peak at a step's start).
        (self.tree.nodes, self.tree.leaves) = (Vec::new(), Vec::new());
        let (tree, order) = Tree::build_with_masses(
            &self.particles.pos,
            &self.particles.mass,
            self.config.leaf_size,
            self.config.split,
            self.boundary,
        );
        self.particles.permute(&order);
        self.scheme.permute(&order);
        self.tree = tree;
        self.timers.tree += t0.elapsed();
        order
    }

    /// Whether every particle is at the same point of its leapfrog (always, with one global
    /// step; at the end of each cycle with individual steps): only then are `vel`, `pot` and
    /// the budget those of one time for all.
    pub fn synchronised(&self) -> bool {
        self.scheme.synchronised()
    }

    /// One kick–drift–kick leapfrog step (Springel 2005 eqs. 26–28 in KDK order), no longer
    /// than `dt_limit` (e.g. the time left to the next output). With individual time steps
    /// (`timestep.bins > 0`) one tick of the block scheme ([`crate::integrate::blocks`]):
    /// `dt_limit` bounds the cycle begun at a synchronised state, which then ends no later.
    pub fn step(&mut self, dt_limit: f64) -> Result<StepInfo, SimError> {
        if self.scheme.synchronised() && (self.timestep.bins > 0) != self.scheme.blocks().is_some()
        {
            // `timestep.bins` was changed since the last step.
            self.scheme = Scheme::for_bins(self.timestep.bins);
        }
        match std::mem::take(&mut self.scheme) {
            Scheme::Blocks(mut b) => {
                // The state leaves `scheme` for the tick: the force stage and the sink events
                // (at every tick, within the block scheme) take it as an argument.
                let done = self.block_step(&mut b, dt_limit);
                self.scheme = Scheme::Blocks(b);
                done
            }
            // `take` left `Global` in place.
            Scheme::Global => {
                self.sink_events()?;
                self.global_step(dt_limit)
            }
        }
    }

    /// Particle force evaluations so far: those of the block scheme, or every gas particle
    /// at every step with one global step (the particles now times the steps).
    pub fn particle_updates(&self) -> u64 {
        match &self.scheme {
            Scheme::Blocks(b) => b.updates,
            Scheme::Global => {
                // In the distributed form, every rank's particles (the slots cover them).
                let n = match &self.parts {
                    Some(p) => p.slots.last().map_or(0, |s| s.end),
                    None => self.particles.len(),
                };
                n as u64 * self.step
            }
        }
    }

    /// What a finished step of `dt` reports, once every value is checked finite.
    pub(crate) fn step_done(&self, dt: f64) -> Result<StepInfo, SimError> {
        self.check_finite()?;
        Ok(StepInfo {
            step: self.step,
            time: self.time,
            dt,
            density: self.last_density,
        })
    }

    /// Energy, momentum and angular-momentum budget of the current state.
    /// Energy, momentum and angular-momentum budget of the current state. Collective in
    /// the distributed form (exact sums over every rank's particles).
    pub fn budget(&self) -> Budget {
        let p = &self.particles;
        let mut gas = BudgetSums::of(p);
        let mut volume = [ExactSum::default()];
        if self.config.external_pressure != 0.0 {
            for i in 0..p.len() {
                volume[0].add(p.mass[i] / p.rho[i]);
            }
        }
        if let Some(parts) = &self.parts {
            parts.merge_sums(&mut gas.0);
            parts.merge_sums(&mut volume);
        }
        let mut b = Budget::from_sums(&gas).plus(&Budget::of(&self.collisionless));
        if !self.sinks.is_empty() {
            b = b.plus(&crate::sinks::sinks_budget(&self.sinks));
        }
        b.radiated = self.radiated;
        b.accreted = self.accreted;
        if self.config.external_pressure != 0.0 {
            b.external = self.config.external_pressure * volume[0].total();
        }
        b
    }

    /// Every value finite: the first bad one's error otherwise, in the distributed form the
    /// first rank's that has one, on every rank. Collective in the distributed form.
    pub(crate) fn check_finite(&self) -> Result<(), SimError> {
        let here = self.check_finite_here();
        let Some(parts) = &self.parts else {
            return here;
        };
        let (code, id) = match &here {
            Err(SimError::NonFinite { field, id, .. }) => {
                let k = NON_FINITE_FIELDS.iter().position(|f| f == field);
                (k.map_or(NON_FINITE_FIELDS.len(), |k| k) as f64 + 1.0, *id)
            }
            _ => (0.0, 0),
        };
        let all = parts.comm.all_gather(&[code, f64::from_bits(id)]);
        match all.chunks(2).find(|v| v[0] != 0.0) {
            None => Ok(()),
            Some(v) => Err(SimError::NonFinite {
                field: NON_FINITE_FIELDS
                    .get(v[0] as usize - 1)
                    .copied()
                    .unwrap_or("value"),
                id: v[1].to_bits(),
                time: self.time,
                step: self.step,
            }),
        }
    }

    /// [`Self::check_finite`] of this process's particles alone.
    fn check_finite_here(&self) -> Result<(), SimError> {
        let p = &self.particles;
        let bad = |field: &'static str, i: usize| {
            Err(SimError::NonFinite {
                field,
                id: p.id[i],
                time: self.time,
                step: self.step,
            })
        };
        for i in 0..p.len() {
            if !p.pos[i].iter().all(|v| v.is_finite()) {
                return bad("position", i);
            }
            if !p.vel[i].iter().all(|v| v.is_finite()) {
                return bad("velocity", i);
            }
            if !p.acc[i].iter().all(|v| v.is_finite()) {
                return bad("acceleration", i);
            }
            if !(p.rho[i].is_finite() && p.rho[i] > 0.0) {
                return bad("density", i);
            }
            if !(p.u[i].is_finite() && p.h[i].is_finite()) {
                return bad("internal energy or smoothing length", i);
            }
        }
        let c = &self.collisionless;
        for i in 0..c.len() {
            if !c.pos[i]
                .iter()
                .chain(&c.vel[i])
                .chain(&c.acc[i])
                .all(|v| v.is_finite())
            {
                return Err(SimError::NonFinite {
                    field: "collisionless position, velocity or acceleration",
                    id: c.id[i],
                    time: self.time,
                    step: self.step,
                });
            }
        }
        let s = &self.sinks;
        for i in 0..s.len() {
            let vals = s.pos[i].iter().chain(&s.vel[i]).chain(&s.acc[i]);
            if !(vals.copied().chain([s.mass[i]]).all(f64::is_finite)) {
                return Err(SimError::NonFinite {
                    field: "sink position, velocity, acceleration or mass",
                    id: s.id[i],
                    time: self.time,
                    step: self.step,
                });
            }
        }
        Ok(())
    }
}

/// The fields [`Simulation::check_finite`] names, for sending one's name between ranks.
const NON_FINITE_FIELDS: [&str; 7] = [
    "position",
    "velocity",
    "acceleration",
    "density",
    "internal energy or smoothing length",
    "collisionless position, velocity or acceleration",
    "sink position, velocity, acceleration or mass",
];

/// Collisionless particles need finite positions and velocities and positive masses.
fn validate_collisionless(c: &Particles) -> Result<(), SimError> {
    let err = |field: &'static str, i: usize, value: String, why: &'static str| {
        Err(SimError::InvalidParticle {
            field,
            id: c.id[i],
            value,
            why,
        })
    };
    for i in 0..c.len() {
        if !c.pos[i].iter().chain(&c.vel[i]).all(|v| v.is_finite()) {
            return err(
                "collisionless position or velocity",
                i,
                format!("{:?} {:?}", c.pos[i], c.vel[i]),
                "must be finite",
            );
        }
        if !(c.mass[i].is_finite() && c.mass[i] > 0.0) {
            return err(
                "collisionless mass",
                i,
                format!("{}", c.mass[i]),
                "must be finite and positive",
            );
        }
    }
    Ok(())
}

/// Rejects NaN or infinite values, non-positive masses and negative energies.
/// `P_ext` must be finite and >= 0, and needs a surface to act on (open boundaries).
fn validate_external_pressure(config: &SphConfig, boundary: Boundary) -> Result<(), SimError> {
    let p_ext = config.external_pressure;
    if !(p_ext.is_finite() && p_ext >= 0.0) {
        return Err(SimError::InvalidConfig(format!(
            "external pressure = {p_ext} must be finite and >= 0"
        )));
    }
    if p_ext > 0.0 && matches!(boundary, Boundary::Periodic(_)) {
        return Err(SimError::InvalidConfig(format!(
            "external pressure = {p_ext} with a periodic boundary: a periodic box has no \
             surface for it to act on (use an open boundary or 0)"
        )));
    }
    Ok(())
}

pub fn validate_initial_conditions(p: &Particles, eos: &EquationOfState) -> Result<(), SimError> {
    let err = |field: &'static str, i: usize, value: String, why: &'static str| {
        Err(SimError::InvalidParticle {
            field,
            id: p.id[i],
            value,
            why,
        })
    };
    for i in 0..p.len() {
        if !p.pos[i].iter().all(|v| v.is_finite()) {
            return err("position", i, format!("{:?}", p.pos[i]), "must be finite");
        }
        if !p.vel[i].iter().all(|v| v.is_finite()) {
            return err("velocity", i, format!("{:?}", p.vel[i]), "must be finite");
        }
        if !(p.mass[i].is_finite() && p.mass[i] > 0.0) {
            return err(
                "mass",
                i,
                format!("{}", p.mass[i]),
                "must be finite and positive",
            );
        }
        if p.h[i].is_nan() || p.h[i] < 0.0 || p.h[i].is_infinite() {
            return err(
                "smoothing length",
                i,
                format!("{}", p.h[i]),
                "must be finite and non-negative (0: computed)",
            );
        }
        if eos.evolves_internal_energy() && !(p.u[i].is_finite() && p.u[i] > 0.0) {
            return err(
                "internal energy",
                i,
                format!("{}", p.u[i]),
                "must be finite and positive for an ideal gas",
            );
        }
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::ics::lattice::uniform_box;

    #[test]
    fn invalid_initial_conditions_are_named() {
        let (mut p, b) = uniform_box(4, 1.0, 1.0, 0.0, 1, 1.3);
        p.pos[3][0] = f64::NAN;
        let e = Simulation::new(p, b, SphConfig::default(), TimestepParams::default(), 0.0)
            .unwrap_err();
        assert!(
            matches!(
                e,
                SimError::InvalidParticle {
                    field: "position",
                    id: 3,
                    ..
                }
            ),
            "{e}"
        );
        assert!(e.to_string().contains("NaN"), "{e}");
        let (mut p, b) = uniform_box(4, 1.0, 1.0, 0.0, 1, 1.3);
        p.mass[5] = -2.0;
        let e = Simulation::new(p, b, SphConfig::default(), TimestepParams::default(), 0.0)
            .unwrap_err();
        assert_eq!(
            e.to_string(),
            "initial conditions: particle 5 has mass = -2 (must be finite and positive)"
        );
    }

    /// A timestep floor above the physical step stops the run with a message naming the
    /// step, the floor and the limiting particle, instead of crawling on.
    #[test]
    fn timestep_collapse_is_an_error() {
        let (p, b) = uniform_box(6, 1.0, 1.0, 0.1, 1, 1.3);
        let ts = TimestepParams {
            dt_min: 1.0,
            ..TimestepParams::default()
        };
        let mut sim = Simulation::new(p, b, SphConfig::default(), ts, 0.0).unwrap();
        let before = sim.particles.clone();
        let e = sim.step(f64::INFINITY).unwrap_err();
        assert!(matches!(e, SimError::TimestepCollapse { .. }), "{e}");
        assert!(e.to_string().contains("dt_min = 1e0"), "{e}");
        // Nothing moved: the last good state is intact.
        assert_eq!(sim.particles, before);
    }

    /// `timestep.bins` set between steps: the scheme follows it at the next synchronised
    /// state, and a cycle under way is finished first.
    #[test]
    fn the_scheme_follows_bins() {
        let (p, b) = uniform_box(6, 1.0, 1.0, 0.1, 1, 1.3);
        let mut sim =
            Simulation::new(p, b, SphConfig::default(), TimestepParams::default(), 0.0).unwrap();
        assert!(matches!(sim.scheme, Scheme::Global));
        sim.step(f64::INFINITY).unwrap();
        assert_eq!(sim.particle_updates(), 216);
        sim.timestep.bins = 3;
        sim.step(f64::INFINITY).unwrap();
        assert!(matches!(sim.scheme, Scheme::Blocks(_)));
        sim.timestep.bins = 0;
        let mut ticks = 1;
        while !sim.synchronised() {
            sim.step(f64::INFINITY).unwrap();
            assert!(
                matches!(sim.scheme, Scheme::Blocks(_)),
                "switched within a cycle"
            );
            ticks += 1;
        }
        assert!(ticks <= 8);
        let t = sim.time;
        sim.step(f64::INFINITY).unwrap();
        assert!(matches!(sim.scheme, Scheme::Global) && sim.time > t);
    }
}
