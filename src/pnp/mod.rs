//! PnP-RANSAC: the P3P minimal solver, LO-RANSAC with MSAC scoring, Levenberg-Marquardt refinement, and localisation metrics.
//!
//! The last stage of the method (paper section III-E, "localisation"): a query's 2D keypoints with
//! the scene coordinates D2S predicts for them (and their reliabilities) become a camera pose.
//! D2S's evaluation calls poselib's `estimate_absolute_pose` with a 12-pixel threshold;
//! [`estimate_absolute_pose`] computes the same thing (poselib `PoseLib/robust.cc`):
//!
//! 1. undistort the 2D points ([`Camera::pixel_to_normalized`]),
//! 2. LO-RANSAC ([`ransac`]) over P3P hypotheses ([`p3p`]) with MSAC scoring of the reprojection
//!    error in pixels ([`absolute`]),
//! 3. a final Levenberg-Marquardt refinement on SE(3) ([`refine`]) over the inliers with a Cauchy
//!    loss of scale τ/2 ([`loss`]), in the camera's own (distorted) pixel space.
//!
//! Module split as in poselib: the minimal solver knows nothing of RANSAC, RANSAC only an
//! [`ransac::Estimator`] interface, the losses and the refinement are separate.
// `!(x > 0.0)` is deliberate throughout: it is true for NaN, which must be rejected too.
#![allow(clippy::neg_cmp_op_on_partial_ord)]

pub mod absolute;
pub mod loss;
pub mod metrics;
pub mod p3p;
pub mod ransac;
pub mod refine;

use std::time::Instant;

use nalgebra::{SymmetricEigen, Vector2, Vector3};

use crate::geometry::camera::Camera;
use crate::geometry::pose::CamFromWorld;
use crate::util::rng::Rng;

pub use loss::RobustLoss;

/// D2S's reliability threshold: keypoints with predicted reliability r < 0.6 are dropped before PnP
/// (ais-lab/d2s evaluation).
pub const D2S_MIN_RELIABILITY: f64 = 0.6;

/// Why no pose came out.
#[derive(Debug, thiserror::Error, Clone, PartialEq)]
pub enum PnpError {
    #[error("PnP needs at least {need} correspondences, got {got}")]
    TooFewPoints { got: usize, need: usize },
    #[error("{points2d} 2D points but {points3d} 3D points")]
    LengthMismatch { points2d: usize, points3d: usize },
    #[error("{what} {index} is not finite")]
    NonFinite { what: &'static str, index: usize },
    #[error("invalid camera: {0}")]
    BadCamera(String),
    #[error("invalid RANSAC options: {0}")]
    BadOptions(String),
    #[error("degenerate input: {0}")]
    Degenerate(String),
    #[error("2D point {index} cannot be undistorted: {why}")]
    Undistort { index: usize, why: String },
    #[error("no pose found: {0}")]
    NoPoseFound(String),
}

/// Options of [`estimate_absolute_pose`]. `Default` is D2S's setting (poselib's defaults with a
/// 12-pixel threshold).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct RansacOptions {
    /// Inlier threshold τ on the reprojection error, pixels.
    pub max_reproj_error: f64,
    /// Probability of having drawn an all-inlier sample when the adaptive stop triggers.
    pub confidence: f64,
    pub min_iterations: usize,
    pub max_iterations: usize,
    /// Safety factor on the adaptive iteration bound (poselib's `dyn_num_trials_mult`: 3).
    pub dyn_num_trials_mult: f64,
    /// Seed of the sampler ([`Rng`]).
    pub seed: u64,
    /// Local optimisation of each new best minimal model (LO-RANSAC), and once after the loop.
    pub lo: bool,
    /// Final Levenberg-Marquardt refinement over the inliers.
    pub refine: bool,
    /// LM iterations of one local optimisation (poselib: 25).
    pub lo_max_iterations: usize,
    /// LM iterations of the final refinement (poselib: 100).
    pub refine_max_iterations: usize,
    /// Loss of the final refinement; `None` = Cauchy with scale τ/2 (poselib's Python default).
    pub refine_loss: Option<RobustLoss>,
    /// A pose supported by fewer inliers is reported as [`PnpError::NoPoseFound`] (a minimal
    /// sample always fits itself, so 3 inliers prove nothing).
    pub min_inliers: usize,
}

impl Default for RansacOptions {
    fn default() -> Self {
        RansacOptions {
            max_reproj_error: 12.0,
            confidence: 0.9999,
            min_iterations: 1000,
            max_iterations: 100_000,
            dyn_num_trials_mult: 3.0,
            seed: 0,
            lo: true,
            refine: true,
            lo_max_iterations: 25,
            refine_max_iterations: 100,
            refine_loss: None,
            min_inliers: 4,
        }
    }
}

/// The estimated pose and its support.
#[derive(Clone, Debug, PartialEq)]
pub struct PnpResult {
    /// `x_cam = R X_world + t`.
    pub pose: CamFromWorld<f64>,
    /// Per input correspondence: reprojection error < τ under `pose` (and in front of the camera).
    pub inliers: Vec<bool>,
    pub num_inliers: usize,
    /// RANSAC samples drawn.
    pub iterations: usize,
    /// Local optimisations run inside RANSAC (including the one after the loop).
    pub lo_runs: usize,
    /// LM steps of the final refinement.
    pub refinement_steps: usize,
    /// MSAC score Σ min(e², τ²) of `pose` in pixels².
    pub score: f64,
    /// Wall time of the estimate (not deterministic; everything else is).
    pub time_ms: f64,
}

/// Checks lengths, finiteness, count, camera and options.
fn validate(
    points2d: &[Vector2<f64>],
    points3d: &[Vector3<f64>],
    camera: &Camera,
    options: &RansacOptions,
) -> Result<(), PnpError> {
    if points2d.len() != points3d.len() {
        return Err(PnpError::LengthMismatch {
            points2d: points2d.len(),
            points3d: points3d.len(),
        });
    }
    let need = options.min_inliers.max(4);
    if points2d.len() < need {
        return Err(PnpError::TooFewPoints {
            got: points2d.len(),
            need,
        });
    }
    if let Some(index) = points2d
        .iter()
        .position(|p| !(p.x.is_finite() && p.y.is_finite()))
    {
        return Err(PnpError::NonFinite {
            what: "2D point",
            index,
        });
    }
    if let Some(index) = points3d
        .iter()
        .position(|p| !p.iter().all(|v| v.is_finite()))
    {
        return Err(PnpError::NonFinite {
            what: "3D point",
            index,
        });
    }
    camera
        .validate()
        .map_err(|e| PnpError::BadCamera(e.to_string()))?;
    check_options(options)
}

/// Checks the RANSAC options on their own (every estimate does): a finite positive threshold,
/// confidence in (0, 1), `0 <= min_iterations <= max_iterations` with `max_iterations > 0`, a
/// finite positive trial multiplier and loss scale. Callers that run many estimates with one set
/// of options check it once up front, so that a bad option is one error rather than a failure of
/// every estimate.
pub fn check_options(options: &RansacOptions) -> Result<(), PnpError> {
    let o = options;
    if !(o.max_reproj_error.is_finite() && o.max_reproj_error > 0.0) {
        return Err(PnpError::BadOptions(format!(
            "max_reproj_error must be finite and positive, got {}",
            o.max_reproj_error
        )));
    }
    if !(o.confidence > 0.0 && o.confidence < 1.0) {
        return Err(PnpError::BadOptions(format!(
            "confidence must lie in (0, 1), got {}",
            o.confidence
        )));
    }
    if o.max_iterations == 0 || o.min_iterations > o.max_iterations {
        return Err(PnpError::BadOptions(format!(
            "need 0 <= min_iterations ({}) <= max_iterations ({}), max_iterations > 0",
            o.min_iterations, o.max_iterations
        )));
    }
    if !(o.dyn_num_trials_mult.is_finite() && o.dyn_num_trials_mult > 0.0) {
        return Err(PnpError::BadOptions(format!(
            "dyn_num_trials_mult must be finite and positive, got {}",
            o.dyn_num_trials_mult
        )));
    }
    if let Some(s) = o.refine_loss.and_then(|l| l.scale()) {
        if !(s.is_finite() && s > 0.0) {
            return Err(PnpError::BadOptions(format!("refine loss scale {s}")));
        }
    }
    Ok(())
}

/// Errors when the 3D points are (numerically) all on one line or all coincide: then the pose is
/// not determined (it can spin about the line).
///
/// Scale-free: the points coincide when their largest offset from the centroid is not above
/// `1e-12` of the centroid's size (rounding of the centroid itself, for points far from the
/// origin), and they lie on one line when the second eigenvalue of the covariance of the offsets,
/// divided by that largest offset (so that points near `1e200` do not overflow), is at most
/// `1e-12` of the first.
fn check_not_collinear(points3d: &[Vector3<f64>]) -> Result<(), PnpError> {
    let n = points3d.len() as f64;
    let mean = points3d.iter().fold(Vector3::zeros(), |a, p| a + p / n);
    let spread = points3d
        .iter()
        .map(|p| (p - mean).amax())
        .fold(0.0, f64::max);
    if !(spread > 1e-12 * mean.amax()) {
        return Err(PnpError::Degenerate("all 3D points coincide".into()));
    }
    let mut cov = nalgebra::Matrix3::zeros();
    for p in points3d {
        let d = (p - mean) / spread;
        cov += d * d.transpose();
    }
    let eig = SymmetricEigen::new(cov / n);
    let mut ev = [eig.eigenvalues[0], eig.eigenvalues[1], eig.eigenvalues[2]];
    ev.sort_by(|a, b| b.total_cmp(a));
    if ev[1] <= 1e-12 * ev[0] {
        return Err(PnpError::Degenerate("all 3D points lie on one line".into()));
    }
    Ok(())
}

/// Absolute pose from 2D-3D correspondences by LO-RANSAC + P3P + LM (poselib's
/// `estimate_absolute_pose`, `PoseLib/robust.cc`; see the module doc for the steps).
///
/// `points2d` are pixels in `camera` (pinhole or SIMPLE_RADIAL; pixel-centre convention of
/// docs/CONVENTIONS.md), `points3d` world points. Deterministic for `options.seed`. Bad input
/// (fewer than 4 points, mismatched lengths, NaN/inf, collinear 3D points, a bad camera) and the
/// absence of any pose with at least `min_inliers` inliers in front of the camera are errors.
pub fn estimate_absolute_pose(
    points2d: &[Vector2<f64>],
    points3d: &[Vector3<f64>],
    camera: &Camera,
    options: &RansacOptions,
) -> Result<PnpResult, PnpError> {
    let start = Instant::now();
    validate(points2d, points3d, camera, options)?;
    check_not_collinear(points3d)?;
    let (fx, fy, _, _) = camera.linear_params();
    let mut ideal = Vec::with_capacity(points2d.len());
    for (index, p) in points2d.iter().enumerate() {
        let n = camera
            .pixel_to_normalized(p)
            .map_err(|e| PnpError::Undistort {
                index,
                why: e.to_string(),
            })?;
        ideal.push(Vector2::new(fx * n.x, fy * n.y));
    }
    let thr = options.max_reproj_error;
    let mut est = absolute::AbsolutePoseEstimator::new(
        ideal,
        points3d.to_vec(),
        fx,
        fy,
        thr,
        options.lo_max_iterations,
    );
    let cfg = ransac::RansacConfig {
        confidence: options.confidence,
        min_iterations: options.min_iterations,
        max_iterations: options.max_iterations,
        iterations_factor: options.dyn_num_trials_mult,
        lo: options.lo,
        final_lo: options.lo,
    };
    let mut rng = Rng::new(options.seed);
    let out = ransac::ransac(&mut est, &cfg, &mut rng);
    let Some(mut pose) = out.model else {
        return Err(PnpError::NoPoseFound(format!(
            "no minimal sample in {} iterations gave a pose with positive depths",
            out.iterations
        )));
    };
    let mut refinement_steps = 0;
    if options.refine && out.score.inliers > 3 {
        let mask = est.inlier_mask(&pose);
        let (p2, p3): (Vec<Vector2<f64>>, Vec<Vector3<f64>>) = mask
            .iter()
            .zip(points2d.iter().zip(points3d))
            .filter(|(m, _)| **m)
            .map(|(_, (a, b))| (*a, *b))
            .unzip();
        let lm = refine::LmOptions {
            max_iterations: options.refine_max_iterations,
            loss: options
                .refine_loss
                .unwrap_or(RobustLoss::Cauchy { scale: 0.5 * thr }),
            ..refine::LmOptions::default()
        };
        let intr = refine::Intrinsics::of_camera(camera);
        refinement_steps = refine::refine_pose(&p2, &p3, &intr, &mut pose, &lm).iterations;
    }
    let inliers = est.inlier_mask(&pose);
    let num_inliers = inliers.iter().filter(|b| **b).count();
    let score = ransac::Estimator::score(&est, &pose, f64::INFINITY).cost;
    if num_inliers < options.min_inliers {
        return Err(PnpError::NoPoseFound(format!(
            "the best pose has {num_inliers} inliers within {thr} px in front of the camera, \
             fewer than {}",
            options.min_inliers
        )));
    }
    Ok(PnpResult {
        pose,
        inliers,
        num_inliers,
        iterations: out.iterations,
        lo_runs: out.lo_runs,
        refinement_steps,
        score,
        time_ms: start.elapsed().as_secs_f64() * 1e3,
    })
}

/// Indices of the correspondences with reliability `r >= min_reliability` (D2S keeps r >= 0.6,
/// [`D2S_MIN_RELIABILITY`]). Errors on NaN reliabilities.
pub fn filter_by_reliability(
    reliability: &[f64],
    min_reliability: f64,
) -> Result<Vec<usize>, PnpError> {
    if let Some(index) = reliability.iter().position(|r| r.is_nan()) {
        return Err(PnpError::NonFinite {
            what: "reliability",
            index,
        });
    }
    Ok(reliability
        .iter()
        .enumerate()
        .filter(|(_, r)| **r >= min_reliability)
        .map(|(i, _)| i)
        .collect())
}

/// [`estimate_absolute_pose`] on the correspondences with reliability `>= min_reliability` only;
/// the returned inlier mask covers all input correspondences (filtered ones are `false`).
pub fn estimate_absolute_pose_reliable(
    points2d: &[Vector2<f64>],
    points3d: &[Vector3<f64>],
    reliability: &[f64],
    min_reliability: f64,
    camera: &Camera,
    options: &RansacOptions,
) -> Result<PnpResult, PnpError> {
    if reliability.len() != points2d.len() || points3d.len() != points2d.len() {
        return Err(PnpError::LengthMismatch {
            points2d: points2d.len(),
            points3d: points3d.len().min(reliability.len()),
        });
    }
    let keep = filter_by_reliability(reliability, min_reliability)?;
    let p2: Vec<_> = keep.iter().map(|&i| points2d[i]).collect();
    let p3: Vec<_> = keep.iter().map(|&i| points3d[i]).collect();
    let mut res = estimate_absolute_pose(&p2, &p3, camera, options)?;
    let mut full = vec![false; points2d.len()];
    for (k, &i) in keep.iter().enumerate() {
        full[i] = res.inliers[k];
    }
    res.inliers = full;
    Ok(res)
}
