//! File formats: numpy `.npy`/`.npz` arrays, weight files (npz, safetensors, PyTorch zip checkpoints),
//! images, pose lists, COLMAP models.

pub mod colmap;
pub mod image;
pub mod npz;
pub mod poselist;
pub mod pytorch;
pub mod safetensors;
pub mod weights;

use std::path::PathBuf;

/// A text file that could not be read or holds a malformed line: the errors the pose-list and
/// COLMAP text readers share (each wraps it, messages unchanged).
#[derive(Debug, thiserror::Error)]
pub enum TextFileError {
    /// The file could not be read or written.
    #[error("{path}: {cause}")]
    Io {
        /// The file.
        path: PathBuf,
        /// What the operating system said.
        cause: std::io::Error,
    },
    /// A line that does not parse (1-based line number).
    #[error("{path}:{line}: {why}")]
    Parse {
        /// The file.
        path: PathBuf,
        /// The 1-based line number.
        line: usize,
        /// What is wrong with the line.
        why: String,
    },
}
