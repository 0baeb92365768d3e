//! Gravity of sinks: between sinks by direct summation (few bodies, close encounters: no
//! multipole error), and between sinks and gas by a direct-sum reference.
//!
//! In the simulation the FMM computes the sink-gas interaction: the sinks join the FMM's
//! tree as point masses of softening [`super::SinkParams::softening`] beside the gas (as the
//! collisionless particles do in `Simulation::compute_gravity`), and their sink-sink part
//! is then taken out of the FMM (or the sinks given to the FMM as sources for the gas only)
//! and replaced by [`sink_sink_gravity`], which softens with
//! [`super::SinkParams::sink_sink_softening`]. [`add_sink_gas_direct`] is the same
//! interaction in `O(N_gas N_sinks)`: the tests' reference, and a driver's method while
//! the sinks are few (a handful, against 1e6 gas particles: ~1e7 pair terms).
//!
//! Softening: the Wendland C2 kernel of [`crate::gravity::softening`] with
//! Plummer-equivalent `eps` (support `3 eps`); a pair of different softenings takes the
//! mean of the two kernels ([`pair_potential_and_force`]), as every FMM pair does.

use rayon::prelude::*;

use super::{Sinks, Sum3};
use crate::diagnostics::Neumaier;
use crate::gravity::softening::{pair_potential_and_force, potential_and_force, SUPPORT_PER_EPS};
use crate::Particles;

/// Adds the sinks' mutual gravity to `acc` and `pot` (call [`Sinks::clear_forces`] first,
/// or add it to the gas's contribution): `acc_a += -G sum_b M_b f(r_ab) (x_a - x_b)`,
/// `pot_a += G sum_b M_b phi(r_ab)`, softening `eps` (0: Newtonian; a coincident
/// unsoftened pair contributes nothing).
///
/// Each pair is evaluated once, `a < b` in index order: the separation `d` and `G f(r)` once,
/// then `-M_b G f d` to `a` and `+M_a G f d` to `b`, so `M_a a_a + M_b a_b` vanishes to one
/// rounding per product. Per-sink sums are compensated (Neumaier) in that fixed order.
pub fn sink_sink_gravity(s: &mut Sinks, eps: f64, g: f64) {
    let n = s.len();
    let big_h = SUPPORT_PER_EPS * eps;
    let mut acc = vec![Sum3::default(); n];
    let mut pot = vec![Neumaier::default(); n];
    for a in 0..n {
        for b in a + 1..n {
            let d = super::sub(s.pos[a], s.pos[b]);
            let (phi, f) = potential_and_force(super::dot(d, d), big_h);
            let gf = g * f;
            let w = [gf * d[0], gf * d[1], gf * d[2]];
            acc[a].add(-s.mass[b], w);
            acc[b].add(s.mass[a], w);
            pot[a].add(g * s.mass[b] * phi);
            pot[b].add(g * s.mass[a] * phi);
        }
    }
    for i in 0..n {
        let a = acc[i].total();
        for k in 0..3 {
            s.acc[i][k] += a[k];
        }
        s.pot[i] += pot[i].total();
    }
}

/// The sink-gas interaction alone (no gas-gas, no sink-sink terms), by direct summation.
#[derive(Clone, Debug, PartialEq)]
pub struct SinkGasForces {
    /// Acceleration and potential of each gas particle due to the sinks.
    pub gas_acc: Vec<[f64; 3]>,
    pub gas_pot: Vec<f64>,
    /// Acceleration and potential of each sink due to the gas.
    pub sink_acc: Vec<[f64; 3]>,
    pub sink_pot: Vec<f64>,
}

/// Sources `(pos, mass, eps)` summed at `x` with softening `eps_x`, per unit G: compensated,
/// in index order.
fn sum_at(
    x: [f64; 3],
    eps_x: f64,
    pos: &[[f64; 3]],
    mass: &[f64],
    eps: impl Fn(usize) -> f64,
) -> ([f64; 3], f64) {
    let mut acc = Sum3::default();
    let mut pot = Neumaier::default();
    for b in 0..pos.len() {
        let d = super::sub(x, pos[b]);
        let (phi, f) = pair_potential_and_force(super::dot(d, d), eps_x, eps(b));
        acc.add(mass[b] * f, d);
        pot.add(mass[b] * phi);
    }
    let a = acc.total();
    ([-a[0], -a[1], -a[2]], pot.total())
}

/// Gravity between `gas` (positions, masses, Plummer-equivalent softenings `gas_eps`) and the
/// sinks (softening `sink_eps`), both ways: every gas particle feels every sink and every
/// sink every gas particle, with the pair rule of [`pair_potential_and_force`]. Targets in
/// parallel, each target's sum compensated over the sources in index order: the same bits
/// for any thread count. Panics if the gas slices differ in length.
pub fn sink_gas_direct(
    gas_pos: &[[f64; 3]],
    gas_mass: &[f64],
    gas_eps: &[f64],
    sinks: &Sinks,
    sink_eps: f64,
    g: f64,
) -> SinkGasForces {
    sink_gas_direct_on(gas_pos, gas_mass, gas_eps, sinks, sink_eps, g, None)
}

/// [`sink_gas_direct`] with the gas's side only for the gas of `active` (zero for the
/// rest; all if None): the targets of one tick of individual time steps. The sinks feel
/// all the gas.
fn sink_gas_direct_on(
    gas_pos: &[[f64; 3]],
    gas_mass: &[f64],
    gas_eps: &[f64],
    sinks: &Sinks,
    sink_eps: f64,
    g: f64,
    active: Option<&[bool]>,
) -> SinkGasForces {
    assert_eq!(
        gas_mass.len(),
        gas_pos.len(),
        "gas mass and pos lengths differ"
    );
    assert_eq!(
        gas_eps.len(),
        gas_pos.len(),
        "gas eps and pos lengths differ"
    );
    let scale = |(a, p): ([f64; 3], f64)| ([g * a[0], g * a[1], g * a[2]], g * p);
    let on_gas: Vec<([f64; 3], f64)> = (0..gas_pos.len())
        .into_par_iter()
        .with_min_len(256)
        .map(|i| {
            if active.is_some_and(|m| !m[i]) {
                return ([0.0; 3], 0.0);
            }
            scale(sum_at(
                gas_pos[i],
                gas_eps[i],
                &sinks.pos,
                &sinks.mass,
                |_| sink_eps,
            ))
        })
        .collect();
    let on_sinks: Vec<([f64; 3], f64)> = (0..sinks.len())
        .into_par_iter()
        .map(|s| {
            scale(sum_at(sinks.pos[s], sink_eps, gas_pos, gas_mass, |b| {
                gas_eps[b]
            }))
        })
        .collect();
    SinkGasForces {
        gas_acc: on_gas.iter().map(|r| r.0).collect(),
        gas_pot: on_gas.iter().map(|r| r.1).collect(),
        sink_acc: on_sinks.iter().map(|r| r.0).collect(),
        sink_pot: on_sinks.iter().map(|r| r.1).collect(),
    }
}

/// [`sink_gas_direct`] added to the gas's and the sinks' `acc` and `pot`.
pub fn add_sink_gas_direct(
    gas: &mut Particles,
    gas_eps: &[f64],
    sinks: &mut Sinks,
    sink_eps: f64,
    g: f64,
) {
    add_sink_gas_direct_on(gas, gas_eps, sinks, sink_eps, g, None)
}

/// [`add_sink_gas_direct`] for the gas of `active` only (all if None): the rest of the gas
/// keeps its `acc` and `pot` (individual time steps), the sinks feel all of it.
pub fn add_sink_gas_direct_on(
    gas: &mut Particles,
    gas_eps: &[f64],
    sinks: &mut Sinks,
    sink_eps: f64,
    g: f64,
    active: Option<&[bool]>,
) {
    let r = sink_gas_direct_on(&gas.pos, &gas.mass, gas_eps, sinks, sink_eps, g, active);
    let add = |acc: &mut [[f64; 3]], pot: &mut [f64], da: &[[f64; 3]], dp: &[f64]| {
        for i in 0..acc.len() {
            for k in 0..3 {
                acc[i][k] += da[i][k];
            }
            pot[i] += dp[i];
        }
    };
    add(&mut gas.acc, &mut gas.pot, &r.gas_acc, &r.gas_pot);
    add(&mut sinks.acc, &mut sinks.pot, &r.sink_acc, &r.sink_pot);
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::gravity::direct::direct_gravity;
    use crate::ics::random::SplitMix64;

    fn rel(a: f64, b: f64) -> f64 {
        if a == b {
            0.0
        } else {
            (a - b).abs() / a.abs().max(b.abs())
        }
    }

    fn random_sinks(n: usize, seed: u64) -> Sinks {
        let mut rng = SplitMix64::new(seed);
        let mut s = Sinks::with_len(n);
        for i in 0..n {
            s.pos[i] = [rng.next_f64(), rng.next_f64(), rng.next_f64()];
            s.mass[i] = 0.1 + rng.next_f64();
        }
        s
    }

    /// Two sinks 4 apart, masses and G powers of two: Newton exactly, and the pair's two
    /// accelerations times the masses exact negatives.
    #[test]
    fn two_sinks_newtonian() {
        let mut s = Sinks::with_len(2);
        s.pos = vec![[1.0, 2.0, -1.0], [5.0, 2.0, -1.0]];
        s.mass = vec![2.0, 0.5];
        sink_sink_gravity(&mut s, 0.0, 0.5);
        assert_eq!(s.acc[0], [0.5 * 0.5 / 16.0, 0.0, 0.0]);
        assert_eq!(s.acc[1], [-0.5 * 2.0 / 16.0, 0.0, 0.0]);
        assert_eq!(s.pot, vec![-0.5 * 0.5 / 4.0, -0.5 * 2.0 / 4.0]);
        // Softened inside the support: the kernel of crate::gravity::softening.
        let mut s2 = Sinks::with_len(2);
        s2.pos = vec![[0.0; 3], [0.1, 0.0, 0.0]];
        s2.mass = vec![1.0, 1.0];
        sink_sink_gravity(&mut s2, 0.1, 1.0);
        let (phi, f) = potential_and_force(0.1f64 * 0.1, SUPPORT_PER_EPS * 0.1);
        assert_eq!(s2.pot[0], phi);
        assert_eq!(s2.acc[0][0], f * 0.1);
    }

    /// Against the compensated direct sum of crate::gravity::direct (same pair rule, same
    /// softening): each value a few ulps from the correctly summed one, measured 3.2e-16
    /// relative; bound 1e-15. Momentum: sum M a / sum M |a| measured ~1e-17; bound 1e-15.
    #[test]
    fn matches_direct_sum_and_conserves_momentum() {
        let mut s = random_sinks(30, 5);
        let eps = 0.05;
        sink_sink_gravity(&mut s, eps, 1.3);
        let d = direct_gravity(&s.pos, &s.mass, &vec![eps; s.len()], 1.3);
        let mut worst: f64 = 0.0;
        for i in 0..s.len() {
            for k in 0..3 {
                let scale = super::super::dot(d.acc[i], d.acc[i]).sqrt();
                worst = worst.max((s.acc[i][k] - d.acc[i][k]).abs() / scale);
            }
            worst = worst.max(rel(s.pot[i], d.pot[i]));
        }
        eprintln!("sink-sink vs direct: worst relative difference {worst:e}");
        assert!(worst < 1e-15);
        let mut p = Sum3::default();
        let mut scale = 0.0;
        for i in 0..s.len() {
            p.add(s.mass[i], s.acc[i]);
            scale += s.mass[i] * super::super::dot(s.acc[i], s.acc[i]).sqrt();
        }
        let p = p.total();
        let ratio = super::super::dot(p, p).sqrt() / scale;
        eprintln!("|sum M a| / sum M |a| = {ratio:e}");
        assert!(ratio < 1e-15);
    }

    /// The sink-gas reference against direct_gravity over gas and sinks together with the
    /// gas (or the sinks) made massless, which leaves exactly the cross terms; both add the
    /// same nonzero terms in the same order (zero terms leave a Neumaier sum unchanged), so
    /// they agree bit for bit (asserted as <= 1e-15 relative, measured 0).
    #[test]
    fn sink_gas_matches_direct_gravity_with_massless_halves() {
        let mut rng = SplitMix64::new(9);
        let n = 200;
        let gas_pos: Vec<[f64; 3]> = (0..n)
            .map(|_| [rng.next_f64(), rng.next_f64(), rng.next_f64()])
            .collect();
        let gas_mass: Vec<f64> = (0..n).map(|_| 0.01 * (0.5 + rng.next_f64())).collect();
        let gas_eps: Vec<f64> = (0..n).map(|_| 0.02 + 0.03 * rng.next_f64()).collect();
        let sinks = random_sinks(4, 11);
        let sink_eps = 0.04;
        let r = sink_gas_direct(&gas_pos, &gas_mass, &gas_eps, &sinks, sink_eps, 0.7);
        let pos: Vec<[f64; 3]> = gas_pos.iter().chain(&sinks.pos).copied().collect();
        let eps: Vec<f64> = gas_eps
            .iter()
            .copied()
            .chain(std::iter::repeat_n(sink_eps, sinks.len()))
            .collect();
        let only_sinks: Vec<f64> = std::iter::repeat_n(0.0, n)
            .chain(sinks.mass.clone())
            .collect();
        let only_gas: Vec<f64> = gas_mass
            .iter()
            .copied()
            .chain(std::iter::repeat_n(0.0, sinks.len()))
            .collect();
        let on_gas = direct_gravity(&pos, &only_sinks, &eps, 0.7);
        let on_sinks = direct_gravity(&pos, &only_gas, &eps, 0.7);
        let mut worst: f64 = 0.0;
        for i in 0..n {
            for k in 0..3 {
                worst = worst.max(rel(r.gas_acc[i][k], on_gas.acc[i][k]));
            }
            worst = worst.max(rel(r.gas_pot[i], on_gas.pot[i]));
        }
        for s in 0..sinks.len() {
            for k in 0..3 {
                worst = worst.max(rel(r.sink_acc[s][k], on_sinks.acc[n + s][k]));
            }
            worst = worst.max(rel(r.sink_pot[s], on_sinks.pot[n + s]));
        }
        eprintln!("sink-gas vs direct_gravity: worst relative difference {worst:e}");
        assert!(worst <= 1e-15);
        // add_sink_gas_direct adds exactly these.
        let mut gas = Particles::from_state(gas_pos.clone(), vec![[0.0; 3]; n], gas_mass.clone());
        let mut s2 = sinks.clone();
        add_sink_gas_direct(&mut gas, &gas_eps, &mut s2, sink_eps, 0.7);
        assert_eq!(gas.acc, r.gas_acc);
        assert_eq!(s2.pot, r.sink_pot);
    }
}
