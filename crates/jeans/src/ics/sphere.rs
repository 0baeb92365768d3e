//! Spherical models for self-gravity: the Plummer sphere (Aarseth, Hénon & Wielen 1974
//! sampling) and the uniform sphere.

use super::random::SplitMix64;

/// A point on the unit sphere, isotropic.
fn unit_vector(rng: &mut SplitMix64) -> [f64; 3] {
    let z = 2.0 * rng.next_f64() - 1.0;
    let phi = 2.0 * std::f64::consts::PI * rng.next_f64();
    let s = (1.0 - z * z).max(0.0).sqrt();
    [s * phi.cos(), s * phi.sin(), z]
}

/// `n` equal-mass particles of a Plummer sphere of total mass `m`, scale radius `a`, G = 1,
/// in virial equilibrium: positions from the cumulative mass `M(r)/M = r^3/(r^2+a^2)^(3/2)`
/// (radii beyond `r_max` redrawn), speeds from the isotropic distribution function
/// `f(E) ~ (-E)^(7/2)` by rejection on `g(q) = q^2 (1-q^2)^(7/2)` with `v = q v_esc`.
/// Returns positions, velocities and masses (centre of mass and mean velocity removed).
pub fn plummer(
    n: usize,
    m: f64,
    a: f64,
    r_max: f64,
    seed: u64,
) -> (Vec<[f64; 3]>, Vec<[f64; 3]>, Vec<f64>) {
    let mut rng = SplitMix64::new(seed);
    let mut pos = Vec::with_capacity(n);
    let mut vel = Vec::with_capacity(n);
    while pos.len() < n {
        let u: f64 = rng.next_f64().max(1e-300);
        let r = a / (u.powf(-2.0 / 3.0) - 1.0).max(1e-300).sqrt();
        if !(r <= r_max) {
            continue;
        }
        let e = unit_vector(&mut rng);
        pos.push([r * e[0], r * e[1], r * e[2]]);
        let v_esc = (2.0 * m / (r * r + a * a).sqrt()).sqrt();
        let q = loop {
            let q = rng.next_f64();
            // g(q) <= 0.1 on [0, 1] (its maximum is 0.0923 at q = sqrt(2/9)).
            if 0.1 * rng.next_f64() < q * q * (1.0 - q * q).powf(3.5) {
                break q;
            }
        };
        let ev = unit_vector(&mut rng);
        vel.push([q * v_esc * ev[0], q * v_esc * ev[1], q * v_esc * ev[2]]);
    }
    let mass = vec![m / n as f64; n];
    recentre(&mut pos, &mut vel);
    (pos, vel, mass)
}

/// `n` equal-mass particles uniformly distributed in a sphere of radius `r` and mass `m`, at
/// rest.
pub fn uniform_sphere(n: usize, m: f64, r: f64, seed: u64) -> (Vec<[f64; 3]>, Vec<f64>) {
    let mut rng = SplitMix64::new(seed);
    let pos = (0..n)
        .map(|_| {
            let s = r * rng.next_f64().cbrt();
            let e = unit_vector(&mut rng);
            [s * e[0], s * e[1], s * e[2]]
        })
        .collect();
    (pos, vec![m / n as f64; n])
}

/// The standard isothermal rotating-collapse cloud in code units (Boss & Bodenheimer 1979;
/// Burkert & Bodenheimer 1993): a uniform sphere of mass 1 and radius 1 (G = 1, so
/// t_ff = pi / sqrt(8) = 1.11) in solid-body rotation about z with angular speed `omega`
/// and an m = 2 perturbation of the particle masses, `m_i ~ 1 + amplitude cos(2 phi_i)`.
/// Particles come from a relaxed glass tile (4096 particles) repeated `tiles_per_side`^3
/// times over [-1, 1]^3 and cut to the sphere, so that the cloud has no lattice axes.
/// The published cloud's omega and sound speed in these units are in
/// [`crate::problems::rotating_collapse`].
pub fn rotating_cloud(
    tiles_per_side: usize,
    omega: f64,
    amplitude: f64,
    seed: u64,
) -> crate::Particles {
    let k = tiles_per_side.max(1);
    let side = 2.0 / k as f64;
    let (tile, _) =
        super::glass::glass_box(4096, side, seed, 150, crate::kernel::KernelKind::WendlandC2);
    spinning_sphere(tiled_unit_sphere(&tile, side, k), omega, amplitude)
}

/// The same cloud on [`glass_sphere`] positions: about `n` particles, for any `n`.
pub fn rotating_glass_cloud(n: usize, omega: f64, amplitude: f64, seed: u64) -> crate::Particles {
    spinning_sphere(glass_sphere(n, seed), omega, amplitude)
}

/// Unit-sphere positions as a cloud of mass 1 in solid-body rotation about z, with the
/// m = 2 mass perturbation `m_i ~ 1 + amplitude cos(2 phi_i)`.
fn spinning_sphere(pos: Vec<[f64; 3]>, omega: f64, amplitude: f64) -> crate::Particles {
    let weights: Vec<f64> = pos
        .iter()
        .map(|x| 1.0 + amplitude * (2.0 * x[1].atan2(x[0])).cos())
        .collect();
    let total: f64 = weights.iter().sum();
    let mass = weights.iter().map(|w| w / total).collect();
    let vel = pos
        .iter()
        .map(|x| [-omega * x[1], omega * x[0], 0.0])
        .collect();
    crate::Particles::from_state(pos, vel, mass)
}

/// About `n` positions filling the unit sphere uniformly, with no lattice axes: a relaxed
/// periodic glass tile of 4096 particles ([`super::glass::glass_box`]) scaled so that the
/// sphere holds `n` on average, repeated over [-1, 1]^3 (seamlessly: the glass is
/// periodic) and cut to the sphere.
pub fn glass_sphere(n: usize, seed: u64) -> Vec<[f64; 3]> {
    const TILE: usize = 4096;
    let side = (TILE as f64 * 4.0 / 3.0 * std::f64::consts::PI / n.max(1) as f64).cbrt();
    let (tile, _) =
        super::glass::glass_box(TILE, side, seed, 150, crate::kernel::KernelKind::WendlandC2);
    let k = (2.0 / side).ceil() as usize;
    tiled_unit_sphere(&tile, side, k)
}

/// A uniform sphere of gas at rest, M = R = 1, about `n` particles of equal mass on
/// [`glass_sphere`], specific internal energy `u0`.
pub fn uniform_gas_sphere(n: usize, u0: f64, seed: u64) -> crate::Particles {
    let pos = glass_sphere(n, seed);
    let m = 1.0 / pos.len().max(1) as f64;
    let n = pos.len();
    let mut p = crate::Particles::from_state(pos, vec![[0.0; 3]; n], vec![m; n]);
    p.u = vec![u0; p.len()];
    p
}

/// The Evrard (1988) sphere, M = R = G = 1: `rho = 1 / (2 pi r)` inside r = 1, at rest,
/// specific internal energy `u0` (Evrard's 0.05), about `n` particles. The uniform glass
/// sphere of [`uniform_gas_sphere`] stretched radially, `r -> r^(3/2)`: the mass inside
/// `r^3` becomes the mass inside `r^2`, as `rho ~ 1/r` needs.
pub fn evrard_sphere(n: usize, u0: f64, seed: u64) -> crate::Particles {
    let mut p = uniform_gas_sphere(n, u0, seed);
    for x in p.pos.iter_mut() {
        let r = (x[0] * x[0] + x[1] * x[1] + x[2] * x[2]).sqrt();
        let s = r.sqrt();
        *x = [x[0] * s, x[1] * s, x[2] * s];
    }
    p
}

/// `K` of the n = 1 polytrope of M = R = G = 1, `P = K rho^2`: the Lane-Emden radius
/// `R = pi sqrt(K / (2 pi G))` is 1 for `K = 2/pi`.
pub const POLYTROPE_K: f64 = 2.0 / std::f64::consts::PI;

/// The density of that polytrope, `rho = (pi/4) sin(pi r) / (pi r)` (the Lane-Emden
/// solution `theta = sin(xi)/xi` with `xi = pi r`, and `rho_c = pi/4` for M = 1); zero
/// outside r = 1.
pub fn lane_emden_density(r: f64) -> f64 {
    let x = std::f64::consts::PI * r;
    let sinc = if x < 1e-8 { 1.0 } else { x.sin() / x };
    std::f64::consts::FRAC_PI_4 * sinc.max(0.0)
}

/// The n = 1 polytrope (M = R = G = 1) at rest, about `n` particles: the uniform glass
/// sphere of [`uniform_gas_sphere`] stretched radially so that the mass inside r_u^3 lies
/// inside r, `M(r) = (sin(pi r) - pi r cos(pi r)) / pi` (by bisection), and
/// `u = K rho_LE(r)` (floored at 1e-6 K so that the surface particles have u > 0), which
/// is `P = K rho^2` for gamma = 2.
pub fn polytrope_sphere(n: usize, seed: u64) -> crate::Particles {
    let mass_inside = |r: f64| {
        let x = std::f64::consts::PI * r;
        (x.sin() - x * x.cos()) / std::f64::consts::PI
    };
    let mut p = uniform_gas_sphere(n, 0.0, seed);
    let radii = stretch_to_mass_profile(&mut p.pos, mass_inside);
    for (&r, u) in radii.iter().zip(p.u.iter_mut()) {
        *u = POLYTROPE_K * lane_emden_density(r).max(1e-6);
    }
    p
}

/// A Bonnor-Ebert sphere ([`crate::exact::lane_emden::BonnorEbert`], M = R = G = 1, cut at
/// `xi0`) at rest, about `n` particles: the uniform glass sphere of [`uniform_gas_sphere`]
/// stretched radially to the isothermal Lane-Emden mass profile. Run it isothermal at the
/// sphere's `sound_speed` with its `external_pressure`.
pub fn bonnor_ebert_sphere(
    n: usize,
    sphere: &crate::exact::lane_emden::BonnorEbert,
    seed: u64,
) -> crate::Particles {
    let mut p = uniform_gas_sphere(n, 1.5 * sphere.sound_speed.powi(2), seed);
    stretch_to_mass_profile(&mut p.pos, |r| sphere.mass_inside(r));
    p
}

/// Moves each point of the uniform unit sphere radially from `r_u` to the `r` whose mass
/// fraction `mass_inside(r)` (increasing, 1 at r = 1) is `r_u^3` (by bisection to 2^-60);
/// returns the new radii.
fn stretch_to_mass_profile(pos: &mut [[f64; 3]], mass_inside: impl Fn(f64) -> f64) -> Vec<f64> {
    let mut radii = Vec::with_capacity(pos.len());
    for x in pos.iter_mut() {
        let ru = (x[0] * x[0] + x[1] * x[1] + x[2] * x[2]).sqrt();
        let (mut lo, mut hi) = (0.0f64, 1.0f64);
        for _ in 0..60 {
            let mid = 0.5 * (lo + hi);
            if mass_inside(mid) < ru.powi(3) {
                lo = mid;
            } else {
                hi = mid;
            }
        }
        let r = 0.5 * (lo + hi);
        let s = if ru > 0.0 { r / ru } else { 0.0 };
        *x = [x[0] * s, x[1] * s, x[2] * s];
        radii.push(r);
    }
    radii
}

/// The periodic `tile` (side `side`) repeated `k` times per axis from (-1, -1, -1) and cut
/// to the unit sphere.
fn tiled_unit_sphere(tile: &[[f64; 3]], side: f64, k: usize) -> Vec<[f64; 3]> {
    let mut pos = Vec::new();
    for i in 0..k {
        for j in 0..k {
            for l in 0..k {
                for x in tile {
                    let y = [
                        -1.0 + i as f64 * side + x[0],
                        -1.0 + j as f64 * side + x[1],
                        -1.0 + l as f64 * side + x[2],
                    ];
                    if y[0] * y[0] + y[1] * y[1] + y[2] * y[2] < 1.0 {
                        pos.push(y);
                    }
                }
            }
        }
    }
    pos
}

/// The singular isothermal sphere (SIS) of `c_s = G = R = 1`, `rho = 1 / (2 pi r^2)`, so
/// `M(r) = 2 r` (total 2), at rest, from r = 1 in to about `r_in` (the innermost shell's
/// inner edge; the SIS mass inside it, 2 minus the gas mass, is the caller's, e.g. a
/// sink's): particles of mass `2 / n` (the whole sphere would hold `n`), `u = 3/2`.
///
/// Concentric shells one local spacing `s = (4 pi r^2 / n)^(1/3)` apart (the SIS's number
/// density is `n / (4 pi r^2)`), each holding `n` times its thickness (`M ∝ r`) as a
/// spherical Fibonacci lattice (spacing `s` on the sphere) turned by a random rotation, at
/// the shell's mass-midpoint radius. Locally isotropic: radial and tangential spacings are
/// both `s`. A uniform glass stretched radially `r_u -> r_u^3` (as [`evrard_sphere`] for
/// `rho ∝ 1/r`) has the right M(r) too, but is stretched 3x more radially than
/// tangentially: its radial spacing is 2.1 mean spacings, so a kernel (2.6 mean spacings
/// at eta = 1.3) spans little more than one radial layer; in the Shu collapse of
/// `jeans validate shu_collapse` it gave an accretion rate 9.6% low at 2e4 particles
/// against 6.4% for these shells (20% against 13.4% at 5000).
pub fn singular_isothermal_sphere(n: usize, r_in: f64, seed: u64) -> crate::Particles {
    use std::f64::consts::PI;
    let nf = n.max(1) as f64;
    let r_in = r_in.clamp(0.0, 1.0);
    let mut rng = SplitMix64::new(seed);
    let golden = PI * (3.0 - 5f64.sqrt());
    let mut pos: Vec<[f64; 3]> = Vec::new();
    let mut top = 1.0f64;
    while top > r_in {
        // The spacing at the shell's middle (one fixed-point pass from its top).
        let s = (4.0 * PI * top * top / nf).cbrt();
        let s = (4.0 * PI * (top - 0.5 * s).max(0.0).powi(2) / nf).cbrt();
        let mut k = (nf * s).round().max(1.0);
        // The innermost shell ends at r_in (or the spacing's nearest multiple of 1/n).
        if top - k / nf < r_in + 0.5 * s {
            k = (nf * (top - r_in)).round();
        }
        if k < 1.0 {
            break;
        }
        let bottom = top - k / nf;
        let r = 0.5 * (top + bottom);
        let rot = random_rotation(&mut rng);
        let k = k as usize;
        for i in 0..k {
            let z = 1.0 - (2.0 * i as f64 + 1.0) / k as f64;
            let rho = (1.0 - z * z).max(0.0).sqrt();
            let phi = golden * i as f64;
            let e = mat_vec(&rot, [rho * phi.cos(), rho * phi.sin(), z]);
            pos.push([r * e[0], r * e[1], r * e[2]]);
        }
        top = bottom;
    }
    let m = pos.len();
    let mut p = crate::Particles::from_state(pos, vec![[0.0; 3]; m], vec![2.0 / nf; m]);
    p.u = vec![1.5; m];
    p
}

/// A uniformly random rotation matrix (a random unit quaternion, Shoemake 1992).
fn random_rotation(rng: &mut SplitMix64) -> [[f64; 3]; 3] {
    use std::f64::consts::PI;
    let (u1, u2, u3) = (rng.next_f64(), rng.next_f64(), rng.next_f64());
    let (x, y) = (
        (1.0 - u1).sqrt() * (2.0 * PI * u2).sin(),
        (1.0 - u1).sqrt() * (2.0 * PI * u2).cos(),
    );
    let (z, w) = (
        u1.sqrt() * (2.0 * PI * u3).sin(),
        u1.sqrt() * (2.0 * PI * u3).cos(),
    );
    [
        [
            1.0 - 2.0 * (y * y + z * z),
            2.0 * (x * y - z * w),
            2.0 * (x * z + y * w),
        ],
        [
            2.0 * (x * y + z * w),
            1.0 - 2.0 * (x * x + z * z),
            2.0 * (y * z - x * w),
        ],
        [
            2.0 * (x * z - y * w),
            2.0 * (y * z + x * w),
            1.0 - 2.0 * (x * x + y * y),
        ],
    ]
}

fn mat_vec(m: &[[f64; 3]; 3], v: [f64; 3]) -> [f64; 3] {
    [
        m[0][0] * v[0] + m[0][1] * v[1] + m[0][2] * v[2],
        m[1][0] * v[0] + m[1][1] * v[1] + m[1][2] * v[2],
        m[2][0] * v[0] + m[2][1] * v[1] + m[2][2] * v[2],
    ]
}

fn recentre(pos: &mut [[f64; 3]], vel: &mut [[f64; 3]]) {
    let n = pos.len().max(1) as f64;
    for v in [pos, vel] {
        let mut c = [0.0; 3];
        for x in v.iter() {
            for k in 0..3 {
                c[k] += x[k] / n;
            }
        }
        for x in v.iter_mut() {
            for k in 0..3 {
                x[k] -= c[k];
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Half-mass radius of a Plummer sphere is a / sqrt(2^(2/3) - 1) = 1.3048 a; with 1e5
    /// particles the sample median scatters by ~0.5% (binomial): 2% bound. Virial ratio
    /// 2T/|W| = 1 with W = -3 pi M^2/(32 a): the kinetic part alone is checked, T = 3 pi/64
    /// M^2/a, to 3% (sampling scatter of sum v^2 ~ 1%).
    #[test]
    fn plummer_half_mass_radius_and_kinetic_energy() {
        let (pos, vel, mass) = plummer(100_000, 1.0, 1.0, 1e9, 5);
        let mut r: Vec<f64> = pos
            .iter()
            .map(|x| (x[0] * x[0] + x[1] * x[1] + x[2] * x[2]).sqrt())
            .collect();
        r.sort_by(f64::total_cmp);
        let half = r[r.len() / 2];
        assert!(
            (half / 1.3048 - 1.0).abs() < 0.02,
            "half-mass radius {half}"
        );
        let t: f64 = vel
            .iter()
            .zip(&mass)
            .map(|(v, m)| 0.5 * m * (v[0] * v[0] + v[1] * v[1] + v[2] * v[2]))
            .sum();
        let t_exact = 3.0 * std::f64::consts::PI / 64.0;
        assert!(
            (t / t_exact - 1.0).abs() < 0.03,
            "kinetic energy {t} vs {t_exact}"
        );
    }

    /// The rotating glass cloud against its closed forms: total mass 1; L_z = Omega I with
    /// I = (2/5) M R^2 of a uniform sphere (the glass's sampling of r^2 is good to ~1% at
    /// 4000 particles: 2% bound); the m = 2 mass perturbation's first moment
    /// sum m cos(2 phi) = a/2 for m ~ 1 + a cos(2 phi) over a uniform phi, and its sine
    /// moment 0, each within 0.01: the glass's own m = 2 moments are ~0.0024 (measured),
    /// and a wrong amplitude (a or a/4) or phase (sin) is off by 0.025 or more.
    #[test]
    fn rotating_glass_cloud_has_its_spin_and_perturbation() {
        let (omega, a) = (0.7, 0.1);
        let p = rotating_glass_cloud(4000, omega, a, 1);
        let m: f64 = p.mass.iter().sum();
        assert!((m - 1.0).abs() < 1e-12, "{m}");
        let (mut lz, mut c2, mut s2) = (0.0, 0.0, 0.0);
        for i in 0..p.len() {
            let (x, v) = (p.pos[i], p.vel[i]);
            lz += p.mass[i] * (x[0] * v[1] - x[1] * v[0]);
            let phi = x[1].atan2(x[0]);
            c2 += p.mass[i] * (2.0 * phi).cos();
            s2 += p.mass[i] * (2.0 * phi).sin();
        }
        let lz_exact = omega * 0.4;
        assert!((lz / lz_exact - 1.0).abs() < 0.02, "L_z {lz} vs {lz_exact}");
        assert!((c2 - a / 2.0).abs() < 0.01, "cos moment {c2}");
        assert!(s2.abs() < 0.01, "sin moment {s2}");
    }

    /// The SIS shells: the gas mass outside r is 2 (1 - r) to within the mass of the shell r
    /// falls in (one spacing s thick, mass 2 s), and the innermost edge is at r_in to within
    /// a spacing.
    #[test]
    fn singular_isothermal_sphere_has_m_proportional_to_r() {
        let (n, r_in) = (20_000, 0.03);
        let p = singular_isothermal_sphere(n, r_in, 1);
        let mut r: Vec<f64> = p
            .pos
            .iter()
            .map(|x| (x[0] * x[0] + x[1] * x[1] + x[2] * x[2]).sqrt())
            .collect();
        r.sort_by(f64::total_cmp);
        let gas: f64 = p.mass.iter().sum();
        let inner = 1.0 - 0.5 * gas;
        let s_in = (4.0 * std::f64::consts::PI * r_in * r_in / n as f64).cbrt();
        assert!((inner - r_in).abs() < s_in, "inner edge {inner}");
        // Mass outside each of a few radii, against 2 (1 - r), to one shell's mass.
        for q in [0.1, 0.3, 0.5, 0.8] {
            let outside = r.iter().filter(|&&x| x > q).count() as f64 * 2.0 / n as f64;
            let s = (4.0 * std::f64::consts::PI * q * q / n as f64).cbrt();
            assert!(
                (outside - 2.0 * (1.0 - q)).abs() <= 2.0 * s + 1e-12,
                "M outside {q}: {outside}"
            );
        }
        assert!(p.u.iter().all(|&u| u == 1.5));
    }
}
