//! Gaussian random turbulent velocity fields (ics::turbulence): the measured spectral slope,
//! the solenoidal / compressive split, the exact kinetic-energy scaling, bit-reproducibility
//! across thread counts, and the refusals of bad input.

use jeans::ics::sphere::uniform_sphere;
use jeans::ics::turbulence::*;

fn params(grid: usize, spectral_index: f64, zeta: f64, seed: u64) -> TurbulenceParams {
    TurbulenceParams {
        grid,
        spectral_index,
        solenoidal_fraction: zeta,
        seed,
        ..TurbulenceParams::default()
    }
}

fn grid(p: &TurbulenceParams) -> VelocityGrid {
    VelocityGrid::generate(p, 2.0, [0.0; 3]).unwrap()
}

/// Least-squares slope of log P against log k over the shells with k in [lo, hi].
fn fitted_slope(spec: &[(f64, f64)], lo: f64, hi: f64) -> f64 {
    let pts: Vec<(f64, f64)> = spec
        .iter()
        .filter(|s| (lo..=hi).contains(&s.0))
        .map(|s| (s.0.ln(), s.1.ln()))
        .collect();
    let n = pts.len() as f64;
    let mx = pts.iter().map(|p| p.0).sum::<f64>() / n;
    let my = pts.iter().map(|p| p.1).sum::<f64>() / n;
    let sxy: f64 = pts.iter().map(|p| (p.0 - mx) * (p.1 - my)).sum();
    let sxx: f64 = pts.iter().map(|p| (p.0 - mx).powi(2)).sum();
    sxy / sxx
}

/// The shell-averaged spectrum of a 64^3 grid falls as k^-n_s over k = 2..30 (the
/// complete shells inside the Nyquist sphere; shell 1 has only 9 independent modes). Over
/// 40 seeds the fitted slope was -4.032 +- 0.022 (n_s = 4) and -2.010 +- 0.021 (n_s = 2):
/// the scatter is the cosmic variance of ~1/sqrt(N_modes) per shell (10% at k = 2), and
/// the offset is the shell's mean k standing for the mean of k^-n_s over the shell
/// (Jensen: P at low k reads high by ~n_s (n_s + 1) var(k) / (2 k^2)). Bound 0.12 = offset
/// + 4 sigma; the other convention (E(k) ~ k^-n_s) would be off by 2.
#[test]
fn spectral_slope_matches_the_index() {
    for (n_s, seed) in [(4.0, 11), (2.0, 12)] {
        let g = grid(&params(64, n_s, 1.0, seed));
        let slope = fitted_slope(&g.power_spectrum(), 1.5, 30.5);
        println!("n_s = {n_s}: fitted slope {slope:.4}");
        assert!((slope + n_s).abs() < 0.12, "n_s = {n_s}: slope {slope}");
    }
}

/// rms of the central-difference divergence and curl over the periodic grid.
fn fd_div_curl(g: &VelocityGrid) -> (f64, f64) {
    let n = g.n();
    let h = 2.0 * g.cell();
    let (mut div2, mut curl2) = (0.0, 0.0);
    for iz in 0..n {
        for iy in 0..n {
            for ix in 0..n {
                // d[a][b] = dv_b / dx_a
                let d: [[f64; 3]; 3] = std::array::from_fn(|a| {
                    let mut p = [ix, iy, iz];
                    let mut m = [ix + n, iy + n, iz + n];
                    p[a] += 1;
                    m[a] -= 1;
                    let (vp, vm) = (g.node(p[0], p[1], p[2]), g.node(m[0], m[1], m[2]));
                    std::array::from_fn(|b| (vp[b] - vm[b]) / h)
                });
                div2 += (d[0][0] + d[1][1] + d[2][2]).powi(2);
                curl2 += (d[1][2] - d[2][1]).powi(2)
                    + (d[2][0] - d[0][2]).powi(2)
                    + (d[0][1] - d[1][0]).powi(2);
            }
        }
    }
    (div2.sqrt(), curl2.sqrt())
}

/// Central differences see sin(k dx)/dx for k, so a spectrally divergence-free field keeps a
/// finite-difference divergence from its high-k modes, and for n_s = 4 the gradient's power
/// k^2 E(k) is flat in k: a good part of it sits near Nyquist. On 64^3 the measured rms
/// ratios are div/curl = 0.097 (zeta = 1) and curl/div = 0.136 (zeta = 0; two transverse
/// components of the error against one, so ~sqrt(2) more), against sqrt(1/2) = 0.71 and
/// sqrt(2) = 1.41 for an unprojected field (one longitudinal, two transverse degrees of
/// freedom): bound 0.2, a factor 3.5 and 7 below those.
#[test]
fn solenoidal_and_compressive_fields_on_the_grid() {
    let (div, curl) = fd_div_curl(&grid(&params(64, 4.0, 1.0, 21)));
    println!("zeta = 1: rms div / rms curl = {:.4}", div / curl);
    assert!(div < 0.2 * curl, "zeta = 1: div {div}, curl {curl}");
    let (div, curl) = fd_div_curl(&grid(&params(64, 4.0, 0.0, 22)));
    println!("zeta = 0: rms curl / rms div = {:.4}", curl / div);
    assert!(curl < 0.2 * div, "zeta = 0: div {div}, curl {curl}");
}

/// The compressive fraction of the power against (1 - zeta)^2 / ((1 - zeta)^2 + 2 zeta^2)
/// (one longitudinal, two transverse degrees of freedom): 1/3 at zeta = 1/2, 1/33 at
/// zeta = 0.8. On a flat spectrum (n_s = 0, ~16000 independent modes of 32^3) 40 seeds
/// gave 0.3328 +- 0.0028 and 0.03023 +- 0.00037: bounds 0.015 and 0.002, ~5 sigma (a
/// transverse weight of zeta^2 instead of 2 zeta^2 would give 0.5 and 0.059). The pure
/// cases are exact to round-off: zeta = 1 gives 3e-32 (squared round-off; bound 1e-20),
/// zeta = 0 gives 1 - 1.1e-16 (one ulp of the ratio; bound 1 - 1e-14).
#[test]
fn compressive_fraction_follows_zeta() {
    for (zeta, tol, seed) in [(0.5f64, 0.015, 31), (0.8, 0.002, 32)] {
        let expected = (1.0 - zeta) * (1.0 - zeta) / ((1.0 - zeta).powi(2) + 2.0 * zeta * zeta);
        let f = grid(&params(32, 0.0, zeta, seed)).compressive_fraction();
        println!("zeta = {zeta}: compressive fraction {f:.5} (expected {expected:.5})");
        assert!(
            (f - expected).abs() < tol,
            "zeta = {zeta}: {f} vs {expected}"
        );
    }
    let f1 = grid(&params(32, 4.0, 1.0, 33)).compressive_fraction();
    let f0 = grid(&params(32, 4.0, 0.0, 34)).compressive_fraction();
    println!("zeta = 1: {f1:.2e}; zeta = 0: 1 - {:.2e}", 1.0 - f0);
    assert!(f1 < 1e-20 && 1.0 - f0 < 1e-14, "{f1} {f0}");
}

/// A uniform sphere (M = R = 1, 4096 particles) in a 32^3 box of side 2 with a solenoidal
/// k^-4 field, at E_kin = |E_grav| = 3/5 (Bate et al. 2003's ratio 1).
fn cloud(seed: u64) -> (Vec<[f64; 3]>, Vec<f64>, VelocityGrid) {
    let (pos, mass) = uniform_sphere(4096, 1.0, 1.0, 5);
    let g = grid(&params(32, 4.0, 1.0, seed));
    check_grid_resolution(&g, pos.len(), 4.0 / 3.0 * std::f64::consts::PI).unwrap();
    (pos, mass, g)
}

/// Neumaier's compensated sum, so that the check itself adds no sqrt(N) eps drift.
fn sum(terms: impl Iterator<Item = f64>) -> f64 {
    let (mut s, mut c) = (0.0f64, 0.0f64);
    for x in terms {
        let t = s + x;
        c += if s.abs() >= x.abs() {
            (s - t) + x
        } else {
            (x - t) + s
        };
        s = t;
    }
    s + c
}

/// After scaling, sum 1/2 m v^2 is the target to round-off: measured 0 relative (the scale
/// factor's sqrt and division can leave ~1 ulp of v^2; bound 1e-14). The net momentum is
/// zero to the round-off of the mean's subtraction: measured 1.3e-17 of sum m |v|; 1e-14.
#[test]
fn scaling_sets_the_kinetic_energy_exactly() {
    let (pos, mass, g) = cloud(41);
    let mut vel = turbulent_velocities(&pos, &mass, &g);
    let target = kinetic_energy_from_ratio(1.0, -0.6).unwrap();
    assert_eq!(target, 0.6);
    scale_to_kinetic_energy(&mut vel, &mass, target).unwrap();
    let e = sum(vel
        .iter()
        .zip(&mass)
        .map(|(v, m)| 0.5 * m * (v[0] * v[0] + v[1] * v[1] + v[2] * v[2])));
    let rel = (e / target - 1.0).abs();
    let scale = sum(vel
        .iter()
        .zip(&mass)
        .map(|(v, m)| m * (v[0] * v[0] + v[1] * v[1] + v[2] * v[2]).sqrt()));
    let p: [f64; 3] = std::array::from_fn(|d| sum(vel.iter().zip(&mass).map(|(v, m)| m * v[d])));
    let p_rel = (p[0] * p[0] + p[1] * p[1] + p[2] * p[2]).sqrt() / scale;
    println!("E_kin relative error {rel:.2e}; |P| / sum m|v| = {p_rel:.2e}");
    assert!(rel < 1e-14, "{e} vs {target}");
    assert!(p_rel < 1e-14, "momentum {p:?}");
    assert_eq!(kinetic_energy(&vel, &mass), e);
    // The virial form: alpha_vir = 2 E_kin / |E_grav|, so alpha = 2 is the same target.
    assert_eq!(
        kinetic_energy_from_virial_parameter(2.0, -0.6).unwrap(),
        target
    );
}

fn bits(v: &[[f64; 3]]) -> Vec<u64> {
    v.iter().flatten().map(|x| x.to_bits()).collect()
}

/// The grid, the sampled and the scaled velocities, all as bits.
fn run(seed: u64) -> (Vec<u64>, Vec<u64>) {
    let (pos, mass, g) = cloud(seed);
    let n = g.n();
    let nodes: Vec<[f64; 3]> = (0..n * n * n)
        .map(|i| g.node(i % n, (i / n) % n, i / (n * n)))
        .collect();
    let mut vel = turbulent_velocities(&pos, &mass, &g);
    scale_to_kinetic_energy(&mut vel, &mass, 0.6).unwrap();
    (bits(&nodes), bits(&vel))
}

/// The same seed gives the same bits in pools of 1 and 2 threads; another seed differs.
#[test]
fn same_bits_for_any_thread_count() {
    let in_pool = |threads: usize, seed: u64| {
        rayon::ThreadPoolBuilder::new()
            .num_threads(threads)
            .build()
            .unwrap()
            .install(|| run(seed))
    };
    let (a, b) = (in_pool(1, 7), in_pool(2, 7));
    assert!(a == b, "1 and 2 threads differ");
    let c = in_pool(2, 8);
    assert!(a.0 != c.0 && a.1 != c.1, "seeds 7 and 8 agree");
}

fn message<T: std::fmt::Debug>(r: Result<T, TurbulenceError>) -> String {
    let m = r.unwrap_err().to_string();
    println!("{m}");
    assert!(!m.contains('\n'), "one line: {m}");
    m
}

/// Each bad input is refused with one line naming the parameter and its value.
#[test]
fn bad_input_is_refused_by_name() {
    let gen = |p: TurbulenceParams| VelocityGrid::generate(&p, 2.0, [0.0; 3]);
    let m = message(gen(params(4, 4.0, 1.0, 1)));
    assert!(m.contains("grid = 4"), "{m}");
    let m = message(gen(params(32, 4.0, 1.5, 1)));
    assert!(m.contains("zeta") && m.contains("1.5"), "{m}");
    let m = message(gen(params(32, 4.0, -0.1, 1)));
    assert!(m.contains("zeta") && m.contains("-0.1"), "{m}");
    let m = message(gen(params(32, f64::NAN, 1.0, 1)));
    assert!(m.contains("spectral_index = NaN"), "{m}");
    let m = message(gen(TurbulenceParams {
        k_min: 40.0,
        ..params(16, 4.0, 1.0, 1)
    }));
    assert!(m.contains("k_min = 40"), "{m}");
    let m = message(kinetic_energy_from_ratio(-1.0, -0.6));
    assert!(m.contains("ratio E_kin/|E_grav| = -1"), "{m}");
    let m = message(kinetic_energy_from_virial_parameter(f64::NAN, -0.6));
    assert!(m.contains("alpha_vir = NaN"), "{m}");
    let m = message(kinetic_energy_from_ratio(1.0, f64::INFINITY));
    assert!(m.contains("e_grav = inf"), "{m}");
    let mut vel = vec![[1.0, 0.0, 0.0], [-1.0, 0.0, 0.0]];
    let m = message(scale_to_kinetic_energy(&mut vel, &[1.0, 1.0], -2.0));
    assert!(m.contains("e_kin = -2"), "{m}");
}

/// 8^3 cells over a box of side 2 holding 10^5 particles in the unit sphere: the cell 0.25
/// exceeds twice the spacing (4.19 / 10^5)^(1/3) = 0.035, and the message says what grid
/// would do (29).
#[test]
fn too_coarse_grid_is_refused() {
    let g = grid(&params(8, 4.0, 1.0, 1));
    let volume = 4.0 / 3.0 * std::f64::consts::PI;
    let m = message(check_grid_resolution(&g, 100_000, volume));
    assert!(
        m.contains("grid = 8") && m.contains("100000 particles") && m.contains(">= 29"),
        "{m}"
    );
    check_grid_resolution(&g, 500, volume).unwrap();
}
