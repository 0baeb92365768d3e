//! How the dimensional keys are read: a number in code units, or a quantity string
//! (`"0.19 km/s"`) converted with the units of the file being read ([`with_units`]).
//!
//! A key of the table with `dim Velocity` is read through [`Quantity<Velocity>`] and holds
//! an `f64`; the marker type names its dimension once, for the reading, the error message
//! and the comment `jeans params` writes.

use std::fmt;
use std::marker::PhantomData;

use jeans::units::{parse_quantity, quantity_to_code, Dim, Units};
use serde::de::{self, Deserializer, Visitor};
use serde::Deserialize;

use super::text::{toml_float, toml_string};

/// A dimension of the table's `dim` column.
pub trait Dimension {
    const DIM: Dim;
}

macro_rules! dimensions {
    ($($(#[$doc:meta])* $name:ident = $dim:expr),* $(,)?) => {$(
        $(#[$doc])*
        #[derive(Clone, Copy, Debug)]
        pub struct $name;
        impl Dimension for $name {
            const DIM: Dim = $dim;
        }
    )*};
}

dimensions!(
    Density = Dim::DENSITY,
    Velocity = Dim::VELOCITY,
    Pressure = Dim::PRESSURE,
    Time = Dim::TIME,
    Length = Dim::LENGTH,
    Gravity = Dim::GRAVITY,
    Mass = Dim::MASS,
    AngularVelocity = Dim::ANGULAR_VELOCITY,
);

/// An example quantity of a dimension, for documentation and messages.
pub(super) fn example(dim: Dim) -> &'static str {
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

/// Marks a quantity's error message (`= "value": why`) for the error rendering, which then
/// writes `[section] key = "value": why`.
pub(super) const QUANTITY_MARK: &str = "= ";

thread_local! {
    /// The units of the file being deserialized (serde gives a field no other context).
    static PARSE_UNITS: std::cell::RefCell<Option<Units>> = const { std::cell::RefCell::new(None) };
}

/// Runs `f` with `units` as the units quantity strings are converted with.
pub(super) fn with_units<T>(units: Option<Units>, f: impl FnOnce() -> T) -> T {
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

/// A dimensional value as read: the number in code units.
pub struct Quantity<D>(pub f64, PhantomData<D>);

impl<D> From<f64> for Quantity<D> {
    fn from(x: f64) -> Self {
        Quantity(x, PhantomData)
    }
}

impl<D> From<Quantity<D>> for f64 {
    fn from(q: Quantity<D>) -> f64 {
        q.0
    }
}

struct Dimensional(Dim);

impl Visitor<'_> for Dimensional {
    type Value = f64;

    fn expecting(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(
            f,
            "a number (code units) or a quantity such as \"{}\"",
            example(self.0)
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

impl<'de, D: Dimension> Deserialize<'de> for Quantity<D> {
    fn deserialize<De: Deserializer<'de>>(d: De) -> Result<Self, De::Error> {
        d.deserialize_any(Dimensional(D::DIM)).map(Quantity::from)
    }
}

/// A `[units]` value as read: a string, or a number (cgs) kept as its text.
pub struct UnitSpec(pub String);

impl From<String> for UnitSpec {
    fn from(s: String) -> Self {
        UnitSpec(s)
    }
}

impl From<UnitSpec> for String {
    fn from(u: UnitSpec) -> String {
        u.0
    }
}

struct UnitSpecVisitor;

impl Visitor<'_> for UnitSpecVisitor {
    type Value = String;

    fn expecting(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str("a unit name such as \"pc\" or a number in cgs")
    }

    fn visit_f64<E: de::Error>(self, v: f64) -> Result<String, E> {
        Ok(toml_float(v))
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

impl<'de> Deserialize<'de> for UnitSpec {
    fn deserialize<D: Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
        d.deserialize_any(UnitSpecVisitor).map(UnitSpec)
    }
}
