//! Multipole acceptance for cell pairs and particle-cell pairs: the opening angle theta, the
//! mass-dependent theta(M) (Dehnen 2002 JCP 179, 27, eq. 13) and the tolerance criterion.

use super::upward::{GravityLeaves, Upward};
use super::walk::Walk;
use super::GravityParams;
use crate::tree::Tree;

/// theta(M) per visited cell (Dehnen 2002 eq. 13, written for order p) and the MAC radii,
/// by slot (the root's is slot 0).
pub(in crate::gravity) fn set_critical_radii(up: &mut Upward, params: &GravityParams) {
    let p = params.order as i32;
    let t0 = params.theta;
    let total = up.geom[0].mass;
    let lhs0 = t0.powi(p + 2) / (1.0 - t0).powi(2);
    for i in 0..up.geom.len() {
        let theta = if params.mass_dependent_theta && total > 0.0 && up.geom[i].mass > 0.0 {
            let target = lhs0 * (up.geom[i].mass / total).powf(-1.0 / 3.0);
            // theta^(p+2)/(1-theta)^2 increases from 0 to infinity on (0, 1): bisect.
            let (mut lo, mut hi): (f64, f64) = (t0, 0.99);
            if hi.powi(p + 2) / (1.0 - hi).powi(2) <= target {
                hi
            } else {
                for _ in 0..60 {
                    let mid = 0.5 * (lo + hi);
                    if mid.powi(p + 2) / (1.0 - mid).powi(2) < target {
                        lo = mid;
                    } else {
                        hi = mid;
                    }
                }
                0.5 * (lo + hi)
            }
        } else {
            t0
        };
        up.geom[i].rcrit = up.geom[i].rmax / theta;
    }
}

/// One side of the multipole acceptance test: a cell, or a single particle (radius 0).
#[derive(Clone, Copy)]
pub(super) struct Side {
    pub(super) radius: f64,
    /// `radius / theta`.
    pub(super) rcrit: f64,
    pub(super) mass: f64,
    /// The node whose smallest |a| bounds this side's (tolerance criterion).
    pub(super) node: usize,
    /// Largest softening support.
    pub(super) soft: f64,
}

impl Walk<'_> {
    /// The separation `z_a - z_b` if cells a and b are accepted for an M2L
    /// ([`Self::acceptable`]).
    pub(super) fn accept(&self, a: usize, b: usize) -> Option<[f64; 3]> {
        let (za, zb) = (self.up.geom_of(a).z, self.up.geom_of(b).z);
        let r = [za[0] - zb[0], za[1] - zb[1], za[2] - zb[2]];
        let d2 = r[0] * r[0] + r[1] * r[1] + r[2] * r[2];
        let (ca, cb) = (self.cell(a), self.cell(b));
        if self.up.tolerance.is_none() {
            if let Some(yes) = clearly_acceptable(d2, ca, cb) {
                return yes.then_some(r);
            }
        }
        self.acceptable(d2.sqrt(), ca, cb).then_some(r)
    }

    /// A node as one side of the acceptance test.
    pub(super) fn cell(&self, i: usize) -> Side {
        let g = self.up.geom_of(i);
        Side {
            radius: g.rmax,
            rcrit: g.rcrit,
            mass: g.mass,
            node: i,
            soft: g.hsoft,
        }
    }

    /// Multipole acceptance of two sides at distance `dist` ([`acceptable`]).
    pub(super) fn acceptable(&self, dist: f64, a: Side, b: Side) -> bool {
        acceptable(&self.up.tolerance, dist, a, b)
    }
}

/// Multipole acceptance of two sides at distance `dist` between their expansion centres:
/// well separated by theta (or, with a tolerance, by the error estimate, with theta only
/// capping how close they may be so that the expansion converges), and beyond the
/// softening, so that the Newtonian expansion is exact for every pair it replaces.
pub(super) fn acceptable(
    tolerance: &Option<(f64, Vec<f64>, i32, f64)>,
    dist: f64,
    a: Side,
    b: Side,
) -> bool {
    let sum = a.radius + b.radius;
    let separated = match tolerance {
        Some((tol, amin, p, g)) => {
            let err = g * sum.powi(*p) / dist.powi(*p + 2);
            sum < 0.8 * dist
                && err * b.mass <= tol * amin[a.node]
                && err * a.mass <= tol * amin[b.node]
        }
        None => a.rcrit + b.rcrit < dist,
    };
    separated && dist - sum > a.soft.max(b.soft)
}

/// [`acceptable`] by the geometric criterion from the squared distance `d2`, where the
/// squares decide it with a margin far above their rounding (relative 1e-12): `None` near
/// the boundary, where the caller takes the square root and [`acceptable`], so the answer
/// is always [`acceptable`]'s. Most cell pairs are far from it; the square root's latency
/// was a quarter of the walk's decisions (perf).
#[inline(always)]
fn clearly_acceptable(d2: f64, a: Side, b: Side) -> Option<bool> {
    const M: f64 = 1e-12;
    let (lo, hi) = (d2 * (1.0 - M), d2 * (1.0 + M));
    // rcrit_a + rcrit_b < dist.
    let s = a.rcrit + b.rcrit;
    let s2 = s * s;
    if s2 > hi {
        return Some(false);
    }
    if !(s2 < lo) {
        return None;
    }
    // dist - (r_a + r_b) > h; with h = 0 implied by the above (rcrit >= r).
    let h = a.soft.max(b.soft);
    if h == 0.0 && a.rcrit >= a.radius && b.rcrit >= b.radius {
        return Some(true);
    }
    let t = a.radius + b.radius + h;
    let t2 = t * t;
    if t2 < lo {
        Some(true)
    } else if t2 > hi {
        Some(false)
    } else {
        None
    }
}

/// The smallest |a| of each visited node from a first solve's accelerations `acc` (tree
/// order): the tolerance criterion's bound of what a cell's error may be.
pub(super) fn smallest_acceleration(
    tree: &Tree,
    leaves: &GravityLeaves,
    acc: &[[f64; 3]],
) -> Vec<f64> {
    let mut amin = vec![f64::INFINITY; tree.nodes.len()];
    for i in (0..tree.nodes.len()).rev() {
        let node = tree.nodes[i];
        if !leaves.active[i] {
            continue;
        }
        amin[i] = if leaves.leaf[i] {
            node.range()
                .map(|a| (acc[a][0].powi(2) + acc[a][1].powi(2) + acc[a][2].powi(2)).sqrt())
                .fold(f64::INFINITY, f64::min)
        } else {
            amin[i + 1].min(amin[node.right as usize])
        };
    }
    amin
}
