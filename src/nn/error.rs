//! Errors of the neural-network core and of the networks built on it.

/// An error from a tensor operation or a network: never a panic deep inside an index.
#[derive(Debug, thiserror::Error, Clone, PartialEq)]
pub enum NnError {
    /// An operation got operands whose shapes do not fit; names the op and both shapes.
    #[error("{op}: shape mismatch: {lhs:?} vs {rhs:?}{}", if .detail.is_empty() { String::new() } else { format!(" ({})", .detail) })]
    ShapeMismatch {
        op: &'static str,
        lhs: Vec<usize>,
        rhs: Vec<usize>,
        detail: String,
    },
    /// An operand has the wrong rank or an impossible shape for the op.
    #[error("{op}: bad shape {shape:?}: {why}")]
    BadShape {
        op: &'static str,
        shape: Vec<usize>,
        why: String,
    },
    /// A parameter of the op is out of range (stride 0, negative padding, ...).
    #[error("{op}: invalid argument: {why}")]
    InvalidArgument { op: &'static str, why: String },
    /// A network could not be built from its weights.
    #[error(transparent)]
    Weights(#[from] crate::io::weights::WeightsError),
    /// Input that cannot be processed (empty keypoint set, NaN values, ...).
    #[error("{0}")]
    Input(String),
}

impl NnError {
    /// A [`NnError::ShapeMismatch`] of `op` between the shapes `lhs` and `rhs`; `detail` (may be
    /// empty) says what had to agree.
    pub fn shape_mismatch(
        op: &'static str,
        lhs: impl Into<Vec<usize>>,
        rhs: impl Into<Vec<usize>>,
        detail: impl Into<String>,
    ) -> Self {
        NnError::ShapeMismatch {
            op,
            lhs: lhs.into(),
            rhs: rhs.into(),
            detail: detail.into(),
        }
    }
}

/// Result alias of the nn layer.
pub type NnResult<T> = Result<T, NnError>;

/// Checks that `shape` equals `expected`, else a [`NnError::ShapeMismatch`] naming `op`.
pub fn expect_shape(op: &'static str, shape: &[usize], expected: &[usize]) -> NnResult<()> {
    if shape != expected {
        return Err(NnError::shape_mismatch(op, shape, expected, ""));
    }
    Ok(())
}

/// Checks that the scale and shift of a normalisation of `x` (of shape `shape`, `c` channels) have
/// one entry per channel, else a [`NnError::ShapeMismatch`] of `op` between `shape` and their
/// lengths, saying `detail`.
pub fn expect_per_channel(
    op: &'static str,
    shape: &[usize],
    c: usize,
    (scale, shift): (usize, usize),
    detail: &'static str,
) -> NnResult<()> {
    if scale != c || shift != c {
        return Err(NnError::shape_mismatch(op, shape, [scale, shift], detail));
    }
    Ok(())
}

/// Checks the rank of `shape`.
pub fn expect_rank(op: &'static str, shape: &[usize], rank: usize) -> NnResult<()> {
    if shape.len() != rank {
        return Err(NnError::BadShape {
            op,
            shape: shape.to_vec(),
            why: format!("expected rank {rank}"),
        });
    }
    Ok(())
}
