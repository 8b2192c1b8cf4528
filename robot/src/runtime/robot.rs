//! Assembles the robot station: Zenoh session, command intake, liveliness, publishers, the
//! loop, the publisher thread and the tuner thread; runs until told to stop.

use std::sync::atomic::{AtomicBool, AtomicU8, Ordering};
use std::sync::{Arc, Mutex, mpsc};

use serde_json::json;
use teleop_common::clock::{Clock, MonotonicClock};
use teleop_common::keys::Keys;
use teleop_common::link::monitor::LinkMonitor;
use teleop_common::link::session::{LinkError, LinkSession, SessionConfig};
use teleop_common::link::slot::latest_slot;
use teleop_common::msg::{Command, LinkState};

use super::intake::{Authority, CommandIntake};
use super::io::{self, IoParts, Publishers};
use super::rt::{self, LoopConfig, LoopCounters, LoopIo, LoopParts, LoopReport, link_to_u8};
use super::tuner::{self, TunerParts, TunerSettings};
use crate::hydraulics::{HydraulicModel, HydraulicParams};
use crate::plant::Plant;
use crate::station::RobotConfig;
use crate::tuning::config::TunerConfig;
use crate::tuning::optim::Algo;
use crate::tuning::shadow::{Shadow, StateObserver};
use crate::tuning::switch::IntelligentSwitch;

/// Why the station could not run.
#[derive(Debug, thiserror::Error)]
pub enum StationError {
    /// Zenoh.
    #[error(transparent)]
    Link(#[from] LinkError),
    /// Bad rig name.
    #[error("rig name: {0}")]
    Keys(#[from] teleop_common::keys::KeyError),
    /// A thread could not be started.
    #[error("starting the {0} thread: {1}")]
    Thread(&'static str, std::io::Error),
    /// A thread panicked.
    #[error("the {0} thread panicked")]
    Panicked(&'static str),
    /// Bad tuner settings.
    #[error("tuner: {0}")]
    Tuner(String),
    /// The recording could not be started.
    #[error("recording: {0}")]
    Record(#[from] teleop_common::telemetry::RecordError),
}

/// What a run produced.
#[derive(Debug, Clone, Copy)]
pub struct RobotSummary {
    /// The loop's figures.
    pub loop_report: LoopReport,
    /// The publisher's figures.
    pub io: io::IoReport,
    /// Searches the tuner ran.
    pub searches: u64,
}

/// Everything the station needs.
#[derive(Debug)]
pub struct RobotRun {
    /// Station settings.
    pub config: RobotConfig,
    /// Zenoh.
    pub session: SessionConfig,
    /// Tuner search settings.
    pub search: TunerConfig,
    /// Nominal plant parameters (the shadow's model).
    pub nominal: HydraulicParams,
    /// The plant to drive.
    pub plant: Box<dyn Plant + Send>,
    /// Stop after this long [s].
    pub duration_s: Option<f64>,
    /// Set (e.g. by a signal) to stop.
    pub stop: Arc<AtomicBool>,
    /// Record the station's streams and events into this MCAP file.
    pub record: Option<std::path::PathBuf>,
}

/// Runs the station to the end.
pub fn run(r: RobotRun) -> Result<RobotSummary, StationError> {
    let cfg = &r.config;
    let keys = Keys::new(&cfg.rig)?;
    let clock = MonotonicClock::new();
    let memory_locked = cfg.loop_.lock_memory && rt::lock_memory();
    if cfg.loop_.lock_memory && !memory_locked {
        tracing::warn!(
            "mlockall refused (needs CAP_IPC_LOCK or a memlock limit): the loop may page-fault"
        );
    }

    let recorder = match &r.record {
        Some(p) => {
            let (sink, handle) = teleop_common::telemetry::spawn_recorder(p, "robot", move || {
                clock.elapsed().as_nanos() as u64
            })?;
            tracing::info!(path = %p.display(), "recording");
            Some((sink, handle))
        }
        None => None,
    };
    let session = LinkSession::open(&r.session)?;
    tracing::info!(zid = %session.id(), rig = %cfg.rig, "robot station: zenoh session open");

    // Command intake on Zenoh's receive thread.
    let (slot_w, slot_r) = latest_slot::<Command>();
    let intake = Arc::new(Mutex::new(CommandIntake::new(
        slot_w,
        // The publisher thread reports its own stalls to the monitor (the same discount as
        // the loop's command watchdog): a frozen process is not a lost link.
        LinkMonitor::new(cfg.monitor).with_stall_discount_ms(cfg.safety.stall_discount_max_ms),
        Authority::new(cfg.authority_timeout_s),
    )));
    let (ev_tx, ev_rx) = mpsc::channel();
    let sub_intake = Arc::clone(&intake);
    let _cmd_sub = session.subscribe(&keys.operator_cmd, move |decoded| {
        let now_s = clock.now_s();
        let now_ns = clock.elapsed().as_nanos() as u64;
        let ev = match sub_intake.lock() {
            Ok(mut g) => g.on_payload(decoded, now_s, now_ns),
            Err(_) => None,
        };
        if let Some(ev) = ev {
            let _ = ev_tx.send(ev);
        }
    })?;
    let peer_alive = Arc::new(AtomicBool::new(false));
    let _alive_sub = session.watch_alive(&keys.alive_operator, Arc::clone(&peer_alive))?;
    let _token = session.declare_alive(&keys.alive_robot)?;
    let publishers = Publishers {
        state: session.control_publisher(&keys.robot_state)?,
        link: session.report_publisher(&keys.robot_link)?,
        event: session.report_publisher(&keys.robot_event)?,
        tuning: session.report_publisher(&keys.robot_tuning)?,
    };

    // Queues.
    let (state_tx, state_rx) = rtrb::RingBuffer::new(4096);
    let link_state = Arc::new(AtomicU8::new(link_to_u8(LinkState::Lost)));
    let counters = Arc::new(LoopCounters::default());
    let done = Arc::new(AtomicBool::new(false));
    let switch = IntelligentSwitch::new(r.search.switch);

    // Tuner.
    let tuner_on = cfg.tuner.enabled;
    let (tuner_tx, tuner_rx) = rtrb::RingBuffer::new(16_384);
    let (switch_tx, switch_rx) = rtrb::RingBuffer::new(16);
    let (rep_tx, rep_rx) = mpsc::channel();
    let tuner_handle = if tuner_on {
        let algo = match cfg.tuner.algo.as_str() {
            "none" => None,
            name => Some(
                r.search.algo_params(
                    name.parse::<Algo>()
                        .map_err(|e| StationError::Tuner(e.to_string()))?,
                ),
            ),
        };
        let nominal = HydraulicModel::new(r.nominal.clone());
        let parts = TunerParts {
            rx: tuner_rx,
            switch_tx,
            reports: rep_tx,
            switch: switch.clone(),
            shadow: Shadow::new(nominal.clone(), r.search.filtration),
            observer: StateObserver::new(nominal),
            settings: TunerSettings {
                algo,
                window_ticks: (cfg.tuner.window_s / (cfg.loop_.period_ms * 1e-3)).round() as usize,
                budget_evals: cfg.tuner.budget,
                bounds: r.search.bounds,
                threads: cfg.tuner.threads,
                busy_frac: cfg.tuner.busy_frac,
                seed: cfg.tuner.seed,
                dt_s: cfg.loop_.period_ms * 1e-3,
            },
            stop: Arc::clone(&done),
        };
        Some(tuner::spawn(parts).map_err(|e| StationError::Thread("tuner", e))?)
    } else {
        None
    };

    let io_handle = io::spawn(IoParts {
        publishers,
        intake: Arc::clone(&intake),
        intake_events: ev_rx,
        state_rx,
        tuning_rx: tuner_on.then_some(rep_rx),
        link_state: Arc::clone(&link_state),
        counters: Arc::clone(&counters),
        clock,
        done: Arc::clone(&done),
        status_period_s: cfg.status_period_s,
        rec: recorder.as_ref().map(|(s, _)| s.clone()),
    })
    .map_err(|e| StationError::Thread("publisher", e))?;

    let loop_handle = rt::spawn(
        LoopConfig {
            period_s: cfg.loop_.period_ms * 1e-3,
            rt_priority: (cfg.loop_.rt_priority > 0).then_some(cfg.loop_.rt_priority),
            duration_s: r.duration_s,
        },
        LoopParts {
            plant: r.plant,
            safety: cfg.safety,
            pid: cfg.pid,
            switch,
            clock,
            damping: cfg.damping,
            stop_servo: cfg.stop_servo,
            areas_m2: (r.nominal.cylinder.a1_m2, r.nominal.cylinder.a2_m2),
        },
        LoopIo {
            cmd: slot_r,
            link_state,
            peer_alive,
            state_tx,
            tuner_tx: tuner_on.then_some(tuner_tx),
            switch_rx: tuner_on.then_some(switch_rx),
            stop: Arc::clone(&r.stop),
            wake: Some(io_handle.thread().clone()),
            counters,
        },
        memory_locked,
    )
    .map_err(|e| StationError::Thread("loop", e))?;

    let loop_report = loop_handle
        .join()
        .map_err(|_| StationError::Panicked("loop"))?;
    done.store(true, Ordering::Release);
    io_handle.thread().unpark();
    let io_report = io_handle
        .join()
        .map_err(|_| StationError::Panicked("publisher"))?;
    let searches = match tuner_handle {
        Some(h) => h.join().map_err(|_| StationError::Panicked("tuner"))?,
        None => 0,
    };
    let (rtt, refused, decode_errors) = match intake.lock() {
        Ok(g) => (
            Some(g.monitor.stats(clock.now_s())),
            g.refused,
            g.stats.errors(),
        ),
        Err(_) => (None, 0, 0),
    };
    let mut out = std::io::stdout().lock();
    let _ = std::io::Write::write_all(
        &mut out,
        format!(
            "{}\n",
            json!({
                "event": "summary", "station": "robot",
                "loop": {"ticks": loop_report.ticks, "overruns": loop_report.overruns, "jitter_p50_us": loop_report.jitter_p50_us,
                         "jitter_p99_us": loop_report.jitter_p99_us, "jitter_max_us": loop_report.jitter_max_us,
                         "realtime": loop_report.realtime, "memory_locked": loop_report.memory_locked,
                         "stalls": loop_report.stalls, "longest_stall_ms": loop_report.longest_stall_ms},
                "published": io_report.published, "publish_errors": io_report.publish_errors,
                "io_stalls": io_report.stalls, "io_longest_stall_ms": io_report.longest_stall_s * 1e3,
                "rtt_p50_us": rtt.map(|s| s.rtt_p50_us), "rtt_p99_us": rtt.map(|s| s.rtt_p99_us),
                "received": rtt.map(|s| s.received), "lost": rtt.map(|s| s.lost),
                "refused": refused, "decode_errors": decode_errors, "searches": searches,
                "recording": recorder.as_ref().map(|(r, _)| json!({"failed": r.failed(), "dropped": r.dropped()})),
            })
        )
        .as_bytes(),
    );
    drop(out);
    if let Err(e) = session.close() {
        tracing::warn!("closing the zenoh session: {e}");
    }
    if let Some((sink, handle)) = recorder {
        teleop_common::telemetry::finish_recorder(sink, handle);
    }
    Ok(RobotSummary {
        loop_report,
        io: io_report,
        searches,
    })
}
