//! `[gravity]`: self-gravity by the fast multipole method, and the [`GravityConfig`] it gives.

use jeans::gravity::fmm::{GravityParams, Precision};
use jeans::sim::GravityConfig;

use super::table::section;

section! {
    /// `[gravity]`: self-gravity by the fast multipole method.
    [gravity] GravitySection {
        enabled: bool = false, rule Any,
            "self-gravity on/off (open boundaries only)";
        g: f64 = 1.0, dim Gravity, rule Real("> 0"),
            "Newton's constant in code units, {range}; with [units] it follows from them (leave out, or it must agree to 0.1%)";
        softening: f64 = 0.01, dim Length, rule Real("> 0"),
            "Plummer-equivalent softening of the gas (kernel support 3 eps), {range}";
        adaptive_softening: bool = false, rule Any,
            "gas softening eps = 2h/3 (support = the SPH kernel's) with the Price & Monaghan (2007) correction, instead of softening";
        order: usize = GravityParams::default().order, rule Int("in [1, 8]"),
            "multipole expansion order, {range}";
        theta: f64 = GravityParams::default().theta, rule Real("in (0, 1)"),
            "opening angle of the multipole acceptance criterion, {range}";
        tolerance: f64 = 0.0, rule Real("in [0, 1)"),
            "relative force tolerance of the accuracy-driven acceptance (99th percentile error ~ tolerance), {range}; 0 = theta alone";
        precision: String = Precision::default().name().to_owned(), rule OneOf(Precision::NAMES),
            "arithmetic of the near leaf pairs, {names}: mixed takes those beyond the softening in f32, with FMM leaves of 64 (accelerations move by ~1e-6 of themselves; momentum conserved to f32 round-off), double is all f64";
    }
}

impl GravitySection {
    /// The FMM and softening (None when off).
    pub fn gravity_config(&self) -> Option<GravityConfig> {
        let precision = Precision::parse(&self.precision).expect("checked by its rule");
        self.enabled.then(|| GravityConfig {
            params: GravityParams {
                order: self.order,
                theta: self.theta,
                tolerance: (self.tolerance > 0.0).then_some(self.tolerance),
                g: self.g,
                precision,
                leaf_size: precision.default_leaf_size(),
                ..Default::default()
            },
            softening: self.softening,
            collisionless_softening: self.softening,
            adaptive_softening: self.adaptive_softening,
        })
    }
}
