//! Gravity between the particles of a tree (the gas) and a few point masses outside it (sink
//! particles), both ways, through the FMM's expansions on the particles' tree, in
//! `O(N_points log N)` walk work plus one upward and one downward pass over the tree.
//!
//! Each point is a cell of radius zero, as a particle is in the FMM's particle-cell
//! interactions (Dehnen 2002, JCP 179, 27, §3; the mutual M2L with a one-point cell):
//!
//! * the point walks the tree from the root; a cell B that passes the acceptance test
//!   (`r_B / theta < d` and `d - r_B > max(H_point, H_B)`, the softening supports, so that
//!   every pair it stands for is Newtonian) acts by its multipoles at the point (M2P), a
//!   gravity leaf that fails it pair by pair with the softened kernel (P2P);
//! * the same pairs (point, cell) act the other way: the point's field enters B's local
//!   expansion (P2L), which the downward pass shifts to the leaves (L2L) and evaluates at
//!   the particles (L2P); a failed leaf's particles take the P2P terms.
//!
//! M2P and P2L together are [`super::multipole::Tables::m2p_p2l_reduced`], mutual, and the
//! P2P pair is evaluated once for both sides' separation (`x_j - x_s = -(x_s - x_j)`
//! exactly), so the total force between points and particles vanishes to round-off.
//!
//! The two directions are two passes, each with one writer per output: the points in
//! parallel (each walking the tree in pre-order), then the particles' tree top-down in
//! parallel over disjoint subtrees (each node taking its parent's shifted expansion, then
//! the P2Ls of its accepted points in point order). Every sum is thus in an order fixed by
//! the tree and the points alone: the same bits for any thread count. With a subset of
//! targets only their subtrees are visited; a node's expansion depends on its ancestors
//! alone, so each target takes the bits of the full solve. The points always feel all
//! particles.
//!
//! The acceptance is geometric (theta, or theta(M) with
//! [`GravityParams::mass_dependent_theta`]); [`GravityParams::tolerance`] is not used here.

use rayon::prelude::*;

use super::fmm::{check, set_critical_radii, upward, GravityLeaves, GravityParams, TASK_CUTOFF};
use super::multipole::Tables;
use super::softening::{pair_potential_and_force, SUPPORT_PER_EPS};
use crate::tree::Tree;

/// The point masses: positions, masses and Plummer-equivalent softenings.
#[derive(Clone, Copy, Debug)]
pub struct PointMasses<'a> {
    pub pos: &'a [[f64; 3]],
    pub mass: &'a [f64],
    pub eps: &'a [f64],
}

/// The particle-point interaction alone (no particle-particle, no point-point terms).
#[derive(Clone, Debug, Default, PartialEq)]
pub struct PointMassField {
    /// Acceleration and potential of each particle (tree order) due to the points; zero for
    /// particles that are not targets.
    pub acc: Vec<[f64; 3]>,
    pub pot: Vec<f64>,
    /// Acceleration and potential of each point due to all particles.
    pub point_acc: Vec<[f64; 3]>,
    pub point_pot: Vec<f64>,
    /// Accepted (point, cell) pairs, each one M2P and one P2L.
    pub m2p: u64,
    /// Point-particle pairs by the softened kernel.
    pub p2p_pairs: u64,
}

/// Largest number of coefficients (order 8) and of compact ones.
const MAX_NT: usize = 165;
const MAX_NC: usize = 81;

/// Gravity between the particles (tree order, `eps` Plummer-equivalent softenings) and the
/// `points`, both ways, with the pair rule of [`pair_potential_and_force`]. The particles'
/// side only for those of `active` (all if None); the points feel every particle.
/// Isolated boundary only; the checks of [`super::fmm::fmm_gravity`].
pub fn fmm_point_masses(
    tree: &Tree,
    pos: &[[f64; 3]],
    mass: &[f64],
    eps: &[f64],
    points: PointMasses,
    params: &GravityParams,
    active: Option<&[bool]>,
) -> Result<PointMassField, String> {
    check(tree, params)?;
    let (n, ns) = (pos.len(), points.pos.len());
    if mass.len() != n || eps.len() != n || active.is_some_and(|a| a.len() != n) {
        return Err(format!(
            "gravity: {n} positions, {} masses, {} softenings, {:?} activity flags",
            mass.len(),
            eps.len(),
            active.map(<[bool]>::len)
        ));
    }
    if points.mass.len() != ns || points.eps.len() != ns {
        return Err(format!(
            "gravity: {ns} point positions, {} masses, {} softenings",
            points.mass.len(),
            points.eps.len()
        ));
    }
    let mut out = PointMassField {
        acc: vec![[0.0; 3]; n],
        pot: vec![0.0; n],
        point_acc: vec![[0.0; 3]; ns],
        point_pot: vec![0.0; ns],
        ..PointMassField::default()
    };
    if n == 0 || ns == 0 {
        return Ok(out);
    }
    let leaves = GravityLeaves::new(tree, params.leaf_size);
    let t = Tables::new(params.order);
    let mut up = upward(tree, &leaves, &t, pos, mass, eps);
    set_critical_radii(&mut up, params);
    let mut before = Vec::with_capacity(n + 1);
    before.push(0u32);
    for i in 0..n {
        let on = active.is_none_or(|a| a[i]);
        before.push(before[i] + on as u32);
    }
    let w = Walk {
        tree,
        t: &t,
        geom: &up.geom,
        reduced: &up.reduced,
        slot: &up.slot,
        leaf: &leaves.leaf,
        pos,
        mass,
        eps,
        points,
        support: points.eps.iter().map(|&e| SUPPORT_PER_EPS * e).collect(),
        g: params.g,
        before: &before,
    };
    let on_points: Vec<(Field, u64, u64)> = (0..ns).into_par_iter().map(|s| w.at_point(s)).collect();
    for (s, (f, m2p, p2p)) in on_points.into_iter().enumerate() {
        out.point_acc[s] = f.acc;
        out.point_pot[s] = f.pot;
        out.m2p += m2p;
        out.p2p_pairs += p2p;
    }
    if before[n] > 0 {
        let mut parts = vec![Field::default(); n];
        let all: Vec<u32> = (0..ns as u32).collect();
        w.down(0, &all, None, &mut parts);
        for (i, f) in parts.iter().enumerate() {
            out.acc[i] = f.acc;
            out.pot[i] = f.pot;
        }
    }
    Ok(out)
}

#[derive(Clone, Copy, Debug, Default)]
struct Field {
    acc: [f64; 3],
    pot: f64,
}

struct Walk<'a> {
    tree: &'a Tree,
    t: &'a Tables,
    geom: &'a [super::fmm::Geom],
    reduced: &'a [f64],
    slot: &'a [u32],
    leaf: &'a [bool],
    pos: &'a [[f64; 3]],
    mass: &'a [f64],
    eps: &'a [f64],
    points: PointMasses<'a>,
    /// Softening support `3 eps` of each point.
    support: Vec<f64>,
    g: f64,
    /// Targets before each particle (`n + 1` entries).
    before: &'a [u32],
}

impl Walk<'_> {
    /// `x_s - z_B` if point s and cell b are accepted for M2P/P2L: point s is a side of
    /// radius zero in the FMM's test, and beyond both softenings.
    #[inline]
    fn accept(&self, s: usize, b: usize) -> Option<[f64; 3]> {
        let (x, g) = (self.points.pos[s], &self.geom[b]);
        let r = [x[0] - g.z[0], x[1] - g.z[1], x[2] - g.z[2]];
        let dist = (r[0] * r[0] + r[1] * r[1] + r[2] * r[2]).sqrt();
        (g.rcrit < dist && dist - g.rmax > g.hsoft.max(self.support[s])).then_some(r)
    }

    /// The softened pair of particle j and point s: `(G f, G phi)` and `d = x_j - x_s`.
    #[inline]
    fn pair(&self, j: usize, s: usize) -> ([f64; 3], f64, f64) {
        let (xj, xs) = (self.pos[j], self.points.pos[s]);
        let d = [xj[0] - xs[0], xj[1] - xs[1], xj[2] - xs[2]];
        let r2 = d[0] * d[0] + d[1] * d[1] + d[2] * d[2];
        let (phi, f) = pair_potential_and_force(r2, self.eps[j], self.points.eps[s]);
        (d, self.g * f, self.g * phi)
    }

    /// The field of all particles at point s, the cells in pre-order; with its M2P and P2P
    /// counts.
    fn at_point(&self, s: usize) -> (Field, u64, u64) {
        let (nt, nc) = (self.t.len(), self.t.compact_len());
        let mut d = [0.0; MAX_NT];
        let mut o = Field::default();
        let (mut m2p, mut p2p) = (0, 0);
        let mut stack = vec![0usize];
        while let Some(b) = stack.pop() {
            if let Some(r) = self.accept(s, b) {
                self.t.derivatives_reduced(r, &mut d[..nt]);
                let i = self.slot[b] as usize * nc;
                let (phi, a) = self.t.m2p_reduced(&d[..nt], self.g, &self.reduced[i..i + nc]);
                o.pot += phi;
                for k in 0..3 {
                    o.acc[k] += a[k];
                }
                m2p += 1;
            } else if self.leaf[b] {
                for j in self.tree.nodes[b].range() {
                    // d = x_j - x_s: the point is pulled along +d.
                    let (d, gf, gphi) = self.pair(j, s);
                    let gm = gf * self.mass[j];
                    for k in 0..3 {
                        o.acc[k] += gm * d[k];
                    }
                    o.pot += self.mass[j] * gphi;
                    p2p += 1;
                }
            } else {
                // Left child (b + 1) first.
                stack.push(self.tree.nodes[b].right as usize);
                stack.push(b + 1);
            }
        }
        (o, m2p, p2p)
    }

    /// Whether node b holds a target.
    fn has_targets(&self, b: usize) -> bool {
        let r = self.tree.nodes[b].range();
        self.before[r.end] > self.before[r.start]
    }

    /// The points' field at the targets of subtree b: `parent` is the parent's full local
    /// expansion and centre (None while no point has been accepted above), `list` the points
    /// not accepted by any ancestor, in increasing order; `parts` the subtree's particles.
    fn down(&self, b: usize, list: &[u32], parent: Option<(&[f64], [f64; 3])>, parts: &mut [Field]) {
        if !self.has_targets(b) {
            return;
        }
        let (t, nt, nc) = (self.t, self.t.len(), self.t.compact_len());
        let z = self.geom[b].z;
        let mut compact = [0.0; MAX_NC];
        let mut full = [0.0; MAX_NT];
        let mut has = false;
        if let Some((pl, zp)) = parent {
            t.l2l(pl, [z[0] - zp[0], z[1] - zp[1], z[2] - zp[2]], &mut full[..nt]);
            // The shifted expansion is harmonic: its compact part carries it all.
            t.to_compact(&full[..nt], &mut compact[..nc]);
            has = true;
        }
        let mut d = [0.0; MAX_NT];
        let mut rest = Vec::with_capacity(list.len());
        for &s in list {
            match self.accept(s as usize, b) {
                Some(r) => {
                    // The point at z_B + R, R = x_s - z_B: the D of its M2P.
                    t.derivatives_reduced(r, &mut d[..nt]);
                    let ms = self.points.mass[s as usize];
                    t.p2l_reduced(&d[..nt], self.g, ms, &mut compact[..nc]);
                    has = true;
                }
                None => rest.push(s),
            }
        }
        if has {
            t.local_from_compact(&compact[..nc], &mut full[..nt]);
        }
        let node = self.tree.nodes[b];
        if self.leaf[b] {
            let start = node.start as usize;
            for (k, o) in parts.iter_mut().enumerate() {
                let j = start + k;
                if self.before[j + 1] == self.before[j] {
                    continue;
                }
                if has {
                    let x = self.pos[j];
                    let (phi, a) = t.l2p(&full[..nt], [x[0] - z[0], x[1] - z[1], x[2] - z[2]]);
                    o.pot += phi;
                    for c in 0..3 {
                        o.acc[c] += a[c];
                    }
                }
                for &s in &rest {
                    let s = s as usize;
                    let (d, gf, gphi) = self.pair(j, s);
                    let gm = gf * self.points.mass[s];
                    for c in 0..3 {
                        o.acc[c] -= gm * d[c];
                    }
                    o.pot += self.points.mass[s] * gphi;
                }
            }
            return;
        }
        let (l, r) = (b + 1, node.right as usize);
        let (pl, pr) = parts.split_at_mut(self.tree.nodes[l].count as usize);
        let here = has.then_some((&full[..nt], z));
        if node.count as usize > TASK_CUTOFF {
            rayon::join(
                || self.down(l, &rest, here, pl),
                || self.down(r, &rest, here, pr),
            );
        } else {
            self.down(l, &rest, here, pl);
            self.down(r, &rest, here, pr);
        }
    }
}
