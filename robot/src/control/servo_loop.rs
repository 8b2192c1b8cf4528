//! One tick of the servo loop with its plant: the sensors read, [`RobotTick::step`]
//! (watchdog → supervisor → servo), [`Shutdown::step`] (may control end?), then the valve
//! command applied, or the valve centred (`Plant::safe_state`) on the tick control ends.
//! The one composition of the loop: the 1 kHz thread (`runtime::rt`) calls it in wall
//! time, the tests on the emulated rig in simulated time. No clock, thread or queue here.

use teleop_common::msg::SafetyState;
use teleop_common::shutdown::StopCause;

use super::Gains;
use super::shutdown::{Shutdown, ShutdownConfig, ShutdownFigures, ShutdownInput};
use super::tick::{RobotTick, TickConfig, TickInput, TickOutput};
use crate::plant::{Measurement, Plant, Truth};

/// What one tick of the loop takes besides the plant.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LoopInput {
    /// Loop time: the tick number times the period \[s\].
    pub t_s: f64,
    /// The command, link and liveliness the tick sees (its `shutdown` is set from
    /// `requests`).
    pub tick: TickInput,
    /// Stop requests so far.
    pub requests: u32,
    /// The first request's cause.
    pub cause: StopCause,
    /// The switch's gains for this tick.
    pub gains: Gains,
}

/// What one tick of the loop did.
#[derive(Debug, Clone, PartialEq)]
pub struct LoopStep {
    /// The sensors this tick.
    pub meas: Measurement,
    /// An emulated plant's true state when it was measured (`None` for hardware).
    pub truth: Option<Truth>,
    /// The supervisor's state before this tick.
    pub state_before: SafetyState,
    /// The tick's decision (safety, the servo's command, the controller's state).
    pub out: TickOutput,
    /// The valve command applied \[V\]: the servo's, or 0 on the tick control ended.
    pub u_v: f64,
    /// Set on the tick control ends: how it ended.
    pub end: Option<ShutdownFigures>,
    /// On the tick control ends: whether the plant accepted its safe state (valve centred).
    pub valve_centred: bool,
}

/// The loop's state from one tick to the next: the tick (supervisor, watchdog, servo) and
/// the end of control.
#[derive(Debug, Clone)]
pub struct ServoLoop {
    period_s: f64,
    tick: RobotTick,
    shutdown: Shutdown,
}

impl ServoLoop {
    /// A loop at rest, Disarmed, holding `x0_m` (the first measured position).
    pub fn new(cfg: &TickConfig, shutdown: ShutdownConfig, x0_m: f64) -> Self {
        Self {
            period_s: cfg.period_s,
            tick: RobotTick::new(cfg, x0_m),
            shutdown: Shutdown::new(shutdown, cfg.period_s),
        }
    }

    /// One tick on `plant`. A plant fault (non-finite state) is latched in the plant and
    /// shows up as a sensor fault on the next tick, where the supervisor centres the valve.
    pub fn step(&mut self, plant: &mut dyn Plant, input: &LoopInput) -> LoopStep {
        let meas = plant.measure();
        let state_before = self.tick.safety_state();
        let tick = TickInput {
            shutdown: input.requests > 0,
            ..input.tick
        };
        let out = self.tick.step(&tick, &meas, &input.gains);
        let truth = plant.truth();
        let end = self.shutdown.step(&ShutdownInput {
            t_s: input.t_s,
            requests: input.requests,
            cause: input.cause,
            state_before,
            state: out.safety.state,
            x_m: meas.x_m,
            v_mps: meas.v_mps,
        });
        let u_v = if end.is_some() {
            // Control ends this tick: the valve goes to centre instead of this command.
            0.0
        } else {
            let _ = plant.step(out.u_v, self.period_s);
            out.u_v
        };
        let valve_centred = end.is_some() && plant.safe_state().is_ok();
        LoopStep {
            meas,
            truth,
            state_before,
            out,
            u_v,
            end,
            valve_centred,
        }
    }

    /// Whether the end of control has been asked for (a stop request seen).
    pub fn stop_requested(&self) -> bool {
        self.shutdown.requested()
    }

    /// The supervisor's current state.
    pub fn safety_state(&self) -> SafetyState {
        self.tick.safety_state()
    }

    /// Stalls of the loop the watchdog discounted.
    pub fn stalls(&self) -> u64 {
        self.tick.stalls()
    }

    /// The longest of them \[s\].
    pub fn longest_stall_s(&self) -> f64 {
        self.tick.longest_stall_s()
    }
}
