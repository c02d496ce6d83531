//! D2S: the attentional GNN + MLP regressor from keypoint descriptors to scene coordinates and
//! reliabilities, its losses and training (paper III-E; ais-lab/d2s). docs/components/d2s.md.
//!
//! - [`model`]: the network ([`D2s`]), upstream state-dict names, torch-default initialisation.
//! - [`loss`]: coordinate, reliability and ACE "dyntanh" reprojection losses.
//! - [`augment`]: DSAC*-style scale / roll / brightness augmentation of labelled images.
//! - [`data`]: the on-disk training format (one `.npz` per image + `index.json`).
//! - [`train`](mod@train): Adam training with the step schedule, checkpoints and bit-identical resume.

pub mod augment;
pub mod data;
pub mod localize;
pub mod loss;
pub mod model;
pub mod oracle;
pub mod train;

pub use data::{TrainingImage, TrainingSet};
pub use loss::{d2s_loss, Labels, LossVars, ReprojectionConfig, ReprojectionTarget};
pub use model::{D2s, D2sConfig, Prediction};
pub use train::{
    median_coordinate_error, train, train_until, MappingInit, OutputInit, Preset, TrainConfig,
    TrainReport,
};

/// Errors of D2S data, training and inference.
#[derive(Debug, thiserror::Error)]
pub enum D2sError {
    #[error(transparent)]
    Nn(#[from] crate::nn::NnError),
    #[error(transparent)]
    Weights(#[from] crate::io::weights::WeightsError),
    #[error(transparent)]
    Npz(#[from] crate::io::npz::NpzError),
    #[error("{path}: {msg}")]
    Data {
        path: std::path::PathBuf,
        msg: String,
    },
    #[error("{path}: {source}")]
    Io {
        path: std::path::PathBuf,
        source: std::io::Error,
    },
    #[error("{0}")]
    Invalid(String),
}
