//! The key table: every parameter once, as `(section, name, type, default, rule, doc)`.
//!
//! Each section file (`simulation.rs`, `hydro.rs`, ...) declares its keys with `section!`:
//!
//! ```text
//! section! {
//!     /// `[time]`: end time and time-step criteria.
//!     [time] TimeSection {
//!         t_end: f64 = 0.2, dim Time, rule Real(">= 0"), "end time (simulated), {range}";
//!         max_steps: u64 = 0, rule Any, "step limit; 0 = unlimited";
//!     }
//! }
//! ```
//!
//! A row is `name: type = default,` then optionally `dim Marker,` (a dimensional key: a
//! number in code units or a quantity string, read by `quantity::Quantity`) or
//! `read Type,` (another reader, converted `Into` the field's type), then `rule ...,` (the
//! range check, a [`Rule`]) and the doc: the comment `jeans params` writes above the key,
//! where `{range}` is the rule's range and `{names}` its allowed names, and a dimensional
//! key's dimension and example follow. From the rows come the section's struct (the doc is
//! each field's doc), its `Default`, its serde reading and writing, and `Section::KEYS`, the
//! descriptors from which [`RunParams`] derives `validate`, `to_toml_string`, `flatten`,
//! docs/parameters.md and the unknown-key suggestions. Adding a key is adding a row (and,
//! where the solver reads it, a line in the section's conversion beside it).

use jeans::units::Dim;

use super::errors::closest;
use super::quantity::example;
use super::text::{toml_float, toml_string};
use super::RunParams;

/// One key of the parameter file.
pub struct Key {
    pub section: &'static str,
    pub name: &'static str,
    /// The comment template (`{range}`, `{names}`: see the module docs).
    pub doc: &'static str,
    /// The dimension of a key that takes quantities.
    pub dim: Option<Dim>,
    pub rule: Rule,
    /// The key's value in a parameter set.
    pub get: fn(&RunParams) -> Val<'_>,
}

/// What values a key accepts (besides its type, which serde checks).
pub enum Rule {
    /// Any value of the type.
    Any,
    /// A finite real.
    Finite,
    /// A finite real in a range written as the docs show it: `"> 0"`, `">= 0"`, or an
    /// interval `"in [0, 0.5]"`, `"in (0, 1]"`, ... An unset optional passes.
    Real(&'static str),
    /// An integer in `"in [4, 4096]"` or `">= 1"`.
    Int(&'static str),
    /// One of these names.
    OneOf(&'static [&'static str]),
    /// A rule that reads other keys too: why the parameters are refused, if they are (the
    /// doc then states the range itself).
    Custom(fn(&RunParams) -> Option<String>),
    /// A [`Rule::Custom`] comparing the key with another key of its section, and checked
    /// right after it (where both are refused on one line, the other is reported).
    Compared(fn(&RunParams) -> Option<String>, &'static str),
}

impl Key {
    /// The comment written above the key: the doc with its range, names and dimension.
    pub fn comment(&self) -> String {
        let mut doc = self.doc.to_owned();
        match self.rule {
            Rule::Real(range) | Rule::Int(range) => doc = doc.replace("{range}", range),
            Rule::OneOf(allowed) => doc = doc.replace("{names}", &names(allowed)),
            _ => {}
        }
        match self.dim {
            Some(dim) => format!(
                "{doc}; {}: code units, or with [units] e.g. \"{}\"",
                dim.describe(),
                example(dim)
            ),
            None => doc,
        }
    }

    /// Why `p`'s value of this key is refused, if it is.
    pub fn check(&self, p: &RunParams) -> Option<String> {
        let val = (self.get)(p);
        match (&self.rule, val) {
            (Rule::Any, _) => None,
            (Rule::Finite, Val::Real(x)) => {
                (!x.is_finite()).then(|| format!("{x} is not allowed; must be finite"))
            }
            (Rule::Real(range), Val::Real(x) | Val::OptReal(Some(x))) => real(x, range),
            (Rule::Real(_), Val::OptReal(None)) => None,
            (Rule::Int(range), Val::Int(n)) => int_in(n, range),
            (Rule::OneOf(allowed), Val::Str(s)) => one_of(s, allowed),
            (Rule::Custom(f) | Rule::Compared(f, _), _) => f(p),
            _ => unreachable!("[{}] {}: rule and type disagree", self.section, self.name),
        }
    }
}

/// Every key, in file order.
pub fn keys() -> impl Iterator<Item = &'static Key> {
    super::TABLES.iter().flat_map(|t| t.iter())
}

/// Every key in the order the checks run (which decides between two keys refused on one
/// line): file order, but a [`Rule::Compared`] key right after the key it is compared with.
pub fn check_order() -> Vec<&'static Key> {
    let compared_with = |k: &Key| match k.rule {
        Rule::Compared(_, with) => Some(with),
        _ => None,
    };
    let mut order = Vec::new();
    for k in keys().filter(|k| compared_with(k).is_none()) {
        order.push(k);
        order.extend(keys().filter(|c| c.section == k.section && compared_with(c) == Some(k.name)));
    }
    order
}

/// A parameter value, for writing TOML and flat strings.
pub enum Val<'a> {
    Str(&'a str),
    Real(f64),
    Int(u64),
    Bool(bool),
    OptReal(Option<f64>),
}

impl Val<'_> {
    /// TOML syntax; `None` for an unset optional (no TOML representation).
    pub fn toml(&self) -> Option<String> {
        Some(match self {
            Val::Str(s) => toml_string(s),
            Val::Real(x) | Val::OptReal(Some(x)) => toml_float(*x),
            Val::Int(n) => n.to_string(),
            Val::Bool(b) => b.to_string(),
            Val::OptReal(None) => return None,
        })
    }

    /// Plain text (strings unquoted), for snapshot metadata.
    pub fn plain(&self) -> String {
        match self {
            Val::Str(s) => (*s).to_owned(),
            Val::OptReal(None) => "default".to_owned(),
            other => other.toml().unwrap_or_default(),
        }
    }
}

/// The types a key may have.
pub trait Value {
    fn val(&self) -> Val<'_>;
    /// Unset (left out of written TOML).
    fn is_unset(&self) -> bool {
        false
    }
}

impl Value for String {
    fn val(&self) -> Val<'_> {
        Val::Str(self)
    }
}

impl Value for f64 {
    fn val(&self) -> Val<'_> {
        Val::Real(*self)
    }
}

impl Value for u64 {
    fn val(&self) -> Val<'_> {
        Val::Int(*self)
    }
}

impl Value for usize {
    fn val(&self) -> Val<'_> {
        Val::Int(u64::try_from(*self).unwrap_or(u64::MAX))
    }
}

impl Value for bool {
    fn val(&self) -> Val<'_> {
        Val::Bool(*self)
    }
}

impl Value for Option<f64> {
    fn val(&self) -> Val<'_> {
        Val::OptReal(*self)
    }

    fn is_unset(&self) -> bool {
        self.is_none()
    }
}

/// serde's `skip_serializing_if` of every key.
pub fn is_unset<T: Value>(v: &T) -> bool {
    v.is_unset()
}

/// `"a" | "b" | "c"`, for the comment above a name-valued key.
pub fn names(allowed: &[&str]) -> String {
    allowed
        .iter()
        .map(|a| format!("\"{a}\""))
        .collect::<Vec<_>>()
        .join(" | ")
}

/// `"a", "b" or "c"`, for messages.
pub fn or_list(allowed: &[&str]) -> String {
    let quoted: Vec<_> = allowed.iter().map(|a| format!("\"{a}\"")).collect();
    match quoted.split_last() {
        Some((last, [])) => last.clone(),
        Some((last, rest)) => format!("{} or {last}", rest.join(", ")),
        None => String::new(),
    }
}

/// A range as the docs write it: lower and upper bound, each with whether it is included.
struct Bounds {
    lo: Option<(f64, bool)>,
    hi: Option<(f64, bool)>,
}

impl Bounds {
    /// `"> 0"`, `">= 1"`, `"in [0, 0.5]"`, `"in (0, 1]"`, ...
    fn parse(range: &str) -> Bounds {
        let num = |s: &str| -> f64 {
            s.trim()
                .parse()
                .unwrap_or_else(|_| panic!("bad bound in range {range:?}"))
        };
        if let Some(x) = range.strip_prefix(">= ") {
            return Bounds {
                lo: Some((num(x), true)),
                hi: None,
            };
        }
        if let Some(x) = range.strip_prefix("> ") {
            return Bounds {
                lo: Some((num(x), false)),
                hi: None,
            };
        }
        let inner = range
            .strip_prefix("in ")
            .unwrap_or_else(|| panic!("bad range {range:?}"));
        let (a, b) = inner[1..inner.len() - 1]
            .split_once(',')
            .unwrap_or_else(|| panic!("bad range {range:?}"));
        Bounds {
            lo: Some((num(a), inner.starts_with('['))),
            hi: Some((num(b), inner.ends_with(']'))),
        }
    }

    fn contains(&self, x: f64) -> bool {
        let above = self
            .lo
            .is_none_or(|(lo, closed)| if closed { x >= lo } else { x > lo });
        let below = self
            .hi
            .is_none_or(|(hi, closed)| if closed { x <= hi } else { x < hi });
        above && below
    }
}

/// Range check of a real that must be finite.
fn real(x: f64, range: &str) -> Option<String> {
    // A one-sided range is worded "finite and > 0"; an interval implies finiteness.
    let rule = if range.starts_with("in ") {
        range.to_owned()
    } else {
        format!("finite and {range}")
    };
    real_rule(x, Bounds::parse(range).contains(x), &rule)
}

/// Range check of a real that must be finite: `ok` is the range condition, `rule` its words.
pub fn real_rule(x: f64, ok: bool, rule: &str) -> Option<String> {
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

fn int_in(n: u64, range: &str) -> Option<String> {
    let b = Bounds::parse(range);
    if b.contains(n as f64) {
        return None;
    }
    let int = |x: f64| x as u64;
    Some(match (b.lo, b.hi) {
        (Some((lo, _)), None) => format!("must be >= {}", int(lo)),
        (Some((lo, _)), Some((hi, _))) => format!("must be in [{}, {}]", int(lo), int(hi)),
        _ => format!("must be {range}"),
    })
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

/// The type a row's value is read as: the field's own, `read Type`'s, or `dim Marker`'s.
macro_rules! raw_type {
    ($ty:ty;;) => { $ty };
    ($ty:ty; $via:ty;) => { $via };
    ($ty:ty;; $dim:ident) => { $crate::params::quantity::Quantity<$crate::params::quantity::$dim> };
}

macro_rules! dim_of {
    () => {
        None
    };
    ($dim:ident) => {
        Some(<$crate::params::quantity::$dim as $crate::params::quantity::Dimension>::DIM)
    };
}

/// A section of the parameter file from its key table (see the module docs).
macro_rules! section {
    (
        $(#[$meta:meta])*
        [$field:ident] $Section:ident {
            $(
                $key:ident : $ty:ty = $default:expr,
                $(read $via:ty,)?
                $(dim $dim:ident,)?
                rule $rule:expr,
                $doc:literal;
            )*
        }
    ) => {
        $(#[$meta])*
        #[derive(Clone, Debug, PartialEq, serde::Serialize)]
        pub struct $Section {
            $(
                #[doc = $doc]
                #[serde(skip_serializing_if = "crate::params::table::is_unset")]
                pub $key: $ty,
            )*
        }

        impl Default for $Section {
            fn default() -> Self {
                Self { $($key: $default,)* }
            }
        }

        impl $Section {
            /// The section's keys, in file order.
            pub const KEYS: &'static [$crate::params::table::Key] = {
                #[allow(unused_imports)]
                use $crate::params::table::Rule::*;
                &[$($crate::params::table::Key {
                    section: stringify!($field),
                    name: stringify!($key),
                    doc: $doc,
                    dim: $crate::params::table::dim_of!($($dim)?),
                    rule: $rule,
                    get: |p| $crate::params::table::Value::val(&p.$field.$key),
                },)*]
            };
        }

        /// The section as read: each key through its reader.
        mod raw {
            #[allow(unused_imports)]
            use super::*;

            #[derive(serde::Deserialize)]
            #[serde(deny_unknown_fields, default)]
            pub struct $Section {
                $(pub $key: $crate::params::table::raw_type!($ty; $($via)?; $($dim)?),)*
            }

            impl Default for $Section {
                fn default() -> Self {
                    let d = super::$Section::default();
                    Self { $($key: d.$key.into(),)* }
                }
            }
        }

        impl<'de> serde::Deserialize<'de> for $Section {
            fn deserialize<D: serde::Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
                let r = <raw::$Section as serde::Deserialize>::deserialize(d)?;
                Ok(Self { $($key: r.$key.into(),)* })
            }
        }
    };
}

/// An enum of names as the parameter file spells them (`ALL`, `NAMES`, `name`, `from_name`).
macro_rules! named {
    (
        $(#[$meta:meta])*
        pub enum $Enum:ident { $($(#[$vmeta:meta])* $Variant:ident = $name:literal,)* }
    ) => {
        $(#[$meta])*
        #[derive(Clone, Copy, Debug, PartialEq, Eq)]
        pub enum $Enum { $($(#[$vmeta])* $Variant,)* }

        impl $Enum {
            /// Every value, in the order the docs list them (the default first).
            pub const ALL: &'static [$Enum] = &[$($Enum::$Variant,)*];
            /// The names of [`Self::ALL`].
            pub const NAMES: &'static [&'static str] = &[$($name,)*];

            pub fn name(self) -> &'static str {
                match self { $($Enum::$Variant => $name,)* }
            }

            pub fn from_name(name: &str) -> Option<$Enum> {
                Self::ALL.iter().copied().find(|v| v.name() == name)
            }
        }
    };
}

pub(crate) use {dim_of, named, raw_type, section};

#[cfg(test)]
mod table_tests {
    use super::*;

    /// Every key is checked once, by a rule that fits its type (a mismatch panics), and
    /// every range and name list is written into its comment.
    #[test]
    fn every_key_is_checked_once() {
        let defaults = RunParams::default();
        for k in keys() {
            assert_eq!(k.check(&defaults), None, "[{}] {}", k.section, k.name);
        }
        let order: Vec<_> = check_order()
            .iter()
            .map(|k| format!("{}.{}", k.section, k.name))
            .collect();
        let mut all: Vec<_> = keys()
            .map(|k| format!("{}.{}", k.section, k.name))
            .collect();
        assert_eq!(order.len(), all.len(), "{order:?}");
        let mut sorted = order.clone();
        sorted.sort();
        all.sort();
        assert_eq!(sorted, all);
        for k in keys() {
            if let Rule::Real(r) | Rule::Int(r) = k.rule {
                let _ = Bounds::parse(r);
                assert!(k.doc.contains("{range}"), "{}: {}", k.name, k.doc);
            }
            if let Rule::OneOf(_) = k.rule {
                assert!(k.doc.contains("{names}"), "{}: {}", k.name, k.doc);
            }
            let c = k.comment();
            assert!(!c.contains("{range}") && !c.contains("{names}"), "{c}");
        }
    }
}
