//! One tick of the robot's servo loop, pure: the newest command's age → the safety
//! supervisor → the servo (the PID with the switch's gains, or the stop servo while
//! stopping and holding). No clock, thread, queue or plant here: the 1 kHz loop
//! (`runtime::rt`) reads the plant, calls [`RobotTick::step`] and writes the valve command;
//! the tests on the emulated rig call the same function in simulated time.

use teleop_common::msg::{LinkState, SafetyState};

use super::command_age::CommandAge;
use super::damping::DampingConfig;
use super::safety::{CommandView, SafetyConfig, SafetyInput, SafetyOutput, SafetySupervisor};
use super::servo::{Servo, StopServoConfig};
use super::{Gains, Pid, PidConfig};
use crate::plant::Measurement;

/// What the tick is built from.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TickConfig {
    /// Control period \[s\].
    pub period_s: f64,
    /// Safe stop.
    pub safety: SafetyConfig,
    /// Controller.
    pub pid: PidConfig,
    /// Pressure feedback of the stop and the hold.
    pub damping: DampingConfig,
    /// The stop servo.
    pub stop_servo: StopServoConfig,
    /// Piston areas (A1, A2) for the load force \[m²\].
    pub areas_m2: (f64, f64),
}

/// Everything from outside the plant that one tick looks at.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TickInput {
    /// This tick's time on the station's monotonic clock (the clock command arrivals are
    /// stamped with) \[s\].
    pub now_s: f64,
    /// The newest authorised command and its arrival time \[s\], if any ever came.
    pub command: Option<(CommandView, f64)>,
    /// The link monitor's state.
    pub link: LinkState,
    /// The operator's liveliness token is present.
    pub peer_alive: bool,
    /// The station was asked to end.
    pub shutdown: bool,
}

/// What one tick decided.
#[derive(Debug, Clone, PartialEq)]
pub struct TickOutput {
    /// The command's age the watchdog judged \[s\] (∞ without a command).
    pub watchdog_age_s: f64,
    /// The supervisor's decision (state, reason, setpoint, transition).
    pub safety: SafetyOutput,
    /// The valve command to apply \[V\].
    pub u_v: f64,
    /// The controller's state before this tick's update (what the shadow starts from).
    pub pid_before: Pid,
}

impl TickOutput {
    /// Whether the servo tracks the operator (Armed or SpeedLimited).
    pub fn tracking(&self) -> bool {
        matches!(
            self.safety.state,
            SafetyState::Armed | SafetyState::SpeedLimited
        )
    }
}

/// The state one tick carries to the next: supervisor, watchdog, servo.
#[derive(Debug, Clone)]
pub struct RobotTick {
    period_s: f64,
    safety: SafetySupervisor,
    age: CommandAge,
    servo: Servo,
}

impl RobotTick {
    /// A tick at rest, Disarmed, holding `x0_m` (the first measured position).
    pub fn new(cfg: &TickConfig, x0_m: f64) -> Self {
        Self {
            period_s: cfg.period_s,
            safety: SafetySupervisor::new(cfg.safety, x0_m),
            age: CommandAge::new(cfg.period_s, cfg.safety.stall_discount_max_ms * 1e-3),
            servo: Servo::new(cfg.pid, cfg.damping, cfg.stop_servo, cfg.areas_m2),
        }
    }

    /// One tick with the sensors' `meas` and the switch's `gains` for this tick.
    pub fn step(&mut self, input: &TickInput, meas: &Measurement, gains: &Gains) -> TickOutput {
        let dt = self.period_s;
        let watchdog_age_s = self.age.step(input.now_s, input.command.map(|(_, a)| a));
        let safety = self.safety.step(
            dt,
            &SafetyInput {
                now_s: input.now_s,
                command: input.command.map(|(c, _)| c),
                command_age_s: watchdog_age_s,
                link: input.link,
                peer_alive: input.peer_alive,
                x_m: meas.x_m,
                v_mps: meas.v_mps,
                sensors_ok: meas.is_finite(),
                shutdown: input.shutdown,
            },
        );
        let pid_before = *self.servo.pid();
        let u_v = self.servo.update(gains, &safety, meas, dt);
        TickOutput {
            watchdog_age_s,
            safety,
            u_v,
            pid_before,
        }
    }

    /// The supervisor's current state.
    pub fn safety_state(&self) -> SafetyState {
        self.safety.state()
    }

    /// Stalls of the loop the watchdog discounted.
    pub fn stalls(&self) -> u64 {
        self.age.stalls()
    }

    /// The longest of them \[s\].
    pub fn longest_stall_s(&self) -> f64 {
        self.age.longest_stall_s()
    }
}
