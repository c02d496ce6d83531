//! `descsynth features extract` and `descsynth features match`: keypoints of one image, matches of two
//! keypoint files.
//!
//! Keypoint file (`.npz`): `keypoints` (Kx2, x then y, pixels), `scores` (K), `descriptors` (KxD),
//! `image_size` (2: width, height). Match file: `matches0` (M, int64, -1 = none), `matches1` (N),
//! `matching_scores0` (M), `matching_scores1` (N), `matches` (Sx2 int64 pairs), `scores` (S).

use anyhow::{bail, Context};
use descsynth::features::lightglue::{LightGlue, LightGlueConfig};
use descsynth::features::superpoint::{SuperPoint, SuperPointConfig};
use descsynth::features::xfeat::{XFeat, XFeatConfig};
use descsynth::features::{
    Extractor, KeypointSet, Matcher, XFEAT_LIGHTERGLUE_WEIGHTS, XFEAT_WEIGHTS,
};
use descsynth::io::npz::{NdArray, Npz};
use descsynth::Real;
use ndarray::{Array1, Array2};
use std::path::{Path, PathBuf};

/// Subcommands of `descsynth features`.
#[derive(clap::Subcommand, Debug)]
pub enum Cmd {
    /// Detect and describe keypoints in an image.
    Extract(ExtractArgs),
    /// Match two keypoint files with LighterGlue or LightGlue.
    Match(MatchArgs),
}

/// Arguments of `descsynth features extract`.
#[derive(clap::Args, Debug)]
pub struct ExtractArgs {
    /// Input image (PNG or JPEG).
    #[arg(long)]
    pub image: PathBuf,
    /// Output keypoint file (.npz).
    #[arg(long)]
    pub out: PathBuf,
    /// Extractor.
    #[arg(long, default_value = "xfeat", value_parser = ["xfeat", "superpoint"])]
    pub features: String,
    /// Weight file (default: the shipped XFeat weights; required for SuperPoint).
    #[arg(long)]
    pub weights: Option<PathBuf>,
    /// Keep at most this many keypoints (XFeat default 4096; SuperPoint default all).
    #[arg(long)]
    pub max_keypoints: Option<usize>,
    /// Arithmetic precision.
    #[arg(long, default_value = "f32", value_parser = ["f32", "f64"])]
    pub precision: String,
}

/// Arguments of `descsynth features match`.
#[derive(clap::Args, Debug)]
pub struct MatchArgs {
    /// Keypoint file of image A (set 0).
    #[arg(long)]
    pub a: PathBuf,
    /// Keypoint file of image B (set 1).
    #[arg(long)]
    pub b: PathBuf,
    /// Output match file (.npz).
    #[arg(long)]
    pub out: PathBuf,
    /// Matcher: XFeat's LighterGlue (shipped weights) or SuperPoint-LightGlue (--weights).
    #[arg(long, default_value = "lighterglue", value_parser = ["lighterglue", "lightglue"])]
    pub matcher: String,
    /// Weight file (default for lighterglue: the shipped weights; required for lightglue).
    #[arg(long)]
    pub weights: Option<PathBuf>,
    /// Match threshold.
    #[arg(long, default_value_t = 0.1)]
    pub filter_threshold: f64,
    /// Arithmetic precision.
    #[arg(long, default_value = "f32", value_parser = ["f32", "f64"])]
    pub precision: String,
}

/// Runs `descsynth features`.
pub fn run(cmd: Cmd) -> anyhow::Result<()> {
    match cmd {
        Cmd::Extract(a) => {
            if a.precision == "f64" {
                extract::<f64>(&a)
            } else {
                extract::<f32>(&a)
            }
        }
        Cmd::Match(a) => {
            if a.precision == "f64" {
                match_files::<f64>(&a)
            } else {
                match_files::<f32>(&a)
            }
        }
    }
}

fn extract<T: Real>(a: &ExtractArgs) -> anyhow::Result<()> {
    let image = descsynth::io::image::read_rgb(&a.image)?;
    let extractor: Box<dyn Extractor<T>> = if a.features == "superpoint" {
        let Some(w) = &a.weights else {
            bail!("--features superpoint needs --weights (superpoint_v1.pth or a converted file)");
        };
        let config = SuperPointConfig {
            max_num_keypoints: a.max_keypoints,
            ..SuperPointConfig::default()
        };
        Box::new(SuperPoint::<T>::load(w, config)?)
    } else {
        let w = a
            .weights
            .clone()
            .unwrap_or_else(|| PathBuf::from(XFEAT_WEIGHTS));
        let mut config = XFeatConfig::default();
        if let Some(k) = a.max_keypoints {
            config.top_k = k;
        }
        Box::new(XFeat::<T>::load(&w, config)?)
    };
    let set = extractor
        .extract(&image)
        .with_context(|| format!("extracting {} keypoints", extractor.name()))?;
    write_keypoints(&set, &a.out)?;
    descsynth::util::progress::status(&format!(
        "{}: {} keypoints -> {}",
        a.image.display(),
        set.len(),
        a.out.display()
    ));
    Ok(())
}

/// Writes a keypoint set in the file layout of this command.
pub fn write_keypoints<T: Real>(set: &KeypointSet<T>, path: &Path) -> anyhow::Result<()> {
    let f = |v: &mut dyn Iterator<Item = &T>| v.map(|x| x.to_f64_lossless()).collect::<Vec<_>>();
    let (k, d) = (set.len(), set.dim());
    let mut z = Npz::new();
    z.insert(
        "keypoints",
        NdArray::f64(&[k, 2], f(&mut set.keypoints.iter())),
    );
    z.insert("scores", NdArray::f64(&[k], f(&mut set.scores.iter())));
    z.insert(
        "descriptors",
        NdArray::f64(&[k, d], f(&mut set.descriptors.iter())),
    );
    z.insert(
        "image_size",
        NdArray::f64(&[2], vec![set.image_size.0 as f64, set.image_size.1 as f64]),
    );
    z.write(path)?;
    Ok(())
}

/// Reads a keypoint file (`keypoints`, `descriptors`, `image_size`, optional `scores`).
pub fn read_keypoints<T: Real>(path: &Path) -> anyhow::Result<KeypointSet<T>> {
    let z = Npz::read(path)?;
    let (kp, ks) = z.get_f64("keypoints", &[None, Some(2)])?;
    let (desc, ds) = z.get_f64("descriptors", &[Some(ks[0]), None])?;
    let (size, _) = z.get_f64("image_size", &[Some(2)])?;
    if size
        .iter()
        .any(|&s| !(s.is_finite() && s >= 1.0 && s.fract() == 0.0))
    {
        bail!(
            "{}: image_size must be two positive integers, got {size:?}",
            path.display()
        );
    }
    let scores = match z.arrays.contains_key("scores") {
        true => z.get_f64("scores", &[Some(ks[0])])?.0,
        false => vec![1.0; ks[0]],
    };
    let t = |v: Vec<f64>| v.into_iter().map(T::of).collect::<Vec<T>>();
    Ok(KeypointSet {
        image_size: (size[0] as usize, size[1] as usize),
        keypoints: Array2::from_shape_vec((ks[0], 2), t(kp))?,
        scores: Array1::from(t(scores)),
        descriptors: Array2::from_shape_vec((ds[0], ds[1]), t(desc))?,
    })
}

fn match_files<T: Real>(a: &MatchArgs) -> anyhow::Result<()> {
    let set0 = read_keypoints::<T>(&a.a)?;
    let set1 = read_keypoints::<T>(&a.b)?;
    let (config, weights) = if a.matcher == "lightglue" {
        let Some(w) = &a.weights else {
            bail!("--matcher lightglue needs --weights (superpoint_lightglue.pth or a converted file)");
        };
        (LightGlueConfig::superpoint(), w.clone())
    } else {
        let w = a
            .weights
            .clone()
            .unwrap_or_else(|| PathBuf::from(XFEAT_LIGHTERGLUE_WEIGHTS));
        (LightGlueConfig::lighterglue(), w)
    };
    let config = LightGlueConfig {
        filter_threshold: a.filter_threshold,
        ..config
    };
    let net = LightGlue::<T>::from_file(config, &weights)
        .with_context(|| format!("loading {} weights {}", a.matcher, weights.display()))?;
    let m = net.match_pair(&set0, &set1)?;
    let pairs = m.pairs();
    let f = |v: &[T]| v.iter().map(|x| x.to_f64_lossless()).collect::<Vec<_>>();
    let mut z = Npz::new();
    z.insert(
        "matches0",
        NdArray::i64(&[m.matches0.len()], m.matches0.clone()),
    );
    z.insert(
        "matches1",
        NdArray::i64(&[m.matches1.len()], m.matches1.clone()),
    );
    z.insert(
        "matching_scores0",
        NdArray::f64(&[m.scores0.len()], f(&m.scores0)),
    );
    z.insert(
        "matching_scores1",
        NdArray::f64(&[m.scores1.len()], f(&m.scores1)),
    );
    let flat: Vec<i64> = pairs
        .iter()
        .flat_map(|p| [p.0 as i64, p.1 as i64])
        .collect();
    z.insert("matches", NdArray::i64(&[pairs.len(), 2], flat));
    let sc: Vec<f64> = pairs.iter().map(|p| p.2.to_f64_lossless()).collect();
    z.insert("scores", NdArray::f64(&[pairs.len()], sc));
    z.write(&a.out)?;
    descsynth::util::progress::status(&format!(
        "{} matches ({} x {} keypoints) -> {}",
        pairs.len(),
        set0.len(),
        set1.len(),
        a.out.display()
    ));
    Ok(())
}
