//! Assembles the robot station: Zenoh session, command intake, liveliness, publishers, the
//! loop, the publisher thread and the tuner thread; runs until told to stop.

use std::collections::BTreeMap;
use std::sync::atomic::{AtomicBool, AtomicU8, Ordering};
use std::sync::{Arc, Mutex, mpsc};
use std::time::{Duration, Instant};

use teleop_common::clock::{Clock, MonotonicClock};
use teleop_common::keys::Keys;
use teleop_common::link::monitor::LinkMonitor;
use teleop_common::link::session::{LinkError, LinkSession, SessionConfig};
use teleop_common::link::slot::latest_slot;
use teleop_common::msg::{Command, LinkState, ModelOutcome, ModelParam, ModelReport, ModelSource};
use teleop_common::schema::robot::{LoopSummary, ReidentFigures, RobotSummary};
use teleop_common::schema::{RecordingHealth, RobotEvent, SCHEMA_VERSION};
use teleop_common::shutdown::{Joined, StopCause, StopRequests, join_until};

use super::intake::{Authority, CommandIntake};
use super::io::{self, IoParts, Publishers};
use super::reident::{self, ReidentParts, ReidentStatus};
use super::rt::{self, LoopConfig, LoopCounters, LoopIo, LoopParts, LoopReport, link_to_u8};
use super::tuner::{self, TunerParts, TunerSettings, TunerStatus};
use crate::control::shutdown::{ShutdownFigures, ShutdownOutcome};
use crate::hydraulics::{HydraulicModel, HydraulicParams};
use crate::identify::online::{OnlineError, OnlineIdentifier};
use crate::identify::window::MeasurementWindow;
use crate::plant::Plant;
use crate::plant::observer::StateObserver;
use crate::station::RobotConfig;
use crate::tuning::config::TunerConfig;
use crate::tuning::filtration::FiltrationCounts;
use crate::tuning::shadow::Shadow;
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
    /// The recording could not be started.
    #[error("recording: {0}")]
    Record(#[from] teleop_common::telemetry::RecordError),
    /// Online re-identification could not start (settings, or the shadow's plant file lacks
    /// the ranges it needs).
    #[error("re-identification: {0}")]
    Reident(#[from] OnlineError),
}

/// What a run produced.
#[derive(Debug, Clone, Copy)]
pub struct RobotRunReport {
    /// The loop's figures, with how control ended.
    pub loop_report: LoopReport,
    /// The publisher's figures (None: it did not end in time).
    pub io: Option<io::IoReport>,
    /// Searches the tuner finished (None: it did not end in time).
    pub searches: Option<u64>,
    /// From the valve centred to the end of the teardown (threads, Zenoh, recording) \[ms\].
    pub teardown_ms: f64,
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
    /// Ask to stop after this long \[s\].
    pub duration_s: Option<f64>,
    /// The station's stop requests (signals; the loop adds its run time's end, threads their
    /// panics).
    pub requests: StopRequests,
    /// Record the station's streams and events into this MCAP file.
    pub record: Option<std::path::PathBuf>,
    /// Where `nominal` (the shadow's parameters) came from.
    pub shadow_source: ModelSource,
    /// An emulated rig's true parameters over the run, for the recording only (the shadow
    /// never sees them).
    pub rig_truth: Option<teleop_common::schema::robot::RigTruth>,
}

/// Runs the station to the end.
pub fn run(r: RobotRun) -> Result<RobotRunReport, StationError> {
    let cfg = &r.config;
    let keys = Keys::new(&cfg.rig)?;
    let clock = MonotonicClock::new();
    let started = Instant::now();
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
    if let (Some((sink, _)), Some(truth)) = (recorder.as_ref(), r.rig_truth.as_ref()) {
        // Into the recording only: the event stream on stdout stays one short line per event.
        match serde_json::to_value(RobotEvent::RigTruth(truth.clone())) {
            Ok(value) => sink.send(teleop_common::telemetry::RecItem::Json {
                topic: teleop_common::telemetry::topics::ROBOT_EVENTS,
                t_ns: clock.elapsed().as_nanos() as u64,
                value,
            }),
            Err(e) => tracing::warn!("the rig's truth not recorded: {e}"),
        }
    }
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
    let cmd_sub = session.subscribe(&keys.operator_cmd, move |decoded| {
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
    let alive_sub = session.watch_alive(&keys.alive_operator, Arc::clone(&peer_alive))?;
    let token = session.declare_alive(&keys.alive_robot)?;
    let publishers = Publishers {
        state: session.control_publisher(&keys.robot_state)?,
        link: session.report_publisher(&keys.robot_link)?,
        event: session.report_publisher(&keys.robot_event)?,
        tuning: session.report_publisher(&keys.robot_tuning)?,
        model: session.report_publisher(&keys.robot_model)?,
        tuner: session.report_publisher(&keys.robot_tuner)?,
    };

    // Queues.
    let (state_tx, state_rx) = rtrb::RingBuffer::new(4096);
    let link_state = Arc::new(AtomicU8::new(link_to_u8(LinkState::Lost)));
    let counters = Arc::new(LoopCounters::default());
    let loop_counters = Arc::clone(&counters);
    let done = Arc::new(AtomicBool::new(false));
    let switch = IntelligentSwitch::new(r.search.switch);
    let tuner_cancel = Arc::new(AtomicBool::new(false));
    let tuner_status = Arc::new(TunerStatus::default());

    // Tuner.
    let tuner_on = cfg.tuner.enabled;
    let (tuner_tx, tuner_rx) = rtrb::RingBuffer::new(16_384);
    let (switch_tx, switch_rx) = rtrb::RingBuffer::new(16);
    let (rep_tx, rep_rx) = mpsc::channel();
    let period_s = cfg.loop_.period_ms * 1e-3;
    let online = cfg.tuner.online().filter(|_| tuner_on);
    let reident_status = Arc::new(ReidentStatus::default());
    let (model_tx, model_rx) = mpsc::channel();
    let (reident_tx, reident_rx) = rtrb::RingBuffer::new(16_384);
    // What the publisher sends until the first update (and throughout without one).
    let mut model_start = ModelReport {
        t_s: 0.0,
        update: 0,
        version: 0,
        outcome: ModelOutcome::Fixed,
        source: r.shadow_source,
        reidentifying: online.is_some(),
        window_s: 0.0,
        busy_ms: 0.0,
        params: Vec::new(),
    };
    let (reident_swaps, reident_handle, reident_tx) = match online {
        Some(oc) => {
            let identifier = OnlineIdentifier::new(oc, &r.nominal, None)?;
            model_start.params = identifier
                .keys()
                .iter()
                .filter_map(|k| {
                    let v = r.nominal.get(k)?;
                    Some(ModelParam {
                        key: k.clone(),
                        value: v,
                        q025: v,
                        q975: v,
                        shadow: v,
                    })
                })
                .collect();
            model_start.window_s = oc.window_s;
            let (swap_tx, swap_rx) = mpsc::channel();
            let window_ticks = (oc.window_s / period_s).round() as usize;
            let handle = reident::spawn(ReidentParts {
                identifier,
                rx: reident_rx,
                observer: StateObserver::new(HydraulicModel::new(r.nominal.clone())),
                window: MeasurementWindow::new(window_ticks, period_s),
                window_ticks,
                segment_ticks: (oc.segment_s / period_s).round() as usize,
                pt_pa: r.nominal.supply.pt_pa,
                source: r.shadow_source,
                last_params: model_start.params.clone(),
                swaps: swap_tx,
                reports: model_tx,
                busy_frac: cfg.tuner.busy_frac,
                stop: Arc::clone(&tuner_cancel),
                status: Arc::clone(&reident_status),
                requests: r.requests.clone(),
            })
            .map_err(|e| StationError::Thread("reident", e))?;
            tracing::info!(
                window_s = oc.window_s,
                forgetting = oc.forgetting,
                "online re-identification of the shadow on"
            );
            (Some(swap_rx), Some(handle), Some(reident_tx))
        }
        None => {
            drop(model_tx);
            (None, None, None)
        }
    };
    // Whatever ends this function from here on, the re-identification thread is told to stop
    // (a thread that failed to start below returns early).
    let _cancel_on_return = CancelOnDrop(Arc::clone(&tuner_cancel));
    let tuner_handle = if tuner_on {
        let algo = cfg.tuner.algo.search().map(|a| r.search.algo_params(a));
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
                onset_ticks: (cfg.tuner.onset_window_s / (cfg.loop_.period_ms * 1e-3)).round()
                    as usize,
                budget_evals: cfg.tuner.budget,
                pace: cfg.tuner.pace,
                bounds: r.search.bounds,
                threads: cfg.tuner.threads,
                busy_frac: cfg.tuner.busy_frac,
                seed: cfg.tuner.seed,
                dt_s: cfg.loop_.period_ms * 1e-3,
            },
            stop: Arc::clone(&tuner_cancel),
            status: Arc::clone(&tuner_status),
            requests: r.requests.clone(),
            swaps: reident_swaps,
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
        model_rx: reident_handle.is_some().then_some(model_rx),
        model_start: tuner_on.then_some(model_start),
        link_state: Arc::clone(&link_state),
        counters: Arc::clone(&counters),
        clock,
        done: Arc::clone(&done),
        status_period_s: cfg.status_period_s,
        period_s: cfg.loop_.period_ms * 1e-3,
        rec: recorder.as_ref().map(|(s, _)| s.clone()),
        tuner_status: tuner_on.then(|| Arc::clone(&tuner_status)),
        requests: r.requests.clone(),
    })
    .map_err(|e| StationError::Thread("publisher", e))?;

    let loop_handle = rt::spawn(
        LoopConfig {
            period_s: cfg.loop_.period_ms * 1e-3,
            rt_priority: (cfg.loop_.rt_priority > 0).then_some(cfg.loop_.rt_priority),
            duration_s: r.duration_s,
            shutdown: cfg.shutdown,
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
            reident_tx,
            switch_rx: tuner_on.then_some(switch_rx),
            requests: r.requests.clone(),
            tuner_cancel: Arc::clone(&tuner_cancel),
            tuner_status: tuner_on.then(|| Arc::clone(&tuner_status)),
            wake: Some(io_handle.thread().clone()),
            counters,
        },
        memory_locked,
    )
    .map_err(|e| StationError::Thread("loop", e))?;

    // Control ends only through the loop's own end (valve centred), or its panic (the
    // loop's parts centre the valve as they drop).
    let loop_report = loop_handle.join().map_err(|_| {
        r.requests.request(StopCause::ThreadPanicked);
        StationError::Panicked("loop")
    })?;
    let centred_at = Instant::now();
    let fig = loop_report.shutdown;
    announce_shutdown(&fig, loop_report.valve_centred);
    io::emit_rec(
        recorder.as_ref().map(|(s, _)| s),
        &clock,
        &RobotEvent::Shutdown {
            figures: fig,
            valve_centred: loop_report.valve_centred,
        },
    );

    // The teardown: every wait ends by the exit deadline; what is not done by then is left
    // to the process exit.
    let teardown = Duration::from_secs_f64(cfg.shutdown.exit_ms * 1e-3 * TEARDOWN_SHARE);
    let deadline = centred_at + teardown;
    tuner_cancel.store(true, Ordering::Release);
    if let Some(h) = tuner_handle.as_ref() {
        tuner::hasten(h);
    }
    // The re-identification thread before the publisher ends, within a quarter of the
    // teardown: an update it was running then reports before the publisher's last drain.
    if let Some(h) = reident_handle {
        tuner::hasten(&h);
        joined("reident", join_until(h, centred_at + teardown / 4));
    }
    done.store(true, Ordering::Release);
    io_handle.thread().unpark();
    // The publisher first (it holds a recording sink and the last states to send), then
    // Zenoh and the recording; the tuner last: its search was cancelled and nothing it could
    // still produce is used, and at SCHED_IDLE on a busy machine it may not run at all.
    let io_report = joined("publisher", join_until(io_handle, deadline));
    let (rtt, refused, decode_errors) = match intake.lock() {
        Ok(g) => (
            Some(g.monitor.stats(clock.now_s())),
            g.refused,
            g.stats.errors(),
        ),
        Err(_) => (None, 0, 0),
    };
    let left = deadline.saturating_duration_since(Instant::now());
    let closed = match session.close_within(left) {
        Ok(true) => true,
        Ok(false) => {
            tracing::warn!("the zenoh session did not close in time: left to the exit");
            false
        }
        Err(e) => {
            tracing::warn!("closing the zenoh session: {e}");
            false
        }
    };
    if closed {
        drop((cmd_sub, alive_sub, token));
    } else {
        // Undeclaring them would wait on the session that did not close.
        std::mem::forget((cmd_sub, alive_sub, token));
    }
    let recording = recorder.as_ref().map(|(r, _)| RecordingHealth {
        failed: r.failed(),
        dropped: r.dropped(),
    });
    if let Some((sink, handle)) = recorder {
        teleop_common::telemetry::finish_recorder(sink, handle, deadline);
    }
    let searches = tuner_handle.and_then(|h| joined("tuner", join_until(h, deadline)));
    let teardown_ms = centred_at.elapsed().as_secs_f64() * 1e3;
    let run_s = started.elapsed().as_secs_f64();
    let summary = RobotEvent::Summary(Box::new(RobotSummary {
        station: "robot".into(),
        schema_version: SCHEMA_VERSION,
        loop_: LoopSummary {
            ticks: loop_report.ticks,
            overruns: loop_report.overruns,
            late_p50_us: loop_report.late_p50_us,
            late_p99_us: loop_report.late_p99_us,
            late_max_us: loop_report.late_max_us,
            realtime: loop_report.realtime,
            memory_locked: loop_report.memory_locked,
            stalls: loop_report.stalls,
            longest_stall_ms: loop_report.longest_stall_ms,
            by_search: loop_report.by_search,
        },
        published: io_report.map(|r| r.published),
        publish_errors: io_report.map(|r| r.publish_errors),
        io_stalls: io_report.map(|r| r.stalls),
        io_longest_stall_ms: io_report.map(|r| r.longest_stall_s * 1e3),
        rtt_p50_us: rtt.map(|s| s.rtt_p50_us),
        rtt_p99_us: rtt.map(|s| s.rtt_p99_us),
        received: rtt.map(|s| s.received),
        lost: rtt.map(|s| s.lost),
        refused,
        decode_errors,
        searches,
        searches_cancelled: tuner_on.then(|| tuner_status.cancelled.load(Ordering::Acquire)),
        searches_at_deadline: tuner_on.then(|| tuner_status.at_deadline.load(Ordering::Acquire)),
        filtration: tuner_on.then(|| counts_by_name(&tuner_status.filtration_counts())),
        windows: tuner_on.then(|| tuner_status.window_counts()),
        reidentification: online.map(|_| {
            reident_figures(
                &reident_status,
                loop_counters.reident_drops.load(Ordering::Acquire),
                run_s,
            )
        }),
        recording,
        shutdown: fig,
        valve_centred: loop_report.valve_centred,
        teardown_ms,
        zenoh_closed: closed,
    }));
    // The summary goes to stdout only (the recording is finished by now).
    match serde_json::to_value(&summary) {
        Ok(v) => io::emit(&v),
        Err(e) => tracing::warn!("summary not written: {e}"),
    }
    Ok(RobotRunReport {
        loop_report,
        io: io_report,
        searches,
        teardown_ms,
    })
}

/// Sets its flag when dropped.
struct CancelOnDrop(Arc<AtomicBool>);

impl Drop for CancelOnDrop {
    fn drop(&mut self) {
        self.0.store(true, Ordering::Release);
    }
}

/// What re-identification did over a run of `run_s` seconds of wall time.
/// The filtration's counts by name, as the summary carries them.
fn counts_by_name(c: &FiltrationCounts) -> BTreeMap<String, u64> {
    [
        ("diverged", c.diverged),
        ("saturated", c.saturated),
        ("overshoot", c.overshoot),
        ("out_of_stroke", c.out_of_stroke),
        ("low_margin", c.low_margin),
        ("cut_short", c.cut_short),
        ("not_better", c.not_better),
        ("improvements", c.improvements),
    ]
    .into_iter()
    .map(|(k, v)| (k.to_owned(), v))
    .collect()
}

fn reident_figures(s: &ReidentStatus, queue_drops: u64, run_s: f64) -> ReidentFigures {
    let busy_ms = s.busy_us.load(Ordering::Acquire) as f64 * 1e-3;
    ReidentFigures {
        updates: s.updates.load(Ordering::Acquire),
        swaps: s.swaps.load(Ordering::Acquire),
        skipped: s.skipped.load(Ordering::Acquire),
        dropped: s.dropped.load(Ordering::Acquire),
        queue_drops,
        busy_ms,
        longest_ms: s.longest_us.load(Ordering::Acquire) as f64 * 1e-3,
        busy_frac: if run_s > 0.0 {
            busy_ms * 1e-3 / run_s
        } else {
            0.0
        },
    }
}

/// The share of `shutdown.exit_ms` the teardown's waits may take; the rest is the process's
/// own exit.
const TEARDOWN_SHARE: f64 = 0.8;

/// A thread's value if it ended in time, with a log line if not.
fn joined<T>(name: &str, j: Joined<T>) -> Option<T> {
    match j {
        Joined::Done(v) => Some(v),
        Joined::Panicked => {
            tracing::error!(thread = name, "the thread panicked");
            None
        }
        Joined::TimedOut => {
            tracing::warn!(
                thread = name,
                "the thread did not end in time: left to the exit"
            );
            None
        }
    }
}

/// Says how control ended, in the log.
fn announce_shutdown(f: &ShutdownFigures, valve_centred: bool) {
    let valve = if valve_centred {
        "valve centred"
    } else {
        "CENTRING THE VALVE FAILED"
    };
    match f.outcome {
        ShutdownOutcome::Controlled => tracing::info!(
            cause = %f.cause,
            from = ?f.state_at_request,
            v_at_request_mps = f.v_at_request_mps,
            standstill_ms = f.standstill_ms,
            stop_ms = f.stop_ms,
            "controlled stop for shutdown (ShutdownStop): piston at standstill, {valve}"
        ),
        ShutdownOutcome::Forced => tracing::warn!(
            cause = %f.cause,
            requests = f.requests,
            stop_ms = f.stop_ms,
            "second stop request during the shutdown stop: {valve} at once"
        ),
        ShutdownOutcome::Faulted => tracing::warn!(
            cause = %f.cause,
            "shutdown while Faulted: the valve was centred by the fault stop; {valve}"
        ),
        ShutdownOutcome::NoStandstill => tracing::error!(
            cause = %f.cause,
            stop_ms = f.stop_ms,
            "no standstill within the shutdown bound: {valve} anyway"
        ),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_summary_names_every_filtration_count() {
        let c = FiltrationCounts {
            diverged: 1,
            saturated: 2,
            overshoot: 3,
            out_of_stroke: 4,
            low_margin: 5,
            cut_short: 6,
            not_better: 7,
            improvements: 8,
        };
        let m = counts_by_name(&c);
        assert_eq!(m.len(), 8);
        let rejected: u64 = [
            "diverged",
            "saturated",
            "overshoot",
            "out_of_stroke",
            "low_margin",
        ]
        .iter()
        .map(|k| m[*k])
        .sum();
        assert_eq!(rejected, c.rejected());
        assert_eq!(
            (m["cut_short"], m["not_better"], m["improvements"]),
            (6, 7, 8)
        );
    }
}
