//! One identification from data to identified plant: the MAP, the channel weights from the
//! residuals' autocorrelation, the chains started around the MAP, the diagnostics, and the
//! verdicts (converged or not, weakly identified parameters).

mod sampling;

use nalgebra::DMatrix;

use super::fit::{self, Fit, FitSettings};
use super::mcmc::diagnostics::{self, ConvergenceDiagnostics};
use super::mcmc::{Draws, McmcError, Progress};
use super::posterior::Posterior;
use super::replay::{self, N_CHANNELS};
use crate::hydraulics::HydraulicParams;
use crate::stats;
use teleop_common::config::{self, Invalid, Validate};

/// Which sampler draws the posterior.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum SamplerKind {
    /// Delayed-rejection adaptive Metropolis, several chains in lockstep.
    #[default]
    Dram,
    /// The affine-invariant ensemble sampler (stretch move).
    Ensemble,
}

/// Settings of one identification.
#[derive(Debug, Clone, PartialEq)]
pub struct IdentifySettings {
    /// The sampler.
    pub sampler: SamplerKind,
    /// DRAM chains (at least 4).
    pub chains: usize,
    /// DRAM's second, smaller proposal after a rejection (delayed rejection). Off by
    /// default: the chains start with the Laplace covariance, already close to the adapted
    /// one, and a second stage costs another evaluation for a step 1/5 the size; plain
    /// adaptive Metropolis reaches the convergence bar in fewer evaluations (the figures are
    /// in docs/MEASUREMENTS.md).
    pub delayed_rejection: bool,
    /// Probability that a DRAM step is an independence step instead of the random walk; 0
    /// turns them off. Their proposal starts as the Laplace approximation N(MAP, Laplace
    /// covariance) and follows the chains' pooled moments from the first adaptation on. The
    /// 1 kHz data make the posterior close to Gaussian, so most such proposals are accepted
    /// and each is a fresh point: the chains reach the convergence bar in a fraction of the
    /// random walk's iterations (figures in docs/MEASUREMENTS.md).
    pub independence_weight: f64,
    /// Ensemble walkers (even, at least twice the dimension); `None`: 2·d + 2.
    pub walkers: Option<usize>,
    /// Iterations per chain or walker, burn-in included: the first run's length.
    pub iterations: usize,
    /// While the chains have not converged, they run on in blocks (a quarter of the
    /// iterations so far, at least an eighth of `iterations` and 100) up to this many in all
    /// (burn-in the same fraction of the total); at most `iterations` means a single run.
    pub max_iterations: usize,
    /// Fraction of the iterations dropped as burn-in.
    pub burn_in_fraction: f64,
    /// Seed of the starts and of the sampler.
    pub seed: u64,
    /// The starts are drawn from N(MAP, spread²·Laplace covariance): over-dispersed so that
    /// R-hat can see chains that have not mixed.
    pub start_spread: f64,
    /// The fit.
    pub fit: FitSettings,
    /// Convergence requires R-hat at most this for every parameter.
    pub rhat_max: f64,
    /// Convergence requires bulk and tail ESS at least this for every parameter.
    pub ess_min: f64,
    /// A parameter whose posterior sd exceeds this fraction of its prior sd is weakly
    /// identified.
    pub weak_ratio: f64,
    /// The progress callback runs every this many iterations.
    pub progress_every: usize,
}

impl Default for IdentifySettings {
    fn default() -> Self {
        Self {
            sampler: SamplerKind::Dram,
            chains: 4,
            delayed_rejection: false,
            independence_weight: 0.5,
            walkers: None,
            iterations: 2_000,
            max_iterations: 64_000,
            burn_in_fraction: 0.25,
            seed: 1,
            start_spread: 2.0,
            fit: FitSettings::default(),
            rhat_max: 1.01,
            ess_min: 400.0,
            weak_ratio: 0.5,
            progress_every: 100,
        }
    }
}

impl IdentifySettings {
    /// Fewest DRAM chains: R-hat needs several.
    pub const MIN_CHAINS: usize = crate::identify::mcmc::dram::MIN_CHAINS;
    /// Fewest iterations of the first run.
    pub const MIN_ITERATIONS: usize = 100;
    /// The burn-in fraction lies in [0, this).
    pub const MAX_BURN_IN_FRACTION: f64 = 0.95;
}

impl Validate for IdentifySettings {
    fn validate(&self) -> Result<(), Invalid> {
        if self.chains < Self::MIN_CHAINS {
            return Err(Invalid::new(
                "chains",
                format!(
                    "must be at least {} (R-hat needs several chains), got {}",
                    Self::MIN_CHAINS,
                    self.chains
                ),
            ));
        }
        if !(0.0..=1.0).contains(&self.independence_weight) {
            return Err(Invalid::new(
                "independence_weight",
                format!("must be in [0, 1], got {}", self.independence_weight),
            ));
        }
        if self.iterations < Self::MIN_ITERATIONS {
            return Err(Invalid::new(
                "iterations",
                format!(
                    "must be at least {}, got {}",
                    Self::MIN_ITERATIONS,
                    self.iterations
                ),
            ));
        }
        if self.max_iterations < self.iterations {
            return Err(Invalid::new(
                "max_iterations",
                format!(
                    "must be at least iterations ({}), got {}",
                    self.iterations, self.max_iterations
                ),
            ));
        }
        if !(self.burn_in_fraction.is_finite()
            && (0.0..Self::MAX_BURN_IN_FRACTION).contains(&self.burn_in_fraction))
        {
            return Err(Invalid::new(
                "burn_in_fraction",
                format!(
                    "must be in [0, {}), got {}",
                    Self::MAX_BURN_IN_FRACTION,
                    self.burn_in_fraction
                ),
            ));
        }
        config::positive("start_spread", self.start_spread)?;
        self.fit.validate_in("fit")?;
        if !(self.rhat_max.is_finite() && self.rhat_max >= 1.0) {
            return Err(Invalid::new(
                "rhat_max",
                format!("must be finite and at least 1, got {}", self.rhat_max),
            ));
        }
        config::non_negative("ess_min", self.ess_min)?;
        config::positive("weak_ratio", self.weak_ratio)?;
        if self.progress_every == 0 {
            return Err(Invalid::new("progress_every", "must be at least 1"));
        }
        Ok(())
    }
}

/// One parameter's posterior.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct ParamPosterior {
    /// The dotted key.
    pub key: String,
    /// The value the identification started from (the plant file's).
    pub start: f64,
    /// The rig's true value, when the data say it (an emulated rig).
    pub truth: Option<f64>,
    /// MAP \[key's unit\].
    pub map: f64,
    /// Posterior mean \[key's unit\].
    pub mean: f64,
    /// Posterior sd \[key's unit\].
    pub sd: f64,
    /// 2.5 % quantile \[key's unit\].
    pub q025: f64,
    /// 97.5 % quantile \[key's unit\].
    pub q975: f64,
    /// Rank-normalised split R-hat.
    pub rhat: f64,
    /// Bulk effective sample size.
    pub ess_bulk: f64,
    /// Tail effective sample size.
    pub ess_tail: f64,
    /// Integrated autocorrelation time \[iterations\].
    pub iat: f64,
    /// Posterior sd over prior sd, both of ln(value).
    pub sd_ratio: f64,
    /// sd_ratio above the weak-identification threshold.
    pub weak: bool,
}

impl ParamPosterior {
    /// Whether the 95 % interval holds the true value (`None` without a true value).
    pub fn covers_truth(&self) -> Option<bool> {
        self.truth.map(|t| self.q025 <= t && t <= self.q975)
    }
}

/// The result of one identification.
#[derive(Debug, Clone)]
pub struct Identification {
    /// Per parameter, in the posterior's key order.
    pub params: Vec<ParamPosterior>,
    /// Correlation matrix of ln(value) over the draws.
    pub correlation: DMatrix<f64>,
    /// Residual sd per channel ([`replay::CHANNELS`]) at the identified point.
    pub sigma: [f64; N_CHANNELS],
    /// Integrated autocorrelation time of each channel's residuals at the first MAP.
    pub residual_tau: [f64; N_CHANNELS],
    /// The first fit (unit weights) and the final one (weights 1/τ).
    pub fits: [Fit; 2],
    /// The identified point in θ: the highest log posterior found (the MAP or a draw).
    pub best_theta: Vec<f64>,
    /// Its log posterior.
    pub best_log_post: f64,
    /// The identified plant: the start's parameters with the identified keys at `best_theta`.
    pub identified: HydraulicParams,
    /// The posterior's draws (θ): the chains' with the held supplies' uncertainty added.
    pub draws: Draws,
    /// The sampler's own draws after burn-in (θ), on which convergence is judged.
    pub chains: Draws,
    /// The held supplies whose uncertainty `draws` carries; `None` when it could not be
    /// computed (a singular Hessian at the MAP), and then `draws` are the chains'.
    pub held_supplies: Option<Vec<fit::HeldSupply>>,
    /// Log posterior of every draw after burn-in.
    pub draw_log_post: Vec<Vec<f64>>,
    /// Draws per chain before burn-in was dropped.
    pub iterations: usize,
    /// Acceptance rate (DRAM: either stage; ensemble: mean fraction).
    pub acceptance: f64,
    /// The acceptance of DRAM's independence steps from the Laplace approximation, when it
    /// took any: near one, the posterior is near Gaussian.
    pub independence_acceptance: Option<f64>,
    /// Log-posterior evaluations by the sampler.
    pub sampler_evaluations: usize,
    /// Every R-hat ≤ max and ESS ≥ min.
    pub converged: bool,
    /// Parameters that failed the convergence thresholds, with why.
    pub not_converged: Vec<String>,
    /// Parameters the data do not pin down.
    pub weak: Vec<String>,
}

/// Why identification failed outright (not a non-convergence, which is a result).
#[derive(Debug, thiserror::Error)]
pub enum RunError {
    /// The model diverged at the starting parameters.
    #[error("the model diverges on the data at the starting parameters")]
    StartDiverges,
    /// The sampler refused its inputs.
    #[error("sampler: {0}")]
    Sampler(#[from] McmcError),
}

/// The integrated autocorrelation time of each channel's residuals at θ (the experiments as
/// separate series).
pub fn residual_taus(post: &Posterior<'_>, theta: &[f64]) -> [f64; N_CHANNELS] {
    let params = post.params(theta);
    let mut out = [1.0; N_CHANNELS];
    for (c, o) in out.iter_mut().enumerate() {
        let series: Vec<Vec<f64>> = post
            .data()
            .iter()
            .map(|d| replay::residuals(&replay::model_for(&params, d, post.substeps()), d, c))
            .collect();
        if let Ok(t) = diagnostics::integrated_autocorr_time(&series)
            && t.tau.is_finite()
        {
            *o = t.tau.max(1.0);
        }
    }
    out
}

/// Identifies `post`'s parameters; `start` is the plant they start from (its values are the
/// first guess) and `truth` the rig's true parameters by key where known.
pub fn identify(
    post: &mut Posterior<'_>,
    start: &HydraulicParams,
    truth: &std::collections::BTreeMap<String, f64>,
    settings: &IdentifySettings,
    progress: &mut dyn FnMut(Stage, &Progress),
) -> Result<Identification, RunError> {
    let fitted = fit_twice(post, start, settings, progress)?;
    let fit2 = &fitted.fits[1];
    let mut cb = |p: &Progress| progress(Stage::Sample, p);
    let run = sampling::sample(&*post, fit2, settings, &mut cb)?;
    judge(post, start, truth, settings, fitted, run)
}

/// The two MAP fits and what lies between them: the first from `start`, the channel weights
/// from its residuals' autocorrelation, the second from the first; then the held supplies.
struct Fitted {
    fits: [Fit; 2],
    residual_tau: [f64; N_CHANNELS],
    held_supplies: Option<Vec<fit::HeldSupply>>,
}

/// Fits the MAP twice, weighting the channels in between (see [`Fitted`]).
fn fit_twice(
    post: &mut Posterior<'_>,
    start: &HydraulicParams,
    settings: &IdentifySettings,
    progress: &mut dyn FnMut(Stage, &Progress),
) -> Result<Fitted, RunError> {
    let theta0 = post.theta_of(start);
    progress(Stage::Fit, &idle_progress(0, 2));
    let fit1 = fit::fit_map(post, &theta0, &settings.fit).ok_or(RunError::StartDiverges)?;
    let residual_tau = residual_taus(post, &fit1.theta);
    post.set_weights(residual_tau.map(|t| 1.0 / t));
    progress(Stage::Fit, &idle_progress(1, 2));
    let fit2 = fit::fit_map(post, &fit1.theta, &settings.fit).ok_or(RunError::StartDiverges)?;
    progress(Stage::Fit, &idle_progress(2, 2));
    let held_supplies = fit::held_supplies(post, &fit2.theta, settings.fit.fd_step);
    Ok(Fitted {
        fits: [fit1, fit2],
        residual_tau,
        held_supplies,
    })
}

/// The chains' verdicts and the identified plant from the fits and the sampler's run.
fn judge(
    post: &Posterior<'_>,
    start: &HydraulicParams,
    truth: &std::collections::BTreeMap<String, f64>,
    settings: &IdentifySettings,
    fitted: Fitted,
    run: sampling::SamplerRun,
) -> Result<Identification, RunError> {
    let Fitted {
        fits,
        residual_tau,
        held_supplies,
    } = fitted;
    let sampling::SamplerRun {
        draws,
        log_post: draw_log_post,
        acceptance,
        independence_acceptance,
        evaluations: sampler_evaluations,
        iterations,
    } = run;
    // The sampler's convergence is judged on its own chains; the posterior reported is
    // theirs with the held supplies' uncertainty added (see `widen`).
    let conv = diagnostics::convergence(&draws)?;
    let taus = diagnostics::integrated_autocorr_times(&draws)?;
    let chains = draws;
    let draws = widen(
        &chains,
        held_supplies.as_deref().unwrap_or(&[]),
        settings.seed,
    )?;
    let summaries = diagnostics::summarise(&draws)?;
    let correlation = diagnostics::correlation_matrix(&draws)?;
    let (best_theta, best_log_post) = best_point(&fits[1], &draw_log_post, &chains);
    let columns = Columns {
        draws: &draws,
        conv: &conv,
        taus: &taus,
        summaries: &summaries,
        bounds: post.bounds(),
        best_theta: &best_theta,
    };
    let mut params = Vec::with_capacity(post.dim());
    let (mut not_converged, mut weak) = (Vec::new(), Vec::new());
    for (j, key) in post.keys().iter().enumerate() {
        let p = columns.posterior(j, key, start, truth, settings);
        if let Some(why) = convergence_failure(&p, settings) {
            not_converged.push(format!("{key} ({why})"));
        }
        if p.weak {
            weak.push(key.clone());
        }
        params.push(p);
    }
    let mut identified = post.params(&best_theta);
    identified.ranges = start.ranges.clone();
    let sigma = post.sigma(&best_theta);
    Ok(Identification {
        params,
        correlation,
        sigma,
        residual_tau,
        fits,
        best_theta,
        best_log_post,
        identified,
        draws,
        chains,
        held_supplies,
        draw_log_post,
        iterations,
        acceptance,
        independence_acceptance,
        sampler_evaluations,
        converged: not_converged.is_empty(),
        not_converged,
        weak,
    })
}

/// The identified point: the best of the MAP and every draw of the chains, with its log
/// posterior.
fn best_point(map: &Fit, draw_log_post: &[Vec<f64>], chains: &Draws) -> (Vec<f64>, f64) {
    let mut best_theta = map.theta.clone();
    let mut best_log_post = map.log_post;
    for (c, lps) in draw_log_post.iter().enumerate() {
        for (i, lp) in lps.iter().enumerate() {
            if *lp > best_log_post
                && let Some(t) = chains.draw(c, i)
            {
                best_log_post = *lp;
                best_theta = t.to_vec();
            }
        }
    }
    (best_theta, best_log_post)
}

/// What each parameter's row is read from.
struct Columns<'a> {
    /// The posterior's draws (θ).
    draws: &'a Draws,
    conv: &'a [ConvergenceDiagnostics],
    taus: &'a [diagnostics::IntegratedTime],
    summaries: &'a [diagnostics::ParameterSummary],
    /// The prior's box in θ.
    bounds: (&'a [f64], &'a [f64]),
    best_theta: &'a [f64],
}

impl Columns<'_> {
    /// Parameter `j`'s posterior: its moments and interval in the parameter's units, its
    /// diagnostics, and whether it is weakly identified.
    fn posterior(
        &self,
        j: usize,
        key: &str,
        start: &HydraulicParams,
        truth: &std::collections::BTreeMap<String, f64>,
        settings: &IdentifySettings,
    ) -> ParamPosterior {
        let traces = self.draws.parameter_traces(j).unwrap_or_default();
        let mut values: Vec<f64> = traces.iter().flatten().map(|t| t.exp()).collect();
        stats::sort(&mut values);
        let n = values.len().max(1) as f64;
        let mean = values.iter().sum::<f64>() / n;
        let sd =
            (values.iter().map(|v| (v - mean).powi(2)).sum::<f64>() / (n - 1.0).max(1.0)).sqrt();
        let (lo, hi) = self.bounds;
        let prior_sd = (hi[j] - lo[j]) / 12f64.sqrt();
        let sd_ratio = self.summaries[j].sd / prior_sd;
        let ConvergenceDiagnostics {
            rhat,
            ess_bulk,
            ess_tail,
            ..
        } = self.conv[j];
        ParamPosterior {
            key: key.to_owned(),
            start: start.get(key).unwrap_or(f64::NAN),
            truth: truth.get(key).copied(),
            map: self.best_theta[j].exp(),
            mean,
            sd,
            q025: stats::quantile_of_sorted(&values, 0.025),
            q975: stats::quantile_of_sorted(&values, 0.975),
            rhat,
            ess_bulk,
            ess_tail,
            iat: self.taus[j].tau,
            sd_ratio,
            weak: sd_ratio > settings.weak_ratio,
        }
    }
}

/// Why `p` fails the convergence bar (its R-hat, its smaller ESS), or `None`.
fn convergence_failure(p: &ParamPosterior, settings: &IdentifySettings) -> Option<String> {
    let mut why = Vec::new();
    if p.rhat.is_nan() || p.rhat > settings.rhat_max {
        why.push(format!("R-hat {:.3}", p.rhat));
    }
    let ess = p.ess_bulk.min(p.ess_tail);
    if ess.is_nan() || ess < settings.ess_min {
        why.push(format!("ESS {ess:.0}"));
    }
    (!why.is_empty()).then(|| why.join(", "))
}

/// The posterior with the held supplies marginalised to first order: each draw plus
/// `Σ_e ξ_e·direction_e`, ξ_e standard normal (seeded by `seed`), which adds
/// [`fit::held_supply_covariance`] to the chains' covariance. The identified parameters and
/// the supplies are then sampled jointly in the linear approximation about the MAP, without
/// three more dimensions in the chains.
pub fn widen(chains: &Draws, supplies: &[fit::HeldSupply], seed: u64) -> Result<Draws, McmcError> {
    if supplies.is_empty() {
        return Ok(chains.clone());
    }
    use rand::SeedableRng;
    use rand_distr::{Distribution, StandardNormal};
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed ^ 0x05ee_d5a9_91e5_u64);
    let nested: Vec<Vec<Vec<f64>>> = chains
        .to_nested()
        .into_iter()
        .map(|chain| {
            chain
                .into_iter()
                .map(|mut theta| {
                    for s in supplies {
                        let xi: f64 = StandardNormal.sample(&mut rng);
                        for (t, g) in theta.iter_mut().zip(s.direction.iter()) {
                            *t += xi * g;
                        }
                    }
                    theta
                })
                .collect()
        })
        .collect();
    Draws::from_chains(chains.dim(), &nested)
}

/// The stage an identification is in, for progress display.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Stage {
    /// Finding the MAP (two fits).
    Fit,
    /// Sampling.
    Sample,
}

fn idle_progress(done: usize, total: usize) -> Progress {
    Progress {
        iterations_done: done,
        iterations_total: total,
        iterations_overall: done,
        acceptance_rate: 0.0,
        max_split_rhat: None,
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::DVector;

    #[test]
    fn the_default_settings_pass_and_a_bad_value_is_named_by_its_key() {
        assert_eq!(IdentifySettings::default().validate(), Ok(()));
        let key = |c: IdentifySettings| c.validate().map_err(|e| e.key);
        let d = IdentifySettings::default;
        let bad = [
            (IdentifySettings { chains: 3, ..d() }, "chains"),
            (
                IdentifySettings {
                    independence_weight: 1.5,
                    ..d()
                },
                "independence_weight",
            ),
            (
                IdentifySettings {
                    iterations: 99,
                    ..d()
                },
                "iterations",
            ),
            (
                IdentifySettings {
                    max_iterations: 1_000,
                    ..d()
                },
                "max_iterations",
            ),
            (
                IdentifySettings {
                    burn_in_fraction: 0.95,
                    ..d()
                },
                "burn_in_fraction",
            ),
            (
                IdentifySettings {
                    start_spread: 0.0,
                    ..d()
                },
                "start_spread",
            ),
            (
                IdentifySettings {
                    rhat_max: 0.9,
                    ..d()
                },
                "rhat_max",
            ),
            (
                IdentifySettings {
                    ess_min: -1.0,
                    ..d()
                },
                "ess_min",
            ),
            (
                IdentifySettings {
                    weak_ratio: f64::NAN,
                    ..d()
                },
                "weak_ratio",
            ),
            (
                IdentifySettings {
                    progress_every: 0,
                    ..d()
                },
                "progress_every",
            ),
        ];
        for (settings, want) in bad {
            assert_eq!(key(settings), Err(want.to_owned()));
        }
        let fit = FitSettings {
            max_iterations: 0,
            ..FitSettings::default()
        };
        assert_eq!(
            key(IdentifySettings { fit, ..d() }),
            Err("fit.max_iterations".into())
        );
    }

    /// Widening adds the supplies' covariance to the chains': from chains at 0 and ±1
    /// alternately in the first coordinate, two directions give the sample covariance
    /// `C + Σ g gᵀ` within Monte Carlo error, and the same seed gives the same draws.
    #[test]
    fn widening_adds_the_supplies_covariance() {
        let n = 20_000;
        let chains: Vec<Vec<Vec<f64>>> = (0..4)
            .map(|_| {
                (0..n)
                    .map(|i| vec![if i % 2 == 0 { 1.0 } else { -1.0 }, 0.0])
                    .collect()
            })
            .collect();
        let draws = Draws::from_chains(2, &chains).unwrap();
        let supply = |g: [f64; 2]| fit::HeldSupply {
            experiment: 0,
            mean_pa: 1e7,
            sd_pa: 300.0,
            direction: DVector::from_column_slice(&g),
        };
        let supplies = [supply([0.5, 1.0]), supply([0.0, -0.5])];
        let wide = widen(&draws, &supplies, 3).unwrap();
        assert_eq!(
            wide.to_nested(),
            widen(&draws, &supplies, 3).unwrap().to_nested()
        );
        let m = wide.pooled_matrix();
        let rows = m.nrows() as f64;
        let mean = m.row_mean();
        let mut cov = [[0.0; 2]; 2];
        for r in m.row_iter() {
            for a in 0..2 {
                for b in 0..2 {
                    cov[a][b] += (r[a] - mean[a]) * (r[b] - mean[b]) / rows;
                }
            }
        }
        // Chains' own: var 1 in x; added: [[0.25, 0.5], [0.5, 1.25]].
        let want = [[1.25, 0.5], [0.5, 1.25]];
        for a in 0..2 {
            for b in 0..2 {
                assert!(
                    (cov[a][b] - want[a][b]).abs() < 0.03,
                    "cov {cov:?}, want {want:?}"
                );
            }
        }
        assert_eq!(
            widen(&draws, &[], 3).unwrap().to_nested(),
            draws.to_nested()
        );
    }
}
