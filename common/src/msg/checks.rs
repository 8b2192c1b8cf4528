//! The checks every message's `validate` is made of, and the error that names the field.
//!
//! This is the messages' own error: the codec wraps it in its decode and encode errors, so
//! the wire types do not depend on the codec.

use thiserror::Error;

/// Why a message fails its `validate`: a value that is not finite or not in its sane range,
/// named as `message.field`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Error)]
pub enum InvalidValue {
    /// A float field is NaN or infinite.
    #[error("non-finite value in {field}")]
    NonFinite {
        /// `message.field`.
        field: &'static str,
    },
    /// A field is outside its sane range.
    #[error("value out of range in {field}")]
    OutOfRange {
        /// `message.field`.
        field: &'static str,
    },
}

/// `x` if it is finite.
pub(super) fn finite(field: &'static str, x: f64) -> Result<f64, InvalidValue> {
    if x.is_finite() {
        Ok(x)
    } else {
        Err(InvalidValue::NonFinite { field })
    }
}

/// Finite and within `lo..=hi`.
pub(super) fn in_range(field: &'static str, x: f64, lo: f64, hi: f64) -> Result<(), InvalidValue> {
    let x = finite(field, x)?;
    if (lo..=hi).contains(&x) {
        Ok(())
    } else {
        Err(InvalidValue::OutOfRange { field })
    }
}

/// Finite and >= 0.
pub(super) fn non_negative(field: &'static str, x: f64) -> Result<(), InvalidValue> {
    in_range(field, x, 0.0, f64::MAX)
}

/// `x` if it is finite and > 0.
pub(super) fn positive(field: &'static str, x: f64) -> Result<f64, InvalidValue> {
    let x = finite(field, x)?;
    if x > 0.0 {
        Ok(x)
    } else {
        Err(InvalidValue::OutOfRange { field })
    }
}

/// Every gain finite and >= 0.
pub(super) fn gains_ok(field: &'static str, g: &[f64; 3]) -> Result<(), InvalidValue> {
    g.iter().try_for_each(|&k| non_negative(field, k))
}

/// Refuses `field` as out of range unless `ok`.
pub(super) fn require(field: &'static str, ok: bool) -> Result<(), InvalidValue> {
    if ok {
        Ok(())
    } else {
        Err(InvalidValue::OutOfRange { field })
    }
}
