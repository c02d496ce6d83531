//! # descsynth
//!
//! A pure-CPU reference implementation and test oracle of "Leveraging Neural Radiance Field in
//! Descriptor Synthesis for Keypoints Scene Coordinate Regression" (Bui et al.): a hash-grid NeRF with
//! hand-written backward passes, pose synthesis by interpolation and slerp, SuperPoint / XFeat /
//! LightGlue forward passes from weight files, the D2S regressor with autodiff, and PnP-RANSAC.
//!
//! The stages and the data flowing between them are described in docs/ARCHITECTURE.md; frames, axes
//! and pixel conventions in docs/CONVENTIONS.md.

pub mod d2s;
pub mod dataset;
pub mod features;
pub mod geometry;
pub mod io;
pub mod isa;
pub mod nerf;
pub mod nn;
pub mod oracle;
pub mod pipeline;
pub mod pnp;
#[cfg(feature = "python")]
pub mod python;
pub mod real;
pub mod report;
pub mod scene;
pub mod util;

pub use real::Real;
