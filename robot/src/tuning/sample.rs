//! What the tuner and the re-identifier take from the loop, tick by tick: one type for both.

use crate::control::{Gains, Pid};
use crate::hydraulics::{CommandPath, HydraulicState};
use crate::plant::Measurement;

/// One tick of the servo loop as the tuner and the re-identifier see it: the sensors, the
/// command, the controller's state and the one state observer's estimate.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LoopSample {
    /// Loop time at the tick's start \[s\].
    pub t_s: f64,
    /// The setpoint the servo tracks (the tuner's reference) \[m\].
    pub ref_m: f64,
    /// The sensors.
    pub meas: Measurement,
    /// The valve command applied from them \[V\].
    pub u_v: f64,
    /// The controller's state before this tick's update.
    pub pid: Pid,
    /// Whether the servo is tracking the operator (Armed or SpeedLimited).
    pub tracking: bool,
    /// The gains in the loop this tick.
    pub gains: Gains,
    /// The state observer's estimate of the full model state at the tick's start.
    pub estimate: HydraulicState,
    /// The command path as the observer has followed the real commands, at the tick's start.
    pub drive: CommandPath,
}

/// A sample at rest at mid-stroke, tick `k` of 1 ms, the reference creeping at 10 mm/s: for
/// the tests of the windows and the core.
#[cfg(test)]
pub(crate) fn test_sample(k: usize, gains: Gains) -> LoopSample {
    let m = crate::hydraulics::HydraulicModel::new(crate::hydraulics::HydraulicParams::default());
    let t_s = k as f64 * 1e-3;
    let x_m = 0.5;
    let meas = crate::plant::Measurement {
        x_m,
        v_mps: 0.0,
        p1_pa: 5e6,
        p2_pa: 5e6,
        ps_pa: 14e6,
        us_v: 0.0,
        force_n: 0.0,
        force_saturated: false,
    };
    LoopSample {
        t_s,
        ref_m: x_m + 0.01 * t_s,
        meas,
        u_v: 0.0,
        pid: Pid::new(crate::control::PidConfig::default()),
        tracking: true,
        gains,
        estimate: m.rest_state_at_supply(x_m, meas.ps_pa),
        drive: CommandPath::new(m.params().drive, m.params().valve.u_max_v),
    }
}
