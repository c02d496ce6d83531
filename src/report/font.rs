//! The text face of the crate's figures: DejaVu Sans, rasterised once to anti-aliased coverage
//! for printable ASCII (32..=126) at two sizes, shipped as greymap BDF fonts
//! (`src/report/fonts/DejaVuSans-11.bdf`, `-18.bdf`: BDF 2.1 with 8 bits per pixel, made by
//! `src/report/fonts/make_raster.py`; licence in `src/report/fonts/LICENSE-DejaVu.txt`), compiled
//! into the crate and parsed at first use.
//!
//! Text scale 1 (tick labels, captions, legends) is DejaVu Sans at 11 px, scale 2 (titles) at
//! 18 px. A glyph is drawn at the pen position `x` advanced by the glyph advances of the characters
//! before it (no kerning); its coverage `a` in 0..=255 blends the text colour into the canvas,
//! `dst + (src - dst) a / 255` rounded per channel, so text is deterministic to the bit.
//! Characters outside the table are drawn as `?`.

use std::sync::LazyLock;

/// DejaVu Sans at 11 px (text scale 1).
static SIZE_11: LazyLock<RasterFont> = LazyLock::new(|| {
    parse_bdf(include_str!("fonts/DejaVuSans-11.bdf"))
        .unwrap_or_else(|e| panic!("src/report/fonts/DejaVuSans-11.bdf: {e}"))
});

/// DejaVu Sans at 18 px (text scale 2).
static SIZE_18: LazyLock<RasterFont> = LazyLock::new(|| {
    parse_bdf(include_str!("fonts/DejaVuSans-18.bdf"))
        .unwrap_or_else(|e| panic!("src/report/fonts/DejaVuSans-18.bdf: {e}"))
});

/// One rasterised glyph.
#[derive(Clone, Debug)]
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
    pub coverage: Vec<u8>,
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
    pub glyphs: Vec<Glyph>,
}

/// The face of a greymap BDF font (8 bits per pixel) holding every printable ASCII character:
/// `FONT_ASCENT`, `FONT_DESCENT`, and per glyph `ENCODING`, `DWIDTH` (the advance), `BBX` (size
/// and offset from the pen position on the baseline) and `BITMAP` (two hex digits a pixel).
fn parse_bdf(text: &str) -> Result<RasterFont, String> {
    let mut lines = text.lines().enumerate();
    let num = |v: Option<&str>, what: &str, i: usize| -> Result<i16, String> {
        v.and_then(|s| s.parse().ok())
            .ok_or_else(|| format!("line {}: {what} needs a number", i + 1))
    };
    let (mut ascent, mut descent) = (None, None);
    let mut glyphs: Vec<Option<Glyph>> = vec![None; 95];
    while let Some((i, line)) = lines.next() {
        let mut f = line.split_whitespace();
        match f.next() {
            Some("SIZE") if f.nth(3) != Some("8") => {
                return Err(format!("line {}: not 8 bits per pixel", i + 1))
            }
            Some("FONT_ASCENT") => ascent = Some(num(f.next(), "FONT_ASCENT", i)?),
            Some("FONT_DESCENT") => descent = Some(num(f.next(), "FONT_DESCENT", i)?),
            Some("STARTCHAR") => {
                let ascent = ascent.ok_or("FONT_ASCENT comes after a glyph")?;
                let (mut code, mut advance, mut bbx) = (None, None, None);
                loop {
                    let (j, l) = lines.next().ok_or("a glyph without BITMAP")?;
                    let mut g = l.split_whitespace();
                    match g.next() {
                        Some("ENCODING") => code = Some(num(g.next(), "ENCODING", j)?),
                        Some("DWIDTH") => advance = Some(num(g.next(), "DWIDTH", j)?),
                        Some("BBX") => {
                            let mut b = [0i16; 4];
                            for v in &mut b {
                                *v = num(g.next(), "BBX", j)?;
                            }
                            bbx = Some(b);
                        }
                        Some("BITMAP") => break,
                        _ => {}
                    }
                }
                let code = code.ok_or(format!("line {}: a glyph without ENCODING", i + 1))?;
                let [w, h, dx, yoff] = bbx.ok_or(format!("glyph {code} has no BBX"))?;
                let mut coverage = Vec::with_capacity((w.max(0) * h.max(0)) as usize);
                for _ in 0..h {
                    let (j, row) = lines.next().ok_or(format!("glyph {code}: short BITMAP"))?;
                    if row.len() != 2 * w as usize {
                        return Err(format!("line {}: not {w} pixels", j + 1));
                    }
                    for k in (0..row.len()).step_by(2) {
                        let px = row
                            .get(k..k + 2)
                            .and_then(|d| u8::from_str_radix(d, 16).ok());
                        coverage.push(px.ok_or(format!("line {}: not hex digits", j + 1))?);
                    }
                }
                match lines.next() {
                    Some((_, "ENDCHAR")) => {}
                    _ => return Err(format!("glyph {code}: BITMAP longer than BBX")),
                }
                let slot = usize::try_from(code - 32)
                    .ok()
                    .and_then(|s| glyphs.get_mut(s))
                    .ok_or(format!("glyph {code} is not printable ASCII"))?;
                *slot = Some(Glyph {
                    advance: advance.ok_or(format!("glyph {code} has no DWIDTH"))?,
                    dx,
                    dy: ascent - yoff - h,
                    w,
                    h,
                    coverage,
                });
            }
            _ => {}
        }
    }
    Ok(RasterFont {
        ascent: ascent.ok_or("no FONT_ASCENT")?,
        descent: descent.ok_or("no FONT_DESCENT")?,
        glyphs: glyphs
            .into_iter()
            .enumerate()
            .map(|(i, g)| g.ok_or(format!("no glyph {}", i + 32)))
            .collect::<Result<_, _>>()?,
    })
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
