//! Oracle entry points: per-component inputs and outputs in npz for checking other implementations,
//! golden-file export and comparison.
//!
//! - [`compare`]: array-by-array comparison of two npz files with a tolerance (`descsynth oracle
//!   compare`).
//! - [`export`]: seeded random weights and inputs for golden files (`descsynth oracle export`).

pub mod compare;
pub mod export;
