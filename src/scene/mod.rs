//! The embedded default scene: a procedural textured room ray-traced by the crate, deterministic from
//! a seed, written in the 7-Scenes layout so that [`crate::dataset::sevenscenes::open_7scenes`] reads it.

pub mod path;
pub mod room;
pub mod texture;

pub use path::{look_at, synthesis_test_path, test_path, training_path};
pub use room::{Aabb, Hit, Room};

use crate::dataset::sevenscenes::{default_colour_camera, write_intrinsics_file};
use crate::dataset::{write_pose_txt, DatasetError};
use crate::geometry::camera::Camera;
use crate::io::image::{write_depth_png_mm, write_rgb, DepthMap, ImageError};
use std::path::{Path, PathBuf};

/// Errors of scene generation.
#[derive(Debug, thiserror::Error)]
pub enum SceneError {
    #[error("invalid scene options: {0}")]
    Options(String),
    #[error(transparent)]
    Image(#[from] ImageError),
    #[error(transparent)]
    Dataset(#[from] DatasetError),
    #[error("{path}: {cause}")]
    Io {
        path: PathBuf,
        cause: std::io::Error,
    },
}

/// Options of [`generate`].
#[derive(Clone, Debug, PartialEq)]
pub struct GenerateOptions {
    pub seed: u64,
    pub train_frames: usize,
    pub test_frames: usize,
    /// Frames of the synthesis test path (`seq-03`, halfway between consecutive training poses;
    /// [`synthesis_test_path`]); 0 writes none. Not part of `TestSplit.txt`: it is the NeRF's
    /// held-out split (docs/components/nerf.md), not a localisation test sequence.
    pub synthesis_frames: usize,
    pub width: usize,
    pub height: usize,
}

impl Default for GenerateOptions {
    fn default() -> Self {
        GenerateOptions {
            seed: 0,
            train_frames: 60,
            test_frames: 20,
            synthesis_frames: 0,
            width: 640,
            height: 480,
        }
    }
}

/// The camera of generated scenes: 7-Scenes' colour camera (f = 525, c = (320, 240) at 640x480)
/// scaled to `width x height` (half-pixel consistent, [`Camera::scaled`]).
pub fn scene_camera(width: usize, height: usize) -> Result<Camera, SceneError> {
    if width < 8 || height < 8 || width > 8192 || height > 8192 {
        return Err(SceneError::Options(format!(
            "image size {width}x{height} outside 8..8192"
        )));
    }
    Ok(default_colour_camera().scaled(width, height))
}

/// Writes the room of `opts.seed` in the 7-Scenes layout under `out`: `seq-01` (training scan,
/// `train_frames`), `seq-02` (test path, `test_frames`), `seq-03` when `synthesis_frames > 0`
/// (synthesis test path), each frame `frame-XXXXXX.color.png`,
/// `.depth.png` (mm) and `.pose.txt` (world-from-camera); `TrainSplit.txt` (`sequence1`),
/// `TestSplit.txt` (`sequence2`) and `intrinsics.txt`. Shows a progress bar; returns the camera.
pub fn generate(out: &Path, opts: &GenerateOptions) -> Result<Camera, SceneError> {
    if opts.train_frames == 0 {
        return Err(SceneError::Options(
            "train_frames must be at least 1".into(),
        ));
    }
    let camera = scene_camera(opts.width, opts.height)?;
    let room = Room::new(opts.seed);
    let train = training_path(&room, opts.train_frames);
    let test = test_path(&room, opts.test_frames, opts.train_frames);
    let synth = synthesis_test_path(&room, opts.synthesis_frames, opts.train_frames);
    let io = |path: &Path| {
        let path = path.to_path_buf();
        move |cause| SceneError::Io { path, cause }
    };
    std::fs::create_dir_all(out).map_err(io(out))?;
    write_intrinsics_file(&out.join("intrinsics.txt"), &camera)?;
    crate::util::atomic::write_atomic(&out.join("TrainSplit.txt"), b"sequence1\n")
        .map_err(io(out))?;
    crate::util::atomic::write_atomic(&out.join("TestSplit.txt"), b"sequence2\n")
        .map_err(io(out))?;
    let bar =
        crate::util::progress::bar((train.len() + test.len() + synth.len()) as u64, "rendering");
    for (seq, poses) in [("seq-01", &train), ("seq-02", &test), ("seq-03", &synth)] {
        if poses.is_empty() && seq == "seq-03" {
            continue;
        }
        let dir = out.join(seq);
        std::fs::create_dir_all(&dir).map_err(io(&dir))?;
        for (i, pose) in poses.iter().enumerate() {
            let (img, depth) = room.render(&camera, pose);
            let stem = dir.join(format!("frame-{i:06}"));
            write_rgb(&stem.with_extension("color.png"), &img)?;
            let d = DepthMap::new(camera.width, camera.height, depth)?;
            write_depth_png_mm(&stem.with_extension("depth.png"), &d)?;
            write_pose_txt(&stem.with_extension("pose.txt"), &pose.inverse())?;
            bar.inc(1);
        }
    }
    bar.finish_and_clear();
    Ok(camera)
}
