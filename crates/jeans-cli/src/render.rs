//! `jeans render`, `jeans plot`, `jeans info` and the pictures every run leaves behind; the
//! work is in jeans_io::{render, plot, info}.

use jeans_io::render::{Quantity, RenderOptions};
use std::path::Path;

/// Checks the options of `jeans render` and draws the picture.
pub fn render(
    snapshot: &Path,
    output: &Path,
    quantity: &str,
    axis: &str,
    width: Option<f64>,
    resolution: usize,
    centre: Option<&[f64]>,
    mu: f64,
    range: Option<&[f64]>,
    threads: usize,
) -> Result<(), String> {
    let quantity = Quantity::from_name(quantity).ok_or_else(|| {
        format!("--quantity {quantity:?}: expected column_density, density_slice or temperature")
    })?;
    let axis = ["x", "y", "z"]
        .iter()
        .position(|a| *a == axis)
        .ok_or_else(|| format!("--axis {axis:?}: expected x, y or z"))?;
    if let Some(w) = width {
        if !(w.is_finite() && w > 0.0) {
            return Err(format!("--width {w}: must be finite and > 0"));
        }
    }
    if !(1..=16384).contains(&resolution) {
        return Err(format!("--resolution {resolution}: must be 1 to 16384"));
    }
    let centre = match centre {
        None => None,
        Some(&[x, y, z]) if [x, y, z].iter().all(|v| v.is_finite()) => Some([x, y, z]),
        Some(c) => {
            return Err(format!(
                "--centre {c:?}: expected three finite numbers X,Y,Z"
            ))
        }
    };
    if !(mu.is_finite() && mu > 0.0) {
        return Err(format!("--mu {mu}: must be finite and > 0"));
    }
    let range = match range {
        None => None,
        Some(&[a, b]) if a > 0.0 && b > a && b.is_finite() => Some((a, b)),
        Some(r) => {
            return Err(format!(
                "--range {r:?}: expected MIN,MAX with 0 < MIN < MAX"
            ))
        }
    };
    let opts = RenderOptions {
        quantity,
        axis,
        centre,
        width,
        resolution,
        mu,
        range,
    };
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(threads)
        .build()
        .map_err(|e| format!("cannot start {threads} threads: {e}"))?;
    pool.install(|| jeans_io::render::render_file(snapshot, output, &opts))
}

pub fn plot(log: &Path, output: &Path) -> Result<(), String> {
    jeans_io::plot::plot_file(log, output)
}

pub fn info(snapshot: &Path) -> Result<(), String> {
    print!("{}", jeans_io::info::summary(snapshot)?);
    Ok(())
}

/// The pictures every run leaves in its folder: `render_final.png` (column density of the
/// last snapshot along z) and `energy.png` (the budget from log.csv). A failure to draw
/// is a warning: the run itself succeeded.
pub fn after_run(out_dir: &Path, last_snapshot: Option<&Path>) {
    let warn = |what: &str, r: Result<(), String>| {
        if let Err(e) = r {
            eprintln!("jeans: warning: could not draw {what}: {e}");
        }
    };
    if let Some(snap) = last_snapshot {
        let opts = RenderOptions {
            quantity: Quantity::ColumnDensity,
            axis: 2,
            centre: None,
            width: None,
            resolution: 512,
            mu: 2.33,
            range: None,
        };
        warn(
            "render_final.png",
            jeans_io::render::render_file(snap, &out_dir.join("render_final.png"), &opts),
        );
    }
    warn(
        "energy.png",
        jeans_io::plot::plot_file(&out_dir.join("log.csv"), &out_dir.join("energy.png")),
    );
}
