//! TOML text of values: floats that read back exactly, basic strings.

/// A TOML float that reads back to exactly `x`.
pub(super) fn toml_float(x: f64) -> String {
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
pub(super) fn toml_string(s: &str) -> String {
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
