//! Line plots drawn by `plotters` (bitmap backend into our own buffer, text by `ab_glyph`
//! from the embedded font): panels of lines and bars, a legend beside each, a title that
//! always fits. The whole figure is drawn at [`SS`] times the size and averaged down, so
//! that lines of any width and the text come out anti-aliased (plotters itself smooths only
//! one-pixel lines).

use crate::font;
use crate::raster::{self, Canvas, Rgb, BLACK, WHITE};
use plotters::coord::Shift;
use plotters::prelude::*;

/// Supersampling factor.
pub const SS: u32 = 3;

/// One curve: points joined in order (non-finite ones, and non-positive ones on a log axis,
/// are left out).
#[derive(Clone, Debug)]
pub struct Line {
    pub name: String,
    pub colour: Rgb,
    pub points: Vec<(f64, f64)>,
    /// Line width in output pixels.
    pub width: f64,
    /// Mark each point with a dot.
    pub dots: bool,
}

/// Bars from `edges[i]` to `edges[i + 1]` of height `heights[i]` (a histogram).
#[derive(Clone, Debug)]
pub struct Bars {
    pub name: String,
    pub colour: Rgb,
    pub edges: Vec<f64>,
    pub heights: Vec<f64>,
}

#[derive(Clone, Debug, Default)]
pub struct Panel {
    pub title: String,
    pub xlabel: String,
    pub ylabel: String,
    pub lines: Vec<Line>,
    pub bars: Option<Bars>,
    pub log_x: bool,
    pub log_y: bool,
    /// Legend entries beyond the lines' own (e.g. "... and 12 more sinks").
    pub note: Option<String>,
}

/// Pixels right of each panel kept for its legend.
pub const LEGEND_W: u32 = 190;

/// Draws `panels` on a `cols`-wide grid under `title` into a `w x h` figure.
pub fn figure(
    w: u32,
    h: u32,
    title: &str,
    panels: &[Panel],
    cols: usize,
) -> Result<Canvas, String> {
    font::register_with_plotters();
    let (sw, sh) = (w * SS, h * SS);
    let mut buf = vec![255u8; (sw * sh * 3) as usize];
    let (tsize, tlines) = font::fit(title, 17.0, (w - 20) as f32);
    let top = (8.0 + tlines.len() as f32 * font::line_height(tsize)).ceil() as u32 + 6;
    {
        let root = BitMapBackend::with_buffer(&mut buf, (sw, sh)).into_drawing_area();
        let body = root.margin(top * SS, 0, 0, 0);
        let rows = panels.len().div_ceil(cols.max(1));
        let areas = body.split_evenly((rows, cols.max(1)));
        for (p, area) in panels.iter().zip(areas.iter()) {
            let (chart, legend) = area.split_horizontally(area.dim_in_pixel().0 - LEGEND_W * SS);
            draw_panel(&chart, p).map_err(|e| format!("cannot draw the plot: {e}"))?;
            draw_legend(&legend, p).map_err(|e| format!("cannot draw the plot: {e}"))?;
        }
        root.present()
            .map_err(|e| format!("cannot draw the plot: {e}"))?;
    }
    let mut c = downsample(&buf, w as usize, h as usize);
    // The title, by our own text routine (its layout keeps glyph bearings).
    let lh = font::line_height(tsize);
    for (k, l) in tlines.iter().enumerate() {
        let x = ((w as f32 - font::width(l, tsize)) / 2.0).max(4.0);
        font::text(
            &mut c,
            x as i64,
            (6.0 + k as f32 * lh) as i64,
            l,
            tsize,
            BLACK,
        );
    }
    Ok(c)
}

/// Box-filter average of `SS x SS` blocks.
fn downsample(buf: &[u8], w: usize, h: usize) -> Canvas {
    let s = SS as usize;
    let sw = w * s;
    let mut c = Canvas::new(w, h, WHITE);
    for y in 0..h {
        for x in 0..w {
            let mut acc = [0u32; 3];
            for dy in 0..s {
                for dx in 0..s {
                    let k = ((y * s + dy) * sw + x * s + dx) * 3;
                    for ch in 0..3 {
                        acc[ch] += buf[k + ch] as u32;
                    }
                }
            }
            let n = (s * s) as u32;
            c.pixels[y * w + x] = acc.map(|a| ((a + n / 2) / n) as u8);
        }
    }
    c
}

fn rgb(c: Rgb) -> RGBColor {
    RGBColor(c[0], c[1], c[2])
}

/// Data range of the finite values (positive only on a log axis), padded: 5% of the span on a
/// linear axis, 10% of a decade on a log one; a single value gets +-10% (or +-1 at zero).
fn range(values: impl Iterator<Item = f64>, log: bool) -> (f64, f64) {
    let (lo, hi) = values
        .filter(|v| v.is_finite() && (!log || *v > 0.0))
        .fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), v| {
            (a.min(v), b.max(v))
        });
    if !(lo.is_finite() && hi.is_finite()) {
        return if log { (0.1, 10.0) } else { (0.0, 1.0) };
    }
    if log {
        let (a, b) = (lo.log10(), hi.log10());
        // Less than a decade: out to whole decades, so that the axis has labelled ticks.
        if b - a < 1.0 {
            let (a, b) = ((a - 0.05).floor(), (b + 0.05).ceil());
            return (0.9 * 10f64.powf(a), 1.1 * 10f64.powf(b));
        }
        return (10f64.powf(a - 0.1), 10f64.powf(b + 0.1));
    }
    let span = hi - lo;
    if span <= 1e-12 * hi.abs().max(lo.abs()) {
        let d = if hi != 0.0 { 0.1 * hi.abs() } else { 1.0 };
        (lo - d, hi + d)
    } else {
        (lo - 0.05 * span, hi + 0.05 * span)
    }
}

/// A tick label on an axis over [lo, hi]: as many decimals as the tick step needs (so that
/// a narrow range far from zero gets distinct labels), round-off next to zero shown as 0.
fn tick_label(v: f64, lo: f64, hi: f64, log: bool) -> String {
    if log {
        return raster::format_number(v);
    }
    if v.abs() < 1e-9 * (hi - lo).abs() {
        return "0".into();
    }
    raster::format_tick(v, &raster::nice_ticks(lo, hi, 6))
}

fn draw_panel(area: &DrawingArea<BitMapBackend, Shift>, p: &Panel) -> Result<(), String> {
    let s = SS as i32;
    let xs = p
        .lines
        .iter()
        .flat_map(|l| l.points.iter().map(|q| q.0))
        .chain(p.bars.iter().flat_map(|b| b.edges.iter().copied()));
    let ys = p
        .lines
        .iter()
        .flat_map(|l| l.points.iter().map(|q| q.1))
        .chain(p.bars.iter().flat_map(|b| b.heights.iter().copied()));
    let (xlo, xhi) = range(xs, p.log_x);
    let (mut ylo, yhi) = range(ys, p.log_y);
    if p.bars.is_some() && !p.log_y {
        ylo = 0.0;
    }
    let keep = |q: &(f64, f64)| {
        q.0.is_finite() && q.1.is_finite() && (!p.log_x || q.0 > 0.0) && (!p.log_y || q.1 > 0.0)
    };
    let label_font = ("sans-serif", 13.0 * s as f64).into_font();
    let tick_font = ("sans-serif", 11.5 * s as f64).into_font();
    let err = |e: &dyn std::fmt::Display| e.to_string();
    macro_rules! draw {
        ($xr:expr, $yr:expr) => {{
            let mut chart = ChartBuilder::on(area)
                .caption(&p.title, ("sans-serif", 14.0 * s as f64))
                .margin(6 * s)
                .x_label_area_size(40 * s)
                .y_label_area_size(72 * s)
                .build_cartesian_2d($xr, $yr)
                .map_err(|e| err(&e))?;
            chart
                .configure_mesh()
                .light_line_style(RGBColor(235, 235, 235).stroke_width(s as u32))
                .bold_line_style(RGBColor(200, 200, 200).stroke_width(s as u32))
                .axis_style(BLACK_RGB.stroke_width(s as u32))
                .max_light_lines(1)
                .x_labels(7)
                .y_labels(6)
                .x_label_formatter(&|v| tick_label(*v, xlo, xhi, p.log_x))
                .y_label_formatter(&|v| tick_label(*v, ylo, yhi, p.log_y))
                .x_desc(p.xlabel.as_str())
                .y_desc(p.ylabel.as_str())
                .axis_desc_style(label_font.clone())
                .label_style(tick_font.clone())
                .set_all_tick_mark_size(4 * s)
                .draw()
                .map_err(|e| err(&e))?;
            if let Some(b) = &p.bars {
                let style = rgb(b.colour).mix(0.75).filled();
                let base = if p.log_y { ylo } else { 0.0 };
                chart
                    .draw_series(
                        b.edges
                            .windows(2)
                            .zip(&b.heights)
                            .filter(|(_, h)| **h > base)
                            .map(|(e, h)| Rectangle::new([(e[0], base), (e[1], *h)], style)),
                    )
                    .map_err(|e| err(&e))?;
                chart
                    .draw_series(
                        b.edges
                            .windows(2)
                            .zip(&b.heights)
                            .filter(|(_, h)| **h > base)
                            .map(|(e, h)| {
                                Rectangle::new(
                                    [(e[0], base), (e[1], *h)],
                                    BLACK_RGB.stroke_width(s as u32),
                                )
                            }),
                    )
                    .map_err(|e| err(&e))?;
            }
            for l in &p.lines {
                let pts: Vec<(f64, f64)> = l.points.iter().filter(|q| keep(q)).copied().collect();
                let style = rgb(l.colour).stroke_width((l.width * SS as f64).round() as u32);
                chart
                    .draw_series(LineSeries::new(pts.iter().copied(), style))
                    .map_err(|e| err(&e))?;
                if l.dots || pts.len() == 1 {
                    let r = ((l.width + 1.5) * SS as f64) as i32;
                    chart
                        .draw_series(
                            pts.iter()
                                .map(|&q| Circle::new(q, r, rgb(l.colour).filled())),
                        )
                        .map_err(|e| err(&e))?;
                }
            }
            Ok(())
        }};
    }
    match (p.log_x, p.log_y) {
        (false, false) => draw!(xlo..xhi, ylo..yhi),
        (false, true) => draw!(xlo..xhi, (ylo..yhi).log_scale()),
        (true, false) => draw!((xlo..xhi).log_scale(), ylo..yhi),
        (true, true) => draw!((xlo..xhi).log_scale(), (ylo..yhi).log_scale()),
    }
}

const BLACK_RGB: RGBColor = RGBColor(0, 0, 0);

/// The legend: a swatch and the name of each line (and the bars), then the note.
fn draw_legend(area: &DrawingArea<BitMapBackend, Shift>, p: &Panel) -> Result<(), String> {
    let s = SS as i32;
    let font = ("sans-serif", 12.5 * s as f64).into_font();
    let mut y = 30 * s;
    let step = 18 * s;
    let err = |e: &dyn std::fmt::Display| e.to_string();
    if let Some(b) = &p.bars {
        area.draw(&Rectangle::new(
            [(6 * s, y - 5 * s), (28 * s, y + 5 * s)],
            rgb(b.colour).mix(0.75).filled(),
        ))
        .map_err(|e| err(&e))?;
        area.draw(&Text::new(
            b.name.clone(),
            (34 * s, y - 8 * s),
            font.clone(),
        ))
        .map_err(|e| err(&e))?;
        y += step;
    }
    for l in p.lines.iter().filter(|l| !l.name.is_empty()) {
        let style = rgb(l.colour).stroke_width((l.width.max(1.5) * SS as f64).round() as u32);
        area.draw(&PathElement::new(vec![(6 * s, y), (28 * s, y)], style))
            .map_err(|e| err(&e))?;
        area.draw(&Text::new(
            l.name.clone(),
            (34 * s, y - 8 * s),
            font.clone(),
        ))
        .map_err(|e| err(&e))?;
        y += step;
    }
    if let Some(n) = &p.note {
        area.draw(&Text::new(n.clone(), (6 * s, y - 8 * s), font))
            .map_err(|e| err(&e))?;
    }
    Ok(())
}

/// How far `got` is from `want` per channel, at most: for tests of anti-aliased pictures,
/// where a line's colour is exact only in its core.
pub fn colour_distance(got: Rgb, want: Rgb) -> u8 {
    (0..3)
        .map(|k| (got[k] as i32 - want[k] as i32).unsigned_abs() as u8)
        .max()
        .unwrap_or(0)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Every line shows in its colour, a thick line also in grey levels between it and the
    /// paper (anti-aliased edges), and the bars are filled.
    #[test]
    fn panels_draw_lines_and_bars() {
        let line = |name: &str, colour, k: f64| Line {
            name: name.into(),
            colour,
            points: (0..20).map(|i| (i as f64, 1.0 + k * i as f64)).collect(),
            width: 2.0,
            dots: false,
        };
        let panels = [
            Panel {
                title: "lines".into(),
                xlabel: "x".into(),
                ylabel: "y".into(),
                lines: vec![
                    line("a", [31, 119, 180], 1.0),
                    line("b", [214, 39, 40], 0.3),
                ],
                log_y: true,
                ..Default::default()
            },
            Panel {
                title: "bars".into(),
                bars: Some(Bars {
                    name: "n".into(),
                    colour: [44, 160, 44],
                    edges: vec![1.0, 2.0, 4.0, 8.0],
                    heights: vec![3.0, 1.0, 2.0],
                }),
                log_x: true,
                ..Default::default()
            },
        ];
        let c = figure(900, 360, "test", &panels, 2).unwrap();
        assert_eq!((c.width, c.height), (900, 360));
        for want in [[31, 119, 180], [214, 39, 40]] {
            let near = c
                .pixels
                .iter()
                .filter(|p| colour_distance(**p, want) < 30)
                .count();
            assert!(near > 200, "{want:?}: {near}");
        }
        // Mid-tones between red and white: the edges are smoothed.
        let edge = c
            .pixels
            .iter()
            .filter(|p| p[0] > 214 && p[1] > 60 && p[1] < 200 && p[2] > 60 && p[2] < 200)
            .count();
        assert!(edge > 20, "{edge}");
        // Bars: green mixed 3/4 with white.
        let green = c
            .pixels
            .iter()
            .filter(|p| colour_distance(**p, [97, 184, 97]) < 12)
            .count();
        assert!(green > 1000, "{green}");
    }
}
