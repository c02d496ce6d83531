//! The contract of `descsynth oracle camera-opt`: nerfacto's camera optimizer (`SO3xR3`) applied
//! to rays, with its backward pass and regulariser (nerfstudio `cameras/camera_optimizers.py`
//! `CameraOptimizer.apply_to_raybundle`, `cameras/lie_groups.py::exp_map_SO3xR3`; equations in
//! [`crate::nerf::camera_opt`]).
//!
//! Input arrays (float64): `pose_adjustment` (C x 6: t, then w), `camera_indices` (R, whole
//! numbers below C), `origins`, `directions`, `upstream_grad_origins`, `upstream_grad_directions`
//! (R x 3). Output arrays: `correction_matrices` (C x 3 x 4), `origins`, `directions` (R x 3),
//! `grad_pose_adjustment` (C x 6), `regularizer` (1, float64), `grad_regularizer` (C x 6).

use super::{get_finite, real_array, to_real, OracleError, Precision};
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
    super::by_precision!(precision, correct(input))
}

/// The contract in `T`: the float64 inputs are read and checked, then rounded once to `T`.
fn correct<T: Real>(input: &Npz) -> Result<Npz, OracleError> {
    let (adj, sh) = get_finite(input, "pose_adjustment", &[None, Some(6)])?;
    let c = sh[0];
    let (idx, ish) = input.get_f64("camera_indices", &[None])?;
    let r = ish[0];
    let (o, _) = get_finite(input, "origins", &[Some(r), Some(3)])?;
    let (d, _) = get_finite(input, "directions", &[Some(r), Some(3)])?;
    let (go, _) = get_finite(input, "upstream_grad_origins", &[Some(r), Some(3)])?;
    let (gd, _) = get_finite(input, "upstream_grad_directions", &[Some(r), Some(3)])?;
    let mut indices = Vec::with_capacity(r);
    for (i, v) in idx.iter().enumerate() {
        if !(v.is_finite() && *v >= 0.0 && v.fract() == 0.0) {
            return Err(OracleError::Invalid(format!(
                "camera_indices[{i}] = {v} is not a camera index"
            )));
        }
        indices.push(*v as usize);
    }
    let res = apply_to_rays::<T>(
        &to_real(&adj),
        &CameraOptConfig::so3xr3(),
        &indices,
        &to_real(&o),
        &to_real(&d),
        &to_real(&go),
        &to_real(&gd),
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
