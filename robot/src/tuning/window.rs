//! A finished window of the real loop as the shadow replays it: the estimated plant state,
//! the controller's and the command path's state at its start, and tick by tick the
//! reference and the measured disturbances (supply pressure, contact force).

use teleop_common::schema::JudgedWindow;

use crate::control::{Gains, Pid, PidConfig};
#[cfg(test)]
use crate::hydraulics::HydraulicModel;
use crate::hydraulics::{CommandPath, DriveParams, HydraulicState};

/// A finished window of the real loop, as the shadow replays it.
#[derive(Debug, Clone)]
pub struct WindowData {
    /// Window index (0-based).
    pub index: u64,
    /// Start time \[s\].
    pub t0_s: f64,
    /// Estimated plant state at the start.
    pub initial: HydraulicState,
    /// The real controller's state at the start (integral, derivative filter).
    pub pid: Pid,
    /// The command path's state at the start, as the observer followed the real commands:
    /// the commands still on their way to the valve and the amplifier's output.
    pub drive: CommandPath,
    /// Reference, one value per tick \[m\].
    pub reference_m: Vec<f64>,
    /// Measured supply pressure per tick \[Pa\].
    pub ps_pa: Vec<f64>,
    /// Measured contact force per tick \[N\].
    pub fext_n: Vec<f64>,
}

impl WindowData {
    /// Window 0 starting at rest at `x_m` at the model's supply, with the default controller
    /// and command path, no contact, following `reference_m` (for tests).
    #[cfg(test)]
    pub(crate) fn from_rest(m: &HydraulicModel, x_m: f64, reference_m: Vec<f64>) -> Self {
        let n = reference_m.len();
        let ps = m.params().supply.ps_pa;
        Self {
            index: 0,
            t0_s: 0.0,
            initial: m.rest_state_at_supply(x_m, ps),
            pid: Pid::new(PidConfig::default()),
            drive: CommandPath::new(DriveParams::default(), m.params().valve.u_max_v),
            reference_m,
            ps_pa: vec![ps; n],
            fext_n: vec![0.0; n],
        }
    }

    /// The window as the recording keeps it, with its real ISE, the decision time and the
    /// gains it ran with.
    pub fn to_record(&self, real_ise_m2s: f64, decided_at_s: f64, gains: Gains) -> JudgedWindow {
        let (pid_integral_v, pid_derivative_mps, pid_last_error_m) = self.pid.state();
        JudgedWindow {
            window: self.index,
            t0_s: self.t0_s,
            initial_state: self.initial.0.into(),
            pid_integral_v,
            pid_derivative_mps,
            pid_last_error_m,
            drive_pending_v: self.drive.pending_v(),
            drive_out_v: self.drive.out_v(),
            reference_m: self.reference_m.clone(),
            ps_pa: self.ps_pa.clone(),
            fext_n: self.fext_n.clone(),
            real_ise_m2s,
            decided_at_s,
            gains,
            warm_starts: Vec::new(),
            budget_evals: None,
            deadline_evals: None,
        }
    }

    /// The window a recording kept, for a controller configured `pid` driving a valve through
    /// `drive` (the shadow's command path and amplifier range ±`u_max_v`).
    pub fn from_record(r: &JudgedWindow, pid: PidConfig, drive: DriveParams, u_max_v: f64) -> Self {
        Self {
            drive: CommandPath::with_state(drive, u_max_v, &r.drive_pending_v, r.drive_out_v),
            index: r.window,
            t0_s: r.t0_s,
            initial: HydraulicState(r.initial_state.into()),
            pid: Pid::with_state(
                pid,
                (r.pid_integral_v, r.pid_derivative_mps, r.pid_last_error_m),
            ),
            reference_m: r.reference_m.clone(),
            ps_pa: r.ps_pa.clone(),
            fext_n: r.fext_n.clone(),
        }
    }

    /// Ticks in the window.
    pub fn len(&self) -> usize {
        self.reference_m.len()
    }

    /// Whether the window holds no tick.
    pub fn is_empty(&self) -> bool {
        self.reference_m.is_empty()
    }

    /// The reference's range over the window \[m\].
    pub fn reference_range_m(&self) -> (f64, f64) {
        self.reference_m
            .iter()
            .fold((f64::INFINITY, f64::NEG_INFINITY), |(lo, hi), &r| {
                (lo.min(r), hi.max(r))
            })
    }

    /// Where the piston may go without overshooting \[m\]: the reference's range over the
    /// window, widened to the position the window starts from. A piston that starts outside
    /// the reference's range (behind a step, or lagging) is on its way in, not overshooting;
    /// going past where it started, or past the far side, is.
    pub fn allowed_range_m(&self) -> (f64, f64) {
        let (lo, hi) = self.reference_range_m();
        let x0 = self.initial.x_m();
        if x0.is_finite() {
            (lo.min(x0), hi.max(x0))
        } else {
            (lo, hi)
        }
    }
}
