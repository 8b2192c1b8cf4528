//! The run every optimiser shares: the checks, the normalised space with its warm starts, the
//! seeded generator, the evaluator, why the search ended and the result. An algorithm is its
//! [`Search`]; the run around it is [`Optimizer::run_from`], implemented here once for all.

use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use teleop_common::config::Invalid;

use super::cache::{Evaluator, Halt};
use super::error::OptimError;
use super::outcome::{OptimResult, StopReason};
use super::problem::{Bounds, Cost};
use super::space::Space;
use super::{Algo, Optimizer};

/// One algorithm, as the shared run drives it.
pub(super) trait Search {
    /// Which algorithm this is.
    const ALGO: Algo;

    /// The parameters' ranges (the error names the tuner file's key).
    fn check(&self) -> Result<(), Invalid>;

    /// The algorithm proper, from its initial population (`space` holds the warm starts) to
    /// its natural end (`Ok`), or until the evaluator says it must stop (`Err`).
    fn search(
        &self,
        space: &Space,
        rng: &mut ChaCha8Rng,
        ev: &mut Evaluator<'_>,
    ) -> Result<(), Halt>;
}

impl<S: Search + Send> Optimizer for S {
    fn algo(&self) -> Algo {
        S::ALGO
    }

    fn run_from(
        &mut self,
        cost: &mut dyn Cost,
        bounds: &Bounds,
        budget_evals: usize,
        seed: u64,
        starts: &[Vec<f64>],
    ) -> Result<OptimResult, OptimError> {
        self.check()?;
        check_run_inputs(&*cost, bounds, budget_evals)?;
        let space = Space::new(bounds).with_starts(starts);
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let mut ev = Evaluator::new(cost, bounds, budget_evals);
        let stop = match self.search(&space, &mut rng, &mut ev) {
            Ok(()) => StopReason::Completed,
            Err(Halt::Budget) => StopReason::BudgetExhausted,
            Err(Halt::Cancelled) => StopReason::Cancelled,
            Err(Halt::Deadline) => StopReason::Deadline,
        };
        Ok(ev.finish(stop))
    }
}

/// Checks shared by every run: valid bounds of the cost's dimension, non-zero budget.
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
