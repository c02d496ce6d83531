//! The contract of `descsynth oracle render`: nerfstudio's volume rendering and its backward pass
//! on given samples (nerfstudio `cameras/rays.py::RaySamples.get_weights`, `model_components/
//! renderers.py` RGB / depth / accumulation renderers; equations in [`crate::nerf::render`]).
//!
//! Input arrays (float64): `starts`, `ends`, `densities` (R x S x 1), `rgb` (R x S x 3),
//! `background` (3), `upstream_grad_color` (R x 3), `upstream_grad_depth` (R x 1),
//! `upstream_grad_accumulation` (R x 1). Output arrays: `weights` (R x S x 1), `color` (R x 3),
//! `depth_expected`, `depth_median`, `accumulation` (R x 1), `grad_densities` (R x S x 1) and
//! `grad_rgb` (R x S x 3), the gradients of `<grad_color, color> + <grad_depth, depth_expected> +
//! <grad_accumulation, accumulation>`.

use super::{get_finite, real_array, to_real, OracleError, Precision};
use crate::io::npz::Npz;
use crate::nerf::render::render_batch;
use crate::Real;

/// Runs the renderer on `input` in `precision`: `w_i = T_i (1 - exp(-sigma_i delta_i))`,
/// `T_i = exp(-sum_{j<i} sigma_j delta_j)`, colour `sum_i w_i c_i + (1 - sum_i w_i) background`,
/// expected depth `sum_i w_i m_i / (sum_i w_i + 1e-10)` clipped to the batch's sample range,
/// median depth, accumulation `sum_i w_i`, and their backward pass ([`render_batch`]).
///
/// Errors: a missing or mis-shaped array, an empty batch, a non-finite value, a sample with
/// `end < start`, a negative density.
pub fn run_oracle(input: &Npz, precision: Precision) -> Result<Npz, OracleError> {
    super::by_precision!(precision, render(input))
}

/// The contract in `T`: the float64 inputs are read and checked, then rounded once to `T`.
fn render<T: Real>(input: &Npz) -> Result<Npz, OracleError> {
    let (starts, sh) = get_finite(input, "starts", &[None, None, Some(1)])?;
    let (r, s) = (sh[0], sh[1]);
    if r == 0 || s == 0 {
        return Err(OracleError::Invalid(format!(
            "starts has an empty shape {sh:?}: need at least one ray and one sample"
        )));
    }
    let (ends, _) = get_finite(input, "ends", &[Some(r), Some(s), Some(1)])?;
    let (den, _) = get_finite(input, "densities", &[Some(r), Some(s), Some(1)])?;
    let (rgb, _) = get_finite(input, "rgb", &[Some(r), Some(s), Some(3)])?;
    let (bg, _) = get_finite(input, "background", &[Some(3)])?;
    let (uc, _) = get_finite(input, "upstream_grad_color", &[Some(r), Some(3)])?;
    let (ud, _) = get_finite(input, "upstream_grad_depth", &[Some(r), Some(1)])?;
    let (ua, _) = get_finite(input, "upstream_grad_accumulation", &[Some(r), Some(1)])?;
    if let Some(i) = starts.iter().zip(&ends).position(|(a, b)| b < a) {
        return Err(OracleError::Invalid(format!("sample {i} has end < start")));
    }
    if let Some(i) = den.iter().position(|d| *d < 0.0) {
        return Err(OracleError::Invalid(format!(
            "densities must be non-negative (index {i})"
        )));
    }
    let bg = [T::of(bg[0]), T::of(bg[1]), T::of(bg[2])];
    let (w, col, dep, med, acc, gd, gr) = render_batch::<T>(
        r,
        s,
        &to_real(&starts),
        &to_real(&ends),
        &to_real(&den),
        &to_real(&rgb),
        &bg,
        &to_real(&uc),
        &to_real(&ud),
        &to_real(&ua),
    );
    let mut out = Npz::new();
    out.insert("weights", real_array(&[r, s, 1], &w));
    out.insert("color", real_array(&[r, 3], &col));
    out.insert("depth_expected", real_array(&[r, 1], &dep));
    out.insert("depth_median", real_array(&[r, 1], &med));
    out.insert("accumulation", real_array(&[r, 1], &acc));
    out.insert("grad_densities", real_array(&[r, s, 1], &gd));
    out.insert("grad_rgb", real_array(&[r, s, 3], &gr));
    Ok(out)
}
