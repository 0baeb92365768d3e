//! `jeans plot`: the energy and momentum budget of a run from its `log.csv` (written by
//! `jeans run`, one row per step), drawn as line plots.

use crate::chart::{self, Line, Panel};
use crate::raster::{self, Canvas, Rgb, BLACK, GREY, WHITE};
use std::path::Path;

/// Columns the plot needs, by their header names in `log.csv`.
const NEEDED: [&str; 11] = [
    "time",
    "kinetic",
    "thermal",
    "potential",
    "total",
    "px",
    "py",
    "pz",
    "lx",
    "ly",
    "lz",
];

/// The budget columns of a log, one entry per row.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct Budgets {
    pub time: Vec<f64>,
    pub kinetic: Vec<f64>,
    pub thermal: Vec<f64>,
    pub potential: Vec<f64>,
    pub total: Vec<f64>,
    /// Energy removed by a fixed EOS (optional column `radiated`; zeros without it).
    pub radiated: Vec<f64>,
    pub momentum: Vec<[f64; 3]>,
    pub angular_momentum: Vec<[f64; 3]>,
}

/// Parses `log.csv` text; `name` is the file named in errors, which give the line and the
/// column (number and header name) of the first bad field.
pub fn parse_log(text: &str, name: &str) -> Result<Budgets, String> {
    let mut lines = text.lines().enumerate();
    let header = loop {
        match lines.next() {
            Some((_, l)) if l.trim().is_empty() => continue,
            Some((i, l)) => break (i + 1, l),
            None => {
                return Err(format!(
                    "{name}: empty file: expected a header line naming the columns {}",
                    NEEDED.join(",")
                ))
            }
        }
    };
    let cols: Vec<&str> = header.1.split(',').map(str::trim).collect();
    let mut index = [0usize; 11];
    for (k, want) in NEEDED.iter().enumerate() {
        index[k] = cols.iter().position(|c| c == want).ok_or_else(|| {
            format!(
                "{name}:{}: the header has no column {want:?} (found: {})",
                header.0,
                header.1.trim()
            )
        })?;
    }
    let radiated_col = cols.iter().position(|c| *c == "radiated");
    let mut b = Budgets::default();
    for (i, line) in lines {
        if line.trim().is_empty() {
            continue;
        }
        let fields: Vec<&str> = line.split(',').map(str::trim).collect();
        if fields.len() != cols.len() {
            return Err(format!(
                "{name}:{}: {} fields, the header has {}",
                i + 1,
                fields.len(),
                cols.len()
            ));
        }
        let mut v = [0.0; 11];
        for k in 0..11 {
            let c = index[k];
            v[k] = fields[c]
                .parse::<f64>()
                .ok()
                .filter(|x| x.is_finite())
                .ok_or_else(|| {
                    format!(
                        "{name}:{}: column {} ({}): {:?} is not a finite number",
                        i + 1,
                        c + 1,
                        NEEDED[k],
                        fields[c]
                    )
                })?;
        }
        b.time.push(v[0]);
        b.kinetic.push(v[1]);
        b.thermal.push(v[2]);
        b.potential.push(v[3]);
        b.total.push(v[4]);
        let radiated = match radiated_col {
            Some(c) => fields[c]
                .parse::<f64>()
                .ok()
                .filter(|x| x.is_finite())
                .ok_or_else(|| {
                    format!(
                        "{name}:{}: column {} (radiated): {:?} is not a finite number",
                        i + 1,
                        c + 1,
                        fields[c]
                    )
                })?,
            None => 0.0,
        };
        b.radiated.push(radiated);
        b.momentum.push([v[5], v[6], v[7]]);
        b.angular_momentum.push([v[8], v[9], v[10]]);
    }
    if b.time.is_empty() {
        return Err(format!("{name}: no data rows after the header"));
    }
    Ok(b)
}

/// Distinct colours (matplotlib's "tab10" blue, orange, green, red).
pub const COLOURS: [Rgb; 4] = [[31, 119, 180], [255, 127, 14], [44, 160, 44], [214, 39, 40]];

/// Size of the budget figure (four panels stacked).
pub fn figure_size() -> (usize, usize) {
    (FIG_W as usize, FIG_H as usize)
}

const FIG_W: u32 = 1000;
// Layout of the x-y figures (validate, bench tree-study), in pixels.
const LEFT: usize = 100;
const TOP: usize = 34;
const FIG_H: u32 = 1000;

/// `(E - E0) / |E0|`, or over the largest `|kinetic| + |thermal| + |potential|` when E0 = 0.
pub fn relative_drift(b: &Budgets) -> Vec<f64> {
    let e0 = b.total[0];
    let scale = if e0 != 0.0 {
        e0.abs()
    } else {
        (0..b.total.len())
            .map(|i| b.kinetic[i].abs() + b.thermal[i].abs() + b.potential[i].abs())
            .fold(0.0, f64::max)
    };
    let scale = if scale > 0.0 { scale } else { 1.0 };
    b.total.iter().map(|e| (e - e0) / scale).collect()
}

fn norm(v: &[f64; 3]) -> f64 {
    (v[0] * v[0] + v[1] * v[1] + v[2] * v[2]).sqrt()
}

/// The whole figure (plotters, [`crate::chart`]): energies, relative drift of the total,
/// |p| and |L| against time. `time_unit` labels the time axis ("code units", or the run's
/// physical time unit); `units` the energy and momentum axes (angular momentum is shown as
/// its relative change, which has none).
pub fn figure(
    b: &Budgets,
    title: &str,
    time_unit: &str,
    units: [&str; 2],
) -> Result<Canvas, String> {
    let line = |name: &str, colour: Rgb, y: &[f64]| Line {
        name: name.to_owned(),
        colour,
        points: b.time.iter().copied().zip(y.iter().copied()).collect(),
        width: 2.0,
        dots: false,
    };
    let drift_label = if b.total[0] != 0.0 {
        "(E - E0) / |E0|"
    } else {
        "(E - E0) / max(|K|+|U|+|W|)"
    };
    let mut energies = vec![
        line("kinetic", COLOURS[0], &b.kinetic),
        line("thermal", COLOURS[1], &b.thermal),
        line("potential", COLOURS[2], &b.potential),
        line("total", COLOURS[3], &b.total),
    ];
    if b.radiated.iter().any(|&r| r != 0.0) {
        // Isothermal or barotropic gas: the total includes what the EOS removed.
        energies.push(line("radiated (fixed EOS)", MORE_COLOURS[0], &b.radiated));
    }
    let xlabel = format!("time [{time_unit}]");
    let l_norm: Vec<f64> = b.angular_momentum.iter().map(norm).collect();
    let l0 = l_norm.first().copied().unwrap_or(0.0);
    let panel = |ylabel: &str, lines: Vec<Line>| Panel {
        xlabel: xlabel.clone(),
        ylabel: ylabel.to_owned(),
        lines,
        ..Default::default()
    };
    let panels = [
        panel(&format!("energy [{}]", units[0]), energies),
        panel(
            drift_label,
            vec![line("total energy drift", COLOURS[3], &relative_drift(b))],
        ),
        panel(
            &format!("|p| [{}]", units[1]),
            vec![line(
                "momentum |p|",
                COLOURS[0],
                &b.momentum.iter().map(norm).collect::<Vec<_>>(),
            )],
        ),
        // Relative: |L| changes by parts in 1e5, which axis ticks of |L| itself cannot show.
        panel(
            "(|L| - |L0|) / |L0|",
            vec![line(
                "angular momentum",
                COLOURS[2],
                &l_norm
                    .iter()
                    .map(|l| (l - l0) / l0.max(f64::MIN_POSITIVE))
                    .collect::<Vec<_>>(),
            )],
        ),
    ];
    chart::figure(FIG_W, FIG_H, title, &panels, 1)
}

/// Data range padded by 5%; a constant series gets +-10% of its value (or +-1 at zero).
fn padded_range(values: impl Iterator<Item = f64>) -> (f64, f64) {
    let (lo, hi) = values.fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), v| {
        (a.min(v), b.max(v))
    });
    if !(lo.is_finite() && hi.is_finite()) {
        return (0.0, 1.0);
    }
    let span = hi - lo;
    if span <= 1e-12 * hi.abs().max(lo.abs()) || span == 0.0 {
        let d = if hi != 0.0 { 0.1 * hi.abs() } else { 1.0 };
        (lo - d, hi + d)
    } else {
        (lo - 0.05 * span, hi + 0.05 * span)
    }
}

/// Where a panel stands on the canvas (top left corner, width and height in pixels), the
/// ranges it shows and about how many ticks each axis gets.
struct Axes {
    x0: i64,
    y0: i64,
    w: i64,
    h: i64,
    x_range: (f64, f64),
    y_range: (f64, f64),
    ticks: (usize, usize),
}

impl Axes {
    /// Pixel column of data value `v`.
    fn px(&self, v: f64) -> f64 {
        self.x0 as f64 + (v - self.x_range.0) / (self.x_range.1 - self.x_range.0) * self.w as f64
    }

    /// Pixel row of data value `v` (upwards).
    fn py(&self, v: f64) -> f64 {
        (self.y0 + self.h) as f64
            - (v - self.y_range.0) / (self.y_range.1 - self.y_range.0) * self.h as f64
    }
}

/// A panel's grid, ticks with numbers, frame and axis labels; the y label stands upwards at
/// `ylabel_x`.
fn axes(c: &mut Canvas, a: &Axes, xlabel: &str, ylabel: &str, ylabel_x: i64) {
    let (x0, y0, pw, ph) = (a.x0, a.y0, a.w, a.h);
    let ((xlo, xhi), (ylo, yhi)) = (a.x_range, a.y_range);
    let xticks = raster::nice_ticks(xlo, xhi, a.ticks.0);
    for &xv in &xticks {
        let x = a.px(xv) as i64;
        c.fill_rect(x, y0, 1, ph, GREY);
        c.fill_rect(x, y0 + ph, 1, 5, BLACK);
        let s = raster::format_tick(xv, &xticks);
        c.text(
            x - (raster::text_width(&s, 1) / 2) as i64,
            y0 + ph + 8,
            &s,
            1,
            BLACK,
        );
    }
    let yticks = raster::nice_ticks(ylo, yhi, a.ticks.1);
    for &yv in &yticks {
        let y = a.py(yv) as i64;
        c.fill_rect(x0, y, pw, 1, GREY);
        c.fill_rect(x0 - 5, y, 5, 1, BLACK);
        let s = raster::format_tick(yv, &yticks);
        c.text(
            x0 - 8 - raster::text_width(&s, 1) as i64,
            y - 4,
            &s,
            1,
            BLACK,
        );
    }
    c.rect(x0, y0, pw + 1, ph + 1, BLACK);
    c.text(
        x0 + pw / 2 - (raster::text_width(xlabel, 1) / 2) as i64,
        y0 + ph + 22,
        xlabel,
        1,
        BLACK,
    );
    c.text_up(
        ylabel_x,
        y0 + ph / 2 - (raster::text_width(ylabel, 1) / 2) as i64,
        ylabel,
        1,
        BLACK,
    );
}

/// The tab10 colours after [`COLOURS`]: purple, brown, pink, grey.
pub const MORE_COLOURS: [Rgb; 4] = [
    [148, 103, 189],
    [140, 86, 75],
    [227, 119, 194],
    [127, 127, 127],
];

/// One curve of an x-y panel: points joined in the order given, each marked by a square.
pub struct Curve<'a> {
    pub name: &'a str,
    pub colour: Rgb,
    pub points: Vec<(f64, f64)>,
}

/// One x-y panel: labels and curves (each with its own x values).
pub struct XyPanel<'a> {
    pub xlabel: &'a str,
    pub ylabel: &'a str,
    pub curves: Vec<Curve<'a>>,
}

const XY_W: usize = 420;
const XY_H: usize = 300;

/// Panels side by side, each with its own axes, one shared legend at the right (the curve
/// names of the first panel). Non-finite points are left out.
pub fn xy_figure(title: &str, panels: &[XyPanel]) -> Canvas {
    let legend_w = panels
        .first()
        .map(|p| {
            p.curves
                .iter()
                .map(|c| raster::text_width(c.name, 1))
                .max()
                .unwrap_or(0)
        })
        .unwrap_or(0)
        + 48;
    let w = LEFT + panels.len() * (XY_W + LEFT) + legend_w;
    let h = TOP + XY_H + 50;
    let mut c = Canvas::new(w, h, WHITE);
    // Shrunk (then wrapped) to fit the figure's width: never cut off.
    let (size, lines) = crate::font::fit(title, 14.0, (w - 2 * 8) as f32);
    let lh = crate::font::line_height(size);
    let first = if lines.len() > 1 { 2.0 } else { 8.0 };
    for (k, l) in lines.iter().enumerate() {
        crate::font::text(&mut c, 8, (first + k as f32 * lh) as i64, l, size, BLACK);
    }
    for (k, p) in panels.iter().enumerate() {
        let x0 = (LEFT + k * (XY_W + LEFT)) as i64;
        xy_panel(&mut c, x0, TOP as i64, p);
    }
    if let Some(p) = panels.first() {
        let (lx, ly) = (
            (LEFT + panels.len() * (XY_W + LEFT)) as i64 - LEFT as i64 + 12,
            TOP as i64,
        );
        c.rect(
            lx,
            ly,
            legend_w as i64 - 12,
            14 * p.curves.len() as i64 + 6,
            BLACK,
        );
        for (k, cv) in p.curves.iter().enumerate() {
            let y = ly + 6 + 14 * k as i64;
            c.fill_rect(lx + 6, y + 3, 20, 3, cv.colour);
            c.text(lx + 30, y, cv.name, 1, BLACK);
        }
    }
    c
}

fn xy_panel(c: &mut Canvas, x0: i64, y0: i64, p: &XyPanel) {
    let (pw, ph) = (XY_W as i64, XY_H as i64);
    let finite = |q: &&(f64, f64)| q.0.is_finite() && q.1.is_finite();
    let all = || {
        p.curves
            .iter()
            .flat_map(|cv| cv.points.iter().filter(finite))
    };
    let (xlo, xhi) = padded_range(all().map(|q| q.0));
    let (ylo, yhi) = padded_range(all().map(|q| q.1));
    let frame = Axes {
        x0,
        y0,
        w: pw,
        h: ph,
        x_range: (xlo, xhi),
        y_range: (ylo, yhi),
        ticks: (6, 6),
    };
    axes(c, &frame, p.xlabel, p.ylabel, x0 - 80);
    let (px, py) = (|v: f64| frame.px(v), |v: f64| frame.py(v));
    for cv in &p.curves {
        let pts: Vec<(f64, f64)> = cv.points.iter().filter(finite).copied().collect();
        for w in pts.windows(2) {
            c.line(
                px(w[0].0),
                py(w[0].1),
                px(w[1].0),
                py(w[1].1),
                2.0,
                cv.colour,
            );
        }
        for q in &pts {
            c.fill_rect(px(q.0) as i64 - 2, py(q.1) as i64 - 2, 5, 5, cv.colour);
        }
    }
}

/// Reads `log`, draws the budget figure and writes it to `output`.
pub fn plot_file(log: &Path, output: &Path) -> Result<(), String> {
    let bytes = std::fs::read(log).map_err(|e| format!("cannot read {}: {e}", log.display()))?;
    let text =
        String::from_utf8(bytes).map_err(|e| format!("{}: not UTF-8 text: {e}", log.display()))?;
    if crate::sinkplot::is_sinks_csv(log, &text) {
        return crate::sinkplot::plot_sinks(log, &text, output);
    }
    let mut b = parse_log(&text, &log.display().to_string())?;
    // A run in physical units: times in its time unit, from the parameters it wrote beside.
    let units = log
        .parent()
        .map(|d| d.join("used_parameters.toml"))
        .and_then(|p| crate::params::RunParams::from_file(&p).ok())
        .and_then(|p| p.physical_units());
    let (time_unit, units) = match units {
        Some(u) => {
            let (name, cgs) = u.time_display();
            b.time.iter_mut().for_each(|t| *t *= u.time_cgs / cgs);
            // Budgets in cgs.
            use jeans::units::Dim;
            let e = u.cgs_per_code(Dim::ENERGY);
            for v in [
                &mut b.kinetic,
                &mut b.thermal,
                &mut b.potential,
                &mut b.total,
                &mut b.radiated,
            ] {
                v.iter_mut().for_each(|x| *x *= e);
            }
            let p = u.cgs_per_code(Dim::new(1, 1, -1));
            b.momentum.iter_mut().for_each(|x| *x = x.map(|c| c * p));
            (name, ["erg", "g cm/s"])
        }
        None => ("code units".to_owned(), ["code units"; 2]),
    };
    let title = format!(
        "energy budget of {} ({} rows, t = {} .. {})",
        log.display(),
        b.time.len(),
        raster::format_number(b.time[0]),
        raster::format_number(*b.time.last().unwrap_or(&0.0))
    );
    figure(&b, &title, &time_unit, units)?.write_png(output)
}

#[cfg(test)]
mod tests {
    use super::*;

    const GOOD: &str = "step,time,dt,kinetic,thermal,potential,total,px,py,pz,lx,ly,lz,wall\n\
        0,0,0,1,2,-4,-1,0,0,0,0,0,1,0.1\n\
        1,0.5,0.5,1.5,2,-4.5,-1.001,3e-17,0,0,0,0,1,0.1\n";

    #[test]
    fn parses_columns_by_name() {
        let b = parse_log(GOOD, "log.csv").unwrap();
        assert_eq!(b.time, vec![0.0, 0.5]);
        assert_eq!(b.potential, vec![-4.0, -4.5]);
        assert_eq!(b.momentum[1], [3e-17, 0.0, 0.0]);
        let d = relative_drift(&b);
        assert!((d[1] + 1e-3).abs() < 1e-12);
    }

    #[test]
    fn bad_csv_names_line_and_column() {
        let bad = GOOD.replace("1.5,2,-4.5", "1.5,abc,-4.5");
        let e = parse_log(&bad, "log.csv").unwrap_err();
        assert!(
            e.contains("log.csv:3: column 5 (thermal)") && e.contains("abc"),
            "{e}"
        );
        let short = GOOD.replace(",0.1\n1,", "\n1,");
        let e = parse_log(&short, "log.csv").unwrap_err();
        assert!(e.contains("log.csv:2: 13 fields, the header has 14"), "{e}");
        let e = parse_log("step,time\n0,1\n", "x.csv").unwrap_err();
        assert!(
            e.contains("x.csv:1: the header has no column \"kinetic\""),
            "{e}"
        );
        assert!(parse_log("", "x.csv").unwrap_err().contains("empty file"));
        let header_only = GOOD.lines().next().unwrap();
        assert!(parse_log(header_only, "x.csv")
            .unwrap_err()
            .contains("no data rows"));
    }

    /// Every curve of an x-y figure is drawn, in its colour, in each panel.
    #[test]
    fn xy_figure_draws_every_curve() {
        let curve = |name, colour, k: f64| Curve {
            name,
            colour,
            points: (0..5).map(|i| (i as f64, k * i as f64)).collect(),
        };
        let panel = |xlabel| XyPanel {
            xlabel,
            ylabel: "y",
            curves: vec![
                curve("a", COLOURS[0], 1.0),
                curve("b", MORE_COLOURS[0], -1.0),
            ],
        };
        let c = xy_figure("t", &[panel("x1"), panel("x2")]);
        for colour in [COLOURS[0], MORE_COLOURS[0]] {
            let n = c.pixels.iter().filter(|p| **p == colour).count();
            // Two panels of four segments each, well beyond the legend swatch (20 x 3).
            assert!(n > 60 + 2 * 200, "colour {colour:?}: {n} pixels");
        }
    }

    /// Each series is drawn in its own colour inside its panel.
    #[test]
    fn figure_draws_every_series() {
        let b = parse_log(GOOD, "log.csv").unwrap();
        let c = figure(&b, "test", "code units", ["code units"; 2]).unwrap();
        assert_eq!((c.width, c.height), figure_size());
        for colour in COLOURS {
            // More pixels than the legend swatch alone (22 x 2): the line is there too
            // (anti-aliased: near the colour rather than exactly it).
            let n = c
                .pixels
                .iter()
                .filter(|p| chart::colour_distance(**p, colour) < 40)
                .count();
            assert!(n > 44 + 300, "colour {colour:?}: {n} pixels");
        }
    }
}
