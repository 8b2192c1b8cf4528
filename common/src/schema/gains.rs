//! The three gains of the paper's controller, as the stations configure, send and record them.

use serde::{Deserialize, Serialize};

use crate::config::{Invalid, Validate, non_negative};

/// The three gains of the paper's controller.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Gains {
    /// Proportional gain K1 [V/m].
    pub k1: f64,
    /// Integral gain K2 [V/(m·s)].
    pub k2: f64,
    /// Derivative gain K3 [V·s/m].
    pub k3: f64,
}

impl Gains {
    /// The paper's Table 3 row A: the default linear controller.
    pub const PAPER_A: Gains = Gains {
        k1: 33.0,
        k2: 0.3,
        k3: 0.03,
    };
    /// The paper's Table 3 row G: the best gains the paper's tuner found.
    pub const PAPER_G: Gains = Gains {
        k1: 126.429,
        k2: 0.451,
        k3: 0.118,
    };

    /// As an array `[K1, K2, K3]`.
    pub fn to_array(self) -> [f64; 3] {
        [self.k1, self.k2, self.k3]
    }

    /// From an array `[K1, K2, K3]`.
    pub fn from_array(a: [f64; 3]) -> Self {
        Self {
            k1: a[0],
            k2: a[1],
            k3: a[2],
        }
    }

    /// Whether all three are finite and not negative.
    pub fn is_valid(&self) -> bool {
        self.to_array().iter().all(|g| g.is_finite() && *g >= 0.0)
    }

    /// The linear interpolation `self + (to − self)·w`, for blending.
    pub fn lerp(self, to: Gains, w: f64) -> Gains {
        Gains {
            k1: self.k1 + (to.k1 - self.k1) * w,
            k2: self.k2 + (to.k2 - self.k2) * w,
            k3: self.k3 + (to.k3 - self.k3) * w,
        }
    }
}

impl Validate for Gains {
    /// Each gain finite and not negative.
    fn validate(&self) -> Result<(), Invalid> {
        non_negative("k1", self.k1)?;
        non_negative("k2", self.k2)?;
        non_negative("k3", self.k3)
    }
}

impl std::fmt::Display for Gains {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "K1={:.3} K2={:.3} K3={:.4}", self.k1, self.k2, self.k3)
    }
}

/// Why a gain triple could not be parsed.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum GainsParseError {
    /// Not three comma-separated fields.
    #[error("expected three comma-separated gains K1,K2,K3, got {0} field(s)")]
    FieldCount(usize),
    /// A field is not a number.
    #[error("gain {index} ({text:?}) is not a number")]
    NotANumber {
        /// 1-based index of the gain.
        index: usize,
        /// The text.
        text: String,
    },
    /// A field is negative, NaN or infinite.
    #[error("gain K{index} = {value} must be finite and >= 0")]
    OutOfRange {
        /// 1-based index of the gain.
        index: usize,
        /// The value.
        value: f64,
    },
}

impl std::str::FromStr for Gains {
    type Err = GainsParseError;
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        let fields: Vec<&str> = s.split(',').map(str::trim).collect();
        if fields.len() != 3 {
            return Err(GainsParseError::FieldCount(fields.len()));
        }
        let mut out = [0.0; 3];
        for (i, f) in fields.iter().enumerate() {
            let v: f64 = f.parse().map_err(|_| GainsParseError::NotANumber {
                index: i + 1,
                text: (*f).to_owned(),
            })?;
            // The bound `Gains::validate` checks, field by field.
            non_negative(&format!("k{}", i + 1), v).map_err(|_| GainsParseError::OutOfRange {
                index: i + 1,
                value: v,
            })?;
            out[i] = v;
        }
        Ok(Gains::from_array(out))
    }
}
