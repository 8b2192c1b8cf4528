//! The valve command of one tick, from the safety supervisor's output: the paper's PID on the
//! setpoint, plus pressure feedback while stopping or holding, or the valve centred in a
//! category-0 fault. Pure; the 1 kHz loop and the tests share it.

use super::damping::{DampingConfig, PressureDamper};
use super::safety::{SafetyOutput, SafetyState};
use super::{Gains, Pid, PidConfig};
use crate::plant::Measurement;

/// PID and stop damping, with the piston areas for the load force.
#[derive(Debug, Clone, PartialEq)]
pub struct Servo {
    pid: Pid,
    damper: PressureDamper,
    a1_m2: f64,
    a2_m2: f64,
    u_max_v: f64,
}

impl Servo {
    /// A servo at rest; `areas_m2` = (A1, A2).
    pub fn new(pid: PidConfig, damping: DampingConfig, areas_m2: (f64, f64)) -> Self {
        Self {
            u_max_v: pid.u_max_v,
            pid: Pid::new(pid),
            damper: PressureDamper::new(damping),
            a1_m2: areas_m2.0,
            a2_m2: areas_m2.1,
        }
    }

    /// The controller's state (what the shadow simulator starts a window from).
    pub fn pid(&self) -> &Pid {
        &self.pid
    }

    /// The valve command for this tick [V].
    pub fn update(
        &mut self,
        gains: &Gains,
        out: &SafetyOutput,
        meas: &Measurement,
        dt_s: f64,
    ) -> f64 {
        let stopping = matches!(out.state, SafetyState::Stopping | SafetyState::Holding);
        let u_damp = if stopping {
            self.damper
                .update(meas.p1_pa * self.a1_m2 - meas.p2_pa * self.a2_m2, dt_s)
        } else {
            self.damper.reset();
            0.0
        };
        if out.valve_centre {
            self.pid.reset();
            return 0.0;
        }
        let u = self.pid.update(gains, out.setpoint_m - meas.x_m, dt_s).u_v + u_damp;
        u.clamp(-self.u_max_v, self.u_max_v)
    }
}
