//! The end of control at a stop request, pure: when the loop may centre the valve and stop.
//!
//! A stop request (a signal, the run time running out, a panicked thread) sets the
//! supervisor's `shutdown` input: an armed axis makes its category-2 stop (Stopping →
//! Holding, reason ShutdownStop). [`Shutdown::step`] watches the measured position and tells
//! the loop when control may end:
//!
//! * **Controlled**: the supervisor is Holding or Disarmed and the piston has stood still
//!   for `settle_ms`: over that window, the measured position moved less than
//!   `standstill_mps · STEP_S` in every `STEP_S` (10 ms), i.e. its speed smoothed over 10 ms
//!   stayed below `standstill_mps` throughout (judged on the position, whose noise is a few
//!   µm, not on the velocity sensor, whose noise is about the threshold);
//! * **Forced**: a second request came (the valve is centred at once);
//! * **Faulted**: the supervisor is Faulted (its valve is centred already);
//! * **NoStandstill**: `max_stop_ms` passed without the above (the valve is centred anyway
//!   and the figures say so).
//!
//! The loop then calls `Plant::safe_state` (valve centred) and ends. Times are loop times
//! \[s\]; no clock is read. The position window is allocated at construction, never in the loop.

use serde::{Deserialize, Serialize};
use teleop_common::config::{Invalid, Validate, in_range};
use teleop_common::msg::SafetyState;
use teleop_common::shutdown::StopCause;

/// The span over which the position's speed is smoothed in the standstill test \[s\].
pub const STEP_S: f64 = 0.01;

/// How the end of control is judged.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct ShutdownConfig {
    /// Standstill: average speed below this over `settle_ms` [m/s] (as the stop figures).
    pub standstill_mps: f64,
    /// How long the piston must stand still before the valve is centred \[ms\].
    pub settle_ms: f64,
    /// Most time from the request to the valve centred \[ms\]: past it the valve is centred
    /// whatever the piston does (the default, 1 s, is well above the 300 ms that
    /// `tests/stop_on_rig.rs` allows at half supply, leaving room for a slower rig).
    pub max_stop_ms: f64,
    /// Most time from the valve centred to the station's exit \[ms\]: the threads, the
    /// recording and the Zenoh session get this long to finish, then the station exits
    /// without them.
    pub exit_ms: f64,
}

impl Default for ShutdownConfig {
    fn default() -> Self {
        Self {
            standstill_mps: 0.002,
            settle_ms: 50.0,
            max_stop_ms: 1000.0,
            exit_ms: 500.0,
        }
    }
}

impl Validate for ShutdownConfig {
    fn validate(&self) -> Result<(), Invalid> {
        in_range("standstill_mps", self.standstill_mps, 1e-5, 0.1)?;
        in_range("settle_ms", self.settle_ms, 1.0, 1000.0)?;
        in_range("max_stop_ms", self.max_stop_ms, 10.0, 60_000.0)?;
        if self.max_stop_ms <= self.settle_ms {
            return Err(Invalid::new("max_stop_ms", "must exceed settle_ms"));
        }
        in_range("exit_ms", self.exit_ms, 50.0, 60_000.0)
    }
}

pub use teleop_common::schema::{ShutdownFigures, ShutdownOutcome};

/// What [`Shutdown::step`] looks at in one tick.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ShutdownInput {
    /// Loop time \[s\].
    pub t_s: f64,
    /// Stop requests so far.
    pub requests: u32,
    /// The first request's cause.
    pub cause: StopCause,
    /// The supervisor's state before this tick.
    pub state_before: SafetyState,
    /// The supervisor's state after this tick.
    pub state: SafetyState,
    /// Measured position \[m\].
    pub x_m: f64,
    /// Measured velocity [m/s].
    pub v_mps: f64,
}

#[derive(Debug, Clone, Copy, PartialEq)]
struct Request {
    cause: StopCause,
    t_s: f64,
    state: SafetyState,
    x_m: f64,
    v_mps: f64,
}

/// Watches the end of control; see the [module docs](self).
#[derive(Debug, Clone)]
pub struct Shutdown {
    cfg: ShutdownConfig,
    period_s: f64,
    /// Measured positions of the last `settle` ticks, a ring (allocated once).
    window_m: Vec<f64>,
    next: usize,
    filled: usize,
    request: Option<Request>,
}

impl Shutdown {
    /// A watcher for a loop of period `period_s` (invalid settings replaced by defaults).
    pub fn new(cfg: ShutdownConfig, period_s: f64) -> Self {
        let cfg = if cfg.validate().is_ok() {
            cfg
        } else {
            ShutdownConfig::default()
        };
        let period_s = if period_s.is_finite() && period_s > 0.0 {
            period_s
        } else {
            1e-3
        };
        let n = ((cfg.settle_ms * 1e-3 / period_s).round() as usize).max(1) + 1;
        Self {
            cfg,
            period_s,
            window_m: vec![0.0; n],
            next: 0,
            filled: 0,
            request: None,
        }
    }

    /// The settings in use.
    pub fn config(&self) -> &ShutdownConfig {
        &self.cfg
    }

    /// Whether a request was seen.
    pub fn requested(&self) -> bool {
        self.request.is_some()
    }

    /// Whether the position window shows a standstill: every `lag` ticks apart, the
    /// positions differ by at most `standstill_mps · lag · period`.
    fn still(&self) -> bool {
        let n = self.window_m.len();
        if self.filled < n {
            return false;
        }
        let lag = ((STEP_S / self.period_s).round() as usize).clamp(1, n - 1);
        let limit_m = self.cfg.standstill_mps * lag as f64 * self.period_s;
        (lag..n).all(|i| {
            let a = self.window_m[(self.next + i) % n];
            let b = self.window_m[(self.next + i - lag) % n];
            (a - b).abs() <= limit_m
        })
    }

    /// One tick; returns the figures when control must end this tick: centre the valve.
    pub fn step(&mut self, input: &ShutdownInput) -> Option<ShutdownFigures> {
        let ShutdownInput {
            t_s,
            requests,
            cause,
            state_before,
            state,
            x_m,
            v_mps,
        } = *input;
        if x_m.is_finite() {
            self.window_m[self.next] = x_m;
            self.next = (self.next + 1) % self.window_m.len();
            self.filled = (self.filled + 1).min(self.window_m.len());
        } else {
            // A sensor fault breaks the window (and faults the supervisor).
            self.filled = 0;
        }
        if requests == 0 {
            return None;
        }
        let req = *self.request.get_or_insert(Request {
            cause,
            t_s,
            state: state_before,
            x_m,
            v_mps,
        });
        let elapsed_ms = (t_s - req.t_s) * 1e3;
        let still = self.still();
        let outcome = if requests >= 2 {
            ShutdownOutcome::Forced
        } else if state == SafetyState::Faulted {
            ShutdownOutcome::Faulted
        } else if still && matches!(state, SafetyState::Holding | SafetyState::Disarmed) {
            ShutdownOutcome::Controlled
        } else if elapsed_ms >= self.cfg.max_stop_ms {
            ShutdownOutcome::NoStandstill
        } else {
            return None;
        };
        let standstill_ms = (outcome == ShutdownOutcome::Controlled)
            .then(|| (elapsed_ms - self.cfg.settle_ms).max(0.0));
        Some(ShutdownFigures {
            cause: req.cause,
            requests,
            requested_at_s: req.t_s,
            state_at_request: req.state,
            x_at_request_m: req.x_m,
            v_at_request_mps: req.v_mps,
            standstill_ms,
            stop_ms: elapsed_ms,
            x_at_safe_m: x_m,
            outcome,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const DT: f64 = 1e-3;

    /// Ticks `n` times from tick `k0` with position `x(k)`; returns the first figures.
    fn run(
        s: &mut Shutdown,
        k0: usize,
        n: usize,
        requests: u32,
        state: SafetyState,
        x: impl Fn(usize) -> f64,
    ) -> Option<(usize, ShutdownFigures)> {
        (k0..k0 + n).find_map(|k| {
            s.step(&ShutdownInput {
                t_s: k as f64 * DT,
                requests,
                cause: StopCause::Sigterm,
                state_before: state,
                state,
                x_m: x(k),
                v_mps: 0.0,
            })
            .map(|f| (k, f))
        })
    }

    #[test]
    fn no_request_never_ends_control() {
        let mut s = Shutdown::new(ShutdownConfig::default(), DT);
        assert!(run(&mut s, 0, 5000, 0, SafetyState::Holding, |_| 0.5).is_none());
        assert!(!s.requested());
    }

    #[test]
    fn controlled_after_the_settle_window_of_a_still_hold() {
        let mut s = Shutdown::new(ShutdownConfig::default(), DT);
        // Moving at 0.3 m/s while Stopping for 100 ticks, then still and Holding.
        let moving = |k: usize| 0.3 * k as f64 * DT;
        assert!(run(&mut s, 0, 100, 1, SafetyState::Stopping, moving).is_none());
        let x_end = moving(99);
        // Noise of 8 µm peak to peak does not hide the standstill (20 µm allowed per 10 ms).
        let (k, f) = run(&mut s, 100, 1000, 1, SafetyState::Holding, |k| {
            x_end + if k % 2 == 0 { 4e-6 } else { -4e-6 }
        })
        .unwrap();
        assert_eq!(f.outcome, ShutdownOutcome::Controlled);
        assert_eq!(f.state_at_request, SafetyState::Stopping);
        assert_eq!(f.cause, StopCause::Sigterm);
        // The window holds 51 positions; the piston reached x_end at tick 99, so the first
        // all-still window is ticks 99..=149.
        assert_eq!(k, 149);
        assert!((f.stop_ms - 149.0).abs() < 1e-6, "{f:?}");
        assert!((f.standstill_ms.unwrap() - 99.0).abs() < 1e-6, "{f:?}");
        // A 1 mm step inside a still window is motion: the window starts again after it.
        let mut s = Shutdown::new(ShutdownConfig::default(), DT);
        let (k, _) = run(&mut s, 0, 1000, 1, SafetyState::Holding, |k| {
            if k < 30 { 0.5 } else { 0.501 }
        })
        .unwrap();
        assert_eq!(k, 80);
    }

    #[test]
    fn creeping_faster_than_the_threshold_is_not_still() {
        let mut s = Shutdown::new(ShutdownConfig::default(), DT);
        // 3 mm/s creep while Holding: never still, so the bound ends it.
        let (k, f) = run(&mut s, 0, 2000, 1, SafetyState::Holding, |k| {
            0.5 + 0.003 * k as f64 * DT
        })
        .unwrap();
        assert_eq!(f.outcome, ShutdownOutcome::NoStandstill);
        assert_eq!(k, 1000);
        assert_eq!(f.standstill_ms, None);
        // 1 mm/s creep is a standstill by the 2 mm/s threshold.
        let mut s = Shutdown::new(ShutdownConfig::default(), DT);
        let (_, f) = run(&mut s, 0, 2000, 1, SafetyState::Holding, |k| {
            0.5 + 0.001 * k as f64 * DT
        })
        .unwrap();
        assert_eq!(f.outcome, ShutdownOutcome::Controlled);
    }

    #[test]
    fn a_still_axis_must_also_be_holding_or_disarmed() {
        let mut s = Shutdown::new(ShutdownConfig::default(), DT);
        // Still but Armed (the supervisor has not stopped yet) or Stopping: wait.
        assert!(run(&mut s, 0, 200, 1, SafetyState::Armed, |_| 0.5).is_none());
        assert!(run(&mut s, 200, 200, 1, SafetyState::Stopping, |_| 0.5).is_none());
        let (k, f) = run(&mut s, 400, 10, 1, SafetyState::Disarmed, |_| 0.5).unwrap();
        assert_eq!((k, f.outcome), (400, ShutdownOutcome::Controlled));
    }

    #[test]
    fn a_second_request_or_a_fault_ends_at_once() {
        let mut s = Shutdown::new(ShutdownConfig::default(), DT);
        let moving = |k: usize| 0.3 * k as f64 * DT;
        assert!(run(&mut s, 0, 30, 1, SafetyState::Stopping, moving).is_none());
        let (k, f) = run(&mut s, 30, 10, 2, SafetyState::Stopping, moving).unwrap();
        assert_eq!((k, f.outcome, f.requests), (30, ShutdownOutcome::Forced, 2));
        assert!((f.stop_ms - 30.0).abs() < 1e-6);
        let mut s = Shutdown::new(ShutdownConfig::default(), DT);
        let (k, f) = run(&mut s, 0, 10, 1, SafetyState::Faulted, moving).unwrap();
        assert_eq!((k, f.outcome), (0, ShutdownOutcome::Faulted));
    }

    #[test]
    fn a_sensor_fault_restarts_the_window_and_bad_settings_fall_back() {
        let mut s = Shutdown::new(ShutdownConfig::default(), DT);
        assert!(run(&mut s, 0, 40, 1, SafetyState::Holding, |_| 0.5).is_none());
        assert!(
            s.step(&ShutdownInput {
                t_s: 0.04,
                requests: 1,
                cause: StopCause::Sigint,
                state_before: SafetyState::Holding,
                state: SafetyState::Holding,
                x_m: f64::NAN,
                v_mps: 0.0,
            })
            .is_none()
        );
        let (k, _) = run(&mut s, 41, 100, 1, SafetyState::Holding, |_| 0.5).unwrap();
        assert_eq!(k, 91);
        let bad = ShutdownConfig {
            settle_ms: -1.0,
            ..ShutdownConfig::default()
        };
        assert!(bad.validate().is_err());
        assert_eq!(Shutdown::new(bad, DT).config(), &ShutdownConfig::default());
        let bad = ShutdownConfig {
            max_stop_ms: 20.0,
            ..ShutdownConfig::default()
        };
        assert_eq!(bad.validate().unwrap_err().key, "max_stop_ms");
    }
}
