//! Direct O(N^2) summation of softened self-gravity: the reference that the multipole solver is
//! checked against.
//!
//! Every sum is compensated (Neumaier 1974) in f64, so the result is the correctly summed value
//! of the rounded pair terms: the error is a few ulps of `sum_b |term_b|`, ~1e-15 relative
//! unless the sum cancels. Targets are processed in parallel (rayon) but each target's sum runs
//! over the sources in index order on one thread, so results do not depend on the thread count.

use rayon::prelude::*;

use super::softening::pair_potential_and_force;

/// Result of a direct summation: one entry per target.
#[derive(Clone, Debug, PartialEq)]
pub struct DirectGravity {
    /// Accelerations `a_a = -G sum_b m_b f(r_ab) (x_a - x_b)`.
    pub acc: Vec<[f64; 3]>,
    /// Potentials `phi_a = G sum_b m_b phi(r_ab)` (negative; self excluded).
    pub pot: Vec<f64>,
}

/// Neumaier's improved Kahan–Babuška sum: exact to O(eps) of the result whatever the order and
/// magnitudes of the terms (plain Kahan loses the compensation when a term exceeds the sum).
#[derive(Clone, Copy, Default)]
struct Neumaier {
    sum: f64,
    comp: f64,
}

impl Neumaier {
    #[inline(always)]
    fn add(&mut self, x: f64) {
        let t = self.sum + x;
        // The rounding error of `sum + x`, recovered exactly from the larger operand.
        self.comp += if self.sum.abs() >= x.abs() {
            (self.sum - t) + x
        } else {
            (x - t) + self.sum
        };
        self.sum = t;
    }

    #[inline(always)]
    fn value(self) -> f64 {
        self.sum + self.comp
    }
}

/// Acceleration and potential at particle `a` due to every other particle, per unit `G`.
fn one_target(a: usize, pos: &[[f64; 3]], mass: &[f64], eps: &[f64]) -> ([f64; 3], f64) {
    let xa = pos[a];
    let mut acc = [Neumaier::default(); 3];
    let mut pot = Neumaier::default();
    for b in 0..pos.len() {
        if b == a {
            continue;
        }
        let xb = pos[b];
        // d_ab = -d_ba exactly, and the pair rule is symmetric, so pair terms are exact
        // negatives.
        let d = [xa[0] - xb[0], xa[1] - xb[1], xa[2] - xb[2]];
        let r2 = d[0] * d[0] + d[1] * d[1] + d[2] * d[2];
        let (phi, f) = pair_potential_and_force(r2, eps[a], eps[b]);
        let mf = mass[b] * f;
        for k in 0..3 {
            acc[k].add(mf * d[k]);
        }
        pot.add(mass[b] * phi);
    }
    (
        [-acc[0].value(), -acc[1].value(), -acc[2].value()],
        pot.value(),
    )
}

fn check_lengths(pos: &[[f64; 3]], mass: &[f64], eps: &[f64]) {
    assert_eq!(mass.len(), pos.len(), "mass and pos lengths differ");
    assert_eq!(eps.len(), pos.len(), "eps and pos lengths differ");
}

/// Direct-summation softened gravity of every particle due to all the others:
/// `acc_a = -G sum_{b != a} m_b f(r_ab) (x_a - x_b)`, `pot_a = G sum_{b != a} m_b phi(r_ab)`,
/// with the Wendland C2 softening, the mean of the kernels of supports `3 eps_a` and `3 eps_b`
/// (see [`super::softening::pair_potential_and_force`]).
///
/// Compensated sums, parallel over `a`, deterministic: bit-identical for any thread count and
/// to [`direct_gravity_at`] on the same targets. Coincident particles with `eps > 0` feel the
/// finite softened potential and no force from each other; with `eps == 0` they contribute
/// nothing to each other (no NaN). Panics if the slice lengths differ.
pub fn direct_gravity(pos: &[[f64; 3]], mass: &[f64], eps: &[f64], g: f64) -> DirectGravity {
    let targets: Vec<usize> = (0..pos.len()).collect();
    direct_gravity_at(&targets, pos, mass, eps, g)
}

/// [`direct_gravity`] for a subset of targets (indices into `pos`, in any order, repeats
/// allowed) against all sources: for checking large N on a sample. Entry `i` of the result
/// belongs to particle `targets[i]` and is bit-identical to entry `targets[i]` of
/// [`direct_gravity`]. Massless particles make convenient probes: they feel but exert nothing.
///
/// Panics if the slice lengths differ or a target is out of range.
pub fn direct_gravity_at(
    targets: &[usize],
    pos: &[[f64; 3]],
    mass: &[f64],
    eps: &[f64],
    g: f64,
) -> DirectGravity {
    check_lengths(pos, mass, eps);
    let per: Vec<([f64; 3], f64)> = targets
        .par_iter()
        .map(|&a| one_target(a, pos, mass, eps))
        .collect();
    DirectGravity {
        acc: per
            .iter()
            .map(|(a, _)| [g * a[0], g * a[1], g * a[2]])
            .collect(),
        pot: per.iter().map(|&(_, p)| g * p).collect(),
    }
}

/// Total potential energy `W = 1/2 sum_a m_a pot_a` (compensated), from `pot` of
/// [`direct_gravity`] over all particles.
pub fn potential_energy(mass: &[f64], pot: &[f64]) -> f64 {
    assert_eq!(mass.len(), pot.len(), "mass and pot lengths differ");
    let mut w = Neumaier::default();
    for (m, p) in mass.iter().zip(pot) {
        w.add(m * p);
    }
    0.5 * w.value()
}

#[cfg(test)]
mod tests {
    use super::super::softening::{force_factor, potential, SUPPORT_PER_EPS};
    use super::*;

    /// SplitMix64: a tiny deterministic generator, so that the tests need no crate.
    struct Rng(u64);
    impl Rng {
        fn next_u64(&mut self) -> u64 {
            self.0 = self.0.wrapping_add(0x9E37_79B9_7F4A_7C15);
            let mut z = self.0;
            z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
            z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
            z ^ (z >> 31)
        }
        /// Uniform in [0, 1).
        fn uniform(&mut self) -> f64 {
            (self.next_u64() >> 11) as f64 * (1.0 / (1u64 << 53) as f64)
        }
        /// Uniform on the unit sphere (Archimedes: z uniform).
        fn on_sphere(&mut self) -> [f64; 3] {
            let z = 2.0 * self.uniform() - 1.0;
            let ph = 2.0 * std::f64::consts::PI * self.uniform();
            let s = (1.0 - z * z).sqrt();
            [s * ph.cos(), s * ph.sin(), z]
        }
        /// Uniform in the unit ball.
        fn in_ball(&mut self) -> [f64; 3] {
            let r = self.uniform().cbrt();
            let u = self.on_sphere();
            [r * u[0], r * u[1], r * u[2]]
        }
    }

    fn norm(v: [f64; 3]) -> f64 {
        (v[0] * v[0] + v[1] * v[1] + v[2] * v[2]).sqrt()
    }

    fn rel(a: f64, b: f64) -> f64 {
        if a == b {
            0.0
        } else {
            (a - b).abs() / a.abs().max(b.abs())
        }
    }

    fn random_cloud(n: usize, seed: u64) -> (Vec<[f64; 3]>, Vec<f64>, Vec<f64>) {
        let mut rng = Rng(seed);
        let pos = (0..n).map(|_| rng.in_ball()).collect();
        let mass = (0..n).map(|_| 0.5 + rng.uniform()).collect();
        let eps = (0..n).map(|_| 0.01 + 0.04 * rng.uniform()).collect();
        (pos, mass, eps)
    }

    fn bits(d: &DirectGravity) -> Vec<u64> {
        d.acc
            .iter()
            .flat_map(|a| a.iter().map(|x| x.to_bits()))
            .chain(d.pot.iter().map(|p| p.to_bits()))
            .collect()
    }

    /// Two bodies beyond the softening: Newton. With exactly representable inputs
    /// (r = 4, powers of two in f) the result is exact, so bit for bit; with generic inputs
    /// each value is a handful of roundings from G m / r^2, 1e-15 relative, and the forces
    /// equal and opposite to the same.
    #[test]
    fn two_bodies() {
        let (m1, m2, g) = (3.0, 5.0, 0.5);
        let pos = [[1.0, 2.0, -1.0], [5.0, 2.0, -1.0]];
        let d = direct_gravity(&pos, &[m1, m2], &[0.1, 0.2], g);
        assert_eq!(d.acc[0], [g * m2 / 16.0, 0.0, 0.0]);
        assert_eq!(d.acc[1], [-g * m1 / 16.0, 0.0, 0.0]);
        assert_eq!(d.pot, vec![-g * m2 / 4.0, -g * m1 / 4.0]);
        assert_eq!(m1 * d.acc[0][0], -(m2 * d.acc[1][0]));
        assert_eq!(potential_energy(&[m1, m2], &d.pot), -g * m1 * m2 / 4.0);

        let (m1, m2, g) = (1.3e30, 0.7e30, 6.674e-11);
        let pos = [[0.1, -0.3, 0.7], [1.9, 0.4, -0.2]];
        let sep = [
            pos[0][0] - pos[1][0],
            pos[0][1] - pos[1][1],
            pos[0][2] - pos[1][2],
        ];
        let r = norm(sep);
        let d = direct_gravity(&pos, &[m1, m2], &[0.01, 0.02], g);
        assert!(rel(m1 * norm(d.acc[0]), g * m1 * m2 / (r * r)) < 1e-15);
        assert!(rel(m2 * norm(d.acc[1]), g * m1 * m2 / (r * r)) < 1e-15);
        for k in 0..3 {
            // Attractive: a_1 points from 1 towards 2.
            assert!(d.acc[0][k] * sep[k] <= 0.0);
            assert!(rel(m1 * d.acc[0][k], -m2 * d.acc[1][k]) < 1e-15);
        }
        assert!(rel(d.pot[0], -g * m2 / r) < 1e-15);

        // Inside the softening: the mean of the two kernels' force factors and potentials.
        let pos = [[0.0, 0.0, 0.0], [0.02, 0.0, 0.0]];
        let d = direct_gravity(&pos, &[2.0, 1.0], &[0.01, 0.02], 1.0);
        let (ha, hb) = (SUPPORT_PER_EPS * 0.01, SUPPORT_PER_EPS * 0.02);
        let f = 0.5 * (force_factor(0.02, ha) + force_factor(0.02, hb));
        let phi = 0.5 * (potential(0.02, ha) + potential(0.02, hb));
        assert!(rel(d.acc[0][0], 1.0 * f * 0.02) < 1e-15);
        assert!(rel(d.pot[1], 2.0 * phi) < 1e-15);
    }

    /// Pair terms are exact negatives (d_ab = -d_ba, symmetric pair rule) and each a's sum is correct
    /// to ~eps |a_a|, so sum_a m_a a_a is rounding noise ~ eps sqrt(N) |m a| against
    /// sum_a m_a |a_a| ~ N |m a|: ~1e-17 expected, < 1e-14 required.
    #[test]
    fn momentum_conserved() {
        let (pos, mass, eps) = random_cloud(1000, 1);
        let d = direct_gravity(&pos, &mass, &eps, 1.0);
        let mut p = [0.0f64; 3];
        let mut scale = 0.0;
        for a in 0..pos.len() {
            for k in 0..3 {
                p[k] += mass[a] * d.acc[a][k];
            }
            scale += mass[a] * norm(d.acc[a]);
        }
        let ratio = norm(p) / scale;
        eprintln!("|sum m a| / sum m |a| = {ratio:e}");
        assert!(ratio < 1e-14);
    }

    /// Uniform ball, N = 20000 random points, R = 1, M = 1, eps = 1e-3, against
    /// W = -3/5 G M^2 / R. W is a U-statistic of h(x, y) = 1/|x - y|; its relative standard
    /// deviation is sqrt(4 zeta_1 / N) / E[h], where E[h] = 6/5 and zeta_1 = Var_x E_y[h] =
    /// Var((3 - s^2) / 2) with s^2 of a uniform point: (1/4)(3/7 - 9/25) = 3/175. For N = 20000
    /// that is 1.5e-3, so 1% is ~6.5 sigma. Bias: the mean is (N - 1)/N of -3/5 (5e-5), and the
    /// softening changes E[1/r] by ~1.5 H^2 / 1.2 ~ 1e-5, both far below.
    #[test]
    fn uniform_sphere_energy() {
        let n = 20000;
        let mut rng = Rng(2);
        let pos: Vec<[f64; 3]> = (0..n).map(|_| rng.in_ball()).collect();
        let mass = vec![1.0 / n as f64; n];
        let eps = vec![1e-3; n];
        let d = direct_gravity(&pos, &mass, &eps, 1.0);
        let w = potential_energy(&mass, &d.pot);
        let w0 = -0.6;
        let sigma = (4.0 * 3.0 / 175.0 / n as f64).sqrt() / 1.2;
        let dev = w / w0 - 1.0;
        eprintln!(
            "W = {w}, relative deviation {dev:e} = {:.2} sigma",
            dev / sigma
        );
        assert!((sigma - 1.5e-3).abs() < 1e-4);
        assert!(dev.abs() < 0.01);
    }

    /// Thin shell: N = 20000 points uniform on the unit sphere, M = 1, probed by massless
    /// particles. For a probe at distance s the field is a sum of N iid terms of mean
    /// (shell theorem) 0 inside and -G M x / s^3 outside; the mean square deviation is
    /// (G M)^2 / N E|y - x|^-4 = (G M)^2 / (N (1 - s^2)^2) (the angular average of
    /// (1 + s^2 - 2 s mu)^-2 is (1 - s^2)^-2). Bound: 5 times that rms (|a| exceeds 5 rms of a
    /// 3D Gaussian with probability ~1e-17). Same for the potential: mean -G M inside, -G M/s
    /// outside; variance (G M)^2/N (ln|(1+s)/(1-s)| / (2 s) - <1/|y-x|>^2), zero at the centre.
    #[test]
    fn shell_theorem() {
        let n = 20000;
        let mut rng = Rng(3);
        let mut pos: Vec<[f64; 3]> = (0..n).map(|_| rng.on_sphere()).collect();
        let mut mass = vec![1.0 / n as f64; n];
        let probes: [[f64; 3]; 6] = [
            [0.0, 0.0, 0.0],
            [0.5, 0.0, 0.0],
            [0.0, -0.3, 0.4],
            [0.2, 0.6, -0.1],
            [2.0, 0.0, 0.0],
            [-1.5, 2.0, 3.0],
        ];
        let targets: Vec<usize> = (n..n + probes.len()).collect();
        pos.extend_from_slice(&probes);
        mass.extend(std::iter::repeat_n(0.0, probes.len()));
        let eps = vec![1e-3; pos.len()];
        let d = direct_gravity_at(&targets, &pos, &mass, &eps, 1.0);
        for (i, x) in probes.iter().enumerate() {
            let s = norm(*x);
            let rms = 1.0 / ((n as f64).sqrt() * (1.0 - s * s).abs());
            let (expect, pot0) = if s < 1.0 {
                ([0.0; 3], -1.0)
            } else {
                (
                    [-x[0] / s.powi(3), -x[1] / s.powi(3), -x[2] / s.powi(3)],
                    -1.0 / s,
                )
            };
            let err = norm([
                d.acc[i][0] - expect[0],
                d.acc[i][1] - expect[1],
                d.acc[i][2] - expect[2],
            ]);
            let inv_r2 = if s == 0.0 {
                1.0
            } else {
                ((1.0 + s) / (1.0 - s)).abs().ln() / (2.0 * s)
            };
            let pot_rms = ((inv_r2 - pot0 * pot0) / n as f64).sqrt();
            eprintln!(
                "s = {s:.3}: |a - a0| = {err:.2e} ({:.2} rms), pot - pot0 = {:.2e} (rms {pot_rms:.2e})",
                err / rms,
                d.pot[i] - pot0
            );
            assert!(err < 5.0 * rms, "probe {i}: {err} vs rms {rms}");
            // At the centre every shell point is at distance 1: only rounding is left.
            assert!((d.pot[i] - pot0).abs() < 5.0 * pot_rms + 1e-14);
            if s < 1.0 {
                // Small compared to G M / R^2 = 1.
                assert!(norm(d.acc[i]) < 0.05);
            }
        }
    }

    #[test]
    fn subset_matches_full_bit_for_bit() {
        let (pos, mass, eps) = random_cloud(500, 4);
        let full = direct_gravity(&pos, &mass, &eps, 1.7);
        let targets = [7, 0, 499, 7, 123, 250];
        let sub = direct_gravity_at(&targets, &pos, &mass, &eps, 1.7);
        for (i, &a) in targets.iter().enumerate() {
            for k in 0..3 {
                assert_eq!(sub.acc[i][k].to_bits(), full.acc[a][k].to_bits());
            }
            assert_eq!(sub.pot[i].to_bits(), full.pot[a].to_bits());
        }
        assert!(direct_gravity_at(&[], &pos, &mass, &eps, 1.0)
            .acc
            .is_empty());
    }

    #[test]
    fn independent_of_thread_count() {
        let (pos, mass, eps) = random_cloud(800, 5);
        let run = |t: usize| {
            rayon::ThreadPoolBuilder::new()
                .num_threads(t)
                .build()
                .unwrap()
                .install(|| direct_gravity(&pos, &mass, &eps, 1.0))
        };
        let one = bits(&run(1));
        assert_eq!(one, bits(&run(2)));
        assert_eq!(one, bits(&run(3)));
        assert_eq!(one, bits(&direct_gravity(&pos, &mass, &eps, 1.0)));
    }

    /// Coincident softened particles: finite; the pair's force is zero (d = 0) and its
    /// potential the softened -G m 3/H.
    #[test]
    fn coincident_softened_finite() {
        let pos = [[0.25, 0.5, 0.75], [0.25, 0.5, 0.75], [1.25, 0.5, 0.75]];
        let mass = [1.0, 2.0, 4.0];
        let eps = [0.05, 0.1, 0.01];
        let d = direct_gravity(&pos, &mass, &eps, 1.0);
        assert!(bits(&d).iter().all(|&b| f64::from_bits(b).is_finite()));
        // Particle 0: only the third particle pulls, along +x, from r = 1 (Newtonian).
        assert_eq!(d.acc[0], [4.0, 0.0, 0.0]);
        // The pair potential at r = 0 is the mean of -3/H over the two supports.
        let phi01 = 0.5 * (-3.0 / (SUPPORT_PER_EPS * 0.05) - 3.0 / (SUPPORT_PER_EPS * 0.1));
        assert!(rel(d.pot[0], -4.0 + 2.0 * phi01) < 1e-15);
        assert!(rel(d.pot[1], -4.0 + 1.0 * phi01) < 1e-15);
    }

    /// eps = 0 and coincident points: no NaN; the coincident pair contributes nothing.
    #[test]
    fn unsoftened_coincident_no_nan() {
        let pos = [[0.0; 3], [0.0; 3], [0.0; 3], [0.0, 2.0, 0.0]];
        let mass = [1.0, 1.0, 3.0, 8.0];
        let eps = [0.0; 4];
        let d = direct_gravity(&pos, &mass, &eps, 1.0);
        assert!(bits(&d).iter().all(|&b| !f64::from_bits(b).is_nan()));
        for a in 0..3 {
            assert_eq!(d.acc[a], [0.0, 2.0, 0.0]);
            assert_eq!(d.pot[a], -4.0);
        }
        // Particle 3 sees the three coincident masses (5 at distance 2).
        assert_eq!(d.acc[3], [0.0, -5.0 / 4.0, 0.0]);
        assert!(potential_energy(&mass, &d.pot).is_finite());
    }
}
