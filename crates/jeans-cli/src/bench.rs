//! `jeans bench sph`: wall and CPU time of full SPH steps; `jeans bench gravity`, `sinks`
//! and the FMM error table. Under mpirun (`--features mpi`) `sph` and `gravity` share the
//! work among the ranks as a run does and report the exchange's bytes and the balance.

use crate::ranks::World;
use jeans::boundary::Boundary;
use jeans::distributed::Rank;
use jeans::domain::{Communicator, DomainStats, Domains, ThreadRanks};
use jeans::hydro::ViscosityParams;
use jeans::hydro::{DensityParams, EquationOfState};
use jeans::ics::lattice::uniform_box;
use jeans::ics::random::SplitMix64;
use jeans::integrate::timestep::TimestepParams;
use jeans::kernel::CubicSpline;
use jeans::kernel::KernelKind;
use jeans::sim::{Simulation, SphConfig, StageTimes};
use jeans::Particles;
use std::time::Instant;

/// `println!` on rank 0 only.
macro_rules! say {
    ($($arg:tt)*) => {
        if crate::ranks::is_root() {
            println!($($arg)*);
        }
    };
}

/// What the ranks' exchanges cost over `steps` passes of `n` particles: bytes sent per
/// particle and pass (all ranks together), and the balance, max over mean, of the ranks'
/// compute times and of `work` (a count each rank reports). One line; empty alone.
fn ranks_line(
    d: Option<&Domains>,
    stats: DomainStats,
    n: usize,
    steps: usize,
    work: f64,
) -> String {
    let Some(d) = d else {
        return String::new();
    };
    let all = d.gather_small(&[
        stats.bytes_sent as f64,
        stats.compute.as_secs_f64(),
        stats.exchange.as_secs_f64(),
        work,
    ]);
    let sum = |k: usize| all.iter().map(|v| v[k]).sum::<f64>();
    let max = |k: usize| all.iter().map(|v| v[k]).fold(0.0, f64::max);
    let balance = |k: usize| max(k) / (sum(k) / all.len() as f64).max(1e-300);
    format!(
        "; {} ranks: {:.1} bytes sent per particle per step, imbalance (max/mean) of compute time {:.3} and of work {:.3} (all ranks' work {:.1} per particle per step), exchange {:.3} us/particle/step on the slowest rank",
        all.len(),
        sum(0) / (n * steps.max(1)) as f64,
        balance(1),
        balance(3),
        sum(3) / (n * steps.max(1)) as f64,
        max(2) * 1e6 / (n * steps.max(1)) as f64
    )
}

pub fn sph(
    n: usize,
    steps: usize,
    kernel: &str,
    eta: f64,
    threads: &[usize],
    world: &World,
) -> Result<(), String> {
    let kernel = KernelKind::from_name(kernel)
        .ok_or_else(|| format!("--kernel {kernel}: unknown kernel"))?;
    let n_side = ((n as f64).cbrt().round() as usize).max(4);
    let n = n_side.pow(3);
    say!("bench sph: {n} particles ({n_side}^3 periodic lattice, 0.1-spacing random displacements, isothermal, random velocities 0.1 c_s), kernel {}, eta {eta}, {steps} steps", kernel.name());
    let mut first: Option<f64> = None;
    for &t in threads {
        let pool = rayon::ThreadPoolBuilder::new()
            .num_threads(t)
            .build()
            .map_err(|e| e.to_string())?;
        let (wall, cpu, stages, ngb, fastest, ranks) = pool.install(|| -> Result<_, String> {
            let (mut p, boundary) = uniform_box(n_side, 1.0, 1.0, 0.1, 7, eta);
            let mut rng = SplitMix64::new(8);
            for v in p.vel.iter_mut() {
                let g = rng.gaussian3();
                *v = [0.1 * g[0], 0.1 * g[1], 0.1 * g[2]];
            }
            let config = SphConfig {
                kernel,
                eos: EquationOfState::Isothermal { sound_speed: 1.0 },
                density: DensityParams {
                    eta,
                    ..Default::default()
                },
                ..SphConfig::default()
            };
            let mut sim = Simulation::new(p, boundary, config, TimestepParams::default(), 0.0)
                .map_err(|e| e.to_string())?;
            sim.domains = world.domains();
            sim.step(f64::INFINITY).map_err(|e| e.to_string())?;
            sim.timers = StageTimes::default();
            if let Some(d) = sim.domains.as_mut() {
                d.stats = DomainStats::default();
            }
            let (t0, c0) = (Instant::now(), process_cpu_seconds());
            // The fastest step and its stages: on a shared machine the figure least
            // inflated by other load.
            let mut fastest: Option<(f64, StageTimes)> = None;
            for _ in 0..steps {
                let (ts, before) = (Instant::now(), sim.timers);
                sim.step(f64::INFINITY).map_err(|e| e.to_string())?;
                let (dt, after) = (ts.elapsed().as_secs_f64(), sim.timers);
                if fastest.is_none_or(|(f, _)| dt < f) {
                    fastest = Some((dt, after - before));
                }
            }
            let cpu = process_cpu_seconds().zip(c0).map(|(c1, c0)| c1 - c0);
            let wall = t0.elapsed().as_secs_f64();
            let d = sim.domains.as_ref();
            // Work: the neighbour sums of this rank's share (the split's measure), per step.
            let work = d.map_or(0.0, |d| {
                let ranges = d.split(&sim.tree, &sim.particles.n_neighbours, None);
                let per_step: f64 = ranges[d.rank()]
                    .clone()
                    .map(|i| sim.particles.n_neighbours[i] as f64)
                    .sum();
                per_step * steps as f64
            });
            let ranks = ranks_line(d, d.map(|d| d.stats).unwrap_or_default(), n, steps, work);
            Ok((wall, cpu, sim.timers, sim.last_density, fastest, ranks))
        })?;
        let per = |d: std::time::Duration| d.as_secs_f64() * 1e6 / (n * steps) as f64;
        let wall_us = wall * 1e6 / (n * steps) as f64;
        // Measured CPU time where the OS reports it (on a shared machine wall x threads
        // counts the time other processes hold the cores).
        let cpu_us = cpu.map_or(wall_us * t as f64, |c| c * 1e6 / (n * steps) as f64);
        let speedup = first.map(|w1| w1 / wall).unwrap_or(1.0);
        if first.is_none() {
            first = Some(wall);
        }
        say!(
            "threads {t}: {wall_us:.3} us wall/particle/step, {cpu_us:.3} us CPU/particle/step (stages in us wall: tree {:.3}, density {:.3}, force {:.3}, leapfrog {:.3}); mean neighbours {:.1}, h trials per particle {:.2}; speed-up vs first {speedup:.2}{ranks}",
            per(stages.tree),
            per(stages.density),
            per(stages.force),
            per(stages.integrate),
            ngb.mean_neighbours,
            ngb.mean_iterations
        );
        if let (Some((dt, d)), true) = (fastest, steps > 1) {
            let one = |d: std::time::Duration| d.as_secs_f64() * 1e6 / n as f64;
            say!(
                "threads {t}: fastest of {steps} steps {:.3} us wall/particle (tree {:.3}, density {:.3}, force {:.3}, leapfrog {:.3})",
                dt * 1e6 / n as f64,
                one(d.tree),
                one(d.density),
                one(d.force),
                one(d.integrate)
            );
        }
    }
    Ok(())
}

/// The distributed SPH passes on `world`'s ranks (or `ranks` thread ranks without mpirun):
/// the bench sph box, each rank starting from its share of the particles in input order.
pub fn halo(n: usize, ranks: usize, threads: usize, world: &World) -> Result<(), String> {
    let n_side = ((n as f64).cbrt().round() as usize).max(4);
    let (mut p, boundary) = uniform_box(n_side, 1.0, 1.0, 0.1, 7, 1.2);
    let mut rng = SplitMix64::new(8);
    for v in p.vel.iter_mut() {
        let g = rng.gaussian3();
        *v = [0.1 * g[0], 0.1 * g[1], 0.1 * g[2]];
    }
    let n = p.len();
    // A pool per rank: ranks as threads wait for each other inside their pools.
    let run = |comm: &dyn Communicator| -> Result<HaloRun, String> {
        rayon::ThreadPoolBuilder::new()
            .num_threads(threads.max(1))
            .build()
            .map_err(|e| e.to_string())?
            .install(|| halo_rank(comm, &p, boundary))
    };
    let results: Vec<HaloRun> = match &world.comm {
        Some(c) => vec![run(c.as_ref())?],
        None => ThreadRanks::run(ranks.max(1), |c| run(c))
            .into_iter()
            .collect::<Result<Vec<_>, String>>()?,
    };
    let r = &results[0];
    let size = r.size;
    say!("bench halo: {n} particles ({n_side}^3 periodic lattice as bench sph), cubic spline, {size} ranks x {threads} threads; each rank holds its particles and a halo");
    let per = |b: f64| b / (n as f64);
    say!(
        "build {:.3}, density {:.3}, forces {:.3} us wall/particle (slowest rank); halo particles per particle {:.3} (density) {:.3} (forces); bytes sent per particle {:.1} (density) {:.1} (forces), replicated form {}; asks {}; the same bits as one process: {}",
        r.wall[0] * 1e6 / n as f64,
        r.wall[1] * 1e6 / n as f64,
        r.wall[2] * 1e6 / n as f64,
        per(r.totals[0]),
        per(r.totals[1]),
        per(r.totals[2]),
        per(r.totals[3]),
        88 * (size - 1),
        r.asks,
        if r.same { "yes" } else { "NO" }
    );
    if results.iter().any(|r| !r.same) {
        return Err("the distributed passes differ from one process".into());
    }
    Ok(())
}

/// What one rank reports of [`halo`]: every rank's totals, the slowest wall times.
struct HaloRun {
    size: usize,
    /// Halo particles (density, forces), bytes sent (density, forces), all ranks.
    totals: [f64; 4],
    /// The slowest rank's build, density and force times.
    wall: [f64; 3],
    asks: u64,
    same: bool,
}

fn halo_rank(
    comm: &dyn Communicator,
    p: &Particles,
    boundary: Boundary,
) -> Result<HaloRun, String> {
    let (me, size, n) = (comm.rank(), comm.size(), p.len());
    let slots: Vec<std::ops::Range<usize>> = (0..size)
        .map(|r| r * n / size..(r + 1) * n / size)
        .collect();
    let mut mine = Vec::new();
    for i in slots[me].clone() {
        p.pack(i, &mut mine);
    }
    let mine = Particles::from_packed(&mine);
    let eos = EquationOfState::Isothermal { sound_speed: 1.0 };
    let visc = ViscosityParams::default();
    let params = DensityParams::default();
    let t = Instant::now();
    let mut rank = Rank::build(comm, &slots, &mine, boundary);
    let build = t.elapsed().as_secs_f64();
    let t = Instant::now();
    rank.density::<CubicSpline>(&params, None)?;
    let density = t.elapsed().as_secs_f64();
    let d = rank.stats();
    jeans::hydro::apply_eos(&mut rank.own, &eos);
    let t = Instant::now();
    rank.forces::<CubicSpline>(Some(&visc), None)?;
    let forces = t.elapsed().as_secs_f64();
    let f = rank.stats();
    // Every rank's results in slot order, against one process's (each rank computes it:
    // a check, not part of the timing).
    let own = &rank.own;
    let mut mine = Vec::new();
    for i in 0..own.len() {
        mine.push(rank.tip.slots[me].start as f64 + i as f64);
        mine.extend([
            own.h[i],
            own.rho[i],
            own.acc[i][0],
            own.acc[i][1],
            own.acc[i][2],
        ]);
        mine.extend([own.du_dt[i], own.v_sig[i]]);
    }
    let all = comm.all_gather(&mine);
    // The check on rank 0 alone; its verdict travels with the figures below.
    let same = me != 0 || {
        let (mut tree, order) = jeans::tree::Tree::build(
            &p.pos,
            jeans::tree::DEFAULT_LEAF_SIZE,
            jeans::tree::SplitRule::Midpoint,
            boundary,
        );
        let mut one = p.clone();
        one.permute(&order);
        jeans::hydro::density::compute_density_counted::<CubicSpline>(
            &tree, &mut one, &params, None, None,
        );
        jeans::hydro::apply_eos(&mut one, &eos);
        tree.update_h_max(&one.h);
        jeans::hydro::compute_hydro_forces::<CubicSpline>(&tree, &mut one, Some(&visc), None);
        all.len() == 8 * n
            && all.chunks(8).all(|c| {
                let s = c[0] as usize;
                let a = one.acc[s];
                let want = [
                    one.h[s],
                    one.rho[s],
                    a[0],
                    a[1],
                    a[2],
                    one.du_dt[s],
                    one.v_sig[s],
                ];
                c[1..]
                    .iter()
                    .zip(want)
                    .all(|(x, y)| x.to_bits() == y.to_bits())
            })
    };
    let mine = [
        d.halo as f64,
        (f.halo - d.halo) as f64,
        d.bytes_sent as f64,
        (f.bytes_sent - d.bytes_sent) as f64,
        build,
        density,
        forces,
        f.asks as f64,
        same as u8 as f64,
    ];
    let all = comm.all_gather(&mine);
    let sum = |k: usize| all.chunks(9).map(|v| v[k]).sum::<f64>();
    let max = |k: usize| all.chunks(9).map(|v| v[k]).fold(0.0, f64::max);
    Ok(HaloRun {
        size,
        totals: [sum(0), sum(1), sum(2), sum(3)],
        wall: [max(4), max(5), max(6)],
        asks: max(7) as u64,
        same: all.chunks(9).all(|v| v[8] != 0.0),
    })
}

/// `jeans bench gravity --distributed`: the FMM on ranks that hold the particles in parts
/// (gravity's locally essential tree), on the Plummer sphere of [`gravity`]. Times the
/// tree's build and the solve (the minimum of `repeat`, the slowest rank), reports the halo
/// (particles, nodes, bytes per particle) and the load imbalance (the slowest rank's solve
/// over the mean), and checks every particle's bits against one process. Under mpirun on
/// its ranks, otherwise on `ranks` threads-as-ranks.
pub fn gravity_parts(
    n: usize,
    params: jeans::gravity::fmm::GravityParams,
    ranks: usize,
    threads: usize,
    repeat: usize,
    world: &World,
) -> Result<(), String> {
    if n < 2 {
        return Err(format!("--n {n}: need at least 2 particles"));
    }
    let (pos, _, mass) = jeans::ics::sphere::plummer(n, 1.0, 1.0, 100.0, 1);
    let eps = vec![1e-3; n];
    let run = |comm: &dyn Communicator| -> Result<PartsRun, String> {
        rayon::ThreadPoolBuilder::new()
            .num_threads(threads.max(1))
            .build()
            .map_err(|e| e.to_string())?
            .install(|| gravity_parts_rank(comm, &pos, &mass, &eps, &params, repeat))
    };
    let results: Vec<PartsRun> = match &world.comm {
        Some(c) => vec![run(c.as_ref())?],
        None => ThreadRanks::run(ranks.max(1), |c| run(c))
            .into_iter()
            .collect::<Result<Vec<_>, String>>()?,
    };
    let r = &results[0];
    let per = |v: f64| v / n as f64;
    say!(
        "bench gravity --distributed: Plummer sphere, N = {n}, eps = 1e-3, {} ranks x {threads} threads, {params:?}",
        r.size
    );
    say!(
        "build {:.3} us/particle, solve {:.4} s (slowest rank, min of {repeat}), load imbalance {:.3} (the slowest rank's walk over the mean); per particle: halo particles {:.3}, halo nodes {:.3}, bytes sent {:.1}; the same bits as one process: {}",
        r.build * 1e6 / n as f64,
        r.solve,
        r.imbalance,
        per(r.totals[0]),
        per(r.totals[1]),
        per(r.totals[2]),
        if r.same { "yes" } else { "NO" }
    );
    if results.iter().any(|r| !r.same) {
        return Err("the distributed FMM differs from one process".into());
    }
    Ok(())
}

/// What one rank reports of [`gravity_parts`].
struct PartsRun {
    size: usize,
    /// Halo particles, halo nodes, bytes sent: all ranks.
    totals: [f64; 3],
    /// The slowest rank's build and solve.
    build: f64,
    solve: f64,
    imbalance: f64,
    same: bool,
}

fn gravity_parts_rank(
    comm: &dyn Communicator,
    pos: &[[f64; 3]],
    mass: &[f64],
    eps: &[f64],
    params: &jeans::gravity::fmm::GravityParams,
    repeat: usize,
) -> Result<PartsRun, String> {
    use jeans::gravity::fmm::{fmm_gravity, fmm_gravity_in_parts};
    use jeans::tree::distributed::{build_midpoint_in_parts, Part};
    let (me, size, n) = (comm.rank(), comm.size(), pos.len());
    let slots = jeans::domain::even_slots(n, size);
    let r = slots[me].clone();
    let part = Part {
        x: std::array::from_fn(|k| pos[r.clone()].iter().map(|x| x[k]).collect()),
        idx: r.clone().map(|i| i as u32).collect(),
    };
    let t = Instant::now();
    let tip = build_midpoint_in_parts(
        comm,
        &slots,
        part,
        jeans::tree::DEFAULT_LEAF_SIZE,
        Some(jeans::hydro::density::GROUP_SIZE),
    );
    let build = t.elapsed().as_secs_f64();
    // Masses and softenings follow the particles (from the input by index here).
    let idx: Vec<usize> = tip.part.idx.iter().map(|&i| i as usize).collect();
    let p: Vec<[f64; 3]> = idx.iter().map(|&i| pos[i]).collect();
    let m: Vec<f64> = idx.iter().map(|&i| mass[i]).collect();
    let e: Vec<f64> = idx.iter().map(|&i| eps[i]).collect();
    let (mut best, mut walk) = (f64::INFINITY, f64::INFINITY);
    let mut out = None;
    for _ in 0..repeat.max(1) {
        let t = Instant::now();
        let o = fmm_gravity_in_parts(comm, &tip, &p, &m, &e, params, None)?;
        best = best.min(t.elapsed().as_secs_f64());
        walk = walk.min(o.walk_seconds);
        out = Some(o);
    }
    let out = out.expect("one solve at least");
    let start = tip.slots[me].start;
    let mut mine = Vec::with_capacity(5 * p.len());
    for i in 0..p.len() {
        mine.push((start + i) as f64);
        mine.extend(out.acc[i]);
        mine.push(out.pot[i]);
    }
    let all = comm.all_gather(&mine);
    // The check on rank 0 alone; its verdict travels with the figures below.
    let same = me != 0 || {
        let (tree, order) = jeans::tree::Tree::build(
            pos,
            jeans::tree::DEFAULT_LEAF_SIZE,
            jeans::tree::SplitRule::Midpoint,
            Boundary::Open,
        );
        let sorted = |v: &[f64]| order.iter().map(|&i| v[i]).collect::<Vec<f64>>();
        let p1: Vec<[f64; 3]> = order.iter().map(|&i| pos[i]).collect();
        let one = fmm_gravity(&tree, &p1, &sorted(mass), &sorted(eps), params)?;
        all.len() == 5 * n
            && all.chunks(5).all(|c| {
                let s = c[0] as usize;
                let want = [one.acc[s][0], one.acc[s][1], one.acc[s][2], one.pot[s]];
                c[1..]
                    .iter()
                    .zip(want)
                    .all(|(x, y)| x.to_bits() == y.to_bits())
            })
    };
    let mine = [
        out.halo as f64,
        out.nodes as f64,
        out.bytes_sent as f64,
        build,
        best,
        walk,
        same as u8 as f64,
    ];
    let all = comm.all_gather(&mine);
    let col = |k: usize| all.chunks(7).map(move |v| v[k]);
    Ok(PartsRun {
        size,
        totals: [col(0).sum(), col(1).sum(), col(2).sum()],
        build: col(3).fold(0.0, f64::max),
        solve: col(4).fold(0.0, f64::max),
        imbalance: col(5).fold(0.0, f64::max) / (col(5).sum::<f64>() / size as f64),
        same: col(6).all(|v| v != 0.0),
    })
}

pub fn gravity(
    n: usize,
    leaf_size: usize,
    tree_name: &str,
    params: jeans::gravity::fmm::GravityParams,
    sample: usize,
    threads: &[usize],
    repeat: usize,
    world: &World,
) -> Result<(), String> {
    use jeans::boundary::Boundary;
    use jeans::gravity::direct::direct_gravity_at;
    use jeans::tree::{SplitRule, Tree};
    if n < 2 {
        return Err(format!("--n {n}: need at least 2 particles"));
    }
    let split = SplitRule::from_name(tree_name).ok_or_else(|| {
        format!(
            "--tree {tree_name}: unknown tree builder (one of {})",
            SplitRule::NAMES.join(", ")
        )
    })?;
    let (pos, _, mass) = jeans::ics::sphere::plummer(n, 1.0, 1.0, 100.0, 1);
    let eps = vec![1e-3; n];
    let mut domains = world.domains();
    say!(
        "bench gravity: Plummer sphere, N = {n}, eps = 1e-3, {tree_name} tree, leaves of {leaf_size}, {params:?}"
    );
    let mut first: Option<f64> = None;
    let mut checked = false;
    for &t in threads {
        let pool = rayon::ThreadPoolBuilder::new()
            .num_threads(t)
            .build()
            .map_err(|e| e.to_string())?;
        pool.install(|| -> Result<(), String> {
            // Each measurement `repeat` times in turn; the minimum is the figure least
            // inflated by other load on a shared machine.
            let (mut t_tree, mut t_retree, mut t_force, mut c_force) =
                (Vec::new(), Vec::new(), Vec::new(), Vec::new());
            let mut last = None;
            if let Some(d) = domains.as_mut() {
                d.stats = DomainStats::default();
            }
            let mut work = 0.0;
            // A tree over (pos, mass), the particles permuted into its order, and the time.
            let build = |pos: &[[f64; 3]], mass: &[f64]| {
                let t0 = Instant::now();
                let (tree, order) =
                    Tree::build_with_masses(pos, mass, leaf_size, split, Boundary::Open);
                let tpos: Vec<[f64; 3]> = order.iter().map(|&i| pos[i]).collect();
                let tmass: Vec<f64> = order.iter().map(|&i| mass[i]).collect();
                (tree, tpos, tmass, t0.elapsed().as_secs_f64())
            };
            for _ in 0..repeat.max(1) {
                let (tree, tpos, tmass, t_build) = build(&pos, &mass);
                t_tree.push(t_build);
                // What each step of a run pays: a rebuild over particles already in the
                // last tree's order.
                t_retree.push(build(&tpos, &tmass).3);
                let t1 = Instant::now();
                let c1 = process_cpu_seconds();
                let f = gravity_on_ranks(domains.as_mut(), &tree, &tpos, &tmass, &eps, &params)?;
                work += (f.m2l + f.m2p + f.p2p_pairs) as f64;
                let tf = t1.elapsed().as_secs_f64();
                t_force.push(tf);
                // CPU time of every thread (other load on a shared machine inflates it
                // less than the wall clock); wall time x threads where /proc is not there.
                c_force.push(match (c1, process_cpu_seconds()) {
                    (Some(a), Some(b)) => b - a,
                    _ => tf * t as f64,
                });
                last = Some((f, tpos, tmass));
            }
            let (f, tpos, tmass) = last.expect("at least one repeat");
            let spread = |v: &mut Vec<f64>| {
                v.sort_by(f64::total_cmp);
                (v[0], v[v.len() / 2])
            };
            let (t_tree, t_tree_med) = spread(&mut t_tree);
            let (t_retree, t_retree_med) = spread(&mut t_retree);
            let (t_force, t_force_med) = spread(&mut t_force);
            let (c_force, c_force_med) = spread(&mut c_force);
            let speedup = first.map(|f1| f1 / t_force).unwrap_or(1.0);
            first.get_or_insert(t_force);
            let d = domains.as_ref();
            let ranks = ranks_line(d, d.map(|d| d.stats).unwrap_or_default(), n, repeat.max(1), work);
            say!(
                "threads {t}: tree {:.3} us/particle (rebuild in tree order {:.3}), forces {:.3} us wall/particle, {:.3} us CPU/particle; M2L {:.1}, M2P {:.1} and P2P pairs {:.1} per particle (this rank's); speed-up vs first {speedup:.2}{ranks}",
                t_tree * 1e6 / n as f64,
                t_retree * 1e6 / n as f64,
                t_force * 1e6 / n as f64,
                c_force * 1e6 / n as f64,
                f.m2l as f64 / n as f64,
                f.m2p as f64 / n as f64,
                f.p2p_pairs as f64 / n as f64
            );
            if repeat > 1 {
                let us = |x: f64| x * 1e6 / n as f64;
                say!(
                    "threads {t}: minimum of {repeat} above; medians: tree {:.3} (rebuild {:.3}), forces {:.3} us wall, {:.3} us CPU per particle",
                    us(t_tree_med),
                    us(t_retree_med),
                    us(t_force_med),
                    us(c_force_med)
                );
            }
            if !checked {
                checked = true;
                let step = (n / sample.max(1)).max(1);
                let targets: Vec<usize> = (0..n).step_by(step).collect();
                let d = direct_gravity_at(&targets, &tpos, &tmass, &eps, 1.0);
                let mut e: Vec<f64> = targets
                    .iter()
                    .enumerate()
                    .map(|(k, &i)| {
                        let (a, b) = (f.acc[i], d.acc[k]);
                        ((a[0] - b[0]).powi(2) + (a[1] - b[1]).powi(2) + (a[2] - b[2]).powi(2)).sqrt() / (b[0] * b[0] + b[1] * b[1] + b[2] * b[2]).sqrt()
                    })
                    .collect();
                e.sort_by(f64::total_cmp);
                let q = |x: f64| e[((e.len() as f64 - 1.0) * x).round() as usize];
                say!("force error on {} particles: median {:.2e}, 99% {:.2e}, 99.9% {:.2e}, max {:.2e}", e.len(), q(0.5), q(0.99), q(0.999), e[e.len() - 1]);
            }
            Ok(())
        })?;
    }
    Ok(())
}

/// The FMM solve of a benchmark: alone, the whole solve; on ranks, each rank's equal
/// share of the targets (contiguous in tree order), then the results exchanged, as a run's
/// force stage does. The interaction counts are this rank's.
fn gravity_on_ranks(
    domains: Option<&mut Domains>,
    tree: &jeans::tree::Tree,
    pos: &[[f64; 3]],
    mass: &[f64],
    eps: &[f64],
    params: &jeans::gravity::fmm::GravityParams,
) -> Result<jeans::gravity::fmm::GravityResult, String> {
    use jeans::gravity::fmm::{fmm_gravity, fmm_gravity_active};
    let Some(d) = domains else {
        return fmm_gravity(tree, pos, mass, eps, params);
    };
    let ranges = jeans::domain::split_by_work(&vec![0; pos.len()], None, d.size(), None);
    let mine = d.mine(&ranges, None);
    let t0 = Instant::now();
    let mut f = fmm_gravity_active(tree, pos, mass, eps, params, &mine.mask)?;
    d.stats.compute += t0.elapsed();
    let packed = d.pack(&ranges, None, |i, buf| {
        buf.extend(f.acc[i]);
        buf.push(f.pot[i]);
    });
    d.exchange(&ranges, None, 4, packed, |i, v| {
        f.acc[i] = [v[0], v[1], v[2]];
        f.pot[i] = v[3];
    });
    Ok(f)
}

/// Sink-gas gravity of `n` Plummer gas particles and each count of `sinks` (placed at
/// random gas positions, so clustered like the gas) by the direct sum and by the FMM
/// (`params`), each timed `repeat` times in alternation on `threads` threads; markdown table
/// of the minima, their ratio and the FMM's relative errors against the direct sum.
pub fn sinks(
    n: usize,
    counts: &[usize],
    params: jeans::gravity::fmm::GravityParams,
    eps: f64,
    threads: usize,
    repeat: usize,
) -> Result<(), String> {
    use jeans::boundary::Boundary;
    use jeans::sinks::gravity::{sink_gas_direct, sink_gas_fmm_on, SinkGasForces};
    use jeans::sinks::Sinks;
    use jeans::tree::{SplitRule, Tree};
    if n < 2 {
        return Err(format!("--n {n}: need at least 2 particles"));
    }
    if counts.is_empty() || counts.contains(&0) {
        return Err(format!("--sinks {counts:?}: need counts of at least 1"));
    }
    let (pos, _, mass) = jeans::ics::sphere::plummer(n, 1.0, 1.0, 100.0, 1);
    let (tree, order) = Tree::build_with_masses(
        &pos,
        &mass,
        jeans::tree::DEFAULT_LEAF_SIZE,
        SplitRule::Midpoint,
        Boundary::Open,
    );
    let pos: Vec<[f64; 3]> = order.iter().map(|&i| pos[i]).collect();
    let mass: Vec<f64> = order.iter().map(|&i| mass[i]).collect();
    let gas_eps = vec![eps; n];
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(threads)
        .build()
        .map_err(|e| e.to_string())?;
    println!(
        "Sink-gas gravity both ways, Plummer gas N = {n}, sinks at random gas positions (masses 1e-3..3e-3), eps = {eps}, p = {}, theta = {}, {threads} thread(s), minimum of {repeat} alternating runs. Made by `jeans bench sinks --n {n} --sinks {}`.\n",
        params.order,
        params.theta,
        counts.iter().map(|c| c.to_string()).collect::<Vec<_>>().join(",")
    );
    println!("| sinks | direct (s) | FMM (s) | direct / FMM | gas force error 99% (max) | sink force error max | potential error 99% |");
    println!("|---|---|---|---|---|---|---|");
    let mut rng = jeans::ics::random::SplitMix64::new(7);
    for &ns in counts {
        let mut s = Sinks::with_len(ns);
        for k in 0..ns {
            s.pos[k] = pos[(rng.next_f64() * n as f64) as usize % n];
            s.mass[k] = 1e-3 * (1.0 + 2.0 * rng.next_f64());
        }
        let (mut t_direct, mut t_fmm) = (f64::INFINITY, f64::INFINITY);
        let (mut direct, mut fmm) = (None, None);
        pool.install(|| -> Result<(), String> {
            for _ in 0..repeat.max(1) {
                let t0 = Instant::now();
                direct = Some(sink_gas_direct(&pos, &mass, &gas_eps, &s, eps, params.g));
                t_direct = t_direct.min(t0.elapsed().as_secs_f64());
                let t0 = Instant::now();
                fmm = Some(sink_gas_fmm_on(
                    &tree, &pos, &mass, &gas_eps, &s, eps, &params, None,
                )?);
                t_fmm = t_fmm.min(t0.elapsed().as_secs_f64());
            }
            Ok(())
        })?;
        let (d, f): (SinkGasForces, SinkGasForces) = (direct.unwrap(), fmm.unwrap());
        let rel3 = |a: [f64; 3], b: [f64; 3]| {
            let e = (0..3).map(|k| (a[k] - b[k]).powi(2)).sum::<f64>();
            (e / (0..3).map(|k| b[k].powi(2)).sum::<f64>()).sqrt()
        };
        let sorted = |mut e: Vec<f64>| {
            e.sort_by(f64::total_cmp);
            e
        };
        let eg = sorted((0..n).map(|i| rel3(f.gas_acc[i], d.gas_acc[i])).collect());
        let es = sorted(
            (0..ns)
                .map(|i| rel3(f.sink_acc[i], d.sink_acc[i]))
                .collect(),
        );
        let ep = sorted(
            (d.gas_pot.iter().zip(&f.gas_pot))
                .chain(d.sink_pot.iter().zip(&f.sink_pot))
                .map(|(a, b)| ((a - b) / a).abs())
                .collect(),
        );
        let q99 = |e: &[f64]| e[(e.len() - 1) * 99 / 100];
        println!(
            "| {ns} | {t_direct:.4} | {t_fmm:.4} | {:.2} | {:.1e} ({:.1e}) | {:.1e} | {:.1e} |",
            t_direct / t_fmm,
            q99(&eg),
            eg[n - 1],
            es[ns - 1],
            q99(&ep)
        );
    }
    Ok(())
}

/// The error-versus-theta table of the FMM for orders 1..6 on a Plummer sphere of `n`
/// particles, every error against the full direct sum; markdown on stdout.
pub fn gravity_table(n: usize) -> Result<(), String> {
    if n < 2 {
        return Err(format!("--n {n}: need at least 2 particles"));
    }
    use jeans::boundary::Boundary;
    use jeans::gravity::direct::direct_gravity;
    use jeans::gravity::fmm::{fmm_gravity, GravityParams};
    use jeans::tree::{SplitRule, Tree};
    let (pos, _, mass) = jeans::ics::sphere::plummer(n, 1.0, 1.0, 100.0, 1);
    let eps = vec![1e-3; n];
    let (tree, order) = Tree::build(
        &pos,
        jeans::tree::DEFAULT_LEAF_SIZE,
        SplitRule::Midpoint,
        Boundary::Open,
    );
    let tpos: Vec<[f64; 3]> = order.iter().map(|&i| pos[i]).collect();
    let tmass: Vec<f64> = order.iter().map(|&i| mass[i]).collect();
    let d = direct_gravity(&tpos, &tmass, &eps, 1.0);
    let thetas = [0.3, 0.4, 0.5, 0.6, 0.7];
    println!("99th percentile relative force error (median in brackets), Plummer sphere, N = {n}, eps = 1e-3, fixed theta, FMM leaves of up to {} particles; every particle against the direct sum. Made by `jeans bench gravity --table --n {n}`.\n", jeans::gravity::fmm::DEFAULT_FMM_LEAF);
    print!("| p |");
    for t in thetas {
        print!(" theta = {t} |");
    }
    println!("\n|---|{}", "---|".repeat(thetas.len()));
    for p in 1..=6 {
        print!("| {p} |");
        for theta in thetas {
            let f = fmm_gravity(
                &tree,
                &tpos,
                &tmass,
                &eps,
                &GravityParams {
                    order: p,
                    theta,
                    mass_dependent_theta: false,
                    tolerance: None,
                    g: 1.0,
                    ..GravityParams::default()
                },
            )?;
            let mut e: Vec<f64> = (0..n)
                .map(|i| {
                    let (a, b) = (f.acc[i], d.acc[i]);
                    ((a[0] - b[0]).powi(2) + (a[1] - b[1]).powi(2) + (a[2] - b[2]).powi(2)).sqrt()
                        / (b[0] * b[0] + b[1] * b[1] + b[2] * b[2]).sqrt()
                })
                .collect();
            e.sort_by(f64::total_cmp);
            print!(" {:.1e} ({:.1e}) |", e[(n - 1) * 99 / 100], e[(n - 1) / 2]);
        }
        println!();
    }
    Ok(())
}

/// User + system CPU seconds of every thread of this process (Linux /proc; clock ticks of
/// 10 ms, fine for the seconds a benchmark runs), or None elsewhere.
fn process_cpu_seconds() -> Option<f64> {
    let stat = std::fs::read_to_string("/proc/self/stat").ok()?;
    // Fields after the parenthesised command name; utime and stime are fields 14 and 15.
    let rest = &stat[stat.rfind(')')? + 2..];
    let f: Vec<&str> = rest.split_whitespace().collect();
    let ticks = f.get(11)?.parse::<f64>().ok()? + f.get(12)?.parse::<f64>().ok()?;
    Some(ticks / 100.0)
}
