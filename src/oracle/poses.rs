//! The contract of `descsynth oracle poses`: pose synthesis between neighbouring training poses
//! (paper III-B, [`crate::geometry::synthesis::synthesize_poses`]; or the published script's
//! behaviour, [`crate::geometry::upstream::synthesize_poses_upstream`]; docs/components/poses.md).
//!
//! Input arrays: `quaternions` (P x 4, w x y z, camera-from-world rotations) and `translations`
//! (P x 3, camera-from-world).
//!
//! Output arrays of [`PoseConvention::Paper`] (quaternions normalised on reading): `neighbours`
//! (P x k', int64, the k' = min(k, P-1) nearest other poses), `ref_i`, `ref_j` (M, int64), `delta`
//! (M, n / (N + 1)), `quaternions` (M x 4, w >= 0), `rotations` (M x 3 x 3) and `translations`
//! (M x 3) of the M synthesised poses, in the order of `synthesize_poses`: for each training pose
//! i, for each neighbour j, n = 1..N.
//!
//! Output arrays of [`PoseConvention::Upstream`] (quaternions used as given; their norm must be
//! within 1e-4 of 1): `neighbours` (P x k: the k nearest poses *including the frame itself*,
//! ascending distance), `ref_i`, `ref_j`, `sample` (M, int64, s in 0..N), `delta` (M, s / N),
//! `quaternions` (M x 4, w x y z, as the script computes them: unnormalised, either sign),
//! `rotations` (M x 3 x 3, of the normalised quaternion), `translations` (M x 3), and the
//! neighbour pairs that give no pose: `dropped_i`, `dropped_j`, `dropped_reason` (int64; 0 = same
//! component set, 1 = `arange` failed, i.e. a shared coordinate).
//!
//! Float outputs are written in the working precision.

use super::{OracleError, Precision};
use crate::geometry::pose::CamFromWorld;
use crate::geometry::quaternion::Quat;
use crate::geometry::synthesis::{nearest_neighbours, synthesize_poses, SynthesisOptions};
use crate::geometry::upstream::{synthesize_poses_upstream, UpstreamOptions};
use crate::io::npz::{NdArray, Npz};
use crate::Real;
use nalgebra::{Matrix3, RealField, Vector3};

/// Whose equations synthesise the poses, with their settings.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum PoseConvention {
    /// The paper's equations (section III-B): slerp of the rotations and linear interpolation of
    /// the translations at `delta = n / (N + 1)`, `n = 1..N`.
    Paper(SynthesisOptions),
    /// DescriptorSynthesis4Feat2Map's `create_novel_pose.py` as published.
    Upstream(UpstreamOptions),
}

/// Synthesises the poses of `input` by `convention` in `precision` (module doc for the arrays).
///
/// Errors: a missing or mis-shaped array, a non-finite value, a quaternion that cannot be
/// normalised, settings the synthesis rejects (fewer than two poses, k or N of 0, ...).
pub fn run_oracle(
    input: &Npz,
    convention: &PoseConvention,
    precision: Precision,
) -> Result<Npz, OracleError> {
    match (convention, precision) {
        (PoseConvention::Paper(o), Precision::F64) => run_paper::<f64>(input, o),
        (PoseConvention::Paper(o), Precision::F32) => run_paper::<f32>(input, o),
        (PoseConvention::Upstream(o), Precision::F64) => run_upstream::<f64>(input, o),
        (PoseConvention::Upstream(o), Precision::F32) => run_upstream::<f32>(input, o),
    }
}

/// Training quaternions (w x y z, as given) and translations.
type PoseArrays<T> = (Vec<Quat<T>>, Vec<Vector3<T>>);

/// The input arrays (checked finite), quaternions as given.
fn read_input<T: Real + RealField + Copy>(z: &Npz) -> Result<PoseArrays<T>, OracleError> {
    let (q, qs) = z.get_f64("quaternions", &[None, Some(4)])?;
    let p = qs[0];
    let (t, _) = z.get_f64("translations", &[Some(p), Some(3)])?;
    if let Some(i) = q.iter().chain(&t).position(|v| !v.is_finite()) {
        return Err(OracleError::Invalid(format!(
            "quaternions / translations hold a non-finite value (flat index {i})"
        )));
    }
    let quats = q
        .chunks_exact(4)
        .map(|c| Quat::new(T::of(c[0]), T::of(c[1]), T::of(c[2]), T::of(c[3])))
        .collect();
    let trs = t
        .chunks_exact(3)
        .map(|c| Vector3::new(T::of(c[0]), T::of(c[1]), T::of(c[2])))
        .collect();
    Ok((quats, trs))
}

/// The float output arrays of M poses in the working precision.
struct PoseColumns {
    quaternions: Vec<f64>,
    rotations: Vec<f64>,
    translations: Vec<f64>,
    delta: Vec<f64>,
}

impl PoseColumns {
    fn with_capacity(m: usize) -> Self {
        PoseColumns {
            quaternions: Vec::with_capacity(4 * m),
            rotations: Vec::with_capacity(9 * m),
            translations: Vec::with_capacity(3 * m),
            delta: Vec::with_capacity(m),
        }
    }

    fn push<T: Real + RealField + Copy>(
        &mut self,
        q: &Quat<T>,
        r: &Matrix3<T>,
        t: &Vector3<T>,
        delta: T,
    ) {
        let f = |v: T| v.to_f64_lossless();
        self.quaternions.extend(q.to_array().map(f));
        for a in 0..3 {
            for b in 0..3 {
                self.rotations.push(f(r[(a, b)]));
            }
        }
        self.translations.extend([t.x, t.y, t.z].map(f));
        self.delta.push(f(delta));
    }

    fn insert_into<T: Real>(self, out: &mut Npz) {
        let arr = |shape: &[usize], v: Vec<f64>| {
            if T::NAME == "f32" {
                NdArray::f32(shape, v.iter().map(|x| *x as f32).collect())
            } else {
                NdArray::f64(shape, v)
            }
        };
        let m = self.delta.len();
        out.insert("delta", arr(&[m], self.delta));
        out.insert("quaternions", arr(&[m, 4], self.quaternions));
        out.insert("rotations", arr(&[m, 3, 3], self.rotations));
        out.insert("translations", arr(&[m, 3], self.translations));
    }
}

/// An int64 vector.
fn ints(v: impl Iterator<Item = usize>) -> NdArray {
    let v: Vec<i64> = v.map(|x| x as i64).collect();
    NdArray::i64(&[v.len()], v)
}

/// The int64 `neighbours` array: a row of `k` pose indices per training pose.
fn neighbours(nearest: &[Vec<usize>], k: usize) -> NdArray {
    NdArray::i64(
        &[nearest.len(), k],
        nearest.iter().flatten().map(|&j| j as i64).collect(),
    )
}

fn run_upstream<T: Real + RealField + Copy>(
    z: &Npz,
    opts: &UpstreamOptions,
) -> Result<Npz, OracleError> {
    let (qvecs, tvecs) = read_input::<T>(z)?;
    let s = synthesize_poses_upstream(&qvecs, &tvecs, opts)?;
    let mut cols = PoseColumns::with_capacity(s.poses.len());
    for (i, u) in s.poses.iter().enumerate() {
        let r = u
            .qvec
            .normalized()
            .map_err(|e| OracleError::Invalid(format!("synthesised pose {i}: {e}")))?
            .to_rotation_matrix();
        cols.push(&u.qvec, &r, &u.tvec, u.t);
    }
    let mut out = Npz::new();
    out.insert("neighbours", neighbours(&s.nearest, opts.top_k));
    out.insert("ref_i", ints(s.poses.iter().map(|u| u.ref_i)));
    out.insert("ref_j", ints(s.poses.iter().map(|u| u.ref_j)));
    out.insert("sample", ints(s.poses.iter().map(|u| u.sample)));
    cols.insert_into::<T>(&mut out);
    out.insert("dropped_i", ints(s.dropped.iter().map(|d| d.ref_i)));
    out.insert("dropped_j", ints(s.dropped.iter().map(|d| d.ref_j)));
    let nd = s.dropped.len();
    out.insert(
        "dropped_reason",
        NdArray::i64(&[nd], s.dropped.iter().map(|d| d.reason.code()).collect()),
    );
    Ok(out)
}

fn run_paper<T: Real + RealField + Copy>(
    z: &Npz,
    opts: &SynthesisOptions,
) -> Result<Npz, OracleError> {
    let (quats, trs) = read_input::<T>(z)?;
    let mut poses = Vec::with_capacity(quats.len());
    for (i, (q, t)) in quats.iter().zip(trs).enumerate() {
        let quat = q
            .normalized()
            .map_err(|e| OracleError::Invalid(format!("quaternion {i}: {e}")))?;
        poses.push(CamFromWorld::from_quat(&quat, t));
    }
    let synth = synthesize_poses(&poses, opts)?;
    let nn = nearest_neighbours(&poses, opts.k, opts.space);
    let kk = nn.first().map_or(0, Vec::len);
    let mut cols = PoseColumns::with_capacity(synth.len());
    for s in &synth {
        cols.push(
            &s.pose.quat(),
            &s.pose.rotation,
            &s.pose.translation,
            s.delta,
        );
    }
    let mut out = Npz::new();
    out.insert("neighbours", neighbours(&nn, kk));
    out.insert("ref_i", ints(synth.iter().map(|s| s.ref_i)));
    out.insert("ref_j", ints(synth.iter().map(|s| s.ref_j)));
    cols.insert_into::<T>(&mut out);
    Ok(out)
}
