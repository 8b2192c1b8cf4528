//! The teardown after the loop has ended control, and the station's summary.

use std::collections::BTreeMap;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use teleop_common::clock::{Clock, MonotonicClock};
use teleop_common::schema::RecordingHealth;
use teleop_common::schema::SCHEMA_VERSION;
use teleop_common::schema::robot::{LoopSummary, ReidentFigures, RobotSummary};
use teleop_common::shutdown::{Joined, join_until};

use super::background::Background;
use super::link::SessionParts;
use super::recording::Recording;
use crate::control::shutdown::{ShutdownFigures, ShutdownOutcome};
use crate::identify::online::OnlineConfig;
use crate::runtime::intake::CommandIntake;
use crate::runtime::io::IoReport;
use crate::runtime::msg::LoopCounters;
use crate::runtime::priority::hasten;
use crate::runtime::reident::ReidentStatus;
use crate::runtime::rt::LoopReport;
use crate::station::RobotConfig;
use crate::tuning::filtration::FiltrationCounts;

/// What the teardown gathered.
pub(super) struct Torn {
    pub(super) io: Option<IoReport>,
    pub(super) searches: Option<u64>,
    pub(super) rtt: Option<teleop_common::link::monitor::LinkStats>,
    pub(super) refused: u64,
    pub(super) decode_errors: u64,
    pub(super) recording: Option<RecordingHealth>,
    pub(super) closed: bool,
    pub(super) teardown_ms: f64,
    pub(super) tuner_on: bool,
    pub(super) cancelled: u64,
    pub(super) at_deadline: u64,
    pub(super) filtration: FiltrationCounts,
    pub(super) windows: teleop_common::schema::WindowCounts,
    pub(super) online: Option<OnlineConfig>,
    pub(super) reident_status: Arc<ReidentStatus>,
}

/// The teardown after the valve is centred: every wait ends by the exit deadline; what is
/// not done by then is left to the process exit.
#[allow(clippy::too_many_arguments)]
pub(super) fn teardown(
    cfg: &RobotConfig,
    centred_at: Instant,
    tuner_cancel: &AtomicBool,
    done: &AtomicBool,
    bg: Background,
    io_handle: JoinHandle<IoReport>,
    session: SessionParts,
    recorder: Recording,
    intake: &Mutex<CommandIntake>,
    clock: MonotonicClock,
) -> Torn {
    let teardown = Duration::from_secs_f64(cfg.shutdown.exit_ms * 1e-3 * TEARDOWN_SHARE);
    let deadline = centred_at + teardown;
    tuner_cancel.store(true, Ordering::Release);
    if let Some(h) = bg.tuner.as_ref() {
        hasten(h);
    }
    // The re-identification thread before the publisher ends, within a quarter of the
    // teardown: an update it was running then reports before the publisher's last drain.
    if let Some(h) = bg.reident {
        hasten(&h);
        joined("reident", join_until(h, centred_at + teardown / 4));
    }
    done.store(true, Ordering::Release);
    io_handle.thread().unpark();
    // The publisher first (it holds a recording sink and the last states to send), then
    // Zenoh and the recording; the tuner last: its search was cancelled and nothing it could
    // still produce is used, and at SCHED_IDLE on a busy machine it may not run at all.
    let io = joined("publisher", join_until(io_handle, deadline));
    let (rtt, refused, decode_errors) = match intake.lock() {
        Ok(g) => (
            Some(g.monitor.stats(clock.now_s())),
            g.refused,
            g.stats.errors(),
        ),
        Err(_) => (None, 0, 0),
    };
    let closed = close_session(session, deadline);
    let recording = recorder.as_ref().map(|(r, _)| RecordingHealth {
        failed: r.failed(),
        dropped: r.dropped(),
    });
    if let Some((sink, handle)) = recorder {
        teleop_common::telemetry::finish_recorder(sink, handle, deadline);
    }
    let tuner_on = bg.tuner.is_some();
    let searches = bg
        .tuner
        .and_then(|h| joined("tuner", join_until(h, deadline)));
    let t = &bg.tuner_status;
    Torn {
        io,
        searches,
        rtt,
        refused,
        decode_errors,
        recording,
        closed,
        teardown_ms: centred_at.elapsed().as_secs_f64() * 1e3,
        tuner_on,
        cancelled: t.cancelled.load(Ordering::Acquire),
        at_deadline: t.at_deadline.load(Ordering::Acquire),
        filtration: t.filtration_counts(),
        windows: t.window_counts(),
        online: bg.online,
        reident_status: Arc::clone(&bg.reident_status),
    }
}

/// Closes the Zenoh session by `deadline`; whether it closed. Its declarations are dropped
/// after a close, and forgotten otherwise (undeclaring them would wait on the session).
fn close_session(s: SessionParts, deadline: Instant) -> bool {
    let left = deadline.saturating_duration_since(Instant::now());
    let closed = match s.session.close_within(left) {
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
        drop(s.held);
    } else {
        std::mem::forget(s.held);
    }
    closed
}

/// The station's summary of a run of `run_s` seconds of wall time.
pub(super) fn summary(
    l: &LoopReport,
    t: &Torn,
    counters: &LoopCounters,
    run_s: f64,
) -> RobotSummary {
    RobotSummary {
        station: "robot".into(),
        schema_version: SCHEMA_VERSION,
        loop_: LoopSummary {
            ticks: l.ticks,
            overruns: l.overruns,
            late_p50_us: l.late_p50_us,
            late_p99_us: l.late_p99_us,
            late_max_us: l.late_max_us,
            realtime: l.realtime,
            memory_locked: l.memory_locked,
            stalls: l.stalls,
            longest_stall_ms: l.longest_stall_ms,
            by_search: l.by_search,
        },
        published: t.io.map(|r| r.published),
        publish_errors: t.io.map(|r| r.publish_errors),
        io_stalls: t.io.map(|r| r.stalls),
        io_longest_stall_ms: t.io.map(|r| r.longest_stall_s * 1e3),
        rtt_p50_us: t.rtt.map(|s| s.rtt_p50_us),
        rtt_p99_us: t.rtt.map(|s| s.rtt_p99_us),
        received: t.rtt.map(|s| s.received),
        lost: t.rtt.map(|s| s.lost),
        refused: t.refused,
        decode_errors: t.decode_errors,
        searches: t.searches,
        searches_cancelled: t.tuner_on.then_some(t.cancelled),
        searches_at_deadline: t.tuner_on.then_some(t.at_deadline),
        filtration: t.tuner_on.then(|| counts_by_name(&t.filtration)),
        windows: t.tuner_on.then_some(t.windows),
        reidentification: t.online.map(|_| {
            reident_figures(
                &t.reident_status,
                counters.reident_drops.load(Ordering::Acquire),
                run_s,
            )
        }),
        recording: t.recording,
        shutdown: l.shutdown,
        valve_centred: l.valve_centred,
        teardown_ms: t.teardown_ms,
        zenoh_closed: t.closed,
    }
}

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

/// What re-identification did over a run of `run_s` seconds of wall time.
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
pub(super) fn announce_shutdown(f: &ShutdownFigures, valve_centred: bool) {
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
