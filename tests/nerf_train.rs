//! The NeRF trainer end to end on the procedural room: the float64 gradient of the full training
//! loss against central finite differences, bit-identical results for 1 and 2 threads, resume
//! equals an uninterrupted run, save / load, learning on a small scene, typed errors.
//!
//! The 5-minute PSNR target run is `cargo test --release --test nerf_train -- --ignored`.

mod common;

use descsynth::geometry::camera::Camera;
use descsynth::nerf::camera_opt::CameraOptConfig;
use descsynth::nerf::field::FieldConfig;
use descsynth::nerf::hashgrid::{HashGridConfig, HashVariant};
use descsynth::nerf::model::ModelParamsMut;
use descsynth::nerf::sh::ShConvention;
use descsynth::nerf::train::{
    batch_gradients, batch_gradients_with_samples, draw_batch_samples, draw_rays, init_model,
    train_with_report,
};
use descsynth::nerf::{NerfModel, Preset, TrainOptions, TrainingView};
use descsynth::util::workloads::{room_views, RoomPath};

/// `n` views of the room: the training scan, or with `test` the test path of a scan of `n_train`.
fn views(n: usize, w: usize, h: usize, test: bool) -> Vec<TrainingView> {
    let path = if test {
        RoomPath::Test
    } else {
        RoomPath::Training
    };
    room_views(path, n, n, w, h).unwrap()
}

fn tiny_options() -> TrainOptions {
    let mut o = TrainOptions::preset(Preset::Ci);
    o.field = FieldConfig {
        grid: HashGridConfig {
            variant: HashVariant::Tcnn,
            levels: 4,
            min_res: 4.0,
            max_res: 32.0,
            log2_table: 10,
            features: 2,
        },
        hidden: 8,
        geo_features: 3,
        appearance_dim: 2,
        num_images: 0,
        sh: ShConvention::Tcnn,
        sh_degree: 4,
        table_init: 0.3,
    };
    o.sampler.march_steps = 24;
    o.sampler.render_steps = 48;
    o.sampler.depth_samples = 4;
    o.occupancy_res = 8;
    o.rays_per_batch = 300;
    o.progress = false;
    o
}

#[test]
fn full_training_loss_gradient_matches_finite_differences_f64() {
    check_training_loss_gradient(1, false);
}

/// The same check when each supervised pixel is the mean of 2 x 2 sub-rays (the loss couples
/// the sub-rays through their mean colour).
#[test]
fn supersampled_training_loss_gradient_matches_finite_differences_f64() {
    check_training_loss_gradient(2, false);
}

/// The same check with a random background per supervised pixel (each pixel's colour is fixed
/// by its seeded stream, so the loss is a smooth function of the parameters for a given batch).
#[test]
fn random_background_training_loss_gradient_matches_finite_differences_f64() {
    check_training_loss_gradient(1, true);
    check_training_loss_gradient(2, true);
}

fn check_training_loss_gradient(train_supersample: usize, random_background: bool) {
    let vs = views(2, 16, 12, false);
    let mut opts = tiny_options();
    opts.rays_per_batch = 40;
    opts.distortion_weight = 0.01;
    opts.depth_weight = 0.1;
    opts.train_supersample = train_supersample;
    opts.random_background = random_background;
    let model = init_model::<f64>(&vs, &opts).unwrap();
    let rays = draw_rays(&vs, opts.rays_per_batch, opts.seed, 3);
    let g = batch_gradients(&model, &vs, &rays, &opts, 3).unwrap();
    assert!(g.samples > 100, "{} samples", g.samples);
    let mut gt = vec![0.0; model.field().grid().table().len()];
    model
        .field()
        .grid()
        .backward_table(&g.positions, &g.grad_enc, &mut gt, None);
    let loss = |m: &NerfModel<f64>| batch_gradients(m, &vs, &rays, &opts, 3).unwrap().loss;
    let check = |what: String, an: f64, nudge: &dyn Fn(ModelParamsMut<'_, f64>, f64)| {
        check_derivative(&what, an, &model, &loss, nudge)
    };
    // the largest table gradients (rows the batch touched) and a spread of MLP weights
    let mut idx: Vec<usize> = (0..gt.len()).collect();
    idx.sort_by(|a, b| gt[*b].abs().partial_cmp(&gt[*a].abs()).unwrap());
    for &i in idx.iter().take(12) {
        check(format!("table[{i}]"), gt[i], &|p, d| p.field.table[i] += d);
    }
    for l in 0..2 {
        for i in (0..model.field().density_mlp().weights()[l].len()).step_by(11) {
            let an = g.dense.density_mlp[l][i];
            check(format!("density_mlp.{l}[{i}]"), an, &|mut p, d| {
                p.field.density_mlp[l][i] += d
            });
        }
    }
    for l in 0..3 {
        for i in (0..model.field().color_mlp().weights()[l].len()).step_by(13) {
            let an = g.dense.color_mlp[l][i];
            check(format!("color_mlp.{l}[{i}]"), an, &|mut p, d| {
                p.field.color_mlp[l][i] += d
            });
        }
    }
    for i in 0..model.field().appearance().len() {
        let an = g.dense.appearance[i];
        check(format!("appearance[{i}]"), an, &|p, d| {
            p.field.appearance[i] += d
        });
    }
}

/// Checks the analytic derivative `an` of `loss` along the one parameter `nudge` moves (by its
/// second argument) against the central difference `(loss(p + h) - loss(p - h)) / 2h`, h = 1e-6.
fn check_derivative(
    what: &str,
    an: f64,
    model: &NerfModel<f64>,
    loss: &dyn Fn(&NerfModel<f64>) -> f64,
    nudge: &dyn Fn(ModelParamsMut<'_, f64>, f64),
) {
    let h = 1e-6;
    let (mut a, mut b) = (model.clone(), model.clone());
    nudge(a.params_mut(), h);
    nudge(b.params_mut(), -h);
    let fd = (loss(&a) - loss(&b)) / (2.0 * h);
    assert!(
        (fd - an).abs() <= 1e-5 * fd.abs().max(an.abs()) + 1e-9,
        "{what}: finite difference {fd} vs analytic {an}"
    );
}

/// The gradient of the full loss (photometric + depth + distortion + the pose regulariser) with
/// respect to the pose corrections (nerfacto's `SO3xR3` camera optimizer), against central
/// differences with the batch's samples held fixed (no gradient flows through sampling, as
/// upstream), at non-zero corrections above and below the exponential map's clamp.
#[test]
fn pose_correction_gradient_matches_finite_differences_f64() {
    let vs = views(2, 16, 12, false);
    let mut opts = tiny_options();
    opts.rays_per_batch = 40;
    opts.distortion_weight = 0.01;
    opts.depth_weight = 0.1;
    // early termination is a discrete choice of the densities: off, so the loss is smooth
    opts.early_stop_eps = 0.0;
    opts.camera_opt = CameraOptConfig::so3xr3();
    let mut model = init_model::<f64>(&vs, &opts).unwrap();
    assert_eq!(model.camera_adjust().len(), 12);
    // image 0 above the clamp (|w| = 0.037), image 1 below it (|w| = 0.0049)
    model.params_mut().camera_adjust.copy_from_slice(&[
        0.02, -0.01, 0.015, 0.02, -0.03, 0.01, -0.01, 0.005, 0.0, 0.003, 0.002, -0.003,
    ]);
    let rays = draw_rays(&vs, opts.rays_per_batch, opts.seed, 3);
    let samples = draw_batch_samples(&model, &vs, &rays, &opts, 3).unwrap();
    let g = batch_gradients_with_samples(&model, &samples, &opts);
    // the same bits as the fused path that draws and evaluates in one task
    let fused = batch_gradients(&model, &vs, &rays, &opts, 3).unwrap();
    assert_eq!(g.loss.to_bits(), fused.loss.to_bits());
    assert_eq!(g.camera, fused.camera);
    assert!(g.camera.iter().any(|v| v.abs() > 1e-4), "{:?}", g.camera);
    let loss = |m: &NerfModel<f64>| batch_gradients_with_samples(m, &samples, &opts).loss;
    for i in 0..12 {
        let what = format!("camera_adjust[{i}]");
        check_derivative(&what, g.camera[i], &model, &loss, &|p, d| {
            p.camera_adjust[i] += d
        });
    }
}

fn run_in_pool(threads: usize, vs: &[TrainingView], opts: &TrainOptions) -> NerfModel<f32> {
    common::with_threads(threads, || train_with_report::<f32>(vs, opts).unwrap().0)
}

fn same_bits(a: &NerfModel<f32>, b: &NerfModel<f32>) -> bool {
    let bits = |v: &[f32]| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
    bits(a.field().grid().table()) == bits(b.field().grid().table())
        && a.field().density_mlp().weights() == b.field().density_mlp().weights()
        && a.field().color_mlp().weights() == b.field().color_mlp().weights()
        && bits(a.field().appearance()) == bits(b.field().appearance())
        && bits(a.camera_adjust()) == bits(b.camera_adjust())
        && a.occupancy() == b.occupancy()
}

/// With the real-data parts on (appearance embedding, pose refinement, depth holes opened), runs
/// are bit-identical for 1 and 2 threads, the pose corrections move, and an interrupted run
/// resumes exactly from its checkpoint (which holds the embeddings, the corrections and their
/// Adam moments).
#[test]
fn real_data_parts_are_deterministic_and_resume_exactly() {
    let mut vs = views(3, 32, 24, false);
    // a depth hole over the right half of every view, where surfaces are then measured by no
    // depth pixel (as the border that the narrower depth camera misses)
    for v in vs.iter_mut() {
        let w = v.camera.width;
        if let Some(d) = v.depth.as_mut() {
            for (i, z) in d.iter_mut().enumerate() {
                if i % w >= w / 2 {
                    *z = 0.0;
                }
            }
        }
    }
    let mut opts = tiny_options();
    opts.iterations = 24;
    opts.occupancy_warmup = 8;
    opts.occupancy_every = 8;
    opts.camera_opt = CameraOptConfig::so3xr3();
    opts.occupancy_open_holes = true;
    // cells small enough that the surfaces only the right halves see are not dilated seeds
    opts.occupancy_res = 24;
    let masked = {
        let mut o = opts.clone();
        o.occupancy_open_holes = false;
        init_model::<f32>(&vs, &o).unwrap()
    };
    let opened = init_model::<f32>(&vs, &opts).unwrap();
    assert!(
        opened.occupancy().allowed_fraction() > masked.occupancy().allowed_fraction(),
        "{} vs {}",
        opened.occupancy().allowed_fraction(),
        masked.occupancy().allowed_fraction()
    );
    let a = run_in_pool(1, &vs, &opts);
    let b = run_in_pool(2, &vs, &opts);
    assert!(same_bits(&a, &b), "1 vs 2 threads differ");
    assert!(a.camera_adjust().iter().any(|v| *v != 0.0));
    assert!(a.field().appearance().len() == 3 * 2);

    let dir = std::env::temp_dir().join(format!("descsynth-nerf-resume-rd-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    let mut first = opts.clone();
    first.checkpoint = Some(dir.clone());
    first.checkpoint_every = 5;
    first.stop_at = Some(13);
    run_in_pool(2, &vs, &first);
    let mut second = first.clone();
    second.stop_at = None;
    second.resume = true;
    let resumed = run_in_pool(2, &vs, &second);
    assert!(same_bits(&a, &resumed), "resumed run differs");
    // a checkpoint of another configuration is refused, not silently mixed in
    let mut other = second.clone();
    other.camera_opt = CameraOptConfig::default();
    let e = train_with_report::<f32>(&vs, &other)
        .unwrap_err()
        .to_string();
    assert!(e.contains("different model configuration"), "{e}");
    // so is a checkpoint of other training views (once resumed in the old scene cube, each view
    // taking the embedding of the one it replaced)
    let mut moved = vs.clone();
    moved[1].pose.translation.x += 0.05;
    let e = train_with_report::<f32>(&moved, &second)
        .unwrap_err()
        .to_string();
    assert!(
        e.contains("checkpoint was made on other training views"),
        "{e}"
    );
    // save / load keeps the corrections, and the refined pose moves the camera by them
    resumed.save(&dir.join("model")).unwrap();
    let loaded = NerfModel::<f32>::load(&dir.join("model")).unwrap();
    assert!(same_bits(&resumed, &loaded));
    let refined = loaded.refined_pose(0, &vs[0].pose).unwrap();
    let shift = (refined.center() - vs[0].pose.center()).norm();
    let t = &loaded.camera_adjust()[0..3];
    let tn = ((t[0] * t[0] + t[1] * t[1] + t[2] * t[2]) as f64).sqrt();
    assert!((shift - tn).abs() < 1e-6, "{shift} vs {tn}");
    assert!(loaded.refined_pose(3, &vs[0].pose).is_none());
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn training_is_bit_identical_for_one_and_two_threads_and_resumes_exactly() {
    let vs = views(3, 32, 24, false);
    let mut opts = tiny_options();
    opts.iterations = 24;
    opts.occupancy_warmup = 8;
    opts.occupancy_every = 8;
    let a = run_in_pool(1, &vs, &opts);
    let b = run_in_pool(2, &vs, &opts);
    assert!(same_bits(&a, &b), "1 vs 2 threads differ");

    // sub-pixel jittered training rays: the offsets come from each ray's seeded stream, so the
    // run is bit-identical for 1 and 2 threads too, and it is not the centre-ray run
    let mut jit = opts.clone();
    jit.pixel_jitter = true;
    let ja = run_in_pool(1, &vs, &jit);
    let jb = run_in_pool(2, &vs, &jit);
    assert!(same_bits(&ja, &jb), "jittered: 1 vs 2 threads differ");
    assert!(!same_bits(&a, &ja), "pixel_jitter changed nothing");
    // random per-pixel backgrounds: drawn from each pixel's seeded stream, so bit-identical
    // for 1 and 2 threads, and not the fixed-background run
    let mut rbg = opts.clone();
    rbg.random_background = true;
    let ra = run_in_pool(1, &vs, &rbg);
    let rb = run_in_pool(2, &vs, &rbg);
    assert!(
        same_bits(&ra, &rb),
        "random background: 1 vs 2 threads differ"
    );
    assert!(!same_bits(&a, &ra), "random_background changed nothing");
    // one batch: same seed and step, same bits; the jitter moves the loss, not the batch's rays
    let m = init_model::<f32>(&vs, &jit).unwrap();
    let rays = draw_rays(&vs, jit.rays_per_batch, jit.seed, 5);
    let in_pool = |t: usize, o: &TrainOptions| {
        common::with_threads(t, || batch_gradients(&m, &vs, &rays, o, 5).unwrap())
    };
    let (g1, g2, g0) = (in_pool(1, &jit), in_pool(2, &jit), in_pool(2, &opts));
    assert_eq!(g1.loss.to_bits(), g2.loss.to_bits());
    assert_eq!(g1.positions, g2.positions);
    assert_eq!(g1.grad_enc, g2.grad_enc);
    assert_ne!(g1.loss.to_bits(), g0.loss.to_bits());
    // 3 x 3 rays per supervised pixel (chunks of 28 pixels): bit-identical for 1 and 2 threads,
    // nine times the samples of the centre rays' batch, and a different loss
    let mut sup = opts.clone();
    sup.train_supersample = 3;
    let (s1, s2) = (in_pool(1, &sup), in_pool(2, &sup));
    assert_eq!(s1.loss.to_bits(), s2.loss.to_bits());
    assert_eq!(s1.grad_enc, s2.grad_enc);
    assert!(
        s1.samples > 5 * g0.samples,
        "{} vs {}",
        s1.samples,
        g0.samples
    );
    assert_ne!(s1.loss.to_bits(), g0.loss.to_bits());
    let sa = run_in_pool(1, &vs, &sup);
    let sb = run_in_pool(2, &vs, &sup);
    assert!(same_bits(&sa, &sb), "supersampled: 1 vs 2 threads differ");
    let mut bad = opts.clone();
    bad.train_supersample = 0;
    assert!(init_model::<f32>(&vs, &bad).is_err());
    for (lr, lr_final) in [
        (0.0, 1e-3),
        (1e-2, f64::NAN),
        (-1e-2, 1e-3),
        (1e-2, f64::INFINITY),
    ] {
        let mut bad = opts.clone();
        (bad.lr, bad.lr_final) = (lr, lr_final);
        let e = init_model::<f32>(&vs, &bad).err().map(|e| e.to_string());
        assert!(
            e.as_deref()
                .is_some_and(|e| e.contains("learning rates must be finite and positive")),
            "lr {lr}, lr_final {lr_final}: {e:?}"
        );
    }

    let dir = std::env::temp_dir().join(format!("descsynth-nerf-resume-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    let mut first = opts.clone();
    first.checkpoint = Some(dir.clone());
    first.checkpoint_every = 5;
    first.stop_at = Some(13);
    let partial = run_in_pool(2, &vs, &first);
    assert_eq!(partial.meta().step, 13);
    let mut second = first.clone();
    second.stop_at = None;
    second.resume = true;
    let resumed = run_in_pool(2, &vs, &second);
    assert_eq!(resumed.meta().step, 24);
    assert!(
        same_bits(&a, &resumed),
        "resumed run differs from the uninterrupted one"
    );

    // save / load round trip renders the same image
    resumed.save(&dir.join("model")).unwrap();
    let loaded = NerfModel::<f32>::load(&dir.join("model")).unwrap();
    assert!(same_bits(&resumed, &loaded));
    let cam = vs[0].camera;
    let r1 = resumed.render(&cam, &vs[0].pose).unwrap();
    let r2 = loaded.render(&cam, &vs[0].pose).unwrap();
    assert_eq!(r1.image, r2.image);
    // corrupt model files are typed errors, not panics
    std::fs::write(dir.join("model/model.json"), b"{not json").unwrap();
    assert!(NerfModel::<f32>::load(&dir.join("model")).is_err());
    let _ = std::fs::remove_dir_all(&dir);
}

/// The crate's PSNR ([`descsynth::nerf::eval::psnr`]) of a render against a frame.
fn psnr(a: &[f32], b: &image::RgbImage) -> f64 {
    descsynth::nerf::eval::psnr(a, b, None).unwrap()
}

#[test]
fn learns_the_room_from_a_few_views() {
    let train = views(6, 40, 30, false);
    let test = views(2, 40, 30, true);
    let mut opts = TrainOptions::preset(Preset::Ci);
    opts.iterations = 80;
    opts.rays_per_batch = 512;
    opts.progress = false;
    let before = init_model::<f32>(&train, &opts).unwrap();
    let (model, report) = train_with_report::<f32>(&train, &opts).unwrap();
    let p0 = psnr(
        &before.render(&test[0].camera, &test[0].pose).unwrap().rgb,
        &test[0].image,
    );
    let mut ps = Vec::new();
    for t in &test {
        let r = model.render(&t.camera, &t.pose).unwrap();
        // the counts of field evaluations: one ray per pixel, colour only for weighted samples
        assert_eq!(r.counts.rays, 40 * 30);
        assert!(r.counts.density_samples > r.counts.rays, "{:?}", r.counts);
        assert!(r.counts.color_samples <= r.counts.density_samples);
        ps.push(psnr(&r.rgb, &t.image));
    }
    eprintln!(
        "held-out PSNR {ps:?} (untrained {p0:.2}); train PSNR {:.2}, {:.0} rays/s, {:.1} samples/ray",
        report.final_psnr, report.rays_per_second, report.samples_per_ray
    );
    assert!(ps.iter().all(|p| *p > p0 + 2.0), "{ps:?} vs untrained {p0}");
    assert_eq!(report.history.len(), 8);
}

#[test]
fn bad_input_is_a_typed_error() {
    let opts = tiny_options();
    assert!(train_with_report::<f32>(&[], &opts).is_err());
    let mut vs = views(1, 16, 12, false);
    vs[0].depth = Some(vec![1.0; 5]);
    let e = train_with_report::<f32>(&vs, &opts)
        .unwrap_err()
        .to_string();
    assert!(e.contains("depth has 5 values"), "{e}");
    let mut vs = views(1, 16, 12, false);
    vs[0].camera = Camera::pinhole(20, 12, 10.0, 10.0, 8.0, 6.0).unwrap();
    assert!(train_with_report::<f32>(&vs, &opts).is_err());
    // poses with NaN or non-orthonormal rotations
    let mut vs = views(2, 16, 12, false);
    vs[1].pose.rotation[(0, 1)] = f64::NAN;
    let e = train_with_report::<f32>(&vs, &opts)
        .unwrap_err()
        .to_string();
    assert!(e.contains("view 1") && e.contains("rotation"), "{e}");
    let mut vs = views(2, 16, 12, false);
    vs[0].pose.rotation *= 1.1;
    let e = train_with_report::<f32>(&vs, &opts)
        .unwrap_err()
        .to_string();
    assert!(e.contains("view 0") && e.contains("orthonormal"), "{e}");
    // depth maps without a single valid value: a clear error, not a silently depth-free run
    let mut vs = views(2, 16, 12, false);
    for v in vs.iter_mut() {
        v.depth = Some(vec![0.0; 16 * 12]);
    }
    let e = train_with_report::<f32>(&vs, &opts)
        .unwrap_err()
        .to_string();
    assert!(e.contains("no valid depth"), "{e}");
    // frames without depth next to frames with depth train (depth supervises where it exists)
    let mut vs = views(2, 16, 12, false);
    vs[1].depth = None;
    let mut o = opts.clone();
    o.iterations = 3;
    assert!(train_with_report::<f32>(&vs, &o).is_ok());
}

/// The target: 20 views at 160x120 of the room, depth supervision, held-out PSNR after
/// about 5 minutes on 2 cores. Run with `cargo test --release --test nerf_train -- --ignored --nocapture`.
#[test]
#[ignore]
fn five_minute_room_target() {
    let train = views(20, 160, 120, false);
    // held out: the synthesis test path (halfway between consecutive training poses, where the
    // pipeline renders); the test path (further out, higher) is reported at the end
    let test = room_views(RoomPath::Synthesis, 5, 20, 160, 120).unwrap();
    let offset = room_views(RoomPath::Test, 5, 20, 160, 120).unwrap();
    for depth in [true, false] {
        let mut opts = TrainOptions::preset(Preset::Laptop);
        // NERF_BUDGET_S overrides the 300 s budget (wall time per run)
        let budget = std::env::var("NERF_BUDGET_S")
            .ok()
            .and_then(|v| v.parse().ok())
            .unwrap_or(300.0);
        opts.time_budget_s = Some(budget);
        opts.iterations = 3000;
        if !depth {
            opts.depth_weight = 0.0;
            opts.sampler.depth_samples = 0;
        }
        let mut tv = train.clone();
        if !depth {
            tv.iter_mut().for_each(|v| v.depth = None);
        }
        opts.eval_every_s = Some(30.0);
        let (model, report) = descsynth::nerf::train_with_eval::<f32>(&tv, &test, &opts).unwrap();
        for h in report.history.iter().filter(|h| h.heldout_psnr.is_some()) {
            eprintln!(
                "  step {} at {:.0} s: held-out PSNR {:.2}",
                h.step,
                h.seconds,
                h.heldout_psnr.unwrap_or(f64::NAN)
            );
        }
        let t_render = std::time::Instant::now();
        let big = test[0].camera.scaled(640, 480);
        let _ = model.render(&big, &test[0].pose).unwrap();
        eprintln!("640x480 render: {:.2} s", t_render.elapsed().as_secs_f64());
        for h in report.history.iter().step_by(10) {
            eprintln!(
                "  step {} at {:.0} s: training PSNR {:.2}",
                h.step, h.seconds, h.psnr
            );
        }
        let ps: Vec<f64> = test
            .iter()
            .map(|t| psnr(&model.render(&t.camera, &t.pose).unwrap().rgb, &t.image))
            .collect();
        let po: Vec<f64> = offset
            .iter()
            .map(|t| psnr(&model.render(&t.camera, &t.pose).unwrap().rgb, &t.image))
            .collect();
        eprintln!(
            "depth {depth}: {:.0} s, {:.0} rays/s, held-out PSNR mean {:.2} {ps:?} (synthesis path), {:.2} {po:?} (test path)",
            report.seconds,
            report.rays_per_second,
            ps.iter().sum::<f64>() / ps.len() as f64,
            po.iter().sum::<f64>() / po.len() as f64
        );
    }
}

/// Novel-view appearance: `nearest` takes the nearest training view's embedding, `blend` mixes the
/// two nearest with linear-interpolation weights (the training view's own embedding at its pose,
/// the mean of the two halfway between them), `mean` leaves the mean to the field.
#[test]
fn novel_view_appearance_nearest_and_blend() {
    use descsynth::geometry::pose::CamFromWorld;
    use descsynth::geometry::slerp::slerp;
    use descsynth::nerf::model::NovelAppearance;
    let vs = views(3, 16, 12, false);
    let mut opts = tiny_options();
    opts.field.appearance_dim = 2;
    let mut model = init_model::<f64>(&vs, &opts).unwrap();
    let emb = |i: usize| model_embedding(&model, i);
    let e: Vec<Vec<f64>> = (0..3).map(emb).collect();
    assert_ne!(e[0], e[1]);
    // halfway between views 0 and 1 (centre and rotation): their embeddings weigh one half each,
    // provided no third view is nearer (the room's scan moves monotonically)
    let (p0, p1) = (vs[0].pose, vs[1].pose);
    let q = slerp(&p0.quat(), &p1.quat(), 0.5);
    let c = (p0.center() + p1.center()) * 0.5;
    let mid = CamFromWorld::from_quat(&q, -(q.to_rotation_matrix() * c));
    for (mode, at0, at_mid) in [
        (NovelAppearance::Nearest, e[0].clone(), None),
        (
            NovelAppearance::Blend,
            e[0].clone(),
            Some([(e[0][0] + e[1][0]) / 2.0, (e[0][1] + e[1][1]) / 2.0]),
        ),
    ] {
        model.set_novel_appearance(mode);
        let got0 = model.novel_appearance_for(&p0).unwrap();
        for k in 0..2 {
            assert!((got0[k] - at0[k]).abs() < 1e-12, "{mode:?} at view 0");
        }
        let gm = model.novel_appearance_for(&mid).unwrap();
        match at_mid {
            None => assert!(gm == e[0] || gm == e[1], "{mode:?}: {gm:?}"),
            Some(want) => {
                for k in 0..2 {
                    assert!((gm[k] - want[k]).abs() < 1e-9, "{gm:?} vs {want:?}");
                }
            }
        }
    }
    model.set_novel_appearance(NovelAppearance::Mean);
    assert!(model.novel_appearance_for(&p0).is_none());
}

fn model_embedding(model: &NerfModel<f64>, i: usize) -> Vec<f64> {
    let ad = model.field().config().appearance_dim;
    model.field().appearance()[i * ad..(i + 1) * ad].to_vec()
}

/// `mean_render_background`: renders after training get the training pixels' mean colour as
/// background; without it the fixed background stays.
#[test]
fn mean_render_background_is_the_training_pixels_mean_colour() {
    let vs = views(3, 16, 12, false);
    let mut opts = tiny_options();
    let fixed = init_model::<f64>(&vs, &opts).unwrap();
    assert_eq!(fixed.meta().background, opts.background);
    opts.mean_render_background = true;
    let model = init_model::<f64>(&vs, &opts).unwrap();
    let mut want = [0.0f64; 3];
    let mut n = 0.0;
    for v in &vs {
        for p in v.image.pixels() {
            for (w, &c) in want.iter_mut().zip(&p.0) {
                *w += c as f64 / 255.0;
            }
            n += 1.0;
        }
    }
    for (&got, w) in model.meta().background.iter().zip(want) {
        assert!((got - w / n).abs() < 1e-12, "{got} vs {}", w / n);
        assert!(got > 0.05, "the room is not black: {got}");
    }
}
