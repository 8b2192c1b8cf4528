//! The valve command of one tick, from the safety supervisor's output: the paper's PID on the
//! setpoint, or while stopping and holding the stop servo, or the valve centred in a
//! category-0 fault. Pure; the 1 kHz loop and the tests share it.
//!
//! The stop servo (Stopping and Holding) is the same PID state (its integral carries the
//! valve's offset) with gains of its own, `hold_gains` (the tracking gains are whatever the
//! tuner last switched to; a stop must not depend on them), plus:
//! - a velocity feed-forward of the stop's setpoint velocity (taken `ff_lead_s` ahead),
//!   scaled by the valve-to-velocity ratio observed at the stop's first tick
//!   (`(u − integral) / v` of the tick before), so the valve closes along the stop's S-curve
//!   instead of at once when the error is re-based to zero (the supervisor restarts the
//!   setpoint at the measured position);
//! - no derivative kick at that re-basing;
//! - the high-passed load-pressure feedback of [`PressureDamper`].
//!
//! `tests/stop_on_rig.rs` checks it on the emulated rig (3 gain sets × 13 stop instants of a
//! 0.31 m/s sine): standstill (< 2 mm/s for 50 ms) within 200 ms of the stop (300 ms at half
//! supply pressure), at most 2 mm past the hold point, stopping distance at most 22 mm. The
//! paper's PID alone with a plain 4 m/s² ramp does not meet these (figures:
//! docs/MEASUREMENTS.md).

use serde::{Deserialize, Serialize};
use teleop_common::config::{Invalid, Validate, in_range};

use super::damping::{DampingConfig, PressureDamper};
use super::safety::{SafetyOutput, SafetyState};
use super::{Gains, Pid, PidConfig};
use crate::plant::Measurement;

/// The stop servo's settings.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct StopServoConfig {
    /// PID gains while Stopping and Holding.
    pub hold_gains: Gains,
    /// Velocity feed-forward of the stop's setpoint velocity (observed valve gain).
    pub feed_forward: bool,
    /// Lead of the feed-forward \[s\]: it uses the setpoint velocity `lead` ahead,
    /// `v_sp + lead·a_sp`, for the valve-to-motion lag (valve, oil compression), so the
    /// piston does not overrun the end of the S-curve. 0: none.
    pub ff_lead_s: f64,
}

impl Validate for StopServoConfig {
    fn validate(&self) -> Result<(), Invalid> {
        self.hold_gains.validate_in("hold_gains")?;
        in_range("ff_lead_s", self.ff_lead_s, 0.0, MAX_FF_LEAD_S)
    }
}

impl Default for StopServoConfig {
    fn default() -> Self {
        Self {
            hold_gains: Gains {
                k1: 180.0,
                k2: 0.3,
                k3: 2.0,
            },
            feed_forward: true,
            ff_lead_s: 0.006,
        }
    }
}

/// Largest accepted [`StopServoConfig::ff_lead_s`] \[s\].
pub const MAX_FF_LEAD_S: f64 = 0.05;

/// Largest feed-forward gain taken from the observed valve-to-velocity ratio [V·s/m]
/// (about 3× the nominal 1/Kq of the slower, retracting direction).
const MAX_FF_V_S_PER_M: f64 = 40.0;
/// Below this measured speed at the stop's start there is no ratio to observe [m/s].
const MIN_FF_SPEED_MPS: f64 = 0.01;

/// PID and stop servo, with the piston areas for the load force.
#[derive(Debug, Clone, PartialEq)]
pub struct Servo {
    pid: Pid,
    damper: PressureDamper,
    stop: StopServoConfig,
    a1_m2: f64,
    a2_m2: f64,
    u_max_v: f64,
    /// The last valve command [V].
    u_last_v: f64,
    /// Feed-forward gain of the stop in progress [V·s/m].
    ff_v_s_per_m: f64,
    /// The stop's setpoint velocity of the last tick [m/s].
    vsp_last_mps: f64,
}

impl Servo {
    /// A servo at rest; `areas_m2` = (A1, A2).
    pub fn new(
        pid: PidConfig,
        damping: DampingConfig,
        stop: StopServoConfig,
        areas_m2: (f64, f64),
    ) -> Self {
        Self {
            u_max_v: pid.u_max_v,
            pid: Pid::new(pid),
            damper: PressureDamper::new(damping),
            stop,
            a1_m2: areas_m2.0,
            a2_m2: areas_m2.1,
            u_last_v: 0.0,
            ff_v_s_per_m: 0.0,
            vsp_last_mps: 0.0,
        }
    }

    /// The controller's state (what the shadow simulator starts a window from).
    pub fn pid(&self) -> &Pid {
        &self.pid
    }

    /// The valve command for this tick \[V\].
    pub fn update(
        &mut self,
        gains: &Gains,
        out: &SafetyOutput,
        meas: &Measurement,
        dt_s: f64,
    ) -> f64 {
        let stopping = matches!(out.state, SafetyState::Stopping | SafetyState::Holding);
        let e_m = out.setpoint_m - meas.x_m;
        if matches!(out.transition, Some((_, SafetyState::Stopping, _))) {
            // The stop began this tick: the supervisor re-based the setpoint on the measured
            // position. Observe the valve-to-velocity ratio of the motion being stopped.
            let drive_v = self.u_last_v - self.pid.integral_v();
            let v = meas.v_mps;
            self.ff_v_s_per_m = if self.stop.feed_forward
                && v.is_finite()
                && v.abs() >= MIN_FF_SPEED_MPS
                && drive_v * v > 0.0
            {
                (drive_v / v).min(MAX_FF_V_S_PER_M)
            } else {
                0.0
            };
            self.pid.rebase(e_m);
            self.vsp_last_mps = out.setpoint_vel_mps;
        }
        let u_damp = if stopping {
            self.damper
                .update(meas.p1_pa * self.a1_m2 - meas.p2_pa * self.a2_m2, dt_s)
        } else {
            self.damper.reset();
            0.0
        };
        if out.valve_centre {
            self.pid.reset();
            self.u_last_v = 0.0;
            return 0.0;
        }
        let u = if stopping {
            // The setpoint's acceleration, for the lead (the S-curve's is continuous).
            let a_sp_mps2 = if dt_s > 0.0 {
                (out.setpoint_vel_mps - self.vsp_last_mps) / dt_s
            } else {
                0.0
            };
            self.vsp_last_mps = out.setpoint_vel_mps;
            let u_ff = self.ff_v_s_per_m * (out.setpoint_vel_mps + self.stop.ff_lead_s * a_sp_mps2);
            self.pid.update(&self.stop.hold_gains, e_m, dt_s).u_v + u_ff + u_damp
        } else {
            self.pid.update(gains, e_m, dt_s).u_v
        };
        let u = if u.is_finite() {
            u.clamp(-self.u_max_v, self.u_max_v)
        } else {
            0.0
        };
        self.u_last_v = u;
        u
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::control::safety::SafetyReason;

    fn meas(x_m: f64, v_mps: f64) -> Measurement {
        Measurement {
            x_m,
            v_mps,
            p1_pa: 5e6,
            p2_pa: 9e6,
            ps_pa: 14e6,
            us_v: 0.0,
            force_n: 0.0,
            force_saturated: false,
        }
    }

    fn out(state: SafetyState, sp_m: f64, vsp_mps: f64, start: bool) -> SafetyOutput {
        SafetyOutput {
            state,
            reason: SafetyReason::StaleCommand,
            setpoint_m: sp_m,
            setpoint_vel_mps: vsp_mps,
            valve_centre: false,
            transition: start.then_some((
                SafetyState::Armed,
                SafetyState::Stopping,
                SafetyReason::StaleCommand,
            )),
        }
    }

    /// The stop's feed-forward: the observed valve-to-velocity ratio times the setpoint
    /// velocity `ff_lead_s` ahead. Without damping and with zero hold gains only it remains.
    #[test]
    fn stop_feed_forward_uses_the_observed_ratio_and_the_lead() {
        let pid = PidConfig::default();
        let damping = DampingConfig {
            gain_v_per_n: 0.0,
            ..DampingConfig::default()
        };
        let zero = Gains {
            k1: 0.0,
            k2: 0.0,
            k3: 0.0,
        };
        for lead_s in [0.0, 0.006] {
            let stop = StopServoConfig {
                hold_gains: zero,
                feed_forward: true,
                ff_lead_s: lead_s,
            };
            let mut s = Servo::new(pid, damping, stop, (8e-4, 4e-4));
            // Tracking at 0.2 m/s with 2 V (P only, no integral): ratio 10 V·s/m.
            let g = Gains {
                k1: 1000.0,
                k2: 0.0,
                k3: 0.0,
            };
            let u = s.update(
                &g,
                &out(SafetyState::Armed, 0.502, 0.2, false),
                &meas(0.5, 0.2),
                1e-3,
            );
            assert!((u - 2.0).abs() < 1e-9, "{u}");
            // The stop begins: re-based, the setpoint velocity still 0.2 m/s (no lead yet).
            let u0 = s.update(
                &zero,
                &out(SafetyState::Stopping, 0.5, 0.2, true),
                &meas(0.5, 0.2),
                1e-3,
            );
            assert!((u0 - 2.0).abs() < 1e-9, "{u0}");
            // Decelerating at 8 m/s²: 0.192 m/s, a = −8: u = 10·(0.192 − 8·lead).
            let u1 = s.update(
                &zero,
                &out(SafetyState::Stopping, 0.5002, 0.192, false),
                &meas(0.5002, 0.19),
                1e-3,
            );
            let want = 10.0 * (0.192 - 8.0 * lead_s);
            assert!((u1 - want).abs() < 1e-9, "lead {lead_s}: {u1} vs {want}");
        }
    }
}
