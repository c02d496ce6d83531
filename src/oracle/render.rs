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

use super::{check_finite, real_array, to_real, OracleError, Precision};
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
    let (starts, sh) = input.get_f64("starts", &[None, None, Some(1)])?;
    let (r, s) = (sh[0], sh[1]);
    if r == 0 || s == 0 {
        return Err(OracleError::Invalid(format!(
            "starts has an empty shape {sh:?}: need at least one ray and one sample"
        )));
    }
    let (ends, _) = input.get_f64("ends", &[Some(r), Some(s), Some(1)])?;
    let (den, _) = input.get_f64("densities", &[Some(r), Some(s), Some(1)])?;
    let (rgb, _) = input.get_f64("rgb", &[Some(r), Some(s), Some(3)])?;
    let (bg, _) = input.get_f64("background", &[Some(3)])?;
    let (uc, _) = input.get_f64("upstream_grad_color", &[Some(r), Some(3)])?;
    let (ud, _) = input.get_f64("upstream_grad_depth", &[Some(r), Some(1)])?;
    let (ua, _) = input.get_f64("upstream_grad_accumulation", &[Some(r), Some(1)])?;
    check_finite(&[
        ("starts", &starts),
        ("ends", &ends),
        ("densities", &den),
        ("rgb", &rgb),
        ("background", &bg),
        ("upstream_grad_color", &uc),
        ("upstream_grad_depth", &ud),
        ("upstream_grad_accumulation", &ua),
    ])?;
    if let Some(i) = starts.iter().zip(&ends).position(|(a, b)| b < a) {
        return Err(OracleError::Invalid(format!("sample {i} has end < start")));
    }
    if let Some(i) = den.iter().position(|d| *d < 0.0) {
        return Err(OracleError::Invalid(format!(
            "densities must be non-negative (index {i})"
        )));
    }
    let arrays = Arrays {
        r,
        s,
        starts: &starts,
        ends: &ends,
        densities: &den,
        rgb: &rgb,
        background: &bg,
        grad_color: &uc,
        grad_depth: &ud,
        grad_accumulation: &ua,
    };
    Ok(super::by_precision!(precision, render(&arrays)))
}

/// The checked float64 inputs.
struct Arrays<'a> {
    r: usize,
    s: usize,
    starts: &'a [f64],
    ends: &'a [f64],
    densities: &'a [f64],
    rgb: &'a [f64],
    background: &'a [f64],
    grad_color: &'a [f64],
    grad_depth: &'a [f64],
    grad_accumulation: &'a [f64],
}

fn render<T: Real>(a: &Arrays) -> Npz {
    let (r, s) = (a.r, a.s);
    let bg = [
        T::of(a.background[0]),
        T::of(a.background[1]),
        T::of(a.background[2]),
    ];
    let (w, col, dep, med, acc, gd, gr) = render_batch::<T>(
        r,
        s,
        &to_real(a.starts),
        &to_real(a.ends),
        &to_real(a.densities),
        &to_real(a.rgb),
        &bg,
        &to_real(a.grad_color),
        &to_real(a.grad_depth),
        &to_real(a.grad_accumulation),
    );
    let mut out = Npz::new();
    out.insert("weights", real_array(&[r, s, 1], &w));
    out.insert("color", real_array(&[r, 3], &col));
    out.insert("depth_expected", real_array(&[r, 1], &dep));
    out.insert("depth_median", real_array(&[r, 1], &med));
    out.insert("accumulation", real_array(&[r, 1], &acc));
    out.insert("grad_densities", real_array(&[r, s, 1], &gd));
    out.insert("grad_rgb", real_array(&[r, s, 3], &gr));
    out
}
