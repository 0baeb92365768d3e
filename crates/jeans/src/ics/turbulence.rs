//! Gaussian random turbulent velocity fields for turbulent-cloud initial conditions, as in
//! Bate, Bonnell & Bromm (2003, MNRAS 339, 577; after Ostriker, Stone & Gammie 2001, ApJ
//! 546, 980): a divergence-free (or mixed) Gaussian field with power spectrum
//! `P(k) ~ k^-4` on a periodic grid, interpolated to the particles and scaled to a chosen
//! kinetic energy.
//!
//! The steps: [`VelocityGrid::generate`] draws the field, [`check_grid_resolution`] refuses
//! a grid too coarse for the particle number, [`turbulent_velocities`] samples it at the
//! particles and [`scale_to_kinetic_energy`] sets the kinetic energy, with the target from
//! [`kinetic_energy_from_ratio`] or [`kinetic_energy_from_virial_parameter`].

use super::random::SplitMix64;
use rayon::prelude::*;
use rustfft::num_complex::Complex;
use rustfft::{Fft, FftDirection, FftPlannerScalar};
use std::fmt;
use std::sync::Arc;

/// Why a turbulent field or its scaling cannot be made. Every message names the parameter
/// and its value.
#[derive(Debug, Clone, PartialEq)]
pub enum TurbulenceError {
    /// A parameter out of its range.
    Invalid {
        name: &'static str,
        value: String,
        why: &'static str,
    },
    /// The grid's cells are coarser than [`check_grid_resolution`] allows.
    GridTooCoarse {
        grid: usize,
        cell: f64,
        spacing: f64,
        n_particles: usize,
        needed: usize,
    },
}

impl fmt::Display for TurbulenceError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            TurbulenceError::Invalid { name, value, why } => {
                write!(f, "turbulence: {name} = {value} is invalid ({why})")
            }
            TurbulenceError::GridTooCoarse { grid, cell, spacing, n_particles, needed } => write!(
                f,
                "turbulence: grid = {grid} is too coarse for {n_particles} particles: cell {cell:.4e} > 2 x mean interparticle spacing {spacing:.4e} (need grid >= {needed})"
            ),
        }
    }
}

impl std::error::Error for TurbulenceError {}

fn invalid(name: &'static str, value: impl fmt::Display, why: &'static str) -> TurbulenceError {
    TurbulenceError::Invalid {
        name,
        value: value.to_string(),
        why,
    }
}

/// The statistics of the field. Wave numbers are in units of the box's fundamental
/// `2 pi / L`: mode `m = (mx, my, mz)` (integers) has `k = |m|`.
///
/// Convention (Bate et al. 2003's `P(k) ~ k^-4`): `P(k)` is the power per unit volume of
/// k-space, `<|v_hat(k)|^2> ~ k^-spectral_index` for each mode, so that the energy per
/// unit `|k|` is `E(k) dk ~ 4 pi k^2 P(k) dk ~ k^(2 - spectral_index) dk`. The default 4
/// gives `E(k) ~ k^-2` and a velocity dispersion growing as `l^(1/2)` over a size `l`
/// (the linewidth-size relation of molecular clouds, Larson 1981).
#[derive(Clone, Debug, PartialEq)]
pub struct TurbulenceParams {
    /// Cells per side, at least 8 (rustfft handles any size; powers of two are fastest).
    pub grid: usize,
    /// `n_s` of `P(k) ~ k^-n_s`.
    pub spectral_index: f64,
    /// Smallest |m| with power; 1 is the box scale.
    pub k_min: f64,
    /// Largest |m| with power; `None` is the Nyquist number `grid / 2`.
    pub k_max: Option<f64>,
    /// Federrath et al. (2008)'s zeta: 1 solenoidal, 0 compressive (see [`project`]).
    pub solenoidal_fraction: f64,
    pub seed: u64,
}

impl Default for TurbulenceParams {
    /// Bate et al. (2003)'s field, divergence-free with `P(k) ~ k^-4`, on 64^3 cells (they
    /// used 128^3).
    fn default() -> Self {
        TurbulenceParams {
            grid: 64,
            spectral_index: 4.0,
            k_min: 1.0,
            k_max: None,
            solenoidal_fraction: 1.0,
            seed: 1,
        }
    }
}

/// Largest grid accepted: 3 complex fields of 1024^3 cells already need 51 GB.
const MAX_GRID: usize = 1024;

impl TurbulenceParams {
    /// The parameters checked; an error names the first bad one.
    pub fn validate(&self) -> Result<(), TurbulenceError> {
        if self.grid < 8 {
            return Err(invalid("grid", self.grid, "need at least 8 cells per side"));
        }
        if self.grid > MAX_GRID {
            return Err(invalid("grid", self.grid, "at most 1024 cells per side"));
        }
        if !self.spectral_index.is_finite() {
            return Err(invalid(
                "spectral_index",
                self.spectral_index,
                "must be finite",
            ));
        }
        if !(self.k_min >= 0.0 && self.k_min.is_finite()) {
            return Err(invalid("k_min", self.k_min, "must be finite and >= 0"));
        }
        if let Some(k_max) = self.k_max {
            if !(k_max >= self.k_min && k_max.is_finite()) {
                return Err(invalid("k_max", k_max, "must be finite and >= k_min"));
            }
        }
        let zeta = self.solenoidal_fraction;
        if !(0.0..=1.0).contains(&zeta) {
            return Err(invalid(
                "solenoidal_fraction (zeta)",
                zeta,
                "must lie in [0, 1]",
            ));
        }
        Ok(())
    }

    fn k_max_or_nyquist(&self) -> f64 {
        self.k_max.unwrap_or(self.grid as f64 / 2.0)
    }
}

/// A periodic velocity field on `n^3` nodes: node `(ix, iy, iz)` sits at
/// `lo + (ix, iy, iz) * side / n` and is stored at index `(iz * n + iy) * n + ix`.
#[derive(Clone, Debug, PartialEq)]
pub struct VelocityGrid {
    n: usize,
    side: f64,
    lo: [f64; 3],
    v: [Vec<f64>; 3],
}

type ComplexField = [Vec<Complex<f64>>; 3];

impl VelocityGrid {
    /// The field of `p` on the cube `[centre - side/2, centre + side/2)^3`, normalised to a
    /// mean `|v|^2` over the nodes of exactly 1 (to round-off): the amplitude is set later
    /// by [`scale_to_kinetic_energy`].
    ///
    /// Each mode `m` with `k_min <= |m| <= k_max` gets `v_hat = k^(-n_s/2) Pi(k) w` with
    /// `w = (g + i h) / sqrt(2)`, `g` and `h` independent standard normal 3-vectors (a
    /// Rayleigh amplitude and a uniform phase per component) and `Pi` the projection of
    /// [`project`]. Mode `-m` gets the complex conjugate, so the field is real. The mean
    /// (m = 0) and the Nyquist planes (any component `-n/2` for even n) carry no power: a
    /// Nyquist mode is its own alias, its gradient on the grid is undefined, and it cannot
    /// be both real and projected. The normal deviates come from [`SplitMix64`] in one
    /// fixed serial order over the nodes (storage order: x fastest, z slowest), six for
    /// each pair `(m, -m)` at the member whose first nonzero of (mz, my, mx) is positive,
    /// drawn whether in range or not, so that a change of `k_min` or `k_max` removes modes but leaves the
    /// others as they were. The FFTs run in parallel over independent lines, with the
    /// scalar (portable) rustfft planner so that the field does not depend on the CPU's
    /// SIMD path or the thread count.
    pub fn generate(
        p: &TurbulenceParams,
        side: f64,
        centre: [f64; 3],
    ) -> Result<Self, TurbulenceError> {
        p.validate()?;
        if !(side > 0.0 && side.is_finite()) {
            return Err(invalid("side", side, "must be finite and > 0"));
        }
        if !centre.iter().all(|c| c.is_finite()) {
            return Err(invalid("centre", format!("{centre:?}"), "must be finite"));
        }
        let n = p.grid;
        let field = real_space_field(p);
        let v = field.map(|c| c.iter().map(|z| z.re).collect::<Vec<f64>>());
        let mean_sq = (0..n * n * n)
            .map(|i| v[0][i] * v[0][i] + v[1][i] * v[1][i] + v[2][i] * v[2][i])
            .sum::<f64>()
            / (n * n * n) as f64;
        if !(mean_sq > 0.0) {
            let why = "no mode of the grid lies between k_min and k_max";
            return Err(invalid("k_min", p.k_min, why));
        }
        let s = 1.0 / mean_sq.sqrt();
        let v = v.map(|c| c.into_iter().map(|x| x * s).collect());
        let lo = centre.map(|c| c - 0.5 * side);
        Ok(VelocityGrid { n, side, lo, v })
    }

    /// Nodes per side.
    pub fn n(&self) -> usize {
        self.n
    }

    /// The cube's side `L`.
    pub fn side(&self) -> f64 {
        self.side
    }

    /// Node spacing `L / n`.
    pub fn cell(&self) -> f64 {
        self.side / self.n as f64
    }

    /// The cube's low corner, `centre - L/2`, where node (0, 0, 0) sits.
    pub fn lo(&self) -> [f64; 3] {
        self.lo
    }

    /// The velocity at node `(ix, iy, iz)`, indices taken modulo n (periodic).
    pub fn node(&self, ix: usize, iy: usize, iz: usize) -> [f64; 3] {
        let n = self.n;
        let i = ((iz % n) * n + iy % n) * n + ix % n;
        [self.v[0][i], self.v[1][i], self.v[2][i]]
    }

    /// The velocity at `x` by trilinear interpolation between the 8 surrounding nodes,
    /// periodic: a point outside the cube is wrapped into it. On average over positions
    /// trilinear weights scale a mode by the product over axes of `sinc^2(k_i dx / 2)`
    /// (0.41 at Nyquist, 0.99 at a tenth of it), so for steep spectra (n_s = 4) the
    /// particles keep all but the smallest-scale power.
    pub fn sample(&self, x: [f64; 3]) -> [f64; 3] {
        let n = self.n;
        let mut i0 = [0usize; 3];
        let mut f = [0.0; 3];
        for d in 0..3 {
            let u = ((x[d] - self.lo[d]) / self.cell()).rem_euclid(n as f64);
            let fl = u.floor();
            // rem_euclid can round up to n itself.
            i0[d] = (fl as usize).min(n - 1);
            f[d] = u - fl;
        }
        let mut out = [0.0; 3];
        for corner in 0..8 {
            let b = [corner & 1, (corner >> 1) & 1, corner >> 2];
            let w: f64 = (0..3)
                .map(|d| if b[d] == 1 { f[d] } else { 1.0 - f[d] })
                .product();
            let v = self.node(i0[0] + b[0], i0[1] + b[1], i0[2] + b[2]);
            for d in 0..3 {
                out[d] += w * v[d];
            }
        }
        out
    }

    /// The shell-averaged power spectrum of the grid, measured by FFT: for each shell of
    /// modes with `|m|` rounding to 1, 2, ... (empty shells left out), the pair (mean
    /// `|m|` of its modes, mean `|v_hat(m)|^2` per mode summed over the three components).
    /// `v_hat = n^-3 sum_x v(x) exp(-i k.x)`, so the power of all modes adds up to the
    /// mean `|v|^2` over the nodes (Parseval), and the second number estimates `P(k)` of
    /// [`TurbulenceParams`] up to the normalisation.
    pub fn power_spectrum(&self) -> Vec<(f64, f64)> {
        let n = self.n;
        let spec = self.spectrum();
        let n_shells = (3.0f64.sqrt() * n as f64 / 2.0) as usize + 2;
        let (mut count, mut k_sum, mut p_sum) = (
            vec![0usize; n_shells],
            vec![0.0; n_shells],
            vec![0.0; n_shells],
        );
        for (i, m) in modes(n) {
            let k = norm(m);
            let shell = (k + 0.5).floor() as usize;
            if shell == 0 {
                continue;
            }
            count[shell] += 1;
            k_sum[shell] += k;
            p_sum[shell] += spec.iter().map(|c| c[i].norm_sqr()).sum::<f64>();
        }
        (1..n_shells)
            .filter(|&s| count[s] > 0)
            .map(|s| (k_sum[s] / count[s] as f64, p_sum[s] / count[s] as f64))
            .collect()
    }

    /// The compressive (longitudinal) fraction of the power, measured by FFT:
    /// `sum |k.v_hat|^2 / k^2` over `sum |v_hat|^2`, all modes. A zeta projection gives
    /// `(1 - zeta)^2 / ((1 - zeta)^2 + 2 zeta^2)` on average (see [`project`]).
    pub fn compressive_fraction(&self) -> f64 {
        let spec = self.spectrum();
        let (mut long, mut total) = (0.0, 0.0);
        for (i, m) in modes(self.n) {
            let k2 = dot(m, m);
            if k2 == 0.0 {
                continue;
            }
            let kv: Complex<f64> = (0..3).map(|d| spec[d][i] * m[d]).sum();
            long += kv.norm_sqr() / k2;
            total += spec.iter().map(|c| c[i].norm_sqr()).sum::<f64>();
        }
        long / total
    }

    /// `v_hat` of the three components (forward FFT over n^3).
    fn spectrum(&self) -> ComplexField {
        let n3 = (self.n * self.n * self.n) as f64;
        std::array::from_fn(|d| {
            let mut z: Vec<Complex<f64>> = self.v[d]
                .iter()
                .map(|&x| Complex::new(x / n3, 0.0))
                .collect();
            fft3(&mut z, self.n, FftDirection::Forward);
            z
        })
    }
}

/// The signed wave number of FFT index `i` on `n` points: `i` below n/2, `i - n` above
/// (the Nyquist index n/2 of an even n maps to `-n/2`).
fn signed(i: usize, n: usize) -> i64 {
    if 2 * i < n {
        i as i64
    } else {
        i as i64 - n as i64
    }
}

/// Every node's index with its mode `m` as floats, in storage order.
fn modes(n: usize) -> impl Iterator<Item = (usize, [f64; 3])> {
    (0..n * n * n).map(move |i| {
        let (ix, iy, iz) = (i % n, (i / n) % n, i / (n * n));
        let m = [signed(ix, n), signed(iy, n), signed(iz, n)];
        (i, m.map(|c| c as f64))
    })
}

fn dot(a: [f64; 3], b: [f64; 3]) -> f64 {
    a[0] * b[0] + a[1] * b[1] + a[2] * b[2]
}

fn norm(a: [f64; 3]) -> f64 {
    dot(a, a).sqrt()
}

/// Federrath, Klessen & Schmidt (2008, ApJ 688, L79)'s projection of `w` for wave vector
/// `k` (nonzero): `P_ij w_j` with `P_ij = zeta (delta_ij - k_i k_j / k^2) + (1 - zeta) k_i k_j / k^2`
/// `= zeta delta_ij + (1 - 2 zeta) k_i k_j / k^2`. Of an isotropic random `w` (one
/// longitudinal and two transverse degrees of freedom, equal power each), it keeps the
/// compressive fraction `(1 - zeta)^2 / ((1 - zeta)^2 + 2 zeta^2)` of the power (cf.
/// Federrath et al. 2010, A&A 512, A81, for D = 3): 0 at zeta = 1, 1/3 at zeta = 1/2 (the
/// projection is then half the identity), 1 at zeta = 0.
pub fn project(k: [f64; 3], w: [f64; 3], zeta: f64) -> [f64; 3] {
    let k2 = dot(k, k);
    let c = (1.0 - 2.0 * zeta) * dot(k, w) / k2;
    [
        zeta * w[0] + c * k[0],
        zeta * w[1] + c * k[1],
        zeta * w[2] + c * k[2],
    ]
}

/// Whether `m` is the member of its conjugate pair `(m, -m)` that draws the random
/// numbers: the first nonzero of (mz, my, mx) is positive. Excludes m = 0.
fn draws(m: [i64; 3]) -> bool {
    m[2] > 0 || (m[2] == 0 && (m[1] > 0 || (m[1] == 0 && m[0] > 0)))
}

/// The Hermitian spectrum of `p` (see [`VelocityGrid::generate`]), unnormalised.
fn spectrum_of(p: &TurbulenceParams) -> ComplexField {
    let n = p.grid;
    let (k_min, k_max) = (p.k_min, p.k_max_or_nyquist());
    let nyquist = |m: [i64; 3]| n.is_multiple_of(2) && m.contains(&(-(n as i64) / 2));
    let mut spec: ComplexField = std::array::from_fn(|_| vec![Complex::new(0.0, 0.0); n * n * n]);
    let mut rng = SplitMix64::new(p.seed);
    for i in 0..n * n * n {
        let idx = [i % n, (i / n) % n, i / (n * n)];
        let m = idx.map(|c| signed(c, n));
        if !draws(m) || nyquist(m) {
            continue;
        }
        let (g, h) = (rng.gaussian3(), rng.gaussian3());
        let kv = m.map(|c| c as f64);
        let k = norm(kv);
        if k < k_min || k > k_max {
            continue;
        }
        let amp = k.powf(-0.5 * p.spectral_index) * std::f64::consts::FRAC_1_SQRT_2;
        let (re, im) = (
            project(kv, g, p.solenoidal_fraction),
            project(kv, h, p.solenoidal_fraction),
        );
        let [jx, jy, jz] = idx.map(|c| (n - c) % n);
        let j = (jz * n + jy) * n + jx;
        for d in 0..3 {
            let z = Complex::new(amp * re[d], amp * im[d]);
            spec[d][i] = z;
            spec[d][j] = z.conj();
        }
    }
    spec
}

/// The inverse FFT of [`spectrum_of`]: real to round-off, the imaginary parts kept for the
/// tests.
fn real_space_field(p: &TurbulenceParams) -> ComplexField {
    let mut field = spectrum_of(p);
    for c in field.iter_mut() {
        fft3(c, p.grid, FftDirection::Inverse);
    }
    field
}

/// The unnormalised 3D FFT of `data` (index `(iz * n + iy) * n + ix`) in place: three
/// passes of 1D FFTs along the contiguous axis, each followed by [`rotate`].
fn fft3(data: &mut Vec<Complex<f64>>, n: usize, direction: FftDirection) {
    let fft: Arc<dyn Fft<f64>> = FftPlannerScalar::new().plan_fft(n, direction);
    let scratch_len = fft.get_inplace_scratch_len();
    for _ in 0..3 {
        data.par_chunks_mut(n).for_each_init(
            || vec![Complex::new(0.0, 0.0); scratch_len],
            |scratch, line| fft.process_with_scratch(line, scratch),
        );
        *data = rotate(data, n);
    }
}

/// The axes cycled, (outer, middle, inner) to (inner, outer, middle): three rotations are
/// the identity, and each brings the next axis to the contiguous place. A pure copy, so
/// the parallel fill is deterministic.
fn rotate(data: &[Complex<f64>], n: usize) -> Vec<Complex<f64>> {
    let mut out = vec![Complex::new(0.0, 0.0); data.len()];
    out.par_chunks_mut(n).enumerate().for_each(|(c, line)| {
        let (inner, outer) = (c / n, c % n);
        for (mid, z) in line.iter_mut().enumerate() {
            *z = data[(outer * n + mid) * n + inner];
        }
    });
    out
}

/// Refuses a grid too coarse for `n_particles` filling `cloud_volume` (e.g. `4/3 pi R^3`):
/// the cell `L / n` must not exceed twice the mean interparticle spacing
/// `d = (V / N)^(1/3)`. Why 2: the grid's shortest wavelength is `2 L / n <= 4 d`, about
/// the SPH kernel's diameter (`4 h ~ 4.6 d` for ~50 neighbours), so the field has power
/// down to the smallest scale the particles resolve; finer grids add nothing the
/// particles can carry. For a cloud filling the box this is `n^3 >= N / 8`; Bate et al.
/// (2003)'s 128^3 grid for 3.5 million particles in an inscribed sphere passes (cell =
/// 1.5 d).
pub fn check_grid_resolution(
    grid: &VelocityGrid,
    n_particles: usize,
    cloud_volume: f64,
) -> Result<(), TurbulenceError> {
    if !(cloud_volume > 0.0 && cloud_volume.is_finite()) {
        return Err(invalid(
            "cloud_volume",
            cloud_volume,
            "must be finite and > 0",
        ));
    }
    if n_particles == 0 {
        return Err(invalid("n_particles", n_particles, "must be > 0"));
    }
    let spacing = (cloud_volume / n_particles as f64).cbrt();
    if grid.cell() <= 2.0 * spacing {
        return Ok(());
    }
    Err(TurbulenceError::GridTooCoarse {
        grid: grid.n,
        cell: grid.cell(),
        spacing,
        n_particles,
        needed: (grid.side / (2.0 * spacing)).ceil() as usize,
    })
}

/// The grid's velocities at the particles ([`VelocityGrid::sample`], in parallel), less
/// their mass-weighted mean so that the cloud has no net momentum. Amplitudes are the
/// grid's (unit mean `|v|^2` over the nodes); [`scale_to_kinetic_energy`] sets them.
///
/// # Panics
/// If `pos` and `mass` differ in length.
pub fn turbulent_velocities(pos: &[[f64; 3]], mass: &[f64], grid: &VelocityGrid) -> Vec<[f64; 3]> {
    assert_eq!(pos.len(), mass.len(), "one mass per position");
    let mut vel: Vec<[f64; 3]> = pos.par_iter().map(|&x| grid.sample(x)).collect();
    remove_mean_velocity(&mut vel, mass);
    vel
}

/// Neumaier's compensated sum, so that energies and momenta are exact to a few ulps
/// whatever the particle number (a plain sum drifts as ~sqrt(N) eps).
fn compensated_sum(terms: impl Iterator<Item = f64>) -> f64 {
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

/// `sum 1/2 m |v|^2`, compensated (serial, so the same bits for any thread count).
pub fn kinetic_energy(vel: &[[f64; 3]], mass: &[f64]) -> f64 {
    compensated_sum(vel.iter().zip(mass).map(|(v, &m)| 0.5 * m * dot(*v, *v)))
}

/// Subtracts the mass-weighted mean velocity; leaves `vel` alone if the total mass is not
/// positive.
fn remove_mean_velocity(vel: &mut [[f64; 3]], mass: &[f64]) {
    let total = compensated_sum(mass.iter().copied());
    if !(total > 0.0) {
        return;
    }
    let mean: [f64; 3] = std::array::from_fn(|d| {
        compensated_sum(vel.iter().zip(mass).map(|(v, &m)| m * v[d])) / total
    });
    for v in vel.iter_mut() {
        for d in 0..3 {
            v[d] -= mean[d];
        }
    }
}

/// Removes the mass-weighted mean velocity (zero net momentum), then scales the velocities
/// so that `sum 1/2 m |v|^2` is `e_kin` to round-off (a few ulps).
pub fn scale_to_kinetic_energy(
    vel: &mut [[f64; 3]],
    mass: &[f64],
    e_kin: f64,
) -> Result<(), TurbulenceError> {
    if !(e_kin >= 0.0 && e_kin.is_finite()) {
        return Err(invalid("e_kin", e_kin, "must be finite and >= 0"));
    }
    if vel.len() != mass.len() {
        let value = format!("{} (vel.len() = {})", mass.len(), vel.len());
        return Err(invalid("mass.len()", value, "need one mass per velocity"));
    }
    let total = compensated_sum(mass.iter().copied());
    if !(total > 0.0 && total.is_finite()) {
        return Err(invalid("total mass", total, "must be finite and > 0"));
    }
    remove_mean_velocity(vel, mass);
    if e_kin == 0.0 {
        vel.fill([0.0; 3]);
        return Ok(());
    }
    let e_now = kinetic_energy(vel, mass);
    if !(e_now > 0.0 && e_now.is_finite()) {
        let why = "the velocities must be finite and not all equal";
        return Err(invalid("kinetic energy before scaling", e_now, why));
    }
    let s = (e_kin / e_now).sqrt();
    for v in vel.iter_mut() {
        *v = v.map(|c| c * s);
    }
    Ok(())
}

fn finite_non_negative(name: &'static str, x: f64) -> Result<f64, TurbulenceError> {
    if x >= 0.0 && x.is_finite() {
        Ok(x)
    } else {
        Err(invalid(name, x, "must be finite and >= 0"))
    }
}

fn finite_e_grav(e_grav: f64) -> Result<f64, TurbulenceError> {
    if e_grav.is_finite() {
        Ok(e_grav.abs())
    } else {
        Err(invalid("e_grav", e_grav, "must be finite"))
    }
}

/// The kinetic energy `ratio |e_grav|` for a ratio `E_kin / |E_grav|` (Bate et al. 2003
/// used 1); `e_grav` may be given with either sign.
pub fn kinetic_energy_from_ratio(ratio: f64, e_grav: f64) -> Result<f64, TurbulenceError> {
    let ratio = finite_non_negative("ratio E_kin/|E_grav|", ratio)?;
    Ok(ratio * finite_e_grav(e_grav)?)
}

/// The kinetic energy for a virial parameter `alpha_vir = 2 E_kin / |E_grav|`
/// (`alpha_vir |e_grav| / 2`): Bertoldi & McKee (1992, ApJ 395, 140)'s
/// `alpha = 5 sigma^2 R / (G M)` with `sigma` the one-dimensional dispersion, taken with
/// their geometric factor a = 1 (`E_grav = -3/5 a G M^2 / R`, exact for a uniform sphere,
/// where `E_kin = 3/2 M sigma^2` makes the two forms equal). 1 is virial equilibrium, 2
/// marginally bound. `e_grav` may be given with either sign.
pub fn kinetic_energy_from_virial_parameter(
    alpha_vir: f64,
    e_grav: f64,
) -> Result<f64, TurbulenceError> {
    let alpha = finite_non_negative("alpha_vir", alpha_vir)?;
    Ok(0.5 * alpha * finite_e_grav(e_grav)?)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn params(grid: usize, spectral_index: f64, zeta: f64, seed: u64) -> TurbulenceParams {
        TurbulenceParams {
            grid,
            spectral_index,
            solenoidal_fraction: zeta,
            seed,
            ..TurbulenceParams::default()
        }
    }

    /// Largest |k.v_hat| / (|k| |v_hat|) (longitudinal) or |k x v_hat| / (|k| |v_hat|)
    /// (transverse) over the modes in range, measured on the grid's own FFT.
    fn worst_ratio(g: &VelocityGrid, p: &TurbulenceParams, longitudinal: bool) -> f64 {
        let spec = g.spectrum();
        let mut worst = 0.0f64;
        for (i, m) in modes(g.n) {
            let k = norm(m);
            let nyq = m.iter().any(|&c| c == -(g.n as f64) / 2.0);
            if k < p.k_min || k > p.k_max_or_nyquist() || nyq || k == 0.0 {
                continue;
            }
            let v: [Complex<f64>; 3] = std::array::from_fn(|d| spec[d][i]);
            let vn = v.iter().map(|z| z.norm_sqr()).sum::<f64>().sqrt();
            let part = if longitudinal {
                (v[0] * m[0] + v[1] * m[1] + v[2] * m[2]).norm()
            } else {
                let c = [
                    v[1] * m[2] - v[2] * m[1],
                    v[2] * m[0] - v[0] * m[2],
                    v[0] * m[1] - v[1] * m[0],
                ];
                c.iter().map(|z| z.norm_sqr()).sum::<f64>().sqrt()
            };
            worst = worst.max(part / (k * vn));
        }
        worst
    }

    /// zeta = 1: k.v_hat vanishes mode by mode; zeta = 0: k x v_hat does. Measured
    /// worst-mode ratios 9e-14 and 6e-13: the FFT's round-off is absolute, ~eps log2(n^3)
    /// of the field's rms in every mode, and the weakest modes in range (k = 32) are
    /// k^-2 ~ 1e-3 of the strongest, so ~1e-12 is round-off here: 1e-11 bound, against
    /// O(1) for an unprojected field.
    #[test]
    fn projection_removes_the_longitudinal_or_transverse_part() {
        let p = params(64, 4.0, 1.0, 3);
        let g = VelocityGrid::generate(&p, 1.0, [0.0; 3]).unwrap();
        let div = worst_ratio(&g, &p, true);
        println!("zeta = 1: worst |k.v_hat|/(|k||v_hat|) = {div:.2e}");
        assert!(div < 1e-11, "{div}");
        let p = params(64, 4.0, 0.0, 3);
        let g = VelocityGrid::generate(&p, 1.0, [0.0; 3]).unwrap();
        let curl = worst_ratio(&g, &p, false);
        println!("zeta = 0: worst |k x v_hat|/(|k||v_hat|) = {curl:.2e}");
        assert!(curl < 1e-11, "{curl}");
    }

    /// The conjugate pairs make the inverse FFT real: its imaginary parts are round-off,
    /// measured max 0 (n = 15, 16: rustfft's butterflies combine the pairs symmetrically)
    /// and 1.2e-15 (n = 64) of the rms; 1e-13 bound. Odd n (no Nyquist plane) too. The
    /// same spectrum with one mode's partner dropped gives 2.3e-2 of the rms: the check
    /// sees a broken pair.
    #[test]
    fn field_is_real() {
        let max_im_over_rms = |f: &ComplexField| {
            let rms =
                (f.iter().flatten().map(|z| z.re * z.re).sum::<f64>() / f[0].len() as f64).sqrt();
            f.iter().flatten().map(|z| z.im.abs()).fold(0.0, f64::max) / rms
        };
        for n in [15, 16, 64] {
            let r = max_im_over_rms(&real_space_field(&params(n, 2.0, 0.5, 9)));
            println!("n = {n}: max |Im| / rms = {r:.2e}");
            assert!(r < 1e-13, "n = {n}: {r}");
        }
        let mut broken = spectrum_of(&params(16, 2.0, 0.5, 9));
        let partner = (15 * 16 + 15) * 16 + 15;
        broken[0][partner] = Complex::new(0.0, 0.0);
        for c in broken.iter_mut() {
            fft3(c, 16, FftDirection::Inverse);
        }
        let r = max_im_over_rms(&broken);
        println!("one pair broken: max |Im| / rms = {r:.2e}");
        assert!(r > 1e-6, "{r}");
    }

    /// The measured spectrum of a flat field (n_s = 0) with k in [3, 5] is empty outside
    /// the band (FFT round-off squared: measured 1.2e-32 of the in-band power per mode,
    /// bound 1e-20) and Parseval holds: the power of all modes adds up to the unit mean
    /// |v|^2 (measured 1 + 8.9e-16; 1e-12).
    #[test]
    fn band_limits_and_parseval() {
        let p = TurbulenceParams {
            k_min: 3.0,
            k_max: Some(5.0),
            ..params(16, 0.0, 1.0, 2)
        };
        let g = VelocityGrid::generate(&p, 2.0, [1.0; 3]).unwrap();
        let spec = g.power_spectrum();
        let in_band = |k: f64| (2.5..5.5).contains(&k);
        let peak = spec
            .iter()
            .filter(|s| in_band(s.0))
            .map(|s| s.1)
            .fold(0.0, f64::max);
        let outside = spec
            .iter()
            .filter(|s| !in_band(s.0))
            .map(|s| s.1)
            .fold(0.0, f64::max);
        let total = compensated_sum(g.spectrum().iter().flatten().map(|z| z.norm_sqr()));
        println!(
            "outside / peak = {:.1e}; 1 - total = {:.1e}",
            outside / peak,
            1.0 - total
        );
        assert!(outside < 1e-20 * peak, "{outside} vs {peak}");
        assert!((total - 1.0).abs() < 1e-12, "{total}");
    }

    /// Sampling at a node returns the node (to the round-off of (x - lo)/dx, 1e-12); at the
    /// centre of a cell it is the mean of its 8 corners; and it is periodic with period L
    /// (to the round-off of wrapping, 1e-12).
    #[test]
    fn trilinear_sampling() {
        let g = VelocityGrid::generate(&params(8, 4.0, 1.0, 4), 2.0, [0.5, -1.0, 3.0]).unwrap();
        let dx = g.cell();
        let lo = g.lo();
        let at = |i: usize, j: usize, k: usize| {
            [
                lo[0] + i as f64 * dx,
                lo[1] + j as f64 * dx,
                lo[2] + k as f64 * dx,
            ]
        };
        let close = |a: [f64; 3], b: [f64; 3]| (0..3).all(|d| (a[d] - b[d]).abs() < 1e-12);
        assert!(close(g.sample(at(3, 5, 7)), g.node(3, 5, 7)));
        let c = at(7, 0, 2).map(|x| x + 0.5 * dx);
        let mut mean = [0.0; 3];
        for b in 0..8 {
            let v = g.node(7 + (b & 1), (b >> 1) & 1, 2 + (b >> 2));
            for d in 0..3 {
                mean[d] += v[d] / 8.0;
            }
        }
        assert!(close(g.sample(c), mean));
        let x = [0.123, -0.456, 3.789];
        assert!(close(
            g.sample(x),
            g.sample([x[0] + 2.0, x[1] - 4.0, x[2] + 6.0])
        ));
    }

    /// A zero target stops the particles; mismatched lengths and velocities without
    /// kinetic energy are refused by name.
    #[test]
    fn scaling_edge_cases() {
        let mut vel = vec![[1.0, 2.0, 3.0], [0.0, 1.0, 0.0]];
        scale_to_kinetic_energy(&mut vel, &[1.0, 2.0], 0.0).unwrap();
        assert_eq!(vel, vec![[0.0; 3]; 2]);
        let e = scale_to_kinetic_energy(&mut vel, &[1.0, 2.0], 1.0).unwrap_err();
        assert!(
            e.to_string().contains("kinetic energy before scaling = 0"),
            "{e}"
        );
        let e = scale_to_kinetic_energy(&mut vel, &[1.0], 1.0).unwrap_err();
        assert!(
            e.to_string().contains("mass.len() = 1 (vel.len() = 2)"),
            "{e}"
        );
    }

    /// The compensated sum is exact where a plain one loses everything: 1 + 1e100 - 1e100.
    #[test]
    fn compensated_sum_keeps_small_terms() {
        let s = compensated_sum([1.0, 1e100, 1.0, -1e100].into_iter());
        assert_eq!(s, 2.0);
    }
}
