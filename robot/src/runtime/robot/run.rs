//! The station's run, step by step.

use std::sync::Arc;
use std::sync::atomic::{AtomicBool, AtomicU8};
use std::time::Instant;

use teleop_common::clock::MonotonicClock;
use teleop_common::keys::Keys;
use teleop_common::msg::LinkState;
use teleop_common::schema::RobotEvent;
use teleop_common::shutdown::{StopCause, StopRequests};

use super::background::Background;
use super::link::StationLink;
use super::parts::{RobotRun, RobotRunReport, StationError};
use super::recording::start_recording;
use super::teardown::{announce_shutdown, summary, teardown};
use crate::runtime::io::{self, IoParts};
use crate::runtime::msg::{LoopCounters, link_to_u8};
use crate::runtime::rt::{self, LoopConfig, LoopIo, LoopParts};
use crate::station::RobotConfig;
use crate::tuning::switch::IntelligentSwitch;

/// Runs the station to the end.
pub fn run(r: RobotRun) -> Result<RobotRunReport, StationError> {
    let cfg = &r.config;
    let keys = Keys::new(&cfg.rig)?;
    let clock = MonotonicClock::new();
    let started = Instant::now();
    let memory_locked = lock_memory(cfg.loop_.lock_memory);
    let recorder = start_recording(&r, clock)?;
    let link = StationLink::open(&r, &keys, clock)?;
    let counters = Arc::new(LoopCounters::default());
    let tuner_cancel = Arc::new(AtomicBool::new(false));
    let mut bg = Background::start(&r, &tuner_cancel, &counters)?;
    let (state_tx, state_rx) = rtrb::RingBuffer::new(4096);
    let link_state = Arc::new(AtomicU8::new(link_to_u8(LinkState::Lost)));
    let done = Arc::new(AtomicBool::new(false));
    let period_s = cfg.loop_.period_ms * 1e-3;
    let io_handle = io::spawn(IoParts {
        publishers: link.publishers()?,
        intake: Arc::clone(&link.intake),
        intake_events: link.events,
        state_rx,
        fanout: bg.fanout.take().ok_or(StationError::Thread(
            "publisher",
            std::io::Error::other("the fan-out was taken twice"),
        ))?,
        tuning_rx: bg.tuning_rx.take(),
        model_rx: bg.model_rx.take(),
        model_start: bg.model_start.take(),
        link_state: Arc::clone(&link_state),
        counters: Arc::clone(&counters),
        clock,
        done: Arc::clone(&done),
        status_period_s: cfg.status_period_s,
        period_s,
        rec: recorder.as_ref().map(|(s, _)| s.clone()),
        tuner_status: bg.tuner.is_some().then(|| Arc::clone(&bg.tuner_status)),
        requests: r.requests.clone(),
    })
    .map_err(|e| StationError::Thread("publisher", e))?;
    let loop_handle = rt::spawn(
        loop_config(cfg, r.duration_s, period_s),
        LoopParts {
            plant: r.plant,
            safety: cfg.safety,
            pid: cfg.pid,
            switch: IntelligentSwitch::new(r.search.switch),
            clock,
            damping: cfg.damping,
            stop_servo: cfg.stop_servo,
            areas_m2: (r.nominal.cylinder.a1_m2, r.nominal.cylinder.a2_m2),
        },
        LoopIo {
            cmd: link.slot,
            link_state,
            peer_alive: Arc::clone(&link.peer_alive),
            state_tx,
            switch_rx: bg.switch_rx.take(),
            requests: r.requests.clone(),
            tuner_cancel: Arc::clone(&tuner_cancel),
            tuner_status: bg.tuner.is_some().then(|| Arc::clone(&bg.tuner_status)),
            wake: Some(io_handle.thread().clone()),
            counters: Arc::clone(&counters),
        },
        memory_locked,
    )
    .map_err(|e| StationError::Thread("loop", e))?;

    // Control ends only through the loop's own end (valve centred), or its panic (the
    // loop's parts centre the valve as they drop).
    let loop_report = loop_handle.join().map_err(|_| loop_panicked(&r.requests))?;
    let centred_at = Instant::now();
    announce_shutdown(&loop_report.shutdown, loop_report.valve_centred);
    io::emit_rec(
        recorder.as_ref().map(|(s, _)| s),
        &clock,
        &RobotEvent::Shutdown {
            figures: loop_report.shutdown,
            valve_centred: loop_report.valve_centred,
        },
    );
    // After the end of control: every wait below ends by the exit deadline.
    let torn = teardown(
        cfg,
        centred_at,
        &tuner_cancel,
        &done,
        bg,
        io_handle,
        link.session_parts,
        recorder,
        &link.intake,
        clock,
    );
    let summary = summary(
        &loop_report,
        &torn,
        &counters,
        started.elapsed().as_secs_f64(),
    );
    emit_summary(summary);
    Ok(RobotRunReport {
        loop_report,
        io: torn.io,
        searches: torn.searches,
        teardown_ms: torn.teardown_ms,
    })
}

/// Locks the process's memory when asked; whether it is locked (a refusal is logged).
fn lock_memory(asked: bool) -> bool {
    let locked = asked && rt::lock_memory();
    if asked && !locked {
        tracing::warn!(
            "mlockall refused (needs CAP_IPC_LOCK or a memlock limit): the loop may page-fault"
        );
    }
    locked
}

/// The summary, to stdout only (the recording is finished by now).
fn emit_summary(summary: teleop_common::schema::robot::RobotSummary) {
    match serde_json::to_value(RobotEvent::Summary(Box::new(summary))) {
        Ok(v) => io::emit(&v),
        Err(e) => tracing::warn!("summary not written: {e}"),
    }
}

/// The loop's timing and shutdown settings from the station's.
fn loop_config(cfg: &RobotConfig, duration_s: Option<f64>, period_s: f64) -> LoopConfig {
    LoopConfig {
        period_s,
        rt_priority: (cfg.loop_.rt_priority > 0).then_some(cfg.loop_.rt_priority),
        duration_s,
        shutdown: cfg.shutdown,
    }
}

/// The loop thread panicked (its parts centred the valve as they dropped): the station is
/// asked to stop.
fn loop_panicked(requests: &StopRequests) -> StationError {
    requests.request(StopCause::ThreadPanicked);
    StationError::Panicked("loop")
}
