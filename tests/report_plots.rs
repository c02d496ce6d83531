//! Pixel-level checks of the PNG plotting layer: series land where the axes say, labels put ink
//! inside their boxes, files decode to the rendered pixels and are byte-identical across runs.
//! Set `DESCSYNTH_KEEP_PLOTS=DIR` to keep the PNGs for looking at them.

use descsynth::report::axes::LegendPos;
use descsynth::report::canvas::{colors, Canvas, Color};
use descsynth::report::{
    cumulative_curve, write_json, BarPlot, BoxPlot, ColorMap, LinePlot, Marker, Panel, ScatterPlot,
};
use std::path::PathBuf;

fn out_dir() -> PathBuf {
    match std::env::var("DESCSYNTH_KEEP_PLOTS") {
        Ok(d) => PathBuf::from(d),
        Err(_) => std::env::temp_dir().join(format!("descsynth-report-{}", std::process::id())),
    }
}

fn count(c: &Canvas, col: Color, x0: i64, y0: i64, x1: i64, y1: i64) -> usize {
    let mut n = 0;
    for y in y0..=y1 {
        for x in x0..=x1 {
            if c.get(x, y) == Some(col) {
                n += 1;
            }
        }
    }
    n
}

/// Pixels of text ink in the box: dark grey or black (anti-aliased text blends black into the
/// white background, so its edges are grey).
fn ink(c: &Canvas, x0: i64, y0: i64, x1: i64, y1: i64) -> usize {
    let mut n = 0;
    for y in y0..=y1 {
        for x in x0..=x1 {
            if c.get(x, y).is_some_and(|p| p.iter().all(|&v| v < 128)) {
                n += 1;
            }
        }
    }
    n
}

fn near(c: &Canvas, col: Color, x: f64, y: f64, r: i64) -> bool {
    let (x, y) = (x.round() as i64, y.round() as i64);
    count(c, col, x - r, y - r, x + r, y + r) > 0
}

#[test]
fn line_plot_draws_each_series_through_its_points() {
    let a: Vec<(f64, f64)> = (0..=10).map(|i| (i as f64, i as f64)).collect();
    let b: Vec<(f64, f64)> = (0..=10).map(|i| (i as f64, 10.0 - i as f64)).collect();
    let p = LinePlot::new("Two lines")
        .x_label("x")
        .y_label("y")
        .series("up", &a)
        .series("down", &b)
        .legend(LegendPos::Hidden);
    let f = p.frame();
    let c = p.render();
    let (blue, orange) = (colors::series(0), colors::series(1));
    for &(x, y) in &[(1.0, 1.0), (3.0, 3.0), (7.5, 7.5)] {
        assert!(near(&c, blue, f.px(x), f.py(y), 1), "up series at {x}");
    }
    for &(x, y) in &[(1.0, 9.0), (8.0, 2.0)] {
        assert!(near(&c, orange, f.px(x), f.py(y), 1), "down series at {x}");
        assert!(
            !near(&c, blue, f.px(x), f.py(y), 3),
            "up series not at {x},{y}"
        );
    }
    // nothing of the series outside the plot area
    let (l, t, r, b) = f.area;
    let total = count(&c, blue, 0, 0, c.width() as i64, c.height() as i64);
    assert_eq!(total, count(&c, blue, l, t, r, b));
}

#[test]
fn title_and_tick_labels_put_ink_inside_their_boxes() {
    let p = LinePlot::new("TITLE")
        .series("s", &[(0.0, 0.0), (1.0, 1.0)])
        .legend(LegendPos::Hidden);
    let f = p.frame();
    let c = p.render();
    let (l, t, r, b) = f.area;
    let w = c.width() as i64;
    // title: scale 2 (18 px), centred, line top at y = 6; "TITLE" is about 50 px wide
    assert!(
        descsynth::report::font::text_width("TITLE", 2) < 60,
        "the box below holds the title"
    );
    let ink_title = ink(&c, w / 2 - 30, 6, w / 2 + 30, 6 + 22);
    assert!(ink_title > 60, "title ink {ink_title}");
    assert_eq!(ink(&c, 0, 0, w - 1, 5), 0, "nothing above the title");
    // y tick labels: left of the plot area
    assert!(ink(&c, 0, t - 8, l - 6, b + 8) > 20);
    // x tick labels: below the plot area
    assert!(ink(&c, l - 10, b + 6, r + 10, b + 22) > 20);
}

#[test]
fn log_x_places_decades_evenly() {
    let pts: Vec<(f64, f64)> = [1.0, 10.0, 100.0, 1000.0]
        .iter()
        .map(|&x| (x, 1.0))
        .collect();
    let p = LinePlot::new("log").log_x(true).series("flat", &pts);
    let f = p.frame();
    let d1 = f.px(10.0) - f.px(1.0);
    let d2 = f.px(1000.0) - f.px(100.0);
    assert!((d1 - d2).abs() < 1e-9 && d1 > 10.0);
    // a non-positive x is skipped, not drawn at -infinity
    let q = LinePlot::new("log")
        .log_x(true)
        .series("s", &[(0.0, 5.0), (1.0, 1.0), (10.0, 2.0)]);
    assert!((q.frame().x.lo - 1.0).abs() < 1e-9);
}

#[test]
fn scatter_equal_aspect_and_colours_per_series() {
    let train: Vec<(f64, f64)> = (0..8).map(|i| (i as f64 * 0.5, 0.0)).collect();
    let synth = vec![(1.0, 1.0), (2.0, 1.0)];
    let p = ScatterPlot::new("Camera centres (top view)")
        .x_label("x [m]")
        .y_label("z [m]")
        .equal_aspect(true)
        .series("training", &train)
        .series_styled("synthesised", &synth, colors::series(3), Marker::Square);
    let f = p.frame();
    let c = p.render();
    let sx = f.px(1.0) - f.px(0.0);
    let sy = f.py(0.0) - f.py(1.0);
    assert!((sx - sy).abs() < 1e-6, "equal aspect {sx} vs {sy}");
    assert!(near(&c, colors::series(0), f.px(1.5), f.py(0.0), 0));
    assert!(near(&c, colors::series(3), f.px(2.0), f.py(1.0), 0));
}

#[test]
fn box_plot_draws_median_and_outliers_at_their_values() {
    let scene_a: Vec<f64> = (0..50).map(|i| 600.0 + 10.0 * i as f64).collect();
    let mut scene_b: Vec<f64> = (0..50).map(|i| 300.0 + 4.0 * i as f64).collect();
    scene_b.push(2000.0);
    let p = BoxPlot::new("Matches per view")
        .y_label("matches")
        .group("chess", &scene_a)
        .group("kitchen", &scene_b)
        .hline(500.0, "eta = 500");
    let f = p.frame();
    let c = p.render();
    let red = [214, 39, 40];
    let med_a = descsynth::report::box_stats(&scene_a).unwrap().median;
    assert!(
        near(&c, red, f.px(0.0), f.py(med_a), 1),
        "median line of group 0"
    );
    assert!(
        near(&c, colors::BLACK, f.px(1.0), f.py(2000.0), 1),
        "outlier of group 1"
    );
    // the box of group 0 spans q1..q3 horizontally around x = 0
    let s = descsynth::report::box_stats(&scene_a).unwrap();
    let box_fill = [174, 199, 232];
    assert!(near(
        &c,
        box_fill,
        f.px(0.0) - 10.0,
        f.py((s.q1 + s.median) / 2.0),
        0
    ));
    assert!(!near(&c, box_fill, f.px(0.0), f.py(s.whisker_hi + 50.0), 2));
}

#[test]
fn bar_plot_bar_heights_follow_values() {
    let p = BarPlot::new("Median error", &["baseline", "synthesis"])
        .y_label("cm")
        .series("median", &[4.0, 2.0]);
    let f = p.frame();
    let c = p.render();
    let blue = colors::series(0);
    assert!(near(&c, blue, f.px(0.0), f.py(3.9), 0));
    assert!(
        !near(&c, blue, f.px(1.0), f.py(3.0), 0),
        "second bar is lower"
    );
    assert!(near(&c, blue, f.px(1.0), f.py(1.9), 0));
}

#[test]
fn panel_places_images_and_draws_matches_between_them() {
    let a = image::RgbImage::from_pixel(40, 30, image::Rgb([10, 200, 10]));
    let b = ColorMap::Viridis
        .apply(
            &(0..1200).map(|i| i as f64).collect::<Vec<_>>(),
            40,
            30,
            None,
            None,
        )
        .unwrap();
    let p = Panel::new("matches")
        .image(a, "reference")
        .image(b, "rendered")
        .matches(0, 1, &[((5.0, 5.0), (30.0, 20.0))], [255, 0, 0]);
    let c = p.render().unwrap();
    let (ax, ay) = p.to_canvas(0, 5.0, 5.0).unwrap();
    let (bx, by) = p.to_canvas(1, 30.0, 20.0).unwrap();
    assert_eq!(c.get(ax as i64, ay as i64), Some([255, 0, 0]));
    assert_eq!(c.get(bx as i64, by as i64), Some([255, 0, 0]));
    let (mx, my) = ((ax + bx) / 2.0, (ay + by) / 2.0);
    assert!(near(&c, [255, 0, 0], mx, my, 1), "line midpoint");
    let (ox, oy) = p.to_canvas(0, 35.0, 25.0).unwrap();
    assert_eq!(c.get(ox as i64, oy as i64), Some([10, 200, 10]));
    // index out of range is an error, not a panic
    let bad = Panel::new("").points(3, &[(0.0, 0.0)], [0, 0, 0]);
    assert!(bad.render().is_err());
}

#[test]
fn png_files_decode_to_the_canvas_and_are_deterministic() {
    let dir = out_dir();
    let errs_a: Vec<f64> = (0..100)
        .map(|i| (i as f64 * 0.37).sin().abs() * 10.0)
        .collect();
    let errs_b: Vec<f64> = errs_a.iter().map(|e| e * 0.6).collect();
    let build = || {
        LinePlot::new("Cumulative translation error")
            .x_label("error [cm]")
            .y_label("frames [%]")
            .legend(LegendPos::BottomRight)
            .series("baseline", &cumulative_curve(&errs_a))
            .series("synthesis", &cumulative_curve(&errs_b))
    };
    let p1 = dir.join("cumulative.png");
    build().save_png(&p1).unwrap();
    let bytes1 = std::fs::read(&p1).unwrap();
    build().save_png(&p1).unwrap();
    assert_eq!(
        bytes1,
        std::fs::read(&p1).unwrap(),
        "same plot gives same bytes"
    );
    let decoded = image::open(&p1).unwrap().to_rgb8();
    assert_eq!(decoded, build().render().img);
    write_json(&dir.join("r.json"), &serde_json::json!({"median_cm": 1.5})).unwrap();
    let back: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(dir.join("r.json")).unwrap()).unwrap();
    assert_eq!(back["median_cm"], 1.5);
    if std::env::var("DESCSYNTH_KEEP_PLOTS").is_err() {
        std::fs::remove_dir_all(&dir).unwrap();
    } else {
        gallery(&dir);
    }
}

/// Extra PNGs for a person to look at (only with DESCSYNTH_KEEP_PLOTS).
fn gallery(dir: &std::path::Path) {
    let t: Vec<(f64, f64)> = (1..200)
        .map(|i| (i as f64 * 0.5, 30.0 - 40.0 / (1.0 + i as f64 * 0.1)))
        .collect();
    LinePlot::new("PSNR vs wall time")
        .x_label("wall time [s]")
        .y_label("PSNR [dB]")
        .log_x(true)
        .series_styled("nerf", &t, colors::series(2), Some(Marker::Disc))
        .save_png(&dir.join("psnr.png"))
        .unwrap();
    let train: Vec<(f64, f64)> = (0..30)
        .map(|i| ((i as f64 * 0.2).cos() * 2.0, (i as f64 * 0.2).sin()))
        .collect();
    let synth: Vec<(f64, f64)> = (0..200)
        .map(|i| ((i as f64 * 0.03).cos() * 1.9, (i as f64 * 0.03).sin() * 1.1))
        .collect();
    ScatterPlot::new("Training vs synthesised camera centres")
        .x_label("x [m]")
        .y_label("z [m]")
        .equal_aspect(true)
        .series_styled("synthesised", &synth, colors::series(1), Marker::Disc)
        .series_styled("training", &train, colors::series(0), Marker::Square)
        .radius(2.5)
        .save_png(&dir.join("scatter.png"))
        .unwrap();
    BoxPlot::new("Matches per synthesised view")
        .y_label("matches")
        .group(
            "chess",
            &(0..80)
                .map(|i| 400.0 + (i * 37 % 90) as f64 * 10.0)
                .collect::<Vec<_>>(),
        )
        .group(
            "fire",
            &(0..80)
                .map(|i| 200.0 + (i * 53 % 70) as f64 * 8.0)
                .chain([1900.0])
                .collect::<Vec<_>>(),
        )
        .hline(500.0, "eta = 500")
        .save_png(&dir.join("box.png"))
        .unwrap();
    BarPlot::new("Median error", &["chess", "fire", "heads"])
        .y_label("cm")
        .series("baseline", &[3.0, 4.5, 2.0])
        .series("synthesis", &[2.2, 3.1, 1.8])
        .save_png(&dir.join("bar.png"))
        .unwrap();
    let depth: Vec<f64> = (0..160 * 120)
        .map(|i| ((i % 160) as f64 / 40.0).sin() + (i / 160) as f64 / 60.0)
        .collect();
    let a = ColorMap::Viridis
        .apply(&depth, 160, 120, None, None)
        .unwrap();
    let b = ColorMap::Inferno
        .apply(&depth, 160, 120, None, None)
        .unwrap();
    let pairs: Vec<((f64, f64), (f64, f64))> = (0..12)
        .map(|i| {
            (
                (10.0 + i as f64 * 12.0, 20.0 + i as f64 * 7.0),
                (15.0 + i as f64 * 11.0, 25.0 + i as f64 * 6.0),
            )
        })
        .collect();
    Panel::new("rendered view vs reference")
        .image(a, "reference frame-000100")
        .image(b, "synth_000012 (delta 0.3)")
        .matches(0, 1, &pairs, [0, 255, 0])
        .save_png(&dir.join("panel.png"))
        .unwrap();
}
