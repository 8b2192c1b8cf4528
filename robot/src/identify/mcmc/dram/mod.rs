//! Delayed-rejection adaptive Metropolis (DRAM) with several chains advanced
//! in lockstep.
//!
//! The method is that of Haario, Laine, Mira & Saksman (2006), "DRAM:
//! Efficient adaptive MCMC", Statistics and Computing 16:339–354, as in
//! Laine's mcmcstat and its Python port pymcmcstat:
//!
//! - **Adaptive Metropolis** (Haario, Saksman & Tamminen 2001, Bernoulli
//!   7:223–242). The stage-1 proposal is N(x, C) with
//!   C = s_d · Cov + s_d · ε · I and s_d = 2.4²/d. Before `adapt_start`
//!   iterations C = s_d · Σ₀ with Σ₀ the caller's initial covariance. From
//!   iteration `adapt_start` on, C is refreshed every `adapt_interval`
//!   iterations from the running mean and covariance of all stored draws
//!   (those before `adapt_start` included), updated recursively after
//!   every iteration. All chains share one
//!   proposal estimated from their pooled draws (inter-chain adaptation in
//!   the sense of Craiu, Rosenthal & Yang 2009).
//! - **Two-stage delayed rejection** (Tierney & Mira 1999; Mira 2001). After
//!   a stage-1 rejection of y₁ the chain proposes y₂ ~ N(x, γ C) with
//!   γ = `dr_scale` and accepts it with
//!
//!   α₂ = min(1, [π(y₂) q₁(y₂, y₁) (1 − α₁(y₂, y₁))] / [π(x) q₁(x, y₁) (1 − α₁(x, y₁))]),
//!
//!   where α₁(a, b) = min(1, π(b)/π(a)) and q₁(a, b) is the stage-1 proposal
//!   density of b from a. The stage-2 densities cancel because N(x, γC) is
//!   symmetric in x and y₂; the q₁ ratio does not, and it is the `qfun` term
//!   of mcmcstat's `alphafun`.
//!
//! - **Independence steps** (optional, [`DramConfig::independence`]). Each
//!   chain's stage-1 proposal is, with probability `weight`, drawn from a fixed
//!   q = N(μ, Σ) instead of the random walk, and accepted with
//!   α = min(1, π(y) q(x) / (π(x) q(y))); a rejected independence proposal is
//!   not followed by a second stage. With q the Laplace approximation of a
//!   near-Gaussian posterior this draws nearly independent points (see
//!   [`super::independence`]).
//!
//! Every iteration evaluates the stage-1 proposals of all chains in one
//! [`LogDensity::log_density_batch`] call and the stage-2 proposals of the
//! chains rejected at stage 1 in a second call. Chain `c` draws its random
//! numbers from its own ChaCha8 stream `c` of the seed, in the fixed order
//! (independence coin, when independence steps are on), stage-1 normals,
//! stage-1 uniform, stage-2 normals, stage-2 uniform.

mod adapt;

use super::chains::{Chains, Kernel};
use super::independence::GaussianProposal;
use super::{
    Draws, LogDensity, McmcError, Progress, cholesky_factor, correlated_step, evaluate_batch,
    fill_standard_normal, seeded_rng, validate_starts,
};
use adapt::{RunningMoments, cholesky_with_jitter};
use nalgebra::DMatrix;
use rand::Rng;
use rand_chacha::ChaCha8Rng;

/// Minimum number of chains of a [`MultiDram`]; Vehtari et al. (2021)
/// recommend at least four chains for R-hat.
pub const MIN_CHAINS: usize = 4;

/// Settings of a [`MultiDram`] run.
#[derive(Debug, Clone, PartialEq)]
pub struct DramConfig {
    /// The proposal is refreshed after iteration t (counted from one over
    /// all calls to `run`) whenever t ≥ `adapt_start` and t − `adapt_start`
    /// is a multiple of `adapt_interval`; before the first refresh it is
    /// s_d times the initial covariance.
    pub adapt_start: usize,
    /// Iterations between refreshes of the adapted proposal; at least one.
    pub adapt_interval: usize,
    /// The regularisation ε of C = s_d · Cov + s_d · ε · I, in squared
    /// parameter units; finite and non-negative. It should be small against
    /// the smallest posterior variance, which is easiest when the parameters
    /// are scaled to comparable magnitudes.
    pub regularisation: f64,
    /// Whether a stage-1 rejection is followed by a second, smaller proposal.
    pub delayed_rejection: bool,
    /// Factor γ of the stage-2 proposal covariance γ C; finite and positive.
    /// The default 1/25 is mcmcstat's and pymcmcstat's, whose `drscale = 5`
    /// divides the Cholesky factor, and so the covariance by 25.
    pub dr_scale: f64,
    /// The progress callback runs every `progress_every` iterations and after
    /// the last one; at least one.
    pub progress_every: usize,
    /// Independence steps mixed into the random walk; `None`: none.
    pub independence: Option<IndependenceMix>,
}

/// Independence Metropolis–Hastings steps from a fixed proposal, taken instead of the
/// random walk's stage 1 with probability `weight`.
#[derive(Debug, Clone, PartialEq)]
pub struct IndependenceMix {
    /// The fixed proposal q.
    pub proposal: GaussianProposal,
    /// Probability in (0, 1] that a chain's step is an independence step.
    pub weight: f64,
    /// Whether the proposal follows the chains: at every refresh of the random walk's
    /// proposal, q becomes N(pooled mean, pooled covariance) of the draws so far (an adaptive
    /// independence sampler, Holden, Hauge & Holden 2009, Ann. Appl. Probab. 19:395–413;
    /// Giordani & Kohn 2010, J. Comput. Graph. Statist. 19:243–259), which corrects a
    /// starting q that is narrower or turned against the posterior.
    pub adapt: bool,
}

impl Default for DramConfig {
    fn default() -> Self {
        Self {
            adapt_start: 500,
            adapt_interval: 100,
            regularisation: 1e-10,
            delayed_rejection: true,
            dr_scale: 1.0 / 25.0,
            progress_every: 500,
            independence: None,
        }
    }
}

impl DramConfig {
    fn validate(&self) -> Result<(), McmcError> {
        if self.adapt_interval == 0 {
            return Err(McmcError::InvalidArgument(
                "adapt_interval must be at least one",
            ));
        }
        if !(self.regularisation.is_finite() && self.regularisation >= 0.0) {
            return Err(McmcError::InvalidArgument(
                "regularisation must be finite and non-negative",
            ));
        }
        if !(self.dr_scale.is_finite() && self.dr_scale > 0.0) {
            return Err(McmcError::InvalidArgument(
                "dr_scale must be finite and positive",
            ));
        }
        if self.progress_every == 0 {
            return Err(McmcError::InvalidArgument(
                "progress_every must be at least one",
            ));
        }
        if let Some(mix) = &self.independence
            && !(mix.weight > 0.0 && mix.weight <= 1.0)
        {
            return Err(McmcError::InvalidArgument(
                "the independence weight must be in (0, 1]",
            ));
        }
        Ok(())
    }
}

/// Several DRAM chains that share one adapted proposal and advance in
/// lockstep, so that each proposal stage of all chains is one batch.
///
/// [`MultiDram::run`] may be called repeatedly; a run of `a` iterations
/// followed by one of `b` gives the same draws as a single run of `a + b`.
#[derive(Debug, Clone)]
pub struct MultiDram {
    chains: Chains,
    lockstep: Lockstep,
}

/// Everything of a [`MultiDram`] but its chains: the proposal, its adaptation, the
/// random streams and the counts; one lockstep iteration is its [`Kernel::iterate`].
#[derive(Debug, Clone)]
struct Lockstep {
    config: DramConfig,
    dim: usize,
    /// s_d = 2.4² / d.
    scale_factor: f64,
    rngs: Vec<ChaCha8Rng>,
    proposal_covariance: DMatrix<f64>,
    proposal_factor: DMatrix<f64>,
    /// The independence steps' current proposal (the configured one, or its adaptation).
    independence: Option<GaussianProposal>,
    moments: RunningMoments,
    stage1_accepted: Vec<usize>,
    stage2_proposed: Vec<usize>,
    stage2_accepted: Vec<usize>,
    independence_proposed: Vec<usize>,
    independence_accepted: Vec<usize>,
    jittered_adaptations: usize,
    skipped_adaptations: usize,
    scratch: Scratch,
}

/// Buffers reused by every iteration.
#[derive(Debug, Clone)]
struct Scratch {
    stage1_normals: Vec<Vec<f64>>,
    stage1_proposals: Vec<Vec<f64>>,
    stage1_log_densities: Vec<f64>,
    stage1_accept: Vec<bool>,
    /// Whether each chain's stage 1 is an independence step; ln q of its proposal.
    stage1_independent: Vec<bool>,
    stage1_log_q: Vec<f64>,
    stage2_normals: Vec<Vec<f64>>,
    stage2_proposals: Vec<Vec<f64>>,
    stage2_log_densities: Vec<f64>,
    stage2_chains: Vec<usize>,
}

impl Scratch {
    fn new(dim: usize, n_chains: usize) -> Self {
        let per_chain_vectors = vec![vec![0.0; dim]; n_chains];
        Self {
            stage1_normals: per_chain_vectors.clone(),
            stage1_proposals: per_chain_vectors.clone(),
            stage1_log_densities: vec![f64::NEG_INFINITY; n_chains],
            stage1_accept: vec![false; n_chains],
            stage1_independent: vec![false; n_chains],
            stage1_log_q: vec![0.0; n_chains],
            stage2_normals: per_chain_vectors.clone(),
            stage2_proposals: per_chain_vectors,
            stage2_log_densities: vec![f64::NEG_INFINITY; n_chains],
            stage2_chains: Vec::with_capacity(n_chains),
        }
    }
}

impl MultiDram {
    /// Sets up `starts.len()` chains (at least [`MIN_CHAINS`]) at the given
    /// starting points.
    ///
    /// `initial_cov` is an estimate of the posterior covariance, for example
    /// the Laplace covariance of [`super::map::laplace_approximation`]; the
    /// proposal before adaptation is s_d · `initial_cov`, the same scaling
    /// that the adapted proposal applies to the sample covariance. It must
    /// be finite, symmetric and positive definite. The starts are evaluated
    /// by the first call to [`MultiDram::run`].
    pub fn new(
        config: DramConfig,
        starts: Vec<Vec<f64>>,
        initial_cov: DMatrix<f64>,
        seed: u64,
    ) -> Result<Self, McmcError> {
        config.validate()?;
        if starts.len() < MIN_CHAINS {
            return Err(McmcError::TooFewChains {
                required: MIN_CHAINS,
                found: starts.len(),
            });
        }
        let dim = validate_starts(&starts)?;
        if let Some(mix) = &config.independence
            && mix.proposal.dim() != dim
        {
            return Err(McmcError::DimensionMismatch {
                context: "independence proposal",
                expected: dim,
                found: mix.proposal.dim(),
            });
        }
        if initial_cov.nrows() != dim || initial_cov.ncols() != dim {
            return Err(McmcError::DimensionMismatch {
                context: "initial covariance",
                expected: dim,
                found: initial_cov.nrows().max(initial_cov.ncols()),
            });
        }
        let scale_factor = 2.4 * 2.4 / dim as f64;
        let proposal_covariance = initial_cov * scale_factor;
        let proposal_factor = cholesky_factor(&proposal_covariance, "the initial covariance")?;
        let n_chains = starts.len();
        let rngs = (0..n_chains)
            .map(|chain| seeded_rng(seed, chain as u64))
            .collect();
        let independence = config.independence.as_ref().map(|m| m.proposal.clone());
        Ok(Self {
            chains: Chains::new(dim, starts),
            lockstep: Lockstep {
                config,
                dim,
                scale_factor,
                rngs,
                proposal_covariance,
                proposal_factor,
                independence,
                moments: RunningMoments::new(dim),
                stage1_accepted: vec![0; n_chains],
                stage2_proposed: vec![0; n_chains],
                stage2_accepted: vec![0; n_chains],
                independence_proposed: vec![0; n_chains],
                independence_accepted: vec![0; n_chains],
                jittered_adaptations: 0,
                skipped_adaptations: 0,
                scratch: Scratch::new(dim, n_chains),
            },
        })
    }

    /// Advances every chain by `n_iter` iterations, storing one draw per
    /// chain and iteration.
    ///
    /// The first call evaluates the starts and fails with
    /// [`McmcError::StartOutsideSupport`] if one has a non-finite log
    /// density. On an error the stored draws and current states are those
    /// after the last complete iteration.
    pub fn run<T: LogDensity + ?Sized>(
        &mut self,
        target: &T,
        n_iter: usize,
        progress: Option<&mut dyn FnMut(&Progress)>,
    ) -> Result<(), McmcError> {
        let every = self.lockstep.config.progress_every;
        self.chains
            .run(&mut self.lockstep, target, n_iter, every, progress)
    }

    /// The configuration the sampler was built with.
    pub fn config(&self) -> &DramConfig {
        &self.lockstep.config
    }

    /// Number of parameters.
    pub fn dim(&self) -> usize {
        self.lockstep.dim
    }

    /// Number of chains.
    pub fn n_chains(&self) -> usize {
        self.chains.n_chains()
    }

    /// Iterations completed, which equals the number of stored draws per chain.
    pub fn iterations(&self) -> usize {
        self.chains.iterations()
    }

    /// All stored draws.
    pub fn samples(&self) -> &Draws {
        self.chains.draws()
    }

    /// The stored draws without the first `burn` of every chain.
    pub fn samples_after(&self, burn: usize) -> Draws {
        self.chains.draws().after(burn)
    }

    /// Log density of every stored draw, per chain.
    pub fn log_densities(&self) -> &[Vec<f64>] {
        self.chains.log_densities()
    }

    /// Log densities of the stored draws without the first `burn` of every chain.
    pub fn log_densities_after(&self, burn: usize) -> Vec<Vec<f64>> {
        self.chains.log_densities_after(burn)
    }

    /// Current state of every chain.
    pub fn current_states(&self) -> &[Vec<f64>] {
        self.chains.states()
    }

    /// Stage-1 acceptances per chain.
    pub fn stage1_accepted(&self) -> &[usize] {
        &self.lockstep.stage1_accepted
    }

    /// Stage-2 proposals per chain (the stage-1 rejections when delayed
    /// rejection is enabled).
    pub fn stage2_proposed(&self) -> &[usize] {
        &self.lockstep.stage2_proposed
    }

    /// Stage-2 acceptances per chain.
    pub fn stage2_accepted(&self) -> &[usize] {
        &self.lockstep.stage2_accepted
    }

    /// Independence proposals per chain.
    pub fn independence_proposed(&self) -> &[usize] {
        &self.lockstep.independence_proposed
    }

    /// Independence proposals accepted per chain.
    pub fn independence_accepted(&self) -> &[usize] {
        &self.lockstep.independence_accepted
    }

    /// Fraction of the independence proposals accepted over all chains; `None` before the
    /// first one (or without independence steps).
    pub fn independence_acceptance(&self) -> Option<f64> {
        let proposed: usize = self.lockstep.independence_proposed.iter().sum();
        (proposed > 0).then(|| {
            self.lockstep.independence_accepted.iter().sum::<usize>() as f64 / proposed as f64
        })
    }

    /// Fraction of chain-iterations that moved the chain at either stage;
    /// zero before the first iteration.
    pub fn acceptance_rate(&self) -> f64 {
        self.chains.acceptance_rate(self.lockstep.moves())
    }

    /// Covariance C of the current stage-1 proposal; the stage-2 proposal
    /// uses `dr_scale` · C.
    pub fn proposal_covariance(&self) -> &DMatrix<f64> {
        &self.lockstep.proposal_covariance
    }

    /// Sample covariance (divisor n − 1) of all stored draws of all chains,
    /// the estimate the adaptation uses; `None` before two draws exist.
    pub fn running_covariance(&self) -> Option<DMatrix<f64>> {
        self.lockstep.moments.covariance()
    }

    /// Adaptations whose covariance needed added jitter on the diagonal to
    /// become positive definite.
    pub fn jittered_adaptations(&self) -> usize {
        self.lockstep.jittered_adaptations
    }

    /// Adaptations that kept the previous proposal because the pooled
    /// covariance was zero, non-finite, or not made positive definite by
    /// jitter up to its own mean diagonal.
    pub fn skipped_adaptations(&self) -> usize {
        self.lockstep.skipped_adaptations
    }
}

impl Kernel for Lockstep {
    /// One lockstep iteration of all chains: stage-1 proposals as one batch, the stage-1
    /// decisions, the stage-2 proposals of the chains rejected as a second batch, and
    /// their decisions.
    fn iterate<T: LogDensity + ?Sized>(
        &mut self,
        target: &T,
        states: &mut [Vec<f64>],
        log_densities: &mut [f64],
    ) -> Result<(), McmcError> {
        self.propose_stage1(states);
        evaluate_batch(
            target,
            &self.scratch.stage1_proposals,
            &mut self.scratch.stage1_log_densities,
        )?;
        let stage2_step = self.config.dr_scale.sqrt();
        self.decide_stage1(states, log_densities, stage2_step);
        let n_stage2 = self.scratch.stage2_chains.len();
        if n_stage2 > 0 {
            evaluate_batch(
                target,
                &self.scratch.stage2_proposals[..n_stage2],
                &mut self.scratch.stage2_log_densities[..n_stage2],
            )?;
        }
        self.move_stage1(states, log_densities);
        self.decide_stage2(states, log_densities, stage2_step);
        Ok(())
    }

    /// Pools the stored states into the running moments and refreshes the proposal when
    /// the iteration count says so.
    fn stored(&mut self, states: &[Vec<f64>], iterations: usize) {
        for state in states {
            self.moments.push(state);
        }
        if iterations >= self.config.adapt_start
            && (iterations - self.config.adapt_start).is_multiple_of(self.config.adapt_interval)
        {
            self.adapt();
        }
    }

    fn moves(&self) -> usize {
        self.stage1_accepted.iter().sum::<usize>() + self.stage2_accepted.iter().sum::<usize>()
    }
}

impl Lockstep {
    /// Every chain's stage-1 proposal: its independence coin, then a draw from q or a
    /// random-walk step.
    fn propose_stage1(&mut self, states: &[Vec<f64>]) {
        let scratch = &mut self.scratch;
        let weight = self.config.independence.as_ref().map(|m| m.weight);
        let mix = self.independence.as_ref();
        for (chain, rng) in self.rngs.iter_mut().enumerate() {
            let independent = weight.is_some_and(|w| rng.random::<f64>() < w);
            scratch.stage1_independent[chain] = independent;
            match mix {
                Some(q) if independent => {
                    scratch.stage1_log_q[chain] = q.sample(
                        rng,
                        &mut scratch.stage1_normals[chain],
                        &mut scratch.stage1_proposals[chain],
                    );
                }
                _ => {
                    fill_standard_normal(rng, &mut scratch.stage1_normals[chain]);
                    correlated_step(
                        &mut scratch.stage1_proposals[chain],
                        &states[chain],
                        &self.proposal_factor,
                        &scratch.stage1_normals[chain],
                        1.0,
                    );
                }
            }
        }
    }

    /// Every chain's stage-1 decision, and the stage-2 proposal of each random-walk
    /// rejection when delayed rejection is on (listed in `stage2_chains`).
    fn decide_stage1(&mut self, states: &[Vec<f64>], log_densities: &[f64], stage2_step: f64) {
        let scratch = &mut self.scratch;
        let mix = self.independence.as_ref();
        scratch.stage2_chains.clear();
        for (chain, rng) in self.rngs.iter_mut().enumerate() {
            let independent = scratch.stage1_independent[chain];
            let mut log_ratio = scratch.stage1_log_densities[chain] - log_densities[chain];
            if let Some(q) = mix
                && independent
            {
                // The proposal's density does not cancel: + ln q(x) − ln q(y).
                log_ratio += q.log_density(&states[chain]) - scratch.stage1_log_q[chain];
                self.independence_proposed[chain] += 1;
            }
            let accept = rng.random::<f64>().ln() < log_ratio;
            scratch.stage1_accept[chain] = accept;
            if accept && independent {
                self.independence_accepted[chain] += 1;
            }
            if !accept && !independent && self.config.delayed_rejection {
                let slot = scratch.stage2_chains.len();
                fill_standard_normal(rng, &mut scratch.stage2_normals[chain]);
                correlated_step(
                    &mut scratch.stage2_proposals[slot],
                    &states[chain],
                    &self.proposal_factor,
                    &scratch.stage2_normals[chain],
                    stage2_step,
                );
                scratch.stage2_chains.push(chain);
            }
        }
    }

    /// Moves the chains whose stage-1 proposal was accepted.
    fn move_stage1(&mut self, states: &mut [Vec<f64>], log_densities: &mut [f64]) {
        let scratch = &mut self.scratch;
        for (chain, &accept) in scratch.stage1_accept.iter().enumerate() {
            if accept {
                std::mem::swap(&mut states[chain], &mut scratch.stage1_proposals[chain]);
                log_densities[chain] = scratch.stage1_log_densities[chain];
                self.stage1_accepted[chain] += 1;
            }
        }
    }

    /// The stage-2 decisions of the chains rejected at stage 1, and their moves.
    fn decide_stage2(
        &mut self,
        states: &mut [Vec<f64>],
        log_densities: &mut [f64],
        stage2_step: f64,
    ) {
        let scratch = &mut self.scratch;
        for (slot, &chain) in scratch.stage2_chains.iter().enumerate() {
            self.stage2_proposed[chain] += 1;
            let log_q1_ratio = stage1_log_density_ratio(
                &scratch.stage1_normals[chain],
                &scratch.stage2_normals[chain],
                stage2_step,
            );
            let log_alpha = stage2_log_acceptance(
                log_densities[chain],
                scratch.stage1_log_densities[chain],
                scratch.stage2_log_densities[slot],
                log_q1_ratio,
            );
            if self.rngs[chain].random::<f64>().ln() < log_alpha {
                std::mem::swap(&mut states[chain], &mut scratch.stage2_proposals[slot]);
                log_densities[chain] = scratch.stage2_log_densities[slot];
                self.stage2_accepted[chain] += 1;
            }
        }
    }

    /// Refreshes the stage-1 proposal from the pooled running covariance.
    fn adapt(&mut self) {
        let Some(covariance) = self.moments.covariance() else {
            return;
        };
        // The pooled moments of every draw so far (the starts' over-dispersion included,
        // which widens q a little: a narrower estimate from fewer draws accepted less).
        if self.config.independence.as_ref().is_some_and(|m| m.adapt)
            && let Ok(q) =
                GaussianProposal::new(self.moments.mean.iter().copied().collect(), &covariance)
        {
            self.independence = Some(q);
        }
        let mut proposal = covariance * self.scale_factor;
        for i in 0..self.dim {
            proposal[(i, i)] += self.scale_factor * self.config.regularisation;
        }
        match cholesky_with_jitter(proposal) {
            Some(factorised) => {
                if factorised.jittered {
                    self.jittered_adaptations += 1;
                }
                self.proposal_covariance = factorised.matrix;
                self.proposal_factor = factorised.factor;
            }
            None => self.skipped_adaptations += 1,
        }
    }
}

/// ln q₁(y₂, y₁) − ln q₁(x, y₁) for y₁ = x + L z₁ and y₂ = x + s L z₂ with
/// q₁ = N(·, L Lᵀ): since L⁻¹(y₁ − y₂) = z₁ − s z₂ and L⁻¹(y₁ − x) = z₁,
/// the ratio is −½ (‖z₁ − s z₂‖² − ‖z₁‖²) and needs no triangular solve.
fn stage1_log_density_ratio(stage1_normals: &[f64], stage2_normals: &[f64], step: f64) -> f64 {
    let (from_y2, from_x) = stage1_normals.iter().zip(stage2_normals).fold(
        (0.0, 0.0),
        |(from_y2, from_x), (&z1, &z2)| {
            let offset = z1 - step * z2;
            (from_y2 + offset * offset, from_x + z1 * z1)
        },
    );
    -0.5 * (from_y2 - from_x)
}

/// ln α₂ of two-stage delayed rejection with a stage-2 proposal symmetric in
/// x and y₂:
///
/// ln α₂ = min(0, ln π(y₂) − ln π(x) + `log_q1_ratio`
///               + ln(1 − α₁(y₂, y₁)) − ln(1 − α₁(x, y₁)))
///
/// with α₁(a, b) = min(1, π(b)/π(a)) and `log_q1_ratio` =
/// ln q₁(y₂, y₁) − ln q₁(x, y₁). Requires ln π(x) finite and y₁ rejected
/// from x, so that α₁(x, y₁) < 1.
fn stage2_log_acceptance(log_x: f64, log_y1: f64, log_y2: f64, log_q1_ratio: f64) -> f64 {
    if log_y2 == f64::NEG_INFINITY {
        return f64::NEG_INFINITY;
    }
    let log_not_alpha1_from_y2 = ln_one_minus_exp((log_y1 - log_y2).min(0.0));
    let log_not_alpha1_from_x = ln_one_minus_exp((log_y1 - log_x).min(0.0));
    (log_y2 - log_x + log_q1_ratio + log_not_alpha1_from_y2 - log_not_alpha1_from_x).min(0.0)
}

/// ln(1 − eᵃ) for a ≤ 0, accurate near both ends (Mächler 2012); −∞ at a = 0.
fn ln_one_minus_exp(a: f64) -> f64 {
    if a > -std::f64::consts::LN_2 {
        (-a.exp_m1()).ln()
    } else {
        (-a.exp()).ln_1p()
    }
}

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used, clippy::expect_used)]

    use super::*;
    use crate::identify::mcmc::test_support::{BatchRecorder, GaussianTarget};
    use nalgebra::DVector;
    use rand::Rng;
    use rand_distr::StandardNormal;

    fn standard_starts(count: usize, dim: usize) -> Vec<Vec<f64>> {
        (0..count)
            .map(|c| (0..dim).map(|i| 0.1 * (c + i) as f64 - 0.2).collect())
            .collect()
    }

    fn gaussian_2d() -> GaussianTarget {
        GaussianTarget::new(
            vec![1.0, -2.0],
            DMatrix::from_row_slice(2, 2, &[1.0, 0.6, 0.6, 2.0]),
        )
    }

    fn log_gaussian_density(point: &[f64], centre: &[f64], variance: f64) -> f64 {
        -0.5 * point
            .iter()
            .zip(centre)
            .map(|(p, c)| (p - c).powi(2))
            .sum::<f64>()
            / variance
    }

    /// Checks the detailed-balance identity of the two-stage kernel for
    /// random triples (x, y₁, y₂) of a 2-d Gaussian target with isotropic
    /// proposals, using `log_alpha2` as the stage-2 rule. The stage-2
    /// proposal density is symmetric in x and y₂, so it cancels from both
    /// sides. Returns the largest absolute difference between the two sides
    /// on the log scale.
    fn worst_detailed_balance_error(log_alpha2: impl Fn(f64, f64, f64, f64) -> f64) -> f64 {
        let target = gaussian_2d();
        let mut rng = crate::identify::mcmc::seeded_rng(99, 0);
        let stage1_variance = 4.0;
        let mut worst: f64 = 0.0;
        let mut checked = 0;
        while checked < 2000 {
            let mut point = || -> Vec<f64> {
                (0..2)
                    .map(|_| 3.0 * rng.sample::<f64, _>(StandardNormal))
                    .collect()
            };
            let (x, y1, y2) = (point(), point(), point());
            let (lx, ly1, ly2) = (
                target.log_density(&x),
                target.log_density(&y1),
                target.log_density(&y2),
            );
            // The forward path needs y₁ rejectable from x and the reverse
            // path needs it rejectable from y₂.
            if ly1 >= lx || ly1 >= ly2 {
                continue;
            }
            checked += 1;
            let q1 = |from: &[f64], to: &[f64]| log_gaussian_density(to, from, stage1_variance);
            let forward_q1_ratio = q1(&y2, &y1) - q1(&x, &y1);
            let reverse_q1_ratio = q1(&x, &y1) - q1(&y2, &y1);
            let log_not_alpha1 = |from: f64, to: f64| ln_one_minus_exp((to - from).min(0.0));
            // π(x) q₁(x,y₁) (1 − α₁(x,y₁)) q₂(x,y₂) α₂(x,y₁,y₂) with the
            // symmetric q₂ dropped from both sides.
            let forward = lx
                + q1(&x, &y1)
                + log_not_alpha1(lx, ly1)
                + log_alpha2(lx, ly1, ly2, forward_q1_ratio);
            let reverse = ly2
                + q1(&y2, &y1)
                + log_not_alpha1(ly2, ly1)
                + log_alpha2(ly2, ly1, lx, reverse_q1_ratio);
            worst = worst.max((forward - reverse).abs());
        }
        worst
    }

    #[test]
    fn stage2_acceptance_satisfies_detailed_balance() {
        let worst = worst_detailed_balance_error(stage2_log_acceptance);
        assert!(worst < 1e-9, "detailed balance violated by {worst}");
    }

    #[test]
    fn stage2_acceptance_without_q1_ratio_violates_detailed_balance() {
        // The same check applied to the rule without the q₁ ratio (a common
        // mistake) must fail, which shows that the check has power.
        let without_q1 =
            |lx: f64, ly1: f64, ly2: f64, _ratio: f64| stage2_log_acceptance(lx, ly1, ly2, 0.0);
        let worst = worst_detailed_balance_error(without_q1);
        assert!(worst > 0.1, "the q1-free rule passed with error {worst}");
    }

    #[test]
    fn stage1_ratio_matches_direct_gaussian_densities() {
        let factor = DMatrix::from_row_slice(2, 2, &[1.5, 0.0, 0.4, 0.7]);
        let covariance = &factor * factor.transpose();
        let precision = covariance.clone().try_inverse().unwrap();
        let x = [0.3, -1.0];
        let z1 = [0.8, -1.3];
        let z2 = [-0.4, 0.9];
        let step = 0.2;
        let mut y1 = vec![0.0; 2];
        let mut y2 = vec![0.0; 2];
        correlated_step(&mut y1, &x, &factor, &z1, 1.0);
        correlated_step(&mut y2, &x, &factor, &z2, step);
        let log_q = |from: &[f64], to: &[f64]| {
            let d = DVector::from_iterator(2, to.iter().zip(from).map(|(t, f)| t - f));
            -0.5 * (d.transpose() * &precision * &d)[(0, 0)]
        };
        let expected = log_q(&y2, &y1) - log_q(&x, &y1);
        let value = stage1_log_density_ratio(&z1, &z2, step);
        assert!((value - expected).abs() < 1e-12, "{value} vs {expected}");
    }

    #[test]
    fn ln_one_minus_exp_is_accurate_at_both_ends() {
        assert_eq!(ln_one_minus_exp(0.0), f64::NEG_INFINITY);
        assert_eq!(ln_one_minus_exp(f64::NEG_INFINITY), 0.0);
        assert!((ln_one_minus_exp(-1e-20) - (1e-20f64).ln()).abs() < 1e-12);
        assert!((ln_one_minus_exp(-50.0) + (-50.0f64).exp()).abs() < 1e-30);
        assert!((ln_one_minus_exp(-1.0) - (1.0 - (-1.0f64).exp()).ln()).abs() < 1e-15);
    }

    #[test]
    fn same_seed_gives_identical_draws_and_other_seed_differs() {
        let target = gaussian_2d();
        let cov = DMatrix::identity(2, 2);
        let config = DramConfig {
            adapt_start: 50,
            adapt_interval: 20,
            ..DramConfig::default()
        };
        let run = |seed: u64| {
            let mut sampler =
                MultiDram::new(config.clone(), standard_starts(4, 2), cov.clone(), seed).unwrap();
            sampler.run(&target, 400, None).unwrap();
            sampler
        };
        let first = run(7);
        let second = run(7);
        let other = run(8);
        let bits = |s: &MultiDram| -> Vec<u64> {
            s.samples()
                .to_nested()
                .iter()
                .flatten()
                .flatten()
                .map(|v| v.to_bits())
                .collect()
        };
        assert_eq!(bits(&first), bits(&second));
        assert_eq!(first.log_densities(), second.log_densities());
        assert_eq!(first.stage1_accepted(), second.stage1_accepted());
        assert_ne!(bits(&first), bits(&other));
    }

    #[test]
    fn running_in_blocks_equals_one_run() {
        let target = gaussian_2d();
        let config = DramConfig {
            adapt_start: 30,
            adapt_interval: 7,
            ..DramConfig::default()
        };
        let make = || {
            MultiDram::new(
                config.clone(),
                standard_starts(4, 2),
                DMatrix::identity(2, 2),
                3,
            )
            .unwrap()
        };
        let mut whole = make();
        whole.run(&target, 300, None).unwrap();
        let mut blocks = make();
        blocks.run(&target, 100, None).unwrap();
        blocks.run(&target, 0, None).unwrap();
        blocks.run(&target, 200, None).unwrap();
        assert_eq!(whole.samples(), blocks.samples());
        assert_eq!(whole.proposal_covariance(), blocks.proposal_covariance());
        assert_eq!(blocks.iterations(), 300);
        assert_eq!(blocks.samples().n_draws(), 300);
    }

    #[test]
    fn stages_are_evaluated_as_one_batch_each() {
        let recorder = BatchRecorder::new(gaussian_2d());
        // A proposal far too wide forces many stage-2 proposals.
        let mut sampler = MultiDram::new(
            DramConfig {
                adapt_start: 10_000,
                ..DramConfig::default()
            },
            standard_starts(6, 2),
            DMatrix::identity(2, 2) * 25.0,
            1,
        )
        .unwrap();
        sampler.run(&recorder, 0, None).unwrap();
        assert_eq!(recorder.batch_sizes(), vec![6], "the starts form one batch");
        let mut iterations_with_stage2 = 0;
        for _ in 0..50 {
            let calls_before = recorder.batch_sizes().len();
            let stage2_before: usize = sampler.stage2_proposed().iter().sum();
            sampler.run(&recorder, 1, None).unwrap();
            let new_calls = recorder.batch_sizes()[calls_before..].to_vec();
            let stage2_new = sampler.stage2_proposed().iter().sum::<usize>() - stage2_before;
            if stage2_new == 0 {
                assert_eq!(new_calls, vec![6]);
            } else {
                assert_eq!(new_calls, vec![6, stage2_new]);
                iterations_with_stage2 += 1;
            }
        }
        assert!(iterations_with_stage2 > 25, "expected many stage-2 batches");
    }

    #[test]
    fn progress_is_reported_every_n_iterations_and_at_the_end() {
        let target = gaussian_2d();
        let mut sampler = MultiDram::new(
            DramConfig {
                progress_every: 250,
                ..DramConfig::default()
            },
            standard_starts(4, 2),
            DMatrix::identity(2, 2),
            0,
        )
        .unwrap();
        let mut reports = Vec::new();
        {
            let mut record = |progress: &Progress| reports.push(*progress);
            sampler.run(&target, 1_100, Some(&mut record)).unwrap();
        }
        let done: Vec<usize> = reports.iter().map(|p| p.iterations_done).collect();
        assert_eq!(done, vec![250, 500, 750, 1_000, 1_100]);
        assert!(reports.iter().all(|p| p.iterations_total == 1_100));
        let last = reports.last().unwrap();
        assert_eq!(last.iterations_overall, 1_100);
        assert_eq!(last.acceptance_rate, sampler.acceptance_rate());
        let rhat = last.max_split_rhat.unwrap();
        assert!(rhat > 0.99 && rhat < 1.1, "rhat {rhat}");
        // A second block counts its own iterations and the overall total.
        let mut overall = Vec::new();
        {
            let mut record = |progress: &Progress| {
                overall.push((progress.iterations_done, progress.iterations_overall));
            };
            sampler.run(&target, 300, Some(&mut record)).unwrap();
        }
        assert_eq!(overall, vec![(250, 1_350), (300, 1_400)]);
    }

    #[test]
    fn delayed_rejection_can_be_disabled() {
        let target = gaussian_2d();
        let mut sampler = MultiDram::new(
            DramConfig {
                delayed_rejection: false,
                ..DramConfig::default()
            },
            standard_starts(4, 2),
            DMatrix::identity(2, 2) * 25.0,
            2,
        )
        .unwrap();
        sampler.run(&target, 200, None).unwrap();
        assert!(sampler.stage2_proposed().iter().all(|&n| n == 0));
        assert!(sampler.stage1_accepted().iter().sum::<usize>() > 0);
    }

    #[test]
    fn zero_pooled_covariance_keeps_the_previous_proposal() {
        // Only the exact start has a finite density, so no proposal is ever
        // accepted and every draw equals the start.
        struct SinglePoint;
        impl LogDensity for SinglePoint {
            fn dim(&self) -> usize {
                2
            }
            fn log_density_batch(&self, thetas: &[Vec<f64>], out: &mut [f64]) {
                for (theta, value) in thetas.iter().zip(out.iter_mut()) {
                    *value = if theta == &[0.5, 0.5] {
                        0.0
                    } else {
                        f64::NEG_INFINITY
                    };
                }
            }
        }
        let initial = DMatrix::identity(2, 2);
        let mut sampler = MultiDram::new(
            DramConfig {
                adapt_start: 5,
                adapt_interval: 5,
                regularisation: 0.0,
                ..DramConfig::default()
            },
            vec![vec![0.5, 0.5]; 4],
            initial.clone(),
            4,
        )
        .unwrap();
        sampler.run(&SinglePoint, 20, None).unwrap();
        assert_eq!(sampler.acceptance_rate(), 0.0);
        assert_eq!(sampler.skipped_adaptations(), 4);
        assert_eq!(
            sampler.proposal_covariance(),
            &(initial * (2.4 * 2.4 / 2.0))
        );
        assert!(
            sampler
                .samples()
                .to_nested()
                .iter()
                .flatten()
                .all(|draw| draw == &[0.5, 0.5])
        );
    }

    #[test]
    fn rank_deficient_pooled_covariance_is_jittered() {
        // With regularisation 0 and four chains in five dimensions, the
        // pooled covariance after one iteration has rank at most three.
        let target = GaussianTarget::new(vec![0.0; 5], DMatrix::identity(5, 5));
        let mut sampler = MultiDram::new(
            DramConfig {
                adapt_start: 1,
                adapt_interval: 1_000,
                regularisation: 0.0,
                ..DramConfig::default()
            },
            standard_starts(4, 5),
            DMatrix::identity(5, 5),
            5,
        )
        .unwrap();
        sampler.run(&target, 1, None).unwrap();
        assert_eq!(
            sampler.jittered_adaptations() + sampler.skipped_adaptations(),
            1
        );
        sampler.run(&target, 100, None).unwrap();
        assert!(
            sampler
                .samples()
                .to_nested()
                .iter()
                .flatten()
                .flatten()
                .all(|v| v.is_finite())
        );
    }

    #[test]
    fn invalid_inputs_are_rejected() {
        let cov = DMatrix::identity(2, 2);
        assert_eq!(
            MultiDram::new(DramConfig::default(), standard_starts(3, 2), cov.clone(), 0).err(),
            Some(McmcError::TooFewChains {
                required: 4,
                found: 3
            })
        );
        let not_definite = DMatrix::from_row_slice(2, 2, &[1.0, 2.0, 2.0, 1.0]);
        assert_eq!(
            MultiDram::new(
                DramConfig::default(),
                standard_starts(4, 2),
                not_definite,
                0
            )
            .err(),
            Some(McmcError::NotPositiveDefinite("the initial covariance"))
        );
        let asymmetric = DMatrix::from_row_slice(2, 2, &[1.0, 0.1, 0.0, 1.0]);
        assert!(
            MultiDram::new(DramConfig::default(), standard_starts(4, 2), asymmetric, 0).is_err()
        );
        assert!(matches!(
            MultiDram::new(DramConfig::default(), standard_starts(4, 3), cov.clone(), 0),
            Err(McmcError::DimensionMismatch { .. })
        ));
        assert!(
            MultiDram::new(
                DramConfig {
                    dr_scale: 0.0,
                    ..DramConfig::default()
                },
                standard_starts(4, 2),
                cov.clone(),
                0
            )
            .is_err()
        );
        let mut sampler =
            MultiDram::new(DramConfig::default(), standard_starts(4, 2), cov, 0).unwrap();
        let wrong_dim = GaussianTarget::new(vec![0.0; 3], DMatrix::identity(3, 3));
        assert!(matches!(
            sampler.run(&wrong_dim, 10, None),
            Err(McmcError::DimensionMismatch { .. })
        ));
    }

    #[test]
    fn start_outside_support_is_an_error() {
        let target = gaussian_2d().with_box(vec![-1.0, -1.0], vec![1.0, 1.0]);
        let mut starts = standard_starts(4, 2);
        starts[2] = vec![5.0, 0.0];
        let mut sampler =
            MultiDram::new(DramConfig::default(), starts, DMatrix::identity(2, 2), 0).unwrap();
        assert_eq!(
            sampler.run(&target, 10, None),
            Err(McmcError::StartOutsideSupport {
                chain: 2,
                value: f64::NEG_INFINITY
            })
        );
        assert_eq!(sampler.iterations(), 0);
    }

    #[test]
    fn positive_infinite_log_density_is_an_error() {
        struct Broken;
        impl LogDensity for Broken {
            fn dim(&self) -> usize {
                1
            }
            fn log_density_batch(&self, thetas: &[Vec<f64>], out: &mut [f64]) {
                for (theta, value) in thetas.iter().zip(out.iter_mut()) {
                    *value = if theta[0] > 2.0 { f64::INFINITY } else { 0.0 };
                }
            }
        }
        let mut sampler = MultiDram::new(
            DramConfig::default(),
            vec![vec![0.0]; 4],
            DMatrix::identity(1, 1),
            0,
        )
        .unwrap();
        assert_eq!(
            sampler.run(&Broken, 1000, None),
            Err(McmcError::PositiveInfiniteLogDensity)
        );
        let completed = sampler.iterations();
        assert_eq!(sampler.samples().n_draws(), completed);
        assert!(sampler.current_states().iter().all(|s| s[0] <= 2.0));
    }
}
