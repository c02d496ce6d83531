//! Bad input to PnP gives a typed error or "no pose found" with a reason, never a panic or an
//! invented pose (issue 4).

use descsynth::geometry::camera::{Camera, CameraModel};
use descsynth::pnp::{
    estimate_absolute_pose, estimate_absolute_pose_reliable, filter_by_reliability, PnpError,
    RansacOptions,
};
use nalgebra::{Vector2, Vector3};

fn camera() -> Camera {
    Camera::pinhole(640, 480, 525.0, 525.0, 320.0, 240.0).unwrap()
}

fn good(n: usize) -> (Vec<Vector2<f64>>, Vec<Vector3<f64>>) {
    let mut p2 = vec![];
    let mut p3 = vec![];
    for i in 0..n {
        let (u, v) = (20.0 + (i * 37 % 600) as f64, 20.0 + (i * 53 % 440) as f64);
        let d = 1.0 + (i % 5) as f64;
        p2.push(Vector2::new(u, v));
        p3.push(Vector3::new(
            (u - 320.0) / 525.0 * d,
            (v - 240.0) / 525.0 * d,
            d,
        ));
    }
    (p2, p3)
}

fn opts() -> RansacOptions {
    RansacOptions {
        min_iterations: 20,
        ..RansacOptions::default()
    }
}

#[test]
fn fewer_than_four_points() {
    let (p2, p3) = good(3);
    assert_eq!(
        estimate_absolute_pose(&p2, &p3, &camera(), &opts()),
        Err(PnpError::TooFewPoints { got: 3, need: 4 })
    );
    assert!(matches!(
        estimate_absolute_pose(&[], &[], &camera(), &opts()),
        Err(PnpError::TooFewPoints { got: 0, .. })
    ));
}

#[test]
fn mismatched_lengths() {
    let (p2, p3) = good(10);
    assert_eq!(
        estimate_absolute_pose(&p2, &p3[..9], &camera(), &opts()),
        Err(PnpError::LengthMismatch {
            points2d: 10,
            points3d: 9
        })
    );
}

#[test]
fn nan_and_infinite_coordinates() {
    let (mut p2, mut p3) = good(10);
    p2[4].x = f64::NAN;
    assert_eq!(
        estimate_absolute_pose(&p2, &p3, &camera(), &opts()),
        Err(PnpError::NonFinite {
            what: "2D point",
            index: 4
        })
    );
    p2[4].x = 3.0;
    p3[7].z = f64::INFINITY;
    assert_eq!(
        estimate_absolute_pose(&p2, &p3, &camera(), &opts()),
        Err(PnpError::NonFinite {
            what: "3D point",
            index: 7
        })
    );
}

#[test]
fn collinear_and_coincident_points() {
    let p3: Vec<_> = (0..20)
        .map(|i| Vector3::new(0.1 * i as f64, 0.05 * i as f64, 3.0))
        .collect();
    let p2: Vec<_> = p3
        .iter()
        .map(|p| Vector2::new(525.0 * p.x / p.z + 320.0, 525.0 * p.y / p.z + 240.0))
        .collect();
    let e = estimate_absolute_pose(&p2, &p3, &camera(), &opts()).unwrap_err();
    assert!(
        matches!(e, PnpError::Degenerate(ref s) if s.contains("line")),
        "{e}"
    );
    let same = vec![Vector3::new(1.0, 2.0, 3.0); 20];
    let e = estimate_absolute_pose(&p2, &same, &camera(), &opts()).unwrap_err();
    assert!(
        matches!(e, PnpError::Degenerate(ref s) if s.contains("coincide")),
        "{e}"
    );
    // far from the origin the centroid does not round-trip (0.1 + 1e8 summed 20 times and divided
    // by 20): the offsets are rounding, not a line; and near 1e200 the covariance overflowed
    for same in [
        vec![Vector3::new(1e8 + 0.1, 2.3, 3.7); 20],
        vec![Vector3::new(1e200, -3e200, 2e200); 20],
    ] {
        let e = estimate_absolute_pose(&p2, &same, &camera(), &opts()).unwrap_err();
        assert!(
            matches!(e, PnpError::Degenerate(ref s) if s.contains("coincide")),
            "{e}"
        );
    }
    let far_line: Vec<_> = p3.iter().map(|p| p * 1e200).collect();
    let e = estimate_absolute_pose(&p2, &far_line, &camera(), &opts()).unwrap_err();
    assert!(
        matches!(e, PnpError::Degenerate(ref s) if s.contains("line")),
        "{e}"
    );
    // a plane scaled by 1e200 is neither
    let far_plane: Vec<_> = (0..20)
        .map(|i| Vector3::new((i % 5) as f64, (i / 5) as f64, 3.0) * 1e200)
        .collect();
    let r = estimate_absolute_pose(&p2, &far_plane, &camera(), &opts());
    assert!(!matches!(r, Err(PnpError::Degenerate(_))), "{r:?}");
}

#[test]
fn points_behind_the_camera_give_no_pose() {
    // Random points seen through their pixels but mirrored through the camera centre (z < 0): the
    // mirrored configuration is a reflection of the true one, so no rotation explains more than a
    // minimal sample.
    let mut rng = descsynth::util::rng::Rng::new(17);
    let (mut p2, mut mirrored) = (vec![], vec![]);
    for _ in 0..40 {
        let (u, v, d) = (
            rng.uniform_range(0.0, 640.0),
            rng.uniform_range(0.0, 480.0),
            rng.uniform_range(1.0, 6.0),
        );
        p2.push(Vector2::new(u, v));
        mirrored.push(-Vector3::new(
            (u - 320.0) / 525.0 * d,
            (v - 240.0) / 525.0 * d,
            d,
        ));
    }
    // With a 12 px threshold a handful of the 40 random points can agree with some pose by chance
    // (that pose is then a real, if meaningless, consensus); at 2 px and 6 required inliers chance
    // agreement is negligible and only the mirrored geometry is left.
    let strict = RansacOptions {
        max_reproj_error: 2.0,
        min_inliers: 6,
        ..opts()
    };
    match estimate_absolute_pose(&p2, &mirrored, &camera(), &strict) {
        Err(PnpError::NoPoseFound(why)) => assert!(why.contains("inliers"), "{why}"),
        other => panic!("expected NoPoseFound, got {other:?}"),
    }
}

#[test]
fn zero_or_negative_focal_length() {
    let (p2, p3) = good(10);
    for f in [0.0, -525.0, f64::NAN] {
        // Built without the checking constructor, as a deserialised camera could be.
        let cam = Camera {
            width: 640,
            height: 480,
            model: CameraModel::Pinhole {
                fx: f,
                fy: 525.0,
                cx: 320.0,
                cy: 240.0,
            },
        };
        assert!(matches!(
            estimate_absolute_pose(&p2, &p3, &cam, &opts()),
            Err(PnpError::BadCamera(_))
        ));
    }
}

#[test]
fn bad_options() {
    let (p2, p3) = good(10);
    for o in [
        RansacOptions {
            max_reproj_error: 0.0,
            ..opts()
        },
        RansacOptions {
            confidence: 1.0,
            ..opts()
        },
        RansacOptions {
            max_iterations: 0,
            min_iterations: 0,
            ..opts()
        },
    ] {
        assert!(matches!(
            estimate_absolute_pose(&p2, &p3, &camera(), &o),
            Err(PnpError::BadOptions(_))
        ));
    }
}

#[test]
fn pure_outliers_give_no_pose_not_an_invented_one() {
    // 2D points unrelated to the 3D points and only 5 of them: any pose fits just its sample.
    let (_, p3) = good(5);
    let p2 = vec![
        Vector2::new(10.0, 400.0),
        Vector2::new(600.0, 20.0),
        Vector2::new(320.0, 30.0),
        Vector2::new(50.0, 50.0),
        Vector2::new(500.0, 470.0),
    ];
    match estimate_absolute_pose(&p2, &p3, &camera(), &opts()) {
        Err(PnpError::NoPoseFound(why)) => assert!(why.contains("inliers"), "{why}"),
        other => panic!("expected NoPoseFound, got {other:?}"),
    }
}

#[test]
fn reliability_filter() {
    assert_eq!(
        filter_by_reliability(&[0.1, 0.6, 0.9, 0.59], 0.6).unwrap(),
        vec![1, 2]
    );
    assert!(matches!(
        filter_by_reliability(&[0.1, f64::NAN], 0.6),
        Err(PnpError::NonFinite {
            what: "reliability",
            index: 1
        })
    ));
    let (mut p2, p3) = good(40);
    // Corrupt the first 10 (low reliability): the filter must drop them.
    for p in p2.iter_mut().take(10) {
        p.x = 639.0 - p.x;
    }
    let rel: Vec<f64> = (0..40).map(|i| if i < 10 { 0.1 } else { 0.95 }).collect();
    let r = estimate_absolute_pose_reliable(&p2, &p3, &rel, 0.6, &camera(), &opts()).unwrap();
    assert_eq!(r.inliers.len(), 40);
    assert!(r.inliers[..10].iter().all(|b| !b));
    assert_eq!(r.num_inliers, 30);
    assert!(
        r.pose.translation.norm() < 1e-9
            && (r.pose.rotation - nalgebra::Matrix3::identity()).norm() < 1e-9
    );
    // Too few reliable points is an error, not a pose.
    let rel_low = vec![0.1; 40];
    assert!(matches!(
        estimate_absolute_pose_reliable(&p2, &p3, &rel_low, 0.6, &camera(), &opts()),
        Err(PnpError::TooFewPoints { got: 0, .. })
    ));
}
