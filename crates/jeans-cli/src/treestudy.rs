//! `jeans bench tree-study`: every tree builder on every model, at given N and opening
//! angles: build time, interactions per particle and the force error against the direct sum
//! (docs/tree-study.md). Rows are appended to a CSV; the error-versus-time figures are drawn
//! from the whole CSV, so separate runs (say N = 1e6 at one theta) add to the same study.
//!
//! Times are CPU times of the one thread that does the work (a one-thread pool, read from
//! /proc/thread-self/schedstat where Linux has it, else wall time), so that other load on a
//! shared machine inflates them less.

use jeans::boundary::Boundary;
use jeans::gravity::direct::direct_gravity_at;
use jeans::gravity::fmm::{fmm_gravity, GravityParams};
use jeans::ics::random::SplitMix64;
use jeans::ics::sphere::plummer;
use jeans::tree::{SplitRule, Tree};
use jeans_io::plot::{xy_figure, Curve, XyPanel, COLOURS, MORE_COLOURS};
use std::io::Write;
use std::path::{Path, PathBuf};
use std::time::Instant;

pub struct Study {
    pub ns: Vec<usize>,
    pub thetas: Vec<f64>,
    pub trees: Vec<String>,
    pub models: Vec<String>,
    /// Snapshot of the evolved collapse (model "collapse").
    pub collapse: Option<PathBuf>,
    pub sample: usize,
    pub leaf_size: usize,
    pub csv: PathBuf,
    /// Folder for the figures (`tree-study-MODEL-N.png`).
    pub figures: PathBuf,
}

const HEADER: &str = "model,n,tree,nodes,mean_leaf,depth,build_cpu_s,theta,fmm_cpu_s,m2l_pp,m2p_pp,p2p_pp,p50,p99,p999";

/// Softening of every model: far below the interparticle spacing, so that the errors are
/// those of the expansions.
const EPS: f64 = 1e-3;

/// CPU seconds this thread has run, or the wall clock where that is not available.
fn thread_seconds(wall0: Instant) -> f64 {
    std::fs::read_to_string("/proc/thread-self/schedstat")
        .ok()
        .and_then(|s| s.split_whitespace().next()?.parse::<f64>().ok())
        .map(|ns| ns * 1e-9)
        .unwrap_or_else(|| wall0.elapsed().as_secs_f64())
}

/// CPU seconds per call of `f` and its result: the thread's counter advances at scheduler
/// ticks (milliseconds), so short calls are repeated until 0.2 s have run.
fn timed<T>(w0: Instant, mut f: impl FnMut() -> T) -> (f64, T) {
    let c0 = thread_seconds(w0);
    let mut out = f();
    let mut calls = 1;
    while thread_seconds(w0) - c0 < 0.2 {
        out = f();
        calls += 1;
    }
    ((thread_seconds(w0) - c0) / calls as f64, out)
}

/// Positions and masses (total mass 1) of a model with about `n` particles.
fn model(
    name: &str,
    n: usize,
    collapse: Option<&Path>,
) -> Result<(Vec<[f64; 3]>, Vec<f64>), String> {
    match name {
        "plummer" => {
            let (pos, _, mass) = plummer(n, 1.0, 1.0, 100.0, 1);
            Ok((pos, mass))
        }
        // Four Plummer spheres of different core radii (as crates/jeans/tests/gravity.rs).
        "clumps" => {
            let centres = [
                [0.0, 0.0, 0.0],
                [3.0, 0.5, -1.0],
                [-2.0, 2.0, 1.5],
                [0.5, -3.0, 2.0],
            ];
            let mut pos = Vec::with_capacity(n);
            for (k, c) in centres.iter().enumerate() {
                let (p, _, _) = plummer(n / 4, 1.0, 0.1 + 0.1 * k as f64, 20.0, 2 + k as u64);
                pos.extend(p.iter().map(|x| [c[0] + x[0], c[1] + x[1], c[2] + x[2]]));
            }
            let m = vec![1.0 / pos.len() as f64; pos.len()];
            Ok((pos, m))
        }
        // The snapshot's particles: a random subset when n is smaller, else each particle
        // split into copies displaced by a Gaussian of width h/2 (its smoothing length).
        "collapse" => {
            let path = collapse.ok_or("model collapse needs --collapse SNAPSHOT")?;
            let snap = jeans_io::hdf5_snapshot::read_snapshot(path).map_err(|e| e.to_string())?;
            use jeans_io::hdf5_snapshot::DatasetValues;
            let (mut x0, mut h0) = (Vec::new(), Vec::new());
            for g in &snap.groups {
                let find = |nm: &str| g.datasets.iter().find(|d| d.name == nm).map(|d| &d.values);
                let Some(DatasetValues::F64x3(x)) = find("Coordinates") else {
                    return Err(format!("{}: no Coordinates", path.display()));
                };
                let h = match find("SmoothingLengths").or_else(|| find("SmoothingLength")) {
                    Some(DatasetValues::F64(h)) => h.clone(),
                    _ if n <= x.len() => vec![0.0; x.len()],
                    _ => {
                        return Err(format!(
                            "{}: splitting particles needs SmoothingLengths",
                            path.display()
                        ))
                    }
                };
                x0.extend_from_slice(x);
                h0.extend(h);
            }
            let n0 = x0.len();
            if n0 == 0 {
                return Err(format!("{}: no particles", path.display()));
            }
            let mut rng = SplitMix64::new(17);
            let mut perm: Vec<usize> = (0..n0).collect();
            for i in (1..n0).rev() {
                perm.swap(i, (rng.next_f64() * (i + 1) as f64) as usize % (i + 1));
            }
            let pos: Vec<[f64; 3]> = (0..n)
                .map(|k| {
                    let p = perm[k % n0];
                    if k < n0 {
                        x0[p]
                    } else {
                        let g = rng.gaussian3();
                        [0, 1, 2].map(|q| x0[p][q] + 0.5 * h0[p] * g[q])
                    }
                })
                .collect();
            Ok((pos, vec![1.0 / n as f64; n]))
        }
        _ => Err(format!(
            "--models {name}: unknown model (plummer, clumps, collapse)"
        )),
    }
}

fn depth(tree: &Tree) -> usize {
    let mut d = vec![0usize; tree.nodes.len()];
    for (i, nd) in tree.nodes.iter().enumerate() {
        if !nd.is_leaf() {
            d[i + 1] = d[i] + 1;
            d[nd.right as usize] = d[i] + 1;
        }
    }
    d.into_iter().max().unwrap_or(0)
}

pub fn run(s: &Study) -> Result<(), String> {
    let splits: Vec<SplitRule> = s
        .trees
        .iter()
        .map(|t| {
            SplitRule::from_name(t).ok_or_else(|| {
                format!(
                    "--trees {t}: unknown (one of {})",
                    SplitRule::NAMES.join(", ")
                )
            })
        })
        .collect::<Result<_, _>>()?;
    let new_file = !s.csv.exists();
    let mut csv = std::fs::OpenOptions::new()
        .create(true)
        .append(true)
        .open(&s.csv)
        .map_err(|e| format!("{}: {e}", s.csv.display()))?;
    if new_file {
        writeln!(csv, "{HEADER}").map_err(|e| e.to_string())?;
    }
    let one = rayon::ThreadPoolBuilder::new()
        .num_threads(1)
        .build()
        .map_err(|e| e.to_string())?;
    println!("{HEADER}");
    for m in &s.models {
        for &n_req in &s.ns {
            let (pos, mass) = model(m, n_req, s.collapse.as_deref())?;
            let n = pos.len();
            if n < 2 {
                return Err(format!("--n {n_req}: need at least 2 particles"));
            }
            let eps = vec![EPS; n];
            let targets: Vec<usize> = (0..n).step_by((n / s.sample.max(1)).max(1)).collect();
            let direct = direct_gravity_at(&targets, &pos, &mass, &eps, 1.0);
            for (split, tname) in splits.iter().zip(&s.trees) {
                one.install(|| -> Result<(), String> {
                    let w0 = Instant::now();
                    let build_once =
                        || Tree::build_with_masses(&pos, &mass, s.leaf_size, *split, Boundary::Open);
                    let (build, (tree, order)) = timed(w0, build_once);
                    let tpos: Vec<[f64; 3]> = order.iter().map(|&i| pos[i]).collect();
                    let tmass: Vec<f64> = order.iter().map(|&i| mass[i]).collect();
                    let mut at = vec![0usize; n];
                    for (t, &i) in order.iter().enumerate() {
                        at[i] = t;
                    }
                    let leaves = tree.leaves.len();
                    let dep = depth(&tree);
                    for &theta in &s.thetas {
                        // The tree's own leaves, so that the builders are compared as built.
                        let params = GravityParams {
                            theta,
                            leaf_size: 0,
                            ..GravityParams::default()
                        };
                        let (fmm, f) = timed(w0, || fmm_gravity(&tree, &tpos, &tmass, &eps, &params));
                        let f = f?;
                        let mut e: Vec<f64> = targets
                            .iter()
                            .enumerate()
                            .map(|(k, &i)| {
                                let (a, b) = (f.acc[at[i]], direct.acc[k]);
                                let d2: f64 = (0..3).map(|q| (a[q] - b[q]).powi(2)).sum();
                                let b2: f64 = (0..3).map(|q| b[q].powi(2)).sum();
                                (d2 / b2).sqrt()
                            })
                            .collect();
                        e.sort_by(f64::total_cmp);
                        let q = |x: f64| e[((e.len() - 1) as f64 * x).round() as usize];
                        let row = format!(
                            "{m},{n},{tname},{},{:.2},{dep},{build:.4},{theta},{fmm:.4},{:.2},{:.2},{:.2},{:.3e},{:.3e},{:.3e}",
                            tree.nodes.len(),
                            n as f64 / leaves as f64,
                            f.m2l as f64 / n as f64,
                            f.m2p as f64 / n as f64,
                            f.p2p_pairs as f64 / n as f64,
                            q(0.5),
                            q(0.99),
                            q(0.999)
                        );
                        println!("{row}");
                        writeln!(csv, "{row}").map_err(|e| e.to_string())?;
                    }
                    Ok(())
                })?;
            }
        }
    }
    drop(csv);
    figures(&s.csv, &s.figures)
}

struct Row {
    model: String,
    n: usize,
    tree: String,
    build: f64,
    theta: f64,
    fmm: f64,
    p99: f64,
}

/// One figure per (model, N) of the CSV with more than one theta: log10 of the 99th
/// percentile error against the FMM's CPU time per particle, and against build + FMM.
pub fn figures(csv: &Path, dir: &Path) -> Result<(), String> {
    let text = std::fs::read_to_string(csv).map_err(|e| format!("{}: {e}", csv.display()))?;
    let mut rows = Vec::new();
    for (l, line) in text.lines().enumerate().skip(1) {
        let f: Vec<&str> = line.split(',').collect();
        let num = |k: usize| -> Result<f64, String> {
            f.get(k)
                .and_then(|v| v.parse().ok())
                .ok_or_else(|| format!("{}: line {}: bad field {k}", csv.display(), l + 1))
        };
        rows.push(Row {
            model: f[0].to_owned(),
            n: num(1)? as usize,
            tree: f.get(2).unwrap_or(&"").to_string(),
            build: num(6)?,
            theta: num(7)?,
            fmm: num(8)?,
            p99: num(13)?,
        });
    }
    // The last measurement of each (model, n, tree, theta) counts (reruns replace).
    let mut keyed: Vec<&Row> = Vec::new();
    for r in rows.iter().rev() {
        if !keyed
            .iter()
            .any(|k| k.model == r.model && k.n == r.n && k.tree == r.tree && k.theta == r.theta)
        {
            keyed.push(r);
        }
    }
    let mut groups: Vec<(String, usize)> = keyed.iter().map(|r| (r.model.clone(), r.n)).collect();
    groups.sort();
    groups.dedup();
    let colours: Vec<_> = COLOURS.iter().chain(MORE_COLOURS.iter()).copied().collect();
    for (model, n) in groups {
        let mut trees: Vec<&str> = Vec::new();
        for name in SplitRule::NAMES {
            if keyed
                .iter()
                .filter(|r| r.model == model && r.n == n && r.tree == name)
                .count()
                > 1
            {
                trees.push(name);
            }
        }
        if trees.is_empty() {
            continue;
        }
        let curves = |total: bool| -> Vec<Curve> {
            trees
                .iter()
                .enumerate()
                .map(|(k, &t)| {
                    let mut pts: Vec<&&Row> = keyed
                        .iter()
                        .filter(|r| r.model == model && r.n == n && r.tree == t)
                        .collect();
                    pts.sort_by(|a, b| a.theta.total_cmp(&b.theta));
                    Curve {
                        name: t,
                        colour: colours[k % colours.len()],
                        points: pts
                            .iter()
                            .map(|r| {
                                let us = 1e6 / n as f64;
                                let x = if total { r.fmm + r.build } else { r.fmm };
                                (x * us, r.p99.log10())
                            })
                            .collect(),
                    }
                })
                .collect()
        };
        let title = format!("{model}, N = {n}: 99th percentile force error vs CPU time (p = 5, one point per theta)");
        let c = xy_figure(
            &title,
            &[
                XyPanel {
                    xlabel: "FMM CPU time per particle [us]",
                    ylabel: "log10 99th percentile error",
                    curves: curves(false),
                },
                XyPanel {
                    xlabel: "tree build + FMM CPU time per particle [us]",
                    ylabel: "log10 99th percentile error",
                    curves: curves(true),
                },
            ],
        );
        let out = dir.join(format!("tree-study-{model}-{n}.png"));
        c.write_png(&out)?;
        println!("wrote {}", out.display());
    }
    Ok(())
}
