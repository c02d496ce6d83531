//! `descsynth oracle export`: golden files round-trip through the entry points (zero error in f64,
//! within the manifest's f32 tolerance), are byte-identical for a seed and any thread count, differ
//! between seeds, are non-trivial, and bad flags are clear errors with exit codes 2 (usage) or 1.

mod common;

use common::COMPONENTS;
use descsynth::io::npz::Npz;
use serde_json::Value;
use std::path::{Path, PathBuf};
use std::process::{Command, Output};

const BIN: &str = env!("CARGO_BIN_EXE_descsynth");

fn tmp(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("descsynth-export-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).unwrap();
    d
}

fn run(args: &[&str], cwd: Option<&Path>) -> Output {
    let mut c = Command::new(BIN);
    c.arg("--quiet").args(args);
    if let Some(d) = cwd {
        c.current_dir(d);
    }
    c.output().expect("running descsynth")
}

fn export(out: &Path, seed: u64, extra: &[&str]) {
    let seed = seed.to_string();
    let mut args = vec![
        "oracle",
        "export",
        "--component",
        "all",
        "--seed",
        &seed,
        "--out",
        out.to_str().unwrap(),
    ];
    args.extend_from_slice(extra);
    let o = run(&args, None);
    assert!(
        o.status.success(),
        "export failed: {}",
        String::from_utf8_lossy(&o.stderr)
    );
}

fn manifest(dir: &Path) -> Value {
    serde_json::from_str(&std::fs::read_to_string(dir.join("manifest.json")).unwrap()).unwrap()
}

/// Runs a manifest command line (`descsynth oracle ...`) in `dir`, with extra arguments.
fn run_manifest_cmd(dir: &Path, cmd: &str, extra: &[&str]) -> Output {
    let mut parts: Vec<&str> = cmd.split_whitespace().collect();
    assert_eq!(parts.remove(0), "descsynth", "{cmd}");
    parts.extend_from_slice(extra);
    run(&parts, Some(dir))
}

fn ok(o: &Output, what: &str) {
    assert!(
        o.status.success(),
        "{what} failed ({:?}):\n{}\n{}",
        o.status.code(),
        String::from_utf8_lossy(&o.stdout),
        String::from_utf8_lossy(&o.stderr)
    );
}

#[test]
fn golden_files_round_trip_through_the_entry_points() {
    let out = tmp("roundtrip");
    export(&out, 7, &[]);
    for c in COMPONENTS {
        let dir = out.join(c);
        let m = manifest(&dir);
        assert_eq!(m["component"], c);
        assert_eq!(m["seed"], 7);
        assert_eq!(m["crate_version"], env!("CARGO_PKG_VERSION"));
        // the manifest lists exactly the arrays of the files, with their shapes
        for (key, file) in [("inputs", "input.npz"), ("outputs", "output.npz")] {
            let z = Npz::read(&dir.join(file)).unwrap();
            let names: Vec<&String> = z.arrays.keys().collect();
            let listed: Vec<&String> = m[key].as_object().unwrap().keys().collect();
            assert_eq!(names, listed, "{c} {key}");
            for (n, a) in &z.arrays {
                assert_eq!(m[key][n]["shape"], serde_json::json!(a.shape()), "{c} {n}");
                assert!(m[key][n]["description"].is_string(), "{c} {key} {n}");
            }
            if file == "input.npz" {
                for a in z.arrays.values() {
                    if a.is_float() {
                        assert_eq!(a.data().dtype_name(), "float64", "{c}: inputs are float64");
                    }
                }
            }
        }
        assert_eq!(
            dir.join("weights.npz").exists(),
            m["files"]["weights"].is_string(),
            "{c}"
        );
        // f64: the command re-creates the output exactly
        let cmd = m["command"].as_str().unwrap();
        ok(&run_manifest_cmd(&dir, cmd, &[]), cmd);
        let cmp = run(
            &[
                "oracle",
                "compare",
                "--expected",
                "output.npz",
                "--actual",
                "actual.npz",
                "--rtol",
                "0",
                "--atol",
                "0",
            ],
            Some(&dir),
        );
        ok(&cmp, &format!("{c}: f64 compare with zero tolerance"));
        // the manifest's own compare command passes too
        let mc = m["compare"].as_str().unwrap();
        ok(&run_manifest_cmd(&dir, mc, &[]), mc);
        // f32 within the documented tolerance
        if let Some(c32) = m["command_f32"].as_str() {
            ok(&run_manifest_cmd(&dir, c32, &[]), c32);
            let t = &m["tolerances"]["f32"];
            assert!(t["rtol"].as_f64().unwrap() > 0.0);
            let mc32 = m["compare_f32"].as_str().unwrap();
            let o = run_manifest_cmd(&dir, mc32, &[]);
            ok(&o, mc32);
            // computed in float32: some float value differs from the float64 golden output
            let a32 = Npz::read(&dir.join("actual_f32.npz")).unwrap();
            let e64 = Npz::read(&dir.join("output.npz")).unwrap();
            assert!(
                a32.arrays.iter().any(
                    |(n, a)| a.is_float() && a.to_f64_vec() != e64.get(n).unwrap().to_f64_vec()
                ),
                "{c}: the f32 run gives float32 values"
            );
        } else {
            assert_eq!(c, "pnp", "only pnp is f64-only");
        }
    }
    // non-trivial arrays
    let sp = Npz::read(&out.join("superpoint/output.npz")).unwrap();
    assert!(sp.get("keypoint_scores").unwrap().len() >= 20);
    let xf = Npz::read(&out.join("xfeat/output.npz")).unwrap();
    assert!(xf.get("scores").unwrap().len() >= 20);
    let lg = manifest(&out.join("lightglue"));
    let matches = lg["stats"]["matches"].as_u64().unwrap();
    assert!(matches >= 10, "lightglue matches {matches}");
    let correct = lg["stats"]["matches_to_planted_copy"].as_u64().unwrap();
    assert!(
        10 * correct >= 9 * matches,
        "{correct} of {matches} matches to the planted copy"
    );
    let pnp = Npz::read(&out.join("pnp/output.npz")).unwrap();
    for i in 0..3 {
        let ni = pnp
            .get(&format!("p{i}_num_inliers"))
            .unwrap()
            .to_i64_vec()
            .unwrap()[0];
        assert!(
            (55..=100).contains(&ni),
            "problem {i}: {ni} inliers of 100 (30 outliers)"
        );
    }
    let pm = manifest(&out.join("pnp"));
    for p in pm["stats"]["problems"].as_array().unwrap() {
        assert!(p["max_abs_error_t"].as_f64().unwrap() < 0.05, "{p}");
    }
    let acc = Npz::read(&out.join("render/output.npz"))
        .unwrap()
        .get("accumulation")
        .unwrap()
        .to_f64_vec();
    let (lo, hi) = acc
        .iter()
        .fold((1.0f64, 0.0f64), |(l, h), v| (l.min(*v), h.max(*v)));
    assert!(lo < 0.5 && hi > 0.9, "accumulation range {lo}..{hi}");
    let poses = Npz::read(&out.join("poses/output.npz")).unwrap();
    let delta = poses.get("delta").unwrap().to_f64_vec();
    assert_eq!(delta.len(), 6 * 2 * 3);
    assert!(
        delta.chunks(3).all(|c| c == [0.25, 0.5, 0.75]),
        "delta = n / (N + 1): {delta:?}"
    );
    let ri = poses.get("ref_i").unwrap().to_i64_vec().unwrap();
    assert!((0..6).all(|i| ri[6 * i..6 * i + 6].iter().all(|&r| r == i as i64)));
    let d2s = Npz::read(&out.join("d2s/output.npz")).unwrap();
    let g = d2s.get("grad_descriptors").unwrap().to_f64_vec();
    assert!(g.iter().any(|v| *v != 0.0) && g.iter().all(|v| v.is_finite()));
    std::fs::remove_dir_all(&out).unwrap();
}

fn files(dir: &Path) -> Vec<PathBuf> {
    let mut v = Vec::new();
    for c in COMPONENTS {
        for f in ["weights.npz", "input.npz", "output.npz", "manifest.json"] {
            let p = dir.join(c).join(f);
            if p.exists() {
                v.push(p.strip_prefix(dir).unwrap().to_path_buf());
            }
        }
    }
    v
}

#[test]
fn same_seed_same_bytes_for_any_thread_count_other_seed_other_arrays() {
    let (a, b, c) = (tmp("seed-a"), tmp("seed-b"), tmp("seed-c"));
    export(&a, 3, &[]);
    export(&b, 3, &["--threads", "1"]);
    export(&c, 4, &[]);
    let fa = files(&a);
    assert_eq!(fa.len(), 8 * 3 + 4, "weights for 4 components");
    assert_eq!(fa, files(&b));
    for f in &fa {
        assert_eq!(
            std::fs::read(a.join(f)).unwrap(),
            std::fs::read(b.join(f)).unwrap(),
            "{} differs between two runs with the same seed",
            f.display()
        );
    }
    for comp in COMPONENTS {
        for f in ["input.npz", "output.npz"] {
            let za = Npz::read(&a.join(comp).join(f)).unwrap();
            let zc = Npz::read(&c.join(comp).join(f)).unwrap();
            let differs = za.arrays.iter().any(|(n, x)| {
                zc.arrays
                    .get(n)
                    .is_none_or(|y| x.shape() != y.shape() || x.to_f64_vec() != y.to_f64_vec())
            });
            assert!(differs, "{comp}/{f}: seeds 3 and 4 give the same arrays");
        }
    }
    for d in [a, b, c] {
        std::fs::remove_dir_all(&d).unwrap();
    }
}

#[test]
fn bad_flags_are_clear_errors() {
    let out = tmp("bad");
    let o = out.to_str().unwrap();
    let code = |args: &[&str]| {
        let r = run(args, None);
        (
            r.status.code(),
            String::from_utf8_lossy(&r.stderr).to_string(),
        )
    };
    // usage errors: clap, exit code 2
    let (c, e) = code(&["oracle", "export", "--component", "nerf", "--out", o]);
    assert_eq!(c, Some(2), "{e}");
    assert!(e.contains("nerf") && e.contains("superpoint"), "{e}");
    let (c, e) = code(&["oracle", "export", "--component", "render"]);
    assert_eq!(c, Some(2), "{e}");
    assert!(e.contains("--out"), "{e}");
    let (c, e) = code(&[
        "oracle",
        "export",
        "--component",
        "render",
        "--out",
        o,
        "--rays",
        "-3",
    ]);
    assert_eq!(c, Some(2), "{e}");
    // runtime errors: one line, exit code 1
    for (args, needle) in [
        (
            vec!["--component", "superpoint", "--width", "4"],
            "at least 16x16",
        ),
        (
            vec!["--component", "lightglue", "--heads", "3"],
            "divisible by heads",
        ),
        (vec!["--component", "render", "--rays", "0"], "R > 0"),
        (vec!["--component", "pnp", "--camera", "1,2"], "f,cx,cy"),
        (
            vec!["--component", "pnp", "--outlier-ratio", "1.5"],
            "outlier ratio",
        ),
        (
            vec!["--component", "poses", "--train-poses", "1"],
            "at least 2",
        ),
        (vec!["--component", "hashgrid", "--levels", "0"], "hashgrid"),
        (vec!["--component", "d2s", "--d2s-dim", "30"], "d2s"),
    ] {
        let mut a = vec!["oracle", "export", "--out", o];
        a.extend(args.iter().copied());
        let (c, e) = code(&a);
        assert_eq!(c, Some(1), "{args:?}: {e}");
        assert!(e.starts_with("error:"), "{args:?}: {e}");
        assert!(
            e.to_lowercase().contains(&needle.to_lowercase()),
            "{args:?}: {e}"
        );
    }
    std::fs::remove_dir_all(&out).unwrap();
}
