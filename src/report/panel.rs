//! Image panels: images placed side by side (in rows of a chosen number of columns) with captions,
//! keypoints drawn on them and match lines drawn between them; colour maps that turn depth or error
//! images into RGB.
//!
//! Point coordinates are image pixels in the crate's convention (docs/CONVENTIONS.md): the centre of
//! pixel (column i, row j) is at (u, v) = (i, j).

use super::canvas::{colors, Canvas, Color};
use super::font;
use super::ReportError;
use image::RgbImage;
use std::path::Path;

/// Colour maps for scalar images (control points sampled from the matplotlib maps of the same name,
/// interpolated linearly in sRGB).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum ColorMap {
    /// Perceptually uniform dark blue -> green -> yellow (depth).
    Viridis,
    /// Perceptually uniform black -> red -> pale yellow (errors).
    Inferno,
    /// Black -> white.
    Grey,
}

const VIRIDIS: [Color; 9] = [
    [68, 1, 84],
    [71, 44, 122],
    [59, 81, 139],
    [44, 113, 142],
    [33, 144, 141],
    [39, 173, 129],
    [92, 200, 99],
    [170, 220, 50],
    [253, 231, 37],
];
const INFERNO: [Color; 9] = [
    [0, 0, 4],
    [31, 12, 72],
    [85, 15, 109],
    [136, 34, 106],
    [186, 54, 85],
    [227, 89, 51],
    [249, 140, 10],
    [249, 201, 50],
    [252, 255, 164],
];

/// Colour of invalid (non-finite) pixels in colour-mapped images.
pub const INVALID: Color = [255, 0, 255];

impl ColorMap {
    /// The colour of `t` in [0, 1] (clamped); [`INVALID`] for NaN.
    pub fn color(&self, t: f64) -> Color {
        if t.is_nan() {
            return INVALID;
        }
        let t = t.clamp(0.0, 1.0);
        let stops: &[Color] = match self {
            ColorMap::Viridis => &VIRIDIS,
            ColorMap::Inferno => &INFERNO,
            ColorMap::Grey => {
                let g = (t * 255.0).round() as u8;
                return [g, g, g];
            }
        };
        let pos = t * (stops.len() - 1) as f64;
        let i = (pos.floor() as usize).min(stops.len() - 2);
        let f = pos - i as f64;
        let mut out = [0u8; 3];
        for (k, o) in out.iter_mut().enumerate() {
            let (a, b) = (stops[i][k] as f64, stops[i + 1][k] as f64);
            *o = (a + f * (b - a)).round() as u8;
        }
        out
    }

    /// A `width x height` RGB image of row-major `values`, mapping `range` (default: the finite
    /// minimum and maximum) to [0, 1]; non-finite values are drawn in [`INVALID`] (and so are values
    /// equal to `invalid` when given, e.g. 0 for depth maps).
    pub fn apply(
        &self,
        values: &[f64],
        width: usize,
        height: usize,
        range: Option<(f64, f64)>,
        invalid: Option<f64>,
    ) -> Result<RgbImage, ReportError> {
        if values.len() != width * height || width == 0 || height == 0 {
            return Err(ReportError::Shape {
                what: "colour-mapped image".into(),
                expected: format!("{width} x {height} = {} values", width * height),
                got: values.len(),
            });
        }
        let is_valid = |v: f64| v.is_finite() && invalid != Some(v);
        let (lo, hi) = range.unwrap_or_else(|| {
            values
                .iter()
                .copied()
                .filter(|&v| is_valid(v))
                .fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), v| {
                    (a.min(v), b.max(v))
                })
        });
        let span = if hi > lo { hi - lo } else { 1.0 };
        let mut img = RgbImage::new(width as u32, height as u32);
        for (i, &v) in values.iter().enumerate() {
            let c = if is_valid(v) {
                self.color((v - lo) / span)
            } else {
                INVALID
            };
            img.put_pixel((i % width) as u32, (i / width) as u32, image::Rgb(c));
        }
        Ok(img)
    }
}

/// An RGB image from row-major interleaved `H x W x 3` floats in [0, 1] (clamped; NaN is black).
pub fn rgb_from_f32(values: &[f32], width: usize, height: usize) -> Result<RgbImage, ReportError> {
    if values.len() != width * height * 3 || width == 0 || height == 0 {
        return Err(ReportError::Shape {
            what: "RGB image".into(),
            expected: format!("{width} x {height} x 3 = {} values", width * height * 3),
            got: values.len(),
        });
    }
    let mut img = RgbImage::new(width as u32, height as u32);
    for (i, px) in values.chunks_exact(3).enumerate() {
        let q = |v: f32| {
            if v.is_nan() {
                0
            } else {
                (v.clamp(0.0, 1.0) * 255.0).round() as u8
            }
        };
        img.put_pixel(
            (i % width) as u32,
            (i / width) as u32,
            image::Rgb([q(px[0]), q(px[1]), q(px[2])]),
        );
    }
    Ok(img)
}

/// A keypoint in one image and its partner in another, as ((u_a, v_a), (u_b, v_b)).
pub type PointPair = ((f64, f64), (f64, f64));

/// Keypoints drawn on one image: (image index, points, colour).
type PointSet = (usize, Vec<(f64, f64)>, Color);

/// Lines between keypoints of two images of a panel.
#[derive(Clone, Debug)]
struct MatchSet {
    a: usize,
    b: usize,
    pairs: Vec<PointPair>,
    color: Color,
}

/// Images side by side with captions, keypoints and match lines.
#[derive(Clone, Debug)]
pub struct Panel {
    title: String,
    images: Vec<(RgbImage, String)>,
    points: Vec<PointSet>,
    matches: Vec<MatchSet>,
    columns: usize,
    gap: u32,
}

const CAPTION_SCALE: usize = 1;
const TITLE_SCALE: usize = 2;

impl Panel {
    /// An empty panel; images are laid out in one row unless [`Panel::columns`] says otherwise.
    pub fn new(title: &str) -> Panel {
        Panel {
            title: title.to_string(),
            images: Vec::new(),
            points: Vec::new(),
            matches: Vec::new(),
            columns: usize::MAX,
            gap: 10,
        }
    }

    /// Adds an image with a caption below it; images are indexed 0, 1, ... in the order added.
    pub fn image(mut self, img: RgbImage, caption: &str) -> Self {
        self.images.push((img, caption.to_string()));
        self
    }

    /// Number of images per row (default: all in one row).
    pub fn columns(mut self, n: usize) -> Self {
        self.columns = n.max(1);
        self
    }

    /// Draws keypoints (small discs) on image `index`.
    pub fn points(mut self, index: usize, pts: &[(f64, f64)], color: Color) -> Self {
        self.points.push((index, pts.to_vec(), color));
        self
    }

    /// Draws a line from each point in image `a` to its partner in image `b`, with both end points
    /// marked.
    pub fn matches(mut self, a: usize, b: usize, pairs: &[PointPair], color: Color) -> Self {
        self.matches.push(MatchSet {
            a,
            b,
            pairs: pairs.to_vec(),
            color,
        });
        self
    }

    fn layout(&self) -> (u32, u32, Vec<(i64, i64)>) {
        let cols = self.columns.min(self.images.len()).max(1);
        let rows = self.images.len().div_ceil(cols);
        let cell_w: Vec<u32> = (0..cols)
            .map(|c| {
                self.images
                    .iter()
                    .skip(c)
                    .step_by(cols)
                    .map(|(i, cap)| i.width().max(font::text_width(cap, CAPTION_SCALE) as u32))
                    .max()
                    .unwrap_or(0)
            })
            .collect();
        let cap_h = font::line_height(CAPTION_SCALE) as u32 + 6;
        let row_h: Vec<u32> = (0..rows)
            .map(|r| {
                self.images
                    .iter()
                    .skip(r * cols)
                    .take(cols)
                    .map(|(i, _)| i.height())
                    .max()
                    .unwrap_or(0)
                    + cap_h
            })
            .collect();
        let title_h = if self.title.is_empty() {
            0
        } else {
            font::line_height(TITLE_SCALE) as u32 + 8
        };
        let g = self.gap;
        // wide enough for the images and for the whole title
        let title_w = font::text_width(&self.title, TITLE_SCALE) as u32;
        let width = (g + cell_w.iter().map(|w| w + g).sum::<u32>()).max(title_w + 2 * g);
        let height = title_h + g + row_h.iter().map(|h| h + g).sum::<u32>();
        let mut origins = Vec::with_capacity(self.images.len());
        for k in 0..self.images.len() {
            let (r, c) = (k / cols, k % cols);
            let x = g + cell_w[..c].iter().map(|w| w + g).sum::<u32>();
            let y = title_h + g + row_h[..r].iter().map(|h| h + g).sum::<u32>();
            origins.push((x as i64, y as i64));
        }
        (width.max(1), height.max(1), origins)
    }

    /// Where pixel (u, v) of image `index` lands on the panel canvas, if that image exists.
    pub fn to_canvas(&self, index: usize, u: f64, v: f64) -> Option<(f64, f64)> {
        let (_, _, o) = self.layout();
        o.get(index).map(|&(x, y)| (x as f64 + u, y as f64 + v))
    }

    /// Draws the panel. Points and matches naming an image that does not exist are an error.
    pub fn render(&self) -> Result<Canvas, ReportError> {
        let (w, h, origins) = self.layout();
        let mut c = Canvas::new(w, h, colors::WHITE);
        let check = |i: usize| {
            if i < self.images.len() {
                Ok(origins[i])
            } else {
                Err(ReportError::Shape {
                    what: "panel image index".into(),
                    expected: format!("< {}", self.images.len()),
                    got: i,
                })
            }
        };
        if !self.title.is_empty() {
            c.text_centered(w as i64 / 2, 6, &self.title, TITLE_SCALE, colors::BLACK);
        }
        for ((img, cap), &(x, y)) in self.images.iter().zip(&origins) {
            c.blit(x, y, img);
            c.text(
                x,
                y + img.height() as i64 + 4,
                cap,
                CAPTION_SCALE,
                colors::BLACK,
            );
        }
        for (i, pts, col) in &self.points {
            let (ox, oy) = check(*i)?;
            for &(u, v) in pts {
                c.fill_disc(ox as f64 + u, oy as f64 + v, 2.0, *col);
            }
        }
        for m in &self.matches {
            let (ax, ay) = check(m.a)?;
            let (bx, by) = check(m.b)?;
            for &((ua, va), (ub, vb)) in &m.pairs {
                let (p, q) = (
                    (ax as f64 + ua, ay as f64 + va),
                    (bx as f64 + ub, by as f64 + vb),
                );
                c.line(p.0, p.1, q.0, q.1, 1.0, m.color);
                c.fill_disc(p.0, p.1, 2.0, m.color);
                c.fill_disc(q.0, q.1, 2.0, m.color);
            }
        }
        Ok(c)
    }

    /// Renders and writes a PNG atomically.
    pub fn save_png(&self, path: &Path) -> Result<(), ReportError> {
        self.render()?.save_png(path)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn colormap_endpoints_and_invalid() {
        assert_eq!(ColorMap::Viridis.color(0.0), VIRIDIS[0]);
        assert_eq!(ColorMap::Viridis.color(1.0), VIRIDIS[8]);
        assert_eq!(ColorMap::Inferno.color(2.0), INFERNO[8]);
        assert_eq!(ColorMap::Grey.color(0.5), [128, 128, 128]);
        let img = ColorMap::Grey
            .apply(&[0.0, 1.0, f64::NAN, 2.0], 2, 2, None, Some(0.0))
            .unwrap();
        assert_eq!(img.get_pixel(0, 0).0, INVALID);
        assert_eq!(img.get_pixel(1, 0).0, [0, 0, 0]);
        assert_eq!(img.get_pixel(0, 1).0, INVALID);
        assert_eq!(img.get_pixel(1, 1).0, [255, 255, 255]);
        assert!(ColorMap::Grey.apply(&[1.0], 2, 2, None, None).is_err());
    }
}
