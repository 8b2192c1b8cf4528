//! The operator's 1 kHz loop on its own thread: device → [`OperatorTick::step`] (mapping, force
//! rendering, passivity, deadman gate, command) → the publisher's queue. Deadlines are
//! absolute (`clock::Pacer`); after a stall the missed ticks are skipped, not run back to back
//! (that would step the rate-limited force and replay stale setpoints), and counted. When it
//! ends it hands the publisher one last command with the deadman released and leaves the
//! hand free.

use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::thread::JoinHandle;
use std::time::Duration;

use teleop_common::clock::{AfterStall, Clock, MonotonicClock, Pacer};
use teleop_common::link::slot::SlotReader;
use teleop_common::msg::{RobotState, SafetyState};
use teleop_common::shutdown::StopRequests;

use super::Controls;
use super::io::LoopFigures;
use crate::device::HapticDevice;
use crate::force::ForceStatus;
use crate::tick::{OpSample, OperatorTick, OperatorTickConfig, TickInput};

/// Everything the loop thread owns or shares.
pub(super) struct LoopParts {
    pub(super) device: Box<dyn HapticDevice>,
    pub(super) tick: OperatorTickConfig,
    /// SCHED_FIFO priority (0: normal scheduling).
    pub(super) rt_priority: u8,
    /// End after this long [s].
    pub(super) duration_s: Option<f64>,
    pub(super) requests: StopRequests,
    pub(super) controls: Arc<Controls>,
    pub(super) state: SlotReader<RobotState>,
    pub(super) link_ok: Arc<AtomicBool>,
    pub(super) tx: rtrb::Producer<OpSample>,
    /// The publisher thread, woken after each sample.
    pub(super) wake: std::thread::Thread,
    pub(super) figures: Arc<LoopFigures>,
    /// Set when the loop has ended.
    pub(super) done: Arc<AtomicBool>,
    pub(super) clock: MonotonicClock,
}

/// Starts the loop thread.
pub(super) fn spawn(mut p: LoopParts) -> std::io::Result<JoinHandle<()>> {
    std::thread::Builder::new()
        .name("operator-loop".into())
        .spawn(move || {
            let _guard = p.requests.panic_guard("operator-loop");
            run(&mut p);
        })
}

fn publish_figures(f: &LoopFigures, pacer: &Pacer) {
    let l = pacer.lateness();
    f.overruns.store(l.overruns(), Ordering::Release);
    f.longest_late_us.store(l.max_us(), Ordering::Release);
    f.late_p99_us.store(l.quantile_us(0.99), Ordering::Release);
}

/// SCHED_FIFO at the configured priority for this thread, if one is set; whether it was
/// granted goes into the figures.
fn request_realtime(p: &LoopParts) {
    if p.rt_priority > 0 {
        let granted = teleop_common::sched::make_realtime(p.rt_priority);
        p.figures.realtime.store(granted, Ordering::Release);
        if !granted {
            tracing::warn!(
                priority = p.rt_priority,
                "SCHED_FIFO refused (needs CAP_SYS_NICE or RLIMIT_RTPRIO): the operator loop runs at normal priority"
            );
        }
    }
}

/// The loop's end: a last command with the deadman released and a stop request, so the
/// robot stops because the operator let go (OperatorStop), not because the stream went stale
/// or the station vanished; then the hand left free, the figures published and the loop
/// marked done.
fn leave(p: &mut LoopParts, last_sample: Option<OpSample>, pacer: &Pacer) {
    if let Some(last) = last_sample {
        let now_ns = p.clock.elapsed().as_nanos() as u64;
        let _ =
            p.tx.push(OperatorTick::farewell(&last, pacer.next_tick(), now_ns));
        p.wake.unpark();
    }
    if let Err(e) = p.device.command_force([0.0; 3]) {
        tracing::warn!("haptic device: zeroing the force at exit: {e}");
    }
    publish_figures(&p.figures, pacer);
    p.done.store(true, Ordering::Release);
}

fn run(p: &mut LoopParts) {
    request_realtime(p);
    let dt = p.tick.period_s;
    let mut tick = OperatorTick::new(p.tick);
    let mut pacer = Pacer::new(Duration::from_secs_f64(dt), AfterStall::Skip);
    let max_ticks = p.duration_s.map(|d| (d / dt).round() as u64);
    let mut device_errors = 0u64;
    let mut last_sample: Option<OpSample> = None;
    while !p.requests.requested() && max_ticks.is_none_or(|m| pacer.next_tick() < m) {
        let w = pacer.wait();
        if w.skipped > 0 {
            let overruns = pacer.lateness().overruns();
            if overruns == 1 || overruns.is_multiple_of(100) {
                tracing::warn!(
                    overruns,
                    skipped_ticks = w.skipped,
                    "operator loop late: ticks skipped"
                );
            }
            if max_ticks.is_some_and(|m| w.tick >= m) {
                break;
            }
        }
        let t_s = w.tick as f64 * dt;
        let now_s = p.clock.now_s();
        let now_ns = p.clock.elapsed().as_nanos() as u64;
        let reading = match p.device.read(t_s) {
            Ok(rd) => Some(rd),
            Err(e) => {
                device_errors += 1;
                if device_errors == 1 || device_errors.is_multiple_of(1000) {
                    tracing::error!(
                        errors = device_errors,
                        "haptic device: {e} (deadman released)"
                    );
                }
                None
            }
        };
        let state = p.state.latest().map(|s| (s.value, s.arrival_s));
        p.device.observe_robot(state.as_ref().is_some_and(|(s, _)| {
            matches!(s.safety, SafetyState::Armed | SafetyState::SpeedLimited)
        }));
        let input = TickInput {
            tick: w.tick,
            t_s,
            now_s,
            now_ns,
            reading,
            enabled: p.controls.enabled.load(Ordering::Acquire),
            stop_requests: p.controls.stops.load(Ordering::Acquire),
            state,
            link_ok: p.link_ok.load(Ordering::Acquire),
        };
        let device = &mut p.device;
        let s = tick.step(&input, |force| match device.command_force(force) {
            Ok(()) => true,
            Err(e) => {
                device_errors += 1;
                if device_errors == 1 || device_errors.is_multiple_of(1000) {
                    tracing::error!(errors = device_errors, "haptic device: {e}");
                }
                false
            }
        });
        last_sample = Some(s);
        let _ = p.tx.push(s);
        p.wake.unpark();
        if s.force.status == ForceStatus::Clamped
            && s.force.over_continuous
            && w.tick.is_multiple_of(1000)
        {
            tracing::warn!(
                force_n = s.force.force_n,
                "rendered force at the device limit"
            );
        }
        if (w.tick + 1).is_multiple_of(100) {
            // Live figures for the 10 Hz link report.
            publish_figures(&p.figures, &pacer);
        }
    }
    leave(p, last_sample, &pacer);
}
