//! The golden set of one component (`descsynth oracle export`, docs/ORACLE.md "Golden files"):
//! seeded random weights and inputs ([`super::export`]), the component's contract run on them in
//! float64, and the manifest that documents them.
//!
//! [`export_component`] returns, for a [`Component`] and the [`GoldenSettings`]:
//! - `weights` (SuperPoint, XFeat, LightGlue, D2S): float64 weights under the upstream
//!   state-dict names, written as `weights.npz`;
//! - `input`: float64 inputs under the names the contract reads (`input.npz`);
//! - `output`: what the contract (`oracle::<component>::run_oracle`, the function behind
//!   `descsynth oracle <component>`) gives for them in float64 (`output.npz`);
//! - `manifest` (`manifest.json`): component, seed, config, crate version, the command that
//!   re-creates the output, the comparison commands, tolerances, array shapes and descriptions,
//!   and statistics that show the arrays are non-trivial (keypoints detected, matches found,
//!   inliers).
//!
//! Everything is a function of the settings: the same settings give the same bits.

use super::compare::Tolerance;
use super::export as gen;
use super::poses::PoseConvention;
use super::{OracleError, Precision};
use crate::d2s::{D2s, D2sConfig};
use crate::features::lightglue::LightGlueConfig;
use crate::features::superpoint::SuperPointConfig;
use crate::features::xfeat::XFeatConfig;
use crate::geometry::synthesis::{InterpolationSpace, SynthesisOptions};
use crate::io::npz::{NdArray, Npz};
use crate::io::weights::Weights;
use crate::nerf::hashgrid::{HashGridConfig, HashVariant};
use crate::pnp::RansacOptions;
use serde_json::{json, Map, Value};
use std::collections::BTreeMap;

/// A component with a golden set, in the order of `--component all`.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Component {
    Superpoint,
    Xfeat,
    Lightglue,
    D2s,
    Hashgrid,
    Render,
    Pnp,
    Poses,
}

impl Component {
    /// Every component, in the order of [`gen::COMPONENTS`].
    pub const ALL: [Component; 8] = [
        Component::Superpoint,
        Component::Xfeat,
        Component::Lightglue,
        Component::D2s,
        Component::Hashgrid,
        Component::Render,
        Component::Pnp,
        Component::Poses,
    ];

    /// The component's name: its folder, its `descsynth oracle` subcommand.
    pub fn name(self) -> &'static str {
        match self {
            Component::Superpoint => "superpoint",
            Component::Xfeat => "xfeat",
            Component::Lightglue => "lightglue",
            Component::D2s => "d2s",
            Component::Hashgrid => "hashgrid",
            Component::Render => "render",
            Component::Pnp => "pnp",
            Component::Poses => "poses",
        }
    }

    /// The components a `--component` value names: one by its [`Component::name`], or `all`
    /// for [`Component::ALL`].
    pub fn select(name: &str) -> Result<Vec<Component>, OracleError> {
        if name == "all" {
            return Ok(Component::ALL.to_vec());
        }
        Component::ALL
            .into_iter()
            .find(|c| c.name() == name)
            .map(|c| vec![c])
            .ok_or_else(|| OracleError::Invalid(format!("unknown component '{name}'")))
    }

    /// Whether the golden set has a `weights.npz`.
    pub fn has_weights(self) -> bool {
        matches!(
            self,
            Component::Superpoint | Component::Xfeat | Component::Lightglue | Component::D2s
        )
    }
}

/// Sizes and settings of the golden sets: the flags of `descsynth oracle export`, whose defaults
/// ([`GoldenSettings::default`]) are those of the committed set `fixtures/golden/seed0`.
#[derive(Clone, Debug, PartialEq, clap::Args)]
pub struct GoldenSettings {
    /// Seed of the random weights and inputs.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,

    // --- SuperPoint / XFeat
    /// Image width (default: SuperPoint 160, XFeat 96).
    #[arg(long)]
    pub width: Option<usize>,
    /// Image height (default: SuperPoint 120, XFeat 64).
    #[arg(long)]
    pub height: Option<usize>,
    /// Gain on the random detector-logit weights (SuperPoint convPb, XFeat keypoint_head.3);
    /// default: SuperPoint 1, XFeat 2.
    #[arg(long)]
    pub logit_gain: Option<f64>,
    /// Detection threshold (default: SuperPoint 0.0005, XFeat 0.05).
    #[arg(long)]
    pub detection_threshold: Option<f64>,
    /// SuperPoint NMS radius.
    #[arg(long, default_value_t = 4)]
    pub nms_radius: usize,
    /// SuperPoint border pixels removed.
    #[arg(long, default_value_t = 4)]
    pub remove_borders: usize,
    /// SuperPoint maximum number of keypoints (default: all).
    #[arg(long)]
    pub max_keypoints: Option<usize>,
    /// XFeat maximum number of keypoints.
    #[arg(long, default_value_t = 4096)]
    pub top_k: usize,

    // --- LightGlue
    /// LightGlue keypoints in image 0.
    #[arg(long, default_value_t = 128)]
    pub keypoints0: usize,
    /// LightGlue keypoints in image 1.
    #[arg(long, default_value_t = 112)]
    pub keypoints1: usize,
    /// Share of min(M, N) keypoints of image 1 that are perturbed copies of image 0's.
    #[arg(long, default_value_t = 0.75)]
    pub overlap: f64,
    /// LightGlue input descriptor dimension.
    #[arg(long, default_value_t = 256)]
    pub input_dim: usize,
    /// LightGlue transformer width.
    #[arg(long, default_value_t = 64)]
    pub descriptor_dim: usize,
    /// LightGlue transformer layers.
    #[arg(long, default_value_t = 2)]
    pub layers: usize,
    /// LightGlue attention heads.
    #[arg(long, default_value_t = 4)]
    pub heads: usize,
    /// LightGlue match threshold.
    #[arg(long, default_value_t = 0.1)]
    pub filter_threshold: f64,

    // --- D2S
    /// D2S descriptor dimension D.
    #[arg(long, default_value_t = 32)]
    pub d2s_dim: usize,
    /// D2S GNN layers L.
    #[arg(long, default_value_t = 2)]
    pub d2s_layers: usize,
    /// D2S attention heads.
    #[arg(long, default_value_t = 4)]
    pub d2s_heads: usize,
    /// D2S keypoints N.
    #[arg(long, default_value_t = 100)]
    pub d2s_points: usize,

    // --- hash grid
    /// Hash-grid variant: tcnn or nerfstudio.
    #[arg(long, default_value = "tcnn", value_parser = ["tcnn", "nerfstudio"])]
    pub variant: String,
    /// Hash-grid levels L.
    #[arg(long, default_value_t = 4)]
    pub levels: usize,
    /// Hash-grid coarsest resolution.
    #[arg(long, default_value_t = 16.0)]
    pub min_res: f64,
    /// Hash-grid finest resolution.
    #[arg(long, default_value_t = 128.0)]
    pub max_res: f64,
    /// log2 of the per-level table size T.
    #[arg(long, default_value_t = 10)]
    pub log2_table: u32,
    /// Features per level F.
    #[arg(long, default_value_t = 2)]
    pub features: usize,
    /// Hash-grid positions N.
    #[arg(long, default_value_t = 256)]
    pub positions: usize,

    // --- volume rendering
    /// Rays R.
    #[arg(long, default_value_t = 16)]
    pub rays: usize,
    /// Samples per ray S.
    #[arg(long, default_value_t = 32)]
    pub samples: usize,

    // --- PnP
    /// PnP problems.
    #[arg(long, default_value_t = 3)]
    pub problems: usize,
    /// Correspondences per PnP problem.
    #[arg(long, default_value_t = 100)]
    pub pnp_points: usize,
    /// Share of outlier correspondences.
    #[arg(long, default_value_t = 0.3)]
    pub outlier_ratio: f64,
    /// Pixel noise (standard deviation) of the inliers.
    #[arg(long, default_value_t = 0.5)]
    pub noise: f64,
    /// SIMPLE_PINHOLE camera "f,cx,cy".
    #[arg(long, default_value = "525,320,240")]
    pub camera: String,
    /// RANSAC inlier threshold in pixels.
    #[arg(long, default_value_t = 12.0)]
    pub threshold: f64,

    // --- pose synthesis
    /// Training poses P.
    #[arg(long, default_value_t = 6)]
    pub train_poses: usize,
    /// Neighbours per training pose.
    #[arg(long, default_value_t = 2)]
    pub k: usize,
    /// Poses per pair.
    #[arg(long, default_value_t = 3)]
    pub n: usize,
    /// Emit mutual-neighbour pairs once.
    #[arg(long)]
    pub dedup: bool,
    /// Where translations are interpolated.
    #[arg(long, value_enum, default_value = "extrinsic")]
    pub space: InterpolationSpace,
}

impl Default for GoldenSettings {
    /// The flags' defaults (those of an `oracle export` without component flags).
    fn default() -> Self {
        #[derive(clap::Parser)]
        struct Defaults {
            #[command(flatten)]
            settings: GoldenSettings,
        }
        <Defaults as clap::Parser>::parse_from(["export"]).settings
    }
}

/// The files of one component's golden set, in memory.
#[derive(Clone, Debug)]
pub struct GoldenFiles {
    /// `weights.npz`, for components with weights ([`Component::has_weights`]).
    pub weights: Option<Npz>,
    /// `input.npz`.
    pub input: Npz,
    /// `output.npz`: the contract's float64 output on `weights` and `input`.
    pub output: Npz,
    /// `manifest.json`.
    pub manifest: Value,
}

/// What one component's export reports for its manifest.
struct Written {
    config: Value,
    /// Contract flags after `descsynth oracle <component>` (without weights/input/output).
    flags: Vec<String>,
    /// Whether the contract has a float32 path.
    f32: bool,
    stats: Value,
    notes: Vec<String>,
}

/// An archive of the named arrays.
fn npz_of(label: &str, m: BTreeMap<String, NdArray>) -> Npz {
    let mut z = Npz::new();
    z.path = label.into();
    z.arrays = m;
    z
}

/// Weights held by an archive.
fn weights_of(z: &Npz) -> Weights {
    Weights::from_map("weights.npz", z.arrays.clone())
}

/// The golden set of `c` (module doc).
///
/// Errors: sizes or settings the generators or the contract reject (named), and random weights
/// that detect or match nothing (raise the gain or the overlap, or lower the threshold).
pub fn export_component(c: Component, a: &GoldenSettings) -> Result<GoldenFiles, OracleError> {
    let none = |why: &str| Err(OracleError::Invalid(why.to_string()));
    let (weights, input, output, w) = match c {
        Component::Superpoint => {
            let (w, h) = (a.width.unwrap_or(160), a.height.unwrap_or(120));
            let gain = a.logit_gain.unwrap_or(1.0);
            let thr = a.detection_threshold.unwrap_or(0.0005);
            let weights = npz_of("weights.npz", gen::superpoint_weights(a.seed, gain));
            let input = gen::superpoint_input(a.seed, w, h)?;
            let config = SuperPointConfig {
                nms_radius: a.nms_radius,
                remove_borders: a.remove_borders,
                detection_threshold: thr,
                max_num_keypoints: a.max_keypoints,
            };
            let output = super::superpoint::run_oracle(
                &weights_of(&weights),
                config,
                &input,
                Precision::F64,
            )?;
            let k = output.get("keypoint_scores")?.len();
            if k == 0 {
                return none("SuperPoint found no keypoint with these random weights; raise --logit-gain or lower --detection-threshold");
            }
            let mut flags = vec![
                format!("--nms-radius {}", a.nms_radius),
                format!("--remove-borders {}", a.remove_borders),
                format!("--detection-threshold {thr}"),
            ];
            if let Some(m) = a.max_keypoints {
                flags.push(format!("--max-keypoints {m}"));
            }
            let w = Written {
                config: json!({"width": w, "height": h, "logit_gain": gain, "detection_threshold": thr,
                    "nms_radius": a.nms_radius, "remove_borders": a.remove_borders, "max_keypoints": a.max_keypoints}),
                flags,
                f32: true,
                stats: json!({"keypoints": k}),
                notes: vec![
                    "Random He-normal weights; convPb scaled by logit_gain so that the 65-way softmax has distinct local maxima.".into(),
                    "float32 runs can pick a different keypoint where two NMS candidates have scores within float32 rounding (not seen on seeds 0, 1, 3, 7 with the defaults).".into(),
                ],
            };
            (Some(weights), input, output, w)
        }
        Component::Xfeat => {
            let (w, h) = (a.width.unwrap_or(96), a.height.unwrap_or(64));
            let gain = a.logit_gain.unwrap_or(2.0);
            let thr = a.detection_threshold.unwrap_or(0.05);
            let weights = npz_of("weights.npz", gen::xfeat_weights(a.seed, gain));
            let input = gen::xfeat_input(a.seed, w, h)?;
            let config = XFeatConfig {
                top_k: a.top_k,
                detection_threshold: thr,
            };
            let output =
                super::xfeat::run_oracle(&weights_of(&weights), config, &input, Precision::F64)?;
            let k = output.get("scores")?.len();
            if k == 0 {
                return none("XFeat found no keypoint with these random weights; raise --logit-gain or lower --detection-threshold");
            }
            let w = Written {
                config: json!({"width": w, "height": h, "logit_gain": gain, "detection_threshold": thr, "top_k": a.top_k}),
                flags: vec![
                    format!("--top-k {}", a.top_k),
                    format!("--detection-threshold {thr}"),
                ],
                f32: true,
                stats: json!({"keypoints": k}),
                notes: vec![
                    "Random He-normal weights, batch norms with random running statistics; keypoint_head.3 scaled by logit_gain so that softmax values exceed the detection threshold.".into(),
                    "num_batches_tracked is stored as int64 0-d arrays, as in a torch state dict.".into(),
                ],
            };
            (Some(weights), input, output, w)
        }
        Component::Lightglue => {
            let shape = gen::GlueShape {
                input_dim: a.input_dim,
                descriptor_dim: a.descriptor_dim,
                layers: a.layers,
                heads: a.heads,
            };
            let size = (640, 480);
            let weights = npz_of("weights.npz", gen::lightglue_weights(shape, a.seed)?);
            let (input, gt) = gen::lightglue_input(
                a.seed,
                a.keypoints0,
                a.keypoints1,
                a.input_dim,
                size,
                a.overlap,
            )?;
            let config = LightGlueConfig {
                input_dim: a.input_dim,
                descriptor_dim: a.descriptor_dim,
                n_layers: a.layers,
                num_heads: a.heads,
                add_scale_ori: false,
                depth_confidence: -1.0,
                width_confidence: -1.0,
                filter_threshold: a.filter_threshold,
            };
            let output = super::lightglue::run_oracle(
                &weights_of(&weights),
                config,
                &input,
                Precision::F64,
            )?;
            let m1 = output.get("matches1")?.to_i64_vec().unwrap_or_default();
            let matches = m1.iter().filter(|&&i| i >= 0).count();
            let correct = m1
                .iter()
                .zip(&gt)
                .filter(|(m, g)| **m >= 0 && *m == *g)
                .count();
            if matches == 0 {
                return none("LightGlue found no match with these random weights and inputs; raise --overlap or lower --filter-threshold");
            }
            let w = Written {
                config: json!({"input_dim": a.input_dim, "descriptor_dim": a.descriptor_dim, "layers": a.layers,
                    "heads": a.heads, "filter_threshold": a.filter_threshold, "keypoints0": a.keypoints0,
                    "keypoints1": a.keypoints1, "overlap": a.overlap, "image_size": [size.0, size.1],
                    "depth_confidence": -1.0, "width_confidence": -1.0}),
                flags: vec![
                    format!("--input-dim {}", a.input_dim),
                    format!("--descriptor-dim {}", a.descriptor_dim),
                    format!("--layers {}", a.layers),
                    format!("--heads {}", a.heads),
                    format!("--filter-threshold {}", a.filter_threshold),
                    "--depth-confidence -1 --width-confidence -1".into(),
                ],
                f32: true,
                stats: json!({"matches": matches, "matches_to_planted_copy": correct,
                    "planted_copies": gt.iter().filter(|&&g| g >= 0).count()}),
                notes: vec![
                    "Image 1's keypoints are a shuffled mix of perturbed copies of image 0's (keypoints + N(0, 1 px), descriptors + a perturbation of norm about 0.1, renormalised) and fresh random points, so that random weights still yield mutual matches.".into(),
                    "Weights include the confidence_thresholds buffer (upstream values) so torch's strict load_state_dict accepts them; early stopping and pruning are off.".into(),
                ],
            };
            (Some(weights), input, output, w)
        }
        Component::D2s => {
            let config = D2sConfig {
                descriptor_dim: a.d2s_dim,
                num_layers: a.d2s_layers,
                num_heads: a.d2s_heads,
            };
            let mut weights = gen::d2s_weights(config, a.seed)?;
            weights.path = "weights.npz".into();
            let input = gen::d2s_input(a.seed, a.d2s_dim, a.d2s_points)?;
            let model = D2s::<f64>::from_weights(&weights_of(&weights), a.d2s_heads)?;
            let output = crate::d2s::oracle::run_oracle(&model, &input)?;
            let loss = output.get("loss_total")?.to_f64_vec();
            let w = Written {
                config: json!({"descriptor_dim": a.d2s_dim, "num_layers": a.d2s_layers, "num_heads": a.d2s_heads,
                    "points": a.d2s_points, "mapping_hidden": crate::d2s::model::MAPPING_HIDDEN}),
                flags: vec![format!("--heads {}", a.d2s_heads)],
                f32: true,
                stats: json!({"loss_total": loss.first().copied().unwrap_or(f64::NAN)}),
                notes: vec![
                    "Weights: torch's default Conv1d initialisation drawn from the seed (attn.proj.* copies of attn.merge, mlp.2.bias = 0, as upstream).".into(),
                    "The regression MLP widths 512-1024-1024-512 are fixed by the architecture, so weights.npz and output.npz (one gradient per parameter) hold about 2 M values each.".into(),
                ],
            };
            (Some(weights), input, output, w)
        }
        Component::Hashgrid => {
            let variant: HashVariant = a.variant.parse()?;
            let config = HashGridConfig {
                variant,
                levels: a.levels,
                min_res: a.min_res,
                max_res: a.max_res,
                log2_table: a.log2_table,
                features: a.features,
            };
            let input = gen::hashgrid_input(&config, a.seed, a.positions)?;
            let output = super::hashgrid::run_oracle(config, &input, Precision::F64)?;
            let levels: Vec<Value> = config
                .levels()
                .iter()
                .map(|l| json!({"scale": l.scale, "resolution": l.resolution, "size": l.size, "dense": l.dense, "offset": l.offset}))
                .collect();
            let w = Written {
                config: json!({"variant": a.variant, "levels": a.levels, "min_res": a.min_res, "max_res": a.max_res,
                    "log2_table": a.log2_table, "features": a.features, "positions": a.positions}),
                flags: vec![
                    format!("--variant {}", a.variant),
                    format!("--levels {}", a.levels),
                    format!("--min-res {}", a.min_res),
                    format!("--max-res {}", a.max_res),
                    format!("--log2-table {}", a.log2_table),
                    format!("--features {}", a.features),
                ],
                f32: true,
                stats: json!({"level_geometry": levels}),
                notes: vec![
                    "The table is part of the input (hash_table, padded layout of L blocks of 2^T rows), so there is no weights.npz.".into(),
                    "Positions keep 1e-3 cell widths away from every level's cell boundaries so that float32 selects the same cells.".into(),
                ],
            };
            (None, input, output, w)
        }
        Component::Render => {
            let input = gen::render_input(a.seed, a.rays, a.samples)?;
            let output = super::render::run_oracle(&input, Precision::F64)?;
            let acc = output.get("accumulation")?.to_f64_vec();
            let lo = acc.iter().copied().fold(f64::INFINITY, f64::min);
            let hi = acc.iter().copied().fold(f64::NEG_INFINITY, f64::max);
            let w = Written {
                config: json!({"rays": a.rays, "samples": a.samples}),
                flags: vec![],
                f32: true,
                stats: json!({"accumulation_min": lo, "accumulation_max": hi}),
                notes: vec!["A third of the densities are zero, the rest log-normal with a per-ray scale 10^U(-2.5, 0.5), so rays range from transparent to saturated.".into()],
            };
            (None, input, output, w)
        }
        Component::Pnp => {
            let camera = super::pnp::parse_camera(&a.camera)?;
            let (f, _, cx, cy) = camera.linear_params();
            let (input, truth) = gen::pnp_input(
                a.seed,
                a.problems,
                a.pnp_points,
                gen::PinholeSpec { f, cx, cy },
                a.outlier_ratio,
                a.noise,
            )?;
            let options = RansacOptions {
                max_reproj_error: a.threshold,
                seed: a.seed,
                ..RansacOptions::default()
            };
            let output = super::pnp::run_oracle(&input, &camera, &options)?;
            let mut per = Vec::new();
            for (i, t) in truth.iter().enumerate() {
                let ni = output
                    .get(&format!("p{i}_num_inliers"))?
                    .to_i64_vec()
                    .unwrap_or_default();
                let r = output.get(&format!("p{i}_R"))?.to_f64_vec();
                let tr = output.get(&format!("p{i}_t"))?.to_f64_vec();
                let rt: Vec<f64> = (0..9).map(|k| t.rotation[(k / 3, k % 3)]).collect();
                let dr = r
                    .iter()
                    .zip(&rt)
                    .map(|(x, y)| (x - y).abs())
                    .fold(0.0, f64::max);
                let dt = tr
                    .iter()
                    .zip(t.translation.iter())
                    .map(|(x, y)| (x - y).abs())
                    .fold(0.0, f64::max);
                per.push(
                    json!({"problem": i, "num_inliers": ni.first(), "true_R": rt,
                    "true_t": [t.translation.x, t.translation.y, t.translation.z],
                    "max_abs_error_R": dr, "max_abs_error_t": dt}),
                );
            }
            let w = Written {
                config: json!({"problems": a.problems, "points": a.pnp_points, "outlier_ratio": a.outlier_ratio,
                    "noise_px": a.noise, "camera": a.camera, "threshold": a.threshold, "ransac_seed": a.seed}),
                flags: vec![
                    format!("--camera {}", a.camera),
                    format!("--threshold {}", a.threshold),
                    format!("--seed {}", a.seed),
                ],
                f32: false,
                stats: json!({"problems": per}),
                notes: vec![
                    "output.npz is the entry point's npz form (an --output ending in .npz); with a .json output it writes the same results plus timings as JSON.".into(),
                    "RANSAC is seeded (--seed), so iteration counts and inlier masks are reproducible; another RANSAC implementation should match R and t within the tolerance, not necessarily the counts.".into(),
                ],
            };
            (None, input, output, w)
        }
        Component::Poses => {
            let input = gen::poses_input(a.seed, a.train_poses)?;
            let convention = PoseConvention::Paper(SynthesisOptions {
                k: a.k,
                n: a.n,
                space: a.space,
                dedup: a.dedup,
            });
            let output = super::poses::run_oracle(&input, &convention, Precision::F64)?;
            let m = output.get("delta")?.len();
            let space = match a.space {
                InterpolationSpace::Extrinsic => "extrinsic",
                InterpolationSpace::Center => "center",
            };
            let mut flags = vec![
                format!("--k {}", a.k),
                format!("--n {}", a.n),
                format!("--space {space}"),
            ];
            if a.dedup {
                flags.push("--dedup".into());
            }
            let w = Written {
                config: json!({"train_poses": a.train_poses, "k": a.k, "n": a.n, "dedup": a.dedup, "space": space}),
                flags,
                f32: true,
                stats: json!({"synthesised_poses": m}),
                notes: vec!["Training poses follow a random walk (centre steps of 0.3 per axis, rotation steps of about 0.2 rad).".into()],
            };
            (None, input, output, w)
        }
    };
    let manifest = manifest(c, a.seed, weights.as_ref(), &input, &output, &w);
    Ok(GoldenFiles {
        weights,
        input,
        output,
        manifest,
    })
}

/// `{name: {shape, dtype, description}}` of an archive; `descs` are `(name, "input ..." /
/// "output ...")` pairs of [`gen::array_descriptions`], `kind` selects one side.
fn describe(z: &Npz, descs: &[(&str, &str)], kind: &str) -> Value {
    let prefix = format!("{kind} ");
    let mut m = Map::new();
    for (name, a) in &z.arrays {
        // p12_points2D -> p{i}_points2D; grad.mapping.0.weight -> grad.<param>
        let generic = match name.strip_prefix('p').and_then(|r| r.split_once('_')) {
            Some((num, rest)) if !num.is_empty() && num.bytes().all(|b| b.is_ascii_digit()) => {
                format!("p{{i}}_{rest}")
            }
            _ if name.starts_with("grad.") => "grad.<param>".to_string(),
            _ => name.clone(),
        };
        let desc = descs
            .iter()
            .find(|(n, d)| *n == generic && d.starts_with(&prefix))
            .map(|(_, d)| d[prefix.len()..].to_string());
        m.insert(
            name.clone(),
            json!({"shape": a.shape, "dtype": a.data.dtype_name(), "description": desc}),
        );
    }
    Value::Object(m)
}

fn tol_json(t: Option<Tolerance>) -> Value {
    match t {
        Some(t) => json!({"rtol": t.rtol, "atol": t.atol}),
        None => Value::Null,
    }
}

fn manifest(
    c: Component,
    seed: u64,
    weights: Option<&Npz>,
    input: &Npz,
    output: &Npz,
    w: &Written,
) -> Value {
    let name = c.name();
    let descs = gen::array_descriptions(name);
    let (t64, t32) = gen::tolerances(name);
    let mut cmd = format!("descsynth oracle {name}");
    if weights.is_some() {
        cmd.push_str(" --weights weights.npz");
    }
    cmd.push_str(" --input input.npz --output actual.npz");
    for f in &w.flags {
        cmd.push(' ');
        cmd.push_str(f);
    }
    let compare = |t: Tolerance, actual: &str| {
        format!(
            "descsynth oracle compare --expected output.npz --actual {actual} --rtol {:e} --atol {:e}",
            t.rtol, t.atol
        )
    };
    let cmd32 = w.f32.then(|| {
        cmd.replace(
            "--output actual.npz",
            "--output actual_f32.npz --precision f32",
        )
    });
    let weights_json = match weights {
        Some(z) => json!({"file": "weights.npz", "tensors": z.arrays.len(),
            "values": z.arrays.values().map(|a| a.len()).sum::<usize>(),
            "names": "upstream state-dict names; torch: model.load_state_dict({k: torch.from_numpy(v) for k, v in np.load('weights.npz').items()})"}),
        None => Value::Null,
    };
    json!({
        "schema": "descsynth-golden/1",
        "component": name,
        "seed": seed,
        "crate_version": env!("CARGO_PKG_VERSION"),
        "precision": "f64",
        "config": w.config,
        "files": {"weights": if weights.is_some() { json!("weights.npz") } else { Value::Null },
                  "input": "input.npz", "output": "output.npz", "manifest": "manifest.json"},
        "command": cmd,
        "command_f32": cmd32,
        "compare": compare(t64, "actual.npz"),
        "compare_f32": t32.map(|t| compare(t, "actual_f32.npz")),
        "working_directory": "run the commands in this directory",
        "tolerances": {"f64": tol_json(Some(t64)), "f32": tol_json(t32),
                       "rule": "|actual - expected| <= atol + rtol |expected|; integer and bool arrays exactly"},
        "weights": weights_json,
        "inputs": describe(input, &descs, "input"),
        "outputs": describe(output, &descs, "output"),
        "stats": w.stats,
        "notes": w.notes,
    })
}
