//! Hash-grid NeRF with hand-written backward passes: encodings, fields, sampling, volume rendering,
//! training and rendering (paper III-A, III-C). Every kernel is generic over [`crate::Real`] and has
//! its own backward pass, checked against central finite differences in `f64` and against the
//! nerfstudio reference (docs/components/nerf.md).

pub mod camera_opt;
pub mod eval;
pub mod field;
pub mod hashgrid;
pub mod mlp;
pub mod model;
pub mod occupancy;
pub mod render;
pub mod sampler;
pub mod sh;
pub mod train;

pub use hashgrid::{HashGrid, HashGridConfig, HashVariant};
pub use model::{NerfModel, RenderOutput};
pub use train::{
    train, train_with_eval, train_with_report, Preset, TrainOptions, TrainReport, TrainingView,
};

/// Errors of the NeRF component.
#[derive(Debug, thiserror::Error)]
pub enum NerfError {
    /// Bad hyper-parameters.
    #[error("nerf config: {0}")]
    Config(String),
    /// Arrays whose shapes do not fit.
    #[error("nerf shape: {0}")]
    Shape(String),
    /// Input that cannot be processed (NaN, empty, degenerate).
    #[error("nerf input: {0}")]
    Input(String),
    /// A model or checkpoint file could not be read or written.
    #[error("nerf file {path}: {why}")]
    File {
        path: std::path::PathBuf,
        why: String,
    },
    #[error(transparent)]
    Npz(#[from] crate::io::npz::NpzError),
}
