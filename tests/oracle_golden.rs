//! The committed golden set (`fixtures/golden/seed0/`: `descsynth oracle export --component all
//! --seed 0` at the default flags, reduced to digests, small arrays and samples) is what this host
//! exports, under every instruction set it runs.
//!
//! For each `DESCSYNTH_ISA` the host supports (`scalar`, and `avx2` / `avx512` where detected) the
//! test runs the export in a subprocess and compares every array of every file (`weights.npz`,
//! `input.npz`, `output.npz`) with `fixtures/golden/seed0/digests.json`:
//! - same names, shapes and dtypes;
//! - on a host of the fixture's class (x86-64 with AVX2 and FMA, AVX-512 or not), every array
//!   bit-identical: the FNV-1a digest of its exact values equals the committed one, so a change
//!   of one bit of one value fails;
//! - on any other host, the arrays docs/ORACLE.md ("Golden files on every host") calls
//!   host-dependent ([`host_bound`]) may differ within a bound far below the f64 tolerances,
//!   checked on the committed values (the whole array, or a strided sample of a large one); all
//!   others must still be bit-identical;
//! - the manifest equal to the committed one but for `crate_version` (and, on another host class,
//!   `stats`, which are derived from the outputs checked above).
//!
//! The float64 files must also be byte-for-byte the same under every `DESCSYNTH_ISA` (the switch
//! governs float32 kernels only). Each component's float32 command (`command_f32` of the manifest)
//! runs under every ISA and must meet the manifest's f32 tolerance against the float64 golden
//! output; its outputs must be bit-identical across ISAs where docs/ORACLE.md says so
//! ([`F32_SAME_UNDER_EVERY_ISA`], and `avx2` = `avx512` for the others but LightGlue, whose
//! `scalar` = `avx512`: [`F32_FUSED_UNDER_AVX2`]). The report is printed (run with
//! `--nocapture` to read it).
//!
//! `DESCSYNTH_WRITE_GOLDEN=1 cargo test --release --test oracle_golden -- --ignored
//! write_golden_set` rewrites the fixture from this host's export (after a deliberate change of an
//! exported component; review the diff of `digests.json`). `DESCSYNTH_GOLDEN_CHECK=DIR
//! DESCSYNTH_GOLDEN_HOST=CLASS cargo test --release --test oracle_golden -- --ignored
//! check_an_export_from_another_host` checks an export made elsewhere (another machine, or this
//! binary under an emulated CPU) with the rules of that host's class.

mod common;

use common::COMPONENTS;
use descsynth::io::npz::{Data, NdArray, Npz};
use descsynth::oracle::compare::{compare_npz, Tolerance};
use serde_json::{json, Map, Value};
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::process::Command;

const BIN: &str = env!("CARGO_BIN_EXE_descsynth");
const FILES: [&str; 3] = ["weights", "input", "output"];

/// Bound on weights and inputs across host classes: glibc's FMA and SSE2 builds of `ln`, `exp`,
/// `sin`, `cos` differ in the last bit (measured under an emulated Nehalem: at most 8.8e-16
/// relative).
const HOST_BOUND_IO: Tolerance = Tolerance {
    rtol: 1e-14,
    atol: 0.0,
};
/// Bound on float64 outputs across host classes: faer's portable GEMM and glibc's `exp`, plus the
/// inputs' last bits (measured under an emulated Nehalem: at most 1e-13 relative where values are
/// not small, 1.5e-15 absolute; worst at 0.25 of this bound); four orders of
/// magnitude below the manifests' f64 tolerances (1e-9 relative, 1e-6 for PnP).
const HOST_BOUND_OUT: Tolerance = Tolerance {
    rtol: 1e-12,
    atol: 1e-15,
};
/// Components whose float64 kernels give the same bits on every host for the same inputs (no
/// GEMM; correctly rounded `mul_add` / `floor`; docs/ORACLE.md): their outputs must be
/// bit-identical on any host where their inputs are.
const EXACT_KERNELS: [&str; 4] = ["hashgrid", "render", "pnp", "poses"];
/// Components whose float32 outputs docs/ORACLE.md says are the same under every `DESCSYNTH_ISA`
/// (no direct convolution; the softmax / GELU kernels and the hash grid fix every rounding).
/// SuperPoint and XFeat use the direct convolution: `scalar` rounds twice where `avx2` and
/// `avx512` fuse, so only those two must agree.
const F32_SAME_UNDER_EVERY_ISA: [&str; 4] = ["d2s", "hashgrid", "render", "poses"];
/// Components whose float32 attention is fused under `avx2` (`nn::dense::fused`, another
/// summation order) and unfused under `scalar` and `avx512`: only those two must agree.
const F32_FUSED_UNDER_AVX2: [&str; 1] = ["lightglue"];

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

/// The class of host whose float64 exports are bit-identical (docs/ORACLE.md): x86-64 with AVX2
/// and FMA (glibc's FMA builds of its libm, faer's AVX2 or AVX-512 kernels, which agree), or
/// otherwise the architecture alone.
fn host_class() -> String {
    #[cfg(target_arch = "x86_64")]
    {
        if std::arch::is_x86_feature_detected!("avx2") && std::arch::is_x86_feature_detected!("fma")
        {
            return "x86_64+fma".into();
        }
    }
    std::env::consts::ARCH.to_string()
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
    let out = out.to_str().unwrap();
    let args = [
        "oracle",
        "export",
        "--component",
        "all",
        "--seed",
        "0",
        "--out",
        out,
    ];
    descsynth(isa, &args, None);
}

/// The values of an array widened to 64 bits: float bits (float32 / float16 widened exactly to
/// float64), or integers and bools as `i64`.
fn words(a: &NdArray) -> Vec<u64> {
    match a.data() {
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

/// FNV-1a (64 bit) of the little-endian bytes of [`words`]: any change of any bit of any value
/// changes it (each byte is mixed in by an invertible step).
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

fn read_digests() -> Value {
    let p = golden_dir().join("digests.json");
    let text = std::fs::read_to_string(&p).unwrap_or_else(|e| {
        panic!(
            "{}: {e} (the golden set is part of the repository; see fixtures/golden/README.md)",
            p.display()
        )
    });
    serde_json::from_str(&text).unwrap_or_else(|e| panic!("{}: {e}", p.display()))
}

/// The manifest without `crate_version` (and without `stats` unless `with_stats`).
fn manifest_for_comparison(path: &Path, with_stats: bool) -> Value {
    let text = std::fs::read_to_string(path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    let mut v: Value = serde_json::from_str(&text).unwrap();
    let o = v.as_object_mut().unwrap();
    o.remove("crate_version");
    if !with_stats {
        o.remove("stats");
    }
    v
}

#[test]
#[ignore = "rewrites fixtures/golden/seed0 (set DESCSYNTH_WRITE_GOLDEN=1)"]
fn write_golden_set() {
    if std::env::var("DESCSYNTH_WRITE_GOLDEN").as_deref() != Ok("1") {
        panic!("set DESCSYNTH_WRITE_GOLDEN=1 to rewrite fixtures/golden/seed0");
    }
    let src = tmp("write");
    let isa = *host_isas().last().unwrap();
    export(isa, &src);
    let dst = golden_dir();
    let _ = std::fs::remove_dir_all(&dst);
    // one line per array: the diff of a deliberate change names the arrays that changed
    let mut text = format!(
        "{{\n  \"schema\": \"descsynth-golden-digests/1\",\n  \"made_by\": \"descsynth oracle export --component all --seed 0 (default flags)\",\n  \"host_class\": {},\n  \"isa\": {},\n  \"digest\": \"FNV-1a 64 of the little-endian bytes of each value widened to 64 bits (float64 bits; integers and bools as int64)\",\n  \"components\": {{",
        json!(host_class()),
        json!(isa)
    );
    for (ci, c) in COMPONENTS.iter().enumerate() {
        let (sd, dd) = (src.join(c), dst.join(c));
        std::fs::create_dir_all(&dd).unwrap();
        std::fs::copy(sd.join("manifest.json"), dd.join("manifest.json")).unwrap();
        text.push_str(&format!(
            "{}\n    \"{c}\": {{",
            if ci > 0 { "," } else { "" }
        ));
        let mut first_file = true;
        for f in FILES {
            let Some(z) = read(&sd.join(format!("{f}.npz"))) else {
                continue;
            };
            let (mut full, mut sampled) = (Npz::new(), Npz::new());
            text.push_str(&format!(
                "{}\n      \"{f}\": {{",
                if first_file { "" } else { "," }
            ));
            first_file = false;
            for (ai, (name, a)) in z.arrays.iter().enumerate() {
                let s = stride(f, a.len());
                if s == 1 {
                    full.insert(name, a.clone());
                } else {
                    sampled.insert(name, sample(a, s));
                }
                let entry = json!({"shape": a.shape(), "dtype": a.data().dtype_name(), "fnv1a64": digest(a),
                       "stored": if s == 1 { "full" } else { "sample" }, "stride": s});
                text.push_str(&format!(
                    "{}\n        {}: {}",
                    if ai > 0 { "," } else { "" },
                    json!(name),
                    entry
                ));
            }
            text.push_str("\n      }");
            if !full.arrays.is_empty() {
                full.write(&dd.join(format!("{f}.npz"))).unwrap();
            }
            if !sampled.arrays.is_empty() {
                sampled.write(&dd.join(format!("{f}.samples.npz"))).unwrap();
            }
        }
        text.push_str("\n    }");
    }
    text.push_str("\n  }\n}\n");
    let check: Value = serde_json::from_str(&text).expect("digests.json is valid JSON");
    assert!(check["components"]["render"]["output"]["weights"].is_object());
    std::fs::write(dst.join("digests.json"), text).unwrap();
    std::fs::remove_dir_all(&src).unwrap();
}

/// How one exported array relates to the golden one.
#[derive(Debug, PartialEq)]
enum Outcome {
    Identical,
    /// Differs within its [`host_bound`]; the worst `|a - e| / (atol + rtol |e|)`.
    WithinBound(f64),
}

/// The rules of one check: is the exporting host of the fixture's class, and (for the outputs of
/// [`EXACT_KERNELS`]) were that component's weights and inputs bit-identical.
#[derive(Clone, Copy, Debug)]
struct Rules {
    same_class: bool,
    inputs_identical: bool,
}

/// The bound within which array `c/f` may differ from the golden one on a host of another class,
/// or `None` where docs/ORACLE.md says it is bit-stable there too.
fn host_bound(c: &str, f: &str, rules: Rules) -> Option<Tolerance> {
    if rules.same_class {
        return None;
    }
    match f {
        "weights" | "input" => Some(HOST_BOUND_IO),
        _ if !EXACT_KERNELS.contains(&c) || !rules.inputs_identical => Some(HOST_BOUND_OUT),
        _ => None,
    }
}

/// Compares one exported archive with the golden digests and values; `Err` says why not.
fn check_file(
    c: &str,
    f: &str,
    exported: Option<&Npz>,
    want: Option<&Map<String, Value>>,
    gold_dir: &Path,
    rules: Rules,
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
        if a.shape() != shape || a.data().dtype_name() != meta["dtype"] {
            return Err(format!(
                "{c}/{f}.npz {name}: {:?} {} exported, golden {:?} {}",
                a.shape(),
                a.data().dtype_name(),
                shape,
                meta["dtype"]
            ));
        }
        if digest(a) == meta["fnv1a64"] {
            out.insert(name.clone(), Outcome::Identical);
            continue;
        }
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
        let Some(bound) = host_bound(c, f, rules) else {
            let zero = Tolerance {
                rtol: 0.0,
                atol: 0.0,
            };
            let r = compare_npz(&ez, &az, zero);
            return Err(format!(
                "{c}/{f}.npz {name}: not bit-identical to the golden set, and docs/ORACLE.md says it is bit-stable on this host{}:\n{}",
                if s == 1 {
                    String::new()
                } else {
                    format!(" (the values below are every {s}th element; they may all agree)")
                },
                r.table()
            ));
        };
        let r = compare_npz(&ez, &az, bound);
        if !r.passed() {
            return Err(format!(
                "{c}/{f}.npz {name}: beyond its host bound (rtol {:e}, atol {:e}):\n{}",
                bound.rtol,
                bound.atol,
                r.table()
            ));
        }
        let ratio = r.arrays[0].worst.as_ref().map_or(0.0, |w| {
            w.abs_error / (bound.atol + bound.rtol * w.expected.abs())
        });
        out.insert(name.clone(), Outcome::WithinBound(ratio));
    }
    Ok(out)
}

/// Checks an exported directory (`dir/<component>/...`) against the golden set with the rules of
/// a host of `class`; adds failures and returns one report line.
fn check_export(dir: &Path, class: &str, label: &str, failures: &mut Vec<String>) -> String {
    let digests = read_digests();
    let gold = golden_dir();
    let fixture_class = digests["host_class"].as_str().unwrap_or("?");
    let same_class = class == fixture_class;
    let (mut identical, mut bounded, mut worst) = (0usize, 0usize, 0.0f64);
    let mut bounded_names = Vec::new();
    for c in COMPONENTS {
        let want = &digests["components"][c];
        let mut rules = Rules {
            same_class,
            inputs_identical: true,
        };
        for f in FILES {
            let z = read(&dir.join(c).join(format!("{f}.npz")));
            match check_file(c, f, z.as_ref(), want[f].as_object(), &gold, rules) {
                Ok(m) => {
                    for o in m.values() {
                        match o {
                            Outcome::Identical => identical += 1,
                            Outcome::WithinBound(r) => {
                                bounded += 1;
                                worst = worst.max(*r);
                                bounded_names.push(format!("{c}/{f}"));
                                if f != "output" {
                                    rules.inputs_identical = false;
                                }
                            }
                        }
                    }
                }
                Err(e) => failures.push(format!("[{label}] {e}")),
            }
        }
        let (mg, me) = (
            manifest_for_comparison(&gold.join(c).join("manifest.json"), same_class),
            manifest_for_comparison(&dir.join(c).join("manifest.json"), same_class),
        );
        if mg != me {
            failures.push(format!(
                "[{label}] {c}/manifest.json differs from the golden one"
            ));
        }
    }
    bounded_names.dedup();
    format!(
        "[{label}] host class {class} (golden set: {fixture_class}): {identical} arrays bit-identical, {bounded} within their host bound (worst {worst:.3} of the bound){}\n",
        if bounded_names.is_empty() {
            String::new()
        } else {
            format!(" in {}", bounded_names.join(", "))
        }
    )
}

#[test]
fn golden_set_is_reproduced_under_every_isa_of_this_host() {
    let class = host_class();
    let root = tmp("check");
    let mut report = String::new();
    let mut failures = Vec::new();
    let isas = host_isas();
    // float32 outputs per ISA, to see how far ISAs are apart
    let mut f32_out: BTreeMap<(&str, &str), Npz> = BTreeMap::new();
    for &isa in &isas {
        let dir = root.join(isa);
        export(isa, &dir);
        report.push_str(&check_export(&dir, &class, isa, &mut failures));
        for c in COMPONENTS {
            // the float32 path under this ISA against the float64 golden output
            let m = manifest_for_comparison(&dir.join(c).join("manifest.json"), true);
            let Some(cmd) = m["command_f32"].as_str() else {
                assert_eq!(c, "pnp", "{c}: no float32 command in the manifest");
                continue;
            };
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
    let zero = Tolerance {
        rtol: 0.0,
        atol: 0.0,
    };
    // on one host the float64 files do not depend on DESCSYNTH_ISA (it selects float32 kernels
    // and the hash grid's, which are exact; faer picks its own kernels from the CPU)
    for isa in &isas[1..] {
        for c in COMPONENTS {
            for f in FILES {
                let (p0, p1) = (
                    root.join(isas[0]).join(c).join(format!("{f}.npz")),
                    root.join(isa).join(c).join(format!("{f}.npz")),
                );
                match (read(&p0), read(&p1)) {
                    (Some(z0), Some(z1)) => {
                        let r = compare_npz(&z0, &z1, zero);
                        if !r.passed() {
                            failures.push(format!(
                                "{c}/{f}.npz: DESCSYNTH_ISA={isa} differs from {}:\n{}",
                                isas[0],
                                r.table()
                            ));
                        }
                    }
                    (None, None) => {}
                    _ => failures.push(format!("{c}/{f}.npz: written under one ISA only")),
                }
            }
        }
    }
    // float32 outputs of the ISAs against each other
    for c in COMPONENTS {
        for (i, a) in isas.iter().enumerate() {
            for b in &isas[i + 1..] {
                let (Some(za), Some(zb)) = (f32_out.get(&(*a, c)), f32_out.get(&(*b, c))) else {
                    continue;
                };
                let r = compare_npz(za, zb, zero);
                let max_abs = r.arrays.iter().map(|x| x.max_abs).fold(0.0, f64::max);
                report.push_str(&format!(
                    "  f32 {c:10} {b} vs {a}: {} of {} arrays bit-identical, max abs difference {max_abs:.2e}\n",
                    r.summary.pass, r.summary.arrays
                ));
                let must = if F32_FUSED_UNDER_AVX2.contains(&c) {
                    *a != "avx2" && *b != "avx2"
                } else {
                    F32_SAME_UNDER_EVERY_ISA.contains(&c) || *a != "scalar"
                };
                if must && !r.passed() {
                    failures.push(format!(
                        "{c} float32: DESCSYNTH_ISA={b} differs from {a}, docs/ORACLE.md says they agree:\n{}",
                        r.table()
                    ));
                }
            }
        }
    }
    assert_checked(&failures, &report);
    std::fs::remove_dir_all(&root).unwrap();
}

#[test]
#[ignore = "checks an export made elsewhere (set DESCSYNTH_GOLDEN_CHECK=DIR, DESCSYNTH_GOLDEN_HOST=CLASS)"]
fn check_an_export_from_another_host() {
    let (Ok(dir), Ok(class)) = (
        std::env::var("DESCSYNTH_GOLDEN_CHECK"),
        std::env::var("DESCSYNTH_GOLDEN_HOST"),
    ) else {
        panic!("set DESCSYNTH_GOLDEN_CHECK to the export's directory and DESCSYNTH_GOLDEN_HOST to its host class (x86_64+fma for x86-64 with AVX2 and FMA, else the architecture: x86_64, aarch64, ...)");
    };
    let mut failures = Vec::new();
    let report = check_export(Path::new(&dir), &class, "export", &mut failures);
    assert_checked(&failures, &report);
}

/// Prints the check's report and fails with every problem it found.
fn assert_checked(failures: &[String], report: &str) {
    eprintln!("{report}");
    assert!(
        failures.is_empty(),
        "{} problems:\n{}\n{report}",
        failures.len(),
        failures.join("\n")
    );
}

/// The fixture agrees with itself: every array stored in full has the committed digest, every
/// sampled one the committed length, and every file the digests name is there.
#[test]
fn golden_set_is_complete_and_consistent() {
    let digests = read_digests();
    let gold = golden_dir();
    assert_eq!(digests["schema"], "descsynth-golden-digests/1");
    let mut checked = 0;
    for c in COMPONENTS {
        let files = digests["components"][c]
            .as_object()
            .unwrap_or_else(|| panic!("{c} missing in digests.json"));
        assert!(files.contains_key("input") && files.contains_key("output"));
        assert!(gold.join(c).join("manifest.json").exists(), "{c} manifest");
        for (f, arrays) in files {
            let full = read(&gold.join(c).join(format!("{f}.npz")));
            let sampled = read(&gold.join(c).join(format!("{f}.samples.npz")));
            for (name, meta) in arrays.as_object().unwrap() {
                let s = meta["stride"].as_u64().unwrap() as usize;
                let len: usize = serde_json::from_value::<Vec<usize>>(meta["shape"].clone())
                    .unwrap()
                    .iter()
                    .product();
                if s == 1 {
                    let a = full
                        .as_ref()
                        .and_then(|z| z.arrays.get(name))
                        .unwrap_or_else(|| panic!("{c}/{f}.npz {name} missing"));
                    assert_eq!(digest(a), meta["fnv1a64"], "{c}/{f} {name}");
                } else {
                    let a = sampled
                        .as_ref()
                        .and_then(|z| z.arrays.get(name))
                        .unwrap_or_else(|| panic!("{c}/{f}.samples.npz {name} missing"));
                    assert_eq!(a.len(), len.div_ceil(s), "{c}/{f} {name} sample length");
                }
                checked += 1;
            }
        }
    }
    assert!(checked > 300, "only {checked} arrays in the golden set");
}

#[test]
fn a_changed_bit_is_caught_and_named() {
    let gold = golden_dir();
    let digests = read_digests();
    let want = digests["components"]["render"]["output"].as_object();
    let same = Rules {
        same_class: true,
        inputs_identical: true,
    };
    let flip = |name: &str, i: usize| {
        let mut z = Npz::read(&gold.join("render/output.npz")).unwrap();
        let w = z.arrays.get_mut(name).unwrap();
        let v = w
            .f64_mut()
            .unwrap_or_else(|| panic!("render {name} is not float64"));
        v[i] = f64::from_bits(v[i].to_bits() ^ 1);
        z
    };
    // one ulp of one value fails, on the fixture's host class and, for an exact kernel whose
    // inputs are identical, on any other
    let z = flip("weights", 5);
    for rules in [
        same,
        Rules {
            same_class: false,
            inputs_identical: true,
        },
    ] {
        let err = check_file("render", "output", Some(&z), want, &gold, rules).unwrap_err();
        assert!(
            err.contains("weights") && err.contains("not bit-identical"),
            "{err}"
        );
    }
    // on another host class with host-dependent inputs, one ulp is within the bound, 1e-9 is not
    let other = Rules {
        same_class: false,
        inputs_identical: false,
    };
    let m = check_file("render", "output", Some(&z), want, &gold, other).unwrap();
    assert!(matches!(m["weights"], Outcome::WithinBound(r) if r > 0.0 && r < 1e-3));
    let mut z = Npz::read(&gold.join("render/output.npz")).unwrap();
    if let Some(v) = z.arrays.get_mut("color").unwrap().f64_mut() {
        v[7] *= 1.0 + 1e-9;
    }
    let err = check_file("render", "output", Some(&z), want, &gold, other).unwrap_err();
    assert!(
        err.contains("color") && err.contains("beyond its host bound"),
        "{err}"
    );
    // a sampled array (D2S's MLP gradients) changed off its sample is still caught by the digest
    let d2s = digests["components"]["d2s"]["output"].as_object().unwrap();
    let (name, meta) = d2s
        .iter()
        .find(|(_, m)| m["stride"].as_u64().unwrap() > 1)
        .expect("a sampled D2S output");
    let s = meta["stride"].as_u64().unwrap() as usize;
    let len: usize = serde_json::from_value::<Vec<usize>>(meta["shape"].clone())
        .unwrap()
        .iter()
        .product();
    let mut sampled = Npz::read(&gold.join("d2s/output.samples.npz")).unwrap();
    let smp = sampled.arrays.remove(name).unwrap().to_f64_vec();
    // rebuild a full array that agrees with the sample and has its other values made up: its
    // digest cannot match, so the check fails although every sampled value agrees
    let mut v = vec![0.5; len];
    for (k, x) in smp.iter().enumerate() {
        v[k * s] = *x;
    }
    let shape: Vec<usize> = serde_json::from_value(meta["shape"].clone()).unwrap();
    let mut z = Npz::new();
    for (n, m) in d2s {
        let sh: Vec<usize> = serde_json::from_value(m["shape"].clone()).unwrap();
        let l = sh.iter().product();
        z.insert(n, NdArray::f64(&sh, vec![0.0; l]));
    }
    z.insert(name, NdArray::f64(&shape, v));
    let full = Npz::read(&gold.join("d2s/output.npz")).unwrap();
    for (n, a) in full.arrays {
        z.insert(&n, a);
    }
    let err = check_file("d2s", "output", Some(&z), Some(d2s), &gold, same).unwrap_err();
    assert!(
        err.contains(name.as_str()) && err.contains("not bit-identical"),
        "{err}"
    );
    // the unchanged file passes, all bit-identical
    let z = Npz::read(&gold.join("render/output.npz")).unwrap();
    let m = check_file("render", "output", Some(&z), want, &gold, same).unwrap();
    assert!(!m.is_empty() && m.values().all(|o| *o == Outcome::Identical));
    // a missing array is named
    let mut z = Npz::read(&gold.join("render/output.npz")).unwrap();
    z.arrays.remove("depth_median");
    let err = check_file("render", "output", Some(&z), want, &gold, same).unwrap_err();
    assert!(err.contains("golden set has"), "{err}");
    // a reshaped array is named
    let mut z = Npz::read(&gold.join("render/output.npz")).unwrap();
    let (shape, data) = z.arrays.remove("depth_median").unwrap().into_parts();
    let flat = NdArray::new(vec![shape.iter().product()], data).unwrap();
    z.insert("depth_median", flat);
    let err = check_file("render", "output", Some(&z), want, &gold, same).unwrap_err();
    assert!(
        err.contains("depth_median") && err.contains("golden"),
        "{err}"
    );
}
