//! Axes shared by every plot: data-to-pixel mapping (linear or log10), "nice" tick positions
//! (1, 2, 5 x 10^k), tick labels, the frame, title, axis labels and the legend box.

use super::canvas::{colors, Canvas, Color, Marker};
use super::font;

/// One axis: its data range and whether it is logarithmic (base 10).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Axis {
    pub lo: f64,
    pub hi: f64,
    pub log: bool,
}

impl Axis {
    /// The range covering `values` (non-finite values, and non-positive ones on a log axis, are
    /// skipped), padded by `pad` of its span on each side; `[0, 1]` (or `[1, 10]`) when empty, and a
    /// unit-wide range around a single value.
    pub fn fit(values: impl Iterator<Item = f64>, log: bool, pad: f64) -> Axis {
        let mut lo = f64::INFINITY;
        let mut hi = f64::NEG_INFINITY;
        for v in values {
            if v.is_finite() && (!log || v > 0.0) {
                lo = lo.min(v);
                hi = hi.max(v);
            }
        }
        if log {
            if lo > hi {
                return Axis {
                    lo: 1.0,
                    hi: 10.0,
                    log,
                };
            }
            let (mut a, mut b) = (lo.log10(), hi.log10());
            if b - a < 1e-12 {
                a -= 0.5;
                b += 0.5;
            }
            let p = (b - a) * pad;
            Axis {
                lo: 10f64.powf(a - p),
                hi: 10f64.powf(b + p),
                log,
            }
        } else {
            if lo > hi {
                return Axis {
                    lo: 0.0,
                    hi: 1.0,
                    log,
                };
            }
            if hi - lo < 1e-12 * (1.0 + lo.abs()) {
                lo -= 0.5;
                hi += 0.5;
            }
            let p = (hi - lo) * pad;
            Axis {
                lo: lo - p,
                hi: hi + p,
                log,
            }
        }
    }

    /// The x axis of `n` categories (at least one) at x = 0, 1, ..., n - 1, with 0.6 of a
    /// category's width beside the first and 0.4 beside the last.
    pub fn categories(n: usize) -> Axis {
        let n = n.max(1) as f64;
        Axis {
            lo: -0.6,
            hi: n - 0.4,
            log: false,
        }
    }

    /// Position of `v` along the axis as a fraction (0 at `lo`, 1 at `hi`).
    pub fn frac(&self, v: f64) -> f64 {
        if self.log {
            let (a, b) = (self.lo.log10(), self.hi.log10());
            (v.log10() - a) / (b - a)
        } else {
            (v - self.lo) / (self.hi - self.lo)
        }
    }

    /// Tick positions and labels inside the range: powers of ten on a log axis spanning at least one
    /// decade, otherwise multiples of a step 1, 2 or 5 x 10^k giving about `target` ticks.
    pub fn ticks(&self, target: usize) -> Vec<(f64, String)> {
        if self.log {
            let (a, b) = (
                self.lo.log10().ceil() as i32,
                self.hi.log10().floor() as i32,
            );
            if b >= a {
                let stride = ((b - a + 1) as usize).div_ceil(target.max(1)).max(1);
                return (a..=b)
                    .step_by(stride)
                    .map(|e| (10f64.powi(e), format_number(10f64.powi(e), 10f64.powi(e))))
                    .collect();
            }
        }
        let step = nice_step((self.hi - self.lo) / target.max(1) as f64);
        let first = (self.lo / step).ceil() as i64;
        let last = (self.hi / step).floor() as i64;
        (first..=last)
            .map(|k| {
                let v = k as f64 * step;
                (v, format_number(v, step))
            })
            .collect()
    }
}

/// The step 1, 2 or 5 x 10^k nearest above `raw`.
pub fn nice_step(raw: f64) -> f64 {
    if !(raw.is_finite() && raw > 0.0) {
        return 1.0;
    }
    let e = raw.log10().floor();
    let base = 10f64.powf(e);
    let m = raw / base;
    let nice = if m <= 1.0 {
        1.0
    } else if m <= 2.0 {
        2.0
    } else if m <= 5.0 {
        5.0
    } else {
        10.0
    };
    nice * base
}

/// `v` printed with as many decimals as the tick step `step` needs; exponent form for very large or
/// very small magnitudes; never "-0".
pub fn format_number(v: f64, step: f64) -> String {
    if v == 0.0 || v.abs() < step.abs() * 1e-9 {
        return "0".into();
    }
    let a = v.abs();
    if !(1e-3..1e6).contains(&a) {
        let s = format!("{v:.0e}");
        return s;
    }
    let decimals = if step > 0.0 {
        (-(step.log10().floor())).clamp(0.0, 6.0) as usize
    } else {
        2
    };
    format!("{v:.decimals$}")
}

/// Where the legend box goes inside the plot area.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum LegendPos {
    TopRight,
    TopLeft,
    BottomRight,
    BottomLeft,
    /// No legend.
    Hidden,
}

/// How a legend entry is drawn.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum LegendKey {
    Line,
    Marker(Marker),
    Patch,
}

/// The layout of one plot: canvas size, margins and the two axes; maps data to pixels.
#[derive(Clone, Debug)]
pub struct Frame {
    pub width: u32,
    pub height: u32,
    pub x: Axis,
    pub y: Axis,
    /// Plot area in pixels: left, top, right, bottom (inclusive).
    pub area: (i64, i64, i64, i64),
}

/// Scale of titles (in font pixels).
pub const TITLE_SCALE: usize = 2;
/// Scale of tick and axis labels.
pub const LABEL_SCALE: usize = 1;

impl Frame {
    /// A frame of `width x height` pixels with room for a title, tick labels and axis labels.
    pub fn new(width: u32, height: u32, x: Axis, y: Axis) -> Frame {
        // room for the y label, nine digits of tick labels, the title and two label lines below
        let left = 16
            + font::line_height(LABEL_SCALE) as i64
            + font::text_width("000000000", LABEL_SCALE) as i64;
        let top = 12 + font::line_height(TITLE_SCALE) as i64;
        let right = width as i64 - 20;
        let bottom = height as i64 - (18 + 2 * font::line_height(LABEL_SCALE) as i64);
        Frame {
            width,
            height,
            x,
            y,
            area: (left, top, right.max(left + 10), bottom.max(top + 10)),
        }
    }

    /// Pixel column of data value `v` on the x axis.
    pub fn px(&self, v: f64) -> f64 {
        let (l, _, r, _) = self.area;
        l as f64 + self.x.frac(v) * (r - l) as f64
    }

    /// Pixel row of data value `v` on the y axis (up is larger).
    pub fn py(&self, v: f64) -> f64 {
        let (_, t, _, b) = self.area;
        b as f64 - self.y.frac(v) * (b - t) as f64
    }

    /// Whether the pixel lies within the plot area.
    pub fn inside(&self, x: f64, y: f64) -> bool {
        let (l, t, r, b) = self.area;
        x >= l as f64 && x <= r as f64 && y >= t as f64 && y <= b as f64
    }

    /// Draws background, grid, frame, ticks, tick labels, title and axis labels. `x_labels`
    /// replaces the numeric x ticks by categorical labels at the given data positions.
    pub fn draw_axes(
        &self,
        c: &mut Canvas,
        title: &str,
        xlabel: &str,
        ylabel: &str,
        x_labels: Option<&[(f64, String)]>,
    ) {
        let (l, t, r, b) = self.area;
        let xt = match x_labels {
            Some(v) => v.to_vec(),
            None => self.x.ticks(((r - l) / 70).clamp(2, 10) as usize),
        };
        let yt = self.y.ticks(((b - t) / 45).clamp(2, 10) as usize);
        for (v, _) in &yt {
            let y = self.py(*v).round() as i64;
            c.fill_rect(l, y, r, y, colors::LIGHT_GREY);
        }
        if x_labels.is_none() {
            for (v, _) in &xt {
                let x = self.px(*v).round() as i64;
                c.fill_rect(x, t, x, b, colors::LIGHT_GREY);
            }
        }
        c.stroke_rect(l, t, r, b, colors::BLACK);
        let lh = font::text_height(LABEL_SCALE) as i64;
        for (v, s) in &xt {
            let x = self.px(*v).round() as i64;
            c.fill_rect(x, b, x, b + 4, colors::BLACK);
            c.text_centered(x, b + 7, s, LABEL_SCALE, colors::BLACK);
        }
        for (v, s) in &yt {
            let y = self.py(*v).round() as i64;
            c.fill_rect(l - 4, y, l, y, colors::BLACK);
            let w = font::text_width(s, LABEL_SCALE) as i64;
            c.text(l - 7 - w, y - lh / 2, s, LABEL_SCALE, colors::BLACK);
        }
        c.text_centered(self.width as i64 / 2, 6, title, TITLE_SCALE, colors::BLACK);
        c.text_centered(
            (l + r) / 2,
            b + 10 + lh + 6,
            xlabel,
            LABEL_SCALE,
            colors::BLACK,
        );
        let yw = font::text_width(ylabel, LABEL_SCALE) as i64;
        let tick_w = yt
            .iter()
            .map(|(_, s)| font::text_width(s, LABEL_SCALE) as i64)
            .max()
            .unwrap_or(0);
        let yx = (l - 7 - tick_w - 8 - lh).max(2);
        c.text_vertical(yx, (t + b) / 2 + yw / 2, ylabel, LABEL_SCALE, colors::BLACK);
    }

    /// Draws a legend box with one row per entry (name, colour, key shape).
    pub fn draw_legend(
        &self,
        c: &mut Canvas,
        entries: &[(String, Color, LegendKey)],
        pos: LegendPos,
    ) {
        if entries.is_empty() || pos == LegendPos::Hidden {
            return;
        }
        let (l, t, r, b) = self.area;
        let row = font::line_height(LABEL_SCALE) as i64 + 2;
        let key_w = 22i64;
        let text_w = entries
            .iter()
            .map(|(n, _, _)| font::text_width(n, LABEL_SCALE) as i64)
            .max()
            .unwrap_or(0);
        let w = 8 + key_w + 6 + text_w + 8;
        let h = 6 + row * entries.len() as i64 + 2;
        let (x0, y0) = match pos {
            LegendPos::TopRight => (r - 8 - w, t + 8),
            LegendPos::TopLeft => (l + 8, t + 8),
            LegendPos::BottomRight => (r - 8 - w, b - 8 - h),
            LegendPos::BottomLeft => (l + 8, b - 8 - h),
            LegendPos::Hidden => return,
        };
        c.fill_rect(x0, y0, x0 + w, y0 + h, colors::WHITE);
        c.stroke_rect(x0, y0, x0 + w, y0 + h, colors::GREY);
        for (i, (name, col, key)) in entries.iter().enumerate() {
            let ty = y0 + 6 + row * i as i64;
            let cy = ty as f64 + font::text_height(LABEL_SCALE) as f64 / 2.0 - 0.5;
            let kx = (x0 + 8) as f64;
            match key {
                LegendKey::Line => c.line(kx, cy, kx + key_w as f64, cy, 2.0, *col),
                LegendKey::Marker(m) => c.marker(kx + key_w as f64 / 2.0, cy, 3.0, *m, *col),
                LegendKey::Patch => c.fill_rect(
                    x0 + 8 + 4,
                    ty,
                    x0 + 8 + key_w - 4,
                    ty + font::text_height(LABEL_SCALE) as i64 - 1,
                    *col,
                ),
            }
            c.text(x0 + 8 + key_w + 6, ty, name, LABEL_SCALE, colors::BLACK);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn nice_steps_and_labels() {
        assert_eq!(nice_step(0.13), 0.2);
        assert_eq!(nice_step(3.0), 5.0);
        assert_eq!(nice_step(7.0), 10.0);
        assert_eq!(nice_step(1.0), 1.0);
        assert_eq!(format_number(0.25, 0.05), "0.25");
        assert_eq!(format_number(-1e-17, 0.1), "0");
        assert_eq!(format_number(1500.0, 500.0), "1500");
        assert_eq!(format_number(1e7, 1e6), "1e7");
        let a = Axis {
            lo: 0.0,
            hi: 1.0,
            log: false,
        };
        let t: Vec<String> = a.ticks(5).into_iter().map(|(_, s)| s).collect();
        assert_eq!(t, ["0", "0.2", "0.4", "0.6", "0.8", "1.0"]);
        let g = Axis {
            lo: 0.5,
            hi: 2000.0,
            log: true,
        };
        let t: Vec<String> = g.ticks(10).into_iter().map(|(_, s)| s).collect();
        assert_eq!(t, ["1", "10", "100", "1000"]);
    }

    #[test]
    fn fit_handles_empty_single_and_log() {
        assert_eq!(
            Axis::fit([].into_iter(), false, 0.0),
            Axis {
                lo: 0.0,
                hi: 1.0,
                log: false
            }
        );
        let s = Axis::fit([3.0].into_iter(), false, 0.0);
        assert_eq!((s.lo, s.hi), (2.5, 3.5));
        let l = Axis::fit([-1.0, 10.0, 1000.0, f64::NAN].into_iter(), true, 0.0);
        assert!((l.lo - 10.0).abs() < 1e-9 && (l.hi - 1000.0).abs() < 1e-9);
        assert!((l.frac(100.0) - 0.5).abs() < 1e-12);
    }
}
