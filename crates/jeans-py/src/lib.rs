//! The `jeans._jeans` extension module: Jeans's FMM gravity, its direct-sum reference and the
//! SPH summation density (with the h–rho solve) on numpy arrays. The Python package
//! (`python/jeans`) re-exports these functions and adds the pytreegrav compatibility layer.
//!
//! Arrays come in as views: a C-contiguous float64 `(N, 3)` array is read in place (other
//! layouts and float32 are copied once); the only copy the solvers make is the permutation
//! into tree order they need anyway. Arguments are checked under the GIL (errors name the
//! argument, the particle and the value, as the CLI's do); the solve itself runs with the GIL
//! released, on all cores or on `threads` of them, and gives the same bits for any count.

mod cloud;
mod render;
mod search;
mod simulation;
mod validate;

use std::borrow::Cow;
use std::ffi::CString;

use jeans::boundary::Boundary;
use jeans::gravity::direct::direct_gravity;
use jeans::gravity::fmm::{fmm_gravity_softened, GravityParams, Precision, Softening};
use jeans::gravity::multipole::MAX_ORDER;
use jeans::hydro::operators::{self, OperatorForm};
use jeans::hydro::{compute_density, DensityParams, DensityReport};
use jeans::kernel::{Kernel, KernelKind, SUPPORT};
use jeans::neighbours::knn_distance;
use jeans::tree::{SplitRule, Tree, DEFAULT_LEAF_SIZE};
use jeans::{with_kernel, Particles};
use numpy::ndarray::Array2;
use numpy::{IntoPyArray, PyArray1, PyArray2, PyArrayDyn, PyArrayMethods, PyReadonlyArrayDyn};
use numpy::{PyArrayDescrMethods, PyUntypedArrayMethods};
use pyo3::exceptions::{PyRuntimeError, PyRuntimeWarning, PyTypeError, PyValueError};
use pyo3::prelude::*;

/// A float64 array from any argument: float64 arrays as they are (a view), other float
/// arrays converted, anything not an array through `numpy.asarray(x, float64)`; integer,
/// bool, complex and object arrays are refused, since silently converting them hides bugs.
fn float_array<'py>(
    py: Python<'py>,
    obj: &Bound<'py, PyAny>,
    name: &str,
) -> PyResult<PyReadonlyArrayDyn<'py, f64>> {
    let readonly = |a: &Bound<'py, PyArrayDyn<f64>>| {
        a.try_readonly()
            .map_err(|e| PyValueError::new_err(format!("{name}: {e}")))
    };
    if let Ok(a) = obj.cast::<PyArrayDyn<f64>>() {
        return readonly(a);
    }
    let np = py.import("numpy")?;
    let converted = if let Ok(a) = obj.cast::<numpy::PyUntypedArray>() {
        let dtype = a.dtype();
        if dtype.kind() != b'f' {
            return Err(PyTypeError::new_err(format!(
                "{name}: expected an array of floats (float64; float32 is converted), got dtype {}",
                dtype.str()?
            )));
        }
        obj.call_method1("astype", ("float64",))?
    } else {
        np.call_method1("asarray", (obj, "float64")).map_err(|e| {
            PyTypeError::new_err(format!(
                "{name}: cannot be read as an array of floats ({})",
                e.value(py)
            ))
        })?
    };
    readonly(converted.cast::<PyArrayDyn<f64>>()?)
}

/// The `(N, 3)` positions of `a` as a slice: borrowed when C-contiguous, else copied.
fn positions<'a>(a: &'a PyReadonlyArrayDyn<'_, f64>, name: &str) -> PyResult<Cow<'a, [[f64; 3]]>> {
    let shape = a.shape();
    if shape.len() != 2 || shape[1] != 3 {
        return Err(PyValueError::new_err(format!(
            "{name}: expected an array of shape (N, 3), got shape {}",
            shape_str(shape)
        )));
    }
    // (`as_slice` also accepts Fortran order, whose memory is not row by row.)
    let c_order = a.is_c_contiguous();
    let pos: Cow<'a, [[f64; 3]]> = match a.as_slice() {
        Ok(s) if c_order => Cow::Borrowed(bytemuck::cast_slice(s)),
        _ => {
            let flat: Vec<f64> = a.as_array().iter().copied().collect();
            Cow::Owned(flat.chunks_exact(3).map(|c| [c[0], c[1], c[2]]).collect())
        }
    };
    if let Some(i) = pos.iter().position(|x| !x.iter().all(|v| v.is_finite())) {
        return Err(PyValueError::new_err(format!(
            "{name}: particle {i} has position {:?} (must be finite)",
            pos[i]
        )));
    }
    Ok(pos)
}

/// The `(n,)` values of `a` as a slice (borrowed when contiguous).
fn values<'a>(
    a: &'a PyReadonlyArrayDyn<'_, f64>,
    name: &str,
    n: usize,
) -> PyResult<Cow<'a, [f64]>> {
    let shape = a.shape();
    if shape != [n] {
        return Err(PyValueError::new_err(format!(
            "{name}: expected shape ({n},), one value per row of pos, got shape {}",
            shape_str(shape)
        )));
    }
    Ok(match a.as_slice() {
        Ok(s) => Cow::Borrowed(s),
        Err(_) => Cow::Owned(a.as_array().iter().copied().collect()),
    })
}

fn shape_str(shape: &[usize]) -> String {
    match shape {
        [n] => format!("({n},)"),
        _ => format!(
            "({})",
            shape
                .iter()
                .map(|s| s.to_string())
                .collect::<Vec<_>>()
                .join(", ")
        ),
    }
}

/// Masses: finite and >= 0 (gravity: massless probes feel but exert nothing) or > 0
/// (density, where h = eta (m/rho)^(1/3)).
fn check_masses(mass: &[f64], name: &str, zero_ok: bool) -> PyResult<()> {
    let ok = |m: f64| m.is_finite() && (m > 0.0 || (zero_ok && m == 0.0));
    if let Some(i) = mass.iter().position(|&m| !ok(m)) {
        let why = if zero_ok {
            "must be finite and >= 0"
        } else {
            "must be finite and positive"
        };
        return Err(PyValueError::new_err(format!(
            "{name}: particle {i} has mass = {} ({why})",
            mass[i]
        )));
    }
    Ok(())
}

/// A number argument, with a TypeError naming it when it is not one (pyo3's own message
/// names the argument only in a note, from Python 3.11 on).
fn number(obj: &Bound<'_, PyAny>, name: &str) -> PyResult<f64> {
    obj.extract::<f64>().map_err(|_| {
        PyTypeError::new_err(format!(
            "{name} = {}: expected a number, got {}",
            obj.repr().map(|r| r.to_string()).unwrap_or_default(),
            obj.get_type()
                .name()
                .map(|s| s.to_string())
                .unwrap_or_default()
        ))
    })
}

/// An integer argument (a TypeError naming it otherwise).
fn integer(obj: &Bound<'_, PyAny>, name: &str) -> PyResult<i64> {
    obj.extract::<i64>().map_err(|_| {
        PyTypeError::new_err(format!(
            "{name} = {}: expected an integer, got {}",
            obj.repr().map(|r| r.to_string()).unwrap_or_default(),
            obj.get_type()
                .name()
                .map(|s| s.to_string())
                .unwrap_or_default()
        ))
    })
}

fn opt<'py, T>(
    obj: Option<&Bound<'py, PyAny>>,
    name: &str,
    f: fn(&Bound<'py, PyAny>, &str) -> PyResult<T>,
) -> PyResult<Option<T>> {
    obj.filter(|o| !o.is_none()).map(|o| f(o, name)).transpose()
}

fn threads_arg(threads: Option<&Bound<'_, PyAny>>) -> PyResult<usize> {
    let threads = opt(threads, "threads", integer)?.unwrap_or(0);
    usize::try_from(threads).map_err(|_| {
        PyValueError::new_err(format!(
            "threads = {threads} must be >= 0 (0: all cores, or RAYON_NUM_THREADS)"
        ))
    })
}

/// Runs `f` on `threads` threads (0: rayon's global pool).
fn with_threads<T: Send>(threads: usize, f: impl FnOnce() -> T + Send) -> Result<T, String> {
    if threads == 0 {
        return Ok(f());
    }
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(threads)
        .build()
        .map_err(|e| format!("threads = {threads}: {e}"))?;
    Ok(pool.install(f))
}

/// Softening: one value for all, or one per particle (Plummer-equivalent, >= 0).
/// One value stays one value: the FMM takes it without an array ([`Softening::All`], the
/// same bits as an array of it).
enum Eps {
    All(f64),
    Each(Vec<f64>),
}

impl Eps {
    /// Each particle's softening as an array (the direct sum's form).
    fn to_vec(&self, n: usize) -> Vec<f64> {
        match self {
            Eps::All(e) => vec![*e; n],
            Eps::Each(v) => v.clone(),
        }
    }
}

fn softenings(py: Python<'_>, obj: Option<&Bound<'_, PyAny>>, n: usize) -> PyResult<Eps> {
    let bad = |v: f64| !(v.is_finite() && v >= 0.0);
    let Some(obj) = obj.filter(|o| !o.is_none()) else {
        return Ok(Eps::All(0.0));
    };
    let is_array = match obj.cast::<numpy::PyUntypedArray>() {
        Ok(a) => a.ndim() > 0,
        Err(_) => obj.hasattr("__len__")?,
    };
    if !is_array {
        let e: f64 = obj.extract().map_err(|_| {
            PyTypeError::new_err(format!(
                "softening: expected a number or an array of shape ({n},), got {}",
                obj.get_type()
                    .name()
                    .map(|s| s.to_string())
                    .unwrap_or_default()
            ))
        })?;
        if bad(e) {
            return Err(PyValueError::new_err(format!(
                "gravity softening = {e} must be finite and >= 0"
            )));
        }
        return Ok(Eps::All(e));
    }
    let a = float_array(py, obj, "softening")?;
    let eps = values(&a, "softening", n)?;
    if let Some(i) = eps.iter().position(|&e| bad(e)) {
        return Err(PyValueError::new_err(format!(
            "softening: particle {i} has softening = {} (must be finite and >= 0)",
            eps[i]
        )));
    }
    Ok(Eps::Each(eps.into_owned()))
}

/// Positions, masses and softenings of a gravity call, checked.
struct GravityInput<'a> {
    pos: Cow<'a, [[f64; 3]]>,
    mass: Cow<'a, [f64]>,
    eps: Eps,
}

fn gravity_input<'a>(
    py: Python<'_>,
    pos: &'a PyReadonlyArrayDyn<'_, f64>,
    mass: &'a PyReadonlyArrayDyn<'_, f64>,
    softening: Option<&Bound<'_, PyAny>>,
    g: f64,
) -> PyResult<GravityInput<'a>> {
    let pos = positions(pos, "pos")?;
    let mass = values(mass, "mass", pos.len())?;
    check_masses(&mass, "mass", true)?;
    let eps = softenings(py, softening, pos.len())?;
    if !g.is_finite() {
        return Err(PyValueError::new_err(format!("G = {g} must be finite")));
    }
    Ok(GravityInput { pos, mass, eps })
}

/// The FMM on particles in any order: tree, permutation, solve, and back to input order.
/// Returns the accelerations (flat, `3 N`) and potentials.
fn fmm_input_order(
    pos: &[[f64; 3]],
    mass: &[f64],
    eps: &Eps,
    params: &GravityParams,
) -> Result<(Vec<f64>, Vec<f64>), String> {
    use rayon::prelude::*;
    let n = pos.len();
    if n == 0 {
        return Ok((Vec::new(), Vec::new()));
    }
    // In mixed precision the tree stops at the FMM's leaves: the same leaves, fewer levels
    // and nodes to build. Double keeps the leaves of 12, which set the particles' order
    // within an FMM leaf and so its bits.
    let leaf = match params.precision {
        Precision::Mixed => params.leaf_size.max(DEFAULT_LEAF_SIZE),
        Precision::Double => DEFAULT_LEAF_SIZE,
    };
    let (tree, order) = Tree::build(pos, leaf, SplitRule::Midpoint, Boundary::Open);
    let tpos: Vec<[f64; 3]> = order.par_iter().map(|&i| pos[i]).collect();
    let tmass: Vec<f64> = order.par_iter().map(|&i| mass[i]).collect();
    let teps: Vec<f64> = match eps {
        Eps::All(_) => Vec::new(),
        Eps::Each(e) => order.par_iter().map(|&i| e[i]).collect(),
    };
    let soft = match eps {
        Eps::All(e) => Softening::All(*e),
        Eps::Each(_) => Softening::Each(&teps),
    };
    let r = fmm_gravity_softened(&tree, &tpos, &tmass, soft, params, None)?;
    drop((tpos, tmass, teps));
    // Back to input order by a gather in parallel (the inverse permutation's scatter is
    // the one serial pass, of 4 bytes a particle).
    let mut at = vec![0u32; n];
    for (k, &i) in order.iter().enumerate() {
        at[i] = k as u32;
    }
    let mut acc = vec![0.0; 3 * n];
    let mut pot = vec![0.0; n];
    (acc.par_chunks_mut(3)
        .zip(pot.par_iter_mut())
        .zip(at.par_iter()))
    .for_each(|((a, p), &k)| {
        a.copy_from_slice(&r.acc[k as usize]);
        *p = r.pot[k as usize];
    });
    Ok((acc, pot))
}

type AccPot<'py> = (Bound<'py, PyArray2<f64>>, Bound<'py, PyArray1<f64>>);
type RhoH<'py> = (Bound<'py, PyArray1<f64>>, Bound<'py, PyArray1<f64>>);

fn acc_pot(py: Python<'_>, acc: Vec<f64>, pot: Vec<f64>) -> AccPot<'_> {
    let n = pot.len();
    let acc = Array2::from_shape_vec((n, 3), acc).expect("3 N accelerations");
    (acc.into_pyarray(py), PyArray1::from_vec(py, pot))
}

/// Softened self-gravity of a particle set by Jeans's fast multipole method (Dehnen 2002,
/// 2014: Cartesian expansions of order ``order`` about each cell's centre of mass, a
/// symmetric dual-tree walk; momentum conserved to round-off).
///
/// Parameters
/// ----------
/// pos : array_like, shape (N, 3)
///     Positions (float64 is read in place; float32 is converted).
/// mass : array_like, shape (N,)
///     Masses, finite and >= 0 (massless particles feel the field and exert none).
/// softening : float or array_like of shape (N,), optional
///     Plummer-equivalent softening ``eps`` of each particle (0: none). The mass is smeared
///     by the Wendland C2 kernel of support ``3 eps``: exactly Newtonian beyond it, potential
///     ``-G m / eps`` at the centre; a pair uses the mean of its two kernels.
/// order : int, optional
///     Expansion order p, 1..8 (default 5).
/// theta : float, optional
///     Opening angle in (0, 1) (default 0.55: a 99th-percentile relative force error of about
///     5e-4 on a Plummer sphere).
/// tolerance : float, optional
///     Relative force tolerance of the accuracy-driven acceptance criterion (None: the
///     geometric criterion alone).
/// G : float, optional
///     Newton's constant (default 1).
/// threads : int, optional
///     Threads to use (0: all cores, or ``RAYON_NUM_THREADS``). Results are the same bits
///     for any number.
/// precision : str, optional
///     ``"double"`` (default): everything in float64. ``"mixed"``: the particle pairs of
///     neighbouring leaves beyond the softening (most of the work) in float32 relative to
///     the pair, as SWIFT does; accelerations move by ~1e-6 of themselves, far below the
///     expansion's error, and the results are still the same bits for any thread count.
/// leaf_size : int, optional
///     The FMM treats cells of at most this many particles as leaves (1..4096; default 32,
///     and 64 with ``precision="mixed"``, whose cheaper leaf pairs make larger leaves pay).
///
/// Returns
/// -------
/// accel : ndarray, shape (N, 3)
/// potential : ndarray, shape (N,)
///     ``G sum_b m_b phi(r_ab)``, self excluded (negative).
#[pyfunction]
#[pyo3(
    signature = (pos, mass, softening=None, order=None, theta=None, tolerance=None, G=None, threads=None, precision=None, leaf_size=None),
    text_signature = "(pos, mass, softening=0.0, order=5, theta=0.55, tolerance=None, G=1.0, threads=0, precision='double', leaf_size=None)"
)]
#[allow(non_snake_case)]
fn gravity<'py>(
    py: Python<'py>,
    pos: &Bound<'py, PyAny>,
    mass: &Bound<'py, PyAny>,
    softening: Option<&Bound<'py, PyAny>>,
    order: Option<&Bound<'py, PyAny>>,
    theta: Option<&Bound<'py, PyAny>>,
    tolerance: Option<&Bound<'py, PyAny>>,
    G: Option<&Bound<'py, PyAny>>,
    threads: Option<&Bound<'py, PyAny>>,
    precision: Option<&Bound<'py, PyAny>>,
    leaf_size: Option<&Bound<'py, PyAny>>,
) -> PyResult<AccPot<'py>> {
    let defaults = GravityParams::default();
    let precision = match precision.filter(|p| !p.is_none()) {
        None => defaults.precision,
        Some(p) => {
            let name: String = p.extract().map_err(|_| {
                PyTypeError::new_err(format!(
                    "precision = {}: expected \"double\" or \"mixed\" (str)",
                    p.repr().map(|r| r.to_string()).unwrap_or_default()
                ))
            })?;
            Precision::parse(&name).map_err(PyValueError::new_err)?
        }
    };
    let order = opt(order, "order", integer)?.unwrap_or(defaults.order as i64);
    let theta = opt(theta, "theta", number)?.unwrap_or(defaults.theta);
    let tolerance = opt(tolerance, "tolerance", number)?;
    let G = opt(G, "G", number)?.unwrap_or(1.0);
    let threads = threads_arg(threads)?;
    let leaf_size = opt(leaf_size, "leaf_size", integer)?;
    if leaf_size.is_some_and(|l| !(1..=4096).contains(&l)) {
        return Err(PyValueError::new_err(format!(
            "gravity: leaf_size = {} must be in 1..=4096",
            leaf_size.unwrap_or_default()
        )));
    }
    let leaf_size = leaf_size.map_or(precision.default_leaf_size(), |l| l as usize);
    let (pos_a, mass_a) = (float_array(py, pos, "pos")?, float_array(py, mass, "mass")?);
    let input = gravity_input(py, &pos_a, &mass_a, softening, G)?;
    let order_ok = order >= 1 && order as usize <= MAX_ORDER;
    if !(theta > 0.0 && theta < 1.0 && order_ok) {
        return Err(PyValueError::new_err(format!(
            "gravity: theta = {theta} must be in (0, 1) and order = {order} in 1..={MAX_ORDER}"
        )));
    }
    if let Some(tol) = tolerance {
        if !(tol > 0.0 && tol.is_finite()) {
            return Err(PyValueError::new_err(format!(
                "gravity: tolerance = {tol} must be finite and > 0"
            )));
        }
    }
    let params = GravityParams {
        order: order as usize,
        theta,
        tolerance,
        g: G,
        precision,
        leaf_size,
        ..GravityParams::default()
    };
    let GravityInput { pos, mass, eps } = input;
    let (acc, pot) = py
        .detach(|| with_threads(threads, || fmm_input_order(&pos, &mass, &eps, &params)))
        .and_then(|r| r)
        .map_err(PyRuntimeError::new_err)?;
    Ok(acc_pot(py, acc, pot))
}

/// The same softened gravity as :func:`gravity` by direct O(N^2) summation, with compensated
/// (Neumaier) sums: the reference the FMM is checked against. Same arguments and results;
/// use it for N up to a few 1e4.
#[pyfunction]
#[pyo3(
    signature = (pos, mass, softening=None, G=None, threads=None),
    text_signature = "(pos, mass, softening=0.0, G=1.0, threads=0)"
)]
#[allow(non_snake_case)]
fn gravity_direct<'py>(
    py: Python<'py>,
    pos: &Bound<'py, PyAny>,
    mass: &Bound<'py, PyAny>,
    softening: Option<&Bound<'py, PyAny>>,
    G: Option<&Bound<'py, PyAny>>,
    threads: Option<&Bound<'py, PyAny>>,
) -> PyResult<AccPot<'py>> {
    let G = opt(G, "G", number)?.unwrap_or(1.0);
    let threads = threads_arg(threads)?;
    let (pos_a, mass_a) = (float_array(py, pos, "pos")?, float_array(py, mass, "mass")?);
    let GravityInput { pos, mass, eps } = gravity_input(py, &pos_a, &mass_a, softening, G)?;
    let (acc, pot) = py
        .detach(|| {
            with_threads(threads, || {
                let d = direct_gravity(&pos, &mass, &eps.to_vec(pos.len()), G);
                (d.acc.into_iter().flatten().collect::<Vec<f64>>(), d.pot)
            })
        })
        .map_err(PyRuntimeError::new_err)?;
    Ok(acc_pot(py, acc, pot))
}

fn kernel_kind(kernel: &str) -> PyResult<KernelKind> {
    KernelKind::from_name(kernel).ok_or_else(|| {
        let names: Vec<String> = KernelKind::ALL
            .iter()
            .map(|k| format!("\"{}\"", k.name()))
            .collect();
        PyValueError::new_err(format!(
            "kernel = \"{kernel}\": must be one of {}",
            names.join(", ")
        ))
    })
}

/// Boundary from `box`: None (open), one side length or three.
fn boundary_arg(obj: Option<&Bound<'_, PyAny>>) -> PyResult<Boundary> {
    let Some(obj) = obj.filter(|o| !o.is_none()) else {
        return Ok(Boundary::Open);
    };
    let shown = obj.repr().map(|r| r.to_string()).unwrap_or_default();
    let sides: [f64; 3] = if let Ok(l) = obj.extract::<f64>() {
        [l; 3]
    } else if let Ok(v) = obj.extract::<Vec<f64>>() {
        v.try_into().map_err(|_| {
            PyValueError::new_err(format!(
                "box = {shown} must be one side length or three (Lx, Ly, Lz)"
            ))
        })?
    } else {
        return Err(PyTypeError::new_err(format!(
            "box = {shown} must be None, a side length or three side lengths"
        )));
    };
    if !sides.iter().all(|l| l.is_finite() && *l > 0.0) {
        return Err(PyValueError::new_err(format!(
            "box = {shown}: side lengths must be finite and > 0"
        )));
    }
    Ok(Boundary::Periodic(sides))
}

/// Density and h (input order) by Jeans's h–rho solve, from a first guess by the k nearest
/// neighbours as a run's set-up does.
fn density_input_order(
    pos: &[[f64; 3]],
    mass: &[f64],
    kind: KernelKind,
    params: &DensityParams,
    boundary: Boundary,
) -> (Vec<f64>, Vec<f64>, DensityReport) {
    let n = pos.len();
    if n == 0 {
        return (Vec::new(), Vec::new(), DensityReport::default());
    }
    let wrapped: Vec<[f64; 3]> = pos.iter().map(|&x| boundary.wrap(x)).collect();
    let mut p = Particles::from_state(wrapped, vec![[0.0; 3]; n], mass.to_vec());
    let (mut tree, order) = Tree::build(&p.pos, DEFAULT_LEAF_SIZE, SplitRule::Midpoint, boundary);
    p.permute(&order);
    let k = with_kernel!(kind, K, K::neighbours_for_eta(params.eta)).round() as usize;
    let d = knn_distance(&tree, &p.pos, k.clamp(1, n.saturating_sub(1).max(1)));
    for i in 0..n {
        p.h[i] = if d[i].is_finite() {
            d[i] / SUPPORT
        } else {
            1.0
        };
    }
    tree.update_h_max(&p.h);
    let report = with_kernel!(kind, K, compute_density::<K>(&tree, &mut p, params));
    let (mut rho, mut h) = (vec![0.0; n], vec![0.0; n]);
    for (k, &i) in order.iter().enumerate() {
        rho[i] = p.rho[k];
        h[i] = p.h[k];
    }
    (rho, h, report)
}

/// SPH density by summation, ``rho_a = sum_b m_b W(r_ab, h_a)`` (self included), solved
/// together with the smoothing length ``h_a = eta (m_a / rho_a)^(1/3)`` by Newton–Raphson with
/// a bisection bracket (Price 2012, §2.3–2.4), to a relative tolerance of 1e-4 in h.
///
/// Parameters
/// ----------
/// pos : array_like, shape (N, 3)
/// mass : array_like, shape (N,)
///     Masses, finite and > 0.
/// kernel : str, optional
///     ``"cubic_spline"`` (M4), ``"wendland_c2"`` (default), ``"wendland_c4"`` or
///     ``"wendland_c6"``. Every kernel has compact support ``2h``.
/// eta : float, optional
///     ``h = eta (m/rho)^(1/3)``; default per kernel (M4 1.2, about 58 neighbours inside 2h;
///     C2 1.3, C4 1.4, C6 1.5).
/// box : float or 3 floats, optional
///     Periodic box ``[0, L)`` per axis (positions are wrapped into it); None: open.
/// bias_correction : bool, optional
///     For the Wendland kernels, remove part of the self-contribution (Dehnen & Aly 2012,
///     eq. 18), as a Jeans run does (default True).
/// threads : int, optional
///     Threads (0: all cores); the same bits for any number.
///
/// Returns
/// -------
/// rho : ndarray, shape (N,)
/// h : ndarray, shape (N,)
///     Smoothing lengths (support radius ``2h``; SWIFT's files store another multiple).
#[pyfunction]
#[pyo3(
    signature = (pos, mass, kernel=None, eta=None, r#box=None, bias_correction=true, threads=None),
    text_signature = "(pos, mass, kernel='wendland_c2', eta=None, box=None, bias_correction=True, threads=0)"
)]
fn density<'py>(
    py: Python<'py>,
    pos: &Bound<'py, PyAny>,
    mass: &Bound<'py, PyAny>,
    kernel: Option<&Bound<'py, PyAny>>,
    eta: Option<&Bound<'py, PyAny>>,
    r#box: Option<&Bound<'py, PyAny>>,
    bias_correction: bool,
    threads: Option<&Bound<'py, PyAny>>,
) -> PyResult<RhoH<'py>> {
    let kernel: String = match kernel.filter(|k| !k.is_none()) {
        None => KernelKind::default().name().to_string(),
        Some(k) => k.extract().map_err(|_| {
            PyTypeError::new_err(format!(
                "kernel = {}: expected a kernel name (str)",
                k.repr().map(|r| r.to_string()).unwrap_or_default()
            ))
        })?,
    };
    let kernel = kernel.as_str();
    let eta = opt(eta, "eta", number)?;
    let threads = threads_arg(threads)?;
    let (pos_a, mass_a) = (float_array(py, pos, "pos")?, float_array(py, mass, "mass")?);
    let pos = positions(&pos_a, "pos")?;
    let mass = values(&mass_a, "mass", pos.len())?;
    check_masses(&mass, "mass", false)?;
    let kind = kernel_kind(kernel)?;
    let eta = eta.unwrap_or(kind.default_eta());
    if !(eta.is_finite() && eta > 0.0) {
        return Err(PyValueError::new_err(format!(
            "eta = {eta} must be finite and > 0"
        )));
    }
    let boundary = boundary_arg(r#box)?;
    let params = DensityParams {
        eta,
        wendland_bias_correction: bias_correction,
        ..DensityParams::default()
    };
    let (rho, h, report) = py
        .detach(|| {
            with_threads(threads, || {
                density_input_order(&pos, &mass, kind, &params, boundary)
            })
        })
        .map_err(PyRuntimeError::new_err)?;
    if report.unconverged > 0 || report.h_limited > 0 {
        let msg = format!(
            "density: {} particles did not converge and {} were held at the largest h \
             (half the box, or the system's size): too few particles for eta = {eta}?",
            report.unconverged, report.h_limited
        );
        let msg = CString::new(msg).expect("no NUL in the message");
        PyErr::warn(py, &py.get_type::<PyRuntimeWarning>(), &msg, 1)?;
    }
    Ok((PyArray1::from_vec(py, rho), PyArray1::from_vec(py, h)))
}

type Csr<'py> = (
    Bound<'py, PyArray1<i64>>,
    Bound<'py, PyArray1<i64>>,
    Bound<'py, PyArray1<f64>>,
);

/// Neighbours of every particle: the `k` nearest others, or all others within `radius`.
///
/// Parameters
/// ----------
/// pos : array_like, shape (N, 3)
/// k : int, optional
///     Number of nearest other particles (1 <= k < N).
/// radius : float, optional
///     All other particles with ``r < radius`` (exactly one of k and radius).
/// box : float or 3 floats, optional
///     Periodic box ``[0, L)`` per axis (minimum-image distances; radius below half the
///     smallest side); None: open.
/// threads : int, optional
///     Threads (0: all cores); the same result for any number.
///
/// Returns
/// -------
/// With ``k``: ``(distances, indices)``, both of shape (N, k), nearest first.
/// With ``radius``: ``(indptr, indices, distances)`` in CSR form: the neighbours of particle
/// i are ``indices[indptr[i]:indptr[i+1]]``, in increasing index
/// (``scipy.sparse.csr_matrix((distances, indices, indptr))`` makes the distance matrix).
/// Ties in distance go to the smaller index. The particle itself is never included.
#[pyfunction]
#[pyo3(
    signature = (pos, k=None, radius=None, r#box=None, threads=None),
    text_signature = "(pos, k=None, radius=None, box=None, threads=0)"
)]
fn neighbours<'py>(
    py: Python<'py>,
    pos: &Bound<'py, PyAny>,
    k: Option<&Bound<'py, PyAny>>,
    radius: Option<&Bound<'py, PyAny>>,
    r#box: Option<&Bound<'py, PyAny>>,
    threads: Option<&Bound<'py, PyAny>>,
) -> PyResult<Bound<'py, PyAny>> {
    let k = opt(k, "k", integer)?;
    let radius = opt(radius, "radius", number)?;
    let threads = threads_arg(threads)?;
    let boundary = boundary_arg(r#box)?;
    let pos_a = float_array(py, pos, "pos")?;
    let pos = positions(&pos_a, "pos")?;
    let n = pos.len();
    enum Query {
        K(usize),
        Radius(f64),
    }
    let query = match (k, radius) {
        (Some(k), None) => {
            if !(k >= 1 && (k as usize) < n) {
                return Err(PyValueError::new_err(format!(
                    "k = {k} must be in 1..{n} (fewer than the {n} particles)"
                )));
            }
            Query::K(k as usize)
        }
        (None, Some(r)) => {
            if !(r.is_finite() && r > 0.0) {
                return Err(PyValueError::new_err(format!(
                    "radius = {r} must be finite and > 0"
                )));
            }
            if let Some(l) = boundary.box_size() {
                let half = 0.5 * l[0].min(l[1]).min(l[2]);
                if !(r < half) {
                    return Err(PyValueError::new_err(format!(
                        "radius = {r} must be below half the smallest box side ({half})"
                    )));
                }
            }
            Query::Radius(r)
        }
        _ => {
            return Err(PyValueError::new_err(
                "neighbours: give exactly one of k and radius",
            ))
        }
    };
    enum Answer {
        K(Vec<f64>, Vec<i64>, usize),
        Radius(Vec<i64>, Vec<i64>, Vec<f64>),
    }
    let answer = py
        .detach(|| {
            with_threads(threads, || {
                let wrapped: Vec<[f64; 3]> = pos.iter().map(|&x| boundary.wrap(x)).collect();
                let (tree, order) =
                    Tree::build(&wrapped, DEFAULT_LEAF_SIZE, SplitRule::Midpoint, boundary);
                let tpos: Vec<[f64; 3]> = order.iter().map(|&i| wrapped[i]).collect();
                match query {
                    Query::K(k) => {
                        let (d, i) = search::k_nearest(&tree, &tpos, &order, k);
                        Answer::K(d, i, k)
                    }
                    Query::Radius(r) => {
                        let (p, i, d) = search::within_radius(&tree, &tpos, &order, r);
                        Answer::Radius(p, i, d)
                    }
                }
            })
        })
        .map_err(PyRuntimeError::new_err)?;
    Ok(match answer {
        Answer::K(d, i, k) => {
            let d = Array2::from_shape_vec((n, k), d).expect("N k distances");
            let i = Array2::from_shape_vec((n, k), i).expect("N k indices");
            (d.into_pyarray(py), i.into_pyarray(py))
                .into_pyobject(py)?
                .into_any()
        }
        Answer::Radius(p, i, d) => {
            let csr: Csr<'py> = (
                PyArray1::from_vec(py, p),
                PyArray1::from_vec(py, i),
                PyArray1::from_vec(py, d),
            );
            csr.into_pyobject(py)?.into_any()
        }
    })
}

/// What `jeans.smooth` computes.
#[derive(Clone, Copy, PartialEq)]
enum Operator {
    Value,
    Gradient,
    Divergence,
    Curl,
}

/// `jeans.smooth` on particles in any order: the field's operator at every particle, flat,
/// input order. `field` is flat with `c` components per particle.
#[allow(clippy::too_many_arguments)]
fn smooth_input_order(
    pos: &[[f64; 3]],
    mass: &[f64],
    h: &[f64],
    rho: &[f64],
    field: &[f64],
    c: usize,
    kind: KernelKind,
    boundary: Boundary,
    op: Operator,
    form: OperatorForm,
) -> Vec<f64> {
    let n = pos.len();
    if n == 0 {
        return Vec::new();
    }
    let wrapped: Vec<[f64; 3]> = pos.iter().map(|&x| boundary.wrap(x)).collect();
    let (tree, order) = Tree::build(&wrapped, DEFAULT_LEAF_SIZE, SplitRule::Midpoint, boundary);
    let mut p = Particles::from_state(wrapped, vec![[0.0; 3]; n], mass.to_vec());
    p.h = h.to_vec();
    p.rho = rho.to_vec();
    p.permute(&order);
    let tfield: Vec<f64> = order
        .iter()
        .flat_map(|&i| field[i * c..(i + 1) * c].iter().copied())
        .collect();
    let vec3 =
        |f: &[f64]| -> Vec<[f64; 3]> { f.chunks_exact(3).map(|v| [v[0], v[1], v[2]]).collect() };
    let (out, oc): (Vec<f64>, usize) = with_kernel!(kind, K, {
        match op {
            Operator::Value => (
                search::interpolate::<K>(&tree, &p.pos, &p.mass, &p.h, &p.rho, &tfield, c),
                c,
            ),
            Operator::Gradient => (
                operators::gradient::<K>(&tree, &p, &tfield, form).concat(),
                3,
            ),
            Operator::Divergence => (
                operators::divergence::<K>(&tree, &p, &vec3(&tfield), form),
                1,
            ),
            Operator::Curl => (
                operators::curl::<K>(&tree, &p, &vec3(&tfield), form).concat(),
                3,
            ),
        }
    });
    let mut back = vec![0.0; n * oc];
    for (k, &i) in order.iter().enumerate() {
        back[i * oc..(i + 1) * oc].copy_from_slice(&out[k * oc..(k + 1) * oc]);
    }
    back
}

/// SPH estimates of a particle field: its smoothed value, gradient, divergence or curl.
///
/// Parameters
/// ----------
/// pos : array_like, shape (N, 3)
/// mass : array_like, shape (N,)
/// field : array_like, shape (N,) or (N, C)
///     ``operator="gradient"`` takes a scalar field (N,), ``"divergence"`` and ``"curl"`` a
///     vector field (N, 3), ``"value"`` any.
/// operator : str, optional
///     ``"value"``: ``A_a = sum_b (m_b/rho_b) A_b W(r_ab, h_a)`` (self included);
///     ``"gradient"``, ``"divergence"``, ``"curl"``: Monaghan's (1992) difference forms,
///     ``rho_a (grad A)_a = sum_b m_b (A_b - A_a) grad_a W_ab``.
/// h, rho : array_like, shape (N,), optional
///     Smoothing lengths (support 2h) and densities; both or neither (then
///     :func:`density` computes them with this kernel and its default eta).
/// kernel : str, optional
///     As in :func:`density` (default ``"wendland_c2"``).
/// box : float or 3 floats, optional
///     Periodic box; None: open.
/// form : str, optional
///     ``"difference"`` (default) or ``"linear_exact"``: the derivative normalised by the
///     moment matrix (Price 2012 §2.4), exact for linear fields on any arrangement.
/// threads : int, optional
///     Threads (0: all cores); the same bits for any number.
///
/// Returns
/// -------
/// ndarray: the field's shape for ``"value"``, (N, 3) for gradient and curl, (N,) for
/// divergence.
#[pyfunction]
#[pyo3(
    signature = (pos, mass, field, operator=None, h=None, rho=None, kernel=None, r#box=None, form=None, threads=None),
    text_signature = "(pos, mass, field, operator='value', h=None, rho=None, kernel='wendland_c2', box=None, form='difference', threads=0)"
)]
#[allow(clippy::too_many_arguments)]
fn smooth<'py>(
    py: Python<'py>,
    pos: &Bound<'py, PyAny>,
    mass: &Bound<'py, PyAny>,
    field: &Bound<'py, PyAny>,
    operator: Option<&Bound<'py, PyAny>>,
    h: Option<&Bound<'py, PyAny>>,
    rho: Option<&Bound<'py, PyAny>>,
    kernel: Option<&Bound<'py, PyAny>>,
    r#box: Option<&Bound<'py, PyAny>>,
    form: Option<&Bound<'py, PyAny>>,
    threads: Option<&Bound<'py, PyAny>>,
) -> PyResult<Bound<'py, PyAny>> {
    let name = |o: Option<&Bound<'py, PyAny>>, arg: &str, default: &str| -> PyResult<String> {
        match o.filter(|o| !o.is_none()) {
            None => Ok(default.to_string()),
            Some(v) => v.extract().map_err(|_| {
                PyTypeError::new_err(format!(
                    "{arg} = {}: expected a str",
                    v.repr().map(|r| r.to_string()).unwrap_or_default()
                ))
            }),
        }
    };
    let op_name = name(operator, "operator", "value")?;
    let op = match op_name.as_str() {
        "value" => Operator::Value,
        "gradient" => Operator::Gradient,
        "divergence" => Operator::Divergence,
        "curl" => Operator::Curl,
        other => {
            return Err(PyValueError::new_err(format!(
                "operator = \"{other}\": must be one of \"value\", \"gradient\", \"divergence\", \"curl\""
            )))
        }
    };
    let form = match name(form, "form", "difference")?.as_str() {
        "difference" => OperatorForm::Difference,
        "linear_exact" => OperatorForm::LinearExact,
        other => {
            return Err(PyValueError::new_err(format!(
                "form = \"{other}\": must be \"difference\" or \"linear_exact\""
            )))
        }
    };
    let kernel = name(kernel, "kernel", KernelKind::default().name())?;
    let kind = kernel_kind(&kernel)?;
    let boundary = boundary_arg(r#box)?;
    let threads = threads_arg(threads)?;
    let (pos_a, mass_a) = (float_array(py, pos, "pos")?, float_array(py, mass, "mass")?);
    let pos = positions(&pos_a, "pos")?;
    let n = pos.len();
    let mass = values(&mass_a, "mass", n)?;
    check_masses(&mass, "mass", false)?;
    let field_a = float_array(py, field, "field")?;
    let fshape = field_a.shape().to_vec();
    let c = match (op, fshape.as_slice()) {
        (Operator::Gradient, [m]) if *m == n => 1,
        (Operator::Divergence | Operator::Curl, [m, 3]) if *m == n => 3,
        (Operator::Value, [m]) if *m == n => 1,
        (Operator::Value, [m, c]) if *m == n => *c,
        _ => {
            let want = match op {
                Operator::Gradient => format!("({n},)"),
                Operator::Divergence | Operator::Curl => format!("({n}, 3)"),
                Operator::Value => format!("({n},) or ({n}, C)"),
            };
            return Err(PyValueError::new_err(format!(
                "field: operator \"{op_name}\" takes shape {want}, got shape {}",
                shape_str(&fshape)
            )));
        }
    };
    let field: Vec<f64> = field_a.as_array().iter().copied().collect();
    if let Some(i) = field.iter().position(|v| !v.is_finite()) {
        return Err(PyValueError::new_err(format!(
            "field: particle {} has value {} (must be finite)",
            i / c,
            field[i]
        )));
    }
    let given = match (h, rho) {
        (Some(h), Some(rho)) if !h.is_none() && !rho.is_none() => {
            let (h_a, rho_a) = (float_array(py, h, "h")?, float_array(py, rho, "rho")?);
            let (h, rho) = (values(&h_a, "h", n)?, values(&rho_a, "rho", n)?);
            for (arg, v) in [("h", &h), ("rho", &rho)] {
                if let Some(i) = v.iter().position(|x| !(x.is_finite() && *x > 0.0)) {
                    return Err(PyValueError::new_err(format!(
                        "{arg}: particle {i} has {arg} = {} (must be finite and positive)",
                        v[i]
                    )));
                }
            }
            Some((h.into_owned(), rho.into_owned()))
        }
        (None, None) => None,
        (Some(h), Some(rho)) if h.is_none() && rho.is_none() => None,
        _ => {
            return Err(PyValueError::new_err(
                "smooth: give both h and rho, or neither (then they are computed)",
            ))
        }
    };
    let out = py
        .detach(|| {
            with_threads(threads, || {
                let (h, rho) = given.unwrap_or_else(|| {
                    let params = DensityParams {
                        eta: kind.default_eta(),
                        ..DensityParams::default()
                    };
                    let (rho, h, _) = density_input_order(&pos, &mass, kind, &params, boundary);
                    (h, rho)
                });
                smooth_input_order(&pos, &mass, &h, &rho, &field, c, kind, boundary, op, form)
            })
        })
        .map_err(PyRuntimeError::new_err)?;
    let oc = match op {
        Operator::Value => c,
        Operator::Divergence => 1,
        _ => 3,
    };
    Ok(
        if oc == 1 && fshape.len() == 1 || op == Operator::Divergence {
            PyArray1::from_vec(py, out).into_any()
        } else {
            Array2::from_shape_vec((n, oc), out)
                .expect("N C values")
                .into_pyarray(py)
                .into_any()
        },
    )
}

/// A set of particles as a dict of numpy arrays (`pos`, `vel`, `mass`, and `u` for gas).
fn particle_dict<'py>(
    py: Python<'py>,
    pos: Vec<[f64; 3]>,
    vel: Vec<[f64; 3]>,
    mass: Vec<f64>,
    u: Option<Vec<f64>>,
) -> PyResult<Bound<'py, pyo3::types::PyDict>> {
    let d = pyo3::types::PyDict::new(py);
    let n = pos.len();
    let rows = |v: Vec<[f64; 3]>| {
        Array2::from_shape_vec((n, 3), v.into_iter().flatten().collect())
            .expect("N x 3")
            .into_pyarray(py)
    };
    d.set_item("pos", rows(pos))?;
    d.set_item("vel", rows(vel))?;
    d.set_item("mass", PyArray1::from_vec(py, mass))?;
    if let Some(u) = u {
        d.set_item("u", PyArray1::from_vec(py, u))?;
    }
    Ok(d)
}

fn count_arg(n: i64) -> PyResult<usize> {
    usize::try_from(n)
        .ok()
        .filter(|&n| n >= 1)
        .ok_or_else(|| PyValueError::new_err(format!("n = {n} must be >= 1")))
}

fn positive(v: f64, name: &str) -> PyResult<f64> {
    if v.is_finite() && v > 0.0 {
        Ok(v)
    } else {
        Err(PyValueError::new_err(format!(
            "{name} = {v} must be finite and > 0"
        )))
    }
}

/// A Plummer sphere in virial equilibrium (G = 1): ``n`` equal masses of total ``mass``,
/// scale radius ``a``, radii beyond ``r_max`` redrawn; with the defaults, the particles of
/// ``jeans ic plummer`` (M = a = 1, r_max = 100) for the same seed. Returns a dict of arrays
/// ``pos`` (n, 3), ``vel`` (n, 3), ``mass`` (n,).
#[pyfunction]
#[pyo3(signature = (n, mass=1.0, a=1.0, r_max=100.0, seed=1))]
fn ics_plummer(
    py: Python<'_>,
    n: i64,
    mass: f64,
    a: f64,
    r_max: f64,
    seed: u64,
) -> PyResult<Bound<'_, pyo3::types::PyDict>> {
    let n = count_arg(n)?;
    let (mass, a, r_max) = (
        positive(mass, "mass")?,
        positive(a, "a")?,
        positive(r_max, "r_max")?,
    );
    let (pos, vel, m) = py.detach(|| jeans::ics::sphere::plummer(n, mass, a, r_max, seed));
    particle_dict(py, pos, vel, m, None)
}

/// ``n`` equal masses placed at random in a sphere of ``radius`` and total ``mass``, at rest.
#[pyfunction]
#[pyo3(signature = (n, mass=1.0, radius=1.0, seed=1))]
fn ics_uniform_sphere(
    py: Python<'_>,
    n: i64,
    mass: f64,
    radius: f64,
    seed: u64,
) -> PyResult<Bound<'_, pyo3::types::PyDict>> {
    let n = count_arg(n)?;
    let (mass, radius) = (positive(mass, "mass")?, positive(radius, "radius")?);
    let (pos, m) = py.detach(|| jeans::ics::sphere::uniform_sphere(n, mass, radius, seed));
    particle_dict(py, pos, vec![[0.0; 3]; n], m, None)
}

/// Gas spheres on a relaxed glass (about ``n`` particles, M = R = 1, at rest), as Jeans's
/// validation problems set them up: ``kind`` ``"evrard"`` (Evrard 1988, rho = 1/(2 pi r),
/// ``u = u0``), ``"uniform"`` (``u = u0``) or ``"polytrope"`` (n = 1, ``P = K rho^2``, u from
/// the Lane-Emden profile; ``u0`` unused). Returns ``pos``, ``vel``, ``mass``, ``u``.
#[pyfunction]
#[pyo3(signature = (kind, n, u0=0.05, seed=1))]
fn ics_gas_sphere<'py>(
    py: Python<'py>,
    kind: &str,
    n: i64,
    u0: f64,
    seed: u64,
) -> PyResult<Bound<'py, pyo3::types::PyDict>> {
    let n = count_arg(n)?;
    if !(u0.is_finite() && u0 >= 0.0) {
        return Err(PyValueError::new_err(format!(
            "u0 = {u0} must be finite and >= 0"
        )));
    }
    let make: fn(usize, f64, u64) -> Particles = match kind {
        "evrard" => jeans::ics::sphere::evrard_sphere,
        "uniform" => jeans::ics::sphere::uniform_gas_sphere,
        "polytrope" => |n, _, seed| jeans::ics::sphere::polytrope_sphere(n, seed),
        other => {
            return Err(PyValueError::new_err(format!(
                "kind = \"{other}\": must be one of \"evrard\", \"uniform\", \"polytrope\""
            )))
        }
    };
    let p = py.detach(|| make(n, u0, seed));
    particle_dict(py, p.pos, p.vel, p.mass, Some(p.u))
}

/// Jeans's solvers on numpy arrays; see the package's docstring.
#[pymodule]
#[pyo3(name = "_jeans")]
fn jeans_module(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add_function(wrap_pyfunction!(gravity, m)?)?;
    m.add_function(wrap_pyfunction!(gravity_direct, m)?)?;
    m.add_function(wrap_pyfunction!(density, m)?)?;
    m.add_function(wrap_pyfunction!(neighbours, m)?)?;
    m.add_function(wrap_pyfunction!(smooth, m)?)?;
    m.add_function(wrap_pyfunction!(ics_plummer, m)?)?;
    m.add_function(wrap_pyfunction!(ics_uniform_sphere, m)?)?;
    m.add_function(wrap_pyfunction!(ics_gas_sphere, m)?)?;
    m.add_class::<simulation::PySimulation>()?;
    render::register(m)?;
    cloud::register(m)?;
    validate::register(m)?;
    m.add("__version__", env!("CARGO_PKG_VERSION"))?;
    m.add("KERNELS", KernelKind::ALL.map(|k| k.name()).to_vec())?;
    Ok(())
}
