//! `--convention upstream` against the pose synthesis of the paper's published script
//! (DescriptorSynthesis4Feat2Map `src/create_novel_pose.py`, `generate_camera_poses_2`), run in
//! Python on 21 training poses by `benches/peer/upstream_novel_poses.py`: the fixture in
//! `fixtures/upstream/poses/` (README there). Pose for pose, including the pairs the script drops
//! and its unnormalised quaternions, through the library, `oracle poses` and `poses synth`.

use descsynth::geometry::quaternion::Quat;
use descsynth::geometry::upstream::{
    synthesize_poses_upstream, UpstreamOptions, UpstreamSynthesis,
};
use descsynth::io::npz::Npz;
use nalgebra::Vector3;
use std::collections::HashMap;
use std::path::{Path, PathBuf};
use std::process::Command;

/// Largest accepted component difference. The fixture agrees bit for bit on the machine that made
/// it (OpenBLAS ddot with FMA, glibc libm); a libm one ulp apart stays well inside this.
const TOL: f64 = 1e-15;

fn fixture() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("fixtures/upstream/poses")
}

fn tmp(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!(
        "descsynth-upstream-poses-{}-{name}",
        std::process::id()
    ));
    std::fs::create_dir_all(&d).unwrap();
    d
}

fn ints(z: &Npz, name: &str) -> Vec<usize> {
    z.get(name)
        .unwrap()
        .to_i64_vec()
        .unwrap()
        .into_iter()
        .map(|v| usize::try_from(v).unwrap())
        .collect()
}

fn floats(z: &Npz, name: &str) -> Vec<f64> {
    z.get(name).unwrap().to_f64_vec()
}

/// One synthesised pose: (w, x, y, z, tx, ty, tz), keyed by (ref_i, ref_j, sample).
type Poses = HashMap<(usize, usize, usize), [f64; 7]>;

struct Expected {
    top_k: usize,
    n: usize,
    /// Output order of the script.
    keys: Vec<(usize, usize, usize)>,
    poses: Poses,
    nearest: Vec<Vec<usize>>,
    dropped: Vec<(usize, usize, i64)>,
}

fn poses_of(z: &Npz) -> (Vec<(usize, usize, usize)>, Poses) {
    let (ri, rj, s) = (ints(z, "ref_i"), ints(z, "ref_j"), ints(z, "sample"));
    let (q, t) = (floats(z, "quaternions"), floats(z, "translations"));
    let keys: Vec<_> = (0..ri.len()).map(|m| (ri[m], rj[m], s[m])).collect();
    let poses = keys
        .iter()
        .enumerate()
        .map(|(m, &k)| {
            let c = &q[4 * m..4 * m + 4];
            let d = &t[3 * m..3 * m + 3];
            (k, [c[0], c[1], c[2], c[3], d[0], d[1], d[2]])
        })
        .collect();
    (keys, poses)
}

fn expected() -> Expected {
    let z = Npz::read(&fixture().join("expected.npz")).unwrap();
    let (keys, poses) = poses_of(&z);
    let top_k = ints(&z, "top_k")[0];
    let near = ints(&z, "nearest");
    let reasons = z.get("dropped_reason").unwrap().to_i64_vec().unwrap();
    let (di, dj) = (ints(&z, "dropped_i"), ints(&z, "dropped_j"));
    Expected {
        top_k,
        n: ints(&z, "num_samples")[0],
        keys,
        poses,
        nearest: near.chunks(top_k).map(<[usize]>::to_vec).collect(),
        dropped: (0..di.len()).map(|d| (di[d], dj[d], reasons[d])).collect(),
    }
}

fn input() -> (Vec<Quat<f64>>, Vec<Vector3<f64>>) {
    let z = Npz::read(&fixture().join("input.npz")).unwrap();
    let (q, t) = (floats(&z, "quaternions"), floats(&z, "translations"));
    (
        q.chunks(4)
            .map(|c| Quat::new(c[0], c[1], c[2], c[3]))
            .collect(),
        t.chunks(3)
            .map(|c| Vector3::new(c[0], c[1], c[2]))
            .collect(),
    )
}

fn ours(e: &Expected) -> UpstreamSynthesis<f64> {
    let (q, t) = input();
    synthesize_poses_upstream(
        &q,
        &t,
        &UpstreamOptions {
            top_k: e.top_k,
            num_samples: e.n,
        },
    )
    .unwrap()
}

/// Same keys, and every component within [`TOL`]; returns (max difference, bit-identical values).
fn compare(what: &str, expected: &Poses, actual: &Poses) -> (f64, usize) {
    assert_eq!(actual.len(), expected.len(), "{what}: number of poses");
    let (mut worst, mut same) = (0.0f64, 0);
    for (k, e) in expected {
        let a = actual
            .get(k)
            .unwrap_or_else(|| panic!("{what}: pose (ref_i, ref_j, sample) = {k:?} missing"));
        for c in 0..7 {
            let d = (a[c] - e[c]).abs();
            assert!(
                d <= TOL,
                "{what}: pose {k:?} component {c}: {} vs {}",
                a[c],
                e[c]
            );
            worst = worst.max(d);
            same += usize::from(a[c].to_bits() == e[c].to_bits());
        }
    }
    (worst, same)
}

#[test]
fn the_fixture_exercises_every_special_case() {
    let e = expected();
    let reasons: Vec<i64> = e.dropped.iter().map(|d| d.2).collect();
    assert!(reasons.contains(&0) && reasons.contains(&1), "{reasons:?}");
    let norms: Vec<f64> = e
        .poses
        .values()
        .map(|p| (p[0] * p[0] + p[1] * p[1] + p[2] * p[2] + p[3] * p[3]).sqrt())
        .collect();
    assert!(
        norms.iter().any(|&n| n < 0.99),
        "no clearly unnormalised quaternion"
    );
    assert!(e.poses.values().any(|p| p[0] < 0.0), "no negative w");
    // the per-axis arange leaves the segment: some sample is off the line t_i -> t_j
    let (_, t) = input();
    let off = e.poses.iter().any(|(&(i, j, _), p)| {
        let d = t[j] - t[i];
        let r = Vector3::new(p[4], p[5], p[6]) - t[i];
        r.cross(&d).norm() > 1e-3 * d.norm()
    });
    assert!(off, "every sample lies on its segment");
    assert_eq!(e.keys.len(), e.poses.len(), "duplicate keys in the fixture");
}

#[test]
fn library_reproduces_the_script_pose_for_pose() {
    let e = expected();
    let s = ours(&e);
    let actual: Poses = s
        .poses
        .iter()
        .map(|u| {
            let (q, t) = (u.qvec, u.tvec);
            (
                (u.ref_i, u.ref_j, u.sample),
                [q.w, q.x, q.y, q.z, t.x, t.y, t.z],
            )
        })
        .collect();
    let (worst, same) = compare("library", &e.poses, &actual);
    eprintln!(
        "library vs script: {} poses, max difference {worst:e}, {same} of {} values bit-identical",
        e.poses.len(),
        7 * e.poses.len()
    );
    // the slerp parameter is s / N
    for u in &s.poses {
        assert_eq!(u.t, u.sample as f64 / e.n as f64);
    }
    // neighbour sets (the script's argpartition order is unspecified: compare sorted)
    let near: Vec<Vec<usize>> = s
        .nearest
        .iter()
        .map(|v| {
            let mut v = v.clone();
            v.sort_unstable();
            v
        })
        .collect();
    assert_eq!(near, e.nearest);
    // the dropped pairs and why
    let mut dropped: Vec<(usize, usize, i64)> = s
        .dropped
        .iter()
        .map(|d| (d.ref_i, d.ref_j, d.reason.code()))
        .collect();
    let mut want = e.dropped.clone();
    dropped.sort_unstable();
    want.sort_unstable();
    assert_eq!(dropped, want);
    // output order: frames in input order, as the script
    let frames: Vec<usize> = s.poses.iter().map(|u| u.ref_i).collect();
    let want_frames: Vec<usize> = e.keys.iter().map(|k| k.0).collect();
    assert_eq!(frames, want_frames);
}

#[test]
fn oracle_poses_cli_writes_the_scripts_poses() {
    let e = expected();
    let d = tmp("oracle");
    let out = d.join("out.npz");
    let st = Command::new(env!("CARGO_BIN_EXE_descsynth"))
        .args(["oracle", "poses", "--convention", "upstream", "--input"])
        .arg(fixture().join("input.npz"))
        .arg("--output")
        .arg(&out)
        .args(["--k", &e.top_k.to_string(), "--n", &e.n.to_string()])
        .status()
        .unwrap();
    assert!(st.success());
    let z = Npz::read(&out).unwrap();
    let (_, poses) = poses_of(&z);
    compare("oracle poses", &e.poses, &poses);
    let delta = floats(&z, "delta");
    let sample = ints(&z, "sample");
    for (dl, s) in delta.iter().zip(&sample) {
        assert_eq!(*dl, *s as f64 / e.n as f64);
    }
    // rotations are those of the normalised quaternions
    let (q, r) = (floats(&z, "quaternions"), floats(&z, "rotations"));
    for m in 0..sample.len() {
        let c = &q[4 * m..4 * m + 4];
        let rot = Quat::new(c[0], c[1], c[2], c[3])
            .normalized()
            .unwrap()
            .to_rotation_matrix();
        for a in 0..3 {
            for b in 0..3 {
                assert!((rot[(a, b)] - r[9 * m + 3 * a + b]).abs() < 1e-15);
            }
        }
    }
    assert_eq!(ints(&z, "dropped_i").len(), e.dropped.len());
    assert_eq!(z.get("neighbours").unwrap().shape(), vec![21, e.top_k]);
    // --dedup has no meaning for the script
    let st = Command::new(env!("CARGO_BIN_EXE_descsynth"))
        .args([
            "oracle",
            "poses",
            "--convention",
            "upstream",
            "--dedup",
            "--input",
        ])
        .arg(fixture().join("input.npz"))
        .arg("--output")
        .arg(d.join("bad.npz"))
        .output()
        .unwrap();
    assert!(!st.status.success());
    assert!(String::from_utf8_lossy(&st.stderr).contains("--convention paper only"));
    let _ = std::fs::remove_dir_all(&d);
}

#[test]
fn poses_synth_cli_writes_the_scripts_csv() {
    let e = expected();
    let d = tmp("synth");
    let out = d.join("synth.txt");
    let st = Command::new(env!("CARGO_BIN_EXE_descsynth"))
        .args(["poses", "synth", "--convention", "upstream", "--poses"])
        .arg(fixture().join("input.txt"))
        .args(["--k", &e.top_k.to_string(), "--n", &e.n.to_string()])
        .arg("--out")
        .arg(&out)
        .status()
        .unwrap();
    assert!(st.success());
    let names: Vec<String> = std::fs::read_to_string(fixture().join("input.txt"))
        .unwrap()
        .lines()
        .filter_map(|l| l.split_whitespace().next().map(String::from))
        .collect();
    let index: HashMap<&str, usize> = names
        .iter()
        .enumerate()
        .map(|(i, n)| (n.as_str(), i))
        .collect();
    let csv = std::fs::read_to_string(format!("{}.upstream.csv", out.display())).unwrap();
    let mut lines = csv.lines();
    assert_eq!(
        lines.next(),
        Some("name,qw,qx,qy,qz,tx,ty,tz,ref_name,ref_name2")
    );
    let mut poses = Poses::new();
    for l in lines {
        let f: Vec<&str> = l.split(',').collect();
        assert_eq!(f.len(), 10, "{l}");
        let (i, j) = (index[f[8]], index[f[9]]);
        let s: usize = f[0]
            .strip_prefix("synthetic_")
            .and_then(|r| r.split("from_").next())
            .unwrap()
            .parse()
            .unwrap();
        // the script's own naming
        assert_eq!(f[0], format!("synthetic_{s}from_{}_{}", f[8], f[9]));
        let v: Vec<f64> = f[1..8].iter().map(|x| x.parse().unwrap()).collect();
        poses.insert((i, j, s), [v[0], v[1], v[2], v[3], v[4], v[5], v[6]]);
    }
    let (worst, _) = compare("poses synth", &e.poses, &poses);
    assert!(worst <= TOL);
    let dropped = std::fs::read_to_string(format!("{}.dropped.csv", out.display())).unwrap();
    assert_eq!(dropped.lines().count(), 1 + e.dropped.len());
    assert!(dropped.contains("same component set") && dropped.contains("arange failed on x"));
    // the pose list itself holds the normalised rotations and reads back
    let list = descsynth::io::poselist::read_pose_list(&out).unwrap();
    assert_eq!(list.len(), e.poses.len());
    let _ = std::fs::remove_dir_all(&d);
}

/// The kernels one by one: numpy's arange, the per-axis sampling, the slerp without the sine
/// division, the component-set check, the option checks.
mod kernels {
    use descsynth::geometry::quaternion::Quat;
    use descsynth::geometry::upstream::*;
    use nalgebra::Vector3;

    #[test]
    fn arange_keeps_numpys_rounding_of_the_second_element() {
        // 0.1 + 0.1 / 3 rounds so that d = x_1 - x_0 differs from the step
        let (lo, hi) = (0.1f64, 0.2f64);
        let step = (hi - lo) / 3.0;
        let x = numpy_arange(lo, hi, step).unwrap();
        assert_eq!(x.len(), 3);
        assert_eq!(x[0], lo);
        assert_eq!(x[1], lo + step);
        assert_eq!(x[2], lo + 2.0 * ((lo + step) - lo));
        assert_eq!(numpy_arange(1.0f64, 1.0, 0.0), None);
        assert_eq!(numpy_arange(2.0f64, 1.0, 0.5), Some(vec![]));
    }

    #[test]
    fn sampling_runs_each_axis_from_its_minimum() {
        let a = Vector3::new(0.0f64, 1.0, 0.0);
        let b = Vector3::new(1.0f64, 0.0, 2.0);
        let p = two_point_sampling(&a, &b, 4).unwrap();
        assert_eq!(p.len(), 4);
        // y runs up from 0 although it falls from a to b: the point is not on the segment
        assert_eq!(p[1], Vector3::new(0.25, 0.25, 0.5));
        assert_eq!(p[0], Vector3::new(0.0, 0.0, 0.0));
        // a shared coordinate makes the step zero: the pair is dropped
        let c = Vector3::new(0.5f64, 1.0, 3.0);
        assert_eq!(two_point_sampling(&a, &c, 4), Err(1));
    }

    #[test]
    fn slerp_without_the_sine_division() {
        // identity to 20 degrees about z, halfway: the turn is 1.74 degrees, not 10
        let q1 = Quat::<f64>::identity();
        let h = 10f64.to_radians();
        let q2 = Quat::new(h.cos(), 0.0, 0.0, h.sin());
        let q = upstream_slerp(&q1, &q2, 0.5);
        let norm = q.norm();
        assert!((norm * norm - (1.0 - (h / 2.0).sin().powi(2) * h.cos().powi(2))).abs() < 1e-15);
        let turn = 2.0 * q.z.atan2(q.w);
        assert!((turn - 2.0 * ((h / 2.0).tan() * h.sin()).atan()).abs() < 1e-15);
        assert!(
            (turn.to_degrees() - 1.7409).abs() < 1e-3,
            "{}",
            turn.to_degrees()
        );
        // t = 0 returns q1, flipped when the dot product is negative
        assert_eq!(upstream_slerp(&q1, &q2, 0.0), q1);
        assert_eq!(upstream_slerp(&q1, &q2.neg(), 0.0), q1.neg());
    }

    #[test]
    fn component_sets() {
        let a = Vector3::new(1.0f64, 2.0, 3.0);
        assert!(same_component_set(&a, &Vector3::new(2.0, 3.0, 1.0)));
        assert!(same_component_set(
            &Vector3::new(1.0f64, 1.0, 2.0),
            &Vector3::new(1.0, 2.0, 2.0)
        ));
        assert!(!same_component_set(&a, &Vector3::new(1.0, 2.0, 4.0)));
        assert!(same_component_set(
            &Vector3::new(0.0f64, 1.0, 2.0),
            &Vector3::new(-0.0, 2.0, 1.0)
        ));
    }

    #[test]
    fn options_are_checked() {
        let q = vec![Quat::<f64>::identity(); 3];
        let t = vec![
            Vector3::new(0.0, 0.0, 0.0),
            Vector3::new(1.0, 2.0, 3.0),
            Vector3::new(2.0, 3.0, 5.0),
        ];
        let ok = UpstreamOptions {
            top_k: 2,
            num_samples: 3,
        };
        assert!(synthesize_poses_upstream(&q, &t, &ok).is_ok());
        for bad in [
            UpstreamOptions { top_k: 1, ..ok },
            UpstreamOptions { top_k: 3, ..ok },
            UpstreamOptions {
                num_samples: 0,
                ..ok
            },
        ] {
            assert!(synthesize_poses_upstream(&q, &t, &bad).is_err(), "{bad:?}");
        }
        let mut q2 = q.clone();
        q2[1] = Quat::new(1.0, 0.1, 0.0, 0.0);
        assert!(synthesize_poses_upstream(&q2, &t, &ok).is_err());
        let mut t2 = t.clone();
        t2[2].x = f64::NAN;
        assert!(synthesize_poses_upstream(&q, &t2, &ok).is_err());
    }
}
