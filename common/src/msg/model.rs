//! The shadow simulator's model after each online re-identification update
//! ([`ModelReport`]): what the update did, where the starting parameters came from, and the
//! re-identified parameters with their intervals.

use serde::{Deserialize, Serialize};

use super::checks::{InvalidValue, non_negative, positive, require};

/// Most parameters a [`ModelReport`] carries.
pub const MAX_MODEL_PARAMS: usize = 8;

/// Longest parameter key in a [`ModelReport`] (bytes).
pub const MAX_MODEL_KEY_BYTES: usize = 64;

/// What one online re-identification update did to the shadow simulator.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub enum ModelOutcome {
    /// The posterior moved to the window's, but the shadow keeps its parameters (they lie
    /// within the new intervals, or the new mode does not predict the window better).
    Kept,
    /// The shadow's parameters changed to the new mode.
    Swapped,
    /// The window could not be used (its replay diverged: a fault, a contact, a stop); the
    /// posterior did not move.
    Skipped,
    /// No update yet: the shadow runs the parameters it started with (sent until the first
    /// update, and throughout when re-identification is off).
    Fixed,
}

/// Where the shadow's starting parameters came from.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub enum ModelSource {
    /// The rig's nominal plant file.
    Nominal,
    /// A plant file of its own (`--shadow-params`, e.g. `identify`'s `identified.toml`).
    Identified,
}

/// One re-identified parameter in a [`ModelReport`].
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ModelParam {
    /// The plant file's key (e.g. `leakage.li_m3_per_s_pa`), at most
    /// [`MAX_MODEL_KEY_BYTES`] bytes.
    pub key: String,
    /// Posterior mode after the update (SI units of the key), finite and > 0.
    pub value: f64,
    /// Lower end of its 95 % interval, finite, > 0 and <= `value`.
    pub q025: f64,
    /// Upper end of its 95 % interval, finite and >= `value`.
    pub q975: f64,
    /// The value the shadow simulator runs after the update (from the tuner's next search
    /// on), finite and > 0.
    pub shadow: f64,
}

/// The shadow simulator's model, one per online re-identification update, and the newest
/// again every status period (so that an operator who joins late sees it; `update` tells a
/// repeat from a new one) (robot → operator).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ModelReport {
    /// End of the window the update took (s, robot loop time), >= 0.
    pub t_s: f64,
    /// Updates of the posterior so far, this one included (a skipped window adds none).
    pub update: u64,
    /// Version of the shadow's parameters: the number of swaps so far.
    pub version: u64,
    /// What this update did.
    pub outcome: ModelOutcome,
    /// Where the shadow's starting parameters came from.
    pub source: ModelSource,
    /// Whether the station re-identifies the shadow online.
    pub reidentifying: bool,
    /// Length of the window (s), >= 0.
    pub window_s: f64,
    /// Wall time the update took on its thread (ms), >= 0.
    pub busy_ms: f64,
    /// The re-identified parameters, at most [`MAX_MODEL_PARAMS`].
    pub params: Vec<ModelParam>,
}

impl ModelReport {
    /// Checks the times are finite and >= 0, at most [`MAX_MODEL_PARAMS`] parameters, each
    /// key non-empty and at most [`MAX_MODEL_KEY_BYTES`] bytes, each value, interval end and
    /// shadow value finite and > 0 with `q025 <= value <= q975`.
    pub fn validate(&self) -> Result<(), InvalidValue> {
        non_negative("model.t_s", self.t_s)?;
        non_negative("model.window_s", self.window_s)?;
        non_negative("model.busy_ms", self.busy_ms)?;
        require("model.params", self.params.len() <= MAX_MODEL_PARAMS)?;
        self.params.iter().try_for_each(ModelParam::validate)
    }
}

impl ModelParam {
    /// Checks the key's length, each value finite and > 0 and the mode inside its interval.
    fn validate(&self) -> Result<(), InvalidValue> {
        require(
            "model.params.key",
            !self.key.is_empty() && self.key.len() <= MAX_MODEL_KEY_BYTES,
        )?;
        let v = positive("model.params.value", self.value)?;
        let lo = positive("model.params.q025", self.q025)?;
        let hi = positive("model.params.q975", self.q975)?;
        positive("model.params.shadow", self.shadow)?;
        require("model.params.interval", lo <= v && v <= hi)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn model_report_checked() {
        let param = |value: f64, q025: f64, q975: f64| ModelParam {
            key: "leakage.li_m3_per_s_pa".into(),
            value,
            q025,
            q975,
            shadow: value,
        };
        let mut m = ModelReport {
            t_s: 4.0,
            update: 2,
            version: 1,
            outcome: ModelOutcome::Swapped,
            source: ModelSource::Identified,
            reidentifying: true,
            window_s: 2.0,
            busy_ms: 21.0,
            params: vec![param(1e-12, 9e-13, 1.1e-12)],
        };
        assert_eq!(m.validate(), Ok(()));
        let field = |m: &ModelReport| match m.validate() {
            Err(InvalidValue::OutOfRange { field }) | Err(InvalidValue::NonFinite { field }) => {
                field
            }
            other => panic!("expected a refusal, got {other:?}"),
        };
        m.params[0] = param(1e-12, 1.2e-12, 1.3e-12);
        assert_eq!(field(&m), "model.params.interval");
        m.params[0] = param(0.0, 0.0, 1.0);
        assert_eq!(field(&m), "model.params.value");
        m.params[0] = param(1.0, f64::NAN, 2.0);
        assert_eq!(field(&m), "model.params.q025");
        m.params[0] = param(1.0, 0.5, 2.0);
        m.params[0].key = "k".repeat(MAX_MODEL_KEY_BYTES + 1);
        assert_eq!(field(&m), "model.params.key");
        m.params = vec![param(1.0, 0.5, 2.0); MAX_MODEL_PARAMS + 1];
        assert_eq!(field(&m), "model.params");
        m.params.truncate(MAX_MODEL_PARAMS);
        assert_eq!(m.validate(), Ok(()));
        m.busy_ms = -1.0;
        assert_eq!(field(&m), "model.busy_ms");
    }
}
