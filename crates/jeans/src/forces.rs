//! The force stage of a step: density and smoothing lengths, the equation of state, the
//! hydrodynamic forces and self-gravity, for all particles or the active ones of individual
//! time steps, on the tree of the current positions.

use crate::domain::{Communicator, Domains};
use crate::hydro::density::{compute_density_counted, DensityCounts};
use crate::hydro::{apply_eos, compute_hydro_forces_active, ActiveForces, DensityReport};
use crate::integrate::blocks::BlockState;
use crate::kernel::with_kernel;
use crate::sim::{GravityConfig, SimError, Simulation};
use crate::tree::ActiveSet;
use crate::Particles;
use rayon::prelude::*;
use std::ops::Range;
use std::time::{Duration, Instant};

/// The step that a force pass ends, for what evolves over it (the viscosity switch's alpha).
#[derive(Clone, Copy, Debug, PartialEq)]
pub(crate) enum StepSpan {
    /// No step: the first pass, or a pass again at the same time (after sink events).
    None,
    /// One global step of this length, whose closing kick sets every velocity: the
    /// predicted velocities are freed once the force pass has read them (issue 27: peak
    /// memory; `Particles::vel` is empty from then until the kick).
    All(f64),
    /// Each active particle's own step of the block scheme.
    Own,
}

impl Simulation {
    /// Density, smoothing lengths, EOS and hydrodynamic forces at the current positions and
    /// velocities, on the current tree.
    pub fn compute_forces_on_tree(&mut self) -> Result<(), SimError> {
        self.compute_forces_active(None, StepSpan::None)
    }

    /// [`Self::compute_forces_on_tree`] for the particles of `active` only (all if None),
    /// a set of the block scheme whose state comes with it: the others keep `acc`, `du_dt`,
    /// `v_sig`, `pot` and their density fields, and only enter the active ones' sums; the
    /// block state's `zeta` and `rate_neighbours` of the active particles are updated. With
    /// the time-dependent viscosity switch, the active particles' alpha is advanced over the
    /// step that ends here (`span`).
    pub(crate) fn compute_forces_active(
        &mut self,
        blocks: Option<(&ActiveSet, &mut BlockState)>,
        span: StepSpan,
    ) -> Result<(), SimError> {
        if self.parts.is_some() {
            return self.force_stage_in_parts(blocks, span);
        }
        let mut domains = self.domains.take();
        let done = self.force_stage(blocks, span, domains.as_mut());
        self.domains = domains;
        done
    }

    /// [`Self::compute_forces_active`], with the passes shared among the ranks of `domains`
    /// ([`crate::domain`]): each rank computes its domain's targets, then the ranks exchange
    /// the results, so that every rank ends with the state one process computes.
    fn force_stage(
        &mut self,
        blocks: Option<(&ActiveSet, &mut BlockState)>,
        span: StepSpan,
        mut domains: Option<&mut Domains>,
    ) -> Result<(), SimError> {
        let (active, mut blocks) = match blocks {
            Some((set, b)) => (Some(set), Some(b)),
            None => (None, None),
        };
        let split = domains.as_deref().map(|d| {
            let ranges = d.split(&self.tree, &self.particles.n_neighbours, active);
            let mine = d.mine(&ranges, active);
            (ranges, mine)
        });
        // The particles this process computes: its domain's share of the active ones.
        let targets = split.as_ref().map(|(_, mine)| mine).or(active);
        if targets.is_none() {
            // A pass for all particles overwrites these, unread until then: freed before
            // the density pass (issue 27: peak memory; the potential is zero after a
            // refused solve).
            let p = &mut self.particles;
            (p.acc, p.du_dt, p.v_sig) = (Vec::new(), Vec::new(), Vec::new());
            if self.gravity.is_some() {
                p.pot = Vec::new();
            }
        }
        let mut compute = Duration::ZERO;
        let t0 = Instant::now();
        let cfg = self.config;
        let switch = cfg.viscosity.and_then(|v| v.switch);
        // div v before the density pass: the previous step's, for d(div v)/dt.
        let div_old = switch
            .filter(|_| span != StepSpan::None)
            .map(|_| self.particles.div_v.clone());
        // The adaptive softening's correction sums over the density's own neighbours.
        let adaptive = matches!(self.gravity, Some(g) if g.adaptive_softening);
        let mut dphi_dh = adaptive.then(Vec::new);
        let counted = with_kernel!(
            cfg.kernel,
            K,
            compute_density_counted::<K>(
                &self.tree,
                &mut self.particles,
                &cfg.density,
                targets,
                dphi_dh.as_mut()
            )
        );
        compute += t0.elapsed();
        self.last_density = match (domains.as_deref_mut(), &split) {
            (Some(d), Some((ranges, _))) => {
                exchange_density(d, ranges, active, &mut self.particles, dphi_dh.as_mut());
                combine_reports(&*d.comm, counted)
            }
            _ => counted.0,
        };
        self.tree.update_h_max(&self.particles.h);
        apply_eos(&mut self.particles, &cfg.eos);
        if let (Some(sw), Some(div_old)) = (switch, div_old) {
            let b = blocks.as_deref();
            advance_switch(&mut self.particles, sw, &div_old, active, span, b);
        }
        let fresh = fresh_corrections(&self.particles, self.gravity, dphi_dh, active, &mut blocks);
        let zeta: Option<&[f64]> = match (blocks.as_deref(), self.gravity) {
            (Some(b), Some(g)) if g.adaptive_softening => Some(&b.zeta),
            _ => fresh.as_deref(),
        };
        let bounded = pressure_terms(&self.particles, zeta, cfg.external_pressure);
        let extra = bounded.as_deref().or(zeta);
        let t1 = Instant::now();
        self.timers.density += t1 - t0;
        let rate = blocks.as_deref().map_or(Vec::new(), BlockState::step_rates);
        let forces = targets.map(|set| ActiveForces { set, rate: &rate });
        let t_force = Instant::now();
        let mut rate_nb = with_kernel!(
            cfg.kernel,
            K,
            compute_hydro_forces_active::<K>(
                &self.tree,
                &mut self.particles,
                cfg.viscosity.as_ref(),
                extra,
                forces.as_ref(),
                matches!(span, StepSpan::All(_)),
            )
        );
        compute += t_force.elapsed();
        let t2 = Instant::now();
        self.timers.force += t2 - t1;
        let mut solved = Ok(());
        if let Some(g) = self.gravity {
            // With collisionless particles every rank solves the whole union (their tree
            // is not the gas's, whose domains these are).
            let gravity_targets = match self.collisionless.is_empty() {
                true => targets,
                false => active,
            };
            let t_gravity = Instant::now();
            // Pressure and sound speed are the EOS's of rho and u, which gravity leaves: freed
            // while the FMM's arrays are held and made again, the same bits (issue 27).
            let p = &mut self.particles;
            (p.pressure, p.sound_speed) = (Vec::new(), Vec::new());
            solved = self.compute_gravity(&g, gravity_targets);
            let p = &mut self.particles;
            crate::hydro::eos_pressure(p, &cfg.eos);
            if p.pot.is_empty() {
                p.pot = vec![0.0; p.len()];
            }
            compute += t_gravity.elapsed();
        }
        if let (Some(d), Some((ranges, _))) = (domains, &split) {
            // A refusal on one rank is every rank's (without gravity there is none to tell).
            if self.gravity.is_some() && d.any(solved.is_err()) && solved.is_ok() {
                solved = Err("the gravity solve failed on another rank".into());
            }
            if solved.is_ok() {
                let with = (self.gravity.is_some(), blocks.is_some());
                exchange_forces(d, ranges, active, &mut self.particles, &mut rate_nb, with);
            }
            d.stats.compute += compute;
        }
        if let (Some(set), Some(b)) = (active, blocks) {
            b.keep_rate_neighbours(set, rate_nb);
        }
        if let Some(g) = self.gravity {
            // The sinks' gravity on every rank alike, after the exchange: few sinks, and
            // each sink's pull sums over all the gas.
            let solved = solved.and_then(|()| self.compute_sink_gravity(&g, active));
            self.timers.gravity += t2.elapsed();
            solved.map_err(|why| SimError::Gravity {
                why,
                time: self.time,
                step: self.step,
            })?;
        }
        Ok(())
    }

    /// The Plummer-equivalent gravitational softening of each gas particle: `2h/3` with
    /// adaptive softening, else the fixed one.
    pub fn gas_softening(&self, g: &GravityConfig) -> Vec<f64> {
        self.gas_softening_of(g, &self.particles)
    }

    /// [`Self::gas_softening`] of the gas particles `p`.
    pub(crate) fn gas_softening_of(&self, g: &GravityConfig, p: &Particles) -> Vec<f64> {
        (0..p.len())
            .map(|i| {
                if g.adaptive_softening {
                    crate::gravity::adaptive::EPS_PER_H * p.h[i]
                } else {
                    g.softening
                }
            })
            .collect()
    }

    /// The sinks' gravity, added after the FMM's gas gravity: between sinks by direct
    /// summation with their own softening; between sinks and gas both ways by direct
    /// summation for a few sinks (`O(N_gas N_sinks)`, as PHANTOM does; exact, and cheaper
    /// below [`crate::sinks::gravity::FMM_MIN_SINKS`]), else through the FMM on the gas's
    /// tree with the gas-gas solve's order and half its opening angle
    /// ([`crate::sinks::gravity::add_sink_gas_on`]). Both are mutual, so the pair forces
    /// are equal and opposite to rounding. With an `active` set (individual time steps)
    /// only its gas gets the sinks' pull; the sinks, on the finest step, feel all gas at
    /// its current position.
    fn compute_sink_gravity(
        &mut self,
        g: &GravityConfig,
        active: Option<&ActiveSet>,
    ) -> Result<(), String> {
        let Some(sp) = self.sink_params else {
            return Ok(());
        };
        if self.sinks.is_empty() {
            return Ok(());
        }
        // Sink-gas pairs take the sinks' softening alone: a gas softening from h (adaptive)
        // would make the pair potential depend on h, whose change no force term pays for
        // (a steady energy drift in the collapse of tests/sink_runs.rs); PHANTOM softens
        // these pairs by its sink-gas length alone too.
        let eps = vec![sp.softening; self.particles.len()];
        let s = &mut self.sinks;
        s.clear_forces();
        crate::sinks::gravity::sink_sink_gravity(s, sp.sink_sink_softening, g.params.g);
        crate::sinks::gravity::add_sink_gas_on(
            &self.tree,
            &mut self.particles,
            &eps,
            s,
            sp.softening,
            &g.params,
            active.map(|a| a.mask.as_slice()),
        )
    }

    /// Gravity on gas and collisionless particles (on the `active` gas only, if given: block
    /// time steps, which have no collisionless particles). Gas alone uses the SPH tree; with
    /// collisionless particles a tree over all of them is built for the FMM.
    /// A refusal of the FMM is returned, never skipped: a step without gravity is wrong.
    fn compute_gravity(
        &mut self,
        g: &GravityConfig,
        active: Option<&ActiveSet>,
    ) -> Result<(), String> {
        use crate::gravity::fmm::{fmm_gravity_softened, Softening};
        let (p, c) = (&mut self.particles, &mut self.collisionless);
        let add = |q: &mut Particles, acc: &[[f64; 3]], pot: &[f64]| {
            for (a, ga) in q.acc.iter_mut().zip(acc) {
                for k in 0..3 {
                    a[k] += ga[k];
                }
            }
            q.pot = pot.to_vec();
        };
        let gas_eps = |i: usize| {
            // As gas_softening, per particle.
            if g.adaptive_softening {
                crate::gravity::adaptive::EPS_PER_H * p.h[i]
            } else {
                g.softening
            }
        };
        // A fixed softening goes as one value: an array of it was 8 bytes a particle at the
        // solve's peak (issue 27). (The union below makes its own.)
        let each: Vec<f64>;
        let eps = if g.adaptive_softening && (active.is_some() || c.is_empty()) {
            each = (0..p.len()).map(gas_eps).collect();
            Softening::Each(&each)
        } else {
            Softening::All(g.softening)
        };
        if let Some(set) = active {
            let (tree, params) = (&self.tree, &g.params);
            let mask = Some(&set.mask[..]);
            let res = fmm_gravity_softened(tree, &p.pos, &p.mass, eps, params, mask)?;
            for (i, &on) in set.mask.iter().enumerate() {
                if on {
                    for k in 0..3 {
                        p.acc[i][k] += res.acc[i][k];
                    }
                    p.pot[i] = res.pot[i];
                }
            }
            return Ok(());
        }
        if c.is_empty() {
            let res = fmm_gravity_softened(&self.tree, &p.pos, &p.mass, eps, &g.params, None)?;
            add(p, &res.acc, &res.pot);
            return Ok(());
        }
        use crate::gravity::combined::{fmm_gravity_of_union, Bodies};
        let kinds = [
            Bodies {
                pos: &p.pos,
                mass: &p.mass,
                eps: (0..p.len()).map(gas_eps).collect(),
            },
            Bodies {
                pos: &c.pos,
                mass: &c.mass,
                eps: vec![g.collisionless_softening; c.len()],
            },
        ];
        let (cfg, boundary) = (&self.config, self.boundary);
        let fields = fmm_gravity_of_union(&kinds, cfg.leaf_size, cfg.split, boundary, &g.params)?;
        add(p, &fields[0].acc, &fields[0].pot);
        c.acc = vec![[0.0; 3]; c.len()];
        add(c, &fields[1].acc, &fields[1].pot);
        Ok(())
    }

    /// Tree build plus [`Self::compute_forces_on_tree`].
    pub fn compute_forces(&mut self) -> Result<Vec<usize>, SimError> {
        let order = self.rebuild_tree();
        self.compute_forces_on_tree()?;
        Ok(order)
    }
}

/// The density pass's results of each rank's targets to all ranks: what the EOS, the force
/// pass and the time steps read of the neighbours.
fn exchange_density(
    d: &mut Domains,
    ranges: &[Range<usize>],
    active: Option<&ActiveSet>,
    p: &mut Particles,
    dphi_dh: Option<&mut Vec<f64>>,
) {
    let sums = dphi_dh.as_deref().map(Vec::as_slice);
    let width = 6 + sums.is_some() as usize;
    let mine = d.pack(ranges, active, |i, buf| {
        buf.extend([p.h[i], p.rho[i], p.omega[i], p.div_v[i], p.curl_v[i]]);
        buf.push(p.n_neighbours[i] as f64);
        if let Some(s) = sums {
            buf.push(s[i]);
        }
    });
    let mut sums = dphi_dh;
    d.exchange(ranges, active, width, mine, |i, v| {
        (p.h[i], p.rho[i], p.omega[i]) = (v[0], v[1], v[2]);
        (p.div_v[i], p.curl_v[i]) = (v[3], v[4]);
        p.n_neighbours[i] = v[5] as u32;
        if let Some(s) = sums.as_deref_mut() {
            s[i] = v[6];
        }
    });
}

/// The force passes' results of each rank's targets to all ranks: with gravity the
/// potential, and with the block scheme the neighbour step rates of its limiter.
fn exchange_forces(
    d: &mut Domains,
    ranges: &[Range<usize>],
    active: Option<&ActiveSet>,
    p: &mut Particles,
    rate_nb: &mut [f64],
    (with_pot, with_rate): (bool, bool),
) {
    let width = 5 + with_pot as usize + with_rate as usize;
    let mine = d.pack(ranges, active, |i, buf| {
        buf.extend(p.acc[i]);
        buf.extend([p.du_dt[i], p.v_sig[i]]);
        if with_pot {
            buf.push(p.pot[i]);
        }
        if with_rate {
            buf.push(rate_nb[i]);
        }
    });
    d.exchange(ranges, active, width, mine, |i, v| {
        p.acc[i] = [v[0], v[1], v[2]];
        (p.du_dt[i], p.v_sig[i]) = (v[3], v[4]);
        let mut k = 5;
        if with_pot {
            p.pot[i] = v[k];
            k += 1;
        }
        if with_rate {
            rate_nb[i] = v[k];
        }
    });
}

/// The density report of all ranks' shares together, the same on every rank. Collective.
pub(crate) fn combine_reports(
    comm: &dyn Communicator,
    (r, c): (DensityReport, DensityCounts),
) -> DensityReport {
    let mine = [
        r.max_iterations as f64,
        r.unconverged as f64,
        r.h_limited as f64,
        r.researches as f64,
        r.min_neighbours as f64,
        r.max_neighbours as f64,
        c.solved as f64,
        c.neighbours as f64,
        c.iterations as f64,
    ];
    let parts: Vec<(DensityReport, DensityCounts)> = comm
        .all_gather(&mine)
        .chunks(mine.len())
        .map(|v| {
            let report = DensityReport {
                max_iterations: v[0] as usize,
                unconverged: v[1] as usize,
                h_limited: v[2] as usize,
                researches: v[3] as usize,
                min_neighbours: v[4] as u32,
                max_neighbours: v[5] as u32,
                ..Default::default()
            };
            let counts = DensityCounts {
                solved: v[6] as u64,
                neighbours: v[7] as u64,
                iterations: v[8] as u64,
            };
            (report, counts)
        })
        .collect();
    DensityReport::combine(&parts)
}

/// The adaptive softening's correction terms from the density pass's sums (None without
/// them). With the block scheme the `active` particles' terms go into its state, where the
/// inactive ones keep the term of their last pass, and None is returned.
pub(crate) fn fresh_corrections(
    p: &Particles,
    gravity: Option<GravityConfig>,
    sums: Option<Vec<f64>>,
    active: Option<&ActiveSet>,
    blocks: &mut Option<&mut BlockState>,
) -> Option<Vec<f64>> {
    let fresh = match (gravity, sums) {
        (Some(g), Some(sum)) => Some(crate::gravity::adaptive::correction_from_sums(
            p, g.params.g, &sum,
        )),
        _ => None,
    };
    match (active, blocks.as_deref_mut()) {
        (Some(set), Some(b)) => {
            for (i, zi) in fresh.into_iter().flatten().enumerate() {
                if set.mask[i] {
                    b.zeta[i] = zi;
                }
            }
            None
        }
        _ => fresh,
    }
}

/// The time-dependent viscosity switch's alpha of the `active` particles (all if None),
/// advanced over the step that ends here (`span`; with the block scheme `blocks`, each
/// particle's own step) from `div_old`, the previous pass's div v. Each particle from its
/// own fields only: the same bits for any thread count.
pub(crate) fn advance_switch(
    p: &mut Particles,
    sw: crate::hydro::viscosity::CullenDehnen,
    div_old: &[f64],
    active: Option<&ActiveSet>,
    span: StepSpan,
    blocks: Option<&BlockState>,
) {
    let (sound_speed, h, div_v, curl_v) = (&p.sound_speed, &p.h, &p.div_v, &p.curl_v);
    p.alpha
        .par_iter_mut()
        .enumerate()
        .with_min_len(crate::particles::PAR_MIN_LEN)
        .for_each(|(i, a)| {
            if active.is_some_and(|set| !set.mask[i]) {
                return;
            }
            let dt_i = match (span, blocks) {
                (StepSpan::All(dt), _) => dt,
                (StepSpan::Own, Some(b)) => b.step_dt(b.bin[i]),
                (StepSpan::Own, None) | (StepSpan::None, _) => return,
            };
            let (c, h) = (sound_speed[i], h[i]);
            *a = sw.update(*a, div_old[i], div_v[i], curl_v[i], c, h, dt_i);
        });
}

/// With an external pressure, the term added to each particle's `P / rho^2` in the
/// momentum equation: the adaptive softening's correction `zeta` (if given) less `P_ext /
/// rho^2` (the momentum equation takes `P - P_ext`). None without one: the term is `zeta`.
pub(crate) fn pressure_terms(p: &Particles, zeta: Option<&[f64]>, p_ext: f64) -> Option<Vec<f64>> {
    (p_ext != 0.0).then(|| {
        (0..p.len())
            .into_par_iter()
            .map(|i| zeta.map_or(0.0, |z| z[i]) - p_ext / (p.rho[i] * p.rho[i]))
            .collect()
    })
}
