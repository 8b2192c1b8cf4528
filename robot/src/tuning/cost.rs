//! The cost: the gain bounds, and the adapter that lets an optimiser search gains on the
//! shadow simulator by their ISE over a window (reset after each window, the paper's
//! forgetting factor: the windows are cut by `tuning::onset::WindowPlan`).

use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};

use super::filtration::{Evaluation, Filtration};
use super::margin::RestLoops;
use super::optim::{Cost, Score};
use super::shadow::Shadow;
use super::window::WindowData;
use crate::control::Gains;
use crate::parallel::{MapInto, ParallelMap};

/// Gain bounds of the search: `[K1, K2, K3]` low and high.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct GainBounds {
    /// Lowest K1, K2, K3.
    pub lo: [f64; 3],
    /// Highest K1, K2, K3.
    pub hi: [f64; 3],
}

impl Default for GainBounds {
    fn default() -> Self {
        Self {
            lo: [5.0, 0.0, 0.0],
            hi: [200.0, 2.0, 0.5],
        }
    }
}

impl teleop_common::config::Validate for GainBounds {
    fn validate(&self) -> Result<(), teleop_common::config::Invalid> {
        for i in 0..3 {
            teleop_common::config::non_negative(&format!("lo[{i}]"), self.lo[i])?;
            teleop_common::config::finite(&format!("hi[{i}]"), self.hi[i])?;
            if self.hi[i] <= self.lo[i] {
                return Err(teleop_common::config::Invalid::new(
                    format!("hi[{i}]"),
                    "must be above lo",
                ));
            }
        }
        Ok(())
    }
}

/// When a search must end with what it has found: asked before each batch with the number
/// of candidates evaluated so far. The live tuner's reads the clock (the search's share of
/// the window); a replay's counts the evaluations the recorded search made, so the pure core
/// never reads a clock itself.
#[derive(Clone, Copy)]
pub struct Deadline<'a>(pub &'a dyn Fn(u64) -> bool);

impl Deadline<'_> {
    /// Whether it has passed after `evaluations` candidates.
    pub fn passed(&self, evaluations: u64) -> bool {
        (self.0)(evaluations)
    }
}

impl std::fmt::Debug for Deadline<'_> {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str("Deadline")
    }
}

/// A running search's progress, kept by its [`ShadowCost`] for whoever watches it (the live
/// tuner's state): the evaluations done and the best vetted shadow ISE so far. Lock-free.
#[derive(Debug)]
pub struct SearchProgress {
    evaluations: AtomicU64,
    best_bits: AtomicU64,
}

impl Default for SearchProgress {
    fn default() -> Self {
        Self {
            evaluations: AtomicU64::new(0),
            best_bits: AtomicU64::new(f64::INFINITY.to_bits()),
        }
    }
}

impl SearchProgress {
    /// Back to no evaluation, no best (a new search).
    pub fn reset(&self) {
        self.evaluations.store(0, Ordering::Release);
        self.best_bits
            .store(f64::INFINITY.to_bits(), Ordering::Release);
    }

    /// Evaluations done.
    pub fn evaluations(&self) -> u64 {
        self.evaluations.load(Ordering::Acquire)
    }

    /// The best vetted shadow ISE so far [m²·s], if there is one.
    pub fn best_ise_m2s(&self) -> Option<f64> {
        Some(f64::from_bits(self.best_bits.load(Ordering::Acquire))).filter(|v| v.is_finite())
    }

    fn record(&self, evaluations: u64, best_ise_m2s: Option<f64>) {
        self.evaluations.fetch_add(evaluations, Ordering::AcqRel);
        if let Some(b) = best_ise_m2s {
            self.best_bits.store(b.to_bits(), Ordering::Release);
        }
    }
}

/// The optimiser's view of the shadow: a [`Cost`] over `[K1, K2, K3]` on one window.
/// Every evaluation passes through the [`Filtration`].
///
/// Its graded constraint is the margin at rest ([`RestLoops::violation`]): gains that fail it
/// are scored by how far they fail it (never run), so the optimisers rank them by Deb's rules
/// ([`Score`]) and walk into the region the margin admits. Gains rejected by the run (diverged,
/// saturated, overshoot, out of the stroke) are not graded: violation 0 and cost +∞, behind
/// every accepted candidate and ahead of every one that fails the margin, since they hold it.
/// Only accepted candidates reach the filtration's best.
pub struct ShadowCost<'a> {
    shadow: &'a Shadow,
    window: &'a WindowData,
    runner: &'a dyn ParallelMap,
    filtration: Filtration,
    /// The loops at rest every candidate must hold (None: the check is off).
    rest: Option<RestLoops>,
    /// Set by the caller to end the search (between evaluations).
    cancel: Option<&'a AtomicBool>,
    /// Asked before every batch with the evaluations made so far: true ends the search with
    /// what it found ([`Deadline`]).
    deadline: Option<Deadline<'a>>,
    /// Kept after every batch, if given.
    progress: Option<&'a SearchProgress>,
}

impl std::fmt::Debug for ShadowCost<'_> {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("ShadowCost")
            .field("window", &self.window.index)
            .field("filtration", &self.filtration)
            .finish_non_exhaustive()
    }
}

impl<'a> ShadowCost<'a> {
    /// A cost on `window`, evaluated by `shadow` through `runner`. The shadow's model is
    /// linearised at rest over the window's range here, once, when its filtration bounds the
    /// sensitivity.
    pub fn new(
        shadow: &'a Shadow,
        window: &'a WindowData,
        runner: &'a dyn ParallelMap,
        filtration: Filtration,
    ) -> Self {
        let rest =
            RestLoops::for_window(shadow.model(), window, shadow.filtration().max_sensitivity);
        Self {
            shadow,
            window,
            runner,
            filtration,
            rest,
            cancel: None,
            deadline: None,
            progress: None,
        }
    }

    /// The same cost, ending its search with what it found once `deadline` says so.
    pub fn with_deadline(mut self, deadline: Deadline<'a>) -> Self {
        self.deadline = Some(deadline);
        self
    }

    /// The same cost, keeping `progress` after every batch.
    pub fn with_progress(mut self, progress: &'a SearchProgress) -> Self {
        self.progress = Some(progress);
        self
    }

    /// The same cost, cancelled once `cancel` is set: evaluations not yet started are
    /// skipped and the optimiser ends its run ([`Cost::cancelled`]).
    pub fn with_cancel(mut self, cancel: &'a AtomicBool) -> Self {
        self.cancel = Some(cancel);
        self
    }

    /// The filtration's record.
    pub fn filtration(&self) -> &Filtration {
        &self.filtration
    }

    /// Gives the filtration's record back.
    pub fn into_filtration(self) -> Filtration {
        self.filtration
    }
}

impl Cost for ShadowCost<'_> {
    fn dim(&self) -> usize {
        3
    }

    fn evaluate_batch(&mut self, xs: &[Vec<f64>], bounds: &[f64], out: &mut [f64]) {
        let mut scores = vec![Score::of_cost(f64::INFINITY); xs.len()];
        self.evaluate_scored(xs, bounds, &mut scores);
        for (o, s) in out.iter_mut().zip(scores) {
            *o = s.cost;
        }
    }

    fn evaluate_scored(&mut self, xs: &[Vec<f64>], bounds: &[f64], out: &mut [Score]) {
        let gains: Vec<Gains> = xs
            .iter()
            .map(|x| Gains {
                k1: x.first().copied().unwrap_or(f64::NAN),
                k2: x.get(1).copied().unwrap_or(f64::NAN),
                k3: x.get(2).copied().unwrap_or(f64::NAN),
            })
            .collect();
        let mut evals = vec![Evaluation::low_margin(); gains.len()];
        // The margin's violation of each candidate, 0 for those run (bits of an f64).
        let violations: Vec<AtomicU64> = gains.iter().map(|_| AtomicU64::new(0)).collect();
        let (shadow, window, cancel) = (self.shadow, self.window, self.cancel);
        let rest = self.rest.as_ref();
        self.runner.map_into(&mut evals, &|i| {
            if cancel.is_some_and(|c| c.load(Ordering::Acquire)) {
                // Skipped: the run is being cancelled and this value is not kept.
                return Evaluation {
                    ise_m2s: f64::INFINITY,
                    cut_short: true,
                    rejection: None,
                };
            }
            // The margin first, as `Shadow::judge` does: violation 0 exactly when it passes.
            let violation = rest.map_or(0.0, |r| r.violation(&gains[i]));
            if violation > 0.0 {
                violations[i].store(violation.to_bits(), Ordering::Release);
                return Evaluation::low_margin();
            }
            let cutoff = bounds.get(i).copied().unwrap_or(f64::INFINITY);
            shadow.evaluate(
                window,
                gains[i],
                if cutoff.is_nan() {
                    f64::INFINITY
                } else {
                    cutoff
                },
            )
        });
        if self.cancelled() {
            // Some evaluations were skipped: nothing of this batch goes on record.
            out.fill(Score::of_cost(f64::INFINITY));
            return;
        }
        for (((g, e), v), o) in gains
            .iter()
            .zip(&evals)
            .zip(&violations)
            .zip(out.iter_mut())
        {
            self.filtration.observe(*g, e);
            let violation = f64::from_bits(v.load(Ordering::Acquire));
            *o = if violation > 0.0 {
                Score::infeasible(violation)
            } else {
                Score::of_cost(e.cost())
            };
        }
        if let Some(p) = self.progress {
            p.record(
                gains.len() as u64,
                self.filtration.best().map(|b| b.shadow_ise_m2s()),
            );
        }
    }

    fn cancelled(&self) -> bool {
        self.cancel.is_some_and(|c| c.load(Ordering::Acquire))
    }

    fn out_of_time(&self, evaluations: usize) -> bool {
        self.deadline.is_some_and(|d| d.passed(evaluations as u64))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::hydraulics::{HydraulicModel, HydraulicParams};
    use crate::parallel::Serial;
    use crate::tuning::filtration::FiltrationConfig;
    use crate::tuning::optim::{Algo, Bounds};

    /// 0.5 s of a 0.5 Hz, 50 mm sine from rest at 0.3 m.
    fn sine_window(m: &HydraulicModel) -> WindowData {
        let x0 = 0.3;
        let reference_m = (0..500)
            .map(|k| x0 + 0.05 * (std::f64::consts::PI * k as f64 * 1e-3).sin())
            .collect();
        WindowData::from_rest(m, x0, reference_m)
    }

    /// The shadow's cost as the optimisers saw it before its margin was graded: only
    /// `evaluate_batch`, so every rejected candidate is a flat +∞.
    struct Flat<'a>(ShadowCost<'a>);

    impl Cost for Flat<'_> {
        fn dim(&self) -> usize {
            3
        }

        fn evaluate_batch(&mut self, xs: &[Vec<f64>], bounds: &[f64], out: &mut [f64]) {
            self.0.evaluate_batch(xs, bounds, out);
        }
    }

    #[test]
    fn the_margin_is_scored_by_its_violation_and_the_run_rejections_are_not() {
        let m = HydraulicModel::new(HydraulicParams::default());
        let shadow = Shadow::new(m.clone(), FiltrationConfig::default());
        let w = sine_window(&m);
        let rest = RestLoops::for_window(&m, &w, 2.0).expect("on");
        let mut cost = ShadowCost::new(&shadow, &w, &Serial, Filtration::new());
        // Row A; two that fail the margin; one that holds it and leaves the reference range.
        let xs = vec![
            vec![33.0, 0.3, 0.03],
            vec![60.0, 0.0, 0.0],
            vec![200.0, 0.0, 0.5],
            vec![1.0, 0.0, 0.0],
        ];
        let mut scores = vec![Score::of_cost(0.0); xs.len()];
        cost.evaluate_scored(&xs, &[f64::INFINITY; 4], &mut scores);
        assert!(scores[0].accepted(), "{:?}", scores[0]);
        for (x, s) in xs.iter().zip(&scores).skip(1).take(2) {
            let g = Gains::from_array([x[0], x[1], x[2]]);
            assert_eq!(*s, Score::infeasible(rest.violation(&g)), "{x:?}");
        }
        // The unstable loop is further from the margin than the stable, too sensitive one.
        assert!(scores[1].better_than(&scores[2]) && scores[2].violation > 1.0);
        let c = *cost.filtration().counts();
        assert_eq!((c.low_margin, c.improvements), (2, 1), "{c:?}");
        if c.rejected() == 3 {
            assert_eq!(scores[3], Score::of_cost(f64::INFINITY));
        }
        // The costs alone are those the scores carry.
        let mut costs = vec![0.0; xs.len()];
        cost.evaluate_batch(&xs, &[f64::INFINITY; 4], &mut costs);
        assert_eq!(costs, scores.iter().map(|s| s.cost).collect::<Vec<_>>());
    }

    #[test]
    fn in_a_wide_box_the_graded_margin_finds_vetted_gains_where_a_flat_rejection_finds_none() {
        let m = HydraulicModel::new(HydraulicParams::default());
        let shadow = Shadow::new(m.clone(), FiltrationConfig::default());
        let w = sine_window(&m);
        let rest = RestLoops::for_window(&m, &w, 2.0).expect("on");
        let wide = Bounds::new(vec![0.0; 3], vec![300.0, 50.0, 5.0]).expect("valid");
        let budget = 300;
        for algo in Algo::ALL {
            let mut opt = algo.build_default().expect("valid");
            let mut graded = ShadowCost::new(&shadow, &w, &Serial, Filtration::new());
            let r = opt.run(&mut graded, &wide, budget, 1).expect("run");
            let best = graded.filtration().best().expect("vetted gains");
            assert_eq!(best.shadow_ise_m2s(), r.best_cost, "{algo}");
            assert_eq!(best.gains().to_array().to_vec(), r.best_x, "{algo}");
            assert!(rest.passes(&best.gains()), "{algo}: {best:?}");
            assert_eq!(r.best_violation, 0.0);
            let mut flat = Flat(ShadowCost::new(&shadow, &w, &Serial, Filtration::new()));
            let f = opt.run(&mut flat, &wide, budget, 1).expect("run");
            assert_eq!(
                f.best_cost,
                f64::INFINITY,
                "{algo}: flat found {:?}",
                f.best_x
            );
            assert!(flat.0.filtration().best().is_none(), "{algo}");
        }
    }
}
