//! Datasets: the 7-Scenes and 12-Scenes layouts as a list of posed [`Frame`]s, colour and depth loading
//! with depth registered to the colour camera, scene coordinates per pixel (world xyz from depth +
//! intrinsics + pose), and the uniform subsampling of training frames.
//!
//! Every loader converts at the edge to the conventions of docs/CONVENTIONS.md: poses of the **colour**
//! camera as [`WorldFromCam`], pixel centres at integer coordinates, depth in metres (NaN = none).

pub mod pseudo_gt;
pub mod registration;
pub mod sevenscenes;
pub mod subsample;
pub mod twelvescenes;

use crate::geometry::camera::Camera;
use crate::geometry::pose::WorldFromCam;
use crate::io::image::{read_depth_png_mm, read_rgb, DepthMap, ImageError};
use image::RgbImage;
use nalgebra::{Matrix3, Matrix4, Vector2, Vector3};
use std::path::{Path, PathBuf};

pub use registration::{register_depth, scene_coordinates, DepthFromColour};

/// Errors of dataset loading; each names the file (and line where there is one).
#[derive(Debug, thiserror::Error)]
pub enum DatasetError {
    #[error("{path}: {cause}")]
    Io {
        path: PathBuf,
        cause: std::io::Error,
    },
    #[error("{path}: {why}")]
    Format { path: PathBuf, why: String },
    #[error(transparent)]
    Image(#[from] ImageError),
    #[error("{0}")]
    Geometry(#[from] crate::geometry::GeometryError),
    #[error("{root}: no frames found ({why})")]
    Empty { root: PathBuf, why: String },
    #[error("frame index {index} out of range (dataset has {len} frames)")]
    Index { index: usize, len: usize },
    #[error("frame {name}: has no depth image")]
    NoDepth { name: String },
    /// A frame list names a frame the dataset does not hold.
    #[error("frame '{name}' is not in the dataset at {root} (names look like seq-01/frame-000000.color.png; the .color.* suffix may be left out)")]
    UnknownFrame { name: String, root: PathBuf },
}

pub(crate) fn io_err(path: &Path) -> impl FnOnce(std::io::Error) -> DatasetError + '_ {
    move |cause| DatasetError::Io {
        path: path.to_path_buf(),
        cause,
    }
}

/// One posed frame of a dataset.
#[derive(Clone, Debug, PartialEq)]
pub struct Frame {
    /// Name relative to the dataset root, e.g. `seq-01/frame-000000.color.png` (as in hloc pose lists).
    pub name: String,
    /// Sequence folder, e.g. `seq-01` (`data` for 12-Scenes).
    pub sequence: String,
    /// Colour image file.
    pub colour_path: PathBuf,
    /// Depth image file (16-bit PNG, mm), if present.
    pub depth_path: Option<PathBuf>,
    /// Pose of the colour camera, world-from-camera.
    pub pose: WorldFromCam<f64>,
    /// The colour camera.
    pub camera: Camera,
}

impl Frame {
    /// The frame number written in the file name (`seq-01/frame-000400.color.png` -> 400): the
    /// digits after the last `frame-` of the name, or `None` when there are none. Frame numbers are
    /// what papers and the 7-Scenes README speak of ("frames 0-399"); they differ from the index in
    /// [`Dataset::frames`] when a copy holds only some frames (e.g. every second one).
    pub fn number(&self) -> Option<usize> {
        let file = self.name.rsplit('/').next().unwrap_or(&self.name);
        let rest = &file[file.rfind("frame-")? + "frame-".len()..];
        let digits: String = rest.chars().take_while(|c| c.is_ascii_digit()).collect();
        digits.parse().ok()
    }
}

/// A loaded dataset: frames sorted by sequence then frame number, the colour and depth cameras, and
/// the depth-from-colour transform used to register depth to colour.
#[derive(Clone, Debug)]
pub struct Dataset {
    pub root: PathBuf,
    pub frames: Vec<Frame>,
    pub colour_camera: Camera,
    pub depth_camera: Camera,
    pub depth_from_colour: DepthFromColour,
    /// Millimetres per depth unit of the depth PNGs is fixed at 1 (both layouts store mm); kept
    /// here as the divisor applied to raw values (1000 = mm to m).
    pub depth_scale: f64,
}

impl Dataset {
    /// The frames in order.
    pub fn frames(&self) -> &[Frame] {
        &self.frames
    }

    /// Number of frames.
    pub fn len(&self) -> usize {
        self.frames.len()
    }

    /// Whether there are no frames (never true for a successfully opened dataset).
    pub fn is_empty(&self) -> bool {
        self.frames.is_empty()
    }

    /// Frame `index`, or an error.
    pub fn frame(&self, index: usize) -> Result<&Frame, DatasetError> {
        self.frames.get(index).ok_or(DatasetError::Index {
            index,
            len: self.frames.len(),
        })
    }

    /// Index of the frame called `name`.
    pub fn index_of(&self, name: &str) -> Option<usize> {
        self.frames.iter().position(|f| f.name == name)
    }

    /// Index of the frame a list names, accepting what frame lists hold: the exact name
    /// (`seq-01/frame-000000.color.png`, as hloc writes them), the name with another colour
    /// extension (`.color.jpg` for `.color.png`), without the `.color.*` suffix
    /// (`seq-01/frame-000000`), or with a leading `./`. An error naming the frame otherwise.
    pub fn resolve(&self, name: &str) -> Result<usize, DatasetError> {
        if let Some(i) = self.index_of(name) {
            return Ok(i);
        }
        let want = frame_key(name);
        self.frames
            .iter()
            .position(|f| frame_stem(&f.name) == want)
            .ok_or_else(|| DatasetError::UnknownFrame {
                name: name.to_string(),
                root: self.root.clone(),
            })
    }

    /// The colour image of frame `index` (checked against the colour camera's size).
    pub fn load_colour(&self, index: usize) -> Result<RgbImage, DatasetError> {
        let f = self.frame(index)?;
        let img = read_rgb(&f.colour_path)?;
        if img.width() as usize != f.camera.width || img.height() as usize != f.camera.height {
            return Err(DatasetError::Format {
                path: f.colour_path.clone(),
                why: format!(
                    "image is {}x{}, camera says {}x{}",
                    img.width(),
                    img.height(),
                    f.camera.width,
                    f.camera.height
                ),
            });
        }
        Ok(img)
    }

    /// The raw depth map of frame `index` in metres, in the depth camera (not registered).
    pub fn load_raw_depth(&self, index: usize) -> Result<DepthMap, DatasetError> {
        let f = self.frame(index)?;
        let path = f.depth_path.as_ref().ok_or_else(|| DatasetError::NoDepth {
            name: f.name.clone(),
        })?;
        let mut d = read_depth_png_mm(path)?;
        if d.width() != self.depth_camera.width || d.height() != self.depth_camera.height {
            return Err(DatasetError::Format {
                path: path.clone(),
                why: format!(
                    "depth is {}x{}, depth camera says {}x{}",
                    d.width(),
                    d.height(),
                    self.depth_camera.width,
                    self.depth_camera.height
                ),
            });
        }
        if self.depth_scale != 1000.0 {
            let s = (1000.0 / self.depth_scale) as f32;
            d.metres_mut().iter_mut().for_each(|v| *v *= s);
        }
        Ok(d)
    }

    /// The depth map of frame `index` in metres registered to the colour camera (z in the colour
    /// camera frame per colour pixel, NaN where no depth pixel lands); see [`register_depth`].
    pub fn load_depth(&self, index: usize) -> Result<DepthMap, DatasetError> {
        let raw = self.load_raw_depth(index)?;
        let f = self.frame(index)?;
        Ok(register_depth(
            &raw,
            &self.depth_camera,
            &f.camera,
            &self.depth_from_colour,
        )?)
    }

    /// World coordinates of every colour pixel of frame `index` (row-major, NaN where no depth), from
    /// the registered depth, the colour intrinsics and the colour pose; see [`scene_coordinates`].
    pub fn scene_coordinates(&self, index: usize) -> Result<Vec<Vector3<f64>>, DatasetError> {
        let d = self.load_depth(index)?;
        let f = self.frame(index)?;
        Ok(scene_coordinates(&d, &f.camera, &f.pose)?)
    }

    /// Replaces every frame's pose by the one a pose file gives (visloc / hloc format, colour
    /// camera, camera-from-world: e.g. the SfM pseudo ground truth of Brachmann et al. 2021),
    /// mapped into this dataset's world frame and scale by the similarity that fits the file's
    /// camera centres to the dataset's own ([`pseudo_gt::fit_similarity`]; see
    /// [`pseudo_gt`] for why). Names match as in [`Dataset::resolve`]. Errors, leaving the poses
    /// unchanged: an unreadable file, a frame of the dataset without a pose in it, or centres from
    /// which no similarity follows (fewer than 3, collinear).
    pub fn use_pose_file(&mut self, path: &Path) -> Result<pseudo_gt::PoseFileFit, DatasetError> {
        let entries =
            crate::io::poselist::read_pose_list(path).map_err(|e| DatasetError::Format {
                path: path.to_path_buf(),
                why: e.to_string(),
            })?;
        let by_stem: std::collections::HashMap<&str, &crate::io::poselist::PoseEntry> =
            entries.iter().map(|e| (frame_key(&e.name), e)).collect();
        let mut file_poses = Vec::with_capacity(self.frames.len());
        for f in &self.frames {
            let e = by_stem
                .get(frame_key(&f.name))
                .ok_or_else(|| DatasetError::Format {
                    path: path.to_path_buf(),
                    why: format!("no pose for frame {} of the dataset", f.name),
                })?;
            file_poses.push(e.pose.inverse());
        }
        let src: Vec<Vector3<f64>> = file_poses.iter().map(|p| p.translation).collect();
        let dst: Vec<Vector3<f64>> = self.frames.iter().map(|f| f.pose.translation).collect();
        let sim = pseudo_gt::fit_similarity(&src, &dst).ok_or_else(|| DatasetError::Format {
            path: path.to_path_buf(),
            why: format!(
                "no similarity maps its camera centres onto the dataset's ({} frames; at least 3 not on one line are needed)",
                src.len()
            ),
        })?;
        let mut residuals = Vec::with_capacity(self.frames.len());
        for (f, p) in self.frames.iter_mut().zip(&file_poses) {
            let centre = sim.apply(&p.translation);
            residuals.push((centre - f.pose.translation).norm());
            f.pose = WorldFromCam::new(sim.rotation * p.rotation, centre);
        }
        residuals.sort_by(f64::total_cmp);
        Ok(pseudo_gt::PoseFileFit {
            frames: residuals.len(),
            scale: sim.scale,
            centre_residual_median_m: residuals[residuals.len() / 2],
            centre_residual_max_m: residuals[residuals.len() - 1],
        })
    }

    /// Names of the frames of each sequence, in order (for [`subsample::uniform_subsample`]).
    pub fn sequences(&self) -> Vec<(String, Vec<String>)> {
        let mut out: Vec<(String, Vec<String>)> = Vec::new();
        for f in &self.frames {
            match out.last_mut() {
                Some((s, v)) if *s == f.sequence => v.push(f.name.clone()),
                _ => out.push((f.sequence.clone(), vec![f.name.clone()])),
            }
        }
        out
    }
}

/// What two names of one frame share ([`Dataset::resolve`]): the name without a leading `./` and
/// without its `.color.*` suffix.
fn frame_key(name: &str) -> &str {
    frame_stem(name.strip_prefix("./").unwrap_or(name))
}

/// A frame name without its `.color.png` / `.color.jpg` suffix.
fn frame_stem(name: &str) -> &str {
    name.strip_suffix(".color.png")
        .or_else(|| name.strip_suffix(".color.jpg"))
        .unwrap_or(name)
}

/// The nearest rotation to `m` (Frobenius norm): U V^T from the SVD, with the sign fixed so that the
/// determinant is +1. Pose files store rotations with ~1e-5 non-orthogonality.
pub fn nearest_rotation(m: &Matrix3<f64>) -> Matrix3<f64> {
    let svd = m.svd(true, true);
    match (svd.u, svd.v_t) {
        (Some(u), Some(vt)) => {
            let mut r = u * vt;
            if r.determinant() < 0.0 {
                let mut u2 = u;
                u2.column_mut(2).neg_mut();
                r = u2 * vt;
            }
            r
        }
        _ => *m,
    }
}

/// Reads a 4x4 world-from-camera pose file (16 numbers, row-major, white space separated), as
/// 7-Scenes and 12-Scenes store them. Non-finite values, a last row other than (0 0 0 1) or a block
/// that is not a rotation within 1e-2 are errors; the rotation is projected to the nearest rotation.
pub fn read_pose_txt(path: &Path) -> Result<WorldFromCam<f64>, DatasetError> {
    let text = std::fs::read_to_string(path).map_err(io_err(path))?;
    parse_pose_txt(&text, path)
}

/// The white-space separated numbers of `text`, the file at `path`; a word that is not a number is
/// a [`DatasetError::Format`].
pub(crate) fn parse_numbers(text: &str, path: &Path) -> Result<Vec<f64>, DatasetError> {
    text.split_whitespace()
        .map(|s| {
            s.parse::<f64>().map_err(|_| DatasetError::Format {
                path: path.to_path_buf(),
                why: format!("'{s}' is not a number"),
            })
        })
        .collect()
}

/// Parses the text of a 4x4 pose file (see [`read_pose_txt`]).
pub fn parse_pose_txt(text: &str, path: &Path) -> Result<WorldFromCam<f64>, DatasetError> {
    let fmt = |why: String| DatasetError::Format {
        path: path.to_path_buf(),
        why,
    };
    let vals = parse_numbers(text, path)?;
    if vals.len() != 16 {
        return Err(fmt(format!("expected 16 numbers, found {}", vals.len())));
    }
    if vals.iter().any(|v| !v.is_finite()) {
        return Err(fmt("non-finite pose (tracking failure)".into()));
    }
    let m = Matrix4::from_row_slice(&vals);
    let last = [m[(3, 0)], m[(3, 1)], m[(3, 2)], m[(3, 3)]];
    if last != [0.0, 0.0, 0.0, 1.0] {
        return Err(fmt(format!("last row is {last:?}, not [0, 0, 0, 1]")));
    }
    let r = m.fixed_view::<3, 3>(0, 0).into_owned();
    let rr = nearest_rotation(&r);
    let dev = (r - rr).abs().max();
    if dev > 1e-2 {
        return Err(fmt(format!(
            "rotation block is {dev:.3e} away from a rotation"
        )));
    }
    Ok(WorldFromCam::new(
        rr,
        m.fixed_view::<3, 1>(0, 3).into_owned(),
    ))
}

/// Writes a 4x4 world-from-camera pose file (row-major, 18 significant digits), atomically.
pub fn write_pose_txt(path: &Path, pose: &WorldFromCam<f64>) -> Result<(), DatasetError> {
    let m = pose.to_matrix4();
    let mut s = String::new();
    for r in 0..4 {
        let row: Vec<String> = (0..4).map(|c| format!("{:.18e}", m[(r, c)])).collect();
        s.push_str(&row.join(" "));
        s.push('\n');
    }
    crate::util::atomic::write_atomic(path, s.as_bytes()).map_err(io_err(path))
}

/// The pixel (column, row) nearest to a continuous position, or `None` outside the image
/// (pixel centres at integers: u in [-0.5, W - 0.5)).
pub(crate) fn nearest_pixel(uv: &Vector2<f64>, w: usize, h: usize) -> Option<(usize, usize)> {
    let (u, v) = ((uv.x + 0.5).floor(), (uv.y + 0.5).floor());
    (u >= 0.0 && v >= 0.0 && u < w as f64 && v < h as f64).then_some((u as usize, v as usize))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn pose_txt_round_trip_and_errors() {
        let q = crate::geometry::quaternion::Quat::new(0.9, 0.1, -0.3, 0.2)
            .normalized()
            .unwrap();
        let p = WorldFromCam::from_quat(&q, Vector3::new(0.5, -1.0, 2.0));
        let path = std::env::temp_dir().join(format!("descsynth-pose-{}.txt", std::process::id()));
        write_pose_txt(&path, &p).unwrap();
        let back = read_pose_txt(&path).unwrap();
        assert!((back.rotation - p.rotation).abs().max() < 1e-15);
        assert_eq!(back.translation, p.translation);
        std::fs::remove_file(&path).unwrap();
        let pth = Path::new("p.txt");
        assert!(parse_pose_txt("1 0 0 0 0 1 0 0 0 0 1 0 0 0 0", pth).is_err());
        assert!(parse_pose_txt("1 0 0 0 0 1 0 0 0 0 1 0 0 0 1 1", pth).is_err());
        assert!(parse_pose_txt("-inf 0 0 0 0 1 0 0 0 0 1 0 0 0 0 1", pth).is_err());
        assert!(parse_pose_txt("2 0 0 0 0 1 0 0 0 0 1 0 0 0 0 1", pth).is_err());
        let ok = parse_pose_txt("1.00004 0 0 0 0 1 0 0 0 0 1 0 0 0 0 1", pth).unwrap();
        assert!((ok.rotation - Matrix3::identity()).abs().max() < 1e-15);
    }

    #[test]
    fn nearest_pixel_uses_integer_centres() {
        assert_eq!(
            nearest_pixel(&Vector2::new(-0.49, 0.49), 4, 3),
            Some((0, 0))
        );
        assert_eq!(nearest_pixel(&Vector2::new(-0.51, 0.0), 4, 3), None);
        assert_eq!(nearest_pixel(&Vector2::new(3.49, 2.2), 4, 3), Some((3, 2)));
        assert_eq!(nearest_pixel(&Vector2::new(3.5, 2.2), 4, 3), None);
    }

    #[test]
    fn frame_number_is_read_from_the_name() {
        let mut f = Frame {
            name: "seq-01/frame-000400.color.png".into(),
            sequence: "seq-01".into(),
            colour_path: PathBuf::from("x"),
            depth_path: None,
            pose: WorldFromCam::identity(),
            camera: Camera::pinhole(1, 1, 1.0, 1.0, 0.0, 0.0).unwrap(),
        };
        assert_eq!(f.number(), Some(400));
        f.name = "frame-000007.color.jpg".into();
        assert_eq!(f.number(), Some(7));
        f.name = "seq-01/image.png".into();
        assert_eq!(f.number(), None);
        f.name = "seq-01/frame-.png".into();
        assert_eq!(f.number(), None);
    }
}
