//! Plot builders: [`LinePlot`], [`ScatterPlot`], [`BoxPlot`], [`BarPlot`]. Each is configured with
//! chained calls and rendered with `.render()` (a [`Canvas`]) or `.save_png(path)` (atomic write).
//! Non-finite values are skipped (and non-positive ones on a log axis), never drawn at a wrong place.

use super::axes::{Axis, Frame, LegendKey, LegendPos};
use super::canvas::{colors, Canvas, Color, Marker};
use super::ReportError;
use std::path::Path;

/// Settings every plot shares.
#[derive(Clone, Debug)]
struct Common {
    title: String,
    xlabel: String,
    ylabel: String,
    width: u32,
    height: u32,
    legend: LegendPos,
    x_range: Option<(f64, f64)>,
    y_range: Option<(f64, f64)>,
}

impl Common {
    fn new(title: &str) -> Common {
        Common {
            title: title.to_string(),
            xlabel: String::new(),
            ylabel: String::new(),
            width: 640,
            height: 420,
            legend: LegendPos::TopRight,
            x_range: None,
            y_range: None,
        }
    }

    /// A white canvas of the plot's size with frame `f`'s axes, title and labels drawn
    /// (`x_labels`: named ticks of a categorical x axis).
    fn canvas(&self, f: &Frame, x_labels: Option<&[(f64, String)]>) -> Canvas {
        let mut c = Canvas::new(self.width, self.height, colors::WHITE);
        f.draw_axes(&mut c, &self.title, &self.xlabel, &self.ylabel, x_labels);
        c
    }
}

macro_rules! common_setters {
    () => {
        /// Label under the x axis.
        pub fn x_label(mut self, s: &str) -> Self {
            self.common.xlabel = s.to_string();
            self
        }
        /// Label beside the y axis (drawn vertically).
        pub fn y_label(mut self, s: &str) -> Self {
            self.common.ylabel = s.to_string();
            self
        }
        /// Image size in pixels (default 640 x 420).
        pub fn size(mut self, width: u32, height: u32) -> Self {
            self.common.width = width.max(120);
            self.common.height = height.max(100);
            self
        }
        /// Where the legend goes (default top right).
        pub fn legend(mut self, pos: LegendPos) -> Self {
            self.common.legend = pos;
            self
        }
        /// Fixes the x range instead of fitting it to the data.
        pub fn x_range(mut self, lo: f64, hi: f64) -> Self {
            self.common.x_range = Some((lo, hi));
            self
        }
        /// Fixes the y range instead of fitting it to the data.
        pub fn y_range(mut self, lo: f64, hi: f64) -> Self {
            self.common.y_range = Some((lo, hi));
            self
        }
        /// Renders and writes a PNG atomically.
        pub fn save_png(&self, path: &Path) -> Result<(), ReportError> {
            self.render().save_png(path)
        }
    };
}

fn axis_from(range: Option<(f64, f64)>, fitted: Axis) -> Axis {
    match range {
        Some((lo, hi))
            if lo.is_finite() && hi.is_finite() && hi > lo && (!fitted.log || lo > 0.0) =>
        {
            Axis {
                lo,
                hi,
                log: fitted.log,
            }
        }
        _ => fitted,
    }
}

/// One named series of (x, y) points.
#[derive(Clone, Debug)]
pub struct Series {
    pub name: String,
    pub points: Vec<(f64, f64)>,
    pub color: Color,
    pub marker: Option<Marker>,
}

impl Series {
    /// The series `name` of `points` in `color`, with `marker` at each point.
    pub fn new(name: &str, points: &[(f64, f64)], color: Color, marker: Option<Marker>) -> Series {
        Series {
            name: name.to_string(),
            points: points.to_vec(),
            color,
            marker,
        }
    }
}

/// Line plot of several series, e.g. cumulative error curves or PSNR against wall time; optional
/// log10 x axis.
#[derive(Clone, Debug)]
pub struct LinePlot {
    common: Common,
    series: Vec<Series>,
    log_x: bool,
    line_width: f64,
}

impl LinePlot {
    /// An empty line plot titled `title`.
    pub fn new(title: &str) -> LinePlot {
        LinePlot {
            common: Common::new(title),
            series: Vec::new(),
            log_x: false,
            line_width: 2.0,
        }
    }
    common_setters!();

    /// Adds a series drawn in the next palette colour, points joined in the given order.
    pub fn series(self, name: &str, points: &[(f64, f64)]) -> Self {
        let color = colors::series(self.series.len());
        self.series_styled(name, points, color, None)
    }

    /// Adds a series with an explicit colour and optional point markers.
    pub fn series_styled(
        mut self,
        name: &str,
        points: &[(f64, f64)],
        color: Color,
        marker: Option<Marker>,
    ) -> Self {
        self.series.push(Series::new(name, points, color, marker));
        self
    }

    /// Logarithmic (base 10) x axis; points with x <= 0 are skipped.
    pub fn log_x(mut self, on: bool) -> Self {
        self.log_x = on;
        self
    }

    /// Line width in pixels (default 2).
    pub fn line_width(mut self, w: f64) -> Self {
        self.line_width = w;
        self
    }

    /// The frame (axes and pixel mapping) this plot is drawn in.
    pub fn frame(&self) -> Frame {
        let pts = || self.series.iter().flat_map(|s| s.points.iter());
        let fx = Axis::fit(pts().map(|p| p.0), self.log_x, 0.0);
        let fy = Axis::fit(
            pts().filter(|p| !self.log_x || p.0 > 0.0).map(|p| p.1),
            false,
            0.05,
        );
        Frame::new(
            self.common.width,
            self.common.height,
            axis_from(self.common.x_range, fx),
            axis_from(self.common.y_range, fy),
        )
    }

    /// Draws the plot.
    pub fn render(&self) -> Canvas {
        let f = self.frame();
        render_series(&self.common, &f, &self.series, |c, s| {
            let mut prev: Option<(f64, f64)> = None;
            for &(x, y) in &s.points {
                let ok = x.is_finite() && y.is_finite() && (!self.log_x || x > 0.0);
                if !ok {
                    prev = None;
                    continue;
                }
                let p = (f.px(x), f.py(y));
                if let Some(q) = prev {
                    clipped_line(c, &f, q, p, self.line_width, s.color);
                }
                if let Some(m) = s.marker {
                    if f.inside(p.0, p.1) {
                        c.marker(p.0, p.1, 3.0, m, s.color);
                    }
                }
                prev = Some(p);
            }
            s.marker.map(LegendKey::Marker).unwrap_or(LegendKey::Line)
        })
    }
}

/// The canvas of a plot of `series` in frame `f`: axes, then each series drawn by `draw` (which
/// returns the series' legend key), in order, then the legend.
fn render_series(
    common: &Common,
    f: &Frame,
    series: &[Series],
    mut draw: impl FnMut(&mut Canvas, &Series) -> LegendKey,
) -> Canvas {
    let mut c = common.canvas(f, None);
    let mut legend = Vec::new();
    for s in series {
        let key = draw(&mut c, s);
        legend.push((s.name.clone(), s.color, key));
    }
    f.draw_legend(&mut c, &legend, common.legend);
    c
}

/// The x tick labels of categories `names`: the i-th at x = i (see [`Axis::categories`]).
fn category_labels<'a>(names: impl IntoIterator<Item = &'a String>) -> Vec<(f64, String)> {
    names
        .into_iter()
        .enumerate()
        .map(|(i, name)| (i as f64, name.clone()))
        .collect()
}

/// Draws the part of segment a-b inside the plot area (Liang-Barsky clipping).
fn clipped_line(c: &mut Canvas, f: &Frame, a: (f64, f64), b: (f64, f64), w: f64, col: Color) {
    let (l, t, r, btm) = f.area;
    let (dx, dy) = (b.0 - a.0, b.1 - a.1);
    let mut t0: f64 = 0.0;
    let mut t1: f64 = 1.0;
    for (p, q) in [
        (-dx, a.0 - l as f64),
        (dx, r as f64 - a.0),
        (-dy, a.1 - t as f64),
        (dy, btm as f64 - a.1),
    ] {
        if p == 0.0 {
            if q < 0.0 {
                return;
            }
        } else {
            let u = q / p;
            if p < 0.0 {
                t0 = t0.max(u);
            } else {
                t1 = t1.min(u);
            }
        }
    }
    if t0 <= t1 {
        c.line(
            a.0 + t0 * dx,
            a.1 + t0 * dy,
            a.0 + t1 * dx,
            a.1 + t1 * dy,
            w,
            col,
        );
    }
}

/// The cumulative distribution of `errors` as a step-free curve: sorted finite errors e_(1) <= ...
/// against the percentage i / n * 100 of all n values (non-finite errors count as failures that
/// never arrive, so the curve ends below 100 % when some are present). Starts at (0, 0).
pub fn cumulative_curve(errors: &[f64]) -> Vec<(f64, f64)> {
    let n = errors.len();
    let mut e: Vec<f64> = errors.iter().copied().filter(|v| v.is_finite()).collect();
    e.sort_by(f64::total_cmp);
    let mut out = Vec::with_capacity(e.len() + 1);
    out.push((0.0f64.min(e.first().copied().unwrap_or(0.0)), 0.0));
    for (i, v) in e.iter().enumerate() {
        out.push((*v, (i + 1) as f64 / n as f64 * 100.0));
    }
    out
}

/// Scatter plot of 2D positions with one colour per series (e.g. training vs synthesised camera
/// centres seen from above); optional equal aspect so distances look right.
#[derive(Clone, Debug)]
pub struct ScatterPlot {
    common: Common,
    series: Vec<Series>,
    radius: f64,
    equal_aspect: bool,
}

impl ScatterPlot {
    /// An empty scatter plot titled `title`.
    pub fn new(title: &str) -> ScatterPlot {
        ScatterPlot {
            common: Common::new(title),
            series: Vec::new(),
            radius: 3.0,
            equal_aspect: false,
        }
    }
    common_setters!();

    /// Adds a series in the next palette colour with disc markers.
    pub fn series(self, name: &str, points: &[(f64, f64)]) -> Self {
        let color = colors::series(self.series.len());
        self.series_styled(name, points, color, Marker::Disc)
    }

    /// Adds a series with an explicit colour and marker.
    pub fn series_styled(
        mut self,
        name: &str,
        points: &[(f64, f64)],
        color: Color,
        marker: Marker,
    ) -> Self {
        self.series
            .push(Series::new(name, points, color, Some(marker)));
        self
    }

    /// Marker radius in pixels (default 3).
    pub fn radius(mut self, r: f64) -> Self {
        self.radius = r;
        self
    }

    /// One data unit is the same number of pixels on both axes (ranges widened to fit).
    pub fn equal_aspect(mut self, on: bool) -> Self {
        self.equal_aspect = on;
        self
    }

    /// The frame this plot is drawn in.
    pub fn frame(&self) -> Frame {
        let pts = || self.series.iter().flat_map(|s| s.points.iter());
        let mut x = axis_from(
            self.common.x_range,
            Axis::fit(pts().map(|p| p.0), false, 0.06),
        );
        let mut y = axis_from(
            self.common.y_range,
            Axis::fit(pts().map(|p| p.1), false, 0.06),
        );
        let f = Frame::new(self.common.width, self.common.height, x, y);
        if self.equal_aspect {
            let (l, t, r, b) = f.area;
            let (pw, ph) = ((r - l) as f64, (b - t) as f64);
            let scale = (pw / (x.hi - x.lo)).min(ph / (y.hi - y.lo));
            let (cx, cy) = ((x.lo + x.hi) / 2.0, (y.lo + y.hi) / 2.0);
            let (hx, hy) = (pw / scale / 2.0, ph / scale / 2.0);
            x = Axis {
                lo: cx - hx,
                hi: cx + hx,
                log: false,
            };
            y = Axis {
                lo: cy - hy,
                hi: cy + hy,
                log: false,
            };
            return Frame::new(self.common.width, self.common.height, x, y);
        }
        f
    }

    /// Draws the plot.
    pub fn render(&self) -> Canvas {
        let f = self.frame();
        render_series(&self.common, &f, &self.series, |c, s| {
            let m = s.marker.unwrap_or(Marker::Disc);
            for &(x, y) in &s.points {
                if x.is_finite() && y.is_finite() {
                    let (px, py) = (f.px(x), f.py(y));
                    if f.inside(px, py) {
                        c.marker(px, py, self.radius, m, s.color);
                    }
                }
            }
            LegendKey::Marker(m)
        })
    }
}

/// Five-number summary of a box plot (Tukey): quartiles by linear interpolation between order
/// statistics (numpy's default `percentile`), whiskers at the most extreme values within 1.5 IQR of
/// the box, and the values beyond them as outliers.
#[derive(Clone, Debug, PartialEq)]
pub struct BoxStats {
    pub q1: f64,
    pub median: f64,
    pub q3: f64,
    pub whisker_lo: f64,
    pub whisker_hi: f64,
    pub outliers: Vec<f64>,
    pub n: usize,
}

/// The p-th quantile (0..=1) of sorted values with linear interpolation: position p (n - 1).
pub fn quantile_sorted(sorted: &[f64], p: f64) -> f64 {
    let n = sorted.len();
    if n == 0 {
        return f64::NAN;
    }
    let pos = p.clamp(0.0, 1.0) * (n - 1) as f64;
    let i = pos.floor() as usize;
    let frac = pos - i as f64;
    if i + 1 < n {
        sorted[i] + frac * (sorted[i + 1] - sorted[i])
    } else {
        sorted[n - 1]
    }
}

/// Box-plot statistics of the finite values; `None` when there are none.
pub fn box_stats(values: &[f64]) -> Option<BoxStats> {
    let mut v: Vec<f64> = values.iter().copied().filter(|x| x.is_finite()).collect();
    if v.is_empty() {
        return None;
    }
    v.sort_by(f64::total_cmp);
    let q1 = quantile_sorted(&v, 0.25);
    let median = quantile_sorted(&v, 0.5);
    let q3 = quantile_sorted(&v, 0.75);
    let iqr = q3 - q1;
    let (lo_lim, hi_lim) = (q1 - 1.5 * iqr, q3 + 1.5 * iqr);
    let whisker_lo = v.iter().copied().find(|&x| x >= lo_lim).unwrap_or(q1);
    let whisker_hi = v.iter().rev().copied().find(|&x| x <= hi_lim).unwrap_or(q3);
    let outliers = v
        .iter()
        .copied()
        .filter(|&x| x < lo_lim || x > hi_lim)
        .collect();
    Some(BoxStats {
        q1,
        median,
        q3,
        whisker_lo,
        whisker_hi,
        outliers,
        n: v.len(),
    })
}

/// Box plots of several groups side by side (e.g. match counts per scene), with optional horizontal
/// reference lines (e.g. the eta = 500 threshold).
#[derive(Clone, Debug)]
pub struct BoxPlot {
    common: Common,
    groups: Vec<(String, Vec<f64>)>,
    hlines: Vec<(f64, String)>,
}

impl BoxPlot {
    /// An empty box plot titled `title`.
    pub fn new(title: &str) -> BoxPlot {
        let mut common = Common::new(title);
        common.legend = LegendPos::TopRight;
        BoxPlot {
            common,
            groups: Vec::new(),
            hlines: Vec::new(),
        }
    }
    common_setters!();

    /// Adds a group (one box) labelled `label`.
    pub fn group(mut self, label: &str, values: &[f64]) -> Self {
        self.groups.push((label.to_string(), values.to_vec()));
        self
    }

    /// Adds a dashed horizontal reference line at `y`, named in the legend.
    pub fn hline(mut self, y: f64, label: &str) -> Self {
        self.hlines.push((y, label.to_string()));
        self
    }

    /// The frame this plot is drawn in (group i sits at x = i).
    pub fn frame(&self) -> Frame {
        let x = Axis::categories(self.groups.len());
        let vals = self
            .groups
            .iter()
            .flat_map(|g| g.1.iter().copied())
            .chain(self.hlines.iter().map(|h| h.0));
        let y = axis_from(self.common.y_range, Axis::fit(vals, false, 0.06));
        Frame::new(self.common.width, self.common.height, x, y)
    }

    /// Draws the plot.
    pub fn render(&self) -> Canvas {
        let f = self.frame();
        let c0 = &self.common;
        let labels = category_labels(self.groups.iter().map(|g| &g.0));
        let mut c = c0.canvas(&f, Some(&labels));
        let (l, _, r, _) = f.area;
        let mut legend = Vec::new();
        for (k, (y, name)) in self.hlines.iter().enumerate() {
            let col = colors::series(3 + k);
            let py = f.py(*y);
            let mut x = l as f64;
            while x < r as f64 {
                clipped_line(&mut c, &f, (x, py), ((x + 6.0).min(r as f64), py), 1.5, col);
                x += 10.0;
            }
            legend.push((name.clone(), col, LegendKey::Line));
        }
        let half = ((f.px(1.0) - f.px(0.0)) * 0.3).clamp(3.0, 60.0);
        let col = colors::series(0);
        for (i, (_, vals)) in self.groups.iter().enumerate() {
            let Some(s) = box_stats(vals) else { continue };
            let cx = f.px(i as f64);
            let (y1, y3, ym) = (f.py(s.q1), f.py(s.q3), f.py(s.median));
            let (lo, hi) = (f.py(s.whisker_lo), f.py(s.whisker_hi));
            clipped_line(&mut c, &f, (cx, y3), (cx, hi), 1.0, colors::BLACK);
            clipped_line(&mut c, &f, (cx, y1), (cx, lo), 1.0, colors::BLACK);
            for wy in [lo, hi] {
                clipped_line(
                    &mut c,
                    &f,
                    (cx - half / 2.0, wy),
                    (cx + half / 2.0, wy),
                    1.0,
                    colors::BLACK,
                );
            }
            let (bx0, bx1) = ((cx - half).round() as i64, (cx + half).round() as i64);
            let (by0, by1) = (y3.round() as i64, y1.round() as i64);
            c.fill_rect(bx0, by0, bx1, by1, [174, 199, 232]);
            c.stroke_rect(bx0, by0, bx1, by1, col);
            clipped_line(
                &mut c,
                &f,
                (cx - half, ym),
                (cx + half, ym),
                2.0,
                [214, 39, 40],
            );
            for &o in &s.outliers {
                let oy = f.py(o);
                if f.inside(cx, oy) {
                    c.marker(cx, oy, 2.5, Marker::Cross, colors::BLACK);
                }
            }
        }
        f.draw_legend(&mut c, &legend, c0.legend);
        c
    }
}

/// Bar chart of categories, one bar per series within each category (grouped bars).
#[derive(Clone, Debug)]
pub struct BarPlot {
    common: Common,
    categories: Vec<String>,
    series: Vec<(String, Vec<f64>, Color)>,
}

impl BarPlot {
    /// A bar chart with the given category labels along x.
    pub fn new(title: &str, categories: &[&str]) -> BarPlot {
        BarPlot {
            common: Common::new(title),
            categories: categories.iter().map(|s| s.to_string()).collect(),
            series: Vec::new(),
        }
    }
    common_setters!();

    /// Adds one value per category (missing trailing values are not drawn).
    pub fn series(mut self, name: &str, values: &[f64]) -> Self {
        let col = colors::series(self.series.len());
        self.series.push((name.to_string(), values.to_vec(), col));
        self
    }

    /// The frame this plot is drawn in (category i at x = i; y always includes 0).
    pub fn frame(&self) -> Frame {
        let x = Axis::categories(self.categories.len());
        let vals = self
            .series
            .iter()
            .flat_map(|s| s.1.iter().copied())
            .chain(std::iter::once(0.0));
        let mut y = Axis::fit(vals, false, 0.05);
        let any_negative = self.series.iter().any(|s| s.1.iter().any(|v| *v < 0.0));
        if !any_negative {
            y.lo = 0.0;
        }
        let y = axis_from(self.common.y_range, y);
        Frame::new(self.common.width, self.common.height, x, y)
    }

    /// Draws the plot.
    pub fn render(&self) -> Canvas {
        let f = self.frame();
        let c0 = &self.common;
        let mut c = c0.canvas(&f, Some(&category_labels(&self.categories)));
        let ns = self.series.len().max(1) as f64;
        let group_w = 0.8;
        let bar_w = group_w / ns;
        let y0 = f.py(0.0f64.clamp(f.y.lo, f.y.hi));
        let (_, t, _, b) = f.area;
        let mut legend = Vec::new();
        for (k, (name, vals, col)) in self.series.iter().enumerate() {
            for (i, v) in vals.iter().enumerate().take(self.categories.len()) {
                if !v.is_finite() {
                    continue;
                }
                let xl = i as f64 - group_w / 2.0 + k as f64 * bar_w;
                let (px0, px1) = (
                    f.px(xl).round() as i64 + 1,
                    f.px(xl + bar_w).round() as i64 - 1,
                );
                let py = f.py(*v).clamp(t as f64, b as f64).round() as i64;
                c.fill_rect(px0, py, px1.max(px0), y0.round() as i64, *col);
            }
            legend.push((name.clone(), *col, LegendKey::Patch));
        }
        if self.series.len() > 1 {
            f.draw_legend(&mut c, &legend, c0.legend);
        }
        c
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn box_stats_match_numpy_percentiles_and_tukey_whiskers() {
        // numpy.percentile([1..=9, 100], [25, 50, 75]) = 3.25, 5.5, 7.75
        let mut v: Vec<f64> = (1..=9).map(|i| i as f64).collect();
        v.push(100.0);
        let s = box_stats(&v).unwrap();
        assert!((s.q1 - 3.25).abs() < 1e-12);
        assert!((s.median - 5.5).abs() < 1e-12);
        assert!((s.q3 - 7.75).abs() < 1e-12);
        assert_eq!(s.whisker_lo, 1.0);
        assert_eq!(s.whisker_hi, 9.0);
        assert_eq!(s.outliers, vec![100.0]);
        assert!(box_stats(&[f64::NAN]).is_none());
    }

    #[test]
    fn cumulative_curve_counts_failures() {
        let c = cumulative_curve(&[3.0, 1.0, f64::INFINITY, 2.0]);
        assert_eq!(c, vec![(0.0, 0.0), (1.0, 25.0), (2.0, 50.0), (3.0, 75.0)]);
    }
}
