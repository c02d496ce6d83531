//! An RGB raster with the drawing primitives the plots and panels need: rectangles, thick lines,
//! discs, markers and text in the built-in font ([`super::font`]). Coordinates are pixels with (0, 0)
//! the top-left pixel; anything outside the canvas is clipped silently.

use super::font;
use super::ReportError;
use image::{Rgb, RgbImage};
use std::path::Path;

/// An sRGB colour.
pub type Color = [u8; 3];

/// Named colours used across reports.
pub mod colors {
    use super::Color;
    pub const WHITE: Color = [255, 255, 255];
    pub const BLACK: Color = [0, 0, 0];
    pub const GREY: Color = [128, 128, 128];
    pub const LIGHT_GREY: Color = [225, 225, 225];
    /// Ten distinguishable series colours (blue, orange, green, red, purple, brown, pink, grey,
    /// olive, cyan), in the order series take them.
    pub const PALETTE: [Color; 10] = [
        [31, 119, 180],
        [255, 127, 14],
        [44, 160, 44],
        [214, 39, 40],
        [148, 103, 189],
        [140, 86, 75],
        [227, 119, 194],
        [127, 127, 127],
        [188, 189, 34],
        [23, 190, 207],
    ];

    /// The `i`-th series colour (cycling).
    pub fn series(i: usize) -> Color {
        PALETTE[i % PALETTE.len()]
    }
}

/// Marker shapes for points.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Marker {
    /// A filled disc.
    Disc,
    /// A filled square.
    Square,
    /// A cross (x).
    Cross,
}

/// An RGB image being drawn on.
#[derive(Clone, Debug)]
pub struct Canvas {
    pub img: RgbImage,
}

impl Canvas {
    /// A `width x height` canvas filled with `bg`.
    pub fn new(width: u32, height: u32, bg: Color) -> Canvas {
        Canvas {
            img: RgbImage::from_pixel(width.max(1), height.max(1), Rgb(bg)),
        }
    }

    /// Width in pixels.
    pub fn width(&self) -> u32 {
        self.img.width()
    }

    /// Height in pixels.
    pub fn height(&self) -> u32 {
        self.img.height()
    }

    /// The colour at (x, y), if inside.
    pub fn get(&self, x: i64, y: i64) -> Option<Color> {
        if x < 0 || y < 0 || x >= self.width() as i64 || y >= self.height() as i64 {
            None
        } else {
            Some(self.img.get_pixel(x as u32, y as u32).0)
        }
    }

    /// Sets pixel (x, y) when inside the canvas.
    pub fn set(&mut self, x: i64, y: i64, c: Color) {
        if x >= 0 && y >= 0 && x < self.width() as i64 && y < self.height() as i64 {
            self.img.put_pixel(x as u32, y as u32, Rgb(c));
        }
    }

    /// Fills the rectangle with corners (x0, y0) and (x1, y1), both inclusive.
    pub fn fill_rect(&mut self, x0: i64, y0: i64, x1: i64, y1: i64, c: Color) {
        let (xa, xb) = (x0.min(x1).max(0), x0.max(x1).min(self.width() as i64 - 1));
        let (ya, yb) = (y0.min(y1).max(0), y0.max(y1).min(self.height() as i64 - 1));
        for y in ya..=yb {
            for x in xa..=xb {
                self.img.put_pixel(x as u32, y as u32, Rgb(c));
            }
        }
    }

    /// Draws the outline of a rectangle (corners inclusive), one pixel wide.
    pub fn stroke_rect(&mut self, x0: i64, y0: i64, x1: i64, y1: i64, c: Color) {
        self.fill_rect(x0, y0, x1, y0, c);
        self.fill_rect(x0, y1, x1, y1, c);
        self.fill_rect(x0, y0, x0, y1, c);
        self.fill_rect(x1, y0, x1, y1, c);
    }

    /// A filled disc of radius `r` (pixels) centred at (cx, cy).
    pub fn fill_disc(&mut self, cx: f64, cy: f64, r: f64, c: Color) {
        if !(cx.is_finite() && cy.is_finite() && r.is_finite()) {
            return;
        }
        let (x0, x1) = ((cx - r).floor() as i64, (cx + r).ceil() as i64);
        let (y0, y1) = ((cy - r).floor() as i64, (cy + r).ceil() as i64);
        let r2 = r * r + 0.25;
        for y in y0.max(0)..=y1.min(self.height() as i64) {
            for x in x0.max(0)..=x1.min(self.width() as i64) {
                let (dx, dy) = (x as f64 - cx, y as f64 - cy);
                if dx * dx + dy * dy <= r2 {
                    self.set(x, y, c);
                }
            }
        }
    }

    /// A line from (x0, y0) to (x1, y1) of the given width: every pixel whose centre lies within
    /// `width / 2` of the segment is painted (so the result does not depend on drawing direction).
    pub fn line(&mut self, x0: f64, y0: f64, x1: f64, y1: f64, width: f64, c: Color) {
        if ![x0, y0, x1, y1, width].iter().all(|v| v.is_finite()) {
            return;
        }
        let h = (width.max(1.0)) / 2.0;
        let (w, hgt) = (self.width() as f64, self.height() as f64);
        let xa = (x0.min(x1) - h).floor().max(0.0);
        let xb = (x0.max(x1) + h).ceil().min(w - 1.0);
        let ya = (y0.min(y1) - h).floor().max(0.0);
        let yb = (y0.max(y1) + h).ceil().min(hgt - 1.0);
        if xa > xb || ya > yb {
            return;
        }
        let (dx, dy) = (x1 - x0, y1 - y0);
        let len2 = dx * dx + dy * dy;
        let h2 = h * h;
        for y in ya as i64..=yb as i64 {
            for x in xa as i64..=xb as i64 {
                let (px, py) = (x as f64 - x0, y as f64 - y0);
                let t = if len2 > 0.0 {
                    ((px * dx + py * dy) / len2).clamp(0.0, 1.0)
                } else {
                    0.0
                };
                let (ex, ey) = (px - t * dx, py - t * dy);
                if ex * ex + ey * ey <= h2 {
                    self.set(x, y, c);
                }
            }
        }
    }

    /// A point marker of radius `r` at (x, y).
    pub fn marker(&mut self, x: f64, y: f64, r: f64, m: Marker, c: Color) {
        match m {
            Marker::Disc => self.fill_disc(x, y, r, c),
            Marker::Square => {
                if x.is_finite() && y.is_finite() {
                    let (xi, yi, ri) = (x.round() as i64, y.round() as i64, r.round() as i64);
                    self.fill_rect(xi - ri, yi - ri, xi + ri, yi + ri, c);
                }
            }
            Marker::Cross => {
                self.line(x - r, y - r, x + r, y + r, 1.5, c);
                self.line(x - r, y + r, x + r, y - r, 1.5, c);
            }
        }
    }

    /// Blends colour `c` into pixel (x, y) with coverage `a` (0..=255):
    /// `dst + (c - dst) a / 255` per channel, rounded to nearest (clipped outside the canvas).
    pub fn blend(&mut self, x: i64, y: i64, c: Color, a: u8) {
        if a == 0 {
            return;
        }
        if let Some(d) = self.get(x, y) {
            let mix = |d: u8, s: u8| -> u8 {
                let (d, s, a) = (d as i32, s as i32, a as i32);
                (d + ((s - d) * a + if s >= d { 127 } else { -127 }) / 255) as u8
            };
            self.set(x, y, [mix(d[0], c[0]), mix(d[1], c[1]), mix(d[2], c[2])]);
        }
    }

    /// Draws `text` with the top of its line at `y` and its pen starting at `x`, in the face of
    /// `scale` (1: 11 px, 2: 18 px; [`font`]).
    pub fn text(&mut self, x: i64, y: i64, text: &str, scale: usize, c: Color) {
        glyph_pixels(text, scale, |pen, gx, gy, a| {
            self.blend(x + pen + gx, y + gy, c, a)
        });
    }

    /// Draws `text` rotated 90 degrees counter-clockwise (reading bottom to top), the pen starting
    /// at (x, y) and the top of its line at column `x` (for y-axis labels).
    pub fn text_vertical(&mut self, x: i64, y: i64, text: &str, scale: usize, c: Color) {
        // glyph column goes up, glyph row goes right
        glyph_pixels(text, scale, |pen, gx, gy, a| {
            self.blend(x + gy, y - (pen + gx), c, a)
        });
    }

    /// Draws `text` horizontally centred on `cx` with its top at `y`.
    pub fn text_centered(&mut self, cx: i64, y: i64, text: &str, scale: usize, c: Color) {
        let w = font::text_width(text, scale) as i64;
        self.text(cx - w / 2, y, text, scale, c);
    }

    /// Copies an RGB image with its top-left corner at (x, y) (clipped).
    pub fn blit(&mut self, x: i64, y: i64, src: &RgbImage) {
        for (sx, sy, p) in src.enumerate_pixels() {
            self.set(x + sx as i64, y + sy as i64, p.0);
        }
    }

    /// PNG bytes of the canvas (deterministic: the same pixels give the same bytes).
    pub fn to_png_bytes(&self) -> Result<Vec<u8>, ReportError> {
        let mut buf = std::io::Cursor::new(Vec::new());
        self.img
            .write_to(&mut buf, image::ImageFormat::Png)
            .map_err(|e| ReportError::Encode(e.to_string()))?;
        Ok(buf.into_inner())
    }

    /// Writes the canvas as a PNG atomically.
    pub fn save_png(&self, path: &Path) -> Result<(), ReportError> {
        let bytes = self.to_png_bytes()?;
        crate::util::atomic::write_atomic(path, &bytes).map_err(|source| ReportError::Io {
            path: path.to_path_buf(),
            source,
        })
    }
}

/// Calls `f(pen, gx, gy, coverage)` for every pixel of every glyph of `text` in the face of
/// `scale`: the pen starts at 0 and advances along the line, (gx, gy) is the pixel's offset from
/// the pen and the line's top (the glyph's placement included).
fn glyph_pixels(text: &str, scale: usize, mut f: impl FnMut(i64, i64, i64, u8)) {
    let mut pen = 0i64;
    for ch in text.chars() {
        let g = font::glyph(ch, scale);
        for gy in 0..g.h as i64 {
            for gx in 0..g.w as i64 {
                f(pen, g.dx as i64 + gx, g.dy as i64 + gy, g.at(gx, gy));
            }
        }
        pen += g.advance as i64;
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn line_paints_its_pixels_and_nothing_far_away() {
        let mut c = Canvas::new(20, 20, colors::WHITE);
        c.line(2.0, 10.0, 17.0, 10.0, 1.0, colors::BLACK);
        for x in 2..=17 {
            assert_eq!(c.get(x, 10), Some(colors::BLACK));
        }
        assert_eq!(c.get(10, 8), Some(colors::WHITE));
        assert_eq!(c.get(0, 10), Some(colors::WHITE));
        // reversed direction paints the same pixels
        let mut d = Canvas::new(20, 20, colors::WHITE);
        d.line(17.0, 10.0, 2.0, 10.0, 1.0, colors::BLACK);
        assert_eq!(c.img, d.img);
    }

    #[test]
    fn text_blends_each_glyph_coverage_at_its_offset() {
        let mut c = Canvas::new(40, 30, colors::WHITE);
        c.text(1, 2, "L", 2, colors::BLACK);
        let g = font::glyph('L', 2);
        let mut inked = 0;
        for y in 0..30i64 {
            for x in 0..40i64 {
                // black over white with coverage a: 255 + (-255 a - 127) / 255, truncated
                let a = g.at(x - 1 - g.dx as i64, y - 2 - g.dy as i64) as i32;
                let want = (255 + (-255 * a - 127) / 255) as u8;
                assert_eq!(c.get(x, y), Some([want; 3]), "({x}, {y}) a = {a}");
                inked += usize::from(a > 0);
            }
        }
        assert!(inked > 20, "{inked}");
        // vertical text: the same pixel values, rotated
        let mut v = Canvas::new(40, 40, colors::WHITE);
        v.text_vertical(2, 35, "L", 2, colors::BLACK);
        let hist = |c: &Canvas| {
            let mut h = [0usize; 255];
            for p in c.img.pixels().filter(|p| p.0[0] < 255) {
                h[p.0[0] as usize] += 1;
            }
            h
        };
        assert_eq!(hist(&c), hist(&v));
    }

    #[test]
    fn drawing_off_canvas_is_clipped() {
        let mut c = Canvas::new(5, 5, colors::WHITE);
        c.line(-100.0, -100.0, 100.0, 100.0, 3.0, colors::BLACK);
        c.fill_disc(f64::NAN, 1.0, 2.0, colors::BLACK);
        c.text(-3, -3, "Hello", 3, colors::BLACK);
        assert_eq!(c.get(2, 2), Some(colors::BLACK));
    }
}
