//! What the distributed form's halos cost: for R ranks (threads of this process), each
//! rank's halo and the bytes it sends per particle it owns in the density pass and the
//! force pass (`jeans::distributed::Rank`), against the replicated form's all-gather
//! (88 (R - 1) bytes per particle and step for the SPH passes). docs/scaling.md quotes it.
//!
//! `cargo run --release -p jeans --example halo_volume -- [n] [max ranks]`

use jeans::boundary::Boundary;
use jeans::distributed::Rank;
use jeans::domain::{even_slots, Communicator, ThreadRanks};
use jeans::hydro::density::{compute_density_counted, DensityParams};
use jeans::hydro::force::apply_eos;
use jeans::hydro::{EquationOfState, ViscosityParams};
use jeans::kernel::CubicSpline;
use jeans::tree::{SplitRule, Tree, DEFAULT_LEAF_SIZE};
use jeans::Particles;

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
    println!("{n} particles (Evrard-like ball, h solved); per rank: halo particles per own particle, bytes sent per own particle, asks");
    println!("ranks | density halo | density bytes | force halo | force bytes | asks | replicated all-gather bytes");
    for ranks in 2..=max_ranks {
        let slots = even_slots(n, ranks);
        let per: Vec<[f64; 5]> = ThreadRanks::run(ranks, |comm| {
            let mut v = Vec::new();
            for i in slots[comm.rank()].clone() {
                p.pack(i, &mut v);
            }
            let mine = Particles::from_packed(&v);
            let mut rank = Rank::build(comm, &slots, &mine, Boundary::Open);
            rank.density::<CubicSpline>(&DensityParams::default(), None)
                .unwrap();
            let d = rank.stats();
            apply_eos(
                &mut rank.own,
                &EquationOfState::Isothermal { sound_speed: 1.0 },
            );
            rank.forces::<CubicSpline>(Some(&ViscosityParams::default()), None)
                .unwrap();
            let f = rank.stats();
            let m = rank.own.len().max(1) as f64;
            [
                d.halo as f64 / d.asks as f64 / m,
                d.bytes_sent as f64 / m,
                (f.halo - d.halo) as f64 / (f.asks - d.asks) as f64 / m,
                (f.bytes_sent - d.bytes_sent) as f64 / m,
                f.asks as f64,
            ]
        });
        let mean = |k: usize| per.iter().map(|v| v[k]).sum::<f64>() / ranks as f64;
        let max = |k: usize| per.iter().map(|v| v[k]).fold(0.0, f64::max);
        println!(
            "{ranks} | {:.2} (max {:.2}) | {:.0} (max {:.0}) | {:.2} (max {:.2}) | {:.0} (max {:.0}) | {:.0} | {}",
            mean(0), max(0), mean(1), max(1), mean(2), max(2), mean(3), max(3), max(4), 88 * (ranks - 1)
        );
    }
}
