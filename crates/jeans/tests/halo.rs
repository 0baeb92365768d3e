//! The distributed form's density and force passes (docs/mpi.md): each rank holds only its
//! own particles and the halo its searches reach, on its part of the global tree, and gets
//! the bits one process gets for every particle it owns.

use jeans::boundary::Boundary;
use jeans::distributed::Rank;
use jeans::domain::{even_slots, Communicator, ThreadRanks};
use jeans::gravity::fmm::{fmm_gravity, GravityParams};
use jeans::hydro::density::{compute_density_counted, first_searches, DensityParams, GROUP_SIZE};
use jeans::hydro::eos::EquationOfState;
use jeans::hydro::force::{
    apply_eos, compute_hydro_forces, compute_hydro_forces_active, ActiveForces,
};
use jeans::hydro::viscosity::ViscosityParams;
use jeans::kernel::CubicSpline;
use jeans::tree::distributed::{build_midpoint_in_parts, Part};
use jeans::tree::essential::{essential_tree, Reach, Searches};
use jeans::tree::{ActiveSet, SplitRule, Tree, DEFAULT_LEAF_SIZE};
use jeans::Particles;
use std::ops::Range;

/// Per rank: (global slot, h, rho, omega, div_v, curl_v, neighbours) of its particles, the
/// halo's size, and the tries the halo took.
type Owned = (Vec<(usize, [f64; 5], u32)>, usize, usize);

/// The density's searches: gathers, no node whole.
const GATHER: Searches = Searches {
    reach: &[],
    h_scale: 0.0,
    whole_below: 0,
};

fn solve_on_ranks(p: &Particles, boundary: Boundary, ranks: usize, margin: f64) -> Vec<Owned> {
    let n = p.len();
    let params = DensityParams::default();
    let slots = even_slots(n, ranks);
    ThreadRanks::run(ranks, |comm| {
        let slots = &slots;
        let r = slots[comm.rank()].clone();
        let part = Part {
            x: std::array::from_fn(|k| p.pos[r.clone()].iter().map(|x| x[k]).collect()),
            idx: r.clone().map(|i| i as u32).collect(),
        };
        let tip = build_midpoint_in_parts(comm, slots, part, DEFAULT_LEAF_SIZE, Some(GROUP_SIZE));
        // This rank's particles, in its slots' order (the fields that would
        // travel with them, taken here from the input by index).
        let own_idx: Vec<usize> = tip.part.idx.iter().map(|&i| i as usize).collect();
        let own = subset(p, &own_idx);
        // What its solve will search first, from the tree of its own particles.
        let bare = essential_tree(
            comm,
            &tip,
            boundary,
            DEFAULT_LEAF_SIZE,
            GATHER,
            0,
            |_, _| {},
        );
        let searches = first_searches(&bare.tree, &own, &params, None);
        let pack = |i: usize, out: &mut Vec<f64>| {
            out.extend(own.pos[i]);
            out.extend(own.vel[i]);
            out.extend([own.mass[i], own.h[i]]);
        };
        let mut widen = margin;
        let mut tries = 0;
        loop {
            tries += 1;
            let reach: Vec<Reach> = searches
                .iter()
                .map(|q| Reach {
                    r: q.r * widen,
                    ..*q
                })
                .collect();
            let ess = essential_tree(
                comm,
                &tip,
                boundary,
                DEFAULT_LEAF_SIZE,
                Searches {
                    reach: &reach,
                    ..GATHER
                },
                8,
                pack,
            );
            let m = ess.slot.len();
            let mut local = Particles::with_len(m);
            let mut h = 0;
            for l in 0..m {
                if ess.own.contains(&l) {
                    let i = l - ess.own.start;
                    local.pos[l] = own.pos[i];
                    local.vel[l] = own.vel[i];
                    local.mass[l] = own.mass[i];
                    local.h[l] = own.h[i];
                } else {
                    let v = &ess.halo[8 * h..8 * h + 8];
                    local.pos[l] = [v[0], v[1], v[2]];
                    local.vel[l] = [v[3], v[4], v[5]];
                    local.mass[l] = v[6];
                    local.h[l] = v[7];
                    h += 1;
                }
            }
            let mask = ActiveSet::new((0..m).map(|l| ess.own.contains(&l)).collect());
            compute_density_counted::<CubicSpline>(
                &ess.tree,
                &mut local,
                &params,
                Some(&mask),
                None,
            );
            let short = comm.all_gather(&[ess.missing() as u8 as f64]);
            if short.iter().any(|&v| v != 0.0) {
                assert!(tries < 8, "the halo is still short after {tries} tries");
                widen *= 2.0;
                continue;
            }
            let out = ess
                .own
                .clone()
                .map(|l| {
                    let v = [
                        local.h[l],
                        local.rho[l],
                        local.omega[l],
                        local.div_v[l],
                        local.curl_v[l],
                    ];
                    (ess.slot[l], v, local.n_neighbours[l])
                })
                .collect();
            return (out, m - ess.own.len(), tries);
        }
    })
}

/// The particles `idx` of `p` (position, velocity, mass, h), in that order.
fn subset(p: &Particles, idx: &[usize]) -> Particles {
    let mut s = Particles::from_state(
        idx.iter().map(|&i| p.pos[i]).collect(),
        idx.iter().map(|&i| p.vel[i]).collect(),
        idx.iter().map(|&i| p.mass[i]).collect(),
    );
    s.h = idx.iter().map(|&i| p.h[i]).collect();
    s
}

/// One process's solve, in tree order, against every rank's particles.
fn check(name: &str, p: &Particles, boundary: Boundary, ranks: usize, margin: f64) -> Vec<Owned> {
    let (tree, order) = Tree::build(&p.pos, DEFAULT_LEAF_SIZE, SplitRule::Midpoint, boundary);
    let mut one = p.clone();
    one.permute(&order);
    compute_density_counted::<CubicSpline>(&tree, &mut one, &DensityParams::default(), None, None);
    let got = solve_on_ranks(p, boundary, ranks, margin);
    let mut seen = vec![false; p.len()];
    for (r, (owned, _, _)) in got.iter().enumerate() {
        for &(s, v, nb) in owned {
            let want = [
                one.h[s],
                one.rho[s],
                one.omega[s],
                one.div_v[s],
                one.curl_v[s],
            ];
            assert_eq!(
                (v.map(f64::to_bits), nb),
                (want.map(f64::to_bits), one.n_neighbours[s]),
                "{name}, {ranks} ranks: rank {r}, slot {s}: {v:?} against {want:?}"
            );
            assert!(!seen[s], "{name}: slot {s} owned twice");
            seen[s] = true;
        }
    }
    assert!(seen.iter().all(|&s| s), "{name}: a particle no rank owns");
    got
}

/// A Plummer sphere with random velocities and first guesses of h off by up to a factor 2
/// either way (so the solve iterates and searches again).
fn plummer(n: usize) -> Particles {
    let (pos, vel, mass) = jeans::ics::sphere::plummer(n, 1.0, 1.0, 3.0, 7);
    let mut p = Particles::from_state(pos, vel, mass);
    let (tree, order) = Tree::build(
        &p.pos,
        DEFAULT_LEAF_SIZE,
        SplitRule::Midpoint,
        Boundary::Open,
    );
    let mut t = p.clone();
    t.permute(&order);
    let d = jeans::neighbours::knn_distance(&tree, &t.pos, 40);
    for (q, &i) in order.iter().enumerate() {
        p.h[i] = 0.5 * d[q] * (0.5 + ((i * 7919) % 1000) as f64 / 666.0);
    }
    p
}

#[test]
fn each_rank_solves_its_particles_with_the_bits_of_one_process() {
    let p = plummer(20_000);
    for ranks in [1, 2, 3, 4] {
        check("Plummer", &p, Boundary::Open, ranks, 1.3);
    }
    let (mut b, boundary) = jeans::ics::lattice::uniform_box(24, 1.0, 1.0, 0.3, 3, 1.2);
    for (i, v) in b.vel.iter_mut().enumerate() {
        *v = [
            (i % 7) as f64 * 0.1,
            (i % 5) as f64 * -0.1,
            (i % 3) as f64 * 0.2,
        ];
    }
    for ranks in [2, 3] {
        let got = check("periodic box", &b, boundary, ranks, 1.3);
        // A halo, not everything: on 2 ranks each holds a slab of 12 lattice spacings, and
        // its searches (2 h x 1.08 x 1.3, h ~ 1.2 spacings) reach ~3.4 spacings past either
        // face, ~60% of the other slab.
        if ranks == 2 {
            for (owned, halo, _) in &got {
                let others = b.len() - owned.len();
                assert!(*halo < others * 3 / 4, "a halo of {halo} of {others}");
            }
        }
    }
}

/// A halo too small for the solve's wider searches is detected, never silently used: with
/// no margin over the first searches and guesses of h too small by half, some rank must
/// ask again, and the bits still agree.
#[test]
fn a_halo_too_small_is_asked_for_again() {
    let mut p = plummer(6000);
    for h in &mut p.h {
        *h *= 0.5;
    }
    let got = check("Plummer, h too small", &p, Boundary::Open, 3, 1.0);
    assert!(
        got.iter().any(|(_, _, tries)| *tries > 1),
        "no rank's halo was ever short"
    );
}

/// Per rank: (global slot, acc, du/dt, v_sig, the neighbours' largest step rate) of its
/// particles (its active ones on a block step), and the tries.
type Forces = (Vec<(usize, [f64; 6])>, usize);

/// A block step: which particles (by id) are active, and every particle's step rate.
type Block = Option<fn(u64) -> bool>;

fn rate_of(id: u64) -> f64 {
    (1u64 << (id % 5)) as f64
}

/// The state after one process's density and equation of state, in input order, and the
/// one-process forces in tree order.
fn forces_of_one(
    p: &Particles,
    boundary: Boundary,
    block: Block,
) -> (Particles, Particles, Vec<f64>) {
    let (mut tree, order) = Tree::build(&p.pos, DEFAULT_LEAF_SIZE, SplitRule::Midpoint, boundary);
    let mut one = p.clone();
    one.permute(&order);
    compute_density_counted::<CubicSpline>(&tree, &mut one, &DensityParams::default(), None, None);
    apply_eos(&mut one, &EquationOfState::Adiabatic { gamma: 5.0 / 3.0 });
    let mut inv = vec![0; order.len()];
    for (q, &i) in order.iter().enumerate() {
        inv[i] = q;
    }
    let mut input = one.clone();
    input.permute(&inv);
    tree.update_h_max(&one.h);
    let visc = Some(&ViscosityParams::default());
    let rates = match block {
        None => {
            compute_hydro_forces::<CubicSpline>(&tree, &mut one, visc, None);
            Vec::new()
        }
        Some(is_active) => {
            let set = ActiveSet::new(one.id.iter().map(|&i| is_active(i)).collect());
            let rate: Vec<f64> = one.id.iter().map(|&i| rate_of(i)).collect();
            let active = ActiveForces {
                set: &set,
                rate: &rate,
            };
            compute_hydro_forces_active::<CubicSpline>(
                &tree,
                &mut one,
                visc,
                None,
                Some(&active),
                false,
            )
        }
    };
    (input, one, rates)
}

fn forces_on_ranks(p: &Particles, boundary: Boundary, ranks: usize, block: Block) -> Vec<Forces> {
    let n = p.len();
    let slots = even_slots(n, ranks);
    ThreadRanks::run(ranks, |comm| {
        let slots = &slots;
        let mine = subset_all(p, slots[comm.rank()].clone());
        let mut rank = Rank::build(comm, slots, &mine, boundary);
        let own = &rank.own;
        let active = block.map(|f| ActiveSet::new(own.id.iter().map(|&i| f(i)).collect()));
        let rate: Vec<f64> = own.id.iter().map(|&i| rate_of(i)).collect();
        let visc = Some(&ViscosityParams::default());
        let rates = rank
            .forces::<CubicSpline>(visc, active.as_ref().map(|a| (a, rate.as_slice())))
            .unwrap();
        let own = &rank.own;
        let out = (0..own.len())
            .filter(|&i| active.as_ref().is_none_or(|a| a.mask[i]))
            .map(|i| {
                let a = own.acc[i];
                let rate = if block.is_some() { rates[i] } else { 0.0 };
                let slot = rank.tip.slots[comm.rank()].start + i;
                (slot, [a[0], a[1], a[2], own.du_dt[i], own.v_sig[i], rate])
            })
            .collect();
        (out, rank.stats().asks as usize)
    })
}

/// The particles `range` of `p`, every field.
fn subset_all(p: &Particles, range: Range<usize>) -> Particles {
    let mut v = Vec::new();
    for i in range {
        p.pack(i, &mut v);
    }
    Particles::from_packed(&v)
}

/// The hydrodynamic forces (pressure, viscosity with the Balsara switch, du/dt, v_sig, and
/// on a block step the neighbours' largest step rate) of each rank's particles on its
/// essential tree are the bits of one process: the symmetric walk visits the pairs it
/// would visit on one process, in the same order.
#[test]
fn each_rank_gets_the_forces_of_one_process() {
    let (mut b, box_boundary) = jeans::ics::lattice::uniform_box(20, 1.0, 1.0, 0.3, 3, 1.2);
    for (i, v) in b.vel.iter_mut().enumerate() {
        *v = [
            (i % 7) as f64 * 0.1,
            (i % 5) as f64 * -0.1,
            (i % 3) as f64 * 0.2,
        ];
    }
    for (name, mut p, boundary) in [
        ("Plummer", plummer(20_000), Boundary::Open),
        ("periodic box", b, box_boundary),
    ] {
        p.u = (0..p.len()).map(|i| 0.5 + (i % 11) as f64 * 0.05).collect();
        p.id = (0..p.len() as u64).collect();
        // All particles, then a block step with a quarter of them active.
        for block in [None, Some((|i| i % 4 == 1) as fn(u64) -> bool)] {
            let (input, one, rates) = forces_of_one(&p, boundary, block);
            for ranks in [2, 3, 4] {
                let got = forces_on_ranks(&input, boundary, ranks, block);
                let mut seen = vec![false; p.len()];
                for (r, (owned, tries)) in got.iter().enumerate() {
                    assert_eq!(*tries, 1, "{name}: the force halo asked {tries} times");
                    for &(s, v) in owned {
                        let a = one.acc[s];
                        let rate = if block.is_some() { rates[s] } else { 0.0 };
                        let want = [a[0], a[1], a[2], one.du_dt[s], one.v_sig[s], rate];
                        assert_eq!(
                            v.map(f64::to_bits),
                            want.map(f64::to_bits),
                            "{name}, {ranks} ranks, block {}: rank {r}, slot {s}: {v:?} against {want:?}",
                            block.is_some()
                        );
                        seen[s] = true;
                    }
                }
                let wanted = |s: usize| block.is_none_or(|f| f(one.id[s]));
                assert!(
                    (0..p.len()).all(|s| seen[s] == wanted(s)),
                    "{name}: the targets differ"
                );
            }
        }
    }
}

/// The whole of the distributed passes (`jeans::distributed::Rank`): the tree in parts
/// from the ranks' shares of the input, the particles moved with all their fields, the
/// density with its halo, the equation of state, the forces with theirs, and gravity on
/// the locally essential tree with softenings from h.
#[test]
fn the_distributed_passes_give_the_bits_of_one_process() {
    let mut p = plummer(15_000);
    p.u = (0..p.len()).map(|i| 0.5 + (i % 11) as f64 * 0.05).collect();
    let eos = EquationOfState::Adiabatic { gamma: 5.0 / 3.0 };
    let visc = ViscosityParams::default();
    let (mut tree, order) = Tree::build(
        &p.pos,
        DEFAULT_LEAF_SIZE,
        SplitRule::Midpoint,
        Boundary::Open,
    );
    let mut one = p.clone();
    one.permute(&order);
    compute_density_counted::<CubicSpline>(&tree, &mut one, &DensityParams::default(), None, None);
    apply_eos(&mut one, &eos);
    tree.update_h_max(&one.h);
    compute_hydro_forces::<CubicSpline>(&tree, &mut one, Some(&visc), None);
    let gp = GravityParams::default();
    let soft = |h: &[f64]| h.iter().map(|h| 0.5 * h).collect::<Vec<f64>>();
    let grav = fmm_gravity(&tree, &one.pos, &one.mass, &soft(&one.h), &gp).unwrap();
    let n = p.len();
    for ranks in [2, 3] {
        let slots = even_slots(n, ranks);
        let got = ThreadRanks::run(ranks, |comm| {
            let mine = subset_all(&p, slots[comm.rank()].clone());
            let mut rank = Rank::build(comm, &slots, &mine, Boundary::Open);
            rank.density::<CubicSpline>(&DensityParams::default(), None)
                .unwrap();
            apply_eos(&mut rank.own, &eos);
            rank.forces::<CubicSpline>(Some(&visc), None).unwrap();
            let g = rank.gravity(&gp, &soft(&rank.own.h), None).unwrap();
            (rank.tip.slots[comm.rank()].clone(), rank.own, g)
        });
        for (slots, own, g) in got {
            for (i, s) in slots.enumerate() {
                let (x, y) = (g.acc[i], grav.acc[s]);
                assert_eq!(
                    [x[0], x[1], x[2], g.pot[i]].map(f64::to_bits),
                    [y[0], y[1], y[2], grav.pot[s]].map(f64::to_bits),
                    "{ranks} ranks, slot {s}: gravity"
                );
                let a = own.acc[i];
                let b = one.acc[s];
                let got = [
                    own.h[i],
                    own.rho[i],
                    own.pressure[i],
                    a[0],
                    a[1],
                    a[2],
                    own.du_dt[i],
                    own.v_sig[i],
                ];
                let want = [
                    one.h[s],
                    one.rho[s],
                    one.pressure[s],
                    b[0],
                    b[1],
                    b[2],
                    one.du_dt[s],
                    one.v_sig[s],
                ];
                assert_eq!(
                    got.map(f64::to_bits),
                    want.map(f64::to_bits),
                    "{ranks} ranks, slot {s}: {got:?} against {want:?}"
                );
                assert_eq!(
                    own.id[i], one.id[s],
                    "{ranks} ranks, slot {s}: another particle"
                );
            }
        }
    }
}
