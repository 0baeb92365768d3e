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

/// The first field and particle where two states differ (None: the same bits).
#[allow(dead_code)] // not every test file compares states
pub fn difference(a: &Particles, b: &Particles) -> Option<String> {
    if a == b {
        return None;
    }
    if a.len() != b.len() {
        return Some(format!("{} particles against {}", a.len(), b.len()));
    }
    type Field = fn(&Particles, usize) -> Vec<f64>;
    let fields: [(&str, Field); 11] = [
        ("pos", |p, i| p.pos[i].to_vec()),
        ("vel", |p, i| p.vel[i].to_vec()),
        ("acc", |p, i| p.acc[i].to_vec()),
        ("h", |p, i| vec![p.h[i]]),
        ("rho", |p, i| vec![p.rho[i]]),
        ("u", |p, i| vec![p.u[i]]),
        ("du_dt", |p, i| vec![p.du_dt[i]]),
        ("pot", |p, i| vec![p.pot[i]]),
        ("alpha", |p, i| vec![p.alpha[i]]),
        ("div_v", |p, i| vec![p.div_v[i]]),
        ("v_sig", |p, i| vec![p.v_sig[i]]),
    ];
    for i in 0..a.len() {
        if a.id[i] != b.id[i] {
            return Some(format!("particle order differs at {i}"));
        }
        for (name, f) in &fields {
            if f(a, i) != f(b, i) {
                return Some(format!(
                    "{name} of particle {} differs: {:?} vs {:?}",
                    a.id[i],
                    f(a, i),
                    f(b, i)
                ));
            }
        }
    }
    Some("a field not compared here differs".into())
}
