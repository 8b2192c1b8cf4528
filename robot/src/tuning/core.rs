//! The intelligent controller's core (paper §4): the one state machine that the live tuner
//! thread (`runtime::tuner`, in wall time) and offline `tune` ([`super::offline`], in
//! simulated time) both drive, so a window is cut, skipped, searched and decided by one set
//! of rules wherever it runs. Pure: it takes the loop's samples ([`LoopSample`]) and returns
//! its records ([`TunerRecord`]) as values; it reads no clock and starts no thread. The
//! driver chooses each search's budget and deadline (the live one from the wall clock) and
//! runs it when it likes; the core only sees the order of samples, searches and decisions.
//!
//! The rules, in the order a tick meets them:
//! - **Restart.** A window restarts at the tick where the reference starts to move after a
//!   rest ([`super::onset::WindowPlan`]: that first window of motion is `onset_ticks` long) and at the
//!   tick where the gains change (a blend, a switch, a rollback), so each window holds one
//!   gain set; the part it held is dropped ([`WindowRestarted`] when it held more than a tick).
//! - **Skip.** A window that ends while a search is out is skipped (`Searching`), as is one
//!   the servo did not track throughout (`NotTracking`) and one whose gains are not the
//!   switch's target (`Blend`: a decision the loop has not applied yet). A window waiting for
//!   its search is skipped (`Searching`) when a newer one ends before the driver takes it.
//! - **Search.** [`TunerCore::take_search`] hands the waiting window out with its warm starts
//!   (the switch's target, then the last search's best); [`TunerCore::search`] judges it
//!   ([`search::judge`], seeded by [`search::window_seed`]).
//! - **Decide.** [`TunerCore::decide`] asks the switch at the end of the newest tick taken,
//!   records the window, and then puts in a model waiting from re-identification
//!   ([`TunerCore::swap_model`]): the shadow changes only between searches.

use teleop_common::msg::{SwitchOutcome, TuningReport, WindowFate, WindowMark};
use teleop_common::schema::{
    JudgedWindow, ShadowWindow, SkipReason, WindowCounts, WindowRestarted, WindowSkipped, moving,
};

use super::filtration::FiltrationCounts;
use super::optim::{Bounds, OptimError};
use super::recorder::{Finished, WindowRecorder};
use super::sample::LoopSample;
use super::search::{self, Judged, Live, SearchSettings};
use super::shadow::Shadow;
use super::switch::{IntelligentSwitch, LedgerEntry};
use super::window::WindowData;
use crate::control::{Gains, PidConfig};
use crate::hydraulics::{HydraulicModel, HydraulicParams, ModelOptions};
use crate::parallel::ParallelMap;

/// Every how many ticks [`ShadowWindow`] keeps a sample (5: 200 Hz at a 1 kHz loop).
pub const TRACE_DECIMATION: usize = 5;

/// How the core cuts and searches windows.
#[derive(Debug, Clone, PartialEq)]
pub struct CoreSettings {
    /// Window length \[ticks\] (at least 2).
    pub window_ticks: usize,
    /// Length of the first window after the reference starts to move from rest \[ticks\]
    /// ([`super::onset::WindowPlan`]); 0 keeps every window whole.
    pub onset_ticks: usize,
    /// The control period \[s\].
    pub dt_s: f64,
    /// The search: optimiser, bounds, seed, the most evaluations any search may make. Its
    /// warm starts are the core's own.
    pub search: SearchSettings,
}

/// New shadow parameters from re-identification.
#[derive(Debug, Clone)]
pub struct ModelSwap {
    /// The shadow's parameters.
    pub params: HydraulicParams,
    /// Their version (swaps so far).
    pub version: u64,
}

/// What the core records.
#[derive(Debug, Clone, PartialEq)]
pub enum TunerRecord {
    /// A window judged.
    Judged(Box<JudgedRecord>),
    /// A window not judged, and why.
    Skipped(WindowSkipped),
    /// A partial window dropped (a start of motion, or the gains changed inside it).
    Restarted(WindowRestarted),
}

impl TunerRecord {
    /// The window's fate for the operator's strip, if the record ends a window.
    pub fn mark(&self) -> Option<WindowMark> {
        match self {
            Self::Judged(j) => Some(WindowMark {
                window: j.judged.window,
                t0_s: j.judged.t0_s,
                t_s: j.t_end_s,
                fate: WindowFate::Judged(j.entry.outcome),
            }),
            Self::Skipped(w) => Some(WindowMark {
                window: w.window,
                t0_s: w.t0_s,
                t_s: w.t_s,
                fate: w.reason.into(),
            }),
            Self::Restarted(_) => None,
        }
    }
}

/// A judged window: what the operator is sent, the ledger line, what is recorded.
#[derive(Debug, Clone, PartialEq)]
pub struct JudgedRecord {
    /// The report sent to the operator.
    pub report: TuningReport,
    /// The switch's ledger line.
    pub entry: LedgerEntry,
    /// The window's reference, real and shadow positions and the search's convergence.
    pub trace: ShadowWindow,
    /// The window as the search saw it, to replay it.
    pub judged: JudgedWindow,
    /// The judgement itself (estimates, the search's counts, convergence, candidates).
    pub search: Judged,
    /// The end of the window's last tick \[s\].
    pub t_end_s: f64,
    /// The shadow's model version the window was judged on (0: the starting parameters).
    pub model_version: u64,
}

/// A window handed out for its search.
#[derive(Debug, Clone)]
pub struct SearchJob {
    finished: Finished,
    warm_starts: Vec<Gains>,
    budget_evals: usize,
}

impl SearchJob {
    /// The window to search.
    pub fn window(&self) -> &WindowData {
        &self.finished.window
    }

    /// The most evaluations its search may make.
    pub fn budget_evals(&self) -> usize {
        self.budget_evals
    }

    /// Its ticks.
    pub fn ticks(&self) -> usize {
        self.finished.window.len()
    }
}

/// What a decision did to the switch.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Decision {
    /// The switch's outcome.
    pub outcome: SwitchOutcome,
    /// The switch's target changed: the loop must get the new switch.
    pub target_changed: bool,
}

/// A hook that may replace the switch's decision at a window's end (tests: forced
/// proposals): given the window number, the switch and the time, it returns its own entry.
pub type ForceHook<'a> = dyn FnMut(u64, &mut IntelligentSwitch, f64) -> Option<LedgerEntry> + 'a;

/// The core: window cutting, the skip and restart rules, the search, the decision, the
/// ledger and the model swap.
#[derive(Debug, Clone)]
pub struct TunerCore {
    settings: CoreSettings,
    shadow: Shadow,
    switch: IntelligentSwitch,
    recorder: WindowRecorder,
    /// The newest finished window waiting for its search.
    pending: Option<Finished>,
    /// A search is out: handed to the driver and not yet decided.
    searching: bool,
    /// The last search's best.
    last_best: Option<Gains>,
    /// The end of the newest tick taken \[s\].
    now_s: f64,
    /// A model waiting for the search under way to end.
    swap: Option<ModelSwap>,
    model_version: u64,
    counts: WindowCounts,
    filtration: FiltrationCounts,
    at_deadline: u64,
    records: Vec<TunerRecord>,
}

impl TunerCore {
    /// A core judging on `shadow` for `switch`. Bad search bounds or optimiser parameters are
    /// refused here, before any window.
    pub fn new(
        settings: CoreSettings,
        shadow: Shadow,
        switch: IntelligentSwitch,
    ) -> Result<Self, OptimError> {
        let b = settings.search.bounds;
        Bounds::new(b.lo.to_vec(), b.hi.to_vec())?;
        if let Some(a) = &settings.search.algo {
            a.validate()?;
        }
        let recorder = WindowRecorder::new(
            settings.window_ticks.max(2),
            settings.onset_ticks,
            settings.dt_s,
        );
        Ok(Self {
            settings,
            shadow,
            switch,
            recorder,
            pending: None,
            searching: false,
            last_best: None,
            now_s: 0.0,
            swap: None,
            model_version: 0,
            counts: WindowCounts::default(),
            filtration: FiltrationCounts::default(),
            at_deadline: 0,
            records: Vec::new(),
        })
    }

    /// The switch (the loop runs a copy, sent after each decision that changes its target).
    pub fn switch(&self) -> &IntelligentSwitch {
        &self.switch
    }

    /// The shadow the searches run on.
    pub fn shadow(&self) -> &Shadow {
        &self.shadow
    }

    /// The settings.
    pub fn settings(&self) -> &CoreSettings {
        &self.settings
    }

    /// The windows so far: judged, skipped by reason, restarted.
    pub fn counts(&self) -> WindowCounts {
        self.counts
    }

    /// The decided searches' filtration counts, summed.
    pub fn filtration_counts(&self) -> FiltrationCounts {
        self.filtration
    }

    /// Searches decided.
    pub fn searches(&self) -> u64 {
        self.counts.judged
    }

    /// Decided searches that ended at their deadline.
    pub fn searches_at_deadline(&self) -> u64 {
        self.at_deadline
    }

    /// Swaps of the shadow's model so far.
    pub fn model_version(&self) -> u64 {
        self.model_version
    }

    /// The end of the newest tick taken \[s\].
    pub fn now_s(&self) -> f64 {
        self.now_s
    }

    /// Whether a search is out.
    pub fn is_searching(&self) -> bool {
        self.searching
    }

    /// Takes one tick of the loop.
    pub fn push(&mut self, s: &LoopSample) {
        self.now_s = s.t_s + self.settings.dt_s;
        let before = self.recorder.dropped.len();
        let finished = self.recorder.push(s, self.settings.dt_s);
        for w in self.recorder.dropped.drain(before..) {
            self.counts.restarted += 1;
            self.records.push(TunerRecord::Restarted(w));
        }
        if let Some(f) = finished {
            self.finished(f);
        }
    }

    /// The records made since the last call, oldest first.
    pub fn take_records(&mut self) -> Vec<TunerRecord> {
        std::mem::take(&mut self.records)
    }

    /// Hands the waiting window out for its search, with at most `budget_evals` evaluations
    /// (and never more than the settings'); a search is then out until [`Self::decide`] or
    /// [`Self::abandon`].
    pub fn take_search(&mut self, budget_evals: usize) -> Option<SearchJob> {
        let finished = self.pending.take()?;
        self.searching = true;
        let current = self.switch.target();
        let warm_starts = std::iter::once(current)
            .chain(self.last_best.filter(|b| *b != current))
            .collect();
        Some(SearchJob {
            finished,
            warm_starts,
            budget_evals: budget_evals.min(self.settings.search.budget_evals),
        })
    }

    /// Judges `job`'s window on the shadow: the estimates, then the search, cancelled, ended
    /// at its deadline and watched through `live`.
    pub fn search(&self, job: &SearchJob, runner: &dyn ParallelMap, live: Live<'_>) -> Judged {
        let settings = SearchSettings {
            warm_starts: job.warm_starts.clone(),
            budget_evals: job.budget_evals,
            ..self.settings.search.clone()
        };
        search::judge(
            &self.shadow,
            &job.finished.window,
            runner,
            &settings,
            self.switch.config().linear,
            self.switch.target(),
            live,
        )
    }

    /// Ends `job` without a decision (its search was cancelled).
    pub fn abandon(&mut self, job: SearchJob, judged: &Judged) {
        drop(job);
        self.searching = false;
        self.last_best = judged.best.map(|b| b.gains()).or(self.last_best);
        self.apply_swap();
    }

    /// The switch's decision on `job`'s window at the end of the newest tick taken.
    pub fn decide(&mut self, job: SearchJob, judged: Judged) -> Decision {
        self.decide_with(job, judged, &mut |_, _, _| None)
    }

    /// As [`Self::decide`], with `hook` asked first for a decision of its own.
    pub fn decide_with(
        &mut self,
        job: SearchJob,
        judged: Judged,
        hook: &mut ForceHook<'_>,
    ) -> Decision {
        let before = self.switch.target();
        let record = self.conclude(job, judged, hook);
        let decision = Decision {
            outcome: record.entry.outcome,
            target_changed: self.switch.target() != before,
        };
        self.records.push(TunerRecord::Judged(Box::new(record)));
        decision
    }

    /// Ends the search out with the switch's decision: the window's records, the counts, and
    /// then a waiting model put in.
    fn conclude(
        &mut self,
        job: SearchJob,
        judged: Judged,
        hook: &mut ForceHook<'_>,
    ) -> JudgedRecord {
        self.searching = false;
        self.last_best = judged.best.map(|b| b.gains()).or(self.last_best);
        self.counts.judge(job.finished.moving);
        self.filtration.add(&judged.counts);
        self.at_deadline += u64::from(judged.deadline_evals.is_some());
        let record = self.record(job, judged, hook);
        self.apply_swap();
        record
    }

    /// New shadow parameters: put in now, or when the search under way is decided.
    pub fn swap_model(&mut self, swap: ModelSwap) {
        self.swap = Some(swap);
        if !self.searching {
            self.apply_swap();
        }
    }

    /// Judges a recorded window again as it was judged live: its warm starts and budget, a
    /// search that ended at its deadline ending after as many evaluations, the decision at
    /// its recorded time. The core's own windows are not touched; a search must not be out.
    pub fn replay(
        &mut self,
        w: &JudgedWindow,
        pid: PidConfig,
        runner: &dyn ParallelMap,
    ) -> Option<JudgedRecord> {
        if self.searching {
            return None;
        }
        let p = self.shadow.model().params();
        let window = WindowData::from_record(w, pid, p.drive, p.valve.u_max_v);
        let job = SearchJob {
            finished: Finished {
                moving: moving(&window.reference_m),
                window,
                real_ise_m2s: w.real_ise_m2s,
                tracking: true,
                gains: w.gains,
                real_m: Vec::new(),
                t_end_s: w.decided_at_s,
            },
            warm_starts: w.warm_starts.clone(),
            budget_evals: w
                .budget_evals
                .map_or(self.settings.search.budget_evals, |b| b as usize),
        };
        self.searching = true;
        self.now_s = w.decided_at_s;
        let stop_at = |n: u64| w.deadline_evals.is_some_and(|d| n >= d);
        let judged = self.search(
            &job,
            runner,
            Live {
                deadline: Some(super::cost::Deadline(&stop_at)),
                ..Live::default()
            },
        );
        Some(self.conclude(job, judged, &mut |_, _, _| None))
    }

    fn apply_swap(&mut self) {
        let Some(swap) = self.swap.take() else {
            return;
        };
        let model = HydraulicModel::with_options(swap.params, ModelOptions::default());
        self.shadow = Shadow::new(model, *self.shadow.filtration());
        self.model_version = swap.version;
        tracing::debug!(version = swap.version, "shadow model swapped");
    }

    /// Where a finished window goes: skipped, or waiting for its search.
    fn finished(&mut self, f: Finished) {
        let reason = if self.searching {
            Some(SkipReason::Searching)
        } else if !f.tracking {
            Some(SkipReason::NotTracking)
        } else if f.gains != self.switch.target() {
            Some(SkipReason::Blend)
        } else {
            None
        };
        match reason {
            Some(r) => self.skip(&f, r),
            None => {
                if let Some(older) = self.pending.replace(f) {
                    self.skip(&older, SkipReason::Searching);
                }
            }
        }
    }

    fn skip(&mut self, f: &Finished, reason: SkipReason) {
        let w = WindowSkipped {
            window: f.window.index,
            t0_s: f.window.t0_s,
            t_s: f.t_end_s,
            moving: f.moving,
            reason,
        };
        self.counts.skip(&w);
        self.records.push(TunerRecord::Skipped(w));
    }

    /// The window's records, and the switch's decision.
    fn record(&mut self, job: SearchJob, f: Judged, hook: &mut ForceHook<'_>) -> JudgedRecord {
        let fin = job.finished;
        let window = &fin.window;
        let now_s = self.now_s;
        let g = |g: Gains| [g.k1, g.k2, g.k3];
        let decimate = |v: &[f64]| v.iter().step_by(TRACE_DECIMATION).copied().collect();
        let before = self.switch.target();
        let trace = ShadowWindow {
            window: window.index,
            t0_s: window.t0_s,
            dt_s: self.settings.dt_s * TRACE_DECIMATION as f64,
            gains: g(before),
            ref_m: decimate(&window.reference_m),
            real_m: decimate(&fin.real_m),
            shadow_m: decimate(&f.current_shadow_m),
            shadow_ise_m2s: f
                .current_shadow_ise_m2s
                .is_finite()
                .then_some(f.current_shadow_ise_m2s),
            real_ise_m2s: fin.real_ise_m2s,
            convergence: f
                .history
                .iter()
                .filter(|h| h.1.is_finite())
                .map(|&(n, c)| [n as f64, c])
                .collect(),
        };
        let mut judged = window.to_record(fin.real_ise_m2s, now_s, before);
        judged.warm_starts = job.warm_starts;
        judged.budget_evals = Some(job.budget_evals as u64);
        judged.deadline_evals = f.deadline_evals.map(|n| n as u64);
        let report = f.report(window.index, now_s, fin.real_ise_m2s);
        let entry = match hook(window.index, &mut self.switch, now_s) {
            Some(forced) => forced,
            None => self.switch.decide(now_s, &report),
        };
        let report = TuningReport {
            window: window.index,
            t_s: now_s,
            gains: g(self.switch.target()),
            candidate: f.best.map(|b| g(b.gains())),
            real_ise_m2s: fin.real_ise_m2s,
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
        JudgedRecord {
            report,
            entry,
            trace,
            judged,
            search: f,
            t_end_s: fin.t_end_s,
            model_version: self.model_version,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::parallel::Serial;
    use crate::tuning::filtration::FiltrationConfig;
    use crate::tuning::optim::Algo;
    use crate::tuning::sample::test_sample;
    use crate::tuning::switch::SwitchConfig;

    const DT: f64 = 1e-3;

    fn model() -> HydraulicModel {
        HydraulicModel::new(HydraulicParams::default())
    }

    /// A core with windows of `n` ticks (the first of motion `onset`), BF-PSO with `budget`.
    fn core(n: usize, onset: usize, budget: usize) -> TunerCore {
        TunerCore::new(
            CoreSettings {
                window_ticks: n,
                onset_ticks: onset,
                dt_s: DT,
                search: SearchSettings {
                    algo: Some(Algo::BfPso.default_params()),
                    bounds: super::super::cost::GainBounds::default(),
                    budget_evals: budget,
                    seed: 1,
                    record_rejections: false,
                    warm_starts: Vec::new(),
                },
            },
            Shadow::new(model(), FiltrationConfig::default()),
            IntelligentSwitch::new(SwitchConfig::default()),
        )
        .unwrap()
    }

    fn skipped(records: &[TunerRecord]) -> Vec<(u64, SkipReason)> {
        records
            .iter()
            .filter_map(|r| match r {
                TunerRecord::Skipped(w) => Some((w.window, w.reason)),
                _ => None,
            })
            .collect()
    }

    /// The skip rules: a window that ends while a search is out, one not tracked throughout,
    /// one whose gains are not the switch's target, and one a newer window overtook.
    #[test]
    fn windows_are_skipped_by_one_rule() {
        let n = 50;
        let mut c = core(n, 0, 40);
        let a = Gains::PAPER_A;
        let mut k = 0;
        let mut run = |c: &mut TunerCore, ticks: usize, f: &dyn Fn(&mut LoopSample)| {
            for _ in 0..ticks {
                let mut s = test_sample(k, a);
                f(&mut s);
                c.push(&s);
                k += 1;
            }
        };
        // Window 0 waits; window 1 ends before the driver takes it: 0 is overtaken.
        run(&mut c, 2 * n, &|_| {});
        assert_eq!(skipped(&c.take_records()), vec![(0, SkipReason::Searching)]);
        let job = c.take_search(40).unwrap();
        assert_eq!(job.window().index, 1);
        assert!(c.is_searching());
        // Window 2 ends while the search is out.
        run(&mut c, n, &|_| {});
        assert_eq!(skipped(&c.take_records()), vec![(2, SkipReason::Searching)]);
        let judged = c.search(&job, &Serial, Live::default());
        let d = c.decide(job, judged);
        assert!(!c.is_searching());
        let recs = c.take_records();
        assert!(matches!(recs.as_slice(), [TunerRecord::Judged(j)] if j.judged.window == 1));
        // Decided at the end of the newest tick taken (window 2's last), not window 1's.
        if let [TunerRecord::Judged(j)] = recs.as_slice() {
            assert!((j.report.t_s - 3.0 * n as f64 * DT).abs() < 1e-12);
            assert_eq!(j.report.outcome, d.outcome);
        }
        // Not tracked on one tick.
        run(&mut c, n, &|s| s.tracking = s.t_s < 0.17 || s.t_s > 0.171);
        assert_eq!(
            skipped(&c.take_records()),
            vec![(3, SkipReason::NotTracking)]
        );
        assert!(c.take_search(40).is_none());
        // Gains that are not the switch's target throughout (a decision not yet applied).
        let other = Gains::from_array([50.0, 0.5, 0.05]);
        for _ in 0..n {
            let s = test_sample(k, other);
            c.push(&s);
            k += 1;
        }
        let recs = c.take_records();
        let restarted = recs
            .iter()
            .filter(|r| matches!(r, TunerRecord::Restarted(_)))
            .count();
        assert_eq!(skipped(&recs), vec![(4, SkipReason::Blend)]);
        // The change from A to the other gains restarted nothing: the window began with it.
        assert_eq!(restarted, 0);
        let counts = c.counts();
        assert_eq!(
            (counts.finished, counts.judged, counts.skipped_searching),
            (5, 1, 2)
        );
        assert_eq!((counts.skipped_not_tracking, counts.skipped_blend), (1, 1));
    }

    /// A model from re-identification waits for the search under way, then goes in.
    #[test]
    fn the_shadow_changes_only_between_searches() {
        let n = 50;
        let mut c = core(n, 0, 40);
        for k in 0..n {
            c.push(&test_sample(k, Gains::PAPER_A));
        }
        let job = c.take_search(40).unwrap();
        let mut params = HydraulicParams::default();
        params.leakage.li_m3_per_s_pa *= 2.0;
        c.swap_model(ModelSwap {
            params: params.clone(),
            version: 1,
        });
        assert_eq!(c.model_version(), 0);
        assert_eq!(c.shadow().model().params(), &HydraulicParams::default());
        let judged = c.search(&job, &Serial, Live::default());
        c.decide(job, judged);
        assert_eq!(c.model_version(), 1);
        assert_eq!(c.shadow().model().params(), &params);
        // Between searches it goes in at once.
        c.swap_model(ModelSwap {
            params: HydraulicParams::default(),
            version: 2,
        });
        assert_eq!(c.model_version(), 2);
    }

    /// A judged window's record, replayed through the core, gives the same candidate,
    /// shadow ISE and decision.
    #[test]
    fn a_judged_window_replays_to_its_record() {
        let n = 300;
        let mut c = core(n, 0, 60);
        for k in 0..n {
            let mut s = test_sample(k, Gains::PAPER_A);
            s.ref_m = 0.5 + 0.02 * (k as f64 * DT * 6.0).sin();
            c.push(&s);
        }
        let job = c.take_search(60).unwrap();
        let judged = c.search(&job, &Serial, Live::default());
        c.decide(job, judged);
        let Some(TunerRecord::Judged(live)) = c.take_records().pop() else {
            panic!("no judged window");
        };
        let mut again = core(n, 0, 60);
        let r = again
            .replay(&live.judged, PidConfig::default(), &Serial)
            .unwrap();
        assert_eq!(r.report, live.report);
        assert_eq!(r.entry, live.entry);
        assert_eq!(r.search.best, live.search.best);
        assert_eq!(r.judged.warm_starts, live.judged.warm_starts);
    }
}
