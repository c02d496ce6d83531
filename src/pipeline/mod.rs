//! The end-to-end descriptor-synthesis pipeline (paper Fig. 2 a-e): resumable stages and the report.
//!
//! [`run::run_pipeline`] calls the stages in order, one module each: [`scene`] (the demo's room),
//! [`frames`] (selection), [`real_labels`] (keypoints + depth labels), [`augment`] (DSAC*-style
//! augmented copies of the real training images), [`renderer`] (NeRF or point
//! splatting, a), [`poses`] (pose synthesis, b, III-B), [`synthetic`] (rendering + extraction +
//! matching + the eta filter + label transfer, c-d, III-C, III-D), [`d2s`] (D2S on real only and
//! on real + synthetic data, e, III-E), [`localize`] (PnP-RANSAC on the test frames) and
//! [`report`]. Each stage is a [`stage::Stage`] with a fingerprinted marker, so an interrupted run
//! resumes where it stopped.

pub mod augment;
pub mod d2s;
pub mod error;
pub mod features;
pub mod frames;
pub mod labels;
pub mod localize;
pub mod options;
pub mod poses;
pub mod real_labels;
pub mod renderer;
pub mod report;
pub mod run;
pub mod scene;
pub mod stage;
pub mod synthetic;

pub use error::PipelineError;
