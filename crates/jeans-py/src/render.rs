//! `jeans.render`, `jeans.render_snapshot` and `jeans.read_snapshot`: the pictures of
//! `jeans render` from numpy arrays or from a snapshot file. The projection, the kernel
//! tables, the automatic window and the figure are jeans-io's (crates/jeans-io/src/render.rs),
//! called as `jeans render` calls them; this file only checks the arguments, builds the
//! [`Frame`] and hands the map back as an array.

use std::path::{Path, PathBuf};

use jeans::boundary::Boundary;
use jeans::kernel::KernelKind;
use jeans_io::render::{
    figure, load_frame, picture, Frame, Gas, Quantity, RenderOptions, View, DEFAULT_MASS_FRACTION,
};
use jeans_io::snapshot::CODE_UNITS;
use numpy::ndarray::Array2;
use numpy::{IntoPyArray, PyArray1};
use pyo3::exceptions::{PyFileNotFoundError, PyRuntimeError, PyTypeError, PyValueError};
use pyo3::prelude::*;
use pyo3::types::PyDict;

use crate::{
    boundary_arg, check_masses, float_array, integer, kernel_kind, number, opt, positions,
    threads_arg, values, with_threads,
};

/// Largest number of pixels across, as `jeans render --resolution`.
const MAX_RESOLUTION: usize = 16384;

/// A str argument (a TypeError naming it otherwise), or `default`.
fn text(obj: Option<&Bound<'_, PyAny>>, name: &str, default: &str) -> PyResult<String> {
    match obj.filter(|o| !o.is_none()) {
        None => Ok(default.to_string()),
        Some(v) => v.extract().map_err(|_| {
            PyTypeError::new_err(format!(
                "{name} = {}: expected a str",
                v.repr().map(|r| r.to_string()).unwrap_or_default()
            ))
        }),
    }
}

fn repr(obj: &Bound<'_, PyAny>) -> String {
    obj.repr().map(|r| r.to_string()).unwrap_or_default()
}

/// The window options shared by `render` and `render_snapshot`, checked as `jeans render`
/// checks them (the same ranges, the argument's Python name).
struct Window {
    axis: usize,
    width: Option<f64>,
    resolution: usize,
    center: Option<[f64; 3]>,
    mass_fraction: f64,
    range: Option<(f64, f64)>,
}

fn window(
    axis: Option<&Bound<'_, PyAny>>,
    width: Option<&Bound<'_, PyAny>>,
    resolution: Option<&Bound<'_, PyAny>>,
    center: Option<&Bound<'_, PyAny>>,
    mass_fraction: Option<&Bound<'_, PyAny>>,
    range: Option<&Bound<'_, PyAny>>,
) -> PyResult<Window> {
    let axis_name = text(axis, "axis", "z")?;
    let axis = ["x", "y", "z"]
        .iter()
        .position(|a| *a == axis_name)
        .ok_or_else(|| {
            PyValueError::new_err(format!(
                "axis = \"{axis_name}\": must be \"x\", \"y\" or \"z\" (the line of sight)"
            ))
        })?;
    let width = opt(width, "width", number)?;
    if let Some(w) = width {
        if !(w.is_finite() && w > 0.0) {
            return Err(PyValueError::new_err(format!(
                "width = {w} must be finite and > 0"
            )));
        }
    }
    let resolution = opt(resolution, "resolution", integer)?.unwrap_or(512);
    if !(1..=MAX_RESOLUTION as i64).contains(&resolution) {
        return Err(PyValueError::new_err(format!(
            "resolution = {resolution} must be 1 to {MAX_RESOLUTION} (pixels across)"
        )));
    }
    let center = match center.filter(|c| !c.is_none()) {
        None => None,
        Some(c) => {
            let bad = || {
                PyValueError::new_err(format!(
                    "center = {}: expected three finite numbers (x, y, z)",
                    repr(c)
                ))
            };
            let v: Vec<f64> = c.extract().map_err(|_| bad())?;
            let v: [f64; 3] = v.try_into().map_err(|_| bad())?;
            if !v.iter().all(|x| x.is_finite()) {
                return Err(bad());
            }
            Some(v)
        }
    };
    let mass_fraction =
        opt(mass_fraction, "mass_fraction", number)?.unwrap_or(DEFAULT_MASS_FRACTION);
    if !(mass_fraction > 0.0 && mass_fraction <= 1.0) {
        return Err(PyValueError::new_err(format!(
            "mass_fraction = {mass_fraction} must be in (0, 1]"
        )));
    }
    let range = match range.filter(|r| !r.is_none()) {
        None => None,
        Some(r) => match r.extract::<(f64, f64)>() {
            Ok((a, b)) if a > 0.0 && b > a && b.is_finite() => Some((a, b)),
            _ => {
                return Err(PyValueError::new_err(format!(
                    "range = {}: expected (min, max) with 0 < min < max",
                    repr(r)
                )))
            }
        },
    };
    Ok(Window {
        axis,
        width,
        resolution: resolution as usize,
        center,
        mass_fraction,
        range,
    })
}

/// A path argument (str or os.PathLike).
fn path_arg(obj: &Bound<'_, PyAny>, name: &str) -> PyResult<PathBuf> {
    obj.extract::<PathBuf>().map_err(|_| {
        PyTypeError::new_err(format!(
            "{name} = {}: expected a path (str or os.PathLike)",
            repr(obj)
        ))
    })
}

/// `(left, right, bottom, top)` of the window: matplotlib's `imshow(img, extent=...)`.
fn extent(view: &View) -> (f64, f64, f64, f64) {
    let (ix, iy) = view.image_axes();
    let (cx, cy) = (view.centre[ix], view.centre[iy]);
    (
        cx - 0.5 * view.width,
        cx + 0.5 * view.width,
        cy - 0.5 * view.height,
        cy + 0.5 * view.height,
    )
}

/// The map as an `(ny, nx)` array (row 0 at the top), with the extent if asked for.
fn image_out<'py>(
    py: Python<'py>,
    values: Vec<f64>,
    view: &View,
    return_extent: bool,
) -> PyResult<Bound<'py, PyAny>> {
    let img = Array2::from_shape_vec((view.ny, view.nx), values)
        .expect("ny x nx pixels")
        .into_pyarray(py);
    Ok(if return_extent {
        (img, extent(view)).into_pyobject(py)?.into_any()
    } else {
        img.into_any()
    })
}

/// An SPH picture of particles: the same projection as ``jeans render`` (jeans-io's
/// renderer: every particle a kernel of support ``2h``, pixels as area averages so that the
/// mass is conserved at any resolution, the same automatic window).
///
/// Parameters
/// ----------
/// pos : array_like, shape (N, 3)
/// mass : array_like, shape (N,)
///     Masses, finite and > 0.
/// h : array_like, shape (N,)
///     Smoothing lengths in Jeans's convention (support ``2h``; what :func:`density`
///     returns), finite and > 0.
/// quantity : str, optional
///     ``"column_density"`` (default): ``Sigma = sum_b m_b F(R/2h_b) / (2h_b)^2`` with the
///     kernel's projected profile F; ``"density_slice"``: ``rho = sum_b m_b W`` on the plane
///     through ``center`` normal to ``axis``; ``"mass_weighted"``: the mass-weighted
///     projected average ``sum m A F / sum m F`` of ``field`` (``jeans render --quantity
///     temperature`` with ``field = u``; 0 where there is no gas).
/// field : array_like, shape (N,), optional
///     The per-particle field of ``"mass_weighted"`` (and only of it).
/// axis : str, optional
///     Line of sight, ``"x"``, ``"y"`` or ``"z"`` (default); the image axes are the next
///     two in cyclic order (z: x right, y up; x: y, z; y: z, x).
/// width : float, optional
///     Side of the square window (default: the box if periodic, else 1.25 times the square
///     about the density-weighted centre that holds ``mass_fraction`` of the mass).
/// resolution : int, optional
///     Pixels across, 1 to 16384 (default 512); the vertical count keeps pixels square.
/// center : 3 floats, optional
///     Centre of the window (default: the box's centre if periodic, else the density-weighted
///     centre, or the centre of mass with ``mass_fraction=1``).
/// kernel : str, optional
///     As in :func:`density` (default ``"wendland_c2"``).
/// box : float or 3 floats, optional
///     Periodic box ``[0, L)``: positions are wrapped and kernels drawn with their images.
/// mass_fraction : float, optional
///     In (0, 1], default 0.9: the automatic window (``jeans render --mass-fraction``).
/// range : (float, float), optional
///     Colour range of the PNG (``save``), default the maximum and 4 decades below.
/// save : str or os.PathLike, optional
///     Also write the figure (log-scaled viridis map, axes, colour bar) as ``jeans render``
///     draws it, to this PNG file.
/// title : str, optional
///     Title of the saved figure.
/// return_extent : bool, optional
///     Also return ``(left, right, bottom, top)`` of the window.
/// threads : int, optional
///     Threads (0: all cores); the image is the same bits for any number.
///
/// Returns
/// -------
/// image : ndarray, shape (ny, nx), float64
///     Row 0 at the top (largest vertical coordinate), as in the PNG: ``plt.imshow(image,
///     extent=extent)`` shows it the right way up.
#[pyfunction]
#[pyo3(
    signature = (pos, mass, h, quantity=None, field=None, axis=None, width=None, resolution=None, center=None, kernel=None, r#box=None, mass_fraction=None, range=None, save=None, title=None, return_extent=false, threads=None),
    text_signature = "(pos, mass, h, quantity='column_density', field=None, axis='z', width=None, resolution=512, center=None, kernel='wendland_c2', box=None, mass_fraction=0.9, range=None, save=None, title=None, return_extent=False, threads=0)"
)]
#[allow(clippy::too_many_arguments)]
pub fn render<'py>(
    py: Python<'py>,
    pos: &Bound<'py, PyAny>,
    mass: &Bound<'py, PyAny>,
    h: &Bound<'py, PyAny>,
    quantity: Option<&Bound<'py, PyAny>>,
    field: Option<&Bound<'py, PyAny>>,
    axis: Option<&Bound<'py, PyAny>>,
    width: Option<&Bound<'py, PyAny>>,
    resolution: Option<&Bound<'py, PyAny>>,
    center: Option<&Bound<'py, PyAny>>,
    kernel: Option<&Bound<'py, PyAny>>,
    r#box: Option<&Bound<'py, PyAny>>,
    mass_fraction: Option<&Bound<'py, PyAny>>,
    range: Option<&Bound<'py, PyAny>>,
    save: Option<&Bound<'py, PyAny>>,
    title: Option<&Bound<'py, PyAny>>,
    return_extent: bool,
    threads: Option<&Bound<'py, PyAny>>,
) -> PyResult<Bound<'py, PyAny>> {
    let q_name = text(quantity, "quantity", "column_density")?;
    let quantity = match q_name.as_str() {
        "column_density" => Quantity::ColumnDensity,
        "density_slice" => Quantity::DensitySlice,
        // jeans-io's mass-weighted projected u, here of any field.
        "mass_weighted" => Quantity::Temperature,
        other => {
            return Err(PyValueError::new_err(format!(
                "quantity = \"{other}\": must be one of \"column_density\", \"density_slice\", \"mass_weighted\""
            )))
        }
    };
    let win = window(axis, width, resolution, center, mass_fraction, range)?;
    let kind = kernel_kind(&text(kernel, "kernel", KernelKind::default().name())?)?;
    let boundary = boundary_arg(r#box)?;
    let save = save
        .filter(|s| !s.is_none())
        .map(|s| path_arg(s, "save"))
        .transpose()?;
    let title = title
        .filter(|t| !t.is_none())
        .map(|t| text(Some(t), "title", ""))
        .transpose()?;
    let threads = threads_arg(threads)?;
    let (pos_a, mass_a, h_a) = (
        float_array(py, pos, "pos")?,
        float_array(py, mass, "mass")?,
        float_array(py, h, "h")?,
    );
    let pos = positions(&pos_a, "pos")?;
    let n = pos.len();
    if n == 0 {
        return Err(PyValueError::new_err(
            "pos: no particles to render (shape (0, 3))",
        ));
    }
    let mass = values(&mass_a, "mass", n)?;
    check_masses(&mass, "mass", false)?;
    let h = values(&h_a, "h", n)?;
    if let Some(i) = h.iter().position(|x| !(x.is_finite() && *x > 0.0)) {
        return Err(PyValueError::new_err(format!(
            "h: particle {i} has h = {} (must be finite and positive)",
            h[i]
        )));
    }
    let field = match (quantity, field.filter(|f| !f.is_none())) {
        (Quantity::Temperature, Some(f)) => {
            let f_a = float_array(py, f, "field")?;
            let f = values(&f_a, "field", n)?;
            if let Some(i) = f.iter().position(|x| !x.is_finite()) {
                return Err(PyValueError::new_err(format!(
                    "field: particle {i} has value {} (must be finite)",
                    f[i]
                )));
            }
            f.into_owned()
        }
        (Quantity::Temperature, None) => {
            return Err(PyValueError::new_err(
                "field: quantity \"mass_weighted\" needs a field of shape (N,) to average",
            ))
        }
        (_, Some(_)) => {
            return Err(PyValueError::new_err(format!(
                "field: only quantity \"mass_weighted\" takes a field (quantity is \"{q_name}\")"
            )))
        }
        (_, None) => vec![0.0; n],
    };
    let frame = Frame {
        gas: Gas {
            pos: pos.iter().map(|&x| boundary.wrap(x)).collect(),
            mass: mass.into_owned(),
            h: h.into_owned(),
            u: field,
        },
        sinks: Vec::new(),
        time: 0.0,
        periodic: match boundary {
            Boundary::Periodic(l) => Some(l),
            Boundary::Open => None,
        },
        kernel: kind,
        units: CODE_UNITS,
        gamma: 5.0 / 3.0,
        run_name: String::new(),
        eos: None,
    };
    let opts = RenderOptions {
        quantity,
        axis: win.axis,
        centre: win.center,
        width: win.width,
        resolution: win.resolution,
        mu: 1.0,
        range: win.range,
        mass_fraction: win.mass_fraction,
    };
    let axis_name = ["x", "y", "z"][win.axis];
    let (values, view) = py
        .detach(|| {
            with_threads(threads, || -> Result<_, String> {
                // (Code units: picture_in's unit factor is 1, so the map is render_map's.)
                let mut pic = picture(&frame, &opts);
                if let Some(path) = &save {
                    pic.title = title.clone().unwrap_or_else(|| match quantity {
                        Quantity::ColumnDensity => format!("column density Σ, along {axis_name}"),
                        Quantity::DensitySlice => format!(
                            "density slice ρ, {axis_name} = {}",
                            jeans_io::raster::format_number(pic.view.centre[win.axis])
                        ),
                        Quantity::Temperature => format!("mass-weighted field, along {axis_name}"),
                    });
                    if quantity == Quantity::Temperature {
                        pic.label = "log10 field [code units]".into();
                    }
                    figure(&pic, opts.range).write_png(path)?;
                }
                Ok((pic.map.values, pic.view))
            })
        })
        .and_then(|r| r)
        .map_err(PyRuntimeError::new_err)?;
    image_out(py, values, &view, return_extent)
}

fn file_arg(obj: &Bound<'_, PyAny>) -> PyResult<PathBuf> {
    let path = path_arg(obj, "path")?;
    if !path.exists() {
        return Err(PyFileNotFoundError::new_err(format!(
            "{}: no such file",
            path.display()
        )));
    }
    Ok(path)
}

fn load(path: &Path) -> PyResult<Frame> {
    load_frame(path).map_err(PyValueError::new_err)
}

/// The picture ``jeans render SNAPSHOT`` draws, as an array: the snapshot's gas read and
/// rendered by the same jeans-io functions with the same options and defaults (``center``
/// is ``--centre``), the values in the snapshot's units (g cm^-2, g cm^-3 or K when they
/// are physical, as the figure's colour bar). ``save`` writes the very PNG ``jeans render``
/// writes (the same bytes).
///
/// ``quantity``: ``"column_density"``, ``"density_slice"`` or ``"temperature"``
/// (mass-weighted projected T, with ``mu``; u in code units). Returns the image (ny, nx),
/// row 0 at the top, and the extent with ``return_extent=True``.
#[pyfunction]
#[pyo3(
    signature = (path, quantity=None, axis=None, width=None, resolution=None, center=None, mass_fraction=None, mu=None, range=None, save=None, return_extent=false, threads=None),
    text_signature = "(path, quantity='column_density', axis='z', width=None, resolution=512, center=None, mass_fraction=0.9, mu=2.33, range=None, save=None, return_extent=False, threads=0)"
)]
#[allow(clippy::too_many_arguments)]
pub fn render_snapshot<'py>(
    py: Python<'py>,
    path: &Bound<'py, PyAny>,
    quantity: Option<&Bound<'py, PyAny>>,
    axis: Option<&Bound<'py, PyAny>>,
    width: Option<&Bound<'py, PyAny>>,
    resolution: Option<&Bound<'py, PyAny>>,
    center: Option<&Bound<'py, PyAny>>,
    mass_fraction: Option<&Bound<'py, PyAny>>,
    mu: Option<&Bound<'py, PyAny>>,
    range: Option<&Bound<'py, PyAny>>,
    save: Option<&Bound<'py, PyAny>>,
    return_extent: bool,
    threads: Option<&Bound<'py, PyAny>>,
) -> PyResult<Bound<'py, PyAny>> {
    let q_name = text(quantity, "quantity", "column_density")?;
    let quantity = Quantity::from_name(&q_name).ok_or_else(|| {
        PyValueError::new_err(format!(
            "quantity = \"{q_name}\": must be one of \"column_density\", \"density_slice\", \"temperature\""
        ))
    })?;
    let win = window(axis, width, resolution, center, mass_fraction, range)?;
    let mu = opt(mu, "mu", number)?.unwrap_or(2.33);
    if !(mu.is_finite() && mu > 0.0) {
        return Err(PyValueError::new_err(format!(
            "mu = {mu} must be finite and > 0"
        )));
    }
    let save = save
        .filter(|s| !s.is_none())
        .map(|s| path_arg(s, "save"))
        .transpose()?;
    let threads = threads_arg(threads)?;
    let path = file_arg(path)?;
    let frame = py.detach(|| load(&path))?;
    let opts = RenderOptions {
        quantity,
        axis: win.axis,
        centre: win.center,
        width: win.width,
        resolution: win.resolution,
        mu,
        range: win.range,
        mass_fraction: win.mass_fraction,
    };
    let (values, view) = py
        .detach(|| {
            with_threads(threads, || -> Result<_, String> {
                // jeans_io::render::render_file, keeping the map.
                let pic = picture(&frame, &opts);
                if let Some(out) = &save {
                    figure(&pic, opts.range).write_png(out)?;
                }
                Ok((pic.map.values, pic.view))
            })
        })
        .and_then(|r| r)
        .map_err(PyRuntimeError::new_err)?;
    image_out(py, values, &view, return_extent)
}

/// The gas of a Jeans (or SWIFT-layout) snapshot as ``jeans render`` reads it: a dict of
/// ``pos`` (N, 3), ``mass``, ``h`` (Jeans's convention, support 2h, converted from the file's
/// ``SmoothingLengths`` with its kernel), ``u`` (N,), and ``time``, ``box`` (None or the three
/// sides of a periodic box), ``kernel`` (its name), in the snapshot's code units.
#[pyfunction]
pub fn read_snapshot<'py>(
    py: Python<'py>,
    path: &Bound<'py, PyAny>,
) -> PyResult<Bound<'py, PyDict>> {
    let path = file_arg(path)?;
    let frame = py.detach(|| load(&path))?;
    let d = PyDict::new(py);
    let g = frame.gas;
    let n = g.pos.len();
    let pos = Array2::from_shape_vec((n, 3), g.pos.into_iter().flatten().collect())
        .expect("N x 3")
        .into_pyarray(py);
    d.set_item("pos", pos)?;
    d.set_item("mass", PyArray1::from_vec(py, g.mass))?;
    d.set_item("h", PyArray1::from_vec(py, g.h))?;
    d.set_item("u", PyArray1::from_vec(py, g.u))?;
    d.set_item("time", frame.time)?;
    d.set_item("box", frame.periodic.map(|l| (l[0], l[1], l[2])))?;
    d.set_item("kernel", frame.kernel.name())?;
    Ok(d)
}

/// Adds this file's functions to the module.
pub fn register(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add_function(wrap_pyfunction!(render, m)?)?;
    m.add_function(wrap_pyfunction!(render_snapshot, m)?)?;
    m.add_function(wrap_pyfunction!(read_snapshot, m)?)?;
    Ok(())
}
