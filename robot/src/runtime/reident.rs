//! The re-identification thread: takes the loop's samples (with the one state observer's
//! estimates) through its own wait-free queue, cuts a window every `window_s` of tracking,
//! updates the shadow's posterior on it ([`OnlineIdentifier::update`]), hands new shadow
//! parameters to the tuner thread and to the observer when the swap rule says so, and reports
//! every update to the
//! publisher. Its pace is its own: a search in the tuner thread does not hold it up. It never
//! touches the plant or the loop: it runs at the tuner's priority (SCHED_IDLE) and rests
//! after each update so that it is busy at most the tuner's `busy_frac` of the wall time.
//! When more than one window has finished since it last looked, it takes the newest and
//! counts the others as dropped.

use std::sync::Arc;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::mpsc;
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use teleop_common::msg::{ModelOutcome, ModelParam, ModelReport, ModelSource};
use teleop_common::shutdown::StopRequests;

use super::priority::lower_priority;
use crate::identify::ExperimentData;
use crate::identify::online::{OnlineError, OnlineIdentifier, OnlineUpdate};
use crate::identify::window::MeasurementWindow;
use crate::parallel::Serial;
use crate::tuning::core::ModelSwap;
use crate::tuning::sample::LoopSample;

/// One window for the identifier: its segments (each with the observer's estimate at its
/// start) and the loop time at its end.
#[derive(Debug, Clone)]
struct ReidentJob {
    segments: Vec<ExperimentData>,
    t_end_s: f64,
}

/// What the identifier has done (written by its thread, read anywhere).
#[derive(Debug, Default)]
pub struct ReidentStatus {
    /// Updates made.
    pub updates: AtomicU64,
    /// Updates that swapped the shadow's parameters.
    pub swaps: AtomicU64,
    /// Windows that could not be used (their replay diverged, or the data was refused).
    pub skipped: AtomicU64,
    /// Windows dropped because a newer one had finished before the thread took them.
    pub dropped: AtomicU64,
    /// Wall time spent updating, preemption included (an upper bound of its CPU time) \[µs\].
    pub busy_us: AtomicU64,
    /// The longest update \[µs\].
    pub longest_us: AtomicU64,
}

/// The re-identification thread's parts.
#[derive(Debug)]
pub struct ReidentParts {
    /// The running posterior.
    pub identifier: OnlineIdentifier,
    /// The loop's samples, with the observer's estimates (each segment is replayed from its
    /// first sample's).
    pub rx: rtrb::Consumer<LoopSample>,
    /// The last measurements.
    pub window: MeasurementWindow,
    /// Ticks per identification window.
    pub window_ticks: usize,
    /// Ticks per segment.
    pub segment_ticks: usize,
    /// Tank pressure (not measured) \[Pa\].
    pub pt_pa: f64,
    /// Where the shadow's starting parameters came from.
    pub source: ModelSource,
    /// The parameters of the last report with any (a skipped window's report repeats them).
    pub last_params: Vec<ModelParam>,
    /// New shadow parameters to the tuner thread and to the state observer.
    pub swaps: Vec<mpsc::Sender<ModelSwap>>,
    /// Reports to the publisher.
    pub reports: mpsc::Sender<ModelReport>,
    /// Most of the wall time it may be busy, (0, 1] (the tuner's).
    pub busy_frac: f64,
    /// Set to stop (between updates).
    pub stop: Arc<AtomicBool>,
    /// What it has done.
    pub status: Arc<ReidentStatus>,
    /// A panic of this thread asks the station to stop.
    pub requests: StopRequests,
}

/// How often the thread drains the loop's samples while no window is ready.
const POLL: Duration = Duration::from_millis(20);

/// Starts the thread.
pub fn spawn(mut p: ReidentParts) -> std::io::Result<JoinHandle<()>> {
    std::thread::Builder::new()
        .name("reident".into())
        .spawn(move || {
            let _guard = p.requests.panic_guard("reident");
            lower_priority();
            let rest_per_busy = if p.busy_frac > 0.0 && p.busy_frac < 1.0 {
                1.0 / p.busy_frac - 1.0
            } else {
                0.0
            };
            while !p.stop.load(Ordering::Acquire) {
                let Some(job) = drain(&mut p) else {
                    std::thread::sleep(POLL);
                    continue;
                };
                let start = Instant::now();
                let result = p.identifier.update(&job.segments, job.t_end_s, &Serial);
                let busy = start.elapsed();
                let busy_us = busy.as_micros() as u64;
                p.status.busy_us.fetch_add(busy_us, Ordering::AcqRel);
                p.status.longest_us.fetch_max(busy_us, Ordering::AcqRel);
                let report = handle(&mut p, &job, result, busy);
                let _ = p.reports.send(report);
                // The rest, in steps that look at the stop flag (a rest can outlast the
                // teardown's bound when an update took long at SCHED_IDLE).
                let rest_until = Instant::now() + busy.mul_f64(rest_per_busy);
                while !p.stop.load(Ordering::Acquire) {
                    let left = rest_until.saturating_duration_since(Instant::now());
                    if left.is_zero() {
                        break;
                    }
                    std::thread::sleep(left.min(POLL));
                }
            }
        })
}

/// Takes every queued sample; returns the newest finished window.
fn drain(p: &mut ReidentParts) -> Option<ReidentJob> {
    let mut job = None;
    while let Ok(s) = p.rx.pop() {
        if let Some(j) = keep(p, &s)
            && job.replace(j).is_some()
        {
            p.status.dropped.fetch_add(1, Ordering::AcqRel);
        }
    }
    job
}

/// Keeps a sample (with the observer's estimate of the state at its tick) and cuts a window
/// when `window_ticks` ticks of tracking have come since the last. A tick the servo does not
/// track, or a sensor fault, ends the data: a window never spans a stop.
fn keep(p: &mut ReidentParts, s: &LoopSample) -> Option<ReidentJob> {
    let state: [f64; 7] = s.estimate.0.into();
    if !s.tracking || !s.meas.is_finite() {
        p.window.clear();
        return None;
    }
    p.window.push(&s.meas, s.u_v, state);
    if p.window.since_taken() < p.window_ticks {
        return None;
    }
    let segments = p
        .window
        .segments(p.window_ticks, p.segment_ticks, p.pt_pa)?;
    p.window.mark_taken();
    Some(ReidentJob {
        segments,
        t_end_s: s.t_s,
    })
}

/// Counts an update, hands a swap to the tuner and builds its report: one per window taken.
fn handle(
    p: &mut ReidentParts,
    job: &ReidentJob,
    result: Result<OnlineUpdate, OnlineError>,
    busy: Duration,
) -> ModelReport {
    let window_s = job
        .segments
        .iter()
        .map(|s| s.len() as f64 * s.dt_s)
        .sum::<f64>();
    let busy_ms = busy.as_secs_f64() * 1e3;
    let (updates, swaps) = p.identifier.counts();
    let skipped = ModelReport {
        t_s: job.t_end_s.max(0.0),
        update: updates,
        version: swaps,
        outcome: ModelOutcome::Skipped,
        source: p.source,
        reidentifying: true,
        window_s,
        busy_ms,
        params: p.last_params.clone(),
    };
    match result {
        Ok(u) => {
            p.status.updates.store(updates, Ordering::Release);
            p.status.swaps.store(swaps, Ordering::Release);
            if u.swapped {
                let params = p.identifier.shadow_params();
                tracing::info!(
                    update = u.update,
                    version = swaps,
                    moved = ?u.moved,
                    "re-identification: the shadow's parameters swapped"
                );
                for tx in &p.swaps {
                    let _ = tx.send(ModelSwap {
                        params: params.clone(),
                        version: swaps,
                    });
                }
            } else {
                tracing::debug!(update = u.update, "re-identification: shadow kept");
            }
            let shadow = p.identifier.shadow_params();
            let report = ModelReport {
                t_s: job.t_end_s.max(0.0),
                update: updates,
                version: swaps,
                outcome: if u.swapped {
                    ModelOutcome::Swapped
                } else {
                    ModelOutcome::Kept
                },
                source: p.source,
                reidentifying: true,
                window_s,
                busy_ms,
                params: u
                    .posterior
                    .iter()
                    .take(teleop_common::msg::MAX_MODEL_PARAMS)
                    .map(|s| ModelParam {
                        key: s.key.clone(),
                        value: s.value,
                        q025: s.q025.min(s.value),
                        // A posterior too wide for an f64 interval: the largest finite end.
                        q975: s.q975.max(s.value).min(f64::MAX),
                        shadow: shadow.get(&s.key).unwrap_or(s.value),
                    })
                    .collect(),
            };
            p.last_params.clone_from(&report.params);
            report
        }
        Err(OnlineError::Diverged) => {
            p.status.skipped.fetch_add(1, Ordering::AcqRel);
            tracing::debug!("re-identification: the window's replay diverged; skipped");
            skipped
        }
        Err(e) => {
            p.status.skipped.fetch_add(1, Ordering::AcqRel);
            tracing::warn!("re-identification: window refused ({e}); skipped");
            skipped
        }
    }
}
