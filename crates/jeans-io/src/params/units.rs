//! `[units]`: the physical units of the code's mass, length and time.

use jeans::units::{parse_quantity, Dim, Units};

use super::quantity::UnitSpec;
use super::table::section;

section! {
    /// `[units]`: the physical units of the code's mass, length and time. All empty (the
    /// default) = code units: values are plain numbers and snapshots state 1 g, 1 cm, 1 s.
    /// With `mass` and `length` set, the time unit is `time`, or `length / velocity`, or (both
    /// empty) the one giving G = 1 in code units, as PHANTOM does. `[gravity] g` then follows
    /// from the units (given anyway, it must agree to 0.1%), and the dimensional parameters
    /// accept quantities such as `"0.19 km/s"` besides numbers in code units.
    [units] UnitsSection {
        mass: String = String::new(), read UnitSpec, rule Any,
            "mass unit: a name (\"Msun\", \"g\", \"kg\") or a quantity (\"1e4 Msun\"), a bare number in grams; all four empty = code units";
        length: String = String::new(), read UnitSpec, rule Any,
            "length unit (\"pc\", \"au\", \"km\", \"cm\", ...), a bare number in cm";
        time: String = String::new(), read UnitSpec, rule Any,
            "time unit (\"Myr\", \"yr\", \"s\", ...), a bare number in s; time and velocity both empty = the time unit giving G = 1";
        velocity: String = String::new(), read UnitSpec, rule Any,
            "velocity unit instead of time (\"km/s\"): time unit = length / velocity";
    }
}

impl UnitsSection {
    /// Whether any unit is given (otherwise the run is in code units).
    pub fn is_set(&self) -> bool {
        [&self.mass, &self.length, &self.time, &self.velocity]
            .iter()
            .any(|v| !v.trim().is_empty())
    }

    /// The run's units (`None`: code units), or the `(key, why)` of the first bad key.
    pub fn resolve(&self) -> Result<Option<Units>, (&'static str, String)> {
        if !self.is_set() {
            return Ok(None);
        }
        let (mass, mass_name) = unit_value("mass", &self.mass, Dim::MASS, "g")?;
        let (length, length_name) = unit_value("length", &self.length, Dim::LENGTH, "cm")?;
        let time = opt_unit("time", &self.time, Dim::TIME, "s")?;
        let velocity = opt_unit("velocity", &self.velocity, Dim::VELOCITY, "cm/s")?;
        let mut u = match (time, velocity) {
            (Some(_), Some(_)) => {
                return Err((
                    "velocity",
                    "give the time unit or the velocity unit, not both".to_owned(),
                ))
            }
            (Some((t, name)), None) => Units {
                time_name: Some(name),
                ..Units::from_mass_length_time(mass, length, t)
            },
            (None, Some((v, _))) => Units {
                time_name: None,
                ..Units::from_mass_length_time(mass, length, length / v)
            },
            (None, None) => Units::with_unit_g(mass, length),
        };
        u.mass_name = mass_name;
        u.length_name = length_name;
        if !(u.g_code.is_finite() && u.g_code > 0.0) {
            return Err((
                "mass",
                format!(
                    "G in these units is {:e}: outside the floating-point range",
                    u.g_code
                ),
            ));
        }
        Ok(Some(u))
    }
}

/// A required `[units]` key: its cgs value and its label.
fn unit_value(
    key: &'static str,
    text: &str,
    dim: Dim,
    cgs_name: &str,
) -> Result<(f64, String), (&'static str, String)> {
    opt_unit(key, text, dim, cgs_name)?.ok_or_else(|| {
        (
            key,
            "a mass and a length unit are both needed in [units] (or leave [units] empty for code units)"
                .to_owned(),
        )
    })
}

/// An optional `[units]` key (`None` when empty).
fn opt_unit(
    key: &'static str,
    text: &str,
    dim: Dim,
    cgs_name: &str,
) -> Result<Option<(f64, String)>, (&'static str, String)> {
    let t = text.trim();
    if t.is_empty() {
        return Ok(None);
    }
    let q = parse_quantity(t).map_err(|e| (key, e.to_string()))?;
    if q.has_unit && q.dim != dim {
        return Err((key, format!("expected {}, got {}", dim.describe(), q.dim)));
    }
    if !(q.cgs.is_finite() && q.cgs > 0.0) {
        return Err((key, "must be finite and > 0".to_owned()));
    }
    let name = if !q.has_unit {
        format!("{t} {cgs_name}")
    } else {
        t.to_owned()
    };
    Ok(Some((q.cgs, name)))
}
