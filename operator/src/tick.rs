//! One tick of the operator's loop, pure: device sample → mapping → robot force → force
//! rendering → passivity → deadman gate → command. No thread, clock, device or Zenoh here:
//! the 1 kHz loop (`runtime::rt`) reads the device, calls [`OperatorTick::step`] (which writes
//! the rendered force through the closure it is given) and hands the command on; tests call
//! the same function with made-up inputs.

use teleop_common::msg::{Command, RobotState};

use crate::device::DeviceReading;
use crate::force::{ForceConfig, ForceOutput, ForceRenderer};
use crate::mapping::{DeadmanGate, Mapping, MappingConfig, Setpoint};
use crate::passivity::{Passivity, PassivityConfig, PassivityOutput};

/// How long a stop request from the UI goes out in the commands \[s\], whatever the period.
pub const STOP_REQUEST_S: f64 = 0.1;

/// What the tick is built from.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct OperatorTickConfig {
    /// Loop period \[s\].
    pub period_s: f64,
    /// Device → stroke mapping.
    pub mapping: MappingConfig,
    /// Force rendering (its `limit_n` already bounded by the device's).
    pub force: ForceConfig,
    /// Passivity observer and controller.
    pub passivity: PassivityConfig,
    /// This operator session (non-zero).
    pub session_id: u64,
}

/// Everything from outside that one tick looks at.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TickInput {
    /// Loop tick number (the command's sequence is `tick + 1`).
    pub tick: u64,
    /// Loop time (tick · period) \[s\].
    pub t_s: f64,
    /// This tick's time on the station's monotonic clock \[s\] and \[ns\] (the clock the robot
    /// states' arrivals are stamped with).
    pub now_s: f64,
    /// The same instant \[ns\].
    pub now_ns: u64,
    /// The device's reading this tick (`None`: the read failed).
    pub reading: Option<DeviceReading>,
    /// The operator's enable (the UI's arm key; always on when headless).
    pub enabled: bool,
    /// The UI's stop requests so far (a change sends `stop_request` for [`STOP_REQUEST_S`]).
    pub stop_requests: u64,
    /// The newest robot state and its arrival time \[s\], if any came.
    pub state: Option<(RobotState, f64)>,
    /// The link is usable (not Lost, robot alive).
    pub link_ok: bool,
}

/// What one tick did: the command to send and everything the trace, the recording, the
/// status and the UI show of it.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct OpSample {
    /// The command for the robot.
    pub cmd: Command,
    /// Loop time \[s\].
    pub t_s: f64,
    /// The mapped setpoint.
    pub sp: Setpoint,
    /// The operator's enable.
    pub enabled: bool,
    /// The rendered force before passivity.
    pub force: ForceOutput,
    /// Robot force ÷ scale, opposing penetration, before clamp, rate limit and passivity \[N\].
    pub force_target_n: f64,
    /// Force commanded to the device along the mapped axis \[N\].
    pub force_hand_n: f64,
    /// The passivity controller's output.
    pub pc: PassivityOutput,
    /// The robot state used, with its arrival time \[s\].
    pub state: Option<(RobotState, f64)>,
    /// How old that state was \[s\] (∞ without one).
    pub state_age_s: f64,
    /// The link was usable.
    pub link_ok: bool,
    /// The device failed to read or to take the force this tick.
    pub device_fault: bool,
    /// The loop's last command (deadman released) after its last tick: published and
    /// recorded, not a tick of the trace.
    pub farewell: bool,
}

/// The state one tick carries to the next.
#[derive(Debug, Clone)]
pub struct OperatorTick {
    cfg: OperatorTickConfig,
    mapping: Mapping,
    force: ForceRenderer,
    passivity: Passivity,
    gate: DeadmanGate,
    last_reading: DeviceReading,
    seen_stops: u64,
    stop_until_tick: u64,
    stop_ticks: u64,
    axis: usize,
    sign: f64,
}

impl OperatorTick {
    /// A tick at rest.
    pub fn new(cfg: OperatorTickConfig) -> Self {
        let dt = if cfg.period_s.is_finite() && cfg.period_s > 0.0 {
            cfg.period_s
        } else {
            1e-3
        };
        Self {
            mapping: Mapping::new(cfg.mapping),
            force: ForceRenderer::new(cfg.force),
            passivity: Passivity::new(cfg.passivity),
            gate: DeadmanGate::default(),
            last_reading: DeviceReading {
                pos_mm: [0.0; 3],
                buttons: 0,
            },
            seen_stops: 0,
            stop_until_tick: 0,
            stop_ticks: (STOP_REQUEST_S / dt).ceil() as u64,
            axis: cfg.mapping.axis.min(2),
            sign: cfg.mapping.scale.signum(),
            cfg,
        }
    }

    /// One tick. `write_force` sends the force for the device's three axes to the device and
    /// says whether it took it (a failure is a device fault this tick: the deadman goes out
    /// released).
    pub fn step(
        &mut self,
        input: &TickInput,
        write_force: impl FnOnce([f64; 3]) -> bool,
    ) -> OpSample {
        let dt = self.cfg.period_s;
        let mut device_fault = false;
        match input.reading {
            Some(rd) => self.last_reading = rd,
            // The mapping holds the last good reading; the gate releases the deadman.
            None => device_fault = true,
        }
        let sp = self.mapping.step(dt, &self.last_reading);
        if input.stop_requests != self.seen_stops {
            self.seen_stops = input.stop_requests;
            self.stop_until_tick = input.tick + self.stop_ticks;
        }
        let state_age_s = input
            .state
            .as_ref()
            .map_or(f64::INFINITY, |(_, a)| input.now_s - a);
        let robot_force_n = input.state.as_ref().map_or(0.0, |(s, _)| s.force_n);
        let f = self
            .force
            .step(dt, robot_force_n, state_age_s, input.link_ok);
        let pc = self.passivity.step(
            dt,
            sp.device_m,
            f.force_n * self.sign,
            self.cfg.force.limit_n,
        );
        let mut dev_force = [0.0; 3];
        dev_force[self.axis] = pc.force_n;
        if !write_force(dev_force) {
            device_fault = true;
        }
        let cmd = Command {
            session_id: self.cfg.session_id,
            seq: input.tick + 1,
            sent_ns: input.now_ns,
            setpoint_pos_m: sp.pos_m,
            setpoint_vel_mps: sp.vel_mps,
            deadman: self.gate.step(sp.deadman, input.enabled, device_fault),
            stop_request: input.tick < self.stop_until_tick,
            echo_seq: input.state.as_ref().map_or(0, |(s, _)| s.seq),
            echo_t_ns: input.state.as_ref().map_or(0, |(s, _)| s.t_ns),
            echo_hold_ns: input
                .state
                .as_ref()
                .map_or(0, |(_, a)| input.now_ns.saturating_sub((a * 1e9) as u64)),
        };
        OpSample {
            cmd,
            t_s: input.t_s,
            sp,
            enabled: input.enabled,
            force: f,
            force_target_n: -robot_force_n / self.cfg.force.scale_down,
            force_hand_n: pc.force_n,
            pc,
            state: input.state,
            state_age_s,
            link_ok: input.link_ok,
            device_fault,
            farewell: false,
        }
    }

    /// The loop's last command after its last tick `last`: the deadman released and a stop
    /// request, so that the robot stops because the operator let go (OperatorStop), not
    /// because the stream went stale.
    pub fn farewell(last: &OpSample, tick: u64, now_ns: u64) -> OpSample {
        let mut s = *last;
        s.cmd.seq = tick + 1;
        s.cmd.sent_ns = now_ns;
        s.cmd.deadman = false;
        s.cmd.stop_request = true;
        s.farewell = true;
        s
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::device::BUTTON_1;
    use teleop_common::msg::{SafetyReason, SafetyState};

    const DT: f64 = 1e-3;

    fn tick() -> OperatorTick {
        OperatorTick::new(OperatorTickConfig {
            period_s: DT,
            mapping: MappingConfig::default(),
            force: ForceConfig::default(),
            passivity: PassivityConfig::default(),
            session_id: 42,
        })
    }

    fn input(k: u64, buttons: u32) -> TickInput {
        TickInput {
            tick: k,
            t_s: k as f64 * DT,
            now_s: k as f64 * DT,
            now_ns: k * 1_000_000,
            reading: Some(DeviceReading {
                pos_mm: [10.0, 0.0, 0.0],
                buttons,
            }),
            enabled: true,
            stop_requests: 0,
            state: None,
            link_ok: true,
        }
    }

    fn state(force_n: f64) -> RobotState {
        RobotState {
            seq: 7,
            t_ns: 5,
            tick: 5,
            echo_seq: 1,
            echo_sent_ns: 0,
            hold_ns: 0,
            echo_session_id: 42,
            pos_m: 0.5,
            vel_mps: 0.0,
            setpoint_pos_m: 0.5,
            force_n,
            force_saturated: false,
            p1_pa: 0.0,
            p2_pa: 0.0,
            u_v: 0.0,
            us_v: 0.0,
            ps_pa: 7e6,
            gains: [33.0, 0.3, 0.03],
            safety: SafetyState::Armed,
            safety_reason: SafetyReason::None,
            authority_session_id: 42,
        }
    }

    #[test]
    fn a_tick_maps_the_device_into_a_command_and_echoes_the_state() {
        let mut t = tick();
        let mut written = None;
        let mut i = input(9, 0);
        i.state = Some((state(0.0), 0.0085));
        let s = t.step(&i, |f| {
            written = Some(f);
            true
        });
        assert_eq!(
            (s.cmd.session_id, s.cmd.seq, s.cmd.sent_ns),
            (42, 10, 9_000_000)
        );
        assert_eq!(s.cmd.setpoint_pos_m, s.sp.pos_m);
        assert_eq!((s.cmd.echo_seq, s.cmd.echo_t_ns), (7, 5));
        // Held 0.5 ms at this station (arrival 8.5 ms, now 9 ms).
        assert_eq!(s.cmd.echo_hold_ns, 500_000);
        assert!((s.state_age_s - 0.0005).abs() < 1e-12);
        assert!(written.is_some() && !s.device_fault && !s.farewell);
        assert!(!s.cmd.deadman, "released: not pressed");
    }

    #[test]
    fn the_deadman_needs_a_release_first_and_a_fault_releases_it() {
        let mut t = tick();
        // Held from the start: never counts (the gate must see a release first).
        assert!(!t.step(&input(0, BUTTON_1), |_| true).cmd.deadman);
        assert!(!t.step(&input(1, 0), |_| true).cmd.deadman);
        assert!(t.step(&input(2, BUTTON_1), |_| true).cmd.deadman);
        // The device did not take the force: released this very tick.
        let s = t.step(&input(3, BUTTON_1), |_| false);
        assert!(s.device_fault && !s.cmd.deadman);
        // A failed read: released, the mapping keeps the last position.
        let mut i = input(4, BUTTON_1);
        i.reading = None;
        let s = t.step(&i, |_| true);
        assert!(s.device_fault && !s.cmd.deadman);
    }

    #[test]
    fn a_ui_stop_goes_out_for_a_tenth_of_a_second() {
        let mut t = tick();
        let mut stops = 0;
        let mut i = input(100, 0);
        i.stop_requests = 1;
        assert!(t.step(&i, |_| true).cmd.stop_request);
        for k in 101..200 {
            let mut i = input(k, 0);
            i.stop_requests = 1;
            stops += u32::from(t.step(&i, |_| true).cmd.stop_request);
        }
        assert_eq!(stops, 99);
        i.tick = 200;
        assert!(!t.step(&i, |_| true).cmd.stop_request);
    }

    #[test]
    fn the_robot_force_comes_back_scaled_and_the_farewell_releases() {
        let mut t = tick();
        let mut i = input(0, 0);
        let mut f = [0.0; 3];
        for k in 0..200 {
            i = input(k, 0);
            i.state = Some((state(35.0), k as f64 * DT));
            t.step(&i, |x| {
                f = x;
                true
            });
        }
        // 35 N on the robot opposes penetration: -1 N in the hand (35:1), after the ramp.
        assert!((f[0] + 1.0).abs() < 1e-6, "{f:?}");
        let last = t.step(&i, |_| true);
        assert_eq!(last.force_target_n, -1.0);
        let bye = OperatorTick::farewell(&last, 500, 123);
        assert!(bye.farewell && !bye.cmd.deadman && bye.cmd.stop_request);
        assert_eq!((bye.cmd.seq, bye.cmd.sent_ns), (501, 123));
    }
}
