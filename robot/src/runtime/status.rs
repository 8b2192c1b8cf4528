//! What the live tuner is doing, written by its thread and read by the loop (the search flag
//! that splits its lateness), the publisher (the operator's tuner state, the status line)
//! and the station's summary.

use std::collections::VecDeque;
use std::sync::Mutex;
use std::sync::atomic::{AtomicU64, Ordering};

use teleop_common::msg::{MAX_TUNER_FATES, TunerState, WindowMark};
use teleop_common::schema::WindowCounts;

use crate::tuning::core::TunerCore;
use crate::tuning::cost::SearchProgress;
use crate::tuning::filtration::FiltrationCounts;

/// What the tuner is doing.
#[derive(Debug, Default)]
pub struct TunerStatus {
    /// The window being searched, plus one (0: no search running): one lock-free value the
    /// loop, the status line and the operator's tuner state all read.
    searching: AtomicU64,
    /// Searches decided.
    pub searches: AtomicU64,
    /// Searches cancelled by a stop request.
    pub cancelled: AtomicU64,
    /// Decided searches that ended at their deadline.
    pub at_deadline: AtomicU64,
    /// The running (else the last) search's evaluations and best shadow ISE so far.
    pub progress: SearchProgress,
    /// The core's counts and the window strip.
    shared: Mutex<Shared>,
}

/// What [`TunerStatus`] keeps behind its lock.
#[derive(Debug, Default)]
struct Shared {
    /// Loop time of the newest sample taken \[s\].
    t_s: f64,
    /// The running (else the last) search's budget.
    budget: u64,
    /// The last [`MAX_TUNER_FATES`] windows' fates, oldest first.
    recent: VecDeque<WindowMark>,
    /// The windows so far: judged, skipped by reason, restarted.
    windows: WindowCounts,
    /// The decided searches' filtration counts, summed.
    filtration: FiltrationCounts,
}

impl TunerStatus {
    fn with<T>(&self, f: impl FnOnce(&mut Shared) -> T) -> T {
        // A panic while updating leaves the figures as they were: still the best there are.
        match self.shared.lock() {
            Ok(mut g) => f(&mut g),
            Err(poisoned) => f(&mut poisoned.into_inner()),
        }
    }

    /// The windows so far.
    pub fn window_counts(&self) -> WindowCounts {
        self.with(|s| s.windows)
    }

    /// The decided searches' filtration counts, summed over the run.
    pub fn filtration_counts(&self) -> FiltrationCounts {
        self.with(|s| s.filtration)
    }

    /// The window being searched, if a search is running.
    pub fn searching(&self) -> Option<u64> {
        self.searching.load(Ordering::Acquire).checked_sub(1)
    }

    /// A search of `window` with `budget` evaluations starts (None: it ended).
    pub fn set_searching(&self, window: Option<u64>, budget: usize) {
        if window.is_some() {
            self.progress.reset();
            self.with(|s| s.budget = budget as u64);
        }
        self.searching
            .store(window.map_or(0, |w| w.saturating_add(1)), Ordering::Release);
    }

    /// The core's figures after it took samples up to `t_s`, and the fates of the windows
    /// it has just ended.
    pub fn update(&self, core: &TunerCore, t_s: f64, marks: impl IntoIterator<Item = WindowMark>) {
        self.searches.store(core.searches(), Ordering::Release);
        self.at_deadline
            .store(core.searches_at_deadline(), Ordering::Release);
        self.with(|s| {
            s.t_s = t_s;
            s.windows = core.counts();
            s.filtration = core.filtration_counts();
            for m in marks {
                if s.recent.len() == MAX_TUNER_FATES {
                    s.recent.pop_front();
                }
                s.recent.push_back(m);
            }
        });
    }

    /// The live tuner's state for the operator, with the loop's period `period_s`.
    pub fn state(&self, period_s: f64) -> TunerState {
        self.with(|s| TunerState {
            t_s: s.t_s,
            period_s,
            searching: self.searching(),
            evaluations: self.progress.evaluations(),
            budget: s.budget,
            best_shadow_ise_m2s: self.progress.best_ise_m2s(),
            finished: s.windows.finished,
            judged: s.windows.judged,
            recent: s.recent.iter().copied().collect(),
        })
    }
}
