//! The memoising, budget-keeping evaluator that every algorithm goes through.

use std::collections::HashMap;

use super::outcome::{OptimResult, StopReason};
use super::problem::{Bounds, Cost};
use super::score::Score;
use super::space::clamp_real;

/// Why the run has to stop before its natural end.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(super) enum Halt {
    /// The budget of real evaluations is spent.
    Budget,
    /// The cost was cancelled ([`Cost::cancelled`]).
    Cancelled,
    /// The caller's deadline passed ([`Cost::out_of_time`]).
    Deadline,
}

/// What is known about the cost at one position.
#[derive(Debug, Clone, Copy)]
enum Memo {
    /// The exact score (possibly a cost of `INFINITY`: rejected; or a violation, which is
    /// always exact).
    Exact(Score),
    /// A cut-short evaluation of violation 0: the true cost is at least this value (so the
    /// true score ranks at or behind `Score::of_cost(value)`, whether or not the candidate
    /// would have been rejected later).
    LowerBound(f64),
}

impl Memo {
    /// The score to answer a request with cut-off `cutoff`, if the memo suffices.
    fn answer(self, cutoff: f64) -> Option<Score> {
        match self {
            Self::Exact(s) => Some(s),
            // A lower bound above the cut-off is itself a valid cut-short answer.
            Self::LowerBound(lb) if lb > cutoff => Some(Score::of_cost(lb)),
            Self::LowerBound(_) => None,
        }
    }
}

/// Bitwise key of a clamped position; `-0.0` is folded into `+0.0`.
fn key_of(x: &[f64]) -> Vec<u64> {
    x.iter().map(|&c| (c + 0.0).to_bits()).collect()
}

/// NaN costs are "rejected" and stored as `+INFINITY`; NaN cut-offs mean "exact".
fn sanitize(v: f64) -> f64 {
    if v.is_nan() { f64::INFINITY } else { v }
}

/// A score as the cost gave it, made sane: a NaN cost is +∞, a violation above 0 makes the
/// cost +∞, and a violation that is NaN or negative is read as [`Score::infeasible`] reads it.
fn sanitize_score(s: Score) -> Score {
    if s.violation == 0.0 {
        Score::of_cost(s.cost)
    } else {
        Score::infeasible(s.violation)
    }
}

/// Wraps a [`Cost`]: clamps, de-duplicates, memoises, enforces the budget, keeps the best (by
/// Deb's rules, [`Score`]) and the convergence history of the best accepted cost.
pub(super) struct Evaluator<'a> {
    cost: &'a mut dyn Cost,
    lo: Vec<f64>,
    hi: Vec<f64>,
    budget: usize,
    evaluations: usize,
    cache_hits: usize,
    memo: HashMap<Vec<u64>, Memo>,
    best: Option<(Vec<f64>, Score)>,
    history: Vec<(usize, f64)>,
}

impl<'a> Evaluator<'a> {
    /// Evaluator over validated `bounds` with a hard cap of `budget` real evaluations.
    pub(super) fn new(cost: &'a mut dyn Cost, bounds: &Bounds, budget: usize) -> Self {
        Self {
            cost,
            lo: bounds.lo.clone(),
            hi: bounds.hi.clone(),
            budget,
            evaluations: 0,
            cache_hits: 0,
            memo: HashMap::new(),
            best: None,
            history: Vec::new(),
        }
    }

    /// Fraction of the budget spent, in `[0, 1]`.
    pub(super) fn budget_fraction(&self) -> f64 {
        if self.budget == 0 {
            1.0
        } else {
            self.evaluations as f64 / self.budget as f64
        }
    }

    /// Evaluate `xs` exactly (no cut-off).
    pub(super) fn eval_exact(&mut self, xs: &[Vec<f64>]) -> Result<Vec<Score>, Halt> {
        let cutoffs = vec![f64::INFINITY; xs.len()];
        self.eval(xs, &cutoffs)
    }

    /// Evaluate the (real-coordinate) positions `xs` with cut-offs `cutoffs` (same length;
    /// missing entries mean `INFINITY`).
    ///
    /// Returns one score per position: exact, or of violation 0 and any cost `> cutoffs[i]` when
    /// cut short (a score of violation above 0 is always exact). Positions
    /// are clamped to the bounds first; positions already known are answered from the memo, and a
    /// position occurring several times in the batch is sent to the cost once (with the largest
    /// of its cut-offs). Returns `Err(Halt::Budget)` if the budget cannot cover every new
    /// position: as many as the budget allows are still evaluated (in order) and count for the
    /// best. Returns `Err(Halt::Cancelled)` without evaluating anything once the cost says it
    /// is cancelled, and also when it was cancelled during this batch (its values may then be
    /// cut short and are not kept). Returns `Err(Halt::Deadline)` without evaluating anything
    /// once the cost is out of time (the batches before it stand).
    pub(super) fn eval(&mut self, xs: &[Vec<f64>], cutoffs: &[f64]) -> Result<Vec<Score>, Halt> {
        if self.cost.cancelled() {
            return Err(Halt::Cancelled);
        }
        if self.cost.out_of_time(self.evaluations) {
            return Err(Halt::Deadline);
        }
        let mut answers: Vec<Option<Score>> = vec![None; xs.len()];
        let mut pending_points: Vec<Vec<f64>> = Vec::new();
        let mut pending_keys: Vec<Vec<u64>> = Vec::new();
        let mut pending_cutoffs: Vec<f64> = Vec::new();
        let mut pending_index: HashMap<Vec<u64>, usize> = HashMap::new();
        // (answer slot, pending index)
        let mut waiting: Vec<(usize, usize)> = Vec::new();

        for (slot, x) in xs.iter().enumerate() {
            let clamped: Vec<f64> = x
                .iter()
                .zip(self.lo.iter().zip(&self.hi))
                .map(|(&c, (&lo, &hi))| clamp_real(c, lo, hi))
                .collect();
            let key = key_of(&clamped);
            let cutoff = cutoffs.get(slot).map_or(f64::INFINITY, |&c| sanitize(c));
            if let Some(v) = self.memo.get(&key).and_then(|m| m.answer(cutoff)) {
                answers[slot] = Some(v);
                self.cache_hits += 1;
            } else if let Some(&p) = pending_index.get(&key) {
                pending_cutoffs[p] = pending_cutoffs[p].max(cutoff);
                waiting.push((slot, p));
            } else {
                let p = pending_points.len();
                pending_index.insert(key.clone(), p);
                pending_points.push(clamped);
                pending_keys.push(key);
                pending_cutoffs.push(cutoff);
                waiting.push((slot, p));
            }
        }

        let allowed = pending_points
            .len()
            .min(self.budget.saturating_sub(self.evaluations));
        let mut values = vec![Score::of_cost(f64::NAN); allowed];
        if allowed > 0 {
            self.cost.evaluate_scored(
                &pending_points[..allowed],
                &pending_cutoffs[..allowed],
                &mut values,
            );
            self.evaluations += allowed;
            if self.cost.cancelled() {
                return Err(Halt::Cancelled);
            }
        }
        for p in 0..allowed {
            let v = sanitize_score(values[p]);
            values[p] = v;
            let cutoff = pending_cutoffs[p];
            let memo = if v.violation == 0.0 && cutoff.is_finite() && v.cost > cutoff {
                match self.memo.get(&pending_keys[p]) {
                    Some(Memo::LowerBound(old)) => Memo::LowerBound(old.max(v.cost)),
                    _ => Memo::LowerBound(v.cost),
                }
            } else {
                if self.best.as_ref().is_none_or(|(_, b)| v.better_than(b)) {
                    self.best = Some((pending_points[p].clone(), v));
                }
                Memo::Exact(v)
            };
            self.memo.insert(pending_keys[p].clone(), memo);
        }
        for &(slot, p) in &waiting {
            if p < allowed {
                answers[slot] = Some(values[p]);
            }
        }
        // Every answer beyond the first for a pending position was served without a new call.
        let served = waiting.iter().filter(|&&(_, p)| p < allowed).count();
        self.cache_hits += served.saturating_sub(allowed);
        if allowed > 0 {
            let best_cost = self
                .best
                .as_ref()
                .map_or(f64::INFINITY, |(_, s)| s.accepted_cost());
            self.history.push((self.evaluations, best_cost));
        }
        answers
            .into_iter()
            .collect::<Option<Vec<Score>>>()
            .ok_or(Halt::Budget)
    }

    /// The result of the run so far.
    pub(super) fn finish(self, stop_reason: StopReason) -> OptimResult {
        let (best_x, best) = match self.best {
            Some(b) => b,
            // Unreachable with a budget >= 1 (the first batch is never empty); keep a sane value.
            None => (
                self.lo
                    .iter()
                    .zip(&self.hi)
                    .map(|(lo, hi)| 0.5 * (lo + hi))
                    .collect(),
                Score::of_cost(f64::INFINITY),
            ),
        };
        OptimResult {
            best_x,
            best_cost: best.accepted_cost(),
            best_violation: best.violation,
            evaluations: self.evaluations,
            cache_hits: self.cache_hits,
            history: self.history,
            stop_reason,
        }
    }
}
