//! DSAC*-style augmentation of D2S training images (`d2s::augment`): the warp's geometry is exact
//! (projection through the warped camera and pose lands where the warp moves the pixel), the image
//! moves with it, labels are carried unchanged, `Extractor::describe` gives a detected keypoint its
//! detected descriptor back, the copies are deterministic per seed, and bad ranges are errors.

mod common;

use descsynth::d2s::augment::{
    augment, augment_all, warp_image, AugmentConfig, Augmentation, InPlaneWarp,
};
use descsynth::d2s::TrainingImage;
use descsynth::features::superpoint::{SuperPoint, SuperPointConfig};
use descsynth::features::xfeat::XFeat;
use descsynth::features::Extractor;
use descsynth::geometry::pose::CamFromWorld;
use descsynth::geometry::quaternion::Quat;
use descsynth::scene::{scene_camera, Room};
use nalgebra::Vector3;
use proptest::prelude::*;

const CAM: [f64; 6] = [262.5, 258.0, 161.3, 118.7, 320.0, 240.0];

fn project(cam: &[f64; 6], pose: &CamFromWorld<f64>, x: &Vector3<f64>) -> [f64; 2] {
    let p = pose.transform_point(x);
    [cam[0] * p.x / p.z + cam[2], cam[1] * p.y / p.z + cam[3]]
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(256))]

    /// project(K', pose', X) = warp(project(K, pose, X)) and inverse(forward(p)) = p.
    #[test]
    fn warp_is_the_projection_of_the_rolled_scaled_camera(
        scale in 0.5f64..2.0, theta in -1.0f64..1.0,
        qw in -1.0f64..1.0, qx in -1.0f64..1.0, qy in -1.0f64..1.0, qz in -1.0f64..1.0,
        tx in -2.0f64..2.0, ty in -2.0f64..2.0, tz in -2.0f64..2.0,
        px in -1.0f64..1.0, py in -1.0f64..1.0, depth in 0.3f64..6.0,
    ) {
        let n = (qw * qw + qx * qx + qy * qy + qz * qz).sqrt();
        prop_assume!(n > 0.1);
        let q = Quat::new(qw / n, qx / n, qy / n, qz / n);
        let pose = CamFromWorld::from_quat(&q, Vector3::new(tx, ty, tz));
        // a world point in front of the camera
        let pc = Vector3::new(px * depth, py * depth, depth);
        let x = pose.inverse().transform_point(&pc);
        let warp = InPlaneWarp::new(CAM, scale, theta).unwrap();
        let u = project(&CAM, &pose, &x);
        let direct = project(&warp.camera_out(), &warp.pose_out(&pose), &x);
        let moved = warp.forward(u);
        prop_assert!((direct[0] - moved[0]).abs() < 1e-9 && (direct[1] - moved[1]).abs() < 1e-9,
            "{direct:?} vs {moved:?}");
        let back = warp.inverse(moved);
        prop_assert!((back[0] - u[0]).abs() < 1e-9 && (back[1] - u[1]).abs() < 1e-9);
        // the rolled pose is still a rotation, with the same camera centre
        let po = warp.pose_out(&pose);
        let rtr = po.rotation.transpose() * po.rotation;
        prop_assert!((rtr - nalgebra::Matrix3::identity()).norm() < 1e-12);
        prop_assert!((po.center() - pose.center()).norm() < 1e-12);
    }
}

#[test]
fn scale_follows_the_pixel_centre_convention_and_the_size_rounds() {
    let w = InPlaneWarp::new(CAM, 1.5, 0.0).unwrap();
    let c = w.camera_out();
    assert_eq!(w.size_out(), (480, 360));
    assert!((c[0] - 1.5 * 262.5).abs() < 1e-12 && (c[1] - 1.5 * 258.0).abs() < 1e-12);
    // pixel edge -0.5 maps to -0.5, the far edge W - 0.5 to W' - 0.5
    let a = w.forward([-0.5, -0.5]);
    let b = w.forward([319.5, 239.5]);
    assert!(
        (a[0] + 0.5).abs() < 1e-9 && (a[1] + 0.5).abs() < 1e-9,
        "{a:?}"
    );
    assert!(
        (b[0] - 479.5).abs() < 1e-9 && (b[1] - 359.5).abs() < 1e-9,
        "{b:?}"
    );
    assert_eq!(
        InPlaneWarp::new(CAM, 2.0 / 3.0, 0.3).unwrap().size_out(),
        (213, 160)
    );
}

#[test]
fn the_image_moves_with_the_warp() {
    // a white 3x3 square on black, centred at (100, 60)
    let mut img = image::RgbImage::new(320, 240);
    for y in 59..=61 {
        for x in 99..=101 {
            img.put_pixel(x, y, image::Rgb([255, 255, 255]));
        }
    }
    for (scale, theta) in [(1.0, 0.0), (1.4, 0.4), (0.7, -0.5)] {
        let warp = InPlaneWarp::new(CAM, scale, theta).unwrap();
        let out = warp_image(&img, &warp, 1.0, 0.0);
        assert_eq!(
            (out.width() as usize, out.height() as usize),
            warp.size_out()
        );
        // intensity-weighted centroid of the warped square
        let (mut sx, mut sy, mut sw) = (0.0, 0.0, 0.0);
        for (x, y, p) in out.enumerate_pixels() {
            let v = p[0] as f64;
            sx += v * x as f64;
            sy += v * y as f64;
            sw += v;
        }
        let expect = warp.forward([100.0, 60.0]);
        let got = [sx / sw, sy / sw];
        assert!(
            (got[0] - expect[0]).abs() < 0.3 && (got[1] - expect[1]).abs() < 0.3,
            "scale {scale} roll {theta}: centroid {got:?}, warp says {expect:?}"
        );
        // area is preserved up to the scale: the mass scales with s^2
        let mass = sw / 255.0;
        assert!(
            (mass / (9.0 * scale * scale) - 1.0).abs() < 0.1,
            "scale {scale}: mass {mass}"
        );
    }
    // the identity warp is the identity, bit for bit; brightness then adds and saturates
    let id = InPlaneWarp::new(CAM, 1.0, 0.0).unwrap();
    assert_eq!(warp_image(&img, &id, 1.0, 0.0), img);
    let bright = warp_image(&img, &id, 1.0, 2.0);
    assert_eq!(bright.get_pixel(0, 0)[0], 2);
    assert_eq!(bright.get_pixel(100, 60)[0], 255);
}

fn room_frame(width: usize, height: usize) -> (image::RgbImage, TrainingImage, XFeat<f32>) {
    let room = Room::new(3);
    let camera = scene_camera(width, height).unwrap();
    let pose = descsynth::scene::training_path(&room, 4)[1];
    let xfeat = common::shipped_xfeat(256);
    let (rgb, img) = common::room_training_image(&room, &camera, &pose, &xfeat, "room");
    (rgb, img, xfeat)
}

#[test]
fn describe_gives_detected_keypoints_their_descriptors() {
    // 320 x 256: multiples of 32, no resize inside XFeat, so the lookup is the same to the bit
    let (rgb, img, xfeat) = room_frame(320, 256);
    let kp = ndarray::Array2::from_shape_fn((img.len(), 2), |(i, c)| img.keypoints[i][c] as f32);
    let d = xfeat.describe(&rgb, &kp).unwrap();
    assert_eq!(d, img.descriptors);
    // 320 x 240 (XFeat resizes to 320 x 224): equal to float32 rounding of the position
    let (rgb, img, xfeat) = room_frame(320, 240);
    let kp = ndarray::Array2::from_shape_fn((img.len(), 2), |(i, c)| img.keypoints[i][c] as f32);
    let d = xfeat.describe(&rgb, &kp).unwrap();
    let worst = d
        .iter()
        .zip(img.descriptors.iter())
        .map(|(a, b)| (a - b).abs())
        .fold(0.0f32, f32::max);
    assert!(worst < 1e-5, "worst descriptor difference {worst}");
    // bad keypoint arrays are errors, not panics
    assert!(xfeat
        .describe(&rgb, &ndarray::Array2::<f32>::zeros((3, 3)))
        .is_err());
    assert!(xfeat
        .describe(&rgb, &ndarray::arr2(&[[f32::NAN, 1.0]]))
        .is_err());
}

#[test]
fn superpoint_describe_matches_its_detection() {
    // seeded random weights (the shapes of upstream's SuperPoint)
    let mut rng = descsynth::util::rng::Rng::new(7);
    let mut m = std::collections::BTreeMap::new();
    for (name, ci, co, k) in descsynth::features::superpoint::LAYERS {
        let fan_in = (ci * k * k) as f64;
        let w: Vec<f32> = (0..co * ci * k * k)
            .map(|_| (rng.normal() * (2.0 / fan_in).sqrt()) as f32)
            .collect();
        m.insert(
            format!("{name}.weight"),
            descsynth::io::npz::NdArray::f32(&[co, ci, k, k], w),
        );
        m.insert(
            format!("{name}.bias"),
            descsynth::io::npz::NdArray::f32(&[co], vec![0.0; co]),
        );
    }
    let sp = SuperPoint::<f32>::from_weights(
        &descsynth::io::weights::Weights::from_map("seeded", m),
        SuperPointConfig {
            max_num_keypoints: Some(128),
            detection_threshold: 0.0,
            ..SuperPointConfig::default()
        },
    )
    .unwrap();
    let (rgb, _, _) = room_frame(160, 128);
    let k = sp.extract(&rgb).unwrap();
    assert!(k.len() > 10);
    let d = sp.describe(&rgb, &k.keypoints).unwrap();
    assert_eq!(d, k.descriptors);
}

#[test]
fn augmented_copies_keep_labels_and_are_deterministic() {
    let (rgb, img, xfeat) = room_frame(320, 240);
    // the identity augmentation returns the keypoints inside the border with their labels
    let same = augment(&img, &rgb, &xfeat, &Augmentation::identity(), 4.0, "id").unwrap();
    assert_eq!(same.camera, img.camera);
    assert!(same.len() <= img.len() && same.len() > img.len() / 2);
    for (k, p) in same.keypoints.iter().zip(&same.points3d) {
        let i = img.keypoints.iter().position(|q| q == k).unwrap();
        assert!(p == &img.points3d[i] || (p[0].is_nan() && img.points3d[i][0].is_nan()));
    }
    let cfg = AugmentConfig {
        copies: 3,
        ..AugmentConfig::default()
    };
    let a = augment_all(&[(&img, &rgb)], &xfeat, &cfg, 11, || {}).unwrap();
    let b = augment_all(&[(&img, &rgb)], &xfeat, &cfg, 11, || {}).unwrap();
    let c = augment_all(&[(&img, &rgb)], &xfeat, &cfg, 12, || {}).unwrap();
    assert_eq!(a.len(), 3);
    assert_eq!(a, b);
    assert_ne!(a, c);
    for (j, copy) in a.iter().enumerate() {
        assert_eq!(copy.name, format!("room#aug{j}"));
        // every labelled keypoint still projects onto itself through the copy's camera and pose
        for (k, p) in copy.keypoints.iter().zip(&copy.points3d) {
            if p[0].is_nan() {
                continue;
            }
            let u = project(&copy.camera, &copy.pose, &Vector3::new(p[0], p[1], p[2]));
            assert!(
                (u[0] - k[0]).abs() < 0.05 && (u[1] - k[1]).abs() < 0.05,
                "copy {j}: {k:?} vs {u:?}"
            );
        }
        assert!(copy.num_labelled() > img.num_labelled() / 4);
        // the descriptors are those of the warped image (not the original ones copied)
        assert_ne!(copy.descriptors.row(0), img.descriptors.row(0));
    }
}

#[test]
fn bad_ranges_and_cameras_are_errors() {
    let bad = [
        AugmentConfig {
            scale_min: 0.0,
            ..AugmentConfig::default()
        },
        AugmentConfig {
            scale_min: 2.0,
            scale_max: 1.0,
            ..AugmentConfig::default()
        },
        AugmentConfig {
            max_rotation_deg: f64::NAN,
            ..AugmentConfig::default()
        },
        AugmentConfig {
            brightness: -1.0,
            ..AugmentConfig::default()
        },
    ];
    for c in bad {
        let e = c.validate().unwrap_err().to_string();
        assert!(e.contains("augmentation ranges"), "{e}");
    }
    assert!(InPlaneWarp::new([0.0, 1.0, 1.0, 1.0, 10.0, 10.0], 1.0, 0.0).is_err());
    assert!(InPlaneWarp::new(CAM, f64::NAN, 0.0).is_err());
    assert!(InPlaneWarp::new(CAM, 1.0, f64::INFINITY).is_err());
    // an image whose size disagrees with its camera
    let (rgb, img, xfeat) = room_frame(320, 240);
    let small = image::imageops::crop_imm(&rgb, 0, 0, 100, 100).to_image();
    let e = augment(&img, &small, &xfeat, &Augmentation::identity(), 4.0, "x")
        .unwrap_err()
        .to_string();
    assert!(e.contains("100x100"), "{e}");
}
