//! Dynamic pressure feedback for the stop and the hold: damps the hydraulic resonance.
//!
//! The oil column and the moving mass form a lightly damped mode (about 13–18 Hz on this
//! axis, damping ratio ≈ 0.02 with the paper's parameters): a stop that cuts the flow
//! abruptly makes the piston ring for half a second. The paper's PID cannot damp it (it
//! sees position only). The classical remedy is high-passed load-pressure feedback,
//! `u_d = −K·HP(F_L)` with `F_L = p1·A1 − p2·A2` and `HP(s) = τs/(1 + τs)`: it acts like a
//! leakage across the piston at the resonance and vanishes in steady state, so the hold
//! position is unaffected. Used only while Stopping and Holding (the tracking loop, and
//! therefore the tuner's model of it, is the paper's PID alone). Pure.

use serde::{Deserialize, Serialize};
use teleop_common::config::{Invalid, Validate, non_negative, positive};

/// Settings.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct DampingConfig {
    /// Gain K [V/N] (0 turns it off).
    pub gain_v_per_n: f64,
    /// High-pass time constant τ \[s\].
    pub tau_s: f64,
    /// Output clamp \[V\].
    pub max_v: f64,
}

impl Default for DampingConfig {
    fn default() -> Self {
        Self {
            gain_v_per_n: 4e-4,
            tau_s: 0.12,
            max_v: 3.0,
        }
    }
}

impl Validate for DampingConfig {
    fn validate(&self) -> Result<(), Invalid> {
        non_negative("gain_v_per_n", self.gain_v_per_n)?;
        positive("tau_s", self.tau_s)?;
        non_negative("max_v", self.max_v)
    }
}

/// The filter state.
#[derive(Debug, Clone, PartialEq)]
pub struct PressureDamper {
    cfg: DampingConfig,
    prev_f_n: Option<f64>,
    hp_n: f64,
}

impl PressureDamper {
    /// A damper at rest.
    pub fn new(cfg: DampingConfig) -> Self {
        Self {
            cfg,
            prev_f_n: None,
            hp_n: 0.0,
        }
    }

    /// Forgets the filter state (the next call starts without a kick).
    pub fn reset(&mut self) {
        self.prev_f_n = None;
        self.hp_n = 0.0;
    }

    /// One tick: load force `f_load_n` (p1·A1 − p2·A2); returns the valve correction \[V\].
    pub fn update(&mut self, f_load_n: f64, dt_s: f64) -> f64 {
        if !f_load_n.is_finite() || !dt_s.is_finite() || dt_s <= 0.0 {
            return 0.0;
        }
        let prev = self.prev_f_n.unwrap_or(f_load_n);
        self.prev_f_n = Some(f_load_n);
        // Discrete first-order high-pass (backward Euler).
        let a = self.cfg.tau_s / (self.cfg.tau_s + dt_s);
        self.hp_n = a * (self.hp_n + f_load_n - prev);
        (-self.cfg.gain_v_per_n * self.hp_n).clamp(-self.cfg.max_v, self.cfg.max_v)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn vanishes_in_steady_state_and_opposes_changes() {
        let mut d = PressureDamper::new(DampingConfig::default());
        assert_eq!(d.update(1000.0, 1e-3), 0.0, "no kick on the first call");
        let u = d.update(1100.0, 1e-3);
        assert!(u < 0.0, "rising load force: negative correction, {u}");
        let mut last = u;
        // 20 time constants later it has vanished.
        let ticks = (20.0 * DampingConfig::default().tau_s / 1e-3) as usize;
        for _ in 0..ticks {
            last = d.update(1100.0, 1e-3);
        }
        assert!(last.abs() < 1e-6, "{last}");
        assert_eq!(d.update(f64::NAN, 1e-3), 0.0);
    }
}
