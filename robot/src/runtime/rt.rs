//! The 1 kHz real-time loop, on its own thread.
//!
//! Each tick: newest command from the latest-value slot → [`ServoLoop::step`] (watchdog,
//! safety supervisor, PID with the switch's blended gains or the stop servo, the plant) →
//! the tick's sample out through a wait-free queue. A stop request is a controlled stop
//! first: the loop runs on through the supervisor's ShutdownStop until the end of control
//! ([`crate::control::shutdown::Shutdown`]) says the piston stands still (or a second
//! request, or the bound), then centres the valve (`Plant::safe_state`) and only then ends. The loop never
//! waits on the network, the tuner, the disk or a lock held by another thread; it allocates
//! nothing after start-up; it counts every overrun. Deadlines are absolute (tick k is due at
//! start + k·period, `clock::Pacer`), so timing errors never accumulate; after a stall the
//! missed ticks run back to back (the emulated plant's time is the tick count).

use std::sync::Arc;
use std::sync::atomic::{AtomicBool, AtomicU8, Ordering};
use std::thread::JoinHandle;
use std::time::Duration;

use teleop_common::clock::{AfterStall, Clock, Lateness, MonotonicClock, Pacer, Wake};
use teleop_common::link::slot::SlotReader;
use teleop_common::msg::Command;
use teleop_common::schema::robot::{LatenessFigures, SearchLateness};
use teleop_common::shutdown::{StopCause, StopRequests};

use super::msg::{CmdEcho, LoopCounters, StateSample, link_from_u8};
use super::status::TunerStatus;
use crate::control::damping::DampingConfig;
use crate::control::safety::{CommandView, SafetyConfig};
use crate::control::servo::StopServoConfig;
use crate::control::servo_loop::{LoopInput, LoopStep, ServoLoop};
use crate::control::shutdown::{ShutdownConfig, ShutdownFigures};
use crate::control::tick::{TickConfig, TickInput};
use crate::control::{Gains, PidConfig};
use crate::plant::Plant;
use crate::tuning::switch::IntelligentSwitch;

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
    /// Link state from the monitor (see [`super::msg::link_to_u8`]).
    pub link_state: Arc<AtomicU8>,
    /// Operator liveliness.
    pub peer_alive: Arc<AtomicBool>,
    /// Samples to the publisher (and through its fan-out to the tuner and the identifier).
    pub state_tx: rtrb::Producer<StateSample>,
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
    pub tuner_status: Option<Arc<TunerStatus>>,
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
        let mut state = LoopState::new(&cfg, &mut parts, &io);
        let (figures, valve_centred) = loop {
            let wake = state.pacer.wait();
            state.account(&wake, &io);
            if let Some(end) = state.tick(wake.tick, &mut parts, &mut io) {
                break end;
            }
        };
        io.tuner_cancel.store(true, Ordering::Release);
        if let Some(w) = io.wake.as_ref() {
            w.unpark();
        }
        state.report(realtime, memory_locked, figures, valve_centred)
    })
}

/// The loop's state from tick to tick besides its parts.
struct LoopState {
    period_s: f64,
    servo: ServoLoop,
    /// Absolute deadlines; after a stall the missed ticks run back to back (the emulated
    /// plant's time is the tick count).
    pacer: Pacer,
    /// With a tuner: the lateness at each wake-up with no search running, and with one.
    by_search: Option<(Arc<TunerStatus>, [Lateness; 2])>,
    /// The tick at which the run time ends, if it is bounded.
    max_ticks: Option<u64>,
}

impl LoopState {
    fn new(cfg: &LoopConfig, parts: &mut LoopParts, io: &LoopIo) -> Self {
        let dt = cfg.period_s;
        let tick = TickConfig {
            period_s: dt,
            safety: parts.safety,
            pid: parts.pid,
            damping: parts.damping,
            stop_servo: parts.stop_servo,
            areas_m2: parts.areas_m2,
        };
        let x0_m = parts.plant.measure().x_m;
        Self {
            period_s: dt,
            servo: ServoLoop::new(&tick, cfg.shutdown, x0_m),
            pacer: Pacer::new(Duration::from_secs_f64(dt), AfterStall::CatchUp),
            by_search: io
                .tuner_status
                .as_ref()
                .map(|t| (Arc::clone(t), [Lateness::new(), Lateness::new()])),
            max_ticks: cfg.duration_s.map(|d| (d / dt).round() as u64),
        }
    }

    /// A wake-up's lateness, split by whether a search runs, and the overruns.
    fn account(&mut self, wake: &Wake, io: &LoopIo) {
        if let Some((t, split)) = self.by_search.as_mut() {
            let i = usize::from(t.searching().is_some());
            split[i].record(wake.late_s, self.period_s, wake.skipped);
        }
        if wake.overrun {
            io.counters
                .overruns
                .store(self.pacer.lateness().overruns(), Ordering::Relaxed);
        }
    }

    /// Tick `tick`: requests, the switch's news, the servo loop on the plant, the sample
    /// out; how control ended on the tick it ends.
    fn tick(
        &mut self,
        tick: u64,
        parts: &mut LoopParts,
        io: &mut LoopIo,
    ) -> Option<(ShutdownFigures, bool)> {
        let t_s = tick as f64 * self.period_s;
        if self.max_ticks == Some(tick) {
            io.requests.request(StopCause::Duration);
        }
        let requests = io.requests.count();
        if requests > 0 && !self.servo.stop_requested() {
            // Cancel the search now: it then ends while the piston stops.
            io.tuner_cancel.store(true, Ordering::Release);
        }
        // Newest gains schedule from the tuner, if any.
        if let Some(rx) = io.switch_rx.as_mut() {
            while let Ok(sw) = rx.pop() {
                parts.switch = sw;
            }
        }
        let stamped = io.cmd.latest().cloned();
        let gains = parts.switch.gains_at(t_s);
        let input = LoopInput {
            t_s,
            tick: TickInput {
                now_s: parts.clock.now_s(),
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
            },
            requests,
            cause: io.requests.first_cause().unwrap_or(StopCause::Error),
            gains,
        };
        let step = self.servo.step(parts.plant.as_mut(), &input);
        let echo = stamped.map(|s| CmdEcho {
            session_id: s.value.session_id,
            seq: s.value.seq,
            sent_ns: s.value.sent_ns,
            arrival_s: s.arrival_s,
        });
        self.hand_out(tick, t_s, &step, echo, gains, io);
        step.end.map(|f| (f, step.valve_centred))
    }

    /// The tick's sample to the publisher, and the counters.
    fn hand_out(
        &self,
        tick: u64,
        t_s: f64,
        step: &LoopStep,
        cmd: Option<CmdEcho>,
        gains: Gains,
        io: &mut LoopIo,
    ) {
        let out = &step.out;
        let sample = StateSample {
            tick,
            t_s,
            watchdog_age_s: out.watchdog_age_s,
            cmd,
            meas: step.meas,
            true_x_m: step.truth.map(|t| t.state.x_m()),
            true_v_mps: step.truth.map(|t| t.state.v_mps()),
            setpoint_m: out.safety.setpoint_m,
            u_v: step.u_v,
            gains,
            pid_before: out.pid_before,
            tracking: out.tracking(),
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
        io.counters.ticks.store(tick + 1, Ordering::Relaxed);
        if (tick + 1).is_multiple_of(100) {
            let l = self.pacer.lateness();
            io.counters
                .late_p99_us
                .store(l.quantile_us(0.99), Ordering::Relaxed);
            io.counters.late_max_us.store(l.max_us(), Ordering::Relaxed);
        }
    }

    fn report(
        self,
        realtime: bool,
        memory_locked: bool,
        shutdown: ShutdownFigures,
        valve_centred: bool,
    ) -> LoopReport {
        let l = self.pacer.lateness();
        LoopReport {
            ticks: self.pacer.next_tick(),
            overruns: l.overruns(),
            late_p50_us: l.quantile_us(0.5),
            late_p99_us: l.quantile_us(0.99),
            late_max_us: l.max_us(),
            realtime,
            memory_locked,
            stalls: self.servo.stalls(),
            longest_stall_ms: self.servo.longest_stall_s() * 1e3,
            by_search: self.by_search.map(|(_, [idle, searching])| SearchLateness {
                searching: figures_of(&searching),
                idle: figures_of(&idle),
            }),
            shutdown,
            valve_centred,
        }
    }
}
