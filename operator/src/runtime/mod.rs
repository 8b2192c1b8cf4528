//! The operator station at run time: the 1 kHz operator loop (`rt`: haptic device →
//! [`OperatorTick::step`](crate::tick::OperatorTick::step) → command) on its own thread, a
//! publisher thread (`io`) that sends the commands, watches the robot's state, measures the
//! link and writes the JSON event stream (headless) or fills the terminal UI's view, the
//! per-tick trace (`trace`), and the UI itself on the calling thread. This file assembles them
//! and ends them, within `exit_ms` of a stop request.

mod chart;
mod io;
mod rt;
mod trace;

use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::{Arc, Mutex};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use teleop_common::clock::{Clock, MonotonicClock};
use teleop_common::codec::DecodeStats;
use teleop_common::keys::Keys;
use teleop_common::link::monitor::LinkMonitor;
use teleop_common::link::ratelog::RateLimitedLog;
use teleop_common::link::session::{
    AliveToken, LinkError, LinkSession, SessionConfig, Subscription,
};
use teleop_common::link::slot::latest_slot;
use teleop_common::msg::{Message, ModelReport, RobotState, TunerState, TuningReport};
use teleop_common::shutdown::{Joined, StopCause, StopRequests, join_until};
use teleop_common::telemetry::{RecordSink, RecordStats, spawn_recorder};

pub use self::trace::TRACE_HEADER;
use crate::device::{DeviceLimits, HapticDevice};
use crate::station::OperatorConfig;
use crate::tick::{OpSample, OperatorTickConfig};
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
    /// Stop after this long \[s\].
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

/// What the operator (UI keys) asks of the loop.
#[derive(Debug, Default)]
pub struct Controls {
    /// The operator's enable: the deadman only counts while it is set.
    pub enabled: AtomicBool,
    /// Bumped on every stop request; the loop sends `stop_request` for a while after a bump.
    pub stops: AtomicU64,
}

/// The share of `exit_ms` the teardown's waits may take; the rest is the process's own exit.
const TEARDOWN_SHARE: f64 = 0.8;

/// Runs the station to the end.
pub fn run(r: OperatorRun) -> Result<(), OperatorError> {
    let cfg = &r.config;
    let keys = Keys::new(&cfg.rig)?;
    let clock = MonotonicClock::new();
    let trace = trace::Trace::create(r.trace_csv.clone())?;
    let recorder = start_recording(r.record.as_deref(), clock)?;
    let session = LinkSession::open(&r.session)?;
    tracing::info!(zid = %session.id(), rig = %cfg.rig, session_id = r.session_id, device = r.device.name(), "operator station: zenoh session open");

    let (slot_w, slot_r) = latest_slot::<RobotState>();
    let intake = Arc::new(Mutex::new(io::StateIntake {
        slot: slot_w,
        monitor: LinkMonitor::new(cfg.monitor),
        stats: DecodeStats::new(),
        log: RateLimitedLog::new(),
        session_id: r.session_id,
        rtt_total: hdrhistogram::Histogram::new_with_bounds(1, 60_000_000, 3).ok(),
    }));
    let (news, declared) = subscribe_robot(&session, &keys, clock, &intake)?;
    let cmd_pub = session.control_publisher(&keys.operator_cmd)?;
    let link_pub = session.report_publisher(&keys.operator_link)?;

    let (tx, rx) = rtrb::RingBuffer::<OpSample>::new(4096);
    let link_ok = Arc::new(AtomicBool::new(false));
    let done = Arc::new(AtomicBool::new(false));
    let figures = Arc::new(io::LoopFigures::default());
    let controls = Arc::new(Controls {
        enabled: AtomicBool::new(!r.ui || r.enabled_at_start),
        stops: AtomicU64::new(0),
    });
    let limits = r.device.limits();
    let view = Arc::new(Mutex::new(initial_view(cfg, r.device.as_ref(), &limits)));

    let io = io::spawn(io::IoParts {
        clock,
        intake: Arc::clone(&intake),
        rx,
        cmd_pub,
        link_pub,
        done: Arc::clone(&done),
        link_ok: Arc::clone(&link_ok),
        robot_alive: news.robot_alive,
        view: Arc::clone(&view),
        tuning: news.tuning,
        model: news.model,
        tuner: news.tuner,
        status_period_s: cfg.status_period_s,
        headless: !r.ui,
        rec: recorder.as_ref().map(|(s, _)| s.clone()),
        trace,
        figures: Arc::clone(&figures),
        requests: r.requests.clone(),
    })
    .map_err(|e| OperatorError::Thread("publisher", e.to_string()))?;

    let loop_done = Arc::new(AtomicBool::new(false));
    let lp = rt::spawn(rt::LoopParts {
        tick: tick_config(cfg, &limits, r.session_id),
        device: r.device,
        rt_priority: cfg.rt_priority,
        duration_s: r.duration_s,
        requests: r.requests.clone(),
        controls: Arc::clone(&controls),
        state: slot_r,
        link_ok,
        tx,
        wake: io.thread().clone(),
        figures,
        done: Arc::clone(&loop_done),
        clock,
    })
    .map_err(|e| OperatorError::Thread("loop", e.to_string()))?;

    let ui_result = if r.ui {
        // The terminal is restored when the UI's guard drops, before the teardown below.
        run_ui(&view, &controls, &r.requests, &loop_done)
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
    let io_ok = join_publisher(io, deadline);
    close_session(&session, declared, deadline);
    if let Some((sink, handle)) = recorder {
        teleop_common::telemetry::finish_recorder(sink, handle, deadline);
    }
    lp_result.map_err(|_| OperatorError::Thread("loop", "panicked".into()))?;
    if !io_ok {
        return Err(OperatorError::Thread("publisher", "did not finish".into()));
    }
    ui_result
}

/// The recorder's sink and thread.
type RecorderThread = (
    RecordSink,
    JoinHandle<Result<RecordStats, teleop_common::telemetry::RecordError>>,
);

/// Starts the recorder thread writing `path`, if one is given.
fn start_recording(
    path: Option<&Path>,
    clock: MonotonicClock,
) -> Result<Option<RecorderThread>, OperatorError> {
    let Some(p) = path else {
        return Ok(None);
    };
    let recorder = spawn_recorder(p, "operator", move || clock.elapsed().as_nanos() as u64)?;
    tracing::info!(path = %p.display(), "recording");
    Ok(Some(recorder))
}

/// The newest of each robot stream besides its state, as the subscriptions leave them for the
/// publisher, and whether the robot's liveliness token is present.
struct RobotNews {
    tuning: Arc<Mutex<Option<TuningReport>>>,
    /// The newest model report and when its update came (operator clock, s).
    model: Arc<Mutex<Option<(f64, ModelReport)>>>,
    tuner: Arc<Mutex<Option<TunerState>>>,
    robot_alive: Arc<AtomicBool>,
}

/// What the station declared on the session; dropping it undeclares each, in this order.
struct Declared {
    _state: Subscription,
    _tuning: Subscription,
    _model: Subscription,
    _tuner: Subscription,
    _alive: Subscription,
    _token: AliveToken,
}

/// Subscribes to the robot's streams (its state into `intake`), watches its liveliness and
/// declares the operator's.
fn subscribe_robot(
    session: &LinkSession,
    keys: &Keys,
    clock: MonotonicClock,
    intake: &Arc<Mutex<io::StateIntake>>,
) -> Result<(RobotNews, Declared), OperatorError> {
    let sub_intake = Arc::clone(intake);
    let state = session.subscribe(&keys.robot_state, move |decoded| {
        let now_s = clock.now_s();
        let now_ns = clock.elapsed().as_nanos() as u64;
        if let Ok(mut g) = sub_intake.lock() {
            g.on_payload(decoded, now_s, now_ns);
        }
    })?;
    let news = RobotNews {
        tuning: Arc::new(Mutex::new(None)),
        model: Arc::new(Mutex::new(None)),
        tuner: Arc::new(Mutex::new(None)),
        robot_alive: Arc::new(AtomicBool::new(false)),
    };
    let sub_tuning = Arc::clone(&news.tuning);
    let tuning = session.subscribe(&keys.robot_tuning, move |decoded| {
        if let Ok(Message::Tuning(t)) = decoded
            && let Ok(mut g) = sub_tuning.lock()
        {
            *g = Some(t);
        }
    })?;
    // The robot repeats the newest model report every second, and a repeat keeps the first
    // arrival's time.
    let sub_model = Arc::clone(&news.model);
    let model = session.subscribe(&keys.robot_model, move |decoded| {
        if let Ok(Message::Model(m)) = decoded
            && let Ok(mut g) = sub_model.lock()
        {
            let at_s = match g.as_ref() {
                Some((at_s, old)) if old.update == m.update && old.t_s == m.t_s => *at_s,
                _ => clock.now_s(),
            };
            *g = Some((at_s, m));
        }
    })?;
    let sub_tuner = Arc::clone(&news.tuner);
    let tuner = session.subscribe(&keys.robot_tuner, move |decoded| {
        if let Ok(Message::Tuner(t)) = decoded
            && let Ok(mut g) = sub_tuner.lock()
        {
            *g = Some(t);
        }
    })?;
    let alive = session.watch_alive(&keys.alive_robot, Arc::clone(&news.robot_alive))?;
    let token = session.declare_alive(&keys.alive_operator)?;
    let declared = Declared {
        _state: state,
        _tuning: tuning,
        _model: model,
        _tuner: tuner,
        _alive: alive,
        _token: token,
    };
    Ok((news, declared))
}

/// The UI's view before the first snapshot: the device, the stroke and the force limits.
fn initial_view(cfg: &OperatorConfig, device: &dyn HapticDevice, limits: &DeviceLimits) -> UiView {
    UiView {
        device_name: device.name().to_string(),
        stroke_m: cfg.mapping.stroke_max_m + cfg.mapping.stroke_min_m,
        force_limit_n: cfg.force.limit_n.min(limits.max_force_n),
        force_continuous_n: cfg.force.continuous_n,
        ..UiView::default()
    }
}

/// The loop's tick settings: the station's, the force limit no higher than the device's.
fn tick_config(cfg: &OperatorConfig, limits: &DeviceLimits, session_id: u64) -> OperatorTickConfig {
    OperatorTickConfig {
        period_s: cfg.period_ms * 1e-3,
        mapping: cfg.mapping,
        force: crate::force::ForceConfig {
            limit_n: cfg.force.limit_n.min(limits.max_force_n),
            ..cfg.force
        },
        passivity: cfg.passivity,
        session_id,
    }
}

/// Waits for the publisher until `deadline`; whether it finished.
fn join_publisher(io: JoinHandle<()>, deadline: Instant) -> bool {
    match join_until(io, deadline) {
        Joined::Done(()) => true,
        Joined::Panicked => {
            tracing::error!("the publisher thread panicked");
            false
        }
        Joined::TimedOut => {
            tracing::warn!("the publisher did not end in time: left to the exit");
            false
        }
    }
}

/// Closes the session by `deadline`, then undeclares what the station declared; if the
/// session did not close in time they are left to the exit.
fn close_session(session: &LinkSession, declared: Declared, deadline: Instant) {
    let left = deadline.saturating_duration_since(Instant::now());
    match session.close_within(left) {
        Ok(true) => drop(declared),
        Ok(false) => {
            tracing::warn!("the zenoh session did not close in time: left to the exit");
            // Undeclaring them would wait on the session that did not close.
            std::mem::forget(declared);
        }
        Err(e) => tracing::warn!("closing the zenoh session: {e}"),
    }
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
