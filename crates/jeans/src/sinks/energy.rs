//! The energy that sink events (accretion, creation) take out of the budget, from the
//! bodies they change: used with individual time steps, where the budget of the whole
//! state is not one of a single time between cycle ends (inactive particles' velocities
//! are predicted and their potentials are those of their last force pass), so the global
//! scheme's way of booking, the measured change of the whole budget across the events
//! (`super::step`), is not open.
//!
//! With `B` the bodies before the events (the gas taken and the old states of the sinks
//! that took it) and `B'` after (those sinks' new states and the new sinks), the rest `R`
//! unchanged, the booked energy is `E(B) - E(B')` with
//! ```text
//!   E(X) = sum_X m v^2 / 2 + sum_{X gas} m (u + P_ext / rho)
//!        + G sum_{pairs in X} m_a m_b phi_ab + G sum_{a in X} m_a sum_{r in R} m_r phi_ar
//! ```
//! and each pair softened as the forces are (`Simulation::compute_sink_gravity`): gas-gas
//! with the two gas softenings ([`pair_potential_and_force`]), sink-gas with the sinks'
//! softening, sink-sink with the sink-sink softening. The interaction with `R` is a direct
//! sum, `O(N |B|)` per event (the FMM's potentials are not evaluated at the new sinks'
//! positions). Not booked, and so left in the budget's error: what the rest's smoothing
//! lengths, densities and adaptive softenings change by when neighbours leave (in the
//! global scheme's collapse of tests/sink_runs.rs ~8e-6 per accreted particle of mass
//! 5e-4), and the FMM's error in the potentials that the cycle end's budget uses.

use rayon::prelude::*;

use super::{dot, sub, SinkParams, Sinks};
use crate::diagnostics::Neumaier;
use crate::gravity::softening::{pair_potential_and_force, potential_and_force, SUPPORT_PER_EPS};
use crate::Particles;

/// Gas taken in a chunk of this many per parallel task: a fixed cut, so the sums are the
/// same for any thread count.
const CHUNK: usize = 4096;

/// One body of `B` or `B'`.
#[derive(Clone, Copy, Debug)]
struct Body {
    pos: [f64; 3],
    vel: [f64; 3],
    mass: f64,
    /// The gas's softening and `u + P_ext / rho`; None for a sink.
    gas: Option<(f64, f64)>,
}

/// `E(B) - E(B')` (module doc) for the events that turned `sinks_before` into
/// `sinks_after` (the same sinks first, in the same order, then the new ones) and took the
/// gas of `removed` (indices into `gas`, the state before the events). `gas_eps` is each
/// gas particle's gravitational softening, `p_ext` the external pressure.
pub fn event_energy(
    gas: &Particles,
    gas_eps: &[f64],
    removed: &[usize],
    sinks_before: &Sinks,
    sinks_after: &Sinks,
    params: &SinkParams,
    p_ext: f64,
    g: f64,
) -> f64 {
    let n_old = sinks_before.len();
    let changed: Vec<bool> = (0..n_old)
        .map(|k| {
            sinks_after.mass[k] != sinks_before.mass[k]
                || sinks_after.pos[k] != sinks_before.pos[k]
                || sinks_after.vel[k] != sinks_before.vel[k]
        })
        .collect();
    let sink_body = |s: &Sinks, k: usize| Body {
        pos: s.pos[k],
        vel: s.vel[k],
        mass: s.mass[k],
        gas: None,
    };
    let mut before: Vec<Body> = removed
        .iter()
        .map(|&i| Body {
            pos: gas.pos[i],
            vel: gas.vel[i],
            mass: gas.mass[i],
            gas: Some((gas_eps[i], gas.u[i] + p_ext / gas.rho[i])),
        })
        .collect();
    before.extend(
        (0..n_old)
            .filter(|&k| changed[k])
            .map(|k| sink_body(sinks_before, k)),
    );
    let after: Vec<Body> = (0..sinks_after.len())
        .filter(|&k| k >= n_old || changed[k])
        .map(|k| sink_body(sinks_after, k))
        .collect();
    let mut in_b = vec![false; gas.len()];
    for &i in removed {
        in_b[i] = true;
    }
    // The rest's sinks: those the events left alone.
    let rest_sinks: Vec<usize> = (0..n_old).filter(|&k| !changed[k]).collect();
    let pair = |a: &Body, b: &Body| -> f64 {
        let d = sub(a.pos, b.pos);
        let r2 = dot(d, d);
        match (a.gas, b.gas) {
            (Some((ea, _)), Some((eb, _))) => pair_potential_and_force(r2, ea, eb).0,
            (None, None) => potential_and_force(r2, SUPPORT_PER_EPS * params.sink_sink_softening).0,
            _ => potential_and_force(r2, SUPPORT_PER_EPS * params.softening).0,
        }
    };
    let energy = |set: &[Body]| -> f64 {
        let mut e = Neumaier::default();
        let mut w = Neumaier::default();
        for (k, a) in set.iter().enumerate() {
            e.add(0.5 * a.mass * dot(a.vel, a.vel));
            if let Some((_, u)) = a.gas {
                e.add(a.mass * u);
            }
            for b in &set[k + 1..] {
                w.add(a.mass * b.mass * pair(a, b));
            }
            // With the rest: its gas in fixed chunks, then its sinks.
            let chunks: Vec<f64> = (0..gas.len().div_ceil(CHUNK))
                .into_par_iter()
                .map(|c| {
                    let mut s = Neumaier::default();
                    for j in c * CHUNK..((c + 1) * CHUNK).min(gas.len()) {
                        if in_b[j] {
                            continue;
                        }
                        let r = Body {
                            pos: gas.pos[j],
                            vel: [0.0; 3],
                            mass: gas.mass[j],
                            gas: Some((gas_eps[j], 0.0)),
                        };
                        s.add(r.mass * pair(a, &r));
                    }
                    s.total()
                })
                .collect();
            let mut rest = Neumaier::default();
            for c in chunks {
                rest.add(c);
            }
            for &k in &rest_sinks {
                rest.add(sinks_before.mass[k] * pair(a, &sink_body(sinks_before, k)));
            }
            w.add(a.mass * rest.total());
        }
        e.total() + g * w.total()
    };
    energy(&before) - energy(&after)
}

/// The change of the gravitational energy when the gas of `changed` takes new adaptive
/// softenings, from `eps_before` to `eps_after` (the same gas, same positions): with the
/// pair rule's mean of the two kernels (Price & Monaghan 2007, eq. 17) each particle's half
/// of its pairs changes alone, so
/// `dW = G sum_a m_a / 2 sum_b m_b [phi(r_ab, eps_a') - phi(r_ab, eps_a)]`, exactly, over
/// the `b` within the larger support. When gas leaves for a sink its neighbours' smoothing
/// lengths grow and this much energy appears that no force paid for (the global scheme's
/// booking measures it in the whole budget). `tree` over the current positions.
pub fn softening_change_energy(
    tree: &crate::tree::Tree,
    gas: &Particles,
    changed: &[usize],
    eps_before: &[f64],
    eps_after: &[f64],
    g: f64,
) -> f64 {
    let terms: Vec<f64> = changed
        .par_iter()
        .map(|&a| {
            let (h0, h1) = (
                SUPPORT_PER_EPS * eps_before[a],
                SUPPORT_PER_EPS * eps_after[a],
            );
            let r = h0.max(h1);
            let x = gas.pos[a];
            let mut ranges = Vec::new();
            crate::neighbours::ranges_within(tree, &x, &x, r, &mut ranges);
            let mut s = Neumaier::default();
            let mut js: Vec<usize> = ranges.into_iter().flatten().collect();
            js.sort_unstable();
            for j in js {
                if j == a {
                    continue;
                }
                let d = tree.boundary.separation(gas.pos[j], x);
                let r2 = dot(d, d);
                let dphi = potential_and_force(r2, h1).0 - potential_and_force(r2, h0).0;
                s.add(gas.mass[j] * dphi);
            }
            0.5 * gas.mass[a] * s.total()
        })
        .collect();
    let mut w = Neumaier::default();
    for t in terms {
        w.add(t);
    }
    g * w.total()
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::sinks::{remove_gas, Sink};

    /// Accretion of two gas particles onto a sink among other gas and another sink, and a new
    /// sink from a third: the booked energy equals the change of the whole budget, evaluated by direct summation
    /// over all pairs before and after (1e-13 relative: the two sides sum the same terms in
    /// different orders).
    #[test]
    fn booked_energy_is_the_change_of_the_direct_budget() {
        let sp = SinkParams {
            softening: 0.02,
            sink_sink_softening: 0.01,
            ..SinkParams::new(1e3, 0.1)
        };
        let g = 1.3;
        let n = 40;
        let mut rng = crate::ics::random::SplitMix64::new(7);
        let pos: Vec<[f64; 3]> = (0..n)
            .map(|_| [rng.next_f64(), rng.next_f64(), rng.next_f64()])
            .collect();
        let vel: Vec<[f64; 3]> = (0..n)
            .map(|_| [rng.next_f64() - 0.5, rng.next_f64() - 0.5, 0.0])
            .collect();
        let mut gas = Particles::from_state(pos, vel, vec![0.01; n]);
        gas.u = (0..n).map(|i| 1.0 + 0.01 * i as f64).collect();
        gas.rho = vec![2.0; n];
        let eps: Vec<f64> = (0..n).map(|i| 0.01 + 0.001 * i as f64).collect();
        let mut sinks = Sinks::default();
        for (id, x) in [(1u64, [0.3, 0.3, 0.3]), (2, [0.8, 0.2, 0.5])] {
            sinks.push(Sink {
                id,
                pos: x,
                vel: [0.1, -0.2, 0.05],
                mass: 0.3,
                r_acc: 0.1,
                spin: [0.0; 3],
                accreted_mass: 0.0,
                formation_time: 0.0,
                acc: [0.0; 3],
                pot: 0.0,
            });
        }
        // Direct budget: kinetic + thermal + all pairs.
        let direct = |gas: &Particles, eps: &[f64], s: &Sinks| {
            let mut bodies: Vec<Body> = (0..gas.len())
                .map(|i| Body {
                    pos: gas.pos[i],
                    vel: gas.vel[i],
                    mass: gas.mass[i],
                    gas: Some((eps[i], gas.u[i])),
                })
                .collect();
            for k in 0..s.len() {
                bodies.push(Body {
                    pos: s.pos[k],
                    vel: s.vel[k],
                    mass: s.mass[k],
                    gas: None,
                });
            }
            let mut e = 0.0;
            for (k, a) in bodies.iter().enumerate() {
                e += 0.5 * a.mass * dot(a.vel, a.vel) + a.gas.map_or(0.0, |x| a.mass * x.1);
                for b in &bodies[k + 1..] {
                    let d = sub(a.pos, b.pos);
                    let r2 = dot(d, d);
                    let phi = match (a.gas, b.gas) {
                        (Some((ea, _)), Some((eb, _))) => pair_potential_and_force(r2, ea, eb).0,
                        (None, None) => {
                            potential_and_force(r2, SUPPORT_PER_EPS * sp.sink_sink_softening).0
                        }
                        _ => potential_and_force(r2, SUPPORT_PER_EPS * sp.softening).0,
                    };
                    e += g * a.mass * b.mass * phi;
                }
            }
            e
        };
        let e0 = direct(&gas, &eps, &sinks);
        // Sink 1 takes gas 3 and 17: mass, momentum at the centre of mass (the merge of
        // accretion.rs, by hand).
        let removed = vec![3usize, 17];
        let mut after = sinks.clone();
        let (mut m, mut mx, mut mv) = (after.mass[0], [0.0; 3], [0.0; 3]);
        for k in 0..3 {
            mx[k] = after.mass[0] * after.pos[0][k];
            mv[k] = after.mass[0] * after.vel[0][k];
        }
        for &i in &removed {
            m += gas.mass[i];
            for k in 0..3 {
                mx[k] += gas.mass[i] * gas.pos[i][k];
                mv[k] += gas.mass[i] * gas.vel[i][k];
            }
        }
        after.mass[0] = m;
        after.pos[0] = [mx[0] / m, mx[1] / m, mx[2] / m];
        after.vel[0] = [mv[0] / m, mv[1] / m, mv[2] / m];
        // A new sink from gas 30 alone, moved a little (creation puts it at the group's
        // centre of mass).
        let removed = {
            let mut r = removed;
            r.push(30);
            r
        };
        after.push(Sink {
            id: 31,
            pos: [gas.pos[30][0] + 0.001, gas.pos[30][1], gas.pos[30][2]],
            vel: gas.vel[30],
            mass: gas.mass[30],
            ..after.get(0)
        });
        let booked = event_energy(&gas, &eps, &removed, &sinks, &after, &sp, 0.0, g);
        let mut gas_after = gas.clone();
        let kept = remove_gas(&mut gas_after, &removed);
        let eps_after: Vec<f64> = kept.iter().map(|&i| eps[i]).collect();
        let e1 = direct(&gas_after, &eps_after, &after);
        let rel = (booked - (e0 - e1)).abs() / e0.abs();
        assert!(rel < 1e-13, "booked {booked}, direct change {}", e0 - e1);
        assert!(
            booked.abs() > 1e-4 * e0.abs(),
            "a change too small to test: {booked}"
        );
    }
}
