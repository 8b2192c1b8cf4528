//! The operator's publisher thread: sends the loop's commands, watches the robot's state,
//! measures the link, and writes the event stream (headless) or fills the terminal UI's view;
//! and the receive side of the robot's state stream, on Zenoh's callback.

use std::io::Write;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::{Arc, Mutex};
use std::thread::JoinHandle;
use std::time::Duration;

use teleop_common::clock::{Clock, MonotonicClock};
use teleop_common::codec::DecodeStats;
use teleop_common::link::monitor::{LinkMonitor, LinkStats};
use teleop_common::link::ratelog::RateLimitedLog;
use teleop_common::link::session::Publisher;
use teleop_common::link::slot::SlotWriter;
use teleop_common::msg::{
    LinkState, Message, ModelOutcome, ModelReport, ModelSource, RobotState, SafetyReason,
    SafetyState, Station, SwitchOutcome, TunerState, TuningReport,
};
use teleop_common::schema::operator::{
    OperatorLinkEvent, OperatorLinkFigures, OperatorStatus, OperatorSummary, PassivityFigures,
    RobotSafetyEvent, RobotSeen, TrackingFigures,
};
use teleop_common::schema::{OperatorEvent, RecordingHealth, SCHEMA_VERSION};
use teleop_common::shutdown::StopRequests;
use teleop_common::telemetry::{RecItem, RecordSink, topics};

use super::chart::{self, ChartHistory};
use super::trace::{Trace, opt, trace_row};
use crate::tick::OpSample;
use crate::ui::UiView;

/// Most commands the publisher sends in one wake-up: a backlog beyond it (the publisher was
/// not scheduled for a while) is skipped, oldest first; the robot keeps only the newest.
const MAX_BURST: usize = 3;
/// Messages the UI keeps.
const MAX_MESSAGES: usize = 50;

/// The receive side of the robot's state stream (Zenoh's callback).
#[derive(Debug)]
pub(super) struct StateIntake {
    pub(super) slot: SlotWriter<RobotState>,
    pub(super) monitor: LinkMonitor,
    pub(super) stats: DecodeStats,
    pub(super) log: RateLimitedLog,
    pub(super) session_id: u64,
    /// Round trips including both stations' hold times [µs].
    pub(super) rtt_total: Option<hdrhistogram::Histogram<u64>>,
}

impl StateIntake {
    /// One payload on the state key, arrived at `now_s` / `now_ns`.
    pub(super) fn on_payload(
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

    /// Sends, traces and records every sample the loop queued.
    fn take_samples(&mut self) {
        while let Ok(mut s) = self.p.rx.pop() {
            // The send time is stamped at the hand-off to Zenoh, and the time since the loop
            // built the command (the rest of its tick, this thread's wake-up) is added to the
            // echoed hold: it is this station's own latency, like the robot's hold time, not
            // the link's. (The trace keeps the loop's time.)
            let now_ns = self.p.clock.elapsed().as_nanos() as u64;
            let built_ns = s.cmd.sent_ns;
            let queued_ns = now_ns.saturating_sub(built_ns);
            s.cmd.sent_ns = now_ns;
            if let Some(h) = self.handoff_us.as_mut() {
                let _ = h.record((queued_ns / 1000).max(1));
            }
            if s.cmd.echo_seq != 0 {
                s.cmd.echo_hold_ns = s.cmd.echo_hold_ns.saturating_add(queued_ns);
            }
            self.setpoints[(s.cmd.seq % 4096) as usize] = (s.cmd.seq, s.cmd.setpoint_pos_m);
            // After a stall of this thread the queue holds a backlog: the robot keeps only
            // the newest command, so send the last few and skip the rest (still traced and
            // recorded) instead of bursting stale setpoints onto the link.
            if self.p.rx.slots() >= MAX_BURST {
                self.superseded += 1;
            } else {
                match self.p.cmd_pub.send(&Message::Command(s.cmd)) {
                    Ok(()) => self.sent += 1,
                    Err(e) => {
                        self.errors += 1;
                        if self.errors == 1 {
                            tracing::warn!("publishing a command: {e}");
                        }
                    }
                }
            }
            if let Some(r) = self.p.rec.as_ref() {
                r.send(RecItem::Msg {
                    topic: topics::OPERATOR_CMD,
                    t_ns: s.cmd.sent_ns,
                    msg: Message::Command(s.cmd),
                });
            }
            if s.farewell {
                continue;
            }
            if let Some(t) = self.p.trace.as_mut() {
                t.row(&s);
            }
            if let Some(r) = self.p.rec.as_ref() {
                match serde_json::to_value(trace_row(&s)) {
                    Ok(value) => r.send(RecItem::Json {
                        topic: topics::OPERATOR_TRACE,
                        t_ns: built_ns,
                        value,
                    }),
                    Err(e) => tracing::warn!("trace row not recorded: {e}"),
                }
            }
            self.max_force = self.max_force.max(s.force_hand_n.abs());
            if s.pc.damping_n_s_per_m > 0.0 {
                self.pc_active_ticks += 1;
            }
            if let Some((st, rx_s)) = s.state
                && st.seq != self.last_state_seq
            {
                self.on_state(&s, &st, rx_s);
            }
            self.newest = Some(s);
        }
    }

    /// A robot state seen for the first time in sample `s`, arrived at `rx_s`.
    fn on_state(&mut self, s: &OpSample, st: &RobotState, rx_s: f64) {
        self.last_state_seq = st.seq;
        if !self.p.headless {
            self.chart.push_state(st);
        }
        if let Some(r) = self.p.rec.as_ref() {
            // Logged at its arrival (the operator clock, like `echo_sent_ns`): the report
            // takes each state's round trip from it.
            r.send(RecItem::Msg {
                topic: topics::ROBOT_STATE,
                t_ns: (rx_s * 1e9) as u64,
                msg: Message::State(*st),
            });
        }
        let (seq, sp) = self.setpoints[(st.echo_seq % 4096) as usize];
        if seq == st.echo_seq && st.safety == SafetyState::Armed {
            let e = sp - st.pos_m;
            self.tracking.n += 1;
            self.tracking.sum_sq += e * e;
            self.tracking.max_abs = self.tracking.max_abs.max(e.abs());
        }
        if self.last_safety != Some(st.safety) {
            self.event(&OperatorEvent::RobotSafety(RobotSafetyEvent {
                t_s: s.t_s,
                state: st.safety,
                reason: st.safety_reason,
            }));
            self.note(format!(
                "{:.1} s robot {:?} ({:?})",
                s.t_s, st.safety, st.safety_reason
            ));
            tracing::info!(state = ?st.safety, reason = ?st.safety_reason, "robot safety state");
            self.last_safety = Some(st.safety);
        }
    }

    /// The link monitor, the tuner's reports, link reports, the UI's view and the status.
    fn poll(&mut self) {
        let now_s = self.p.clock.now_s();
        let stats: Option<(LinkStats, u64)> = self.p.intake.lock().ok().map(|mut g| {
            g.monitor.poll(now_s);
            (g.monitor.stats(now_s), g.stats.errors())
        });
        let tuning_now = self.p.tuning.lock().ok().and_then(|g| g.clone());
        if let Some(t) = &tuning_now
            && self.last_tuning_window != Some(t.window)
        {
            self.last_tuning_window = Some(t.window);
            if !matches!(t.outcome, SwitchOutcome::Kept | SwitchOutcome::Rejected) {
                self.note(format!(
                    "{:.1} s tuner window {}: {:?}",
                    now_s, t.window, t.outcome
                ));
            }
        }
        let model_now = self.p.model.lock().ok().and_then(|g| g.clone());
        let tuner_now = self.p.tuner.lock().ok().and_then(|g| g.clone());
        if let Some((_, m)) = &model_now
            && m.version > self.last_model_version
        {
            self.last_model_version = m.version;
            self.note(format!(
                "{now_s:.1} s shadow re-identified: model v{}",
                m.version
            ));
        }
        let Some((st, decode_errors)) = stats else {
            return;
        };
        let alive = self.p.robot_alive.load(Ordering::Acquire);
        let ok = st.state != LinkState::Lost && alive;
        self.p.link_ok.store(ok, Ordering::Release);
        if self.last_link != Some(st.state) {
            self.event(&OperatorEvent::Link(OperatorLinkEvent {
                t_s: now_s,
                state: st.state,
                force_n: self.newest.map(|s| s.force_hand_n),
            }));
            self.note(format!("{now_s:.1} s link {:?}", st.state));
            tracing::info!(state = ?st.state, "operator-side link state");
            self.last_link = Some(st.state);
        }
        if now_s >= self.next_link_s {
            self.next_link_s = now_s + 0.1;
            let f = &self.p.figures;
            let lr = st.to_report(
                Station::Operator,
                self.p.clock.elapsed().as_nanos() as u64,
                decode_errors,
                f.overruns.load(Ordering::Relaxed),
                f.late_p99_us.load(Ordering::Relaxed) as f64,
                f.longest_late_us.load(Ordering::Relaxed) as f64,
            );
            if let Some(r) = self.p.rec.as_ref() {
                r.send(RecItem::Msg {
                    topic: topics::OPERATOR_LINK,
                    t_ns: lr.t_ns,
                    msg: Message::Link(lr),
                });
            }
            let _ = self.p.link_pub.send(&Message::Link(lr));
        }
        if !self.p.headless && now_s >= self.next_view_s {
            self.next_view_s = now_s + 0.05;
            self.fill_view(
                now_s,
                &st,
                alive,
                tuning_now.as_ref(),
                model_now.as_ref(),
                tuner_now.as_ref(),
            );
        }
        if now_s >= self.next_status_s {
            self.next_status_s = now_s + self.p.status_period_s;
            self.status(&st);
        }
    }

    /// The UI's snapshot.
    fn fill_view(
        &mut self,
        now_s: f64,
        st: &LinkStats,
        alive: bool,
        tuning: Option<&TuningReport>,
        model: Option<&(f64, ModelReport)>,
        tuner: Option<&TunerState>,
    ) {
        if let Some(t) = tuner {
            self.chart.merge(t);
        }
        let chart = self
            .chart
            .view(tuner.map_or(chart::DEFAULT_PERIOD_S, |t| t.period_s));
        if self.p.rec.as_ref().is_some_and(RecordSink::failed) && !self.rec_fail_noted {
            self.rec_fail_noted = true;
            self.note(format!(
                "{now_s:.1} s RECORDING FAILED (see the log): nothing more is recorded"
            ));
        }
        if self.newest.is_some_and(|s| s.device_fault) {
            self.note(format!(
                "{now_s:.1} s haptic device fault: commands sent with the deadman released"
            ));
        }
        let newest = self.newest;
        let Ok(mut v) = self.p.view.lock() else {
            return;
        };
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
        v.tuner = chart::tuner_line(tuner, tuning);
        v.chart = chart;
        v.model = model.map(|(at_s, m)| model_line(m, now_s - at_s));
        v.safety_state = rs.map_or(String::new(), |(s, _)| format!("{:?}", s.safety));
        // No reason (armed, tracking) shows nothing under the state, not "None".
        v.safety_reason = rs
            .filter(|(s, _)| s.safety_reason != SafetyReason::None)
            .map_or(String::new(), |(s, _)| format!("{:?}", s.safety_reason));
        v.deadman = newest.is_some_and(|s| s.sp.deadman);
        v.clutch = newest.is_some_and(|s| s.sp.clutch);
        v.enabled = newest.is_some_and(|s| s.enabled);
        v.messages.clone_from(&self.messages);
    }

    /// The periodic status line.
    fn status(&self, st: &LinkStats) {
        let newest = self.newest;
        let rs = newest.and_then(|s| s.state);
        self.event(&OperatorEvent::Status(Box::new(OperatorStatus {
            t_s: newest.map(|s| s.t_s),
            link: OperatorLinkFigures {
                state: st.state,
                rtt_p50_us: st.rtt_p50_us,
                rtt_p99_us: st.rtt_p99_us,
                rtt_p999_us: st.rtt_p999_us,
                loss_frac: st.loss_frac,
                received: st.received,
                lost: st.lost,
                stale_ms: opt(st.stale_ms),
            },
            device_m: newest.map(|s| s.sp.device_m),
            setpoint_m: newest.map(|s| s.cmd.setpoint_pos_m),
            deadman: newest.map(|s| s.cmd.deadman),
            clutch: newest.map(|s| s.sp.clutch),
            device_fault: newest.map(|s| s.device_fault),
            robot: rs.map(|(s, _)| RobotSeen {
                pos_m: s.pos_m,
                safety: s.safety,
                reason: s.safety_reason,
                force_n: s.force_n,
                gains: s.gains,
            }),
            force_n: newest.map(|s| s.force_hand_n),
            force_status: newest.map(|s| format!("{:?}", s.force.status)),
            passivity: newest.map(|s| PassivityFigures {
                damping_n_s_per_m: s.pc.damping_n_s_per_m,
                energy_j: s.pc.energy_j,
            }),
        })));
        tracing::info!(
            link = ?st.state, rtt_p50_us = st.rtt_p50_us, rtt_p99_us = st.rtt_p99_us, loss = st.loss_frac,
            robot = ?rs.map(|(s, _)| s.safety), force_n = newest.map(|s| s.force_hand_n), "status"
        );
    }

    /// The trace's end and the summary line.
    fn finish(&mut self) {
        if let Some(t) = self.p.trace.as_mut() {
            t.finish();
        }
        let (st, rtt_total) = match self.p.intake.lock() {
            Ok(g) => (
                Some(g.monitor.stats(self.p.clock.now_s())),
                g.rtt_total
                    .as_ref()
                    .map(|h| (h.value_at_quantile(0.5), h.value_at_quantile(0.99))),
            ),
            Err(_) => (None, None),
        };
        let tracking = self.tracking;
        let rms = if tracking.n > 0 {
            (tracking.sum_sq / tracking.n as f64).sqrt()
        } else {
            f64::NAN
        };
        let f = &self.p.figures;
        let handoff = self.handoff_us.as_ref().filter(|h| !h.is_empty());
        let summary = OperatorEvent::Summary(Box::new(OperatorSummary {
            station: "operator".into(),
            schema_version: SCHEMA_VERSION,
            commands_sent: self.sent,
            commands_superseded: self.superseded,
            publish_errors: self.errors,
            rtt_p50_us: st.map(|s| s.rtt_p50_us),
            rtt_p99_us: st.map(|s| s.rtt_p99_us),
            rtt_p999_us: st.map(|s| s.rtt_p999_us),
            rtt_total_p50_us: rtt_total.map(|t| t.0),
            rtt_total_p99_us: rtt_total.map(|t| t.1),
            handoff_p50_us: handoff.map(|h| h.value_at_quantile(0.5)),
            handoff_p99_us: handoff.map(|h| h.value_at_quantile(0.99)),
            loss_frac: st.map(|s| s.loss_frac),
            received: st.map(|s| s.received),
            lost: st.map(|s| s.lost),
            link: st.map(|s| s.state),
            tracking: TrackingFigures {
                samples: tracking.n,
                rms_m: opt(rms),
                max_abs_m: tracking.max_abs,
            },
            force_n: self.newest.map(|s| s.force_hand_n),
            max_force_n: self.max_force,
            passivity_active_ticks: self.pc_active_ticks,
            passivity_energy_j: self.newest.map(|s| s.pc.energy_j),
            loop_overruns: f.overruns.load(Ordering::Acquire),
            loop_longest_late_ms: f.longest_late_us.load(Ordering::Acquire) as f64 * 1e-3,
            loop_realtime: f.realtime.load(Ordering::Acquire),
            recording: self.p.rec.as_ref().map(|r| RecordingHealth {
                failed: r.failed(),
                dropped: r.dropped(),
            }),
        }));
        if !self.p.headless {
            tracing::info!(?summary, "operator summary");
        }
        self.event(&summary);
    }
}

/// A report older than this many of its windows (and at least [`MODEL_STALE_MIN_S`]) is
/// shown as stale: the robot has stopped re-identifying (the servo not tracking: a stop, a hold) or its reports
/// are not arriving.
const MODEL_STALE_WINDOWS: f64 = 3.0;

/// The least age of a stale report \[s\].
const MODEL_STALE_MIN_S: f64 = 6.0;

/// The UI's line for the shadow's model: where it came from, whether it is re-identified
/// (and stale when no update has come for a while: `age_s` since the newest one arrived), its
/// version and the values the shadow runs, by their short names (`leakage.li_m3_per_s_pa` →
/// `li`).
pub(super) fn model_line(m: &ModelReport, age_s: f64) -> String {
    let source = match m.source {
        ModelSource::Nominal => "nominal",
        ModelSource::Identified => "identified",
    };
    if m.outcome == ModelOutcome::Fixed {
        return if m.reidentifying {
            format!(
                "{source}, re-identifying: waiting for {:.0} s of tracking",
                m.window_s
            )
        } else {
            format!("{source}, fixed (re-identification off)")
        };
    }
    let stale_s = (MODEL_STALE_WINDOWS * m.window_s).max(MODEL_STALE_MIN_S);
    let state = if age_s > stale_s {
        format!("stale ({age_s:.0} s without an update)")
    } else {
        match m.outcome {
            ModelOutcome::Swapped => "re-identifying, swapped".to_owned(),
            ModelOutcome::Kept => "re-identifying, kept".to_owned(),
            ModelOutcome::Skipped => "re-identifying, window skipped".to_owned(),
            ModelOutcome::Fixed => "fixed".to_owned(),
        }
    };
    let values: Vec<String> = m
        .params
        .iter()
        .map(|p| {
            let name = p.key.rsplit('.').next().unwrap_or(&p.key);
            let short = name.split('_').next().unwrap_or(name);
            format!("{short} {:.3e}", p.shadow)
        })
        .collect();
    format!(
        "{source} v{} {state}, update {}: {}",
        m.version,
        m.update,
        values.join(" ")
    )
}

#[cfg(test)]
mod tests {
    use super::*;
    use teleop_common::msg::ModelParam;

    #[test]
    fn model_line_names_the_state_and_the_shadows_values() {
        let m = ModelReport {
            t_s: 10.0,
            update: 5,
            version: 2,
            outcome: ModelOutcome::Swapped,
            source: ModelSource::Identified,
            reidentifying: true,
            window_s: 2.0,
            busy_ms: 12.0,
            params: vec![
                ModelParam {
                    key: "leakage.li_m3_per_s_pa".into(),
                    value: 1.3e-12,
                    q025: 1.2e-12,
                    q975: 1.4e-12,
                    shadow: 1.3e-12,
                },
                ModelParam {
                    key: "friction.kv_n_s_per_m".into(),
                    value: 60.0,
                    q025: 20.0,
                    q975: 120.0,
                    shadow: 54.9,
                },
            ],
        };
        assert_eq!(
            model_line(&m, 0.5),
            "identified v2 re-identifying, swapped, update 5: li 1.300e-12 kv 5.490e1"
        );
        // Three windows of 2 s, but at least 6 s: stale after 6 s.
        assert!(model_line(&m, 5.9).contains("re-identifying"));
        assert!(model_line(&m, 6.1).starts_with("identified v2 stale (6 s without an update)"));
        let long = ModelReport {
            window_s: 4.0,
            ..m.clone()
        };
        assert!(model_line(&long, 11.0).contains("re-identifying"));
        assert!(model_line(&long, 12.5).contains("stale"));
        let fixed = ModelReport {
            outcome: ModelOutcome::Fixed,
            source: ModelSource::Nominal,
            reidentifying: false,
            ..m.clone()
        };
        // Never stale: nothing is expected.
        assert_eq!(
            model_line(&fixed, 1e6),
            "nominal, fixed (re-identification off)"
        );
        let waiting = ModelReport {
            reidentifying: true,
            ..fixed
        };
        assert_eq!(
            model_line(&waiting, 1e6),
            "nominal, re-identifying: waiting for 2 s of tracking"
        );
    }
}
