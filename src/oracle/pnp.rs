//! The contract of `descsynth oracle pnp`: PnP-RANSAC on a set of 2D-3D problems
//! ([`crate::pnp::estimate_absolute_pose`]; poselib's `estimate_absolute_pose`,
//! docs/components/pnp.md).
//!
//! Input arrays: `p{i}_points2D` (N_i x 2, pixels) and `p{i}_points3D` (N_i x 3) for i = 0, 1, ...
//! up to the first missing index. Output arrays per problem ([`to_npz`]): `p{i}_R` (3 x 3) and
//! `p{i}_t` (3) with `x_cam = R X_world + t`, `p{i}_num_inliers` and `p{i}_iterations` (0-d int64)
//! and `p{i}_inliers` (N_i bool); a problem without a pose has NaN `R` and `t`, zero counts and
//! no inliers. [`to_json`] gives the same results with timings, as the command writes for an
//! output not ending in `.npz`.

use super::OracleError;
use crate::geometry::camera::Camera;
use crate::io::npz::{NdArray, Npz};
use crate::pnp::{estimate_absolute_pose, PnpError, PnpResult, RansacOptions};
use nalgebra::{Vector2, Vector3};
use serde_json::{json, Value};

/// The outcome of one problem `p{i}`.
#[derive(Debug)]
pub struct PnpProblem {
    /// Number of correspondences N_i.
    pub points: usize,
    /// The estimate, or why there is none.
    pub result: Result<PnpResult, PnpError>,
    /// Wall time of the estimate in milliseconds (not deterministic; only [`to_json`] reports it).
    pub ms: f64,
}

/// Parses a SIMPLE_PINHOLE camera `"f,cx,cy"` (pixels) into a pinhole camera whose image size
/// `2 c + 1` is derived from the principal point (only validated, never used by PnP).
///
/// Errors: not three numbers, or a camera [`Camera::pinhole`] rejects.
pub fn parse_camera(s: &str) -> Result<Camera, OracleError> {
    let bad = |why: String| OracleError::Invalid(format!("--camera '{s}': {why}"));
    let v: Vec<f64> = s
        .split(',')
        .map(|x| x.trim().parse::<f64>())
        .collect::<Result<_, _>>()
        .map_err(|e| bad(format!("expected three numbers f,cx,cy ({e})")))?;
    if v.len() != 3 {
        return Err(bad(format!(
            "expected three numbers f,cx,cy, got {}",
            v.len()
        )));
    }
    let size = |c: f64| {
        if c.is_finite() {
            (2.0 * c + 1.0).max(1.0) as usize
        } else {
            1
        }
    };
    Camera::pinhole(size(v[1]), size(v[2]), v[0], v[0], v[1], v[2]).map_err(|e| bad(e.to_string()))
}

/// Runs [`estimate_absolute_pose`] with `camera` and `options` on every problem of `input`, in
/// index order (each problem uses `options.seed`, so each is reproducible on its own).
///
/// Errors: no `p0_points2D`, a mis-shaped array, a problem whose two arrays differ in length. A
/// problem RANSAC cannot solve is not an error: its [`PnpProblem::result`] says why.
pub fn solve_problems(
    input: &Npz,
    camera: &Camera,
    options: &RansacOptions,
) -> Result<Vec<PnpProblem>, OracleError> {
    let mut problems = Vec::new();
    let mut i = 0usize;
    while input.arrays.contains_key(&format!("p{i}_points2D")) {
        let (p2, s2) = input.get_f64(&format!("p{i}_points2D"), &[None, Some(2)])?;
        let (p3, s3) = input.get_f64(&format!("p{i}_points3D"), &[None, Some(3)])?;
        if s2[0] != s3[0] {
            return Err(OracleError::Invalid(format!(
                "problem {i}: {} 2D points but {} 3D points",
                s2[0], s3[0]
            )));
        }
        let p2: Vec<_> = p2.chunks(2).map(|c| Vector2::new(c[0], c[1])).collect();
        let p3: Vec<_> = p3
            .chunks(3)
            .map(|c| Vector3::new(c[0], c[1], c[2]))
            .collect();
        let start = std::time::Instant::now();
        let result = estimate_absolute_pose(&p2, &p3, camera, options);
        let ms = match &result {
            Ok(r) => r.time_ms,
            Err(_) => start.elapsed().as_secs_f64() * 1e3,
        };
        problems.push(PnpProblem {
            points: s2[0],
            result,
            ms,
        });
        i += 1;
    }
    if i == 0 {
        return Err(OracleError::Invalid(format!(
            "{}: no problem p0_points2D found",
            input.path.display()
        )));
    }
    Ok(problems)
}

/// The output arrays of the problems (module doc); no timing, so the archive is reproducible.
pub fn to_npz(problems: &[PnpProblem]) -> Npz {
    let mut arrays = Npz::new();
    for (i, p) in problems.iter().enumerate() {
        let (rot, tr, ni, it, inl) = match &p.result {
            Ok(r) => (
                (0..9).map(|k| r.pose.rotation[(k / 3, k % 3)]).collect(),
                r.pose.translation.iter().copied().collect(),
                r.num_inliers as i64,
                r.iterations as i64,
                r.inliers.clone(),
            ),
            Err(_) => (
                vec![f64::NAN; 9],
                vec![f64::NAN; 3],
                0,
                0,
                vec![false; p.points],
            ),
        };
        arrays.insert(&format!("p{i}_R"), NdArray::f64(&[3, 3], rot));
        arrays.insert(&format!("p{i}_t"), NdArray::f64(&[3], tr));
        arrays.insert(&format!("p{i}_num_inliers"), NdArray::i64(&[], vec![ni]));
        arrays.insert(&format!("p{i}_iterations"), NdArray::i64(&[], vec![it]));
        arrays.insert(&format!("p{i}_inliers"), NdArray::bool(&[inl.len()], inl));
    }
    arrays
}

/// The problems as a JSON list, one object a problem:
/// `{"problem": i, "R": [[..],[..],[..]], "t": [..], "num_inliers": n, "iterations": k, "ms": t}`;
/// a problem without a pose has `"R": null, "t": null`, zero counts and an `"error"` string.
pub fn to_json(problems: &[PnpProblem]) -> Value {
    let list = problems
        .iter()
        .enumerate()
        .map(|(i, p)| match &p.result {
            Ok(r) => {
                let rm = r.pose.rotation;
                json!({
                    "problem": i,
                    "R": (0..3).map(|a| (0..3).map(|b| rm[(a, b)]).collect::<Vec<_>>()).collect::<Vec<_>>(),
                    "t": [r.pose.translation.x, r.pose.translation.y, r.pose.translation.z],
                    "num_inliers": r.num_inliers,
                    "iterations": r.iterations,
                    "ms": p.ms,
                })
            }
            Err(e) => json!({
                "problem": i,
                "R": null,
                "t": null,
                "num_inliers": 0,
                "iterations": 0,
                "ms": p.ms,
                "error": e.to_string(),
            }),
        })
        .collect();
    Value::Array(list)
}

/// The npz contract in one call: [`solve_problems`] then [`to_npz`].
pub fn run_oracle(
    input: &Npz,
    camera: &Camera,
    options: &RansacOptions,
) -> Result<Npz, OracleError> {
    Ok(to_npz(&solve_problems(input, camera, options)?))
}
