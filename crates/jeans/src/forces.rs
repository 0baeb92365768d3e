//! The force stage of a step: density and smoothing lengths, the equation of state, the
//! hydrodynamic forces and self-gravity, for all particles or the active ones of individual
//! time steps, on the tree of the current positions.

use crate::hydro::{apply_eos, compute_density_active, compute_hydro_forces_active, ActiveForces};
use crate::integrate::blocks::BlockState;
use crate::kernel::with_kernel;
use crate::sim::{GravityConfig, SimError, Simulation};
use crate::tree::ActiveSet;
use crate::Particles;
use rayon::prelude::*;
use std::time::Instant;

/// The step that a force pass ends, for what evolves over it (the viscosity switch's alpha).
#[derive(Clone, Copy, Debug, PartialEq)]
pub(crate) enum StepSpan {
    /// No step: the first pass, or a pass again at the same time (after sink events).
    None,
    /// One global step of this length.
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
        let (active, mut blocks) = match blocks {
            Some((set, b)) => (Some(set), Some(b)),
            None => (None, None),
        };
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
        self.last_density = with_kernel!(
            cfg.kernel,
            K,
            compute_density_active::<K>(
                &self.tree,
                &mut self.particles,
                &cfg.density,
                active,
                dphi_dh.as_mut()
            )
        );
        self.tree.update_h_max(&self.particles.h);
        apply_eos(&mut self.particles, &cfg.eos);
        if let (Some(sw), Some(div_old)) = (switch, div_old) {
            let (p, b) = (&mut self.particles, blocks.as_deref());
            // Each particle from its own fields only: the same bits for any thread count.
            p.alpha
                .par_iter_mut()
                .enumerate()
                .with_min_len(crate::particles::PAR_MIN_LEN)
                .for_each(|(i, a)| {
                    if active.is_some_and(|set| !set.mask[i]) {
                        return;
                    }
                    let dt_i = match (span, b) {
                        (StepSpan::All(dt), _) => dt,
                        (StepSpan::Own, Some(b)) => b.step_dt(b.bin[i]),
                        (StepSpan::Own, None) | (StepSpan::None, _) => return,
                    };
                    let (c, h) = (p.sound_speed[i], p.h[i]);
                    *a = sw.update(*a, div_old[i], p.div_v[i], p.curl_v[i], c, h, dt_i);
                });
        }
        let mut fresh = match (self.gravity, dphi_dh) {
            (Some(g), Some(sum)) => Some(crate::gravity::adaptive::correction_from_sums(
                &self.particles,
                g.params.g,
                &sum,
            )),
            _ => None,
        };
        if let (Some(set), Some(b)) = (active, blocks.as_deref_mut()) {
            // Inactive particles keep the term of their last pass.
            for (i, zi) in fresh.take().into_iter().flatten().enumerate() {
                if set.mask[i] {
                    b.zeta[i] = zi;
                }
            }
        }
        let zeta: Option<&[f64]> = match (blocks.as_deref(), self.gravity) {
            (Some(b), Some(g)) if g.adaptive_softening => Some(&b.zeta),
            _ => fresh.as_deref(),
        };
        // P - P_ext in the momentum equation: -P_ext / rho^2 beside P / rho^2.
        let bounded: Option<Vec<f64>> = (cfg.external_pressure != 0.0).then(|| {
            let (p, p_ext) = (&self.particles, cfg.external_pressure);
            (0..p.len())
                .into_par_iter()
                .map(|i| zeta.map_or(0.0, |z| z[i]) - p_ext / (p.rho[i] * p.rho[i]))
                .collect()
        });
        let extra = bounded.as_deref().or(zeta);
        let t1 = Instant::now();
        self.timers.density += t1 - t0;
        let rate: Vec<f64> = match blocks.as_deref() {
            Some(b) => b.bin.iter().map(|&k| 1.0 / b.step_dt(k)).collect(),
            None => Vec::new(),
        };
        let forces = active.map(|set| ActiveForces { set, rate: &rate });
        let rate_nb = with_kernel!(
            cfg.kernel,
            K,
            compute_hydro_forces_active::<K>(
                &self.tree,
                &mut self.particles,
                cfg.viscosity.as_ref(),
                extra,
                forces.as_ref(),
            )
        );
        if let (Some(set), Some(b)) = (active, blocks) {
            for (i, r) in rate_nb.into_iter().enumerate() {
                if set.mask[i] {
                    b.rate_neighbours[i] = r;
                }
            }
        }
        let t2 = Instant::now();
        self.timers.force += t2 - t1;
        if let Some(g) = self.gravity {
            let solved = self
                .compute_gravity(&g, active)
                .and_then(|()| self.compute_sink_gravity(&g, active));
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
        let p = &self.particles;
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
        use crate::gravity::fmm::{fmm_gravity, fmm_gravity_active};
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
        if let Some(set) = active {
            let eps: Vec<f64> = (0..p.len()).map(gas_eps).collect();
            let (tree, params) = (&self.tree, &g.params);
            let res = fmm_gravity_active(tree, &p.pos, &p.mass, &eps, params, &set.mask)?;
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
            let eps: Vec<f64> = (0..p.len()).map(gas_eps).collect();
            let res = fmm_gravity(&self.tree, &p.pos, &p.mass, &eps, &g.params)?;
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
