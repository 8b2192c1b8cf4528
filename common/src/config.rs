//! Configuration files: TOML, unknown keys refused, values checked.
//!
//! Every configuration struct derives `Deserialize` with
//! `#[serde(deny_unknown_fields)]` and implements [`Validate`], which names the
//! offending key (as a dotted path) when a value is not physical.

use std::path::{Path, PathBuf};

use serde::de::DeserializeOwned;

/// Why a configuration could not be used.
#[derive(Debug, thiserror::Error)]
pub enum ConfigError {
    /// The file could not be read.
    #[error("cannot read {path}: {source}")]
    Read {
        /// The file.
        path: PathBuf,
        /// The I/O error.
        source: std::io::Error,
    },
    /// The text is not valid TOML, has an unknown key or a value of the wrong type.
    #[error("{origin}: {message}")]
    Parse {
        /// The file (or `"<inline>"`).
        origin: String,
        /// The parser's message, which names the key and the line.
        message: String,
    },
    /// A value parsed but is not physical (negative mass, zero area, NaN...).
    #[error("{origin}: `{key}` {reason}")]
    Invalid {
        /// The file (or `"<inline>"`).
        origin: String,
        /// The dotted path of the key, e.g. `cylinder.mass_kg`.
        key: String,
        /// What is wrong with it.
        reason: String,
    },
}

/// A value that can check itself after parsing: every configuration type implements it, and
/// its error names the key (dotted from the file's root once the sections prefix it).
pub trait Validate {
    /// `Err` naming the first key whose value is out of range.
    fn validate(&self) -> Result<(), Invalid>;

    /// [`Validate::validate`] with the keys prefixed by `section` (`valve` + `wn` →
    /// `valve.wn`).
    fn validate_in(&self, section: &str) -> Result<(), Invalid> {
        self.validate().map_err(|e| e.prefixed(section))
    }
}

/// A validation failure before it is tied to a file: the dotted key and the reason.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Invalid {
    /// Dotted path of the key.
    pub key: String,
    /// What is wrong.
    pub reason: String,
}

impl Invalid {
    /// A failure for `key`.
    pub fn new(key: impl Into<String>, reason: impl Into<String>) -> Self {
        Self {
            key: key.into(),
            reason: reason.into(),
        }
    }

    /// Prefixes the key with a section name: `prefixed("valve")` turns `wn` into `valve.wn`.
    pub fn prefixed(self, section: &str) -> Self {
        Self {
            key: format!("{section}.{}", self.key),
            reason: self.reason,
        }
    }
}

impl std::fmt::Display for Invalid {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "`{}` {}", self.key, self.reason)
    }
}

impl std::error::Error for Invalid {}

/// Validates a value that did not come straight from a file (settings after command-line
/// overrides, say); `origin` names it in the error, as the file's name does for
/// [`parse_toml`].
pub fn check<T: Validate + ?Sized>(value: &T, origin: &str) -> Result<(), ConfigError> {
    value.validate().map_err(|inv| ConfigError::Invalid {
        origin: origin.to_owned(),
        key: inv.key,
        reason: inv.reason,
    })
}

/// Checks that `value` is finite and strictly positive.
pub fn positive(key: &str, value: f64) -> Result<(), Invalid> {
    if !value.is_finite() {
        return Err(Invalid::new(key, format!("must be finite, got {value}")));
    }
    if value <= 0.0 {
        return Err(Invalid::new(key, format!("must be > 0, got {value}")));
    }
    Ok(())
}

/// Checks that `value` is finite and not negative.
pub fn non_negative(key: &str, value: f64) -> Result<(), Invalid> {
    if !value.is_finite() {
        return Err(Invalid::new(key, format!("must be finite, got {value}")));
    }
    if value < 0.0 {
        return Err(Invalid::new(key, format!("must be >= 0, got {value}")));
    }
    Ok(())
}

/// Checks that `value` is finite.
pub fn finite(key: &str, value: f64) -> Result<(), Invalid> {
    if value.is_finite() {
        Ok(())
    } else {
        Err(Invalid::new(key, format!("must be finite, got {value}")))
    }
}

/// Checks that `value` lies in `[lo, hi]` (and is finite).
pub fn in_range(key: &str, value: f64, lo: f64, hi: f64) -> Result<(), Invalid> {
    finite(key, value)?;
    if value < lo || value > hi {
        return Err(Invalid::new(
            key,
            format!("must be in [{lo}, {hi}], got {value}"),
        ));
    }
    Ok(())
}

/// Checks that `value` (at `key`) is finite and strictly above `other` (at `other_key`,
/// itself finite): the upper end of a range against its lower end.
pub fn above(key: &str, value: f64, other_key: &str, other: f64) -> Result<(), Invalid> {
    finite(other_key, other)?;
    finite(key, value)?;
    if value <= other {
        return Err(Invalid::new(
            key,
            format!("must be > {other_key} ({other}), got {value}"),
        ));
    }
    Ok(())
}

/// Parses TOML text into `T` and validates it. `origin` names the source in errors.
pub fn parse_toml<T: DeserializeOwned + Validate>(
    text: &str,
    origin: &str,
) -> Result<T, ConfigError> {
    let value: T = toml::from_str(text).map_err(|e| ConfigError::Parse {
        origin: origin.to_owned(),
        message: e.to_string(),
    })?;
    check(&value, origin)?;
    Ok(value)
}

/// Reads, parses and validates a TOML file.
pub fn load_toml<T: DeserializeOwned + Validate>(path: &Path) -> Result<T, ConfigError> {
    let text = std::fs::read_to_string(path).map_err(|source| ConfigError::Read {
        path: path.to_owned(),
        source,
    })?;
    parse_toml(&text, &path.display().to_string())
}

#[cfg(test)]
mod tests {
    use super::*;
    use serde::Deserialize;

    #[derive(Debug, Deserialize)]
    #[serde(deny_unknown_fields)]
    struct Demo {
        mass_kg: f64,
    }

    impl Validate for Demo {
        fn validate(&self) -> Result<(), Invalid> {
            positive("mass_kg", self.mass_kg)
        }
    }

    #[test]
    fn unknown_key_is_named() {
        let err = parse_toml::<Demo>("mass_kg = 1.0\nmas_kg = 2.0\n", "demo.toml").unwrap_err();
        let msg = err.to_string();
        assert!(msg.contains("mas_kg"), "{msg}");
        assert!(msg.contains("demo.toml"), "{msg}");
    }

    #[test]
    fn non_physical_value_is_named() {
        let err = parse_toml::<Demo>("mass_kg = -3.0\n", "demo.toml").unwrap_err();
        let msg = err.to_string();
        assert!(msg.contains("`mass_kg`") && msg.contains("> 0"), "{msg}");
    }

    #[test]
    fn nan_is_refused() {
        let err = parse_toml::<Demo>("mass_kg = nan\n", "x").unwrap_err();
        assert!(err.to_string().contains("finite"), "{err}");
    }

    #[test]
    fn checks() {
        assert!(positive("k", 0.0).is_err());
        assert!(non_negative("k", 0.0).is_ok());
        assert!(in_range("k", 2.0, 0.0, 1.0).is_err());
        assert_eq!(
            Invalid::new("wn", "bad").prefixed("valve").key,
            "valve.wn".to_owned()
        );
    }
}
