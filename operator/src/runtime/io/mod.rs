//! The operator's publisher thread: sends the loop's commands, watches the robot's state,
//! measures the link, and writes the event stream (headless) or fills the terminal UI's view;
//! and the receive side of the robot's state stream, on Zenoh's callback.
//!
//! This file holds the thread, its state and the event line; each step of a wake-up is a file
//! of its own: `commands` (send, record and trace the loop's samples), `robot_state` (a new
//! robot state: tracking, safety changes), `poll` (the monitor, the link report, the view and
//! status when due), `view` (the UI's snapshot, the model line), `status` (the status line),
//! `summary` (the end); `intake` is the receive side.

mod commands;
mod intake;
mod poll;
mod robot_state;
mod status;
mod summary;
mod view;

use std::io::Write;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::{Arc, Mutex};
use std::thread::JoinHandle;
use std::time::Duration;

use teleop_common::clock::MonotonicClock;
use teleop_common::link::session::Publisher;
use teleop_common::msg::{LinkState, ModelReport, SafetyState, TunerState, TuningReport};
use teleop_common::schema::OperatorEvent;
use teleop_common::shutdown::StopRequests;
use teleop_common::telemetry::{RecItem, RecordSink, topics};

pub(super) use self::intake::StateIntake;
use super::chart::ChartHistory;
use super::trace::Trace;
use crate::tick::OpSample;
use crate::ui::UiView;

/// Most commands the publisher sends in one wake-up: a backlog beyond it (the publisher was
/// not scheduled for a while) is skipped, oldest first; the robot keeps only the newest.
const MAX_BURST: usize = 3;
/// Messages the UI keeps.
const MAX_MESSAGES: usize = 50;

/// The loop's own figures, for the link reports and the summary (written by the loop).
#[derive(Debug, Default)]
pub(super) struct LoopFigures {
    /// Ticks started more than a period late.
    pub(super) overruns: AtomicU64,
    /// The largest wake-up lateness [µs].
    pub(super) longest_late_us: AtomicU64,
    /// The 99th percentile of the wake-up lateness [µs].
    pub(super) late_p99_us: AtomicU64,
    /// SCHED_FIFO was granted.
    pub(super) realtime: AtomicBool,
}

/// Everything the publisher thread owns or shares.
#[derive(Debug)]
pub(super) struct IoParts {
    pub(super) clock: MonotonicClock,
    pub(super) intake: Arc<Mutex<StateIntake>>,
    pub(super) rx: rtrb::Consumer<OpSample>,
    pub(super) cmd_pub: Publisher,
    pub(super) link_pub: Publisher,
    /// Set when the loop has ended: drain and stop.
    pub(super) done: Arc<AtomicBool>,
    /// The link is usable (for the loop's force rendering).
    pub(super) link_ok: Arc<AtomicBool>,
    pub(super) robot_alive: Arc<AtomicBool>,
    pub(super) view: Arc<Mutex<UiView>>,
    pub(super) tuning: Arc<Mutex<Option<TuningReport>>>,
    /// The newest re-identification report and its arrival time (operator clock, s).
    pub(super) model: Arc<Mutex<Option<(f64, ModelReport)>>>,
    /// The newest live tuner state.
    pub(super) tuner: Arc<Mutex<Option<TunerState>>>,
    pub(super) status_period_s: f64,
    pub(super) headless: bool,
    pub(super) rec: Option<RecordSink>,
    pub(super) trace: Option<Trace>,
    pub(super) figures: Arc<LoopFigures>,
    /// A panic of this thread asks the station to stop.
    pub(super) requests: StopRequests,
}

/// Tracking statistics: the robot's measured position against the setpoint the operator
/// sent in the command the state echoes, while the robot is armed.
#[derive(Debug, Default, Clone, Copy)]
struct Tracking {
    n: u64,
    sum_sq: f64,
    max_abs: f64,
}

/// The publisher's own state between wake-ups.
struct Io {
    p: IoParts,
    /// The setpoint of each recent command by sequence (for the tracking figure).
    setpoints: Vec<(u64, f64)>,
    tracking: Tracking,
    last_state_seq: u64,
    last_safety: Option<SafetyState>,
    last_link: Option<LinkState>,
    last_tuning_window: Option<u64>,
    last_model_version: u64,
    next_link_s: f64,
    next_status_s: f64,
    next_view_s: f64,
    newest: Option<OpSample>,
    sent: u64,
    superseded: u64,
    errors: u64,
    /// Loop → publisher hand-off latency [µs]: the station's own part of a command's way
    /// out, outside the link RTT; in the summary.
    handoff_us: Option<hdrhistogram::Histogram<u64>>,
    max_force: f64,
    pc_active_ticks: u64,
    messages: Vec<String>,
    rec_fail_noted: bool,
    /// The UI's chart of robot states and tuner windows.
    chart: ChartHistory,
}

fn emit(v: &serde_json::Value) {
    let mut out = std::io::stdout().lock();
    let _ = writeln!(out, "{v}");
    let _ = out.flush();
}

/// Starts the publisher thread; it ends once the loop has ended and its queue is drained.
pub(super) fn spawn(p: IoParts) -> std::io::Result<JoinHandle<()>> {
    std::thread::Builder::new()
        .name("operator-io".into())
        .spawn(move || {
            let _guard = p.requests.panic_guard("operator-io");
            let mut io = Io {
                p,
                setpoints: vec![(0u64, 0.0f64); 4096],
                tracking: Tracking::default(),
                last_state_seq: 0,
                last_safety: None,
                last_link: None,
                last_tuning_window: None,
                last_model_version: 0,
                next_link_s: 0.0,
                next_status_s: 0.0,
                next_view_s: 0.0,
                newest: None,
                sent: 0,
                superseded: 0,
                errors: 0,
                handoff_us: hdrhistogram::Histogram::<u64>::new_with_bounds(1, 60_000_000, 3).ok(),
                max_force: 0.0,
                pc_active_ticks: 0,
                messages: Vec::new(),
                rec_fail_noted: false,
                chart: ChartHistory::default(),
            };
            loop {
                std::thread::park_timeout(Duration::from_millis(1));
                let finished = io.p.done.load(Ordering::Acquire);
                io.take_samples();
                io.poll();
                if finished && io.p.rx.is_empty() {
                    io.finish();
                    break;
                }
            }
        })
}

impl Io {
    /// An event line: recorded, and on stdout when headless.
    fn event(&self, event: &OperatorEvent) {
        let v = match serde_json::to_value(event) {
            Ok(v) => v,
            Err(e) => {
                tracing::warn!("event not written: {e}");
                return;
            }
        };
        let v = &v;
        if let Some(r) = self.p.rec.as_ref() {
            r.send(RecItem::Json {
                topic: topics::OPERATOR_EVENTS,
                t_ns: self.p.clock.elapsed().as_nanos() as u64,
                value: v.clone(),
            });
        }
        if self.p.headless {
            emit(v);
        }
    }

    /// A line for the UI's message list.
    fn note(&mut self, m: String) {
        self.messages.push(m);
        if self.messages.len() > MAX_MESSAGES {
            self.messages.remove(0);
        }
    }
}
