//! The robot's safe-stop supervisor (IEC 60204-1 stop categories 0 and 2).
//!
//! Pure: one [`SafetySupervisor::step`] per control tick with explicit inputs (time,
//! newest command, link state, liveliness, measured position, sensor health); it returns
//! the setpoint the servo must track, or `valve_centre` (category 0: ignore the servo,
//! `u = 0`). No I/O, no clock, no panic on any input.
//!
//! # States
//! * **Disarmed** (start) and **Holding** hold a constant setpoint; **Faulted** centres the
//!   valve. These three are the only states that can (re-)arm.
//! * **Armed** / **SpeedLimited** follow the command: the setpoint moves toward
//!   `setpoint_pos_m + setpoint_vel_mps · age` (a first-order hold: between commands, and
//!   through a dropout shorter than `stale_ms`, the target goes on at the commanded velocity
//!   instead of stopping dead, which made the stop that follows ring the axis), clamped to
//!   the stroke, at most `max_speed_mps` (Armed) or `degraded_speed_mps` (SpeedLimited, link
//!   Degraded) per second. Position never steps; the velocity may change at once (e.g. Armed
//!   → SpeedLimited drops it to the lower limit).
//! * **Stopping** (category 2): the setpoint velocity ramps from the value it had to zero
//!   at `decel_mps2`, smoothed by the moving averages of `shaper_ms` (an S-curve that does
//!   not ring the hydraulic mode; [`StopProfile`], in closed form: distance
//!   `|v|·(|v|/(2a) + (T1 + T2)/2)`); the tick after it reached zero the state becomes
//!   **Holding** at that position. Commands are ignored.
//!
//! # Rules, in priority order each tick
//! 1. `!sensors_ok` (SensorFault), non-finite `x_m` or non-finite command values
//!    (NonFinite) → **Faulted**, latched, from any state. The first fault's reason is kept.
//! 2. Armed/SpeedLimited: the station asked to end (`shutdown`: ShutdownStop), then no
//!    command or `command_age_s > stale_ms` (StaleCommand), then
//!    `!peer_alive` (LivelinessLost), then link Lost (LinkLost), then `stop_request` or
//!    deadman released (OperatorStop) → **Stopping**. Otherwise link Degraded →
//!    SpeedLimited(LinkDegraded), Healthy → Armed.
//! 3. Holding: `|x − hold| > hold_tolerance_m` → Faulted(HoldFailure). (Disarmed does not
//!    check this: the hold position at start-up is the caller's `x0_m`.)
//! 4. Re-arm from Disarmed, Holding **or Faulted** (policy: a Faulted axis may re-arm by
//!    the same deliberate procedure, once the fault cause is gone; any tick with a fault
//!    cause re-latches Faulted and restarts the procedure). Never once `shutdown` is set.
//!    All of:
//!    * link Healthy **and** peer alive continuously for `rearm_healthy_ms`, the period
//!      starting no earlier than the entry into the current state;
//!    * a deadman release → press edge seen in fresh commands during that period (a
//!      deadman held down throughout never re-arms; releasing again cancels the edge);
//!    * now a fresh command (`command_age_s <= stale_ms`) with the deadman pressed and no
//!      `stop_request`.
//!
//!    On re-arm the setpoint starts at the hold position (Disarmed/Holding) or at the
//!    measured `x_m` clamped to the stroke (Faulted; while Faulted the reported setpoint
//!    follows `x_m` so that the re-arm is bumpless), with zero velocity, and follows the
//!    command from the next tick.
//!
//! # Robustness
//! * `dt_s` non-finite or ≤ 0 is taken as 0 (nothing moves); above [`MAX_DT_S`] it is
//!   capped (a stalled loop never makes the setpoint jump).
//! * A non-finite `now_s` breaks the healthy period (it cannot be timed); time going
//!   backwards restarts it. A NaN `command_age_s` counts as stale.
//! * The staleness test has a 1e-9 ms tolerance so that float noise in `now − arrival`
//!   does not move the detection tick.
//! * [`SafetySupervisor::new`] replaces invalid config fields by their defaults (call
//!   [`SafetyConfig::validate`] to reject them instead); the setpoint is always finite and
//!   inside `[stroke_min_m, stroke_max_m]`.

use serde::{Deserialize, Serialize};
use teleop_common::config::{Invalid, Validate, above, in_range, non_negative, positive};
pub use teleop_common::msg::{LinkState, SafetyReason, SafetyState};

use super::stop_profile::StopProfile;

/// Longest tick the motion integrates over (s); a longer `dt_s` is capped to this.
pub const MAX_DT_S: f64 = 0.1;

/// Tolerance (ms) on the staleness comparison, against float noise in ages.
const AGE_TOL_MS: f64 = 1e-9;

/// Limits and time constants of the [`SafetySupervisor`].
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct SafetyConfig {
    /// A command older than this (ms) stops the axis.
    pub stale_ms: f64,
    /// The robot loop's own stalls (a wake-up more than 2 ms late on the previous one) are
    /// not counted in a command's age, up to this much per command \[ms\] (0: plain wall-clock
    /// age). See [`crate::control::command_age`]; used by the loop, not the supervisor. The
    /// robot's link monitor takes the publisher thread's own stalls off its staleness
    /// (Lost after 100 ms) by the same amount per silence.
    pub stall_discount_max_ms: f64,
    /// Deceleration of the setpoint in a category-2 stop (m/s²).
    pub decel_mps2: f64,
    /// Lengths of the two moving averages that smooth the stop's ramp \[ms\] (0 = none):
    /// near the hydraulic mode's period (55–77 ms on the modelled axis) they keep the stop
    /// from ringing it, at the price of `|v|·(T1 + T2)/2` more stopping distance.
    pub shaper_ms: [f64; 2],
    /// Setpoint rate limit when Armed (m/s).
    pub max_speed_mps: f64,
    /// Setpoint rate limit when SpeedLimited (m/s), at most `max_speed_mps`.
    pub degraded_speed_mps: f64,
    /// The link must be Healthy (and the peer alive) this long (ms) before re-arm.
    pub rearm_healthy_ms: f64,
    /// In Holding, `|x − hold|` beyond this (m) is a HoldFailure.
    pub hold_tolerance_m: f64,
    /// Time the servo gets after Holding begins before the hold tolerance is judged \[ms\].
    pub hold_settle_ms: f64,
    /// Lower end of the stroke (m); the setpoint never goes below.
    pub stroke_min_m: f64,
    /// Upper end of the stroke (m); the setpoint never goes above.
    pub stroke_max_m: f64,
}

impl Default for SafetyConfig {
    fn default() -> Self {
        Self {
            stale_ms: 20.0,
            stall_discount_max_ms: 100.0,
            decel_mps2: 8.0,
            shaper_ms: [30.0, 45.0],
            max_speed_mps: 0.5,
            degraded_speed_mps: 0.05,
            rearm_healthy_ms: 500.0,
            hold_tolerance_m: 0.005,
            hold_settle_ms: 300.0,
            stroke_min_m: 0.0,
            stroke_max_m: 1.0,
        }
    }
}

fn pos_fin(v: f64) -> bool {
    v.is_finite() && v > 0.0
}

fn nonneg_fin(v: f64) -> bool {
    v.is_finite() && v >= 0.0
}

fn shaper_ok(v: f64) -> bool {
    nonneg_fin(v) && v <= 1000.0
}

impl Validate for SafetyConfig {
    /// Checks every field; the error names the first field out of range.
    fn validate(&self) -> Result<(), Invalid> {
        positive("stale_ms", self.stale_ms)?;
        in_range(
            "stall_discount_max_ms",
            self.stall_discount_max_ms,
            0.0,
            1000.0,
        )?;
        positive("decel_mps2", self.decel_mps2)?;
        for (i, &t) in self.shaper_ms.iter().enumerate() {
            in_range(&format!("shaper_ms[{i}]"), t, 0.0, 1000.0)?;
        }
        positive("max_speed_mps", self.max_speed_mps)?;
        non_negative("degraded_speed_mps", self.degraded_speed_mps)?;
        if self.degraded_speed_mps > self.max_speed_mps {
            return Err(Invalid::new(
                "degraded_speed_mps",
                format!(
                    "must be <= max_speed_mps ({}), got {}",
                    self.max_speed_mps, self.degraded_speed_mps
                ),
            ));
        }
        non_negative("rearm_healthy_ms", self.rearm_healthy_ms)?;
        non_negative("hold_settle_ms", self.hold_settle_ms)?;
        positive("hold_tolerance_m", self.hold_tolerance_m)?;
        above(
            "stroke_max_m",
            self.stroke_max_m,
            "stroke_min_m",
            self.stroke_min_m,
        )?;
        Ok(())
    }
}

impl SafetyConfig {
    /// A copy where every invalid field is replaced by its default (never panics).
    fn sanitized(&self) -> Self {
        let d = Self::default();
        let mut c = *self;
        let fix = |v: f64, ok: fn(f64) -> bool, dv: f64| if ok(v) { v } else { dv };
        c.stale_ms = fix(c.stale_ms, pos_fin, d.stale_ms);
        c.stall_discount_max_ms = fix(
            c.stall_discount_max_ms,
            |v| nonneg_fin(v) && v <= 1000.0,
            d.stall_discount_max_ms,
        );
        c.decel_mps2 = fix(c.decel_mps2, pos_fin, d.decel_mps2);
        for (v, dv) in c.shaper_ms.iter_mut().zip(d.shaper_ms) {
            *v = fix(*v, shaper_ok, dv);
        }
        c.max_speed_mps = fix(c.max_speed_mps, pos_fin, d.max_speed_mps);
        c.degraded_speed_mps = fix(c.degraded_speed_mps, nonneg_fin, d.degraded_speed_mps);
        c.degraded_speed_mps = c.degraded_speed_mps.min(c.max_speed_mps);
        c.rearm_healthy_ms = fix(c.rearm_healthy_ms, nonneg_fin, d.rearm_healthy_ms);
        c.hold_tolerance_m = fix(c.hold_tolerance_m, pos_fin, d.hold_tolerance_m);
        c.hold_settle_ms = fix(
            c.hold_settle_ms,
            |v| v.is_finite() && v >= 0.0,
            d.hold_settle_ms,
        );
        if !(c.stroke_min_m.is_finite()
            && c.stroke_max_m.is_finite()
            && c.stroke_max_m > c.stroke_min_m)
        {
            c.stroke_min_m = d.stroke_min_m;
            c.stroke_max_m = d.stroke_max_m;
        }
        c
    }
}

/// The newest command from the operator, as the supervisor needs it.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct CommandView {
    /// The operator's sequence number.
    pub seq: u64,
    /// Desired axis position (m).
    pub setpoint_pos_m: f64,
    /// Desired axis velocity (m/s): extrapolates the position over the command's age.
    pub setpoint_vel_mps: f64,
    /// Deadman pressed.
    pub deadman: bool,
    /// The operator asks to stop.
    pub stop_request: bool,
}

/// Everything the supervisor looks at in one tick.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct SafetyInput {
    /// Time of this tick (s).
    pub now_s: f64,
    /// The newest command received, if any ever.
    pub command: Option<CommandView>,
    /// `now − arrival` of that command (s); `INFINITY` if none.
    pub command_age_s: f64,
    /// The link monitor's state.
    pub link: LinkState,
    /// The operator's liveliness token is present.
    pub peer_alive: bool,
    /// Measured axis position (m).
    pub x_m: f64,
    /// Measured velocity [m/s] (a stop starts its ramp from the measured motion; a
    /// non-finite value counts as 0 here, the position check catches sensor faults).
    pub v_mps: f64,
    /// No sensor fault flag and sensor values finite.
    pub sensors_ok: bool,
    /// The station was asked to end: stop (ShutdownStop) and never re-arm.
    pub shutdown: bool,
}

/// What the supervisor decided this tick.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct SafetyOutput {
    /// State after this tick.
    pub state: SafetyState,
    /// Reason of that state.
    pub reason: SafetyReason,
    /// Position the servo should track (m); always finite and within the stroke.
    pub setpoint_m: f64,
    /// Velocity of that setpoint (m/s).
    pub setpoint_vel_mps: f64,
    /// Category 0: ignore the servo, drive the valve to centre (`u = 0`).
    pub valve_centre: bool,
    /// `Some((from, to, reason))` on the tick the state changed.
    pub transition: Option<(SafetyState, SafetyState, SafetyReason)>,
}

/// Progress of the re-arm procedure.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
struct Rearm {
    healthy_since_s: Option<f64>,
    last_deadman: Option<bool>,
    edge: bool,
}

/// A category-2 stop in progress.
#[derive(Debug, Clone, Copy)]
struct ActiveStop {
    profile: StopProfile,
    /// Setpoint when the stop began [m].
    x0_m: f64,
    /// Time into the stop [s].
    t_s: f64,
}

/// The safe-stop supervisor; see the module docs for the rules.
#[derive(Debug, Clone)]
pub struct SafetySupervisor {
    cfg: SafetyConfig,
    state: SafetyState,
    reason: SafetyReason,
    setpoint_m: f64,
    vel_mps: f64,
    /// The stop in progress.
    stop: Option<ActiveStop>,
    hold_m: f64,
    holding_since_s: f64,
    rearm: Rearm,
}

impl SafetySupervisor {
    /// A supervisor in Disarmed holding `x0_m` (clamped to the stroke; the stroke's lower
    /// end if `x0_m` is not finite).
    pub fn new(cfg: SafetyConfig, x0_m: f64) -> Self {
        let cfg = cfg.sanitized();
        let mut s = Self {
            cfg,
            state: SafetyState::Disarmed,
            reason: SafetyReason::NotArmed,
            setpoint_m: cfg.stroke_min_m,
            vel_mps: 0.0,
            stop: None,
            hold_m: cfg.stroke_min_m,
            holding_since_s: f64::NEG_INFINITY,
            rearm: Rearm::default(),
        };
        s.setpoint_m = s.clamp_stroke(x0_m).unwrap_or(cfg.stroke_min_m);
        s.hold_m = s.setpoint_m;
        s
    }

    /// The (sanitized) configuration in use.
    pub fn config(&self) -> &SafetyConfig {
        &self.cfg
    }

    /// Current state.
    pub fn state(&self) -> SafetyState {
        self.state
    }

    /// Reason of the current state.
    pub fn reason(&self) -> SafetyReason {
        self.reason
    }

    /// `x` clamped to the stroke, `None` if `x` is NaN.
    fn clamp_stroke(&self, x: f64) -> Option<f64> {
        if x.is_nan() {
            None
        } else {
            Some(x.max(self.cfg.stroke_min_m).min(self.cfg.stroke_max_m))
        }
    }

    fn fresh_command(&self, input: &SafetyInput) -> Option<CommandView> {
        let fresh = input.command_age_s * 1000.0 <= self.cfg.stale_ms + AGE_TOL_MS;
        input.command.filter(|_| fresh)
    }

    fn fault_cause(input: &SafetyInput) -> Option<SafetyReason> {
        if !input.sensors_ok {
            return Some(SafetyReason::SensorFault);
        }
        if !input.x_m.is_finite() {
            return Some(SafetyReason::NonFinite);
        }
        if let Some(c) = input.command
            && !(c.setpoint_pos_m.is_finite() && c.setpoint_vel_mps.is_finite())
        {
            return Some(SafetyReason::NonFinite);
        }
        None
    }

    fn stop_cause(&self, input: &SafetyInput) -> Option<SafetyReason> {
        if input.shutdown {
            return Some(SafetyReason::ShutdownStop);
        }
        let Some(cmd) = self.fresh_command(input) else {
            return Some(SafetyReason::StaleCommand);
        };
        if !input.peer_alive {
            return Some(SafetyReason::LivelinessLost);
        }
        if input.link == LinkState::Lost {
            return Some(SafetyReason::LinkLost);
        }
        if cmd.stop_request || !cmd.deadman {
            return Some(SafetyReason::OperatorStop);
        }
        None
    }

    /// Updates the re-arm procedure; returns true when every re-arm condition holds.
    fn track_rearm(&mut self, input: &SafetyInput) -> bool {
        let now = input.now_s;
        let healthy = input.link == LinkState::Healthy
            && input.peer_alive
            && now.is_finite()
            && !input.shutdown;
        if !healthy {
            self.rearm = Rearm::default();
            return false;
        }
        let since = match self.rearm.healthy_since_s {
            Some(t) if t <= now => t,
            _ => {
                // Start (or, after time went backwards, restart) the healthy period.
                self.rearm = Rearm {
                    healthy_since_s: Some(now),
                    ..Rearm::default()
                };
                now
            }
        };
        let Some(cmd) = self.fresh_command(input) else {
            return false;
        };
        if cmd.deadman {
            if self.rearm.last_deadman == Some(false) {
                self.rearm.edge = true;
            }
        } else {
            self.rearm.edge = false;
        }
        self.rearm.last_deadman = Some(cmd.deadman);
        (now - since) * 1000.0 >= self.cfg.rearm_healthy_ms
            && self.rearm.edge
            && cmd.deadman
            && !cmd.stop_request
    }

    /// Starts a category-2 stop at the current setpoint from velocity `v_mps`.
    fn begin_stop(&mut self, v_mps: f64) {
        let shaper_s = self.cfg.shaper_ms.map(|t| t * 1e-3);
        let profile = StopProfile::new(v_mps, self.cfg.decel_mps2, shaper_s);
        self.stop = Some(ActiveStop {
            profile,
            x0_m: self.setpoint_m,
            t_s: 0.0,
        });
        self.vel_mps = v_mps;
    }

    /// One step of the stop: the profile `dt_s` further on (closed form, so the tick does
    /// not matter), clamped to the stroke (reaching an end stops the setpoint there).
    fn ramp(&mut self, dt_s: f64) {
        let Some(stop) = self.stop.as_mut() else {
            self.vel_mps = 0.0;
            return;
        };
        stop.t_s += dt_s;
        let (d_m, v_mps) = stop.profile.at(stop.t_s);
        let x = stop.x0_m + d_m;
        let xc = self.clamp_stroke(x).unwrap_or(self.setpoint_m);
        self.vel_mps = if xc == x { v_mps } else { 0.0 };
        self.setpoint_m = xc;
        if self.vel_mps == 0.0 {
            self.stop = None;
        }
    }

    fn follow(&mut self, dt_s: f64, target_m: f64, limit_mps: f64) {
        let target = self.clamp_stroke(target_m).unwrap_or(self.setpoint_m);
        let max_step = limit_mps * dt_s;
        let step = (target - self.setpoint_m).max(-max_step).min(max_step);
        let next = self
            .clamp_stroke(self.setpoint_m + step)
            .unwrap_or(self.setpoint_m);
        if dt_s > 0.0 {
            self.vel_mps = (next - self.setpoint_m) / dt_s;
        }
        self.setpoint_m = next;
    }

    fn enter(&mut self, state: SafetyState, reason: SafetyReason) {
        self.state = state;
        self.reason = reason;
    }

    /// A fault (`cause`) this tick: Faulted, the re-arm forgotten, the setpoint on the
    /// measured position.
    fn step_faulted(&mut self, cause: SafetyReason, input: &SafetyInput) {
        if self.state != SafetyState::Faulted {
            self.enter(SafetyState::Faulted, cause);
        }
        self.rearm = Rearm::default();
        self.vel_mps = 0.0;
        self.stop = None;
        if let Some(x) = self.clamp_stroke(input.x_m)
            && input.x_m.is_finite()
        {
            self.setpoint_m = x;
        }
    }

    /// Armed or speed-limited: a stop cause begins the stop from where the axis is;
    /// otherwise the setpoint follows the fresh command within the speed limit.
    fn step_tracking(&mut self, dt: f64, input: &SafetyInput) {
        if let Some(cause) = self.stop_cause(input) {
            self.enter(SafetyState::Stopping, cause);
            // Stop the axis where it is, not where the setpoint was: the piston
            // may lag the setpoint by centimetres, and driving it on to the old
            // setpoint would be motion after the stop began. The ramp starts from
            // the measured position and velocity (bounded by the speed limit).
            if let Some(x) = self.clamp_stroke(input.x_m) {
                self.setpoint_m = x;
            }
            let v = if input.v_mps.is_finite() {
                input.v_mps
            } else {
                0.0
            };
            self.begin_stop(v.clamp(-self.cfg.max_speed_mps, self.cfg.max_speed_mps));
            self.ramp(dt);
        } else {
            let (st, reason, limit) = if input.link == LinkState::Degraded {
                (
                    SafetyState::SpeedLimited,
                    SafetyReason::LinkDegraded,
                    self.cfg.degraded_speed_mps,
                )
            } else {
                (
                    SafetyState::Armed,
                    SafetyReason::None,
                    self.cfg.max_speed_mps,
                )
            };
            self.enter(st, reason);
            // stop_cause returned None, so a fresh command exists.
            if let Some(cmd) = self.fresh_command(input) {
                // First-order hold: between commands (and while a dropout is
                // shorter than stale_ms) the target moves on at the command's
                // own velocity, instead of stopping dead at its position.
                let age_s = input.command_age_s.clamp(0.0, self.cfg.stale_ms * 1e-3);
                self.follow(dt, cmd.setpoint_pos_m + cmd.setpoint_vel_mps * age_s, limit);
            }
        }
    }

    /// Stopping: the ramp to standstill, then Holding.
    fn step_stopping(&mut self, dt: f64, input: &SafetyInput) {
        if self.vel_mps == 0.0 {
            self.hold_m = self.setpoint_m;
            self.holding_since_s = input.now_s;
            self.enter(SafetyState::Holding, self.reason);
        } else {
            self.ramp(dt);
        }
    }

    /// Disarmed, Holding or Faulted: the hold judged once settled, re-arming when asked.
    fn step_still(&mut self, input: &SafetyInput) {
        // Judged once the servo had `hold_settle_ms` to bring the piston to the
        // hold point (a NaN time never judges: the position check still faults).
        let settled = (input.now_s - self.holding_since_s) * 1e3 >= self.cfg.hold_settle_ms;
        let hold_failed = self.state == SafetyState::Holding
            && settled
            // x_m is finite here (checked by fault_cause).
            && (input.x_m - self.hold_m).abs() > self.cfg.hold_tolerance_m;
        if hold_failed {
            self.enter(SafetyState::Faulted, SafetyReason::HoldFailure);
            self.rearm = Rearm::default();
            self.vel_mps = 0.0;
        } else if self.track_rearm(input) {
            if self.state == SafetyState::Faulted {
                self.hold_m = self.clamp_stroke(input.x_m).unwrap_or(self.hold_m);
            }
            self.setpoint_m = self.hold_m;
            self.vel_mps = 0.0;
            self.enter(SafetyState::Armed, SafetyReason::None);
        } else if self.state == SafetyState::Faulted {
            // Valve centred: report the measured position (bumpless re-arm).
            self.setpoint_m = self.clamp_stroke(input.x_m).unwrap_or(self.setpoint_m);
            self.vel_mps = 0.0;
        } else {
            self.setpoint_m = self.hold_m;
            self.vel_mps = 0.0;
        }
    }

    /// Advances the supervisor by one tick of `dt_s` seconds with `input`.
    pub fn step(&mut self, dt_s: f64, input: &SafetyInput) -> SafetyOutput {
        let dt = if dt_s.is_finite() && dt_s > 0.0 {
            dt_s.min(MAX_DT_S)
        } else {
            0.0
        };
        let prev = self.state;

        if let Some(cause) = Self::fault_cause(input) {
            self.step_faulted(cause, input);
        } else {
            match self.state {
                SafetyState::Armed | SafetyState::SpeedLimited => self.step_tracking(dt, input),
                SafetyState::Stopping => self.step_stopping(dt, input),
                SafetyState::Disarmed | SafetyState::Holding | SafetyState::Faulted => {
                    self.step_still(input);
                }
            }
        }

        if self.state != prev {
            self.rearm = Rearm::default();
        }
        SafetyOutput {
            state: self.state,
            reason: self.reason,
            setpoint_m: self.setpoint_m,
            setpoint_vel_mps: self.vel_mps,
            valve_centre: self.state == SafetyState::Faulted,
            transition: (self.state != prev).then_some((prev, self.state, self.reason)),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    const DT: f64 = 0.001;

    fn cmd(pos_m: f64, deadman: bool) -> CommandView {
        CommandView {
            seq: 0,
            setpoint_pos_m: pos_m,
            setpoint_vel_mps: 0.0,
            deadman,
            stop_request: false,
        }
    }

    /// A test rig: a supervisor ticked at 1 ms with integer tick times, a perfect plant
    /// (x = setpoint unless overridden) and a command stream.
    struct Rig {
        sup: SafetySupervisor,
        tick: u64,
        cmd: Option<CommandView>,
        cmd_tick: Option<u64>,
        link: LinkState,
        peer_alive: bool,
        x_override: Option<f64>,
        sensors_ok: bool,
        shutdown: bool,
        last: Option<SafetyOutput>,
    }

    impl Rig {
        fn new(x0: f64) -> Self {
            Self {
                sup: SafetySupervisor::new(SafetyConfig::default(), x0),
                tick: 0,
                cmd: None,
                cmd_tick: None,
                link: LinkState::Healthy,
                peer_alive: true,
                x_override: None,
                sensors_ok: true,
                shutdown: false,
                last: None,
            }
        }

        fn now_s(&self) -> f64 {
            self.tick as f64 / 1000.0
        }

        /// A new command arrives this tick.
        fn send(&mut self, c: CommandView) {
            self.cmd = Some(c);
            self.cmd_tick = Some(self.tick);
        }

        fn step(&mut self) -> SafetyOutput {
            let age = match self.cmd_tick {
                Some(t) => (self.tick - t) as f64 / 1000.0,
                None => f64::INFINITY,
            };
            let x = self
                .x_override
                .unwrap_or_else(|| self.last.map_or(self.sup.setpoint_m, |o| o.setpoint_m));
            let input = SafetyInput {
                now_s: self.now_s(),
                command: self.cmd,
                command_age_s: age,
                link: self.link,
                peer_alive: self.peer_alive,
                x_m: x,
                v_mps: self.last.map_or(0.0, |o| o.setpoint_vel_mps),
                sensors_ok: self.sensors_ok,
                shutdown: self.shutdown,
            };
            let out = self.sup.step(DT, &input);
            assert!(out.setpoint_m.is_finite());
            assert!((0.0..=1.0).contains(&out.setpoint_m));
            self.last = Some(out);
            self.tick += 1;
            out
        }

        /// `n` ticks each with a fresh command `c`.
        fn run_cmd(&mut self, n: u64, c: CommandView) -> SafetyOutput {
            let mut out = None;
            for _ in 0..n {
                self.send(c);
                out = Some(self.step());
            }
            out.unwrap()
        }

        /// The standard arm procedure: healthy with deadman released for 500 ms, press.
        fn arm(&mut self, pos: f64) {
            self.run_cmd(500, cmd(pos, false));
            let out = self.run_cmd(1, cmd(pos, true));
            assert_eq!(out.state, SafetyState::Armed, "{out:?}");
        }
    }

    #[test]
    fn default_config_valid_and_validate_names_field() {
        assert_eq!(SafetyConfig::default().validate(), Ok(()));
        let c = SafetyConfig {
            degraded_speed_mps: 1.0,
            ..Default::default()
        };
        assert_eq!(c.validate().unwrap_err().key, "degraded_speed_mps");
        let c = SafetyConfig {
            stroke_max_m: -1.0,
            ..Default::default()
        };
        assert_eq!(c.validate().unwrap_err().key, "stroke_max_m");
        for bad in [-1.0, 1000.5, f64::NAN] {
            let c = SafetyConfig {
                stall_discount_max_ms: bad,
                ..Default::default()
            };
            assert_eq!(c.validate().unwrap_err().key, "stall_discount_max_ms");
        }
        let s = SafetySupervisor::new(
            SafetyConfig {
                decel_mps2: f64::NAN,
                stroke_min_m: 2.0,
                ..Default::default()
            },
            f64::NAN,
        );
        assert_eq!(s.config().validate(), Ok(()));
        assert_eq!(s.state(), SafetyState::Disarmed);
        assert_eq!(s.reason(), SafetyReason::NotArmed);
    }

    #[test]
    fn arm_needs_release_press_edge_after_healthy_period() {
        let mut r = Rig::new(0.3);
        // Deadman held down throughout: never arms.
        let out = r.run_cmd(2000, cmd(0.3, true));
        assert_eq!(out.state, SafetyState::Disarmed);
        assert_eq!(out.setpoint_m, 0.3);
        // Release then press, but before the healthy period is over: the edge is
        // remembered, arming happens when the period completes (deadman still pressed).
        let mut r = Rig::new(0.3);
        r.run_cmd(100, cmd(0.3, false));
        r.run_cmd(1, cmd(0.3, true));
        let mut armed_tick = None;
        for _ in 0..600 {
            let out = r.run_cmd(1, cmd(0.3, true));
            if out.state == SafetyState::Armed {
                armed_tick = Some(r.tick - 1);
                assert_eq!(
                    out.transition,
                    Some((
                        SafetyState::Disarmed,
                        SafetyState::Armed,
                        SafetyReason::None
                    ))
                );
                break;
            }
        }
        assert_eq!(armed_tick, Some(500));
        // Edge observed before the healthy period began does not count.
        let mut r = Rig::new(0.3);
        r.link = LinkState::Degraded;
        r.run_cmd(10, cmd(0.3, false));
        r.run_cmd(10, cmd(0.3, true));
        r.link = LinkState::Healthy;
        let out = r.run_cmd(1000, cmd(0.3, true));
        assert_eq!(out.state, SafetyState::Disarmed);
        // No peer liveliness: no arming.
        let mut r = Rig::new(0.3);
        r.peer_alive = false;
        r.run_cmd(600, cmd(0.3, false));
        let out = r.run_cmd(10, cmd(0.3, true));
        assert_eq!(out.state, SafetyState::Disarmed);
        // Standard procedure works; setpoint starts at the hold position.
        let mut r = Rig::new(0.3);
        r.arm(0.8);
        assert_eq!(r.last.unwrap().setpoint_m, 0.3);
    }

    #[test]
    fn follows_with_rate_limit() {
        let mut r = Rig::new(0.3);
        r.arm(0.3);
        let mut prev = 0.3;
        // 10 cm jump.
        for i in 0..300 {
            let out = r.run_cmd(1, cmd(0.4, true));
            let d = out.setpoint_m - prev;
            assert!((0.0..=0.5 * DT + 1e-12).contains(&d), "tick {i} step {d}");
            prev = out.setpoint_m;
        }
        assert!((prev - 0.4).abs() < 1e-12);
        // 0.1 m at 0.5 m/s takes 200 ticks.
        let mut r = Rig::new(0.3);
        r.arm(0.3);
        let out = r.run_cmd(199, cmd(0.4, true));
        assert!(out.setpoint_m < 0.4 - 1e-4);
        assert!((out.setpoint_vel_mps - 0.5).abs() < 1e-9);
        let out = r.run_cmd(2, cmd(0.4, true));
        assert!((out.setpoint_m - 0.4).abs() < 1e-12);
        // Command beyond the stroke: clamped.
        let out = r.run_cmd(3000, cmd(7.0, true));
        assert_eq!(out.setpoint_m, 1.0);
        let out = r.run_cmd(3000, cmd(-7.0, true));
        assert_eq!(out.setpoint_m, 0.0);
    }

    #[test]
    fn stale_command_stops_at_exact_tick_ramps_and_latches() {
        let mut r = Rig::new(0.1);
        r.arm(0.1);
        // Moving at full speed toward 0.9.
        r.run_cmd(300, cmd(0.9, true));
        let last_cmd_tick = r.tick - 1;
        let mut stop_tick = None;
        let mut x_at_stop_start = 0.0;
        let mut entry_v = 0.0;
        let decel = r.sup.config().decel_mps2;
        let profile = StopProfile::new(0.5, decel, r.sup.config().shaper_ms.map(|t| t * 1e-3));
        let mut prev = r.last.unwrap();
        assert!((prev.setpoint_vel_mps - 0.5).abs() < 1e-9);
        for _ in 0..100 {
            let out = r.step();
            if out.state == SafetyState::Stopping {
                stop_tick = Some(r.tick - 1);
                x_at_stop_start = prev.setpoint_m;
                // The ramp starts from the measured velocity (the rig's plant is perfect).
                assert!((out.setpoint_vel_mps - profile.at(DT).1).abs() < 1e-12);
                entry_v = out.setpoint_vel_mps;
                assert_eq!(
                    out.transition,
                    Some((
                        SafetyState::Armed,
                        SafetyState::Stopping,
                        SafetyReason::StaleCommand
                    ))
                );
                break;
            }
            prev = out;
        }
        // First tick with age > 20 ms is age = 21 ms.
        assert_eq!(stop_tick, Some(last_cmd_tick + 21));
        // Ramp: velocity decreases by at most decel*dt per tick, until Holding.
        let mut prev_v = entry_v;
        let mut holding = None;
        for _ in 0..1000 {
            let out = r.step();
            if out.state == SafetyState::Holding {
                holding = Some(out);
                break;
            }
            assert_eq!(out.state, SafetyState::Stopping);
            let dv = prev_v - out.setpoint_vel_mps;
            assert!((0.0..=decel * DT + 1e-12).contains(&dv), "{dv}");
            prev_v = out.setpoint_vel_mps;
        }
        let h = holding.unwrap();
        assert_eq!(h.reason, SafetyReason::StaleCommand);
        let dist = h.setpoint_m - x_at_stop_start;
        assert!((dist - profile.distance_m()).abs() < 1e-3, "{dist}");
        // Latched: fresh commands with the deadman held do not resume.
        let out = r.run_cmd(2000, cmd(0.9, true));
        assert_eq!(out.state, SafetyState::Holding);
        assert_eq!(out.setpoint_m, h.setpoint_m);
        // Re-arm: release, press after a healthy period; starts at the hold position.
        r.run_cmd(500, cmd(0.9, false));
        let out = r.run_cmd(1, cmd(0.9, true));
        assert_eq!(out.state, SafetyState::Armed);
        assert_eq!(out.setpoint_m, h.setpoint_m);
        let out = r.run_cmd(1, cmd(0.9, true));
        assert!((out.setpoint_m - h.setpoint_m - 0.5 * DT).abs() < 1e-12);
    }

    #[test]
    fn liveliness_and_link_lost_stop() {
        let mut r = Rig::new(0.5);
        r.arm(0.5);
        r.peer_alive = false;
        let out = r.run_cmd(1, cmd(0.5, true));
        assert_eq!(
            (out.state, out.reason),
            (SafetyState::Stopping, SafetyReason::LivelinessLost)
        );
        let mut r = Rig::new(0.5);
        r.arm(0.5);
        r.link = LinkState::Lost;
        let out = r.run_cmd(1, cmd(0.5, true));
        assert_eq!(
            (out.state, out.reason),
            (SafetyState::Stopping, SafetyReason::LinkLost)
        );
        // At rest the stop goes to Holding on the next tick.
        let out = r.run_cmd(1, cmd(0.5, true));
        assert_eq!(
            (out.state, out.reason),
            (SafetyState::Holding, SafetyReason::LinkLost)
        );
        // Link back but deadman held throughout: stays Holding.
        r.link = LinkState::Healthy;
        let out = r.run_cmd(1000, cmd(0.5, true));
        assert_eq!(out.state, SafetyState::Holding);
    }

    #[test]
    fn degraded_speed_limits_then_healthy_rearms_speed() {
        let mut r = Rig::new(0.2);
        r.arm(0.2);
        r.link = LinkState::Degraded;
        let out = r.run_cmd(1, cmd(0.8, true));
        assert_eq!(
            out.transition,
            Some((
                SafetyState::Armed,
                SafetyState::SpeedLimited,
                SafetyReason::LinkDegraded
            ))
        );
        let mut prev = out.setpoint_m;
        for _ in 0..100 {
            let out = r.run_cmd(1, cmd(0.8, true));
            assert_eq!(out.state, SafetyState::SpeedLimited);
            assert!(out.setpoint_m - prev <= 0.05 * DT + 1e-12);
            prev = out.setpoint_m;
        }
        r.link = LinkState::Healthy;
        let out = r.run_cmd(1, cmd(0.8, true));
        assert_eq!(
            out.transition,
            Some((
                SafetyState::SpeedLimited,
                SafetyState::Armed,
                SafetyReason::None
            ))
        );
        assert!((out.setpoint_m - prev - 0.5 * DT).abs() < 1e-12);
    }

    #[test]
    fn nan_position_faults_and_centres_valve() {
        let mut r = Rig::new(0.5);
        r.arm(0.5);
        r.x_override = Some(f64::NAN);
        let out = r.run_cmd(1, cmd(0.5, true));
        assert_eq!(
            (out.state, out.reason, out.valve_centre),
            (SafetyState::Faulted, SafetyReason::NonFinite, true)
        );
        // Latched even when x is fine again and the deadman stays down.
        r.x_override = Some(0.52);
        let out = r.run_cmd(1000, cmd(0.5, true));
        assert_eq!(out.state, SafetyState::Faulted);
        assert_eq!(out.reason, SafetyReason::NonFinite);
        assert_eq!(out.setpoint_m, 0.52);
        // Re-arm policy: same procedure; setpoint starts at the measured x.
        r.run_cmd(500, cmd(0.5, false));
        let out = r.run_cmd(1, cmd(0.5, true));
        assert_eq!(out.state, SafetyState::Armed);
        assert!(!out.valve_centre);
        assert_eq!(out.setpoint_m, 0.52);
        // Sensor fault and non-finite command also fault.
        r.x_override = None;
        r.sensors_ok = false;
        let out = r.run_cmd(1, cmd(0.5, true));
        assert_eq!(
            (out.state, out.reason),
            (SafetyState::Faulted, SafetyReason::SensorFault)
        );
        let mut r = Rig::new(0.5);
        let out = r.run_cmd(1, cmd(f64::INFINITY, true));
        assert_eq!(
            (out.state, out.reason),
            (SafetyState::Faulted, SafetyReason::NonFinite)
        );
    }

    #[test]
    fn hold_failure_faults() {
        let mut r = Rig::new(0.5);
        r.arm(0.5);
        r.link = LinkState::Lost;
        r.run_cmd(2, cmd(0.5, true));
        assert_eq!(r.sup.state(), SafetyState::Holding);
        // Before the settle time a large error is the servo still settling: no fault.
        r.x_override = Some(0.52);
        let out = r.run_cmd(100, cmd(0.5, true));
        assert_eq!(out.state, SafetyState::Holding);
        r.x_override = Some(0.504);
        let out = r.run_cmd(300, cmd(0.5, true));
        assert_eq!(out.state, SafetyState::Holding);
        r.x_override = Some(0.506);
        let out = r.run_cmd(1, cmd(0.5, true));
        assert_eq!(
            out.transition,
            Some((
                SafetyState::Holding,
                SafetyState::Faulted,
                SafetyReason::HoldFailure
            ))
        );
        assert!(out.valve_centre);
    }

    #[test]
    fn stop_request_and_deadman_release_stop() {
        let mut r = Rig::new(0.5);
        r.arm(0.5);
        let mut c = cmd(0.5, true);
        c.stop_request = true;
        let out = r.run_cmd(1, c);
        assert_eq!(
            (out.state, out.reason),
            (SafetyState::Stopping, SafetyReason::OperatorStop)
        );
        let mut r = Rig::new(0.5);
        r.arm(0.5);
        let out = r.run_cmd(1, cmd(0.5, false));
        assert_eq!(
            (out.state, out.reason),
            (SafetyState::Stopping, SafetyReason::OperatorStop)
        );
    }

    #[test]
    fn a_dropout_shorter_than_stale_ms_continues_the_commanded_motion() {
        // First-order hold: commands moving at 0.1 m/s, then 15 ms without one: the target
        // goes on at the command's velocity (no dead stop that rings the axis), then the
        // stream resumes without a jump.
        let mut r = Rig::new(0.5);
        r.arm(0.5);
        let moving = |k: u64| CommandView {
            setpoint_vel_mps: 0.1,
            ..cmd(0.5 + 0.1 * k as f64 * DT, true)
        };
        for k in 0..200 {
            r.run_cmd(1, moving(k));
        }
        let before = r.last.unwrap().setpoint_m;
        let mut out = r.last.unwrap();
        for _ in 0..15 {
            out = r.step();
        }
        assert_eq!(out.state, SafetyState::Armed);
        assert!(
            (out.setpoint_m - before - 0.1 * 0.015).abs() < 1e-9,
            "moved {} mm in the dropout",
            (out.setpoint_m - before) * 1e3
        );
        let resumed = r.run_cmd(1, moving(215));
        assert!((resumed.setpoint_m - out.setpoint_m - 0.1 * DT).abs() < 1e-9);
        // Past stale_ms the hold ends in a stop, as before.
        for _ in 0..25 {
            out = r.step();
        }
        assert_eq!(out.reason, SafetyReason::StaleCommand);
    }

    #[test]
    fn shutdown_stops_an_armed_axis_first_and_never_re_arms() {
        // While armed and moving: Stopping for ShutdownStop, even with the link lost at the
        // same tick (the request is why the axis stops).
        let mut r = Rig::new(0.3);
        r.arm(0.3);
        r.run_cmd(100, cmd(0.6, true));
        r.shutdown = true;
        r.link = LinkState::Lost;
        let out = r.run_cmd(1, cmd(0.6, true));
        assert_eq!(
            out.transition,
            Some((
                SafetyState::Armed,
                SafetyState::Stopping,
                SafetyReason::ShutdownStop
            ))
        );
        r.link = LinkState::Healthy;
        let mut state = out.state;
        for _ in 0..2000 {
            state = r.run_cmd(1, cmd(0.6, true)).state;
            if state == SafetyState::Holding {
                break;
            }
        }
        assert_eq!(state, SafetyState::Holding);
        assert_eq!(r.sup.reason(), SafetyReason::ShutdownStop);
        // The full re-arm procedure (healthy, release, press) does nothing any more.
        r.run_cmd(600, cmd(0.6, false));
        let out = r.run_cmd(200, cmd(0.6, true));
        assert_eq!(out.state, SafetyState::Holding);
        // Disarmed at the request: stays Disarmed through a re-arm procedure.
        let mut r = Rig::new(0.5);
        r.shutdown = true;
        r.run_cmd(600, cmd(0.5, false));
        let out = r.run_cmd(200, cmd(0.5, true));
        assert_eq!(out.state, SafetyState::Disarmed);
    }

    #[test]
    fn bad_dt_and_time_do_not_move_or_panic() {
        let mut s = SafetySupervisor::new(SafetyConfig::default(), 0.5);
        let mut input = SafetyInput {
            now_s: f64::NAN,
            command: Some(cmd(0.9, true)),
            command_age_s: f64::NAN,
            link: LinkState::Healthy,
            peer_alive: true,
            x_m: 0.5,
            v_mps: 0.0,
            sensors_ok: true,
            shutdown: false,
        };
        for dt in [0.0, f64::NAN, -1.0, f64::INFINITY, 1e300] {
            let out = s.step(dt, &input);
            assert_eq!(out.setpoint_m, 0.5);
        }
        input.now_s = 10.0;
        input.command_age_s = 0.0;
        s.step(DT, &input);
        input.now_s = 5.0; // backwards
        let out = s.step(DT, &input);
        assert_eq!(out.state, SafetyState::Disarmed);
    }

    fn arb_link() -> impl Strategy<Value = LinkState> {
        prop_oneof![
            6 => Just(LinkState::Healthy),
            1 => Just(LinkState::Degraded),
            1 => Just(LinkState::Lost),
        ]
    }

    fn arb_f64() -> impl Strategy<Value = f64> {
        prop_oneof![
            8 => -0.5f64..1.5,
            1 => Just(f64::NAN),
            1 => Just(f64::INFINITY),
            1 => Just(-1e300f64),
        ]
    }

    #[derive(Debug, Clone)]
    struct Tick {
        dt_s: f64,
        input: SafetyInput,
    }

    fn arb_tick() -> impl Strategy<Value = Tick> {
        (
            prop_oneof![8 => Just(0.001), 1 => Just(0.0), 1 => Just(f64::NAN), 1 => Just(-0.001), 1 => Just(0.5)],
            prop_oneof![8 => 0.0f64..100.0, 1 => Just(f64::NAN)],
            proptest::option::weighted(0.9, (arb_f64(), arb_f64(), any::<bool>(), prop::bool::weighted(0.05))),
            prop_oneof![6 => 0.0f64..0.03, 1 => Just(f64::INFINITY), 1 => Just(f64::NAN)],
            arb_link(),
            prop::bool::weighted(0.95),
            arb_f64(),
            prop::bool::weighted(0.97),
            prop::bool::weighted(0.02),
        )
            .prop_map(|(dt_s, now_s, c, age, link, peer_alive, x_m, sensors_ok, shutdown)| Tick {
                dt_s,
                input: SafetyInput {
                    now_s,
                    command: c.map(|(p, v, deadman, stop_request)| CommandView {
                        seq: 0,
                        setpoint_pos_m: p,
                        setpoint_vel_mps: v,
                        deadman,
                        stop_request,
                    }),
                    command_age_s: age,
                    link,
                    peer_alive,
                    x_m,
                    v_mps: 0.0,
                    sensors_ok,
                    shutdown,
                },
            })
    }

    proptest! {
        #![proptest_config(ProptestConfig { cases: 256, failure_persistence: None, rng_seed: proptest::test_runner::RngSeed::Fixed(0x5afe), ..ProptestConfig::default() })]
        #[test]
        fn random_inputs_never_panic_and_keep_invariants(ticks in prop::collection::vec(arb_tick(), 1..400), x0 in arb_f64()) {
            let cfg = SafetyConfig::default();
            let mut s = SafetySupervisor::new(cfg, x0);
            let mut prev_sp = s.setpoint_m;
            let mut prev_v = 0.0f64;
            let mut prev_state = s.state();
            for t in &ticks {
                let out = s.step(t.dt_s, &t.input);
                prop_assert!(out.setpoint_m.is_finite());
                prop_assert!(out.setpoint_vel_mps.is_finite());
                prop_assert!(out.setpoint_m >= cfg.stroke_min_m && out.setpoint_m <= cfg.stroke_max_m);
                prop_assert_eq!(out.valve_centre, out.state == SafetyState::Faulted);
                prop_assert_eq!(out.transition.is_some(), out.state != prev_state);
                // Entering Stopping re-bases the setpoint on the measured position on purpose.
                let rebased = out.state == SafetyState::Stopping && prev_state != SafetyState::Stopping;
                if prev_state != SafetyState::Faulted && out.state != SafetyState::Faulted && !rebased {
                    let dt = if t.dt_s.is_finite() && t.dt_s > 0.0 { t.dt_s.min(MAX_DT_S) } else { 0.0 };
                    let bound = cfg.max_speed_mps.max(prev_v.abs()) * dt + 1e-12;
                    prop_assert!((out.setpoint_m - prev_sp).abs() <= bound,
                        "step {} > {} in {:?}", (out.setpoint_m - prev_sp).abs(), bound, out.state);
                }
                prop_assert!(out.setpoint_vel_mps.abs() <= cfg.max_speed_mps + 1e-9);
                prev_sp = out.setpoint_m;
                prev_v = out.setpoint_vel_mps;
                prev_state = out.state;
            }
        }
    }
}
