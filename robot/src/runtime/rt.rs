//! The 1 kHz real-time loop, on its own thread.
//!
//! Each tick: newest command from the latest-value slot → safety supervisor → PID with the
//! switch's (blended) gains → plant → samples out through wait-free queues. The loop never
//! waits on the network, the tuner, the disk or a lock held by another thread; it allocates
//! nothing after start-up; it counts every overrun. Deadlines are absolute (tick k is due at
//! start + k·period), so timing errors never accumulate.

use std::sync::Arc;
use std::sync::atomic::{AtomicBool, AtomicU8, AtomicU64, Ordering};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use teleop_common::clock::{Clock, MonotonicClock};
use teleop_common::link::slot::SlotReader;
use teleop_common::msg::{Command, LinkState, SafetyReason, SafetyState};

use crate::control::command_age::CommandAge;
use crate::control::damping::DampingConfig;
use crate::control::safety::{CommandView, SafetyConfig, SafetyInput, SafetySupervisor};
use crate::control::servo::{Servo, StopServoConfig};
use crate::control::{Gains, Pid, PidConfig};
use crate::plant::{Measurement, Plant};
use crate::tuning::switch::IntelligentSwitch;

/// The echo of the command a state answers.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CmdEcho {
    /// The command's session.
    pub session_id: u64,
    /// The command's sequence.
    pub seq: u64,
    /// The command's send time, operator clock [ns].
    pub sent_ns: u64,
    /// When it arrived here, robot clock [s].
    pub arrival_s: f64,
}

/// What the loop hands out every tick (to the publisher and the recorder).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct StateSample {
    /// Tick number.
    pub tick: u64,
    /// Loop time (tick · period) [s].
    pub t_s: f64,
    /// The newest command used, if any.
    pub cmd: Option<CmdEcho>,
    /// The command's age the watchdog judged this tick: its age in the loop's running time
    /// ([`CommandAge`]) [s] (∞ without a command).
    pub watchdog_age_s: f64,
    /// The sensors.
    pub meas: Measurement,
    /// True position of an emulated plant [m].
    pub true_x_m: Option<f64>,
    /// True velocity of an emulated plant [m/s].
    pub true_v_mps: Option<f64>,
    /// The safety-filtered setpoint the servo tracks [m].
    pub setpoint_m: f64,
    /// The valve command applied [V].
    pub u_v: f64,
    /// The gains in the loop.
    pub gains: Gains,
    /// Safety state.
    pub safety: SafetyState,
    /// Why.
    pub reason: SafetyReason,
    /// Set on the tick the safety state changed: (from, to, reason).
    pub transition: Option<(SafetyState, SafetyState, SafetyReason)>,
}

/// What the loop hands the tuner every tick.
#[derive(Debug, Clone, PartialEq)]
pub struct TunerSample {
    /// Loop time [s].
    pub t_s: f64,
    /// The setpoint the servo tracks (the tuner's reference) [m].
    pub ref_m: f64,
    /// The sensors.
    pub meas: Measurement,
    /// The valve command applied [V].
    pub u_v: f64,
    /// The controller's state before this tick's update.
    pub pid: Pid,
    /// Whether the servo is tracking the operator (Armed or SpeedLimited).
    pub tracking: bool,
    /// The gains in the loop this tick.
    pub gains: Gains,
}

/// Counters the loop publishes for the link report (written by the loop, read anywhere).
#[derive(Debug, Default)]
pub struct LoopCounters {
    /// Ticks run.
    pub ticks: AtomicU64,
    /// Ticks that started more than one period late.
    pub overruns: AtomicU64,
    /// 99th percentile of the wake-up lateness [µs].
    pub jitter_p99_us: AtomicU64,
    /// Largest wake-up lateness [µs].
    pub jitter_max_us: AtomicU64,
    /// States dropped because the publisher's queue was full.
    pub state_drops: AtomicU64,
    /// Samples dropped because the tuner's queue was full.
    pub tuner_drops: AtomicU64,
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

/// Settings of the loop.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LoopConfig {
    /// Period [s].
    pub period_s: f64,
    /// SCHED_FIFO priority to request (None: normal scheduling).
    pub rt_priority: Option<u8>,
    /// Stop after this long (None: until told to stop) [s].
    pub duration_s: Option<f64>,
}

/// The loop's connections to the rest of the station.
#[derive(Debug)]
pub struct LoopIo {
    /// Newest authorised command.
    pub cmd: SlotReader<Command>,
    /// Link state from the monitor (see [`link_to_u8`]).
    pub link_state: Arc<AtomicU8>,
    /// Operator liveliness.
    pub peer_alive: Arc<AtomicBool>,
    /// Samples to the publisher.
    pub state_tx: rtrb::Producer<StateSample>,
    /// Samples to the tuner.
    pub tuner_tx: Option<rtrb::Producer<TunerSample>>,
    /// New switch states from the tuner.
    pub switch_rx: Option<rtrb::Consumer<IntelligentSwitch>>,
    /// Set to stop the loop.
    pub stop: Arc<AtomicBool>,
    /// The publisher thread, woken after each sample.
    pub wake: Option<std::thread::Thread>,
    /// Counters for the link report.
    pub counters: Arc<LoopCounters>,
}

/// What the loop reports when it ends.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LoopReport {
    /// Ticks run.
    pub ticks: u64,
    /// Overruns.
    pub overruns: u64,
    /// Wake-up lateness percentiles [µs].
    pub jitter_p50_us: u64,
    /// 99th percentile [µs].
    pub jitter_p99_us: u64,
    /// Largest [µs].
    pub jitter_max_us: u64,
    /// Whether SCHED_FIFO was granted.
    pub realtime: bool,
    /// Whether memory was locked.
    pub memory_locked: bool,
    /// Stalls of the loop (wake-ups more than 2 ms late on the previous one), which the
    /// command watchdog does not count against the link ([`CommandAge`]).
    pub stalls: u64,
    /// The longest stall [ms].
    pub longest_stall_ms: f64,
}

/// Everything the loop owns.
#[derive(Debug)]
pub struct LoopParts {
    /// The plant.
    pub plant: Box<dyn Plant + Send>,
    /// Safety settings.
    pub safety: SafetyConfig,
    /// Controller settings.
    pub pid: PidConfig,
    /// The switch (its gains are blended into the loop).
    pub switch: IntelligentSwitch,
    /// The clock shared with the I/O side (command arrival times).
    pub clock: MonotonicClock,
    /// Pressure feedback of the stop and the hold.
    pub damping: DampingConfig,
    /// The stop servo (hold gains, feed-forward).
    pub stop_servo: StopServoConfig,
    /// Piston areas (A1, A2) for the load force [m²].
    pub areas_m2: (f64, f64),
}

/// Locks the process's memory (no page faults in the loop); returns whether it worked.
pub fn lock_memory() -> bool {
    use nix::sys::mman::{MlockAllFlags, mlockall};
    mlockall(MlockAllFlags::MCL_CURRENT | MlockAllFlags::MCL_FUTURE).is_ok()
}

/// Starts the loop on its own thread.
pub fn spawn(
    cfg: LoopConfig,
    mut parts: LoopParts,
    mut io: LoopIo,
    memory_locked: bool,
) -> std::io::Result<JoinHandle<LoopReport>> {
    std::thread::Builder::new().name("rt-loop".into()).spawn(move || {
        let realtime = cfg.rt_priority.is_some_and(teleop_common::sched::make_realtime);
        if cfg.rt_priority.is_some() && !realtime {
            tracing::warn!(
                "SCHED_FIFO refused (needs CAP_SYS_NICE or an rtprio limit): the 1 kHz loop runs with normal scheduling and its jitter is not bounded"
            );
        }
        run_loop(cfg, &mut parts, &mut io, realtime, memory_locked)
    })
}

fn run_loop(
    cfg: LoopConfig,
    parts: &mut LoopParts,
    io: &mut LoopIo,
    realtime: bool,
    memory_locked: bool,
) -> LoopReport {
    let period = Duration::from_secs_f64(cfg.period_s);
    let dt = cfg.period_s;
    let first = parts.plant.measure();
    let mut safety = SafetySupervisor::new(parts.safety, first.x_m);
    let mut command_age = CommandAge::new(dt, parts.safety.stall_discount_max_ms * 1e-3);
    let mut servo = Servo::new(parts.pid, parts.damping, parts.stop_servo, parts.areas_m2);
    let mut jitter = hdrhistogram::Histogram::<u64>::new_with_bounds(1, 10_000_000, 3).ok();
    let mut overruns = 0u64;
    let mut max_late_us = 0u64;
    let start = Instant::now();
    let max_ticks = cfg.duration_s.map(|d| (d / dt).round() as u64);
    let mut tick: u64 = 0;
    loop {
        if io.stop.load(Ordering::Acquire) || max_ticks.is_some_and(|m| tick >= m) {
            break;
        }
        // Absolute deadline of this tick.
        let deadline = start + period.mul_f64(tick as f64);
        let now = Instant::now();
        if deadline > now {
            std::thread::sleep(deadline - now);
        }
        let woke = Instant::now();
        let late = woke.saturating_duration_since(deadline);
        let late_us = late.as_micros() as u64;
        if let Some(h) = jitter.as_mut() {
            let _ = h.record(late_us.max(1));
        }
        max_late_us = max_late_us.max(late_us);
        if late > period {
            overruns += 1;
            io.counters.overruns.store(overruns, Ordering::Relaxed);
        }

        let t_s = tick as f64 * dt;
        let now_s = parts.clock.now_s();
        // Newest gains schedule from the tuner, if any.
        if let Some(rx) = io.switch_rx.as_mut() {
            while let Ok(sw) = rx.pop() {
                parts.switch = sw;
            }
        }
        let stamped = io.cmd.latest().cloned();
        let meas = parts.plant.measure();
        let sensors_ok = meas.is_finite();
        let watchdog_age_s = command_age.step(now_s, stamped.as_ref().map(|s| s.arrival_s));
        let input = SafetyInput {
            now_s,
            command: stamped.as_ref().map(|s| CommandView {
                seq: s.value.seq,
                setpoint_pos_m: s.value.setpoint_pos_m,
                setpoint_vel_mps: s.value.setpoint_vel_mps,
                deadman: s.value.deadman,
                stop_request: s.value.stop_request,
            }),
            command_age_s: watchdog_age_s,
            link: link_from_u8(io.link_state.load(Ordering::Acquire)),
            peer_alive: io.peer_alive.load(Ordering::Acquire),
            x_m: meas.x_m,
            v_mps: meas.v_mps,
            sensors_ok,
        };
        let out = safety.step(dt, &input);
        let gains = parts.switch.gains_at(t_s);
        let pid_before = servo.pid().clone();
        let u_v = servo.update(&gains, &out, &meas, dt);
        let truth = parts.plant.truth();
        // A plant fault (non-finite state) is latched in the plant and shows up as a
        // sensor fault on the next tick: the supervisor then centres the valve.
        let _ = parts.plant.step(u_v, dt);

        let sample = StateSample {
            tick,
            t_s,
            watchdog_age_s,
            cmd: stamped.map(|s| CmdEcho {
                session_id: s.value.session_id,
                seq: s.value.seq,
                sent_ns: s.value.sent_ns,
                arrival_s: s.arrival_s,
            }),
            meas,
            true_x_m: truth.map(|t| t.state.x_m()),
            true_v_mps: truth.map(|t| t.state.v_mps()),
            setpoint_m: out.setpoint_m,
            u_v,
            gains,
            safety: out.state,
            reason: out.reason,
            transition: out.transition,
        };
        if io.state_tx.push(sample).is_err() {
            io.counters.state_drops.fetch_add(1, Ordering::Relaxed);
        }
        if let Some(w) = io.wake.as_ref() {
            w.unpark();
        }
        if let Some(tx) = io.tuner_tx.as_mut() {
            let ts = TunerSample {
                t_s,
                ref_m: out.setpoint_m,
                meas,
                u_v,
                pid: pid_before,
                tracking: matches!(out.state, SafetyState::Armed | SafetyState::SpeedLimited),
                gains,
            };
            if tx.push(ts).is_err() {
                io.counters.tuner_drops.fetch_add(1, Ordering::Relaxed);
            }
        }
        tick += 1;
        io.counters.ticks.store(tick, Ordering::Relaxed);
        if tick.is_multiple_of(100) {
            if let Some(h) = jitter.as_ref() {
                io.counters
                    .jitter_p99_us
                    .store(h.value_at_quantile(0.99), Ordering::Relaxed);
            }
            io.counters
                .jitter_max_us
                .store(max_late_us, Ordering::Relaxed);
        }
    }
    if let Some(w) = io.wake.as_ref() {
        w.unpark();
    }
    let (p50, p99) = jitter.as_ref().map_or((0, 0), |h| {
        (h.value_at_quantile(0.5), h.value_at_quantile(0.99))
    });
    LoopReport {
        ticks: tick,
        overruns,
        jitter_p50_us: p50,
        jitter_p99_us: p99,
        jitter_max_us: max_late_us,
        realtime,
        memory_locked,
        stalls: command_age.stalls(),
        longest_stall_ms: command_age.longest_stall_s() * 1e3,
    }
}
