//! `jeans.validate`: the problems of `jeans validate` (crates/jeans/src/problems/validation/)
//! run from Python, the same runs, checks and figures as the program's.

use jeans::integrate::blocks::MAX_BINS;
use jeans::problems::validation::{self, Method};
use jeans::problems::Validation;
use jeans_io::params::ViscositySwitch;
use pyo3::exceptions::{PyRuntimeError, PyValueError};
use pyo3::prelude::*;
use pyo3::types::{PyDict, PyList};
use std::path::PathBuf;

use crate::{integer, opt, threads_arg, with_threads};

/// Runs one validation problem of ``jeans validate`` (``free_fall``, ``evrard``,
/// ``polytrope``, ``bonnor_ebert``, ``jeans_stability``, ``rotating_collapse``,
/// ``sink_binary``, ``shu_collapse``, ``rotating_collapse_sinks``) with about ``n``
/// particles (None: the problem's own, that of docs/validation.md), ``bins`` levels of
/// individual time steps (None: the problem's own) and the viscosity switch
/// (``"constant"`` or ``"cullen_dehnen"``). With ``out_dir`` its figures are written there
/// as PNGs, the program's bytes. Returns a dict: ``checks`` (a list of dicts of ``name``,
/// ``value``, ``tolerance``, ``why``, ``passed``), ``summary`` (the paragraph of
/// docs/validation.md), ``figures`` (the paths written, or the file names).
#[pyfunction]
#[pyo3(
    signature = (problem, n=None, bins=None, viscosity_switch="constant", out_dir=None, threads=None),
    text_signature = "(problem, n=None, bins=None, viscosity_switch='constant', out_dir=None, threads=0)"
)]
pub fn validate<'py>(
    py: Python<'py>,
    problem: &str,
    n: Option<&Bound<'py, PyAny>>,
    bins: Option<&Bound<'py, PyAny>>,
    viscosity_switch: &str,
    out_dir: Option<PathBuf>,
    threads: Option<&Bound<'py, PyAny>>,
) -> PyResult<Bound<'py, PyDict>> {
    let names = || {
        Validation::ALL
            .iter()
            .map(|p| p.name())
            .collect::<Vec<_>>()
            .join(", ")
    };
    let p = Validation::from_name(problem).ok_or_else(|| {
        PyValueError::new_err(format!(
            "problem = {problem:?}: not a validation problem (one of {})",
            names()
        ))
    })?;
    let n = match opt(n, "n", integer)? {
        None => p.default_n(),
        Some(v) if v >= 1 => v as usize,
        Some(v) => return Err(PyValueError::new_err(format!("n = {v} must be >= 1"))),
    };
    let bins = match opt(bins, "bins", integer)? {
        None => p.default_bins(),
        Some(v) if (0..=MAX_BINS as i64).contains(&v) => v as u32,
        Some(v) => {
            return Err(PyValueError::new_err(format!(
                "bins = {v} must be 0 to {MAX_BINS}"
            )))
        }
    };
    let cullen_dehnen = match ViscositySwitch::from_name(viscosity_switch) {
        Some(s) => s == ViscositySwitch::CullenDehnen,
        None => {
            return Err(PyValueError::new_err(format!(
                "viscosity_switch = {viscosity_switch:?}: must be \"constant\" or \"cullen_dehnen\""
            )))
        }
    };
    let threads = threads_arg(threads)?;
    let method = Method {
        bins,
        cullen_dehnen,
    };
    let dir = out_dir.clone();
    let done = py
        .detach(|| {
            with_threads(threads, || {
                let o = validation::run(p, n, method, &())?;
                match &dir {
                    Some(d) => {
                        std::fs::create_dir_all(d).map_err(|e| {
                            format!("cannot create output folder {}: {e}", d.display())
                        })?;
                        let w = jeans_io::validate::write_figures(p, o, d)?;
                        let files = w.figures.iter().map(|f| f.display().to_string());
                        Ok::<_, String>((w.checks, w.summary, files.collect::<Vec<_>>()))
                    }
                    None => {
                        let files = o.figures.iter().map(|f| f.file().to_owned()).collect();
                        Ok((o.checks, o.summary, files))
                    }
                }
            })
        })
        .map_err(PyRuntimeError::new_err)?;
    let (all, summary, figures) = done.map_err(PyRuntimeError::new_err)?;
    let checks = PyList::empty(py);
    for c in &all {
        let d = PyDict::new(py);
        d.set_item("name", &c.name)?;
        d.set_item("value", c.value)?;
        d.set_item("tolerance", c.tolerance)?;
        d.set_item("why", &c.why)?;
        d.set_item("passed", c.passed())?;
        checks.append(d)?;
    }
    let out = PyDict::new(py);
    out.set_item("problem", p.name())?;
    out.set_item("n", n)?;
    out.set_item("checks", checks)?;
    out.set_item("summary", summary)?;
    out.set_item("figures", figures)?;
    Ok(out)
}

pub fn register(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add_function(wrap_pyfunction!(validate, m)?)
}
