//! One-dimensional reference solutions: exact ones for the shock-tube tests, and a
//! converged numerical one for spherical collapse.
//!
//! * [`riemann`]: the Riemann problem of the Euler equations for an ideal gas (Toro 2009, ch. 4).
//! * [`isothermal`]: the Riemann problem of an isothermal gas, `P = c^2 rho`.
//! * [`lane_emden`]: the isothermal Lane-Emden solution and the Bonnor-Ebert sphere.
//! * [`shu`]: the expansion-wave collapse of the singular isothermal sphere (Shu 1977).
//! * [`spherical`]: not exact: 1D Lagrangian hydrodynamics of self-gravitating spheres, the
//!   reference of the Evrard collapse.
//!
//! The two Riemann solutions are self-similar: they depend on `x` and `t` only through
//! `xi = (x - x0) / t`, and are sampled by `sample(xi)`. The helpers below compare
//! particle data against such a reference.

pub mod isothermal;
pub mod lane_emden;
pub mod riemann;
pub mod shu;
pub mod spherical;

pub use isothermal::{IsothermalRiemann, IsothermalState};
pub use riemann::{IdealRiemann, PrimitiveState};

/// A non-linear wave of a Riemann fan, located by its speeds in `xi = (x - x0) / t`.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Wave {
    /// A discontinuity moving at `speed`.
    Shock {
        /// Shock speed.
        speed: f64,
    },
    /// A continuous fan between `head`, the edge facing the undisturbed state, and `tail`,
    /// the edge facing the star region (`head == tail` when the wave has zero strength).
    Rarefaction {
        /// Speed of the edge facing the undisturbed state.
        head: f64,
        /// Speed of the edge facing the star region.
        tail: f64,
    },
}

/// L1 norm of the difference between sampled values and a reference function, averaged over the
/// samples: `(1/n) sum |a_i - f(x_i)|`.
///
/// Returns NaN when `x` and `values` differ in length or are empty, so that a mistaken call fails
/// every `error < tolerance` check instead of passing on a truncated sample.
pub fn l1_error(x: &[f64], values: &[f64], reference: impl Fn(f64) -> f64) -> f64 {
    if x.len() != values.len() || x.is_empty() {
        return f64::NAN;
    }
    let sum: f64 = x
        .iter()
        .zip(values)
        .map(|(&xi, &ai)| (ai - reference(xi)).abs())
        .sum();
    sum / x.len() as f64
}

/// Means of `values` in `n_bins` equal bins of `x` over `[x_min, x_max]`, as
/// `(bin centre, mean)` pairs in increasing `x`; empty bins are skipped.
///
/// Points outside `[x_min, x_max]` (or with NaN `x`) are ignored; a point at `x_max` counts in
/// the last bin. Returns an empty vector when the lengths of `x` and `values` differ,
/// `n_bins == 0`, or the range is not finite with `x_min < x_max`.
pub fn binned_mean(
    x: &[f64],
    values: &[f64],
    x_min: f64,
    x_max: f64,
    n_bins: usize,
) -> Vec<(f64, f64)> {
    let valid_range = x_min.is_finite() && x_max.is_finite() && x_min < x_max;
    if x.len() != values.len() || n_bins == 0 || !valid_range {
        return Vec::new();
    }
    let width = (x_max - x_min) / n_bins as f64;
    let mut sum = vec![0.0; n_bins];
    let mut count = vec![0usize; n_bins];
    for (&xi, &vi) in x.iter().zip(values) {
        if !(xi >= x_min && xi <= x_max) {
            continue;
        }
        // `as usize` truncates toward zero; `min` puts x == x_max into the last bin.
        let k = (((xi - x_min) / width) as usize).min(n_bins - 1);
        sum[k] += vi;
        count[k] += 1;
    }
    (0..n_bins)
        .filter(|&k| count[k] > 0)
        .map(|k| (x_min + (k as f64 + 0.5) * width, sum[k] / count[k] as f64))
        .collect()
}

/// Integral of a piecewise-smooth `f` over `[breaks[0], breaks[last]]`, smooth between
/// consecutive (sorted) break points: composite 3-point Gauss–Legendre with `panels` panels per
/// piece. Gauss nodes are interior, so a jump at a break point never gets sampled on the wrong
/// side.
#[cfg(test)]
pub(crate) fn integrate_piecewise<const N: usize>(
    breaks: &[f64],
    panels: usize,
    f: impl Fn(f64) -> [f64; N],
) -> [f64; N] {
    let node = (0.6f64).sqrt();
    let rule = [(-node, 5.0 / 9.0), (0.0, 8.0 / 9.0), (node, 5.0 / 9.0)];
    let mut total = [0.0; N];
    for piece in breaks.windows(2) {
        let h = (piece[1] - piece[0]) / panels as f64;
        for i in 0..panels {
            let mid = piece[0] + (i as f64 + 0.5) * h;
            for &(t, w) in &rule {
                let value = f(mid + 0.5 * h * t);
                for k in 0..N {
                    total[k] += 0.5 * h * w * value[k];
                }
            }
        }
    }
    total
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Exact data give exactly zero error; a constant offset gives exactly that offset
    /// (up to rounding of the sum, 1e-15).
    #[test]
    fn l1_error_of_exact_and_offset_data() {
        let x: Vec<f64> = (0..100).map(|i| i as f64 * 0.01).collect();
        let exact: Vec<f64> = x.iter().map(|&xi| xi * xi).collect();
        assert_eq!(l1_error(&x, &exact, |xi| xi * xi), 0.0);
        let offset: Vec<f64> = exact.iter().map(|&v| v + 0.25).collect();
        assert!((l1_error(&x, &offset, |xi| xi * xi) - 0.25).abs() < 1e-15);
        // Signs alternate: |+-0.5| averages to 0.5, not 0.
        let alternating: Vec<f64> = exact
            .iter()
            .enumerate()
            .map(|(i, &v)| if i % 2 == 0 { v + 0.5 } else { v - 0.5 })
            .collect();
        assert!((l1_error(&x, &alternating, |xi| xi * xi) - 0.5).abs() < 1e-15);
    }

    /// Mismatched or empty input gives NaN, which fails any tolerance check.
    #[test]
    fn l1_error_rejects_bad_input_with_nan() {
        assert!(l1_error(&[0.0, 1.0], &[0.0], |_| 0.0).is_nan());
        assert!(l1_error(&[], &[], |_| 0.0).is_nan());
    }

    /// Bin means of hand-picked data are exact sums of a few dyadic numbers (tolerance 1e-15).
    #[test]
    fn binned_mean_averages_and_skips_empty_bins() {
        // Bins of width 0.25 on [0, 1]; bin 2 ([0.5, 0.75)) stays empty.
        let x = [0.1, 0.2, 0.3, 0.9, 1.0, -0.5, 1.5, f64::NAN];
        let v = [1.0, 3.0, 5.0, 7.0, 9.0, 100.0, 100.0, 100.0];
        let bins = binned_mean(&x, &v, 0.0, 1.0, 4);
        let expected = [(0.125, 2.0), (0.375, 5.0), (0.875, 8.0)];
        assert_eq!(bins.len(), expected.len());
        for (got, want) in bins.iter().zip(expected) {
            assert!((got.0 - want.0).abs() < 1e-15 && (got.1 - want.1).abs() < 1e-15);
        }
    }

    #[test]
    fn binned_mean_rejects_bad_input_with_empty_result() {
        assert!(binned_mean(&[0.5], &[1.0, 2.0], 0.0, 1.0, 4).is_empty());
        assert!(binned_mean(&[0.5], &[1.0], 0.0, 1.0, 0).is_empty());
        assert!(binned_mean(&[0.5], &[1.0], 1.0, 0.0, 4).is_empty());
        assert!(binned_mean(&[0.5], &[1.0], 0.0, f64::INFINITY, 4).is_empty());
    }

    /// The quadrature is exact for piecewise polynomials of degree <= 5 and never samples a jump
    /// on the wrong side (tolerance: rounding, 1e-14).
    #[test]
    fn piecewise_quadrature_handles_jumps() {
        // x^5 on [-1, 0], then a jump to 2 on (0, 3]: integral -1/6 + 6.
        let [i] = integrate_piecewise(&[-1.0, 0.0, 3.0], 7, |x| {
            [if x <= 0.0 { x.powi(5) } else { 2.0 }]
        });
        assert!((i - (6.0 - 1.0 / 6.0)).abs() < 1e-14, "{i}");
    }
}
