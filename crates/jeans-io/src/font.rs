//! Anti-aliased text in the pictures: DejaVu Sans (a subset: Latin-1, Greek, arrows, maths
//! symbols; `fonts/LICENSE-DejaVu.txt`) compiled in and rasterised by `ab_glyph`, so no
//! system font or C library is needed. The same font is registered with `plotters` for the
//! line plots ([`register_with_plotters`]) and drawn on our own [`Canvas`] for the maps.

use crate::raster::{Canvas, Rgb};
use ab_glyph::{point, Font, FontRef, PxScale, ScaleFont};
use std::sync::OnceLock;

/// DejaVu Sans 2.37, subset with fonttools' pyftsubset (fonts/README.md).
pub static SANS: &[u8] = include_bytes!("../fonts/DejaVuSans-subset.ttf");

fn font() -> &'static FontRef<'static> {
    static FONT: OnceLock<FontRef<'static>> = OnceLock::new();
    FONT.get_or_init(|| FontRef::try_from_slice(SANS).expect("the embedded font parses"))
}

/// Makes `("sans-serif", size)` in plotters mean the embedded font (once per process).
pub fn register_with_plotters() {
    static DONE: OnceLock<()> = OnceLock::new();
    DONE.get_or_init(|| {
        // The bytes are ours and parse (tested), so this cannot fail.
        let _ =
            plotters::style::register_font("sans-serif", plotters::style::FontStyle::Normal, SANS);
    });
}

/// Width in pixels of `s` at `size` pixels per em (advances and kerning).
pub fn width(s: &str, size: f32) -> f32 {
    let f = font().as_scaled(PxScale::from(size));
    let mut x = 0.0;
    let mut prev = None;
    for ch in s.chars() {
        let id = f.glyph_id(ch);
        if let Some(p) = prev {
            x += f.kern(p, id);
        }
        x += f.h_advance(id);
        prev = Some(id);
    }
    x
}

/// Height of a line of text (ascent to descent) at `size`.
pub fn line_height(size: f32) -> f32 {
    font().as_scaled(PxScale::from(size)).height()
}

/// Coverage mask of `s` at `size`: (width, height, coverage row-major in [0, 1]).
fn mask(s: &str, size: f32) -> (usize, usize, Vec<f32>) {
    let f = font().as_scaled(PxScale::from(size));
    let (w, h) = (
        width(s, size).ceil() as usize + 2,
        f.height().ceil() as usize + 1,
    );
    let mut m = vec![0.0f32; w * h];
    let mut x = 0.0;
    let mut prev = None;
    for ch in s.chars() {
        let id = f.glyph_id(ch);
        if let Some(p) = prev {
            x += f.kern(p, id);
        }
        let glyph = id.with_scale_and_position(size, point(x, f.ascent()));
        if let Some(o) = font().outline_glyph(glyph) {
            let b = o.px_bounds();
            o.draw(|gx, gy, c| {
                let (px, py) = (b.min.x as i64 + gx as i64, b.min.y as i64 + gy as i64);
                if px >= 0 && py >= 0 && (px as usize) < w && (py as usize) < h {
                    let k = py as usize * w + px as usize;
                    m[k] = (m[k] + c).min(1.0);
                }
            });
        }
        x += f.h_advance(id);
        prev = Some(id);
    }
    (w, h, m)
}

/// Text with the top-left corner of its line box at (x, y), blended onto `c`.
pub fn text(c: &mut Canvas, x: i64, y: i64, s: &str, size: f32, colour: Rgb) {
    let (w, h, m) = mask(s, size);
    for j in 0..h {
        for i in 0..w {
            c.blend(x + i as i64, y + j as i64, colour, m[j * w + i]);
        }
    }
}

/// Text reading upwards (turned 90 degrees counter-clockwise), the top-left corner of its
/// turned box at (x, y): for y-axis labels.
pub fn text_up(c: &mut Canvas, x: i64, y: i64, s: &str, size: f32, colour: Rgb) {
    let (w, h, m) = mask(s, size);
    for j in 0..h {
        for i in 0..w {
            // Mask pixel (i, j) goes to column j, row w - 1 - i of the turned box.
            c.blend(x + j as i64, y + (w - 1 - i) as i64, colour, m[j * w + i]);
        }
    }
}

/// A title laid out to fit `max_width`: one line at the largest size from `size` down to
/// 70% of it that fits, else broken at spaces at that smallest size (a word too long even
/// then is cut into pieces that fit). Returns the size and the lines.
pub fn fit(s: &str, size: f32, max_width: f32) -> (f32, Vec<String>) {
    let min = (0.7 * size).max(6.0);
    let mut z = size;
    while z >= min {
        if width(s, z) <= max_width {
            return (z, vec![s.to_owned()]);
        }
        z -= 0.5;
    }
    let z = min;
    let mut lines: Vec<String> = Vec::new();
    for word in s.split(' ') {
        // Pieces of the word that fit alone.
        let mut pieces = Vec::new();
        let mut cur = String::new();
        for ch in word.chars() {
            cur.push(ch);
            if width(&cur, z) > max_width && cur.chars().count() > 1 {
                cur.pop();
                pieces.push(std::mem::take(&mut cur));
                cur.push(ch);
            }
        }
        pieces.push(cur);
        for (k, p) in pieces.into_iter().enumerate() {
            match lines.last_mut() {
                Some(l) if k == 0 && width(&format!("{l} {p}"), z) <= max_width => {
                    l.push(' ');
                    l.push_str(&p);
                }
                _ => lines.push(p),
            }
        }
    }
    (z, lines)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::raster::{BLACK, WHITE};

    /// A title longer than the image is shrunk, then broken into lines that all fit, and
    /// no word is lost; a short one stays one line at full size.
    #[test]
    fn long_titles_fit() {
        assert_eq!(fit("short", 14.0, 400.0), (14.0, vec!["short".to_owned()]));
        let title = "rotating_collapse_sinks: column density Σ, t = 0.0412 Myr, along z, \
                     4 sinks, window 0.05 pc around the density-weighted centre";
        assert!(width(title, 14.0) > 480.0);
        let (z, lines) = fit(title, 14.0, 300.0);
        assert!(z < 14.0 && lines.len() > 1, "{z} {lines:?}");
        assert!(lines.iter().all(|l| width(l, z) <= 300.0), "{lines:?}");
        assert_eq!(lines.join(" "), title);
        // One word wider than the space: cut, each piece fits.
        let (z, lines) = fit(&"W".repeat(60), 14.0, 100.0);
        assert!(lines.len() > 2 && lines.iter().all(|l| width(l, z) <= 100.0));
    }

    /// The glyphs are anti-aliased (grey levels between ink and paper) and the upward text
    /// covers a tall, narrow box.
    #[test]
    fn text_is_anti_aliased() {
        let mut c = Canvas::new(200, 40, WHITE);
        text(&mut c, 2, 2, "Sigma Σ ρ", 16.0, BLACK);
        let grey = c.pixels.iter().filter(|p| p[0] > 20 && p[0] < 235).count();
        let ink = c.pixels.iter().filter(|p| p[0] <= 20).count();
        assert!(grey > 30 && ink > 30, "grey {grey}, ink {ink}");
        let mut u = Canvas::new(40, 200, WHITE);
        text_up(&mut u, 2, 2, "Sigma", 16.0, BLACK);
        let rows: Vec<usize> = (0..200)
            .filter(|&j| (0..40).any(|i| u.get(i, j) != WHITE))
            .collect();
        assert!(rows.last().unwrap() - rows[0] > 30);
    }
}
