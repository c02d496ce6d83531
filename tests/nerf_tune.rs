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

use descsynth::nerf::train::{batch_gradients, draw_rays, init_model, train_with_eval};
use descsynth::nerf::{Preset, TrainOptions, TrainingView};
use descsynth::scene::{test_path, training_path, Room};
use std::time::Instant;

fn views(n: usize, w: usize, h: usize, test: bool) -> Vec<TrainingView> {
    let room = Room::new(0);
    let camera = descsynth::scene::scene_camera(w, h).unwrap();
    let poses = if test {
        test_path(&room, n, n)
    } else {
        training_path(&room, n)
    };
    poses
        .into_iter()
        .map(|pose| {
            let (image, depth) = room.render(&camera, &pose);
            TrainingView {
                image,
                depth: Some(depth),
                camera,
                pose,
            }
        })
        .collect()
}

fn env<T: std::str::FromStr>(name: &str) -> Option<T> {
    std::env::var(name).ok().and_then(|v| v.parse().ok())
}

/// Applies the `NERF_*` environment variables to the options.
fn options() -> TrainOptions {
    let preset: Preset = std::env::var("NERF_PRESET")
        .unwrap_or_else(|_| "laptop".into())
        .parse()
        .unwrap();
    let mut o = TrainOptions::preset(preset);
    o.progress = false;
    if let Some(v) = env("NERF_T") {
        o.field.grid.log2_table = v;
    }
    if let Some(v) = env("NERF_LEVELS") {
        o.field.grid.levels = v;
    }
    if let Some(v) = env("NERF_MAXRES") {
        o.field.grid.max_res = v;
    }
    if let Some(v) = env("NERF_MINRES") {
        o.field.grid.min_res = v;
    }
    if let Some(v) = env("NERF_HIDDEN") {
        o.field.hidden = v;
    }
    if let Some(v) = env("NERF_RAYS") {
        o.rays_per_batch = v;
    }
    if let Some(v) = env("NERF_STEPS") {
        o.sampler.march_steps = v;
    }
    if let Some(v) = env("NERF_DSAMPLES") {
        o.sampler.depth_samples = v;
    }
    if let Some(v) = env("NERF_BAND") {
        o.sampler.depth_band_steps = v;
    }
    if let Some(v) = env("NERF_OCC") {
        o.occupancy_res = v;
    }
    if let Some(v) = env("NERF_EPS") {
        o.early_stop_eps = v;
    }
    if let Some(v) = env("NERF_LR") {
        o.lr = v;
    }
    if let Some(v) = env("NERF_LR_FINAL") {
        o.lr_final = v;
    }
    if let Some(v) = env("NERF_DW") {
        o.depth_weight = v;
    }
    if let Some(v) = env("NERF_ITERS") {
        o.iterations = v;
    }
    o
}

#[test]
#[ignore]
fn tune_room() {
    let train = views(20, 160, 120, false);
    let test = views(5, 160, 120, true);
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
    let rays = draw_rays(&tv, opts.rays_per_batch, 0, 1);
    let t = Instant::now();
    let g = batch_gradients(&model, &tv, &rays, &opts, 1).unwrap();
    let t_fwd_bwd = t.elapsed().as_secs_f64();
    let mut gt = vec![0.0f32; model.field.grid.table.len()];
    let t = Instant::now();
    model
        .field
        .grid
        .backward_table(&g.positions, &g.grad_enc, &mut gt, None);
    let t_table = t.elapsed().as_secs_f64();
    eprintln!(
        "fresh model, one step of {} rays: sampling + field fwd/bwd {:.3} s, table backward {:.3} s, {:.1} samples/ray",
        rays.len(),
        t_fwd_bwd,
        t_table,
        g.samples as f64 / rays.len() as f64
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
    let rays = draw_rays(&tv, opts.rays_per_batch, 0, 99_999);
    let t = Instant::now();
    let g = batch_gradients(&model, &tv, &rays, &opts, 99_999).unwrap();
    let t_fwd_bwd = t.elapsed().as_secs_f64();
    let t = Instant::now();
    model
        .field
        .grid
        .backward_table(&g.positions, &g.grad_enc, &mut gt, None);
    let t_table = t.elapsed().as_secs_f64();
    eprintln!(
        "trained model, one step: sampling + field fwd/bwd {:.3} s, table backward {:.3} s, {:.1} samples/ray",
        t_fwd_bwd,
        t_table,
        g.samples as f64 / rays.len() as f64
    );
    let big = test[0].camera.scaled(640, 480);
    let t = Instant::now();
    let _ = model.render(&big, &test[0].pose).unwrap();
    eprintln!("640x480 render: {:.2} s", t.elapsed().as_secs_f64());
    if let Ok(dir) = std::env::var("NERF_SAVE") {
        let dir = std::path::PathBuf::from(dir);
        std::fs::create_dir_all(&dir).unwrap();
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
    use descsynth::nerf::hashgrid::{HashGrid, HashGridConfig, HashVariant};
    use descsynth::util::rng::Rng;
    let n = 1 << 16;
    let repeats: usize = env("NERF_REPEATS").unwrap_or(5);
    for variant in [HashVariant::Nerfstudio, HashVariant::Tcnn] {
        let cfg = HashGridConfig {
            variant,
            levels: 16,
            min_res: 16.0,
            max_res: 2048.0,
            log2_table: 19,
            features: 2,
        };
        let mut rng = Rng::new(0);
        let grid = HashGrid::<f32>::new(cfg, 1e-4, &mut rng).unwrap();
        let pos: Vec<f32> = (0..3 * n).map(|_| rng.uniform() as f32).collect();
        let up: Vec<f32> = (0..n * 32).map(|_| rng.normal() as f32).collect();
        let mut enc = vec![0.0f32; n * 32];
        let mut gt = vec![0.0f32; grid.table.len()];
        let mut gp = vec![0.0f32; 3 * n];
        let mut times = Vec::new();
        for i in 0..=repeats {
            gt.iter_mut().for_each(|v| *v = 0.0);
            let t = Instant::now();
            grid.forward(&pos, &mut enc);
            grid.backward_table(&pos, &up, &mut gt, None);
            grid.backward_positions(&pos, &up, &mut gp);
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
            n as f64 / med
        );
    }
}
