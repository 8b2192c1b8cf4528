//! The judgement of one window, pure: the shadow's estimates for the linear and the current
//! gains, and one optimiser search for better gains, seeded by one rule. The live tuner
//! (`runtime::tuner`) and offline `tune` (`tuning::offline`, its replay of a recording's
//! windows too) both call [`judge`], so the same window and settings give the same candidate
//! wherever it is judged.

use std::sync::atomic::AtomicBool;

use super::cost::{Deadline, GainBounds, SearchProgress, ShadowCost};
use super::filtration::{Filtration, FiltrationCounts, Vetted};
use super::optim::{AlgoParams, Bounds, OptimError, StopReason};
use super::shadow::Shadow;
use super::switch::WindowReport;
use super::window::WindowData;
use crate::control::Gains;
use crate::parallel::ParallelMap;

/// How a window's search runs.
#[derive(Debug, Clone, PartialEq)]
pub struct SearchSettings {
    /// The optimiser; `None`: no search (the estimates only).
    pub algo: Option<AlgoParams>,
    /// The search box.
    pub bounds: GainBounds,
    /// Most shadow evaluations per search.
    pub budget_evals: usize,
    /// The run's seed; each window's search is seeded by [`window_seed`].
    pub seed: u64,
    /// Keep every rejected candidate (offline diagnostics).
    pub record_rejections: bool,
    /// The first members of the search's initial population (the live tuner's: the current
    /// gains and the last search's best), so that a short search goes on from where the last
    /// one stopped; empty: all drawn.
    pub warm_starts: Vec<Gains>,
}

/// The seed of window `window`'s search in a run seeded `seed`: one rule for the live tuner and
/// offline `tune`, so a window replayed offline is searched exactly as it was live.
pub fn window_seed(seed: u64, window: u64) -> u64 {
    seed.wrapping_mul(0x9E37_79B9_7F4A_7C15)
        .wrapping_add(window)
}

/// What the judgement of a window found.
#[derive(Debug, Clone, PartialEq)]
pub struct Judged {
    /// The best candidate the filtration vetted, if any.
    pub best: Option<Vetted>,
    /// Shadow evaluations the search made.
    pub evaluations: usize,
    /// The filtration's counts.
    pub counts: FiltrationCounts,
    /// (evaluations, best cost so far) after each batch that evaluated something.
    pub history: Vec<(usize, f64)>,
    /// Rejected candidates (only with `record_rejections`).
    pub rejected: Vec<Gains>,
    /// The search was cancelled (its result is not to be used).
    pub cancelled: bool,
    /// The search ended at its deadline after this many evaluations (its best stands).
    pub deadline_evals: Option<usize>,
    /// The search could not run (bad bounds or optimiser parameters): the estimates stand
    /// alone.
    pub search_error: Option<OptimError>,
    /// The shadow's ISE with the linear gains [m²·s] (∞: rejected).
    pub linear_ise_est_m2s: f64,
    /// The shadow's ISE with the current target gains [m²·s] (∞: rejected).
    pub current_shadow_ise_m2s: f64,
    /// The shadow's position with the current gains, per tick it ran \[m\].
    pub current_shadow_m: Vec<f64>,
}

impl Judged {
    /// The switch's input for this judgement of window `window`, ended at `t_end_s`, whose
    /// real ISE was `real_ise_m2s`.
    pub fn report(&self, window: u64, t_end_s: f64, real_ise_m2s: f64) -> WindowReport {
        WindowReport {
            window,
            t_end_s,
            real_ise_m2s,
            linear_ise_est_m2s: self.linear_ise_est_m2s,
            best: self.best,
            current_shadow_ise_m2s: Some(self.current_shadow_ise_m2s),
        }
    }
}

/// What a live search shares with its caller, each optional: a flag that cancels it between
/// evaluations, a deadline that ends it with what it found, and a progress record it keeps
/// after every batch.
#[derive(Debug, Clone, Copy, Default)]
pub struct Live<'a> {
    /// Ends the search once set.
    pub cancel: Option<&'a AtomicBool>,
    /// Ends the search, keeping its best, once passed.
    pub deadline: Option<Deadline<'a>>,
    /// Kept by the search.
    pub progress: Option<&'a SearchProgress>,
}

/// Judges `window`: the shadow's ISE with the `linear` and the `current` gains, then (with an
/// optimiser) a search seeded by [`window_seed`], cancelled and watched through `live`. Bad
/// settings (bounds, optimiser parameters) leave the search out ([`Judged::search_error`]).
pub fn judge(
    shadow: &Shadow,
    window: &WindowData,
    runner: &dyn ParallelMap,
    settings: &SearchSettings,
    linear: Gains,
    current: Gains,
    live: Live<'_>,
) -> Judged {
    let cost_of = |g: Gains| {
        let e = shadow.evaluate(window, g, f64::INFINITY);
        if e.rejection.is_some() {
            f64::INFINITY
        } else {
            e.ise_m2s
        }
    };
    let linear_ise_est_m2s = cost_of(linear);
    let (current_eval, current_shadow_m) = shadow.trajectory(window, current);
    let mut judged = Judged {
        best: None,
        evaluations: 0,
        counts: FiltrationCounts::default(),
        history: Vec::new(),
        rejected: Vec::new(),
        cancelled: false,
        deadline_evals: None,
        search_error: None,
        linear_ise_est_m2s,
        current_shadow_ise_m2s: current_eval.cost(),
        current_shadow_m,
    };
    let Some(algo) = &settings.algo else {
        return judged;
    };
    if let Err(e) = search(&mut judged, shadow, window, runner, settings, algo, live) {
        judged.search_error = Some(e);
    }
    judged
}

fn search(
    judged: &mut Judged,
    shadow: &Shadow,
    window: &WindowData,
    runner: &dyn ParallelMap,
    settings: &SearchSettings,
    algo: &AlgoParams,
    live: Live<'_>,
) -> Result<(), OptimError> {
    let bounds = Bounds::new(settings.bounds.lo.to_vec(), settings.bounds.hi.to_vec())?;
    let mut opt = algo.clone().build()?;
    let filtration = if settings.record_rejections {
        Filtration::recording_rejections()
    } else {
        Filtration::new()
    };
    let mut cost = ShadowCost::new(shadow, window, runner, filtration);
    if let Some(c) = live.cancel {
        cost = cost.with_cancel(c);
    }
    if let Some(p) = live.progress {
        cost = cost.with_progress(p);
    }
    if let Some(d) = live.deadline {
        cost = cost.with_deadline(d);
    }
    let seed = window_seed(settings.seed, window.index);
    let starts: Vec<Vec<f64>> = settings
        .warm_starts
        .iter()
        .map(|g| g.to_array().to_vec())
        .collect();
    let result = opt.run_from(&mut cost, &bounds, settings.budget_evals, seed, &starts)?;
    let f = cost.into_filtration();
    judged.cancelled = result.stop_reason == StopReason::Cancelled;
    judged.deadline_evals =
        (result.stop_reason == StopReason::Deadline).then_some(result.evaluations);
    judged.best = f.best();
    judged.evaluations = result.evaluations;
    judged.counts = *f.counts();
    judged.history = result.history;
    judged.rejected = f.rejected().map(<[Gains]>::to_vec).unwrap_or_default();
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::hydraulics::{HydraulicModel, HydraulicParams};
    use crate::parallel::Serial;
    use crate::tuning::filtration::FiltrationConfig;
    use crate::tuning::optim::Algo;

    /// A 0.5 s window of a 0.5 Hz, 50 mm sine from rest at mid-stroke.
    fn sine_window(m: &HydraulicModel) -> WindowData {
        let x0 = 0.3;
        let reference_m = (0..500)
            .map(|k| x0 + 0.05 * (std::f64::consts::PI * k as f64 * 1e-3).sin())
            .collect();
        WindowData {
            index: 3,
            ..WindowData::from_rest(m, x0, reference_m)
        }
    }

    fn settings(budget_evals: usize) -> SearchSettings {
        SearchSettings {
            algo: Some(Algo::BfPso.default_params()),
            bounds: GainBounds::default(),
            budget_evals,
            seed: 1,
            record_rejections: false,
            warm_starts: vec![Gains::PAPER_A],
        }
    }

    #[test]
    fn a_search_at_its_deadline_keeps_its_best_and_replays_to_the_same_candidate() {
        let m = HydraulicModel::new(HydraulicParams::default());
        let shadow = Shadow::new(m.clone(), FiltrationConfig::default());
        let w = sine_window(&m);
        let s = settings(300);
        let run = |deadline: Option<Deadline<'_>>| {
            judge(
                &shadow,
                &w,
                &Serial,
                &s,
                Gains::PAPER_A,
                Gains::PAPER_A,
                Live {
                    deadline,
                    ..Live::default()
                },
            )
        };
        let whole = run(None);
        assert_eq!(whole.deadline_evals, None);
        assert!(!whole.cancelled);
        // The deadline passes after 40 evaluations: the search ends at the next batch with
        // what it has vetted, and is not a cancelled search.
        let after_40 = |n: u64| n >= 40;
        let cut = run(Some(Deadline(&after_40)));
        let n = cut.deadline_evals.expect("ended at its deadline");
        assert!(!cut.cancelled);
        assert!(
            n >= 40 && n < whole.evaluations,
            "{n} of {}",
            whole.evaluations
        );
        assert_eq!(cut.evaluations, n);
        let best = cut.best.expect("the warm start at least is vetted");
        assert!(best.shadow_ise_m2s() <= cut.current_shadow_ise_m2s);
        // The whole search went on from there: never worse.
        let whole_best = whole.best.expect("vetted");
        assert!(whole_best.shadow_ise_m2s() <= best.shadow_ise_m2s());
        // A replay that stops after the recorded count makes the same search to the digit.
        let recorded = n as u64;
        let replay_stop = |k: u64| k >= recorded;
        let again = run(Some(Deadline(&replay_stop)));
        assert_eq!(again, cut);
    }
}
