//! Seeded random weights and inputs for golden files (`descsynth oracle export`).
//!
//! Every generator here is a pure function of its seed and sizes: it draws from
//! [`crate::util::rng::Rng`] (xoshiro256**, fixed on every machine) in a fixed order and returns
//! float64 arrays under the names the `descsynth oracle <component>` entry points read (weights under
//! the upstream state-dict names, so `torch.nn.Module.load_state_dict` accepts them after
//! `torch.from_numpy`). The outputs are not computed here: the command runs the entry point itself
//! on the written files, so golden outputs come from exactly the code a user re-runs.
//!
//! Random weights are scaled so that the outputs are non-trivial (docs/ORACLE.md, "Golden files"):
//! convolutions and linear layers use He-normal weights `N(0, 2 / fan_in)`; the detector logits of
//! SuperPoint (`convPb`) and XFeat (`keypoint_head.3`) are multiplied by a gain so that the softmax
//! is peaked enough for detections; LightGlue's inputs are built with a known correspondence (a
//! permuted, perturbed copy of part of image 0's keypoints) so that matches exist.

use crate::d2s::{D2s, D2sConfig};
use crate::geometry::pose::CamFromWorld;
use crate::geometry::quaternion::Quat;
use crate::io::npz::{NdArray, Npz};
use crate::nerf::hashgrid::HashGridConfig;
use crate::nn::NnError;
use crate::oracle::compare::Tolerance;
use crate::util::rng::Rng;
use nalgebra::{Matrix3, Vector3};
use std::collections::BTreeMap;

/// Errors of the golden-file generators (bad sizes or configurations).
#[derive(Debug, thiserror::Error)]
pub enum ExportError {
    /// A size or configuration that cannot produce a meaningful golden file.
    #[error("invalid export configuration: {0}")]
    Invalid(String),
    /// A library constructor rejected the configuration.
    #[error(transparent)]
    Nn(#[from] NnError),
}

/// Result of the generators.
pub type ExportResult<T> = Result<T, ExportError>;

/// The components `descsynth oracle export` writes, in the order of `--component all`.
pub const COMPONENTS: [&str; 8] = [
    "superpoint",
    "xfeat",
    "lightglue",
    "d2s",
    "hashgrid",
    "render",
    "pnp",
    "poses",
];

/// Stream ids of [`Rng::fork`]: weights and inputs are independent streams of the seed.
const WEIGHTS_STREAM: u64 = 1;
const INPUT_STREAM: u64 = 2;

fn weights_rng(seed: u64) -> Rng {
    Rng::new(seed).fork(WEIGHTS_STREAM)
}

fn input_rng(seed: u64) -> Rng {
    Rng::new(seed).fork(INPUT_STREAM)
}

fn normal_vec(rng: &mut Rng, n: usize, std: f64) -> Vec<f64> {
    (0..n).map(|_| rng.normal() * std).collect()
}

fn check(cond: bool, why: impl FnOnce() -> String) -> ExportResult<()> {
    if cond {
        Ok(())
    } else {
        Err(ExportError::Invalid(why()))
    }
}

/// A conv weight `co x ci x k x k`, He-normal (`std = gain sqrt(2 / (ci k k))`).
fn conv_weight(rng: &mut Rng, co: usize, ci: usize, k: usize, gain: f64) -> NdArray {
    let std = gain * (2.0 / (ci * k * k) as f64).sqrt();
    NdArray::f64(&[co, ci, k, k], normal_vec(rng, co * ci * k * k, std))
}

/// Seeded random SuperPoint weights under the `superpoint_v1.pth` names (`conv1a` .. `convDb`,
/// `.weight` `co x ci x k x k` and `.bias` `co`): He-normal weights, biases `N(0, 0.01^2)`, and the
/// detector head `convPb` multiplied by `logit_gain` (so the 65-way softmax has distinct maxima).
pub fn superpoint_weights(seed: u64, logit_gain: f64) -> BTreeMap<String, NdArray> {
    let layers = crate::features::superpoint::LAYERS;
    let mut rng = weights_rng(seed);
    let mut m = BTreeMap::new();
    for (name, ci, co, k) in layers {
        let gain = if name == "convPb" { logit_gain } else { 1.0 };
        m.insert(
            format!("{name}.weight"),
            conv_weight(&mut rng, co, ci, k, gain),
        );
        m.insert(
            format!("{name}.bias"),
            NdArray::f64(&[co], normal_vec(&mut rng, co, 0.01)),
        );
    }
    m
}

/// `(c_in, c_out, kernel)` of one XFeat `BasicLayer`.
type Layer = (usize, usize, usize);

/// Seeded random XFeat weights under the names of upstream's `xfeat.pt` (`skip1.1`, `block1..5`,
/// `block_fusion`, `heatmap_head`, `keypoint_head`, `fine_matcher`): He-normal convolutions,
/// batch norms with `running_mean ~ N(0, 0.1^2)`, `running_var ~ U(0.5, 1.5)` and
/// `num_batches_tracked = 0` (int64, as torch stores it), the keypoint logits `keypoint_head.3`
/// multiplied by `logit_gain` (so that softmax values exceed the 0.05 detection threshold).
pub fn xfeat_weights(seed: u64, logit_gain: f64) -> BTreeMap<String, NdArray> {
    let mut rng = weights_rng(seed);
    let mut m = BTreeMap::new();
    let bn = |rng: &mut Rng, m: &mut BTreeMap<String, NdArray>, p: &str, c: usize| {
        m.insert(
            format!("{p}.running_mean"),
            NdArray::f64(&[c], normal_vec(rng, c, 0.1)),
        );
        let var: Vec<f64> = (0..c).map(|_| rng.uniform_range(0.5, 1.5)).collect();
        m.insert(format!("{p}.running_var"), NdArray::f64(&[c], var));
        m.insert(
            format!("{p}.num_batches_tracked"),
            NdArray::i64(&[], vec![0]),
        );
    };
    // (ci, co, k) of each BasicLayer of a block
    let blocks: [(&str, &[Layer]); 8] = [
        ("block1", &[(1, 4, 3), (4, 8, 3), (8, 8, 3), (8, 24, 3)]),
        ("block2", &[(24, 24, 3), (24, 24, 3)]),
        ("block3", &[(24, 64, 3), (64, 64, 3), (64, 64, 1)]),
        ("block4", &[(64, 64, 3), (64, 64, 3), (64, 64, 3)]),
        (
            "block5",
            &[(64, 128, 3), (128, 128, 3), (128, 128, 3), (128, 64, 1)],
        ),
        ("block_fusion", &[(64, 64, 3), (64, 64, 3)]),
        ("heatmap_head", &[(64, 64, 1), (64, 64, 1)]),
        ("keypoint_head", &[(64, 64, 1), (64, 64, 1), (64, 64, 1)]),
    ];
    m.insert(
        "skip1.1.weight".into(),
        conv_weight(&mut rng, 24, 1, 1, 1.0),
    );
    m.insert(
        "skip1.1.bias".into(),
        NdArray::f64(&[24], normal_vec(&mut rng, 24, 0.01)),
    );
    for (name, layers) in blocks {
        for (i, &(ci, co, k)) in layers.iter().enumerate() {
            let p = format!("{name}.{i}.layer");
            m.insert(
                format!("{p}.0.weight"),
                conv_weight(&mut rng, co, ci, k, 1.0),
            );
            bn(&mut rng, &mut m, &format!("{p}.1"), co);
        }
        let tail = match name {
            "block_fusion" => Some((2, 64, 64, 1.0)),
            "heatmap_head" => Some((2, 64, 1, 1.0)),
            "keypoint_head" => Some((3, 64, 65, logit_gain)),
            _ => None,
        };
        if let Some((idx, ci, co, gain)) = tail {
            m.insert(
                format!("{name}.{idx}.weight"),
                conv_weight(&mut rng, co, ci, 1, gain),
            );
            m.insert(
                format!("{name}.{idx}.bias"),
                NdArray::f64(&[co], normal_vec(&mut rng, co, 0.01)),
            );
        }
    }
    let dims = [(128, 512), (512, 512), (512, 512), (512, 512), (512, 64)];
    for (i, &(din, dout)) in dims.iter().enumerate() {
        let p = format!("fine_matcher.{}", 3 * i);
        let std = (2.0 / din as f64).sqrt();
        m.insert(
            format!("{p}.weight"),
            NdArray::f64(&[dout, din], normal_vec(&mut rng, dout * din, std)),
        );
        m.insert(
            format!("{p}.bias"),
            NdArray::f64(&[dout], normal_vec(&mut rng, dout, 0.01)),
        );
        if i < 4 {
            bn(
                &mut rng,
                &mut m,
                &format!("fine_matcher.{}", 3 * i + 1),
                dout,
            );
        }
    }
    m
}

/// A smooth random greyscale image `h x w` in [0, 1]: a sum of random oriented sinusoids, Gaussian
/// blobs and axis-aligned rectangles (corners and edges give detectors something to find).
pub fn random_image(rng: &mut Rng, w: usize, h: usize) -> Vec<f64> {
    let mut img = vec![0.0; w * h];
    for _ in 0..4 {
        let (fx, fy) = (rng.uniform_range(-0.3, 0.3), rng.uniform_range(-0.3, 0.3));
        let (ph, amp) = (rng.uniform_range(0.0, 6.3), rng.uniform_range(0.05, 0.15));
        for y in 0..h {
            for x in 0..w {
                img[y * w + x] += amp * (fx * x as f64 + fy * y as f64 + ph).sin();
            }
        }
    }
    for _ in 0..6 {
        let (cx, cy) = (rng.uniform() * w as f64, rng.uniform() * h as f64);
        let (s, amp) = (
            rng.uniform_range(2.0, 0.15 * w as f64 + 3.0),
            rng.uniform_range(-0.4, 0.4),
        );
        for y in 0..h {
            for x in 0..w {
                let d2 = (x as f64 - cx).powi(2) + (y as f64 - cy).powi(2);
                img[y * w + x] += amp * (-d2 / (2.0 * s * s)).exp();
            }
        }
    }
    for _ in 0..8 {
        let (x0, y0) = (rng.below(w), rng.below(h));
        let (x1, y1) = (
            (x0 + 2 + rng.below(w / 3 + 1)).min(w),
            (y0 + 2 + rng.below(h / 3 + 1)).min(h),
        );
        let v = rng.uniform_range(-0.3, 0.3);
        for y in y0..y1 {
            for x in x0..x1 {
                img[y * w + x] += v;
            }
        }
    }
    img.iter().map(|v| (0.5 + v).clamp(0.0, 1.0)).collect()
}

/// SuperPoint input: `image` `1 x 1 x H x W` in [0, 1] ([`random_image`]).
pub fn superpoint_input(seed: u64, w: usize, h: usize) -> ExportResult<Npz> {
    check(w >= 16 && h >= 16, || {
        format!("SuperPoint image {w}x{h}: need at least 16x16")
    })?;
    let mut rng = input_rng(seed);
    let mut z = Npz::new();
    z.insert(
        "image",
        NdArray::f64(&[1, 1, h, w], random_image(&mut rng, w, h)),
    );
    Ok(z)
}

/// XFeat input: `image_rgb_u8` `H x W x 3` uint8, three [`random_image`]s (one per channel) scaled
/// to [0, 255] and rounded.
pub fn xfeat_input(seed: u64, w: usize, h: usize) -> ExportResult<Npz> {
    check(w >= 32 && h >= 32, || {
        format!("XFeat image {w}x{h}: need at least 32x32")
    })?;
    let mut rng = input_rng(seed);
    let chans: Vec<Vec<f64>> = (0..3).map(|_| random_image(&mut rng, w, h)).collect();
    let mut v = vec![0u8; w * h * 3];
    for (i, px) in v.chunks_mut(3).enumerate() {
        for c in 0..3 {
            px[c] = (chans[c][i] * 255.0).round().clamp(0.0, 255.0) as u8;
        }
    }
    let mut z = Npz::new();
    z.insert("image_rgb_u8", NdArray::u8(&[h, w, 3], v));
    Ok(z)
}

/// Shape of a LightGlue network for [`lightglue_weights`] (the oracle's `--input-dim`,
/// `--descriptor-dim`, `--layers`, `--heads`).
#[derive(Clone, Copy, Debug, PartialEq, Eq, serde::Serialize)]
pub struct GlueShape {
    /// Input descriptor dimension D.
    pub input_dim: usize,
    /// Transformer width E.
    pub descriptor_dim: usize,
    /// Transformer layers L.
    pub layers: usize,
    /// Attention heads (E / heads must be even).
    pub heads: usize,
}

/// Seeded random LightGlue weights under the cvg/LightGlue state-dict names (`input_proj` when
/// `input_dim != descriptor_dim`, `posenc.Wr.weight`, `transformers.{i}.self_attn.{Wqkv, out_proj,
/// ffn.0, ffn.1, ffn.3}`, `transformers.{i}.cross_attn.{to_qk, to_v, to_out, ffn.*}`,
/// `log_assignment.{i}.{matchability, final_proj}`, `token_confidence.{i}.token.0` and the
/// `confidence_thresholds` buffer with upstream's values): linear weights `N(0, 1 / fan_in)`, biases
/// `N(0, 0.01^2)`, layer norms `weight = 1 + N(0, 0.1^2)`, `bias = N(0, 0.1^2)`, `posenc.Wr`
/// `N(0, 1)` (upstream's own init, gamma = 1); the match head is sharpened so that random
/// networks still match: `final_proj.weight` times [`GLUE_FINAL_PROJ_GAIN`] (similarities times
/// its square) and `matchability.bias` plus [`GLUE_MATCHABILITY_BIAS`].
pub fn lightglue_weights(shape: GlueShape, seed: u64) -> ExportResult<BTreeMap<String, NdArray>> {
    let GlueShape {
        input_dim: d,
        descriptor_dim: e,
        layers: l,
        heads: h,
    } = shape;
    check(
        d > 0 && e > 0 && l > 0 && h > 0 && e % h == 0 && (e / h) % 2 == 0,
        || {
            format!("LightGlue shape {shape:?}: need descriptor_dim divisible by heads with an even head dimension")
        },
    )?;
    let mut rng = weights_rng(seed);
    let mut m = BTreeMap::new();
    let lin = |rng: &mut Rng, m: &mut BTreeMap<String, NdArray>, n: &str, i: usize, o: usize| {
        let std = 1.0 / (i as f64).sqrt();
        m.insert(
            format!("{n}.weight"),
            NdArray::f64(&[o, i], normal_vec(rng, o * i, std)),
        );
        m.insert(
            format!("{n}.bias"),
            NdArray::f64(&[o], normal_vec(rng, o, 0.01)),
        );
    };
    if d != e {
        lin(&mut rng, &mut m, "input_proj", d, e);
    }
    let hd = e / h;
    m.insert(
        "posenc.Wr.weight".into(),
        NdArray::f64(&[hd / 2, 2], normal_vec(&mut rng, hd, 1.0)),
    );
    for i in 0..l {
        let sp = format!("transformers.{i}.self_attn");
        let cp = format!("transformers.{i}.cross_attn");
        lin(&mut rng, &mut m, &format!("{sp}.Wqkv"), e, 3 * e);
        lin(&mut rng, &mut m, &format!("{sp}.out_proj"), e, e);
        lin(&mut rng, &mut m, &format!("{cp}.to_qk"), e, e);
        lin(&mut rng, &mut m, &format!("{cp}.to_v"), e, e);
        lin(&mut rng, &mut m, &format!("{cp}.to_out"), e, e);
        for p in [&sp, &cp] {
            lin(&mut rng, &mut m, &format!("{p}.ffn.0"), 2 * e, 2 * e);
            let g: Vec<f64> = (0..2 * e).map(|_| 1.0 + 0.1 * rng.normal()).collect();
            m.insert(format!("{p}.ffn.1.weight"), NdArray::f64(&[2 * e], g));
            m.insert(
                format!("{p}.ffn.1.bias"),
                NdArray::f64(&[2 * e], normal_vec(&mut rng, 2 * e, 0.1)),
            );
            lin(&mut rng, &mut m, &format!("{p}.ffn.3"), 2 * e, e);
        }
        let ma = format!("log_assignment.{i}.matchability");
        lin(&mut rng, &mut m, &ma, e, 1);
        shift(&mut m, &format!("{ma}.bias"), 1.0, GLUE_MATCHABILITY_BIAS);
        let fp = format!("log_assignment.{i}.final_proj");
        lin(&mut rng, &mut m, &fp, e, e);
        shift(&mut m, &format!("{fp}.weight"), GLUE_FINAL_PROJ_GAIN, 0.0);
        if i + 1 < l {
            lin(
                &mut rng,
                &mut m,
                &format!("token_confidence.{i}.token.0"),
                e,
                1,
            );
        }
    }
    // upstream LightGlue.confidence_threshold(i), a float32 buffer
    let thr: Vec<f64> = (0..l)
        .map(|i| {
            let t = 0.8 + 0.1 * (-4.0 * i as f64 / l as f64).exp();
            t.clamp(0.0, 1.0) as f32 as f64
        })
        .collect();
    m.insert("confidence_thresholds".into(), NdArray::f64(&[l], thr));
    Ok(m)
}

/// Gain on the random `log_assignment.{i}.final_proj.weight` of [`lightglue_weights`].
pub const GLUE_FINAL_PROJ_GAIN: f64 = 2.0;
/// Added to the random `log_assignment.{i}.matchability.bias` of [`lightglue_weights`]
/// (sigmoid(2) = 0.88: most points matchable).
pub const GLUE_MATCHABILITY_BIAS: f64 = 2.0;

/// `a = gain a + offset` for the float64 tensor `name` of `m` (no-op when absent).
fn shift(m: &mut BTreeMap<String, NdArray>, name: &str, gain: f64, offset: f64) {
    if let Some(a) = m.get_mut(name) {
        let v: Vec<f64> = a.to_f64_vec().iter().map(|x| gain * x + offset).collect();
        *a = NdArray::f64(&a.shape.clone(), v);
    }
}

fn normalize_rows(v: &mut [f64], dim: usize) {
    for row in v.chunks_mut(dim) {
        let n = row.iter().map(|x| x * x).sum::<f64>().sqrt().max(1e-12);
        row.iter_mut().for_each(|x| *x /= n);
    }
}

/// LightGlue input for two `width x height` images: `keypoints0` `1 x M x 2` uniform in the image,
/// `descriptors0` `1 x M x D` unit rows; `keypoints1` / `descriptors1` (`1 x N x ...`) where the
/// first `round(overlap min(M, N))` rows (in a random order) are copies of random rows of image 0
/// with keypoints moved by `N(0, 1 px)` and descriptors perturbed by `N(0, 0.01 / D)` (a
/// perturbation of norm about 0.1) and re-normalised, the rest fresh random points; `image_size` `1 x 2` (width, height).
/// Returns the archive and the ground-truth correspondence (for image 1's row j, its source row
/// in image 0 or -1).
pub fn lightglue_input(
    seed: u64,
    m: usize,
    n: usize,
    input_dim: usize,
    size: (usize, usize),
    overlap: f64,
) -> ExportResult<(Npz, Vec<i64>)> {
    check(m >= 2 && n >= 2 && input_dim > 0, || {
        format!("LightGlue needs at least 2 keypoints per image and a positive descriptor dimension (got {m}, {n}, {input_dim})")
    })?;
    check((0.0..=1.0).contains(&overlap), || {
        format!("overlap {overlap} must lie in [0, 1]")
    })?;
    check(size.0 >= 2 && size.1 >= 2, || {
        format!("image size {size:?} too small")
    })?;
    let mut rng = input_rng(seed);
    let (w, h) = (size.0 as f64, size.1 as f64);
    let mut kp0 = Vec::with_capacity(2 * m);
    for _ in 0..m {
        kp0.push(rng.uniform() * (w - 1.0));
        kp0.push(rng.uniform() * (h - 1.0));
    }
    let mut d0 = normal_vec(&mut rng, m * input_dim, 1.0);
    normalize_rows(&mut d0, input_dim);
    let shared = ((overlap * m.min(n) as f64).round() as usize).min(m.min(n));
    let mut src: Vec<usize> = (0..m).collect();
    rng.shuffle(&mut src);
    let mut gt = vec![-1i64; n];
    let mut kp1 = Vec::with_capacity(2 * n);
    let mut d1 = Vec::with_capacity(n * input_dim);
    for j in 0..n {
        if j < shared {
            let i = src[j];
            gt[j] = i as i64;
            kp1.push((kp0[2 * i] + rng.normal()).clamp(0.0, w - 1.0));
            kp1.push((kp0[2 * i + 1] + rng.normal()).clamp(0.0, h - 1.0));
            let std = 0.1 / (input_dim as f64).sqrt();
            for c in 0..input_dim {
                d1.push(d0[i * input_dim + c] + std * rng.normal());
            }
        } else {
            kp1.push(rng.uniform() * (w - 1.0));
            kp1.push(rng.uniform() * (h - 1.0));
            for _ in 0..input_dim {
                d1.push(rng.normal());
            }
        }
    }
    normalize_rows(&mut d1, input_dim);
    // shuffle image 1 so that matched rows are not a prefix
    let mut order: Vec<usize> = (0..n).collect();
    rng.shuffle(&mut order);
    let kp1s: Vec<f64> = order
        .iter()
        .flat_map(|&j| [kp1[2 * j], kp1[2 * j + 1]])
        .collect();
    let d1s: Vec<f64> = order
        .iter()
        .flat_map(|&j| d1[j * input_dim..(j + 1) * input_dim].iter().copied())
        .collect();
    let gts: Vec<i64> = order.iter().map(|&j| gt[j]).collect();
    let mut z = Npz::new();
    z.insert("keypoints0", NdArray::f64(&[1, m, 2], kp0));
    z.insert("keypoints1", NdArray::f64(&[1, n, 2], kp1s));
    z.insert("descriptors0", NdArray::f64(&[1, m, input_dim], d0));
    z.insert("descriptors1", NdArray::f64(&[1, n, input_dim], d1s));
    z.insert("image_size", NdArray::f64(&[1, 2], vec![w, h]));
    Ok((z, gts))
}

/// D2S weights: [`D2s::new_random`] (torch's default init, upstream state-dict names) in float64.
pub fn d2s_weights(config: D2sConfig, seed: u64) -> ExportResult<Npz> {
    Ok(D2s::<f64>::new_random(config, Rng::new(seed).fork(WEIGHTS_STREAM).next_u64())?.to_npz())
}

/// D2S input: `descriptors` `1 x D x N` with unit columns, `gt_points3D` `1 x 3 x N` uniform in
/// `[-2, 2]^3`, `valid` `1 x N` (bool, about 80 % true).
pub fn d2s_input(seed: u64, d: usize, n: usize) -> ExportResult<Npz> {
    check(d > 0 && n > 0, || {
        format!("D2S input needs D > 0 and N > 0 (got {d}, {n})")
    })?;
    let mut rng = input_rng(seed);
    let raw = normal_vec(&mut rng, d * n, 1.0);
    // column-normalise D x N
    let mut desc = vec![0.0; d * n];
    for j in 0..n {
        let norm = (0..d)
            .map(|i| raw[i * n + j].powi(2))
            .sum::<f64>()
            .sqrt()
            .max(1e-12);
        for i in 0..d {
            desc[i * n + j] = raw[i * n + j] / norm;
        }
    }
    let gt: Vec<f64> = (0..3 * n).map(|_| rng.uniform_range(-2.0, 2.0)).collect();
    let valid: Vec<bool> = (0..n).map(|_| rng.uniform() < 0.8).collect();
    let mut z = Npz::new();
    z.insert("descriptors", NdArray::f64(&[1, d, n], desc));
    z.insert("gt_points3D", NdArray::f64(&[1, 3, n], gt));
    z.insert("valid", NdArray::bool(&[1, n], valid));
    Ok(z)
}

/// Hash-grid input: `hash_table` `L 2^T x F` uniform in `[-1, 1)`, `positions` `N x 3` in
/// `[0, 1)^3`, each coordinate at least `1e-3` cell widths away from every level's cell boundaries
/// (so that float32 picks the same cells as float64), `upstream_grad` `N x L F` standard normal.
pub fn hashgrid_input(config: &HashGridConfig, seed: u64, n: usize) -> ExportResult<Npz> {
    config
        .validate()
        .map_err(|e| ExportError::Invalid(e.to_string()))?;
    check(n > 0, || "hashgrid needs at least one position".into())?;
    let levels = config.levels();
    let rows = config.levels * config.block();
    let f = config.features;
    let mut rng = input_rng(seed);
    let table: Vec<f64> = (0..rows * f)
        .map(|_| rng.uniform_range(-1.0, 1.0))
        .collect();
    let safe = |x: f64| {
        levels.iter().all(|lv| {
            [0.0, 0.5].iter().all(|off| {
                let p = x * lv.scale + off;
                let fr = p - p.floor();
                fr > 1e-3 && fr < 1.0 - 1e-3
            })
        })
    };
    let mut pos = Vec::with_capacity(3 * n);
    while pos.len() < 3 * n {
        let x = rng.uniform();
        // bounded retries: an unlucky configuration still terminates with an unfiltered value
        let mut v = x;
        for _ in 0..1000 {
            if safe(v) {
                break;
            }
            v = rng.uniform();
        }
        pos.push(v);
    }
    let dim = config.out_dim();
    let up = normal_vec(&mut rng, n * dim, 1.0);
    let mut z = Npz::new();
    z.insert("hash_table", NdArray::f64(&[rows, f], table));
    z.insert("positions", NdArray::f64(&[n, 3], pos));
    z.insert("upstream_grad", NdArray::f64(&[n, dim], up));
    Ok(z)
}

/// Volume-rendering input for `R` rays of `S` samples: per ray a near distance `U(0.05, 0.5)` and
/// contiguous samples of lengths `U(0.02, 0.2)` (`starts`, `ends` `R x S x 1`), `densities`
/// `R x S x 1` (a third zero, the rest `c_r exp(N(0, 1.5^2))` with a per-ray scale
/// `c_r = 10^U(-2.5, 0.5)`, so some rays saturate and some stay nearly transparent), `rgb` `R x S x 3` and `background` `3` uniform in [0, 1], and standard-normal
/// upstream gradients `upstream_grad_color` `R x 3`, `upstream_grad_depth` / `_accumulation`
/// `R x 1`.
pub fn render_input(seed: u64, r: usize, s: usize) -> ExportResult<Npz> {
    check(r > 0 && s > 0, || {
        format!("render needs R > 0 and S > 0 (got {r}, {s})")
    })?;
    let mut rng = input_rng(seed);
    let (mut starts, mut ends) = (Vec::with_capacity(r * s), Vec::with_capacity(r * s));
    for _ in 0..r {
        let mut t = rng.uniform_range(0.05, 0.5);
        for _ in 0..s {
            let dt = rng.uniform_range(0.02, 0.2);
            starts.push(t);
            ends.push(t + dt);
            t += dt;
        }
    }
    let mut den = Vec::with_capacity(r * s);
    for _ in 0..r {
        // per-ray density scale 10^U(-2.5, 0.5): from nearly transparent to saturated rays
        let scale = 10f64.powf(rng.uniform_range(-2.5, 0.5));
        for _ in 0..s {
            den.push(if rng.uniform() < 1.0 / 3.0 {
                0.0
            } else {
                scale * (1.5 * rng.normal()).exp()
            });
        }
    }
    let rgb: Vec<f64> = (0..r * s * 3).map(|_| rng.uniform()).collect();
    let bg: Vec<f64> = (0..3).map(|_| rng.uniform()).collect();
    let mut z = Npz::new();
    z.insert("starts", NdArray::f64(&[r, s, 1], starts));
    z.insert("ends", NdArray::f64(&[r, s, 1], ends));
    z.insert("densities", NdArray::f64(&[r, s, 1], den));
    z.insert("rgb", NdArray::f64(&[r, s, 3], rgb));
    z.insert("background", NdArray::f64(&[3], bg));
    z.insert(
        "upstream_grad_color",
        NdArray::f64(&[r, 3], normal_vec(&mut rng, r * 3, 1.0)),
    );
    z.insert(
        "upstream_grad_depth",
        NdArray::f64(&[r, 1], normal_vec(&mut rng, r, 1.0)),
    );
    z.insert(
        "upstream_grad_accumulation",
        NdArray::f64(&[r, 1], normal_vec(&mut rng, r, 1.0)),
    );
    Ok(z)
}

/// A uniformly random rotation (normalised 4-D Gaussian quaternion).
fn random_quat(rng: &mut Rng) -> Quat<f64> {
    loop {
        let v = [rng.normal(), rng.normal(), rng.normal(), rng.normal()];
        let n = v.iter().map(|x| x * x).sum::<f64>().sqrt();
        if n > 1e-6 {
            return Quat::new(v[0] / n, v[1] / n, v[2] / n, v[3] / n);
        }
    }
}

/// A SIMPLE_PINHOLE camera for [`pnp_input`]: focal length and principal point in pixels.
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize)]
pub struct PinholeSpec {
    /// Focal length in pixels.
    pub f: f64,
    /// Principal point x (the image is `2 cx` wide).
    pub cx: f64,
    /// Principal point y (the image is `2 cy` high).
    pub cy: f64,
}

/// PnP problems `p{i}_points2D` `N x 2` / `p{i}_points3D` `N x 3`, i < `problems`: per problem a
/// random camera-from-world pose (uniform rotation, `t ~ N(0, 1)`), N pixels uniform in the
/// `2 cx x 2 cy` image at depths `U(1, 6)`, back-projected to the world; pixels get `N(0, noise^2)`
/// noise and a share `outlier_ratio` of them is replaced by uniform random pixels. Also returns the
/// true poses, which stay out of the archive (the entry point reads every `p{i}_` problem) and go
/// to the manifest instead.
pub fn pnp_input(
    seed: u64,
    problems: usize,
    n: usize,
    cam: PinholeSpec,
    outlier_ratio: f64,
    noise: f64,
) -> ExportResult<(Npz, Vec<CamFromWorld<f64>>)> {
    check(problems > 0 && n >= 4, || {
        format!("pnp needs at least one problem and 4 points (got {problems}, {n})")
    })?;
    check((0.0..1.0).contains(&outlier_ratio), || {
        format!("outlier ratio {outlier_ratio} must lie in [0, 1)")
    })?;
    check(noise >= 0.0 && noise.is_finite(), || {
        format!("noise {noise} must be >= 0")
    })?;
    check(cam.f > 0.0 && cam.cx > 0.0 && cam.cy > 0.0, || {
        format!("camera {cam:?} must have positive f, cx, cy")
    })?;
    let mut rng = input_rng(seed);
    let mut z = Npz::new();
    let mut truth = Vec::with_capacity(problems);
    for p in 0..problems {
        let q = random_quat(&mut rng);
        let pose =
            CamFromWorld::from_quat(&q, Vector3::new(rng.normal(), rng.normal(), rng.normal()));
        let world = pose.inverse();
        let outliers = (outlier_ratio * n as f64).round() as usize;
        let mut is_out: Vec<bool> = (0..n).map(|i| i < outliers).collect();
        rng.shuffle(&mut is_out);
        let (mut p2, mut p3) = (Vec::with_capacity(2 * n), Vec::with_capacity(3 * n));
        for &out in &is_out {
            let (u, v) = (rng.uniform() * 2.0 * cam.cx, rng.uniform() * 2.0 * cam.cy);
            let depth = rng.uniform_range(1.0, 6.0);
            let xc = Vector3::new(
                (u - cam.cx) / cam.f * depth,
                (v - cam.cy) / cam.f * depth,
                depth,
            );
            let xw = world.transform_point(&xc);
            p3.extend_from_slice(&[xw.x, xw.y, xw.z]);
            if out {
                p2.push(rng.uniform() * 2.0 * cam.cx);
                p2.push(rng.uniform() * 2.0 * cam.cy);
            } else {
                p2.push(u + noise * rng.normal());
                p2.push(v + noise * rng.normal());
            }
        }
        z.insert(&format!("p{p}_points2D"), NdArray::f64(&[n, 2], p2));
        z.insert(&format!("p{p}_points3D"), NdArray::f64(&[n, 3], p3));
        truth.push(pose);
    }
    Ok((z, truth))
}

/// Pose-synthesis input: `quaternions` `P x 4` (w, x, y, z, unit, w >= 0) and `translations`
/// `P x 3` of P camera-from-world training poses along a random walk (centre steps `N(0, 0.3^2)`
/// per axis, rotation steps of about 0.2 rad about random axes), like a handheld sequence.
pub fn poses_input(seed: u64, p: usize) -> ExportResult<Npz> {
    check(p >= 2, || {
        format!("pose synthesis needs at least 2 training poses (got {p})")
    })?;
    let mut rng = input_rng(seed);
    let mut q = random_quat(&mut rng);
    let mut c = Vector3::new(rng.normal(), rng.normal(), rng.normal());
    let (mut qs, mut ts) = (Vec::with_capacity(4 * p), Vec::with_capacity(3 * p));
    for _ in 0..p {
        let r: Matrix3<f64> = q.to_rotation_matrix();
        let t = -(r * c);
        let qq = CamFromWorld::new(r, t).quat();
        qs.extend_from_slice(&qq.to_array());
        ts.extend_from_slice(&[t.x, t.y, t.z]);
        // next pose
        c += Vector3::new(0.3 * rng.normal(), 0.3 * rng.normal(), 0.3 * rng.normal());
        let axis = Vector3::new(rng.normal(), rng.normal(), rng.normal());
        let axis = axis / axis.norm().max(1e-12);
        let ang = 0.2 * (1.0 + 0.5 * rng.normal()).abs();
        let (hc, hs) = ((ang / 2.0).cos(), (ang / 2.0).sin());
        let dq = Quat::new(hc, axis.x * hs, axis.y * hs, axis.z * hs);
        q = dq.mul(&q).normalized().unwrap_or(q);
    }
    let mut z = Npz::new();
    z.insert("quaternions", NdArray::f64(&[p, 4], qs));
    z.insert("translations", NdArray::f64(&[p, 3], ts));
    Ok(z)
}

/// The contracts with tolerances in [`tolerances`] but without a golden set of
/// `descsynth oracle export`.
pub const UNEXPORTED_TOLERANCES: [&str; 2] = ["camera-opt", "field"];

/// Tolerances a float64 and a float32 implementation should meet against the float64 golden
/// outputs of `component` (`|a - e| <= atol + rtol |e|`), from the agreement measured against the
/// upstream implementations (docs/ORACLE.md) and between this crate's own f32 and f64 paths.
pub fn tolerances(component: &str) -> (Tolerance, Option<Tolerance>) {
    let t = |rtol, atol| Tolerance { rtol, atol };
    match component {
        "superpoint" => (t(1e-9, 1e-12), Some(t(1e-3, 1e-5))),
        "xfeat" => (t(1e-9, 1e-12), Some(t(1e-3, 1e-5))),
        "lightglue" => (t(1e-9, 1e-12), Some(t(1e-4, 1e-5))),
        "d2s" => (t(1e-8, 1e-10), Some(t(1e-3, 1e-5))),
        "hashgrid" => (t(1e-9, 1e-12), Some(t(1e-3, 1e-2))),
        "render" => (t(1e-9, 1e-12), Some(t(1e-4, 1e-5))),
        "camera-opt" => (t(1e-9, 1e-12), Some(t(1e-6, 1e-7))),
        "field" => (t(1e-9, 1e-12), Some(t(1e-3, 1e-2))),
        "pnp" => (t(1e-6, 1e-7), None),
        "poses" => (t(1e-12, 1e-12), Some(t(1e-5, 1e-6))),
        _ => (Tolerance::default(), None),
    }
}

/// One-line descriptions of the input and output arrays of `component` (names as written; for
/// pnp the `p{i}_` prefix stands for every problem). Each description starts with `input ` or
/// `output ` (an input and an output may share a name).
pub fn array_descriptions(component: &str) -> Vec<(&'static str, &'static str)> {
    match component {
        "superpoint" => vec![
            ("image", "input 1x1xHxW float64 greyscale in [0, 1]"),
            ("keypoints", "output 1xKx2 (x, y) pixels, pixel centres at integers, row-major detection order (or by score with --max-keypoints)"),
            ("keypoint_scores", "output 1xK detection scores (softmax of the 65 logits after NMS)"),
            ("descriptors", "output 1xKx256 unit descriptors, bilinear samples of the normalised dense map"),
        ],
        "xfeat" => vec![
            ("image_rgb_u8", "input HxWx3 uint8 RGB (used as float in [0, 255])"),
            ("keypoints", "output Kx2 (x, y) pixels of the input image, by descending score"),
            ("scores", "output K scores = heatmap x bilinear reliability"),
            ("descriptors", "output Kx64 unit descriptors (bicubic samples)"),
        ],
        "lightglue" => vec![
            ("keypoints0", "input 1xMx2 (x, y) pixels of image 0"),
            ("keypoints1", "input 1xNx2 (x, y) pixels of image 1"),
            ("descriptors0", "input 1xMxD unit descriptors"),
            ("descriptors1", "input 1xNxD unit descriptors; part of them perturbed copies of image 0's"),
            ("image_size", "input 1x2 (width, height) shared by both images"),
            ("log_assignment", "output 1x(M+1)x(N+1) log assignment with dustbins (last layer)"),
            ("matches0", "output 1xM int64 index into image 1 or -1"),
            ("matches1", "output 1xN int64 index into image 0 or -1"),
            ("matching_scores0", "output 1xM match scores (0 without a match)"),
            ("matching_scores1", "output 1xN match scores"),
            ("stop", "output (1,) int64 number of layers run"),
        ],
        "d2s" => vec![
            ("descriptors", "input 1xDxN descriptors (unit columns)"),
            ("gt_points3D", "input 1x3xN ground-truth scene coordinates"),
            ("valid", "input 1xN bool, labelled keypoints"),
            ("points3D", "output 1x4xN (x, y, z, uncertainty u)"),
            ("reliability", "output 1xN 1 / (1 + 100 |u|)"),
            ("loss_coord", "output 0-d coordinate loss"),
            ("loss_reliability", "output 0-d reliability loss"),
            ("loss_total", "output 0-d total loss"),
            ("grad_descriptors", "output 1xDxN d loss_total / d descriptors"),
            ("grad.<param>", "output d loss_total / d parameter, one per state-dict entry"),
        ],
        "hashgrid" => vec![
            ("hash_table", "input (L 2^T)xF table, level l at rows [l 2^T, l 2^T + size_l)"),
            ("positions", "input Nx3 in [0, 1)^3"),
            ("upstream_grad", "input Nx(L F) gradient of a loss w.r.t. the encoding"),
            ("encoded", "output Nx(L F) encoding, level-major"),
            ("grad_hash_table", "output (L 2^T)xF d loss / d table"),
            ("grad_positions", "output Nx3 d loss / d positions"),
        ],
        "render" => vec![
            ("starts", "input RxSx1 sample start distances"),
            ("ends", "input RxSx1 sample end distances"),
            ("densities", "input RxSx1 non-negative densities"),
            ("rgb", "input RxSx3 sample colours"),
            ("background", "input 3 background colour"),
            ("upstream_grad_color", "input Rx3"),
            ("upstream_grad_depth", "input Rx1 (gradient of the expected depth)"),
            ("upstream_grad_accumulation", "input Rx1"),
            ("weights", "output RxSx1 w_i = T_i (1 - exp(-sigma_i delta_i))"),
            ("color", "output Rx3 sum w_i c_i + (1 - sum w_i) background"),
            ("depth_expected", "output Rx1 nerfstudio expected depth (clipped to the batch's sample range)"),
            ("depth_median", "output Rx1 nerfstudio median depth"),
            ("accumulation", "output Rx1 sum w_i"),
            ("grad_densities", "output RxSx1"),
            ("grad_rgb", "output RxSx3"),
        ],
        "pnp" => vec![
            ("p{i}_points2D", "input Nx2 pixels (SIMPLE_PINHOLE camera of the config)"),
            ("p{i}_points3D", "input Nx3 world points"),
            ("p{i}_R", "output 3x3 rotation, x_cam = R X + t (NaN when no pose)"),
            ("p{i}_t", "output 3 translation"),
            ("p{i}_num_inliers", "output 0-d int64"),
            ("p{i}_iterations", "output 0-d int64 RANSAC iterations"),
            ("p{i}_inliers", "output N bool inlier mask of the final pose"),
        ],
        "poses" => vec![
            ("quaternions", "input Px4 (w, x, y, z) of the camera-from-world training rotations"),
            ("translations", "input Px3 camera-from-world training translations"),
            ("neighbours", "output Pxk' int64 nearest other training poses (ascending distance, ties by index)"),
            ("ref_i", "output M int64 first reference (delta = 0 end)"),
            ("ref_j", "output M int64 second reference (delta = 1 end)"),
            ("delta", "output M interpolation parameter n / (N + 1)"),
            ("quaternions", "output Mx4 slerp(q_i, q_j, delta) (w >= 0)"),
            ("rotations", "output Mx3x3 rotation matrices of the synthesised poses"),
            ("translations", "output Mx3 interpolated translations"),
        ],
        _ => vec![],
    }
}
