//! `descsynth localize evaluate` through the binary: CSV, JSON summary and PNG from two pose lists.

mod common;

use std::path::Path;
use std::process::Command;

/// `descsynth [--quiet] localize evaluate --estimates EST --truth GT --out OUT`, not yet run.
fn evaluate(quiet: bool, est: &Path, gt: &Path, out: &Path) -> Command {
    let mut c = common::descsynth();
    if quiet {
        c.arg("--quiet");
    }
    c.args(["localize", "evaluate", "--estimates"])
        .arg(est)
        .arg("--truth")
        .arg(gt)
        .arg("--out")
        .arg(out);
    c
}

#[test]
fn evaluate_writes_csv_json_and_png() {
    let dir = common::tmp_dir("localize");
    // Truth: three queries at the origin looking down +z. Estimates: exact, 3 cm off (centre moved
    // along x with identity rotation: t = -C), and one missing.
    std::fs::write(
        dir.join("gt.txt"),
        "# name qw qx qy qz tx ty tz\nq0 1 0 0 0 0 0 0\nq1 1 0 0 0 0 0 0\nq2 1 0 0 0 0 0 0\n",
    )
    .unwrap();
    std::fs::write(
        dir.join("est.txt"),
        "q0 1 0 0 0 0 0 0 525\nq1 1 0 0 0 -0.03 0 0\nextra 1 0 0 0 0 0 0\n",
    )
    .unwrap();
    let out = dir.join("out");
    let o = common::run_ok(&mut evaluate(
        true,
        &dir.join("est.txt"),
        &dir.join("gt.txt"),
        &out,
    ));
    let csv = std::fs::read_to_string(out.join("errors.csv")).unwrap();
    let rows: Vec<&str> = csv.lines().collect();
    assert_eq!(rows[0], "name,center_cm,rotation_deg,inliers,time_ms");
    assert_eq!(rows.len(), 4);
    assert!(rows[1].starts_with("q0,0,0"), "{}", rows[1]);
    let c1: f64 = rows[2].split(',').nth(1).unwrap().parse().unwrap();
    assert!((c1 - 3.0).abs() < 1e-12);
    assert!(rows[3].starts_with("q2,inf,inf"));
    let s: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("summary.json")).unwrap()).unwrap();
    assert_eq!(s["num_queries"], 3);
    assert_eq!(s["num_failed"], 1);
    assert!((s["median_center_cm"].as_f64().unwrap() - 3.0).abs() < 1e-12);
    assert!((s["within_5cm_5deg"].as_f64().unwrap() - 2.0 / 3.0).abs() < 1e-12);
    let png = std::fs::read(out.join("cdf.png")).unwrap();
    assert_eq!(&png[1..4], b"PNG");
    let stdout = String::from_utf8_lossy(&o.stdout);
    assert!(stdout.contains("3 queries (1 not localised)"), "{stdout}");
}

#[test]
fn evaluate_reports_a_malformed_list_in_one_line() {
    let dir = common::tmp_dir("localize-bad");
    std::fs::write(dir.join("gt.txt"), "q0 1 0 0 0 0 0\n").unwrap();
    let err = common::run_err(&mut evaluate(
        false,
        &dir.join("gt.txt"),
        &dir.join("gt.txt"),
        &dir.join("out"),
    ));
    assert!(err.contains("gt.txt:1"), "{err}");
    assert!(!err.contains("panicked"));
}
