//! FMM gravity against the direct O(N^2) sum (crates/jeans/src/gravity/direct.rs).

use jeans::boundary::Boundary;
use jeans::gravity::direct::direct_gravity;
use jeans::gravity::fmm::{fmm_gravity, GravityParams, Precision};
use jeans::ics::sphere::plummer;
use jeans::tree::{SplitRule, Tree, DEFAULT_LEAF_SIZE};

/// A model in tree order with its direct O(N^2) sum, computed once and compared with the FMM
/// at every setting (the direct sums were most of this file's run time).
struct Model {
    tree: Tree,
    pos: Vec<[f64; 3]>,
    mass: Vec<f64>,
    eps: Vec<f64>,
    direct: jeans::gravity::direct::DirectGravity,
}

impl Model {
    fn new(pos: &[[f64; 3]], mass: &[f64], eps: f64) -> Model {
        let (tree, order) =
            Tree::build(pos, DEFAULT_LEAF_SIZE, SplitRule::Midpoint, Boundary::Open);
        let pos: Vec<_> = order.iter().map(|&i| pos[i]).collect();
        let mass: Vec<_> = order.iter().map(|&i| mass[i]).collect();
        let eps = vec![eps; pos.len()];
        let direct = direct_gravity(&pos, &mass, &eps, GravityParams::default().g);
        Model {
            tree,
            pos,
            mass,
            eps,
            direct,
        }
    }

    /// Relative force errors |a_fmm - a_direct| / |a_direct|, sorted; the FMM
    /// accelerations; the largest relative potential error.
    fn errors(&self, params: &GravityParams) -> (Vec<f64>, Vec<[f64; 3]>, f64) {
        assert_eq!(params.g, GravityParams::default().g);
        let f = fmm_gravity(&self.tree, &self.pos, &self.mass, &self.eps, params).unwrap();
        let d = &self.direct;
        let mut e: Vec<f64> = (0..self.pos.len())
            .map(|i| {
                let (a, b) = (f.acc[i], d.acc[i]);
                let num =
                    ((a[0] - b[0]).powi(2) + (a[1] - b[1]).powi(2) + (a[2] - b[2]).powi(2)).sqrt();
                num / (b[0] * b[0] + b[1] * b[1] + b[2] * b[2]).sqrt()
            })
            .collect();
        e.sort_by(f64::total_cmp);
        let pot_err = (0..self.pos.len())
            .map(|i| ((f.pot[i] - d.pot[i]) / d.pot[i]).abs())
            .fold(0.0, f64::max);
        (e, f.acc, pot_err)
    }
}

/// [`Model::errors`] of one setting.
fn errors(
    pos: &[[f64; 3]],
    mass: &[f64],
    eps: f64,
    params: &GravityParams,
) -> (Vec<f64>, Vec<[f64; 3]>, f64) {
    Model::new(pos, mass, eps).errors(params)
}

fn pct(e: &[f64], q: f64) -> f64 {
    e[((e.len() as f64 - 1.0) * q).round() as usize]
}

/// Four Plummer clumps of different scale radii (0.1 to 0.4) a few units apart.
fn clumps(n: usize, seed: u64) -> Vec<[f64; 3]> {
    let centres = [
        [0.0, 0.0, 0.0],
        [3.0, 0.5, -1.0],
        [-2.0, 2.0, 1.5],
        [0.5, -3.0, 2.0],
    ];
    let mut pos = Vec::with_capacity(n);
    for (k, c) in centres.iter().enumerate() {
        let (p, _, _) = plummer(n / 4, 1.0, 0.1 + 0.1 * k as f64, 20.0, seed + k as u64);
        pos.extend(p.iter().map(|x| [c[0] + x[0], c[1] + x[1], c[2] + x[2]]));
    }
    pos
}

/// The default (p = 5, theta = 0.55, FMM leaves of 32) meets the 99th percentile <= 1e-3 on a Plummer
/// sphere and on a clumpy model (N = 2e4, softening 1e-3 far below the interparticle
/// distance), and at fixed theta the error falls with the order, as the expansion theory
/// says (error ~ theta^p).
#[test]
fn fmm_matches_direct_sum() {
    let n = 20_000;
    let (pos, _, mass) = plummer(n, 1.0, 1.0, 50.0, 1);
    let cl = clumps(n, 2);
    let cl_mass = vec![1.0 / n as f64; n];
    for (name, pos, mass) in [("plummer", &pos, &mass), ("clumps", &cl, &cl_mass)] {
        let model = Model::new(pos, mass, 1e-3);
        let mut prev = f64::INFINITY;
        for order in 1..=6 {
            let params = GravityParams {
                order,
                ..GravityParams::default()
            };
            let is_default = params == GravityParams::default();
            let (e, _, pot) = model.errors(&params);
            let p99 = pct(&e, 0.99);
            println!("{name} p = {order}: median {:.2e} 99% {:.2e} 99.9% {:.2e} max {:.2e}; potential max {:.2e}", pct(&e, 0.5), p99, pct(&e, 0.999), e[e.len() - 1], pot);
            if is_default {
                assert!(p99 <= 1e-3, "{name}: default 99th percentile {p99}");
            }
            assert!(
                p99 < prev,
                "{name}: error did not fall from order {} to {order}",
                order - 1
            );
            prev = p99;
        }
    }
}

/// Every M2L and P2P acts on both cells with opposite signs: |sum m a| / sum m |a| at
/// round-off (1e-12 is the bound; f64 round-off over ~1e3 terms per particle ~1e-15).
#[test]
fn fmm_conserves_momentum() {
    let n = 20_000;
    let (pos, _, mass) = plummer(n, 1.0, 1.0, 50.0, 3);
    let params = GravityParams::default();
    // The model's masses are in tree order, as the accelerations are.
    let model = Model::new(&pos, &mass, 1e-2);
    let (_, acc, _) = model.errors(&params);
    let m = &model.mass;
    let mut p = [0.0; 3];
    let mut scale = 0.0;
    for i in 0..n {
        for k in 0..3 {
            p[k] += m[i] * acc[i][k];
        }
        scale += m[i] * (acc[i][0].powi(2) + acc[i][1].powi(2) + acc[i][2].powi(2)).sqrt();
    }
    let rel = (p[0].powi(2) + p[1].powi(2) + p[2].powi(2)).sqrt() / scale;
    println!("momentum: |sum m a| / sum m|a| = {rel:.2e}");
    assert!(rel < 1e-12);
}

/// Translating, rotating or permuting the particles changes the tree, so individual errors
/// change, but the error statistics must stay the same within their sampling noise. The
/// midpoint tree is built relative to the particles' bounding box and ties are broken by
/// position, so translation and permutation give the same tree and identical statistics
/// (measured ratio 1.000); a rotation gives another tree (median ratio 0.98, 99th
/// percentile 0.86). A factor 1.5 either way would be a real change of accuracy.
#[test]
fn error_statistics_invariant_under_translation_rotation_permutation() {
    let n = 20_000;
    let (pos, _, mass) = plummer(n, 1.0, 1.0, 50.0, 11);
    let params = GravityParams::default();
    let base = errors(&pos, &mass, 1e-3, &params).0;
    let (c, s) = (0.6f64.cos(), 0.6f64.sin());
    let rotated: Vec<[f64; 3]> = pos
        .iter()
        .map(|x| [c * x[0] - s * x[1], s * x[0] + c * x[1], x[2]])
        .collect();
    let translated: Vec<[f64; 3]> = pos
        .iter()
        .map(|x| [x[0] + 12.3, x[1] - 4.5, x[2] + 0.7])
        .collect();
    let perm: Vec<usize> = (0..n).map(|i| (i * 7919) % n).collect();
    let permuted: Vec<[f64; 3]> = perm.iter().map(|&i| pos[i]).collect();
    let permuted_mass: Vec<f64> = perm.iter().map(|&i| mass[i]).collect();
    for (name, e) in [
        ("rotated", errors(&rotated, &mass, 1e-3, &params).0),
        ("translated", errors(&translated, &mass, 1e-3, &params).0),
        (
            "permuted",
            errors(&permuted, &permuted_mass, 1e-3, &params).0,
        ),
    ] {
        for q in [0.5, 0.99] {
            let ratio = pct(&e, q) / pct(&base, q);
            println!("{name}: percentile {q}: ratio to the original {ratio:.3}");
            assert!(
                (1.0 / 1.5..1.5).contains(&ratio),
                "{name}: percentile {q} changed by {ratio}"
            );
        }
    }
}

/// The walk and the downward pass split work across threads only along subtrees, and each
/// node and particle receives its contributions in an order fixed by the tree: 1 and 2
/// threads give bit-identical accelerations and potentials (N above the task cutoff, so the
/// parallel paths run).
#[test]
fn fmm_is_independent_of_thread_count() {
    let n = 30_000;
    let (pos, _, mass) = plummer(n, 1.0, 1.0, 50.0, 9);
    let (tree, order) = Tree::build(&pos, DEFAULT_LEAF_SIZE, SplitRule::Midpoint, Boundary::Open);
    let tpos: Vec<_> = order.iter().map(|&i| pos[i]).collect();
    let tmass: Vec<_> = order.iter().map(|&i| mass[i]).collect();
    let eps = vec![1e-3; n];
    let bits = |r: &jeans::gravity::fmm::GravityResult| -> Vec<u64> {
        r.acc
            .iter()
            .flat_map(|a| a.iter().map(|v| v.to_bits()))
            .chain(r.pot.iter().map(|v| v.to_bits()))
            .collect()
    };
    for precision in [Precision::Double, Precision::Mixed] {
        let params = GravityParams {
            precision,
            ..GravityParams::default()
        };
        let run = |threads: usize| {
            rayon::ThreadPoolBuilder::new()
                .num_threads(threads)
                .build()
                .unwrap()
                .install(|| fmm_gravity(&tree, &tpos, &tmass, &eps, &params))
                .unwrap()
        };
        let (one, two) = (run(1), run(2));
        assert_eq!(bits(&one), bits(&two), "{precision:?}");
    }
}

/// `Precision::Mixed` (the Newtonian leaf pairs in f32) against the direct sum and against
/// the double-precision FMM, in code units and in cgs (lengths 1e17, masses 1e33, G =
/// 6.674e-8, where r^-3 alone would underflow f32: the kernels' frame is scaled). f32
/// rounds positions relative to the pair's frame to 6e-8 of its size and the sums to 6e-8 of
/// their largest terms; over a particle's few hundred pairs that is ~1e-6 of its
/// acceleration at worst, three orders below the expansions' own error: the 99th
/// percentile against the direct sum is the double's within 1%, and no particle's
/// acceleration moves by more than 1e-5 of itself.
#[test]
fn mixed_precision_matches_direct_sum() {
    let n = 20_000;
    let (pos, _, mass) = plummer(n, 1.0, 1.0, 50.0, 5);
    let model = Model::new(&pos, &mass, 1e-3);
    for (order, theta) in [(5, 0.55), (7, 0.8)] {
        let double = GravityParams {
            order,
            theta,
            ..GravityParams::default()
        };
        let mixed = GravityParams {
            precision: Precision::Mixed,
            ..double
        };
        let (ed, ad, _) = model.errors(&double);
        let (em, am, pot) = model.errors(&mixed);
        let (pd, pm) = (pct(&ed, 0.99), pct(&em, 0.99));
        let shift = (0..n)
            .map(|i| {
                let d = [0, 1, 2].map(|k| am[i][k] - ad[i][k]);
                (d[0] * d[0] + d[1] * d[1] + d[2] * d[2]).sqrt()
                    / (ad[i][0].powi(2) + ad[i][1].powi(2) + ad[i][2].powi(2)).sqrt()
            })
            .fold(0.0, f64::max);
        println!("p = {order}, theta = {theta}: 99% double {pd:.3e} mixed {pm:.3e}; largest shift {shift:.2e}; potential max {pot:.2e}");
        assert!(
            (pm - pd).abs() <= 0.01 * pd,
            "99th percentile {pm} against {pd}"
        );
        assert!(
            shift <= 1e-5,
            "mixed moved an acceleration by {shift} of itself"
        );
    }
    // The same sphere in cgs: the relative shift is that of code units.
    let (l, m, g) = (1e17, 1e33, 6.674e-8);
    let cpos: Vec<[f64; 3]> = model.pos.iter().map(|x| x.map(|c| c * l)).collect();
    let cmass: Vec<f64> = model.mass.iter().map(|&x| x * m).collect();
    let ceps: Vec<f64> = model.eps.iter().map(|&e| e * l).collect();
    let (tree, _) = Tree::build(
        &cpos,
        DEFAULT_LEAF_SIZE,
        SplitRule::Midpoint,
        Boundary::Open,
    );
    let run = |precision| {
        let params = GravityParams {
            precision,
            g,
            ..GravityParams::default()
        };
        fmm_gravity(&tree, &cpos, &cmass, &ceps, &params).unwrap()
    };
    let (d, x) = (run(Precision::Double), run(Precision::Mixed));
    for i in 0..n {
        let norm = |a: [f64; 3]| (a[0] * a[0] + a[1] * a[1] + a[2] * a[2]).sqrt();
        let diff = norm([0, 1, 2].map(|k| x.acc[i][k] - d.acc[i][k]));
        assert!(
            diff <= 1e-5 * norm(d.acc[i]),
            "cgs particle {i}: {x:?} against {d:?}",
            x = x.acc[i],
            d = d.acc[i]
        );
        assert!((x.pot[i] - d.pot[i]).abs() <= 1e-5 * d.pot[i].abs());
    }
}
