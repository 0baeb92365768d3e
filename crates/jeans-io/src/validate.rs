//! The figures and the markdown table of `jeans validate`: the problems
//! ([`jeans::problems::validation`]) give their figures as data, drawn here.

use crate::plot::{xy_figure, Curve, XyPanel, COLOURS, MORE_COLOURS};
use crate::raster::Rgb;
use crate::render::{figure, picture, Frame, Gas, Quantity, RenderOptions, SinkMark};
use jeans::problems::validation::{Check, Colour, Figure, Map, Outcome, Plot};
use jeans::problems::Validation;
use std::fmt::Write as _;
use std::path::{Path, PathBuf};

/// A problem's outcome once its figures are written: the checks, the summary and the
/// figures' paths.
pub struct Written {
    pub problem: &'static str,
    pub checks: Vec<Check>,
    pub summary: String,
    pub figures: Vec<PathBuf>,
}

/// Draws the figures of `outcome` into `dir`, in its order.
pub fn write_figures(problem: Validation, outcome: Outcome, dir: &Path) -> Result<Written, String> {
    let figures = outcome
        .figures
        .iter()
        .map(|f| {
            let path = dir.join(f.file());
            draw(f, &path)?;
            Ok(path)
        })
        .collect::<Result<_, String>>()?;
    Ok(Written {
        problem: problem.name(),
        checks: outcome.checks,
        summary: outcome.summary,
        figures,
    })
}

/// One figure to the PNG at `path`.
pub fn draw(f: &Figure, path: &Path) -> Result<(), String> {
    match f {
        Figure::Plot(p) => draw_plot(p, path),
        Figure::Map(m) => draw_map(m, path),
    }
}

/// The palette's colour of a curve: the four of [`COLOURS`], then the four of
/// [`MORE_COLOURS`].
fn rgb(c: Colour) -> Rgb {
    let series = |i: usize| {
        let k = i % (COLOURS.len() + MORE_COLOURS.len());
        if k < COLOURS.len() {
            COLOURS[k]
        } else {
            MORE_COLOURS[k - COLOURS.len()]
        }
    };
    match c {
        Colour::Black => [0, 0, 0],
        Colour::Series(i) => series(i),
        Colour::Dark(i) => series(i).map(|x| x / 2),
    }
}

fn draw_plot(p: &Plot, path: &Path) -> Result<(), String> {
    let panels: Vec<XyPanel> = p
        .panels
        .iter()
        .map(|panel| XyPanel {
            xlabel: &panel.xlabel,
            ylabel: &panel.ylabel,
            curves: panel
                .curves
                .iter()
                .map(|c| Curve {
                    name: &c.name,
                    colour: rgb(c.colour),
                    points: c.points.clone(),
                })
                .collect(),
        })
        .collect();
    xy_figure(&p.title, &panels).write_png(path)
}

/// The column-density render of `jeans render` (400 pixels, code units) of the map's gas.
fn draw_map(m: &Map, path: &Path) -> Result<(), String> {
    let frame = Frame {
        gas: Gas {
            pos: m.pos.clone(),
            mass: m.mass.clone(),
            h: m.h.clone(),
            u: m.u.clone(),
        },
        sinks: m
            .sinks
            .iter()
            .map(|&(pos, r_acc)| SinkMark { pos, r_acc })
            .collect(),
        time: m.time,
        periodic: None,
        kernel: m.kernel,
        units: crate::snapshot::CODE_UNITS,
        gamma: 5.0 / 3.0,
        run_name: m.title.clone(),
        eos: None,
    };
    let opts = RenderOptions {
        quantity: Quantity::ColumnDensity,
        axis: 2,
        centre: Some(m.centre),
        width: Some(m.width),
        resolution: 400,
        mu: 2.33,
        range: None,
        mass_fraction: crate::render::DEFAULT_MASS_FRACTION,
    };
    figure(&picture(&frame, &opts), None).write_png(path)
}

/// The markdown table of every check, with links to the figures relative to the table.
/// The problems of `outcomes` replace their rows and sections in `previous` (an earlier
/// table at the same place, or empty); the others' are kept as they were, each section
/// naming the command that made it (`command`), so that one problem can be validated again
/// alone.
pub fn table_markdown(outcomes: &[Written], table: &Path, command: &str, previous: &str) -> String {
    let old = PreviousTable::parse(previous);
    let mut rows = String::new();
    let mut sections = String::new();
    for p in Validation::ALL.map(Validation::name) {
        if let Some(o) = outcomes.iter().find(|o| o.problem == p) {
            for c in &o.checks {
                let _ = writeln!(
                    rows,
                    "| {} | {} | {:.3e} | {:.1e} | {} | {} |",
                    c.problem,
                    c.name,
                    c.value,
                    c.tolerance,
                    if c.passed() { "ok" } else { "**failed**" },
                    c.why
                );
            }
            let _ = writeln!(
                sections,
                "\n## {p}\n\nMade by `{command}`.\n\n{}\n",
                o.summary
            );
            for f in &o.figures {
                let _ = writeln!(sections, "![{p}]({})", relative_to(f, table));
            }
        } else if let Some((r, sec)) = old.problem(p) {
            rows.push_str(&r);
            sections.push_str(&sec);
        }
    }
    let mut s = String::new();
    let _ = writeln!(s, "# Validation\n");
    let _ = writeln!(
        s,
        "Each section below names the command that made it. Each check is a measured figure \
         against its tolerance; the run fails if any is out of it.\n"
    );
    let _ = writeln!(
        s,
        "| problem | check | measured | tolerance | result | why this tolerance |"
    );
    let _ = writeln!(s, "|---|---|---|---|---|---|");
    s.push_str(&rows);
    s.push_str(&sections);
    s
}

/// An earlier docs table, read back by problem.
struct PreviousTable<'a> {
    text: &'a str,
    /// The one command of a table from before the sections named theirs.
    command: Option<&'a str>,
}

impl<'a> PreviousTable<'a> {
    fn parse(text: &'a str) -> Self {
        let command = text
            .lines()
            .find_map(|l| l.strip_prefix("Made by `"))
            .and_then(|l| l.split('`').next());
        PreviousTable { text, command }
    }

    /// Problem `p`'s table rows and its section (from its heading to the next), with the
    /// command line added where the section lacks one.
    fn problem(&self, p: &str) -> Option<(String, String)> {
        let prefix = format!("| {p} |");
        let rows: String = self
            .text
            .lines()
            .filter(|l| l.starts_with(&prefix))
            .map(|l| format!("{l}\n"))
            .collect();
        let heading = format!("\n## {p}\n");
        let start = self.text.find(&heading)?;
        let rest = &self.text[start + heading.len()..];
        let body = &rest[..rest.find("\n## ").map_or(rest.len(), |e| e + 1)];
        let body = body.trim_start_matches('\n');
        let named = body.starts_with("Made by `");
        let section = match (named, self.command) {
            (false, Some(c)) => format!("{heading}\nMade by `{c}`.\n\n{body}"),
            _ => format!("{heading}\n{body}"),
        };
        let section = format!("{}\n", section.trim_end_matches('\n'));
        Some((rows, section))
    }
}

/// `path` as a link from the folder of `from` where it lies below it, else as given.
fn relative_to(path: &Path, from: &Path) -> String {
    let base = from.parent().unwrap_or(Path::new(""));
    path.strip_prefix(base)
        .unwrap_or(path)
        .to_string_lossy()
        .into_owned()
}
