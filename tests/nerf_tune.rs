//! Tuning and profiling harness for the NeRF presets (ignored; takes minutes). It trains on the
//! procedural room (20 views at 160x120, 5 held-out views of the test path), logs the held-out PSNR
//! against wall time, the phase times of one training step and the time of a 640x480 render.
//! Every knob is an environment variable, so presets can be compared without rebuilding:
//!
//! `NERF_PRESET=laptop NERF_BUDGET_S=60 NERF_T=16 NERF_LEVELS=16 NERF_MAXRES=512 NERF_RAYS=4096
//!  NERF_STEPS=512 NERF_OCC=64 NERF_EPS=1e-4 NERF_DEPTH=1 NERF_LR=1e-2
//!  cargo test --release --test nerf_tune -- --ignored --nocapture`
//!
//! (unset variables keep the preset's value).

mod common;

use descsynth::dataset::registration::scene_coordinates;
use descsynth::nerf::train::{
    batch_gradients, draw_rays, heldout_psnr, heldout_psnr_supersampled, init_model,
    train_with_eval,
};
use descsynth::nerf::{Preset, TrainOptions, TrainingView};
use descsynth::util::workloads::{room_views, RoomPath};
use std::time::Instant;

/// `n` views of the room along `path` (training scan of 20 views), at `w x h`.
fn views(n: usize, w: usize, h: usize, path: RoomPath) -> Vec<TrainingView> {
    room_views(path, n, 20, w, h).unwrap()
}

/// The held-out split of the harnesses: `NERF_SPLIT=test` for the test path, else the synthesis
/// test path.
fn heldout_split() -> RoomPath {
    match std::env::var("NERF_SPLIT").as_deref() {
        Ok("test") => RoomPath::Test,
        _ => RoomPath::Synthesis,
    }
}

/// Field evaluations per ray of a render.
fn per_ray(c: &descsynth::nerf::model::RenderCounts) -> String {
    let r = c.rays.max(1) as f64;
    format!(
        "{:.1} density and {:.1} colour samples per ray",
        c.density_samples as f64 / r,
        c.color_samples as f64 / r
    )
}

/// Renders `view`'s pose at 640x480 and prints the time and the field evaluations per ray.
fn time_big_render(model: &descsynth::nerf::NerfModel<f32>, view: &TrainingView) {
    let big = view.camera.scaled(640, 480);
    let t = Instant::now();
    let r = model.render(&big, &view.pose).unwrap();
    eprintln!(
        "640x480 render: {:.2} s, {}",
        t.elapsed().as_secs_f64(),
        per_ray(&r.counts)
    );
}

fn env<T: std::str::FromStr>(name: &str) -> Option<T> {
    std::env::var(name).ok().and_then(|v| v.parse().ok())
}

/// `*field = $name` when that variable is set and parses.
fn set<T: std::str::FromStr>(field: &mut T, name: &str) {
    if let Some(v) = env(name) {
        *field = v;
    }
}

/// Applies the `NERF_*` environment variables to the options.
fn options() -> TrainOptions {
    let preset: Preset = std::env::var("NERF_PRESET")
        .unwrap_or_else(|_| "laptop".into())
        .parse()
        .unwrap();
    let mut o = TrainOptions::preset(preset);
    o.progress = false;
    set(&mut o.field.grid.log2_table, "NERF_T");
    set(&mut o.field.grid.levels, "NERF_LEVELS");
    set(&mut o.field.grid.max_res, "NERF_MAXRES");
    set(&mut o.field.grid.min_res, "NERF_MINRES");
    set(&mut o.field.hidden, "NERF_HIDDEN");
    set(&mut o.rays_per_batch, "NERF_RAYS");
    set(&mut o.sampler.march_steps, "NERF_STEPS");
    set(&mut o.sampler.render_steps, "NERF_RENDER_STEPS");
    set(&mut o.sampler.depth_samples, "NERF_DSAMPLES");
    set(&mut o.sampler.depth_band_steps, "NERF_BAND");
    set(&mut o.occupancy_res, "NERF_OCC");
    set(&mut o.early_stop_eps, "NERF_EPS");
    set(&mut o.lr, "NERF_LR");
    set(&mut o.lr_final, "NERF_LR_FINAL");
    set(&mut o.depth_weight, "NERF_DW");
    set(&mut o.distortion_weight, "NERF_DIST");
    set(&mut o.iterations, "NERF_ITERS");
    if let Some(v) = env::<u32>("NERF_JITTER") {
        o.pixel_jitter = v == 1;
    }
    set(&mut o.eval_supersample, "NERF_EVAL_SS");
    set(&mut o.train_supersample, "NERF_TRAIN_SS");
    o
}

/// Pixel footprint at equal steps: trains with the `NERF_*` options (`NERF_JITTER=1` jitters the
/// training rays inside their pixels) for `NERF_ITERS` steps without a time budget (so the
/// figures compare at equal steps whatever the load), then renders the held-out views of both
/// splits with 1, 2 and 3 rays per pixel side (test path: 1 and 3) and prints their mean PSNR and render time:
/// `NERF_ITERS=1500 NERF_JITTER=1 cargo test --release --test nerf_tune footprint_compare --
/// --ignored --nocapture`
/// Seconds of one step's sampling + field forward / backward and of its table backward, and the
/// samples per ray of that step.
fn time_step(
    model: &descsynth::nerf::NerfModel<f32>,
    tv: &[TrainingView],
    opts: &TrainOptions,
    step: usize,
) -> (f64, f64, f64) {
    let rays = draw_rays(tv, opts.rays_per_batch, 0, step);
    let t = Instant::now();
    let g = batch_gradients(model, tv, &rays, opts, step).unwrap();
    let t_fwd_bwd = t.elapsed().as_secs_f64();
    let mut gt = vec![0.0f32; model.field().grid().table().len()];
    let t = Instant::now();
    model
        .field()
        .grid()
        .backward_table(&g.positions, &g.grad_enc, &mut gt, None);
    let t_table = t.elapsed().as_secs_f64();
    (t_fwd_bwd, t_table, g.samples as f64 / rays.len() as f64)
}

#[test]
#[ignore]
fn footprint_compare() {
    let train = views(20, 160, 120, RoomPath::Training);
    let mut opts = options();
    opts.time_budget_s = None;
    eprintln!(
        "pixel_jitter {}, {} iterations, {} rays per batch",
        opts.pixel_jitter, opts.iterations, opts.rays_per_batch
    );
    let t = Instant::now();
    let (model, report) = train_with_eval::<f32>(&train, &[], &opts).unwrap();
    eprintln!(
        "trained {} steps in {:.1} s ({:.0} rays/s, {:.1} samples/ray, batch PSNR {:.2})",
        report.iterations,
        t.elapsed().as_secs_f64(),
        report.rays_per_second,
        report.samples_per_ray,
        report.final_psnr
    );
    for split in [RoomPath::Synthesis, RoomPath::Test] {
        let test = views(5, 160, 120, split);
        let ks: &[usize] = if split == RoomPath::Synthesis {
            &[1, 2, 3]
        } else {
            &[1, 3]
        };
        for &k in ks {
            let t = Instant::now();
            let p = heldout_psnr_supersampled(&model, &test, k).unwrap();
            eprintln!(
                "jitter {} {split:?} supersample {k}: held-out {p:.2} dB ({:.2} s for 5 renders)",
                opts.pixel_jitter,
                t.elapsed().as_secs_f64()
            );
        }
    }
    if let Ok(dir) = std::env::var("NERF_SAVE") {
        model.save(std::path::Path::new(&dir)).unwrap();
    }
}

#[test]
#[ignore]
fn tune_room() {
    let train = views(20, 160, 120, RoomPath::Training);
    let test = views(5, 160, 120, heldout_split());
    let mut opts = options();
    let depth = env::<u32>("NERF_DEPTH").unwrap_or(1) == 1;
    let mut tv = train.clone();
    if !depth {
        opts.depth_weight = 0.0;
        opts.sampler.depth_samples = 0;
        tv.iter_mut().for_each(|v| v.depth = None);
    }
    opts.time_budget_s = Some(env("NERF_BUDGET_S").unwrap_or(60.0));
    opts.eval_every_s = Some(env("NERF_EVAL_S").unwrap_or(15.0));
    eprintln!("options: {opts:?}");

    // phase times of single steps on the fresh model
    let model = init_model::<f32>(&tv, &opts).unwrap();
    let (t_fwd_bwd, t_table, spr) = time_step(&model, &tv, &opts, 1);
    eprintln!(
        "fresh model, one step of {} rays: sampling + field fwd/bwd {t_fwd_bwd:.3} s, table backward {t_table:.3} s, {spr:.1} samples/ray",
        opts.rays_per_batch
    );

    let t = Instant::now();
    let (model, report) = train_with_eval::<f32>(&tv, &test, &opts).unwrap();
    let wall = t.elapsed().as_secs_f64();
    for h in &report.history {
        if let Some(p) = h.heldout_psnr {
            eprintln!(
                "  step {:5} at {:6.1} s: batch PSNR {:.2}, held-out PSNR {:.2}",
                h.step, h.seconds, h.psnr, p
            );
        }
    }
    eprintln!(
        "depth {depth}: {} steps in {:.1} s training ({wall:.1} s with evaluations), {:.0} rays/s, {:.1} samples/ray, occupied {:.3}",
        report.iterations,
        report.seconds,
        report.rays_per_second,
        report.samples_per_ray,
        report.occupied_fraction
    );
    let (t_fwd_bwd, t_table, spr) = time_step(&model, &tv, &opts, 99_999);
    eprintln!(
        "trained model, one step: sampling + field fwd/bwd {t_fwd_bwd:.3} s, table backward {t_table:.3} s, {spr:.1} samples/ray"
    );
    for split in [RoomPath::Synthesis, RoomPath::Test] {
        eprintln!(
            "final held-out PSNR on the {split:?} split: {:.2} dB",
            heldout_psnr(&model, &views(5, 160, 120, split)).unwrap()
        );
    }
    time_big_render(&model, &test[0]);
    if let Ok(dir) = std::env::var("NERF_SAVE") {
        let dir = std::path::PathBuf::from(dir);
        std::fs::create_dir_all(&dir).unwrap();
        model.save(&dir).unwrap();
        std::fs::write(
            dir.join("train_report.json"),
            serde_json::to_vec_pretty(&report).unwrap(),
        )
        .unwrap();
        for (i, t) in test.iter().enumerate() {
            let r = model.render(&t.camera, &t.pose).unwrap();
            let (w, h) = (t.camera.width as u32, t.camera.height as u32);
            let mut side = image::RgbImage::new(2 * w, h);
            for y in 0..h {
                for x in 0..w {
                    side.put_pixel(x, y, *r.image.get_pixel(x, y));
                    side.put_pixel(w + x, y, *t.image.get_pixel(x, y));
                }
            }
            side.save(dir.join(format!("heldout_{i}.png"))).unwrap();
        }
    }
}

/// Hash encoding alone, forward + backward (table and positions) as benches/nerf.rs measures it:
/// 16 levels, T = 2^19, F = 2, batch 2^16, f32, nerfstudio variant (what
/// benches/peer/nerf_hashgrid.py runs) and tcnn; median of `NERF_REPEATS` (5) after one warm-up.
/// Run interleaved with the peer:
/// `cargo test --release --test nerf_tune hashgrid_throughput -- --ignored --nocapture`
#[test]
#[ignore]
fn hashgrid_throughput() {
    use descsynth::nerf::hashgrid::HashVariant;
    use descsynth::util::workloads::HashGridWorkload;
    let repeats: usize = env("NERF_REPEATS").unwrap_or(5);
    for variant in [HashVariant::Nerfstudio, HashVariant::Tcnn] {
        let mut w = HashGridWorkload::new(variant).unwrap();
        let mut times = Vec::new();
        for i in 0..=repeats {
            w.grad_table.fill(0.0);
            let t = Instant::now();
            w.forward_backward();
            if i > 0 {
                times.push(t.elapsed().as_secs_f64());
            }
        }
        times.sort_by(|a, b| a.partial_cmp(b).unwrap());
        let med = times[times.len() / 2];
        eprintln!(
            "descsynth {variant:?} hash encoding fwd+bwd, batch 2^16, {} threads: median {:.1} ms, {:.3e} samples/s",
            rayon::current_num_threads(),
            med * 1e3,
            HashGridWorkload::POINTS as f64 / med
        );
    }
}

/// PSNR of `rgb` (`H x W x 3` in [0, 1]) against `truth` over the pixels where `mask` is true.
fn masked_psnr(rgb: &[f32], truth: &image::RgbImage, mask: &[bool]) -> (f64, usize) {
    let raw = truth.as_raw();
    let (mut se, mut n) = (0.0f64, 0usize);
    for (i, m) in mask.iter().enumerate() {
        if *m {
            for c in 0..3 {
                let d = rgb[3 * i + c] as f64 - raw[3 * i + c] as f64 / 255.0;
                se += d * d;
            }
            n += 1;
        }
    }
    (-10.0 * (se / (3 * n).max(1) as f64).max(1e-12).log10(), n)
}

/// The world point of every pixel of `view` from its true depth (row-major, NaN where none): the
/// library's `scene_coordinates`.
fn surface_points(view: &TrainingView) -> Vec<nalgebra::Vector3<f64>> {
    let (w, h) = (view.camera.width, view.camera.height);
    let depth = descsynth::io::image::DepthMap::new(w, h, view.depth.clone().unwrap()).unwrap();
    scene_coordinates(&depth, &view.camera, &view.pose.inverse()).unwrap()
}

/// Pixels of `view` whose surface point (from its true depth) some training view sees: it projects
/// inside that view and its depth agrees with the view's depth there within 2 %.
fn seen_mask(view: &TrainingView, train: &[TrainingView]) -> Vec<bool> {
    let points = surface_points(view);
    let mut mask = vec![false; points.len()];
    for (k, pw) in points.iter().enumerate() {
        if !pw.x.is_finite() {
            continue;
        }
        mask[k] = train.iter().any(|t| {
            let q = t.pose.transform_point(pw);
            let Some(uv) = t.camera.project(&q) else {
                return false;
            };
            // any of the 3x3 pixels around the projection (depth edges are not misses)
            let (u, v) = (uv.x.round() as i64, uv.y.round() as i64);
            let (tw, th) = (t.camera.width as i64, t.camera.height as i64);
            (-1..=1).any(|dy| {
                (-1..=1).any(|dx| {
                    let (uu, vv) = (u + dx, v + dy);
                    if uu < 0 || vv < 0 || uu >= tw || vv >= th {
                        return false;
                    }
                    let d = t.depth.as_ref().unwrap()[(vv * tw + uu) as usize] as f64;
                    d.is_finite() && (d - q.z).abs() < 0.02 * q.z
                })
            })
        });
    }
    mask
}

/// The held-out view re-projected from the training views with its true geometry: each pixel's
/// surface point (true depth) is projected into the training views by distance of camera centres,
/// and the first one that sees it (depth within 2 %) gives its colour by bilinear interpolation.
/// The PSNR of this image (on the pixels some view sees) measures what resampling 160x120 training
/// images costs with perfect geometry; returns the colours (`H x W x 3`) and the seen mask.
fn warp_from_training(view: &TrainingView, train: &[TrainingView]) -> (Vec<f32>, Vec<bool>) {
    let points = surface_points(view);
    let mut order: Vec<usize> = (0..train.len()).collect();
    order.sort_by(|a, b| {
        let da = (train[*a].pose.center() - view.pose.center()).norm();
        let db = (train[*b].pose.center() - view.pose.center()).norm();
        da.partial_cmp(&db).unwrap()
    });
    let mut rgb = vec![0.0f32; 3 * points.len()];
    let mut seen = vec![false; points.len()];
    for (k, pw) in points.iter().enumerate() {
        if !pw.x.is_finite() {
            continue;
        }
        for &j in &order {
            let t = &train[j];
            let q = t.pose.transform_point(pw);
            let Some(uv) = t.camera.project(&q) else {
                continue;
            };
            let (tw, th) = (t.camera.width, t.camera.height);
            if !(uv.x >= 0.0 && uv.y >= 0.0 && uv.x <= (tw - 1) as f64 && uv.y <= (th - 1) as f64) {
                continue;
            }
            let (u0, v0) = (uv.x.floor() as usize, uv.y.floor() as usize);
            let (u1, v1) = ((u0 + 1).min(tw - 1), (v0 + 1).min(th - 1));
            let td = t.depth.as_ref().unwrap();
            let near = [(u0, v0), (u1, v0), (u0, v1), (u1, v1)]
                .iter()
                .any(|(u, v)| {
                    let d = td[v * tw + u] as f64;
                    d.is_finite() && (d - q.z).abs() < 0.02 * q.z
                });
            if !near {
                continue;
            }
            let (fx, fy) = (uv.x - u0 as f64, uv.y - v0 as f64);
            let img = t.image.as_raw();
            for c in 0..3 {
                let g = |u: usize, v: usize| img[3 * (v * tw + u) + c] as f64 / 255.0;
                let val = (1.0 - fy) * ((1.0 - fx) * g(u0, v0) + fx * g(u1, v0))
                    + fy * ((1.0 - fx) * g(u0, v1) + fx * g(u1, v1));
                rgb[3 * k + c] = val as f32;
            }
            seen[k] = true;
            break;
        }
    }
    (rgb, seen)
}

/// Where the held-out error comes from, for a model trained by `tune_room` with `NERF_SAVE=DIR`
/// (or any `nerf train` output on the room at 160x120): held-out PSNR over the pixels some training
/// view sees and over the rest, the same for the RGB-D point re-projection renderer (the ceiling
/// without training), and the PSNR of the training views themselves rendered by the renderer, for
/// rendering march steps 256 / 512 / 1024:
/// `NERF_MODEL=DIR cargo test --release --test nerf_tune heldout_analysis -- --ignored --nocapture`
#[test]
#[ignore]
fn heldout_analysis() {
    use descsynth::nerf::NerfModel;
    use descsynth::pipeline::renderer::{PointSplatRenderer, SourceView, ViewRenderer};
    let dir = std::path::PathBuf::from(std::env::var("NERF_MODEL").expect("NERF_MODEL=DIR"));
    let mut model = NerfModel::<f32>::load(&dir).unwrap();
    let train = views(20, 160, 120, RoomPath::Training);
    let test = views(5, 160, 120, heldout_split());
    let src: Vec<SourceView> = train
        .iter()
        .map(|v| SourceView {
            color: v.image.clone(),
            depth: v.depth.clone().unwrap(),
            camera: v.camera,
            pose: v.pose,
        })
        .collect();
    let points = PointSplatRenderer::new(&src, 1);
    let base_steps = model.meta().sampler.march_steps;
    if let Some(v) = env::<usize>("NERF_RENDER_STEPS") {
        model.sampler_mut().render_steps = v;
    }
    for (i, t) in test.iter().enumerate() {
        let seen = seen_mask(t, &train);
        let unseen: Vec<bool> = seen.iter().map(|s| !s).collect();
        let all = vec![true; seen.len()];
        let r = model.render(&t.camera, &t.pose).unwrap();
        let p = points.render(&t.camera, &t.pose).unwrap();
        let prgb: Vec<f32> = p.color.as_raw().iter().map(|v| *v as f32 / 255.0).collect();
        if let Ok(out) = std::env::var("NERF_ANALYSIS_PNG") {
            // render | truth | unseen pixels in red, 3x nearest upscaling
            let (w, h) = (t.camera.width as u32, t.camera.height as u32);
            let mut img = image::RgbImage::new(9 * w, 3 * h);
            for y in 0..3 * h {
                for x in 0..9 * w {
                    let (px, py) = ((x / 3) % w, y / 3);
                    let k = (py * w + px) as usize;
                    let c = match x / (3 * w) {
                        0 => *r.image.get_pixel(px, py),
                        1 => *t.image.get_pixel(px, py),
                        _ if unseen[k] => image::Rgb([255, 0, 0]),
                        _ => *t.image.get_pixel(px, py),
                    };
                    img.put_pixel(x, y, c);
                }
            }
            img.save(format!("{out}_{i}.png")).unwrap();
        }
        let (a, _) = masked_psnr(&r.rgb, &t.image, &all);
        let (s, ns) = masked_psnr(&r.rgb, &t.image, &seen);
        let (u, nu) = masked_psnr(&r.rgb, &t.image, &unseen);
        let (wrgb, wseen) = warp_from_training(t, &train);
        let (wp, wn) = masked_psnr(&wrgb, &t.image, &wseen);
        let (np, _) = masked_psnr(&r.rgb, &t.image, &wseen);
        eprintln!(
            "test {i}: true-geometry bilinear re-projection {wp:.2} dB on {wn} px (nerf {np:.2} dB on the same pixels)"
        );
        let (pa, _) = masked_psnr(&prgb, &t.image, &all);
        let (ps, _) = masked_psnr(&prgb, &t.image, &seen);
        let (pu, _) = masked_psnr(&prgb, &t.image, &unseen);
        // depth error on seen pixels
        let td = t.depth.as_ref().unwrap();
        let mut derr = Vec::new();
        for k in 0..seen.len() {
            if seen[k] && r.depth[k].is_finite() {
                derr.push((r.depth[k] - td[k]).abs());
            }
        }
        derr.sort_by(|a, b| a.partial_cmp(b).unwrap());
        let med = derr.get(derr.len() / 2).copied().unwrap_or(f32::NAN);
        let p90 = derr.get(derr.len() * 9 / 10).copied().unwrap_or(f32::NAN);
        eprintln!(
            "test {i}: nerf {a:.2} dB (seen {s:.2} on {ns} px, unseen {u:.2} on {nu} px), points {pa:.2} (seen {ps:.2}, unseen {pu:.2}); nerf |depth error| on seen px median {:.1} mm, p90 {:.1} mm",
            med * 1e3,
            p90 * 1e3
        );
    }
    let every_4th: Vec<TrainingView> = train.iter().step_by(4).cloned().collect();
    for steps in [base_steps, 2 * base_steps, 4 * base_steps] {
        model.sampler_mut().render_steps = steps;
        let t0 = Instant::now();
        let tr = heldout_psnr(&model, &every_4th).unwrap();
        let te = heldout_psnr(&model, &test).unwrap();
        eprintln!(
            "render march steps {steps}: training views (every 4th) {tr:.2} dB, held-out {te:.2} dB ({:.1} s for 10 renders)",
            t0.elapsed().as_secs_f64()
        );
    }
}

/// Time of a 640x480 render of the first held-out view with the model in `NERF_MODEL`.
/// `NERF_MODEL=DIR cargo test --release --test nerf_tune render_speed -- --ignored --nocapture`
#[test]
#[ignore]
fn render_speed() {
    let Ok(dir) = std::env::var("NERF_MODEL") else {
        eprintln!("NERF_MODEL unset: skipped");
        return;
    };
    let model = descsynth::nerf::model::NerfModel::<f32>::load(std::path::Path::new(&dir)).unwrap();
    let test = views(5, 160, 120, heldout_split());
    for _ in 0..env("NERF_REPEATS").unwrap_or(2) {
        time_big_render(&model, &test[0]);
    }
}

/// RedKitchen held-out frames (400-490, every 10th) re-projected from the RGB-D points of the 8
/// training frames (every 50th of 0-399) at 640x480 with `PointSplatRenderer`: how much of each
/// held-out frame the training frames' geometry explains, without any learning (compare with
/// docs/results/nerf_redkitchen).
/// `DESCSYNTH_DATA=... cargo test --release --test nerf_tune redkitchen_points -- --ignored --nocapture`
#[test]
#[ignore]
fn redkitchen_points() {
    use descsynth::dataset::sevenscenes::{open_7scenes, SevenScenesOptions};
    use descsynth::pipeline::renderer::{PointSplatRenderer, SourceView, ViewRenderer};
    let Some(data) = common::data_root() else {
        return;
    };
    let root = data.join("7scenes_redkitchen");
    let ds = open_7scenes(&root, &SevenScenesOptions::default()).unwrap();
    let view = |n: usize| {
        let i = ds
            .index_of(&format!("seq-01/frame-{n:06}.color.jpg"))
            .unwrap();
        let f = ds.frame(i).unwrap();
        SourceView {
            color: ds.load_colour(i).unwrap(),
            depth: ds.load_depth(i).unwrap().into_metres(),
            camera: f.camera,
            pose: f.pose.inverse(),
        }
    };
    let train: Vec<SourceView> = (0..8).map(|k| view(50 * k)).collect();
    let points = PointSplatRenderer::new(&train, 1);
    for n in (400..500).step_by(10) {
        let t = view(n);
        let r = points.render(&t.camera, &t.pose).unwrap();
        let rgb: Vec<f32> = r.color.as_raw().iter().map(|v| *v as f32 / 255.0).collect();
        let covered: Vec<bool> = r.depth.iter().map(|d| d.is_finite() && *d > 0.0).collect();
        let (all, _) = masked_psnr(&rgb, &t.color, &vec![true; covered.len()]);
        let (cov, nc) = masked_psnr(&rgb, &t.color, &covered);
        eprintln!(
            "frame {n}: points {all:.2} dB, on the {:.0} % of pixels the training points cover {cov:.2} dB",
            100.0 * nc as f64 / covered.len() as f64
        );
    }
}
