//! Pose synthesis between neighbouring training poses (the paper's section III-B).
//!
//! Each training extrinsic T_i = [R_i | t_i] (camera-from-world) is decomposed into t_i and the unit
//! quaternion q_i of R_i. For every i, its k nearest other training poses j by ||t_i - t_j|| (ties by
//! index) give pairs (i, j); each pair gives N poses
//!
//! t = t_i + n/(N+1) (t_j - t_i),  q = slerp(q_i, q_j, n/(N+1)),  n = 1..N,
//!
//! each recorded with its two reference frames and delta = n/(N+1). With
//! [`InterpolationSpace::Center`] the camera centres C = -R^T t are measured and interpolated
//! instead (a straight path in the world; t = -R C). The paper's equations and the upstream script
//! use the camera-from-world translation ([`InterpolationSpace::Extrinsic`], the default). The
//! upstream script's own interpolation (a per-axis `arange` and a slerp without the division by
//! sin w) differs from the equations; this follows the equations, and
//! [`super::upstream::synthesize_poses_upstream`] reproduces the script.
//!
//! Count (P training poses, k' = min(k, P - 1)): without dedup P k' N poses. With `dedup` the pair
//! (i, j) is emitted once when j is also among i's neighbours and i among j's (from the smaller
//! index), giving N (P k' - M) poses with M the number of mutual-neighbour pairs. The paper's
//! Table I (Chess: 40 training frames -> 1600 synthesised) corresponds to 40 poses per training frame,
//! i.e. k N = 40, not the defaults k = 3, N = 40 (4800).

use super::pose::CamFromWorld;
use super::slerp::slerp;
use super::GeometryError;
use nalgebra::{RealField, Vector3};

/// Where translations are measured and interpolated.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Default, clap::ValueEnum)]
pub enum InterpolationSpace {
    /// The camera-from-world translation t (the paper's equations).
    #[default]
    Extrinsic,
    /// The camera centre C = -R^T t.
    Center,
}

/// Parameters of [`synthesize_poses`].
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct SynthesisOptions {
    /// Neighbours per training pose (default 3).
    pub k: usize,
    /// Poses per pair (default 40).
    pub n: usize,
    pub space: InterpolationSpace,
    /// Emit mutual pairs once.
    pub dedup: bool,
}

impl Default for SynthesisOptions {
    fn default() -> Self {
        SynthesisOptions {
            k: 3,
            n: 40,
            space: InterpolationSpace::Extrinsic,
            dedup: false,
        }
    }
}

/// A synthesised pose and where it came from.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct SynthPose<T: RealField + Copy> {
    pub pose: CamFromWorld<T>,
    /// Index of the first reference (delta = 0 end) in the training list.
    pub ref_i: usize,
    /// Index of the second reference (delta = 1 end).
    pub ref_j: usize,
    /// Interpolation parameter n / (N + 1) in (0, 1).
    pub delta: T,
}

fn position<T: RealField + Copy>(p: &CamFromWorld<T>, space: InterpolationSpace) -> Vector3<T> {
    match space {
        InterpolationSpace::Extrinsic => p.translation,
        InterpolationSpace::Center => p.center(),
    }
}

/// The pose a fraction `delta` of the way from `a` to `b` (the module doc's equations):
/// `t = t_a + delta (t_b - t_a)` (or the same on the camera centres with
/// [`InterpolationSpace::Center`], then `t = -R C`) and `q = slerp(q_a, q_b, delta)`.
pub fn interpolate_pose<T: RealField + Copy>(
    a: &CamFromWorld<T>,
    b: &CamFromWorld<T>,
    delta: T,
    space: InterpolationSpace,
) -> CamFromWorld<T> {
    let q = slerp(&a.quat(), &b.quat(), delta);
    let r = q.to_rotation_matrix();
    let (pa, pb) = (position(a, space), position(b, space));
    let p = pa + (pb - pa) * delta;
    let t = match space {
        InterpolationSpace::Extrinsic => p,
        InterpolationSpace::Center => -(r * p),
    };
    CamFromWorld::new(r, t)
}

/// The k nearest other poses of each pose by distance of positions (ascending; ties by index).
pub fn nearest_neighbours<T: RealField + Copy>(
    poses: &[CamFromWorld<T>],
    k: usize,
    space: InterpolationSpace,
) -> Vec<Vec<usize>> {
    let pos: Vec<Vector3<T>> = poses.iter().map(|p| position(p, space)).collect();
    (0..poses.len())
        .map(|i| {
            let mut others: Vec<(T, usize)> = (0..poses.len())
                .filter(|&j| j != i)
                .map(|j| ((pos[i] - pos[j]).norm_squared(), j))
                .collect();
            others.sort_by(|a, b| {
                a.0.partial_cmp(&b.0)
                    .unwrap_or(std::cmp::Ordering::Equal)
                    .then(a.1.cmp(&b.1))
            });
            others.into_iter().take(k).map(|(_, j)| j).collect()
        })
        .collect()
}

/// The number of poses [`synthesize_poses`] returns (the count formula of the module doc).
pub fn synthesis_count(neighbours: &[Vec<usize>], n: usize, dedup: bool) -> usize {
    let pairs: usize = neighbours.iter().map(Vec::len).sum();
    if !dedup {
        return pairs * n;
    }
    let mutual = neighbours
        .iter()
        .enumerate()
        .flat_map(|(i, js)| js.iter().map(move |&j| (i, j)))
        .filter(|&(i, j)| i < j && neighbours[j].contains(&i))
        .count();
    (pairs - mutual) * n
}

/// Synthesises poses between each training pose and its k nearest neighbours (module doc). Errors on
/// fewer than two poses, k = 0, N = 0, or non-finite input.
pub fn synthesize_poses<T: RealField + Copy>(
    poses: &[CamFromWorld<T>],
    opts: &SynthesisOptions,
) -> Result<Vec<SynthPose<T>>, GeometryError> {
    if poses.len() < 2 {
        return Err(GeometryError::Invalid(format!(
            "pose synthesis needs at least 2 training poses, got {}",
            poses.len()
        )));
    }
    if opts.k == 0 || opts.n == 0 {
        return Err(GeometryError::Invalid(format!(
            "k and N must be positive (k = {}, N = {})",
            opts.k, opts.n
        )));
    }
    for (i, p) in poses.iter().enumerate() {
        if !(p.rotation.iter().all(|v| v.is_finite())
            && p.translation.iter().all(|v| v.is_finite()))
        {
            return Err(GeometryError::Invalid(format!(
                "training pose {i} is not finite"
            )));
        }
    }
    let nn = nearest_neighbours(poses, opts.k, opts.space);
    let denom = T::from_subset(&((opts.n + 1) as f64));
    let mut out = Vec::with_capacity(synthesis_count(&nn, opts.n, opts.dedup));
    for (i, js) in nn.iter().enumerate() {
        for &j in js {
            if opts.dedup && j < i && nn[j].contains(&i) {
                continue;
            }
            for n in 1..=opts.n {
                let delta = T::from_subset(&(n as f64)) / denom;
                out.push(SynthPose {
                    pose: interpolate_pose(&poses[i], &poses[j], delta, opts.space),
                    ref_i: i,
                    ref_j: j,
                    delta,
                });
            }
        }
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::geometry::quaternion::Quat;

    fn line_poses(p: usize) -> Vec<CamFromWorld<f64>> {
        (0..p)
            .map(|i| {
                let a = 0.1 * i as f64;
                let q = Quat::new((a / 2.0).cos(), 0.0, (a / 2.0).sin(), 0.0);
                CamFromWorld::from_quat(&q, Vector3::new(i as f64 * i as f64 * 0.1, 0.0, 1.0))
            })
            .collect()
    }

    #[test]
    fn counts_and_interpolation() {
        let poses = line_poses(6);
        let opts = SynthesisOptions {
            k: 2,
            n: 3,
            ..Default::default()
        };
        let s = synthesize_poses(&poses, &opts).unwrap();
        assert_eq!(s.len(), 6 * 2 * 3);
        let nn = nearest_neighbours(&poses, 2, InterpolationSpace::Extrinsic);
        assert_eq!(nn[0], vec![1, 2]);
        assert_eq!(nn[5], vec![4, 3]);
        // the first pose of pair (0, 1): delta 1/4 of the way, rotation a quarter of 0.1 rad
        let first = &s[0];
        assert_eq!((first.ref_i, first.ref_j, first.delta), (0, 1, 0.25));
        assert!((first.pose.translation.x - 0.025).abs() < 1e-15);
        let ang = crate::geometry::pose::rotation_error(&first.pose, &poses[0]);
        assert!((ang - 0.025).abs() < 1e-14, "{ang}");
        let d = SynthesisOptions {
            dedup: true,
            ..opts
        };
        let sd = synthesize_poses(&poses, &d).unwrap();
        assert_eq!(sd.len(), synthesis_count(&nn, 3, true));
        assert!(sd.len() < s.len());
        assert!(synthesize_poses(&poses[..1], &opts).is_err());
        assert!(synthesize_poses(&poses, &SynthesisOptions { k: 0, ..opts }).is_err());
    }
}
