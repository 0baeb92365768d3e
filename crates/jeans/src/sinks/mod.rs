//! Sink particles (Bate, Bonnell & Price 1995, MNRAS 277, 362, "BBP95"; creation criteria
//! also after Federrath et al. 2010, ApJ 713, 269, sec. 2.2): point masses that replace gas
//! which has collapsed beyond what the SPH resolution can follow, and then accrete the gas
//! that falls into them.
//!
//! This module holds the pieces a time step calls, as pure functions over the gas
//! [`Particles`] (tree order), its [`Tree`](crate::tree::Tree) and a [`Sinks`] set:
//!
//! * [`creation`]: the checks of a gas particle denser than `rho_create` and its
//!   neighbours within `r_acc`, and the greedy, thread-count-independent acceptance of
//!   competing candidates; [`remove_gas`] takes the merged gas out.
//! * [`accretion`]: gas within `r_acc` of a sink, unconditionally inside `f_acc r_acc`,
//!   otherwise if bound with less angular momentum than a circular orbit at `r_acc`
//!   (BBP95 sec. 2.3); mass, momentum and angular momentum (orbital plus spin) conserved.
//! * [`gravity`]: sink-sink gravity by direct summation, and the sink-gas interaction by
//!   direct summation (the reference, and the cheaper method for a few sinks) or through
//!   the FMM on the gas's tree ([`gravity::add_sink_gas_on`] picks).
//! * [`timestep`]: the sinks' step from encounters and from their acceleration.
//! * [`energy`]: the energy that events take out, from the bodies they change (the
//!   booking of individual time steps).
//! * [`sinks_budget`]: mass, energy, momentum and angular momentum (orbital plus spin).
//!
//! **Left to the driver** (`Simulation`): calling creation and accretion after a force pass
//! at a synchronised state (every criterion reads `rho`, `div_v`, `pot` and velocities of one
//! time; with block steps only gas at the end of its step takes part, and a candidate's
//! whole group must be, [`creation::CreationCheck::Synchronised`]); the sinks' gravity
//! ([`gravity::sink_sink_gravity`], [`gravity::add_sink_gas_on`], softening
//! [`SinkParams::softening`]); kicking and drifting the sinks in the KDK leapfrog
//! ([`Sinks::kick`], [`Sinks::drift`]) with the step of [`timestep::sink_timestep`]; and
//! booking the [`accretion::AccretionReport`]'s removed energies in the budget.

use crate::diagnostics::{Budget, Neumaier};
use crate::Particles;

pub mod accretion;
pub mod creation;
pub mod energy;
pub mod gravity;
pub mod step;
pub mod timestep;

/// One sink's values, to [`Sinks::push`] or from [`Sinks::get`].
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Sink {
    pub id: u64,
    pub pos: [f64; 3],
    pub vel: [f64; 3],
    pub mass: f64,
    /// Accretion radius r_acc.
    pub r_acc: f64,
    /// Angular momentum about the sink's own position (the merged gas's internal angular
    /// momentum, BBP95 sec. 2.3): `sum m (x - x_s) x (v - v_s)` of everything it swallowed.
    pub spin: [f64; 3],
    /// Gas mass taken in, the group it formed from included (a sink set up in the initial
    /// conditions starts at 0).
    pub accreted_mass: f64,
    pub formation_time: f64,
    pub acc: [f64; 3],
    pub pot: f64,
}

/// Sink particles, struct of arrays like [`Particles`].
#[derive(Clone, Debug, Default, PartialEq)]
pub struct Sinks {
    pub id: Vec<u64>,
    pub pos: Vec<[f64; 3]>,
    pub vel: Vec<[f64; 3]>,
    pub mass: Vec<f64>,
    pub r_acc: Vec<f64>,
    pub spin: Vec<[f64; 3]>,
    pub accreted_mass: Vec<f64>,
    pub formation_time: Vec<f64>,
    /// Total acceleration (gas and sinks).
    pub acc: Vec<[f64; 3]>,
    /// Gravitational potential at the sink (gas and other sinks).
    pub pot: Vec<f64>,
}

impl Sinks {
    /// `n` sinks with every field zeroed and ids 0..n.
    pub fn with_len(n: usize) -> Self {
        Sinks {
            id: (0..n as u64).collect(),
            pos: vec![[0.0; 3]; n],
            vel: vec![[0.0; 3]; n],
            mass: vec![0.0; n],
            r_acc: vec![0.0; n],
            spin: vec![[0.0; 3]; n],
            accreted_mass: vec![0.0; n],
            formation_time: vec![0.0; n],
            acc: vec![[0.0; 3]; n],
            pot: vec![0.0; n],
        }
    }

    pub fn len(&self) -> usize {
        self.pos.len()
    }

    pub fn is_empty(&self) -> bool {
        self.pos.is_empty()
    }

    pub fn push(&mut self, s: Sink) {
        self.id.push(s.id);
        self.pos.push(s.pos);
        self.vel.push(s.vel);
        self.mass.push(s.mass);
        self.r_acc.push(s.r_acc);
        self.spin.push(s.spin);
        self.accreted_mass.push(s.accreted_mass);
        self.formation_time.push(s.formation_time);
        self.acc.push(s.acc);
        self.pot.push(s.pot);
    }

    pub fn get(&self, i: usize) -> Sink {
        Sink {
            id: self.id[i],
            pos: self.pos[i],
            vel: self.vel[i],
            mass: self.mass[i],
            r_acc: self.r_acc[i],
            spin: self.spin[i],
            accreted_mass: self.accreted_mass[i],
            formation_time: self.formation_time[i],
            acc: self.acc[i],
            pot: self.pot[i],
        }
    }

    /// The id a new sink gets: one past the largest (0 for none).
    pub fn next_id(&self) -> u64 {
        self.id.iter().max().map_or(0, |&m| m + 1)
    }

    /// Indices in increasing id (the fixed order in which accretion processes the sinks).
    pub fn id_order(&self) -> Vec<usize> {
        let mut o: Vec<usize> = (0..self.len()).collect();
        o.sort_by_key(|&i| (self.id[i], i));
        o
    }

    /// Zeroes `acc` and `pot` before a force pass adds to them.
    pub fn clear_forces(&mut self) {
        self.acc.iter_mut().for_each(|a| *a = [0.0; 3]);
        self.pot.iter_mut().for_each(|p| *p = 0.0);
    }

    /// A kick `v += dt a` (the half kicks of KDK take `dt / 2`).
    pub fn kick(&mut self, dt: f64) {
        for (v, a) in self.vel.iter_mut().zip(&self.acc) {
            for k in 0..3 {
                v[k] += dt * a[k];
            }
        }
    }

    /// A drift `x += dt v`.
    pub fn drift(&mut self, dt: f64) {
        for (x, v) in self.pos.iter_mut().zip(&self.vel) {
            for k in 0..3 {
                x[k] += dt * v[k];
            }
        }
    }
}

/// Sink creation and accretion parameters.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct SinkParams {
    /// Gas denser than this is a creation candidate.
    pub rho_create: f64,
    /// Accretion radius of new sinks; a candidate's group is the gas within it.
    pub r_acc: f64,
    /// No new sink within this distance of an existing one (and never inside an existing
    /// sink's `r_acc`). `None`: `r_acc`. (PHANTOM warns below `2 r_acc`.)
    pub r_crit: Option<f64>,
    /// Gas inside `f_acc r_acc` is accreted without checks. 0.8: PHANTOM's default
    /// (`f_acc` in its ptmass.F90, which also allows (0, 1]).
    pub f_acc: f64,
    /// Plummer-equivalent softening of the sink-gas interaction (Wendland C2 kernel of support
    /// `3 eps`, [`crate::gravity::softening`]); 0: Newtonian (PHANTOM's default
    /// `h_soft_sinkgas = 0`). A pair takes the mean of the sink's and the gas particle's
    /// kernels, as every pair of the FMM does.
    pub softening: f64,
    /// The same between sinks; may be 0 (PHANTOM's default `h_soft_sinksink = 0`).
    pub sink_sink_softening: f64,
}

impl SinkParams {
    /// `rho_create` and `r_acc` with the defaults: `r_crit = r_acc`, `f_acc = 0.8`, no
    /// softening.
    pub fn new(rho_create: f64, r_acc: f64) -> Self {
        SinkParams {
            rho_create,
            r_acc,
            r_crit: None,
            f_acc: 0.8,
            softening: 0.0,
            sink_sink_softening: 0.0,
        }
    }

    /// The exclusion radius about existing sinks.
    pub fn r_crit(&self) -> f64 {
        self.r_crit.unwrap_or(self.r_acc)
    }

    /// Refuses values that cannot run, in one line naming the field and its value.
    /// `initial_max_density`: the densest gas of the initial conditions; `rho_create` must
    /// exceed it, or sinks would replace the initial conditions at the first step.
    pub fn validate(&self, initial_max_density: f64) -> Result<(), String> {
        let finite_positive = |name: &str, v: f64| {
            if v.is_finite() && v > 0.0 {
                Ok(())
            } else {
                Err(format!("sinks: {name} = {v} must be finite and positive"))
            }
        };
        let finite_non_negative = |name: &str, v: f64| {
            if v.is_finite() && v >= 0.0 {
                Ok(())
            } else {
                Err(format!("sinks: {name} = {v} must be finite and >= 0"))
            }
        };
        finite_positive("rho_create", self.rho_create)?;
        finite_positive("r_acc", self.r_acc)?;
        if let Some(r) = self.r_crit {
            finite_non_negative("r_crit", r)?;
        }
        if !(self.f_acc > 0.0 && self.f_acc <= 1.0) {
            return Err(format!("sinks: f_acc = {} must be in (0, 1]", self.f_acc));
        }
        finite_non_negative("softening", self.softening)?;
        finite_non_negative("sink_sink_softening", self.sink_sink_softening)?;
        if !(self.rho_create > initial_max_density) {
            return Err(format!(
                "sinks: rho_create = {} must exceed the initial maximum gas density {} (sinks would form at once)",
                self.rho_create, initial_max_density
            ));
        }
        Ok(())
    }
}

/// Removes the gas particles at `indices` (any order, repeats allowed, out-of-range ones
/// ignored), keeping the relative order of the rest. Returns the old index of each kept
/// particle in its new place, for the driver's own per-particle arrays (block state); the
/// tree is stale afterwards and must be rebuilt.
pub fn remove_gas(p: &mut Particles, indices: &[usize]) -> Vec<usize> {
    let n = p.len();
    let mut keep = vec![true; n];
    for &i in indices {
        if i < n {
            keep[i] = false;
        }
    }
    let kept: Vec<usize> = (0..n).filter(|&i| keep[i]).collect();
    if kept.len() == n {
        return kept;
    }
    fn compact<T: Copy>(v: &mut Vec<T>, keep: &[bool]) {
        let mut k = 0;
        v.retain(|_| {
            k += 1;
            keep[k - 1]
        });
    }
    // Destructured without `..`: a field added to Particles fails to compile here rather
    // than being left at the old length.
    let Particles {
        id,
        pos,
        vel,
        mass,
        h,
        u,
        acc,
        du_dt,
        rho,
        pressure,
        sound_speed,
        omega,
        div_v,
        curl_v,
        v_sig,
        n_neighbours,
        pot,
        alpha,
    } = p;
    compact(id, &keep);
    compact(pos, &keep);
    compact(vel, &keep);
    compact(mass, &keep);
    compact(h, &keep);
    compact(u, &keep);
    compact(acc, &keep);
    compact(du_dt, &keep);
    compact(rho, &keep);
    compact(pressure, &keep);
    compact(sound_speed, &keep);
    compact(omega, &keep);
    compact(div_v, &keep);
    compact(curl_v, &keep);
    compact(v_sig, &keep);
    compact(n_neighbours, &keep);
    compact(pot, &keep);
    compact(alpha, &keep);
    kept
}

/// The sinks' totals: mass, kinetic energy `1/2 M v^2`, momentum, angular momentum about
/// the origin `M x x v + spin` (orbital plus spin), potential energy `1/2 sum M pot` (as
/// [`Budget::of`] for the gas, so that gas plus sinks with `pot` from one force pass count
/// every pair once), compensated sums. Thermal energy is 0: a sink keeps none (the thermal
/// energy of accreted gas is reported by [`accretion::accrete`]). The angular-momentum scale
/// is `sum (M |x x v| + |spin|)`.
pub fn sinks_budget(s: &Sinks) -> Budget {
    let mut t = [Neumaier::default(); 11];
    for i in 0..s.len() {
        let (m, x, v, sp) = (s.mass[i], s.pos[i], s.vel[i], s.spin[i]);
        let v2 = dot(v, v);
        let l = cross(x, v);
        let ml = [m * l[0], m * l[1], m * l[2]];
        let vals = [
            m,
            0.5 * m * v2,
            m * v[0],
            m * v[1],
            m * v[2],
            ml[0],
            ml[1],
            ml[2],
            m * v2.sqrt(),
            dot(ml, ml).sqrt() + dot(sp, sp).sqrt(),
            0.5 * m * s.pot[i],
        ];
        for (a, v) in t.iter_mut().zip(vals) {
            a.add(v);
        }
        // The spin as terms of their own: no rounding of orbital + spin before the sum.
        for k in 0..3 {
            t[5 + k].add(sp[k]);
        }
    }
    let t = t.map(|a| a.total());
    Budget {
        mass: t[0],
        kinetic: t[1],
        thermal: 0.0,
        potential: t[10],
        radiated: 0.0,
        external: 0.0,
        accreted: 0.0,
        momentum: [t[2], t[3], t[4]],
        angular_momentum: [t[5], t[6], t[7]],
        momentum_scale: t[8],
        angular_momentum_scale: t[9],
    }
}

#[inline(always)]
pub(crate) fn dot(a: [f64; 3], b: [f64; 3]) -> f64 {
    a[0] * b[0] + a[1] * b[1] + a[2] * b[2]
}

#[inline(always)]
pub(crate) fn cross(a: [f64; 3], b: [f64; 3]) -> [f64; 3] {
    [
        a[1] * b[2] - a[2] * b[1],
        a[2] * b[0] - a[0] * b[2],
        a[0] * b[1] - a[1] * b[0],
    ]
}

#[inline(always)]
pub(crate) fn sub(a: [f64; 3], b: [f64; 3]) -> [f64; 3] {
    [a[0] - b[0], a[1] - b[1], a[2] - b[2]]
}

/// Three compensated sums.
#[derive(Clone, Copy, Default)]
pub(crate) struct Sum3([Neumaier; 3]);

impl Sum3 {
    #[inline(always)]
    pub(crate) fn add(&mut self, s: f64, v: [f64; 3]) {
        for k in 0..3 {
            self.0[k].add(s * v[k]);
        }
    }
    pub(crate) fn total(&self) -> [f64; 3] {
        [self.0[0].total(), self.0[1].total(), self.0[2].total()]
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn sample_params() -> SinkParams {
        SinkParams::new(100.0, 0.1)
    }

    #[test]
    fn validate_names_the_field() {
        assert_eq!(sample_params().validate(10.0), Ok(()));
        let bad = |f: fn(&mut SinkParams), want: &str| {
            let mut p = sample_params();
            f(&mut p);
            let e = p.validate(10.0).unwrap_err();
            assert_eq!(e, want);
        };
        bad(
            |p| p.r_acc = -1.0,
            "sinks: r_acc = -1 must be finite and positive",
        );
        bad(
            |p| p.r_acc = f64::NAN,
            "sinks: r_acc = NaN must be finite and positive",
        );
        bad(
            |p| p.r_crit = Some(-0.5),
            "sinks: r_crit = -0.5 must be finite and >= 0",
        );
        bad(|p| p.f_acc = 0.0, "sinks: f_acc = 0 must be in (0, 1]");
        bad(|p| p.f_acc = 1.5, "sinks: f_acc = 1.5 must be in (0, 1]");
        bad(
            |p| p.f_acc = f64::NAN,
            "sinks: f_acc = NaN must be in (0, 1]",
        );
        bad(
            |p| p.softening = f64::INFINITY,
            "sinks: softening = inf must be finite and >= 0",
        );
        bad(
            |p| p.sink_sink_softening = -1e-3,
            "sinks: sink_sink_softening = -0.001 must be finite and >= 0",
        );
        bad(
            |p| p.rho_create = 0.0,
            "sinks: rho_create = 0 must be finite and positive",
        );
        bad(
            |p| p.rho_create = 5.0,
            "sinks: rho_create = 5 must exceed the initial maximum gas density 10 (sinks would form at once)",
        );
        // f_acc = 1 and r_crit = 0 are allowed; NaN initial density is refused.
        let mut p = sample_params();
        p.f_acc = 1.0;
        p.r_crit = Some(0.0);
        assert_eq!(p.validate(10.0), Ok(()));
        assert!(p.validate(f64::NAN).is_err());
        assert_eq!(sample_params().r_crit(), 0.1);
    }

    #[test]
    fn remove_gas_keeps_order() {
        let mut p = Particles::with_len(7);
        for i in 0..7 {
            p.mass[i] = i as f64;
            p.pos[i] = [i as f64, 0.0, 0.0];
            p.pot[i] = -(i as f64);
        }
        let kept = remove_gas(&mut p, &[5, 1, 5, 99, 3]);
        assert_eq!(kept, vec![0, 2, 4, 6]);
        assert_eq!(p.id, vec![0, 2, 4, 6]);
        assert_eq!(p.mass, vec![0.0, 2.0, 4.0, 6.0]);
        assert_eq!(p.pot, vec![0.0, -2.0, -4.0, -6.0]);
        assert_eq!(p.n_neighbours.len(), 4);
        assert_eq!(p.omega.len(), 4);
        assert_eq!(remove_gas(&mut p, &[]), vec![0, 1, 2, 3]);
        assert_eq!(p.len(), 4);
    }

    #[test]
    fn push_get_and_order() {
        let mut s = Sinks::default();
        assert!(s.is_empty());
        assert_eq!(s.next_id(), 0);
        let mut a = Sinks::with_len(1).get(0);
        a.id = 7;
        a.mass = 2.0;
        s.push(a);
        a.id = 3;
        s.push(a);
        assert_eq!(s.len(), 2);
        assert_eq!(s.get(0).id, 7);
        assert_eq!(s.next_id(), 8);
        assert_eq!(s.id_order(), vec![1, 0]);
    }

    /// The budget of a sink set is that of the same bodies as gas particles (Budget::of)
    /// plus the spins in the angular momentum; exact here (one term per sum, same products).
    #[test]
    fn budget_adds_spin() {
        let mut s = Sinks::with_len(2);
        s.mass = vec![1.5, 0.5];
        s.pos = vec![[1.0, 0.0, 0.0], [-1.0, 2.0, 0.5]];
        s.vel = vec![[0.0, 1.0, 0.0], [0.3, -0.2, 0.1]];
        s.spin = vec![[0.0, 0.0, 0.25], [0.1, 0.0, 0.0]];
        s.pot = vec![-0.4, -1.2];
        let b = sinks_budget(&s);
        let mut p = Particles::from_state(s.pos.clone(), s.vel.clone(), s.mass.clone());
        p.pot = s.pot.clone();
        let g = Budget::of(&p);
        assert_eq!(b.mass, g.mass);
        assert_eq!(b.kinetic, g.kinetic);
        assert_eq!(b.momentum, g.momentum);
        assert_eq!(b.potential, g.potential);
        let want = [
            g.angular_momentum[0] + 0.1,
            g.angular_momentum[1],
            g.angular_momentum[2] + 0.25,
        ];
        for k in 0..3 {
            assert!((b.angular_momentum[k] - want[k]).abs() <= 1e-16 * 4.0);
        }
        assert_eq!(b.thermal, 0.0);
    }
}
