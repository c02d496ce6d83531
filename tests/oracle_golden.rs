//! The committed golden set (`fixtures/golden/seed0/`, `descsynth oracle export --component all
//! --seed 0` at the default flags) is what this host exports, under every instruction set it runs.
//!
//! For each ISA the host supports (`scalar`, and `avx2` / `avx512` where detected) the test runs
//! the export with `DESCSYNTH_ISA` set for the subprocess and compares every array of every file
//! (`weights.npz`, `input.npz`, `output.npz`) with `fixtures/golden/seed0/digests.json`:
//! - same names, shapes and dtypes;
//! - float64 values bit-identical (same FNV-1a digest of the full array), except the arrays listed
//!   in [`ISA_DEPENDENT`], which may differ within the bound given there (far below the manifest's
//!   f64 tolerance); the bound is checked against the committed values (the whole array, or for
//!   large arrays a strided sample of it);
//! - the manifest equal to the committed one but for `crate_version`.
//!
//! It also runs each component's float32 command (`command_f32` of the manifest) under every ISA
//! and checks it against the float64 golden output at the manifest's f32 tolerance, and reports
//! how far the float32 outputs of different ISAs are apart. The per-ISA report is printed (run
//! with `--nocapture` to read it). docs/ORACLE.md ("Golden files on every host") states which
//! outputs are bit-stable across hosts and why.
//!
//! `DESCSYNTH_WRITE_GOLDEN=1 cargo test --release --test oracle_golden -- --ignored
//! write_golden_set` rewrites the fixture from this host's export (after a deliberate change of an
//! exported component; review the diff of `digests.json`).

use descsynth::io::npz::{Data, NdArray, Npz};
use descsynth::oracle::compare::{compare_npz, Tolerance};
use serde_json::{json, Map, Value};
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::process::Command;

const BIN: &str = env!("CARGO_BIN_EXE_descsynth");
const COMPONENTS: [&str; 8] = [
    "superpoint",
    "xfeat",
    "lightglue",
    "d2s",
    "hashgrid",
    "render",
    "pnp",
    "poses",
];
const FILES: [&str; 3] = ["weights", "input", "output"];

/// Arrays (component, file, name prefix; "" = all) whose float64 values may depend on the host,
/// with the bound `|a - e| <= atol + rtol |e|` they must meet against the committed values. Every
/// other array must be bit-identical. docs/ORACLE.md ("Golden files on every host") says why:
/// glibc's libm builds (FMA or SSE2) shape the random weights and inputs, faer's portable GEMM
/// and glibc's `exp` the float64 outputs of the networks; measured under qemu at most 4.6e-16
/// relative on weights and inputs and 9.2e-14 on outputs.
const HOST_BOUND_IO: Tolerance = Tolerance {
    rtol: 1e-14,
    atol: 0.0,
};
const HOST_BOUND_OUT: Tolerance = Tolerance {
    rtol: 1e-12,
    atol: 1e-15,
};
const ISA_DEPENDENT: &[(&str, &str, &str, Tolerance)] = &[
    ("superpoint", "weights", "", HOST_BOUND_IO),
    ("xfeat", "weights", "", HOST_BOUND_IO),
    ("lightglue", "weights", "", HOST_BOUND_IO),
    ("d2s", "weights", "", HOST_BOUND_IO),
    ("superpoint", "input", "", HOST_BOUND_IO),
    ("lightglue", "input", "", HOST_BOUND_IO),
    ("d2s", "input", "", HOST_BOUND_IO),
    ("hashgrid", "input", "", HOST_BOUND_IO),
    ("render", "input", "", HOST_BOUND_IO),
    ("pnp", "input", "", HOST_BOUND_IO),
    ("poses", "input", "", HOST_BOUND_IO),
    ("superpoint", "output", "", HOST_BOUND_OUT),
    ("xfeat", "output", "", HOST_BOUND_OUT),
    ("lightglue", "output", "", HOST_BOUND_OUT),
    ("d2s", "output", "", HOST_BOUND_OUT),
    ("render", "output", "", HOST_BOUND_OUT),
];

/// Largest array stored in full in the fixture (elements); larger ones are stored as a strided
/// sample of about [`SAMPLE`] elements. Weights are sampled above [`WEIGHTS_FULL`].
const FULL: usize = 131_072;
const WEIGHTS_FULL: usize = 4096;
const SAMPLE: usize = 4096;

fn golden_dir() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("fixtures/golden/seed0")
}

fn tmp(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("descsynth-golden-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).unwrap();
    d
}

/// The ISAs of `DESCSYNTH_ISA` this host can run.
fn host_isas() -> Vec<&'static str> {
    #[allow(unused_mut)]
    let mut v = vec!["scalar"];
    #[cfg(target_arch = "x86_64")]
    {
        let avx2 = std::arch::is_x86_feature_detected!("avx2")
            && std::arch::is_x86_feature_detected!("fma");
        if avx2 {
            v.push("avx2");
        }
        if avx2 && std::arch::is_x86_feature_detected!("avx512f") {
            v.push("avx512");
        }
    }
    v
}

fn descsynth(isa: &str, args: &[&str], cwd: Option<&Path>) -> std::process::Output {
    let mut c = Command::new(BIN);
    c.env("DESCSYNTH_ISA", isa).arg("--quiet").args(args);
    if let Some(d) = cwd {
        c.current_dir(d);
    }
    let o = c.output().expect("running descsynth");
    assert!(
        o.status.success(),
        "descsynth {args:?} (DESCSYNTH_ISA={isa}) failed:\n{}\n{}",
        String::from_utf8_lossy(&o.stdout),
        String::from_utf8_lossy(&o.stderr)
    );
    o
}

fn export(isa: &str, out: &Path) {
    descsynth(
        isa,
        &[
            "oracle",
            "export",
            "--component",
            "all",
            "--seed",
            "0",
            "--out",
            out.to_str().unwrap(),
        ],
        None,
    );
}

/// The values of an array widened to 64 bits: float bits, or integers / bools as `i64`.
fn words(a: &NdArray) -> Vec<u64> {
    match &a.data {
        Data::F64(_) | Data::F32(_) | Data::F16(_) => {
            a.to_f64_vec().iter().map(|v| v.to_bits()).collect()
        }
        _ => a
            .to_i64_vec()
            .expect("integer array")
            .iter()
            .map(|&v| v as u64)
            .collect(),
    }
}

/// FNV-1a (64 bit) of the little-endian bytes of [`words`]: detects any change of any bit.
fn digest(a: &NdArray) -> String {
    let mut h: u64 = 0xcbf2_9ce4_8422_2325;
    for w in words(a) {
        for b in w.to_le_bytes() {
            h ^= b as u64;
            h = h.wrapping_mul(0x0000_0100_0000_01b3);
        }
    }
    format!("{h:016x}")
}

fn stride(file: &str, len: usize) -> usize {
    let full = if file == "weights" {
        WEIGHTS_FULL
    } else {
        FULL
    };
    if len <= full {
        1
    } else {
        len.div_ceil(SAMPLE)
    }
}

/// Every `stride`-th value (flattened) of a float array, or all of it.
fn sample(a: &NdArray, stride: usize) -> NdArray {
    if stride == 1 {
        return a.clone();
    }
    let v: Vec<f64> = a.to_f64_vec().into_iter().step_by(stride).collect();
    NdArray::f64(&[v.len()], v)
}

fn read(path: &Path) -> Option<Npz> {
    path.exists()
        .then(|| Npz::read(path).unwrap_or_else(|e| panic!("{}: {e}", path.display())))
}

fn manifest_without_version(path: &Path) -> Value {
    let mut v: Value = serde_json::from_str(&std::fs::read_to_string(path).unwrap()).unwrap();
    v.as_object_mut().unwrap().remove("crate_version");
    v
}

#[test]
#[ignore = "rewrites fixtures/golden/seed0 (set DESCSYNTH_WRITE_GOLDEN=1)"]
fn write_golden_set() {
    if std::env::var("DESCSYNTH_WRITE_GOLDEN").as_deref() != Ok("1") {
        eprintln!("skipping: set DESCSYNTH_WRITE_GOLDEN=1 to rewrite fixtures/golden/seed0");
        return;
    }
    let src = tmp("write");
    export(host_isas().last().unwrap(), &src);
    let dst = golden_dir();
    let _ = std::fs::remove_dir_all(&dst);
    let mut digests = Map::new();
    for c in COMPONENTS {
        let (sd, dd) = (src.join(c), dst.join(c));
        std::fs::create_dir_all(&dd).unwrap();
        std::fs::copy(sd.join("manifest.json"), dd.join("manifest.json")).unwrap();
        let mut per_file = Map::new();
        for f in FILES {
            let Some(z) = read(&sd.join(format!("{f}.npz"))) else {
                continue;
            };
            let (mut full, mut sampled) = (Npz::new(), Npz::new());
            let mut arrays = Map::new();
            for (name, a) in &z.arrays {
                let s = stride(f, a.len());
                if s == 1 {
                    full.insert(name, a.clone());
                } else {
                    sampled.insert(name, sample(a, s));
                }
                arrays.insert(
                    name.clone(),
                    json!({"shape": a.shape, "dtype": a.data.dtype_name(), "fnv1a64": digest(a),
                           "stored": if s == 1 { "full" } else { "sample" }, "stride": s}),
                );
            }
            if !full.arrays.is_empty() {
                full.write(&dd.join(format!("{f}.npz"))).unwrap();
            }
            if !sampled.arrays.is_empty() {
                sampled.write(&dd.join(format!("{f}.samples.npz"))).unwrap();
            }
            per_file.insert(f.to_string(), Value::Object(arrays));
        }
        digests.insert(c.to_string(), Value::Object(per_file));
    }
    let text = serde_json::to_string_pretty(&json!({
        "schema": "descsynth-golden-digests/1",
        "made_by": "descsynth oracle export --component all --seed 0 (default flags)",
        "digest": "FNV-1a 64 of the little-endian bytes of each value widened to 64 bits (float64 bits; integers and bools as int64)",
        "components": digests,
    }))
    .unwrap()
        + "\n";
    std::fs::write(dst.join("digests.json"), text).unwrap();
    std::fs::remove_dir_all(&src).unwrap();
}

/// How one exported array relates to the golden one.
#[derive(Debug, PartialEq)]
enum Outcome {
    Identical,
    /// Differs within its [`ISA_DEPENDENT`] bound; the worst `|a - e| / (atol + rtol |e|)`.
    WithinBound(f64),
}

/// Compares one exported archive with the golden digests and values; `Err` says why not.
fn check_file(
    c: &str,
    f: &str,
    exported: Option<&Npz>,
    want: Option<&Map<String, Value>>,
    gold_dir: &Path,
) -> Result<BTreeMap<String, Outcome>, String> {
    let mut out = BTreeMap::new();
    let (z, want) = match (exported, want) {
        (None, None) => return Ok(out),
        (Some(z), Some(w)) => (z, w),
        (z, _) => {
            return Err(format!(
                "{c}/{f}.npz: {} (golden set out of date?)",
                if z.is_some() {
                    "exported but not in the golden set"
                } else {
                    "in the golden set but not exported"
                }
            ))
        }
    };
    let names_e: Vec<&String> = want.keys().collect();
    let names_a: Vec<&String> = z.arrays.keys().collect();
    if names_e != names_a {
        return Err(format!(
            "{c}/{f}.npz: arrays {names_a:?}, golden set has {names_e:?}"
        ));
    }
    let full = read(&gold_dir.join(c).join(format!("{f}.npz")));
    let sampled = read(&gold_dir.join(c).join(format!("{f}.samples.npz")));
    for (name, meta) in want {
        let a = &z.arrays[name];
        let shape: Vec<usize> = serde_json::from_value(meta["shape"].clone()).unwrap();
        if a.shape != shape || a.data.dtype_name() != meta["dtype"] {
            return Err(format!(
                "{c}/{f}.npz {name}: {:?} {} exported, golden {:?} {}",
                a.shape,
                a.data.dtype_name(),
                shape,
                meta["dtype"]
            ));
        }
        if digest(a) == meta["fnv1a64"] {
            out.insert(name.clone(), Outcome::Identical);
            continue;
        }
        let Some(&(_, _, _, bound)) = ISA_DEPENDENT
            .iter()
            .find(|(cc, ff, p, _)| *cc == c && *ff == f && name.starts_with(p))
        else {
            return Err(format!(
                "{c}/{f}.npz {name}: not bit-identical to the golden set, and not an ISA-dependent array"
            ));
        };
        let s = meta["stride"].as_u64().unwrap() as usize;
        let stored = if s == 1 { &full } else { &sampled };
        let e = stored
            .as_ref()
            .and_then(|z| z.arrays.get(name))
            .unwrap_or_else(|| panic!("{c}/{f} {name}: golden values missing"));
        let mut ez = Npz::new();
        ez.insert(name, e.clone());
        let mut az = Npz::new();
        az.insert(name, sample(a, s));
        let r = compare_npz(&ez, &az, bound);
        if !r.passed() {
            return Err(format!(
                "{c}/{f}.npz {name}: beyond its ISA bound:\n{}",
                r.table()
            ));
        }
        let w = r.arrays[0].worst.as_ref().unwrap();
        let ratio = w.abs_error / (bound.atol + bound.rtol * w.expected.abs());
        out.insert(name.clone(), Outcome::WithinBound(ratio));
    }
    Ok(out)
}

#[test]
fn golden_set_is_reproduced_under_every_isa_of_this_host() {
    let gold = golden_dir();
    let digests: Value =
        serde_json::from_str(&std::fs::read_to_string(gold.join("digests.json")).unwrap()).unwrap();
    let root = tmp("check");
    let mut report = String::new();
    let mut failures = Vec::new();
    // float32 outputs per ISA, to see how far ISAs are apart
    let mut f32_out: BTreeMap<(&str, &str), Npz> = BTreeMap::new();
    for isa in host_isas() {
        let dir = root.join(isa);
        export(isa, &dir);
        let (mut identical, mut bounded, mut worst) = (0usize, 0usize, 0.0f64);
        for c in COMPONENTS {
            let want = &digests["components"][c];
            for f in FILES {
                let z = read(&dir.join(c).join(format!("{f}.npz")));
                match check_file(c, f, z.as_ref(), want[f].as_object(), &gold) {
                    Ok(m) => {
                        for o in m.values() {
                            match o {
                                Outcome::Identical => identical += 1,
                                Outcome::WithinBound(r) => {
                                    bounded += 1;
                                    worst = worst.max(*r);
                                }
                            }
                        }
                    }
                    Err(e) => failures.push(format!("[{isa}] {e}")),
                }
            }
            let (mg, me) = (
                manifest_without_version(&gold.join(c).join("manifest.json")),
                manifest_without_version(&dir.join(c).join("manifest.json")),
            );
            if mg != me {
                failures.push(format!(
                    "[{isa}] {c}/manifest.json differs from the golden one"
                ));
            }
            // the float32 path under this ISA against the float64 golden output
            let m = manifest_without_version(&dir.join(c).join("manifest.json"));
            if let Some(cmd) = m["command_f32"].as_str() {
                let args: Vec<&str> = cmd.split_whitespace().skip(1).collect();
                descsynth(isa, &args, Some(&dir.join(c)));
                let t = &m["tolerances"]["f32"];
                let tol = Tolerance {
                    rtol: t["rtol"].as_f64().unwrap(),
                    atol: t["atol"].as_f64().unwrap(),
                };
                let e = Npz::read(&dir.join(c).join("output.npz")).unwrap();
                let a = Npz::read(&dir.join(c).join("actual_f32.npz")).unwrap();
                let r = compare_npz(&e, &a, tol);
                let ratio = r
                    .arrays
                    .iter()
                    .filter_map(|x| {
                        let w = x.worst.as_ref()?;
                        Some(w.abs_error / (tol.atol + tol.rtol * w.expected.abs()))
                    })
                    .fold(0.0, f64::max);
                report.push_str(&format!(
                    "  [{isa}] {c:10} f32 vs f64 golden: {} (worst error / f32 allowance {ratio:.3})\n",
                    if r.passed() { "pass" } else { "FAIL" }
                ));
                if !r.passed() {
                    failures.push(format!("[{isa}] {c} float32 path:\n{}", r.table()));
                }
                f32_out.insert((isa, c), a);
            }
        }
        report.push_str(&format!(
            "[{isa}] float64 golden set: {identical} arrays bit-identical, {bounded} within their ISA bound (worst {worst:.3} of the bound)\n"
        ));
    }
    // on one host the float64 files do not depend on DESCSYNTH_ISA (faer picks its kernels itself,
    // the crate's own float64 kernels are exact or not dispatched by ISA)
    let isas = host_isas();
    for isa in &isas[1..] {
        for c in COMPONENTS {
            for f in FILES {
                let (p0, p1) = (
                    root.join(isas[0]).join(c).join(format!("{f}.npz")),
                    root.join(isa).join(c).join(format!("{f}.npz")),
                );
                if let (Some(z0), Some(z1)) = (read(&p0), read(&p1)) {
                    let zero = Tolerance {
                        rtol: 0.0,
                        atol: 0.0,
                    };
                    let r = compare_npz(&z0, &z1, zero);
                    if !r.passed() {
                        failures.push(format!(
                            "{c}/{f}.npz: DESCSYNTH_ISA={isa} differs from {}:\n{}",
                            isas[0],
                            r.table()
                        ));
                    }
                }
            }
        }
    }
    // float32 outputs of the ISAs against the first (scalar)
    for c in COMPONENTS {
        let Some(base) = f32_out.get(&(isas[0], c)) else {
            continue;
        };
        for isa in &isas[1..] {
            let r = compare_npz(
                base,
                &f32_out[&(*isa, c)],
                Tolerance {
                    rtol: 0.0,
                    atol: 0.0,
                },
            );
            let worst_rel = r.arrays.iter().map(|x| x.max_rel).fold(0.0, f64::max);
            report.push_str(&format!(
                "  f32 {c:10} {isa} vs {}: {} of {} arrays bit-identical, max rel difference {worst_rel:.2e}\n",
                isas[0],
                r.summary.pass,
                r.summary.arrays
            ));
        }
    }
    eprintln!("{report}");
    assert!(
        failures.is_empty(),
        "{} problems:\n{}\n{report}",
        failures.len(),
        failures.join("\n")
    );
    std::fs::remove_dir_all(&root).unwrap();
}

#[test]
fn a_changed_bit_is_caught_and_named() {
    // the check itself can fail: flip the last bit of one golden value
    let gold = golden_dir();
    let digests: Value =
        serde_json::from_str(&std::fs::read_to_string(gold.join("digests.json")).unwrap()).unwrap();
    let mut z = Npz::read(&gold.join("render/output.npz")).unwrap();
    let w = z.arrays.get_mut("weights").unwrap();
    if let Data::F64(v) = &mut w.data {
        v[5] = f64::from_bits(v[5].to_bits() ^ 1);
    }
    let want = digests["components"]["render"]["output"].as_object();
    let err = check_file("render", "output", Some(&z), want, &gold).unwrap_err();
    assert!(
        err.contains("weights") && err.contains("not bit-identical"),
        "{err}"
    );
    // the unchanged file passes, all bit-identical
    let z = Npz::read(&gold.join("render/output.npz")).unwrap();
    let m = check_file("render", "output", Some(&z), want, &gold).unwrap();
    assert!(!m.is_empty() && m.values().all(|o| *o == Outcome::Identical));
    // a missing array is named
    let mut z = Npz::read(&gold.join("render/output.npz")).unwrap();
    z.arrays.remove("depth_median");
    let err = check_file("render", "output", Some(&z), want, &gold).unwrap_err();
    assert!(err.contains("golden set has"), "{err}");
}
