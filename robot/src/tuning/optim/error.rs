//! Error type of the optimiser module, and the range checks of its parameters (which
//! implement `config::Validate`, so a tuner file's error names the key).

use teleop_common::config::Invalid;

/// Everything that can be wrong with the inputs of an optimiser run.
///
/// Optimisers never panic on bad input: they return one of these instead.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum OptimError {
    /// A parameter of an algorithm is out of its admissible range.
    #[error("invalid parameter `{name}`: {reason}")]
    InvalidParam {
        /// Field name of the parameter, as in the params struct and the tuner file.
        name: String,
        /// What was wrong, with the offending value.
        reason: String,
    },
    /// The search box has no dimension.
    #[error("the search box has no dimension")]
    EmptyBounds,
    /// `lo` and `hi` of the bounds have different lengths.
    #[error("bounds have {lo_len} lower and {hi_len} upper limits")]
    BoundsLengthMismatch {
        /// Length of `Bounds::lo`.
        lo_len: usize,
        /// Length of `Bounds::hi`.
        hi_len: usize,
    },
    /// One dimension of the bounds is not a finite interval with `lo < hi`.
    #[error("bound {index} is invalid: need finite lo < hi, got lo = {lo}, hi = {hi}")]
    InvalidBound {
        /// Dimension index.
        index: usize,
        /// Lower limit given.
        lo: f64,
        /// Upper limit given.
        hi: f64,
    },
    /// The cost function's dimension differs from the bounds' dimension.
    #[error("the cost has dimension {cost_dim} but the bounds have dimension {bounds_dim}")]
    DimensionMismatch {
        /// `Cost::dim()`.
        cost_dim: usize,
        /// `Bounds::dim()`.
        bounds_dim: usize,
    },
    /// A run was asked for with a budget of zero evaluations.
    #[error("the evaluation budget must be at least 1")]
    ZeroBudget,
    /// An algorithm name that `Algo::from_str` does not know.
    #[error("unknown optimiser `{0}` (expected one of: bfpso, pso, bfo)")]
    UnknownAlgo(String),
}

impl From<Invalid> for OptimError {
    fn from(e: Invalid) -> Self {
        OptimError::InvalidParam {
            name: e.key,
            reason: e.reason,
        }
    }
}

/// `Ok` if `value` is a finite probability in `[0, 1]`.
pub(super) fn check_probability(name: &str, value: f64) -> Result<(), Invalid> {
    if value.is_finite() && (0.0..=1.0).contains(&value) {
        Ok(())
    } else {
        Err(Invalid::new(
            name,
            format!("must be a probability in [0, 1], got {value}"),
        ))
    }
}

/// `Ok` if `value` is a finite fraction in `(0, 1]`.
pub(super) fn check_fraction(name: &str, value: f64) -> Result<(), Invalid> {
    if value.is_finite() && value > 0.0 && value <= 1.0 {
        Ok(())
    } else {
        Err(Invalid::new(
            name,
            format!("must be a fraction in (0, 1], got {value}"),
        ))
    }
}

/// `Ok` if `value` is finite and in `[0, max]`.
pub(super) fn check_range(name: &str, value: f64, max: f64) -> Result<(), Invalid> {
    if value.is_finite() && (0.0..=max).contains(&value) {
        Ok(())
    } else {
        Err(Invalid::new(
            name,
            format!("must be finite and in [0, {max}], got {value}"),
        ))
    }
}

/// `Ok` if `value >= min`.
pub(super) fn check_at_least(name: &str, value: usize, min: usize) -> Result<(), Invalid> {
    if value >= min {
        Ok(())
    } else {
        Err(Invalid::new(
            name,
            format!("must be at least {min}, got {value}"),
        ))
    }
}
