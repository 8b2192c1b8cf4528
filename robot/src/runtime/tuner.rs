//! The tuner thread: takes each finished window of the real loop, searches gains on the
//! shadow simulator, lets the intelligent switch decide, and hands the switch's new state to
//! the loop through a wait-free queue. It never touches the plant and never blocks the loop:
//! while it searches, samples wait in the queue; windows that finished during a search are
//! skipped but the newest (newest wins). A window restarts when the gains change inside it
//! (a blend), so that the next one holds one gain set. Every window it does not judge is
//! reported with why ([`SkipReason`]) and counted ([`TunerStatus::windows`]).

use std::collections::VecDeque;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::mpsc;
use std::sync::{Arc, Mutex};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use teleop_common::msg::{
    MAX_TUNER_FATES, SwitchOutcome, TunerState, TuningReport, WindowFate, WindowMark,
};
use teleop_common::schema::{
    JudgedWindow, ShadowWindow, SkipReason, WindowCounts, WindowRestarted, WindowSkipped, moving,
};
use teleop_common::shutdown::StopRequests;

use super::pool::{DutyLimited, ThreadedRunner};
use super::reident::ModelSwap;
use super::rt::TunerSample;
use crate::control::Gains;
use crate::hydraulics::{HydraulicModel, ModelOptions};
use crate::plant::observer::StateObserver;
use crate::tuning::cost::{Deadline, GainBounds, SearchProgress};
use crate::tuning::filtration::FiltrationCounts;
use crate::tuning::onset::{Cut, WindowPlan};
use crate::tuning::optim::AlgoParams;
use crate::tuning::search::{Judged, Live, SearchSettings, judge};
use crate::tuning::shadow::Shadow;
use crate::tuning::switch::{IntelligentSwitch, LedgerEntry};
use crate::tuning::window::WindowData;

/// Settings of the live tuner.
#[derive(Debug, Clone)]
pub struct TunerSettings {
    /// The optimiser; `None` only records windows (no search, the linear gains stay).
    pub algo: Option<AlgoParams>,
    /// Window length \[ticks\].
    pub window_ticks: usize,
    /// Length of the first window after the reference starts to move from rest \[ticks\]
    /// ([`WindowPlan`]); 0 keeps every window whole.
    pub onset_ticks: usize,
    /// Most evaluations per search.
    pub budget_evals: usize,
    /// Each search's share of a window, [0, 1) ([`SearchBudget`]); 0: every search has
    /// `budget_evals`.
    pub pace: f64,
    /// Gain bounds.
    pub bounds: GainBounds,
    /// Threads for the shadow's batches.
    pub threads: usize,
    /// Most of the wall time the search may be busy, (0, 1].
    pub busy_frac: f64,
    /// Seed of the searches.
    pub seed: u64,
    /// Control period \[s\].
    pub dt_s: f64,
}

/// The tuner thread's parts.
#[derive(Debug)]
pub struct TunerParts {
    /// Samples from the loop.
    pub rx: rtrb::Consumer<TunerSample>,
    /// New switch states to the loop.
    pub switch_tx: rtrb::Producer<IntelligentSwitch>,
    /// Reports, ledger entries, window traces and skipped windows to the publisher.
    pub reports: mpsc::Sender<TunerMessage>,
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
    /// New shadow parameters from online re-identification, if it is on: put into the
    /// shadow and the state observer between searches.
    pub swaps: Option<mpsc::Receiver<ModelSwap>>,
}

/// What the tuner is doing (written by the tuner thread, read anywhere).
#[derive(Debug, Default)]
pub struct TunerStatus {
    /// The window being searched, plus one (0: no search running): one lock-free value the
    /// loop, the status line and the operator's tuner state all read.
    searching: AtomicU64,
    /// Searches finished.
    pub searches: AtomicU64,
    /// Searches cancelled by a stop request.
    pub cancelled: AtomicU64,
    /// Searches that ended at their deadline ([`SearchBudget::deadline_s`]).
    pub at_deadline: AtomicU64,
    /// The decided searches' filtration counts, summed.
    filtration: Mutex<FiltrationCounts>,
    /// The windows so far: judged, and skipped by reason.
    pub windows: Mutex<WindowCounts>,
    /// The running (else the last) search's evaluations and best shadow ISE so far.
    pub progress: SearchProgress,
    /// The window searched and the last windows' fates.
    live: Mutex<LiveState>,
}

/// What [`TunerStatus::state`] reads besides the counters.
#[derive(Debug, Default)]
struct LiveState {
    /// Loop time of the newest sample taken \[s\].
    t_s: f64,
    /// The running (else the last) search's budget.
    budget: u64,
    /// The last [`MAX_TUNER_FATES`] windows' fates, oldest first.
    recent: VecDeque<WindowMark>,
}

impl TunerStatus {
    /// The windows so far.
    pub fn window_counts(&self) -> WindowCounts {
        // A panic while counting leaves the counts as they were: still the best figures.
        match self.windows.lock() {
            Ok(g) => *g,
            Err(poisoned) => *poisoned.into_inner(),
        }
    }

    /// The decided searches' filtration counts, summed over the run.
    pub fn filtration_counts(&self) -> FiltrationCounts {
        // A panic while adding leaves the counts as they were: still the best figures.
        match self.filtration.lock() {
            Ok(g) => *g,
            Err(poisoned) => *poisoned.into_inner(),
        }
    }

    fn add_filtration(&self, c: &FiltrationCounts) {
        match self.filtration.lock() {
            Ok(mut g) => g.add(c),
            Err(poisoned) => poisoned.into_inner().add(c),
        }
    }

    /// The window being searched, if a search is running.
    pub fn searching(&self) -> Option<u64> {
        self.searching.load(Ordering::Acquire).checked_sub(1)
    }

    fn set_searching(&self, window: Option<u64>) {
        self.searching
            .store(window.map_or(0, |w| w.saturating_add(1)), Ordering::Release);
    }

    /// The live tuner's state for the operator, with the loop's period `period_s`.
    pub fn state(&self, period_s: f64) -> TunerState {
        let c = self.window_counts();
        self.with_live(|l| TunerState {
            t_s: l.t_s,
            period_s,
            searching: self.searching(),
            evaluations: self.progress.evaluations(),
            budget: l.budget,
            best_shadow_ise_m2s: self.progress.best_ise_m2s(),
            finished: c.finished,
            judged: c.judged,
            recent: l.recent.iter().copied().collect(),
        })
    }

    fn with_live<T>(&self, f: impl FnOnce(&mut LiveState) -> T) -> T {
        // A panic while updating leaves the state as it was: still the best there is.
        match self.live.lock() {
            Ok(mut g) => f(&mut g),
            Err(poisoned) => f(&mut poisoned.into_inner()),
        }
    }

    fn mark(&self, mark: WindowMark) {
        self.with_live(|l| {
            if l.recent.len() == MAX_TUNER_FATES {
                l.recent.pop_front();
            }
            l.recent.push_back(mark);
        });
    }

    fn count(&self, f: impl FnOnce(&mut WindowCounts)) {
        match self.windows.lock() {
            Ok(mut g) => f(&mut g),
            Err(poisoned) => f(&mut poisoned.into_inner()),
        }
    }
}

/// What the tuner thread sends the publisher.
#[derive(Debug, Clone)]
pub enum TunerMessage {
    /// A window judged.
    Judged(Box<TunerOutput>),
    /// A window not judged, and why.
    Skipped(WindowSkipped),
    /// A partial window dropped: the gains changed inside it.
    Restarted(WindowRestarted),
}

/// Every how many ticks [`ShadowWindow`] keeps a sample (5: 200 Hz at a 1 kHz loop).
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
    pub trace: ShadowWindow,
    /// The window as the search saw it, to replay it offline (recorded, not sent).
    pub judged: JudgedWindow,
}

struct Recorder {
    start: Option<(
        f64,
        crate::hydraulics::HydraulicState,
        crate::control::Pid,
        crate::hydraulics::CommandPath,
    )>,
    refs: Vec<f64>,
    xs: Vec<f64>,
    ps: Vec<f64>,
    fext: Vec<f64>,
    ise: f64,
    all_tracking: bool,
    gains: Option<Gains>,
    settled: bool,
    index: u64,
    /// Partial windows dropped because the gains changed inside them.
    restarts: u64,
    /// Those not yet reported.
    dropped: Vec<WindowRestarted>,
    /// Window lengths, and the restart at a start of motion.
    plan: WindowPlan,
}

impl Recorder {
    /// Windows of `n` ticks of `dt_s`, the first after a start of motion `onset_ticks` long.
    fn new(n: usize, onset_ticks: usize, dt_s: f64) -> Self {
        Self {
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
            restarts: 0,
            dropped: Vec::new(),
            plan: WindowPlan::new(n, onset_ticks, dt_s),
        }
    }

    /// Drops what the window holds so far, counted and reported as a restart when it held
    /// more than a tick: it starts again with the tick at `t_s`.
    fn drop_partial(&mut self, t_s: f64) {
        if self.refs.len() > 1 {
            self.restarts += 1;
            if let Some((t0_s, ..)) = &self.start {
                self.dropped.push(WindowRestarted {
                    window: self.index,
                    t0_s: *t0_s,
                    t_s,
                });
            }
        }
        self.clear();
    }

    /// Empties the window: it starts again at the next tick recorded.
    fn clear(&mut self) {
        self.start = None;
        self.refs.clear();
        self.xs.clear();
        self.ps.clear();
        self.fext.clear();
        self.ise = 0.0;
        self.all_tracking = true;
    }
}

/// A finished window of the real loop.
struct Finished {
    /// Its data.
    window: WindowData,
    /// The real loop's ISE over it \[m²·s\].
    real_ise: f64,
    /// The servo tracked throughout.
    tracking: bool,
    /// The gains, if they were the same on every tick (None: a blend or a switch inside).
    gains: Option<Gains>,
    /// The measured positions \[m\].
    real_m: Vec<f64>,
    /// The time of its last sample \[s\].
    t_end_s: f64,
    /// Its reference moved.
    moving: bool,
}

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
            let mut rec = Recorder::new(n, p.settings.onset_ticks, p.settings.dt_s);
            let runner = DutyLimited::new(
                ThreadedRunner::new(p.settings.threads),
                p.settings.busy_frac,
            );
            let mut latest_t_s = 0.0;
            let mut searches = 0u64;
            let window_s = n as f64 * p.settings.dt_s;
            let mut pacer = SearchBudget::new(p.settings.budget_evals, p.settings.pace, window_s);
            let mut last_best: Option<Gains> = None;
            while !p.stop.load(Ordering::Acquire) {
                take_swap(&mut p);
                let (mut finished, got) = drain(&mut p, &mut rec, &mut latest_t_s);
                p.status.with_live(|l| l.t_s = latest_t_s);
                // Only the newest window is worth a search; older ones ended while the
                // tuner was busy.
                let pending = finished.pop();
                for f in &finished {
                    skip(&p, f, SkipReason::Searching);
                }
                if let Some(f) = pending {
                    // Judge only windows the servo tracked throughout with the switch's current
                    // gains: a window with a blend (or a decision not yet applied) in it says
                    // nothing about either gain set.
                    if !f.tracking {
                        skip(&p, &f, SkipReason::NotTracking);
                    } else if f.gains != Some(p.switch.target()) {
                        skip(&p, &f, SkipReason::Blend);
                    } else {
                        let current = p.switch.target();
                        let warm: Vec<Gains> = std::iter::once(current)
                            .chain(last_best.filter(|b| *b != current))
                            .collect();
                        let budget = pacer.budget();
                        p.status.with_live(|l| {
                            p.status.progress.reset();
                            l.budget = budget as u64;
                        });
                        p.status.set_searching(Some(f.window.index));
                        let started = Instant::now();
                        let deadline_s = pacer.deadline_s();
                        let out_of_time = |_: u64| {
                            deadline_s.is_some_and(|d| started.elapsed().as_secs_f64() >= d)
                        };
                        let found = search(
                            &p,
                            &runner,
                            &f.window,
                            budget,
                            warm.clone(),
                            Deadline(&out_of_time),
                        );
                        // The rate in evaluations of a whole window: one on the shorter
                        // first window of motion costs less.
                        let whole_window_evals = found.evaluations * f.window.reference_m.len() / n;
                        pacer.observe(whole_window_evals, started.elapsed().as_secs_f64());
                        p.status.set_searching(None);
                        last_best = found.best.map(|b| b.gains()).or(last_best);
                        if found.cancelled {
                            // The station is ending: no decision on a cut search.
                            p.status.cancelled.fetch_add(1, Ordering::AcqRel);
                            break;
                        }
                        // The search took wall time: the loop has moved on. Catch up with the
                        // samples that arrived meanwhile (they belong to the next window), so the
                        // blend starts now, not in the past.
                        let (during, _) = drain(&mut p, &mut rec, &mut latest_t_s);
                        if found.deadline_evals.is_some() {
                            p.status.at_deadline.fetch_add(1, Ordering::AcqRel);
                        }
                        p.status.add_filtration(&found.counts);
                        let how = SearchRun { warm, budget };
                        decide(&mut p, &f, found, latest_t_s, how);
                        p.status.count(|c| c.judge(f.moving));
                        searches += 1;
                        p.status.searches.store(searches, Ordering::Release);
                        // Windows that ended during the search are stale.
                        for g in &during {
                            skip(&p, g, SkipReason::Searching);
                        }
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
pub fn hasten<T>(handle: &JoinHandle<T>) {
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
pub(super) fn lower_priority() {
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

/// Takes every queued sample; returns the windows that finished, oldest first, and whether
/// any sample came.
fn drain(p: &mut TunerParts, rec: &mut Recorder, latest_t_s: &mut f64) -> (Vec<Finished>, bool) {
    let mut finished = Vec::new();
    let mut got = false;
    let restarts = rec.restarts;
    while let Ok(s) = p.rx.pop() {
        got = true;
        *latest_t_s = s.t_s;
        if let Some(done) = record(rec, &mut p.observer, &s, p.settings.dt_s) {
            finished.push(done);
        }
    }
    if rec.restarts > restarts {
        let more = rec.restarts - restarts;
        p.status.count(|c| c.restarted += more);
    }
    for w in rec.dropped.drain(..) {
        let _ = p.reports.send(TunerMessage::Restarted(w));
    }
    (finished, got)
}

/// Counts and reports a window not judged.
fn skip(p: &TunerParts, f: &Finished, reason: SkipReason) {
    let w = WindowSkipped {
        window: f.window.index,
        t0_s: f.window.t0_s,
        t_s: f.t_end_s,
        moving: f.moving,
        reason,
    };
    p.status.count(|c| c.skip(&w));
    p.status.mark(WindowMark {
        window: w.window,
        t0_s: w.t0_s,
        t_s: w.t_s,
        fate: reason.into(),
    });
    let _ = p.reports.send(TunerMessage::Skipped(w));
}

/// Puts the newest parameters the identifier sent into the shadow and the state observer.
fn take_swap(p: &mut TunerParts) {
    let Some(swap) = p.swaps.as_ref().and_then(|rx| rx.try_iter().last()) else {
        return;
    };
    let model = HydraulicModel::with_options(swap.params, ModelOptions::default());
    p.shadow = Shadow::new(model.clone(), *p.shadow.filtration());
    p.observer.set_model(model);
    tracing::debug!(version = swap.version, "shadow model swapped");
}

fn record(
    rec: &mut Recorder,
    obs: &mut StateObserver,
    s: &TunerSample,
    dt_s: f64,
) -> Option<Finished> {
    if rec.plan.push(s.ref_m) == Cut::Restart && rec.start.is_some() {
        // Motion starts: the window restarts here, shorter ([`WindowPlan`]); what it held
        // (mostly the rest before) is dropped, and reported as a restart.
        tracing::debug!(
            window = rec.index,
            t_s = s.t_s,
            ticks = rec.plan.current_ticks(),
            "motion starts: the first window of motion begins"
        );
        rec.drop_partial(s.t_s);
    }
    if rec.start.is_some() && rec.gains != Some(s.gains) {
        // The gains changed (a blend, a switch, a rollback): what the window holds so far
        // says nothing about one gain set, so it restarts here; after a blend it starts on
        // the first tick with the new gains.
        rec.drop_partial(s.t_s);
    }
    if rec.start.is_none() {
        rec.gains = Some(s.gains);
        rec.settled = true;
        rec.start = Some((s.t_s, obs.estimate(&s.meas), s.pid.clone(), *obs.drive()));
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
    if rec.refs.len() < rec.plan.current_ticks() {
        return None;
    }
    rec.plan.window_ended();
    let n = rec.plan.window_ticks();
    let (t0_s, initial, pid, drive) = rec.start.take()?;
    let w = WindowData {
        index: rec.index,
        t0_s,
        initial,
        pid,
        drive,
        reference_m: std::mem::replace(&mut rec.refs, Vec::with_capacity(n)),
        ps_pa: std::mem::replace(&mut rec.ps, Vec::with_capacity(n)),
        fext_n: std::mem::replace(&mut rec.fext, Vec::with_capacity(n)),
    };
    rec.index += 1;
    let out = Finished {
        moving: moving(&w.reference_m),
        window: w,
        real_ise: rec.ise,
        tracking: rec.all_tracking,
        gains: if rec.settled { rec.gains } else { None },
        real_m: std::mem::replace(&mut rec.xs, Vec::with_capacity(n)),
        t_end_s: s.t_s,
    };
    rec.ise = 0.0;
    rec.all_tracking = true;
    Some(out)
}

/// Sizes each search to the window: the budget that the evaluation rate of the last search
/// (wall time, rests included) fits into `pace` of a window, between [`SearchBudget::MIN`] and
/// the settings' budget. After a search that ended within its share the budget moves halfway
/// towards that, so one fast search does not double the next one; after one that overran its
/// share it moves all the way down at once, since an evaluation's cost varies by 40× between
/// a candidate the margin at rest rejects and one run on the whole window, and a search that
/// runs past the next window's end skips it. A paced search also has a deadline
/// ([`SearchBudget::deadline_s`]), at which it ends with the best it has found: the budget
/// aims the search at its share, the deadline holds it to the window when the aim is off.
/// With `pace` 0 the budget is fixed and there is no deadline.
#[derive(Debug, Clone, PartialEq)]
struct SearchBudget {
    budget: usize,
    max: usize,
    target_s: f64,
    deadline_s: Option<f64>,
}

impl SearchBudget {
    /// The smallest paced budget: a BF-PSO colony's first batch and a few steps.
    const MIN: usize = 40;
    /// The first search's budget, before any rate is known.
    const FIRST: usize = 150;
    /// A paced search's deadline, as a share of the window: a search that starts as its
    /// window ends and stops here leaves a tenth of the next window for its decision, so
    /// the next window is judged (unless the decision blends new gains into it).
    const DEADLINE_SHARE: f64 = 0.9;

    fn new(max: usize, pace: f64, window_s: f64) -> Self {
        let paced = pace > 0.0;
        Self {
            budget: if paced { Self::FIRST.min(max) } else { max },
            max,
            target_s: if paced { pace * window_s } else { 0.0 },
            deadline_s: paced.then(|| Self::DEADLINE_SHARE.max(pace) * window_s),
        }
    }

    fn budget(&self) -> usize {
        self.budget
    }

    /// How long a search may run before it ends with its best so far \[s\] (None: unpaced,
    /// it runs its budget out).
    fn deadline_s(&self) -> Option<f64> {
        self.deadline_s
    }

    /// A search made `evaluations` in `wall_s`.
    fn observe(&mut self, evaluations: usize, wall_s: f64) {
        if self.target_s <= 0.0 || evaluations == 0 || wall_s.is_nan() || wall_s <= 0.0 {
            return;
        }
        let fits = evaluations as f64 / wall_s * self.target_s;
        let next = if wall_s > self.target_s {
            fits
        } else {
            0.5 * (self.budget as f64 + fits)
        };
        self.budget = (next as usize).clamp(Self::MIN.min(self.max), self.max);
    }
}

/// How a window's search was set up: recorded with it, so that it can be replayed as it ran.
struct SearchRun {
    warm: Vec<Gains>,
    budget: usize,
}

/// Judges one window with [`judge`] (the one search of the live and the offline tuner).
fn search(
    p: &TunerParts,
    runner: &DutyLimited<ThreadedRunner>,
    window: &WindowData,
    budget_evals: usize,
    warm_starts: Vec<Gains>,
    deadline: Deadline<'_>,
) -> Judged {
    let settings = SearchSettings {
        algo: p.settings.algo.clone(),
        bounds: p.settings.bounds,
        budget_evals,
        seed: p.settings.seed,
        record_rejections: false,
        warm_starts,
    };
    let linear = p.switch.config().linear;
    let current = p.switch.target();
    let judged = judge(
        &p.shadow,
        window,
        runner,
        &settings,
        linear,
        current,
        Live {
            cancel: Some(&p.stop),
            deadline: Some(deadline),
            progress: Some(&p.status.progress),
        },
    );
    if let Some(e) = &judged.search_error {
        tracing::warn!("tuner search failed: {e}");
    }
    judged
}

fn decide(p: &mut TunerParts, fin: &Finished, f: Judged, now_t_s: f64, how: SearchRun) {
    let (window, real_ise, real_m) = (&fin.window, fin.real_ise, &fin.real_m);
    let decimate = |v: &[f64]| v.iter().step_by(TRACE_DECIMATION).copied().collect();
    let g = |g: Gains| [g.k1, g.k2, g.k3];
    let convergence = f
        .history
        .iter()
        .filter(|h| h.1.is_finite())
        .map(|&(n, c)| [n as f64, c])
        .collect();
    let trace = ShadowWindow {
        window: window.index,
        t0_s: window.t0_s,
        dt_s: p.settings.dt_s * TRACE_DECIMATION as f64,
        gains: g(p.switch.target()),
        ref_m: decimate(&window.reference_m),
        real_m: decimate(real_m),
        shadow_m: decimate(&f.current_shadow_m),
        shadow_ise_m2s: f
            .current_shadow_ise_m2s
            .is_finite()
            .then_some(f.current_shadow_ise_m2s),
        real_ise_m2s: real_ise,
        convergence,
    };
    let mut judged = window.to_record(real_ise, now_t_s, p.switch.target());
    judged.warm_starts = how.warm;
    judged.budget_evals = Some(how.budget as u64);
    judged.deadline_evals = f.deadline_evals.map(|n| n as u64);
    let report = f.report(window.index, now_t_s, real_ise);
    let entry = p.switch.decide(now_t_s, &report);
    p.status.mark(WindowMark {
        window: window.index,
        t0_s: window.t0_s,
        t_s: fin.t_end_s,
        fate: WindowFate::Judged(entry.outcome),
    });
    if matches!(
        entry.outcome,
        SwitchOutcome::Switched | SwitchOutcome::RolledBack
    ) && p.switch_tx.push(p.switch.clone()).is_err()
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
        outcome: entry.outcome,
        evaluations: f.evaluations as u64,
        rejected: f.counts.rejected(),
    };
    let _ = p.reports.send(TunerMessage::Judged(Box::new(TunerOutput {
        report: tr,
        entry,
        trace,
        judged,
    })));
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::control::{Pid, PidConfig};
    use crate::hydraulics::HydraulicParams;
    use crate::plant::Measurement;

    fn sample(k: usize, gains: Gains) -> TunerSample {
        let t_s = k as f64 * 1e-3;
        TunerSample {
            t_s,
            ref_m: 0.5 + 0.01 * t_s,
            meas: Measurement {
                x_m: 0.5,
                v_mps: 0.0,
                p1_pa: 5e6,
                p2_pa: 5e6,
                ps_pa: 14e6,
                us_v: 0.0,
                force_n: 0.0,
                force_saturated: false,
            },
            u_v: 0.0,
            pid: Pid::new(PidConfig::default()),
            tracking: true,
            gains,
        }
    }

    #[test]
    fn a_window_restarts_where_the_gains_change_and_holds_one_gain_set() {
        let mut obs = StateObserver::new(HydraulicModel::new(HydraulicParams::default()));
        let n = 100;
        let mut rec = Recorder::new(n, 0, 1e-3);
        let (a, b) = (
            Gains::from_array([33.0, 0.3, 0.03]),
            Gains::from_array([100.0, 1.0, 0.1]),
        );
        let mut finished = Vec::new();
        // 60 ticks of A, a 20-tick blend (the gains change every tick), then B.
        for k in 0..300 {
            let g = match k {
                0..60 => a,
                60..80 => Gains::from_array([33.0 + k as f64, 0.3, 0.03]),
                _ => b,
            };
            if let Some(f) = record(&mut rec, &mut obs, &sample(k, g), 1e-3) {
                finished.push(f);
            }
        }
        // The partial window of A and the blend's ticks are dropped, counted once; the
        // windows after hold B throughout, the first starting on B's first tick.
        assert_eq!(rec.restarts, 1);
        assert_eq!(rec.dropped.len(), 1);
        assert_eq!(rec.dropped[0].window, 0);
        assert_eq!(finished.len(), 2);
        for f in &finished {
            assert_eq!(f.gains, Some(b));
            assert_eq!(f.window.reference_m.len(), n);
        }
        assert!(
            (finished[0].window.t0_s - 0.080).abs() < 1e-12,
            "{}",
            finished[0].window.t0_s
        );
        assert_eq!(finished[0].window.index, 0);
        assert_eq!(finished[1].window.index, 1);
    }

    #[test]
    fn the_first_window_of_motion_starts_with_it_and_is_shorter() {
        let mut obs = StateObserver::new(HydraulicModel::new(HydraulicParams::default()));
        let mut rec = Recorder::new(100, 40, 1e-3);
        let g = Gains::from_array([33.0, 0.3, 0.03]);
        let mut finished = Vec::new();
        // Still at 0.5 m for 150 ticks, then 2 mm per tick: past the 1 mm band at tick 151.
        for k in 0..400 {
            let mut s = sample(k, g);
            s.ref_m = 0.5 + 2e-3 * k.saturating_sub(150) as f64;
            if let Some(f) = record(&mut rec, &mut obs, &s, 1e-3) {
                finished.push(f);
            }
        }
        let lens: Vec<usize> = finished
            .iter()
            .map(|f| f.window.reference_m.len())
            .collect();
        // A still window, then the 51 still ticks since are dropped at the start of motion
        // (reported as a restart); the first window of motion (40 ticks from tick 151),
        // then whole ones.
        assert_eq!(lens, vec![100, 40, 100, 100], "{lens:?}");
        assert!(!finished[0].moving);
        assert!((finished[1].window.t0_s - 0.151).abs() < 1e-12);
        assert!(finished[1..].iter().all(|f| f.moving && f.gains == Some(g)));
        assert_eq!(rec.restarts, 1);
        assert_eq!(rec.dropped.len(), 1);
        assert!((rec.dropped[0].t0_s - 0.100).abs() < 1e-12);
        assert!((rec.dropped[0].t_s - 0.151).abs() < 1e-12);
    }

    #[test]
    fn the_pacer_fits_the_budget_into_its_share_of_the_window() {
        // 2 s windows, 60 % of them: 1.2 s. At 250 evaluations/s that is 300.
        let mut p = SearchBudget::new(2000, 0.6, 2.0);
        assert_eq!(p.budget(), SearchBudget::FIRST);
        // Its deadline is nine tenths of the window (a larger pace moves it out).
        assert_eq!(p.deadline_s(), Some(1.8));
        assert_eq!(SearchBudget::new(2000, 0.95, 2.0).deadline_s(), Some(1.9));
        p.observe(150, 0.6);
        assert_eq!(p.budget(), (150 + 300) / 2);
        for _ in 0..20 {
            let b = p.budget();
            p.observe(b, b as f64 / 250.0);
        }
        assert!((299..=300).contains(&p.budget()), "{}", p.budget());
        // A search that overran its share (a busy machine, or costlier candidates) takes the
        // budget down to what that rate fits at once, and never below MIN.
        let b = p.budget();
        p.observe(b, 2.4);
        assert_eq!(p.budget(), b / 2);
        p.observe(p.budget(), 60.0);
        assert_eq!(p.budget(), SearchBudget::MIN);
        // Within its share, it rises halfway.
        let b = p.budget();
        p.observe(b, b as f64 / 250.0);
        assert_eq!(p.budget(), (b + 300) / 2);
        // A fast machine is capped at the settings' budget.
        for _ in 0..20 {
            p.observe(p.budget(), 1e-3);
        }
        assert_eq!(p.budget(), 2000);
        // Nothing measured, nothing learnt.
        p.observe(0, 1.0);
        p.observe(10, 0.0);
        assert_eq!(p.budget(), 2000);
    }

    #[test]
    fn without_pace_every_search_has_the_whole_budget() {
        let mut p = SearchBudget::new(2000, 0.0, 2.0);
        assert_eq!(p.budget(), 2000);
        assert_eq!(p.deadline_s(), None);
        p.observe(2000, 20.0);
        assert_eq!(p.budget(), 2000);
    }
}
