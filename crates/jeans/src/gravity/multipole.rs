//! Cartesian multipole and local expansions of the Newtonian potential to order p
//! (Dehnen 2002 JCP 179, 27; Dehnen 2014 ComAC 1:1, §2), with multi-indices `n = (n1,n2,n3)`,
//! `n! = n1! n2! n3!`, `x^n = x1^n1 x2^n2 x3^n3`:
//!
//! - multipoles about `z`: `M_n = sum_b m_b (x_b - z)^n / n!`;
//! - derivatives of the Green function `D_n(R) = d^n (1/|R|)`;
//! - a source cell B seen from a sink cell A (`R = z_A - z_B`) gives the local coefficients
//!   `L_k = -G sum_n (-1)^|n| M_n D_{n+k}(R)` with `|n| + |k| <= p`, so that
//!   `phi(z_A + t) = sum_k t^k/k! L_k`; the reverse interaction uses the same `D`
//!   (`D_m(-R) = (-1)^|m| D_m(R)`), which is what makes the M2L mutual and momentum exact.
//!
//! Coefficients are stored by increasing total order, then lexicographically.

use crate::arch::Lanes;
include!(concat!(env!("OUT_DIR"), "/fmm_kernels.rs"));

/// The largest supported expansion order.
pub const MAX_ORDER: usize = 8;

/// Index tables for one expansion order.
#[derive(Clone, Debug)]
pub struct Tables {
    pub order: usize,
    /// The multi-index of each coefficient.
    pub exps: Vec<[usize; 3]>,
    /// Total order `|n|` of each coefficient.
    pub degree: Vec<usize>,
    /// `1 / n!`.
    pub inv_fact: Vec<f64>,
    lookup: Vec<usize>,
    /// M2L terms `(k, n, n+k, (-1)^|n|, (-1)^|k|)` with `|n| + |k| <= p`.
    m2l: Vec<(u16, u16, u16, f64, f64)>,
    /// For each k, the range of its terms in `m2l` (they are stored grouped by k), so that
    /// each local coefficient is accumulated in a register and stored once.
    m2l_by_k: Vec<(usize, usize, usize)>,
    /// Shift terms `(n, k, n-k)` for `k <= n` (componentwise), used by M2M and L2L.
    shift: Vec<(u16, u16, u16)>,
    /// For each `n` of order >= 1, the axis the monomial recursion steps in.
    rec: Vec<Recurrence>,
    /// Multipole reduction by the trace identity of D (`sum_i D_{n + 2 e_i} = 0`):
    /// `(n, n - 2e_z + 2e_x, n - 2e_z + 2e_y)` for `n_z >= 2`, by decreasing `n_z`.
    fold: Vec<(u16, u16, u16)>,
    /// Local coefficients with `k_z >= 2` from harmonicity, by increasing `k_z`:
    /// `L_k = -L_{k - 2e_z + 2e_x} - L_{k - 2e_z + 2e_y}`.
    unfold: Vec<(u16, u16, u16)>,
    /// The coefficients with `n_z <= 1`, in table order: the `(p + 1)^2` that reduced
    /// multipoles and walk-time local expansions keep (the *compact* layout the reduced
    /// kernels read and write).
    pub compact: Vec<usize>,
}

#[derive(Clone, Debug)]
struct Recurrence {
    /// The first non-zero axis of the multi-index.
    i: usize,
    /// Indices of `n - e_j` per axis (NONE if absent).
    less1: [usize; 3],
}

const NONE: usize = usize::MAX;

impl Tables {
    pub fn new(order: usize) -> Tables {
        assert!(
            (1..=MAX_ORDER).contains(&order),
            "expansion order {order} outside 1..={MAX_ORDER}"
        );
        let p = order;
        let mut exps = Vec::new();
        for m in 0..=p {
            for i in (0..=m).rev() {
                for j in (0..=m - i).rev() {
                    exps.push([i, j, m - i - j]);
                }
            }
        }
        let side = p + 1;
        let mut lookup = vec![NONE; side * side * side];
        for (idx, e) in exps.iter().enumerate() {
            lookup[(e[0] * side + e[1]) * side + e[2]] = idx;
        }
        let fact = |n: usize| (1..=n).map(|v| v as f64).product::<f64>();
        let degree: Vec<usize> = exps.iter().map(|e| e[0] + e[1] + e[2]).collect();
        let inv_fact = exps
            .iter()
            .map(|e| 1.0 / (fact(e[0]) * fact(e[1]) * fact(e[2])))
            .collect();
        let mut t = Tables {
            order,
            exps,
            degree,
            inv_fact,
            lookup,
            m2l: Vec::new(),
            m2l_by_k: Vec::new(),
            shift: Vec::new(),
            rec: Vec::new(),
            fold: Vec::new(),
            unfold: Vec::new(),
            compact: Vec::new(),
        };
        let n_terms = t.exps.len();
        for k in 0..n_terms {
            for n in 0..n_terms {
                if t.degree[k] + t.degree[n] <= p {
                    let e = [
                        t.exps[k][0] + t.exps[n][0],
                        t.exps[k][1] + t.exps[n][1],
                        t.exps[k][2] + t.exps[n][2],
                    ];
                    let sign = if t.degree[n].is_multiple_of(2) {
                        1.0
                    } else {
                        -1.0
                    };
                    let sign_k = if t.degree[k].is_multiple_of(2) {
                        1.0
                    } else {
                        -1.0
                    };
                    t.m2l
                        .push((k as u16, n as u16, t.index(e) as u16, sign, sign_k));
                }
                let (en, ek) = (t.exps[n], t.exps[k]);
                if ek[0] <= en[0] && ek[1] <= en[1] && ek[2] <= en[2] {
                    t.shift.push((
                        n as u16,
                        k as u16,
                        t.index([en[0] - ek[0], en[1] - ek[1], en[2] - ek[2]]) as u16,
                    ));
                }
            }
        }
        let mut start = 0;
        for k in 0..n_terms {
            let end = start
                + t.m2l[start..]
                    .iter()
                    .take_while(|term| term.0 as usize == k)
                    .count();
            t.m2l_by_k.push((k, start, end));
            start = end;
        }
        t.rec.push(Recurrence {
            i: 0,
            less1: [NONE; 3],
        });
        for idx in 1..n_terms {
            let n = t.exps[idx];
            // The axis the derivative recursion (build.rs) and the monomials step in.
            let i = (0..3).find(|&i| n[i] > 0).unwrap();
            let mut less1 = [NONE; 3];
            for j in 0..3 {
                if n[j] >= 1 {
                    let mut e = n;
                    e[j] -= 1;
                    less1[j] = t.index(e);
                }
            }
            t.rec.push(Recurrence { i, less1 });
        }
        let mut high: Vec<usize> = (0..n_terms).filter(|&i| t.exps[i][2] >= 2).collect();
        high.sort_by_key(|&i| t.exps[i][2]);
        let pair = |t: &Tables, i: usize| {
            let [x, y, z] = t.exps[i];
            (
                i as u16,
                t.index([x + 2, y, z - 2]) as u16,
                t.index([x, y + 2, z - 2]) as u16,
            )
        };
        t.unfold = high.iter().map(|&i| pair(&t, i)).collect();
        t.fold = high.iter().rev().map(|&i| pair(&t, i)).collect();
        t.compact = (0..n_terms).filter(|&i| t.exps[i][2] <= 1).collect();
        debug_assert_eq!(t.compact.len(), (order + 1) * (order + 1));
        t
    }

    /// Number of coefficients in the compact layout, `(p + 1)^2`.
    pub fn compact_len(&self) -> usize {
        self.compact.len()
    }

    /// The compact layout of full coefficients `full` (reduced multipoles, or locals).
    pub fn to_compact(&self, full: &[f64], out: &mut [f64]) {
        for (o, &k) in out.iter_mut().zip(&self.compact) {
            *o = full[k];
        }
    }

    /// A full local expansion from its compact coefficients (`k_z <= 1`), completed by
    /// harmonicity ([`Tables::complete_local`]).
    pub fn local_from_compact(&self, compact: &[f64], full: &mut [f64]) {
        for (&c, &k) in compact.iter().zip(&self.compact) {
            full[k] = c;
        }
        self.complete_local(full);
    }

    /// Number of coefficients up to the order.
    pub fn len(&self) -> usize {
        self.exps.len()
    }

    pub fn is_empty(&self) -> bool {
        self.exps.is_empty()
    }

    /// Position of multi-index `e` (which must have `|e| <= p`).
    #[inline]
    pub fn index(&self, e: [usize; 3]) -> usize {
        let side = self.order + 1;
        self.lookup[(e[0] * side + e[1]) * side + e[2]]
    }

    /// `x^n / n!` for every coefficient.
    pub fn monomials(&self, x: [f64; 3], out: &mut [f64]) {
        out[0] = 1.0;
        for idx in 1..self.len() {
            let r = &self.rec[idx];
            // x^n/n! = x_i/n_i * x^(n-e_i)/(n-e_i)!
            let ni = self.exps[idx][r.i] as f64;
            out[idx] = out[r.less1[r.i]] * x[r.i] / ni;
        }
    }

    /// P2M: adds the multipoles of mass `m` at `x` about `z`.
    pub fn p2m(&self, m: f64, x: [f64; 3], z: [f64; 3], mult: &mut [f64]) {
        p2m_of_order(self.order, m, [x[0] - z[0], x[1] - z[1], x[2] - z[2]], mult);
    }

    /// M2M or L2L-type shift. M2M: `M'_n += sum_{k<=n} M_k delta^{n-k}/(n-k)!` with
    /// `delta = z_child - z_parent`. Implemented with the precomputed pairs.
    /// Straight-line code per order from `build.rs`; [`Tables::m2m_table`] is the reference.
    pub fn m2m(&self, child: &[f64], delta: [f64; 3], parent: &mut [f64]) {
        m2m_of_order(self.order, child, delta, parent);
    }

    /// [`Tables::m2m`] by the table of shift terms (the tests' reference).
    pub fn m2m_table(&self, child: &[f64], delta: [f64; 3], mono: &mut [f64], parent: &mut [f64]) {
        self.monomials(delta, mono);
        for &(n, k, nk) in &self.shift {
            parent[n as usize] += child[k as usize] * mono[nk as usize];
        }
    }

    /// L2L: `L'_j += sum_{k>=j} L_k delta^{k-j}/(k-j)!` with `delta = z_child - z_parent`.
    pub fn l2l(&self, parent: &[f64], delta: [f64; 3], child: &mut [f64]) {
        l2l_of_order(self.order, parent, delta, child);
    }

    /// [`Tables::l2l`] by the table of shift terms (the tests' reference).
    pub fn l2l_table(&self, parent: &[f64], delta: [f64; 3], mono: &mut [f64], child: &mut [f64]) {
        self.monomials(delta, mono);
        // In the (n, k, n-k) pairs, n plays k and k plays j here.
        for &(k, j, kj) in &self.shift {
            child[j as usize] += parent[k as usize] * mono[kj as usize];
        }
    }

    /// `D_n(R) = d^n (1/|R|)` for all `|n| <= p`, by the recursion obtained from
    /// `r^2 d_i(1/r) = -R_i / r` differentiated with Leibniz' rule:
    /// `r^2 D_n = -R_i D_{n-e_i} - m_i D_{n-2e_i} - sum_j (2 m_j R_j D_{n-e_j} + m_j (m_j-1) D_{n-2e_j})`
    /// with `m = n - e_i` (straight-line code per order, generated by `build.rs`).
    pub fn derivatives(&self, r: [f64; 3], d: &mut [f64]) {
        derivatives_of_order(self.order, r, d);
    }

    /// The derivatives with `n_z <= 2`, all that [`Tables::m2l_mutual_reduced`] reads (the
    /// others are left as they were).
    pub fn derivatives_reduced(&self, r: [f64; 3], d: &mut [f64]) {
        derivatives_reduced_of_order(self.order, r, d);
    }

    /// The reduced form of multipoles `m` (about the centre of mass) for
    /// [`Tables::m2l_mutual_reduced`]: since D is harmonic, a coefficient with `n_z >= 2` acts
    /// as minus itself at `n - 2e_z + 2e_x` and at `n - 2e_z + 2e_y`; folding leaves the
    /// `(2m + 1)` coefficients of each order m that have `n_z <= 1` (Dehnen 2014, §A: the
    /// traceless multipoles), and the M2L sums over those alone.
    pub fn reduce_multipoles(&self, m: &[f64], out: &mut [f64]) {
        out.copy_from_slice(m);
        for &(n, x, y) in &self.fold {
            let v = out[n as usize];
            out[x as usize] -= v;
            out[y as usize] -= v;
            out[n as usize] = 0.0;
        }
    }

    /// Fills the local coefficients with `k_z >= 2` from those with `k_z <= 1`: the local
    /// expansion of a potential harmonic in the cell is itself harmonic.
    pub fn complete_local(&self, l: &mut [f64]) {
        for &(k, x, y) in &self.unfold {
            l[k as usize] = -l[x as usize] - l[y as usize];
        }
    }

    /// The mutual M2L of [`Tables::m2l_mutual`] from reduced multipoles
    /// ([`Tables::reduce_multipoles`]) whose dipoles vanish (expansions about the centres of
    /// mass), into the local coefficients with `k_z <= 1` (complete them with
    /// [`Tables::local_from_compact`]). `ma`, `mb`, `la`, `lb` are in the compact layout
    /// ([`Tables::compact`]). Straight-line code generated per order by `build.rs`;
    /// for p = 5 it does 226 of the 462 products of the full form.
    #[inline]
    pub fn m2l_mutual_reduced(
        &self,
        d: &[f64],
        g: f64,
        ma: &[f64],
        mb: &[f64],
        la: &mut [f64],
        lb: &mut [f64],
    ) {
        m2l_mutual_reduced_of_order(self.order, d, g, ma, mb, la, lb);
    }

    /// The half of [`Tables::m2l_mutual_reduced`] that A receives from B's multipoles (for
    /// a pair whose B holds no sinks): its statements for `la` alone, so the same bits.
    #[inline]
    pub fn m2l_into_a_reduced(&self, d: &[f64], g: f64, mb: &[f64], la: &mut [f64]) {
        m2l_into_a_reduced_of_order(self.order, d, g, mb, la);
    }

    /// The half of [`Tables::m2l_mutual_reduced`] that B receives from A's multipoles (the
    /// same `d = D(z_A - z_B)`), the same bits.
    #[inline]
    pub fn m2l_into_b_reduced(&self, d: &[f64], g: f64, ma: &[f64], lb: &mut [f64]) {
        m2l_into_b_reduced_of_order(self.order, d, g, ma, lb);
    }

    /// Mutual M2L between cells A and B with `D = D(z_A - z_B)`: adds to both local
    /// expansions (G included).
    pub fn m2l_mutual(
        &self,
        d: &[f64],
        g: f64,
        ma: &[f64],
        mb: &[f64],
        la: &mut [f64],
        lb: &mut [f64],
    ) {
        for &(k, start, end) in &self.m2l_by_k {
            let (mut sa, mut sb) = (0.0, 0.0);
            let mut sign_k = 1.0;
            for &(_, n, nk, sign, sk) in &self.m2l[start..end] {
                let dv = d[nk as usize];
                sa += sign * mb[n as usize] * dv;
                sb += ma[n as usize] * dv;
                sign_k = sk;
            }
            la[k] -= g * sa;
            lb[k] -= g * sign_k * sb;
        }
    }

    /// Mutual interaction of one particle (mass `mi` at `z_B + R`, `d = D(R)` from
    /// [`Tables::derivatives_reduced`]) with cell B's reduced multipoles `mb`: returns the
    /// particle's potential and acceleration (M2P) and adds the particle's field to B's
    /// local coefficients with `k_z <= 1` (P2L). It is the mutual M2L with a one-point cell,
    /// so momentum is conserved exactly as there. `mb` and `lb` are compact.
    #[inline]
    pub fn m2p_p2l_reduced(
        &self,
        d: &[f64],
        g: f64,
        mi: f64,
        mb: &[f64],
        lb: &mut [f64],
    ) -> (f64, [f64; 3]) {
        let [phi, ax, ay, az] = m2p_p2l_reduced_of_order(self.order, d, g, mi, mb, lb);
        (phi, [ax, ay, az])
    }

    /// The M2P half of [`Tables::m2p_p2l_reduced`] alone (for a cell B without sinks): the
    /// particle's potential and acceleration, the same bits.
    #[inline]
    pub fn m2p_reduced(&self, d: &[f64], g: f64, mb: &[f64]) -> (f64, [f64; 3]) {
        let [phi, ax, ay, az] = m2p_reduced_of_order(self.order, d, g, mb);
        (phi, [ax, ay, az])
    }

    /// The P2L half of [`Tables::m2p_p2l_reduced`] alone (for a particle that is no sink):
    /// adds to `lb` what that does, the same bits.
    #[inline]
    pub fn p2l_reduced(&self, d: &[f64], g: f64, mi: f64, lb: &mut [f64]) {
        p2l_reduced_of_order(self.order, d, g, mi, lb);
    }

    /// One-sided M2L: the local expansion at A due to B's multipoles.
    pub fn m2l(&self, d: &[f64], g: f64, mb: &[f64], la: &mut [f64]) {
        for &(k, n, nk, sign, _) in &self.m2l {
            la[k as usize] -= g * sign * mb[n as usize] * d[nk as usize];
        }
    }

    /// L2P: potential and acceleration at `z + t`: `phi = sum_k t^k/k! L_k`,
    /// `a_i = -sum_j t^j/j! L_{j+e_i}`.
    pub fn l2p(&self, l: &[f64], t: [f64; 3]) -> (f64, [f64; 3]) {
        let [phi, ax, ay, az] = l2p_of_order(self.order, l, t);
        (phi, [ax, ay, az])
    }

    /// [`Tables::l2p`] by index loops (the tests' reference).
    pub fn l2p_table(&self, l: &[f64], t: [f64; 3], mono: &mut [f64]) -> (f64, [f64; 3]) {
        self.monomials(t, mono);
        let mut phi = 0.0;
        let mut acc = [0.0; 3];
        for idx in 0..self.len() {
            phi += mono[idx] * l[idx];
            if self.degree[idx] < self.order {
                let e = self.exps[idx];
                for i in 0..3 {
                    let mut f = e;
                    f[i] += 1;
                    acc[i] -= mono[idx] * l[self.index(f)];
                }
            }
        }
        (phi, acc)
    }
}

#[cfg(test)]
pub(super) mod tests {
    use super::*;
    use crate::ics::random::SplitMix64;

    /// Random multipoles in [-0.5, 0.5) with the zero dipole of an expansion about the centre
    /// of mass.
    pub(crate) fn random_moments(t: &Tables, rng: &mut SplitMix64) -> Vec<f64> {
        (0..t.len())
            .map(|i| {
                if t.degree[i] == 1 {
                    0.0
                } else {
                    rng.next_f64() - 0.5
                }
            })
            .collect()
    }

    /// The generated P2M, M2M, L2L and L2P equal the table loops to rounding (1e-13
    /// relative to the largest term: the two sum the same products in another order, and
    /// the monomials multiply by 1/n_i where the tables divide by n_i).
    #[test]
    fn generated_shifts_equal_the_tables() {
        let mut rng = SplitMix64::new(11);
        for p in 1..=8 {
            let t = Tables::new(p);
            let nt = t.len();
            let mut mono = vec![0.0; nt];
            let v: Vec<f64> = (0..nt).map(|_| rng.next_f64() - 0.5).collect();
            let x = [0.3, -0.2, 0.45];
            let close = |a: &[f64], b: &[f64]| {
                let scale = b.iter().fold(0.0f64, |m, v| m.max(v.abs()));
                a.iter().zip(b).all(|(x, y)| (x - y).abs() <= 1e-13 * scale)
            };
            let (mut a, mut b) = (vec![0.0; nt], vec![0.0; nt]);
            t.m2m(&v, x, &mut a);
            t.m2m_table(&v, x, &mut mono, &mut b);
            assert!(close(&a, &b), "m2m order {p}");
            let (mut a, mut b) = (vec![0.0; nt], vec![0.0; nt]);
            t.l2l(&v, x, &mut a);
            t.l2l_table(&v, x, &mut mono, &mut b);
            assert!(close(&a, &b), "l2l order {p}");
            let (pa, aa) = t.l2p(&v, x);
            let (pb, ab) = t.l2p_table(&v, x, &mut mono);
            assert!(
                close(&[pa, aa[0], aa[1], aa[2]], &[pb, ab[0], ab[1], ab[2]]),
                "l2p order {p}"
            );
            let mut a = vec![0.0; nt];
            t.p2m(0.7, x, [0.0; 3], &mut a);
            t.monomials(x, &mut mono);
            let b: Vec<f64> = mono.iter().map(|m| 0.7 * m).collect();
            assert!(close(&a, &b), "p2m order {p}");
        }
    }

    #[test]
    fn derivatives_match_closed_forms_and_are_harmonic() {
        let t = Tables::new(6);
        let r = [0.3, -0.7, 1.1];
        let mut d = vec![0.0; t.len()];
        t.derivatives(r, &mut d);
        let rn = (r[0] * r[0] + r[1] * r[1] + r[2] * r[2]).sqrt();
        // Closed forms to round-off (1e-13 relative).
        let close = |a: f64, b: f64| (a - b).abs() <= 1e-13 * b.abs().max(1e-300);
        assert!(close(d[0], 1.0 / rn));
        assert!(close(d[t.index([1, 0, 0])], -r[0] / rn.powi(3)));
        assert!(close(
            d[t.index([2, 0, 0])],
            3.0 * r[0] * r[0] / rn.powi(5) - 1.0 / rn.powi(3)
        ));
        assert!(close(d[t.index([1, 1, 0])], 3.0 * r[0] * r[1] / rn.powi(5)));
        // 1/r is harmonic: sum_i D_{n + 2 e_i} = 0 for every n (to round-off of the
        // individual terms).
        for idx in 0..t.len() {
            let n = t.exps[idx];
            if t.degree[idx] + 2 > t.order {
                continue;
            }
            let terms: Vec<f64> = (0..3)
                .map(|i| {
                    let mut e = n;
                    e[i] += 2;
                    d[t.index(e)]
                })
                .collect();
            let scale: f64 = terms.iter().map(|v| v.abs()).sum();
            assert!(
                terms.iter().sum::<f64>().abs() <= 1e-12 * scale,
                "not harmonic at {n:?}"
            );
        }
        // Each derivative against a central difference of the one below it (1e-6 relative).
        let h = 1e-6;
        for idx in 1..t.len() {
            let n = t.exps[idx];
            let i = (0..3).find(|&i| n[i] > 0).unwrap();
            let mut lower = n;
            lower[i] -= 1;
            let li = t.index(lower);
            let (mut rp, mut rm) = (r, r);
            rp[i] += h;
            rm[i] -= h;
            let (mut dp, mut dm) = (vec![0.0; t.len()], vec![0.0; t.len()]);
            t.derivatives(rp, &mut dp);
            t.derivatives(rm, &mut dm);
            let fd = (dp[li] - dm[li]) / (2.0 * h);
            assert!(
                (fd - d[idx]).abs() <= 1e-6 * d[idx].abs().max(1e-3),
                "D{n:?}: {} vs fd {fd}",
                d[idx]
            );
        }
    }

    /// P2M -> M2M -> M2L -> L2L -> L2P against the direct sum for a source cluster and a sink
    /// cluster at distance 6 (cluster radii ~0.6): the error falls like theta^(p+1) with
    /// theta ~ 0.2, so by >= 3x per order (measured 4-7x); order 8 reaches 0.2^9 ~ 5e-7.
    #[test]
    fn expansions_converge_to_the_direct_sum() {
        let mut rng = SplitMix64::new(3);
        let src: Vec<([f64; 3], f64)> = (0..50)
            .map(|_| {
                (
                    [
                        rng.next_f64() - 0.5,
                        rng.next_f64() - 0.5,
                        rng.next_f64() - 0.5,
                    ],
                    0.5 + rng.next_f64(),
                )
            })
            .collect();
        let sink: Vec<[f64; 3]> = (0..20)
            .map(|_| {
                [
                    6.0 + rng.next_f64() - 0.5,
                    1.0 + rng.next_f64() - 0.5,
                    rng.next_f64() - 0.5,
                ]
            })
            .collect();
        let mut prev = f64::INFINITY;
        for p in 1..=8 {
            let t = Tables::new(p);
            // Two child cells of the source, shifted to the parent (M2M).
            let zc = [[-0.25, 0.0, 0.0], [0.25, 0.0, 0.0]];
            let zp = [0.05, 0.02, -0.03];
            let mut mp = vec![0.0; t.len()];
            for (c, z) in zc.iter().enumerate() {
                let mut mc = vec![0.0; t.len()];
                for (x, m) in src.iter().filter(|(x, _)| (x[0] < 0.0) == (c == 0)) {
                    t.p2m(*m, *x, *z, &mut mc);
                }
                t.m2m(&mc, [z[0] - zp[0], z[1] - zp[1], z[2] - zp[2]], &mut mp);
            }
            let za = [6.0, 1.0, 0.0];
            let mut d = vec![0.0; t.len()];
            t.derivatives([za[0] - zp[0], za[1] - zp[1], za[2] - zp[2]], &mut d);
            let mut la = vec![0.0; t.len()];
            t.m2l(&d, 1.0, &mp, &mut la);
            // L2L to a child centre, then L2P.
            let zchild = [6.1, 0.9, 0.05];
            let mut lc = vec![0.0; t.len()];
            t.l2l(
                &la,
                [zchild[0] - za[0], zchild[1] - za[1], zchild[2] - za[2]],
                &mut lc,
            );
            let mut worst: f64 = 0.0;
            for x in &sink {
                let (phi, acc) = t.l2p(&lc, [x[0] - zchild[0], x[1] - zchild[1], x[2] - zchild[2]]);
                let (mut phi_d, mut acc_d) = (0.0, [0.0; 3]);
                for (y, m) in &src {
                    let dd = [x[0] - y[0], x[1] - y[1], x[2] - y[2]];
                    let r = (dd[0] * dd[0] + dd[1] * dd[1] + dd[2] * dd[2]).sqrt();
                    phi_d -= m / r;
                    for k in 0..3 {
                        acc_d[k] -= m * dd[k] / (r * r * r);
                    }
                }
                let an = (acc_d[0] * acc_d[0] + acc_d[1] * acc_d[1] + acc_d[2] * acc_d[2]).sqrt();
                let ae = ((acc[0] - acc_d[0]).powi(2)
                    + (acc[1] - acc_d[1]).powi(2)
                    + (acc[2] - acc_d[2]).powi(2))
                .sqrt();
                worst = worst.max(ae / an).max(((phi - phi_d) / phi_d).abs());
            }
            println!("order {p}: worst relative error {worst:.2e}");
            assert!(
                worst < prev / 3.0 || worst < 1e-12,
                "order {p}: {worst} vs {prev}"
            );
            prev = worst;
        }
        assert!(prev < 2e-6);
    }

    /// The reduced mutual M2L (folded multipoles without dipole, completed locals) equals
    /// the full one to round-off for every order: it only uses that D is harmonic.
    #[test]
    fn reduced_m2l_equals_full() {
        let mut rng = SplitMix64::new(17);
        for p in 1..=MAX_ORDER {
            let t = Tables::new(p);
            let (ma, mb) = (random_moments(&t, &mut rng), random_moments(&t, &mut rng));
            let r = [1.3, -0.4, 0.9];
            let mut d = vec![0.0; t.len()];
            t.derivatives(r, &mut d);
            let (mut la, mut lb) = (vec![0.0; t.len()], vec![0.0; t.len()]);
            t.m2l_mutual(&d, 1.0, &ma, &mb, &mut la, &mut lb);
            let mut d_reduced = vec![f64::NAN; t.len()];
            t.derivatives_reduced(r, &mut d_reduced);
            for i in 0..t.len() {
                if t.exps[i][2] <= 2 {
                    assert_eq!(d_reduced[i], d[i]);
                }
            }
            let d = d_reduced;
            let nc = t.compact_len();
            let compact = |m: &[f64]| {
                let mut r = vec![0.0; t.len()];
                t.reduce_multipoles(m, &mut r);
                let mut c = vec![0.0; nc];
                t.to_compact(&r, &mut c);
                c
            };
            let (ra, rb) = (compact(&ma), compact(&mb));
            let (mut ca, mut cb) = (vec![0.0; nc], vec![0.0; nc]);
            t.m2l_mutual_reduced(&d, 1.0, &ra, &rb, &mut ca, &mut cb);
            let (mut la2, mut lb2) = (vec![0.0; t.len()], vec![0.0; t.len()]);
            t.local_from_compact(&ca, &mut la2);
            t.local_from_compact(&cb, &mut lb2);
            // Round-off of sums of up to ~100 terms of size |M| |D| ~ 1: 1e-12 of the
            // largest coefficient.
            let scale = la.iter().chain(&lb).fold(0.0f64, |a, v| a.max(v.abs()));
            for i in 0..t.len() {
                assert!(
                    (la[i] - la2[i]).abs() <= 1e-12 * scale
                        && (lb[i] - lb2[i]).abs() <= 1e-12 * scale,
                    "p = {p}, coefficient {i}: {} {} vs {} {}",
                    la[i],
                    lb[i],
                    la2[i],
                    lb2[i]
                );
            }
        }
    }

    /// M2P + P2L equals the reduced mutual M2L with a one-point cell A (multipoles: its mass
    /// alone), whose local expansion gives phi = L_0 and a = -grad L at the point.
    #[test]
    fn m2p_p2l_equals_m2l_with_a_point() {
        let mut rng = SplitMix64::new(23);
        for p in 1..=MAX_ORDER {
            let t = Tables::new(p);
            let mb = random_moments(&t, &mut rng);
            let nc = t.compact_len();
            let mut full = vec![0.0; t.len()];
            t.reduce_multipoles(&mb, &mut full);
            let mut rb = vec![0.0; nc];
            t.to_compact(&full, &mut rb);
            let mut ma = vec![0.0; nc];
            ma[0] = 0.7;
            let r = [-0.8, 1.2, 0.5];
            let mut d = vec![0.0; t.len()];
            t.derivatives_reduced(r, &mut d);
            let (mut la, mut lb) = (vec![0.0; nc], vec![0.0; nc]);
            t.m2l_mutual_reduced(&d, 1.5, &ma, &rb, &mut la, &mut lb);
            let mut lb2 = vec![0.0; nc];
            let (phi, acc) = t.m2p_p2l_reduced(&d, 1.5, 0.7, &rb, &mut lb2);
            // The compact layout starts 1, x, y, z like the full one.
            assert_eq!(t.compact[..4], [0, 1, 2, 3]);
            assert_eq!(phi, la[0]);
            assert_eq!(acc[0], -la[1]);
            assert_eq!(acc[1], -la[2]);
            assert_eq!(acc[2], -la[3]);
            for i in 0..nc {
                assert!(
                    (lb[i] - lb2[i]).abs() <= 1e-15 * lb[i].abs(),
                    "p {p} coefficient {i}"
                );
            }
        }
    }

    /// Reduced compact multipoles (no dipole) of random moments.
    pub(crate) fn random_reduced(t: &Tables, rng: &mut SplitMix64) -> Vec<f64> {
        let m = random_moments(t, rng);
        let mut r = vec![0.0; t.len()];
        t.reduce_multipoles(&m, &mut r);
        let mut c = vec![0.0; t.compact_len()];
        t.to_compact(&r, &mut c);
        c
    }

    pub(crate) fn bits(v: &[f64]) -> Vec<u64> {
        v.iter().map(|x| x.to_bits()).collect()
    }

    /// The one-sided scalar kernels (M2L into A, into B; M2P alone, P2L alone) give their
    /// side exactly the bits of the mutual kernels, accumulating onto non-zero expansions.
    #[test]
    fn one_sided_kernels_equal_their_side_of_the_mutual_ones() {
        let mut rng = SplitMix64::new(41);
        for p in 1..=MAX_ORDER {
            let t = Tables::new(p);
            let nc = t.compact_len();
            for r in [[1.3, -0.4, 0.9], [-2.0, 0.7, -0.3], [0.1, 3.0, 1.7]] {
                let (ma, mb) = (random_reduced(&t, &mut rng), random_reduced(&t, &mut rng));
                let mut d = vec![0.0; t.len()];
                t.derivatives_reduced(r, &mut d);
                let la0: Vec<f64> = (0..nc).map(|_| rng.next_f64() - 0.5).collect();
                let lb0: Vec<f64> = (0..nc).map(|_| rng.next_f64() - 0.5).collect();
                let (mut la, mut lb) = (la0.clone(), lb0.clone());
                t.m2l_mutual_reduced(&d, 1.7, &ma, &mb, &mut la, &mut lb);
                let (mut la1, mut lb1) = (la0.clone(), lb0.clone());
                t.m2l_into_a_reduced(&d, 1.7, &mb, &mut la1);
                t.m2l_into_b_reduced(&d, 1.7, &ma, &mut lb1);
                assert_eq!(bits(&la1), bits(&la), "p {p}: M2L into a");
                assert_eq!(bits(&lb1), bits(&lb), "p {p}: M2L into b");
                let mut lb2 = lb0.clone();
                let (phi, acc) = t.m2p_p2l_reduced(&d, 1.7, 0.6, &mb, &mut lb2);
                let (phi1, acc1) = t.m2p_reduced(&d, 1.7, &mb);
                let mut lb3 = lb0.clone();
                t.p2l_reduced(&d, 1.7, 0.6, &mut lb3);
                assert_eq!(bits(&[phi1]), bits(&[phi]), "p {p}: M2P phi");
                assert_eq!(bits(&acc1), bits(&acc), "p {p}: M2P acc");
                assert_eq!(bits(&lb3), bits(&lb2), "p {p}: P2L");
            }
        }
    }

    /// The mutual M2L gives B exactly what a one-sided M2L from A would.
    #[test]
    fn mutual_m2l_equals_two_one_sided() {
        let t = Tables::new(5);
        let mut rng = SplitMix64::new(8);
        let ma: Vec<f64> = (0..t.len()).map(|_| rng.next_f64() - 0.5).collect();
        let mb: Vec<f64> = (0..t.len()).map(|_| rng.next_f64() - 0.5).collect();
        let r = [2.0, -1.0, 0.5];
        let mut d = vec![0.0; t.len()];
        t.derivatives(r, &mut d);
        let (mut la, mut lb) = (vec![0.0; t.len()], vec![0.0; t.len()]);
        t.m2l_mutual(&d, 1.0, &ma, &mb, &mut la, &mut lb);
        let mut dm = vec![0.0; t.len()];
        t.derivatives([-r[0], -r[1], -r[2]], &mut dm);
        let (mut la1, mut lb1) = (vec![0.0; t.len()], vec![0.0; t.len()]);
        t.m2l(&d, 1.0, &mb, &mut la1);
        t.m2l(&dm, 1.0, &ma, &mut lb1);
        for i in 0..t.len() {
            assert!((la[i] - la1[i]).abs() <= 1e-14 * la1[i].abs().max(1e-10));
            assert!(
                (lb[i] - lb1[i]).abs() <= 1e-13 * lb1[i].abs().max(1e-10),
                "{i}: {} vs {}",
                lb[i],
                lb1[i]
            );
        }
    }
}
