//! FMM gravity at a subset of target particles (`fmm_gravity_active`, the active particles of
//! individual time steps) against the solve for every particle (`fmm_gravity`).

use jeans::boundary::Boundary;
use jeans::gravity::fmm::{fmm_gravity, fmm_gravity_active, GravityParams, GravityResult};
use jeans::ics::random::SplitMix64;
use jeans::ics::sphere::plummer;
use jeans::tree::{SplitRule, Tree, DEFAULT_LEAF_SIZE};
use std::time::Instant;

/// A Plummer sphere in tree order, with softenings from 0.005 to 0.015 (support 3 eps):
/// in the core, where particles are ~0.06 apart, many leaf pairs take the softened P2P.
struct Model {
    tree: Tree,
    pos: Vec<[f64; 3]>,
    mass: Vec<f64>,
    eps: Vec<f64>,
}

/// A Plummer sphere cut at `r_max`, its tree, and positions and masses in tree order.
fn plummer_in_tree_order(n: usize, r_max: f64, seed: u64) -> (Tree, Vec<[f64; 3]>, Vec<f64>) {
    let (pos, _, mass) = plummer(n, 1.0, 1.0, r_max, seed);
    let (tree, order) = Tree::build_with_masses(
        &pos,
        &mass,
        DEFAULT_LEAF_SIZE,
        SplitRule::Midpoint,
        Boundary::Open,
    );
    let pos = order.iter().map(|&i| pos[i]).collect();
    let mass = order.iter().map(|&i| mass[i]).collect();
    (tree, pos, mass)
}

impl Model {
    fn plummer(n: usize, seed: u64) -> Model {
        let (tree, pos, mass) = plummer_in_tree_order(n, 20.0, seed);
        let mut rng = SplitMix64::new(seed ^ 0x5eed);
        let eps = (0..n).map(|_| 0.005 + 0.01 * rng.next_f64()).collect();
        Model {
            tree,
            pos,
            mass,
            eps,
        }
    }

    fn full(&self, params: &GravityParams) -> GravityResult {
        fmm_gravity(&self.tree, &self.pos, &self.mass, &self.eps, params).unwrap()
    }

    fn active(&self, params: &GravityParams, mask: &[bool]) -> GravityResult {
        fmm_gravity_active(&self.tree, &self.pos, &self.mass, &self.eps, params, mask).unwrap()
    }

    /// Each particle active with probability `f`.
    fn random_mask(&self, f: f64, seed: u64) -> Vec<bool> {
        let mut rng = SplitMix64::new(seed);
        (0..self.pos.len()).map(|_| rng.next_f64() < f).collect()
    }

    /// The particles of one whole subtree: from the root down the larger child until the
    /// next step would hold fewer than `min` particles.
    fn subtree_mask(&self, min: usize) -> Vec<bool> {
        let nodes = &self.tree.nodes;
        let mut i = 0;
        while !nodes[i].is_leaf() {
            let (l, r) = (i + 1, nodes[i].right as usize);
            let c = if nodes[l].count >= nodes[r].count {
                l
            } else {
                r
            };
            if (nodes[c].count as usize) < min {
                break;
            }
            i = c;
        }
        let mut mask = vec![false; self.pos.len()];
        for a in nodes[i].range() {
            mask[a] = true;
        }
        mask
    }
}

/// The targets' accelerations and potentials equal the full solve's bit for bit; the other
/// particles' are zero.
fn assert_same_at_targets(full: &GravityResult, part: &GravityResult, mask: &[bool], what: &str) {
    assert_eq!(part.acc.len(), mask.len());
    assert_eq!(part.pot.len(), mask.len());
    for (i, &m) in mask.iter().enumerate() {
        if m {
            for k in 0..3 {
                assert_eq!(
                    part.acc[i][k].to_bits(),
                    full.acc[i][k].to_bits(),
                    "{what}: particle {i} a[{k}]: {} against {}",
                    part.acc[i][k],
                    full.acc[i][k]
                );
            }
            assert_eq!(
                part.pot[i].to_bits(),
                full.pot[i].to_bits(),
                "{what}: particle {i} phi: {} against {}",
                part.pot[i],
                full.pot[i]
            );
        } else {
            assert_eq!(part.acc[i], [0.0; 3], "{what}: particle {i} is no target");
            assert_eq!(part.pot[i], 0.0, "{what}: particle {i} is no target");
        }
    }
}

fn ratios(part: &GravityResult, full: &GravityResult) -> (f64, f64, f64) {
    (
        part.m2l as f64 / full.m2l as f64,
        part.m2p as f64 / full.m2p.max(1) as f64,
        part.p2p_pairs as f64 / full.p2p_pairs as f64,
    )
}

/// Random 1% and 30% of a Plummer sphere of 2e4 as targets: the same bits as the full solve
/// at the targets, zero elsewhere, and less work at 1%. Measured (p = 5, theta 0.55, FMM
/// leaves of 32): M2L, M2P and P2P at 0.54, 0.52 and 0.021 of the full solve's counts for
/// 1%, 1.00, 1.00 and 0.60 for 30%. The cell-cell counts stay high for scattered targets:
/// about a fifth of the leaves hold one at 1%, and a cell pair is needed when either cell
/// does (clustered targets, below, are cheap). ~1 s.
#[test]
fn random_targets_equal_the_full_solve() {
    let m = Model::plummer(20_000, 3);
    let params = GravityParams::default();
    let full = m.full(&params);
    for (f, seed) in [(0.01, 11), (0.3, 12)] {
        let mask = m.random_mask(f, seed);
        let part = m.active(&params, &mask);
        assert_same_at_targets(&full, &part, &mask, &format!("random {f}"));
        let (m2l, m2p, p2p) = ratios(&part, &full);
        println!("random {f}: M2L {m2l:.3}, M2P {m2p:.3}, P2P {p2p:.3} of the full solve's");
        assert!(m2l <= 1.0 && m2p <= 1.0 && p2p <= 1.0);
        if f == 0.01 {
            assert!(
                p2p < 0.2,
                "P2P pairs at 1% targets: {p2p} of the full solve's"
            );
            assert!(m2p < 0.7, "M2P at 1% targets: {m2p} of the full solve's");
            assert!(m2l < 0.7, "M2L at 1% targets: {m2l} of the full solve's");
        }
    }
}

/// One whole subtree of ~1% of the particles as targets (clustered, as the short time steps of
/// a dense region are): the same bits, and little work. Measured: M2L, M2P and P2P at
/// 0.026, 0.020 and 0.025 of the full solve's counts (a subtree of 227 particles). ~0.5 s.
#[test]
fn a_subtree_of_targets_equals_the_full_solve() {
    let m = Model::plummer(20_000, 5);
    let params = GravityParams::default();
    let full = m.full(&params);
    let mask = m.subtree_mask(200);
    let k = mask.iter().filter(|&&a| a).count();
    assert!((200..400).contains(&k), "{k} targets");
    let part = m.active(&params, &mask);
    assert_same_at_targets(&full, &part, &mask, "subtree");
    let (m2l, m2p, p2p) = ratios(&part, &full);
    println!("subtree of {k}: M2L {m2l:.3}, M2P {m2p:.3}, P2P {p2p:.3} of the full solve's");
    assert!(m2l < 0.2 && m2p < 0.2 && p2p < 0.2);
}

/// Every particle a target: the full solve exactly, counts included; none: zeros and no work.
#[test]
fn all_targets_and_none() {
    let m = Model::plummer(20_000, 7);
    let params = GravityParams::default();
    let full = m.full(&params);
    let all = m.active(&params, &vec![true; m.pos.len()]);
    assert_same_at_targets(&full, &all, &vec![true; m.pos.len()], "all");
    assert_eq!(all, full);
    let none = m.active(&params, &vec![false; m.pos.len()]);
    assert_eq!(none.acc, vec![[0.0; 3]; m.pos.len()]);
    assert_eq!(none.pot, vec![0.0; m.pos.len()]);
    assert_eq!((none.m2l, none.m2p, none.p2p_pairs), (0, 0, 0));
    assert!(fmm_gravity_active(&m.tree, &m.pos, &m.mass, &m.eps, &params, &[true; 3]).is_err());
}

/// Other settings take the same paths: the accuracy-driven acceptance (whose first solve is
/// of every particle), mass-dependent theta, another order and leaf size.
#[test]
fn targets_equal_the_full_solve_at_other_settings() {
    let m = Model::plummer(20_000, 9);
    let settings = [
        GravityParams {
            tolerance: Some(1e-3),
            ..GravityParams::default()
        },
        GravityParams {
            order: 3,
            theta: 0.7,
            mass_dependent_theta: true,
            leaf_size: 16,
            ..GravityParams::default()
        },
        GravityParams {
            order: 8,
            leaf_size: 64,
            ..GravityParams::default()
        },
    ];
    for params in settings {
        let full = m.full(&params);
        for (f, seed) in [(0.01, 21), (0.3, 22)] {
            let mask = m.random_mask(f, seed);
            let part = m.active(&params, &mask);
            assert_same_at_targets(&full, &part, &mask, &format!("{params:?}, {f}"));
        }
    }
}

/// The same bits on one thread as on the pool's (several tasks: N > 4096 per subtree).
#[test]
fn targets_do_not_depend_on_the_thread_count() {
    let m = Model::plummer(20_000, 13);
    let params = GravityParams::default();
    let mask = m.random_mask(0.05, 31);
    let many = m.active(&params, &mask);
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(1)
        .build()
        .unwrap();
    let one = pool.install(|| m.active(&params, &mask));
    assert_eq!(one, many);
}

/// The target sets of the benchmarks: 0.1%, 1%, 10% and 100% random (seed 99), and the
/// innermost 1% and 10%, clustered as the short steps of a dense core are.
fn bench_masks(pos: &[[f64; 3]]) -> Vec<(&'static str, Vec<bool>)> {
    let n = pos.len();
    let mut rng = SplitMix64::new(99);
    let u: Vec<f64> = (0..n).map(|_| rng.next_f64()).collect();
    let mut masks: Vec<(&str, Vec<bool>)> = [
        ("random 0.1%", 0.001),
        ("random 1%", 0.01),
        ("random 10%", 0.1),
        ("all", 1.0),
    ]
    .into_iter()
    .map(|(name, f)| (name, u.iter().map(|&x| x < f).collect()))
    .collect();
    let r2: Vec<f64> = pos
        .iter()
        .map(|x| x[0] * x[0] + x[1] * x[1] + x[2] * x[2])
        .collect();
    let mut sorted = r2.clone();
    sorted.sort_by(f64::total_cmp);
    for (name, f) in [("inner 1%", 0.01), ("inner 10%", 0.1)] {
        let cut = sorted[(f * n as f64) as usize];
        masks.push((name, r2.iter().map(|&x| x < cut).collect()));
    }
    masks
}

/// Wall time of `fmm_gravity_active` at 0.1%, 1%, 10% and 100% random targets and the
/// innermost 1% and 10% against
/// `fmm_gravity`, Plummer N = 2e5 (eps 1e-3, default parameters), the minimum of rounds
/// that take each in turn. `cargo test --release -p jeans --test gravity_active --
/// --ignored --nocapture`.
#[test]
#[ignore]
fn bench_targets() {
    let n = 200_000;
    let (tree, pos, mass) = plummer_in_tree_order(n, 100.0, 1);
    let eps = vec![1e-3; n];
    let params = GravityParams::default();
    let (names, masks): (Vec<&str>, Vec<Vec<bool>>) = bench_masks(&pos).into_iter().unzip();
    let nv = masks.len() + 1;
    let rounds: usize = std::env::var("REPS")
        .ok()
        .and_then(|s| s.parse().ok())
        .unwrap_or(5);
    // Each round takes every variant, starting one later each time (on a shared machine
    // the load then inflates none of them systematically); the minimum of the rounds.
    let run = |k: usize| match k {
        0 => fmm_gravity(&tree, &pos, &mass, &eps, &params).unwrap(),
        k => fmm_gravity_active(&tree, &pos, &mass, &eps, &params, &masks[k - 1]).unwrap(),
    };
    let (mut best, mut cpu) = (vec![f64::INFINITY; nv], vec![f64::INFINITY; nv]);
    let mut last: Vec<Option<GravityResult>> = vec![None; nv];
    for round in 0..rounds {
        for j in 0..nv {
            let k = (round + j) % nv;
            let (t0, c0) = (Instant::now(), process_cpu_seconds());
            let r = run(k);
            best[k] = best[k].min(t0.elapsed().as_secs_f64());
            cpu[k] = cpu[k].min(process_cpu_seconds() - c0);
            last[k] = Some(r);
        }
    }
    let last: Vec<GravityResult> = last.into_iter().map(Option::unwrap).collect();
    // To compare with another build's.
    println!(
        "hash of fmm_gravity's bits {:x}",
        bits_hash(&last[0].acc, &last[0].pot)
    );
    println!(
        "fmm_gravity N = {n}: {:.4} s, {:.3} s CPU ({} threads, minimum of {rounds})",
        best[0],
        cpu[0],
        rayon::current_num_threads()
    );
    for (k, name) in names.iter().enumerate() {
        let (m2l, m2p, p2p) = ratios(&last[1 + k], &last[0]);
        println!(
            "{name:>12}: {:.4} s, {:.3} of fmm_gravity's time ({:.3} of its CPU time); M2L {m2l:.3}, M2P {m2p:.3}, P2P {p2p:.3} of its counts",
            best[1 + k],
            best[1 + k] / best[0],
            cpu[1 + k] / cpu[0]
        );
    }
}

/// Seconds of CPU time of every thread of this process (clock ticks of 10 ms).
fn process_cpu_seconds() -> f64 {
    let stat = std::fs::read_to_string("/proc/self/stat").unwrap();
    // Fields after the parenthesised command name; utime and stime are fields 14 and 15.
    let rest = &stat[stat.rfind(')').unwrap() + 2..];
    let f: Vec<&str> = rest.split_whitespace().collect();
    (f[11].parse::<f64>().unwrap() + f[12].parse::<f64>().unwrap()) / 100.0
}

fn bits_hash(acc: &[[f64; 3]], pot: &[f64]) -> u64 {
    let mut h = 0xcbf29ce484222325u64;
    for (a, p) in acc.iter().zip(pot) {
        for v in [a[0], a[1], a[2], *p] {
            h = (h ^ v.to_bits()).wrapping_mul(0x100000001b3);
        }
    }
    h
}

/// The bit hashes of `fmm_gravity` and `fmm_gravity_active` at Plummer N = 2e5 (the target
/// sets of `bench_targets`), at two settings, to compare two builds: `cargo test --release
/// -p jeans --test gravity_active hashes -- --ignored --nocapture`.
#[test]
#[ignore]
fn hashes_of_the_bits() {
    let n = 200_000;
    let (tree, pos, mass) = plummer_in_tree_order(n, 100.0, 1);
    let eps = vec![1e-3; n];
    let masks = bench_masks(&pos);
    for params in [
        GravityParams::default(),
        GravityParams {
            order: 7,
            tolerance: Some(1e-3),
            ..GravityParams::default()
        },
    ] {
        let full = fmm_gravity(&tree, &pos, &mass, &eps, &params).unwrap();
        println!(
            "order {} tolerance {:?}: fmm_gravity {:016x}",
            params.order,
            params.tolerance,
            bits_hash(&full.acc, &full.pot)
        );
        for (name, mask) in &masks {
            let part = fmm_gravity_active(&tree, &pos, &mass, &eps, &params, mask).unwrap();
            println!("  {name:>10}: {:016x}", bits_hash(&part.acc, &part.pot));
        }
    }
}

/// `fmm_gravity_active` at a random fraction `FRACTION` (default 0.01) of targets, `REPS`
/// times (default 10), for a profiler: `perf record` on this test alone.
#[test]
#[ignore]
fn profile_random_targets() {
    let env = |k: &str, d: f64| {
        std::env::var(k)
            .ok()
            .and_then(|s| s.parse().ok())
            .unwrap_or(d)
    };
    let n = 200_000;
    let (tree, pos, mass) = plummer_in_tree_order(n, 100.0, 1);
    let eps = vec![1e-3; n];
    let mut rng = SplitMix64::new(99);
    let f = env("FRACTION", 0.01);
    let mask: Vec<bool> = (0..n).map(|_| rng.next_f64() < f).collect();
    let params = GravityParams::default();
    for _ in 0..env("REPS", 10.0) as usize {
        let r = fmm_gravity_active(&tree, &pos, &mass, &eps, &params, &mask).unwrap();
        std::hint::black_box(r);
    }
}
