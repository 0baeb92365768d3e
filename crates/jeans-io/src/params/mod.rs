//! The run's TOML parameter file.
//!
//! A run is described by one TOML file with the sections `[simulation]`, `[units]`,
//! `[initial_conditions]`, `[hydro]`, `[gravity]`, `[sinks]`, `[tree]`, `[time]` and
//! `[output]`. Dimensional values are numbers in code units or, with `[units]`, quantity
//! strings (`"0.19 km/s"`) converted to code units on reading ([`jeans::units`]). Every key
//! is optional (an empty file is a valid run with all defaults); unknown keys and
//! sections are rejected so that a typo never silently falls back to a default.
//!
//! [`RunParams::from_toml_str`] / [`RunParams::from_file`] parse and then
//! [`RunParams::validate`] the file. Every failure is a [`ParamError`] whose
//! `Display` is one line naming the file, the line, the `[section] key` and the
//! offending value, e.g.
//!
//! ```text
//! params.toml:7: [hydro] sound_speed = -1: must be finite and > 0
//! params.toml:3:1: unknown key 'sound_sped' in [hydro] (did you mean 'sound_speed'? expected one of: kernel, eta, ...)
//! params.toml:4:9: [time] t_end: invalid type: string "abc", expected a float
//! ```
//!
//! [`RunParams::to_toml_string`] writes the complete parameter set (every key,
//! with a comment describing it) and reads back to the same value;
//! [`RunParams::flatten`] gives `"section:key" -> value` strings for snapshot
//! metadata.
//!
//! Every key is declared once, in its section's file (`simulation.rs`, `units.rs`,
//! `initial_conditions.rs`, `hydro.rs`, `gravity.rs`, `sinks.rs`, `tree.rs`, `time.rs`,
//! `output.rs`), as a row of the key table (`table.rs`): name, type, default, range or
//! allowed names, doc. The checks, the written TOML, the flat metadata, docs/parameters.md
//! and the unknown-key suggestions all come from those rows; beside them are the
//! conversions of each section to the solver's configuration (`RunParams::sph_config`,
//! `GravitySection::gravity_config`, `TimeSection::timestep_params`,
//! `SinksSection::sink_params`, `RunParams::setup_params`). The error rendering is
//! `errors.rs`; the reading of quantities `quantity.rs`.

use std::path::Path;

use jeans::units::Units;
use serde::{Deserialize, Serialize};
use toml::de::DeTable;
use toml::Spanned;

mod errors;
mod gravity;
mod hydro;
mod initial_conditions;
mod output;
mod quantity;
mod simulation;
mod sinks;
pub(crate) mod table;
mod text;
mod time;
mod tree;
mod units;

pub use errors::ParamError;
pub use gravity::GravitySection;
pub use hydro::{Eos, HydroSection, ViscositySwitch, KERNELS, KERNEL_NAMES};
pub use initial_conditions::{InitialConditionsSection, Lattice};
pub use output::OutputSection;
pub use simulation::SimulationSection;
pub use sinks::SinksSection;
pub use time::TimeSection;
pub use tree::TreeSection;
pub use units::UnitsSection;

use errors::{
    check_sections_are_tables, data_error, find_key, line_col, quote_value, syntax_error,
};
use quantity::with_units;
use table::Key;
use text::toml_float;

/// [`RunParams`] from its sections, in file order, with the list of their names
/// (`SECTIONS`) and key tables (`TABLES`).
macro_rules! run_params {
    ($($field:ident: $Section:ident,)*) => {
        /// Every parameter of a run. `Default` is the run an empty file describes.
        #[derive(Clone, Debug, PartialEq, Default, Deserialize, Serialize)]
        #[serde(deny_unknown_fields, default)]
        pub struct RunParams {
            $(pub $field: $Section,)*
        }

        /// The section names, in file order.
        const SECTIONS: &[&str] = &[$(stringify!($field),)*];

        /// The key table of each section of [`SECTIONS`].
        const TABLES: &[&[Key]] = &[$($Section::KEYS,)*];
    };
}

run_params! {
    simulation: SimulationSection,
    units: UnitsSection,
    initial_conditions: InitialConditionsSection,
    hydro: HydroSection,
    gravity: GravitySection,
    sinks: SinksSection,
    tree: TreeSection,
    time: TimeSection,
    output: OutputSection,
}

impl RunParams {
    /// Parses and validates a parameter file's text; `path` is only used in
    /// error messages.
    pub fn from_toml_str(text: &str, path: &str) -> Result<RunParams, ParamError> {
        let doc = DeTable::parse(text).map_err(|e| syntax_error(&e, text, path))?;
        // A section given as an array (`[[hydro]]`, `hydro = [...]`) would be
        // read by serde as a field-by-position sequence; refuse it up front.
        check_sections_are_tables(&doc, text, path)?;
        // [units] first: the other sections' quantities are converted with it.
        let units = read_units(&doc, text, path)?;
        let mut params = with_units(units.clone(), || {
            RunParams::deserialize(toml::de::Deserializer::from(doc.clone()))
        })
        .map_err(|e| data_error(&e, &doc, text, path))?;
        if let Some(u) = &units {
            if find_key(&doc, "gravity", "g").is_none() {
                params.gravity.g = u.g_code;
            }
        }
        params.validate(text, path)?;
        if let Some(u) = &units {
            // A given g agrees (validate): the derived one is used.
            params.gravity.g = u.g_code;
        }
        Ok(params)
    }

    /// The run's physical units; `None` for code units (or a `[units]` that `validate`
    /// refuses).
    pub fn physical_units(&self) -> Option<Units> {
        self.units.resolve().ok().flatten()
    }

    /// Reads, parses and validates a parameter file.
    pub fn from_file(path: &Path) -> Result<RunParams, ParamError> {
        let shown = path.display().to_string();
        let bytes = std::fs::read(path).map_err(|source| ParamError::Io {
            path: shown.clone(),
            source,
        })?;
        match String::from_utf8(bytes) {
            Ok(text) => Self::from_toml_str(&text, &shown),
            Err(e) => {
                let (line, column) = line_col(e.as_bytes(), e.utf8_error().valid_up_to());
                Err(ParamError::Parse {
                    path: shown,
                    line,
                    column,
                    message: "the file is not valid UTF-8 text".to_owned(),
                })
            }
        }
    }

    /// Checks every value's range. `text` is the file the parameters came from
    /// (used to report the line and the value as written; may be `""`).
    /// Reports the earliest offending key in the file (keys absent from the
    /// file, i.e. defaults, last).
    pub fn validate(&self, text: &str, path: &str) -> Result<(), ParamError> {
        let problems = self.problems();
        if problems.is_empty() {
            return Ok(());
        }
        let doc = DeTable::parse(text).ok();
        let mut best: Option<(usize, ParamError)> = None;
        for (section, key, why) in problems {
            let found = doc.as_ref().and_then(|d| find_key(d, section, key)).map(
                |(key_span, value_span)| {
                    let (line, _) = line_col(text.as_bytes(), key_span.start);
                    let value = text.get(value_span).map(quote_value).unwrap_or_default();
                    (line, value)
                },
            );
            let (line, value) = match found {
                Some((line, value)) if !value.is_empty() => (line, value),
                Some((line, _)) => (line, self.value_text(section, key)),
                None => (0, self.value_text(section, key)),
            };
            let rank = if line == 0 { usize::MAX } else { line };
            if best.as_ref().is_none_or(|(r, _)| rank < *r) {
                best = Some((
                    rank,
                    ParamError::Invalid {
                        path: path.to_owned(),
                        line,
                        key: format!("{section}.{key}"),
                        value,
                        why,
                    },
                ));
            }
        }
        match best {
            Some((_, err)) => Err(err),
            None => Ok(()),
        }
    }

    /// Flat `"section:key" -> value` strings of every parameter (defaults
    /// included), in file order. Strings are unquoted; numbers are written as
    /// in TOML (`1.0`, `1e-12`, `inf`); an unset `eta` is `"default"`.
    pub fn flatten(&self) -> Vec<(String, String)> {
        table::keys()
            .map(|k| (format!("{}:{}", k.section, k.name), (k.get)(self).plain()))
            .collect()
    }

    /// The whole parameter set as TOML, every key with a comment describing
    /// it. Reads back (`from_toml_str`) to an equal `RunParams`. An unset
    /// `eta` is written as a comment (TOML has no null).
    pub fn to_toml_string(&self) -> String {
        let mut out = String::from(
            "# Jeans run parameters: every key, with the value used for this run.\n\
             # Any key may be left out of a parameter file to take its default.\n",
        );
        let mut section = "";
        for key in table::keys() {
            if key.section != section {
                section = key.section;
                out.push_str(&format!("\n[{section}]\n"));
            }
            out.push_str(&format!("# {}\n", key.comment()));
            match (key.get)(self).toml() {
                Some(v) => out.push_str(&format!("{} = {v}\n", key.name)),
                None => out.push_str(&format!(
                    "# {} is unset: the kernel's default is used\n",
                    key.name
                )),
            }
        }
        out
    }

    /// The value of `section.key` in TOML syntax (for messages about defaults).
    fn value_text(&self, section: &str, key: &str) -> String {
        table::keys()
            .find(|k| k.section == section && k.name == key)
            .map(|k| (k.get)(self).toml().unwrap_or_else(|| "(unset)".to_owned()))
            .unwrap_or_default()
    }

    /// Every out-of-range value as `(section, key, why)`, in the order of
    /// [`table::check_order`] (the `[units]` checks last).
    fn problems(&self) -> Vec<(&'static str, &'static str, String)> {
        let mut problems: Vec<_> = table::check_order()
            .into_iter()
            .filter_map(|k| k.check(self).map(|why| (k.section, k.name, why)))
            .collect();
        match self.units.resolve() {
            Err((key, why)) => problems.push(("units", key, why)),
            Ok(Some(u)) => {
                let g = self.gravity.g;
                if !((g - u.g_code).abs() <= 1e-3 * u.g_code) {
                    problems.push((
                        "gravity",
                        "g",
                        format!(
                            "conflicts with [units], by which G = {} in code units (leave g out)",
                            toml_float(u.g_code)
                        ),
                    ));
                }
            }
            Ok(None) => {}
        }
        problems
    }

    /// The built-in default problem of `jeans run` without a parameter file: the method's
    /// founding case, an isothermal cloud collapsing under its own gravity (the rotating
    /// cloud of Boss & Bodenheimer 1979 in code units, 17 000 particles, to 0.8 free-fall
    /// times). The same run as examples/collapse/params.toml, which a test checks.
    pub fn builtin_default() -> RunParams {
        let mut p = RunParams::default();
        p.simulation.name = "collapse".into();
        p.initial_conditions.kind = "collapse".into();
        p.initial_conditions.resolution = 32;
        p.hydro.kernel = "wendland_c2".into();
        p.hydro.eos = "isothermal".into();
        p.hydro.sound_speed = 0.3225;
        p.gravity.enabled = true;
        p.gravity.softening = 0.01;
        p.gravity.adaptive_softening = true;
        p.time.t_end = 0.9;
        p.output.snapshot_interval = 0.1;
        p
    }
}

/// The `[units]` section alone, resolved (errors located like every other).
fn read_units(
    doc: &Spanned<DeTable<'_>>,
    text: &str,
    path: &str,
) -> Result<Option<Units>, ParamError> {
    // No deny_unknown_fields: the other sections are checked by the full pass.
    #[derive(Deserialize, Default)]
    #[serde(default)]
    struct UnitsOnly {
        units: UnitsSection,
    }
    let only = UnitsOnly::deserialize(toml::de::Deserializer::from(doc.clone()))
        .map_err(|e| data_error(&e, doc, text, path))?;
    match only.units.resolve() {
        Ok(u) => Ok(u),
        Err(_) => {
            let p = RunParams {
                units: only.units,
                ..RunParams::default()
            };
            p.validate(text, path)?;
            Ok(None)
        }
    }
}

#[cfg(test)]
mod tests;

#[cfg(test)]
mod docs_tests;
