//! The 1 kHz real-time loop, on its own thread.
//!
//! Each tick: newest command from the latest-value slot → [`RobotTick::step`] (watchdog,
//! safety supervisor, PID with the switch's blended gains or the stop servo) → plant →
//! samples out through wait-free queues. A stop request is a controlled stop first: the
//! loop runs on through the supervisor's ShutdownStop until [`Shutdown`] says the piston
//! stands still (or a second request, or the bound), then centres the valve
//! (`Plant::safe_state`) and only then ends. The loop never
//! waits on the network, the tuner, the disk or a lock held by another thread; it allocates
//! nothing after start-up; it counts every overrun. Deadlines are absolute (tick k is due at
//! start + k·period, `clock::Pacer`), so timing errors never accumulate; after a stall the
//! missed ticks run back to back (the emulated plant's time is the tick count).

use std::sync::Arc;
use std::sync::atomic::{AtomicBool, AtomicU8, AtomicU64, Ordering};
use std::thread::JoinHandle;
use std::time::Duration;

use teleop_common::clock::{AfterStall, Clock, Lateness, MonotonicClock, Pacer};
use teleop_common::link::slot::SlotReader;
use teleop_common::msg::{Command, LinkState, SafetyReason, SafetyState};
use teleop_common::schema::robot::{LatenessFigures, SearchLateness};
use teleop_common::shutdown::{StopCause, StopRequests};

use super::reident::ReidentSample;
use crate::control::damping::DampingConfig;
use crate::control::safety::{CommandView, SafetyConfig};
use crate::control::servo::StopServoConfig;
use crate::control::shutdown::{Shutdown, ShutdownConfig, ShutdownFigures, ShutdownInput};
use crate::control::tick::{RobotTick, TickConfig, TickInput};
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
    /// The command's send time, operator clock \[ns\].
    pub sent_ns: u64,
    /// When it arrived here, robot clock \[s\].
    pub arrival_s: f64,
}

/// What the loop hands out every tick (to the publisher and the recorder).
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
    /// Loop time \[s\].
    pub t_s: f64,
    /// The setpoint the servo tracks (the tuner's reference) \[m\].
    pub ref_m: f64,
    /// The sensors.
    pub meas: Measurement,
    /// The valve command applied \[V\].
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

/// Settings of the loop.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LoopConfig {
    /// Period \[s\].
    pub period_s: f64,
    /// SCHED_FIFO priority to request (None: normal scheduling).
    pub rt_priority: Option<u8>,
    /// Ask to stop after this long (None: until a stop request) \[s\].
    pub duration_s: Option<f64>,
    /// The end of control at a stop request.
    pub shutdown: ShutdownConfig,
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
    /// Samples to the re-identification thread.
    pub reident_tx: Option<rtrb::Producer<ReidentSample>>,
    /// New switch states from the tuner.
    pub switch_rx: Option<rtrb::Consumer<IntelligentSwitch>>,
    /// The station's stop requests: the first starts the controlled stop, a second centres
    /// the valve at once.
    pub requests: StopRequests,
    /// Set by the loop at the first stop request: the tuner cancels its search and ends.
    pub tuner_cancel: Arc<AtomicBool>,
    /// The publisher thread, woken after each sample.
    pub wake: Option<std::thread::Thread>,
    /// Counters for the link report.
    pub counters: Arc<LoopCounters>,
    /// The tuner's status, with a tuner: its `searching` flag splits the loop's lateness.
    pub tuner_status: Option<Arc<super::tuner::TunerStatus>>,
}

fn figures_of(l: &Lateness) -> LatenessFigures {
    LatenessFigures {
        ticks: l.wakeups(),
        late_p50_us: l.quantile_us(0.5),
        late_p99_us: l.quantile_us(0.99),
        late_max_us: l.max_us(),
        overruns: l.overruns(),
    }
}

/// What the loop reports when it ends.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LoopReport {
    /// Ticks run.
    pub ticks: u64,
    /// Overruns.
    pub overruns: u64,
    /// Wake-up lateness, median \[µs\].
    pub late_p50_us: u64,
    /// 99th percentile \[µs\].
    pub late_p99_us: u64,
    /// Largest \[µs\].
    pub late_max_us: u64,
    /// Whether SCHED_FIFO was granted.
    pub realtime: bool,
    /// Whether memory was locked.
    pub memory_locked: bool,
    /// Stalls of the loop (wake-ups more than 2 ms late on the previous one), which the
    /// command watchdog does not count against the link ([`CommandAge`](crate::control::command_age::CommandAge)).
    pub stalls: u64,
    /// The longest stall \[ms\].
    pub longest_stall_ms: f64,
    /// With a tuner: the lateness while a search ran and while none did.
    pub by_search: Option<SearchLateness>,
    /// How control ended.
    pub shutdown: ShutdownFigures,
    /// Whether the plant accepted its safe state (valve centred).
    pub valve_centred: bool,
}

/// Everything the loop owns. Dropping it without the loop's own end of control (the loop
/// thread unwinding from a panic) still centres the valve.
#[derive(Debug)]
pub struct LoopParts {
    /// The plant.
    pub plant: Box<dyn Plant + Send>,
    /// Safe stop.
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
    /// Piston areas (A1, A2) for the load force \[m²\].
    pub areas_m2: (f64, f64),
}

impl Drop for LoopParts {
    fn drop(&mut self) {
        if !self.plant.is_safe() {
            match self.plant.safe_state() {
                Ok(()) => tracing::error!(
                    "the loop ended without its controlled stop (a panic?): valve centred"
                ),
                Err(e) => tracing::error!(
                    "the loop ended without its controlled stop, and centring the valve failed: {e}"
                ),
            }
        }
    }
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
                "SCHED_FIFO refused (needs CAP_SYS_NICE or an rtprio limit): the 1 kHz loop runs with normal scheduling and its lateness is not bounded"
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
    let mut tick_state = RobotTick::new(
        &TickConfig {
            period_s: dt,
            safety: parts.safety,
            pid: parts.pid,
            damping: parts.damping,
            stop_servo: parts.stop_servo,
            areas_m2: parts.areas_m2,
        },
        first.x_m,
    );
    let mut shutdown = Shutdown::new(cfg.shutdown, dt);
    // Catch up after a stall: the emulated plant's time is the tick count.
    let mut pacer = Pacer::new(period, AfterStall::CatchUp);
    // [no search running, a search running] at each wake-up, with a tuner.
    let mut by_search = io
        .tuner_status
        .as_ref()
        .map(|t| (Arc::clone(t), [Lateness::new(), Lateness::new()]));
    let max_ticks = cfg.duration_s.map(|d| (d / dt).round() as u64);
    let figures = loop {
        let wake = pacer.wait();
        let tick = wake.tick;
        if let Some((t, split)) = by_search.as_mut() {
            let i = usize::from(t.searching().is_some());
            split[i].record(wake.late_s, dt, wake.skipped);
        }
        if wake.overrun {
            io.counters
                .overruns
                .store(pacer.lateness().overruns(), Ordering::Relaxed);
        }

        let t_s = tick as f64 * dt;
        if max_ticks == Some(tick) {
            io.requests.request(StopCause::Duration);
        }
        let requests = io.requests.count();
        if requests > 0 && !shutdown.requested() {
            // Cancel the search now: it then ends while the piston stops.
            io.tuner_cancel.store(true, Ordering::Release);
        }
        let now_s = parts.clock.now_s();
        // Newest gains schedule from the tuner, if any.
        if let Some(rx) = io.switch_rx.as_mut() {
            while let Ok(sw) = rx.pop() {
                parts.switch = sw;
            }
        }
        let stamped = io.cmd.latest().cloned();
        let meas = parts.plant.measure();
        let input = TickInput {
            now_s,
            command: stamped.as_ref().map(|s| {
                (
                    CommandView {
                        seq: s.value.seq,
                        setpoint_pos_m: s.value.setpoint_pos_m,
                        setpoint_vel_mps: s.value.setpoint_vel_mps,
                        deadman: s.value.deadman,
                        stop_request: s.value.stop_request,
                    },
                    s.arrival_s,
                )
            }),
            link: link_from_u8(io.link_state.load(Ordering::Acquire)),
            peer_alive: io.peer_alive.load(Ordering::Acquire),
            shutdown: requests > 0,
        };
        let gains = parts.switch.gains_at(t_s);
        let state_before = tick_state.safety_state();
        let out = tick_state.step(&input, &meas, &gains);
        let truth = parts.plant.truth();
        let end = shutdown.step(&ShutdownInput {
            t_s,
            requests,
            cause: io.requests.first_cause().unwrap_or(StopCause::Error),
            state_before,
            state: out.safety.state,
            x_m: meas.x_m,
            v_mps: meas.v_mps,
        });
        let u_v = if end.is_some() {
            // Control ends this tick: the valve goes to centre instead of this command.
            0.0
        } else {
            // A plant fault (non-finite state) is latched in the plant and shows up as a
            // sensor fault on the next tick: the supervisor then centres the valve.
            let _ = parts.plant.step(out.u_v, dt);
            out.u_v
        };
        let valve_centred = end.is_some() && parts.plant.safe_state().is_ok();

        let sample = StateSample {
            tick,
            t_s,
            watchdog_age_s: out.watchdog_age_s,
            cmd: stamped.map(|s| CmdEcho {
                session_id: s.value.session_id,
                seq: s.value.seq,
                sent_ns: s.value.sent_ns,
                arrival_s: s.arrival_s,
            }),
            meas,
            true_x_m: truth.map(|t| t.state.x_m()),
            true_v_mps: truth.map(|t| t.state.v_mps()),
            setpoint_m: out.safety.setpoint_m,
            u_v,
            gains,
            safety: out.safety.state,
            reason: out.safety.reason,
            transition: out.safety.transition,
        };
        if io.state_tx.push(sample).is_err() {
            io.counters.state_drops.fetch_add(1, Ordering::Relaxed);
        }
        if let Some(w) = io.wake.as_ref() {
            w.unpark();
        }
        let tracking = out.tracking();
        if let Some(tx) = io.reident_tx.as_mut() {
            let rs = ReidentSample {
                t_s,
                meas,
                u_v,
                tracking,
            };
            if tx.push(rs).is_err() {
                io.counters.reident_drops.fetch_add(1, Ordering::Relaxed);
            }
        }
        if let Some(tx) = io.tuner_tx.as_mut() {
            let ts = TunerSample {
                t_s,
                ref_m: out.safety.setpoint_m,
                meas,
                u_v,
                tracking,
                pid: out.pid_before,
                gains,
            };
            if tx.push(ts).is_err() {
                io.counters.tuner_drops.fetch_add(1, Ordering::Relaxed);
            }
        }
        io.counters.ticks.store(tick + 1, Ordering::Relaxed);
        if (tick + 1).is_multiple_of(100) {
            let l = pacer.lateness();
            io.counters
                .late_p99_us
                .store(l.quantile_us(0.99), Ordering::Relaxed);
            io.counters.late_max_us.store(l.max_us(), Ordering::Relaxed);
        }
        if let Some(f) = end {
            break (f, valve_centred);
        }
    };
    io.tuner_cancel.store(true, Ordering::Release);
    if let Some(w) = io.wake.as_ref() {
        w.unpark();
    }
    let l = pacer.lateness();
    LoopReport {
        ticks: pacer.next_tick(),
        overruns: l.overruns(),
        late_p50_us: l.quantile_us(0.5),
        late_p99_us: l.quantile_us(0.99),
        late_max_us: l.max_us(),
        realtime,
        memory_locked,
        stalls: tick_state.stalls(),
        longest_stall_ms: tick_state.longest_stall_s() * 1e3,
        by_search: by_search.map(|(_, [idle, searching])| SearchLateness {
            searching: figures_of(&searching),
            idle: figures_of(&idle),
        }),
        shutdown: figures.0,
        valve_centred: figures.1,
    }
}
