//! The contract of `descsynth oracle camera-opt`: nerfacto's camera optimizer (`SO3xR3`) applied
//! to rays, with its backward pass and regulariser (nerfstudio `cameras/camera_optimizers.py`
//! `CameraOptimizer.apply_to_raybundle`, `cameras/lie_groups.py::exp_map_SO3xR3`; equations in
//! [`crate::nerf::camera_opt`]).
//!
//! Input arrays (float64): `pose_adjustment` (C x 6: t, then w), `camera_indices` (R, whole
//! numbers below C), `origins`, `directions`, `upstream_grad_origins`, `upstream_grad_directions`
//! (R x 3). Output arrays: `correction_matrices` (C x 3 x 4), `origins`, `directions` (R x 3),
//! `grad_pose_adjustment` (C x 6), `regularizer` (1, float64), `grad_regularizer` (C x 6).

use super::{check_finite, real_array, to_real, OracleError, Precision};
use crate::io::npz::{NdArray, Npz};
use crate::nerf::camera_opt::{apply_to_rays, CameraOptConfig};
use crate::Real;

/// Moves ray `r` of camera `c = camera_indices[r]` as `o' = o + t_c`, `d' = R(w_c) d` with
/// `R(w) = I + (sin theta / theta) [w]_x + ((1 - cos theta) / theta^2) [w]_x^2`,
/// `theta = sqrt(max(|w|^2, 1e-4))`, back-propagates the upstream gradients of `o'` and `d'` to
/// `pose_adjustment`, and evaluates `camera_opt_regularizer` (`lambda_t mean |t_c| + lambda_w
/// mean |w_c|`) and its gradient ([`apply_to_rays`] with [`CameraOptConfig::so3xr3`]).
///
/// Errors: a missing or mis-shaped array, a non-finite value, a camera index that is not a whole
/// number in `0..C`.
pub fn run_oracle(input: &Npz, precision: Precision) -> Result<Npz, OracleError> {
    let (adj, sh) = input.get_f64("pose_adjustment", &[None, Some(6)])?;
    let c = sh[0];
    let (idx, ish) = input.get_f64("camera_indices", &[None])?;
    let r = ish[0];
    let (o, _) = input.get_f64("origins", &[Some(r), Some(3)])?;
    let (d, _) = input.get_f64("directions", &[Some(r), Some(3)])?;
    let (go, _) = input.get_f64("upstream_grad_origins", &[Some(r), Some(3)])?;
    let (gd, _) = input.get_f64("upstream_grad_directions", &[Some(r), Some(3)])?;
    check_finite(&[
        ("pose_adjustment", &adj),
        ("origins", &o),
        ("directions", &d),
        ("upstream_grad_origins", &go),
        ("upstream_grad_directions", &gd),
    ])?;
    let mut indices = Vec::with_capacity(r);
    for (i, v) in idx.iter().enumerate() {
        if !(v.is_finite() && *v >= 0.0 && v.fract() == 0.0) {
            return Err(OracleError::Invalid(format!(
                "camera_indices[{i}] = {v} is not a camera index"
            )));
        }
        indices.push(*v as usize);
    }
    let rays = Rays {
        c,
        r,
        adjustment: &adj,
        indices: &indices,
        origins: &o,
        directions: &d,
        grad_origins: &go,
        grad_directions: &gd,
    };
    super::by_precision!(precision, correct(&rays))
}

/// The checked float64 inputs.
struct Rays<'a> {
    c: usize,
    r: usize,
    adjustment: &'a [f64],
    indices: &'a [usize],
    origins: &'a [f64],
    directions: &'a [f64],
    grad_origins: &'a [f64],
    grad_directions: &'a [f64],
}

fn correct<T: Real>(a: &Rays) -> Result<Npz, OracleError> {
    let (c, r) = (a.c, a.r);
    let res = apply_to_rays::<T>(
        &to_real(a.adjustment),
        &CameraOptConfig::so3xr3(),
        a.indices,
        &to_real(a.origins),
        &to_real(a.directions),
        &to_real(a.grad_origins),
        &to_real(a.grad_directions),
    )?;
    let mut out = Npz::new();
    out.insert(
        "correction_matrices",
        real_array(&[c, 3, 4], &res.correction_matrices),
    );
    out.insert("origins", real_array(&[r, 3], &res.origins));
    out.insert("directions", real_array(&[r, 3], &res.directions));
    out.insert(
        "grad_pose_adjustment",
        real_array(&[c, 6], &res.grad_pose_adjustment),
    );
    out.insert(
        "grad_regularizer",
        real_array(&[c, 6], &res.grad_regularizer),
    );
    out.insert("regularizer", NdArray::f64(&[1], vec![res.regularizer]));
    Ok(out)
}
