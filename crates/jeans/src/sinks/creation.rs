//! Sink creation: which dense gas becomes a sink (BBP95 sec. 2.2; Federrath et al. 2010,
//! sec. 2.2; PHANTOM's `ptmass_create` in src/main/ptmass.F90 for the details).
//!
//! A gas particle `a` with `rho_a > rho_create` is a candidate; its *group* is every gas
//! particle within `r_acc` of it (itself included). It becomes a sink if every check holds
//! ([`CreationCheck`], in this order):
//!
//! * [`NearSink`](CreationCheck::NearSink): no existing sink within `max(r_crit, r_acc_s)`
//!   (Federrath et al. 2010; PHANTOM's `r_crit`). When this fails the group checks are not
//!   evaluated (the dense gas around a sink would otherwise cost `O(n_group^2)` each step).
//! * [`Resolved`](CreationCheck::Resolved): the candidate's kernel fits inside the
//!   accretion radius, `2 h_a <= r_acc` (PHANTOM's check "2h < h_acc"), so that the group
//!   holds at least a kernel's worth of neighbours.
//! * [`Converging`](CreationCheck::Converging): `div v_a < 0` (BBP95; Federrath et al.).
//!   On the candidate only, as PHANTOM; the group's flow enters through the energies.
//! * [`Synchronised`](CreationCheck::Synchronised): with individual time steps, every
//!   member of the group is at the end of its step, so that the sink takes velocities of
//!   one time (the candidate itself must be; a group with a member mid-step waits for a
//!   tick where all are, which comes: the neighbour limiter keeps their bins close).
//! * [`PotentialMinimum`](CreationCheck::PotentialMinimum): `pot_a <= pot_b` for every `b`
//!   of the group, a tie lost to the lower id (Federrath et al. 2010; PHANTOM).
//! * [`Thermal`](CreationCheck::Thermal): `alpha_th = E_th / |E_grav| <= 1/2` (BBP95
//!   eq. 2.9).
//! * [`ThermalRotational`](CreationCheck::ThermalRotational): `alpha_th + alpha_rot <= 1`,
//!   `alpha_rot = E_rot / |E_grav|` (BBP95 eq. 2.10).
//! * [`Bound`](CreationCheck::Bound): `E_th + E_kin + E_grav < 0` (BBP95; Federrath et al.).
//!
//! The group's energies ([`GroupEnergies`]), relative to its centre of mass `R` and mean
//! velocity `V`, with `q = x - R`, `w = v - V`:
//!
//! * `E_kin = sum m |w|^2 / 2` (PHANTOM takes velocities relative to the candidate, which
//!   adds the candidate's motion in the group's frame; the centre of mass frame counts only
//!   motion that a sink at rest in that frame would have to absorb);
//! * `E_th = sum m u`, with `u` from [`EquationOfState::internal_energy`]: the evolved `u`
//!   of an ideal gas, and `3/2 P / rho` (`3/2 c_s^2` isothermal) otherwise, PHANTOM's
//!   choice for the isothermal equation of state;
//! * `E_grav`: the group's own gravitational energy, the direct sum over its pairs
//!   `sum_{j<k} G m_j m_k phi(r_jk)` with the gas softening of each particle (the
//!   Wendland C2 pair rule of [`crate::gravity::softening`]), no self-energy terms
//!   (PHANTOM adds each particle's softened self-energy; a point's self-energy is not
//!   binding), `O(n_group^2)`, ~60-100 members;
//! * `E_rot = L . I^-1 L / 2` ([`rotational_energy`]), `L = sum m q x w`, `I` the inertia
//!   tensor about the centre of mass: the energy of the solid-body rotation that carries the
//!   group's angular momentum, exact for solid-body rotation about any axis and small for
//!   random motion (PHANTOM sums `m (q x w)_k^2 / q_perp,k^2` per axis and takes the norm of
//!   the three, relative to the candidate, which counts random motion as rotation). It is
//!   the least kinetic energy of any motion with that `L`, so `E_rot <= E_kin`, and failing
//!   `ThermalRotational` implies failing `Bound`: the check is kept as BBP95's diagnostic.
//!
//! Competing candidates: those passing every check are taken by decreasing density (ties by
//! increasing id) and accepted greedily; one is dropped if it lies within
//! `max(r_crit, r_acc)` of a sink accepted before it, or its group shares a member with an
//! accepted group. The checks run in parallel, the acceptance serially in that fixed order:
//! the result does not depend on the thread count.
//!
//! The new sink takes the group's mass, momentum (velocity = momentum / mass), centre of mass
//! and angular momentum about the centre of mass (its spin); `acc` and `pot` are the
//! group's mass-weighted means until the next force pass.

use rayon::prelude::*;

use super::{cross, dot, sub, Sink, SinkParams, Sinks, Sum3};
use crate::boundary::Boundary;
use crate::diagnostics::Neumaier;
use crate::gravity::softening::pair_potential_and_force;
use crate::hydro::EquationOfState;
use crate::kernel::SUPPORT;
use crate::neighbours::ranges_within;
use crate::tree::Tree;
use crate::Particles;

/// The creation checks, in the order they are evaluated (see the module doc).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum CreationCheck {
    NearSink,
    Resolved,
    Converging,
    Synchronised,
    PotentialMinimum,
    Thermal,
    ThermalRotational,
    Bound,
}

impl CreationCheck {
    pub fn describe(self) -> &'static str {
        match self {
            CreationCheck::NearSink => "an existing sink within r_crit (or its r_acc)",
            CreationCheck::Resolved => "kernel support 2h larger than r_acc",
            CreationCheck::Converging => "not converging (div v >= 0)",
            CreationCheck::Synchronised => "a group member is mid-step (individual time steps)",
            CreationCheck::PotentialMinimum => "not the potential minimum of its group",
            CreationCheck::Thermal => "too hot: alpha_th > 1/2",
            CreationCheck::ThermalRotational => "alpha_th + alpha_rot > 1",
            CreationCheck::Bound => "unbound: E_th + E_kin + E_grav >= 0",
        }
    }
}

impl std::fmt::Display for CreationCheck {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.describe())
    }
}

/// The energies and totals of a candidate's group (module doc).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct GroupEnergies {
    pub members: usize,
    pub mass: f64,
    /// Centre of mass (wrapped into a periodic box).
    pub com: [f64; 3],
    /// Momentum / mass.
    pub vel: [f64; 3],
    /// Angular momentum about the centre of mass.
    pub spin: [f64; 3],
    pub e_kin: f64,
    pub e_th: f64,
    /// Negative.
    pub e_grav: f64,
    pub e_rot: f64,
}

impl GroupEnergies {
    pub fn alpha_th(&self) -> f64 {
        self.e_th / self.e_grav.abs()
    }
    pub fn alpha_rot(&self) -> f64 {
        self.e_rot / self.e_grav.abs()
    }
    /// `E_th + E_kin + E_grav`.
    pub fn total(&self) -> f64 {
        self.e_th + self.e_kin + self.e_grav
    }
}

/// What became of a candidate.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Outcome {
    /// It formed the sink of this id.
    Created { sink_id: u64 },
    /// A check failed (see [`CandidateReport::failed`]).
    Refused,
    /// It passed every check but lost to the accepted candidate of this gas id (denser, or
    /// as dense with a lower id): too close, or sharing group members.
    Dropped { by: u64 },
}

/// One candidate's checks.
#[derive(Clone, Debug, PartialEq)]
pub struct CandidateReport {
    /// Tree-order index and id of the gas particle.
    pub index: usize,
    pub id: u64,
    pub rho: f64,
    /// The checks that failed, in evaluation order (empty: all passed).
    pub failed: Vec<CreationCheck>,
    /// `None` when `NearSink` failed (the group was not examined).
    pub energies: Option<GroupEnergies>,
    pub outcome: Outcome,
}

/// The result of [`create_sinks`].
#[derive(Clone, Debug, PartialEq)]
pub struct Creation {
    /// New sinks in order of acceptance, each with the ID of the gas particle it formed on.
    pub sinks: Vec<Sink>,
    /// Gas indices that went into them, increasing (for [`super::remove_gas`]).
    pub remove: Vec<usize>,
    /// Every candidate, in increasing gas index.
    pub candidates: Vec<CandidateReport>,
}

impl Creation {
    /// The report of the candidate at gas index `index`.
    pub fn report_of(&self, index: usize) -> Option<&CandidateReport> {
        self.candidates
            .binary_search_by_key(&index, |c| c.index)
            .ok()
            .map(|k| &self.candidates[k])
    }
}

/// Whether an existing sink lies within `max(r_crit, its r_acc)` of `x`.
pub fn near_sink(x: [f64; 3], sinks: &Sinks, r_crit: f64, boundary: &Boundary) -> bool {
    (0..sinks.len()).any(|s| {
        let d = boundary.separation(x, sinks.pos[s]);
        let r = r_crit.max(sinks.r_acc[s]);
        dot(d, d) < r * r
    })
}

/// `2 h <= r_acc` (kernel support [`SUPPORT`]` h`).
pub fn resolved(h: f64, r_acc: f64) -> bool {
    SUPPORT * h <= r_acc
}

/// `div v < 0`.
pub fn converging(div_v: f64) -> bool {
    div_v < 0.0
}

/// `pot[a] <= pot[b]` for every `b` of `group`, ties lost to a lower id.
pub fn potential_minimum(a: usize, group: &[usize], pot: &[f64], id: &[u64]) -> bool {
    group
        .iter()
        .all(|&b| b == a || pot[a] < pot[b] || (pot[a] == pot[b] && id[a] < id[b]))
}

/// `alpha_th <= 1/2` (BBP95 eq. 2.9); false for NaN.
pub fn thermal(alpha_th: f64) -> bool {
    alpha_th <= 0.5
}

/// `alpha_th + alpha_rot <= 1` (BBP95 eq. 2.10); false for NaN.
pub fn thermal_rotational(alpha_th: f64, alpha_rot: f64) -> bool {
    alpha_th + alpha_rot <= 1.0
}

/// `E_th + E_kin + E_grav < 0`; false for NaN.
pub fn bound(e: &GroupEnergies) -> bool {
    e.total() < 0.0
}

/// The gas within `r` of `x` (`|d| < r`), increasing index.
pub fn group_within(tree: &Tree, pos: &[[f64; 3]], x: [f64; 3], r: f64) -> Vec<usize> {
    let mut ranges = Vec::new();
    if pos.is_empty() {
        return Vec::new();
    }
    ranges_within(tree, &x, &x, r, &mut ranges);
    let mut out: Vec<usize> = ranges
        .into_iter()
        .flatten()
        .filter(|&i| {
            let d = tree.boundary.separation(pos[i], x);
            dot(d, d) < r * r
        })
        .collect();
    out.sort_unstable();
    out
}

/// The energies of `group` (module doc), positions taken relative to `origin` (the
/// candidate) so that a periodic group is contiguous and the sums are well conditioned.
pub fn group_energies(
    group: &[usize],
    gas: &Particles,
    gas_eps: &[f64],
    eos: &EquationOfState,
    boundary: &Boundary,
    origin: [f64; 3],
    g: f64,
) -> GroupEnergies {
    let rel: Vec<[f64; 3]> = group
        .iter()
        .map(|&j| boundary.separation(gas.pos[j], origin))
        .collect();
    let (mut m, mut e_th) = (Neumaier::default(), Neumaier::default());
    let (mut mr, mut mv) = (Sum3::default(), Sum3::default());
    for (k, &j) in group.iter().enumerate() {
        let mj = gas.mass[j];
        m.add(mj);
        mr.add(mj, rel[k]);
        mv.add(mj, gas.vel[j]);
        e_th.add(mj * eos.internal_energy(gas.rho[j], gas.u[j]));
    }
    let mass = m.total();
    let (mr, mv) = (mr.total(), mv.total());
    let r_cm = [mr[0] / mass, mr[1] / mass, mr[2] / mass];
    let v_cm = [mv[0] / mass, mv[1] / mass, mv[2] / mass];
    let (mut e_kin, mut lsum) = (Neumaier::default(), Sum3::default());
    let mut qs = Vec::with_capacity(group.len());
    for (k, &j) in group.iter().enumerate() {
        let mj = gas.mass[j];
        let q = sub(rel[k], r_cm);
        let w = sub(gas.vel[j], v_cm);
        e_kin.add(0.5 * mj * dot(w, w));
        lsum.add(mj, cross(q, w));
        qs.push(q);
    }
    let l = lsum.total();
    let e_rot = rotational_energy(l, group.iter().zip(&qs).map(|(&j, &q)| (gas.mass[j], q)));
    let mut e_grav = Neumaier::default();
    for (k, &j) in group.iter().enumerate() {
        for (kk, &b) in group.iter().enumerate().skip(k + 1) {
            let d = sub(rel[k], rel[kk]);
            let (phi, _) = pair_potential_and_force(dot(d, d), gas_eps[j], gas_eps[b]);
            e_grav.add(gas.mass[j] * gas.mass[b] * phi);
        }
    }
    GroupEnergies {
        members: group.len(),
        mass,
        com: boundary.wrap([
            origin[0] + r_cm[0],
            origin[1] + r_cm[1],
            origin[2] + r_cm[2],
        ]),
        vel: v_cm,
        spin: l,
        e_kin: e_kin.total(),
        e_th: e_th.total(),
        e_grav: g * e_grav.total(),
        e_rot,
    }
}

/// `E_rot = L . I^-1 L / 2`: the kinetic energy of the solid-body rotation `omega = I^-1 L`
/// that carries the angular momentum `L`, with the inertia tensor
/// `I = sum m (|q|^2 1 - q q^T)` of the `(m, q)` about the centre of mass; the least kinetic
/// energy any motion with that `L` has. A singular `I` (collinear points) falls back to
/// `|L|^2 / (2 I_n)` about the axis of `L`; 0 for `L = 0`.
pub fn rotational_energy(
    l: [f64; 3],
    masses_and_offsets: impl Iterator<Item = (f64, [f64; 3])>,
) -> f64 {
    let l2 = dot(l, l);
    if !(l2 > 0.0) {
        return 0.0;
    }
    // Upper triangle: xx, yy, zz, xy, xz, yz.
    let mut t = [Neumaier::default(); 6];
    for (m, q) in masses_and_offsets {
        let q2 = dot(q, q);
        let vals = [
            q2 - q[0] * q[0],
            q2 - q[1] * q[1],
            q2 - q[2] * q[2],
            -q[0] * q[1],
            -q[0] * q[2],
            -q[1] * q[2],
        ];
        for (a, v) in t.iter_mut().zip(vals) {
            a.add(m * v);
        }
    }
    let [xx, yy, zz, xy, xz, yz] = t.map(|a| a.total());
    // Cofactors of the symmetric matrix: I^-1 = C / det.
    let c = [
        [yy * zz - yz * yz, xz * yz - xy * zz, xy * yz - xz * yy],
        [xz * yz - xy * zz, xx * zz - xz * xz, xy * xz - xx * yz],
        [xy * yz - xz * yy, xy * xz - xx * yz, xx * yy - xy * xy],
    ];
    let det = xx * c[0][0] + xy * c[0][1] + xz * c[0][2];
    let trace = xx + yy + zz;
    // Relative to the scale trace^3, below ~1e-12 the inverse is rounding noise.
    if det > 1e-12 * trace * trace * trace {
        let cl = [dot(c[0], l), dot(c[1], l), dot(c[2], l)];
        return 0.5 * dot(l, cl) / det;
    }
    let ln = l2.sqrt();
    let n = [l[0] / ln, l[1] / ln, l[2] / ln];
    let i_n = xx * n[0] * n[0]
        + yy * n[1] * n[1]
        + zz * n[2] * n[2]
        + 2.0 * (xy * n[0] * n[1] + xz * n[0] * n[2] + yz * n[1] * n[2]);
    if i_n > 0.0 {
        0.5 * l2 / i_n
    } else {
        0.0
    }
}

/// The sink a group would form at `time`, with accretion radius `r_acc` and id `id`.
fn sink_of_group(
    group: &[usize],
    gas: &Particles,
    e: &GroupEnergies,
    r_acc: f64,
    id: u64,
    time: f64,
) -> Sink {
    let (mut acc, mut pot) = (Sum3::default(), Neumaier::default());
    for &j in group {
        acc.add(gas.mass[j], gas.acc[j]);
        pot.add(gas.mass[j] * gas.pot[j]);
    }
    let a = acc.total();
    Sink {
        id,
        pos: e.com,
        vel: e.vel,
        mass: e.mass,
        r_acc,
        spin: e.spin,
        accreted_mass: e.mass,
        formation_time: time,
        acc: [a[0] / e.mass, a[1] / e.mass, a[2] / e.mass],
        pot: pot.total() / e.mass,
    }
}

/// All checks of candidate `a`: its report (outcome still `Refused`) and its group.
fn evaluate(
    a: usize,
    gas: &Particles,
    tree: &Tree,
    gas_eps: &[f64],
    eos: &EquationOfState,
    sinks: &Sinks,
    params: &SinkParams,
    g: f64,
    eligible: Option<&[bool]>,
) -> (CandidateReport, Vec<usize>) {
    let mut report = CandidateReport {
        index: a,
        id: gas.id[a],
        rho: gas.rho[a],
        failed: Vec::new(),
        energies: None,
        outcome: Outcome::Refused,
    };
    let x = gas.pos[a];
    if near_sink(x, sinks, params.r_crit(), &tree.boundary) {
        report.failed.push(CreationCheck::NearSink);
        return (report, Vec::new());
    }
    let mut fail = |ok: bool, c: CreationCheck| {
        if !ok {
            report.failed.push(c);
        }
    };
    fail(resolved(gas.h[a], params.r_acc), CreationCheck::Resolved);
    fail(converging(gas.div_v[a]), CreationCheck::Converging);
    let group = group_within(tree, &gas.pos, x, params.r_acc);
    if let Some(e) = eligible {
        fail(group.iter().all(|&j| e[j]), CreationCheck::Synchronised);
    }
    fail(
        potential_minimum(a, &group, &gas.pot, &gas.id),
        CreationCheck::PotentialMinimum,
    );
    let e = group_energies(&group, gas, gas_eps, eos, &tree.boundary, x, g);
    fail(thermal(e.alpha_th()), CreationCheck::Thermal);
    fail(
        thermal_rotational(e.alpha_th(), e.alpha_rot()),
        CreationCheck::ThermalRotational,
    );
    fail(bound(&e), CreationCheck::Bound);
    report.energies = Some(e);
    (report, group)
}

/// Finds the new sinks of this step (module doc). `gas` in tree order with `rho`, `h`,
/// `div_v`, `pot`, `u`, `vel` of one time; `tree` built over the current positions (its
/// boundary gives the separations); `gas_eps` the Plummer-equivalent gravitational
/// softening of each gas particle (as given to the FMM); `sinks` the existing ones; `time`
/// the formation time. Nothing is changed: push [`Creation::sinks`] and remove
/// [`Creation::remove`] with [`super::remove_gas`].
///
/// Panics if `gas_eps` and the gas differ in length.
pub fn create_sinks(
    gas: &Particles,
    tree: &Tree,
    gas_eps: &[f64],
    eos: &EquationOfState,
    sinks: &Sinks,
    params: &SinkParams,
    g: f64,
    time: f64,
) -> Creation {
    create_sinks_among(gas, tree, gas_eps, eos, sinks, params, g, time, None)
}

/// [`create_sinks`] with individual time steps: only gas marked in `eligible` (at the end
/// of its step) is a candidate, and a group with an unmarked member fails
/// [`CreationCheck::Synchronised`]. None: all gas, no such check.
pub fn create_sinks_among(
    gas: &Particles,
    tree: &Tree,
    gas_eps: &[f64],
    eos: &EquationOfState,
    sinks: &Sinks,
    params: &SinkParams,
    g: f64,
    time: f64,
    eligible: Option<&[bool]>,
) -> Creation {
    assert_eq!(gas_eps.len(), gas.len(), "gas_eps and gas lengths differ");
    let cand: Vec<usize> = (0..gas.len())
        .filter(|&i| gas.rho[i] > params.rho_create && eligible.is_none_or(|e| e[i]))
        .collect();
    let mut evals: Vec<(CandidateReport, Vec<usize>)> = cand
        .par_iter()
        .map(|&a| evaluate(a, gas, tree, gas_eps, eos, sinks, params, g, eligible))
        .collect();
    // Serial acceptance in the fixed order: density down, id up.
    let mut passing: Vec<usize> = (0..evals.len())
        .filter(|&k| evals[k].0.failed.is_empty())
        .collect();
    passing.sort_by(|&p, &q| {
        let (a, b) = (&evals[p].0, &evals[q].0);
        b.rho.total_cmp(&a.rho).then(a.id.cmp(&b.id))
    });
    let exclusion = params.r_crit().max(params.r_acc);
    let mut owner: Vec<Option<u64>> = vec![None; gas.len()];
    let mut new_sinks: Vec<Sink> = Vec::new();
    let mut accepted_ids: Vec<u64> = Vec::new();
    let mut remove = Vec::new();
    for k in passing {
        let (report, group) = &evals[k];
        let x = gas.pos[report.index];
        let too_close = new_sinks.iter().zip(&accepted_ids).find(|(s, _)| {
            let d = tree.boundary.separation(x, s.pos);
            dot(d, d) < exclusion * exclusion
        });
        let by = too_close
            .map(|(_, &id)| id)
            .or_else(|| group.iter().find_map(|&j| owner[j]));
        if let Some(by) = by {
            evals[k].0.outcome = Outcome::Dropped { by };
            continue;
        }
        let e = report.energies.expect("a passing candidate has energies");
        // The sink takes the candidate's ID: it leaves the gas, so IDs stay unique across
        // the particle types of a snapshot, as GADGET and SWIFT expect.
        let sink = sink_of_group(group, gas, &e, params.r_acc, report.id, time);
        for &j in group {
            owner[j] = Some(report.id);
        }
        remove.extend_from_slice(group);
        accepted_ids.push(report.id);
        new_sinks.push(sink);
        evals[k].0.outcome = Outcome::Created { sink_id: report.id };
    }
    remove.sort_unstable();
    Creation {
        sinks: new_sinks,
        remove,
        candidates: evals.into_iter().map(|(r, _)| r).collect(),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The single checks at and around their thresholds, NaN refused.
    #[test]
    fn check_thresholds() {
        assert!(thermal(0.5) && !thermal(0.5000001) && !thermal(f64::NAN));
        assert!(thermal_rotational(0.3, 0.7) && !thermal_rotational(0.3, 0.71));
        assert!(!thermal_rotational(f64::NAN, 0.0));
        assert!(converging(-1e-300) && !converging(0.0) && !converging(f64::NAN));
        assert!(resolved(0.05, 0.1) && !resolved(0.0500001, 0.1));
        let e = |total: f64| GroupEnergies {
            members: 2,
            mass: 1.0,
            com: [0.0; 3],
            vel: [0.0; 3],
            spin: [0.0; 3],
            e_kin: 0.0,
            e_th: total + 1.0,
            e_grav: -1.0,
            e_rot: 0.0,
        };
        assert!(bound(&e(-1e-9)) && !bound(&e(0.0)) && !bound(&e(f64::NAN)));
        // Potential minimum: ties go to the lower id.
        let pot = [-2.0, -3.0, -3.0, -1.0];
        let id = [10, 20, 5, 30];
        assert!(!potential_minimum(0, &[0, 1, 2, 3], &pot, &id));
        assert!(potential_minimum(2, &[0, 1, 2, 3], &pot, &id));
        assert!(!potential_minimum(1, &[0, 1, 2, 3], &pot, &id));
        assert!(potential_minimum(1, &[0, 1, 3], &pot, &id));
    }

    /// Solid-body rotation of a small set: E_rot = E_kin in exact arithmetic (all motion is
    /// the rotation); 1e-14 relative for the rounding of I, its cofactors and L (the
    /// condition number of this I is ~10: a few 1e-16 expected).
    /// Pure radial motion has no rotational energy.
    #[test]
    fn rotational_energy_of_solid_body_rotation() {
        let pos = vec![
            [0.1, 0.0, 0.02],
            [-0.05, 0.08, -0.01],
            [0.0, -0.07, 0.05],
            [0.03, 0.03, -0.06],
            [-0.08, -0.02, 0.0],
        ];
        let omega = [0.3, -0.2, 1.1];
        let n = pos.len();
        let vel: Vec<[f64; 3]> = pos.iter().map(|&x| cross(omega, x)).collect();
        let mut p = Particles::from_state(pos.clone(), vel, vec![1.0, 2.0, 1.5, 0.5, 1.0]);
        p.rho = vec![1.0; n];
        let group: Vec<usize> = (0..n).collect();
        let eos = EquationOfState::Adiabatic { gamma: 5.0 / 3.0 };
        let e = group_energies(&group, &p, &[0.01; 5], &eos, &Boundary::Open, pos[0], 1.0);
        // About the centre of mass the motion is the same solid-body rotation; omega is not
        // along a principal axis, so L is not parallel to it and |L|^2 / (2 I_n) would fall
        // short of E_kin: the full tensor is needed.
        eprintln!("E_rot / E_kin - 1 = {:e}", e.e_rot / e.e_kin - 1.0);
        assert!((e.e_rot / e.e_kin - 1.0).abs() < 1e-14, "{e:?}");
        p.vel = pos
            .iter()
            .map(|&x| [0.5 * x[0], 0.5 * x[1], 0.5 * x[2]])
            .collect();
        let e = group_energies(&group, &p, &[0.01; 5], &eos, &Boundary::Open, pos[0], 1.0);
        // Homologous expansion: w = 0.5 q about the centre of mass, so q x w = 0 and L is
        // rounding (~1e-18), E_rot ~ 1e-34 against E_kin ~ 1e-3.
        assert!(e.e_rot <= 1e-28 * e.e_kin.max(1.0), "{e:?}");
    }
}
