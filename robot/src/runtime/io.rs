//! The publisher thread: drains the loop's samples, publishes the newest robot state at once
//! (1 kHz), hands every sample to the fan-out (the one state observer, feeding the tuner and
//! the re-identifier), link reports at 10 Hz, events and tuning reports as they come, polls
//! the link monitor for the loop, measures stops, and writes the machine-readable event
//! stream (JSON lines on stdout).

use std::io::Write;
use std::sync::atomic::{AtomicBool, AtomicU8, Ordering};
use std::sync::{Arc, Mutex, mpsc};
use std::thread::JoinHandle;
use std::time::Duration;

use teleop_common::clock::{Clock, MonotonicClock, StallDetector};
use teleop_common::link::monitor::LinkStats;
use teleop_common::link::session::Publisher;
use teleop_common::msg::{
    Event, EventKind, Message, ModelReport, RobotState, SafetyState, Station,
};
use teleop_common::schema::RobotEvent;
use teleop_common::schema::robot::{
    AuthorityEvent, LinkEvent, LinkFigures, LoopStatus, RobotStatus, SafetyEvent, TunerActivity,
};
use teleop_common::shutdown::StopRequests;
use teleop_common::telemetry::{RecItem, RecordSink, topics};

use super::fanout::Fanout;
use super::intake::{CommandIntake, IntakeEvent};
use super::msg::{LoopCounters, StateSample, link_to_u8};
use super::status::TunerStatus;
use crate::control::stop_report::StopObserver;
use crate::tuning::core::{JudgedRecord, TunerRecord};

/// The publishers of the robot station.
#[derive(Debug)]
pub struct Publishers {
    /// Robot state (control priority).
    pub state: Publisher,
    /// Link reports.
    pub link: Publisher,
    /// Events.
    pub event: Publisher,
    /// Tuning reports.
    pub tuning: Publisher,
    /// Re-identification reports.
    pub model: Publisher,
    /// The live tuner's state.
    pub tuner: Publisher,
}

/// The publisher thread's parts.
#[derive(Debug)]
pub struct IoParts {
    /// Publishers.
    pub publishers: Publishers,
    /// The command intake (monitor, authority).
    pub intake: Arc<Mutex<CommandIntake>>,
    /// Events from Zenoh's callbacks.
    pub intake_events: mpsc::Receiver<IntakeEvent>,
    /// The loop's samples.
    pub state_rx: rtrb::Consumer<StateSample>,
    /// The one state observer, feeding the tuner and the re-identifier.
    pub fanout: Fanout,
    /// The tuner's records.
    pub tuning_rx: Option<mpsc::Receiver<TunerRecord>>,
    /// Re-identification reports (None: off).
    pub model_rx: Option<mpsc::Receiver<ModelReport>>,
    /// The shadow's model before any update (None: no tuner, so no shadow); the newest report
    /// is sent again every status period.
    pub model_start: Option<ModelReport>,
    /// Link state for the loop.
    pub link_state: Arc<AtomicU8>,
    /// The loop's counters.
    pub counters: Arc<LoopCounters>,
    /// Shared clock.
    pub clock: MonotonicClock,
    /// Set when the loop has ended: drain and stop.
    pub done: Arc<AtomicBool>,
    /// Status line period \[s\].
    pub status_period_s: f64,
    /// The loop's period \[s\].
    pub period_s: f64,
    /// The recorder, if recording.
    pub rec: Option<RecordSink>,
    /// What the tuner is doing (None: no tuner).
    pub tuner_status: Option<Arc<TunerStatus>>,
    /// A panic of this thread asks the station to stop.
    pub requests: StopRequests,
}

/// The publisher's wake-up period when the loop does not wake it earlier (it unparks this
/// thread after every tick).
const IO_PERIOD: Duration = Duration::from_millis(1);

/// How often the live tuner's state goes to the operator \[s\].
const TUNER_STATE_PERIOD_S: f64 = 0.2;

/// Figures the publisher gathered.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct IoReport {
    /// States published.
    pub published: u64,
    /// Publication errors.
    pub publish_errors: u64,
    /// Samples drained from the loop.
    pub samples: u64,
    /// This thread's own stalls (a wake-up more than 2 ms late), reported to the link monitor.
    pub stalls: u64,
    /// The longest of them \[s\].
    pub longest_stall_s: f64,
}

/// Writes an event line on stdout and records it.
pub(super) fn emit_rec(rec: Option<&RecordSink>, clock: &MonotonicClock, event: &RobotEvent) {
    let v = match serde_json::to_value(event) {
        Ok(v) => v,
        Err(e) => {
            tracing::warn!("event not written: {e}");
            return;
        }
    };
    if let Some(r) = rec {
        r.send(RecItem::Json {
            topic: topics::ROBOT_EVENTS,
            t_ns: clock.elapsed().as_nanos() as u64,
            value: v.clone(),
        });
    }
    emit(&v);
}

pub(super) fn emit(v: &serde_json::Value) {
    let mut out = std::io::stdout().lock();
    // stdout closed: nothing to tell anyone; the station keeps running.
    let _ = writeln!(out, "{v}");
    let _ = out.flush();
}

/// The robot state of loop sample `s`, as sent with sequence number `seq` at `now_ns`.
fn robot_state(s: &StateSample, seq: u64, now_ns: u64, authority: u64) -> RobotState {
    RobotState {
        seq,
        t_ns: now_ns,
        tick: s.tick,
        echo_seq: s.cmd.map_or(0, |c| c.seq),
        echo_sent_ns: s.cmd.map_or(0, |c| c.sent_ns),
        hold_ns: s
            .cmd
            .map_or(0, |c| now_ns.saturating_sub((c.arrival_s * 1e9) as u64)),
        echo_session_id: s.cmd.map_or(0, |c| c.session_id),
        pos_m: s.meas.x_m,
        vel_mps: s.meas.v_mps,
        setpoint_pos_m: s.setpoint_m,
        force_n: s.meas.force_n,
        force_saturated: s.meas.force_saturated,
        p1_pa: s.meas.p1_pa.clamp(0.0, 1e8),
        p2_pa: s.meas.p2_pa.clamp(0.0, 1e8),
        u_v: s.u_v,
        us_v: s.meas.us_v,
        ps_pa: s.meas.ps_pa.clamp(0.0, 1e8),
        gains: [s.gains.k1, s.gains.k2, s.gains.k3],
        safety: s.safety,
        safety_reason: s.reason,
        authority_session_id: authority,
    }
}

/// Starts the publisher thread.
pub fn spawn(p: IoParts) -> std::io::Result<JoinHandle<IoReport>> {
    std::thread::Builder::new()
        .name("robot-io".into())
        .spawn(move || {
            let _guard = p.requests.panic_guard("robot-io");
            let mut io = IoThread::new(p);
            loop {
                std::thread::park_timeout(IO_PERIOD);
                let finished = io.p.done.load(Ordering::Acquire);
                io.wake();
                if finished && io.p.state_rx.is_empty() {
                    break;
                }
            }
            io.report.stalls = io.wakes.stalls();
            io.report.longest_stall_s = io.wakes.longest_stall_s();
            io.report
        })
}

/// The publisher thread's state.
struct IoThread {
    p: IoParts,
    report: IoReport,
    /// Measures each stop from its start to standstill.
    stops: StopObserver,
    /// The hold point of the stop under way.
    hold_m: Option<f64>,
    next_link_s: f64,
    next_status_s: f64,
    next_tuner_s: f64,
    state_seq: u64,
    last_link: Option<teleop_common::msg::LinkState>,
    /// The newest sample published.
    newest: Option<StateSample>,
    /// The newest re-identification report, sent again every status period.
    newest_model: Option<ModelReport>,
    /// This thread's own late wake-ups.
    wakes: StallDetector,
}

impl IoThread {
    fn new(mut p: IoParts) -> Self {
        let newest_model = p.model_start.take();
        Self {
            p,
            report: IoReport::default(),
            stops: StopObserver::new(0.002, 0.05, 0.5),
            hold_m: None,
            next_link_s: 0.0,
            next_status_s: 0.0,
            next_tuner_s: 0.0,
            state_seq: 0,
            last_link: None,
            newest: None,
            newest_model,
            wakes: StallDetector::new(IO_PERIOD.as_secs_f64()),
        }
    }

    /// One wake-up: this thread's stall to the monitor, the loop's samples, the monitor's
    /// poll, the intake's events, the tuner's and the identifier's reports, the periodic
    /// messages.
    fn wake(&mut self) {
        // Reported before this wake-up's poll, so that a poll never judges our own stall as
        // the link's silence (the commands queued meanwhile may not have been delivered yet).
        if let Some((from_s, to_s)) = self.wakes.wake(self.p.clock.now_s())
            && let Ok(mut g) = self.p.intake.lock()
        {
            g.monitor.own_stall(from_s, to_s);
        }
        self.p.fanout.take_swap();
        if let Some(s) = self.drain_states() {
            self.publish_state(s);
        }
        let now_s = self.p.clock.now_s();
        let stats = match self.p.intake.lock() {
            Ok(mut g) => {
                let state = g.monitor.poll(now_s);
                self.p
                    .link_state
                    .store(link_to_u8(state), Ordering::Release);
                Some((g.monitor.stats(now_s), g.stats.errors()))
            }
            Err(_) => None,
        };
        self.intake_events();
        self.tuner_records();
        self.model_reports();
        self.tuner_state(now_s);
        if let Some((st, decode_errors)) = stats {
            self.link(now_s, &st, decode_errors);
            if now_s >= self.next_status_s {
                self.next_status_s = now_s + self.p.status_period_s;
                self.status(&st);
            }
        }
    }

    /// Takes every queued sample: safety events, stop figures, the fan-out, the recording
    /// of the samples not published; returns the newest.
    fn drain_states(&mut self) -> Option<StateSample> {
        let mut fresh = None;
        while let Ok(s) = self.p.state_rx.pop() {
            self.report.samples += 1;
            self.p.fanout.push(&s);
            self.safety(&s);
            // Only the newest is sent; one the publisher skipped (it woke late) is still
            // recorded, so that the recording holds every tick (identification data).
            if let (Some(skipped), Some(r)) = (fresh.replace(s), self.p.rec.as_ref()) {
                let now_ns = self.p.clock.elapsed().as_nanos() as u64;
                let st = robot_state(&skipped, self.state_seq, now_ns, 0);
                r.send(RecItem::Msg {
                    topic: topics::ROBOT_STATE,
                    t_ns: now_ns,
                    msg: Message::State(st),
                });
            }
        }
        fresh
    }

    /// A safety transition's event, and the figures of a stop.
    fn safety(&mut self, s: &StateSample) {
        let v = s.true_v_mps.unwrap_or(s.meas.v_mps);
        let x = s.true_x_m.unwrap_or(s.meas.x_m);
        if let Some((from, to, reason)) = s.transition {
            let now_s = self.p.clock.now_s();
            let age_ms = s.cmd.map_or(f64::INFINITY, |c| (now_s - c.arrival_s) * 1e3);
            let event = RobotEvent::Safety(SafetyEvent {
                t_s: s.t_s,
                from,
                to,
                reason,
                x_m: x,
                setpoint_m: s.setpoint_m,
                command_age_ms: age_ms.is_finite().then_some(age_ms),
                watchdog_age_ms: s
                    .watchdog_age_s
                    .is_finite()
                    .then_some(s.watchdog_age_s * 1e3),
            });
            emit_rec(self.p.rec.as_ref(), &self.p.clock, &event);
            tracing::info!(?from, ?to, ?reason, t_s = s.t_s, "safety transition");
            let ev = Message::Event(Event {
                station: Station::Robot,
                t_ns: self.p.clock.elapsed().as_nanos() as u64,
                kind: EventKind::SafetyTransition { from, to, reason },
            });
            if self.p.publishers.event.send(&ev).is_err() {
                self.report.publish_errors += 1;
            }
            if to == SafetyState::Stopping {
                let age = if age_ms.is_finite() { age_ms } else { f64::NAN };
                self.stops.start(s.t_s, x, v, age);
                self.hold_m = None;
            }
            if to == SafetyState::Holding {
                self.hold_m = Some(s.setpoint_m);
            }
        }
        if let Some(f) = self.stops.update(s.t_s, x, v, self.hold_m) {
            emit_rec(
                self.p.rec.as_ref(),
                &self.p.clock,
                &RobotEvent::Stop { figures: f },
            );
            tracing::info!(?f, "controlled stop measured");
        }
    }

    /// Publishes (and records) the newest sample.
    fn publish_state(&mut self, s: StateSample) {
        self.newest = Some(s);
        let authority = self
            .p
            .intake
            .lock()
            .map(|g| g.authority.holder())
            .unwrap_or(0);
        // Stamped just before the hand-off to Zenoh (the record goes after it), so the hold
        // time the operator subtracts is all of this station's latency.
        let now_ns = self.p.clock.elapsed().as_nanos() as u64;
        self.state_seq += 1;
        let st = robot_state(&s, self.state_seq, now_ns, authority);
        match self.p.publishers.state.send(&Message::State(st)) {
            Ok(()) => self.report.published += 1,
            Err(_) => self.report.publish_errors += 1,
        }
        if let Some(r) = self.p.rec.as_ref() {
            r.send(RecItem::Msg {
                topic: topics::ROBOT_STATE,
                t_ns: now_ns,
                msg: Message::State(st),
            });
        }
    }

    /// What Zenoh's callback had to say: authority granted or refused, undecodable payloads.
    fn intake_events(&mut self) {
        while let Ok(ev) = self.p.intake_events.try_recv() {
            match ev {
                IntakeEvent::Granted(id) => {
                    let event = RobotEvent::Authority(AuthorityEvent {
                        granted: Some(id),
                        refused: None,
                    });
                    emit_rec(self.p.rec.as_ref(), &self.p.clock, &event);
                    tracing::info!(session = id, "command authority granted");
                }
                IntakeEvent::Refused(id) => {
                    let event = RobotEvent::Authority(AuthorityEvent {
                        granted: None,
                        refused: Some(id),
                    });
                    emit_rec(self.p.rec.as_ref(), &self.p.clock, &event);
                    tracing::warn!(
                        session = id,
                        "commands from a second operator session ignored"
                    );
                    let ev = Message::Event(Event {
                        station: Station::Robot,
                        t_ns: self.p.clock.elapsed().as_nanos() as u64,
                        kind: EventKind::AuthorityRefused { session_id: id },
                    });
                    let _ = self.p.publishers.event.send(&ev);
                }
                IntakeEvent::DecodeError(kind) => {
                    tracing::warn!(
                        kind = kind.name(),
                        "undecodable payload on the command key (dropped; logged once per second)"
                    );
                }
            }
        }
    }

    /// The tuner's records: events, the recording, the operator's tuning report.
    fn tuner_records(&mut self) {
        let Some(rx) = self.p.tuning_rx.as_ref() else {
            return;
        };
        let records: Vec<TunerRecord> = rx.try_iter().collect();
        for r in records {
            match r {
                TunerRecord::Judged(j) => self.judged(*j),
                TunerRecord::Skipped(w) => {
                    emit_rec(
                        self.p.rec.as_ref(),
                        &self.p.clock,
                        &RobotEvent::WindowSkipped(w),
                    );
                }
                TunerRecord::Restarted(w) => {
                    tracing::debug!(
                        window = w.window,
                        "tuner window restarted (a gain change or a start of motion)"
                    );
                    emit_rec(
                        self.p.rec.as_ref(),
                        &self.p.clock,
                        &RobotEvent::WindowRestarted(w),
                    );
                }
            }
        }
    }

    /// A judged window: the ledger event, the recording's report, trace and window, the
    /// operator's report.
    fn judged(&mut self, j: JudgedRecord) {
        let JudgedRecord {
            report: tr,
            entry,
            trace,
            judged,
            ..
        } = j;
        emit_rec(
            self.p.rec.as_ref(),
            &self.p.clock,
            &RobotEvent::Tuning { ledger: entry },
        );
        tracing::info!(
            window = tr.window,
            outcome = ?tr.outcome,
            gains = ?tr.gains,
            real_ise = tr.real_ise_m2s,
            "tuner"
        );
        if let Some(r) = self.p.rec.as_ref() {
            let t_ns = self.p.clock.elapsed().as_nanos() as u64;
            r.send(RecItem::Msg {
                topic: topics::ROBOT_TUNING,
                t_ns,
                msg: Message::Tuning(tr.clone()),
            });
            match serde_json::to_value(&trace) {
                Ok(value) => r.send(RecItem::Json {
                    topic: topics::ROBOT_SHADOW,
                    t_ns,
                    value,
                }),
                Err(e) => tracing::warn!("window trace not recorded: {e}"),
            }
            match serde_json::to_value(&judged) {
                Ok(value) => r.send(RecItem::Json {
                    topic: topics::ROBOT_WINDOW,
                    t_ns,
                    value,
                }),
                Err(e) => tracing::warn!("judged window not recorded: {e}"),
            }
        }
        if self.p.publishers.tuning.send(&Message::Tuning(tr)).is_err() {
            self.report.publish_errors += 1;
        }
    }

    /// The re-identifier's reports: the recording, stdout, the operator.
    fn model_reports(&mut self) {
        let Some(rx) = self.p.model_rx.as_ref() else {
            return;
        };
        let reports: Vec<ModelReport> = rx.try_iter().collect();
        for m in reports {
            if let Some(r) = self.p.rec.as_ref() {
                let t_ns = self.p.clock.elapsed().as_nanos() as u64;
                r.send(RecItem::Msg {
                    topic: topics::ROBOT_MODEL,
                    t_ns,
                    msg: Message::Model(m.clone()),
                });
            }
            match serde_json::to_value(RobotEvent::Model(m.clone())) {
                Ok(v) => emit(&v),
                Err(e) => tracing::warn!("model report not written: {e}"),
            }
            if self
                .p
                .publishers
                .model
                .send(&Message::Model(m.clone()))
                .is_err()
            {
                self.report.publish_errors += 1;
            }
            self.newest_model = Some(m);
        }
    }

    /// The live tuner's state to the operator, five times a second.
    fn tuner_state(&mut self, now_s: f64) {
        if let Some(t) = self.p.tuner_status.as_ref()
            && now_s >= self.next_tuner_s
        {
            self.next_tuner_s = now_s + TUNER_STATE_PERIOD_S;
            if self
                .p
                .publishers
                .tuner
                .send(&Message::Tuner(t.state(self.p.period_s)))
                .is_err()
            {
                self.report.publish_errors += 1;
            }
        }
    }

    /// A change of the link's state as an event; the link report at 10 Hz.
    fn link(&mut self, now_s: f64, st: &LinkStats, decode_errors: u64) {
        if self.last_link != Some(st.state) {
            emit_rec(
                self.p.rec.as_ref(),
                &self.p.clock,
                &RobotEvent::Link(LinkEvent {
                    t_s: now_s,
                    state: st.state,
                }),
            );
            tracing::info!(state = ?st.state, "robot-side link state");
            self.last_link = Some(st.state);
        }
        if now_s < self.next_link_s {
            return;
        }
        self.next_link_s = now_s + 0.1;
        let c = &self.p.counters;
        let lr = st.to_report(
            Station::Robot,
            self.p.clock.elapsed().as_nanos() as u64,
            decode_errors,
            c.overruns.load(Ordering::Relaxed),
            c.late_p99_us.load(Ordering::Relaxed) as f64,
            c.late_max_us.load(Ordering::Relaxed) as f64,
        );
        tracing::debug!(?lr, "link report");
        if let Some(r) = self.p.rec.as_ref() {
            r.send(RecItem::Msg {
                topic: topics::ROBOT_LINK,
                t_ns: lr.t_ns,
                msg: Message::Link(lr),
            });
        }
        if self.p.publishers.link.send(&Message::Link(lr)).is_err() {
            self.report.publish_errors += 1;
        }
    }

    /// The status period's messages: the newest model report again, the status event and
    /// line.
    fn status(&mut self, st: &LinkStats) {
        if let Some(m) = self.newest_model.as_ref()
            && self
                .p
                .publishers
                .model
                .send(&Message::Model(m.clone()))
                .is_err()
        {
            self.report.publish_errors += 1;
        }
        let Some(s) = self.newest else {
            return;
        };
        let c = &self.p.counters;
        let status = RobotStatus {
            t_s: s.t_s,
            safety: s.safety,
            reason: s.reason,
            x_m: s.meas.x_m,
            setpoint_m: s.setpoint_m,
            force_n: s.meas.force_n,
            gains: s.gains.to_array(),
            link: LinkFigures {
                state: st.state,
                rtt_p50_us: st.rtt_p50_us,
                rtt_p99_us: st.rtt_p99_us,
                loss_frac: st.loss_frac,
                received: st.received,
                lost: st.lost,
                stale_ms: st.stale_ms.is_finite().then_some(st.stale_ms),
            },
            loop_: LoopStatus {
                ticks: c.ticks.load(Ordering::Relaxed),
                overruns: c.overruns.load(Ordering::Relaxed),
                late_p99_us: c.late_p99_us.load(Ordering::Relaxed),
                late_max_us: c.late_max_us.load(Ordering::Relaxed),
                state_drops: c.state_drops.load(Ordering::Relaxed),
                tuner_drops: c.tuner_drops.load(Ordering::Relaxed),
            },
            tuner: self.p.tuner_status.as_ref().map(|t| TunerActivity {
                searching: t.searching().is_some(),
                searches: t.searches.load(Ordering::Acquire),
                cancelled: t.cancelled.load(Ordering::Acquire),
            }),
        };
        emit_rec(
            self.p.rec.as_ref(),
            &self.p.clock,
            &RobotEvent::Status(status),
        );
        tracing::info!(
            safety = ?s.safety,
            x_m = s.meas.x_m,
            setpoint_m = s.setpoint_m,
            link = ?st.state,
            rtt_p50_us = st.rtt_p50_us,
            rtt_p99_us = st.rtt_p99_us,
            loss = st.loss_frac,
            overruns = c.overruns.load(Ordering::Relaxed),
            "status"
        );
    }
}
