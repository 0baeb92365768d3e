//! A particle set's tight bounding box, grown particle by particle: what the tree's builders
//! and the bisection's vector loops ([`super::simd`]) share.

/// `(lo, hi)`.
pub(super) type Bounds = ([f64; 3], [f64; 3]);

/// The bounds of no particle (every `grow` replaces them).
pub(super) const EMPTY: Bounds = ([f64::INFINITY; 3], [f64::NEG_INFINITY; 3]);

#[inline(always)]
pub(super) fn grow(b: &mut Bounds, x: [f64; 3]) {
    // Comparisons rather than f64::min/max, whose NaN handling costs more than the rest of
    // the partition loop; both ignore a NaN coordinate alike.
    for k in 0..3 {
        b.0[k] = if x[k] < b.0[k] { x[k] } else { b.0[k] };
        b.1[k] = if x[k] > b.1[k] { x[k] } else { b.1[k] };
    }
}
