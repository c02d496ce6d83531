//! `descsynth oracle pnp`: PnP-RANSAC on the problems of an npz file (issue 4's oracle contract).
//!
//! Reads `p{i}_points2D` (Nx2, pixels) and `p{i}_points3D` (Nx3) for i = 0, 1, ... until the first
//! missing index, runs [`descsynth::pnp::estimate_absolute_pose`] with a SIMPLE_PINHOLE camera
//! `f,cx,cy` and writes a JSON list with one object per problem:
//! `{"problem": i, "R": [[..],[..],[..]], "t": [..], "num_inliers": n, "iterations": k, "ms": t}`
//! with `x_cam = R X_world + t`. A problem without a pose has `"R": null, "t": null`,
//! `"num_inliers": 0` and an `"error"` string saying why.
//!
//! With an `--output` ending in `.npz` it writes arrays instead (no timing, so the file is
//! reproducible): `p{i}_R` (3x3), `p{i}_t` (3), `p{i}_num_inliers`, `p{i}_iterations` (0-d int64)
//! and `p{i}_inliers` (N bool); a problem without a pose has NaN `R` and `t`, zero counts and no
//! inliers.

use std::path::PathBuf;

use anyhow::{bail, Context};
use nalgebra::{Vector2, Vector3};
use serde_json::json;

use descsynth::geometry::camera::Camera;
use descsynth::io::npz::{NdArray, Npz};
use descsynth::pnp::{estimate_absolute_pose, RansacOptions};

/// Arguments of `descsynth oracle pnp`.
#[derive(clap::Args, Debug)]
pub struct Args {
    /// npz with p{i}_points2D (Nx2) and p{i}_points3D (Nx3), i = 0, 1, ...
    #[arg(long)]
    pub input: PathBuf,
    /// Output JSON list (or npz arrays when the name ends in `.npz`).
    #[arg(long)]
    pub output: PathBuf,
    /// SIMPLE_PINHOLE intrinsics "f,cx,cy" in pixels.
    #[arg(long)]
    pub camera: String,
    /// Inlier threshold in pixels.
    #[arg(long, default_value_t = 12.0)]
    pub threshold: f64,
    /// Seed of the RANSAC sampler.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
}

/// Parses "f,cx,cy" into a pinhole camera (image size from the principal point, only validated).
pub fn parse_camera(s: &str) -> anyhow::Result<Camera> {
    let v: Vec<f64> = s
        .split(',')
        .map(|x| x.trim().parse::<f64>())
        .collect::<Result<_, _>>()
        .with_context(|| format!("--camera '{s}': expected three numbers f,cx,cy"))?;
    if v.len() != 3 {
        bail!(
            "--camera '{s}': expected three numbers f,cx,cy, got {}",
            v.len()
        );
    }
    let size = |c: f64| {
        if c.is_finite() {
            (2.0 * c + 1.0).max(1.0) as usize
        } else {
            1
        }
    };
    Camera::pinhole(size(v[1]), size(v[2]), v[0], v[0], v[1], v[2])
        .with_context(|| format!("--camera '{s}'"))
}

/// Runs `descsynth oracle pnp`.
pub fn run(args: Args) -> anyhow::Result<()> {
    let camera = parse_camera(&args.camera)?;
    let npz =
        Npz::read(&args.input).with_context(|| format!("reading {}", args.input.display()))?;
    let options = RansacOptions {
        max_reproj_error: args.threshold,
        seed: args.seed,
        ..RansacOptions::default()
    };
    let mut out = Vec::new();
    let mut arrays = Npz::new();
    let mut i = 0usize;
    while npz.get(&format!("p{i}_points2D")).is_ok() {
        let (p2, s2) = npz.get_f64(&format!("p{i}_points2D"), &[None, Some(2)])?;
        let (p3, s3) = npz.get_f64(&format!("p{i}_points3D"), &[None, Some(3)])?;
        if s2[0] != s3[0] {
            bail!("problem {i}: {} 2D points but {} 3D points", s2[0], s3[0]);
        }
        let p2: Vec<_> = p2.chunks(2).map(|c| Vector2::new(c[0], c[1])).collect();
        let p3: Vec<_> = p3
            .chunks(3)
            .map(|c| Vector3::new(c[0], c[1], c[2]))
            .collect();
        let start = std::time::Instant::now();
        let result = estimate_absolute_pose(&p2, &p3, &camera, &options);
        let (rot, tr, ni, it, inl) = match &result {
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
                vec![false; s2[0]],
            ),
        };
        arrays.insert(&format!("p{i}_R"), NdArray::f64(&[3, 3], rot));
        arrays.insert(&format!("p{i}_t"), NdArray::f64(&[3], tr));
        arrays.insert(&format!("p{i}_num_inliers"), NdArray::i64(&[], vec![ni]));
        arrays.insert(&format!("p{i}_iterations"), NdArray::i64(&[], vec![it]));
        arrays.insert(&format!("p{i}_inliers"), NdArray::bool(&[inl.len()], inl));
        let entry = match result {
            Ok(r) => {
                let rm = r.pose.rotation;
                json!({
                    "problem": i,
                    "R": (0..3).map(|a| (0..3).map(|b| rm[(a, b)]).collect::<Vec<_>>()).collect::<Vec<_>>(),
                    "t": [r.pose.translation.x, r.pose.translation.y, r.pose.translation.z],
                    "num_inliers": r.num_inliers,
                    "iterations": r.iterations,
                    "ms": r.time_ms,
                })
            }
            Err(e) => json!({
                "problem": i,
                "R": null,
                "t": null,
                "num_inliers": 0,
                "iterations": 0,
                "ms": start.elapsed().as_secs_f64() * 1e3,
                "error": e.to_string(),
            }),
        };
        out.push(entry);
        i += 1;
    }
    if i == 0 {
        bail!("{}: no problem p0_points2D found", args.input.display());
    }
    if args.output.extension().is_some_and(|e| e == "npz") {
        arrays.write(&args.output)?;
    } else {
        let text = serde_json::to_string_pretty(&out)?;
        descsynth::util::atomic::write_atomic(&args.output, text.as_bytes())
            .with_context(|| format!("writing {}", args.output.display()))?;
    }
    descsynth::util::progress::status(&format!(
        "oracle pnp: {i} problems -> {}",
        args.output.display()
    ));
    Ok(())
}
