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

use std::ops::Range;
use std::path::Path;

use jeans::units::{parse_quantity, Dim, Units};
use serde::{Deserialize, Serialize};
use toml::de::{DeTable, DeValue};
use toml::Spanned;

const IC_KINDS: &[&str] = &jeans::problems::Kind::NAMES;
const LATTICES: &[&str] = &["glass", "cubic"];
const IC_BOUNDARIES: &[&str] = &["auto", "periodic", "open"];
const KERNELS: &[&str] = &["wendland_c2", "cubic_spline", "wendland_c4", "wendland_c6"];
const EOS_NAMES: &[&str] = &["isothermal", "adiabatic", "barotropic"];
const VISCOSITY_SWITCHES: &[&str] = &["constant", "cullen_dehnen"];
const TREE_SPLITS: &[&str] = &jeans::tree::SplitRule::NAMES;

/// The section names, in file order.
const SECTIONS: &[&str] = &[
    "simulation",
    "units",
    "initial_conditions",
    "hydro",
    "gravity",
    "sinks",
    "tree",
    "time",
    "output",
];

/// Longest value text quoted in an error message.
const MAX_VALUE_CHARS: usize = 60;

/// Every parameter of a run. `Default` is the run an empty file describes.
#[derive(Clone, Debug, PartialEq, Default, Deserialize, Serialize)]
#[serde(deny_unknown_fields, default)]
pub struct RunParams {
    pub simulation: SimulationSection,
    pub units: UnitsSection,
    pub initial_conditions: InitialConditionsSection,
    pub hydro: HydroSection,
    pub gravity: GravitySection,
    pub sinks: SinksSection,
    pub tree: TreeSection,
    pub time: TimeSection,
    pub output: OutputSection,
}

/// `[simulation]`: run-wide settings.
#[derive(Clone, Debug, PartialEq, Deserialize, Serialize)]
#[serde(deny_unknown_fields, default)]
pub struct SimulationSection {
    /// Run name (logs, snapshot metadata). Default `"jeans"`.
    pub name: String,
    /// Worker threads; 0 = all cores. Default 0.
    pub threads: usize,
}

impl Default for SimulationSection {
    fn default() -> Self {
        Self {
            name: "jeans".to_owned(),
            threads: 0,
        }
    }
}

/// `[units]`: the physical units of the code's mass, length and time. All empty (the
/// default) = code units: values are plain numbers and snapshots state 1 g, 1 cm, 1 s.
/// With `mass` and `length` set, the time unit is `time`, or `length / velocity`, or (both
/// empty) the one giving G = 1 in code units, as PHANTOM does. `[gravity] g` then follows
/// from the units (given anyway, it must agree to 0.1%), and the dimensional parameters
/// accept quantities such as `"0.19 km/s"` besides numbers in code units.
#[derive(Clone, Debug, PartialEq, Default, Deserialize, Serialize)]
#[serde(deny_unknown_fields, default)]
pub struct UnitsSection {
    /// Mass unit: a name (`"Msun"`) or quantity (`"1e4 Msun"`); a bare number is in grams.
    #[serde(deserialize_with = "quantity::unit_spec")]
    pub mass: String,
    /// Length unit (`"pc"`, `"au"`, `"3.0857e18 cm"`); a bare number is in centimetres.
    #[serde(deserialize_with = "quantity::unit_spec")]
    pub length: String,
    /// Time unit (`"Myr"`); a bare number is in seconds.
    #[serde(deserialize_with = "quantity::unit_spec")]
    pub time: String,
    /// Velocity unit instead of `time` (`"km/s"`); a bare number is in cm/s.
    #[serde(deserialize_with = "quantity::unit_spec")]
    pub velocity: String,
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

/// Deserializers of the dimensional parameters: a number in code units, or a quantity
/// string converted with the units of the file being read ([`PARSE_UNITS`]).
mod quantity {
    use super::{toml_string, PARSE_UNITS, QUANTITY_MARK};
    use jeans::units::{parse_quantity, quantity_to_code, Dim};
    use serde::de::{self, Deserializer, Visitor};
    use std::fmt;

    struct Dimensional(Dim);

    impl Visitor<'_> for Dimensional {
        type Value = f64;

        fn expecting(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
            write!(
                f,
                "a number (code units) or a quantity such as \"{}\"",
                super::example(self.0)
            )
        }

        fn visit_f64<E: de::Error>(self, v: f64) -> Result<f64, E> {
            Ok(v)
        }

        fn visit_i64<E: de::Error>(self, v: i64) -> Result<f64, E> {
            Ok(v as f64)
        }

        fn visit_u64<E: de::Error>(self, v: u64) -> Result<f64, E> {
            Ok(v as f64)
        }

        fn visit_str<E: de::Error>(self, v: &str) -> Result<f64, E> {
            let units = PARSE_UNITS.with(|u| u.borrow().clone());
            parse_quantity(v)
                .and_then(|q| quantity_to_code(&q, self.0, units.as_ref()))
                .map_err(|e| E::custom(format!("{QUANTITY_MARK}{}: {e}", toml_string(v))))
        }
    }

    macro_rules! dimensional {
        ($($name:ident = $dim:expr),* $(,)?) => {$(
            pub fn $name<'de, D: Deserializer<'de>>(d: D) -> Result<f64, D::Error> {
                d.deserialize_any(Dimensional($dim))
            }
        )*};
    }

    dimensional!(
        density = Dim::DENSITY,
        velocity = Dim::VELOCITY,
        pressure = Dim::PRESSURE,
        time = Dim::TIME,
        length = Dim::LENGTH,
        gravity = Dim::GRAVITY,
        mass = Dim::MASS,
        angular_velocity = Dim::ANGULAR_VELOCITY,
    );

    struct UnitSpec;

    impl Visitor<'_> for UnitSpec {
        type Value = String;

        fn expecting(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
            f.write_str("a unit name such as \"pc\" or a number in cgs")
        }

        fn visit_f64<E: de::Error>(self, v: f64) -> Result<String, E> {
            Ok(super::toml_float(v))
        }

        fn visit_i64<E: de::Error>(self, v: i64) -> Result<String, E> {
            Ok(v.to_string())
        }

        fn visit_u64<E: de::Error>(self, v: u64) -> Result<String, E> {
            Ok(v.to_string())
        }

        fn visit_str<E: de::Error>(self, v: &str) -> Result<String, E> {
            Ok(v.to_owned())
        }
    }

    /// A `[units]` value: a string, or a number (cgs) kept as its text.
    pub fn unit_spec<'de, D: Deserializer<'de>>(d: D) -> Result<String, D::Error> {
        d.deserialize_any(UnitSpec)
    }
}

/// An example quantity of a dimension, for documentation and messages.
fn example(dim: Dim) -> &'static str {
    match dim {
        Dim::DENSITY => "1e-14 g/cm^3",
        Dim::VELOCITY => "0.19 km/s",
        Dim::PRESSURE => "1e-12 dyn/cm^2",
        Dim::TIME => "0.3 Myr",
        Dim::LENGTH => "5 au",
        Dim::GRAVITY => "6.674e-8 cm^3/(g s^2)",
        Dim::MASS => "50 Msun",
        Dim::ANGULAR_VELOCITY => "7.2e-13 s^-1",
        _ => "1 g",
    }
}

/// Marks a quantity's error message (`= "value": why`) for [`data_error`], which then writes
/// `[section] key = "value": why`.
const QUANTITY_MARK: &str = "= ";

thread_local! {
    /// The units of the file being deserialized (serde gives a field no other context).
    static PARSE_UNITS: std::cell::RefCell<Option<Units>> = const { std::cell::RefCell::new(None) };
}

/// Runs `f` with `units` as the units quantity strings are converted with.
fn with_units<T>(units: Option<Units>, f: impl FnOnce() -> T) -> T {
    struct Reset;
    impl Drop for Reset {
        fn drop(&mut self) {
            PARSE_UNITS.with(|u| *u.borrow_mut() = None);
        }
    }
    PARSE_UNITS.with(|u| *u.borrow_mut() = units);
    let _reset = Reset;
    f()
}

/// `[initial_conditions]`: which problem to set up and how.
#[derive(Clone, Debug, PartialEq, Deserialize, Serialize)]
#[serde(deny_unknown_fields, default)]
pub struct InitialConditionsSection {
    /// `"isothermal_shock"` (default), `"sod"`, `"uniform_box"`, `"collapse"` or `"file"`.
    pub kind: String,
    /// `file`: HDF5 initial conditions in the snapshot layout (relative paths are taken
    /// from the parameter file's folder).
    pub file: String,
    /// `file`: `"auto"` (default: what the file states, or periodic when its BoxSize holds
    /// every particle), `"periodic"` (BoxSize) or `"open"`.
    pub boundary: String,
    /// Lattice/glass layers per unit length on the dense side (particles per
    /// side for `uniform_box`), in [4, 4096]. Default 32.
    pub resolution: usize,
    /// Random seed (glass generation, jitter, velocities). Default 1.
    pub seed: u64,
    /// `"glass"` (default) or `"cubic"`.
    pub lattice: String,
    /// `uniform_box` density, > 0. Default 1.0.
    #[serde(deserialize_with = "quantity::density")]
    pub density: f64,
    /// `uniform_box` random displacement in lattice spacings, in [0, 0.5]. Default 0.
    pub jitter: f64,
    /// `uniform_box` Gaussian velocity dispersion per component, >= 0. Default 0.
    #[serde(deserialize_with = "quantity::velocity")]
    pub velocity_dispersion: f64,
    /// `turbulent_cloud`: about this many particles, in [100, 1e9]. Default 30000.
    pub particles: usize,
    /// `turbulent_cloud` mass, > 0. Default 1.
    #[serde(deserialize_with = "quantity::mass")]
    pub mass: f64,
    /// `turbulent_cloud` radius, > 0. Default 1.
    #[serde(deserialize_with = "quantity::length")]
    pub radius: f64,
    /// `turbulent_cloud`: `alpha_vir = 2 E_kin / |E_grav|` of the turbulence, >= 0.
    /// Default 2 (Bate et al. 2003: E_kin = |E_grav|).
    pub virial_parameter: f64,
    /// `turbulent_cloud`: `n` of `P(k) ~ k^-n`. Default 4.
    pub spectral_index: f64,
    /// `turbulent_cloud`: zeta, 1 solenoidal .. 0 compressive, in [0, 1]. Default 1.
    pub solenoidal_fraction: f64,
    /// `turbulent_cloud`: velocity grid cells per side, in [8, 1024]. Default 64.
    pub turbulence_grid: usize,
    /// `turbulent_cloud`: solid-body angular speed about z. Default 0.
    #[serde(deserialize_with = "quantity::angular_velocity")]
    pub omega: f64,
}

impl Default for InitialConditionsSection {
    fn default() -> Self {
        Self {
            kind: "isothermal_shock".to_owned(),
            file: String::new(),
            boundary: "auto".to_owned(),
            resolution: 32,
            seed: 1,
            lattice: "glass".to_owned(),
            density: 1.0,
            jitter: 0.0,
            velocity_dispersion: 0.0,
            particles: 30_000,
            mass: 1.0,
            radius: 1.0,
            virial_parameter: 2.0,
            spectral_index: 4.0,
            solenoidal_fraction: 1.0,
            turbulence_grid: 64,
            omega: 0.0,
        }
    }
}

/// `[hydro]`: SPH kernel, equation of state, viscosity, smoothing lengths.
#[derive(Clone, Debug, PartialEq, Deserialize, Serialize)]
#[serde(deny_unknown_fields, default)]
pub struct HydroSection {
    /// `"wendland_c2"` (default), `"cubic_spline"`, `"wendland_c4"` or `"wendland_c6"`.
    pub kernel: String,
    /// Smoothing-length factor h = eta (m/rho)^(1/3), in [0.8, 3.0];
    /// `None` (key absent) = the kernel's default.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub eta: Option<f64>,
    /// `"isothermal"` (default), `"adiabatic"` or `"barotropic"`.
    pub eos: String,
    /// Isothermal sound speed, > 0. Default 1.0.
    #[serde(deserialize_with = "quantity::velocity")]
    pub sound_speed: f64,
    /// Adiabatic index, > 1. Default 5/3.
    pub gamma: f64,
    /// Barotropic critical density, > 0. Default 1e10.
    #[serde(deserialize_with = "quantity::density")]
    pub rho_crit: f64,
    /// Artificial viscosity on/off. Default true.
    pub viscosity: bool,
    /// Viscosity alpha, >= 0. Default 1.0.
    pub alpha: f64,
    /// Viscosity beta, >= 0. Default 2.0.
    pub beta: f64,
    /// Balsara switch on/off (constant alpha only). Default true.
    pub balsara: bool,
    /// `"constant"` (default: `alpha` with Balsara) or `"cullen_dehnen"`: each particle's
    /// own alpha from the time-dependent switch of Cullen & Dehnen 2010 (docs/viscosity.md).
    pub viscosity_switch: String,
    /// cullen_dehnen: the floor of alpha, in [0, alpha_max]. Default 0.
    pub alpha_min: f64,
    /// cullen_dehnen: the ceiling of alpha, > 0. Default 1.
    pub alpha_max: f64,
    /// cullen_dehnen: sigma of the decay time h / (sigma c), > 0. Default 0.1.
    pub alpha_decay: f64,
    /// Relative tolerance of the h iteration, in (0, 0.1). Default 1e-4.
    pub h_tolerance: f64,
    /// Maximum Newton iterations for h, >= 1. Default 60.
    pub max_h_iterations: usize,
    /// Wendland self-contribution bias correction. Default true.
    pub wendland_bias_correction: bool,
    /// Pressure of a medium around the gas, >= 0 (0 = vacuum, the default): the momentum
    /// equation uses `P - P_ext`, so a free surface is held by it (a Bonnor-Ebert sphere).
    #[serde(deserialize_with = "quantity::pressure")]
    pub external_pressure: f64,
}

impl Default for HydroSection {
    fn default() -> Self {
        Self {
            kernel: "wendland_c2".to_owned(),
            eta: None,
            eos: "isothermal".to_owned(),
            sound_speed: 1.0,
            gamma: 5.0 / 3.0,
            rho_crit: 1e10,
            viscosity: true,
            alpha: 1.0,
            beta: 2.0,
            balsara: true,
            viscosity_switch: "constant".to_owned(),
            alpha_min: 0.0,
            alpha_max: 1.0,
            alpha_decay: 0.1,
            h_tolerance: 1e-4,
            max_h_iterations: 60,
            wendland_bias_correction: true,
            external_pressure: 0.0,
        }
    }
}

/// `[tree]`: the neighbour tree.
#[derive(Clone, Debug, PartialEq, Deserialize, Serialize)]
#[serde(deny_unknown_fields, default)]
pub struct TreeSection {
    /// Maximum particles per leaf, in [1, 1024]. Default 12.
    pub leaf_size: usize,
    /// `"midpoint"` (default), `"median"`, or agglomerative clustering: `"cluster-centroid"`,
    /// `"cluster-ward"`, `"cluster-radius"` (docs/tree-study.md).
    pub split: String,
}

impl Default for TreeSection {
    fn default() -> Self {
        Self {
            leaf_size: jeans::tree::DEFAULT_LEAF_SIZE,
            split: "midpoint".to_owned(),
        }
    }
}

/// `[time]`: end time and time-step criteria.
#[derive(Clone, Debug, PartialEq, Deserialize, Serialize)]
#[serde(deny_unknown_fields, default)]
pub struct TimeSection {
    /// End time (simulated), >= 0. Default 0.2.
    #[serde(deserialize_with = "quantity::time")]
    pub t_end: f64,
    /// Courant factor, in (0, 1]. Default 0.3.
    pub courant: f64,
    /// Acceleration criterion factor, > 0. Default 0.25.
    pub acceleration: f64,
    /// Energy criterion factor, > 0. Default 0.3.
    pub energy: f64,
    /// Smallest allowed step, > 0 and <= dt_max. Default 1e-12.
    #[serde(deserialize_with = "quantity::time")]
    pub dt_min: f64,
    /// Largest allowed step, > 0; `inf` (default) = no cap.
    #[serde(deserialize_with = "quantity::time")]
    pub dt_max: f64,
    /// Step limit; 0 (default) = unlimited.
    pub max_steps: u64,
    /// Individual time steps: levels of power-of-two bins below the longest step, in
    /// [0, 40]; 0 = one global step. Default 0.
    pub bins: usize,
}

impl Default for TimeSection {
    fn default() -> Self {
        Self {
            t_end: 0.2,
            courant: 0.3,
            acceleration: 0.25,
            energy: 0.3,
            dt_min: 1e-12,
            dt_max: f64::INFINITY,
            max_steps: 0,
            bins: 0,
        }
    }
}

/// `[gravity]`: self-gravity by the fast multipole method.
#[derive(Clone, Debug, PartialEq, Deserialize, Serialize)]
#[serde(deny_unknown_fields, default)]
pub struct GravitySection {
    /// Self-gravity on or off. Default false.
    pub enabled: bool,
    /// Newton's constant in code units, > 0. Default 1.
    #[serde(deserialize_with = "quantity::gravity")]
    pub g: f64,
    /// Plummer-equivalent softening of the gas (support 3 eps), > 0. Default 0.01.
    #[serde(deserialize_with = "quantity::length")]
    pub softening: f64,
    /// Gas softening from h (eps = 2h/3, the SPH support) with the energy-conserving
    /// correction of Price & Monaghan 2007, instead of `softening`. Default false.
    pub adaptive_softening: bool,
    /// Multipole expansion order, in [1, 8]. Default 5.
    pub order: usize,
    /// Opening angle, in (0, 1). Default 0.55 (`GravityParams::default`).
    pub theta: f64,
    /// Relative force tolerance of the accuracy-driven acceptance, in [0, 1); 0 = the
    /// geometric criterion (theta) alone. Default 0.
    pub tolerance: f64,
}

impl Default for GravitySection {
    fn default() -> Self {
        Self {
            enabled: false,
            g: 1.0,
            softening: 0.01,
            adaptive_softening: false,
            order: jeans::gravity::fmm::GravityParams::default().order,
            theta: jeans::gravity::fmm::GravityParams::default().theta,
            tolerance: 0.0,
        }
    }
}

/// `[sinks]`: sink particles (Bate, Bonnell & Price 1995): gas denser than `rho_create`
/// that passes the creation checks becomes a sink, and sinks accrete the bound gas within
/// `r_acc`. Lengths and densities in code units.
#[derive(Clone, Debug, PartialEq, Deserialize, Serialize)]
#[serde(deny_unknown_fields, default)]
pub struct SinksSection {
    /// Sinks form and accrete. Default false.
    pub enabled: bool,
    /// Creation threshold density, > the initial maximum density. Required when enabled.
    #[serde(deserialize_with = "quantity::density")]
    pub rho_create: f64,
    /// Accretion radius of new sinks, > 0. Required when enabled.
    #[serde(deserialize_with = "quantity::length")]
    pub r_acc: f64,
    /// No new sink within this distance of an existing one, >= 0; 0 (default) = r_acc.
    #[serde(deserialize_with = "quantity::length")]
    pub r_crit: f64,
    /// Gas inside `f_acc r_acc` is accreted without checks, in (0, 1]. Default 0.8.
    pub f_acc: f64,
    /// Plummer-equivalent softening of sink-gas gravity, >= 0. Default 0.
    #[serde(deserialize_with = "quantity::length")]
    pub softening: f64,
    /// Plummer-equivalent softening of sink-sink gravity, >= 0. Default 0.
    #[serde(deserialize_with = "quantity::length")]
    pub sink_sink_softening: f64,
}

impl Default for SinksSection {
    fn default() -> Self {
        Self {
            enabled: false,
            rho_create: 0.0,
            r_acc: 0.0,
            r_crit: 0.0,
            f_acc: 0.8,
            softening: 0.0,
            sink_sink_softening: 0.0,
        }
    }
}

/// `[output]`: snapshots.
#[derive(Clone, Debug, PartialEq, Deserialize, Serialize)]
#[serde(deny_unknown_fields, default)]
pub struct OutputSection {
    /// Output directory. Default `"output"`.
    pub directory: String,
    /// Simulated time between snapshots, > 0. Default 0.05.
    #[serde(deserialize_with = "quantity::time")]
    pub snapshot_interval: f64,
    /// Snapshot file name prefix. Default `"snapshot"`.
    pub snapshot_prefix: String,
    /// Steps between checkpoints; 0 (default) = by wall time only.
    pub checkpoint_every_steps: u64,
    /// Wall-clock minutes between checkpoints, >= 0; 0 = by steps only. Default 30.
    pub checkpoint_every_minutes: f64,
}

impl Default for OutputSection {
    fn default() -> Self {
        Self {
            directory: "output".to_owned(),
            snapshot_interval: 0.05,
            snapshot_prefix: "snapshot".to_owned(),
            checkpoint_every_steps: 0,
            checkpoint_every_minutes: 30.0,
        }
    }
}

/// Why a parameter file was rejected. `Display` is always a single line.
#[derive(Debug, thiserror::Error)]
pub enum ParamError {
    /// I/O error reading the file.
    #[error("{path}: cannot read parameter file: {source}")]
    Io {
        path: String,
        source: std::io::Error,
    },
    /// TOML syntax, unknown key, wrong type. `line`/`column` are 1-based (0 if
    /// unknown); `message` names the `[section] key` and, where there is one,
    /// the offending value.
    #[error("{}", located(.path, *.line, *.column, .message))]
    Parse {
        path: String,
        line: usize,
        column: usize,
        message: String,
    },
    /// A value out of range. `key` is the dotted path (`"hydro.sound_speed"`),
    /// `value` the value as written in the file (TOML syntax, so strings are
    /// quoted), `line` the 1-based line of the key (0 if the key is absent from
    /// the file, e.g. a default).
    #[error("{}", located(.path, *.line, 0, &format!("{} = {}: {}", bracket_key(.key), .value, .why)))]
    Invalid {
        path: String,
        line: usize,
        key: String,
        value: String,
        why: String,
    },
}

/// `path:line:col: message`, dropping a position part that is 0 (unknown).
fn located(path: &str, line: usize, column: usize, message: &str) -> String {
    match (line, column) {
        (0, _) => format!("{path}: {message}"),
        (l, 0) => format!("{path}:{l}: {message}"),
        (l, c) => format!("{path}:{l}:{c}: {message}"),
    }
}

/// `"hydro.sound_speed"` -> `"[hydro] sound_speed"`.
fn bracket_key(key: &str) -> String {
    match key.split_once('.') {
        Some((section, rest)) => format!("[{section}] {rest}"),
        None => format!("[{key}]"),
    }
}

/// A parameter value, for writing TOML and flat strings.
enum Val<'a> {
    Str(&'a str),
    Real(f64),
    Int(u64),
    Bool(bool),
    OptReal(Option<f64>),
}

impl Val<'_> {
    /// TOML syntax; `None` for an unset optional (no TOML representation).
    fn toml(&self) -> Option<String> {
        Some(match self {
            Val::Str(s) => toml_string(s),
            Val::Real(x) | Val::OptReal(Some(x)) => toml_float(*x),
            Val::Int(n) => n.to_string(),
            Val::Bool(b) => b.to_string(),
            Val::OptReal(None) => return None,
        })
    }

    /// Plain text (strings unquoted), for snapshot metadata.
    fn plain(&self) -> String {
        match self {
            Val::Str(s) => (*s).to_owned(),
            Val::OptReal(None) => "default".to_owned(),
            other => other.toml().unwrap_or_default(),
        }
    }
}

struct Entry<'a> {
    section: &'static str,
    key: &'static str,
    val: Val<'a>,
    doc: String,
}

/// The comment of a dimensional key: its doc, its dimension and an example quantity.
fn dimensional(doc: &str, dim: Dim) -> String {
    format!(
        "{doc}; {}: code units, or with [units] e.g. \"{}\"",
        dim.describe(),
        example(dim)
    )
}

/// `"a" | "b" | "c"`, for the comment above a name-valued key.
fn names(allowed: &[&str]) -> String {
    allowed
        .iter()
        .map(|a| format!("\"{a}\""))
        .collect::<Vec<_>>()
        .join(" | ")
}

fn usize_val(n: usize) -> Val<'static> {
    Val::Int(u64::try_from(n).unwrap_or(u64::MAX))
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
        self.entries()
            .iter()
            .map(|e| (format!("{}:{}", e.section, e.key), e.val.plain()))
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
        for e in self.entries() {
            if e.section != section {
                section = e.section;
                out.push_str(&format!("\n[{section}]\n"));
            }
            out.push_str(&format!("# {}\n", e.doc));
            match e.val.toml() {
                Some(v) => out.push_str(&format!("{} = {v}\n", e.key)),
                None => out.push_str(&format!(
                    "# {} is unset: the kernel's default is used\n",
                    e.key
                )),
            }
        }
        out
    }

    /// The value of `section.key` in TOML syntax (for messages about defaults).
    fn value_text(&self, section: &str, key: &str) -> String {
        self.entries()
            .iter()
            .find(|e| e.section == section && e.key == key)
            .map(|e| e.val.toml().unwrap_or_else(|| "(unset)".to_owned()))
            .unwrap_or_default()
    }

    /// Every parameter, in file order.
    fn entries(&self) -> Vec<Entry<'_>> {
        let s = &self.simulation;
        let ic = &self.initial_conditions;
        let h = &self.hydro;
        let tr = &self.tree;
        let t = &self.time;
        let o = &self.output;
        let gr = &self.gravity;
        let sk = &self.sinks;
        let u = &self.units;
        let e = |section, key, val, doc: &str| Entry {
            section,
            key,
            val,
            doc: doc.to_owned(),
        };
        vec![
            e(
                "simulation",
                "name",
                Val::Str(&s.name),
                "run name, used in logs and snapshot metadata",
            ),
            e(
                "simulation",
                "threads",
                usize_val(s.threads),
                "worker threads; 0 = all cores",
            ),
            e("units", "mass", Val::Str(&u.mass), "mass unit: a name (\"Msun\", \"g\", \"kg\") or a quantity (\"1e4 Msun\"), a bare number in grams; all four empty = code units"),
            e("units", "length", Val::Str(&u.length), "length unit (\"pc\", \"au\", \"km\", \"cm\", ...), a bare number in cm"),
            e("units", "time", Val::Str(&u.time), "time unit (\"Myr\", \"yr\", \"s\", ...), a bare number in s; time and velocity both empty = the time unit giving G = 1"),
            e("units", "velocity", Val::Str(&u.velocity), "velocity unit instead of time (\"km/s\"): time unit = length / velocity"),
            e(
                "initial_conditions",
                "kind",
                Val::Str(&ic.kind),
                &names(IC_KINDS),
            ),
            e(
                "initial_conditions",
                "file",
                Val::Str(&ic.file),
                "kind = \"file\": HDF5 initial conditions (Jeans, SWIFT or GADGET), relative to this file's folder",
            ),
            e(
                "initial_conditions",
                "boundary",
                Val::Str(&ic.boundary),
                &format!("kind = \"file\": {}; auto = as the file states, else periodic when its BoxSize holds every particle", names(IC_BOUNDARIES)),
            ),
            e(
                "initial_conditions",
                "resolution",
                usize_val(ic.resolution),
                "layers per unit length on the dense side (uniform_box: per side), in [4, 4096]",
            ),
            e(
                "initial_conditions",
                "seed",
                Val::Int(ic.seed),
                "random seed",
            ),
            e(
                "initial_conditions",
                "lattice",
                Val::Str(&ic.lattice),
                &names(LATTICES),
            ),
            e(
                "initial_conditions",
                "density",
                Val::Real(ic.density),
                &dimensional("uniform_box: density, > 0", Dim::DENSITY),
            ),
            e(
                "initial_conditions",
                "jitter",
                Val::Real(ic.jitter),
                "uniform_box: random displacement in lattice spacings, in [0, 0.5]",
            ),
            e(
                "initial_conditions",
                "velocity_dispersion",
                Val::Real(ic.velocity_dispersion),
                &dimensional("uniform_box: velocity dispersion per component, >= 0", Dim::VELOCITY),
            ),
            e(
                "initial_conditions",
                "particles",
                usize_val(ic.particles),
                "turbulent_cloud: about this many particles (on a glass), in [100, 1e9]",
            ),
            e(
                "initial_conditions",
                "mass",
                Val::Real(ic.mass),
                &dimensional("turbulent_cloud: mass, > 0", Dim::MASS),
            ),
            e(
                "initial_conditions",
                "radius",
                Val::Real(ic.radius),
                &dimensional("turbulent_cloud: radius, > 0", Dim::LENGTH),
            ),
            e(
                "initial_conditions",
                "virial_parameter",
                Val::Real(ic.virial_parameter),
                "turbulent_cloud: alpha_vir = 2 E_kin / |E_grav| of the turbulence, >= 0 (2: E_kin = |E_grav|, Bate et al. 2003)",
            ),
            e(
                "initial_conditions",
                "spectral_index",
                Val::Real(ic.spectral_index),
                "turbulent_cloud: n of the velocity power spectrum P(k) ~ k^-n",
            ),
            e(
                "initial_conditions",
                "solenoidal_fraction",
                Val::Real(ic.solenoidal_fraction),
                "turbulent_cloud: zeta of Federrath et al. 2008, 1 = divergence-free .. 0 = curl-free, in [0, 1]",
            ),
            e(
                "initial_conditions",
                "turbulence_grid",
                usize_val(ic.turbulence_grid),
                "turbulent_cloud: velocity grid cells per side over the cloud's cube, in [8, 1024]; cell <= 2 particle spacings",
            ),
            e(
                "initial_conditions",
                "omega",
                Val::Real(ic.omega),
                &dimensional("turbulent_cloud: solid-body angular speed about z", Dim::ANGULAR_VELOCITY),
            ),
            e("hydro", "kernel", Val::Str(&h.kernel), &names(KERNELS)),
            e(
                "hydro",
                "eta",
                Val::OptReal(h.eta),
                "h = eta (m/rho)^(1/3), in [0.8, 3.0]; leave out for the kernel's default",
            ),
            e("hydro", "eos", Val::Str(&h.eos), &names(EOS_NAMES)),
            e(
                "hydro",
                "sound_speed",
                Val::Real(h.sound_speed),
                &dimensional("isothermal sound speed, > 0", Dim::VELOCITY),
            ),
            e("hydro", "gamma", Val::Real(h.gamma), "adiabatic index, > 1"),
            e(
                "hydro",
                "rho_crit",
                Val::Real(h.rho_crit),
                &dimensional("barotropic critical density, > 0", Dim::DENSITY),
            ),
            e(
                "hydro",
                "external_pressure",
                Val::Real(h.external_pressure),
                &dimensional("pressure of the medium around the gas (momentum equation uses P - P_ext), >= 0", Dim::PRESSURE),
            ),
            e(
                "hydro",
                "viscosity",
                Val::Bool(h.viscosity),
                "artificial viscosity on/off",
            ),
            e(
                "hydro",
                "alpha",
                Val::Real(h.alpha),
                "viscosity alpha, >= 0",
            ),
            e("hydro", "beta", Val::Real(h.beta), "viscosity beta, >= 0"),
            e(
                "hydro",
                "balsara",
                Val::Bool(h.balsara),
                "Balsara switch on/off (constant alpha only)",
            ),
            e(
                "hydro",
                "viscosity_switch",
                Val::Str(&h.viscosity_switch),
                &names(VISCOSITY_SWITCHES),
            ),
            e(
                "hydro",
                "alpha_min",
                Val::Real(h.alpha_min),
                "cullen_dehnen: floor of alpha, in [0, alpha_max]",
            ),
            e(
                "hydro",
                "alpha_max",
                Val::Real(h.alpha_max),
                "cullen_dehnen: ceiling of alpha, > 0",
            ),
            e(
                "hydro",
                "alpha_decay",
                Val::Real(h.alpha_decay),
                "cullen_dehnen: decay time h / (alpha_decay c), > 0",
            ),
            e(
                "hydro",
                "h_tolerance",
                Val::Real(h.h_tolerance),
                "relative tolerance of the h iteration, in (0, 0.1)",
            ),
            e(
                "hydro",
                "max_h_iterations",
                usize_val(h.max_h_iterations),
                "maximum iterations of the h solve, >= 1",
            ),
            e(
                "hydro",
                "wendland_bias_correction",
                Val::Bool(h.wendland_bias_correction),
                "Wendland self-contribution bias correction on/off",
            ),
            e("gravity", "enabled", Val::Bool(gr.enabled), "self-gravity on/off (open boundaries only)"),
            e("gravity", "g", Val::Real(gr.g), &dimensional("Newton's constant in code units, > 0; with [units] it follows from them (leave out, or it must agree to 0.1%)", Dim::GRAVITY)),
            e("gravity", "softening", Val::Real(gr.softening), &dimensional("Plummer-equivalent softening of the gas (kernel support 3 eps), > 0", Dim::LENGTH)),
            e("gravity", "adaptive_softening", Val::Bool(gr.adaptive_softening), "gas softening eps = 2h/3 (support = the SPH kernel's) with the Price & Monaghan (2007) correction, instead of softening"),
            e("gravity", "order", usize_val(gr.order), "multipole expansion order, in [1, 8]"),
            e("gravity", "theta", Val::Real(gr.theta), "opening angle of the multipole acceptance criterion, in (0, 1)"),
            e("gravity", "tolerance", Val::Real(gr.tolerance), "relative force tolerance of the accuracy-driven acceptance (99th percentile error ~ tolerance), in [0, 1); 0 = theta alone"),
            e("sinks", "enabled", Val::Bool(sk.enabled), "sink particles form and accrete (needs [gravity] enabled)"),
            e("sinks", "rho_create", Val::Real(sk.rho_create), &dimensional("creation threshold density, above the initial maximum; required when enabled", Dim::DENSITY)),
            e("sinks", "r_acc", Val::Real(sk.r_acc), &dimensional("accretion radius of new sinks (the creation group's radius), > 0; required when enabled", Dim::LENGTH)),
            e("sinks", "r_crit", Val::Real(sk.r_crit), &dimensional("no new sink within this distance of an existing one, >= 0; 0 = r_acc", Dim::LENGTH)),
            e("sinks", "f_acc", Val::Real(sk.f_acc), "gas inside f_acc r_acc is accreted without checks, in (0, 1]"),
            e("sinks", "softening", Val::Real(sk.softening), &dimensional("Plummer-equivalent softening of sink-gas gravity, >= 0", Dim::LENGTH)),
            e("sinks", "sink_sink_softening", Val::Real(sk.sink_sink_softening), &dimensional("Plummer-equivalent softening of sink-sink gravity, >= 0", Dim::LENGTH)),
            e(
                "tree",
                "leaf_size",
                usize_val(tr.leaf_size),
                "maximum particles per tree leaf, in [1, 1024]",
            ),
            e("tree", "split", Val::Str(&tr.split), &names(TREE_SPLITS)),
            e(
                "time",
                "t_end",
                Val::Real(t.t_end),
                &dimensional("end time (simulated), >= 0", Dim::TIME),
            ),
            e(
                "time",
                "courant",
                Val::Real(t.courant),
                "Courant factor, in (0, 1]",
            ),
            e(
                "time",
                "acceleration",
                Val::Real(t.acceleration),
                "acceleration time-step factor, > 0",
            ),
            e(
                "time",
                "energy",
                Val::Real(t.energy),
                "energy time-step factor, > 0",
            ),
            e(
                "time",
                "dt_min",
                Val::Real(t.dt_min),
                &dimensional("smallest allowed time step, > 0 and <= dt_max", Dim::TIME),
            ),
            e(
                "time",
                "dt_max",
                Val::Real(t.dt_max),
                &dimensional("largest allowed time step, > 0; inf = no cap", Dim::TIME),
            ),
            e(
                "time",
                "max_steps",
                Val::Int(t.max_steps),
                "step limit; 0 = unlimited",
            ),
            e(
                "time",
                "bins",
                usize_val(t.bins),
                "individual time steps: levels of power-of-two bins below the longest step (each particle steps by its own criteria, with the neighbour limiter), in [0, 40]; 0 = one global step",
            ),
            e(
                "output",
                "directory",
                Val::Str(&o.directory),
                "output directory",
            ),
            e(
                "output",
                "snapshot_interval",
                Val::Real(o.snapshot_interval),
                &dimensional("simulated time between snapshots, > 0", Dim::TIME),
            ),
            e(
                "output",
                "snapshot_prefix",
                Val::Str(&o.snapshot_prefix),
                "snapshot file name prefix",
            ),
            e(
                "output",
                "checkpoint_every_steps",
                Val::Int(o.checkpoint_every_steps),
                "steps between checkpoints (checkpoint.jeans in the output folder); 0 = by wall time only",
            ),
            e(
                "output",
                "checkpoint_every_minutes",
                Val::Real(o.checkpoint_every_minutes),
                "wall-clock minutes between checkpoints, >= 0; 0 = by steps only (one is always written at the end and on SIGINT/SIGTERM)",
            ),
        ]
    }

    /// Every out-of-range value as `(section, key, why)`, in file order.
    fn problems(&self) -> Vec<(&'static str, &'static str, String)> {
        let ic = &self.initial_conditions;
        let h = &self.hydro;
        let tr = &self.tree;
        let t = &self.time;
        let o = &self.output;
        let gr = &self.gravity;
        let sk = &self.sinks;
        let checks: Vec<(&'static str, &'static str, Option<String>)> = vec![
            ("initial_conditions", "kind", one_of(&ic.kind, IC_KINDS)),
            (
                "initial_conditions",
                "file",
                (ic.kind == "file" && ic.file.is_empty())
                    .then(|| "must name an HDF5 file when kind = \"file\"".to_owned()),
            ),
            (
                "initial_conditions",
                "boundary",
                one_of(&ic.boundary, IC_BOUNDARIES),
            ),
            (
                "initial_conditions",
                "resolution",
                int_in(ic.resolution, 4, 4096),
            ),
            (
                "initial_conditions",
                "lattice",
                one_of(&ic.lattice, LATTICES),
            ),
            (
                "initial_conditions",
                "density",
                real(ic.density, ic.density > 0.0, "finite and > 0"),
            ),
            (
                "initial_conditions",
                "jitter",
                real(ic.jitter, (0.0..=0.5).contains(&ic.jitter), "in [0, 0.5]"),
            ),
            (
                "initial_conditions",
                "velocity_dispersion",
                real(
                    ic.velocity_dispersion,
                    ic.velocity_dispersion >= 0.0,
                    "finite and >= 0",
                ),
            ),
            (
                "initial_conditions",
                "particles",
                int_in(ic.particles, 100, 1_000_000_000),
            ),
            (
                "initial_conditions",
                "mass",
                real(ic.mass, ic.mass > 0.0, "finite and > 0"),
            ),
            (
                "initial_conditions",
                "radius",
                real(ic.radius, ic.radius > 0.0, "finite and > 0"),
            ),
            (
                "initial_conditions",
                "virial_parameter",
                real(
                    ic.virial_parameter,
                    ic.virial_parameter >= 0.0,
                    "finite and >= 0",
                ),
            ),
            (
                "initial_conditions",
                "spectral_index",
                finite(ic.spectral_index),
            ),
            (
                "initial_conditions",
                "solenoidal_fraction",
                real(
                    ic.solenoidal_fraction,
                    (0.0..=1.0).contains(&ic.solenoidal_fraction),
                    "in [0, 1]",
                ),
            ),
            (
                "initial_conditions",
                "turbulence_grid",
                int_in(ic.turbulence_grid, 8, 1024),
            ),
            ("initial_conditions", "omega", finite(ic.omega)),
            ("hydro", "kernel", one_of(&h.kernel, KERNELS)),
            (
                "hydro",
                "eta",
                h.eta
                    .and_then(|x| real(x, (0.8..=3.0).contains(&x), "in [0.8, 3.0]")),
            ),
            ("hydro", "eos", one_of(&h.eos, EOS_NAMES)),
            (
                "hydro",
                "sound_speed",
                real(h.sound_speed, h.sound_speed > 0.0, "finite and > 0"),
            ),
            (
                "hydro",
                "gamma",
                real(h.gamma, h.gamma > 1.0, "finite and > 1"),
            ),
            (
                "hydro",
                "rho_crit",
                real(h.rho_crit, h.rho_crit > 0.0, "finite and > 0"),
            ),
            (
                "hydro",
                "external_pressure",
                real(
                    h.external_pressure,
                    h.external_pressure >= 0.0,
                    "finite and >= 0",
                ),
            ),
            (
                "hydro",
                "alpha",
                real(h.alpha, h.alpha >= 0.0, "finite and >= 0"),
            ),
            (
                "hydro",
                "beta",
                real(h.beta, h.beta >= 0.0, "finite and >= 0"),
            ),
            (
                "hydro",
                "viscosity_switch",
                one_of(&h.viscosity_switch, VISCOSITY_SWITCHES),
            ),
            (
                "hydro",
                "alpha_max",
                real(h.alpha_max, h.alpha_max > 0.0, "finite and > 0"),
            ),
            (
                "hydro",
                "alpha_min",
                real(
                    h.alpha_min,
                    h.alpha_min >= 0.0 && h.alpha_min <= h.alpha_max,
                    "finite, >= 0 and <= alpha_max",
                ),
            ),
            (
                "hydro",
                "alpha_decay",
                real(h.alpha_decay, h.alpha_decay > 0.0, "finite and > 0"),
            ),
            (
                "hydro",
                "h_tolerance",
                real(
                    h.h_tolerance,
                    h.h_tolerance > 0.0 && h.h_tolerance < 0.1,
                    "in (0, 0.1)",
                ),
            ),
            (
                "hydro",
                "max_h_iterations",
                int_in(h.max_h_iterations, 1, usize::MAX),
            ),
            ("gravity", "g", real(gr.g, gr.g > 0.0, "finite and > 0")),
            (
                "gravity",
                "softening",
                real(gr.softening, gr.softening > 0.0, "finite and > 0"),
            ),
            ("gravity", "order", int_in(gr.order, 1, 8)),
            (
                "gravity",
                "theta",
                real(gr.theta, gr.theta > 0.0 && gr.theta < 1.0, "in (0, 1)"),
            ),
            (
                "gravity",
                "tolerance",
                real(
                    gr.tolerance,
                    gr.tolerance >= 0.0 && gr.tolerance < 1.0,
                    "in [0, 1)",
                ),
            ),
            (
                "sinks",
                "enabled",
                (sk.enabled && !gr.enabled).then(|| "needs [gravity] enabled = true".to_owned()),
            ),
            (
                "sinks",
                "rho_create",
                (sk.enabled || sk.rho_create != 0.0)
                    .then(|| real(sk.rho_create, sk.rho_create > 0.0, "finite and > 0"))
                    .flatten(),
            ),
            (
                "sinks",
                "r_acc",
                (sk.enabled || sk.r_acc != 0.0)
                    .then(|| real(sk.r_acc, sk.r_acc > 0.0, "finite and > 0"))
                    .flatten(),
            ),
            (
                "sinks",
                "r_crit",
                real(sk.r_crit, sk.r_crit >= 0.0, "finite and >= 0"),
            ),
            (
                "sinks",
                "f_acc",
                real(sk.f_acc, sk.f_acc > 0.0 && sk.f_acc <= 1.0, "in (0, 1]"),
            ),
            (
                "sinks",
                "softening",
                real(sk.softening, sk.softening >= 0.0, "finite and >= 0"),
            ),
            (
                "sinks",
                "sink_sink_softening",
                real(
                    sk.sink_sink_softening,
                    sk.sink_sink_softening >= 0.0,
                    "finite and >= 0",
                ),
            ),
            ("tree", "leaf_size", int_in(tr.leaf_size, 1, 1024)),
            ("time", "bins", int_in(t.bins, 0, 40)),
            ("tree", "split", one_of(&tr.split, TREE_SPLITS)),
            (
                "time",
                "t_end",
                real(t.t_end, t.t_end >= 0.0, "finite and >= 0"),
            ),
            (
                "time",
                "courant",
                real(t.courant, t.courant > 0.0 && t.courant <= 1.0, "in (0, 1]"),
            ),
            (
                "time",
                "acceleration",
                real(t.acceleration, t.acceleration > 0.0, "finite and > 0"),
            ),
            (
                "time",
                "energy",
                real(t.energy, t.energy > 0.0, "finite and > 0"),
            ),
            (
                "time",
                "dt_min",
                real(t.dt_min, t.dt_min > 0.0, "finite and > 0"),
            ),
            ("time", "dt_max", {
                // The only real allowed to be infinite.
                if t.dt_max.is_nan() {
                    Some("NaN is not allowed; must be > 0 (inf is allowed)".to_owned())
                } else if t.dt_max <= 0.0 {
                    Some("must be > 0 (inf is allowed)".to_owned())
                } else if t.dt_min.is_finite() && t.dt_min > 0.0 && t.dt_max < t.dt_min {
                    Some(format!("must be >= dt_min ({})", toml_float(t.dt_min)))
                } else {
                    None
                }
            }),
            (
                "output",
                "snapshot_interval",
                real(
                    o.snapshot_interval,
                    o.snapshot_interval > 0.0,
                    "finite and > 0",
                ),
            ),
            (
                "output",
                "checkpoint_every_minutes",
                real(
                    o.checkpoint_every_minutes,
                    o.checkpoint_every_minutes >= 0.0,
                    "finite and >= 0",
                ),
            ),
        ];
        let mut checks = checks;
        match self.units.resolve() {
            Err((key, why)) => checks.push(("units", key, Some(why))),
            Ok(Some(u)) => checks.push((
                "gravity",
                "g",
                (!((gr.g - u.g_code).abs() <= 1e-3 * u.g_code)).then(|| {
                    format!(
                        "conflicts with [units], by which G = {} in code units (leave g out)",
                        toml_float(u.g_code)
                    )
                }),
            )),
            Ok(None) => {}
        }
        checks
            .into_iter()
            .filter_map(|(s, k, why)| why.map(|w| (s, k, w)))
            .collect()
    }
}

/// Range check of a real that must be finite: `ok` is the range condition.
fn real(x: f64, ok: bool, rule: &str) -> Option<String> {
    if x.is_nan() {
        Some(format!("NaN is not allowed; must be {rule}"))
    } else if !x.is_finite() {
        Some(match rule.strip_prefix("finite and ") {
            Some(_) => format!("must be {rule}"),
            None => format!("must be finite and {rule}"),
        })
    } else if !ok {
        Some(format!("must be {rule}"))
    } else {
        None
    }
}

/// A real with no range but finiteness.
fn finite(x: f64) -> Option<String> {
    (!x.is_finite()).then(|| format!("{x} is not allowed; must be finite"))
}

fn int_in(n: usize, lo: usize, hi: usize) -> Option<String> {
    if n < lo || n > hi {
        Some(if hi == usize::MAX {
            format!("must be >= {lo}")
        } else {
            format!("must be in [{lo}, {hi}]")
        })
    } else {
        None
    }
}

fn one_of(name: &str, allowed: &[&str]) -> Option<String> {
    if allowed.contains(&name) {
        return None;
    }
    let list = allowed
        .iter()
        .map(|a| format!("\"{a}\""))
        .collect::<Vec<_>>()
        .join(", ");
    Some(match closest(name, allowed.iter().copied()) {
        Some(best) => format!("must be one of {list} (did you mean \"{best}\"?)"),
        None => format!("must be one of {list}"),
    })
}

// ---------------------------------------------------------------------------
// Error location and wording
// ---------------------------------------------------------------------------

/// 1-based (line, column) of byte offset `pos`; the column counts characters.
fn line_col(bytes: &[u8], pos: usize) -> (usize, usize) {
    let before = bytes.get(..pos).unwrap_or(bytes);
    let line = 1 + before.iter().filter(|&&b| b == b'\n').count();
    let line_start = before
        .iter()
        .rposition(|&b| b == b'\n')
        .map_or(0, |i| i + 1);
    let chars = before
        .get(line_start..)
        .unwrap_or_default()
        .iter()
        .filter(|&&b| (b & 0xC0) != 0x80)
        .count();
    (line, chars + 1)
}

fn contains(span: &Range<usize>, pos: usize) -> bool {
    span.contains(&pos) || (span.is_empty() && span.start == pos)
}

/// Key and value spans of `[section] key`, however it was written (header,
/// dotted key or inline table).
fn find_key(
    doc: &Spanned<DeTable<'_>>,
    section: &str,
    key: &str,
) -> Option<(Range<usize>, Range<usize>)> {
    let (_, table) = doc
        .get_ref()
        .iter()
        .find(|(k, _)| k.get_ref().as_ref() == section)?;
    let (k, v) = table
        .get_ref()
        .as_table()?
        .iter()
        .find(|(k, _)| k.get_ref().as_ref() == key)?;
    Some((k.span(), v.span()))
}

/// Where in the document a byte offset falls.
enum Place {
    /// Inside `[section] key` (its key or its value).
    Key { section: String, key: String },
    /// At a top-level key (a section header or a stray top-level key).
    Top { name: String, is_table: bool },
}

fn place_of(doc: &Spanned<DeTable<'_>>, pos: usize) -> Option<Place> {
    for (sk, sv) in doc.get_ref().iter() {
        if let DeValue::Table(t) = sv.get_ref() {
            for (k, v) in t.iter() {
                if contains(&k.span(), pos) || contains(&v.span(), pos) {
                    return Some(Place::Key {
                        section: sk.get_ref().to_string(),
                        key: k.get_ref().to_string(),
                    });
                }
            }
        }
    }
    doc.get_ref()
        .iter()
        .find(|(k, v)| contains(&k.span(), pos) || contains(&v.span(), pos))
        .map(|(k, v)| Place::Top {
            name: k.get_ref().to_string(),
            is_table: v.get_ref().is_table(),
        })
}

/// Every known section present in the document must be a table.
fn check_sections_are_tables(
    doc: &Spanned<DeTable<'_>>,
    text: &str,
    path: &str,
) -> Result<(), ParamError> {
    for (k, v) in doc.get_ref().iter() {
        let name: &str = k.get_ref().as_ref();
        if SECTIONS.contains(&name) && !v.get_ref().is_table() {
            let span = v.span();
            let (line, column) = line_col(text.as_bytes(), span.start);
            let raw = text.get(span).map(quote_value).unwrap_or_default();
            let found = if raw.starts_with("[[") {
                format!("an array of tables {raw}; write [{name}]")
            } else {
                format!("{} {raw}", v.get_ref().type_str())
            };
            return Err(ParamError::Parse {
                path: path.to_owned(),
                line,
                column,
                message: format!(
                    "[{name}]: must be a table (a [{name}] header or {name} = {{ ... }}), found {found}"
                ),
            });
        }
    }
    Ok(())
}

/// The keys of a section, in file order.
fn section_keys(section: &str) -> Vec<&'static str> {
    RunParams::default()
        .entries()
        .iter()
        .filter(|e| e.section == section)
        .map(|e| e.key)
        .collect()
}

/// The section holding `key`, if any.
fn section_of(key: &str) -> Option<&'static str> {
    RunParams::default()
        .entries()
        .iter()
        .find(|e| e.key == key)
        .map(|e| e.section)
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

/// A serde/toml deserialization error (unknown key, wrong type) after the
/// document itself parsed.
fn data_error(
    e: &toml::de::Error,
    doc: &Spanned<DeTable<'_>>,
    text: &str,
    path: &str,
) -> ParamError {
    let span = e.span();
    let (line, column) = span
        .as_ref()
        .map_or((0, 0), |s| line_col(text.as_bytes(), s.start));
    let place = span.as_ref().and_then(|s| place_of(doc, s.start));
    let raw = one_line(e.message());
    let message = if raw.starts_with("unknown field") {
        match place {
            Some(Place::Key { section, key }) => unknown_key(&section, &key),
            Some(Place::Top { name, is_table }) => unknown_top(&name, is_table),
            None => format!("unknown key: {raw}"),
        }
    } else {
        let why = reword(&raw);
        match place {
            Some(Place::Key { section, key }) => match why.strip_prefix(QUANTITY_MARK) {
                Some(q) => format!("[{}] {} = {q}", show_key(&section), show_key(&key)),
                None => format!("[{}] {}: {why}", show_key(&section), show_key(&key)),
            },
            Some(Place::Top { name, .. }) => format!("[{}]: {why}", show_key(&name)),
            None => why,
        }
    };
    ParamError::Parse {
        path: path.to_owned(),
        line,
        column,
        message,
    }
}

fn unknown_key(section: &str, key: &str) -> String {
    let known = section_keys(section);
    let hint = match closest(key, known.iter().copied()) {
        Some(best) => format!("did you mean '{best}'? "),
        None => match section_of(key) {
            Some(other) => format!("'{key}' belongs in [{other}]; "),
            None => String::new(),
        },
    };
    format!(
        "unknown key '{}' in [{}] ({hint}expected one of: {})",
        show_key(key),
        show_key(section),
        known.join(", ")
    )
}

fn unknown_top(name: &str, is_table: bool) -> String {
    let hint = match (closest(name, SECTIONS.iter().copied()), section_of(name)) {
        (Some(best), _) => format!("did you mean [{best}]? "),
        (None, Some(section)) => format!("did you mean [{section}] {name}? "),
        (None, None) => String::new(),
    };
    let what = if is_table {
        format!("unknown section [{}]", show_key(name))
    } else {
        format!("unknown top-level key '{}'", show_key(name))
    };
    format!(
        "{what} ({hint}expected one of the sections: {})",
        SECTIONS.join(", ")
    )
}

/// Plainer wording of serde's "expected ..." tails.
fn reword(message: &str) -> String {
    let Some(at) = message.rfind(", expected ") else {
        return message.to_owned();
    };
    let (head, tail) = message.split_at(at);
    let expected = &tail[", expected ".len()..];
    let plain = match expected {
        "f64" | "f32" => "a float",
        "usize" | "u64" | "u32" => "a non-negative integer",
        "i64" | "isize" => "an integer",
        e if e.starts_with("struct ") => "a table",
        e => e,
    };
    format!("{head}, expected {plain}")
}

/// A TOML syntax error: the toml crate's message plus the `[section] key` it
/// is in (found by scanning the text) and the offending line.
fn syntax_error(e: &toml::de::Error, text: &str, path: &str) -> ParamError {
    let (line, column) = e
        .span()
        .map_or((0, 0), |s| line_col(text.as_bytes(), s.start));
    let mut message = String::new();
    let mut quoted = String::new();
    if let Some(src) = text.split('\n').nth(line.wrapping_sub(1)) {
        let src = src.trim();
        if !src.is_empty() {
            quoted = format!(" (in `{}`)", clip(&escape_controls(src)));
        }
        let is_header = src.starts_with('[');
        let section = if is_header {
            None
        } else {
            current_section(text, line)
        };
        let key = if is_header {
            None
        } else {
            src.split_once('=')
                .map(|(k, _)| k.trim())
                .filter(|k| !k.is_empty() && !k.starts_with('#'))
        };
        match (section, key) {
            (Some(s), Some(k)) => {
                message.push_str(&format!("[{s}] {}: ", clip(&escape_controls(k))))
            }
            (None, Some(k)) => message.push_str(&format!("{}: ", clip(&escape_controls(k)))),
            (Some(s), None) => message.push_str(&format!("in [{s}]: ")),
            (None, None) => {}
        }
    }
    message.push_str("TOML syntax error: ");
    let what = one_line(e.message());
    message.push_str(what.strip_suffix(", expected nothing").unwrap_or(&what));
    message.push_str(&quoted);
    ParamError::Parse {
        path: path.to_owned(),
        line,
        column,
        message,
    }
}

/// The last `[header]` above 1-based `line`, by a plain text scan.
fn current_section(text: &str, line: usize) -> Option<String> {
    text.split('\n')
        .take(line.saturating_sub(1))
        .filter_map(|l| {
            let l = l.trim();
            let inner = l.strip_prefix('[')?;
            let inner = inner.strip_prefix('[').unwrap_or(inner);
            let end = inner.find(']')?;
            Some(clip(&escape_controls(inner[..end].trim())))
        })
        .last()
}

/// Makes a message one line: control characters (newlines included) escaped.
fn one_line(s: &str) -> String {
    escape_controls(s.trim())
}

fn escape_controls(s: &str) -> String {
    s.chars()
        .map(|c| {
            if c.is_control() {
                c.escape_debug().to_string()
            } else {
                c.to_string()
            }
        })
        .collect()
}

/// A key as shown in messages (escaped, clipped).
fn show_key(k: &str) -> String {
    clip(&escape_controls(k))
}

/// Value text from the file, as shown in messages.
fn quote_value(raw: &str) -> String {
    clip(&escape_controls(raw.trim()))
}

fn clip(s: &str) -> String {
    if s.chars().count() <= MAX_VALUE_CHARS {
        s.to_owned()
    } else {
        let mut out: String = s.chars().take(MAX_VALUE_CHARS).collect();
        out.push_str("...");
        out
    }
}

/// The candidate nearest to `name` by edit distance, if it is a likely typo.
fn closest<'a>(name: &str, candidates: impl Iterator<Item = &'a str>) -> Option<&'a str> {
    let limit = (name.chars().count() / 3).clamp(1, 3);
    candidates
        .map(|c| (edit_distance(name, c), c))
        .filter(|(d, _)| *d <= limit)
        .min_by_key(|(d, _)| *d)
        .map(|(_, c)| c)
}

fn edit_distance(a: &str, b: &str) -> usize {
    let a: Vec<char> = a.chars().take(64).collect();
    let b: Vec<char> = b.chars().collect();
    let mut prev: Vec<usize> = (0..=b.len()).collect();
    let mut cur = vec![0; b.len() + 1];
    for (i, ca) in a.iter().enumerate() {
        cur[0] = i + 1;
        for (j, cb) in b.iter().enumerate() {
            let sub = prev[j] + usize::from(ca != cb);
            cur[j + 1] = sub.min(prev[j + 1] + 1).min(cur[j] + 1);
        }
        std::mem::swap(&mut prev, &mut cur);
    }
    prev[b.len()]
}

// ---------------------------------------------------------------------------
// TOML writing
// ---------------------------------------------------------------------------

/// A TOML float that reads back to exactly `x`.
fn toml_float(x: f64) -> String {
    if x.is_nan() {
        "nan".to_owned()
    } else if x.is_infinite() {
        if x > 0.0 { "inf" } else { "-inf" }.to_owned()
    } else {
        // Both forms are the shortest that round-trips, and always have a
        // '.' or an exponent ("1.0", "0.2", "1e-12", "1e10"): valid TOML floats.
        let a = x.abs();
        if a != 0.0 && !(1e-4..1e7).contains(&a) {
            format!("{x:e}")
        } else {
            format!("{x:?}")
        }
    }
}

/// A TOML basic string.
fn toml_string(s: &str) -> String {
    let mut out = String::with_capacity(s.len() + 2);
    out.push('"');
    for c in s.chars() {
        match c {
            '"' => out.push_str("\\\""),
            '\\' => out.push_str("\\\\"),
            '\n' => out.push_str("\\n"),
            '\t' => out.push_str("\\t"),
            '\r' => out.push_str("\\r"),
            c if c.is_control() => out.push_str(&format!("\\u{:04X}", u32::from(c))),
            c => out.push(c),
        }
    }
    out.push('"');
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    const PATH: &str = "params.toml";

    /// A complete parameter file with every key set away from its default.
    const EXAMPLE: &str = r#"# Sod shock tube, 3D
[simulation]
name = "sod_3d"
threads = 4

[initial_conditions]
kind = "sod"
file = "unused.hdf5"
boundary = "open"
resolution = 64
seed = 12345
lattice = "cubic"
density = 2.5
jitter = 0.1
velocity_dispersion = 0.01
particles = 5000
mass = 50.0
radius = 0.2
virial_parameter = 1.0
spectral_index = 3.0
solenoidal_fraction = 0.5
turbulence_grid = 32
omega = 0.1

[hydro]
kernel = "cubic_spline"
eta = 1.2
eos = "adiabatic"
sound_speed = 0.5
gamma = 1.4
rho_crit = 1e12
viscosity = false
alpha = 0.8
beta = 1.6
balsara = false
viscosity_switch = "cullen_dehnen"
alpha_min = 0.05
alpha_max = 1.5
alpha_decay = 0.2
h_tolerance = 1e-6
max_h_iterations = 100
wendland_bias_correction = false
external_pressure = 0.25

[gravity]
enabled = true
g = 2.0
softening = 0.05
adaptive_softening = true
order = 3
theta = 0.6
tolerance = 0.001

[sinks]
enabled = true
rho_create = 1e6
r_acc = 0.02
r_crit = 0.04
f_acc = 0.5
softening = 0.01
sink_sink_softening = 0.005

[tree]
leaf_size = 16
split = "median"

[time]
t_end = 0.25
courant = 0.2
acceleration = 0.3
energy = 0.2
dt_min = 1e-10
dt_max = 0.01
max_steps = 100000
bins = 8

[output]
directory = "out/sod"
snapshot_interval = 0.025
snapshot_prefix = "sod"
checkpoint_every_steps = 50
checkpoint_every_minutes = 10.0
"#;

    fn parse_err(text: &str) -> (usize, usize, String, String) {
        match RunParams::from_toml_str(text, PATH) {
            Err(e @ ParamError::Parse { .. }) => {
                let shown = e.to_string();
                let ParamError::Parse {
                    line,
                    column,
                    message,
                    ..
                } = e
                else {
                    unreachable!()
                };
                (line, column, message, shown)
            }
            other => panic!("expected a Parse error, got {other:?}"),
        }
    }

    fn invalid_err(text: &str) -> (usize, String, String, String) {
        match RunParams::from_toml_str(text, PATH) {
            Err(e @ ParamError::Invalid { .. }) => {
                let shown = e.to_string();
                let ParamError::Invalid {
                    line, key, value, ..
                } = e
                else {
                    unreachable!()
                };
                (line, key, value, shown)
            }
            other => panic!("expected an Invalid error, got {other:?}"),
        }
    }

    #[test]
    fn empty_file_gives_defaults() {
        assert_eq!(
            RunParams::from_toml_str("", PATH).unwrap(),
            RunParams::default()
        );
        assert_eq!(
            RunParams::from_toml_str("# only a comment\n\n", PATH).unwrap(),
            RunParams::default()
        );
        let d = RunParams::default();
        assert_eq!(d.simulation.name, "jeans");
        assert_eq!(d.hydro.gamma, 5.0 / 3.0);
        assert_eq!(d.hydro.eta, None);
        assert_eq!(d.time.dt_max, f64::INFINITY);
        assert!(d.validate("", PATH).is_ok());
    }

    #[test]
    fn defaults_round_trip() {
        let d = RunParams::default();
        let text = d.to_toml_string();
        assert!(text.contains("dt_max = inf"), "{text}");
        assert_eq!(RunParams::from_toml_str(&text, PATH).unwrap(), d);
        // The serde Serialize impl also round-trips.
        let via_serde = toml::to_string(&d).unwrap();
        assert_eq!(RunParams::from_toml_str(&via_serde, PATH).unwrap(), d);
    }

    #[test]
    fn full_example_parses_and_round_trips() {
        let p = RunParams::from_toml_str(EXAMPLE, PATH).unwrap();
        assert_eq!(p.simulation.name, "sod_3d");
        assert_eq!(p.simulation.threads, 4);
        assert_eq!(p.initial_conditions.kind, "sod");
        assert_eq!(p.initial_conditions.resolution, 64);
        assert_eq!(p.initial_conditions.seed, 12345);
        assert_eq!(p.initial_conditions.lattice, "cubic");
        assert_eq!(p.initial_conditions.boundary, "open");
        assert_eq!(p.hydro.kernel, "cubic_spline");
        assert_eq!(p.hydro.eta, Some(1.2));
        assert_eq!(p.hydro.gamma, 1.4);
        assert_eq!(p.hydro.rho_crit, 1e12);
        assert!(!p.hydro.viscosity && !p.hydro.balsara && !p.hydro.wendland_bias_correction);
        assert_eq!(p.hydro.external_pressure, 0.25);
        assert_eq!(p.hydro.max_h_iterations, 100);
        assert_eq!(p.tree.leaf_size, 16);
        assert_eq!(p.tree.split, "median");
        assert_eq!(p.time.dt_max, 0.01);
        assert_eq!(p.time.max_steps, 100_000);
        assert_eq!(p.time.bins, 8);
        assert_eq!(p.output.directory, "out/sod");
        assert_eq!(p.output.snapshot_prefix, "sod");
        // Every field differs from its default, so the round trip checks all.
        let d = RunParams::default();
        let (pf, df) = (p.flatten(), d.flatten());
        // [units] (which changes what the numbers mean) has its own round trip test.
        for ((k, v), (_, dv)) in pf
            .iter()
            .zip(&df)
            .filter(|((k, _), _)| !k.starts_with("units:"))
        {
            assert_ne!(v, dv, "{k} equals its default in EXAMPLE");
        }
        let again = RunParams::from_toml_str(&p.to_toml_string(), PATH).unwrap();
        assert_eq!(again, p);
    }

    #[test]
    fn integers_are_accepted_for_floats_and_inline_tables_work() {
        let p = RunParams::from_toml_str(
            "hydro = { sound_speed = 2, eta = 1 }\ntime.dt_max = 1\n",
            PATH,
        )
        .unwrap();
        assert_eq!(p.hydro.sound_speed, 2.0);
        assert_eq!(p.hydro.eta, Some(1.0));
        assert_eq!(p.time.dt_max, 1.0);
    }

    #[test]
    fn flatten_lists_every_parameter() {
        let flat = RunParams::default().flatten();
        assert_eq!(flat.len(), 70);
        let get = |k: &str| flat.iter().find(|(a, _)| a == k).map(|(_, v)| v.as_str());
        assert_eq!(get("simulation:name"), Some("jeans"));
        assert_eq!(get("hydro:eta"), Some("default"));
        assert_eq!(get("hydro:sound_speed"), Some("1.0"));
        assert_eq!(get("hydro:h_tolerance"), Some("0.0001"));
        assert_eq!(get("time:dt_min"), Some("1e-12"));
        assert_eq!(get("time:dt_max"), Some("inf"));
        assert_eq!(get("tree:leaf_size"), Some("12"));
        assert_eq!(get("hydro:viscosity"), Some("true"));
        assert_eq!(get("output:checkpoint_every_steps"), Some("0"));
        assert_eq!(get("output:checkpoint_every_minutes"), Some("30.0"));
        let mut keys: Vec<_> = flat.iter().map(|(k, _)| k.clone()).collect();
        keys.sort();
        keys.dedup();
        assert_eq!(keys.len(), flat.len());
    }

    /// The hand-written key table (entries) matches the structs' fields.
    #[test]
    fn key_table_matches_struct_fields() {
        let mut p = RunParams::default();
        p.hydro.eta = Some(1.0);
        let table: toml::Table = toml::from_str(&toml::to_string(&p).unwrap()).unwrap();
        let mut from_serde = Vec::new();
        for (section, v) in &table {
            for key in v.as_table().unwrap().keys() {
                from_serde.push(format!("{section}:{key}"));
            }
        }
        let mut from_entries: Vec<_> = p.flatten().into_iter().map(|(k, _)| k).collect();
        from_serde.sort();
        from_entries.sort();
        assert_eq!(from_serde, from_entries);
        let sections: Vec<_> = table.keys().cloned().collect();
        let mut expected: Vec<_> = SECTIONS.iter().map(|s| s.to_string()).collect();
        expected.sort();
        assert_eq!(sections, expected);
    }

    #[test]
    fn unknown_key_in_each_section() {
        for section in SECTIONS {
            let text = format!("# header\n[{section}]\nbogus_key = 1\n");
            let (line, column, message, shown) = parse_err(&text);
            assert_eq!((line, column), (3, 1), "{shown}");
            assert!(message.contains("'bogus_key'"), "{shown}");
            assert!(message.contains(&format!("[{section}]")), "{shown}");
            assert!(message.contains("expected one of: "), "{shown}");
            assert!(
                shown.starts_with(&format!(
                    "{PATH}:3:1: unknown key 'bogus_key' in [{section}]"
                )),
                "{shown}"
            );
        }
    }

    #[test]
    fn unknown_key_suggests_a_fix() {
        let text = "[hydro]\nkernel = \"wendland_c2\"\nsound_sped = 1.0\n";
        let (line, _, message, shown) = parse_err(text);
        assert_eq!(line, 3);
        assert!(message.contains("did you mean 'sound_speed'?"), "{shown}");
        // A key put in the wrong section.
        let (_, _, message, shown) = parse_err("[hydro]\nt_end = 1.0\n");
        assert!(message.contains("'t_end' belongs in [time]"), "{shown}");
        // Unknown section, and a stray top-level key.
        let (line, _, message, shown) = parse_err("[time]\nt_end = 1.0\n[hydr]\nalpha = 1\n");
        assert_eq!(line, 3, "{shown}");
        assert!(message.contains("unknown section [hydr]"), "{shown}");
        assert!(message.contains("did you mean [hydro]?"), "{shown}");
        let (line, _, message, shown) = parse_err("t_end = 1.0\n");
        assert_eq!(line, 1);
        assert!(message.contains("unknown top-level key 't_end'"), "{shown}");
        assert!(message.contains("[time] t_end"), "{shown}");
        // Dotted keys and inline tables are located too.
        let (line, _, message, shown) = parse_err("\nhydro.alpah = 1\n");
        assert_eq!(line, 2, "{shown}");
        assert!(message.contains("'alpah' in [hydro]"), "{shown}");
        let (line, _, message, shown) = parse_err("\n\ntree = { leaf_size = 3, splitt = \"x\" }\n");
        assert_eq!(line, 3, "{shown}");
        assert!(message.contains("'splitt' in [tree]"), "{shown}");
    }

    #[test]
    fn wrong_types_name_key_value_and_line() {
        let text = "[time]\nt_end = 0.3\n\ncourant = \"abc\"\n";
        let (line, column, message, shown) = parse_err(text);
        assert_eq!((line, column), (4, 11), "{shown}");
        assert_eq!(
            message, "[time] courant: invalid type: string \"abc\", expected a float",
            "{shown}"
        );
        let cases: &[(&str, &str, &[&str])] = &[
            (
                "[tree]\nleaf_size = -3\n",
                "[tree] leaf_size",
                &["-3", "non-negative integer"],
            ),
            (
                "[tree]\nleaf_size = 2.5\n",
                "[tree] leaf_size",
                &["2.5", "non-negative integer"],
            ),
            (
                "[initial_conditions]\nseed = -1\n",
                "[initial_conditions] seed",
                &["-1"],
            ),
            (
                "[simulation]\nthreads = \"all\"\n",
                "[simulation] threads",
                &["\"all\""],
            ),
            (
                "[hydro]\nviscosity = 1\n",
                "[hydro] viscosity",
                &["1", "a boolean"],
            ),
            (
                "[hydro]\nkernel = 2\n",
                "[hydro] kernel",
                &["2", "a string"],
            ),
            (
                "[hydro]\neta = \"auto\"\n",
                "[hydro] eta",
                &["\"auto\"", "a float"],
            ),
            (
                "[hydro]\nkernel = [\"a\"]\n",
                "[hydro] kernel",
                &["sequence"],
            ),
            (
                "[output]\nsnapshot_interval = true\n",
                "[output] snapshot_interval",
                &["true"],
            ),
            ("\nhydro = 3\n", "[hydro]", &["3", "a table"]),
        ];
        for (text, key, needles) in cases {
            let (line, _, message, shown) = parse_err(text);
            assert_eq!(line, 2, "{shown}");
            assert!(message.starts_with(&format!("{key}:")), "{shown}");
            for n in *needles {
                assert!(message.contains(n), "{shown} lacks {n}");
            }
        }
    }

    #[test]
    fn sections_must_be_tables() {
        for (text, needle) in [
            (
                "[[hydro]]\nalpha = 1\n",
                "array of tables [[hydro]]; write [hydro]",
            ),
            (
                "\nhydro = [\"cubic_spline\"]\n",
                "found array [\"cubic_spline\"]",
            ),
            ("\nhydro = \"x\"\n", "found string \"x\""),
        ] {
            let (_, _, message, shown) = parse_err(text);
            assert!(message.starts_with("[hydro]: must be a table"), "{shown}");
            assert!(message.contains(needle), "{shown}");
        }
    }

    #[test]
    fn syntax_errors_have_line_and_context() {
        let text = "[hydro]\nalpha = 1.0\nsound_speed = 1.2.3\n";
        let (line, column, message, shown) = parse_err(text);
        assert_eq!(line, 3, "{shown}");
        assert!(column > 0, "{shown}");
        assert!(
            message.starts_with("[hydro] sound_speed: TOML syntax error"),
            "{shown}"
        );
        assert!(message.contains("`sound_speed = 1.2.3`"), "{shown}");
        let (line, _, _, shown) = parse_err("[hydro]\nalpha = 1\nalpha = 2\n");
        assert_eq!(line, 3, "{shown}");
        let (line, _, _, shown) = parse_err("[time\n");
        assert_eq!(line, 1, "{shown}");
        let (line, _, _, shown) = parse_err("[time]\nt_end = \"unterminated\n");
        assert_eq!(line, 2, "{shown}");
        assert!(!shown.contains('\n'), "{shown}");
    }

    #[test]
    fn negative_sound_speed_is_invalid() {
        let text =
            "[simulation]\nname = \"x\"\n\n[hydro]\nkernel = \"wendland_c2\"\n\nsound_speed = -1\n";
        let (line, key, value, shown) = invalid_err(text);
        assert_eq!(line, 7);
        assert_eq!(key, "hydro.sound_speed");
        assert_eq!(value, "-1");
        assert_eq!(
            shown,
            "params.toml:7: [hydro] sound_speed = -1: must be finite and > 0"
        );
    }

    #[test]
    fn nan_is_rejected() {
        let text = "[time]\ncourant = 0.3\nt_end = nan\n";
        let (line, key, value, shown) = invalid_err(text);
        assert_eq!(
            (line, key.as_str(), value.as_str()),
            (3, "time.t_end", "nan")
        );
        assert!(
            shown.starts_with("params.toml:3: [time] t_end = nan: "),
            "{shown}"
        );
        assert!(shown.contains("NaN"), "{shown}");
        // NaN everywhere a real is read, dt_max included; inf only for dt_max.
        for (section, key) in [
            ("initial_conditions", "density"),
            ("initial_conditions", "jitter"),
            ("initial_conditions", "velocity_dispersion"),
            ("hydro", "eta"),
            ("hydro", "sound_speed"),
            ("hydro", "gamma"),
            ("hydro", "rho_crit"),
            ("hydro", "external_pressure"),
            ("hydro", "alpha"),
            ("hydro", "beta"),
            ("hydro", "alpha_min"),
            ("hydro", "alpha_max"),
            ("hydro", "alpha_decay"),
            ("hydro", "h_tolerance"),
            ("time", "t_end"),
            ("time", "courant"),
            ("time", "acceleration"),
            ("time", "energy"),
            ("time", "dt_min"),
            ("time", "dt_max"),
            ("output", "snapshot_interval"),
            ("output", "checkpoint_every_minutes"),
        ] {
            for bad in ["nan", "-nan", "+nan", "inf", "-inf"] {
                if key == "dt_max" && bad == "inf" {
                    continue;
                }
                let text = format!("[{section}]\n{key} = {bad}\n");
                let (line, k, v, shown) = invalid_err(&text);
                assert_eq!((line, v.as_str()), (2, bad), "{shown}");
                assert_eq!(k, format!("{section}.{key}"));
            }
        }
        let p = RunParams::from_toml_str("[time]\ndt_max = inf\n", PATH).unwrap();
        assert_eq!(p.time.dt_max, f64::INFINITY);
    }

    #[test]
    fn bad_names_are_invalid() {
        let text = "[hydro]\nkernel = \"wendland_c3\"\n";
        let (line, key, value, shown) = invalid_err(text);
        assert_eq!(
            (line, key.as_str(), value.as_str()),
            (2, "hydro.kernel", "\"wendland_c3\"")
        );
        let expected = "params.toml:2: [hydro] kernel = \"wendland_c3\": must be one of \
                        \"wendland_c2\", \"cubic_spline\", \"wendland_c4\", \"wendland_c6\"";
        assert!(shown.starts_with(expected), "{shown}");
        for (section, key) in [
            ("initial_conditions", "kind"),
            ("initial_conditions", "lattice"),
            ("initial_conditions", "boundary"),
            ("hydro", "eos"),
            ("hydro", "viscosity_switch"),
            ("tree", "split"),
        ] {
            let (line, k, v, shown) = invalid_err(&format!("[{section}]\n{key} = \"nope\"\n"));
            assert_eq!((line, v.as_str()), (2, "\"nope\""), "{shown}");
            assert_eq!(k, format!("{section}.{key}"));
            assert!(shown.contains("must be one of"), "{shown}");
        }
    }

    #[test]
    fn every_range_rule() {
        let bad: &[(&str, &str, &str)] = &[
            ("initial_conditions", "resolution", "3"),
            ("initial_conditions", "resolution", "4097"),
            ("initial_conditions", "density", "0"),
            ("initial_conditions", "jitter", "-0.1"),
            ("initial_conditions", "jitter", "0.6"),
            ("initial_conditions", "velocity_dispersion", "-1"),
            ("hydro", "eta", "0.7"),
            ("hydro", "eta", "3.1"),
            ("hydro", "sound_speed", "0"),
            ("hydro", "gamma", "1"),
            ("hydro", "rho_crit", "0"),
            ("hydro", "external_pressure", "-1"),
            ("hydro", "alpha", "-0.1"),
            ("hydro", "beta", "-1"),
            ("hydro", "alpha_min", "-0.1"),
            ("hydro", "alpha_min", "1.5"),
            ("hydro", "alpha_max", "0"),
            ("hydro", "alpha_decay", "0"),
            ("hydro", "h_tolerance", "0"),
            ("hydro", "h_tolerance", "0.1"),
            ("hydro", "max_h_iterations", "0"),
            ("tree", "leaf_size", "0"),
            ("tree", "leaf_size", "1025"),
            ("time", "t_end", "-1"),
            ("time", "courant", "0"),
            ("time", "courant", "1.5"),
            ("time", "acceleration", "0"),
            ("time", "energy", "-0.3"),
            ("time", "dt_min", "0"),
            ("time", "dt_max", "0"),
            ("time", "dt_max", "1e-13"),
            ("time", "bins", "41"),
            ("output", "snapshot_interval", "0"),
            ("output", "checkpoint_every_minutes", "-1"),
        ];
        for (section, key, value) in bad {
            let text = format!("[{section}]\n{key} = {value}\n");
            let (line, k, v, shown) = invalid_err(&text);
            assert_eq!((line, v.as_str()), (2, *value), "{shown}");
            assert_eq!(k, format!("{section}.{key}"), "{shown}");
        }
        let good: &[(&str, &str, &str)] = &[
            ("initial_conditions", "resolution", "4"),
            ("initial_conditions", "resolution", "4096"),
            ("initial_conditions", "jitter", "0.5"),
            ("hydro", "eta", "0.8"),
            ("hydro", "eta", "3.0"),
            ("hydro", "alpha", "0"),
            ("hydro", "beta", "0"),
            ("hydro", "alpha_min", "1"),
            ("tree", "leaf_size", "1"),
            ("tree", "leaf_size", "1024"),
            ("time", "t_end", "0"),
            ("time", "courant", "1"),
            ("time", "dt_max", "1e-12"),
            ("time", "bins", "0"),
            ("time", "bins", "40"),
        ];
        for (section, key, value) in good {
            let text = format!("[{section}]\n{key} = {value}\n");
            assert!(RunParams::from_toml_str(&text, PATH).is_ok(), "{text}");
        }
    }

    #[test]
    fn earliest_problem_in_the_file_is_reported() {
        let text = "[time]\nt_end = -1\n[hydro]\nsound_speed = -1\n";
        let (line, key, _, _) = invalid_err(text);
        assert_eq!((line, key.as_str()), (2, "time.t_end"));
    }

    #[test]
    fn validate_without_source_text_reports_line_zero() {
        let mut p = RunParams::default();
        p.hydro.kernel = "gauss".to_owned();
        let err = p.validate("", "generated").unwrap_err();
        let shown = err.to_string();
        assert!(matches!(err, ParamError::Invalid { line: 0, .. }));
        assert!(
            shown.starts_with("generated: [hydro] kernel = \"gauss\": must be one of"),
            "{shown}"
        );
    }

    #[test]
    fn from_file_reads_and_reports_io_errors() {
        let dir = std::env::temp_dir().join(format!("jeans-params-test-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let file = dir.join("params.toml");
        std::fs::write(&file, EXAMPLE).unwrap();
        let p = RunParams::from_file(&file).unwrap();
        assert_eq!(p.simulation.name, "sod_3d");
        std::fs::write(&file, "[hydro]\nsound_speed = -1\n").unwrap();
        let shown = RunParams::from_file(&file).unwrap_err().to_string();
        assert!(
            shown.starts_with(&format!("{}:2: [hydro] sound_speed = -1", file.display())),
            "{shown}"
        );
        std::fs::write(&file, b"[hydro]\nkernel = \"\xff\"\n").unwrap();
        let err = RunParams::from_file(&file).unwrap_err();
        assert!(
            matches!(
                err,
                ParamError::Parse {
                    line: 2,
                    column: 11,
                    ..
                }
            ),
            "{err}"
        );
        let missing = dir.join("missing.toml");
        let err = RunParams::from_file(&missing).unwrap_err();
        assert!(matches!(err, ParamError::Io { .. }));
        assert!(err.to_string().contains("missing.toml"), "{err}");
        std::fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn strings_with_odd_characters_round_trip() {
        let mut p = RunParams::default();
        p.simulation.name = "a \"quoted\" \\ name\twith\nnewline \u{1} é 🚀".to_owned();
        p.output.directory = "C:\\runs\\x".to_owned();
        p.hydro.eta = Some(1.2345678901234567);
        p.hydro.rho_crit = 1.2345e300;
        p.time.dt_min = 5e-324;
        let back = RunParams::from_toml_str(&p.to_toml_string(), PATH).unwrap();
        assert_eq!(back, p);
    }

    const PHYSICAL: &str = r#"[units]
mass = "Msun"
length = "pc"
time = "Myr"

[initial_conditions]
density = "1e-20 g/cm^3"
velocity_dispersion = 0.5

[hydro]
sound_speed = "0.19 km/s"
rho_crit = "1e-14 g/cm^3"
external_pressure = "1e-12 dyn/cm^2"

[gravity]
enabled = true
softening = "100 au"

[sinks]
enabled = true
rho_create = "1e-12 g/cm^3"
r_acc = "5 au"

[time]
t_end = "0.3 Myr"
dt_max = "1 kyr"

[output]
snapshot_interval = "30 kyr"
"#;

    #[test]
    fn quantities_are_converted_to_code_units() {
        use jeans::units::cgs;
        let p = RunParams::from_toml_str(PHYSICAL, PATH).unwrap();
        let rel = |a: f64, b: f64| (a - b).abs() <= 1e-14 * b.abs();
        let density = cgs::MSUN / cgs::PC.powi(3);
        let velocity = cgs::PC / cgs::MYR;
        assert!(rel(p.initial_conditions.density, 1e-20 / density));
        // A bare number stays in code units.
        assert_eq!(p.initial_conditions.velocity_dispersion, 0.5);
        assert!(rel(p.hydro.sound_speed, 0.19e5 / velocity));
        assert!(
            (p.hydro.sound_speed - 0.1943).abs() < 1e-4,
            "{}",
            p.hydro.sound_speed
        );
        assert!(rel(p.hydro.rho_crit, 1e-14 / density));
        let pressure = cgs::MSUN / cgs::PC / cgs::MYR.powi(2);
        assert!(rel(p.hydro.external_pressure, 1e-12 / pressure));
        assert!(rel(p.gravity.softening, 100.0 * cgs::AU / cgs::PC));
        assert!(rel(p.sinks.r_acc, 5.0 * cgs::AU / cgs::PC));
        assert!(rel(p.sinks.rho_create, 1e-12 / density));
        assert_eq!(p.time.t_end, 0.3);
        assert_eq!(p.time.dt_max, 1e-3);
        assert!(rel(p.output.snapshot_interval, 0.03));
        // G follows from the units: 4.50e-3 pc^3 Msun^-1 Myr^-2.
        assert!((p.gravity.g - 4.4985e-3).abs() < 1e-6, "{}", p.gravity.g);
        let u = p.physical_units().unwrap();
        assert_eq!(
            (u.mass_name.as_str(), u.length_name.as_str()),
            ("Msun", "pc")
        );
        assert_eq!(u.time_name.as_deref(), Some("Myr"));
        // The written parameters (numbers in code units, with [units]) read back equal.
        let text = p.to_toml_string();
        assert!(text.contains("[units]\n"), "{text}");
        assert_eq!(RunParams::from_toml_str(&text, PATH).unwrap(), p);
        let via_serde = toml::to_string(&p).unwrap();
        assert_eq!(RunParams::from_toml_str(&via_serde, PATH).unwrap(), p);
    }

    #[test]
    fn time_unit_from_velocity_or_from_g_equal_one() {
        use jeans::units::cgs;
        let p = RunParams::from_toml_str(
            "[units]\nmass = \"Msun\"\nlength = \"pc\"\nvelocity = \"km/s\"\n[hydro]\nsound_speed = \"0.2 km/s\"\n",
            PATH,
        )
        .unwrap();
        let u = p.physical_units().unwrap();
        assert_eq!(u.time_cgs, cgs::PC / 1e5);
        assert!((p.hydro.sound_speed - 0.2).abs() < 1e-15);
        assert!((p.gravity.g - 4.3009e-3).abs() < 1e-7, "{}", p.gravity.g);
        // Mass and length only: G = 1 exactly, time unit sqrt(L^3 / (G M)) = 14.9 Myr.
        let p =
            RunParams::from_toml_str("[units]\nmass = \"Msun\"\nlength = \"pc\"\n", PATH).unwrap();
        assert_eq!(p.gravity.g, 1.0);
        let u = p.physical_units().unwrap();
        assert!((u.time_cgs / cgs::MYR - 14.91).abs() < 0.01);
        // A bare number is in cgs; a consistent [gravity] g is accepted.
        let p = RunParams::from_toml_str(
            "[units]\nmass = 2\nlength = 4.0\ntime = \"0.5 s\"\n[gravity]\ng = \"6.6743e-8 cm^3/(g s^2)\"\n",
            PATH,
        )
        .unwrap();
        let u = p.physical_units().unwrap();
        assert_eq!((u.mass_cgs, u.length_cgs, u.time_cgs), (2.0, 4.0, 0.5));
        assert_eq!(u.mass_name, "2 g");
        assert_eq!(p.gravity.g, u.g_code);
        assert_eq!(p.gravity.g, cgs::G * 2.0 * 0.25 / 64.0);
    }

    #[test]
    fn unit_errors_are_one_line_naming_key_and_value() {
        let cases: &[(&str, &str)] = &[
            (
                "[units]\nmass = \"Msun\"\nlength = \"pc\"\n[hydro]\nsound_speed = \"0.19 kg\"\n",
                "params.toml:5:15: [hydro] sound_speed = \"0.19 kg\": expected a velocity (L T^-1), got M",
            ),
            (
                "[units]\nmass = \"Msun\"\nlength = \"pc\"\n[sinks]\nr_acc = \"5 astro\"\n",
                "params.toml:5:9: [sinks] r_acc = \"5 astro\": unknown unit 'astro'; known units: g, kg, Msun,",
            ),
            (
                "[time]\nt_end = \"0.3 Myr\"\n",
                "params.toml:2:9: [time] t_end = \"0.3 Myr\": a value with a unit needs a [units] section",
            ),
            (
                "[units]\nmass = \"Msol\"\nlength = \"pc\"\n",
                "params.toml:2: [units] mass = \"Msol\": unknown unit 'Msol'",
            ),
            (
                "[units]\nmass = \"Msun\"\nlength = \"km/s\"\n",
                "params.toml:3: [units] length = \"km/s\": expected a length (L), got L T^-1",
            ),
            (
                "[units]\nmass = \"Msun\"\nlength = \"pc\"\ntime = \"Myr\"\nvelocity = \"km/s\"\n",
                "params.toml:5: [units] velocity = \"km/s\": give the time unit or the velocity unit, not both",
            ),
            (
                "[units]\nlength = \"pc\"\n",
                "params.toml: [units] mass = \"\": a mass and a length unit are both needed",
            ),
            (
                "[units]\nmass = \"Msun\"\nlength = \"pc\"\ntime = \"Myr\"\n[gravity]\ng = 1.0\n",
                "params.toml:6: [gravity] g = 1.0: conflicts with [units], by which G = 0.0044985",
            ),
            (
                "[units]\nmass = -1\nlength = \"pc\"\n",
                "params.toml:2: [units] mass = -1: must be finite and > 0",
            ),
            (
                "[units]\nmass = \"Msun\"\nlength = \"pc\"\n[hydro]\nsound_speed = \"-0.19 km/s\"\n",
                "params.toml:5: [hydro] sound_speed = \"-0.19 km/s\": must be finite and > 0",
            ),
        ];
        for (text, want) in cases {
            let shown = RunParams::from_toml_str(text, PATH)
                .unwrap_err()
                .to_string();
            assert!(shown.starts_with(want), "{shown}\nwanted: {want}");
            assert!(!shown.contains('\n'), "{shown}");
        }
    }

    /// xorshift64*: a tiny deterministic RNG for the fuzz test.
    struct Rng(u64);
    impl Rng {
        fn next(&mut self) -> u64 {
            self.0 ^= self.0 >> 12;
            self.0 ^= self.0 << 25;
            self.0 ^= self.0 >> 27;
            self.0.wrapping_mul(0x2545_F491_4F6C_DD1D)
        }
        fn below(&mut self, n: usize) -> usize {
            (self.next() % (n.max(1) as u64)) as usize
        }
    }

    #[test]
    fn random_mutations_never_panic() {
        const BYTES: &[u8] = b"\"'[]{}=.,-+_#\n\r\t 0123456789eEinfa.xz\\\x00\x7f\xc3\xa9\xff";
        let mut rng = Rng(0x9E37_79B9_7F4A_7C15);
        let (mut ok, mut failed) = (0, 0);
        for _ in 0..2000 {
            let mut bytes = EXAMPLE.as_bytes().to_vec();
            for _ in 0..1 + rng.below(4) {
                let at = rng.below(bytes.len());
                match rng.below(5) {
                    0 | 1 => bytes[at] = BYTES[rng.below(BYTES.len())],
                    2 => bytes.insert(at, BYTES[rng.below(BYTES.len())]),
                    3 => {
                        bytes.remove(at);
                    }
                    _ => bytes.truncate(at),
                }
                if bytes.is_empty() {
                    break;
                }
            }
            let text = String::from_utf8_lossy(&bytes);
            match RunParams::from_toml_str(&text, PATH) {
                Ok(p) => {
                    ok += 1;
                    let _ = p.flatten();
                    let back = RunParams::from_toml_str(&p.to_toml_string(), PATH);
                    assert_eq!(back.ok().as_ref(), Some(&p), "round trip of:\n{text}");
                }
                Err(e) => {
                    failed += 1;
                    let shown = e.to_string();
                    assert!(!shown.contains('\n') && !shown.contains('\r'), "{shown:?}");
                    assert!(shown.starts_with("params.toml"), "{shown}");
                }
            }
        }
        assert!(ok > 50 && failed > 50, "ok {ok}, failed {failed}");
    }
}

impl RunParams {
    /// The built-in default problem of `jeans run` without a parameter file: the founding
    /// document's case, an isothermal cloud collapsing under its own gravity (the rotating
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

#[cfg(test)]
mod docs_tests {
    use super::*;

    /// The built-in default and examples/collapse/params.toml describe the same run (apart
    /// from the output folder).
    #[test]
    fn builtin_default_is_the_collapse_example() {
        let path = std::path::Path::new(env!("CARGO_MANIFEST_DIR"))
            .join("../../examples/collapse/params.toml");
        let mut example = RunParams::from_file(&path).unwrap();
        example.output.directory = "output".into();
        assert_eq!(example, RunParams::builtin_default());
    }

    /// docs/parameters.md holds `jeans params`'s output (every key with its doc and default,
    /// from the same table), so the documentation cannot fall behind.
    #[test]
    fn parameters_doc_is_the_generated_list() {
        let path =
            std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../../docs/parameters.md");
        let doc = std::fs::read_to_string(&path).expect("docs/parameters.md exists");
        let start = doc.find("```toml\n").expect("a toml block") + "```toml\n".len();
        let end = start + doc[start..].find("```").expect("the block's end");
        assert_eq!(
            &doc[start..end],
            RunParams::default().to_toml_string(),
            "docs/parameters.md: regenerate its toml block with `jeans params`"
        );
    }
}
