//! `oracle compare`: pass, fail, missing, shape, dtype and NaN cases through the library and the
//! binary (exit codes, table, summary line, JSON on stdout and to a file), and agreement of an
//! upstream float64 file (committed fixture, and the reference's when set) with itself.

use descsynth::io::npz::{Data, NdArray, Npz};
use descsynth::oracle::compare::{compare_arrays, compare_files, compare_npz, Status, Tolerance};
use std::path::PathBuf;
use std::process::Command;

fn dir() -> PathBuf {
    let d = std::env::temp_dir().join(format!("descsynth-compare-{}", std::process::id()));
    std::fs::create_dir_all(&d).unwrap();
    d
}

fn golden() -> Npz {
    let mut z = Npz::new();
    z.insert(
        "points",
        NdArray::f64(&[2, 3], vec![1.0, 2.0, 3.0, 4.0, 5.0, 6.0]),
    );
    z.insert("matches", NdArray::i64(&[3], vec![0, -1, 2]));
    z.insert("valid", NdArray::bool(&[2], vec![true, false]));
    z
}

#[test]
fn within_tolerance_passes_also_across_dtypes() {
    let e = golden();
    let mut a = golden();
    // a float32 implementation: values within 1e-6 relative
    a.insert(
        "points",
        NdArray::f32(&[2, 3], vec![1.0, 2.0, 3.000001, 4.0, 5.0, 6.0]),
    );
    let r = compare_npz(
        &e,
        &a,
        Tolerance {
            rtol: 1e-5,
            atol: 0.0,
        },
    );
    assert!(r.passed(), "{}", r.table());
    let p = r.arrays.iter().find(|x| x.name == "points").unwrap();
    assert_eq!(p.actual_dtype.as_deref(), Some("float32"));
    assert!(p.max_abs > 0.0 && p.max_rel < 1e-6);
    // the same at the default float64 tolerance fails, at index (0, 2)
    let r = compare_npz(&e, &a, Tolerance::default());
    assert!(!r.passed());
    let p = r.arrays.iter().find(|x| x.name == "points").unwrap();
    assert_eq!(p.status, Status::Fail);
    assert_eq!(p.worst.as_ref().unwrap().index, vec![0, 2]);
}

#[test]
fn integers_exact_missing_and_shape_are_failures() {
    let e = golden();
    let mut a = golden();
    a.insert("matches", NdArray::i64(&[3], vec![0, 1, 2]));
    a.arrays.remove("valid");
    a.insert("extra", NdArray::f64(&[1], vec![0.0]));
    let r = compare_npz(
        &e,
        &a,
        Tolerance {
            rtol: 1.0,
            atol: 10.0,
        },
    );
    let st = |n: &str| r.arrays.iter().find(|x| x.name == n).unwrap().status;
    assert_eq!(
        st("matches"),
        Status::Fail,
        "integers are exact whatever the tolerance"
    );
    assert_eq!(st("valid"), Status::MissingActual);
    assert_eq!(st("extra"), Status::MissingExpected);
    assert_eq!(st("points"), Status::Pass);
    assert_eq!(r.failures(), 3);
    let mut b = golden();
    b.insert(
        "points",
        NdArray::f64(&[3, 2], vec![1.0, 2.0, 3.0, 4.0, 5.0, 6.0]),
    );
    let r = compare_npz(&e, &b, Tolerance::default());
    assert_eq!(
        r.arrays.iter().find(|x| x.name == "points").unwrap().status,
        Status::ShapeMismatch
    );
    let t = r.table();
    assert!(t.contains("SHAPE") && t.contains("(2,3) vs (3,2)"), "{t}");
}

#[test]
fn binary_exit_codes_and_table() {
    let d = dir();
    let (pe, pa, pb) = (d.join("e.npz"), d.join("a.npz"), d.join("b.npz"));
    golden().write(&pe).unwrap();
    golden().write(&pa).unwrap();
    let mut b = golden();
    b.insert(
        "points",
        NdArray::f64(&[2, 3], vec![1.0, 2.0, 3.0, 4.0, 5.5, 6.0]),
    );
    b.write(&pb).unwrap();
    let bin = env!("CARGO_BIN_EXE_descsynth");
    let run = |a: &PathBuf, extra: &[&str]| {
        Command::new(bin)
            .args(["oracle", "compare", "--expected"])
            .arg(&pe)
            .arg("--actual")
            .arg(a)
            .args(extra)
            .output()
            .unwrap()
    };
    let ok = run(&pa, &[]);
    assert_eq!(
        ok.status.code(),
        Some(0),
        "{}",
        String::from_utf8_lossy(&ok.stderr)
    );
    let out = String::from_utf8_lossy(&ok.stdout);
    assert!(
        out.lines()
            .any(|l| l.starts_with("compare: PASS 3/3 arrays pass")),
        "{out}"
    );
    let bad = run(&pb, &["--json", d.join("r.json").to_str().unwrap()]);
    assert_eq!(bad.status.code(), Some(1));
    let out = String::from_utf8_lossy(&bad.stdout);
    assert!(out.contains("FAIL") && out.contains("[1,1]"), "{out}");
    // the worst element with both values and its errors, and the summary line
    assert!(
        out.contains("e=5.00000000000000000e0 a=5.50000000000000000e0 abs=5.000e-1 rel=1.000e-1"),
        "{out}"
    );
    assert!(
        out.lines()
            .any(|l| l.starts_with("compare: FAIL 2/3 arrays pass (out of tolerance 1,")),
        "{out}"
    );
    let err = String::from_utf8_lossy(&bad.stderr);
    assert_eq!(err.lines().count(), 1, "one clear line: {err}");
    let j: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(d.join("r.json")).unwrap()).unwrap();
    assert_eq!(j["arrays"][1]["status"], "fail");
    assert_eq!(j["arrays"][1]["worst"]["abs_error"], 0.5);
    assert_eq!(j["summary"]["passed"], false);
    assert_eq!(j["summary"]["out_of_tolerance"], 1);
    // --json alone: the report on stdout, nothing else there
    let o = run(&pb, &["--json"]);
    assert_eq!(o.status.code(), Some(1));
    let j: serde_json::Value = serde_json::from_slice(&o.stdout).expect("stdout is JSON");
    assert_eq!(j["arrays"][1]["worst"]["index"], serde_json::json!([1, 1]));
    assert_eq!(j["summary"]["pass"], 2);
    // a loose tolerance passes
    assert_eq!(run(&pb, &["--rtol", "0.2"]).status.code(), Some(0));
    // an unreadable file is a runtime error (1), a bad flag a usage error (2)
    assert_eq!(run(&d.join("nope.npz"), &[]).status.code(), Some(1));
    assert_eq!(run(&pa, &["--rtol", "x"]).status.code(), Some(2));
    std::fs::remove_dir_all(&d).unwrap();
}

#[test]
fn nan_where_finite_expected_is_named_and_worst_has_errors() {
    let t = Tolerance {
        rtol: 1e-3,
        atol: 0.0,
    };
    let e = NdArray::f64(&[2, 2], vec![1.0, 2.0, 4.0, 8.0]);
    let a = NdArray::f64(&[2, 2], vec![1.0, f64::NAN, 4.5, 8.0]);
    let r = compare_arrays("x", &e, &a, t);
    assert_eq!(r.status, Status::NanActual);
    assert_eq!((r.nan_actual, r.mismatches), (1, 2));
    let w = r.worst.unwrap();
    assert_eq!(w.index, vec![0, 1]);
    assert!(w.actual.is_nan() && w.abs_error.is_infinite());
    // without the NaN: out of tolerance, worst at (1, 0) with 0.5 abs and 0.125 rel
    let a = NdArray::f64(&[2, 2], vec![1.0, 2.0, 4.5, 8.0]);
    let r = compare_arrays("x", &e, &a, t);
    assert_eq!(r.status, Status::Fail);
    let w = r.worst.unwrap();
    assert_eq!(w.index, vec![1, 0]);
    assert_eq!((w.expected, w.actual), (4.0, 4.5));
    assert_eq!((w.abs_error, w.rel_error), (0.5, 0.125));
}

#[test]
fn float_width_passes_noted_float_against_integer_is_a_dtype_mismatch() {
    let t = Tolerance::default();
    let e = NdArray::f64(&[2], vec![1.0, 2.0]);
    let r = compare_arrays("x", &e, &NdArray::f32(&[2], vec![1.0, 2.0]), t);
    assert_eq!(r.status, Status::Pass);
    assert!(r.dtype_differs);
    let r = compare_arrays("x", &e, &NdArray::i64(&[2], vec![1, 2]), t);
    assert_eq!(r.status, Status::DtypeMismatch);
    let r = compare_arrays(
        "m",
        &NdArray::i64(&[2], vec![1, 2]),
        &NdArray::new(vec![2], Data::I32(vec![1, 2])).unwrap(),
        t,
    );
    assert_eq!(r.status, Status::Pass, "integer widths compare exactly");
}

#[test]
fn every_failure_kind_is_named_in_the_table_and_the_summary() {
    // not under dir(): another test removes that one when it ends
    let d = std::env::temp_dir().join(format!("descsynth-compare-kinds-{}", std::process::id()));
    std::fs::create_dir_all(&d).unwrap();
    let (pe, pa) = (d.join("e.npz"), d.join("a.npz"));
    let mut e = golden();
    e.insert("scores", NdArray::f64(&[2], vec![0.5, 0.25]));
    e.insert("width", NdArray::f64(&[1], vec![3.0]));
    e.write(&pe).unwrap();
    let mut a = Npz::new();
    // points: other shape; matches as floats (dtype kind); valid missing; extra present;
    // scores NaN where finite; width float32 (passes, noted)
    a.insert(
        "points",
        NdArray::f64(&[6], vec![1.0, 2.0, 3.0, 4.0, 5.0, 6.0]),
    );
    a.insert("matches", NdArray::f64(&[3], vec![0.0, -1.0, 2.0]));
    a.insert("extra", NdArray::f64(&[1], vec![0.0]));
    a.insert("scores", NdArray::f64(&[2], vec![0.5, f64::NAN]));
    a.insert("width", NdArray::f32(&[1], vec![3.0]));
    a.write(&pa).unwrap();
    let r = compare_files(&pe, &pa, Tolerance::default()).unwrap();
    let st = |n: &str| r.arrays.iter().find(|x| x.name == n).unwrap().status;
    assert_eq!(st("points"), Status::ShapeMismatch);
    assert_eq!(st("matches"), Status::DtypeMismatch);
    assert_eq!(st("valid"), Status::MissingActual);
    assert_eq!(st("extra"), Status::MissingExpected);
    assert_eq!(st("scores"), Status::NanActual);
    assert_eq!(st("width"), Status::Pass);
    let s = &r.summary;
    assert_eq!(
        (
            s.arrays,
            s.pass,
            s.shape,
            s.dtype,
            s.missing,
            s.extra,
            s.nan,
            s.out_of_tolerance
        ),
        (6, 1, 1, 1, 1, 1, 1, 0)
    );
    assert_eq!(s.dtype_width_differs, 1);
    let o = Command::new(env!("CARGO_BIN_EXE_descsynth"))
        .args(["oracle", "compare", "--expected"])
        .arg(&pe)
        .arg("--actual")
        .arg(&pa)
        .output()
        .unwrap();
    assert_eq!(o.status.code(), Some(1));
    let out = String::from_utf8_lossy(&o.stdout);
    for (label, note) in [
        ("SHAPE", "shape mismatch"),
        ("DTYPE", "dtype mismatch"),
        ("MISSING", "missing in actual"),
        ("EXTRA", "not in expected"),
        ("NAN", "NaN where finite expected at 1 of 2"),
        ("ok", "float width differs"),
    ] {
        assert!(
            out.lines()
                .any(|l| l.starts_with(label) && l.contains(note)),
            "{label} / {note}:\n{out}"
        );
    }
    assert!(out.contains("compare: FAIL 1/6 arrays pass (out of tolerance 0, nan 1, missing 1, extra 1, shape 1, dtype 1; float width differs 1)"), "{out}");
    let err = String::from_utf8_lossy(&o.stderr);
    assert_eq!(err.lines().count(), 1, "{err}");
    std::fs::remove_dir_all(&d).unwrap();
}

/// An upstream float64 file compares equal to itself at zero tolerance, with every error exactly
/// 0: the committed fixture on every clone, and the reference folder's copy when
/// `DESCSYNTH_REFERENCE` is set.
#[test]
fn upstream_float64_file_matches_itself_exactly() {
    let rel = "xfeat_lighterglue/lighterglue_io_f64.npz";
    let mut files = vec![PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .join("fixtures/upstream")
        .join(rel)];
    if let Some(r) = std::env::var_os("DESCSYNTH_REFERENCE") {
        files.push(PathBuf::from(r).join(rel));
    }
    for p in files {
        let rep = compare_files(
            &p,
            &p,
            Tolerance {
                rtol: 0.0,
                atol: 0.0,
            },
        )
        .unwrap_or_else(|e| panic!("{}: {e}", p.display()));
        assert!(rep.passed(), "{}", rep.table());
        assert!(
            rep.arrays.len() >= 5,
            "{}: {} arrays",
            p.display(),
            rep.arrays.len()
        );
        assert!(rep.arrays.iter().all(|a| a.max_abs == 0.0));
    }
}
