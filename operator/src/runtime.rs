//! The operator station at run time: the 1 kHz operator loop (setpoint source, force
//! rendering, command assembly) on its own thread, and a publisher thread that sends the
//! commands, watches the robot's state, measures the link and writes the JSON event stream.

use std::io::Write;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use serde_json::json;
use teleop_common::clock::{Clock, MonotonicClock};
use teleop_common::codec::{DecodeStats, RateLimitedLog};
use teleop_common::keys::Keys;
use teleop_common::link::monitor::{LinkMonitor, LinkStats};
use teleop_common::link::session::{LinkError, LinkSession, SessionConfig};
use teleop_common::link::slot::{SlotReader, SlotWriter, latest_slot};
use teleop_common::msg::{Command, LinkState, Message, RobotState, SafetyState, Station};

use crate::force::{ForceOutput, ForceRenderer, ForceStatus};
use crate::script::{Deadman, Script};
use crate::station::OperatorConfig;

/// Why the station could not run.
#[derive(Debug, thiserror::Error)]
pub enum OperatorError {
    /// Zenoh.
    #[error(transparent)]
    Link(#[from] LinkError),
    /// Bad rig name.
    #[error("rig name: {0}")]
    Keys(#[from] teleop_common::keys::KeyError),
    /// A thread could not be started or panicked.
    #[error("thread {0}: {1}")]
    Thread(&'static str, String),
}

/// Everything a run needs.
#[derive(Debug)]
pub struct OperatorRun {
    /// Station settings.
    pub config: OperatorConfig,
    /// Zenoh.
    pub session: SessionConfig,
    /// Setpoint script.
    pub script: Script,
    /// Deadman script.
    pub deadman: Deadman,
    /// This operator session's id (non-zero).
    pub session_id: u64,
    /// Stop after this long [s].
    pub duration_s: Option<f64>,
    /// Set (e.g. by a signal) to stop.
    pub stop: Arc<AtomicBool>,
}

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
    force: ForceOutput,
    state: Option<(RobotState, f64)>,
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

/// Runs the station to the end.
pub fn run(r: OperatorRun) -> Result<(), OperatorError> {
    let cfg = &r.config;
    let keys = Keys::new(&cfg.rig)?;
    let clock = MonotonicClock::new();
    let session = LinkSession::open(&r.session)?;
    tracing::info!(zid = %session.id(), rig = %cfg.rig, session_id = r.session_id, "operator station: zenoh session open");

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
    let _state_sub = session.subscribe(&keys.robot_state, move |decoded| {
        let now_s = clock.now_s();
        let now_ns = clock.elapsed().as_nanos() as u64;
        if let Ok(mut g) = sub_intake.lock() {
            g.on_payload(decoded, now_s, now_ns);
        }
    })?;
    let robot_alive = Arc::new(AtomicBool::new(false));
    let _alive_sub = session.watch_alive(&keys.alive_robot, Arc::clone(&robot_alive))?;
    let _token = session.declare_alive(&keys.alive_operator)?;
    let mut cmd_pub = session.control_publisher(&keys.operator_cmd)?;
    let mut link_pub = session.report_publisher(&keys.operator_link)?;

    let (mut tx, mut rx) = rtrb::RingBuffer::<OpSample>::new(4096);
    let link_ok = Arc::new(AtomicBool::new(false));
    let done = Arc::new(AtomicBool::new(false));

    // The publisher thread.
    let io_intake = Arc::clone(&intake);
    let io_done = Arc::clone(&done);
    let io_link_ok = Arc::clone(&link_ok);
    let io_alive = Arc::clone(&robot_alive);
    let status_period_s = cfg.status_period_s;
    let io = std::thread::Builder::new()
        .name("operator-io".into())
        .spawn(move || {
            let mut setpoints = vec![(0u64, 0.0f64); 4096];
            let mut tracking = Tracking::default();
            let mut last_state_seq = 0u64;
            let mut last_safety: Option<SafetyState> = None;
            let mut last_link: Option<LinkState> = None;
            let mut next_link_s = 0.0;
            let mut next_status_s = 0.0;
            let mut newest: Option<OpSample> = None;
            let mut sent = 0u64;
            let mut errors = 0u64;
            let mut max_force = 0.0f64;
            loop {
                std::thread::park_timeout(Duration::from_millis(1));
                let finished = io_done.load(Ordering::Acquire);
                while let Ok(s) = rx.pop() {
                    setpoints[(s.cmd.seq % 4096) as usize] = (s.cmd.seq, s.cmd.setpoint_pos_m);
                    match cmd_pub.send(&Message::Command(s.cmd)) {
                        Ok(()) => sent += 1,
                        Err(e) => {
                            errors += 1;
                            if errors == 1 {
                                tracing::warn!("publishing a command: {e}");
                            }
                        }
                    }
                    max_force = max_force.max(s.force.force_n.abs());
                    if let Some((st, _)) = s.state
                        && st.seq != last_state_seq
                    {
                        {
                            last_state_seq = st.seq;
                            let (seq, sp) = setpoints[(st.echo_seq % 4096) as usize];
                            if seq == st.echo_seq && st.safety == SafetyState::Armed {
                                let e = sp - st.pos_m;
                                tracking.n += 1;
                                tracking.sum_sq += e * e;
                                tracking.max_abs = tracking.max_abs.max(e.abs());
                            }
                            if last_safety != Some(st.safety) {
                                emit(&json!({"event": "robot_safety", "t_s": s.t_s, "state": format!("{:?}", st.safety), "reason": format!("{:?}", st.safety_reason)}));
                                tracing::info!(state = ?st.safety, reason = ?st.safety_reason, "robot safety state");
                                last_safety = Some(st.safety);
                            }
                        }
                    }
                    newest = Some(s);
                }
                let now_s = clock.now_s();
                let stats: Option<(LinkStats, u64)> = io_intake.lock().ok().map(|mut g| {
                    g.monitor.poll(now_s);
                    (g.monitor.stats(now_s), g.stats.errors())
                });
                if let Some((st, decode_errors)) = stats {
                    let ok = st.state != LinkState::Lost && io_alive.load(Ordering::Acquire);
                    io_link_ok.store(ok, Ordering::Release);
                    if last_link != Some(st.state) {
                        emit(&json!({"event": "link", "t_s": now_s, "state": format!("{:?}", st.state),
                                     "force_n": newest.map(|s| s.force.force_n)}));
                        tracing::info!(state = ?st.state, "operator-side link state");
                        last_link = Some(st.state);
                    }
                    if now_s >= next_link_s {
                        next_link_s = now_s + 0.1;
                        let lr = st.to_report(Station::Operator, clock.elapsed().as_nanos() as u64, decode_errors, 0, 0.0, 0.0);
                        let _ = link_pub.send(&Message::Link(lr));
                    }
                    if now_s >= next_status_s {
                        next_status_s = now_s + status_period_s;
                        let rs = newest.and_then(|s| s.state);
                        emit(&json!({
                            "event": "status", "t_s": newest.map(|s| s.t_s),
                            "link": {"state": format!("{:?}", st.state), "rtt_p50_us": st.rtt_p50_us, "rtt_p99_us": st.rtt_p99_us,
                                     "rtt_p999_us": st.rtt_p999_us, "loss_frac": st.loss_frac, "received": st.received, "lost": st.lost,
                                     "stale_ms": if st.stale_ms.is_finite() { Some(st.stale_ms) } else { None }},
                            "setpoint_m": newest.map(|s| s.cmd.setpoint_pos_m), "deadman": newest.map(|s| s.cmd.deadman),
                            "robot": rs.map(|(s, _)| json!({"pos_m": s.pos_m, "safety": format!("{:?}", s.safety), "reason": format!("{:?}", s.safety_reason), "force_n": s.force_n, "gains": s.gains})),
                            "force_n": newest.map(|s| s.force.force_n), "force_status": newest.map(|s| format!("{:?}", s.force.status)),
                        }));
                        tracing::info!(
                            link = ?st.state, rtt_p50_us = st.rtt_p50_us, rtt_p99_us = st.rtt_p99_us, loss = st.loss_frac,
                            robot = ?rs.map(|(s, _)| s.safety), force_n = newest.map(|s| s.force.force_n), "status"
                        );
                    }
                }
                if finished && rx.is_empty() {
                    let (st, rtt_total) = match io_intake.lock() {
                        Ok(g) => (
                            Some(g.monitor.stats(clock.now_s())),
                            g.rtt_total.as_ref().map(|h| (h.value_at_quantile(0.5), h.value_at_quantile(0.99))),
                        ),
                        Err(_) => (None, None),
                    };
                    let rms = if tracking.n > 0 { (tracking.sum_sq / tracking.n as f64).sqrt() } else { f64::NAN };
                    emit(&json!({
                        "event": "summary", "station": "operator", "commands_sent": sent, "publish_errors": errors,
                        "rtt_p50_us": st.map(|s| s.rtt_p50_us), "rtt_p99_us": st.map(|s| s.rtt_p99_us), "rtt_p999_us": st.map(|s| s.rtt_p999_us),
                        "rtt_total_p50_us": rtt_total.map(|t| t.0), "rtt_total_p99_us": rtt_total.map(|t| t.1),
                        "loss_frac": st.map(|s| s.loss_frac), "received": st.map(|s| s.received), "lost": st.map(|s| s.lost),
                        "link": st.map(|s| format!("{:?}", s.state)),
                        "tracking": {"samples": tracking.n, "rms_m": if rms.is_finite() { Some(rms) } else { None }, "max_abs_m": tracking.max_abs},
                        "force_n": newest.map(|s| s.force.force_n), "max_force_n": max_force,
                    }));
                    break;
                }
            }
        })
        .map_err(|e| OperatorError::Thread("publisher", e.to_string()))?;

    // The operator loop.
    let wake = io.thread().clone();
    let lp_cfg = cfg.clone();
    let script = r.script.clone();
    let deadman = r.deadman;
    let session_id = r.session_id;
    let stop = Arc::clone(&r.stop);
    let duration_s = r.duration_s;
    let lp_link_ok = Arc::clone(&link_ok);
    let mut slot_r: SlotReader<RobotState> = slot_r;
    let lp = std::thread::Builder::new()
        .name("operator-loop".into())
        .spawn(move || {
            let dt = lp_cfg.period_ms * 1e-3;
            let period = Duration::from_secs_f64(dt);
            let mut force = ForceRenderer::new(lp_cfg.force);
            let start = Instant::now();
            let max_ticks = duration_s.map(|d| (d / dt).round() as u64);
            let mut tick = 0u64;
            while !stop.load(Ordering::Acquire) && max_ticks.is_none_or(|m| tick < m) {
                let deadline = start + period.mul_f64(tick as f64);
                let now = Instant::now();
                if deadline > now {
                    std::thread::sleep(deadline - now);
                }
                let t_s = tick as f64 * dt;
                let now_s = clock.now_s();
                let now_ns = clock.elapsed().as_nanos() as u64;
                let state = slot_r.latest().map(|s| (s.value, s.arrival_s));
                let age_s = state.as_ref().map_or(f64::INFINITY, |(_, a)| now_s - a);
                let f = force.step(
                    dt,
                    state.as_ref().map_or(0.0, |(s, _)| s.force_n),
                    age_s,
                    lp_link_ok.load(Ordering::Acquire),
                );
                let (pos, vel) = script.at(t_s);
                let cmd = Command {
                    session_id,
                    seq: tick + 1,
                    sent_ns: now_ns,
                    setpoint_pos_m: pos,
                    setpoint_vel_mps: vel,
                    deadman: deadman.pressed(t_s),
                    stop_request: false,
                    echo_seq: state.as_ref().map_or(0, |(s, _)| s.seq),
                    echo_t_ns: state.as_ref().map_or(0, |(s, _)| s.t_ns),
                    echo_hold_ns: state
                        .as_ref()
                        .map_or(0, |(_, a)| now_ns.saturating_sub((a * 1e9) as u64)),
                };
                let _ = tx.push(OpSample {
                    cmd,
                    t_s,
                    force: f,
                    state,
                });
                wake.unpark();
                if f.status == ForceStatus::Clamped
                    && f.over_continuous
                    && tick.is_multiple_of(1000)
                {
                    tracing::warn!(force_n = f.force_n, "rendered force at the device limit");
                }
                tick += 1;
            }
        })
        .map_err(|e| OperatorError::Thread("loop", e.to_string()))?;
    lp.join()
        .map_err(|_| OperatorError::Thread("loop", "panicked".into()))?;
    done.store(true, Ordering::Release);
    io.thread().unpark();
    io.join()
        .map_err(|_| OperatorError::Thread("publisher", "panicked".into()))?;
    if let Err(e) = session.close() {
        tracing::warn!("closing the zenoh session: {e}");
    }
    Ok(())
}
