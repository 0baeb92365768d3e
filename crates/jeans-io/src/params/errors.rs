//! Why a parameter file was rejected, and where: [`ParamError`], the location of a byte
//! offset or a key in the document, and the one-line wording of TOML syntax errors, serde's
//! type errors and unknown keys or sections (with the closest known name as a suggestion).

use std::ops::Range;

use toml::de::{DeTable, DeValue};
use toml::Spanned;

use super::quantity::QUANTITY_MARK;
use super::{table, SECTIONS};

/// Longest value text quoted in an error message.
const MAX_VALUE_CHARS: usize = 60;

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

/// 1-based (line, column) of byte offset `pos`; the column counts characters.
pub(super) fn line_col(bytes: &[u8], pos: usize) -> (usize, usize) {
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
pub(super) fn find_key(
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
pub(super) fn check_sections_are_tables(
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
    table::keys()
        .filter(|k| k.section == section)
        .map(|k| k.name)
        .collect()
}

/// The section holding `key`, if any.
fn section_of(key: &str) -> Option<&'static str> {
    table::keys().find(|k| k.name == key).map(|k| k.section)
}

/// A serde/toml deserialization error (unknown key, wrong type) after the
/// document itself parsed.
pub(super) fn data_error(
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
pub(super) fn syntax_error(e: &toml::de::Error, text: &str, path: &str) -> ParamError {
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
pub(super) fn quote_value(raw: &str) -> String {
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
pub(super) fn closest<'a>(
    name: &str,
    candidates: impl Iterator<Item = &'a str>,
) -> Option<&'a str> {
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
