//! `descsynth bench`: the quick on-machine timing command (real work, seeded inputs, JSON report).

mod common;

use common::{descsynth, run_err, run_ok};

#[test]
fn bench_times_the_requested_components_and_writes_json() {
    let dir = common::tmp_dir("bench");
    let json = dir.join("bench.json");
    let out = run_ok(
        descsynth()
            .args([
                "--quiet",
                "bench",
                "--component",
                "pnp",
                "--component",
                "d2s-forward",
            ])
            .args(["--keypoints", "64", "--repeats", "2", "--json"])
            .arg(&json),
    );
    let stdout = common::stdout(&out);
    assert!(
        stdout.contains("pnp") && stdout.contains("d2s-forward"),
        "{stdout}"
    );
    let v: serde_json::Value = serde_json::from_slice(&std::fs::read(&json).unwrap()).unwrap();
    let t = v["timings"].as_array().unwrap();
    assert_eq!(t.len(), 2);
    assert_eq!(t[0]["component"], "pnp");
    assert_eq!(t[1]["component"], "d2s-forward");
    for x in t {
        let s = x["seconds"].as_array().unwrap();
        assert_eq!(s.len(), 2);
        let med = x["median_seconds"].as_f64().unwrap();
        assert!(med > 0.0 && med < 60.0, "{x}");
        let lo = s
            .iter()
            .map(|v| v.as_f64().unwrap())
            .fold(f64::INFINITY, f64::min);
        let hi = s.iter().map(|v| v.as_f64().unwrap()).fold(0.0, f64::max);
        assert!(lo <= med && med <= hi, "median {med} outside [{lo}, {hi}]");
    }
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn bench_rejects_zero_repeats_and_keypoints() {
    for args in [["--repeats", "0"], ["--keypoints", "0"]] {
        let err = run_err(
            descsynth()
                .args(["--quiet", "bench", "--component", "pnp"])
                .args(args),
        );
        assert!(err.contains("must be at least 1"), "{err}");
    }
}

#[test]
fn size_flag_rejects_zero_and_malformed_sizes() {
    for bad in ["0x240", "320", "axb"] {
        let err = run_err(
            descsynth()
                .args(["--quiet", "demo", "--size", bad, "--out"])
                .arg(std::env::temp_dir().join("descsynth-never-written")),
        );
        assert!(err.contains("--size"), "{bad}: {err}");
    }
}

#[test]
fn bench_reports_the_isa_and_cpu_and_takes_isa_from_flag_or_environment() {
    let dir = common::tmp_dir("bench-isa");
    let json = dir.join("bench.json");
    // the flag wins over the environment
    let out = run_ok(
        descsynth()
            .env("DESCSYNTH_ISA", "avx512-no-such")
            .args(["--quiet", "bench", "--component", "pnp", "--repeats", "1"])
            .args(["--isa", "scalar", "--json"])
            .arg(&json),
    );
    let stdout = common::stdout(&out);
    assert!(stdout.contains("kernels: scalar"), "{stdout}");
    assert!(stdout.contains("cpu: "), "{stdout}");
    let v: serde_json::Value = serde_json::from_slice(&std::fs::read(&json).unwrap()).unwrap();
    assert_eq!(v["isa"], "scalar");
    assert!(v["cpu"].as_str().is_some_and(|c| !c.is_empty()), "{v}");
    std::fs::remove_dir_all(&dir).unwrap();

    let out = run_ok(descsynth().env("DESCSYNTH_ISA", "scalar").args([
        "--quiet",
        "bench",
        "--component",
        "pnp",
        "--repeats",
        "1",
    ]));
    assert!(common::stdout(&out).contains("kernels: scalar"));
}

#[test]
fn unknown_or_unsupported_isa_is_a_clear_error() {
    for (env, flag) in [(Some("sse9"), None), (None, Some("sse9"))] {
        let mut cmd = descsynth();
        cmd.args(["--quiet", "bench", "--component", "pnp", "--repeats", "1"]);
        if let Some(e) = env {
            cmd.env("DESCSYNTH_ISA", e);
        }
        if let Some(f) = flag {
            cmd.args(["--isa", f]);
        }
        let err = run_err(&mut cmd);
        assert!(
            err.contains("expected scalar, avx2 or avx512"),
            "{env:?} {flag:?}: {err}"
        );
    }
    // every subcommand checks the environment before any work (here before reading its input)
    let err = run_err(
        descsynth()
            .env("DESCSYNTH_ISA", "avx3")
            .args([
                "--quiet",
                "localize",
                "evaluate",
                "--estimates",
                "no-such-file",
            ])
            .args(["--truth", "no-such-file", "--out", "no-such-dir"]),
    );
    assert!(
        err.contains("DESCSYNTH_ISA") && err.contains("avx3"),
        "{err}"
    );
    let lacking = descsynth::isa::ALL.into_iter().find(|i| !i.is_supported());
    if let Some(i) = lacking {
        let err = run_err(descsynth().args([
            "--quiet",
            "bench",
            "--component",
            "pnp",
            "--isa",
            i.name(),
        ]));
        assert!(err.contains("not supported by this CPU"), "{err}");
    }
}

/// The GEMM-bound layers: one timing per layer shape, each with its rate, and with a vector ISA
/// the share of the measured FMA peak (the rate over the peak of the cores used).
#[test]
fn bench_gemm_reports_each_layer_against_the_measured_peak() {
    let dir = common::tmp_dir("bench-gemm");
    let json = dir.join("bench.json");
    for isa in ["scalar", "avx2"] {
        if isa == "avx2" && !descsynth::isa::Isa::Avx2.is_supported() {
            continue;
        }
        run_ok(
            descsynth()
                .args(["--quiet", "bench", "--component", "gemm", "--repeats", "1"])
                .args(["--threads", "1", "--isa", isa, "--json"])
                .arg(&json),
        );
        let v: serde_json::Value = serde_json::from_slice(&std::fs::read(&json).unwrap()).unwrap();
        let t = v["timings"].as_array().unwrap();
        assert_eq!(t.len(), 5, "{v}");
        let peak = v["fma_peak_gflops_per_core"].as_f64();
        assert_eq!(peak.is_some(), isa != "scalar", "{v}");
        for x in t {
            assert_eq!(x["component"], "gemm");
            let g = x["gflops"].as_f64().unwrap();
            assert!(g > 0.0, "{x}");
            match peak {
                Some(p) => {
                    let share = x["peak_share"].as_f64().unwrap();
                    assert!((share - g / p).abs() <= 1e-9 * share, "{x}");
                }
                None => assert!(x.get("peak_share").is_none(), "{x}"),
            }
            assert!(x["workload"].as_str().unwrap().contains(" -> "), "{x}");
        }
    }
    std::fs::remove_dir_all(&dir).unwrap();
}
