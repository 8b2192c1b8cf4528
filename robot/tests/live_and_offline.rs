#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)] // a test: failing loudly is the point
//! One core, two drivers: the sample stream of an offline `tune` run, fed to the live tuner
//! thread (`runtime::tuner::spawn`, wall time, queues) gives the record stream the offline
//! driver produced from it, record by record and field by field: the same windows cut, the
//! same restarts and skips, the same searches (candidate, shadow ISE, evaluations, counts,
//! convergence), the same decisions at the same times.
//!
//! The live thread decides on a window once the samples that came during its search are in;
//! offline, the search takes no time. The test gives the thread each window's samples up to
//! the window's end and waits (with a timeout) for the thread's record of that window before
//! it sends more, which is the offline timing: any difference in the records is then a
//! difference in the rules, never in the timing.

use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::mpsc;
use std::time::{Duration, Instant};

use teleop_common::shutdown::{Joined, StopRequests, join_until};
use teleop_robot::control::TICK_S;
use teleop_robot::plant::Scenario;
use teleop_robot::runtime::ThreadedRunner;
use teleop_robot::runtime::status::TunerStatus;
use teleop_robot::runtime::tuner::{LiveSettings, TunerParts, spawn};
use teleop_robot::tuning::core::TunerRecord;
use teleop_robot::tuning::offline::{self, TuneConfig, TuneReport};

/// How long the test waits for one window's record (a search of [`BUDGET`] evaluations on a
/// 2 s window in a debug build takes well under a second; the margin is for a loaded
/// machine).
const RECORD_TIMEOUT: Duration = Duration::from_secs(120);
/// Evaluations per search: several windows judged in a short run.
const BUDGET: usize = 60;

/// The window a record ends (judged or skipped) and when; None for a restart.
fn window_end(r: &TunerRecord) -> Option<(u64, f64)> {
    match r {
        TunerRecord::Judged(j) => Some((j.report.window, j.t_end_s)),
        TunerRecord::Skipped(w) => Some((w.window, w.t_s)),
        TunerRecord::Restarted(_) => None,
    }
}

fn offline_run(scenario: &str, duration_s: f64) -> (TuneConfig, TuneReport) {
    let mut cfg = TuneConfig::new(Scenario::load(scenario).unwrap());
    cfg.duration_s = duration_s;
    cfg.budget_evals = BUDGET;
    cfg.trace = true;
    let report = offline::run(&cfg, &ThreadedRunner::new(1)).unwrap();
    (cfg, report)
}

/// Feeds `report`'s samples to a live tuner thread built from `cfg` (the offline run's own
/// core settings, pace 0: every search has the whole budget and no deadline) and returns
/// the records it sent.
fn live_records(cfg: &TuneConfig, report: &TuneReport) -> Vec<TunerRecord> {
    let (mut sample_tx, rx) = rtrb::RingBuffer::new(report.samples.len().max(1));
    let (switch_tx, mut switch_rx) = rtrb::RingBuffer::new(1024);
    let (reports, records_rx) = mpsc::channel();
    let stop = Arc::new(AtomicBool::new(false));
    let handle = spawn(TunerParts {
        core: cfg.core().unwrap(),
        rx,
        switch_tx,
        reports,
        settings: LiveSettings {
            pace: 0.0,
            threads: 1,
            busy_frac: 1.0,
        },
        stop: Arc::clone(&stop),
        status: Arc::new(TunerStatus::default()),
        requests: StopRequests::new(),
        swaps: None,
    })
    .unwrap();

    let mut live = Vec::new();
    let mut samples = report.samples.iter().peekable();
    for (window, end_s) in report.records.iter().filter_map(window_end) {
        // Every tick that ends by the window's end.
        while let Some(s) = samples.next_if(|s| s.t_s + TICK_S <= end_s + 0.5 * TICK_S) {
            sample_tx.push(*s).unwrap();
        }
        loop {
            let r = records_rx
                .recv_timeout(RECORD_TIMEOUT)
                .unwrap_or_else(|e| panic!("no record of window {window} from the thread: {e}"));
            let done = window_end(&r).is_some_and(|(w, _)| w == window);
            live.push(r);
            if done {
                break;
            }
        }
        while switch_rx.pop().is_ok() {}
    }
    for s in samples {
        sample_tx.push(*s).unwrap();
    }
    // The rest of the stream (restarts only: the offline run judged no window after it)
    // before the thread is stopped; the queue is empty once the thread has taken it all.
    let deadline = Instant::now() + RECORD_TIMEOUT;
    while sample_tx.slots() < sample_tx.buffer().capacity() {
        assert!(Instant::now() < deadline, "the thread took no samples");
        std::thread::yield_now();
    }
    stop.store(true, Ordering::Release);
    match join_until(handle, Instant::now() + RECORD_TIMEOUT) {
        Joined::Done(_) => {}
        Joined::Panicked => panic!("the tuner thread panicked"),
        Joined::TimedOut => panic!("the tuner thread did not stop"),
    }
    live.extend(records_rx.try_iter());
    live
}

fn same_records(scenario: &str, duration_s: f64) {
    let (cfg, report) = offline_run(scenario, duration_s);
    let judged = report
        .records
        .iter()
        .filter(|r| matches!(r, TunerRecord::Judged(_)))
        .count();
    assert!(judged >= 3, "{scenario}: only {judged} windows judged");
    let live = live_records(&cfg, &report);
    let n = report.records.len().min(live.len());
    for (i, (off, on)) in report.records.iter().zip(&live).enumerate() {
        assert_eq!(
            off, on,
            "{scenario}: record {i} of {n} differs (offline, then live)"
        );
    }
    assert_eq!(
        report.records.len(),
        live.len(),
        "{scenario}: {} records offline, {} live",
        report.records.len(),
        live.len()
    );
    let restarted = report
        .records
        .iter()
        .filter(|r| matches!(r, TunerRecord::Restarted(_)))
        .count();
    let skipped = report
        .records
        .iter()
        .filter(|r| matches!(r, TunerRecord::Skipped(_)))
        .count();
    let switched = report.ledger.iter().filter(|e| e.from != e.to).count();
    eprintln!(
        "FIGURES live_and_offline {scenario}: {} records ({judged} judged, {switched} switched, {restarted} restarted, {skipped} skipped), identical",
        live.len()
    );
    assert!(switched >= 1, "{scenario}: no window switched the gains");
}

#[test]
fn the_live_driver_gives_the_offline_records_on_the_sine() {
    same_records("sine", 12.0);
}

#[test]
fn the_live_driver_gives_the_offline_records_on_the_pressure_drop() {
    same_records("pressure-drop", 12.0);
}

/// Pulses with rests between them: windows restart at each start of motion (the shorter first
/// window of motion) and at the gains' changes.
#[test]
fn the_live_driver_gives_the_offline_records_on_the_pulses() {
    same_records("pulse", 16.0);
}
