//! `descsynth oracle pnp`: PnP-RANSAC on the problems of an npz file (contract, array names and
//! the JSON form in `descsynth::oracle::pnp`).
//!
//! Reads `p{i}_points2D` (Nx2, pixels) and `p{i}_points3D` (Nx3) for i = 0, 1, ... until the first
//! missing index, runs PnP-RANSAC with a SIMPLE_PINHOLE camera `f,cx,cy` and writes a JSON list
//! with one object per problem:
//! `{"problem": i, "R": [[..],[..],[..]], "t": [..], "num_inliers": n, "iterations": k, "ms": t}`
//! with `x_cam = R X_world + t`. A problem without a pose has `"R": null, "t": null`,
//! `"num_inliers": 0` and an `"error"` string saying why.
//!
//! With an `--output` ending in `.npz` it writes arrays instead (no timing, so the file is
//! reproducible): `p{i}_R` (3x3), `p{i}_t` (3), `p{i}_num_inliers`, `p{i}_iterations` (0-d int64)
//! and `p{i}_inliers` (N bool); a problem without a pose has NaN `R` and `t`, zero counts and no
//! inliers.

use anyhow::Context;

use descsynth::io::npz::Npz;
use descsynth::oracle::pnp::{parse_camera, solve_problems, to_json, to_npz};
use descsynth::pnp::RansacOptions;

/// Arguments of `descsynth oracle pnp`.
#[derive(clap::Args, Debug)]
#[command(mut_arg("input", |a| a.help("npz with p{i}_points2D (Nx2) and p{i}_points3D (Nx3), i = 0, 1, ...")))]
#[command(mut_arg("output", |a| a.help("Output JSON list (or npz arrays when the name ends in `.npz`)")))]
pub struct Args {
    #[command(flatten)]
    pub files: super::Files,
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

/// Runs `descsynth oracle pnp`.
pub fn run(args: Args) -> anyhow::Result<()> {
    let camera = parse_camera(&args.camera)?;
    let npz = Npz::read(&args.files.input)
        .with_context(|| format!("reading {}", args.files.input.display()))?;
    let options = RansacOptions {
        max_reproj_error: args.threshold,
        seed: args.seed,
        ..RansacOptions::default()
    };
    let problems = solve_problems(&npz, &camera, &options)?;
    if args.files.output.extension().is_some_and(|e| e == "npz") {
        to_npz(&problems).write(&args.files.output)?;
    } else {
        let text = serde_json::to_string_pretty(&to_json(&problems))?;
        descsynth::util::atomic::write_atomic(&args.files.output, text.as_bytes())
            .with_context(|| format!("writing {}", args.files.output.display()))?;
    }
    descsynth::util::progress::status(&format!(
        "oracle pnp: {} problems -> {}",
        problems.len(),
        args.files.output.display()
    ));
    Ok(())
}
