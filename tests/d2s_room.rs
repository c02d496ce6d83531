//! D2S on the synthetic room (issue 6): train on the room's training frames with labels from its
//! exact depth (XFeat keypoints, shipped weights), localise its test frames with PnP-RANSAC and
//! assert the median pose error.
//!
//! The frames are ray-traced in memory (`scene::Room::render`, exact depth, no PNG quantisation);
//! keypoints and descriptors come from XFeat (`fixtures/weights/xfeat.npz`, D = 64) and labels
//! from `pipeline::labels::labels_from_depth`, as the pipeline's `labels_real` stage builds them.
//! Test frames use the same format; their pose is the ground truth of the metrics.

mod common;

use descsynth::d2s::localize::{localize, MIN_RELIABILITY};
use descsynth::d2s::{
    median_coordinate_error, train, D2s, MappingInit, OutputInit, Preset, TrainConfig, TrainingSet,
};
use descsynth::pnp::RansacOptions;
use descsynth::scene::{scene_camera, test_path, training_path, Room};
use std::path::PathBuf;

/// The room's training and test sets at `width x height` with at most `max_keypoints` XFeat
/// keypoints per frame.
fn room_sets(
    seed: u64,
    train_frames: usize,
    test_frames: usize,
    width: usize,
    height: usize,
    max_keypoints: usize,
) -> (TrainingSet, TrainingSet) {
    let room = Room::new(seed);
    let camera = scene_camera(width, height).unwrap();
    let xfeat = common::shipped_xfeat(max_keypoints);
    let build = |poses: Vec<descsynth::geometry::pose::CamFromWorld<f64>>, tag: &str| {
        let images = poses
            .iter()
            .enumerate()
            .map(|(i, pose)| {
                let name = format!("{tag}-{i:03}");
                common::room_training_image(&room, &camera, pose, &xfeat, &name).1
            })
            .collect();
        TrainingSet::new(images).unwrap()
    };
    (
        build(training_path(&room, train_frames), "train"),
        build(test_path(&room, test_frames, train_frames), "test"),
    )
}

fn env_or<T: std::str::FromStr>(name: &str, default: T) -> T {
    std::env::var(name)
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(default)
}

/// Writes the room sets for experiments with the CLI:
/// `D2S_ROOM_DIR=/tmp/room D2S_ROOM_W=320 D2S_ROOM_H=240 D2S_ROOM_K=512 D2S_ROOM_TRAIN=30
/// D2S_ROOM_TEST=10 cargo test --release --test d2s_room -- --ignored write_room_sets`
/// (then `descsynth d2s train --data /tmp/room/train ...` and `d2s localize --data /tmp/room/test`).
#[test]
#[ignore]
fn write_room_sets() {
    let dir = PathBuf::from(std::env::var("D2S_ROOM_DIR").unwrap_or("/tmp/d2s-room".into()));
    let (tr, te) = room_sets(
        env_or("D2S_ROOM_SEED", 0),
        env_or("D2S_ROOM_TRAIN", 30),
        env_or("D2S_ROOM_TEST", 10),
        env_or("D2S_ROOM_W", 320),
        env_or("D2S_ROOM_H", 240),
        env_or("D2S_ROOM_K", 512),
    );
    tr.write(&dir.join("train")).unwrap();
    te.write(&dir.join("test")).unwrap();
    let lab: usize = tr.images.iter().map(|i| i.num_labelled()).sum();
    let kp: usize = tr.images.iter().map(|i| i.len()).sum();
    eprintln!(
        "wrote {} training images ({kp} keypoints, {lab} labelled), {} test images",
        tr.images.len(),
        te.images.len()
    );
}

/// Median centre (cm) and rotation (deg) errors and the mean fraction of keypoints with
/// `r >= 0.6` of `model` on `queries` (failed queries count as infinite errors).
fn localisation_medians(model: &D2s<f32>, queries: &TrainingSet, min_r: f64) -> (f64, f64, f64) {
    localisation_medians_at(
        model,
        queries,
        min_r,
        RansacOptions::default().max_reproj_error,
    )
}

/// [`localisation_medians`] with PnP-RANSAC threshold `threshold_px`.
fn localisation_medians_at(
    model: &D2s<f32>,
    queries: &TrainingSet,
    min_r: f64,
    threshold_px: f64,
) -> (f64, f64, f64) {
    let opts = RansacOptions {
        max_reproj_error: threshold_px,
        ..RansacOptions::default()
    };
    let res = localize(model, queries, &opts, min_r).unwrap();
    let med = |mut v: Vec<f64>| {
        v.sort_by(|a, b| a.total_cmp(b));
        v[v.len() / 2]
    };
    let frac = res
        .iter()
        .zip(&queries.images)
        .map(|(r, q)| r.num_reliable as f64 / q.len() as f64)
        .sum::<f64>()
        / res.len() as f64;
    (
        med(res.iter().map(|r| r.error.center_cm).collect()),
        med(res.iter().map(|r| r.error.rotation_deg).collect()),
        frac,
    )
}

/// One training run on sets written by [`write_room_sets`], configured from the environment
/// (`D2S_X_ITERS`, `_LR`, `_LAYERS`, `_INIT` torch|mean, `_HOLD`, `_HALVINGS`, `_SEED`, `_PRESET`);
/// prints one line of figures. For measuring recipes:
/// `D2S_ROOM_DIR=/tmp/room D2S_X_ITERS=300 cargo test --release --test d2s_room -- --ignored
/// experiment --nocapture`.
#[test]
#[ignore]
fn experiment() {
    let dir = PathBuf::from(std::env::var("D2S_ROOM_DIR").unwrap_or("/tmp/d2s-room".into()));
    let tr = TrainingSet::read(&dir.join("train")).unwrap();
    let te = TrainingSet::read(&dir.join("test")).unwrap();
    let preset = match std::env::var("D2S_X_PRESET").as_deref() {
        Ok("laptop") => Preset::Laptop,
        Ok("paper") => Preset::Paper,
        _ => Preset::Ci,
    };
    let base = preset.config();
    let lr = env_or("D2S_X_LR", base.lr);
    let cfg = TrainConfig {
        iterations: env_or("D2S_X_ITERS", base.iterations),
        lr,
        adam: descsynth::nn::optim::AdamConfig { lr, ..base.adam },
        num_layers: env_or("D2S_X_LAYERS", base.num_layers),
        seed: env_or("D2S_X_SEED", base.seed),
        lr_hold: env_or("D2S_X_HOLD", base.lr_hold),
        lr_halvings: env_or("D2S_X_HALVINGS", base.lr_halvings),
        output_init: match std::env::var("D2S_X_INIT").as_deref() {
            Ok("mean") => OutputInit::LabelMean,
            Ok("torch") => OutputInit::Torch,
            _ => base.output_init,
        },
        mapping_init: match std::env::var("D2S_X_MAPINIT").as_deref() {
            Ok("he") => MappingInit::HeNormal,
            Ok("torch") => MappingInit::Torch,
            _ => base.mapping_init,
        },
        checkpoint_every: 1_000_000,
        ..base
    };
    let keep = std::env::var("D2S_X_KEEP").ok().map(PathBuf::from);
    let out = keep.clone().unwrap_or_else(|| {
        std::env::temp_dir().join(format!("d2s-room-exp-{}", std::process::id()))
    });
    std::fs::create_dir_all(&out).unwrap();
    let (model, rep) = train::<f32>(&tr, &out, &cfg, false).unwrap();
    let e_tr = median_coordinate_error(&model, &tr).unwrap();
    let e_te = median_coordinate_error(&model, &te).unwrap();
    let (c, r, f) = localisation_medians(&model, &te, MIN_RELIABILITY);
    let (c0, r0, _) = localisation_medians(&model, &te, 0.0);
    let n = rep.loss_curve.len();
    let curve: Vec<String> = (0..10)
        .map(|i| {
            format!(
                "{:.3}",
                rep.loss_curve[(i * n / 10).min(n - 1)].coord / tr.images[0].len() as f64
            )
        })
        .collect();
    eprintln!(
        "EXP {cfg:?}\nRESULT iters {} time {:.1}s train_med {:.4} m test_med {:.4} m loc(r>=0.6) {c:.2} cm {r:.3} deg reliable {f:.3} loc(all) {c0:.2} cm {r0:.3} deg; coord/kp curve {}",
        cfg.iterations,
        rep.seconds,
        e_tr,
        e_te,
        curve.join(" ")
    );
    for t in [12.0, 8.0, 6.0, 4.0] {
        let (c, r, _) = localisation_medians_at(&model, &te, MIN_RELIABILITY, t);
        eprintln!("THRESHOLD {t} px: {c:.2} cm {r:.3} deg");
    }
    if keep.is_none() {
        std::fs::remove_dir_all(&out).unwrap();
    }
}

/// Localises the sets written by [`write_room_sets`] with a model kept by [`experiment`]
/// (`D2S_X_KEEP=DIR`) at several PnP thresholds, without training:
/// `D2S_ROOM_DIR=/tmp/room D2S_X_KEEP=DIR cargo test --release --test d2s_room -- --ignored
/// relocalise --nocapture`.
#[test]
#[ignore]
fn relocalise() {
    let dir = PathBuf::from(std::env::var("D2S_ROOM_DIR").unwrap_or("/tmp/d2s-room".into()));
    let te = TrainingSet::read(&dir.join("test")).unwrap();
    let keep = PathBuf::from(std::env::var("D2S_X_KEEP").expect("D2S_X_KEEP names the model dir"));
    let model = D2s::<f32>::load(&keep.join("model.npz"), 4).unwrap();
    for t in [12.0, 8.0, 6.0, 4.0, 3.0, 2.0] {
        let (c, r, f) = localisation_medians_at(&model, &te, MIN_RELIABILITY, t);
        eprintln!("THRESHOLD {t} px: {c:.2} cm {r:.3} deg (reliable {f:.3})");
    }
}

fn tmpdir(tag: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("descsynth-d2s-room-{tag}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).unwrap();
    d
}

/// Trains `cfg` on the room's training frames and returns the median centre (cm) and rotation
/// (deg) errors on its test frames (r >= 0.6, PnP-RANSAC 12 px), and the median test-keypoint
/// coordinate error (m).
fn room_run(
    cfg: &TrainConfig,
    frames: (usize, usize),
    size: (usize, usize),
    max_keypoints: usize,
) -> (f64, f64, f64) {
    let (tr, te) = room_sets(0, frames.0, frames.1, size.0, size.1, max_keypoints);
    let out = tmpdir("run");
    let (model, rep) = train::<f32>(&tr, &out, cfg, false).unwrap();
    let e = median_coordinate_error(&model, &te).unwrap();
    let (c, r, f) = localisation_medians(&model, &te, MIN_RELIABILITY);
    eprintln!(
        "room {frames:?} {size:?} k={max_keypoints} {} it in {:.0} s: test coordinate median {e:.3} m, \
         pose median {c:.2} cm {r:.3} deg, reliable fraction {f:.2}",
        cfg.iterations, rep.seconds
    );
    std::fs::remove_dir_all(&out).unwrap();
    (c, r, e)
}

/// Median distance of the test frames' labels to the training labels' mean: the error of a model
/// that predicts the scene mean (where upstream's initialisation is after a few hundred steps).
fn mean_predictor_error(tr: &TrainingSet, te: &TrainingSet) -> f64 {
    let m = descsynth::d2s::train::label_mean(tr).unwrap();
    let mut d: Vec<f64> = te
        .images
        .iter()
        .flat_map(|i| i.points3d.iter().zip(&i.valid))
        .filter(|(_, &v)| v)
        .map(|(p, _)| (0..3).map(|k| (p[k] - m[k]).powi(2)).sum::<f64>().sqrt())
        .collect();
    d.sort_by(|a, b| a.total_cmp(b));
    d[d.len() / 2]
}

/// In the suite: the `ci` recipe on a small room (12 training / 6 test frames at 320x240, 256
/// XFeat keypoints, L = 2, 150 iterations) learns more than the scene mean: the test keypoints'
/// median coordinate error falls clearly below the mean predictor's. Measured figures and the
/// margin are in docs/components/d2s.md.
#[test]
fn room_ci_recipe_learns_beyond_the_scene_mean() {
    let (tr, te) = room_sets(0, 12, 6, 320, 240, 256);
    let spread = mean_predictor_error(&tr, &te);
    let cfg = TrainConfig {
        iterations: 150,
        checkpoint_every: 150,
        num_layers: 2,
        ..Preset::Ci.config()
    };
    let out = tmpdir("ci");
    let (model, rep) = train::<f32>(&tr, &out, &cfg, false).unwrap();
    let e_te = median_coordinate_error(&model, &te).unwrap();
    let e_tr = median_coordinate_error(&model, &tr).unwrap();
    eprintln!(
        "room ci: {:.0} s, mean predictor {spread:.3} m, train median {e_tr:.3} m, test median {e_te:.3} m",
        rep.seconds
    );
    assert!(
        spread > 1.0,
        "the room's labels spread over metres: {spread}"
    );
    assert!(e_tr < ROOM_CI_FACTOR * spread, "train {e_tr} vs {spread}");
    assert!(e_te < ROOM_CI_FACTOR * spread, "test {e_te} vs {spread}");
    std::fs::remove_dir_all(&out).unwrap();
}

/// Bound of [`room_ci_recipe_learns_beyond_the_scene_mean`] (see its docs).
const ROOM_CI_FACTOR: f64 = 0.9;

/// The CPU-budget recipe localises the room's test frames to the target (30 training / 10
/// test frames at 320x240, 512 XFeat keypoints, L = 2, 6000 iterations, PnP-RANSAC 12 px,
/// r >= 0.6). Measured (session 4, idle, 449 s): median 4.87 cm / 1.27 deg (test keypoints'
/// coordinate median 14.0 cm). At 4500 iterations session 3 measured 3.89 cm / 1.32 deg, and the
/// same 4500 iterations after that session's f32 attention changes gave 5.37 cm / 1.88 deg: f32
/// training takes a different path with every rounding change, and near 5 cm the recipe is
/// borderline (2000 iterations: 6.29 cm, 3000: 5.60 cm; docs/components/d2s.md). About 7.5 minutes on
/// 2 idle cores, so it is ignored; run:
/// `cargo test --release --test d2s_room -- --ignored room_recipe_localises --nocapture`.
#[test]
#[ignore]
fn room_recipe_localises_test_frames() {
    let cfg = TrainConfig {
        iterations: 6000,
        checkpoint_every: 6000,
        num_layers: 2,
        ..Preset::Ci.config()
    };
    let (c, r, e) = room_run(&cfg, (30, 10), (320, 240), 512);
    assert!(e < 0.25, "test coordinate median {e} m");
    // the target; measured 4.87 cm / 1.27 deg: the translation leaves only 0.13 cm for
    // float-rounding differences between CPUs (the run is deterministic on one machine)
    assert!(c < 5.0 && r < 2.0, "pose median {c} cm {r} deg");
}
