//! Pixel footprint of the NeRF (issue 7): how far the room's area-filtered ground truth is from
//! one ray through the pixel centre, supersampled rendering (`NerfModel::render_supersampled`:
//! `k = 1` is the centre render bit for bit, `k > 1` the mean of its `k x k` sub-pixel rays) and
//! its bad arguments. Jittered training rays are tested in tests/nerf_train.rs (determinism).

use descsynth::geometry::camera::Camera;
use descsynth::geometry::pose::CamFromWorld;
use descsynth::nerf::eval::psnr;
use descsynth::nerf::model::{pixel_ray, subpixel_offsets, MAX_SUPERSAMPLE};
use descsynth::nerf::train::train_with_report;
use descsynth::nerf::{NerfError, NerfModel, Preset, TrainOptions};
use descsynth::scene::room::{Room, SAMPLES};
use descsynth::util::workloads::{room_views, RoomPath};
use nalgebra::{Vector2, Vector3};
use rayon::prelude::*;

/// The room's colour by exact ray casting through the image points `(u + du, v + dv)` of every
/// pixel, averaged over `offsets` (linear, `H x W x 3`; a miss adds black, as `Room::render`).
fn room_exact(
    room: &Room,
    cam: &Camera,
    pose: &CamFromWorld<f64>,
    offsets: &[(f64, f64)],
) -> Vec<f32> {
    let (w, h) = (cam.width, cam.height);
    let origin = pose.center();
    let world_from_cam = pose.rotation.transpose();
    let mut out = vec![0.0f32; 3 * w * h];
    out.par_chunks_mut(3 * w).enumerate().for_each(|(v, row)| {
        for u in 0..w {
            let mut acc = [0.0f64; 3];
            for (du, dv) in offsets {
                let n = cam
                    .pixel_to_normalized(&Vector2::new(u as f64 + du, v as f64 + dv))
                    .unwrap();
                let dir = world_from_cam * Vector3::new(n.x, n.y, 1.0);
                if let Some(hit) = room.intersect(&origin, &dir) {
                    for (a, c) in acc.iter_mut().zip(hit.colour) {
                        *a += c;
                    }
                }
            }
            for c in 0..3 {
                row[3 * u + c] = (acc[c] / offsets.len() as f64) as f32;
            }
        }
    });
    out
}

/// Measurement behind the option: the room's ground truth (`Room::render`) is the mean of 5
/// sub-pixel samples (`room::SAMPLES`), and a perfect field rendered with one ray per pixel
/// centre is already this far from it on the 5 held-out views of the synthesis test path at
/// 160x120; the exact `k x k` stratum-centre averages come closer. Prints the figures of
/// docs/components/nerf.md ("Pixel footprint").
#[test]
fn room_truth_is_area_filtered_and_the_centre_ray_is_far_from_it() {
    let room = Room::new(0);
    let views = room_views(RoomPath::Synthesis, 5, 20, 160, 120).unwrap();
    let mut mean = [0.0f64; 6];
    for (i, v) in views.iter().enumerate() {
        // [5-sample unrounded (the u8 rounding floor), centre, k = 2, 3, 4, 8]
        let figures: Vec<f64> = [
            SAMPLES.to_vec(),
            subpixel_offsets(1),
            subpixel_offsets(2),
            subpixel_offsets(3),
            subpixel_offsets(4),
            subpixel_offsets(8),
        ]
        .iter()
        .map(|o| psnr(&room_exact(&room, &v.camera, &v.pose, o), &v.image, None).unwrap())
        .collect();
        eprintln!(
            "view {i}: truth vs its own 5 samples unrounded {:.2} dB; exact centre ray {:.2} dB, exact k x k = 2: {:.2}, 3: {:.2}, 4: {:.2}, 8: {:.2} dB",
            figures[0], figures[1], figures[2], figures[3], figures[4], figures[5]
        );
        for (m, f) in mean.iter_mut().zip(&figures) {
            *m += f / views.len() as f64;
        }
        // the centre ray is the worst footprint, every supersampled one is closer to the truth
        assert!(figures[0] > 55.0, "{figures:?}");
        assert!(
            figures[2..].iter().all(|f| *f > figures[1] + 1.0),
            "{figures:?}"
        );
    }
    eprintln!(
        "mean over the 5 views: rounding floor {:.2} dB, centre ray {:.2} dB, k = 2 / 3 / 4 / 8: {:.2} / {:.2} / {:.2} / {:.2} dB",
        mean[0], mean[1], mean[2], mean[3], mean[4], mean[5]
    );
    // the figures quoted in docs/components/nerf.md (deterministic: the room is fixed by its seed)
    for (got, want) in mean.iter().zip(EXPECTED_MEANS) {
        assert!((got - want).abs() < 0.05, "{mean:?} vs {EXPECTED_MEANS:?}");
    }
}

/// The approximation of jittered training (`TrainOptions::pixel_jitter`): the depth target of a
/// ray jittered inside its pixel is the pixel's (centre) z-depth. On the 20 training views of the
/// room at 160x120, 20,000 jittered rays (offsets uniform in the pixel): the true z-depth along
/// the jittered ray against that target.
#[test]
fn jittered_depth_target_is_the_pixel_depth_within_a_few_millimetres_mostly() {
    use descsynth::util::rng::Rng;
    let room = Room::new(0);
    let views = room_views(RoomPath::Training, 20, 20, 160, 120).unwrap();
    let mut rng = Rng::new(11);
    let mut err = Vec::new();
    for _ in 0..20_000 {
        let v = &views[rng.below(views.len())];
        let (w, h) = (v.camera.width, v.camera.height);
        let (u, y) = (rng.below(w), rng.below(h));
        let z0 = v.depth.as_ref().unwrap()[y * w + u] as f64;
        let (du, dv) = (rng.uniform() - 0.5, rng.uniform() - 0.5);
        let n = v
            .camera
            .pixel_to_normalized(&Vector2::new(u as f64 + du, y as f64 + dv))
            .unwrap();
        let dir = v.pose.rotation.transpose() * Vector3::new(n.x, n.y, 1.0);
        let Some(hit) = room.intersect(&v.pose.center(), &dir) else {
            continue;
        };
        // dir has camera z = 1: t is the z-depth
        err.push((hit.t - z0).abs() / z0);
    }
    err.sort_by(|a, b| a.partial_cmp(b).unwrap());
    let q = |f: f64| err[((err.len() - 1) as f64 * f) as usize];
    let over = |t: f64| err.iter().filter(|e| **e > t).count() as f64 / err.len() as f64;
    eprintln!(
        "relative |z error| of the jittered depth target: median {:.2e}, p90 {:.2e}, p99 {:.2e}; {:.2} % of rays above 1 %, {:.2} % above 10 %",
        q(0.5),
        q(0.9),
        q(0.99),
        100.0 * over(0.01),
        100.0 * over(0.1)
    );
    assert!(
        q(0.9) < 0.01 && over(0.1) < 0.05,
        "{} {}",
        q(0.9),
        over(0.1)
    );
}

/// Mean PSNRs of the footprint measurement (rounding floor, centre, k = 2, 3, 4, 8).
const EXPECTED_MEANS: [f64; 6] = [59.06, 24.55, 30.51, 34.64, 35.26, 34.97];

/// A briefly trained small model of the room and its training views.
fn small_model() -> (NerfModel<f32>, Vec<descsynth::nerf::TrainingView>) {
    let vs = room_views(RoomPath::Training, 4, 4, 40, 30).unwrap();
    let mut o = TrainOptions::preset(Preset::Ci);
    o.iterations = 40;
    o.rays_per_batch = 512;
    o.progress = false;
    (train_with_report::<f32>(&vs, &o).unwrap().0, vs)
}

fn bits(v: &[f32]) -> Vec<u32> {
    v.iter().map(|x| x.to_bits()).collect()
}

#[test]
fn supersample_one_is_the_centre_render_bit_for_bit_and_bad_factors_are_errors() {
    let (model, vs) = small_model();
    let cam = vs[1].camera;
    let a = model.render(&cam, &vs[1].pose).unwrap();
    let b = model.render_supersampled(&cam, &vs[1].pose, 1).unwrap();
    assert_eq!(a.image, b.image);
    assert_eq!(bits(&a.rgb), bits(&b.rgb));
    assert_eq!(bits(&a.depth), bits(&b.depth));
    assert_eq!(a.counts, b.counts);
    assert_eq!(a.counts.rays, 40 * 30);
    for k in [0, MAX_SUPERSAMPLE + 1, 1000] {
        match model.render_supersampled(&cam, &vs[1].pose, k) {
            Err(NerfError::Config(m)) => assert!(m.contains("supersample"), "{m}"),
            other => panic!("k = {k}: {:?}", other.map(|r| r.counts)),
        }
    }
    assert_eq!(subpixel_offsets(1), vec![(0.0, 0.0)]);
    assert_eq!(
        subpixel_offsets(2),
        vec![(-0.25, -0.25), (0.25, -0.25), (-0.25, 0.25), (0.25, 0.25)]
    );
}

/// A view is rendered in tiles of pixels (so that a chunk's rays share hash-grid rows in cache);
/// every pixel is still the ray through its centre rendered alone: the same bits as
/// `render_rays` on the rays in image order (40 x 30 has partial tiles in both directions and
/// spans several render chunks).
#[test]
fn tiled_render_is_the_per_ray_render_in_image_order_bit_for_bit() {
    let (model, vs) = small_model();
    let cam = vs[1].camera;
    let pose = vs[1].pose;
    let (w, h) = (cam.width, cam.height);
    let r = model.render(&cam, &pose).unwrap();
    let (mut os, mut ds, mut zs) = (Vec::new(), Vec::new(), Vec::new());
    for v in 0..h {
        for u in 0..w {
            let (o, d, dz) = pixel_ray(&cam, &pose, u as f64, v as f64).unwrap();
            os.push(o);
            ds.push(d);
            zs.push(dz);
        }
    }
    let s = model.render_rays(&os, &ds);
    let rgb: Vec<f32> = s.color.iter().map(|c| *c as f32).collect();
    let depth: Vec<f32> = s
        .distance
        .iter()
        .zip(&zs)
        .map(|(t, z)| (t * z) as f32)
        .collect();
    assert_eq!(bits(&r.rgb), bits(&rgb));
    assert_eq!(bits(&r.depth), bits(&depth));
    assert_eq!(r.counts, s.counts);
    assert!(depth.iter().filter(|d| d.is_finite()).count() > w * h / 2);
}

/// A `k x k` supersampled render against the `k^2` sub-pixel renders done explicitly, one
/// `render_rays` call per stratum: colour = mean colour, z-depth = accumulation-weighted mean of
/// the sub-rays' z-depths (NaN where the mean accumulation is not above 1/2).
#[test]
fn supersampled_render_is_the_mean_of_its_explicit_subpixel_rays() {
    let (model, vs) = small_model();
    let cam = vs[2].camera.scaled(20, 15);
    let pose = vs[2].pose;
    let (w, h) = (cam.width, cam.height);
    let centre = model.render(&cam, &pose).unwrap();
    for k in [2usize, 3] {
        let r = model.render_supersampled(&cam, &pose, k).unwrap();
        assert_eq!(r.counts.rays, k * k * w * h);
        let mut rgb = vec![0.0f64; 3 * w * h];
        let (mut acc, mut az, mut a) = (vec![0.0; w * h], vec![0.0; w * h], vec![0.0; w * h]);
        for j in 0..k {
            for i in 0..k {
                let (du, dv) = (
                    (i as f64 + 0.5) / k as f64 - 0.5,
                    (j as f64 + 0.5) / k as f64 - 0.5,
                );
                let (mut os, mut ds, mut zs) = (Vec::new(), Vec::new(), Vec::new());
                for v in 0..h {
                    for u in 0..w {
                        let (o, d, dz) =
                            pixel_ray(&cam, &pose, u as f64 + du, v as f64 + dv).unwrap();
                        os.push(o);
                        ds.push(d);
                        zs.push(dz);
                    }
                }
                let s = model.render_rays(&os, &ds);
                for p in 0..w * h {
                    for c in 0..3 {
                        rgb[3 * p + c] += s.color[3 * p + c] / (k * k) as f64;
                    }
                    acc[p] += s.accumulation[p];
                    if s.distance[p].is_finite() {
                        az[p] += s.accumulation[p] * s.distance[p] * zs[p];
                        a[p] += s.accumulation[p];
                    }
                }
            }
        }
        let mut nan = 0;
        for p in 0..w * h {
            for c in 0..3 {
                let (got, want) = (r.rgb[3 * p + c] as f64, rgb[3 * p + c]);
                assert!(
                    (got - want).abs() <= 1e-6,
                    "k {k} pixel {p}: {got} vs {want}"
                );
            }
            let want = if acc[p] / (k * k) as f64 > 0.5 && a[p] > 0.0 {
                az[p] / a[p]
            } else {
                f64::NAN
            };
            let got = r.depth[p] as f64;
            if want.is_nan() {
                assert!(got.is_nan(), "k {k} pixel {p}: depth {got}, expected NaN");
                nan += 1;
            } else {
                assert!(
                    (got - want).abs() <= 1e-5 * want.abs(),
                    "k {k} pixel {p}: {got} vs {want}"
                );
            }
        }
        assert!(nan < w * h / 2, "{nan} of {} depths NaN", w * h);
        // not the centre render (the sub-pixel rays see other texels)
        let diff = r
            .rgb
            .iter()
            .zip(&centre.rgb)
            .map(|(x, y)| (x - y).abs())
            .fold(0.0f32, f32::max);
        assert!(
            diff > 1e-3,
            "k {k}: max difference to the centre render {diff}"
        );
    }
}
