//! Set-ups shared by the library's integration tests.

use jeans::Particles;

/// An Evrard-like cold gas ball, rho ~ 1/r, M = R = G = 1, at rest, u = 0.05 (a glass-free
/// stretched lattice: radii r = x^(3/2) of a lattice ball keep the mass per shell of 1/r).
pub fn evrard_ball(layers: usize) -> Particles {
    let mut pos = Vec::new();
    let d = 2.0 / layers as f64;
    for i in 0..layers {
        for j in 0..layers {
            for k in 0..layers {
                let x = [
                    -1.0 + (i as f64 + 0.5) * d,
                    -1.0 + (j as f64 + 0.5) * d,
                    -1.0 + (k as f64 + 0.5) * d,
                ];
                let r = (x[0] * x[0] + x[1] * x[1] + x[2] * x[2]).sqrt();
                if r < 1.0 && r > 0.0 {
                    let s = r.sqrt();
                    pos.push([x[0] * s, x[1] * s, x[2] * s]);
                }
            }
        }
    }
    let n = pos.len();
    let mut p = Particles::from_state(pos, vec![[0.0; 3]; n], vec![1.0 / n as f64; n]);
    p.u = vec![0.05; n];
    p
}
