//! The run driver both samplers share: the chains' storage (the current states and their
//! log densities, every stored draw and its log density) and the loop that checks the
//! target, evaluates the starts once, advances the chains, stores one draw per chain and
//! iteration, and reports progress.
//!
//! A sampler supplies only its iteration, as a [`Kernel`]: DRAM's two-stage lockstep, the
//! ensemble's two halves. Their iterations stay apart: they share no step, and each one's
//! order of random draws is part of its reproducibility.

use super::{
    Draws, LogDensity, McmcError, Progress, check_target_dim, diagnostics, evaluate_starts,
    report_progress,
};

/// One iteration of a sampler over all of its chains.
pub(crate) trait Kernel {
    /// Advances every chain by one iteration: `states[c]` and its log density
    /// `log_densities[c]` are replaced when chain `c` moves.
    fn iterate<T: LogDensity + ?Sized>(
        &mut self,
        target: &T,
        states: &mut [Vec<f64>],
        log_densities: &mut [f64],
    ) -> Result<(), McmcError>;

    /// Called after each iteration's draws are stored, with the states stored and the
    /// number of iterations so far (DRAM updates its moments and adapts here).
    fn stored(&mut self, _states: &[Vec<f64>], _iterations: usize) {}

    /// Moves of all chains since the start, at any stage.
    fn moves(&self) -> usize;
}

/// The chains of a sampler: where they are now and every draw so far.
#[derive(Debug, Clone)]
pub(crate) struct Chains {
    states: Vec<Vec<f64>>,
    /// Log densities of `states`; `None` until the first run evaluates the starts.
    state_log_densities: Option<Vec<f64>>,
    draws: Draws,
    draw_log_densities: Vec<Vec<f64>>,
    iterations: usize,
}

impl Chains {
    /// Chains at `starts`, each of `dim` parameters, with no draws yet.
    pub(crate) fn new(dim: usize, starts: Vec<Vec<f64>>) -> Self {
        let n_chains = starts.len();
        Self {
            states: starts,
            state_log_densities: None,
            draws: Draws::empty(dim, n_chains),
            draw_log_densities: vec![Vec::new(); n_chains],
            iterations: 0,
        }
    }

    /// Advances the chains by `n_iter` iterations of `kernel`, storing one draw per chain
    /// and iteration, and calls `progress` every `progress_every` iterations and after the
    /// last one.
    ///
    /// The first call evaluates the starts and fails with
    /// [`McmcError::StartOutsideSupport`] if one has a non-finite log density. On an error
    /// the stored draws are those after the last complete iteration, and the states are
    /// where the failed iteration left them.
    pub(crate) fn run<K: Kernel, T: LogDensity + ?Sized>(
        &mut self,
        kernel: &mut K,
        target: &T,
        n_iter: usize,
        progress_every: usize,
        mut progress: Option<&mut dyn FnMut(&Progress)>,
    ) -> Result<(), McmcError> {
        check_target_dim(target, self.draws.dim())?;
        let mut log_densities = match self.state_log_densities.take() {
            Some(values) => values,
            None => evaluate_starts(target, &self.states)?,
        };
        let mut outcome = Ok(());
        for done in 1..=n_iter {
            if let Err(error) = kernel.iterate(target, &mut self.states, &mut log_densities) {
                outcome = Err(error);
                break;
            }
            self.store(&log_densities);
            kernel.stored(&self.states, self.iterations);
            report_progress(&mut progress, progress_every, done, n_iter, || Progress {
                iterations_done: done,
                iterations_total: n_iter,
                iterations_overall: self.iterations,
                acceptance_rate: self.acceptance_rate(kernel.moves()),
                max_split_rhat: diagnostics::progress_split_rhat(&self.draws),
            });
        }
        self.state_log_densities = Some(log_densities);
        outcome
    }

    /// Stores the current states as one draw of every chain.
    fn store(&mut self, log_densities: &[f64]) {
        self.draws.push(&self.states);
        for (stored, &value) in self.draw_log_densities.iter_mut().zip(log_densities) {
            stored.push(value);
        }
        self.iterations += 1;
    }

    /// `moves` over the chain-iterations so far; zero before the first iteration.
    pub(crate) fn acceptance_rate(&self, moves: usize) -> f64 {
        let attempts = self.iterations * self.states.len();
        if attempts == 0 {
            0.0
        } else {
            moves as f64 / attempts as f64
        }
    }

    /// Current state of every chain.
    pub(crate) fn states(&self) -> &[Vec<f64>] {
        &self.states
    }

    /// Number of chains.
    pub(crate) fn n_chains(&self) -> usize {
        self.states.len()
    }

    /// Iterations completed, which equals the number of stored draws per chain.
    pub(crate) fn iterations(&self) -> usize {
        self.iterations
    }

    /// All stored draws.
    pub(crate) fn draws(&self) -> &Draws {
        &self.draws
    }

    /// Log density of every stored draw, per chain.
    pub(crate) fn log_densities(&self) -> &[Vec<f64>] {
        &self.draw_log_densities
    }

    /// Log densities of the stored draws without the first `burn` of every chain.
    pub(crate) fn log_densities_after(&self, burn: usize) -> Vec<Vec<f64>> {
        self.draw_log_densities
            .iter()
            .map(|chain| chain[burn.min(chain.len())..].to_vec())
            .collect()
    }
}
