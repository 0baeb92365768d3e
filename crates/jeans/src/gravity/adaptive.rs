//! Adaptive gravitational softening of the gas: each gas particle's softening kernel has the
//! support of its SPH kernel, `H = 2h` (Plummer-equivalent `eps = 2h/3`), with the correction
//! term of Price & Monaghan (2007, MNRAS 374, 1347, eqs. 26-28) that keeps the total energy
//! conserved although eps changes with h:
//!
//! `a_a += -(G/2) sum_b m_b [zeta_a/Omega_a grad_a W_ab(h_a) + zeta_b/Omega_b grad_a W_ab(h_b)]`,
//! `zeta_a = (dh_a/drho_a) sum_{b != a} m_b dphi_ab(h_a)/dh_a`, `dh/drho = -h/(3 rho)`.
//!
//! That term has the shape of the grad-h pressure force with `P_a/rho_a^2` replaced by
//! `G zeta_a / 2`, so the SPH force loop adds it ([`crate::hydro::force`], `extra`). The
//! softening kernel is Wendland C2 whatever the SPH kernel: the Lagrangian derivation needs
//! only that phi(r, h) and the density's h(rho) be the ones used, not that they share a
//! kernel (with the SPH kernel M4, the softened potential is not exactly that of the SPH
//! density field; energy and momentum are conserved all the same).
//!
//! The self term `b = a` is left out of zeta, as it is of the potential.

use super::softening::{potential_dh, SUPPORT_PER_EPS};
use crate::kernel::SUPPORT;
use crate::neighbours::{SphPairs, SymmetricSearch};
use crate::tree::Tree;
use crate::Particles;

/// Plummer-equivalent softening per unit h: softening support `3 eps` = SPH support `2h`.
pub const EPS_PER_H: f64 = SUPPORT / SUPPORT_PER_EPS;

/// The gas softenings `eps_a = (2/3) h_a`.
pub fn softening_from_h(h: &[f64]) -> Vec<f64> {
    h.iter().map(|&h| EPS_PER_H * h).collect()
}

/// `G zeta_a / 2` for every gas particle (tree order), the term the SPH force loop adds to
/// `P_a / rho_a^2`, by a pair walk of its own. Needs `h`, `rho` and the tree's `h_max` of
/// the current step. The force stage takes the same sums from the density solve
/// ([`crate::hydro::compute_density_active`]); this walk serves where no density pass
/// has just run (the start of a cycle of individual time steps).
pub fn correction_terms(tree: &Tree, p: &Particles, g: f64) -> Vec<f64> {
    let sum = dphi_dh_sums(tree, &p.pos, &p.mass, &p.h, None);
    correction_from_sums(p, g, &sum)
}

/// `sum_{b != a} m_b dphi(r_ab, H_a)/dH_a` of every particle over the symmetric pairs, or
/// of the `targets` only (the others' entries are partial).
pub(crate) fn dphi_dh_sums(
    tree: &Tree,
    pos: &[[f64; 3]],
    mass: &[f64],
    h: &[f64],
    targets: Option<&crate::tree::ActiveSet>,
) -> Vec<f64> {
    let visitor = DphiDh {
        pos,
        mass,
        support: h.iter().map(|&h| SUPPORT * h).collect(),
    };
    let mut sum = vec![0.0; pos.len()];
    let search = SymmetricSearch(&visitor);
    match targets {
        None => tree.mutual_walk(&search, &mut sum),
        Some(t) => tree.mutual_walk(&crate::tree::walk::OnTargets(&search, t), &mut sum),
    }
    sum
}

/// `G zeta_a / 2` from the sums `sum_{b != a} m_b dphi(r_ab, H_a)/dH_a` (the pair walk's
/// here, or the density solve's: [`crate::hydro::compute_density_active`]).
pub fn correction_from_sums(p: &Particles, g: f64, sum: &[f64]) -> Vec<f64> {
    (0..p.len())
        .map(|a| {
            // dphi/dh = 2 dphi/dH (H = 2h); dh/drho = -h/(3 rho).
            let zeta = -p.h[a] / (3.0 * p.rho[a]) * SUPPORT * sum[a];
            0.5 * g * zeta
        })
        .collect()
}

/// `sum_{b != a} m_b dphi(r_ab, H_a)/dH_a` over the pair walk.
struct DphiDh<'a> {
    pos: &'a [[f64; 3]],
    mass: &'a [f64],
    support: Vec<f64>,
}

impl SphPairs for DphiDh<'_> {
    type Acc = f64;

    #[inline(always)]
    fn position(&self, i: usize) -> [f64; 3] {
        self.pos[i]
    }

    #[inline(always)]
    fn support2(&self, i: usize) -> f64 {
        self.support[i] * self.support[i]
    }

    #[inline(always)]
    fn pair(&self, i: usize, j: usize, _d: [f64; 3], r2: f64, oi: &mut f64, oj: &mut f64) {
        let r = r2.sqrt();
        *oi += self.mass[j] * potential_dh(r, self.support[i]);
        *oj += self.mass[i] * potential_dh(r, self.support[j]);
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::boundary::Boundary;
    use crate::tree::{ActiveSet, SplitRule, DEFAULT_LEAF_SIZE};

    /// The pair walk's sums equal the brute-force double loop (every pair, 1e-13 relative:
    /// the same terms added in another order), on a cloud whose h varies by 10x.
    #[test]
    fn correction_terms_match_brute_force() {
        let mut rng = crate::ics::random::SplitMix64::new(5);
        let n = 600;
        let pos: Vec<[f64; 3]> = (0..n)
            .map(|_| {
                let s = 0.2 + rng.next_f64();
                [
                    s * (rng.next_f64() - 0.5),
                    s * (rng.next_f64() - 0.5),
                    s * (rng.next_f64() - 0.5),
                ]
            })
            .collect();
        let (tree0, order) =
            Tree::build(&pos, DEFAULT_LEAF_SIZE, SplitRule::Midpoint, Boundary::Open);
        let mut p = Particles::from_state(
            order.iter().map(|&i| pos[i]).collect(),
            vec![[0.0; 3]; n],
            (0..n).map(|i| 1.0 + (i % 3) as f64).collect(),
        );
        for a in 0..n {
            let r = (p.pos[a][0].powi(2) + p.pos[a][1].powi(2) + p.pos[a][2].powi(2)).sqrt();
            p.h[a] = 0.03 + 0.3 * r;
            p.rho[a] = 1.0 + r;
        }
        let mut tree = tree0;
        tree.update_h_max(&p.h);
        let got = correction_terms(&tree, &p, 2.0);
        for a in 0..n {
            let big_h = SUPPORT * p.h[a];
            let mut s = 0.0;
            for b in 0..n {
                if b != a {
                    let d = [
                        p.pos[a][0] - p.pos[b][0],
                        p.pos[a][1] - p.pos[b][1],
                        p.pos[a][2] - p.pos[b][2],
                    ];
                    let r = (d[0] * d[0] + d[1] * d[1] + d[2] * d[2]).sqrt();
                    s += p.mass[b] * 2.0 * potential_dh(r, big_h);
                }
            }
            let want = 0.5 * 2.0 * (-p.h[a] / (3.0 * p.rho[a])) * s;
            assert!(
                (got[a] - want).abs() <= 1e-13 * want.abs().max(1e-300),
                "particle {a}: {} vs {want}",
                got[a]
            );
        }
    }

    /// The density solve's sums (its neighbour list at the accepted h) give the pair walk's
    /// correction terms, to rounding (1e-12 relative: the same terms in another order), on a
    /// centrally condensed cloud, for all particles and for an active subset.
    #[test]
    fn density_sums_match_the_pair_walk() {
        use crate::hydro::{compute_density_active, DensityParams};
        use crate::kernel::WendlandC2;
        let mut rng = crate::ics::random::SplitMix64::new(9);
        let n = 3000;
        let pos: Vec<[f64; 3]> = (0..n)
            .map(|_| {
                let s = 0.05 + rng.next_f64().powi(3);
                [
                    s * (rng.next_f64() - 0.5),
                    s * (rng.next_f64() - 0.5),
                    s * (rng.next_f64() - 0.5),
                ]
            })
            .collect();
        let (mut tree, order) =
            Tree::build(&pos, DEFAULT_LEAF_SIZE, SplitRule::Midpoint, Boundary::Open);
        let mut p = Particles::from_state(
            order.iter().map(|&i| pos[i]).collect(),
            vec![[0.0; 3]; n],
            vec![1.0 / n as f64; n],
        );
        p.h = vec![0.02; n];
        tree.update_h_max(&p.h);
        let params = DensityParams::default();
        let mut sums = Vec::new();
        compute_density_active::<WendlandC2>(&tree, &mut p, &params, None, Some(&mut sums));
        tree.update_h_max(&p.h);
        let walk = correction_terms(&tree, &p, 1.5);
        let from_density = correction_from_sums(&p, 1.5, &sums);
        let close = |a: f64, b: f64| (a - b).abs() <= 1e-12 * a.abs().max(b.abs()).max(1e-300);
        for i in 0..n {
            assert!(
                close(walk[i], from_density[i]),
                "{i}: {} vs {}",
                walk[i],
                from_density[i]
            );
        }
        // An active particle's sum runs over all its neighbours, active or not: the full
        // walk's value. (The h are the solved ones, so the active pass solves them again.)
        let set = ActiveSet::new((0..n).map(|i| i % 7 == 3).collect());
        compute_density_active::<WendlandC2>(&tree, &mut p, &params, Some(&set), Some(&mut sums));
        tree.update_h_max(&p.h);
        let walk = correction_terms(&tree, &p, 1.5);
        let from_density = correction_from_sums(&p, 1.5, &sums);
        for i in (0..n).filter(|&i| set.mask[i]) {
            assert!(
                close(walk[i], from_density[i]),
                "{i}: {} vs {}",
                walk[i],
                from_density[i]
            );
        }
    }
}
