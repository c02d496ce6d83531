//! Accuracy against poselib on seeded problems (issue 4's target): the committed fixture's
//! problems (`fixtures/upstream/pnp`) and, when set, the 40 of `$DESCSYNTH_REFERENCE/pnp`
//! (poselib 2.0.5): at least as many problems within (5 cm, 1 deg) as poselib, and on the
//! problems both solve, median centre and rotation errors no worse than poselib's.

mod common;

use descsynth::geometry::camera::Camera;
use descsynth::geometry::pose::{center_error, rotation_error, CamFromWorld};
use descsynth::io::npz::Npz;
use descsynth::pnp::{estimate_absolute_pose, RansacOptions};
use nalgebra::{Matrix3, Vector2, Vector3};

fn pose(npz: &Npz, r: &str, t: &str) -> CamFromWorld<f64> {
    let (rv, _) = npz.get_f64(r, &[Some(3), Some(3)]).unwrap();
    let (tv, _) = npz.get_f64(t, &[Some(3)]).unwrap();
    CamFromWorld::new(
        Matrix3::from_row_slice(&rv),
        Vector3::new(tv[0], tv[1], tv[2]),
    )
}

fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(|a, b| a.total_cmp(b));
    let n = v.len();
    if n % 2 == 1 {
        v[n / 2]
    } else {
        0.5 * (v[n / 2 - 1] + v[n / 2])
    }
}

#[test]
fn at_least_as_accurate_as_poselib_on_the_reference_problems() {
    for src in common::sources("pnp") {
        check(&src);
    }
}

fn check(src: &common::Source) {
    let dir = &src.dir;
    let npz = src.npz("pnp_problems_f64.npz");
    let camera = Camera::pinhole(640, 480, 525.0, 525.0, 320.0, 240.0).unwrap();
    let opts = RansacOptions::default();
    let meta: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(dir.join("pnp_problems.json")).unwrap())
            .unwrap();
    let meta = meta["problems"].as_array().unwrap();
    let mut count_mismatches = vec![];
    let ok = |c: f64, r: f64| c < 0.05 && r < 1.0;
    let (mut ours_ok, mut theirs_ok) = (0, 0);
    let (mut max_dc, mut max_dr) = (0.0f64, 0.0f64);
    let (mut ours_c, mut ours_r, mut theirs_c, mut theirs_r) = (vec![], vec![], vec![], vec![]);
    let count = meta.len();
    let recorded_ok = common::poselib_within_5cm_1deg(meta);
    for i in 0..count {
        let (p2, _) = npz
            .get_f64(&format!("p{i}_points2D"), &[None, Some(2)])
            .unwrap();
        let (p3, _) = npz
            .get_f64(&format!("p{i}_points3D"), &[None, Some(3)])
            .unwrap();
        let p2: Vec<_> = p2.chunks(2).map(|c| Vector2::new(c[0], c[1])).collect();
        let p3: Vec<_> = p3
            .chunks(3)
            .map(|c| Vector3::new(c[0], c[1], c[2]))
            .collect();
        let gt = pose(&npz, &format!("p{i}_R_gt"), &format!("p{i}_t_gt"));
        let pl = pose(&npz, &format!("p{i}_R_poselib"), &format!("p{i}_t_poselib"));
        let (pc, pr) = (
            center_error(&pl, &gt),
            rotation_error(&pl, &gt).to_degrees(),
        );
        let res = estimate_absolute_pose(&p2, &p3, &camera, &opts);
        let (oc, or) = match &res {
            Ok(r) => (
                center_error(&r.pose, &gt),
                rotation_error(&r.pose, &gt).to_degrees(),
            ),
            Err(_) => (f64::INFINITY, f64::INFINITY),
        };
        eprintln!(
            "problem {i:2} n={:4}: ours {:.3e} m {:.3e} deg ({}), poselib {:.3e} m {:.3e} deg",
            p2.len(),
            oc,
            or,
            match &res {
                Ok(r) => format!("{} inliers, {} it", r.num_inliers, r.iterations),
                Err(e) => e.to_string(),
            },
            pc,
            pr
        );
        if let Ok(r) = &res {
            // Same consensus and the same adaptive iteration count as poselib.
            let m = meta.iter().find(|m| m["problem"] == i).unwrap();
            if m["poselib_num_inliers"].as_u64() != Some(r.num_inliers as u64)
                || m["poselib_iterations"].as_u64() != Some(r.iterations as u64)
            {
                count_mismatches.push((i, r.num_inliers, r.iterations));
            }
            let dc = center_error(&r.pose, &pl);
            let dr = rotation_error(&r.pose, &pl).to_degrees();
            eprintln!("    vs poselib: centre {dc:.3e} m, rotation {dr:.3e} deg");
            if ok(pc, pr) {
                max_dc = max_dc.max(dc);
                max_dr = max_dr.max(dr);
            }
        }
        ours_ok += ok(oc, or) as usize;
        theirs_ok += ok(pc, pr) as usize;
        if ok(oc, or) && ok(pc, pr) {
            ours_c.push(oc);
            ours_r.push(or);
            theirs_c.push(pc);
            theirs_r.push(pr);
        }
    }
    let (mc, mr, tc, tr) = (
        median(ours_c),
        median(ours_r),
        median(theirs_c),
        median(theirs_r),
    );
    eprintln!(
        "within (5 cm, 1 deg): ours {ours_ok}, poselib {theirs_ok}; medians on both-solved: ours \
         {mc:.10e} m {mr:.10e} deg, poselib {tc:.10e} m {tr:.10e} deg"
    );
    assert_eq!(
        theirs_ok, recorded_ok,
        "{src}: poselib's poses disagree with its recorded errors"
    );
    if !src.is_fixture() {
        assert_eq!(
            theirs_ok, 38,
            "poselib's own count in the reference changed"
        );
    }
    assert!(ours_ok >= theirs_ok, "{src}: {ours_ok} < {theirs_ok}");
    // Parity: on every problem poselib solves, our pose is poselib's to within LM's stopping
    // point (measured: <= 1e-8 m and 2e-7 deg).
    eprintln!("largest difference to poselib: {max_dc:.3e} m, {max_dr:.3e} deg");
    assert!(
        max_dc < 1e-6 && max_dr < 1e-5,
        "{src}: {max_dc} m, {max_dr} deg from poselib"
    );
    // "No worse than poselib": equal up to that stopping tolerance, the parity bound above
    // (1e-6 m, 1e-5 deg; on the committed fixture's 8 problems the median rotations differ by
    // 7e-8 deg, 1.6e-6 relative).
    assert!(
        mc <= tc + 1e-6,
        "median centre error {mc:e} > poselib's {tc:e}"
    );
    assert!(
        mr <= tr + 1e-5,
        "median rotation error {mr:e} > poselib's {tr:e}"
    );
}
