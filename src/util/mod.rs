//! Small shared utilities: a seeded random number generator, atomic file writes, progress bars,
//! seeded benchmark workloads.

pub mod atomic;
pub mod progress;
pub mod rng;
pub mod workloads;
