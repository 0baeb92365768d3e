//! Energy, momentum and angular-momentum budgets, summed with compensation (Neumaier) so that
//! conservation tests see the physics, not the summation error.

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
        let mut s = [Neumaier::default(); 12];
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
        let t = s.map(|a| a.total());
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
