//! Pure, seeded, derivative-free optimisers over a box: BF-PSO (the tuner of the PID gains
//! K1, K2, K3), and plain PSO and plain BFO as baselines.
//!
//! No I/O, clocks or threads: a run is a function of (cost, bounds, budget, seed), and the same
//! seed gives bitwise the same run (`rand_chacha::ChaCha8Rng::seed_from_u64`).
//!
//! # Shared machinery
//! - **Normalised space.** Algorithms move in the unit cube; coordinate `z` maps to
//!   `lo + z (hi - lo)`. Step sizes and velocity limits are fractions of each range, and unit
//!   directions are unit in normalised units (so a dimension with a small range, such as K3, is
//!   not frozen by one with a large range, such as K1). Positions are always clamped to the box.
//! - **Evaluator** (memo cache + budget), used by all three: positions are clamped, then keyed
//!   bitwise (`-0.0` = `+0.0`). A known exact cost is answered from the cache and costs no budget
//!   (counted in [`OptimResult::cache_hits`]); a position is never sent twice in one batch. A
//!   cut-short value (one above a finite cut-off) is cached only as a *lower bound*: it answers a
//!   later request only if it is above that request's cut-off. The budget is a hard cap: when a
//!   batch needs more new evaluations than remain, the first ones in batch order are evaluated and
//!   the run stops, returning the best exact cost seen ([`StopReason::BudgetExhausted`]).
//! - **Rejections.** A non-finite cost (NaN included) is a rejected candidate, stored as `+∞`.
//!
//! # BF-PSO (Korani et al. 2008; paper 2.1–2.3)
//! S bacteria with position, PSO velocity and personal best, drawn uniformly in the box, with
//! velocities uniform in `±v_max`. Loops: Ned elimination–dispersal × Nre reproduction × Nc
//! chemotactic steps. A chemotactic step:
//! 1. *Tumble*: each bacterium moves by C along the unit vector of its velocity (a random unit
//!    direction if the velocity is ~0); each coordinate of the new position then mutates with
//!    probability `p_mut` (re-drawn uniformly: paper step 5, applied to the tumble because the
//!    tumble is BF-PSO's position update, so it costs no extra evaluation). All S tumbles are one
//!    exact batch; the tumble is always taken.
//! 2. *Swim*: if the tumble improved the bacterium's cost, it keeps moving by C in the same
//!    direction, up to Ns times, while the cost improves. Each swim step is one batch of the
//!    bacteria still swimming, with the bacterium's current cost as cut-off. A non-improving swim
//!    step is discarded (the bacterium stays at its better position; Passino's script keeps the
//!    worse point), so the cost a bacterium holds is always exact.
//! 3. J_health += held cost (always exact, see 2; a cut-short value, which only a discarded swim
//!    step can produce, would be a lower bound of the true cost and never enters J_health).
//! 4. Personal and global bests update, then `v ← w v + C1 R1∘(pbest − x) + C2 R2∘(gbest − x)`
//!    with R1, R2 fresh uniform vectors, clamped to `±v_max`.
//!
//! After Nc steps, *reproduction*: sort by J_health ascending; the healthier Sr = S/2 split in
//! place (copies keep velocity and personal best), the others die; J_health restarts. After Nre
//! reproductions, *elimination–dispersal*: each bacterium with probability Ped is re-drawn
//! uniformly inside the box (not at zero, as a known public script does), with a fresh velocity
//! and its personal best reset. The dispersal after the last of the Ned loops is skipped: it could
//! not change the result. The natural run is `Ned·Nre·Nc` chemotactic steps.
//!
//! Choices beyond the paper: the inertia weight goes linearly from `inertia_w` (0.8) to
//! `inertia_w_end` (0.4) and the step from `step_size` to `step_size_end` (equal by default: the
//! constant C of Korani et al.), both over the run's progress = max(fraction of chemotactic steps
//! done, fraction of budget spent). Set the end value equal to the start for a constant.
//!
//! # PSO (paper 2.1)
//! Global-best PSO with inertia weight (same C1, C2, w schedule, v_max), N particles, one batch
//! per iteration, until the budget is spent (or `max_iterations`). Absorbing walls: a particle
//! that would leave the box stops at the wall and loses that velocity component. Optional
//! mutation (`p_mut`, 0 by default for a plain baseline).
//!
//! # BFO (Passino 2002; paper 2.2)
//! The same loops, tumble/swim, reproduction and dispersal as BF-PSO, but the tumble direction
//! is a fresh random unit vector and there is no velocity, personal best or mutation. The
//! swarming (cell-to-cell attraction/repulsion) term J_cc of Passino is not implemented: it is
//! optional in the original and not part of the paper's algorithm.

mod bfo;
mod bfpso;
mod cache;
mod error;
mod forage;
mod pso;
mod space;
#[cfg(test)]
mod tests;

use std::fmt;
use std::str::FromStr;

use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};
use teleop_common::config::{Invalid, Validate};

use self::cache::{Evaluator, Halt};
use self::space::Space;

pub use self::bfo::{Bfo, BfoParams};
pub use self::bfpso::{BfPso, BfPsoParams};
pub use self::error::OptimError;
pub use self::pso::{Pso, PsoParams};

/// A cost to minimise over a box.
///
/// Evaluation happens in batches so that the caller may evaluate the candidates of one batch in
/// parallel (the real implementation runs a hydraulic simulator on two cores).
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

    /// Whether the search must end now (its caller is shutting down). Checked before and
    /// after every batch: a cancelled run ends with [`StopReason::Cancelled`] and the best
    /// exact cost seen before it. Never cancelled by default.
    fn cancelled(&self) -> bool {
        false
    }

    /// Whether the search must end now and keep what it found (its caller's deadline has
    /// passed), after `evaluations` real evaluations. Checked before every batch, so a batch
    /// under way is finished and counts: the run ends with [`StopReason::Deadline`] and the
    /// best exact cost seen. Never by default.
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

/// Why a run ended.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum StopReason {
    /// The algorithm's natural end (all loops, or `max_iterations` for PSO).
    Completed,
    /// The evaluation budget was spent.
    BudgetExhausted,
    /// The cost was cancelled ([`Cost::cancelled`]).
    Cancelled,
    /// The caller's deadline passed ([`Cost::out_of_time`]).
    Deadline,
}

/// The outcome of a run.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct OptimResult {
    /// Best position evaluated exactly (inside the bounds).
    pub best_x: Vec<f64>,
    /// Its cost; `f64::INFINITY` if every evaluation was rejected.
    pub best_cost: f64,
    /// Real evaluations made (calls' candidates sent to the cost), `<= budget`.
    pub evaluations: usize,
    /// Requests answered without a real evaluation (cache, or a duplicate within a batch).
    pub cache_hits: usize,
    /// (evaluations so far, best cost so far) after each batch that made at least one real
    /// evaluation: for convergence plots.
    pub history: Vec<(usize, f64)>,
    /// Why the run ended.
    pub stop_reason: StopReason,
}

/// A box-constrained minimiser.
pub trait Optimizer: Send {
    /// Which algorithm this is.
    fn algo(&self) -> Algo;

    /// Minimise `cost` over `bounds` with at most `budget_evals` real evaluations, seeded by
    /// `seed`. Errors only on bad input (parameters, bounds, dimension, zero budget).
    fn run(
        &mut self,
        cost: &mut dyn Cost,
        bounds: &Bounds,
        budget_evals: usize,
        seed: u64,
    ) -> Result<OptimResult, OptimError> {
        self.run_from(cost, bounds, budget_evals, seed, &[])
    }

    /// [`Self::run`] with warm starts: the first members of the initial population are
    /// `starts` (real coordinates, clamped into the bounds; those of another dimension are
    /// ignored), the rest drawn as without them. A search that starts from the best points
    /// of the last one goes on from where it stopped.
    fn run_from(
        &mut self,
        cost: &mut dyn Cost,
        bounds: &Bounds,
        budget_evals: usize,
        seed: u64,
        starts: &[Vec<f64>],
    ) -> Result<OptimResult, OptimError>;
}

/// The algorithms available.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Algo {
    /// Bacterial foraging oriented by PSO (the tuner).
    BfPso,
    /// Plain global-best PSO (baseline).
    Pso,
    /// Plain bacterial foraging (baseline).
    Bfo,
}

impl Algo {
    /// All algorithms.
    pub const ALL: [Algo; 3] = [Algo::BfPso, Algo::Pso, Algo::Bfo];

    /// The name accepted by `from_str`: "bfpso", "pso" or "bfo".
    pub fn name(self) -> &'static str {
        match self {
            Self::BfPso => "bfpso",
            Self::Pso => "pso",
            Self::Bfo => "bfo",
        }
    }

    /// This algorithm's default parameters.
    pub fn default_params(self) -> AlgoParams {
        match self {
            Self::BfPso => AlgoParams::BfPso(BfPsoParams::default()),
            Self::Pso => AlgoParams::Pso(PsoParams::default()),
            Self::Bfo => AlgoParams::Bfo(BfoParams::default()),
        }
    }

    /// An optimiser with the default parameters.
    pub fn build_default(self) -> Result<Box<dyn Optimizer>, OptimError> {
        self.default_params().build()
    }
}

impl fmt::Display for Algo {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

impl FromStr for Algo {
    type Err = OptimError;

    /// "bfpso", "pso" or "bfo" (ASCII case-insensitive, surrounding whitespace ignored).
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        let t = s.trim();
        Self::ALL
            .into_iter()
            .find(|a| a.name().eq_ignore_ascii_case(t))
            .ok_or_else(|| OptimError::UnknownAlgo(s.to_owned()))
    }
}

/// Parameters of one of the algorithms.
#[derive(Debug, Clone, PartialEq)]
pub enum AlgoParams {
    /// For [`BfPso`].
    BfPso(BfPsoParams),
    /// For [`Pso`].
    Pso(PsoParams),
    /// For [`Bfo`].
    Bfo(BfoParams),
}

impl AlgoParams {
    /// Which algorithm these parameters are for.
    pub fn algo(&self) -> Algo {
        match self {
            Self::BfPso(_) => Algo::BfPso,
            Self::Pso(_) => Algo::Pso,
            Self::Bfo(_) => Algo::Bfo,
        }
    }

    /// Check the parameters (the key named is the parameter's).
    pub fn validate(&self) -> Result<(), Invalid> {
        match self {
            Self::BfPso(p) => Validate::validate(p),
            Self::Pso(p) => Validate::validate(p),
            Self::Bfo(p) => Validate::validate(p),
        }
    }

    /// The optimiser for these parameters (validated).
    pub fn build(self) -> Result<Box<dyn Optimizer>, OptimError> {
        Ok(match self {
            Self::BfPso(p) => Box::new(BfPso::new(p)?),
            Self::Pso(p) => Box::new(Pso::new(p)?),
            Self::Bfo(p) => Box::new(Bfo::new(p)?),
        })
    }
}

/// The body every optimiser's `run` shares: the checks, the seeded generator, the
/// evaluator, and why the search ended.
fn run_search(
    cost: &mut dyn Cost,
    bounds: &Bounds,
    budget_evals: usize,
    seed: u64,
    starts: &[Vec<f64>],
    search: impl FnOnce(&Space, &mut ChaCha8Rng, &mut Evaluator<'_>) -> Result<(), Halt>,
) -> Result<OptimResult, OptimError> {
    check_run_inputs(&*cost, bounds, budget_evals)?;
    let space = Space::new(bounds).with_starts(starts);
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let mut ev = Evaluator::new(cost, bounds, budget_evals);
    let stop = match search(&space, &mut rng, &mut ev) {
        Ok(()) => StopReason::Completed,
        Err(Halt::Budget) => StopReason::BudgetExhausted,
        Err(Halt::Cancelled) => StopReason::Cancelled,
        Err(Halt::Deadline) => StopReason::Deadline,
    };
    Ok(ev.finish(stop))
}

/// Checks shared by every `run`: valid bounds of the cost's dimension, non-zero budget.
fn check_run_inputs(
    cost: &dyn Cost,
    bounds: &Bounds,
    budget_evals: usize,
) -> Result<(), OptimError> {
    bounds.validate()?;
    if cost.dim() != bounds.dim() {
        return Err(OptimError::DimensionMismatch {
            cost_dim: cost.dim(),
            bounds_dim: bounds.dim(),
        });
    }
    if budget_evals == 0 {
        return Err(OptimError::ZeroBudget);
    }
    Ok(())
}
