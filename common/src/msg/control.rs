//! The 1 kHz control exchange: the operator's setpoint ([`Command`]), the robot's state
//! ([`RobotState`]) with its safety supervisor's state and reason, and the ranges their
//! values must lie in.

use serde::{Deserialize, Serialize};

use super::checks::{InvalidValue, gains_ok, in_range};

/// Largest accepted |position| (m), for every `*_pos_m` field.
pub const MAX_ABS_POS_M: f64 = 10.0;
/// Largest accepted |velocity| (m/s), for every `*_vel_mps` field.
pub const MAX_ABS_VEL_MPS: f64 = 10.0;
/// Largest accepted |force| (N).
pub const MAX_ABS_FORCE_N: f64 = 1.0e5;
/// Largest accepted chamber pressure (Pa); pressures are absolute, `0..=MAX_PRESSURE_PA`.
pub const MAX_PRESSURE_PA: f64 = 1.0e8;
/// Largest accepted |valve command| (V).
pub const MAX_ABS_U_V: f64 = 100.0;

/// State of the robot's safety supervisor.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
pub enum SafetyState {
    /// Not armed: the axis does not follow commands.
    Disarmed,
    /// Armed and following the operator's setpoint.
    Armed,
    /// Armed, following with a speed limit (degraded link).
    SpeedLimited,
    /// Controlled stop in progress (stop category 2: velocity ramps to zero).
    Stopping,
    /// Stopped and holding position, latched until re-armed.
    Holding,
    /// Fault: valve to centre (stop category 0), latched.
    Faulted,
}

/// Why the safety supervisor is in (or moved to) its state.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
pub enum SafetyReason {
    /// No particular reason (normal operation).
    None,
    /// No fresh command within `stale_ms`.
    StaleCommand,
    /// The peer's liveliness token disappeared.
    LivelinessLost,
    /// The link monitor reports [`LinkState::Lost`](super::LinkState::Lost).
    LinkLost,
    /// The link monitor reports [`LinkState::Degraded`](super::LinkState::Degraded).
    LinkDegraded,
    /// A sensor reading was implausible.
    SensorFault,
    /// A non-finite value appeared in the control path.
    NonFinite,
    /// The axis failed to hold position.
    HoldFailure,
    /// The operator asked for a stop.
    OperatorStop,
    /// A command arrived while not armed.
    NotArmed,
    /// The station was asked to end (a signal, its run time, the operator's quit): a
    /// controlled stop, then the valve centred.
    ShutdownStop,
}

/// Operator → robot setpoint, published at 1 kHz.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Command {
    /// Operator session; only the session holding authority moves the robot.
    pub session_id: u64,
    /// Sequence number, increasing by one per command within a session.
    pub seq: u64,
    /// Send time, operator clock (ns). Echoed back in [`RobotState::echo_sent_ns`].
    pub sent_ns: u64,
    /// Position setpoint (m), |x| <= [`MAX_ABS_POS_M`].
    pub setpoint_pos_m: f64,
    /// Velocity setpoint (m/s), |v| <= [`MAX_ABS_VEL_MPS`].
    pub setpoint_vel_mps: f64,
    /// Deadman switch pressed.
    pub deadman: bool,
    /// The operator requests a stop.
    pub stop_request: bool,
    /// Sequence of the newest robot state the operator had received when sending (0: none):
    /// with [`Command::echo_t_ns`] and [`Command::echo_hold_ns`] the robot measures the RTT too.
    pub echo_seq: u64,
    /// [`RobotState::t_ns`] of that state, robot clock (ns).
    pub echo_t_ns: u64,
    /// Time between receiving that state and sending this command, operator clock (ns).
    pub echo_hold_ns: u64,
}

/// Robot → operator state, published at 1 kHz.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct RobotState {
    /// Sequence number of this state.
    pub seq: u64,
    /// Sample time, robot clock (ns).
    pub t_ns: u64,
    /// The loop tick the state was sampled at (0 at the station's start): consecutive states
    /// differ by 1 unless the publisher skipped some (it sends only the newest). 0 when read
    /// from a recording older than record schema 3 (as `us_v` and `ps_pa`).
    #[serde(default)]
    pub tick: u64,
    /// `seq` of the newest command received.
    pub echo_seq: u64,
    /// `sent_ns` of that command (operator clock, ns).
    pub echo_sent_ns: u64,
    /// Time from receiving the echoed command to sending this state, robot clock (ns).
    /// RTT = operator receive time − `echo_sent_ns` − `hold_ns`.
    pub hold_ns: u64,
    /// `session_id` of the echoed command.
    pub echo_session_id: u64,
    /// Measured position (m).
    pub pos_m: f64,
    /// Measured velocity (m/s).
    pub vel_mps: f64,
    /// Position setpoint actually applied (m), after safety limiting.
    pub setpoint_pos_m: f64,
    /// Measured contact force (N).
    pub force_n: f64,
    /// The force sensor is at its range limit.
    pub force_saturated: bool,
    /// Chamber 1 pressure (Pa, absolute).
    pub p1_pa: f64,
    /// Chamber 2 pressure (Pa, absolute).
    pub p2_pa: f64,
    /// Valve command (V).
    pub u_v: f64,
    /// Spool position signal (the valve's LVDT) (V).
    #[serde(default)]
    pub us_v: f64,
    /// Supply pressure (Pa, absolute).
    #[serde(default)]
    pub ps_pa: f64,
    /// Controller gains in use `[kp, ki, kd]`, each finite and >= 0.
    pub gains: [f64; 3],
    /// Safety supervisor state.
    pub safety: SafetyState,
    /// Reason for the safety state.
    pub safety_reason: SafetyReason,
    /// Session holding command authority; 0 = none.
    pub authority_session_id: u64,
}

impl Command {
    /// Checks every float is finite and |pos| <= [`MAX_ABS_POS_M`], |vel| <= [`MAX_ABS_VEL_MPS`].
    pub fn validate(&self) -> Result<(), InvalidValue> {
        in_range(
            "command.setpoint_pos_m",
            self.setpoint_pos_m,
            -MAX_ABS_POS_M,
            MAX_ABS_POS_M,
        )?;
        in_range(
            "command.setpoint_vel_mps",
            self.setpoint_vel_mps,
            -MAX_ABS_VEL_MPS,
            MAX_ABS_VEL_MPS,
        )
    }
}

impl RobotState {
    /// Checks every float is finite and within the `MAX_*` ranges of this module;
    /// gains >= 0.
    pub fn validate(&self) -> Result<(), InvalidValue> {
        in_range("state.pos_m", self.pos_m, -MAX_ABS_POS_M, MAX_ABS_POS_M)?;
        in_range(
            "state.vel_mps",
            self.vel_mps,
            -MAX_ABS_VEL_MPS,
            MAX_ABS_VEL_MPS,
        )?;
        in_range(
            "state.setpoint_pos_m",
            self.setpoint_pos_m,
            -MAX_ABS_POS_M,
            MAX_ABS_POS_M,
        )?;
        in_range(
            "state.force_n",
            self.force_n,
            -MAX_ABS_FORCE_N,
            MAX_ABS_FORCE_N,
        )?;
        in_range("state.p1_pa", self.p1_pa, 0.0, MAX_PRESSURE_PA)?;
        in_range("state.p2_pa", self.p2_pa, 0.0, MAX_PRESSURE_PA)?;
        in_range("state.u_v", self.u_v, -MAX_ABS_U_V, MAX_ABS_U_V)?;
        in_range("state.us_v", self.us_v, -MAX_ABS_U_V, MAX_ABS_U_V)?;
        in_range("state.ps_pa", self.ps_pa, 0.0, MAX_PRESSURE_PA)?;
        gains_ok("state.gains", &self.gains)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn cmd() -> Command {
        Command {
            session_id: 1,
            seq: 2,
            sent_ns: 3,
            setpoint_pos_m: 0.1,
            setpoint_vel_mps: -0.2,
            deadman: true,
            stop_request: false,
            echo_seq: 4,
            echo_t_ns: 5,
            echo_hold_ns: 6,
        }
    }

    #[test]
    fn command_ranges() {
        assert_eq!(cmd().validate(), Ok(()));
        let mut c = cmd();
        c.setpoint_pos_m = MAX_ABS_POS_M;
        assert_eq!(c.validate(), Ok(()));
        c.setpoint_pos_m = -10.000_001;
        assert_eq!(
            c.validate(),
            Err(InvalidValue::OutOfRange {
                field: "command.setpoint_pos_m"
            })
        );
        let mut c = cmd();
        c.setpoint_vel_mps = f64::NEG_INFINITY;
        assert_eq!(
            c.validate(),
            Err(InvalidValue::NonFinite {
                field: "command.setpoint_vel_mps"
            })
        );
    }
}
