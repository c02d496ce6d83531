//! Oracle entry points: per-component inputs and outputs in npz for checking other implementations,
//! golden-file export and comparison.
//!
//! Each contract is one function from the input archive (and the component's settings) to the
//! output archive, with the array names and shapes of docs/ORACLE.md; the command line
//! (`descsynth oracle <component>`) only reads and writes the files.
//!
//! - [`camera_opt`]: nerfacto's camera optimizer on rays, forward and backward (`descsynth oracle
//!   camera-opt`).
//! - [`compare`]: array-by-array comparison of two npz files with a tolerance (`descsynth oracle
//!   compare`).
//! - [`export`]: seeded random weights and inputs for golden files.
//! - [`field`]: the NeRF's radiance field with its appearance embedding, forward and backward
//!   (`descsynth oracle field`).
//! - [`golden`]: one component's golden set (weights, inputs, the contract's float64 outputs, the
//!   manifest; `descsynth oracle export`).
//! - [`hashgrid`]: the multiresolution hash encoding, forward and backward (`descsynth oracle
//!   hashgrid`).
//! - [`lightglue`]: the LightGlue / LighterGlue forward pass (`descsynth oracle lightglue`).
//! - [`pnp`]: PnP-RANSAC on 2D-3D problems (`descsynth oracle pnp`).
//! - [`poses`]: pose synthesis, the paper's equations or the published script's
//!   (`descsynth oracle poses`).
//! - [`render`]: nerfstudio's volume rendering, forward and backward (`descsynth oracle render`).
//! - [`seeded`]: the seeded random weights of the upstream fixtures.
//! - [`superpoint`]: SuperPoint's forward pass (`descsynth oracle superpoint`).
//! - [`xfeat`]: XFeat's `detectAndCompute` (`descsynth oracle xfeat`).
//! - D2S's contract is [`crate::d2s::oracle`].

pub mod camera_opt;
pub mod compare;
pub mod export;
pub mod field;
pub mod golden;
pub mod hashgrid;
pub mod lightglue;
pub mod pnp;
pub mod poses;
pub mod render;
pub mod seeded;
pub mod superpoint;
pub mod xfeat;

use crate::io::npz::{NdArray, Npz, NpzError};
use crate::Real;

/// Floating-point precision an oracle contract computes in (`--precision f64|f32`); inputs are
/// read as float64 and rounded once to the working type, outputs are written in that type.
#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum)]
pub enum Precision {
    /// float64: the ground truth.
    F64,
    /// float32.
    F32,
}

crate::util::from_str_by_name!(Precision, OracleError, |s| OracleError::Precision(s.to_string()), {
    "f64" => F64,
    "f32" => F32,
});

/// Calls the generic `$f::<T>(args)` with `T` the precision's type: `by_precision!(p, f(a, b))`.
macro_rules! by_precision {
    ($p:expr, $f:ident($($arg:expr),* $(,)?)) => {
        match $p {
            $crate::oracle::Precision::F64 => $f::<f64>($($arg),*),
            $crate::oracle::Precision::F32 => $f::<f32>($($arg),*),
        }
    };
}
pub(crate) use by_precision;

/// Defines `pub fn run_oracle(weights, config, input, precision)`, the entry point of a network's
/// contract: the module's generic `run_t::<T>(weights, config, input)` in the precision's type.
/// The doc comment goes first: `network_contract!(/** doc */ ConfigType);`.
macro_rules! network_contract {
    ($(#[$doc:meta])* $config:ty) => {
        $(#[$doc])*
        pub fn run_oracle(
            weights: &$crate::io::weights::Weights,
            config: $config,
            input: &$crate::io::npz::Npz,
            precision: $crate::oracle::Precision,
        ) -> Result<$crate::io::npz::Npz, $crate::oracle::OracleError> {
            $crate::oracle::by_precision!(precision, run_t(weights, config, input))
        }
    };
}
pub(crate) use network_contract;

/// A bad input of an oracle contract.
#[derive(Debug, thiserror::Error)]
pub enum OracleError {
    /// A missing, unreadable or mis-shaped array.
    #[error(transparent)]
    Npz(#[from] NpzError),
    /// A precision name other than `f64` or `f32`.
    #[error("--precision must be f64 or f32, got '{0}'")]
    Precision(String),
    /// NaN or an infinity in an input array (`index` into the flattened array).
    #[error("{name} has a non-finite value at flat index {index}")]
    NonFinite { name: &'static str, index: usize },
    /// Values or shapes the component cannot process; the message names the array.
    #[error("{0}")]
    Invalid(String),
    /// A NeRF component's configuration or table the component rejects.
    #[error(transparent)]
    Nerf(#[from] crate::nerf::NerfError),
    /// A network's weights or input the network rejects (SuperPoint, XFeat, LightGlue).
    #[error(transparent)]
    Nn(#[from] crate::nn::NnError),
    /// Weights that are missing, misnamed or mis-shaped.
    #[error(transparent)]
    Weights(#[from] crate::io::weights::WeightsError),
    /// D2S's contract or weights ([`crate::d2s::oracle`]).
    #[error(transparent)]
    D2s(#[from] crate::d2s::D2sError),
    /// Poses or settings the pose synthesis rejects.
    #[error(transparent)]
    Geometry(#[from] crate::geometry::GeometryError),
    /// Sizes or settings the golden-file generators reject.
    #[error(transparent)]
    Export(#[from] export::ExportError),
}

/// The first non-finite value of each named array, as [`OracleError::NonFinite`].
pub(crate) fn check_finite(arrays: &[(&'static str, &[f64])]) -> Result<(), OracleError> {
    for (name, v) in arrays {
        if let Some(index) = v.iter().position(|x| !x.is_finite()) {
            return Err(OracleError::NonFinite { name, index });
        }
    }
    Ok(())
}

/// Array `name` of `input` as float64 values and its shape ([`Npz::get_f64`]), checked finite
/// ([`OracleError::NonFinite`]).
pub(crate) fn get_finite(
    input: &Npz,
    name: &'static str,
    shape: &[Option<usize>],
) -> Result<(Vec<f64>, Vec<usize>), OracleError> {
    let (v, sh) = input.get_f64(name, shape)?;
    check_finite(&[(name, &v)])?;
    Ok((v, sh))
}

/// float64 values rounded once to `T`.
pub(crate) fn to_real<T: Real>(v: &[f64]) -> Vec<T> {
    v.iter().map(|x| T::of(*x)).collect()
}

/// An output array in the working precision: float64 for `f64`, float32 for `f32`.
pub(crate) fn real_array<T: Real>(shape: &[usize], v: &[T]) -> NdArray {
    if T::NAME == "f64" {
        NdArray::f64(shape, v.iter().map(|x| x.to_f64_lossless()).collect())
    } else {
        NdArray::f32(
            shape,
            v.iter().map(|x| x.to_f64_lossless() as f32).collect(),
        )
    }
}
