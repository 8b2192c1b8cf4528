//! What an optimiser minimises and over what: the [`Cost`] (evaluated in batches, with
//! cut-offs and graded constraint violations) and the search box [`Bounds`].

use std::fmt;

use serde::{Deserialize, Serialize};

use super::error::OptimError;
use super::score::Score;

/// A cost to minimise over a box, optionally under constraints graded by a violation.
///
/// Evaluation happens in batches so that the caller may evaluate the candidates of one batch in
/// parallel (the real implementation runs a hydraulic simulator on two cores). The optimisers
/// call [`Cost::evaluate_scored`]; a cost without graded constraints implements only
/// [`Cost::evaluate_batch`].
pub trait Cost {
    /// Number of coordinates of a candidate.
    fn dim(&self) -> usize;

    /// Evaluate every candidate in `xs` (each of length `dim()`, inside the bounds), writing the
    /// costs into `out` (same length as `xs`).
    ///
    /// `bounds[i]` is a cut-off: if the evaluator can tell that candidate i's cost will exceed
    /// `bounds[i]`, it may stop early and return a value `v` with `bounds[i] < v <= true cost`
    /// (for an ISE, the integral so far); `f64::INFINITY` means the exact value is needed. A value
    /// above a finite cut-off is treated as cut short (a lower bound), never as exact. A
    /// non-finite cost means "rejected" (diverged / filtered).
    fn evaluate_batch(&mut self, xs: &[Vec<f64>], bounds: &[f64], out: &mut [f64]);

    /// [`Cost::evaluate_batch`] with each candidate's constraint violation: the [`Score`]s the
    /// optimisers rank by (Deb's rules). A candidate of violation above 0 is infeasible, its
    /// cost +∞, and its score is exact whatever its cut-off (the constraint is judged before
    /// the cost); a score of violation 0 follows the cut-off rules of `evaluate_batch`.
    ///
    /// By default every candidate has violation 0 and the cost `evaluate_batch` gives it (a
    /// rejected one, +∞, ranks behind every finite cost), so the runs are those of the cost
    /// alone.
    fn evaluate_scored(&mut self, xs: &[Vec<f64>], bounds: &[f64], out: &mut [Score]) {
        let mut costs = vec![f64::INFINITY; xs.len()];
        self.evaluate_batch(xs, bounds, &mut costs);
        for (o, c) in out.iter_mut().zip(costs) {
            *o = Score::of_cost(c);
        }
    }

    /// Whether the search must end now (its caller is shutting down). Checked before and
    /// after every batch: a cancelled run ends with
    /// [`StopReason::Cancelled`](super::StopReason::Cancelled) and the best exact cost seen
    /// before it. Never cancelled by default.
    fn cancelled(&self) -> bool {
        false
    }

    /// Whether the search must end now and keep what it found (its caller's deadline has
    /// passed), after `evaluations` real evaluations. Checked before every batch, so a batch
    /// under way is finished and counts: the run ends with
    /// [`StopReason::Deadline`](super::StopReason::Deadline) and the best exact cost seen.
    /// Never by default.
    fn out_of_time(&self, _evaluations: usize) -> bool {
        false
    }
}

/// A [`Cost`] from a closure evaluated one candidate at a time (cut-offs ignored).
pub struct FnCost<F> {
    dim: usize,
    f: F,
}

impl<F> fmt::Debug for FnCost<F> {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.debug_struct("FnCost")
            .field("dim", &self.dim)
            .finish_non_exhaustive()
    }
}

impl<F: FnMut(&[f64]) -> f64> FnCost<F> {
    /// Cost of dimension `dim` given by `f`.
    pub fn new(dim: usize, f: F) -> Self {
        Self { dim, f }
    }
}

impl<F: FnMut(&[f64]) -> f64> Cost for FnCost<F> {
    fn dim(&self) -> usize {
        self.dim
    }

    fn evaluate_batch(&mut self, xs: &[Vec<f64>], _bounds: &[f64], out: &mut [f64]) {
        for (x, o) in xs.iter().zip(out.iter_mut()) {
            *o = (self.f)(x);
        }
    }
}

/// The search box: `lo[i] <= x[i] <= hi[i]`, in the units of the cost's coordinates.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Bounds {
    /// Lower limits, one per dimension.
    pub lo: Vec<f64>,
    /// Upper limits, one per dimension.
    pub hi: Vec<f64>,
}

impl Bounds {
    /// Validated bounds.
    pub fn new(lo: Vec<f64>, hi: Vec<f64>) -> Result<Self, OptimError> {
        let b = Self { lo, hi };
        b.validate()?;
        Ok(b)
    }

    /// The cube `[lo, hi]^dim`, validated.
    pub fn cube(dim: usize, lo: f64, hi: f64) -> Result<Self, OptimError> {
        Self::new(vec![lo; dim], vec![hi; dim])
    }

    /// Number of dimensions (length of `lo`).
    pub fn dim(&self) -> usize {
        self.lo.len()
    }

    /// `Ok` if non-empty, `lo` and `hi` of equal length, and every `lo[i] < hi[i]` finite.
    pub fn validate(&self) -> Result<(), OptimError> {
        if self.lo.len() != self.hi.len() {
            return Err(OptimError::BoundsLengthMismatch {
                lo_len: self.lo.len(),
                hi_len: self.hi.len(),
            });
        }
        if self.lo.is_empty() {
            return Err(OptimError::EmptyBounds);
        }
        for (index, (&lo, &hi)) in self.lo.iter().zip(&self.hi).enumerate() {
            // `hi - lo` must be finite too, or the normalised map breaks.
            if !(lo.is_finite() && hi.is_finite() && lo < hi && (hi - lo).is_finite()) {
                return Err(OptimError::InvalidBound { index, lo, hi });
            }
        }
        Ok(())
    }
}
