//! The D2S network (ais-lab/d2s `models/d2s.py`): an attentional GNN over the keypoint descriptors
//! of one image followed by a per-keypoint MLP regressing a world coordinate and an uncertainty.
//!
//! ```text
//! GNN layer l (AttentionalPropagation, self-attention, 4 heads):
//!   q, k, v = W_{q,k,v} x + b                        (proj.0/1/2, kernel-1 conv1d)
//!   heads   : channel c belongs to head c mod H        (view(B, D/H, H, N))
//!   m       = W_merge concat_h( V_h softmax(Q_h^T K_h / sqrt(D/H))^T ) + b
//!   x      <- x + W2 relu(W1 [x; m] + b1) + b2        (mlp.0, mlp.2; no normalisation layers)
//! mapping : [D -> 512 -> 1024 -> 1024 -> 512 -> 4], ReLU between (mapping.0, .2, .4, .6, .8)
//! output  : (x, y, z, u) per keypoint; reliability r = 1 / (1 + 100 |u|)
//! ```

use crate::io::npz::{NdArray, Npz};
use crate::io::weights::{Weights, WeightsError};
use crate::nn::autograd::{ParamStore, Tape, Var};
use crate::nn::{NnError, NnResult};
use crate::util::rng::Rng;
use crate::Real;
use ndarray::{Array2, ArrayD, IxDyn};

/// Hidden widths of the regression MLP between the descriptor and the 4 outputs (upstream `mapping`).
pub const MAPPING_HIDDEN: [usize; 4] = [512, 1024, 1024, 512];

/// Shape of the network.
#[derive(Clone, Copy, Debug, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
pub struct D2sConfig {
    /// Descriptor dimension D (256 for SuperPoint, 64 for XFeat).
    pub descriptor_dim: usize,
    /// Number of GNN layers L (upstream `GNN_no_layers`, default 5).
    pub num_layers: usize,
    /// Attention heads (upstream fixes 4).
    pub num_heads: usize,
}

impl Default for D2sConfig {
    fn default() -> Self {
        D2sConfig {
            descriptor_dim: 256,
            num_layers: 5,
            num_heads: 4,
        }
    }
}

impl D2sConfig {
    fn validate(&self) -> NnResult<()> {
        if self.descriptor_dim == 0
            || self.num_heads == 0
            || self.num_layers == 0
            || !self.descriptor_dim.is_multiple_of(self.num_heads)
        {
            return Err(NnError::InvalidArgument {
                op: "D2sConfig",
                why: format!(
                    "descriptor_dim {} must be a positive multiple of num_heads {} and num_layers {} positive",
                    self.descriptor_dim, self.num_heads, self.num_layers
                ),
            });
        }
        Ok(())
    }

    /// The parameter names and shapes in upstream `state_dict()` order.
    pub fn parameter_shapes(&self) -> Vec<(String, Vec<usize>)> {
        let d = self.descriptor_dim;
        let mut v = Vec::new();
        for l in 0..self.num_layers {
            let p = format!("gnn.layers.{l}");
            v.push((format!("{p}.attn.merge.weight"), vec![d, d, 1]));
            v.push((format!("{p}.attn.merge.bias"), vec![d]));
            for i in 0..3 {
                v.push((format!("{p}.attn.proj.{i}.weight"), vec![d, d, 1]));
                v.push((format!("{p}.attn.proj.{i}.bias"), vec![d]));
            }
            v.push((format!("{p}.mlp.0.weight"), vec![2 * d, 2 * d, 1]));
            v.push((format!("{p}.mlp.0.bias"), vec![2 * d]));
            v.push((format!("{p}.mlp.2.weight"), vec![d, 2 * d, 1]));
            v.push((format!("{p}.mlp.2.bias"), vec![d]));
        }
        let mut widths = vec![d];
        widths.extend_from_slice(&MAPPING_HIDDEN);
        widths.push(4);
        for i in 0..widths.len() - 1 {
            v.push((
                format!("mapping.{}.weight", 2 * i),
                vec![widths[i + 1], widths[i], 1],
            ));
            v.push((format!("mapping.{}.bias", 2 * i), vec![widths[i + 1]]));
        }
        v
    }
}

/// The D2S regressor: its configuration and parameters (by upstream state-dict names).
#[derive(Clone, Debug, PartialEq)]
pub struct D2s<T: Real> {
    config: D2sConfig,
    params: ParamStore<T>,
}

/// The per-keypoint prediction for one image.
#[derive(Clone, Debug, PartialEq)]
pub struct Prediction<T: Real> {
    /// World coordinates, `3 x N` (upstream `points3D[:, :3, :]`).
    pub xyz: Array2<T>,
    /// Raw uncertainty output u (upstream `points3D[:, 3, :]`).
    pub uncertainty: Vec<T>,
    /// Reliability `r = 1 / (1 + 100 |u|)`.
    pub reliability: Vec<T>,
}

/// The output of [`D2s::forward`] on a tape.
#[derive(Clone, Copy, Debug)]
pub struct ForwardVars {
    /// The descriptors fed in (`D x N`).
    pub descriptors: Var,
    /// The regressor output (`4 x N`: x, y, z, u).
    pub points: Var,
}

/// Reliability from the uncertainty output: `r = 1 / (1 + 100 |u|)` (upstream `CriterionPoint`).
pub fn reliability<T: Real>(u: T) -> T {
    T::one() / (T::one() + T::of(100.0) * u.abs())
}

impl<T: Real> D2s<T> {
    /// The configuration the parameters were made for.
    pub fn config(&self) -> &D2sConfig {
        &self.config
    }

    /// The parameters by upstream state-dict name.
    pub fn params(&self) -> &ParamStore<T> {
        &self.params
    }

    /// The parameters, to change in place: their number, names and shapes stay as the
    /// configuration made them ([`ParamStore::value_mut`] is a view, [`ParamStore::set`] checks).
    pub fn params_mut(&mut self) -> &mut ParamStore<T> {
        &mut self.params
    }

    /// Torch's default initialisation from `seed`: every `Conv1d` weight kaiming-uniform with
    /// `a = sqrt(5)` and its bias uniform, both in `[-1/sqrt(fan_in), 1/sqrt(fan_in)]`, drawn in
    /// state-dict order (weight then bias); `attn.proj.{0,1,2}` are copies of `attn.merge` (upstream
    /// `deepcopy`), and each `mlp.2.bias` is 0 (upstream `nn.init.constant_`).
    pub fn new_random(config: D2sConfig, seed: u64) -> NnResult<Self> {
        config.validate()?;
        let mut rng = Rng::new(seed);
        let mut params = ParamStore::new();
        let shapes = config.parameter_shapes();
        let mut merge: Option<(ArrayD<T>, ArrayD<T>)> = None;
        let mut i = 0;
        while i < shapes.len() {
            let (wname, wshape) = &shapes[i];
            let (bname, bshape) = &shapes[i + 1];
            let (w, b) = if wname.contains(".attn.proj.") {
                merge
                    .clone()
                    .ok_or_else(|| NnError::Input("proj before merge".into()))?
            } else {
                let fan_in = wshape[1] * wshape[2];
                let bound = 1.0 / (fan_in as f64).sqrt();
                let mut draw = |shape: &[usize]| {
                    let n: usize = shape.iter().product();
                    let v: Vec<T> = (0..n)
                        .map(|_| T::of(rng.uniform_range(-bound, bound)))
                        .collect();
                    ArrayD::from_shape_vec(IxDyn(shape), v)
                };
                let w = draw(wshape).map_err(|e| NnError::Input(e.to_string()))?;
                let mut b = draw(bshape).map_err(|e| NnError::Input(e.to_string()))?;
                if wname.ends_with(".mlp.2.weight") {
                    b.fill(T::zero());
                }
                (w, b)
            };
            if wname.ends_with(".attn.merge.weight") {
                merge = Some((w.clone(), b.clone()));
            }
            params.push(wname, w)?;
            params.push(bname, b)?;
            i += 2;
        }
        Ok(D2s { config, params })
    }

    /// Loads an upstream state dict (names `gnn.layers.{l}.*`, `mapping.{0..8}.*`), optionally nested
    /// under `model_state_dict.` or `regressor.` (old checkpoints that also hold `epoch` and the
    /// optimiser state: everything outside the model's sub-dict is ignored). D and L are read from
    /// the tensors; the head count is not stored in a checkpoint and is given.
    pub fn from_weights(weights: &Weights, num_heads: usize) -> Result<Self, WeightsError> {
        let prefix = ["model_state_dict.", "state_dict.", "regressor.", "model."]
            .into_iter()
            .find(|p| {
                weights
                    .tensors
                    .contains_key(&format!("{p}gnn.layers.0.attn.merge.weight"))
            })
            .unwrap_or("");
        let merge0 = format!("{prefix}gnn.layers.0.attn.merge.weight");
        let d = match weights.shape(&merge0) {
            Some(s) if s.len() == 3 && s[0] == s[1] && s[2] == 1 => s[0],
            Some(s) => {
                return Err(WeightsError::Shape {
                    path: weights.path.clone(),
                    name: merge0,
                    got: s.to_vec(),
                    expected: vec![0, 0, 1],
                })
            }
            None => {
                return Err(WeightsError::Missing {
                    path: weights.path.clone(),
                    name: merge0,
                })
            }
        };
        let mut num_layers = 0;
        while weights.tensors.contains_key(&format!(
            "{prefix}gnn.layers.{num_layers}.attn.merge.weight"
        )) {
            num_layers += 1;
        }
        let config = D2sConfig {
            descriptor_dim: d,
            num_layers,
            num_heads,
        };
        config.validate().map_err(|e| WeightsError::Corrupt {
            path: weights.path.clone(),
            format: "D2S state dict",
            msg: e.to_string(),
        })?;
        let mut reader = weights.reader();
        let trimmed = prefix.trim_end_matches('.');
        reader.set_prefix(trimmed);
        let mut params = ParamStore::new();
        for (name, shape) in config.parameter_shapes() {
            let t: ArrayD<T> = reader.take(&name, &shape)?;
            if t.iter().any(|v| !v.is_finite()) {
                return Err(WeightsError::Corrupt {
                    path: weights.path.clone(),
                    format: "D2S state dict",
                    msg: format!("tensor '{name}' holds non-finite values"),
                });
            }
            params.push(&name, t).map_err(|e| WeightsError::Corrupt {
                path: weights.path.clone(),
                format: "D2S state dict",
                msg: e.to_string(),
            })?;
        }
        let model_prefix = prefix.to_string();
        reader.ignore_matching(|k| {
            !model_prefix.is_empty() && !k.starts_with(&model_prefix)
                || k.ends_with("num_batches_tracked")
        });
        reader.finish()?;
        Ok(D2s { config, params })
    }

    /// Loads a weight file (see [`D2s::from_weights`]).
    pub fn load(path: &std::path::Path, num_heads: usize) -> Result<Self, WeightsError> {
        Self::from_weights(&Weights::load(path)?, num_heads)
    }

    /// The state dict as an npz archive (values of `T`, upstream names).
    pub fn to_npz(&self) -> Npz {
        let mut z = Npz::new();
        for (id, name) in self.params.names().iter().enumerate() {
            z.insert(name, to_ndarray(self.params.value(id)));
        }
        z
    }

    /// Records the forward pass on `tape` for descriptors `D x N` (batch 1, upstream layout
    /// `1 x D x N` without the batch axis). Returns the `4 x N` output.
    pub fn forward(&self, tape: &mut Tape<T>, descriptors: Var) -> NnResult<ForwardVars> {
        let c = self.config;
        let d = c.descriptor_dim;
        let n = descriptor_count("D2s::forward", tape.shape(descriptors), d)?;
        let h = c.num_heads;
        let dim = d / h;
        // rows grouped by head: position h*dim + j holds channel j*H + h (view(B, dim, H, N))
        let to_heads: Vec<usize> = (0..h)
            .flat_map(|hh| (0..dim).map(move |j| j * h + hh))
            .collect();
        let mut from_heads = vec![0; d];
        for (pos, &ch) in to_heads.iter().enumerate() {
            from_heads[ch] = pos;
        }
        let p = |tape: &mut Tape<T>, name: &str| -> NnResult<Var> {
            let id = self
                .params
                .id(name)
                .ok_or_else(|| NnError::Input(format!("D2s: missing parameter {name}")))?;
            Ok(tape.param(&self.params, id))
        };
        let mut x = descriptors;
        let scale = 1.0 / (dim as f64).sqrt();
        for l in 0..c.num_layers {
            let pre = format!("gnn.layers.{l}");
            let mut qkv = [x; 3];
            for (i, slot) in qkv.iter_mut().enumerate() {
                let w = p(tape, &format!("{pre}.attn.proj.{i}.weight"))?;
                let b = p(tape, &format!("{pre}.attn.proj.{i}.bias"))?;
                let y = tape.linear(w, Some(b), x)?;
                let y = tape.index_select(y, 0, &to_heads)?;
                *slot = tape.reshape(y, &[h, dim, n])?;
            }
            let a = tape.attention(qkv[0], qkv[1], qkv[2], scale)?;
            let a = tape.reshape(a, &[d, n])?;
            let a = tape.index_select(a, 0, &from_heads)?;
            let w = p(tape, &format!("{pre}.attn.merge.weight"))?;
            let b = p(tape, &format!("{pre}.attn.merge.bias"))?;
            let message = tape.linear(w, Some(b), a)?;
            let cat = tape.concat(&[x, message], 0)?;
            let w = p(tape, &format!("{pre}.mlp.0.weight"))?;
            let b = p(tape, &format!("{pre}.mlp.0.bias"))?;
            let hid = tape.linear(w, Some(b), cat)?;
            let hid = tape.relu(hid);
            let w = p(tape, &format!("{pre}.mlp.2.weight"))?;
            let b = p(tape, &format!("{pre}.mlp.2.bias"))?;
            let delta = tape.linear(w, Some(b), hid)?;
            x = tape.add(x, delta)?;
        }
        for i in 0..=MAPPING_HIDDEN.len() {
            let w = p(tape, &format!("mapping.{}.weight", 2 * i))?;
            let b = p(tape, &format!("mapping.{}.bias", 2 * i))?;
            x = tape.linear(w, Some(b), x)?;
            if i < MAPPING_HIDDEN.len() {
                x = tape.relu(x);
            }
        }
        Ok(ForwardVars {
            descriptors,
            points: x,
        })
    }

    /// Inference for one image: descriptors `D x N` (finite) to coordinates and reliabilities.
    pub fn predict(&self, descriptors: &Array2<T>) -> NnResult<Prediction<T>> {
        check_descriptors(descriptors, self.config.descriptor_dim)?;
        let mut tape = Tape::inference();
        let dv = tape.constant(descriptors.clone().into_dyn());
        let out = self.forward(&mut tape, dv)?;
        Ok(prediction_from_output(tape.value(out.points)))
    }
}

/// Splits a `4 x N` output into coordinates, uncertainty and reliability.
pub fn prediction_from_output<T: Real>(out: &ArrayD<T>) -> Prediction<T> {
    let n = out.shape()[1];
    let xyz = Array2::from_shape_fn((3, n), |(r, c)| out[[r, c]]);
    let uncertainty: Vec<T> = (0..n).map(|c| out[[3, c]]).collect();
    let reliability = uncertainty.iter().map(|&u| reliability(u)).collect();
    Prediction {
        xyz,
        uncertainty,
        reliability,
    }
}

/// The number `N` of descriptors of shape `shape`, checked to be `D x N` with `D = d` and `N >= 1`
/// (`op` names the pass in the error).
fn descriptor_count(op: &'static str, shape: &[usize], d: usize) -> NnResult<usize> {
    let n = if shape.len() == 2 { shape[1] } else { 0 };
    if shape.len() != 2 || shape[0] != d {
        return Err(NnError::shape_mismatch(
            op,
            shape,
            [d, n],
            "descriptors must be D x N",
        ));
    }
    if n == 0 {
        return Err(NnError::Input(format!("{op}: empty keypoint set")));
    }
    Ok(n)
}

/// Checks descriptors `D x N`: the dimension, at least one keypoint, finite values.
pub fn check_descriptors<T: Real>(descriptors: &Array2<T>, d: usize) -> NnResult<()> {
    descriptor_count("D2s", descriptors.shape(), d)?;
    if descriptors.iter().any(|v| !v.is_finite()) {
        return Err(NnError::Input(
            "D2s: descriptors hold NaN or infinite values".into(),
        ));
    }
    Ok(())
}

/// An `f32` or `f64` [`NdArray`] of `a` by `T`.
pub fn to_ndarray<T: Real>(a: &ArrayD<T>) -> NdArray {
    let v: Vec<f64> = a.iter().map(|x| x.to_f64_lossless()).collect();
    if T::NAME == "f32" {
        NdArray::f32(a.shape(), v.into_iter().map(|x| x as f32).collect())
    } else {
        NdArray::f64(a.shape(), v)
    }
}
