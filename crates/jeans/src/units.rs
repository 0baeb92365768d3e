//! Physical units: cgs constants, quantities written as text ("0.19 km/s", "1e-14 g/cm^3")
//! and the conversion between cgs and a run's code units.
//!
//! Pure functions only, so every front end (CLI, Python, MPI) reads parameters the same way.
//! A unit expression is a product of unit names, each with an optional integer power,
//! read left to right: `g/cm^3`, `km/s`, `Msun/pc^3`, `cm^2/s^2`, `cm^3/(g s^2)`,
//! `cm^3 g^-1 s^-2` (a space or `*` multiplies, `/` divides the next factor, `^` or `**`
//! raises, parentheses group).

use std::fmt;

/// Physical constants and units in cgs.
pub mod cgs {
    /// Newton's constant, cm^3 g^-1 s^-2 (CODATA 2018).
    pub const G: f64 = 6.674_30e-8;
    /// Solar mass, g (IAU 2015 nominal GM_sun over CODATA G).
    pub const MSUN: f64 = 1.988_41e33;
    /// Astronomical unit, cm (IAU 2012, exact).
    pub const AU: f64 = 1.495_978_707e13;
    /// Parsec, cm (IAU 2015: 648000/pi au).
    pub const PC: f64 = AU * 648_000.0 / std::f64::consts::PI;
    /// Julian year, s.
    pub const YR: f64 = 3.155_76e7;
    /// Megayear (Julian), s.
    pub const MYR: f64 = 1e6 * YR;
    /// Kilometre, cm.
    pub const KM: f64 = 1e5;
    /// Kilometre per second, cm s^-1.
    pub const KM_S: f64 = 1e5;
}

/// Exponents of mass, length and time.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Default)]
pub struct Dim {
    pub mass: i32,
    pub length: i32,
    pub time: i32,
}

impl Dim {
    pub const NONE: Dim = Dim::new(0, 0, 0);
    pub const MASS: Dim = Dim::new(1, 0, 0);
    pub const LENGTH: Dim = Dim::new(0, 1, 0);
    pub const TIME: Dim = Dim::new(0, 0, 1);
    pub const VELOCITY: Dim = Dim::new(0, 1, -1);
    pub const DENSITY: Dim = Dim::new(1, -3, 0);
    pub const PRESSURE: Dim = Dim::new(1, -1, -2);
    pub const ACCELERATION: Dim = Dim::new(0, 1, -2);
    pub const ENERGY: Dim = Dim::new(1, 2, -2);
    pub const SPECIFIC_ENERGY: Dim = Dim::new(0, 2, -2);
    /// Newton's constant.
    pub const GRAVITY: Dim = Dim::new(-1, 3, -2);
    /// An angular speed (radians are pure numbers).
    pub const ANGULAR_VELOCITY: Dim = Dim::new(0, 0, -1);

    pub const fn new(mass: i32, length: i32, time: i32) -> Dim {
        Dim { mass, length, time }
    }

    const fn times(self, o: Dim, sign: i32) -> Dim {
        Dim::new(
            self.mass + sign * o.mass,
            self.length + sign * o.length,
            self.time + sign * o.time,
        )
    }

    const fn pow(self, n: i32) -> Dim {
        Dim::new(self.mass * n, self.length * n, self.time * n)
    }

    /// "a velocity (L T^-1)", for messages.
    pub fn describe(self) -> String {
        let name = match self {
            Dim::NONE => return "a pure number".to_owned(),
            Dim::MASS => "a mass",
            Dim::LENGTH => "a length",
            Dim::TIME => "a time",
            Dim::VELOCITY => "a velocity",
            Dim::DENSITY => "a density",
            Dim::PRESSURE => "a pressure",
            Dim::ACCELERATION => "an acceleration",
            Dim::ENERGY => "an energy",
            Dim::SPECIFIC_ENERGY => "a specific energy",
            Dim::GRAVITY => "a gravitational constant",
            Dim::ANGULAR_VELOCITY => "an angular speed",
            _ => return format!("dimension {self}"),
        };
        format!("{name} ({self})")
    }
}

/// `M L^-3`, `L T^-1`; `1` when dimensionless.
impl fmt::Display for Dim {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        let parts: Vec<String> = [("M", self.mass), ("L", self.length), ("T", self.time)]
            .iter()
            .filter(|(_, e)| *e != 0)
            .map(|(s, e)| match e {
                1 => (*s).to_owned(),
                e => format!("{s}^{e}"),
            })
            .collect();
        if parts.is_empty() {
            f.write_str("1")
        } else {
            f.write_str(&parts.join(" "))
        }
    }
}

/// A parsed quantity: its value in cgs and its dimension.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Quantity {
    /// Value in cgs (the number itself when no unit was written).
    pub cgs: f64,
    pub dim: Dim,
    /// Whether the text named a unit ("0.5" alone has none: a number in code units).
    pub has_unit: bool,
}

/// Why a quantity or unit expression was refused; one line.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct UnitError(pub String);

impl fmt::Display for UnitError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(&self.0)
    }
}

impl std::error::Error for UnitError {}

/// The named units: symbol, value in cgs, dimension.
const UNITS: &[(&str, f64, Dim)] = &[
    ("g", 1.0, Dim::MASS),
    ("kg", 1e3, Dim::MASS),
    ("Msun", cgs::MSUN, Dim::MASS),
    ("cm", 1.0, Dim::LENGTH),
    ("m", 1e2, Dim::LENGTH),
    ("km", cgs::KM, Dim::LENGTH),
    ("au", cgs::AU, Dim::LENGTH),
    ("pc", cgs::PC, Dim::LENGTH),
    ("kpc", 1e3 * cgs::PC, Dim::LENGTH),
    ("Mpc", 1e6 * cgs::PC, Dim::LENGTH),
    ("s", 1.0, Dim::TIME),
    ("yr", cgs::YR, Dim::TIME),
    ("kyr", 1e3 * cgs::YR, Dim::TIME),
    ("Myr", cgs::MYR, Dim::TIME),
    ("Gyr", 1e9 * cgs::YR, Dim::TIME),
    ("dyn", 1.0, Dim::ACCELERATION.times(Dim::MASS, 1)),
    ("erg", 1.0, Dim::ENERGY),
];

/// The symbols of the named units, for messages and documentation.
pub fn unit_names() -> Vec<&'static str> {
    UNITS.iter().map(|u| u.0).collect()
}

/// cgs value and dimension of a named unit.
pub fn named_unit(name: &str) -> Option<(f64, Dim)> {
    UNITS
        .iter()
        .find(|u| u.0 == name)
        .map(|&(_, value, dim)| (value, dim))
}

/// Parses "value unit-expression" ("0.19 km/s", "1e-14 g/cm^3", "5au"), a bare number
/// ("0.5": no unit) or a unit alone ("Msun" = 1 Msun).
pub fn parse_quantity(text: &str) -> Result<Quantity, UnitError> {
    let t = text.trim();
    if t.is_empty() {
        return Err(UnitError(
            "empty quantity: expected a number and a unit, e.g. \"0.19 km/s\"".into(),
        ));
    }
    let (value, rest) = split_number(t);
    let value = value.unwrap_or(1.0);
    if rest.is_empty() {
        if t.parse::<f64>().is_err() {
            return Err(UnitError(format!("'{t}' is not a number")));
        }
        return Ok(Quantity {
            cgs: value,
            dim: Dim::NONE,
            has_unit: false,
        });
    }
    if !rest.starts_with(|c: char| c.is_ascii_alphabetic() || c == '_' || c == '(') {
        let first = t.split_whitespace().next().unwrap_or(t);
        return Err(UnitError(format!(
            "'{first}' is not a number followed by a unit (e.g. \"0.19 km/s\")"
        )));
    }
    let (factor, dim) = parse_unit(rest)?;
    Ok(Quantity {
        cgs: value * factor,
        dim,
        has_unit: true,
    })
}

/// The leading number of `t` (if any) and the rest, trimmed.
fn split_number(t: &str) -> (Option<f64>, &str) {
    // "inf s", "1e-14 g/cm^3": the first word.
    if let Some((first, rest)) = t.split_once(char::is_whitespace) {
        if let Ok(v) = first.parse::<f64>() {
            return (Some(v), rest.trim());
        }
    }
    if let Ok(v) = t.parse::<f64>() {
        return (Some(v), "");
    }
    // "5au", "2e33g": the longest numeric prefix that parses.
    let numeric = t
        .char_indices()
        .take_while(|(_, c)| c.is_ascii_digit() || matches!(c, '.' | '+' | '-' | 'e' | 'E'))
        .map(|(i, c)| i + c.len_utf8())
        .last()
        .unwrap_or(0);
    for end in (1..=numeric).rev() {
        if let Some(v) = t.get(..end).and_then(|s| s.parse::<f64>().ok()) {
            return (Some(v), t[end..].trim());
        }
    }
    (None, t)
}

/// Parses a unit expression into its cgs value and dimension.
pub fn parse_unit(expr: &str) -> Result<(f64, Dim), UnitError> {
    let mut p = Parser {
        s: expr.as_bytes(),
        at: 0,
        text: expr,
    };
    let out = p.product()?;
    p.skip_space();
    if p.at < p.s.len() {
        return Err(p.error("unexpected"));
    }
    Ok(out)
}

struct Parser<'a> {
    s: &'a [u8],
    at: usize,
    text: &'a str,
}

impl Parser<'_> {
    fn skip_space(&mut self) {
        while self.s.get(self.at).is_some_and(|b| b.is_ascii_whitespace()) {
            self.at += 1;
        }
    }

    fn peek(&self) -> Option<u8> {
        self.s.get(self.at).copied()
    }

    fn error(&self, what: &str) -> UnitError {
        let rest = self.text.get(self.at..).unwrap_or("");
        if rest.is_empty() {
            UnitError(format!("unit '{}': {what} the end", self.text))
        } else {
            UnitError(format!("unit '{}': {what} '{rest}'", self.text))
        }
    }

    /// factor (('*' | '/' | space) factor)*
    fn product(&mut self) -> Result<(f64, Dim), UnitError> {
        let (mut value, mut dim) = self.factor()?;
        loop {
            let before = self.at;
            self.skip_space();
            let spaced = self.at > before;
            let sign = match self.peek() {
                Some(b'*') if self.s.get(self.at + 1) != Some(&b'*') => {
                    self.at += 1;
                    1
                }
                Some(b'/') => {
                    self.at += 1;
                    -1
                }
                Some(b'(') => 1,
                Some(c) if spaced && (c.is_ascii_alphabetic() || c == b'_') => 1,
                _ => {
                    self.at = before;
                    return Ok((value, dim));
                }
            };
            let (v, d) = self.factor()?;
            value = if sign > 0 { value * v } else { value / v };
            dim = dim.times(d, sign);
        }
    }

    /// atom ('^' int | '**' int)?
    fn factor(&mut self) -> Result<(f64, Dim), UnitError> {
        self.skip_space();
        let (value, dim) = match self.peek() {
            Some(b'(') => {
                self.at += 1;
                let inner = self.product()?;
                self.skip_space();
                if self.peek() != Some(b')') {
                    return Err(self.error("expected ')' at"));
                }
                self.at += 1;
                inner
            }
            Some(c) if c.is_ascii_alphabetic() || c == b'_' => {
                let start = self.at;
                while self
                    .peek()
                    .is_some_and(|c| c.is_ascii_alphanumeric() || c == b'_')
                {
                    self.at += 1;
                }
                let name = &self.text[start..self.at];
                named_unit(name).ok_or_else(|| unknown_unit(name))?
            }
            _ => return Err(self.error("expected a unit name at")),
        };
        let after = self.at;
        self.skip_space();
        let caret = match (self.peek(), self.s.get(self.at + 1)) {
            (Some(b'^'), _) => 1,
            (Some(b'*'), Some(b'*')) => 2,
            _ => {
                // Leave the space: it may be the product's implicit multiplication.
                self.at = after;
                return Ok((value, dim));
            }
        };
        self.at += caret;
        let n = self.exponent()?;
        Ok((value.powi(n), dim.pow(n)))
    }

    /// A signed integer, optionally in parentheses.
    fn exponent(&mut self) -> Result<i32, UnitError> {
        self.skip_space();
        let paren = self.peek() == Some(b'(');
        if paren {
            self.at += 1;
            self.skip_space();
        }
        let start = self.at;
        if matches!(self.peek(), Some(b'-' | b'+')) {
            self.at += 1;
        }
        while self.peek().is_some_and(|c| c.is_ascii_digit()) {
            self.at += 1;
        }
        let n = self.text[start..self.at]
            .parse::<i32>()
            .ok()
            .filter(|n| n.abs() <= 12)
            .ok_or_else(|| {
                self.at = start;
                self.error("expected an integer power (-12 to 12) at")
            })?;
        if paren {
            self.skip_space();
            if self.peek() != Some(b')') {
                return Err(self.error("expected ')' at"));
            }
            self.at += 1;
        }
        Ok(n)
    }
}

fn unknown_unit(name: &str) -> UnitError {
    let lower = name.to_ascii_lowercase();
    let hint = UNITS
        .iter()
        .find(|u| u.0.to_ascii_lowercase() == lower)
        .map(|u| format!(" (did you mean '{}'?)", u.0))
        .unwrap_or_default();
    UnitError(format!(
        "unknown unit '{name}'{hint}; known units: {}",
        unit_names().join(", ")
    ))
}

/// A run's code units: the cgs values of its unit mass, length and time.
#[derive(Clone, Debug, PartialEq)]
pub struct Units {
    pub mass_cgs: f64,
    pub length_cgs: f64,
    pub time_cgs: f64,
    /// Labels of the mass and length units ("Msun", "pc", "2 g").
    pub mass_name: String,
    pub length_name: String,
    /// Label of the time unit when it was given by name ("Myr"); `None` when it follows
    /// from a velocity unit or from G = 1 (times are then shown in [`Units::time_display`]).
    pub time_name: Option<String>,
    /// Newton's constant in code units; exactly 1 when the time unit was chosen for it.
    pub g_code: f64,
}

impl Units {
    /// From mass, length and time units in cgs.
    pub fn from_mass_length_time(mass_cgs: f64, length_cgs: f64, time_cgs: f64) -> Units {
        Units {
            mass_cgs,
            length_cgs,
            time_cgs,
            mass_name: format!("{mass_cgs:e} g"),
            length_name: format!("{length_cgs:e} cm"),
            time_name: Some(format!("{time_cgs:e} s")),
            g_code: cgs::G * mass_cgs * time_cgs * time_cgs / length_cgs.powi(3),
        }
    }

    /// Mass and length units with the time unit chosen so that G = 1 in code units (as
    /// PHANTOM does): t = sqrt(L^3 / (G M)).
    pub fn with_unit_g(mass_cgs: f64, length_cgs: f64) -> Units {
        let time_cgs = (length_cgs.powi(3) / (cgs::G * mass_cgs)).sqrt();
        Units {
            time_name: None,
            g_code: 1.0,
            ..Units::from_mass_length_time(mass_cgs, length_cgs, time_cgs)
        }
    }

    /// cgs value of one code unit of dimension `dim`.
    pub fn cgs_per_code(&self, dim: Dim) -> f64 {
        self.mass_cgs.powi(dim.mass)
            * self.length_cgs.powi(dim.length)
            * self.time_cgs.powi(dim.time)
    }

    /// A cgs value of dimension `dim` in code units.
    pub fn to_code(&self, cgs: f64, dim: Dim) -> f64 {
        cgs / self.cgs_per_code(dim)
    }

    /// A code value of dimension `dim` in cgs.
    pub fn to_cgs(&self, code: f64, dim: Dim) -> f64 {
        code * self.cgs_per_code(dim)
    }

    /// The unit times are shown in, with its cgs value: the named time unit, else the
    /// largest of s, yr, kyr, Myr, Gyr not above ten code time units.
    pub fn time_display(&self) -> (String, f64) {
        if let Some(name) = &self.time_name {
            return (name.clone(), self.time_cgs);
        }
        let pick = ["Gyr", "Myr", "kyr", "yr"]
            .iter()
            .filter_map(|n| named_unit(n).map(|(v, _)| (*n, v)))
            .find(|(_, v)| *v <= 10.0 * self.time_cgs)
            .unwrap_or(("s", 1.0));
        (pick.0.to_owned(), pick.1)
    }

    /// The largest of yr, kyr, Myr, Gyr not above ten code time units (else s), with its
    /// cgs value, whatever the time unit's name.
    pub fn time_display_auto(&self) -> (String, f64) {
        Units {
            time_name: None,
            ..self.clone()
        }
        .time_display()
    }

    /// A code time in the display unit: (value, unit name).
    pub fn show_time(&self, t_code: f64) -> (f64, String) {
        let (name, cgs) = self.time_display();
        (t_code * self.time_cgs / cgs, name)
    }
}

/// The unit part of a label ("10 Msun" -> "Msun", "0.1 pc" -> "pc") and its cgs value,
/// for showing values in a named unit; `None` when the label names no known unit.
pub fn label_unit(label: &str) -> Option<(String, f64)> {
    let (_, rest) = split_number(label.trim());
    let (cgs, _) = parse_unit(rest).ok()?;
    Some((rest.to_owned(), cgs))
}

/// Converts a quantity to code units, checking its dimension; `None` units = code units,
/// where only a bare number (no unit) is accepted.
pub fn quantity_to_code(
    q: &Quantity,
    expected: Dim,
    units: Option<&Units>,
) -> Result<f64, UnitError> {
    if !q.has_unit {
        return Ok(q.cgs);
    }
    if q.dim != expected {
        return Err(UnitError(format!(
            "expected {}, got {}",
            expected.describe(),
            if q.dim == Dim::NONE {
                "a pure number".to_owned()
            } else {
                q.dim.to_string()
            }
        )));
    }
    match units {
        Some(u) => Ok(u.to_code(q.cgs, expected)),
        None => Err(UnitError(
            "a value with a unit needs a [units] section (without one, values are plain numbers in code units)".into(),
        )),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn close(a: f64, b: f64, rel: f64) -> bool {
        (a - b).abs() <= rel * b.abs()
    }

    #[test]
    fn named_units_in_cgs() {
        let want: &[(&str, f64, Dim)] = &[
            ("g", 1.0, Dim::MASS),
            ("kg", 1000.0, Dim::MASS),
            ("Msun", 1.98841e33, Dim::MASS),
            ("cm", 1.0, Dim::LENGTH),
            ("m", 100.0, Dim::LENGTH),
            ("km", 1e5, Dim::LENGTH),
            ("au", 1.495978707e13, Dim::LENGTH),
            ("pc", 3.0857e18, Dim::LENGTH),
            ("kpc", 3.0857e21, Dim::LENGTH),
            ("Mpc", 3.0857e24, Dim::LENGTH),
            ("s", 1.0, Dim::TIME),
            ("yr", 3.15576e7, Dim::TIME),
            ("kyr", 3.15576e10, Dim::TIME),
            ("Myr", 3.15576e13, Dim::TIME),
            ("Gyr", 3.15576e16, Dim::TIME),
            ("dyn", 1.0, Dim::new(1, 1, -2)),
            ("erg", 1.0, Dim::new(1, 2, -2)),
        ];
        assert_eq!(want.len(), UNITS.len());
        for &(name, cgs, dim) in want {
            let (v, d) = parse_unit(name).unwrap();
            assert!(close(v, cgs, 2e-5), "{name}: {v} vs {cgs}");
            assert_eq!(d, dim, "{name}");
        }
        // The parsec from its definition, to the last digits.
        assert!(close(cgs::PC, 3.085_677_581_491_367e18, 1e-15));
    }

    #[test]
    fn compound_expressions() {
        let cases: &[(&str, f64, Dim)] = &[
            ("1e-14 g/cm^3", 1e-14, Dim::DENSITY),
            ("0.19 km/s", 1.9e4, Dim::VELOCITY),
            ("1 Msun/pc^3", cgs::MSUN / cgs::PC.powi(3), Dim::DENSITY),
            ("4 cm^2/s^2", 4.0, Dim::SPECIFIC_ENERGY),
            ("6.6743e-8 cm^3/(g s^2)", cgs::G, Dim::GRAVITY),
            ("6.6743e-8 cm^3 g^-1 s^-2", cgs::G, Dim::GRAVITY),
            ("6.6743e-8 cm**3 * g**-1 * s**(-2)", cgs::G, Dim::GRAVITY),
            ("5 au", 5.0 * cgs::AU, Dim::LENGTH),
            ("5au", 5.0 * cgs::AU, Dim::LENGTH),
            ("2e33g", 2e33, Dim::MASS),
            ("0.3 Myr", 0.3 * cgs::MYR, Dim::TIME),
            ("Msun", cgs::MSUN, Dim::MASS),
            ("2 dyn/cm^2", 2.0, Dim::PRESSURE),
            ("1 km/km", 1.0, Dim::NONE),
            ("inf s", f64::INFINITY, Dim::TIME),
        ];
        for &(text, cgs, dim) in cases {
            let q = parse_quantity(text).unwrap_or_else(|e| panic!("{text}: {e}"));
            assert!(q.has_unit, "{text}");
            assert!(
                cgs == q.cgs || close(q.cgs, cgs, 1e-14),
                "{text}: {} vs {cgs}",
                q.cgs
            );
            assert_eq!(q.dim, dim, "{text}");
        }
        assert_eq!(label_unit("10 Msun"), Some(("Msun".to_owned(), cgs::MSUN)));
        assert_eq!(label_unit("2e33 g"), Some(("g".to_owned(), 1.0)));
        assert_eq!(label_unit("2e33"), None);
        let q = parse_quantity(" 0.5 ").unwrap();
        assert_eq!((q.cgs, q.dim, q.has_unit), (0.5, Dim::NONE, false));
    }

    #[test]
    fn bad_expressions_are_one_line_errors() {
        for (text, needle) in [
            ("0.19 kms", "unknown unit 'kms'"),
            ("1 msun", "did you mean 'Msun'?"),
            ("1 g/", "expected a unit name at the end"),
            ("1 g^x", "integer power"),
            ("1 g^99", "integer power"),
            ("1 (g", "expected ')'"),
            ("1 g)", "unexpected ')'"),
            ("", "empty"),
            ("1.2.3", "not a number"),
            ("1 2 g", "'1' is not a number followed by a unit"),
            ("1 g/cm^3 + 1", "unexpected '+ 1'"),
        ] {
            let e = parse_quantity(text).unwrap_err().to_string();
            assert!(e.contains(needle), "{text:?}: {e}");
            assert!(!e.contains('\n'), "{e}");
        }
    }

    #[test]
    fn g_in_msun_pc_myr() {
        let (m, l, t) = (cgs::MSUN, cgs::PC, cgs::MYR);
        let u = Units::from_mass_length_time(m, l, t);
        // 4.50e-3 pc^3 Msun^-1 Myr^-2.
        assert!(close(u.g_code, 4.4985e-3, 1e-4), "{}", u.g_code);
        let g1 = Units::with_unit_g(m, l);
        assert_eq!(g1.g_code, 1.0);
        // The derived time unit gives G = 1 to rounding: 14.9 Myr for Msun and pc.
        let check = cgs::G * m * g1.time_cgs.powi(2) / l.powi(3);
        assert!(close(check, 1.0, 1e-14), "{check}");
        assert!(
            close(g1.time_cgs / cgs::MYR, 14.91, 1e-3),
            "{}",
            g1.time_cgs / cgs::MYR
        );
        assert_eq!(g1.time_display().0, "Myr");
        // Velocity unit of Msun, pc, G = 1: 0.0656 km/s.
        assert!(close(
            g1.cgs_per_code(Dim::VELOCITY) / cgs::KM_S,
            0.06558,
            1e-3
        ));
    }

    #[test]
    fn conversion_checks_the_dimension() {
        let u = Units::from_mass_length_time(2.0, 4.0, 0.5);
        let q = parse_quantity("8 cm/s").unwrap();
        assert_eq!(quantity_to_code(&q, Dim::VELOCITY, Some(&u)), Ok(1.0));
        let q = parse_quantity("2 g/cm^3").unwrap();
        assert_eq!(quantity_to_code(&q, Dim::DENSITY, Some(&u)), Ok(64.0));
        let e = quantity_to_code(&parse_quantity("0.19 kg").unwrap(), Dim::VELOCITY, Some(&u));
        assert_eq!(
            e.unwrap_err().to_string(),
            "expected a velocity (L T^-1), got M"
        );
        let e = quantity_to_code(&parse_quantity("1 km/km").unwrap(), Dim::LENGTH, Some(&u));
        assert_eq!(
            e.unwrap_err().to_string(),
            "expected a length (L), got a pure number"
        );
        let e = quantity_to_code(&parse_quantity("1 cm").unwrap(), Dim::LENGTH, None);
        assert!(e
            .unwrap_err()
            .to_string()
            .contains("needs a [units] section"));
        // A bare number is in code units, with or without units.
        let q = parse_quantity("3").unwrap();
        assert_eq!(quantity_to_code(&q, Dim::LENGTH, Some(&u)), Ok(3.0));
        assert_eq!(u.to_cgs(1.0, Dim::new(1, -3, 0)), 2.0 / 64.0);
    }
}
