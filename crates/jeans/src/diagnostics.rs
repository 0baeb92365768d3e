//! Energy, momentum and angular-momentum budgets, summed exactly (Shewchuk 1997) so that
//! conservation tests see the physics, not the summation error, and so that the sum does
//! not depend on the order of its terms: ranks holding parts of the particles add their
//! partial sums to the bits of one process's.

use crate::Particles;

/// Totals over the particles.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct Budget {
    pub mass: f64,
    pub kinetic: f64,
    pub thermal: f64,
    /// Gravitational potential energy `1/2 sum m phi`.
    pub potential: f64,
    /// Energy removed by an EOS that fixes u (isothermal, barotropic): see
    /// [`crate::sim::Simulation::radiated`]. Part of the conserved total.
    pub radiated: f64,
    /// `P_ext V` with the SPH volume `V = sum m / rho`: the energy of the bounding medium's
    /// work ([`crate::sim::SphConfig::external_pressure`]). Part of the conserved total.
    pub external: f64,
    /// Energy taken into sinks: the kinetic energy of the merged gas relative to the sink,
    /// its thermal energy and its binding energy to the sink and to itself
    /// ([`crate::sim::Simulation::accreted`]). Part of the conserved total.
    pub accreted: f64,
    pub momentum: [f64; 3],
    /// About the origin.
    pub angular_momentum: [f64; 3],
    /// `sum m |v|` and `sum m |r x v|`: scales for relative conservation errors.
    pub momentum_scale: f64,
    pub angular_momentum_scale: f64,
}

impl Budget {
    pub fn total_energy(&self) -> f64 {
        self.kinetic + self.thermal + self.potential + self.radiated + self.external + self.accreted
    }

    /// The budget of two sets together (e.g. gas and collisionless particles).
    pub fn plus(&self, o: &Budget) -> Budget {
        let add3 = |a: [f64; 3], b: [f64; 3]| [a[0] + b[0], a[1] + b[1], a[2] + b[2]];
        Budget {
            mass: self.mass + o.mass,
            kinetic: self.kinetic + o.kinetic,
            thermal: self.thermal + o.thermal,
            potential: self.potential + o.potential,
            radiated: self.radiated + o.radiated,
            external: self.external + o.external,
            accreted: self.accreted + o.accreted,
            momentum: add3(self.momentum, o.momentum),
            angular_momentum: add3(self.angular_momentum, o.angular_momentum),
            momentum_scale: self.momentum_scale + o.momentum_scale,
            angular_momentum_scale: self.angular_momentum_scale + o.angular_momentum_scale,
        }
    }

    pub fn of(p: &Particles) -> Budget {
        Budget::from_sums(&BudgetSums::of(p))
    }

    /// The budget of the exact sums `s` (rounded once each).
    pub fn from_sums(s: &BudgetSums) -> Budget {
        let t: Vec<f64> = s.0.iter().map(ExactSum::total).collect();
        Budget {
            mass: t[0],
            kinetic: t[1],
            thermal: t[2],
            momentum: [t[3], t[4], t[5]],
            angular_momentum: [t[6], t[7], t[8]],
            momentum_scale: t[9],
            angular_momentum_scale: t[10],
            radiated: 0.0,
            external: 0.0,
            accreted: 0.0,
            potential: t[11],
        }
    }
}

/// The exact sums of [`Budget::of`] over a set of particles, before rounding: those of parts
/// of a set, merged ([`ExactSum::merge`]), are the whole set's, in any order.
#[derive(Clone, Debug, Default)]
pub struct BudgetSums(pub [ExactSum; 12]);

impl BudgetSums {
    pub fn of(p: &Particles) -> BudgetSums {
        let mut s: [ExactSum; 12] = Default::default();
        for i in 0..p.len() {
            let (m, x, v) = (p.mass[i], p.pos[i], p.vel[i]);
            let v2 = v[0] * v[0] + v[1] * v[1] + v[2] * v[2];
            let l = [
                x[1] * v[2] - x[2] * v[1],
                x[2] * v[0] - x[0] * v[2],
                x[0] * v[1] - x[1] * v[0],
            ];
            let vals = [
                m,
                0.5 * m * v2,
                m * p.u[i],
                m * v[0],
                m * v[1],
                m * v[2],
                m * l[0],
                m * l[1],
                m * l[2],
                m * v2.sqrt(),
                m * (l[0] * l[0] + l[1] * l[1] + l[2] * l[2]).sqrt(),
                0.5 * m * p.pot[i],
            ];
            for (acc, v) in s.iter_mut().zip(vals) {
                acc.add(v);
            }
        }
        BudgetSums(s)
    }
}

/// The exact sum of f64 terms as a list of non-overlapping partials in increasing magnitude
/// (Shewchuk 1997, Discrete Comput. Geom. 18, 305: the "grow-expansion" with zero
/// elimination), rounded once at the end: the correctly rounded sum, whatever the order of
/// the terms (finite terms, no overflow). Each term costs a few operations per partial, and
/// sums of physical quantities keep two or three partials.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct ExactSum {
    partials: Vec<f64>,
}

impl ExactSum {
    #[inline]
    pub fn add(&mut self, mut x: f64) {
        let mut kept = 0;
        for j in 0..self.partials.len() {
            let mut y = self.partials[j];
            if x.abs() < y.abs() {
                std::mem::swap(&mut x, &mut y);
            }
            // Two-sum with |x| >= |y|: hi + lo is x + y exactly.
            let hi = x + y;
            let lo = y - (hi - x);
            if lo != 0.0 {
                self.partials[kept] = lo;
                kept += 1;
            }
            x = hi;
        }
        self.partials.truncate(kept);
        self.partials.push(x);
    }

    /// Adds another sum's terms: the result is the exact sum of both.
    pub fn merge(&mut self, o: &ExactSum) {
        for &x in &o.partials {
            self.add(x);
        }
    }

    /// The partials (for sending to another rank); [`Self::from_partials`] takes them back.
    pub fn partials(&self) -> &[f64] {
        &self.partials
    }

    pub fn from_partials(partials: &[f64]) -> ExactSum {
        let mut s = ExactSum::default();
        for &x in partials {
            s.add(x);
        }
        s
    }

    /// The exact sum rounded to the nearest f64 (ties to even), as Python's `math.fsum`
    /// rounds its partials: from the largest down until a rounding error appears, then the
    /// half-way case decided by the sign of the next partial.
    pub fn total(&self) -> f64 {
        let p = &self.partials;
        let Some(&top) = p.last() else {
            return 0.0;
        };
        let (mut hi, mut lo) = (top, 0.0);
        let mut n = p.len() - 1;
        while n > 0 {
            n -= 1;
            let (x, y) = (hi, p[n]);
            hi = x + y;
            lo = y - (hi - x);
            if lo != 0.0 {
                break;
            }
        }
        if n > 0 && ((lo < 0.0 && p[n - 1] < 0.0) || (lo > 0.0 && p[n - 1] > 0.0)) {
            let y = 2.0 * lo;
            let x = hi + y;
            if y == x - hi {
                hi = x;
            }
        }
        hi
    }
}

/// Neumaier's improved Kahan summation.
#[derive(Clone, Copy, Debug, Default)]
pub struct Neumaier {
    sum: f64,
    c: f64,
}

impl Neumaier {
    #[inline]
    pub fn add(&mut self, x: f64) {
        let t = self.sum + x;
        if self.sum.abs() >= x.abs() {
            self.c += (self.sum - t) + x;
        } else {
            self.c += (x - t) + self.sum;
        }
        self.sum = t;
    }
    pub fn total(&self) -> f64 {
        self.sum + self.c
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Terms of magnitude 2^-30 to 2^30 are whole multiples of 2^-83, so their sum is exact
    /// in i128 fixed point (113 bits and the count's), and `as f64` rounds it to nearest:
    /// an independent exact reference. The exact sum must equal it in any order of the
    /// terms and in any split into merged parts.
    #[test]
    fn exact_sums_are_correctly_rounded_in_any_order() {
        let mut state = 0x9e37_79b9_7f4a_7c15_u64;
        let mut next = || {
            state ^= state << 13;
            state ^= state >> 7;
            state ^= state << 17;
            state
        };
        for case in 0..200 {
            let n = 1 + (next() % 2000) as usize;
            let terms: Vec<f64> = (0..n)
                .map(|_| {
                    let mant = (next() >> 11) as f64 / (1u64 << 53) as f64;
                    let e = (next() % 61) as i32 - 30;
                    let sign = if next() % 3 == 0 { -1.0 } else { 1.0 };
                    // Cancellation in some cases: the same terms with both signs.
                    sign * mant * 2f64.powi(e)
                })
                .collect();
            let scale = 2f64.powi(83);
            let fixed: i128 = terms.iter().map(|&t| (t * scale) as i128).sum();
            let want = fixed as f64 / scale;
            let mut forward = ExactSum::default();
            terms.iter().for_each(|&t| forward.add(t));
            assert_eq!(forward.total().to_bits(), want.to_bits(), "case {case}");
            let mut backward = ExactSum::default();
            terms.iter().rev().for_each(|&t| backward.add(t));
            assert_eq!(backward.total().to_bits(), want.to_bits(), "case {case}");
            // Parts summed apart and merged, as ranks do.
            let cut = n / 3;
            let (mut a, b) = (ExactSum::default(), ExactSum::default());
            let mut b = b;
            terms[..cut].iter().for_each(|&t| a.add(t));
            terms[cut..].iter().for_each(|&t| b.add(t));
            let mut merged = ExactSum::from_partials(b.partials());
            merged.merge(&a);
            assert_eq!(merged.total().to_bits(), want.to_bits(), "case {case}");
        }
        // What compensated summation loses: 1e100 + 1 - 1e100.
        let mut s = ExactSum::default();
        [1e100, 1.0, -1e100, 1e-30].iter().for_each(|&t| s.add(t));
        assert_eq!(s.total(), 1.0 + 1e-30);
        assert_eq!(ExactSum::default().total(), 0.0);
    }
}
