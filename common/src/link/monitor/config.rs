//! The [`LinkMonitor`](super::LinkMonitor)'s thresholds and time constants, and their bounds.

use serde::{Deserialize, Serialize};

use crate::config::{Invalid, Validate, non_negative, positive};

/// Largest accepted `loss_window` (messages); bounds the monitor's memory.
pub const MAX_LOSS_WINDOW: usize = 1_000_000;

/// Thresholds and time constants of the [`LinkMonitor`](super::LinkMonitor).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct MonitorConfig {
    /// Smoothed RTT above this (ms) makes the link Degraded.
    pub degraded_rtt_ms: f64,
    /// Jitter above this (ms) makes the link Degraded.
    pub degraded_jitter_ms: f64,
    /// Loss fraction (0..1) above this makes the link Degraded.
    pub degraded_loss_frac: f64,
    /// No message for longer than this (ms) makes the link Lost.
    pub lost_stale_ms: f64,
    /// Conditions must be good this long (ms) before Degraded → Healthy or Lost → better.
    pub recover_ms: f64,
    /// To leave Degraded each metric must be below `threshold * (1 - hysteresis_frac)`.
    pub hysteresis_frac: f64,
    /// Number of expected sequence numbers the loss fraction is computed over.
    pub loss_window: usize,
}

impl Default for MonitorConfig {
    fn default() -> Self {
        Self {
            degraded_rtt_ms: 30.0,
            degraded_jitter_ms: 5.0,
            degraded_loss_frac: 0.10,
            lost_stale_ms: 100.0,
            recover_ms: 500.0,
            hysteresis_frac: 0.2,
            loss_window: 1000,
        }
    }
}

impl Validate for MonitorConfig {
    /// Checks every field; the error names the first field out of range.
    ///
    /// Times and RTT/jitter thresholds must be finite and > 0, `degraded_loss_frac` in
    /// (0, 1], `hysteresis_frac` in [0, 1), `loss_window` in 1..=[`MAX_LOSS_WINDOW`].
    fn validate(&self) -> Result<(), Invalid> {
        positive("degraded_rtt_ms", self.degraded_rtt_ms)?;
        positive("degraded_jitter_ms", self.degraded_jitter_ms)?;
        if !(self.degraded_loss_frac > 0.0 && self.degraded_loss_frac <= 1.0) {
            return Err(Invalid::new(
                "degraded_loss_frac",
                format!("must be in (0, 1], got {}", self.degraded_loss_frac),
            ));
        }
        positive("lost_stale_ms", self.lost_stale_ms)?;
        non_negative("recover_ms", self.recover_ms)?;
        if !(self.hysteresis_frac >= 0.0 && self.hysteresis_frac < 1.0) {
            return Err(Invalid::new(
                "hysteresis_frac",
                format!("must be in [0, 1), got {}", self.hysteresis_frac),
            ));
        }
        if self.loss_window == 0 || self.loss_window > MAX_LOSS_WINDOW {
            return Err(Invalid::new(
                "loss_window",
                format!("must be in 1..={MAX_LOSS_WINDOW}, got {}", self.loss_window),
            ));
        }
        Ok(())
    }
}

impl MonitorConfig {
    /// A copy where every invalid field is replaced by its default (never panics).
    pub(super) fn sanitized(&self) -> Self {
        let d = Self::default();
        let mut c = *self;
        macro_rules! fix {
            ($field:ident) => {
                if let Err(e) = c.validate() {
                    if e.key == stringify!($field) {
                        c.$field = d.$field;
                    }
                }
            };
        }
        fix!(degraded_rtt_ms);
        fix!(degraded_jitter_ms);
        fix!(degraded_loss_frac);
        fix!(lost_stale_ms);
        fix!(recover_ms);
        fix!(hysteresis_frac);
        fix!(loss_window);
        c
    }
}
