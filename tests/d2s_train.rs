//! D2S training on synthetic data generated here: random 3D points, a distinct random unit
//! descriptor per point (plus noise in each image), several pinhole images seeing subsets of the
//! points from known poses. Checks that training lowers the coordinate error, that the on-disk
//! format round-trips, that resume is bit-identical, and that results do not depend on the thread
//! count.

mod common;

use descsynth::d2s::train::{
    batch_gradients, descriptors_dn, image_at, image_gradients, images_at, initial_model,
    label_mean, lr_at, noisy_descriptors_dn, train_step, train_step_batch, TrainState,
};
use descsynth::d2s::{
    median_coordinate_error, train, train_until, D2s, D2sConfig, MappingInit, OutputInit, Preset,
    TrainConfig, TrainingImage, TrainingSet,
};
use descsynth::geometry::pose::CamFromWorld;
use descsynth::geometry::quaternion::Quat;
use descsynth::nn::optim::Adam;
use descsynth::nn::optim::StepLr;
use descsynth::util::rng::Rng;
use nalgebra::Vector3;
use ndarray::Array2;

const D: usize = 16;

/// `num_points` points in [-1, 1]^3, `num_images` cameras 4 m away looking at the origin with
/// small rotations, each seeing `per_image` random points; 20% of each image's keypoints are left
/// unlabelled (NaN label), as keypoints without depth would be.
fn synthetic_set(seed: u64, num_points: usize, num_images: usize, per_image: usize) -> TrainingSet {
    let mut rng = Rng::new(seed);
    let points: Vec<[f64; 3]> = (0..num_points)
        .map(|_| [0; 3].map(|_| rng.uniform_range(-1.0, 1.0)))
        .collect();
    let descs: Vec<Vec<f64>> = (0..num_points)
        .map(|_| {
            let v: Vec<f64> = (0..D).map(|_| rng.normal()).collect();
            let n = v.iter().map(|x| x * x).sum::<f64>().sqrt();
            v.into_iter().map(|x| x / n).collect()
        })
        .collect();
    let (fx, fy, cx, cy) = (200.0, 200.0, 160.0, 120.0);
    let mut images = Vec::new();
    for im in 0..num_images {
        let q = Quat::new(
            1.0,
            rng.uniform_range(-0.1, 0.1),
            rng.uniform_range(-0.1, 0.1),
            rng.uniform_range(-0.1, 0.1),
        )
        .normalized()
        .unwrap();
        let pose = CamFromWorld::from_quat(
            &q,
            Vector3::new(
                rng.uniform_range(-0.3, 0.3),
                rng.uniform_range(-0.3, 0.3),
                4.0,
            ),
        );
        let mut ids: Vec<usize> = (0..num_points).collect();
        rng.shuffle(&mut ids);
        ids.truncate(per_image);
        let mut kps = Vec::new();
        let mut labels = Vec::new();
        let mut desc = Array2::<f32>::zeros((per_image, D));
        for (k, &i) in ids.iter().enumerate() {
            let c = pose.transform_point(&Vector3::from(points[i]));
            kps.push([fx * c.x / c.z + cx, fy * c.y / c.z + cy]);
            labels.push(if k % 5 == 4 { [f64::NAN; 3] } else { points[i] });
            let noisy: Vec<f64> = descs[i].iter().map(|&x| x + 0.02 * rng.normal()).collect();
            let n = noisy.iter().map(|x| x * x).sum::<f64>().sqrt();
            for (j, v) in noisy.iter().enumerate() {
                desc[[k, j]] = (v / n) as f32;
            }
        }
        images.push(
            TrainingImage::from_labels(
                &format!("img{im:03}"),
                kps,
                desc,
                labels,
                [fx, fy, cx, cy, 320.0, 240.0],
                pose,
            )
            .unwrap(),
        );
    }
    TrainingSet::new(images).unwrap()
}

/// Upstream's initialisation and schedule at a small budget (the figures of these tests were
/// measured with it; the room tests in `d2s_room.rs` cover the CPU-budget recipe).
fn small_config(iterations: u64) -> TrainConfig {
    TrainConfig {
        iterations,
        checkpoint_every: 10,
        num_layers: 1,
        seed: 5,
        lr_halvings: 7,
        lr_hold: 0.0,
        output_init: OutputInit::Torch,
        mapping_init: MappingInit::Torch,
        ..Preset::Ci.config()
    }
}

/// [`small_config`] with the reprojection term switched on after the fraction `start_apply` of
/// the run.
fn reprojecting_config(iterations: u64, start_apply: f64) -> TrainConfig {
    TrainConfig {
        reprojection: descsynth::d2s::ReprojectionConfig {
            start_apply,
            ..Default::default()
        },
        ..small_config(iterations)
    }
}

#[test]
fn recipe_initialisation_and_schedule() {
    let set = synthetic_set(6, 30, 4, 10);
    let mc = D2sConfig {
        descriptor_dim: D,
        num_layers: 1,
        num_heads: 4,
    };
    let cfg = Preset::Ci.config();
    assert_eq!(
        (cfg.output_init, cfg.mapping_init, cfg.lr_halvings),
        (OutputInit::LabelMean, MappingInit::HeNormal, 3)
    );
    let paper = Preset::Paper.config();
    assert_eq!(
        (
            paper.output_init,
            paper.mapping_init,
            paper.lr_halvings,
            paper.lr_hold
        ),
        (OutputInit::Torch, MappingInit::Torch, 7, 0.0)
    );
    let m = initial_model::<f64>(&cfg, mc, &set).unwrap();
    let again = initial_model::<f64>(&cfg, mc, &set).unwrap();
    assert_eq!(m.params(), again.params(), "deterministic for a seed");
    let torch = D2s::<f64>::new_random(mc, cfg.seed).unwrap();
    let mean = label_mean(&set).unwrap();
    for (id, name) in m.params().names().iter().enumerate() {
        let (v, t) = (m.params().value(id), torch.params().value(id));
        if !name.starts_with("mapping.") {
            assert_eq!(v, t, "{name}: the GNN keeps torch's initialisation");
        } else if name.ends_with(".weight") {
            let fan_in = v.shape()[1] as f64;
            let var = v.iter().map(|x| x * x).sum::<f64>() / v.len() as f64;
            let rel = (var * fan_in / 2.0 - 1.0).abs();
            assert!(rel < 0.2, "{name}: variance {var} vs 2/fan_in (rel {rel})");
        } else if name == "mapping.8.bias" {
            for k in 0..3 {
                assert!((v[[k]] - mean[k]).abs() < 1e-12, "{name}[{k}]");
            }
            assert_eq!(v[[3]], 0.0);
        } else {
            assert!(v.iter().all(|&x| x == 0.0), "{name}: zero biases");
        }
    }
    // the mean is over labelled keypoints only
    let n: usize = set.images.iter().map(|i| i.num_labelled()).sum();
    let mut sum = [0.0; 3];
    for img in &set.images {
        for (p, &v) in img.points3d.iter().zip(&img.valid) {
            if v {
                (0..3).for_each(|k| sum[k] += p[k]);
            }
        }
    }
    assert!((0..3).all(|k| (sum[k] / n as f64 - mean[k]).abs() < 1e-12));
    // schedule: hold 0 is upstream's StepLr::evenly; hold 0.5 keeps the base rate for half
    let up = TrainConfig {
        lr_hold: 0.0,
        lr_halvings: 7,
        iterations: 700,
        ..cfg
    };
    let step = StepLr::evenly(up.lr, 0.5, 7, 700);
    assert!((0..700).all(|it| lr_at(&up, it) == step.lr(it)));
    let rec = TrainConfig {
        iterations: 300,
        ..cfg
    };
    assert_eq!(lr_at(&rec, 0), 5e-4);
    assert_eq!(lr_at(&rec, 149), 5e-4);
    assert_eq!(lr_at(&rec, 150), 5e-4);
    assert_eq!(lr_at(&rec, 200), 2.5e-4);
    assert_eq!(lr_at(&rec, 299), 1.25e-4);
    // bad hold fraction: a typed error, no panic
    let bad = TrainConfig {
        lr_hold: 1.5,
        ..small_config(2)
    };
    assert!(train::<f32>(&set, &tmpdir("badhold"), &bad, false).is_err());
}

fn tmpdir(tag: &str) -> std::path::PathBuf {
    common::tmp_dir(&format!("d2s-{tag}"))
}

#[test]
fn format_round_trips_and_rejects_bad_input() {
    let set = synthetic_set(1, 20, 3, 10);
    let dir = tmpdir("format");
    set.write(&dir).unwrap();
    let back = TrainingSet::read(&dir).unwrap();
    assert_eq!(back.images.len(), 3);
    for (a, b) in set.images.iter().zip(&back.images) {
        assert_eq!(a.descriptors, b.descriptors);
        assert_eq!(a.valid, b.valid);
        assert_eq!(a.keypoints, b.keypoints);
        assert_eq!(a.num_labelled(), 8);
        for (p, q) in a.points3d.iter().zip(&b.points3d) {
            for k in 0..3 {
                assert!(p[k] == q[k] || (p[k].is_nan() && q[k].is_nan()));
            }
        }
        assert!((a.pose.rotation - b.pose.rotation).abs().max() < 1e-12);
    }
    // corrupt file: one clear error naming it
    std::fs::write(dir.join("images/000001.npz"), b"not a zip").unwrap();
    let e = TrainingSet::read(&dir).unwrap_err().to_string();
    assert!(e.contains("000001.npz"), "{e}");
    assert!(TrainingSet::read(&dir.join("missing")).is_err());
    // label / keypoint count mismatch and NaN descriptors
    let img = &set.images[0];
    let mut labels = img.points3d.clone();
    labels.pop();
    assert!(TrainingImage::from_labels(
        "x",
        img.keypoints.clone(),
        img.descriptors.clone(),
        labels,
        img.camera,
        img.pose
    )
    .is_err());
    let mut bad = img.descriptors.clone();
    bad[[0, 0]] = f32::NAN;
    assert!(TrainingImage::from_labels(
        "x",
        img.keypoints.clone(),
        bad,
        img.points3d.clone(),
        img.camera,
        img.pose
    )
    .is_err());
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn training_lowers_the_coordinate_error() {
    let set = synthetic_set(2, 40, 8, 16);
    let cfg = TrainConfig {
        lr: 2e-3,
        ..small_config(200)
    };
    let init = D2s::<f32>::new_random(
        D2sConfig {
            descriptor_dim: D,
            num_layers: cfg.num_layers,
            num_heads: cfg.num_heads,
        },
        cfg.seed,
    )
    .unwrap();
    let before = median_coordinate_error(&init, &set).unwrap();
    let dir = tmpdir("train");
    let (model, report) = train::<f32>(&set, &dir, &cfg, false).unwrap();
    let after = median_coordinate_error(&model, &set).unwrap();
    eprintln!("median coordinate error: before {before:.4}, after {after:.4}");
    // points are uniform in [-1, 1]^3 (median norm ~0.96) and the untrained net predicts ~0
    assert!(before > 0.7, "before {before}");
    // measured: see docs/components/d2s.md; the bound leaves a wide margin
    assert!(after < 0.25 * before, "after {after} vs before {before}");
    assert_eq!(report.iterations, 200);
    assert!(report.loss_curve.last().unwrap().coord < report.loss_curve[0].coord);
    // the reprojection term is active in the last 20% of the run
    assert!(report.loss_curve.last().unwrap().reprojection > 0.0);
    assert!(dir.join("model.npz").exists() && dir.join("report.json").exists());
    let loaded = D2s::<f32>::load(&dir.join("model.npz"), 4).unwrap();
    assert_eq!(loaded.params(), model.params());

    // the CLI: localise the training images with the trained model (PnP-RANSAC, 12 px); after
    // 200 iterations the reliabilities are still low (the reliability head trains slowly), so the
    // r >= 0.6 filter is lowered to 0 here
    let data = dir.join("data");
    set.write(&data).unwrap();
    let localize = |out: &str, extra: &[&str]| {
        let mut cmd = common::descsynth();
        cmd.args(["--quiet", "d2s", "localize", "--model"])
            .arg(dir.join("model.npz"))
            .arg("--data")
            .arg(&data)
            .arg("--out")
            .arg(dir.join(out))
            .args(["--min-reliability", "0"])
            .args(extra);
        cmd
    };
    common::run_ok(&mut localize("loc", &[]));
    let summary: serde_json::Value =
        serde_json::from_slice(&std::fs::read(dir.join("loc/summary.json")).unwrap()).unwrap();
    eprintln!("localisation summary: {summary}");
    let poses = std::fs::read_to_string(dir.join("loc/poses.txt")).unwrap();
    assert_eq!(
        poses.lines().count(),
        set.images.len(),
        "every image localised"
    );
    assert!(dir.join("loc/cdf.png").exists() && dir.join("loc/errors.csv").exists());
    let errors = std::fs::read_to_string(dir.join("loc/errors.csv")).unwrap();
    let mut centre: Vec<f64> = errors
        .lines()
        .skip(1)
        .filter_map(|l| l.split(',').nth(1).and_then(|v| v.parse().ok()))
        .collect();
    centre.sort_by(|a, b| a.total_cmp(b));
    eprintln!("centre errors (cm): {centre:?}");
    // ~3 cm scene-coordinate error seen from 4 m: the pose is good to a few cm
    assert!(centre[centre.len() / 2] < 15.0, "{centre:?}");
    // the head count is not in the state dict: one that differs from the report.json beside the
    // model is refused (it gave wrong poses without an error), the recorded one is accepted
    let heads = |h: &str| localize("loc_heads", &["--heads", h]).output().unwrap();
    let wrong = heads("2");
    let err = String::from_utf8_lossy(&wrong.stderr);
    assert!(!wrong.status.success());
    assert!(
        err.contains("--heads 2") && err.contains("trained with 4 attention heads"),
        "{err}"
    );
    assert!(heads("4").status.success());
    // the CLI trainer runs, writes its outputs, and refuses missing data with one error line
    common::run_ok(
        common::descsynth()
            .args(["--quiet", "d2s", "train", "--iterations", "2"])
            .args(["--layers", "1", "--data"])
            .arg(&data)
            .arg("--out")
            .arg(dir.join("cli")),
    );
    assert!(dir.join("cli/model.npz").exists() && dir.join("cli/checkpoint.npz").exists());
    let err = common::run_fails(
        common::descsynth()
            .args(["d2s", "train", "--data", "/nonexistent", "--out"])
            .arg(dir.join("bad")),
    );
    assert!(err.contains("/nonexistent"), "{err}");
    // a refused option is named by its flag before any data is read
    for (flag, message) in [
        ("--lr=0", "--lr 0 is not a positive number"),
        ("--batch=0", "--batch 0 is not at least 1"),
        (
            "--descriptor-noise=-1",
            "--descriptor-noise -1 is not a number >= 0",
        ),
        (
            "--weight-average=1",
            "--weight-average 1 is not 0 or a decay in (0, 1)",
        ),
        ("--lr-hold=1", "--lr-hold 1 is not a fraction in [0, 1)"),
        ("--iterations=0", "--iterations 0 is not at least 1"),
    ] {
        let err = common::run_fails(
            common::descsynth()
                .args(["d2s", "train", "--data", "/nonexistent", flag, "--out"])
                .arg(dir.join("bad")),
        );
        assert!(
            err.contains(message) && !err.contains("/nonexistent"),
            "{flag}: {err}"
        );
    }
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn resume_is_bit_identical() {
    let set = synthetic_set(3, 20, 4, 12);
    let cfg = reprojecting_config(20, 0.5);
    let a = tmpdir("resume-a");
    let (full, _) = train::<f64>(&set, &a, &cfg, false).unwrap();
    let b = tmpdir("resume-b");
    let (half, rep) = train_until::<f64>(&set, &b, &cfg, false, 10).unwrap();
    assert_eq!(rep.iterations, 10);
    assert_ne!(half.params(), full.params());
    let (resumed, rep2) = train::<f64>(&set, &b, &cfg, true).unwrap();
    assert_eq!(rep2.start_iteration, 10);
    for id in 0..full.params().len() {
        let (x, y) = (full.params().value(id), resumed.params().value(id));
        assert!(
            x.iter()
                .zip(y.iter())
                .all(|(p, q)| p.to_bits() == q.to_bits()),
            "{}",
            full.params().name(id)
        );
    }
    // a checkpoint from another configuration is refused
    let other = TrainConfig { seed: 99, ..cfg };
    assert!(train::<f64>(&set, &b, &other, true).is_err());
    // and one of another training set with the same descriptor size, naming the reason
    let c = tmpdir("resume-c");
    train_until::<f64>(&set, &c, &cfg, false, 10).unwrap();
    let other_set = synthetic_set(3, 20, 5, 12);
    let Err(err) = train::<f64>(&other_set, &c, &cfg, true) else {
        panic!("a resume on other data is refused");
    };
    let err = err.to_string();
    assert!(err.contains("another training set"), "{err}");
    std::fs::remove_dir_all(&c).unwrap();
    std::fs::remove_dir_all(&a).unwrap();
    std::fs::remove_dir_all(&b).unwrap();
}

#[test]
fn steps_are_bit_identical_for_one_and_two_threads() {
    let set = synthetic_set(4, 64, 3, 64);
    let cfg = TrainConfig {
        num_layers: 2,
        ..small_config(6)
    };
    let run = |threads: usize| {
        common::with_threads(threads, || {
            let model = D2s::<f32>::new_random(
                D2sConfig {
                    descriptor_dim: D,
                    num_layers: cfg.num_layers,
                    num_heads: 4,
                },
                cfg.seed,
            )
            .unwrap();
            let adam = Adam::new(model.params(), cfg.adam);
            let mut st = TrainState {
                model,
                adam,
                iteration: 4,
            };
            let mut losses = Vec::new();
            for _ in 0..2 {
                let img = &set.images[image_at(cfg.seed, set.images.len(), st.iteration)];
                losses.push(
                    train_step(&mut st, img, &cfg, 1e-3)
                        .unwrap()
                        .total
                        .to_bits(),
                );
            }
            (losses, st.model.params().clone())
        })
    };
    let (l1, p1) = run(1);
    let (l2, p2) = run(2);
    assert_eq!(l1, l2);
    for id in 0..p1.len() {
        assert!(p1
            .value(id)
            .iter()
            .zip(p2.value(id).iter())
            .all(|(a, b)| a.to_bits() == b.to_bits()));
    }
}

#[test]
fn shuffling_visits_every_image_once_per_epoch() {
    let mut seen: Vec<usize> = (0..7).map(|it| image_at(3, 7, it)).collect();
    seen.sort();
    assert_eq!(seen, (0..7).collect::<Vec<_>>());
    let e0: Vec<usize> = (0..7).map(|it| image_at(3, 7, it)).collect();
    let e1: Vec<usize> = (7..14).map(|it| image_at(3, 7, it)).collect();
    assert_ne!(e0, e1, "each epoch has its own order");
}

/// The inference tape's attention (query blocks of 256, no kept probabilities) computes the same
/// forward as the training tape's (whole N x M scores per head): N = 3 (under one block) and
/// N = 600 (two full blocks and a partial one), f64 and f32.
#[test]
fn inference_forward_equals_training_forward() {
    use descsynth::nn::autograd::Tape;
    fn check<T: descsynth::Real>(n: usize, tol: f64) {
        let cfg = descsynth::d2s::D2sConfig {
            descriptor_dim: 32,
            num_layers: 2,
            num_heads: 4,
        };
        let model = descsynth::d2s::D2s::<T>::new_random(cfg, 5).unwrap();
        let mut rng = descsynth::util::rng::Rng::new(9);
        let desc = ndarray::Array2::from_shape_fn((32, n), |_| T::of(rng.normal() * 0.3));
        let pred = model.predict(&desc).unwrap();
        let mut tape = Tape::new();
        let dv = tape.input(desc.clone().into_dyn());
        let fwd = model.forward(&mut tape, dv).unwrap();
        let full = tape.value(fwd.points);
        let mut worst = 0.0f64;
        for k in 0..3 {
            for i in 0..n {
                let a = pred.xyz[[k, i]].to_f64_lossless();
                let b = full[[k, i]].to_f64_lossless();
                worst = worst.max((a - b).abs() / b.abs().max(1.0));
            }
        }
        assert!(
            worst < tol,
            "n = {n}: inference vs training forward {worst:e}"
        );
    }
    for n in [3, 600] {
        check::<f64>(n, 1e-12);
        check::<f32>(n, 1e-5);
    }
}

fn bits_equal(
    a: &descsynth::nn::autograd::ParamStore<f64>,
    b: &descsynth::nn::autograd::ParamStore<f64>,
) -> bool {
    (0..a.len()).all(|id| {
        a.value(id)
            .iter()
            .zip(b.value(id).iter())
            .all(|(x, y)| x.to_bits() == y.to_bits())
    })
}

fn fresh_state(cfg: &TrainConfig, set: &TrainingSet) -> TrainState<f64> {
    let model = initial_model::<f64>(
        cfg,
        D2sConfig {
            descriptor_dim: D,
            num_layers: cfg.num_layers,
            num_heads: 4,
        },
        set,
    )
    .unwrap();
    let adam = Adam::new(model.params(), cfg.adam);
    TrainState {
        model,
        adam,
        iteration: 0,
    }
}

/// A batch of B images: the losses are the images' mean, the gradient is `(1/B) sum_b g_b` of the
/// per-image gradients (the same bits as summing them in batch order here), a batch of one is
/// `train_step` exactly, and the batch gradient matches central finite differences of the mean
/// loss (f64).
#[test]
fn batch_gradient_is_the_mean_of_the_images_gradients() {
    let set = synthetic_set(11, 24, 5, 10);
    let cfg = reprojecting_config(10, 0.0);
    let st = fresh_state(&cfg, &set);
    let imgs: Vec<&TrainingImage> = [0usize, 3, 1].iter().map(|&i| &set.images[i]).collect();
    let (mean_loss, mean_grad) = batch_gradients(&st.model, &imgs, &cfg, 2).unwrap();
    let per: Vec<_> = imgs
        .iter()
        .map(|img| image_gradients(&st.model, img, &cfg, 2).unwrap())
        .collect();
    let total: f64 = per.iter().map(|(l, _)| l.total).sum::<f64>() / 3.0;
    assert!((mean_loss.total - total).abs() <= 1e-12 * total.abs());
    assert!(
        mean_loss.reprojection > 0.0,
        "the reprojection term is active"
    );
    for (id, got) in mean_grad.iter().enumerate() {
        let mut want = per[0].1[id].clone().unwrap();
        want += per[1].1[id].as_ref().unwrap();
        want += per[2].1[id].as_ref().unwrap();
        want.mapv_inplace(|v| v * (1.0 / 3.0));
        let got = got.as_ref().unwrap();
        assert!(
            got.iter()
                .zip(want.iter())
                .all(|(a, b)| a.to_bits() == b.to_bits()),
            "{}",
            st.model.params().name(id)
        );
    }
    // finite differences of the mean loss on a few entries of the last layer and the first
    let loss_at = |model: &D2s<f64>| -> f64 {
        imgs.iter()
            .map(|img| image_gradients(model, img, &cfg, 2).unwrap().0.total)
            .sum::<f64>()
            / 3.0
    };
    for name in ["mapping.8.weight", "gnn.layers.0.mlp.0.weight"] {
        let id = st.model.params().id(name).unwrap();
        for flat in [0usize, 7, 21] {
            let mut plus = st.model.clone();
            let mut minus = st.model.clone();
            let h = 1e-6;
            plus.params_mut().value_mut(id).as_slice_mut().unwrap()[flat] += h;
            minus.params_mut().value_mut(id).as_slice_mut().unwrap()[flat] -= h;
            let fd = (loss_at(&plus) - loss_at(&minus)) / (2.0 * h);
            let g = mean_grad[id].as_ref().unwrap().as_slice().unwrap()[flat];
            assert!(
                (fd - g).abs() <= 1e-6 * (1.0 + g.abs()),
                "{name}[{flat}]: finite difference {fd} vs gradient {g}"
            );
        }
    }
    // a batch of one is train_step
    let mut a = fresh_state(&cfg, &set);
    let mut b = fresh_state(&cfg, &set);
    for it in 0..3 {
        let img = &set.images[it];
        let la = train_step(&mut a, img, &cfg, 1e-3).unwrap();
        let lb = train_step_batch(&mut b, &[img], &cfg, 1e-3).unwrap();
        assert_eq!(la.total.to_bits(), lb.total.to_bits());
    }
    assert!(bits_equal(a.model.params(), b.model.params()));
    // an empty batch is a typed error
    assert!(batch_gradients::<f64>(&st.model, &[], &cfg, 0).is_err());
}

/// The parameters after `steps` steps of `cfg.batch_images` images each at lr 1e-3 from
/// [`fresh_state`], the batches drawn as training draws them ([`images_at`]).
fn batched_steps(
    cfg: &TrainConfig,
    set: &TrainingSet,
    steps: u64,
) -> descsynth::nn::autograd::ParamStore<f64> {
    let mut st = fresh_state(cfg, set);
    for it in 0..steps {
        let batch: Vec<&TrainingImage> =
            images_at(cfg.seed, set.images.len(), cfg.batch_images, it)
                .into_iter()
                .map(|i| &set.images[i])
                .collect();
        train_step_batch(&mut st, &batch, cfg, 1e-3).unwrap();
    }
    st.model.params().clone()
}

/// With B images per step: the image stream is the one-image stream cut into batches, the steps
/// are the same bits for 1 and 2 threads, resume is bit-identical, and B = 0 is refused.
#[test]
fn batched_training_is_deterministic_and_resumable() {
    assert_eq!(images_at(3, 7, 1, 5), vec![image_at(3, 7, 5)]);
    assert_eq!(
        images_at(3, 7, 4, 2),
        (8..12).map(|s| image_at(3, 7, s)).collect::<Vec<_>>()
    );
    let set = synthetic_set(4, 20, 5, 12);
    let cfg = TrainConfig {
        batch_images: 3,
        ..small_config(8)
    };
    let run = |threads: usize| common::with_threads(threads, || batched_steps(&cfg, &set, 3));
    assert!(bits_equal(&run(1), &run(2)));
    let a = tmpdir("batch-a");
    let (full, _) = train::<f64>(&set, &a, &cfg, false).unwrap();
    let b = tmpdir("batch-b");
    train_until::<f64>(&set, &b, &cfg, false, 4).unwrap();
    let (resumed, rep) = train::<f64>(&set, &b, &cfg, true).unwrap();
    assert_eq!(rep.start_iteration, 4);
    assert!(bits_equal(full.params(), resumed.params()));
    // a different batch is a different configuration: its checkpoint is refused
    let one = TrainConfig {
        batch_images: 1,
        ..cfg
    };
    assert!(train::<f64>(&set, &b, &one, true).is_err());
    let zero = TrainConfig {
        batch_images: 0,
        ..cfg
    };
    assert!(train::<f64>(&set, &tmpdir("batch-0"), &zero, false).is_err());
    std::fs::remove_dir_all(&a).unwrap();
    std::fs::remove_dir_all(&b).unwrap();
}

/// Descriptor noise: sigma 0 is the plain descriptors bit for bit; otherwise every column has unit
/// length, the draw fixes the noise (same draw, same bits; another draw, other values) and its
/// size follows sigma (mean cosine to the clean descriptor near 1/sqrt(1 + D sigma^2)); noisy
/// batched training is the same bits for 1 and 2 threads and on resume; a negative or NaN sigma
/// is refused.
#[test]
fn descriptor_noise_is_seeded_unit_length_and_thread_independent() {
    let set = synthetic_set(4, 20, 5, 12);
    let img = &set.images[0];
    let clean = descriptors_dn::<f64>(img);
    assert!(noisy_descriptors_dn::<f64>(img, 0.0, 5, 3)
        .iter()
        .zip(clean.iter())
        .all(|(a, b)| a.to_bits() == b.to_bits()));
    let sigma = 0.06;
    let a = noisy_descriptors_dn::<f64>(img, sigma, 5, 3);
    let b = noisy_descriptors_dn::<f64>(img, sigma, 5, 3);
    let c = noisy_descriptors_dn::<f64>(img, sigma, 5, 4);
    assert!(a
        .iter()
        .zip(b.iter())
        .all(|(x, y)| x.to_bits() == y.to_bits()));
    assert!(a.iter().zip(c.iter()).any(|(x, y)| x != y));
    let d = clean.nrows() as f64;
    let mut mean_cos = 0.0;
    for i in 0..a.ncols() {
        let col = a.column(i);
        assert!((col.dot(&col) - 1.0).abs() < 1e-12);
        let cn = clean.column(i);
        mean_cos += col.dot(&cn) / cn.dot(&cn).sqrt() / a.ncols() as f64;
    }
    let expected = 1.0 / (1.0 + d * sigma * sigma).sqrt();
    assert!(
        (mean_cos - expected).abs() < 0.03,
        "mean cosine {mean_cos} vs {expected}"
    );

    let cfg = TrainConfig {
        batch_images: 3,
        descriptor_noise: sigma,
        ..small_config(8)
    };
    let run = |threads: usize| common::with_threads(threads, || batched_steps(&cfg, &set, 3));
    let one = run(1);
    assert!(bits_equal(&one, &run(2)));
    // the noise changes the steps: the same run without it ends elsewhere
    let quiet = TrainConfig {
        descriptor_noise: 0.0,
        ..cfg
    };
    assert!(!bits_equal(&one, &batched_steps(&quiet, &set, 3)));
    let full_dir = tmpdir("noise-a");
    let (full, _) = train::<f64>(&set, &full_dir, &cfg, false).unwrap();
    let part_dir = tmpdir("noise-b");
    train_until::<f64>(&set, &part_dir, &cfg, false, 4).unwrap();
    let (resumed, _) = train::<f64>(&set, &part_dir, &cfg, true).unwrap();
    assert!(bits_equal(full.params(), resumed.params()));
    for bad in [-0.1, f64::NAN] {
        let c = TrainConfig {
            descriptor_noise: bad,
            ..cfg
        };
        assert!(train::<f64>(&set, &tmpdir("noise-bad"), &c, false).is_err());
    }
    std::fs::remove_dir_all(&full_dir).unwrap();
    std::fs::remove_dir_all(&part_dir).unwrap();
}

#[test]
fn non_positive_learning_rates_are_errors() {
    // lr 0 once trained nothing and wrote the initial model as the result; a negative one climbed
    // the loss
    let set = synthetic_set(1, 40, 2, 20);
    let dir = tmpdir("bad-lr");
    for lr in [0.0, -1e-4, f64::NAN, f64::INFINITY] {
        let cfg = TrainConfig {
            lr,
            ..small_config(2)
        };
        let e = train::<f32>(&set, &dir, &cfg, false).unwrap_err();
        assert_eq!(
            e.to_string(),
            format!("training config: lr {lr} is not a positive number")
        );
    }
}

/// `TrainConfig::check` names the first field training refuses, its value and what it must be
/// (the command lines turn the field into their flag), and accepts the presets.
#[test]
fn config_check_names_the_refused_field() {
    use descsynth::d2s::train::{ConfigProblem, Preset};
    for p in [Preset::Ci, Preset::Laptop, Preset::Paper] {
        assert_eq!(p.config().check(), Ok(()));
    }
    let base = small_config(2);
    let cases: [(TrainConfig, &str, &str, &str); 8] = [
        (
            TrainConfig {
                iterations: 0,
                ..base
            },
            "iterations",
            "0",
            "at least 1",
        ),
        (
            TrainConfig {
                batch_images: 0,
                ..base
            },
            "batch_images",
            "0",
            "at least 1",
        ),
        (
            TrainConfig {
                descriptor_noise: -0.1,
                ..base
            },
            "descriptor_noise",
            "-0.1",
            "a number >= 0",
        ),
        (
            TrainConfig {
                descriptor_noise: f64::NAN,
                ..base
            },
            "descriptor_noise",
            "NaN",
            "a number >= 0",
        ),
        (
            TrainConfig {
                weight_average: 1.0,
                ..base
            },
            "weight_average",
            "1",
            "0 or a decay in (0, 1)",
        ),
        (
            TrainConfig { lr: 0.0, ..base },
            "lr",
            "0",
            "a positive number",
        ),
        (
            TrainConfig {
                lr_hold: 1.0,
                ..base
            },
            "lr_hold",
            "1",
            "a fraction in [0, 1)",
        ),
        // the first refused field in field order is the one named
        (
            TrainConfig {
                lr: -1.0,
                weight_average: 2.0,
                ..base
            },
            "weight_average",
            "2",
            "0 or a decay in (0, 1)",
        ),
    ];
    for (cfg, field, value, expected) in cases {
        assert_eq!(
            cfg.check(),
            Err(ConfigProblem {
                field,
                value: value.into(),
                expected,
            })
        );
    }
}

#[test]
fn localize_rejects_bad_thresholds_before_any_query() {
    use descsynth::d2s::localize::localize;
    use descsynth::pnp::RansacOptions;
    let set = synthetic_set(1, 40, 2, 20);
    let model = D2s::<f32>::new_random(
        D2sConfig {
            descriptor_dim: D,
            num_layers: 1,
            num_heads: 4,
        },
        0,
    )
    .unwrap();
    let ok = RansacOptions::default();
    // once every query failed alone, reported as 0 of N localised
    for r in [1.5, -0.1, f64::NAN] {
        let e = localize(&model, &set, &ok, r).unwrap_err();
        assert_eq!(
            e.to_string(),
            format!("the reliability threshold must lie in [0, 1], got {r}")
        );
    }
    for t in [0.0, -5.0, f64::NAN] {
        let o = RansacOptions {
            max_reproj_error: t,
            ..RansacOptions::default()
        };
        let e = localize(&model, &set, &o, 0.6).unwrap_err();
        assert_eq!(
            e.to_string(),
            format!(
                "invalid RANSAC options: max_reproj_error must be finite and positive, got {t}"
            )
        );
    }
    assert_eq!(localize(&model, &set, &ok, 0.0).unwrap().len(), 2);
}

/// The weight average is the recurrence `avg_t = b_t avg_{t-1} + (1 - b_t) theta_t`,
/// `b_t = min(beta, (1 + t) / (10 + t))`, from the initial weights, computed here by hand beside
/// the run's own raw steps; the raw weights train exactly as without it; resume is bit-identical;
/// decays outside (0, 1) are refused.
#[test]
fn weight_average_is_the_decayed_mean_of_the_steps_and_resumes_bit_identically() {
    let set = synthetic_set(17, 30, 3, 12);
    let cfg = TrainConfig {
        weight_average: 0.8,
        ..small_config(12)
    };
    let plain = TrainConfig {
        weight_average: 0.0,
        ..cfg
    };
    let mut st = fresh_state(&plain, &set);
    let mut avg: Vec<Vec<f64>> = st
        .model
        .params()
        .values()
        .map(|v| v.iter().copied().collect())
        .collect();
    for it in 0..cfg.iterations {
        let img = &set.images[image_at(cfg.seed, set.images.len(), it)];
        train_step(&mut st, img, &plain, lr_at(&plain, it)).unwrap();
        let t = (it + 1) as f64;
        let b = 0.8f64.min((1.0 + t) / (10.0 + t));
        for (a, v) in avg.iter_mut().zip(st.model.params().values()) {
            for (m, &x) in a.iter_mut().zip(v.iter()) {
                *m = b * *m + (1.0 - b) * x;
            }
        }
    }
    let raw_dir = tmpdir("wa-raw");
    let (raw, _) = train::<f64>(&set, &raw_dir, &plain, false).unwrap();
    assert!(bits_equal(raw.params(), st.model.params()));

    let full_dir = tmpdir("wa-full");
    let (averaged, _) = train::<f64>(&set, &full_dir, &cfg, false).unwrap();
    for (id, a) in avg.iter().enumerate() {
        let got: Vec<f64> = averaged.params().value(id).iter().copied().collect();
        assert!(
            got.iter().zip(a).all(|(x, y)| x.to_bits() == y.to_bits()),
            "parameter {id} is not the recurrence's average"
        );
    }
    // the average is not the last step's weights, and model.npz holds the average
    assert!(!bits_equal(averaged.params(), raw.params()));
    let written = D2s::<f64>::load(&full_dir.join("model.npz"), 4).unwrap();
    assert!(bits_equal(written.params(), averaged.params()));

    // interrupted after 5 steps (a checkpoint with the average in it) and resumed
    let part_dir = tmpdir("wa-part");
    train_until::<f64>(&set, &part_dir, &cfg, false, 5).unwrap();
    let (resumed, _) = train::<f64>(&set, &part_dir, &cfg, true).unwrap();
    assert!(bits_equal(resumed.params(), averaged.params()));

    for bad in [1.0, 1.5, -0.5, f64::NAN] {
        let c = TrainConfig {
            weight_average: bad,
            ..cfg
        };
        let err = train::<f64>(&set, &tmpdir("wa-bad"), &c, false).unwrap_err();
        assert!(err.to_string().contains("weight_average"), "{err}");
    }
    for d in [raw_dir, full_dir, part_dir] {
        std::fs::remove_dir_all(d).unwrap();
    }
}
