//! `jeans validate`: the arguments, the progress bar and the printing. The problems (runs,
//! references, checks, the data of the figures) are `jeans::problems::validation`; the
//! figures and the table are drawn by `jeans_io::validate`. The exit status is non-zero if
//! any check fails.

use indicatif::ProgressBar;
use jeans::problems::validation::{self, Check, Method};
use jeans::problems::Validation;
use jeans::sim::Simulation;
use jeans_io::params::ViscositySwitch;
use jeans_io::validate::{table_markdown, write_figures};
use std::path::Path;
use std::sync::Mutex;

/// Runs `problem` (a name of [`Validation`] or `all`) with about `n` particles (each problem's
/// own default if None), writes the figures into `out_dir` and the table of checks to
/// `table` (default `out_dir/validation.md`), with `bins` levels of individual time steps
/// for every problem (each problem's own if None). Returns whether every check passed.
pub fn validate(
    problem: &str,
    n: Option<usize>,
    out_dir: &Path,
    table: Option<&Path>,
    threads: usize,
    (bins, viscosity_switch): (Option<u32>, &str),
) -> Result<bool, String> {
    let switch = match ViscositySwitch::from_name(viscosity_switch) {
        Some(s) => s == ViscositySwitch::CullenDehnen,
        None => {
            return Err(format!(
                "validate: --viscosity-switch {viscosity_switch:?}: must be \"constant\" or \"cullen_dehnen\""
            ))
        }
    };
    let chosen: Vec<Validation> = if problem == "all" {
        Validation::ALL.to_vec()
    } else if let Some(p) = Validation::from_name(problem) {
        vec![p]
    } else {
        let names: Vec<&str> = Validation::ALL.iter().map(|p| p.name()).collect();
        return Err(format!(
            "validate: unknown problem {problem:?} (one of {}, or all)",
            names.join(", ")
        ));
    };
    if n == Some(0) {
        return Err("validate: --n 0: need at least one particle".into());
    }
    std::fs::create_dir_all(out_dir)
        .map_err(|e| format!("cannot create output folder {}: {e}", out_dir.display()))?;
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(threads)
        .build()
        .map_err(|e| format!("cannot start {threads} threads: {e}"))?;
    let bar = Bar(Mutex::new(None));
    let mut outcomes = Vec::new();
    for p in chosen {
        // The options reach each problem as arguments: N, and the method.
        let n = n.unwrap_or(p.default_n());
        let method = Method {
            bins: bins.unwrap_or(p.default_bins()),
            cullen_dehnen: switch,
        };
        let o = pool.install(|| {
            let o = validation::run(p, n, method, &bar)?;
            write_figures(p, o, out_dir)
        })?;
        for c in &o.checks {
            println!(
                "{}: {}: {:.3e} (tolerance {:.1e}) {}",
                c.problem,
                c.name,
                c.value,
                c.tolerance,
                if c.passed() { "ok" } else { "FAILED" }
            );
        }
        outcomes.push(o);
    }
    let table_path = table
        .map(Path::to_path_buf)
        .unwrap_or_else(|| out_dir.join("validation.md"));
    // The command as a user types it (not the binary's path).
    let args: Vec<String> = std::env::args().skip(1).collect();
    let command = format!("jeans {}", args.join(" "));
    // Problems not run now keep their rows and sections from an existing table.
    let previous = std::fs::read_to_string(&table_path).unwrap_or_default();
    let md = table_markdown(&outcomes, &table_path, &command, &previous);
    if let Some(dir) = table_path.parent().filter(|d| !d.as_os_str().is_empty()) {
        std::fs::create_dir_all(dir)
            .map_err(|e| format!("cannot create folder {}: {e}", dir.display()))?;
    }
    std::fs::write(&table_path, md)
        .map_err(|e| format!("cannot write {}: {e}", table_path.display()))?;
    let failed: Vec<&Check> = outcomes
        .iter()
        .flat_map(|o| &o.checks)
        .filter(|c| !c.passed())
        .collect();
    println!(
        "validate: {} checks, {} failed; table {}",
        outcomes.iter().map(|o| o.checks.len()).sum::<usize>(),
        failed.len(),
        table_path.display()
    );
    Ok(failed.is_empty())
}

/// A progress bar over simulated time for each of a problem's simulations (hidden when
/// stderr is not a terminal).
struct Bar(Mutex<Option<ProgressBar>>);

impl validation::Progress for Bar {
    fn begin(&self, what: &str, t_end: f64) {
        let bar = crate::run::time_bar();
        bar.set_message(format!("{what}: t = 0 / {t_end:.4}"));
        *self.0.lock().unwrap() = Some(bar);
    }

    /// Simulated time, step and the ETA from simulated time per wall second.
    fn step(&self, what: &str, sim: &Simulation, t_end: f64, wall: f64) {
        if let Some(bar) = self.0.lock().unwrap().as_ref() {
            let eta = crate::run::eta_text(sim.time, t_end - sim.time, wall);
            bar.set_position(crate::run::bar_position(sim.time, t_end));
            bar.set_message(format!(
                "{what}: t = {:.4} / {t_end:.4}, step {}, ETA {eta}",
                sim.time, sim.step
            ));
        }
    }

    fn end(&self) {
        if let Some(bar) = self.0.lock().unwrap().take() {
            bar.finish_and_clear();
        }
    }
}
