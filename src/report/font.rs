//! The text face of the crate's figures: DejaVu Sans, rasterised once to anti-aliased coverage
//! tables for printable ASCII (32..=126) at two sizes (`src/report/font_data.rs`, made by
//! `src/report/fonts/make_raster.py`; licence in `src/report/fonts/LICENSE-DejaVu.txt`).
//!
//! Text scale 1 (tick labels, captions, legends) is DejaVu Sans at 11 px, scale 2 (titles) at
//! 18 px. A glyph is drawn at the pen position `x` advanced by the glyph advances of the characters
//! before it (no kerning); its coverage `a` in 0..=255 blends the text colour into the canvas,
//! `dst + (src - dst) a / 255` rounded per channel, so text is deterministic to the bit.
//! Characters outside the table are drawn as `?`.

use super::font_data::{SIZE_11, SIZE_18};

/// One rasterised glyph.
#[derive(Clone, Copy, Debug)]
pub struct Glyph {
    /// Pen advance in pixels.
    pub advance: i16,
    /// Column of the bitmap's left edge relative to the pen position.
    pub dx: i16,
    /// Row of the bitmap's top edge relative to the top of the line (the ascent line).
    pub dy: i16,
    /// Bitmap width.
    pub w: i16,
    /// Bitmap height.
    pub h: i16,
    /// Coverage, row-major, `w * h` values.
    pub coverage: &'static [u8],
}

impl Glyph {
    /// Coverage of bitmap pixel (column `x`, row `y`); 0 outside the bitmap.
    pub fn at(&self, x: i64, y: i64) -> u8 {
        if x < 0 || y < 0 || x >= self.w as i64 || y >= self.h as i64 {
            return 0;
        }
        self.coverage[(y * self.w as i64 + x) as usize]
    }
}

/// A face at one pixel size: printable ASCII in order.
#[derive(Debug)]
pub struct RasterFont {
    /// Pixels from the top of the line to the baseline.
    pub ascent: i16,
    /// Pixels from the baseline to the bottom of the line.
    pub descent: i16,
    /// Glyphs of ASCII 32..=126.
    pub glyphs: &'static [Glyph],
}

/// The face for text `scale` (1: 11 px, 2 or more: 18 px).
pub fn face(scale: usize) -> &'static RasterFont {
    if scale <= 1 {
        &SIZE_11
    } else {
        &SIZE_18
    }
}

/// The glyph for `c` at `scale` (`?` for characters outside ASCII 32..=126).
pub fn glyph(c: char, scale: usize) -> &'static Glyph {
    let f = face(scale);
    let code = c as u32;
    let i = if (32..=126).contains(&code) {
        code - 32
    } else {
        (b'?' - 32) as u32
    };
    &f.glyphs[i as usize]
}

/// Width in pixels of `text` drawn at `scale` on one line: the sum of the advances.
pub fn text_width(text: &str, scale: usize) -> usize {
    text.chars()
        .map(|c| glyph(c, scale).advance.max(0) as usize)
        .sum()
}

/// Height in pixels of one line of text at `scale` (ascent + descent).
pub fn text_height(scale: usize) -> usize {
    let f = face(scale);
    (f.ascent + f.descent) as usize
}

/// Vertical distance between the tops of two lines of text at `scale`.
pub fn line_height(scale: usize) -> usize {
    text_height(scale) + 2
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_printable_glyph_but_space_has_ink_inside_the_line() {
        for scale in [1, 2] {
            let f = face(scale);
            assert_eq!(f.glyphs.len(), 95);
            for code in 33u8..=126 {
                let g = glyph(code as char, scale);
                assert_eq!(g.coverage.len(), (g.w * g.h) as usize, "{}", code as char);
                assert!(
                    g.coverage.iter().any(|&a| a > 128),
                    "{} is blank",
                    code as char
                );
                assert!(
                    g.dy >= 0 && g.dy + g.h <= f.ascent + f.descent,
                    "{}",
                    code as char
                );
            }
            assert!(glyph(' ', scale).coverage.is_empty());
        }
    }

    #[test]
    fn glyphs_are_distinct_and_widths_add_up() {
        for a in 33u8..=126 {
            for b in (a + 1)..=126 {
                let (x, y) = (glyph(a as char, 1), glyph(b as char, 1));
                assert!(
                    x.coverage != y.coverage || x.dx != y.dx || x.dy != y.dy,
                    "{} vs {}",
                    a as char,
                    b as char
                );
            }
        }
        let (a, b) = (
            glyph('a', 2).advance as usize,
            glyph('b', 2).advance as usize,
        );
        assert_eq!(text_width("ab", 2), a + b);
        assert!(text_width("TITLE", 2) > text_width("TITLE", 1));
        assert_eq!(glyph('\u{e9}', 1).coverage, glyph('?', 1).coverage);
        assert_eq!(text_height(1), 14);
        assert_eq!(text_height(2), 22);
    }
}
