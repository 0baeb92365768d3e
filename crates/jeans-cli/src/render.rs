//! `jeans render`, `jeans plot`, `jeans info` and the pictures every run leaves behind; the
//! work is in jeans_io::{render, plot, info}.

use jeans_io::render::{Quantity, RenderOptions, DEFAULT_MASS_FRACTION};
use std::path::{Path, PathBuf};

/// What `jeans render` shows and where: its options as given.
pub struct Window<'a> {
    pub quantity: &'a str,
    pub axis: &'a str,
    pub width: Option<f64>,
    pub mass_fraction: f64,
    pub resolution: usize,
    pub centre: Option<&'a [f64]>,
}

/// The snapshots named on the command line: files as given, a folder as its `*.hdf5` files
/// in name order (snapshot_0000.hdf5, ...). `None` for a single file: a still picture.
fn animation_frames(inputs: &[PathBuf]) -> Result<Option<Vec<PathBuf>>, String> {
    if let [one] = inputs {
        if !one.is_dir() {
            return Ok(None);
        }
    }
    let mut out = Vec::new();
    for p in inputs {
        if p.is_dir() {
            let mut files: Vec<PathBuf> = std::fs::read_dir(p)
                .map_err(|e| format!("cannot read the folder {}: {e}", p.display()))?
                .filter_map(|e| e.ok().map(|e| e.path()))
                .filter(|f| f.extension().is_some_and(|x| x == "hdf5") && f.is_file())
                .collect();
            files.sort();
            if files.is_empty() {
                return Err(format!(
                    "{}: no snapshots (*.hdf5) in this folder",
                    p.display()
                ));
            }
            out.extend(files);
        } else {
            out.push(p.clone());
        }
    }
    Ok(Some(out))
}

/// Checks the options of `jeans render` and draws the picture, or the animation of several
/// snapshots (with a progress bar on a terminal).
pub fn render(
    snapshots: &[PathBuf],
    output: &Path,
    win: Window,
    mu: f64,
    range: Option<&[f64]>,
    fps: f64,
    threads: usize,
) -> Result<(), String> {
    let Window {
        quantity,
        axis,
        width,
        mass_fraction,
        resolution,
        centre,
    } = win;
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
    if !(mass_fraction > 0.0 && mass_fraction <= 1.0) {
        return Err(format!(
            "--mass-fraction {mass_fraction}: must be in (0, 1]"
        ));
    }
    if !(fps.is_finite() && fps > 0.0 && fps <= 1000.0) {
        return Err(format!("--fps {fps}: must be in (0, 1000]"));
    }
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
        mass_fraction,
    };
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(threads)
        .build()
        .map_err(|e| format!("cannot start {threads} threads: {e}"))?;
    let Some(frames) = animation_frames(snapshots)? else {
        return pool.install(|| jeans_io::render::render_file(&snapshots[0], output, &opts));
    };
    if output
        .extension()
        .is_some_and(|x| !x.eq_ignore_ascii_case("png"))
    {
        return Err(format!(
            "-o {}: an animation is written as an animated PNG: name it .png",
            output.display()
        ));
    }
    // Two passes (maps, then pictures in the common colour range).
    let bar = indicatif::ProgressBar::new(2 * frames.len() as u64);
    bar.set_style(
        indicatif::ProgressStyle::with_template("rendering {bar:40} {pos}/{len} ({eta} left)")
            .map_err(|e| e.to_string())?,
    );
    let n = pool.install(|| {
        jeans_io::render::render_animation(&frames, output, &opts, fps, &|k| bar.set_position(k))
    });
    bar.finish_and_clear();
    eprintln!("jeans: {}: {} frames", output.display(), n?);
    Ok(())
}

pub fn plot(log: &Path, output: &Path) -> Result<(), String> {
    jeans_io::plot::plot_file(log, output)
}

pub fn info(snapshot: &Path) -> Result<(), String> {
    print!("{}", jeans_io::info::summary(snapshot)?);
    Ok(())
}

/// The pictures every run leaves in its folder: `render_final.png` (column density of the
/// last snapshot along z), `energy.png` (the budget from log.csv) and, for a run with sinks,
/// `sinks.png` (from sinks.csv). A failure to draw is a warning: the run itself succeeded.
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
            mass_fraction: DEFAULT_MASS_FRACTION,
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
    // A run with sinks: their masses, rates and mass function, once a row is written.
    let sinks = out_dir.join(crate::sinklog::SINKS_CSV);
    if std::fs::read_to_string(&sinks).is_ok_and(|t| t.lines().nth(1).is_some()) {
        warn(
            "sinks.png",
            jeans_io::plot::plot_file(&sinks, &out_dir.join("sinks.png")),
        );
    }
}
