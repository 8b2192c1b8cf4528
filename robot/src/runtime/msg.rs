//! What the robot station's threads hand each other: the loop's sample to the publisher, the
//! loop's counters, the link state as a byte.

use std::sync::atomic::AtomicU64;

use teleop_common::msg::{LinkState, SafetyReason, SafetyState};

use crate::control::{Gains, Pid};
use crate::plant::Measurement;

/// The echo of the command a state answers.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CmdEcho {
    /// The command's session.
    pub session_id: u64,
    /// The command's sequence.
    pub seq: u64,
    /// The command's send time, operator clock \[ns\].
    pub sent_ns: u64,
    /// When it arrived here, robot clock \[s\].
    pub arrival_s: f64,
}

/// What the loop hands out every tick: to the publisher and the recorder, and through the
/// publisher's fan-out (the one state observer) to the tuner and the re-identifier.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct StateSample {
    /// Tick number.
    pub tick: u64,
    /// Loop time (tick · period) \[s\].
    pub t_s: f64,
    /// The newest command used, if any.
    pub cmd: Option<CmdEcho>,
    /// The command's age the watchdog judged this tick: its age in the loop's running time
    /// ([`CommandAge`](crate::control::command_age::CommandAge)) \[s\] (∞ without a command).
    pub watchdog_age_s: f64,
    /// The sensors.
    pub meas: Measurement,
    /// True position of an emulated plant \[m\].
    pub true_x_m: Option<f64>,
    /// True velocity of an emulated plant [m/s].
    pub true_v_mps: Option<f64>,
    /// The safety-filtered setpoint the servo tracks \[m\].
    pub setpoint_m: f64,
    /// The valve command applied \[V\].
    pub u_v: f64,
    /// The gains in the loop.
    pub gains: Gains,
    /// The controller's state before this tick's update.
    pub pid_before: Pid,
    /// Whether the servo tracked the operator this tick (Armed or SpeedLimited).
    pub tracking: bool,
    /// Safety state.
    pub safety: SafetyState,
    /// Why.
    pub reason: SafetyReason,
    /// Set on the tick the safety state changed: (from, to, reason).
    pub transition: Option<(SafetyState, SafetyState, SafetyReason)>,
}

/// Counters of the loop and of the queues it feeds (written by the thread that pushes,
/// read anywhere).
#[derive(Debug, Default)]
pub struct LoopCounters {
    /// Ticks run.
    pub ticks: AtomicU64,
    /// Ticks that started more than one period late.
    pub overruns: AtomicU64,
    /// 99th percentile of the wake-up lateness \[µs\].
    pub late_p99_us: AtomicU64,
    /// Largest wake-up lateness \[µs\].
    pub late_max_us: AtomicU64,
    /// States dropped because the publisher's queue was full.
    pub state_drops: AtomicU64,
    /// Samples dropped because the tuner's queue was full.
    pub tuner_drops: AtomicU64,
    /// Samples the re-identification thread's queue had no room for.
    pub reident_drops: AtomicU64,
}

/// Link state as a byte, for an atomic hand-over.
pub fn link_to_u8(s: LinkState) -> u8 {
    match s {
        LinkState::Healthy => 0,
        LinkState::Degraded => 1,
        LinkState::Lost => 2,
    }
}

/// The inverse of [`link_to_u8`] (anything unknown is Lost).
pub fn link_from_u8(v: u8) -> LinkState {
    match v {
        0 => LinkState::Healthy,
        1 => LinkState::Degraded,
        _ => LinkState::Lost,
    }
}
