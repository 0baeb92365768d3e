//! A small RGB raster for the pictures of `jeans render` and `jeans plot`: rectangles, lines,
//! 8x8 bitmap text (the `font8x8` glyphs), the viridis colour map, "nice" axis ticks and PNG
//! encoding. Nothing here knows about SPH.

use std::path::Path;

pub type Rgb = [u8; 3];

pub const WHITE: Rgb = [255, 255, 255];
pub const BLACK: Rgb = [0, 0, 0];
pub const GREY: Rgb = [200, 200, 200];

/// Width and height in pixels of one glyph at scale 1.
pub const GLYPH: usize = 8;

/// An RGB image, row 0 at the top.
#[derive(Clone, Debug, PartialEq)]
pub struct Canvas {
    pub width: usize,
    pub height: usize,
    pub pixels: Vec<Rgb>,
}

impl Canvas {
    pub fn new(width: usize, height: usize, background: Rgb) -> Canvas {
        Canvas {
            width,
            height,
            pixels: vec![background; width * height],
        }
    }

    /// Sets a pixel; coordinates outside the canvas are ignored (clipping).
    #[inline]
    pub fn set(&mut self, x: i64, y: i64, c: Rgb) {
        if x >= 0 && y >= 0 && (x as usize) < self.width && (y as usize) < self.height {
            self.pixels[y as usize * self.width + x as usize] = c;
        }
    }

    /// Mixes `c` into a pixel with weight `alpha` in [0, 1] (anti-aliased text); clipped.
    #[inline]
    pub fn blend(&mut self, x: i64, y: i64, c: Rgb, alpha: f32) {
        if alpha <= 0.0 || x < 0 || y < 0 || x as usize >= self.width || y as usize >= self.height {
            return;
        }
        let a = alpha.min(1.0);
        let p = &mut self.pixels[y as usize * self.width + x as usize];
        for k in 0..3 {
            p[k] = (p[k] as f32 * (1.0 - a) + c[k] as f32 * a).round() as u8;
        }
    }

    pub fn get(&self, x: usize, y: usize) -> Rgb {
        self.pixels[y * self.width + x]
    }

    pub fn fill_rect(&mut self, x: i64, y: i64, w: i64, h: i64, c: Rgb) {
        for yy in y..y + h {
            for xx in x..x + w {
                self.set(xx, yy, c);
            }
        }
    }

    /// One-pixel outline of a rectangle.
    pub fn rect(&mut self, x: i64, y: i64, w: i64, h: i64, c: Rgb) {
        self.fill_rect(x, y, w, 1, c);
        self.fill_rect(x, y + h - 1, w, 1, c);
        self.fill_rect(x, y, 1, h, c);
        self.fill_rect(x + w - 1, y, 1, h, c);
    }

    /// Copies `src` with its top-left corner at (x, y).
    pub fn blit(&mut self, src: &Canvas, x: i64, y: i64) {
        for j in 0..src.height {
            for i in 0..src.width {
                self.set(x + i as i64, y + j as i64, src.get(i, j));
            }
        }
    }

    /// A line of the given width from (x0, y0) to (x1, y1) in pixel coordinates: every pixel
    /// whose centre lies within `width/2` of the segment is painted (no anti-aliasing, so the
    /// output is exact and reproducible).
    pub fn line(&mut self, x0: f64, y0: f64, x1: f64, y1: f64, width: f64, c: Rgb) {
        if !(x0.is_finite() && y0.is_finite() && x1.is_finite() && y1.is_finite()) {
            return;
        }
        let r = 0.5 * width.max(1.0);
        let (dx, dy) = (x1 - x0, y1 - y0);
        let len2 = dx * dx + dy * dy;
        let lo_x = (x0.min(x1) - r).floor().max(-1.0) as i64;
        let hi_x = (x0.max(x1) + r).ceil().min(self.width as f64 + 1.0) as i64;
        let lo_y = (y0.min(y1) - r).floor().max(-1.0) as i64;
        let hi_y = (y0.max(y1) + r).ceil().min(self.height as f64 + 1.0) as i64;
        for y in lo_y..=hi_y {
            for x in lo_x..=hi_x {
                let (px, py) = (x as f64 + 0.5, y as f64 + 0.5);
                let t = if len2 > 0.0 {
                    (((px - x0) * dx + (py - y0) * dy) / len2).clamp(0.0, 1.0)
                } else {
                    0.0
                };
                let (ex, ey) = (px - (x0 + t * dx), py - (y0 + t * dy));
                if ex * ex + ey * ey <= r * r {
                    self.set(x, y, c);
                }
            }
        }
    }

    /// Text with its top-left corner at (x, y), each glyph `GLYPH * scale` pixels square.
    pub fn text(&mut self, x: i64, y: i64, s: &str, scale: usize, c: Rgb) {
        for (k, ch) in s.chars().enumerate() {
            let g = glyph(ch);
            let x0 = x + (k * GLYPH * scale) as i64;
            for (row, bits) in g.iter().enumerate() {
                for col in 0..GLYPH {
                    if bits & (1 << col) != 0 {
                        let (px, py) = (x0 + (col * scale) as i64, y + (row * scale) as i64);
                        self.fill_rect(px, py, scale as i64, scale as i64, c);
                    }
                }
            }
        }
    }

    /// Text turned 90 degrees counter-clockwise (reading upwards), its bounding box's
    /// top-left corner at (x, y): for y-axis labels.
    pub fn text_up(&mut self, x: i64, y: i64, s: &str, scale: usize, c: Rgb) {
        let n = s.chars().count();
        for (k, ch) in s.chars().enumerate() {
            let g = glyph(ch);
            // Glyph k occupies rows counted from the bottom of the box.
            let y_base = y + ((n - k) * GLYPH * scale) as i64;
            for (row, bits) in g.iter().enumerate() {
                for col in 0..GLYPH {
                    if bits & (1 << col) != 0 {
                        let px = x + (row * scale) as i64;
                        let py = y_base - ((col + 1) * scale) as i64;
                        self.fill_rect(px, py, scale as i64, scale as i64, c);
                    }
                }
            }
        }
    }

    /// PNG bytes (8-bit RGB). The encoder is deterministic: the same pixels give the same bytes.
    pub fn png_bytes(&self) -> Result<Vec<u8>, String> {
        let mut out = Vec::new();
        {
            let mut enc = png::Encoder::new(&mut out, self.width as u32, self.height as u32);
            enc.set_color(png::ColorType::Rgb);
            enc.set_depth(png::BitDepth::Eight);
            let mut w = enc.write_header().map_err(|e| e.to_string())?;
            let data: Vec<u8> = self.pixels.iter().flatten().copied().collect();
            w.write_image_data(&data).map_err(|e| e.to_string())?;
            w.finish().map_err(|e| e.to_string())?;
        }
        Ok(out)
    }

    /// Writes the PNG to `path`; the error names the file.
    pub fn write_png(&self, path: &Path) -> Result<(), String> {
        let bytes = self
            .png_bytes()
            .map_err(|e| format!("{}: cannot encode PNG: {e}", path.display()))?;
        std::fs::write(path, bytes).map_err(|e| format!("cannot write {}: {e}", path.display()))
    }
}

/// `s` broken at spaces into lines of at most `max_width` pixels at `scale` (a word
/// longer than that gets a line of its own).
pub fn wrap_text(s: &str, scale: usize, max_width: usize) -> Vec<String> {
    let mut lines: Vec<String> = Vec::new();
    for word in s.split(' ') {
        match lines.last_mut() {
            Some(l)
                if text_width(l, scale) + text_width(word, scale) + GLYPH * scale <= max_width =>
            {
                l.push(' ');
                l.push_str(word);
            }
            _ => lines.push(word.to_owned()),
        }
    }
    lines
}

/// Width in pixels of `s` at `scale`.
pub fn text_width(s: &str, scale: usize) -> usize {
    s.chars().count() * GLYPH * scale
}

/// The 8x8 glyph of `ch` (row-major, bit 0 = leftmost pixel): ASCII and the Greek block
/// U+0390..U+03C9 (for Sigma and rho); anything else is drawn as '?'.
fn glyph(ch: char) -> [u8; 8] {
    let c = ch as usize;
    if c < 128 {
        font8x8::legacy::BASIC_LEGACY[c]
    } else if (0x390..0x390 + font8x8::legacy::GREEK_LEGACY.len()).contains(&c) {
        font8x8::legacy::GREEK_LEGACY[c - 0x390]
    } else {
        font8x8::legacy::BASIC_LEGACY[b'?' as usize]
    }
}

/// Viridis (van der Walt & Smith, matplotlib's default map: perceptually uniform and
/// readable in grey scale) as Matt Zucker's degree-6 least-squares polynomial fit to
/// matplotlib's 256-entry table, per channel `c0 + c1 t + ... + c6 t^6`; it stays within
/// 4/255 of the table (tested at the published anchor colours). `t` is clamped to [0, 1].
pub fn viridis(t: f64) -> Rgb {
    const C: [[f64; 7]; 3] = [
        [
            0.2777273272234177,
            0.1050930431085774,
            -0.3308618287255563,
            -4.634230498983486,
            6.228269936347081,
            4.776384997670288,
            -5.435455855934631,
        ],
        [
            0.005407344544966578,
            1.404613529898575,
            0.214847559468213,
            -5.799100973351585,
            14.17993336680509,
            -13.74514537774601,
            4.645852612178535,
        ],
        [
            0.3340998053353061,
            1.384590162594685,
            0.09509516302823659,
            -19.33244095627987,
            56.69055260068105,
            -65.35303263337234,
            26.3124352495832,
        ],
    ];
    let t = if t.is_nan() { 0.0 } else { t.clamp(0.0, 1.0) };
    C.map(|c| {
        let v = c.iter().rev().fold(0.0, |acc, &k| acc * t + k);
        (v.clamp(0.0, 1.0) * 255.0).round() as u8
    })
}

/// About `n` round tick values inside [lo, hi], 1, 2 or 5 times a power of ten apart: the
/// step whose tick count is nearest to `n`, with at least two ticks where any step gives two.
pub fn nice_ticks(lo: f64, hi: f64, n: usize) -> Vec<f64> {
    if !(lo.is_finite() && hi.is_finite()) || hi <= lo {
        return if lo.is_finite() { vec![lo] } else { vec![] };
    }
    let e0 = ((hi - lo) / n.max(1) as f64).log10().floor() as i32;
    // Tick i of step k 10^e is i k 10^e; dividing by 10^-e keeps 0.6 from becoming
    // 0.6000000000000001.
    let ticks = |k: i64, e: i32| -> Vec<f64> {
        let step = k as f64 * 10f64.powi(e);
        let value = |i: i64| {
            let v = (i * k) as f64;
            if e >= 0 {
                v * 10f64.powi(e)
            } else {
                v / 10f64.powi(-e)
            }
        };
        ((lo / step).ceil() as i64..=(hi / step).floor() as i64)
            .map(value)
            .collect()
    };
    let mut best: Vec<f64> = Vec::new();
    for e in [e0 - 1, e0, e0 + 1] {
        for k in [1, 2, 5] {
            let t = ticks(k, e);
            let score = |t: &Vec<f64>| (t.len() < 2, (t.len() as i64 - n as i64).abs());
            if best.is_empty() || score(&t) < score(&best) {
                best = t;
            }
        }
    }
    best
}

/// A tick label: plain decimals for moderate magnitudes, `1.5e-7` style otherwise; at most
/// four significant digits, trailing zeros dropped.
/// Label of tick `v` on an axis whose ticks are `ticks` (from [`nice_ticks`]): as many
/// decimals as the tick step needs, so that a narrow range far from zero (an angular
/// momentum constant to 1e-6) gets distinct labels; else [`format_number`].
pub fn format_tick(v: f64, ticks: &[f64]) -> String {
    let step = match ticks {
        [a, b, ..] => (b - a).abs(),
        _ => 0.0,
    };
    let a = v.abs();
    if step > 0.0 && (1e-3..1e5).contains(&a.max(step)) {
        let decimals = (-step.log10().floor()).clamp(0.0, 12.0) as usize;
        format!("{v:.decimals$}")
    } else {
        format_number(v)
    }
}

pub fn format_number(v: f64) -> String {
    if v == 0.0 {
        return "0".into();
    }
    let a = v.abs();
    if (1e-3..1e5).contains(&a) {
        let decimals = (3 - a.log10().floor() as i64).clamp(0, 6) as usize;
        let s = format!("{v:.decimals$}");
        if s.contains('.') {
            s.trim_end_matches('0').trim_end_matches('.').to_string()
        } else {
            s
        }
    } else {
        let s = format!("{v:.3e}");
        let (m, e) = s.split_once('e').unwrap_or((&s, "0"));
        let m = if m.contains('.') {
            m.trim_end_matches('0').trim_end_matches('.')
        } else {
            m
        };
        format!("{m}e{e}")
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A title that fits stays one line; a longer one breaks at spaces into lines that fit,
    /// losing no word.
    #[test]
    fn wrap_text_breaks_at_spaces_within_the_width() {
        assert_eq!(wrap_text("short title", 1, 480), vec!["short title"]);
        let title = "BB79 collapse, N = 500005, t = 1.251 t_ff: column density \u{3a3}, t = 1.2505";
        let lines = wrap_text(title, 1, 464);
        assert_eq!(lines.len(), 2, "{lines:?}");
        assert!(lines.iter().all(|l| text_width(l, 1) <= 464), "{lines:?}");
        assert_eq!(lines.join(" "), title);
    }

    /// The fit against matplotlib's viridis at the five anchors everyone quotes (#440154,
    /// #3b528b, #21918c, #5ec962, #fde725 at t = 0, 1/4, 1/2, 3/4, 1): within 4/255 per
    /// channel, the fit's largest deviation there (red at 3/4); a wrong coefficient or a
    /// reversed map is off by tens.
    #[test]
    fn viridis_matches_matplotlib_anchors() {
        let anchors: [(f64, [u8; 3]); 5] = [
            (0.0, [0x44, 0x01, 0x54]),
            (0.25, [0x3b, 0x52, 0x8b]),
            (0.5, [0x21, 0x91, 0x8c]),
            (0.75, [0x5e, 0xc9, 0x62]),
            (1.0, [0xfd, 0xe7, 0x25]),
        ];
        for (t, want) in anchors {
            let got = viridis(t);
            for k in 0..3 {
                assert!(
                    (got[k] as i32 - want[k] as i32).abs() <= 4,
                    "viridis({t}) = {got:?}, matplotlib {want:?}"
                );
            }
        }
        // Perceptual ordering: luminance rises monotonically along the map.
        let lum = |c: Rgb| 0.2126 * c[0] as f64 + 0.7152 * c[1] as f64 + 0.0722 * c[2] as f64;
        for i in 0..100 {
            assert!(lum(viridis((i + 1) as f64 / 100.0)) >= lum(viridis(i as f64 / 100.0)));
        }
    }

    #[test]
    fn ticks_are_round_and_inside() {
        assert_eq!(nice_ticks(0.0, 1.0, 5), vec![0.0, 0.2, 0.4, 0.6, 0.8, 1.0]);
        assert_eq!(nice_ticks(-0.3, 0.31, 3), vec![-0.2, 0.0, 0.2]);
        let t = nice_ticks(1.3e-7, 9.1e-7, 4);
        assert_eq!(t.len(), 4);
        assert!(t.iter().all(|v| (1.3e-7..=9.1e-7).contains(v)));
        assert_eq!(format_number(0.2), "0.2");
        assert_eq!(format_number(-12.5), "-12.5");
        assert_eq!(format_number(2e-7), "2e-7");
        assert_eq!(format_number(1.25e6), "1.25e6");
        assert_eq!(format_number(100.0), "100");
        // A range of 4e-6 about 0.2771: every tick gets its own label.
        let t = nice_ticks(0.277_100_1, 0.277_104_1, 5);
        let labels: Vec<String> = t.iter().map(|&v| format_tick(v, &t)).collect();
        assert!(t.len() >= 3);
        for w in labels.windows(2) {
            assert_ne!(w[0], w[1], "{labels:?}");
        }
        let t = nice_ticks(0.0, 1.0, 5);
        assert_eq!(format_tick(t[1], &t), "0.2");
    }

    #[test]
    fn text_and_lines_paint_pixels() {
        let mut c = Canvas::new(40, 20, WHITE);
        c.text(0, 0, "A", 1, BLACK);
        // Every set bit of the glyph is painted, nothing else.
        let painted = c.pixels.iter().filter(|p| **p == BLACK).count();
        let bits: u32 = glyph('A').iter().map(|b| b.count_ones()).sum();
        assert!(bits > 10);
        assert_eq!(painted, bits as usize);
        let mut d = Canvas::new(20, 20, WHITE);
        d.line(0.0, 10.0, 20.0, 10.0, 1.0, BLACK);
        assert!((0..20).all(|x| d.get(x, 10) == BLACK || d.get(x, 9) == BLACK));
        let png = d.png_bytes().unwrap();
        assert_eq!(&png[1..4], b"PNG");
    }
}
