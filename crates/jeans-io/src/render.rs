//! SPH-interpolated pictures of the gas of a snapshot (`jeans render`; docs/render.md).
//!
//! Every particle `b` is a kernel of support `H_b = 2 h_b` (crates/jeans/src/kernel) drawn on
//! the pixel grid:
//! * column density `Sigma(R) = sum_b m_b F(|R - R_b| / H_b) / H_b^2`, with the projected kernel
//!   `F(Q) = C int f(sqrt(Q^2 + s^2)) ds` over the chord `|s| < sqrt(1 - Q^2)` (`W = C/H^3 f(r/H)`);
//! * slice density `rho(R, z0) = sum_b m_b W(sqrt(|R - R_b|^2 + (z0 - z_b)^2), h_b)`;
//! * mass-weighted projected temperature (or `u`) `sum_b m_b u_b F / H_b^2` over `Sigma`.
//!
//! Pixels are area averages rather than point samples, so that mass is conserved whatever
//! the resolution: the values a particle puts on the pixel centres of its footprint are
//! scaled so that they add up to its exact mass (its exact in-plane integral for a slice),
//! and a particle whose footprint holds no pixel centre puts all of it into its own pixel.
//! Each row band of the image sums its particles in index order, so the bytes do not depend
//! on the number of threads.

use crate::font;
use crate::hdf5_snapshot::{read_snapshot, DatasetValues, UnitSystem};
use crate::raster::{self, Canvas, Rgb, BLACK, WHITE};
use crate::snapshot::{read_particle_datasets, take_particles, CODE_UNITS};
use jeans::kernel::{Kernel, KernelKind, SUPPORT};
use rayon::prelude::*;
use std::path::Path;

/// Points of the projected-kernel table over `Q` and of the planar one over `Z`, both in
/// [0, 1]. Linear interpolation is good to ~(1/N)^2 |F''| / 8: below 1e-6 of F(0) for all
/// four kernels (measured against Simpson's rule in the tests).
const TABLE_POINTS: usize = 4096;

/// Footprints wider than this (in pixels of support radius) are not normalised by their
/// pixel sum: the midpoint sum is then within ~1e-6 of the integral, and summing millions of
/// pixels outside a zoomed-in image would only cost time.
const NORMALISE_BELOW: f64 = 64.0;

/// Boltzmann's constant (erg/K) and the hydrogen-atom mass (g), CODATA 2018.
pub const K_BOLTZMANN_CGS: f64 = 1.380649e-16;
pub const M_HYDROGEN_CGS: f64 = 1.6735575e-24;

#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Quantity {
    ColumnDensity,
    DensitySlice,
    Temperature,
}

impl Quantity {
    pub fn from_name(s: &str) -> Option<Quantity> {
        match s {
            "column_density" => Some(Quantity::ColumnDensity),
            "density_slice" => Some(Quantity::DensitySlice),
            "temperature" => Some(Quantity::Temperature),
            _ => None,
        }
    }
}

/// The gas of a snapshot, as the renderer needs it. `h` follows Jeans' convention (`H = 2h`).
#[derive(Clone, Debug, Default)]
pub struct Gas {
    pub pos: Vec<[f64; 3]>,
    pub mass: Vec<f64>,
    pub h: Vec<f64>,
    pub u: Vec<f64>,
}

/// A sink particle as the picture marks it.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct SinkMark {
    pub pos: [f64; 3],
    pub r_acc: f64,
}

/// A snapshot's gas with what the picture's labels need.
#[derive(Clone, Debug)]
pub struct Frame {
    pub gas: Gas,
    /// Sinks (PartType3), marked on the map.
    pub sinks: Vec<SinkMark>,
    pub time: f64,
    /// Box side lengths if the box is periodic (coordinates in [0, L)).
    pub periodic: Option<[f64; 3]>,
    pub kernel: KernelKind,
    pub units: UnitSystem,
    pub gamma: f64,
    pub run_name: String,
    /// `hydro:eos` from the snapshot's parameters, if recorded.
    pub eos: Option<String>,
}

/// Reads the gas (PartType0) and sinks (PartType3) of a Jeans snapshot. The kernel is the
/// one the file names.
pub fn load_frame(path: &Path) -> Result<Frame, String> {
    let mut snap = read_particle_datasets(path)?;
    let kernel = KernelKind::from_name(&snap.header.kernel_name).ok_or_else(|| {
        format!(
            "{}: /HydroScheme kernel {:?} is not one of Jeans' kernels (cubic_spline, wendland_c2, wendland_c4, wendland_c6)",
            path.display(),
            snap.header.kernel_name
        )
    })?;
    let read = take_particles(&mut snap, path, kernel)?;
    let (p, time) = (read.gas, read.time);
    if p.is_empty() {
        return Err(format!(
            "{}: no gas particles (/PartType0) to render",
            path.display()
        ));
    }
    let eos = snap
        .parameters
        .iter()
        .find(|(k, _)| k == "hydro:eos")
        .map(|(_, v)| v.clone());
    Ok(Frame {
        gas: Gas {
            pos: p.pos,
            mass: p.mass,
            h: p.h,
            u: p.u,
        },
        sinks: (0..read.sinks.len())
            .map(|i| SinkMark {
                pos: read.sinks.pos[i],
                r_acc: read.sinks.r_acc[i],
            })
            .collect(),
        time,
        periodic: snap.header.periodic.then_some(snap.header.box_size),
        kernel,
        units: snap.units,
        gamma: snap.header.gamma,
        run_name: snap.header.run_name.clone(),
        eos,
    })
}

/// The `Densities` dataset of the gas, if the file has one (for `jeans info`).
pub fn gas_densities(path: &Path) -> Result<Option<Vec<f64>>, String> {
    let snap = read_snapshot(path).map_err(|e| e.to_string())?;
    Ok(snap
        .groups
        .iter()
        .find(|g| g.part_type == 0)
        .and_then(|g| g.datasets.iter().find(|d| d.name == "Densities"))
        .and_then(|d| match &d.values {
            DatasetValues::F64(v) => Some(v.clone()),
            _ => None,
        }))
}

/// The window of a picture: line of sight along `axis`, image axes the next two in cyclic
/// order (z: x right, y up; x: y, z; y: z, x), so that the picture is seen from +axis.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct View {
    pub axis: usize,
    pub centre: [f64; 3],
    /// Extent along the horizontal and vertical image axes.
    pub width: f64,
    pub height: f64,
    /// Pixels along the horizontal and vertical image axes.
    pub nx: usize,
    pub ny: usize,
}

impl View {
    pub fn image_axes(&self) -> (usize, usize) {
        ((self.axis + 1) % 3, (self.axis + 2) % 3)
    }

    pub fn pixel(&self) -> f64 {
        self.width / self.nx as f64
    }

    /// Default window: the box (centre and sides) for a periodic run. Otherwise, with
    /// `mass_fraction` f < 1, a square around the density-weighted centre (weights
    /// `m rho`, `rho ~ m / h^3`) [`FRAME_MARGIN`] times as wide as the smallest one centred
    /// there that holds the fraction f of the gas mass, never wider than the whole gas: the
    /// dense structure fills the picture rather than a faint envelope. With f >= 1, centred
    /// on the centre of mass and wide enough to hold every kernel whole (2% margin).
    /// `centre` and `width` given override these. `resolution` pixels along the horizontal
    /// axis; the vertical count keeps pixels square.
    pub fn default_for(
        frame: &Frame,
        axis: usize,
        centre: Option<[f64; 3]>,
        width: Option<f64>,
        resolution: usize,
        mass_fraction: f64,
    ) -> View {
        let (ix, iy) = ((axis + 1) % 3, (axis + 2) % 3);
        let g = &frame.gas;
        let zoom = mass_fraction < 1.0 && frame.periodic.is_none();
        let weighted_centre = |w: &dyn Fn(usize) -> f64| {
            let total: f64 = (0..g.pos.len()).map(w).sum();
            let mut c = [0.0; 3];
            for (b, x) in g.pos.iter().enumerate() {
                for k in 0..3 {
                    c[k] += w(b) * x[k] / total;
                }
            }
            c
        };
        let centre = centre.unwrap_or_else(|| match frame.periodic {
            Some(l) => l.map(|s| 0.5 * s),
            None if zoom => weighted_centre(&|b| g.mass[b] * g.mass[b] / g.h[b].powi(3)),
            None => weighted_centre(&|b| g.mass[b]),
        });
        let (w, h) = match (width, frame.periodic) {
            (Some(w), _) => (w, w),
            (None, Some(l)) => (l[ix], l[iy]),
            (None, None) => {
                let reach = |b: usize| {
                    let x = g.pos[b];
                    (x[ix] - centre[ix]).abs().max((x[iy] - centre[iy]).abs())
                };
                let all = (0..g.pos.len())
                    .map(|b| reach(b) + SUPPORT * g.h[b])
                    .fold(0.0, f64::max);
                let mut side = 2.04 * all.max(1e-30);
                if zoom {
                    let half = mass_quantile(
                        (0..g.pos.len()).map(|b| (reach(b), g.mass[b])).collect(),
                        mass_fraction.max(0.0),
                    );
                    if half > 0.0 {
                        side = side.min(2.0 * FRAME_MARGIN * half);
                    }
                }
                (side, side)
            }
        };
        let nx = resolution.max(1);
        let ny = ((nx as f64 * h / w).round() as usize).max(1);
        View {
            axis,
            centre,
            width: w,
            height: ny as f64 * w / nx as f64,
            nx,
            ny,
        }
    }
}

/// The automatic window is this many times the half-side that holds the chosen fraction of
/// the mass: a uniform sphere's 90% square (0.81 R) then shows the whole sphere.
pub const FRAME_MARGIN: f64 = 1.25;

/// Default fraction of the gas mass the automatic window is built around.
pub const DEFAULT_MASS_FRACTION: f64 = 0.9;

/// The smallest `d` such that the (distance, mass) pairs with distance <= d hold the
/// fraction `f` of the mass.
fn mass_quantile(mut pairs: Vec<(f64, f64)>, f: f64) -> f64 {
    pairs.sort_by(|a, b| a.0.total_cmp(&b.0));
    let total: f64 = pairs.iter().map(|p| p.1).sum();
    let mut acc = 0.0;
    for (d, m) in &pairs {
        acc += m;
        if acc >= f * total {
            return *d;
        }
    }
    pairs.last().map_or(0.0, |p| p.0)
}

/// The line-of-sight integral and the slice integral of a kernel, tabulated once.
#[derive(Clone, Debug)]
pub struct ProjectedKernel {
    pub kind: KernelKind,
    /// `F(Q)` at `Q = i / N`, `F(1) = 0`.
    projected: Vec<f64>,
    /// `G(Z) = 2 pi C int_Z^1 f(q) q dq`: the integral of `H W` over a plane at `|z| = Z H`.
    planar: Vec<f64>,
}

impl ProjectedKernel {
    pub fn new(kind: KernelKind) -> ProjectedKernel {
        jeans::with_kernel!(kind, K, Self::build::<K>(kind))
    }

    fn build<K: Kernel>(kind: KernelKind) -> ProjectedKernel {
        let n = TABLE_POINTS;
        let projected = (0..=n)
            .map(|i| {
                let q = i as f64 / n as f64;
                // F(Q) = 2 C int_0^sqrt(1-Q^2) f(sqrt(Q^2+s^2)) ds, split where the cubic
                // spline's pieces meet (q = 1/2): both pieces are then smooth in s.
                let smax = (1.0 - q * q).max(0.0).sqrt();
                let knot = (0.25 - q * q).max(0.0).sqrt();
                let g = |s: f64| K::f((q * q + s * s).sqrt());
                2.0 * K::NORM * (gauss_legendre(g, 0.0, knot) + gauss_legendre(g, knot, smax))
            })
            .collect();
        let planar = (0..=n)
            .map(|i| {
                let z = i as f64 / n as f64;
                let g = |q: f64| K::f(q) * q;
                let inner = if z < 0.5 {
                    gauss_legendre(g, z, 0.5)
                } else {
                    0.0
                };
                let outer = gauss_legendre(g, z.max(0.5), 1.0);
                2.0 * std::f64::consts::PI * K::NORM * (inner + outer)
            })
            .collect();
        ProjectedKernel {
            kind,
            projected,
            planar,
        }
    }

    fn lookup(table: &[f64], x: f64) -> f64 {
        if !(x < 1.0) {
            return 0.0;
        }
        let t = x.max(0.0) * TABLE_POINTS as f64;
        let i = (t as usize).min(TABLE_POINTS - 1);
        let a = t - i as f64;
        table[i] * (1.0 - a) + table[i + 1] * a
    }

    /// `F(Q)`: `Sigma = m F(R/H) / H^2` for one particle of support `H`.
    pub fn projected(&self, q: f64) -> f64 {
        Self::lookup(&self.projected, q)
    }

    /// `G(Z)`: the in-plane integral of one particle's density at height `Z H` is `m G / H`.
    pub fn planar(&self, z: f64) -> f64 {
        Self::lookup(&self.planar, z)
    }
}

/// 16-point Gauss–Legendre on 8 equal pieces of [a, b]: exact for the kernels' polynomial
/// pieces, and 1e-12 on the smooth chord integrands.
fn gauss_legendre(f: impl Fn(f64) -> f64, a: f64, b: f64) -> f64 {
    static NODES: std::sync::OnceLock<Vec<(f64, f64)>> = std::sync::OnceLock::new();
    if !(b > a) {
        return 0.0;
    }
    let nodes = NODES.get_or_init(|| jeans::quadrature::gauss_legendre(16));
    jeans::quadrature::composite(f, a, b, 8, nodes)
}

/// A rendered field, row 0 at the top (largest vertical coordinate), in code units.
#[derive(Clone, Debug, PartialEq)]
pub struct Map {
    pub nx: usize,
    pub ny: usize,
    /// Side of a (square) pixel.
    pub pixel: f64,
    pub values: Vec<f64>,
}

impl Map {
    pub fn at(&self, i: usize, j: usize) -> f64 {
        self.values[j * self.nx + i]
    }
}

/// One particle (or one periodic image of it) in pixel coordinates.
#[derive(Clone, Copy, Debug)]
struct Sprite {
    /// Centre, in pixels from the image's left and top edges.
    u: f64,
    v: f64,
    /// Support radius in pixels.
    big_h: f64,
    /// Squared line-of-sight offset from the slice plane, pixels^2 (zero for projections).
    dz2: f64,
    /// Multiplies the profile (`F` or `f`) at a pixel centre for each channel; for a point
    /// sprite, the value given to its own pixel.
    amp: [f64; 2],
    point: bool,
}

/// Rows per band of the parallel deposit.
const BAND: usize = 8;

/// Renders `quantity` of `gas` in `view` with the kernel `kernel`. `periodic`: box sides for
/// periodic images. For `Temperature` the map holds the mass-weighted projected `u` (the
/// conversion to kelvin is [`temperature_factor`]); pixels without gas are 0.
pub fn render_map(
    gas: &Gas,
    kernel: &ProjectedKernel,
    view: &View,
    quantity: Quantity,
    periodic: Option<[f64; 3]>,
) -> Map {
    let (ix, iy) = view.image_axes();
    let dx = view.pixel();
    let dx2 = dx * dx;
    let x0 = view.centre[ix] - 0.5 * view.width;
    let y1 = view.centre[iy] + 0.5 * view.height;
    let (nx, ny) = (view.nx, view.ny);
    let norm = jeans::with_kernel!(kernel.kind, K, K::NORM);
    let profile = |d2: f64, s: &Sprite| -> f64 {
        match quantity {
            Quantity::DensitySlice => {
                let q = (d2 + s.dz2).sqrt() / s.big_h;
                jeans::with_kernel!(kernel.kind, K, K::f(q))
            }
            _ => kernel.projected(d2.sqrt() / s.big_h),
        }
    };
    // Pixel-index range of the footprint along one axis: centres c + 0.5 within r of p.
    let range = |p: f64, r: f64| -> (i64, i64) {
        ((p - r - 0.5).ceil() as i64, (p + r - 0.5).floor() as i64)
    };
    let make_sprites = |b: usize| -> Vec<Sprite> {
        let x = gas.pos[b];
        let m = gas.mass[b];
        let big_h = SUPPORT * gas.h[b];
        let channel = |a: f64| [a, a * gas.u[b]];
        let mut dz2 = 0.0;
        // Slice: only kernels that reach the plane; their in-plane integral m G(Z)/H.
        let target = if quantity == Quantity::DensitySlice {
            let mut dz = x[view.axis] - view.centre[view.axis];
            if let Some(l) = periodic {
                let l = l[view.axis];
                dz -= l * (dz / l).round();
            }
            if dz.abs() >= big_h {
                return Vec::new();
            }
            dz2 = (dz / dx).powi(2);
            m * kernel.planar(dz.abs() / big_h) / big_h
        } else {
            m
        };
        let shifts = |k: usize| -> Vec<f64> {
            match periodic {
                Some(l) => vec![0.0, -l[k], l[k]],
                None => vec![0.0],
            }
        };
        let hp = big_h / dx;
        let rp = (hp * hp - dz2).max(0.0).sqrt();
        let mut out = Vec::new();
        for sx in shifts(ix) {
            for sy in shifts(iy) {
                let u = (x[ix] + sx - x0) / dx;
                let v = (y1 - (x[iy] + sy)) / dx;
                // Skip images that cannot touch the window (the pixel containing u counts).
                if u + rp < -1.0 || u - rp > nx as f64 + 1.0 {
                    continue;
                }
                if v + rp < -1.0 || v - rp > ny as f64 + 1.0 {
                    continue;
                }
                let mut s = Sprite {
                    u,
                    v,
                    big_h: hp,
                    dz2,
                    amp: [0.0; 2],
                    point: false,
                };
                let analytic = match quantity {
                    Quantity::DensitySlice => m * norm / big_h.powi(3),
                    _ => m / (big_h * big_h),
                };
                let amp = if hp >= NORMALISE_BELOW {
                    analytic
                } else {
                    let (ilo, ihi) = range(u, rp);
                    let (jlo, jhi) = range(v, rp);
                    let mut sum = 0.0;
                    for j in jlo..=jhi {
                        let dy = j as f64 + 0.5 - v;
                        for i in ilo..=ihi {
                            let ddx = i as f64 + 0.5 - u;
                            let d2 = ddx * ddx + dy * dy;
                            if d2 < rp * rp {
                                sum += profile(d2, &s);
                            }
                        }
                    }
                    if sum > 0.0 {
                        target / (sum * dx2)
                    } else {
                        s.point = true;
                        target / dx2
                    }
                };
                s.amp = channel(amp);
                if s.point && !(u >= 0.0 && u < nx as f64 && v >= 0.0 && v < ny as f64) {
                    continue;
                }
                out.push(s);
            }
        }
        out
    };
    let sprites: Vec<Sprite> = (0..gas.pos.len())
        .into_par_iter()
        .flat_map_iter(make_sprites)
        .collect();
    // Which sprites touch each band, in sprite order.
    let bands = ny.div_ceil(BAND);
    let mut lists: Vec<Vec<u32>> = vec![Vec::new(); bands];
    for (k, s) in sprites.iter().enumerate() {
        let (jlo, jhi) = if s.point {
            (s.v.floor() as i64, s.v.floor() as i64)
        } else {
            let rp = (s.big_h * s.big_h - s.dz2).max(0.0).sqrt();
            range(s.v, rp)
        };
        let (jlo, jhi) = (jlo.max(0), jhi.min(ny as i64 - 1));
        if jlo > jhi {
            continue;
        }
        for band in (jlo as usize / BAND)..=(jhi as usize / BAND) {
            lists[band].push(k as u32);
        }
    }
    let channels = if quantity == Quantity::Temperature {
        2
    } else {
        1
    };
    let mut acc = vec![[0.0f64; 2]; nx * ny];
    acc.par_chunks_mut(BAND * nx)
        .zip(lists.par_iter())
        .enumerate()
        .for_each(|(band, (rows, list))| {
            let j0 = (band * BAND) as i64;
            let j1 = j0 + (rows.len() / nx) as i64 - 1;
            for &k in list {
                let s = &sprites[k as usize];
                if s.point {
                    let (i, j) = (s.u.floor() as i64, s.v.floor() as i64);
                    if (0..nx as i64).contains(&i) && (j0..=j1).contains(&j) {
                        let p = &mut rows[(j - j0) as usize * nx + i as usize];
                        for c in 0..channels {
                            p[c] += s.amp[c];
                        }
                    }
                    continue;
                }
                let rp = (s.big_h * s.big_h - s.dz2).max(0.0).sqrt();
                let (ilo, ihi) = range(s.u, rp);
                let (jlo, jhi) = range(s.v, rp);
                for j in jlo.max(j0)..=jhi.min(j1) {
                    let dy = j as f64 + 0.5 - s.v;
                    let row = &mut rows[(j - j0) as usize * nx..][..nx];
                    for i in ilo.max(0)..=ihi.min(nx as i64 - 1) {
                        let ddx = i as f64 + 0.5 - s.u;
                        let d2 = ddx * ddx + dy * dy;
                        if d2 < rp * rp {
                            let w = profile(d2, s);
                            for c in 0..channels {
                                row[i as usize][c] += s.amp[c] * w;
                            }
                        }
                    }
                }
            }
        });
    let values = acc
        .iter()
        .map(|a| match quantity {
            Quantity::Temperature if a[0] > 0.0 => a[1] / a[0],
            Quantity::Temperature => 0.0,
            _ => a[0],
        })
        .collect();
    Map {
        nx,
        ny,
        pixel: dx,
        values,
    }
}

/// Whether the snapshot's units are physical (not the 1 g, 1 cm, 1 s stand-in).
pub fn physical_units(units: &UnitSystem) -> bool {
    *units != CODE_UNITS
}

/// `T / u`: `T = (gamma - 1) mu m_H u / k_B` with `u` converted to erg/g. `None` for code
/// units, where a temperature has no meaning and `u` is shown instead.
pub fn temperature_factor(frame: &Frame, mu: f64) -> Option<f64> {
    physical_units(&frame.units).then(|| {
        let u_cgs = (frame.units.length_cgs / frame.units.time_cgs).powi(2);
        (frame.gamma - 1.0) * mu * M_HYDROGEN_CGS * u_cgs / K_BOLTZMANN_CGS
    })
}

/// Name of the length unit for axis labels: a named astronomical or SI unit where the
/// snapshot's length unit is one, "code length" for the stand-in code units.
pub fn length_unit_name(units: &UnitSystem) -> String {
    if !physical_units(units) {
        return "code length".into();
    }
    let named = [
        ("Mpc", 3.085_677_581_491_367e24),
        ("kpc", 3.085_677_581_491_367e21),
        ("pc", 3.085_677_581_491_367e18),
        ("AU", 1.495978707e13),
        ("km", 1e5),
        ("m", 1e2),
        ("cm", 1.0),
    ];
    let exact = named
        .iter()
        .find(|(_, v)| (units.length_cgs / v - 1.0).abs() < 1e-3)
        .map(|(n, _)| n.to_string());
    // Else a round multiple of one ("0.1 pc", as [units] length = "0.1 pc" gives).
    let multiple = || {
        named.iter().find_map(|(n, v)| {
            let r = units.length_cgs / v;
            let round: f64 = format!("{r:.2e}").parse().ok()?;
            ((1e-3..1e4).contains(&r) && (r / round - 1.0).abs() < 1e-9)
                .then(|| format!("{} {n}", raster::format_number(round)))
        })
    };
    exact
        .or_else(multiple)
        .unwrap_or_else(|| format!("{} cm", raster::format_number(units.length_cgs)))
}

/// Everything `jeans render` needs besides the snapshot.
#[derive(Clone, Debug)]
pub struct RenderOptions {
    pub quantity: Quantity,
    pub axis: usize,
    pub centre: Option<[f64; 3]>,
    pub width: Option<f64>,
    pub resolution: usize,
    /// Mean molecular weight for the temperature.
    pub mu: f64,
    /// Colour range (in the quantity's units, not its log); default from the data.
    pub range: Option<(f64, f64)>,
    /// Fraction of the gas mass the automatic window is built around ([`View::default_for`]).
    pub mass_fraction: f64,
}

/// The map in the quantity's units, its label and the title of the figure.
pub struct Picture {
    pub map: Map,
    pub view: View,
    /// Sinks to mark, at their image nearest the window's centre in a periodic box.
    pub sinks: Vec<SinkMark>,
    pub label: String,
    pub title: String,
    pub length_unit: String,
}

pub fn picture(frame: &Frame, opts: &RenderOptions) -> Picture {
    let view = View::default_for(
        frame,
        opts.axis,
        opts.centre,
        opts.width,
        opts.resolution,
        opts.mass_fraction,
    );
    picture_in(frame, opts, view)
}

/// The time of a snapshot for titles: in yr, kyr, Myr or Gyr when its units are physical,
/// in code units otherwise.
pub fn time_label(frame: &Frame) -> String {
    let u = &frame.units;
    if physical_units(u) {
        let units =
            jeans::units::Units::from_mass_length_time(u.mass_cgs, u.length_cgs, u.time_cgs);
        let (name, cgs) = units.time_display_auto();
        format!(
            "t = {} {name}",
            raster::format_number(frame.time * u.time_cgs / cgs)
        )
    } else {
        format!("t = {}", raster::format_number(frame.time))
    }
}

/// [`picture`] in a given window (an animation keeps one for all its frames).
pub fn picture_in(frame: &Frame, opts: &RenderOptions, view: View) -> Picture {
    let kernel = ProjectedKernel::new(frame.kernel);
    let mut map = render_map(&frame.gas, &kernel, &view, opts.quantity, frame.periodic);
    let phys = physical_units(&frame.units);
    let u = &frame.units;
    // The map's values are multiplied by `factor` (code to physical units) where there is one.
    let (name, symbol, unit, factor) = match opts.quantity {
        Quantity::ColumnDensity => (
            "column density",
            "Σ",
            if phys { "g cm^-2" } else { "code units" },
            Some(u.mass_cgs / u.length_cgs.powi(2)),
        ),
        Quantity::DensitySlice => (
            "density slice",
            "ρ",
            if phys { "g cm^-3" } else { "code units" },
            Some(u.mass_cgs / u.length_cgs.powi(3)),
        ),
        Quantity::Temperature => match temperature_factor(frame, opts.mu) {
            Some(f) => ("mass-weighted temperature", "T", "K", Some(f)),
            None => ("mass-weighted internal energy", "u", "code units", None),
        },
    };
    if let Some(f) = factor {
        map.values.iter_mut().for_each(|v| *v *= f);
    }
    let axis = ["x", "y", "z"][opts.axis];
    let slice = match opts.quantity {
        Quantity::DensitySlice => format!(
            ", {axis} = {}",
            raster::format_number(view.centre[opts.axis])
        ),
        _ => format!(", along {axis}"),
    };
    let run = if frame.run_name.is_empty() {
        String::new()
    } else {
        format!("{}: ", frame.run_name)
    };
    Picture {
        title: format!(
            "{run}{name} {symbol}, {}{slice}{}",
            time_label(frame),
            match frame.sinks.len() {
                0 => String::new(),
                1 => ", 1 sink".to_owned(),
                n => format!(", {n} sinks"),
            }
        ),
        label: format!("log10 {symbol} [{unit}]"),
        map,
        sinks: frame
            .sinks
            .iter()
            .map(|s| SinkMark {
                pos: match frame.periodic {
                    Some(l) => [0, 1, 2]
                        .map(|k| s.pos[k] - l[k] * ((s.pos[k] - view.centre[k]) / l[k]).round()),
                    None => s.pos,
                },
                r_acc: s.r_acc,
            })
            .collect(),
        view,
        length_unit: length_unit_name(&frame.units),
    }
}

/// Colour of the sink markers: red, which viridis (purple to yellow) never shows.
pub const SINK_COLOUR: Rgb = [255, 32, 32];
/// Half-length in pixels of the cross drawn at each sink.
pub const SINK_ARM: i64 = 5;

/// Pixel (column, row) of the map that holds the point `x`, if inside the window.
pub fn map_pixel(view: &View, x: [f64; 3]) -> Option<(i64, i64)> {
    let (ix, iy) = view.image_axes();
    let u = (x[ix] - (view.centre[ix] - 0.5 * view.width)) / view.pixel();
    let v = ((view.centre[iy] + 0.5 * view.height) - x[iy]) / view.pixel();
    let (i, j) = (u.floor(), v.floor());
    (i >= 0.0 && j >= 0.0 && i < view.nx as f64 && j < view.ny as f64)
        .then_some((i as i64, j as i64))
}

/// A cross at each sink inside the window, and a circle of radius `r_acc` where that is
/// wider than the cross; clipped to the map (`ox`, `oy`: its top-left corner on `c`).
fn mark_sinks(c: &mut Canvas, p: &Picture, ox: i64, oy: i64) {
    let (nx, ny) = (p.map.nx as i64, p.map.ny as i64);
    let mut dot = |i: i64, j: i64| {
        if (0..nx).contains(&i) && (0..ny).contains(&j) {
            c.set(ox + i, oy + j, SINK_COLOUR);
        }
    };
    for s in &p.sinks {
        let Some((i, j)) = map_pixel(&p.view, s.pos) else {
            continue;
        };
        for d in -SINK_ARM..=SINK_ARM {
            dot(i + d, j);
            dot(i, j + d);
        }
        let r = s.r_acc / p.view.pixel();
        if r > SINK_ARM as f64 && r < 1e5 {
            // Enough steps that neighbouring dots touch.
            let steps = (8.0 * r).ceil() as usize;
            for k in 0..steps {
                let a = std::f64::consts::TAU * k as f64 / steps as f64;
                dot(
                    i + (r * a.cos()).round() as i64,
                    j - (r * a.sin()).round() as i64,
                );
            }
        }
    }
}

// Figure layout, in pixels.
const LEFT: usize = 90;
const RIGHT: usize = 40;
const TOP: usize = 36;
const BELOW_IMAGE: usize = 44;
const BAR: usize = 16;
const BELOW_BAR: usize = 44;
const MIN_WIDTH: usize = 480;

/// Size of the figure holding an `nx x ny` map (image, axes, colour bar, title).
pub fn figure_size(nx: usize, ny: usize) -> (usize, usize) {
    (
        (LEFT + nx + RIGHT).max(MIN_WIDTH),
        TOP + ny + BELOW_IMAGE + BAR + BELOW_BAR,
    )
}

/// The colour range in log10: the data's positive maximum and 4 decades below it (or the
/// smallest positive value if that is higher); a constant map gets +-0.5 decades.
pub fn log_range(values: &[f64], range: Option<(f64, f64)>) -> Option<(f64, f64)> {
    if let Some((a, b)) = range {
        return (a > 0.0 && b > a).then(|| (a.log10(), b.log10()));
    }
    let pos = values.iter().filter(|v| **v > 0.0 && v.is_finite());
    let (lo, hi) = pos.fold((f64::INFINITY, 0.0f64), |(lo, hi), &v| {
        (lo.min(v), hi.max(v))
    });
    if !(hi > 0.0) {
        return None;
    }
    let (lo, hi) = (lo.log10().max(hi.log10() - 4.0), hi.log10());
    if hi - lo < 1e-6 {
        Some((lo - 0.5, hi + 0.5))
    } else {
        Some((lo, hi))
    }
}

/// Size of the labels and numbers, and the largest size of the title, in pixels per em.
const TEXT: f32 = 12.0;
const TITLE: f32 = 14.0;

/// `s` at `TEXT` size with its line box's vertical middle at `y`; `anchor` 0 puts its left
/// end at `x`, 0.5 its middle, 1 its right end.
fn label(c: &mut Canvas, x: i64, y: i64, s: &str, anchor: f32) {
    let w = font::width(s, TEXT);
    let h = font::line_height(TEXT);
    font::text(
        c,
        x - (anchor * w).round() as i64,
        y - (h / 2.0).round() as i64,
        s,
        TEXT,
        BLACK,
    );
}

/// Draws the figure: the log-scaled map in viridis with the sinks marked, axes in
/// `length_unit` with ticks and numbers, a colour bar with numbered ticks, and the title
/// (anti-aliased text; a long title is shrunk, then wrapped, and the figure grows downwards
/// rather than cut it). Empty pixels and values below the range take the lowest colour.
pub fn figure(p: &Picture, range: Option<(f64, f64)>) -> Canvas {
    let (nx, ny) = (p.map.nx, p.map.ny);
    let (w, h0) = figure_size(nx, ny);
    let (tsize, lines) = font::fit(&p.title, TITLE, (w - 16) as f32);
    let lh = font::line_height(tsize);
    let title_h = (6.0 + lines.len() as f32 * lh + 4.0).ceil() as usize;
    let top = TOP.max(title_h);
    let mut c = Canvas::new(w, h0 + top - TOP, WHITE);
    let (lo, hi) = log_range(&p.map.values, range).unwrap_or((-1.0, 0.0));
    let colour = |v: f64| -> Rgb {
        if v > 0.0 {
            raster::viridis((v.log10() - lo) / (hi - lo))
        } else {
            raster::viridis(0.0)
        }
    };
    let (ox, oy) = (LEFT as i64, top as i64);
    for j in 0..ny {
        for i in 0..nx {
            c.set(ox + i as i64, oy + j as i64, colour(p.map.at(i, j)));
        }
    }
    mark_sinks(&mut c, p, ox, oy);
    c.rect(ox - 1, oy - 1, nx as i64 + 2, ny as i64 + 2, BLACK);
    // The title, centred in the room above the map.
    let first = ((top as f32 - 2.0 - lines.len() as f32 * lh) / 2.0).max(2.0);
    for (k, line) in lines.iter().enumerate() {
        font::text(
            &mut c,
            8,
            (first + k as f32 * lh) as i64,
            line,
            tsize,
            BLACK,
        );
    }
    // Axes: horizontal along the bottom, vertical on the left, in code coordinates.
    let v = &p.view;
    let (ix, iy) = v.image_axes();
    let names = ["x", "y", "z"];
    let (xlo, ylo) = (v.centre[ix] - 0.5 * v.width, v.centre[iy] - 0.5 * v.height);
    let xt = raster::nice_ticks(xlo, xlo + v.width, (nx / 80).max(2));
    for t in &xt {
        let px = ox + ((t - xlo) / v.width * nx as f64) as i64;
        c.fill_rect(px, oy + ny as i64, 1, 5, BLACK);
        label(
            &mut c,
            px,
            oy + ny as i64 + 14,
            &raster::format_tick(*t, &xt),
            0.5,
        );
    }
    let xl = format!("{} [{}]", names[ix], p.length_unit);
    label(&mut c, ox + (nx / 2) as i64, oy + ny as i64 + 31, &xl, 0.5);
    let yt = raster::nice_ticks(ylo, ylo + v.height, (ny / 80).max(2));
    for t in &yt {
        let py = oy + ny as i64 - ((t - ylo) / v.height * ny as f64) as i64;
        c.fill_rect(ox - 6, py, 5, 1, BLACK);
        label(&mut c, ox - 9, py, &raster::format_tick(*t, &yt), 1.0);
    }
    let yl = format!("{} [{}]", names[iy], p.length_unit);
    let yw = font::width(&yl, TEXT) as i64;
    font::text_up(&mut c, 6, oy + (ny as i64 - yw) / 2, &yl, TEXT, BLACK);
    // Colour bar under the image, as wide as the image (at least 200 pixels).
    let bw = nx.max(200) as i64;
    let by = oy + ny as i64 + BELOW_IMAGE as i64;
    for i in 0..bw {
        let t = (i as f64 + 0.5) / bw as f64;
        c.fill_rect(ox + i, by, 1, BAR as i64, raster::viridis(t));
    }
    c.rect(ox - 1, by - 1, bw + 2, BAR as i64 + 2, BLACK);
    let bt = raster::nice_ticks(lo, hi, (bw as usize / 70).max(2));
    for t in &bt {
        let px = ox + ((t - lo) / (hi - lo) * bw as f64) as i64;
        c.fill_rect(px, by + BAR as i64, 1, 5, BLACK);
        label(
            &mut c,
            px,
            by + BAR as i64 + 13,
            &raster::format_tick(*t, &bt),
            0.5,
        );
    }
    label(&mut c, ox, by + BAR as i64 + 31, &p.label, 0.0);
    c
}

/// Reads `snapshot`, renders it and writes the PNG to `output`.
pub fn render_file(snapshot: &Path, output: &Path, opts: &RenderOptions) -> Result<(), String> {
    let frame = load_frame(snapshot)?;
    let pic = picture(&frame, opts);
    figure(&pic, opts.range).write_png(output)
}

/// The colour range (linear) shared by the frames of an animation: the largest value of
/// any frame and [`log_range`]'s 4 decades below it.
pub fn common_range(maps: &[&Map]) -> Option<(f64, f64)> {
    let per: Vec<(f64, f64)> = maps
        .iter()
        .filter_map(|m| log_range(&m.values, None))
        .collect();
    let hi = per.iter().map(|r| r.1).fold(f64::NEG_INFINITY, f64::max);
    let lo = per.iter().map(|r| r.0).fold(f64::INFINITY, f64::min);
    (hi.is_finite() && lo.is_finite()).then(|| (10f64.powf(lo.max(hi - 4.0)), 10f64.powf(hi)))
}

/// An animation of `snapshots` (in the order given) written to `output` as an APNG, one
/// frame per snapshot shown for `1 / fps` s, looping. Every frame has the same window (the
/// automatic one of the last snapshot, where the structure has formed, unless `opts` gives
/// one) and the same colour range ([`common_range`], unless `opts` gives one), so that
/// nothing but the gas moves. The maps are kept in memory between the two passes (8 bytes
/// a pixel a frame). `progress(k)` is called after each of the `2 n` steps.
pub fn render_animation(
    snapshots: &[std::path::PathBuf],
    output: &Path,
    opts: &RenderOptions,
    fps: f64,
    progress: &dyn Fn(u64),
) -> Result<usize, String> {
    let Some(last) = snapshots.last() else {
        return Err("no snapshots to animate".into());
    };
    if !(fps.is_finite() && fps > 0.0) {
        return Err(format!("frame rate {fps}: must be finite and > 0"));
    }
    let last = load_frame(last)?;
    let view = View::default_for(
        &last,
        opts.axis,
        opts.centre,
        opts.width,
        opts.resolution,
        opts.mass_fraction,
    );
    let mut pics = Vec::with_capacity(snapshots.len());
    for (k, path) in snapshots.iter().enumerate() {
        let frame = if k + 1 == snapshots.len() {
            last.clone()
        } else {
            load_frame(path)?
        };
        pics.push(picture_in(&frame, opts, view));
        progress(k as u64 + 1);
    }
    let range = opts
        .range
        .or_else(|| common_range(&pics.iter().map(|p| &p.map).collect::<Vec<_>>()));
    let canvases: Vec<Canvas> = pics
        .iter()
        .enumerate()
        .map(|(k, p)| {
            progress((snapshots.len() + k) as u64 + 1);
            figure(p, range)
        })
        .collect();
    // A title that wrapped in one frame only makes that frame taller: pad all to the largest.
    let (w, h) = canvases
        .iter()
        .fold((0, 0), |(w, h), c| (w.max(c.width), h.max(c.height)));
    let err = |e: png::EncodingError| format!("{}: cannot encode APNG: {e}", output.display());
    let mut bytes = Vec::new();
    {
        let mut enc = png::Encoder::new(&mut bytes, w as u32, h as u32);
        enc.set_color(png::ColorType::Rgb);
        enc.set_depth(png::BitDepth::Eight);
        enc.set_animated(canvases.len() as u32, 0).map_err(err)?;
        // Delay as a fraction of a second, in milliseconds.
        let ms = (1000.0 / fps).round().clamp(1.0, 65535.0) as u16;
        enc.set_frame_delay(ms, 1000).map_err(err)?;
        let mut wr = enc.write_header().map_err(err)?;
        for c in &canvases {
            let mut full = Canvas::new(w, h, WHITE);
            full.blit(c, 0, 0);
            let data: Vec<u8> = full.pixels.iter().flatten().copied().collect();
            wr.write_image_data(&data).map_err(err)?;
        }
        wr.finish().map_err(err)?;
    }
    std::fs::write(output, bytes).map_err(|e| format!("cannot write {}: {e}", output.display()))?;
    Ok(canvases.len())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn one_particle(h: f64, x: [f64; 3]) -> Gas {
        Gas {
            pos: vec![x],
            mass: vec![2.5],
            h: vec![h],
            u: vec![1.0],
        }
    }

    fn square_view(n: usize, width: f64, centre: [f64; 3]) -> View {
        View {
            axis: 2,
            centre,
            width,
            height: width,
            nx: n,
            ny: n,
        }
    }

    /// The projected kernel by a different rule from the table's: the composite Simpson rule
    /// on 20000 intervals of z in [-H, H] over W(sqrt(R^2 + z^2), h) itself.
    pub(super) fn projected_by_simpson(kind: KernelKind, r: f64, h: f64) -> f64 {
        let big_h = SUPPORT * h;
        let n = 20000;
        let dz = 2.0 * big_h / n as f64;
        let mut s = 0.0;
        for k in 0..=n {
            let z = -big_h + k as f64 * dz;
            let wgt = if k == 0 || k == n {
                1.0
            } else if k % 2 == 1 {
                4.0
            } else {
                2.0
            };
            s += wgt * kind.w((r * r + z * z).sqrt(), h);
        }
        s * dz / 3.0
    }

    /// One particle of mass m: the pixel values at several radii equal m F(R/H)/H^2 with F
    /// from an independent Simpson quadrature of W along the line of sight. Error budget,
    /// relative to the central value: the table's interpolation (measured 2e-7 of F(0)), the
    /// area normalisation of the footprint (H = 20 pixels; measured 1e-7) and Simpson's own
    /// (1e-12): 1e-6 holds all with room, and a wrong constant or a wrong support is off by
    /// per cents or more.
    #[test]
    fn single_particle_matches_projected_kernel() {
        for kind in KernelKind::ALL {
            let h = 0.1;
            let n = 101;
            // Centre the particle on the central pixel's centre: radii are exact multiples.
            let view = square_view(n, 1.0, [0.5, 0.5, 0.0]);
            let gas = one_particle(h, [0.5, 0.5, 0.3]);
            let map = render_map(
                &gas,
                &ProjectedKernel::new(kind),
                &view,
                Quantity::ColumnDensity,
                None,
            );
            let dx = view.pixel();
            let c = n / 2;
            for k in [0usize, 3, 7, 12, 16, 19] {
                let r = k as f64 * dx;
                let want = 2.5 * projected_by_simpson(kind, r, h);
                let got = map.at(c + k, c);
                assert!(
                    (got - want).abs() <= 1e-6 * map.at(c, c),
                    "{kind:?} R = {k} px: image {got}, analytic {want}"
                );
                // Isotropy: the same radius along the other axis.
                assert!((map.at(c, c - k) - got).abs() <= 1e-12 * got.max(1e-300));
            }
            // Nothing outside the support (H = 0.2 = 20.2 pixels).
            assert!(map.at(c + 19, c) > 0.0);
            assert_eq!(map.at(c + 21, c), 0.0);
        }
    }

    /// The table itself against the Simpson rule at off-node Q for every kernel (1e-6 of F(0):
    /// the interpolation bound in TABLE_POINTS' comment).
    #[test]
    fn projected_table_is_accurate() {
        for kind in KernelKind::ALL {
            let pk = ProjectedKernel::new(kind);
            let f0 = pk.projected(0.0);
            for i in 0..50 {
                let q = (i as f64 + 0.37) / 50.0;
                let h = 1.0;
                let want = projected_by_simpson(kind, q * SUPPORT * h, h) * (SUPPORT * h).powi(2);
                assert!(
                    (pk.projected(q) - want).abs() < 1e-6 * f0,
                    "{kind:?} Q = {q}: table {}, Simpson {want}",
                    pk.projected(q)
                );
            }
            // The projected kernel holds unit mass: 2 pi int F(Q) Q dQ = 1.
            let mass = gauss_legendre(
                |q| 2.0 * std::f64::consts::PI * q * pk.projected(q),
                0.0,
                1.0,
            );
            assert!((mass - 1.0).abs() < 1e-5, "{kind:?}: projected mass {mass}");
            // G(0) = int over the plane through the centre of H W = F-like check:
            // int G(Z) dZ over [-1, 1] is the whole kernel mass, 1.
            let total = 2.0 * gauss_legendre(|z| pk.planar(z), 0.0, 1.0);
            assert!((total - 1.0).abs() < 1e-5, "{kind:?}: planar total {total}");
        }
    }

    /// Sum of Sigma times the pixel area equals the mass of the particles whose kernels lie
    /// inside the image, for kernels from a fiftieth of a pixel to 8 pixels of support; the
    /// footprint normalisation makes it exact up to round-off (bound 1e-10, far inside the
    /// issue's 1e-3; point sampling alone would drop most sub-pixel particles).
    /// Particles outside the image add nothing. The mass-weighted u map times Sigma gives
    /// back sum m u the same way.
    #[test]
    fn image_conserves_mass() {
        let mut rng = jeans::ics::random::SplitMix64::new(7);
        let n = 3000;
        let mut pos: Vec<[f64; 3]> = (0..n)
            .map(|_| {
                [
                    0.1 + 0.8 * rng.next_f64(),
                    0.1 + 0.8 * rng.next_f64(),
                    rng.next_f64(),
                ]
            })
            .collect();
        // h from 1e-4 (a fiftieth of a pixel) to 0.04 (8 pixels of support radius).
        let mut h: Vec<f64> = (0..n)
            .map(|i| 1e-4 * 400f64.powf(i as f64 / n as f64))
            .collect();
        for _ in 0..500 {
            pos.push([1.1 + rng.next_f64(), rng.next_f64(), rng.next_f64()]);
            h.push(0.04);
        }
        let all = pos.len();
        let mass: Vec<f64> = (0..all).map(|_| 0.5 + rng.next_f64()).collect();
        let u: Vec<f64> = (0..all).map(|_| 1.0 + 9.0 * rng.next_f64()).collect();
        let gas = Gas {
            pos,
            mass: mass.clone(),
            h,
            u: u.clone(),
        };
        let view = square_view(100, 1.0, [0.5, 0.5, 0.5]);
        let kernel = ProjectedKernel::new(KernelKind::CubicSpline);
        let sigma = render_map(&gas, &kernel, &view, Quantity::ColumnDensity, None);
        let area = sigma.pixel * sigma.pixel;
        let total: f64 = sigma.values.iter().sum::<f64>() * area;
        let want: f64 = mass[..n].iter().sum();
        assert!(
            (total / want - 1.0).abs() < 1e-10,
            "image mass {total}, particles {want}"
        );
        let t = render_map(&gas, &kernel, &view, Quantity::Temperature, None);
        let mu: f64 = t
            .values
            .iter()
            .zip(&sigma.values)
            .map(|(t, s)| t * s)
            .sum::<f64>()
            * area;
        let want_mu: f64 = (0..n).map(|i| mass[i] * u[i]).sum();
        assert!(
            (mu / want_mu - 1.0).abs() < 1e-10,
            "image m u {mu}, particles {want_mu}"
        );
        assert!(t
            .values
            .iter()
            .all(|v| *v == 0.0 || (1.0..=10.0).contains(v)));
    }

    /// A kernel wider than NORMALISE_BELOW pixels is drawn from the analytic amplitude: its
    /// image mass is then the midpoint rule's sum over ~2e4 pixels of a smooth profile,
    /// within 1e-5 (measured 1e-7, the table's interpolation).
    #[test]
    fn wide_kernel_keeps_its_mass() {
        for kind in KernelKind::ALL {
            let gas = one_particle(0.4, [0.013, -0.021, 0.0]);
            let view = square_view(200, 2.0, [0.0; 3]);
            let map = render_map(
                &gas,
                &ProjectedKernel::new(kind),
                &view,
                Quantity::ColumnDensity,
                None,
            );
            let total: f64 = map.values.iter().sum::<f64>() * map.pixel * map.pixel;
            assert!(
                (total / 2.5 - 1.0).abs() < 1e-5,
                "{kind:?}: image mass {total}"
            );
        }
    }

    /// Same map with 1 and 2 threads, bit for bit (rows are summed band by band in
    /// particle order whatever the thread count).
    #[test]
    fn map_is_thread_count_independent() {
        let (pos, mass) = jeans::ics::sphere::uniform_sphere(2000, 1.0, 1.0, 3);
        let n = pos.len();
        let gas = Gas {
            pos,
            mass,
            h: (0..n).map(|i| 0.05 + 0.1 * (i % 7) as f64 / 7.0).collect(),
            u: (0..n).map(|i| 1.0 + (i % 5) as f64).collect(),
        };
        let view = square_view(77, 2.5, [0.0; 3]);
        let kernel = ProjectedKernel::new(KernelKind::WendlandC2);
        let run = |threads: usize, q: Quantity| {
            rayon::ThreadPoolBuilder::new()
                .num_threads(threads)
                .build()
                .unwrap()
                .install(|| render_map(&gas, &kernel, &view, q, None))
        };
        for q in [
            Quantity::ColumnDensity,
            Quantity::DensitySlice,
            Quantity::Temperature,
        ] {
            let a = run(1, q);
            let b = run(2, q);
            assert!(a.values.iter().any(|v| *v > 0.0));
            assert!(
                a.values
                    .iter()
                    .zip(&b.values)
                    .all(|(x, y)| x.to_bits() == y.to_bits()),
                "{q:?}"
            );
        }
    }

    /// A uniform sphere (radius R = 1, rho0 = 1) cut from a cubic lattice of 64^3 cells:
    /// the column density is 2 rho0 sqrt(R^2 - r^2). Within r < R - 2H (the smoothed edge
    /// excluded) the error comes from the lattice: a column's chord holds a whole number of
    /// particles (+-1 in 64), averaged over the ~20 columns under a kernel and over a ring
    /// of pixels. Measured: 0.12% at the centre pixel, 0.7% at worst over the rings; bounds
    /// 0.5% and 1.5%. A wrong kernel scale (h for H) or a lost factor 2 is off by 100%+.
    #[test]
    fn uniform_sphere_column_density() {
        let n = 64;
        let r = 1.0;
        let dx = 2.0 * r / n as f64;
        let pos: Vec<[f64; 3]> = jeans::ics::lattice::cubic_lattice([n; 3], [-r; 3], [dx; 3])
            .into_iter()
            .filter(|x| x[0] * x[0] + x[1] * x[1] + x[2] * x[2] < r * r)
            .collect();
        let np = pos.len();
        let kind = KernelKind::WendlandC2;
        let h = kind.default_eta() * dx;
        let gas = Gas {
            pos,
            mass: vec![dx * dx * dx; np],
            h: vec![h; np],
            u: vec![0.0; np],
        };
        let view = square_view(121, 2.42, [0.0; 3]);
        let map = render_map(
            &gas,
            &ProjectedKernel::new(kind),
            &view,
            Quantity::ColumnDensity,
            None,
        );
        let c = 60;
        let centre = map.at(c, c);
        assert!(
            (centre / (2.0 * r) - 1.0).abs() < 0.005,
            "centre: {centre}, expected {}",
            2.0 * r
        );
        let px = view.pixel();
        // Ring averages over pixels of 0.05-wide radius bins (the lattice's errors have its
        // 4-fold symmetry; a ring samples many different columns).
        let bins = 20;
        let mut sum = vec![(0.0, 0.0, 0usize); bins];
        for j in 0..121 {
            for i in 0..121 {
                let (x, y) = ((i as f64 - 60.0) * px, (60.0 - j as f64) * px);
                let rr = (x * x + y * y).sqrt();
                let b = (rr / r * bins as f64) as usize;
                if rr < r - 2.0 * SUPPORT * h {
                    sum[b].0 += map.at(i, j);
                    sum[b].1 += 2.0 * (r * r - rr * rr).sqrt();
                    sum[b].2 += 1;
                }
            }
        }
        for (b, (got, want, count)) in sum.iter().enumerate() {
            if *count == 0 {
                continue;
            }
            let e = (got / want - 1.0).abs();
            assert!(
                e < 0.015,
                "ring {b} of {bins}: mean {}, expected {}",
                got / *count as f64,
                want / *count as f64
            );
        }
    }

    /// density_slice of a periodic lattice box of density 1 (16^3, h = the kernel's default
    /// eta times the spacing): every pixel within 1% of 1 (measured 0.7% at worst, C2), for planes through and between
    /// lattice planes, for every kernel. Periodic images must be included, or the edge pixels
    /// would lose up to half their neighbours.
    #[test]
    fn lattice_box_density_slice() {
        for kind in KernelKind::ALL {
            let (p, _) = jeans::ics::lattice::uniform_box(16, 1.0, 1.0, 0.0, 1, kind.default_eta());
            let gas = Gas {
                pos: p.pos,
                mass: p.mass,
                h: p.h,
                u: p.u,
            };
            for z0 in [0.5, 0.5 + 0.5 / 16.0, 0.013] {
                let view = square_view(64, 1.0, [0.5, 0.5, z0]);
                let map = render_map(
                    &gas,
                    &ProjectedKernel::new(kind),
                    &view,
                    Quantity::DensitySlice,
                    Some([1.0; 3]),
                );
                for v in &map.values {
                    assert!((v - 1.0).abs() < 0.01, "{kind:?} z0 = {z0}: rho = {v}");
                }
            }
        }
    }

    /// A snapshot with one sink renders a cross of the sink colour centred on the sink's
    /// pixel, and a circle of radius r_acc; without the sink those pixels are map colours.
    #[test]
    fn sinks_are_marked_where_they_are() {
        use crate::hdf5_snapshot::write_snapshot;
        use crate::snapshot::{snapshot_with_sinks, SnapshotMeta};
        use jeans::sinks::{Sink, Sinks};
        let (gas, b) = jeans::ics::lattice::uniform_box(6, 1.0, 1.0, 0.0, 1, 1.2);
        let mut sinks = Sinks::default();
        let sink = Sink {
            id: 7,
            pos: [0.3, 0.7, 0.5],
            vel: [0.0; 3],
            mass: 1.0,
            r_acc: 0.1,
            spin: [0.0; 3],
            accreted_mass: 0.0,
            formation_time: 0.0,
            acc: [0.0; 3],
            pot: 0.0,
        };
        sinks.push(sink);
        let meta = SnapshotMeta {
            time: 0.0,
            boundary: b,
            kernel: KernelKind::WendlandC2,
            gamma: 5.0 / 3.0,
            run_name: "",
            units: CODE_UNITS,
            parameters: vec![],
        };
        let dir = std::env::temp_dir().join(format!("jeans-render-sink-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let opts = RenderOptions {
            quantity: Quantity::ColumnDensity,
            axis: 2,
            centre: None,
            width: None,
            resolution: 100,
            mu: 2.33,
            range: None,
            mass_fraction: DEFAULT_MASS_FRACTION,
        };
        let draw = |s: &Sinks, name: &str| {
            let path = dir.join(name);
            let snap = snapshot_with_sinks(&gas, &Default::default(), s, &meta);
            write_snapshot(&path, &snap).unwrap();
            let frame = load_frame(&path).unwrap();
            let pic = picture(&frame, &opts);
            (figure(&pic, None), pic.view)
        };
        let (with, view) = draw(&sinks, "with.hdf5");
        let (without, _) = draw(&Sinks::default(), "without.hdf5");
        // The periodic unit box in 100 pixels: x = 0.3 is column 30, y = 0.7 row 30 from
        // the top.
        assert_eq!(map_pixel(&view, sink.pos), Some((30, 30)));
        let at = |c: &Canvas, i: i64, j: i64| {
            c.get((LEFT as i64 + i) as usize, (TOP as i64 + j) as usize)
        };
        let r = 10; // r_acc / pixel
        for (i, j) in [
            (30, 30),
            (30 - SINK_ARM, 30),
            (30 + SINK_ARM, 30),
            (30, 30 - SINK_ARM),
            (30, 30 + SINK_ARM),
            (30 + r, 30),
            (30, 30 - r),
            (30 - r, 30),
        ] {
            assert_eq!(at(&with, i, j), SINK_COLOUR, "({i}, {j})");
            assert_ne!(at(&without, i, j), SINK_COLOUR, "({i}, {j})");
        }
        // Only the marker changed on the map (the title counts the sinks).
        let changed = (0..100)
            .flat_map(|j| (0..100).map(move |i| (i, j)))
            .filter(|&(i, j)| at(&with, i, j) != at(&without, i, j))
            .count();
        let marker = with.pixels.iter().filter(|&&p| p == SINK_COLOUR).count();
        assert_eq!(changed, marker);
        assert!(marker > 4 * SINK_ARM as usize && marker < 200, "{marker}");
        std::fs::remove_dir_all(&dir).ok();
    }

    /// A centrally concentrated cloud (density ~ r^-2 out to r = 1, and a sparse envelope
    /// out to r = 3): the automatic window is centred on the dense part, holds the densest
    /// particles and the chosen mass fraction, and is much smaller than the whole-gas window
    /// that mass fraction 1 gives.
    #[test]
    fn automatic_window_frames_the_dense_gas() {
        let mut rng = jeans::ics::random::SplitMix64::new(3);
        let mut gas = Gas::default();
        let centre = [0.3, -0.2, 0.1];
        for k in 0..4000 {
            // r uniform in [0, 1] gives rho ~ r^-2 (equal mass per shell); the last 400
            // particles form a thin envelope from 2 to 3.
            let r = if k < 3600 {
                rng.next_f64()
            } else {
                2.0 + rng.next_f64()
            };
            let (z, phi) = (
                2.0 * rng.next_f64() - 1.0,
                std::f64::consts::TAU * rng.next_f64(),
            );
            let s = (1.0 - z * z).sqrt();
            let x = [r * s * phi.cos(), r * s * phi.sin(), r * z];
            gas.pos.push([0, 1, 2].map(|i| centre[i] + x[i]));
            gas.mass.push(1.0 / 4000.0);
            // h ~ (m / rho)^(1/3) ~ r^(2/3).
            gas.h.push(0.05 * (r.max(0.02) / 0.1).powf(2.0 / 3.0));
            gas.u.push(1.0);
        }
        let frame = Frame {
            gas,
            sinks: vec![],
            time: 0.0,
            periodic: None,
            kernel: KernelKind::WendlandC2,
            units: CODE_UNITS,
            gamma: 5.0 / 3.0,
            run_name: String::new(),
            eos: None,
        };
        let auto = View::default_for(&frame, 2, None, None, 100, DEFAULT_MASS_FRACTION);
        let all = View::default_for(&frame, 2, None, None, 100, 1.0);
        assert!(
            auto.width < 0.5 * all.width,
            "{} vs {}",
            auto.width,
            all.width
        );
        for k in 0..2 {
            assert!(
                (auto.centre[k] - centre[k]).abs() < 0.05,
                "{:?}",
                auto.centre
            );
        }
        // The 100 densest (smallest h) particles are all inside, and 90% of the mass.
        let mut order: Vec<usize> = (0..4000).collect();
        order.sort_by(|&a, &b| frame.gas.h[a].total_cmp(&frame.gas.h[b]));
        assert!(order[..100]
            .iter()
            .all(|&b| map_pixel(&auto, frame.gas.pos[b]).is_some()));
        let inside = (0..4000)
            .filter(|&b| map_pixel(&auto, frame.gas.pos[b]).is_some())
            .count();
        assert!(inside >= 3600, "{inside}");
        // Given by hand, the window is what was asked for.
        let hand = View::default_for(&frame, 2, Some([0.0; 3]), Some(5.0), 100, 0.9);
        assert_eq!((hand.centre, hand.width), ([0.0; 3], 5.0));
    }

    /// A title far longer than the figure is wrapped above the map and nothing of it is
    /// cut: the figure grows, the title's ink stays inside the margin above the map, and the
    /// map is drawn whole below it.
    #[test]
    fn long_title_is_not_cut_off() {
        let gas = one_particle(0.3, [0.0; 3]);
        let view = square_view(64, 1.0, [0.0; 3]);
        let map = render_map(
            &gas,
            &ProjectedKernel::new(KernelKind::WendlandC2),
            &view,
            Quantity::ColumnDensity,
            None,
        );
        let mut pic = Picture {
            map,
            view,
            sinks: vec![],
            label: "log10 Σ [code units]".into(),
            title: "short".into(),
            length_unit: "code length".into(),
        };
        let short = figure(&pic, None);
        assert_eq!((short.width, short.height), figure_size(64, 64));
        pic.title = "a very long title that names the run, the quantity, the time in kyr,                      the line of sight, the number of sinks and more besides, twice over:                      a very long title that names the run, the quantity and the time"
            .into();
        assert!(font::width(&pic.title, TITLE) > 2.0 * short.width as f32);
        let long = figure(&pic, None);
        assert_eq!(long.width, short.width);
        assert!(long.height > short.height);
        let extra = long.height - short.height;
        // The map (its top-left pixel) moved down by the extra room, unchanged.
        assert_eq!(long.get(LEFT, TOP + extra), short.get(LEFT, TOP));
        // Ink in the title rows reaches neither the right edge nor the map's frame.
        let ink = |x: usize, y: usize| long.get(x, y) != WHITE;
        assert!((0..TOP + extra - 2).all(|y| !ink(long.width - 1, y) && !ink(0, y)));
        assert!(
            (0..long.width).any(|x| ink(x, TOP + extra - 8)) || (0..long.width).any(|x| ink(x, 10))
        );
    }

    /// Molecular gas at 10 K (mu = 2.33) has the isothermal sound speed
    /// c_s = sqrt(k T / (mu m_H)) = 0.1882 km/s; a monatomic (gamma = 5/3) gas with
    /// u = 3/2 c_s^2 in km/s units must read back as 10 K (1e-3: the four digits of c_s).
    /// Code units read as u, untouched.
    #[test]
    fn temperature_in_physical_units() {
        let mut frame = Frame {
            gas: one_particle(0.1, [0.0; 3]),
            sinks: vec![],
            time: 0.0,
            periodic: None,
            kernel: KernelKind::WendlandC2,
            units: UnitSystem {
                mass_cgs: 1.989e33,
                length_cgs: 1e5,
                time_cgs: 1.0,
            },
            gamma: 5.0 / 3.0,
            run_name: String::new(),
            eos: None,
        };
        let u = 1.5 * 0.1882f64.powi(2);
        let t = u * temperature_factor(&frame, 2.33).unwrap();
        assert!((t / 10.0 - 1.0).abs() < 1e-3, "T = {t} K");
        assert_eq!(length_unit_name(&frame.units), "km");
        // [units] length = "0.1 pc"; a length that is no round multiple stays in cm.
        frame.units.length_cgs = 0.1 * jeans::units::cgs::PC;
        assert_eq!(length_unit_name(&frame.units), "0.1 pc");
        frame.units.length_cgs = 3.0857e17;
        assert_eq!(length_unit_name(&frame.units), "3.086e17 cm");
        frame.units = CODE_UNITS;
        assert_eq!(temperature_factor(&frame, 2.33), None);
        assert_eq!(length_unit_name(&frame.units), "code length");
    }
}
