//! The operator station at run time: the 1 kHz operator loop (haptic device → mapping →
//! command; robot force → rendering → passivity → device) on its own thread, a publisher
//! thread that sends the commands, watches the robot's state, measures the link and writes
//! the JSON event stream (headless) or fills the terminal UI's view, and the UI itself on the
//! calling thread.

use std::io::Write;
use std::path::PathBuf;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use serde_json::json;
use teleop_common::clock::{Clock, MonotonicClock};
use teleop_common::codec::{DecodeStats, RateLimitedLog};
use teleop_common::keys::Keys;
use teleop_common::link::monitor::{LinkMonitor, LinkStats};
use teleop_common::link::session::{LinkError, LinkSession, SessionConfig};
use teleop_common::link::slot::{SlotReader, SlotWriter, latest_slot};
use teleop_common::msg::{
    Command, LinkState, Message, RobotState, SafetyState, Station, SwitchOutcome, TuningReport,
};
use teleop_common::shutdown::{Joined, StopCause, StopRequests, join_until};
use teleop_common::telemetry::{RecItem, spawn_recorder, topics};

use crate::device::{DeviceReading, HapticDevice};
use crate::force::{ForceConfig, ForceOutput, ForceRenderer, ForceStatus};
use crate::mapping::{DeadmanGate, Mapping, Setpoint};
use crate::passivity::{Passivity, PassivityOutput};
use crate::station::OperatorConfig;
use crate::ui::{TerminalUi, UiAction, UiView};

/// Why the station could not run.
#[derive(Debug, thiserror::Error)]
pub enum OperatorError {
    /// Zenoh.
    #[error(transparent)]
    Link(#[from] LinkError),
    /// Bad rig name.
    #[error("rig name: {0}")]
    Keys(#[from] teleop_common::keys::KeyError),
    /// The trace file could not be written.
    #[error("trace CSV {0}: {1}")]
    Trace(String, String),
    /// The recording could not be started.
    #[error("recording: {0}")]
    Record(#[from] teleop_common::telemetry::RecordError),
    /// The terminal UI failed.
    #[error("terminal UI: {0}")]
    Ui(String),
    /// A thread could not be started or panicked.
    #[error("thread {0}: {1}")]
    Thread(&'static str, String),
}

/// Everything a run needs.
pub struct OperatorRun {
    /// Station settings.
    pub config: OperatorConfig,
    /// Zenoh.
    pub session: SessionConfig,
    /// The haptic device (simulated PHANTOM or libHD).
    pub device: Box<dyn HapticDevice>,
    /// This operator session's id (non-zero).
    pub session_id: u64,
    /// Stop after this long [s].
    pub duration_s: Option<f64>,
    /// The station's stop requests (signals; the UI's quit and the run time's end are added
    /// here, and a panicking thread's).
    pub requests: StopRequests,
    /// The operator's enable is on from the start (the deadman alone arms the robot);
    /// otherwise the UI's arm key turns it on. Headless runs always start enabled.
    pub enabled_at_start: bool,
    /// Show the terminal UI (otherwise headless: JSON lines on stdout).
    pub ui: bool,
    /// Write one CSV row per tick here.
    pub trace_csv: Option<PathBuf>,
    /// Record the station's streams and events into this MCAP file.
    pub record: Option<PathBuf>,
}

impl std::fmt::Debug for OperatorRun {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("OperatorRun")
            .field("config", &self.config)
            .field("session", &self.session)
            .field("device", &self.device.name())
            .field("session_id", &self.session_id)
            .field("duration_s", &self.duration_s)
            .field("ui", &self.ui)
            .field("enabled_at_start", &self.enabled_at_start)
            .field("trace_csv", &self.trace_csv)
            .field("record", &self.record)
            .finish()
    }
}

/// Most commands the publisher sends in one wake-up: a backlog beyond it (the publisher was
/// not scheduled for a while) is skipped, oldest first; the robot keeps only the newest.
const MAX_BURST: usize = 3;

/// The header of the per-tick trace (`--trace-csv`).
pub const TRACE_HEADER: &str = "t_s,device_m,setpoint_m,deadman,clutch,enabled,robot_pos_m,robot_force_n,robot_safety,state_age_ms,force_target_n,force_hand_n,force_status,pc_damping_n_s_per_m,pc_energy_j,link_ok";

/// The receive side of the robot's state stream.
#[derive(Debug)]
struct StateIntake {
    slot: SlotWriter<RobotState>,
    monitor: LinkMonitor,
    stats: DecodeStats,
    log: RateLimitedLog,
    session_id: u64,
    rtt_total: Option<hdrhistogram::Histogram<u64>>,
}

impl StateIntake {
    fn on_payload(
        &mut self,
        decoded: Result<Message, teleop_common::codec::DecodeError>,
        now_s: f64,
        now_ns: u64,
    ) {
        self.stats.record(&decoded);
        match decoded {
            Ok(Message::State(st)) => {
                let echo_ok = st.echo_session_id == self.session_id
                    && st.echo_seq != 0
                    && now_ns >= st.echo_sent_ns;
                let rtt_s = echo_ok.then(|| {
                    let total = now_ns - st.echo_sent_ns;
                    if let Some(h) = self.rtt_total.as_mut() {
                        let _ = h.record((total / 1000).max(1));
                    }
                    total.saturating_sub(st.hold_ns) as f64 * 1e-9
                });
                self.monitor.on_receive(now_s, st.seq, rtt_s);
                self.slot.write(st, now_s);
            }
            Ok(_) => {}
            Err(e) => {
                if self.log.should_log(e.kind(), now_s) {
                    tracing::warn!(
                        kind = e.kind().name(),
                        "undecodable robot state (dropped; logged once per second)"
                    );
                }
            }
        }
    }
}

/// What the loop hands the publisher each tick.
#[derive(Debug, Clone, Copy)]
struct OpSample {
    cmd: Command,
    t_s: f64,
    sp: Setpoint,
    enabled: bool,
    force: ForceOutput,
    /// Robot force ÷ scale, opposing penetration, before clamp, rate limit and passivity [N].
    force_target_n: f64,
    /// Force commanded to the device along the mapped axis [N].
    force_hand_n: f64,
    pc: PassivityOutput,
    state: Option<(RobotState, f64)>,
    state_age_s: f64,
    link_ok: bool,
    device_fault: bool,
    /// The loop's last command (deadman released) after its last tick: published and
    /// recorded, not a tick of the trace.
    farewell: bool,
}

/// What the operator (UI keys) asks of the loop.
#[derive(Debug, Default)]
pub struct Controls {
    /// The operator's enable: the deadman only counts while it is set.
    pub enabled: AtomicBool,
    /// Bumped on every stop request; the loop sends `stop_request` for a while after a bump.
    pub stops: AtomicU64,
}

fn emit(v: &serde_json::Value) {
    let mut out = std::io::stdout().lock();
    let _ = writeln!(out, "{v}");
    let _ = out.flush();
}

/// Tracking statistics: the robot's measured position against the setpoint the operator
/// sent in the command the state echoes, while the robot is armed.
#[derive(Debug, Default, Clone, Copy)]
struct Tracking {
    n: u64,
    sum_sq: f64,
    max_abs: f64,
}

fn opt(v: f64) -> Option<f64> {
    v.is_finite().then_some(v)
}

/// Writes the per-tick trace; a write error is reported once and ends the trace, never the run.
#[derive(Debug)]
struct Trace {
    out: Option<std::io::BufWriter<std::fs::File>>,
    path: PathBuf,
    rows: u64,
}

impl Trace {
    fn create(path: Option<PathBuf>) -> Result<Option<Trace>, OperatorError> {
        let Some(path) = path else { return Ok(None) };
        let f = std::fs::File::create(&path)
            .map_err(|e| OperatorError::Trace(path.display().to_string(), e.to_string()))?;
        let mut out = std::io::BufWriter::new(f);
        writeln!(out, "{TRACE_HEADER}")
            .map_err(|e| OperatorError::Trace(path.display().to_string(), e.to_string()))?;
        Ok(Some(Trace {
            out: Some(out),
            path,
            rows: 0,
        }))
    }

    fn row(&mut self, s: &OpSample) {
        let Some(out) = self.out.as_mut() else { return };
        let (pos, force, safety) = match s.state {
            Some((st, _)) => (st.pos_m, st.force_n, format!("{:?}", st.safety)),
            None => (f64::NAN, f64::NAN, String::new()),
        };
        let r = writeln!(
            out,
            "{:.3},{:.7},{:.7},{},{},{},{:.7},{:.4},{},{:.3},{:.5},{:.5},{:?},{:.3},{:.6},{}",
            s.t_s,
            s.sp.device_m,
            s.cmd.setpoint_pos_m,
            u8::from(s.cmd.deadman),
            u8::from(s.sp.clutch),
            u8::from(s.enabled),
            pos,
            force,
            safety,
            s.state_age_s * 1e3,
            s.force_target_n,
            s.force_hand_n,
            s.force.status,
            s.pc.damping_n_s_per_m,
            s.pc.energy_j,
            u8::from(s.link_ok),
        );
        self.rows += 1;
        let r = r.and_then(|()| {
            if self.rows.is_multiple_of(1000) {
                out.flush()
            } else {
                Ok(())
            }
        });
        if let Err(e) = r {
            tracing::error!(path = %self.path.display(), "trace CSV write failed, trace stopped: {e}");
            self.out = None;
        }
    }

    fn finish(&mut self) {
        if let Some(mut out) = self.out.take()
            && let Err(e) = out.flush()
        {
            tracing::error!(path = %self.path.display(), "trace CSV flush failed: {e}");
        }
    }
}

/// Runs the station to the end.
pub fn run(r: OperatorRun) -> Result<(), OperatorError> {
    let cfg = &r.config;
    let keys = Keys::new(&cfg.rig)?;
    let clock = MonotonicClock::new();
    let mut trace = Trace::create(r.trace_csv.clone())?;
    let recorder = match &r.record {
        Some(p) => {
            let (sink, handle) =
                spawn_recorder(p, "operator", move || clock.elapsed().as_nanos() as u64)?;
            tracing::info!(path = %p.display(), "recording");
            Some((sink, handle))
        }
        None => None,
    };
    let io_rec = recorder.as_ref().map(|(s, _)| s.clone());
    let session = LinkSession::open(&r.session)?;
    tracing::info!(zid = %session.id(), rig = %cfg.rig, session_id = r.session_id, device = r.device.name(), "operator station: zenoh session open");

    let (slot_w, slot_r) = latest_slot::<RobotState>();
    let intake = Arc::new(Mutex::new(StateIntake {
        slot: slot_w,
        monitor: LinkMonitor::new(cfg.monitor),
        stats: DecodeStats::new(),
        log: RateLimitedLog::new(),
        session_id: r.session_id,
        rtt_total: hdrhistogram::Histogram::new_with_bounds(1, 60_000_000, 3).ok(),
    }));
    let sub_intake = Arc::clone(&intake);
    let state_sub = session.subscribe(&keys.robot_state, move |decoded| {
        let now_s = clock.now_s();
        let now_ns = clock.elapsed().as_nanos() as u64;
        if let Ok(mut g) = sub_intake.lock() {
            g.on_payload(decoded, now_s, now_ns);
        }
    })?;
    let tuning: Arc<Mutex<Option<TuningReport>>> = Arc::new(Mutex::new(None));
    let sub_tuning = Arc::clone(&tuning);
    let tuning_sub = session.subscribe(&keys.robot_tuning, move |decoded| {
        if let Ok(Message::Tuning(t)) = decoded
            && let Ok(mut g) = sub_tuning.lock()
        {
            *g = Some(t);
        }
    })?;
    let robot_alive = Arc::new(AtomicBool::new(false));
    let alive_sub = session.watch_alive(&keys.alive_robot, Arc::clone(&robot_alive))?;
    let token = session.declare_alive(&keys.alive_operator)?;
    let mut cmd_pub = session.control_publisher(&keys.operator_cmd)?;
    let mut link_pub = session.report_publisher(&keys.operator_link)?;

    let (mut tx, mut rx) = rtrb::RingBuffer::<OpSample>::new(4096);
    let link_ok = Arc::new(AtomicBool::new(false));
    let done = Arc::new(AtomicBool::new(false));
    let loop_overruns = Arc::new(AtomicU64::new(0));
    let loop_longest_late_us = Arc::new(AtomicU64::new(0));
    let loop_late_p99_us = Arc::new(AtomicU64::new(0));
    let loop_realtime = Arc::new(AtomicBool::new(false));
    let io_overruns = Arc::clone(&loop_overruns);
    let io_longest_late_us = Arc::clone(&loop_longest_late_us);
    let io_late_p99_us = Arc::clone(&loop_late_p99_us);
    let io_realtime = Arc::clone(&loop_realtime);
    let controls = Arc::new(Controls {
        enabled: AtomicBool::new(!r.ui || r.enabled_at_start),
        stops: AtomicU64::new(0),
    });
    let view = Arc::new(Mutex::new(UiView {
        device_name: r.device.name().to_string(),
        stroke_m: cfg.mapping.stroke_max_m + cfg.mapping.stroke_min_m,
        force_limit_n: cfg.force.limit_n.min(r.device.limits().max_force_n),
        force_continuous_n: cfg.force.continuous_n,
        ..UiView::default()
    }));
    let headless = !r.ui;
    let io_requests = r.requests.clone();

    // The publisher thread.
    let io_intake = Arc::clone(&intake);
    let io_done = Arc::clone(&done);
    let io_link_ok = Arc::clone(&link_ok);
    let io_alive = Arc::clone(&robot_alive);
    let io_view = Arc::clone(&view);
    let io_tuning = Arc::clone(&tuning);
    let status_period_s = cfg.status_period_s;
    let io = std::thread::Builder::new()
        .name("operator-io".into())
        .spawn(move || {
            let _guard = io_requests.panic_guard("operator-io");
            let mut setpoints = vec![(0u64, 0.0f64); 4096];
            let mut tracking = Tracking::default();
            let mut last_state_seq = 0u64;
            let mut last_safety: Option<SafetyState> = None;
            let mut last_link: Option<LinkState> = None;
            let mut last_tuning_window: Option<u64> = None;
            let mut next_link_s = 0.0;
            let mut next_status_s = 0.0;
            let mut next_view_s = 0.0;
            let mut newest: Option<OpSample> = None;
            let mut sent = 0u64;
            let mut superseded = 0u64;
            let mut errors = 0u64;
            // Loop → publisher hand-off latency (µs): the station's own part of a command's
            // way out, outside the link RTT (see below); in the summary.
            let mut handoff_us = hdrhistogram::Histogram::<u64>::new_with_bounds(1, 60_000_000, 3).ok();
            let mut max_force = 0.0f64;
            let mut pc_active_ticks = 0u64;
            let mut messages: Vec<String> = Vec::new();
            let mut rec_fail_noted = false;
            // An event line: recorded, and on stdout when headless.
            let event = |v: &serde_json::Value| {
                if let Some(r) = io_rec.as_ref() {
                    r.send(RecItem::Json { topic: topics::OPERATOR_EVENTS, t_ns: clock.elapsed().as_nanos() as u64, value: v.clone() });
                }
                if headless {
                    emit(v);
                }
            };
            let note = |m: String, messages: &mut Vec<String>| {
                messages.push(m);
                if messages.len() > 50 {
                    messages.remove(0);
                }
            };
            loop {
                std::thread::park_timeout(Duration::from_millis(1));
                let finished = io_done.load(Ordering::Acquire);
                while let Ok(mut s) = rx.pop() {
                    // The send time is stamped at the hand-off to Zenoh, and the time since the
                    // loop built the command (the rest of its tick, this thread's wake-up) is
                    // added to the echoed hold: it is this station's own latency, like the
                    // robot's hold time, not the link's. (The trace keeps the loop's time.)
                    let now_ns = clock.elapsed().as_nanos() as u64;
                    let built_ns = s.cmd.sent_ns;
                    let queued_ns = now_ns.saturating_sub(built_ns);
                    s.cmd.sent_ns = now_ns;
                    if let Some(h) = handoff_us.as_mut() {
                        let _ = h.record((queued_ns / 1000).max(1));
                    }
                    if s.cmd.echo_seq != 0 {
                        s.cmd.echo_hold_ns = s.cmd.echo_hold_ns.saturating_add(queued_ns);
                    }
                    setpoints[(s.cmd.seq % 4096) as usize] = (s.cmd.seq, s.cmd.setpoint_pos_m);
                    // After a stall of this thread the queue holds a backlog: the robot keeps
                    // only the newest command, so send the last few and skip the rest (still
                    // traced and recorded) instead of bursting stale setpoints onto the link.
                    if rx.slots() >= MAX_BURST {
                        superseded += 1;
                    } else {
                        match cmd_pub.send(&Message::Command(s.cmd)) {
                            Ok(()) => sent += 1,
                            Err(e) => {
                                errors += 1;
                                if errors == 1 {
                                    tracing::warn!("publishing a command: {e}");
                                }
                            }
                        }
                    }
                    if let Some(r) = io_rec.as_ref() {
                        r.send(RecItem::Msg { topic: topics::OPERATOR_CMD, t_ns: s.cmd.sent_ns, msg: Message::Command(s.cmd) });
                    }
                    if s.farewell {
                        continue;
                    }
                    if let Some(t) = trace.as_mut() {
                        t.row(&s);
                    }
                    if let Some(r) = io_rec.as_ref() {
                        r.send(RecItem::Json { topic: topics::OPERATOR_TRACE, t_ns: built_ns, value: trace_json(&s) });
                    }
                    max_force = max_force.max(s.force_hand_n.abs());
                    if s.pc.damping_n_s_per_m > 0.0 {
                        pc_active_ticks += 1;
                    }
                    if let Some((st, rx_s)) = s.state
                        && st.seq != last_state_seq
                    {
                        last_state_seq = st.seq;
                        if let Some(r) = io_rec.as_ref() {
                            // Logged at its arrival (the operator clock, like `echo_sent_ns`):
                            // the report takes each state's round trip from it.
                            r.send(RecItem::Msg { topic: topics::ROBOT_STATE, t_ns: (rx_s * 1e9) as u64, msg: Message::State(st) });
                        }
                        let (seq, sp) = setpoints[(st.echo_seq % 4096) as usize];
                        if seq == st.echo_seq && st.safety == SafetyState::Armed {
                            let e = sp - st.pos_m;
                            tracking.n += 1;
                            tracking.sum_sq += e * e;
                            tracking.max_abs = tracking.max_abs.max(e.abs());
                        }
                        if last_safety != Some(st.safety) {
                                event(&json!({"event": "robot_safety", "t_s": s.t_s, "state": format!("{:?}", st.safety), "reason": format!("{:?}", st.safety_reason)}));
                            note(format!("{:.1} s robot {:?} ({:?})", s.t_s, st.safety, st.safety_reason), &mut messages);
                            tracing::info!(state = ?st.safety, reason = ?st.safety_reason, "robot safety state");
                            last_safety = Some(st.safety);
                        }
                    }
                    newest = Some(s);
                }
                let now_s = clock.now_s();
                let stats: Option<(LinkStats, u64)> = io_intake.lock().ok().map(|mut g| {
                    g.monitor.poll(now_s);
                    (g.monitor.stats(now_s), g.stats.errors())
                });
                let tuning_now = io_tuning.lock().ok().and_then(|g| g.clone());
                if let Some(t) = &tuning_now
                    && last_tuning_window != Some(t.window)
                {
                    last_tuning_window = Some(t.window);
                    if !matches!(t.outcome, SwitchOutcome::Kept | SwitchOutcome::Rejected) {
                        note(format!("{:.1} s tuner window {}: {:?}", now_s, t.window, t.outcome), &mut messages);
                    }
                }
                if let Some((st, decode_errors)) = stats {
                    let alive = io_alive.load(Ordering::Acquire);
                    let ok = st.state != LinkState::Lost && alive;
                    io_link_ok.store(ok, Ordering::Release);
                    if last_link != Some(st.state) {
                        event(&json!({"event": "link", "t_s": now_s, "state": format!("{:?}", st.state),
                                      "force_n": newest.map(|s| s.force_hand_n)}));
                        note(format!("{now_s:.1} s link {:?}", st.state), &mut messages);
                        tracing::info!(state = ?st.state, "operator-side link state");
                        last_link = Some(st.state);
                    }
                    if now_s >= next_link_s {
                        next_link_s = now_s + 0.1;
                        let lr = st.to_report(
                            Station::Operator,
                            clock.elapsed().as_nanos() as u64,
                            decode_errors,
                            io_overruns.load(Ordering::Relaxed),
                            io_late_p99_us.load(Ordering::Relaxed) as f64,
                            io_longest_late_us.load(Ordering::Relaxed) as f64,
                        );
                        if let Some(r) = io_rec.as_ref() {
                            r.send(RecItem::Msg { topic: topics::OPERATOR_LINK, t_ns: lr.t_ns, msg: Message::Link(lr) });
                        }
                        let _ = link_pub.send(&Message::Link(lr));
                    }
                    if !headless && now_s >= next_view_s {
                        next_view_s = now_s + 0.05;
                        if let Ok(mut v) = io_view.lock() {
                            let rs = newest.and_then(|s| s.state);
                            v.t_s = newest.map_or(0.0, |s| s.t_s);
                            v.link_state = format!("{:?}", st.state);
                            v.robot_alive = alive;
                            v.rtt_p50_ms = opt(st.rtt_p50_us * 1e-3).filter(|_| st.received > 0);
                            v.rtt_p99_ms = opt(st.rtt_p99_us * 1e-3).filter(|_| st.received > 0);
                            v.loss_frac = opt(st.loss_frac);
                            v.stale_ms = opt(st.stale_ms);
                            v.setpoint_m = newest.map(|s| s.cmd.setpoint_pos_m);
                            v.robot_pos_m = rs.map(|(s, _)| s.pos_m);
                            v.force_hand_n = newest.map_or(0.0, |s| s.force_hand_n);
                            v.force_status = newest.map_or(String::new(), |s| format!("{:?}", s.force.status));
                            v.passivity_active = newest.is_some_and(|s| s.pc.damping_n_s_per_m > 0.0);
                            v.robot_force_n = rs.map(|(s, _)| s.force_n);
                            v.gains = rs.map(|(s, _)| s.gains);
                            v.tuner = tuning_now.as_ref().map(|t| {
                                format!(
                                    "window {}: {:?}, real ISE {:.3e} m²s, {} evaluations, {} rejected",
                                    t.window, t.outcome, t.real_ise_m2s, t.evaluations, t.rejected
                                )
                            });
                            v.safety_state = rs.map_or(String::new(), |(s, _)| format!("{:?}", s.safety));
                            v.safety_reason = rs.map_or(String::new(), |(s, _)| format!("{:?}", s.safety_reason));
                            v.deadman = newest.is_some_and(|s| s.sp.deadman);
                            v.clutch = newest.is_some_and(|s| s.sp.clutch);
                            v.enabled = newest.is_some_and(|s| s.enabled);
                            if io_rec.as_ref().is_some_and(|r| r.failed()) && !rec_fail_noted {
                                rec_fail_noted = true;
                                note(format!("{now_s:.1} s RECORDING FAILED (see the log): nothing more is recorded"), &mut messages);
                            }
                            if newest.is_some_and(|s| s.device_fault) {
                                note(format!("{now_s:.1} s haptic device fault: commands sent with the deadman released"), &mut messages);
                            }
                            v.messages.clone_from(&messages);
                        }
                    }
                    if now_s >= next_status_s {
                        next_status_s = now_s + status_period_s;
                        let rs = newest.and_then(|s| s.state);
                        event(&json!({
                            "event": "status", "t_s": newest.map(|s| s.t_s),
                            "link": {"state": format!("{:?}", st.state), "rtt_p50_us": st.rtt_p50_us, "rtt_p99_us": st.rtt_p99_us,
                                     "rtt_p999_us": st.rtt_p999_us, "loss_frac": st.loss_frac, "received": st.received, "lost": st.lost,
                                     "stale_ms": opt(st.stale_ms)},
                            "device_m": newest.map(|s| s.sp.device_m),
                            "setpoint_m": newest.map(|s| s.cmd.setpoint_pos_m), "deadman": newest.map(|s| s.cmd.deadman),
                            "clutch": newest.map(|s| s.sp.clutch), "device_fault": newest.map(|s| s.device_fault),
                            "robot": rs.map(|(s, _)| json!({"pos_m": s.pos_m, "safety": format!("{:?}", s.safety), "reason": format!("{:?}", s.safety_reason), "force_n": s.force_n, "gains": s.gains})),
                            "force_n": newest.map(|s| s.force_hand_n), "force_status": newest.map(|s| format!("{:?}", s.force.status)),
                            "passivity": newest.map(|s| json!({"damping_n_s_per_m": s.pc.damping_n_s_per_m, "energy_j": s.pc.energy_j})),
                        }));
                        tracing::info!(
                            link = ?st.state, rtt_p50_us = st.rtt_p50_us, rtt_p99_us = st.rtt_p99_us, loss = st.loss_frac,
                            robot = ?rs.map(|(s, _)| s.safety), force_n = newest.map(|s| s.force_hand_n), "status"
                        );
                    }
                }
                if finished && rx.is_empty() {
                    if let Some(t) = trace.as_mut() {
                        t.finish();
                    }
                    let (st, rtt_total) = match io_intake.lock() {
                        Ok(g) => (
                            Some(g.monitor.stats(clock.now_s())),
                            g.rtt_total.as_ref().map(|h| (h.value_at_quantile(0.5), h.value_at_quantile(0.99))),
                        ),
                        Err(_) => (None, None),
                    };
                    let rms = if tracking.n > 0 { (tracking.sum_sq / tracking.n as f64).sqrt() } else { f64::NAN };
                    let summary = json!({
                        "event": "summary", "station": "operator", "commands_sent": sent, "commands_superseded": superseded, "publish_errors": errors,
                        "rtt_p50_us": st.map(|s| s.rtt_p50_us), "rtt_p99_us": st.map(|s| s.rtt_p99_us), "rtt_p999_us": st.map(|s| s.rtt_p999_us),
                        "rtt_total_p50_us": rtt_total.map(|t| t.0), "rtt_total_p99_us": rtt_total.map(|t| t.1),
                        "handoff_p50_us": handoff_us.as_ref().filter(|h| !h.is_empty()).map(|h| h.value_at_quantile(0.5)),
                        "handoff_p99_us": handoff_us.as_ref().filter(|h| !h.is_empty()).map(|h| h.value_at_quantile(0.99)),
                        "loss_frac": st.map(|s| s.loss_frac), "received": st.map(|s| s.received), "lost": st.map(|s| s.lost),
                        "link": st.map(|s| format!("{:?}", s.state)),
                        "tracking": {"samples": tracking.n, "rms_m": opt(rms), "max_abs_m": tracking.max_abs},
                        "force_n": newest.map(|s| s.force_hand_n), "max_force_n": max_force,
                        "passivity_active_ticks": pc_active_ticks,
                        "passivity_energy_j": newest.map(|s| s.pc.energy_j),
                        "loop_overruns": io_overruns.load(Ordering::Acquire),
                        "loop_longest_late_ms": io_longest_late_us.load(Ordering::Acquire) as f64 * 1e-3,
                        "loop_realtime": io_realtime.load(Ordering::Acquire),
                        "recording": io_rec.as_ref().map(|r| json!({"failed": r.failed(), "dropped": r.dropped()})),
                    });
                    if !headless {
                        tracing::info!(%summary, "operator summary");
                    }
                    event(&summary);
                    break;
                }
            }
        })
        .map_err(|e| OperatorError::Thread("publisher", e.to_string()))?;

    // The operator loop.
    let wake = io.thread().clone();
    let lp_cfg = cfg.clone();
    let mut device = r.device;
    let session_id = r.session_id;
    let requests = r.requests.clone();
    let duration_s = r.duration_s;
    let lp_link_ok = Arc::clone(&link_ok);
    let lp_controls = Arc::clone(&controls);
    let lp_done = Arc::new(AtomicBool::new(false));
    let lp_overruns = Arc::clone(&loop_overruns);
    let lp_longest_late_us = Arc::clone(&loop_longest_late_us);
    let lp_late_p99_us = Arc::clone(&loop_late_p99_us);
    let lp_realtime = Arc::clone(&loop_realtime);
    let lp_done_flag = Arc::clone(&lp_done);
    let mut slot_r: SlotReader<RobotState> = slot_r;
    let lp = std::thread::Builder::new()
        .name("operator-loop".into())
        .spawn(move || {
            if lp_cfg.rt_priority > 0 {
                let granted = teleop_common::sched::make_realtime(lp_cfg.rt_priority);
                lp_realtime.store(granted, Ordering::Release);
                if !granted {
                    tracing::warn!(
                        priority = lp_cfg.rt_priority,
                        "SCHED_FIFO refused (needs CAP_SYS_NICE or RLIMIT_RTPRIO): the operator loop runs at normal priority"
                    );
                }
            }
            let dt = lp_cfg.period_ms * 1e-3;
            let period = Duration::from_secs_f64(dt);
            let limits = device.limits();
            let limit_n = lp_cfg.force.limit_n.min(limits.max_force_n);
            let mut force = ForceRenderer::new(ForceConfig {
                limit_n,
                ..lp_cfg.force
            });
            let mut mapping = Mapping::new(lp_cfg.mapping);
            let mut passivity = Passivity::new(lp_cfg.passivity);
            let axis = lp_cfg.mapping.axis.min(2);
            let sign = lp_cfg.mapping.scale.signum();
            let start = Instant::now();
            let max_ticks = duration_s.map(|d| (d / dt).round() as u64);
            let mut tick = 0u64;
            let mut last_reading = DeviceReading {
                pos_mm: [0.0; 3],
                buttons: 0,
            };
            let mut device_errors = 0u64;
            let mut seen_stops = 0u64;
            let mut stop_until_tick = 0u64;
            // Stop requests last 100 ms, whatever the period.
            let stop_ticks = (0.1 / dt).ceil() as u64;
            let mut gate = DeadmanGate::default();
            let mut overruns = 0u64;
            // Largest lateness of a tick's start [µs] (how long the loop was not scheduled).
            let mut longest_late_us = 0u64;
            // Bounds are constants: `None` does not happen; without it p99 is reported as 0.
            let mut late_hist = hdrhistogram::Histogram::<u64>::new_with_bounds(1, 10_000_000, 3).ok();
            let mut last_sample: Option<OpSample> = None;
            let _guard = requests.panic_guard("operator-loop");
            while !requests.requested() && max_ticks.is_none_or(|m| tick < m) {
                let deadline = start + period.mul_f64(tick as f64);
                let now = Instant::now();
                if deadline > now {
                    std::thread::sleep(deadline - now);
                }
                // Lateness of the tick's start (the wake-up against its deadline), as the
                // robot's loop measures it.
                let late_us = Instant::now().saturating_duration_since(deadline).as_micros() as u64;
                if let Some(h) = late_hist.as_mut() {
                    let _ = h.record(late_us.max(1));
                }
                longest_late_us = longest_late_us.max(late_us);
                if now > deadline && now - deadline > period {
                    // Late by more than a period (the thread was not scheduled): skip the
                    // missed ticks instead of running them back to back (which would step the
                    // rate-limited force and replay stale setpoints), and count it.
                    overruns += 1;
                    let behind = ((now - deadline).as_secs_f64() / dt).floor() as u64;
                    tick += behind;
                    if overruns == 1 || overruns.is_multiple_of(100) {
                        tracing::warn!(
                            overruns,
                            skipped_ticks = behind,
                            "operator loop late: ticks skipped"
                        );
                    }
                    if max_ticks.is_some_and(|m| tick >= m) {
                        break;
                    }
                }
                let t_s = tick as f64 * dt;
                let now_s = clock.now_s();
                let now_ns = clock.elapsed().as_nanos() as u64;
                let mut device_fault = false;
                match device.read(t_s) {
                    Ok(rd) => last_reading = rd,
                    Err(e) => {
                        device_fault = true;
                        device_errors += 1;
                        if device_errors == 1 || device_errors.is_multiple_of(1000) {
                            tracing::error!(
                                errors = device_errors,
                                "haptic device: {e} (deadman released)"
                            );
                        }
                    }
                }
                let sp = mapping.step(dt, &last_reading);
                let stops = lp_controls.stops.load(Ordering::Acquire);
                if stops != seen_stops {
                    seen_stops = stops;
                    stop_until_tick = tick + stop_ticks;
                }
                let enabled = lp_controls.enabled.load(Ordering::Acquire);
                let state = slot_r.latest().map(|s| (s.value, s.arrival_s));
                let state_age_s = state.as_ref().map_or(f64::INFINITY, |(_, a)| now_s - a);
                let link_ok = lp_link_ok.load(Ordering::Acquire);
                let robot_force_n = state.as_ref().map_or(0.0, |(s, _)| s.force_n);
                device.observe_robot(state.as_ref().is_some_and(|(s, _)| {
                    matches!(s.safety, SafetyState::Armed | SafetyState::SpeedLimited)
                }));
                let f = force.step(dt, robot_force_n, state_age_s, link_ok);
                let pc = passivity.step(dt, sp.device_m, f.force_n * sign, limit_n);
                let mut dev_force = [0.0; 3];
                dev_force[axis] = pc.force_n;
                if let Err(e) = device.command_force(dev_force) {
                    device_fault = true;
                    device_errors += 1;
                    if device_errors == 1 || device_errors.is_multiple_of(1000) {
                        tracing::error!(errors = device_errors, "haptic device: {e}");
                    }
                }
                let cmd = Command {
                    session_id,
                    seq: tick + 1,
                    sent_ns: now_ns,
                    setpoint_pos_m: sp.pos_m,
                    setpoint_vel_mps: sp.vel_mps,
                    deadman: gate.step(sp.deadman, enabled, device_fault),
                    stop_request: tick < stop_until_tick,
                    echo_seq: state.as_ref().map_or(0, |(s, _)| s.seq),
                    echo_t_ns: state.as_ref().map_or(0, |(s, _)| s.t_ns),
                    echo_hold_ns: state
                        .as_ref()
                        .map_or(0, |(_, a)| now_ns.saturating_sub((a * 1e9) as u64)),
                };
                let sample = OpSample {
                    cmd,
                    t_s,
                    sp,
                    enabled,
                    force: f,
                    force_target_n: -robot_force_n / lp_cfg.force.scale_down,
                    force_hand_n: pc.force_n,
                    pc,
                    state,
                    state_age_s,
                    link_ok,
                    device_fault,
                    farewell: false,
                };
                last_sample = Some(sample);
                let _ = tx.push(sample);
                wake.unpark();
                if f.status == ForceStatus::Clamped
                    && f.over_continuous
                    && tick.is_multiple_of(1000)
                {
                    tracing::warn!(force_n = f.force_n, "rendered force at the device limit");
                }
                tick += 1;
                if tick.is_multiple_of(100) {
                    // Live figures for the 10 Hz link report.
                    lp_overruns.store(overruns, Ordering::Relaxed);
                    lp_longest_late_us.store(longest_late_us, Ordering::Relaxed);
                    if let Some(h) = late_hist.as_ref() {
                        lp_late_p99_us.store(h.value_at_quantile(0.99), Ordering::Relaxed);
                    }
                }
            }
            // Leaving: a last command with the deadman released and a stop request, so the
            // robot stops because the operator let go (OperatorStop), not because the stream
            // went stale or the station vanished.
            if let Some(mut last) = last_sample {
                last.cmd.seq = tick + 1;
                last.cmd.sent_ns = clock.elapsed().as_nanos() as u64;
                last.cmd.deadman = false;
                last.cmd.stop_request = true;
                last.farewell = true;
                let _ = tx.push(last);
                wake.unpark();
            }
            // Leave the hand free.
            if let Err(e) = device.command_force([0.0; 3]) {
                tracing::warn!("haptic device: zeroing the force at exit: {e}");
            }
            lp_overruns.store(overruns, Ordering::Release);
            lp_longest_late_us.store(longest_late_us, Ordering::Release);
            lp_done_flag.store(true, Ordering::Release);
        })
        .map_err(|e| OperatorError::Thread("loop", e.to_string()))?;

    let ui_result = if r.ui {
        // The terminal is restored when the UI's guard drops, before the teardown below.
        run_ui(&view, &controls, &r.requests, &lp_done)
    } else {
        Ok(())
    };
    if ui_result.is_err() {
        r.requests.request(StopCause::Error);
    }
    // The loop ends at the first request (or at its run time's end) and hands its last
    // command, deadman released, to the publisher; from here every wait ends by the deadline.
    let lp_result = lp.join();
    let deadline = Instant::now() + Duration::from_secs_f64(cfg.exit_ms * 1e-3 * TEARDOWN_SHARE);
    done.store(true, Ordering::Release);
    io.thread().unpark();
    let io_ok = match join_until(io, deadline) {
        Joined::Done(()) => true,
        Joined::Panicked => {
            tracing::error!("the publisher thread panicked");
            false
        }
        Joined::TimedOut => {
            tracing::warn!("the publisher did not end in time: left to the exit");
            false
        }
    };
    let left = deadline.saturating_duration_since(Instant::now());
    match session.close_within(left) {
        Ok(true) => drop((state_sub, tuning_sub, alive_sub, token)),
        Ok(false) => {
            tracing::warn!("the zenoh session did not close in time: left to the exit");
            // Undeclaring them would wait on the session that did not close.
            std::mem::forget((state_sub, tuning_sub, alive_sub, token));
        }
        Err(e) => tracing::warn!("closing the zenoh session: {e}"),
    }
    if let Some((sink, handle)) = recorder {
        teleop_common::telemetry::finish_recorder(sink, handle, deadline);
    }
    lp_result.map_err(|_| OperatorError::Thread("loop", "panicked".into()))?;
    if !io_ok {
        return Err(OperatorError::Thread("publisher", "did not finish".into()));
    }
    ui_result
}

/// The share of `exit_ms` the teardown's waits may take; the rest is the process's own exit.
const TEARDOWN_SHARE: f64 = 0.8;

/// The per-tick trace as JSON (the same fields as the trace CSV).
fn trace_json(s: &OpSample) -> serde_json::Value {
    let st = s.state.map(|(st, _)| st);
    json!({
        "t_s": s.t_s, "device_m": s.sp.device_m, "setpoint_m": s.cmd.setpoint_pos_m,
        "deadman": s.cmd.deadman, "clutch": s.sp.clutch, "enabled": s.enabled,
        "robot_pos_m": st.map(|x| x.pos_m), "robot_force_n": st.map(|x| x.force_n),
        "robot_safety": st.map(|x| format!("{:?}", x.safety)),
        "state_age_ms": opt(s.state_age_s * 1e3),
        "force_target_n": opt(s.force_target_n), "force_hand_n": s.force_hand_n,
        "force_status": format!("{:?}", s.force.status),
        "pc_damping_n_s_per_m": s.pc.damping_n_s_per_m, "pc_energy_j": s.pc.energy_j,
        "link_ok": s.link_ok,
    })
}

/// The terminal UI on the calling thread, until the loop ends or the operator quits.
fn run_ui(
    view: &Mutex<UiView>,
    controls: &Controls,
    requests: &StopRequests,
    loop_done: &AtomicBool,
) -> Result<(), OperatorError> {
    let mut tui = TerminalUi::start().map_err(|e| OperatorError::Ui(e.to_string()))?;
    while !loop_done.load(Ordering::Acquire) && !requests.requested() {
        let snapshot = view.lock().map(|v| v.clone()).unwrap_or_default();
        tui.draw(&snapshot)
            .map_err(|e| OperatorError::Ui(e.to_string()))?;
        match tui
            .poll_action(Duration::from_millis(50))
            .map_err(|e| OperatorError::Ui(e.to_string()))?
        {
            Some(UiAction::Arm) => controls.enabled.store(true, Ordering::Release),
            Some(UiAction::Stop) => {
                controls.enabled.store(false, Ordering::Release);
                controls.stops.fetch_add(1, Ordering::AcqRel);
            }
            Some(UiAction::Quit) => {
                requests.request(StopCause::OperatorQuit);
            }
            None => {}
        }
    }
    Ok(())
}
