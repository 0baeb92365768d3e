//! `[sinks]`: sink particles, and the [`SinkParams`] they give.

use jeans::sinks::SinkParams;

use super::table::{real_rule, section};
use super::RunParams;

section! {
    /// `[sinks]`: sink particles (Bate, Bonnell & Price 1995): gas denser than `rho_create`
    /// that passes the creation checks becomes a sink, and sinks accrete the bound gas within
    /// `r_acc`.
    [sinks] SinksSection {
        enabled: bool = false, rule Custom(check_enabled),
            "sink particles form and accrete (needs [gravity] enabled)";
        rho_create: f64 = 0.0, dim Density, rule Custom(check_rho_create),
            "creation threshold density, above the initial maximum; required when enabled";
        r_acc: f64 = 0.0, dim Length, rule Custom(check_r_acc),
            "accretion radius of new sinks (the creation group's radius), > 0; required when enabled";
        r_crit: f64 = 0.0, dim Length, rule Real(">= 0"),
            "no new sink within this distance of an existing one, {range}; 0 = r_acc";
        f_acc: f64 = 0.8, rule Real("in (0, 1]"),
            "gas inside f_acc r_acc is accreted without checks, {range}";
        softening: f64 = 0.0, dim Length, rule Real(">= 0"),
            "Plummer-equivalent softening of sink-gas gravity, {range}";
        sink_sink_softening: f64 = 0.0, dim Length, rule Real(">= 0"),
            "Plummer-equivalent softening of sink-sink gravity, {range}";
    }
}

fn check_enabled(p: &RunParams) -> Option<String> {
    (p.sinks.enabled && !p.gravity.enabled).then(|| "needs [gravity] enabled = true".to_owned())
}

/// A value required (> 0) when sinks are on, and checked when given anyway.
fn required(p: &RunParams, x: f64) -> Option<String> {
    (p.sinks.enabled || x != 0.0)
        .then(|| real_rule(x, x > 0.0, "finite and > 0"))
        .flatten()
}

fn check_rho_create(p: &RunParams) -> Option<String> {
    required(p, p.sinks.rho_create)
}

fn check_r_acc(p: &RunParams) -> Option<String> {
    required(p, p.sinks.r_acc)
}

impl SinksSection {
    /// The sink rules (None when off).
    pub fn sink_params(&self) -> Option<SinkParams> {
        self.enabled.then_some(SinkParams {
            rho_create: self.rho_create,
            r_acc: self.r_acc,
            r_crit: (self.r_crit > 0.0).then_some(self.r_crit),
            f_acc: self.f_acc,
            softening: self.softening,
            sink_sink_softening: self.sink_sink_softening,
        })
    }
}
