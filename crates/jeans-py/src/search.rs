//! Neighbour queries for `jeans.neighbours`: the k nearest other particles (best-first on
//! the tree, as `jeans::neighbours::knn_distance`, but keeping the indices), and all others
//! within a radius (the library's leaf range search, then the exact test). Ties in distance
//! are broken by the smaller input index, so the answer is unique and the same for any
//! thread count: each query is computed on its own.

use jeans::neighbours::ranges_within;
use jeans::tree::Tree;
use rayon::prelude::*;

/// The k nearest others of every particle: `(distances, input indices)`, `k` per particle in
/// input order, nearest first. `pos` is in tree order, `order[i]` the input index of tree
/// position `i`; needs `k < pos.len()`.
pub fn k_nearest(tree: &Tree, pos: &[[f64; 3]], order: &[usize], k: usize) -> (Vec<f64>, Vec<i64>) {
    let n = pos.len();
    let rows: Vec<Vec<(f64, usize)>> = (0..n)
        .into_par_iter()
        .map_init(
            || Vec::with_capacity(64),
            |stack: &mut Vec<(f64, u32)>, a| {
                // (squared distance, input index), sorted; at most k.
                let mut best: Vec<(f64, usize)> = Vec::with_capacity(k + 1);
                let bound = |best: &Vec<(f64, usize)>| {
                    if best.len() < k {
                        f64::INFINITY
                    } else {
                        best[k - 1].0
                    }
                };
                let x = pos[a];
                stack.clear();
                stack.push((0.0, 0));
                while let Some((d2, i)) = stack.pop() {
                    // `>`, not `>=`: a node at the bound may hold a tie of smaller index.
                    if d2 > bound(&best) {
                        continue;
                    }
                    let node = &tree.nodes[i as usize];
                    if node.is_leaf() {
                        for b in node.range() {
                            if b == a {
                                continue;
                            }
                            let d = tree.boundary.separation(x, pos[b]);
                            let key = (d[0] * d[0] + d[1] * d[1] + d[2] * d[2], order[b]);
                            if best.len() < k || key < best[k - 1] {
                                let at = best.partition_point(|e| *e < key);
                                best.insert(at, key);
                                best.truncate(k);
                            }
                        }
                    } else {
                        let (l, r) = (i + 1, node.right);
                        let dist = |j: u32| {
                            let m = &tree.nodes[j as usize];
                            tree.boundary.box_distance2(&x, &x, &m.lo, &m.hi)
                        };
                        let (dl, dr) = (dist(l), dist(r));
                        if dl < dr {
                            stack.push((dr, r));
                            stack.push((dl, l));
                        } else {
                            stack.push((dl, l));
                            stack.push((dr, r));
                        }
                    }
                }
                best
            },
        )
        .collect();
    let mut dist = vec![0.0; n * k];
    let mut idx = vec![0i64; n * k];
    for (a, row) in rows.into_iter().enumerate() {
        let i = order[a];
        for (j, (d2, b)) in row.into_iter().enumerate() {
            dist[i * k + j] = d2.sqrt();
            idx[i * k + j] = b as i64;
        }
    }
    (dist, idx)
}

/// Every other particle with `r < radius`, for each particle in input order, as CSR arrays
/// `(indptr, indices, distances)`; each row sorted by input index.
pub fn within_radius(
    tree: &Tree,
    pos: &[[f64; 3]],
    order: &[usize],
    radius: f64,
) -> (Vec<i64>, Vec<i64>, Vec<f64>) {
    let n = pos.len();
    let r2 = radius * radius;
    let rows: Vec<Vec<(usize, f64)>> = (0..n)
        .into_par_iter()
        .map_init(Vec::new, |ranges, a| {
            ranges.clear();
            let x = pos[a];
            ranges_within(tree, &x, &x, radius, ranges);
            let mut row = Vec::new();
            for range in ranges.iter() {
                for b in range.clone() {
                    let d = tree.boundary.separation(x, pos[b]);
                    let d2 = d[0] * d[0] + d[1] * d[1] + d[2] * d[2];
                    if b != a && d2 < r2 {
                        row.push((order[b], d2.sqrt()));
                    }
                }
            }
            row.sort_unstable_by_key(|e| e.0);
            row
        })
        .collect();
    // Rows back in input order.
    let mut by_input: Vec<Vec<(usize, f64)>> = vec![Vec::new(); n];
    for (a, row) in rows.into_iter().enumerate() {
        by_input[order[a]] = row;
    }
    let mut indptr = Vec::with_capacity(n + 1);
    let (mut indices, mut dist) = (Vec::new(), Vec::new());
    indptr.push(0i64);
    for row in by_input {
        for (b, d) in row {
            indices.push(b as i64);
            dist.push(d);
        }
        indptr.push(indices.len() as i64);
    }
    (indptr, indices, dist)
}

/// SPH interpolation of a `c`-component field (tree order, flat): `A_a = sum_b (m_b / rho_b)
/// A_b W(r_ab, h_a)` over `r_ab < 2 h_a`, the particle itself included (Monaghan 1992,
/// eq. 2.3 in gather form). Returns tree order, flat.
pub fn interpolate<K: jeans::kernel::Kernel>(
    tree: &Tree,
    pos: &[[f64; 3]],
    mass: &[f64],
    h: &[f64],
    rho: &[f64],
    field: &[f64],
    c: usize,
) -> Vec<f64> {
    let support = jeans::kernel::SUPPORT;
    let rows: Vec<Vec<f64>> = (0..pos.len())
        .into_par_iter()
        .map_init(Vec::new, |ranges, a| {
            ranges.clear();
            let x = pos[a];
            let r = support * h[a];
            ranges_within(tree, &x, &x, r, ranges);
            let mut out = vec![0.0; c];
            for range in ranges.iter() {
                for b in range.clone() {
                    let d = tree.boundary.separation(x, pos[b]);
                    let r2 = d[0] * d[0] + d[1] * d[1] + d[2] * d[2];
                    if r2 >= r * r {
                        continue;
                    }
                    let w = mass[b] / rho[b] * K::w(r2.sqrt(), h[a]);
                    for (o, v) in out.iter_mut().zip(&field[b * c..(b + 1) * c]) {
                        *o += w * v;
                    }
                }
            }
            out
        })
        .collect();
    rows.concat()
}
