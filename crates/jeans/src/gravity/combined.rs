//! One FMM solve over several kinds of bodies at once (gas with collisionless particles, and
//! later sinks): their union on a tree of its own, the results handed back to each kind in
//! its own order. Gas alone is solved on the SPH tree instead ([`super::fmm::fmm_gravity`]).

use super::fmm::{fmm_gravity, GravityParams};
use crate::boundary::Boundary;
use crate::tree::{SplitRule, Tree};

/// One kind of gravitating body: positions, masses and Plummer-equivalent softenings.
pub struct Bodies<'a> {
    pub pos: &'a [[f64; 3]],
    pub mass: &'a [f64],
    pub eps: Vec<f64>,
}

/// Accelerations and potentials of one kind, in its own order.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct Field {
    pub acc: Vec<[f64; 3]>,
    pub pot: Vec<f64>,
}

/// Gravity of every body on every body of `kinds` by one FMM solve on a tree over all of
/// them (built with `leaf_size` and `split`, as the SPH tree is). The kinds are joined in the
/// order given, so the result depends only on the bodies, not on how they are held.
pub fn fmm_gravity_of_union(
    kinds: &[Bodies],
    leaf_size: usize,
    split: SplitRule,
    boundary: Boundary,
    params: &GravityParams,
) -> Result<Vec<Field>, String> {
    let pos: Vec<[f64; 3]> = kinds.iter().flat_map(|k| k.pos).copied().collect();
    let mass: Vec<f64> = kinds.iter().flat_map(|k| k.mass).copied().collect();
    let eps: Vec<f64> = kinds.iter().flat_map(|k| &k.eps).copied().collect();
    let (tree, order) = Tree::build_with_masses(&pos, &mass, leaf_size, split, boundary);
    let tpos: Vec<[f64; 3]> = order.iter().map(|&i| pos[i]).collect();
    let tmass: Vec<f64> = order.iter().map(|&i| mass[i]).collect();
    let teps: Vec<f64> = order.iter().map(|&i| eps[i]).collect();
    let res = fmm_gravity(&tree, &tpos, &tmass, &teps, params)?;
    let n = pos.len();
    let (mut acc, mut pot) = (vec![[0.0; 3]; n], vec![0.0; n]);
    for (k, &i) in order.iter().enumerate() {
        acc[i] = res.acc[k];
        pot[i] = res.pot[k];
    }
    let mut start = 0;
    Ok(kinds
        .iter()
        .map(|k| {
            let range = start..start + k.pos.len();
            start = range.end;
            Field {
                acc: acc[range.clone()].to_vec(),
                pot: pot[range].to_vec(),
            }
        })
        .collect())
}
