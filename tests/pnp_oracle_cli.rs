//! `descsynth oracle pnp` through the binary: the JSON contract of issue 4, and the poses on
//! poselib's problems (committed fixture and, when set, `$DESCSYNTH_REFERENCE/pnp`).

mod common;

use std::path::PathBuf;

use descsynth::io::npz::{NdArray, Npz};
use nalgebra::{Matrix3, Vector3};

fn tmp(name: &str) -> PathBuf {
    common::tmp_dir(&format!("pnp-cli-{name}"))
}

fn write_problems(path: &std::path::Path) -> Vec<(Matrix3<f64>, Vector3<f64>)> {
    let mut npz = Npz::new();
    let mut truth = vec![];
    for i in 0..2 {
        let a = 0.1 + 0.2 * i as f64;
        let r = *nalgebra::Rotation3::from_euler_angles(a, -a, 0.5 * a).matrix();
        let t = Vector3::new(0.1 * i as f64, -0.2, 0.3);
        let (mut p2, mut p3) = (vec![], vec![]);
        for k in 0..50 {
            let (u, v, d) = (
                10.0 + (k * 67 % 620) as f64,
                10.0 + (k * 29 % 460) as f64,
                1.0 + (k % 7) as f64 * 0.5,
            );
            let pc = Vector3::new((u - 320.0) / 525.0 * d, (v - 240.0) / 525.0 * d, d);
            let pw = r.transpose() * (pc - t);
            p2.extend([u, v]);
            p3.extend([pw.x, pw.y, pw.z]);
        }
        npz.insert(&format!("p{i}_points2D"), NdArray::f64(&[50, 2], p2));
        npz.insert(&format!("p{i}_points3D"), NdArray::f64(&[50, 3], p3));
        truth.push((r, t));
    }
    npz.write(path).unwrap();
    truth
}

#[test]
fn oracle_pnp_writes_the_contract_json() {
    let dir = tmp("ok");
    let input = dir.join("in.npz");
    let output = dir.join("out.json");
    let truth = write_problems(&input);
    common::run_ok(common::oracle(true, ["pnp"], &input, &output).args([
        "--camera",
        "525,320,240",
        "--threshold",
        "12",
        "--seed",
        "3",
    ]));
    let v: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&output).unwrap()).unwrap();
    let list = v.as_array().unwrap();
    assert_eq!(list.len(), 2);
    for (i, (e, (r, t))) in list.iter().zip(&truth).enumerate() {
        assert_eq!(e["problem"].as_u64().unwrap() as usize, i);
        assert_eq!(e["num_inliers"].as_u64().unwrap(), 50);
        assert!(e["iterations"].as_u64().unwrap() > 0);
        assert!(e["ms"].as_f64().unwrap() >= 0.0);
        for a in 0..3 {
            for b in 0..3 {
                assert!((e["R"][a][b].as_f64().unwrap() - r[(a, b)]).abs() < 1e-9);
            }
            assert!((e["t"][a].as_f64().unwrap() - t[a]).abs() < 1e-9);
        }
    }
}

#[test]
fn oracle_pnp_rejects_bad_arguments_with_one_line() {
    let dir = tmp("bad");
    let input = dir.join("in.npz");
    write_problems(&input);
    let err = common::run_err(
        common::oracle(false, ["pnp"], &input, &dir.join("o.json"))
            .args(["--camera", "-5,320,240"]),
    );
    assert!(err.contains("focal") || err.contains("camera"), "{err}");
    let err = common::run_err(
        common::oracle(
            false,
            ["pnp"],
            &dir.join("missing.npz"),
            &dir.join("o.json"),
        )
        .args(["--camera", "525,320,240"]),
    );
    assert!(!err.contains("panicked"), "{err}");
}

#[test]
fn oracle_pnp_on_the_reference_problems() {
    for src in common::sources("pnp") {
        let input = src.path("pnp_problems_f64.npz");
        let output = tmp("ref").join("out.json");
        common::run_ok(
            common::oracle(true, ["pnp"], &input, &output).args(["--camera", "525,320,240"]),
        );
        let v: serde_json::Value =
            serde_json::from_str(&std::fs::read_to_string(&output).unwrap()).unwrap();
        let list = v.as_array().unwrap();
        let meta: serde_json::Value =
            serde_json::from_str(&std::fs::read_to_string(src.path("pnp_problems.json")).unwrap())
                .unwrap();
        let problems = meta["problems"].as_array().unwrap();
        assert_eq!(list.len(), problems.len(), "{src}");
        let theirs = common::poselib_within_5cm_1deg(problems);
        let npz = Npz::read(&input).unwrap();
        let mut within = 0;
        for e in list {
            let i = e["problem"].as_u64().unwrap();
            if e["R"].is_null() {
                continue;
            }
            let (rg, _) = npz
                .get_f64(&format!("p{i}_R_gt"), &[Some(3), Some(3)])
                .unwrap();
            let (tg, _) = npz.get_f64(&format!("p{i}_t_gt"), &[Some(3)]).unwrap();
            let rg = Matrix3::from_row_slice(&rg);
            let tg = Vector3::new(tg[0], tg[1], tg[2]);
            let re = Matrix3::from_fn(|a, b| e["R"][a][b].as_f64().unwrap());
            let te = Vector3::from_fn(|a, _| e["t"][a].as_f64().unwrap());
            let dc = (re.transpose() * te - rg.transpose() * tg).norm();
            let ang = ((((re * rg.transpose()).trace() - 1.0) / 2.0).clamp(-1.0, 1.0))
                .acos()
                .to_degrees();
            within += (dc < 0.05 && ang < 1.0) as usize;
        }
        assert!(
            within >= theirs && theirs > 0,
            "{src}: {within} of {} within (5 cm, 1 deg), poselib {theirs}",
            list.len()
        );
    }
}
