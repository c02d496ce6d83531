//! Property tests of PnP (issue 4): noise-free minimal samples give the exact pose back (1e-9) over
//! random configurations; with noise and outliers the estimate converges to the truth; the result
//! does not depend on the rayon pool.

mod common;

use descsynth::geometry::camera::Camera;
use descsynth::geometry::pose::{center_error, rotation_error, CamFromWorld};
use descsynth::geometry::quaternion::Quat;
use descsynth::pnp::{estimate_absolute_pose, p3p::p3p, RansacOptions};
use descsynth::util::rng::Rng;
use descsynth::util::workloads::pnp_correspondences;
use nalgebra::{Vector2, Vector3};
use proptest::prelude::*;

fn camera() -> Camera {
    Camera::pinhole(640, 480, 525.0, 525.0, 320.0, 240.0).unwrap()
}

fn pose_from(seed: u64) -> CamFromWorld<f64> {
    let mut rng = Rng::new(seed);
    let q = Quat::new(rng.normal(), rng.normal(), rng.normal(), rng.normal())
        .normalized()
        .unwrap();
    CamFromWorld::from_quat(
        &q,
        Vector3::new(3.0 * rng.normal(), 3.0 * rng.normal(), 3.0 * rng.normal()),
    )
}

/// n points seen by the camera (pixels inside the image, depth 0.5..8 m), `outliers` share of them
/// with a random pixel, Gaussian pixel noise `noise`.
fn scene(
    seed: u64,
    n: usize,
    outliers: f64,
    noise: f64,
) -> (Vec<Vector2<f64>>, Vec<Vector3<f64>>, CamFromWorld<f64>) {
    let gt = pose_from(seed);
    let mut rng = Rng::new(seed ^ 0xABCD);
    let (p2, p3) = pnp_correspondences(&mut rng, &gt, n, (0.5, 8.0), outliers, noise);
    (p2, p3, gt)
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 256, ..ProptestConfig::default() })]

    #[test]
    fn p3p_returns_the_exact_pose_of_a_noise_free_triple(seed in any::<u64>()) {
        let gt = pose_from(seed);
        let mut rng = Rng::new(seed.wrapping_add(1));
        let mut y = [Vector3::zeros(); 3];
        let mut x = [Vector3::zeros(); 3];
        for k in 0..3 {
            let pc = Vector3::new(rng.uniform_range(-2.0, 2.0), rng.uniform_range(-2.0, 2.0), rng.uniform_range(0.5, 8.0));
            y[k] = pc / pc.norm();
            x[k] = gt.inverse().transform_point(&pc);
        }
        // Skip near-degenerate triangles (area tiny against the side lengths): ill-posed.
        let area = (x[0] - x[1]).cross(&(x[0] - x[2])).norm();
        let side = (x[0] - x[1]).norm().max((x[0] - x[2]).norm()).max((x[1] - x[2]).norm());
        prop_assume!(area > 0.05 * side * side);
        let mut out = Vec::new();
        p3p(&y, &x, &mut out);
        prop_assert!(!out.is_empty());
        let scale = 1.0 + gt.translation.norm();
        let best = out.iter().map(|p| ((p.rotation - gt.rotation).norm(), (p.translation - gt.translation).norm() / scale))
            .fold((f64::INFINITY, f64::INFINITY), |a, b| if a.0 + a.1 < b.0 + b.1 { a } else { b });
        prop_assert!(best.0 < 1e-9 && best.1 < 1e-9, "best {:?} of {} solutions", best, out.len());
        // Every solution reprojects the three points exactly.
        for p in &out {
            for k in 0..3 {
                let b = p.transform_point(&x[k]);
                prop_assert!(b.z > 0.0);
                prop_assert!((b / b.norm() - y[k]).norm() < 1e-7);
            }
        }
    }

    #[test]
    fn ransac_is_exact_without_noise(seed in any::<u64>(), n in 4usize..60) {
        let (p2, p3, gt) = scene(seed, n, 0.0, 0.0);
        let r = estimate_absolute_pose(&p2, &p3, &camera(), &RansacOptions { min_iterations: 50, ..RansacOptions::default() }).unwrap();
        prop_assert!(rotation_error(&r.pose, &gt) < 1e-9, "rot {}", rotation_error(&r.pose, &gt));
        prop_assert!(center_error(&r.pose, &gt) < 1e-9 * (1.0 + gt.center().norm()), "centre {}", center_error(&r.pose, &gt));
        prop_assert_eq!(r.num_inliers, n);
    }
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 24, ..ProptestConfig::default() })]

    #[test]
    fn ransac_converges_with_noise_and_outliers(seed in any::<u64>(), outliers in 0.0f64..0.7, noise in 0.0f64..2.0) {
        let (p2, p3, gt) = scene(seed, 400, outliers, noise);
        let r = estimate_absolute_pose(&p2, &p3, &camera(), &RansacOptions::default()).unwrap();
        // 1 px at 525 px focal and up to 8 m depth: well below 2 cm and 0.2 deg with >= 120 inliers.
        prop_assert!(center_error(&r.pose, &gt) < 0.02, "centre {}", center_error(&r.pose, &gt));
        prop_assert!(rotation_error(&r.pose, &gt).to_degrees() < 0.2);
        let true_inliers = 400 - (outliers * 400.0).ceil() as usize;
        prop_assert!(r.num_inliers >= true_inliers * 95 / 100, "{} of {}", r.num_inliers, true_inliers);
    }
}

#[test]
fn same_seed_same_bits_for_any_thread_count() {
    let (p2, p3, _) = scene(99, 800, 0.5, 1.0);
    let run = |threads: usize| {
        common::with_threads(threads, || {
            estimate_absolute_pose(
                &p2,
                &p3,
                &camera(),
                &RansacOptions {
                    seed: 5,
                    ..RansacOptions::default()
                },
            )
            .unwrap()
        })
    };
    let (a, b, c) = (run(1), run(2), run(1));
    for r in [&b, &c] {
        assert_eq!(
            common::bits(a.pose.rotation.as_slice()),
            common::bits(r.pose.rotation.as_slice())
        );
        assert_eq!(
            common::bits(a.pose.translation.as_slice()),
            common::bits(r.pose.translation.as_slice())
        );
        assert_eq!(a.inliers, r.inliers);
        assert_eq!(a.iterations, r.iterations);
        assert_eq!(a.score.to_bits(), r.score.to_bits());
    }
    // A different seed draws different samples (the answer may still agree to rounding).
    let d = estimate_absolute_pose(
        &p2,
        &p3,
        &camera(),
        &RansacOptions {
            seed: 6,
            ..RansacOptions::default()
        },
    )
    .unwrap();
    assert!(center_error(&d.pose, &a.pose) < 0.01);
}

#[test]
fn simple_radial_points_are_undistorted() {
    let cam = Camera::simple_radial(640, 480, 500.0, 319.5, 239.5, -0.1).unwrap();
    let gt = pose_from(4);
    let mut rng = Rng::new(8);
    let (mut p2, mut p3) = (vec![], vec![]);
    for _ in 0..200 {
        let pc = Vector3::new(
            rng.uniform_range(-0.5, 0.5),
            rng.uniform_range(-0.4, 0.4),
            1.0,
        ) * rng.uniform_range(1.0, 5.0);
        p2.push(cam.project(&pc).unwrap());
        p3.push(gt.inverse().transform_point(&pc));
    }
    let r = estimate_absolute_pose(
        &p2,
        &p3,
        &cam,
        &RansacOptions {
            min_iterations: 20,
            ..RansacOptions::default()
        },
    )
    .unwrap();
    assert!(rotation_error(&r.pose, &gt) < 1e-9);
    assert!(center_error(&r.pose, &gt) < 1e-9 * (1.0 + gt.center().norm()));
    // Treating the same pixels as pinhole is measurably wrong: the undistortion matters.
    let pin = Camera::pinhole(640, 480, 500.0, 500.0, 319.5, 239.5).unwrap();
    let w = estimate_absolute_pose(
        &p2,
        &p3,
        &pin,
        &RansacOptions {
            min_iterations: 20,
            ..RansacOptions::default()
        },
    )
    .unwrap();
    assert!(center_error(&w.pose, &gt) > 1e-3);
}
