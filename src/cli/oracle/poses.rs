//! `descsynth oracle poses`: pose synthesis between neighbouring training poses (paper III-B,
//! [`descsynth::geometry::synthesis::synthesize_poses`]) on arrays of an npz.
//!
//! IN: `quaternions` (P x 4, w x y z, camera-from-world rotations; normalised on reading) and
//! `translations` (P x 3, camera-from-world). OUT: `neighbours` (P x k', int64, the k' = min(k, P-1)
//! nearest other poses), `ref_i`, `ref_j` (M, int64), `delta` (M, n / (N + 1)), `quaternions`
//! (M x 4, w >= 0), `rotations` (M x 3 x 3) and `translations` (M x 3) of the M synthesised poses,
//! in the order of [`synthesize_poses`]: for each training pose i, for each neighbour j, n = 1..N.
//! Float outputs are written in the precision computed.

use anyhow::{bail, Context};
use descsynth::geometry::pose::CamFromWorld;
use descsynth::geometry::quaternion::Quat;
use descsynth::geometry::synthesis::{
    nearest_neighbours, synthesize_poses, InterpolationSpace, SynthesisOptions,
};
use descsynth::io::npz::{NdArray, Npz};
use descsynth::Real;
use nalgebra::{RealField, Vector3};
use std::path::PathBuf;

/// Where translations are measured and interpolated (see [`InterpolationSpace`]).
#[derive(clap::ValueEnum, Clone, Copy, Debug, PartialEq, Eq)]
pub enum Space {
    /// The camera-from-world translation t (the paper's equations).
    Extrinsic,
    /// The camera centre C = -R^T t.
    Center,
}

/// Arguments of `descsynth oracle poses`.
#[derive(clap::Args, Debug, Clone)]
pub struct Args {
    /// Input npz: quaternions (P x 4, w x y z), translations (P x 3), camera-from-world.
    #[arg(long)]
    pub input: PathBuf,
    /// Output npz: neighbours, ref_i, ref_j, delta, quaternions, rotations, translations.
    #[arg(long)]
    pub output: PathBuf,
    /// Neighbours per training pose.
    #[arg(long, default_value_t = 3)]
    pub k: usize,
    /// Poses per pair.
    #[arg(long, default_value_t = 40)]
    pub n: usize,
    /// Emit mutual-neighbour pairs once.
    #[arg(long)]
    pub dedup: bool,
    /// Where translations are measured and interpolated.
    #[arg(long, value_enum, default_value = "extrinsic")]
    pub space: Space,
    /// f64 (ground truth) or f32.
    #[arg(long, default_value = "f64", value_parser = ["f64", "f32"])]
    pub precision: String,
}

/// Runs `descsynth oracle poses`.
pub fn run(args: Args) -> anyhow::Result<()> {
    let z = Npz::read(&args.input).with_context(|| "reading the input npz")?;
    let out = if args.precision == "f32" {
        run_t::<f32>(&args, &z)?
    } else {
        run_t::<f64>(&args, &z)?
    };
    out.write(&args.output)?;
    Ok(())
}

fn run_t<T: Real + RealField + Copy>(args: &Args, z: &Npz) -> anyhow::Result<Npz> {
    let (q, qs) = z.get_f64("quaternions", &[None, Some(4)])?;
    let p = qs[0];
    let (t, _) = z.get_f64("translations", &[Some(p), Some(3)])?;
    if let Some(i) = q.iter().chain(&t).position(|v| !v.is_finite()) {
        bail!("quaternions / translations hold a non-finite value (flat index {i})");
    }
    let mut poses = Vec::with_capacity(p);
    for i in 0..p {
        let c = &q[4 * i..4 * i + 4];
        let quat = Quat::new(T::of(c[0]), T::of(c[1]), T::of(c[2]), T::of(c[3]))
            .normalized()
            .with_context(|| format!("quaternion {i}"))?;
        let tr = Vector3::new(T::of(t[3 * i]), T::of(t[3 * i + 1]), T::of(t[3 * i + 2]));
        poses.push(CamFromWorld::from_quat(&quat, tr));
    }
    let opts = SynthesisOptions {
        k: args.k,
        n: args.n,
        space: match args.space {
            Space::Extrinsic => InterpolationSpace::Extrinsic,
            Space::Center => InterpolationSpace::Center,
        },
        dedup: args.dedup,
    };
    let synth = synthesize_poses(&poses, &opts)?;
    let nn = nearest_neighbours(&poses, opts.k, opts.space);
    let kk = nn.first().map_or(0, Vec::len);
    let m = synth.len();
    let f = |v: T| v.to_f64_lossless();
    let (mut quats, mut rots, mut trs, mut delta) = (
        Vec::with_capacity(4 * m),
        Vec::with_capacity(9 * m),
        Vec::with_capacity(3 * m),
        Vec::with_capacity(m),
    );
    for s in &synth {
        quats.extend(s.pose.quat().to_array().map(f));
        for a in 0..3 {
            for b in 0..3 {
                rots.push(f(s.pose.rotation[(a, b)]));
            }
        }
        trs.extend(
            [
                s.pose.translation.x,
                s.pose.translation.y,
                s.pose.translation.z,
            ]
            .map(f),
        );
        delta.push(f(s.delta));
    }
    let arr = |shape: &[usize], v: Vec<f64>| {
        if T::NAME == "f32" {
            NdArray::f32(shape, v.iter().map(|x| *x as f32).collect())
        } else {
            NdArray::f64(shape, v)
        }
    };
    let mut out = Npz::new();
    out.insert(
        "neighbours",
        NdArray::i64(&[p, kk], nn.iter().flatten().map(|&j| j as i64).collect()),
    );
    out.insert(
        "ref_i",
        NdArray::i64(&[m], synth.iter().map(|s| s.ref_i as i64).collect()),
    );
    out.insert(
        "ref_j",
        NdArray::i64(&[m], synth.iter().map(|s| s.ref_j as i64).collect()),
    );
    out.insert("delta", arr(&[m], delta));
    out.insert("quaternions", arr(&[m, 4], quats));
    out.insert("rotations", arr(&[m, 3, 3], rots));
    out.insert("translations", arr(&[m, 3], trs));
    Ok(out)
}
