//! Running the sampler to convergence: the starts about the MAP, DRAM's or the ensemble's
//! settings, and blocks of iterations until the chains meet the convergence bar or the
//! iteration cap.

use nalgebra::DMatrix;

use super::{IdentifySettings, RunError, SamplerKind};
use crate::identify::fit::Fit;
use crate::identify::mcmc::dram::{DramConfig, IndependenceMix, MultiDram};
use crate::identify::mcmc::ensemble::{EnsembleConfig, EnsembleSampler};
use crate::identify::mcmc::independence::GaussianProposal;
use crate::identify::mcmc::{self, Draws, LogDensity, McmcError, Progress, diagnostics};
use crate::identify::posterior::Posterior;

/// Draws the posterior about the MAP `fit` with the sampler `settings` name.
pub(super) fn sample(
    post: &Posterior<'_>,
    fit: &Fit,
    settings: &IdentifySettings,
    cb: &mut dyn FnMut(&Progress),
) -> Result<SamplerRun, RunError> {
    let starts = starts_in_support(post, fit, settings, n_starts(post.dim(), settings))?;
    Ok(match settings.sampler {
        SamplerKind::Dram => {
            let cfg = dram_config(fit, settings)?;
            run_dram(post, cfg, starts, fit.covariance.clone(), settings, cb)?
        }
        SamplerKind::Ensemble => run_ensemble(post, starts, settings, cb)?,
    })
}

/// Chains (DRAM, at least [`mcmc::dram::MIN_CHAINS`]) or walkers (the ensemble, `2d + 2`
/// unless set) in `d` dimensions.
fn n_starts(d: usize, settings: &IdentifySettings) -> usize {
    match settings.sampler {
        SamplerKind::Dram => settings.chains.max(mcmc::dram::MIN_CHAINS),
        SamplerKind::Ensemble => settings.walkers.unwrap_or(2 * d + 2),
    }
}

/// DRAM's settings about the MAP `fit`: its regularisation from the Laplace covariance, and
/// independence steps from the Laplace approximation when weighted.
fn dram_config(fit: &Fit, settings: &IdentifySettings) -> Result<DramConfig, McmcError> {
    // The adapted proposal's ridge ε·I must stay well below the posterior's narrowest
    // direction, or every step is too long there: 10⁻⁴ of the Laplace covariance's
    // smallest eigenvalue (1 kHz data can pin a direction of ln θ to an sd of 10⁻⁷,
    // below the sd 10⁻⁶ of a fixed ε = 10⁻¹²).
    let lambda_min = fit
        .covariance
        .clone()
        .symmetric_eigenvalues()
        .iter()
        .copied()
        .fold(f64::INFINITY, f64::min);
    let regularisation = if lambda_min.is_finite() && lambda_min > 0.0 {
        1e-4 * lambda_min
    } else {
        1e-12
    };
    let independence = if settings.independence_weight > 0.0 {
        Some(IndependenceMix {
            proposal: GaussianProposal::new(fit.theta.clone(), &fit.covariance)?,
            weight: settings.independence_weight,
            adapt: true,
        })
    } else {
        None
    };
    Ok(DramConfig {
        regularisation,
        delayed_rejection: settings.delayed_rejection,
        progress_every: settings.progress_every.max(1),
        independence,
        ..DramConfig::default()
    })
}

/// What a sampler run gives.
pub(super) struct SamplerRun {
    /// The draws after burn-in.
    pub(super) draws: Draws,
    /// Their log densities.
    pub(super) log_post: Vec<Vec<f64>>,
    /// The acceptance rate.
    pub(super) acceptance: f64,
    /// DRAM's independence steps' acceptance, when it took any.
    pub(super) independence_acceptance: Option<f64>,
    /// Log-density evaluations spent.
    pub(super) evaluations: usize,
    /// Iterations run per chain or walker.
    pub(super) iterations: usize,
}

/// Burn-in of a run of `done` iterations.
fn burn_of(done: usize, settings: &IdentifySettings) -> usize {
    ((done as f64) * settings.burn_in_fraction) as usize
}

/// The next block of iterations after `done`, or `None` at `max_iterations`: a quarter of
/// `done` (so that a long run-on checks convergence a logarithmic number of times), at least
/// an eighth of the first run and 100.
fn next_block(done: usize, settings: &IdentifySettings) -> Option<usize> {
    let left = settings.max_iterations.saturating_sub(done);
    (left > 0).then(|| left.min((done / 4).max(settings.iterations / 8).max(100)))
}

/// Whether `draws` meet the convergence bar (every R-hat and ESS).
fn chains_converged(draws: &Draws, settings: &IdentifySettings) -> bool {
    diagnostics::convergence(draws).is_ok_and(|conv| {
        conv.iter()
            .all(|c| c.rhat <= settings.rhat_max && c.ess_bulk.min(c.ess_tail) >= settings.ess_min)
    })
}

/// A sampler as identification drives it: in blocks of iterations, judged after each.
trait Blocks {
    /// Advances the sampler by `n_iter` iterations.
    fn run_block<T: LogDensity + ?Sized>(
        &mut self,
        target: &T,
        n_iter: usize,
        cb: &mut dyn FnMut(&Progress),
    ) -> Result<(), McmcError>;

    /// The draws without the first `burn` of every chain.
    fn draws_after(&self, burn: usize) -> Draws;
}

impl Blocks for MultiDram {
    fn run_block<T: LogDensity + ?Sized>(
        &mut self,
        target: &T,
        n_iter: usize,
        cb: &mut dyn FnMut(&Progress),
    ) -> Result<(), McmcError> {
        self.run(target, n_iter, Some(cb))
    }

    fn draws_after(&self, burn: usize) -> Draws {
        self.samples_after(burn)
    }
}

impl Blocks for EnsembleSampler {
    fn run_block<T: LogDensity + ?Sized>(
        &mut self,
        target: &T,
        n_iter: usize,
        cb: &mut dyn FnMut(&Progress),
    ) -> Result<(), McmcError> {
        self.run(target, n_iter, Some(cb))
    }

    fn draws_after(&self, burn: usize) -> Draws {
        self.samples_after(burn)
    }
}

/// Runs `s` on `target`: `settings.iterations`, then blocks until the chains converge or
/// reach `settings.max_iterations`; returns the iterations run.
fn run_to_convergence<S: Blocks, T: LogDensity + ?Sized>(
    s: &mut S,
    target: &T,
    settings: &IdentifySettings,
    cb: &mut dyn FnMut(&Progress),
) -> Result<usize, McmcError> {
    s.run_block(target, settings.iterations, cb)?;
    let mut done = settings.iterations;
    while !chains_converged(&s.draws_after(burn_of(done, settings)), settings)
        && let Some(block) = next_block(done, settings)
    {
        s.run_block(target, block, cb)?;
        done += block;
    }
    Ok(done)
}

/// DRAM on `target` from `starts`, run to convergence ([`run_to_convergence`]).
fn run_dram<T: LogDensity + ?Sized>(
    target: &T,
    cfg: DramConfig,
    starts: Vec<Vec<f64>>,
    initial_cov: DMatrix<f64>,
    settings: &IdentifySettings,
    cb: &mut dyn FnMut(&Progress),
) -> Result<SamplerRun, McmcError> {
    let mut s = MultiDram::new(cfg, starts, initial_cov, settings.seed)?;
    let done = run_to_convergence(&mut s, target, settings, cb)?;
    let burn = burn_of(done, settings);
    let evals = s.stage1_accepted().len() * done + s.stage2_proposed().iter().sum::<usize>();
    Ok(SamplerRun {
        draws: s.samples_after(burn),
        log_post: s.log_densities_after(burn),
        acceptance: s.acceptance_rate(),
        independence_acceptance: s.independence_acceptance(),
        evaluations: evals,
        iterations: done,
    })
}

/// The ensemble on `target` from `starts`, run to convergence ([`run_to_convergence`]).
fn run_ensemble<T: LogDensity + ?Sized>(
    target: &T,
    starts: Vec<Vec<f64>>,
    settings: &IdentifySettings,
    cb: &mut dyn FnMut(&Progress),
) -> Result<SamplerRun, McmcError> {
    let cfg = EnsembleConfig {
        progress_every: settings.progress_every.max(1),
        ..EnsembleConfig::default()
    };
    let mut s = EnsembleSampler::new(cfg, starts, settings.seed)?;
    let done = run_to_convergence(&mut s, target, settings, cb)?;
    let burn = burn_of(done, settings);
    Ok(SamplerRun {
        draws: s.samples_after(burn),
        log_post: s.log_densities_after(burn),
        acceptance: s.mean_acceptance_fraction(),
        independence_acceptance: None,
        evaluations: s.n_walkers() * (done + 1),
        iterations: done,
    })
}

/// `n` starts from N(MAP, spread²·cov), each redrawn (up to 100 times) until it lies in the
/// prior's box with a finite posterior; the MAP itself if none does.
fn starts_in_support(
    post: &Posterior<'_>,
    fit: &Fit,
    settings: &IdentifySettings,
    n: usize,
) -> Result<Vec<Vec<f64>>, RunError> {
    let mut out = Vec::with_capacity(n);
    let mut round = 0u64;
    while out.len() < n && round < 100 {
        let cand = mcmc::gaussian_ball(
            &fit.theta,
            &fit.covariance,
            settings.start_spread,
            n - out.len(),
            settings.seed.wrapping_add(round.wrapping_mul(0x9e37_79b9)),
        )?;
        let mut lp = vec![0.0; cand.len()];
        post.log_posterior_batch(&cand, &mut lp);
        out.extend(
            cand.into_iter()
                .zip(lp)
                .filter(|(_, l)| l.is_finite())
                .map(|(c, _)| c),
        );
        round += 1;
    }
    while out.len() < n {
        out.push(fit.theta.clone());
    }
    Ok(out)
}
