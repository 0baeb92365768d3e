//! SPH gradient, divergence and curl of any particle field, in the difference forms of
//! Monaghan (1992, ARA&A 30, 543, eqs. 2.9–2.11):
//! `rho_a (grad A)_a = sum_b m_b (A_b - A_a) grad_a W_ab`, and likewise for `div` and `curl`.
//! [`OperatorForm::LinearExact`] replaces the `rho_a` normalisation by the matrix
//! `M_a = sum_b m_b (r_b - r_a) (x) grad_a W_ab` (Price 2012 §2.4; Bonet & Lok 1999), which is
//! exact for linear fields on any particle arrangement at the cost of a 3x3 inverse.
//!
//! They use each particle's converged `h` and `rho` (run the density solve first) and gather
//! over `|r_ab| < 2 h_a`.

use crate::kernel::{Kernel, SUPPORT};
use crate::neighbours::ranges_within;
use crate::tree::Tree;
use crate::Particles;
use rayon::prelude::*;

/// Normalisation of the difference operators.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Default)]
pub enum OperatorForm {
    /// Divide by `rho_a` (Monaghan 1992).
    #[default]
    Difference,
    /// Multiply by the inverse of the moment matrix `M_a`: exact for linear fields.
    LinearExact,
}

type Mat3 = [[f64; 3]; 3];

/// For every particle, `T_ij = sum_b m_b (F_b - F_a)_i d_j W_ab(h_a)` for the `C`-component
/// field `field` and, for the linear-exact form, `M_ij = sum_b m_b (r_b - r_a)_i d_j W_ab`.
fn sums<K: Kernel, const C: usize>(
    tree: &Tree,
    p: &Particles,
    field: &[[f64; C]],
) -> Vec<([[f64; 3]; C], Mat3)> {
    tree.leaves
        .par_iter()
        .flat_map_iter(|&leaf| {
            let node = &tree.nodes[leaf as usize];
            let hmax = p.h[node.range()].iter().cloned().fold(0.0, f64::max);
            let mut ranges = Vec::new();
            ranges_within(tree, &node.lo, &node.hi, SUPPORT * hmax, &mut ranges);
            node.range()
                .map(|a| {
                    let mut t = [[0.0; 3]; C];
                    let mut m = [[0.0; 3]; 3];
                    let r2max = (SUPPORT * p.h[a]).powi(2);
                    for r in &ranges {
                        for b in r.clone() {
                            let d = tree.boundary.separation(p.pos[a], p.pos[b]);
                            let r2 = d[0] * d[0] + d[1] * d[1] + d[2] * d[2];
                            if r2 >= r2max || b == a {
                                continue;
                            }
                            // grad_a W_ab = (r_a - r_b) (1/r) dW/dr; d = r_a - r_b.
                            let g = p.mass[b] * K::grad_over_r(r2.sqrt(), p.h[a]);
                            let gw = [g * d[0], g * d[1], g * d[2]];
                            for i in 0..C {
                                let df = field[b][i] - field[a][i];
                                for j in 0..3 {
                                    t[i][j] += df * gw[j];
                                }
                            }
                            for i in 0..3 {
                                for j in 0..3 {
                                    m[i][j] -= d[i] * gw[j];
                                }
                            }
                        }
                    }
                    (t, m)
                })
                .collect::<Vec<_>>()
        })
        .collect()
}

/// The Jacobian `J_ik = dF_i/dx_k` from the sums: `T = J M`.
fn jacobian<const C: usize>(
    t: &[[f64; 3]; C],
    m: &Mat3,
    rho: f64,
    form: OperatorForm,
) -> [[f64; 3]; C] {
    match form {
        OperatorForm::Difference => {
            let mut j = *t;
            for row in j.iter_mut() {
                for v in row.iter_mut() {
                    *v /= rho;
                }
            }
            j
        }
        OperatorForm::LinearExact => {
            let inv = invert3(m);
            let mut j = [[0.0; 3]; C];
            for i in 0..C {
                for k in 0..3 {
                    j[i][k] = (0..3).map(|l| t[i][l] * inv[l][k]).sum();
                }
            }
            j
        }
    }
}

/// Inverse of a 3x3 matrix by cofactors; a singular matrix (fewer than 3 non-coplanar
/// neighbours) gives zeros, so the operator returns 0 rather than infinity.
fn invert3(m: &Mat3) -> Mat3 {
    let c = |i: usize, j: usize| {
        let (i1, i2) = ((i + 1) % 3, (i + 2) % 3);
        let (j1, j2) = ((j + 1) % 3, (j + 2) % 3);
        m[i1][j1] * m[i2][j2] - m[i1][j2] * m[i2][j1]
    };
    let det = m[0][0] * c(0, 0) + m[0][1] * c(0, 1) + m[0][2] * c(0, 2);
    let scale = m.iter().flatten().map(|v| v.abs()).fold(0.0, f64::max);
    if !(det.abs() > 1e-12 * scale * scale * scale) {
        return [[0.0; 3]; 3];
    }
    let mut inv = [[0.0; 3]; 3];
    for i in 0..3 {
        for j in 0..3 {
            inv[i][j] = c(j, i) / det;
        }
    }
    inv
}

/// `(grad A)_a` of a scalar field.
pub fn gradient<K: Kernel>(
    tree: &Tree,
    p: &Particles,
    field: &[f64],
    form: OperatorForm,
) -> Vec<[f64; 3]> {
    let f: Vec<[f64; 1]> = field.iter().map(|&v| [v]).collect();
    sums::<K, 1>(tree, p, &f)
        .iter()
        .enumerate()
        .map(|(a, (t, m))| jacobian(t, m, p.rho[a], form)[0])
        .collect()
}

/// `(div F)_a` of a vector field.
pub fn divergence<K: Kernel>(
    tree: &Tree,
    p: &Particles,
    field: &[[f64; 3]],
    form: OperatorForm,
) -> Vec<f64> {
    sums::<K, 3>(tree, p, field)
        .iter()
        .enumerate()
        .map(|(a, (t, m))| {
            let j = jacobian(t, m, p.rho[a], form);
            j[0][0] + j[1][1] + j[2][2]
        })
        .collect()
}

/// `(curl F)_a` of a vector field: `(curl F)_k = eps_kij dF_j/dx_i`.
pub fn curl<K: Kernel>(
    tree: &Tree,
    p: &Particles,
    field: &[[f64; 3]],
    form: OperatorForm,
) -> Vec<[f64; 3]> {
    sums::<K, 3>(tree, p, field)
        .iter()
        .enumerate()
        .map(|(a, (t, m))| {
            let j = jacobian(t, m, p.rho[a], form);
            [j[2][1] - j[1][2], j[0][2] - j[2][0], j[1][0] - j[0][1]]
        })
        .collect()
}
