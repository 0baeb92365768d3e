//! What the distributed form's halos cost: for R ranks (threads of this process), each
//! rank's halo and the bytes it sends per particle it owns, for the density pass and the
//! force pass, against the replicated form's all-gather (88 (R - 1) bytes per particle and
//! step for the SPH passes). docs/scaling.md quotes it.
//!
//! `cargo run --release -p jeans --example halo_volume -- [n] [max ranks]`

use jeans::boundary::Boundary;
use jeans::domain::{Communicator, ThreadRanks};
use jeans::hydro::density::{compute_density_counted, first_searches, DensityParams, GROUP_SIZE};
use jeans::hydro::force::WALK_LEAF;
use jeans::kernel::{CubicSpline, SUPPORT};
use jeans::tree::distributed::{build_midpoint_in_parts, Part};
use jeans::tree::essential::{essential_tree, symmetric_searches, Reach, Searches};
use jeans::tree::{SplitRule, Tree, DEFAULT_LEAF_SIZE};
use jeans::Particles;
use std::ops::Range;

/// An Evrard-like ball (rho ~ 1/r) on a stretched lattice, h from one density solve.
fn ball(n: usize) -> Particles {
    let layers = ((n as f64 * 6.0 / std::f64::consts::PI).cbrt()).round() as usize;
    let d = 2.0 / layers as f64;
    let mut pos = Vec::new();
    for i in 0..layers {
        for j in 0..layers {
            for k in 0..layers {
                let x = [i, j, k].map(|c| -1.0 + (c as f64 + 0.5) * d);
                let r = (x[0] * x[0] + x[1] * x[1] + x[2] * x[2]).sqrt();
                if r < 1.0 && r > 0.0 {
                    pos.push(x.map(|c| c * r.sqrt()));
                }
            }
        }
    }
    let m = pos.len();
    let mut p = Particles::from_state(pos, vec![[0.0; 3]; m], vec![1.0 / m as f64; m]);
    let (tree, order) = Tree::build(
        &p.pos,
        DEFAULT_LEAF_SIZE,
        SplitRule::Midpoint,
        Boundary::Open,
    );
    let mut t = p.clone();
    t.permute(&order);
    t.h = jeans::neighbours::knn_distance(&tree, &t.pos, 50)
        .iter()
        .map(|d| 0.5 * d)
        .collect();
    compute_density_counted::<CubicSpline>(&tree, &mut t, &DensityParams::default(), None, None);
    for (q, &i) in order.iter().enumerate() {
        p.h[i] = t.h[q];
    }
    p
}

fn main() {
    let args: Vec<usize> = std::env::args()
        .skip(1)
        .filter_map(|a| a.parse().ok())
        .collect();
    let n = args.first().copied().unwrap_or(100_000);
    let max_ranks = args.get(1).copied().unwrap_or(8);
    let p = ball(n);
    let n = p.len();
    println!("{n} particles (Evrard-like ball, h solved); per rank: halo particles per own particle, bytes sent per own particle");
    println!("ranks | density halo | density bytes | force halo | force bytes | replicated all-gather bytes");
    for ranks in 2..=max_ranks {
        let slots: Vec<Range<usize>> = (0..ranks)
            .map(|r| r * n / ranks..(r + 1) * n / ranks)
            .collect();
        let per: Vec<[f64; 4]> = std::thread::scope(|s| {
            let hs: Vec<_> = ThreadRanks::new(ranks)
                .into_iter()
                .map(|comm| {
                    let (slots, p) = (&slots, &p);
                    s.spawn(move || {
                        let r = slots[comm.rank()].clone();
                        let part = Part {
                            x: std::array::from_fn(|k| {
                                p.pos[r.clone()].iter().map(|x| x[k]).collect()
                            }),
                            idx: r.clone().map(|i| i as u32).collect(),
                        };
                        let mut tip = build_midpoint_in_parts(
                            &comm,
                            slots,
                            part,
                            DEFAULT_LEAF_SIZE,
                            Some(GROUP_SIZE),
                        );
                        let mut v = Vec::new();
                        for &i in &tip.part.idx {
                            p.pack(i as usize, &mut v);
                        }
                        let own = Particles::from_packed(&v);
                        tip.update_h_max(&own.h);
                        let gather = Searches {
                            reach: &[],
                            h_scale: 0.0,
                            whole_below: 0,
                        };
                        let bare = essential_tree(
                            &comm,
                            &tip,
                            Boundary::Open,
                            DEFAULT_LEAF_SIZE,
                            gather,
                            0,
                            |_, _| {},
                        );
                        // The density's first searches with the margin of tests/halo.rs.
                        let first: Vec<Reach> =
                            first_searches(&bare.tree, &own, &DensityParams::default(), None)
                                .into_iter()
                                .map(|q| Reach { r: 1.3 * q.r, ..q })
                                .collect();
                        let pack8 = |i: usize, out: &mut Vec<f64>| {
                            out.extend(own.pos[i]);
                            out.extend(own.vel[i]);
                            out.extend([own.mass[i], own.h[i]]);
                        };
                        let dens = essential_tree(
                            &comm,
                            &tip,
                            Boundary::Open,
                            DEFAULT_LEAF_SIZE,
                            Searches {
                                reach: &first,
                                ..gather
                            },
                            8,
                            pack8,
                        );
                        let sym = symmetric_searches(&bare, SUPPORT, None);
                        let forces = Searches {
                            reach: &sym,
                            h_scale: SUPPORT,
                            whole_below: WALK_LEAF,
                        };
                        // The force pass's 15 values (position, velocity, mass, h, rho, Omega,
                        // P, c_s, div v, curl v, alpha).
                        let pack15 = |i: usize, out: &mut Vec<f64>| {
                            pack8(i, out);
                            out.extend([
                                own.rho[i],
                                own.omega[i],
                                own.pressure[i],
                                own.sound_speed[i],
                                own.div_v[i],
                                own.curl_v[i],
                                own.alpha[i],
                            ]);
                        };
                        let frc = essential_tree(
                            &comm,
                            &tip,
                            Boundary::Open,
                            DEFAULT_LEAF_SIZE,
                            forces,
                            15,
                            pack15,
                        );
                        let m = own.len().max(1) as f64;
                        [
                            (dens.slot.len() - dens.own.len()) as f64 / m,
                            dens.bytes_sent as f64 / m,
                            (frc.slot.len() - frc.own.len()) as f64 / m,
                            frc.bytes_sent as f64 / m,
                        ]
                    })
                })
                .collect();
            hs.into_iter().map(|h| h.join().unwrap()).collect()
        });
        let mean = |k: usize| per.iter().map(|v| v[k]).sum::<f64>() / ranks as f64;
        let max = |k: usize| per.iter().map(|v| v[k]).fold(0.0, f64::max);
        println!(
            "{ranks} | {:.2} (max {:.2}) | {:.0} (max {:.0}) | {:.2} (max {:.2}) | {:.0} (max {:.0}) | {}",
            mean(0), max(0), mean(1), max(1), mean(2), max(2), mean(3), max(3), 88 * (ranks - 1)
        );
    }
}
