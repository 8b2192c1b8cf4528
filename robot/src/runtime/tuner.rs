//! The tuner thread: a thin driver of the intelligent controller's core
//! ([`TunerCore`], the same one offline `tune` drives). It takes the loop's samples from a
//! wait-free queue into the core, runs each window's search in wall time (sized to the
//! window by `SearchBudget`, ended at its deadline, cancelled at a stop request), hands the
//! switch's new state to the loop through another wait-free queue and the core's records
//! to the publisher. It never touches the plant and never blocks the loop: while it
//! searches, samples wait in the queue, and the windows that end meanwhile are skipped by
//! the core's own rule.

use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::mpsc;
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use teleop_common::shutdown::StopRequests;

use super::pool::{DutyLimited, ThreadedRunner};
use super::priority::lower_priority;
use super::status::TunerStatus;
use crate::tuning::core::{ModelSwap, SearchJob, TunerCore, TunerRecord};
use crate::tuning::cost::Deadline;
use crate::tuning::sample::LoopSample;
use crate::tuning::search::Live;
use crate::tuning::switch::IntelligentSwitch;

/// How the live tuner spends wall time.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LiveSettings {
    /// Each search's share of a window, [0, 1) (`SearchBudget`); 0: every search has the
    /// core's whole budget and no deadline.
    pub pace: f64,
    /// Threads for the shadow's batches.
    pub threads: usize,
    /// Most of the wall time the search may be busy, (0, 1].
    pub busy_frac: f64,
}

/// The tuner thread's parts.
#[derive(Debug)]
pub struct TunerParts {
    /// The core: windows, shadow, search, switch.
    pub core: TunerCore,
    /// Samples from the loop (through the publisher's fan-out).
    pub rx: rtrb::Consumer<LoopSample>,
    /// New switch states to the loop.
    pub switch_tx: rtrb::Producer<IntelligentSwitch>,
    /// The core's records to the publisher.
    pub reports: mpsc::Sender<TunerRecord>,
    /// Wall-time settings.
    pub settings: LiveSettings,
    /// Set to stop: a search in progress is cancelled between evaluations and the thread
    /// ends.
    pub stop: Arc<AtomicBool>,
    /// What the tuner is doing, for the station's status.
    pub status: Arc<TunerStatus>,
    /// A panic of this thread asks the station to stop.
    pub requests: StopRequests,
    /// New shadow parameters from online re-identification, if it is on: given to the core,
    /// which puts them in between searches.
    pub swaps: Option<mpsc::Receiver<ModelSwap>>,
}

/// How long the thread rests when no sample came.
const IDLE: Duration = Duration::from_millis(5);

/// Starts the tuner thread; it returns the number of searches decided.
pub fn spawn(p: TunerParts) -> std::io::Result<JoinHandle<u64>> {
    std::thread::Builder::new()
        .name("tuner".into())
        .spawn(move || {
            let _guard = p.requests.panic_guard("tuner");
            // The search must not compete with the loop, Zenoh's threads and the publisher
            // for the cores; its batch workers inherit the policy.
            lower_priority();
            Driver::new(p).run()
        })
}

/// The thread's state.
struct Driver {
    p: TunerParts,
    runner: DutyLimited<ThreadedRunner>,
    pacer: SearchBudget,
    /// Loop time of the newest sample taken \[s\].
    latest_t_s: f64,
}

impl Driver {
    fn new(p: TunerParts) -> Self {
        let s = p.core.settings();
        let window_s = s.window_ticks.max(2) as f64 * s.dt_s;
        let pacer = SearchBudget::new(s.search.budget_evals, p.settings.pace, window_s);
        let runner = DutyLimited::new(
            ThreadedRunner::new(p.settings.threads),
            p.settings.busy_frac,
        );
        Self {
            p,
            runner,
            pacer,
            latest_t_s: 0.0,
        }
    }

    fn run(mut self) -> u64 {
        while !self.p.stop.load(Ordering::Acquire) {
            if let Some(swap) = self.p.swaps.as_ref().and_then(|rx| rx.try_iter().last()) {
                self.p.core.swap_model(swap);
            }
            let got = self.drain();
            if let Some(job) = self.p.core.take_search(self.pacer.budget())
                && !self.search_and_decide(job)
            {
                break;
            }
            if !got {
                std::thread::sleep(IDLE);
            }
        }
        self.p.core.searches()
    }

    /// Takes every queued sample into the core and hands its records out; whether any came.
    fn drain(&mut self) -> bool {
        let mut got = false;
        while let Ok(s) = self.p.rx.pop() {
            got = true;
            self.latest_t_s = s.t_s;
            self.p.core.push(&s);
        }
        self.hand_out();
        got
    }

    /// The core's new records to the publisher, its figures to the status.
    fn hand_out(&mut self) {
        let records = self.p.core.take_records();
        let marks: Vec<_> = records.iter().filter_map(TunerRecord::mark).collect();
        self.p.status.update(&self.p.core, self.latest_t_s, marks);
        for r in records {
            if let TunerRecord::Skipped(w) = &r {
                tracing::debug!(window = w.window, reason = ?w.reason, "tuner skipped a window");
            }
            let _ = self.p.reports.send(r);
        }
    }

    /// Searches `job`'s window in wall time, then decides on it once the samples that came
    /// meanwhile are taken (the windows among them are skipped: a search was running);
    /// false when the search was cancelled (the station is ending).
    fn search_and_decide(&mut self, job: SearchJob) -> bool {
        let status = Arc::clone(&self.p.status);
        status.set_searching(Some(job.window().index), job.budget_evals());
        let started = Instant::now();
        let deadline_s = self.pacer.deadline_s();
        let out_of_time = |_: u64| deadline_s.is_some_and(|d| started.elapsed().as_secs_f64() >= d);
        let judged = self.p.core.search(
            &job,
            &self.runner,
            Live {
                cancel: Some(&self.p.stop),
                deadline: Some(Deadline(&out_of_time)),
                progress: Some(&status.progress),
            },
        );
        if let Some(e) = &judged.search_error {
            tracing::warn!("tuner search failed: {e}");
        }
        // The rate in evaluations of a whole window: one on the shorter first window of
        // motion costs less.
        let window_ticks = self.p.core.settings().window_ticks.max(2);
        let whole_window_evals = judged.evaluations * window_ticks / job.ticks().max(1);
        self.pacer
            .observe(whole_window_evals, started.elapsed().as_secs_f64());
        status.set_searching(None, 0);
        if judged.cancelled {
            // The station is ending: no decision on a cut search.
            status.cancelled.fetch_add(1, Ordering::AcqRel);
            self.p.core.abandon(job, &judged);
            return false;
        }
        // The search took wall time: the loop has moved on. The samples that came meanwhile
        // go in first, so the decision (and its blend) is made now, not in the past.
        self.drain();
        let decision = self.p.core.decide(job, judged);
        if decision.target_changed && self.p.switch_tx.push(self.p.core.switch().clone()).is_err() {
            tracing::warn!("switch queue full: decision not delivered to the loop");
        }
        self.hand_out();
        true
    }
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

#[cfg(test)]
mod tests {
    use super::*;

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
