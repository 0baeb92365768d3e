//! `[time]`: end time and time-step criteria, and the [`TimestepParams`] they give.

use jeans::integrate::timestep::TimestepParams;

use super::table::section;
use super::text::toml_float;
use super::RunParams;

section! {
    /// `[time]`: end time and time-step criteria.
    [time] TimeSection {
        t_end: f64 = 0.2, dim Time, rule Real(">= 0"),
            "end time (simulated), {range}";
        courant: f64 = 0.3, rule Real("in (0, 1]"),
            "Courant factor, {range}";
        acceleration: f64 = 0.25, rule Real("> 0"),
            "acceleration time-step factor, {range}";
        energy: f64 = 0.3, rule Real("> 0"),
            "energy time-step factor, {range}";
        dt_min: f64 = 1e-12, dim Time, rule Real("> 0"),
            "smallest allowed time step, {range} and <= dt_max";
        dt_max: f64 = f64::INFINITY, dim Time, rule Compared(check_dt_max, "dt_min"),
            "largest allowed time step, > 0; inf = no cap";
        max_steps: u64 = 0, rule Any,
            "step limit; 0 = unlimited";
        bins: usize = 0, rule Int("in [0, 40]"),
            "individual time steps: levels of power-of-two bins below the longest step (each particle steps by its own criteria, with the neighbour limiter), {range}; 0 = one global step";
    }
}

/// `dt_max`: > 0 and >= dt_min; the only real allowed to be infinite.
fn check_dt_max(p: &RunParams) -> Option<String> {
    let t = &p.time;
    if t.dt_max.is_nan() {
        Some("NaN is not allowed; must be > 0 (inf is allowed)".to_owned())
    } else if t.dt_max <= 0.0 {
        Some("must be > 0 (inf is allowed)".to_owned())
    } else if t.dt_min.is_finite() && t.dt_min > 0.0 && t.dt_max < t.dt_min {
        Some(format!("must be >= dt_min ({})", toml_float(t.dt_min)))
    } else {
        None
    }
}

impl TimeSection {
    /// The time-step criteria.
    pub fn timestep_params(&self) -> TimestepParams {
        TimestepParams {
            courant: self.courant,
            acceleration: self.acceleration,
            energy: self.energy,
            dt_max: self.dt_max,
            dt_min: self.dt_min,
            bins: self.bins as u32,
        }
    }
}
