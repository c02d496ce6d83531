//! Array-by-array comparison of an expected and an actual npz file (`descsynth oracle compare`).
//!
//! An element passes when `|a - e| <= atol + rtol * |e|` (numpy's `isclose` rule, asymmetric: the
//! tolerance scales with the expected value). NaN matches NaN and an infinity matches the same
//! infinity; anything else against a non-finite value fails. Integer and bool arrays are compared
//! exactly (on both sides integer: as `i64`; mixed with floats: exact in `f64`).
//!
//! Each array gets one [`Status`], so that every way of breaking the contract is named as such:
//! missing on either side, a shape mismatch, a dtype of another kind (a float array where the
//! golden file has integers or bools, or the reverse), NaN where the expected value is finite, or
//! elements out of tolerance. A float width difference alone (a float32 implementation against
//! float64 golden files, the normal use) passes and is noted (`dtype_differs`).
//!
//! Per array the report gives the maximum absolute error `max |a - e|`, the maximum relative error
//! `max |a - e| / |e|` (infinite where `e = 0` and `a != e`), and the worst element: the one with the
//! largest ratio of its error to its allowance `atol + rtol |e|`, with its index, both values and
//! its absolute and relative error. [`CompareReport::summary_line`] is one line starting with
//! `compare: PASS` or `compare: FAIL` for CI logs; the whole report serialises to JSON.

use crate::io::npz::{Data, NdArray, Npz, NpzError};
use serde::Serialize;
use std::collections::BTreeSet;
use std::path::Path;

/// The tolerance of a comparison.
#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
pub struct Tolerance {
    pub rtol: f64,
    pub atol: f64,
}

impl Default for Tolerance {
    /// `rtol = 1e-9`, `atol = 1e-12`: the float64 agreement the reference README asks for.
    fn default() -> Self {
        Tolerance {
            rtol: 1e-9,
            atol: 1e-12,
        }
    }
}

/// Outcome for one array.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum Status {
    /// Every element within tolerance.
    Pass,
    /// Some element out of tolerance (and no NaN where a finite value was expected).
    Fail,
    /// The actual array has NaN where the expected value is finite.
    NanActual,
    /// In the expected file only.
    MissingActual,
    /// In the actual file only.
    MissingExpected,
    /// Shapes differ.
    ShapeMismatch,
    /// One side is a float array, the other integer or bool (values not compared).
    DtypeMismatch,
}

impl Status {
    /// Short label for the table.
    pub fn label(&self) -> &'static str {
        match self {
            Status::Pass => "ok",
            Status::Fail => "FAIL",
            Status::NanActual => "NAN",
            Status::MissingActual => "MISSING",
            Status::MissingExpected => "EXTRA",
            Status::ShapeMismatch => "SHAPE",
            Status::DtypeMismatch => "DTYPE",
        }
    }
}

/// The element with the largest error relative to its allowance.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct Worst {
    /// Multi-index of the element (row-major).
    pub index: Vec<usize>,
    pub expected: f64,
    pub actual: f64,
    /// `|actual - expected|` (infinite where one side is NaN or an infinity the other lacks).
    pub abs_error: f64,
    /// `|actual - expected| / |expected|` (infinite where `expected = 0` and the values differ).
    pub rel_error: f64,
}

/// Comparison of one array.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct ArrayReport {
    pub name: String,
    pub status: Status,
    pub expected_shape: Option<Vec<usize>>,
    pub actual_shape: Option<Vec<usize>>,
    pub expected_dtype: Option<String>,
    pub actual_dtype: Option<String>,
    /// Both sides present with different dtypes (a float width difference passes; a float
    /// against an integer or bool array is [`Status::DtypeMismatch`]).
    pub dtype_differs: bool,
    /// Whether the array was compared exactly (integers or bools involved).
    pub exact: bool,
    /// `max |a - e|` over elements (0 for empty or uncompared arrays).
    pub max_abs: f64,
    /// `max |a - e| / |e|` over elements with `a != e`.
    pub max_rel: f64,
    /// Number of elements out of tolerance (NaN ones included).
    pub mismatches: usize,
    /// Number of elements where the expected value is finite and the actual one NaN.
    pub nan_actual: usize,
    /// Number of elements compared.
    pub count: usize,
    pub worst: Option<Worst>,
}

/// Counts over the arrays of a [`CompareReport`] (for the summary line and JSON).
#[derive(Clone, Debug, Default, PartialEq, Eq, Serialize)]
pub struct Summary {
    /// Every array present on both sides, of the same shape and kind, within tolerance.
    pub passed: bool,
    /// Arrays in either file.
    pub arrays: usize,
    /// Arrays with status `pass`.
    pub pass: usize,
    /// Arrays out of tolerance without NaN ([`Status::Fail`]).
    pub out_of_tolerance: usize,
    /// [`Status::NanActual`].
    pub nan: usize,
    /// [`Status::MissingActual`].
    pub missing: usize,
    /// [`Status::MissingExpected`].
    pub extra: usize,
    /// [`Status::ShapeMismatch`].
    pub shape: usize,
    /// [`Status::DtypeMismatch`].
    pub dtype: usize,
    /// Arrays that passed with another float width (noted, not failed).
    pub dtype_width_differs: usize,
}

/// Comparison of two files.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct CompareReport {
    pub expected: String,
    pub actual: String,
    pub tolerance: Tolerance,
    /// One entry per array name in either file, sorted by name.
    pub arrays: Vec<ArrayReport>,
    /// Counts by status.
    pub summary: Summary,
}

fn fmt_index(i: &[usize]) -> String {
    i.iter()
        .map(|x| x.to_string())
        .collect::<Vec<_>>()
        .join(",")
}

impl CompareReport {
    fn new(
        expected: String,
        actual: String,
        tolerance: Tolerance,
        arrays: Vec<ArrayReport>,
    ) -> Self {
        let n = |s: Status| arrays.iter().filter(|a| a.status == s).count();
        let summary = Summary {
            passed: arrays.iter().all(|a| a.status == Status::Pass),
            arrays: arrays.len(),
            pass: n(Status::Pass),
            out_of_tolerance: n(Status::Fail),
            nan: n(Status::NanActual),
            missing: n(Status::MissingActual),
            extra: n(Status::MissingExpected),
            shape: n(Status::ShapeMismatch),
            dtype: n(Status::DtypeMismatch),
            dtype_width_differs: arrays
                .iter()
                .filter(|a| a.status == Status::Pass && a.dtype_differs)
                .count(),
        };
        CompareReport {
            expected,
            actual,
            tolerance,
            arrays,
            summary,
        }
    }

    /// Whether every array is present on both sides, has the same shape and is within tolerance.
    pub fn passed(&self) -> bool {
        self.summary.passed
    }

    /// Number of arrays that did not pass.
    pub fn failures(&self) -> usize {
        self.summary.arrays - self.summary.pass
    }

    /// One line for CI logs, `compare: PASS|FAIL <pass>/<arrays> arrays ...` with the count of each
    /// failure kind, the tolerance and both paths (grep for `^compare: FAIL`).
    pub fn summary_line(&self) -> String {
        let s = &self.summary;
        format!(
            "compare: {} {}/{} arrays pass (out of tolerance {}, nan {}, missing {}, extra {}, shape {}, dtype {}; float width differs {}) rtol {:e} atol {:e} expected {} actual {}",
            if s.passed { "PASS" } else { "FAIL" },
            s.pass,
            s.arrays,
            s.out_of_tolerance,
            s.nan,
            s.missing,
            s.extra,
            s.shape,
            s.dtype,
            s.dtype_width_differs,
            self.tolerance.rtol,
            self.tolerance.atol,
            self.expected,
            self.actual
        )
    }

    /// A fixed-width text table: status, name, shape, dtypes, max abs / rel error, the worst
    /// element (index, expected, actual, abs and rel error) and a note naming what failed; then
    /// [`CompareReport::summary_line`].
    pub fn table(&self) -> String {
        let shape = |s: &Option<Vec<usize>>| match s {
            Some(v) => format!("({})", fmt_index(v)),
            None => "-".into(),
        };
        let rows: Vec<[String; 8]> = self
            .arrays
            .iter()
            .map(|a| {
                let shp = if a.expected_shape == a.actual_shape || a.actual_shape.is_none() {
                    shape(&a.expected_shape)
                } else if a.expected_shape.is_none() {
                    shape(&a.actual_shape)
                } else {
                    format!("{} vs {}", shape(&a.expected_shape), shape(&a.actual_shape))
                };
                let dt = match (&a.expected_dtype, &a.actual_dtype) {
                    (Some(e), Some(x)) if e == x => e.clone(),
                    (Some(e), Some(x)) => format!("{e}/{x}"),
                    (Some(e), None) => e.clone(),
                    (None, Some(x)) => x.clone(),
                    (None, None) => "-".into(),
                };
                let compared = matches!(a.status, Status::Pass | Status::Fail | Status::NanActual);
                let num = |v: f64| {
                    if compared {
                        format!("{v:.3e}")
                    } else {
                        "-".into()
                    }
                };
                let worst = match &a.worst {
                    Some(w) if a.mismatches > 0 || a.max_abs > 0.0 => format!(
                        "[{}] e={:.17e} a={:.17e} abs={:.3e} rel={:.3e}",
                        fmt_index(&w.index),
                        w.expected,
                        w.actual,
                        w.abs_error,
                        w.rel_error
                    ),
                    _ => "-".into(),
                };
                let note = match a.status {
                    Status::Pass if a.dtype_differs => "float width differs".to_string(),
                    Status::Pass => String::new(),
                    Status::Fail => format!("{} of {} out of tolerance", a.mismatches, a.count),
                    Status::NanActual => format!(
                        "NaN where finite expected at {} of {} ({} out in all)",
                        a.nan_actual, a.count, a.mismatches
                    ),
                    Status::MissingActual => "missing in actual".into(),
                    Status::MissingExpected => "not in expected".into(),
                    Status::ShapeMismatch => "shape mismatch".into(),
                    Status::DtypeMismatch => "dtype mismatch (float vs integer/bool)".into(),
                };
                [
                    a.status.label().to_string(),
                    a.name.clone(),
                    shp,
                    dt,
                    num(a.max_abs),
                    num(a.max_rel),
                    worst,
                    note,
                ]
            })
            .collect();
        let head = [
            "status", "name", "shape", "dtype", "max_abs", "max_rel", "worst", "note",
        ];
        let mut w = head.map(|h| h.len());
        for r in &rows {
            for (k, c) in r.iter().enumerate() {
                w[k] = w[k].max(c.len());
            }
        }
        let line = |r: &[String]| {
            let mut s = String::new();
            for (k, c) in r.iter().enumerate() {
                if k + 1 == r.len() {
                    s.push_str(c);
                } else {
                    s.push_str(&format!("{c:<width$}  ", width = w[k]));
                }
            }
            s.trim_end().to_string() + "\n"
        };
        let mut out = line(&head.map(|h| h.to_string()));
        for r in &rows {
            out.push_str(&line(r));
        }
        out.push_str(&self.summary_line());
        out.push('\n');
        out
    }
}

fn unravel(mut flat: usize, shape: &[usize]) -> Vec<usize> {
    let mut idx = vec![0; shape.len()];
    for d in (0..shape.len()).rev() {
        if shape[d] > 0 {
            idx[d] = flat % shape[d];
            flat /= shape[d];
        }
    }
    idx
}

fn is_exact(d: &Data) -> bool {
    !matches!(d, Data::F64(_) | Data::F32(_) | Data::F16(_))
}

impl ArrayReport {
    /// The report of `name` before any value is compared: shapes and dtypes of the arrays that
    /// exist, no statistics.
    fn unmeasured(name: &str, status: Status, e: Option<&NdArray>, a: Option<&NdArray>) -> Self {
        ArrayReport {
            name: name.to_string(),
            status,
            expected_shape: e.map(|x| x.shape.clone()),
            actual_shape: a.map(|x| x.shape.clone()),
            expected_dtype: e.map(|x| x.data.dtype_name().to_string()),
            actual_dtype: a.map(|x| x.data.dtype_name().to_string()),
            dtype_differs: false,
            exact: false,
            max_abs: 0.0,
            max_rel: 0.0,
            mismatches: 0,
            nan_actual: 0,
            count: 0,
            worst: None,
        }
    }
}

/// Compares one expected array with one actual array of the same name.
pub fn compare_arrays(name: &str, e: &NdArray, a: &NdArray, tol: Tolerance) -> ArrayReport {
    let mut r = ArrayReport::unmeasured(name, Status::Pass, Some(e), Some(a));
    r.dtype_differs = e.data.dtype_name() != a.data.dtype_name();
    r.exact = is_exact(&e.data) || is_exact(&a.data);
    if e.shape != a.shape {
        r.status = Status::ShapeMismatch;
        return r;
    }
    if is_exact(&e.data) != is_exact(&a.data) {
        r.status = Status::DtypeMismatch;
        return r;
    }
    let (ev, av) = (e.to_f64_vec(), a.to_f64_vec());
    let (rtol, atol) = if r.exact {
        (0.0, 0.0)
    } else {
        (tol.rtol, tol.atol)
    };
    // both integer: exact i64 comparison (f64 loses integers beyond 2^53)
    let ints = match (e.to_i64_vec(), a.to_i64_vec()) {
        (Some(x), Some(y)) => Some((x, y)),
        _ => None,
    };
    let mut worst_ratio = -1.0f64;
    let mut worst_at = None;
    let err = |i: usize| -> (f64, f64, bool) {
        let (x, y) = (ev[i], av[i]);
        let (diff, equal) = match &ints {
            Some((xi, yi)) => {
                let d = (xi[i] as i128 - yi[i] as i128).unsigned_abs() as f64;
                (d, xi[i] == yi[i])
            }
            None => {
                if x.is_nan() || y.is_nan() {
                    let both = x.is_nan() && y.is_nan();
                    (if both { 0.0 } else { f64::INFINITY }, both)
                } else if x.is_infinite() || y.is_infinite() {
                    let same = x == y;
                    (if same { 0.0 } else { f64::INFINITY }, same)
                } else {
                    let d = (y - x).abs();
                    (d, d <= atol + rtol * x.abs())
                }
            }
        };
        let rel = if diff == 0.0 {
            0.0
        } else if x != 0.0 && x.is_finite() {
            diff / x.abs()
        } else {
            f64::INFINITY
        };
        (diff, rel, equal)
    };
    for i in 0..ev.len() {
        let x = ev[i];
        let (diff, rel, equal) = err(i);
        let allowance = atol + rtol * if x.is_finite() { x.abs() } else { 0.0 };
        // exact arrays: the worst element is the one with the largest difference
        let ratio = if diff == 0.0 {
            0.0
        } else if r.exact {
            diff
        } else if allowance > 0.0 {
            diff / allowance
        } else {
            f64::INFINITY
        };
        r.max_abs = r.max_abs.max(diff);
        r.max_rel = r.max_rel.max(rel);
        if !equal {
            r.mismatches += 1;
        }
        if x.is_finite() && av[i].is_nan() {
            r.nan_actual += 1;
        }
        if ratio > worst_ratio {
            worst_ratio = ratio;
            worst_at = Some(i);
        }
    }
    r.count = ev.len();
    r.worst = worst_at.map(|i| {
        let (abs_error, rel_error, _) = err(i);
        Worst {
            index: unravel(i, &e.shape),
            expected: ev[i],
            actual: av[i],
            abs_error,
            rel_error,
        }
    });
    if r.nan_actual > 0 {
        r.status = Status::NanActual;
    } else if r.mismatches > 0 {
        r.status = Status::Fail;
    }
    r
}

/// Compares every array of two archives (the union of their names).
pub fn compare_npz(expected: &Npz, actual: &Npz, tol: Tolerance) -> CompareReport {
    let names: BTreeSet<&String> = expected.arrays.keys().chain(actual.arrays.keys()).collect();
    let arrays = names
        .into_iter()
        .map(|n| match (expected.arrays.get(n), actual.arrays.get(n)) {
            (Some(e), Some(a)) => compare_arrays(n, e, a, tol),
            (e, a) => {
                let status = if e.is_some() {
                    Status::MissingActual
                } else {
                    Status::MissingExpected
                };
                ArrayReport::unmeasured(n, status, e, a)
            }
        })
        .collect();
    CompareReport::new(
        expected.path.display().to_string(),
        actual.path.display().to_string(),
        tol,
        arrays,
    )
}

/// Reads both files and compares them.
pub fn compare_files(
    expected: &Path,
    actual: &Path,
    tol: Tolerance,
) -> Result<CompareReport, NpzError> {
    let e = Npz::read(expected)?;
    let a = Npz::read(actual)?;
    Ok(compare_npz(&e, &a, tol))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn tolerance_rule_is_atol_plus_rtol_times_expected() {
        let tol = Tolerance {
            rtol: 1e-3,
            atol: 1e-6,
        };
        let e = NdArray::f64(&[3], vec![1.0, 100.0, 0.0]);
        let ok = NdArray::f64(&[3], vec![1.0 + 0.9e-3, 100.0 - 0.09, 0.9e-6]);
        assert_eq!(compare_arrays("x", &e, &ok, tol).status, Status::Pass);
        let bad = NdArray::f64(&[3], vec![1.0, 100.0, 2e-6]);
        let r = compare_arrays("x", &e, &bad, tol);
        assert_eq!(r.status, Status::Fail);
        assert_eq!(r.mismatches, 1);
        assert_eq!(r.worst.as_ref().unwrap().index, vec![2]);
        assert_eq!(r.max_rel, f64::INFINITY);
        assert!((r.max_abs - 2e-6).abs() < 1e-18);
    }

    #[test]
    fn nan_and_infinities() {
        let t = Tolerance::default();
        let e = NdArray::f64(&[2], vec![f64::NAN, f64::INFINITY]);
        assert_eq!(compare_arrays("x", &e, &e.clone(), t).status, Status::Pass);
        let a = NdArray::f64(&[2], vec![0.0, f64::INFINITY]);
        assert_eq!(compare_arrays("x", &e, &a, t).status, Status::Fail);
        let a = NdArray::f64(&[2], vec![f64::NAN, f64::NEG_INFINITY]);
        assert_eq!(compare_arrays("x", &e, &a, t).worst.unwrap().index, vec![1]);
    }
}
