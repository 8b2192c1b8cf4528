//! The tuner thread: takes each finished window of the real loop, searches gains on the
//! shadow simulator, lets the intelligent switch decide, and hands the switch's new state to
//! the loop through a wait-free queue. It never touches the plant and never blocks the loop:
//! while it searches, samples wait in the queue; windows that finished during a search are
//! skipped but the newest (newest wins).

use std::sync::Arc;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::mpsc;
use std::thread::JoinHandle;
use std::time::Duration;

use teleop_common::msg::{SwitchOutcome, TuningReport};
use teleop_common::shutdown::StopRequests;

use super::pool::{DutyLimited, ThreadedRunner};
use super::rt::TunerSample;
use crate::control::Gains;
use crate::tuning::cost::{GainBounds, ShadowCost};
use crate::tuning::filtration::Filtration;
use crate::tuning::optim::{AlgoParams, Bounds, StopReason};
use crate::tuning::shadow::{Shadow, StateObserver, WindowData};
use crate::tuning::switch::{IntelligentSwitch, LedgerEntry, Outcome, WindowReport};

/// Settings of the live tuner.
#[derive(Debug, Clone)]
pub struct TunerSettings {
    /// The optimiser; `None` only records windows (no search, the linear gains stay).
    pub algo: Option<AlgoParams>,
    /// Window length [ticks].
    pub window_ticks: usize,
    /// Most evaluations per search.
    pub budget_evals: usize,
    /// Gain bounds.
    pub bounds: GainBounds,
    /// Threads for the shadow's batches.
    pub threads: usize,
    /// Most of the wall time the search may be busy, (0, 1].
    pub busy_frac: f64,
    /// Seed of the searches.
    pub seed: u64,
    /// Control period [s].
    pub dt_s: f64,
}

/// The tuner thread's parts.
#[derive(Debug)]
pub struct TunerParts {
    /// Samples from the loop.
    pub rx: rtrb::Consumer<TunerSample>,
    /// New switch states to the loop.
    pub switch_tx: rtrb::Producer<IntelligentSwitch>,
    /// Reports, ledger entries and window traces to the publisher.
    pub reports: mpsc::Sender<TunerOutput>,
    /// The switch (the loop holds a copy).
    pub switch: IntelligentSwitch,
    /// The shadow simulator.
    pub shadow: Shadow,
    /// State observer (nominal model).
    pub observer: StateObserver,
    /// Settings.
    pub settings: TunerSettings,
    /// Set to stop: a search in progress is cancelled between evaluations and the thread
    /// ends.
    pub stop: Arc<AtomicBool>,
    /// What the tuner is doing, for the station's status.
    pub status: Arc<TunerStatus>,
    /// A panic of this thread asks the station to stop.
    pub requests: StopRequests,
}

/// What the tuner is doing (written by the tuner thread, read anywhere).
#[derive(Debug, Default)]
pub struct TunerStatus {
    /// A search is running.
    pub searching: AtomicBool,
    /// Searches finished.
    pub searches: AtomicU64,
    /// Searches cancelled by a stop request.
    pub cancelled: AtomicU64,
}

/// Every how many ticks [`WindowTrace`] keeps a sample (5: 200 Hz at a 1 kHz loop).
pub const TRACE_DECIMATION: usize = 5;

/// What the tuner hands the publisher after each window it judged.
#[derive(Debug, Clone)]
pub struct TunerOutput {
    /// The report sent to the operator.
    pub report: TuningReport,
    /// The switch's ledger line.
    pub entry: LedgerEntry,
    /// The window's reference, real and shadow positions and the search's convergence
    /// (recorded, not sent).
    pub trace: WindowTrace,
}

/// One judged window as the recording keeps it (topic `/robot/shadow`): the reference, the
/// rig's measured position and the shadow simulator's position with the same gains, every
/// [`TRACE_DECIMATION`] ticks, and the search's convergence.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct WindowTrace {
    /// Window index.
    pub window: u64,
    /// Loop time of the window's first tick [s].
    pub t0_s: f64,
    /// Time between samples [s].
    pub dt_s: f64,
    /// Gains the real loop ran the window with, which the shadow re-ran `[k1, k2, k3]`.
    pub gains: [f64; 3],
    /// Reference [m].
    pub ref_m: Vec<f64>,
    /// Measured position on the rig [m].
    pub real_m: Vec<f64>,
    /// Shadow position [m] (shorter than `ref_m` when the shadow diverged).
    pub shadow_m: Vec<f64>,
    /// The shadow's ISE with those gains [m²·s] (None: rejected by the filtration).
    pub shadow_ise_m2s: Option<f64>,
    /// The rig's ISE over the window [m²·s].
    pub real_ise_m2s: f64,
    /// `[evaluations, best ISE so far]` after each batch of the search that improved on a
    /// finite cost (empty: no search).
    pub convergence: Vec<[f64; 2]>,
}

struct Recorder {
    start: Option<(f64, crate::hydraulics::HydraulicState, crate::control::Pid)>,
    refs: Vec<f64>,
    xs: Vec<f64>,
    ps: Vec<f64>,
    fext: Vec<f64>,
    ise: f64,
    all_tracking: bool,
    gains: Option<Gains>,
    settled: bool,
    index: u64,
}

/// A finished window: its data, real ISE, whether the servo tracked throughout, the gains if
/// they were the same on every tick (None: a blend or a switch inside the window), and the
/// measured positions.
type Finished = (WindowData, f64, bool, Option<Gains>, Vec<f64>);

/// Starts the tuner thread; it returns the number of searches it finished.
pub fn spawn(mut p: TunerParts) -> std::io::Result<JoinHandle<u64>> {
    std::thread::Builder::new()
        .name("tuner".into())
        .spawn(move || {
            let _guard = p.requests.panic_guard("tuner");
            // The search must not compete with the loop, Zenoh's threads and the publisher
            // for the cores: SCHED_IDLE (runs only when a core has nothing else to do, and
            // any other thread that wakes preempts it at once), else nice 19. Its batch
            // workers inherit the policy.
            lower_priority();
            let n = p.settings.window_ticks.max(2);
            let mut rec = Recorder {
                start: None,
                refs: Vec::with_capacity(n),
                xs: Vec::with_capacity(n),
                ps: Vec::with_capacity(n),
                fext: Vec::with_capacity(n),
                ise: 0.0,
                all_tracking: true,
                gains: None,
                settled: true,
                index: 0,
            };
            let runner = DutyLimited::new(
                ThreadedRunner::new(p.settings.threads),
                p.settings.busy_frac,
            );
            let mut latest_t_s = 0.0;
            let mut searches = 0u64;
            while !p.stop.load(Ordering::Acquire) {
                let (pending, got) = drain(&mut p, &mut rec, n, &mut latest_t_s);
                if let Some((window, real_ise, tracking, gains, real_m)) = pending {
                    // Judge only windows the servo tracked throughout with the switch's current
                    // gains: a window with a blend (or a decision not yet applied) in it says
                    // nothing about either gain set.
                    if tracking && gains == Some(p.switch.target()) {
                        p.status.searching.store(true, Ordering::Release);
                        let found = search(&p, &runner, &window);
                        p.status.searching.store(false, Ordering::Release);
                        if found.cancelled {
                            // The station is ending: no decision on a cut search.
                            p.status.cancelled.fetch_add(1, Ordering::AcqRel);
                            break;
                        }
                        // The search took wall time: the loop has moved on. Catch up with the
                        // samples that arrived meanwhile (they belong to the next window), so the
                        // blend starts now, not in the past.
                        let (next, _) = drain(&mut p, &mut rec, n, &mut latest_t_s);
                        decide(&mut p, &window, real_ise, &real_m, found, latest_t_s);
                        searches += 1;
                        p.status.searches.store(searches, Ordering::Release);
                        let _ = next; // a window that finished during the search is stale: skip it
                    }
                }
                if !got {
                    std::thread::sleep(Duration::from_millis(5));
                }
            }
            searches
        })
}

/// Puts the tuner thread back on normal scheduling, for the station's end: at SCHED_IDLE on a
/// busy machine it may not run for seconds, and a process does not end before each of its
/// threads has run its own exit. Needs the right to raise a thread's policy (CAP_SYS_NICE,
/// which the stations have for SCHED_FIFO); without it the exit may wait for the tuner.
pub fn hasten(handle: &JoinHandle<u64>) {
    use std::os::unix::thread::JoinHandleExt;
    use thread_priority::{
        NormalThreadSchedulePolicy, ThreadPriority, ThreadPriorityOsValue, ThreadSchedulePolicy,
        set_thread_priority_and_policy,
    };
    // Nice 0 (the value is also applied to the calling thread, which is at nice 0).
    if let Err(e) = set_thread_priority_and_policy(
        handle.as_pthread_t(),
        ThreadPriority::Os(ThreadPriorityOsValue::default()),
        ThreadSchedulePolicy::Normal(NormalThreadSchedulePolicy::Other),
    ) {
        tracing::debug!("raising the tuner's priority for the exit was refused ({e:?})");
    }
}

/// SCHED_IDLE for the calling thread, or the lowest nice level when that is refused.
fn lower_priority() {
    use thread_priority::{
        NormalThreadSchedulePolicy, ThreadPriority, ThreadSchedulePolicy,
        set_thread_priority_and_policy, thread_native_id,
    };
    let idle = set_thread_priority_and_policy(
        thread_native_id(),
        ThreadPriority::Min,
        ThreadSchedulePolicy::Normal(NormalThreadSchedulePolicy::Idle),
    );
    if let Err(e) = idle {
        tracing::debug!("SCHED_IDLE refused ({e:?}); nice 19 instead");
        if thread_priority::set_current_thread_priority(ThreadPriority::Min).is_err() {
            tracing::warn!("could not lower the tuner thread's priority");
        }
    }
}

/// Takes every queued sample; returns the newest finished window (older ones are skipped)
/// and whether any sample came.
fn drain(
    p: &mut TunerParts,
    rec: &mut Recorder,
    n: usize,
    latest_t_s: &mut f64,
) -> (Option<Finished>, bool) {
    let mut pending = None;
    let mut got = false;
    while let Ok(s) = p.rx.pop() {
        got = true;
        *latest_t_s = s.t_s;
        if let Some(done) = record(rec, &mut p.observer, &s, n, p.settings.dt_s) {
            pending = Some(done);
        }
    }
    (pending, got)
}

fn record(
    rec: &mut Recorder,
    obs: &mut StateObserver,
    s: &TunerSample,
    n: usize,
    dt_s: f64,
) -> Option<Finished> {
    if rec.start.is_none() {
        rec.gains = Some(s.gains);
        rec.settled = true;
        rec.start = Some((s.t_s, obs.estimate(&s.meas), s.pid.clone()));
    }
    let e = s.ref_m - s.meas.x_m;
    rec.ise += e * e * dt_s;
    rec.all_tracking &= s.tracking;
    rec.settled &= rec.gains == Some(s.gains);
    rec.refs.push(s.ref_m);
    rec.xs.push(s.meas.x_m);
    rec.ps.push(s.meas.ps_pa);
    rec.fext.push(s.meas.force_n);
    obs.update(&s.meas, s.u_v);
    if rec.refs.len() < n {
        return None;
    }
    let (t0_s, initial, pid) = rec.start.take()?;
    let w = WindowData {
        index: rec.index,
        t0_s,
        initial,
        pid,
        reference_m: std::mem::replace(&mut rec.refs, Vec::with_capacity(n)),
        ps_pa: std::mem::replace(&mut rec.ps, Vec::with_capacity(n)),
        fext_n: std::mem::replace(&mut rec.fext, Vec::with_capacity(n)),
    };
    rec.index += 1;
    let out = (
        w,
        rec.ise,
        rec.all_tracking,
        if rec.settled { rec.gains } else { None },
        std::mem::replace(&mut rec.xs, Vec::with_capacity(n)),
    );
    rec.ise = 0.0;
    rec.all_tracking = true;
    Some(out)
}

/// What a search found: the best vetted candidate, evaluations, rejections, the shadow ISE
/// of the linear and of the current gains on the window, the shadow's trajectory with the
/// current gains and the search's convergence.
struct Found {
    best: Option<crate::tuning::filtration::Vetted>,
    evaluations: u64,
    rejected: u64,
    linear_ise_est_m2s: f64,
    current_shadow_m2s: f64,
    current_shadow_m: Vec<f64>,
    convergence: Vec<[f64; 2]>,
    /// The search was cancelled (the station is ending).
    cancelled: bool,
}

fn search(p: &TunerParts, runner: &DutyLimited<ThreadedRunner>, window: &WindowData) -> Found {
    let linear = p.switch.config().linear;
    let eval = |g: Gains| {
        let e = p.shadow.evaluate(window, g, f64::INFINITY);
        if e.rejection.is_some() {
            f64::INFINITY
        } else {
            e.ise_m2s
        }
    };
    let linear_ise_est_m2s = eval(linear);
    let current = p.switch.target();
    let (current_eval, current_shadow_m) = p.shadow.trajectory(window, current);
    let current_shadow_m2s = current_eval.cost();
    let mut found = Found {
        best: None,
        evaluations: 0,
        rejected: 0,
        linear_ise_est_m2s,
        current_shadow_m2s,
        current_shadow_m,
        convergence: Vec::new(),
        cancelled: false,
    };
    let Some(algo) = &p.settings.algo else {
        return found;
    };
    let bounds = match Bounds::new(p.settings.bounds.lo.to_vec(), p.settings.bounds.hi.to_vec()) {
        Ok(b) => b,
        Err(e) => {
            tracing::warn!("tuner bounds: {e}");
            return found;
        }
    };
    let mut opt = match algo.clone().build() {
        Ok(o) => o,
        Err(e) => {
            tracing::warn!("tuner optimiser: {e}");
            return found;
        }
    };
    let mut cost =
        ShadowCost::new(&p.shadow, window, runner, Filtration::new()).with_cancel(&p.stop);
    let seed = p.settings.seed.wrapping_add(window.index);
    match opt.run(&mut cost, &bounds, p.settings.budget_evals, seed) {
        Ok(r) if r.stop_reason == StopReason::Cancelled => found.cancelled = true,
        Ok(r) => {
            let f = cost.filtration();
            found.best = f.best();
            found.evaluations = r.evaluations as u64;
            found.rejected = f.counts().rejected();
            found.convergence = r
                .history
                .iter()
                .filter(|h| h.1.is_finite())
                .map(|&(n, c)| [n as f64, c])
                .collect();
        }
        Err(e) => tracing::warn!("tuner search failed: {e}"),
    }
    found
}

fn decide(
    p: &mut TunerParts,
    window: &WindowData,
    real_ise: f64,
    real_m: &[f64],
    f: Found,
    now_t_s: f64,
) {
    let decimate = |v: &[f64]| v.iter().step_by(TRACE_DECIMATION).copied().collect();
    let g = |g: Gains| [g.k1, g.k2, g.k3];
    let trace = WindowTrace {
        window: window.index,
        t0_s: window.t0_s,
        dt_s: p.settings.dt_s * TRACE_DECIMATION as f64,
        gains: g(p.switch.target()),
        ref_m: decimate(&window.reference_m),
        real_m: decimate(real_m),
        shadow_m: decimate(&f.current_shadow_m),
        shadow_ise_m2s: f
            .current_shadow_m2s
            .is_finite()
            .then_some(f.current_shadow_m2s),
        real_ise_m2s: real_ise,
        convergence: f.convergence.clone(),
    };
    let report = WindowReport {
        window: window.index,
        t_end_s: now_t_s,
        real_ise_m2s: real_ise,
        linear_ise_est_m2s: f.linear_ise_est_m2s,
        best: f.best,
        current_shadow_ise_m2s: Some(f.current_shadow_m2s),
    };
    let entry = p.switch.decide(now_t_s, &report);
    if matches!(entry.outcome, Outcome::Switched | Outcome::RolledBack)
        && p.switch_tx.push(p.switch.clone()).is_err()
    {
        tracing::warn!("switch queue full: decision not delivered to the loop");
    }
    let tr = TuningReport {
        window: window.index,
        t_s: now_t_s,
        gains: g(p.switch.target()),
        candidate: f.best.map(|b| g(b.gains())),
        real_ise_m2s: real_ise,
        shadow_ise_m2s: f.best.map(|b| b.shadow_ise_m2s()),
        linear_ise_est_m2s: if f.linear_ise_est_m2s.is_finite() {
            f.linear_ise_est_m2s
        } else {
            0.0
        },
        outcome: match entry.outcome {
            Outcome::Switched => SwitchOutcome::Switched,
            Outcome::Kept => SwitchOutcome::Kept,
            Outcome::RolledBack => SwitchOutcome::RolledBack,
            Outcome::Rejected => SwitchOutcome::Rejected,
        },
        evaluations: f.evaluations,
        rejected: f.rejected,
    };
    let _ = p.reports.send(TunerOutput {
        report: tr,
        entry,
        trace,
    });
}
