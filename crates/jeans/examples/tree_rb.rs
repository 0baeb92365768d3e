// Throw-away: repeated tree builds in tree order (what a run pays each step).
use jeans::boundary::Boundary;
use jeans::tree::{SplitRule, Tree};
use std::time::Instant;
fn main() {
    let args: Vec<String> = std::env::args().collect();
    let n: usize = args[1].parse().unwrap();
    let reps: usize = args[2].parse().unwrap();
    let threads: usize = args[3].parse().unwrap();
    let (pos, _, mass) = jeans::ics::sphere::plummer(n, 1.0, 1.0, 100.0, 1);
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(threads)
        .build()
        .unwrap();
    pool.install(|| {
        let (_, order) =
            Tree::build_with_masses(&pos, &mass, 12, SplitRule::Midpoint, Boundary::Open);
        let tpos: Vec<[f64; 3]> = order.iter().map(|&i| pos[i]).collect();
        let tmass: Vec<f64> = order.iter().map(|&i| mass[i]).collect();
        let mut t = Vec::new();
        for _ in 0..reps {
            let t0 = Instant::now();
            let (tree, order) =
                Tree::build_with_masses(&tpos, &tmass, 12, SplitRule::Midpoint, Boundary::Open);
            t.push(t0.elapsed().as_secs_f64() * 1e6 / n as f64);
            std::hint::black_box((&tree, &order));
        }
        t.sort_by(f64::total_cmp);
        println!(
            "threads {threads}: min {:.3} median {:.3} us/particle",
            t[0],
            t[t.len() / 2]
        );
    });
}
