//! Gravity of sinks: between sinks by direct summation (few bodies, close encounters: no
//! multipole error), and between sinks and gas both ways either by direct summation
//! ([`add_sink_gas_direct`], `O(N_gas N_sinks)`: the reference, and the cheaper method for a
//! few sinks) or through the FMM on the gas's tree ([`add_sink_gas_fmm_on`]: each sink a
//! softened point mass that walks the tree, [`crate::gravity::point_masses`]);
//! [`add_sink_gas_on`] picks the cheaper one by the number of sinks ([`FMM_MIN_SINKS`]).
//!
//! Design: the sinks stay out of the gas's tree (it is the neighbour search's tree too, and a
//! second tree over gas and sinks would repeat the gas-gas solve); they are cells of radius
//! zero against the gas tree, as particles are in the FMM's particle-cell interactions. Gas
//! cells act on a sink by their multipoles (M2P), a sink on a gas cell through its local
//! expansion (P2L, then the usual L2L and L2P), the same (sink, cell) pairs both ways, so the
//! scheme is mutual; near pairs take the exact softened kernel of the direct sum.
//!
//! Softening: the Wendland C2 kernel of [`crate::gravity::softening`] with
//! Plummer-equivalent `eps` (support `3 eps`); a pair of different softenings takes the
//! mean of the two kernels ([`pair_potential_and_force`]), as every FMM pair does.

use rayon::prelude::*;

use super::{Sinks, Sum3};
use crate::diagnostics::Neumaier;
use crate::gravity::fmm::GravityParams;
use crate::gravity::point_masses::{fmm_point_masses, PointMasses};
use crate::gravity::softening::{pair_potential_and_force, potential_and_force, SUPPORT_PER_EPS};
use crate::tree::Tree;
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
    add_forces(gas, sinks, &r);
}

/// Adds a sink-gas interaction to the gas's and the sinks' `acc` and `pot`.
fn add_forces(gas: &mut Particles, sinks: &mut Sinks, r: &SinkGasForces) {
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

/// From this many sinks [`add_sink_gas_on`] takes the FMM, below it the direct sum (exact,
/// and cheaper there). Both cost about `N_gas` times a constant at a fixed sink count, so
/// the break-even count hardly depends on N: measured (`jeans bench sinks --sinks
/// 2,5,10,20,50`, Plummer gas, one thread, p = 5, theta = 0.55, a shared machine) direct /
/// FMM time 0.59, 0.93, 1.91 at 5, 10, 20 sinks for N = 1e4, 0.75, 1.35, 2.03 for N = 1e5
/// (0.80 to 0.97 at 10 sinks in other runs) and 0.41, 1.06, 1.70 for N = 1e6.
pub const FMM_MIN_SINKS: usize = 12;

/// [`sink_gas_direct`] (with an `active` mask) through the FMM on the gas's `tree` (gas in
/// tree order): the expansions and opening angle of `params` (its `g` is Newton's constant;
/// its tolerance is not used, the acceptance is geometric), the near pairs by the direct
/// sum's kernel.
/// The gas's side for the gas of `active` only (all if None), each active particle with the
/// bits of the full solve; the sinks feel all gas. Same bits for any thread count. Errors
/// are the FMM's refusals (periodic box, theta or order out of range, lengths).
#[allow(clippy::too_many_arguments)]
pub fn sink_gas_fmm_on(
    tree: &Tree,
    gas_pos: &[[f64; 3]],
    gas_mass: &[f64],
    gas_eps: &[f64],
    sinks: &Sinks,
    sink_eps: f64,
    params: &GravityParams,
    active: Option<&[bool]>,
) -> Result<SinkGasForces, String> {
    let eps = vec![sink_eps; sinks.len()];
    let points = PointMasses {
        pos: &sinks.pos,
        mass: &sinks.mass,
        eps: &eps,
    };
    let r = fmm_point_masses(tree, gas_pos, gas_mass, gas_eps, points, params, active)?;
    Ok(SinkGasForces {
        gas_acc: r.acc,
        gas_pot: r.pot,
        sink_acc: r.point_acc,
        sink_pot: r.point_pot,
    })
}

/// [`sink_gas_fmm_on`] added to the gas's and the sinks' `acc` and `pot`.
pub fn add_sink_gas_fmm_on(
    tree: &Tree,
    gas: &mut Particles,
    gas_eps: &[f64],
    sinks: &mut Sinks,
    sink_eps: f64,
    params: &GravityParams,
    active: Option<&[bool]>,
) -> Result<(), String> {
    let r = sink_gas_fmm_on(
        tree, &gas.pos, &gas.mass, gas_eps, sinks, sink_eps, params, active,
    )?;
    add_forces(gas, sinks, &r);
    Ok(())
}

/// The sink-gas interaction added to `acc` and `pot` by the cheaper method: the direct sum
/// below [`FMM_MIN_SINKS`] sinks, else [`add_sink_gas_fmm_on`] on the gas's `tree`.
pub fn add_sink_gas_on(
    tree: &Tree,
    gas: &mut Particles,
    gas_eps: &[f64],
    sinks: &mut Sinks,
    sink_eps: f64,
    params: &GravityParams,
    active: Option<&[bool]>,
) -> Result<(), String> {
    if sinks.len() < FMM_MIN_SINKS {
        add_sink_gas_direct_on(gas, gas_eps, sinks, sink_eps, params.g, active);
        return Ok(());
    }
    add_sink_gas_fmm_on(tree, gas, gas_eps, sinks, sink_eps, params, active)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::gravity::direct::direct_gravity;
    use crate::gravity::point_masses::POINT_THETA_FRACTION;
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
        let ratio = momentum_ratio(s.acc.iter().zip(&s.mass));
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

    /// `|sum m a| / sum m |a|` (compensated): how far the forces are from cancelling.
    fn momentum_ratio<'a>(bodies: impl Iterator<Item = (&'a [f64; 3], &'a f64)>) -> f64 {
        let mut p = Sum3::default();
        let mut scale = 0.0;
        for (a, &m) in bodies {
            p.add(m, *a);
            scale += m * super::super::dot(*a, *a).sqrt();
        }
        let p = p.total();
        super::super::dot(p, p).sqrt() / scale
    }

    /// Plummer gas (tree order, its tree) with random softenings, and `ns` sinks: half at
    /// gas particles' positions shifted by less than the softening (near pairs), half at
    /// random gas positions scaled outward (some outside the gas).
    #[allow(clippy::type_complexity)]
    fn gas_and_sinks(
        n: usize,
        ns: usize,
        seed: u64,
    ) -> (Tree, Vec<[f64; 3]>, Vec<f64>, Vec<f64>, Sinks) {
        use crate::boundary::Boundary;
        use crate::tree::{SplitRule, DEFAULT_LEAF_SIZE};
        let (pos, _, mass) = crate::ics::sphere::plummer(n, 1.0, 1.0, 20.0, seed);
        let (tree, order) = Tree::build_with_masses(
            &pos,
            &mass,
            DEFAULT_LEAF_SIZE,
            SplitRule::Midpoint,
            Boundary::Open,
        );
        let pos: Vec<[f64; 3]> = order.iter().map(|&i| pos[i]).collect();
        let mass: Vec<f64> = order.iter().map(|&i| mass[i]).collect();
        let mut rng = SplitMix64::new(seed + 1);
        let eps: Vec<f64> = (0..n).map(|_| 0.005 + 0.01 * rng.next_f64()).collect();
        let mut s = Sinks::with_len(ns);
        for k in 0..ns {
            let j = (rng.next_f64() * n as f64) as usize % n;
            let x = pos[j];
            s.pos[k] = if k % 2 == 0 {
                [0, 1, 2].map(|c| x[c] + 0.01 * (rng.next_f64() - 0.5))
            } else {
                x.map(|c| 1.5 * c)
            };
            s.mass[k] = 0.01 * (0.5 + rng.next_f64());
        }
        (tree, pos, mass, eps, s)
    }

    /// `|a - b| / |b|` for vectors.
    fn rel3(a: [f64; 3], b: [f64; 3]) -> f64 {
        let d = [a[0] - b[0], a[1] - b[1], a[2] - b[2]];
        (super::super::dot(d, d) / super::super::dot(b, b)).sqrt()
    }

    /// Worst and 99th-percentile relative errors of `f` against `r`: gas force, sink force,
    /// potentials (gas and sinks together).
    fn errors(f: &SinkGasForces, r: &SinkGasForces) -> [f64; 5] {
        let q99 = |mut e: Vec<f64>| {
            e.sort_by(f64::total_cmp);
            (e[(e.len() - 1) * 99 / 100], e[e.len() - 1])
        };
        let gas = (0..r.gas_acc.len()).map(|i| rel3(f.gas_acc[i], r.gas_acc[i]));
        let (g99, gmax) = q99(gas.collect());
        let sinks = (0..r.sink_acc.len()).map(|i| rel3(f.sink_acc[i], r.sink_acc[i]));
        let (_, smax) = q99(sinks.collect());
        let pot = (r.gas_pot.iter().zip(&f.gas_pot))
            .chain(r.sink_pot.iter().zip(&f.sink_pot))
            .map(|(a, b)| rel(*a, *b));
        let (p99, pmax) = q99(pot.collect());
        [g99, gmax, smax, p99, pmax]
    }

    /// With theta so small that no cell of more than one particle is ever accepted, the FMM
    /// is the direct sum's pair terms (and monopoles of single particles) summed in another
    /// order: round-off (measured worst 2e-15 relative on forces and potentials; bound
    /// 1e-13).
    #[test]
    fn sink_gas_fmm_opened_everywhere_is_the_direct_sum() {
        let (tree, pos, mass, eps, s) = gas_and_sinks(3000, 12, 21);
        let r = sink_gas_direct(&pos, &mass, &eps, &s, 0.01, 0.8);
        let params = GravityParams {
            theta: 1e-4,
            g: 0.8,
            ..GravityParams::default()
        };
        let f = sink_gas_fmm_on(&tree, &pos, &mass, &eps, &s, 0.01, &params, None).unwrap();
        let e = errors(&f, &r);
        eprintln!("opened FMM vs direct: {:?}", e.map(|x| format!("{x:.1e}")));
        assert!(e.iter().all(|&x| x < 1e-13), "{e:?}");
    }

    /// Against the direct sum at orders 1-8, theta 0.55 (the default), i.e. the points'
    /// theta_s = 0.275 ([`POINT_THETA_FRACTION`]): each (sink, cell) term has the error of
    /// an M2P or a P2L, up to `theta_s^(p+1) / (1 - theta_s)`. Measured (4000 gas, 40
    /// sinks; 99% and worst gas force, worst sink force, 99% and worst potential):
    /// p = 1: 1.3e-1, 4.9e-1, 3.2e-3, 5.1e-3, 5.0e-2; p = 3: 6.8e-3, 5.6e-2, 3.4e-4, 1.6e-4,
    /// 2.2e-3; p = 5: 4.6e-4, 4.3e-3, 2.4e-5, 6.2e-6, 6.4e-5 (the gas-gas FMM's 99th
    /// percentile at p = 5, theta 0.55: 5.2e-4); p = 8: 8.2e-6, 7.8e-5, 4.8e-7, 9.0e-8,
    /// 7.2e-7. The 99th percentile follows theta_s^(p+1) within a factor 1.7; bounds
    /// 3 theta_s^(p+1) on it and on the potential's, 30 theta_s^(p+1) on the worst force (a
    /// few gas particles sit where the sinks' pulls nearly cancel): margins of 1.7 to 3.
    #[test]
    fn sink_gas_fmm_matches_direct_sum_by_order() {
        let (tree, pos, mass, eps, s) = gas_and_sinks(4000, 40, 3);
        let r = sink_gas_direct(&pos, &mass, &eps, &s, 0.01, 1.0);
        let mut last = f64::INFINITY;
        for order in 1..=8 {
            let params = GravityParams {
                order,
                ..GravityParams::default()
            };
            let f = sink_gas_fmm_on(&tree, &pos, &mass, &eps, &s, 0.01, &params, None).unwrap();
            let e = errors(&f, &r);
            eprintln!(
                "order {order}: 99% gas force, max gas, max sink, 99% pot, max pot: {:?}",
                e.map(|x| format!("{x:.1e}"))
            );
            let bound = (POINT_THETA_FRACTION * params.theta).powi(order as i32 + 1);
            assert!(
                e[0] < 3.0 * bound && e[3] < 3.0 * bound,
                "order {order}: {e:?}"
            );
            assert!(
                e[1] < 30.0 * bound && e[2] < 30.0 * bound,
                "order {order}: {e:?}"
            );
            // Higher orders are more accurate (the 99th percentile falls with p).
            assert!(e[0] < last, "order {order}: {e:?}");
            last = e[0];
        }
    }

    /// The same bits for 1, 2 and 3 threads (20000 gas particles: the downward pass splits
    /// into tasks), and the mutual scheme's momentum: `|sum m a|` over gas and sinks against
    /// `sum m |a|`, measured 1.4e-17; bound 1e-13 (round-off of the sums, the M2P and
    /// P2L being one mutual interaction).
    #[test]
    fn sink_gas_fmm_thread_count_bits_and_momentum() {
        let (tree, pos, mass, eps, s) = gas_and_sinks(20_000, 60, 8);
        let params = GravityParams::default();
        let run = |k: usize| {
            rayon::ThreadPoolBuilder::new()
                .num_threads(k)
                .build()
                .unwrap()
                .install(|| sink_gas_fmm_on(&tree, &pos, &mass, &eps, &s, 0.02, &params, None))
                .unwrap()
        };
        let one = run(1);
        for k in [2, 3] {
            let f = run(k);
            let bits = |f: &SinkGasForces| {
                let a = f
                    .gas_acc
                    .iter()
                    .chain(&f.sink_acc)
                    .flat_map(|a| a.map(f64::to_bits));
                let p = f.gas_pot.iter().chain(&f.sink_pot).map(|p| p.to_bits());
                a.chain(p).collect::<Vec<u64>>()
            };
            assert!(bits(&f) == bits(&one), "{k} threads differ from one");
        }
        let bodies = (one.gas_acc.iter().zip(&mass)).chain(one.sink_acc.iter().zip(&s.mass));
        let ratio = momentum_ratio(bodies);
        eprintln!("sink-gas FMM: |sum m a| / sum m |a| = {ratio:e}");
        assert!(ratio < 1e-13);
    }

    /// The active path gives the active gas and every sink the full path's bits, and the
    /// inactive gas zero; add_sink_gas_on adds the FMM's result from FMM_MIN_SINKS sinks on,
    /// and the direct sum's below.
    #[test]
    fn sink_gas_fmm_active_mask_and_choice() {
        let (tree, pos, mass, eps, s) = gas_and_sinks(12_000, 30, 5);
        let params = GravityParams {
            order: 4,
            ..GravityParams::default()
        };
        let full = sink_gas_fmm_on(&tree, &pos, &mass, &eps, &s, 0.01, &params, None).unwrap();
        let mut rng = SplitMix64::new(77);
        let n = pos.len();
        let clustered: Vec<bool> = (0..n).map(|i| (n / 2..n / 2 + 300).contains(&i)).collect();
        let scattered: Vec<bool> = (0..n).map(|_| rng.next_f64() < 0.05).collect();
        for mask in [clustered, scattered, vec![false; n]] {
            let part =
                sink_gas_fmm_on(&tree, &pos, &mass, &eps, &s, 0.01, &params, Some(&mask)).unwrap();
            assert_eq!(part.sink_acc, full.sink_acc);
            assert_eq!(part.sink_pot, full.sink_pot);
            for i in 0..n {
                let want = if mask[i] {
                    (full.gas_acc[i], full.gas_pot[i])
                } else {
                    ([0.0; 3], 0.0)
                };
                assert_eq!((part.gas_acc[i], part.gas_pot[i]), want, "particle {i}");
            }
        }
        let gas = Particles::from_state(pos.clone(), vec![[0.0; 3]; n], mass.clone());
        for ns in [FMM_MIN_SINKS - 1, FMM_MIN_SINKS] {
            let mut sk = Sinks::with_len(ns);
            sk.pos.copy_from_slice(&s.pos[..ns]);
            sk.mass.copy_from_slice(&s.mass[..ns]);
            let (mut g1, mut s1) = (gas.clone(), sk.clone());
            add_sink_gas_on(&tree, &mut g1, &eps, &mut s1, 0.01, &params, None).unwrap();
            let want = if ns < FMM_MIN_SINKS {
                sink_gas_direct(&pos, &mass, &eps, &sk, 0.01, params.g)
            } else {
                sink_gas_fmm_on(&tree, &pos, &mass, &eps, &sk, 0.01, &params, None).unwrap()
            };
            assert_eq!((g1.acc, g1.pot), (want.gas_acc, want.gas_pot));
            assert_eq!((s1.acc, s1.pot), (want.sink_acc, want.sink_pot));
        }
    }
}
