//! `descsynth oracle export --component C|all --seed S --out DIR [component flags]`: golden files
//! for checking another implementation without this crate (docs/ORACLE.md, "Golden files").
//!
//! For each component it writes into `DIR/<component>/` the golden set of
//! `descsynth::oracle::golden::export_component`: `weights.npz` (SuperPoint, XFeat, LightGlue,
//! D2S), `input.npz`, `output.npz` (what `descsynth oracle <component>` writes for them in
//! float64) and `manifest.json`.
//!
//! Everything is a function of the flags: the same flags give byte-identical files.

use anyhow::Context;
use descsynth::oracle::golden::{self, export_component, GoldenSettings};
use std::path::PathBuf;

/// The values `--component` accepts: every component's name and `all`.
fn component_values() -> clap::builder::PossibleValuesParser {
    let names = golden::Component::ALL.iter().map(|c| c.name());
    clap::builder::PossibleValuesParser::new(names.chain(["all"]))
}

/// Arguments of `descsynth oracle export`.
#[derive(clap::Args, Debug, Clone)]
pub struct Args {
    /// Which component's golden files to write (`all`: every component).
    #[arg(long, value_parser = component_values())]
    pub component: String,
    /// Seed of the random weights and inputs.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Output directory (DIR/<component>/ is created).
    #[arg(long)]
    pub out: PathBuf,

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
    pub space: super::poses::Space,
}

impl Args {
    /// The library's settings of these flags.
    fn settings(&self) -> GoldenSettings {
        GoldenSettings {
            seed: self.seed,
            width: self.width,
            height: self.height,
            logit_gain: self.logit_gain,
            detection_threshold: self.detection_threshold,
            nms_radius: self.nms_radius,
            remove_borders: self.remove_borders,
            max_keypoints: self.max_keypoints,
            top_k: self.top_k,
            keypoints0: self.keypoints0,
            keypoints1: self.keypoints1,
            overlap: self.overlap,
            input_dim: self.input_dim,
            descriptor_dim: self.descriptor_dim,
            layers: self.layers,
            heads: self.heads,
            filter_threshold: self.filter_threshold,
            d2s_dim: self.d2s_dim,
            d2s_layers: self.d2s_layers,
            d2s_heads: self.d2s_heads,
            d2s_points: self.d2s_points,
            variant: self.variant.clone(),
            levels: self.levels,
            min_res: self.min_res,
            max_res: self.max_res,
            log2_table: self.log2_table,
            features: self.features,
            positions: self.positions,
            rays: self.rays,
            samples: self.samples,
            problems: self.problems,
            pnp_points: self.pnp_points,
            outlier_ratio: self.outlier_ratio,
            noise: self.noise,
            camera: self.camera.clone(),
            threshold: self.threshold,
            train_poses: self.train_poses,
            k: self.k,
            n: self.n,
            dedup: self.dedup,
            space: self.space.into(),
        }
    }
}

/// Runs `descsynth oracle export`.
pub fn run(args: Args) -> anyhow::Result<()> {
    let settings = args.settings();
    for c in golden::Component::select(&args.component)? {
        let dir = args.out.join(c.name());
        std::fs::create_dir_all(&dir).with_context(|| format!("creating {}", dir.display()))?;
        let files = export_component(c, &settings)
            .with_context(|| format!("exporting golden files of {}", c.name()))?;
        let weights = dir.join("weights.npz");
        match &files.weights {
            Some(w) => w.write(&weights)?,
            // a previous run's weights would mislead for components without weights
            None if weights.exists() => std::fs::remove_file(&weights)
                .with_context(|| format!("removing {}", weights.display()))?,
            None => {}
        }
        files.input.write(&dir.join("input.npz"))?;
        files.output.write(&dir.join("output.npz"))?;
        let text = serde_json::to_string_pretty(&files.manifest)? + "\n";
        let path = dir.join("manifest.json");
        descsynth::util::atomic::write_atomic(&path, text.as_bytes())
            .with_context(|| format!("writing {}", path.display()))?;
        descsynth::util::progress::status(&format!(
            "oracle export: {} -> {}",
            c.name(),
            dir.display()
        ));
    }
    Ok(())
}
