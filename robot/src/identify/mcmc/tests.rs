//! Statistical tests of the whole pipeline (MAP, Laplace covariance,
//! samplers, diagnostics) against problems with known posteriors.
//!
//! Every test is seeded and therefore deterministic. The tolerances are
//! multiples of the Monte-Carlo error that the diagnostics themselves
//! estimate, so that a correct sampler passes with a wide margin and a
//! biased one fails; the negative controls show the second half.

#![allow(clippy::unwrap_used, clippy::expect_used)]

use super::diagnostics::{self, sbc_rank, sbc_uniformity_test};
use super::dram::{DramConfig, IndependenceMix, MultiDram};
use super::ensemble::{EnsembleConfig, EnsembleSampler};
use super::independence::GaussianProposal;
use super::map::{
    Bounds, CovarianceSource, HessianConfig, NelderMeadConfig, find_map, laplace_approximation,
};
use super::test_support::{GaussianTarget, LinearGaussian};
use super::{Draws, LogDensity, gaussian_ball, seeded_rng};
use nalgebra::{DMatrix, DVector};
use rand::Rng;
use rand_distr::StandardNormal;
use std::cell::Cell;

/// Tolerance multiplier on Monte-Carlo standard errors.
const MC_SIGMAS: f64 = 4.0;

/// Cubic regression y = θ₀ + θ₁t + θ₂t² + θ₃t³ + e on 12 equally spaced
/// t ∈ [0, 1] with σ = 0.3 and prior N(m₀, 4 I): the posterior correlations
/// of neighbouring coefficients are about −0.71, −0.73 and −0.85.
fn regression_problem() -> LinearGaussian {
    let n = 12;
    let design = DMatrix::from_fn(n, 4, |k, j| (k as f64 / (n - 1) as f64).powi(j as i32));
    let truth = DVector::from_vec(vec![1.0, -2.0, 1.5, 0.5]);
    let noise_sd = 0.3;
    let mut rng = seeded_rng(2024, 0);
    let noise = DVector::from_fn(n, |_, _| noise_sd * rng.sample::<f64, _>(StandardNormal));
    let observations = &design * truth + noise;
    LinearGaussian::new(
        design,
        observations,
        noise_sd,
        DVector::from_vec(vec![0.2, -0.1, 0.0, 0.1]),
        DMatrix::identity(4, 4) * 4.0,
    )
}

/// MAP and Laplace covariance on a box of ±20 around the prior mean.
fn map_and_laplace<T: LogDensity>(target: &T, dim: usize) -> (Vec<f64>, DMatrix<f64>) {
    let bounds = Bounds::new(vec![-20.0; dim], vec![20.0; dim]).unwrap();
    let estimate = find_map(
        target,
        &bounds,
        &vec![0.0; dim],
        &NelderMeadConfig::default(),
    )
    .unwrap();
    assert!(estimate.converged);
    let laplace =
        laplace_approximation(target, &bounds, &estimate.theta, &HessianConfig::default()).unwrap();
    assert_eq!(laplace.source, CovarianceSource::InverseHessian);
    (estimate.theta, laplace.covariance)
}

/// DRAM with four chains started over-dispersed (twice the Laplace spread)
/// around the MAP.
fn dram_draws<T: LogDensity>(
    target: &T,
    config: DramConfig,
    iterations: usize,
    burn: usize,
    seed: u64,
) -> (MultiDram, Draws) {
    let (mode, covariance) = map_and_laplace(target, target.dim());
    let starts = gaussian_ball(&mode, &covariance, 2.0, 4, seed).unwrap();
    let mut sampler = MultiDram::new(config, starts, covariance, seed).unwrap();
    sampler.run(target, iterations, None).unwrap();
    let draws = sampler.samples_after(burn);
    (sampler, draws)
}

/// Ensemble of `walkers` walkers started from the Laplace approximation.
fn ensemble_draws<T: LogDensity>(
    target: &T,
    walkers: usize,
    iterations: usize,
    burn: usize,
    seed: u64,
) -> (EnsembleSampler, Draws) {
    let (mode, covariance) = map_and_laplace(target, target.dim());
    let starts = gaussian_ball(&mode, &covariance, 1.0, walkers, seed).unwrap();
    let mut sampler = EnsembleSampler::new(EnsembleConfig::default(), starts, seed).unwrap();
    sampler.run(target, iterations, None).unwrap();
    let draws = sampler.samples_after(burn);
    (sampler, draws)
}

/// Traces of f(θ) for every chain.
fn derived_traces(draws: &Draws, f: impl Fn(&[f64]) -> f64) -> Vec<Vec<f64>> {
    draws
        .to_nested()
        .iter()
        .map(|chain| chain.iter().map(|draw| f(draw)).collect())
        .collect()
}

/// Every way in which the draws disagree with the Gaussian N(`mean`,
/// `covariance`) beyond Monte-Carlo error, or fail to have converged.
///
/// - R-hat < 1.01 and bulk ESS > 400 for every parameter.
/// - Means: |mean − μᵢ| ≤ 4 MCSE with MCSE = sd / √ESS_mean.
/// - Variances: the sample variance is the mean of (θᵢ − θ̄ᵢ)²; for a
///   Gaussian its relative standard error is √(2 / ESS), with ESS that of
///   the squared deviations, so the relative error must be ≤ 4 √(2 / ESS).
/// - Correlations: the standard error of a sample correlation of a
///   bivariate Gaussian is (1 − ρ²) / √n; with n the ESS of the product of
///   the standardised deviations, the error must be ≤ 4 (1 − ρ²) / √ESS.
fn posterior_disagreements(
    draws: &Draws,
    mean: &DVector<f64>,
    covariance: &DMatrix<f64>,
) -> Vec<String> {
    let dim = draws.dim();
    let mut failures = Vec::new();
    let convergence = diagnostics::convergence(draws).unwrap();
    let summary = diagnostics::summarise(draws).unwrap();
    let sample_covariance = diagnostics::covariance_matrix(draws).unwrap();
    for i in 0..dim {
        let c = convergence[i];
        let converged = c.rhat < 1.01;
        if !converged {
            failures.push(format!("θ{i}: R-hat {:.4}", c.rhat));
        }
        let enough_draws = c.ess_bulk > 400.0;
        if !enough_draws {
            failures.push(format!("θ{i}: bulk ESS {:.0}", c.ess_bulk));
        }
        let mean_error = (summary[i].mean - mean[i]).abs();
        let mean_agrees = mean_error <= MC_SIGMAS * c.mcse_mean;
        if !mean_agrees {
            failures.push(format!(
                "θ{i}: mean {:.4} vs {:.4} ({:.1} MCSE)",
                summary[i].mean,
                mean[i],
                mean_error / c.mcse_mean
            ));
        }
        let sample_mean = summary[i].mean;
        let squared = derived_traces(draws, |d| (d[i] - sample_mean).powi(2));
        let ess_squared = diagnostics::ess_mean(&squared).unwrap();
        let relative_error = (sample_covariance[(i, i)] / covariance[(i, i)] - 1.0).abs();
        let tolerance = MC_SIGMAS * (2.0 / ess_squared).sqrt();
        let variance_agrees = relative_error <= tolerance;
        if !variance_agrees {
            failures.push(format!(
                "θ{i}: variance {:.5} vs {:.5} (relative error {relative_error:.3} > {tolerance:.3})",
                sample_covariance[(i, i)],
                covariance[(i, i)]
            ));
        }
    }
    for i in 0..dim {
        for j in i + 1..dim {
            let rho = covariance[(i, j)] / (covariance[(i, i)] * covariance[(j, j)]).sqrt();
            let sd = |k: usize| sample_covariance[(k, k)].sqrt();
            let rho_hat = sample_covariance[(i, j)] / (sd(i) * sd(j));
            let (mean_i, mean_j, sd_i, sd_j) = (summary[i].mean, summary[j].mean, sd(i), sd(j));
            let products =
                derived_traces(draws, |d| (d[i] - mean_i) / sd_i * (d[j] - mean_j) / sd_j);
            let ess_product = diagnostics::ess_mean(&products).unwrap();
            let tolerance = MC_SIGMAS * (1.0 - rho * rho) / ess_product.sqrt();
            let correlation_agrees = (rho_hat - rho).abs() <= tolerance;
            if !correlation_agrees {
                failures.push(format!(
                    "ρ{i}{j}: {rho_hat:.4} vs {rho:.4} (tolerance {tolerance:.4})"
                ));
            }
        }
    }
    failures
}

#[test]
fn regression_problem_has_strong_posterior_correlations() {
    let (_, covariance) = regression_problem().posterior();
    let rho =
        |i: usize, j: usize| covariance[(i, j)] / (covariance[(i, i)] * covariance[(j, j)]).sqrt();
    assert!(rho(0, 1) < -0.65 && rho(1, 2) < -0.65 && rho(2, 3) < -0.8);
}

#[test]
fn map_and_laplace_recover_the_analytic_posterior() {
    let problem = regression_problem();
    let (mean, covariance) = problem.posterior();
    let (mode, laplace) = map_and_laplace(&problem, 4);
    for i in 0..4 {
        assert!((mode[i] - mean[i]).abs() < 1e-5 * covariance[(i, i)].sqrt());
        for j in 0..4 {
            let scale = (covariance[(i, i)] * covariance[(j, j)]).sqrt();
            assert!((laplace[(i, j)] - covariance[(i, j)]).abs() < 1e-4 * scale);
        }
    }
}

#[test]
fn dram_matches_the_analytic_linear_gaussian_posterior() {
    let problem = regression_problem();
    let (mean, covariance) = problem.posterior();
    let (sampler, draws) = dram_draws(&problem, DramConfig::default(), 12_500, 2_500, 31);
    let failures = posterior_disagreements(&draws, &mean, &covariance);
    assert!(failures.is_empty(), "{failures:#?}");
    // With the adapted s_d-scaled proposal in four dimensions the stage-1
    // acceptance rate is near the 0.3 of optimal random-walk Metropolis.
    let attempts = (sampler.iterations() * sampler.n_chains()) as f64;
    let stage1_rate = sampler.stage1_accepted().iter().sum::<usize>() as f64 / attempts;
    assert!(
        stage1_rate > 0.2 && stage1_rate < 0.45,
        "stage-1 rate {stage1_rate}"
    );
    assert!(sampler.stage2_accepted().iter().sum::<usize>() > 0);
}

#[test]
fn dram_relying_on_delayed_rejection_matches_the_posterior() {
    // No adaptation and an initial covariance nine times too large: the
    // stage-1 proposal is three times too wide, so most moves are made by
    // the second stage, whose acceptance rule is then what is tested.
    let problem = regression_problem();
    let (mean, covariance) = problem.posterior();
    let config = DramConfig {
        adapt_start: usize::MAX,
        ..DramConfig::default()
    };
    let starts = gaussian_ball(mean.as_slice(), &covariance, 1.0, 4, 41).unwrap();
    let mut sampler = MultiDram::new(config, starts, &covariance * 9.0, 41).unwrap();
    sampler.run(&problem, 20_000, None).unwrap();
    let stage1: usize = sampler.stage1_accepted().iter().sum();
    let stage2: usize = sampler.stage2_accepted().iter().sum();
    assert!(stage2 > stage1, "stage 1 {stage1}, stage 2 {stage2}");
    let failures = posterior_disagreements(&sampler.samples_after(1_000), &mean, &covariance);
    assert!(failures.is_empty(), "{failures:#?}");
}

#[test]
fn independence_steps_from_the_exact_posterior_are_nearly_all_accepted_and_mix_fast() {
    let problem = regression_problem();
    let (mean, covariance) = problem.posterior();
    let config = DramConfig {
        independence: Some(IndependenceMix {
            proposal: GaussianProposal::new(mean.as_slice().to_vec(), &covariance).unwrap(),
            weight: 0.5,
            adapt: false,
        }),
        ..DramConfig::default()
    };
    // A sixth of the random walk's iterations above.
    let (sampler, draws) = dram_draws(&problem, config, 2_000, 400, 33);
    let failures = posterior_disagreements(&draws, &mean, &covariance);
    assert!(failures.is_empty(), "{failures:#?}");
    // q = π: every independence proposal is accepted (α = 1 exactly, up to rounding).
    let acceptance = sampler.independence_acceptance().unwrap();
    assert!(acceptance > 0.999, "independence acceptance {acceptance}");
    let proposed: usize = sampler.independence_proposed().iter().sum();
    let attempts = sampler.iterations() * sampler.n_chains();
    assert!(
        proposed.abs_diff(attempts / 2) < attempts / 20,
        "{proposed} of {attempts} steps were independence steps at weight 0.5"
    );
    for time in diagnostics::integrated_autocorr_times(&draws).unwrap() {
        assert!(
            time.tau < 5.0,
            "τ = {} with half the steps independent",
            time.tau
        );
    }
}

#[test]
fn independence_steps_from_a_shifted_wide_proposal_still_sample_the_posterior() {
    // Only independence steps, from a proposal whose mean is off by 0.87 posterior sd
    // (Mahalanobis) and whose covariance is 2.25 times the posterior's: the draws follow π
    // only through the q(x)/q(y) factor in α (without it they would follow q).
    let problem = regression_problem();
    let (mean, covariance) = problem.posterior();
    let root = covariance.clone().cholesky().unwrap().l();
    let shifted: Vec<f64> = (&mean + &root * DVector::from_vec(vec![0.5, -0.5, 0.5, 0.0]))
        .iter()
        .copied()
        .collect();
    let config = DramConfig {
        independence: Some(IndependenceMix {
            proposal: GaussianProposal::new(shifted, &(&covariance * 2.25)).unwrap(),
            weight: 1.0,
            adapt: false,
        }),
        ..DramConfig::default()
    };
    let (sampler, draws) = dram_draws(&problem, config, 6_000, 500, 35);
    assert_eq!(sampler.stage2_proposed().iter().sum::<usize>(), 0);
    let failures = posterior_disagreements(&draws, &mean, &covariance);
    assert!(failures.is_empty(), "{failures:#?}");
    let acceptance = sampler.independence_acceptance().unwrap();
    assert!(acceptance > 0.1 && acceptance < 0.9, "{acceptance}");
}

#[test]
fn an_adapting_independence_proposal_corrects_a_narrow_start() {
    // q starts at a fifth of the posterior's sd in every direction: fixed, its steps are
    // rarely accepted; adapting to the pooled draws, it approaches the posterior.
    let problem = regression_problem();
    let (mean, covariance) = problem.posterior();
    let acceptance = |adapt: bool| {
        let config = DramConfig {
            independence: Some(IndependenceMix {
                proposal: GaussianProposal::new(mean.as_slice().to_vec(), &(&covariance * 0.04))
                    .unwrap(),
                weight: 0.5,
                adapt,
            }),
            ..DramConfig::default()
        };
        let (sampler, draws) = dram_draws(&problem, config, 6_000, 1_000, 37);
        let failures = posterior_disagreements(&draws, &mean, &covariance);
        assert!(failures.is_empty(), "adapt {adapt}: {failures:#?}");
        sampler.independence_acceptance().unwrap()
    };
    let (fixed, adapted) = (acceptance(false), acceptance(true));
    assert!(
        adapted > 0.5 && adapted > 3.0 * fixed,
        "fixed {fixed}, adapted {adapted}"
    );
}

#[test]
fn a_bad_independence_mix_is_refused() {
    let q = GaussianProposal::new(vec![0.0; 3], &DMatrix::identity(3, 3)).unwrap();
    let starts = vec![vec![0.0; 4]; 4];
    for (proposal, weight) in [
        (q.clone(), 0.5),
        (
            GaussianProposal::new(vec![0.0; 4], &DMatrix::identity(4, 4)).unwrap(),
            1.5,
        ),
    ] {
        let config = DramConfig {
            independence: Some(IndependenceMix {
                proposal,
                weight,
                adapt: false,
            }),
            ..DramConfig::default()
        };
        assert!(MultiDram::new(config, starts.clone(), DMatrix::identity(4, 4), 1).is_err());
    }
}

#[test]
fn ensemble_matches_the_analytic_linear_gaussian_posterior() {
    let problem = regression_problem();
    let (mean, covariance) = problem.posterior();
    let (sampler, draws) = ensemble_draws(&problem, 16, 20_000, 2_000, 51);
    let failures = posterior_disagreements(&draws, &mean, &covariance);
    assert!(failures.is_empty(), "{failures:#?}");
    let rate = sampler.mean_acceptance_fraction();
    assert!(rate > 0.2 && rate < 0.8, "acceptance fraction {rate}");
    for time in diagnostics::integrated_autocorr_times(&draws).unwrap() {
        assert!(time.reliable, "τ = {} is too long for the run", time.tau);
    }
}

#[test]
fn the_posterior_check_rejects_a_shifted_mean_and_a_biased_target() {
    let problem = regression_problem();
    let (mean, covariance) = problem.posterior();
    let (_, draws) = dram_draws(&problem, DramConfig::default(), 12_500, 2_500, 61);
    assert!(posterior_disagreements(&draws, &mean, &covariance).is_empty());

    // A quarter of a posterior standard deviation off in one coordinate.
    let mut shifted = mean.clone();
    shifted[2] += 0.25 * covariance[(2, 2)].sqrt();
    let failures = posterior_disagreements(&draws, &shifted, &covariance);
    assert!(
        failures.iter().any(|f| f.starts_with("θ2: mean")),
        "{failures:#?}"
    );

    // A target that assumes 15 % less noise than the data have: the draws
    // are correct for it but too narrow for the true posterior.
    let biased = problem.with_noise_sd(0.85 * problem.noise_sd);
    let (_, biased_draws) = dram_draws(&biased, DramConfig::default(), 12_500, 2_500, 61);
    let failures = posterior_disagreements(&biased_draws, &mean, &covariance);
    assert!(
        failures.iter().any(|f| f.contains("variance")),
        "{failures:#?}"
    );
    let (biased_mean, biased_covariance) = biased.posterior();
    assert!(posterior_disagreements(&biased_draws, &biased_mean, &biased_covariance).is_empty());
}

/// Ranks of the true parameter among 99 thinned posterior draws for 200
/// data sets simulated from the prior θ ~ N(0, 1), y₁..₅ | θ ~ N(θ, 1),
/// each sampled by an 8-walker ensemble for 600 iterations (200 burn-in)
/// under a model that assumes noise sd `assumed_noise_sd`.
fn ensemble_sbc_ranks(assumed_noise_sd: f64) -> Vec<usize> {
    let mut rng = seeded_rng(777, 0);
    (0..200)
        .map(|replication| {
            let truth: f64 = rng.sample(StandardNormal);
            let observations =
                DVector::from_fn(5, |_, _| truth + rng.sample::<f64, _>(StandardNormal));
            let model = LinearGaussian::new(
                DMatrix::from_element(5, 1, 1.0),
                observations,
                assumed_noise_sd,
                DVector::zeros(1),
                DMatrix::identity(1, 1),
            );
            let starts =
                gaussian_ball(&[0.0], &DMatrix::identity(1, 1), 0.5, 8, replication).unwrap();
            let mut sampler =
                EnsembleSampler::new(EnsembleConfig::default(), starts, replication).unwrap();
            sampler.run(&model, 600, None).unwrap();
            let pooled: Vec<f64> = sampler
                .samples_after(200)
                .parameter_traces(0)
                .unwrap()
                .concat();
            sbc_rank(truth, &pooled, 99).unwrap()
        })
        .collect()
}

#[test]
fn sbc_of_the_ensemble_sampler_is_uniform() {
    let test = sbc_uniformity_test(&ensemble_sbc_ranks(1.0), 99, 10).unwrap();
    assert!(test.p_value > 0.01, "{test:?}");
}

#[test]
fn sbc_detects_an_overconfident_posterior() {
    // Assuming half the true noise makes the posterior far too narrow.
    let test = sbc_uniformity_test(&ensemble_sbc_ranks(0.5), 99, 10).unwrap();
    assert!(test.p_value < 0.01, "{test:?}");
}

#[test]
fn sbc_of_dram_with_map_initialisation_is_uniform() {
    dram_sbc(false);
}

#[test]
fn sbc_of_dram_with_independence_steps_from_the_laplace_approximation_is_uniform() {
    dram_sbc(true);
}

fn dram_sbc(independence: bool) {
    // θ ~ N(0, I₂), y = A θ + e with e ~ N(0, I₃): for each of 200 prior
    // draws, MAP + Laplace start four chains, 1500 iterations (500 burn-in).
    let design = DMatrix::from_row_slice(3, 2, &[1.0, 0.0, 1.0, 1.0, 1.0, 2.0]);
    let mut rng = seeded_rng(888, 0);
    let mut ranks = [Vec::new(), Vec::new()];
    for replication in 0..200 {
        let truth = DVector::from_fn(2, |_, _| rng.sample::<f64, _>(StandardNormal));
        let noise = DVector::from_fn(3, |_, _| rng.sample::<f64, _>(StandardNormal));
        let model = LinearGaussian::new(
            design.clone(),
            &design * &truth + noise,
            1.0,
            DVector::zeros(2),
            DMatrix::identity(2, 2),
        );
        let config = DramConfig {
            adapt_start: 200,
            independence: independence.then(|| {
                let (mode, covariance) = map_and_laplace(&model, 2);
                IndependenceMix {
                    proposal: GaussianProposal::new(mode, &covariance).unwrap(),
                    weight: 0.5,
                    adapt: false,
                }
            }),
            ..DramConfig::default()
        };
        let (_, draws) = dram_draws(&model, config, 1_500, 500, replication);
        for (parameter, parameter_ranks) in ranks.iter_mut().enumerate() {
            let pooled = draws.parameter_traces(parameter).unwrap().concat();
            parameter_ranks.push(sbc_rank(truth[parameter], &pooled, 99).unwrap());
        }
    }
    for parameter_ranks in &ranks {
        let test = sbc_uniformity_test(parameter_ranks, 99, 10).unwrap();
        assert!(test.p_value > 0.01, "{test:?}");
    }
}

/// A box-truncated Gaussian that counts the proposals outside the box.
struct CountingBoxTarget {
    inner: GaussianTarget,
    outside: Cell<usize>,
}

impl LogDensity for CountingBoxTarget {
    fn dim(&self) -> usize {
        self.inner.dim()
    }
    fn log_density_batch(&self, thetas: &[Vec<f64>], out: &mut [f64]) {
        let outside = thetas.iter().filter(|t| !self.inner.inside(t)).count();
        self.outside.set(self.outside.get() + outside);
        self.inner.log_density_batch(thetas, out);
    }
}

#[test]
fn proposals_outside_the_support_are_never_accepted() {
    let target = CountingBoxTarget {
        inner: GaussianTarget::new(
            vec![0.9, 0.1],
            DMatrix::from_row_slice(2, 2, &[0.09, 0.03, 0.03, 0.09]),
        )
        .with_box(vec![0.0, 0.0], vec![1.0, 1.0]),
        outside: Cell::new(0),
    };
    let starts = vec![
        vec![0.5, 0.5],
        vec![0.8, 0.2],
        vec![0.9, 0.1],
        vec![0.6, 0.3],
    ];
    let mut dram = MultiDram::new(
        DramConfig::default(),
        starts,
        DMatrix::identity(2, 2) * 0.09,
        9,
    )
    .unwrap();
    dram.run(&target, 3_000, None).unwrap();
    let dram_outside = target.outside.get();
    assert!(
        dram_outside > 1_000,
        "only {dram_outside} proposals left the box"
    );

    let walkers = gaussian_ball(&[0.6, 0.4], &DMatrix::identity(2, 2), 0.1, 8, 10).unwrap();
    let mut ensemble = EnsembleSampler::new(EnsembleConfig::default(), walkers, 10).unwrap();
    ensemble.run(&target, 2_000, None).unwrap();
    assert!(target.outside.get() - dram_outside > 100);

    for (draws, log_densities) in [
        (dram.samples(), dram.log_densities()),
        (ensemble.samples(), ensemble.log_densities()),
    ] {
        assert!(
            draws
                .to_nested()
                .iter()
                .flatten()
                .all(|draw| target.inner.inside(draw))
        );
        assert!(log_densities.iter().flatten().all(|v| v.is_finite()));
    }
}
