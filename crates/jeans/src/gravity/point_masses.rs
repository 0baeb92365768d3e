//! Gravity between the particles of a tree (the gas) and a few point masses outside it (sink
//! particles), both ways, through the FMM's expansions on the particles' tree: walk work
//! `O(N_points log N)` plus one upward and one downward pass over the tree, against
//! `O(N_points N)` for the direct sum.
//!
//! Each point is a cell of radius zero, as a particle is in the FMM's particle-cell
//! interactions (Dehnen 2002, J. Comput. Phys. 179, 27: the mutual M2L with a one-point cell). The
//! particles' tree is walked top-down once, with the list of points that no ancestor has
//! accepted:
//!
//! * a cell B that passes the acceptance test for point s (`r_B / theta_s < d` and
//!   `d - r_B > max(H_s, H_B)`, the softening supports, so that every pair it stands for is
//!   Newtonian) acts on the point by its multipoles (M2P) and takes the point's field into
//!   its local expansion (P2L), both from one set of derivatives
//!   ([`super::multipole::Tables::m2p_p2l_reduced`]); the local expansion goes on down the
//!   tree (L2L) to the particles (L2P);
//! * a gravity leaf that fails the test takes the point pair by pair with the softened
//!   kernel (P2P), each pair evaluated once for both sides.
//!
//! The scheme is mutual, so the total force between points and particles vanishes to
//! round-off.
//!
//! Subtrees run in parallel over disjoint particles; each returns its field at the points
//! of its list, and a node adds its children's as left + right. Each node takes its
//! parent's shifted expansion, then its P2Ls in point order; each particle its L2P, then
//! its P2P terms in point order. Every sum is thus in an order fixed by the tree and the
//! points: the same bits for any thread count. With a subset of targets the subtrees
//! without one compute the points' side alone (M2P without P2L, no L2L or L2P): the points
//! always feel every particle, and a target's expansion, which depends on its ancestors
//! alone, has the full solve's bits.
//!
//! The acceptance is geometric, `theta_s` being [`POINT_THETA_FRACTION`] of the gas-gas
//! opening angle (theta(M) from it with [`GravityParams::mass_dependent_theta`]);
//! [`GravityParams::tolerance`] is not used here.

use super::fmm::{
    check, set_critical_radii, upward, GravityLeaves, GravityParams, Softening, TASK_CUTOFF,
};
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

/// The points' opening angle per unit [`GravityParams::theta`]. A point's field can dominate
/// the particles near it (a sink outweighs a gas particle by orders of magnitude), where a
/// single P2L then carries the whole error of that particle's field, up to
/// `theta^(p+1) / (1 - theta)` (the gas-gas field near a particle is P2P, its expansion
/// errors many small ones). Half the opening angle brings the 99th percentile of the sinks'
/// field error at the gas near that of the gas-gas FMM at theta (`jeans bench sinks`, N =
/// 1e5, 1 to 100 sinks, p = 5, theta 0.55: 7.6e-4 to 1.5e-3; 2.9e-2 to 4.0e-2 with the
/// full 0.55; the gas-gas FMM: 5.2e-4; docs/sinks.md).
pub const POINT_THETA_FRACTION: f64 = 0.5;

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
    let mut up = upward(tree, &leaves, &t, pos, mass, Softening::Each(eps));
    let narrow = GravityParams {
        theta: POINT_THETA_FRACTION * params.theta,
        ..*params
    };
    set_critical_radii(&mut up, &narrow);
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
    let mut parts = vec![Field::default(); n];
    let all: Vec<u32> = (0..ns as u32).collect();
    let mut counts = (0, 0);
    let on_points = w.down(0, &all, None, &mut parts, &mut counts);
    (out.m2p, out.p2p_pairs) = counts;
    for (s, f) in on_points.iter().enumerate() {
        out.point_acc[s] = f.acc;
        out.point_pot[s] = f.pot;
    }
    for (i, f) in parts.iter().enumerate() {
        out.acc[i] = f.acc;
        out.pot[i] = f.pot;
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
    /// By slot ([`Self::geom`] by node).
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
    /// The FMM's geometry of visited node b (stored by slot).
    #[inline]
    fn geom(&self, b: usize) -> &super::fmm::Geom {
        &self.geom[self.slot[b] as usize]
    }

    /// `x_s - z_B` if point s and cell b are accepted for M2P/P2L: point s is a side of
    /// radius zero in the FMM's test, and beyond both softenings.
    #[inline]
    fn accept(&self, s: usize, b: usize) -> Option<[f64; 3]> {
        let (x, g) = (self.points.pos[s], self.geom(b));
        let r = [x[0] - g.z[0], x[1] - g.z[1], x[2] - g.z[2]];
        let dist = (r[0] * r[0] + r[1] * r[1] + r[2] * r[2]).sqrt();
        (g.rcrit < dist && dist - g.rmax > g.hsoft.max(self.support[s])).then_some(r)
    }

    /// The softened pair of particle j and point s: `d = x_j - x_s`, `G f` and `G phi`.
    #[inline]
    fn pair(&self, j: usize, s: usize) -> ([f64; 3], f64, f64) {
        let (xj, xs) = (self.pos[j], self.points.pos[s]);
        let d = [xj[0] - xs[0], xj[1] - xs[1], xj[2] - xs[2]];
        let r2 = d[0] * d[0] + d[1] * d[1] + d[2] * d[2];
        let (phi, f) = pair_potential_and_force(r2, self.eps[j], self.points.eps[s]);
        (d, self.g * f, self.g * phi)
    }

    /// Whether node b holds a target.
    fn has_targets(&self, b: usize) -> bool {
        let r = self.tree.nodes[b].range();
        self.before[r.end] > self.before[r.start]
    }

    /// Subtree b against the points of `list` (those no ancestor accepted, increasing), both
    /// ways. `parent` is the parent's full local expansion and centre (None while no point
    /// has been accepted above, or below no target); `parts` the subtree's particles, which
    /// take the points' field where they are targets. Returns the subtree's field at each
    /// point of `list` (in its order): its own M2P where b accepts the point, else the sum
    /// of its children's (left + right, a fixed order) or, at a leaf, the P2P sum.
    fn down(
        &self,
        b: usize,
        list: &[u32],
        parent: Option<(&[f64], [f64; 3])>,
        parts: &mut [Field],
        counts: &mut (u64, u64),
    ) -> Vec<Field> {
        let (t, nt, nc) = (self.t, self.t.len(), self.t.compact_len());
        let z = self.geom(b).z;
        // Below no target only the points' side is computed: M2P without P2L, no L2L.
        let wanted = self.has_targets(b);
        let mut compact = [0.0; MAX_NC];
        let mut full = [0.0; MAX_NT];
        let mut has = false;
        if let (true, Some((pl, zp))) = (wanted, parent) {
            t.l2l(
                pl,
                [z[0] - zp[0], z[1] - zp[1], z[2] - zp[2]],
                &mut full[..nt],
            );
            // The shifted expansion is harmonic: its compact part carries it all.
            t.to_compact(&full[..nt], &mut compact[..nc]);
            has = true;
        }
        let mut out = vec![Field::default(); list.len()];
        // Points not accepted here, and their places in `list`.
        let mut rest = Vec::with_capacity(list.len());
        let mut at = Vec::with_capacity(list.len());
        let mut d = [0.0; MAX_NT];
        let mb = &self.reduced[self.slot[b] as usize * nc..][..nc];
        for (k, &s) in list.iter().enumerate() {
            let Some(r) = self.accept(s as usize, b) else {
                rest.push(s);
                at.push(k);
                continue;
            };
            // The point at z_B + R, R = x_s - z_B: M2P and P2L from one D(R).
            t.derivatives_reduced(r, &mut d[..nt]);
            let (phi, a) = if wanted {
                has = true;
                let ms = self.points.mass[s as usize];
                t.m2p_p2l_reduced(&d[..nt], self.g, ms, mb, &mut compact[..nc])
            } else {
                t.m2p_reduced(&d[..nt], self.g, mb)
            };
            out[k] = Field { acc: a, pot: phi };
            counts.0 += 1;
        }
        if has {
            t.local_from_compact(&compact[..nc], &mut full[..nt]);
        }
        let node = self.tree.nodes[b];
        if self.leaf[b] {
            let start = node.start as usize;
            let target = |j: usize| self.before[j + 1] > self.before[j];
            if has {
                for (k, o) in parts.iter_mut().enumerate() {
                    let j = start + k;
                    if target(j) {
                        let x = self.pos[j];
                        let (phi, a) = t.l2p(&full[..nt], [x[0] - z[0], x[1] - z[1], x[2] - z[2]]);
                        o.pot += phi;
                        for c in 0..3 {
                            o.acc[c] += a[c];
                        }
                    }
                }
            }
            for (&s, &k) in rest.iter().zip(&at) {
                let s = s as usize;
                let ms = self.points.mass[s];
                let os = &mut out[k];
                for (i, o) in parts.iter_mut().enumerate() {
                    let j = start + i;
                    // d = x_j - x_s: the point is pulled along +d, particle j along -d.
                    let (d, gf, gphi) = self.pair(j, s);
                    let gm = gf * self.mass[j];
                    for c in 0..3 {
                        os.acc[c] += gm * d[c];
                    }
                    os.pot += self.mass[j] * gphi;
                    if target(j) {
                        let gm = gf * ms;
                        for c in 0..3 {
                            o.acc[c] -= gm * d[c];
                        }
                        o.pot += ms * gphi;
                    }
                }
                counts.1 += parts.len() as u64;
            }
            return out;
        }
        if rest.is_empty() && !has {
            return out;
        }
        let (l, r) = (b + 1, node.right as usize);
        let (pl, pr) = parts.split_at_mut(self.tree.nodes[l].count as usize);
        let here = has.then_some((&full[..nt], z));
        let (fl, fr) = if node.count as usize > TASK_CUTOFF {
            let mut cr = (0, 0);
            let (fl, fr) = rayon::join(
                || self.down(l, &rest, here, pl, counts),
                || self.down(r, &rest, here, pr, &mut cr),
            );
            counts.0 += cr.0;
            counts.1 += cr.1;
            (fl, fr)
        } else {
            let fl = self.down(l, &rest, here, pl, counts);
            (fl, self.down(r, &rest, here, pr, counts))
        };
        for ((&k, a), c) in at.iter().zip(&fl).zip(&fr) {
            out[k] = Field {
                acc: [0, 1, 2].map(|i| a.acc[i] + c.acc[i]),
                pot: a.pot + c.pot,
            };
        }
        out
    }
}
