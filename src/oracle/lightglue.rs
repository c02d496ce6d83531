//! The contract of `descsynth oracle lightglue`: the LightGlue / LighterGlue forward pass on two
//! keypoint sets ([`crate::features::lightglue`]; upstream `lightglue/lightglue.py`,
//! docs/components/features.md).
//!
//! Input arrays: `keypoints0` (1 x M x 2 or M x 2, x then y), `keypoints1` (1 x N x 2 or N x 2),
//! `descriptors0` (1 x M x D or M x D), `descriptors1` (1 x N x D or N x D), `image_size` (1 x 2 or
//! 2 x 2, width then height: one row for both images or one per image); with
//! `config.add_scale_ori` also `scales0`, `oris0` (M values) and `scales1`, `oris1` (N values).
//! Keypoints stored as float32 are normalised in float32 arithmetic, as torch does with a float32
//! keypoint tensor. Output arrays: `log_assignment` (1 x (M+1) x (N+1)), `matches0` (1 x M, int64,
//! -1 = none), `matches1` (1 x N), `matching_scores0` (1 x M), `matching_scores1` (1 x N) and
//! `stop` (1, int64, the layers run). Float outputs are float64 whatever the working precision.

use super::OracleError;
use crate::features::lightglue::{GlueInput, GlueOutput, LightGlue, LightGlueConfig};
use crate::io::npz::{NdArray, Npz};
use crate::io::weights::Weights;
use crate::Real;
use ndarray::Array2;

super::network_contract!(
    /// Runs LightGlue built from `weights` (upstream state-dict names) with `config` on the two
    /// keypoint sets of `input`, in `precision`: keypoints normalised by `max(w, h) / 2` around the
    /// image centre, rotary positional encoding, `config.n_layers` self- and cross-attention
    /// layers, the log assignment `log_softmax` rows and columns of `s_ij` plus the matchability
    /// terms `log sigma(z)`, and mutual-nearest matches above `config.filter_threshold`
    /// ([`LightGlue::forward`]).
    ///
    /// Errors: a missing or wrongly shaped weight or array (named), an `image_size` of neither
    /// shape, `scales{i}` and `oris{i}` of different lengths.
    LightGlueConfig
);

/// A `K x cols` matrix from an array of shape `1 x K x cols` or `K x cols`.
fn matrix<T: Real>(z: &Npz, name: &str, cols: usize) -> Result<Array2<T>, OracleError> {
    let a = z.get(name)?;
    let s = &a.shape;
    let ok = (s.len() == 3 && s[0] == 1 && s[2] == cols) || (s.len() == 2 && s[1] == cols);
    if !ok {
        return Err(OracleError::Invalid(format!(
            "{}: array '{name}' has shape {s:?}, expected 1xKx{cols} or Kx{cols}",
            z.path.display()
        )));
    }
    let v: Vec<T> = a.to_f64_vec().into_iter().map(T::of).collect();
    let k = v.len() / cols.max(1);
    Array2::from_shape_vec((k, cols), v).map_err(|e| OracleError::Invalid(format!("{name}: {e}")))
}

/// `scales{side}` and `oris{side}` as a `K x 2` matrix.
fn scales_oris<T: Real>(z: &Npz, side: usize) -> Result<Array2<T>, OracleError> {
    let s = z.get(&format!("scales{side}"))?.to_f64_vec();
    let o = z.get(&format!("oris{side}"))?.to_f64_vec();
    if s.len() != o.len() {
        return Err(OracleError::Invalid(format!(
            "scales{side} and oris{side} differ in length"
        )));
    }
    Ok(Array2::from_shape_fn((s.len(), 2), |(i, c)| {
        T::of(if c == 0 { s[i] } else { o[i] })
    }))
}

/// The forward pass's view of image `side`'s arrays; the dtype of `keypoints{side}` sets
/// `f32_keypoints`.
fn glue_input<'a, T: Real>(
    z: &Npz,
    side: usize,
    keypoints: &'a Array2<T>,
    descriptors: &'a Array2<T>,
    size: [f64; 2],
    scales_oris: Option<&'a Array2<T>>,
) -> Result<GlueInput<'a, T>, OracleError> {
    Ok(GlueInput {
        keypoints: keypoints.view(),
        descriptors: descriptors.view(),
        image_size: [T::of(size[0]), T::of(size[1])],
        scales_oris: scales_oris.map(|a| a.view()),
        f32_keypoints: z.get(&format!("keypoints{side}"))?.data.dtype_name() == "float32",
    })
}

fn run_t<T: Real>(weights: &Weights, config: LightGlueConfig, z: &Npz) -> Result<Npz, OracleError> {
    let net = LightGlue::<T>::new(config.clone(), weights)?;
    let k0 = matrix::<T>(z, "keypoints0", 2)?;
    let k1 = matrix::<T>(z, "keypoints1", 2)?;
    let d0 = matrix::<T>(z, "descriptors0", config.input_dim)?;
    let d1 = matrix::<T>(z, "descriptors1", config.input_dim)?;
    let size = z.get("image_size")?;
    let sv = size.to_f64_vec();
    let (s0, s1) = match sv.len() {
        2 => ([sv[0], sv[1]], [sv[0], sv[1]]),
        4 => ([sv[0], sv[1]], [sv[2], sv[3]]),
        _ => {
            return Err(OracleError::Invalid(format!(
                "{}: image_size has shape {:?}, expected 1x2 or 2x2 (width, height)",
                z.path.display(),
                size.shape
            )))
        }
    };
    let (so0, so1) = if config.add_scale_ori {
        (Some(scales_oris::<T>(z, 0)?), Some(scales_oris::<T>(z, 1)?))
    } else {
        (None, None)
    };
    let in0 = glue_input(z, 0, &k0, &d0, s0, so0.as_ref())?;
    let in1 = glue_input(z, 1, &k1, &d1, s1, so1.as_ref())?;
    let out: GlueOutput<T> = net.forward(&in0, &in1)?;
    let (m, n) = (k0.nrows(), k1.nrows());
    let (r, c) = out.log_assignment.dim();
    let f64s = |v: &mut dyn Iterator<Item = T>| v.map(|x| x.to_f64_lossless()).collect::<Vec<_>>();
    let mut w = Npz::new();
    w.insert(
        "log_assignment",
        NdArray::f64(&[1, r, c], f64s(&mut out.log_assignment.iter().copied())),
    );
    w.insert(
        "matches0",
        NdArray::i64(&[1, m], out.matches.matches0.clone()),
    );
    w.insert(
        "matches1",
        NdArray::i64(&[1, n], out.matches.matches1.clone()),
    );
    w.insert(
        "matching_scores0",
        NdArray::f64(&[1, m], f64s(&mut out.matches.scores0.iter().copied())),
    );
    w.insert(
        "matching_scores1",
        NdArray::f64(&[1, n], f64s(&mut out.matches.scores1.iter().copied())),
    );
    w.insert("stop", NdArray::i64(&[1], vec![out.stop as i64]));
    Ok(w)
}
