//! What a run returns: its best, its counts, its convergence history and why it ended.

use serde::{Deserialize, Serialize};

/// Why a run ended.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum StopReason {
    /// The algorithm's natural end (all loops, or `max_iterations` for PSO).
    Completed,
    /// The evaluation budget was spent.
    BudgetExhausted,
    /// The cost was cancelled ([`Cost::cancelled`](super::Cost::cancelled)).
    Cancelled,
    /// The caller's deadline passed ([`Cost::out_of_time`](super::Cost::out_of_time)).
    Deadline,
}

/// The outcome of a run.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct OptimResult {
    /// Best position evaluated exactly (inside the bounds) by Deb's rules
    /// ([`Score`](super::Score)): the accepted one of lowest cost, or, when no candidate was
    /// accepted, the one closest to it (least violation).
    pub best_x: Vec<f64>,
    /// Its cost when accepted; `f64::INFINITY` if no evaluation was accepted.
    pub best_cost: f64,
    /// The constraint violation at `best_x`: 0 when it is accepted (or rejected without a
    /// graded violation).
    #[serde(default)]
    pub best_violation: f64,
    /// Real evaluations made (calls' candidates sent to the cost), `<= budget`.
    pub evaluations: usize,
    /// Requests answered without a real evaluation (cache, or a duplicate within a batch).
    pub cache_hits: usize,
    /// (evaluations so far, best accepted cost so far, ∞ before any) after each batch that
    /// made at least one real evaluation: for convergence plots.
    pub history: Vec<(usize, f64)>,
    /// Why the run ended.
    pub stop_reason: StopReason,
}
