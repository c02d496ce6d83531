//! The 7-Scenes layout (Shotton et al., CVPR 2013):
//! `SCENE/seq-XX/frame-XXXXXX.color.{png,jpg}`, `.depth.png` (uint16 mm, 0 and 65535 invalid),
//! `.pose.txt` (4x4 world-from-camera of the depth camera, KinectFusion), optional `TrainSplit.txt` /
//! `TestSplit.txt` (lines `sequence1`, ... naming `seq-01`, ...).
//!
//! Cameras: colour f = 525, c = (320, 240), depth f = 585, c = (320, 240), both 640x480, depth
//! registered to colour with [`DepthFromColour::seven_scenes`]; each is overridable. A scene written by
//! [`crate::scene::generate`] carries an `intrinsics.txt` (one line `width height fx fy cx cy`, our own
//! format); when it is present and nothing is overridden, both cameras are that camera and the rig
//! transform is the identity (the synthetic room has a single camera).
//!
//! The frame pose is the colour camera's: world_from_colour = pose.txt * depth_from_colour. With
//! `depth_from_colour = identity` this is the common convention of DSAC*, ACE and hloc (pose.txt
//! taken as is; 2.55 cm / 1.2 degrees off the colour camera).

use super::registration::DepthFromColour;
use super::{io_err, read_pose_txt, Dataset, DatasetError, Frame};
use crate::geometry::camera::Camera;
use std::path::{Path, PathBuf};

/// Name of the intrinsics file of generated scenes.
pub const INTRINSICS_FILE: &str = "intrinsics.txt";

/// Which sequences to load.
#[derive(Clone, Debug, PartialEq, Default)]
pub enum Split {
    /// Every `seq-*` folder.
    #[default]
    All,
    /// The sequences of `TrainSplit.txt` (an error when missing).
    Train,
    /// The sequences of `TestSplit.txt` (an error when missing).
    Test,
    /// The named sequence folders.
    Sequences(Vec<String>),
}

/// Options of [`open_7scenes`]; `None` takes the intrinsics file or the 7-Scenes defaults.
#[derive(Clone, Debug, Default)]
pub struct SevenScenesOptions {
    pub split: Split,
    pub colour_camera: Option<Camera>,
    pub depth_camera: Option<Camera>,
    pub depth_from_colour: Option<DepthFromColour>,
}

/// 7-Scenes' colour camera: 640x480, f = 525, c = (320, 240).
pub fn default_colour_camera() -> Camera {
    Camera {
        width: 640,
        height: 480,
        model: crate::geometry::camera::CameraModel::Pinhole {
            fx: 525.0,
            fy: 525.0,
            cx: 320.0,
            cy: 240.0,
        },
    }
}

/// 7-Scenes' depth camera: 640x480, f = 585, c = (320, 240).
pub fn default_depth_camera() -> Camera {
    Camera {
        width: 640,
        height: 480,
        model: crate::geometry::camera::CameraModel::Pinhole {
            fx: 585.0,
            fy: 585.0,
            cx: 320.0,
            cy: 240.0,
        },
    }
}

/// Reads `intrinsics.txt` (`width height fx fy cx cy`).
pub fn read_intrinsics_file(path: &Path) -> Result<Camera, DatasetError> {
    let text = std::fs::read_to_string(path).map_err(io_err(path))?;
    let fmt = |why: String| DatasetError::Format {
        path: path.to_path_buf(),
        why,
    };
    let v = super::parse_numbers(&text, path)?;
    if v.len() != 6 {
        return Err(fmt(format!(
            "expected 'width height fx fy cx cy', found {} numbers",
            v.len()
        )));
    }
    if v[0].fract() != 0.0 || v[1].fract() != 0.0 || v[0] < 1.0 || v[1] < 1.0 {
        return Err(fmt(format!(
            "image size {} x {} is not a positive integer",
            v[0], v[1]
        )));
    }
    Ok(Camera::pinhole(
        v[0] as usize,
        v[1] as usize,
        v[2],
        v[3],
        v[4],
        v[5],
    )?)
}

/// Writes `intrinsics.txt` for a pinhole camera.
pub fn write_intrinsics_file(path: &Path, camera: &Camera) -> Result<(), DatasetError> {
    let (fx, fy, cx, cy) = camera.linear_params();
    let s = format!("{} {} {fx} {fy} {cx} {cy}\n", camera.width, camera.height);
    crate::util::atomic::write_atomic(path, s.as_bytes()).map_err(io_err(path))
}

/// The sequence folders a 7-Scenes split file (`TrainSplit.txt`, `TestSplit.txt`: lines
/// `sequenceN`) names, as `seq-NN`; an error naming the file and line for anything else.
pub fn read_split(root: &Path, file: &str) -> Result<Vec<String>, DatasetError> {
    let path = root.join(file);
    let text = std::fs::read_to_string(&path).map_err(io_err(&path))?;
    parse_split(&text, &path)
}

/// The `seq-NN` of a split line `sequenceN` (surrounding blanks allowed), `None` for other text.
pub fn split_line_sequence(line: &str) -> Option<String> {
    let n: usize = line.trim().strip_prefix("sequence")?.trim().parse().ok()?;
    Some(format!("seq-{n:02}"))
}

/// Parses the text of a 7-Scenes split file read from `path`.
pub fn parse_split(text: &str, path: &Path) -> Result<Vec<String>, DatasetError> {
    let path = path.to_path_buf();
    let mut out = Vec::new();
    for (i, l) in text.lines().enumerate() {
        let l = l.trim();
        if l.is_empty() {
            continue;
        }
        let n: usize = l
            .strip_prefix("sequence")
            .and_then(|n| n.trim().parse().ok())
            .ok_or_else(|| DatasetError::Format {
                path: path.clone(),
                why: format!("line {}: expected 'sequenceN', found '{l}'", i + 1),
            })?;
        out.push(format!("seq-{n:02}"));
    }
    Ok(out)
}

/// Frame number of `frame-XXXXXX.color.{png,jpg}`.
pub(crate) fn colour_frame_number(file_name: &str) -> Option<u64> {
    let rest = file_name.strip_prefix("frame-")?;
    let (num, ext) = rest.split_once('.')?;
    if ext != "color.png" && ext != "color.jpg" {
        return None;
    }
    num.parse().ok()
}

/// The frames of one folder in the 7-Scenes frame naming, sorted by number: colour file, optional
/// depth, pose. `prefix` is prepended to the names (e.g. `seq-01/`).
pub(crate) fn scan_frames(
    dir: &Path,
    prefix: &str,
    sequence: &str,
    camera: &Camera,
    depth_from_colour: &DepthFromColour,
) -> Result<Vec<Frame>, DatasetError> {
    let mut found: Vec<(u64, String)> = Vec::new();
    for entry in std::fs::read_dir(dir).map_err(io_err(dir))? {
        let entry = entry.map_err(io_err(dir))?;
        let name = entry.file_name().to_string_lossy().into_owned();
        if let Some(n) = colour_frame_number(&name) {
            found.push((n, name));
        }
    }
    found.sort();
    for w in found.windows(2) {
        if w[0].0 == w[1].0 {
            return Err(DatasetError::Format {
                path: dir.to_path_buf(),
                why: format!("frame {} has both a .png and a .jpg colour image", w[0].0),
            });
        }
    }
    let mut frames = Vec::with_capacity(found.len());
    for (n, file) in found {
        let stem = format!("frame-{n:06}");
        let pose_path = dir.join(format!("{stem}.pose.txt"));
        let world_from_depth = read_pose_txt(&pose_path)?;
        let depth_path = dir.join(format!("{stem}.depth.png"));
        frames.push(Frame {
            name: format!("{prefix}{file}"),
            sequence: sequence.to_string(),
            colour_path: dir.join(&file),
            depth_path: depth_path.exists().then_some(depth_path),
            pose: depth_from_colour.colour_pose(&world_from_depth),
            camera: *camera,
        });
    }
    Ok(frames)
}

/// Opens a scene in the 7-Scenes layout.
pub fn open_7scenes(root: &Path, opts: &SevenScenesOptions) -> Result<Dataset, DatasetError> {
    let intr = root.join(INTRINSICS_FILE);
    let file_camera = if intr.exists() {
        Some(read_intrinsics_file(&intr)?)
    } else {
        None
    };
    let colour_camera = opts
        .colour_camera
        .or(file_camera)
        .unwrap_or_else(default_colour_camera);
    let depth_camera = opts
        .depth_camera
        .or(file_camera)
        .unwrap_or_else(default_depth_camera);
    let depth_from_colour = opts.depth_from_colour.unwrap_or_else(|| {
        if file_camera.is_some() {
            DepthFromColour::identity()
        } else {
            DepthFromColour::seven_scenes()
        }
    });
    colour_camera.validate()?;
    depth_camera.validate()?;
    let sequences: Vec<String> = match &opts.split {
        Split::All => {
            let mut s: Vec<String> = std::fs::read_dir(root)
                .map_err(io_err(root))?
                .filter_map(|e| e.ok())
                .filter(|e| e.path().is_dir())
                .map(|e| e.file_name().to_string_lossy().into_owned())
                .filter(|n| n.starts_with("seq-"))
                .collect();
            s.sort();
            s
        }
        Split::Train => read_split(root, "TrainSplit.txt")?,
        Split::Test => read_split(root, "TestSplit.txt")?,
        Split::Sequences(s) => s.clone(),
    };
    if sequences.is_empty() {
        return Err(DatasetError::Empty {
            root: root.to_path_buf(),
            why: "no seq-* folders".into(),
        });
    }
    let mut frames = Vec::new();
    for seq in &sequences {
        let dir: PathBuf = root.join(seq);
        frames.extend(scan_frames(
            &dir,
            &format!("{seq}/"),
            seq,
            &colour_camera,
            &depth_from_colour,
        )?);
    }
    if frames.is_empty() {
        return Err(DatasetError::Empty {
            root: root.to_path_buf(),
            why: format!("no frame-XXXXXX.color.png/jpg in {sequences:?}"),
        });
    }
    Ok(Dataset {
        root: root.to_path_buf(),
        frames,
        colour_camera,
        depth_camera,
        depth_from_colour,
        depth_scale: 1000.0,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn frame_numbers() {
        assert_eq!(colour_frame_number("frame-000120.color.png"), Some(120));
        assert_eq!(colour_frame_number("frame-000120.color.jpg"), Some(120));
        assert_eq!(colour_frame_number("frame-000120.depth.png"), None);
        assert_eq!(colour_frame_number("frame-x.color.png"), None);
    }

    #[test]
    fn missing_root_and_split_are_errors() {
        let r = Path::new("/nonexistent/descsynth");
        assert!(matches!(
            open_7scenes(r, &SevenScenesOptions::default()),
            Err(DatasetError::Io { .. })
        ));
        let opts = SevenScenesOptions {
            split: Split::Train,
            ..Default::default()
        };
        assert!(open_7scenes(r, &opts).is_err());
    }
}
