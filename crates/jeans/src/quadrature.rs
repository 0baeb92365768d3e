//! Gauss–Legendre quadrature: the one rule behind the kernels' normalisation test, the
//! softening tests and the projected-kernel tables of the renders.

/// Nodes and weights of the `n`-point Gauss–Legendre rule on [-1, 1], by Newton iteration on
/// the Legendre polynomial P_n (no table to mistype).
pub fn gauss_legendre(n: usize) -> Vec<(f64, f64)> {
    (0..n)
        .map(|i| {
            let mut x = (std::f64::consts::PI * (i as f64 + 0.75) / (n as f64 + 0.5)).cos();
            let mut dp = 0.0;
            for _ in 0..100 {
                // P_n(x) and P_{n-1}(x) by the three-term recurrence.
                let (mut p0, mut p1) = (1.0, x);
                for k in 2..=n {
                    let kf = k as f64;
                    let p2 = ((2.0 * kf - 1.0) * x * p1 - (kf - 1.0) * p0) / kf;
                    p0 = p1;
                    p1 = p2;
                }
                dp = n as f64 * (x * p1 - p0) / (x * x - 1.0);
                let dx = p1 / dp;
                x -= dx;
                if dx.abs() < 1e-16 {
                    break;
                }
            }
            (x, 2.0 / ((1.0 - x * x) * dp * dp))
        })
        .collect()
}

/// `int_a^b f` by the rule `nodes` (from [`gauss_legendre`]) on `pieces` equal sub-intervals.
pub fn composite(
    f: impl Fn(f64) -> f64,
    a: f64,
    b: f64,
    pieces: usize,
    nodes: &[(f64, f64)],
) -> f64 {
    let step = (b - a) / pieces as f64;
    let mut sum = 0.0;
    for p in 0..pieces {
        let centre = a + (p as f64 + 0.5) * step;
        for &(x, w) in nodes {
            sum += 0.5 * step * w * f(centre + 0.5 * step * x);
        }
    }
    sum
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The n-point rule is exact for polynomials of degree <= 2n - 1 and not for 2n:
    /// int_{-1}^{1} x^k = 2/(k+1) for even k, 0 for odd k, to 1e-14.
    #[test]
    fn exact_to_degree_2n_minus_1() {
        for n in [3, 8, 16] {
            let nodes = gauss_legendre(n);
            let weights: f64 = nodes.iter().map(|&(_, w)| w).sum();
            assert!((weights - 2.0).abs() < 1e-14);
            for k in 0..=2 * n {
                let got: f64 = nodes.iter().map(|&(x, w)| w * x.powi(k as i32)).sum();
                let want = if k % 2 == 0 {
                    2.0 / (k as f64 + 1.0)
                } else {
                    0.0
                };
                if k < 2 * n {
                    assert!((got - want).abs() < 1e-14, "n {n}, x^{k}: {got} vs {want}");
                } else {
                    // The rule's error on x^2n: 7e-10 at n = 16, far above round-off.
                    assert!((got - want).abs() > 1e-12, "n {n} integrates x^{k} exactly");
                }
            }
        }
        // Composite: int_0^3 sin = 1 - cos 3.
        let nodes = gauss_legendre(8);
        let got = composite(f64::sin, 0.0, 3.0, 4, &nodes);
        assert!((got - (1.0 - 3.0f64.cos())).abs() < 1e-14);
    }
}
