//! The end-to-end descriptor-synthesis pipeline (paper Fig. 2 a-e): resumable stages and the report.
//!
//! [`run::run_pipeline`] runs, in order: frame selection, real labels (keypoints + depth), the
//! renderer (NeRF or point splatting), pose synthesis (III-B), rendering + extraction + matching +
//! the eta filter + label transfer (III-C, III-D), D2S training on real only and on real +
//! synthetic data (III-E), and localisation of the test frames by PnP-RANSAC. Each stage is a
//! [`stage::Stage`] with a fingerprinted marker, so an interrupted run resumes where it stopped.

pub mod error;
pub mod labels;
pub mod options;
pub mod renderer;
pub mod report;
pub mod run;
pub mod stage;

pub use error::PipelineError;
