//! The pipeline's error type: which component failed, and what the stage was doing when it did.

use std::fmt::Display;

/// Why a pipeline run stopped.
///
/// The component variants carry the component's own typed error unchanged, so a caller can match
/// on, say, a [`crate::dataset::DatasetError`] of a missing frame; [`PipelineError::Context`] wraps
/// any of them with what the stage was doing (`"extracting seq-01/frame-000400.color.png"`).
#[derive(Debug, thiserror::Error)]
pub enum PipelineError {
    /// The options select nothing usable (an empty test set, a frame list naming unknown frames,
    /// fewer than two training frames, ...).
    #[error("{0}")]
    Invalid(String),
    #[error(transparent)]
    Io(#[from] std::io::Error),
    #[error("JSON: {0}")]
    Json(#[from] serde_json::Error),
    #[error(transparent)]
    Dataset(#[from] crate::dataset::DatasetError),
    #[error(transparent)]
    Scene(#[from] crate::scene::SceneError),
    #[error(transparent)]
    Geometry(#[from] crate::geometry::GeometryError),
    #[error(transparent)]
    Weights(#[from] crate::io::weights::WeightsError),
    #[error(transparent)]
    Image(#[from] crate::io::image::ImageError),
    #[error(transparent)]
    PoseList(#[from] crate::io::poselist::PoseListError),
    #[error(transparent)]
    Nn(#[from] crate::nn::NnError),
    #[error(transparent)]
    D2s(#[from] crate::d2s::D2sError),
    #[error(transparent)]
    Nerf(#[from] crate::nerf::NerfError),
    #[error(transparent)]
    Pnp(#[from] crate::pnp::PnpError),
    #[error(transparent)]
    Report(#[from] crate::report::ReportError),
    /// `source` happened while the stage was doing `context`.
    #[error("{context}: {source}")]
    Context {
        context: String,
        source: Box<PipelineError>,
    },
}

/// `Result` of the pipeline.
pub type Result<T, E = PipelineError> = std::result::Result<T, E>;

/// Adds what the stage was doing to an error (the pipeline's counterpart of `anyhow::Context`).
pub trait Context<T> {
    /// Wraps the error with `context`.
    fn context<C: Display>(self, context: C) -> Result<T>;
    /// Wraps the error with the context `f` returns (evaluated only on error).
    fn with_context<C: Display, F: FnOnce() -> C>(self, f: F) -> Result<T>;
}

impl<T, E: Into<PipelineError>> Context<T> for std::result::Result<T, E> {
    fn context<C: Display>(self, context: C) -> Result<T> {
        self.map_err(|e| PipelineError::Context {
            context: context.to_string(),
            source: Box::new(e.into()),
        })
    }

    fn with_context<C: Display, F: FnOnce() -> C>(self, f: F) -> Result<T> {
        self.map_err(|e| PipelineError::Context {
            context: f().to_string(),
            source: Box::new(e.into()),
        })
    }
}

impl<T> Context<T> for Option<T> {
    fn context<C: Display>(self, context: C) -> Result<T> {
        self.ok_or_else(|| PipelineError::Invalid(context.to_string()))
    }

    fn with_context<C: Display, F: FnOnce() -> C>(self, f: F) -> Result<T> {
        self.ok_or_else(|| PipelineError::Invalid(f().to_string()))
    }
}

/// Returns early with [`PipelineError::Invalid`] built like `format!`.
macro_rules! invalid {
    ($($arg:tt)*) => {
        return Err($crate::pipeline::error::PipelineError::Invalid(format!($($arg)*)))
    };
}
pub(crate) use invalid;

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn context_wraps_and_keeps_the_typed_source() {
        let r: std::result::Result<(), std::io::Error> =
            Err(std::io::Error::new(std::io::ErrorKind::NotFound, "gone"));
        let e = r.context("reading options.json").unwrap_err();
        assert_eq!(e.to_string(), "reading options.json: gone");
        match e {
            PipelineError::Context { source, .. } => {
                assert!(matches!(*source, PipelineError::Io(_)))
            }
            other => panic!("unexpected {other:?}"),
        }
        let none: Option<u8> = None;
        let e = none
            .with_context(|| "frame 'x' is not in the dataset")
            .unwrap_err();
        assert!(matches!(e, PipelineError::Invalid(ref m) if m.contains("frame 'x'")));
    }
}
