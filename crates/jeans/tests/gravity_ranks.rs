//! Gravity on ranks that hold the particles in parts (docs/mpi.md): each rank's locally
//! essential tree gives its particles the bits of one process's FMM, for every particle
//! and for a block step's active ones.

use jeans::boundary::Boundary;
use jeans::domain::{even_slots, Communicator, ThreadRanks};
use jeans::gravity::fmm::{
    fmm_gravity, fmm_gravity_active, fmm_gravity_in_parts, GravityParams, Precision,
};
use jeans::hydro::density::GROUP_SIZE;
use jeans::ics::random::SplitMix64;
use jeans::ics::sphere::plummer;
use jeans::tree::distributed::{build_midpoint_in_parts, Part, TreeInParts};
use jeans::tree::{SplitRule, Tree, DEFAULT_LEAF_SIZE};
use std::ops::Range;

/// Per rank: (global slot, acceleration bits, potential bits) of its targets, and the halo
/// particles and nodes it received.
type Field = (Vec<(usize, [u64; 3], u64)>, u64, u64);

/// Positions, masses, softenings and a block step's activity flags, by input index.
type Input = (Vec<[f64; 3]>, Vec<f64>, Vec<f64>, Vec<bool>);

/// A rank's tree in parts and its particles' fields in slot order (those that would travel
/// with them, taken here from the input by index).
type Owned = (TreeInParts, Vec<[f64; 3]>, Vec<f64>, Vec<f64>, Vec<bool>);

/// A Plummer sphere with softenings that vary (as adaptive softening's would) and
/// the activity flags of a block step, by input index.
fn sphere(n: usize) -> Input {
    let (pos, _, mass) = plummer(n, 1.0, 1.0, 20.0, 11);
    let mut rng = SplitMix64::new(5);
    let eps = (0..n).map(|_| 0.004 + 0.01 * rng.next_f64()).collect();
    let active = (0..n).map(|_| rng.next_f64() < 0.2).collect();
    (pos, mass, eps, active)
}

fn on_ranks(input: &Input, ranks: usize, params: &GravityParams, block: bool) -> Vec<Field> {
    let slots = even_slots(input.0.len(), ranks);
    ThreadRanks::run(ranks, |comm| {
        let (tip, p, m, e, a) = owned(comm, input, &slots);
        let out = fmm_gravity_in_parts(comm, &tip, &p, &m, &e, params, block.then_some(&a[..]))
            .unwrap_or_else(|e| panic!("{ranks} ranks: {e}"));
        let start = tip.slots[comm.rank()].start;
        let field = (0..p.len())
            .filter(|&i| !block || a[i])
            .map(|i| {
                (
                    start + i,
                    out.acc[i].map(f64::to_bits),
                    out.pot[i].to_bits(),
                )
            })
            .collect();
        (field, out.halo, out.nodes)
    })
}

/// The global tree built in parts over `slots`, and this rank's particles.
fn owned(comm: &dyn Communicator, input: &Input, slots: &[Range<usize>]) -> Owned {
    let (pos, mass, eps, active) = input;
    let r = slots[comm.rank()].clone();
    let part = Part {
        x: std::array::from_fn(|k| pos[r.clone()].iter().map(|x| x[k]).collect()),
        idx: r.clone().map(|i| i as u32).collect(),
    };
    let tip = build_midpoint_in_parts(comm, slots, part, DEFAULT_LEAF_SIZE, Some(GROUP_SIZE));
    let idx: Vec<usize> = tip.part.idx.iter().map(|&i| i as usize).collect();
    (
        tip,
        idx.iter().map(|&i| pos[i]).collect(),
        idx.iter().map(|&i| mass[i]).collect(),
        idx.iter().map(|&i| eps[i]).collect(),
        idx.iter().map(|&i| active[i]).collect(),
    )
}

/// One process's field by global slot (acceleration bits, potential bits).
fn one_process(input: &Input, params: &GravityParams, block: bool) -> Vec<([u64; 3], u64)> {
    let (pos, mass, eps, active) = input;
    let (tree, order) = Tree::build(pos, DEFAULT_LEAF_SIZE, SplitRule::Midpoint, Boundary::Open);
    let p: Vec<[f64; 3]> = order.iter().map(|&i| pos[i]).collect();
    let m: Vec<f64> = order.iter().map(|&i| mass[i]).collect();
    let e: Vec<f64> = order.iter().map(|&i| eps[i]).collect();
    let out = if block {
        let a: Vec<bool> = order.iter().map(|&i| active[i]).collect();
        fmm_gravity_active(&tree, &p, &m, &e, params, &a)
    } else {
        fmm_gravity(&tree, &p, &m, &e, params)
    }
    .expect("one process's solve");
    (0..p.len())
        .map(|s| (out.acc[s].map(f64::to_bits), out.pot[s].to_bits()))
        .collect()
}

#[test]
fn every_rank_count_gives_one_process_s_bits() {
    let input = sphere(20_000);
    let settings = [
        GravityParams::default(),
        GravityParams {
            order: 7,
            theta: 0.8,
            precision: Precision::Mixed,
            leaf_size: Precision::Mixed.default_leaf_size(),
            ..GravityParams::default()
        },
        GravityParams {
            order: 3,
            theta: 0.4,
            mass_dependent_theta: true,
            leaf_size: 8,
            ..GravityParams::default()
        },
    ];
    for params in &settings {
        for block in [false, true] {
            let want = one_process(&input, params, block);
            for ranks in 1..=4 {
                let got = on_ranks(&input, ranks, params, block);
                let mut seen = 0;
                for (field, _, _) in &got {
                    for &(s, acc, pot) in field {
                        assert_eq!(
                            (acc, pot),
                            want[s],
                            "{ranks} ranks, block {block}, {params:?}: slot {s}"
                        );
                        seen += 1;
                    }
                }
                let targets = if block {
                    input.3.iter().filter(|&&a| a).count()
                } else {
                    input.0.len()
                };
                assert_eq!(seen, targets, "every target once");
                if ranks > 1 && !block {
                    // The halo is what the walk reads near the domain's boundary, not all
                    // the other ranks' particles (at this N, up to 90% of them).
                    for (field, halo, _) in &got {
                        let others = (input.0.len() - field.len()) as u64;
                        assert!(
                            *halo < others,
                            "{ranks} ranks: a halo of {halo} of {others}"
                        );
                    }
                }
            }
        }
    }
}

#[test]
fn the_tolerance_criterion_is_refused_with_a_message() {
    let input = sphere(2_000);
    let params = GravityParams {
        tolerance: Some(1e-3),
        ..GravityParams::default()
    };
    let slots = even_slots(input.0.len(), 2);
    let errs = ThreadRanks::run(2, |comm| {
        let (tip, p, m, e, _) = owned(comm, &input, &slots);
        fmm_gravity_in_parts(comm, &tip, &p, &m, &e, &params, None).unwrap_err()
    });
    assert!(errs.iter().all(|e| e.contains("tolerance")), "{errs:?}");
}
