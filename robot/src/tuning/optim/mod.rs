//! Pure, seeded, derivative-free optimisers over a box: BF-PSO (the tuner of the PID gains
//! K1, K2, K3), and plain PSO and plain BFO as baselines.
//!
//! No I/O, clocks or threads: a run is a function of (cost, bounds, budget, seed), and the same
//! seed gives bitwise the same run (`rand_chacha::ChaCha8Rng::seed_from_u64`).
//!
//! # Shared machinery
//! - **One run** (`driver`): every algorithm is a search from its initial population to its
//!   natural end; the checks, the space with the warm starts, the seeded generator, the
//!   evaluator, the stop reason and the result are one [`Optimizer::run_from`] for all three.
//! - **Normalised space.** Algorithms move in the unit cube; coordinate `z` maps to
//!   `lo + z (hi - lo)`. Step sizes and velocity limits are fractions of each range, and unit
//!   directions are unit in normalised units (so a dimension with a small range, such as K3, is
//!   not frozen by one with a large range, such as K1). Positions are always clamped to the box.
//! - **Constraints: Deb's feasibility rules** (Deb 2000). A cost gives each candidate a
//!   [`Score`]: its cost and its constraint violation ([`Cost::evaluate_scored`]). Every
//!   comparison an algorithm makes — "improved" in a tumble or swim, a personal or global best,
//!   J_health at reproduction — ranks scores by Deb's rules: a feasible candidate beats an
//!   infeasible one, the smaller violation wins between infeasible ones, and the lower cost
//!   between feasible ones. So a population that starts where every candidate is infeasible
//!   follows the violation into the feasible region instead of facing a flat `+∞`. J_health
//!   sums the violations and the costs apart. A cost without graded constraints gives
//!   violation 0 everywhere, and the runs are the unconstrained ones, bit for bit.
//! - **Rejections.** A non-finite cost (NaN included) is a rejected candidate, stored as `+∞`:
//!   it ranks behind every finite cost and, with violation 0, ahead of every violation.
//! - **Evaluator** (memo cache + budget), used by all three: positions are clamped, then keyed
//!   bitwise (`-0.0` = `+0.0`). A known exact score is answered from the cache and costs no
//!   budget (counted in [`OptimResult::cache_hits`]); a position is never sent twice in one
//!   batch. A cut-short value (violation 0, a cost above a finite cut-off) is cached only as a
//!   *lower bound*: it answers a later request only if it is above that request's cut-off. A
//!   violation is judged before the cost and is always exact. A cut-off comes from the score to
//!   beat: its cost when it is feasible, none (`+∞`) when it is not, since any feasible
//!   candidate beats it and its exact cost is then needed. The budget is a hard cap: when a
//!   batch needs more new evaluations than remain, the first ones in batch order are evaluated
//!   and the run stops ([`StopReason::BudgetExhausted`]). The run's best is the best exact score
//!   by Deb's rules: [`OptimResult::best_cost`] and the history report only accepted costs
//!   (finite, violation 0), `+∞` while there is none; with none, [`OptimResult::best_x`] is the
//!   least violating candidate.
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
mod driver;
mod error;
mod forage;
mod outcome;
mod problem;
mod pso;
mod score;
mod space;
#[cfg(test)]
mod tests;

use std::fmt;
use std::str::FromStr;

use serde::{Deserialize, Serialize};
use teleop_common::config::{Invalid, Validate};

pub use self::bfo::{Bfo, BfoParams};
pub use self::bfpso::{BfPso, BfPsoParams};
pub use self::error::OptimError;
pub use self::outcome::{OptimResult, StopReason};
pub use self::problem::{Bounds, Cost, FnCost};
pub use self::pso::{Pso, PsoParams};
pub use self::score::Score;

/// A box-constrained minimiser (BF-PSO, PSO and BFO: each implements it through the shared
/// run of the `driver` module).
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

    /// [`Validate::validate`], callable without the trait in scope.
    pub fn validate(&self) -> Result<(), Invalid> {
        Validate::validate(self)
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

impl Validate for AlgoParams {
    /// The chosen algorithm's parameters, checked by their own [`Validate`] (the key named
    /// is the parameter's).
    fn validate(&self) -> Result<(), Invalid> {
        match self {
            Self::BfPso(p) => p.validate(),
            Self::Pso(p) => p.validate(),
            Self::Bfo(p) => p.validate(),
        }
    }
}
