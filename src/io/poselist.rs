//! Pose lists in the visloc / hloc text format: one frame a line, `name qw qx qy qz tx ty tz [f]`, the
//! pose being camera-from-world (x_cam = R(q) x_world + t) and `f` an optional focal length in pixels.
//! Empty lines and lines starting with `#` are skipped. A name may stand on one line only (two
//! poses for one frame are ambiguous, and two renders of it would overwrite each other).
//!
//! Quaternions must be finite and of unit norm within [`UNIT_TOLERANCE`] (files print 6 to 17
//! digits); within that tolerance they are normalised, beyond it the line is an error.

use super::TextFileError;
use crate::geometry::pose::CamFromWorld;
use crate::geometry::quaternion::Quat;
use crate::util::atomic::write_atomic_with;
use nalgebra::Vector3;
use std::io::Write;
use std::path::{Path, PathBuf};

/// Largest accepted | |q| - 1 | of a quaternion in a pose list.
pub const UNIT_TOLERANCE: f64 = 1e-4;

/// Errors of pose-list reading and writing, with file and 1-based line number.
#[derive(Debug, thiserror::Error)]
pub enum PoseListError {
    #[error(transparent)]
    File(#[from] TextFileError),
    #[error("{path}: no poses")]
    Empty { path: PathBuf },
}

/// One line of a pose list.
#[derive(Clone, Debug, PartialEq)]
pub struct PoseEntry {
    /// Image name (may contain `/`, never white space).
    pub name: String,
    /// Camera-from-world pose.
    pub pose: CamFromWorld<f64>,
    /// Optional focal length in pixels (the 9th column).
    pub focal: Option<f64>,
}

/// The pose list of synthesised poses: `synth_000000`, `synth_000001`, ... in order, each with
/// `focal` (how `poses synth` and the pipeline's `poses` stage name them).
pub fn synth_entries(
    poses: impl IntoIterator<Item = CamFromWorld<f64>>,
    focal: Option<f64>,
) -> Vec<PoseEntry> {
    poses
        .into_iter()
        .enumerate()
        .map(|(i, pose)| PoseEntry {
            name: format!("synth_{i:06}"),
            pose,
            focal,
        })
        .collect()
}

/// Parses the text of a pose list; `path` only names the source in errors.
pub fn parse_pose_list(text: &str, path: &Path) -> Result<Vec<PoseEntry>, PoseListError> {
    let mut out = Vec::new();
    let mut first_line = std::collections::HashMap::new();
    for (i, raw) in text.lines().enumerate() {
        let line = raw.trim();
        if line.is_empty() || line.starts_with('#') {
            continue;
        }
        let err = |why: String| -> PoseListError {
            TextFileError::Parse {
                path: path.to_path_buf(),
                line: i + 1,
                why,
            }
            .into()
        };
        let fields: Vec<&str> = line.split_whitespace().collect();
        if fields.len() != 8 && fields.len() != 9 {
            return Err(err(format!(
                "expected 'name qw qx qy qz tx ty tz [f]' (8 or 9 fields), found {} fields",
                fields.len()
            )));
        }
        if let Some(first) = first_line.insert(fields[0], i + 1) {
            return Err(err(format!(
                "'{}' already has a pose on line {first}",
                fields[0]
            )));
        }
        let mut v = [0.0f64; 8];
        for (k, f) in fields[1..].iter().enumerate() {
            let x: f64 = f
                .parse()
                .map_err(|_| err(format!("field {} '{f}' is not a number", k + 2)))?;
            if !x.is_finite() {
                return Err(err(format!("field {} '{f}' is not finite", k + 2)));
            }
            if k == 7 && x <= 0.0 {
                return Err(err(format!("focal length {x} is not positive")));
            }
            v[k] = x;
        }
        let focal = (fields.len() == 9).then_some(v[7]);
        let q = Quat::new(v[0], v[1], v[2], v[3]);
        q.check_unit(UNIT_TOLERANCE)
            .map_err(|e| err(format!("{e} (norm {})", q.norm())))?;
        let q = q.normalized().map_err(|e| err(e.to_string()))?;
        out.push(PoseEntry {
            name: fields[0].to_string(),
            pose: CamFromWorld::from_quat(&q, Vector3::new(v[4], v[5], v[6])),
            focal,
        });
    }
    Ok(out)
}

/// Reads a pose list file; an empty list is an error.
pub fn read_pose_list(path: &Path) -> Result<Vec<PoseEntry>, PoseListError> {
    let text = std::fs::read_to_string(path).map_err(|cause| TextFileError::Io {
        path: path.to_path_buf(),
        cause,
    })?;
    let out = parse_pose_list(&text, path)?;
    if out.is_empty() {
        return Err(PoseListError::Empty {
            path: path.to_path_buf(),
        });
    }
    Ok(out)
}

/// Formats one entry (quaternion with w >= 0, shortest round-trip decimal representation).
pub fn format_entry(e: &PoseEntry) -> String {
    let q = e.pose.quat();
    let t = e.pose.translation;
    let mut s = format!(
        "{} {} {} {} {} {} {} {}",
        e.name, q.w, q.x, q.y, q.z, t.x, t.y, t.z
    );
    if let Some(f) = e.focal {
        s.push_str(&format!(" {f}"));
    }
    s
}

/// Writes a pose list atomically. Names must be non-empty and free of white space.
pub fn write_pose_list(path: &Path, entries: &[PoseEntry]) -> Result<(), PoseListError> {
    for (i, e) in entries.iter().enumerate() {
        if e.name.is_empty() || e.name.chars().any(char::is_whitespace) {
            return Err(TextFileError::Parse {
                path: path.to_path_buf(),
                line: i + 1,
                why: format!("name '{}' is empty or contains white space", e.name),
            }
            .into());
        }
    }
    write_atomic_with(path, |w| {
        for e in entries {
            writeln!(w, "{}", format_entry(e))?;
        }
        Ok(())
    })
    .map_err(|cause| TextFileError::Io {
        path: path.to_path_buf(),
        cause,
    })?;
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn parses_the_redkitchen_line_format() {
        let text = "# comment\n\nseq-01/frame-000000.color.png 0.977881 0.003867 0.156410 0.138813 0.198542 0.066474 -0.384658 525.0\nb 1 0 0 0 1 2 3\n";
        let e = parse_pose_list(text, Path::new("x.txt")).unwrap();
        assert_eq!(e.len(), 2);
        assert_eq!(e[0].name, "seq-01/frame-000000.color.png");
        assert_eq!(e[0].focal, Some(525.0));
        assert_eq!(e[1].focal, None);
        assert_eq!(e[1].pose.translation, Vector3::new(1.0, 2.0, 3.0));
        let q = e[0].pose.quat();
        assert!((q.w - 0.977881).abs() < 1e-5 && (q.y - 0.156410).abs() < 1e-5);
    }

    #[test]
    fn errors_name_the_line() {
        let p = Path::new("poses.txt");
        for (text, needle) in [
            ("a 1 0 0 0 1 2 3\nb 2 0 0 0 1 2 3\n", "poses.txt:2"),
            ("a 1 0 0 0 1 2\n", "8 or 9 fields"),
            ("a 1 0 0 x 1 2 3\n", "not a number"),
            ("a NaN 0 0 0 1 2 3\n", "not finite"),
            ("a 0 0 0 0 1 2 3\n", "unit norm"),
            ("a 1 0 0 0 1 2 3 -5\n", "not positive"),
            (
                "a 1 0 0 0 1 2 3\n# c\na 1 0 0 0 4 5 6\n",
                "poses.txt:3: 'a' already has a pose on line 1",
            ),
        ] {
            let e = parse_pose_list(text, p).unwrap_err().to_string();
            assert!(e.contains(needle), "{e} lacks {needle}");
        }
    }

    #[test]
    fn write_read_round_trip_is_exact() {
        let q = Quat::new(0.3, -0.5, 0.7, 0.1).normalized().unwrap();
        let pose = CamFromWorld::from_quat(&q, Vector3::new(0.1, -2.5, 1e-9));
        let entries = vec![
            PoseEntry {
                name: "synth_000000".into(),
                pose,
                focal: None,
            },
            PoseEntry {
                name: "seq-01/frame-000002.color.png".into(),
                pose: CamFromWorld::identity(),
                focal: Some(525.0),
            },
        ];
        let p = std::env::temp_dir().join(format!("descsynth-pl-{}.txt", std::process::id()));
        write_pose_list(&p, &entries).unwrap();
        let back = read_pose_list(&p).unwrap();
        assert_eq!(back.len(), 2);
        assert_eq!(back[0].name, entries[0].name);
        assert!((back[0].pose.rotation - pose.rotation).abs().max() < 1e-15);
        assert_eq!(back[0].pose.translation, pose.translation);
        assert_eq!(back[1], entries[1]);
        std::fs::write(&p, "\n# nothing\n").unwrap();
        assert!(matches!(
            read_pose_list(&p),
            Err(PoseListError::Empty { .. })
        ));
        let bad = vec![PoseEntry {
            name: "has space".into(),
            pose,
            focal: None,
        }];
        assert!(write_pose_list(&p, &bad).is_err());
        std::fs::remove_file(&p).unwrap();
    }
}
