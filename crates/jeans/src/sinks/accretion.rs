//! Accretion of gas onto sinks (BBP95 sec. 2.3, with PHANTOM's choices where the paper leaves
//! them open; PHANTOM's `ptmass_check_acc` and `update_ptmass` in src/main/ptmass.F90).
//!
//! A gas particle at separation `d = x - x_s` and relative velocity `w = v - v_s` from a sink
//! of mass `M_s` and accretion radius `r_acc`, `|d| < r_acc`, is
//!
//! * accreted without checks if `|d| < f_acc r_acc`;
//! * otherwise accreted if bound, `e = |w|^2 / 2 - G M_s / |d| < 0`, and its specific
//!   angular momentum is below that of a circular orbit at `r_acc`,
//!   `|d x w|^2 < G M_s r_acc`.
//!
//! `e` has no thermal term: PHANTOM's test is kinetic plus point-mass potential only, and
//! so is this one. The checks use every sink's state before any accretion of this call,
//! so the order of the particles does not matter for who goes where.
//!
//! Several sinks: a particle inside `f_acc r_acc` of some sinks joins the one of those it is
//! most bound to (lowest `e`, ties to the lower sink id); otherwise it is tested against the
//! sink it is most bound to among all whose `r_acc` it is in, and only that one: if that
//! sink refuses it (angular momentum) it stays gas, orbiting that sink, as in PHANTOM.
//!
//! The merge conserves mass and linear momentum to round-off, puts the sink at the centre
//! of mass, and updates the spin so that the total angular momentum (orbital plus spin) is
//! conserved: `S' = S + sum m d x w - M' D' x W'`, with `D'` and `W'` the new sink's
//! displacement and velocity change (the PHANTOM form `S + sum m x x v + M x_s x v_s -
//! M' x' x v'`, written about the old sink in its own frame, which is the same identity
//! once momentum is conserved and does not cancel large orbital terms). The kinetic energy
//! of the relative motion `sum m |w|^2 / 2 - M' |W'|^2 / 2` and the thermal energy
//! `sum m u` of the accreted gas leave the budget: they are reported
//! ([`AccretionReport`]) for the driver to book. The change of gravitational energy
//! (the pairs between the accreted gas and the sink, now one point mass) shows in the next
//! force pass's potentials and is the driver's to account for.
//!
//! Deterministic: sinks in increasing id, their particles in increasing (tree-order) index,
//! compensated sums; the neighbour search runs per sink in parallel but is collected in order.

use rayon::prelude::*;

use super::{cross, dot, sub, Sinks, Sum3};
use crate::diagnostics::Neumaier;
use crate::neighbours::ranges_within;
use crate::tree::Tree;
use crate::Particles;

/// The outcome of testing one gas particle against one sink it lies within `r_acc` of.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum AccretionCheck {
    /// Inside `f_acc r_acc`: accreted without checks.
    Unconditional,
    /// Bound, with less angular momentum than a circular orbit at `r_acc`: accreted.
    Accepted,
    /// Not bound: `e >= 0`.
    Unbound,
    /// Bound, but `|d x w| >= sqrt(G M_s r_acc)`.
    AngularMomentum,
}

impl AccretionCheck {
    pub fn accreted(self) -> bool {
        matches!(
            self,
            AccretionCheck::Unconditional | AccretionCheck::Accepted
        )
    }
}

/// The test of one particle against one sink: `None` if `|d| >= r_acc`, else the outcome
/// and the specific energy `e = |w|^2 / 2 - G M_s / |d|` (`-inf` at `d = 0`).
pub fn accretion_check(
    d: [f64; 3],
    w: [f64; 3],
    sink_mass: f64,
    r_acc: f64,
    f_acc: f64,
    g: f64,
) -> Option<(AccretionCheck, f64)> {
    let r2 = dot(d, d);
    if !(r2 < r_acc * r_acc) {
        return None;
    }
    let r = r2.sqrt();
    let e = if r > 0.0 {
        0.5 * dot(w, w) - g * sink_mass / r
    } else {
        f64::NEG_INFINITY
    };
    let fr = f_acc * r_acc;
    let check = if r2 < fr * fr {
        AccretionCheck::Unconditional
    } else if !(e < 0.0) {
        AccretionCheck::Unbound
    } else {
        let j = cross(d, w);
        if dot(j, j) < g * sink_mass * r_acc {
            AccretionCheck::Accepted
        } else {
            AccretionCheck::AngularMomentum
        }
    };
    Some((check, e))
}

/// What happened to one gas particle within `r_acc` of at least one sink.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct AccretionDecision {
    /// Tree-order index of the gas particle.
    pub gas: usize,
    /// Index (into [`Sinks`]) of the sink it was tested against (see the module doc).
    pub sink: usize,
    pub check: AccretionCheck,
    /// Its specific energy relative to that sink.
    pub e: f64,
}

/// Every gas particle within `r_acc` of some sink and the sink that decides it, in
/// increasing gas index. `tree` must be built over the current gas positions (as after a
/// force pass); separations follow its boundary.
pub fn accretion_decisions(
    gas: &Particles,
    tree: &Tree,
    sinks: &Sinks,
    f_acc: f64,
    g: f64,
) -> Vec<AccretionDecision> {
    accretion_decisions_among(gas, tree, sinks, f_acc, g, None)
}

/// [`accretion_decisions`] for the gas marked in `eligible` only (all if None): with
/// individual time steps, the gas at the end of its step, whose velocity is of this time
/// (PHANTOM tests only active particles too).
pub fn accretion_decisions_among(
    gas: &Particles,
    tree: &Tree,
    sinks: &Sinks,
    f_acc: f64,
    g: f64,
    eligible: Option<&[bool]>,
) -> Vec<AccretionDecision> {
    let order = sinks.id_order();
    let boundary = tree.boundary;
    // (gas, rank of the sink in id order, check, e) per sink.
    let per_sink: Vec<Vec<(usize, usize, AccretionCheck, f64)>> = order
        .par_iter()
        .enumerate()
        .map(|(rank, &s)| {
            let (xs, vs, r_acc) = (sinks.pos[s], sinks.vel[s], sinks.r_acc[s]);
            let mut ranges = Vec::new();
            let mut out = Vec::new();
            if gas.is_empty() || !(r_acc > 0.0) {
                return out;
            }
            ranges_within(tree, &xs, &xs, r_acc, &mut ranges);
            for r in ranges {
                for i in r {
                    if eligible.is_some_and(|e| !e[i]) {
                        continue;
                    }
                    let d = boundary.separation(gas.pos[i], xs);
                    let w = sub(gas.vel[i], vs);
                    if let Some((c, e)) = accretion_check(d, w, sinks.mass[s], r_acc, f_acc, g) {
                        out.push((i, rank, c, e));
                    }
                }
            }
            out
        })
        .collect();
    let mut all: Vec<(usize, usize, AccretionCheck, f64)> =
        per_sink.into_iter().flatten().collect();
    all.sort_by_key(|t| (t.0, t.1));
    let mut out = Vec::new();
    let mut k = 0;
    while k < all.len() {
        let i = all[k].0;
        let mut end = k;
        while end < all.len() && all[end].0 == i {
            end += 1;
        }
        // Lowest e wins; entries come in increasing sink id, so strict < keeps the lower id
        // on ties.
        let pick = |uncond_only: bool| {
            let mut best: Option<usize> = None;
            for m in k..end {
                if uncond_only && all[m].2 != AccretionCheck::Unconditional {
                    continue;
                }
                if best.is_none_or(|b| all[m].3 < all[b].3) {
                    best = Some(m);
                }
            }
            best
        };
        let m = pick(true).or_else(|| pick(false)).unwrap_or(k);
        out.push(AccretionDecision {
            gas: i,
            sink: order[all[m].1],
            check: all[m].2,
            e: all[m].3,
        });
        k = end;
    }
    out
}

/// The energy that an accretion step takes out of the budget, and what moved.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct AccretionReport {
    /// Gas particles accreted.
    pub particles: usize,
    /// Their mass.
    pub mass: f64,
    /// Kinetic energy of the motion relative to the merged centre of mass, lost in the
    /// merge: `sum m |v|^2 / 2 + M v_s^2 / 2 - M' v'^2 / 2` (>= 0).
    pub kinetic_lost: f64,
    /// `sum m u` of the accreted gas.
    pub thermal_removed: f64,
}

/// The result of [`accrete`].
#[derive(Clone, Debug, PartialEq)]
pub struct Accretion {
    /// Gas indices to take out with [`super::remove_gas`], increasing.
    pub remove: Vec<usize>,
    pub decisions: Vec<AccretionDecision>,
    pub report: AccretionReport,
}

/// Accretes the gas within the sinks' `r_acc` by the rules of the module doc: updates each
/// sink's mass, position (centre of mass), velocity (momentum / mass), spin, accreted mass,
/// and `acc` and `pot` to the mass-weighted means of sink and gas (momentum-consistent
/// until the next force pass replaces them). Returns the gas to remove (not removed here:
/// the caller compacts the gas and its own arrays, then rebuilds the tree).
pub fn accrete(gas: &Particles, tree: &Tree, sinks: &mut Sinks, f_acc: f64, g: f64) -> Accretion {
    accrete_among(gas, tree, sinks, f_acc, g, None)
}

/// [`accrete`] of the gas marked in `eligible` only (all if None; see
/// [`accretion_decisions_among`]).
pub fn accrete_among(
    gas: &Particles,
    tree: &Tree,
    sinks: &mut Sinks,
    f_acc: f64,
    g: f64,
    eligible: Option<&[bool]>,
) -> Accretion {
    let decisions = accretion_decisions_among(gas, tree, sinks, f_acc, g, eligible);
    let mut taken: Vec<Vec<usize>> = vec![Vec::new(); sinks.len()];
    for d in &decisions {
        if d.check.accreted() {
            taken[d.sink].push(d.gas);
        }
    }
    let boundary = tree.boundary;
    let mut report = AccretionReport::default();
    let (mut dm_all, mut dk_all, mut du_all) = (
        Neumaier::default(),
        Neumaier::default(),
        Neumaier::default(),
    );
    for s in sinks.id_order() {
        let list = &taken[s];
        if list.is_empty() {
            continue;
        }
        let (m0, xs, vs) = (sinks.mass[s], sinks.pos[s], sinks.vel[s]);
        let (mut m_new, mut dm, mut k_rel, mut th) = (
            Neumaier::default(),
            Neumaier::default(),
            Neumaier::default(),
            Neumaier::default(),
        );
        m_new.add(m0);
        let (mut sd, mut sw, mut sl, mut sa) = (
            Sum3::default(),
            Sum3::default(),
            Sum3::default(),
            Sum3::default(),
        );
        let mut sp = Neumaier::default();
        sa.add(m0, sinks.acc[s]);
        sp.add(m0 * sinks.pot[s]);
        for &i in list {
            let m = gas.mass[i];
            let d = boundary.separation(gas.pos[i], xs);
            let w = sub(gas.vel[i], vs);
            m_new.add(m);
            dm.add(m);
            sd.add(m, d);
            sw.add(m, w);
            sl.add(m, cross(d, w));
            k_rel.add(0.5 * m * dot(w, w));
            th.add(m * gas.u[i]);
            sa.add(m, gas.acc[i]);
            sp.add(m * gas.pot[i]);
        }
        let mt = m_new.total();
        if !(mt > 0.0) {
            continue;
        }
        let (sd, sw, sl) = (sd.total(), sw.total(), sl.total());
        let dd = [sd[0] / mt, sd[1] / mt, sd[2] / mt];
        let dw = [sw[0] / mt, sw[1] / mt, sw[2] / mt];
        // M' D' x W' = (sum m d) x (sum m w) / M'.
        let lcm = cross(sd, sw);
        let spin = sinks.spin[s];
        for k in 0..3 {
            let mut t = Neumaier::default();
            t.add(spin[k]);
            t.add(sl[k]);
            t.add(-lcm[k] / mt);
            sinks.spin[s][k] = t.total();
        }
        sinks.pos[s] = boundary.wrap([xs[0] + dd[0], xs[1] + dd[1], xs[2] + dd[2]]);
        sinks.vel[s] = [vs[0] + dw[0], vs[1] + dw[1], vs[2] + dw[2]];
        let a = sa.total();
        sinks.acc[s] = [a[0] / mt, a[1] / mt, a[2] / mt];
        sinks.pot[s] = sp.total() / mt;
        sinks.mass[s] = mt;
        let dm = dm.total();
        sinks.accreted_mass[s] += dm;
        let mut dk = k_rel;
        dk.add(-0.5 * dot(sw, sw) / mt);
        dm_all.add(dm);
        dk_all.add(dk.total());
        du_all.add(th.total());
        report.particles += list.len();
    }
    report.mass = dm_all.total();
    report.kinetic_lost = dk_all.total();
    report.thermal_removed = du_all.total();
    let mut remove: Vec<usize> = taken.into_iter().flatten().collect();
    remove.sort_unstable();
    Accretion {
        remove,
        decisions,
        report,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Sink M = 1 at rest at the origin, r_acc = 0.1, f_acc = 0.8, G = 1.
    #[test]
    fn single_particle_checks() {
        let c = |d: [f64; 3], w: [f64; 3]| accretion_check(d, w, 1.0, 0.1, 0.8, 1.0);
        // Outside r_acc (also exactly at it).
        assert_eq!(c([0.15, 0.0, 0.0], [0.0; 3]), None);
        assert_eq!(c([0.1, 0.0, 0.0], [0.0; 3]), None);
        // Inside f_acc r_acc = 0.08: taken even at 100 times the escape speed.
        assert_eq!(
            c([0.05, 0.0, 0.0], [0.0, 632.0, 0.0]).unwrap().0,
            AccretionCheck::Unconditional
        );
        // At r = 0.09: escape speed sqrt(2/0.09) = 4.714; circular j at r_acc sqrt(0.1)
        // = 0.3162, i.e. a tangential speed of 3.514 at r = 0.09.
        assert_eq!(
            c([0.09, 0.0, 0.0], [-1.0, 0.5, 0.0]).unwrap().0,
            AccretionCheck::Accepted
        );
        assert_eq!(
            c([0.09, 0.0, 0.0], [-4.8, 0.0, 0.0]).unwrap().0,
            AccretionCheck::Unbound
        );
        assert_eq!(
            c([0.09, 0.0, 0.0], [0.0, 4.0, 0.0]).unwrap().0,
            AccretionCheck::AngularMomentum
        );
        assert_eq!(
            c([0.09, 0.0, 0.0], [0.0, 3.4, 0.0]).unwrap().0,
            AccretionCheck::Accepted
        );
        let (_, e) = c([0.09, 0.0, 0.0], [0.0, 2.0, 0.0]).unwrap();
        assert!((e - (2.0 - 1.0 / 0.09)).abs() < 1e-14);
        assert_eq!(c([0.0; 3], [1.0; 3]).unwrap().1, f64::NEG_INFINITY);
    }
}
