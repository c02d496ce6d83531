//! The `descsynth oracle d2s` contract (issue 6): forward outputs, the loss without the
//! reprojection term, and its gradients with respect to the descriptors and every parameter.
//!
//! IN.npz: `descriptors` 1 x D x N; optional `gt_points3D` 1 x 3 x N and `valid` 1 x N (non-zero =
//! labelled; without `valid`, a keypoint is labelled when its ground-truth point is finite).
//! OUT.npz: `points3D` 1 x 4 x N, `reliability` 1 x N, and with labels `loss_coord`,
//! `loss_reliability`, `loss_total` (0-d), `grad_descriptors` 1 x D x N and `grad.<name>` for every
//! parameter (state-dict shapes). Values are written in the precision computed (f64 or f32).

use super::loss::{d2s_loss, Labels};
use super::model::{check_descriptors, to_ndarray, D2s};
use super::D2sError;
use crate::io::npz::{NdArray, Npz};
use crate::nn::autograd::Tape;
use crate::Real;
use ndarray::{Array2, ArrayD, IxDyn};

/// Runs the oracle computation on an input archive.
pub fn run_oracle<T: Real>(model: &D2s<T>, input: &Npz) -> Result<Npz, D2sError> {
    let d = model.config().descriptor_dim;
    let (desc, shape) = input.get_f64("descriptors", &[Some(1), Some(d), None])?;
    let n = shape[2];
    let desc = Array2::from_shape_vec((d, n), desc.into_iter().map(T::of).collect())
        .map_err(|e| D2sError::Invalid(e.to_string()))?;
    check_descriptors(&desc, d)?;
    let labels = if input.arrays.contains_key("gt_points3D") {
        let (gt, _) = input.get_f64("gt_points3D", &[Some(1), Some(3), Some(n)])?;
        let valid: Vec<bool> = if input.arrays.contains_key("valid") {
            let (v, _) = input.get_f64("valid", &[Some(1), Some(n)])?;
            v.iter().map(|&x| x != 0.0).collect()
        } else {
            (0..n)
                .map(|i| (0..3).all(|k| gt[k * n + i].is_finite()))
                .collect()
        };
        Some(Labels {
            points3d: Array2::from_shape_vec((3, n), gt.into_iter().map(T::of).collect())
                .map_err(|e| D2sError::Invalid(e.to_string()))?,
            valid,
        })
    } else {
        None
    };
    let mut tape = if labels.is_some() {
        Tape::new()
    } else {
        Tape::inference()
    };
    let dv = tape.input(desc.into_dyn());
    let fwd = model.forward(&mut tape, dv)?;
    let out = tape.value(fwd.points).clone();
    let pred = super::model::prediction_from_output(&out);
    let mut z = Npz::new();
    z.insert(
        "points3D",
        to_ndarray(
            &out.clone()
                .into_shape_with_order(IxDyn(&[1, 4, n]))
                .map_err(|e| D2sError::Invalid(e.to_string()))?,
        ),
    );
    z.insert(
        "reliability",
        to_ndarray(
            &ArrayD::from_shape_vec(IxDyn(&[1, n]), pred.reliability)
                .map_err(|e| D2sError::Invalid(e.to_string()))?,
        ),
    );
    if let Some(labels) = labels {
        let loss = d2s_loss(&mut tape, &fwd, &labels, None)?;
        let scalar = |v: T| to_ndarray(&ArrayD::from_elem(IxDyn(&[]), v));
        z.insert("loss_coord", scalar(tape.scalar(loss.coord)?));
        z.insert("loss_reliability", scalar(tape.scalar(loss.reliability)?));
        z.insert("loss_total", scalar(tape.scalar(loss.total)?));
        let g = tape.backward(loss.total)?;
        let gd = g
            .of(dv)
            .cloned()
            .unwrap_or_else(|| ArrayD::zeros(IxDyn(&[d, n])))
            .into_shape_with_order(IxDyn(&[1, d, n]))
            .map_err(|e| D2sError::Invalid(e.to_string()))?;
        z.insert("grad_descriptors", to_ndarray(&gd));
        for (id, gp) in g.params(model.params().len()).into_iter().enumerate() {
            let gp = gp.unwrap_or_else(|| ArrayD::zeros(model.params().value(id).raw_dim()));
            z.insert(
                &format!("grad.{}", model.params().name(id)),
                to_ndarray(&gp),
            );
        }
    }
    Ok(z)
}

/// `f64` widening used by callers comparing outputs.
pub fn as_f64(a: &NdArray) -> Vec<f64> {
    a.to_f64_vec()
}
